//! What a climb is judged by, measured on ground truth (never seen by a controller): whether the
//! robot fell, the margin of stability of its true centre of mass over the wheels that carry
//! load, how evenly three wheels carry it, and how far the planner's own estimate of its
//! stability was off.
//!
//! The observer is fed every plant tick with the planner's latest phase and the plant's ground
//! truth. A wheel is *loaded* when its contact carries more than [`LOADED_N`] of normal force.
//! Once the robot has first stood on four loaded wheels, the robot has **fallen** on the first
//! tick its true centre of mass is outside the polygon of the loaded wheels (or fewer than three
//! carry it), or its chassis tilts past the limit.

use nalgebra::{Point2, UnitQuaternion, Vector3};

use crate::planner::guard::StabilityEstimate;
use hwlv_model::{LegId, SupportPolygon};
use hwlv_protocol as proto;
use hwlv_protocol::Phase;

/// Normal force above which a wheel's contact counts as carrying load, N (below a percent of
/// the robot's weight: a wheel grazing the ground or a step face carries nothing).
pub const LOADED_N: f64 = 1.0;

/// How a fall showed first.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum FallKind {
    /// The true centre of mass this far outside the polygon of the loaded wheels, m (> 0).
    Outside { by_m: f64, wheels: usize },
    /// Fewer than three wheels carry the robot.
    TooFewWheels { wheels: usize },
    /// The chassis tilted this far from upright, degrees.
    Tilted { deg: f64 },
}

/// The first tick of a fall.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Fall {
    /// Sim time, s.
    pub t_s: f64,
    pub kind: FallKind,
}

impl std::fmt::Display for Fall {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let t = self.t_s;
        match self.kind {
            FallKind::Outside { by_m, wheels } => write!(
                f,
                "fell at {t:.3} s: the true centre of mass {by_m:.3} m outside the polygon of the {wheels} loaded wheels"
            ),
            FallKind::TooFewWheels { wheels } => {
                write!(f, "fell at {t:.3} s: only {wheels} wheels carry the robot")
            }
            FallKind::Tilted { deg } => {
                write!(f, "fell at {t:.3} s: the chassis tilted {deg:.1}° from upright")
            }
        }
    }
}

/// Ground-truth figures of one climb.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ClimbMetrics {
    /// The first tick of a fall, `None` when the robot never fell.
    pub fall: Option<Fall>,
    /// Least margin of stability of the true centre of mass (projected on the ground) inside
    /// the triangle of the loaded wheels, over every tick on exactly three, m.
    pub min_mos_m: Option<f64>,
    /// The same over every tick on four loaded wheels, once the robot first stood on four, m.
    pub min_mos_four_m: Option<f64>,
    /// Largest relative deviation of a support wheel's normal force from an equal third of the
    /// weight, max |F_i − W/3| / (W/3), over the ticks of the phases that hold the chassis at
    /// the planned centre of pressure (climbing, end of step, touchdown) on which the planner's
    /// free wheel touches nothing and the other three carry the robot.
    pub max_load_imbalance: Option<f64>,
    /// The same over every tick on exactly three loaded wheels, whatever the phase (the shift
    /// onto three legs included).
    pub max_load_deviation_three: Option<f64>,
    /// Ticks on exactly three loaded wheels (once the robot first stood on four, as every
    /// figure on three wheels).
    pub three_leg_ticks: u64,
    /// Most terrain contacts of a body other than a wheel seen on any tick.
    pub max_terrain_contacts: u32,
    /// Ticks on which a body other than a wheel touched the terrain.
    pub non_wheel_contact_ticks: u64,
    /// Lowest chassis height seen, m.
    pub min_chassis_z_m: f64,
    /// Largest tilt of the chassis from upright, degrees.
    pub max_tilt_deg: f64,
    /// Largest distance between the planner's estimate of the centre of gravity (on the
    /// ground plane, relative to the chassis) and the truth, m.
    pub max_cog_error_m: Option<f64>,
    /// Largest amount by which the planner's estimate of the margin of stability exceeded the
    /// true one, over the ticks on which it saw the same wheels loaded as carry load, m (0 or
    /// less: it never overstated it). The stability guard's `planner.mos_estimate_error_m`
    /// must cover it.
    pub max_mos_overestimate_m: Option<f64>,
    /// The least margin the planner itself estimated on three sensed-loaded legs, m.
    pub min_estimated_mos_m: Option<f64>,
}

