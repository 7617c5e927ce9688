//! The services over zenoh, in lockstep: plant, sensing, gait planner, leg control and logger,
//! each with its own zenoh session, talking only through the keys of `protocol`. Sensing, the
//! planner and leg control answer inside zenoh's callbacks; each also has a task that stops it.
//! The same `start_*` functions run one service in its own process (`hwlv service`).
//!
//! The plant owns sim time. Each tick it publishes its readings and waits (bounded) for the
//! joint targets computed from the readings of the tick before ([`TargetDelay`]: they travel
//! while it steps); past the bound it reuses the last targets and counts a miss. Sensing answers
//! readings with its state, the planner answers states with commands, leg control answers a
//! state, with the commands the planner computed from the state before it, with joint targets
//! (the planner works beside leg control, off the loop's critical path). Every receiver drops
//! stale and duplicate messages by sequence number.

use std::time::{Duration, Instant};

use anyhow::{anyhow, Context};
use tokio::sync::{mpsc, watch};
use zenoh::Wait;

use hwlv_protocol as proto;
use hwlv_sim::{Config, Plant, Terrain};

use crate::alive::{declare_alive, watch_alive, Alive};
use crate::checkpoint::{load_leg_control, load_planner, Checkpoint, SavedState};
use crate::faults::{FaultCount, Faults, Held};
use crate::inbox::{Inbox, InboxCounts, Received};
use crate::leg_control::{BarrierJoin, CommandPairing, LegControl, LegMotionKey, StateClock};
use crate::log_batch::{LogBatcher, LOG_BATCH_AGE};
use crate::logger::{Logger, LoggerCounts};
use crate::metrics::{ClimbMetrics, ClimbObserver};
use crate::net::{open_loopback_mesh, MeshLink};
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

/// What a service's task counted by its end.
#[derive(Clone, Debug, Default)]
pub struct ServiceCounts {
    /// What its [`Inbox`] refused and dropped.
    pub inbox: InboxCounts,
    /// Leg control: states answered with the commands of the state before, theirs lost
    /// ([`CommandPairing::held`]).
    pub held_commands: u64,
    /// Leg control: states answered by holding the posture, the planner's commands stale
    /// ([`CommandPairing::stale_holds`]).
    pub stale_holds: u64,
}

impl From<InboxCounts> for ServiceCounts {
    fn from(inbox: InboxCounts) -> ServiceCounts {
        ServiceCounts {
            inbox,
            ..Default::default()
        }
    }
}

/// The most control-latency samples a run keeps: ten minutes at 1 kHz (4.8 MB).
pub const MAX_LATENCY_SAMPLES: usize = 600_000;

/// How a run ended.
#[derive(Clone, Debug)]
pub struct RunReport {
    pub ticks: u64,
    pub sim_time_s: f64,
    pub wall_time_s: f64,
    /// Ticks on which the plant reused its last targets (lockstep over zenoh only).
    pub missed_ticks: u64,
    /// Barriers the lockstep plant sent round the loop because an answer was overdue.
    pub barriers: u64,
    /// The longest a lockstep tick waited for its joint targets, wall time, s (a link cut or a
    /// stalled service shows here: sim time stands still meanwhile).
    pub longest_wait_s: f64,
    /// Phase changes and events, as the planner published them.
    pub phases: Vec<PhaseRecord>,
    pub final_phase: proto::Phase,
    pub legs_climbed: u8,
    /// Ground-truth figures (for the report; no controller sees them).
    pub metrics: ClimbMetrics,
    /// Stopped from outside (SIGINT or SIGTERM) before its end.
    pub interrupted: bool,
    /// What each service's [`Inbox`] refused (not a frame of this version, another robot, a
    /// NaN field, the wrong message on a key) and dropped (duplicates, stale), by service name.
    pub inputs: std::collections::BTreeMap<&'static str, InboxCounts>,
    /// What the fault layer did to each stream it touched (in-process runs with `--faults`).
    pub faults: Vec<(proto::Stream, FaultCount)>,
    /// Services of the loop whose liveliness token the plant saw withdrawn, in order.
    pub outages: Vec<Outage>,
    /// Leg control's answers without their own commands (in-process runs): with the commands
    /// held from the state before, and holding the posture once they were stale.
    pub held_commands: u64,
    pub stale_holds: u64,
    /// Realtime: for each joint-target message the plant took, the wall time from publishing
    /// the reading it answers to receiving it, s (the loop plant → sensing → leg control →
    /// plant, with the services' compute); the first [`MAX_LATENCY_SAMPLES`] of the run.
    pub control_latency_s: Vec<f64>,
}

/// A service of the loop gone (its liveliness token withdrawn: the process died or its links
/// were cut), as the plant saw it, in sim time.
#[derive(Clone, Debug, PartialEq)]
pub struct Outage {
    pub service: proto::Service,
    /// When the plant saw the token withdrawn, s.
    pub lost_s: f64,
    /// When it saw the token again, s (`None`: not by the end of the run).
    pub back_s: Option<f64>,
    /// How long after `lost_s` the drives first held the robot, s: on their watchdog, or on
    /// joint targets that brake every wheel and move no joint (leg control holding).
    pub held_after_s: Option<f64>,
}

/// Whether joint targets hold the robot still: every wheel braked, no joint rate.
pub fn targets_hold(t: &[proto::LegJointTarget; 4]) -> bool {
    t.iter().all(|l| {
        l.wheel == proto::WheelCommand::Brake && l.velocity_rad_s.iter().all(|v| *v == 0.0)
    })
}

impl RunReport {
    fn new() -> RunReport {
        RunReport {
            ticks: 0,
            sim_time_s: 0.0,
            wall_time_s: 0.0,
            missed_ticks: 0,
            barriers: 0,
            longest_wait_s: 0.0,
            held_commands: 0,
            stale_holds: 0,
            control_latency_s: Vec::new(),
            phases: Vec::new(),
            final_phase: proto::Phase::Idle,
            legs_climbed: 0,
            metrics: ClimbMetrics::default(),
            interrupted: false,
            inputs: Default::default(),
            faults: Vec::new(),
            outages: Vec::new(),
        }
    }

    /// Adds what one service refused and dropped.
    pub fn add_inputs(&mut self, service: &'static str, c: &InboxCounts) {
        self.inputs.entry(service).or_default().merge(c);
    }

