//! Reading a recording back through the Rerun SDK's own decoder: its duration, entities and
//! their rows, the phases, the least MoS, the peak forces per leg and what the logger received.

use std::collections::BTreeMap;
use std::io::{BufReader, Read};
use std::path::{Path, PathBuf};

use rerun::external::re_log_encoding;
use rerun::external::re_log_types::{LogMsg, StoreKind};
use rerun::log::Chunk;
use serde::Serialize;

use crate::record::{RECEIVED_PREFIX, REFUSED_ENTITY, SIM_TIME_TIMELINE, TICK_TIMELINE};

/// The Rerun version this crate writes and reads: recordings of another minor version are
/// refused (the viewer that opens them is `pip install rerun-sdk==0.36.3`).
pub const RERUN_VERSION: (u8, u8) = (0, 36);

/// Why a file could not be inspected.
#[derive(Debug, thiserror::Error)]
pub enum InspectError {
    #[error("`{path}`: cannot read the file: {reason}")]
    Io { path: PathBuf, reason: String },
    #[error("`{path}` is not a Rerun recording (.rrd): {reason}")]
    NotAnRrd { path: PathBuf, reason: String },
    #[error(
        "`{path}` was written by Rerun {found}; hwlv reads Rerun {}.{} recordings",
        RERUN_VERSION.0,
        RERUN_VERSION.1
    )]
    Version { path: PathBuf, found: String },
    #[error("`{path}` is damaged after byte {at_byte} of {len}: {reason}")]
    Corrupt {
        path: PathBuf,
        at_byte: u64,
        len: u64,
        reason: String,
    },
    #[error(
        "`{path}` is truncated: it ends inside a message, after byte {at_byte} of {len} (a copy \
         cut short, or a writer killed mid-write); `--partial` reads what comes before"
    )]
    Truncated {
        path: PathBuf,
        at_byte: u64,
        len: u64,
    },
    #[error("`{path}` holds no hwlv recording (no data of application `hwlv`)")]
    Empty { path: PathBuf },
}

/// Rows of one entity.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct EntityRows {
    /// Rows on the `tick` timeline.
    pub rows: u64,
    /// Static rows (shapes, names).
    pub static_rows: u64,
}

/// One line of the phase log.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct PhaseLine {
    pub t_s: f64,
    pub text: String,
}

/// Peak sensed forces of one leg, N.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct LegPeaks {
    pub fx_min_n: f64,
    pub fx_max_n: f64,
    pub fz_min_n: f64,
    pub fz_max_n: f64,
}

/// One file of a recording set.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Segment {
    pub path: PathBuf,
    pub bytes: u64,
    /// Its writer closed it (its footer is there).
    pub complete: bool,
    /// The ticks of its first and last rows (`None` for a segment without rows).
    pub first_tick: Option<i64>,
    pub last_tick: Option<i64>,
}

/// What a recording holds: the file named and the segments a restarted logger wrote beside it
/// (`climb.1.rrd`, …), read as one.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Inspection {
    pub path: PathBuf,
    /// Bytes of every segment together.
    pub bytes: u64,
    /// The Rerun version that wrote it.
    pub rerun_version: String,
    /// The writer of the last segment closed it (its footer is there); a recording cut short by
    /// a crash is still readable up to its last complete message, with `complete: false`.
    pub complete: bool,
    /// The files of the set in order, the named one first.
    pub segments: Vec<Segment>,
    /// Ticks no segment holds between the first and the last (a logger's restart), in order.
    pub gaps: Vec<(i64, i64)>,
    /// Sim time from the first to the last row, s.
    pub duration_s: f64,
    /// Ticks from the first to the last row.
    pub first_tick: i64,
    pub last_tick: i64,
    pub entities: BTreeMap<String, EntityRows>,
    pub phases: Vec<PhaseLine>,
    /// The least MoS the planner published, m.
    pub min_mos_m: Option<f64>,
    /// The MoS series the planner published (sim time s, m), in order.
    #[serde(skip)]
    pub mos_series: Vec<(f64, f64)>,
    /// Per leg (entity name `leg1`…), from the `fx` and `fz` plots.
    pub peak_forces: BTreeMap<String, LegPeaks>,
    /// What the logger received per stream (its last count; over a set, each segment's
    /// logger's summed).
    pub received: BTreeMap<String, u64>,
    /// Payloads the logger refused (its last count, summed over the set).
    pub refused: u64,
}

