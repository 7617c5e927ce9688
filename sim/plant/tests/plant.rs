//! The plant against physics and against the robot model. Every figure is measured on the rapier
//! simulation; each assertion is a validation tolerance of the plant.
#![allow(clippy::unwrap_used)]

use hwlv_model::kinematics::JointAngles;
use hwlv_model::{Config, LegId, RobotModel, SpringDeflection};
use hwlv_protocol as proto;
use hwlv_sim::{Plant, Terrain};
use nalgebra::{Point3, Vector3};

const G: f64 = 9.81;

fn targets(angles: &[JointAngles; 4], wheel: proto::WheelCommand) -> [proto::LegJointTarget; 4] {
    std::array::from_fn(|i| proto::LegJointTarget {
        position_rad: [angles[i][0], angles[i][1], angles[i][2]],
        velocity_rad_s: [0.0; 3],
        wheel: wheel.clone(),
    })
}

fn run(p: &mut Plant, t: &[proto::LegJointTarget; 4], seconds: f64) {
    let n = (seconds / p.time_step_s()).round() as usize;
    for _ in 0..n {
        p.set_targets(t);
        p.step();
    }
}

/// The force in {W} that sensing computes from a reading (eq. 6).
fn sensed(m: &RobotModel, r: &proto::SensorReadings, leg: LegId) -> Vector3<f64> {
    let l = &r.legs[leg.index()];
    let q = JointAngles::from(l.joint_angles_rad);
    let d = SpringDeflection {
        extension_m: l.spring_extension_m,
        torsion_rad: l.spring_torsion_rad,
    };
    m.sensor
        .force_in_world(m.leg(leg), &q, r.imu.roll_rad, r.imu.pitch_rad, &d)
}

fn true_force(t: &proto::GroundTruth, leg: LegId) -> Vector3<f64> {
    t.legs[leg.index()]
        .contact
        .as_ref()
        .map(|c| Vector3::from(c.force_n))
        .unwrap_or_default()
}

/// Stands at nominal: settles with free wheels (contacts find their place without locked-in
/// friction), then brakes.
fn standing() -> (Config, Plant) {
    let c = Config::default();
    let mut p = Plant::new(&c, &Terrain::flat([4.0, 3.0])).unwrap();
    let q = p.model().nominal_angles();
    run(&mut p, &targets(&q, proto::WheelCommand::Free), 0.4);
    run(&mut p, &targets(&q, proto::WheelCommand::Brake), 1.1);
    (c, p)
}

#[test]
fn v1_standing_normal_forces_carry_the_weight() {
    let (_, mut p) = standing();
    let m = p.model().clone();
    let t = p.truth();
    let r = p.sensors();
    let sum: f64 = LegId::ALL.iter().map(|l| true_force(&t, *l).z).sum();
    let weight = m.total_mass_kg() * G;
    assert!(
        (sum - weight).abs() < 0.01 * weight,
        "ground normal sum {sum} N vs {weight} N"
    );
    for leg in LegId::ALL {
        let f = sensed(&m, &r, leg);
        assert!(
            (f.z - 68.6 / 4.0).abs() < 0.05 * 68.6 / 4.0,
            "{leg}: sensed normal {} N",
            f.z
        );
    }
    assert_eq!(t.terrain_contacts, 0, "only the wheels touch the ground");
}

#[test]
fn v2_sensor_equals_true_contact_force_minus_wheel_weight_standing() {
    let (_, mut p) = standing();
    let m = p.model().clone();
    let t = p.truth();
    let r = p.sensors();
    let wheel_weight = Vector3::new(0.0, 0.0, m.leg_masses.wheel_kg * G);
    for leg in LegId::ALL {
        let s = sensed(&m, &r, leg);
        let expected = true_force(&t, leg) - wheel_weight;
        // The sensor has no axis across the leg plane (4F_z = 0): compare in the sagittal plane.
        let (s_xz, e_xz) = (
            Vector3::new(s.x, 0.0, s.z),
            Vector3::new(expected.x, 0.0, expected.z),
        );
        let err = (s_xz - e_xz).norm() / e_xz.norm();
        assert!(
            err < 0.05,
            "{leg}: sensed {s} vs true − wheel weight {expected}: {:.1}%",
            100.0 * err
        );
    }
}

