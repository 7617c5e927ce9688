//! The plant's clock. The plant owns sim time: each tick it publishes its readings and waits
//! (bounded) for the joint targets computed from the readings of the tick before
//! ([`TargetDelay`]: they travel while it steps); past the bound it reuses the last targets and
//! counts a miss. When an answer is late a barrier goes round the loop. In realtime it steps at
//! wall-clock pace with the newest targets.

use std::time::{Duration, Instant};

use anyhow::anyhow;
use tokio::sync::{mpsc, watch};

use hwlv_model::Config;
use hwlv_protocol as proto;
use hwlv_sim::{Plant, Terrain};

use crate::alive::{declare_alive, watch_alive, Alive};
use crate::in_process::Interrupt;
use crate::report::{targets_hold, Outage, RunReport, MAX_LATENCY_SAMPLES};
use crate::wire::{
    hand_over_batch, publisher, put, subscribe, subscribe_stamped, wait_matched_for, FaultLayer,
    Outlet, RECORDER_WAIT,
};
use hwlv_cores::inbox::{Inbox, Received};
use hwlv_cores::metrics::ClimbObserver;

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

/// How often the plant shows its progress, wall time.
const PROGRESS_EVERY: Duration = Duration::from_secs(1);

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

/// How the plant shows its progress on stderr while it runs, about once a second of wall time:
/// sim time, phase, legs climbed and the real-time factor.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Progress {
    /// Nothing.
    #[default]
    Off,
    /// A line each time (for a log: `hwlv launch` prefixes it with the service's name).
    Lines,
    /// One line rewritten in place (for a terminal), ended when the run ends.
    Live,
}

impl Progress {
    /// `Live` on a terminal, else `fallback`.
    pub fn on_terminal_else(fallback: Progress) -> Progress {
        use std::io::IsTerminal;
        if std::io::stderr().is_terminal() {
            Progress::Live
        } else {
            fallback
        }
    }

    fn show(self, line: &str) {
        match self {
            Progress::Off => {}
            Progress::Lines => eprintln!("{line}"),
            // Back to the line's start, the text, and the rest of the line cleared.
            Progress::Live => eprint!("\r{line}\x1b[K"),
        }
    }

    fn end(self) {
        if self == Progress::Live {
            eprintln!();
        }
    }
}

/// One progress line: `42.0 s of sim, climbing (leg2), 1 of 4 legs climbed, 4.1× real time`.
fn progress_line(
    report: &RunReport,
    lifted: Option<proto::LegId>,
    sim_s: f64,
    wall_s: f64,
) -> String {
    let phase = match lifted {
        Some(leg) => format!("{} ({leg})", report.final_phase),
        None => report.final_phase.to_string(),
    };
    format!(
        "{sim_s:.1} s of sim, {phase}, {} of 4 legs climbed, {:.1}× real time",
        report.legs_climbed,
        sim_s / wall_s.max(1e-9)
    )
}

/// The plant service: steps, publishes readings and truth, applies the joint targets, at the
/// pace of `clock`, until the planner reports the end or `seconds` of sim time pass, showing
/// its `progress`.
#[allow(clippy::too_many_arguments)]
pub async fn run_plant(
    session: &zenoh::Session,
    config: &Config,
    terrain: &Terrain,
    seconds: f64,
    clock: Clock,
    interrupt: &Interrupt,
    faults: &FaultLayer,
    progress: Progress,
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
    let mut observer =
        ClimbObserver::new(plant.model().total_weight_n(), config.planner.max_tilt_deg);
    let mut lifted = None;
    let mut readings = plant.sensors();
    wait_matched_for(&truth_out.log, RECORDER_WAIT).await;
    // The loop's services first. A service declares its token once it can serve, and the
    // token comes by the way its messages to the plant take; so once sensing's, the planner's
    // and leg control's are here, the answers to the first reading have a way back. The
    // planner's first status carries the run's first event: sent before its way to the plant
    // was up (its commands reach leg control by another link), it was lost, and the report
    // with it.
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
    let mut shown = wall;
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
        if progress != Progress::Off && shown.elapsed() >= PROGRESS_EVERY {
            shown = Instant::now();
            let sim_s = plant.sim_time_ns() as f64 * 1e-9;
            progress.show(&progress_line(
                &report,
                lifted,
                sim_s,
                wall.elapsed().as_secs_f64(),
            ));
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
    if progress != Progress::Off && report.wall_time_s >= PROGRESS_EVERY.as_secs_f64() {
        let sim_s = plant.sim_time_ns() as f64 * 1e-9;
        progress.show(&progress_line(&report, lifted, sim_s, report.wall_time_s));
        progress.end();
    }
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

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn a_progress_line_says_sim_time_phase_legs_and_pace() {
        let mut report = RunReport::new();
        report.final_phase = proto::Phase::Climbing;
        report.legs_climbed = 1;
        assert_eq!(
            progress_line(&report, Some(proto::LegId::Leg2), 42.0, 10.0),
            "42.0 s of sim, climbing (leg2), 1 of 4 legs climbed, 4.2× real time"
        );
        report.final_phase = proto::Phase::Driving;
        assert_eq!(
            progress_line(&report, None, 3.0, 2.0),
            "3.0 s of sim, driving, 1 of 4 legs climbed, 1.5× real time"
        );
    }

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
