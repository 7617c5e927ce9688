//! Round trips and refusals of the wire codec, through the public API only.

#![allow(clippy::unwrap_used)]

use hwlv_protocol::*;

mod common;

// The tests edit a frame's content (everything before its checksum); `decode` and `peek_header`
// here seal it with its checksum first, so that each edit is judged on what it changed. The
// checksum itself is tested on whole frames (`a_corrupted_frame_is_refused_by_its_checksum`).

/// A frame's content: its bytes before the checksum.
fn content(msg: &Message) -> Vec<u8> {
    let mut bytes = encode(msg);
    common::unseal(&mut bytes);
    bytes
}

fn frame(msg: impl Into<Message>) -> Vec<u8> {
    content(&msg.into())
}

/// The content with its checksum after it: a whole frame.
fn sealed(content: &[u8]) -> Vec<u8> {
    let mut bytes = content.to_vec();
    common::seal(&mut bytes);
    bytes
}

fn decode(content: &[u8]) -> Result<Message, DecodeError> {
    hwlv_protocol::decode(&sealed(content))
}

fn peek_header(content: &[u8]) -> Result<(MessageKind, Header), DecodeError> {
    hwlv_protocol::peek_header(&sealed(content))
}

#[test]
fn a_corrupted_frame_is_refused_by_its_checksum() {
    for msg in common::variant_examples() {
        let whole = encode(&msg);
        assert_eq!(hwlv_protocol::decode(&whole).as_ref(), Ok(&msg));
        let n = whole.len();
        // The checksum is the CRC-32 of the bytes before it, little-endian.
        assert_eq!(
            whole[n - CHECKSUM_LEN..],
            checksum(&whole[..n - CHECKSUM_LEN]).to_le_bytes()
        );
        for at in [6, 7, 8, 12, n / 2, n - 1] {
            let mut broken = whole.clone();
            broken[at] ^= 0x10;
            let err = hwlv_protocol::decode(&broken).unwrap_err();
            assert!(
                matches!(err, DecodeError::ChecksumMismatch { .. }),
                "{} byte {at}: {err}",
                msg.kind()
            );
            assert!(err.to_string().starts_with("frame.checksum: "), "{err}");
            assert!(hwlv_protocol::peek_header(&broken).is_err());
            // Resealed, the same bytes are judged on their content.
            reseal(&mut broken);
            assert!(!matches!(
                hwlv_protocol::decode(&broken),
                Err(DecodeError::ChecksumMismatch { .. })
            ));
        }
    }
}

/// Rewrites the frame's length field to match its current size.
fn fix_length(bytes: &mut [u8]) {
    let len = u32::try_from(bytes.len() - FRAME_PREFIX_LEN).unwrap();
    bytes[8..12].copy_from_slice(&len.to_le_bytes());
}

/// Offset of the body (after prefix and header) in a frame of the example robot.
fn body_offset() -> usize {
    FRAME_PREFIX_LEN + 1 + common::robot().as_str().len() + 16
}

#[test]
fn every_example_round_trips() {
    let examples = common::variant_examples();
    for kind in MessageKind::ALL {
        assert!(examples.iter().any(|m| m.kind() == kind), "{kind}");
    }
    for msg in &examples {
        let bytes = content(msg);
        assert_eq!(decode(&bytes).as_ref(), Ok(msg), "{}", msg.kind());
        let (kind, header) = peek_header(&bytes).unwrap();
        assert_eq!(kind, msg.kind());
        assert_eq!(&header, msg.header());
    }
}

