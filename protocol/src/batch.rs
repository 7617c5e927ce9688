//! The log batch: frames one stream sent, gathered for the logger (layout in
//! `protocol/README.md`, "Log batches").
//!
//! A batch is a 10-byte prefix (`b"HWLB"`, `u16` version = [`PROTOCOL_VERSION`], `u32` number of
//! frames), then each frame as `u32` length and that many bytes, exactly as it was published on
//! its stream's key. The frames are opaque here: a frame the fault layer corrupted is carried as
//! it was sent, and the receiver's [`decode`](crate::decode) refuses it as it would on the
//! stream's own key.

use std::fmt;

use crate::codec::PROTOCOL_VERSION;

/// The first four bytes of every log batch.
pub const BATCH_MAGIC: [u8; 4] = *b"HWLB";

/// Length of the batch prefix (magic, version, frame count), in bytes.
pub const BATCH_PREFIX_LEN: usize = 10;

/// Offset of the `u32` frame count in the prefix.
const COUNT_OFFSET: usize = 6;

/// Builds a log batch in place, one frame at a time (the buffer is reused after [`take`]).
///
/// [`take`]: LogBatchWriter::take
#[derive(Clone, Debug, Default)]
pub struct LogBatchWriter {
    buf: Vec<u8>,
    frames: u32,
}

impl LogBatchWriter {
    /// An empty batch.
    pub fn new() -> LogBatchWriter {
        LogBatchWriter::default()
    }

    /// Appends one frame.
    ///
    /// # Panics
    /// When a frame is longer than `u32::MAX` bytes (no frame of the protocol comes near).
    pub fn push(&mut self, frame: &[u8]) {
        if self.buf.is_empty() {
            self.buf.extend_from_slice(&BATCH_MAGIC);
            self.buf.extend_from_slice(&PROTOCOL_VERSION.to_le_bytes());
            self.buf.extend_from_slice(&0u32.to_le_bytes());
        }
        let len = u32::try_from(frame.len()).expect("a frame longer than 4 GiB");
        self.buf.extend_from_slice(&len.to_le_bytes());
        self.buf.extend_from_slice(frame);
        self.frames += 1;
        self.buf[COUNT_OFFSET..BATCH_PREFIX_LEN].copy_from_slice(&self.frames.to_le_bytes());
    }

    /// Frames in the batch.
    pub fn frames(&self) -> usize {
        self.frames as usize
    }

    /// Whether it holds no frame.
    pub fn is_empty(&self) -> bool {
        self.frames == 0
    }

    /// Bytes the batch takes so far (prefix included).
    pub fn len_bytes(&self) -> usize {
        self.buf.len()
    }

    /// The finished batch, or `None` when empty; the writer starts again empty.
    pub fn take(&mut self) -> Option<Vec<u8>> {
        if self.frames == 0 {
            return None;
        }
        self.frames = 0;
        Some(std::mem::take(&mut self.buf))
    }
}

/// Why [`batch_frames`] refused a log batch. Each names the field, as `log_batch.<field>`.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum BatchError {
    /// The batch does not start with `b"HWLB"` (fewer than four bytes read as what there is).
    BadMagic {
        /// The first bytes found, at most four.
        found: Vec<u8>,
    },
    /// The batch speaks another protocol version.
    UnsupportedVersion {
        /// Version in the batch.
        found: u16,
        /// The only version this build reads.
        supported: u16,
    },
    /// The prefix, or a frame's length or bytes, runs past the end.
    Truncated {
        /// The frame being read (`None`: the prefix).
        frame: Option<usize>,
        /// Bytes needed.
        needed: usize,
        /// Bytes left.
        available: usize,
    },
    /// Bytes after the last frame the prefix counts.
    TrailingBytes(usize),
}

impl fmt::Display for BatchError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::BadMagic { found } => {
                write!(f, "log_batch.magic: expected b\"HWLB\", found {found:02x?}")
            }
            Self::UnsupportedVersion { found, supported } => write!(
                f,
                "log_batch.version: protocol version {found} is not supported (this build speaks version {supported})"
            ),
            Self::Truncated {
                frame: None,
                needed,
                available,
            } => write!(
                f,
                "log_batch.prefix: truncated: needs {needed} bytes, {available} left"
            ),
            Self::Truncated {
                frame: Some(i),
                needed,
                available,
            } => write!(
                f,
                "log_batch.frames[{i}]: truncated: needs {needed} bytes, {available} left"
            ),
            Self::TrailingBytes(n) => {
                write!(f, "log_batch.frames: {n} trailing bytes after the last frame")
            }
        }
    }
}

