//! The logger core: every frame of the robot's log batches (each publisher's frames, as sent on
//! its stream, gathered on `hwlv/<robot>/<stream>/log`) is decoded, checked (this protocol, this
//! robot, the kind its stream carries, fresh by sequence number per stream), counted per stream,
//! and handed to a [`RecordSink`] (the shells' Rerun recording). The shell feeds it from one zenoh
//! subscriber to `hwlv/<robot>/*/*/log`.
//!
//! Writing is batched: every `logger.batch_ticks` ticks of ground truth the recorder sends its
//! columns and the counts so far, and waits until the file has them. A SIGKILL loses at most
//! that batch; SIGINT and SIGTERM flush and close the file.

use std::collections::BTreeMap;

use hwlv_protocol as proto;

/// Where the logger core writes what it accepted: per-tick streams are gathered and written in
/// batches (`batch_full`, then `counts` and `flush`), the planner's status at once.
pub trait RecordSink {
    type Error: std::fmt::Display;
    fn truth(&mut self, t: &proto::GroundTruth);
    fn readings(&mut self, r: &proto::SensorReadings);
    fn sensing(&mut self, s: &proto::SensingState);
    fn status(&mut self, s: &proto::PlannerStatus) -> Result<(), Self::Error>;
    /// Whether a batch of ticks is gathered and due to be written.
    fn batch_full(&self) -> bool;
    /// What was received per stream and refused or dropped, as of `sim_time_ns` (cumulative).
    fn counts(
        &mut self,
        sim_time_ns: u64,
        received: &BTreeMap<String, u64>,
        refused: u64,
    ) -> Result<(), Self::Error>;
    fn flush(&mut self) -> Result<(), Self::Error>;
    /// Writes what is gathered and closes the recording.
    fn finish(self) -> Result<(), Self::Error>;
}

/// A sink that records nothing: the logger only counts.
#[derive(Clone, Copy, Debug, Default)]
pub struct CountOnly;

impl RecordSink for CountOnly {
    type Error = std::convert::Infallible;
    fn truth(&mut self, _: &proto::GroundTruth) {}
    fn readings(&mut self, _: &proto::SensorReadings) {}
    fn sensing(&mut self, _: &proto::SensingState) {}
    fn status(&mut self, _: &proto::PlannerStatus) -> Result<(), Self::Error> {
        Ok(())
    }
    fn batch_full(&self) -> bool {
        false
    }
    fn counts(&mut self, _: u64, _: &BTreeMap<String, u64>, _: u64) -> Result<(), Self::Error> {
        Ok(())
    }
    fn flush(&mut self) -> Result<(), Self::Error> {
        Ok(())
    }
    fn finish(self) -> Result<(), Self::Error> {
        Ok(())
    }
}

/// What the logger received per stream: messages accepted for this robot, payloads it refused
/// (not a frame of this protocol version, another robot, or a kind its key does not carry),
/// and messages dropped as stale or duplicate.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct LoggerCounts {
    pub received: BTreeMap<String, u64>,
    pub refused: u64,
    pub dropped: u64,
    /// The recording's first write error (with the file and the OS's reason): the recording
    /// stops there, incomplete, and the counting goes on.
    pub recording_error: Option<String>,
}

impl LoggerCounts {
    /// Messages received on one stream.
    pub fn of(&self, stream: proto::Stream) -> u64 {
        self.received.get(stream.suffix()).copied().unwrap_or(0)
    }
}

/// The logger core.
pub struct Logger<R: RecordSink> {
    inbox: crate::inbox::Inbox,
    counts: LoggerCounts,
    recorder: Option<R>,
    /// Whether a write failed; recording stops there, counting goes on.
    failed: bool,
    last_sim_time_ns: u64,
    /// Log batches refused whole (also counted in `counts.refused`).
    batches_refused: u64,
}