    /// A service's counts at its end.
    pub fn add_service(&mut self, service: &'static str, c: &ServiceCounts) {
        self.add_inputs(service, &c.inbox);
        self.held_commands += c.held_commands;
        self.stale_holds += c.stale_holds;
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
        if self.interrupted {
            return Some(format!(
                "interrupted (SIGINT or SIGTERM) after {:.1} s in phase {} with {} legs climbed",
                self.sim_time_s, self.final_phase, self.legs_climbed
            ));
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
    subscribe_with(session, key, |bytes| bytes).await
}

/// [`subscribe`], each payload with the instant it arrived (for the control latency).
async fn subscribe_stamped(
    session: &zenoh::Session,
    key: String,
) -> anyhow::Result<(
    zenoh::pubsub::Subscriber<()>,
    mpsc::UnboundedReceiver<(Instant, Vec<u8>)>,
)> {
    subscribe_with(session, key, |bytes| (Instant::now(), bytes)).await
}

async fn subscribe_with<T: Send + 'static>(
    session: &zenoh::Session,
    key: String,
    wrap: impl Fn(Vec<u8>) -> T + Send + Sync + 'static,
) -> anyhow::Result<(zenoh::pubsub::Subscriber<()>, mpsc::UnboundedReceiver<T>)> {
    let (tx, rx) = mpsc::unbounded_channel();
    let sub = session
        .declare_subscriber(key.clone())
        .callback(move |sample| {
            let _ = tx.send(wrap(sample.payload().to_bytes().into_owned()));
        })
        .await
        .map_err(|e| anyhow!("subscribing to {key}: {e}"))?;
    Ok((sub, rx))
}

/// The fault layer of a run: `None` sends every message as it is.
pub type FaultLayer = Option<std::sync::Arc<Faults>>;

/// What the fault layer did to each stream it touches (what this process sent through it).
pub fn fault_counts(faults: &FaultLayer) -> Vec<(proto::Stream, FaultCount)> {
    faults.as_ref().map_or_else(Vec::new, |f| {
        proto::Stream::ALL
            .iter()
            .filter(|s| f.touches(**s))
            .map(|s| (*s, f.count(*s)))
            .collect()
    })
}

/// A publisher of one stream, through the fault layer when there is one.
struct Outlet {
    publisher: zenoh::pubsub::Publisher<'static>,
    /// The stream's log batches ([`Stream::log_key`](proto::Stream::log_key)), to the logger.
    log: zenoh::pubsub::Publisher<'static>,
    /// The frames sent and not yet handed to the logger.
    batch: std::sync::Mutex<LogBatcher>,
    stream: proto::Stream,
    faults: FaultLayer,
    /// What the fault layer holds back (delayed, reordered) for this publisher.
    held: std::sync::Mutex<Held>,
}

async fn publisher(
    session: &zenoh::Session,
    robot: &proto::RobotId,
    stream: proto::Stream,
    faults: &FaultLayer,
) -> anyhow::Result<Outlet> {
    let key = stream.key(robot);
    // The control loop waits on every message of the loop: send at once rather than batch.
    let express = ![proto::Stream::PlantTruth, proto::Stream::PlannerStatus].contains(&stream);
    let publisher = session
        .declare_publisher(key.clone())
        .congestion_control(zenoh::qos::CongestionControl::Block)
        // Truth and status feed only the logger and the plant's report: zenoh may batch them.
        .express(express)
        .await
        .map_err(|e| anyhow!("publishing on {key}: {e}"))?;
    let log_key = stream.log_key(robot);
    let log = session
        .declare_publisher(log_key.clone())
        // Nothing the logger is sent is lost; the loop's own messages go first.
        .congestion_control(zenoh::qos::CongestionControl::Block)
        .priority(zenoh::qos::Priority::DataLow)
        .await
        .map_err(|e| anyhow!("publishing on {log_key}: {e}"))?;
    Ok(Outlet {
        publisher,
        log,
        batch: Default::default(),
        stream,
        faults: faults.clone().filter(|f| f.touches(stream)),
        held: Default::default(),
    })
}

/// Waits (at most 10 s) until some subscriber matches `p`, so that nothing published at the start
/// is lost while declarations propagate.
async fn wait_matched(p: &zenoh::pubsub::Publisher<'_>) {
    wait_matched_for(p, Duration::from_secs(10)).await;
}

/// [`wait_matched`] with a bound; `true` when matched.
async fn wait_matched_for(p: &zenoh::pubsub::Publisher<'_>, bound: Duration) -> bool {
    let deadline = Instant::now() + bound;
    while Instant::now() < deadline {
        if p.matching_status().await.is_ok_and(|m| m.matching()) {
            return true;
        }
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
    false
}

/// How long the plant waits at its start for the loop's services and their first answer.
const LOOP_START_BOUND: Duration = Duration::from_secs(30);

/// The services the plant's loop goes through, whose tokens it waits for at its start.
const LOOP_SERVICES: [proto::Service; 3] = [
    proto::Service::Sensing,
    proto::Service::Planner,
    proto::Service::LegControl,
];

/// What the plant's start-up errors suggest.
const LOOP_HINT: &str = "are sensing, planner and leg control running and connected?";

/// Waits until every service of [`LOOP_SERVICES`] has its token, up to `bound`; the error names
/// the ones still missing.
async fn wait_for_loop(mut alive: watch::Receiver<Alive>, bound: Duration) -> anyhow::Result<()> {
    let deadline = tokio::time::Instant::now() + bound;
    loop {
        let missing: Vec<proto::Service> = {
            let a = alive.borrow_and_update();
            LOOP_SERVICES.into_iter().filter(|s| !a.is_up(*s)).collect()
        };
        if missing.is_empty() {
            return Ok(());
        }
        let changed = tokio::time::timeout_at(deadline, alive.changed()).await;
        if !matches!(changed, Ok(Ok(()))) {
            let names: Vec<String> = missing.iter().map(|s| s.to_string()).collect();
            return Err(anyhow!(
                "no liveliness token of {} within {} s of the plant's start ({LOOP_HINT})",
                names.join(", "),
                bound.as_secs_f64()
            ));
        }
    }
}

/// How long the plant waits at its start for a recorder of its ground truth (the logger), so
/// that the recording has every tick; it starts without one after that.
pub const RECORDER_WAIT: Duration = Duration::from_secs(3);

/// Sends `msg` through the fault layer (a barrier passes it untouched), and gathers what was
/// sent for the logger (not a barrier: the clock's machinery), handing it over when due.
/// It is synchronous (zenoh's `put` only queues the message for its sending task), so a service
/// may answer from inside zenoh's callback.
fn put(o: &Outlet, msg: &proto::Message) -> anyhow::Result<()> {
    let bytes = proto::encode(msg);
    let barrier = matches!(msg, proto::Message::Barrier(_));
    let payloads = match &o.faults {
        Some(f) if !barrier => {
            let mut held = o.held.lock().unwrap_or_else(|e| e.into_inner());
            let h = msg.header();
            f.apply(&mut held, o.stream, h.seq, h.sim_time_ns, bytes)
        }
        _ => vec![bytes],
    };
    let mut due = Vec::new();
    if !barrier {
        let mut batch = o.batch.lock().unwrap_or_else(|e| e.into_inner());
        let (sim_time_ns, now) = (msg.header().sim_time_ns, Instant::now());
        due.extend(
            payloads
                .iter()
                .filter_map(|b| batch.push(b, sim_time_ns, now)),
        );
        due.extend(batch.take_old(now));
    }
    for b in payloads {
        o.publisher.put(b).wait().map_err(|e| anyhow!("put: {e}"))?;
    }
    for b in due {
        hand_over(o, b)?;
    }
    Ok(())
}

/// Publishes one log batch of `o`.
fn hand_over(o: &Outlet, batch: Vec<u8>) -> anyhow::Result<()> {
    o.log
        .put(batch)
        .wait()
        .map_err(|e| anyhow!("put on {}: {e}", o.log.key_expr()))
}

/// Hands the logger what `o` gathered: all of it at a stop (`all`), else only a batch that has
/// waited [`LOG_BATCH_AGE`] (a stream that stalled).
fn hand_over_batch(o: &Outlet, all: bool) -> anyhow::Result<()> {
    let batch = {
        let mut b = o.batch.lock().unwrap_or_else(|e| e.into_inner());
        if all {
            b.take()
        } else {
            b.take_old(Instant::now())
        }
    };
    match batch {
        Some(b) => hand_over(o, b),
        None => Ok(()),
    }
}

/// Every [`LOG_BATCH_AGE`]: when a service's task looks for batches its stalled streams hold.
fn log_age_check() -> tokio::time::Interval {
    let mut i = tokio::time::interval(LOG_BATCH_AGE);
    i.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    i
}

/// The state a service answers its inputs with, shared by zenoh's callbacks (which answer) and
/// the service's task (which hands stalled log batches over and stops it).
type Shared<S> = std::sync::Arc<std::sync::Mutex<S>>;

fn lock<S>(s: &std::sync::Mutex<S>) -> std::sync::MutexGuard<'_, S> {
    s.lock().unwrap_or_else(|e| e.into_inner())
}

/// Subscribes `key`, answering each payload inside zenoh's callback, on the thread that read it
/// from the link: `on` runs on the shared state and sends its answers at once. Handing each
/// payload to the service's task instead cost one more thread woken per hop, which is most of
/// what the loop spends on a busy two-core host (BENCHMARKS.md, "Answers inside zenoh's
/// callbacks"). The first error (a send that failed) is put in `failed`, and nothing is
/// answered after it; the task ends on it.
async fn subscribe_answering<S: Send + 'static>(
    session: &zenoh::Session,
    key: String,
    state: Shared<S>,
    failed: watch::Sender<Option<String>>,
    on: impl Fn(&mut S, &[u8]) -> anyhow::Result<()> + Send + Sync + 'static,
) -> anyhow::Result<zenoh::pubsub::Subscriber<()>> {
    session
        .declare_subscriber(key.clone())
        .callback(move |sample| {
            if failed.borrow().is_some() {
                return;
            }
            let bytes = sample.payload().to_bytes();
            if let Err(e) = on(&mut lock(&state), &bytes) {
                failed.send_replace(Some(format!("{e:#}")));
            }
        })
        .await
        .map_err(|e| anyhow!("subscribing to {key}: {e}"))
}

