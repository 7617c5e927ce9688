//! The leg control core: tip-space commands from the planner → joint servo targets and wheel
//! commands (section IV, the middle control level).
//!
//! Each leg keeps a *commanded* tip position in {P}. Commands move it: towards a target at a
//! capped speed (tip position control by velocity from the position error), at a velocity in {W}
//! (eq. 4-5, with the IMU's roll and pitch), by the hybrid force law of eq. (11) for climbing, or
//! by −Δ for a chassis shift with the wheel locked, or at −v for a chassis moving at v over its
//! locked wheels. Joint targets follow by inverse kinematics of
//! the commanded tip, with the joint-rate feed-forward `θ̇ = J⁺ v` from the damped pseudo-inverse
//! of the Jacobian. A stance leg whose tip moves along the ground turns its wheel by eq. (7):
//! `|ω| = |v| / r_w`, direction of `F × v`.
//!
//! A command repeated with the same parameters continues the motion it started (the planner
//! sends its commands every tick); a changed command starts anew from where the tip is.

use nalgebra::{Matrix3, Point3, Vector3};

use hwlv_model::kinematics::{world_from_platform, JointAngles};
use hwlv_model::{Config, LegId, RobotModel};
use hwlv_protocol as proto;

/// One leg's controller state.
#[derive(Clone, Debug, serde::Serialize, serde::Deserialize)]
struct LegState {
    /// Commanded tip in {P}.
    tip_m: Point3<f64>,
    /// The command being executed and, for a chassis shift, its goal in {P}.
    command: proto::LegCommand,
    goal_m: Option<Point3<f64>>,
    /// Last joint targets (held when a target is unreachable).
    angles: JointAngles,
    /// The wheel rate last sent (slewed towards the command), rad/s.
    wheel_rad_s: f64,
    /// The commanded tip velocity of the last step, in {P}.
    velocity_p: Vector3<f64>,
}

/// Why leg control could not follow a command.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct LegControlCounts {
    /// Tip targets that inverse kinematics could not reach (the leg held or stretched).
    pub unreachable: u64,
    /// Commands with non-finite parameters, ignored.
    pub refused: u64,
}

/// What leg control's checkpoint watches ([`LegControl::motion_key`]): each leg's kind of
/// command and its goal.
pub type LegMotionKey = Vec<(std::mem::Discriminant<proto::LegCommand>, Option<[f64; 3]>)>;

/// Which planner commands leg control answers each sensing state with: state k takes the
/// commands the planner computed from state k−1, so that the planner works beside leg control,
/// off the loop's critical path (plant → sensing → leg control → plant). The first state has no
/// commands before it: the legs hold, once the planner has answered that state (it is up).
/// Commands come in the order of their states; once newer ones have arrived, those the oldest
/// waiting state needs were lost, and that state is answered with the commands of the state
/// answered before it (held, as a servo loop holds its last set-point when one is late; counted
/// by [`CommandPairing::held`]).
/// In lockstep a barrier that has come by both ways (from sensing, and through the planner)
/// tells the same without newer commands: every command for the states up to its sim time has
/// arrived or never will ([`CommandPairing::settle`]). Which states are answered with which
/// commands depends only on which messages arrived, never on when, so a lockstep run with lost
/// commands is reproducible.
///
/// Commands go stale ([`CommandPairing::with_stale`], `control.command_stale_s`): held commands
/// are carried on for at most that long after the last state answered with its own, and a state
/// that has waited that long for its commands (newer states came meanwhile: in realtime the
/// plant does not wait) is answered without them. Either way leg control then holds the posture
/// ([`LegControl::hold`]) until commands come again; it answers states that much behind the
/// newest meanwhile (holding targets; the drives' watchdog, longer, does not trip). Whether a
/// state is answered so depends on sim times and on which messages came, so lockstep runs stay
/// reproducible.
#[derive(Clone, Debug, Default)]
pub struct CommandPairing {
    states: std::collections::BTreeMap<u64, proto::SensingState>,
    commands: std::collections::BTreeMap<u64, [proto::LegCommand; 4]>,
    /// The commands of the last state answered (`None` before the first; `Some(None)` when it
    /// was answered without the planner, holding the posture), and its sequence number.
    last: Option<Option<[proto::LegCommand; 4]>>,
    last_seq: u64,
    held: u64,
    /// Sim time through which every command that will come has come.
    settled_ns: Option<u64>,
    /// How long commands may be missing before the posture is held, ns (`None`: never).
    stale_ns: Option<u64>,
    /// Sim time of the last state answered with its own commands.
    fresh_ns: Option<u64>,
    stale_holds: u64,
}

