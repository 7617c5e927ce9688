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

use hwlv_protocol as proto;
use hwlv_sim::kinematics::{world_from_platform, JointAngles};
use hwlv_sim::{Config, LegId, RobotModel};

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

/// The time step of each leg-control step, from the sim times of the sensing states it answers:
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
                            &(w_from_p * v),
                            &force_w,
                            sensing.legs[i].contact,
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
                        &v_w,
                        &force_w,
                        sensing.legs[i].contact,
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
                        &v_w,
                        &face,
                        face.norm() > 1.0,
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

/// Eq. (7): a loaded wheel whose tip moves at `v_w` rolls at `|v| / r_w` in the direction of
/// `F × v` (about the axle); an unloaded wheel is braked.
#[allow(clippy::too_many_arguments)]
fn rolling_wheel(
    model: &RobotModel,
    leg: LegId,
    q: &JointAngles,
    v_w: &Vector3<f64>,
    force_w: &Vector3<f64>,
    contact: bool,
    roll: f64,
    pitch: f64,
) -> proto::WheelCommand {
    if !contact || v_w.norm() < 1e-9 || force_w.norm() < 1e-9 {
        return proto::WheelCommand::Brake;
    }
    // The wheel's forward-rolling axis is −z4 (the encoder's positive sense).
    let axle =
        -(hwlv_sim::sensor::world_from_sensor(model.leg(leg), q, roll, pitch) * Vector3::z());
    let direction = force_w.normalize().cross(v_w).dot(&axle).signum();
    proto::WheelCommand::Velocity {
        rad_s: direction * v_w.norm() / model.wheel_radius_m,
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    fn sensing(config: &Config) -> proto::SensingState {
        let m = RobotModel::from_config(config);
        let legs = std::array::from_fn(|i| proto::LegSensing {
            force_world_n: [0.0, 0.0, 17.0],
            ankle_platform_m: m.nominal_ankles()[i].coords.into(),
            ankle_world_m: m.nominal_ankles()[i].coords.into(),
            contact: true,
            ..Default::default()
        });
        proto::SensingState {
            header: proto::Header::new(proto::RobotId::new("t").unwrap(), 1, 0),
            legs,
            cop_m: None,
            roll_rad: 0.0,
            pitch_rad: 0.0,
            source_seq: 1,
            drives_holding: false,
        }
    }

    fn state(seq: u64) -> proto::SensingState {
        let mut s = sensing(&Config::default());
        s.header.seq = seq;
        s
    }

    fn commands_of(source_seq: u64, wheel_rad_s: f64) -> proto::LegCommands {
        proto::LegCommands {
            header: proto::Header::new(proto::RobotId::new("t").unwrap(), source_seq, 0),
            legs: std::array::from_fn(|_| proto::LegCommand::Drive { wheel_rad_s }),
            source_seq,
        }
    }

    #[test]
    fn each_state_takes_the_commands_of_the_state_before() {
        let mut p = CommandPairing::default();
        p.push_state(state(1));
        assert!(p.answerable().is_none(), "waits until the planner is up");
        p.push_commands(commands_of(1, 1.0));
        // The first state holds: no commands came before it.
        let (s, c) = p.answerable().unwrap();
        assert_eq!((s.header.seq, c), (1, Default::default()));
        p.push_state(state(2));
        p.push_state(state(3));
        let (s, c) = p.answerable().unwrap();
        assert_eq!(s.header.seq, 2);
        assert_eq!(c[0], proto::LegCommand::Drive { wheel_rad_s: 1.0 });
        assert!(
            p.answerable().is_none(),
            "waits for the commands of state 2"
        );
        p.push_commands(commands_of(2, 2.0));
        let (s, c) = p.answerable().unwrap();
        assert_eq!(s.header.seq, 3);
        assert_eq!(c[0], proto::LegCommand::Drive { wheel_rad_s: 2.0 });
        assert!(p.answerable().is_none());
    }

    #[test]
    fn without_the_planner_states_are_answered_at_once_and_the_posture_held() {
        let mut p = CommandPairing::default();
        p.push_state(state(1));
        p.push_commands(commands_of(1, 1.0));
        assert!(p.answer().is_some());
        // The planner is gone: states 2 and 3 are answered without its commands.
        p.push_state(state(2));
        p.push_state(state(3));
        assert_eq!(p.answer_holding().unwrap().header.seq, 2);
        assert_eq!(p.answer_holding().unwrap().header.seq, 3);
        assert!(p.answer_holding().is_none());
        // It is back and answers state 4 first: state 4 holds the posture on (the commands of
        // state 3 will never come), state 5 takes the commands of state 4.
        p.push_state(state(4));
        p.push_commands(commands_of(4, 4.0));
        let (s, c) = p.answer().unwrap();
        assert_eq!((s.header.seq, c), (4, None));
        p.push_state(state(5));
        let (s, c) = p.answer().unwrap();
        assert_eq!(s.header.seq, 5);
        assert_eq!(c.unwrap()[0], proto::LegCommand::Drive { wheel_rad_s: 4.0 });
    }

    #[test]
    fn a_gap_in_the_states_is_not_a_lost_command() {
        // Sequence numbers are the readings': reading 3 was lost before sensing, so there is no
        // state 3 and no commands of it. State 4 takes the commands of state 2, the one
        // answered before it, without waiting for the commands of a state that never was.
        let mut p = CommandPairing::default();
        p.push_state(state(1));
        p.push_commands(commands_of(1, 1.0));
        assert!(p.answerable().is_some());
        p.push_state(state(2));
        p.push_commands(commands_of(2, 2.0));
        assert_eq!(p.answerable().unwrap().0.header.seq, 2);
        p.push_state(state(4));
        let (s, c) = p.answerable().unwrap();
        assert_eq!(s.header.seq, 4);
        assert_eq!(c[0], proto::LegCommand::Drive { wheel_rad_s: 2.0 });
        assert_eq!(p.held(), 0);
    }

    #[test]
    fn a_state_whose_commands_were_lost_holds_the_last_ones() {
        // The planner came up after state 1: its first commands are those of state 2.
        let mut p = CommandPairing::default();
        p.push_state(state(1));
        p.push_state(state(2));
        p.push_commands(commands_of(2, 1.0));
        let (s, c) = p.answerable().unwrap();
        assert_eq!(
            (s.header.seq, c),
            (2, Default::default()),
            "state 1 is skipped"
        );
        // Later, the commands of states 2 and 3 are lost on the way; those of state 4 come.
        let mut p = CommandPairing::default();
        p.push_state(state(1));
        p.push_commands(commands_of(1, 1.0));
        p.answerable().unwrap();
        p.push_state(state(2));
        let (_, c) = p.answerable().unwrap();
        assert_eq!(c[0], proto::LegCommand::Drive { wheel_rad_s: 1.0 });
        p.push_state(state(3));
        p.push_state(state(4));
        p.push_state(state(5));
        assert!(p.answerable().is_none(), "the commands of 2 may still come");
        p.push_commands(commands_of(4, 4.0));
        for seq in [3, 4] {
            let (s, c) = p.answerable().unwrap();
            assert_eq!(s.header.seq, seq);
            assert_eq!(
                c[0],
                proto::LegCommand::Drive { wheel_rad_s: 1.0 },
                "state {seq} holds the commands of state 1"
            );
        }
        let (s, c) = p.answerable().unwrap();
        assert_eq!(s.header.seq, 5);
        assert_eq!(c[0], proto::LegCommand::Drive { wheel_rad_s: 4.0 });
        assert!(p.answerable().is_none());
        assert_eq!(p.held(), 2);
    }

    #[test]
    fn commands_gone_stale_hold_the_posture_until_they_come_again() {
        // 1 kHz states; commands stale after 10 ms.
        let at = |seq: u64| {
            let mut s = state(seq);
            s.header.sim_time_ns = seq * 1_000_000;
            s
        };
        let mut p = CommandPairing::with_stale(0.01);
        p.push_state(at(1));
        p.push_commands(commands_of(1, 1.0));
        p.answer().unwrap();
        p.push_state(at(2));
        assert_eq!(
            p.answer().unwrap().1.unwrap()[0],
            proto::LegCommand::Drive { wheel_rad_s: 1.0 }
        );
        // Lost commands (the commands of 30 come, those of 2..29 never did): the last ones are
        // carried on 10 ms past state 2, the last answered with its own; then the posture holds.
        for seq in 3..=30 {
            p.push_state(at(seq));
        }
        p.push_commands(commands_of(30, 3.0));
        let answers: Vec<_> = std::iter::from_fn(|| p.answer()).collect();
        assert_eq!(answers.len(), 28);
        for (s, c) in &answers {
            let held = s.header.seq <= 12;
            assert_eq!(c.is_some(), held, "state {}: {c:?}", s.header.seq);
        }
        assert_eq!((p.held(), p.stale_holds()), (10, 18));
        // Fresh commands again: state 31 takes those of 30.
        p.push_state(at(31));
        let (s, c) = p.answer().unwrap();
        assert_eq!(s.header.seq, 31);
        assert_eq!(c.unwrap()[0], proto::LegCommand::Drive { wheel_rad_s: 3.0 });

        // In realtime the plant does not wait: a state that waited 10 ms for its commands (newer
        // states came meanwhile, and no newer commands) is answered holding the posture.
        for seq in 32..=42 {
            p.push_state(at(seq));
        }
        assert!(p.answer().is_none(), "state 32 waited 10 ms");
        p.push_state(at(43));
        let (s, c) = p.answer().unwrap();
        assert_eq!((s.header.seq, c), (32, None));
        assert!(p.answer().is_none(), "state 33 has waited 10 ms");
        assert_eq!(p.stale_holds(), 19);
        // Without a bound (the default) the state waits on.
        let mut p = CommandPairing::default();
        p.push_state(at(1));
        p.push_commands(commands_of(1, 1.0));
        p.answer().unwrap();
        for seq in 2..=100 {
            p.push_state(at(seq));
        }
        p.answer().unwrap();
        assert!(p.answer().is_none());
    }

    #[test]
    fn a_barrier_settles_the_commands_that_never_came() {
        let at = |seq: u64| {
            let mut s = state(seq);
            s.header.sim_time_ns = seq * 1_000_000;
            s
        };
        let mut p = CommandPairing::default();
        p.push_state(at(1));
        p.push_commands(commands_of(1, 1.0));
        p.answerable().unwrap();
        // The commands of states 2 and 3 were lost, and no newer ones come (the planner's
        // answer to state 3 is lost too): without a barrier, state 3 would wait.
        p.push_state(at(2));
        p.answerable().unwrap();
        p.push_state(at(3));
        assert!(p.answerable().is_none());
        // A barrier of an older sim time settles nothing here.
        p.settle(2_000_000);
        assert!(p.answerable().is_none());
        p.settle(3_000_000);
        let (s, c) = p.answerable().unwrap();
        assert_eq!(s.header.seq, 3);
        assert_eq!(c[0], proto::LegCommand::Drive { wheel_rad_s: 1.0 }, "held");
        assert_eq!(p.held(), 1);
        // Before the planner is up, a settled state is skipped, not held.
        let mut p = CommandPairing::default();
        p.push_state(at(1));
        p.settle(1_000_000);
        assert!(p.answerable().is_none());
        p.push_state(at(2));
        p.push_commands(commands_of(2, 2.0));
        let (s, c) = p.answerable().unwrap();
        assert_eq!((s.header.seq, c), (2, Default::default()));
    }

    #[test]
    fn hold_keeps_the_nominal_posture() {
        let c = Config::default();
        let mut lc = LegControl::new(&c);
        let t = lc.step(&sensing(&c), &Default::default(), 0.001);
        let m = RobotModel::from_config(&c);
        for i in 0..4 {
            let q = JointAngles::from(t.legs[i].position_rad);
            assert!((q - m.legs[i].nominal).norm() < 1e-9);
            assert_eq!(t.legs[i].wheel, proto::WheelCommand::Brake);
        }
    }

    #[test]
    fn chassis_shift_moves_tips_by_minus_delta_once() {
        let c = Config::default();
        let mut lc = LegControl::new(&c);
        let s = sensing(&c);
        let shift = proto::LegCommand::ChassisShift {
            delta_world_m: [0.0, 0.05, 0.0],
            max_speed_m_s: 0.05,
        };
        let cmd: [proto::LegCommand; 4] = std::array::from_fn(|_| shift.clone());
        for _ in 0..3000 {
            lc.step(&s, &cmd, 0.001);
        }
        let m = RobotModel::from_config(&c);
        let tips = lc.commanded_tips().unwrap();
        for (tip, nominal) in tips.iter().zip(m.nominal_ankles()) {
            let moved = tip - nominal;
            assert!(
                (moved - Vector3::new(0.0, -0.05, 0.0)).norm() < 1e-6,
                "{moved}"
            );
        }
    }

    #[test]
    fn chassis_velocity_moves_tips_against_it_with_wheels_braked() {
        let c = Config::default();
        let mut lc = LegControl::new(&c);
        let s = sensing(&c);
        let v = proto::LegCommand::ChassisVelocity {
            velocity_world_m_s: [0.002, -0.004, 0.0],
        };
        let cmd: [proto::LegCommand; 4] = std::array::from_fn(|_| v.clone());
        for _ in 0..500 {
            let t = lc.step(&s, &cmd, 0.001);
            assert!(t.legs.iter().all(|l| l.wheel == proto::WheelCommand::Brake));
        }
        let m = RobotModel::from_config(&c);
        for (tip, nominal) in lc.commanded_tips().unwrap().iter().zip(m.nominal_ankles()) {
            let moved = tip - nominal;
            assert!(
                (moved - Vector3::new(-0.001, 0.002, 0.0)).norm() < 1e-9,
                "{moved}"
            );
        }
    }

    #[test]
    fn a_wheel_whose_tip_cannot_follow_along_the_ground_is_braked() {
        let c = Config::default();
        let mut lc = LegControl::new(&c);
        let s = sensing(&c);
        // Far ahead of the hip, out of reach: the tip stops at the edge of its workspace.
        let m = RobotModel::from_config(&c);
        let far = m.nominal_ankles()[0] + Vector3::new(1.0, 0.0, 0.0);
        let mut cmd: [proto::LegCommand; 4] = Default::default();
        cmd[0] = proto::LegCommand::TipPosition {
            target_platform_m: far.coords.into(),
            max_speed_m_s: 0.05,
        };
        let mut rolled = 0;
        for _ in 0..20_000 {
            let t = lc.step(&s, &cmd, 0.001);
            if matches!(t.legs[0].wheel, proto::WheelCommand::Velocity { .. }) {
                rolled += 1;
            }
        }
        // It rolled while the tip moved, and brakes once the tip can go no farther.
        assert!(rolled > 0);
        let t = lc.step(&s, &cmd, 0.001);
        assert_eq!(t.legs[0].wheel, proto::WheelCommand::Brake);
        assert!(lc.counts().unreachable > 0);
    }

    #[test]
    fn a_chassis_shift_held_by_the_drives_watchdog_resumes_to_the_same_goal() {
        let c = Config::default();
        let mut lc = LegControl::new(&c);
        let mut s = sensing(&c);
        let shift = proto::LegCommand::ChassisShift {
            delta_world_m: [0.0, 0.05, 0.0],
            max_speed_m_s: 0.05,
        };
        let cmd: [proto::LegCommand; 4] = std::array::from_fn(|_| shift.clone());
        let hold: [proto::LegCommand; 4] = Default::default();
        for _ in 0..500 {
            lc.step(&s, &cmd, 0.001);
        }
        let part = lc.commanded_tips().unwrap();
        // On hold (the planner sends Hold meanwhile): nothing moves, the wheels brake.
        s.drives_holding = true;
        for _ in 0..300 {
            let t = lc.step(&s, &hold, 0.001);
            assert!(t
                .legs
                .iter()
                .all(|l| l.velocity_rad_s == [0.0; 3] && l.wheel == proto::WheelCommand::Brake));
        }
        assert_eq!(lc.commanded_tips().unwrap(), part);
        // Resumed: the same shift goes on to its goal, not a new one from where it stopped.
        s.drives_holding = false;
        for _ in 0..3000 {
            lc.step(&s, &cmd, 0.001);
        }
        let m = RobotModel::from_config(&c);
        for (tip, nominal) in lc.commanded_tips().unwrap().iter().zip(m.nominal_ankles()) {
            let moved = tip - nominal;
            assert!(
                (moved - Vector3::new(0.0, -0.05, 0.0)).norm() < 1e-6,
                "{moved}"
            );
        }
    }

    #[test]
    fn relocating_a_stance_leg_rolls_its_wheel_by_eq_7() {
        let c = Config::default();
        let mut lc = LegControl::new(&c);
        let s = sensing(&c);
        let m = RobotModel::from_config(&c);
        let mut target = m.nominal_ankles()[2];
        target.x += 0.1;
        let mut cmds: [proto::LegCommand; 4] = Default::default();
        cmds[2] = proto::LegCommand::TipPosition {
            target_platform_m: target.coords.into(),
            max_speed_m_s: 0.05,
        };
        let mut t = lc.step(&s, &cmds, 0.001);
        for _ in 0..400 {
            t = lc.step(&s, &cmds, 0.001);
        }
        // Moving forward at 0.05 m/s on the ground: forward rolling at v / r_w (after the slew).
        match t.legs[2].wheel {
            proto::WheelCommand::Velocity { rad_s } => {
                assert!((rad_s - 0.05 / c.wheel.radius_m).abs() < 1e-9, "{rad_s}")
            }
            ref w => panic!("{w:?}"),
        }
    }

    #[test]
    fn republished_states_step_by_zero_and_move_nothing() {
        let c = Config::default();
        let tick = c.sim.time_step_s;
        let mut clock = StateClock::default();
        let mut lc = LegControl::new(&c);
        let drive: [proto::LegCommand; 4] =
            std::array::from_fn(|_| proto::LegCommand::Drive { wheel_rad_s: 2.0 });
        let wheel = |t: &proto::JointTargets| match t.legs[0].wheel {
            proto::WheelCommand::Velocity { rad_s } => rad_s,
            ref w => panic!("{w:?}"),
        };
        // The first state steps by a tick; fifty republications of it (sim time 0) step by 0.
        let s = state(0);
        assert_eq!(clock.dt(0, tick), tick);
        let first = wheel(&lc.step(&s, &drive, tick));
        assert!((first - c.control.wheel_accel_rad_s2 * tick).abs() < 1e-12);
        for k in 1..=50 {
            let dt = clock.dt(0, tick);
            assert_eq!(dt, 0.0);
            assert_eq!(wheel(&lc.step(&state(k), &drive, dt)), first);
        }
        // Sim time runs again: the next tick steps by a tick; an older state by zero.
        assert!((clock.dt(1_000_000, tick) - 0.001).abs() < 1e-15);
        assert_eq!(clock.dt(500_000, tick), 0.0);
        assert!((clock.dt(2_000_000, tick) - 0.001).abs() < 1e-15);
    }

    #[test]
    fn hybrid_force_law_is_eq_11() {
        let c = Config::default();
        let mut lc = LegControl::new(&c);
        let mut s = sensing(&c);
        s.legs[0].force_world_n = [-1.0, 0.0, 5.0];
        let mut cmds: [proto::LegCommand; 4] = Default::default();
        cmds[0] = proto::LegCommand::HybridForce {
            force_x_desired_n: -3.0,
            kp_m_s_per_n: 0.01,
            velocity_z_m_s: 0.02,
        };
        let before = lc.step(&s, &Default::default(), 0.001);
        let _ = before;
        let tip0 = lc.commanded_tips().unwrap()[0];
        lc.step(&s, &cmds, 0.001);
        let tip1 = lc.commanded_tips().unwrap()[0];
        let v = (tip1 - tip0) / 0.001;
        // v_x = 0.01 (−3 − (−1)) = −0.02 m/s (back, less push), v_z = +0.02 m/s.
        assert!(
            (v.x + 0.02).abs() < 1e-9 && (v.z - 0.02).abs() < 1e-9 && v.y.abs() < 1e-12,
            "{v}"
        );
    }

    #[test]
    fn non_finite_commands_are_refused() {
        let c = Config::default();
        let mut lc = LegControl::new(&c);
        let mut cmds: [proto::LegCommand; 4] = Default::default();
        cmds[1] = proto::LegCommand::TipVelocity {
            velocity_world_m_s: [f64::NAN, 0.0, 0.0],
        };
        let t = lc.step(&sensing(&c), &cmds, 0.001);
        assert_eq!(lc.counts().refused, 1);
        assert!(t
            .legs
            .iter()
            .all(|l| l.position_rad.iter().all(|q| q.is_finite())));
    }
}
