//! The stability guard's view of the robot: the planner's own estimate of the whole robot's
//! centre of gravity against the support polygon of the legs that sense load, from what the
//! robot measures (the ankles by forward kinematics at the encoders' angles, the contact flags
//! of the spring sensors, IMU roll and pitch). No ground truth enters.
//!
//! The margin the guard demands is `planner.min_mos_m` plus `planner.mos_estimate_error_m`, the
//! bound on how far this estimate may overstate the true margin (measured in the envelope by
//! [`crate::metrics::ClimbMetrics::max_mos_overestimate_m`]).

use nalgebra::{Point2, Point3, Vector3};

use hwlv_model::kinematics::{world_from_platform, JointAngles};
use hwlv_model::{LegId, RobotModel, SupportPolygon};
use hwlv_protocol as proto;

/// Where the planner believes the CoG stands over its support, in {W} axes levelled by the IMU,
/// origin at the chassis centre (the frame of [`proto::LegSensing::ankle_world_m`]).
#[derive(Clone, Debug, PartialEq)]
pub struct StabilityEstimate {
    /// The whole robot's centre of gravity projected on the ground plane, m.
    pub cog_m: Point2<f64>,
    /// The legs that carry load as far as the robot can tell, in [`LegId`] order: the spring's
    /// contact flag, or for a leg that is not the free one, the whole contact-force estimate's
    /// vertical component above `detection.contact_force_n` (in a pose that turns the spring
    /// near horizontal, the 2-DoF sensor sees little of the vertical load, the abduction torque
    /// the rest of it).
    pub loaded: Vec<LegId>,
    /// The least distance of the CoG inside the polygon of the loaded ankles, m (negative
    /// outside); `None` with fewer than three loaded legs, or three on one line.
    pub mos_m: Option<f64>,
}

/// The joint angles of every leg from its measured ankle (inverse kinematics of what forward
/// kinematics made of the encoders; the nominal posture where it has no solution).
pub fn measured_angles(model: &RobotModel, s: &proto::SensingState) -> [JointAngles; 4] {
    std::array::from_fn(|i| {
        let a = Point3::from(s.legs[i].ankle_platform_m);
        model.legs[i]
            .inverse_or_nearest(&a, 0.0)
            .map_or(model.legs[i].nominal, |q| q.angles)
    })
}

/// The ground-plane point of a leg's ankle in the guard's frame.
pub fn ankle_ground(s: &proto::SensingState, leg: LegId) -> Point2<f64> {
    let a = s.legs[leg.index()].ankle_world_m;
    Point2::new(a[0], a[1])
}

/// The margin of `cog` inside the polygon of `legs`' ankles, `None` when they span no polygon.
pub fn margin_over(s: &proto::SensingState, legs: &[LegId], cog: &Point2<f64>) -> Option<f64> {
    let points: Vec<Point2<f64>> = legs.iter().map(|l| ankle_ground(s, *l)).collect();
    SupportPolygon::from_contacts(&points)
        .ok()
        .map(|p| p.margin_of_stability(cog))
}

/// The stability guard's verdict on one state: why the robot must stop, when the estimated
/// margin over the sensed-loaded legs is below `floor_m` (or they span no polygon).
pub fn check(est: &StabilityEstimate, floor_m: f64) -> Option<String> {
    let legs: Vec<String> = est.loaded.iter().map(|l| l.to_string()).collect();
    match est.mos_m {
        Some(m) if m >= floor_m => None,
        Some(m) => Some(format!(
            "the CoG estimate is {m:.3} m inside the support of {} (below \
             planner.mos_estimate_error_m = {floor_m} m: the true margin may be gone)",
            legs.join(", ")
        )),
        None => Some(format!(
            "only {} sense load ({}): no support polygon",
            est.loaded.len(),
            if legs.is_empty() {
                "none".into()
            } else {
                legs.join(", ")
            }
        )),
    }
}

