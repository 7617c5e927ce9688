//! The hwlv controllers as pure cores: sensing, leg control, gait planner and its optimisers, the logger's checks, ground-truth metrics (no transport, no physics engine).
//!
//! Each core is a plain struct stepping its state from its inputs and the messages' sim time.
//! This crate cannot reach zenoh, tokio or rapier: the shells (`hwlv-shells`) connect the cores
//! over zenoh, and a controller for the real robot can be built from this crate and `hwlv-model`.

pub mod conic;
pub mod inbox;
pub mod leg_control;
pub mod logger;
pub mod metrics;
pub mod planner;
pub mod sensing;
#[cfg(test)]
mod testing;
