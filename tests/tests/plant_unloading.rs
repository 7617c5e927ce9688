//! Step 2, validation 6: the planner's support plan executed on the plant by scripted joint
//! targets. Relocate the support leg by rolling, shift the chassis so the whole robot's CoG is
//! over the target CoP, lift the free leg clear: its sensor reads minus its hanging parts' weight
//! and the other three carry the rest, in nearly equal shares.
#![allow(clippy::unwrap_used)]

use hwlv_cores::planner::plan_support;
use hwlv_model::kinematics::JointAngles;
use hwlv_model::{BoundsMode, Config, LegId, RobotModel, SpringDeflection};
use hwlv_protocol as proto;
use hwlv_sim::{Plant, Terrain};
use nalgebra::{Point3, Vector3};

fn ik_targets(
    m: &RobotModel,
    ankles: &[Point3<f64>; 4],
    wheels: &[proto::WheelCommand; 4],
) -> [proto::LegJointTarget; 4] {
    std::array::from_fn(|i| {
        // A target out of reach is approached as far as the leg goes (the free leg during the
        // shift); every support target in this script is reachable.
        let q = m.legs[i]
            .inverse_or_nearest(&ankles[i], 0.0)
            .unwrap()
            .angles;
        proto::LegJointTarget {
            position_rad: [q[0], q[1], q[2]],
            velocity_rad_s: [0.0; 3],
            wheel: wheels[i].clone(),
        }
    })
}

fn sensed_z(m: &RobotModel, r: &proto::SensorReadings, leg: LegId) -> f64 {
    let l = &r.legs[leg.index()];
    let d = SpringDeflection {
        extension_m: l.spring_extension_m,
        torsion_rad: l.spring_torsion_rad,
    };
    m.sensor
        .force_in_world(
            m.leg(leg),
            &JointAngles::from(l.joint_angles_rad),
            r.imu.roll_rad,
            r.imu.pitch_rad,
            &d,
        )
        .z
}

/// Moves the ankle targets from `from` to `to` over `seconds` (smoothstep), the wheels as given
/// (a wheel whose ankle moves along x rolls at the matching rate, eq. 7 with F along z).
fn move_ankles(
    p: &mut Plant,
    m: &RobotModel,
    from: &[Point3<f64>; 4],
    to: &[Point3<f64>; 4],
    rolling: &[bool; 4],
    seconds: f64,
) {
    let dt = p.time_step_s();
    let n = (seconds / dt) as usize;
    for k in 0..n {
        let s = |t: f64| t * t * (3.0 - 2.0 * t);
        let (a, b) = (s(k as f64 / n as f64), s((k + 1) as f64 / n as f64));
        let ankles: [Point3<f64>; 4] = std::array::from_fn(|i| from[i] + (to[i] - from[i]) * b);
        let wheels: [proto::WheelCommand; 4] = std::array::from_fn(|i| {
            if rolling[i] {
                let vx = (to[i].x - from[i].x) * (b - a) / dt;
                proto::WheelCommand::Velocity {
                    rad_s: vx / m.wheel_radius_m,
                }
            } else {
                proto::WheelCommand::Brake
            }
        });
        p.set_targets(&ik_targets(m, &ankles, &wheels));
        p.step();
    }
}

#[test]
fn v6_lifted_leg_reads_its_hanging_weight_and_three_legs_carry_the_rest() {
    let c = Config::default();
    let m = RobotModel::from_config(&c);
    let mut p = Plant::new(&c, &Terrain::flat([4.0, 3.0])).unwrap();
    let nominal = m.nominal_ankles();
    let none = [false; 4];
    // Settle with free wheels, then brake.
    let free = std::array::from_fn(|_| proto::WheelCommand::Free);
    for _ in 0..(0.4 / p.time_step_s()) as usize {
        p.set_targets(&ik_targets(&m, &nominal, &free));
        p.step();
    }
    move_ankles(&mut p, &m, &nominal, &nominal, &none, 0.6);

    let lift = LegId::Leg1;
    let plan = plan_support(&c, &m, lift, BoundsMode::Paper, &m.nominal_angles()).unwrap();
    // 1. Relocate the support leg(s) the optimiser moved, by rolling, the others braked.
    let mut relocated = nominal;
    let mut rolling = [false; 4];
    for leg in LegId::ALL {
        let dx = plan.optimised.dx_m[leg.index()];
        if dx.abs() > 1e-6 {
            relocated[leg.index()].x += dx;
            rolling[leg.index()] = true;
        }
    }
    move_ankles(&mut p, &m, &nominal, &relocated, &rolling, 3.0);
    // 2. Shift the chassis by the leg-mass-aware shift: every support ankle moves by −shift in
    //    {P}. The free leg rises 3 cm meanwhile: once leg3 is relocated the CoG is already inside
    //    the support triangle, and the free leg could not follow its contact the whole way.
    let s = Vector3::new(plan.shift.shift_m.x, plan.shift.shift_m.y, 0.0);
    let mut shifted: [Point3<f64>; 4] = std::array::from_fn(|i| relocated[i] - s);
    shifted[lift.index()] = relocated[lift.index()] + Vector3::new(0.0, 0.0, 0.03);
    move_ankles(&mut p, &m, &relocated, &shifted, &none, 3.0);
    // 3. Hold.
    move_ankles(&mut p, &m, &shifted, &shifted, &none, 1.5);

    let r = p.sensors();
    let t = p.truth();
    let g = c.environment.gravity_m_s2;
    assert!(
        t.legs[lift.index()].contact.is_none(),
        "the lifted wheel is clear of the ground"
    );
    // Below the linear spring hang the wheel and the sensor's slider.
    let hanging = m.hanging_weight_n();
    let free_reading = sensed_z(&m, &r, lift);
    assert!(
        (free_reading + m.leg_masses.wheel_kg * g).abs() < 0.5,
        "{lift} reads {free_reading} N, wheel weight {} N",
        m.leg_masses.wheel_kg * g
    );
    assert!(
        (free_reading + hanging).abs() < 0.1,
        "{lift} reads {free_reading} N, hanging parts {hanging} N"
    );

    let support: Vec<LegId> = LegId::ALL.into_iter().filter(|l| *l != lift).collect();
    let weight = m.total_weight_n();
    let true_loads: Vec<f64> = support
        .iter()
        .map(|l| t.legs[l.index()].contact.as_ref().unwrap().force_n[2])
        .collect();
    let total: f64 = true_loads.iter().sum();
    assert!(
        (total - weight).abs() < 0.01 * weight,
        "three legs carry {total} N of {weight} N"
    );
    // With the whole robot's CoG over the centroid, the shares are nearly equal (the paper's
    // Fig. 11 was not, because it ignored leg mass).
    for (l, f) in support.iter().zip(&true_loads) {
        assert!(
            (f / (weight / 3.0) - 1.0).abs() < 0.10,
            "{l}: {f} N vs equal share {} N",
            weight / 3.0
        );
    }
    // Each support sensor feels its share minus its hanging parts; after the lateral shift the
    // legs splay, part of the force leaves the sensor's plane (4F_z is not measured), so the
    // sensed normal is a lower bound.
    for (l, f) in support.iter().zip(&true_loads) {
        let s = sensed_z(&m, &r, *l);
        assert!(
            s > 0.0 && s <= f - hanging + 0.5,
            "{l}: sensed {s} N, true {f} N"
        );
    }
    assert_eq!(t.terrain_contacts, 0);
}
