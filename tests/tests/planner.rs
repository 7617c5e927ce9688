//! The gait planner core on states it is handed directly.
#![allow(clippy::unwrap_used)]

use hwlv_cores::planner::GaitPlanner;
use hwlv_cores::sensing::Sensing;
use hwlv_model::Config;
use hwlv_protocol::Phase;
use hwlv_sim::{Plant, Terrain};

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

/// A planner restored from a snapshot taken mid-climb (the first leg pressing the face) plans
/// exactly as the one that went on: the snapshot holds every part of its state. After a gap
/// (the planner was down while the robot held) its clock does not count the gap: it plans on
/// the next state as the one that went on would have a tick later.
#[test]
fn a_planner_restored_mid_climb_plans_as_the_one_that_went_on() {
    use hwlv_cores::leg_control::{CommandPairing, LegControl};
    use hwlv_shells::direct::TargetDelay;
    let c = Config::default();
    let mut plant = Plant::new(
        &c,
        &Terrain::with_step(c.terrain.ground_size_m, 0.5, 0.08, 2.0),
    )
    .unwrap();
    let mut sensing = Sensing::new(&c);
    let mut planner = GaitPlanner::new(&c).unwrap();
    let mut control = LegControl::new(&c);
    let mut pairing = CommandPairing::default();
    let mut delay = TargetDelay::default();
    let dt = plant.time_step_s();
    let mut climbing_ticks = 0;
    while climbing_ticks < 300 {
        let s = sensing.step(&plant.sensors());
        let (cmds, _) = planner.step(&s);
        pairing.push_state(s);
        pairing.push_commands(cmds);
        let (s, cmds) = pairing.answerable().unwrap();
        let t = control.step(&s, &cmds, dt);
        plant.set_targets(&delay.push(t.legs.clone()));
        plant.step();
        assert!(plant.sim_time_ns() < 60_000_000_000, "no climb by 60 s");
        if planner.phase() == Phase::Climbing {
            climbing_ticks += 1;
        }
    }
    let snapshot = planner.snapshot();
    let mut restored = GaitPlanner::restore(&c, &snapshot).unwrap();
    let mut after_gap = GaitPlanner::restore(&c, &snapshot).unwrap();
    let mut reference = planner.clone();
    // The next state, and the same state 2 s later (the planner was down, the robot held).
    let s = sensing.step(&plant.sensors());
    let mut later = s.clone();
    later.header.sim_time_ns += 2_000_000_000;
    let (expected, _) = reference.step(&s);
    let (resumed, status) = after_gap.step(&later);
    assert_eq!(resumed.legs, expected.legs);
    assert_eq!(after_gap.phase(), Phase::Climbing);
    let event = status.event.unwrap();
    assert!(
        event.contains("restarted") && event.contains("climbing resumed"),
        "{event}"
    );
    // The same gap without a restart: the planner's inputs went stale (sensing stalled, or its
    // link was cut, while the robot held). The gap is a hold too, and it is noted.
    let mut blind = planner.clone();
    let (resumed, status) = blind.step(&later);
    assert_eq!(resumed.legs, expected.legs);
    assert_eq!(blind.phase(), Phase::Climbing);
    let event = status.event.unwrap();
    assert!(
        event.contains("no sensing state for 2.001 s")
            && event.contains("resumed where it stopped"),
        "{event}"
    );
    // A gap within planner.input_stale_s is a lost state or two: time goes on, nothing noted.
    let mut short = planner.clone();
    let mut soon = s.clone();
    soon.header.sim_time_ns += 20_000_000;
    let (_, status) = short.step(&soon);
    assert!(status.event.is_none(), "{:?}", status.event);
    // Tick for tick with the one that went on, through the rest of the climb of the leg.
    for _ in 0..3000 {
        let s = sensing.step(&plant.sensors());
        let (a, sa) = planner.step(&s);
        let (b, sb) = restored.step(&s);
        assert_eq!(a.legs, b.legs, "at {} ns", s.header.sim_time_ns);
        assert_eq!((sa.phase, sa.lifted_leg), (sb.phase, sb.lifted_leg));
        pairing.push_state(s);
        pairing.push_commands(a);
        let (s, cmds) = pairing.answerable().unwrap();
        let t = control.step(&s, &cmds, dt);
        plant.set_targets(&delay.push(t.legs.clone()));
        plant.step();
    }
    assert_ne!(
        planner.phase(),
        Phase::Climbing,
        "the test reached past the climb"
    );
}
