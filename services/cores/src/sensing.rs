//! The sensing core: what the robot knows of its own state, from its own sensors only.
//!
//! Spring deflections become forces in {4} and {W} (section III.C, eq. 6, with the IMU's roll and
//! pitch); the ankles follow from forward kinematics of the joint encoders and the spring
//! deflections (eq. 1-3); a wheel is in contact when its spring carries more than the weight
//! hanging below it; the measured CoP follows from the loaded wheels (eq. 9). A step is detected
//! on a leg when its sensed horizontal force stays below −threshold for the hold time: the sign
//! matters, since a wheel that drives reads traction as a positive horizontal force.
//!
//! Time comes from the messages (sim time), never from a wall clock.

use nalgebra::{Point2, Rotation3, Vector3};

use hwlv_model::kinematics::{world_from_platform, JointAngles, LegGeometry};
use hwlv_model::sensor::world_from_sensor;
use hwlv_model::{centre_of_pressure, Config, LegId, RobotModel, SpringDeflection};
use hwlv_protocol as proto;

/// The sensing core.
#[derive(Clone, Debug)]
pub struct Sensing {
    model: RobotModel,
    threshold_n: f64,
    hold_s: f64,
    contact_n: f64,
    /// Weight hanging below each linear spring (wheel and slider), N.
    hanging_n: f64,
    /// The abduction servo's law (stiffness, torque limit): its torque from goal and encoder.
    abduction_kp: f64,
    abduction_max_nm: f64,
    /// Within this of a θ1 end stop the whole contact force is unknown, rad.
    end_stop_rad: f64,
    /// How long each leg's F_x has been below −threshold, s.
    below_s: [f64; 4],
    last_time_ns: Option<u64>,
}

impl Sensing {
    pub fn new(config: &Config) -> Sensing {
        let model = RobotModel::from_config(config);
        let hanging_n = model.hanging_weight_n();
        Sensing {
            model,
            threshold_n: config.detection.force_x_threshold_n,
            hold_s: config.detection.hold_s,
            contact_n: config.detection.contact_force_n,
            hanging_n,
            abduction_kp: config.servo.abduction_kp_nm_per_rad,
            abduction_max_nm: config.servo.hip_max_torque_nm,
            end_stop_rad: config.detection.end_stop_margin_deg.to_radians(),
            below_s: [0.0; 4],
            last_time_ns: None,
        }
    }

    /// The weight hanging below one linear spring: an unloaded leg reads minus this.
    pub fn hanging_weight_n(&self) -> f64 {
        self.hanging_n
    }

    /// The wheel's turn about its forward-rolling axis (−z4) in {W}, rad: the encoder measures
    /// it against the spring's tip, which turns with the torsion spring, the pitch joints and
    /// the chassis. A wheel braked on a pitching shank rolls on the ground, so the encoder alone
    /// is not odometry (a leg folding by 70° carries its wheel about 5 cm).
    fn wheel_roll_rad(
        &self,
        l: &proto::LegReading,
        q: &JointAngles,
        w_from_p: &Rotation3<f64>,
        w_from_4: &Rotation3<f64>,
    ) -> f64 {
        let axle_w = -(w_from_4 * Vector3::z());
        l.wheel_angle_rad
            + l.spring_torsion_rad
            + LegGeometry::ankle_turn_about_axle_rad(q)
            + w_from_p.scaled_axis().dot(&axle_w)
    }

