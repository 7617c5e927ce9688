//! Hand-made sensing states for the cores' unit tests.

use hwlv_model::RobotModel;
use hwlv_protocol as proto;

/// A level robot standing still in its nominal posture, each leg loaded with a quarter of the
/// weight.
#[allow(clippy::unwrap_used)]
pub(crate) fn standing(model: &RobotModel) -> proto::SensingState {
    let ankles = model.nominal_ankles();
    let quarter = 0.25 * model.total_weight_n();
    let legs = std::array::from_fn(|i| proto::LegSensing {
        force_world_n: [0.0, 0.0, quarter],
        ankle_platform_m: ankles[i].coords.into(),
        ankle_world_m: ankles[i].coords.into(),
        contact: true,
        ..Default::default()
    });
    proto::SensingState {
        header: proto::Header::new(proto::RobotId::new("t").unwrap(), 1, 0),
        legs,
        cop_m: None,
        roll_rad: 0.0,
        pitch_rad: 0.0,
        source_seq: 1,
        drives_holding: false,
    }
}
