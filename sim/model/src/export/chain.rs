//! The robot's rigid bodies and joints as the plant builds them, for both exports: each body with
//! the mass of its plant collider and that collider's centre of mass and inertia (parry's
//! formulas), each joint with its axis, range, spring and limit, from the config and the model.

use nalgebra::{Matrix3, Point3, Vector3};

use super::{joint_name, link_name};
use crate::config::{Config, WheelShape};
use crate::kinematics::JointAngles;
use crate::robot::RobotModel;
use crate::LegId;

/// What a joint is.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum JointKind {
    Revolute,
    Prismatic,
    /// A revolute joint without limits (the wheel).
    Continuous,
}

/// A body's collision shape, placed in the body's frame (axes those of {P}).
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) enum Shape {
    /// A capsule from the body's origin to `to`.
    Capsule {
        to: Vector3<f64>,
        radius: f64,
    },
    Sphere {
        radius: f64,
    },
    /// A cylinder about the unit `axis` through the origin, `length` long.
    Cylinder {
        axis: Vector3<f64>,
        radius: f64,
        length: f64,
    },
    Box {
        half: Vector3<f64>,
    },
}

/// One rigid body as the plant builds it.
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct Body {
    pub name: String,
    /// Origin in {P} at the build posture (the anchor of the joint that moves it); the body's
    /// axes are those of {P} there, as in the plant.
    pub origin: Point3<f64>,
    pub mass_kg: f64,
    /// Centre of mass relative to the origin.
    pub com: Vector3<f64>,
    /// Inertia about the centre of mass, in the body's axes, kg m².
    pub inertia: Matrix3<f64>,
    pub shape: Shape,
}

/// One joint; it moves the body of the same index in [`Leg::bodies`].
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct Joint {
    pub name: String,
    pub kind: JointKind,
    /// Unit axis in {P} at the build posture.
    pub axis: Vector3<f64>,
    /// The joint's value at the build posture.
    pub build: f64,
    /// Its value in the nominal standing posture.
    pub stand: f64,
    /// `[min, max]` in the joint's value; `None` for the wheel.
    pub range: Option<[f64; 2]>,
    pub stiffness: f64,
    pub damping: f64,
    /// The spring's rest value.
    pub spring_ref: f64,
    /// The largest torque or force: the servo's limit, or the spring's at its farthest end stop.
    pub effort: f64,
}

/// One leg's chain from the chassis to the wheel.
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct Leg {
    pub leg: LegId,
    pub bodies: [Body; 6],
    pub joints: [Joint; 6],
}

/// Inertia of a body symmetric about the unit `axis`: `axial` about it, `across` about any
/// perpendicular through the centre.
fn axisymmetric(axial: f64, across: f64, axis: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::identity() * across + axis * axis.transpose() * (axial - across)
}

/// Inertia of a solid capsule of `mass` along `segment` (between the centres of its caps) of
/// radius `r`: parry's cylinder plus two hemispheres.
fn capsule_inertia(mass: f64, segment: &Vector3<f64>, r: f64) -> Matrix3<f64> {
    let h = segment.norm();
    let cylinder = std::f64::consts::PI * r * r * h;
    let ball = 4.0 / 3.0 * std::f64::consts::PI * r * r * r;
    let density = mass / (cylinder + ball);
    let (mc, mb) = (cylinder * density, ball * density);
    let axial = mc * r * r / 2.0 + mb * 0.4 * r * r;
    let across =
        mc * (3.0 * r * r + h * h) / 12.0 + mb * (0.4 * r * r + h * h / 4.0 + 3.0 * h * r / 8.0);
    let axis = segment.try_normalize(1e-12).unwrap_or_else(Vector3::z);
    axisymmetric(axial, across, &axis)
}

/// The chassis: a box of the body mass at the origin of {P}.
pub(crate) fn chassis(model: &RobotModel) -> Body {
    let half = model.chassis_size_m / 2.0;
    let m = model.body_mass_kg;
    let (x2, y2, z2) = (half.x * half.x, half.y * half.y, half.z * half.z);
    Body {
        name: "chassis".to_string(),
        origin: Point3::origin(),
        mass_kg: m,
        com: Vector3::zeros(),
        inertia: Matrix3::from_diagonal(&Vector3::new(y2 + z2, x2 + z2, x2 + y2)) * (m / 3.0),
        shape: Shape::Box { half },
    }
}

/// The four legs built at joint angles `q` (per leg), springs at rest.
pub(crate) fn legs(config: &Config, model: &RobotModel, q: &[JointAngles; 4]) -> [Leg; 4] {
    LegId::ALL.map(|leg| build_leg(config, model, leg, &q[leg.index()]))
}

