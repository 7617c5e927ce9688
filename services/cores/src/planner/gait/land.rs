//! Touchdown on the tread, the reload onto four wheels, and the hold after a failure.

use super::*;

impl GaitPlanner {
    pub(super) fn touchdown(&mut self, s: &proto::SensingState) -> [proto::LegCommand; 4] {
        let g = self.config.gait.clone();
        let Some(leg) = self.lifted else {
            return self.hold_all();
        };
        let a = Self::ankle(s, leg);
        let fz = self.load_n(s, leg);
        let mut cmds = self.hold_all();
        if self.state == Landing::Lowering.into() {
            // Landed on the tread (the wheel has passed the face: it rose clear and moved over).
            if fz > g.touchdown_force_n {
                self.land(s, leg, "");
                return self.hold_all();
            }
            // A leg that stops going down has reached the end of its reach and can press no
            // harder.
            if a.z < self.lowest.0 - 0.001 {
                self.lowest = (a.z, self.now);
            }
            let at_reach = self.now - self.lowest.1 > g.stall_s;
            if a.z < self.ground_z - 0.02 {
                self.fail(format!("{leg}: no ground found below the edge"));
                return self.hold_all();
            }
            if at_reach {
                // At the end of its reach above the tread, or touching it too lightly to carry:
                // lower the chassis on the support legs (their tips rise in {P}), up to
                // max_lower_m, until the wheel carries as a landing does (touchdown_force_n).
                // Where it does not, a wheel that touches has landed at the end of its reach
                // and one that does not found no ground.
                let until = *self.lowering_until.get_or_insert_with(|| {
                    self.now + g.max_lower_m / g.shift_speed_m_s + g.settle_s
                });
                if self.now >= until {
                    if fz > self.config.detection.contact_force_n {
                        self.land(s, leg, "at the end of its reach");
                        return self.hold_all();
                    }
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
    pub(super) fn over_support(s: &proto::SensingState, leg: LegId) -> Vector3<f64> {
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
    pub(super) fn land(&mut self, s: &proto::SensingState, leg: LegId, how: &str) {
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
        self.state = Landing::Landed.into();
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

    pub(super) fn reloading(&mut self, s: &proto::SensingState) -> [proto::LegCommand; 4] {
        let g = self.config.gait.clone();
        let Some(leg) = self.lifted else {
            return self.hold_all();
        };
        match self.state {
            GaitState::Reloading(Reload::ShiftingBack) => {
                if self.now >= self.until {
                    self.state = Reload::RollingBack.into();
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
    /// robot holds on four wheels; everything else holds where it is. A leg that stops going
    /// down over the support wheels without its wheel loaded is held up by something else (its
    /// shank on the step's edge): pressed on, it would lift the chassis off a support wheel, so
    /// it stops where it is and the robot holds on three.
    pub(super) fn failed_hold(&mut self, s: &proto::SensingState) -> [proto::LegCommand; 4] {
        let mut cmds = self.hold_all();
        let Some(leg) = self.lifted else { return cmds };
        let (stall_s, touchdown_n, speed) = {
            let g = &self.config.gait;
            (g.stall_s, g.touchdown_force_n, g.free_leg_speed_m_s)
        };
        let fz = self.load_n(s, leg);
        let a = Self::ankle(s, leg);
        // Over the support wheels, not in {P}: a leg pressing the chassis up still goes down
        // in {P}.
        let over = Self::over_support(s, leg).z;
        if self.state == Hold::Lowering.into() && over < self.lowest.0 - 0.001 {
            self.lowest = (over, self.now);
        }
        let stalled = self.now - self.lowest.1 > stall_s;
        let contact = self.config.detection.contact_force_n;
        match self.state {
            GaitState::Failed(Hold::Stopping) if self.now >= self.until => {
                self.state = Hold::Lowering.into();
                self.lowest = (f64::INFINITY, self.now);
            }
            GaitState::Failed(Hold::Lowering) if fz > touchdown_n || (stalled && fz > contact) => {
                self.state = Hold::Holding.into();
                self.targets[leg.index()] = None;
                cmds[leg.index()] = proto::LegCommand::Brake;
            }
            GaitState::Failed(Hold::Lowering) if stalled => {
                self.state = Hold::Holding.into();
                self.targets[leg.index()] = Some(a);
                cmds[leg.index()] = Self::tip_to(a, speed);
                // The climb's failure stays the run's reason.
                let why = self.failure.clone().unwrap_or_default();
                self.push_event(format!(
                    "{why} | {leg} stopped going down with its wheel unloaded ({fz:.1} N): \
                     something other than its wheel holds it; it stays where it is, the robot \
                     on three wheels"
                ));
            }
            GaitState::Failed(Hold::Lowering) => {
                cmds[leg.index()] = proto::LegCommand::TipVelocity {
                    velocity_world_m_s: [0.0, 0.0, -speed],
                };
            }
            _ => {}
        }
        cmds
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use crate::testing::standing;

    /// A planner that has just failed with `leg` in the air (a leg in the air reads about minus
    /// its hanging weight), past its stop: lowering it.
    fn failed_with_in_the_air(leg: LegId) -> (GaitPlanner, proto::SensingState) {
        let mut planner = GaitPlanner::new(&Config::default()).unwrap();
        let mut s = standing(&planner.model);
        s.legs[leg.index()].contact = false;
        s.legs[leg.index()].force_world_n = [0.0, 0.0, -planner.hanging_n];
        planner.lifted = Some(leg);
        planner.state = GaitState::Failed(Hold::Stopping);
        planner.failed_hold(&s);
        (planner, s)
    }

    #[test]
    fn after_a_failure_the_free_leg_goes_down_until_it_carries_and_then_everything_holds() {
        let leg = LegId::Leg2;
        let (mut planner, mut s) = failed_with_in_the_air(leg);
        assert_eq!(planner.state, Hold::Lowering.into());
        let cmds = planner.failed_hold(&s);
        assert!(
            matches!(cmds[leg.index()], proto::LegCommand::TipVelocity { velocity_world_m_s } if velocity_world_m_s[2] < 0.0),
            "{cmds:?}"
        );
        // Touched down: the wheel carries, and every leg holds where it is.
        s.legs[leg.index()].contact = true;
        s.legs[leg.index()].force_world_n = [0.0, 0.0, 20.0];
        let cmds = planner.failed_hold(&s);
        assert_eq!(planner.state, Hold::Holding.into());
        assert!(
            cmds.iter()
                .all(|c| !matches!(c, proto::LegCommand::TipVelocity { .. })),
            "{cmds:?}"
        );
    }

    #[test]
    fn after_a_failure_a_free_leg_held_up_by_something_else_than_its_wheel_stops_where_it_is() {
        let leg = LegId::Leg4;
        let (mut planner, s) = failed_with_in_the_air(leg);
        // Its shank rests on the edge: the leg goes no lower over the support wheels, and its
        // wheel carries nothing.
        let dt = 0.01;
        let mut t = 0.0;
        let mut cmds = planner.failed_hold(&s);
        while planner.state == Hold::Lowering.into() && t < 1.0 {
            t += dt;
            planner.now += dt;
            cmds = planner.failed_hold(&s);
        }
        assert_eq!(
            planner.state,
            Hold::Holding.into(),
            "still lowering after {t:.2} s"
        );
        assert!(
            t <= planner.config.gait.stall_s + 2.0 * dt,
            "stopped after {t:.2} s"
        );
        let a = s.legs[leg.index()].ankle_platform_m;
        assert!(
            matches!(cmds[leg.index()], proto::LegCommand::TipPosition { target_platform_m, .. } if target_platform_m == a),
            "{cmds:?}"
        );
        // It holds there, and the support legs stay braked.
        let cmds = planner.failed_hold(&s);
        assert!(matches!(
            cmds[leg.index()],
            proto::LegCommand::TipPosition { .. }
        ));
        assert!(LegId::ALL
            .into_iter()
            .filter(|l| *l != leg)
            .all(|l| cmds[l.index()] == proto::LegCommand::Brake));
        let event = planner.pending_event.clone().unwrap_or_default();
        assert!(event.contains("something other than its wheel"), "{event}");
    }
}
