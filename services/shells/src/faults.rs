//! Fault injection between the services and zenoh: per stream, drop messages at random or in
//! outages, send them twice, corrupt a byte, delay them (with jitter), or hold one back behind
//! the next (reordering). Every decision is a function of the seed, the
//! stream and the sim time the message is about (no clock, no shared random state; sequence
//! numbers would not do: how many messages a service sent while the others came up depends on
//! timing), so a lockstep run with faults is reproducible and the services of one run, in one
//! process or in several, agree on it. Messages of sim time 0 (the plant republishes its first
//! reading until the loop answers) are told apart by their sequence numbers.
//!
//! The lockstep plant's barriers ([`proto::Barrier`]) pass untouched: they are the simulated
//! clock's machinery, not the robot's messages, and stand for what a network simulator knows of
//! its own losses (that nothing more is on its way).
//!
//! A fault file (TOML), for `hwlv climb --faults FILE`:
//!
//! ```toml
//! seed = 7
//! [[rule]]
//! stream = "plant/sensors"   # a stream's key under hwlv/<robot>/, or "*" for all
//! drop = 0.2                 # probability that a message is not sent
//! duplicate = 0.0            # probability that it is sent twice
//! corrupt = 0.0              # probability that one of its bytes is flipped
//! outages = [[12.0, 0.3]]    # [start, duration] in sim time, s: nothing is sent
//! delay_ms = 0.0             # every message held this long (sim time) before it is sent
//! jitter_ms = 0.0            # and a further uniform [0, jitter) (messages may overtake)
//! reorder = 0.0              # probability that it is held back and sent after the next one
//! ```
//!
//! `reorder` and a delay on one stream are refused together: jitter reorders already.
//!
//! Delays are in sim time, and a held message goes out with the first message of its stream
//! published at or after its release (before it), so a delay takes effect at the granularity of
//! the stream's period (the control rate for the loop's streams). In lockstep the loop waits for
//! nothing that is held: a delayed message on the loop's path costs the ticks it is late for, and
//! arrives after the loop moved on (the receiver takes it if nothing newer came first, and drops
//! it as stale otherwise). A delayed message a newer one overtook, or one held behind the next,
//! is what reordering means on the wire. Start-up messages (sim time 0) are never held: the
//! loop answers them before its stream says anything more.

use std::sync::atomic::{AtomicU64, Ordering};

use serde::Deserialize;

use hwlv_protocol as proto;

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct FileRule {
    stream: String,
    #[serde(default)]
    drop: f64,
    #[serde(default)]
    duplicate: f64,
    #[serde(default)]
    corrupt: f64,
    #[serde(default)]
    outages: Vec<[f64; 2]>,
    #[serde(default)]
    delay_ms: f64,
    #[serde(default)]
    jitter_ms: f64,
    #[serde(default)]
    reorder: f64,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct FaultFile {
    seed: u64,
    #[serde(default)]
    rule: Vec<FileRule>,
}

/// The faults of one stream.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct StreamFaults {
    pub drop: f64,
    pub duplicate: f64,
    pub corrupt: f64,
    /// `[start, end)` in sim time, ns.
    pub outages_ns: Vec<(u64, u64)>,
    /// Every message held this long (sim time), ns.
    pub delay_ns: u64,
    /// And a further uniform `[0, jitter)`, ns.
    pub jitter_ns: u64,
    /// Probability that a message is held back behind the next one of its stream.
    pub reorder: f64,
}

/// What the layer did, per stream (in [`proto::Stream::ALL`] order).
#[derive(Debug, Default)]
pub struct FaultCounters {
    dropped: [AtomicU64; 6],
    duplicated: [AtomicU64; 6],
    corrupted: [AtomicU64; 6],
    delayed: [AtomicU64; 6],
    reordered: [AtomicU64; 6],
}

/// A snapshot of [`FaultCounters`] for one stream.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct FaultCount {
    pub dropped: u64,
    pub duplicated: u64,
    pub corrupted: u64,
    /// Messages held for a delay (fixed or jitter) before they were sent.
    pub delayed: u64,
    /// Messages held back behind the next one of their stream.
    pub reordered: u64,
}

/// What a stream's outlet holds back for later ([`Faults::apply`]): one per publisher.
#[derive(Debug, Default)]
pub struct Held {
    /// Delayed, soonest first: release sim time (ns), order of arrival, payload.
    delayed: std::collections::BinaryHeap<std::cmp::Reverse<(u64, u64, Vec<u8>)>>,
    /// To go out right after the next message of the stream.
    behind_next: Vec<Vec<u8>>,
    arrivals: u64,
}

