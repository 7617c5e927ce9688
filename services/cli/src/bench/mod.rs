//! `hwlv bench`: measures the planner's solvers, the leg kinematics, the wire codec, the logger
//! and the plant on this machine, in one run, and prints medians and tails.
//!
//! Every case times single calls (`Instant` around each), except the sub-microsecond ones, which
//! time batches and divide. Results are wall-clock on whatever else the machine is doing: compare
//! figures from one run.

use std::hint::black_box;
use std::io::Write;
use std::time::Instant;

use clap::Args;
use serde::Serialize;

use hwlv_model::{BoundsMode, Config, LegId, RobotModel};
use hwlv_protocol as proto;

use crate::error::CliError;
use crate::measure::Percentiles;
use hwlv_cores::planner::{max_push, optimise, plan_support, RedistributionProblem};

mod latency;
mod loops;
mod plant;
mod scaling;

pub use latency::latency_cases;
use latency::latency_verdict;
pub use loops::{loop_cases, LoopRow};
pub use plant::{mujoco_anchor, plant_cases};
pub use scaling::{scaling_cases, scaling_verdict, ScalingRow};

#[derive(Debug, Args)]
pub struct BenchArgs {
    /// A MuJoCo anchor script to run beside the plant instead of the embedded one
    /// (`sim/model/anchor/mujoco_bench.py`); it takes `--mjcf FILE --json --steps N`. Skipped
    /// with a note when the `mujoco` Python package is missing.
    #[arg(long, value_name = "FILE")]
    pub mujoco: Option<std::path::PathBuf>,
    /// Only the plant cases (and the MuJoCo anchor).
    #[arg(long)]
    pub plant_only: bool,
    /// Timed samples per case.
    #[arg(long, default_value_t = 2000)]
    pub samples: usize,
    /// Seconds of realtime control for the latency cases (0: skip them).
    #[arg(long, value_name = "S", default_value_t = 5.0)]
    pub latency_seconds: f64,
    /// Robots on one zenoh network for the scaling runs (comma-separated counts).
    #[arg(long, value_name = "N,N,...", value_delimiter = ',', default_values_t = [1, 2, 4, 8])]
    pub robots: Vec<usize>,
    /// Sim time of each robot in the lockstep scaling runs, s (0: skip them).
    #[arg(long, value_name = "S", default_value_t = 10.0)]
    pub scaling_seconds: f64,
    /// Sim time of each robot in the realtime scaling runs, s (0: skip them).
    #[arg(long, value_name = "S", default_value_t = 3.0)]
    pub realtime_scaling_seconds: f64,
    /// Sim time of the 0.16 m climb for the closed loop three ways, s (0: skip them).
    #[arg(long, value_name = "S", default_value_t = 20.0)]
    pub loop_seconds: f64,
    /// Last, time a cold build of the workspace (`cargo test --release --workspace --no-run`
    /// into an empty target directory, removed afterwards): 20+ minutes on two cores.
    #[arg(long)]
    pub cold_build: bool,
    /// The workspace to build cold (this directory or one above it).
    #[arg(long, value_name = "DIR", default_value = ".")]
    pub workspace: std::path::PathBuf,
    /// Print one JSON object instead of the table.
    #[arg(long)]
    pub json: bool,
}

/// Summary statistics of one case, microseconds.
#[derive(Clone, Debug, Serialize)]
pub struct CaseResult {
    pub name: String,
    pub samples: usize,
    pub p50_us: f64,
    pub p99_us: f64,
    pub p999_us: f64,
    pub max_us: f64,
    pub mean_us: f64,
    /// The target the project holds this case to, if any.
    pub target_us: Option<f64>,
    /// Simulated time over wall time at the median, for plant cases.
    pub real_time_factor: Option<f64>,
    /// The logger case: the recording's size per simulated minute, MB.
    pub mb_per_sim_minute: Option<f64>,
}