/// What a [`spawn_responder`] service answers with: its inbox, its handler and its outputs.
struct Responder<H> {
    input: proto::Stream,
    inbox: Inbox,
    outs: Vec<Outlet>,
    handle: H,
}

impl<H: FnMut(proto::Message) -> Vec<(usize, proto::Message)>> Responder<H> {
    /// Answers one payload of the input: a fresh message with what the handler returns, each on
    /// the output at its index; a barrier by passing it on, after them, on the outputs of the
    /// loop. Refused and dropped payloads are counted by the inbox.
    fn on_input(&mut self, bytes: &[u8]) -> anyhow::Result<()> {
        let replies = match self.inbox.receive(self.input, bytes) {
            Received::Fresh(m) => (self.handle)(m),
            Received::Barrier(b) => self
                .outs
                .iter()
                .enumerate()
                .filter(|(_, o)| o.stream.carries_barriers())
                .map(|(i, _)| (i, proto::Message::Barrier(b.clone())))
                .collect(),
            Received::Refused | Received::Dropped => Vec::new(),
        };
        for (i, reply) in replies {
            if let Some(out) = self.outs.get(i) {
                put(out, &reply)?;
            }
        }
        Ok(())
    }

    /// Hands the logger the outputs' gathered frames: all at a stop, else the stalled batches.
    fn hand_over(&self, all: bool) -> anyhow::Result<()> {
        self.outs.iter().try_for_each(|o| hand_over_batch(o, all))
    }
}

/// A service that answers each fresh message on `input` (for this robot, in sequence) with the
/// messages `handle` returns, each sent on the output at its index, and passes each lockstep
/// barrier on, after them, on its outputs of the loop; it answers inside zenoh's callback
/// ([`subscribe_answering`]). The task returns what its [`Inbox`] refused and dropped.
// What it answers, for which robot, through which faults: each a plain value of the call.
#[allow(clippy::too_many_arguments)]
async fn spawn_responder(
    session: &zenoh::Session,
    service: proto::Service,
    input: proto::Stream,
    outputs: Vec<proto::Stream>,
    robot: proto::RobotId,
    faults: &FaultLayer,
    mut stop: watch::Receiver<bool>,
    handle: impl FnMut(proto::Message) -> Vec<(usize, proto::Message)> + Send + 'static,
) -> anyhow::Result<tokio::task::JoinHandle<ServiceCounts>> {
    let mut outs = Vec::with_capacity(outputs.len());
    for stream in outputs {
        outs.push(publisher(session, &robot, stream, faults).await?);
    }
    let session = session.clone();
    Ok(tokio::spawn(async move {
        for out in &outs {
            wait_matched(&out.publisher).await;
        }
        let responder = std::sync::Arc::new(std::sync::Mutex::new(Responder {
            input,
            inbox: Inbox::new(inbox_name(service), &robot),
            outs,
            handle,
        }));
        let counts = |r: &Shared<Responder<_>>| ServiceCounts::from(lock(r).inbox.counts());
        let (failed, mut failure) = watch::channel(None);
        // Inputs are answered once the outputs reach someone (the plant repeats its first
        // reading until it is answered).
        let Ok(_sub) = subscribe_answering(
            &session,
            input.key(&robot),
            responder.clone(),
            failed,
            |r, bytes| r.on_input(bytes),
        )
        .await
        else {
            return counts(&responder);
        };
        // Alive once it can serve.
        let Ok(_token) = declare_alive(&session, &robot, service).await else {
            return counts(&responder);
        };
        let mut age = log_age_check();
        loop {
            tokio::select! {
                _ = stop.changed() => break,
                _ = failure.changed() => return counts(&responder),
                _ = age.tick() => {
                    if lock(&responder).hand_over(false).is_err() {
                        return counts(&responder);
                    }
                }
            }
        }
        // The logger gets every frame sent before the stop.
        let _ = lock(&responder).hand_over(true);
        counts(&responder)
    }))
}

/// The name a service's [`Inbox`] reports under.
fn inbox_name(s: proto::Service) -> &'static str {
    match s {
        proto::Service::LegControl => "leg-control",
        other => other.as_str(),
    }
}

/// Sensing: readings in, state out.
pub async fn start_sensing(
    session: &zenoh::Session,
    config: &Config,
    robot: &proto::RobotId,
    faults: &FaultLayer,
    stop: watch::Receiver<bool>,
) -> anyhow::Result<tokio::task::JoinHandle<ServiceCounts>> {
    let mut core = Sensing::new(config);
    spawn_responder(
        session,
        proto::Service::Sensing,
        proto::Stream::PlantSensors,
        vec![proto::Stream::SensingState],
        robot.clone(),
        faults,
        stop,
        move |m| match m {
            proto::Message::SensorReadings(r) => {
                vec![(0, proto::Message::SensingState(core.step(&r)))]
            }
            _ => Vec::new(),
        },
    )
    .await
}

/// The planner publishes its status on every change of phase, lifted leg or climbed count, with
/// every event, and otherwise every `STATUS_EVERY` steps (50 Hz at the 1 kHz plant rate).
const STATUS_EVERY: u64 = 20;

/// Gait planner: states in, commands (every state) and status (on change, 50 Hz) out.
pub async fn start_planner(
    session: &zenoh::Session,
    config: &Config,
    robot: &proto::RobotId,
    faults: &FaultLayer,
    stop: watch::Receiver<bool>,
    saved: Option<&SavedState>,
) -> anyhow::Result<tokio::task::JoinHandle<ServiceCounts>> {
    let mut core = match saved {
        Some(SavedState { path, resume: true }) if path.exists() => load_planner(path, config)?,
        _ => GaitPlanner::new(config)?,
    };
    let mut checkpoint = saved.map(|s| Checkpoint::new(&s.path));
    let mut last: Option<(proto::Phase, Option<hwlv_sim::LegId>, u8)> = None;
    // Sensing and leg control gone: the planner holds (it hears of them by their tokens).
    let (alive_sub, alive) = watch_alive(session, robot).await?;
    spawn_responder(
        session,
        proto::Service::Planner,
        proto::Stream::SensingState,
        vec![proto::Stream::LegCommands, proto::Stream::PlannerStatus],
        robot.clone(),
        faults,
        stop,
        move |m| match m {
            proto::Message::SensingState(s) => {
                let _keep = &alive_sub;
                core.set_lost(
                    alive
                        .borrow()
                        .lost_among(&[proto::Service::Sensing, proto::Service::LegControl]),
                );
                let (cmds, status) = core.step(&s);
                // Saved before the commands of a new motion go out.
                if let Some(c) = &mut checkpoint {
                    c.after_step(core.motion_key(), core.last_sim_s(), || core.snapshot());
                }
                let now = (status.phase, status.lifted_leg, status.legs_climbed);
                let send = status.event.is_some()
                    || last != Some(now)
                    || status.header.seq % STATUS_EVERY == 0;
                last = Some(now);
                let mut out = vec![(0, proto::Message::LegCommands(cmds))];
                if send {
                    out.push((1, proto::Message::PlannerStatus(status)));
                }
                out
            }
            _ => Vec::new(),
        },
    )
    .await
}

