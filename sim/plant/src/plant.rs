//! The plant: the paper's robot as a rapier simulation.
//!
//! Structure: the chassis is a free rigid body; each leg is
//! one reduced-coordinate multibody rooted at its hip link, joined to the chassis by an impulse
//! revolute joint (θ1). Inside the multibody: hip pitch θ2, knee θ3, the sensor's torsion
//! revolute and prismatic joints, and the wheel joint. All forces come from contacts, joint
//! servos and the two physical springs of each sensor; nothing is written into the plant as a
//! formula of the answer.
//!
//! - Servos (θ2, θ3, wheel): PD on position with velocity feed-forward and a torque limit,
//!   realised as the multibody's implicit joint spring and damper whose rest point is placed so
//!   that the spring-damper torque equals the saturated PD torque (stable on light links).
//! - Servo θ1: rapier's force-based joint motor with the same gains and torque limit.
//! - Sensor springs: implicit joint springs with the config's stiffness and rest, and end stops.
//! - Wheel: a velocity servo (torque from the rate error, torque-limited); the brake is a
//!   position servo holding the angle where it engaged; `Free` applies no torque.
//!
//! Frames: world z up, x the drive direction; the robot starts at x = y = 0 on the terrain.

use nalgebra::{Isometry3, Point3, Quaternion, Translation3, UnitQuaternion, Vector3};
use rapier3d::prelude::*;
use rapier3d::utils::OrthonormalBasis;

use hwlv_protocol as proto;

use crate::terrain::{Terrain, GROUND_THICKNESS_M};
use hwlv_model::config::{Config, OutOfRange, WheelShape};
use hwlv_model::kinematics::JointAngles;
use hwlv_model::robot::RobotModel;
use hwlv_model::LegId;

mod build;
mod readings;

/// The wheel joint turns about z4, which points to the robot's right (−y) in the nominal
/// posture; forward rolling is a negative turn about z4. Encoders and commands use forward = +.
const WHEEL_SIGN: f64 = -1.0;

/// The spatial index of a revolute joint's DoF (its angular x axis) and of a prismatic joint's
/// (its linear x axis) in rapier's multibody coordinates.
const AXIS_REVOLUTE: usize = 3;
const AXIS_PRISMATIC: usize = 0;

/// Collision group of the terrain.
const TERRAIN_GROUP: Group = Group::GROUP_1;
/// Collision group of every robot part: robot parts touch the terrain, never each other.
const ROBOT_GROUP: Group = Group::GROUP_2;

/// Why the plant could not be built.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum PlantError {
    #[error("robot id: {0}")]
    RobotId(String),
    #[error("rapier refused the {0} joint")]
    Joint(&'static str),
}

/// Counts of targets the plant refused or clamped.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct TargetCounts {
    /// Non-finite targets (or, with `servo.out_of_range = "refuse"`, targets beyond the limits).
    pub refused: u64,
    /// Targets moved onto a joint limit.
    pub clamped: u64,
}

/// Handles of one leg's parts.
#[derive(Clone, Debug)]
struct LegParts {
    /// hip, thigh, shank, sensor arm, sensor slider, wheel.
    bodies: [RigidBodyHandle; 6],
    wheel_collider: ColliderHandle,
    hip_joint: ImpulseJointHandle,
    /// Multibody joints: θ2, θ3, torsion, prismatic, wheel.
    mb_joints: [MultibodyJointHandle; 5],
    /// Joint angles at build time (multibody coordinates count from here).
    q_build: JointAngles,
    /// Hip abduction axis in the chassis frame.
    hip_axis_local: Vector3<f64>,
}

/// One servo's state: its accepted target and, for the wheel, the integrated angle target.
#[derive(Clone, Debug)]
struct LegServo {
    position_rad: [f64; 3],
    velocity_rad_s: [f64; 3],
    wheel: proto::WheelCommand,
    wheel_target_rad: f64,
}

/// A small, seeded, portable PRNG (splitmix64) for the measurement noise.
#[derive(Clone, Debug)]
struct Noise {
    state: u64,
}