impl CaseResult {
    fn from_samples(name: &str, us: Vec<f64>, target_us: Option<f64>) -> CaseResult {
        let p = Percentiles::of(&us).unwrap_or(Percentiles {
            samples: 0,
            p50: f64::NAN,
            p99: f64::NAN,
            p999: f64::NAN,
            max: f64::NAN,
            mean: f64::NAN,
        });
        CaseResult {
            name: name.to_string(),
            samples: p.samples,
            p50_us: p.p50,
            p99_us: p.p99,
            p999_us: p.p999,
            max_us: p.max,
            mean_us: p.mean,
            target_us,
            real_time_factor: None,
            mb_per_sim_minute: None,
        }
    }

    /// `true` unless a target exists and p99 exceeds it.
    pub fn meets_target(&self) -> bool {
        self.target_us.is_none_or(|t| self.p99_us <= t)
    }
}

/// Times `f` once per sample.
fn time_each(samples: usize, mut f: impl FnMut()) -> Vec<f64> {
    // Warm caches and the allocator first.
    for _ in 0..samples.min(50) {
        f();
    }
    (0..samples)
        .map(|_| {
            let t = Instant::now();
            f();
            t.elapsed().as_secs_f64() * 1e6
        })
        .collect()
}

/// Times batches of `batch` calls and reports per call.
fn time_batched(samples: usize, batch: usize, mut f: impl FnMut()) -> Vec<f64> {
    time_each(samples, || {
        for _ in 0..batch {
            f();
        }
    })
    .into_iter()
    .map(|us| us / batch as f64)
    .collect()
}

/// Runs every case.
pub fn run_all(config: &Config, samples: usize) -> Result<Vec<CaseResult>, CliError> {
    let model = RobotModel::from_config(config);
    let nominal = model.nominal_angles();
    let mut results = Vec::new();

    for mode in [BoundsMode::Paper, BoundsMode::Kinematic] {
        let problems: Vec<RedistributionProblem> = LegId::ALL
            .into_iter()
            .map(|lift| {
                let plan = plan_support(config, &model, lift, mode, &nominal)?;
                let mut p = RedistributionProblem::equal_loads(
                    lift,
                    plan.nominal_contacts_m,
                    plan.x_bounds_m,
                );
                p.tolerance_m = config.planner.objective_tolerance_m;
                Ok(p)
            })
            .collect::<Result<_, CliError>>()?;
        let mut i = 0;
        let mut failure = None;
        let us = time_each(samples, || {
            let p = &problems[i % problems.len()];
            i += 1;
            if let Err(e) = optimise(black_box(p)) {
                failure = Some(e);
            }
        });
        if let Some(e) = failure {
            return Err(e.into());
        }
        results.push(CaseResult::from_samples(
            &format!("redistribution optimiser ({mode} bounds, 4 legs in turn)"),
            us,
            Some(1000.0),
        ));
    }

    let plan = plan_support(config, &model, LegId::Leg1, config.planner.bounds, &nominal)?;
    let push_problem = plan.push_problem.clone();
    let mut failure = None;
    let us = time_each(samples, || {
        if let Err(e) = max_push(black_box(&push_problem)) {
            failure = Some(e);
        }
    });
    if let Some(e) = failure {
        return Err(e.into());
    }
    results.push(CaseResult::from_samples(
        "friction-cone SOCP (max push)",
        us,
        Some(200.0),
    ));

    let us = time_each(samples.min(500), || {
        let _ = black_box(plan_support(
            config,
            &model,
            LegId::Leg1,
            config.planner.bounds,
            &nominal,
        ));
    });
    results.push(CaseResult::from_samples(
        "whole support plan (bounds + optimiser + shift + push)",
        us,
        None,
    ));

    let leg = model.leg(LegId::Leg1);
    let mut q = leg.nominal;
    let us = time_batched(samples, 1000, || {
        q[1] += 1e-9;
        let p = leg.ankle_in_world(black_box(&q), 0.01, -0.02);
        let j = leg.jacobian_world(black_box(&q), 0.01, -0.02);
        black_box((p, j));
    });
    results.push(CaseResult::from_samples(
        "FK + Jacobian in {W}, one leg",
        us,
        None,
    ));

    let reading = example_sensor_readings(config)?;
    let mut buf = Vec::with_capacity(512);
    let mut failure = None;
    let us = time_batched(samples, 100, || {
        proto::encode_into(black_box(&reading), &mut buf);
        if let Err(e) = proto::decode(black_box(&buf)) {
            failure = Some(e);
        }
    });
    if let Some(e) = failure {
        return Err(anyhow::anyhow!("decoding the bench message failed: {e}").into());
    }
    results.push(CaseResult::from_samples(
        &format!("encode + decode SensorReadings ({} bytes)", buf.len()),
        us,
        None,
    ));
    Ok(results)
}

