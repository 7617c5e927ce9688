//! What a run returns: the planner's phases as published, each service's inbox counts, what the
//! fault layer did, the plant's outages of the loop's services, the ground-truth metrics.

use hwlv_protocol as proto;

use crate::faults::FaultCount;
use hwlv_cores::inbox::InboxCounts;
use hwlv_cores::metrics::ClimbMetrics;

#[derive(Clone, Debug, PartialEq)]
pub struct PhaseRecord {
    pub t_s: f64,
    pub leg: Option<hwlv_model::LegId>,
    pub phase: proto::Phase,
    pub event: String,
}

/// What a service's task counted by its end.
#[derive(Clone, Debug, Default)]
pub struct ServiceCounts {
    /// What its [`Inbox`] refused and dropped.
    pub inbox: InboxCounts,
    /// Leg control: states answered with the commands of the state before, theirs lost
    /// ([`CommandPairing::held`]).
    pub held_commands: u64,
    /// Leg control: states answered by holding the posture, the planner's commands stale
    /// ([`CommandPairing::stale_holds`]).
    pub stale_holds: u64,
}

impl From<InboxCounts> for ServiceCounts {
    fn from(inbox: InboxCounts) -> ServiceCounts {
        ServiceCounts {
            inbox,
            ..Default::default()
        }
    }
}

/// The most control-latency samples a run keeps: ten minutes at 1 kHz (4.8 MB).
pub const MAX_LATENCY_SAMPLES: usize = 600_000;

/// How a run ended.
#[derive(Clone, Debug)]
pub struct RunReport {
    pub ticks: u64,
    pub sim_time_s: f64,
    pub wall_time_s: f64,
    /// Ticks on which the plant reused its last targets (lockstep over zenoh only).
    pub missed_ticks: u64,
    /// Barriers the lockstep plant sent round the loop because an answer was overdue.
    pub barriers: u64,
    /// The longest a lockstep tick waited for its joint targets, wall time, s (a link cut or a
    /// stalled service shows here: sim time stands still meanwhile).
    pub longest_wait_s: f64,
    /// Phase changes and events, as the planner published them.
    pub phases: Vec<PhaseRecord>,
    pub final_phase: proto::Phase,
    pub legs_climbed: u8,
    /// Ground-truth figures (for the report; no controller sees them).
    pub metrics: ClimbMetrics,
    /// Stopped from outside (SIGINT or SIGTERM) before its end.
    pub interrupted: bool,
    /// What each service's [`Inbox`] refused (not a frame of this version, another robot, a
    /// NaN field, the wrong message on a key) and dropped (duplicates, stale), by service name.
    pub inputs: std::collections::BTreeMap<&'static str, InboxCounts>,
    /// What the fault layer did to each stream it touched (in-process runs with `--faults`).
    pub faults: Vec<(proto::Stream, FaultCount)>,
    /// Services of the loop whose liveliness token the plant saw withdrawn, in order.
    pub outages: Vec<Outage>,
    /// Leg control's answers without their own commands (in-process runs): with the commands
    /// held from the state before, and holding the posture once they were stale.
    pub held_commands: u64,
    pub stale_holds: u64,
    /// Realtime: for each joint-target message the plant took, the wall time from publishing
    /// the reading it answers to receiving it, s (the loop plant → sensing → leg control →
    /// plant, with the services' compute); the first [`MAX_LATENCY_SAMPLES`] of the run.
    pub control_latency_s: Vec<f64>,
}

/// A service of the loop gone (its liveliness token withdrawn: the process died or its links
/// were cut), as the plant saw it, in sim time.
#[derive(Clone, Debug, PartialEq)]
pub struct Outage {
    pub service: proto::Service,
    /// When the plant saw the token withdrawn, s.
    pub lost_s: f64,
    /// When it saw the token again, s (`None`: not by the end of the run).
    pub back_s: Option<f64>,
    /// How long after `lost_s` the drives first held the robot, s: on their watchdog, or on
    /// joint targets that brake every wheel and move no joint (leg control holding).
    pub held_after_s: Option<f64>,
}

