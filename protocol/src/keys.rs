//! Key expressions, declared once: every stream of a robot lives under `hwlv/<robot>/...`, so
//! several robots can share one network.
//!
//! | key expression | message | nominal rate |
//! | --- | --- | --- |
//! | `hwlv/<robot>/plant/sensors` | [`SensorReadings`](crate::SensorReadings) | 1000 Hz |
//! | `hwlv/<robot>/plant/truth` | [`GroundTruth`](crate::GroundTruth) | 1000 Hz |
//! | `hwlv/<robot>/control/joint_targets` | [`JointTargets`](crate::JointTargets) | 1000 Hz |
//! | `hwlv/<robot>/sensing/state` | [`SensingState`](crate::SensingState) | 1000 Hz |
//! | `hwlv/<robot>/planner/leg_commands` | [`LegCommands`](crate::LegCommands) | 1000 Hz |
//! | `hwlv/<robot>/planner/status` | [`PlannerStatus`](crate::PlannerStatus) | on change + 50 Hz |
//! | `hwlv/<robot>/<stream>/log` | a [log batch](crate::batch_frames) of the stream's frames (to the logger) | 50 Hz |
//! | `hwlv/<robot>/*/*/log` | every stream's log batches (the logger) | |
//! | `hwlv/<robot>/**` | everything | |
//! | `hwlv/<robot>/alive/<service>` | liveliness token of one service | |

use std::fmt;
use std::str::FromStr;

use serde::{Deserialize, Serialize};

use crate::messages::{MessageKind, ParseNameError};
use crate::robot_id::RobotId;

/// First chunk of every key expression of this project.
pub const KEY_ROOT: &str = "hwlv";

/// `hwlv/<robot>/**`: every stream, log batch and token of one robot.
pub fn all_key(robot: &RobotId) -> String {
    format!("{KEY_ROOT}/{robot}/**")
}

/// The last chunk of a stream's log key ([`Stream::log_key`]).
pub const LOG_CHUNK: &str = "log";

/// `hwlv/<robot>/*/*/log`: the log batches of every stream of one robot (what the logger
/// subscribes to).
pub fn log_pattern(robot: &RobotId) -> String {
    format!("{KEY_ROOT}/{robot}/*/*/{LOG_CHUNK}")
}

/// `hwlv/<robot>/alive/<service>`: the liveliness token a running service declares.
pub fn alive_key(robot: &RobotId, service: Service) -> String {
    format!("{KEY_ROOT}/{robot}/alive/{}", service.as_str())
}

/// `hwlv/<robot>/alive/*`: matches the liveliness token of every service of one robot.
pub fn alive_pattern(robot: &RobotId) -> String {
    format!("{KEY_ROOT}/{robot}/alive/*")
}

/// Splits `hwlv/<robot>/<rest>` into a validated robot id and `<rest>`.
fn split_robot_key(key: &str) -> Option<(RobotId, &str)> {
    let rest = key.strip_prefix(KEY_ROOT)?.strip_prefix('/')?;
    let (robot, rest) = rest.split_once('/')?;
    Some((RobotId::new(robot).ok()?, rest))
}

/// One service of the robot software, the name in its liveliness key.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Service {
    /// Steps the physics world; publishes sensor readings and ground truth.
    Plant,
    /// Turns spring deflections into forces, detects contacts and steps.
    Sensing,
    /// Turns tip-space leg commands into joint targets.
    LegControl,
    /// The gait sequence and the support optimiser.
    Planner,
    /// Records every stream.
    Logger,
}

impl Service {
    /// Every service, in declaration order.
    pub const ALL: [Service; 5] = [
        Service::Plant,
        Service::Sensing,
        Service::LegControl,
        Service::Planner,
        Service::Logger,
    ];

    /// The snake_case name used in keys: `plant`, `sensing`, `leg_control`, `planner`, `logger`.
    pub fn as_str(self) -> &'static str {
        match self {
            Service::Plant => "plant",
            Service::Sensing => "sensing",
            Service::LegControl => "leg_control",
            Service::Planner => "planner",
            Service::Logger => "logger",
        }
    }

    /// This service's liveliness key for `robot` (same as [`alive_key`]).
    pub fn alive_key(self, robot: &RobotId) -> String {
        alive_key(robot, self)
    }

    /// Parses `hwlv/<robot>/alive/<service>`; `None` for any other key.
    pub fn parse_alive_key(key: &str) -> Option<(RobotId, Service)> {
        let (robot, rest) = split_robot_key(key)?;
        let name = rest.strip_prefix("alive/")?;
        let service = name.parse().ok()?;
        Some((robot, service))
    }
}

impl fmt::Display for Service {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

impl FromStr for Service {
    type Err = ParseNameError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Service::ALL
            .into_iter()
            .find(|v| v.as_str() == s)
            .ok_or_else(|| ParseNameError::new("service", s))
    }
}

