//! Building the plant: the chassis, each leg's multibody, the sensor springs, the servos, the
//! wheels and the terrain colliders, from the robot model and the configuration.

use super::*;

impl Plant {
    /// Builds the robot in its nominal posture, standing on `terrain` at x = y = 0.
    pub fn new(config: &Config, terrain: &Terrain) -> Result<Plant, PlantError> {
        let model = RobotModel::from_config(config);
        let robot = proto::RobotId::new(config.robot.id.clone())
            .map_err(|e| PlantError::RobotId(e.to_string()))?;
        let mut bodies = RigidBodySet::new();
        let mut colliders = ColliderSet::new();
        let mut impulse_joints = ImpulseJointSet::new();
        let mut multibody_joints = MultibodyJointSet::new();
        let friction = config.environment.ground_friction as f32;
        let robot_groups =
            InteractionGroups::new(ROBOT_GROUP, TERRAIN_GROUP, InteractionTestMode::And);
        let terrain_groups =
            InteractionGroups::new(TERRAIN_GROUP, ROBOT_GROUP, InteractionTestMode::And);

        // Terrain: one fixed body, one box per step (no seams on any tread).
        let ground = bodies.insert(RigidBodyBuilder::fixed());
        let mut terrain_colliders = Vec::new();
        let [gx, gy] = terrain.ground_size_m;
        terrain_colliders.push(
            colliders.insert_with_parent(
                ColliderBuilder::cuboid(
                    (gx / 2.0) as f32,
                    (gy / 2.0) as f32,
                    (GROUND_THICKNESS_M / 2.0) as f32,
                )
                .translation(Vector::new(0.0, 0.0, (-GROUND_THICKNESS_M / 2.0) as f32))
                .friction(friction)
                .collision_groups(terrain_groups),
                ground,
                &mut bodies,
            ),
        );
        for s in &terrain.steps {
            terrain_colliders.push(
                colliders.insert_with_parent(
                    ColliderBuilder::cuboid(
                        (s.length_m / 2.0) as f32,
                        (gy / 2.0) as f32,
                        (s.height_m / 2.0) as f32,
                    )
                    .translation(Vector::new(
                        (s.start_x_m + s.length_m / 2.0) as f32,
                        0.0,
                        (s.height_m / 2.0) as f32,
                    ))
                    .friction(friction)
                    .collision_groups(terrain_groups),
                    ground,
                    &mut bodies,
                ),
            );
        }

        // Chassis at the height where the nominal wheels just touch the terrain under them.
        let q0 = model.nominal_angles();
        let ankles = model.nominal_ankles();
        let lowest = ankles.iter().map(|a| a.z).fold(f64::INFINITY, f64::min);
        let under = ankles
            .iter()
            .map(|a| terrain.height_at(a.x))
            .fold(0.0, f64::max);
        let z0 = under - lowest + model.wheel_radius_m + hwlv_model::robot::START_CLEARANCE_M;
        let world_from_platform = Isometry3::translation(0.0, 0.0, z0);
        let half = model.chassis_size_m / 2.0;
        let chassis = bodies.insert(
            RigidBodyBuilder::dynamic()
                .translation(Vector::new(0.0, 0.0, z0 as f32))
                .can_sleep(false),
        );
        let chassis_collider = colliders.insert_with_parent(
            ColliderBuilder::cuboid(half.x as f32, half.y as f32, half.z as f32)
                .mass(model.body_mass_kg as f32)
                .friction(friction)
                .collision_groups(robot_groups),
            chassis,
            &mut bodies,
        );

        let servo = &config.servo;
        let link_r = config.sim.link_radius_m as f32;
        let mut legs = Vec::with_capacity(4);
        for leg in LegId::ALL {
            let g = model.leg(leg);
            let q = q0[leg.index()];
            let frames = g.frames_in_platform(&q);
            let mass = model.leg_mass_points(leg, &q);
            let hwlv_model::robot::LegJoints {
                hip: hip0,
                frame2: f2,
                knee,
                pivot,
                slider_top,
                ankle,
            } = model.leg_joints(leg, &q);
            let shank_dir = (ankle - knee) / g.l3_m;
            let w = |p: &Point3<f64>| world_from_platform * p;
            // Joint axes in the world at build time: z0 = x_P for θ1; z2 (= z3 = z4) for the
            // rest; x4 along the shank for the prismatic joint.
            let axis_hip = Vector3::x();
            let axis_knee = frames[1].rotation * Vector3::z();
            let axis_shank = shank_dir;
            // Every body starts axis-aligned with its origin at its joint, so each joint's axis
            // and anchor are the same vectors in both bodies' frames.
            let mk_body = |bodies: &mut RigidBodySet, origin: &Point3<f64>| {
                bodies.insert(
                    RigidBodyBuilder::dynamic()
                        .translation(v32(&w(origin).coords))
                        .can_sleep(false),
                )
            };
            // A link body with its origin at `from` and a capsule from `from` to `to`.
            let mut link =
                |bodies: &mut RigidBodySet, from: &Point3<f64>, to: &Point3<f64>, kg: f64| {
                    let body = mk_body(bodies, from);
                    let collider = ColliderBuilder::capsule_from_endpoints(
                        Vector::ZERO,
                        v32(&(to - from)),
                        link_r,
                    )
                    .mass(kg as f32)
                    .friction(friction)
                    .collision_groups(robot_groups);
                    colliders.insert_with_parent(collider, body, bodies);
                    body
                };
            let half_sensor = model.leg_masses.sensor_kg / 2.0;
            let hip = link(&mut bodies, &hip0, &f2, model.leg_masses.hip_kg);
            let thigh = link(&mut bodies, &f2, &knee, model.leg_masses.thigh_kg);
            let shank = link(&mut bodies, &knee, &pivot, model.leg_masses.shank_kg);
            let arm = link(&mut bodies, &pivot, &slider_top, half_sensor);
            let slider = link(&mut bodies, &slider_top, &ankle, half_sensor);
            let wheel = mk_body(&mut bodies, &ankle);
            let r = model.wheel_radius_m as f32;
            let wheel_shape = match config.wheel.shape {
                WheelShape::Ball => ColliderBuilder::ball(r),
                // Rapier's cylinder runs along y; the axle is z4, along −y at θ1 = 0.
                WheelShape::Cylinder => {
                    ColliderBuilder::cylinder((model.wheel_width_m / 2.0) as f32, r)
                }
            };
            let wheel_collider = colliders.insert_with_parent(
                wheel_shape
                    .mass(model.leg_masses.wheel_kg as f32)
                    .friction(friction)
                    .collision_groups(robot_groups),
                wheel,
                &mut bodies,
            );
            debug_assert!((mass.wheel_m - ankle).norm() < 1e-12);

            // θ1: impulse joint chassis → hip, force-based PD motor with a torque limit.
            let hip_joint = RevoluteJointBuilder::new(v32(&axis_hip))
                .local_anchor1(v32(&hip0.coords))
                .local_anchor2(Vector::ZERO)
                .limits([
                    (g.limits[0].min_rad - q[0]) as f32,
                    (g.limits[0].max_rad - q[0]) as f32,
                ])
                .motor_model(MotorModel::ForceBased)
                .motor_position(
                    0.0,
                    (servo.abduction_kp_nm_per_rad * half_angle_secant(0.0, 0.0)) as f32,
                    servo.abduction_kd_nm_s_per_rad as f32,
                )
                .motor_max_force(servo.hip_max_torque_nm as f32);
            let hip_joint = impulse_joints.insert(chassis, hip, hip_joint, true);

            let rel = |a: &Point3<f64>, b: &Point3<f64>| v32(&(a - b));
            let revolute = |axis: &Vector3<f64>, anchor1: Vector, limits: Option<[f64; 2]>| {
                let mut j = RevoluteJointBuilder::new(v32(axis))
                    .local_anchor1(anchor1)
                    .local_anchor2(Vector::ZERO);
                if let Some(l) = limits {
                    j = j.limits([l[0] as f32, l[1] as f32]);
                }
                j
            };
            let lim = |k: usize| Some([g.limits[k].min_rad - q[k], g.limits[k].max_rad - q[k]]);
            let j_thigh = multibody_joints
                .insert(
                    hip,
                    thigh,
                    revolute(&axis_knee, rel(&f2, &hip0), lim(1)),
                    true,
                )
                .ok_or(PlantError::Joint("hip pitch"))?;
            let j_shank = multibody_joints
                .insert(
                    thigh,
                    shank,
                    revolute(&axis_knee, rel(&knee, &f2), lim(2)),
                    true,
                )
                .ok_or(PlantError::Joint("knee"))?;
            // Torsion coordinate φ about +z4; the paper's θ − θ0 = −φ (sensor.rs).
            let tl = config.sensor.torsion_limits_rad;
            let j_arm = multibody_joints
                .insert(
                    shank,
                    arm,
                    revolute(&axis_knee, rel(&pivot, &knee), Some([-tl[1], -tl[0]])),
                    true,
                )
                .ok_or(PlantError::Joint("sensor torsion"))?;
            let el = config.sensor.extension_limits_m;
            let prismatic = PrismaticJointBuilder::new(v32(&axis_shank))
                .local_anchor1(rel(&slider_top, &pivot))
                .local_anchor2(Vector::ZERO)
                .limits([el[0] as f32, el[1] as f32]);
            let j_slider = multibody_joints
                .insert(arm, slider, prismatic, true)
                .ok_or(PlantError::Joint("sensor prismatic"))?;
            let j_wheel = multibody_joints
                .insert(
                    slider,
                    wheel,
                    revolute(&axis_knee, rel(&ankle, &slider_top), None),
                    true,
                )
                .ok_or(PlantError::Joint("wheel"))?;

            legs.push(LegParts {
                bodies: [hip, thigh, shank, arm, slider, wheel],
                wheel_collider,
                hip_joint,
                mb_joints: [j_thigh, j_shank, j_arm, j_slider, j_wheel],
                q_build: q,
                hip_axis_local: axis_hip,
            });
        }
        let legs: [LegParts; 4] = legs.try_into().map_err(|_| PlantError::Joint("leg"))?;

        let servos = std::array::from_fn(|i| LegServo {
            position_rad: [q0[i][0], q0[i][1], q0[i][2]],
            velocity_rad_s: [0.0; 3],
            wheel: proto::WheelCommand::Brake,
            wheel_target_rad: 0.0,
        });
        let params = IntegrationParameters {
            dt: config.sim.time_step_s as f32,
            num_solver_iterations: config.sim.solver_substeps as usize,
            num_internal_pgs_iterations: config.sim.pgs_iterations as usize,
            ..Default::default()
        };

        let mut plant = Plant {
            model,
            config: config.clone(),
            robot,
            gravity: Vector::new(0.0, 0.0, -config.environment.gravity_m_s2 as f32),
            params,
            pipeline: PhysicsPipeline::new(),
            islands: IslandManager::new(),
            broad_phase: DefaultBroadPhase::default(),
            narrow_phase: NarrowPhase::new(),
            bodies,
            colliders,
            impulse_joints,
            multibody_joints,
            soft_bodies: SoftBodySet::new(),
            ccd: CCDSolver::new(),
            chassis,
            chassis_collider,
            terrain_colliders,
            legs,
            servos,
            noise: Noise {
                state: config.sim.seed,
            },
            tick: 0,
            counts: TargetCounts::default(),
            torques: [[0.0; 4]; 4],
            since_targets_s: 0.0,
            watchdog_armed: false,
            holding: false,
        };
        plant.configure_springs();
        Ok(plant)
    }
}