/// The logger recording one tick of a real climb (its six messages decoded, checked, counted
/// and written to an .rrd in the temporary directory, chunks and all): the time per tick and
/// how many ticks a second it keeps up with.
pub fn logger_case(config: &Config, ticks: usize) -> Result<CaseResult, CliError> {
    use hwlv_cores::logger::Logger;
    use hwlv_shells::direct::run_direct_observed;
    use hwlv_shells::recording::open_recorder;
    let terrain = hwlv_sim::Terrain::step_ahead(config, 0.12, 0.3);
    let robot = proto::RobotId::new(config.robot.id.clone())?;
    // The messages of the first `ticks + 50` ticks of the default climb, encoded.
    let mut payloads: Vec<Vec<(String, Vec<u8>)>> = Vec::with_capacity(ticks + 50);
    let seconds = (ticks + 50) as f64 * config.sim.time_step_s;
    run_direct_observed(config, config, &terrain, seconds, 0.0, |tick| {
        payloads.push(
            tick.to_messages()
                .iter()
                .map(|(stream, msg)| (stream.key(&robot), proto::encode(msg)))
                .collect(),
        );
    })?;
    let path = std::env::temp_dir().join(format!("hwlv-bench-logger-{}.rrd", std::process::id()));
    let sink = hwlv_viewer::Sink::File(path.clone(), hwlv_viewer::FileMode::Replace);
    let recorder = open_recorder(config, &robot, &terrain, &[sink])?;
    let mut logger = Logger::new(robot, Some(recorder));
    let mut next = payloads.iter();
    let us = time_each(ticks, || {
        if let Some(tick) = next.next() {
            for (key, bytes) in tick {
                logger.on_payload(key, bytes);
            }
        }
    });
    let counts = logger.finish();
    if let Some(e) = &counts.recording_error {
        return Err(anyhow::anyhow!("the logger case's recording: {e}").into());
    }
    // Every tick handed over (the warm-up's too), closed with its footer.
    let recorded = payloads.len().min(ticks + ticks.min(50));
    let bytes = std::fs::metadata(&path).map(|m| m.len()).unwrap_or(0);
    std::fs::remove_file(&path).ok();
    if counts.dropped + counts.refused > 0 {
        return Err(anyhow::anyhow!("the logger refused or dropped messages: {counts:?}").into());
    }
    let mut r =
        CaseResult::from_samples("logger: record one tick (6 messages) to an .rrd", us, None);
    r.real_time_factor = Some(config.sim.time_step_s * 1e6 / r.mean_us);
    let sim_minutes = recorded as f64 * config.sim.time_step_s / 60.0;
    r.mb_per_sim_minute = Some(bytes as f64 / 1e6 / sim_minutes.max(1e-9));
    Ok(r)
}