/// Whether joint targets hold the robot still: every wheel braked, no joint rate.
pub fn targets_hold(t: &[proto::LegJointTarget; 4]) -> bool {
    t.iter().all(|l| {
        l.wheel == proto::WheelCommand::Brake && l.velocity_rad_s.iter().all(|v| *v == 0.0)
    })
}

impl RunReport {
    pub(crate) fn new() -> RunReport {
        RunReport {
            ticks: 0,
            sim_time_s: 0.0,
            wall_time_s: 0.0,
            missed_ticks: 0,
            barriers: 0,
            longest_wait_s: 0.0,
            held_commands: 0,
            stale_holds: 0,
            control_latency_s: Vec::new(),
            phases: Vec::new(),
            final_phase: proto::Phase::Idle,
            legs_climbed: 0,
            metrics: ClimbMetrics::default(),
            interrupted: false,
            inputs: Default::default(),
            faults: Vec::new(),
            outages: Vec::new(),
        }
    }

    /// Adds what one service refused and dropped.
    pub fn add_inputs(&mut self, service: &'static str, c: &InboxCounts) {
        self.inputs.entry(service).or_default().merge(c);
    }

    /// A service's counts at its end.
    pub fn add_service(&mut self, service: &'static str, c: &ServiceCounts) {
        self.add_inputs(service, &c.inbox);
        self.held_commands += c.held_commands;
        self.stale_holds += c.stale_holds;
    }

    /// The planner's status of one tick: phase, events, and the ground truth it stood on.
    pub(crate) fn record(&mut self, st: &proto::PlannerStatus) {
        self.final_phase = st.phase;
        self.legs_climbed = st.legs_climbed;
        if let Some(e) = &st.event {
            self.phases.push(PhaseRecord {
                t_s: st.header.sim_time_ns as f64 * 1e-9,
                leg: st.lifted_leg,
                phase: st.phase,
                event: e.clone(),
            });
        }
    }

    /// Why the run did not succeed (a fall on ground truth, the last failure, or where it
    /// stopped), `None` on success: every leg climbed, or on flat ground (`expect_step` false)
    /// the distance driven, with no fall and a true margin of stability above 0 at every tick.
    pub fn failure(&self, expect_step: bool) -> Option<String> {
        let no_step = self
            .phases
            .iter()
            .any(|p| p.event.contains("without finding a step"));
        // A fall, or a true margin that ever reached zero, is never a success, whatever the
        // planner said.
        if let Some(fall) = self.metrics.fall {
            return Some(fall.to_string());
        }
        let m = &self.metrics;
        let least = [m.min_mos_m, m.min_mos_four_m]
            .into_iter()
            .flatten()
            .reduce(f64::min);
        if let Some(mos) = least.filter(|mos| *mos <= 0.0) {
            return Some(format!(
                "the true margin of stability reached {mos:.4} m (the centre of mass on the edge of the support)"
            ));
        }
        let success = self.final_phase == proto::Phase::Done
            && (self.legs_climbed == 4 || (!expect_step && no_step));
        if success {
            return None;
        }
        if self.interrupted {
            return Some(format!(
                "interrupted (SIGINT or SIGTERM) after {:.1} s in phase {} with {} legs climbed",
                self.sim_time_s, self.final_phase, self.legs_climbed
            ));
        }
        Some(
            self.phases
                .iter()
                .rev()
                .find(|p| p.phase == proto::Phase::Failed)
                .map(|p| p.event.clone())
                .unwrap_or_else(|| {
                    format!(
                        "stopped in phase {} after {:.1} s with {} legs climbed",
                        self.final_phase, self.sim_time_s, self.legs_climbed
                    )
                }),
        )
    }
}
