//! Diagnostic: the direct loop on a step, printing every phase change with the ground truth
//! (chassis pose and yaw, wheel contacts) beside what the planner saw: each leg's sensed and
//! true force in {4} and its whole contact-force estimate against the truth; at the end the
//! support-load deviation of each lifted leg's judged phases (median, p90, p99, max). With
//! `HWLV_TRACE_FROM=T`, every 50 ticks from sim time T: the CoG's offset from the support
//! triangle's centroid as the planner's CoG hold sees it (model CoG at the encoders' angles,
//! IMU-levelled) beside the true one, the chassis, and each leg's ankle, force and contact; and
//! at each touch of a link other than a wheel, where the knees and wheels truly are against the
//! step's edge.
//!
//! `cargo run --release -p hwlv-tests --example climb_trace -- HEIGHT [SECONDS] [STEP_X]`
//! (`HWLV_STEP_AHEAD=D`: the step D before the front wheels instead, as `hwlv climb` places it;
//! `HWLV_PLANT_CONFIG=FILE`: the plant's own config, as `--plant-config`)
#![allow(clippy::unwrap_used)]

use hwlv_cores::leg_control::{CommandPairing, LegControl};
use hwlv_cores::metrics::ClimbObserver;
use hwlv_cores::planner::GaitPlanner;
use hwlv_cores::sensing::Sensing;
use hwlv_model::{Config, LegId};
use hwlv_shells::direct::TargetDelay;
use hwlv_sim::{Plant, Terrain};

fn yaw_deg(q: [f64; 4]) -> f64 {
    let [x, y, z, w] = q;
    (2.0 * (w * z + x * y))
        .atan2(1.0 - 2.0 * (y * y + z * z))
        .to_degrees()
}

