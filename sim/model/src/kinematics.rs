//! Leg kinematics of section III.A-B: the modified-DH chain of Table I, eq. (1)-(5), and inverse
//! kinematics.
//!
//! Frames: {P} platform at the chassis centre (x forward, y left, z up); {W} world, same origin,
//! z along gravity, no yaw (eq. 2); {0} fixed end of the hip; {1}-{3} the rotary joints; {4} the
//! ankle (force sensor) frame, x4 along the shank towards the wheel.

use nalgebra::{Isometry3, Matrix3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};

use crate::LegId;

/// Joint angles (θ1 hip abduction, θ2 hip pitch, θ3 knee) of one leg, radians.
pub type JointAngles = Vector3<f64>;

/// Which way a knee bends: front knees to θ3 < 0, rear knees to θ3 > 0.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum KneeBend {
    Negative,
    Positive,
}

impl KneeBend {
    fn sign(self) -> f64 {
        match self {
            KneeBend::Negative => -1.0,
            KneeBend::Positive => 1.0,
        }
    }
}

/// Angle limits of one joint, radians.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct JointLimits {
    pub min_rad: f64,
    pub max_rad: f64,
}

impl JointLimits {
    pub fn contains(&self, angle_rad: f64) -> bool {
        angle_rad >= self.min_rad - 1e-12 && angle_rad <= self.max_rad + 1e-12
    }

    /// How far `angle_rad` lies within `margin_rad` of either limit (or past it), rad; 0 where
    /// it keeps the margin.
    pub fn into_margin(&self, angle_rad: f64, margin_rad: f64) -> f64 {
        (self.min_rad + margin_rad - angle_rad)
            .max(angle_rad - (self.max_rad - margin_rad))
            .max(0.0)
    }
}

/// Why an ankle target has no inverse-kinematics solution.
#[derive(Clone, Debug, PartialEq, thiserror::Error, serde::Serialize, serde::Deserialize)]
pub enum IkError {
    /// The target lies farther from the hip than the straightened leg (plus the knee margin) reaches.
    #[error("{leg}: ankle target is {excess_m:.4} m beyond the leg's reach")]
    BeyondReach { leg: LegId, excess_m: f64 },
    /// The target lies closer to the hip than the most bent knee allows.
    #[error("{leg}: ankle target is {deficit_m:.4} m closer to the hip than the knee can fold")]
    TooClose { leg: LegId, deficit_m: f64 },
    /// The target lies on the hip abduction axis, inside the L1 offset.
    #[error("{leg}: ankle target lies within the hip offset L1 of the abduction axis")]
    InsideHipOffset { leg: LegId },
    /// A joint would leave its limits.
    #[error("{leg}: joint θ{joint} = {angle_deg:.2}° is outside its limits [{min_deg:.1}°, {max_deg:.1}°]")]
    JointLimit {
        leg: LegId,
        joint: usize,
        angle_deg: f64,
        min_deg: f64,
        max_deg: f64,
    },
    /// The target has a non-finite coordinate.
    #[error("{leg}: ankle target is not finite")]
    NotFinite { leg: LegId },
}

/// A solution of the inverse kinematics, with how close it is to the knee singularity.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct IkSolution {
    pub angles: JointAngles,
    /// |θ3|: the angle left before the knee straightens (the workspace singularity), radians.
    pub knee_margin_rad: f64,
    /// How much farther the straightened leg would reach, metres.
    pub reach_margin_m: f64,
}

/// The geometry of one leg chain (Table I and eq. 1).
#[derive(Clone, Debug, PartialEq)]
pub struct LegGeometry {
    pub leg: LegId,
    /// Origin of frame {0} in {P}: (L_x0, L_y0, L_z0) with this leg's signs.
    pub hip_in_platform_m: Vector3<f64>,
    /// L1 with this leg's sign (+ right legs, − left legs).
    pub l1_m: f64,
    pub l2_m: f64,
    pub l3_m: f64,
    pub knee: KneeBend,
    pub limits: [JointLimits; 3],
    pub nominal: JointAngles,
}

