//! Example messages shared by the unit tests (through `#[path]` in `src/lib.rs`) and the
//! integration tests (`mod common;`). The parent module must have the crate's public items in
//! scope (`use hwlv_protocol::*;` in an integration test; the crate root in the library).
//!
//! `golden_examples()` are the messages pinned by `tests/golden/*.hex`: changing any value here
//! changes those files.

#![allow(dead_code, clippy::unwrap_used)]

use super::*;

/// This crate's directory, read when the test runs (cargo sets `CARGO_MANIFEST_DIR` for it): a
/// test binary built from another checkout that shares the target directory still reads this
/// checkout's files.
pub fn manifest_dir() -> std::path::PathBuf {
    std::env::var_os("CARGO_MANIFEST_DIR")
        .map_or_else(|| env!("CARGO_MANIFEST_DIR").into(), Into::into)
}

/// Where the golden frame of `kind` is checked in.
pub fn golden_path(kind: MessageKind) -> std::path::PathBuf {
    manifest_dir()
        .join("tests/golden")
        .join(format!("{kind}.hex"))
}

/// Takes the checksum off the end of a frame: what is left is its content, for a test to edit.
pub fn unseal(frame: &mut Vec<u8>) {
    frame.truncate(frame.len().saturating_sub(CHECKSUM_LEN));
}

/// Appends the checksum of `content`: a whole frame again, judged on what the test changed.
pub fn seal(content: &mut Vec<u8>) {
    let sum = checksum(content);
    content.extend_from_slice(&sum.to_le_bytes());
}

/// The bytes of a hex text (whitespace between the digits, as in the golden files, ignored).
pub fn from_hex(text: &str) -> Vec<u8> {
    let digits: Vec<u8> = text.bytes().filter(|b| !b.is_ascii_whitespace()).collect();
    assert_eq!(digits.len() % 2, 0, "odd number of hex digits");
    digits
        .chunks(2)
        .map(|pair| u8::from_str_radix(std::str::from_utf8(pair).unwrap(), 16).unwrap())
        .collect()
}

/// The golden frame of `kind`.
pub fn read_golden(kind: MessageKind) -> Vec<u8> {
    let path = golden_path(kind);
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| {
        panic!(
            "cannot read {}: {e} (generate with HWLV_BLESS_GOLDEN=1)",
            path.display()
        )
    });
    from_hex(&text)
}

/// What `python3 script arg` prints; `None`, with a note, where python3 is not installed. A run
/// that fails panics with its stderr.
pub fn python_stdout(script: &std::path::Path, arg: &std::path::Path) -> Option<String> {
    let output = match std::process::Command::new("python3")
        .arg(script)
        .arg(arg)
        .output()
    {
        Ok(output) => output,
        Err(e) => {
            println!(
                "note: python3 not available ({e}); skipping {}",
                script.display()
            );
            return None;
        }
    };
    assert!(
        output.status.success(),
        "{} failed: {}\n{}",
        script.display(),
        output.status,
        String::from_utf8_lossy(&output.stderr)
    );
    Some(String::from_utf8(output.stdout).unwrap())
}

/// The robot id used by every example.
pub fn robot() -> RobotId {
    RobotId::new("hwlv-01").unwrap()
}

fn header(seq: u64, sim_time_ns: u64) -> Header {
    Header::new(robot(), seq, sim_time_ns)
}