    /// Computes the sensing state for one reading.
    pub fn step(&mut self, r: &proto::SensorReadings) -> proto::SensingState {
        let dt = match self.last_time_ns {
            Some(t) if r.header.sim_time_ns > t => (r.header.sim_time_ns - t) as f64 * 1e-9,
            _ => 0.0,
        };
        self.last_time_ns = Some(r.header.sim_time_ns);
        let (roll, pitch) = (r.imu.roll_rad, r.imu.pitch_rad);
        let w_from_p = world_from_platform(roll, pitch);
        let p_from_w = w_from_p.inverse();
        let gravity_p = p_from_w * Vector3::new(0.0, 0.0, -self.model.gravity_m_s2);
        let mut legs: [proto::LegSensing; 4] = Default::default();
        let mut points = Vec::with_capacity(4);
        // Each loaded wheel's share: the whole force's z, or (when any leg's cannot be
        // resolved) the sensor's F_z with the weight below the spring, for every leg alike.
        let mut loads = Vec::with_capacity(4);
        let mut sensor_loads = Vec::with_capacity(4);
        for leg in LegId::ALL {
            let i = leg.index();
            let l = &r.legs[i];
            let q = JointAngles::from(l.joint_angles_rad);
            let d = SpringDeflection {
                extension_m: l.spring_extension_m,
                torsion_rad: l.spring_torsion_rad,
            };
            let g = self.model.leg(leg);
            let f4 = self.model.sensor.force_in_sensor(&d);
            // Eq. (6), and what the sensor reads with the wheel in the air at this pose (less
            // when abducted), from one rotation.
            let w_from_4 = world_from_sensor(g, &q, roll, pitch);
            let fw = w_from_4 * f4;
            let ankle_p = self.model.ankle_with_deflection(leg, &q, &d);
            let ankle_w = w_from_p * ankle_p;
            let hanging = self.model.hanging_reading_at_n(&w_from_4);
            let contact = fw.z > -hanging + self.contact_n;
            // The servo's torque by its law (at rest: stiffness × (goal − encoder), limited).
            let abduction_nm = (self.abduction_kp * (l.joint_goals_rad[0] - q[0]))
                .clamp(-self.abduction_max_nm, self.abduction_max_nm);
            // At its end stop the stop, not the servo, carries the abduction moment.
            let free = g.limits[0].min_rad + self.end_stop_rad < q[0]
                && q[0] < g.limits[0].max_rad - self.end_stop_rad;
            let whole = free
                .then(|| {
                    self.model.contact_force_platform(
                        leg,
                        &q,
                        &(p_from_w * fw),
                        abduction_nm,
                        &gravity_p,
                    )
                })
                .flatten()
                .map(|f| w_from_p * f);

            let pushed = fw.x < -self.threshold_n && contact;
            if pushed {
                self.below_s[i] += dt;
            } else {
                self.below_s[i] = 0.0;
            }
            if contact {
                points.push(Point2::new(ankle_w.x, ankle_w.y));
                loads.extend(whole.map(|f| f.z));
                sensor_loads.push(fw.z + hanging);
            }
            legs[i] = proto::LegSensing {
                force_sensor_n: f4.into(),
                force_world_n: fw.into(),
                contact_force_world_n: whole.map(Into::into),
                ankle_platform_m: ankle_p.coords.into(),
                ankle_world_m: ankle_w.coords.into(),
                contact,
                step_detected: pushed && self.below_s[i] >= self.hold_s,
                wheel_travel_m: self.wheel_roll_rad(l, &q, &w_from_p, &w_from_4)
                    * self.model.wheel_radius_m,
            };
        }
        let loads = if loads.len() == points.len() {
            loads
        } else {
            sensor_loads
        };
        let cop = centre_of_pressure(&points, &loads).ok().map(|c| [c.x, c.y]);
        // The sequence number of the readings it answers: a restarted sensing service goes on
        // where the last one stopped, and every receiver's sequence filter accepts it.
        proto::SensingState {
            header: proto::Header::new(r.header.robot.clone(), r.header.seq, r.header.sim_time_ns),
            legs,
            cop_m: cop,
            roll_rad: roll,
            pitch_rad: pitch,
            source_seq: r.header.seq,
            drives_holding: r.drives_holding,
        }
    }
}

