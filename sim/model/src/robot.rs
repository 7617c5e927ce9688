//! The robot description: four leg chains on a chassis, their masses, the force sensor and the
//! wheel, built from the [`Config`] once. The plant, the controllers and the logger all use it.

use nalgebra::{Point2, Point3, Vector3};

use crate::config::Config;
use crate::kinematics::{JointAngles, JointLimits, KneeBend, LegGeometry};
use crate::sensor::ForceSensor;
use crate::LegId;

/// How far above the ground the wheels start, m: the robot is placed just clear of it.
pub const START_CLEARANCE_M: f64 = 1e-4;

/// Where a leg's link masses sit, in {P}, for one posture.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LegMassPoints {
    pub hip_m: Point3<f64>,
    pub thigh_m: Point3<f64>,
    pub shank_m: Point3<f64>,
    /// The sensor's torsion arm (pivot to prismatic joint, length r), half the sensor mass.
    pub sensor_arm_m: Point3<f64>,
    /// The sensor's slider (prismatic joint to ankle, length L0), the other half.
    pub sensor_slider_m: Point3<f64>,
    pub wheel_m: Point3<f64>,
}

impl LegMassPoints {
    /// Each part's mass point with its mass: hip, thigh, shank, the sensor's arm and slider
    /// (half the sensor each), wheel.
    pub fn with_masses(&self, m: &LegMasses) -> [(Point3<f64>, f64); 6] {
        [
            (self.hip_m, m.hip_kg),
            (self.thigh_m, m.thigh_kg),
            (self.shank_m, m.shank_kg),
            (self.sensor_arm_m, 0.5 * m.sensor_kg),
            (self.sensor_slider_m, 0.5 * m.sensor_kg),
            (self.wheel_m, m.wheel_kg),
        ]
    }
}

/// The joints along one leg in {P}, from the hip to the wheel axle (springs at rest).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LegJoints {
    /// Frame {0}: the hip abduction joint θ1 on the chassis.
    pub hip: Point3<f64>,
    /// Frame {2}: the hip pitch joint θ2.
    pub frame2: Point3<f64>,
    /// Frame {3}: the knee θ3.
    pub knee: Point3<f64>,
    /// The force sensor's torsion pivot, `r + L0` above the ankle along the shank.
    pub pivot: Point3<f64>,
    /// The sensor's prismatic joint, `r` below the pivot.
    pub slider_top: Point3<f64>,
    /// The ankle: sensor tip and wheel axle.
    pub ankle: Point3<f64>,
}

/// Masses of one leg's parts, kg.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LegMasses {
    pub hip_kg: f64,
    pub thigh_kg: f64,
    pub shank_kg: f64,
    pub sensor_kg: f64,
    pub wheel_kg: f64,
}

impl LegMasses {
    /// Leg links without the wheel.
    pub fn links_kg(&self) -> f64 {
        self.hip_kg + self.thigh_kg + self.shank_kg + self.sensor_kg
    }
}

/// One leg's moment balance about its θ1 axis: the knee axis z4 (normal to the leg plane), the
/// moment of the leg's link weights, and the moment arm (`x × r`) of the contact point with its
/// component along z4 (the lever of a force across the leg plane).
struct AbductionBalance {
    z4: Vector3<f64>,
    weights_nm: f64,
    arm: Vector3<f64>,
    lever_m: f64,
}

/// The whole robot's geometry and mass distribution.
#[derive(Clone, Debug, PartialEq)]
pub struct RobotModel {
    pub legs: [LegGeometry; 4],
    pub sensor: ForceSensor,
    pub leg_masses: LegMasses,
    pub body_mass_kg: f64,
    pub chassis_size_m: Vector3<f64>,
    pub wheel_radius_m: f64,
    pub wheel_width_m: f64,
    pub gravity_m_s2: f64,
}

