//! The gait planner core: the step-climbing sequence of section V, one leg at a time.
//!
//! Drive at constant wheel speed until a leg senses the step (F_x below −5 N, held) → brake →
//! optimise the support (section V.A) → relocate the support legs by rolling → lift the free leg
//! clear and confirm it is unloaded (it reads minus its hanging weight) → shift the chassis so the
//! whole robot's CoG is over the target CoP → climb with eq. (11), pressing the face at
//! f_x,desired while rising → end of step when the force can no longer be held → over the edge →
//! lower until touchdown → chassis and relocated legs back → drive on to the next leg.
//!
//! Departure from the paper's order, on purpose: the free leg is lifted *before* the chassis
//! shift. With the leg masses counted the shift is about 0.08 m, farther than the free leg can
//! follow its ground contact; once the support legs are relocated the CoG is already well inside
//! the support triangle (checked against `planner.min_mos_m` and a margin for the estimate's
//! error before lifting).
//!
//! The planner sees only the sensing state (forces, ankles from the encoders, contact flags, IMU
//! roll and pitch); it never reads the terrain or ground truth, and is never told the step height.

use nalgebra::{Point2, Point3, Vector2, Vector3};

use hwlv_model::kinematics::{world_from_platform, JointAngles};
use hwlv_model::stability::most_even_along;
use hwlv_model::{Config, LegId, RobotModel, SupportPolygon};
use hwlv_protocol as proto;
use hwlv_protocol::Phase;

use super::guard;
use super::support::{plan_support_feasible, plan_support_with, SupportPlan};

/// The relaxation test "the free leg still presses the face": its sensed F_x below `−f`.
fn free_leg_pressed(free: Option<LegId>) -> impl Fn(&proto::SensingState, f64) -> bool {
    move |s, f| free.is_some_and(|l| s.legs[l.index()].force_world_n[0] < -f)
}

/// How far, per metre of the chassis' motion, a move ([`GaitPlanner::trim_keeps_legs`]) may
/// turn a support leg's abduction deeper into its margin, rad/m: the moves its abduction
/// barely follows stay free. A leg folded on a 0.16 m step (ankle 9 cm below the hip, 14 cm
/// out) turns by about 5 rad/m for a move across its plane, and by 0.14 rad/m for one along x
/// of {W} with the chassis pitched by 2° (its depth changes by the pitch's sine).
const ABDUCTION_CREEP_RAD_PER_M: f64 = 0.3;

/// One phase change, for the run's log.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct PhaseEvent {
    /// Sim time, s (not the planner's clock, which stands still in a safe hold).
    pub t_s: f64,
    pub leg: Option<LegId>,
    pub phase: Phase,
    pub note: String,
}

/// The gait planner core. Its state, less the configuration and the event log, serialises
/// ([`GaitPlanner::snapshot`], [`GaitPlanner::restore`]) so that a restarted planner resumes.
#[derive(Clone, Debug, serde::Serialize, serde::Deserialize)]
pub struct GaitPlanner {
    #[serde(skip, default = "Config::default")]
    config: Config,
    #[serde(skip, default = "default_model")]
    model: RobotModel,
    #[serde(skip, default = "default_robot")]
    robot: proto::RobotId,
    #[serde(skip)]
    hanging_n: f64,
    phase: Phase,
    /// Sub-stage inside a phase.
    stage: u8,
    phase_t0: f64,
    now: f64,
    /// When the current motion is expected to have settled.
    until: f64,
    lifted: Option<LegId>,
    climbed: [bool; 4],
    plan: Option<SupportPlan>,
    /// Tip targets in {P} held by legs that are not moving.
    targets: [Option<Point3<f64>>; 4],
    /// Relocation of each support leg along x, to undo.
    relocated_dx: [f64; 4],
    /// Ankle x in {P} of each wheel that pressed the face when the robot stopped.
    face_x: [Option<f64>; 4],
    /// The strongest F_x each of them sensed then, N.
    face_fx: [f64; 4],
    /// When the wheels began to coast, and when the free leg stopped pressing the face.
    relax_t0: Option<f64>,
    relaxed_at: Option<f64>,
    /// The lowest ankle z of a lowering leg so far (+∞ before the first), and when it got there.
    #[serde(with = "infinite_as_none")]
    lowest: (f64, f64),
    /// Chassis moves on four wheels before the lift (when the CoG was not yet inside the
    /// three-leg support by the margin): how many, the last one, their sum, and when the
    /// current one ends.
    pre_shifts: u32,
    /// Since when (planner time) fewer than three legs have sensed load, for the guard.
    #[serde(default)]
    unsupported_since: Option<f64>,
    pre_shift_step: Vector3<f64>,
    pre_shift_total: Vector3<f64>,
    pre_shift_until: Option<f64>,
    /// The free leg's ankle y in {P} at the end of the chassis shift: where it lands.
    land_y: f64,
    /// The chassis shift that re-centres the stance after a climb, in {W}.
    recentre_shift: Vector3<f64>,
    /// How far the support legs moved the chassis up (or down) for the free leg to reach over
    /// the edge, m.
    edge_move_m: f64,
    /// The chassis move up (or down) on four legs before the support plan, when the plan failed
    /// at the height the chassis stood at, m; made at most once per lifted leg.
    plan_move_m: Option<f64>,
    /// When the chassis lowering for a touchdown out of reach ends.
    lowering_until: Option<f64>,
    /// How far the free leg's ankle stood ahead of the support legs' mean, in x of {W} axes,
    /// the last time it pressed the face while climbing, m: the support wheels stay where they
    /// are, so this places the face on the ground whatever the chassis does after (the CoG
    /// hold moves it, and a pitch turns {P}).
    #[serde(default)]
    press_ahead_m: f64,
    /// For each leg on the step, how far its wheel centre was past the edge at touchdown (from
    /// where the wheel pressed the face), and the wheel's encoder travel then, m: the wheel has
    /// since rolled on by its travel less that (a braked wheel does not move over the tread).
    tread_m: [Option<(f64, f64)>; 4],
    pressed: bool,
    released_s: f64,
    /// Low-pass filtered F_x of the free leg, N.
    fx_filtered: f64,
    /// The free leg's ankle z in {P} while it still stood on the ground.
    ground_z: f64,
    /// Then, its ankle z above the support legs' mean, in {W} axes (levelled by the IMU), m:
    /// the support wheels stay where they are on the ground, so its rise over them at the
    /// touchdown is the step's height, whatever the chassis did meanwhile (rose, lowered,
    /// pitched).
    #[serde(default)]
    ground_rel_z: f64,
    step_heights_m: Vec<f64>,
    /// The step height each climbed leg measured at its touchdown.
    heights: [f64; 4],
    /// The log (already published with the status): not part of a snapshot.
    #[serde(skip)]
    events: Vec<PhaseEvent>,
    pending_event: Option<String>,
    failure: Option<String>,
    done_drive_until: Option<f64>,
    /// Distance driven since the last leg climbed (or the start), by dead reckoning, m.
    driven_m: f64,
    /// The mean wheel travel when this drive began, m.
    drive_start_travel_m: Option<f64>,
    /// A safe hold on the drives' watchdog: the phase it suspended and the sim time it began.
    suspended: Option<(Phase, f64)>,
    /// Sim time spent in safe holds, s: the planner's clock (`now`) stands still in them, so
    /// every motion and wait resumes where it stopped.
    paused_s: f64,
    last_sim_s: f64,
    /// The last state's sim time, ns: each step's [`dt_s`](Self::dt_s) is measured from it.
    #[serde(default)]
    last_sim_ns: u64,
    /// This step's time since the last state, s, from the states' sim times (as leg control
    /// steps); one tick after a restart or a gap in the inputs, where time unseen is not planned.
    #[serde(skip)]
    dt_s: f64,
    /// Whether it has stepped on any state (the first state's sim time is no gap).
    #[serde(default)]
    stepped: bool,
    /// Whether the trim, the CoG hold or the relief moved on the last step.
    #[serde(default)]
    trim_moving: bool,
    /// How far the CoG hold has moved the chassis on these three legs, m in (x, y) of {W};
    /// undone with the chassis shift.
    #[serde(default)]
    cog_hold_m: Vector2<f64>,
    /// Each support leg's sideways contact force less the mean of the three, low-pass
    /// filtered, N (the sideways relief, [`GaitPlanner::trim_loads`]).
    #[serde(default)]
    relief_force_n: [f64; 4],
    /// How far the relief has moved each support leg's tip sideways on these three legs, m.
    #[serde(default)]
    relief_m: [f64; 4],
    /// Services the planner depends on that are gone (their liveliness tokens withdrawn), as
    /// its shell last told it ([`GaitPlanner::set_lost`]).
    #[serde(skip)]
    lost: Vec<proto::Service>,
    /// Restored from a snapshot and not stepped since: the sim time since the snapshot does
    /// not count on the planner's clock.
    #[serde(skip)]
    restored: bool,
}

/// What identifies the planner's current motion ([`GaitPlanner::motion_key`]).
#[derive(Clone, Debug, PartialEq)]
pub struct MotionKey {
    phase: Phase,
    stage: u8,
    lifted: Option<LegId>,
    climbed: [bool; 4],
    targets: [Option<Point3<f64>>; 4],
    suspended: Option<Phase>,
}

/// The weight of a new sample in a first-order low-pass filter of time constant `tau_s` sampled
/// every `dt_s` (1: no filter).
fn low_pass_alpha(dt_s: f64, tau_s: f64) -> f64 {
    if tau_s > 0.0 {
        (dt_s / tau_s).min(1.0)
    } else {
        1.0
    }
}

fn default_model() -> RobotModel {
    RobotModel::from_config(&Config::default())
}

fn default_robot() -> proto::RobotId {
    proto::RobotId::new("restored").unwrap_or_else(|_| unreachable!("a valid id"))
}

/// Serde of `(f64, f64)` whose first is +∞ until set (JSON has no infinity): +∞ as `null`.
mod infinite_as_none {
    use serde::{Deserialize, Deserializer, Serialize, Serializer};

