//! The robot's configuration: one TOML file with every physical and control parameter.
//!
//! The default (`config/default.toml`) is embedded, so the binary runs with no file. A file given
//! by the user is parsed strictly: a missing key, an unknown key, a wrong type or a physically
//! invalid value is a [`ConfigError`] that names the file, the key and the reason.

use std::fmt;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

mod overlay;

/// The embedded default configuration, as text.
pub const DEFAULT_CONFIG_TOML: &str = include_str!("../config/default.toml");

/// Name used for the embedded default in error messages.
pub const DEFAULT_CONFIG_NAME: &str = "<embedded default config>";

/// The whole configuration. See `config/default.toml` for the meaning and unit of every key.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Config {
    pub robot: RobotSection,
    pub environment: EnvironmentConfig,
    pub chassis: ChassisConfig,
    pub leg: LegConfig,
    pub sensor: SensorConfig,
    pub wheel: WheelConfig,
    pub servo: ServoConfig,
    pub sim: SimConfig,
    pub terrain: TerrainConfig,
    pub planner: PlannerConfig,
    pub detection: DetectionConfig,
    pub control: ControlConfig,
    pub gait: GaitConfig,
    pub logger: LoggerConfig,
}

/// `[robot]`
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RobotSection {
    pub id: String,
}

/// `[environment]`
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EnvironmentConfig {
    pub gravity_m_s2: f64,
    pub ground_friction: f64,
}

/// `[chassis]`
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ChassisConfig {
    pub body_mass_kg: f64,
    pub size_m: [f64; 3],
    pub hip_offset_x_m: f64,
    pub hip_offset_y_m: f64,
    pub hip_offset_z_m: f64,
}

/// `[leg]`
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LegConfig {
    pub l1_m: f64,
    pub l2_m: f64,
    pub l3_m: f64,
    pub hip_mass_kg: f64,
    pub thigh_mass_kg: f64,
    pub shank_mass_kg: f64,
    pub sensor_mass_kg: f64,
    pub abduction_limits_deg: [f64; 2],
    pub hip_pitch_limits_deg: [f64; 2],
    pub front_knee_limits_deg: [f64; 2],
    pub rear_knee_limits_deg: [f64; 2],
    pub front_nominal_deg: [f64; 3],
    pub rear_nominal_deg: [f64; 3],
}

/// `[sensor]`: the spring force sensor of section III.C.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SensorConfig {
    pub linear_stiffness_n_per_m: f64,
    pub torsional_stiffness_nm_per_rad: f64,
    pub lever_m: f64,
    pub rest_length_m: f64,
    pub rest_angle_rad: f64,
    pub linear_damping_n_s_per_m: f64,
    pub torsional_damping_nm_s_per_rad: f64,
    pub extension_limits_m: [f64; 2],
    pub torsion_limits_rad: [f64; 2],
}

/// `[wheel]`
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WheelConfig {
    pub radius_m: f64,
    pub width_m: f64,
    pub mass_kg: f64,
    pub shape: WheelShape,
}

/// The wheel's collision shape in the plant.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum WheelShape {
    /// A sphere of the wheel radius: one contact point.
    Ball,
    /// A cylinder of the wheel radius and width along the axle.
    Cylinder,
}

/// `[servo]`: the joint servos (PD + velocity feed-forward + torque limit).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ServoConfig {
    pub abduction_kp_nm_per_rad: f64,
    pub abduction_kd_nm_s_per_rad: f64,
    pub hip_kp_nm_per_rad: f64,
    pub hip_kd_nm_s_per_rad: f64,
    pub hip_max_torque_nm: f64,
    pub knee_kp_nm_per_rad: f64,
    pub knee_kd_nm_s_per_rad: f64,
    pub knee_max_torque_nm: f64,
    pub wheel_kp_nm_per_rad: f64,
    pub wheel_kd_nm_s_per_rad: f64,
    pub wheel_max_torque_nm: f64,
    pub out_of_range: OutOfRange,
    pub watchdog_s: f64,
}

