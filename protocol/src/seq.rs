//! Receiver-side sequence filtering: drop stale and duplicate messages, count gaps.
//!
//! The transport does not say when a message was lost or reordered; the `seq` in every
//! [`Header`] does. Use one [`SeqFilter`] per subscribed stream (and per robot, if a
//! subscription spans several).

use serde::{Deserialize, Serialize};

use crate::messages::Header;

/// What [`SeqFilter::accept`] decided about one message.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Verdict {
    /// The first message, or the one right after the last accepted: use it.
    Fresh,
    /// Same `seq` as the last accepted: drop it.
    Duplicate,
    /// Older than the last accepted: drop it.
    Stale,
    /// Newer than expected: use it, but `missed` messages in between never arrived (yet).
    Gap {
        /// Number of sequence numbers skipped.
        missed: u64,
    },
}

impl Verdict {
    /// `true` for [`Verdict::Fresh`] and [`Verdict::Gap`]: the message is to be used.
    pub fn is_accepted(self) -> bool {
        matches!(self, Verdict::Fresh | Verdict::Gap { .. })
    }
}

/// How many messages got each verdict since the filter was created (not cleared by
/// [`SeqFilter::reset`]).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub struct SeqCounts {
    /// Messages judged [`Verdict::Fresh`].
    pub fresh: u64,
    /// Messages judged [`Verdict::Duplicate`].
    pub duplicate: u64,
    /// Messages judged [`Verdict::Stale`].
    pub stale: u64,
    /// Messages judged [`Verdict::Gap`] (accepted after a gap).
    pub gap: u64,
    /// Sum of `missed` over every gap.
    pub missed: u64,
}

impl SeqCounts {
    /// Messages accepted (fresh or after a gap).
    pub fn accepted(&self) -> u64 {
        self.fresh + self.gap
    }

    /// Messages dropped (duplicate or stale).
    pub fn dropped(&self) -> u64 {
        self.duplicate + self.stale
    }
}

/// Tracks the last accepted `seq` of one stream. Pure: no clock, no I/O.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct SeqFilter {
    last: Option<u64>,
    counts: SeqCounts,
}

impl SeqFilter {
    /// A filter that has accepted nothing yet (the next message is [`Verdict::Fresh`]).
    pub fn new() -> Self {
        Self::default()
    }

    /// Judges `header` against the last accepted sequence number, and remembers its `seq` if
    /// it is accepted.
    pub fn accept(&mut self, header: &Header) -> Verdict {
        self.accept_seq(header.seq)
    }

    /// [`Self::accept`] on a bare sequence number.
    pub fn accept_seq(&mut self, seq: u64) -> Verdict {
        let verdict = match self.last {
            None => Verdict::Fresh,
            Some(last) if seq == last => Verdict::Duplicate,
            Some(last) if seq < last => Verdict::Stale,
            Some(last) => match seq - last - 1 {
                0 => Verdict::Fresh,
                missed => Verdict::Gap { missed },
            },
        };
        let c = &mut self.counts;
        match verdict {
            Verdict::Fresh => c.fresh += 1,
            Verdict::Duplicate => c.duplicate += 1,
            Verdict::Stale => c.stale += 1,
            Verdict::Gap { missed } => {
                c.gap += 1;
                c.missed = c.missed.saturating_add(missed);
            }
        }
        if verdict.is_accepted() {
            self.last = Some(seq);
        }
        verdict
    }

    /// The last accepted sequence number, `None` before the first.
    pub fn last_seq(&self) -> Option<u64> {
        self.last
    }

    /// The verdict counters.
    pub fn counts(&self) -> SeqCounts {
        self.counts
    }

    /// Forgets the last accepted `seq` (keeps the counters): call it when the publisher is
    /// known to have restarted (its liveliness token went away and came back), since its
    /// numbering restarts too.
    pub fn reset(&mut self) {
        self.last = None;
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;
    use crate::robot_id::RobotId;

    fn h(seq: u64) -> Header {
        Header::new(RobotId::new("r").unwrap(), seq, seq * 1_000_000)
    }

    #[test]
    fn verdicts() {
        let mut f = SeqFilter::new();
        assert_eq!(f.last_seq(), None);
        assert_eq!(f.accept(&h(5)), Verdict::Fresh);
        assert_eq!(f.accept(&h(6)), Verdict::Fresh);
        assert_eq!(f.accept(&h(6)), Verdict::Duplicate);
        assert_eq!(f.accept(&h(4)), Verdict::Stale);
        assert_eq!(f.accept(&h(10)), Verdict::Gap { missed: 3 });
        assert_eq!(f.accept(&h(8)), Verdict::Stale);
        assert_eq!(f.accept(&h(11)), Verdict::Fresh);
        assert_eq!(f.last_seq(), Some(11));
        assert_eq!(
            f.counts(),
            SeqCounts {
                fresh: 3,
                duplicate: 1,
                stale: 2,
                gap: 1,
                missed: 3
            }
        );
        assert_eq!(f.counts().accepted(), 4);
        assert_eq!(f.counts().dropped(), 3);
    }

    #[test]
    fn extremes_do_not_overflow() {
        let mut f = SeqFilter::new();
        assert_eq!(f.accept_seq(0), Verdict::Fresh);
        assert_eq!(
            f.accept_seq(u64::MAX),
            Verdict::Gap {
                missed: u64::MAX - 1
            }
        );
        assert_eq!(f.accept_seq(u64::MAX), Verdict::Duplicate);
        assert_eq!(f.accept_seq(0), Verdict::Stale);
    }

    #[test]
    fn reset_after_restart() {
        let mut f = SeqFilter::new();
        f.accept_seq(100);
        assert_eq!(f.accept_seq(0), Verdict::Stale);
        f.reset();
        assert_eq!(f.accept_seq(0), Verdict::Fresh);
        assert_eq!(f.counts().fresh, 2);
    }
}
