//! The stance after a climb: re-centring, the posture over the step, and the four loads evened out;
//! where the step's edge stands for each leg.

use super::*;

impl GaitPlanner {
    /// Chassis posture after a leg has climbed: every leg back to its nominal depth below the
    /// chassis, less the step height it measured if it stands on the step, so that the chassis
    /// is level at its nominal height over the lowest ground a leg stands on (servo sag and the
    /// manoeuvres drift it). Once all four stand on the step the chassis rises with them.
    /// After the reload, the stance is re-centred under the chassis: each climbed leg stands
    /// where it landed, ahead of its nominal place. The legs roll to a common offset from their
    /// nominal x (a leg on the step keeps edge_margin_m of tread behind it, and rolls forward to
    /// it if it landed nearer the edge; a wheel that pressed the face does not roll forward; one
    /// below the step that has not met it stops `gait.face_gap_m` short of it), then the
    /// chassis shifts by the mean offset in x and y with the wheels locked.
    pub(super) fn recentre(&mut self, s: &proto::SensingState) {
        let nominal = self.model.nominal_ankles();
        let off: [Vector3<f64>; 4] =
            std::array::from_fn(|i| Self::ankle(s, LegId::ALL[i]) - nominal[i]);
        let margin = self.config.gait.edge_margin_m;
        // How far each leg below the step may roll forward: a wheel that pressed the face not
        // at all, one that has not met it yet to `gait.face_gap_m` short of it (the drive that
        // follows meets it, where the force tells).
        let forward: [Option<f64>; 4] = std::array::from_fn(|i| {
            let l = LegId::ALL[i];
            if self.face_x[i].is_some() {
                return Some(0.0);
            }
            let edge_x = self.edge_x(s, l).filter(|_| !self.climbed[i])?;
            let front = Self::ankle(s, l).x + self.model.wheel_radius_m;
            Some((edge_x - self.config.gait.face_gap_m - front).max(0.0))
        });
        // The common offset: the mean, but no farther ahead than a leg that meets the step next
        // can roll, so that it ends at or ahead of its nominal place (a leg behind it leans
        // towards the step, a rear leg's shank the most).
        let mut common = off.iter().map(|o| o.x).sum::<f64>() / 4.0;
        for l in LegId::ALL.into_iter().filter(|l| self.may_detect(*l)) {
            if let Some(f) = forward[l.index()] {
                common = common.min(off[l.index()].x + f);
            }
        }
        let mut longest: f64 = 0.0;
        for l in LegId::ALL {
            let i = l.index();
            let mut dx = common - off[i].x;
            if let Some((t, travel)) = self.tread_m[i] {
                let tread = t + s.legs[i].wheel_travel_m - travel;
                // Rolled forward to it when it landed nearer the edge than that: the posture
                // that follows raises the chassis and pushes the wheels, and a wheel a few
                // centimetres past the edge was pushed back off it.
                dx = dx.max(margin - tread);
            }
            if let Some(f) = forward[i] {
                dx = dx.min(f);
            }
            self.relocated_dx[i] = dx;
            self.targets[i] = Some(Self::ankle(s, l) + Vector3::new(dx, 0.0, 0.0));
            longest = longest.max(dx.abs());
        }
        let n = 4.0;
        // A leg below the step stays where it is while the chassis moves ahead of it, and
        // leans forward: the chassis goes no farther than keeps the leg's links
        // `gait.edge_clearance_m` off the step's edge (at the height the climbed legs
        // measured, where their treads put it; for a leg that meets the step next, at its
        // wheel's front, where the drive will take the face), and always 1 cm ahead of a
        // wheel at the face.
        let mut shift_x = (0..4).map(|i| off[i].x + self.relocated_dx[i]).sum::<f64>() / n;
        let step = self.mean_climbed_height();
        for l in LegId::ALL {
            let i = l.index();
            let Some(edge_x) = self.edge_x(s, l).filter(|_| !self.climbed[i]) else {
                continue;
            };
            let a = Self::ankle(s, l) + Vector3::new(self.relocated_dx[i], 0.0, 0.0);
            let meets_next = self.may_detect(l);
            let clear = |x: f64| {
                let d = Vector3::new(x, 0.0, 0.0);
                let front = a.x + self.model.wheel_radius_m;
                let edge_x = if meets_next { front } else { edge_x.max(front) };
                self.edge_clearance(l, &(a - d), edge_x - x, step)
                    >= self.config.gait.edge_clearance_m
            };
            let mut x = shift_x;
            while x > -0.05 && !clear(x) {
                x -= 0.005;
            }
            if meets_next {
                x = x.min(off[i].x + self.relocated_dx[i]);
            }
            if self.face_x[i].is_some() {
                x = x.max(off[i].x + 0.01);
            }
            shift_x = shift_x.min(x);
        }
        self.recentre_shift = Vector3::new(shift_x, off.iter().map(|o| o.y).sum::<f64>() / n, 0.0);
        self.until = self.now + self.motion_time(longest, self.config.gait.relocate_speed_m_s);
        self.enter(
            Phase::PostureAdjust,
            format!(
                "stance re-centred: legs roll to a common offset, then the chassis shifts ({:+.3}, {:+.3}) m",
                self.recentre_shift.x, self.recentre_shift.y
            ),
        );
    }

