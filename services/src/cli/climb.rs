//! `hwlv climb [--step-height H] [--step-distance D] [--seconds S] [--clock C] [--json]`: the
//! five services over zenoh in one process (each its own session, peer to peer on loopback), on
//! a step whose height no service is told.

use std::io::Write;
use std::time::Duration;

use clap::Args;
use serde_json::json;

use hwlv_sim::{Config, Terrain};

use super::{bad_input, load_config, Cli, CliError};
use crate::distributed::{
    run_direct, run_in_process, Clock, FaultLayer, InProcess, Interrupt, RunReport,
};
use crate::faults::{FaultCount, Faults};
use crate::logger::{open_recorder, Logger, LoggerCounts};
use crate::net::MeshLink;
use hwlv_protocol as proto;

#[derive(Debug, Args)]
pub struct ClimbArgs {
    #[command(flatten)]
    pub scenario: Scenario,
    /// Call the same cores directly in one loop, without zenoh (the baseline of the
    /// distributed run; no logger, no missed ticks).
    #[arg(long)]
    pub direct: bool,
    /// Print one JSON object instead of the report.
    #[arg(long)]
    pub json: bool,
    #[command(flatten)]
    pub record: RecordArgs,
    /// Run four services, without the logger (no recording, no counts).
    #[arg(long, conflicts_with_all = ["out", "no_file", "connect"])]
    pub no_logger: bool,
    /// The link between the services' sessions: a Unix socket each, or a loopback TCP port
    /// each, as separate processes on one host link by default.
    #[arg(long, value_enum, default_value_t = MeshLink::default(), conflicts_with = "direct")]
    pub mesh: MeshLink,
}

/// Where the logger's Rerun recording goes.
#[derive(Clone, Debug, Args)]
pub struct RecordArgs {
    /// Write the recording to this .rrd file (open it with `rerun FILE`).
    #[arg(long, value_name = "FILE", default_value = "climb.rrd")]
    pub out: std::path::PathBuf,
    /// Write no file (with `--connect`, stream only).
    #[arg(long, conflicts_with = "out")]
    pub no_file: bool,
    /// Stream the recording live to a running viewer (default address
    /// rerun+http://127.0.0.1:9876/proxy, where `rerun` listens), besides the file.
    #[arg(long, value_name = "URL", num_args = 0..=1, default_missing_value = hwlv_viewer::DEFAULT_VIEWER_URL)]
    pub connect: Option<String>,
}

impl RecordArgs {
    /// The sinks these flags ask for.
    pub fn sinks(&self) -> Vec<hwlv_viewer::Sink> {
        let mut sinks = Vec::new();
        if !self.no_file {
            sinks.push(hwlv_viewer::Sink::File(self.out.clone()));
        }
        if let Some(url) = &self.connect {
            sinks.push(hwlv_viewer::Sink::Viewer(url.clone()));
        }
        sinks
    }

    /// The file written, if any.
    pub fn file(&self) -> Option<&std::path::Path> {
        (!self.no_file).then_some(self.out.as_path())
    }
}

