//! The messages exchanged by the services.
//!
//! Conventions: every physical value is an `f64` in SI units named in the field (`_rad`,
//! `_rad_s`, `_m`, `_m_s`, `_n`, `_ns`); per-leg data is always an array of 4 in [`LegId`]
//! order (leg1 front-right, leg2 front-left, leg3 rear-right, leg4 rear-left). Frames: {W}
//! world (x forward, y left, z up at start), {P} platform (chassis), {4} the force sensor frame
//! of a leg (see docs/paper.md §1).

use std::fmt;
use std::str::FromStr;

use serde::{Deserialize, Serialize};

use crate::robot_id::RobotId;

/// Largest [`PlannerStatus::event`] text, in bytes of UTF-8.
pub const MAX_EVENT_BYTES: usize = 256;

/// A name that does not match any variant of an enum parsed from text.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ParseNameError {
    /// What was being parsed, e.g. `"leg id"`.
    pub what: &'static str,
    /// The rejected input.
    pub input: String,
}

impl ParseNameError {
    pub(crate) fn new(what: &'static str, input: &str) -> Self {
        Self {
            what,
            input: input.to_owned(),
        }
    }
}

impl fmt::Display for ParseNameError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "unknown {}: {:?}", self.what, self.input)
    }
}

impl std::error::Error for ParseNameError {}

/// Implements `as_str`, `ALL`, `Display` and `FromStr` for a fieldless enum.
macro_rules! named_enum {
    ($ty:ident, $what:literal, [$($variant:ident => $name:literal),+ $(,)?]) => {
        impl $ty {
            /// Every variant, in declaration order (= wire tag order).
            pub const ALL: [$ty; named_enum!(@count $($variant)+)] = [$($ty::$variant),+];

            /// The snake_case name of this variant.
            pub fn as_str(self) -> &'static str {
                match self {
                    $($ty::$variant => $name),+
                }
            }
        }

        impl fmt::Display for $ty {
            fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
                f.write_str(self.as_str())
            }
        }

        impl FromStr for $ty {
            type Err = ParseNameError;
            fn from_str(s: &str) -> Result<Self, Self::Err> {
                $ty::ALL
                    .into_iter()
                    .find(|v| v.as_str() == s)
                    .ok_or_else(|| ParseNameError::new($what, s))
            }
        }
    };
    (@count $($x:ident)+) => { 0 $(+ named_enum!(@one $x))+ };
    (@one $x:ident) => { 1 };
}

/// One of the four legs. The index order is the wire order of every per-leg array.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum LegId {
    /// Front right (index 0).
    Leg1,
    /// Front left (index 1).
    Leg2,
    /// Rear right (index 2).
    Leg3,
    /// Rear left (index 3).
    Leg4,
}

named_enum!(LegId, "leg id", [Leg1 => "leg1", Leg2 => "leg2", Leg3 => "leg3", Leg4 => "leg4"]);

impl LegId {
    /// Position of this leg in every per-leg array (0 to 3).
    pub fn index(self) -> usize {
        self as usize
    }

    /// The leg at `index` (0 to 3), `None` otherwise.
    pub fn from_index(index: usize) -> Option<LegId> {
        LegId::ALL.get(index).copied()
    }

    /// `true` for the front legs (leg1, leg2).
    pub fn is_front(self) -> bool {
        matches!(self, LegId::Leg1 | LegId::Leg2)
    }

    /// `true` for the right legs (leg1, leg3).
    pub fn is_right(self) -> bool {
        matches!(self, LegId::Leg1 | LegId::Leg3)
    }
}

/// One rigid link of a leg, in the order of [`LegTruth::links`].
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Link {
    /// After hip abduction θ1 (index 0).
    Hip,
    /// After hip pitch θ2 (index 1).
    Thigh,
    /// After the knee θ3 (index 2).
    Shank,
    /// The force sensor's moving part, after both springs (index 3).
    Sensor,
    /// The wheel (index 4).
    Wheel,
}

named_enum!(Link, "link", [Hip => "hip", Thigh => "thigh", Shank => "shank", Sensor => "sensor", Wheel => "wheel"]);

impl Link {
    /// Position of this link in [`LegTruth::links`] (0 to 4).
    pub fn index(self) -> usize {
        self as usize
    }
}

