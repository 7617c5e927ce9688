//! What a receiver accepts: a frame of this protocol version, for its robot, of the kind its
//! stream carries, newer than the last one taken from that stream and no further ahead of it
//! than the protocol's bounds. Everything else is refused (counted by kind, reported once per
//! kind) or dropped as a duplicate or stale (counted).
//!
//! A bad payload (corrupted bytes, another protocol version, a NaN or out-of-range field, a
//! message for another robot, the wrong message on a key) must never panic a service or reach a
//! core, and a flood of them must not flood the log: the first of each kind is reported with the
//! key and the decoder's reason, the rest are only counted.

use std::collections::BTreeMap;

use hwlv_protocol as proto;

/// Refused payloads by kind (see [`Refusals::KINDS`]).
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct Refusals {
    counts: BTreeMap<&'static str, u64>,
}

impl Refusals {
    /// The kinds of refusal, as counted and reported.
    pub const KINDS: [&'static str; 10] = [
        "not an hwlv frame",
        "another protocol version",
        "corrupted frame (checksum)",
        "unknown message kind",
        "NaN or infinite field",
        "malformed frame",
        "another robot",
        "wrong message for the key",
        "sequence or sim time jump",
        "sim time backwards",
    ];

    /// All refusals.
    pub fn total(&self) -> u64 {
        self.counts.values().sum()
    }

    /// Refusals of one kind (one of [`Refusals::KINDS`]).
    pub fn of(&self, kind: &str) -> u64 {
        self.counts.get(kind).copied().unwrap_or(0)
    }

    /// The kinds seen, with their counts, in [`Refusals::KINDS`] order.
    pub fn by_kind(&self) -> Vec<(&'static str, u64)> {
        Self::KINDS
            .iter()
            .filter_map(|k| self.counts.get(k).map(|n| (*k, *n)))
            .collect()
    }

    /// Adds another receiver's refusals.
    pub fn merge(&mut self, other: &Refusals) {
        for (k, n) in &other.counts {
            *self.counts.entry(k).or_default() += n;
        }
    }

    /// Counts one; true when it is the first of its kind.
    fn count(&mut self, kind: &'static str) -> bool {
        let n = self.counts.entry(kind).or_default();
        *n += 1;
        *n == 1
    }

    /// One line for a report: `3 another robot, 1 malformed frame`, or `none`.
    pub fn summary(&self) -> String {
        let parts: Vec<String> = self
            .by_kind()
            .iter()
            .map(|(k, n)| format!("{n} {k}"))
            .collect();
        if parts.is_empty() {
            "none".to_string()
        } else {
            parts.join(", ")
        }
    }
}

fn decode_error_kind(e: &proto::DecodeError) -> &'static str {
    use proto::DecodeError as E;
    match e {
        E::BadMagic { .. } => Refusals::KINDS[0],
        E::UnsupportedVersion { .. } => Refusals::KINDS[1],
        E::ChecksumMismatch { .. } => Refusals::KINDS[2],
        E::UnknownKind(_) => Refusals::KINDS[3],
        E::NonFinite { .. } => Refusals::KINDS[4],
        _ => Refusals::KINDS[5],
    }
}

/// What one receiver did with its input: refusals by kind, duplicates and stale messages
/// dropped by sequence number.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct InboxCounts {
    pub refused: Refusals,
    pub duplicate: u64,
    pub stale: u64,
}

impl InboxCounts {
    /// Duplicates and stale messages.
    pub fn dropped(&self) -> u64 {
        self.duplicate + self.stale
    }

    /// One line for a report: `refused inputs: …; dropped N duplicates and M stale`.
    pub fn summary(&self) -> String {
        format!(
            "refused inputs: {}; dropped {} duplicates and {} stale",
            self.refused.summary(),
            self.duplicate,
            self.stale
        )
    }

    /// Adds another receiver's counts.
    pub fn merge(&mut self, other: &InboxCounts) {
        self.refused.merge(&other.refused);
        self.duplicate += other.duplicate;
        self.stale += other.stale;
    }
}