/// The run the plant makes: the terrain, how long, and its clock.
#[derive(Clone, Debug, Args)]
pub struct Scenario {
    /// Height of the step, m (0: flat ground). Default: the configured terrain's first step.
    #[arg(long, value_name = "M")]
    pub step_height: Option<f64>,
    /// Distance from the front wheels to the step face at the start, m.
    #[arg(long, value_name = "M", default_value_t = 0.3)]
    pub step_distance: f64,
    /// Most sim time to run, s.
    #[arg(long, default_value_t = 200.0)]
    pub seconds: f64,
    /// Bound on the plant's wait for each tick's joint targets, ms.
    #[arg(long, default_value_t = 500)]
    pub max_wait_ms: u64,
    /// In lockstep, how long the plant waits for an answer before it sends a barrier round the
    /// loop (a lost answer is then known lost in one round trip), ms.
    #[arg(long, value_name = "MS", default_value_t = 2.0)]
    pub barrier_ms: f64,
    /// Who sets the pace: `lockstep` (each tick waits for its joint targets; deterministic) or
    /// `realtime` (the plant steps at wall-clock pace with the newest targets it has).
    #[arg(long, value_enum, default_value_t = ClockArg::Lockstep)]
    pub clock: ClockArg,
    /// Inject faults between the services and zenoh (a TOML fault file: per stream drop,
    /// duplicate and corrupt probabilities, outages, delay, jitter and reordering in sim time,
    /// seeded; see `services::faults`). Each process of a run applies the same file to what it
    /// sends.
    #[arg(long, value_name = "FILE")]
    pub faults: Option<std::path::PathBuf>,
    /// A fault rule on the command line, after those of `--faults`:
    /// `STREAM:KEY=VALUE,...` with the keys of a fault file's rule, an outage as
    /// `outage=START+DURATION` (s). Repeatable: `--fault plant/sensors:drop=0.2 --fault
    /// '*:jitter_ms=2,reorder=0.01'`. As in a file, a rule replaces what earlier rules set for
    /// its streams, but outages add up.
    #[arg(long = "fault", value_name = "RULE")]
    pub fault_rules: Vec<String>,
    /// The fault layer's seed (instead of the fault file's; default 1 without a file).
    #[arg(long, value_name = "N")]
    pub fault_seed: Option<u64>,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum ClockArg {
    Lockstep,
    Realtime,
}

impl Scenario {
    /// The plant's clock of `--clock`, `--max-wait-ms` and `--barrier-ms`.
    pub fn pace(&self) -> Result<Clock, CliError> {
        let max = self.max_wait_ms as f64;
        if self.max_wait_ms == 0 {
            return Err(bad_input(anyhow::anyhow!(
                "--max-wait-ms must be at least 1"
            )));
        }
        if !(self.barrier_ms.is_finite() && self.barrier_ms > 0.0 && self.barrier_ms <= max) {
            return Err(bad_input(anyhow::anyhow!(
                "--barrier-ms must be in (0, --max-wait-ms = {max}], got {}",
                self.barrier_ms
            )));
        }
        Ok(match self.clock {
            ClockArg::Lockstep => Clock::Lockstep {
                max_wait: Duration::from_millis(self.max_wait_ms),
                barrier_after: Duration::from_secs_f64(self.barrier_ms * 1e-3),
            },
            ClockArg::Realtime => Clock::Realtime,
        })
    }

    /// The fault layer of `--faults`, or none.
    pub fn fault_layer(&self) -> Result<FaultLayer, CliError> {
        if self.faults.is_none() && self.fault_rules.is_empty() {
            if self.fault_seed.is_some() {
                return Err(bad_input(anyhow::anyhow!(
                    "--fault-seed needs --faults FILE or --fault RULE"
                )));
            }
            return Ok(None);
        }
        let mut faults = match &self.faults {
            Some(p) => Faults::from_file(p).map_err(|e| bad_input(anyhow::anyhow!(e)))?,
            None => Faults::default().with_seed(1),
        };
        for rule in &self.fault_rules {
            faults
                .add_rule_arg(rule)
                .map_err(|e| bad_input(anyhow::anyhow!(e)))?;
        }
        if let Some(seed) = self.fault_seed {
            faults = faults.with_seed(seed);
        }
        Ok(Some(std::sync::Arc::new(faults)))
    }

    /// The step height this run uses (the configured terrain's first step by default).
    pub fn height(&self, config: &Config) -> f64 {
        self.step_height
            .unwrap_or_else(|| config.terrain.steps.first().map_or(0.0, |s| s.height_m))
    }

