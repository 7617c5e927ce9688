//! Driving up to the step, stopping when a leg senses it, and driving on after a climb.

use super::*;

impl GaitPlanner {
    /// The legs that may meet the step next: the front legs first, the rear legs once both
    /// front legs have climbed (a rear leg cannot meet the step before).
    pub(super) fn may_detect(&self, leg: LegId) -> bool {
        let fronts_up = self.climbed[LegId::Leg1.index()] && self.climbed[LegId::Leg2.index()];
        !self.climbed[leg.index()] && (leg.is_front() || fronts_up)
    }

    /// A planner that starts afresh (no saved state) drives only where the sensing state
    /// proves the robot stands on four wheels at one level: every wheel loaded and the ankles,
    /// levelled by the IMU, within `gait.min_step_m` of each other in height (what counts as a
    /// leg on a step). Until `gait.settle_s` after its start it waits for the wheels to load (the
    /// robot settling on its springs). Anything else is a robot mid-climb, whose phase it cannot
    /// know: it fails safe, lowering a leg that carries nothing to the ground, and holds.
    pub(super) fn start(&mut self, s: &proto::SensingState) -> [proto::LegCommand; 4] {
        let g = &self.config.gait;
        let brake = std::array::from_fn(|_| proto::LegCommand::Brake);
        let unloaded: Vec<LegId> = LegId::ALL
            .into_iter()
            .filter(|l| !s.legs[l.index()].contact)
            .collect();
        let z: [f64; 4] = std::array::from_fn(|i| s.legs[i].ankle_world_m[2]);
        let (lo, hi) = z
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), z| {
                (lo.min(*z), hi.max(*z))
            });
        let why = if !unloaded.is_empty() {
            if self.now - self.phase_t0 < g.settle_s {
                return brake;
            }
            let names: Vec<String> = unloaded.iter().map(LegId::to_string).collect();
            let verb = if names.len() == 1 { "carries" } else { "carry" };
            format!("{} {verb} no load", names.join(", "))
        } else if hi - lo > g.min_step_m {
            let raised: Vec<String> = LegId::ALL
                .into_iter()
                .filter(|l| z[l.index()] - lo > g.min_step_m)
                .map(|l| format!("{l} {:.3} m", z[l.index()] - lo))
                .collect();
            format!(
                "the ankles are not at one level ({} above the lowest; gait.min_step_m = {} m)",
                raised.join(", "),
                g.min_step_m
            )
        } else {
            let wheel_rad_s = g.drive_wheel_rad_s;
            self.enter(Phase::Driving, "drive at constant wheel speed");
            return std::array::from_fn(|_| proto::LegCommand::Drive { wheel_rad_s });
        };
        if let [leg] = unloaded[..] {
            self.lifted = Some(leg);
        }
        self.fail(format!(
            "started without a saved state while the robot does not stand on four wheels at one \
             level: {why}; a climb cannot be resumed without its state, and the robot holds"
        ));
        self.hold_all()
    }

    pub(super) fn driving(&mut self, s: &proto::SensingState) -> [proto::LegCommand; 4] {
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
    pub(super) fn stop_and_relax(&mut self, s: &proto::SensingState) -> [proto::LegCommand; 4] {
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
    pub(super) fn relaxing(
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

    pub(super) fn drive_on(&mut self) {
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
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use crate::testing::standing;

    fn at(mut s: proto::SensingState, t_s: f64) -> proto::SensingState {
        s.header.sim_time_ns = (t_s * 1e9) as u64;
        s
    }

    #[test]
    fn a_fresh_planner_drives_from_four_wheels_at_one_level() {
        let mut planner = GaitPlanner::new(&Config::default()).unwrap();
        let s = standing(&planner.model);
        planner.step(&at(s, 0.0));
        assert_eq!(planner.phase(), Phase::Driving);
    }

    #[test]
    fn a_fresh_planner_waits_for_the_wheels_to_load_then_fails_safe_without_them() {
        let mut planner = GaitPlanner::new(&Config::default()).unwrap();
        let mut s = standing(&planner.model);
        s.legs[2].contact = false;
        let settle = planner.config.gait.settle_s;
        let tick = planner.config.sim.time_step_s;
        let mut t = 0.0;
        while t < 0.9 * settle {
            let (cmds, _) = planner.step(&at(s.clone(), t));
            assert_eq!(planner.phase(), Phase::Idle);
            assert!(cmds.legs.iter().all(|c| *c == proto::LegCommand::Brake));
            t += tick;
        }
        while t < 1.1 * settle {
            planner.step(&at(s.clone(), t));
            t += tick;
        }
        assert_eq!(planner.phase(), Phase::Failed);
        let why = planner.failure.clone().unwrap();
        assert!(why.contains("leg3 carries no load"), "{why}");
        // The leg that carries nothing is lowered to the ground.
        assert_eq!(planner.lifted, Some(LegId::Leg3));
    }

    #[test]
    fn a_fresh_planner_mid_climb_fails_safe_and_holds_where_it_stands() {
        // Restarted without its state with both front wheels on a 0.08 m step: it cannot know
        // the climb's phase, so it neither drives nor moves a leg.
        let mut planner = GaitPlanner::new(&Config::default()).unwrap();
        let mut s = standing(&planner.model);
        for l in [LegId::Leg1, LegId::Leg2] {
            s.legs[l.index()].ankle_world_m[2] += 0.08;
            s.legs[l.index()].ankle_platform_m[2] += 0.08;
        }
        let (cmds, _) = planner.step(&at(s, 50.0));
        assert_eq!(planner.phase(), Phase::Failed);
        let why = planner.failure.clone().unwrap();
        assert!(why.contains("leg1 0.080 m, leg2 0.080 m"), "{why}");
        assert!(
            cmds.legs.iter().all(|c| *c == proto::LegCommand::Brake),
            "{cmds:?}"
        );
        assert_eq!(planner.lifted, None);
    }

    #[test]
    fn the_front_legs_meet_the_step_first_and_the_rear_ones_once_both_have_climbed() {
        let mut planner = GaitPlanner::new(&Config::default()).unwrap();
        let may = |p: &GaitPlanner| LegId::ALL.map(|l| p.may_detect(l));
        assert_eq!(may(&planner), [true, true, false, false]);
        planner.climbed[LegId::Leg1.index()] = true;
        assert_eq!(may(&planner), [false, true, false, false]);
        planner.climbed[LegId::Leg2.index()] = true;
        assert_eq!(may(&planner), [false, false, true, true]);
        planner.climbed[LegId::Leg4.index()] = true;
        assert_eq!(may(&planner), [false, false, true, false]);
    }
}