#[test]
fn variant_coverage() {
    let examples = common::variant_examples();
    let commands: Vec<&LegCommand> = examples
        .iter()
        .filter_map(|m| match m {
            Message::LegCommands(c) => Some(c.legs.iter()),
            _ => None,
        })
        .flatten()
        .collect();
    let cmd_tag = |c: &LegCommand| match c {
        LegCommand::Hold => 0,
        LegCommand::TipPosition { .. } => 1,
        LegCommand::TipVelocity { .. } => 2,
        LegCommand::HybridForce { .. } => 3,
        LegCommand::ChassisShift { .. } => 4,
        LegCommand::Drive { .. } => 5,
        LegCommand::Brake => 6,
        LegCommand::Coast => 7,
        LegCommand::ChassisVelocity { .. } => 8,
    };
    for tag in 0..9 {
        assert!(
            commands.iter().any(|c| cmd_tag(c) == tag),
            "LegCommand {tag}"
        );
    }
    let wheels: Vec<&WheelCommand> = examples
        .iter()
        .filter_map(|m| match m {
            Message::JointTargets(t) => Some(t.legs.iter().map(|l| &l.wheel)),
            _ => None,
        })
        .flatten()
        .collect();
    assert!(wheels.contains(&&WheelCommand::Brake));
    assert!(wheels.contains(&&WheelCommand::Free));
    assert!(wheels
        .iter()
        .any(|w| matches!(w, WheelCommand::Velocity { .. })));
    for phase in Phase::ALL {
        assert!(
            examples
                .iter()
                .any(|m| matches!(m, Message::PlannerStatus(s) if s.phase == phase)),
            "{phase}"
        );
    }
}

#[test]
fn encode_into_reuses_and_clears_the_buffer() {
    let mut buf = vec![0xAA; 10_000];
    for msg in common::variant_examples() {
        encode_into(&msg, &mut buf);
        assert_eq!(buf, encode(&msg));
    }
    assert!(buf.capacity() >= 10_000);
}

#[test]
fn wrong_version_is_refused() {
    let v = PROTOCOL_VERSION;
    for version in [0u16, 1, v - 1, v + 1, v << 8, u16::MAX] {
        let mut bytes = frame(common::sensor_readings());
        bytes[4..6].copy_from_slice(&version.to_le_bytes());
        let err = decode(&bytes).unwrap_err();
        assert_eq!(
            err,
            DecodeError::UnsupportedVersion {
                found: version,
                supported: PROTOCOL_VERSION
            }
        );
        assert_eq!(peek_header(&bytes).unwrap_err(), err);
        assert!(err.to_string().starts_with("frame.version: "), "{err}");
    }
}

#[test]
fn unknown_kind_is_refused() {
    for kind in [0u8, 8, 0x80, u8::MAX] {
        let mut bytes = frame(common::sensor_readings());
        bytes[6] = kind;
        assert_eq!(decode(&bytes), Err(DecodeError::UnknownKind(kind)));
        assert_eq!(peek_header(&bytes), Err(DecodeError::UnknownKind(kind)));
    }
}

#[test]
fn a_frame_relabelled_as_another_kind_is_refused() {
    for msg in common::golden_examples() {
        for kind in MessageKind::ALL {
            if kind == msg.kind() {
                continue;
            }
            let mut bytes = content(&msg);
            bytes[6] = kind.code();
            assert!(decode(&bytes).is_err(), "{} read as {kind}", msg.kind());
        }
    }
}

#[test]
fn bad_magic_and_reserved_byte() {
    let mut bytes = frame(common::joint_targets());
    bytes[0] = b'h';
    assert_eq!(
        decode(&bytes),
        Err(DecodeError::BadMagic { found: *b"hWLV" })
    );
    let mut bytes = frame(common::joint_targets());
    bytes[7] = 1;
    let err = decode(&bytes).unwrap_err();
    assert_eq!(
        err,
        DecodeError::InvalidTag {
            field: "frame.reserved",
            tag: 1
        }
    );
}

#[test]
fn every_truncation_is_refused_with_a_field() {
    for msg in common::variant_examples() {
        let bytes = content(&msg);
        for len in 0..bytes.len() {
            // Shorter than the prefix, as it came (sealed, the checksum would read as the magic).
            let err = if len < FRAME_PREFIX_LEN {
                hwlv_protocol::decode(&bytes[..len]).unwrap_err()
            } else {
                decode(&bytes[..len]).unwrap_err()
            };
            assert!(
                matches!(err, DecodeError::Truncated { .. }),
                "{} cut at {len}: {err}",
                msg.kind()
            );
            // With the length field fixed up, the error names the field that was cut.
            if len >= FRAME_PREFIX_LEN {
                let mut cut = bytes[..len].to_vec();
                fix_length(&mut cut);
                let err = decode(&cut).unwrap_err();
                assert!(
                    matches!(err, DecodeError::Truncated { .. }),
                    "{} cut at {len}, length fixed: {err}",
                    msg.kind()
                );
                assert!(!err.field().starts_with("frame."), "{err}");
            }
        }
    }
}

