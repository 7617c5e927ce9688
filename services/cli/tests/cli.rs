//! The `hwlv` binary as a user runs it: exit statuses, stdout and stderr.
#![allow(clippy::unwrap_used)]

use std::path::PathBuf;
use std::process::{Command, Output};

fn hwlv(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_hwlv"))
        .args(args)
        .output()
        .unwrap()
}

fn scratch(name: &str, text: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("hwlv-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p
}

/// A path in the scratch directory with no file at it.
fn fresh(name: &str) -> PathBuf {
    let p = scratch(name, "");
    std::fs::remove_file(&p).unwrap();
    p
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// Runs `hwlv args`, which must fail as bad input (status 2) naming each of `needles`.
fn refused(args: &[&str], needles: &[&str]) {
    let o = hwlv(args);
    let err = stderr(&o);
    assert_eq!(o.status.code(), Some(2), "{args:?}: {err}");
    for n in needles {
        assert!(err.contains(n), "{args:?}: {n:?} not in {err}");
    }
}

#[test]
fn plan_prints_a_report_and_json() {
    let o = hwlv(&["plan", "--lift", "leg1"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let text = String::from_utf8(o.stdout).unwrap();
    for needle in [
        "Lift leg1",
        "D_pr",
        "MoS",
        "Chassis shift",
        "Max free-leg push",
        "Optimiser",
    ] {
        assert!(text.contains(needle), "missing {needle:?} in\n{text}");
    }
    let o = hwlv(&["plan", "--lift", "leg4", "--bounds", "paper", "--json"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["lift"], "leg4");
}

#[test]
fn unknown_leg_is_a_usage_error() {
    let o = hwlv(&["plan", "--lift", "leg5"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("leg5"), "{}", stderr(&o));
}

#[test]
fn bad_config_files_name_file_key_and_reason() {
    let o = hwlv(&[
        "--config",
        "/nonexistent/robot.toml",
        "plan",
        "--lift",
        "leg1",
    ]);
    assert_eq!(o.status.code(), Some(2));
    assert!(
        stderr(&o).contains("/nonexistent/robot.toml"),
        "{}",
        stderr(&o)
    );

    let default = hwlv_model::config::DEFAULT_CONFIG_TOML;
    let cases = [
        (
            "missing.toml",
            default.replace("l3_m = 0.175\n", ""),
            "leg.l3_m",
            "missing field",
        ),
        (
            "unknown.toml",
            default.replace("[wheel]\n", "[wheel]\nspokes = 5\n"),
            "wheel.spokes",
            "unknown field",
        ),
        (
            "type.toml",
            default.replace("mass_kg = 1.0", "mass_kg = \"heavy\""),
            "wheel.mass_kg",
            "invalid type",
        ),
        (
            "negative.toml",
            default.replace("shank_mass_kg = 0.15", "shank_mass_kg = -0.15"),
            "leg.shank_mass_kg",
            "positive",
        ),
        (
            "reach.toml",
            default.replace(
                "rear_nominal_deg = [0.0, -50.0, 50.0]",
                "rear_nominal_deg = [60.0, -50.0, 50.0]",
            ),
            "leg.rear_nominal_deg",
            "cannot reach",
        ),
    ];
    for (name, text, key, reason) in cases {
        let file = scratch(name, &text);
        let o = hwlv(&["--config", file.to_str().unwrap(), "plan", "--lift", "leg1"]);
        assert_eq!(o.status.code(), Some(2), "{name}: {}", stderr(&o));
        let e = stderr(&o);
        assert!(
            e.contains(name) && e.contains(key) && e.contains(reason),
            "{name}: {e}"
        );
        assert!(o.stdout.is_empty(), "{name}: nothing printed on failure");
        let o = hwlv(&["config", "check", file.to_str().unwrap()]);
        assert_eq!(o.status.code(), Some(2));
    }
}

#[test]
fn config_show_round_trips_through_check() {
    let o = hwlv(&["config", "show"]);
    assert!(o.status.success());
    let file = scratch("shown.toml", &String::from_utf8(o.stdout).unwrap());
    let o = hwlv(&["config", "check", file.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(String::from_utf8_lossy(&o.stdout).contains("valid"));
}

#[test]
fn sim_reports_standing_and_rolling_figures() {
    let o = hwlv(&["sim", "--seconds", "2", "--json"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    for key in [
        "sim_time_s",
        "wall_time_s",
        "real_time_factor",
        "ground_normal_sum_n",
        "sensor_normal_n",
        "chassis_speed_mps",
        "step_us",
    ] {
        assert!(v.get(key).is_some(), "missing {key} in {v}");
    }
    let sum = v["ground_normal_sum_n"].as_f64().unwrap();
    assert!((sum - 11.0 * 9.81).abs() < 0.01 * 11.0 * 9.81, "{v}");
    for leg in ["leg1", "leg2", "leg3", "leg4"] {
        let f = v["sensor_normal_n"][leg].as_f64().unwrap();
        assert!((f - 17.15).abs() < 0.05 * 17.15, "{leg}: {f}");
    }
    let o = hwlv(&["sim", "--seconds", "3", "--wheel-speed", "5", "--json"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let speed = v["chassis_speed_mps"].as_f64().unwrap();
    assert!((speed - 0.2).abs() < 0.03 * 0.2, "{v}");
    let o = hwlv(&["sim", "--seconds", "0"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("--seconds"), "{}", stderr(&o));
}

#[test]
fn climb_on_flat_ground_drives_on_reports_no_step_and_records_every_tick() {
    let rrd = fresh("flat.rrd");
    let rrd_s = rrd.to_str().unwrap();
    let o = hwlv(&["climb", "--step-height", "0", "--json", "--out", rrd_s]);
    assert!(o.status.success(), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["success"], true, "{v}");
    assert_eq!(v["legs_climbed"], 0);
    assert_eq!(v["missed_ticks"], 0);
    assert_eq!(v["link_contact_ticks"], 0, "{v}");
    assert_eq!(v["recording"], rrd_s);
    let phases = v["phases"].as_array().unwrap();
    assert!(
        phases.iter().any(|p| p["event"]
            .as_str()
            .unwrap()
            .contains("without finding a step")),
        "{v}"
    );
    let ticks = v["ticks"].as_u64().unwrap();

    // Read it back: every tick of the chassis pose, what the logger received, the phases.
    let o = hwlv(&["inspect", rrd_s, "--json"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let i: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(i["complete"], true, "{i}");
    assert_eq!(i["rerun_version"], "0.36.3");
    assert_eq!(i["entities"]["world/hwlv1/chassis"]["rows"], ticks, "{i}");
    assert_eq!(i["received"]["plant/truth"], ticks, "{i}");
    assert_eq!(
        i["received"]["plant/truth"], v["logger"]["received"]["plant/truth"],
        "{i}"
    );
    assert_eq!(i["refused"], 0);
    let duration = i["duration_s"].as_f64().unwrap();
    assert!(
        (duration - v["sim_time_s"].as_f64().unwrap()).abs() < 0.01,
        "{i}"
    );
    assert!(i["phases"].as_array().unwrap().iter().any(|p| p["text"]
        .as_str()
        .unwrap()
        .contains("without finding a step")));
    assert!(
        i["peak_forces"]["leg1"]["fz_max_n"].as_f64().unwrap() > 5.0,
        "{i}"
    );
    let o = hwlv(&["inspect", rrd_s]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(String::from_utf8_lossy(&o.stdout).contains("world/hwlv1/chassis"));

    // A copy cut short is refused, unless asked to read what comes before the cut.
    let bytes = std::fs::read(&rrd).unwrap();
    let cut = scratch("cut.rrd", "");
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
    let o = hwlv(&["inspect", cut.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("truncated"), "{}", stderr(&o));
    let o = hwlv(&["inspect", cut.to_str().unwrap(), "--partial", "--json"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let part: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(part["complete"], false);
    let rows = part["entities"]["world/hwlv1/chassis"]["rows"]
        .as_u64()
        .unwrap();
    assert!(rows > 0 && rows < ticks, "{rows} of {ticks}");

    // Another Rerun version: the same file with the version bytes of the header changed.
    let mut other = bytes.clone();
    other[4..8].copy_from_slice(&[0, 35, 0, 0]);
    let old = scratch("old.rrd", "");
    std::fs::write(&old, &other).unwrap();
    let o = hwlv(&["inspect", old.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("Rerun 0.35.0"), "{}", stderr(&o));

    // Not a recording at all.
    let text = scratch("notes.rrd", "these are not the bytes you are looking for");
    let o = hwlv(&["inspect", text.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(
        stderr(&o).contains("not a Rerun recording"),
        "{}",
        stderr(&o)
    );

    // A negative number reaches the real check, written either way.
    let ways: [(&[&str], &str); 3] = [
        (&["climb", "--step-height=-1"], "--step-height"),
        (&["climb", "--step-height", "-1"], "--step-height"),
        (&["climb", "--step-distance", "-0.3"], "--step-distance"),
    ];
    for (args, flag) in ways {
        let o = hwlv(args);
        assert_eq!(o.status.code(), Some(2));
        assert!(stderr(&o).contains(flag), "{}", stderr(&o));
        assert!(
            !stderr(&o).contains("unexpected argument"),
            "{}",
            stderr(&o)
        );
    }

    // A fault file with a typo, a missing one, and faults on a run without messages.
    let bad = scratch(
        "faults.toml",
        "seed = 1\n[[rule]]\nstream = \"control/joint_targets\"\ndrop = 20\n",
    );
    refused(
        &["climb", "--faults", bad.to_str().unwrap()],
        &["faults.toml: rule 1", "drop = 20"],
    );
    refused(
        &["climb", "--faults", "/nonexistent/faults.toml"],
        &["/nonexistent/faults.toml"],
    );
    let good = scratch("good.toml", "seed = 1\n");
    refused(
        &["climb", "--direct", "--faults", good.to_str().unwrap()],
        &["--direct"],
    );
    // Rules on the command line, checked as a file's are, and named.
    refused(
        &["climb", "--fault", "plant/sensors:drop=3"],
        &["--fault \"plant/sensors:drop=3\"", "not a probability"],
    );
    refused(
        &[
            "climb",
            "--fault",
            "plant/sensors:jitter_ms=-1",
            "--no-file",
        ],
        &["jitter_ms = -1"],
    );
    refused(&["climb", "--fault", "drop=0.2"], &["STREAM:KEY=VALUE"]);
    refused(&["climb", "--fault-seed", "3"], &["--fault-seed needs"]);
    refused(
        &["climb", "--direct", "--fault", "*:drop=0.1"],
        &["--direct"],
    );
    // The lockstep clock's bounds.
    refused(&["climb", "--max-wait-ms", "0"], &["--max-wait-ms"]);
    for b in ["0", "-1", "NaN", "600"] {
        refused(
            &["climb", &format!("--barrier-ms={b}"), "--no-file"],
            &["--barrier-ms must be in (0, --max-wait-ms = 500]"],
        );
    }
}

/// Starts a climb recording to `rrd` and waits until about 2 MB are written.
fn climb_recording(rrd: &std::path::Path) -> std::process::Child {
    let child = Command::new(env!("CARGO_BIN_EXE_hwlv"))
        .args([
            "climb",
            "--seconds",
            "60",
            "--json",
            "--out",
            rrd.to_str().unwrap(),
        ])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    // Until a few chunks are written (a chunk per entity every 1000 ticks, about 0.6 s here).
    let t0 = std::time::Instant::now();
    while std::fs::metadata(rrd).map_or(0, |m| m.len()) < 2_000_000 {
        assert!(t0.elapsed().as_secs() < 120, "nothing written");
        std::thread::sleep(std::time::Duration::from_millis(100));
    }
    child
}

#[test]
fn sigterm_ends_a_climb_early_with_a_complete_recording() {
    let rrd = fresh("terminated.rrd");
    let child = climb_recording(&rrd);
    let pid = child.id().to_string();
    Command::new("kill").args(["-TERM", &pid]).status().unwrap();
    let o = child.wait_with_output().unwrap();
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    assert!(stderr(&o).contains("interrupted"), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["interrupted"], true);
    let o = hwlv(&["inspect", rrd.to_str().unwrap(), "--json"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let i: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(i["complete"], true, "closed with its footer");
    assert_eq!(i["entities"]["world/hwlv1/chassis"]["rows"], v["ticks"]);
}

#[test]
fn a_recording_killed_with_sigkill_reads_back_to_its_last_chunk() {
    let rrd = fresh("killed.rrd");
    let mut child = climb_recording(&rrd);
    child.kill().unwrap(); // SIGKILL
    child.wait().unwrap();
    let o = hwlv(&["inspect", rrd.to_str().unwrap(), "--partial", "--json"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let i: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(i["complete"], false, "no footer after a SIGKILL");
    let rows = i["entities"]["world/hwlv1/chassis"]["rows"]
        .as_u64()
        .unwrap();
    assert!(
        rows >= 1000 && rows.is_multiple_of(1000),
        "whole chunks of 1000 ticks: {rows}"
    );
}

#[test]
fn an_unwritable_recording_is_an_error_before_anything_starts() {
    refused(
        &["climb", "--out", "/nonexistent/dir/climb.rrd"],
        &["/nonexistent/dir/climb.rrd"],
    );
    let o = hwlv(&["service", "logger", "--out", "/nonexistent/dir/l.rrd"]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(
        stderr(&o).contains("/nonexistent/dir/l.rrd"),
        "{}",
        stderr(&o)
    );
    let o = hwlv(&["service", "sensing", "--out", "x.rrd"]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("flags of the logger"), "{}", stderr(&o));
}

#[test]
fn an_existing_recording_is_refused_and_kept_unless_forced() {
    let old = scratch("kept.rrd", "an earlier run's recording");
    let path = old.to_str().unwrap();
    refused(
        &["climb", "--seconds", "0.1", "--out", path],
        &[path, "exists already", "--force"],
    );
    let o = hwlv(&["service", "logger", "--out", path]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("exists already"), "{}", stderr(&o));
    assert_eq!(
        std::fs::read_to_string(&old).unwrap(),
        "an earlier run's recording"
    );
    // Forced, the run goes ahead (0.1 s of driving ends it unfinished, status 1) and records.
    let o = hwlv(&["climb", "--seconds", "0.1", "--force", "--out", path]);
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    assert!(std::fs::metadata(&old).unwrap().len() > 1000);
    let o = hwlv(&["inspect", path, "--json"]);
    assert!(o.status.success(), "{}", stderr(&o));
}

#[test]
fn service_and_climb_refuse_bad_arguments_with_the_reason() {
    let cases: [(&[&str], &str); 5] = [
        (
            &["service", "sensing", "--connect", "127.0.0.1:7447"],
            "has no protocol",
        ),
        (&["service", "planner", "--robot", "a/b"], "--robot"),
        (
            &[
                "service",
                "logger",
                "--zenoh-config",
                "/nonexistent/z.json5",
            ],
            "/nonexistent/z.json5",
        ),
        (&["climb", "--clock", "sometimes"], "lockstep"),
        (&["service", "plant", "--seconds", "0"], "--seconds"),
    ];
    for (args, needle) in cases {
        let o = hwlv(args);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {}", stderr(&o));
        assert!(stderr(&o).contains(needle), "{args:?}: {}", stderr(&o));
    }
}

#[test]
fn bad_launch_files_are_refused_with_what_is_wrong() {
    let cases: [(&str, &str, &[&str]); 6] = [
        ("nothing.toml", "robot = \"hwlv1\"\n", &["no [[service]]"]),
        (
            "unknown.toml",
            "[[service]]\nname = \"planer\"\n",
            &["service 1 (\"planer\")", "unknown service"],
        ),
        (
            "twice.toml",
            "[[service]]\nname = \"sensing\"\n[[service]]\nname = \"sensing\"\n",
            &["service 2 (\"sensing\")", "listed twice"],
        ),
        (
            "state.toml",
            "[[service]]\nname = \"sensing\"\nstate = \"s.json\"\n",
            &["`state` is for the planner and leg control only"],
        ),
        (
            "typo.toml",
            "[restart]\nbackof = 1.0\n[[service]]\nname = \"sensing\"\n",
            &["typo.toml", "backof"],
        ),
        (
            "robot.toml",
            "robot = \"hwlv 1\"\n[[service]]\nname = \"sensing\"\n",
            &["robot = \"hwlv 1\"", "only [A-Za-z0-9_-]"],
        ),
    ];
    for (name, text, needles) in cases {
        let f = scratch(name, text);
        refused(&["launch", f.to_str().unwrap()], needles);
    }
    refused(
        &["launch", "/nonexistent/host.toml"],
        &["reading the launch file /nonexistent/host.toml"],
    );
    // The services' own refusals come before anything starts.
    refused(
        &["service", "sensing", "--state", "s.json"],
        &["--state and --resume are flags of the planner and leg control"],
    );
    refused(
        &["service", "planner", "--state", "/nonexistent/dir/p.json"],
        &["the directory /nonexistent/dir does not exist"],
    );
    refused(
        &["service", "planner", "--mode", "client"],
        &["--mode client needs --connect"],
    );
}

/// `hwlv sweep`: each height climbed (two at a time), judged on ground truth, the table as JSON
/// and as a Rerun recording written whole; bad arguments refused before any climb.
#[test]
fn a_sweep_climbs_each_height_and_records_the_envelope() {
    refused(
        &["sweep", "--heights", "0.04:0.2"],
        &["--heights", "FROM:TO:STEP"],
    );
    refused(&["sweep", "--heights", "0.2:0.04:0.04"], &["below FROM"]);
    refused(
        &["sweep", "--heights", "0.04:0.08:0.04", "--jobs", "0"],
        &["--jobs must be at least 1"],
    );
    refused(
        &[
            "sweep",
            "--heights",
            "0.04:0.08:0.04",
            "--out",
            "/nonexistent/dir/s.rrd",
        ],
        &["/nonexistent/dir", "does not exist"],
    );
    let kept = scratch("kept-sweep.rrd", "an earlier sweep");
    refused(
        &[
            "sweep",
            "--heights",
            "0.04:0.08:0.04",
            "--out",
            kept.to_str().unwrap(),
        ],
        &["kept-sweep.rrd", "exists already"],
    );
    assert_eq!(std::fs::read_to_string(&kept).unwrap(), "an earlier sweep");
    let rrd = scratch("sweep.rrd", "");
    std::fs::remove_file(&rrd).unwrap();
    let o = hwlv(&[
        "sweep",
        "--heights",
        "0:0.04:0.04",
        "--json",
        "--out",
        rrd.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let j: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let rows = j["heights"].as_array().unwrap();
    assert_eq!(rows.len(), 2, "{j}");
    // Flat ground: it drives the distance and reports no step, which is success.
    assert_eq!(rows[0]["height_m"], 0.0);
    assert_eq!(rows[0]["success"], true, "{j}");
    assert_eq!(rows[0]["legs_climbed"], 0);
    // The 0.04 m step: all four legs, the margin kept (ground truth), a climb time.
    let r = &rows[1];
    assert_eq!(
        (r["success"].as_bool(), r["legs_climbed"].as_u64()),
        (Some(true), Some(4)),
        "{r}"
    );
    assert!(r["min_mos_m"].as_f64().unwrap() >= 0.02, "{r}");
    // No link but a wheel touched the terrain (ground truth).
    assert_eq!(r["link_contact_ticks"], 0, "{r}");
    let climb = r["climb_time_s"].as_f64().unwrap();
    assert!(
        climb > 10.0 && climb < r["sim_time_s"].as_f64().unwrap(),
        "{r}"
    );
    assert_eq!(r["wheel_diameters"], 0.5);
    assert_eq!(j["highest_climbed_m"], 0.04);
    // Progress on stderr, one line per climb (not a terminal).
    let err = stderr(&o);
    assert!(err.contains("1/2") && err.contains("2/2"), "{err}");
    // The recording is whole: in place, nothing partial beside it.
    assert!(std::fs::metadata(&rrd).unwrap().len() > 1000);
    let leftovers: Vec<_> = std::fs::read_dir(rrd.parent().unwrap())
        .unwrap()
        .filter_map(|e| e.ok())
        .filter(|e| e.file_name().to_string_lossy().contains("partial"))
        .collect();
    assert!(leftovers.is_empty(), "{leftovers:?}");
}

/// `hwlv sweep --envelope`: the product of the axes, the plant's physics apart from the
/// controllers' model, each case judged on ground truth; what the controllers must agree on is
/// refused in a plant file, an envelope or a controller's command line.
#[test]
fn an_envelope_climbs_its_cases_with_the_plant_apart_and_refuses_what_must_agree() {
    let plant = scratch("robot-id.toml", "[robot]\nid = \"other\"\n");
    refused(
        &[
            "climb",
            "--direct",
            "--plant-config",
            plant.to_str().unwrap(),
        ],
        &["robot.id", "robot id"],
    );
    let plant = scratch("legs.toml", "[leg]\nl2_m = 0.13\n");
    refused(
        &[
            "climb",
            "--direct",
            "--plant-config",
            plant.to_str().unwrap(),
        ],
        &["leg.l2_m", "geometry"],
    );
    let soft = scratch("soft.toml", "[servo]\nhip_kp_nm_per_rad = 160.0\n");
    refused(
        &[
            "service",
            "planner",
            "--plant-config",
            soft.to_str().unwrap(),
        ],
        &["only the plant"],
    );
    let bad = scratch(
        "bad-envelope.toml",
        "[[axis]]\nname = \"m\"\n[[axis.level]]\nname = \"long legs\"\nset = { \"plant.leg.l3_m\" = 0.2 }\n",
    );
    refused(
        &["sweep", "--envelope", bad.to_str().unwrap(), "--no-file"],
        &["bad-envelope.toml", "plant.leg.l3_m", "cannot differ"],
    );
    // Flat ground (short runs): the plant exact, and with softer servos and less friction.
    let envelope = scratch(
        "envelope.toml",
        "seconds = 60.0\n[[axis]]\nname = \"height_m\"\nkey = \"step_height_m\"\nvalues = [0.0]\n\
         [[axis]]\nname = \"plant\"\n[[axis.level]]\nname = \"exact\"\n[[axis.level]]\nname = \"soft\"\n\
         set = { \"plant.servo.knee_kp_nm_per_rad\" = 160.0, \"plant.environment.ground_friction\" = 0.6 }\n",
    );
    let rrd = scratch("envelope.rrd", "");
    std::fs::remove_file(&rrd).unwrap();
    let o = hwlv(&[
        "sweep",
        "--envelope",
        envelope.to_str().unwrap(),
        "--json",
        "--out",
        rrd.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let j: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(
        (j["cases"].as_u64(), j["fell"].as_u64()),
        (Some(2), Some(0)),
        "{j}"
    );
    let results = j["results"].as_array().unwrap();
    assert_eq!(results[1]["levels"]["plant"], "soft", "{j}");
    for r in results {
        assert_eq!(r["success"], true, "{r}");
        assert!(
            r["fell"].is_null() && r["min_mos_four_m"].as_f64().unwrap() > 0.1,
            "{r}"
        );
        // The planner's own view of its CoG, against the truth.
        assert!(r["max_cog_error_m"].as_f64().unwrap() < 0.01, "{r}");
    }
    assert_eq!(j["pass_rate"], 1.0);
    assert!(std::fs::metadata(&rrd).unwrap().len() > 1000);
}

/// `hwlv bench --cold-build` checks its workspace before it measures anything (the other cases
/// take minutes, the build twenty).
#[test]
fn bench_refuses_a_cold_build_without_a_workspace_at_once() {
    refused(
        &["bench", "--cold-build", "--workspace", "/nonexistent/hwlv"],
        &["--workspace /nonexistent/hwlv"],
    );
    let outside = std::env::temp_dir().join(format!("hwlv-bench-outside-{}", std::process::id()));
    std::fs::create_dir_all(&outside).unwrap();
    let o = hwlv(&[
        "bench",
        "--cold-build",
        "--workspace",
        outside.to_str().unwrap(),
    ]);
    std::fs::remove_dir_all(&outside).unwrap();
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("no Cargo workspace"), "{}", stderr(&o));
}

/// A tmpfs mounted for one test, unmounted when it ends.
struct Mounted(PathBuf);

impl Drop for Mounted {
    fn drop(&mut self) {
        let _ = std::process::Command::new("umount").arg(&self.0).status();
    }
}

#[test]
fn a_full_disk_ends_the_recording_at_once_with_the_reason_and_keeps_the_report() {
    let dir = fresh("full-disk");
    std::fs::create_dir_all(&dir).unwrap();
    let mounted = std::process::Command::new("mount")
        .args(["-t", "tmpfs", "-o", "size=2m", "tmpfs"])
        .arg(&dir)
        .status()
        .is_ok_and(|s| s.success());
    if !mounted {
        eprintln!("skipped: mounting a 2 MB tmpfs needs root");
        return;
    }
    let _unmount = Mounted(dir.clone());
    let rrd = dir.join("climb.rrd");
    let path = rrd.to_str().unwrap();
    let o = hwlv(&[
        "climb",
        "--step-height",
        "0.08",
        "--seconds",
        "10",
        "--json",
        "--out",
        path,
    ]);
    // The climb ran its 10 s and reported them; the status says the run did not do all it
    // was asked.
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert!(
        (v["sim_time_s"].as_f64().unwrap() - 10.0).abs() < 0.01,
        "{v}"
    );
    assert_eq!(v["recording_complete"], false, "{v}");
    let why = v["logger"]["recording_error"].as_str().unwrap();
    assert!(
        why.contains(path) && why.contains("No space left on device"),
        "{why}"
    );
    assert_eq!(v["logger"]["received"]["plant/truth"], 10000, "{v}");
    // Said on stderr when it happened, with the sim time, not when the run ended.
    let err = stderr(&o);
    let said_at: f64 = err
        .split("logger: at ")
        .nth(1)
        .and_then(|t| t.split(' ').next())
        .and_then(|t| t.parse().ok())
        .unwrap_or_else(|| panic!("no error line: {err}"));
    // What the file holds reads back up to shortly before (Rerun's batcher holds the last
    // fraction of a second of wall time, at this pace about a second of sim).
    let o = hwlv(&["inspect", path, "--partial", "--json"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let rec: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let held = rec["duration_s"].as_f64().unwrap();
    assert!(
        held > 1.0 && said_at < held + 2.0 && said_at < 9.0,
        "recorded {held} s, the error said at {said_at} s: {err}"
    );
    eprintln!("the disk filled after {held:.3} s of sim; the logger said so at {said_at:.3} s");
}
