//! The robot model against the paper and against itself: FK (eq. 1-3), Jacobian (eq. 4),
//! inverse kinematics, the force sensor (eq. 6) and the stability geometry (eq. 8-9).
#![allow(clippy::unwrap_used)]

use hwlv_model::kinematics::{world_from_platform, IkError, JointAngles};
use hwlv_model::stability::{centre_of_pressure, most_even_along, tripod_shares, SupportPolygon};
use hwlv_model::{Config, LegId, RobotModel, SpringDeflection};
use nalgebra::{Point2, Point3, Vector3};
use proptest::prelude::*;

fn model() -> RobotModel {
    RobotModel::from_config(&Config::default())
}

fn close(a: f64, b: f64, tol: f64) -> bool {
    (a - b).abs() <= tol
}

#[test]
fn zero_angles_point_every_leg_straight_down() {
    let m = model();
    let expected = [
        (0.06, -0.155),
        (0.06, 0.155),
        (-0.06, -0.155),
        (-0.06, 0.155),
    ];
    for (g, (x, y)) in m.legs.iter().zip(expected) {
        let p = g.ankle_in_platform(&JointAngles::zeros());
        assert!(
            close(p.x, x, 1e-12) && close(p.y, y, 1e-12) && close(p.z, -0.32, 1e-12),
            "{:?}: {p}",
            g.leg
        );
    }
}

#[test]
fn nominal_posture_matches_design() {
    let m = model();
    let expected = [
        (0.15576, -0.155),
        (0.15576, 0.155),
        (-0.15576, -0.155),
        (-0.15576, 0.155),
    ];
    for (g, (x, y)) in m.legs.iter().zip(expected) {
        let p = g.ankle_in_platform(&g.nominal);
        assert!(
            close(p.x, x, 1e-5) && close(p.y, y, 1e-12) && close(p.z, -0.27535, 1e-5),
            "{:?}: {p}",
            g.leg
        );
        // The shank is vertical: x4 points straight down.
        let x4 = g.platform_from_ankle_rotation(&g.nominal) * Vector3::x();
        assert!(
            (x4 - Vector3::new(0.0, 0.0, -1.0)).norm() < 1e-12,
            "{:?}: {x4}",
            g.leg
        );
    }
}

#[test]
fn eq1_rotation_erratum_is_applied() {
    // Frame {0}'s x axis points down and its z axis forward: a proper rotation (det +1).
    let r = hwlv_model::kinematics::platform_from_hip0_rotation();
    assert!((r * Vector3::x() - Vector3::new(0.0, 0.0, -1.0)).norm() < 1e-15);
    assert!((r * Vector3::z() - Vector3::x()).norm() < 1e-15);
    assert!((r.matrix().determinant() - 1.0).abs() < 1e-15);
}

#[test]
fn world_ankle_uses_roll_and_pitch() {
    let m = model();
    let g = m.leg(LegId::Leg1);
    let q = g.nominal;
    // Pitching nose-down (positive pitch about y) lowers the front ankle further... or raises
    // it: check against the rotation directly and with a hand-computed value.
    let pitch = 0.1_f64;
    let w = g.ankle_in_world(&q, 0.0, pitch);
    let p = g.ankle_in_platform(&q);
    let expect_x = pitch.cos() * p.x + pitch.sin() * p.z;
    let expect_z = -pitch.sin() * p.x + pitch.cos() * p.z;
    assert!(close(w.x, expect_x, 1e-12) && close(w.z, expect_z, 1e-12) && close(w.y, p.y, 1e-12));
    let roll = 0.2_f64;
    let w = g.ankle_in_world(&q, roll, 0.0);
    assert!(close(w.y, roll.cos() * p.y - roll.sin() * p.z, 1e-12));
}

fn joint_angles_within_limits(leg: LegId) -> impl Strategy<Value = JointAngles> {
    let m = model();
    let g = m.leg(leg).clone();
    let l = g.limits;
    (
        l[0].min_rad..l[0].max_rad,
        l[1].min_rad..l[1].max_rad,
        l[2].min_rad..l[2].max_rad,
    )
        .prop_map(|(a, b, c)| JointAngles::new(a, b, c))
}

