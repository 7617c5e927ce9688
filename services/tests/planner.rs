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

/// The drives' watchdog (joint targets stopped arriving) puts the planner in a safe hold: every
/// leg held and braked, its clock standing still; when targets come again it resumes the phase
/// it suspended, with the time it had left, and a failure during the hold is not undone.
#[test]
fn a_watchdog_hold_suspends_the_phase_and_resumes_it_where_it_stopped() {
    let c = Config::default();
    let mut plant = Plant::new(&c, &Terrain::flat(c.terrain.ground_size_m)).unwrap();
    let mut sensing = Sensing::new(&c);
    let mut planner = GaitPlanner::new(&c).unwrap();
    let mut state = sensing.step(&plant.sensors());
    let mut at = |ms: u64, holding: bool| {
        state.header.seq += 1;
        state.header.sim_time_ns = ms * 1_000_000;
        state.drives_holding = holding;
        state.clone()
    };
    planner.step(&at(0, false));
    let (driving, _) = planner.step(&at(1, false));
    assert_eq!(planner.phase(), Phase::Driving);
    let (held, status) = planner.step(&at(2, true));
    assert_eq!(planner.phase(), Phase::SafeHold);
    assert!(held
        .legs
        .iter()
        .all(|c| *c == hwlv_protocol::LegCommand::Hold));
    let event = status.event.unwrap();
    assert!(
        event.contains("watchdog") && event.contains("driving suspended"),
        "{event}"
    );
    for ms in 3..300 {
        planner.step(&at(ms, true));
    }
    assert_eq!(planner.phase(), Phase::SafeHold);
    let (resumed, status) = planner.step(&at(300, false));
    assert_eq!(planner.phase(), Phase::Driving);
    assert_eq!(
        resumed.legs, driving.legs,
        "the same commands as before the hold"
    );
    let event = status.event.unwrap();
    assert!(event.contains("resumed after 0.298 s"), "{event}");

    // A tilt during the hold fails the climb, and the end of the hold does not undo it.
    planner.step(&at(301, true));
    assert_eq!(planner.phase(), Phase::SafeHold);
    let mut tipped = at(302, true);
    tipped.pitch_rad = 1.5 * c.planner.max_tilt_deg.to_radians();
    planner.step(&tipped);
    assert_eq!(planner.phase(), Phase::Failed);
    planner.step(&at(303, false));
    assert_eq!(planner.phase(), Phase::Failed);
}
