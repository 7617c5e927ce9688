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
    /// Further ahead of the last accepted than [`MAX_SEQ_JUMP`] or [`MAX_SIM_TIME_JUMP_NS`]:
    /// refused, and not adopted, so that one forged or corrupted header cannot make every
    /// genuine message after it stale.
    Jump {
        /// Sequence numbers ahead of the last accepted.
        seq_ahead: u64,
        /// Sim time ahead of the last accepted, ns.
        time_ahead_ns: u64,
    },
    /// A newer sequence number with an older sim time than the last accepted: refused.
    TimeBackwards {
        /// Sim time behind the last accepted, ns.
        behind_ns: u64,
    },
}

/// The furthest a stream may step ahead of its last accepted message in sequence numbers: a
/// minute of plant ticks. A writer comes back from an outage long before (the plant gives up on
/// a service after 30 s without it).
pub const MAX_SEQ_JUMP: u64 = 60_000;
/// The same bound in sim time: a minute, ns.
pub const MAX_SIM_TIME_JUMP_NS: u64 = 60_000_000_000;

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
    /// Messages refused as [`Verdict::Jump`].
    pub jump: u64,
    /// Messages refused as [`Verdict::TimeBackwards`].
    pub time_backwards: u64,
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

/// Tracks the last accepted `seq` (and sim time) of one stream. Pure: no clock, no I/O.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct SeqFilter {
    last: Option<u64>,
    last_sim_time_ns: Option<u64>,
    counts: SeqCounts,
}

impl SeqFilter {
    /// A filter that has accepted nothing yet (the next message is [`Verdict::Fresh`]).
    pub fn new() -> Self {
        Self::default()
    }

    /// Judges `header` against the last accepted sequence number and sim time, and remembers
    /// both if it is accepted.
    pub fn accept(&mut self, header: &Header) -> Verdict {
        self.judge(header.seq, Some(header.sim_time_ns))
    }

    /// [`Self::accept`] on a bare sequence number (no sim time to check).
    pub fn accept_seq(&mut self, seq: u64) -> Verdict {
        self.judge(seq, None)
    }

    fn judge(&mut self, seq: u64, sim_time_ns: Option<u64>) -> Verdict {
        let time_step = match (self.last_sim_time_ns, sim_time_ns) {
            (Some(last), Some(t)) => Some(t as i128 - last as i128),
            _ => None,
        };
        let verdict = match self.last {
            None => Verdict::Fresh,
            Some(last) if seq == last => Verdict::Duplicate,
            Some(last) if seq < last => Verdict::Stale,
            Some(last)
                if seq - last > MAX_SEQ_JUMP
                    || time_step.is_some_and(|d| d > MAX_SIM_TIME_JUMP_NS as i128) =>
            {
                Verdict::Jump {
                    seq_ahead: seq - last,
                    time_ahead_ns: time_step.map_or(0, |d| d.max(0) as u64),
                }
            }
            Some(_) if time_step.is_some_and(|d| d < 0) => Verdict::TimeBackwards {
                behind_ns: time_step.map_or(0, |d| d.unsigned_abs() as u64),
            },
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
            Verdict::Jump { .. } => c.jump += 1,
            Verdict::TimeBackwards { .. } => c.time_backwards += 1,
        }
        if verdict.is_accepted() {
            self.last = Some(seq);
            self.last_sim_time_ns = sim_time_ns.or(self.last_sim_time_ns);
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
        self.last_sim_time_ns = None;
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
                missed: 3,
                jump: 0,
                time_backwards: 0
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
            Verdict::Jump {
                seq_ahead: u64::MAX,
                time_ahead_ns: 0
            }
        );
        assert_eq!(
            f.accept_seq(MAX_SEQ_JUMP),
            Verdict::Gap {
                missed: MAX_SEQ_JUMP - 1
            }
        );
        assert_eq!(f.accept_seq(0), Verdict::Stale);
        let mut f = SeqFilter::new();
        f.accept(&Header::new(
            RobotId::new("r").unwrap(),
            u64::MAX - 1,
            u64::MAX,
        ));
        let h = Header::new(RobotId::new("r").unwrap(), u64::MAX, 0);
        assert_eq!(
            f.accept(&h),
            Verdict::TimeBackwards {
                behind_ns: u64::MAX
            }
        );
    }

    #[test]
    fn a_forged_jump_is_refused_and_the_genuine_stream_goes_on() {
        let mut f = SeqFilter::new();
        assert_eq!(f.accept(&h(100)), Verdict::Fresh);
        // One header a million ticks ahead (a second writer, or a bit flipped in a frame
        // whose checksum was recomputed): refused, and the genuine messages are still fresh.
        assert_eq!(
            f.accept(&h(1_000_100)),
            Verdict::Jump {
                seq_ahead: 1_000_000,
                time_ahead_ns: 1_000_000 * 1_000_000
            }
        );
        assert_eq!(f.accept(&h(101)), Verdict::Fresh);
        // A seq in bounds with a sim time a minute and more ahead, or behind the last.
        let mut late = h(102);
        late.sim_time_ns = 101 * 1_000_000 + MAX_SIM_TIME_JUMP_NS + 1;
        assert!(matches!(f.accept(&late), Verdict::Jump { .. }));
        let mut early = h(102);
        early.sim_time_ns = 100 * 1_000_000;
        assert_eq!(
            f.accept(&early),
            Verdict::TimeBackwards {
                behind_ns: 1_000_000
            }
        );
        assert_eq!(f.accept(&h(102)), Verdict::Fresh);
        // An outage shorter than the bound is a gap, taken.
        assert_eq!(f.accept(&h(30_102)), Verdict::Gap { missed: 29_999 });
        let c = f.counts();
        assert_eq!((c.jump, c.time_backwards, c.fresh, c.gap), (2, 1, 3, 1));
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
