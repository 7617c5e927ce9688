//! `hwlv plan` end to end, through the same entry point as the binary: the paper's numbers
//! (docs/paper.md §4) for every lifted leg, the JSON schema, and `--config` overrides.
#![allow(clippy::unwrap_used)]

use clap::Parser;
use hwlv_cli::cli::{run, Cli};
use serde_json::Value;

fn plan(args: &[&str]) -> Value {
    let mut argv = vec!["hwlv"];
    argv.extend_from_slice(args);
    let cli = Cli::try_parse_from(argv).unwrap();
    let mut out = Vec::new();
    run(&cli, &mut out).map_err(|e| e.error).unwrap();
    serde_json::from_slice(&out).unwrap()
}

fn num(v: &Value, path: &[&str]) -> f64 {
    let mut cur = v;
    for p in path {
        cur = &cur[*p];
    }
    cur.as_f64()
        .unwrap_or_else(|| panic!("{path:?} is not a number in {v}"))
}

const LEGS: [&str; 4] = ["leg1", "leg2", "leg3", "leg4"];

#[test]
fn json_has_the_documented_fields() {
    let v = plan(&["plan", "--lift", "leg1", "--json"]);
    for key in [
        "lift",
        "bounds",
        "nominal",
        "optimized",
        "chassis_shift_m",
        "max_push_n",
        "solve_us",
    ] {
        assert!(v.get(key).is_some(), "missing `{key}` in {v}");
    }
    for key in ["d_pr_m", "mos_m"] {
        assert!(v["nominal"][key].is_f64() && v["optimized"][key].is_f64());
    }
    for leg in LEGS {
        let c = v["optimized"]["contacts_m"][leg].as_array().unwrap();
        assert_eq!(c.len(), 2);
    }
    assert_eq!(v["lift"], "leg1");
    assert_eq!(v["bounds"], "kinematic", "the default config's bounds mode");
    assert_eq!(v["chassis_shift_m"].as_array().unwrap().len(), 2);
    assert!(num(&v, &["solve_us"]) > 0.0);
}

#[test]
fn paper_bounds_reproduce_section_v_a_for_every_leg() {
    for leg in LEGS {
        let v = plan(&["plan", "--lift", leg, "--bounds", "paper", "--json"]);
        assert!(
            (num(&v, &["nominal", "d_pr_m"]) - 0.07324).abs() < 1e-4,
            "{leg}: {v}"
        );
        assert!(
            (num(&v, &["nominal", "mos_m"]) - 0.07324).abs() < 1e-4,
            "{leg}: {v}"
        );
        assert!(
            (num(&v, &["optimized", "d_pr_m"]) - 0.05166).abs() < 1e-4,
            "{leg}: {v}"
        );
        assert!(
            (num(&v, &["optimized", "mos_m"]) - 0.09278).abs() < 1e-4,
            "{leg}: {v}"
        );
        let moved = v["optimized"]["moved"].as_object().unwrap();
        assert_eq!(moved.len(), 1, "{leg}: one leg moves: {v}");
        let (mover, dx) = moved.iter().next().unwrap();
        assert!(
            (dx.as_f64().unwrap().abs() - 0.15576).abs() < 1e-4,
            "{leg}: {mover} by {dx}"
        );
        let x = v["optimized"]["contacts_m"][mover][0].as_f64().unwrap();
        assert!(x.abs() < 1e-4, "{leg}: {mover} ends at x = {x}");
        assert_eq!(v["bounds"], "paper");
    }
}

#[test]
fn kinematic_bounds_reach_the_higher_margin_for_every_leg() {
    for leg in LEGS {
        let v = plan(&["plan", "--lift", leg, "--bounds", "kinematic", "--json"]);
        assert!(
            (num(&v, &["optimized", "d_pr_m"]) - 0.05166).abs() < 1e-4,
            "{leg}: {v}"
        );
        assert!(
            (num(&v, &["optimized", "mos_m"]) - 0.10333).abs() < 1e-4,
            "{leg}: {v}"
        );
        assert!(num(&v, &["max_push_n"]) > 3.0);
    }
}

#[test]
fn config_file_overrides_the_default() {
    let dir = std::env::temp_dir().join(format!("hwlv-plan-e2e-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let file = dir.join("low-friction.toml");
    let text = hwlv_model::config::DEFAULT_CONFIG_TOML
        .replace("ground_friction = 0.8", "ground_friction = 0.3");
    std::fs::write(&file, text).unwrap();
    let default = plan(&["plan", "--lift", "leg2", "--json"]);
    let low = plan(&[
        "--config",
        file.to_str().unwrap(),
        "plan",
        "--lift",
        "leg2",
        "--json",
    ]);
    assert!(
        num(&low, &["max_push_n"]) < num(&default, &["max_push_n"]) - 1.0,
        "less friction allows less push: {} vs {}",
        num(&low, &["max_push_n"]),
        num(&default, &["max_push_n"])
    );
    std::fs::remove_dir_all(&dir).unwrap();
}