/// Leg control's shell around its core, answered inside zenoh's callbacks
/// ([`subscribe_answering`]): states and commands in, paired, joint targets out.
struct LegControlShell {
    core: LegControl,
    checkpoint: Option<Checkpoint<LegMotionKey>>,
    inbox: Inbox,
    pairing: CommandPairing,
    barriers: BarrierJoin,
    clock: StateClock,
    tick_s: f64,
    alive: watch::Receiver<Alive>,
    out: Outlet,
}

impl LegControlShell {
    fn planner_lost(&self) -> bool {
        self.alive.borrow().lost(proto::Service::Planner)
    }

    fn counts(&self) -> ServiceCounts {
        ServiceCounts {
            inbox: self.inbox.counts(),
            held_commands: self.pairing.held(),
            stale_holds: self.pairing.stale_holds(),
        }
    }

    fn on_state(&mut self, bytes: &[u8]) -> anyhow::Result<()> {
        match self.inbox.receive(proto::Stream::SensingState, bytes) {
            Received::Fresh(proto::Message::SensingState(s)) => self.pairing.push_state(s),
            Received::Barrier(t) => {
                // Without a planner the barrier has no second way to come by.
                if self.planner_lost() {
                    self.barriers.from_commands(t.clone());
                }
                self.barriers.from_states(t)
            }
            _ => {}
        }
        self.answer()
    }

    fn on_commands(&mut self, bytes: &[u8]) -> anyhow::Result<()> {
        match self.inbox.receive(proto::Stream::LegCommands, bytes) {
            Received::Fresh(proto::Message::LegCommands(c)) => self.pairing.push_commands(c),
            Received::Barrier(t) => self.barriers.from_commands(t),
            _ => {}
        }
        self.answer()
    }

    /// Sends the joint targets of every state that can be answered now, then the barrier that
    /// settled, after them.
    fn answer(&mut self) -> anyhow::Result<()> {
        let settled = self.barriers.take();
        if let Some(b) = &settled {
            self.pairing.settle(b.header.sim_time_ns);
        }
        let planner_lost = self.planner_lost();
        loop {
            let targets = if planner_lost {
                // Every state at once: the posture held, wheels braked.
                let Some(state) = self.pairing.answer_holding() else {
                    break;
                };
                let dt = self.clock.dt(state.header.sim_time_ns, self.tick_s);
                self.core.hold(&state, dt)
            } else {
                let Some((state, cmds)) = self.pairing.answer() else {
                    break;
                };
                let dt = self.clock.dt(state.header.sim_time_ns, self.tick_s);
                match cmds {
                    Some(cmds) => self.core.step(&state, &cmds, dt),
                    // Back from the planner's absence, its commands not paired yet.
                    None => self.core.hold(&state, dt),
                }
            };
            // Saved before the targets of a new motion go out.
            if let Some(c) = &mut self.checkpoint {
                let t = targets.header.sim_time_ns as f64 * 1e-9;
                let core = &self.core;
                c.after_step(core.motion_key(), t, || core.snapshot());
            }
            put(&self.out, &proto::Message::JointTargets(targets))?;
        }
        // After every answer it settled.
        match settled {
            Some(b) => put(&self.out, &proto::Message::Barrier(b)),
            None => Ok(()),
        }
    }
}

/// Leg control: a state in, and the commands the planner computed from the state before it
/// ([`CommandPairing`]: a command latency of one tick, 1 ms, as on a robot whose planner runs
/// beside its servo loop); joint targets out.
pub async fn start_leg_control(
    session: &zenoh::Session,
    config: &Config,
    robot: &proto::RobotId,
    faults: &FaultLayer,
    mut stop: watch::Receiver<bool>,
    saved: Option<&SavedState>,
) -> anyhow::Result<tokio::task::JoinHandle<ServiceCounts>> {
    let out = publisher(session, robot, proto::Stream::JointTargets, faults).await?;
    let core = match saved {
        Some(SavedState { path, resume: true }) if path.exists() => load_leg_control(path, config)?,
        _ => LegControl::new(config),
    };
    // The planner gone: leg control holds the posture on its own.
    let (alive_sub, mut alive) = watch_alive(session, robot).await?;
    let shell = LegControlShell {
        core,
        checkpoint: saved.map(|s| Checkpoint::new(&s.path)),
        inbox: Inbox::new("leg-control", robot),
        pairing: CommandPairing::with_stale(config.control.command_stale_s),
        barriers: BarrierJoin::default(),
        clock: StateClock::default(),
        tick_s: config.sim.time_step_s,
        alive: alive.clone(),
        out,
    };
    let session = session.clone();
    let robot = robot.clone();
    Ok(tokio::spawn(async move {
        let _alive_sub = alive_sub;
        wait_matched(&shell.out.publisher).await;
        let shell = std::sync::Arc::new(std::sync::Mutex::new(shell));
        let counts = |s: &Shared<LegControlShell>| lock(s).counts();
        let (failed, mut failure) = watch::channel(None);
        type On = fn(&mut LegControlShell, &[u8]) -> anyhow::Result<()>;
        let inputs: [(proto::Stream, On); 2] = [
            (proto::Stream::SensingState, LegControlShell::on_state),
            (proto::Stream::LegCommands, LegControlShell::on_commands),
        ];
        let mut subs = Vec::with_capacity(inputs.len());
        for (stream, on) in inputs {
            let answering = subscribe_answering(
                &session,
                stream.key(&robot),
                shell.clone(),
                failed.clone(),
                on,
            );
            match answering.await {
                Ok(sub) => subs.push(sub),
                Err(_) => return counts(&shell),
            }
        }
        let Ok(_token) = declare_alive(&session, &robot, proto::Service::LegControl).await else {
            return counts(&shell);
        };
        let mut age = log_age_check();
        loop {
            tokio::select! {
                _ = stop.changed() => break,
                _ = failure.changed() => return counts(&shell),
                // The planner lost or back: the states waiting are answered its new way.
                _ = alive.changed() => {
                    if lock(&shell).answer().is_err() {
                        return counts(&shell);
                    }
                }
                _ = age.tick() => {
                    if hand_over_batch(&lock(&shell).out, false).is_err() {
                        return counts(&shell);
                    }
                }
            }
        }
        // The logger gets every frame sent before the stop.
        let _ = hand_over_batch(&lock(&shell).out, true);
        counts(&shell)
    }))
}