/// One published stream: a key under `hwlv/<robot>/`, one message kind, one producer.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Stream {
    /// `plant/sensors`: [`SensorReadings`](crate::SensorReadings), plant → sensing, leg control,
    /// logger; 1000 Hz (one per plant tick of 1 ms).
    PlantSensors,
    /// `plant/truth`: [`GroundTruth`](crate::GroundTruth), plant → logger and tests only;
    /// 1000 Hz.
    PlantTruth,
    /// `control/joint_targets`: [`JointTargets`](crate::JointTargets), leg control → plant,
    /// logger; 1000 Hz.
    JointTargets,
    /// `sensing/state`: [`SensingState`](crate::SensingState), sensing → planner, leg control,
    /// logger; 1000 Hz.
    SensingState,
    /// `planner/leg_commands`: [`LegCommands`](crate::LegCommands), planner → leg control,
    /// logger; 1000 Hz in lockstep (the planner runs every tick).
    LegCommands,
    /// `planner/status`: [`PlannerStatus`](crate::PlannerStatus), planner → logger (and any
    /// monitoring client); on every change plus a 50 Hz heartbeat.
    PlannerStatus,
}

impl Stream {
    /// Every stream, in data-flow order.
    pub const ALL: [Stream; 6] = [
        Stream::PlantSensors,
        Stream::PlantTruth,
        Stream::JointTargets,
        Stream::SensingState,
        Stream::LegCommands,
        Stream::PlannerStatus,
    ];

    /// The key relative to `hwlv/<robot>/`, e.g. `plant/sensors`.
    pub fn suffix(self) -> &'static str {
        match self {
            Stream::PlantSensors => "plant/sensors",
            Stream::PlantTruth => "plant/truth",
            Stream::JointTargets => "control/joint_targets",
            Stream::SensingState => "sensing/state",
            Stream::LegCommands => "planner/leg_commands",
            Stream::PlannerStatus => "planner/status",
        }
    }

    /// The full key expression, e.g. `hwlv/<robot>/plant/sensors`.
    pub fn key(self, robot: &RobotId) -> String {
        format!("{KEY_ROOT}/{robot}/{}", self.suffix())
    }

    /// `hwlv/<robot>/<suffix>/log`, e.g. `hwlv/<robot>/plant/sensors/log`: log batches of the
    /// frames sent on this stream, for the logger. Under the stream's own key, so a publisher
    /// allowed on `hwlv/*/plant/**` may publish both.
    pub fn log_key(self, robot: &RobotId) -> String {
        format!("{}/{LOG_CHUNK}", self.key(robot))
    }

    /// `hwlv/*/<suffix>`: this stream of every robot.
    pub fn any_robot_key(self) -> String {
        format!("{KEY_ROOT}/*/{}", self.suffix())
    }

    /// The kind of message published on this stream (a lockstep [`Barrier`](crate::Barrier)
    /// may come on the keys of the loop as well: [`Self::carries_barriers`]).
    pub fn kind(self) -> MessageKind {
        match self {
            Stream::PlantSensors => MessageKind::SensorReadings,
            Stream::PlantTruth => MessageKind::GroundTruth,
            Stream::JointTargets => MessageKind::JointTargets,
            Stream::SensingState => MessageKind::SensingState,
            Stream::LegCommands => MessageKind::LegCommands,
            Stream::PlannerStatus => MessageKind::PlannerStatus,
        }
    }

    /// The stream a message kind is published on (the inverse of [`Self::kind`]); `None` for
    /// a [`Barrier`](crate::Barrier), which has no stream of its own.
    pub fn of_kind(kind: MessageKind) -> Option<Stream> {
        Some(match kind {
            MessageKind::SensorReadings => Stream::PlantSensors,
            MessageKind::GroundTruth => Stream::PlantTruth,
            MessageKind::JointTargets => Stream::JointTargets,
            MessageKind::SensingState => Stream::SensingState,
            MessageKind::LegCommands => Stream::LegCommands,
            MessageKind::PlannerStatus => Stream::PlannerStatus,
            MessageKind::Barrier => return None,
        })
    }

    /// Whether the lockstep plant's barriers travel on this stream's key: the keys of the
    /// control loop (readings, state, commands, joint targets), not the truth or the status.
    pub fn carries_barriers(self) -> bool {
        !matches!(self, Stream::PlantTruth | Stream::PlannerStatus)
    }

    /// The service that publishes this stream.
    pub fn producer(self) -> Service {
        match self {
            Stream::PlantSensors | Stream::PlantTruth => Service::Plant,
            Stream::JointTargets => Service::LegControl,
            Stream::SensingState => Service::Sensing,
            Stream::LegCommands | Stream::PlannerStatus => Service::Planner,
        }
    }

    /// Nominal publication rate, in Hz.
    ///
    /// 1000 Hz (one message per 1 ms plant tick) for every stream except
    /// [`Stream::PlannerStatus`], which is published on every change of its content and
    /// otherwise at 50 Hz (the value returned).
    pub fn nominal_rate_hz(self) -> f64 {
        match self {
            Stream::PlannerStatus => 50.0,
            _ => 1000.0,
        }
    }

    /// `true` when the stream is also published whenever its content changes, on top of
    /// [`Self::nominal_rate_hz`] (only [`Stream::PlannerStatus`]).
    pub fn published_on_change(self) -> bool {
        matches!(self, Stream::PlannerStatus)
    }

    /// Parses a full key `hwlv/<robot>/<suffix>`; `None` for an invalid robot id, an unknown
    /// suffix, or a key expression with wildcards.
    pub fn parse_key(key: &str) -> Option<(RobotId, Stream)> {
        let (robot, rest) = split_robot_key(key)?;
        let stream = Stream::ALL.into_iter().find(|s| s.suffix() == rest)?;
        Some((robot, stream))
    }

    /// Parses a log key ([`Self::log_key`]) back into its robot and stream; `None` for
    /// anything else.
    pub fn parse_log_key(key: &str) -> Option<(RobotId, Stream)> {
        let stream_key = key.strip_suffix(LOG_CHUNK)?.strip_suffix('/')?;
        Self::parse_key(stream_key)
    }
}