impl CommandPairing {
    /// A pairing whose commands go stale after `stale_s` of sim time without them.
    pub fn with_stale(stale_s: f64) -> CommandPairing {
        CommandPairing {
            stale_ns: Some((stale_s * 1e9).round() as u64),
            ..Default::default()
        }
    }

    /// A fresh sensing state (already filtered by sequence number).
    pub fn push_state(&mut self, s: proto::SensingState) {
        self.states.insert(s.header.seq, s);
    }

    /// Fresh planner commands (already filtered by sequence number).
    pub fn push_commands(&mut self, c: proto::LegCommands) {
        self.commands.insert(c.source_seq, c.legs);
    }

    /// Every command for the states up to sim time `through_ns` that was going to arrive has
    /// arrived (a lockstep barrier came by both ways).
    pub fn settle(&mut self, through_ns: u64) {
        self.settled_ns = Some(self.settled_ns.map_or(through_ns, |t| t.max(through_ns)));
    }

    /// States answered with held commands, because theirs were lost.
    pub fn held(&self) -> u64 {
        self.held
    }

    /// States answered by holding the posture because commands went stale.
    pub fn stale_holds(&self) -> u64 {
        self.stale_holds
    }

    /// The oldest state, to be answered without the planner (it is gone): leg control holds
    /// the posture, and holds it on when the planner's commands come again until theirs pair.
    pub fn answer_holding(&mut self) -> Option<proto::SensingState> {
        let (&seq, _) = self.states.iter().next()?;
        let state = self.states.remove(&seq)?;
        self.last = Some(None);
        self.last_seq = seq;
        self.commands.retain(|k, _| *k >= seq);
        Some(state)
    }

    /// The oldest state that can be answered now, with its commands; `None` until one can.
    /// Commands held through the planner's absence ([`CommandPairing::answer`]) are `Hold`.
    pub fn answerable(&mut self) -> Option<(proto::SensingState, [proto::LegCommand; 4])> {
        self.answer().map(|(s, c)| (s, c.unwrap_or_default()))
    }

