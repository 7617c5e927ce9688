//! What the plant reports: the sensor readings a real robot measures (encoders, spring
//! deflections, IMU, with noise) and the ground truth for the logger and the tests.

use super::*;

impl Plant {
    pub(super) fn header(&self) -> proto::Header {
        proto::Header::new(self.robot.clone(), self.tick, self.sim_time_ns())
    }

    /// Chassis roll and pitch as eq. (2) defines them (`R = Rx(α) Ry(β)`), and their rates.
    pub(super) fn imu_truth(&self) -> proto::Imu {
        let c = &self.bodies[self.chassis];
        let r = isometry_of(c.position()).rotation.to_rotation_matrix();
        let m = r.matrix();
        let pitch = m[(0, 2)].clamp(-1.0, 1.0).asin();
        let roll = (-m[(1, 2)]).atan2(m[(2, 2)]);
        let w = v64(c.angvel());
        proto::Imu {
            roll_rad: roll,
            pitch_rad: pitch,
            roll_rate_rad_s: w.x,
            pitch_rate_rad_s: w.y,
        }
    }

    /// What the real robot measures now (encoders, spring deflections, IMU), with the
    /// configured noise and quantisation.
    pub fn sensors(&mut self) -> proto::SensorReadings {
        let sim = self.config.sim.clone();
        let mut legs: [proto::LegReading; 4] = Default::default();
        for (i, leg) in self.legs.iter().enumerate() {
            let (q, v) = self.joint_state(leg);
            let (phi, _) = self.mb_coord(leg.mb_joints[2], AXIS_REVOLUTE);
            let (ext, _) = self.mb_coord(leg.mb_joints[3], AXIS_PRISMATIC);
            let (wq, wv) = self.wheel_state(leg);
            legs[i] = proto::LegReading {
                joint_angles_rad: [q[0], q[1], q[2]],
                joint_rates_rad_s: v,
                wheel_angle_rad: wq,
                wheel_rate_rad_s: wv,
                spring_extension_m: ext,
                // The paper's θ − θ0 is measured about −z4.
                spring_torsion_rad: -phi - self.config.sensor.rest_angle_rad,
                joint_goals_rad: self.servos[i].position_rad,
            };
        }
        let mut imu = self.imu_truth();
        let n = &mut self.noise;
        for l in &mut legs {
            for a in &mut l.joint_angles_rad {
                *a = n.measure(*a, sim.encoder_noise_rad, sim.encoder_resolution_rad);
            }
            l.wheel_angle_rad = n.measure(
                l.wheel_angle_rad,
                sim.encoder_noise_rad,
                sim.encoder_resolution_rad,
            );
            l.spring_extension_m =
                n.measure(l.spring_extension_m, sim.spring_extension_noise_m, 0.0);
            l.spring_torsion_rad =
                n.measure(l.spring_torsion_rad, sim.spring_torsion_noise_rad, 0.0);
        }
        imu.roll_rad = n.measure(imu.roll_rad, sim.imu_noise_rad, 0.0);
        imu.pitch_rad = n.measure(imu.pitch_rad, sim.imu_noise_rad, 0.0);
        proto::SensorReadings {
            header: self.header(),
            legs,
            imu,
            drives_holding: self.holding,
        }
    }

