//! The services over zenoh, in lockstep: plant, sensing, gait planner and leg control, each its
//! own task with its own zenoh session, talking only through the keys of `protocol`.
//!
//! The plant owns sim time. Each tick it publishes its readings and waits (bounded) for the
//! joint targets computed from them; past the bound it reuses the last targets and counts a
//! miss. Sensing answers readings with its state, the planner answers states with commands, leg
//! control answers a state and the commands computed from it with joint targets. Every receiver
//! drops stale and duplicate messages by sequence number.

use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::{anyhow, Context};
use tokio::sync::{mpsc, watch};

use hwlv_protocol as proto;
use hwlv_sim::{Config, Plant, Terrain};

use crate::leg_control::LegControl;
use crate::metrics::{ClimbMetrics, ClimbObserver};
use crate::net::loopback_mesh;
use crate::planner::GaitPlanner;
use crate::sensing::Sensing;

/// One phase change or event of the planner, as it published it.
#[derive(Clone, Debug, PartialEq)]
pub struct PhaseRecord {
    pub t_s: f64,
    pub leg: Option<hwlv_sim::LegId>,
    pub phase: proto::Phase,
    pub event: String,
}

/// How a run ended.
#[derive(Clone, Debug)]
pub struct RunReport {
    pub ticks: u64,
    pub sim_time_s: f64,
    pub wall_time_s: f64,
    /// Ticks on which the plant reused its last targets (lockstep over zenoh only).
    pub missed_ticks: u64,
    /// Phase changes and events, as the planner published them.
    pub phases: Vec<PhaseRecord>,
    pub final_phase: proto::Phase,
    pub legs_climbed: u8,
    /// Ground-truth figures (for the report; no controller sees them).
    pub metrics: ClimbMetrics,
}

impl RunReport {
    fn new() -> RunReport {
        RunReport {
            ticks: 0,
            sim_time_s: 0.0,
            wall_time_s: 0.0,
            missed_ticks: 0,
            phases: Vec::new(),
            final_phase: proto::Phase::Idle,
            legs_climbed: 0,
            metrics: ClimbMetrics::default(),
        }
    }

    /// The planner's status of one tick: phase, events, and the ground truth it stood on.
    fn record(&mut self, st: &proto::PlannerStatus) {
        self.final_phase = st.phase;
        self.legs_climbed = st.legs_climbed;
        if let Some(e) = &st.event {
            self.phases.push(PhaseRecord {
                t_s: st.header.sim_time_ns as f64 * 1e-9,
                leg: st.lifted_leg,
                phase: st.phase,
                event: e.clone(),
            });
        }
    }

    /// Why the run did not succeed (the last failure, or where it stopped), `None` on success:
    /// every leg climbed, or on flat ground (`expect_step` false) the distance driven.
    pub fn failure(&self, expect_step: bool) -> Option<String> {
        let no_step = self
            .phases
            .iter()
            .any(|p| p.event.contains("without finding a step"));
        let success = self.final_phase == proto::Phase::Done
            && (self.legs_climbed == 4 || (!expect_step && no_step));
        if success {
            return None;
        }
        Some(
            self.phases
                .iter()
                .rev()
                .find(|p| p.phase == proto::Phase::Failed)
                .map(|p| p.event.clone())
                .unwrap_or_else(|| {
                    format!(
                        "stopped in phase {} after {:.1} s with {} legs climbed",
                        self.final_phase, self.sim_time_s, self.legs_climbed
                    )
                }),
        )
    }
}

/// Subscribes `key` on `session`, forwarding every payload into a channel.
async fn subscribe(
    session: &zenoh::Session,
    key: String,
) -> anyhow::Result<(
    zenoh::pubsub::Subscriber<()>,
    mpsc::UnboundedReceiver<Vec<u8>>,
)> {
    let (tx, rx) = mpsc::unbounded_channel();
    let sub = session
        .declare_subscriber(key.clone())
        .callback(move |sample| {
            let _ = tx.send(sample.payload().to_bytes().into_owned());
        })
        .await
        .map_err(|e| anyhow!("subscribing to {key}: {e}"))?;
    Ok((sub, rx))
}