fn build_leg(config: &Config, model: &RobotModel, leg: LegId, q: &JointAngles) -> Leg {
    let g = model.leg(leg);
    let j = model.leg_joints(leg, q);
    let m = &model.leg_masses;
    let r = config.sim.link_radius_m;
    // θ2, θ3, the torsion and the wheel turn about z4 (= z2 = z3); the spring runs along x4.
    let z4 = g.frames_in_platform(q)[1].rotation * Vector3::z();
    let x4 = (j.ankle - j.knee).normalize();
    let link = |k: usize, from: &Point3<f64>, to: &Point3<f64>, kg: f64| {
        let seg = to - from;
        Body {
            name: link_name(leg, k),
            origin: *from,
            mass_kg: kg,
            com: seg / 2.0,
            inertia: capsule_inertia(kg, &seg, r),
            shape: Shape::Capsule { to: seg, radius: r },
        }
    };
    let (wr, ww, wkg) = (model.wheel_radius_m, model.wheel_width_m, m.wheel_kg);
    let wheel = Body {
        name: link_name(leg, 5),
        origin: j.ankle,
        mass_kg: wkg,
        com: Vector3::zeros(),
        inertia: match config.wheel.shape {
            WheelShape::Ball => Matrix3::identity() * (0.4 * wkg * wr * wr),
            WheelShape::Cylinder => axisymmetric(
                wkg * wr * wr / 2.0,
                wkg * (3.0 * wr * wr + ww * ww) / 12.0,
                &z4,
            ),
        },
        shape: match config.wheel.shape {
            WheelShape::Ball => Shape::Sphere { radius: wr },
            WheelShape::Cylinder => Shape::Cylinder {
                axis: z4,
                radius: wr,
                length: ww,
            },
        },
    };
    let bodies = [
        link(0, &j.hip, &j.frame2, m.hip_kg),
        link(1, &j.frame2, &j.knee, m.thigh_kg),
        link(2, &j.knee, &j.pivot, m.shank_kg),
        link(3, &j.pivot, &j.slider_top, m.sensor_kg / 2.0),
        link(4, &j.slider_top, &j.ankle, m.sensor_kg / 2.0),
        wheel,
    ];

    let sv = &config.servo;
    let s = &config.sensor;
    // A joint at 0 in both postures, without a spring.
    let joint = |k: usize, kind: JointKind, axis: Vector3<f64>, range: Option<[f64; 2]>| Joint {
        name: joint_name(leg, k),
        kind,
        axis,
        build: 0.0,
        stand: 0.0,
        range,
        stiffness: 0.0,
        damping: 0.0,
        spring_ref: 0.0,
        effort: 0.0,
    };
    let servo = |k: usize, axis: Vector3<f64>, effort: f64| {
        let range = [g.limits[k].min_rad, g.limits[k].max_rad];
        Joint {
            build: q[k],
            stand: g.nominal[k],
            effort,
            ..joint(k, JointKind::Revolute, axis, Some(range))
        }
    };
    // A sensor spring: (stiffness, damping, rest value); its effort is its force at the farthest
    // end stop.
    let spring =
        |k: usize, kind, axis, range: [f64; 2], (stiffness, damping, rest): (f64, f64, f64)| {
            Joint {
                stiffness,
                damping,
                spring_ref: rest,
                effort: stiffness * (range[0] - rest).abs().max((range[1] - rest).abs()),
                ..joint(k, kind, axis, Some(range))
            }
        };
    let (torsion, linear) = (
        (
            s.torsional_stiffness_nm_per_rad,
            s.torsional_damping_nm_s_per_rad,
            s.rest_angle_rad,
        ),
        (s.linear_stiffness_n_per_m, s.linear_damping_n_s_per_m, 0.0),
    );
    let joints = [
        // θ1 turns about z0 = +x of {P}.
        servo(0, Vector3::x(), sv.hip_max_torque_nm),
        servo(1, z4, sv.hip_max_torque_nm),
        servo(2, z4, sv.knee_max_torque_nm),
        // The plant puts the torsion's end stops on θ itself (as on θ − θ0 while θ0 = 0).
        spring(3, JointKind::Revolute, -z4, s.torsion_limits_rad, torsion),
        spring(4, JointKind::Prismatic, x4, s.extension_limits_m, linear),
        // Forward rolling turns the wheel about −z4 (the plant's WHEEL_SIGN).
        Joint {
            effort: sv.wheel_max_torque_nm,
            ..joint(5, JointKind::Continuous, -z4, None)
        },
    ];
    Leg {
        leg,
        bodies,
        joints,
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn bodies_have_the_model_masses_at_its_mass_points() {
        let c = Config::default();
        let model = RobotModel::from_config(&c);
        let q = model.nominal_angles();
        let legs = legs(&c, &model, &q);
        let mut total = chassis(&model).mass_kg;
        for l in &legs {
            let p = model
                .leg_mass_points(l.leg, &q[l.leg.index()])
                .with_masses(&model.leg_masses);
            for (b, (point, kg)) in l.bodies.iter().zip(p.iter()) {
                assert!((b.origin + b.com - point).norm() < 1e-12, "{}", b.name);
                assert_eq!(b.mass_kg, *kg, "{}", b.name);
                total += b.mass_kg;
            }
        }
        assert!((total - model.total_mass_kg()).abs() < 1e-12);
        assert!((total - 11.0).abs() < 1e-12);
    }

    #[test]
    fn capsule_inertia_is_a_sphere_at_zero_length_and_grows_across_with_length() {
        let r = 0.012;
        let ball = capsule_inertia(0.1, &Vector3::zeros(), r);
        assert!((ball - Matrix3::identity() * (0.4 * 0.1 * r * r)).norm() < 1e-15);
        let rod = capsule_inertia(0.2, &Vector3::new(0.0, 0.0, -0.125), r);
        assert!(rod[(0, 0)] > 10.0 * rod[(2, 2)] && (rod[(0, 0)] - rod[(1, 1)]).abs() < 1e-15);
        assert!(rod[(0, 1)].abs() < 1e-15 && rod[(0, 2)].abs() < 1e-15);
    }
}
