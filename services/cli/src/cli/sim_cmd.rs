//! `hwlv sim --seconds S [--wheel-speed RAD_S] [--json]`: the plant alone.
//!
//! The servos hold the nominal posture. Without `--wheel-speed` the wheels roll free for the
//! first 0.4 s (the contacts settle without locked-in friction) and then brake; with it they
//! are driven at that rate. Reports the figures of the plant's validations 1 and 4.

use std::io::Write;
use std::time::Instant;

use clap::Args;
use serde_json::json;

use hwlv_model::{Config, LegId, SpringDeflection};
use hwlv_protocol as proto;
use hwlv_sim::{Plant, Terrain};

use super::{bad_input, load_config, Cli, CliError};

#[derive(Debug, Args)]
pub struct SimArgs {
    /// Simulated time, s.
    #[arg(long, default_value_t = 5.0)]
    pub seconds: f64,
    /// Drive every wheel at this rate (rad/s, positive rolls forward); default: stand braked.
    #[arg(long, value_name = "RAD_S")]
    pub wheel_speed: Option<f64>,
    /// Use the configured terrain (steps) instead of flat ground.
    #[arg(long)]
    pub terrain: bool,
    /// Print one JSON object instead of the report.
    #[arg(long)]
    pub json: bool,
}

/// What a headless run measured.
#[derive(Clone, Debug)]
pub struct SimReport {
    pub sim_time_s: f64,
    pub wall_time_s: f64,
    pub steps: u64,
    pub ground_normal_sum_n: f64,
    pub weight_n: f64,
    pub sensor_normal_n: [f64; 4],
    /// Mean chassis speed along x over the second half of the run.
    pub chassis_speed_mps: f64,
    pub terrain_contacts: u32,
}

impl SimReport {
    pub fn step_us(&self) -> f64 {
        self.wall_time_s / self.steps.max(1) as f64 * 1e6
    }

    pub fn real_time_factor(&self) -> f64 {
        self.sim_time_s / self.wall_time_s
    }
}

/// Runs the plant alone for `seconds`.
pub fn run_plant(
    config: &Config,
    terrain: &Terrain,
    seconds: f64,
    wheel_speed: Option<f64>,
) -> Result<SimReport, CliError> {
    let mut plant = Plant::new(config, terrain)?;
    let model = plant.model().clone();
    let q = model.nominal_angles();
    let hold = |wheel: proto::WheelCommand| -> [proto::LegJointTarget; 4] {
        std::array::from_fn(|i| proto::LegJointTarget {
            position_rad: [q[i][0], q[i][1], q[i][2]],
            velocity_rad_s: [0.0; 3],
            wheel: wheel.clone(),
        })
    };
    let steps = (seconds / config.sim.time_step_s).round() as u64;
    let settle = (0.4 / config.sim.time_step_s).round() as u64;
    let (free, brake) = (
        hold(proto::WheelCommand::Free),
        hold(proto::WheelCommand::Brake),
    );
    let drive = wheel_speed.map(|w| hold(proto::WheelCommand::Velocity { rad_s: w }));
    let mut x_half = None;
    let start = Instant::now();
    for k in 0..steps {
        let t = match &drive {
            Some(d) => d,
            None if k < settle => &free,
            None => &brake,
        };
        plant.set_targets(t);
        plant.step();
        if k == steps / 2 {
            x_half = Some((
                plant.chassis_pose().translation.vector.x,
                plant.sim_time_ns(),
            ));
        }
    }
    let wall_time_s = start.elapsed().as_secs_f64();
    let truth = plant.truth();
    let readings = plant.sensors();
    let ground_normal_sum_n = truth
        .legs
        .iter()
        .filter_map(|l| l.contact.as_ref())
        .map(|c| c.force_n[2])
        .sum();
    let sensor_normal_n = LegId::ALL.map(|leg| {
        let l = &readings.legs[leg.index()];
        let d = SpringDeflection {
            extension_m: l.spring_extension_m,
            torsion_rad: l.spring_torsion_rad,
        };
        model
            .sensor
            .force_in_world(
                model.leg(leg),
                &l.joint_angles_rad.into(),
                readings.imu.roll_rad,
                readings.imu.pitch_rad,
                &d,
            )
            .z
    });
    let chassis_speed_mps = match x_half {
        Some((x, t_ns)) => {
            let dt = (plant.sim_time_ns() - t_ns) as f64 * 1e-9;
            if dt > 0.0 {
                (plant.chassis_pose().translation.vector.x - x) / dt
            } else {
                0.0
            }
        }
        None => 0.0,
    };
    Ok(SimReport {
        sim_time_s: plant.sim_time_ns() as f64 * 1e-9,
        wall_time_s,
        steps,
        ground_normal_sum_n,
        weight_n: model.total_weight_n(),
        sensor_normal_n,
        chassis_speed_mps,
        terrain_contacts: truth.terrain_contacts,
    })
}