/// The kind of a message: its code in the wire frame and its name.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum MessageKind {
    /// [`SensorReadings`], wire code 1.
    SensorReadings = 1,
    /// [`GroundTruth`], wire code 2.
    GroundTruth = 2,
    /// [`JointTargets`], wire code 3.
    JointTargets = 3,
    /// [`SensingState`], wire code 4.
    SensingState = 4,
    /// [`LegCommands`], wire code 5.
    LegCommands = 5,
    /// [`PlannerStatus`], wire code 6.
    PlannerStatus = 6,
    /// [`Barrier`], wire code 7.
    Barrier = 7,
}

named_enum!(MessageKind, "message kind", [
    SensorReadings => "sensor_readings",
    GroundTruth => "ground_truth",
    JointTargets => "joint_targets",
    SensingState => "sensing_state",
    LegCommands => "leg_commands",
    PlannerStatus => "planner_status",
    Barrier => "barrier",
]);

impl MessageKind {
    /// The `u8` written in the frame's kind byte.
    pub fn code(self) -> u8 {
        self as u8
    }

    /// The kind with wire code `code`, `None` for an unknown code.
    pub fn from_code(code: u8) -> Option<MessageKind> {
        MessageKind::ALL.into_iter().find(|k| k.code() == code)
    }
}

/// Common header of every message.
#[derive(Clone, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub struct Header {
    /// The robot this message is about (must match the robot in the key).
    pub robot: RobotId,
    /// Sequence number, counted per stream by the publisher, +1 per message.
    pub seq: u64,
    /// Simulation (plant) time the message refers to, in ns since the plant started.
    pub sim_time_ns: u64,
}

impl Header {
    /// A header for `robot` with the given sequence number and sim time.
    pub fn new(robot: RobotId, seq: u64, sim_time_ns: u64) -> Self {
        Self {
            robot,
            seq,
            sim_time_ns,
        }
    }
}

/// What the encoders and spring deflection sensors of one leg read.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct LegReading {
    /// Joint encoder angles (θ1 hip abduction, θ2 hip pitch, θ3 knee), rad.
    pub joint_angles_rad: [f64; 3],
    /// Joint rates, same order, rad/s.
    pub joint_rates_rad_s: [f64; 3],
    /// Wheel encoder angle, rad (unwrapped, not limited to ±π).
    pub wheel_angle_rad: f64,
    /// Wheel rate, rad/s.
    pub wheel_rate_rad_s: f64,
    /// Linear spring deflection L − L0, m (positive = extended).
    pub spring_extension_m: f64,
    /// Torsional spring deflection θ − θ0, rad.
    pub spring_torsion_rad: f64,
    /// The position goal each joint's drive holds (θ1, θ2, θ3), rad, as the drives report it
    /// with the encoders: the last target it took (clamped to the joint's range), or the one it
    /// holds on its watchdog. With the encoders it gives each servo's torque (its known law).
    pub joint_goals_rad: [f64; 3],
}

/// What the chassis IMU reads.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Imu {
    /// Chassis roll, rad.
    pub roll_rad: f64,
    /// Chassis pitch, rad.
    pub pitch_rad: f64,
    /// Roll rate, rad/s.
    pub roll_rate_rad_s: f64,
    /// Pitch rate, rad/s.
    pub pitch_rate_rad_s: f64,
}

/// Plant → sensing (and leg control, logger): exactly what a real robot measures, nothing else.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SensorReadings {
    /// Common header.
    pub header: Header,
    /// Per leg, in [`LegId`] order.
    pub legs: [LegReading; 4],
    /// Chassis IMU.
    pub imu: Imu,
    /// The drives' watchdog: no joint targets came for `servo.watchdog_s`, so every servo holds
    /// its last position target (no feed-forward) and every wheel is braked, until targets come
    /// again. A status bit of the drives, as a real robot's motor controllers report it.
    pub drives_holding: bool,
}

/// A rigid-body pose in {W}.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Pose {
    /// Position of the body origin, m.
    pub position_m: [f64; 3],
    /// Orientation as a unit quaternion (x, y, z, w).
    pub orientation_xyzw: [f64; 4],
}

impl Pose {
    /// The origin with the identity orientation.
    pub const IDENTITY: Pose = Pose {
        position_m: [0.0; 3],
        orientation_xyzw: [0.0, 0.0, 0.0, 1.0],
    };
}

impl Default for Pose {
    fn default() -> Self {
        Self::IDENTITY
    }
}

