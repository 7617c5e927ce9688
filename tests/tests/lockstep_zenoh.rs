//! The services over zenoh in lockstep, four sessions peer to peer on loopback: the same gait as
//! the direct loop of the same cores, event for event, at the same sim times.
#![allow(clippy::unwrap_used)]

use std::time::Duration;

use hwlv_cores::logger::Logger;
use hwlv_model::Config;
use hwlv_protocol::RobotId;
use hwlv_shells::clock::Clock;
use hwlv_shells::direct::run_direct;
use hwlv_shells::in_process::{run_in_process, InProcess, Interrupt};
use hwlv_shells::recording::{open_recorder, RecordingLogger};
use hwlv_sim::Terrain;
use hwlv_viewer::{FileMode, Sink};

/// The services over zenoh in one process, within `bound_s` seconds of wall time.
async fn in_process(
    c: &Config,
    terrain: &Terrain,
    seconds: f64,
    clock: Clock,
    logger: Option<RecordingLogger>,
    faults: &hwlv_shells::wire::FaultLayer,
    bound_s: u64,
) -> (
    hwlv_shells::report::RunReport,
    hwlv_cores::logger::LoggerCounts,
) {
    tokio::time::timeout(
        Duration::from_secs(bound_s),
        run_in_process(
            c,
            c,
            terrain,
            InProcess::new(seconds, clock),
            logger,
            &Interrupt::new(),
            faults,
        ),
    )
    .await
    .expect("the run finished in time")
    .unwrap()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn distributed_lockstep_matches_the_direct_loop() {
    let c = Config::default();
    let terrain = Terrain::with_step(c.terrain.ground_size_m, 0.5, 0.08, 2.0);
    let seconds = 6.0;
    let t0 = std::time::Instant::now();
    let direct = run_direct(&c, &c, &terrain, seconds, 0.0).unwrap().report;
    let direct_wall = t0.elapsed().as_secs_f64();
    let robot = RobotId::new(c.robot.id.clone()).unwrap();
    let dir = std::env::temp_dir().join(format!("hwlv-lockstep-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let rrd = dir.join("lockstep.rrd");
    let recorder = open_recorder(
        &c,
        &robot,
        &terrain,
        &[Sink::File(rrd.clone(), FileMode::Replace)],
    )
    .unwrap();
    let (report, logged) = in_process(
        &c,
        &terrain,
        seconds,
        Clock::lockstep(Duration::from_millis(500)),
        Some(Logger::new(robot.clone(), Some(recorder))),
        &None,
        240,
    )
    .await;
    // The logger received every tick's messages.
    for stream in [
        hwlv_protocol::Stream::PlantSensors,
        hwlv_protocol::Stream::PlantTruth,
        hwlv_protocol::Stream::SensingState,
        hwlv_protocol::Stream::LegCommands,
        hwlv_protocol::Stream::JointTargets,
    ] {
        assert!(
            logged.of(stream) >= report.ticks,
            "{stream:?}: {} of {} ticks; {logged:?}",
            logged.of(stream),
            report.ticks
        );
    }
    assert!(logged.of(hwlv_protocol::Stream::PlannerStatus) >= report.ticks / 20);
    assert_eq!((logged.refused, logged.dropped), (0, 0));
    // The recording has every tick, and what the logger received per stream.
    let rec = hwlv_viewer::inspect(&rrd, false).unwrap();
    assert!(rec.complete);
    let layout = hwlv_viewer::Layout::new(robot);
    assert_eq!(rec.entities[&layout.chassis()].rows, report.ticks);
    assert_eq!(rec.received, logged.received);
    std::fs::remove_dir_all(&dir).ok();
    assert_eq!(
        report.missed_ticks, 0,
        "lockstep must not miss ticks on loopback"
    );
    assert_eq!(report.ticks, direct.ticks);
    let ticks = |r: &hwlv_shells::report::RunReport| -> Vec<(u64, hwlv_protocol::Phase)> {
        r.phases
            .iter()
            .map(|p| ((p.t_s * 1e3).round() as u64, p.phase))
            .collect()
    };
    let direct_phases = ticks(&direct);
    let distributed = ticks(&report);
    assert!(direct_phases.len() >= 3, "{direct_phases:?}");
    assert_eq!(distributed, direct_phases, "same phases at the same ticks");
    eprintln!(
        "lockstep over zenoh: {} ticks in {:.2} s wall ({:.2}× real time); direct loop {:.2} s ({:.2}× real time); overhead {:.2}×",
        report.ticks,
        report.wall_time_s,
        report.sim_time_s / report.wall_time_s,
        direct_wall,
        seconds / direct_wall,
        report.wall_time_s / direct_wall
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_short_realtime_run_keeps_wall_clock_pace() {
    let c = Config::default();
    let terrain = Terrain::with_step(c.terrain.ground_size_m, 0.5, 0.08, 2.0);
    let seconds = 2.0;
    let (report, logged) = in_process(
        &c,
        &terrain,
        seconds,
        Clock::Realtime,
        Some(Logger::new(RobotId::new(c.robot.id.clone()).unwrap(), None)),
        &None,
        60,
    )
    .await;
    assert_eq!(report.ticks, 2000);
    // Wall-clock pace: not faster than real time, and not far behind it.
    assert!(
        report.wall_time_s >= 0.98 * seconds && report.wall_time_s < 1.5 * seconds,
        "{} s of wall time for {seconds} s",
        report.wall_time_s
    );
    // The robot is driving towards the step with the services in the loop.
    assert_eq!(report.final_phase, hwlv_protocol::Phase::Driving);
    assert!(
        logged.of(hwlv_protocol::Stream::JointTargets) > 1000,
        "{logged:?}"
    );
    eprintln!(
        "realtime: {} ticks in {:.2} s wall, {} ticks without fresh targets ({:.1}%)",
        report.ticks,
        report.wall_time_s,
        report.missed_ticks,
        100.0 * report.missed_ticks as f64 / report.ticks as f64
    );
}

/// The plant starts when leg control answers its first reading; leg control holds the legs on
/// that first answer (no commands came before it), but gives it only once the planner has
/// answered the same reading. A planner that comes up late therefore delays the start, and no
/// tick of the run waits for it past the plant's bound.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_planner_that_starts_late_costs_no_tick() {
    use hwlv_shells::clock::run_plant;
    use hwlv_shells::shell::{start_leg_control, start_planner, start_sensing};
    let c = Config::default();
    let robot = RobotId::new(c.robot.id.clone()).unwrap();
    let terrain = Terrain::flat(c.terrain.ground_size_m);
    let mut sessions = hwlv_shells::net::open_loopback_mesh(4, Default::default())
        .await
        .unwrap()
        .into_iter();
    let mut next = || sessions.next().unwrap();
    let (plant_s, sensing_s, planner_s, control_s) = (next(), next(), next(), next());
    let (stop_tx, stop_rx) = tokio::sync::watch::channel(false);
    let sensing = start_sensing(&sensing_s, &c, &robot, &None, stop_rx.clone())
        .await
        .unwrap();
    let control = start_leg_control(&control_s, &c, &robot, &None, stop_rx.clone(), None)
        .await
        .unwrap();
    let max_wait = Duration::from_millis(200);
    let plant = {
        let (c, terrain) = (c.clone(), terrain.clone());
        tokio::spawn(async move {
            let r = run_plant(
                &plant_s,
                &c,
                &terrain,
                1.0,
                Clock::lockstep(max_wait),
                &Interrupt::new(),
                &None,
                hwlv_shells::clock::Progress::Off,
            )
            .await;
            (r, plant_s)
        })
    };
    // Until well after the plant has stopped waiting for a recorder (there is none), longer
    // than several of its bounds.
    tokio::time::sleep(hwlv_shells::wire::RECORDER_WAIT + Duration::from_millis(1500)).await;
    let planner = start_planner(&planner_s, &c, &robot, &None, stop_rx.clone(), None)
        .await
        .unwrap();
    let (report, plant_s) = tokio::time::timeout(Duration::from_secs(120), plant)
        .await
        .expect("the run finished in time")
        .unwrap();
    let report = report.unwrap();
    let _ = stop_tx.send(true);
    for t in [sensing, control, planner] {
        let _ = tokio::time::timeout(Duration::from_secs(2), t).await;
    }
    for s in [plant_s, sensing_s, planner_s, control_s] {
        s.close().await.unwrap();
    }
    assert_eq!(report.ticks, 1000);
    assert_eq!(report.missed_ticks, 0, "{report:?}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn dropped_joint_targets_cost_one_missed_tick_each() {
    // 5% of leg control's joint targets dropped by the seeded fault layer: each lost answer is
    // one tick on the last targets (known lost at once when the next answer arrives, after a
    // barrier's round trip when that one is lost too), counted, and the run goes on.
    let c = Config::default();
    let terrain = Terrain::with_step(c.terrain.ground_size_m, 0.5, 0.08, 2.0);
    let faults = hwlv_shells::faults::Faults::from_toml(
        "seed = 3\n[[rule]]\nstream = \"control/joint_targets\"\ndrop = 0.05\n",
        "test",
    )
    .unwrap();
    let faults = Some(std::sync::Arc::new(faults));
    let (report, _) = in_process(
        &c,
        &terrain,
        2.0,
        Clock::lockstep(Duration::from_millis(50)),
        None,
        &faults,
        120,
    )
    .await;
    assert_eq!(report.ticks, 2000);
    let (stream, count) = report.faults[0];
    assert_eq!(stream, hwlv_protocol::Stream::JointTargets);
    assert!((60..=140).contains(&count.dropped), "{count:?}");
    // Answers dropped at start-up (before the first tick) are not ticks.
    assert!(
        report.missed_ticks <= count.dropped && report.missed_ticks + 3 >= count.dropped,
        "{} missed ticks for {count:?}",
        report.missed_ticks
    );
    eprintln!(
        "5% joint targets dropped: {} of 2000 ticks missed, {count:?}, {:.2} s wall",
        report.missed_ticks, report.wall_time_s
    );
}

/// The robot starts as `hwlv climb` starts it: front wheels 0.3 m before the face.
fn climb_terrain(c: &Config, height: f64) -> Terrain {
    Terrain::step_ahead(c, height, 0.3)
}

fn fault_file(text: &str) -> hwlv_shells::wire::FaultLayer {
    Some(std::sync::Arc::new(
        hwlv_shells::faults::Faults::from_toml(text, "test").unwrap(),
    ))
}

fn drop_on(stream: &str, p: f64, seed: u64) -> hwlv_shells::wire::FaultLayer {
    fault_file(&format!(
        "seed = {seed}\n[[rule]]\nstream = \"{stream}\"\ndrop = {p}\n"
    ))
}

/// The same 8 s lockstep run (four services, no logger) twice, each under the faults `faults`
/// makes.
async fn twice(
    c: &Config,
    terrain: &Terrain,
    faults: impl Fn() -> hwlv_shells::wire::FaultLayer,
) -> Vec<hwlv_shells::report::RunReport> {
    let mut runs = Vec::new();
    for _ in 0..2 {
        let lockstep = Clock::lockstep(Duration::from_millis(500));
        let (r, _) = in_process(c, terrain, 8.0, lockstep, None, &faults(), 300).await;
        runs.push(r);
    }
    runs
}

/// A run's phase events at their sim times, ms.
fn phases(r: &hwlv_shells::report::RunReport) -> Vec<(u64, String)> {
    r.phases
        .iter()
        .map(|p| ((p.t_s * 1e3).round() as u64, p.event.clone()))
        .collect()
}

/// A whole climb in lockstep (four services, no logger) under `faults`, which must succeed:
/// all four legs on the step, and on ground truth the margin on three legs, no fall (the
/// chassis never below 0.25 m), links on the terrain on under 2% of ticks. `what` names it.
async fn climb_under(
    c: &Config,
    terrain: &Terrain,
    faults: &hwlv_shells::wire::FaultLayer,
    what: &str,
) -> hwlv_shells::report::RunReport {
    let (r, _) = in_process(
        c,
        terrain,
        200.0,
        Clock::lockstep(Duration::from_millis(500)),
        None,
        faults,
        1200,
    )
    .await;
    assert_eq!(r.failure(true), None, "{what}: {:?}", r.phases);
    assert_eq!(r.legs_climbed, 4, "{what}");
    let m = r.metrics;
    let mos = m.min_mos_m.unwrap();
    assert!(mos >= c.planner.min_mos_m, "{what}: MoS {mos}");
    assert!(m.min_chassis_z_m > 0.25, "{what}: chassis down to {m:?}");
    assert!(m.non_wheel_contact_ticks * 50 < r.ticks, "{what}: {m:?}");
    r
}

/// RELIABILITY.md, test 1: a fifth of the messages of one stream lost at random, each stream in
/// turn, and the 0.16 m climb (twice the wheel diameter) still succeeds in lockstep, judged on
/// ground truth. A lost reading or lost targets cost their tick (the plant keeps its last
/// targets), lost commands are held by leg control, a lost status costs nothing; a lockstep
/// barrier finds every loss in one round trip, so the run stays fast.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_fifth_of_each_stream_dropped_in_turn_and_the_robot_still_climbs() {
    let c = Config::default();
    let terrain = climb_terrain(&c, 0.16);
    let mut rows = Vec::new();
    for (stream, missed_per_drop) in [
        ("plant/sensors", 1),
        ("control/joint_targets", 1),
        ("planner/leg_commands", 0),
        ("planner/status", 0),
    ] {
        let r = climb_under(&c, &terrain, &drop_on(stream, 0.2, 11), stream).await;
        let (s, count) = r.faults[0];
        assert_eq!(s.suffix(), stream);
        // About a fifth of what the stream carried (status: on change and at 50 Hz).
        let sent = if stream == "planner/status" {
            r.ticks / 20
        } else {
            r.ticks
        };
        let share = count.dropped as f64 / sent as f64;
        assert!(
            (0.17..0.24).contains(&share),
            "{stream}: {count:?} of {sent}"
        );
        // Each lost reading or lost targets is one missed tick (a few dropped while the plant
        // waited for its first answer are not ticks); nothing else misses one.
        let expected = missed_per_drop * count.dropped;
        assert!(
            r.missed_ticks <= expected && r.missed_ticks + 5 >= expected,
            "{stream}: {} missed ticks for {count:?}",
            r.missed_ticks
        );
        let mos = r.metrics.min_mos_m.unwrap_or_default();
        rows.push(format!(
            "| 20% of {stream} | {} dropped | {} missed ticks | {} barriers | MoS {mos:.3} m | \
             {:.1} s sim in {:.1} s wall |",
            count.dropped, r.missed_ticks, r.barriers, r.sim_time_s, r.wall_time_s
        ));
    }
    eprintln!("{}", rows.join("\n"));
}

/// RELIABILITY.md, test 2: one frame in a thousand of every stream with a byte flipped. Each
/// fails its checksum at every receiver and is refused as corrupt; nothing else is lost (no
/// genuine message dropped as stale behind a corrupted sequence number), and the climb succeeds.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn corrupted_frames_are_refused_and_nothing_else_is_lost() {
    use hwlv_protocol::Stream as S;
    let c = Config::default();
    let terrain = climb_terrain(&c, 0.08);
    let faults = fault_file("seed = 5\n[[rule]]\nstream = \"*\"\ncorrupt = 0.001\n");
    let r = climb_under(&c, &terrain, &faults, "0.1% of every stream corrupted").await;
    let corrupted = |stream: S| {
        r.faults
            .iter()
            .find(|(s, _)| *s == stream)
            .map_or(0, |(_, n)| n.corrupted)
    };
    // Without the logger: sensing reads the readings, the planner and leg control the state,
    // leg control the commands, the plant the targets and the status; nobody the truth.
    let expected = corrupted(S::PlantSensors)
        + 2 * corrupted(S::SensingState)
        + corrupted(S::LegCommands)
        + corrupted(S::JointTargets)
        + corrupted(S::PlannerStatus);
    assert!(expected > 100, "{:?}", r.faults);
    let refused: u64 = r.inputs.values().map(|i| i.refused.total()).sum();
    assert_eq!(refused, expected, "{:?}", r.inputs);
    let checksum: u64 = r
        .inputs
        .values()
        .map(|i| i.refused.of("corrupted frame (checksum)"))
        .sum();
    // A flipped bit in the magic or the version is refused as not a frame of this protocol.
    assert!(checksum * 10 > 9 * expected, "{:?}", r.inputs);
    for (service, i) in &r.inputs {
        assert_eq!(i.dropped(), 0, "{service}: {i:?}");
    }
    eprintln!(
        "0.1% corrupted: {expected} corrupted frames received, {checksum} refused by their \
         checksum, {} missed ticks, {:.1} s sim in {:.1} s wall",
        r.missed_ticks, r.sim_time_s, r.wall_time_s
    );
}

/// A lockstep run with faults is reproducible: the same fault file, the same run, tick for
/// tick, however late the answers come (barriers sent differ from run to run; outcomes do not).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_lockstep_run_with_faults_is_the_same_every_time() {
    let c = Config::default();
    let terrain = Terrain::with_step(c.terrain.ground_size_m, 0.5, 0.08, 2.0);
    let runs = twice(&c, &terrain, || drop_on("*", 0.2, 5)).await;
    let (a, b) = (&runs[0], &runs[1]);
    assert!(a.phases.len() >= 3, "{:?}", a.phases);
    assert!(a.missed_ticks > 1000, "{}", a.missed_ticks);
    assert_eq!(phases(a), phases(b));
    assert_eq!(a.missed_ticks, b.missed_ticks);
    assert_eq!(a.metrics, b.metrics, "the same ground truth");
    assert_eq!(a.faults, b.faults);
    eprintln!(
        "20% of every stream dropped, twice: {} missed ticks each, {} and {} barriers",
        a.missed_ticks, a.barriers, b.barriers
    );
}

/// RELIABILITY.md, test 2: the joint targets cut for 300 ms of sim time in the middle of the
/// first single-leg climb. The drives' watchdog holds the servos and brakes the wheels after
/// `servo.watchdog_s`, the planner sees it in the readings and holds safely with its clock
/// stopped, and resumes the climb where it stopped when targets arrive again; the climb then
/// succeeds, judged on ground truth.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_outage_of_joint_targets_mid_lift_holds_safely_then_the_climb_succeeds() {
    use hwlv_protocol::Phase;
    let c = Config::default();
    let terrain = climb_terrain(&c, 0.12);
    // Where the first lift climbs, from the direct loop of the same cores.
    let direct = run_direct(&c, &c, &terrain, 40.0, 0.0).unwrap().report;
    let climb = direct
        .phases
        .iter()
        .find(|p| p.phase == Phase::Climbing)
        .expect("a climb in the first 40 s")
        .clone();
    let end = direct
        .phases
        .iter()
        .find(|p| p.phase == Phase::EndOfStep && p.leg == climb.leg)
        .expect("its end of step");
    let start = ((climb.t_s + end.t_s) / 2.0 * 1e3).round() / 1e3;
    let faults = fault_file(&format!(
        "seed = 1\n[[rule]]\nstream = \"control/joint_targets\"\noutages = [[{start}, 0.3]]\n"
    ));
    let r = climb_under(&c, &terrain, &faults, "the outage").await;
    // Every target of the 300 ms lost, each its tick on the last targets.
    let (_, count) = r.faults[0];
    assert!((299..=301).contains(&count.dropped), "{count:?}");
    assert_eq!(r.missed_ticks, count.dropped);
    // The hold: entered one watchdog time into the outage, with the climbing leg lifted, and
    // left when targets came again, the climb resumed.
    let hold = r
        .phases
        .iter()
        .position(|p| p.phase == Phase::SafeHold)
        .expect("a safe hold");
    let (held, resumed) = (&r.phases[hold], &r.phases[hold + 1]);
    assert_eq!(held.leg, climb.leg);
    assert!(held.event.contains("climbing suspended"), "{}", held.event);
    let entered = held.t_s - start;
    assert!(
        entered >= c.servo.watchdog_s && entered < c.servo.watchdog_s + 0.005,
        "held {entered} s into the outage"
    );
    assert_eq!(resumed.phase, Phase::Climbing, "{resumed:?}");
    assert!(resumed.event.contains("resumed"), "{}", resumed.event);
    let held_s = resumed.t_s - held.t_s;
    assert!(
        (0.3 - c.servo.watchdog_s..0.3 - c.servo.watchdog_s + 0.005).contains(&held_s),
        "held {held_s} s"
    );
    // (The margin on three legs, checked by `climb_under`, covers the held stance.)
    let mos = r.metrics.min_mos_m.unwrap_or_default();
    eprintln!(
        "| 300 ms outage of control/joint_targets at {start} s ({:?} climbing) | {} dropped | \
         {} missed ticks | held {held_s:.3} s from {:.3} s | MoS {mos:.3} m | {:.1} s sim in \
         {:.1} s wall |",
        climb.leg, count.dropped, r.missed_ticks, held.t_s, r.sim_time_s, r.wall_time_s
    );
}

/// RELIABILITY.md, delays: messages held back in sim time (jitter on the planner's commands and
/// status, readings and joint targets held behind the next one) cost the ticks they are late
/// for and arrive after newer ones, which the receivers then drop as stale: nothing runs out of
/// order. Lockstep keeps it reproducible: two runs, tick for tick the same.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn delayed_and_reordered_messages_are_late_never_out_of_order() {
    let c = Config::default();
    let terrain = climb_terrain(&c, 0.08);
    let text = "seed = 4\n\
         [[rule]]\nstream = \"planner/leg_commands\"\njitter_ms = 3.0\n\
         [[rule]]\nstream = \"planner/status\"\ndelay_ms = 2.0\njitter_ms = 5.0\n\
         [[rule]]\nstream = \"plant/sensors\"\nreorder = 0.05\n\
         [[rule]]\nstream = \"control/joint_targets\"\nreorder = 0.05\n";
    let runs = twice(&c, &terrain, || fault_file(text)).await;
    let r = &runs[0];
    let count = |s: &str| r.faults.iter().find(|(k, _)| k.suffix() == s).unwrap().1;
    let (commands, readings, targets) = (
        count("planner/leg_commands"),
        count("plant/sensors"),
        count("control/joint_targets"),
    );
    // Jitter in [0, 3) ms: every command held one to three ticks (to the first publication
    // at or after its release).
    let share = commands.delayed as f64 / r.ticks as f64;
    assert!(share > 0.9, "{commands:?} of {} ticks", r.ticks);
    for (what, c) in [("readings", readings), ("targets", targets)] {
        let share = c.reordered as f64 / r.ticks as f64;
        assert!((0.04..0.06).contains(&share), "{what}: {c:?}");
    }
    // A command one tick late still pairs (state k+1 takes the commands of state k, which come
    // out with those of k+1); one later than that is made up for by the one before it (held),
    // never taken late.
    assert!(
        r.held_commands * 10 > commands.delayed * 3 && r.held_commands < commands.delayed,
        "{} held for {commands:?}",
        r.held_commands
    );
    // A reading held behind the next reached sensing after it: dropped as stale, its tick
    // missed; so for joint targets at the plant.
    let stale = |who: &str| r.inputs[who].stale;
    for (who, c) in [("sensing", readings), ("plant", targets)] {
        assert!(
            stale(who) <= c.reordered && stale(who) * 10 >= c.reordered * 9,
            "{who}: {:?} for {c:?}",
            r.inputs[who]
        );
    }
    assert!(
        r.missed_ticks >= readings.reordered,
        "{} missed",
        r.missed_ticks
    );
    // The same run twice.
    let b = &runs[1];
    assert!(r.phases.len() >= 3, "{:?}", r.phases);
    assert_eq!(phases(r), phases(b));
    assert_eq!(r.missed_ticks, b.missed_ticks);
    // (Leg control counts on until it is stopped, after the plant's last tick: the readings
    // still in flight then (two in lockstep), whose commands may be held back, are answered or
    // not, as the stop comes. The ticks the plant stepped are the same, as the ground truth
    // below says.)
    assert!(
        r.held_commands.abs_diff(b.held_commands) <= 3,
        "{} and {} held",
        r.held_commands,
        b.held_commands
    );
    assert_eq!(r.metrics, b.metrics, "the same ground truth");
    assert_eq!(r.faults, b.faults);
    eprintln!(
        "| delays and reordering, 8 s | commands {} delayed, status {} delayed, readings {} and \
         targets {} reordered | {} missed ticks, {} held commands, {} stale holds | stale \
         dropped: sensing {}, plant {}, leg control {} | {:.1} s wall, then {:.1} s |",
        commands.delayed,
        count("planner/status").delayed,
        readings.reordered,
        targets.reordered,
        r.missed_ticks,
        r.held_commands,
        r.stale_holds,
        stale("sensing"),
        stale("plant"),
        stale("leg_control"),
        r.wall_time_s,
        b.wall_time_s
    );
}