pub fn run(cli: &Cli, args: &SimArgs, out: &mut dyn Write) -> Result<(), CliError> {
    if !(args.seconds.is_finite() && args.seconds > 0.0 && args.seconds <= 3600.0) {
        return Err(bad_input(anyhow::anyhow!(
            "--seconds must be in (0, 3600], got {}",
            args.seconds
        )));
    }
    if let Some(w) = args.wheel_speed {
        if !w.is_finite() {
            return Err(bad_input(anyhow::anyhow!(
                "--wheel-speed must be a finite number, got {w}"
            )));
        }
    }
    let config = load_config(cli)?;
    let terrain = if args.terrain {
        Terrain::from_config(&config.terrain)
    } else {
        Terrain::flat(config.terrain.ground_size_m)
    };
    let r = run_plant(&config, &terrain, args.seconds, args.wheel_speed)?;
    let legs = LegId::ALL.map(|l| l.to_string());
    if args.json {
        let mut sensor = serde_json::Map::new();
        for (name, f) in legs.iter().zip(r.sensor_normal_n) {
            sensor.insert(name.clone(), json!(f));
        }
        let v = json!({
            "sim_time_s": r.sim_time_s,
            "wall_time_s": r.wall_time_s,
            "real_time_factor": r.real_time_factor(),
            "ground_normal_sum_n": r.ground_normal_sum_n,
            "weight_n": r.weight_n,
            "sensor_normal_n": sensor,
            "chassis_speed_mps": r.chassis_speed_mps,
            "expected_speed_mps": args.wheel_speed.map(|w| w * config.wheel.radius_m),
            "step_us": r.step_us(),
            "terrain_contacts": r.terrain_contacts,
        });
        writeln!(out, "{v}")?;
    } else {
        writeln!(
            out,
            "Simulated {:.2} s in {:.2} s wall: {:.1}× real time, {:.1} µs per {} ms step ({} solver substeps).",
            r.sim_time_s,
            r.wall_time_s,
            r.real_time_factor(),
            r.step_us(),
            config.sim.time_step_s * 1e3,
            config.sim.solver_substeps
        )?;
        writeln!(
            out,
            "Ground normal forces sum to {:.2} N (robot weight {:.2} N, {:+.2}%).",
            r.ground_normal_sum_n,
            r.weight_n,
            100.0 * (r.ground_normal_sum_n / r.weight_n - 1.0)
        )?;
        let list: Vec<String> = legs
            .iter()
            .zip(r.sensor_normal_n)
            .map(|(n, f)| format!("{n} {f:.2} N"))
            .collect();
        writeln!(
            out,
            "Sensed normal forces (eq. 6): {} (paper: 68.6/4 = 17.15 N).",
            list.join(", ")
        )?;
        if let Some(w) = args.wheel_speed {
            let expected = w * config.wheel.radius_m;
            writeln!(
                out,
                "Chassis speed {:.4} m/s over the second half (ω·r_w = {:.4} m/s, {:+.2}%).",
                r.chassis_speed_mps,
                expected,
                100.0 * (r.chassis_speed_mps / expected - 1.0)
            )?;
        }
        if r.terrain_contacts > 0 {
            writeln!(
                out,
                "Warning: {} robot bodies other than wheels touch the terrain.",
                r.terrain_contacts
            )?;
        }
    }
    Ok(())
}
