//! What each publisher gathers for the logger: the frames it sent on its stream, handed over as
//! one log batch ([`proto::LogBatchWriter`]) on the stream's log key every [`LOG_BATCH_SPAN`] of
//! sim time (or [`LOG_BATCH_AGE`] of wall time, or [`LOG_BATCH_BYTES`], whichever comes first).
//!
//! The control loop's messages go on their own keys one by one, as before; the logger takes the
//! same frames a batch at a time, so it costs the loop about 0.3 messages a tick instead of the
//! six it copied (one wire write, one wake-up of the logger's session and one decode of each
//! message of every tick; BENCHMARKS.md, "Settings these figures rest on").

use std::time::{Duration, Instant};

use hwlv_protocol as proto;

/// The sim time one log batch spans at most.
pub const LOG_BATCH_SPAN: Duration = Duration::from_millis(20);

/// The longest wall time a frame waits in a batch: what a live viewer lags at most, also when
/// the stream stalls (the service's task hands over a batch this old on its own).
pub const LOG_BATCH_AGE: Duration = Duration::from_millis(20);

/// A batch is handed over before it grows past this many bytes, so that it travels as one
/// zenoh message (zenoh splits what exceeds its 64 KiB batch into fragments).
pub const LOG_BATCH_BYTES: usize = 48 * 1024;

/// The batch one publisher is gathering, and when it is due.
#[derive(Debug, Default)]
pub struct LogBatcher {
    writer: proto::LogBatchWriter,
    /// The sim time and the instant of the batch's first frame.
    first: Option<(u64, Instant)>,
}

impl LogBatcher {
    /// An empty batcher.
    pub fn new() -> LogBatcher {
        LogBatcher::default()
    }

    /// Adds one frame sent at `now` about `sim_time_ns`; returns the batch when it is due.
    pub fn push(&mut self, frame: &[u8], sim_time_ns: u64, now: Instant) -> Option<Vec<u8>> {
        let (first_ns, _) = *self.first.get_or_insert((sim_time_ns, now));
        self.writer.push(frame);
        let span = Duration::from_nanos(sim_time_ns.saturating_sub(first_ns));
        if span >= LOG_BATCH_SPAN || self.writer.len_bytes() >= LOG_BATCH_BYTES || self.old(now) {
            self.take()
        } else {
            None
        }
    }

    /// The batch, when its first frame has waited [`LOG_BATCH_AGE`] by `now`.
    pub fn take_old(&mut self, now: Instant) -> Option<Vec<u8>> {
        if self.old(now) {
            self.take()
        } else {
            None
        }
    }

    /// Whatever the batch holds (at a stop), or `None` when empty.
    pub fn take(&mut self) -> Option<Vec<u8>> {
        self.first = None;
        self.writer.take()
    }

    fn old(&self, now: Instant) -> bool {
        self.first
            .is_some_and(|(_, at)| now.saturating_duration_since(at) >= LOG_BATCH_AGE)
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    #[test]
    fn a_batch_spans_the_sim_time_and_keeps_every_frame_in_order() {
        let mut b = LogBatcher::new();
        let now = Instant::now();
        let mut batches = Vec::new();
        for tick in 0..65u64 {
            let frame = tick.to_le_bytes();
            if let Some(batch) = b.push(&frame, tick * MS, now) {
                batches.push(batch);
            }
        }
        // Ticks 0-20, 21-41, 42-62; 63 and 64 wait.
        let frames: Vec<Vec<u64>> = batches
            .iter()
            .map(|x| {
                proto::batch_frames(x)
                    .unwrap()
                    .iter()
                    .map(|f| u64::from_le_bytes((*f).try_into().unwrap()))
                    .collect()
            })
            .collect();
        assert_eq!(frames.len(), 3);
        assert_eq!(frames[0], (0..=20).collect::<Vec<_>>());
        assert_eq!(frames[2], (42..=62).collect::<Vec<_>>());
        let rest = proto::batch_frames(&b.take().unwrap()).unwrap().len();
        assert_eq!(rest, 2);
        assert!(b.take().is_none());
    }

    #[test]
    fn a_stalled_stream_hands_over_what_it_has_once_it_is_old() {
        let mut b = LogBatcher::new();
        let t0 = Instant::now();
        assert!(b.take_old(t0 + LOG_BATCH_AGE).is_none(), "nothing to hand");
        assert!(b.push(b"a", 0, t0).is_none());
        assert!(b.take_old(t0 + LOG_BATCH_AGE / 2).is_none());
        let batch = b.take_old(t0 + LOG_BATCH_AGE).unwrap();
        assert_eq!(proto::batch_frames(&batch).unwrap(), vec![&b"a"[..]]);
        // A slow stream (realtime, sim time behind): the age hands it over at the next frame.
        assert!(b.push(b"b", 1, t0).is_none());
        assert!(b.push(b"c", 2, t0 + LOG_BATCH_AGE).is_some());
    }

    #[test]
    fn a_batch_never_grows_past_its_byte_bound() {
        let mut b = LogBatcher::new();
        let now = Instant::now();
        let frame = vec![7u8; 1500];
        let mut sizes = Vec::new();
        for i in 0..100 {
            // The same sim time: only the size bound hands a batch over.
            if let Some(x) = b.push(&frame, 0, now) {
                sizes.push((i, x.len()));
            }
        }
        assert!(!sizes.is_empty());
        assert!(sizes
            .iter()
            .all(|(_, n)| *n >= LOG_BATCH_BYTES && *n < LOG_BATCH_BYTES + 1504));
    }
}
