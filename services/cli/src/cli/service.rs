//! `hwlv service plant|sensing|leg_control|planner|logger`: one service as its own process, with
//! its own zenoh session. The flags every service shares come first (as zenoh's own examples
//! share `CommonArgs`); the plant also takes the run's scenario.
//!
//! The plant runs the scenario and exits with its report (status 1 when the climb fails). The
//! other services run until SIGINT or SIGTERM; the logger then closes its recording (`--out`,
//! `--viewer`) and prints what it counted. The logger takes the scenario flags too, to draw the
//! terrain.

use std::io::Write;
use std::path::PathBuf;

use anyhow::anyhow;
use clap::{Args, ValueEnum};
use serde_json::json;

use hwlv_protocol as proto;

use super::climb::print_report;
use super::common::{runtime, Scenario};
use super::{bad_input, load_config, Cli, CliError};
use hwlv_cores::logger::Logger;
use hwlv_shells::checkpoint::SavedState;
use hwlv_shells::clock::{run_plant, Progress};
use hwlv_shells::in_process::Interrupt;
use hwlv_shells::net::{session_config, Mode};
use hwlv_shells::recording::open_recorder;
use hwlv_shells::shell::{start_leg_control, start_logger, start_planner, start_sensing};
use hwlv_shells::wire::fault_counts;

/// The flags every service takes.
#[derive(Clone, Debug, Args)]
pub struct CommonArgs {
    /// Robot id (the `<robot>` of the keys); default: the configuration's `robot.id`.
    #[arg(long, value_name = "ID")]
    pub robot: Option<String>,
    /// A zenoh configuration file (JSON5); replaces the peer defaults below.
    #[arg(long, value_name = "FILE")]
    pub zenoh_config: Option<PathBuf>,
    /// Endpoints to connect to, e.g. `tcp/192.168.1.10:7447` (repeatable).
    #[arg(long, value_name = "ENDPOINT")]
    pub connect: Vec<String>,
    /// Endpoints to listen on, e.g. `tcp/0.0.0.0:7447` (repeatable). Default for a peer: a
    /// free port on every interface (`tcp/0.0.0.0:0`), so that the peers that learn of this one
    /// (gossip over the links they share) can connect to it directly; a client listens on none.
    #[arg(long, value_name = "ENDPOINT")]
    pub listen: Vec<String>,
    /// `peer` (talk to the other services directly) or `client` (through the router of
    /// `--connect`, e.g. `hwlv router`).
    #[arg(long, value_enum, default_value_t = PeerOrClient::Peer)]
    pub mode: PeerOrClient,
    /// Mutual TLS with the certificates of `deploy/tls/make-certs.sh` in DIR: `ca.pem` and this
    /// service's own `NAME.pem`, `NAME-key.pem` (NAME: plant, sensing, leg_control, planner,
    /// logger), by which the router's access control knows it. Endpoints are then `tls/...`.
    #[arg(long, value_name = "DIR")]
    pub tls_dir: Option<PathBuf>,
}

/// The zenoh mode of a service.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum PeerOrClient {
    Peer,
    Client,
}

#[derive(Debug, Args)]
pub struct ServiceArgs {
    /// Which service to run.
    /// plant, sensing, leg_control, planner or logger (the names of the keys).
    #[arg(value_parser = super::common::service_arg)]
    pub service: proto::Service,
    #[command(flatten)]
    pub common: CommonArgs,
    /// The plant's run.
    #[command(flatten)]
    pub scenario: Scenario,
    /// Print one JSON object at the end (the plant's report, the logger's counts).
    #[arg(long)]
    pub json: bool,
    /// Logger: write the Rerun recording to this .rrd file.
    #[arg(long, value_name = "FILE")]
    pub out: Option<PathBuf>,
    /// Logger: replace the `--out` file if it exists (an existing recording is otherwise
    /// refused and kept as it is).
    #[arg(long, requires = "out", conflicts_with = "segment")]
    pub force: bool,
    /// Logger: `--out` names a recording set: write its next segment (FILE itself while it does
    /// not exist, else FILE's stem.1.rrd, .2.rrd, …) under the first segment's recording id, so
    /// that the viewer and `hwlv inspect FILE` show the set as one. `hwlv launch` passes it
    /// when it restarts the logger, which then never writes over what it recorded before.
    #[arg(long, requires = "out")]
    pub segment: bool,
    /// Logger: stream the recording live to a running viewer (default address
    /// rerun+http://127.0.0.1:9876/proxy).
    #[arg(long, value_name = "URL", num_args = 0..=1, default_missing_value = hwlv_viewer::DEFAULT_VIEWER_URL)]
    pub viewer: Option<String>,
    /// Planner and leg control: save the service's state to this file as it goes (replaced
    /// atomically), so that a restart can resume the climb (`--resume`). A file that cannot be
    /// written is an error at start.
    #[arg(long, value_name = "FILE")]
    pub state: Option<PathBuf>,
    /// Planner and leg control: start from the state saved in `--state` (after a crash mid-run;
    /// `hwlv launch` passes it when it restarts the service). No saved state there is an error:
    /// the service does not start the climb over.
    #[arg(long, requires = "state")]
    pub resume: bool,
}