    /// The oldest state that can be answered now, with its commands, or `None` for commands
    /// when the posture is to be held without them ([`LegControl::hold`]): the planner was
    /// gone and the commands of the state before are not there. `None` until one can.
    pub fn answer(&mut self) -> Option<(proto::SensingState, Option<[proto::LegCommand; 4]>)> {
        loop {
            let (&seq, state) = self.states.iter().next()?;
            // The commands of states up to k will never come: newer ones came (they come in
            // order), or a barrier past this state did.
            let settled = self
                .settled_ns
                .is_some_and(|t| t >= state.header.sim_time_ns);
            let later = |k: u64| settled || self.commands.keys().any(|c| *c > k);
            let t = state.header.sim_time_ns;
            let newest = self
                .states
                .last_key_value()
                .map_or(t, |(_, s)| s.header.sim_time_ns);
            let beyond = |since: u64| self.stale_ns.is_some_and(|b| t.saturating_sub(since) > b);
            // Held commands carried on too long, or this state waited too long for its own.
            let too_long_held = self.fresh_ns.is_some_and(beyond);
            // (Only where no barrier ever came: a lockstep loop settles lost commands by its
            // barriers, and which states are there when this runs depends on timing.)
            let waited_too_long = self.settled_ns.is_none()
                && self.stale_ns.is_some_and(|b| newest.saturating_sub(t) > b);
            let cmds = match &self.last {
                // The first state holds, but only once the planner has answered that very
                // state: then it is up, and the next ones will come. A state from before the
                // planner came up is skipped.
                // (Held as without the planner: a restored leg control keeps its command.)
                None if self.commands.contains_key(&seq) => None,
                None if later(seq) => {
                    self.states.remove(&seq);
                    continue;
                }
                None => return None,
                // A state takes the commands of the state answered before it, or, once they are
                // known lost, the ones held. (Sequence numbers are the readings': a reading lost
                // on its way to sensing leaves a gap, which is not a lost command.)
                Some(last) => match self.commands.get(&self.last_seq) {
                    Some(found) => {
                        self.fresh_ns = Some(t);
                        Some(found.clone())
                    }
                    None if later(self.last_seq) && !too_long_held => {
                        self.held += 1;
                        last.clone()
                    }
                    None if later(self.last_seq) || waited_too_long => {
                        self.stale_holds += 1;
                        None
                    }
                    None => return None,
                },
            };
            self.last = Some(cmds.clone());
            self.last_seq = seq;
            let state = self.states.remove(&seq)?;
            self.commands.retain(|k, _| *k >= seq);
            return Some((state, cmds));
        }
    }
}

/// Leg control's join of the lockstep barriers that reach it by its two ways, from sensing and
/// through the planner: a barrier has passed when it has come by both, and then every state and
/// every command made from readings up to its sim time has arrived or never will.
#[derive(Clone, Debug, Default)]
pub struct BarrierJoin {
    states: Option<proto::Barrier>,
    commands: Option<proto::Barrier>,
    passed_ns: Option<u64>,
}

impl BarrierJoin {
    /// A barrier on the sensing state's key.
    pub fn from_states(&mut self, b: proto::Barrier) {
        keep_newest(&mut self.states, b);
    }

    /// A barrier on the planner commands' key.
    pub fn from_commands(&mut self, b: proto::Barrier) {
        keep_newest(&mut self.commands, b);
    }

    /// The newest barrier that has come by both ways and was not taken before.
    pub fn take(&mut self) -> Option<proto::Barrier> {
        let (a, b) = (self.states.as_ref()?, self.commands.as_ref()?);
        let both = if a.header.sim_time_ns <= b.header.sim_time_ns {
            a
        } else {
            b
        };
        if self.passed_ns.is_some_and(|t| t >= both.header.sim_time_ns) {
            return None;
        }
        self.passed_ns = Some(both.header.sim_time_ns);
        Some(both.clone())
    }
}

fn keep_newest(slot: &mut Option<proto::Barrier>, b: proto::Barrier) {
    if slot
        .as_ref()
        .is_none_or(|s| s.header.sim_time_ns < b.header.sim_time_ns)
    {
        *slot = Some(b);
    }
}

/// The time step of each leg control step, from the sim times of the sensing states it answers:
/// the first steps by one plant tick (as in the direct loop), each later one by the sim time
/// since the newest state before it (an older one by zero). A state the plant republished at
/// start-up (the same sim time under the next sequence number) steps by zero and moves nothing,
/// so a slow start-up cannot spin the wheels up or move a tip before sim time runs.
#[derive(Clone, Copy, Debug, Default)]
pub struct StateClock {
    last_ns: Option<u64>,
}

impl StateClock {
    /// The step for a state at `sim_time_ns`; `tick_s` is the plant's time step.
    pub fn dt(&mut self, sim_time_ns: u64, tick_s: f64) -> f64 {
        match self.last_ns {
            None => {
                self.last_ns = Some(sim_time_ns);
                tick_s
            }
            Some(t) => {
                self.last_ns = Some(t.max(sim_time_ns));
                sim_time_ns.saturating_sub(t) as f64 * 1e-9
            }
        }
    }
}

