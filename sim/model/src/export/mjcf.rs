//! The robot as MJCF, the MuJoCo model format: a MuJoCo anchor for the plant's timings and
//! behaviour, from the same configuration.

use std::fmt::{self, Write as _};

use super::{chassis, legs, stand_height_m, Body, Joint, JointKind, Num, Nums, Shape, Xyz};
use crate::config::Config;
use crate::robot::RobotModel;

/// Where a caller may insert terrain geoms: inside `<worldbody>`, after the robot.
pub const TERRAIN_MARKER: &str = "<!--TERRAIN-->";

/// The robot of `config` as an MJCF document.
///
/// The chassis is a free body at the plant's starting height over a floor plane; each leg is a
/// chain of bodies built, as in the plant, in the nominal posture with axes those of {P}. Hinge
/// joints carry `ref` so that `qpos` holds the model's own angles (θ1..θ3, the sensor's θ and
/// L − L0, the wheel forward-positive). `qpos` = 7 (free joint) + 4 × 6; `ctrl[0..12]` are the
/// position servos (legs in [`LegId::ALL`](crate::LegId::ALL) order, θ1, θ2, θ3 each),
/// `ctrl[12..16]` the wheel rates, rad/s. Keyframe `stand` is the nominal posture. A caller
/// inserts terrain geoms at the `<!--TERRAIN-->` marker; robot geoms have priority, so any
/// terrain takes the config's friction, and touch only the terrain (contype 2, conaffinity 1),
/// as in the plant.
///
/// Where it approximates the plant:
/// - the servos are MuJoCo `<position>` actuators, PD (kp, kv) with the torque limit: no velocity
///   feed-forward, and `ctrlrange` clamps targets (`servo.out_of_range = "refuse"` has no
///   counterpart);
/// - the wheels are `<velocity>` actuators (the plant's velocity mode): the brake, which holds
///   the angle where it engaged, and `Free` have no counterpart;
/// - each wheel joint has an armature of `wheel_kd · dt / 2` (1 g m² by default): MuJoCo leaves a
///   clamped actuator's damping out of its implicit step, and on the wheel's own small inertia the
///   saturated velocity servo would chatter between its torque limits (rapier's implicit
///   spring-damper needs none); it adds `armature / r²` (0.6 kg) to each wheel's rolling inertia;
/// - end stops and contacts are MuJoCo's soft constraints, where rapier's are hard; the friction
///   cone is MuJoCo's pyramid (condim 3);
/// - the springs' stiffness is integrated explicitly (`implicitfast` takes damping implicitly),
///   where rapier's joint springs are implicit; `sim.solver_substeps` and `sim.pgs_iterations`
///   have no counterpart (MuJoCo's own solver);
/// - a cylinder wheel lies along its axle, where the plant's lies along y (the same for θ1 = 0);
/// - the terrain is a floor plane, not the plant's slab and steps (a caller adds its own), and
///   the start height is over flat ground;
/// - the links are the plant's capsules and the masses and inertias the plant's, in f64 where
///   rapier keeps f32.
pub fn mjcf(config: &Config) -> String {
    let mut out = String::new();
    // Writing into a String cannot fail.
    let _ = write_mjcf(&mut out, config);
    out
}