/// The estimate of one sensing state; `free` is the leg the planner has lifted, if any, and
/// `contact_n` the load above which a leg carries (`detection.contact_force_n`).
pub fn estimate(
    model: &RobotModel,
    s: &proto::SensingState,
    free: Option<LegId>,
    contact_n: f64,
) -> StabilityEstimate {
    let cog_m = model.centre_of_gravity_ground(&measured_angles(model, s), s.roll_rad, s.pitch_rad);
    let loaded: Vec<LegId> = LegId::ALL
        .into_iter()
        .filter(|l| {
            let leg = &s.legs[l.index()];
            let whole = leg.contact_force_world_n.is_some_and(|f| f[2] > contact_n);
            leg.contact || (whole && free != Some(*l))
        })
        .collect();
    let mos_m = margin_over(s, &loaded, &cog_m);
    StabilityEstimate {
        cog_m,
        loaded,
        mos_m,
    }
}

/// The guard before a chassis move on locked wheels starts: the move takes every ankle in {P}
/// by −`d_platform_m` (the wheels stay on the ground, a leg in the air moves with the chassis).
/// From `ankles_m`, where the move will find them in {P}, each of the `support` legs must end in
/// reach and inside its joint limits (a leg at its end stop no longer follows, and its spring no
/// longer reads its load), and the CoG estimate there (the model at those angles, levelled by
/// the IMU's `roll_rad` and `pitch_rad`) must stand `floor_m` inside their polygon. `None` when
/// the move may start, else why it may not.
pub fn check_move(
    model: &RobotModel,
    roll_rad: f64,
    pitch_rad: f64,
    ankles_m: &[Point3<f64>; 4],
    support: &[LegId],
    d_platform_m: &Vector3<f64>,
    floor_m: f64,
) -> Option<String> {
    let moved: [Point3<f64>; 4] = std::array::from_fn(|i| ankles_m[i] - d_platform_m);
    for l in support {
        if let Err(e) = model.leg(*l).inverse(&moved[l.index()], 0.0) {
            return Some(format!("the move would leave {e}"));
        }
    }
    let angles: [JointAngles; 4] = std::array::from_fn(|i| {
        model.legs[i]
            .inverse_or_nearest(&moved[i], 0.0)
            .map_or(model.legs[i].nominal, |q| q.angles)
    });
    let cog = model.centre_of_gravity_ground(&angles, roll_rad, pitch_rad);
    let level = world_from_platform(roll_rad, pitch_rad);
    let points: Vec<Point2<f64>> = support
        .iter()
        .map(|l| {
            let w = level * moved[l.index()];
            Point2::new(w.x, w.y)
        })
        .collect();
    let names: Vec<String> = support.iter().map(|l| l.to_string()).collect();
    match SupportPolygon::from_contacts(&points).map(|p| p.margin_of_stability(&cog)) {
        Ok(m) if m >= floor_m => None,
        Ok(m) => Some(format!(
            "the move would leave the CoG estimate {m:.3} m inside the support of {} \
             (below {floor_m:.3} m)",
            names.join(", ")
        )),
        Err(_) => Some(format!("{} span no support polygon", names.join(", "))),
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use crate::testing::standing;
    use hwlv_model::Config;

    #[test]
    fn a_standing_robot_is_stable_by_about_half_its_track() {
        let model = RobotModel::from_config(&Config::default());
        let e = estimate(&model, &standing(&model), None, 3.0);
        assert_eq!(e.loaded, LegId::ALL.to_vec());
        assert!(e.cog_m.coords.norm() < 0.005, "{e:?}");
        // The nominal ankles stand 0.155 m to each side and 0.156 m ahead and behind.
        assert!((e.mos_m.unwrap() - 0.155).abs() < 0.002, "{e:?}");
    }

    #[test]
    fn on_two_diagonal_legs_there_is_no_polygon_and_on_three_the_margin_is_small() {
        let model = RobotModel::from_config(&Config::default());
        let mut s = standing(&model);
        s.legs[LegId::Leg1.index()].contact = false;
        let three = estimate(&model, &s, None, 3.0).mos_m.unwrap();
        // The CoG at the centre lies on the diagonal of legs 2 and 3.
        assert!(three.abs() < 0.005, "{three}");
        s.legs[LegId::Leg4.index()].contact = false;
        assert_eq!(estimate(&model, &s, None, 3.0).mos_m, None);
    }

    #[test]
    fn the_guard_stops_a_stance_that_would_tip_and_passes_one_that_stands() {
        let model = RobotModel::from_config(&Config::default());
        let mut s = standing(&model);
        assert_eq!(check(&estimate(&model, &s, None, 3.0), 0.015), None);
        // Leg 1 (front right) lifted with the chassis not shifted: the CoG sits on the diagonal
        // of legs 2 and 3, no margin left.
        s.legs[LegId::Leg1.index()].contact = false;
        let why = check(&estimate(&model, &s, Some(LegId::Leg1), 3.0), 0.015).unwrap();
        assert!(
            why.contains("inside the support of leg2, leg3, leg4"),
            "{why}"
        );
        // The chassis shifted 5 cm back and 5 cm left over the three: the leg may go.
        for l in &mut s.legs {
            l.ankle_world_m[0] += 0.05;
            l.ankle_world_m[1] -= 0.05;
        }
        assert_eq!(
            check(&estimate(&model, &s, Some(LegId::Leg1), 3.0), 0.015),
            None
        );
        // A support leg that lost its load as well leaves no polygon.
        s.legs[LegId::Leg4.index()].contact = false;
        let why = check(&estimate(&model, &s, Some(LegId::Leg1), 3.0), 0.015).unwrap();
        assert!(why.contains("only 2 sense load"), "{why}");
    }

    #[test]
    fn a_chassis_move_that_would_tip_or_overstretch_a_leg_is_refused_before_it_starts() {
        let model = RobotModel::from_config(&Config::default());
        let s = standing(&model);
        let ankles = LegId::ALL.map(|l| Point3::from(s.legs[l.index()].ankle_platform_m));
        let support = [LegId::Leg2, LegId::Leg3, LegId::Leg4];
        let check = |d: Vector3<f64>| check_move(&model, 0.0, 0.0, &ankles, &support, &d, 0.015);
        // Leg 1 lifted where it stands: the CoG stays on the diagonal of legs 2 and 3.
        let why = check(Vector3::zeros()).unwrap();
        assert!(
            why.contains("inside the support of leg2, leg3, leg4"),
            "{why}"
        );
        // The chassis 5 cm back and 5 cm left, over the three: the move may start.
        assert_eq!(check(Vector3::new(-0.05, 0.05, 0.0)), None);
        // 0.25 m to the left: the legs cannot follow.
        let why = check(Vector3::new(-0.05, 0.25, 0.0)).unwrap();
        assert!(why.starts_with("the move would"), "{why}");
        assert!(!why.contains("CoG"), "{why}");
    }

    #[test]
    fn the_free_leg_counts_by_its_spring_alone_and_a_support_leg_by_its_whole_force_too() {
        let model = RobotModel::from_config(&Config::default());
        let mut s = standing(&model);
        for l in [LegId::Leg1, LegId::Leg4] {
            let leg = &mut s.legs[l.index()];
            leg.contact = false;
            leg.contact_force_world_n = Some([0.0, 0.0, 10.0]);
        }
        let e = estimate(&model, &s, Some(LegId::Leg1), 3.0);
        assert_eq!(e.loaded, vec![LegId::Leg2, LegId::Leg3, LegId::Leg4]);
    }

    #[test]
    fn a_pitched_chassis_moves_the_cog_towards_the_low_side() {
        let model = RobotModel::from_config(&Config::default());
        let mut s = standing(&model);
        // Nose down (eq. 2's pitch, positive about y): the CoG, below the hips, moves back.
        s.pitch_rad = 0.2;
        let level = estimate(&model, &standing(&model), None, 3.0).cog_m;
        let pitched = estimate(&model, &s, None, 3.0).cog_m;
        assert!((pitched.x - level.x).abs() > 0.005, "{level} {pitched}");
    }
}