/// The leg control core.
#[derive(Clone, Debug)]
pub struct LegControl {
    model: RobotModel,
    gain_per_s: f64,
    max_speed: f64,
    damping_m: f64,
    wheel_accel: f64,
    /// Weight hanging below a linear spring (wheel and slider), N.
    hanging_n: f64,
    legs: Option<[LegState; 4]>,
    counts: LegControlCounts,
}

fn finite(v: &[f64]) -> bool {
    v.iter().all(|x| x.is_finite())
}

fn command_is_finite(c: &proto::LegCommand) -> bool {
    use proto::LegCommand as C;
    match c {
        C::Hold | C::Brake | C::Coast => true,
        C::TipPosition {
            target_platform_m,
            max_speed_m_s,
        } => finite(target_platform_m) && max_speed_m_s.is_finite() && *max_speed_m_s >= 0.0,
        C::TipVelocity { velocity_world_m_s } | C::ChassisVelocity { velocity_world_m_s } => {
            finite(velocity_world_m_s)
        }
        C::HybridForce {
            force_x_desired_n,
            kp_m_s_per_n,
            velocity_z_m_s,
        } => finite(&[*force_x_desired_n, *kp_m_s_per_n, *velocity_z_m_s]),
        C::ChassisShift {
            delta_world_m,
            max_speed_m_s,
        } => finite(delta_world_m) && max_speed_m_s.is_finite() && *max_speed_m_s >= 0.0,
        C::Drive { wheel_rad_s } => wheel_rad_s.is_finite(),
    }
}

impl LegControl {
    pub fn new(config: &Config) -> LegControl {
        let model = RobotModel::from_config(config);
        let hanging_n = model.hanging_weight_n();
        LegControl {
            hanging_n,
            model,
            gain_per_s: config.control.tip_gain_per_s,
            max_speed: config.control.max_tip_speed_m_s,
            damping_m: config.control.jacobian_damping_m,
            wheel_accel: config.control.wheel_accel_rad_s2,
            legs: None,
            counts: LegControlCounts::default(),
        }
    }

    pub fn counts(&self) -> LegControlCounts {
        self.counts
    }

    /// The commanded tip of each leg in {P} (after the first step).
    pub fn commanded_tips(&self) -> Option<[Point3<f64>; 4]> {
        self.legs.as_ref().map(|l| l.each_ref().map(|s| s.tip_m))
    }

    /// Its state as JSON (each leg's commanded tip, command and goal, joint targets, wheel
    /// rate), to save and [`LegControl::restore`] after a restart: the drives hold the last
    /// targets while it is down, and a restored leg control goes on from them, where one
    /// started afresh would take the sagging measured posture for its targets.
    pub fn snapshot(&self) -> String {
        serde_json::to_string(&self.legs).unwrap_or_else(|e| unreachable!("plain data: {e}"))
    }

    /// Leg control under `config`, resumed from a [`LegControl::snapshot`].
    pub fn restore(config: &Config, snapshot: &str) -> Result<LegControl, serde_json::Error> {
        let mut c = LegControl::new(config);
        c.legs = serde_json::from_str(snapshot)?;
        Ok(c)
    }

    /// What changes when a leg begins a new motion (its kind of command and its goal): a
    /// snapshot is saved whenever this changes.
    pub fn motion_key(&self) -> LegMotionKey {
        self.legs.as_ref().map_or_else(Vec::new, |legs| {
            legs.iter()
                .map(|l| {
                    (
                        std::mem::discriminant(&l.command),
                        l.goal_m.map(|g| g.coords.into()),
                    )
                })
                .collect()
        })
    }

    /// One control step: the latest sensing state and the planner's commands for each leg in,
    /// joint targets out. `dt` is the sim time since the previous step.
    pub fn step(
        &mut self,
        sensing: &proto::SensingState,
        commands: &[proto::LegCommand; 4],
        dt: f64,
    ) -> proto::JointTargets {
        self.step_or_hold(sensing, Some(commands), dt)
    }

