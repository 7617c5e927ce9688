//! `hwlv launch`: the services of a host as supervised processes, joined by `hwlv router`.
//!
//! RELIABILITY.md test 3: leg control, sensing and the planner are each SIGKILLed once in the
//! middle of a climb of the step (one while each of the first three legs presses the face);
//! the launch restarts each (a restarted planner resumes from its saved state). The plant sees
//! each token withdrawn and the drives hold within 100 ms of it; the robot never falls, keeps
//! its margin of stability, and the climb succeeds with all four legs.
#![allow(clippy::unwrap_used)]

use std::collections::BTreeMap;
use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use hwlv_protocol as proto;

mod common;
use common::{free_port, watch_status, Guard};

fn launch_file(dir: &std::path::Path, port: u16, plant_args: &str) -> std::path::PathBuf {
    let text = format!(
        r#"
[zenoh]
mode = "client"
connect = ["tcp/127.0.0.1:{port}"]

[restart]
initial_backoff_s = 0.1

[[service]]
name = "router"
listen = ["tcp/127.0.0.1:{port}"]

[[service]]
name = "plant"
args = [{plant_args}]

[[service]]
name = "sensing"

[[service]]
name = "leg_control"
state = "leg_control.json"

[[service]]
name = "planner"
state = "planner.json"
"#
    );
    let path = dir.join("host.toml");
    std::fs::write(&path, text).unwrap();
    path
}

fn kill(pid: u32) {
    let pid = rustix::process::Pid::from_raw(pid as i32).unwrap();
    rustix::process::kill_process(pid, rustix::process::Signal::KILL).unwrap();
}

#[test]
fn services_killed_mid_climb_are_restarted_and_the_climb_succeeds() {
    let dir = std::env::temp_dir().join(format!("hwlv-launch-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let port = free_port();
    let file = launch_file(
        &dir,
        port,
        r#""--step-height", "0.08", "--seconds", "400", "--json""#,
    );
    let mut launch = Guard(
        Command::new(env!("CARGO_BIN_EXE_hwlv"))
            .arg("launch")
            .arg(&file)
            .arg("--run-dir")
            .arg(&dir)
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap(),
    );
    // The pid of each service as the launch starts it, and its log.
    let pids: Arc<Mutex<BTreeMap<String, u32>>> = Arc::default();
    let log: Arc<Mutex<Vec<String>>> = Arc::default();
    {
        let (pids, log) = (pids.clone(), log.clone());
        let stderr = launch.0.stderr.take().unwrap();
        std::thread::spawn(move || {
            for line in BufReader::new(stderr).lines().map_while(Result::ok) {
                if let Some(rest) = line.strip_prefix("launch: ") {
                    if let Some((name, pid)) = rest.split_once(" started (pid ") {
                        let pid = pid.split(')').next().unwrap().parse().unwrap();
                        pids.lock().unwrap().insert(name.to_string(), pid);
                    }
                }
                log.lock().unwrap().push(line);
            }
        });
    }
    // Watch the planner's status through the router, as any client on the network could.
    let watch = watch_status(&format!("tcp/127.0.0.1:{port}"));
    let rx = &watch.rx;
    // Kill one service while each of the first three legs presses the face.
    let victims = ["leg_control", "sensing", "planner"];
    let mut killed = 0;
    let t0 = Instant::now();
    while killed < victims.len() {
        assert!(
            t0.elapsed() < Duration::from_secs(600),
            "no climb to kill in: {:?}",
            log.lock().unwrap()
        );
        if let Ok(Some(status)) = launch.0.try_wait() {
            panic!(
                "the launch ended ({status}) after {killed} kills: {}",
                log.lock().unwrap().join("\n")
            );
        }
        let Ok(st) = rx.recv_timeout(Duration::from_secs(1)) else {
            continue;
        };
        if st.phase == proto::Phase::Climbing && st.legs_climbed as usize == killed {
            let name = victims[killed];
            let pid = pids.lock().unwrap()[name];
            kill(pid);
            eprintln!(
                "killed {name} (pid {pid}) at {:.3} s, leg {:?} climbing",
                st.header.sim_time_ns as f64 * 1e-9,
                st.lifted_leg
            );
            killed += 1;
        }
    }
    let mut stdout = String::new();
    use std::io::Read;
    launch
        .0
        .stdout
        .take()
        .unwrap()
        .read_to_string(&mut stdout)
        .unwrap();
    let status = launch.0.wait().unwrap();
    let log = log.lock().unwrap().join("\n");
    assert!(status.success(), "{stdout}\n{log}");
    let report: serde_json::Value = serde_json::from_str(stdout.lines().last().unwrap()).unwrap();
    eprintln!(
        "{}",
        serde_json::to_string_pretty(&report["outages"]).unwrap()
    );
    assert_eq!(report["success"], true, "{report}");
    assert_eq!(report["legs_climbed"], 4);
    let mos = report["min_mos_m"].as_f64().unwrap();
    assert!(mos > 0.02, "MoS {mos}");
    // Each kill seen by the plant, the drives holding within 100 ms, each service back.
    let outages = report["outages"].as_array().unwrap();
    let seen: Vec<&str> = outages
        .iter()
        .map(|o| o["service"].as_str().unwrap())
        .collect();
    assert_eq!(seen, ["leg_control", "sensing", "planner"], "{outages:?}");
    for o in outages {
        let held = o["held_after_s"].as_f64().unwrap();
        assert!(held <= 0.1, "{o}");
        assert!(o["back_s"].as_f64().is_some(), "{o}");
    }
    for name in victims {
        assert!(
            log.contains(&format!(
                "launch: {name} was killed by signal 9; restarting"
            )),
            "{log}"
        );
    }
    // The planner held while leg control was gone, and resumed from its saved state.
    let events: Vec<&str> = report["phases"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| p["event"].as_str().unwrap())
        .collect();
    assert!(
        events
            .iter()
            .any(|e| e.contains("leg_control gone") && e.contains("climbing suspended")),
        "{events:?}"
    );
    assert!(
        events
            .iter()
            .any(|e| e.contains("restarted: climbing resumed")),
        "{events:?}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}