/// A contact between a wheel and the terrain, as the physics engine sees it.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Contact {
    /// Total contact force on the wheel, in {W}, N.
    pub force_n: [f64; 3],
    /// Contact point in {W}, m.
    pub point_m: [f64; 3],
}

/// Ground truth of one leg.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct LegTruth {
    /// Link poses in {W}, indexed by [`Link`]: hip, thigh, shank, sensor, wheel.
    pub links: [Pose; 5],
    /// The wheel's terrain contact, `None` when the wheel touches nothing.
    pub contact: Option<Contact>,
}

/// Plant → logger and tests only: what no controller may see.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct GroundTruth {
    /// Common header.
    pub header: Header,
    /// Chassis pose in {W}.
    pub chassis: Pose,
    /// Chassis linear velocity in {W}, m/s.
    pub chassis_linear_velocity_m_s: [f64; 3],
    /// Chassis angular velocity in {W}, rad/s.
    pub chassis_angular_velocity_rad_s: [f64; 3],
    /// Per leg, in [`LegId`] order.
    pub legs: [LegTruth; 4],
    /// Number of contacts that carry force between the terrain and any robot body other than a
    /// wheel (a chassis or shank pressing on a step edge is a fault).
    pub terrain_contacts: u32,
    /// Centre of mass of the whole robot (chassis, every link and wheel) in {W}, m.
    pub centre_of_mass_m: [f64; 3],
}

/// What the wheel actuator of one leg does.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(tag = "mode", rename_all = "snake_case")]
pub enum WheelCommand {
    /// Hold the wheel still (wire tag 0).
    #[default]
    Brake,
    /// Servo the wheel at a rate (wire tag 1).
    Velocity {
        /// Wheel rate, rad/s.
        rad_s: f64,
    },
    /// No torque: the wheel rolls freely (wire tag 2).
    Free,
}

/// Joint servo targets of one leg.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct LegJointTarget {
    /// Position targets (θ1, θ2, θ3), rad.
    pub position_rad: [f64; 3],
    /// Feed-forward joint velocities, same order, rad/s.
    pub velocity_rad_s: [f64; 3],
    /// The wheel actuator command.
    pub wheel: WheelCommand,
}

/// Leg control → plant: servo targets for every joint and wheel.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct JointTargets {
    /// Common header.
    pub header: Header,
    /// Per leg, in [`LegId`] order.
    pub legs: [LegJointTarget; 4],
}

/// What sensing derived for one leg.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct LegSensing {
    /// Force on the sensor tip in the sensor frame {4}, N.
    pub force_sensor_n: [f64; 3],
    /// The same force in {W} (levelled with IMU roll and pitch), N.
    pub force_world_n: [f64; 3],
    /// The ground's whole force on the wheel in {W}, estimated, N: the sensor's two components
    /// in the leg plane (the wheel's weight added back) and the one across it, which the sensor
    /// cannot see, from the abduction servo's torque (its stiffness × goal − encoder) less the
    /// leg's own weight. Its z is the leg's share of the load. `None` when the component across
    /// the plane cannot be resolved: the abduction joint at its end stop (the stop, not the
    /// servo, then carries the load) or the contact without a lever about the θ1 axis.
    pub contact_force_world_n: Option<[f64; 3]>,
    /// Ankle (sensor tip, wheel axle) position in {P}, by forward kinematics, m.
    pub ankle_platform_m: [f64; 3],
    /// Ankle position in {W} axes (levelled by IMU roll and pitch), relative to {P}'s origin
    /// (no sensor measures the absolute chassis position), m.
    pub ankle_world_m: [f64; 3],
    /// The wheel is loaded (in contact with the ground).
    pub contact: bool,
    /// A step face was detected in front of this wheel.
    pub step_detected: bool,
    /// The wheel's turn about its axle in {W} × radius (forward positive), m: the encoder's
    /// angle plus the turn of the shank it is mounted on. Its change is the distance rolled over
    /// the ground, the only odometry the robot has (a braked wheel on a pitching leg rolls too).
    pub wheel_travel_m: f64,
}