/// What became of one payload.
// The large variant is the common one (every tick): boxing it would allocate per message.
#[allow(clippy::large_enum_variant)]
#[derive(Clone, Debug, PartialEq)]
pub enum Received {
    /// A fresh message (or one after a gap): use it.
    Fresh(proto::Message),
    /// Not a valid message for this stream and robot.
    Refused,
    /// A duplicate or an older message than the last one taken.
    Dropped,
    /// The lockstep plant's barrier: everything sent before it on this key has arrived (no
    /// sequence filter: a barrier carries no data).
    Barrier(proto::Barrier),
}

/// One service's receiving side: decodes what arrives for `robot`, refuses the rest, and keeps
/// one sequence filter per stream.
#[derive(Clone, Debug)]
pub struct Inbox {
    service: &'static str,
    robot: proto::RobotId,
    refusals: Refusals,
    filters: BTreeMap<proto::Stream, proto::SeqFilter>,
    reports: Vec<String>,
    quiet: bool,
}

impl Inbox {
    /// The receiving side of `service` (its name in reports) for `robot`; reports go to stderr.
    pub fn new(service: &'static str, robot: &proto::RobotId) -> Inbox {
        Inbox {
            service,
            robot: robot.clone(),
            refusals: Refusals::default(),
            filters: BTreeMap::new(),
            reports: Vec::new(),
            quiet: false,
        }
    }

    /// The same, keeping its reports without printing them (tests, benchmarks).
    pub fn quiet(service: &'static str, robot: &proto::RobotId) -> Inbox {
        Inbox {
            quiet: true,
            ..Inbox::new(service, robot)
        }
    }

    /// The message in `bytes`, received on `stream`'s key, if it is a valid frame for this
    /// robot of the kind the stream carries; otherwise `None`, counted and (the first time of
    /// its kind) reported.
    pub fn accept(&mut self, stream: proto::Stream, bytes: &[u8]) -> Option<proto::Message> {
        let refusal = match proto::decode(bytes) {
            Err(e) => (decode_error_kind(&e), e.to_string()),
            Ok(m) if m.header().robot != self.robot => (
                Refusals::KINDS[6],
                format!("a message for robot {:?}", m.header().robot.as_str()),
            ),
            Ok(m) if m.kind() == proto::MessageKind::Barrier && stream.carries_barriers() => {
                return Some(m)
            }
            Ok(m) if m.kind() != stream.kind() => (
                Refusals::KINDS[7],
                format!("{} where {} belong", m.kind(), stream.kind()),
            ),
            Ok(m) => return Some(m),
        };
        let (kind, why) = refusal;
        self.refuse(stream, kind, &why);
        None
    }

    /// Counts a refusal of `kind`, and reports the first of its kind.
    fn refuse(&mut self, stream: proto::Stream, kind: &'static str, why: &str) {
        if self.refusals.count(kind) {
            let line = format!(
                "hwlv {}: refused a payload on {}: {why} (further refusals of this kind are \
                 counted, not reported)",
                self.service,
                stream.key(&self.robot)
            );
            if !self.quiet {
                eprintln!("{line}");
            }
            self.reports.push(line);
        }
    }

