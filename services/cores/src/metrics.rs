//! What a climb is judged by, measured on ground truth (never seen by a controller): the margin
//! of stability of the whole robot's centre of mass while it stands on three legs, and how
//! evenly the three carry it.
//!
//! The observer is fed every plant tick with the planner's latest phase and lifted leg and the
//! plant's ground truth. A tick counts as a *three-leg stance* when the planner has a leg lifted,
//! that wheel touches nothing and the other three touch the terrain. The load shares are judged
//! only once the chassis stands where the planner put it (climbing, end of step, lowering): the
//! chassis shift itself moves the load from the four-leg shares to the three-leg ones.

use nalgebra::Point2;

use hwlv_model::{LegId, SupportPolygon};
use hwlv_protocol as proto;
use hwlv_protocol::Phase;

/// Ground-truth figures of one climb.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ClimbMetrics {
    /// Least distance of the centre of mass (projected on the ground) inside the support
    /// triangle over all three-leg ticks, m; `None` when the robot never stood on three legs.
    pub min_mos_m: Option<f64>,
    /// Largest relative deviation of a support leg's normal force from an equal third of the
    /// weight, over the three-leg ticks of the climbing phases: max |F_i − W/3| / (W/3).
    pub max_load_imbalance: Option<f64>,
    /// Ticks on three legs.
    pub three_leg_ticks: u64,
    /// Most terrain contacts of a body other than a wheel seen on any tick.
    pub max_terrain_contacts: u32,
    /// Ticks on which a body other than a wheel touched the terrain.
    pub non_wheel_contact_ticks: u64,
    /// Lowest chassis height seen, m (a fall shows here).
    pub min_chassis_z_m: f64,
}

impl Default for ClimbMetrics {
    fn default() -> Self {
        ClimbMetrics {
            min_mos_m: None,
            max_load_imbalance: None,
            three_leg_ticks: 0,
            max_terrain_contacts: 0,
            non_wheel_contact_ticks: 0,
            min_chassis_z_m: f64::INFINITY,
        }
    }
}

/// Feeds [`ClimbMetrics`] tick by tick.
#[derive(Clone, Debug)]
pub struct ClimbObserver {
    weight_n: f64,
    metrics: ClimbMetrics,
}

/// Phases in which the chassis stands at the planned centre of pressure over three legs.
fn loads_settled(phase: Phase) -> bool {
    matches!(phase, Phase::Climbing | Phase::EndOfStep | Phase::Touchdown)
}

impl ClimbObserver {
    /// `weight_n`: the whole robot's weight.
    pub fn new(weight_n: f64) -> ClimbObserver {
        ClimbObserver {
            weight_n,
            metrics: ClimbMetrics::default(),
        }
    }

    /// One plant tick.
    pub fn observe(&mut self, phase: Phase, lifted: Option<LegId>, truth: &proto::GroundTruth) {
        let m = &mut self.metrics;
        m.max_terrain_contacts = m.max_terrain_contacts.max(truth.terrain_contacts);
        if truth.terrain_contacts > 0 {
            m.non_wheel_contact_ticks += 1;
        }
        m.min_chassis_z_m = m.min_chassis_z_m.min(truth.chassis.position_m[2]);
        let Some(free) = lifted else { return };
        if truth.legs[free.index()].contact.is_some() {
            return;
        }
        let support: Vec<(LegId, &proto::Contact)> = LegId::ALL
            .into_iter()
            .filter(|l| *l != free)
            .filter_map(|l| truth.legs[l.index()].contact.as_ref().map(|c| (l, c)))
            .collect();
        if support.len() != 3 {
            return;
        }
        m.three_leg_ticks += 1;
        let points: Vec<Point2<f64>> = support
            .iter()
            .map(|(_, c)| Point2::new(c.point_m[0], c.point_m[1]))
            .collect();
        let com = truth.centre_of_mass_m;
        if let Ok(poly) = SupportPolygon::from_contacts(&points) {
            let mos = poly.margin_of_stability(&Point2::new(com[0], com[1]));
            m.min_mos_m = Some(m.min_mos_m.map_or(mos, |x| x.min(mos)));
        }
        if loads_settled(phase) {
            let share = self.weight_n / 3.0;
            let worst = support
                .iter()
                .map(|(_, c)| (c.force_n[2] - share).abs() / share)
                .fold(0.0, f64::max);
            m.max_load_imbalance = Some(m.max_load_imbalance.map_or(worst, |x| x.max(worst)));
        }
    }

    pub fn metrics(&self) -> ClimbMetrics {
        self.metrics
    }
}
