//! From the step detected to the free leg in the air: the support plan (section V.A), its guard,
//! the support legs rolled to it, the lift and the check that the leg is unloaded.

use super::*;

impl GaitPlanner {
    pub(super) fn redistribute(&mut self, s: &proto::SensingState) {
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
    pub(super) fn move_for_plan(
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
        self.state = PlanMove::Moving.into();
        self.until = self.now + self.motion_time(dz.abs(), self.config.gait.shift_speed_m_s);
        self.push_event(format!(
            "support plan for {leg} at this height: {why}; the chassis moves {dz:+.3} m first"
        ));
    }

    /// The chassis move of `move_for_plan`, then the plan again.
    pub(super) fn moving_for_plan(&mut self, s: &proto::SensingState) -> [proto::LegCommand; 4] {
        let brake = std::array::from_fn(|_| proto::LegCommand::Brake);
        let Some(dz) = self.plan_move_m else {
            return brake;
        };
        match self.state {
            GaitState::Redistributing(PlanMove::Moving) if self.now < self.until => {
                self.rise_all(dz)
            }
            GaitState::Redistributing(PlanMove::Moving) => {
                self.state = PlanMove::Settling.into();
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
    pub(super) fn support_limits(&self, s: &proto::SensingState) -> [(f64, f64); 4] {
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
    pub(super) fn free_leg_cog_drift(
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
    pub(super) fn hold_all_rolling(&self) -> [proto::LegCommand; 4] {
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
    pub(super) fn lift_free_leg(&mut self, s: &proto::SensingState) {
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

    pub(super) fn confirm_unloaded(&mut self, s: &proto::SensingState) -> [proto::LegCommand; 4] {
        let cmds = self.hold_all();
        let Some(leg) = self.lifted else { return cmds };
        if self.now < self.until {
            return cmds;
        }
        if self.state == Unload::BackingOff.into() {
            self.state = Unload::Lifting.into();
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
}
