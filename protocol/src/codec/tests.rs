#![allow(clippy::unwrap_used)]

use super::*;
use crate::examples;

#[test]
fn every_f64_field_refuses_nan_and_infinities_naming_the_field() {
    let mut checked = 0;
    for msg in examples::variant_examples() {
        let bytes = encode(&msg);
        let (decoded, trace) = decode_traced(&bytes);
        assert_eq!(decoded.as_ref(), Ok(&msg));
        // Every kind has f64 fields but the barrier, a header alone.
        assert_eq!(trace.is_empty(), msg.kind() == MessageKind::Barrier);
        let prefix = format!("{}.", msg.kind());
        for &(at, field) in &trace {
            assert!(field.starts_with(&prefix), "{field} in a {}", msg.kind());
            for bad in [f64::NAN, -f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
                let mut broken = bytes.clone();
                broken[at..at + 8].copy_from_slice(&bad.to_le_bytes());
                reseal(&mut broken);
                assert_eq!(
                    decode(&broken),
                    Err(DecodeError::NonFinite { field }),
                    "{bad} at byte {at} ({field})"
                );
            }
            checked += 1;
        }
    }
    assert!(checked > 500, "{checked}");
}

#[test]
fn f64_count_per_kind() {
    // 4 legs × 13 + IMU 4.
    let (_, trace) = decode_traced(&encode(&examples::sensor_readings().into()));
    assert_eq!(trace.len(), 56);
    // Chassis 7 + 3 + 3, 4 legs × 5 links × 7, two contacts × 6, centre of mass 3.
    let (_, trace) = decode_traced(&encode(&examples::ground_truth().into()));
    assert_eq!(trace.len(), 13 + 140 + 12 + 3);
    // 4 legs × 13, 3 whole contact forces × 3, CoP 2, roll, pitch.
    let (_, trace) = decode_traced(&encode(&examples::sensing_state().into()));
    assert_eq!(trace.len(), 65);
}

#[test]
fn trace_names_distinguish_legs() {
    let (_, trace) = decode_traced(&encode(&examples::sensor_readings().into()));
    let names: Vec<&str> = trace.iter().map(|&(_, f)| f).collect();
    assert_eq!(names[0], "sensor_readings.legs[0].joint_angles_rad");
    assert_eq!(names[13], "sensor_readings.legs[1].joint_angles_rad");
    assert_eq!(names[48], "sensor_readings.legs[3].spring_torsion_rad");
    assert_eq!(names[51], "sensor_readings.legs[3].joint_goals_rad");
    assert_eq!(names[55], "sensor_readings.imu.pitch_rate_rad_s");
    let (_, trace) = decode_traced(&encode(&examples::ground_truth().into()));
    assert!(trace
        .iter()
        .any(|&(_, f)| f == "ground_truth.legs[3].links[4].orientation_xyzw"));
}

#[test]
fn tags_follow_declaration_order() {
    for (i, p) in Phase::ALL.into_iter().enumerate() {
        assert_eq!(usize::from(phase_tag(p)), i);
    }
    for (i, l) in LegId::ALL.into_iter().enumerate() {
        assert_eq!(usize::from(leg_tag(l)), i);
    }
}

#[test]
fn length_field_counts_bytes_after_prefix() {
    for msg in examples::variant_examples() {
        let bytes = encode(&msg);
        let declared = u32::from_le_bytes(bytes[8..12].try_into().unwrap());
        assert_eq!(
            declared as usize,
            bytes.len() - FRAME_PREFIX_LEN - CHECKSUM_LEN
        );
    }
}

#[test]
fn a_flipped_bit_anywhere_is_refused_as_corrupt() {
    let bytes = encode(&examples::sensor_readings().into());
    // Past the magic and the version, which say whether this is a frame of ours at all.
    for at in 6..bytes.len() {
        for bit in 0..8 {
            let mut broken = bytes.clone();
            broken[at] ^= 1 << bit;
            assert!(
                matches!(decode(&broken), Err(DecodeError::ChecksumMismatch { .. })),
                "bit {bit} of byte {at}"
            );
            assert!(peek_header(&broken).is_err());
        }
    }
}

#[test]
fn sensor_readings_size_is_fixed() {
    // prefix 12 + robot (1 + 7) + seq 8 + time 8 + 4 legs × 104 + IMU 32 + drives_holding 1
    // + checksum 4.
    let bytes = encode(&examples::sensor_readings().into());
    assert_eq!(bytes.len(), 12 + 8 + 16 + 416 + 32 + 1 + 4);
}