/// What the servos do with a target beyond the joint limits.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum OutOfRange {
    /// Move to the nearest limit.
    Clamp,
    /// Keep the last accepted target.
    Refuse,
}

/// `[sim]`: the plant's integration and measurement model.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SimConfig {
    pub time_step_s: f64,
    pub solver_substeps: u32,
    pub pgs_iterations: u32,
    pub link_radius_m: f64,
    pub seed: u64,
    pub encoder_noise_rad: f64,
    pub encoder_resolution_rad: f64,
    pub spring_extension_noise_m: f64,
    pub spring_torsion_noise_rad: f64,
    pub imu_noise_rad: f64,
}

/// `[terrain]`: flat ground and steps.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TerrainConfig {
    pub ground_size_m: [f64; 2],
    #[serde(default)]
    pub steps: Vec<StepConfig>,
}

/// `[[terrain.steps]]`: one box standing on the ground.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StepConfig {
    pub start_x_m: f64,
    pub height_m: f64,
    pub length_m: f64,
}

/// How the redistribution optimiser bounds the support legs' x coordinates (section V.A).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum BoundsMode {
    /// The nominal x is each leg's outer limit and x = 0 its inner limit (the paper's choice).
    Paper,
    /// The reachable x range at the current ankle height, a knee margin away from the singularity.
    Kinematic,
}

impl fmt::Display for BoundsMode {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            BoundsMode::Paper => "paper",
            BoundsMode::Kinematic => "kinematic",
        })
    }
}

impl std::str::FromStr for BoundsMode {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "paper" => Ok(BoundsMode::Paper),
            "kinematic" => Ok(BoundsMode::Kinematic),
            other => Err(format!(
                "unknown bounds mode `{other}` (expected `paper` or `kinematic`)"
            )),
        }
    }
}

/// `[planner]`
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlannerConfig {
    pub bounds: BoundsMode,
    pub knee_margin_deg: f64,
    pub abduction_margin_deg: f64,
    pub min_mos_m: f64,
    pub mos_estimate_error_m: f64,
    pub max_tilt_deg: f64,
    pub objective_tolerance_m: f64,
    pub climb_force_x_n: f64,
    pub push_safety_factor: f64,
    /// Sensing states missing this long (sim time) are stale: the gap is a hold.
    pub input_stale_s: f64,
}

/// `[detection]`: step detection by force (section V).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DetectionConfig {
    pub force_x_threshold_n: f64,
    pub hold_s: f64,
    pub contact_force_n: f64,
    pub end_stop_margin_deg: f64,
}

/// `[gait]`: the gait sequence of section V.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GaitConfig {
    pub drive_wheel_rad_s: f64,
    pub max_drive_distance_m: f64,
    pub stop_s: f64,
    pub face_force_n: f64,
    pub relax_s: f64,
    pub relax_force_n: f64,
    pub stall_s: f64,
    pub edge_margin_m: f64,
    pub edge_clearance_m: f64,
    pub face_gap_m: f64,
    pub over_edge_shortfall_m: f64,
    pub max_lower_m: f64,
    pub max_raise_m: f64,
    pub detect_after_s: f64,
    pub level_gain_m_s_per_n: f64,
    pub level_speed_m_s: f64,
    pub level_tolerance: f64,
    pub level_max_s: f64,
    pub trim_wait_s: f64,
    pub trim_abduction_margin_deg: f64,
    pub trim_lookahead_m: f64,
    pub relief_gain_m_per_n_s: f64,
    pub relief_filter_s: f64,
    pub relief_speed_m_s: f64,
    pub relief_deadband_n: f64,
    pub relief_max_m: f64,
    pub cog_hold_gain_per_s: f64,
    pub cog_hold_speed_m_s: f64,
    pub cog_hold_deadband_m: f64,
    pub cog_hold_max_m: f64,
    pub min_step_m: f64,
    pub max_approach_m: f64,
    pub relocate_speed_m_s: f64,
    pub shift_speed_m_s: f64,
    pub free_leg_speed_m_s: f64,
    pub settle_s: f64,
    pub lift_clear_m: f64,
    pub back_off_m: f64,
    pub unloaded_tolerance_n: f64,
    pub climb_kp_m_s_per_n: f64,
    pub climb_velocity_z_m_s: f64,
    pub approach_speed_m_s: f64,
    pub force_filter_s: f64,
    pub end_force_n: f64,
    pub end_hold_s: f64,
    pub over_rise_m: f64,
    pub over_edge_m: f64,
    pub touchdown_force_n: f64,
}

