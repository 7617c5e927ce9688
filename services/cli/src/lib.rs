//! The `hwlv` command line: climbs, services, launches, the router, recordings, exports, the bench and the sweep.
//!
//! A shell over `hwlv-shells` (the services over zenoh, in-process and direct runs) and
//! `hwlv-cores`; it holds no algorithm of its own beyond what a measurement needs.

pub mod bench;
pub mod cli;
pub mod cold_build;
pub mod envelope;
pub mod error;
pub mod measure;
pub mod sweep;
