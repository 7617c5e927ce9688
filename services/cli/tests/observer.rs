//! A slow observer on the robot's network: a Python client (eclipse-zenoh 1.10.2) of the router
//! that subscribes to the robot's telemetry and log batches and sleeps 2 ms per sample. It loses
//! samples; the robot's loop, whose telemetry publishers drop for a receiver that cannot keep up
//! rather than wait for it, keeps its pace.
#![allow(clippy::unwrap_used)]

mod common;

use std::io::{BufRead, BufReader, Write};
use std::process::{Command, Stdio};

use common::{free_port, start_router, Guard};

fn hwlv() -> Command {
    Command::new(env!("CARGO_BIN_EXE_hwlv"))
}

/// Runs the four services of the loop under `hwlv launch`, clients of the router at `port`, for
/// 10 s of sim of a 0.08 m climb in lockstep; the plant's report.
fn run_loop(dir: &std::path::Path, port: u16) -> serde_json::Value {
    let file = dir.join("host.toml");
    std::fs::write(
        &file,
        format!(
            r#"
[zenoh]
mode = "client"
connect = ["tcp/127.0.0.1:{port}"]

[restart]
policy = "never"

[[service]]
name = "plant"
args = ["--step-height", "0.08", "--seconds", "10", "--json"]

[[service]]
name = "sensing"

[[service]]
name = "leg_control"

[[service]]
name = "planner"
"#
        ),
    )
    .unwrap();
    let o = hwlv()
        .arg("launch")
        .arg(&file)
        .arg("--run-dir")
        .arg(dir)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&o.stdout);
    serde_json::from_str(stdout.lines().last().unwrap_or_default()).unwrap_or_else(|e| {
        panic!(
            "no report ({e}): {stdout}\n{}",
            String::from_utf8_lossy(&o.stderr)
        )
    })
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

#[test]
fn a_slow_observer_loses_samples_and_the_loop_keeps_its_pace() {
    let has_zenoh = Command::new("python3")
        .args(["-c", "import zenoh"])
        .status()
        .is_ok_and(|s| s.success());
    if !has_zenoh {
        eprintln!("skipped: no eclipse-zenoh (pip install eclipse-zenoh==1.10.2)");
        return;
    }
    let dir = std::env::temp_dir().join(format!("hwlv-observer-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let port = free_port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let _router = start_router(&["--listen", &endpoint]);
    let wall = |r: &serde_json::Value| r["wall_time_s"].as_f64().unwrap();
    let alone: Vec<serde_json::Value> = (0..2).map(|_| run_loop(&dir, port)).collect();

    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/python/slow_observer.py");
    let mut observer = Guard(
        Command::new("python3")
            .args([script, &endpoint])
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .spawn()
            .unwrap(),
    );
    let mut out = BufReader::new(observer.0.stdout.take().unwrap());
    let mut ready = String::new();
    out.read_line(&mut ready).unwrap();
    assert_eq!(ready.trim(), "ready");
    let watched: Vec<serde_json::Value> = (0..2).map(|_| run_loop(&dir, port)).collect();
    drop(observer.0.stdin.take());
    let mut taken = String::new();
    out.read_line(&mut taken).unwrap();
    let taken: u64 = taken.trim().parse().unwrap();

    for r in alone.iter().chain(&watched) {
        assert!(
            (r["sim_time_s"].as_f64().unwrap() - 10.0).abs() < 0.01,
            "{r}"
        );
        // A loop message lost anyway costs its tick; a stalled loop would miss hundreds.
        assert!(r["missed_ticks"].as_u64().unwrap() <= 10, "{r}");
    }
    let missed: Vec<u64> = watched
        .iter()
        .map(|r| r["missed_ticks"].as_u64().unwrap())
        .collect();
    // The truth (1 kHz), the status and six streams' log batches: more than an observer that
    // takes one per 2 ms keeps up with.
    assert!(taken > 1000, "the observer took {taken} samples");
    let (a, w) = (
        median(alone.iter().map(wall).collect()),
        median(watched.iter().map(wall).collect()),
    );
    // With every stream blocking for its slowest receiver, an observer of every key made the run
    // 9× slower.
    assert!(
        w < 1.25 * a,
        "alone {a:.2} s, observed {w:.2} s of wall time"
    );
    eprintln!(
        "10 s of sim: {a:.2} s of wall time alone, {w:.2} s observed ({:.2}×, missed ticks \
         {missed:?}); the observer took {taken} samples",
        w / a
    );
    let _ = std::io::stdout().flush();
    let _ = std::fs::remove_dir_all(&dir);
}
