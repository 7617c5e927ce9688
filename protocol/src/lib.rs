//! Wire messages, key expressions and the versioned codec of the hwlv robot.
//!
//! This crate knows no transport and no physics. It defines:
//! - [`RobotId`], [`Stream`], [`Service`] and the key expressions under `hwlv/<robot>/...`
//!   (module `keys`, re-exported here);
//! - the six messages exchanged by the services ([`SensorReadings`], [`GroundTruth`],
//!   [`JointTargets`], [`SensingState`], [`LegCommands`], [`PlannerStatus`]) and the
//!   [`Message`] enum over them;
//! - the hand-written, versioned binary wire format ([`encode`], [`encode_into`], [`decode`],
//!   [`peek_header`], [`PROTOCOL_VERSION`]), documented byte by byte in `protocol/README.md`
//!   so that any language can decode it;
//! - the log batch ([`LogBatchWriter`], [`batch_frames`]): the frames one stream sent, gathered
//!   on the stream's log key for the logger (module `batch`);
//! - [`SeqFilter`], the receiver-side filter that drops stale and duplicate messages.
//!
//! The serde derives on the messages are for printing and configuration (JSON and the like);
//! they are **not** the wire format.

#![warn(missing_docs)]

mod batch;
mod codec;
mod keys;
mod messages;
mod robot_id;
mod seq;

pub use batch::{batch_frames, BatchError, LogBatchWriter, BATCH_MAGIC, BATCH_PREFIX_LEN};
pub use codec::{
    checksum, decode, encode, encode_into, peek_header, reseal, DecodeError, CHECKSUM_LEN,
    FRAME_PREFIX_LEN, MAGIC, PROTOCOL_VERSION,
};
pub use keys::{
    alive_key, alive_pattern, all_key, log_pattern, Service, Stream, KEY_ROOT, LOG_CHUNK,
};
pub use messages::{
    Barrier, Contact, GroundTruth, Header, Imu, JointTargets, LegCommand, LegCommands, LegId,
    LegJointTarget, LegReading, LegSensing, LegTruth, Link, Message, MessageKind, ParseNameError,
    Phase, PlannerStatus, Pose, SensingState, SensorReadings, WheelCommand, MAX_EVENT_BYTES,
};
pub use robot_id::{RobotId, RobotIdError};
pub use seq::{SeqCounts, SeqFilter, Verdict, MAX_SEQ_JUMP, MAX_SIM_TIME_JUMP_NS};

/// The example messages of `tests/common` (shared with the integration tests).
#[cfg(test)]
#[path = "../tests/common/mod.rs"]
mod examples;