async fn publisher(
    session: &zenoh::Session,
    key: String,
) -> anyhow::Result<zenoh::pubsub::Publisher<'static>> {
    session
        .declare_publisher(key.clone())
        .congestion_control(zenoh::qos::CongestionControl::Block)
        // Lockstep waits on every message: send at once rather than batch.
        .express(true)
        .await
        .map_err(|e| anyhow!("publishing on {key}: {e}"))
}

/// Waits (at most 10 s) until some subscriber matches `p`, so that nothing published at the start
/// is lost while declarations propagate.
async fn wait_matched(p: &zenoh::pubsub::Publisher<'_>) {
    let deadline = Instant::now() + Duration::from_secs(10);
    while Instant::now() < deadline {
        if p.matching_status().await.is_ok_and(|m| m.matching()) {
            return;
        }
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
}

async fn put(p: &zenoh::pubsub::Publisher<'_>, msg: &proto::Message) -> anyhow::Result<()> {
    p.put(proto::encode(msg))
        .await
        .map_err(|e| anyhow!("put: {e}"))
}

/// Decodes a payload of the expected kind for this robot, or `None` (refused).
fn decode_for(robot: &proto::RobotId, bytes: &[u8]) -> Option<proto::Message> {
    match proto::decode(bytes) {
        Ok(m) if &m.header().robot == robot => Some(m),
        _ => None,
    }
}

/// A service that answers each fresh message on `input` (for this robot, in sequence) with the
/// messages `handle` returns, each sent on the output at its index.
async fn spawn_responder(
    session: &zenoh::Session,
    input: String,
    outputs: Vec<String>,
    robot: proto::RobotId,
    mut stop: watch::Receiver<bool>,
    mut handle: impl FnMut(proto::Message) -> Vec<(usize, proto::Message)> + Send + 'static,
) -> anyhow::Result<tokio::task::JoinHandle<()>> {
    let (sub, mut rx) = subscribe(session, input).await?;
    let mut outs = Vec::with_capacity(outputs.len());
    for key in outputs {
        outs.push(publisher(session, key).await?);
    }
    Ok(tokio::spawn(async move {
        let _sub = sub;
        for out in &outs {
            wait_matched(out).await;
        }
        let mut filter = proto::SeqFilter::new();
        loop {
            tokio::select! {
                _ = stop.changed() => break,
                Some(bytes) = rx.recv() => {
                    let Some(m) = decode_for(&robot, &bytes) else { continue };
                    if !filter.accept(m.header()).is_accepted() { continue }
                    for (i, reply) in handle(m) {
                        let Some(out) = outs.get(i) else { continue };
                        if put(out, &reply).await.is_err() { return }
                    }
                }
            }
        }
    }))
}

/// Runs the four services over zenoh in one process until the planner finishes or `seconds` of
/// sim time pass. `max_wait` bounds the plant's wait for each tick's targets.
pub async fn run_lockstep(
    config: &Config,
    terrain: &Terrain,
    seconds: f64,
    max_wait: Duration,
) -> anyhow::Result<RunReport> {
    let robot = proto::RobotId::new(config.robot.id.clone())?;
    let key = |s: proto::Stream| s.key(&robot);
    let mut sessions = Vec::with_capacity(4);
    for c in loopback_mesh(4)? {
        sessions.push(
            zenoh::open(c)
                .await
                .map_err(|e| anyhow!("opening a zenoh session: {e}"))?,
        );
    }
    let [plant_session, sensing_session, planner_session, control_session]: [zenoh::Session; 4] =
        sessions.try_into().map_err(|_| anyhow!("four sessions"))?;
    let (stop_tx, stop_rx) = watch::channel(false);

    // Sensing: readings in, state out.
    let sensing_task = {
        let mut core = Sensing::new(config);
        spawn_responder(
            &sensing_session,
            key(proto::Stream::PlantSensors),
            vec![key(proto::Stream::SensingState)],
            robot.clone(),
            stop_rx.clone(),
            move |m| match m {
                proto::Message::SensorReadings(r) => {
                    vec![(0, proto::Message::SensingState(core.step(&r)))]
                }
                _ => Vec::new(),
            },
        )
        .await?
    };

    // Planner: states in, commands and status out.
    let planner_task = {
        let mut core = GaitPlanner::new(config)?;
        spawn_responder(
            &planner_session,
            key(proto::Stream::SensingState),
            vec![
                key(proto::Stream::LegCommands),
                key(proto::Stream::PlannerStatus),
            ],
            robot.clone(),
            stop_rx.clone(),
            move |m| match m {
                proto::Message::SensingState(s) => {
                    let (cmds, status) = core.step(&s);
                    vec![
                        (0, proto::Message::LegCommands(cmds)),
                        (1, proto::Message::PlannerStatus(status)),
                    ]
                }
                _ => Vec::new(),
            },
        )
        .await?
    };

    // Leg control: a state and the commands computed from it in, joint targets out.
    let control_task = {
        let (sub_s, mut rx_s) =
            subscribe(&control_session, key(proto::Stream::SensingState)).await?;
        let (sub_c, mut rx_c) =
            subscribe(&control_session, key(proto::Stream::LegCommands)).await?;
        let out = publisher(&control_session, key(proto::Stream::JointTargets)).await?;
        let mut core = LegControl::new(config);
        let robot = robot.clone();
        let dt = config.sim.time_step_s;
        let mut stop = stop_rx.clone();
        tokio::spawn(async move {
            let (_a, _b) = (sub_s, sub_c);
            wait_matched(&out).await;
            let (mut fs, mut fc) = (proto::SeqFilter::new(), proto::SeqFilter::new());
            let mut states: std::collections::BTreeMap<u64, proto::SensingState> =
                Default::default();
            let mut commands: std::collections::BTreeMap<u64, proto::LegCommands> =
                Default::default();
            loop {
                tokio::select! {
                    _ = stop.changed() => break,
                    Some(bytes) = rx_s.recv() => {
                        if let Some(proto::Message::SensingState(s)) = decode_for(&robot, &bytes) {
                            if fs.accept(&s.header).is_accepted() { states.insert(s.header.seq, s); }
                        }
                    }
                    Some(bytes) = rx_c.recv() => {
                        if let Some(proto::Message::LegCommands(c)) = decode_for(&robot, &bytes) {
                            if fc.accept(&c.header).is_accepted() { commands.insert(c.source_seq, c); }
                        }
                    }
                }
                // Answer every state whose commands have arrived, oldest first.
                while let Some((&seq, _)) = commands.iter().next() {
                    let Some(state) = states.remove(&seq) else {
                        break;
                    };
                    let Some(cmds) = commands.remove(&seq) else {
                        break;
                    };
                    let targets = core.step(&state, &cmds, dt);
                    if put(&out, &proto::Message::JointTargets(targets))
                        .await
                        .is_err()
                    {
                        return;
                    }
                    states.retain(|s, _| *s > seq);
                }
            }
        })
    };

    // Plant: the clock.
    let (sub_t, mut rx_t) = subscribe(&plant_session, key(proto::Stream::JointTargets)).await?;
    let (sub_st, mut rx_st) = subscribe(&plant_session, key(proto::Stream::PlannerStatus)).await?;
    let sensors_out = publisher(&plant_session, key(proto::Stream::PlantSensors)).await?;
    let truth_out = publisher(&plant_session, key(proto::Stream::PlantTruth)).await?;
    let mut plant = Plant::new(config, terrain)?;
    let mut filter = proto::SeqFilter::new();
    let mut report = RunReport::new();
    let mut observer = ClimbObserver::new(plant.model().total_weight_n());
    let mut lifted = None;
    let mut readings = plant.sensors();
    // Start-up: until the chain answers the first reading (subscriptions propagate), republish it.
    let started = Arc::new(Instant::now());
    let first = loop {
        put(
            &sensors_out,
            &proto::Message::SensorReadings(readings.clone()),
        )
        .await?;
        match tokio::time::timeout(Duration::from_millis(50), rx_t.recv()).await {
            Ok(Some(bytes)) => {
                if let Some(proto::Message::JointTargets(t)) = decode_for(&robot, &bytes) {
                    if t.header.sim_time_ns == readings.header.sim_time_ns {
                        break t;
                    }
                }
            }
            Ok(None) => return Err(anyhow!("the joint-target subscription closed")),
            Err(_) if started.elapsed() > Duration::from_secs(10) => {
                return Err(anyhow!(
                    "no service answered the plant's first reading within 10 s"
                ))
            }
            Err(_) => {}
        }
    };
    filter.accept(&first.header);
    let mut last = first.legs;
    let wall = Instant::now();
    let steps = (seconds / config.sim.time_step_s).round() as u64;
    for _ in 0..steps {
        plant.set_targets(&last);
        plant.step();
        report.ticks += 1;
        readings = plant.sensors();
        put(
            &sensors_out,
            &proto::Message::SensorReadings(readings.clone()),
        )
        .await?;
        let truth = plant.truth();
        put(&truth_out, &proto::Message::GroundTruth(truth.clone())).await?;
        // Wait for this tick's targets.
        let deadline = tokio::time::Instant::now() + max_wait;
        loop {
            match tokio::time::timeout_at(deadline, rx_t.recv()).await {
                Ok(Some(bytes)) => {
                    let Some(proto::Message::JointTargets(t)) = decode_for(&robot, &bytes) else {
                        continue;
                    };
                    if !filter.accept(&t.header).is_accepted() {
                        continue;
                    }
                    if t.header.sim_time_ns == readings.header.sim_time_ns {
                        last = t.legs;
                        break;
                    }
                }
                Ok(None) => return Err(anyhow!("the joint-target subscription closed")),
                Err(_) => {
                    report.missed_ticks += 1;
                    break;
                }
            }
        }
        // Planner status: phases, and the end of the run.
        while let Ok(bytes) = rx_st.try_recv() {
            if let Some(proto::Message::PlannerStatus(st)) = decode_for(&robot, &bytes) {
                report.record(&st);
                lifted = st.lifted_leg;
            }
        }
        observer.observe(report.final_phase, lifted, &truth);
        if matches!(
            report.final_phase,
            proto::Phase::Done | proto::Phase::Failed
        ) {
            break;
        }
    }
    report.wall_time_s = wall.elapsed().as_secs_f64();
    report.sim_time_s = plant.sim_time_ns() as f64 * 1e-9;
    report.metrics = observer.metrics();
    let _ = stop_tx.send(true);
    for t in [sensing_task, planner_task, control_task] {
        let _ = tokio::time::timeout(Duration::from_secs(2), t).await;
    }
    drop((sub_t, sub_st));
    for s in [
        plant_session,
        sensing_session,
        planner_session,
        control_session,
    ] {
        s.close()
            .await
            .map_err(|e| anyhow!("closing a session: {e}"))
            .context("shutdown")?;
    }
    Ok(report)
}

/// A direct run: the report, and the plant and planner as they ended (for tests).
pub struct DirectRun {
    pub report: RunReport,
    pub plant: Plant,
    pub planner: GaitPlanner,
}

/// The same cores in one direct loop, no transport: the baseline of the distributed run. Runs
/// until the planner finishes or `seconds` of sim time pass, then `linger_s` more (what the
/// robot holds after the end must hold).
pub fn run_direct(
    config: &Config,
    terrain: &Terrain,
    seconds: f64,
    linger_s: f64,
) -> anyhow::Result<DirectRun> {
    let mut plant = Plant::new(config, terrain)?;
    let mut sensing = Sensing::new(config);
    let mut planner = GaitPlanner::new(config)?;
    let mut control = LegControl::new(config);
    let mut observer = ClimbObserver::new(plant.model().total_weight_n());
    let mut report = RunReport::new();
    let dt = config.sim.time_step_s;
    let steps = (seconds / dt).round() as u64;
    let mut linger = (linger_s / dt).round() as u64;
    let wall = Instant::now();
    for _ in 0..steps {
        let s = sensing.step(&plant.sensors());
        let (cmds, status) = planner.step(&s);
        report.record(&status);
        let t = control.step(&s, &cmds, dt);
        plant.set_targets(&t.legs);
        plant.step();
        report.ticks += 1;
        observer.observe(status.phase, status.lifted_leg, &plant.truth());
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
