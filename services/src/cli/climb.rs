//! `hwlv climb [--step-height H] [--step-distance D] [--seconds S] [--json]`: the services over
//! zenoh in one process (each its own session, peer to peer on loopback, lockstep clock), on a
//! step whose height no service is told.

use std::io::Write;
use std::time::Duration;

use clap::Args;
use serde_json::json;

use hwlv_sim::Terrain;

use super::{bad_input, load_config, Cli, CliError};
use crate::distributed::run_lockstep;

#[derive(Debug, Args)]
pub struct ClimbArgs {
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
    /// Print one JSON object instead of the report.
    #[arg(long)]
    pub json: bool,
}

pub fn run(cli: &Cli, args: &ClimbArgs, out: &mut dyn Write) -> Result<(), CliError> {
    let config = load_config(cli)?;
    let height = args
        .step_height
        .unwrap_or_else(|| config.terrain.steps.first().map_or(0.0, |s| s.height_m));
    if !(height.is_finite() && (0.0..=1.0).contains(&height)) {
        return Err(bad_input(anyhow::anyhow!(
            "--step-height must be in [0, 1] m, got {height}"
        )));
    }
    if !(args.step_distance.is_finite() && args.step_distance > 0.0 && args.step_distance < 3.0) {
        return Err(bad_input(anyhow::anyhow!(
            "--step-distance must be in (0, 3) m, got {}",
            args.step_distance
        )));
    }
    if !(args.seconds.is_finite() && args.seconds > 0.0 && args.seconds <= 3600.0) {
        return Err(bad_input(anyhow::anyhow!(
            "--seconds must be in (0, 3600], got {}",
            args.seconds
        )));
    }
    // The front wheels' leading edge starts at the nominal ankle x + r_w.
    let model = hwlv_sim::RobotModel::from_config(&config);
    let front = model.nominal_ankles()[0].x + model.wheel_radius_m;
    let terrain = if height > 0.0 {
        Terrain::with_step(
            config.terrain.ground_size_m,
            front + args.step_distance,
            height,
            2.0,
        )
    } else {
        Terrain::flat(config.terrain.ground_size_m)
    };
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()?;
    let report = runtime.block_on(run_lockstep(
        &config,
        &terrain,
        args.seconds,
        Duration::from_millis(args.max_wait_ms),
    ))?;
    let reason = report.failure(height > 0.0);
    let m = &report.metrics;
    if args.json {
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
                "missed_ticks": report.missed_ticks,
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
            "{} legs climbed; {:.1} s simulated in {:.1} s wall ({:.2}× real time), {} missed ticks.",
            report.legs_climbed,
            report.sim_time_s,
            report.wall_time_s,
            report.sim_time_s / report.wall_time_s.max(1e-9),
            report.missed_ticks
        )?;
        writeln!(
            out,
            "Ground truth on three legs: least MoS {}, largest load deviation from W/3 {}.",
            fmt(m.min_mos_m, " m"),
            m.max_load_imbalance
                .map_or("-".to_string(), |v| format!("{:.1}%", 100.0 * v))
        )?;
    }
    match reason {
        None => Ok(()),
        Some(r) => Err(anyhow::anyhow!("the climb did not succeed: {r}").into()),
    }
}