impl std::error::Error for BatchError {}

/// The frames of a log batch, in the order they were sent; the whole batch is checked first, so
/// a malformed one yields no frame.
pub fn batch_frames(bytes: &[u8]) -> Result<Vec<&[u8]>, BatchError> {
    if bytes.get(..4) != Some(&BATCH_MAGIC[..]) {
        return Err(BatchError::BadMagic {
            found: bytes.iter().take(4).copied().collect(),
        });
    }
    let Some(prefix) = bytes.get(..BATCH_PREFIX_LEN) else {
        return Err(BatchError::Truncated {
            frame: None,
            needed: BATCH_PREFIX_LEN,
            available: bytes.len(),
        });
    };
    let version = u16::from_le_bytes([prefix[4], prefix[5]]);
    if version != PROTOCOL_VERSION {
        return Err(BatchError::UnsupportedVersion {
            found: version,
            supported: PROTOCOL_VERSION,
        });
    }
    let count = u32::from_le_bytes([prefix[6], prefix[7], prefix[8], prefix[9]]) as usize;
    let mut rest = &bytes[BATCH_PREFIX_LEN..];
    // Never more entries than the bytes could hold (four each at least).
    let mut frames = Vec::with_capacity(count.min(rest.len() / 4));
    for i in 0..count {
        let truncated = |needed: usize, available: usize| BatchError::Truncated {
            frame: Some(i),
            needed,
            available,
        };
        let (len, tail) = rest
            .split_first_chunk::<4>()
            .ok_or_else(|| truncated(4, rest.len()))?;
        let len = u32::from_le_bytes(*len) as usize;
        if tail.len() < len {
            return Err(truncated(len, tail.len()));
        }
        let (frame, tail) = tail.split_at(len);
        frames.push(frame);
        rest = tail;
    }
    if !rest.is_empty() {
        return Err(BatchError::TrailingBytes(rest.len()));
    }
    Ok(frames)
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    #[test]
    fn frames_come_back_in_order_and_the_writer_starts_again() {
        let mut w = LogBatchWriter::new();
        assert!(w.take().is_none());
        for f in [&b"abc"[..], b"", b"0123456789"] {
            w.push(f);
        }
        assert_eq!(w.frames(), 3);
        assert_eq!(w.len_bytes(), BATCH_PREFIX_LEN + 3 * 4 + 13);
        let bytes = w.take().unwrap();
        assert!(w.is_empty() && w.take().is_none());
        assert_eq!(
            batch_frames(&bytes).unwrap(),
            vec![&b"abc"[..], b"", b"0123456789"]
        );
        w.push(b"x");
        assert_eq!(batch_frames(&w.take().unwrap()).unwrap(), vec![&b"x"[..]]);
    }

    #[test]
    fn a_malformed_batch_is_refused_naming_what_is_wrong() {
        let mut w = LogBatchWriter::new();
        w.push(b"abcd");
        w.push(b"efgh");
        let good = w.take().unwrap();
        let refused = |b: &[u8]| batch_frames(b).unwrap_err().to_string();
        assert!(refused(b"HWLV\x04\x00").starts_with("log_batch.magic"));
        assert!(refused(b"HW").starts_with("log_batch.magic"));
        assert!(refused(&good[..8]).starts_with("log_batch.prefix: truncated"));
        let mut v = good.clone();
        v[4] = 9;
        assert!(refused(&v).contains("version 9 is not supported"));
        assert_eq!(
            refused(&good[..good.len() - 1]),
            "log_batch.frames[1]: truncated: needs 4 bytes, 3 left"
        );
        assert!(refused(&good[..BATCH_PREFIX_LEN + 6]).starts_with("log_batch.frames[0]"));
        let mut v = good.clone();
        v.push(0);
        assert_eq!(
            refused(&v),
            "log_batch.frames: 1 trailing bytes after the last frame"
        );
        // A count far beyond the bytes: refused, nothing allocated for it.
        let mut v = good;
        v[6..10].copy_from_slice(&u32::MAX.to_le_bytes());
        assert!(refused(&v).starts_with("log_batch.frames[2]: truncated"));
    }
}