impl RobotModel {
    /// Builds the model from a validated configuration.
    pub fn from_config(c: &Config) -> RobotModel {
        let deg = |a: [f64; 2]| JointLimits {
            min_rad: a[0].to_radians(),
            max_rad: a[1].to_radians(),
        };
        let legs = LegId::ALL.map(|leg| {
            let front = leg.is_front();
            let right = leg.is_right();
            let sx = if front { 1.0 } else { -1.0 };
            let sy = if right { -1.0 } else { 1.0 };
            let nominal = if front {
                c.leg.front_nominal_deg
            } else {
                c.leg.rear_nominal_deg
            };
            LegGeometry {
                leg,
                hip_in_platform_m: Vector3::new(
                    sx * c.chassis.hip_offset_x_m,
                    sy * c.chassis.hip_offset_y_m,
                    c.chassis.hip_offset_z_m,
                ),
                // Table I: L1 is + for legs 1 and 3 (right), − for legs 2 and 4 (left).
                l1_m: if right { c.leg.l1_m } else { -c.leg.l1_m },
                l2_m: c.leg.l2_m,
                l3_m: c.leg.l3_m,
                knee: if front {
                    KneeBend::Negative
                } else {
                    KneeBend::Positive
                },
                limits: [
                    deg(c.leg.abduction_limits_deg),
                    deg(c.leg.hip_pitch_limits_deg),
                    deg(if front {
                        c.leg.front_knee_limits_deg
                    } else {
                        c.leg.rear_knee_limits_deg
                    }),
                ],
                nominal: JointAngles::new(
                    nominal[0].to_radians(),
                    nominal[1].to_radians(),
                    nominal[2].to_radians(),
                ),
            }
        });
        RobotModel {
            legs,
            sensor: ForceSensor::from_config(&c.sensor),
            leg_masses: LegMasses {
                hip_kg: c.leg.hip_mass_kg,
                thigh_kg: c.leg.thigh_mass_kg,
                shank_kg: c.leg.shank_mass_kg,
                sensor_kg: c.leg.sensor_mass_kg,
                wheel_kg: c.wheel.mass_kg,
            },
            body_mass_kg: c.chassis.body_mass_kg,
            chassis_size_m: Vector3::from(c.chassis.size_m),
            wheel_radius_m: c.wheel.radius_m,
            wheel_width_m: c.wheel.width_m,
            gravity_m_s2: c.environment.gravity_m_s2,
        }
    }

    /// The geometry of one leg.
    pub fn leg(&self, leg: LegId) -> &LegGeometry {
        &self.legs[leg.index()]
    }

    /// The nominal joint angles of all legs.
    pub fn nominal_angles(&self) -> [JointAngles; 4] {
        self.legs.each_ref().map(|l| l.nominal)
    }

    /// The nominal ankle positions in {P}.
    pub fn nominal_ankles(&self) -> [Point3<f64>; 4] {
        self.legs
            .each_ref()
            .map(|l| l.ankle_in_platform(&l.nominal))
    }

    /// Chassis with legs, without wheels (the paper's 7 kg).
    pub fn chassis_with_legs_kg(&self) -> f64 {
        self.body_mass_kg + 4.0 * self.leg_masses.links_kg()
    }

    /// Everything, wheels included.
    pub fn total_mass_kg(&self) -> f64 {
        self.chassis_with_legs_kg() + 4.0 * self.leg_masses.wheel_kg
    }

    /// The whole robot's weight, N.
    pub fn total_weight_n(&self) -> f64 {
        self.total_mass_kg() * self.gravity_m_s2
    }

    /// The weight hanging below one linear spring (the wheel and the sensor's slider): what an
    /// unloaded leg's sensor reads, negated (the paper's "−9.8 N" counts the wheel only).
    pub fn hanging_weight_n(&self) -> f64 {
        (self.leg_masses.wheel_kg + self.leg_masses.sensor_kg / 2.0) * self.gravity_m_s2
    }

    /// What an unloaded leg's sensor reads as F_z in {W}, negated, at joint angles `q` and this
    /// chassis attitude: the hanging weight less its component along z4, which the 2-DoF sensor
    /// does not sense (eq. 6). Upright it is [`Self::hanging_weight_n`]; 45° of abduction halves it.
    pub fn hanging_reading_n(
        &self,
        leg: LegId,
        q: &JointAngles,
        roll_rad: f64,
        pitch_rad: f64,
    ) -> f64 {
        self.hanging_reading_at_n(&crate::sensor::world_from_sensor(
            self.leg(leg),
            q,
            roll_rad,
            pitch_rad,
        ))
    }

    /// [`Self::hanging_reading_n`] for the sensor frame's rotation in {W}, `wR4` (eq. 6).
    pub fn hanging_reading_at_n(&self, world_from_sensor: &nalgebra::Rotation3<f64>) -> f64 {
        let z4 = world_from_sensor * Vector3::z();
        self.hanging_weight_n() * (1.0 - z4.z * z4.z)
    }

    /// The distance from the sensor's torsion pivot to the ankle at rest, `r + L0`.
    pub fn sensor_arm_at_rest_m(&self) -> f64 {
        self.sensor.lever_m + self.sensor.rest_length_m
    }