    /// [`Inbox::accept`], then the stream's sequence filter: a duplicate or stale message is
    /// dropped and counted. A barrier, on a key of the loop, passes without the filter.
    pub fn receive(&mut self, stream: proto::Stream, bytes: &[u8]) -> Received {
        let Some(m) = self.accept(stream, bytes) else {
            return Received::Refused;
        };
        if let proto::Message::Barrier(b) = m {
            return Received::Barrier(b);
        }
        let filter = self.filters.entry(stream).or_default();
        let last = filter.last_seq().unwrap_or(0);
        match filter.accept(m.header()) {
            proto::Verdict::Fresh | proto::Verdict::Gap { .. } => Received::Fresh(m),
            proto::Verdict::Duplicate | proto::Verdict::Stale => Received::Dropped,
            proto::Verdict::Jump {
                seq_ahead,
                time_ahead_ns,
            } => {
                let why = format!(
                    "seq {} is {seq_ahead} ahead of the last taken ({last}), sim time {:.3} s \
                     ahead (at most {} and {} s): refused, not adopted",
                    m.header().seq,
                    time_ahead_ns as f64 * 1e-9,
                    proto::MAX_SEQ_JUMP,
                    proto::MAX_SIM_TIME_JUMP_NS / 1_000_000_000
                );
                self.refuse(stream, Refusals::KINDS[8], &why);
                Received::Refused
            }
            proto::Verdict::TimeBackwards { behind_ns } => {
                let why = format!(
                    "seq {} is newer than the last taken ({last}) but its sim time is {:.3} s \
                     older",
                    m.header().seq,
                    behind_ns as f64 * 1e-9
                );
                self.refuse(stream, Refusals::KINDS[9], &why);
                Received::Refused
            }
        }
    }

    /// The fresh message in `bytes`, or `None` ([`Inbox::receive`]).
    pub fn fresh(&mut self, stream: proto::Stream, bytes: &[u8]) -> Option<proto::Message> {
        match self.receive(stream, bytes) {
            Received::Fresh(m) => Some(m),
            _ => None,
        }
    }

    /// The robot whose messages it takes.
    pub fn robot(&self) -> &proto::RobotId {
        &self.robot
    }

    /// What was refused so far.
    pub fn refusals(&self) -> &Refusals {
        &self.refusals
    }

    /// Refusals and drops so far, over every stream.
    pub fn counts(&self) -> InboxCounts {
        let mut c = InboxCounts {
            refused: self.refusals.clone(),
            ..Default::default()
        };
        for f in self.filters.values() {
            c.duplicate += f.counts().duplicate;
            c.stale += f.counts().stale;
        }
        c
    }

