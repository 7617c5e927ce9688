//! Fault injection between the services and zenoh: per stream, drop messages at random or in
//! outages, send them twice, or corrupt a byte. Every decision is a function of the seed, the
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
//! ```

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
}

/// What the layer did, per stream (in [`proto::Stream::ALL`] order).
#[derive(Debug, Default)]
pub struct FaultCounters {
    dropped: [AtomicU64; 6],
    duplicated: [AtomicU64; 6],
    corrupted: [AtomicU64; 6],
}

/// A snapshot of [`FaultCounters`] for one stream.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct FaultCount {
    pub dropped: u64,
    pub duplicated: u64,
    pub corrupted: u64,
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
        let mut f = Faults {
            seed: file.seed,
            ..Default::default()
        };
        for (n, r) in file.rule.iter().enumerate() {
            let at = format!("{origin}: rule {} (stream {:?})", n + 1, r.stream);
            let targets: Vec<usize> = if r.stream == "*" {
                (0..6).collect()
            } else {
                match proto::Stream::ALL
                    .iter()
                    .position(|s| s.suffix() == r.stream)
                {
                    Some(i) => vec![i],
                    None => {
                        let known: Vec<&str> =
                            proto::Stream::ALL.iter().map(|s| s.suffix()).collect();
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
            ] {
                if !(0.0..=1.0).contains(&p) {
                    return Err(format!("{at}: {name} = {p} is not a probability in [0, 1]"));
                }
            }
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
                let sf = &mut f.streams[i];
                sf.drop = r.drop;
                sf.duplicate = r.duplicate;
                sf.corrupt = r.corrupt;
                sf.outages_ns.extend(outages.iter().copied());
            }
        }
        Ok(f)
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

    /// The payloads to send for one encoded message of `stream` (`seq`, sim time `t_ns`):
    /// none, the payload, it twice, or a copy with one byte flipped. Counted.
    pub fn apply(
        &self,
        stream: proto::Stream,
        seq: u64,
        t_ns: u64,
        payload: Vec<u8>,
    ) -> Vec<Vec<u8>> {
        let i = stream_index(stream);
        let sf = &self.streams[i];
        let c = &self.counters;
        // One message of a stream per sim time, but for the start-up republications.
        let seq = if t_ns == 0 {
            seq
        } else {
            mix(t_ns) ^ 0x7153_0000_0000_0000
        };
        let out_of_service = sf.outages_ns.iter().any(|(a, b)| (*a..*b).contains(&t_ns));
        if out_of_service || self.uniform(i, seq, 1) < sf.drop {
            c.dropped[i].fetch_add(1, Ordering::Relaxed);
            return Vec::new();
        }
        let mut payload = payload;
        if self.uniform(i, seq, 2) < sf.corrupt && !payload.is_empty() {
            let at = (mix(self.seed ^ mix(seq ^ 4)) as usize) % payload.len();
            payload[at] ^= 1 << (mix(seq) % 8);
            c.corrupted[i].fetch_add(1, Ordering::Relaxed);
        }
        if self.uniform(i, seq, 3) < sf.duplicate {
            c.duplicated[i].fetch_add(1, Ordering::Relaxed);
            return vec![payload.clone(), payload];
        }
        vec![payload]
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
            (0..10_000)
                .map(|seq| {
                    !f.apply(Stream::PlantSensors, seq, seq * 1_000_000, vec![1])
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
        assert_eq!(a.apply(Stream::JointTargets, 3, 0, vec![9]), vec![vec![9]]);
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
        assert!(
            f.apply(s, 1, 1_000_000_000, vec![0; 8]).is_empty(),
            "in the outage"
        );
        assert!(f.apply(s, 2, 1_299_000_000, vec![0; 8]).is_empty());
        let out = f.apply(s, 3, 1_300_000_000, vec![0; 8]);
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
                corrupted: 1
            }
        );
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
    }
}
