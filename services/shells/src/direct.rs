//! The same cores in one direct loop, without transport: the baseline of the distributed run.
//! Leg control answers one planner step behind and the plant applies the targets of the tick
//! before ([`TargetDelay`]), as over zenoh, so both runs make the same climb.

use std::time::Instant;

use hwlv_model::Config;
use hwlv_protocol as proto;
use hwlv_sim::{Plant, Terrain};

use crate::report::RunReport;
use hwlv_cores::leg_control::{CommandPairing, LegControl};
use hwlv_cores::metrics::ClimbObserver;
use hwlv_cores::planner::{guard, GaitPlanner};
use hwlv_cores::sensing::Sensing;

/// The plant's actuation latency in lockstep: each step applies the joint targets computed
/// from the reading of the tick before (the first step, the answer to its own reading), as a
/// servo loop applies at sample k + 1 what it computed from sample k. Over zenoh the answer then
/// travels through sensing and leg control while the plant steps, instead of after it; the
/// direct loop applies the same latency, so that both make the same run.
#[derive(Clone, Debug, Default)]
pub struct TargetDelay {
    previous: Option<[proto::LegJointTarget; 4]>,
}

impl TargetDelay {
    /// The targets to apply this step, given the ones just computed.
    pub fn push(&mut self, fresh: [proto::LegJointTarget; 4]) -> [proto::LegJointTarget; 4] {
        let out = self.previous.take().unwrap_or_else(|| fresh.clone());
        self.previous = Some(fresh);
        out
    }
}

/// A direct run: the report, and the plant and planner as they ended (for tests).
pub struct DirectRun {
    pub report: RunReport,
    pub plant: Plant,
    pub planner: GaitPlanner,
}

/// The same cores in one direct loop, no transport: the baseline of the distributed run. Runs
/// until the planner finishes or `seconds` of sim time pass, then `linger_s` more (what the
/// robot holds after the end must hold). The controllers run on `config`, the plant on `plant`
/// (the same, or its physics changed: [`Config::plant_overlay`]).
pub fn run_direct(
    config: &Config,
    plant: &Config,
    terrain: &Terrain,
    seconds: f64,
    linger_s: f64,
) -> anyhow::Result<DirectRun> {
    run_direct_observed(config, plant, terrain, seconds, linger_s, |_| {})
}

/// Every message of one tick of the direct loop, as the services would publish them.
pub struct TickMessages<'a> {
    pub readings: &'a proto::SensorReadings,
    pub sensing: &'a proto::SensingState,
    pub commands: &'a proto::LegCommands,
    pub status: &'a proto::PlannerStatus,
    pub targets: &'a proto::JointTargets,
    /// After the step.
    pub truth: &'a proto::GroundTruth,
}

impl TickMessages<'_> {
    /// The tick's messages in the order the loop makes them, each with its stream.
    pub fn to_messages(&self) -> [(proto::Stream, proto::Message); 6] {
        use proto::{Message as M, Stream as S};
        [
            (S::PlantSensors, M::SensorReadings(self.readings.clone())),
            (S::SensingState, M::SensingState(self.sensing.clone())),
            (S::LegCommands, M::LegCommands(self.commands.clone())),
            (S::PlannerStatus, M::PlannerStatus(self.status.clone())),
            (S::JointTargets, M::JointTargets(self.targets.clone())),
            (S::PlantTruth, M::GroundTruth(self.truth.clone())),
        ]
    }
}

/// [`run_direct`], handing every tick's messages to `observe` (for recordings of the cores
/// without transport, in tests and benchmarks).
pub fn run_direct_observed(
    config: &Config,
    plant_config: &Config,
    terrain: &Terrain,
    seconds: f64,
    linger_s: f64,
    mut observe: impl FnMut(&TickMessages<'_>),
) -> anyhow::Result<DirectRun> {
    let mut plant = Plant::new(plant_config, terrain)?;
    let mut sensing = Sensing::new(config);
    let mut planner = GaitPlanner::new(config)?;
    let mut control = LegControl::new(config);
    let mut observer =
        ClimbObserver::new(plant.model().total_weight_n(), config.planner.max_tilt_deg);
    let mut report = RunReport::new();
    let model = hwlv_model::RobotModel::from_config(config);
    let dt = config.sim.time_step_s;
    let steps = (seconds / dt).round() as u64;
    let mut linger = (linger_s / dt).round() as u64;
    let wall = Instant::now();
    // Leg control answers each state with the commands of the state before, and the plant
    // applies the targets of the tick before, as over zenoh.
    let mut pairing = CommandPairing::with_stale(config.control.command_stale_s);
    let mut delay = TargetDelay::default();
    for _ in 0..steps {
        let readings = plant.sensors();
        let s = sensing.step(&readings);
        let (cmds, status) = planner.step(&s);
        report.record(&status);
        let seq = s.header.seq;
        pairing.push_state(s);
        pairing.push_commands(cmds.clone());
        let Some((s, c)) = pairing.answerable() else {
            anyhow::bail!("leg control had no commands for state {seq}");
        };
        let t = control.step(&s, &c, dt);
        plant.set_targets(&delay.push(t.legs.clone()));
        plant.step();
        report.ticks += 1;
        let truth = plant.truth();
        observer.observe(status.phase, status.lifted_leg, &truth);
        let est = guard::estimate(
            &model,
            &s,
            status.lifted_leg,
            config.detection.contact_force_n,
        );
        observer.compare_estimate(&est, &truth);
        observe(&TickMessages {
            readings: &readings,
            sensing: &s,
            commands: &cmds,
            status: &status,
            targets: &t,
            truth: &truth,
        });
        if planner.finished() {
            if linger == 0 {
                break;
            }
            linger -= 1;
        }
    }
    report.wall_time_s = wall.elapsed().as_secs_f64();
    report.sim_time_s = plant.sim_time_ns() as f64 * 1e-9;
    report.metrics = observer.metrics();
    Ok(DirectRun {
        report,
        plant,
        planner,
    })
}