    /// The force the terrain exerts on `collider` over the last step (normal and friction) and
    /// the impulse-weighted contact point; `None` without contact.
    pub(super) fn terrain_force_on(&self, collider: ColliderHandle) -> Option<proto::Contact> {
        let dt = self.config.sim.time_step_s;
        let mut force = Vector3::zeros();
        let mut point_sum = Vector3::zeros();
        let mut weight = 0.0;
        for pair in self.narrow_phase.contact_pairs_with(collider) {
            let other = if pair.collider1 == collider {
                pair.collider2
            } else {
                pair.collider1
            };
            if !self.terrain_colliders.contains(&other) {
                continue;
            }
            // The normal points from collider1 to collider2; impulses push them apart.
            let sign = if pair.collider1 == collider {
                -1.0
            } else {
                1.0
            };
            let pose1 = self.colliders.get(pair.collider1).map(|c| *c.position());
            for m in pair.manifolds() {
                let n = m.data.normal;
                // The solver builds its friction basis from the force direction on collider1,
                // −n (rapier's `compute_tangent_contact_directions`); the basis of +n differs
                // in sign (across the leg plane on the ground, vertically on a step face).
                let t1 = (-n).orthonormal_vector();
                let t2 = (-n).cross(t1);
                for p in &m.points {
                    let imp = p.data.impulse as f64;
                    let ti = p.data.tangent_impulse;
                    // Friction impulses act against the tangent basis (checked: a wheel driven
                    // backwards is pushed backwards by the ground while it accelerates).
                    let normal = v64(n) * imp;
                    let friction = v64(t1) * ti[0] as f64 + v64(t2) * ti[1] as f64;
                    force += (normal - friction) * (sign / dt);
                    if let Some(pose) = pose1 {
                        let wp = v64(pose.transform_point(p.local_p1));
                        point_sum += wp * imp;
                        weight += imp;
                    }
                }
            }
        }
        if weight <= 0.0 {
            return None;
        }
        let point = point_sum / weight;
        Some(proto::Contact {
            force_n: [force.x, force.y, force.z],
            point_m: [point.x, point.y, point.z],
        })
    }

    /// Ground truth for the logger and the tests: poses, velocities, true contact forces.
    pub fn truth(&self) -> proto::GroundTruth {
        let c = &self.bodies[self.chassis];
        let mut legs: [proto::LegTruth; 4] = Default::default();
        for (i, leg) in self.legs.iter().enumerate() {
            let b = &leg.bodies;
            let poses = [b[0], b[1], b[2], b[4], b[5]].map(|h| pose_of(self.bodies[h].position()));
            legs[i] = proto::LegTruth {
                links: poses,
                contact: self.terrain_force_on(leg.wheel_collider),
            };
        }
        let terrain_contacts = self.non_wheel_terrain_contacts().count() as u32;
        proto::GroundTruth {
            header: self.header(),
            chassis: pose_of(c.position()),
            chassis_linear_velocity_m_s: v64(c.linvel()).into(),
            chassis_angular_velocity_rad_s: v64(c.angvel()).into(),
            legs,
            terrain_contacts,
            centre_of_mass_m: self.centre_of_mass().coords.into(),
        }
    }

    /// The robot bodies other than wheels that touch the terrain, named (`chassis`,
    /// `leg2.shank`, ...): a fault, counted in the ground truth.
    pub fn terrain_contact_parts(&self) -> Vec<String> {
        const LINKS: [&str; 6] = [
            "hip",
            "thigh",
            "shank",
            "sensor arm",
            "sensor slider",
            "wheel",
        ];
        self.non_wheel_terrain_contacts()
            .map(|other| {
                let parent = self.colliders.get(other).and_then(|c| c.parent());
                parent
                    .and_then(|b| {
                        if b == self.chassis {
                            return Some("chassis".to_string());
                        }
                        self.legs.iter().zip(LegId::ALL).find_map(|(leg, id)| {
                            leg.bodies
                                .iter()
                                .position(|h| *h == b)
                                .map(|k| format!("{id}.{}", LINKS[k]))
                        })
                    })
                    .unwrap_or_else(|| "unknown body".to_string())
            })
            .collect()
    }

    /// The colliders other than wheels touching the terrain: their contact carried force in the
    /// last step (rapier's active contacts also include speculative ones up to its prediction
    /// distance, 2 cm, before the bodies meet). No allocation: this runs every tick for the truth.
    pub(super) fn non_wheel_terrain_contacts(&self) -> impl Iterator<Item = ColliderHandle> + '_ {
        self.terrain_colliders.iter().flat_map(move |&t| {
            self.narrow_phase
                .contact_pairs_with(t)
                .filter(|pair| {
                    pair.has_any_active_contact() && pair.total_impulse_magnitude() > 0.0
                })
                .map(move |pair| {
                    if pair.collider1 == t {
                        pair.collider2
                    } else {
                        pair.collider1
                    }
                })
                .filter(move |other| {
                    !self.legs.iter().any(|l| l.wheel_collider == *other)
                        && !self.terrain_colliders.contains(other)
                })
        })
    }
}
