//! Property tests: the decoder never panics, whatever the bytes, and is exact on valid frames.
//!
//! Decoding is strict, so every frame that decodes re-encodes to the very same bytes; that is
//! checked on every `Ok` below.

#![allow(clippy::unwrap_used)]

use hwlv_protocol::*;
use proptest::prelude::*;

mod common;

/// Inputs per never-panic property: 10 000 each (40 000 in all) unless `HWLV_FUZZ_CASES` says
/// otherwise; `HWLV_FUZZ_CASES=250000` gives the million of the reliability run (RELIABILITY.md).
fn cases() -> u32 {
    match std::env::var("HWLV_FUZZ_CASES") {
        Err(_) => 10_000,
        Ok(v) => v.trim().parse().unwrap_or_else(|_| {
            panic!("HWLV_FUZZ_CASES must be a whole number of cases per property, not {v:?}")
        }),
    }
}

/// Any finite f64 (every bit pattern except NaN and ±inf), with small "physical" values mixed in.
fn finite() -> BoxedStrategy<f64> {
    prop_oneof![
        any::<u64>().prop_map(|bits| {
            let v = f64::from_bits(bits);
            if v.is_finite() {
                v
            } else {
                -0.0
            }
        }),
        -10.0..10.0f64,
    ]
    .boxed()
}

fn v2() -> BoxedStrategy<[f64; 2]> {
    prop::array::uniform2(finite()).boxed()
}

fn v3() -> BoxedStrategy<[f64; 3]> {
    prop::array::uniform3(finite()).boxed()
}

fn robot_id() -> BoxedStrategy<RobotId> {
    "[A-Za-z0-9_-]{1,64}"
        .prop_map(|s| RobotId::new(s).unwrap())
        .boxed()
}

fn header() -> BoxedStrategy<Header> {
    (robot_id(), any::<u64>(), any::<u64>())
        .prop_map(|(r, s, t)| Header::new(r, s, t))
        .boxed()
}

fn pose() -> BoxedStrategy<Pose> {
    (v3(), prop::array::uniform4(finite()))
        .prop_map(|(position_m, orientation_xyzw)| Pose {
            position_m,
            orientation_xyzw,
        })
        .boxed()
}

fn sensor_readings() -> BoxedStrategy<SensorReadings> {
    let leg =
        (v3(), v3(), prop::array::uniform4(finite()), v3()).prop_map(|(a, r, s, g)| LegReading {
            joint_angles_rad: a,
            joint_rates_rad_s: r,
            wheel_angle_rad: s[0],
            wheel_rate_rad_s: s[1],
            spring_extension_m: s[2],
            spring_torsion_rad: s[3],
            joint_goals_rad: g,
        });
    let imu = prop::array::uniform4(finite()).prop_map(|v| Imu {
        roll_rad: v[0],
        pitch_rad: v[1],
        roll_rate_rad_s: v[2],
        pitch_rate_rad_s: v[3],
    });
    (header(), prop::array::uniform4(leg), imu, any::<bool>())
        .prop_map(|(header, legs, imu, drives_holding)| SensorReadings {
            header,
            legs,
            imu,
            drives_holding,
        })
        .boxed()
}

fn ground_truth() -> BoxedStrategy<GroundTruth> {
    let contact = (v3(), v3()).prop_map(|(force_n, point_m)| Contact { force_n, point_m });
    let leg = (prop::array::uniform5(pose()), prop::option::of(contact))
        .prop_map(|(links, contact)| LegTruth { links, contact });
    (
        header(),
        pose(),
        v3(),
        v3(),
        prop::array::uniform4(leg),
        any::<u32>(),
        v3(),
    )
        .prop_map(
            |(header, chassis, lin, ang, legs, terrain_contacts, com)| GroundTruth {
                header,
                chassis,
                chassis_linear_velocity_m_s: lin,
                chassis_angular_velocity_rad_s: ang,
                legs,
                terrain_contacts,
                centre_of_mass_m: com,
            },
        )
        .boxed()
}

fn wheel_command() -> BoxedStrategy<WheelCommand> {
    prop_oneof![
        Just(WheelCommand::Brake),
        finite().prop_map(|rad_s| WheelCommand::Velocity { rad_s }),
        Just(WheelCommand::Free),
    ]
    .boxed()
}

fn joint_targets() -> BoxedStrategy<JointTargets> {
    let leg = (v3(), v3(), wheel_command()).prop_map(|(p, v, wheel)| LegJointTarget {
        position_rad: p,
        velocity_rad_s: v,
        wheel,
    });
    (header(), prop::array::uniform4(leg))
        .prop_map(|(header, legs)| JointTargets { header, legs })
        .boxed()
}

