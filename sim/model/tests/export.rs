//! The MJCF and URDF exports read back by their own tools: the URDF by a URDF parser, the MJCF by
//! MuJoCo when its Python package is installed (`python3`, or the interpreter `HWLV_PYTHON`
//! names).
#![allow(clippy::unwrap_used)]

use std::process::Command;

use hwlv_model::export::{self, ankle_link, joint_name, BASE_LINK};
use hwlv_model::{Config, JointAngles, LegId, RobotModel};
use nalgebra::{Isometry3, Point3, Rotation3, Translation3, Unit, UnitQuaternion, Vector3};
use urdf_rs::JointType;

fn joint<'a>(robot: &'a urdf_rs::Robot, name: &str) -> &'a urdf_rs::Joint {
    robot
        .joints
        .iter()
        .find(|j| j.name == name)
        .unwrap_or_else(|| panic!("no joint {name}"))
}

/// A joint's `<origin>` as a pose of the child in the parent.
fn origin(j: &urdf_rs::Joint) -> Isometry3<f64> {
    let [r, p, y] = j.origin.rpy.0;
    Isometry3::from_parts(
        Translation3::from(Vector3::from(j.origin.xyz.0)),
        UnitQuaternion::from_euler_angles(r, p, y),
    )
}

/// The pose of `leg`'s sensor frame {4} in `base_link`, chaining the URDF's joints at angles `q`
/// with the springs at rest.
fn urdf_ankle(robot: &urdf_rs::Robot, leg: LegId, q: &JointAngles) -> Isometry3<f64> {
    let mut pose = Isometry3::identity();
    for k in 0..5 {
        let j = joint(robot, &joint_name(leg, k));
        let value = if k < 3 { q[k] } else { 0.0 };
        let axis = Unit::new_normalize(Vector3::from(j.axis.xyz.0));
        let motion = match j.joint_type {
            JointType::Prismatic => Isometry3::from_parts(
                Translation3::from(axis.into_inner() * value),
                UnitQuaternion::identity(),
            ),
            _ => Isometry3::from_parts(
                Translation3::identity(),
                UnitQuaternion::from_axis_angle(&axis, value),
            ),
        };
        pose = pose * origin(j) * motion;
    }
    pose * origin(joint(robot, &format!("{}_joint", ankle_link(leg))))
}

#[test]
fn urdf_reads_back_with_the_config_joints_and_masses() {
    let c = Config::default();
    let model = RobotModel::from_config(&c);
    let robot = urdf_rs::read_from_string(&export::urdf(&c)).unwrap();
    assert_eq!(robot.name, c.robot.id);
    assert_eq!(robot.links.len(), 1 + 4 * 7);
    assert_eq!(robot.links[0].name, BASE_LINK);
    // 24 moving joints (six per leg) and the four fixed sensor frames.
    assert_eq!(robot.joints.len(), 28);
    let fixed = robot
        .joints
        .iter()
        .filter(|j| j.joint_type == JointType::Fixed)
        .count();
    assert_eq!(fixed, 4);

    let s = &c.sensor;
    for leg in LegId::ALL {
        let g = model.leg(leg);
        for k in 0..3 {
            let j = joint(&robot, &joint_name(leg, k));
            assert_eq!(j.joint_type, JointType::Revolute, "{}", j.name);
            let limits = [g.limits[k].min_rad, g.limits[k].max_rad];
            assert_eq!([j.limit.lower, j.limit.upper], limits, "{}", j.name);
            let effort = if k == 2 {
                c.servo.knee_max_torque_nm
            } else {
                c.servo.hip_max_torque_nm
            };
            assert_eq!(j.limit.effort, effort, "{}", j.name);
        }
        let tor = joint(&robot, &joint_name(leg, 3));
        assert_eq!(tor.joint_type, JointType::Revolute);
        assert_eq!([tor.limit.lower, tor.limit.upper], s.torsion_limits_rad);
        let damping = tor.dynamics.as_ref().map(|d| d.damping);
        assert_eq!(damping, Some(s.torsional_damping_nm_s_per_rad));
        let sl = joint(&robot, &joint_name(leg, 4));
        assert_eq!(sl.joint_type, JointType::Prismatic);
        assert_eq!([sl.limit.lower, sl.limit.upper], s.extension_limits_m);
        let whl = joint(&robot, &joint_name(leg, 5));
        assert_eq!(whl.joint_type, JointType::Continuous);
        assert_eq!(whl.limit.effort, c.servo.wheel_max_torque_nm);
    }

    let total: f64 = robot.links.iter().map(|l| l.inertial.mass.value).sum();
    assert!((total - model.total_mass_kg()).abs() < 1e-12, "{total}");
    assert!((total - 11.0).abs() < 1e-12, "{total}");
}