/// The last value of each scalar series, by time, and the full series of a few.
#[derive(Default)]
struct Reader {
    entities: BTreeMap<String, EntityRows>,
    first_tick: Option<i64>,
    last_tick: Option<i64>,
    first_s: Option<f64>,
    last_s: Option<f64>,
    phases: Vec<PhaseLine>,
    mos: Vec<(f64, f64)>,
    peaks: BTreeMap<String, LegPeaks>,
    /// (tick, value) of the latest count per stream, in the segment being read.
    received: BTreeMap<String, (i64, u64)>,
    refused: (i64, u64),
    /// The first and last tick of the segment being read.
    segment_ticks: Option<(i64, i64)>,
}

fn scalar_component() -> rerun::ComponentIdentifier {
    rerun::Scalars::descriptor_scalars().component
}

fn text_component() -> rerun::ComponentIdentifier {
    rerun::TextLog::descriptor_text().component
}

impl Reader {
    fn chunk(&mut self, chunk: &Chunk) {
        let path = chunk.entity_path().to_string();
        let path = path.trim_start_matches('/').to_string();
        let rows = chunk.num_rows() as u64;
        let entry = self.entities.entry(path.clone()).or_default();
        if chunk.is_static() {
            entry.static_rows += rows;
            return;
        }
        let tick_name = rerun::TimelineName::from_static_str(TICK_TIMELINE);
        let time_name = rerun::TimelineName::from_static_str(SIM_TIME_TIMELINE);
        let ticks: Vec<i64> = chunk
            .timelines()
            .get(&tick_name)
            .map(|c| c.times_raw().to_vec())
            .unwrap_or_default();
        if ticks.is_empty() {
            return;
        }
        entry.rows += rows;
        let secs: Vec<f64> = chunk
            .timelines()
            .get(&time_name)
            .map(|c| c.times_raw().iter().map(|ns| *ns as f64 * 1e-9).collect())
            .unwrap_or_default();
        for t in &ticks {
            self.first_tick = Some(self.first_tick.map_or(*t, |f| f.min(*t)));
            self.last_tick = Some(self.last_tick.map_or(*t, |l| l.max(*t)));
            self.segment_ticks = Some(
                self.segment_ticks
                    .map_or((*t, *t), |(f, l)| (f.min(*t), l.max(*t))),
            );
        }
        for s in &secs {
            self.first_s = Some(self.first_s.map_or(*s, |f| f.min(*s)));
            self.last_s = Some(self.last_s.map_or(*s, |l| l.max(*s)));
        }
        let scalars = || -> Vec<f64> {
            chunk
                .iter_slices::<f64>(scalar_component())
                .map(|s| s.first().copied().unwrap_or(f64::NAN))
                .collect()
        };
        let parts: Vec<&str> = path.split('/').collect();
        match parts.as_slice() {
            ["plots", _, "mos"] => {
                for (s, v) in secs.iter().zip(scalars()) {
                    self.mos.push((*s, v));
                }
            }
            ["plots", _, "forces", leg, axis] => {
                let p = self.peaks.entry((*leg).to_string()).or_insert(LegPeaks {
                    fx_min_n: f64::INFINITY,
                    fx_max_n: f64::NEG_INFINITY,
                    fz_min_n: f64::INFINITY,
                    fz_max_n: f64::NEG_INFINITY,
                });
                for v in scalars() {
                    let (lo, hi) = if *axis == "fx" {
                        (&mut p.fx_min_n, &mut p.fx_max_n)
                    } else {
                        (&mut p.fz_min_n, &mut p.fz_max_n)
                    };
                    *lo = lo.min(v);
                    *hi = hi.max(v);
                }
            }
            ["events", _] => {
                for (s, text) in secs
                    .iter()
                    .zip(chunk.iter_slices::<String>(text_component()))
                {
                    for t in text {
                        self.phases.push(PhaseLine {
                            t_s: *s,
                            text: t.to_string(),
                        });
                    }
                }
            }
            _ if path.starts_with(RECEIVED_PREFIX) => {
                let stream = path[RECEIVED_PREFIX.len()..].trim_start_matches('/');
                for (t, v) in ticks.iter().zip(scalars()) {
                    let e = self
                        .received
                        .entry(stream.to_string())
                        .or_insert((i64::MIN, 0));
                    if *t >= e.0 {
                        *e = (*t, v as u64);
                    }
                }
            }
            _ if path == REFUSED_ENTITY => {
                for (t, v) in ticks.iter().zip(scalars()) {
                    if *t >= self.refused.0 {
                        self.refused = (*t, v as u64);
                    }
                }
            }
            _ => {}
        }
    }
}