#[test]
fn v2_sensor_equals_true_contact_force_minus_wheel_weight_pushing_a_step_face() {
    // The rear wheels push the robot into a 0.12 m step at 2 rad/s; the front wheels roll free
    // against the face. Averaged over a second of pushing (the spring-mass sensor rings at every
    // bump), the springs read the true contact force minus the wheel's weight.
    let c = Config::default();
    let mut p = Plant::new(&c, &Terrain::with_step([8.0, 3.0], 0.35, 0.12, 2.0)).unwrap();
    let m = p.model().clone();
    let q = m.nominal_angles();
    run(&mut p, &targets(&q, proto::WheelCommand::Brake), 0.3);
    let mut push = targets(&q, proto::WheelCommand::Velocity { rad_s: 2.0 });
    push[0].wheel = proto::WheelCommand::Free;
    push[1].wheel = proto::WheelCommand::Free;
    let wheel_weight = Vector3::new(0.0, 0.0, m.leg_masses.wheel_kg * G);
    let mut sums = [(Vector3::zeros(), Vector3::zeros()); 2];
    let mut n = 0.0;
    let dt = p.time_step_s();
    for k in 0..(2.7 / dt) as usize {
        p.set_targets(&push);
        p.step();
        if k as f64 * dt >= 1.7 {
            n += 1.0;
            let (r, t) = (p.sensors(), p.truth());
            for (i, leg) in [LegId::Leg1, LegId::Leg2].into_iter().enumerate() {
                sums[i].0 += sensed(&m, &r, leg);
                sums[i].1 += true_force(&t, leg) - wheel_weight;
            }
        }
    }
    for (i, leg) in [LegId::Leg1, LegId::Leg2].into_iter().enumerate() {
        let (s, e) = (sums[i].0 / n, sums[i].1 / n);
        assert!(
            e.x < -5.0,
            "{leg}: the face pushes back: mean true F_x {} N",
            e.x
        );
        let err = (s.xz() - e.xz()).norm() / e.xz().norm();
        assert!(
            err < 0.10,
            "{leg}: mean sensed {s} vs true − wheel weight {e}: {:.1}%",
            100.0 * err
        );
    }
}

#[test]
fn v3_forward_kinematics_matches_the_plant_in_static_postures() {
    let c = Config::default();
    let mut rng = 0x2545_F491_4F6C_DD1Du64;
    let mut uniform = move || {
        rng ^= rng << 13;
        rng ^= rng >> 7;
        rng ^= rng << 17;
        (rng >> 11) as f64 / (1u64 << 53) as f64
    };
    let mut worst = 0.0f64;
    for _ in 0..6 {
        let mut p = Plant::new(&c, &Terrain::flat([4.0, 3.0])).unwrap();
        let m = p.model().clone();
        let mut q = m.nominal_angles();
        for qi in &mut q {
            qi[0] += 0.1 * (uniform() - 0.5);
            qi[1] += 0.3 * (uniform() - 0.5);
            qi[2] += 0.3 * (uniform() - 0.5);
        }
        run(&mut p, &targets(&q, proto::WheelCommand::Free), 1.5);
        let r = p.sensors();
        let world_from_chassis = p.chassis_pose();
        for leg in LegId::ALL {
            let l = &r.legs[leg.index()];
            let d = SpringDeflection {
                extension_m: l.spring_extension_m,
                torsion_rad: l.spring_torsion_rad,
            };
            let fk = m.ankle_with_deflection(leg, &JointAngles::from(l.joint_angles_rad), &d);
            let actual = world_from_chassis.inverse() * p.wheel_centre(leg);
            let err = (fk - actual).norm();
            worst = worst.max(err);
            assert!(
                err < 1e-3,
                "{leg}: FK {fk} vs plant {actual}: {:.2} mm",
                err * 1e3
            );
        }
    }
    eprintln!("worst FK error over the postures: {:.3} mm", worst * 1e3);
}

#[test]
fn v4_rolling_moves_the_chassis_at_omega_r() {
    let c = Config::default();
    let mut p = Plant::new(&c, &Terrain::flat([8.0, 3.0])).unwrap();
    let q = p.model().nominal_angles();
    run(&mut p, &targets(&q, proto::WheelCommand::Brake), 0.3);
    let omega = 5.0;
    let drive = targets(&q, proto::WheelCommand::Velocity { rad_s: omega });
    run(&mut p, &drive, 1.0);
    let x0 = p.chassis_pose().translation.vector.x;
    run(&mut p, &drive, 2.0);
    let speed = (p.chassis_pose().translation.vector.x - x0) / 2.0;
    let expected = omega * c.wheel.radius_m;
    assert!(
        (speed - expected).abs() < 0.03 * expected,
        "chassis speed {speed} m/s vs ω·r = {expected} m/s"
    );
}