fn write_mjcf(out: &mut String, config: &Config) -> fmt::Result {
    let model = RobotModel::from_config(config);
    let legs = legs(config, &model, &model.nominal_angles());
    let z0 = stand_height_m(&model);
    let wheel_armature = config.servo.wheel_kd_nm_s_per_rad * config.sim.time_step_s / 2.0;
    let mu = config.environment.ground_friction;
    let [gx, gy] = config.terrain.ground_size_m;

    let base = chassis(&model);
    let friction = format!("{} 0.005 0.0001", Num(mu));
    // Robot geoms touch only the terrain, and their priority gives every contact their friction.
    write!(
        out,
        r#"<mujoco model="{id}">
  <compiler angle="radian" autolimits="true" inertiafromgeom="false"/>
  <option timestep="{dt}" gravity="0 0 {g}" integrator="implicitfast"/>
  <default>
    <default class="robot">
      <geom contype="2" conaffinity="1" priority="1" friction="{friction}" rgba="0.6 0.6 0.65 1"/>
    </default>
  </default>
  <worldbody>
    <light name="sun" directional="true" pos="0 0 3" dir="0 0 -1"/>
    <geom name="floor" type="plane" size="{gx} {gy} 0.05" friction="{friction}" rgba="0.35 0.4 0.35 1"/>
    <body name="{chassis}" pos="0 0 {z0}" childclass="robot">
"#,
        id = config.robot.id,
        dt = Num(config.sim.time_step_s),
        g = Num(-config.environment.gravity_m_s2),
        gx = Num(gx / 2.0),
        gy = Num(gy / 2.0),
        chassis = base.name,
        z0 = Num(z0),
    )?;
    writeln!(out, r#"      <freejoint name="root"/>"#)?;
    write_inertial_and_geom(out, &base, 6)?;
    for leg in &legs {
        let mut parent = base.origin;
        for (depth, (body, joint)) in leg.bodies.iter().zip(leg.joints.iter()).enumerate() {
            let pad = " ".repeat(6 + 2 * depth);
            writeln!(
                out,
                r#"{pad}<body name="{}" pos="{}">"#,
                body.name,
                Xyz(body.origin - parent)
            )?;
            write_joint(out, joint, wheel_armature, &pad)?;
            write_inertial_and_geom(out, body, pad.len() + 2)?;
            parent = body.origin;
        }
        for depth in (0..leg.bodies.len()).rev() {
            writeln!(out, "{}</body>", " ".repeat(6 + 2 * depth))?;
        }
    }
    writeln!(out, "    </body>")?;
    writeln!(out, "    {TERRAIN_MARKER}")?;
    writeln!(out, "  </worldbody>")?;

    // Actuators: the 12 joint servos, then the 4 wheels.
    let sv = &config.servo;
    writeln!(out, "  <actuator>")?;
    for leg in &legs {
        let gains = [
            (sv.abduction_kp_nm_per_rad, sv.abduction_kd_nm_s_per_rad),
            (sv.hip_kp_nm_per_rad, sv.hip_kd_nm_s_per_rad),
            (sv.knee_kp_nm_per_rad, sv.knee_kd_nm_s_per_rad),
        ];
        for (joint, (kp, kd)) in leg.joints.iter().zip(gains) {
            let [lo, hi] = joint.range.unwrap_or([0.0, 0.0]);
            writeln!(
                out,
                r#"    <position name="{n}" joint="{n}" kp="{}" kv="{}" ctrlrange="{} {}" forcerange="{} {}"/>"#,
                Num(kp),
                Num(kd),
                Num(lo),
                Num(hi),
                Num(-joint.effort),
                Num(joint.effort),
                n = joint.name
            )?;
        }
    }
    for leg in &legs {
        let wheel = &leg.joints[5];
        writeln!(
            out,
            r#"    <velocity name="{n}" joint="{n}" kv="{}" forcerange="{} {}"/>"#,
            Num(sv.wheel_kd_nm_s_per_rad),
            Num(-wheel.effort),
            Num(wheel.effort),
            n = wheel.name
        )?;
    }
    writeln!(out, "  </actuator>")?;

    // The nominal posture: chassis upright at z0, every joint at its standing value; the servos
    // hold it and the wheels stand still.
    let mut qpos = vec![0.0, 0.0, z0, 1.0, 0.0, 0.0, 0.0];
    let mut ctrl = Vec::new();
    for leg in &legs {
        qpos.extend(leg.joints.iter().map(|j| j.stand));
        ctrl.extend(leg.joints[..3].iter().map(|j| j.stand));
    }
    ctrl.extend([0.0; 4]);
    writeln!(
        out,
        "  <keyframe>\n    <key name=\"stand\" qpos=\"{}\" ctrl=\"{}\"/>\n  </keyframe>\n</mujoco>",
        Nums(&qpos),
        Nums(&ctrl)
    )
}

/// A joint element: hinge or slide, with its build value as `ref`, range, spring, and for the
/// wheel `wheel_armature`.
fn write_joint(out: &mut String, j: &Joint, wheel_armature: f64, pad: &str) -> fmt::Result {
    let kind = match j.kind {
        JointKind::Revolute | JointKind::Continuous => "hinge",
        JointKind::Prismatic => "slide",
    };
    write!(
        out,
        r#"{pad}  <joint name="{}" type="{kind}" axis="{}""#,
        j.name,
        Xyz(j.axis)
    )?;
    if j.build != 0.0 {
        write!(out, r#" ref="{}""#, Num(j.build))?;
    }
    if let Some([lo, hi]) = j.range {
        write!(out, r#" range="{} {}""#, Num(lo), Num(hi))?;
    }
    if j.stiffness > 0.0 {
        write!(
            out,
            r#" stiffness="{}" springref="{}""#,
            Num(j.stiffness),
            Num(j.spring_ref)
        )?;
    }
    if j.damping > 0.0 {
        write!(out, r#" damping="{}""#, Num(j.damping))?;
    }
    if j.kind == JointKind::Continuous {
        write!(out, r#" armature="{}""#, Num(wheel_armature))?;
    }
    writeln!(out, "/>")
}

/// A body's `<inertial>` (mass, centre of mass, full inertia) and its collision geom.
fn write_inertial_and_geom(out: &mut String, b: &Body, indent: usize) -> fmt::Result {
    let pad = " ".repeat(indent);
    let i = &b.inertia;
    let full = [
        i[(0, 0)],
        i[(1, 1)],
        i[(2, 2)],
        i[(0, 1)],
        i[(0, 2)],
        i[(1, 2)],
    ];
    writeln!(
        out,
        r#"{pad}<inertial pos="{}" mass="{}" fullinertia="{}"/>"#,
        Xyz(b.com),
        Num(b.mass_kg),
        Nums(&full)
    )?;
    let shape = match b.shape {
        Shape::Capsule { to, radius } => format!(
            r#"type="capsule" fromto="0 0 0 {}" size="{}""#,
            Xyz(to),
            Num(radius)
        ),
        Shape::Sphere { radius } => format!(r#"type="sphere" size="{}""#, Num(radius)),
        Shape::Cylinder {
            axis,
            radius,
            length,
        } => format!(
            r#"type="cylinder" fromto="{} {}" size="{}" rgba="0.15 0.15 0.15 1""#,
            Xyz(-axis * (length / 2.0)),
            Xyz(axis * (length / 2.0)),
            Num(radius)
        ),
        Shape::Box { half } => format!(r#"type="box" size="{}""#, Xyz(half)),
    };
    writeln!(out, r#"{pad}<geom name="{}" {shape}/>"#, b.name)
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use crate::export::{joint_name, link_name};
    use crate::LegId;

    /// Every value of attribute `attr` in elements `<tag ...>`, in document order.
    fn attrs<'a>(xml: &'a str, tag: &str, attr: &str) -> Vec<&'a str> {
        let key = format!(" {attr}=\"");
        xml.match_indices(&format!("<{tag} "))
            .filter_map(|(at, _)| {
                let element = &xml[at..at + xml[at..].find('>').unwrap()];
                let start = element.find(&key)? + key.len();
                Some(&element[start..start + element[start..].find('"').unwrap()])
            })
            .collect()
    }

    fn numbers(list: &str) -> Vec<f64> {
        list.split_whitespace()
            .map(|v| v.parse().unwrap())
            .collect()
    }

    #[test]
    fn masses_sum_to_the_model_total() {
        let c = Config::default();
        let masses = numbers(&attrs(&mjcf(&c), "inertial", "mass").join(" "));
        assert_eq!(masses.len(), 1 + 4 * 6);
        let total: f64 = masses.iter().sum();
        let model = RobotModel::from_config(&c);
        assert!((total - model.total_mass_kg()).abs() < 1e-12, "{total}");
        assert!((total - 11.0).abs() < 1e-12, "{total}");
    }

    #[test]
    fn every_joint_and_body_is_named_once() {
        let xml = mjcf(&Config::default());
        let (joints, bodies) = (attrs(&xml, "joint", "name"), attrs(&xml, "body", "name"));
        assert_eq!((joints.len(), bodies.len()), (24, 1 + 24));
        assert_eq!(bodies[0], "chassis");
        for leg in LegId::ALL {
            for k in 0..6 {
                let (j, b) = (joint_name(leg, k), link_name(leg, k));
                assert_eq!(joints.iter().filter(|n| **n == j).count(), 1, "{j}");
                assert_eq!(bodies.iter().filter(|n| **n == b).count(), 1, "{b}");
            }
        }
        assert_eq!(xml.matches(TERRAIN_MARKER).count(), 1);
        assert!(xml.find(TERRAIN_MARKER).unwrap() < xml.find("</worldbody>").unwrap());
    }

    #[test]
    fn sixteen_actuators_servos_first_then_wheels() {
        let c = Config::default();
        let xml = mjcf(&c);
        let servos: Vec<String> = LegId::ALL
            .iter()
            .flat_map(|&l| (0..3).map(move |k| joint_name(l, k)))
            .collect();
        let wheels: Vec<String> = LegId::ALL.iter().map(|&l| joint_name(l, 5)).collect();
        assert_eq!(attrs(&xml, "position", "joint"), servos);
        assert_eq!(attrs(&xml, "velocity", "joint"), wheels);
        assert!(xml.find("<velocity ").unwrap() > xml.rfind("<position ").unwrap());
        let sv = &c.servo;
        let kp = numbers(&attrs(&xml, "position", "kp")[..3].join(" "));
        assert_eq!(
            kp,
            [
                sv.abduction_kp_nm_per_rad,
                sv.hip_kp_nm_per_rad,
                sv.knee_kp_nm_per_rad
            ]
        );
        let knee = numbers(attrs(&xml, "position", "forcerange")[2]);
        assert_eq!(knee, [-sv.knee_max_torque_nm, sv.knee_max_torque_nm]);
    }

    #[test]
    fn stand_keyframe_and_springs_come_from_the_config() {
        let c = Config::default();
        let xml = mjcf(&c);
        let qpos = numbers(attrs(&xml, "key", "qpos")[0]);
        let ctrl = numbers(attrs(&xml, "key", "ctrl")[0]);
        assert_eq!((qpos.len(), ctrl.len()), (7 + 24, 16));
        let model = RobotModel::from_config(&c);
        assert_eq!(qpos[2], stand_height_m(&model));
        for leg in LegId::ALL {
            for k in 0..3 {
                assert_eq!(qpos[7 + 6 * leg.index() + k], model.leg(leg).nominal[k]);
                assert_eq!(ctrl[3 * leg.index() + k], model.leg(leg).nominal[k]);
            }
        }
        assert_eq!(&ctrl[12..], &[0.0; 4]);
        assert_eq!(
            numbers(attrs(&xml, "option", "timestep")[0]),
            [c.sim.time_step_s]
        );
        // Per leg θ1, θ2, θ3 and both springs have a range, the wheel an armature.
        let s = &c.sensor;
        assert_eq!(attrs(&xml, "joint", "range").len(), 20);
        assert_eq!(attrs(&xml, "joint", "armature").len(), 4);
        let stiffness = numbers(&attrs(&xml, "joint", "stiffness")[..2].join(" "));
        assert_eq!(
            stiffness,
            [s.torsional_stiffness_nm_per_rad, s.linear_stiffness_n_per_m]
        );
        let ranges = attrs(&xml, "joint", "range");
        assert_eq!(numbers(ranges[3]), s.torsion_limits_rad);
        assert_eq!(numbers(ranges[4]), s.extension_limits_m);
    }
}