    /// The joints along one leg in {P} for one posture, springs at rest: the ends of every
    /// rigid link. The plant builds its link bodies between them, the logger draws them.
    pub fn leg_joints(&self, leg: LegId, q: &JointAngles) -> LegJoints {
        let g = self.leg(leg);
        let frames = g.frames_in_platform(q);
        let knee = Point3::from(frames[2].translation.vector);
        let ankle = Point3::from(frames[3].translation.vector);
        let shank_dir = (ankle - knee) / g.l3_m;
        let pivot = ankle - shank_dir * self.sensor_arm_at_rest_m();
        LegJoints {
            hip: Point3::from(g.hip_in_platform_m),
            frame2: Point3::from(frames[1].translation.vector),
            knee,
            pivot,
            slider_top: pivot + shank_dir * self.sensor.lever_m,
            ankle,
        }
    }

    /// The distance in x and z of {P} from `edge` (a line across the leg's plane, such as a
    /// step's edge, given by its x and z) to the axes of the leg's thigh, shank and sensor, m.
    pub fn links_distance_xz_m(&self, leg: LegId, q: &JointAngles, edge: &Point2<f64>) -> f64 {
        let j = self.leg_joints(leg, q);
        let xz = |p: &Point3<f64>| Point2::new(p.x, p.z);
        let to_segment = |p: Point2<f64>, q: Point2<f64>| {
            let d = q - p;
            let t = ((edge - p).dot(&d) / d.norm_squared().max(1e-12)).clamp(0.0, 1.0);
            (edge - (p + d * t)).norm()
        };
        to_segment(xz(&j.frame2), xz(&j.knee)).min(to_segment(xz(&j.knee), xz(&j.ankle)))
    }

    /// Where one leg's masses sit in {P}: the hip link halfway from {0} to {2}, the thigh at the
    /// middle of L2, the shank at the middle of its rigid part (knee to torsion pivot), the
    /// sensor's arm and slider at their middles (half the sensor mass each), the wheel at the
    /// ankle. The plant puts its bodies' centres of mass at these points.
    pub fn leg_mass_points(&self, leg: LegId, q: &JointAngles) -> LegMassPoints {
        let j = self.leg_joints(leg, q);
        LegMassPoints {
            hip_m: nalgebra::center(&j.hip, &j.frame2),
            thigh_m: nalgebra::center(&j.frame2, &j.knee),
            shank_m: nalgebra::center(&j.knee, &j.pivot),
            sensor_arm_m: nalgebra::center(&j.pivot, &j.slider_top),
            sensor_slider_m: nalgebra::center(&j.slider_top, &j.ankle),
            wheel_m: j.ankle,
        }
    }

    /// The ground's whole force on one wheel, in {P} axes, from what the robot measures: the
    /// sensor's force at the tip in {P} (`sensed_p`, eq. 6 before levelling), the joint encoders
    /// `q`, the torque the abduction servo applies (`abduction_torque_nm`, about +x of {P}, the
    /// θ1 axis) and gravity in {P} (`gravity_p`, from IMU roll and pitch).
    ///
    /// The 2-DoF sensor sees the force in the leg's plane only (x4, y4). The component across
    /// it, along z4, follows from the leg's balance about the θ1 axis: the servo's torque, the
    /// moments of the leg's own link weights and of the contact force (taken below the axle by a
    /// wheel radius) sum to zero. The in-plane part is the sensed force with the weight hanging
    /// below the spring added back. `None` when the contact has no lever about the θ1 axis
    /// across the leg plane (the component cannot be resolved).
    pub fn contact_force_platform(
        &self,
        leg: LegId,
        q: &JointAngles,
        sensed_p: &Vector3<f64>,
        abduction_torque_nm: f64,
        gravity_p: &Vector3<f64>,
    ) -> Option<Vector3<f64>> {
        let b = self.abduction_balance(leg, q, gravity_p);
        let hanging = gravity_p * (self.hanging_weight_n() / self.gravity_m_s2);
        let in_plane = sensed_p - (hanging - b.z4 * b.z4.dot(&hanging));
        (b.lever_m.abs() > 1e-3).then(|| {
            let across = (-abduction_torque_nm - b.weights_nm - b.arm.dot(&in_plane)) / b.lever_m;
            in_plane + b.z4 * across
        })
    }

