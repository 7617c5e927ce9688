//! The free leg's climb: hybrid position-force control up the face (eq. 11), the end of step, and
//! the path over the edge.

use super::*;

impl GaitPlanner {
    pub(super) fn climbing(&mut self, s: &proto::SensingState) -> [proto::LegCommand; 4] {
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
    pub(super) fn max_tip_z(&self, leg: LegId, a: &Point3<f64>) -> f64 {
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

    pub(super) fn end_of_step(&mut self, s: &proto::SensingState) -> [proto::LegCommand; 4] {
        let g = self.config.gait.clone();
        let Some(leg) = self.lifted else {
            return self.hold_all();
        };
        if self.now >= self.until {
            match self.state {
                GaitState::EndOfStep(OverEdge::Aiming) => {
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
                            self.state = OverEdge::ChassisMoving.into();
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
                    self.state = OverEdge::Moving.into();
                    self.targets[leg.index()] = Some(over);
                    self.until =
                        self.now + self.motion_time((over - top).norm(), g.free_leg_speed_m_s);
                }
                GaitState::EndOfStep(OverEdge::ChassisMoving) => {
                    // Moved: the free leg kept its place in {W}, so it and the ground it
                    // started from are lower in {P} by the rise (higher for a lowering).
                    let dz = self.edge_move_m;
                    self.ground_z -= dz;
                    if let Some(t) = self.targets[leg.index()].as_mut() {
                        t.z -= dz;
                    }
                    self.state = OverEdge::Aiming.into();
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
        } else if self.state == OverEdge::ChassisMoving.into() {
            return self.rise_all(self.edge_move_m);
        }
        self.hold_all()
    }

    /// Whether the leg reaches every point of the straight path `from` → `to` in {P}.
    pub(super) fn path_reachable(&self, leg: LegId, from: &Point3<f64>, to: &Point3<f64>) -> bool {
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
    pub(super) fn chassis_moves(&self, moved: bool) -> Vec<f64> {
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
    pub(super) fn path_reachable_after(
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
}