impl Default for ClimbMetrics {
    fn default() -> Self {
        ClimbMetrics {
            fall: None,
            min_mos_m: None,
            min_mos_four_m: None,
            max_load_imbalance: None,
            max_load_deviation_three: None,
            three_leg_ticks: 0,
            max_terrain_contacts: 0,
            non_wheel_contact_ticks: 0,
            min_chassis_z_m: f64::INFINITY,
            max_tilt_deg: 0.0,
            max_cog_error_m: None,
            max_mos_overestimate_m: None,
            min_estimated_mos_m: None,
        }
    }
}

/// Feeds [`ClimbMetrics`] tick by tick.
#[derive(Clone, Debug)]
pub struct ClimbObserver {
    weight_n: f64,
    max_tilt_deg: f64,
    /// The robot has stood on four loaded wheels (it starts a few mm above the ground).
    stood: bool,
    /// The true margin and loaded wheels of the last tick, for the estimate's comparison.
    last: Option<(Vec<LegId>, Option<f64>)>,
    metrics: ClimbMetrics,
}

/// Phases in which the chassis stands at the planned centre of pressure over three legs.
fn loads_settled(phase: Phase) -> bool {
    matches!(phase, Phase::Climbing | Phase::EndOfStep | Phase::Touchdown)
}

fn min_into(slot: &mut Option<f64>, v: f64) {
    *slot = Some(slot.map_or(v, |x| x.min(v)));
}

fn max_into(slot: &mut Option<f64>, v: f64) {
    *slot = Some(slot.map_or(v, |x| x.max(v)));
}

fn rotation(p: &proto::Pose) -> UnitQuaternion<f64> {
    let [x, y, z, w] = p.orientation_xyzw;
    UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(w, x, y, z))
}

impl ClimbObserver {
    /// `weight_n`: the whole robot's true weight; `max_tilt_deg`: the tilt that is a fall.
    pub fn new(weight_n: f64, max_tilt_deg: f64) -> ClimbObserver {
        ClimbObserver {
            weight_n,
            max_tilt_deg,
            stood: false,
            last: None,
            metrics: ClimbMetrics::default(),
        }
    }

    /// One plant tick, after the step, with the planner's phase and free leg.
    pub fn observe(&mut self, phase: Phase, lifted: Option<LegId>, truth: &proto::GroundTruth) {
        let t_s = truth.header.sim_time_ns as f64 * 1e-9;
        let m = &mut self.metrics;
        m.max_terrain_contacts = m.max_terrain_contacts.max(truth.terrain_contacts);
        if truth.terrain_contacts > 0 {
            m.non_wheel_contact_ticks += 1;
        }
        m.min_chassis_z_m = m.min_chassis_z_m.min(truth.chassis.position_m[2]);
        let up = rotation(&truth.chassis) * Vector3::z();
        let tilt = up.z.clamp(-1.0, 1.0).acos().to_degrees();
        m.max_tilt_deg = m.max_tilt_deg.max(tilt);
        let mut fall = None;
        if tilt > self.max_tilt_deg {
            fall = Some(FallKind::Tilted { deg: tilt });
        }
        let loaded: Vec<(LegId, &proto::Contact)> = LegId::ALL
            .into_iter()
            .filter_map(|l| truth.legs[l.index()].contact.as_ref().map(|c| (l, c)))
            .filter(|(_, c)| c.force_n[2] > LOADED_N)
            .collect();
        self.stood |= loaded.len() == 4;
        let com = Point2::new(truth.centre_of_mass_m[0], truth.centre_of_mass_m[1]);
        let points: Vec<Point2<f64>> = loaded
            .iter()
            .map(|(_, c)| Point2::new(c.point_m[0], c.point_m[1]))
            .collect();
        let mos = SupportPolygon::from_contacts(&points)
            .ok()
            .map(|p| p.margin_of_stability(&com));
        self.last = Some((loaded.iter().map(|(l, _)| *l).collect(), mos));
        if self.stood {
            match (loaded.len(), mos) {
                (n, Some(mos)) if n >= 3 && mos < 0.0 => {
                    fall = fall.or(Some(FallKind::Outside {
                        by_m: -mos,
                        wheels: n,
                    }));
                }
                (n, None) => fall = fall.or(Some(FallKind::TooFewWheels { wheels: n })),
                _ => {}
            }
            if let (4, Some(mos)) = (loaded.len(), mos) {
                min_into(&mut m.min_mos_four_m, mos);
            }
        }
        if m.fall.is_none() {
            m.fall = fall.map(|kind| Fall { t_s, kind });
        }
        if !self.stood || loaded.len() != 3 {
            return;
        }
        m.three_leg_ticks += 1;
        if let Some(mos) = mos {
            min_into(&mut m.min_mos_m, mos);
        }
        let share = self.weight_n / 3.0;
        let worst = loaded
            .iter()
            .map(|(_, c)| (c.force_n[2] - share).abs() / share)
            .fold(0.0, f64::max);
        max_into(&mut m.max_load_deviation_three, worst);
        let free_clear = lifted.is_some_and(|f| {
            truth.legs[f.index()].contact.is_none() && loaded.iter().all(|(l, _)| *l != f)
        });
        if loads_settled(phase) && free_clear {
            max_into(&mut m.max_load_imbalance, worst);
        }
    }