/// The zenoh configuration of one service: a file, or a peer or client with multicast scouting
/// off on the given endpoints (with mutual TLS under `--tls-dir`).
fn zenoh_config(common: &CommonArgs, service: proto::Service) -> Result<zenoh::Config, CliError> {
    let mut c = flag_config(common)?;
    if let Some(dir) = &common.tls_dir {
        if common.zenoh_config.is_some() {
            return Err(bad_input(anyhow!(
                "--tls-dir and --zenoh-config: put the TLS settings in the file"
            )));
        }
        hwlv_shells::net::with_tls(&mut c, dir, service.as_str()).map_err(bad_input)?;
    }
    Ok(c)
}

fn flag_config(common: &CommonArgs) -> Result<zenoh::Config, CliError> {
    match &common.zenoh_config {
        Some(path) => zenoh::Config::from_file(path)
            .map_err(|e| bad_input(anyhow!("zenoh configuration {}: {e}", path.display()))),
        None => {
            for e in common.connect.iter().chain(&common.listen) {
                if !e.contains('/') {
                    return Err(bad_input(anyhow!(
                        "endpoint `{e}` has no protocol: write it like tcp/127.0.0.1:7447"
                    )));
                }
            }
            match common.mode {
                PeerOrClient::Peer => {
                    let listen = if common.listen.is_empty() {
                        vec!["tcp/0.0.0.0:0".to_string()]
                    } else {
                        common.listen.clone()
                    };
                    session_config(Mode::Peer, &listen, &common.connect).map_err(bad_input)
                }
                PeerOrClient::Client => {
                    if common.connect.is_empty() {
                        return Err(bad_input(anyhow!(
                            "--mode client needs --connect ENDPOINT (a router)"
                        )));
                    }
                    session_config(Mode::Client, &common.listen, &common.connect).map_err(bad_input)
                }
            }
        }
    }
}

/// Waits for SIGINT or SIGTERM.
pub(super) async fn shutdown_signal() -> anyhow::Result<()> {
    let mut term = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate())?;
    tokio::select! {
        r = tokio::signal::ctrl_c() => r?,
        _ = term.recv() => {}
    }
    Ok(())
}