/// One row of the modified (Craig) DH table: `T = RotX(α) · TransX(a) · RotZ(θ) · TransZ(d)`.
fn craig_dh(alpha: f64, a: f64, theta: f64, d: f64) -> Isometry3<f64> {
    let rot_x = Isometry3::from_parts(
        Translation3::identity(),
        UnitQuaternion::from_axis_angle(&Vector3::x_axis(), alpha),
    );
    let trans_x = Isometry3::translation(a, 0.0, 0.0);
    let rot_z = Isometry3::from_parts(
        Translation3::identity(),
        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), theta),
    );
    let trans_z = Isometry3::translation(0.0, 0.0, d);
    rot_x * trans_x * rot_z * trans_z
}

/// Eq. (2): rotation from {P} to {W} from the platform roll α and pitch β, `R = Rx(α) Ry(β)`.
pub fn world_from_platform(roll_rad: f64, pitch_rad: f64) -> Rotation3<f64> {
    Rotation3::from_axis_angle(&Vector3::x_axis(), roll_rad)
        * Rotation3::from_axis_angle(&Vector3::y_axis(), pitch_rad)
}

/// Eq. (1) rotation, with the erratum: third row `[-1 0 0]` (a +90° rotation about y).
pub fn platform_from_hip0_rotation() -> Rotation3<f64> {
    Rotation3::from_matrix_unchecked(Matrix3::new(
        0.0, 0.0, 1.0, //
        0.0, 1.0, 0.0, //
        -1.0, 0.0, 0.0,
    ))
}

impl LegGeometry {
    /// Eq. (1): the pose of frame {0} in {P}.
    pub fn platform_from_hip0(&self) -> Isometry3<f64> {
        Isometry3::from_parts(
            Translation3::from(self.hip_in_platform_m),
            UnitQuaternion::from_rotation_matrix(&platform_from_hip0_rotation()),
        )
    }

    /// The four Table I transforms `{i-1} ← {i}`, i = 1..4.
    pub fn dh_transforms(&self, q: &JointAngles) -> [Isometry3<f64>; 4] {
        [
            craig_dh(0.0, 0.0, q[0], 0.0),
            craig_dh(std::f64::consts::FRAC_PI_2, 0.0, q[1], self.l1_m),
            craig_dh(0.0, self.l2_m, q[2], 0.0),
            craig_dh(0.0, self.l3_m, 0.0, 0.0),
        ]
    }

    /// Poses of frames {1}..{4} in {P}, by chaining eq. (1) and Table I.
    pub fn frames_in_platform(&self, q: &JointAngles) -> [Isometry3<f64>; 4] {
        let t = self.dh_transforms(q);
        let mut pose = self.platform_from_hip0();
        let mut out = [Isometry3::identity(); 4];
        for (o, ti) in out.iter_mut().zip(t.iter()) {
            pose *= ti;
            *o = pose;
        }
        out
    }

    /// The ankle (origin of {4}) in frame {0}, closed form of `0T4`.
    pub fn ankle_in_hip0(&self, q: &JointAngles) -> Point3<f64> {
        let (s1, c1) = q[0].sin_cos();
        let (s2, c2) = q[1].sin_cos();
        let (s23, c23) = (q[1] + q[2]).sin_cos();
        let u = self.l2_m * c2 + self.l3_m * c23;
        let v = self.l2_m * s2 + self.l3_m * s23;
        Point3::new(c1 * u + s1 * self.l1_m, s1 * u - c1 * self.l1_m, v)
    }

    /// The ankle in {P}: `pT0 · 0T4` (eq. 1 and Table I).
    pub fn ankle_in_platform(&self, q: &JointAngles) -> Point3<f64> {
        let p0 = self.ankle_in_hip0(q);
        Point3::from(platform_from_hip0_rotation() * p0.coords + self.hip_in_platform_m)
    }