/// Sensing → planner (and leg control, logger).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SensingState {
    /// Common header.
    pub header: Header,
    /// Per leg, in [`LegId`] order.
    pub legs: [LegSensing; 4],
    /// Measured centre of pressure (x, y), same frame as `ankle_world_m`, m; `None` when no leg
    /// is loaded.
    pub cop_m: Option<[f64; 2]>,
    /// Chassis roll used, rad.
    pub roll_rad: f64,
    /// Chassis pitch used, rad.
    pub pitch_rad: f64,
    /// `header.seq` of the [`SensorReadings`] this state was computed from.
    pub source_seq: u64,
    /// The drives hold on their watchdog ([`SensorReadings::drives_holding`]).
    pub drives_holding: bool,
}

/// Planner → leg control: what one leg does this tick.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(tag = "command", rename_all = "snake_case")]
pub enum LegCommand {
    /// Keep the tip where it is, wheel braked (wire tag 0).
    #[default]
    Hold,
    /// Move the tip to a position in {P} (wire tag 1).
    TipPosition {
        /// Target ankle position in {P}, m.
        target_platform_m: [f64; 3],
        /// Largest tip speed on the way, m/s.
        max_speed_m_s: f64,
    },
    /// Move the tip at a velocity in {W} (wire tag 2).
    TipVelocity {
        /// Tip velocity in {W}, m/s.
        velocity_world_m_s: [f64; 3],
    },
    /// Climb: v_x = kp (f_x,desired − f_x), v_z given (wire tag 3).
    HybridForce {
        /// Desired horizontal force f_x on the tip, N (about −3 N to climb).
        force_x_desired_n: f64,
        /// Force-to-velocity gain, (m/s)/N.
        kp_m_s_per_n: f64,
        /// Vertical tip velocity, m/s.
        velocity_z_m_s: f64,
    },
    /// Stance leg: move the tip by −Δ with the wheel locked, so the chassis moves by +Δ
    /// (wire tag 4).
    ChassisShift {
        /// Chassis displacement wanted, in {W}, m.
        delta_world_m: [f64; 3],
        /// Largest speed on the way, m/s.
        max_speed_m_s: f64,
    },
    /// Hold the leg, drive the wheel at a rate (wire tag 5).
    Drive {
        /// Wheel rate, rad/s.
        wheel_rad_s: f64,
    },
    /// Hold the leg, brake the wheel (wire tag 6).
    Brake,
    /// Hold the leg, let the wheel roll free with no torque (wire tag 7): stored traction in
    /// the legs relaxes by rolling.
    Coast,
    /// Stance leg: move the tip at −v in {W} with the wheel locked, so the chassis moves at +v
    /// over it: the continuous form of [`LegCommand::ChassisShift`], for small corrections that
    /// follow a measurement (wire tag 8).
    ChassisVelocity {
        /// Chassis velocity wanted, in {W}, m/s.
        velocity_world_m_s: [f64; 3],
    },
}

/// Planner → leg control: one command per leg.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LegCommands {
    /// Common header.
    pub header: Header,
    /// Per leg, in [`LegId`] order.
    pub legs: [LegCommand; 4],
    /// `header.seq` of the [`SensingState`] these commands were computed from.
    pub source_seq: u64,
}

/// Phase of the gait sequence (docs/paper.md §5). `Display`/`FromStr` use the snake_case names.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Phase {
    /// Not started (wire tag 0).
    #[default]
    Idle,
    /// Driving at constant wheel speed (1).
    Driving,
    /// A leg sees a step; wheels stopped (2).
    StepDetected,
    /// Computing the support positions (3).
    Redistributing,
    /// Rolling the chosen support leg to its new position (4).
    RelocatingSupport,
    /// Moving the chassis over the new centre of pressure (5).
    ShiftingChassis,
    /// Checking the free leg is unloaded (6).
    ConfirmUnloaded,
    /// Free leg climbing the step face under hybrid force control (7).
    Climbing,
    /// The horizontal force can no longer be held: over the edge (8).
    EndOfStep,
    /// Lowering the free leg until it touches down (9).
    Touchdown,
    /// Relocated leg and chassis back to nominal (10).
    Reloading,
    /// Managing chassis height and pitch between front and rear climbs (11).
    PostureAdjust,
    /// Every leg has climbed (12).
    Done,
    /// The sequence gave up (13).
    Failed,
    /// Everything braked and held after a fault (14).
    SafeHold,
}