#[test]
fn trailing_bytes_and_length_mismatch() {
    let mut bytes = frame(common::leg_commands());
    let n = bytes.len();
    bytes.extend_from_slice(&[0, 0, 0]);
    assert_eq!(decode(&bytes), Err(DecodeError::TrailingBytes(3)));
    fix_length(&mut bytes);
    assert_eq!(
        decode(&bytes),
        Err(DecodeError::LengthMismatch {
            declared: n + 3 - FRAME_PREFIX_LEN,
            used: n - FRAME_PREFIX_LEN
        })
    );
    let err = decode(&bytes).unwrap_err();
    assert!(err.to_string().starts_with("frame.length: "), "{err}");
}

#[test]
fn nan_is_refused_naming_the_field() {
    let cases: Vec<(Message, &str)> = vec![
        (
            {
                let mut m = common::sensor_readings();
                m.legs[2].joint_angles_rad[1] = f64::NAN;
                m.into()
            },
            "sensor_readings.legs[2].joint_angles_rad",
        ),
        (
            {
                let mut m = common::sensor_readings();
                m.imu.pitch_rate_rad_s = f64::INFINITY;
                m.into()
            },
            "sensor_readings.imu.pitch_rate_rad_s",
        ),
        (
            {
                let mut m = common::sensor_readings();
                m.legs[0].spring_torsion_rad = f64::NEG_INFINITY;
                m.into()
            },
            "sensor_readings.legs[0].spring_torsion_rad",
        ),
        (
            {
                let mut m = common::ground_truth();
                m.legs[2].contact.as_mut().unwrap().point_m[2] = f64::NAN;
                m.into()
            },
            "ground_truth.legs[2].contact.point_m",
        ),
        (
            {
                let mut m = common::ground_truth();
                m.legs[1].links[3].orientation_xyzw[3] = f64::NAN;
                m.into()
            },
            "ground_truth.legs[1].links[3].orientation_xyzw",
        ),
        (
            {
                let mut m = common::joint_targets();
                m.legs[3].wheel = WheelCommand::Velocity { rad_s: f64::NAN };
                m.into()
            },
            "joint_targets.legs[3].wheel.velocity.rad_s",
        ),
        (
            {
                let mut m = common::sensing_state();
                m.cop_m = Some([0.0, f64::NAN]);
                m.into()
            },
            "sensing_state.cop_m",
        ),
        (
            {
                let mut m = common::leg_commands();
                m.legs[0] = LegCommand::HybridForce {
                    force_x_desired_n: -3.0,
                    kp_m_s_per_n: f64::NAN,
                    velocity_z_m_s: 0.05,
                };
                m.into()
            },
            "leg_commands.legs[0].hybrid_force.kp_m_s_per_n",
        ),
        (
            {
                let mut m = common::planner_status();
                m.support_polygon_m[1][0] = f64::NAN;
                m.into()
            },
            "planner_status.support_polygon_m",
        ),
        (
            {
                let mut m = common::planner_status();
                m.mos_m = Some(f64::INFINITY);
                m.into()
            },
            "planner_status.mos_m",
        ),
    ];
    for (msg, field) in cases {
        let err = decode(&content(&msg)).unwrap_err();
        assert_eq!(err, DecodeError::NonFinite { field });
        assert!(err.to_string().starts_with(field), "{err}");
    }
}

