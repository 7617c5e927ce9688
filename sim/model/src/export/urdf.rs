//! The robot as URDF, for ROS tools (RViz, Foxglove, robot_state_publisher), from the same
//! configuration as the plant.

use std::fmt::{self, Write as _};

use nalgebra::{Matrix3, Point3, Rotation3, Unit, Vector3};

use super::{chassis, legs, Body, Joint, JointKind, Num, Shape, Xyz};
use crate::config::Config;
use crate::kinematics::JointAngles;
use crate::robot::RobotModel;
use crate::LegId;

/// The chassis link.
pub const BASE_LINK: &str = "base_link";

/// The velocity limit every joint states, rad/s or m/s: a bound no joint of the plant reaches.
pub const VELOCITY_LIMIT: f64 = 100.0;

/// The robot of `config` as a URDF document.
///
/// Links: `base_link` (the chassis) and per leg the six bodies of [`LINKS`](super::LINKS) plus
/// `<leg>_ankle`, the sensor frame {4} (x4 along the shank towards the wheel, z4 the knee axis)
/// fixed on the sensor slider at the wheel axle. Joints: 28, of which 24 move (per leg θ1, θ2, θ3
/// and the torsion revolute, the spring prismatic, the wheel continuous) and 4 are the fixed
/// `<leg>_ankle_joint`. Joint zero is the model's: θ = 0 (each leg straight down), springs at
/// rest, so the encoders' angles drive the joints as they are.
///
/// Where it approximates the plant: URDF has no springs (the sensor joints carry their end stops
/// and damping only), no servo gains and no contact friction; the capsules of the links are drawn
/// and collide as cylinders between the joints; the plant limits no joint rate, but URDF asks for
/// one, so every joint says [`VELOCITY_LIMIT`]. Masses and inertias are the plant's.
pub fn urdf(config: &Config) -> String {
    let mut out = String::new();
    // Writing into a String cannot fail.
    let _ = write_urdf(&mut out, config);
    out
}

/// The sensor frame {4} of `leg`.
pub fn ankle_link(leg: LegId) -> String {
    format!("{}_ankle", leg.as_str())
}