/// Logger: subscribes to the log batches of every stream of the robot
/// ([`proto::log_pattern`]) and hands each to the [`Logger`] core (which splits, counts, filters
/// and records), in arrival order, every [`LOGGER_PACE`]. The task
/// returns the counts when stopped, after closing the recording, or the recording's first write
/// error.
pub async fn start_logger(
    session: &zenoh::Session,
    mut logger: Logger,
    stop: watch::Receiver<bool>,
) -> anyhow::Result<tokio::task::JoinHandle<anyhow::Result<LoggerCounts>>> {
    type Arrived = Vec<(zenoh::key_expr::KeyExpr<'static>, Vec<u8>)>;
    let arrived: std::sync::Arc<std::sync::Mutex<Arrived>> = Default::default();
    let key = proto::log_pattern(logger.robot());
    let into = arrived.clone();
    let sub = session
        .declare_subscriber(key.clone())
        .callback(move |sample| {
            let mut a = into.lock().unwrap_or_else(|e| e.into_inner());
            a.push((
                sample.key_expr().clone().into_owned(),
                sample.payload().to_bytes().into_owned(),
            ));
        })
        .await
        .map_err(|e| anyhow!("subscribing to {key}: {e}"))?;
    let token = declare_alive(session, logger.robot(), proto::Service::Logger).await?;
    let (done, finished) = tokio::sync::oneshot::channel();
    // Its own thread, below the control loop's: recording costs a core's tenth at full rate,
    // which must not hold a tokio worker the services' tasks run on, nor take a core from the
    // loop's threads; the kernel gives it what the loop leaves, and it catches up at the stop.
    std::thread::Builder::new()
        .name("hwlv-logger".into())
        .spawn(move || {
            // Linux: the calling thread's nice value. If refused, it runs at the usual priority.
            let _ = rustix::process::setpriority_process(None, LOGGER_NICE);
            let mut batch = Arrived::new();
            let mut take = |logger: &mut Logger| {
                std::mem::swap(
                    &mut batch,
                    &mut *arrived.lock().unwrap_or_else(|e| e.into_inner()),
                );
                for (key, bytes) in batch.drain(..) {
                    logger.on_batch(key.as_str(), &bytes);
                }
            };
            // Until the stop is sent (or its sender gone).
            while let Ok(false) = stop.has_changed() {
                std::thread::sleep(LOGGER_PACE);
                take(&mut logger);
            }
            // What arrived before the stop is recorded too.
            take(&mut logger);
            let _ = done.send(logger.finish());
        })
        .map_err(|e| anyhow!("starting the logger's thread: {e}"))?;
    Ok(tokio::spawn(async move {
        let (_sub, _token) = (sub, token);
        finished
            .await
            .map_err(|_| anyhow!("the logger's thread ended without closing the recording"))?
            .map_err(anyhow::Error::from)
    }))
}

/// The logger thread's nice value (0 is the usual, 19 the lowest priority).
pub const LOGGER_NICE: i32 = 10;

/// How often the logger's thread takes the log batches that have arrived. It is off the control
/// loop, so it wakes at this pace rather than for each batch, each a thread woken on the two
/// cores the loop runs on (BENCHMARKS.md, "The logger's wake-ups").
pub const LOGGER_PACE: Duration = Duration::from_millis(10);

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

/// What became of the answer the lockstep plant waits for.
// The large variant is the common one (every tick): boxing it would allocate per message.
#[allow(clippy::large_enum_variant)]
#[derive(Clone, Debug, PartialEq)]
pub enum Answer {
    /// The joint targets computed from the readings waited for.
    Found([proto::LegJointTarget; 4]),
    /// An answer to later readings came first: the one waited for was lost (were it still to
    /// come, its older sequence number would drop it as stale). Waiting longer is pointless.
    Lost,
    /// Nothing yet.
    NotYet,
}

/// Pairs the joint targets that arrive with the tick the lockstep plant waits for: an answer
/// to later readings is kept for its own tick (and tells that the one waited for was lost),
/// so that one lost message costs one missed tick, not a wait on every tick after it.
/// A barrier back from the loop settles every answer up to its sim time the same way.
#[derive(Clone, Debug, Default)]
pub struct AnswerMatch {
    pending: Option<proto::JointTargets>,
    settled_ns: Option<u64>,
}

impl AnswerMatch {
    /// What is known of the answer to the readings of `source_ns` before waiting for it (or
    /// after a barrier).
    pub fn before_wait(&mut self, source_ns: u64) -> Answer {
        match self.pending.take() {
            Some(t) if t.header.sim_time_ns == source_ns => Answer::Found(t.legs),
            Some(t) if t.header.sim_time_ns > source_ns => {
                self.pending = Some(t);
                Answer::Lost
            }
            _ if self.settled_ns.is_some_and(|t| t >= source_ns) => Answer::Lost,
            _ => Answer::NotYet,
        }
    }

    /// A barrier of sim time `through_ns` came back: every answer to readings up to then that
    /// was to come has come.
    pub fn settle(&mut self, through_ns: u64) {
        self.settled_ns = Some(self.settled_ns.map_or(through_ns, |t| t.max(through_ns)));
    }

    /// Fresh targets `t` arrived while waiting for the answer to `source_ns`.
    pub fn offer(&mut self, t: proto::JointTargets, source_ns: u64) -> Answer {
        use std::cmp::Ordering;
        match t.header.sim_time_ns.cmp(&source_ns) {
            Ordering::Equal => Answer::Found(t.legs),
            Ordering::Greater => {
                self.pending = Some(t);
                Answer::Lost
            }
            // An answer to older readings (a start-up republication's): ignore it.
            Ordering::Less => Answer::NotYet,
        }
    }
}

/// The lockstep plant's side of the loop: the answers it waits for, and its barriers.
struct LockstepWait<'a> {
    rx: &'a mut mpsc::UnboundedReceiver<(Instant, Vec<u8>)>,
    inbox: &'a mut Inbox,
    answers: &'a mut AnswerMatch,
    sensors_out: &'a Outlet,
    robot: &'a proto::RobotId,
    /// Barriers sent so far (their sequence numbers).
    barriers: &'a mut u64,
    max_wait: Duration,
    barrier_after: Duration,
    /// The liveliness of the services: the wait ends when the loop is broken.
    alive: &'a watch::Receiver<Alive>,
}

/// Whether the lockstep loop is broken: sensing or leg control gone, so no answer will come
/// until it is back.
fn loop_broken(alive: &Alive) -> bool {
    alive.lost(proto::Service::Sensing) || alive.lost(proto::Service::LegControl)
}

impl LockstepWait<'_> {
    /// Waits for the joint targets computed from the readings of sim time `source_ns`, the
    /// newest readings sent being of `newest_ns`. Every `barrier_after` without them it sends a
    /// [`proto::Barrier`] of `source_ns` round the loop; when one is back, every answer to
    /// readings up to its time has come or never will, so a lost one (a reading, a state or the
    /// targets lost on the way) is known lost in one round trip, not after the bound. Past
    /// `max_wait` (a service gone) or once it is known lost, the last targets stay and the
    /// tick counts as missed. Which ticks are missed depends only on which messages were lost.
    /// Returns whether the targets came.
    ///
    /// The barrier is of the readings waited for, not of the newest: when it is sent depends on
    /// the machine's load (a slow answer draws one too), and it passes the messages the fault
    /// layer holds back. Of the newest readings, it would settle their state at leg control
    /// before the planner's delayed commands for it were due, and their answer at the plant
    /// before it was read; both would then turn on timing. Of the readings waited for, it comes
    /// by the planner after the planner has stepped the newest state, with every command due by
    /// then ahead of it, so it settles only what no later tick can change.
    async fn targets(
        &mut self,
        source_ns: u64,
        newest_ns: u64,
        last: &mut [proto::LegJointTarget; 4],
        missed: &mut u64,
    ) -> anyhow::Result<bool> {
        let start = tokio::time::Instant::now();
        let deadline = start + self.max_wait;
        let mut barrier_at = start + self.barrier_after;
        let mut answer = self.answers.before_wait(source_ns);
        while answer == Answer::NotYet {
            let now = tokio::time::Instant::now();
            if now >= deadline || loop_broken(&self.alive.borrow()) {
                break;
            }
            if now >= barrier_at {
                let header = proto::Header::new(self.robot.clone(), *self.barriers, source_ns);
                put(
                    self.sensors_out,
                    &proto::Message::Barrier(proto::Barrier { header }),
                )?;
                *self.barriers += 1;
                barrier_at = now + self.barrier_after;
            }
            let wake = barrier_at.min(deadline);
            answer = match tokio::time::timeout_at(wake, self.rx.recv()).await {
                Ok(Some((_, bytes))) => {
                    match self.inbox.receive(proto::Stream::JointTargets, &bytes) {
                        Received::Fresh(proto::Message::JointTargets(t)) => {
                            self.answers.offer(t, source_ns)
                        }
                        // Only a barrier this plant sent, of readings it sent, settles anything: a
                        // stray one (another peer's) must not end the waits of ticks to come.
                        Received::Barrier(b)
                            if b.header.seq < *self.barriers
                                && b.header.sim_time_ns <= newest_ns =>
                        {
                            self.answers.settle(b.header.sim_time_ns);
                            self.answers.before_wait(source_ns)
                        }
                        _ => Answer::NotYet,
                    }
                }
                Ok(None) => return Err(anyhow!("the joint-target subscription closed")),
                Err(_) => Answer::NotYet,
            };
        }
        Ok(match answer {
            Answer::Found(legs) => {
                *last = legs;
                true
            }
            _ => {
                *missed += 1;
                false
            }
        })
    }
}