impl Noise {
    fn next_u64(&mut self) -> u64 {
        self.state = self.state.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.state;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    fn uniform(&mut self) -> f64 {
        ((self.next_u64() >> 11) as f64 + 0.5) / (1u64 << 53) as f64
    }

    /// A standard normal sample (Box-Muller).
    fn gaussian(&mut self) -> f64 {
        let (u1, u2) = (self.uniform(), self.uniform());
        (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
    }

    /// `value` with noise of standard deviation `sigma`, quantised to `step` (0: none).
    fn measure(&mut self, value: f64, sigma: f64, step: f64) -> f64 {
        let v = if sigma > 0.0 {
            value + sigma * self.gaussian()
        } else {
            value
        };
        if step > 0.0 {
            (v / step).round() * step
        } else {
            v
        }
    }
}

/// The simulated robot and its terrain.
pub struct Plant {
    model: RobotModel,
    config: Config,
    robot: proto::RobotId,
    gravity: Vector,
    params: IntegrationParameters,
    pipeline: PhysicsPipeline,
    islands: IslandManager,
    broad_phase: DefaultBroadPhase,
    narrow_phase: NarrowPhase,
    bodies: RigidBodySet,
    colliders: ColliderSet,
    impulse_joints: ImpulseJointSet,
    multibody_joints: MultibodyJointSet,
    soft_bodies: SoftBodySet,
    ccd: CCDSolver,
    chassis: RigidBodyHandle,
    chassis_collider: ColliderHandle,
    terrain_colliders: Vec<ColliderHandle>,
    legs: [LegParts; 4],
    servos: [LegServo; 4],
    noise: Noise,
    tick: u64,
    counts: TargetCounts,
    /// The torques the servos asked for in the last step (θ1, θ2, θ3, wheel), after the limits.
    torques: [[f64; 4]; 4],
    /// Sim time since the last joint targets, s; whether the drives' watchdog is armed, and
    /// whether it holds.
    since_targets_s: f64,
    watchdog_armed: bool,
    holding: bool,
}

fn v32(v: &Vector3<f64>) -> Vector {
    Vector::new(v.x as f32, v.y as f32, v.z as f32)
}

fn v64(v: Vector) -> Vector3<f64> {
    Vector3::new(v.x as f64, v.y as f64, v.z as f64)
}

fn pose_of(p: &Pose) -> proto::Pose {
    let q = p.rotation;
    proto::Pose {
        position_m: [
            p.translation.x as f64,
            p.translation.y as f64,
            p.translation.z as f64,
        ],
        orientation_xyzw: [q.x as f64, q.y as f64, q.z as f64, q.w as f64],
    }
}

fn isometry_of(p: &Pose) -> Isometry3<f64> {
    let q = p.rotation;
    Isometry3::from_parts(
        Translation3::new(
            p.translation.x as f64,
            p.translation.y as f64,
            p.translation.z as f64,
        ),
        UnitQuaternion::from_quaternion(Quaternion::new(
            q.w as f64, q.x as f64, q.y as f64, q.z as f64,
        )),
    )
}

/// The angle of rotation `q` about `axis` (unit), assuming `q` turns about that axis.
fn twist_angle(q: &UnitQuaternion<f64>, axis: &Vector3<f64>) -> f64 {
    let v = Vector3::new(q.i, q.j, q.k);
    2.0 * v.dot(axis).atan2(q.w)
}

/// Rapier's angular motor measures an angle by `sin(θ/2)` (the vector part of the joint's
/// quaternion), so a stiffness `k` pulls with `k (sin(a/2) − sin(q/2))`, about `k/2 · (a − q)`.
/// This factor, `(a − q) / (sin(a/2) − sin(q/2))`, makes the motor's pull `kp (a − q)`, the PD
/// law the configuration states (the limit `2 / cos(q/2)` where `a = q`).
fn half_angle_secant(a: f64, q: f64) -> f64 {
    let ds = (a / 2.0).sin() - (q / 2.0).sin();
    if (a - q).abs() > 1e-6 && ds.abs() > 1e-12 {
        (a - q) / ds
    } else {
        2.0 / (q / 2.0).cos()
    }
}

impl Plant {
    /// The robot model the plant was built from.
    pub fn model(&self) -> &RobotModel {
        &self.model
    }

    /// The integration step, s.
    pub fn time_step_s(&self) -> f64 {
        self.config.sim.time_step_s
    }

    /// Plant ticks so far.
    pub fn tick(&self) -> u64 {
        self.tick
    }

    /// Sim time, ns.
    pub fn sim_time_ns(&self) -> u64 {
        (self.tick as f64 * self.config.sim.time_step_s * 1e9).round() as u64
    }

    /// The torques the servos applied in the last step, per leg (θ1, θ2, θ3, wheel), N·m.
    pub fn servo_torques(&self) -> [[f64; 4]; 4] {
        self.torques
    }

    /// Targets refused or clamped so far.
    pub fn target_counts(&self) -> TargetCounts {
        self.counts
    }

    fn configure_springs(&mut self) {
        let s = self.config.sensor.clone();
        let joints: Vec<[MultibodyJointHandle; 5]> =
            self.legs.iter().map(|l| l.mb_joints).collect();
        for [_, _, j_arm, j_slider, _] in joints {
            // The torsion spring on the revolute's angular axis (spatial index 3), the linear
            // spring on the prismatic's axis (index 0).
            self.set_spring_damper(
                j_arm,
                AXIS_REVOLUTE,
                s.torsional_stiffness_nm_per_rad,
                s.torsional_damping_nm_s_per_rad,
                -s.rest_angle_rad,
            );
            self.set_spring_damper(
                j_slider,
                AXIS_PRISMATIC,
                s.linear_stiffness_n_per_m,
                s.linear_damping_n_s_per_m,
                0.0,
            );
        }
    }

    /// Sets every joint's servo target. Non-finite targets are refused (the servo keeps its
    /// last target); targets beyond the joint limits are clamped or refused as the config says.
    pub fn set_targets(&mut self, targets: &[proto::LegJointTarget; 4]) {
        self.since_targets_s = 0.0;
        self.holding = false;
        for leg in LegId::ALL {
            let t = &targets[leg.index()];
            let limits = self.model.leg(leg).limits;
            let servo = &mut self.servos[leg.index()];
            for (j, lim) in limits.iter().enumerate() {
                let (p, v) = (t.position_rad[j], t.velocity_rad_s[j]);
                if !(p.is_finite() && v.is_finite()) {
                    self.counts.refused += 1;
                    continue;
                }
                if p < lim.min_rad || p > lim.max_rad {
                    match self.config.servo.out_of_range {
                        OutOfRange::Refuse => {
                            self.counts.refused += 1;
                            continue;
                        }
                        OutOfRange::Clamp => {
                            self.counts.clamped += 1;
                            servo.position_rad[j] = p.clamp(lim.min_rad, lim.max_rad);
                            servo.velocity_rad_s[j] = 0.0;
                            continue;
                        }
                    }
                }
                servo.position_rad[j] = p;
                servo.velocity_rad_s[j] = v;
            }
            match t.wheel {
                proto::WheelCommand::Velocity { rad_s } if !rad_s.is_finite() => {
                    self.counts.refused += 1
                }
                ref w => {
                    if matches!(w, proto::WheelCommand::Brake)
                        && !matches!(servo.wheel, proto::WheelCommand::Brake)
                    {
                        // The brake locks where it engages.
                        servo.wheel_target_rad = f64::NAN;
                    }
                    servo.wheel = w.clone();
                }
            }
        }
    }

    /// The drives' watchdog, once per step: past `servo.watchdog_s` without joint targets
    /// ([`Plant::set_targets`]), every servo holds its last position target without
    /// feed-forward and every wheel brakes where it is; the next targets release it.
    fn watchdog(&mut self) {
        if !self.watchdog_armed {
            return;
        }
        if self.since_targets_s >= self.config.servo.watchdog_s && !self.holding {
            self.holding = true;
            for servo in &mut self.servos {
                servo.velocity_rad_s = [0.0; 3];
                if !matches!(servo.wheel, proto::WheelCommand::Brake) {
                    servo.wheel = proto::WheelCommand::Brake;
                    servo.wheel_target_rad = f64::NAN;
                }
            }
        }
        self.since_targets_s += self.config.sim.time_step_s;
    }

    /// Arms the drives' watchdog (the plant service does, whose targets come over a network; a
    /// loop that sets targets every step, or a test that sets them once, needs none).
    pub fn arm_watchdog(&mut self) {
        self.watchdog_armed = true;
        self.since_targets_s = 0.0;
    }

    /// Joint coordinate `i` (spatial index) of a multibody joint, and its rate.
    fn mb_coord(&self, h: MultibodyJointHandle, axis: usize) -> (f64, f64) {
        match self.multibody_joints.get(h) {
            Some((mb, link_id)) => match mb.link(link_id) {
                Some(link) => {
                    let q = link.joint().coords()[axis] as f64;
                    let v = mb
                        .joint_velocity(link)
                        .iter()
                        .next()
                        .copied()
                        .unwrap_or(0.0) as f64;
                    (q, v)
                }
                None => (0.0, 0.0),
            },
            None => (0.0, 0.0),
        }
    }

    /// θ1 from the chassis and hip bodies' relative rotation, and its rate.
    fn hip_angle(&self, leg: &LegParts) -> (f64, f64) {
        let c = &self.bodies[self.chassis];
        let h = &self.bodies[leg.bodies[0]];
        let rel = isometry_of(c.position()).rotation.inverse() * isometry_of(h.position()).rotation;
        let angle = twist_angle(&rel, &leg.hip_axis_local);
        let axis_world = isometry_of(c.position()).rotation * leg.hip_axis_local;
        let rate = (v64(h.angvel()) - v64(c.angvel())).dot(&axis_world);
        (leg.q_build[0] + angle, rate)
    }

    /// The true joint angles and rates of one leg (encoders before noise).
    fn joint_state(&self, leg: &LegParts) -> ([f64; 3], [f64; 3]) {
        let (q1, v1) = self.hip_angle(leg);
        let (q2, v2) = self.mb_coord(leg.mb_joints[0], AXIS_REVOLUTE);
        let (q3, v3) = self.mb_coord(leg.mb_joints[1], AXIS_REVOLUTE);
        ([q1, leg.q_build[1] + q2, leg.q_build[2] + q3], [v1, v2, v3])
    }

    /// Applies the servo laws for this step (PD + feed-forward + torque limit).
    fn apply_servos(&mut self) {
        let sv = self.config.servo.clone();
        for i in 0..4 {
            let (q, v) = self.joint_state(&self.legs[i]);
            let leg = self.legs[i].clone();
            let servo = self.servos[i].clone();
            // θ1: rapier motor on the impulse joint (target relative to the build posture).
            let max1 = sv.hip_max_torque_nm;
            self.torques[i][0] = (sv.abduction_kp_nm_per_rad * (servo.position_rad[0] - q[0])
                + sv.abduction_kd_nm_s_per_rad * (servo.velocity_rad_s[0] - v[0]))
                .clamp(-max1, max1);
            if let Some(j) = self.impulse_joints.get_mut(leg.hip_joint, false) {
                let target = servo.position_rad[0] - leg.q_build[0];
                j.data.set_motor(
                    JointAxis::AngX,
                    target as f32,
                    servo.velocity_rad_s[0] as f32,
                    (sv.abduction_kp_nm_per_rad * half_angle_secant(target, q[0] - leg.q_build[0]))
                        as f32,
                    sv.abduction_kd_nm_s_per_rad as f32,
                );
                j.data.set_motor_max_force(JointAxis::AngX, max1 as f32);
            }
            // θ2, θ3: implicit spring-damper with a rest point that yields the saturated PD torque.
            for (k, (kp, kd, tmax)) in [
                (
                    1usize,
                    (
                        sv.hip_kp_nm_per_rad,
                        sv.hip_kd_nm_s_per_rad,
                        sv.hip_max_torque_nm,
                    ),
                ),
                (
                    2usize,
                    (
                        sv.knee_kp_nm_per_rad,
                        sv.knee_kd_nm_s_per_rad,
                        sv.knee_max_torque_nm,
                    ),
                ),
            ] {
                let pd =
                    kp * (servo.position_rad[k] - q[k]) + kd * (servo.velocity_rad_s[k] - v[k]);
                let tau = pd.clamp(-tmax, tmax);
                self.torques[i][k] = tau;
                // kp (rest − q) − kd v = tau  ⇒  rest = q + (tau + kd v) / kp, in joint coords.
                let rest = q[k] + (tau + kd * v[k]) / kp - leg.q_build[k];
                self.set_spring_damper(leg.mb_joints[k - 1], AXIS_REVOLUTE, kp, kd, rest);
            }
            // Wheel: angle target integrated from the commanded rate; brake holds. Worked in the
            // encoder's sign (forward rolling positive), set on the joint's coordinate.
            let (wq, wv) = self.wheel_state(&leg);
            let s = &mut self.servos[i];
            if s.wheel_target_rad.is_nan() {
                s.wheel_target_rad = wq;
            }
            let (kp, kd, tmax) = (
                sv.wheel_kp_nm_per_rad,
                sv.wheel_kd_nm_s_per_rad,
                sv.wheel_max_torque_nm,
            );
            let (stiff, damp, rest) = match s.wheel {
                proto::WheelCommand::Free => {
                    s.wheel_target_rad = wq;
                    (0.0, 0.0, wq)
                }
                proto::WheelCommand::Brake => {
                    let pd = kp * (s.wheel_target_rad - wq) - kd * wv;
                    let tau = pd.clamp(-tmax, tmax);
                    (kp, kd, wq + (tau + kd * wv) / kp)
                }
                proto::WheelCommand::Velocity { rad_s } => {
                    // A velocity loop: torque from the rate error only, so wheels that roll at
                    // slightly different rates do not wind up forces against each other.
                    s.wheel_target_rad = wq;
                    let tau = (kd * (rad_s - wv)).clamp(-tmax, tmax);
                    (kp, kd, wq + (tau + kd * wv) / kp)
                }
            };
            self.torques[i][3] = stiff * (rest - wq) - damp * wv;
            self.set_spring_damper(
                leg.mb_joints[4],
                AXIS_REVOLUTE,
                stiff,
                damp,
                WHEEL_SIGN * rest,
            );
        }
    }

    /// Wheel angle and rate, positive when the wheel rolls the leg forward.
    fn wheel_state(&self, leg: &LegParts) -> (f64, f64) {
        let (q, v) = self.mb_coord(leg.mb_joints[4], AXIS_REVOLUTE);
        (WHEEL_SIGN * q, WHEEL_SIGN * v)
    }

    /// The implicit spring (stiffness, rest) and damper of one multibody joint's single DoF.
    fn set_spring_damper(
        &mut self,
        h: MultibodyJointHandle,
        axis: usize,
        k: f64,
        d: f64,
        rest: f64,
    ) {
        if let Some((mb, link_id)) = self.multibody_joints.get_mut(h) {
            let dof = mb.link(link_id).map(|l| l.assembly_id());
            if let Some(l) = mb.link_mut(link_id) {
                l.joint.set_spring(axis, k as f32, rest as f32);
            }
            if let Some(damping) = dof.and_then(|i| mb.damping_mut().get_mut(i)) {
                *damping = d as f32;
            }
        }
    }

    /// Advances the simulation by one time step.
    pub fn step(&mut self) {
        self.watchdog();
        self.apply_servos();
        self.pipeline.step(
            self.gravity,
            &self.params,
            &mut self.islands,
            &mut self.broad_phase,
            &mut self.narrow_phase,
            &mut self.bodies,
            &mut self.colliders,
            &mut self.impulse_joints,
            &mut self.multibody_joints,
            &mut self.soft_bodies,
            &mut self.ccd,
            &(),
            &(),
        );
        self.tick += 1;
    }

    /// The whole robot's centre of mass in the world (truth): chassis, every link and wheel.
    pub fn centre_of_mass(&self) -> Point3<f64> {
        let (mut moment, mut mass) = (nalgebra::Vector3::zeros(), 0.0);
        for (_, b) in self.bodies.iter().filter(|(_, b)| b.is_dynamic()) {
            let m = b.mass() as f64;
            moment += v64(b.center_of_mass()) * m;
            mass += m;
        }
        Point3::from(moment / mass.max(f64::MIN_POSITIVE))
    }

    /// The true joint angles of all legs (for tests comparing FK with the plant).
    pub fn true_joint_angles(&self) -> [JointAngles; 4] {
        std::array::from_fn(|i| {
            let (q, _) = self.joint_state(&self.legs[i]);
            JointAngles::new(q[0], q[1], q[2])
        })
    }

    /// The chassis pose in the world (truth).
    pub fn chassis_pose(&self) -> Isometry3<f64> {
        isometry_of(self.bodies[self.chassis].position())
    }

    /// The wheel centre (ankle) of a leg in the world (truth).
    pub fn wheel_centre(&self, leg: LegId) -> Point3<f64> {
        Point3::from(v64(
            self.bodies[self.legs[leg.index()].bodies[5]].translation()
        ))
    }

    /// The chassis collider (for tests that look at contacts).
    pub fn chassis_collider(&self) -> ColliderHandle {
        self.chassis_collider
    }
}