impl<R: RecordSink> Logger<R> {
    /// A logger that counts, and records when given a recorder.
    pub fn new(robot: proto::RobotId, recorder: Option<R>) -> Logger<R> {
        Logger {
            inbox: crate::inbox::Inbox::new("logger", &robot),
            counts: LoggerCounts::default(),
            recorder,
            failed: false,
            last_sim_time_ns: 0,
            batches_refused: 0,
        }
    }

    /// The robot it records.
    pub fn robot(&self) -> &proto::RobotId {
        self.inbox.robot()
    }

    /// What was counted so far.
    pub fn counts(&self) -> &LoggerCounts {
        &self.counts
    }

    /// One log batch received on `key` (a stream's [log key](proto::Stream::log_key)): each
    /// of its frames as if received on the stream's own key, in order. A batch that is not one
    /// (malformed, or on a key that is no stream's log key of this robot) is refused whole,
    /// counted once, and the first is reported.
    pub fn on_batch(&mut self, key: &str, bytes: &[u8]) {
        let stream = match proto::Stream::parse_log_key(key) {
            Some((robot, stream)) if &robot == self.robot() => stream,
            _ => {
                let why = format!("{key} is no log key of {}", self.robot());
                self.refuse_batch(|| why);
                return;
            }
        };
        match proto::batch_frames(bytes) {
            Ok(frames) => {
                for frame in frames {
                    self.on_frame(stream, frame);
                }
            }
            Err(e) => self.refuse_batch(|| format!("{key}: {e}")),
        }
    }

    fn refuse_batch(&mut self, why: impl FnOnce() -> String) {
        if self.batches_refused == 0 {
            eprintln!(
                "logger: refused a log batch ({}); later ones are only counted",
                why()
            );
        }
        self.batches_refused += 1;
        self.counts.refused += 1;
    }

    /// One payload received on `key`. Keys of the robot that are no stream of the protocol
    /// (liveliness tokens, say) are ignored.
    pub fn on_payload(&mut self, key: &str, bytes: &[u8]) {
        if let Some(&stream) = proto::Stream::ALL
            .iter()
            .find(|s| key.ends_with(s.suffix()))
        {
            self.on_frame(stream, bytes);
        }
    }

    /// One frame of `stream`.
    fn on_frame(&mut self, stream: proto::Stream, bytes: &[u8]) {
        let msg = match self.inbox.receive(stream, bytes) {
            crate::inbox::Received::Fresh(m) => m,
            crate::inbox::Received::Refused => {
                self.counts.refused += 1;
                return;
            }
            // The lockstep clock's machinery, no data.
            crate::inbox::Received::Barrier(_) => return,
            crate::inbox::Received::Dropped => {
                self.counts.dropped += 1;
                return;
            }
        };
        *self
            .counts
            .received
            .entry(stream.suffix().to_string())
            .or_default() += 1;
        self.last_sim_time_ns = self.last_sim_time_ns.max(msg.header().sim_time_ns);
        if self.failed {
            return;
        }
        if let Err(e) = self.record(&msg) {
            self.fail(e);
        }
    }

    /// The first write error: said at once, kept for the counts, and the recording stops.
    fn fail(&mut self, e: R::Error) {
        eprintln!(
            "logger: at {:.3} s of sim time: {e}; the recording stops here, incomplete, and the \
             run goes on",
            self.last_sim_time_ns as f64 * 1e-9
        );
        self.failed = true;
        self.counts.recording_error = Some(e.to_string());
    }

    fn record(&mut self, msg: &proto::Message) -> Result<(), R::Error> {
        let Some(rec) = self.recorder.as_mut() else {
            return Ok(());
        };
        match msg {
            proto::Message::GroundTruth(t) => {
                rec.truth(t);
                if rec.batch_full() {
                    rec.counts(
                        self.last_sim_time_ns,
                        &self.counts.received,
                        self.counts.refused + self.counts.dropped,
                    )?;
                    rec.flush()?;
                }
            }
            proto::Message::SensorReadings(r) => rec.readings(r),
            proto::Message::SensingState(s) => rec.sensing(s),
            proto::Message::PlannerStatus(s) => rec.status(s)?,
            // Joint targets and leg commands are counted; the plots show their effects.
            proto::Message::JointTargets(_)
            | proto::Message::LegCommands(_)
            | proto::Message::Barrier(_) => {}
        }
        Ok(())
    }

