//! The service cores in one loop, no transport: plant → sensing → leg control → plant. Drives
//! at the step and finds it by force alone (section V: the first phase of the gait).
#![allow(clippy::unwrap_used)]

use hwlv_cores::leg_control::LegControl;
use hwlv_cores::sensing::Sensing;
use hwlv_model::{Config, LegId};
use hwlv_protocol as proto;
use hwlv_sim::{Plant, Terrain};

#[test]
fn driving_at_a_step_detects_it_on_the_front_legs_only() {
    let c = Config::default();
    let face_x = 0.45;
    let mut plant = Plant::new(
        &c,
        &Terrain::with_step(c.terrain.ground_size_m, face_x, 0.12, 1.0),
    )
    .unwrap();
    let mut sensing = Sensing::new(&c);
    let mut control = LegControl::new(&c);
    let dt = plant.time_step_s();
    let drive: [proto::LegCommand; 4] =
        std::array::from_fn(|_| proto::LegCommand::Drive { wheel_rad_s: 2.0 });
    let brake: [proto::LegCommand; 4] = std::array::from_fn(|_| proto::LegCommand::Brake);
    let mut cmd = &brake;
    let mut detected: Option<(f64, Vec<LegId>, f64)> = None;
    for k in 0..(8.0 / dt) as u64 {
        let readings = plant.sensors();
        let state = sensing.step(&readings);
        if k as f64 * dt > 0.5 && detected.is_none() {
            cmd = &drive;
        }
        let legs: Vec<LegId> = LegId::ALL
            .into_iter()
            .filter(|l| state.legs[l.index()].step_detected)
            .collect();
        if detected.is_none() && !legs.is_empty() {
            let x = legs
                .iter()
                .map(|l| plant.wheel_centre(*l).x)
                .fold(f64::INFINITY, f64::min);
            detected = Some((k as f64 * dt, legs, x));
            cmd = &brake;
        }
        let targets = control.step(&state, cmd, dt);
        plant.set_targets(&targets.legs);
        plant.step();
    }
    let (t, legs, x) = detected.expect("the step was never detected");
    assert!(
        legs.iter().all(|l| l.is_front()),
        "detected on {legs:?} at {t:.2} s"
    );
    // Detected with the wheel rim at the face, not before (ground truth, for the test only).
    let at_face = face_x - c.wheel.radius_m;
    assert!(
        (x - at_face).abs() < 0.01,
        "detected at {t:.2} s with the wheel centre at x = {x:.4}, face contact at {at_face:.4}"
    );
    // Braked after detection: the robot stands at the face, the wheels on the ground.
    let truth = plant.truth();
    assert_eq!(truth.terrain_contacts, 0);
    for leg in [LegId::Leg1, LegId::Leg2] {
        let w = plant.wheel_centre(leg);
        assert!(
            w.z < c.wheel.radius_m + 0.01 && w.x < face_x,
            "{leg} at {w}"
        );
    }
}