    /// Eq. (3): the ankle in {W} (origin at the chassis centre) for platform roll and pitch.
    pub fn ankle_in_world(&self, q: &JointAngles, roll_rad: f64, pitch_rad: f64) -> Point3<f64> {
        world_from_platform(roll_rad, pitch_rad) * self.ankle_in_platform(q)
    }

    /// How far {4} has turned about −z4, the wheel's forward-rolling axis, relative to {P}: the
    /// pitch joints turn it by θ2 + θ3 about +z4 (`0R4`). A wheel braked on its shank turns,
    /// and rolls on the ground, by this much as the leg pitches; the wheel's encoder does not see it.
    pub fn ankle_turn_about_axle_rad(q: &JointAngles) -> f64 {
        -(q[1] + q[2])
    }

    /// Rotation of the ankle frame {4} in {0}, `0R4`.
    pub fn hip0_from_ankle_rotation(&self, q: &JointAngles) -> Rotation3<f64> {
        // {2} is RotZ(θ1) · RotX(π/2) · RotZ(θ2); {3} and {4} add RotZ(θ3).
        Rotation3::from_axis_angle(&Vector3::z_axis(), q[0])
            * Rotation3::from_axis_angle(&Vector3::x_axis(), std::f64::consts::FRAC_PI_2)
            * Rotation3::from_axis_angle(&Vector3::z_axis(), q[1] + q[2])
    }

    /// Rotation of {4} in {P}, `pR0 · 0R4`.
    pub fn platform_from_ankle_rotation(&self, q: &JointAngles) -> Rotation3<f64> {
        platform_from_hip0_rotation() * self.hip0_from_ankle_rotation(q)
    }

    /// The analytic Jacobian `0J` of the ankle position in {0} with respect to θ.
    pub fn jacobian_hip0(&self, q: &JointAngles) -> Matrix3<f64> {
        let (s1, c1) = q[0].sin_cos();
        let (s2, c2) = q[1].sin_cos();
        let (s23, c23) = (q[1] + q[2]).sin_cos();
        let u = self.l2_m * c2 + self.l3_m * c23;
        let v = self.l2_m * s2 + self.l3_m * s23;
        let u3 = -self.l3_m * s23;
        let v3 = self.l3_m * c23;
        Matrix3::new(
            -s1 * u + c1 * self.l1_m,
            c1 * -v,
            c1 * u3, //
            c1 * u + s1 * self.l1_m,
            s1 * -v,
            s1 * u3, //
            0.0,
            u,
            v3,
        )
    }

    /// The Jacobian in {P}, `pR0 · 0J`.
    pub fn jacobian_platform(&self, q: &JointAngles) -> Matrix3<f64> {
        platform_from_hip0_rotation().matrix() * self.jacobian_hip0(q)
    }

    /// Eq. (4): the Jacobian in {W}, `wJ = wRp · pR0 · 0J`; eq. (5) is `v = wJ θ̇`.
    pub fn jacobian_world(&self, q: &JointAngles, roll_rad: f64, pitch_rad: f64) -> Matrix3<f64> {
        world_from_platform(roll_rad, pitch_rad).matrix() * self.jacobian_platform(q)
    }

    /// The largest ankle distance from frame {2}'s origin with |θ3| ≥ `knee_margin_rad`.
    pub fn max_reach_m(&self, knee_margin_rad: f64) -> f64 {
        self.reach_at_knee(knee_margin_rad)
    }

    fn reach_at_knee(&self, knee_rad: f64) -> f64 {
        (self.l2_m * self.l2_m
            + self.l3_m * self.l3_m
            + 2.0 * self.l2_m * self.l3_m * knee_rad.cos())
        .max(0.0)
        .sqrt()
    }

    fn knee_limits(&self) -> JointLimits {
        self.limits[2]
    }

