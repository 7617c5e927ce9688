//! The hwlv plant: the rapier simulation of the robot model on its terrain.
//!
//! Targets in, `SensorReadings` and `GroundTruth` out. Deterministic; no zenoh, no clock. The
//! robot it simulates is `hwlv-model`'s, from the same configuration.

pub mod plant;
pub mod terrain;

pub use plant::{Plant, PlantError};
pub use terrain::Terrain;
