//! Driving up to the step, stopping when a leg senses it, and driving on after a climb.

use super::*;

impl GaitPlanner {
    /// The legs that may meet the step next: the front legs first, the rear legs once both
    /// front legs have climbed (a rear leg cannot meet the step before).
    pub(super) fn may_detect(&self, leg: LegId) -> bool {
        let fronts_up = self.climbed[LegId::Leg1.index()] && self.climbed[LegId::Leg2.index()];
        !self.climbed[leg.index()] && (leg.is_front() || fronts_up)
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
