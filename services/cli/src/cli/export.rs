//! `hwlv export mjcf|urdf [--out FILE]`: the configuration's robot as MJCF (MuJoCo) or URDF (ROS
//! tools, RViz, Foxglove), written from the same model and configuration the plant uses.

use std::io::Write;
use std::path::PathBuf;

use anyhow::Context;
use clap::{Args, ValueEnum};

use super::{load_config, Cli, CliError};

/// What to write.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum Format {
    /// A MuJoCo model: bodies, joints with springs and limits, servos, the `stand` keyframe.
    Mjcf,
    /// A URDF: links with inertias, joints with limits, wheels and the sensor's two joints.
    Urdf,
}

#[derive(Debug, Args)]
pub struct ExportArgs {
    #[arg(value_enum)]
    pub format: Format,
    /// Write to this file (replaced whole, never half-written) instead of standard output.
    #[arg(long, value_name = "FILE")]
    pub out: Option<PathBuf>,
}

pub fn run(cli: &Cli, args: &ExportArgs, out: &mut dyn Write) -> Result<(), CliError> {
    let config = load_config(cli)?;
    let text = match args.format {
        Format::Mjcf => hwlv_model::export::mjcf(&config),
        Format::Urdf => hwlv_model::export::urdf(&config),
    };
    match &args.out {
        None => out.write_all(text.as_bytes())?,
        Some(path) => {
            let tmp = path.with_extension(format!("partial-{}", std::process::id()));
            std::fs::write(&tmp, &text).with_context(|| format!("writing {}", tmp.display()))?;
            std::fs::rename(&tmp, path).with_context(|| {
                let _ = std::fs::remove_file(&tmp);
                format!("replacing {}", path.display())
            })?;
        }
    }
    Ok(())
}