    pub fn serialize<S: Serializer>(v: &(f64, f64), s: S) -> Result<S::Ok, S::Error> {
        (v.0.is_finite().then_some(v.0), v.1).serialize(s)
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<(f64, f64), D::Error> {
        let (a, b) = <(Option<f64>, f64)>::deserialize(d)?;
        Ok((a.unwrap_or(f64::INFINITY), b))
    }
}

/// Why a saved planner state could not be restored.
#[derive(Debug, thiserror::Error)]
pub enum RestoreError {
    #[error("not a saved planner state: {0}")]
    Format(#[from] serde_json::Error),
    #[error("the configuration's robot id: {0}")]
    Robot(#[from] proto::RobotIdError),
}

impl GaitPlanner {
    pub fn new(config: &Config) -> Result<GaitPlanner, proto::RobotIdError> {
        let model = RobotModel::from_config(config);
        let hanging_n = model.hanging_weight_n();
        Ok(GaitPlanner {
            config: config.clone(),
            model,
            robot: proto::RobotId::new(config.robot.id.clone())?,
            hanging_n,
            phase: Phase::Idle,
            stage: 0,
            phase_t0: 0.0,
            now: 0.0,
            until: 0.0,
            lifted: None,
            climbed: [false; 4],
            plan: None,
            targets: [None; 4],
            relocated_dx: [0.0; 4],
            face_x: [None; 4],
            face_fx: [0.0; 4],
            relax_t0: None,
            relaxed_at: None,
            lowest: (f64::INFINITY, 0.0),
            lowering_until: None,
            recentre_shift: Vector3::zeros(),
            edge_move_m: 0.0,
            plan_move_m: None,
            land_y: 0.0,
            pre_shifts: 0,
            unsupported_since: None,
            pre_shift_step: Vector3::zeros(),
            pre_shift_total: Vector3::zeros(),
            pre_shift_until: None,
            press_ahead_m: 0.0,
            tread_m: [None; 4],
            pressed: false,
            released_s: 0.0,
            fx_filtered: 0.0,
            ground_z: 0.0,
            ground_rel_z: 0.0,
            step_heights_m: Vec::new(),
            heights: [0.0; 4],
            events: Vec::new(),
            pending_event: None,
            failure: None,
            done_drive_until: None,
            driven_m: 0.0,
            drive_start_travel_m: None,
            suspended: None,
            paused_s: 0.0,
            last_sim_s: 0.0,
            last_sim_ns: 0,
            dt_s: 0.0,
            stepped: false,
            trim_moving: false,
            cog_hold_m: Vector2::zeros(),
            relief_force_n: [0.0; 4],
            relief_m: [0.0; 4],
            lost: Vec::new(),
            restored: false,
        })
    }

    /// The planner's state as JSON (all but the configuration and the event log), to save and
    /// [`GaitPlanner::restore`] after a restart.
    pub fn snapshot(&self) -> String {
        serde_json::to_string(self).unwrap_or_else(|e| unreachable!("plain data: {e}"))
    }

    /// A planner resumed from a [`GaitPlanner::snapshot`] under `config`. The sim time that
    /// passes until its first state does not count on its clock: every wait and motion goes on
    /// where it stopped, as after a safe hold.
    pub fn restore(config: &Config, snapshot: &str) -> Result<GaitPlanner, RestoreError> {
        let mut p: GaitPlanner = serde_json::from_str(snapshot)?;
        let fresh = GaitPlanner::new(config)?;
        p.config = fresh.config;
        p.model = fresh.model;
        p.robot = fresh.robot;
        p.hanging_n = fresh.hanging_n;
        p.restored = true;
        Ok(p)
    }

    /// The sim time of the last state it planned on, s.
    pub fn last_sim_s(&self) -> f64 {
        self.last_sim_s
    }

    /// What changes when the planner begins a new motion (phase, stage, lifted leg, legs
    /// climbed, the targets held): a snapshot is saved whenever this changes, before the
    /// commands of the new motion go out.
    pub fn motion_key(&self) -> MotionKey {
        MotionKey {
            phase: self.phase,
            stage: self.stage,
            lifted: self.lifted,
            climbed: self.climbed,
            targets: self.targets,
            suspended: self.suspended.map(|(p, _)| p),
        }
    }

    pub fn phase(&self) -> Phase {
        self.phase
    }

    pub fn events(&self) -> &[PhaseEvent] {
        &self.events
    }

    pub fn legs_climbed(&self) -> usize {
        self.climbed.iter().filter(|c| **c).count()
    }

    /// Why the climb failed, if it did.
    pub fn failure(&self) -> Option<&str> {
        self.failure.as_deref()
    }

    /// Step heights the robot measured with its own legs at each touchdown.
    pub fn measured_step_heights_m(&self) -> &[f64] {
        &self.step_heights_m
    }

    /// For each leg on the step, how far its wheel centre is past the edge by the planner's
    /// reckoning (touchdown, then the wheel encoder), m.
    pub fn tread_estimates_m(&self, s: &proto::SensingState) -> [Option<f64>; 4] {
        std::array::from_fn(|i| {
            self.tread_m[i].map(|(t, travel)| t + s.legs[i].wheel_travel_m - travel)
        })
    }

    /// `true` once the sequence has ended (done or failed).
    pub fn finished(&self) -> bool {
        matches!(self.phase, Phase::Done | Phase::Failed)
    }

    fn enter(&mut self, phase: Phase, note: impl Into<String>) {
        let note = note.into();
        if phase == Phase::StepDetected {
            self.plan_move_m = None;
        }
        self.phase = phase;
        self.stage = 0;
        self.relax_t0 = None;
        self.relaxed_at = None;
        self.lowering_until = None;
        self.phase_t0 = self.now;
        self.events.push(PhaseEvent {
            t_s: self.last_sim_s,
            leg: self.lifted,
            phase,
            note: note.clone(),
        });
        self.push_event(if note.is_empty() {
            phase.to_string()
        } else {
            format!("{phase}: {note}")
        });
    }

    /// Queues an event for the next status; several in one tick travel together.
    fn push_event(&mut self, text: String) {
        self.pending_event = Some(match self.pending_event.take() {
            Some(earlier) => format!("{earlier} | {text}"),
            None => text,
        });
    }

    fn fail(&mut self, why: String) {
        self.failure = Some(why.clone());
        self.enter(Phase::Failed, why);
    }

    /// Joint angles of all legs from the measured ankles (IK), for the support plan.
    fn angles(&self, s: &proto::SensingState) -> [JointAngles; 4] {
        self.angles_at(&LegId::ALL.map(|l| Self::ankle(s, l)))
    }

    /// Joint angles of all legs with the ankles at `ankles` in {P} (IK, or the nearest reach).
    fn angles_at(&self, ankles: &[Point3<f64>; 4]) -> [JointAngles; 4] {
        std::array::from_fn(|i| {
            self.model.legs[i]
                .inverse_or_nearest(&ankles[i], 0.0)
                .map_or(self.model.legs[i].nominal, |q| q.angles)
        })
    }

    /// Whether the support plan for lifting `leg` succeeds with the ankles at `ankles` in {P}.
    fn plan_succeeds(
        &self,
        leg: LegId,
        ankles: &[Point3<f64>; 4],
        limits: &[(f64, f64); 4],
    ) -> bool {
        plan_support_feasible(
            &self.config,
            &self.model,
            leg,
            self.config.planner.bounds,
            &self.angles_at(ankles),
            limits,
        )
    }

    /// The leg's load: its sensed F_z in {W} plus what the sensor reads of the weight hanging
    /// below the spring at the leg's pose (an abducted leg senses less of it), N. Zero in the
    /// air.
    fn load_n(&self, s: &proto::SensingState, leg: LegId) -> f64 {
        let q = self
            .model
            .leg(leg)
            .inverse_or_nearest(&Self::ankle(s, leg), 0.0);
        let hanging = q.map_or(self.hanging_n, |q| {
            self.model
                .hanging_reading_n(leg, &q.angles, s.roll_rad, s.pitch_rad)
        });
        s.legs[leg.index()].force_world_n[2] + hanging
    }

    fn ankle(s: &proto::SensingState, leg: LegId) -> Point3<f64> {
        Point3::from(s.legs[leg.index()].ankle_platform_m)
    }

    fn tip_to(target: Point3<f64>, speed: f64) -> proto::LegCommand {
        proto::LegCommand::TipPosition {
            target_platform_m: target.coords.into(),
            max_speed_m_s: speed,
        }
    }

    /// The free leg at its target (if any), every other leg braked where leg control holds it.
    fn hold_all(&self) -> [proto::LegCommand; 4] {
        std::array::from_fn(|i| match self.targets[i] {
            Some(t) => Self::tip_to(t, self.config.gait.free_leg_speed_m_s),
            None => proto::LegCommand::Brake,
        })
    }

    fn motion_time(&self, distance_m: f64, speed: f64) -> f64 {
        distance_m / speed.max(1e-6) + self.config.gait.settle_s
    }

    /// One planning step on the latest sensing state.
    pub fn step(&mut self, s: &proto::SensingState) -> (proto::LegCommands, proto::PlannerStatus) {
        let sim_s = s.header.sim_time_ns as f64 * 1e-9;
        // In a hold, and since the last state when one begins (no states may have come while
        // the drives went on hold: readings or states lost), the planner's clock stands still.
        let restored = std::mem::take(&mut self.restored);
        let gap = sim_s - self.last_sim_s;
        // Inputs that stopped coming (sensing's link or process stalled, readings lost): the
        // gap is a hold, as the drives held meanwhile; nothing is planned for time unseen.
        let was_stepped = std::mem::replace(&mut self.stepped, true);
        let stale = was_stepped && gap > self.config.planner.input_stale_s;
        let tick = self.config.sim.time_step_s;
        let since_ns = s.header.sim_time_ns.saturating_sub(self.last_sim_ns);
        self.dt_s = if restored || stale || !was_stepped {
            tick
        } else {
            since_ns as f64 / 1e9
        };
        self.last_sim_ns = self.last_sim_ns.max(s.header.sim_time_ns);
        let holding = self.suspended.is_some() || self.hold_begins(s);
        if holding {
            self.paused_s += gap.max(0.0);
        } else if restored || stale {
            // The time it was down or blind, less the tick it would have stepped anyway.
            self.paused_s += (gap - tick).max(0.0);
        }
        let saved_at = self.last_sim_s;
        self.last_sim_s = sim_s;
        self.now = sim_s - self.paused_s;
        if restored {
            self.note_event(format!(
                "restarted: {} resumed from the state saved at {saved_at:.3} s",
                self.phase
            ));
        } else if stale && !holding && !matches!(self.phase, Phase::Failed | Phase::Done) {
            self.note_event(format!(
                "no sensing state for {gap:.3} s (planner.input_stale_s = {} s): {} held \
                 through the gap and resumed where it stopped",
                self.config.planner.input_stale_s, self.phase
            ));
        }
        self.watch_drives(s, sim_s);
        let limit = self.config.planner.max_tilt_deg;
        let (roll, pitch) = (s.roll_rad.to_degrees(), s.pitch_rad.to_degrees());
        if self.phase != Phase::Failed && roll.abs().max(pitch.abs()) > limit {
            self.fail(format!(
                "the chassis tipped: roll {roll:+.2}°, pitch {pitch:+.2}° (IMU) beyond planner.max_tilt_deg = {limit}° in phase {}",
                self.phase
            ));
        }
        self.guard(s);
        let cmds = self.commands(s);
        self.finish_step(s, cmds)
    }

    /// The stability guard, every tick of the phases that move legs or the chassis on locked
    /// wheels: where the estimated margin over the sensed-loaded legs falls below
    /// `planner.mos_estimate_error_m` the motion stops and the climb ends safe, a leg that has
    /// lost its load lowered until it carries again ([`GaitPlanner::failed_hold`]). Driving and
    /// stopping are left to the wheels: a wheel rolling onto the step or against its face
    /// carries little for a moment, and the response there is the brake that follows.
    fn guard(&mut self, s: &proto::SensingState) {
        if matches!(
            self.phase,
            Phase::Idle
                | Phase::Driving
                | Phase::StepDetected
                | Phase::Failed
                | Phase::Done
                | Phase::SafeHold
        ) {
            return;
        }
        let est = guard::estimate(
            &self.model,
            s,
            self.lifted,
            self.config.detection.contact_force_n,
        );
        // Fewer than three legs sensing load must last as long as a detection does
        // (detection.hold_s): a lightly loaded leg's spring reads below the contact threshold
        // for a moment in some poses. A margin too small stops the motion at once.
        self.unsupported_since = match (est.mos_m, self.unsupported_since) {
            (None, None) => Some(self.now),
            (None, since) => since,
            (Some(_), _) => None,
        };
        let persists = self
            .unsupported_since
            .is_some_and(|t| self.now - t >= self.config.detection.hold_s);
        if est.mos_m.is_none() && !persists {
            return;
        }
        let Some(why) = guard::check(&est, self.config.planner.mos_estimate_error_m) else {
            return;
        };
        let phase = self.phase;
        // The leg to set down: the free leg, or a support leg that lost its load.
        if self.lifted.is_none_or(|l| s.legs[l.index()].contact) {
            if let Some(l) = LegId::ALL.into_iter().find(|l| !s.legs[l.index()].contact) {
                self.lifted = Some(l);
            }
        }
        self.until = self.now;
        self.fail(format!("stability guard in phase {phase}: {why}"));
    }

    /// The services the planner depends on (sensing, leg control) that are gone, as their
    /// liveliness tokens say: while any is, the planner stands in a safe hold.
    pub fn set_lost(&mut self, lost: Vec<proto::Service>) {
        self.lost = lost;
    }

    /// Why the robot must hold now, if it must: a service gone, or the drives on their
    /// watchdog (joint targets stopped arriving).
    fn hold_cause(&self, s: &proto::SensingState) -> Option<String> {
        if !self.lost.is_empty() {
            let names: Vec<&str> = self.lost.iter().map(|s| s.as_str()).collect();
            return Some(format!(
                "{} gone (liveliness token withdrawn)",
                names.join(" and ")
            ));
        }
        s.drives_holding.then(|| {
            format!(
                "the drives hold on their watchdog (no joint targets for servo.watchdog_s = {} s)",
                self.config.servo.watchdog_s
            )
        })
    }

    /// Enters a safe hold when a service it depends on is gone or the drives hold on their
    /// watchdog: the phase is suspended, every leg holds and every wheel brakes, and the
    /// planner's clock stands still; when the cause has passed it resumes the phase where it
    /// stopped, as if no time had passed.
    fn watch_drives(&mut self, s: &proto::SensingState, sim_s: f64) {
        if self.phase != Phase::SafeHold {
            // Failed during the hold: nothing to resume.
            self.suspended = None;
        }
        match (self.hold_cause(s), self.suspended) {
            (Some(cause), None) if self.hold_begins(s) => {
                let note = format!(
                    "{cause}: {} suspended, every leg held, wheels braked",
                    self.phase
                );
                self.suspended = Some((self.phase, sim_s));
                self.phase = Phase::SafeHold;
                self.note_event(note);
            }
            (None, Some((phase, since))) => {
                self.suspended = None;
                self.phase = phase;
                self.note_event(format!(
                    "joint targets arrive again and every service is up: {phase} resumed after \
                     {:.3} s of safe hold",
                    sim_s - since
                ));
            }
            _ => {}
        }
    }

    /// Whether this state begins a safe hold: a cause, and no hold or end is on.
    fn hold_begins(&self, s: &proto::SensingState) -> bool {
        self.hold_cause(s).is_some()
            && self.suspended.is_none()
            && !matches!(self.phase, Phase::Failed | Phase::Done)
    }

    /// An event of the current phase that does not change its state (a safe hold and its end).
    fn note_event(&mut self, note: String) {
        self.events.push(PhaseEvent {
            t_s: self.last_sim_s,
            leg: self.lifted,
            phase: self.phase,
            note: note.clone(),
        });
        self.push_event(format!("{}: {note}", self.phase));
    }

    fn finish_step(
        &mut self,
        s: &proto::SensingState,
        cmds: [proto::LegCommand; 4],
    ) -> (proto::LegCommands, proto::PlannerStatus) {
        // The state's sequence number (the readings'): a restarted planner goes on where the
        // last one stopped.
        let header = proto::Header::new(self.robot.clone(), s.header.seq, s.header.sim_time_ns);
        let status = self.status(s, header.clone());
        (
            proto::LegCommands {
                header,
                legs: cmds,
                source_seq: s.header.seq,
            },
            status,
        )
    }

    fn commands(&mut self, s: &proto::SensingState) -> [proto::LegCommand; 4] {
        let cmds = self.phase_commands(s);
        self.trim_loads(s, cmds)
    }

    /// On three legs, once the chassis stands where the plan put it (the shift made, climbing,
    /// over the edge, lowering), the support legs that hold level their loads, in two ways.
    ///
    /// The CoG hold: they move the chassis over their locked wheels so that the whole robot's
    /// centre of gravity stays over the centroid of the support triangle, where each carries a
    /// third (eq. 9), as the free leg's travel carries it forward ([`GaitPlanner::cog_hold`]).
    ///
    /// The sideways relief: each support leg's tip moves sideways over its locked wheel in the
    /// direction of the sideways force on it less the mean of the three (at
    /// `gait.relief_gain_m_per_n_s`). Three position-held legs on friction squeeze their feet
    /// against each other (the internal force the contacts can carry), and at different
    /// heights (a leg on the step) those forces make a roll couple that moves the loads off
    /// the centre of gravity; eased, the feet carry the weight alone.
    fn trim_loads(
        &mut self,
        s: &proto::SensingState,
        cmds: [proto::LegCommand; 4],
    ) -> [proto::LegCommand; 4] {
        self.trim_moving = false;
        let Some(free) = self.lifted else {
            return cmds;
        };
        let placed = match self.phase {
            Phase::Climbing | Phase::EndOfStep | Phase::Touchdown => true,
            // The shift made: the free leg moves to its plane, the loads settle.
            Phase::ShiftingChassis => self.stage == 3,
            _ => false,
        };
        if !placed || s.legs[free.index()].contact {
            return cmds;
        }
        let support: Vec<LegId> = LegId::ALL.into_iter().filter(|l| *l != free).collect();
        let holding = support.iter().all(|l| {
            s.legs[l.index()].contact
                && matches!(
                    cmds[l.index()],
                    proto::LegCommand::Brake | proto::LegCommand::Hold
                )
        });
        if !holding {
            return cmds;
        }
        let forces: Vec<Option<[f64; 3]>> = support
            .iter()
            .map(|l| s.legs[l.index()].contact_force_world_n)
            .collect();
        let relief = self.sideways_relief(s, &support, &forces);
        let hold = self.cog_hold(s, &support);
        self.relieve(cmds, &support, &hold, &relief)
    }

    /// The CoG hold of [`GaitPlanner::trim_loads`]: the chassis velocity over the locked
    /// wheels, m/s in (x, y) of {W}, that keeps the whole robot's centre of gravity over the
    /// centroid of the support triangle while the free leg moves (eq. 9 with equal loads: with
    /// no horizontal forces at the contacts, three legs carry a third each exactly when the
    /// CoG is there). The CoG is the planner's model at the angles the encoders read (by the
    /// ankles' forward kinematics), levelled by the IMU; no force enters. Per axis: against the
    /// offset, outside the deadband, within the speed and the total, and only where every
    /// support leg keeps its reach and abduction margin. Where that stops it along one axis,
    /// along the other it aims where the largest deviation from equal loads is least
    /// ([`most_even_along`]).
    fn cog_hold(&mut self, s: &proto::SensingState, support: &[LegId]) -> Vector2<f64> {
        let g = &self.config.gait;
        let mut v = Vector2::zeros();
        if g.cog_hold_gain_per_s == 0.0 {
            return v;
        }
        let cog = self
            .model
            .centre_of_gravity_ground(&self.angles(s), s.roll_rad, s.pitch_rad);
        let feet: Vec<Point2<f64>> = support
            .iter()
            .map(|l| {
                let a = s.legs[l.index()].ankle_world_m;
                Point2::new(a[0], a[1])
            })
            .collect();
        let centroid = feet.iter().map(|p| p.coords).sum::<Vector2<f64>>() / feet.len() as f64;
        let mut target = centroid;
        // Where the legs stop the hold along one axis (a support leg at its abduction margin,
        // or links near the edge), the CoG goes where along the other the largest deviation
        // from equal loads is least, rather than to the centroid's coordinate.
        let e = cog.xy().coords - centroid;
        let blocked = |axis: usize| {
            let mut dir = Vector2::zeros();
            dir[axis] = -e[axis];
            e[axis].abs() > g.cog_hold_deadband_m && !self.trim_keeps_legs(s, support, &dir)
        };
        let (bx, by) = (blocked(0), blocked(1));
        if bx != by {
            let free = usize::from(bx);
            if let Ok(tripod) = <[Point2<f64>; 3]>::try_from(feet.as_slice()) {
                if let Ok(t) = most_even_along(&tripod, &cog.xy(), free) {
                    target[free] = t;
                }
            }
        }
        let dt = self.dt_s;
        for axis in 0..2 {
            let e = cog[axis] - target[axis];
            if e.abs() <= g.cog_hold_deadband_m {
                continue;
            }
            let want =
                (-g.cog_hold_gain_per_s * e).clamp(-g.cog_hold_speed_m_s, g.cog_hold_speed_m_s);
            let next =
                (self.cog_hold_m[axis] + want * dt).clamp(-g.cog_hold_max_m, g.cog_hold_max_m);
            let mut dir = Vector2::zeros();
            dir[axis] = next - self.cog_hold_m[axis];
            if dir[axis] != 0.0 && self.trim_keeps_legs(s, support, &dir) {
                v[axis] = dir[axis] / dt;
                self.cog_hold_m[axis] = next;
            }
        }
        v
    }

    /// The support legs' commands of [`GaitPlanner::trim_loads`]: each moves the chassis by
    /// the CoG hold's `v` over its locked wheel and its tip sideways by its `relief`; `cmds`
    /// as they are when neither moves.
    fn relieve(
        &mut self,
        mut cmds: [proto::LegCommand; 4],
        support: &[LegId],
        v: &Vector2<f64>,
        relief: &[f64; 4],
    ) -> [proto::LegCommand; 4] {
        if *v == Vector2::zeros() && relief.iter().all(|r| *r == 0.0) {
            return cmds;
        }
        let dt = self.dt_s;
        self.trim_moving = true;
        // The free leg keeps its place over the ground (where it is to land): in {P} its target
        // moves against the chassis.
        if let Some(free) = self.lifted {
            if let Some(t) = self.targets[free.index()].as_mut() {
                t.x -= v.x * dt;
                t.y -= v.y * dt;
            }
            self.land_y -= v.y * dt;
        }
        for l in support {
            let i = l.index();
            self.relief_m[i] += relief[i] * dt;
            // The chassis moves by v over the wheel; the tip, by −v (and the relief).
            cmds[i] = proto::LegCommand::ChassisVelocity {
                velocity_world_m_s: [v.x, v.y - relief[i], 0.0],
            };
        }
        cmds
    }

    /// The sideways relief of [`GaitPlanner::trim_loads`]: each support leg's tip velocity
    /// along y of {W}, m/s (0 for the free leg), from the whole contact forces `forces` (of
    /// `support`, in order): along the force less the mean of the three, outside the deadband,
    /// within the speed and the total, and only where the leg keeps its abduction margin. A
    /// leg at its abduction end stop has no estimate: the three sideways forces sum to zero
    /// (the chassis stands still), so its force is the others' opposite, and it stays where it
    /// is; with two unknown, nothing moves.
    fn sideways_relief(
        &mut self,
        s: &proto::SensingState,
        support: &[LegId],
        forces: &[Option<[f64; 3]>],
    ) -> [f64; 4] {
        let g = &self.config.gait;
        let mut relief = [0.0; 4];
        if g.relief_gain_m_per_n_s == 0.0 {
            return relief;
        }
        let dt = self.dt_s;
        let alpha = low_pass_alpha(dt, g.relief_filter_s);
        let known: Vec<f64> = forces.iter().flatten().map(|f| f[1]).collect();
        let (fy, mean): (Vec<f64>, f64) = match forces.len() - known.len() {
            0 => (
                known.clone(),
                known.iter().sum::<f64>() / known.len() as f64,
            ),
            1 => {
                let rest = -known.iter().sum::<f64>();
                (
                    forces.iter().map(|f| f.map_or(rest, |f| f[1])).collect(),
                    0.0,
                )
            }
            _ => return relief,
        };
        for ((l, f), fy) in support.iter().zip(forces).zip(fy) {
            let i = l.index();
            self.relief_force_n[i] += (fy - mean - self.relief_force_n[i]) * alpha;
            if f.is_none() {
                continue;
            }
            let e = self.relief_force_n[i];
            if e.abs() <= g.relief_deadband_n {
                continue;
            }
            let want = (g.relief_gain_m_per_n_s * e).clamp(-g.relief_speed_m_s, g.relief_speed_m_s);
            let next = (self.relief_m[i] + want * dt).clamp(-g.relief_max_m, g.relief_max_m);
            let step = next - self.relief_m[i];
            // As a chassis motion (the tip moves against it).
            let dir = Vector2::new(0.0, -step);
            if step != 0.0 && self.trim_keeps_legs(s, std::slice::from_ref(l), &dir) {
                relief[i] = step / dt;
            }
        }
        // Only the differences between the legs' motions ease the forces (the feet stay on the
        // ground, the servos give); their mean would move the chassis sideways, and the centre
        // of gravity off the centroid: take it out.
        let common = support.iter().map(|l| relief[l.index()]).sum::<f64>() / support.len() as f64;
        if common != 0.0 {
            for l in support {
                relief[l.index()] -= common;
            }
        }
        relief
    }

    /// Whether moving the chassis along `dir` (for another `trim_lookahead_m`) keeps every
    /// support leg in reach and its abduction `trim_abduction_margin_deg` inside its joint
    /// limits, or at least no nearer to them: a leg pressed to its end stop no longer follows,
    /// and its load can no longer be measured. Towards the step (+x) the chassis leans the legs
    /// still below it onto the edge: a support leg below the step, and the free leg while it is
    /// below the edge (the shift being made, climbing), must keep their links
    /// `gait.edge_clearance_m` from it there ([`GaitPlanner::edge_clearance`], at the height
    /// the climbed legs measured; before any has climbed, never).
    fn trim_keeps_legs(
        &self,
        s: &proto::SensingState,
        support: &[LegId],
        dir: &Vector2<f64>,
    ) -> bool {
        let g = &self.config.gait;
        let ahead = dir.normalize() * g.trim_lookahead_m;
        let p_from_w = world_from_platform(s.roll_rad, s.pitch_rad).inverse();
        let d = p_from_w * Vector3::new(ahead.x, ahead.y, 0.0);
        let margin = g.trim_abduction_margin_deg.to_radians();
        let h = self.mean_climbed_height();
        // The legs and the edge both move by −d in {P}.
        let clears = |l: LegId, a: Point3<f64>, edge_x: f64, h: f64| {
            self.edge_clearance(l, &(a - d), edge_x - d.x, h) >= g.edge_clearance_m
        };
        if dir.x > 0.0 && matches!(self.phase, Phase::ShiftingChassis | Phase::Climbing) {
            let Some(free) = self.lifted else {
                return false;
            };
            // The free wheel is at the face or behind it; the edge stands h above its ground.
            let a = Self::ankle(s, free);
            let risen = a.z - self.ground_z;
            if h <= 0.0 || !clears(free, a, a.x + self.model.wheel_radius_m, h - risen) {
                return false;
            }
        }
        let clear_of_edge = |l: &LegId| {
            dir.x <= 0.0
                || self.climbed[l.index()]
                || (h > 0.0
                    && self
                        .edge_x(s, *l)
                        .is_some_and(|e| clears(*l, Self::ankle(s, *l), e, h)))
        };
        support.iter().all(|l| {
            if !clear_of_edge(l) {
                return false;
            }
            let leg = self.model.leg(*l);
            let lim = leg.limits[0];
            // How far inside the margin an abduction angle is (0 outside it).
            let into = |q: f64| lim.into_margin(q, margin);
            let now = Self::ankle(s, *l);
            let moved = now - d;
            // In reach whatever the abduction (the angle is judged below): a leg at or past
            // its end stop may still move away from it.
            let in_reach = match leg.inverse(&moved, 0.0) {
                Ok(_) => true,
                Err(hwlv_model::IkError::JointLimit { joint, .. }) => joint == 1,
                Err(_) => false,
            };
            match (leg.abduction_rad(&now), leg.abduction_rad(&moved)) {
                (Some(a), Some(b)) if in_reach => {
                    let (a, b) = (into(a), into(b));
                    // A leg inside the margin may move along it, not deeper (but for what a
                    // move its abduction barely follows turns it).
                    b == 0.0 || b <= a + ABDUCTION_CREEP_RAD_PER_M * g.trim_lookahead_m
                }
                _ => false,
            }
        })
    }

    fn phase_commands(&mut self, s: &proto::SensingState) -> [proto::LegCommand; 4] {
        let g = self.config.gait.clone();
        match self.phase {
            Phase::Idle => {
                self.enter(Phase::Driving, "drive at constant wheel speed");
                std::array::from_fn(|_| proto::LegCommand::Drive {
                    wheel_rad_s: g.drive_wheel_rad_s,
                })
            }
            Phase::Driving => self.driving(s),
            Phase::StepDetected => self.stop_and_relax(s),
            Phase::RelocatingSupport => {
                if let Some(until) = self.pre_shift_until {
                    if self.now < until {
                        return self.shift_all(self.pre_shift_step);
                    }
                    self.pre_shift_until = None;
                    self.relax_t0 = None;
                    self.relaxed_at = None;
                }
                if self.now >= self.until {
                    // The rolling leaves traction stored in the legs too: relax it first.
                    if let Some(cmds) = self.relaxing(s, free_leg_pressed(self.lifted)) {
                        return cmds;
                    }
                    self.lift_free_leg(s);
                    if self.pre_shift_until.is_some() {
                        return std::array::from_fn(|_| proto::LegCommand::Brake);
                    }
                    if self.phase != Phase::RelocatingSupport {
                        return self.hold_all();
                    }
                }
                self.hold_all_rolling()
            }
            Phase::ConfirmUnloaded => self.confirm_unloaded(s),
            Phase::ShiftingChassis => self.shifting(s),
            Phase::Climbing => self.climbing(s),
            Phase::EndOfStep => self.end_of_step(s),
            Phase::Touchdown => self.touchdown(s),
            Phase::Reloading => self.reloading(s),
            Phase::Failed => self.failed_hold(s),
            Phase::SafeHold if self.suspended.is_some() => {
                std::array::from_fn(|_| proto::LegCommand::Hold)
            }
            Phase::Done | Phase::SafeHold => self.hold_all(),
            Phase::PostureAdjust => self.posture_adjust(s),
            Phase::Redistributing => self.moving_for_plan(s),
        }
    }

    /// The legs that may meet the step next: the front legs first, the rear legs once both
    /// front legs have climbed (a rear leg cannot meet the step before).
    fn may_detect(&self, leg: LegId) -> bool {
        let fronts_up = self.climbed[LegId::Leg1.index()] && self.climbed[LegId::Leg2.index()];
        !self.climbed[leg.index()] && (leg.is_front() || fronts_up)
    }

    fn driving(&mut self, s: &proto::SensingState) -> [proto::LegCommand; 4] {
        let g = &self.config.gait;
        // The legs that may meet the step roll free, pushed by the others: the torsion spring of
        // a driven wheel also feels its own traction, so only a free wheel reads the face alone.
        let drive: [proto::LegCommand; 4] = std::array::from_fn(|i| {
            if self.may_detect(LegId::ALL[i]) {
                proto::LegCommand::Coast
            } else {
                proto::LegCommand::Drive {
                    wheel_rad_s: g.drive_wheel_rad_s,
                }
            }
        });
        // The distance driven, by the wheel encoders (no sensor knows the absolute position).
        let travel = s.legs.iter().map(|l| l.wheel_travel_m).sum::<f64>() / 4.0;
        let start = *self.drive_start_travel_m.get_or_insert(travel);
        self.driven_m = (travel - start).abs();
        if self.done_drive_until.is_none() && self.driven_m > g.max_drive_distance_m {
            let n = self.legs_climbed();
            self.enter(
                Phase::Done,
                format!(
                    "drove {:.2} m without finding a step ({n} legs climbed)",
                    self.driven_m
                ),
            );
            return std::array::from_fn(|_| proto::LegCommand::Brake);
        }
        if let Some(until) = self.done_drive_until {
            if self.now >= until {
                self.enter(
                    Phase::Done,
                    format!("{} legs on the step", self.legs_climbed()),
                );
                return std::array::from_fn(|_| proto::LegCommand::Brake);
            }
            return drive;
        }
        if self.now - self.phase_t0 < g.detect_after_s {
            return drive;
        }
        // Front legs first, then the rear legs (section V).
        let found = LegId::ALL
            .into_iter()
            .find(|l| self.may_detect(*l) && s.legs[l.index()].step_detected);
        if let Some(leg) = found {
            self.lifted = Some(leg);
            self.targets = [None; 4];
            self.face_x = [None; 4];
            self.face_fx = [0.0; 4];
            let fx = s.legs[leg.index()].force_world_n[0];
            self.enter(
                Phase::StepDetected,
                format!("F_x = {fx:.1} N on {leg}; wheels stop"),
            );
            return std::array::from_fn(|_| proto::LegCommand::Brake);
        }
        drive
    }

    /// Brake until the robot stands, then let the wheels coast so that the traction stored in
    /// the legs (the wheels behind pushed the one stalled at the face) relaxes by rolling; then
    /// plan the support. Which wheels press the face is noted while braked, before the
    /// relaxation takes their force away.
    fn stop_and_relax(&mut self, s: &proto::SensingState) -> [proto::LegCommand; 4] {
        let g = &self.config.gait;
        let t = self.now - self.phase_t0;
        if t < g.stop_s {
            // Only a leg that may meet the step now can be at its face: a rear leg reading a
            // push while the front legs climb feels the traction stored in the stance.
            let may: [bool; 4] = LegId::ALL.map(|l| self.may_detect(l));
            for i in (0..4).filter(|i| may[*i]) {
                let fx = s.legs[i].force_world_n[0];
                if fx < -g.face_force_n {
                    self.face_x[i] = Some(s.legs[i].ankle_platform_m[0]);
                    self.face_fx[i] = self.face_fx[i].min(fx);
                }
            }
            return std::array::from_fn(|_| proto::LegCommand::Brake);
        }
        if let Some(cmds) = self.relaxing(s, free_leg_pressed(self.lifted)) {
            return cmds;
        }
        self.redistribute(s);
        std::array::from_fn(|_| proto::LegCommand::Brake)
    }

    /// Every wheel coasts while `stressed(state, relax_force_n)` holds (with the wheels free,
    /// a sensed F_x is the horizontal force on the wheel alone), for at most `gait.relax_s`;
    /// then all brake and settle. `None` once done.
    fn relaxing(
        &mut self,
        s: &proto::SensingState,
        stressed: impl Fn(&proto::SensingState, f64) -> bool,
    ) -> Option<[proto::LegCommand; 4]> {
        let g = &self.config.gait;
        let t0 = *self.relax_t0.get_or_insert(self.now);
        if self.relaxed_at.is_none() {
            if !stressed(s, g.relax_force_n) || self.now - t0 >= g.relax_s {
                self.relaxed_at = Some(self.now);
            } else {
                return Some(std::array::from_fn(|_| proto::LegCommand::Coast));
            }
        }
        if self.relaxed_at.is_some_and(|t| self.now - t < g.settle_s) {
            return Some(std::array::from_fn(|_| proto::LegCommand::Brake));
        }
        None
    }

    fn redistribute(&mut self, s: &proto::SensingState) {
        let Some(leg) = self.lifted else {
            return self.fail("no lifted leg".into());
        };
        self.enter(Phase::Redistributing, format!("optimise support for {leg}"));
        let angles = self.angles(s);
        let mut limits = self.support_limits(s);
        // A support leg below the step leans towards the edge as the chassis moves ahead of
        // its wheel: it rolls back first, by what keeps its links clear of the edge after the
        // planned shift (the plan is made again with that limit, at most twice).
        let h = self.mean_climbed_height();
        let mut attempt = 0;
        let plan = loop {
            let mut plan = match plan_support_with(
                &self.config,
                &self.model,
                leg,
                self.config.planner.bounds,
                &angles,
                &limits,
            ) {
                Ok(p) => p,
                Err(e) => return self.move_for_plan(s, leg, &limits, e.to_string()),
            };
            // While the chassis stands on three legs the free leg travels forward (back off,
            // to the face, over the edge) and carries the CoG with it: aim the CoG behind the
            // target by its move to the middle of that travel, so that it passes over the
            // target mid-climb (and the CoG hold follows it there from either side).
            // The shift moves the free leg in {P} too: a few fixed-point passes.
            let planned = plan.shift.shift_m;
            for _ in 0..3 {
                plan.shift.shift_m =
                    planned - self.free_leg_cog_drift(&angles, leg, s, &plan.shift.shift_m);
            }
            attempt += 1;
            if h <= 0.0 || attempt > 2 {
                break plan;
            }
            let shift = Vector3::new(plan.shift.shift_m.x, plan.shift.shift_m.y, 0.0);
            let mut tightened = false;
            for l in LegId::ALL.into_iter().filter(|l| *l != leg) {
                let i = l.index();
                let Some(edge_x) = self.edge_x(s, l).filter(|_| !self.climbed[i]) else {
                    continue;
                };
                let placed = Self::ankle(s, l) + Vector3::new(plan.optimised.dx_m[i], 0.0, 0.0);
                let back = self.edge_back_off(l, &(placed - shift), edge_x - shift.x, h);
                if back > 0.0 {
                    limits[i].1 = limits[i].1.min(placed.x - back);
                    tightened = true;
                }
            }
            if !tightened {
                break plan;
            }
        };
        let mut longest: f64 = 0.0;
        for l in LegId::ALL {
            let a = Self::ankle(s, l);
            let dx = if l == leg {
                0.0
            } else {
                plan.optimised.dx_m[l.index()]
            };
            self.relocated_dx[l.index()] = dx;
            self.targets[l.index()] = Some(a + Vector3::new(dx, 0.0, 0.0));
            longest = longest.max(dx.abs());
        }
        let rise = if plan.shift.rise_m > 0.0 {
            format!(", rising {:.3} m", plan.shift.rise_m)
        } else {
            String::new()
        };
        let note = format!(
            "D_pr {:.4} m, MoS {:.4} m, shift ({:+.4}, {:+.4}) m{rise}, push limit {:.1} N",
            plan.optimised.d_pr_m,
            plan.optimised.mos_m,
            plan.shift.shift_m.x,
            plan.shift.shift_m.y,
            plan.push.max_push_n
        );
        self.plan = Some(plan);
        self.pre_shifts = 0;
        self.pre_shift_total = Vector3::zeros();
        self.pre_shift_until = None;
        self.until = self.now + self.motion_time(longest, self.config.gait.relocate_speed_m_s);
        self.enter(Phase::RelocatingSupport, note);
    }

    /// The support plan failed at the chassis' height (`why`): a support leg stretched deep
    /// or folded high cannot follow the shift. Once per lifted leg, the chassis moves up or down
    /// on its four legs by the least (`chassis_moves`) from which the plan succeeds, and the
    /// plan is made again there (`moving_for_plan`); where none does, the climb fails safe.
    fn move_for_plan(
        &mut self,
        s: &proto::SensingState,
        leg: LegId,
        limits: &[(f64, f64); 4],
        why: String,
    ) {
        let found = if self.plan_move_m.is_some() {
            None
        } else {
            self.chassis_moves(false).into_iter().skip(1).find(|&dz| {
                let d = Vector3::new(0.0, 0.0, dz);
                self.plan_succeeds(leg, &LegId::ALL.map(|l| Self::ankle(s, l) - d), limits)
            })
        };
        let Some(dz) = found else {
            return self.fail(format!("support plan for {leg}: {why}"));
        };
        self.plan_move_m = Some(dz);
        self.stage = 1;
        self.until = self.now + self.motion_time(dz.abs(), self.config.gait.shift_speed_m_s);
        self.push_event(format!(
            "support plan for {leg} at this height: {why}; the chassis moves {dz:+.3} m first"
        ));
    }

    /// The chassis move of `move_for_plan`, then the plan again.
    fn moving_for_plan(&mut self, s: &proto::SensingState) -> [proto::LegCommand; 4] {
        let brake = std::array::from_fn(|_| proto::LegCommand::Brake);
        let Some(dz) = self.plan_move_m else {
            return brake;
        };
        match self.stage {
            1 if self.now < self.until => self.rise_all(dz),
            1 => {
                self.stage = 2;
                self.until = self.now + self.config.gait.settle_s;
                brake
            }
            _ if self.now >= self.until => {
                self.redistribute(s);
                brake
            }
            _ => brake,
        }
    }

    /// Limits on each support leg's x in {P} for the support plan: a wheel that also pressed
    /// the face stays where it is, or moves back; one on the step keeps edge_margin_m of tread
    /// behind it.
    fn support_limits(&self, s: &proto::SensingState) -> [(f64, f64); 4] {
        let margin = self.config.gait.edge_margin_m;
        std::array::from_fn(|i| {
            let x = s.legs[i].ankle_platform_m[0];
            let hi = self.face_x[i].map_or(f64::INFINITY, |f| f.min(x));
            let lo = self.tread_m[i].map_or(f64::NEG_INFINITY, |(t, travel)| {
                let tread = t + s.legs[i].wheel_travel_m - travel;
                x - (tread - margin)
            });
            (lo, hi)
        })
    }

    /// How far the whole robot's CoG moves in the ground plane when the free leg goes from its
    /// pose now (which the plan's chassis shift assumes it keeps in {P}) to the middle of its
    /// travel while climbing, with the chassis shifted by `shift`: the leg keeps its place over
    /// the ground through the shift (so it stands `−shift` away in {P}), climbs in its own plane
    /// from the face, and lands back over that place past the edge. Midway it is lifted, half way
    /// from the face to over the edge and from its plane to that place, m. (Aimed so, the CoG
    /// hold has the least to follow either way: a support leg at its reach or abduction margin
    /// may stop it in one direction.)
    fn free_leg_cog_drift(
        &self,
        angles: &[JointAngles; 4],
        leg: LegId,
        s: &proto::SensingState,
        shift: &Vector2<f64>,
    ) -> Vector2<f64> {
        let g = &self.config.gait;
        let a = Self::ankle(s, leg);
        let plane_y = self.model.nominal_ankles()[leg.index()].y;
        let mid = Point3::new(
            a.x - shift.x + 0.5 * (self.model.wheel_radius_m + g.over_edge_m),
            0.5 * (plane_y + a.y - shift.y),
            a.z + g.lift_clear_m,
        );
        let Some(q) = self.model.leg(leg).inverse_or_nearest(&mid, 0.0) else {
            return Vector2::zeros();
        };
        let mut moved = *angles;
        moved[leg.index()] = q.angles;
        (self.model.centre_of_gravity(&moved).0 - self.model.centre_of_gravity(angles).0).xy()
    }

    /// Support legs rolling to their relocated x, others holding.
    fn hold_all_rolling(&self) -> [proto::LegCommand; 4] {
        std::array::from_fn(|i| match self.targets[i] {
            Some(t) if self.relocated_dx[i].abs() > 1e-6 => {
                Self::tip_to(t, self.config.gait.relocate_speed_m_s)
            }
            _ => proto::LegCommand::Brake,
        })
    }

    /// Lifts the free leg once the CoG is inside the other three legs' support by the margin;
    /// until then (and at most twice) the chassis first moves half of its remaining planned
    /// shift on all four wheels (`pre_shift_until` is then set).
    fn lift_free_leg(&mut self, s: &proto::SensingState) {
        let Some(leg) = self.lifted else { return };
        // Safe to lift: the whole robot's CoG, with the free leg backed off and lifted clear,
        // must be inside the three-leg support.
        let g = &self.config.gait;
        let mut angles = self.angles(s);
        let lifted_at = Self::ankle(s, leg) + Vector3::new(-g.back_off_m, 0.0, g.lift_clear_m);
        if let Some(q) = self.model.leg(leg).inverse_or_nearest(&lifted_at, 0.0) {
            angles[leg.index()] = q.angles;
        }
        let (cog, _) = self.model.centre_of_gravity(&angles);
        let w = hwlv_model::kinematics::world_from_platform(s.roll_rad, s.pitch_rad) * cog;
        let support: Vec<Point2<f64>> = LegId::ALL
            .into_iter()
            .filter(|l| *l != leg)
            .map(|l| {
                Point2::new(
                    s.legs[l.index()].ankle_world_m[0],
                    s.legs[l.index()].ankle_world_m[1],
                )
            })
            .collect();
        let mos = SupportPolygon::from_contacts(&support)
            .map(|p| p.margin_of_stability(&Point2::new(w.x, w.y)))
            .unwrap_or(f64::NEG_INFINITY);
        if mos < self.config.planner.min_mos_m + self.config.planner.mos_estimate_error_m {
            if self.pre_shifts < 2 {
                self.pre_shifts += 1;
                // In the ground plane only: a rise waits for the lift (on four wheels it
                // would stretch the free leg at the face, its shank towards the edge).
                let mut step = 0.5 * (self.total_shift() - self.pre_shift_total);
                step.z = 0.0;
                self.pre_shift_total += step;
                self.pre_shift_step = step;
                self.pre_shift_until = Some(
                    self.now + self.motion_time(step.norm(), self.config.gait.shift_speed_m_s),
                );
                self.push_event(format!(
                    "CoG {mos:.3} m inside the three-leg support: the chassis moves ({:+.3}, {:+.3}) m on four wheels first",
                    step.x, step.y
                ));
                return;
            }
            self.fail(format!(
                "{leg}: CoG only {mos:.3} m inside the support; not lifting"
            ));
            return;
        }
        // Support legs hold where leg control has them (braked); only the free leg moves.
        self.targets = [None; 4];
        let g = &self.config.gait;
        self.ground_z = Self::ankle(s, leg).z;
        self.ground_rel_z = Self::over_support(s, leg).z;
        // First back off the face on the ground, the wheel rolling (the chassis, pressed
        // towards the face by what the legs still store, follows a few mm), then lift.
        let back = Self::ankle(s, leg) + Vector3::new(-g.back_off_m, 0.0, 0.0);
        self.targets[leg.index()] = Some(back);
        self.until = self.now + self.motion_time(g.back_off_m, g.free_leg_speed_m_s);
        self.enter(
            Phase::ConfirmUnloaded,
            format!("lift {leg} clear; CoG MoS {mos:.3} m"),
        );
    }

    fn confirm_unloaded(&mut self, s: &proto::SensingState) -> [proto::LegCommand; 4] {
        let cmds = self.hold_all();
        let Some(leg) = self.lifted else { return cmds };
        if self.now < self.until {
            return cmds;
        }
        if self.stage == 0 {
            self.stage = 1;
            let g = &self.config.gait;
            let up = self.targets[leg.index()].map(|t| t + Vector3::new(0.0, 0.0, g.lift_clear_m));
            self.targets[leg.index()] = up;
            self.until = self.now + self.motion_time(g.lift_clear_m, g.free_leg_speed_m_s);
            return self.hold_all();
        }
        let fz = s.legs[leg.index()].force_world_n[2];
        let load = self.load_n(s, leg);
        if load.abs() > self.config.gait.unloaded_tolerance_n {
            self.fail(format!(
                "{leg} still loaded: F_z = {fz:.2} N, expected {:.2} N",
                fz - load
            ));
            return cmds;
        }
        let shift = self.remaining_shift();
        self.until = self.now + self.motion_time(shift.norm(), self.config.gait.shift_speed_m_s);
        // The free leg keeps its height over the ground while the chassis rises.
        self.ground_z -= shift.z;
        self.cog_hold_m = Vector2::zeros();
        self.relief_force_n = [0.0; 4];
        self.relief_m = [0.0; 4];
        self.enter(
            Phase::ShiftingChassis,
            format!("{leg} unloaded: F_z = {fz:.2} N"),
        );
        cmds
    }

    /// The rest of the planned chassis shift (`sign` +1), or the undoing of all of it (−1).
    fn shift_commands(&self, sign: f64, with_lifted: bool) -> [proto::LegCommand; 4] {
        let shift = if sign < 0.0 {
            self.total_shift()
        } else {
            self.remaining_shift()
        };
        let delta = [sign * shift.x, sign * shift.y, sign * shift.z];
        std::array::from_fn(|i| {
            let l = LegId::ALL[i];
            if Some(l) == self.lifted && !with_lifted {
                self.targets[i].map_or(proto::LegCommand::Brake, |t| {
                    Self::tip_to(t, self.config.gait.free_leg_speed_m_s)
                })
            } else {
                proto::LegCommand::ChassisShift {
                    delta_world_m: delta,
                    max_speed_m_s: self.config.gait.shift_speed_m_s,
                }
            }
        })
    }

    /// The planned shift less what was made on four wheels before the lift.
    fn remaining_shift(&self) -> Vector3<f64> {
        self.total_shift() - self.pre_shift_total
    }

    /// The planned chassis shift, and its rise.
    fn total_shift(&self) -> Vector3<f64> {
        let (planned, rise) = self
            .plan
            .as_ref()
            .map(|p| (p.shift.shift_m, p.shift.rise_m))
            .unwrap_or_default();
        Vector3::new(
            planned.x + self.cog_hold_m.x,
            planned.y + self.cog_hold_m.y,
            rise,
        )
    }

    /// Every leg moves its tip down by `dz` with the wheel locked: the chassis rises by `dz`.
    fn rise_all(&self, dz: f64) -> [proto::LegCommand; 4] {
        self.shift_all(Vector3::new(0.0, 0.0, dz))
    }

    /// Every leg moves its tip by −`d` with the wheel locked: the chassis moves by +`d`.
    fn shift_all(&self, d: Vector3<f64>) -> [proto::LegCommand; 4] {
        std::array::from_fn(|_| proto::LegCommand::ChassisShift {
            delta_world_m: [d.x, d.y, d.z],
            max_speed_m_s: self.config.gait.shift_speed_m_s,
        })
    }

    fn shifting(&mut self, s: &proto::SensingState) -> [proto::LegCommand; 4] {
        // The free leg shifts with the others, in the air: it keeps its place over the ground,
        // so that it lands where it would stand once the chassis is back.
        let cmds = self.shift_commands(1.0, true);
        if self.stage == 3 {
            // The free leg moves to its own plane, and the loads are levelled (for at most
            // trim_wait_s more) before the climb.
            let wait = self.config.gait.trim_wait_s;
            if self.now < self.until || (self.trim_moving && self.now < self.until + wait) {
                return self.hold_all();
            }
            return self.start_climb();
        }
        if self.now >= self.until {
            // The shift leaves traction stored in the support legs; at different heights it
            // would shift their loads: let it relax by rolling before the climb.
            let free = self.lifted;
            let stressed = |s: &proto::SensingState, f: f64| {
                LegId::ALL
                    .into_iter()
                    .filter(|l| Some(*l) != free)
                    .any(|l| s.legs[l.index()].force_world_n[0].abs() > f)
            };
            if let Some(mut relax) = self.relaxing(s, stressed) {
                // The free leg holds in the air.
                if let Some(l) = free {
                    relax[l.index()] = cmds[l.index()].clone();
                }
                return relax;
            }
            if let Some(leg) = self.lifted {
                // Climb in the leg's own plane (no abduction), so that a leg raised high keeps
                // its reach; it moves back out to land where it keeps its place over the
                // ground. It moves there before the climb, so that the loads settle first.
                let a = Self::ankle(s, leg);
                self.land_y = a.y;
                let plane_y = self.model.nominal_ankles()[leg.index()].y;
                self.targets[leg.index()] = Some(Point3::new(a.x, plane_y, a.z));
                self.until = self.now
                    + self.motion_time((plane_y - a.y).abs(), self.config.gait.free_leg_speed_m_s);
                self.stage = 3;
                return self.hold_all();
            }
        }
        cmds
    }

    fn start_climb(&mut self) -> [proto::LegCommand; 4] {
        if let Some(leg) = self.lifted {
            self.targets[leg.index()] = None;
        }
        self.pressed = false;
        self.released_s = 0.0;
        self.fx_filtered = 0.0;
        let f = self
            .plan
            .as_ref()
            .map_or(self.config.planner.climb_force_x_n, |p| p.climb_force_x_n);
        self.enter(
            Phase::Climbing,
            format!("hybrid control at f_x,desired = {f:.1} N"),
        );
        self.hold_all()
    }

    fn climbing(&mut self, s: &proto::SensingState) -> [proto::LegCommand; 4] {
        let g = self.config.gait.clone();
        let Some(leg) = self.lifted else {
            return self.hold_all();
        };
        let dt = self.dt_s;
        let alpha = low_pass_alpha(dt, g.force_filter_s);
        self.fx_filtered += alpha * (s.legs[leg.index()].force_world_n[0] - self.fx_filtered);
        let fx = self.fx_filtered;
        if fx < -2.0 * g.end_force_n {
            self.pressed = true;
            self.press_ahead_m = Self::over_support(s, leg).x;
        }
        if self.pressed && fx > -g.end_force_n {
            self.released_s += dt;
        } else {
            self.released_s = 0.0;
        }
        let a = Self::ankle(s, leg);
        let risen = a.z - self.ground_z;
        if self.pressed && self.released_s >= g.end_hold_s {
            self.targets[leg.index()] = Some(a + Vector3::new(0.0, 0.0, g.over_rise_m));
            self.until = self.now + self.motion_time(g.over_rise_m, g.free_leg_speed_m_s);
            self.edge_move_m = 0.0;
            self.enter(
                Phase::EndOfStep,
                format!("{leg}: the force can no longer be held, {risen:.3} m up"),
            );
            return self.hold_all();
        }
        // Too high: the leg would leave its reach before the edge.
        let reach_top = self.max_tip_z(leg, &a);
        if a.z > reach_top {
            // Off the face, then down until the wheel stands again (see `failed_hold`).
            let g = &self.config.gait;
            self.targets[leg.index()] = Some(Point3::new(a.x - g.back_off_m, a.y, a.z));
            self.until = self.now + self.motion_time(g.back_off_m, g.free_leg_speed_m_s);
            self.fail(format!(
                "{leg}: step higher than the leg can climb ({risen:.3} m up, no edge)"
            ));
            return self.hold_all();
        }
        let f = self
            .plan
            .as_ref()
            .map_or(self.config.planner.climb_force_x_n, |p| p.climb_force_x_n);
        // The face is where the wheel stood when the step was detected: an approach that finds
        // nothing within max_approach_m has lost it.
        if !self.pressed
            && self.now - self.phase_t0 > g.max_approach_m / g.approach_speed_m_s + g.settle_s
        {
            let a = Self::ankle(s, leg);
            self.targets[leg.index()] = Some(a);
            self.until = self.now;
            self.fail(format!(
                "{leg}: no face within {:.2} m ahead while approaching",
                g.max_approach_m
            ));
            return self.hold_all();
        }
        let mut cmds = self.hold_all();
        // Approach the face at the approach speed first; once the wheel presses it, climb with
        // eq. (11).
        cmds[leg.index()] = if self.pressed {
            proto::LegCommand::HybridForce {
                force_x_desired_n: f,
                kp_m_s_per_n: g.climb_kp_m_s_per_n,
                velocity_z_m_s: g.climb_velocity_z_m_s,
            }
        } else {
            proto::LegCommand::TipVelocity {
                velocity_world_m_s: [g.approach_speed_m_s, 0.0, 0.0],
            }
        };
        cmds
    }

    /// The highest tip z the leg can hold at its current x with the knee margin, less the rise
    /// over the edge still to come.
    fn max_tip_z(&self, leg: LegId, a: &Point3<f64>) -> f64 {
        let margin = self.config.planner.knee_margin_deg.to_radians();
        let g = self.model.leg(leg);
        let ok = |z: f64| g.inverse(&Point3::new(a.x, a.y, z), margin).is_ok();
        // Bisect between the current z (reached) and 0.4 m above it.
        let (mut inside, mut outside) = (a.z, a.z + 0.4);
        if ok(outside) {
            return outside - self.config.gait.over_rise_m;
        }
        for _ in 0..40 {
            let mid = 0.5 * (inside + outside);
            if ok(mid) {
                inside = mid;
            } else {
                outside = mid;
            }
        }
        inside - self.config.gait.over_rise_m
    }

    fn end_of_step(&mut self, s: &proto::SensingState) -> [proto::LegCommand; 4] {
        let g = self.config.gait.clone();
        let Some(leg) = self.lifted else {
            return self.hold_all();
        };
        if self.now >= self.until {
            match self.stage {
                0 => {
                    let top = self.targets[leg.index()].unwrap_or_else(|| Self::ankle(s, leg));
                    let ahead = top + Vector3::new(g.over_edge_m, 0.0, 0.0);
                    // Over the edge the leg also moves back out towards where it keeps its
                    // place over the ground (`land_y`): a leg that landed in its own plane
                    // would stand inward by the whole sideways shift once the chassis is back.
                    // All the way if it reaches, else as far as it reaches on the way. Where
                    // the chassis height bars the path (a leg stretched far ahead over a low
                    // step, or folded high over its hip on a high one), the support legs first
                    // move the chassis up or down, once, by the least that opens it.
                    let moved = self.edge_move_m != 0.0;
                    let mut found = None;
                    'search: for f in [1.0, 0.75, 0.5, 0.25, 0.0] {
                        let o = ahead + Vector3::new(0.0, f * (self.land_y - top.y), 0.0);
                        for dz in self.chassis_moves(moved) {
                            if self.path_reachable_after(s, leg, &top, &o, dz) {
                                found = Some((o, dz));
                                break 'search;
                            }
                        }
                    }
                    let over = match found {
                        Some((_, dz)) if dz != 0.0 => {
                            self.stage = 2;
                            self.edge_move_m = dz;
                            self.until = self.now + self.motion_time(dz.abs(), g.shift_speed_m_s);
                            self.push_event(format!(
                                "{leg} out of reach over the edge: the chassis moves {dz:+.3} m"
                            ));
                            return self.rise_all(dz);
                        }
                        Some((o, _)) => o,
                        // Leg control takes it as far as it reaches.
                        None => ahead,
                    };
                    self.stage = 1;
                    self.targets[leg.index()] = Some(over);
                    self.until =
                        self.now + self.motion_time((over - top).norm(), g.free_leg_speed_m_s);
                }
                2 => {
                    // Moved: the free leg kept its place in {W}, so it and the ground it
                    // started from are lower in {P} by the rise (higher for a lowering).
                    let dz = self.edge_move_m;
                    self.ground_z -= dz;
                    if let Some(t) = self.targets[leg.index()].as_mut() {
                        t.z -= dz;
                    }
                    self.stage = 0;
                    self.until = self.now;
                }
                _ => {
                    // A leg that did not get over (the plan said it reaches, but a leg folded
                    // high over its hip stalls at its joint limits) would land on the edge's
                    // corner and slip off it: off the face and down instead, failing safe.
                    let a = Self::ankle(s, leg);
                    let target = self.targets[leg.index()].unwrap_or(a);
                    let short = target.x - a.x;
                    if short > g.over_edge_shortfall_m {
                        // Back off the face (5 mm steps, up to 5 cm more) to where the leg,
                        // lowered, reaches the ground with its links clear of the edge (where
                        // the wheel pressed the face); else where it reaches the ground at all.
                        let edge_x = a.x - Self::over_support(s, leg).x
                            + self.press_ahead_m
                            + self.model.wheel_radius_m;
                        let h = a.z - self.ground_z - g.over_rise_m;
                        let least = g.back_off_m + self.model.wheel_radius_m;
                        let backs: Vec<f64> = (0..=10).map(|k| least + 0.005 * k as f64).collect();
                        let down = |b: f64| Point3::new(a.x - b, a.y, self.ground_z);
                        let reaches = |b: f64| self.model.leg(leg).inverse(&down(b), 0.0).is_ok();
                        let clear = |b: f64| {
                            self.edge_clearance(leg, &down(b), edge_x, h) >= g.edge_clearance_m
                        };
                        let back = backs
                            .iter()
                            .copied()
                            .find(|b| reaches(*b) && clear(*b))
                            .or_else(|| backs.iter().copied().find(|b| reaches(*b)))
                            .unwrap_or(least);
                        self.targets[leg.index()] = Some(Point3::new(a.x - back, a.y, a.z));
                        self.until = self.now + self.motion_time(back, g.free_leg_speed_m_s);
                        self.fail(format!(
                            "{leg}: did not get over the edge ({short:.3} m short of {:.3} m ahead): step too high for this leg here",
                            g.over_edge_m
                        ));
                        return self.hold_all();
                    }
                    self.lowest = (f64::INFINITY, self.now);
                    self.enter(Phase::Touchdown, format!("{leg} over the edge; lowering"));
                }
            }
        } else if self.stage == 2 {
            return self.rise_all(self.edge_move_m);
        }
        self.hold_all()
    }

    /// Whether the leg reaches every point of the straight path `from` → `to` in {P}.
    fn path_reachable(&self, leg: LegId, from: &Point3<f64>, to: &Point3<f64>) -> bool {
        const SAMPLES: u32 = 16;
        let g = self.model.leg(leg);
        (0..=SAMPLES).all(|k| {
            let p = from + (to - from) * (k as f64 / SAMPLES as f64);
            g.inverse(&p, 0.0).is_ok()
        })
    }

    /// The chassis height changes to try for the path over the edge, least first: none, then
    /// (unless the chassis has moved for this leg already) 5 mm steps up to `gait.max_raise_m`
    /// and down to `gait.max_lower_m`, alternating.
    fn chassis_moves(&self, moved: bool) -> Vec<f64> {
        const STEP_M: f64 = 0.005;
        let g = &self.config.gait;
        let mut out = vec![0.0];
        if moved {
            return out;
        }
        let n = (g.max_raise_m.max(g.max_lower_m) / STEP_M).round() as u32;
        for k in 1..=n {
            let d = k as f64 * STEP_M;
            if d <= g.max_raise_m + 1e-9 {
                out.push(d);
            }
            if d <= g.max_lower_m + 1e-9 {
                out.push(-d);
            }
        }
        out
    }

    /// Whether the free leg reaches the path `from` → `to` (in {P} now) once the chassis has
    /// moved up by `dz`, every support leg still reaching its contact with the knee margin.
    fn path_reachable_after(
        &self,
        s: &proto::SensingState,
        leg: LegId,
        from: &Point3<f64>,
        to: &Point3<f64>,
        dz: f64,
    ) -> bool {
        let d = Vector3::new(0.0, 0.0, dz);
        let margin = self.config.planner.knee_margin_deg.to_radians();
        self.path_reachable(leg, &(from - d), &(to - d))
            && (dz == 0.0
                || LegId::ALL.into_iter().filter(|l| *l != leg).all(|l| {
                    self.model
                        .leg(l)
                        .inverse(&(Self::ankle(s, l) - d), margin)
                        .is_ok()
                }))
    }

    fn touchdown(&mut self, s: &proto::SensingState) -> [proto::LegCommand; 4] {
        let g = self.config.gait.clone();
        let Some(leg) = self.lifted else {
            return self.hold_all();
        };
        let a = Self::ankle(s, leg);
        let fz = self.load_n(s, leg);
        let mut cmds = self.hold_all();
        if self.stage == 0 {
            // Landed on the tread (the wheel has passed the face: it rose clear and moved over).
            if fz > g.touchdown_force_n {
                self.land(s, leg, "");
                return self.hold_all();
            }
            // A leg that stops going down has reached the end of its reach and can press no
            // harder: a wheel that touches there has landed; one that does not found no ground.
            if a.z < self.lowest.0 - 0.001 {
                self.lowest = (a.z, self.now);
            }
            let at_reach = self.now - self.lowest.1 > g.stall_s;
            if at_reach && fz > self.config.detection.contact_force_n {
                self.land(s, leg, "at the end of its reach");
                return self.hold_all();
            }
            if a.z < self.ground_z - 0.02 {
                self.fail(format!("{leg}: no ground found below the edge"));
                return self.hold_all();
            }
            if at_reach {
                // Out of reach above the tread: lower the chassis on the support legs (their
                // tips rise in {P}), up to max_lower_m, until the wheel touches.
                let until = *self.lowering_until.get_or_insert_with(|| {
                    self.now + g.max_lower_m / g.shift_speed_m_s + g.settle_s
                });
                if self.now >= until {
                    self.fail(format!(
                        "{leg}: no ground found below the edge within reach, with the chassis \
                         {:.3} m lower",
                        g.max_lower_m
                    ));
                    return self.hold_all();
                }
                for l in LegId::ALL.into_iter().filter(|l| *l != leg) {
                    cmds[l.index()] = proto::LegCommand::ChassisShift {
                        delta_world_m: [0.0, 0.0, -g.max_lower_m],
                        max_speed_m_s: g.shift_speed_m_s,
                    };
                }
            }
            let vy = (self.config.control.tip_gain_per_s * (self.land_y - a.y))
                .clamp(-g.free_leg_speed_m_s, g.free_leg_speed_m_s);
            cmds[leg.index()] = proto::LegCommand::TipVelocity {
                velocity_world_m_s: [0.0, vy, -g.free_leg_speed_m_s],
            };
            return cmds;
        }
        if self.now >= self.until {
            let shift = self.total_shift();
            self.until = self.now + self.motion_time(shift.norm(), g.shift_speed_m_s);
            self.enter(Phase::Reloading, "chassis and support legs back to nominal");
        }
        cmds
    }

    /// The ankle of `leg` less the mean of the other three's, in {W} axes, m. While those
    /// three stand on locked wheels, this is fixed to the ground: it moves only with `leg`.
    fn over_support(s: &proto::SensingState, leg: LegId) -> Vector3<f64> {
        let at = |l: LegId| Vector3::from(s.legs[l.index()].ankle_world_m);
        let support = LegId::ALL
            .into_iter()
            .filter(|l| *l != leg)
            .map(at)
            .sum::<Vector3<f64>>()
            / 3.0;
        at(leg) - support
    }

    /// The free leg has landed on the tread: its rise over the support wheels since it stood
    /// on the ground is the step's height. A leg that came down at the level it started from
    /// never got over the edge: the climb stops there.
    fn land(&mut self, s: &proto::SensingState, leg: LegId, how: &str) {
        let h = Self::over_support(s, leg).z - self.ground_rel_z;
        if h < self.config.gait.min_step_m {
            self.targets = [None; 4];
            self.fail(format!(
                "{leg} came down {h:.3} m above where it started: it did not get onto the step"
            ));
            return;
        }
        self.step_heights_m.push(h);
        self.heights[leg.index()] = h;
        self.tread_m[leg.index()] = Some((
            Self::over_support(s, leg).x - (self.press_ahead_m + self.model.wheel_radius_m),
            s.legs[leg.index()].wheel_travel_m,
        ));
        self.targets = [None; 4];
        self.stage = 1;
        self.until = self.now + self.config.gait.settle_s;
        let how = if how.is_empty() {
            String::new()
        } else {
            format!(" {how}")
        };
        self.push_event(format!(
            "touchdown of {leg}{how}: the step is {h:.3} m high"
        ));
        self.events.push(PhaseEvent {
            t_s: self.last_sim_s,
            leg: Some(leg),
            phase: Phase::Touchdown,
            note: format!("touchdown{how}, step {h:.3} m"),
        });
    }

    fn reloading(&mut self, s: &proto::SensingState) -> [proto::LegCommand; 4] {
        let g = self.config.gait.clone();
        let Some(leg) = self.lifted else {
            return self.hold_all();
        };
        match self.stage {
            0 => {
                if self.now >= self.until {
                    self.stage = 1;
                    let mut longest: f64 = 0.0;
                    for l in LegId::ALL {
                        let dx = -self.relocated_dx[l.index()];
                        self.targets[l.index()] =
                            Some(Self::ankle(s, l) + Vector3::new(dx, 0.0, 0.0));
                        longest = longest.max(dx.abs());
                    }
                    self.until = self.now + self.motion_time(longest, g.relocate_speed_m_s);
                    return self.hold_all_rolling();
                }
                self.shift_commands(-1.0, true)
            }
            _ => {
                if self.now >= self.until {
                    self.climbed[leg.index()] = true;
                    self.relocated_dx = [0.0; 4];
                    self.plan = None;
                    self.cog_hold_m = Vector2::zeros();
                    self.relief_m = [0.0; 4];
                    self.recentre(s);
                    return self.hold_all();
                }
                self.hold_all_rolling()
            }
        }
    }

    /// After a failure: a free leg in the air goes back down until its wheel is loaded, so the
    /// robot holds on four wheels; everything else holds where it is.
    fn failed_hold(&mut self, s: &proto::SensingState) -> [proto::LegCommand; 4] {
        let mut cmds = self.hold_all();
        let Some(leg) = self.lifted else { return cmds };
        let g = &self.config.gait;
        let fz = self.load_n(s, leg);
        let a = Self::ankle(s, leg);
        if self.stage == 1 && a.z < self.lowest.0 - 0.001 {
            self.lowest = (a.z, self.now);
        }
        let stalled = self.now - self.lowest.1 > g.stall_s;
        let contact = self.config.detection.contact_force_n;
        match self.stage {
            0 if self.now >= self.until => {
                self.stage = 1;
                self.lowest = (f64::INFINITY, self.now);
            }
            1 if fz > g.touchdown_force_n || (stalled && fz > contact) => {
                self.stage = 2;
                self.targets[leg.index()] = None;
                cmds[leg.index()] = proto::LegCommand::Brake;
            }
            1 => {
                cmds[leg.index()] = proto::LegCommand::TipVelocity {
                    velocity_world_m_s: [0.0, 0.0, -g.free_leg_speed_m_s],
                };
            }
            _ => {}
        }
        cmds
    }

    /// Chassis posture after a leg has climbed: every leg back to its nominal depth below the
    /// chassis, less the step height it measured if it stands on the step, so that the chassis
    /// is level at its nominal height over the lowest ground a leg stands on (servo sag and the
    /// manoeuvres drift it). Once all four stand on the step the chassis rises with them.
    /// After the reload, the stance is re-centred under the chassis: each climbed leg stands
    /// where it landed, ahead of its nominal place. The legs roll to a common offset from their
    /// nominal x (a leg on the step keeps edge_margin_m of tread behind it, and rolls forward to
    /// it if it landed nearer the edge; a wheel that pressed the face does not roll forward; one
    /// below the step that has not met it stops `gait.face_gap_m` short of it), then the
    /// chassis shifts by the mean offset in x and y with the wheels locked.
    fn recentre(&mut self, s: &proto::SensingState) {
        let nominal = self.model.nominal_ankles();
        let off: [Vector3<f64>; 4] =
            std::array::from_fn(|i| Self::ankle(s, LegId::ALL[i]) - nominal[i]);
        let margin = self.config.gait.edge_margin_m;
        // How far each leg below the step may roll forward: a wheel that pressed the face not
        // at all, one that has not met it yet to `gait.face_gap_m` short of it (the drive that
        // follows meets it, where the force tells).
        let forward: [Option<f64>; 4] = std::array::from_fn(|i| {
            let l = LegId::ALL[i];
            if self.face_x[i].is_some() {
                return Some(0.0);
            }
            let edge_x = self.edge_x(s, l).filter(|_| !self.climbed[i])?;
            let front = Self::ankle(s, l).x + self.model.wheel_radius_m;
            Some((edge_x - self.config.gait.face_gap_m - front).max(0.0))
        });
        // The common offset: the mean, but no farther ahead than a leg that meets the step next
        // can roll, so that it ends at or ahead of its nominal place (a leg behind it leans
        // towards the step, a rear leg's shank the most).
        let mut common = off.iter().map(|o| o.x).sum::<f64>() / 4.0;
        for l in LegId::ALL.into_iter().filter(|l| self.may_detect(*l)) {
            if let Some(f) = forward[l.index()] {
                common = common.min(off[l.index()].x + f);
            }
        }
        let mut longest: f64 = 0.0;
        for l in LegId::ALL {
            let i = l.index();
            let mut dx = common - off[i].x;
            if let Some((t, travel)) = self.tread_m[i] {
                let tread = t + s.legs[i].wheel_travel_m - travel;
                // Rolled forward to it when it landed nearer the edge than that: the posture
                // that follows raises the chassis and pushes the wheels, and a wheel a few
                // centimetres past the edge was pushed back off it.
                dx = dx.max(margin - tread);
            }
            if let Some(f) = forward[i] {
                dx = dx.min(f);
            }
            self.relocated_dx[i] = dx;
            self.targets[i] = Some(Self::ankle(s, l) + Vector3::new(dx, 0.0, 0.0));
            longest = longest.max(dx.abs());
        }
        let n = 4.0;
        // A leg below the step stays where it is while the chassis moves ahead of it, and
        // leans forward: the chassis goes no farther than keeps the leg's links
        // `gait.edge_clearance_m` off the step's edge (at the height the climbed legs
        // measured, where their treads put it; for a leg that meets the step next, at its
        // wheel's front, where the drive will take the face), and always 1 cm ahead of a
        // wheel at the face.
        let mut shift_x = (0..4).map(|i| off[i].x + self.relocated_dx[i]).sum::<f64>() / n;
        let step = self.mean_climbed_height();
        for l in LegId::ALL {
            let i = l.index();
            let Some(edge_x) = self.edge_x(s, l).filter(|_| !self.climbed[i]) else {
                continue;
            };
            let a = Self::ankle(s, l) + Vector3::new(self.relocated_dx[i], 0.0, 0.0);
            let meets_next = self.may_detect(l);
            let clear = |x: f64| {
                let d = Vector3::new(x, 0.0, 0.0);
                let front = a.x + self.model.wheel_radius_m;
                let edge_x = if meets_next { front } else { edge_x.max(front) };
                self.edge_clearance(l, &(a - d), edge_x - x, step)
                    >= self.config.gait.edge_clearance_m
            };
            let mut x = shift_x;
            while x > -0.05 && !clear(x) {
                x -= 0.005;
            }
            if meets_next {
                x = x.min(off[i].x + self.relocated_dx[i]);
            }
            if self.face_x[i].is_some() {
                x = x.max(off[i].x + 0.01);
            }
            shift_x = shift_x.min(x);
        }
        self.recentre_shift = Vector3::new(shift_x, off.iter().map(|o| o.y).sum::<f64>() / n, 0.0);
        self.until = self.now + self.motion_time(longest, self.config.gait.relocate_speed_m_s);
        self.enter(
            Phase::PostureAdjust,
            format!(
                "stance re-centred: legs roll to a common offset, then the chassis shifts ({:+.3}, {:+.3}) m",
                self.recentre_shift.x, self.recentre_shift.y
            ),
        );
    }

    /// The mean step height the climbed legs measured at their touchdowns, m (0 before any).
    fn mean_climbed_height(&self) -> f64 {
        let climbed: Vec<f64> = (0..4)
            .filter(|i| self.climbed[*i])
            .map(|i| self.heights[i])
            .collect();
        climbed.iter().sum::<f64>() / climbed.len().max(1) as f64
    }

    /// Where the step's edge is in x of {P} for a leg below it, m: learnt from the climbed
    /// legs' treads (the one on the same side first), and never behind the front of the leg's
    /// own wheel (it would stand in the step). `None` before any leg has climbed.
    fn edge_x(&self, s: &proto::SensingState, leg: LegId) -> Option<f64> {
        let est = self.tread_estimates_m(s);
        let edge_of = |l: LegId| est[l.index()].map(|t| s.legs[l.index()].ankle_platform_m[0] - t);
        let same_side = LegId::ALL
            .into_iter()
            .filter(|l| *l != leg && l.is_right() == leg.is_right())
            .find_map(edge_of);
        let all: Vec<f64> = LegId::ALL.into_iter().filter_map(edge_of).collect();
        let mean = (!all.is_empty()).then(|| all.iter().sum::<f64>() / all.len() as f64);
        let wheel_front = s.legs[leg.index()].ankle_platform_m[0] + self.model.wheel_radius_m;
        same_side.or(mean).map(|e| e.max(wheel_front))
    }

    /// How far the links of `leg` (thigh, shank and sensor) pass from the edge of a step `h`
    /// high at `edge_x`, with the ankle at `a` in {P} and its wheel on the ground below, less
    /// the links' radius, m. The edge is a line across the leg's plane: the distance is taken
    /// in x and z.
    fn edge_clearance(&self, leg: LegId, a: &Point3<f64>, edge_x: f64, h: f64) -> f64 {
        let Some(q) = self.model.leg(leg).inverse_or_nearest(a, 0.0) else {
            return f64::NEG_INFINITY;
        };
        let edge = Point2::new(edge_x, a.z - self.model.wheel_radius_m + h);
        self.model.links_distance_xz_m(leg, &q.angles, &edge) - self.config.sim.link_radius_m
    }

    /// How far (5 mm steps, up to 5 cm) a leg below the step, its ankle at `a` and the edge at
    /// `edge_x` in {P}, must roll back for its links to pass `gait.edge_clearance_m` from the
    /// edge of a step `h` high; 0 if they already do.
    fn edge_back_off(&self, leg: LegId, a: &Point3<f64>, edge_x: f64, h: f64) -> f64 {
        const STEP_M: f64 = 0.005;
        let want = self.config.gait.edge_clearance_m;
        (0..=10)
            .map(|k| k as f64 * STEP_M)
            .find(|b| {
                self.edge_clearance(leg, &(a - Vector3::new(*b, 0.0, 0.0)), edge_x, h) >= want
            })
            .unwrap_or(10.0 * STEP_M)
    }

    fn posture(&mut self, s: &proto::SensingState) {
        let g = self.config.gait.clone();
        let nominal = self.model.nominal_ankles();
        // One step, one height: the mean of what the climbed legs measured (each measurement
        // is off by a few mm; legs set to different heights would rock the stance).
        let step = self.mean_climbed_height();
        let up: [f64; 4] = std::array::from_fn(|i| if self.climbed[i] { step } else { 0.0 });
        // Nominal height over the lowest ground any leg stands on, raised while the legs stand
        // at different heights.
        let base = up.iter().copied().fold(f64::INFINITY, f64::min);
        let at = |raise: f64| -> [Point3<f64>; 4] {
            std::array::from_fn(|i| {
                let a = Self::ankle(s, LegId::ALL[i]);
                Point3::new(a.x, a.y, nominal[i].z + up[i] - base - raise)
            })
        };
        let raise = self.posture_raise(s, &at);
        let mut longest: f64 = 0.0;
        for (i, target) in at(raise).into_iter().enumerate() {
            let a = Self::ankle(s, LegId::ALL[i]);
            longest = longest.max((target - a).norm());
            self.targets[i] = Some(target);
        }
        self.until = self.now + self.motion_time(longest, g.free_leg_speed_m_s);
        self.stage = 2;
        self.push_event(if raise > 0.0 {
            format!("chassis level, {raise:.3} m above nominal height")
        } else {
            "chassis level at nominal height".into()
        });
    }

    /// The chassis raise in [0, `gait.max_raise_m`] (5 mm steps) for the posture `at(raise)`:
    /// the least for which the support plan of every leg that may lift next succeeds from
    /// that posture and from 5 mm lower, and the links of every leg that meets the step next
    /// pass `gait.edge_clearance_m` from its edge with the wheel at the face. Where none does,
    /// or no leg lifts next, the raise that leaves the most x reach, with the knee margin, to
    /// the leg with the least (the smaller of its reach behind and ahead of its x), among the
    /// raises that keep the links clear; legs at one height get 0 (raising only shortens their
    /// reach), a leg folded on a high step gains reach as the chassis rises while the legs
    /// below lose it.
    fn posture_raise(&self, s: &proto::SensingState, at: &impl Fn(f64) -> [Point3<f64>; 4]) -> f64 {
        const STEP_M: f64 = 0.005;
        let margin = self.config.planner.knee_margin_deg.to_radians();
        let limits = self.support_limits(s);
        let next: Vec<LegId> = LegId::ALL
            .into_iter()
            .filter(|l| self.may_detect(*l))
            .collect();
        let steps = (self.config.gait.max_raise_m / STEP_M).floor() as u32;
        let raises: Vec<f64> = (0..=steps).map(|k| k as f64 * STEP_M).collect();
        let plans_ok = |raise: f64| {
            let ankles = at(raise);
            next.iter()
                .all(|leg| self.plan_succeeds(*leg, &ankles, &limits))
        };
        // Every leg must reach its place with the knee margin (a leg stretched to its end
        // would hang short of the ground); robustly, the plans must also succeed from 5 mm
        // lower (the springs and servos sag a few millimetres under load before the lift).
        let reach_ok = |raise: f64| {
            at(raise)
                .iter()
                .zip(&self.model.legs)
                .all(|(a, leg)| leg.inverse(a, margin).is_ok())
        };
        // A leg below the step leans towards it as the chassis rises over its wheel (a rear leg
        // stretches straight, its shank's top ahead of the wheel): in the drive that follows,
        // its links must pass `gait.edge_clearance_m` from the edge when its wheel meets the
        // face.
        let step = self.mean_climbed_height();
        let clear_ok = |raise: f64| {
            at(raise).iter().zip(LegId::ALL).all(|(a, l)| {
                !self.may_detect(l)
                    || self.edge_clearance(l, a, a.x + self.model.wheel_radius_m, step)
                        >= self.config.gait.edge_clearance_m
            })
        };
        if let Some(r) = raises.iter().copied().find(|r| {
            !next.is_empty()
                && reach_ok(*r)
                && clear_ok(*r)
                && plans_ok(*r)
                && plans_ok(*r - STEP_M)
        }) {
            return r;
        }
        let least_reach = |raise: f64| {
            at(raise)
                .iter()
                .zip(&self.model.legs)
                .map(|(a, leg)| {
                    leg.reachable_x_range(a, margin)
                        .map_or(f64::NEG_INFINITY, |(lo, hi)| (a.x - lo).min(hi - a.x))
                })
                .fold(f64::INFINITY, f64::min)
        };
        let mut best = (least_reach(0.0), 0.0);
        for &raise in raises[1..].iter().filter(|r| clear_ok(**r)) {
            let reach = least_reach(raise);
            // Strictly better only: ties stay at the lower chassis.
            if reach > best.0 + 1e-6 {
                best = (reach, raise);
            }
        }
        best.1
    }

    /// Posture after a climb: the legs to their nominal depths, then the loads evened out (a
    /// four-wheel stance is statically indeterminate: a leg a few mm long carries more). They are
    /// evened out only after the chassis re-centres: before it, a 0.16 m climb tips over here.
    fn posture_adjust(&mut self, s: &proto::SensingState) -> [proto::LegCommand; 4] {
        let g = self.config.gait.clone();
        if self.stage == 0 {
            if self.now < self.until {
                return self.hold_all_rolling();
            }
            self.relocated_dx = [0.0; 4];
            self.targets = [None; 4];
            self.stage = 1;
            self.until = self.now + self.motion_time(self.recentre_shift.norm(), g.shift_speed_m_s);
        }
        if self.stage == 1 {
            if self.now < self.until {
                return self.shift_all(self.recentre_shift);
            }
            self.posture(s);
            return self.hold_all();
        }
        if self.stage == 2 {
            if self.now < self.until {
                return self.hold_all();
            }
            self.stage = 3;
            self.until = self.now + g.level_max_s;
            self.released_s = 0.0;
        }
        if self.stage == 3 {
            if let Some(cmds) = self.level_loads(s) {
                return cmds;
            }
            self.targets = [None; 4];
            self.stage = 4;
            let loads: [f64; 4] = std::array::from_fn(|i| self.load_n(s, LegId::ALL[i]));
            self.push_event(format!(
                "loads {:.1} {:.1} {:.1} {:.1} N",
                loads[0], loads[1], loads[2], loads[3]
            ));
        }
        self.drive_on();
        std::array::from_fn(|_| proto::LegCommand::Brake)
    }

    /// One step of evening out the four loads (`self.until` bounds it, `self.released_s`
    /// counts the time within the tolerance): the tips' commands, or `None` once every load
    /// has stayed within `gait.level_tolerance` of the mean for `gait.settle_s` or the time is
    /// up.
    fn level_loads(&mut self, s: &proto::SensingState) -> Option<[proto::LegCommand; 4]> {
        let g = &self.config.gait;
        let loads: [f64; 4] = std::array::from_fn(|i| self.load_n(s, LegId::ALL[i]));
        let mean = loads.iter().sum::<f64>() / 4.0;
        let worst = loads.iter().map(|f| (f - mean).abs()).fold(0.0, f64::max);
        let dt = self.dt_s;
        self.released_s = if worst <= g.level_tolerance * mean {
            self.released_s + dt
        } else {
            0.0
        };
        if self.released_s >= g.settle_s || self.now >= self.until {
            return None;
        }
        // A leg carrying more than its share draws its tip up, one carrying less pushes down;
        // the sum of the motions is zero, so the height stays.
        Some(std::array::from_fn(|i| {
            let vz = (g.level_gain_m_s_per_n * (loads[i] - mean))
                .clamp(-g.level_speed_m_s, g.level_speed_m_s);
            proto::LegCommand::TipVelocity {
                velocity_world_m_s: [0.0, 0.0, vz],
            }
        }))
    }

    fn drive_on(&mut self) {
        self.driven_m = 0.0;
        self.drive_start_travel_m = None;
        let g = &self.config.gait;
        self.targets = [None; 4];
        let n = self.legs_climbed();
        let leg = self.lifted.take();
        if n == 4 {
            let wr = g.drive_wheel_rad_s * self.model.wheel_radius_m;
            self.done_drive_until = Some(self.now + 0.2 / wr.max(1e-6));
            self.enter(Phase::Driving, "all four legs on the step; drive on");
        } else {
            let name = leg.map_or("a leg".to_string(), |l| l.to_string());
            // A leg that may climb next and pressed the face when the robot last stopped is
            // still there: driving would only push the robot round it (yaw) and lean the leg.
            let waiting = LegId::ALL
                .into_iter()
                .find(|l| self.may_detect(*l) && self.face_x[l.index()].is_some());
            if let Some(next) = waiting {
                let fx = self.face_fx[next.index()];
                self.lifted = Some(next);
                self.face_x = [None; 4];
                self.enter(
                    Phase::StepDetected,
                    format!(
                        "F_x = {fx:.1} N on {next} (at the face since the last stop; {name} climbed, {n} of 4); wheels stop"
                    ),
                );
                return;
            }
            self.enter(
                Phase::Driving,
                format!("{name} climbed ({n} of 4); drive on"),
            );
        }
    }

    fn status(&mut self, s: &proto::SensingState, header: proto::Header) -> proto::PlannerStatus {
        let support: Vec<[f64; 2]> = LegId::ALL
            .into_iter()
            .filter(|l| s.legs[l.index()].contact)
            .map(|l| {
                [
                    s.legs[l.index()].ankle_world_m[0],
                    s.legs[l.index()].ankle_world_m[1],
                ]
            })
            .collect();
        let pts: Vec<Point2<f64>> = support.iter().map(|p| Point2::new(p[0], p[1])).collect();
        let polygon = SupportPolygon::from_contacts(&pts).ok();
        let mos = match (s.cop_m, &polygon) {
            (Some(c), Some(poly)) => Some(poly.margin_of_stability(&Point2::new(c[0], c[1]))),
            _ => None,
        };
        // Published in order around the polygon (its convex hull, counter-clockwise); fewer
        // than three contacts, or collinear ones, as they are.
        let support = match &polygon {
            Some(poly) => poly.vertices().iter().map(|v| [v.x, v.y]).collect(),
            None => support,
        };
        let target = self.plan.as_ref().map(|p| {
            let c = p.optimised.cop_m;
            [c.x, c.y]
        });
        let mut status = proto::PlannerStatus {
            header,
            phase: self.phase,
            lifted_leg: self.lifted,
            legs_climbed: self.legs_climbed() as u8,
            support_polygon_m: support,
            target_cop_m: target,
            measured_cop_m: s.cop_m,
            mos_m: mos,
            event: None,
        };
        if let Some(e) = self.pending_event.take() {
            status.set_event(e);
        }
        status
    }
}