/// `[control]`: the leg tip controller (section IV).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ControlConfig {
    pub tip_gain_per_s: f64,
    pub max_tip_speed_m_s: f64,
    pub jacobian_damping_m: f64,
    pub wheel_accel_rad_s2: f64,
    /// Planner commands missing this long (sim time) are stale: leg control holds the posture.
    pub command_stale_s: f64,
}

/// `[logger]`: how the logger writes its Rerun recording.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LoggerConfig {
    /// The 3D scene (the leg links' poses, the force arrows) and the joint angles are written
    /// every this many plant ticks; the chassis pose, its height and pitch and the sensed forces
    /// every tick.
    pub scene_every_ticks: u32,
    /// Plant ticks gathered into one chunk per entity before they go to the recording: the
    /// most a SIGKILL can lose, beside what the operating system had not written.
    pub batch_ticks: u32,
    /// Length of the force arrows in the 3D view, m per N.
    pub force_arrow_m_per_n: f64,
}

/// What was wrong with a configuration, and where.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum ConfigError {
    /// The file could not be read.
    #[error("config `{file}`: cannot read the file: {reason}")]
    Io { file: PathBuf, reason: String },
    /// The text is not valid TOML.
    #[error("config `{file}`: not valid TOML: {reason}")]
    Syntax { file: PathBuf, reason: String },
    /// A key is missing, unknown or of the wrong type.
    #[error("config `{file}`: key `{key}`: {reason}")]
    Key {
        file: PathBuf,
        key: String,
        reason: String,
    },
    /// A value is well-typed but physically invalid.
    #[error("config `{file}`: key `{key}`: {reason}")]
    Invalid {
        file: PathBuf,
        key: String,
        reason: String,
    },
}

impl ConfigError {
    /// The dotted key the error is about, if it is about one.
    pub fn key(&self) -> Option<&str> {
        match self {
            ConfigError::Key { key, .. } | ConfigError::Invalid { key, .. } => Some(key),
            _ => None,
        }
    }
}

impl Default for Config {
    /// The embedded default configuration.
    fn default() -> Self {
        // The embedded default is checked by a unit test; failing here is a build defect.
        #[allow(clippy::expect_used)]
        Config::from_toml_str(DEFAULT_CONFIG_TOML, Path::new(DEFAULT_CONFIG_NAME))
            .expect("the embedded default config is valid")
    }
}

impl Config {
    /// Reads and validates a configuration file.
    pub fn from_file(path: &Path) -> Result<Config, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|e| ConfigError::Io {
            file: path.to_owned(),
            reason: e.to_string(),
        })?;
        Config::from_toml_str(&text, path)
    }

    /// The file at `path` if given, else the embedded default.
    pub fn load(path: Option<&Path>) -> Result<Config, ConfigError> {
        match path {
            Some(p) => Config::from_file(p),
            None => Config::from_toml_str(DEFAULT_CONFIG_TOML, Path::new(DEFAULT_CONFIG_NAME)),
        }
    }

    /// Parses and validates TOML text; `file` names the source in errors.
    pub fn from_toml_str(text: &str, file: &Path) -> Result<Config, ConfigError> {
        let table: toml::Table = toml::from_str(text).map_err(|e| syntax_error(file, &e))?;
        let config: Config =
            serde_path_to_error::deserialize(table).map_err(|e| key_error(file, e))?;
        config.validate(file)?;
        Ok(config)
    }

    /// Checks that every value is physically meaningful.
    pub fn validate(&self, file: &Path) -> Result<(), ConfigError> {
        Validator { file }.run(self)
    }

    /// The configuration as TOML text (round-trips through [`Config::from_toml_str`]).
    pub fn to_toml_string(&self) -> String {
        // Serialising plain numbers, strings and arrays cannot fail.
        toml::to_string(self).unwrap_or_default()
    }
}