fn sensing_state() -> BoxedStrategy<SensingState> {
    let leg = (
        v3(),
        v3(),
        prop::option::of(v3()),
        v3(),
        v3(),
        any::<bool>(),
        any::<bool>(),
        finite(),
    )
        .prop_map(
            |(fs, fw, fc, ap, aw, contact, step_detected, travel)| LegSensing {
                force_sensor_n: fs,
                force_world_n: fw,
                contact_force_world_n: fc,
                ankle_platform_m: ap,
                ankle_world_m: aw,
                contact,
                step_detected,
                wheel_travel_m: travel,
            },
        );
    (
        header(),
        prop::array::uniform4(leg),
        prop::option::of(v2()),
        finite(),
        finite(),
        any::<u64>(),
        any::<bool>(),
    )
        .prop_map(
            |(header, legs, cop_m, roll_rad, pitch_rad, source_seq, drives_holding)| SensingState {
                header,
                legs,
                cop_m,
                roll_rad,
                pitch_rad,
                source_seq,
                drives_holding,
            },
        )
        .boxed()
}

fn leg_command() -> BoxedStrategy<LegCommand> {
    prop_oneof![
        Just(LegCommand::Hold),
        (v3(), finite()).prop_map(|(t, s)| LegCommand::TipPosition {
            target_platform_m: t,
            max_speed_m_s: s
        }),
        v3().prop_map(|v| LegCommand::TipVelocity {
            velocity_world_m_s: v
        }),
        (finite(), finite(), finite()).prop_map(|(f, k, v)| LegCommand::HybridForce {
            force_x_desired_n: f,
            kp_m_s_per_n: k,
            velocity_z_m_s: v
        }),
        (v3(), finite()).prop_map(|(d, s)| LegCommand::ChassisShift {
            delta_world_m: d,
            max_speed_m_s: s
        }),
        finite().prop_map(|w| LegCommand::Drive { wheel_rad_s: w }),
        Just(LegCommand::Brake),
        Just(LegCommand::Coast),
        v3().prop_map(|v| LegCommand::ChassisVelocity {
            velocity_world_m_s: v
        }),
    ]
    .boxed()
}

fn leg_commands() -> BoxedStrategy<LegCommands> {
    (header(), prop::array::uniform4(leg_command()), any::<u64>())
        .prop_map(|(header, legs, source_seq)| LegCommands {
            header,
            legs,
            source_seq,
        })
        .boxed()
}

/// Text of at most `MAX_EVENT_BYTES` bytes (cut at a character boundary).
fn event() -> BoxedStrategy<String> {
    prop::collection::vec(any::<char>(), 0..200)
        .prop_map(|chars| {
            let mut s = String::new();
            for c in chars {
                if s.len() + c.len_utf8() > MAX_EVENT_BYTES {
                    break;
                }
                s.push(c);
            }
            s
        })
        .boxed()
}

fn planner_status() -> BoxedStrategy<PlannerStatus> {
    (
        header(),
        prop::sample::select(Phase::ALL.to_vec()),
        prop::option::of(prop::sample::select(LegId::ALL.to_vec())),
        any::<u8>(),
        prop::collection::vec(v2(), 0..12),
        prop::option::of(v2()),
        prop::option::of(v2()),
        prop::option::of(finite()),
        prop::option::of(event()),
    )
        .prop_map(
            |(header, phase, lifted_leg, legs_climbed, poly, target, measured, mos, event)| {
                PlannerStatus {
                    header,
                    phase,
                    lifted_leg,
                    legs_climbed,
                    support_polygon_m: poly,
                    target_cop_m: target,
                    measured_cop_m: measured,
                    mos_m: mos,
                    event,
                }
            },
        )
        .boxed()
}

fn message() -> BoxedStrategy<Message> {
    prop_oneof![
        sensor_readings().prop_map(Message::from),
        ground_truth().prop_map(Message::from),
        joint_targets().prop_map(Message::from),
        sensing_state().prop_map(Message::from),
        leg_commands().prop_map(Message::from),
        planner_status().prop_map(Message::from),
    ]
    .boxed()
}

/// One edit of a frame.
#[derive(Clone, Debug)]
enum Mutation {
    /// XOR the byte at (index mod len) with a non-zero mask.
    Flip(usize, u8),
    /// Overwrite the byte at (index mod len).
    Set(usize, u8),
    /// Keep only the first (n mod (len + 1)) bytes.
    Truncate(usize),
    /// Insert a byte at (index mod (len + 1)).
    Insert(usize, u8),
    /// Remove the byte at (index mod len).
    Remove(usize),
}