fn any_leg() -> impl Strategy<Value = LegId> {
    prop_oneof![
        Just(LegId::Leg1),
        Just(LegId::Leg2),
        Just(LegId::Leg3),
        Just(LegId::Leg4)
    ]
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(2000))]

    /// The closed-form FK equals the chained Table I transforms.
    #[test]
    fn closed_form_fk_equals_dh_chain((leg, q) in any_leg().prop_flat_map(|l| (Just(l), joint_angles_within_limits(l)))) {
        let m = model();
        let g = m.leg(leg);
        let chain = g.frames_in_platform(&q)[3];
        let closed = g.ankle_in_platform(&q);
        prop_assert!((chain.translation.vector - closed.coords).norm() < 1e-12);
        let r_chain = chain.rotation.to_rotation_matrix();
        let r_closed = g.platform_from_ankle_rotation(&q);
        prop_assert!((r_chain.matrix() - r_closed.matrix()).norm() < 1e-12);
    }

    /// Eq. (4): the analytic Jacobian equals central finite differences of FK, in {0}, {P} and {W}.
    #[test]
    fn jacobian_matches_finite_differences(
        (leg, q) in any_leg().prop_flat_map(|l| (Just(l), joint_angles_within_limits(l))),
        roll in -0.4f64..0.4, pitch in -0.4f64..0.4,
    ) {
        let m = model();
        let g = m.leg(leg);
        let h = 1e-6;
        let j = g.jacobian_world(&q, roll, pitch);
        let j0 = g.jacobian_hip0(&q);
        for k in 0..3 {
            let mut qp = q; qp[k] += h;
            let mut qm = q; qm[k] -= h;
            let fd_w = (g.ankle_in_world(&qp, roll, pitch) - g.ankle_in_world(&qm, roll, pitch)) / (2.0 * h);
            let fd_0 = (g.ankle_in_hip0(&qp) - g.ankle_in_hip0(&qm)) / (2.0 * h);
            prop_assert!((j.column(k) - fd_w).norm() < 1e-8, "world column {}: {} vs {}", k, j.column(k), fd_w);
            prop_assert!((j0.column(k) - fd_0).norm() < 1e-8);
        }
    }

    /// IK inverts FK on the leg's knee branch, away from the singularity.
    #[test]
    fn inverse_inverts_forward(
        (leg, q) in any_leg().prop_flat_map(|l| (Just(l), joint_angles_within_limits(l))),
    ) {
        let m = model();
        let g = m.leg(leg);
        prop_assume!(q[2].abs() > 0.05 && q[2].abs() < 2.6);
        let p = g.ankle_in_platform(&q);
        let sol = g.inverse(&p, 0.0).unwrap();
        prop_assert!((g.ankle_in_platform(&sol.angles) - p).norm() < 1e-10);
        prop_assert!((sol.knee_margin_rad - q[2].abs()).abs() < 1e-8);
        // Where the ankle is below the hip in the leg plane (u > 0, the branch IK prefers),
        // the solution is the posture itself; above it, another posture may reach the point too.
        let u = g.l2_m * q[1].cos() + g.l3_m * (q[1] + q[2]).cos();
        if u > 1e-3 {
            prop_assert!((sol.angles - q).norm() < 1e-8, "{} vs {}", sol.angles, q);
        }
    }

    /// Eq. (6) and back: deflections → force in {W} → deflections.
    #[test]
    fn sensor_round_trip(
        (leg, q) in any_leg().prop_flat_map(|l| (Just(l), joint_angles_within_limits(l))),
        ext in -0.02f64..0.02, tors in -0.3f64..0.3, roll in -0.4f64..0.4, pitch in -0.4f64..0.4,
    ) {
        let m = model();
        let g = m.leg(leg);
        let d = SpringDeflection { extension_m: ext, torsion_rad: tors };
        let f = m.sensor.force_in_world(g, &q, roll, pitch, &d);
        let back = m.sensor.deflection_from_world_force(g, &q, roll, pitch, &f);
        prop_assert!((back.extension_m - ext).abs() < 1e-12 && (back.torsion_rad - tors).abs() < 1e-12);
        let f4 = m.sensor.force_in_sensor(&d);
        prop_assert!(f4.z == 0.0);
        prop_assert!((f.norm() - f4.norm()).abs() < 1e-9);
    }
}

