//! The `hwlv` command line: one binary, one subcommand per job.

mod climb;
mod common;
mod config_cmd;
mod envelope_cmd;
mod export;
mod inspect;
mod launch;
mod plan;
mod router;
mod service;
pub mod sim_cmd;
mod sweep;

use std::io::Write;
use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Parser, Subcommand};

use hwlv_model::Config;

pub use crate::error::{bad_input, CliError};

/// Control software for the hybrid wheeled-legged robot of Singh & Krishna.
#[derive(Debug, Parser)]
#[command(name = "hwlv", version, about, long_about = None)]
pub struct Cli {
    /// Configuration file (TOML). Default: the embedded configuration (`hwlv config show`).
    #[arg(long, global = true, value_name = "FILE")]
    pub config: Option<PathBuf>,
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// Plan the load redistribution for lifting one leg (section V.A): optimised support
    /// contacts, CoP, D_pr, MoS, chassis shift and the free leg's push limit.
    Plan(plan::PlanArgs),
    /// Climb a step with the services over zenoh in one process (lockstep clock, peer to peer on
    /// loopback). Exit status 1 with the reason when the climb does not succeed.
    Climb(climb::ClimbArgs),
    /// Run one service as its own process with its own zenoh session (`--connect`/`--listen`
    /// endpoints, or `--zenoh-config`): the plant runs the scenario and reports; the others run
    /// until SIGINT or SIGTERM.
    Service(service::ServiceArgs),
    /// Start and supervise the services of one host, as a launch file lists them (each its
    /// own process, restarted with backoff when it dies).
    Launch(launch::LaunchArgs),
    /// A zenoh router (router mode, multicast scouting off) for the services of several hosts.
    Router(router::RouterArgs),
    /// Run the plant alone (servos holding the nominal posture) and report its figures.
    Sim(sim_cmd::SimArgs),
    /// Summarise a Rerun recording (.rrd) of a climb: duration, entities and rows, phases, least
    /// MoS, peak forces, what the logger received.
    Inspect(inspect::InspectArgs),
    /// Print or check configurations.
    #[command(subcommand)]
    Config(config_cmd::ConfigCommand),
    /// Write the robot as MJCF (MuJoCo) or URDF (ROS tools, RViz, Foxglove), from the same
    /// model and configuration the plant uses.
    Export(export::ExportArgs),
    /// Measure the planner's solvers, the kinematics and the codec (median, p99).
    Bench(crate::bench::BenchArgs),
    /// Climb a range of step heights (in parallel, the cores in one direct loop each) and report
    /// success, climb time and least MoS per height: a table, and a Rerun recording of it.
    Sweep(sweep::SweepArgs),
}

/// Loads the configuration named on the command line, or the embedded default.
pub fn load_config(cli: &Cli) -> Result<Config, CliError> {
    Config::load(cli.config.as_deref()).map_err(bad_input)
}

/// Runs a parsed command, writing its report to `out`.
pub fn run(cli: &Cli, out: &mut dyn Write) -> Result<(), CliError> {
    if std::env::var_os("HWLV_SUPERVISED").is_some() {
        // Started by `hwlv launch`: stop with it, however it ends.
        let _ =
            rustix::process::set_parent_process_death_signal(Some(rustix::process::Signal::TERM));
    }
    match &cli.command {
        Command::Plan(args) => plan::run(cli, args, out),
        Command::Config(cmd) => config_cmd::run(cli, cmd, out),
        Command::Sim(args) => sim_cmd::run(cli, args, out),
        Command::Climb(args) => climb::run(cli, args, out),
        Command::Service(args) => service::run(cli, args, out),
        Command::Launch(args) => launch::run(cli, args, out),
        Command::Router(args) => router::run(args, out),
        Command::Inspect(args) => inspect::run(args, out),
        Command::Export(args) => export::run(cli, args, out),
        Command::Bench(args) => crate::bench::run(&load_config(cli)?, args, out),
        Command::Sweep(args) => sweep::run(cli, args, out),
    }
}

/// The binary's `main`: parse, run, report errors on stderr with their causes.
pub fn main() -> ExitCode {
    // Before any thread or zenoh session starts.
    hwlv_shells::net::set_zenoh_runtimes();
    let cli = Cli::parse();
    let stdout = std::io::stdout();
    let mut out = stdout.lock();
    match run(&cli, &mut out) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            let _ = out.flush();
            eprintln!("error: {:#}", e.error);
            ExitCode::from(e.status)
        }
    }
}
