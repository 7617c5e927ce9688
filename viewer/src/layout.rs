//! Where each thing the robot publishes lives in a recording.
//!
//! The 3D scene is under `world/`: the terrain, the robot as a transform hierarchy (chassis, then
//! per leg its links and wheel), contact forces at each wheel, and the stability geometry on the
//! ground. Time series are under `plots/`, the planner's phases under `events`.

use hwlv_protocol::{LegId, Link, RobotId};

/// A rerun entity path, `/`-separated.
pub type EntityPath = String;

/// Axes of the per-leg force plots (the paper's Fig. 10 and 11 show F_x and F_z).
pub const FORCE_PLOT_AXES: [&str; 2] = ["fx", "fz"];

/// The entity layout of one robot in a recording.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Layout {
    robot: RobotId,
}

impl Layout {
    /// The layout for `robot`; several robots share one recording under their own ids.
    pub fn new(robot: RobotId) -> Layout {
        Layout { robot }
    }

    fn root(&self) -> String {
        format!("world/{}", self.robot.as_str())
    }

    /// Terrain boxes (ground and steps), shared by every robot.
    pub fn terrain() -> EntityPath {
        "world/terrain".into()
    }

    /// The chassis transform (ground-truth pose) and its box.
    pub fn chassis(&self) -> EntityPath {
        format!("{}/chassis", self.root())
    }

    /// One leg link, a child of the chassis. The wheel is the last link.
    pub fn link(&self, leg: LegId, link: Link) -> EntityPath {
        format!("{}/{leg}/{link}", self.chassis())
    }

    /// The contact force at a wheel as sensed by the springs (eq. 6), an arrow in {W}.
    pub fn sensed_force(&self, leg: LegId) -> EntityPath {
        format!("{}/forces/{leg}/sensed", self.root())
    }

    /// The true wheel-ground contact force from the physics, beside the sensed one.
    pub fn true_force(&self, leg: LegId) -> EntityPath {
        format!("{}/forces/{leg}/true", self.root())
    }

    /// The measured centre of pressure (eq. 9 from sensed normal forces).
    pub fn measured_cop(&self) -> EntityPath {
        format!("{}/stability/cop_measured", self.root())
    }

    /// The planner's target centre of pressure.
    pub fn target_cop(&self) -> EntityPath {
        format!("{}/stability/cop_target", self.root())
    }

    /// The whole robot's CoG projected on the ground.
    pub fn cog_ground(&self) -> EntityPath {
        format!("{}/stability/cog_ground", self.root())
    }

    /// The support polygon.
    pub fn support_polygon(&self) -> EntityPath {
        format!("{}/stability/support_polygon", self.root())
    }

    /// Margin of stability over time.
    pub fn mos_plot(&self) -> EntityPath {
        format!("plots/{}/mos", self.robot.as_str())
    }

    /// One leg's sensed force component over time (`axis` from [`FORCE_PLOT_AXES`]).
    pub fn force_plot(&self, leg: LegId, axis: &str) -> EntityPath {
        format!("plots/{}/forces/{leg}/{axis}", self.robot.as_str())
    }

    /// One joint angle over time (joint 1..=3).
    pub fn joint_plot(&self, leg: LegId, joint: usize) -> EntityPath {
        format!("plots/{}/joints/{leg}/theta{joint}", self.robot.as_str())
    }

    /// Chassis height over time.
    pub fn height_plot(&self) -> EntityPath {
        format!("plots/{}/chassis/height", self.robot.as_str())
    }

    /// Chassis pitch over time.
    pub fn pitch_plot(&self) -> EntityPath {
        format!("plots/{}/chassis/pitch", self.robot.as_str())
    }

    /// The planner's phases and the paper's events, as a text log.
    pub fn events(&self) -> EntityPath {
        format!("events/{}", self.robot.as_str())
    }
}

/// Every entity path of one robot's layout (for checks and for `hwlv inspect`).
pub fn all_entity_paths(layout: &Layout) -> Vec<EntityPath> {
    let mut out = vec![
        Layout::terrain(),
        layout.chassis(),
        layout.measured_cop(),
        layout.target_cop(),
        layout.cog_ground(),
        layout.support_polygon(),
        layout.mos_plot(),
        layout.height_plot(),
        layout.pitch_plot(),
        layout.events(),
    ];
    for leg in LegId::ALL {
        for link in Link::ALL {
            out.push(layout.link(leg, link));
        }
        out.push(layout.sensed_force(leg));
        out.push(layout.true_force(leg));
        for axis in FORCE_PLOT_AXES {
            out.push(layout.force_plot(leg, axis));
        }
        for joint in 1..=3 {
            out.push(layout.joint_plot(leg, joint));
        }
    }
    out
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn paths_are_unique_and_well_formed() {
        let layout = Layout::new(RobotId::new("hwlv1").unwrap());
        let paths = all_entity_paths(&layout);
        let mut sorted = paths.clone();
        sorted.sort();
        sorted.dedup();
        assert_eq!(sorted.len(), paths.len(), "duplicate entity paths");
        for p in &paths {
            assert!(
                !p.starts_with('/') && !p.ends_with('/') && !p.contains("//"),
                "{p}"
            );
            assert!(
                p.chars()
                    .all(|c| c.is_ascii_alphanumeric() || "/_-".contains(c)),
                "{p}"
            );
        }
        // Links hang under the chassis, so the chassis transform moves them.
        assert!(layout
            .link(LegId::Leg3, Link::Wheel)
            .starts_with(&layout.chassis()));
    }

    #[test]
    fn robots_do_not_collide() {
        let a = all_entity_paths(&Layout::new(RobotId::new("a").unwrap()));
        let b = all_entity_paths(&Layout::new(RobotId::new("b").unwrap()));
        let shared: Vec<_> = a.iter().filter(|p| b.contains(p)).collect();
        assert_eq!(shared, vec![&Layout::terrain()]);
    }
}
