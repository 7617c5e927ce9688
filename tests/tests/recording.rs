//! The logger core recording a short run of the cores (no transport), read back through the
//! Rerun SDK: every entity of the layout is there, the chassis pose has a row per tick, the MoS
//! series is exactly what the planner published, and the phase log has every change. The
//! published support polygon runs counter-clockwise around itself (it is drawn as published).
#![allow(clippy::unwrap_used)]

use hwlv_cores::logger::Logger;
use hwlv_model::Config;
use hwlv_protocol as proto;
use hwlv_shells::direct::run_direct_observed;
use hwlv_shells::recording::open_recorder;
use hwlv_sim::Terrain;
use hwlv_viewer::{all_entity_paths, inspect, recording_id, FileMode, Layout, RecordError, Sink};

/// The default robot with a 0.08 m step 0.2 m ahead of its front wheels (detected within the
/// runs), and a fresh, empty directory named after `name`.
fn setup(name: &str) -> (Config, Terrain, proto::RobotId, std::path::PathBuf) {
    let c = Config::default();
    let terrain = Terrain::step_ahead(&c, 0.08, 0.2);
    let robot = proto::RobotId::new(c.robot.id.clone()).unwrap();
    let dir = std::env::temp_dir().join(format!("hwlv-{name}-{}", std::process::id()));
    std::fs::remove_dir_all(&dir).ok();
    std::fs::create_dir_all(&dir).unwrap();
    (c, terrain, robot, dir)
}

#[test]
fn a_recorded_run_reads_back_tick_for_tick() {
    let (c, terrain, robot, dir) = setup("recording");
    let path = dir.join("run.rrd");
    let recorder = open_recorder(
        &c,
        &robot,
        &terrain,
        &[Sink::File(path.clone(), FileMode::Replace)],
    )
    .unwrap();
    let mut logger = Logger::new(robot.clone(), Some(recorder));

    let mut published_mos = Vec::new();
    let mut changes = 0usize;
    let mut last = None;
    let run = run_direct_observed(&c, &c, &terrain, 9.0, 0.0, |tick| {
        let status = tick.status;
        // The support polygon goes out in order around it (counter-clockwise), as drawn.
        let poly = &status.support_polygon_m;
        for k in 0..poly.len() {
            let [a, b, c] = [0, 1, 2].map(|d| poly[(k + d) % poly.len()]);
            let cross = (b[0] - a[0]) * (c[1] - b[1]) - (b[1] - a[1]) * (c[0] - b[0]);
            assert!(
                poly.len() < 3 || cross > 0.0,
                "not counter-clockwise: {poly:?}"
            );
        }
        if let Some(m) = status.mos_m {
            published_mos.push((status.header.sim_time_ns as f64 * 1e-9, m));
        }
        if last != Some((status.phase, status.lifted_leg)) || status.event.is_some() {
            changes += 1;
        }
        last = Some((status.phase, status.lifted_leg));
        for (stream, msg) in tick.to_messages() {
            logger.on_payload(&stream.key(&robot), &proto::encode(&msg));
        }
    })
    .unwrap();
    let ticks = run.report.ticks;
    assert_eq!(ticks, 9000);
    let counts = logger.finish();
    assert_eq!(counts.recording_error, None);
    assert_eq!(counts.of(proto::Stream::PlantTruth), ticks);
    assert_eq!((counts.refused, counts.dropped), (0, 0));

    let i = inspect(&path, false).unwrap();
    assert!(i.complete);
    let layout = Layout::new(robot.clone());
    for entity in all_entity_paths(&layout) {
        let rows = i.entities.get(&entity);
        assert!(
            rows.is_some_and(|r| r.rows + r.static_rows > 0),
            "{entity} missing: {:?}",
            i.entities.keys().collect::<Vec<_>>()
        );
    }
    assert_eq!(i.entities[&layout.chassis()].rows, ticks);
    assert_eq!(
        i.entities[&layout.link(proto::LegId::Leg2, proto::Link::Wheel)].rows,
        ticks / u64::from(c.logger.scene_every_ticks)
    );
    // Readings of tick 0 come before the first step, the truth of the last tick after it.
    assert_eq!((i.first_tick, i.last_tick), (0, ticks as i64));
    assert!(!published_mos.is_empty());
    assert_eq!(
        i.mos_series, published_mos,
        "the MoS series is what the planner published"
    );
    assert_eq!(i.phases.len(), changes);
    assert!(
        i.phases.iter().any(|p| p.text.contains("step_detected")),
        "{:?}",
        i.phases
    );
    assert_eq!(i.received.get("plant/truth"), Some(&ticks));
    // The sensed F_z of a loaded wheel carries about a quarter of the weight.
    let fz = i.peak_forces["leg1"].fz_max_n;
    assert!(fz > 5.0 && fz < 60.0, "{fz}");
    std::fs::remove_dir_all(&dir).ok();
}