#[test]
fn v5_driving_into_a_step_gives_the_front_legs_a_horizontal_force() {
    let c = Config::default();
    let mut p = Plant::new(&c, &Terrain::with_step([8.0, 3.0], 0.35, 0.12, 2.0)).unwrap();
    let m = p.model().clone();
    let q = m.nominal_angles();
    run(&mut p, &targets(&q, proto::WheelCommand::Brake), 0.3);
    let drive = targets(&q, proto::WheelCommand::Velocity { rad_s: 4.0 });
    // For each front leg: the wheel's height when the sensed F_x first passes −5 N.
    let mut detected: [Option<f64>; 2] = [None, None];
    for _ in 0..(3.0 / p.time_step_s()) as usize {
        p.set_targets(&drive);
        p.step();
        let r = p.sensors();
        for (k, leg) in [LegId::Leg1, LegId::Leg2].into_iter().enumerate() {
            if detected[k].is_none() && sensed(&m, &r, leg).x < -5.0 {
                detected[k] = Some(p.wheel_centre(leg).z);
            }
        }
    }
    for (k, leg) in [LegId::Leg1, LegId::Leg2].into_iter().enumerate() {
        let z = detected[k].unwrap_or_else(|| panic!("{leg}: sensed F_x never passed −5 N"));
        // Seen while the wheel still stands on the ground at the face, before the driven wheel
        // can start to climb the face by friction.
        assert!(
            z < c.wheel.radius_m + 0.01,
            "{leg}: wheel centre already at z = {z} m"
        );
    }
}

#[test]
fn v7_same_seed_gives_bit_identical_truth() {
    let mut c = Config::default();
    c.sim.encoder_noise_rad = 1e-4;
    c.sim.spring_extension_noise_m = 1e-5;
    let once = || {
        let mut p = Plant::new(&c, &Terrain::with_step([8.0, 3.0], 0.6, 0.08, 2.0)).unwrap();
        let q = p.model().nominal_angles();
        run(&mut p, &targets(&q, proto::WheelCommand::Brake), 0.5);
        run(
            &mut p,
            &targets(&q, proto::WheelCommand::Velocity { rad_s: 4.0 }),
            4.5,
        );
        let t = p.truth();
        let s = p.sensors();
        (
            proto::encode(&proto::Message::GroundTruth(t)),
            proto::encode(&proto::Message::SensorReadings(s)),
        )
    };
    let (a, b) = (once(), once());
    assert!(
        a.0 == b.0,
        "ground truth differs between two runs with the same seed"
    );
    assert!(
        a.1 == b.1,
        "sensor readings differ between two runs with the same seed"
    );
}

#[test]
fn v8_bad_targets_never_reach_the_physics() {
    let c = Config::default();
    let mut p = Plant::new(&c, &Terrain::flat([4.0, 3.0])).unwrap();
    let m = p.model().clone();
    let q = m.nominal_angles();
    let good = targets(&q, proto::WheelCommand::Brake);
    run(&mut p, &good, 0.3);
    let mut bad = good.clone();
    bad[0].position_rad[1] = f64::NAN;
    bad[1].velocity_rad_s[2] = f64::INFINITY;
    bad[2].wheel = proto::WheelCommand::Velocity { rad_s: f64::NAN };
    bad[3].position_rad[0] = 3.0; // far beyond the abduction limit
    bad[3].position_rad[2] = 2.0; // a rear knee target that needs more than the torque limit
    let steps = (0.5 / p.time_step_s()) as u64;
    for _ in 0..steps {
        p.set_targets(&bad);
        p.step();
        for torque in p.servo_torques().iter().flatten() {
            assert!(torque.is_finite());
        }
        let limits = [
            c.servo.hip_max_torque_nm,
            c.servo.hip_max_torque_nm,
            c.servo.knee_max_torque_nm,
            c.servo.wheel_max_torque_nm,
        ];
        for leg in p.servo_torques() {
            for (t, lim) in leg.iter().zip(limits) {
                assert!(
                    t.abs() <= lim + 1e-9,
                    "servo torque {t} beyond its limit {lim}"
                );
            }
        }
    }
    let counts = p.target_counts();
    assert!(counts.refused >= 3 * steps, "{counts:?}");
    assert!(counts.clamped >= steps, "{counts:?}");
    let truth = p.truth();
    let r = p.sensors();
    let finite = |v: &[f64]| v.iter().all(|x| x.is_finite());
    assert!(finite(&truth.chassis.position_m) && finite(&truth.chassis.orientation_xyzw));
    for l in &r.legs {
        assert!(finite(&l.joint_angles_rad) && l.spring_extension_m.is_finite());
    }
    // Leg 4's abduction went to its limit, not beyond.
    let q4 = r.legs[3].joint_angles_rad[0];
    assert!(
        q4 <= c.leg.abduction_limits_deg[1].to_radians() + 0.02,
        "θ1 of leg4 at {q4} rad"
    );
    // The NaN-targeted joint held its last target.
    let q1 = r.legs[0].joint_angles_rad[1];
    assert!(
        (q1 - q[0][1]).abs() < 0.05,
        "θ2 of leg1 at {q1}, target {}",
        q[0][1]
    );
}