impl Held {
    /// Messages held now.
    pub fn len(&self) -> usize {
        self.delayed.len() + self.behind_next.len()
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// A seeded fault plan for every stream of a robot.
#[derive(Debug, Default)]
pub struct Faults {
    seed: u64,
    streams: [StreamFaults; 6],
    counters: FaultCounters,
}

fn stream_index(s: proto::Stream) -> usize {
    proto::Stream::ALL
        .iter()
        .position(|x| *x == s)
        .unwrap_or_default()
}

/// SplitMix64: a well-mixed 64-bit hash of one word.
fn mix(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9e37_79b9_7f4a_7c15);
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

impl Faults {
    /// Parses a fault file; `origin` names it in errors.
    pub fn from_toml(text: &str, origin: &str) -> Result<Faults, String> {
        let file: FaultFile = toml::from_str(text).map_err(|e| format!("{origin}: {e}"))?;
        let mut f = Faults::default().with_seed(file.seed);
        for (n, r) in file.rule.iter().enumerate() {
            f.add_rule(
                r,
                &format!("{origin}: rule {} (stream {:?})", n + 1, r.stream),
            )?;
        }
        Ok(f)
    }

    /// The same faults under another seed.
    pub fn with_seed(self, seed: u64) -> Faults {
        Faults { seed, ..self }
    }

    /// Adds a rule given on the command line: `STREAM:KEY=VALUE,...`, with the keys of a fault
    /// file's rule, and an outage as `outage=START+DURATION` (s; repeatable).
    pub fn add_rule_arg(&mut self, arg: &str) -> Result<(), String> {
        let at = format!("--fault {arg:?}");
        let (stream, settings) = arg.rsplit_once(':').ok_or_else(|| {
            format!("{at}: expected STREAM:KEY=VALUE,... (e.g. plant/sensors:drop=0.2)")
        })?;
        let mut text = format!("stream = {stream:?}\n");
        let mut outages = Vec::new();
        for kv in settings.split(',').filter(|kv| !kv.trim().is_empty()) {
            let (k, v) = kv
                .split_once('=')
                .ok_or_else(|| format!("{at}: {kv:?} is not KEY=VALUE"))?;
            let (k, v) = (k.trim(), v.trim());
            if k == "outage" {
                let (start, dur) = v
                    .split_once('+')
                    .ok_or_else(|| format!("{at}: outage={v} is not START+DURATION (s)"))?;
                let num = |x: &str| {
                    x.trim()
                        .parse::<f64>()
                        .map_err(|_| format!("{at}: outage={v}: {x:?} is not a number"))
                };
                outages.push(format!("[{:?}, {:?}]", num(start)?, num(dur)?));
            } else {
                let num: f64 = v
                    .parse()
                    .map_err(|_| format!("{at}: {k}={v}: {v:?} is not a number"))?;
                text.push_str(&format!("{k} = {num:?}\n"));
            }
        }
        if !outages.is_empty() {
            text.push_str(&format!("outages = [{}]\n", outages.join(", ")));
        }
        let rule: FileRule = toml::from_str(&text).map_err(|e| format!("{at}: {e}"))?;
        self.add_rule(&rule, &at)
    }

    /// Applies one rule to its streams; `at` names it in errors.
    fn add_rule(&mut self, r: &FileRule, at: &str) -> Result<(), String> {
        let targets: Vec<usize> = if r.stream == "*" {
            (0..6).collect()
        } else {
            match proto::Stream::ALL
                .iter()
                .position(|s| s.suffix() == r.stream)
            {
                Some(i) => vec![i],
                None => {
                    let known: Vec<&str> = proto::Stream::ALL.iter().map(|s| s.suffix()).collect();
                    return Err(format!(
                        "{at}: no such stream; the streams are {} (or \"*\")",
                        known.join(", ")
                    ));
                }
            }
        };
        for (name, p) in [
            ("drop", r.drop),
            ("duplicate", r.duplicate),
            ("corrupt", r.corrupt),
            ("reorder", r.reorder),
        ] {
            if !(0.0..=1.0).contains(&p) {
                return Err(format!("{at}: {name} = {p} is not a probability in [0, 1]"));
            }
        }
        // At most a minute: a longer delay is an outage.
        for (name, ms) in [("delay_ms", r.delay_ms), ("jitter_ms", r.jitter_ms)] {
            if !(ms.is_finite() && (0.0..=60_000.0).contains(&ms)) {
                return Err(format!(
                    "{at}: {name} = {ms} is not a time in [0, 60000] ms"
                ));
            }
        }
        if r.reorder > 0.0 && (r.delay_ms > 0.0 || r.jitter_ms > 0.0) {
            return Err(format!(
                "{at}: reorder with delay_ms or jitter_ms: a delayed message is not held back \
                 behind the next one as well (jitter reorders already); give one or the other"
            ));
        }
        let ms_ns = |ms: f64| (ms * 1e6).round() as u64;
        let mut outages = Vec::new();
        for [start, dur] in &r.outages {
            if !(start.is_finite() && *start >= 0.0 && dur.is_finite() && *dur > 0.0) {
                return Err(format!(
                    "{at}: outage [{start}, {dur}] needs a start ≥ 0 s and a duration > 0 s"
                ));
            }
            let s = (start * 1e9).round() as u64;
            outages.push((s, s + (dur * 1e9).round() as u64));
        }
        for i in targets {
            let sf = &mut self.streams[i];
            sf.drop = r.drop;
            sf.duplicate = r.duplicate;
            sf.corrupt = r.corrupt;
            sf.outages_ns.extend(outages.iter().copied());
            sf.delay_ns = ms_ns(r.delay_ms);
            sf.jitter_ns = ms_ns(r.jitter_ms);
            sf.reorder = r.reorder;
        }
        Ok(())
    }

    /// Reads and parses a fault file.
    pub fn from_file(path: &std::path::Path) -> Result<Faults, String> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| format!("reading the fault file {}: {e}", path.display()))?;
        Faults::from_toml(&text, &path.display().to_string())
    }