    /// A step without the planner (it is gone): every leg stays where its last targets left it,
    /// wheels braked, and keeps its command and goal, as on the drives' watchdog.
    pub fn hold(&mut self, sensing: &proto::SensingState, dt: f64) -> proto::JointTargets {
        self.step_or_hold(sensing, None, dt)
    }

    fn step_or_hold(
        &mut self,
        sensing: &proto::SensingState,
        commands: Option<&[proto::LegCommand; 4]>,
        dt: f64,
    ) -> proto::JointTargets {
        let model = &self.model;
        let legs = self.legs.get_or_insert_with(|| {
            // Start from where the encoders say the tips are.
            std::array::from_fn(|i| {
                let tip = Point3::from(sensing.legs[i].ankle_platform_m);
                LegState {
                    tip_m: tip,
                    command: proto::LegCommand::Hold,
                    goal_m: None,
                    angles: model.legs[i]
                        .inverse_or_nearest(&tip, 0.0)
                        .map(|s| s.angles)
                        .unwrap_or(model.legs[i].nominal),
                    wheel_rad_s: 0.0,
                    velocity_p: Vector3::zeros(),
                }
            })
        });
        let w_from_p = world_from_platform(sensing.roll_rad, sensing.pitch_rad);
        let p_from_w = w_from_p.inverse();
        let mut out: [proto::LegJointTarget; 4] = Default::default();
        for leg in LegId::ALL {
            let i = leg.index();
            let st = &mut legs[i];
            let Some(commands) = commands.filter(|_| !sensing.drives_holding) else {
                // The drives hold on their watchdog (targets stopped reaching them), or the
                // planner is gone: the leg stays where its last targets left it, wheel braked,
                // and keeps its command and goal, to go on with them when the planner resumes
                // it (a chassis shift resumed is not measured anew from where it stopped).
                st.velocity_p = Vector3::zeros();
                st.wheel_rad_s = 0.0;
                out[i] = proto::LegJointTarget {
                    position_rad: st.angles.into(),
                    velocity_rad_s: [0.0; 3],
                    wheel: proto::WheelCommand::Brake,
                };
                continue;
            };
            let mut cmd = commands[i].clone();
            if !command_is_finite(&cmd) {
                self.counts.refused += 1;
                cmd = st.command.clone();
            }
            let fresh = cmd != st.command;
            if fresh {
                st.goal_m = match &cmd {
                    proto::LegCommand::ChassisShift { delta_world_m, .. } => {
                        Some(st.tip_m - p_from_w * Vector3::from(*delta_world_m))
                    }
                    proto::LegCommand::TipPosition {
                        target_platform_m, ..
                    } => Some(Point3::from(*target_platform_m)),
                    _ => None,
                };
                st.command = cmd.clone();
            }
            let force_w = Vector3::from(sensing.legs[i].force_world_n);
            // Tip velocity in {P} for this step, and the wheel command.
            let (v_p, wheel) = match &cmd {
                proto::LegCommand::Hold | proto::LegCommand::Brake => {
                    (Vector3::zeros(), proto::WheelCommand::Brake)
                }
                proto::LegCommand::Coast => (Vector3::zeros(), proto::WheelCommand::Free),
                proto::LegCommand::ChassisVelocity { velocity_world_m_s } => {
                    let v_w = cap(Vector3::from(*velocity_world_m_s), self.max_speed);
                    (-(p_from_w * v_w), proto::WheelCommand::Brake)
                }
                proto::LegCommand::Drive { wheel_rad_s } => (
                    Vector3::zeros(),
                    proto::WheelCommand::Velocity {
                        rad_s: *wheel_rad_s,
                    },
                ),
                proto::LegCommand::TipPosition { max_speed_m_s, .. }
                | proto::LegCommand::ChassisShift { max_speed_m_s, .. } => {
                    let goal = st.goal_m.unwrap_or(st.tip_m);
                    let v = approach(
                        &st.tip_m,
                        &goal,
                        &st.velocity_p,
                        self.gain_per_s,
                        max_speed_m_s.min(self.max_speed),
                        self.wheel_accel * model.wheel_radius_m,
                        dt,
                    );
                    let wheel = if matches!(cmd, proto::LegCommand::ChassisShift { .. }) {
                        proto::WheelCommand::Brake
                    } else {
                        rolling_wheel(
                            model,
                            leg,
                            &st.angles,
                            &Rolling {
                                v_w: w_from_p * v,
                                normal_w: Vector3::z(),
                                contact: sensing.legs[i].contact,
                            },
                            sensing.roll_rad,
                            sensing.pitch_rad,
                        )
                    };
                    (v, wheel)
                }
                proto::LegCommand::TipVelocity { velocity_world_m_s } => {
                    let v_w = cap(Vector3::from(*velocity_world_m_s), self.max_speed);
                    let wheel = rolling_wheel(
                        model,
                        leg,
                        &st.angles,
                        &Rolling {
                            v_w,
                            normal_w: Vector3::z(),
                            contact: sensing.legs[i].contact,
                        },
                        sensing.roll_rad,
                        sensing.pitch_rad,
                    );
                    (p_from_w * v_w, wheel)
                }
                proto::LegCommand::HybridForce {
                    force_x_desired_n,
                    kp_m_s_per_n,
                    velocity_z_m_s,
                } => {
                    // Eq. (11): v_x = kp (f_x,desired − f_x), v_y = 0, v_z = v_z,desired, in {W}.
                    let v_w = cap(
                        Vector3::new(
                            kp_m_s_per_n * (force_x_desired_n - force_w.x),
                            0.0,
                            *velocity_z_m_s,
                        ),
                        self.max_speed,
                    );
                    // The wheel rolls up the face by eq. (7), with the face's reaction (the
                    // sensed force less the weight hanging below the spring) as F.
                    let face = force_w + Vector3::new(0.0, 0.0, self.hanging_n);
                    let wheel = rolling_wheel(
                        model,
                        leg,
                        &st.angles,
                        &Rolling {
                            v_w,
                            normal_w: face,
                            contact: face.norm() > 1.0,
                        },
                        sensing.roll_rad,
                        sensing.pitch_rad,
                    );
                    (p_from_w * v_w, wheel)
                }
            };
            st.velocity_p = v_p;
            let next = st.tip_m + v_p * dt;
            let mut wheel = wheel;
            match model.leg(leg).inverse(&next, 0.0) {
                Ok(sol) => {
                    st.tip_m = next;
                    st.angles = sol.angles;
                }
                Err(_) => {
                    // Out of reach: move along each axis only as far as the leg reaches, never
                    // sideways along the edge of the workspace (a leg lowered beyond its reach
                    // would otherwise slide back towards its hip: off a step, onto a face).
                    self.counts.unreachable += 1;
                    let before = st.tip_m;
                    for axis in 0..3 {
                        let mut c = st.tip_m;
                        c[axis] = next[axis];
                        if let Ok(sol) = model.leg(leg).inverse(&c, 0.0) {
                            st.tip_m = c;
                            st.angles = sol.angles;
                        }
                    }
                    // A wheel rolls with its tip (eq. 7): where the tip could not follow along
                    // the ground, a rolling wheel would drive the chassis instead.
                    let made = st.tip_m - before;
                    if (made.x - v_p.x * dt).abs() > 0.5 * (v_p.x * dt).abs() {
                        if let proto::WheelCommand::Velocity { .. } = wheel {
                            wheel = proto::WheelCommand::Brake;
                        }
                    }
                }
            }
            // Slew the wheel rate; a brake acts at once.
            let wheel = match wheel {
                proto::WheelCommand::Velocity { rad_s } => {
                    let step = self.wheel_accel * dt;
                    st.wheel_rad_s += (rad_s - st.wheel_rad_s).clamp(-step, step);
                    proto::WheelCommand::Velocity {
                        rad_s: st.wheel_rad_s,
                    }
                }
                other => {
                    st.wheel_rad_s = 0.0;
                    other
                }
            };
            let qdot = damped_inverse(
                &model.leg(leg).jacobian_platform(&st.angles),
                self.damping_m,
            ) * v_p;
            out[i] = proto::LegJointTarget {
                position_rad: st.angles.into(),
                velocity_rad_s: qdot.into(),
                wheel,
            };
        }
        // The state's sequence number (the readings'): a restarted leg control goes on where the
        // last one stopped.
        proto::JointTargets {
            header: proto::Header::new(
                sensing.header.robot.clone(),
                sensing.header.seq,
                sensing.header.sim_time_ns,
            ),
            legs: out,
        }
    }
}

