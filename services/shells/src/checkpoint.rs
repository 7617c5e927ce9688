//! A service's saved state, so that one restarted mid-climb (by `hwlv launch` after a crash)
//! resumes where it stopped: the planner its gait sequence (rather than start it over with a
//! leg on the step), leg control its targets and motions (rather than take the sagging measured
//! posture for its targets).
//!
//! The shell saves a snapshot ([`GaitPlanner::snapshot`], [`hwlv_cores::leg_control::LegControl::snapshot`])
//! before the output of every new motion goes out (its motion key changed: what runs downstream
//! is never ahead of the saved state) and at least every [`SAVE_EVERY_S`] of sim time in
//! between. Each save replaces the file atomically (written beside it, then renamed), so a
//! crash mid-write leaves the last whole state.

use std::path::{Path, PathBuf};

use anyhow::{anyhow, Context};

use hwlv_model::Config;

use hwlv_cores::leg_control::LegControl;
use hwlv_cores::planner::gait::MotionKey;
use hwlv_cores::planner::GaitPlanner;

/// Where a planner service keeps its state, and whether it starts from it.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct SavedState {
    pub path: PathBuf,
    /// Start from the state saved there (a restart mid-run); otherwise start afresh and
    /// overwrite it. A service saves its state once before it serves ([`Checkpoint::start`]),
    /// so a missing file on resume means the state is lost: the service refuses to start
    /// rather than begin the climb over.
    pub resume: bool,
}

/// Longest sim time between two saves, s.
pub const SAVE_EVERY_S: f64 = 0.02;

/// Where a service saves its state, and when it last did; `K` is its motion key.
#[derive(Debug)]
pub struct Checkpoint<K = MotionKey> {
    /// The service, for its messages.
    service: &'static str,
    path: PathBuf,
    tmp: PathBuf,
    last: Option<(K, f64)>,
    saves: u64,
    error_reported: bool,
}

impl<K: PartialEq> Checkpoint<K> {
    /// `service` saves to `path` (its directory must exist).
    pub fn new(service: &'static str, path: &Path) -> Checkpoint<K> {
        let mut tmp = path.as_os_str().to_owned();
        tmp.push(".tmp");
        Checkpoint {
            service,
            path: path.to_path_buf(),
            tmp: PathBuf::from(tmp),
            last: None,
            saves: 0,
            error_reported: false,
        }
    }

    /// The first save, before the service serves (its motion `key` and sim time `t` then): a
    /// state that cannot be saved is an error that names the file (a restart would start the
    /// climb over), not a line on stderr later.
    pub fn start(&mut self, key: K, t: f64, snapshot: &str) -> anyhow::Result<()> {
        self.save(snapshot).with_context(|| {
            format!(
                "the {} cannot save its state to {} (a restart would start the climb over)",
                self.service,
                self.path.display()
            )
        })?;
        self.last = Some((key, t));
        self.saves += 1;
        Ok(())
    }

    /// After a step at sim time `t`: saves `snapshot()` when the motion `key` changed or the last
    /// save is [`SAVE_EVERY_S`] old. A failed save is reported once on stderr and the service
    /// goes on (a restart would then resume from an older state).
    pub fn after_step(&mut self, key: K, t: f64, snapshot: impl FnOnce() -> String) {
        let due = match &self.last {
            None => true,
            Some((k, at)) => *k != key || t - at >= SAVE_EVERY_S,
        };
        if !due {
            return;
        }
        match self.save(&snapshot()) {
            Ok(()) => {
                self.last = Some((key, t));
                self.saves += 1;
            }
            Err(e) if !self.error_reported => {
                self.error_reported = true;
                let since = self
                    .last
                    .as_ref()
                    .map_or("its start".to_string(), |(_, at)| format!("{at:.3} s"));
                eprintln!(
                    "{}: saving its state to {} failed at {t:.3} s (reported once; a restart \
                     resumes from the state of {since}): {e:#}",
                    self.service,
                    self.path.display()
                );
            }
            Err(_) => {}
        }
    }

    fn save(&self, text: &str) -> anyhow::Result<()> {
        std::fs::write(&self.tmp, text)
            .with_context(|| format!("writing {}", self.tmp.display()))?;
        std::fs::rename(&self.tmp, &self.path)
            .with_context(|| format!("renaming it to {}", self.path.display()))
    }

    /// Saves made so far.
    pub fn saves(&self) -> u64 {
        self.saves
    }
}

/// The planner saved at `path`, under `config`. An error names the file and what is wrong with
/// it: a planner told to resume must not start the sequence over.
pub fn load_planner(path: &Path, config: &Config) -> anyhow::Result<GaitPlanner> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("reading the planner's saved state {}", path.display()))?;
    GaitPlanner::restore(config, &text)
        .map_err(|e| anyhow!("the planner's saved state {}: {e}", path.display()))
}

/// Leg control saved at `path`, under `config` (errors as [`load_planner`]).
pub fn load_leg_control(path: &Path, config: &Config) -> anyhow::Result<LegControl> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("reading leg control's saved state {}", path.display()))?;
    LegControl::restore(config, &text).map_err(|e| {
        anyhow!(
            "leg control's saved state {}: not a saved leg control state: {e}",
            path.display()
        )
    })
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn a_saved_state_is_replaced_whole_and_loads_back() {
        let dir = std::env::temp_dir().join(format!("hwlv-checkpoint-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("planner.json");
        let config = Config::default();
        let planner = GaitPlanner::new(&config).unwrap();
        let mut c = Checkpoint::new("planner", &path);
        for _ in 0..2 {
            c.after_step(planner.motion_key(), planner.last_sim_s(), || {
                planner.snapshot()
            });
        }
        assert_eq!(c.saves(), 1, "nothing new, not due: one save");
        let back = load_planner(&path, &config).unwrap();
        assert_eq!(back.snapshot(), planner.snapshot());
        assert!(!dir.join("planner.json.tmp").exists());
        std::fs::write(&path, "{\"phase\": 3").unwrap();
        let e = load_planner(&path, &config).unwrap_err().to_string();
        assert!(
            e.contains("planner.json") && e.contains("not a saved planner state"),
            "{e}"
        );
        let e = load_leg_control(&path, &config).unwrap_err().to_string();
        assert!(e.contains("not a saved leg control state"), "{e}");
        let e = load_planner(&dir.join("absent.json"), &config)
            .unwrap_err()
            .to_string();
        assert!(e.contains("absent.json"), "{e}");
        // A state that cannot be written is refused before the service serves.
        let mut c: Checkpoint = Checkpoint::new("planner", &dir.join("no-such-dir/planner.json"));
        let e = format!(
            "{:#}",
            c.start(planner.motion_key(), 0.0, &planner.snapshot())
                .unwrap_err()
        );
        assert!(
            e.contains("the planner cannot save its state") && e.contains("no-such-dir"),
            "{e}"
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