/// A stop request from outside the run (SIGINT or SIGTERM): the plant ends at the next tick and
/// the run closes down as at its end, so that the logger closes its recording.
#[derive(Clone, Debug, Default)]
pub struct Interrupt(std::sync::Arc<std::sync::atomic::AtomicBool>);

impl Interrupt {
    /// Not set.
    pub fn new() -> Interrupt {
        Interrupt::default()
    }

    /// Asks the run to stop.
    pub fn trigger(&self) {
        self.0.store(true, std::sync::atomic::Ordering::Relaxed);
    }

    /// Whether a stop was asked for.
    pub fn is_set(&self) -> bool {
        self.0.load(std::sync::atomic::Ordering::Relaxed)
    }

    /// Triggers on SIGINT or SIGTERM (a task on the current tokio runtime).
    pub fn on_signals(&self) -> anyhow::Result<()> {
        let mut term = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate())?;
        let me = self.clone();
        tokio::spawn(async move {
            tokio::select! {
                _ = tokio::signal::ctrl_c() => {}
                _ = term.recv() => {}
            }
            me.trigger();
        });
        Ok(())
    }
}

/// How long a lockstep plant waits for an answer before it sends a barrier round the loop.
pub const BARRIER_AFTER: Duration = Duration::from_millis(2);

impl Clock {
    /// Lockstep with the bound `max_wait` and a barrier every [`BARRIER_AFTER`].
    pub fn lockstep(max_wait: Duration) -> Clock {
        Clock::Lockstep {
            max_wait,
            barrier_after: BARRIER_AFTER,
        }
    }
}

/// Who sets the pace of the plant.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Clock {
    /// Each tick waits for the joint targets computed from the readings of the tick before
    /// ([`TargetDelay`]), sending a [`proto::Barrier`] round the loop every `barrier_after`
    /// without them (a lost answer is then known lost in one round trip), at most `max_wait`; a
    /// lost answer, or none by then, leaves the last targets and counts the tick as missed.
    /// Deterministic: which ticks are missed depends on which messages were lost, not on when
    /// answers come.
    Lockstep {
        max_wait: Duration,
        barrier_after: Duration,
    },
    /// The plant steps at wall-clock pace and uses the newest targets it has; a tick whose
    /// targets were not computed from the previous tick's readings counts as missed.
    Realtime,
}

