//! Each service as its own process (`hwlv service ...`), peers on loopback, every pair linked
//! explicitly (each listens on its own port and connects to the ones before it: no reliance on
//! gossip timing). The same gait as the direct loop of the same cores, at the same ticks; the
//! logger received every tick and, stopped by SIGINT, closed a recording with all of them.
#![allow(clippy::unwrap_used)]

use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use hwlv_model::Config;
use hwlv_shells::direct::run_direct;
use hwlv_sim::Terrain;

mod common;
use common::{free_port, Guard};

fn service(args: &[String]) -> Guard {
    Guard(
        Command::new(env!("CARGO_BIN_EXE_hwlv"))
            .arg("service")
            .args(args)
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap(),
    )
}

#[test]
fn five_processes_run_the_gait_of_the_direct_loop() {
    let eps = endpoints();
    let plant_ep = eps[0].clone();
    // Service k listens on eps[k] and connects to eps[..k] (the plant, eps[0], starts last).
    let others = start_chain(&eps, false);
    let dir = std::env::temp_dir().join(format!("hwlv-processes-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let rrd = dir.join("five.rrd");
    let mut logger_args = service_args(&eps, 4, "logger", true);
    // The logger draws the plant's terrain: it takes the same scenario flags.
    logger_args.extend(["--step-height", "0.08", "--out"].map(String::from));
    logger_args.push(rrd.to_str().unwrap().to_string());
    let mut logger = service(&logger_args);
    let seconds = 6.0;
    let t0 = Instant::now();
    let plant = plant_command(&plant_ep).output().unwrap();
    let wall = t0.elapsed();
    // Not a complete climb in 6 s: the plant reports the run and exits 1.
    assert_eq!(plant.status.code(), Some(1), "{plant:?}");
    let report: serde_json::Value = serde_json::from_slice(&plant.stdout).unwrap();
    assert_eq!(report["ticks"], 6000, "{report}");
    assert_eq!(
        report["missed_ticks"],
        0,
        "{report}\n{}",
        String::from_utf8_lossy(&plant.stderr)
    );

    // The same cores in one loop, on the same terrain.
    assert_direct_phases(&report);

    // SIGINT: the logger prints what it received.
    let pid = logger.0.id().to_string();
    Command::new("kill").args(["-INT", &pid]).status().unwrap();
    let deadline = Instant::now() + Duration::from_secs(10);
    while logger.0.try_wait().unwrap().is_none() && Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(50));
    }
    let out = std::mem::replace(&mut logger.0, Command::new("true").spawn().unwrap())
        .wait_with_output()
        .unwrap();
    assert!(out.status.success(), "{out:?}");
    let counts: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    for stream in [
        "plant/sensors",
        "plant/truth",
        "sensing/state",
        "planner/leg_commands",
        "control/joint_targets",
    ] {
        let n = counts["received"][stream].as_u64().unwrap_or(0);
        assert!(n >= 6000, "{stream}: {n}; {counts}");
    }
    assert_eq!(counts["refused"], 0);
    assert_eq!(counts["dropped"], 0);
    // After SIGINT the recording is closed and whole: a chassis pose for every tick.
    let o = Command::new(env!("CARGO_BIN_EXE_hwlv"))
        .args(["inspect", rrd.to_str().unwrap(), "--json"])
        .output()
        .unwrap();
    assert!(o.status.success(), "{o:?}");
    let rec: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(rec["complete"], true, "{rec}");
    assert_eq!(
        rec["entities"]["world/hwlv1/chassis"]["rows"], 6000,
        "{rec}"
    );
    assert_eq!(rec["received"], counts["received"], "{rec}");
    std::fs::remove_dir_all(&dir).ok();
    drop(others);
    eprintln!(
        "five processes: 6 s simulated in {:.2} s wall ({:.2}× real time, plant report {} s)",
        wall.as_secs_f64(),
        seconds / wall.as_secs_f64(),
        report["wall_time_s"]
    );
}

