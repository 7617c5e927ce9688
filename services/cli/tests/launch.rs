//! `hwlv launch`: the services of a host as supervised processes, joined by `hwlv router`.
//!
//! RELIABILITY.md test 3: leg control, sensing and the planner are each SIGKILLed once in the
//! middle of a climb of the step (one while each of the first three legs presses the face);
//! the launch restarts each (a restarted planner resumes from its saved state). The plant sees
//! each token withdrawn and the drives hold within 100 ms of it; the robot never falls, keeps
//! its margin of stability, and the climb succeeds with all four legs. A planner restarted
//! mid-climb without a saved state holds the robot and ends the run safe.
#![allow(clippy::unwrap_used)]

use std::collections::BTreeMap;
use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use hwlv_protocol as proto;

mod common;
use common::{free_port, watch_status, Guard};

/// The launch file of the tests' one host; the planner saves its state to `planner_state` (or
/// to none), and a logger records to `recording` where one is given.
fn launch_file(
    dir: &std::path::Path,
    port: u16,
    plant_args: &str,
    planner_state: Option<&str>,
    recording: Option<&std::path::Path>,
) -> std::path::PathBuf {
    let state = planner_state.map_or(String::new(), |f| format!("state = \"{f}\""));
    let logger = recording.map_or(String::new(), |f| {
        format!(
            "[[service]]\nname = \"logger\"\nargs = [\"--step-height\", \"0.08\", \"--out\", \"{}\"]\n",
            f.display()
        )
    });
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
{state}

{logger}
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

/// A running `hwlv launch`: the pid of each service as the launch starts it, and its log.
struct Launched {
    launch: Guard,
    pids: Arc<Mutex<BTreeMap<String, u32>>>,
    log: Arc<Mutex<Vec<String>>>,
}

fn start_launch(file: &std::path::Path, dir: &std::path::Path) -> Launched {
    let mut launch = Guard(
        Command::new(env!("CARGO_BIN_EXE_hwlv"))
            .arg("launch")
            .arg(file)
            .arg("--run-dir")
            .arg(dir)
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap(),
    );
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
    Launched { launch, pids, log }
}

impl Launched {
    /// Kills each of `victims` in turn (SIGKILL) while the leg of its turn climbs: the first
    /// while the first leg presses the face, the next while the second does, and so on.
    fn kill_while_climbing(
        &mut self,
        rx: &std::sync::mpsc::Receiver<proto::PlannerStatus>,
        victims: &[&str],
    ) {
        let mut killed = 0;
        let t0 = Instant::now();
        while killed < victims.len() {
            assert!(
                t0.elapsed() < Duration::from_secs(600),
                "no climb to kill in: {:?}",
                self.log.lock().unwrap()
            );
            if let Ok(Some(status)) = self.launch.0.try_wait() {
                panic!(
                    "the launch ended ({status}) after {killed} kills: {}",
                    self.log.lock().unwrap().join("\n")
                );
            }
            let Ok(st) = rx.recv_timeout(Duration::from_secs(1)) else {
                continue;
            };
            if st.phase == proto::Phase::Climbing && st.legs_climbed as usize == killed {
                let name = victims[killed];
                let pid = self.pids.lock().unwrap()[name];
                kill(pid);
                eprintln!(
                    "killed {name} (pid {pid}) at {:.3} s, leg {:?} climbing",
                    st.header.sim_time_ns as f64 * 1e-9,
                    st.lifted_leg
                );
                killed += 1;
            }
        }
    }

    /// Waits for the launch to end: its exit status, the report (its last line on stdout) and
    /// its log.
    fn finish(mut self) -> (std::process::ExitStatus, serde_json::Value, String) {
        let mut stdout = String::new();
        use std::io::Read;
        self.launch
            .0
            .stdout
            .take()
            .unwrap()
            .read_to_string(&mut stdout)
            .unwrap();
        let status = self.launch.0.wait().unwrap();
        let log = self.log.lock().unwrap().join("\n");
        let report = serde_json::from_str(stdout.lines().last().unwrap_or_default())
            .unwrap_or_else(|e| panic!("no report ({e}): {stdout}\n{log}"));
        (status, report, log)
    }
}

/// Launches the tests' host for `seconds` of a 0.08 m climb (the planner saving its state to
/// `planner_state`, a logger recording to `climb.rrd` in the run directory where `victims`
/// name it) in its own run directory, named after `name`, kills each of `victims` while
/// its turn's leg climbs ([`Launched::kill_while_climbing`], watching the planner's status
/// through the router as any client on the network could), and waits for the end: the run
/// directory, the exit status, the report and the log.
fn launch_and_kill(
    name: &str,
    seconds: u32,
    planner_state: Option<&str>,
    victims: &[&str],
) -> (
    std::path::PathBuf,
    std::process::ExitStatus,
    serde_json::Value,
    String,
) {
    let dir = std::env::temp_dir().join(format!("hwlv-{name}-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let port = free_port();
    let plant_args = format!(r#""--step-height", "0.08", "--seconds", "{seconds}", "--json""#);
    let recording = victims.contains(&"logger").then(|| dir.join("climb.rrd"));
    let file = launch_file(&dir, port, &plant_args, planner_state, recording.as_deref());
    let mut launched = start_launch(&file, &dir);
    let watch = watch_status(&format!("tcp/127.0.0.1:{port}"));
    launched.kill_while_climbing(&watch.rx, victims);
    let (status, report, log) = launched.finish();
    (dir, status, report, log)
}

#[test]
fn services_killed_mid_climb_are_restarted_and_the_climb_succeeds() {
    // Kill one service while each leg presses the face.
    let victims = ["leg_control", "sensing", "planner", "logger"];
    let (dir, status, report, log) = launch_and_kill("launch", 400, Some("planner.json"), &victims);
    assert!(status.success(), "{report}\n{log}");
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
    // The logger is no part of the loop: its outage does not hold the drives.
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
    // The restarted logger wrote the next segment beside what it had written, and the set
    // reads as one recording: the first segment cut by the kill, the second closed at the end.
    assert!(
        log.contains("writes the next segment of its recording"),
        "{log}"
    );
    let o = Command::new(env!("CARGO_BIN_EXE_hwlv"))
        .args(["inspect", "--json"])
        .arg(dir.join("climb.rrd"))
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let rec: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let segments = rec["segments"].as_array().unwrap();
    assert_eq!(segments.len(), 2, "{rec}");
    assert!(segments[1]["path"]
        .as_str()
        .unwrap()
        .ends_with("climb.1.rrd"));
    assert_eq!(rec["complete"], true);
    let gaps = rec["gaps"].as_array().unwrap();
    assert_eq!(gaps.len(), 1, "{gaps:?}");
    eprintln!(
        "recording set: {} + {} bytes, ticks {}..{} and {}..{}, gap {}",
        segments[0]["bytes"],
        segments[1]["bytes"],
        segments[0]["first_tick"],
        segments[0]["last_tick"],
        segments[1]["first_tick"],
        segments[1]["last_tick"],
        gaps[0]
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_planner_restarted_mid_climb_without_its_state_holds_the_robot_and_ends_safe() {
    // No state file: the relaunched planner cannot resume. It sees a leg in the air, lowers it,
    // and ends the run failed, not fallen, where a planner starting over would drive on.
    let (dir, _, report, log) = launch_and_kill("launch-fresh", 200, None, &["planner"]);
    assert_eq!(report["success"], false, "{report}");
    assert!(report["fell"].is_null(), "{report}");
    assert_eq!(report["legs_climbed"], 0, "{report}");
    let reason = report["reason"].as_str().unwrap();
    assert!(
        reason.contains("started without a saved state") && reason.contains("carries no load"),
        "{reason}\n{log}"
    );
    let mos = report["min_mos_m"].as_f64().unwrap();
    assert!(mos > 0.02, "MoS {mos}");
    // The plant's progress, a line a second, under its name.
    let progress = log
        .lines()
        .filter(|l| l.starts_with("plant | ") && l.contains("legs climbed, "))
        .count();
    assert!(progress >= 3, "{progress} progress lines: {log}");
    // The last one, at the end of the run, in the phase the run ended in.
    assert!(log.contains(" s of sim, failed ("), "{log}");
    eprintln!(
        "ended at {:.3} s of sim: {reason}; least MoS {mos:.3} m; {progress} progress lines",
        report["sim_time_s"].as_f64().unwrap()
    );
    let _ = std::fs::remove_dir_all(&dir);
}
