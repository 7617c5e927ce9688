//! The hwlv services (plant, sensing, leg control, gait planner, logger) as pure cores in thin shells, and the `hwlv` binary.
//!
//! Each service's algorithm is a plain struct or function stepping state from inputs; the shells
//! that connect them over zenoh are thin. This crate also holds the command-line interface.

pub mod alive;
pub mod bench;
pub mod checkpoint;
pub mod cli;
pub mod cold_build;
pub mod conic;
pub mod distributed;
pub mod faults;
pub mod inbox;
pub mod leg_control;
pub mod log_batch;
pub mod logger;
pub mod metrics;
pub mod net;
pub mod planner;
pub mod sensing;
pub mod sweep;