impl fmt::Display for Stream {
    /// Writes the key suffix, e.g. `plant/sensors`.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.suffix())
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    fn robot() -> RobotId {
        RobotId::new("hwlv-01_a").unwrap()
    }

    #[test]
    fn stream_keys() {
        let r = robot();
        let expected = [
            "hwlv/hwlv-01_a/plant/sensors",
            "hwlv/hwlv-01_a/plant/truth",
            "hwlv/hwlv-01_a/control/joint_targets",
            "hwlv/hwlv-01_a/sensing/state",
            "hwlv/hwlv-01_a/planner/leg_commands",
            "hwlv/hwlv-01_a/planner/status",
        ];
        for (s, e) in Stream::ALL.into_iter().zip(expected) {
            assert_eq!(s.key(&r), e);
            assert_eq!(Stream::parse_key(e), Some((r.clone(), s)));
            let log = format!("{e}/log");
            assert_eq!(s.log_key(&r), log);
            assert_eq!(Stream::parse_log_key(&log), Some((r.clone(), s)));
            assert_eq!(Stream::parse_log_key(e), None);
            assert_eq!(Stream::parse_key(&log), None);
            assert_eq!(Stream::of_kind(s.kind()), Some(s));
            assert!(s.nominal_rate_hz() > 0.0);
        }
        assert_eq!(all_key(&r), "hwlv/hwlv-01_a/**");
        assert_eq!(log_pattern(&r), "hwlv/hwlv-01_a/*/*/log");
        for bad in [
            "hwlv/r1/plant/log",
            "hwlv/r1/plant/sensorslog",
            "hwlv/r1/log",
            "log",
        ] {
            assert_eq!(Stream::parse_log_key(bad), None, "{bad}");
        }
        assert_eq!(Stream::PlantSensors.any_robot_key(), "hwlv/*/plant/sensors");
    }

    #[test]
    fn parse_key_rejects() {
        for bad in [
            "",
            "hwlv",
            "hwlv/",
            "hwlv/r1",
            "hwlv/r1/",
            "hwlv//plant/sensors",
            "hwlvx/r1/plant/sensors",
            "other/r1/plant/sensors",
            "hwlv/*/plant/sensors",
            "hwlv/r1/plant/sensors/extra",
            "hwlv/r1/plant",
            "hwlv/r1/**",
            "/hwlv/r1/plant/sensors",
        ] {
            assert_eq!(Stream::parse_key(bad), None, "{bad}");
        }
    }

    #[test]
    fn alive_keys() {
        let r = robot();
        assert_eq!(
            alive_key(&r, Service::LegControl),
            "hwlv/hwlv-01_a/alive/leg_control"
        );
        assert_eq!(alive_pattern(&r), "hwlv/hwlv-01_a/alive/*");
        for s in Service::ALL {
            let k = s.alive_key(&r);
            assert_eq!(Service::parse_alive_key(&k), Some((r.clone(), s)));
            assert_eq!(s.to_string().parse::<Service>().unwrap(), s);
            assert_eq!(Stream::parse_key(&k), None);
        }
        assert_eq!(Service::parse_alive_key("hwlv/r/alive/unknown"), None);
        assert_eq!(Service::parse_alive_key("hwlv/r/alive/plant/x"), None);
    }
}