    /// A number in [0, 1) for this stream, message and purpose.
    fn uniform(&self, stream: usize, seq: u64, purpose: u64) -> f64 {
        let h = mix(self.seed ^ mix((stream as u64) << 56 ^ purpose << 48 ^ mix(seq)));
        (h >> 11) as f64 / (1u64 << 53) as f64
    }

    /// The payloads to send now, in order, for one encoded message of `stream` (`seq`, sim time
    /// `t_ns`), given what this stream's outlet holds (`held`): first the delayed messages due
    /// by `t_ns`, then this one (none, once, twice, or with one byte flipped) unless it is itself
    /// delayed or held back, then the message held back behind this one. Counted.
    pub fn apply(
        &self,
        held: &mut Held,
        stream: proto::Stream,
        seq: u64,
        t_ns: u64,
        payload: Vec<u8>,
    ) -> Vec<Vec<u8>> {
        let i = stream_index(stream);
        let sf = &self.streams[i];
        let c = &self.counters;
        // Due: delayed ones whose time has come, in the order of their release.
        let mut out = Vec::new();
        while held
            .delayed
            .peek()
            .is_some_and(|std::cmp::Reverse((at, _, _))| *at <= t_ns)
        {
            if let Some(std::cmp::Reverse((_, _, p))) = held.delayed.pop() {
                out.push(p);
            }
        }
        let behind = std::mem::take(&mut held.behind_next);
        // One message of a stream per sim time, but for the start-up republications.
        let seq = if t_ns == 0 {
            seq
        } else {
            mix(t_ns) ^ 0x7153_0000_0000_0000
        };
        let out_of_service = sf.outages_ns.iter().any(|(a, b)| (*a..*b).contains(&t_ns));
        if out_of_service || self.uniform(i, seq, 1) < sf.drop {
            c.dropped[i].fetch_add(1, Ordering::Relaxed);
            out.extend(behind);
            return out;
        }
        let mut payload = payload;
        if self.uniform(i, seq, 2) < sf.corrupt && !payload.is_empty() {
            let at = (mix(self.seed ^ mix(seq ^ 4)) as usize) % payload.len();
            payload[at] ^= 1 << (mix(seq) % 8);
            c.corrupted[i].fetch_add(1, Ordering::Relaxed);
        }
        let mut these = vec![payload];
        if self.uniform(i, seq, 3) < sf.duplicate {
            c.duplicated[i].fetch_add(1, Ordering::Relaxed);
            these.push(these[0].clone());
        }
        let delay = sf.delay_ns + (self.uniform(i, seq, 5) * sf.jitter_ns as f64) as u64;
        // Start-up messages (sim time 0, republished until the loop answers) are never held:
        // nothing of their stream may come after them until they are answered.
        if t_ns == 0 {
            out.extend(these);
        } else if delay > 0 {
            c.delayed[i].fetch_add(1, Ordering::Relaxed);
            for p in these {
                held.arrivals += 1;
                held.delayed
                    .push(std::cmp::Reverse((t_ns + delay, held.arrivals, p)));
            }
        } else if self.uniform(i, seq, 6) < sf.reorder {
            c.reordered[i].fetch_add(1, Ordering::Relaxed);
            held.behind_next = these;
        } else {
            out.extend(these);
        }
        out.extend(behind);
        out
    }