    /// The mean step height the climbed legs measured at their touchdowns, m (0 before any).
    pub(super) fn mean_climbed_height(&self) -> f64 {
        let climbed: Vec<f64> = (0..4)
            .filter(|i| self.climbed[*i])
            .map(|i| self.heights[i])
            .collect();
        climbed.iter().sum::<f64>() / climbed.len().max(1) as f64
    }

    /// Where the step's edge is in x of {P} for a leg below it, m: learnt from the climbed
    /// legs' treads (the one on the same side first), and never behind the front of the leg's
    /// own wheel (it would stand in the step). `None` before any leg has climbed.
    pub(super) fn edge_x(&self, s: &proto::SensingState, leg: LegId) -> Option<f64> {
        let est = self.tread_estimates_m(s);
        let edge_of = |l: LegId| est[l.index()].map(|t| s.legs[l.index()].ankle_platform_m[0] - t);
        let same_side = LegId::ALL
            .into_iter()
            .filter(|l| *l != leg && l.is_right() == leg.is_right())
            .find_map(edge_of);
        let all: Vec<f64> = LegId::ALL.into_iter().filter_map(edge_of).collect();
        let mean = (!all.is_empty()).then(|| all.iter().sum::<f64>() / all.len() as f64);
        let wheel_front = s.legs[leg.index()].ankle_platform_m[0] + self.model.wheel_radius_m;
        same_side.or(mean).map(|e| e.max(wheel_front))
    }

    /// How far the links of `leg` (thigh, shank and sensor) pass from the edge of a step `h`
    /// high at `edge_x`, with the ankle at `a` in {P} and its wheel on the ground below, less
    /// the links' radius, m. The edge is a line across the leg's plane: the distance is taken
    /// in x and z.
    pub(super) fn edge_clearance(&self, leg: LegId, a: &Point3<f64>, edge_x: f64, h: f64) -> f64 {
        let Some(q) = self.model.leg(leg).inverse_or_nearest(a, 0.0) else {
            return f64::NEG_INFINITY;
        };
        let edge = Point2::new(edge_x, a.z - self.model.wheel_radius_m + h);
        self.model.links_distance_xz_m(leg, &q.angles, &edge) - self.config.sim.link_radius_m
    }

    /// How far (5 mm steps, up to 5 cm) a leg below the step, its ankle at `a` and the edge at
    /// `edge_x` in {P}, must roll back for its links to pass `gait.edge_clearance_m` from the
    /// edge of a step `h` high; 0 if they already do.
    pub(super) fn edge_back_off(&self, leg: LegId, a: &Point3<f64>, edge_x: f64, h: f64) -> f64 {
        const STEP_M: f64 = 0.005;
        let want = self.config.gait.edge_clearance_m;
        (0..=10)
            .map(|k| k as f64 * STEP_M)
            .find(|b| {
                self.edge_clearance(leg, &(a - Vector3::new(*b, 0.0, 0.0)), edge_x, h) >= want
            })
            .unwrap_or(10.0 * STEP_M)
    }

