//! Levelling the loads on three legs while the free leg moves: the CoG hold and the sideways
//! relief, within what the support legs reach.

use super::*;

impl GaitPlanner {
    /// On three legs, once the chassis stands where the plan put it (the shift made, climbing,
    /// over the edge, lowering), the support legs that hold level their loads, in two ways.
    ///
    /// The CoG hold: they move the chassis over their locked wheels so that the whole robot's
    /// centre of gravity stays over the centroid of the support triangle, where each carries a
    /// third (eq. 9), as the free leg's travel carries it forward ([`GaitPlanner::cog_hold`]).
    ///
    /// The sideways relief: each support leg's tip moves sideways over its locked wheel in the
    /// direction of the sideways force on it less the mean of the three (at
    /// `gait.relief_gain_m_per_n_s`). Three position-held legs on friction squeeze their feet
    /// against each other (the internal force the contacts can carry), and at different
    /// heights (a leg on the step) those forces make a roll couple that moves the loads off
    /// the centre of gravity; eased, the feet carry the weight alone.
    pub(super) fn trim_loads(
        &mut self,
        s: &proto::SensingState,
        cmds: [proto::LegCommand; 4],
    ) -> [proto::LegCommand; 4] {
        self.trim_moving = false;
        let Some(free) = self.lifted else {
            return cmds;
        };
        let placed = match self.phase() {
            Phase::Climbing | Phase::EndOfStep | Phase::Touchdown => true,
            // The shift made: the free leg moves to its plane, the loads settle.
            Phase::ShiftingChassis => self.state == Shift::ToPlane.into(),
            _ => false,
        };
        if !placed || s.legs[free.index()].contact {
            return cmds;
        }
        let support: Vec<LegId> = LegId::ALL.into_iter().filter(|l| *l != free).collect();
        let holding = support.iter().all(|l| {
            s.legs[l.index()].contact
                && matches!(
                    cmds[l.index()],
                    proto::LegCommand::Brake | proto::LegCommand::Hold
                )
        });
        if !holding {
            return cmds;
        }
        let forces: Vec<Option<[f64; 3]>> = support
            .iter()
            .map(|l| s.legs[l.index()].contact_force_world_n)
            .collect();
        let relief = self.sideways_relief(s, &support, &forces);
        let hold = self.cog_hold(s, &support);
        self.relieve(cmds, &support, &hold, &relief)
    }

    /// The CoG hold of [`GaitPlanner::trim_loads`]: the chassis velocity over the locked
    /// wheels, m/s in (x, y) of {W}, that keeps the whole robot's centre of gravity over the
    /// centroid of the support triangle while the free leg moves (eq. 9 with equal loads: with
    /// no horizontal forces at the contacts, three legs carry a third each exactly when the
    /// CoG is there). The CoG is the planner's model at the angles the encoders read (by the
    /// ankles' forward kinematics), levelled by the IMU; no force enters. Per axis: against the
    /// offset, outside the deadband, within the speed and the total, and only where every
    /// support leg keeps its reach and abduction margin. Where that stops it along one axis,
    /// along the other it aims where the largest deviation from equal loads is least
    /// ([`most_even_along`]).
    pub(super) fn cog_hold(&mut self, s: &proto::SensingState, support: &[LegId]) -> Vector2<f64> {
        let g = &self.config.gait;
        let mut v = Vector2::zeros();
        if g.cog_hold_gain_per_s == 0.0 {
            return v;
        }
        let cog = self
            .model
            .centre_of_gravity_ground(&self.angles(s), s.roll_rad, s.pitch_rad);
        let feet: Vec<Point2<f64>> = support
            .iter()
            .map(|l| {
                let a = s.legs[l.index()].ankle_world_m;
                Point2::new(a[0], a[1])
            })
            .collect();
        let centroid = feet.iter().map(|p| p.coords).sum::<Vector2<f64>>() / feet.len() as f64;
        let mut target = centroid;
        // Where the legs stop the hold along one axis (a support leg at its abduction margin,
        // or links near the edge), the CoG goes where along the other the largest deviation
        // from equal loads is least, rather than to the centroid's coordinate.
        let e = cog.xy().coords - centroid;
        let blocked = |axis: usize| {
            let mut dir = Vector2::zeros();
            dir[axis] = -e[axis];
            e[axis].abs() > g.cog_hold_deadband_m && !self.trim_keeps_legs(s, support, &dir)
        };
        let (bx, by) = (blocked(0), blocked(1));
        if bx != by {
            let free = usize::from(bx);
            if let Ok(tripod) = <[Point2<f64>; 3]>::try_from(feet.as_slice()) {
                if let Ok(t) = most_even_along(&tripod, &cog.xy(), free) {
                    target[free] = t;
                }
            }
        }
        let dt = self.dt_s;
        for axis in 0..2 {
            let e = cog[axis] - target[axis];
            if e.abs() <= g.cog_hold_deadband_m {
                continue;
            }
            let want =
                (-g.cog_hold_gain_per_s * e).clamp(-g.cog_hold_speed_m_s, g.cog_hold_speed_m_s);
            let next =
                (self.cog_hold_m[axis] + want * dt).clamp(-g.cog_hold_max_m, g.cog_hold_max_m);
            let mut dir = Vector2::zeros();
            dir[axis] = next - self.cog_hold_m[axis];
            if dir[axis] != 0.0 && self.trim_keeps_legs(s, support, &dir) {
                v[axis] = dir[axis] / dt;
                self.cog_hold_m[axis] = next;
            }
        }
        v
    }