/// A TOML syntax error as the parser draws it: line, column and the offending line with a caret
/// under the fault, on lines of their own.
fn syntax_error(file: &Path, e: &toml::de::Error) -> ConfigError {
    ConfigError::Syntax {
        file: file.to_owned(),
        reason: e.to_string().trim_end().to_owned(),
    }
}

fn one_line(s: &str) -> String {
    s.split('\n')
        .map(str::trim_end)
        .filter(|l| !l.is_empty())
        .collect::<Vec<_>>()
        .join(" | ")
}

fn key_error(file: &Path, e: serde_path_to_error::Error<toml::de::Error>) -> ConfigError {
    let path = e.path().to_string();
    let reason = one_line(&e.inner().to_string());
    // serde reports a missing field at the enclosing table; name the field itself.
    let key = match extract_backticked(&reason) {
        Some(f) if reason.starts_with("missing field") && !path.ends_with(&f) => {
            if path == "." || path.is_empty() {
                f
            } else {
                format!("{path}.{f}")
            }
        }
        _ => path,
    };
    ConfigError::Key {
        file: file.to_owned(),
        key,
        reason,
    }
}

fn extract_backticked(s: &str) -> Option<String> {
    let start = s.find('`')? + 1;
    let len = s[start..].find('`')?;
    Some(s[start..start + len].to_owned())
}

struct Validator<'a> {
    file: &'a Path,
}

