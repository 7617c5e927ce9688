//! The gait planner core on states it is handed directly.
#![allow(clippy::unwrap_used)]

use hwlv_protocol::Phase;
use hwlv_services::planner::GaitPlanner;
use hwlv_services::sensing::Sensing;
use hwlv_sim::{Config, Plant, Terrain};

/// A chassis tilted past `planner.max_tilt_deg` (IMU roll or pitch) is a fall in any phase:
/// the planner fails safe and names the tilt, rather than carry on (or report the climb done).
#[test]
fn a_tipped_chassis_fails_the_climb_and_says_why() {
    let c = Config::default();
    let mut plant = Plant::new(&c, &Terrain::flat(c.terrain.ground_size_m)).unwrap();
    let mut sensing = Sensing::new(&c);
    let mut planner = GaitPlanner::new(&c).unwrap();
    let mut state = sensing.step(&plant.sensors());
    // Level: it drives.
    planner.step(&state);
    assert_eq!(planner.phase(), Phase::Driving);
    let limit = c.planner.max_tilt_deg.to_radians();
    // Just inside the limit: still driving.
    state.header.seq += 1;
    state.pitch_rad = 0.99 * limit;
    planner.step(&state);
    assert_eq!(planner.phase(), Phase::Driving);
    // Past it, either way and on either axis.
    for (roll, pitch) in [(0.0, 1.01 * limit), (-1.01 * limit, 0.0)] {
        let mut p = GaitPlanner::new(&c).unwrap();
        p.step(&state);
        let mut tipped = state.clone();
        tipped.header.seq += 1;
        tipped.roll_rad = roll;
        tipped.pitch_rad = pitch;
        p.step(&tipped);
        assert_eq!(p.phase(), Phase::Failed);
        let why = p.failure().unwrap();
        assert!(
            why.contains("tipped") && why.contains("max_tilt_deg"),
            "{why}"
        );
    }
}