    /// The planner's estimate for the state it planned this tick from, against the truth of
    /// the tick [`ClimbObserver::observe`] saw last.
    /// Not after a fall: the comparison is for the guard's bound while the robot stands.
    pub fn compare_estimate(&mut self, est: &StabilityEstimate, truth: &proto::GroundTruth) {
        if self.metrics.fall.is_some() {
            return;
        }
        if let (3, Some(mos)) = (est.loaded.len(), est.mos_m) {
            min_into(&mut self.metrics.min_estimated_mos_m, mos);
        }
        let q = rotation(&truth.chassis);
        let forward = q * Vector3::x();
        let yaw = forward.y.atan2(forward.x);
        let rel = Vector3::from(truth.centre_of_mass_m) - Vector3::from(truth.chassis.position_m);
        let levelled = nalgebra::Rotation3::from_axis_angle(&Vector3::z_axis(), -yaw) * rel;
        let error = (est.cog_m.coords - levelled.xy()).norm();
        max_into(&mut self.metrics.max_cog_error_m, error);
        if let (Some((loaded, Some(true_mos))), Some(est_mos)) = (&self.last, est.mos_m) {
            if *loaded == est.loaded {
                max_into(&mut self.metrics.max_mos_overestimate_m, est_mos - true_mos);
            }
        }
    }