/// The golden [`SensorReadings`]: the nominal posture, about 17 N on each sensor.
pub fn sensor_readings() -> SensorReadings {
    let leg = |i: usize| {
        let front = i < 2;
        let s = if front { 1.0 } else { -1.0 };
        let k = i as f64;
        LegReading {
            joint_angles_rad: [
                0.001 * k,
                s * 0.872_664_625_997_164_8,
                -s * 0.872_664_625_997_164_8,
            ],
            joint_rates_rad_s: [-0.01 * k, 0.25, -0.125],
            wheel_angle_rad: 12.5 + k,
            wheel_rate_rad_s: 7.5,
            spring_extension_m: -0.00171 - 0.0001 * k,
            spring_torsion_rad: 0.0025 * (k - 1.5),
            joint_goals_rad: [0.002 * k, s * 0.875, -s * 0.8750000000000001],
        }
    };
    SensorReadings {
        header: header(42, 1_234_000_000),
        legs: [leg(0), leg(1), leg(2), leg(3)],
        imu: Imu {
            roll_rad: 0.0125,
            pitch_rad: -0.03125,
            roll_rate_rad_s: 0.5,
            pitch_rate_rad_s: -1e-5,
        },
        drives_holding: false,
    }
}

fn pose(x: f64, y: f64, z: f64, yaw_half: f64) -> Pose {
    Pose {
        position_m: [x, y, z],
        orientation_xyzw: [0.0, 0.0, yaw_half.sin(), yaw_half.cos()],
    }
}

/// The golden [`GroundTruth`]: two wheels in contact, two in the air, one shank on a step edge.
pub fn ground_truth() -> GroundTruth {
    let leg = |i: usize| {
        let k = i as f64;
        let links = [0, 1, 2, 3, 4].map(|j| {
            let j = j as f64;
            pose(0.06 + 0.01 * j, -0.115 + 0.1 * k, 0.3 - 0.05 * j, 0.01 * k)
        });
        let contact = matches!(i, 0 | 2).then(|| Contact {
            force_n: [-1.5 + k, 0.25, 17.15],
            point_m: [0.15576, -0.155 + 0.31 * k, 0.0],
        });
        LegTruth { links, contact }
    };
    GroundTruth {
        header: header(43, 1_235_000_000),
        chassis: pose(1.25, -0.5, 0.3, 0.05),
        chassis_linear_velocity_m_s: [0.2, -0.001, 0.0],
        chassis_angular_velocity_rad_s: [0.0, 0.01, -0.002],
        legs: [leg(0), leg(1), leg(2), leg(3)],
        terrain_contacts: 1,
        centre_of_mass_m: [0.0125, -0.25, 0.1875],
    }
}

/// The golden [`JointTargets`]: every [`WheelCommand`] variant.
pub fn joint_targets() -> JointTargets {
    let wheels = [
        WheelCommand::Velocity { rad_s: 5.0 },
        WheelCommand::Brake,
        WheelCommand::Free,
        WheelCommand::Velocity { rad_s: -2.5 },
    ];
    let legs = wheels.map(|wheel| LegJointTarget {
        position_rad: [0.0, 0.8726646259971648, -0.8726646259971648],
        velocity_rad_s: [0.0, -0.1, 0.1],
        wheel,
    });
    JointTargets {
        header: header(44, 1_236_000_000),
        legs,
    }
}

/// The golden [`SensingState`]: leg1 sees a step and is unloaded.
pub fn sensing_state() -> SensingState {
    let leg = |i: usize| {
        let k = i as f64;
        let (fx, fz) = if i == 0 { (-6.5, -9.81) } else { (0.5, 22.87) };
        LegSensing {
            force_sensor_n: [fz, 0.0, fx],
            force_world_n: [fx, 0.125 * k, fz],
            contact_force_world_n: (i != 3).then_some([fx, -0.25 * k, fz + 9.625]),
            ankle_platform_m: [0.15576, -0.155 + 0.1 * k, -0.27535],
            ankle_world_m: [0.155, -0.155 + 0.1 * k, -0.276],
            contact: i != 0,
            step_detected: i == 0,
            wheel_travel_m: 0.0625 * k - 0.5,
        }
    };
    SensingState {
        header: header(45, 1_237_000_000),
        legs: [leg(0), leg(1), leg(2), leg(3)],
        cop_m: Some([-0.05192, 0.0517]),
        roll_rad: 0.0125,
        pitch_rad: -0.03125,
        source_seq: 42,
        drives_holding: true,
    }
}