#[test]
fn invalid_bool_and_tags() {
    let body = body_offset();
    // sensing_state: leg1's whole contact force (an option) follows 6 f64, its contact byte 15
    // f64 and that option's flag.
    let mut bytes = frame(common::sensing_state());
    bytes[body + 48] = 2;
    assert_eq!(
        decode(&bytes),
        Err(DecodeError::InvalidTag {
            field: "sensing_state.legs[0].contact_force_world_n",
            tag: 2
        })
    );
    let mut bytes = frame(common::sensing_state());
    bytes[body + 121] = 2;
    assert_eq!(
        decode(&bytes),
        Err(DecodeError::InvalidBool {
            field: "sensing_state.legs[0].contact",
            value: 2
        })
    );
    // joint_targets: leg1's wheel tag follows 6 f64.
    let mut bytes = frame(common::joint_targets());
    bytes[body + 48] = 3;
    assert_eq!(
        decode(&bytes),
        Err(DecodeError::InvalidTag {
            field: "joint_targets.legs[0].wheel",
            tag: 3
        })
    );
    // leg_commands: the first byte of the body is leg1's command tag.
    let mut bytes = frame(common::leg_commands());
    bytes[body] = 9;
    assert_eq!(
        decode(&bytes),
        Err(DecodeError::InvalidTag {
            field: "leg_commands.legs[0].command",
            tag: 9
        })
    );
    // planner_status: phase, then lifted_leg flag and value.
    let mut bytes = frame(common::planner_status());
    bytes[body] = 15;
    assert_eq!(
        decode(&bytes),
        Err(DecodeError::InvalidTag {
            field: "planner_status.phase",
            tag: 15
        })
    );
    let mut bytes = frame(common::planner_status());
    bytes[body + 1] = 2;
    assert_eq!(
        decode(&bytes),
        Err(DecodeError::InvalidTag {
            field: "planner_status.lifted_leg",
            tag: 2
        })
    );
    let mut bytes = frame(common::planner_status());
    bytes[body + 2] = 4;
    assert_eq!(
        decode(&bytes),
        Err(DecodeError::InvalidTag {
            field: "planner_status.lifted_leg",
            tag: 4
        })
    );
}

#[test]
fn robot_id_is_validated() {
    let mut bytes = frame(common::sensor_readings());
    bytes[FRAME_PREFIX_LEN + 1 + 4] = b'/'; // "hwlv/01"
    assert_eq!(
        decode(&bytes),
        Err(DecodeError::InvalidRobotId(RobotIdError::BadChar {
            ch: '/',
            index: 4
        }))
    );
    let err = peek_header(&bytes).unwrap_err();
    assert!(err.to_string().starts_with("header.robot: "), "{err}");
    let mut bytes = frame(common::sensor_readings());
    bytes[FRAME_PREFIX_LEN + 1] = 0xFF;
    assert_eq!(
        decode(&bytes),
        Err(DecodeError::InvalidUtf8 {
            field: "header.robot"
        })
    );
    let mut bytes = frame(common::sensor_readings());
    bytes[FRAME_PREFIX_LEN] = 0;
    let err = decode(&bytes).unwrap_err();
    assert_eq!(err, DecodeError::InvalidRobotId(RobotIdError::Empty));
}

#[test]
fn event_length_is_bounded() {
    let mut status = common::planner_status();
    status.event = Some("x".repeat(300));
    let decoded = decode(&frame(status.clone())).unwrap();
    let Message::PlannerStatus(decoded) = decoded else {
        panic!("kind changed")
    };
    assert_eq!(decoded.event.as_deref(), Some("x".repeat(256).as_str()));

    // A hand-made frame with a 257-byte event is refused.
    status.event = Some(String::new());
    let mut bytes = frame(status);
    let n = bytes.len();
    bytes[n - 2..].copy_from_slice(&257u16.to_le_bytes());
    bytes.extend(std::iter::repeat_n(b'y', 257));
    fix_length(&mut bytes);
    assert_eq!(
        decode(&bytes),
        Err(DecodeError::TooLong {
            field: "planner_status.event",
            len: 257,
            max: MAX_EVENT_BYTES
        })
    );
    // Invalid UTF-8 in the event.
    let mut status = common::planner_status();
    status.event = Some("ab".to_owned());
    let mut bytes = frame(status);
    let n = bytes.len();
    bytes[n - 1] = 0xC3;
    assert_eq!(
        decode(&bytes),
        Err(DecodeError::InvalidUtf8 {
            field: "planner_status.event"
        })
    );
}