named_enum!(Phase, "phase", [
    Idle => "idle",
    Driving => "driving",
    StepDetected => "step_detected",
    Redistributing => "redistributing",
    RelocatingSupport => "relocating_support",
    ShiftingChassis => "shifting_chassis",
    ConfirmUnloaded => "confirm_unloaded",
    Climbing => "climbing",
    EndOfStep => "end_of_step",
    Touchdown => "touchdown",
    Reloading => "reloading",
    PostureAdjust => "posture_adjust",
    Done => "done",
    Failed => "failed",
    SafeHold => "safe_hold",
]);

/// The lockstep plant's barrier, a header and nothing else: "everything sent before me on this
/// key has arrived". The plant sends one on `plant/sensors` when an answer is overdue; sensing
/// passes it on `sensing/state` after everything before it, the planner on
/// `planner/leg_commands`, and leg control, once it has it from both, on
/// `control/joint_targets`. When it is back, every message made from the readings up to its
/// sim time has arrived, or never will: the plant knows at once that an answer was lost. The
/// header's `seq` counts the plant's barriers; its `sim_time_ns` is that of the newest readings
/// the plant had sent. Machinery of the simulation's clock, absent on a robot in real time.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Barrier {
    /// `seq`: the plant's count of barriers; `sim_time_ns`: its newest readings' sim time.
    pub header: Header,
}

/// Planner → logger: where the gait sequence is and why.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PlannerStatus {
    /// Common header.
    pub header: Header,
    /// Current phase.
    pub phase: Phase,
    /// The leg being lifted or climbing, if any.
    pub lifted_leg: Option<LegId>,
    /// Number of legs already on the step (0 to 4).
    pub legs_climbed: u8,
    /// Support polygon vertices (x, y), same frame as [`SensingState::cop_m`], m, in order
    /// around the polygon.
    pub support_polygon_m: Vec<[f64; 2]>,
    /// Centre of pressure the planner aims for (x, y), m.
    pub target_cop_m: Option<[f64; 2]>,
    /// Centre of pressure measured by sensing (x, y), m.
    pub measured_cop_m: Option<[f64; 2]>,
    /// Margin of stability: distance from the CoP to the nearest polygon edge, m.
    pub mos_m: Option<f64>,
    /// A human-readable event, at most [`MAX_EVENT_BYTES`] bytes (longer text is cut at a
    /// character boundary when encoded).
    pub event: Option<String>,
}

impl PlannerStatus {
    /// Sets [`Self::event`], cutting `text` to at most [`MAX_EVENT_BYTES`] bytes at a character
    /// boundary.
    pub fn set_event(&mut self, text: impl Into<String>) {
        let mut text = text.into();
        let len = truncate_to_char_boundary(&text, MAX_EVENT_BYTES).len();
        text.truncate(len);
        self.event = Some(text);
    }
}

/// The longest prefix of `text` of at most `max` bytes that ends on a character boundary.
pub(crate) fn truncate_to_char_boundary(text: &str, max: usize) -> &str {
    if text.len() <= max {
        return text;
    }
    let mut end = max;
    while !text.is_char_boundary(end) {
        end -= 1;
    }
    &text[..end]
}

/// Any message of the protocol.
///
/// Not boxed: the largest variant ([`GroundTruth`], about 1.5 kB) is cheap to move next to the
/// allocation a box would cost on every decode.
#[allow(clippy::large_enum_variant)]
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum Message {
    /// See [`SensorReadings`].
    SensorReadings(SensorReadings),
    /// See [`GroundTruth`].
    GroundTruth(GroundTruth),
    /// See [`JointTargets`].
    JointTargets(JointTargets),
    /// See [`SensingState`].
    SensingState(SensingState),
    /// See [`LegCommands`].
    LegCommands(LegCommands),
    /// See [`PlannerStatus`].
    PlannerStatus(PlannerStatus),
    /// See [`Barrier`].
    Barrier(Barrier),
}

impl Message {
    /// The kind of this message.
    pub fn kind(&self) -> MessageKind {
        match self {
            Message::SensorReadings(_) => MessageKind::SensorReadings,
            Message::GroundTruth(_) => MessageKind::GroundTruth,
            Message::JointTargets(_) => MessageKind::JointTargets,
            Message::SensingState(_) => MessageKind::SensingState,
            Message::LegCommands(_) => MessageKind::LegCommands,
            Message::PlannerStatus(_) => MessageKind::PlannerStatus,
            Message::Barrier(_) => MessageKind::Barrier,
        }
    }