/// Bad payloads, made as a faulty or hostile peer would, on a key of the robot.
fn bad_payloads(stream: hwlv_protocol::Stream) -> Vec<Vec<u8>> {
    use hwlv_protocol as proto;
    let robot = |id: &str| proto::RobotId::new(id.to_string()).unwrap();
    let targets = |id: &str| {
        proto::encode(&proto::Message::JointTargets(proto::JointTargets {
            header: proto::Header::new(robot(id), 1, 0),
            legs: Default::default(),
        }))
    };
    let good = targets("hwlv1");
    let mut version = good.clone();
    version[4] ^= 0x7f;
    let mut nan = good.clone();
    // θ1 of leg 1: the legs are the body's last 4 × (6 f64 + a wheel tag) bytes before the
    // checksum. Resealed, so that it is refused for its value.
    let at = good.len() - proto::CHECKSUM_LEN - 4 * (6 * 8 + 1);
    nan[at..at + 8].copy_from_slice(&f64::NAN.to_le_bytes());
    proto::reseal(&mut nan);
    let mut corrupted = good.clone();
    corrupted[at + 3] ^= 0x04;
    let mut short = good[..good.len() - 5].to_vec();
    proto::reseal(&mut short);
    // A valid message of a kind this key does not carry.
    let wrong = if stream == proto::Stream::JointTargets {
        proto::encode(&proto::Message::LegCommands(proto::LegCommands {
            header: proto::Header::new(robot("hwlv1"), 1, 0),
            legs: Default::default(),
            source_seq: 0,
        }))
    } else {
        good.clone()
    };
    vec![
        b"\x00\x01 not a frame".to_vec(),
        version,
        corrupted,
        nan,
        short,
        targets("hwlv2"),
        wrong,
    ]
}

/// Five loopback endpoints: the plant, sensing, planner and leg control listen on the first
/// four, a test peer on the fifth.
fn endpoints() -> Vec<String> {
    (0..5)
        .map(|_| format!("tcp/127.0.0.1:{}", free_port()))
        .collect()
}

/// Sensing, planner and leg control as processes, each listening on its endpoint and linked to
/// the ones before it.
fn start_chain(eps: &[String], json: bool) -> Vec<Guard> {
    ["sensing", "planner", "leg_control"]
        .into_iter()
        .enumerate()
        .map(|(i, name)| service(&service_args(eps, i + 1, name, json)))
        .collect()
}

/// `hwlv service` arguments for service `name`, listening on `eps[k]`, linked to `eps[..k]`.
fn service_args(eps: &[String], k: usize, name: &str, json: bool) -> Vec<String> {
    let mut a = vec![name.to_string(), "--listen".into(), eps[k].clone()];
    for e in &eps[..k] {
        a.push("--connect".into());
        a.push(e.clone());
    }
    if json {
        a.push("--json".into());
    }
    a
}

/// A test peer linked to every service.
async fn test_peer(eps: &[String]) -> zenoh::Session {
    let zc = hwlv_shells::net::peer_config(&[eps[4].clone()], &eps[..4]).unwrap();
    zenoh::open(zc).await.unwrap()
}

/// `hwlv service plant`: 6 s of lockstep on a 0.08 m step, listening on `ep`, JSON report.
fn plant_command(ep: &str) -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_hwlv"));
    c.args([
        "service",
        "plant",
        "--listen",
        ep,
        "--step-height",
        "0.08",
        "--seconds",
        "6",
        "--json",
    ]);
    c
}

/// The plant as a process: 6 s of lockstep on a 0.08 m step; its JSON report and its stderr.
async fn plant_process(ep: &str) -> (serde_json::Value, String) {
    let ep = ep.to_string();
    let plant = tokio::task::spawn_blocking(move || plant_command(&ep).output())
        .await
        .unwrap()
        .unwrap();
    // Not a complete climb in 6 s: the plant reports the run and exits 1.
    let err = String::from_utf8_lossy(&plant.stderr).to_string();
    assert_eq!(plant.status.code(), Some(1), "{plant:?}");
    let report: serde_json::Value = serde_json::from_slice(&plant.stdout)
        .unwrap_or_else(|e| panic!("the plant printed no report ({e}): {err}"));
    assert_eq!(report["ticks"], 6000, "{report}");
    assert_eq!(report["missed_ticks"], 0, "{report}\n{err}");
    (report, err)
}

