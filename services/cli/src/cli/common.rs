//! What the commands that run a climb share: the scenario (terrain, duration, clock, faults), its
//! checks, and the tokio runtime of the commands that talk over zenoh.

use std::time::Duration;

use clap::Args;

use hwlv_model::Config;
use hwlv_protocol as proto;
use hwlv_shells::clock::Clock;
use hwlv_shells::faults::Faults;
use hwlv_shells::wire::FaultLayer;
use hwlv_sim::Terrain;

use crate::error::{bad_input, CliError};

/// The run the plant makes: the terrain, how long, and its clock.
#[derive(Clone, Debug, Args)]
pub struct Scenario {
    /// Height of the step, m (0: flat ground). Default: the configured terrain's first step.
    #[arg(long, value_name = "M", allow_negative_numbers = true)]
    pub step_height: Option<f64>,
    /// Distance from the front wheels to the step face at the start, m.
    #[arg(
        long,
        value_name = "M",
        default_value_t = 0.3,
        allow_negative_numbers = true
    )]
    pub step_distance: f64,
    /// Most sim time to run, s.
    #[arg(long, default_value_t = 200.0, allow_negative_numbers = true)]
    pub seconds: f64,
    /// Bound on the plant's wait for each tick's joint targets, ms.
    #[arg(long, default_value_t = 500)]
    pub max_wait_ms: u64,
    /// In lockstep, how long the plant waits for an answer before it sends a barrier round the
    /// loop (a lost answer is then known lost in one round trip), ms.
    #[arg(
        long,
        value_name = "MS",
        default_value_t = 2.0,
        allow_negative_numbers = true
    )]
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
    /// The plant's physics where they differ from the model the controllers use: a TOML file
    /// of the keys that differ (masses, friction, servo and spring constants, sensor noise, the
    /// terrain), e.g. `[servo] hip_kp_nm_per_rad = 160.0`. No controller reads it; a key the
    /// controllers must agree on (geometry, robot id, their own keys) is refused.
    #[arg(long, value_name = "FILE")]
    pub plant_config: Option<std::path::PathBuf>,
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

    /// The plant's configuration: the controllers' `config` with `--plant-config` laid over it.
    pub fn plant(&self, config: &Config) -> Result<Config, CliError> {
        match &self.plant_config {
            Some(p) => config.plant_overlay_file(p).map_err(bad_input),
            None => Ok(config.clone()),
        }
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
pub fn check_run(step_distance: f64, seconds: f64) -> Result<(), CliError> {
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

/// A service named on the command line or in a launch file, spelled as in the keys
/// (`leg_control`); `leg-control` is taken too, with a note on standard error.
pub fn service_arg(name: &str) -> Result<proto::Service, String> {
    if let Ok(s) = name.parse::<proto::Service>() {
        return Ok(s);
    }
    match name.replace('-', "_").parse::<proto::Service>() {
        Ok(s) => {
            eprintln!(
                "note: the service {name:?} is spelled {:?}, as in the keys; taking it as that",
                s.as_str()
            );
            Ok(s)
        }
        Err(_) => {
            let names: Vec<&str> = proto::Service::ALL.iter().map(|s| s.as_str()).collect();
            Err(format!(
                "unknown service {name:?}: one of {}",
                names.join(", ")
            ))
        }
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn a_service_is_named_as_in_the_keys_and_leg_control_either_way() {
        assert_eq!(service_arg("leg_control"), Ok(proto::Service::LegControl));
        assert_eq!(service_arg("leg-control"), Ok(proto::Service::LegControl));
        assert_eq!(service_arg("planner"), Ok(proto::Service::Planner));
        let e = service_arg("planer").unwrap_err();
        assert!(e.contains("\"planer\"") && e.contains("leg_control"), "{e}");
    }
}
