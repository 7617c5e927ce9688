//! `hwlv bench --cold-build`: how long this workspace takes to build from nothing,
//! so that the cost of the dependencies stays visible.
//!
//! Runs `cargo test --release --workspace --no-run` (the build the README's test command needs:
//! every crate, test and example of the one profile the project uses) in the workspace with an
//! empty target directory of its own, and times it. The registry's sources are not cleared: the
//! figure is the compile, not the download. Cargo's own progress bar goes to stderr. The target
//! directory (gigabytes) is removed afterwards, whether the build passed or not.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::Instant;

use anyhow::{anyhow, Context};
use serde::Serialize;

use crate::error::{bad_input, CliError};

/// What a cold build took.
#[derive(Clone, Debug, Serialize)]
pub struct ColdBuild {
    /// The command, as run in `workspace`.
    pub command: String,
    pub workspace: PathBuf,
    pub wall_s: f64,
    /// Logical cores cargo could use.
    pub cores: usize,
}

/// The arguments of the build, after `cargo`.
pub const BUILD_ARGS: [&str; 4] = ["test", "--release", "--workspace", "--no-run"];

/// The workspace root at or above `dir`: the first directory whose Cargo.toml has a
/// `[workspace]` table.
pub fn workspace_root(dir: &Path) -> Result<PathBuf, CliError> {
    let start = dir
        .canonicalize()
        .with_context(|| format!("--workspace {}", dir.display()))
        .map_err(bad_input)?;
    for d in start.ancestors() {
        let manifest = d.join("Cargo.toml");
        if let Ok(text) = std::fs::read_to_string(&manifest) {
            let table: toml::Table = text
                .parse()
                .with_context(|| format!("{} is not valid TOML", manifest.display()))
                .map_err(bad_input)?;
            if table.contains_key("workspace") {
                return Ok(d.to_path_buf());
            }
        }
    }
    Err(bad_input(anyhow!(
        "no Cargo workspace at or above {} (the cold build needs the project's sources; \
         pass --workspace DIR)",
        start.display()
    )))
}

/// Builds the workspace at or above `dir` from an empty target directory and times it. `cargo`
/// is `$CARGO` (set under `cargo run`) or the one on PATH.
pub fn cold_build(dir: &Path) -> Result<ColdBuild, CliError> {
    let workspace = workspace_root(dir)?;
    let cargo = std::env::var_os("CARGO").unwrap_or_else(|| "cargo".into());
    let target = std::env::temp_dir().join(format!("hwlv-cold-build-{}", std::process::id()));
    if target.exists() {
        return Err(bad_input(anyhow!(
            "{} already exists: remove it (a cold build needs an empty target directory)",
            target.display()
        )));
    }
    let command = format!("cargo {}", BUILD_ARGS.join(" "));
    let start = Instant::now();
    let status = Command::new(&cargo)
        .args(BUILD_ARGS)
        .current_dir(&workspace)
        .env("CARGO_TARGET_DIR", &target)
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .status();
    let wall_s = start.elapsed().as_secs_f64();
    // Gigabytes: never left behind.
    let cleaned = std::fs::remove_dir_all(&target);
    let status = status.with_context(|| {
        format!(
            "could not run {} (the cold build needs a Rust toolchain)",
            Path::new(&cargo).display()
        )
    })?;
    if !status.success() {
        return Err(anyhow!(
            "the cold build `{command}` in {} failed after {wall_s:.0} s ({status})",
            workspace.display()
        )
        .into());
    }
    if let Err(e) = cleaned {
        if target.exists() {
            eprintln!(
                "warning: could not remove the cold build's target directory {}: {e}",
                target.display()
            );
        }
    }
    Ok(ColdBuild {
        command,
        workspace,
        wall_s,
        cores: std::thread::available_parallelism().map_or(1, |n| n.get()),
    })
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn the_workspace_is_found_from_a_member() {
        let here = Path::new(env!("CARGO_MANIFEST_DIR"));
        let root = workspace_root(here).unwrap();
        let top = here.parent().and_then(Path::parent).unwrap();
        assert_eq!(root, top.canonicalize().unwrap());
    }

    #[test]
    fn a_directory_outside_any_workspace_is_refused_by_name() {
        let dir = std::env::temp_dir().join(format!("hwlv-no-workspace-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let e = workspace_root(&dir).unwrap_err();
        std::fs::remove_dir_all(&dir).unwrap();
        assert_eq!(e.status, 2);
        assert!(
            e.error.to_string().contains("no Cargo workspace"),
            "{}",
            e.error
        );
    }

    #[test]
    fn a_missing_directory_is_refused_by_name() {
        let e = workspace_root(Path::new("/nonexistent/hwlv")).unwrap_err();
        assert_eq!(e.status, 2);
        assert!(format!("{:#}", e.error).contains("/nonexistent/hwlv"));
    }
}
