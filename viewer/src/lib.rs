//! Rerun entity layout of the hwlv robot, message-to-archetype conversion and recording inspection.
//!
//! The logger hands every message to a [`Recorder`], which writes it under the entity the
//! [`Layout`] names, with the shapes of a [`RobotScene`]; [`inspect`] reads a recording back
//! through the Rerun SDK's decoder; [`record_sweep`] writes a step-height sweep and
//! [`record_envelope`] a robustness envelope.

pub mod envelope;
mod file_sink;
mod inspect;
mod layout;
mod record;
mod scene;
mod segments;
mod sweep;

pub use envelope::{record_envelope, EnvelopeAxis, EnvelopeCase, Outcome};
pub use inspect::{
    inspect, recording_id, EntityRows, InspectError, Inspection, LegPeaks, PhaseLine, Segment,
    RERUN_VERSION,
};
pub use layout::{all_entity_paths, EntityPath, Layout, FORCE_PLOT_AXES};
pub use record::{
    FileMode, RecordError, Recorder, RecorderOptions, Sink, APP_ID, DEFAULT_VIEWER_URL,
    RECEIVED_PREFIX, REFUSED_ENTITY, SIM_TIME_TIMELINE, TICK_TIMELINE,
};
pub use scene::{RobotScene, TerrainBox, WheelVisual, CAPSULE_LINKS};
pub use segments::{segment_path, segment_paths};
pub use sweep::{
    record_sweep, SweepPoint, STEP_HEIGHT_TIMELINE, SWEEP_CLIMB_TIME, SWEEP_LOAD, SWEEP_MIN_MOS,
    SWEEP_SUCCESS, SWEEP_TABLE,
};
