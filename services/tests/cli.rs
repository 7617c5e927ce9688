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

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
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

    let default = hwlv_sim::config::DEFAULT_CONFIG_TOML;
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
fn climb_on_flat_ground_drives_on_and_reports_no_step() {
    let o = hwlv(&["climb", "--step-height", "0", "--json"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["success"], true, "{v}");
    assert_eq!(v["legs_climbed"], 0);
    assert_eq!(v["missed_ticks"], 0);
    let phases = v["phases"].as_array().unwrap();
    assert!(
        phases.iter().any(|p| p["event"]
            .as_str()
            .unwrap()
            .contains("without finding a step")),
        "{v}"
    );
    let o = hwlv(&["climb", "--step-height=-1"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("--step-height"), "{}", stderr(&o));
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