/// Reads `path`, with the segments beside it, and summarises them as one recording. A file
/// that ends inside a message is an error unless `allow_partial`; one that ends between
/// messages without its footer (its writer was killed) is read, with `complete: false`. A
/// segment before the last was cut short by its logger's restart: it is read up to its last
/// whole message.
pub fn inspect(path: &Path, allow_partial: bool) -> Result<Inspection, InspectError> {
    let mut paths = crate::segments::segment_paths(path);
    if paths.is_empty() {
        paths.push(path.to_owned());
    }
    let mut r = Reader::default();
    let mut segments = Vec::new();
    let mut received: BTreeMap<String, u64> = BTreeMap::new();
    let mut refused = 0;
    let mut rerun_version = String::new();
    let mut recording = None;
    for (i, p) in paths.iter().enumerate() {
        let last = i + 1 == paths.len();
        let (file, len) = open(p)?;
        let mut reader = BufReader::new(file);
        let version = check_header(p, &mut reader)?;
        let (complete, id) = read_segment(p, reader, len, allow_partial || !last, &mut r)?;
        if recording.get_or_insert_with(|| id.clone()) != &id {
            return Err(InspectError::Corrupt {
                path: p.clone(),
                at_byte: 0,
                len,
                reason: format!(
                    "a segment of another recording than `{}` ({id}, not {})",
                    path.display(),
                    recording.unwrap_or_default()
                ),
            });
        }
        rerun_version = version;
        for (k, (_, n)) in std::mem::take(&mut r.received) {
            *received.entry(k).or_default() += n;
        }
        refused += std::mem::take(&mut r.refused).1;
        let ticks = r.segment_ticks.take();
        segments.push(Segment {
            path: p.clone(),
            bytes: len,
            complete,
            first_tick: ticks.map(|t| t.0),
            last_tick: ticks.map(|t| t.1),
        });
    }
    let gaps = segments
        .windows(2)
        .filter_map(|w| match (w[0].last_tick, w[1].first_tick) {
            (Some(a), Some(b)) if b > a + 1 => Some((a + 1, b - 1)),
            _ => None,
        })
        .collect();
    r.mos.sort_by(|a, b| a.0.total_cmp(&b.0));
    Ok(Inspection {
        path: path.to_owned(),
        bytes: segments.iter().map(|s| s.bytes).sum(),
        rerun_version,
        complete: segments.last().is_some_and(|s| s.complete),
        segments,
        gaps,
        duration_s: r.last_s.unwrap_or(0.0) - r.first_s.unwrap_or(0.0),
        first_tick: r.first_tick.unwrap_or(0),
        last_tick: r.last_tick.unwrap_or(0),
        entities: r.entities,
        phases: {
            let mut ph = r.phases;
            ph.sort_by(|a, b| a.t_s.total_cmp(&b.t_s));
            ph
        },
        min_mos_m: r.mos.iter().map(|m| m.1).reduce(f64::min),
        mos_series: r.mos,
        peak_forces: r.peaks,
        received,
        refused,
    })
}

/// The recording id of the hwlv recording in `path` (from its first store info), which the
/// later segments of its set carry too.
pub fn recording_id(path: &Path) -> Result<String, InspectError> {
    let (file, _) = open(path)?;
    let mut reader = BufReader::new(file);
    check_header(path, &mut reader)?;
    let messages =
        re_log_encoding::DecoderApp::decode_eager(reader).map_err(|e| InspectError::NotAnRrd {
            path: path.to_owned(),
            reason: e.to_string(),
        })?;
    for msg in messages {
        let Ok(msg) = msg else { break };
        if let Some(id) = hwlv_recording(&msg) {
            return Ok(id);
        }
    }
    Err(InspectError::Empty {
        path: path.to_owned(),
    })
}

fn open(path: &Path) -> Result<(std::fs::File, u64), InspectError> {
    let file = std::fs::File::open(path).map_err(|e| InspectError::Io {
        path: path.to_owned(),
        reason: e.to_string(),
    })?;
    let len = file.metadata().map(|m| m.len()).unwrap_or(0);
    Ok((file, len))
}

