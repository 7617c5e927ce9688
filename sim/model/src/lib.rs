//! The hwlv robot model: configuration, DH kinematics and Jacobian, force sensor, stability geometry, MJCF and URDF export (no physics engine, no transport).
//!
//! Everything a controller of the real robot needs to know about it, and nothing about how it is
//! simulated: pure and deterministic, no I/O beyond reading a configuration file. Geometry is in
//! nalgebra; frames live in names (`ankle_in_platform`, `world_from_platform`).

pub mod config;
pub mod export;
pub mod kinematics;
pub mod robot;
pub mod sensor;
pub mod stability;

pub use config::{BoundsMode, Config, ConfigError, OutOfRange, WheelShape};
pub use hwlv_protocol::LegId;
pub use kinematics::{IkError, IkSolution, JointAngles, LegGeometry};
pub use robot::{LegJoints, RobotModel};
pub use sensor::{ForceSensor, SpringDeflection};
pub use stability::{centre_of_pressure, SupportPolygon};