    /// The reports made so far (one per kind of refusal).
    pub fn reports(&self) -> &[String] {
        &self.reports
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    fn robot(id: &str) -> proto::RobotId {
        proto::RobotId::new(id.to_string()).unwrap()
    }

    fn targets(id: &str, seq: u64) -> proto::Message {
        proto::Message::JointTargets(proto::JointTargets {
            header: proto::Header::new(robot(id), seq, seq * 1_000_000),
            legs: Default::default(),
        })
    }

    #[test]
    fn a_valid_message_passes_and_each_bad_kind_is_counted_and_reported_once() {
        let mut inbox = Inbox::quiet("plant", &robot("hwlv1"));
        let s = proto::Stream::JointTargets;
        let good = proto::encode(&targets("hwlv1", 1));
        assert_eq!(inbox.accept(s, &good), Some(targets("hwlv1", 1)));

        let mut version = good.clone();
        version[4] ^= 0x7f;
        let mut nan = good.clone();
        // The first f64 of the body: θ1 of leg 1, after the prefix and the header (resealed, so
        // that it is judged on its value).
        let at = good.len() - proto::CHECKSUM_LEN - 4 * (6 * 8 + 1);
        nan[at..at + 8].copy_from_slice(&f64::NAN.to_le_bytes());
        proto::reseal(&mut nan);
        let mut corrupted = good.clone();
        corrupted[at + 3] ^= 0x04;
        let mut short = good[..good.len() - 1].to_vec();
        proto::reseal(&mut short);
        let other = proto::encode(&targets("hwlv2", 2));
        let wrong = proto::encode(&proto::Message::LegCommands(proto::LegCommands {
            header: proto::Header::new(robot("hwlv1"), 3, 0),
            legs: Default::default(),
            source_seq: 0,
        }));
        let bad: [(&[u8], &str); 7] = [
            (b"not a frame at all", "not an hwlv frame"),
            (&version, "another protocol version"),
            (&corrupted, "corrupted frame (checksum)"),
            (&nan, "NaN or infinite field"),
            (&short, "malformed frame"),
            (&other, "another robot"),
            (&wrong, "wrong message for the key"),
        ];
        for _ in 0..3 {
            for (bytes, _) in &bad {
                assert_eq!(inbox.accept(s, bytes), None);
            }
        }
        for (_, kind) in &bad {
            assert_eq!(inbox.refusals().of(kind), 3, "{kind}");
        }
        assert_eq!(inbox.refusals().total(), 21);
        assert_eq!(inbox.reports().len(), 7, "{:#?}", inbox.reports());
        assert!(
            inbox.reports()[0].contains("hwlv/hwlv1/"),
            "{}",
            inbox.reports()[0]
        );
        assert!(
            inbox.reports()[5].contains("\"hwlv2\""),
            "{}",
            inbox.reports()[5]
        );
        // The good one still passes after all that.
        let next = proto::encode(&targets("hwlv1", 4));
        assert!(inbox.accept(s, &next).is_some());
    }

    #[test]
    fn duplicates_and_stale_messages_are_dropped_per_stream_and_counted() {
        let mut inbox = Inbox::quiet("plant", &robot("hwlv1"));
        let s = proto::Stream::JointTargets;
        let at = |seq| proto::encode(&targets("hwlv1", seq));
        assert!(matches!(inbox.receive(s, &at(5)), Received::Fresh(_)));
        assert_eq!(inbox.receive(s, &at(5)), Received::Dropped);
        assert_eq!(inbox.receive(s, &at(3)), Received::Dropped);
        assert!(inbox.fresh(s, &at(7)).is_some(), "a gap is taken");
        assert_eq!(inbox.receive(s, b"junk"), Received::Refused);
        // Another stream has its own numbering.
        let status = proto::Message::LegCommands(proto::LegCommands {
            header: proto::Header::new(robot("hwlv1"), 1, 0),
            legs: Default::default(),
            source_seq: 0,
        });
        assert!(inbox
            .fresh(proto::Stream::LegCommands, &proto::encode(&status))
            .is_some());
        let c = inbox.counts();
        assert_eq!((c.duplicate, c.stale, c.dropped()), (1, 1, 2));
        assert_eq!(c.refused.total(), 1);
    }

    #[test]
    fn a_header_far_ahead_or_back_in_time_is_refused_and_not_adopted() {
        let mut inbox = Inbox::quiet("leg_control", &robot("hwlv1"));
        let s = proto::Stream::JointTargets;
        let at = |seq| proto::encode(&targets("hwlv1", seq));
        assert!(inbox.fresh(s, &at(100)).is_some());
        // A frame a million ticks ahead, as a writer that is not the plant might send.
        assert_eq!(inbox.receive(s, &at(1_000_100)), Received::Refused);
        assert_eq!(inbox.receive(s, &at(1_000_200)), Received::Refused);
        // The genuine stream goes on being taken.
        for seq in 101..110 {
            assert!(inbox.fresh(s, &at(seq)).is_some(), "{seq}");
        }
        let mut back = targets("hwlv1", 110);
        back.header_mut().sim_time_ns = 5_000_000;
        assert_eq!(inbox.receive(s, &proto::encode(&back)), Received::Refused);
        let c = inbox.counts();
        assert_eq!(c.refused.of("sequence or sim time jump"), 2);
        assert_eq!(c.refused.of("sim time backwards"), 1);
        assert_eq!(c.dropped(), 0);
        // Each kind reported once, with the numbers.
        assert_eq!(inbox.reports().len(), 2, "{:?}", inbox.reports());
        assert!(
            inbox.reports()[0].contains("seq 1000100 is 1000000 ahead of the last taken (100)"),
            "{:?}",
            inbox.reports()
        );
    }

    #[test]
    fn refusals_merge_and_summarise() {
        let mut a = Refusals::default();
        a.count("another robot");
        a.count("another robot");
        let mut b = Refusals::default();
        b.count("malformed frame");
        a.merge(&b);
        assert_eq!(a.summary(), "1 malformed frame, 2 another robot");
        assert_eq!(Refusals::default().summary(), "none");
    }
}