/// The recording id of a store info of an hwlv recording.
fn hwlv_recording(msg: &LogMsg) -> Option<String> {
    match msg {
        LogMsg::SetStoreInfo(info)
            if info.info.store_id.kind() == StoreKind::Recording
                && info.info.application_id().as_str() == crate::record::APP_ID =>
        {
            Some(info.info.store_id.recording_id().as_str().to_string())
        }
        _ => None,
    }
}

/// The stream header: Rerun's magic bytes and the version that wrote the file (read with the
/// SDK's own frame decoder, then the stream is decoded from its start). Returns the version.
fn check_header(
    path: &Path,
    reader: &mut BufReader<std::fs::File>,
) -> Result<String, InspectError> {
    use re_log_encoding::rrd::{CrateVersion, Decodable as _, StreamHeader};
    use std::io::{Seek as _, SeekFrom};
    let not_rrd = |reason: String| InspectError::NotAnRrd {
        path: path.to_owned(),
        reason,
    };
    let mut bytes = [0u8; StreamHeader::ENCODED_SIZE_BYTES];
    reader.read_exact(&mut bytes).map_err(|_| {
        not_rrd(format!(
            "shorter than a stream header ({} bytes)",
            StreamHeader::ENCODED_SIZE_BYTES
        ))
    })?;
    let header = StreamHeader::from_rrd_bytes(&bytes).map_err(|e| not_rrd(e.to_string()))?;
    if header.fourcc != re_log_encoding::rrd::RRD_FOURCC {
        return Err(not_rrd(format!(
            "it starts with {:?}, not Rerun's {:?}",
            String::from_utf8_lossy(&header.fourcc),
            String::from_utf8_lossy(&re_log_encoding::rrd::RRD_FOURCC)
        )));
    }
    let version = CrateVersion::from_bytes(header.version);
    if (version.major, version.minor) != RERUN_VERSION {
        return Err(InspectError::Version {
            path: path.to_owned(),
            found: version.to_string(),
        });
    }
    reader
        .seek(SeekFrom::Start(0))
        .map_err(|e| InspectError::Io {
            path: path.to_owned(),
            reason: e.to_string(),
        })
        .map(|_| version.to_string())
}

/// Reads one segment into `r`: whether its writer closed it, and its recording id.
fn read_segment(
    path: &Path,
    reader: BufReader<impl Read>,
    len: u64,
    allow_partial: bool,
    r: &mut Reader,
) -> Result<(bool, String), InspectError> {
    let p = || path.to_owned();
    let mut messages =
        re_log_encoding::DecoderApp::decode_eager(reader).map_err(|e| InspectError::NotAnRrd {
            path: p(),
            reason: e.to_string(),
        })?;
    let mut recordings = std::collections::HashSet::new();
    let mut id = None;
    #[allow(clippy::while_let_on_iterator)] // the loop reads the decoder's position
    while let Some(msg) = messages.next() {
        let msg = msg.map_err(|e| InspectError::Corrupt {
            path: p(),
            at_byte: messages.num_bytes_processed(),
            len,
            reason: e.to_string(),
        })?;
        match &msg {
            LogMsg::SetStoreInfo(info) => {
                if let Some(rid) = hwlv_recording(&msg) {
                    id.get_or_insert(rid);
                    recordings.insert(info.info.store_id.clone());
                }
            }
            LogMsg::ArrowMsg(store, arrow) => {
                if !recordings.contains(store) {
                    continue;
                }
                let chunk = Chunk::from_arrow_msg(arrow).map_err(|e| InspectError::Corrupt {
                    path: p(),
                    at_byte: messages.num_bytes_processed(),
                    len,
                    reason: e.to_string(),
                })?;
                r.chunk(&chunk);
            }
            LogMsg::BlueprintActivationCommand(_) => {}
        }
    }
    let Some(id) = id else {
        return Err(InspectError::Empty { path: p() });
    };
    let processed = messages.num_bytes_processed();
    let complete = messages
        .rrd_manifests()
        .map(|m| !m.is_empty())
        .unwrap_or(false);
    if processed < len {
        if complete {
            return Err(InspectError::Corrupt {
                path: p(),
                at_byte: processed,
                len,
                reason: "trailing bytes after the recording's footer".into(),
            });
        }
        if !allow_partial {
            return Err(InspectError::Truncated {
                path: p(),
                at_byte: processed,
                len,
            });
        }
    }
    Ok((complete, id))
}