/// In realtime the plant does not wait: the planner's commands cut for 300 ms go stale after
/// `control.command_stale_s`, and leg control holds the posture on its own (every wheel braked)
/// before the drives' watchdog would trip; when commands come again it drives on.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn realtime_stale_commands_make_leg_control_hold_before_the_watchdog() {
    use hwlv_protocol::Phase;
    let c = Config::default();
    let terrain = climb_terrain(&c, 0.08);
    let faults = fault_file(
        "seed = 1\n[[rule]]\nstream = \"planner/leg_commands\"\noutages = [[1.0, 0.3]]\n",
    );
    let (r, _) = in_process(&c, &terrain, 2.5, Clock::Realtime, None, &faults, 60).await;
    let (_, cut) = r.faults[0];
    assert!((295..=301).contains(&cut.dropped), "{cut:?}");
    // No newer commands tell that these are lost: each state waits command_stale_s for its
    // commands, then is answered holding the posture (the targets 10 ms behind meanwhile).
    assert!(
        r.stale_holds + 20 >= cut.dropped && r.stale_holds <= cut.dropped + 20,
        "{} stale holds, {} held, for {cut:?}",
        r.stale_holds,
        r.held_commands
    );
    // Leg control held in time: the drives never went on their watchdog, so the planner never
    // entered a safe hold, and it drives on.
    assert!(
        r.phases.iter().all(|p| p.phase != Phase::SafeHold),
        "{:?}",
        r.phases
    );
    assert_eq!(r.final_phase, Phase::Driving);
    assert!(r.metrics.min_chassis_z_m > 0.25);
    eprintln!(
        "realtime, leg commands cut 300 ms: {} dropped, {} held commands, {} stale holds, {} ticks \
         without fresh targets",
        cut.dropped, r.held_commands, r.stale_holds, r.missed_ticks
    );
}