#[test]
fn urdf_joint_angles_are_the_model_angles() {
    let c = Config::default();
    let model = RobotModel::from_config(&c);
    let robot = urdf_rs::read_from_string(&export::urdf(&c)).unwrap();
    for leg in LegId::ALL {
        let g = model.leg(leg);
        for q in [
            g.nominal,
            JointAngles::zeros(),
            JointAngles::new(0.3, -0.8, 1.1),
        ] {
            let pose = urdf_ankle(&robot, leg, &q);
            let ankle = pose * Point3::origin();
            let expected = g.ankle_in_platform(&q);
            assert!(
                (ankle - expected).norm() < 1e-9,
                "{leg} {q}: {ankle} vs {expected}"
            );
            let r4: Rotation3<f64> = pose.rotation.to_rotation_matrix();
            let turn = r4.matrix() - g.platform_from_ankle_rotation(&q).matrix();
            assert!(turn.norm() < 1e-9, "{leg} {q}: {r4}");
        }
    }
}

/// Loads the MJCF (argv[1]), poses the legs at argv[2] (θ1, θ2, θ3 per leg of argv[3], comma
/// separated) and prints the wheel centres; then steps 1000 times from `stand`.
const MUJOCO_CHECK: &str = r#"
import sys
import mujoco
m = mujoco.MjModel.from_xml_path(sys.argv[1])
d = mujoco.MjData(m)
posed = [float(v) for v in sys.argv[2].split(",")]
legs = sys.argv[3].split(",")
key = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_KEY, "stand")
mujoco.mj_resetDataKeyframe(m, d, key)
for i, leg in enumerate(legs):
    for k, j in enumerate(["abd", "hip", "knee"]):
        d.qpos[m.joint(leg + "_" + j).qposadr[0]] = posed[3 * i + k]
mujoco.mj_kinematics(m, d)
for leg in legs:
    print("wheel", leg, " ".join(repr(float(v)) for v in d.body(leg + "_wheel").xpos))
mujoco.mj_resetDataKeyframe(m, d, key)
for _ in range(1000):
    mujoco.mj_step(m, d)
print("sizes", m.nq, m.nu)
print("mass", repr(float(sum(m.body_mass))))
print("chassis_z", repr(float(d.body("chassis").xpos[2])))
"#;

#[test]
fn mujoco_loads_the_mjcf_and_it_stands() {
    let python = std::env::var("HWLV_PYTHON").unwrap_or_else(|_| "python3".to_string());
    let has_mujoco = Command::new(&python)
        .args(["-c", "import mujoco"])
        .output()
        .map(|o| o.status.success())
        .unwrap_or(false);
    if !has_mujoco {
        println!("skipped: the mujoco Python package is not installed (pip install mujoco)");
        return;
    }
    let c = Config::default();
    let model = RobotModel::from_config(&c);
    let path = std::env::temp_dir().join(format!("hwlv-export-{}.xml", std::process::id()));
    std::fs::write(&path, export::mjcf(&c)).unwrap();
    // A posture away from the build one: qpos must hold the model's joint angles.
    let posture = |leg: LegId| {
        if leg.is_front() {
            JointAngles::new(0.1, 0.7, -0.4)
        } else {
            JointAngles::new(-0.1, -0.6, 0.5)
        }
    };
    let angles: Vec<String> = LegId::ALL
        .iter()
        .flat_map(|&l| posture(l).iter().copied().collect::<Vec<f64>>())
        .map(|v| v.to_string())
        .collect();
    let names: Vec<&str> = LegId::ALL.iter().map(|l| l.as_str()).collect();
    let out = Command::new(&python)
        .arg("-c")
        .arg(MUJOCO_CHECK)
        .arg(&path)
        .arg(angles.join(","))
        .arg(names.join(","))
        .output()
        .unwrap();
    let _ = std::fs::remove_file(&path);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{stdout}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    println!("{stdout}");

    let line = |key: &str| {
        let l = stdout.lines().find(|l| l.starts_with(key)).unwrap();
        l.split_whitespace().skip(1).collect::<Vec<&str>>()
    };
    assert_eq!(line("sizes"), ["31", "16"]);
    let mass: f64 = line("mass")[0].parse().unwrap();
    assert!((mass - 11.0).abs() < 1e-6, "{mass}");
    assert!((mass - model.total_mass_kg()).abs() < 1e-6, "{mass}");
    let z: f64 = line("chassis_z")[0].parse().unwrap();
    assert!(z > 0.1, "the chassis fell to z = {z}");

    let z0 = export::stand_height_m(&model);
    for leg in LegId::ALL {
        let l = stdout
            .lines()
            .find(|l| l.starts_with(&format!("wheel {leg} ")))
            .unwrap();
        let xyz: Vec<f64> = l
            .split_whitespace()
            .skip(2)
            .map(|v| v.parse().unwrap())
            .collect();
        let got = Point3::new(xyz[0], xyz[1], xyz[2]);
        let expected = model.leg(leg).ankle_in_platform(&posture(leg)) + Vector3::z() * z0;
        assert!((got - expected).norm() < 1e-9, "{leg}: {got} vs {expected}");
    }
}
