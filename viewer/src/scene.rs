//! The shapes the recording draws, as plain numbers: the logger fills them from the robot model
//! and the terrain (this crate never depends on the simulator), the recorder logs them once as
//! static data under the entities of the [`Layout`](crate::Layout).

use hwlv_protocol::Link;

/// Links of a leg drawn as capsules (the wheel is drawn as a wheel).
pub const CAPSULE_LINKS: [Link; 4] = [Link::Hip, Link::Thigh, Link::Shank, Link::Sensor];

/// How a wheel looks.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum WheelVisual {
    /// A cylinder whose axle is the wheel frame's y axis (as the plant builds it).
    Cylinder { radius_m: f64, width_m: f64 },
    /// A ball.
    Ball { radius_m: f64 },
}

/// The robot's visible shapes, each in the frame of the body whose pose the ground truth
/// carries (the chassis, or one link with its origin at its joint).
#[derive(Clone, Debug, PartialEq)]
pub struct RobotScene {
    /// Half extents of the chassis box, m.
    pub chassis_half_m: [f64; 3],
    /// Radius of every link capsule, m.
    pub link_radius_m: f64,
    /// Per leg (in `LegId` order) and per link of [`CAPSULE_LINKS`]: the far end of the link's
    /// segment in the link's own frame (the segment starts at the origin, the link's joint).
    pub link_segments_m: [[[f64; 3]; 4]; 4],
    pub wheel: WheelVisual,
}

/// One terrain box, axis-aligned, m.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TerrainBox {
    pub centre_m: [f64; 3],
    pub half_size_m: [f64; 3],
}