/// The plant service: steps, publishes readings and truth, applies the joint targets, at the
/// pace of `clock`, until the planner reports the end or `seconds` of sim time pass.
pub async fn run_plant(
    session: &zenoh::Session,
    config: &Config,
    terrain: &Terrain,
    seconds: f64,
    clock: Clock,
    interrupt: &Interrupt,
    faults: &FaultLayer,
) -> anyhow::Result<RunReport> {
    let robot = proto::RobotId::new(config.robot.id.clone())?;
    let key = |s: proto::Stream| s.key(&robot);
    let (sub_t, mut rx_t) = subscribe_stamped(session, key(proto::Stream::JointTargets)).await?;
    let (sub_st, mut rx_st) = subscribe(session, key(proto::Stream::PlannerStatus)).await?;
    let sensors_out = publisher(session, &robot, proto::Stream::PlantSensors, faults).await?;
    let truth_out = publisher(session, &robot, proto::Stream::PlantTruth, faults).await?;
    let (_alive_sub, alive) = watch_alive(session, &robot).await?;
    let _token = declare_alive(session, &robot, proto::Service::Plant).await?;
    let mut outages = OutageLog::default();
    let mut plant = Plant::new(config, terrain)?;
    let mut inbox = Inbox::new("plant", &robot);
    let mut answers = AnswerMatch::default();
    let mut report = RunReport::new();
    let mut observer = ClimbObserver::new(plant.model().total_weight_n());
    let mut lifted = None;
    let mut readings = plant.sensors();
    wait_matched_for(&truth_out.log, RECORDER_WAIT).await;
    // The loop's services first. A service declares its token once it can serve, and the
    // token comes by the way its messages to the plant take; so once sensing's, the planner's
    // and leg control's are here, the answers to the first reading have a way back. The
    // planner's first status carries the run's first event: sent before its way to the plant
    // was up (its commands reach leg control by another link), it was lost, and the report
    // with it (BENCHMARKS.md, "Answers inside zenoh's callbacks").
    let started = Instant::now();
    wait_for_loop(alive.clone(), LOOP_START_BOUND).await?;
    // Start-up: until the chain answers the first reading (subscriptions propagate, the other
    // services may start later), republish it, each time with the next sequence number (a
    // receiver drops a repeated one as a duplicate, and a lost first answer would never come).
    // Every later reading's number is its tick plus the republications.
    let mut seq_offset = 0;
    let first = loop {
        readings.header.seq = seq_offset;
        seq_offset += 1;
        put(
            &sensors_out,
            &proto::Message::SensorReadings(readings.clone()),
        )?;
        match tokio::time::timeout(Duration::from_millis(50), rx_t.recv()).await {
            Ok(Some((_, bytes))) => {
                let m = inbox.fresh(proto::Stream::JointTargets, &bytes);
                if let Some(proto::Message::JointTargets(t)) = m {
                    if t.header.sim_time_ns == readings.header.sim_time_ns {
                        break t;
                    }
                }
            }
            Ok(None) => return Err(anyhow!("the joint-target subscription closed")),
            Err(_) if started.elapsed() > LOOP_START_BOUND => {
                return Err(anyhow!(
                    "no leg control answered the plant's first reading within {} s ({LOOP_HINT})",
                    LOOP_START_BOUND.as_secs_f64()
                ))
            }
            Err(_) => {}
        }
    };
    let mut last = first.legs;
    let mut fresh = true;
    plant.arm_watchdog();
    let watchdog = Duration::from_secs_f64(config.servo.watchdog_s);
    let mut last_targets_at = Instant::now();
    let wall = Instant::now();
    let dt = config.sim.time_step_s;
    let steps = (seconds / dt).round() as u64;
    let mut pace = tokio::time::interval(Duration::from_secs_f64(dt));
    pace.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Burst);
    let tick = Duration::from_secs_f64(dt);
    let mut tick_due = Instant::now();
    let mut previous_reading_ns = readings.header.sim_time_ns;
    let mut newest_source_ns = first.header.sim_time_ns;
    // Lockstep with a tick of latency ([`TargetDelay`]): the sim times of the readings
    // published and not yet answered, oldest first. Step k waits for the answer to the readings
    // of tick k − 1, which travelled through sensing and leg control while the plant made step
    // k − 1.
    let mut in_flight: std::collections::VecDeque<u64> =
        std::collections::VecDeque::with_capacity(2);
    let mut was_broken = false;
    // Realtime: when each reading not yet answered was published (sim time, instant).
    let mut sent_at: std::collections::VecDeque<(u64, Instant)> =
        std::collections::VecDeque::with_capacity(1000);
    for _ in 0..steps {
        let now_alive = *alive.borrow();
        outages.observe(&now_alive, plant.sim_time_ns());
        let broken = loop_broken(&now_alive);
        if let Clock::Lockstep {
            max_wait,
            barrier_after,
        } = clock
        {
            if in_flight.len() >= 2 && broken {
                // Sensing or leg control gone: no answer will come until it is back, so the
                // plant steps on at real-time pace (time does not stop for a robot whose
                // process died), the drives on their watchdog.
                in_flight.pop_front();
                report.missed_ticks += 1;
                fresh = false;
                if !was_broken {
                    pace.reset();
                }
                pace.tick().await;
            } else if in_flight.len() >= 2 {
                if let Some(source_ns) = in_flight.pop_front() {
                    let mut wait = LockstepWait {
                        rx: &mut rx_t,
                        inbox: &mut inbox,
                        answers: &mut answers,
                        sensors_out: &sensors_out,
                        robot: &robot,
                        barriers: &mut report.barriers,
                        max_wait,
                        barrier_after,
                        alive: &alive,
                    };
                    let waited = Instant::now();
                    fresh = wait
                        .targets(
                            source_ns,
                            previous_reading_ns,
                            &mut last,
                            &mut report.missed_ticks,
                        )
                        .await?;
                    report.longest_wait_s =
                        report.longest_wait_s.max(waited.elapsed().as_secs_f64());
                }
            }
        }
        was_broken = broken;
        if clock == Clock::Realtime {
            // Each tick on its own deadline, slept to by the operating system's clock: tokio's
            // timer has a 1 ms grain, as coarse as the tick, so a tick would come anywhere in
            // the millisecond after it is due and catch the answer to the last reading only
            // half the time. Late ticks come at once (the plant catches up).
            tick_due += tick;
            let now = Instant::now();
            if tick_due > now {
                tokio::task::block_in_place(|| std::thread::sleep(tick_due - now));
            }
            // The newest targets that have arrived.
            fresh = false;
            while let Ok((arrived, bytes)) = rx_t.try_recv() {
                let m = inbox.fresh(proto::Stream::JointTargets, &bytes);
                if let Some(proto::Message::JointTargets(t)) = m {
                    // The control latency: from publishing a reading to receiving the joint
                    // targets it caused.
                    while sent_at
                        .front()
                        .is_some_and(|(ns, _)| *ns < t.header.sim_time_ns)
                    {
                        sent_at.pop_front();
                    }
                    let kept = report.control_latency_s.len() < MAX_LATENCY_SAMPLES;
                    if let Some((_, at)) = sent_at
                        .front()
                        .filter(|(ns, _)| kept && *ns == t.header.sim_time_ns)
                    {
                        report
                            .control_latency_s
                            .push(arrived.saturating_duration_since(*at).as_secs_f64());
                    }
                    newest_source_ns = t.header.sim_time_ns;
                    last = t.legs;
                    fresh = true;
                }
            }
            if newest_source_ns != previous_reading_ns {
                report.missed_ticks += 1;
            }
        }
        // Without new targets the servos keep the last ones, until the drives' watchdog holds:
        // in lockstep by sim time, in realtime by the wall clock (a plant catching up after a
        // stall steps a burst of ticks without waiting for targets).
        let recent = clock == Clock::Realtime && last_targets_at.elapsed() < watchdog;
        if fresh || recent {
            plant.set_targets(&last);
        }
        if fresh {
            last_targets_at = Instant::now();
        }
        plant.step();
        report.ticks += 1;
        let mut readings = plant.sensors();
        outages.held(
            readings.drives_holding || (fresh && targets_hold(&last)),
            plant.sim_time_ns(),
        );
        readings.header.seq += seq_offset;
        previous_reading_ns = readings.header.sim_time_ns;
        if clock == Clock::Realtime {
            // At most a second of readings waits for its answer.
            if sent_at.len() as f64 >= 1.0 / dt {
                sent_at.pop_front();
            }
            sent_at.push_back((readings.header.sim_time_ns, Instant::now()));
        }
        put(&sensors_out, &proto::Message::SensorReadings(readings))?;
        // Built once: published, then observed by reference (no copy per tick).
        let truth = proto::Message::GroundTruth(plant.truth());
        put(&truth_out, &truth)?;
        if matches!(clock, Clock::Lockstep { .. }) {
            in_flight.push_back(previous_reading_ns);
        }
        // Planner status: phases, and the end of the run.
        while let Ok(bytes) = rx_st.try_recv() {
            let m = inbox.fresh(proto::Stream::PlannerStatus, &bytes);
            if let Some(proto::Message::PlannerStatus(st)) = m {
                report.record(&st);
                lifted = st.lifted_leg;
            }
        }
        if let proto::Message::GroundTruth(t) = &truth {
            observer.observe(report.final_phase, lifted, t);
        }
        if matches!(
            report.final_phase,
            proto::Phase::Done | proto::Phase::Failed
        ) {
            break;
        }
        if interrupt.is_set() {
            report.interrupted = true;
            break;
        }
    }
    report.wall_time_s = wall.elapsed().as_secs_f64();
    // The logger gets every tick.
    for out in [&sensors_out, &truth_out] {
        hand_over_batch(out, true)?;
    }
    report.sim_time_s = plant.sim_time_ns() as f64 * 1e-9;
    report.metrics = observer.metrics();
    report.add_inputs("plant", &inbox.counts());
    report.outages = outages.outages;
    drop((sub_t, sub_st));
    Ok(report)
}

/// The plant's log of [`Outage`]s of the services of the loop.
#[derive(Clone, Debug, Default)]
struct OutageLog {
    outages: Vec<Outage>,
    /// Index in `outages` of the open outage of each service watched.
    open: [Option<usize>; 3],
}

impl OutageLog {
    const WATCHED: [proto::Service; 3] = [
        proto::Service::Sensing,
        proto::Service::LegControl,
        proto::Service::Planner,
    ];

    /// The liveliness seen at sim time `t_ns`.
    fn observe(&mut self, alive: &Alive, t_ns: u64) {
        let t = t_ns as f64 * 1e-9;
        for (k, service) in Self::WATCHED.into_iter().enumerate() {
            match (alive.lost(service), self.open[k]) {
                (true, None) => {
                    self.open[k] = Some(self.outages.len());
                    self.outages.push(Outage {
                        service,
                        lost_s: t,
                        back_s: None,
                        held_after_s: None,
                    });
                }
                (false, Some(i)) => {
                    self.outages[i].back_s = Some(t);
                    self.open[k] = None;
                }
                _ => {}
            }
        }
    }

    /// Whether the drives held the robot at sim time `t_ns`.
    fn held(&mut self, held: bool, t_ns: u64) {
        if !held {
            return;
        }
        let t = t_ns as f64 * 1e-9;
        for o in self.outages.iter_mut().filter(|o| o.held_after_s.is_none()) {
            o.held_after_s = Some((t - o.lost_s).max(0.0));
        }
    }
}

/// How long an in-process run goes, at whose pace, and over which link.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct InProcess {
    /// Sim time at most (the planner may finish before).
    pub seconds: f64,
    pub clock: Clock,
    /// The link between the sessions.
    pub link: MeshLink,
}

impl InProcess {
    /// `seconds` at the pace of `clock`, on the default link.
    pub fn new(seconds: f64, clock: Clock) -> InProcess {
        InProcess {
            seconds,
            clock,
            link: MeshLink::default(),
        }
    }
}