    /// Inverse kinematics for an ankle target in {P}, on this leg's knee branch.
    ///
    /// Refuses targets out of reach (naming by how much), within `knee_margin_rad` of the knee
    /// singularity, or beyond the joint limits; never returns NaN.
    pub fn inverse(
        &self,
        ankle_in_platform: &Point3<f64>,
        knee_margin_rad: f64,
    ) -> Result<IkSolution, IkError> {
        let leg = self.leg;
        if !(ankle_in_platform.coords.iter().all(|c| c.is_finite())) {
            return Err(IkError::NotFinite { leg });
        }
        // Into frame {0}: p0 = pR0ᵀ (p − hip).
        let p0 = platform_from_hip0_rotation().inverse()
            * (ankle_in_platform.coords - self.hip_in_platform_m);
        let (x, y, z) = (p0[0], p0[1], p0[2]);
        let rho2 = x * x + y * y - self.l1_m * self.l1_m;
        if rho2 <= 0.0 {
            return Err(IkError::InsideHipOffset { leg });
        }
        let v = z;
        // The leg plane holds the ankle below the hip (u > 0) or above it (u < 0); take the
        // branch within the joint limits, preferring u > 0.
        let mut first_error = None;
        for u in [rho2.sqrt(), -rho2.sqrt()] {
            match self.inverse_in_plane(x, y, u, v, knee_margin_rad) {
                Ok(s) => return Ok(s),
                Err(e) => {
                    if first_error.is_none() {
                        first_error = Some(e);
                    }
                }
            }
        }
        Err(first_error.unwrap_or(IkError::NotFinite { leg }))
    }

    /// IK with the in-plane coordinate `u` chosen: θ1 from (x, y) = RotZ(θ1)(u, −L1), then the
    /// planar two-link knee and hip pitch.
    fn inverse_in_plane(
        &self,
        x: f64,
        y: f64,
        u: f64,
        v: f64,
        knee_margin_rad: f64,
    ) -> Result<IkSolution, IkError> {
        let leg = self.leg;
        let theta1 = wrap_angle(y.atan2(x) - (-self.l1_m).atan2(u));
        let d = (u * u + v * v).sqrt();
        let max_reach = self.reach_at_knee(knee_margin_rad);
        if d > max_reach {
            return Err(IkError::BeyondReach {
                leg,
                excess_m: d - max_reach,
            });
        }
        let knee = self.knee_limits();
        let max_fold = knee.min_rad.abs().max(knee.max_rad.abs());
        let min_reach = self.reach_at_knee(max_fold);
        if d < min_reach {
            return Err(IkError::TooClose {
                leg,
                deficit_m: min_reach - d,
            });
        }
        let c3 = ((d * d - self.l2_m * self.l2_m - self.l3_m * self.l3_m)
            / (2.0 * self.l2_m * self.l3_m))
            .clamp(-1.0, 1.0);
        let theta3 = self.knee.sign() * c3.acos();
        let theta2 =
            v.atan2(u) - (self.l3_m * theta3.sin()).atan2(self.l2_m + self.l3_m * theta3.cos());
        let angles = JointAngles::new(theta1, wrap_angle(theta2), theta3);
        for (j, lim) in self.limits.iter().enumerate() {
            if !lim.contains(angles[j]) {
                return Err(IkError::JointLimit {
                    leg,
                    joint: j + 1,
                    angle_deg: angles[j].to_degrees(),
                    min_deg: lim.min_rad.to_degrees(),
                    max_deg: lim.max_rad.to_degrees(),
                });
            }
        }
        Ok(IkSolution {
            angles,
            knee_margin_rad: theta3.abs(),
            reach_margin_m: self.reach_at_knee(0.0) - d,
        })
    }

