//! The 2-DoF spring force sensor of section III.C and eq. (6).
//!
//! Along the shank, above the wheel: a revolute joint with a torsional spring (pivot at
//! `r + L` from the ankle), then a prismatic joint with a linear spring of length `L`. The force
//! at the sensor tip (the wheel axle) is resolved in the ankle frame {4} (x4 along the shank
//! towards the wheel, z4 the knee axis):
//!
//! - `4F_x = K_sl (L − L0)`: the linear spring; compression (`L < L0`) means the ground pushes the
//!   wheel up the shank.
//! - `4F_y = −K_st (θ − θ0) / (r + L)`: the torsional spring. `θ` is measured about −z4 as in the
//!   paper's Fig. 3, so a tip pushed along +y4 turns the spring by a negative `θ − θ0`.
//! - `4F_z = 0`: the sensor does not measure across the leg plane.
//!
//! The paper's model puts the force at the tip. A force on the wheel rim below the axle (traction at
//! the ground contact) has a longer lever and reads as a larger `F_y` (docs/paper.md §2).

use nalgebra::{Rotation3, Vector3};

use crate::config::SensorConfig;
use crate::kinematics::{world_from_platform, JointAngles, LegGeometry};

/// The two spring deflections a real sensor measures.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct SpringDeflection {
    /// `L − L0`, metres (negative when compressed).
    pub extension_m: f64,
    /// `θ − θ0`, radians, about −z4.
    pub torsion_rad: f64,
}

/// Sensor parameters (section III.C).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ForceSensor {
    /// `K_sl`, N/m.
    pub linear_stiffness_n_per_m: f64,
    /// `K_st`, Nm/rad.
    pub torsional_stiffness_nm_per_rad: f64,
    /// `r`, m.
    pub lever_m: f64,
    /// `L0`, m.
    pub rest_length_m: f64,
}

impl ForceSensor {
    pub fn from_config(c: &SensorConfig) -> ForceSensor {
        ForceSensor {
            linear_stiffness_n_per_m: c.linear_stiffness_n_per_m,
            torsional_stiffness_nm_per_rad: c.torsional_stiffness_nm_per_rad,
            lever_m: c.lever_m,
            rest_length_m: c.rest_length_m,
        }
    }

    /// The lever of the torsional spring, `r + L`.
    pub fn torsion_arm_m(&self, d: &SpringDeflection) -> f64 {
        self.lever_m + self.rest_length_m + d.extension_m
    }

    /// Section III.C: the force at the sensor tip in {4} from the spring deflections.
    pub fn force_in_sensor(&self, d: &SpringDeflection) -> Vector3<f64> {
        Vector3::new(
            self.linear_stiffness_n_per_m * d.extension_m,
            -self.torsional_stiffness_nm_per_rad * d.torsion_rad / self.torsion_arm_m(d),
            0.0,
        )
    }

    /// The inverse of [`Self::force_in_sensor`]: the deflections a force in {4} causes. The z4
    /// component is not measured and is ignored.
    pub fn deflection_from_sensor_force(&self, f4: &Vector3<f64>) -> SpringDeflection {
        let extension_m = f4.x / self.linear_stiffness_n_per_m;
        let arm = self.lever_m + self.rest_length_m + extension_m;
        SpringDeflection {
            extension_m,
            torsion_rad: -f4.y * arm / self.torsional_stiffness_nm_per_rad,
        }
    }

    /// Eq. (6): `wF = wRp · pR0 · 0R4 · 4F`, the sensed force in {W}. It is the wheel-ground
    /// contact force minus the wheel's weight.
    pub fn force_in_world(
        &self,
        leg: &LegGeometry,
        q: &JointAngles,
        roll_rad: f64,
        pitch_rad: f64,
        d: &SpringDeflection,
    ) -> Vector3<f64> {
        world_from_sensor(leg, q, roll_rad, pitch_rad) * self.force_in_sensor(d)
    }

    /// The deflections that a force given in {W} causes (its component along z4 is not sensed).
    pub fn deflection_from_world_force(
        &self,
        leg: &LegGeometry,
        q: &JointAngles,
        roll_rad: f64,
        pitch_rad: f64,
        f_world: &Vector3<f64>,
    ) -> SpringDeflection {
        let f4 = world_from_sensor(leg, q, roll_rad, pitch_rad).inverse() * f_world;
        self.deflection_from_sensor_force(&f4)
    }
}

/// `wRp · pR0 · 0R4`: the rotation of the ankle frame {4} in {W}.
pub fn world_from_sensor(
    leg: &LegGeometry,
    q: &JointAngles,
    roll_rad: f64,
    pitch_rad: f64,
) -> Rotation3<f64> {
    world_from_platform(roll_rad, pitch_rad) * leg.platform_from_ankle_rotation(q)
}
