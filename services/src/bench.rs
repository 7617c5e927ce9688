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

use hwlv_protocol as proto;
use hwlv_sim::{BoundsMode, Config, LegId, RobotModel};

use crate::cli::CliError;
use crate::planner::{max_push, optimise, plan_support, RedistributionProblem};

#[derive(Debug, Args)]
pub struct BenchArgs {
    /// The MuJoCo anchor script to run beside the plant (skipped with a note if it or the
    /// `mujoco` Python package is missing).
    #[arg(
        long,
        value_name = "FILE",
        default_value = "../shared/anchors/mujoco/bench.py"
    )]
    pub mujoco: std::path::PathBuf,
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

/// The median and tails of a set of samples (nearest rank).
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Percentiles {
    pub samples: usize,
    pub p50: f64,
    pub p99: f64,
    pub p999: f64,
    pub max: f64,
    pub mean: f64,
}

impl Percentiles {
    /// `None` for no samples.
    pub fn of(samples: &[f64]) -> Option<Percentiles> {
        let mut v = samples.to_vec();
        v.sort_by(f64::total_cmp);
        let n = v.len();
        let max = *v.last()?;
        let q = |p: f64| v[((n as f64 - 1.0) * p).round() as usize];
        Some(Percentiles {
            samples: n,
            p50: q(0.5),
            p99: q(0.99),
            p999: q(0.999),
            max,
            mean: v.iter().sum::<f64>() / n as f64,
        })
    }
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

/// The plant's step, standing braked and pressing a 0.16 m step face with the wheels at
/// 2 rad/s: the two scenes of the MuJoCo anchor (`../shared/anchors/mujoco/bench.py`).
pub fn plant_cases(config: &Config, steps: usize) -> Result<Vec<CaseResult>, CliError> {
    use hwlv_sim::{Plant, Terrain};
    let mut out = Vec::new();
    let dt_us = config.sim.time_step_s * 1e6;
    for (name, step_face) in [("standing", None), ("pressing a 0.16 m step", Some(0.5))] {
        let terrain = match step_face {
            Some(x) => Terrain::with_step(config.terrain.ground_size_m, x, 0.16, 1.0),
            None => Terrain::flat(config.terrain.ground_size_m),
        };
        let mut plant = Plant::new(config, &terrain)?;
        let q = plant.model().nominal_angles();
        let wheel = match step_face {
            Some(_) => proto::WheelCommand::Velocity { rad_s: 2.0 },
            None => proto::WheelCommand::Brake,
        };
        let targets: [proto::LegJointTarget; 4] = std::array::from_fn(|i| proto::LegJointTarget {
            position_rad: [q[i][0], q[i][1], q[i][2]],
            velocity_rad_s: [0.0; 3],
            wheel: wheel.clone(),
        });
        // Settle (and reach the face) before timing, as the anchor does.
        let warm = (5.0 / config.sim.time_step_s) as usize;
        for _ in 0..warm {
            plant.set_targets(&targets);
            plant.step();
        }
        let us = time_each(steps, || {
            plant.set_targets(&targets);
            plant.step();
        });
        let mut r = CaseResult::from_samples(
            &format!("plant step, {name} ({:.0} µs of sim time)", dt_us),
            us,
            None,
        );
        r.real_time_factor = Some(dt_us / r.p50_us);
        out.push(r);
    }
    Ok(out)
}

/// Runs the MuJoCo anchor script; `Err` with the reason when it cannot run.
pub fn mujoco_anchor(script: &std::path::Path) -> Result<serde_json::Value, String> {
    if !script.exists() {
        return Err(format!("{} not found", script.display()));
    }
    let out = std::process::Command::new("python3")
        .arg(script)
        .args(["--json", "--steps", "20000"])
        .output()
        .map_err(|e| format!("cannot run python3: {e}"))?;
    if !out.status.success() {
        let err = String::from_utf8_lossy(&out.stderr);
        let last = err.lines().last().unwrap_or("").to_string();
        return Err(format!(
            "the anchor failed ({last}); `pip install mujoco` provides it"
        ));
    }
    serde_json::from_slice(&out.stdout).map_err(|e| format!("unreadable anchor output: {e}"))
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
    use crate::distributed::run_direct_observed;
    use crate::logger::{open_recorder, Logger};
    let terrain = hwlv_sim::Terrain::step_ahead(config, 0.12, 0.3);
    let robot = proto::RobotId::new(config.robot.id.clone())?;
    // The messages of the first `ticks + 50` ticks of the default climb, encoded.
    let mut payloads: Vec<Vec<(String, Vec<u8>)>> = Vec::with_capacity(ticks + 50);
    let seconds = (ticks + 50) as f64 * config.sim.time_step_s;
    run_direct_observed(config, &terrain, seconds, 0.0, |tick| {
        payloads.push(
            tick.to_messages()
                .iter()
                .map(|(stream, msg)| (stream.key(&robot), proto::encode(msg)))
                .collect(),
        );
    })?;
    let path = std::env::temp_dir().join(format!("hwlv-bench-logger-{}.rrd", std::process::id()));
    let sink = hwlv_viewer::Sink::File(path.clone());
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
    let counts = logger.finish()?;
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
        return Err(crate::cli::bad_input(anyhow::anyhow!(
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
            return Err(crate::cli::bad_input(anyhow::anyhow!(
                "{flag} must be in [0, 600], got {v}"
            )));
        }
    }
    if args.robots.is_empty() || args.robots.iter().any(|n| !(1..=64).contains(n)) {
        return Err(crate::cli::bad_input(anyhow::anyhow!(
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
    let anchor = mujoco_anchor(&args.mujoco);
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

/// The control latency in realtime (issue 7, item 3), three ways in one run, µs:
/// - the services over zenoh in one process, realtime, `seconds` of driving toward a step: from
///   the plant publishing a reading to it receiving the joint targets that reading caused;
/// - zenoh alone: the same three hops (plant → sensing → leg control → plant) as a relay ring of
///   three sessions on the same loopback mesh, with payloads of the loop's own sizes, at the
///   control rate: the transport's limit;
/// - the services' compute on that path (sensing's step and leg control's step), per tick.
pub fn latency_cases(config: &Config, seconds: f64) -> Result<Vec<CaseResult>, CliError> {
    use crate::distributed::{run_in_process, Clock, InProcess, Interrupt};
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()?;
    let terrain = hwlv_sim::Terrain::step_ahead(config, 0.12, 0.3);
    let (report, _) = rt.block_on(run_in_process(
        config,
        &terrain,
        InProcess::new(seconds, Clock::Realtime),
        None,
        &Interrupt::new(),
        &None,
    ))?;
    let us: Vec<f64> = report.control_latency_s.iter().map(|s| s * 1e6).collect();
    let mut out = vec![CaseResult::from_samples(
        "control latency, realtime services (reading → its targets)",
        us,
        Some(1000.0),
    )];
    let sizes = loop_payload_sizes(config)?;
    let trips = (seconds / config.sim.time_step_s).round() as usize;
    let rtt = rt.block_on(relay_ring(sizes, trips, config.sim.time_step_s))?;
    out.push(CaseResult::from_samples(
        &format!(
            "zenoh alone: 3-hop relay ring, {}/{}/{} B, control rate",
            sizes[0], sizes[1], sizes[2]
        ),
        rtt,
        None,
    ));
    out.push(loop_compute_case(config, 3000)?);
    Ok(out)
}

/// The latency targets of issue 7 against the cases of [`latency_cases`]: p99 at most 1.5 ×
/// zenoh's own (the relay ring) plus the services' compute, and below 1 ms.
fn latency_verdict(cases: &[CaseResult]) -> serde_json::Value {
    let [loop_, ring, compute] = cases else {
        return serde_json::Value::Null;
    };
    let bound = 1.5 * ring.p99_us + compute.p99_us;
    let within = loop_.p99_us <= bound;
    let below_1ms = loop_.p99_us < 1000.0;
    let summary = format!(
        "control latency p99 {:.0} µs against 1.5 × zenoh's {:.0} µs + compute {:.0} µs = {:.0} µs: \
         {}; below 1 ms: {}; p50 {:.0} µs = {:.2} × zenoh's p50",
        loop_.p99_us,
        ring.p99_us,
        compute.p99_us,
        bound,
        if within { "met" } else { "NOT met" },
        if below_1ms { "yes" } else { "NO" },
        loop_.p50_us,
        loop_.p50_us / ring.p50_us
    );
    serde_json::json!({
        "bound_us": bound,
        "within_bound": within,
        "below_1ms": below_1ms,
        "summary": summary,
    })
}

/// The encoded sizes of a reading, a sensing state and joint targets of the default climb.
fn loop_payload_sizes(config: &Config) -> Result<[usize; 3], CliError> {
    use crate::distributed::run_direct_observed;
    let terrain = hwlv_sim::Terrain::step_ahead(config, 0.12, 0.3);
    let mut sizes = [0; 3];
    run_direct_observed(config, &terrain, 0.01, 0.0, |m| {
        sizes = [
            proto::encode(&proto::Message::SensorReadings(m.readings.clone())).len(),
            proto::encode(&proto::Message::SensingState(m.sensing.clone())).len(),
            proto::encode(&proto::Message::JointTargets(m.targets.clone())).len(),
        ];
    })?;
    Ok(sizes)
}

/// Round trips of a three-hop relay ring over zenoh on the loopback mesh (three sessions, each
/// forwarding on receipt, express, as the services publish), one every `period_s`, µs.
async fn relay_ring(sizes: [usize; 3], trips: usize, period_s: f64) -> anyhow::Result<Vec<f64>> {
    use zenoh::qos::CongestionControl;
    let sessions = crate::net::open_loopback_mesh(3, Default::default()).await?;
    let key = |i: usize| format!("hwlv/bench/ring/{i}");
    let declare = |s: &zenoh::Session, k: String| {
        let s = s.clone();
        async move {
            s.declare_publisher(k)
                .congestion_control(CongestionControl::Block)
                .express(true)
                .await
                .map_err(|e| anyhow::anyhow!("declaring a ring publisher: {e}"))
        }
    };
    // Hops 2 and 3 forward the trip's number (the first 8 bytes) in a payload of their size.
    let mut keep = Vec::new();
    for hop in 1..3 {
        let out = declare(&sessions[hop], key(hop + 1)).await?;
        let size = sizes[hop];
        let sub = sessions[hop]
            .declare_subscriber(key(hop))
            .callback(move |sample| {
                let mut p = sample.payload().to_bytes().into_owned();
                p.resize(size, 0);
                let _ = futures_put(&out, p);
            })
            .await
            .map_err(|e| anyhow::anyhow!("declaring a ring subscriber: {e}"))?;
        keep.push(sub);
    }
    let (tx, mut rx) = tokio::sync::mpsc::unbounded_channel::<(Instant, u64)>();
    let back = sessions[0]
        .declare_subscriber(key(3))
        .callback(move |sample| {
            let p = sample.payload().to_bytes();
            let mut n = [0u8; 8];
            n.copy_from_slice(&p[..8]);
            let _ = tx.send((Instant::now(), u64::from_le_bytes(n)));
        })
        .await
        .map_err(|e| anyhow::anyhow!("declaring the ring's return: {e}"))?;
    let first = declare(&sessions[0], key(1)).await?;
    // Until the ring is matched all the way round.
    let deadline = Instant::now() + std::time::Duration::from_secs(10);
    loop {
        let mut p = vec![0u8; sizes[0]];
        p[..8].copy_from_slice(&u64::MAX.to_le_bytes());
        first.put(p).await.map_err(|e| anyhow::anyhow!("{e}"))?;
        if tokio::time::timeout(std::time::Duration::from_millis(20), rx.recv())
            .await
            .is_ok()
        {
            break;
        }
        if Instant::now() > deadline {
            anyhow::bail!("the relay ring did not close within 10 s");
        }
    }
    while rx.try_recv().is_ok() {}
    let mut sent = vec![None; trips];
    let mut rtt = Vec::with_capacity(trips);
    let mut pace = tokio::time::interval(std::time::Duration::from_secs_f64(period_s));
    for k in 0..trips {
        pace.tick().await;
        let mut p = vec![0u8; sizes[0]];
        p[..8].copy_from_slice(&(k as u64).to_le_bytes());
        sent[k] = Some(Instant::now());
        first.put(p).await.map_err(|e| anyhow::anyhow!("{e}"))?;
        while let Ok((t, n)) = rx.try_recv() {
            if let Some(Some(s)) = sent.get(n as usize) {
                rtt.push(t.saturating_duration_since(*s).as_secs_f64() * 1e6);
            }
        }
    }
    tokio::time::sleep(std::time::Duration::from_millis(50)).await;
    while let Ok((t, n)) = rx.try_recv() {
        if let Some(Some(s)) = sent.get(n as usize) {
            rtt.push(t.saturating_duration_since(*s).as_secs_f64() * 1e6);
        }
    }
    drop((keep, back));
    for s in sessions {
        s.close().await.map_err(|e| anyhow::anyhow!("{e}"))?;
    }
    Ok(rtt)
}

/// A put from inside a subscriber's callback (zenoh's publisher resolves synchronously).
fn futures_put(p: &zenoh::pubsub::Publisher<'_>, payload: Vec<u8>) -> zenoh::Result<()> {
    use zenoh::Wait;
    p.put(payload).wait()
}

/// Sensing's step and leg control's step on one state, per tick of the default climb: the
/// compute on the loop's critical path, µs.
fn loop_compute_case(config: &Config, ticks: usize) -> Result<CaseResult, CliError> {
    use crate::leg_control::{CommandPairing, LegControl};
    use crate::planner::GaitPlanner;
    use crate::sensing::Sensing;
    let terrain = hwlv_sim::Terrain::step_ahead(config, 0.12, 0.3);
    let mut plant = hwlv_sim::Plant::new(config, &terrain)?;
    let mut sensing = Sensing::new(config);
    let mut planner = GaitPlanner::new(config)?;
    let mut control = LegControl::new(config);
    let mut pairing = CommandPairing::default();
    let dt = plant.time_step_s();
    let mut us = Vec::with_capacity(ticks);
    for _ in 0..ticks {
        let readings = plant.sensors();
        let t0 = Instant::now();
        let s = black_box(sensing.step(&readings));
        let sensing_us = t0.elapsed().as_secs_f64() * 1e6;
        let (cmds, _) = planner.step(&s);
        pairing.push_state(s);
        pairing.push_commands(cmds);
        let Some((s, c)) = pairing.answerable() else {
            continue;
        };
        let t1 = Instant::now();
        let t = black_box(control.step(&s, &c, dt));
        us.push(sensing_us + t1.elapsed().as_secs_f64() * 1e6);
        plant.set_targets(&t.legs);
        plant.step();
    }
    Ok(CaseResult::from_samples(
        "compute on the loop's path (sensing + leg control step)",
        us,
        None,
    ))
}

/// N robots on one zenoh network (issue 7, item 7): one row of [`scaling_cases`].
#[derive(Clone, Debug, Serialize)]
pub struct ScalingRow {
    pub robots: usize,
    pub clock: &'static str,
    /// Sim time each robot ran, s.
    pub sim_s: f64,
    /// The longest of the robots' runs, from a plant's first tick to its last (the start-up,
    /// when sessions match and the plant waits for a recorder, is not counted), s.
    pub wall_s: f64,
    /// `wall_s` over the sim time of all robots together.
    pub wall_per_robot_sim_s: f64,
    /// `wall_s` over N × one robot's (the first row's): at most 1.1 is linear or better.
    pub vs_linear: f64,
    /// The least real-time factor (sim time over wall time) of any robot.
    pub least_real_time_factor: f64,
    /// The largest share of a robot's ticks without fresh targets.
    pub worst_missed_share: f64,
    /// Every robot climbed or drove as its phase should: no failure.
    pub all_ok: bool,
}

/// Robots `hwlv1` … `hwlvN`, each `seconds` of sim time toward a 0.12 m step, every service a
/// client of one router (an in-process zenoh session in router mode on loopback), all at once.
async fn robots_on_one_network(
    config: &Config,
    n: usize,
    seconds: f64,
    clock: crate::distributed::Clock,
) -> anyhow::Result<Vec<crate::distributed::RunReport>> {
    use crate::distributed::{run_robot, Interrupt, RobotSessions};
    use crate::net::{free_loopback_port, session_config, Mode};
    let ep = format!("tcp/127.0.0.1:{}", free_loopback_port()?);
    let router = zenoh::open(session_config(
        Mode::Router,
        std::slice::from_ref(&ep),
        &[],
    )?)
    .await
    .map_err(|e| anyhow::anyhow!("opening the router: {e}"))?;
    let open = || async {
        zenoh::open(session_config(
            Mode::Client,
            &[],
            std::slice::from_ref(&ep),
        )?)
        .await
        .map_err(|e| anyhow::anyhow!("opening a client session: {e}"))
    };
    let mut runs = Vec::with_capacity(n);
    for k in 1..=n {
        let mut c = config.clone();
        c.robot.id = format!("hwlv{k}");
        let sessions = RobotSessions {
            plant: open().await?,
            sensing: open().await?,
            planner: open().await?,
            control: open().await?,
            logger: None,
        };
        runs.push((c, sessions));
    }
    // One robot that cannot run stops the others: the figures of the rest would not be the
    // figures of N robots.
    let stop = Interrupt::new();
    let handles: Vec<_> = runs
        .into_iter()
        .map(|(c, sessions)| {
            let stop = stop.clone();
            tokio::spawn(async move {
                let terrain = hwlv_sim::Terrain::step_ahead(&c, 0.12, 0.3);
                let run = run_robot(sessions, &c, &terrain, seconds, clock, &stop, &None).await;
                if run.is_err() {
                    stop.trigger();
                }
                run.map_err(|e| e.context(format!("robot {}", c.robot.id)))
            })
        })
        .collect();
    let mut reports = Vec::with_capacity(n);
    let mut first_error = None;
    for h in handles {
        match h.await {
            Ok(Ok((report, ..))) => reports.push(report),
            Ok(Err(e)) => {
                first_error.get_or_insert(e);
            }
            Err(e) => {
                stop.trigger();
                first_error.get_or_insert(anyhow::anyhow!("a robot's task failed: {e}"));
            }
        }
    }
    router
        .close()
        .await
        .map_err(|e| anyhow::anyhow!("closing the router: {e}"))?;
    match first_error {
        Some(e) => Err(e),
        None => Ok(reports),
    }
}

/// 1, 2, 4, 8 … robots on one zenoh network (`counts`), `lockstep_s` of sim time each in
/// lockstep, then `realtime_s` each in realtime, printing a progress line per run on stderr.
pub fn scaling_cases(
    config: &Config,
    counts: &[usize],
    lockstep_s: f64,
    realtime_s: f64,
) -> Result<Vec<ScalingRow>, CliError> {
    use crate::distributed::Clock;
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()?;
    let mut rows = Vec::new();
    for (clock, name, seconds) in [
        (
            Clock::lockstep(std::time::Duration::from_millis(500)),
            "lockstep",
            lockstep_s,
        ),
        (Clock::Realtime, "realtime", realtime_s),
    ] {
        if seconds <= 0.0 {
            continue;
        }
        let mut one = None;
        for (i, &n) in counts.iter().enumerate() {
            eprintln!(
                "bench: scaling [{}/{}] {n} robots, {name}, {seconds} s of sim time each",
                i + 1,
                counts.len()
            );
            let reports = rt.block_on(robots_on_one_network(config, n, seconds, clock))?;
            let wall = reports.iter().map(|r| r.wall_time_s).fold(0.0, f64::max);
            let one_wall = *one.get_or_insert(wall / n as f64);
            let sim: f64 = reports.iter().map(|r| r.sim_time_s).sum();
            rows.push(ScalingRow {
                robots: n,
                clock: name,
                sim_s: seconds,
                wall_s: wall,
                wall_per_robot_sim_s: wall / sim.max(1e-9),
                vs_linear: wall / (n as f64 * one_wall),
                least_real_time_factor: reports
                    .iter()
                    .map(|r| r.sim_time_s / r.wall_time_s.max(1e-9))
                    .fold(f64::INFINITY, f64::min),
                worst_missed_share: reports
                    .iter()
                    .map(|r| r.missed_ticks as f64 / r.ticks.max(1) as f64)
                    .fold(0.0, f64::max),
                all_ok: reports
                    .iter()
                    .all(|r| r.final_phase != hwlv_protocol::Phase::Failed),
            });
        }
    }
    Ok(rows)
}

/// Issue 7's scaling target on the lockstep rows (N robots ≤ 1.1 × N × one robot) and how many
/// robots the realtime rows held: every plant at wall-clock pace (least real-time factor ≥
/// 0.99) with at most 5% of its ticks without fresh targets.
pub fn scaling_verdict(rows: &[ScalingRow]) -> String {
    let lockstep: Vec<&ScalingRow> = rows.iter().filter(|r| r.clock == "lockstep").collect();
    let worst = lockstep.iter().map(|r| r.vs_linear).fold(0.0, f64::max);
    let held = rows
        .iter()
        .filter(|r| r.clock == "realtime")
        .take_while(|r| {
            r.all_ok && r.least_real_time_factor >= 0.99 && r.worst_missed_share <= 0.05
        })
        .map(|r| r.robots)
        .last();
    let mut out = Vec::new();
    if !lockstep.is_empty() {
        out.push(format!(
            "lockstep: N robots take at most {worst:.2} × N × one robot's wall time (target ≤ 1.1: {})",
            if worst <= 1.1 { "met" } else { "NOT met" }
        ));
    }
    if rows.iter().any(|r| r.clock == "realtime") {
        out.push(match held {
            Some(n) => format!(
                "realtime: this machine holds {n} robot(s) at pace with at most 5% of ticks without fresh targets"
            ),
            None => "realtime: not even one robot held pace with at most 5% of ticks without fresh targets".into(),
        });
    }
    out.join("; ")
}

/// The closed loop three ways (issue 7, item 2): one row of [`loop_cases`].
#[derive(Clone, Debug, Serialize)]
pub struct LoopRow {
    pub way: &'static str,
    pub sim_s: f64,
    /// The plant's loop, from its first tick to its last (start-up not counted), s.
    pub wall_s: f64,
    pub real_time_factor: f64,
    /// `wall_s` over the direct loop's.
    pub vs_direct: f64,
    pub missed_ticks: u64,
}

/// `seconds` of the 0.16 m climb (twice the wheel diameter; 0.3 m ahead) three ways, one after
/// the other, in lockstep: the cores called directly in one loop (the limit), the services over
/// zenoh in one process (four sessions on a loopback mesh), and each service its own process
/// (`hwlv service`, this binary, on loopback endpoints, with this configuration).
pub fn loop_cases(config: &Config, seconds: f64) -> Result<Vec<LoopRow>, CliError> {
    use crate::distributed::{run_direct, run_in_process, Clock, InProcess, Interrupt};
    let height = 0.16;
    let terrain = hwlv_sim::Terrain::step_ahead(config, height, 0.3);
    let mut rows = Vec::new();
    let mut row = |way: &'static str, sim_s: f64, wall_s: f64, missed_ticks: u64| {
        let direct = rows.first().map_or(wall_s, |r: &LoopRow| r.wall_s);
        rows.push(LoopRow {
            way,
            sim_s,
            wall_s,
            real_time_factor: sim_s / wall_s.max(1e-9),
            vs_direct: wall_s / direct.max(1e-9),
            missed_ticks,
        });
    };
    eprintln!("bench: the loop [1/3] direct, {seconds} s of sim time");
    let d = run_direct(config, &terrain, seconds, 0.0)?.report;
    row("direct loop (no transport)", d.sim_time_s, d.wall_time_s, 0);
    eprintln!("bench: the loop [2/3] services over zenoh in one process");
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()?;
    let lockstep = Clock::lockstep(std::time::Duration::from_millis(500));
    let (p, _) = rt.block_on(run_in_process(
        config,
        &terrain,
        InProcess::new(seconds, lockstep),
        None,
        &Interrupt::new(),
        &None,
    ))?;
    row(
        "four services, one process",
        p.sim_time_s,
        p.wall_time_s,
        p.missed_ticks,
    );
    eprintln!("bench: the loop [3/3] each service its own process");
    let j = services_as_processes(config, height, seconds)?;
    let num = |k: &str| j[k].as_f64().unwrap_or(f64::NAN);
    row(
        "four services, four processes",
        num("sim_time_s"),
        num("wall_time_s"),
        j["missed_ticks"].as_u64().unwrap_or(0),
    );
    Ok(rows)
}

/// Sensing, the planner and leg control as processes of this binary, then the plant, on
/// loopback endpoints (every pair linked); the plant's `--json` report. The others get SIGTERM
/// when the plant ends.
fn services_as_processes(
    config: &Config,
    height: f64,
    seconds: f64,
) -> Result<serde_json::Value, CliError> {
    use std::process::{Command, Stdio};
    let exe = std::env::current_exe()?;
    let dir = std::env::temp_dir().join(format!("hwlv-bench-loop-{}", std::process::id()));
    std::fs::create_dir_all(&dir)?;
    let config_file = dir.join("config.toml");
    std::fs::write(&config_file, config.to_toml_string())?;
    let mut ports = Vec::new();
    for _ in 0..4 {
        ports.push(format!(
            "tcp/127.0.0.1:{}",
            crate::net::free_loopback_port()?
        ));
    }
    // plant 0, sensing 1, planner 2, leg control 3: each listens on its own and connects to
    // those before it.
    let command = |name: &str, i: usize| {
        let mut c = Command::new(&exe);
        c.arg("--config")
            .arg(&config_file)
            .args(["service", name, "--listen", &ports[i]])
            .env("HWLV_SUPERVISED", "1")
            .stdin(Stdio::null())
            .stderr(Stdio::null());
        for p in &ports[..i] {
            c.args(["--connect", p]);
        }
        c
    };
    // Stopped however this ends (SIGTERM, then SIGKILL after 5 s).
    let mut others = Children(Vec::new());
    for (name, i) in [("sensing", 1), ("planner", 2), ("leg-control", 3)] {
        others
            .0
            .push(command(name, i).stdout(Stdio::null()).spawn()?);
    }
    let plant = command("plant", 0)
        .args([
            "--json",
            "--step-height",
            &height.to_string(),
            "--seconds",
            &seconds.to_string(),
        ])
        .stdout(Stdio::piped())
        .output();
    drop(others);
    std::fs::remove_dir_all(&dir).ok();
    let plant = plant?;
    serde_json::from_slice(&plant.stdout)
        .map_err(|e| anyhow::anyhow!("the plant process's report ({}): {e}", plant.status).into())
}

/// Child processes stopped when dropped: SIGTERM, then SIGKILL for any still running 5 s later.
struct Children(Vec<std::process::Child>);

impl Drop for Children {
    fn drop(&mut self) {
        for c in &self.0 {
            if let Some(pid) = i32::try_from(c.id())
                .ok()
                .and_then(rustix::process::Pid::from_raw)
            {
                let _ = rustix::process::kill_process(pid, rustix::process::Signal::TERM);
            }
        }
        let deadline = Instant::now() + std::time::Duration::from_secs(5);
        for c in &mut self.0 {
            while matches!(c.try_wait(), Ok(None)) && Instant::now() < deadline {
                std::thread::sleep(std::time::Duration::from_millis(20));
            }
            if matches!(c.try_wait(), Ok(None)) {
                let _ = c.kill();
                let _ = c.wait();
            }
        }
    }
}