#[test]
fn ik_reports_unreachable_targets() {
    let m = model();
    let g = m.leg(LegId::Leg1);
    let far = Point3::new(0.06, -0.155, -0.40);
    match g.inverse(&far, 0.0) {
        Err(IkError::BeyondReach { excess_m, .. }) => {
            assert!(close(excess_m, 0.08, 1e-9), "{excess_m}")
        }
        other => panic!("expected BeyondReach, got {other:?}"),
    }
    // Reachable straight, but not with a 20° knee margin.
    let straight = Point3::new(0.06, -0.155, -0.319);
    assert!(g.inverse(&straight, 0.0).is_ok());
    assert!(matches!(
        g.inverse(&straight, 20f64.to_radians()),
        Err(IkError::BeyondReach { .. })
    ));
    assert!(matches!(
        g.inverse(&Point3::new(f64::NAN, 0.0, 0.0), 0.0),
        Err(IkError::NotFinite { .. })
    ));
    // Above the hip with the leg nearly straight: the thigh would point up, beyond the hip
    // pitch limit (±160°).
    let above = Point3::new(0.06, -0.155, 0.279);
    assert!(
        matches!(
            g.inverse(&above, 0.0),
            Err(IkError::JointLimit { joint: 1 | 2, .. })
        ),
        "{:?}",
        g.inverse(&above, 0.0)
    );
    let e = g.inverse(&far, 0.0).unwrap_err().to_string();
    assert!(e.contains("leg1") && e.contains("beyond"), "{e}");
}

#[test]
fn ik_reports_distance_to_the_knee_singularity() {
    let m = model();
    let g = m.leg(LegId::Leg2);
    let sol = g.inverse(&g.ankle_in_platform(&g.nominal), 0.0).unwrap();
    assert!(close(sol.knee_margin_rad, 50f64.to_radians(), 1e-9));
    assert!(sol.reach_margin_m > 0.0);
}

#[test]
fn reachable_x_range_at_nominal_height_matches_design() {
    let m = model();
    // docs/paper.md §4: front ankle x from about −0.0975 to 0.2175 before the knee straightens.
    let g = m.leg(LegId::Leg1);
    let (lo, hi) = g
        .reachable_x_range(&g.ankle_in_platform(&g.nominal), 0.0)
        .unwrap();
    assert!(
        close(lo, -0.0975, 2e-4) && close(hi, 0.2175, 2e-4),
        "[{lo}, {hi}]"
    );
    let g = m.leg(LegId::Leg4);
    let (lo, hi) = g
        .reachable_x_range(&g.ankle_in_platform(&g.nominal), 0.0)
        .unwrap();
    assert!(
        close(lo, -0.2175, 2e-4) && close(hi, 0.0975, 2e-4),
        "[{lo}, {hi}]"
    );
    // With a 20° knee margin the range shrinks, and its ends keep exactly 20°.
    let g = m.leg(LegId::Leg1);
    let p = g.ankle_in_platform(&g.nominal);
    let (lo, hi) = g.reachable_x_range(&p, 20f64.to_radians()).unwrap();
    assert!(hi < 0.2175 && lo > -0.0975);
    for x in [lo, hi] {
        let s = g.inverse(&Point3::new(x, p.y, p.z), 0.0).unwrap();
        assert!(
            close(s.knee_margin_rad.to_degrees(), 20.0, 1e-4),
            "{}",
            s.knee_margin_rad.to_degrees()
        );
    }
}

#[test]
fn sensor_reads_the_paper_loads() {
    let m = model();
    // Each leg carries 68.6/4 N at nominal: the spring compresses by F/K_sl.
    let g = m.leg(LegId::Leg1);
    let f_world = Vector3::new(0.0, 0.0, 68.6 / 4.0);
    let d = m
        .sensor
        .deflection_from_world_force(g, &g.nominal, 0.0, 0.0, &f_world);
    assert!(close(d.extension_m, -68.6 / 4.0 / 5000.0, 1e-12), "{d:?}");
    assert!(d.torsion_rad.abs() < 1e-12);
    // A step face pushing the wheel back (−x in {W}) reads as negative F_x.
    let d = m.sensor.deflection_from_world_force(
        g,
        &g.nominal,
        0.0,
        0.0,
        &Vector3::new(-5.0, 0.0, 17.0),
    );
    let f = m.sensor.force_in_world(g, &g.nominal, 0.0, 0.0, &d);
    assert!(close(f.x, -5.0, 1e-12) && close(f.z, 17.0, 1e-12));
    // A hanging wheel pulls the sensor tip down: −9.8 N normal.
    let d = m.sensor.deflection_from_world_force(
        g,
        &g.nominal,
        0.0,
        0.0,
        &Vector3::new(0.0, 0.0, -9.8),
    );
    assert!(d.extension_m > 0.0);
}