    /// The hip abduction θ1 that points this leg's plane at an ankle target in {P} with the
    /// ankle below the hip (the branch [`LegKinematics::inverse`] prefers), whatever the joint
    /// limits and the reach: how far a leg at or past its end stop would have to turn. `None`
    /// for a target within the hip offset L1 of the abduction axis, or not finite.
    pub fn abduction_rad(&self, ankle_in_platform: &Point3<f64>) -> Option<f64> {
        let p0 = platform_from_hip0_rotation().inverse()
            * (ankle_in_platform.coords - self.hip_in_platform_m);
        let rho2 = p0[0] * p0[0] + p0[1] * p0[1] - self.l1_m * self.l1_m;
        (rho2 > 0.0 && rho2.is_finite())
            .then(|| wrap_angle(p0[1].atan2(p0[0]) - (-self.l1_m).atan2(rho2.sqrt())))
    }

    /// Inverse kinematics for `target`, or, when it is out of reach, for the nearest point on
    /// the line from the hip to the target that the leg reaches (bisection, continuous in the
    /// target). `None` if even halfway to the hip is unreachable.
    pub fn inverse_or_nearest(
        &self,
        target: &Point3<f64>,
        knee_margin_rad: f64,
    ) -> Option<IkSolution> {
        if let Ok(s) = self.inverse(target, knee_margin_rad) {
            return Some(s);
        }
        let hip = Point3::from(self.hip_in_platform_m);
        let at = |f: f64| {
            self.inverse(&(hip + (target - hip) * f), knee_margin_rad)
                .ok()
        };
        let (mut lo, mut hi) = (0.5, 1.0);
        let mut best = at(lo)?;
        for _ in 0..50 {
            let mid = 0.5 * (lo + hi);
            match at(mid) {
                Some(s) => {
                    lo = mid;
                    best = s;
                }
                None => hi = mid,
            }
        }
        Some(best)
    }

    /// The range of ankle x in {P} reachable at this ankle's current y and z, keeping
    /// `knee_margin_rad` from the knee singularity and inside the joint limits.
    ///
    /// Returns `None` if no x is reachable at that height.
    pub fn reachable_x_range(
        &self,
        ankle_in_platform: &Point3<f64>,
        knee_margin_rad: f64,
    ) -> Option<(f64, f64)> {
        let p0 = platform_from_hip0_rotation().inverse()
            * (ankle_in_platform.coords - self.hip_in_platform_m);
        let rho2 = p0[0] * p0[0] + p0[1] * p0[1] - self.l1_m * self.l1_m;
        if rho2 <= 0.0 {
            return None;
        }
        let max_reach = self.reach_at_knee(knee_margin_rad);
        let half2 = max_reach * max_reach - rho2;
        if half2 < 0.0 {
            return None;
        }
        let half = half2.sqrt();
        let x_hip = self.hip_in_platform_m[0];
        let ok = |x: f64| {
            self.inverse(
                &Point3::new(x, ankle_in_platform[1], ankle_in_platform[2]),
                knee_margin_rad,
            )
            .is_ok()
        };
        // The knee bounds the range to [x_hip − half, x_hip + half]; joint limits may shrink it.
        // Find a feasible interior point, then bisect each end against the joint limits.
        let lo_end = x_hip - half * (1.0 - 1e-12);
        let hi_end = x_hip + half * (1.0 - 1e-12);
        let samples = 64;
        let inside = (0..=samples)
            .map(|i| lo_end + (hi_end - lo_end) * i as f64 / samples as f64)
            .filter(|&x| ok(x))
            .collect::<Vec<_>>();
        let (&first, &last) = (inside.first()?, inside.last()?);
        let bisect = |mut good: f64, mut bad: f64| {
            if ok(bad) {
                return bad;
            }
            for _ in 0..60 {
                let mid = 0.5 * (good + bad);
                if ok(mid) {
                    good = mid;
                } else {
                    bad = mid;
                }
            }
            good
        };
        Some((bisect(first, lo_end), bisect(last, hi_end)))
    }
}

/// Wraps an angle into (−π, π].
pub fn wrap_angle(a: f64) -> f64 {
    let two_pi = 2.0 * std::f64::consts::PI;
    let mut w = a % two_pi;
    if w > std::f64::consts::PI {
        w -= two_pi;
    } else if w <= -std::f64::consts::PI {
        w += two_pi;
    }
    w
}
