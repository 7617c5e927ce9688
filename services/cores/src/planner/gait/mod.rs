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
pub use state::{GaitState, Hold, Landing, OverEdge, PlanMove, Posture, Reload, Shift, Unload};

mod climb;
mod drive;
mod land;
mod posture;
mod relocate;
mod shift;
mod state;
mod trim;
mod watch;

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
    /// The phase and the step of it the planner is at.
    state: GaitState,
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
    /// A safe hold on the drives' watchdog: the state it suspended and the sim time it began.
    suspended: Option<(GaitState, f64)>,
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
    state: GaitState,
    lifted: Option<LegId>,
    climbed: [bool; 4],
    targets: [Option<Point3<f64>>; 4],
    suspended: Option<GaitState>,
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
            state: GaitState::Idle,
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

    /// What changes when the planner begins a new motion (phase and step, lifted leg, legs
    /// climbed, the targets held): a snapshot is saved whenever this changes, before the
    /// commands of the new motion go out.
    pub fn motion_key(&self) -> MotionKey {
        MotionKey {
            state: self.state,
            lifted: self.lifted,
            climbed: self.climbed,
            targets: self.targets,
            suspended: self.suspended.map(|(p, _)| p),
        }
    }

    pub fn phase(&self) -> Phase {
        self.state.phase()
    }

    /// The leg lifted for its climb (or being lowered after a failure), if any.
    pub fn lifted(&self) -> Option<LegId> {
        self.lifted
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
        matches!(self.phase(), Phase::Done | Phase::Failed)
    }

    fn enter(&mut self, phase: Phase, note: impl Into<String>) {
        let note = note.into();
        if phase == Phase::StepDetected {
            self.plan_move_m = None;
        }
        self.state = GaitState::start(phase);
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
                self.phase()
            ));
        } else if stale && !holding && !matches!(self.phase(), Phase::Failed | Phase::Done) {
            self.note_event(format!(
                "no sensing state for {gap:.3} s (planner.input_stale_s = {} s): {} held \
                 through the gap and resumed where it stopped",
                self.config.planner.input_stale_s,
                self.phase()
            ));
        }
        self.watch_drives(s, sim_s);
        let limit = self.config.planner.max_tilt_deg;
        let (roll, pitch) = (s.roll_rad.to_degrees(), s.pitch_rad.to_degrees());
        if self.phase() != Phase::Failed && roll.abs().max(pitch.abs()) > limit {
            self.fail(format!(
                "the chassis tipped: roll {roll:+.2}°, pitch {pitch:+.2}° (IMU) beyond planner.max_tilt_deg = {limit}° in phase {}",
                self.phase()
            ));
        }
        self.guard(s);
        let cmds = self.commands(s);
        self.finish_step(s, cmds)
    }

    fn commands(&mut self, s: &proto::SensingState) -> [proto::LegCommand; 4] {
        let cmds = self.phase_commands(s);
        self.trim_loads(s, cmds)
    }

    fn phase_commands(&mut self, s: &proto::SensingState) -> [proto::LegCommand; 4] {
        match self.phase() {
            Phase::Idle => self.start(s),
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
                    if self.phase() != Phase::RelocatingSupport {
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
            phase: self.phase(),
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