pub fn run(cli: &Cli, args: &ServiceArgs, out: &mut dyn Write) -> Result<(), CliError> {
    let mut config = load_config(cli)?;
    if let Some(id) = &args.common.robot {
        proto::RobotId::validate(id).map_err(|e| bad_input(anyhow!("--robot {id:?}: {e}")))?;
        config.robot.id = id.clone();
    }
    let robot = proto::RobotId::new(config.robot.id.clone()).map_err(bad_input)?;
    let zc = zenoh_config(&args.common, args.service)?;
    let plant = match args.service {
        proto::Service::Plant | proto::Service::Logger => args.scenario.plant(&config)?,
        _ if args.scenario.plant_config.is_some() => {
            return Err(bad_input(anyhow!(
                "--plant-config is the plant's physics: only the plant (and the logger, which \
                 draws its terrain) take it, never a controller"
            )))
        }
        _ => config.clone(),
    };
    let terrain = match args.service {
        proto::Service::Plant | proto::Service::Logger => Some(args.scenario.terrain(&plant)?),
        _ => None,
    };
    let mut sinks = Vec::new();
    if let Some(p) = &args.out {
        let mode = match (args.force, args.segment) {
            (true, _) => hwlv_viewer::FileMode::Replace,
            (_, true) => hwlv_viewer::FileMode::NextSegment,
            _ => hwlv_viewer::FileMode::New,
        };
        sinks.push(hwlv_viewer::Sink::File(p.clone(), mode));
    }
    if let Some(u) = &args.viewer {
        sinks.push(hwlv_viewer::Sink::Viewer(u.clone()));
    }
    if !sinks.is_empty() && args.service != proto::Service::Logger {
        return Err(bad_input(anyhow!(
            "--out and --viewer are flags of the logger, not of the {:?} service",
            args.service
        )));
    }
    if args.state.is_some()
        && ![proto::Service::Planner, proto::Service::LegControl].contains(&args.service)
    {
        return Err(bad_input(anyhow!(
            "--state and --resume are flags of the planner and leg control, not of the {:?} service",
            args.service
        )));
    }
    let saved = args.state.as_ref().map(|path| SavedState {
        path: path.clone(),
        resume: args.resume,
    });
    if let Some(s) = &saved {
        // A bad directory is an error at once, not at the first save.
        let dir = s.path.parent().filter(|d| !d.as_os_str().is_empty());
        if let Some(d) = dir.filter(|d| !d.is_dir()) {
            return Err(bad_input(anyhow!(
                "--state {}: the directory {} does not exist",
                s.path.display(),
                d.display()
            )));
        }
    }
    // The logger opens its file before it joins the network: a bad path is an error at once.
    let recorder = match (&terrain, sinks.is_empty()) {
        (Some(t), false) => Some(open_recorder(&config, &robot, t, &sinks).map_err(bad_input)?),
        _ => None,
    };
    if let (Some(r), Some(first)) = (&recorder, &args.out) {
        for f in r.0.files().iter().filter(|f| *f != first) {
            eprintln!(
                "logger: {} exists; this logger writes the next segment of its recording, {}",
                first.display(),
                f.display()
            );
        }
    }
    let faults = args.scenario.fault_layer()?;
    let pace = args.scenario.pace()?;
    let rt = runtime()?;
    rt.block_on(async {
        let session = zenoh::open(zc)
            .await
            .map_err(|e| anyhow!("opening the zenoh session: {e}"))?;
        let (stop_tx, stop_rx) = tokio::sync::watch::channel(false);
        let result = match args.service {
            proto::Service::Plant => {
                let sc = &args.scenario;
                let terrain = terrain.as_ref().ok_or_else(|| anyhow!("no terrain"))?;
                let interrupt = Interrupt::new();
                interrupt.on_signals()?;
                // A line a second in a log (`hwlv launch` prefixes it), one live line on a
                // terminal.
                let progress = Progress::on_terminal_else(Progress::Lines);
                let mut report = run_plant(
                    &session,
                    &plant,
                    terrain,
                    sc.seconds,
                    pace,
                    &interrupt,
                    &faults,
                    progress,
                )
                .await?;
                // What this process's layer did (to the readings and the truth it sent).
                report.faults = fault_counts(&faults);
                print_report(
                    out,
                    &report,
                    None,
                    Some(sc.clock),
                    sc.height(&config),
                    args.json,
                    None,
                )
            }
            proto::Service::Logger => {
                let task = start_logger(&session, Logger::new(robot.clone(), recorder), stop_rx)
                    .await?;
                shutdown_signal().await?;
                let _ = stop_tx.send(true);
                let counts = task.await.map_err(|e| anyhow!("the logger task: {e}"))??;
                if args.json {
                    writeln!(
                        out,
                        "{}",
                        json!({"received": counts.received, "refused": counts.refused, "dropped": counts.dropped, "recording": args.out, "recording_error": counts.recording_error})
                    )?;
                } else {
                    for (k, n) in &counts.received {
                        writeln!(out, "{k}: {n}")?;
                    }
                    writeln!(out, "refused: {}", counts.refused)?;
                    writeln!(out, "dropped (stale or duplicate): {}", counts.dropped)?;
                    if let Some(p) = &args.out {
                        writeln!(out, "recording: {}", p.display())?;
                    }
                }
                match &counts.recording_error {
                    None => Ok(()),
                    Some(e) => Err(anyhow!("the recording is incomplete: {e}").into()),
                }
            }
            other => {
                let task = match other {
                    proto::Service::Sensing => {
                        start_sensing(&session, &config, &robot, &faults, stop_rx).await?
                    }
                    proto::Service::Planner => {
                        start_planner(&session, &config, &robot, &faults, stop_rx, saved.as_ref())
                            .await?
                    }
                    _ => {
                        start_leg_control(
                            &session,
                            &config,
                            &robot,
                            &faults,
                            stop_rx,
                            saved.as_ref(),
                        )
                        .await?
                    }
                };
                shutdown_signal().await?;
                let _ = stop_tx.send(true);
                if let Ok(c) = task.await {
                    // What this process's fault layer did to what it sent.
                    let faults = fault_counts(&faults);
                    if args.json {
                        let mut j = super::climb::inputs_json(&c.inbox);
                        j["faults"] = super::climb::faults_json(&faults);
                        if other == proto::Service::LegControl {
                            j["held_commands"] = json!(c.held_commands);
                            j["stale_holds"] = json!(c.stale_holds);
                        }
                        writeln!(out, "{j}")?;
                    } else {
                        writeln!(out, "{}", c.inbox.summary())?;
                        for line in super::climb::faults_lines(&faults) {
                            writeln!(out, "{line}")?;
                        }
                        if other == proto::Service::LegControl {
                            writeln!(
                                out,
                                "answered with held commands: {}; holding the posture, commands stale: {}",
                                c.held_commands, c.stale_holds
                            )?;
                        }
                    }
                }
                Ok(())
            }
        };
        session
            .close()
            .await
            .map_err(|e| anyhow!("closing the zenoh session: {e}"))?;
        result
    })
}