    /// The common header.
    pub fn header(&self) -> &Header {
        match self {
            Message::SensorReadings(m) => &m.header,
            Message::GroundTruth(m) => &m.header,
            Message::JointTargets(m) => &m.header,
            Message::SensingState(m) => &m.header,
            Message::LegCommands(m) => &m.header,
            Message::PlannerStatus(m) => &m.header,
            Message::Barrier(m) => &m.header,
        }
    }

    /// The common header, mutable (to stamp `seq` and `sim_time_ns` before sending).
    pub fn header_mut(&mut self) -> &mut Header {
        match self {
            Message::SensorReadings(m) => &mut m.header,
            Message::GroundTruth(m) => &mut m.header,
            Message::JointTargets(m) => &mut m.header,
            Message::SensingState(m) => &mut m.header,
            Message::LegCommands(m) => &mut m.header,
            Message::PlannerStatus(m) => &mut m.header,
            Message::Barrier(m) => &mut m.header,
        }
    }
}

macro_rules! from_message {
    ($($ty:ident),+) => {$(
        impl From<$ty> for Message {
            fn from(m: $ty) -> Self {
                Message::$ty(m)
            }
        }
    )+};
}

from_message!(
    SensorReadings,
    GroundTruth,
    JointTargets,
    SensingState,
    LegCommands,
    PlannerStatus,
    Barrier
);

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    #[test]
    fn leg_ids() {
        let names = ["leg1", "leg2", "leg3", "leg4"];
        for (i, leg) in LegId::ALL.into_iter().enumerate() {
            assert_eq!(leg.index(), i);
            assert_eq!(LegId::from_index(i), Some(leg));
            assert_eq!(leg.to_string(), names[i]);
            assert_eq!(names[i].parse::<LegId>().unwrap(), leg);
        }
        assert_eq!(LegId::from_index(4), None);
        assert!("leg5".parse::<LegId>().is_err());
        assert!("Leg1".parse::<LegId>().is_err());
        assert!(LegId::Leg1.is_front() && LegId::Leg1.is_right());
        assert!(LegId::Leg2.is_front() && !LegId::Leg2.is_right());
        assert!(!LegId::Leg3.is_front() && LegId::Leg3.is_right());
        assert!(!LegId::Leg4.is_front() && !LegId::Leg4.is_right());
    }

    #[test]
    fn phase_names() {
        assert_eq!(Phase::ALL.len(), 15);
        assert_eq!(Phase::StepDetected.to_string(), "step_detected");
        assert_eq!(Phase::SafeHold.to_string(), "safe_hold");
        for p in Phase::ALL {
            assert_eq!(p.to_string().parse::<Phase>().unwrap(), p);
        }
        let err = "jumping".parse::<Phase>().unwrap_err();
        assert_eq!(err.to_string(), "unknown phase: \"jumping\"");
    }

    #[test]
    fn message_kinds() {
        for (i, k) in MessageKind::ALL.into_iter().enumerate() {
            assert_eq!(usize::from(k.code()), i + 1);
            assert_eq!(MessageKind::from_code(k.code()), Some(k));
            assert_eq!(k.to_string().parse::<MessageKind>().unwrap(), k);
        }
        assert_eq!(MessageKind::from_code(0), None);
        assert_eq!(MessageKind::from_code(8), None);
    }

    #[test]
    fn links() {
        for (i, l) in Link::ALL.into_iter().enumerate() {
            assert_eq!(l.index(), i);
        }
        assert_eq!(Link::Wheel.to_string(), "wheel");
    }

    #[test]
    fn event_truncation() {
        assert_eq!(truncate_to_char_boundary("abc", 2), "ab");
        assert_eq!(truncate_to_char_boundary("abc", 3), "abc");
        // 'é' is 2 bytes: cutting inside it backs off to the previous boundary.
        assert_eq!(truncate_to_char_boundary("aé", 2), "a");
        let mut s = PlannerStatus {
            header: Header::new(RobotId::new("r").unwrap(), 0, 0),
            phase: Phase::Idle,
            lifted_leg: None,
            legs_climbed: 0,
            support_polygon_m: vec![],
            target_cop_m: None,
            measured_cop_m: None,
            mos_m: None,
            event: None,
        };
        s.set_event("é".repeat(200));
        assert_eq!(s.event.as_deref().map(str::len), Some(256));
        s.set_event("ok");
        assert_eq!(s.event.as_deref(), Some("ok"));
    }
}
