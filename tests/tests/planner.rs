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
/// The direct loop of the cores, stepped by hand, toward a 0.08 m step 0.5 m ahead.
struct Loop {
    plant: Plant,
    sensing: Sensing,
    control: hwlv_cores::leg_control::LegControl,
    pairing: hwlv_cores::leg_control::CommandPairing,
    delay: hwlv_shells::direct::TargetDelay,
}

impl Loop {
    fn new(c: &Config) -> Loop {
        Loop {
            plant: Plant::new(
                c,
                &Terrain::with_step(c.terrain.ground_size_m, 0.5, 0.08, 2.0),
            )
            .unwrap(),
            sensing: Sensing::new(c),
            control: hwlv_cores::leg_control::LegControl::new(c),
            pairing: Default::default(),
            delay: Default::default(),
        }
    }

    /// One tick with `planner` planning.
    fn tick(&mut self, planner: &mut GaitPlanner) {
        let s = self.state();
        let (cmds, _) = planner.step(&s);
        self.answer(s, cmds);
    }

    /// The sensing state of this tick's readings.
    fn state(&mut self) -> hwlv_protocol::SensingState {
        self.sensing.step(&self.plant.sensors())
    }

    /// The rest of the tick: leg control answers `s` (with the commands planned from the state
    /// before, as over zenoh) and the plant steps.
    fn answer(&mut self, s: hwlv_protocol::SensingState, cmds: hwlv_protocol::LegCommands) {
        self.pairing.push_state(s);
        self.pairing.push_commands(cmds);
        let (s, cmds) = self.pairing.answerable().unwrap();
        let t = self.control.step(&s, &cmds, self.plant.time_step_s());
        self.plant.set_targets(&self.delay.push(t.legs.clone()));
        self.plant.step();
    }

    /// A new loop and planner, stepped until the first leg has climbed (hybrid force control)
    /// for 300 ticks.
    fn mid_first_climb(c: &Config) -> (Loop, GaitPlanner) {
        let mut run = Loop::new(c);
        let mut planner = GaitPlanner::new(c).unwrap();
        let mut climbing_ticks = 0;
        while climbing_ticks < 300 {
            run.tick(&mut planner);
            assert!(run.plant.sim_time_ns() < 60_000_000_000, "no climb by 60 s");
            if planner.phase() == Phase::Climbing {
                climbing_ticks += 1;
            }
        }
        (run, planner)
    }
}

/// A planner started without a saved state in the middle of a climb (its predecessor died with
/// the first leg in the air) does not start over: it fails safe, lowers the leg that carries
/// nothing to the ground, and holds the robot on four wheels.
#[test]
fn a_fresh_planner_mid_climb_lowers_the_free_leg_and_holds() {
    let c = Config::default();
    let (mut run, planner) = Loop::mid_first_climb(&c);
    let free = planner.lifted().unwrap();
    let mut fresh = GaitPlanner::new(&c).unwrap();
    let weight = run.plant.model().total_weight_n();
    let mut observer = hwlv_cores::metrics::ClimbObserver::new(weight, c.planner.max_tilt_deg);
    for _ in 0..5000 {
        run.tick(&mut fresh);
        observer.observe(fresh.phase(), fresh.lifted(), &run.plant.truth());
    }
    assert_eq!(fresh.phase(), Phase::Failed);
    let why = fresh.failure().unwrap();
    assert!(
        why.contains("started without a saved state")
            && why.contains(&format!("{free} carries no load")),
        "{why}"
    );
    let truth = run.plant.truth();
    assert!(
        truth.legs.iter().all(|l| l.contact.is_some()),
        "all four wheels down: {:?}",
        truth
            .legs
            .iter()
            .map(|l| l.contact.is_some())
            .collect::<Vec<_>>()
    );
    let m = observer.metrics();
    assert_eq!(m.fall, None, "{m:?}");
    assert!(m.min_mos_m.unwrap() >= c.planner.min_mos_m, "{m:?}");
}

#[test]
fn a_planner_restored_mid_climb_plans_as_the_one_that_went_on() {
    let c = Config::default();
    let (mut run, mut planner) = Loop::mid_first_climb(&c);
    let snapshot = planner.snapshot();
    let mut restored = GaitPlanner::restore(&c, &snapshot).unwrap();
    let mut after_gap = GaitPlanner::restore(&c, &snapshot).unwrap();
    let mut reference = planner.clone();
    // The next state, and the same state 2 s later (the planner was down, the robot held).
    let s = run.state();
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
        let s = run.state();
        let (a, sa) = planner.step(&s);
        let (b, sb) = restored.step(&s);
        assert_eq!(a.legs, b.legs, "at {} ns", s.header.sim_time_ns);
        assert_eq!((sa.phase, sa.lifted_leg), (sb.phase, sb.lifted_leg));
        run.answer(s, a);
    }
    assert_ne!(
        planner.phase(),
        Phase::Climbing,
        "the test reached past the climb"
    );
}
