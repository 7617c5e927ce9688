//! Rerun entity layout of the hwlv robot, message-to-archetype conversion and recording inspection.
//!
//! This first part is the entity layout: one function per entity, so that the logger, the
//! blueprint and `hwlv inspect` name every entity the same way. The rerun conversion and the
//! recording reader build on it.

mod layout;

pub use layout::{all_entity_paths, EntityPath, Layout, FORCE_PLOT_AXES};
