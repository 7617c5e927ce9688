//! The gait planner's saved state, so that a planner restarted mid-climb (by `hwlv launch`
//! after a crash) resumes the sequence where it stopped instead of starting it over with a leg
//! on the step.
//!
//! The planner's shell saves a [`GaitPlanner::snapshot`] before the commands of every new motion
//! go out (a new phase, stage, lifted leg or held target: what leg control executes is never
//! ahead of the saved state) and at least every [`SAVE_EVERY_S`] of sim time in between (waits
//! and filters). Each save replaces the file atomically (written beside it, then renamed), so a
//! crash mid-write leaves the last whole state.

use std::path::{Path, PathBuf};

use anyhow::{anyhow, Context};

use hwlv_sim::Config;

use crate::planner::gait::MotionKey;
use crate::planner::GaitPlanner;

/// Where a planner service keeps its state, and whether it starts from it.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct SavedState {
    pub path: PathBuf,
    /// Start from the state saved there (a restart mid-run); otherwise start afresh and
    /// overwrite it. A missing file starts afresh too (the planner died before its first save).
    pub resume: bool,
}

/// Longest sim time between two saves, s.
pub const SAVE_EVERY_S: f64 = 0.02;

/// Where the planner saves its state, and when it last did.
#[derive(Debug)]
pub struct Checkpoint {
    path: PathBuf,
    tmp: PathBuf,
    last: Option<(MotionKey, f64)>,
    saves: u64,
    error_reported: bool,
}

impl Checkpoint {
    /// Saves to `path` (its directory must exist).
    pub fn new(path: &Path) -> Checkpoint {
        let mut tmp = path.as_os_str().to_owned();
        tmp.push(".tmp");
        Checkpoint {
            path: path.to_path_buf(),
            tmp: PathBuf::from(tmp),
            last: None,
            saves: 0,
            error_reported: false,
        }
    }

    /// After a planning step: saves when a new motion began or the last save is
    /// [`SAVE_EVERY_S`] old. A failed save is reported once on stderr and the planner goes on
    /// (a restart would then resume from an older state).
    pub fn after_step(&mut self, planner: &GaitPlanner) {
        let key = planner.motion_key();
        let t = planner.last_sim_s();
        let due = match &self.last {
            None => true,
            Some((k, at)) => *k != key || t - at >= SAVE_EVERY_S,
        };
        if !due {
            return;
        }
        match self.save(planner) {
            Ok(()) => {
                self.last = Some((key, t));
                self.saves += 1;
            }
            Err(e) if !self.error_reported => {
                self.error_reported = true;
                eprintln!("planner: saving its state failed (reported once): {e:#}");
            }
            Err(_) => {}
        }
    }

    fn save(&self, planner: &GaitPlanner) -> anyhow::Result<()> {
        std::fs::write(&self.tmp, planner.snapshot())
            .with_context(|| format!("writing {}", self.tmp.display()))?;
        std::fs::rename(&self.tmp, &self.path)
            .with_context(|| format!("renaming it to {}", self.path.display()))
    }

    /// Saves made so far.
    pub fn saves(&self) -> u64 {
        self.saves
    }

    /// The planner saved at `path`, under `config`. An error names the file and what is wrong
    /// with it: a planner told to resume must not start the sequence over.
    pub fn load(path: &Path, config: &Config) -> anyhow::Result<GaitPlanner> {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("reading the planner's saved state {}", path.display()))?;
        GaitPlanner::restore(config, &text)
            .map_err(|e| anyhow!("the planner's saved state {}: {e}", path.display()))
    }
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
        let mut c = Checkpoint::new(&path);
        c.after_step(&planner);
        c.after_step(&planner);
        assert_eq!(c.saves(), 1, "nothing new, not due: one save");
        let back = Checkpoint::load(&path, &config).unwrap();
        assert_eq!(back.snapshot(), planner.snapshot());
        assert!(!dir.join("planner.json.tmp").exists());
        std::fs::write(&path, "{\"phase\": 3").unwrap();
        let e = Checkpoint::load(&path, &config).unwrap_err().to_string();
        assert!(
            e.contains("planner.json") && e.contains("not a saved planner state"),
            "{e}"
        );
        let e = Checkpoint::load(&dir.join("absent.json"), &config)
            .unwrap_err()
            .to_string();
        assert!(e.contains("absent.json"), "{e}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