/// The plant's report has the phases of the direct loop of the same cores, at the same ticks.
fn assert_direct_phases(report: &serde_json::Value) {
    let c = Config::default();
    let terrain = Terrain::step_ahead(&c, 0.08, 0.3);
    let direct = run_direct(&c, &c, &terrain, 6.0, 0.0).unwrap().report;
    let ms = |t: f64| (t * 1e3).round() as u64;
    let expected: Vec<(u64, String)> = direct
        .phases
        .iter()
        .map(|p| (ms(p.t_s), p.phase.to_string()))
        .collect();
    let got: Vec<(u64, String)> = report["phases"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| {
            (
                ms(p["t_s"].as_f64().unwrap()),
                p["phase"].as_str().unwrap().to_string(),
            )
        })
        .collect();
    assert!(expected.len() >= 3, "{expected:?}");
    assert_eq!(got, expected, "same phases at the same ticks");
}

/// SIGTERM to a service; its output once it has stopped (it must stop cleanly).
fn stop(g: &mut Guard, name: &str) -> std::process::Output {
    let pid = g.0.id().to_string();
    Command::new("kill").args(["-TERM", &pid]).status().unwrap();
    let out = std::mem::replace(&mut g.0, Command::new("true").spawn().unwrap())
        .wait_with_output()
        .unwrap();
    assert!(out.status.success(), "{name}: {out:?}");
    out
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bad_payloads_on_every_key_are_refused_counted_and_change_nothing() {
    use hwlv_protocol::Stream;
    let eps = endpoints();
    let mut others = start_chain(&eps, false);
    // The injector publishes bad payloads on each of the robot's keys every 10 ms while the
    // plant runs.
    let session = test_peer(&eps).await;
    let robot = hwlv_protocol::RobotId::new("hwlv1".to_string()).unwrap();
    let (stop_tx, mut stop_rx) = tokio::sync::watch::channel(false);
    let injector = {
        let session = session.clone();
        tokio::spawn(async move {
            let mut sent = 0u64;
            loop {
                for s in Stream::ALL {
                    for p in bad_payloads(s) {
                        session.put(s.key(&robot), p).await.unwrap();
                        sent += 1;
                    }
                }
                tokio::select! {
                    _ = stop_rx.changed() => return sent,
                    _ = tokio::time::sleep(Duration::from_millis(10)) => {}
                }
            }
        })
    };
    let (report, plant_err) = plant_process(&eps[0]).await;
    let _ = stop_tx.send(true);
    let sent = injector.await.unwrap();
    session.close().await.unwrap();
    // Nothing changed.
    assert_direct_phases(&report);

    // The plant refused every kind on its two inputs (joint targets, planner status).
    let kinds = [
        "not an hwlv frame",
        "another protocol version",
        "corrupted frame (checksum)",
        "NaN or infinite field",
        "malformed frame",
        "another robot",
        "wrong message for the key",
    ];
    let plant_refused = &report["inputs"]["plant"]["refused"];
    for k in kinds {
        assert!(plant_refused[k].as_u64().unwrap_or(0) > 0, "{k}: {report}");
    }
    assert_eq!(
        plant_err.matches("hwlv plant: refused a payload").count(),
        kinds.len(),
        "one report per kind: {plant_err}"
    );
    // Each other service prints what it refused when it stops, and reported each kind once.
    for (g, name) in others.iter_mut().zip(["sensing", "planner", "leg_control"]) {
        let out = stop(g, name);
        let stdout = String::from_utf8_lossy(&out.stdout);
        let stderr = String::from_utf8_lossy(&out.stderr);
        for k in kinds {
            assert!(stdout.contains(k), "{name} refused no {k:?}: {stdout}");
        }
        assert_eq!(
            stderr
                .matches(&format!("hwlv {name}: refused a payload"))
                .count(),
            kinds.len(),
            "{name}: one report per kind: {stderr}"
        );
    }
    eprintln!("bad payloads: {sent} injected; the plant refused {plant_refused}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn duplicated_and_reordered_messages_execute_once_in_order() {
    use std::collections::{BTreeMap, VecDeque};
    let eps = endpoints();
    let mut others = start_chain(&eps, true);
    // The injector listens to every key. On every fifth message of each key it sends two
    // copies of the message six before it and one of the message nine before it (repeated and
    // out of order).
    let session = test_peer(&eps).await;
    let (tx, mut rx) = tokio::sync::mpsc::unbounded_channel::<(String, Vec<u8>)>();
    let sub = session
        .declare_subscriber("hwlv/hwlv1/**")
        .callback(move |s| {
            let _ = tx.send((
                s.key_expr().as_str().to_string(),
                s.payload().to_bytes().into_owned(),
            ));
        })
        .await
        .unwrap();
    let (stop_tx, mut stop_rx) = tokio::sync::watch::channel(false);
    let injector = {
        let session = session.clone();
        tokio::spawn(async move {
            let mut last_seq: BTreeMap<String, u64> = BTreeMap::new();
            let mut recent: BTreeMap<String, VecDeque<Vec<u8>>> = BTreeMap::new();
            let mut injected: BTreeMap<String, u64> = BTreeMap::new();
            loop {
                let (key, bytes) = tokio::select! {
                    _ = stop_rx.changed() => return injected,
                    Some(m) = rx.recv() => m,
                };
                let Ok((_, h)) = hwlv_protocol::peek_header(&bytes) else {
                    continue;
                };
                // Only the first sight of each message (our own copies come back too).
                if last_seq.get(&key).is_some_and(|s| h.seq <= *s) {
                    continue;
                }
                last_seq.insert(key.clone(), h.seq);
                let ring = recent.entry(key.clone()).or_default();
                ring.push_back(bytes);
                if ring.len() > 10 {
                    ring.pop_front();
                }
                // Copies of messages well behind the newest: lockstep keeps no more than a
                // few ticks in flight, so these cannot overtake one that is still on its way
                // (a copy that did would make the receiver drop the overtaken one as stale: a
                // lost message, and the plant would miss a tick).
                if h.seq % 5 != 0 || ring.len() < 10 {
                    continue;
                }
                let copies = [ring[3].clone(), ring[3].clone(), ring[0].clone()];
                *injected.entry(key.clone()).or_default() += copies.len() as u64;
                for c in copies {
                    session.put(key.as_str(), c).await.unwrap();
                }
            }
        })
    };
    let (report, _) = plant_process(&eps[0]).await;
    // Let the last copies arrive, then stop injecting.
    tokio::time::sleep(Duration::from_millis(300)).await;
    let _ = stop_tx.send(true);
    let injected = injector.await.unwrap();
    drop(sub);
    session.close().await.unwrap();
    // Nothing ran twice or out of order.
    assert_direct_phases(&report);

    // Every copy was dropped by the service it reached, as a duplicate or as stale.
    let on = |suffixes: &[&str]| -> u64 {
        suffixes
            .iter()
            .map(|s| {
                injected
                    .get(&format!("hwlv/hwlv1/{s}"))
                    .copied()
                    .unwrap_or(0)
            })
            .sum()
    };
    let dropped =
        |v: &serde_json::Value| v["duplicate"].as_u64().unwrap() + v["stale"].as_u64().unwrap();
    // The plant ends first: the copies sent after its last tick never reach it.
    let plant_in = &report["inputs"]["plant"];
    let to_plant = on(&["control/joint_targets", "planner/status"]);
    assert!(
        dropped(plant_in) <= to_plant && dropped(plant_in) + 20 >= to_plant,
        "plant: {plant_in}; injected {injected:?}"
    );
    for (g, (name, keys)) in others.iter_mut().zip([
        ("sensing", vec!["plant/sensors"]),
        ("planner", vec!["sensing/state"]),
        ("leg_control", vec!["sensing/state", "planner/leg_commands"]),
    ]) {
        let out = stop(g, name);
        let counts: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
        assert_eq!(
            dropped(&counts),
            on(&keys),
            "{name}: {counts}; injected {injected:?}"
        );
        assert_eq!(counts["refused"], serde_json::json!({}), "{name}: {counts}");
    }
    eprintln!("duplicates and reordering: injected {injected:?}; the plant dropped {plant_in}");
}