/// The sensed force of one leg in {W}, as a vector.
pub fn force_world(s: &proto::SensingState, leg: LegId) -> Vector3<f64> {
    Vector3::from(s.legs[leg.index()].force_world_n)
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    /// Readings at the nominal posture, level, each sensor tip pushed by `forces` (in {W},
    /// the hanging weight taken off), each abduction servo's goal where its torque holds the
    /// leg against that force (no force across the leg plane).
    fn reading(config: &Config, forces: [Vector3<f64>; 4], t_ns: u64) -> proto::SensorReadings {
        let m = RobotModel::from_config(config);
        let gravity = Vector3::new(0.0, 0.0, -m.gravity_m_s2);
        let legs = std::array::from_fn(|i| {
            let g = &m.legs[i];
            let d = m
                .sensor
                .deflection_from_world_force(g, &g.nominal, 0.0, 0.0, &forces[i]);
            let hanging = gravity * (m.hanging_weight_n() / m.gravity_m_s2);
            let tau =
                m.abduction_torque_nm(LegId::ALL[i], &g.nominal, &(forces[i] - hanging), &gravity);
            let mut goals: [f64; 3] = g.nominal.into();
            goals[0] += tau / config.servo.abduction_kp_nm_per_rad;
            proto::LegReading {
                joint_angles_rad: g.nominal.into(),
                spring_extension_m: d.extension_m,
                spring_torsion_rad: d.torsion_rad,
                joint_goals_rad: goals,
                ..Default::default()
            }
        });
        proto::SensorReadings {
            header: proto::Header::new(proto::RobotId::new("t").unwrap(), t_ns / 1_000_000, t_ns),
            legs,
            imu: proto::Imu::default(),
            drives_holding: false,
        }
    }

    #[test]
    fn forces_contacts_and_cop_from_springs() {
        let c = Config::default();
        let mut s = Sensing::new(&c);
        let hang = s.hanging_weight_n();
        let f = [
            Vector3::new(0.0, 0.0, -hang),
            Vector3::new(0.0, 0.0, 20.0),
            Vector3::new(0.0, 0.0, 20.0),
            Vector3::new(0.0, 0.0, 20.0),
        ];
        let out = s.step(&reading(&c, f, 0));
        assert!(!out.legs[0].contact && out.legs[1].contact);
        assert!((out.legs[1].force_world_n[2] - 20.0).abs() < 1e-9);
        // CoP of equal loads on legs 2, 3, 4 is their centroid.
        let cop = out.cop_m.unwrap();
        let a: Vec<_> = [1, 2, 3]
            .iter()
            .map(|&i| out.legs[i].ankle_world_m)
            .collect();
        let cx = (a[0][0] + a[1][0] + a[2][0]) / 3.0;
        assert!((cop[0] - cx).abs() < 1e-9, "{cop:?} vs {cx}");
        // The ankle sits where the deflected FK puts it: ~3 mm above the rigid FK under 20 N.
        let rigid = RobotModel::from_config(&c).nominal_ankles()[1];
        assert!(out.legs[1].ankle_platform_m[2] > rigid.z + 0.003);
    }

    #[test]
    fn the_whole_contact_force_is_unknown_at_an_abduction_end_stop() {
        let c = Config::default();
        let mut s = Sensing::new(&c);
        let f = [Vector3::new(0.0, 0.0, 25.0); 4];
        let out = s.step(&reading(&c, f, 0));
        for l in &out.legs {
            let whole = l.contact_force_world_n.unwrap();
            // The wheel's load: the tip's force and the weight hanging below the spring.
            assert!(
                (whole[2] - 25.0 - s.hanging_weight_n()).abs() < 1e-6,
                "{whole:?}"
            );
            assert!(whole[1].abs() < 1e-6, "{whole:?}");
        }
        let mut r = reading(&c, f, 1_000_000);
        let limit = RobotModel::from_config(&c).legs[2].limits[0].min_rad;
        r.legs[2].joint_angles_rad[0] = limit;
        let out = s.step(&r);
        assert_eq!(out.legs[2].contact_force_world_n, None);
        assert!(out.legs[1].contact_force_world_n.is_some());
    }

    #[test]
    fn the_odometry_counts_the_shanks_turn_beside_the_wheel_encoder() {
        let c = Config::default();
        let r = c.wheel.radius_m;
        let mut s = Sensing::new(&c);
        let f = [Vector3::new(0.0, 0.0, 20.0); 4];
        let first = reading(&c, f, 0);
        let before = s.step(&first);
        // Leg 1's shank turns by 0.3 rad about z4 (θ2 + θ3) on a braked wheel: the wheel turns
        // with it, backwards by 0.3 r. Leg 2's wheel turns forward by 1 rad on its joint: r.
        let mut next = reading(&c, f, 1_000_000);
        next.legs[0].joint_angles_rad[1] += 0.5;
        next.legs[0].joint_angles_rad[2] -= 0.2;
        next.legs[1].wheel_angle_rad += 1.0;
        let after = s.step(&next);
        let rolled = |i: usize| after.legs[i].wheel_travel_m - before.legs[i].wheel_travel_m;
        assert!((rolled(0) + 0.3 * r).abs() < 1e-12, "{}", rolled(0));
        assert!((rolled(1) - r).abs() < 1e-12, "{}", rolled(1));
        assert!(rolled(2).abs() < 1e-12 && rolled(3).abs() < 1e-12);
    }

    #[test]
    fn step_detection_needs_negative_force_held() {
        let c = Config::default();
        let mut s = Sensing::new(&c);
        let push = |fx: f64| {
            [
                Vector3::new(fx, 0.0, 18.0),
                Vector3::new(0.0, 0.0, 18.0),
                Vector3::new(0.0, 0.0, 18.0),
                Vector3::new(0.0, 0.0, 18.0),
            ]
        };
        // A driving wheel reads positive F_x: never a step.
        for k in 0..200 {
            let out = s.step(&reading(&c, push(12.0), k * 1_000_000));
            assert!(!out.legs[0].step_detected);
        }
        // −6 N for less than the hold time: not yet; held longer: detected.
        let mut first = None;
        for k in 200..400u64 {
            let out = s.step(&reading(&c, push(-6.0), k * 1_000_000));
            if out.legs[0].step_detected && first.is_none() {
                first = Some(k);
            }
        }
        let held_ms = first.unwrap() - 200;
        assert!(
            (held_ms as f64 - c.detection.hold_s * 1e3).abs() <= 1.0,
            "detected after {held_ms} ms"
        );
        // The force goes away: the detection clears.
        let out = s.step(&reading(&c, push(0.0), 401_000_000));
        assert!(!out.legs[0].step_detected);
    }
}
