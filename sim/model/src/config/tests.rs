#![allow(clippy::unwrap_used)]
use super::*;

fn with(replace: &str, by: &str) -> Result<Config, ConfigError> {
    assert!(
        DEFAULT_CONFIG_TOML.contains(replace),
        "test setup: `{replace}` not in the default"
    );
    let text = DEFAULT_CONFIG_TOML.replacen(replace, by, 1);
    Config::from_toml_str(&text, Path::new("my.toml"))
}

#[test]
fn default_is_valid_and_has_paper_values() {
    let c = Config::default();
    assert_eq!(c.leg.l2_m, 0.125);
    assert_eq!(c.leg.l3_m, 0.175);
    assert_eq!(c.sensor.linear_stiffness_n_per_m, 5000.0);
    assert!(
        (c.sensor.torsional_stiffness_nm_per_rad - 0.25 * 180.0 / std::f64::consts::PI).abs()
            < 1e-9
    );
    assert_eq!(c.planner.bounds, BoundsMode::Kinematic);
}

#[test]
fn round_trips_through_toml() {
    let c = Config::default();
    let back = Config::from_toml_str(&c.to_toml_string(), Path::new("x.toml")).unwrap();
    assert_eq!(c, back);
}

#[test]
fn missing_key_is_named() {
    let e = with("l2_m = 0.125\n", "").unwrap_err();
    assert_eq!(e.key(), Some("leg.l2_m"), "{e}");
    let msg = e.to_string();
    assert!(
        msg.contains("my.toml") && msg.contains("missing field"),
        "{msg}"
    );
}

#[test]
fn unknown_key_is_named() {
    let e = with("l2_m = 0.125\n", "l2_m = 0.125\nl4_m = 0.1\n").unwrap_err();
    assert_eq!(e.key(), Some("leg.l4_m"), "{e}");
    assert!(e.to_string().contains("unknown field"), "{e}");
    let e = with("[detection]", "[detections]\nx = 1\n[detection]").unwrap_err();
    assert_eq!(e.key(), Some("detections"), "{e}");
}

#[test]
fn wrong_type_is_named() {
    let e = with("radius_m = 0.04", "radius_m = \"0.04\"").unwrap_err();
    assert_eq!(e.key(), Some("wheel.radius_m"), "{e}");
    assert!(e.to_string().contains("invalid type"), "{e}");
    let e = with("bounds = \"kinematic\"", "bounds = \"magic\"").unwrap_err();
    assert_eq!(e.key(), Some("planner.bounds"), "{e}");
}

#[test]
fn syntax_error_names_file() {
    let e = Config::from_toml_str("[leg\nl2_m = ", Path::new("broken.toml")).unwrap_err();
    assert!(matches!(e, ConfigError::Syntax { .. }));
    assert!(e.to_string().contains("broken.toml"), "{e}");
}

#[test]
fn a_syntax_error_keeps_its_line_column_and_caret() {
    let text = "[gait]\nfoo = = 1\n";
    let e = Config::from_toml_str(text, Path::new("broken.toml")).unwrap_err();
    let shown = e.to_string();
    assert!(shown.contains("line 2, column 7"), "{shown}");
    let lines: Vec<&str> = shown.lines().collect();
    // The offending line, and the caret under its second `=` on the next.
    let at = lines.iter().position(|l| l.ends_with("foo = = 1")).unwrap();
    let bad = lines[at].find("foo").unwrap() + "foo = ".len();
    assert_eq!(lines[at + 1].find('^'), Some(bad), "{shown}");
}

#[test]
fn negative_mass_and_stiffness_are_refused() {
    let e = with("body_mass_kg = 5.0", "body_mass_kg = -5.0").unwrap_err();
    assert_eq!(e.key(), Some("chassis.body_mass_kg"));
    assert!(e.to_string().contains("must be positive"), "{e}");
    let e = with(
        "linear_stiffness_n_per_m = 5000.0",
        "linear_stiffness_n_per_m = -1.0",
    )
    .unwrap_err();
    assert_eq!(e.key(), Some("sensor.linear_stiffness_n_per_m"));
    let e = with(
        "torsional_stiffness_nm_per_rad = 14.323944878270581",
        "torsional_stiffness_nm_per_rad = 0.0",
    )
    .unwrap_err();
    assert_eq!(e.key(), Some("sensor.torsional_stiffness_nm_per_rad"));
    let e = with("ground_friction = 0.8", "ground_friction = nan").unwrap_err();
    assert_eq!(e.key(), Some("environment.ground_friction"));
}

#[test]
fn unreachable_nominal_posture_is_refused() {
    let e = with(
        "front_nominal_deg = [0.0, 50.0, -50.0]",
        "front_nominal_deg = [0.0, 50.0, 50.0]",
    )
    .unwrap_err();
    assert_eq!(e.key(), Some("leg.front_nominal_deg"));
    assert!(
        e.to_string().contains("cannot reach the nominal posture"),
        "{e}"
    );
    let e = with(
        "rear_nominal_deg = [0.0, -50.0, 50.0]",
        "rear_nominal_deg = [0.0, -170.0, 50.0]",
    )
    .unwrap_err();
    assert_eq!(e.key(), Some("leg.rear_nominal_deg"));
    let e = with(
        "front_nominal_deg = [0.0, 50.0, -50.0]",
        "front_nominal_deg = [0.0, 10.0, -10.0]",
    )
    .unwrap_err();
    assert!(e.to_string().contains("singularity"), "{e}");
}

#[test]
fn sensor_must_fit_in_shank() {
    let e = with("rest_length_m = 0.03", "rest_length_m = 0.2").unwrap_err();
    assert_eq!(e.key(), Some("sensor.rest_length_m"));
}

#[test]
fn robot_id_must_be_one_key_chunk() {
    let e = with("id = \"hwlv1\"", "id = \"a/b\"").unwrap_err();
    assert_eq!(e.key(), Some("robot.id"), "{e}");
}

#[test]
fn seamed_treads_are_refused() {
    let e = with(
            "[[terrain.steps]]\nstart_x_m = 0.5",
            "[[terrain.steps]]\nstart_x_m = 2.5\nheight_m = 0.12\nlength_m = 1.0\n[[terrain.steps]]\nstart_x_m = 0.5",
        )
        .unwrap_err();
    assert_eq!(e.key(), Some("terrain.steps[1]"), "{e}");
    assert!(e.to_string().contains("one box"), "{e}");
}

#[test]
fn unreadable_file_is_named() {
    let e = Config::from_file(Path::new("/nonexistent/hwlv.toml")).unwrap_err();
    assert!(e.to_string().contains("/nonexistent/hwlv.toml"), "{e}");
}
