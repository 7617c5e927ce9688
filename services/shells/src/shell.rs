//! The services over zenoh: sensing, the gait planner, leg control and the logger, each on its own
//! session, talking only through the keys of `protocol`. Sensing, the planner and leg control
//! answer inside zenoh's callbacks; each also has a task that stops it. The same `start_*`
//! functions run one service in its own process (`hwlv service`).

use std::time::Duration;

use anyhow::anyhow;
use tokio::sync::watch;

use hwlv_model::Config;
use hwlv_protocol as proto;

use crate::alive::{declare_alive, watch_alive, Alive};
use crate::checkpoint::{load_leg_control, load_planner, Checkpoint, SavedState};
use crate::recording::RecordingLogger;
use crate::report::ServiceCounts;
use crate::wire::{
    hand_over_batch, lock, log_age_check, publisher, put, spawn_responder, subscribe_answering,
    wait_matched, FaultLayer, Outlet, Shared,
};
use hwlv_cores::inbox::{Inbox, Received};
use hwlv_cores::leg_control::{BarrierJoin, CommandPairing, LegControl, LegMotionKey, StateClock};
use hwlv_cores::logger::LoggerCounts;
use hwlv_cores::planner::GaitPlanner;
use hwlv_cores::sensing::Sensing;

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
        Some(SavedState { path, resume: true }) => load_planner(path, config)?,
        _ => GaitPlanner::new(config)?,
    };
    let mut checkpoint = saved.map(|s| Checkpoint::new("planner", &s.path));
    if let Some(c) = &mut checkpoint {
        c.start(core.motion_key(), core.last_sim_s(), &core.snapshot())?;
    }
    let mut last: Option<(proto::Phase, Option<hwlv_model::LegId>, u8)> = None;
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
        Some(SavedState { path, resume: true }) => load_leg_control(path, config)?,
        _ => LegControl::new(config),
    };
    let mut checkpoint = saved.map(|s| Checkpoint::new("leg control", &s.path));
    if let Some(c) = &mut checkpoint {
        // Its sim time comes with the states: from 0, a resumed one saves again at its first.
        c.start(core.motion_key(), 0.0, &core.snapshot())?;
    }
    // The planner gone: leg control holds the posture on its own.
    let (alive_sub, mut alive) = watch_alive(session, robot).await?;
    let shell = LegControlShell {
        core,
        checkpoint,
        inbox: Inbox::new("leg_control", robot),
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
/// returns the counts when stopped, after closing the recording, with the recording's first
/// write error if one failed (the counting goes on after it).
pub async fn start_logger(
    session: &zenoh::Session,
    mut logger: RecordingLogger,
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
            let mut take = |logger: &mut RecordingLogger| {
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
            .map_err(|_| anyhow!("the logger's thread ended without closing the recording"))
    }))
}

/// The logger thread's nice value (0 is the usual, 19 the lowest priority).
pub const LOGGER_NICE: i32 = 10;

/// How often the logger's thread takes the log batches that have arrived. It is off the control
/// loop, so it wakes at this pace rather than for each batch, each a thread woken on the two
/// cores the loop runs on (BENCHMARKS.md, "Settings these figures rest on").
pub const LOGGER_PACE: Duration = Duration::from_millis(10);
