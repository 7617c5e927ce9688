//! `hwlv sweep --envelope FILE`: the robustness envelope. A TOML file of axes, each a list of
//! levels of configuration keys (the controllers' and the plant's, or the step height); the
//! product of the axes, or a seeded sample of it, is climbed in the direct loop and each case
//! judged on ground truth (see [`crate::sweep::SweepRow`]).
//!
//! ```toml
//! step_distance_m = 0.3
//! seconds = 300.0
//! # sample = 24      # a seeded sample of this many cases instead of the whole product
//! # seed = 1
//! [[axis]]
//! name = "height"
//! key = "step_height_m"            # the step, m
//! values = [0.04, 0.08]
//! [[axis]]
//! name = "friction"
//! key = "environment.ground_friction"   # the controllers and the plant
//! values = [0.5, 0.8]
//! [[axis]]
//! name = "sensors"
//! [[axis.level]]
//! name = "ideal"
//! [[axis.level]]
//! name = "noisy"
//! set = { "plant.sim.imu_noise_rad" = 0.002 }   # `plant.`: the plant alone
//! ```

use std::path::Path;

use serde::Deserialize;

use hwlv_model::Config;

use crate::sweep::ClimbCase;

/// The key of the step height in an axis.
pub const HEIGHT_KEY: &str = "step_height_m";
/// The prefix of a key set in the plant alone (model error).
pub const PLANT_PREFIX: &str = "plant.";
/// At most this many cases in one envelope.
pub const MAX_CASES: usize = 5000;

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct EnvelopeFile {
    step_distance_m: Option<f64>,
    seconds: Option<f64>,
    sample: Option<usize>,
    seed: Option<u64>,
    #[serde(default)]
    axis: Vec<AxisFile>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct AxisFile {
    name: String,
    key: Option<String>,
    values: Option<Vec<toml::Value>>,
    level: Option<Vec<LevelFile>>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct LevelFile {
    name: String,
    #[serde(default)]
    set: toml::Table,
}

/// One level of an axis: its label and the keys it sets.
#[derive(Clone, Debug, PartialEq)]
pub struct Level {
    pub label: String,
    /// Dotted keys and values; a key starting with [`PLANT_PREFIX`] is the plant's alone, and
    /// [`HEIGHT_KEY`] is the step.
    pub set: Vec<(String, toml::Value)>,
}

#[derive(Clone, Debug, PartialEq)]
pub struct Axis {
    pub name: String,
    pub levels: Vec<Level>,
}

/// A parsed envelope.
#[derive(Clone, Debug, PartialEq)]
pub struct Envelope {
    pub step_distance_m: Option<f64>,
    pub seconds: Option<f64>,
    pub sample: Option<usize>,
    pub seed: u64,
    pub axes: Vec<Axis>,
}

fn label(v: &toml::Value) -> String {
    match v {
        toml::Value::String(s) => s.clone(),
        other => other.to_string(),
    }
}

impl Envelope {
    /// Reads an envelope file; every error names the file and what in it is wrong.
    pub fn from_file(path: &Path) -> Result<Envelope, String> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| format!("envelope `{}`: cannot read the file: {e}", path.display()))?;
        Envelope::from_toml_str(&text).map_err(|e| format!("envelope `{}`: {e}", path.display()))
    }

    pub fn from_toml_str(text: &str) -> Result<Envelope, String> {
        let f: EnvelopeFile = toml::from_str(text).map_err(|e| e.to_string())?;
        let mut axes = Vec::new();
        for (i, a) in f.axis.into_iter().enumerate() {
            let at = format!("axis {} ({:?})", i + 1, a.name);
            let levels: Vec<Level> = match (a.key, a.values, a.level) {
                (Some(key), Some(values), None) => values
                    .into_iter()
                    .map(|v| Level {
                        label: label(&v),
                        set: vec![(key.clone(), v)],
                    })
                    .collect(),
                (None, None, Some(levels)) => levels
                    .into_iter()
                    .map(|l| {
                        let mut set = Vec::new();
                        for (k, v) in l.set {
                            if v.is_table() {
                                return Err(format!(
                                    "{at}: level {:?}: key {k:?}: write the dotted key in quotes, e.g. \"sim.imu_noise_rad\" = 0.002",
                                    l.name
                                ));
                            }
                            set.push((k, v));
                        }
                        Ok(Level { label: l.name, set })
                    })
                    .collect::<Result<_, _>>()?,
                _ => {
                    return Err(format!(
                        "{at}: give either `key` and `values`, or `[[axis.level]]` tables"
                    ))
                }
            };
            if levels.is_empty() {
                return Err(format!("{at}: no levels"));
            }
            if axes.iter().any(|x: &Axis| x.name == a.name) {
                return Err(format!("{at}: a second axis of that name"));
            }
            axes.push(Axis {
                name: a.name,
                levels,
            });
        }
        if axes.is_empty() {
            return Err("no [[axis]]".into());
        }
        if f.sample == Some(0) {
            return Err("sample: must be at least 1".into());
        }
        Ok(Envelope {
            step_distance_m: f.step_distance_m,
            seconds: f.seconds,
            sample: f.sample,
            seed: f.seed.unwrap_or(1),
            axes,
        })
    }

    /// Replaces the step-height axis (or adds one first) with `heights`.
    pub fn with_heights(mut self, heights: &[f64]) -> Envelope {
        let axis = Axis {
            name: "height".into(),
            levels: heights
                .iter()
                .map(|h| Level {
                    label: format!("{h}"),
                    set: vec![(HEIGHT_KEY.into(), toml::Value::Float(*h))],
                })
                .collect(),
        };
        let is_height = |a: &Axis| {
            a.levels
                .iter()
                .any(|l| l.set.iter().any(|(k, _)| k == HEIGHT_KEY))
        };
        match self.axes.iter().position(is_height) {
            Some(i) => self.axes[i] = axis,
            None => self.axes.insert(0, axis),
        }
        self
    }

    /// The number of cases of the whole product.
    pub fn product_len(&self) -> usize {
        self.axes
            .iter()
            .map(|a| a.levels.len())
            .fold(1usize, |n, l| n.saturating_mul(l))
    }

    /// The level indices of each case: the whole product in order (the last axis fastest), or
    /// the seeded sample of it, in product order.
    pub fn case_levels(&self) -> Result<Vec<Vec<usize>>, String> {
        let n = self.product_len();
        let take = self.sample.map_or(n, |s| s.min(n));
        if take > MAX_CASES {
            return Err(format!(
                "{n} cases; at most {MAX_CASES} (use `sample` for a seeded sample)"
            ));
        }
        let mut chosen: Vec<usize> = (0..n).collect();
        if take < n {
            // A partial Fisher-Yates shuffle with splitmix64: the same seed, the same cases.
            let mut state = self.seed;
            let mut next = || {
                state = state.wrapping_add(0x9E37_79B9_7F4A_7C15);
                let mut z = state;
                z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
                z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
                z ^ (z >> 31)
            };
            for i in 0..take {
                let j = i + (next() % (n - i) as u64) as usize;
                chosen.swap(i, j);
            }
            chosen.truncate(take);
            chosen.sort_unstable();
        }
        Ok(chosen
            .into_iter()
            .map(|mut k| {
                let mut levels = vec![0; self.axes.len()];
                for (a, axis) in self.axes.iter().enumerate().rev() {
                    levels[a] = k % axis.levels.len();
                    k /= axis.levels.len();
                }
                levels
            })
            .collect())
    }

    /// The climb of one case: the controllers' `config` and the `plant` (its physics, or the
    /// same) with the case's keys set; `height_m` unless an axis sets the step.
    pub fn case(
        &self,
        levels: &[usize],
        config: &Config,
        plant: &Config,
        height_m: f64,
    ) -> Result<ClimbCase, String> {
        let mut both = Vec::new();
        let mut plant_only = Vec::new();
        let mut height = height_m;
        for (axis, &l) in self.axes.iter().zip(levels) {
            let level = &axis.levels[l];
            let at = |k: &str| format!("axis {:?}, level {:?}, key {k:?}", axis.name, level.label);
            for (k, v) in &level.set {
                if k == HEIGHT_KEY {
                    height = v
                        .as_float()
                        .or_else(|| v.as_integer().map(|i| i as f64))
                        .filter(|h| h.is_finite() && (0.0..=1.0).contains(h))
                        .ok_or_else(|| format!("{}: a height in [0, 1] m", at(k)))?;
                } else if let Some(pk) = k.strip_prefix(PLANT_PREFIX) {
                    if !Config::is_plant_key(pk) {
                        return Err(format!(
                            "{}: the plant cannot differ from the controllers in it",
                            at(k)
                        ));
                    }
                    plant_only.push((pk.to_string(), v.clone()));
                } else {
                    both.push((k.clone(), v.clone()));
                }
            }
        }
        let file = Path::new("<envelope case>");
        let err = |e: hwlv_model::ConfigError| e.to_string();
        let config = config.with_values(&both, file).map_err(err)?;
        let plant = plant
            .with_values(&both, file)
            .and_then(|p| p.with_values(&plant_only, file))
            .map_err(err)?;
        Ok(ClimbCase {
            config,
            plant,
            height_m: height,
        })
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    const FILE: &str = r#"
        seconds = 100.0
        [[axis]]
        name = "height"
        key = "step_height_m"
        values = [0.04, 0.08, 0.12]
        [[axis]]
        name = "friction"
        key = "environment.ground_friction"
        values = [0.5, 1.0]
        [[axis]]
        name = "model"
        [[axis.level]]
        name = "exact"
        [[axis.level]]
        name = "soft knees"
        set = { "plant.servo.knee_kp_nm_per_rad" = 160.0 }
    "#;

    #[test]
    fn every_shipped_envelope_reads_and_builds_each_of_its_cases() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../tests/envelopes");
        let mut files: Vec<_> = std::fs::read_dir(&dir)
            .unwrap()
            .map(|e| e.unwrap().path())
            .filter(|p| p.extension().is_some_and(|x| x == "toml"))
            .collect();
        files.sort();
        assert!(files.len() >= 4, "{files:?}");
        let c = Config::default();
        for f in files {
            let e = Envelope::from_file(&f).unwrap_or_else(|e| panic!("{}: {e}", f.display()));
            for levels in e.case_levels().unwrap() {
                e.case(&levels, &c, &c, 0.1)
                    .unwrap_or_else(|e| panic!("{}: {e}", f.display()));
            }
        }
    }

    #[test]
    fn the_product_of_the_axes_and_each_case_sets_its_keys() {
        let e = Envelope::from_toml_str(FILE).unwrap();
        assert_eq!(e.product_len(), 12);
        let levels = e.case_levels().unwrap();
        assert_eq!(levels.len(), 12);
        assert_eq!(levels[0], vec![0, 0, 0]);
        assert_eq!(levels[11], vec![2, 1, 1]);
        let c = Config::default();
        let case = e.case(&levels[11], &c, &c, 0.0).unwrap();
        assert_eq!(case.height_m, 0.12);
        assert_eq!(case.config.environment.ground_friction, 1.0);
        assert_eq!(case.plant.environment.ground_friction, 1.0);
        assert_eq!(
            case.config.servo.knee_kp_nm_per_rad,
            c.servo.knee_kp_nm_per_rad
        );
        assert_eq!(case.plant.servo.knee_kp_nm_per_rad, 160.0);
    }

    #[test]
    fn a_seeded_sample_is_the_same_for_the_same_seed() {
        let mut e = Envelope::from_toml_str(FILE).unwrap();
        e.sample = Some(5);
        let a = e.case_levels().unwrap();
        assert_eq!(a.len(), 5);
        assert_eq!(a, e.case_levels().unwrap());
        e.seed = 2;
        assert_ne!(a, e.case_levels().unwrap());
        let mut distinct = a.clone();
        distinct.dedup();
        assert_eq!(distinct.len(), 5);
    }

    #[test]
    fn heights_on_the_command_line_replace_the_height_axis() {
        let e = Envelope::from_toml_str(FILE).unwrap().with_heights(&[0.2]);
        assert_eq!(e.product_len(), 4);
        assert_eq!(e.axes[0].levels[0].label, "0.2");
    }

    #[test]
    fn what_is_wrong_is_named() {
        for (text, says) in [
            ("", "no [[axis]]"),
            ("[[axis]]\nname = \"a\"", "either `key` and `values`"),
            (
                "[[axis]]\nname = \"a\"\nkey = \"x\"\nvalues = []",
                "no levels",
            ),
            ("bogus = 1", "unknown field"),
        ] {
            let e = Envelope::from_toml_str(text).unwrap_err();
            assert!(e.contains(says), "{text}: {e}");
        }
        let c = Config::default();
        let bad = |set: &str| {
            let text =
                format!("[[axis]]\nname = \"a\"\n[[axis.level]]\nname = \"l\"\nset = {{ {set} }}");
            let e = Envelope::from_toml_str(&text).unwrap();
            e.case(&[0], &c, &c, 0.1).unwrap_err()
        };
        assert!(bad("\"plant.leg.l2_m\" = 0.2").contains("cannot differ"));
        assert!(bad("\"servo.nope\" = 1.0").contains("servo.nope"));
        assert!(bad("\"step_height_m\" = 2.0").contains("[0, 1] m"));
    }
}
