//! A configuration changed in a few keys: the plant's physics against the controllers' model
//! (`--plant-config`), and the cases of an envelope.
//!
//! An overlay is TOML text with only the keys that differ, in the configuration's own tables
//! (`[servo] hip_kp_nm_per_rad = 160.0`). Each key must be a key of the configuration; arrays,
//! `[[terrain.steps]]` among them, replace the whole array.

use std::path::Path;

use super::{one_line, syntax_error, Config, ConfigError};

/// Where the plant may differ from the model the controllers use: the physics (masses,
/// friction, servo and spring constants, the wheel's collision shape, the simulation and its
/// sensor noise) and the terrain. Keys named by a prefix ending in `.` cover a whole table.
const PLANT_KEYS: &[&str] = &[
    "environment.",
    "chassis.body_mass_kg",
    "leg.hip_mass_kg",
    "leg.thigh_mass_kg",
    "leg.shank_mass_kg",
    "leg.sensor_mass_kg",
    "sensor.linear_stiffness_n_per_m",
    "sensor.torsional_stiffness_nm_per_rad",
    "sensor.linear_damping_n_s_per_m",
    "sensor.torsional_damping_nm_s_per_rad",
    "wheel.mass_kg",
    "wheel.width_m",
    "wheel.shape",
    "servo.",
    "sim.",
    "terrain.",
];

/// Why a plant overlay may not change `key`: what the plant and the controllers must agree on.
fn not_for_the_plant(key: &str) -> Option<String> {
    if PLANT_KEYS
        .iter()
        .any(|k| key == *k || (k.ends_with('.') && key.starts_with(k)))
    {
        return None;
    }
    let table = key.split('.').next().unwrap_or(key);
    Some(match table {
        "robot" => "the robot id names every key on the wire: the plant and the controllers \
                    must use the same one"
            .into(),
        "chassis" | "leg" | "wheel" | "sensor" => "geometry the controllers' kinematics and \
             sensor model rest on (lengths, offsets, joint limits, the sensor's lever and rest \
             state, the wheel radius): the plant and the controllers must agree on it"
            .into(),
        _ => format!(
            "a key of the controllers (`[{table}]`): the plant does not read it, so a plant \
             file may not set it"
        ),
    })
}

/// Sets `key` (dotted) in `base` to `value`; the key must exist in `base`.
fn set(base: &mut toml::Table, key: &str, value: toml::Value) -> Result<(), String> {
    let mut parts = key.split('.').peekable();
    let mut table = base;
    while let Some(part) = parts.next() {
        if parts.peek().is_none() {
            let slot = table
                .get_mut(part)
                .ok_or_else(|| "not a key of the configuration".to_string())?;
            if slot.is_table() {
                return Err("is a table: set its keys one by one".into());
            }
            *slot = value;
            return Ok(());
        }
        table = match table.get_mut(part) {
            Some(toml::Value::Table(t)) => t,
            _ => return Err("not a key of the configuration".into()),
        };
    }
    Err("an empty key".into())
}

/// The leaves of `t` (values that are not tables), with their dotted keys.
fn leaves(t: &toml::Table, prefix: &str, out: &mut Vec<(String, toml::Value)>) {
    for (k, v) in t {
        let key = if prefix.is_empty() {
            k.clone()
        } else {
            format!("{prefix}.{k}")
        };
        match v {
            toml::Value::Table(inner) => leaves(inner, &key, out),
            _ => out.push((key, v.clone())),
        }
    }
}

impl Config {
    /// This configuration with the keys of `overrides` set (dotted key and value), checked as
    /// a whole file is; `file` names the source in errors.
    pub fn with_values(
        &self,
        overrides: &[(String, toml::Value)],
        file: &Path,
    ) -> Result<Config, ConfigError> {
        let mut base = toml::Table::try_from(self).map_err(|e| ConfigError::Syntax {
            file: file.to_owned(),
            reason: one_line(&e.to_string()),
        })?;
        for (key, value) in overrides {
            set(&mut base, key, value.clone()).map_err(|reason| ConfigError::Key {
                file: file.to_owned(),
                key: key.clone(),
                reason,
            })?;
        }
        Config::from_toml_str(&toml::to_string(&base).unwrap_or_default(), file)
    }

    /// The dotted keys and values of an overlay's text.
    pub fn overlay_values(
        text: &str,
        file: &Path,
    ) -> Result<Vec<(String, toml::Value)>, ConfigError> {
        let table: toml::Table = toml::from_str(text).map_err(|e| syntax_error(file, &e))?;
        let mut out = Vec::new();
        leaves(&table, "", &mut out);
        Ok(out)
    }

