//! The robot's name, the one chunk of every key that says which robot a stream belongs to, and
//! the header field that says which robot a message is about.

use std::fmt;
use std::str::FromStr;

use serde::{Deserialize, Serialize};

/// Name of one robot: a single key chunk of 1 to [`RobotId::MAX_LEN`] characters, each
/// in `[A-Za-z0-9_-]` (so it contains no `/`, `*`, `$`, `?` or `#` and can never widen a key
/// expression).
#[derive(Clone, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(try_from = "String", into = "String")]
pub struct RobotId(String);

/// Why a string is not a valid [`RobotId`].
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum RobotIdError {
    /// The id is the empty string.
    Empty,
    /// The id has more than [`RobotId::MAX_LEN`] bytes.
    TooLong {
        /// Length of the rejected id, in bytes.
        len: usize,
    },
    /// The id contains a character outside `[A-Za-z0-9_-]`.
    BadChar {
        /// The offending character.
        ch: char,
        /// Its byte offset in the rejected id.
        index: usize,
    },
}

impl fmt::Display for RobotIdError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Empty => write!(f, "robot id is empty"),
            Self::TooLong { len } => write!(
                f,
                "robot id has {len} bytes, at most {} allowed",
                RobotId::MAX_LEN
            ),
            Self::BadChar { ch, index } => write!(
                f,
                "robot id has the character {ch:?} at byte {index}; only [A-Za-z0-9_-] allowed"
            ),
        }
    }
}

impl std::error::Error for RobotIdError {}

impl RobotId {
    /// Largest id length, in bytes (= characters, ids are ASCII).
    pub const MAX_LEN: usize = 64;

    /// Validates `id`: non-empty, at most [`Self::MAX_LEN`] bytes, only `[A-Za-z0-9_-]`.
    pub fn new(id: impl Into<String>) -> Result<Self, RobotIdError> {
        let id = id.into();
        Self::validate(&id)?;
        Ok(Self(id))
    }

    /// Checks `id` without allocating; [`Self::new`] accepts exactly the strings this accepts.
    pub fn validate(id: &str) -> Result<(), RobotIdError> {
        if id.is_empty() {
            return Err(RobotIdError::Empty);
        }
        if let Some((index, ch)) = id
            .char_indices()
            .find(|&(_, c)| !(c.is_ascii_alphanumeric() || c == '_' || c == '-'))
        {
            return Err(RobotIdError::BadChar { ch, index });
        }
        if id.len() > Self::MAX_LEN {
            return Err(RobotIdError::TooLong { len: id.len() });
        }
        Ok(())
    }

    /// The id as a string slice.
    pub fn as_str(&self) -> &str {
        &self.0
    }
}

impl fmt::Display for RobotId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

impl FromStr for RobotId {
    type Err = RobotIdError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Self::new(s)
    }
}

impl TryFrom<String> for RobotId {
    type Error = RobotIdError;
    fn try_from(s: String) -> Result<Self, Self::Error> {
        Self::new(s)
    }
}

impl TryFrom<&str> for RobotId {
    type Error = RobotIdError;
    fn try_from(s: &str) -> Result<Self, Self::Error> {
        Self::new(s)
    }
}

impl From<RobotId> for String {
    fn from(id: RobotId) -> Self {
        id.0
    }
}

impl AsRef<str> for RobotId {
    fn as_ref(&self) -> &str {
        &self.0
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    #[test]
    fn robot_id_validation() {
        assert!(RobotId::new("a").is_ok());
        assert!(RobotId::new("A-z_09").is_ok());
        assert!(RobotId::new("x".repeat(64)).is_ok());
        assert_eq!(RobotId::new(""), Err(RobotIdError::Empty));
        assert_eq!(
            RobotId::new("x".repeat(65)),
            Err(RobotIdError::TooLong { len: 65 })
        );
        for bad in ["a/b", "a*", "**", "a b", "$x", "a?", "a#", "é", "a.b"] {
            let err = RobotId::new(bad).unwrap_err();
            assert!(matches!(err, RobotIdError::BadChar { .. }), "{bad}: {err}");
        }
        let err = RobotId::new("ab/c").unwrap_err();
        assert_eq!(err, RobotIdError::BadChar { ch: '/', index: 2 });
        assert!(err.to_string().contains("'/'"), "{err}");
    }

    #[test]
    fn robot_id_serde_validates() {
        use serde::de::value::{Error, StrDeserializer};
        use serde::de::IntoDeserializer;
        let ok: StrDeserializer<'_, Error> = "r1".into_deserializer();
        assert_eq!(RobotId::deserialize(ok).unwrap().as_str(), "r1");
        let bad: StrDeserializer<'_, Error> = "r/1".into_deserializer();
        assert!(RobotId::deserialize(bad).is_err());
    }
}