    /// The torque the abduction servo applies, about +x of {P}, when the ground pushes the
    /// wheel with `contact_p` (in {P}) at joint angles `q` under gravity `gravity_p`: the
    /// balance [`Self::contact_force_platform`] solves, the other way round.
    pub fn abduction_torque_nm(
        &self,
        leg: LegId,
        q: &JointAngles,
        contact_p: &Vector3<f64>,
        gravity_p: &Vector3<f64>,
    ) -> f64 {
        let b = self.abduction_balance(leg, q, gravity_p);
        -b.weights_nm - b.arm.dot(contact_p)
    }

    /// The terms of one leg's moment balance about its θ1 axis (+x of {P} through the hip).
    fn abduction_balance(
        &self,
        leg: LegId,
        q: &JointAngles,
        gravity_p: &Vector3<f64>,
    ) -> AbductionBalance {
        let g = self.leg(leg);
        let hip = Point3::from(g.hip_in_platform_m);
        let moment_arm = |p: &Point3<f64>| Vector3::x().cross(&(p - hip));
        let z4 = g.platform_from_ankle_rotation(q) * Vector3::z();
        let contact = g.ankle_in_platform(q) + gravity_p.normalize() * self.wheel_radius_m;
        let weights_nm = self
            .leg_mass_points(leg, q)
            .with_masses(&self.leg_masses)
            .iter()
            .map(|(p, kg)| moment_arm(p).dot(&(gravity_p * *kg)))
            .sum();
        let arm = moment_arm(&contact);
        AbductionBalance {
            z4,
            weights_nm,
            lever_m: arm.dot(&z4),
            arm,
        }
    }

    /// The ankle (wheel axle) in {P} from the joint encoders *and* the sensor's two spring
    /// deflections: the shank's rigid part to the torsion pivot, the arm turned by the torsion
    /// (θ − θ0 about −z4, section III.C), then the spring at its measured length `L0 + ext`.
    /// With springs at rest this is [`LegGeometry::ankle_in_platform`].
    pub fn ankle_with_deflection(
        &self,
        leg: LegId,
        q: &JointAngles,
        d: &crate::sensor::SpringDeflection,
    ) -> Point3<f64> {
        let g = self.leg(leg);
        let frames = g.frames_in_platform(q);
        let knee = Point3::from(frames[2].translation.vector);
        let x3 = frames[2].rotation * Vector3::x();
        let z3 = frames[2].rotation * Vector3::z();
        let pivot = knee + x3 * (g.l3_m - self.sensor_arm_at_rest_m());
        let turned = nalgebra::UnitQuaternion::from_axis_angle(
            &nalgebra::Unit::new_normalize(-z3),
            d.torsion_rad,
        ) * x3;
        pivot + turned * (self.sensor_arm_at_rest_m() + d.extension_m)
    }

    /// The whole robot's centre of gravity in {P} (chassis body at the origin, every leg link and
    /// wheel at its pose for the joint angles `q`), with its mass.
    pub fn centre_of_gravity(&self, q: &[JointAngles; 4]) -> (Point3<f64>, f64) {
        let m = &self.leg_masses;
        let mut moment = Vector3::zeros();
        for leg in LegId::ALL {
            let p = self.leg_mass_points(leg, &q[leg.index()]);
            moment += p.hip_m.coords * m.hip_kg
                + p.thigh_m.coords * m.thigh_kg
                + p.shank_m.coords * m.shank_kg
                + (p.sensor_arm_m.coords + p.sensor_slider_m.coords) * (0.5 * m.sensor_kg)
                + p.wheel_m.coords * m.wheel_kg;
        }
        let total = self.total_mass_kg();
        (Point3::from(moment / total), total)
    }

