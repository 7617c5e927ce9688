//! The services over zenoh in lockstep, four sessions peer to peer on loopback: the same gait as
//! the direct loop of the same cores, event for event, at the same sim times.
#![allow(clippy::unwrap_used)]

use std::time::Duration;

use hwlv_protocol::RobotId;
use hwlv_services::distributed::{run_direct, run_in_process, Clock, Interrupt};
use hwlv_services::logger::{open_recorder, Logger};
use hwlv_sim::{Config, Terrain};
use hwlv_viewer::Sink;

/// The services over zenoh in one process, within `bound_s` seconds of wall time.
async fn in_process(
    c: &Config,
    terrain: &Terrain,
    seconds: f64,
    clock: Clock,
    logger: Option<Logger>,
    faults: &hwlv_services::distributed::FaultLayer,
    bound_s: u64,
) -> (
    hwlv_services::distributed::RunReport,
    hwlv_services::logger::LoggerCounts,
) {
    tokio::time::timeout(
        Duration::from_secs(bound_s),
        run_in_process(
            c,
            terrain,
            seconds,
            clock,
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
    let direct = run_direct(&c, &terrain, seconds, 0.0).unwrap().report;
    let direct_wall = t0.elapsed().as_secs_f64();
    let robot = RobotId::new(c.robot.id.clone()).unwrap();
    let dir = std::env::temp_dir().join(format!("hwlv-lockstep-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let rrd = dir.join("lockstep.rrd");
    let recorder = open_recorder(&c, &robot, &terrain, &[Sink::File(rrd.clone())]).unwrap();
    let (report, logged) = in_process(
        &c,
        &terrain,
        seconds,
        Clock::Lockstep {
            max_wait: Duration::from_millis(500),
        },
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
    let ticks = |r: &hwlv_services::distributed::RunReport| -> Vec<(u64, hwlv_protocol::Phase)> {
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
    use hwlv_services::distributed::{run_plant, start_leg_control, start_planner, start_sensing};
    let c = Config::default();
    let robot = RobotId::new(c.robot.id.clone()).unwrap();
    let terrain = Terrain::flat(c.terrain.ground_size_m);
    let mut sessions = hwlv_services::net::open_loopback_mesh(4)
        .await
        .unwrap()
        .into_iter();
    let mut next = || sessions.next().unwrap();
    let (plant_s, sensing_s, planner_s, control_s) = (next(), next(), next(), next());
    let (stop_tx, stop_rx) = tokio::sync::watch::channel(false);
    let sensing = start_sensing(&sensing_s, &c, &robot, &None, stop_rx.clone())
        .await
        .unwrap();
    let control = start_leg_control(&control_s, &c, &robot, &None, stop_rx.clone())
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
                Clock::Lockstep { max_wait },
                &Interrupt::new(),
                &None,
            )
            .await;
            (r, plant_s)
        })
    };
    // Until well after the plant has stopped waiting for a recorder (there is none), longer
    // than several of its bounds.
    tokio::time::sleep(hwlv_services::distributed::RECORDER_WAIT + Duration::from_millis(1500))
        .await;
    let planner = start_planner(&planner_s, &c, &robot, &None, stop_rx.clone())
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
    // one tick on the last targets (found at once when the next answer arrives, after the wait
    // bound when that one is lost too), counted, and the run goes on.
    let c = Config::default();
    let terrain = Terrain::with_step(c.terrain.ground_size_m, 0.5, 0.08, 2.0);
    let faults = hwlv_services::faults::Faults::from_toml(
        "seed = 3\n[[rule]]\nstream = \"control/joint_targets\"\ndrop = 0.05\n",
        "test",
    )
    .unwrap();
    let faults = Some(std::sync::Arc::new(faults));
    let (report, _) = in_process(
        &c,
        &terrain,
        2.0,
        Clock::Lockstep {
            max_wait: Duration::from_millis(50),
        },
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