impl Validator<'_> {
    fn err(&self, key: &str, reason: impl Into<String>) -> ConfigError {
        ConfigError::Invalid {
            file: self.file.to_owned(),
            key: key.to_owned(),
            reason: reason.into(),
        }
    }

    fn finite(&self, key: &str, v: f64) -> Result<(), ConfigError> {
        if v.is_finite() {
            Ok(())
        } else {
            Err(self.err(key, format!("must be a finite number, got {v}")))
        }
    }

    fn positive(&self, key: &str, v: f64) -> Result<(), ConfigError> {
        self.finite(key, v)?;
        if v > 0.0 {
            Ok(())
        } else {
            Err(self.err(key, format!("must be positive, got {v}")))
        }
    }

    fn non_negative(&self, key: &str, v: f64) -> Result<(), ConfigError> {
        self.finite(key, v)?;
        if v >= 0.0 {
            Ok(())
        } else {
            Err(self.err(key, format!("must not be negative, got {v}")))
        }
    }

    fn range(&self, key: &str, r: [f64; 2]) -> Result<(), ConfigError> {
        self.finite(key, r[0])?;
        self.finite(key, r[1])?;
        if r[0] < r[1] {
            Ok(())
        } else {
            Err(self.err(
                key,
                format!(
                    "must be [min, max] with min < max, got [{}, {}]",
                    r[0], r[1]
                ),
            ))
        }
    }

    fn within(
        &self,
        key: &str,
        v: f64,
        limits: [f64; 2],
        limits_key: &str,
    ) -> Result<(), ConfigError> {
        if v >= limits[0] && v <= limits[1] {
            Ok(())
        } else {
            Err(self.err(
                key,
                format!(
                    "the leg cannot reach the nominal posture: {v} is outside `{limits_key}` [{}, {}]",
                    limits[0], limits[1]
                ),
            ))
        }
    }

    fn run(&self, c: &Config) -> Result<(), ConfigError> {
        if let Err(e) = hwlv_protocol::RobotId::new(c.robot.id.clone()) {
            return Err(self.err("robot.id", e.to_string()));
        }

        self.positive("environment.gravity_m_s2", c.environment.gravity_m_s2)?;
        self.non_negative("environment.ground_friction", c.environment.ground_friction)?;

        let ch = &c.chassis;
        self.positive("chassis.body_mass_kg", ch.body_mass_kg)?;
        for (i, s) in ch.size_m.iter().enumerate() {
            self.positive(&format!("chassis.size_m[{i}]"), *s)?;
        }
        self.positive("chassis.hip_offset_x_m", ch.hip_offset_x_m)?;
        self.positive("chassis.hip_offset_y_m", ch.hip_offset_y_m)?;
        self.finite("chassis.hip_offset_z_m", ch.hip_offset_z_m)?;

        let l = &c.leg;
        self.positive("leg.l1_m", l.l1_m)?;
        self.positive("leg.l2_m", l.l2_m)?;
        self.positive("leg.l3_m", l.l3_m)?;
        self.positive("leg.hip_mass_kg", l.hip_mass_kg)?;
        self.positive("leg.thigh_mass_kg", l.thigh_mass_kg)?;
        self.positive("leg.shank_mass_kg", l.shank_mass_kg)?;
        self.positive("leg.sensor_mass_kg", l.sensor_mass_kg)?;
        self.range("leg.abduction_limits_deg", l.abduction_limits_deg)?;
        self.range("leg.hip_pitch_limits_deg", l.hip_pitch_limits_deg)?;
        self.range("leg.front_knee_limits_deg", l.front_knee_limits_deg)?;
        self.range("leg.rear_knee_limits_deg", l.rear_knee_limits_deg)?;
        if l.front_knee_limits_deg[0] >= 0.0 || l.front_knee_limits_deg[1] > 0.0 {
            return Err(self.err(
                "leg.front_knee_limits_deg",
                "front knees bend to θ3 < 0: the range must lie in [-180, 0]",
            ));
        }
        if l.rear_knee_limits_deg[0] < 0.0 || l.rear_knee_limits_deg[1] <= 0.0 {
            return Err(self.err(
                "leg.rear_knee_limits_deg",
                "rear knees bend to θ3 > 0: the range must lie in [0, 180]",
            ));
        }
        for (key, nominal, knee) in [
            (
                "leg.front_nominal_deg",
                l.front_nominal_deg,
                ("leg.front_knee_limits_deg", l.front_knee_limits_deg),
            ),
            (
                "leg.rear_nominal_deg",
                l.rear_nominal_deg,
                ("leg.rear_knee_limits_deg", l.rear_knee_limits_deg),
            ),
        ] {
            for v in nominal {
                self.finite(key, v)?;
            }
            self.within(
                key,
                nominal[0],
                l.abduction_limits_deg,
                "leg.abduction_limits_deg",
            )?;
            self.within(
                key,
                nominal[1],
                l.hip_pitch_limits_deg,
                "leg.hip_pitch_limits_deg",
            )?;
            self.within(key, nominal[2], knee.1, knee.0)?;
            if nominal[2].abs() < c.planner.knee_margin_deg {
                return Err(self.err(
                    key,
                    format!(
                        "the leg cannot hold the nominal posture: knee |θ3| = {}° is closer to the singularity than planner.knee_margin_deg = {}°",
                        nominal[2].abs(),
                        c.planner.knee_margin_deg
                    ),
                ));
            }
        }

        let s = &c.sensor;
        self.positive(
            "sensor.linear_stiffness_n_per_m",
            s.linear_stiffness_n_per_m,
        )?;
        self.positive(
            "sensor.torsional_stiffness_nm_per_rad",
            s.torsional_stiffness_nm_per_rad,
        )?;
        self.positive("sensor.lever_m", s.lever_m)?;
        self.positive("sensor.rest_length_m", s.rest_length_m)?;
        self.finite("sensor.rest_angle_rad", s.rest_angle_rad)?;
        self.non_negative(
            "sensor.linear_damping_n_s_per_m",
            s.linear_damping_n_s_per_m,
        )?;
        self.non_negative(
            "sensor.torsional_damping_nm_s_per_rad",
            s.torsional_damping_nm_s_per_rad,
        )?;
        self.range("sensor.extension_limits_m", s.extension_limits_m)?;
        self.range("sensor.torsion_limits_rad", s.torsion_limits_rad)?;
        if s.lever_m + s.rest_length_m + s.extension_limits_m[1] >= l.l3_m {
            return Err(self.err(
                "sensor.rest_length_m",
                format!(
                    "the sensor (lever {} m + rest length {} m + travel {} m) must fit inside leg.l3_m = {} m",
                    s.lever_m, s.rest_length_m, s.extension_limits_m[1], l.l3_m
                ),
            ));
        }
        if s.rest_length_m + s.extension_limits_m[0] <= 0.0 {
            return Err(self.err(
                "sensor.extension_limits_m",
                "the spring would compress to zero length before its end stop",
            ));
        }

        let w = &c.wheel;
        self.positive("wheel.radius_m", w.radius_m)?;
        self.positive("wheel.width_m", w.width_m)?;
        self.positive("wheel.mass_kg", w.mass_kg)?;

        let sv = &c.servo;
        for (key, v) in [
            ("servo.abduction_kp_nm_per_rad", sv.abduction_kp_nm_per_rad),
            ("servo.hip_kp_nm_per_rad", sv.hip_kp_nm_per_rad),
            ("servo.hip_max_torque_nm", sv.hip_max_torque_nm),
            ("servo.knee_kp_nm_per_rad", sv.knee_kp_nm_per_rad),
            ("servo.knee_max_torque_nm", sv.knee_max_torque_nm),
            ("servo.wheel_kp_nm_per_rad", sv.wheel_kp_nm_per_rad),
            ("servo.wheel_max_torque_nm", sv.wheel_max_torque_nm),
            ("servo.watchdog_s", sv.watchdog_s),
        ] {
            self.positive(key, v)?;
        }
        for (key, v) in [
            (
                "servo.abduction_kd_nm_s_per_rad",
                sv.abduction_kd_nm_s_per_rad,
            ),
            ("servo.hip_kd_nm_s_per_rad", sv.hip_kd_nm_s_per_rad),
            ("servo.knee_kd_nm_s_per_rad", sv.knee_kd_nm_s_per_rad),
            ("servo.wheel_kd_nm_s_per_rad", sv.wheel_kd_nm_s_per_rad),
        ] {
            self.non_negative(key, v)?;
        }

        let sim = &c.sim;
        self.positive("sim.time_step_s", sim.time_step_s)?;
        if sim.time_step_s > 0.01 {
            return Err(self.err(
                "sim.time_step_s",
                format!(
                    "{} s is too coarse for the spring sensor (at most 0.01 s)",
                    sim.time_step_s
                ),
            ));
        }
        if sim.solver_substeps == 0 || sim.solver_substeps > 64 {
            return Err(self.err("sim.solver_substeps", "must be 1 to 64"));
        }
        if sim.pgs_iterations == 0 || sim.pgs_iterations > 64 {
            return Err(self.err("sim.pgs_iterations", "must be 1 to 64"));
        }
        self.positive("sim.link_radius_m", sim.link_radius_m)?;
        for (key, v) in [
            ("sim.encoder_noise_rad", sim.encoder_noise_rad),
            ("sim.encoder_resolution_rad", sim.encoder_resolution_rad),
            ("sim.spring_extension_noise_m", sim.spring_extension_noise_m),
            ("sim.spring_torsion_noise_rad", sim.spring_torsion_noise_rad),
            ("sim.imu_noise_rad", sim.imu_noise_rad),
        ] {
            self.non_negative(key, v)?;
        }

        let t = &c.terrain;
        self.positive("terrain.ground_size_m[0]", t.ground_size_m[0])?;
        self.positive("terrain.ground_size_m[1]", t.ground_size_m[1])?;
        for (i, st) in t.steps.iter().enumerate() {
            self.finite(&format!("terrain.steps[{i}].start_x_m"), st.start_x_m)?;
            self.positive(&format!("terrain.steps[{i}].height_m"), st.height_m)?;
            self.positive(&format!("terrain.steps[{i}].length_m"), st.length_m)?;
            // Two boxes of one height that touch would make a seam in a tread, where contacts
            // catch on rapier's internal edges: such a tread must be one box.
            for (j, other) in t.steps.iter().enumerate().take(i) {
                let touch = st.start_x_m <= other.start_x_m + other.length_m + 1e-9
                    && other.start_x_m <= st.start_x_m + st.length_m + 1e-9;
                if touch && (st.height_m - other.height_m).abs() < 1e-9 {
                    return Err(self.err(
                        &format!("terrain.steps[{i}]"),
                        format!("touches terrain.steps[{j}] at the same height: make them one box (a seam in a tread catches wheels)"),
                    ));
                }
            }
        }

        let p = &c.planner;
        self.non_negative("planner.knee_margin_deg", p.knee_margin_deg)?;
        if p.knee_margin_deg >= 90.0 {
            return Err(self.err("planner.knee_margin_deg", "must be below 90°"));
        }
        self.non_negative("planner.abduction_margin_deg", p.abduction_margin_deg)?;
        let (lo, hi) = (c.leg.abduction_limits_deg[0], c.leg.abduction_limits_deg[1]);
        if 2.0 * p.abduction_margin_deg >= hi - lo {
            return Err(self.err(
                "planner.abduction_margin_deg",
                format!("must be below half the abduction range [{lo}°, {hi}°]"),
            ));
        }
        self.non_negative("planner.min_mos_m", p.min_mos_m)?;
        self.non_negative("planner.mos_estimate_error_m", p.mos_estimate_error_m)?;
        self.positive("planner.max_tilt_deg", p.max_tilt_deg)?;
        if p.max_tilt_deg >= 90.0 {
            return Err(self.err("planner.max_tilt_deg", "must be below 90°"));
        }
        self.positive("planner.objective_tolerance_m", p.objective_tolerance_m)?;
        self.finite("planner.climb_force_x_n", p.climb_force_x_n)?;
        if p.climb_force_x_n >= 0.0 {
            return Err(self.err(
                "planner.climb_force_x_n",
                format!(
                    "must be negative (the step pushes the wheel back), got {}",
                    p.climb_force_x_n
                ),
            ));
        }
        self.positive("planner.push_safety_factor", p.push_safety_factor)?;
        if p.push_safety_factor > 1.0 {
            return Err(self.err("planner.push_safety_factor", "must be at most 1"));
        }

        self.positive(
            "detection.force_x_threshold_n",
            c.detection.force_x_threshold_n,
        )?;
        self.non_negative("detection.hold_s", c.detection.hold_s)?;
        self.positive("detection.contact_force_n", c.detection.contact_force_n)?;
        self.non_negative(
            "detection.end_stop_margin_deg",
            c.detection.end_stop_margin_deg,
        )?;
        self.positive("control.tip_gain_per_s", c.control.tip_gain_per_s)?;
        self.positive("control.max_tip_speed_m_s", c.control.max_tip_speed_m_s)?;
        self.non_negative("control.jacobian_damping_m", c.control.jacobian_damping_m)?;
        self.positive("control.wheel_accel_rad_s2", c.control.wheel_accel_rad_s2)?;
        // Stale commands must be seen before the drives' watchdog trips, and inputs no sooner
        // than a few ticks (a lost message or two is not a stale stream).
        let tick = c.sim.time_step_s;
        for (key, v, most) in [
            (
                "control.command_stale_s",
                c.control.command_stale_s,
                c.servo.watchdog_s,
            ),
            ("planner.input_stale_s", c.planner.input_stale_s, 10.0),
        ] {
            if !(v.is_finite() && v >= 2.0 * tick && v < most) {
                return Err(self.err(
                    key,
                    format!(
                        "must be at least two ticks ({} s) and below {most} s, got {v}",
                        2.0 * tick
                    ),
                ));
            }
        }
        for (key, v) in [
            ("logger.scene_every_ticks", c.logger.scene_every_ticks),
            ("logger.batch_ticks", c.logger.batch_ticks),
        ] {
            if v == 0 || v > 100_000 {
                return Err(self.err(key, "must be 1 to 100000"));
            }
        }
        self.positive("logger.force_arrow_m_per_n", c.logger.force_arrow_m_per_n)?;
        let g = &c.gait;
        self.finite("gait.drive_wheel_rad_s", g.drive_wheel_rad_s)?;
        for (key, v) in [
            ("gait.max_drive_distance_m", g.max_drive_distance_m),
            ("gait.relocate_speed_m_s", g.relocate_speed_m_s),
            ("gait.shift_speed_m_s", g.shift_speed_m_s),
            ("gait.free_leg_speed_m_s", g.free_leg_speed_m_s),
            ("gait.lift_clear_m", g.lift_clear_m),
            ("gait.unloaded_tolerance_n", g.unloaded_tolerance_n),
            ("gait.climb_velocity_z_m_s", g.climb_velocity_z_m_s),
            ("gait.approach_speed_m_s", g.approach_speed_m_s),
            ("gait.end_force_n", g.end_force_n),
            ("gait.over_edge_m", g.over_edge_m),
            ("gait.touchdown_force_n", g.touchdown_force_n),
        ] {
            self.positive(key, v)?;
        }
        for (key, v) in [
            ("gait.force_filter_s", g.force_filter_s),
            ("gait.back_off_m", g.back_off_m),
            ("gait.stop_s", g.stop_s),
            ("gait.face_force_n", g.face_force_n),
            ("gait.relax_s", g.relax_s),
            ("gait.relax_force_n", g.relax_force_n),
            ("gait.stall_s", g.stall_s),
            ("gait.edge_margin_m", g.edge_margin_m),
            ("gait.edge_clearance_m", g.edge_clearance_m),
            ("gait.face_gap_m", g.face_gap_m),
            ("gait.over_edge_shortfall_m", g.over_edge_shortfall_m),
            ("gait.max_lower_m", g.max_lower_m),
            ("gait.max_raise_m", g.max_raise_m),
            ("gait.detect_after_s", g.detect_after_s),
            ("gait.level_gain_m_s_per_n", g.level_gain_m_s_per_n),
            ("gait.level_speed_m_s", g.level_speed_m_s),
            ("gait.level_tolerance", g.level_tolerance),
            ("gait.level_max_s", g.level_max_s),
            ("gait.trim_wait_s", g.trim_wait_s),
            (
                "gait.trim_abduction_margin_deg",
                g.trim_abduction_margin_deg,
            ),
            ("gait.trim_lookahead_m", g.trim_lookahead_m),
            ("gait.relief_gain_m_per_n_s", g.relief_gain_m_per_n_s),
            ("gait.relief_filter_s", g.relief_filter_s),
            ("gait.relief_speed_m_s", g.relief_speed_m_s),
            ("gait.relief_deadband_n", g.relief_deadband_n),
            ("gait.relief_max_m", g.relief_max_m),
            ("gait.cog_hold_gain_per_s", g.cog_hold_gain_per_s),
            ("gait.cog_hold_speed_m_s", g.cog_hold_speed_m_s),
            ("gait.cog_hold_deadband_m", g.cog_hold_deadband_m),
            ("gait.cog_hold_max_m", g.cog_hold_max_m),
            ("gait.min_step_m", g.min_step_m),
            ("gait.max_approach_m", g.max_approach_m),
            ("gait.settle_s", g.settle_s),
            ("gait.end_hold_s", g.end_hold_s),
            ("gait.over_rise_m", g.over_rise_m),
        ] {
            self.non_negative(key, v)?;
        }
        if !(g.climb_kp_m_s_per_n.is_finite() && g.climb_kp_m_s_per_n < 0.0) {
            return Err(self.err(
                "gait.climb_kp_m_s_per_n",
                format!(
                    "must be negative (a wheel pressed harder than desired backs off), got {}",
                    g.climb_kp_m_s_per_n
                ),
            ));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests;