/// Runs the services over zenoh in one process, each with its own session (peer to peer on a
/// mesh of `run.link`), until the planner finishes or `run.seconds` of sim time pass, at the
/// pace of `run.clock`: five services, or four when `logger` is `None` (the plant then starts
/// without a recorder after [`RECORDER_WAIT`]). Returns the run and what the logger counted
/// (nothing without one).
pub async fn run_in_process(
    config: &Config,
    terrain: &Terrain,
    run: InProcess,
    logger: Option<Logger>,
    interrupt: &Interrupt,
    faults: &FaultLayer,
) -> anyhow::Result<(RunReport, LoggerCounts)> {
    let n = if logger.is_some() { 5 } else { 4 };
    let mut sessions = open_loopback_mesh(n, run.link).await?;
    let logger = match logger {
        Some(l) => sessions.pop().map(|s| (s, l)),
        None => None,
    };
    let [plant, sensing, planner, control]: [zenoh::Session; 4] =
        sessions.try_into().map_err(|_| anyhow!("four sessions"))?;
    let sessions = RobotSessions {
        plant,
        sensing,
        planner,
        control,
        logger,
    };
    run_robot(
        sessions,
        config,
        terrain,
        run.seconds,
        run.clock,
        interrupt,
        faults,
    )
    .await
}

/// The sessions of one robot's services (each its own), on whatever network joins them.
pub struct RobotSessions {
    pub plant: zenoh::Session,
    pub sensing: zenoh::Session,
    pub planner: zenoh::Session,
    pub control: zenoh::Session,
    /// The logger's session and core, if it runs.
    pub logger: Option<(zenoh::Session, Logger)>,
}

/// Runs one robot (`config.robot.id`) on `sessions` as [`run_in_process`] does, and closes them:
/// several robots may share one network, each with its own id.
pub async fn run_robot(
    sessions: RobotSessions,
    config: &Config,
    terrain: &Terrain,
    seconds: f64,
    clock: Clock,
    interrupt: &Interrupt,
    faults: &FaultLayer,
) -> anyhow::Result<(RunReport, LoggerCounts)> {
    let robot = proto::RobotId::new(config.robot.id.clone())?;
    let RobotSessions {
        plant: plant_s,
        sensing: sensing_s,
        planner: planner_s,
        control: control_s,
        logger,
    } = sessions;
    let (stop_tx, stop_rx) = watch::channel(false);
    // The logger stops after the others, once their last log batches have come.
    let (stop_logger, logger_stop) = watch::channel(false);
    let (logger_s, logger) = match logger {
        Some((s, l)) => {
            let task = start_logger(&s, l, logger_stop).await?;
            (Some(s), Some(task))
        }
        None => (None, None),
    };
    let tasks = [
        (
            "sensing",
            start_sensing(&sensing_s, config, &robot, faults, stop_rx.clone()).await?,
        ),
        (
            "planner",
            start_planner(&planner_s, config, &robot, faults, stop_rx.clone(), None).await?,
        ),
        (
            "leg-control",
            start_leg_control(&control_s, config, &robot, faults, stop_rx.clone(), None).await?,
        ),
    ];
    let mut report = run_plant(&plant_s, config, terrain, seconds, clock, interrupt, faults).await;
    // The answers in flight come; then the others stop, each handing the logger its last log
    // batch; then the logger, once those have come.
    tokio::time::sleep(Duration::from_millis(100)).await;
    let _ = stop_tx.send(true);
    for (name, t) in tasks {
        if let (Ok(Ok(counts)), Ok(r)) = (
            tokio::time::timeout(Duration::from_secs(2), t).await,
            &mut report,
        ) {
            r.add_service(name, &counts);
        }
    }
    tokio::time::sleep(Duration::from_millis(100)).await;
    let _ = stop_logger.send(true);
    if let Ok(r) = &mut report {
        r.faults = fault_counts(faults);
    }
    let counts = match logger {
        Some(task) => tokio::time::timeout(Duration::from_secs(30), task)
            .await
            .map_err(|_| anyhow!("the logger did not stop"))?
            .map_err(|e| anyhow!("the logger task: {e}"))?,
        None => Ok(LoggerCounts::default()),
    };
    for s in [plant_s, sensing_s, planner_s, control_s]
        .into_iter()
        .chain(logger_s)
    {
        s.close()
            .await
            .map_err(|e| anyhow!("closing a session: {e}"))
            .context("shutdown")?;
    }
    Ok((report?, counts?))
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
    run_direct_observed(config, terrain, seconds, linger_s, |_| {})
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
    terrain: &Terrain,
    seconds: f64,
    linger_s: f64,
    mut observe: impl FnMut(&TickMessages<'_>),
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

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[tokio::test]
    async fn the_plant_starts_once_the_loop_services_have_their_tokens() {
        let (tx, rx) = watch::channel(Alive::default());
        let wait = tokio::spawn(wait_for_loop(rx, Duration::from_secs(30)));
        for s in [
            proto::Service::Logger,
            proto::Service::Sensing,
            proto::Service::LegControl,
        ] {
            tx.send_modify(|a| a.set(s, true));
            tokio::time::sleep(Duration::from_millis(20)).await;
            assert!(!wait.is_finished(), "started without the planner");
        }
        tx.send_modify(|a| a.set(proto::Service::Planner, true));
        wait.await.unwrap().unwrap();
    }

    #[tokio::test]
    async fn the_plant_names_the_loop_services_missing_at_its_bound() {
        let (tx, rx) = watch::channel(Alive::default());
        tx.send_modify(|a| a.set(proto::Service::Planner, true));
        let e = wait_for_loop(rx, Duration::from_millis(200))
            .await
            .unwrap_err()
            .to_string();
        assert!(e.contains("sensing, leg_control within 0.2 s"), "{e}");
        assert!(!e.contains("planner,"), "{e}");
    }

    fn answer_to(sim_ms: u64, seq: u64) -> proto::JointTargets {
        let mut legs: [proto::LegJointTarget; 4] = Default::default();
        legs[0].position_rad[0] = sim_ms as f64;
        proto::JointTargets {
            header: proto::Header::new(proto::RobotId::new("r").unwrap(), seq, sim_ms * 1_000_000),
            legs,
        }
    }

    #[test]
    fn a_lost_answer_costs_one_tick_and_the_next_answer_is_kept_for_its_own() {
        let ms = |t: u64| t * 1_000_000;
        let mut m = AnswerMatch::default();
        // Waiting for tick 3's answer: an old one is ignored, the right one found.
        assert_eq!(m.before_wait(ms(3)), Answer::NotYet);
        assert_eq!(m.offer(answer_to(2, 1), ms(3)), Answer::NotYet);
        assert_eq!(
            m.offer(answer_to(3, 2), ms(3)),
            Answer::Found(answer_to(3, 2).legs)
        );
        // Tick 4's answer was lost: tick 5's comes instead. Tick 4 is missed at once, and tick
        // 5 finds its answer without waiting.
        assert_eq!(m.before_wait(ms(4)), Answer::NotYet);
        assert_eq!(m.offer(answer_to(5, 4), ms(4)), Answer::Lost);
        assert_eq!(m.before_wait(ms(4)), Answer::Lost, "still lost");
        assert_eq!(m.before_wait(ms(5)), Answer::Found(answer_to(5, 4).legs));
        assert_eq!(m.before_wait(ms(6)), Answer::NotYet, "used once");
        // A kept answer older than the tick waited for is dropped.
        assert_eq!(m.offer(answer_to(8, 5), ms(7)), Answer::Lost);
        assert_eq!(m.before_wait(ms(9)), Answer::NotYet);
    }
}