/// Velocity towards `goal`: gain × error, capped at `max_speed` and at the speed from which
/// `accel` still stops at the goal, changed from `v_now` by at most `accel · dt` (a wheel that
/// rolls with the tip can follow), never overshooting in one step.
fn approach(
    tip: &Point3<f64>,
    goal: &Point3<f64>,
    v_now: &Vector3<f64>,
    gain: f64,
    max_speed: f64,
    accel: f64,
    dt: f64,
) -> Vector3<f64> {
    let err = goal - tip;
    let dist = err.norm();
    let stop_speed = (2.0 * accel * dist).sqrt();
    let mut v = cap(err * gain, max_speed.min(stop_speed));
    if dt > 0.0 {
        let dv = cap(v - v_now, accel * dt);
        v = v_now + dv;
        if v.norm() * dt > dist {
            v = err / dt;
        }
    }
    v
}

fn cap(v: Vector3<f64>, max: f64) -> Vector3<f64> {
    let n = v.norm();
    if n > max && n > 0.0 {
        v * (max / n)
    } else {
        v
    }
}

/// `(JᵀJ + λ²I)⁻¹ Jᵀ`: the damped least-squares inverse, well-behaved near the knee singularity.
fn damped_inverse(j: &Matrix3<f64>, lambda: f64) -> Matrix3<f64> {
    let jt = j.transpose();
    (jt * j + Matrix3::identity() * (lambda * lambda))
        .try_inverse()
        .map(|m| m * jt)
        .unwrap_or_else(Matrix3::zeros)
}