    pub(super) fn posture(&mut self, s: &proto::SensingState) {
        let g = self.config.gait.clone();
        let nominal = self.model.nominal_ankles();
        // One step, one height: the mean of what the climbed legs measured (each measurement
        // is off by a few mm; legs set to different heights would rock the stance).
        let step = self.mean_climbed_height();
        let up: [f64; 4] = std::array::from_fn(|i| if self.climbed[i] { step } else { 0.0 });
        // Nominal height over the lowest ground any leg stands on, raised while the legs stand
        // at different heights.
        let base = up.iter().copied().fold(f64::INFINITY, f64::min);
        let at = |raise: f64| -> [Point3<f64>; 4] {
            std::array::from_fn(|i| {
                let a = Self::ankle(s, LegId::ALL[i]);
                Point3::new(a.x, a.y, nominal[i].z + up[i] - base - raise)
            })
        };
        let raise = self.posture_raise(s, &at);
        let mut longest: f64 = 0.0;
        for (i, target) in at(raise).into_iter().enumerate() {
            let a = Self::ankle(s, LegId::ALL[i]);
            longest = longest.max((target - a).norm());
            self.targets[i] = Some(target);
        }
        self.until = self.now + self.motion_time(longest, g.free_leg_speed_m_s);
        self.state = Posture::Settling.into();
        self.push_event(if raise > 0.0 {
            format!("chassis level, {raise:.3} m above nominal height")
        } else {
            "chassis level at nominal height".into()
        });
    }

    /// The chassis raise in [0, `gait.max_raise_m`] (5 mm steps) for the posture `at(raise)`:
    /// the least for which the support plan of every leg that may lift next succeeds from
    /// that posture and from 5 mm lower, and the links of every leg that meets the step next
    /// pass `gait.edge_clearance_m` from its edge with the wheel at the face. Where none does,
    /// or no leg lifts next, the raise that leaves the most x reach, with the knee margin, to
    /// the leg with the least (the smaller of its reach behind and ahead of its x), among the
    /// raises that keep the links clear; legs at one height get 0 (raising only shortens their
    /// reach), a leg folded on a high step gains reach as the chassis rises while the legs
    /// below lose it.
    pub(super) fn posture_raise(
        &self,
        s: &proto::SensingState,
        at: &impl Fn(f64) -> [Point3<f64>; 4],
    ) -> f64 {
        const STEP_M: f64 = 0.005;
        let margin = self.config.planner.knee_margin_deg.to_radians();
        let limits = self.support_limits(s);
        let next: Vec<LegId> = LegId::ALL
            .into_iter()
            .filter(|l| self.may_detect(*l))
            .collect();
        let steps = (self.config.gait.max_raise_m / STEP_M).floor() as u32;
        let raises: Vec<f64> = (0..=steps).map(|k| k as f64 * STEP_M).collect();
        let plans_ok = |raise: f64| {
            let ankles = at(raise);
            next.iter()
                .all(|leg| self.plan_succeeds(*leg, &ankles, &limits))
        };
        // Every leg must reach its place with the knee margin (a leg stretched to its end
        // would hang short of the ground); robustly, the plans must also succeed from 5 mm
        // lower (the springs and servos sag a few millimetres under load before the lift).
        let reach_ok = |raise: f64| {
            at(raise)
                .iter()
                .zip(&self.model.legs)
                .all(|(a, leg)| leg.inverse(a, margin).is_ok())
        };
        // A leg below the step leans towards it as the chassis rises over its wheel (a rear leg
        // stretches straight, its shank's top ahead of the wheel): in the drive that follows,
        // its links must pass `gait.edge_clearance_m` from the edge when its wheel meets the
        // face.
        let step = self.mean_climbed_height();
        let clear_ok = |raise: f64| {
            at(raise).iter().zip(LegId::ALL).all(|(a, l)| {
                !self.may_detect(l)
                    || self.edge_clearance(l, a, a.x + self.model.wheel_radius_m, step)
                        >= self.config.gait.edge_clearance_m
            })
        };
        if let Some(r) = raises.iter().copied().find(|r| {
            !next.is_empty()
                && reach_ok(*r)
                && clear_ok(*r)
                && plans_ok(*r)
                && plans_ok(*r - STEP_M)
        }) {
            return r;
        }
        let least_reach = |raise: f64| {
            at(raise)
                .iter()
                .zip(&self.model.legs)
                .map(|(a, leg)| {
                    leg.reachable_x_range(a, margin)
                        .map_or(f64::NEG_INFINITY, |(lo, hi)| (a.x - lo).min(hi - a.x))
                })
                .fold(f64::INFINITY, f64::min)
        };
        let mut best = (least_reach(0.0), 0.0);
        for &raise in raises[1..].iter().filter(|r| clear_ok(**r)) {
            let reach = least_reach(raise);
            // Strictly better only: ties stay at the lower chassis.
            if reach > best.0 + 1e-6 {
                best = (reach, raise);
            }
        }
        best.1
    }