    /// Checks the arguments and builds the terrain: a step `step_distance` ahead of the front
    /// wheels, or flat ground.
    pub fn terrain(&self, config: &Config) -> Result<Terrain, CliError> {
        let height = self.height(config);
        if !(height.is_finite() && (0.0..=1.0).contains(&height)) {
            return Err(bad_input(anyhow::anyhow!(
                "--step-height must be in [0, 1] m, got {height}"
            )));
        }
        check_run(self.step_distance, self.seconds)?;
        Ok(Terrain::step_ahead(config, height, self.step_distance))
    }
}

/// `--step-distance` and `--seconds` of a climb (`hwlv climb`, `hwlv service`, `hwlv sweep`).
pub(super) fn check_run(step_distance: f64, seconds: f64) -> Result<(), CliError> {
    if !(step_distance.is_finite() && step_distance > 0.0 && step_distance < 3.0) {
        return Err(bad_input(anyhow::anyhow!(
            "--step-distance must be in (0, 3) m, got {step_distance}"
        )));
    }
    if !(seconds.is_finite() && seconds > 0.0 && seconds <= 3600.0) {
        return Err(bad_input(anyhow::anyhow!(
            "--seconds must be in (0, 3600], got {seconds}"
        )));
    }
    Ok(())
}

/// A tokio runtime for the commands that talk over zenoh.
pub fn runtime() -> Result<tokio::runtime::Runtime, CliError> {
    Ok(tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()?)
}

pub fn run(cli: &Cli, args: &ClimbArgs, out: &mut dyn Write) -> Result<(), CliError> {
    let config = load_config(cli)?;
    let sc = &args.scenario;
    let terrain = sc.terrain(&config)?;
    let faults = sc.fault_layer()?;
    let pace = sc.pace()?;
    if args.direct {
        if faults.is_some() {
            return Err(bad_input(anyhow::anyhow!(
                "--faults acts on the messages between the services; --direct sends none"
            )));
        }
        let report = run_direct(&config, &terrain, sc.seconds, 0.0)?.report;
        return print_report(
            out,
            &report,
            None,
            None,
            sc.height(&config),
            args.json,
            None,
        );
    }
    let robot = hwlv_protocol::RobotId::new(config.robot.id.clone()).map_err(bad_input)?;
    let sinks = if args.no_logger {
        Vec::new()
    } else {
        args.record.sinks()
    };
    // A path that cannot be written is an error before anything starts.
    let recorder = if sinks.is_empty() {
        None
    } else {
        Some(open_recorder(&config, &robot, &terrain, &sinks).map_err(bad_input)?)
    };
    let logger = (!args.no_logger).then(|| Logger::new(robot.clone(), recorder));
    // Ctrl-C or SIGTERM ends the run early; the logger still closes a whole recording.
    let interrupt = Interrupt::new();
    let (report, logged) = runtime()?.block_on(async {
        interrupt.on_signals()?;
        let run = InProcess {
            link: args.mesh,
            ..InProcess::new(sc.seconds, pace)
        };
        run_in_process(&config, &terrain, run, logger, &interrupt, &faults).await
    })?;
    print_report(
        out,
        &report,
        (!args.no_logger).then_some(&logged),
        Some(sc.clock),
        sc.height(&config),
        args.json,
        if args.no_logger {
            None
        } else {
            args.record.file()
        },
    )
}

/// Prints a run (one JSON object with `json`); an error with the reason when it did not succeed.
/// `clock` is `None` for the direct loop (no clock: the cores are called in turn).
pub fn print_report(
    out: &mut dyn Write,
    report: &RunReport,
    logged: Option<&LoggerCounts>,
    clock: Option<ClockArg>,
    height: f64,
    json: bool,
    recording: Option<&std::path::Path>,
) -> Result<(), CliError> {
    let reason = report.failure(height > 0.0);
    let m = &report.metrics;
    if json {
        let phases: Vec<_> = report
            .phases
            .iter()
            .map(|p| {
                json!({
                    "t_s": p.t_s,
                    "leg": p.leg.map(|l| l.to_string()),
                    "phase": p.phase.to_string(),
                    "event": p.event,
                })
            })
            .collect();
        writeln!(
            out,
            "{}",
            json!({
                "success": reason.is_none(),
                "legs_climbed": report.legs_climbed,
                "step_height_m": height,
                "sim_time_s": report.sim_time_s,
                "wall_time_s": report.wall_time_s,
                "real_time_factor": report.sim_time_s / report.wall_time_s.max(1e-9),
                "min_mos_m": m.min_mos_m,
                "max_load_imbalance": m.max_load_imbalance,
                "link_contact_ticks": m.non_wheel_contact_ticks,
                "clock": clock.map_or("direct".to_string(), |c| format!("{c:?}").to_lowercase()),
                "ticks": report.ticks,
                "missed_ticks": report.missed_ticks,
                "barriers": report.barriers,
                "longest_wait_s": report.longest_wait_s,
                "interrupted": report.interrupted,
                "outages": report
                    .outages
                    .iter()
                    .map(|o| json!({"service": o.service.as_str(), "lost_s": o.lost_s, "back_s": o.back_s, "held_after_s": o.held_after_s}))
                    .collect::<Vec<_>>(),
                "faults": faults_json(&report.faults),
                "leg_control": {"held_commands": report.held_commands, "stale_holds": report.stale_holds},
                "control_latency_ms": latency_ms(report),
                "inputs": report
                    .inputs
                    .iter()
                    .map(|(k, c)| (k.to_string(), inputs_json(c)))
                    .collect::<serde_json::Map<_, _>>(),
                "logger": logged.map(|l| json!({"received": l.received, "refused": l.refused, "dropped": l.dropped})),
                "recording": recording.map(|p| p.display().to_string()),
                "phases": phases,
                "reason": reason,
            })
        )?;
    } else {
        for p in &report.phases {
            let leg = p.leg.map_or("    ".to_string(), |l| l.to_string());
            writeln!(out, "{:8.3} s  {leg}  {}", p.t_s, p.event)?;
        }
        let fmt =
            |x: Option<f64>, unit: &str| x.map_or("-".to_string(), |v| format!("{v:.3}{unit}"));
        writeln!(
            out,
            "{} legs climbed; {:.1} s simulated in {:.1} s wall ({:.2}× real time), {} missed ticks, \
             {} barriers sent.",
            report.legs_climbed,
            report.sim_time_s,
            report.wall_time_s,
            report.sim_time_s / report.wall_time_s.max(1e-9),
            report.missed_ticks,
            report.barriers
        )?;
        if let Some(p) = latency_ms(report) {
            writeln!(
                out,
                "Control latency (a reading published → the joint targets it caused received): \
                 p50 {:.3} ms, p99 {:.3} ms, p99.9 {:.3} ms, max {:.3} ms over {} answers.",
                p.p50, p.p99, p.p999, p.max, p.samples
            )?;
        }
        for line in faults_lines(&report.faults) {
            writeln!(out, "{line}")?;
        }
        if report.held_commands + report.stale_holds > 0 {
            writeln!(
                out,
                "Leg control answered {} states with held commands (theirs lost) and held the \
                 posture for {} (commands stale).",
                report.held_commands, report.stale_holds
            )?;
        }
        for o in &report.outages {
            writeln!(
                out,
                "{} gone at {:.3} s (liveliness token withdrawn), {}; drives holding {}.",
                o.service,
                o.lost_s,
                o.back_s
                    .map_or("not back".to_string(), |b| format!("back at {b:.3} s")),
                o.held_after_s
                    .map_or("never".to_string(), |h| format!("{:.0} ms later", 1e3 * h))
            )?;
        }
        for (service, c) in &report.inputs {
            if c.refused.total() + c.dropped() > 0 {
                writeln!(out, "{service} {}.", c.summary())?;
            }
        }
        if let Some(l) = logged {
            let streams: Vec<String> = l.received.iter().map(|(k, n)| format!("{k} {n}")).collect();
            writeln!(
                out,
                "The logger received: {}; refused {}, dropped {} (stale or duplicate).",
                streams.join(", "),
                l.refused,
                l.dropped
            )?;
        }
        if let Some(p) = recording {
            writeln!(
                out,
                "Recording: {} (open it with `rerun {}`).",
                p.display(),
                p.display()
            )?;
        }
        writeln!(
            out,
            "Ground truth on three legs: least MoS {}, largest load deviation from W/3 {}.",
            fmt(m.min_mos_m, " m"),
            m.max_load_imbalance
                .map_or("-".to_string(), |v| format!("{:.1}%", 100.0 * v))
        )?;
        if m.non_wheel_contact_ticks > 0 {
            writeln!(
                out,
                "Ground truth: a link other than a wheel touched the terrain on {} ticks ({:.2}% of the run).",
                m.non_wheel_contact_ticks,
                100.0 * m.non_wheel_contact_ticks as f64 / report.ticks.max(1) as f64
            )?;
        }
    }
    match reason {
        None => Ok(()),
        Some(r) => Err(anyhow::anyhow!("the climb did not succeed: {r}").into()),
    }
}

/// The control latency of a realtime run, ms (none in lockstep or direct runs).
fn latency_ms(report: &RunReport) -> Option<crate::bench::Percentiles> {
    let ms: Vec<f64> = report.control_latency_s.iter().map(|s| s * 1e3).collect();
    crate::bench::Percentiles::of(&ms)
}

/// What the fault layer did, per stream, for `--json`.
pub fn faults_json(faults: &[(proto::Stream, FaultCount)]) -> serde_json::Value {
    faults
        .iter()
        .map(|(s, c)| {
            let j = json!({"dropped": c.dropped, "duplicated": c.duplicated, "corrupted": c.corrupted, "delayed": c.delayed, "reordered": c.reordered});
            (s.suffix().to_string(), j)
        })
        .collect::<serde_json::Map<_, _>>()
        .into()
}

/// What the fault layer did, a line per stream.
pub fn faults_lines(faults: &[(proto::Stream, FaultCount)]) -> Vec<String> {
    faults
        .iter()
        .map(|(s, c)| {
            format!(
                "Faults on {}: {} dropped, {} duplicated, {} corrupted, {} delayed, {} reordered.",
                s.suffix(),
                c.dropped,
                c.duplicated,
                c.corrupted,
                c.delayed,
                c.reordered
            )
        })
        .collect()
}

/// What one service's inbox refused (by kind) and dropped, for `--json`.
pub fn inputs_json(c: &crate::inbox::InboxCounts) -> serde_json::Value {
    let refused: serde_json::Map<String, serde_json::Value> = c
        .refused
        .by_kind()
        .into_iter()
        .map(|(k, n)| (k.to_string(), json!(n)))
        .collect();
    json!({"refused": refused, "duplicate": c.duplicate, "stale": c.stale})
}