fn write_urdf(out: &mut String, config: &Config) -> fmt::Result {
    let model = RobotModel::from_config(config);
    let zero = [JointAngles::zeros(); 4];
    let legs = legs(config, &model, &zero);
    write!(
        out,
        r#"<?xml version="1.0"?>
<!-- The hwlv robot, written from its configuration by hwlv-model. -->
<robot name="{}">
  <material name="body"><color rgba="0.6 0.6 0.65 1"/></material>
  <material name="tyre"><color rgba="0.15 0.15 0.15 1"/></material>
"#,
        config.robot.id
    )?;
    let mut base = chassis(&model);
    base.name = BASE_LINK.to_string();
    write_link(out, &base, &base.shape, "body")?;
    for leg in &legs {
        for b in &leg.bodies[..5] {
            write_link(out, b, &b.shape, "body")?;
        }
        // The wheel is drawn as the real wheel about its axle, whatever it collides as.
        let wheel = &leg.bodies[5];
        let tyre = Shape::Cylinder {
            axis: leg.joints[5].axis,
            radius: model.wheel_radius_m,
            length: model.wheel_width_m,
        };
        write_link(out, wheel, &tyre, "tyre")?;
        writeln!(out, r#"  <link name="{}"/>"#, ankle_link(leg.leg))?;
    }
    for leg in &legs {
        let (mut parent, mut parent_origin): (&str, Point3<f64>) = (BASE_LINK, Point3::origin());
        for (b, j) in leg.bodies.iter().zip(leg.joints.iter()) {
            write_joint(out, j, parent, b, b.origin - parent_origin)?;
            (parent, parent_origin) = (b.name.as_str(), b.origin);
        }
        // The sensor frame {4}, fixed on the slider at the axle.
        let (slider, ankle) = (&leg.bodies[4], ankle_link(leg.leg));
        let r4 = model.leg(leg.leg).platform_from_ankle_rotation(&zero[0]);
        writeln!(out, r#"  <joint name="{ankle}_joint" type="fixed">"#)?;
        write_origin(out, &(leg.bodies[5].origin - slider.origin), r4.matrix(), 4)?;
        writeln!(
            out,
            "    <parent link=\"{}\"/>\n    <child link=\"{ankle}\"/>\n  </joint>",
            slider.name
        )?;
    }
    writeln!(out, "</robot>")
}

fn write_link(out: &mut String, b: &Body, visual: &Shape, material: &str) -> fmt::Result {
    let i = &b.inertia;
    let [xx, xy, xz, yy, yz, zz] =
        [(0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2)].map(|ij: (usize, usize)| Num(i[ij]));
    writeln!(
        out,
        r#"  <link name="{}">
    <inertial>
      <origin xyz="{}" rpy="0 0 0"/>
      <mass value="{}"/>
      <inertia ixx="{xx}" ixy="{xy}" ixz="{xz}" iyy="{yy}" iyz="{yz}" izz="{zz}"/>
    </inertial>"#,
        b.name,
        Xyz(b.com),
        Num(b.mass_kg)
    )?;
    for (element, shape) in [("visual", visual), ("collision", &b.shape)] {
        writeln!(out, "    <{element}>")?;
        write_geometry(out, shape)?;
        if element == "visual" {
            writeln!(out, r#"      <material name="{material}"/>"#)?;
        }
        writeln!(out, "    </{element}>")?;
    }
    writeln!(out, "  </link>")
}

/// A shape's `<origin>` and `<geometry>`; a capsule becomes the cylinder between its caps.
fn write_geometry(out: &mut String, shape: &Shape) -> fmt::Result {
    let cylinder =
        |r: f64, l: f64| format!(r#"<cylinder radius="{}" length="{}"/>"#, Num(r), Num(l));
    let (zero, z) = (Vector3::zeros(), Vector3::z());
    let (centre, axis, geometry) = match *shape {
        Shape::Capsule { to, radius } => (to / 2.0, to, cylinder(radius, to.norm())),
        Shape::Sphere { radius } => (zero, z, format!(r#"<sphere radius="{}"/>"#, Num(radius))),
        Shape::Cylinder {
            axis,
            radius,
            length,
        } => (zero, axis, cylinder(radius, length)),
        Shape::Box { half } => (zero, z, format!(r#"<box size="{}"/>"#, Xyz(half * 2.0))),
    };
    write_origin(out, &centre, z_onto(&axis).matrix(), 6)?;
    writeln!(out, "      <geometry>{geometry}</geometry>")
}

fn write_origin(
    out: &mut String,
    xyz: &Vector3<f64>,
    rotation: &Matrix3<f64>,
    indent: usize,
) -> fmt::Result {
    let [r, p, y] = rpy(rotation);
    writeln!(
        out,
        r#"{:indent$}<origin xyz="{}" rpy="{} {} {}"/>"#,
        "",
        Xyz(*xyz),
        Num(r),
        Num(p),
        Num(y)
    )
}

fn write_joint(
    out: &mut String,
    j: &Joint,
    parent: &str,
    child: &Body,
    offset: Vector3<f64>,
) -> fmt::Result {
    let kind = match j.kind {
        JointKind::Revolute => "revolute",
        JointKind::Prismatic => "prismatic",
        JointKind::Continuous => "continuous",
    };
    writeln!(out, r#"  <joint name="{}" type="{kind}">"#, j.name)?;
    write_origin(out, &offset, &Matrix3::identity(), 4)?;
    writeln!(out, r#"    <parent link="{parent}"/>"#)?;
    writeln!(out, r#"    <child link="{}"/>"#, child.name)?;
    writeln!(out, r#"    <axis xyz="{}"/>"#, Xyz(j.axis))?;
    let (effort, rate) = (Num(j.effort), Num(VELOCITY_LIMIT));
    match j.range {
        Some([lo, hi]) => writeln!(
            out,
            r#"    <limit lower="{}" upper="{}" effort="{effort}" velocity="{rate}"/>"#,
            Num(lo),
            Num(hi)
        )?,
        None => writeln!(out, r#"    <limit effort="{effort}" velocity="{rate}"/>"#)?,
    }
    if j.damping > 0.0 {
        writeln!(
            out,
            r#"    <dynamics damping="{}" friction="0"/>"#,
            Num(j.damping)
        )?;
    }
    writeln!(out, "  </joint>")
}

/// A rotation taking z onto the line of `axis` (either way along it: the shapes are symmetric).
fn z_onto(axis: &Vector3<f64>) -> Rotation3<f64> {
    let u = axis.try_normalize(1e-12).unwrap_or_else(Vector3::z);
    let u = if u.z < 0.0 { -u } else { u };
    let turn = Vector3::z().cross(&u);
    match Unit::try_new(turn, 1e-12) {
        Some(about) => Rotation3::from_axis_angle(&about, u.z.clamp(-1.0, 1.0).acos()),
        None => Rotation3::identity(),
    }
}

/// URDF's roll, pitch and yaw of a rotation: `R = Rz(yaw) Ry(pitch) Rx(roll)`.
pub(crate) fn rpy(r: &Matrix3<f64>) -> [f64; 3] {
    if r[(2, 0)].abs() < 1.0 - 1e-12 {
        [
            r[(2, 1)].atan2(r[(2, 2)]),
            (-r[(2, 0)]).asin(),
            r[(1, 0)].atan2(r[(0, 0)]),
        ]
    } else {
        // Pitch ±90°: roll and yaw turn about one axis; all of it goes into yaw.
        let pitch = std::f64::consts::FRAC_PI_2.copysign(-r[(2, 0)]);
        [0.0, pitch, (-r[(0, 1)]).atan2(r[(1, 1)])]
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use crate::export::joint_name;

    /// The text of every `<joint ...>...</joint>` element.
    fn joints(xml: &str) -> Vec<&str> {
        xml.match_indices("<joint ")
            .map(|(at, _)| &xml[at..at + xml[at..].find("</joint>").unwrap()])
            .collect()
    }

    /// The first value of attribute `key` in `element`.
    fn attr<'a>(element: &'a str, key: &str) -> Option<&'a str> {
        let key = format!(" {key}=\"");
        let start = element.find(&key)? + key.len();
        Some(&element[start..start + element[start..].find('"')?])
    }

    #[test]
    fn joint_count_and_types() {
        let xml = urdf(&Config::default());
        let all = joints(&xml);
        let count = |t: &str| all.iter().filter(|j| attr(j, "type") == Some(t)).count();
        // 28 joints: per leg 6 that move and the fixed sensor frame.
        assert_eq!(all.len(), 28);
        let types = ["revolute", "prismatic", "continuous", "fixed"];
        assert_eq!(types.map(count), [16, 4, 4, 4]);
        let names: Vec<&str> = all.iter().filter_map(|j| attr(j, "name")).collect();
        for leg in LegId::ALL {
            for k in 0..6 {
                let name = joint_name(leg, k);
                assert_eq!(names.iter().filter(|n| **n == name).count(), 1, "{name}");
            }
        }
    }

    #[test]
    fn revolute_limits_are_the_config_limits() {
        let c = Config::default();
        let (l, xml) = (&c.leg, urdf(&c));
        let deg = |d: [f64; 2]| [d[0].to_radians(), d[1].to_radians()];
        for j in joints(&xml)
            .into_iter()
            .filter(|j| attr(j, "type") == Some("revolute"))
        {
            let name = attr(j, "name").unwrap();
            let leg: LegId = name[..4].parse().unwrap();
            let expected = match &name[5..] {
                "abd" => deg(l.abduction_limits_deg),
                "hip" => deg(l.hip_pitch_limits_deg),
                "knee" if leg.is_front() => deg(l.front_knee_limits_deg),
                "knee" => deg(l.rear_knee_limits_deg),
                "tor" => c.sensor.torsion_limits_rad,
                other => panic!("unexpected revolute {other}"),
            };
            let limit = |key| attr(j, key).unwrap().parse::<f64>().unwrap();
            assert_eq!([limit("lower"), limit("upper")], expected, "{name}");
        }
    }

    #[test]
    fn masses_sum_to_the_model_total_and_joints_join_named_links() {
        let c = Config::default();
        let xml = urdf(&c);
        let after = |tag: &str, key: &str| {
            let at = xml.match_indices(tag).map(|(at, _)| at);
            at.map(|at| attr(&xml[at..], key).unwrap())
                .collect::<Vec<&str>>()
        };
        let total: f64 = after("<mass ", "value")
            .iter()
            .map(|m| m.parse::<f64>().unwrap())
            .sum();
        assert!(
            (total - RobotModel::from_config(&c).total_mass_kg()).abs() < 1e-12,
            "{total}"
        );
        let links = after("<link name=", "name");
        assert_eq!(links.len(), 1 + 4 * 7);
        for l in &links {
            assert_eq!(links.iter().filter(|m| *m == l).count(), 1, "{l}");
        }
        for end in after("<parent ", "link")
            .iter()
            .chain(&after("<child ", "link"))
        {
            assert!(links.contains(end), "{end}");
        }
    }

    #[test]
    fn rpy_composes_back() {
        let model = RobotModel::from_config(&Config::default());
        let r4 = model
            .leg(LegId::Leg2)
            .platform_from_ankle_rotation(&JointAngles::zeros());
        let turns = [
            r4,
            Rotation3::from_euler_angles(0.3, -0.2, 1.1),
            Rotation3::from_euler_angles(0.0, std::f64::consts::FRAC_PI_2, 0.4),
            z_onto(&Vector3::new(0.0, 0.0, -1.0)),
            z_onto(&Vector3::new(1.0, -2.0, 0.5)),
        ];
        for r in turns {
            let [roll, pitch, yaw] = rpy(r.matrix());
            let back = Rotation3::from_euler_angles(roll, pitch, yaw);
            assert!((back.matrix() - r.matrix()).norm() < 1e-12, "{r}");
        }
        let u = Vector3::new(1.0, -2.0, 0.5).normalize();
        assert!((z_onto(&u) * Vector3::z() - u).norm() < 1e-12);
    }
}