/// A logger restarted in the same run writes the next segment of the recording beside the
/// first, under its recording id, and the set reads back as one with the restart's gap named; a
/// new recording onto an existing file is refused and leaves the file as it was.
#[test]
fn a_restarted_logger_writes_a_segment_beside_the_recording_and_never_over_it() {
    let (c, terrain, robot, dir) = setup("segments");
    let path = dir.join("run.rrd");
    let open = |mode| open_recorder(&c, &robot, &terrain, &[Sink::File(path.clone(), mode)]);
    // The first logger records ticks up to 1500; the second (after a restart that missed
    // ticks 1501-1699) from 1700 on.
    let mut first = Some(Logger::new(
        robot.clone(),
        Some(open(FileMode::New).unwrap()),
    ));
    let mut second = None;
    let mut counts = Vec::new();
    run_direct_observed(&c, &c, &terrain, 3.0, 0.0, |tick| {
        let t = tick.status.header.sim_time_ns / 1_000_000;
        if t == 1501 {
            counts.push(first.take().unwrap().finish());
        }
        if t == 1700 {
            let recorder = open(FileMode::NextSegment).unwrap();
            assert_eq!(recorder.0.files(), [dir.join("run.1.rrd")]);
            second = Some(Logger::new(robot.clone(), Some(recorder)));
        }
        for logger in first.iter_mut().chain(second.iter_mut()) {
            for (stream, msg) in tick.to_messages() {
                logger.on_payload(&stream.key(&robot), &proto::encode(&msg));
            }
        }
    })
    .unwrap();
    counts.push(second.take().unwrap().finish());
    assert!(counts.iter().all(|c| c.recording_error.is_none()));

    let before = std::fs::read(&path).unwrap();
    match open(FileMode::New) {
        Err(e @ RecordError::Exists { .. }) => assert!(e.to_string().contains("run.rrd"), "{e}"),
        other => panic!("an existing recording was not refused: {:?}", other.err()),
    }
    assert_eq!(
        std::fs::read(&path).unwrap(),
        before,
        "the refusal touched the file"
    );
    assert!(!dir.join("run.2.rrd").exists());

    assert_eq!(
        recording_id(&path).unwrap(),
        recording_id(&dir.join("run.1.rrd")).unwrap()
    );
    let i = inspect(&path, false).unwrap();
    assert!(i.complete);
    let files: Vec<_> = i.segments.iter().map(|s| s.path.clone()).collect();
    assert_eq!(files, [path.clone(), dir.join("run.1.rrd")]);
    assert!(i.segments.iter().all(|s| s.complete));
    assert_eq!(i.gaps.len(), 1, "{:?}", i.gaps);
    let (from, to) = i.gaps[0];
    assert!(
        (1500..=1502).contains(&from) && (1698..=1700).contains(&to),
        "{:?}",
        i.gaps
    );
    let truth: u64 = counts.iter().map(|n| n.of(proto::Stream::PlantTruth)).sum();
    assert_eq!(i.received.get("plant/truth"), Some(&truth));
    assert_eq!(
        i.entities[&Layout::new(robot.clone()).chassis()].rows,
        truth
    );
    assert_eq!(i.bytes, i.segments.iter().map(|s| s.bytes).sum::<u64>());
    std::fs::remove_dir_all(&dir).ok();
}
