//! Why a frame was refused.

use std::fmt;

use crate::robot_id::RobotIdError;

/// Why [`decode`](crate::decode) or [`peek_header`](crate::peek_header) refused a frame.
///
/// Every variant names the field it is about: [`DecodeError::field`] returns it, and the
/// `Display` text starts with it (`frame.*` for the 12-byte prefix and the checksum, `header.*` for the common
/// header, `<message_kind>.<path>` for the body, e.g. `sensor_readings.legs[2].joint_angles_rad`).
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum DecodeError {
    /// The frame does not start with `b"HWLV"`.
    BadMagic {
        /// The first four bytes found.
        found: [u8; 4],
    },
    /// The frame speaks another protocol version.
    UnsupportedVersion {
        /// Version in the frame.
        found: u16,
        /// The only version this build decodes ([`PROTOCOL_VERSION`](crate::PROTOCOL_VERSION)).
        supported: u16,
    },
    /// The frame's checksum does not match its bytes: it was corrupted on the way.
    ChecksumMismatch {
        /// The checksum the frame carries.
        found: u32,
        /// The CRC-32 of the bytes before it.
        computed: u32,
    },
    /// The kind byte is not a known [`MessageKind`](crate::MessageKind) code.
    UnknownKind(u8),
    /// A field runs past the end of the frame (or of its declared length).
    Truncated {
        /// Bytes the field needs.
        needed: usize,
        /// Bytes left when it was read.
        available: usize,
        /// The field.
        field: &'static str,
    },
    /// The buffer holds this many bytes after the end of the declared frame.
    TrailingBytes(usize),
    /// A bool byte is neither 0 nor 1.
    InvalidBool {
        /// The field.
        field: &'static str,
        /// The byte found.
        value: u8,
    },
    /// An enum tag, option flag or reserved byte has a value with no meaning.
    InvalidTag {
        /// The field.
        field: &'static str,
        /// The tag found.
        tag: u8,
    },
    /// A string field is not UTF-8.
    InvalidUtf8 {
        /// The field.
        field: &'static str,
    },
    /// `header.robot` is UTF-8 but not a valid [`RobotId`](crate::RobotId).
    InvalidRobotId(RobotIdError),
    /// The message ended before the length declared in the frame prefix.
    LengthMismatch {
        /// Length declared in the prefix (bytes after the 12-byte prefix).
        declared: usize,
        /// Bytes the message actually used.
        used: usize,
    },
    /// An `f64` field is NaN or infinite: the control loop must never see one.
    NonFinite {
        /// The field.
        field: &'static str,
    },
    /// A variable-length field is longer than the protocol allows.
    TooLong {
        /// The field.
        field: &'static str,
        /// Its length, in bytes.
        len: usize,
        /// The largest allowed length, in bytes.
        max: usize,
    },
}

impl DecodeError {
    /// The field the error is about, e.g. `"frame.version"` or
    /// `"sensing_state.legs[0].force_sensor_n"`.
    pub fn field(&self) -> &'static str {
        match self {
            Self::BadMagic { .. } => "frame.magic",
            Self::UnsupportedVersion { .. } => "frame.version",
            Self::ChecksumMismatch { .. } => "frame.checksum",
            Self::UnknownKind(_) => "frame.kind",
            Self::TrailingBytes(_) | Self::LengthMismatch { .. } => "frame.length",
            Self::InvalidRobotId(_) => "header.robot",
            Self::Truncated { field, .. }
            | Self::InvalidBool { field, .. }
            | Self::InvalidTag { field, .. }
            | Self::InvalidUtf8 { field }
            | Self::NonFinite { field }
            | Self::TooLong { field, .. } => field,
        }
    }
}

impl fmt::Display for DecodeError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}: ", self.field())?;
        match self {
            Self::BadMagic { found } => {
                write!(f, "expected b\"HWLV\", found {found:02x?}")
            }
            Self::UnsupportedVersion { found, supported } => write!(
                f,
                "protocol version {found} is not supported (this build speaks version {supported})"
            ),
            Self::ChecksumMismatch { found, computed } => write!(
                f,
                "checksum {found:#010x} does not match the frame's CRC-32 {computed:#010x} (corrupted)"
            ),
            Self::UnknownKind(kind) => write!(f, "unknown message kind {kind}"),
            Self::Truncated {
                needed, available, ..
            } => write!(f, "truncated: needs {needed} bytes, {available} left"),
            Self::TrailingBytes(n) => write!(f, "{n} trailing bytes after the declared frame"),
            Self::InvalidBool { value, .. } => {
                write!(f, "invalid bool byte {value} (must be 0 or 1)")
            }
            Self::InvalidTag { tag, .. } => write!(f, "invalid tag {tag}"),
            Self::InvalidUtf8 { .. } => write!(f, "invalid UTF-8"),
            Self::InvalidRobotId(e) => write!(f, "{e}"),
            Self::LengthMismatch { declared, used } => write!(
                f,
                "prefix declares {declared} bytes but the message uses {used}"
            ),
            Self::NonFinite { .. } => write!(f, "NaN or infinite value refused"),
            Self::TooLong { len, max, .. } => write!(f, "{len} bytes, at most {max} allowed"),
        }
    }
}

impl std::error::Error for DecodeError {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match self {
            Self::InvalidRobotId(e) => Some(e),
            _ => None,
        }
    }
}