    /// Whether any fault is configured for `stream`.
    pub fn touches(&self, stream: proto::Stream) -> bool {
        self.streams[stream_index(stream)] != StreamFaults::default()
    }

    /// What the layer did to `stream` so far.
    pub fn count(&self, stream: proto::Stream) -> FaultCount {
        let i = stream_index(stream);
        let c = &self.counters;
        FaultCount {
            dropped: c.dropped[i].load(Ordering::Relaxed),
            duplicated: c.duplicated[i].load(Ordering::Relaxed),
            corrupted: c.corrupted[i].load(Ordering::Relaxed),
            delayed: c.delayed[i].load(Ordering::Relaxed),
            reordered: c.reordered[i].load(Ordering::Relaxed),
        }
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use proto::Stream;

    #[test]
    fn drops_about_the_configured_share_the_same_messages_every_time() {
        let text = "seed = 7\n[[rule]]\nstream = \"plant/sensors\"\ndrop = 0.2\n";
        let a = Faults::from_toml(text, "t").unwrap();
        let b = Faults::from_toml(text, "t").unwrap();
        let sent = |f: &Faults| -> Vec<bool> {
            let mut held = Held::default();
            (0..10_000)
                .map(|seq| {
                    !f.apply(
                        &mut held,
                        Stream::PlantSensors,
                        seq,
                        seq * 1_000_000,
                        vec![1],
                    )
                    .is_empty()
                })
                .collect()
        };
        let (sa, sb) = (sent(&a), sent(&b));
        assert_eq!(sa, sb, "the same seed drops the same messages");
        let dropped = sa.iter().filter(|s| !**s).count();
        assert!((1_800..2_200).contains(&dropped), "{dropped} of 10 000");
        assert_eq!(a.count(Stream::PlantSensors).dropped, dropped as u64);
        // Other streams are untouched.
        assert!(!a.touches(Stream::JointTargets));
        assert_eq!(
            a.apply(&mut Held::default(), Stream::JointTargets, 3, 0, vec![9]),
            vec![vec![9]]
        );
        // Another seed drops other messages.
        let c = Faults::from_toml(&text.replace("seed = 7", "seed = 8"), "t").unwrap();
        assert_ne!(sent(&c), sa);
    }

    #[test]
    fn outages_duplicates_and_corruption() {
        let text = "seed = 1\n[[rule]]\nstream = \"*\"\nduplicate = 1.0\ncorrupt = 1.0\n\
                    outages = [[1.0, 0.3]]\n";
        let f = Faults::from_toml(text, "t").unwrap();
        let s = Stream::JointTargets;
        let mut held = Held::default();
        assert!(
            f.apply(&mut held, s, 1, 1_000_000_000, vec![0; 8])
                .is_empty(),
            "in the outage"
        );
        assert!(f
            .apply(&mut held, s, 2, 1_299_000_000, vec![0; 8])
            .is_empty());
        let out = f.apply(&mut held, s, 3, 1_300_000_000, vec![0; 8]);
        assert_eq!(out.len(), 2, "after it: sent twice");
        assert_eq!(out[0], out[1]);
        assert_eq!(
            out[0].iter().map(|b| b.count_ones()).sum::<u32>(),
            1,
            "one bit flipped"
        );
        assert_eq!(
            f.count(s),
            FaultCount {
                dropped: 2,
                duplicated: 1,
                corrupted: 1,
                ..Default::default()
            }
        );
    }

    /// The messages of a 1 kHz stream, 0..n ms, through `f`: what went out at each publication.
    fn run(f: &Faults, n: u64) -> Vec<Vec<u8>> {
        let mut held = Held::default();
        (1..=n)
            .map(|k| {
                f.apply(
                    &mut held,
                    Stream::SensingState,
                    k,
                    k * 1_000_000,
                    vec![k as u8],
                )
                .concat()
            })
            .collect()
    }

    #[test]
    fn a_delay_sends_each_message_with_the_first_publication_after_it() {
        let f =
            Faults::from_toml("seed = 1\n[[rule]]\nstream = \"*\"\ndelay_ms = 3.0\n", "t").unwrap();
        let out = run(&f, 10);
        // Message k goes out with message k + 3, before it (which is itself held).
        assert!(out[..3].iter().all(|p| p.is_empty()));
        for (k, sent) in out.iter().enumerate().skip(3) {
            assert_eq!(*sent, vec![(k - 2) as u8], "publication {}", k + 1);
        }
        assert_eq!(f.count(Stream::SensingState).delayed, 10);
    }

    #[test]
    fn jitter_and_reordering_overtake_but_lose_nothing_and_repeat() {
        let text = "seed = 3\n[[rule]]\nstream = \"sensing/state\"\njitter_ms = 4.0\n\
                    [[rule]]\nstream = \"plant/sensors\"\nreorder = 0.3\n";
        let f = Faults::from_toml(text, "t").unwrap();
        let order = run(&f, 200).concat();
        // Every message but those still held at the end, each once, some out of order.
        assert!(order.len() > 195, "{}", order.len());
        let mut sorted = order.clone();
        sorted.sort_unstable();
        sorted.dedup();
        assert_eq!(sorted.len(), order.len(), "nothing twice");
        let overtaken = order.windows(2).filter(|w| w[0] > w[1]).count();
        assert!(overtaken > 20, "{overtaken} overtaken");
        assert_eq!(
            run(&f, 200).concat(),
            order,
            "the same seed, the same order"
        );
        // Reordering: a message held back goes out right after the next one.
        let mut held = Held::default();
        let s = Stream::PlantSensors;
        let mut sent = Vec::new();
        for k in 1..=200u64 {
            sent.extend(f.apply(&mut held, s, k, k * 1_000_000, vec![k as u8]));
        }
        let swapped = sent.windows(2).filter(|w| w[0][0] > w[1][0]).count() as u64;
        let c = f.count(s);
        assert!((40..80).contains(&c.reordered), "{c:?}");
        // A run of held-back messages shifts by one each: every swap is a reordered message.
        assert!(
            swapped > 0 && swapped <= c.reordered,
            "{swapped} swaps, {c:?}"
        );
        assert!(sent.len() as u64 >= 199);
    }

    #[test]
    fn rules_on_the_command_line_are_rules_of_a_file() {
        let file = "seed = 9\n[[rule]]\nstream = \"plant/sensors\"\ndrop = 0.2\n\
                    outages = [[1.5, 0.25]]\njitter_ms = 2.0\n";
        let a = Faults::from_toml(file, "f").unwrap();
        let mut b = Faults::default().with_seed(9);
        b.add_rule_arg("plant/sensors:drop=0.2,outage=1.5+0.25,jitter_ms=2")
            .unwrap();
        assert_eq!(a.streams, b.streams);
        b.add_rule_arg("*:reorder=0.1").unwrap();
        assert!(b.touches(Stream::JointTargets));
        assert_eq!(b.streams[stream_index(Stream::JointTargets)].reorder, 0.1);
        let err = |arg: &str| Faults::default().add_rule_arg(arg).unwrap_err();
        for (arg, says) in [
            ("drop=0.2", "STREAM:KEY=VALUE"),
            ("plant/sensors:drop", "not KEY=VALUE"),
            ("plant/sensors:drop=lots", "not a number"),
            ("plant/sensors:drop=2", "not a probability"),
            ("plant/sensors:outage=1", "START+DURATION"),
            ("plant/sensors:dorp=0.1", "dorp"),
            ("plant/nope:drop=0.1", "no such stream"),
        ] {
            let e = err(arg);
            assert!(e.contains(says) && e.contains("--fault"), "{arg}: {e}");
        }
    }

    #[test]
    fn bad_fault_files_name_what_is_wrong() {
        let err = |t: &str| Faults::from_toml(t, "f.toml").unwrap_err();
        assert!(err("seed = 1\n[[rule]]\nstream = \"plant/nope\"\n").contains("no such stream"));
        let e = err("seed = 1\n[[rule]]\nstream = \"*\"\ndrop = 1.5\n");
        assert!(e.contains("rule 1") && e.contains("drop = 1.5"), "{e}");
        let e = err("seed = 1\n[[rule]]\nstream = \"*\"\noutages = [[1.0, 0.0]]\n");
        assert!(e.contains("duration > 0"), "{e}");
        assert!(err("seed = 1\n[[rule]]\nstream = \"*\"\ndorp = 0.1\n").contains("dorp"));
        assert!(err("[[rule]]\nstream = \"*\"\n").contains("seed"));
        let e = err("seed = 1\n[[rule]]\nstream = \"*\"\njitter_ms = -1.0\n");
        assert!(e.contains("jitter_ms = -1"), "{e}");
        let e = err("seed = 1\n[[rule]]\nstream = \"*\"\nreorder = 2.0\n");
        assert!(e.contains("reorder = 2"), "{e}");
        let e = err("seed = 1\n[[rule]]\nstream = \"*\"\nreorder = 0.1\njitter_ms = 2.0\n");
        assert!(e.contains("one or the other"), "{e}");
    }
}