#[test]
fn huge_polygon_count_does_not_allocate() {
    let mut status = common::planner_status();
    status.support_polygon_m.clear();
    status.target_cop_m = None;
    status.measured_cop_m = None;
    status.mos_m = None;
    status.event = None;
    let mut bytes = frame(status);
    let n = bytes.len();
    // count is the u16 before the four 0 flags at the end.
    bytes[n - 6..n - 4].copy_from_slice(&u16::MAX.to_le_bytes());
    assert_eq!(
        decode(&bytes),
        Err(DecodeError::Truncated {
            needed: usize::from(u16::MAX) * 16,
            available: 4,
            field: "planner_status.support_polygon_m"
        })
    );
}

#[test]
fn long_polygon_round_trips() {
    let mut status = common::planner_status();
    status.support_polygon_m = (0..1000).map(|i| [f64::from(i), -f64::from(i)]).collect();
    let msg: Message = status.into();
    assert_eq!(decode(&content(&msg)), Ok(msg));
}

#[test]
fn errors_display_their_field() {
    let errors = [
        DecodeError::BadMagic { found: *b"abcd" },
        DecodeError::UnsupportedVersion {
            found: 2,
            supported: 1,
        },
        DecodeError::UnknownKind(9),
        DecodeError::Truncated {
            needed: 8,
            available: 3,
            field: "header.seq",
        },
        DecodeError::TrailingBytes(2),
        DecodeError::InvalidBool {
            field: "sensing_state.legs[1].contact",
            value: 9,
        },
        DecodeError::InvalidTag {
            field: "planner_status.phase",
            tag: 99,
        },
        DecodeError::InvalidUtf8 {
            field: "planner_status.event",
        },
        DecodeError::InvalidRobotId(RobotIdError::Empty),
        DecodeError::LengthMismatch {
            declared: 10,
            used: 8,
        },
        DecodeError::NonFinite {
            field: "sensing_state.roll_rad",
        },
        DecodeError::TooLong {
            field: "planner_status.event",
            len: 300,
            max: 256,
        },
    ];
    for err in errors {
        let text = err.to_string();
        assert!(text.starts_with(&format!("{}: ", err.field())), "{text}");
        let _: &dyn std::error::Error = &err;
    }
}

#[test]
fn peek_header_reads_only_the_header() {
    let msg: Message = common::sensing_state().into();
    let mut bytes = content(&msg);
    let body = body_offset();
    bytes[body..body + 8].copy_from_slice(&f64::NAN.to_le_bytes());
    assert!(decode(&bytes).is_err());
    let (kind, header) = peek_header(&bytes).unwrap();
    assert_eq!(kind, MessageKind::SensingState);
    assert_eq!(&header, msg.header());
}

#[test]
fn seq_filter_on_decoded_headers() {
    let mut filter = SeqFilter::new();
    let mut msg: Message = common::sensor_readings().into();
    let mut verdicts = Vec::new();
    for seq in [1u64, 2, 2, 1, 5, 6] {
        msg.header_mut().seq = seq;
        let (_, header) = peek_header(&content(&msg)).unwrap();
        verdicts.push(filter.accept(&header));
    }
    assert_eq!(
        verdicts,
        [
            Verdict::Fresh,
            Verdict::Fresh,
            Verdict::Duplicate,
            Verdict::Stale,
            Verdict::Gap { missed: 2 },
            Verdict::Fresh
        ]
    );
    assert_eq!(filter.counts().missed, 2);
}

#[test]
fn streams_carry_their_kind() {
    let robot = common::robot();
    for msg in common::golden_examples() {
        let Some(stream) = Stream::of_kind(msg.kind()) else {
            assert_eq!(msg.kind(), MessageKind::Barrier);
            continue;
        };
        let key = stream.key(&robot);
        assert_eq!(Stream::parse_key(&key), Some((robot.clone(), stream)));
        assert_eq!(stream.kind(), msg.kind());
    }
}
