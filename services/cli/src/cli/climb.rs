//! `hwlv climb [--step-height H] [--step-distance D] [--seconds S] [--clock C] [--json]`: the
//! five services over zenoh in one process (each its own session, peer to peer on loopback), on
//! a step whose height no service is told.

use std::io::Write;

use clap::Args;
use serde_json::json;

use super::common::{runtime, ClockArg, Scenario};
use super::{load_config, Cli};
use crate::error::{bad_input, CliError};
use hwlv_cores::logger::{Logger, LoggerCounts};
use hwlv_protocol as proto;
use hwlv_shells::direct::run_direct;
use hwlv_shells::faults::FaultCount;
use hwlv_shells::in_process::{run_in_process, InProcess, Interrupt};
use hwlv_shells::net::MeshLink;
use hwlv_shells::recording::open_recorder;
use hwlv_shells::report::RunReport;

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
    /// Replace the `--out` file if it exists (an existing recording is otherwise refused and
    /// kept as it is).
    #[arg(long, conflicts_with = "no_file")]
    pub force: bool,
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
            let mode = if self.force {
                hwlv_viewer::FileMode::Replace
            } else {
                hwlv_viewer::FileMode::New
            };
            sinks.push(hwlv_viewer::Sink::File(self.out.clone(), mode));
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

pub fn run(cli: &Cli, args: &ClimbArgs, out: &mut dyn Write) -> Result<(), CliError> {
    let config = load_config(cli)?;
    let sc = &args.scenario;
    let plant = sc.plant(&config)?;
    let terrain = sc.terrain(&plant)?;
    let faults = sc.fault_layer()?;
    let pace = sc.pace()?;
    if args.direct {
        if faults.is_some() {
            return Err(bad_input(anyhow::anyhow!(
                "--faults acts on the messages between the services; --direct sends none"
            )));
        }
        let report = run_direct(&config, &plant, &terrain, sc.seconds, 0.0)?.report;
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
        // On a terminal, one live line of the run's progress; piped, the report alone.
        let run = InProcess {
            link: args.mesh,
            progress: hwlv_shells::clock::Progress::on_terminal_else(
                hwlv_shells::clock::Progress::Off,
            ),
            ..InProcess::new(sc.seconds, pace)
        };
        run_in_process(&config, &plant, &terrain, run, logger, &interrupt, &faults).await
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
    let recording_error = logged.and_then(|l| l.recording_error.as_deref());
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
                "fell": m.fall.map(|f| f.to_string()),
                "min_mos_m": m.min_mos_m,
                "min_mos_four_m": m.min_mos_four_m,
                "max_load_imbalance": m.max_load_imbalance,
                "max_load_deviation_three": m.max_load_deviation_three,
                "max_tilt_deg": m.max_tilt_deg,
                "max_cog_error_m": m.max_cog_error_m,
                "max_mos_overestimate_m": m.max_mos_overestimate_m,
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
                "logger": logged.map(|l| json!({"received": l.received, "refused": l.refused, "dropped": l.dropped, "recording_error": l.recording_error})),
                "recording": recording.map(|p| p.display().to_string()),
                "recording_complete": recording.map(|_| recording_error.is_none()),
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
        match (recording, recording_error) {
            (Some(p), None) => writeln!(
                out,
                "Recording: {} (open it with `rerun {}`).",
                p.display(),
                p.display()
            )?,
            (Some(p), Some(e)) => writeln!(
                out,
                "Recording: {} is incomplete: {e}; what it holds reads with `hwlv inspect {} \
                 --partial`.",
                p.display(),
                p.display()
            )?,
            (None, _) => {}
        }
        let pct = |x: Option<f64>| x.map_or("-".to_string(), |v| format!("{:.1}%", 100.0 * v));
        if let Some(f) = m.fall {
            writeln!(out, "Ground truth: the robot {f}.")?;
        }
        writeln!(
            out,
            "Ground truth: least MoS {} on three wheels and {} on four; largest load deviation \
             from W/3 {} where the chassis stood at its planned centre of pressure, {} on any \
             tick on three wheels; tilt up to {:.1}°.",
            fmt(m.min_mos_m, " m"),
            fmt(m.min_mos_four_m, " m"),
            pct(m.max_load_imbalance),
            pct(m.max_load_deviation_three),
            m.max_tilt_deg,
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
    match (reason, recording_error) {
        (None, None) => Ok(()),
        (Some(r), _) => Err(anyhow::anyhow!("the climb did not succeed: {r}").into()),
        (None, Some(e)) => Err(anyhow::anyhow!("the recording is incomplete: {e}").into()),
    }
}

/// The control latency of a realtime run, ms (none in lockstep or direct runs).
fn latency_ms(report: &RunReport) -> Option<crate::measure::Percentiles> {
    let ms: Vec<f64> = report.control_latency_s.iter().map(|s| s * 1e3).collect();
    crate::measure::Percentiles::of(&ms)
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
pub fn inputs_json(c: &hwlv_cores::inbox::InboxCounts) -> serde_json::Value {
    let refused: serde_json::Map<String, serde_json::Value> = c
        .refused
        .by_kind()
        .into_iter()
        .map(|(k, n)| (k.to_string(), json!(n)))
        .collect();
    json!({"refused": refused, "duplicate": c.duplicate, "stale": c.stale})
}
