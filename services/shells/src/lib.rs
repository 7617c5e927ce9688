//! The hwlv services over zenoh: the cores' async shells, the plant's clock, the fault layer, liveliness, checkpoints, in-process and direct runs.
//!
//! Every service is a core of `hwlv-cores` (or the plant of `hwlv-sim`) in a small async task
//! that talks only over the keys of `hwlv-protocol`.

pub mod alive;
pub mod checkpoint;
pub mod clock;
pub mod direct;
pub mod faults;
pub mod in_process;
pub mod log_batch;
pub mod net;
pub mod recording;
pub mod report;
pub mod shell;
pub mod wire;