#[test]
fn wheel_centre_starts_where_the_model_puts_the_ankle() {
    let c = Config::default();
    let p = Plant::new(&c, &Terrain::flat([4.0, 3.0])).unwrap();
    let m = p.model();
    let chassis = p.chassis_pose();
    for leg in LegId::ALL {
        let expect: Point3<f64> = m.leg(leg).ankle_in_platform(&m.leg(leg).nominal);
        let got = chassis.inverse() * p.wheel_centre(leg);
        assert!((expect - got).norm() < 1e-5, "{leg}: {expect} vs {got}");
    }
}

#[test]
fn starts_on_a_plateau_and_stands_on_stairs() {
    let c = Config::default();
    // A plateau under the start (the robot can drive off it: a step down), then two stairs.
    let terrain = Terrain {
        ground_size_m: [8.0, 3.0],
        steps: vec![
            hwlv_sim::terrain::StepBox {
                start_x_m: -1.0,
                length_m: 1.4,
                height_m: 0.1,
            },
            hwlv_sim::terrain::StepBox {
                start_x_m: 1.0,
                length_m: 2.0,
                height_m: 0.05,
            },
            hwlv_sim::terrain::StepBox {
                start_x_m: 1.3,
                length_m: 1.7,
                height_m: 0.1,
            },
        ],
    };
    let mut p = Plant::new(&c, &terrain).unwrap();
    let q = p.model().nominal_angles();
    run(&mut p, &targets(&q, proto::WheelCommand::Free), 0.4);
    run(&mut p, &targets(&q, proto::WheelCommand::Brake), 0.6);
    let t = p.truth();
    for leg in LegId::ALL {
        let c = t.legs[leg.index()].contact.as_ref().unwrap();
        assert!(
            (c.point_m[2] - 0.1).abs() < 2e-3,
            "{leg}: contact at z = {}",
            c.point_m[2]
        );
    }
    let sum: f64 = LegId::ALL.iter().map(|l| true_force(&t, *l).z).sum();
    assert!((sum - p.model().total_weight_n()).abs() < 0.01 * p.model().total_weight_n());
}

#[test]
fn standing_abduction_torques_balance_the_true_contact_forces() {
    // Statics of each leg about its θ1 axis (x of {P}): the servo's torque, the moment of the true
    // contact force (normal and friction) at its point and the links' weights sum to zero. The
    // friction across the leg plane (F_y) has a lever of about 0.3 m here, so a sign error in
    // the truth's friction basis shows as more than 1 N·m.
    let (_, mut p) = standing();
    let m = p.model().clone();
    let t = p.truth();
    let r = p.sensors();
    assert!(r.imu.roll_rad.abs() < 0.01 && r.imu.pitch_rad.abs() < 0.01);
    let chassis = Vector3::from(t.chassis.position_m);
    let torques = p.servo_torques();
    let mut lateral = 0.0f64;
    for leg in LegId::ALL {
        let i = leg.index();
        let q = JointAngles::from(r.legs[i].joint_angles_rad);
        let hip = Point3::from(m.leg(leg).hip_in_platform_m);
        let arm = |p: &Point3<f64>| Vector3::x().cross(&(p - hip));
        let contact = t.legs[i].contact.as_ref().unwrap();
        let at = Point3::from(Vector3::from(contact.point_m) - chassis);
        let f = Vector3::from(contact.force_n);
        lateral = lateral.max(f.y.abs());
        let g = Vector3::new(0.0, 0.0, -G);
        let weights = m
            .leg_mass_points(leg, &q)
            .with_masses(&m.leg_masses)
            .iter()
            .map(|(p, kg)| arm(p).dot(&(g * *kg)))
            .sum::<f64>();
        let residual = torques[i][0] + arm(&at).dot(&f) + weights;
        println!(
            "{leg}: F {:.2?} N, residual {residual:+.3} N·m",
            f.as_slice()
        );
        assert!(
            residual.abs() < 0.25,
            "{leg}: servo {:+.3} N·m, contact {:+.3} N·m (F {:.2?}), weights {weights:+.3} N·m: \
             residual {residual:+.3} N·m",
            torques[i][0],
            arm(&at).dot(&f),
            f.as_slice()
        );
    }
    assert!(
        lateral > 1.0,
        "the stance stores some lateral friction: {lateral} N"
    );
}