    pub fn metrics(&self) -> ClimbMetrics {
        self.metrics
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    fn truth(wheels: &[([f64; 2], f64)], com: [f64; 2], tilt_rad: f64) -> proto::GroundTruth {
        let mut legs: [proto::LegTruth; 4] = Default::default();
        for (i, (p, fz)) in wheels.iter().enumerate() {
            legs[i].contact = Some(proto::Contact {
                force_n: [0.0, 0.0, *fz],
                point_m: [p[0], p[1], 0.0],
            });
        }
        let q = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), tilt_rad);
        proto::GroundTruth {
            header: proto::Header::new(proto::RobotId::new("t").unwrap(), 0, 1_000_000),
            chassis: proto::Pose {
                position_m: [0.0, 0.0, 0.3],
                orientation_xyzw: [q.i, q.j, q.k, q.w],
            },
            chassis_linear_velocity_m_s: [0.0; 3],
            chassis_angular_velocity_rad_s: [0.0; 3],
            legs,
            terrain_contacts: 0,
            centre_of_mass_m: [com[0], com[1], 0.25],
        }
    }

    const SQUARE: [([f64; 2], f64); 4] = [
        ([0.15, -0.15], 27.0),
        ([0.15, 0.15], 27.0),
        ([-0.15, -0.15], 27.0),
        ([-0.15, 0.15], 27.0),
    ];

    #[test]
    fn on_four_wheels_the_margin_is_to_the_square_and_nothing_falls() {
        let mut o = ClimbObserver::new(108.0, 20.0);
        o.observe(Phase::Driving, None, &truth(&SQUARE, [0.0, 0.0], 0.0));
        let m = o.metrics();
        assert!((m.min_mos_four_m.unwrap() - 0.15).abs() < 1e-9);
        assert_eq!((m.fall, m.min_mos_m, m.three_leg_ticks), (None, None, 0));
    }

    #[test]
    fn the_centre_of_mass_outside_three_wheels_is_a_fall_and_not_before_standing() {
        let mut o = ClimbObserver::new(108.0, 20.0);
        let three = &SQUARE[..3];
        // Before the robot has stood on four wheels nothing is judged a fall.
        o.observe(Phase::Idle, None, &truth(three, [-0.1, 0.1], 0.0));
        assert_eq!(o.metrics().fall, None);
        o.observe(Phase::Idle, None, &truth(&SQUARE, [0.0, 0.0], 0.0));
        // Legs 1, 2, 3: the diagonal from (0.15, 0.15) to (−0.15, −0.15) bounds it.
        o.observe(Phase::Climbing, None, &truth(three, [-0.05, 0.05], 0.0));
        let m = o.metrics();
        let fall = m.fall.unwrap();
        assert!(
            matches!(fall.kind, FallKind::Outside { wheels: 3, by_m } if (by_m - 0.0707).abs() < 1e-3)
        );
        assert!(fall
            .to_string()
            .contains("outside the polygon of the 3 loaded wheels"));
        assert!(m.min_mos_m.unwrap() < 0.0);
        assert_eq!(m.three_leg_ticks, 1);
    }

    #[test]
    fn two_wheels_or_a_tilt_past_the_limit_is_a_fall() {
        let mut o = ClimbObserver::new(108.0, 20.0);
        o.observe(Phase::Idle, None, &truth(&SQUARE, [0.0, 0.0], 0.0));
        o.observe(Phase::Idle, None, &truth(&SQUARE[..2], [0.0, 0.0], 0.0));
        assert_eq!(
            o.metrics().fall.unwrap().kind,
            FallKind::TooFewWheels { wheels: 2 }
        );
        let mut o = ClimbObserver::new(108.0, 20.0);
        o.observe(Phase::Idle, None, &truth(&SQUARE, [0.0, 0.0], 0.3));
        let m = o.metrics();
        assert_eq!(m.fall, None, "17.2° is inside the limit");
        assert!((m.max_tilt_deg - 0.3f64.to_degrees()).abs() < 1e-6);
        o.observe(Phase::Idle, None, &truth(&SQUARE, [0.0, 0.0], 0.4));
        assert!(matches!(
            o.metrics().fall.unwrap().kind,
            FallKind::Tilted { .. }
        ));
    }

    #[test]
    fn loads_are_judged_against_a_third_on_every_three_wheel_tick_and_settled_ones_apart() {
        let mut o = ClimbObserver::new(90.0, 20.0);
        o.observe(Phase::Idle, None, &truth(&SQUARE, [0.0, 0.0], 0.0));
        let uneven = [SQUARE[0].0, SQUARE[1].0, SQUARE[2].0];
        let w = |f: [f64; 3]| -> Vec<([f64; 2], f64)> { uneven.iter().copied().zip(f).collect() };
        o.observe(
            Phase::ShiftingChassis,
            Some(LegId::Leg4),
            &truth(&w([45.0, 30.0, 15.0]), [0.1, 0.0], 0.0),
        );
        o.observe(
            Phase::Climbing,
            Some(LegId::Leg4),
            &truth(&w([33.0, 30.0, 27.0]), [0.1, 0.0], 0.0),
        );
        // Touching something with the free wheel, the tick is not a settled three-leg stance.
        let mut touching = truth(&w([40.0, 30.0, 20.0]), [0.1, 0.0], 0.0);
        touching.legs[3].contact = Some(proto::Contact {
            force_n: [-3.0, 0.0, 0.5],
            point_m: [0.2, 0.15, 0.05],
        });
        o.observe(Phase::Climbing, Some(LegId::Leg4), &touching);
        let m = o.metrics();
        assert!((m.max_load_deviation_three.unwrap() - 0.5).abs() < 1e-9);
        assert!((m.max_load_imbalance.unwrap() - 0.1).abs() < 1e-9);
    }

    #[test]
    fn the_estimate_is_compared_in_the_chassis_levelled_frame() {
        let mut o = ClimbObserver::new(108.0, 20.0);
        let t = truth(&SQUARE, [0.01, 0.0], 0.0);
        o.observe(Phase::Idle, None, &t);
        let est = StabilityEstimate {
            cog_m: Point2::new(0.0, 0.0),
            loaded: LegId::ALL.to_vec(),
            mos_m: Some(0.16),
        };
        o.compare_estimate(&est, &t);
        let m = o.metrics();
        assert!((m.max_cog_error_m.unwrap() - 0.01).abs() < 1e-9);
        // The true margin is 0.14 m (the CoM 1 cm towards the front pair).
        assert!((m.max_mos_overestimate_m.unwrap() - 0.02).abs() < 1e-9);
    }
}