    /// The centre of gravity projected on the ground plane, in {W} axes with origin at the
    /// chassis centre, for platform roll and pitch.
    pub fn centre_of_gravity_ground(
        &self,
        q: &[JointAngles; 4],
        roll_rad: f64,
        pitch_rad: f64,
    ) -> Point2<f64> {
        let (cog, _) = self.centre_of_gravity(q);
        let w = crate::kinematics::world_from_platform(roll_rad, pitch_rad) * cog;
        Point2::new(w.x, w.y)
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn links_distance_to_an_edge_ahead_of_an_upright_shank() {
        let m = RobotModel::from_config(&Config::default());
        let leg = LegId::Leg1;
        let q = m.nominal_angles()[leg.index()];
        let j = m.leg_joints(leg, &q);
        // The nominal shank is vertical: an edge 5 cm ahead of it, 10 cm above the ankle, is
        // 5 cm from it (the thigh is farther).
        let edge = Point2::new(j.ankle.x + 0.05, j.ankle.z + 0.10);
        assert!((m.links_distance_xz_m(leg, &q, &edge) - 0.05).abs() < 1e-9);
        // Below the ankle the nearest point of the links is the ankle itself.
        let below = Point2::new(j.ankle.x + 0.03, j.ankle.z - 0.04);
        assert!((m.links_distance_xz_m(leg, &q, &below) - 0.05).abs() < 1e-9);
    }

    #[test]
    fn an_abducted_leg_reads_less_of_its_hanging_weight() {
        let m = RobotModel::from_config(&Config::default());
        let leg = LegId::Leg2;
        let upright = m.nominal_angles()[leg.index()];
        let w = m.hanging_weight_n();
        assert!((m.hanging_reading_n(leg, &upright, 0.0, 0.0) - w).abs() < 1e-9);
        let mut abducted = upright;
        abducted[0] = 45f64.to_radians();
        let r = m.hanging_reading_n(leg, &abducted, 0.0, 0.0);
        assert!((r - 0.5 * w).abs() < 1e-9, "{r} of {w}");
        // The sensor model agrees: the deflections the hanging weight causes, read back in {W}.
        let g = m.leg(leg);
        let hang = Vector3::new(0.0, 0.0, -w);
        let d = m
            .sensor
            .deflection_from_world_force(g, &abducted, 0.0, 0.0, &hang);
        let read = m.sensor.force_in_world(g, &abducted, 0.0, 0.0, &d);
        assert!((read.z + r).abs() < 1e-9, "{read:?}");
    }

    #[test]
    fn masses_match_the_paper() {
        let m = RobotModel::from_config(&Config::default());
        assert!((m.chassis_with_legs_kg() - 7.0).abs() < 1e-12);
        assert!((m.total_mass_kg() - 11.0).abs() < 1e-12);
        assert!((m.chassis_with_legs_kg() * 9.8 - 68.6).abs() < 1e-9);
    }

    #[test]
    fn nominal_cog_is_centred_and_low() {
        let m = RobotModel::from_config(&Config::default());
        let (cog, mass) = m.centre_of_gravity(&m.nominal_angles());
        assert!((mass - 11.0).abs() < 1e-12);
        // The nominal posture is symmetric front/rear and left/right.
        assert!(cog.x.abs() < 1e-12 && cog.y.abs() < 1e-12, "{cog}");
        // Four 1 kg wheels at z = −0.275 pull the CoG below the chassis centre.
        let expected_wheels = 4.0 * -0.27535 / 11.0;
        assert!(cog.z < expected_wheels, "{cog}");
    }

    #[test]
    fn moving_one_leg_forward_moves_the_cog_forward() {
        let m = RobotModel::from_config(&Config::default());
        let mut q = m.nominal_angles();
        let before = m.centre_of_gravity(&q).0;
        q[2][1] += 0.3; // leg3 hip pitch forward
        let after = m.centre_of_gravity(&q).0;
        assert!(after.x > before.x + 1e-3, "{before} → {after}");
    }

    #[test]
    fn the_whole_contact_force_comes_back_from_the_sensed_part_and_the_abduction_torque() {
        let m = RobotModel::from_config(&Config::default());
        let gravity_p = crate::kinematics::world_from_platform(0.03, -0.05).inverse()
            * Vector3::new(0.0, 0.0, -m.gravity_m_s2);
        let hanging = gravity_p * (m.hanging_weight_n() / m.gravity_m_s2);
        for leg in LegId::ALL {
            let mut q = m.nominal_angles()[leg.index()];
            q[0] = if leg.is_right() { 0.4 } else { -0.3 };
            let z4 = m.leg(leg).platform_from_ankle_rotation(&q) * Vector3::z();
            // Along and up in the leg plane, and 8 N across it: the sensor sees only the
            // in-plane part of (contact + hanging weight).
            let up = Vector3::new(-3.0, 0.0, 30.0);
            let contact = up - z4 * z4.dot(&up) + z4 * 8.0;
            let tip = contact + hanging;
            let sensed = tip - z4 * z4.dot(&tip);
            let tau = m.abduction_torque_nm(leg, &q, &contact, &gravity_p);
            let back = m
                .contact_force_platform(leg, &q, &sensed, tau, &gravity_p)
                .unwrap();
            assert!((back - contact).norm() < 1e-9, "{leg}: {back} vs {contact}");
        }
    }
}
