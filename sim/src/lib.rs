//! Robot description (DH kinematics, Jacobian, force sensor, stability geometry), configuration and plant of the hwlv robot.
//!
//! Pure and deterministic: no zenoh, no clock, no I/O beyond reading a configuration file.
//! Geometry is in nalgebra; frames live in names (`ankle_in_platform`, `world_from_platform`).

pub mod config;
pub mod kinematics;
pub mod plant;
pub mod robot;
pub mod sensor;
pub mod stability;
pub mod terrain;

pub use config::{BoundsMode, Config, ConfigError, OutOfRange, WheelShape};
pub use hwlv_protocol::LegId;
pub use kinematics::{IkError, IkSolution, JointAngles, LegGeometry};
pub use plant::{Plant, PlantError};
pub use robot::{LegJoints, RobotModel};
pub use sensor::{ForceSensor, SpringDeflection};
pub use stability::{centre_of_pressure, SupportPolygon};
pub use terrain::Terrain;
