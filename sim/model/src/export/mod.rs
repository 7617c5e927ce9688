//! The robot as MJCF (MuJoCo) and URDF, written from the same [`Config`](crate::Config) and
//! [`RobotModel`] the plant builds its rapier bodies from, so that a MuJoCo model or a ROS view
//! cannot drift from it. [`mjcf`] and [`urdf`] say where each format approximates the plant.
//!
//! Both carry the plant's bodies: the chassis box and, per leg, the hip link, thigh, shank, the
//! sensor's arm and slider (half the sensor mass each) and the wheel. Each has the mass of its
//! plant collider and that collider's centre of mass and inertia, by the formulas rapier uses:
//! a capsule of radius `sim.link_radius_m` from joint to joint, the wheel a ball or a cylinder
//! (`wheel.shape`), the chassis a box. The joints of each leg, named `<leg>_<suffix>` with the
//! leg's protocol name (`leg1` .. `leg4`) and a suffix of [`JOINTS`]:
//!
//! - `abd`, `hip`, `knee`: θ1, θ2, θ3 of the DH model (what the encoders read), rad;
//! - `tor`: the sensor's torsion angle θ about −z4 (its reading `spring_torsion_rad` is θ − θ0);
//! - `sl`: the sensor's spring extension L − L0 along x4 (the reading `spring_extension_m`), m;
//! - `whl`: the wheel, positive when it rolls the leg forward (the encoder's sign), rad.

use std::fmt;

use nalgebra::Vector3;

use crate::robot::{RobotModel, START_CLEARANCE_M};
use crate::LegId;

mod chain;
mod mjcf;
mod urdf;

pub(crate) use chain::{chassis, legs, Body, Joint, JointKind, Shape};
pub use mjcf::{mjcf, TERRAIN_MARKER};
pub use urdf::{ankle_link, urdf, BASE_LINK, VELOCITY_LIMIT};

/// Joint name suffixes along a leg, from the chassis to the wheel.
pub const JOINTS: [&str; 6] = ["abd", "hip", "knee", "tor", "sl", "whl"];

/// Link (MJCF body) name suffixes along a leg; link `k` is moved by joint `k`. The hip link says
/// `_link` so that it does not read as the hip pitch joint.
pub const LINKS: [&str; 6] = [
    "hip_link",
    "thigh",
    "shank",
    "sensor_arm",
    "sensor_slider",
    "wheel",
];

/// The MuJoCo anchor script (`anchor/mujoco_bench.py`), which times MuJoCo on [`mjcf`]'s model.
pub const MUJOCO_ANCHOR_PY: &str = include_str!("../../anchor/mujoco_bench.py");

/// The name of joint `k` (0 to 5, [`JOINTS`]) of `leg`, such as `leg1_abd`.
pub fn joint_name(leg: LegId, k: usize) -> String {
    format!("{}_{}", leg.as_str(), JOINTS[k])
}

/// The name of link `k` (0 to 5, [`LINKS`]) of `leg`, such as `leg1_wheel`.
pub fn link_name(leg: LegId, k: usize) -> String {
    format!("{}_{}", leg.as_str(), LINKS[k])
}

/// The chassis height at which the plant starts the robot on flat ground: the nominal wheels
/// [`START_CLEARANCE_M`] above z = 0.
pub fn stand_height_m(model: &RobotModel) -> f64 {
    let lowest = model
        .nominal_ankles()
        .iter()
        .map(|a| a.z)
        .fold(f64::INFINITY, f64::min);
    model.wheel_radius_m - lowest + START_CLEARANCE_M
}

/// A number as the XML files write it: the shortest decimal that reads back as the same f64,
/// with rounding noise below 1e-12 and −0 written as 0.
pub(crate) struct Num(pub f64);

impl fmt::Display for Num {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let x = if self.0.abs() < 1e-12 { 0.0 } else { self.0 };
        write!(f, "{x}")
    }
}

/// Numbers separated by spaces.
pub(crate) struct Nums<'a>(pub &'a [f64]);

impl fmt::Display for Nums<'_> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        for (i, x) in self.0.iter().enumerate() {
            write!(f, "{}{}", if i == 0 { "" } else { " " }, Num(*x))?;
        }
        Ok(())
    }
}

/// A vector as `x y z`.
pub(crate) struct Xyz(pub Vector3<f64>);

impl fmt::Display for Xyz {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{} {} {}", Num(self.0.x), Num(self.0.y), Num(self.0.z))
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use crate::config::Config;

    #[test]
    fn stand_height_puts_the_wheels_on_the_ground() {
        let model = RobotModel::from_config(&Config::default());
        let z0 = stand_height_m(&model);
        for a in model.nominal_ankles() {
            let bottom = z0 + a.z - model.wheel_radius_m;
            assert!((bottom - START_CLEARANCE_M).abs() < 1e-12, "{bottom}");
        }
    }

    #[test]
    fn numbers_round_trip_and_drop_noise() {
        assert_eq!(Num(-0.0).to_string(), "0");
        assert_eq!(Num(1e-17).to_string(), "0");
        assert_eq!(Num(5.0).to_string(), "5");
        let x = 50f64.to_radians();
        assert_eq!(Num(x).to_string().parse::<f64>().unwrap(), x);
        assert_eq!(Xyz(Vector3::new(1.0, -0.5, 0.0)).to_string(), "1 -0.5 0");
    }
}