fn main() {
    let args: Vec<f64> = std::env::args()
        .skip(1)
        .map(|a| a.parse().unwrap())
        .collect();
    let height = args.first().copied().unwrap_or(0.08);
    let seconds = args.get(1).copied().unwrap_or(200.0);
    let step_x_arg = args.get(2).copied().unwrap_or(0.5);
    // HWLV_CONFIG=FILE replaces the embedded default.
    let cfg = match std::env::var_os("HWLV_CONFIG") {
        Some(f) => Config::from_file(std::path::Path::new(&f)).unwrap(),
        None => Config::default(),
    };
    // HWLV_STEP_AHEAD=D places the step as the climb command does (D before the front wheels).
    let terrain = match std::env::var("HWLV_STEP_AHEAD") {
        Ok(d) => Terrain::step_ahead(&cfg, height, d.parse().unwrap()),
        Err(_) => Terrain::with_step(cfg.terrain.ground_size_m, step_x_arg, height, 2.0),
    };
    // The step's face, wherever it was placed.
    let step_x = terrain.steps.first().map_or(step_x_arg, |b| b.start_x_m);
    // HWLV_PLANT_CONFIG=FILE: the plant's own config (model error, sensor noise).
    let plant_cfg = match std::env::var_os("HWLV_PLANT_CONFIG") {
        Some(f) => Config::from_file(std::path::Path::new(&f)).unwrap(),
        None => cfg.clone(),
    };
    let mut plant = Plant::new(&plant_cfg, &terrain).unwrap();
    let mut sensing = Sensing::new(&cfg);
    let mut planner = GaitPlanner::new(&cfg).unwrap();
    let mut control = LegControl::new(&cfg);
    let dt = plant.time_step_s();
    let mut seen = 0;
    let mut last_contacts = 0;
    let mut observer = ClimbObserver::new(plant.model().total_weight_n(), cfg.planner.max_tilt_deg);
    let mut whole = ClimbObserver::new(plant.model().total_weight_n(), cfg.planner.max_tilt_deg);
    let mut previous_phase = hwlv_protocol::Phase::Idle;
    let mut ticks = 0u64;
    let mut devs: std::collections::BTreeMap<(usize, String), Vec<f64>> = Default::default();
    let trace_from: Option<f64> = std::env::var("HWLV_TRACE_FROM")
        .ok()
        .map(|v| v.parse().unwrap());
    let mut min_mos = f64::INFINITY;
    // As in `run_direct`: leg control answers each state with the commands of the one before,
    // the plant applies the targets of the tick before.
    let mut pairing = CommandPairing::with_stale(cfg.control.command_stale_s);
    let mut delay = TargetDelay::default();
    let mut linger = (10.0 / dt).round() as u64;
    // The least room any support leg's abduction (encoder) kept to its limits while a leg was
    // lifted, deg, with when and which.
    let mut least_room: Option<(f64, f64, LegId)> = None;
    for _ in 0..(seconds / dt) as u64 {
        // Read once a tick: each reading draws the sensors' noise.
        let readings = plant.sensors();
        let s = sensing.step(&readings);
        let (cmds, status) = planner.step(&s);
        pairing.push_state(s);
        pairing.push_commands(cmds);
        let (s, c) = pairing.answerable().unwrap();
        let t = control.step(&s, &c, dt);
        plant.set_targets(&delay.push(t.legs.clone()));
        plant.step();
        let truth = plant.truth();
        observer.observe(status.phase, status.lifted_leg, &truth);
        if let Some(free) = status.lifted_leg {
            for l in LegId::ALL.into_iter().filter(|l| *l != free) {
                let lim = plant.model().leg(l).limits[0];
                let q = readings.legs[l.index()].joint_angles_rad[0];
                let room = (q - lim.min_rad).min(lim.max_rad - q).to_degrees();
                if least_room.is_none_or(|(r, ..)| room < r) {
                    least_room = Some((room, s.header.sim_time_ns as f64 * 1e-9, l));
                }
            }
            // Each judged tick's load deviation, by lifted leg and phase (for percentiles).
            let judged = matches!(
                status.phase,
                hwlv_protocol::Phase::Climbing
                    | hwlv_protocol::Phase::EndOfStep
                    | hwlv_protocol::Phase::Touchdown
            );
            let contacts: Vec<&hwlv_protocol::Contact> = LegId::ALL
                .iter()
                .filter(|l| **l != free)
                .filter_map(|l| truth.legs[l.index()].contact.as_ref())
                .collect();
            let sup: Vec<f64> = contacts.iter().map(|c| c.force_n[2]).collect();
            if judged && truth.legs[free.index()].contact.is_none() && sup.len() == 3 {
                let share = plant.model().total_weight_n() / 3.0;
                // The largest of three loads' deviations from W/3, recorded under `what`.
                let mut record = |loads: &[f64], what: String| {
                    let dev = loads
                        .iter()
                        .map(|f| (f - share).abs() / share)
                        .fold(0.0, f64::max);
                    devs.entry((free.index(), what)).or_default().push(dev);
                };
                record(&sup, format!("{:?}", status.phase));
                // The loads the centre of mass alone would give (statics without horizontal
                // forces at the contacts): what placing the CoG can reach.
                let pts: Vec<[f64; 3]> = contacts.iter().map(|c| c.point_m).collect();
                let com = truth.centre_of_mass_m;
                let a = nalgebra::Matrix3::from_fn(|r, k| match r {
                    0 => 1.0,
                    1 => pts[k][0] - com[0],
                    _ => pts[k][1] - com[1],
                });
                let total: f64 = sup.iter().sum();
                if let Some(f) = a.lu().solve(&nalgebra::Vector3::new(total, 0.0, 0.0)) {
                    record(f.as_slice(), format!("{:?} CoG-only", status.phase));
                }
            }
        }
        let before = whole.metrics().min_mos_m;
        whole.observe(status.phase, status.lifted_leg, &truth);
        let after = whole.metrics().min_mos_m;
        if let Some(m) = after.filter(|m| *m < 0.02 && before != after) {
            println!(
                "  !! {:.3} {:?} {:?}: MoS {m:.4} m (ground truth), below 0.02 m",
                s.header.sim_time_ns as f64 * 1e-9,
                status.phase,
                status.lifted_leg,
            );
        }
        ticks += 1;
        if truth.terrain_contacts != last_contacts {
            println!(
                "  !! {:.3} {:?} {:?}: {} terrain contacts by a body other than a wheel {:?}",
                s.header.sim_time_ns as f64 * 1e-9,
                status.phase,
                status.lifted_leg,
                truth.terrain_contacts,
                plant.terrain_contact_parts()
            );
            last_contacts = truth.terrain_contacts;
            // The planner's model of how far each leg's links pass from the edge, at the true
            // edge (level chassis assumed), beside what the plant found.
            let ch = truth.chassis.position_m;
            let clear: Vec<String> = LegId::ALL
                .iter()
                .map(|l| {
                    let a = nalgebra::Point3::from(s.legs[l.index()].ankle_platform_m);
                    let Some(q) = plant.model().leg(*l).inverse_or_nearest(&a, 0.0) else {
                        return format!("{l} out of reach");
                    };
                    let edge = nalgebra::Point2::new(step_x - ch[0], height - ch[2]);
                    let enc = hwlv_model::kinematics::JointAngles::from(
                        readings.legs[l.index()].joint_angles_rad,
                    );
                    // The truth: the knee (the shank body's origin) to the wheel centre.
                    let lt = &truth.legs[l.index()].links;
                    let (k, w) = (lt[2].position_m, lt[4].position_m);
                    let (px, pz) = (step_x - k[0], height - k[2]);
                    let (dx, dz) = (w[0] - k[0], w[2] - k[2]);
                    let t = ((px * dx + pz * dz) / (dx * dx + dz * dz)).clamp(0.0, 1.0);
                    let true_d = ((px - t * dx).powi(2) + (pz - t * dz).powi(2)).sqrt()
                        - cfg.sim.link_radius_m;
                    format!(
                        "{l} {:.3} (true knee-wheel {true_d:.3}, encoders {:.3})",
                        plant.model().links_distance_xz_m(*l, &q.angles, &edge)
                            - cfg.sim.link_radius_m,
                        plant.model().links_distance_xz_m(*l, &enc, &edge) - cfg.sim.link_radius_m
                    )
                })
                .collect();
            println!(
                "       modelled clearance from the edge: {}",
                clear.join(", ")
            );
            // Where each leg's knee and wheel truly are against the edge (x, z in {W}).
            let at: Vec<String> = LegId::ALL
                .iter()
                .map(|l| {
                    let lt = &truth.legs[l.index()].links;
                    let (k, w) = (lt[2].position_m, lt[4].position_m);
                    format!(
                        "{l} knee ({:+.3},{:.3}) wheel ({:+.3},{:.3})",
                        k[0] - step_x,
                        k[2],
                        w[0] - step_x,
                        w[2]
                    )
                })
                .collect();
            println!("       true, x from the edge: {}", at.join(", "));
        }
        let _ = &mut min_mos;
        let now = s.header.sim_time_ns as f64 * 1e-9;
        if trace_from.is_some_and(|t0| now >= t0) && s.header.seq.is_multiple_of(50) {
            let p = truth.chassis.position_m;
            let legs: Vec<String> = LegId::ALL
                .iter()
                .map(|l| {
                    let i = l.index();
                    let c = truth.legs[i].contact.as_ref();
                    format!(
                        "{l} a({:.3},{:.3}) F({:.1},{:.1}) c{}",
                        s.legs[i].ankle_platform_m[0],
                        s.legs[i].ankle_platform_m[2],
                        s.legs[i].force_world_n[0],
                        s.legs[i].force_world_n[2],
                        c.map_or("air".into(), |c| format!(
                            "({:.3},{:.3} f{:.1},{:.1})",
                            c.point_m[0], c.point_m[2], c.force_n[0], c.force_n[2]
                        ))
                    )
                })
                .collect();
            // The CoG offset from the support centroid the planner's CoG hold sees (the model
            // at the encoders' angles, levelled by the IMU), beside the true one.
            let offsets = status.lifted_leg.map(|free| {
                let support: Vec<LegId> = LegId::ALL.into_iter().filter(|l| *l != free).collect();
                let q = readings
                    .legs
                    .clone()
                    .map(|l| hwlv_model::kinematics::JointAngles::from(l.joint_angles_rad));
                let cog = plant
                    .model()
                    .centre_of_gravity_ground(&q, s.roll_rad, s.pitch_rad);
                let mean = |f: &dyn Fn(LegId) -> [f64; 3]| {
                    support
                        .iter()
                        .map(|l| f(*l))
                        .fold([0.0; 2], |m, a| [m[0] + a[0] / 3.0, m[1] + a[1] / 3.0])
                };
                let seen = mean(&|l| s.legs[l.index()].ankle_world_m);
                let truth_c = mean(&|l| {
                    truth.legs[l.index()]
                        .contact
                        .as_ref()
                        .map_or([f64::NAN; 3], |c| c.point_m)
                });
                let com = truth.centre_of_mass_m;
                format!(
                    "CoG-centroid seen ({:+.4},{:+.4}) true ({:+.4},{:+.4})",
                    cog.x - seen[0],
                    cog.y - seen[1],
                    com[0] - truth_c[0],
                    com[1] - truth_c[1]
                )
            });
            println!(
                "  t {now:.2} {:?} {} ch({:.3},{:.3},{:.3}) yaw {:+.2} {}",
                planner.phase(),
                offsets.unwrap_or_default(),
                p[0],
                p[1],
                p[2],
                yaw_deg(truth.chassis.orientation_xyzw),
                legs.join(" | ")
            );
        }
        while seen < planner.events().len() {
            let e = &planner.events()[seen];
            seen += 1;
            let m = observer.metrics();
            if m.three_leg_ticks > 0 {
                println!(
                    "          (previous phase {:?} on three legs: min MoS {:?}, max imbalance {:?})",
                    previous_phase, m.min_mos_m, m.max_load_imbalance
                );
            }
            observer = ClimbObserver::new(plant.model().total_weight_n(), cfg.planner.max_tilt_deg);
            previous_phase = e.phase;
            let p = truth.chassis.position_m;
            let contacts: Vec<String> = LegId::ALL
                .iter()
                .map(|l| match &truth.legs[l.index()].contact {
                    Some(c) => format!(
                        "{l}:({:.3},{:.3},{:.3}) Fz{:.1}",
                        c.point_m[0], c.point_m[1], c.point_m[2], c.force_n[2]
                    ),
                    None => format!("{l}:air"),
                })
                .collect();
            println!(
                "{:7.3} {:>5} {:?} | {} | chassis ({:.3},{:.3},{:.3}) yaw {:+.2}° pitch {:+.2}° | {}",
                e.t_s,
                e.leg.map_or("-".into(), |l| l.to_string()),
                e.phase,
                e.note,
                p[0],
                p[1],
                p[2],
                yaw_deg(truth.chassis.orientation_xyzw),
                s.pitch_rad.to_degrees(),
                contacts.join(" ")
            );
            let fs: Vec<String> = s
                .legs
                .iter()
                .map(|l| format!("({:.1},{:.1})", l.force_world_n[0], l.force_world_n[2]))
                .collect();
            println!("          sensed F (x,z) {}", fs.join(" "));
            let tf: Vec<String> = truth
                .legs
                .iter()
                .map(|l| {
                    l.contact.as_ref().map_or("air".into(), |c| {
                        format!(
                            "({:.1},{:.1},{:.1})",
                            c.force_n[0], c.force_n[1], c.force_n[2]
                        )
                    })
                })
                .collect();
            println!("          true contact F (x,y,z) in W {}", tf.join(" "));
            let ap: Vec<String> = s
                .legs
                .iter()
                .map(|l| {
                    let a = l.ankle_platform_m;
                    format!("({:.3},{:.3},{:.3})", a[0], a[1], a[2])
                })
                .collect();
            println!("          ankles in P {}", ap.join(" "));
            // The true contact force (less the wheel's weight) and the sensed one, in {4}.
            let fs_model = hwlv_model::sensor::ForceSensor::from_config(&cfg.sensor);
            let rd = readings.clone();
            let f4: Vec<String> = LegId::ALL
                .iter()
                .map(|l| {
                    let r = &rd.legs[l.index()];
                    let q = hwlv_model::kinematics::JointAngles::from(r.joint_angles_rad);
                    let d = hwlv_model::sensor::SpringDeflection {
                        extension_m: r.spring_extension_m,
                        torsion_rad: r.spring_torsion_rad,
                    };
                    let rot = hwlv_model::sensor::world_from_sensor(
                        plant.model().leg(*l),
                        &q,
                        rd.imu.roll_rad,
                        rd.imu.pitch_rad,
                    );
                    let sensed = fs_model.force_in_sensor(&d);
                    let t = truth.legs[l.index()]
                        .contact
                        .as_ref()
                        .map_or(nalgebra::Vector3::zeros(), |c| {
                            nalgebra::Vector3::from(c.force_n)
                        });
                    let t4 = rot.inverse() * t;
                    let x4 = rot * nalgebra::Vector3::x();
                    format!(
                        "{l} q({:.0},{:.0},{:.0})deg x4({:.2},{:.2},{:.2}) sensed4({:.1},{:.1}) true4({:.1},{:.1},{:.1}) tors {:.3}",
                        q.x.to_degrees(), q.y.to_degrees(), q.z.to_degrees(),
                        x4.x, x4.y, x4.z, sensed.x, sensed.y, t4.x, t4.y, t4.z, d.torsion_rad
                    )
                })
                .collect();
            println!("          in {{4}}: {}", f4.join(" | "));
            let est: Vec<String> = LegId::ALL
                .iter()
                .map(|l| {
                    let e = s.legs[l.index()]
                        .contact_force_world_n
                        .unwrap_or([f64::NAN; 3]);
                    let t = truth.legs[l.index()]
                        .contact
                        .as_ref()
                        .map_or([0.0; 3], |c| c.force_n);
                    format!(
                        "{l} est({:.1},{:.1},{:.1}) true({:.1},{:.1},{:.1})",
                        e[0], e[1], e[2], t[0], t[1], t[2]
                    )
                })
                .collect();
            println!("          whole force: {}", est.join(" | "));
            let com = truth.centre_of_mass_m;
            let ch = truth.chassis.position_m;
            println!(
                "          CoM - chassis ({:.3},{:.3}); target CoP {:?}; measured CoP {:?}",
                com[0] - ch[0],
                com[1] - ch[1],
                status.target_cop_m,
                status.measured_cop_m
            );
            let est = planner.tread_estimates_m(&s);
            let real: Vec<String> = LegId::ALL
                .iter()
                .map(|l| {
                    format!(
                        "{l} est {:?} true {:.3}",
                        est[l.index()].map(|e| (e * 1000.0).round() / 1000.0),
                        plant.wheel_centre(*l).x - step_x
                    )
                })
                .collect();
            println!("          tread {}", real.join(", "));
            if let Some(free) = status.lifted_leg {
                let pts: Vec<[f64; 3]> = LegId::ALL
                    .iter()
                    .filter(|l| **l != free)
                    .filter_map(|l| truth.legs[l.index()].contact.as_ref().map(|c| c.point_m))
                    .collect();
                if pts.len() == 3 {
                    let cx = pts.iter().map(|p| p[0]).sum::<f64>() / 3.0;
                    let cy = pts.iter().map(|p| p[1]).sum::<f64>() / 3.0;
                    let ccop = s.cop_m.map(|c| [c[0] + ch[0], c[1] + ch[1]]);
                    println!(
                        "          truth CoM - centroid of the three ({:+.4},{:+.4}); sensed CoP - truth CoM {:?}",
                        com[0] - cx,
                        com[1] - cy,
                        ccop.map(|c| [c[0] - com[0], c[1] - com[1]])
                    );
                }
            }
        }
        // As `run_direct`, 10 s on after the planner's end (a failure's safe stance shows).
        if planner.finished() {
            if linger == 0 {
                break;
            }
            linger -= 1;
        }
    }
    println!("failure: {:?}", planner.failure());
    let m = whole.metrics();
    println!("fall: {:?}", m.fall);
    for ((leg, phase), mut v) in devs {
        v.sort_by(f64::total_cmp);
        let q = |p: f64| v[((v.len() - 1) as f64 * p) as usize];
        println!(
            "load deviation leg{} {phase}: {} ticks, p50 {:.3} p90 {:.3} p99 {:.3} max {:.3}",
            leg + 1,
            v.len(),
            q(0.5),
            q(0.9),
            q(0.99),
            q(1.0)
        );
    }
    if let Some((room, t, l)) = least_room {
        println!(
            "least abduction room of a support leg on three legs: {room:.2}° ({l} at {t:.3} s)"
        );
    }
    println!(
        "whole run: {ticks} ticks, links on the terrain {} ticks ({:.1}%), min MoS {:?}, max imbalance {:?}",
        m.non_wheel_contact_ticks,
        100.0 * m.non_wheel_contact_ticks as f64 / ticks.max(1) as f64,
        m.min_mos_m,
        m.max_load_imbalance
    );
}