    /// The support legs' commands of [`GaitPlanner::trim_loads`]: each moves the chassis by
    /// the CoG hold's `v` over its locked wheel and its tip sideways by its `relief`; `cmds`
    /// as they are when neither moves.
    pub(super) fn relieve(
        &mut self,
        mut cmds: [proto::LegCommand; 4],
        support: &[LegId],
        v: &Vector2<f64>,
        relief: &[f64; 4],
    ) -> [proto::LegCommand; 4] {
        if *v == Vector2::zeros() && relief.iter().all(|r| *r == 0.0) {
            return cmds;
        }
        let dt = self.dt_s;
        self.trim_moving = true;
        // The free leg keeps its place over the ground (where it is to land): in {P} its target
        // moves against the chassis.
        if let Some(free) = self.lifted {
            if let Some(t) = self.targets[free.index()].as_mut() {
                t.x -= v.x * dt;
                t.y -= v.y * dt;
            }
            self.land_y -= v.y * dt;
        }
        for l in support {
            let i = l.index();
            self.relief_m[i] += relief[i] * dt;
            // The chassis moves by v over the wheel; the tip, by −v (and the relief).
            cmds[i] = proto::LegCommand::ChassisVelocity {
                velocity_world_m_s: [v.x, v.y - relief[i], 0.0],
            };
        }
        cmds
    }

    /// The sideways relief of [`GaitPlanner::trim_loads`]: each support leg's tip velocity
    /// along y of {W}, m/s (0 for the free leg), from the whole contact forces `forces` (of
    /// `support`, in order): along the force less the mean of the three, outside the deadband,
    /// within the speed and the total, and only where the leg keeps its abduction margin. A
    /// leg at its abduction end stop has no estimate: the three sideways forces sum to zero
    /// (the chassis stands still), so its force is the others' opposite, and it stays where it
    /// is; with two unknown, nothing moves.
    pub(super) fn sideways_relief(
        &mut self,
        s: &proto::SensingState,
        support: &[LegId],
        forces: &[Option<[f64; 3]>],
    ) -> [f64; 4] {
        let g = &self.config.gait;
        let mut relief = [0.0; 4];
        if g.relief_gain_m_per_n_s == 0.0 {
            return relief;
        }
        let dt = self.dt_s;
        let alpha = low_pass_alpha(dt, g.relief_filter_s);
        let known: Vec<f64> = forces.iter().flatten().map(|f| f[1]).collect();
        let (fy, mean): (Vec<f64>, f64) = match forces.len() - known.len() {
            0 => (
                known.clone(),
                known.iter().sum::<f64>() / known.len() as f64,
            ),
            1 => {
                let rest = -known.iter().sum::<f64>();
                (
                    forces.iter().map(|f| f.map_or(rest, |f| f[1])).collect(),
                    0.0,
                )
            }
            _ => return relief,
        };
        for ((l, f), fy) in support.iter().zip(forces).zip(fy) {
            let i = l.index();
            self.relief_force_n[i] += (fy - mean - self.relief_force_n[i]) * alpha;
            if f.is_none() {
                continue;
            }
            let e = self.relief_force_n[i];
            if e.abs() <= g.relief_deadband_n {
                continue;
            }
            let want = (g.relief_gain_m_per_n_s * e).clamp(-g.relief_speed_m_s, g.relief_speed_m_s);
            let next = (self.relief_m[i] + want * dt).clamp(-g.relief_max_m, g.relief_max_m);
            let step = next - self.relief_m[i];
            // As a chassis motion (the tip moves against it).
            let dir = Vector2::new(0.0, -step);
            if step != 0.0 && self.trim_keeps_legs(s, std::slice::from_ref(l), &dir) {
                relief[i] = step / dt;
            }
        }
        // Only the differences between the legs' motions ease the forces (the feet stay on the
        // ground, the servos give); their mean would move the chassis sideways, and the centre
        // of gravity off the centroid: take it out.
        let common = support.iter().map(|l| relief[l.index()]).sum::<f64>() / support.len() as f64;
        if common != 0.0 {
            for l in support {
                relief[l.index()] -= common;
            }
        }
        relief
    }