/// The golden [`LegCommands`]: climbing leg1 while the others stand.
pub fn leg_commands() -> LegCommands {
    LegCommands {
        header: header(46, 1_238_000_000),
        legs: [
            LegCommand::HybridForce {
                force_x_desired_n: -3.0,
                kp_m_s_per_n: 0.004,
                velocity_z_m_s: 0.05,
            },
            LegCommand::Brake,
            LegCommand::TipPosition {
                target_platform_m: [0.0, -0.155, -0.27535],
                max_speed_m_s: 0.05,
            },
            LegCommand::ChassisShift {
                delta_world_m: [0.02, -0.01, 0.0],
                max_speed_m_s: 0.02,
            },
        ],
        source_seq: 45,
    }
}

/// The golden [`PlannerStatus`]: climbing, every option present.
pub fn planner_status() -> PlannerStatus {
    PlannerStatus {
        header: header(47, 1_239_000_000),
        phase: Phase::Climbing,
        lifted_leg: Some(LegId::Leg1),
        legs_climbed: 0,
        support_polygon_m: vec![[0.15576, 0.155], [-0.15576, 0.155], [0.0, -0.155]],
        target_cop_m: Some([-0.05192, 0.05167]),
        measured_cop_m: Some([-0.05, 0.051]),
        mos_m: Some(0.09278),
        event: Some("leg1: step detected, F_x = −6.5 N".to_owned()),
    }
}

/// One fixed example of each message, in [`MessageKind::ALL`] order.
pub fn golden_examples() -> Vec<Message> {
    vec![
        sensor_readings().into(),
        ground_truth().into(),
        joint_targets().into(),
        sensing_state().into(),
        leg_commands().into(),
        planner_status().into(),
        Barrier {
            header: Header::new(robot(), 17, 1_234_000_000),
        }
        .into(),
    ]
}

/// Messages that together cover every variant of [`LegCommand`], [`WheelCommand`], [`Phase`],
/// every [`LegId`] as `lifted_leg`, and both states of every option (on top of the goldens).
pub fn variant_examples() -> Vec<Message> {
    let mut out = golden_examples();
    let mut lc = leg_commands();
    lc.header.seq = 1000;
    lc.legs = [
        LegCommand::Hold,
        LegCommand::TipVelocity {
            velocity_world_m_s: [0.01, -0.02, 0.03],
        },
        LegCommand::Drive { wheel_rad_s: -4.25 },
        LegCommand::Brake,
    ];
    out.push(lc.clone().into());
    lc.header.seq = 1001;
    lc.legs[0] = LegCommand::Coast;
    lc.legs[1] = LegCommand::ChassisVelocity {
        velocity_world_m_s: [0.0, -0.0075, 0.0],
    };
    out.push(lc.into());
    let mut jt = joint_targets();
    jt.legs[0].wheel = WheelCommand::Free;
    out.push(jt.into());
    let mut ss = sensing_state();
    ss.cop_m = None;
    ss.legs[1].contact = false;
    ss.legs[2].step_detected = true;
    out.push(ss.into());
    let mut gt = ground_truth();
    gt.legs[1].contact = Some(Contact::default());
    gt.legs[0].contact = None;
    gt.terrain_contacts = u32::MAX;
    out.push(gt.into());
    for (i, phase) in Phase::ALL.into_iter().enumerate() {
        let mut ps = planner_status();
        ps.header.seq = 2000 + i as u64;
        ps.phase = phase;
        ps.lifted_leg = LegId::from_index(i % 5);
        ps.legs_climbed = (i % 5) as u8;
        ps.support_polygon_m.truncate(i % 4);
        if i % 2 == 0 {
            ps.target_cop_m = None;
            ps.mos_m = None;
            ps.event = None;
        } else {
            ps.measured_cop_m = None;
            ps.event = Some("é".repeat(128)); // exactly MAX_EVENT_BYTES bytes
        }
        out.push(ps.into());
    }
    out
}