fn mutation() -> BoxedStrategy<Mutation> {
    prop_oneof![
        4 => (any::<usize>(), 1..=u8::MAX).prop_map(|(i, m)| Mutation::Flip(i, m)),
        2 => (any::<usize>(), any::<u8>()).prop_map(|(i, b)| Mutation::Set(i, b)),
        1 => any::<usize>().prop_map(Mutation::Truncate),
        1 => (any::<usize>(), any::<u8>()).prop_map(|(i, b)| Mutation::Insert(i, b)),
        1 => any::<usize>().prop_map(Mutation::Remove),
    ]
    .boxed()
}

fn apply(bytes: &mut Vec<u8>, m: &Mutation) {
    let len = bytes.len();
    match *m {
        Mutation::Flip(i, mask) if len > 0 => bytes[i % len] ^= mask,
        Mutation::Set(i, b) if len > 0 => bytes[i % len] = b,
        Mutation::Truncate(n) => bytes.truncate(n % (len + 1)),
        Mutation::Insert(i, b) => bytes.insert(i % (len + 1), b),
        Mutation::Remove(i) if len > 0 => {
            bytes.remove(i % len);
        }
        _ => {}
    }
}

/// The decoder's contract on arbitrary input: no panic, and anything accepted is canonical.
fn check_any_input(bytes: &[u8]) -> Result<(), TestCaseError> {
    match decode(bytes) {
        Ok(msg) => {
            prop_assert_eq!(encode(&msg), bytes.to_vec());
            let (kind, header) = peek_header(bytes).unwrap();
            prop_assert_eq!(kind, msg.kind());
            prop_assert_eq!(&header, msg.header());
        }
        Err(err) => {
            // The error is typed and names a field.
            prop_assert!(!err.field().is_empty());
            prop_assert!(err.to_string().starts_with(err.field()));
        }
    }
    Ok(())
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(cases()))]

    #[test]
    fn random_bytes_never_panic(bytes in prop::collection::vec(any::<u8>(), 0..1200)) {
        check_any_input(&bytes)?;
        let _ = peek_header(&bytes);
    }

    /// Random bodies behind a valid prefix (and sometimes a valid header), to get past the
    /// magic and version checks.
    #[test]
    fn random_bodies_never_panic(
        kind in 0u8..=7,
        with_header in any::<bool>(),
        body in prop::collection::vec(any::<u8>(), 0..1200),
    ) {
        let mut bytes = b"HWLV".to_vec();
        bytes.extend_from_slice(&PROTOCOL_VERSION.to_le_bytes());
        bytes.push(kind);
        bytes.push(0);
        let mut payload = Vec::new();
        if with_header {
            payload.push(7);
            payload.extend_from_slice(b"hwlv-01");
            payload.extend_from_slice(&[0; 16]);
        }
        payload.extend_from_slice(&body);
        bytes.extend_from_slice(&u32::try_from(payload.len()).unwrap().to_le_bytes());
        bytes.extend_from_slice(&payload);
        // Sealed with a valid checksum, so that the body is what the decoder judges.
        common::seal(&mut bytes);
        check_any_input(&bytes)?;
    }

    #[test]
    fn mutated_frames_never_panic(
        index in 0usize..1000,
        mutations in prop::collection::vec(mutation(), 1..4),
        fix_length in any::<bool>(),
        resealed in any::<bool>(),
    ) {
        // Mutated as they come (the checksum refuses them), or mutated in their content and
        // sealed again with a valid checksum (the decoder then judges what changed).
        let examples = common::variant_examples();
        let mut bytes = encode(&examples[index % examples.len()]);
        if resealed {
            common::unseal(&mut bytes);
        }
        for m in &mutations {
            apply(&mut bytes, m);
        }
        if fix_length && bytes.len() >= FRAME_PREFIX_LEN {
            let len = u32::try_from(bytes.len() - FRAME_PREFIX_LEN).unwrap();
            bytes[8..12].copy_from_slice(&len.to_le_bytes());
        }
        if resealed {
            common::seal(&mut bytes);
        }
        check_any_input(&bytes)?;
    }

    #[test]
    fn mutated_random_messages_never_panic(
        msg in message(),
        mutations in prop::collection::vec(mutation(), 1..3),
    ) {
        let mut bytes = encode(&msg);
        common::unseal(&mut bytes);
        for m in &mutations {
            apply(&mut bytes, m);
        }
        common::seal(&mut bytes);
        check_any_input(&bytes)?;
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(2_000))]

    #[test]
    fn random_valid_messages_round_trip(msg in message()) {
        let bytes = encode(&msg);
        prop_assert_eq!(decode(&bytes), Ok(msg.clone()));
        let mut buf = vec![1, 2, 3];
        encode_into(&msg, &mut buf);
        prop_assert_eq!(&buf, &bytes);
        let (kind, header) = peek_header(&bytes).unwrap();
        prop_assert_eq!(kind, msg.kind());
        prop_assert_eq!(&header, msg.header());
    }
}