    /// Whether moving the chassis along `dir` (for another `trim_lookahead_m`) keeps every
    /// support leg in reach and its abduction `trim_abduction_margin_deg` inside its joint
    /// limits, or at least no nearer to them: a leg pressed to its end stop no longer follows,
    /// and its load can no longer be measured. Towards the step (+x) the chassis leans the legs
    /// still below it onto the edge: a support leg below the step, and the free leg while it is
    /// below the edge (the shift being made, climbing), must keep their links
    /// `gait.edge_clearance_m` from it there ([`GaitPlanner::edge_clearance`], at the height
    /// the climbed legs measured; before any has climbed, never).
    pub(super) fn trim_keeps_legs(
        &self,
        s: &proto::SensingState,
        support: &[LegId],
        dir: &Vector2<f64>,
    ) -> bool {
        let g = &self.config.gait;
        let ahead = dir.normalize() * g.trim_lookahead_m;
        let p_from_w = world_from_platform(s.roll_rad, s.pitch_rad).inverse();
        let d = p_from_w * Vector3::new(ahead.x, ahead.y, 0.0);
        let margin = g.trim_abduction_margin_deg.to_radians();
        let h = self.mean_climbed_height();
        // The legs and the edge both move by −d in {P}.
        let clears = |l: LegId, a: Point3<f64>, edge_x: f64, h: f64| {
            self.edge_clearance(l, &(a - d), edge_x - d.x, h) >= g.edge_clearance_m
        };
        if dir.x > 0.0 && matches!(self.phase(), Phase::ShiftingChassis | Phase::Climbing) {
            let Some(free) = self.lifted else {
                return false;
            };
            // The free wheel is at the face or behind it; the edge stands h above its ground.
            let a = Self::ankle(s, free);
            let risen = a.z - self.ground_z;
            if h <= 0.0 || !clears(free, a, a.x + self.model.wheel_radius_m, h - risen) {
                return false;
            }
        }
        let clear_of_edge = |l: &LegId| {
            dir.x <= 0.0
                || self.climbed[l.index()]
                || (h > 0.0
                    && self
                        .edge_x(s, *l)
                        .is_some_and(|e| clears(*l, Self::ankle(s, *l), e, h)))
        };
        support.iter().all(|l| {
            if !clear_of_edge(l) {
                return false;
            }
            let leg = self.model.leg(*l);
            let lim = leg.limits[0];
            // How far inside the margin an abduction angle is (0 outside it).
            let into = |q: f64| lim.into_margin(q, margin);
            let now = Self::ankle(s, *l);
            let moved = now - d;
            // In reach whatever the abduction (the angle is judged below): a leg at or past
            // its end stop may still move away from it.
            let in_reach = match leg.inverse(&moved, 0.0) {
                Ok(_) => true,
                Err(hwlv_model::IkError::JointLimit { joint, .. }) => joint == 1,
                Err(_) => false,
            };
            match (leg.abduction_rad(&now), leg.abduction_rad(&moved)) {
                (Some(a), Some(b)) if in_reach => {
                    let (a, b) = (into(a), into(b));
                    // A leg inside the margin may move along it, not deeper (but for what a
                    // move its abduction barely follows turns it).
                    b == 0.0 || b <= a + ABDUCTION_CREEP_RAD_PER_M * g.trim_lookahead_m
                }
                _ => false,
            }
        })
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use crate::testing::standing;

    #[test]
    fn the_cog_hold_moves_the_chassis_towards_the_support_triangle_centroid_at_its_speed() {
        let mut planner = GaitPlanner::new(&Config::default()).unwrap();
        planner.dt_s = 0.001;
        let s = standing(&planner.model);
        // Leg 1 (front right) lifted: the CoG at the centre stands ahead and to the right of
        // the centroid of legs 2, 3 and 4.
        let support = [LegId::Leg2, LegId::Leg3, LegId::Leg4];
        let v = planner.cog_hold(&s, &support);
        assert!(v.x < 0.0 && v.y > 0.0, "{v}");
        let g = &planner.config.gait;
        assert!(v.x.abs() <= g.cog_hold_speed_m_s + 1e-12, "{v}");
        assert!(v.y.abs() <= g.cog_hold_speed_m_s + 1e-12, "{v}");
        assert!(planner.cog_hold_m.norm() > 0.0);
    }
}