    /// Writes the final counts, flushes and closes the recording. Returns the counts, with the
    /// recording's first write error if there was one.
    pub fn finish(mut self) -> LoggerCounts {
        if let Some(mut rec) = self.recorder.take().filter(|_| !self.failed) {
            let refused = self.counts.refused + self.counts.dropped;
            let closed = rec
                .counts(self.last_sim_time_ns, &self.counts.received, refused)
                .and_then(|()| rec.finish());
            if let Err(e) = closed {
                self.fail(e);
            }
        }
        self.counts
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    /// A planner status of `robot`, number `seq`, encoded.
    fn status_frame(robot: &proto::RobotId, seq: u64) -> Vec<u8> {
        proto::encode(&proto::Message::PlannerStatus(proto::PlannerStatus {
            header: proto::Header::new(robot.clone(), seq, seq * 1_000_000),
            phase: proto::Phase::Driving,
            lifted_leg: None,
            legs_climbed: 0,
            support_polygon_m: vec![],
            target_cop_m: None,
            measured_cop_m: None,
            mos_m: None,
            event: None,
        }))
    }

    #[test]
    fn counts_refuses_and_drops() {
        let robot = proto::RobotId::new("hwlv1").unwrap();
        let mut logger = Logger::<CountOnly>::new(robot.clone(), None);
        let status = |seq| status_frame(&robot, seq);
        let key = proto::Stream::PlannerStatus.key(&robot);
        logger.on_payload(&key, &status(1));
        logger.on_payload(&key, &status(2));
        logger.on_payload(&key, &status(2)); // duplicate
        logger.on_payload(&key, &status(1)); // stale
        logger.on_payload(&key, b"not a frame");
        // A status on the truth key is not what that key carries.
        logger.on_payload(&proto::Stream::PlantTruth.key(&robot), &status(3));
        logger.on_payload("hwlv/hwlv1/alive/planner", b"");
        let c = logger.finish();
        assert_eq!(c.of(proto::Stream::PlannerStatus), 2);
        assert_eq!(c.dropped, 2);
        assert_eq!(c.refused, 2);
    }

    #[test]
    fn a_log_batch_counts_as_its_frames_sent_one_by_one() {
        let robot = proto::RobotId::new("hwlv1").unwrap();
        let barrier = |seq| {
            proto::encode(&proto::Message::Barrier(proto::Barrier {
                header: proto::Header::new(robot.clone(), seq, seq * 1_000_000),
            }))
        };
        let status = |seq| status_frame(&robot, seq);
        let mut w = proto::LogBatchWriter::new();
        for f in [
            status(1),
            status(2),
            status(2),
            b"corrupt".to_vec(),
            status(3),
        ] {
            w.push(&f);
        }
        let batch = w.take().unwrap();
        let key = proto::Stream::PlannerStatus.log_key(&robot);
        let mut logger = Logger::<CountOnly>::new(robot.clone(), None);
        logger.on_batch(&key, &batch);
        // A malformed batch, one of another robot and one on a stream's own key: refused whole.
        logger.on_batch(&key, &batch[..batch.len() - 1]);
        let other = proto::RobotId::new("hwlv2").unwrap();
        logger.on_batch(&proto::Stream::PlannerStatus.log_key(&other), &batch);
        logger.on_batch(&proto::Stream::PlannerStatus.key(&robot), &batch);
        // A barrier has no business in a log: refused, as on any key but the loop's.
        w.push(&barrier(4));
        logger.on_batch(&key, &w.take().unwrap());
        let c = logger.finish();
        assert_eq!(c.of(proto::Stream::PlannerStatus), 3);
        assert_eq!(c.dropped, 1);
        assert_eq!((c.refused, c.received.len()), (1 + 3 + 1, 1));
    }
}