#[test]
fn paper_nominal_cop_and_mos() {
    // Section V.A: leg1 lifted, W/3 on legs 2, 3, 4 at their nominal contacts.
    let pts = [
        Point2::new(0.15576, 0.155),
        Point2::new(-0.15576, -0.155),
        Point2::new(-0.15576, 0.155),
    ];
    let w = 68.6;
    let cop = centre_of_pressure(&pts, &[w / 3.0; 3]).unwrap();
    assert!(
        close(cop.coords.norm(), 0.07324, 1e-5),
        "D_pr {}",
        cop.coords.norm()
    );
    let poly = SupportPolygon::from_contacts(&pts).unwrap();
    assert!(close(poly.margin_of_stability(&cop), 0.07324, 1e-5));
    // Optimised: leg3 at (0, −0.155).
    let pts = [
        Point2::new(0.15576, 0.155),
        Point2::new(0.0, -0.155),
        Point2::new(-0.15576, 0.155),
    ];
    let cop = centre_of_pressure(&pts, &[1.0; 3]).unwrap();
    let poly = SupportPolygon::from_contacts(&pts).unwrap();
    assert!(
        close(cop.coords.norm(), 0.05166, 1e-5),
        "{}",
        cop.coords.norm()
    );
    assert!(
        close(poly.margin_of_stability(&cop), 0.09278, 1e-5),
        "{}",
        poly.margin_of_stability(&cop)
    );
}

/// The largest deviation of three loads from a third, as a fraction of the third.
fn worst_deviation(shares: &[f64; 3]) -> f64 {
    shares
        .iter()
        .map(|s| (3.0 * s - 1.0).abs())
        .fold(0.0, f64::max)
}

#[test]
fn tripod_shares_invert_the_centre_of_pressure() {
    // The last rear leg's support triangle of a 0.16 m climb (m, in {W}).
    let pts = [
        Point2::new(0.857, -0.197),
        Point2::new(0.595, 0.161),
        Point2::new(0.543, -0.172),
    ];
    let centroid = Point2::from((pts[0].coords + pts[1].coords + pts[2].coords) / 3.0);
    let at_centroid = tripod_shares(&pts, &centroid).unwrap();
    assert!(at_centroid.iter().all(|s| close(*s, 1.0 / 3.0, 1e-12)));
    for (i, p) in pts.iter().enumerate() {
        let s = tripod_shares(&pts, p).unwrap();
        for (j, v) in s.iter().enumerate() {
            assert!(close(*v, if i == j { 1.0 } else { 0.0 }, 1e-12), "{s:?}");
        }
    }
    // Eq. (9) with the shares as forces gives the CoG back; outside, a share is negative.
    let cog = Point2::new(0.66, -0.06);
    let s = tripod_shares(&pts, &cog).unwrap();
    assert!(close(s.iter().sum::<f64>(), 1.0, 1e-12));
    let cop = centre_of_pressure(&pts, &s).unwrap();
    assert!((cop - cog).norm() < 1e-12, "{cop}");
    assert!(tripod_shares(&pts, &Point2::new(0.3, 0.0)).unwrap()[0] < 0.0);
    // Three points on a line carry no weight; a NaN is refused.
    let line = [
        Point2::new(0.0, 0.0),
        Point2::new(1.0, 1.0),
        Point2::new(2.0, 2.0),
    ];
    assert!(tripod_shares(&line, &cog).is_err());
    assert!(tripod_shares(&pts, &Point2::new(f64::NAN, 0.0)).is_err());
    assert!(most_even_along(&pts, &Point2::new(0.6, f64::NAN), 0).is_err());
    assert!(most_even_along(&pts, &cog, 2).is_err());
}

