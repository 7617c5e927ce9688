//! The transport glue every shell uses: subscriptions into channels or answered inside zenoh's
//! callback, publishers (`Outlet`: each message through the run's fault layer, and what was sent
//! gathered into log batches for the logger), and matching.

use std::time::{Duration, Instant};

use anyhow::anyhow;
use tokio::sync::{mpsc, watch};
use zenoh::Wait;

use hwlv_protocol as proto;

use crate::alive::declare_alive;
use crate::faults::{FaultCount, Faults, Held};
use crate::log_batch::{LogBatcher, LOG_BATCH_AGE};
use crate::report::ServiceCounts;
use hwlv_cores::inbox::{Inbox, Received};

/// Subscribes `key` on `session`, forwarding every payload into a channel.
pub(crate) async fn subscribe(
    session: &zenoh::Session,
    key: String,
) -> anyhow::Result<(
    zenoh::pubsub::Subscriber<()>,
    mpsc::UnboundedReceiver<Vec<u8>>,
)> {
    subscribe_with(session, key, |bytes| bytes).await
}

/// [`subscribe`], each payload with the instant it arrived (for the control latency).
pub(crate) async fn subscribe_stamped(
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
pub(crate) struct Outlet {
    pub(crate) publisher: zenoh::pubsub::Publisher<'static>,
    /// The stream's log batches ([`Stream::log_key`](proto::Stream::log_key)), to the logger.
    pub(crate) log: zenoh::pubsub::Publisher<'static>,
    /// The frames sent and not yet handed to the logger.
    pub(crate) batch: std::sync::Mutex<LogBatcher>,
    pub(crate) stream: proto::Stream,
    pub(crate) faults: FaultLayer,
    /// What the fault layer holds back (delayed, reordered) for this publisher.
    pub(crate) held: std::sync::Mutex<Held>,
}

pub(crate) async fn publisher(
    session: &zenoh::Session,
    robot: &proto::RobotId,
    stream: proto::Stream,
    faults: &FaultLayer,
) -> anyhow::Result<Outlet> {
    let key = stream.key(robot);
    // The control loop waits on every message of the loop: send at once rather than batch.
    let express = ![proto::Stream::PlantTruth, proto::Stream::PlannerStatus].contains(&stream);
    // Telemetry (truth, status) drops for a receiver that cannot keep up instead of stalling
    // the publisher (an observer sleeping 2 ms per sample made a 10 s lockstep run take 50 s).
    // The loop's own streams block: with Drop, a hostile peer's flood beside the loop cost
    // lost loop messages and missed ticks, and the lockstep run was no longer the direct loop's.
    let congestion = if express {
        zenoh::qos::CongestionControl::Block
    } else {
        zenoh::qos::CongestionControl::Drop
    };
    let publisher = session
        .declare_publisher(key.clone())
        .congestion_control(congestion)
        // Truth and status feed only the logger and the plant's report: zenoh may batch them.
        .express(express)
        .await
        .map_err(|e| anyhow!("publishing on {key}: {e}"))?;
    let log_key = stream.log_key(robot);
    let log = session
        .declare_publisher(log_key.clone())
        // The loop's own messages go first; the logger keeps up (its callback only queues).
        .congestion_control(zenoh::qos::CongestionControl::Drop)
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
pub(crate) async fn wait_matched(p: &zenoh::pubsub::Publisher<'_>) {
    wait_matched_for(p, Duration::from_secs(10)).await;
}

/// [`wait_matched`] with a bound; `true` when matched.
pub(crate) async fn wait_matched_for(p: &zenoh::pubsub::Publisher<'_>, bound: Duration) -> bool {
    let deadline = Instant::now() + bound;
    while Instant::now() < deadline {
        if p.matching_status().await.is_ok_and(|m| m.matching()) {
            return true;
        }
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
    false
}

/// How long the plant waits at its start for a recorder of its ground truth (the logger), so
/// that the recording has every tick; it starts without one after that.
pub const RECORDER_WAIT: Duration = Duration::from_secs(3);

/// Sends `msg` through the fault layer (a barrier passes it untouched), and gathers what was
/// sent for the logger (not a barrier: the clock's machinery), handing it over when due.
/// It is synchronous (zenoh's `put` only queues the message for its sending task), so a service
/// may answer from inside zenoh's callback.
pub(crate) fn put(o: &Outlet, msg: &proto::Message) -> anyhow::Result<()> {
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
pub(crate) fn hand_over_batch(o: &Outlet, all: bool) -> anyhow::Result<()> {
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
pub(crate) fn log_age_check() -> tokio::time::Interval {
    let mut i = tokio::time::interval(LOG_BATCH_AGE);
    i.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    i
}

/// The state a service answers its inputs with, shared by zenoh's callbacks (which answer) and
/// the service's task (which hands stalled log batches over and stops it).
pub(crate) type Shared<S> = std::sync::Arc<std::sync::Mutex<S>>;

pub(crate) fn lock<S>(s: &std::sync::Mutex<S>) -> std::sync::MutexGuard<'_, S> {
    s.lock().unwrap_or_else(|e| e.into_inner())
}

/// Subscribes `key`, answering each payload inside zenoh's callback, on the thread that read it
/// from the link: `on` runs on the shared state and sends its answers at once. Handing each
/// payload to the service's task instead cost one more thread woken per hop, which is most of
/// what the loop spends on a busy two-core host (BENCHMARKS.md, "Settings these
/// figures rest on"). The first error (a send that failed) is put in `failed`, and nothing is
/// answered after it; the task ends on it.
pub(crate) async fn subscribe_answering<S: Send + 'static>(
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
pub(crate) async fn spawn_responder(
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
            inbox: Inbox::new(service.as_str(), &robot),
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