    /// The plant's configuration: this one (the controllers') with the physics of the overlay
    /// `text`. A key the controllers must agree on (geometry, robot id, their own keys) is
    /// refused with the key and the reason where its value differs from theirs (so a whole
    /// configuration file may serve, with only its physics changed).
    pub fn plant_overlay(&self, text: &str, file: &Path) -> Result<Config, ConfigError> {
        let mut physics = Vec::new();
        for (key, value) in Config::overlay_values(text, file)? {
            let Some(reason) = not_for_the_plant(&key) else {
                physics.push((key, value));
                continue;
            };
            let pair = [(key, value)];
            if self.with_values(&pair, file).is_ok_and(|c| c == *self) {
                continue;
            }
            let [(key, _)] = pair;
            return Err(ConfigError::Key {
                file: file.to_owned(),
                key,
                reason,
            });
        }
        self.with_values(&physics, file)
    }

    /// [`Config::plant_overlay`] of the file at `path`.
    pub fn plant_overlay_file(&self, path: &Path) -> Result<Config, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|e| ConfigError::Io {
            file: path.to_owned(),
            reason: e.to_string(),
        })?;
        self.plant_overlay(&text, path)
    }

    /// Whether `key` may differ between the plant and the controllers.
    pub fn is_plant_key(key: &str) -> bool {
        not_for_the_plant(key).is_none()
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    fn plant(text: &str) -> Result<Config, ConfigError> {
        Config::default().plant_overlay(text, Path::new("plant.toml"))
    }

    #[test]
    fn a_plant_differs_in_its_physics_and_nothing_else() {
        let p = plant(
            "[chassis]\nbody_mass_kg = 5.5\n[servo]\nhip_kp_nm_per_rad = 160.0\n\
             [environment]\nground_friction = 0.6\n[sim]\nimu_noise_rad = 0.002\n",
        )
        .unwrap();
        let c = Config::default();
        assert_eq!(p.chassis.body_mass_kg, 5.5);
        assert_eq!(p.servo.hip_kp_nm_per_rad, 160.0);
        assert_eq!(p.environment.ground_friction, 0.6);
        assert_eq!(p.sim.imu_noise_rad, 0.002);
        assert_eq!((p.leg, p.planner, p.gait), (c.leg, c.planner, c.gait));
        assert_eq!(plant("").unwrap(), Config::default());
    }

    #[test]
    fn what_the_controllers_must_agree_on_is_refused_with_the_key_and_the_reason() {
        for (text, key, says) in [
            ("[robot]\nid = \"other\"", "robot.id", "robot id"),
            ("[leg]\nl2_m = 0.13", "leg.l2_m", "geometry"),
            ("[wheel]\nradius_m = 0.05", "wheel.radius_m", "geometry"),
            ("[gait]\nsettle_s = 0.1", "gait.settle_s", "controllers"),
            (
                "[planner]\nmin_mos_m = 0.0",
                "planner.min_mos_m",
                "does not read it",
            ),
        ] {
            let e = plant(text).unwrap_err();
            assert_eq!(e.key(), Some(key), "{e}");
            assert!(e.to_string().contains(says), "{e}");
            assert!(e.to_string().contains("plant.toml"), "{e}");
        }
    }

    #[test]
    fn a_whole_configuration_file_serves_where_only_its_physics_differ() {
        let whole = crate::config::DEFAULT_CONFIG_TOML
            .replace("ground_friction = 0.8", "ground_friction = 0.6");
        assert_ne!(whole, crate::config::DEFAULT_CONFIG_TOML);
        let p = plant(&whole).unwrap();
        assert_eq!(p.environment.ground_friction, 0.6);
        assert_eq!(
            (p.leg, p.planner),
            (Config::default().leg, Config::default().planner)
        );
        // Geometry changed in the same file is still refused.
        let e = plant(&whole.replace("l2_m = 0.125", "l2_m = 0.13")).unwrap_err();
        assert_eq!(e.key(), Some("leg.l2_m"), "{e}");
    }

    #[test]
    fn an_unknown_key_a_table_or_a_bad_value_is_refused() {
        let e = plant("[servo]\nhip_kp = 1.0").unwrap_err();
        assert_eq!(e.key(), Some("servo.hip_kp"), "{e}");
        assert!(e.to_string().contains("not a key"), "{e}");
        let e = plant("[environment]\nground_friction = -1.0").unwrap_err();
        assert_eq!(e.key(), Some("environment.ground_friction"), "{e}");
        let e = plant("[servo]\nhip_kp_nm_per_rad = \"stiff\"").unwrap_err();
        assert_eq!(e.key(), Some("servo.hip_kp_nm_per_rad"), "{e}");
        assert!(matches!(plant("[servo"), Err(ConfigError::Syntax { .. })));
    }
}
