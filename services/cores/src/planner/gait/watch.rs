//! The planner's watch over each tick: the stability guard, the safe holds (a service gone, the
//! drives on their watchdog) and the bookkeeping of a step's end.

use super::*;

impl GaitPlanner {
    /// The stability guard, every tick of the phases that move legs or the chassis on locked
    /// wheels: where the estimated margin over the sensed-loaded legs falls below
    /// `planner.mos_estimate_error_m` the motion stops and the climb ends safe, a leg that has
    /// lost its load lowered until it carries again ([`GaitPlanner::failed_hold`]). Driving and
    /// stopping are left to the wheels: a wheel rolling onto the step or against its face
    /// carries little for a moment, and the response there is the brake that follows.
    pub(super) fn guard(&mut self, s: &proto::SensingState) {
        if matches!(
            self.phase(),
            Phase::Idle
                | Phase::Driving
                | Phase::StepDetected
                | Phase::Failed
                | Phase::Done
                | Phase::SafeHold
        ) {
            return;
        }
        // A free leg that has touched down stands again: its whole contact force counts as a
        // support leg's (its spring alone reads a stretched leg's load short).
        let landed = matches!(
            self.state,
            GaitState::Touchdown(Landing::Landed) | GaitState::Reloading(_)
        );
        let est = guard::estimate(
            &self.model,
            s,
            self.lifted.filter(|_| !landed),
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
        let phase = self.phase();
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
    pub(super) fn hold_cause(&self, s: &proto::SensingState) -> Option<String> {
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
    pub(super) fn watch_drives(&mut self, s: &proto::SensingState, sim_s: f64) {
        if self.phase() != Phase::SafeHold {
            // Failed during the hold: nothing to resume.
            self.suspended = None;
        }
        match (self.hold_cause(s), self.suspended) {
            (Some(cause), None) if self.hold_begins(s) => {
                let note = format!(
                    "{cause}: {} suspended, every leg held, wheels braked",
                    self.phase()
                );
                self.suspended = Some((self.state, sim_s));
                self.state = GaitState::SafeHold;
                self.note_event(note);
            }
            (None, Some((state, since))) => {
                self.suspended = None;
                self.state = state;
                let phase = state.phase();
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
    pub(super) fn hold_begins(&self, s: &proto::SensingState) -> bool {
        self.hold_cause(s).is_some()
            && self.suspended.is_none()
            && !matches!(self.phase(), Phase::Failed | Phase::Done)
    }

    /// An event of the current phase that does not change its state (a safe hold and its end).
    pub(super) fn note_event(&mut self, note: String) {
        self.events.push(PhaseEvent {
            t_s: self.last_sim_s,
            leg: self.lifted,
            phase: self.phase(),
            note: note.clone(),
        });
        self.push_event(format!("{}: {note}", self.phase()));
    }

    pub(super) fn finish_step(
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
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use crate::testing::standing;

    #[test]
    fn a_service_gone_or_the_drives_on_their_watchdog_is_a_cause_to_hold_and_names_itself() {
        let mut planner = GaitPlanner::new(&Config::default()).unwrap();
        let mut s = standing(&planner.model);
        assert_eq!(planner.hold_cause(&s), None);
        s.drives_holding = true;
        let why = planner.hold_cause(&s).unwrap();
        assert!(why.contains("watchdog"), "{why}");
        planner.set_lost(vec![proto::Service::Sensing, proto::Service::LegControl]);
        let why = planner.hold_cause(&s).unwrap();
        assert!(why.contains("gone") && why.contains(" and "), "{why}");
    }

    #[test]
    fn a_free_leg_that_has_touched_down_counts_its_whole_force_as_support() {
        let config = Config::default();
        // Standing square, leg 1 the free leg: its spring reads less than the contact
        // threshold, its whole contact force 15 N. Without it the CoG lies on the diagonal of
        // legs 2 and 3.
        let state = |phase: GaitState| {
            let mut planner = GaitPlanner::new(&config).unwrap();
            let mut s = standing(&planner.model);
            let quarter = 0.25 * planner.model.total_weight_n();
            for l in &mut s.legs {
                l.contact_force_world_n = Some([0.0, 0.0, quarter]);
            }
            s.legs[0].contact = false;
            s.legs[0].contact_force_world_n = Some([0.0, 0.0, 15.0]);
            planner.lifted = Some(LegId::Leg1);
            planner.state = phase;
            planner.guard(&s);
            planner.phase()
        };
        // In the air (shifting) it is not support, and the margin is gone.
        assert_eq!(state(Shift::Shifting.into()), Phase::Failed);
        // Landed, and while the chassis moves back onto it, it is.
        assert_eq!(state(Landing::Landed.into()), Phase::Touchdown);
        assert_eq!(state(Reload::ShiftingBack.into()), Phase::Reloading);
    }
}
