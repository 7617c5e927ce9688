//! `hwlv config show|check`.

use std::io::Write;
use std::path::PathBuf;

use clap::Subcommand;

use hwlv_model::config::DEFAULT_CONFIG_TOML;
use hwlv_model::Config;

use super::{bad_input, Cli, CliError};

#[derive(Debug, Subcommand)]
pub enum ConfigCommand {
    /// Print the embedded default configuration (a starting point for your own file).
    Show,
    /// Check a configuration file: every key present, known, well-typed and physically valid.
    Check {
        /// The file to check.
        file: PathBuf,
    },
}

pub fn run(_cli: &Cli, cmd: &ConfigCommand, out: &mut dyn Write) -> Result<(), CliError> {
    match cmd {
        ConfigCommand::Show => {
            out.write_all(DEFAULT_CONFIG_TOML.as_bytes())?;
        }
        ConfigCommand::Check { file } => {
            let c = Config::from_file(file).map_err(bad_input)?;
            writeln!(out, "{}: valid (robot `{}`)", file.display(), c.robot.id)?;
        }
    }
    Ok(())
}