/// A plant sensor message with realistic values (the nominal standing posture).
pub fn example_sensor_readings(config: &Config) -> Result<proto::Message, proto::RobotIdError> {
    let model = RobotModel::from_config(config);
    let robot = proto::RobotId::new(config.robot.id.clone())?;
    let legs = std::array::from_fn(|i| {
        let q = model.legs[i].nominal;
        proto::LegReading {
            joint_angles_rad: [q[0], q[1], q[2]],
            joint_rates_rad_s: [0.001, -0.002, 0.003],
            wheel_angle_rad: 12.5 + i as f64,
            wheel_rate_rad_s: 2.0,
            spring_extension_m: -0.0034,
            spring_torsion_rad: 0.0012,
            joint_goals_rad: [q[0] + 0.001, q[1] - 0.002, q[2] + 0.003],
        }
    });
    Ok(proto::Message::SensorReadings(proto::SensorReadings {
        header: proto::Header::new(robot, 123_456, 123_456_000_000),
        legs,
        imu: proto::Imu {
            roll_rad: 0.001,
            pitch_rad: -0.002,
            roll_rate_rad_s: 0.0,
            pitch_rate_rad_s: 0.0,
        },
        drives_holding: false,
    }))
}

/// `hwlv bench`.
pub fn run(config: &Config, args: &BenchArgs, out: &mut dyn Write) -> Result<(), CliError> {
    // A wrong --workspace fails now, not after the other cases.
    if args.cold_build {
        crate::cold_build::workspace_root(&args.workspace)?;
    }
    let mut results = if args.plant_only {
        Vec::new()
    } else {
        let mut r = run_all(config, args.samples.max(10))?;
        r.push(logger_case(config, (args.samples.max(10) * 2).max(2000))?);
        r
    };
    results.extend(plant_cases(config, args.samples.max(10) * 5)?);
    if !(args.latency_seconds.is_finite() && (0.0..=600.0).contains(&args.latency_seconds)) {
        return Err(crate::error::bad_input(anyhow::anyhow!(
            "--latency-seconds must be in [0, 600], got {}",
            args.latency_seconds
        )));
    }
    for (flag, v) in [
        ("--scaling-seconds", args.scaling_seconds),
        ("--realtime-scaling-seconds", args.realtime_scaling_seconds),
        ("--loop-seconds", args.loop_seconds),
    ] {
        if !(v.is_finite() && (0.0..=600.0).contains(&v)) {
            return Err(crate::error::bad_input(anyhow::anyhow!(
                "{flag} must be in [0, 600], got {v}"
            )));
        }
    }
    if args.robots.is_empty() || args.robots.iter().any(|n| !(1..=64).contains(n)) {
        return Err(crate::error::bad_input(anyhow::anyhow!(
            "--robots must list counts from 1 to 64, got {:?}",
            args.robots
        )));
    }
    let latency = if args.plant_only || args.latency_seconds == 0.0 {
        None
    } else {
        let cases = latency_cases(config, args.latency_seconds)?;
        let verdict = latency_verdict(&cases);
        results.extend(cases);
        Some(verdict)
    };
    let loops = if args.plant_only || args.loop_seconds == 0.0 {
        Vec::new()
    } else {
        loop_cases(config, args.loop_seconds)?
    };
    let scaling = if args.plant_only {
        Vec::new()
    } else {
        scaling_cases(
            config,
            &args.robots,
            args.scaling_seconds,
            args.realtime_scaling_seconds,
        )?
    };
    let anchor = mujoco_anchor(config, args.mujoco.as_deref());
    // Last, alone: it loads every core for minutes.
    let cold = if args.cold_build {
        if !args.json {
            eprintln!(
                "cold build of the workspace ({}): cargo's progress follows",
                crate::cold_build::BUILD_ARGS.join(" ")
            );
        }
        Some(crate::cold_build::cold_build(&args.workspace)?)
    } else {
        None
    };
    if args.json {
        let anchor = match &anchor {
            Ok(v) => v.clone(),
            Err(why) => serde_json::json!({ "skipped": why }),
        };
        writeln!(
            out,
            "{}",
            serde_json::json!({
                "cases": results,
                "mujoco": anchor,
                "latency": latency,
                "loop": loops,
                "scaling": scaling,
                "scaling_verdict": scaling_verdict(&scaling),
                "cold_build": cold,
            })
        )?;
    } else {
        writeln!(
            out,
            "{:<58} {:>9} {:>9} {:>9} {:>9} {:>9} {:>8}",
            "case", "p50 µs", "p99 µs", "p99.9 µs", "max µs", "target", "ok"
        )?;
        for r in &results {
            writeln!(
                out,
                "{:<58} {:>9.3} {:>9.3} {:>9.3} {:>9.3} {:>9} {:>8}",
                r.name,
                r.p50_us,
                r.p99_us,
                r.p999_us,
                r.max_us,
                r.target_us
                    .map(|t| format!("{t:.0}"))
                    .unwrap_or_else(|| "-".into()),
                if r.meets_target() { "yes" } else { "NO" }
            )?;
            if let Some(rtf) = r.real_time_factor {
                writeln!(out, "{:<58} {rtf:>9.1}× real time", "")?;
            }
            if let Some(mb) = r.mb_per_sim_minute {
                writeln!(
                    out,
                    "{:<58} {mb:>9.1} MB of recording per simulated minute",
                    ""
                )?;
            }
        }
        match anchor {
            Ok(v) => {
                for scene in ["standing", "pressing_step"] {
                    writeln!(
                        out,
                        "mujoco {} {scene}: {} µs per 1 ms step, {}× real time",
                        v["mujoco"].as_str().unwrap_or("?"),
                        v[scene]["step_us"],
                        v[scene]["real_time_factor"]
                    )?;
                }
            }
            Err(why) => writeln!(out, "mujoco anchor skipped: {why}")?,
        }
        if let Some(v) = &latency {
            writeln!(out, "{}", v["summary"].as_str().unwrap_or_default())?;
        }
        if !loops.is_empty() {
            writeln!(
                out,
                "{:<32} {:>7} {:>8} {:>10} {:>10} {:>7}",
                "the closed loop", "sim s", "wall s", "× real", "× direct", "missed"
            )?;
            for r in &loops {
                writeln!(
                    out,
                    "{:<32} {:>7.1} {:>8.2} {:>10.2} {:>10.2} {:>7}",
                    r.way, r.sim_s, r.wall_s, r.real_time_factor, r.vs_direct, r.missed_ticks
                )?;
            }
        }
        if !scaling.is_empty() {
            writeln!(
                out,
                "{:<9} {:>6} {:>7} {:>8} {:>15} {:>7} {:>9} {:>8} {:>4}",
                "clock",
                "robots",
                "sim s",
                "wall s",
                "wall / robot-s",
                "vs N×1",
                "least RTF",
                "missed",
                "ok"
            )?;
            for r in &scaling {
                writeln!(
                    out,
                    "{:<9} {:>6} {:>7.1} {:>8.2} {:>15.3} {:>7.2} {:>9.2} {:>7.1}% {:>4}",
                    r.clock,
                    r.robots,
                    r.sim_s,
                    r.wall_s,
                    r.wall_per_robot_sim_s,
                    r.vs_linear,
                    r.least_real_time_factor,
                    100.0 * r.worst_missed_share,
                    if r.all_ok { "yes" } else { "NO" }
                )?;
            }
            writeln!(out, "{}", scaling_verdict(&scaling))?;
        }
        if let Some(c) = &cold {
            // Whole seconds first: 1199.6 s is 20 min 00 s, not 19 min 60 s.
            let s = c.wall_s.round() as u64;
            writeln!(
                out,
                "cold build (`{}` in {}, empty target directory, {} cores): {} min {:02} s",
                c.command,
                c.workspace.display(),
                c.cores,
                s / 60,
                s % 60
            )?;
        }
    }
    Ok(())
}
