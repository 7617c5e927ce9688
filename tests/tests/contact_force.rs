//! The whole contact force that sensing estimates for each wheel (the 2-DoF sensor's two
//! components in the leg plane, and the one across it from the abduction servo's torque), held
//! against the plant's ground truth on legs abducted by a sideways chassis shift, where the
//! sensor alone misses part of each leg's load.
#![allow(clippy::unwrap_used)]

use hwlv_cores::leg_control::LegControl;
use hwlv_cores::sensing::Sensing;
use hwlv_model::{Config, LegId};
use hwlv_protocol as proto;
use hwlv_sim::{Plant, Terrain};
use nalgebra::Vector3;

/// Sensing and leg control in a loop on the plant: `seconds` of the same command on every leg.
fn run(
    plant: &mut Plant,
    sensing: &mut Sensing,
    control: &mut LegControl,
    cmd: &proto::LegCommand,
    seconds: f64,
) -> proto::SensingState {
    let dt = plant.time_step_s();
    let cmds: [proto::LegCommand; 4] = std::array::from_fn(|_| cmd.clone());
    let mut s = sensing.step(&plant.sensors());
    for _ in 0..(seconds / dt).round() as u64 {
        let t = control.step(&s, &cmds, dt);
        plant.set_targets(&t.legs);
        plant.step();
        s = sensing.step(&plant.sensors());
    }
    s
}

/// The worst error of the estimated vertical and sideways components against the truth, and
/// the worst error of the sensor's own vertical load (its F_z with the hanging weight added).
fn errors(plant: &mut Plant, s: &proto::SensingState) -> (f64, f64, f64) {
    let truth = plant.truth();
    let hanging = plant.model().hanging_weight_n();
    let (mut z, mut y, mut sensor_z) = (0.0_f64, 0.0_f64, 0.0_f64);
    for leg in LegId::ALL {
        let t = Vector3::from(truth.legs[leg.index()].contact.as_ref().unwrap().force_n);
        let e = Vector3::from(s.legs[leg.index()].contact_force_world_n.unwrap());
        z = z.max((e.z - t.z).abs());
        y = y.max((e.y - t.y).abs());
        sensor_z = sensor_z.max((s.legs[leg.index()].force_world_n[2] + hanging - t.z).abs());
    }
    (z, y, sensor_z)
}

#[test]
fn the_whole_contact_force_follows_the_truth_on_abducted_legs() {
    let c = Config::default();
    let mut plant = Plant::new(&c, &Terrain::flat(c.terrain.ground_size_m)).unwrap();
    let mut sensing = Sensing::new(&c);
    let mut control = LegControl::new(&c);
    run(
        &mut plant,
        &mut sensing,
        &mut control,
        &proto::LegCommand::Brake,
        1.0,
    );
    // The chassis 12 cm to the left over its locked wheels: every leg abducted about 25°.
    let shift = proto::LegCommand::ChassisShift {
        delta_world_m: [0.0, 0.12, 0.0],
        max_speed_m_s: 0.02,
    };
    run(&mut plant, &mut sensing, &mut control, &shift, 6.0);
    let s = run(
        &mut plant,
        &mut sensing,
        &mut control,
        &proto::LegCommand::Brake,
        1.0,
    );
    for l in &s.legs {
        assert!(l.contact);
    }
    let q1: Vec<f64> = plant
        .sensors()
        .legs
        .iter()
        .map(|l| l.joint_angles_rad[0].to_degrees().abs())
        .collect();
    assert!(q1.iter().all(|a| *a > 15.0), "abduction {q1:?}°");
    let (z, y, sensor_z) = errors(&mut plant, &s);
    assert!(z < 1.5, "vertical load off by {z:.2} N");
    assert!(y < 2.0, "sideways force off by {y:.2} N");
    // The sensor alone reads less of the load on a tilted leg plane.
    assert!(sensor_z > z, "sensor alone {sensor_z:.2} N, whole {z:.2} N");
}