/// How a loaded wheel's tip moves: what [`rolling_wheel`] turns into a wheel rate.
struct Rolling {
    /// The tip's velocity in {W}, m/s.
    v_w: Vector3<f64>,
    /// The contact surface's normal in {W}: up for a tread or the ground, the face's reaction
    /// for a wheel climbing a face.
    normal_w: Vector3<f64>,
    contact: bool,
}

/// Eq. (7), read for any direction of the tip's motion: a loaded wheel whose tip moves at `v`
/// rolls at `(n̂ × v)·axle / r_w`, the paper's `|v| / r_w` in the direction of `F × v` for a tip
/// moving along the surface, nothing for a tip moving along its normal (docs/paper.md §2.5).
/// An unloaded wheel, or one whose tip is still, is braked.
fn rolling_wheel(
    model: &RobotModel,
    leg: LegId,
    q: &JointAngles,
    r: &Rolling,
    roll: f64,
    pitch: f64,
) -> proto::WheelCommand {
    if !r.contact || r.v_w.norm() < 1e-9 || r.normal_w.norm() < 1e-9 {
        return proto::WheelCommand::Brake;
    }
    // The wheel's forward-rolling axis is −z4 (the encoder's positive sense).
    let axle =
        -(hwlv_model::sensor::world_from_sensor(model.leg(leg), q, roll, pitch) * Vector3::z());
    let ground = r.normal_w.normalize().cross(&r.v_w).dot(&axle) / model.wheel_radius_m;
    proto::WheelCommand::Velocity { rad_s: ground }
}

#[cfg(test)]
mod tests;