#[test]
fn most_even_along_an_axis_is_the_least_worst_deviation() {
    let pts = [
        Point2::new(0.857, -0.197),
        Point2::new(0.595, 0.161),
        Point2::new(0.543, -0.172),
    ];
    let centroid = Point2::from((pts[0].coords + pts[1].coords + pts[2].coords) / 3.0);
    // With the other coordinate at the centroid's, the centroid's.
    for axis in 0..2 {
        let t = most_even_along(&pts, &Point2::new(0.7, -0.1), axis).unwrap();
        let mut p = Point2::new(0.7, -0.1);
        p[axis] = t;
        let other = 1 - axis;
        if (p[other] - centroid[other]).abs() < 1e-12 {
            assert!(close(t, centroid[axis], 1e-9));
        }
    }
    let at = most_even_along(&pts, &Point2::new(centroid.x, -0.1), 1).unwrap();
    assert!(close(at, centroid.y, 1e-9), "{at}");
    // Held 1 cm off the centroid in y (the hold stopped there by an abduction limit), no x
    // on a fine grid does better than the one chosen, and it beats the centroid's x.
    for off in [-0.01, 0.01] {
        let cog = Point2::new(centroid.x, centroid.y + off);
        let x = most_even_along(&pts, &cog, 0).unwrap();
        let worst_at =
            |x: f64| worst_deviation(&tripod_shares(&pts, &Point2::new(x, cog.y)).unwrap());
        let best = worst_at(x);
        for k in -400..=400 {
            let g = centroid.x + k as f64 * 1e-4;
            assert!(
                best <= worst_at(g) + 1e-12,
                "{off}: x {x} ({best}) against {g} ({})",
                worst_at(g)
            );
        }
        assert!(
            best < worst_at(centroid.x) - 0.002,
            "{off}: {best} against {}",
            worst_at(centroid.x)
        );
    }
}

#[test]
fn mos_is_negative_outside_and_hull_is_convex() {
    let pts = [
        Point2::new(0.0, 0.0),
        Point2::new(1.0, 0.0),
        Point2::new(0.5, 0.2), // inside: dropped by the hull
        Point2::new(1.0, 1.0),
        Point2::new(0.0, 1.0),
    ];
    let poly = SupportPolygon::from_contacts(&pts).unwrap();
    assert_eq!(poly.vertices().len(), 4);
    assert!(close(
        poly.margin_of_stability(&Point2::new(0.5, 0.5)),
        0.5,
        1e-12
    ));
    assert!(close(
        poly.margin_of_stability(&Point2::new(0.5, -0.25)),
        -0.25,
        1e-12
    ));
    assert!(SupportPolygon::from_contacts(&[
        Point2::new(0.0, 0.0),
        Point2::new(1.0, 1.0),
        Point2::new(2.0, 2.0)
    ])
    .is_err());
    assert!(centre_of_pressure(&pts[..2], &[0.0, 0.0]).is_err());
}

#[test]
fn world_from_platform_is_roll_then_pitch() {
    // Eq. (2): R = Rx(α) Ry(β).
    let r = world_from_platform(0.3, -0.2);
    let expected = nalgebra::Rotation3::from_euler_angles(0.3, 0.0, 0.0)
        * nalgebra::Rotation3::from_euler_angles(0.0, -0.2, 0.0);
    assert!((r.matrix() - expected.matrix()).norm() < 1e-14);
}

#[test]
fn abduction_is_the_inverse_kinematics_angle_whatever_the_limits() {
    let m = model();
    for leg in LegId::ALL {
        let g = m.leg(leg);
        // Within the limits: θ1 of the inverse kinematics.
        for (dy, dz) in [(0.0, 0.0), (0.05, 0.02), (-0.04, 0.1), (0.08, 0.15)] {
            let a = g.ankle_in_platform(&g.nominal) + Vector3::new(0.0, dy, dz);
            let Ok(sol) = g.inverse(&a, 0.0) else {
                continue;
            };
            let q = g.abduction_rad(&a).unwrap();
            assert!(
                close(q, sol.angles[0], 1e-9),
                "{leg}: {q} against {}",
                sol.angles[0]
            );
        }
        // Past the limit: the angle the inverse kinematics names in its refusal.
        let side = if leg.is_right() { 1.0 } else { -1.0 };
        let a = g.ankle_in_platform(&g.nominal) + Vector3::new(0.0, side * 0.2, 0.2);
        match g.inverse(&a, 0.0) {
            Err(IkError::JointLimit {
                joint: 1,
                angle_deg,
                ..
            }) => {
                let q = g.abduction_rad(&a).unwrap().to_degrees();
                assert!(close(q, angle_deg, 1e-9), "{leg}: {q} against {angle_deg}");
                assert!(q.abs() > 45.0, "{leg}: {q}");
            }
            other => panic!("{leg}: {other:?}"),
        }
        // On the abduction axis: none.
        let hip = g.hip_in_platform_m;
        assert_eq!(
            g.abduction_rad(&Point3::new(hip.x + 0.1, hip.y, hip.z)),
            None
        );
    }
}
