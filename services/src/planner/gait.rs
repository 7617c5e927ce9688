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
//! the support triangle (checked against `planner.min_mos_m` before lifting).
//!
//! The planner sees only the sensing state (forces, ankles from the encoders, contact flags, IMU
//! roll and pitch); it never reads the terrain or ground truth, and is never told the step height.

use nalgebra::{Point2, Point3, Vector3};

use hwlv_protocol as proto;
use hwlv_protocol::Phase;
use hwlv_sim::kinematics::JointAngles;
use hwlv_sim::{Config, LegId, RobotModel, SupportPolygon};

use super::support::{plan_support_with, SupportPlan};

/// One phase change, for the run's log.
#[derive(Clone, Debug, PartialEq)]
pub struct PhaseEvent {
    pub t_s: f64,
    pub leg: Option<LegId>,
    pub phase: Phase,
    pub note: String,
}

/// The gait planner core.
#[derive(Clone, Debug)]
pub struct GaitPlanner {
    config: Config,
    model: RobotModel,
    robot: proto::RobotId,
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
    pressed: bool,
    released_s: f64,
    /// Low-pass filtered F_x of the free leg, N.
    fx_filtered: f64,
    climb_start_z: f64,
    /// The free leg's ankle z in {P} while it still stood on the ground.
    ground_z: f64,
    step_heights_m: Vec<f64>,
    /// The step height each climbed leg measured at its touchdown.
    heights: [f64; 4],
    events: Vec<PhaseEvent>,
    pending_event: Option<String>,
    failure: Option<String>,
    done_drive_until: Option<f64>,
    /// Distance driven since the last leg climbed (or the start), by dead reckoning, m.
    driven_m: f64,
    /// How long each leg's step flag has been up while driving, s.
    flagged_s: [f64; 4],
    seq: u64,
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
            pressed: false,
            released_s: 0.0,
            fx_filtered: 0.0,
            climb_start_z: 0.0,
            ground_z: 0.0,
            step_heights_m: Vec::new(),
            heights: [0.0; 4],
            events: Vec::new(),
            pending_event: None,
            failure: None,
            done_drive_until: None,
            flagged_s: [0.0; 4],
            driven_m: 0.0,
            seq: 0,
        })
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

    /// `true` once the sequence has ended (done or failed).
    pub fn finished(&self) -> bool {
        matches!(self.phase, Phase::Done | Phase::Failed)
    }

    fn enter(&mut self, phase: Phase, note: impl Into<String>) {
        let note = note.into();
        if phase == Phase::Driving {
            self.flagged_s = [0.0; 4];
        }
        self.phase = phase;
        self.stage = 0;
        self.phase_t0 = self.now;
        self.events.push(PhaseEvent {
            t_s: self.now,
            leg: self.lifted,
            phase,
            note: note.clone(),
        });
        self.pending_event = Some(if note.is_empty() {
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
        std::array::from_fn(|i| {
            let a = Point3::from(s.legs[i].ankle_platform_m);
            self.model.legs[i]
                .inverse_or_nearest(&a, 0.0)
                .map(|x| x.angles)
                .unwrap_or(self.model.legs[i].nominal)
        })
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
        self.now = s.header.sim_time_ns as f64 * 1e-9;
        let g = self.config.gait.clone();
        let cmds: [proto::LegCommand; 4] = match self.phase {
            Phase::Idle => {
                self.enter(Phase::Driving, "drive at constant wheel speed");
                std::array::from_fn(|_| proto::LegCommand::Drive {
                    wheel_rad_s: g.drive_wheel_rad_s,
                })
            }
            Phase::Driving => self.driving(s),
            Phase::StepDetected => {
                if self.now - self.phase_t0 >= g.stop_s {
                    self.redistribute(s);
                }
                std::array::from_fn(|_| proto::LegCommand::Brake)
            }
            Phase::RelocatingSupport => {
                if self.now >= self.until {
                    self.lift_free_leg(s);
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
            Phase::Done | Phase::SafeHold => self.hold_all(),
            Phase::PostureAdjust => {
                if self.now >= self.until {
                    self.drive_on();
                    std::array::from_fn(|_| proto::LegCommand::Brake)
                } else {
                    self.hold_all()
                }
            }
            Phase::Redistributing => self.hold_all(),
        };
        self.seq += 1;
        let header = proto::Header::new(self.robot.clone(), self.seq, s.header.sim_time_ns);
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

    fn driving(&mut self, s: &proto::SensingState) -> [proto::LegCommand; 4] {
        let g = &self.config.gait;
        let drive: [proto::LegCommand; 4] = std::array::from_fn(|_| proto::LegCommand::Drive {
            wheel_rad_s: g.drive_wheel_rad_s,
        });
        // Dead reckoning of the distance driven (no sensor knows the absolute position).
        if self.phase == Phase::Driving {
            self.driven_m += (g.drive_wheel_rad_s * self.model.wheel_radius_m).abs()
                * self.config.sim.time_step_s;
        }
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
        // The flag must stay up for the hold time while the planner drives: forces left over
        // from the last manoeuvre, or the first spin-up, are not a step.
        let dt = self.config.sim.time_step_s;
        for l in LegId::ALL {
            let i = l.index();
            self.flagged_s[i] = if s.legs[i].step_detected {
                self.flagged_s[i] + dt
            } else {
                0.0
            };
        }
        let hold = self.config.detection.hold_s;
        // Front legs first, then the rear legs (section V): a rear leg cannot meet the step
        // before both front legs are on it, so its force then is not a step.
        let fronts_up = self.climbed[LegId::Leg1.index()] && self.climbed[LegId::Leg2.index()];
        let found = LegId::ALL.into_iter().find(|l| {
            !self.climbed[l.index()]
                && (l.is_front() || fronts_up)
                && self.flagged_s[l.index()] >= hold
        });
        if let Some(leg) = found {
            self.lifted = Some(leg);
            self.targets = [None; 4];
            let fx = s.legs[leg.index()].force_world_n[0];
            self.enter(
                Phase::StepDetected,
                format!("F_x = {fx:.1} N on {leg}; wheels stop"),
            );
            return std::array::from_fn(|_| proto::LegCommand::Brake);
        }
        drive
    }

    fn redistribute(&mut self, s: &proto::SensingState) {
        let Some(leg) = self.lifted else {
            return self.fail("no lifted leg".into());
        };
        self.enter(Phase::Redistributing, format!("optimise support for {leg}"));
        let angles = self.angles(s);
        // A support wheel that also presses the face stays where it is, or moves back.
        let threshold = self.config.detection.force_x_threshold_n;
        let max_x: [f64; 4] = std::array::from_fn(|i| {
            if s.legs[i].force_world_n[0] < -0.5 * threshold {
                s.legs[i].ankle_platform_m[0]
            } else {
                f64::INFINITY
            }
        });
        let plan = match plan_support_with(
            &self.config,
            &self.model,
            leg,
            self.config.planner.bounds,
            &angles,
            &max_x,
        ) {
            Ok(p) => p,
            Err(e) => return self.fail(format!("support plan for {leg}: {e}")),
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
        let note = format!(
            "D_pr {:.4} m, MoS {:.4} m, shift ({:+.4}, {:+.4}) m, push limit {:.1} N",
            plan.optimised.d_pr_m,
            plan.optimised.mos_m,
            plan.shift.shift_m.x,
            plan.shift.shift_m.y,
            plan.push.max_push_n
        );
        self.plan = Some(plan);
        self.until = self.now + self.motion_time(longest, self.config.gait.relocate_speed_m_s);
        self.enter(Phase::RelocatingSupport, note);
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

    fn lift_free_leg(&mut self, s: &proto::SensingState) {
        let Some(leg) = self.lifted else { return };
        // Safe to lift: the whole robot's CoG must be inside the three-leg support.
        let angles = self.angles(s);
        let (cog, _) = self.model.centre_of_gravity(&angles);
        let w = hwlv_sim::kinematics::world_from_platform(s.roll_rad, s.pitch_rad) * cog;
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
        if mos < self.config.planner.min_mos_m {
            return self.fail(format!(
                "{leg}: CoG only {mos:.3} m inside the support; not lifting"
            ));
        }
        // Support legs hold where leg control has them (braked); only the free leg moves.
        self.targets = [None; 4];
        let g = &self.config.gait;
        self.ground_z = Self::ankle(s, leg).z;
        let lifted = Self::ankle(s, leg) + Vector3::new(-g.back_off_m, 0.0, g.lift_clear_m);
        self.targets[leg.index()] = Some(lifted);
        self.until =
            self.now + self.motion_time(g.lift_clear_m.hypot(g.back_off_m), g.free_leg_speed_m_s);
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
        let fz = s.legs[leg.index()].force_world_n[2];
        if (fz + self.hanging_n).abs() > self.config.gait.unloaded_tolerance_n {
            self.fail(format!(
                "{leg} still loaded: F_z = {fz:.2} N, expected {:.2} N",
                -self.hanging_n
            ));
            return cmds;
        }
        let shift = self
            .plan
            .as_ref()
            .map(|p| p.shift.shift_m)
            .unwrap_or_default();
        self.until = self.now + self.motion_time(shift.norm(), self.config.gait.shift_speed_m_s);
        self.enter(
            Phase::ShiftingChassis,
            format!("{leg} unloaded: F_z = {fz:.2} N"),
        );
        cmds
    }

    fn shift_commands(&self, sign: f64, with_lifted: bool) -> [proto::LegCommand; 4] {
        let shift = self
            .plan
            .as_ref()
            .map(|p| p.shift.shift_m)
            .unwrap_or_default();
        let delta = [sign * shift.x, sign * shift.y, 0.0];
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

    fn shifting(&mut self, s: &proto::SensingState) -> [proto::LegCommand; 4] {
        // The free leg shifts with the others, in the air: it keeps its place over the ground,
        // so that it lands where it would stand once the chassis is back.
        let cmds = self.shift_commands(1.0, true);
        if self.now >= self.until {
            if let Some(leg) = self.lifted {
                self.climb_start_z = Self::ankle(s, leg).z;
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
        }
        cmds
    }

    fn climbing(&mut self, s: &proto::SensingState) -> [proto::LegCommand; 4] {
        let g = self.config.gait.clone();
        let Some(leg) = self.lifted else {
            return self.hold_all();
        };
        let dt = self.config.sim.time_step_s;
        let alpha = if g.force_filter_s > 0.0 {
            (dt / g.force_filter_s).min(1.0)
        } else {
            1.0
        };
        self.fx_filtered += alpha * (s.legs[leg.index()].force_world_n[0] - self.fx_filtered);
        let fx = self.fx_filtered;
        if fx < -2.0 * g.end_force_n {
            self.pressed = true;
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
        let g = self.model.leg(leg);
        let margin = self.config.planner.knee_margin_deg.to_radians();
        let mut lo = a.z;
        let mut hi = a.z + 0.4;
        if g.inverse(&Point3::new(a.x, a.y, hi), margin).is_ok() {
            return hi;
        }
        for _ in 0..40 {
            let mid = 0.5 * (lo + hi);
            if g.inverse(&Point3::new(a.x, a.y, mid), margin).is_ok() {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        lo - self.config.gait.over_rise_m
    }

    fn end_of_step(&mut self, s: &proto::SensingState) -> [proto::LegCommand; 4] {
        let g = self.config.gait.clone();
        let Some(leg) = self.lifted else {
            return self.hold_all();
        };
        if self.now >= self.until {
            if self.stage == 0 {
                self.stage = 1;
                let a = self.targets[leg.index()].unwrap_or_else(|| Self::ankle(s, leg));
                self.targets[leg.index()] = Some(a + Vector3::new(g.over_edge_m, 0.0, 0.0));
                self.until = self.now + self.motion_time(g.over_edge_m, g.free_leg_speed_m_s);
            } else {
                self.enter(Phase::Touchdown, format!("{leg} over the edge; lowering"));
            }
        }
        self.hold_all()
    }

    fn touchdown(&mut self, s: &proto::SensingState) -> [proto::LegCommand; 4] {
        let g = self.config.gait.clone();
        let Some(leg) = self.lifted else {
            return self.hold_all();
        };
        let a = Self::ankle(s, leg);
        let fz = s.legs[leg.index()].force_world_n[2] + self.hanging_n;
        let mut cmds = self.hold_all();
        if self.stage == 0 {
            // Landed on the tread (the wheel has passed the face: it rose clear and moved over).
            if fz > g.touchdown_force_n {
                let h = a.z - self.ground_z;
                self.step_heights_m.push(h);
                self.heights[leg.index()] = h;
                self.targets = [None; 4];
                self.stage = 1;
                self.until = self.now + g.settle_s;
                self.push_event(format!("touchdown of {leg}: the step is {h:.3} m high"));
                self.events.push(PhaseEvent {
                    t_s: self.now,
                    leg: Some(leg),
                    phase: Phase::Touchdown,
                    note: format!("touchdown, step {h:.3} m"),
                });
                return self.hold_all();
            }
            if a.z < self.ground_z - 0.02 {
                self.fail(format!("{leg}: no ground found below the edge"));
                return self.hold_all();
            }
            cmds[leg.index()] = proto::LegCommand::TipVelocity {
                velocity_world_m_s: [0.0, 0.0, -g.free_leg_speed_m_s],
            };
            return cmds;
        }
        if self.now >= self.until {
            let shift = self
                .plan
                .as_ref()
                .map(|p| p.shift.shift_m)
                .unwrap_or_default();
            self.until = self.now + self.motion_time(shift.norm(), g.shift_speed_m_s);
            self.enter(Phase::Reloading, "chassis and support legs back to nominal");
        }
        cmds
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
                    self.posture(s);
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
        let fz = s.legs[leg.index()].force_world_n[2] + self.hanging_n;
        match self.stage {
            0 if self.now >= self.until => self.stage = 1,
            1 if fz > g.touchdown_force_n => {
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
    /// chassis, plus the step height it measured if it stands on the step, so that the chassis
    /// is level at its nominal height over the ground (servo sag and the manoeuvres drift it).
    fn posture(&mut self, s: &proto::SensingState) {
        let g = self.config.gait.clone();
        let nominal = self.model.nominal_ankles();
        let mut longest: f64 = 0.0;
        for l in LegId::ALL {
            let i = l.index();
            let a = Self::ankle(s, l);
            let up = if self.climbed[i] {
                self.heights[i]
            } else {
                0.0
            };
            let target = Point3::new(a.x, a.y, nominal[i].z + up);
            longest = longest.max((target.z - a.z).abs());
            self.targets[i] = Some(target);
        }
        self.until = self.now + self.motion_time(longest, g.free_leg_speed_m_s);
        self.enter(Phase::PostureAdjust, "chassis level at nominal height");
    }

    fn drive_on(&mut self) {
        self.driven_m = 0.0;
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
        let mos = match (s.cop_m, SupportPolygon::from_contacts(&pts)) {
            (Some(c), Ok(poly)) => Some(poly.margin_of_stability(&Point2::new(c[0], c[1]))),
            _ => None,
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