    /// Posture after a climb: the legs to their nominal depths, then the loads evened out (a
    /// four-wheel stance is statically indeterminate: a leg a few mm long carries more). They are
    /// evened out only after the chassis re-centres: before it, a 0.16 m climb tips over here.
    pub(super) fn posture_adjust(&mut self, s: &proto::SensingState) -> [proto::LegCommand; 4] {
        let g = self.config.gait.clone();
        if self.state == Posture::Rolling.into() {
            if self.now < self.until {
                return self.hold_all_rolling();
            }
            self.relocated_dx = [0.0; 4];
            self.targets = [None; 4];
            self.state = Posture::Recentring.into();
            self.until = self.now + self.motion_time(self.recentre_shift.norm(), g.shift_speed_m_s);
        }
        if self.state == Posture::Recentring.into() {
            if self.now < self.until {
                return self.shift_all(self.recentre_shift);
            }
            self.posture(s);
            return self.hold_all();
        }
        if self.state == Posture::Settling.into() {
            if self.now < self.until {
                return self.hold_all();
            }
            self.state = Posture::Levelling.into();
            self.until = self.now + g.level_max_s;
            self.released_s = 0.0;
        }
        if self.state == Posture::Levelling.into() {
            if let Some(cmds) = self.level_loads(s) {
                return cmds;
            }
            self.targets = [None; 4];
            self.state = Posture::Levelled.into();
            let loads: [f64; 4] = std::array::from_fn(|i| self.load_n(s, LegId::ALL[i]));
            self.push_event(format!(
                "loads {:.1} {:.1} {:.1} {:.1} N",
                loads[0], loads[1], loads[2], loads[3]
            ));
        }
        self.drive_on();
        std::array::from_fn(|_| proto::LegCommand::Brake)
    }

    /// One step of evening out the four loads (`self.until` bounds it, `self.released_s`
    /// counts the time within the tolerance): the tips' commands, or `None` once every load
    /// has stayed within `gait.level_tolerance` of the mean for `gait.settle_s` or the time is
    /// up.
    pub(super) fn level_loads(
        &mut self,
        s: &proto::SensingState,
    ) -> Option<[proto::LegCommand; 4]> {
        let g = &self.config.gait;
        let loads: [f64; 4] = std::array::from_fn(|i| self.load_n(s, LegId::ALL[i]));
        let mean = loads.iter().sum::<f64>() / 4.0;
        let worst = loads.iter().map(|f| (f - mean).abs()).fold(0.0, f64::max);
        let dt = self.dt_s;
        self.released_s = if worst <= g.level_tolerance * mean {
            self.released_s + dt
        } else {
            0.0
        };
        if self.released_s >= g.settle_s || self.now >= self.until {
            return None;
        }
        // A leg carrying more than its share draws its tip up, one carrying less pushes down;
        // the sum of the motions is zero, so the height stays.
        Some(std::array::from_fn(|i| {
            let vz = (g.level_gain_m_s_per_n * (loads[i] - mean))
                .clamp(-g.level_speed_m_s, g.level_speed_m_s);
            proto::LegCommand::TipVelocity {
                velocity_world_m_s: [0.0, 0.0, vz],
            }
        }))
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use crate::testing::standing;

    fn vz(c: &proto::LegCommand) -> f64 {
        match c {
            proto::LegCommand::TipVelocity { velocity_world_m_s } => velocity_world_m_s[2],
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn levelling_draws_the_loaded_leg_up_and_pushes_the_light_one_down_at_one_height() {
        let mut planner = GaitPlanner::new(&Config::default()).unwrap();
        let mut s = standing(&planner.model);
        s.legs[0].force_world_n[2] += 10.0;
        s.legs[3].force_world_n[2] -= 10.0;
        planner.dt_s = 0.001;
        planner.until = 10.0;
        let cmds = planner.level_loads(&s).unwrap();
        let v: Vec<f64> = cmds.iter().map(vz).collect();
        assert!(v[0] > 0.0 && v[3] < 0.0, "{v:?}");
        assert!(v[1].abs() < 1e-12 && v[2].abs() < 1e-12, "{v:?}");
        assert!(
            v.iter().sum::<f64>().abs() < 1e-12,
            "the chassis height stays: {v:?}"
        );
        // Even loads, held for gait.settle_s: levelled.
        let s = standing(&planner.model);
        let dt = planner.dt_s;
        let ticks = (planner.config.gait.settle_s / dt).ceil() as usize + 1;
        let done = (0..ticks).any(|_| planner.level_loads(&s).is_none());
        assert!(done);
    }
}
