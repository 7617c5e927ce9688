//! All the services of one or more robots in one process, on a mesh of zenoh sessions, and the
//! stop request (`Interrupt`) that ends a run early and in order.

use std::time::Duration;

use anyhow::{anyhow, Context};
use tokio::sync::watch;

use hwlv_model::Config;
use hwlv_protocol as proto;
use hwlv_sim::Terrain;

use crate::clock::{run_plant, Clock, Progress};
use crate::net::{open_loopback_mesh, MeshLink};
use crate::recording::RecordingLogger;
use crate::report::RunReport;
use crate::shell::{start_leg_control, start_logger, start_planner, start_sensing};
use crate::wire::{fault_counts, FaultLayer};
use hwlv_cores::logger::LoggerCounts;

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

/// How long an in-process run goes, at whose pace, and over which link.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct InProcess {
    /// Sim time at most (the planner may finish before).
    pub seconds: f64,
    pub clock: Clock,
    /// The link between the sessions.
    pub link: MeshLink,
    /// How the plant shows its progress on stderr.
    pub progress: Progress,
}

impl InProcess {
    /// `seconds` at the pace of `clock`, on the default link, without progress.
    pub fn new(seconds: f64, clock: Clock) -> InProcess {
        InProcess {
            seconds,
            clock,
            link: MeshLink::default(),
            progress: Progress::Off,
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
    plant_config: &Config,
    terrain: &Terrain,
    run: InProcess,
    logger: Option<RecordingLogger>,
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
        PlantWorld {
            config: plant_config,
            terrain,
        },
        &run,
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
    pub logger: Option<(zenoh::Session, RecordingLogger)>,
}

/// What the plant simulates: its configuration (the controllers', or its physics changed) and
/// the terrain. No controller sees either.
#[derive(Clone, Copy, Debug)]
pub struct PlantWorld<'a> {
    pub config: &'a Config,
    pub terrain: &'a Terrain,
}

/// Runs one robot (`config.robot.id`) on `sessions` as [`run_in_process`] does (for `run`'s
/// time, pace and progress; its link is the sessions'), and closes them: several robots may
/// share one network, each with its own id. The controllers run on `config`, the plant on
/// `world`.
pub async fn run_robot(
    sessions: RobotSessions,
    config: &Config,
    world: PlantWorld<'_>,
    run: &InProcess,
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
            "leg_control",
            start_leg_control(&control_s, config, &robot, faults, stop_rx.clone(), None).await?,
        ),
    ];
    let mut report = run_plant(
        &plant_s,
        world.config,
        world.terrain,
        run.seconds,
        run.clock,
        interrupt,
        faults,
        run.progress,
    )
    .await;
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
