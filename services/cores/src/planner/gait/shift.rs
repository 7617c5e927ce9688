//! The chassis shift on locked wheels that puts the CoG over the target CoP, and its undoing.

use super::*;

impl GaitPlanner {
    /// The rest of the planned chassis shift (`sign` +1), or the undoing of all of it (−1).
    pub(super) fn shift_commands(&self, sign: f64, with_lifted: bool) -> [proto::LegCommand; 4] {
        let shift = if sign < 0.0 {
            self.total_shift()
        } else {
            self.remaining_shift()
        };
        let delta = [sign * shift.x, sign * shift.y, sign * shift.z];
        std::array::from_fn(|i| {
            let l = LegId::ALL[i];
            if Some(l) == self.lifted && !with_lifted {
                self.targets[i].map_or(proto::LegCommand::Brake, |t| {
                    Self::tip_to(t, self.config.gait.free_leg_speed_m_s)
                })
            } else {
                proto::LegCommand::ChassisShift {
                    delta_world_m: delta,
                    max_speed_m_s: self.config.gait.shift_speed_m_s,
                }
            }
        })
    }

    /// The planned shift less what was made on four wheels before the lift.
    pub(super) fn remaining_shift(&self) -> Vector3<f64> {
        self.total_shift() - self.pre_shift_total
    }

    /// The planned chassis shift, and its rise.
    pub(super) fn total_shift(&self) -> Vector3<f64> {
        let (planned, rise) = self
            .plan
            .as_ref()
            .map(|p| (p.shift.shift_m, p.shift.rise_m))
            .unwrap_or_default();
        Vector3::new(
            planned.x + self.cog_hold_m.x,
            planned.y + self.cog_hold_m.y,
            rise,
        )
    }

    /// Every leg moves its tip down by `dz` with the wheel locked: the chassis rises by `dz`.
    pub(super) fn rise_all(&self, dz: f64) -> [proto::LegCommand; 4] {
        self.shift_all(Vector3::new(0.0, 0.0, dz))
    }

    /// Every leg moves its tip by −`d` with the wheel locked: the chassis moves by +`d`.
    pub(super) fn shift_all(&self, d: Vector3<f64>) -> [proto::LegCommand; 4] {
        std::array::from_fn(|_| proto::LegCommand::ChassisShift {
            delta_world_m: [d.x, d.y, d.z],
            max_speed_m_s: self.config.gait.shift_speed_m_s,
        })
    }

    pub(super) fn shifting(&mut self, s: &proto::SensingState) -> [proto::LegCommand; 4] {
        // The free leg shifts with the others, in the air: it keeps its place over the ground,
        // so that it lands where it would stand once the chassis is back.
        let cmds = self.shift_commands(1.0, true);
        if self.state == Shift::ToPlane.into() {
            // The free leg moves to its own plane, and the loads are levelled (for at most
            // trim_wait_s more) before the climb.
            let wait = self.config.gait.trim_wait_s;
            if self.now < self.until || (self.trim_moving && self.now < self.until + wait) {
                return self.hold_all();
            }
            return self.start_climb();
        }
        if self.now >= self.until {
            // The shift leaves traction stored in the support legs; at different heights it
            // would shift their loads: let it relax by rolling before the climb.
            let free = self.lifted;
            let stressed = |s: &proto::SensingState, f: f64| {
                LegId::ALL
                    .into_iter()
                    .filter(|l| Some(*l) != free)
                    .any(|l| s.legs[l.index()].force_world_n[0].abs() > f)
            };
            if let Some(mut relax) = self.relaxing(s, stressed) {
                // The free leg holds in the air.
                if let Some(l) = free {
                    relax[l.index()] = cmds[l.index()].clone();
                }
                return relax;
            }
            if let Some(leg) = self.lifted {
                // Climb in the leg's own plane (no abduction), so that a leg raised high keeps
                // its reach; it moves back out to land where it keeps its place over the
                // ground. It moves there before the climb, so that the loads settle first.
                let a = Self::ankle(s, leg);
                self.land_y = a.y;
                let plane_y = self.model.nominal_ankles()[leg.index()].y;
                self.targets[leg.index()] = Some(Point3::new(a.x, plane_y, a.z));
                self.until = self.now
                    + self.motion_time((plane_y - a.y).abs(), self.config.gait.free_leg_speed_m_s);
                self.state = Shift::ToPlane.into();
                return self.hold_all();
            }
        }
        cmds
    }

    pub(super) fn start_climb(&mut self) -> [proto::LegCommand; 4] {
        if let Some(leg) = self.lifted {
            self.targets[leg.index()] = None;
        }
        self.pressed = false;
        self.released_s = 0.0;
        self.fx_filtered = 0.0;
        let f = self
            .plan
            .as_ref()
            .map_or(self.config.planner.climb_force_x_n, |p| p.climb_force_x_n);
        self.enter(
            Phase::Climbing,
            format!("hybrid control at f_x,desired = {f:.1} N"),
        );
        self.hold_all()
    }
}
