//! The versioned binary wire format (layout in `protocol/README.md`).
//!
//! A frame is a 12-byte prefix (`b"HWLV"`, `u16` version, `u8` kind, `u8` reserved = 0,
//! `u32` length of the header and body), the common header (robot id as `u8` length + UTF-8,
//! `u64` seq, `u64` sim time in ns), the body of the message, then a `u32` checksum: the
//! CRC-32 (IEEE 802.3, as zlib's `crc32`) of every byte before it. Everything is little-endian with no
//! padding; `f64` is IEEE-754; bools are one byte 0/1; enums a `u8` tag then the variant's
//! fields; options a `u8` flag 0/1 then the value; vectors a `u16` count then the items;
//! strings a `u16` byte length then UTF-8.
//!
//! Decoding is strict, so a frame decodes to at most one message and re-encoding any decoded
//! message gives back the same bytes: unknown tags, bools other than 0/1, a non-zero reserved
//! byte, NaN or infinite floats, a length that does not match, and trailing bytes are all
//! refused. The checksum is checked first, after the magic and the version: a frame corrupted
//! on the way is refused as that, whatever byte was hit.

mod error;
mod fields;
mod wire;

pub use error::DecodeError;

use crate::messages::{
    truncate_to_char_boundary, Barrier, Contact, GroundTruth, Header, Imu, JointTargets,
    LegCommand, LegCommands, LegId, LegJointTarget, LegReading, LegSensing, LegTruth, Message,
    MessageKind, Phase, PlannerStatus, Pose, SensingState, SensorReadings, WheelCommand,
    MAX_EVENT_BYTES,
};
use crate::robot_id::RobotId;
use fields as f;
use wire::{Reader, Writer};

/// The first four bytes of every frame.
pub const MAGIC: [u8; 4] = *b"HWLV";

/// Version of the wire format. Any change to the bytes of any message, or to the meaning or
/// unit of a field, bumps it; receivers refuse every other version.
pub const PROTOCOL_VERSION: u16 = 6;

/// Length of the fixed frame prefix (magic, version, kind, reserved, length), in bytes.
pub const FRAME_PREFIX_LEN: usize = 12;

/// Length of the checksum that ends every frame, in bytes.
pub const CHECKSUM_LEN: usize = 4;

/// The checksum of a frame's bytes before it: CRC-32 (IEEE 802.3), as zlib's `crc32`.
pub fn checksum(bytes: &[u8]) -> u32 {
    crc32fast::hash(bytes)
}

/// Writes into the last [`CHECKSUM_LEN`] bytes of `frame` the checksum of the bytes before
/// them: for tools and tests that edit a frame on purpose and want it judged on its content.
/// A frame shorter than the checksum is left as it is.
pub fn reseal(frame: &mut [u8]) {
    if let Some(end) = frame.len().checked_sub(CHECKSUM_LEN) {
        let sum = checksum(&frame[..end]);
        frame[end..].copy_from_slice(&sum.to_le_bytes());
    }
}

/// Offset of the `u32` length in the prefix.
const LENGTH_OFFSET: usize = 8;

/// Encodes `msg` into a new buffer.
pub fn encode(msg: &Message) -> Vec<u8> {
    let mut buf = Vec::with_capacity(512);
    encode_into(msg, &mut buf);
    buf
}

/// Encodes `msg` into `buf`, clearing it first (its allocation is reused).
///
/// Encoding never fails. Values the wire cannot carry are clamped: a
/// [`PlannerStatus::event`] longer than [`MAX_EVENT_BYTES`] is cut at a character boundary, a
/// support polygon longer than `u16::MAX` vertices is cut. Non-finite floats are written as
/// they are, and the receiver will refuse the frame ([`DecodeError::NonFinite`]).
pub fn encode_into(msg: &Message, buf: &mut Vec<u8>) {
    buf.clear();
    let mut w = Writer::new(buf);
    w.bytes(&MAGIC);
    w.u16(PROTOCOL_VERSION);
    w.u8(msg.kind().code());
    w.u8(0);
    w.u32(0); // length, patched below
    put_header(&mut w, msg.header());
    match msg {
        Message::SensorReadings(m) => put_sensor_readings(&mut w, m),
        Message::GroundTruth(m) => put_ground_truth(&mut w, m),
        Message::JointTargets(m) => put_joint_targets(&mut w, m),
        Message::SensingState(m) => put_sensing_state(&mut w, m),
        Message::LegCommands(m) => put_leg_commands(&mut w, m),
        Message::PlannerStatus(m) => put_planner_status(&mut w, m),
        // A header and nothing else.
        Message::Barrier(_) => {}
    }
    let len = u32::try_from(w.len() - FRAME_PREFIX_LEN).unwrap_or(u32::MAX);
    w.patch_u32(LENGTH_OFFSET, len);
    let sum = checksum(buf);
    buf.extend_from_slice(&sum.to_le_bytes());
}

/// Decodes one complete frame (exactly one: trailing bytes are refused).
pub fn decode(bytes: &[u8]) -> Result<Message, DecodeError> {
    decode_with(&mut open_frame(bytes)?)
}

/// Reads only the frame prefix and the common header: enough to drop a message for another
/// robot, or a stale or duplicate one, without decoding its body.
///
/// The prefix and the checksum are checked as by [`decode`] (magic, version, checksum, kind,
/// reserved byte, declared length against the buffer's length); the body is not decoded.
pub fn peek_header(bytes: &[u8]) -> Result<(MessageKind, Header), DecodeError> {
    let mut frame = open_frame(bytes)?;
    let header = get_header(&mut frame.reader)?;
    Ok((frame.kind, header))
}

/// A frame whose prefix was checked: its kind, and a reader over the declared payload.
struct Frame<'a> {
    kind: MessageKind,
    declared: usize,
    reader: Reader<'a>,
}

fn open_frame(bytes: &[u8]) -> Result<Frame<'_>, DecodeError> {
    let mut r = Reader::new(bytes);
    let magic = r.array::<4>(f::frame::MAGIC)?;
    if magic != MAGIC {
        return Err(DecodeError::BadMagic { found: magic });
    }
    let version = r.u16(f::frame::VERSION)?;
    if version != PROTOCOL_VERSION {
        return Err(DecodeError::UnsupportedVersion {
            found: version,
            supported: PROTOCOL_VERSION,
        });
    }
    let Some(end) = bytes
        .len()
        .checked_sub(CHECKSUM_LEN)
        .filter(|end| *end >= FRAME_PREFIX_LEN)
    else {
        return Err(DecodeError::Truncated {
            needed: FRAME_PREFIX_LEN + CHECKSUM_LEN,
            available: bytes.len(),
            field: f::frame::CHECKSUM,
        });
    };
    let (framed, tail) = bytes.split_at(end);
    let found = u32::from_le_bytes([tail[0], tail[1], tail[2], tail[3]]);
    let computed = checksum(framed);
    if found != computed {
        return Err(DecodeError::ChecksumMismatch { found, computed });
    }
    // On from the kind byte, within the bytes the checksum covered.
    let mut r = Reader::new(&framed[r.pos()..]);
    let code = r.u8(f::frame::KIND)?;
    let kind = MessageKind::from_code(code).ok_or(DecodeError::UnknownKind(code))?;
    let reserved = r.u8(f::frame::RESERVED)?;
    if reserved != 0 {
        return Err(DecodeError::InvalidTag {
            field: f::frame::RESERVED,
            tag: reserved,
        });
    }
    let declared = usize::try_from(r.u32(f::frame::LENGTH)?).unwrap_or(usize::MAX);
    let available = r.remaining();
    if available > declared {
        return Err(DecodeError::TrailingBytes(available - declared));
    }
    let payload = r.take(declared, f::frame::PAYLOAD)?;
    Ok(Frame {
        kind,
        declared,
        reader: Reader::new(payload),
    })
}

fn decode_with(frame: &mut Frame<'_>) -> Result<Message, DecodeError> {
    let r = &mut frame.reader;
    let header = get_header(r)?;
    let msg = match frame.kind {
        MessageKind::SensorReadings => Message::SensorReadings(get_sensor_readings(r, header)?),
        MessageKind::GroundTruth => Message::GroundTruth(get_ground_truth(r, header)?),
        MessageKind::JointTargets => Message::JointTargets(get_joint_targets(r, header)?),
        MessageKind::SensingState => Message::SensingState(get_sensing_state(r, header)?),
        MessageKind::LegCommands => Message::LegCommands(get_leg_commands(r, header)?),
        MessageKind::PlannerStatus => Message::PlannerStatus(get_planner_status(r, header)?),
        MessageKind::Barrier => Message::Barrier(Barrier { header }),
    };
    if r.remaining() != 0 {
        return Err(DecodeError::LengthMismatch {
            declared: frame.declared,
            used: r.pos(),
        });
    }
    Ok(msg)
}

/// Decodes and also returns the offset in the frame and the field of every `f64` read.
#[cfg(test)]
pub(crate) fn decode_traced(
    bytes: &[u8],
) -> (Result<Message, DecodeError>, Vec<(usize, &'static str)>) {
    match open_frame(bytes) {
        Ok(mut frame) => {
            let result = decode_with(&mut frame);
            let trace = frame
                .reader
                .f64_trace
                .iter()
                .map(|&(at, field)| (at + FRAME_PREFIX_LEN, field))
                .collect();
            (result, trace)
        }
        Err(e) => (Err(e), Vec::new()),
    }
}

/// `[f(0)?, f(1)?, f(2)?, f(3)?]`: one item per leg, read in leg order.
fn each4<T>(mut f: impl FnMut(usize) -> Result<T, DecodeError>) -> Result<[T; 4], DecodeError> {
    Ok([f(0)?, f(1)?, f(2)?, f(3)?])
}

/// `[f(0)?, ..., f(4)?]`: one item per link, read in link order.
fn each5<T>(mut f: impl FnMut(usize) -> Result<T, DecodeError>) -> Result<[T; 5], DecodeError> {
    Ok([f(0)?, f(1)?, f(2)?, f(3)?, f(4)?])
}

// ---------------------------------------------------------------- header

fn put_header(w: &mut Writer<'_>, h: &Header) {
    let robot = h.robot.as_str().as_bytes();
    // A RobotId has at most 64 bytes.
    w.u8(u8::try_from(robot.len()).unwrap_or(u8::MAX));
    w.bytes(robot);
    w.u64(h.seq);
    w.u64(h.sim_time_ns);
}

fn get_header(r: &mut Reader<'_>) -> Result<Header, DecodeError> {
    let len = usize::from(r.u8(f::header::ROBOT)?);
    let robot = r.str(len, f::header::ROBOT)?;
    let robot = RobotId::new(robot).map_err(DecodeError::InvalidRobotId)?;
    Ok(Header {
        robot,
        seq: r.u64(f::header::SEQ)?,
        sim_time_ns: r.u64(f::header::SIM_TIME_NS)?,
    })
}

// ---------------------------------------------------------------- sensor readings

fn put_sensor_readings(w: &mut Writer<'_>, m: &SensorReadings) {
    for leg in &m.legs {
        w.f64s(&leg.joint_angles_rad);
        w.f64s(&leg.joint_rates_rad_s);
        w.f64(leg.wheel_angle_rad);
        w.f64(leg.wheel_rate_rad_s);
        w.f64(leg.spring_extension_m);
        w.f64(leg.spring_torsion_rad);
        w.f64s(&leg.joint_goals_rad);
    }
    w.f64(m.imu.roll_rad);
    w.f64(m.imu.pitch_rad);
    w.f64(m.imu.roll_rate_rad_s);
    w.f64(m.imu.pitch_rate_rad_s);
    w.bool(m.drives_holding);
}

fn get_sensor_readings(r: &mut Reader<'_>, header: Header) -> Result<SensorReadings, DecodeError> {
    use f::sensor_readings as n;
    let legs = each4(|i| {
        Ok(LegReading {
            joint_angles_rad: r.f64s(n::JOINT_ANGLES_RAD[i])?,
            joint_rates_rad_s: r.f64s(n::JOINT_RATES_RAD_S[i])?,
            wheel_angle_rad: r.f64(n::WHEEL_ANGLE_RAD[i])?,
            wheel_rate_rad_s: r.f64(n::WHEEL_RATE_RAD_S[i])?,
            spring_extension_m: r.f64(n::SPRING_EXTENSION_M[i])?,
            spring_torsion_rad: r.f64(n::SPRING_TORSION_RAD[i])?,
            joint_goals_rad: r.f64s(n::JOINT_GOALS_RAD[i])?,
        })
    })?;
    let imu = Imu {
        roll_rad: r.f64(n::IMU_ROLL_RAD)?,
        pitch_rad: r.f64(n::IMU_PITCH_RAD)?,
        roll_rate_rad_s: r.f64(n::IMU_ROLL_RATE_RAD_S)?,
        pitch_rate_rad_s: r.f64(n::IMU_PITCH_RATE_RAD_S)?,
    };
    Ok(SensorReadings {
        header,
        legs,
        imu,
        drives_holding: r.bool(n::DRIVES_HOLDING)?,
    })
}

// ---------------------------------------------------------------- ground truth

fn put_pose(w: &mut Writer<'_>, p: &Pose) {
    w.f64s(&p.position_m);
    w.f64s(&p.orientation_xyzw);
}

fn get_pose(
    r: &mut Reader<'_>,
    position: &'static str,
    orientation: &'static str,
) -> Result<Pose, DecodeError> {
    Ok(Pose {
        position_m: r.f64s(position)?,
        orientation_xyzw: r.f64s(orientation)?,
    })
}

fn put_ground_truth(w: &mut Writer<'_>, m: &GroundTruth) {
    put_pose(w, &m.chassis);
    w.f64s(&m.chassis_linear_velocity_m_s);
    w.f64s(&m.chassis_angular_velocity_rad_s);
    for leg in &m.legs {
        for link in &leg.links {
            put_pose(w, link);
        }
        w.flag(&leg.contact);
        if let Some(c) = &leg.contact {
            w.f64s(&c.force_n);
            w.f64s(&c.point_m);
        }
    }
    w.u32(m.terrain_contacts);
    w.f64s(&m.centre_of_mass_m);
}

fn get_ground_truth(r: &mut Reader<'_>, header: Header) -> Result<GroundTruth, DecodeError> {
    use f::ground_truth as n;
    let chassis = get_pose(r, n::CHASSIS_POSITION_M, n::CHASSIS_ORIENTATION_XYZW)?;
    let chassis_linear_velocity_m_s = r.f64s(n::CHASSIS_LINEAR_VELOCITY_M_S)?;
    let chassis_angular_velocity_rad_s = r.f64s(n::CHASSIS_ANGULAR_VELOCITY_RAD_S)?;
    let legs = each4(|i| {
        let (positions, orientations) = (&n::LINK_POSITION_M[i], &n::LINK_ORIENTATION_XYZW[i]);
        let links = each5(|j| get_pose(r, positions[j], orientations[j]))?;
        let contact = if r.flag(n::CONTACT[i])? {
            Some(Contact {
                force_n: r.f64s(n::CONTACT_FORCE_N[i])?,
                point_m: r.f64s(n::CONTACT_POINT_M[i])?,
            })
        } else {
            None
        };
        Ok(LegTruth { links, contact })
    })?;
    Ok(GroundTruth {
        header,
        chassis,
        chassis_linear_velocity_m_s,
        chassis_angular_velocity_rad_s,
        legs,
        terrain_contacts: r.u32(n::TERRAIN_CONTACTS)?,
        centre_of_mass_m: r.f64s(n::CENTRE_OF_MASS_M)?,
    })
}

// ---------------------------------------------------------------- joint targets

fn put_joint_targets(w: &mut Writer<'_>, m: &JointTargets) {
    for leg in &m.legs {
        w.f64s(&leg.position_rad);
        w.f64s(&leg.velocity_rad_s);
        match leg.wheel {
            WheelCommand::Brake => w.u8(0),
            WheelCommand::Velocity { rad_s } => {
                w.u8(1);
                w.f64(rad_s);
            }
            WheelCommand::Free => w.u8(2),
        }
    }
}

fn get_joint_targets(r: &mut Reader<'_>, header: Header) -> Result<JointTargets, DecodeError> {
    use f::joint_targets as n;
    let legs = each4(|i| {
        let position_rad = r.f64s(n::POSITION_RAD[i])?;
        let velocity_rad_s = r.f64s(n::VELOCITY_RAD_S[i])?;
        let wheel = match r.u8(n::WHEEL[i])? {
            0 => WheelCommand::Brake,
            1 => WheelCommand::Velocity {
                rad_s: r.f64(n::WHEEL_RAD_S[i])?,
            },
            2 => WheelCommand::Free,
            tag => {
                return Err(DecodeError::InvalidTag {
                    field: n::WHEEL[i],
                    tag,
                })
            }
        };
        Ok(LegJointTarget {
            position_rad,
            velocity_rad_s,
            wheel,
        })
    })?;
    Ok(JointTargets { header, legs })
}

// ---------------------------------------------------------------- sensing state

fn put_sensing_state(w: &mut Writer<'_>, m: &SensingState) {
    for leg in &m.legs {
        w.f64s(&leg.force_sensor_n);
        w.f64s(&leg.force_world_n);
        w.opt_f64s(&leg.contact_force_world_n);
        w.f64s(&leg.ankle_platform_m);
        w.f64s(&leg.ankle_world_m);
        w.bool(leg.contact);
        w.bool(leg.step_detected);
        w.f64(leg.wheel_travel_m);
    }
    w.opt_f64s(&m.cop_m);
    w.f64(m.roll_rad);
    w.f64(m.pitch_rad);
    w.u64(m.source_seq);
    w.bool(m.drives_holding);
}

fn get_sensing_state(r: &mut Reader<'_>, header: Header) -> Result<SensingState, DecodeError> {
    use f::sensing_state as n;
    let legs = each4(|i| {
        Ok(LegSensing {
            force_sensor_n: r.f64s(n::FORCE_SENSOR_N[i])?,
            force_world_n: r.f64s(n::FORCE_WORLD_N[i])?,
            contact_force_world_n: r.opt_f64s(n::CONTACT_FORCE_WORLD_N[i])?,
            ankle_platform_m: r.f64s(n::ANKLE_PLATFORM_M[i])?,
            ankle_world_m: r.f64s(n::ANKLE_WORLD_M[i])?,
            contact: r.bool(n::CONTACT[i])?,
            step_detected: r.bool(n::STEP_DETECTED[i])?,
            wheel_travel_m: r.f64(n::WHEEL_TRAVEL_M[i])?,
        })
    })?;
    Ok(SensingState {
        header,
        legs,
        cop_m: r.opt_f64s(n::COP_M)?,
        roll_rad: r.f64(n::ROLL_RAD)?,
        pitch_rad: r.f64(n::PITCH_RAD)?,
        source_seq: r.u64(n::SOURCE_SEQ)?,
        drives_holding: r.bool(n::DRIVES_HOLDING)?,
    })
}

// ---------------------------------------------------------------- leg commands

fn put_leg_commands(w: &mut Writer<'_>, m: &LegCommands) {
    for cmd in &m.legs {
        match cmd {
            LegCommand::Hold => w.u8(0),
            LegCommand::TipPosition {
                target_platform_m,
                max_speed_m_s,
            } => {
                w.u8(1);
                w.f64s(target_platform_m);
                w.f64(*max_speed_m_s);
            }
            LegCommand::TipVelocity { velocity_world_m_s } => {
                w.u8(2);
                w.f64s(velocity_world_m_s);
            }
            LegCommand::HybridForce {
                force_x_desired_n,
                kp_m_s_per_n,
                velocity_z_m_s,
            } => {
                w.u8(3);
                w.f64(*force_x_desired_n);
                w.f64(*kp_m_s_per_n);
                w.f64(*velocity_z_m_s);
            }
            LegCommand::ChassisShift {
                delta_world_m,
                max_speed_m_s,
            } => {
                w.u8(4);
                w.f64s(delta_world_m);
                w.f64(*max_speed_m_s);
            }
            LegCommand::Drive { wheel_rad_s } => {
                w.u8(5);
                w.f64(*wheel_rad_s);
            }
            LegCommand::Brake => w.u8(6),
            LegCommand::Coast => w.u8(7),
            LegCommand::ChassisVelocity { velocity_world_m_s } => {
                w.u8(8);
                w.f64s(velocity_world_m_s);
            }
        }
    }
    w.u64(m.source_seq);
}

fn get_leg_commands(r: &mut Reader<'_>, header: Header) -> Result<LegCommands, DecodeError> {
    use f::leg_commands as n;
    let legs = each4(|i| {
        Ok(match r.u8(n::COMMAND[i])? {
            0 => LegCommand::Hold,
            1 => LegCommand::TipPosition {
                target_platform_m: r.f64s(n::TIP_POSITION_TARGET_PLATFORM_M[i])?,
                max_speed_m_s: r.f64(n::TIP_POSITION_MAX_SPEED_M_S[i])?,
            },
            2 => LegCommand::TipVelocity {
                velocity_world_m_s: r.f64s(n::TIP_VELOCITY_VELOCITY_WORLD_M_S[i])?,
            },
            3 => LegCommand::HybridForce {
                force_x_desired_n: r.f64(n::HYBRID_FORCE_FORCE_X_DESIRED_N[i])?,
                kp_m_s_per_n: r.f64(n::HYBRID_FORCE_KP_M_S_PER_N[i])?,
                velocity_z_m_s: r.f64(n::HYBRID_FORCE_VELOCITY_Z_M_S[i])?,
            },
            4 => LegCommand::ChassisShift {
                delta_world_m: r.f64s(n::CHASSIS_SHIFT_DELTA_WORLD_M[i])?,
                max_speed_m_s: r.f64(n::CHASSIS_SHIFT_MAX_SPEED_M_S[i])?,
            },
            5 => LegCommand::Drive {
                wheel_rad_s: r.f64(n::DRIVE_WHEEL_RAD_S[i])?,
            },
            6 => LegCommand::Brake,
            7 => LegCommand::Coast,
            8 => LegCommand::ChassisVelocity {
                velocity_world_m_s: r.f64s(n::CHASSIS_VELOCITY_VELOCITY_WORLD_M_S[i])?,
            },
            tag => {
                return Err(DecodeError::InvalidTag {
                    field: n::COMMAND[i],
                    tag,
                })
            }
        })
    })?;
    Ok(LegCommands {
        header,
        legs,
        source_seq: r.u64(n::SOURCE_SEQ)?,
    })
}

// ---------------------------------------------------------------- planner status

fn put_planner_status(w: &mut Writer<'_>, m: &PlannerStatus) {
    w.u8(phase_tag(m.phase));
    w.flag(&m.lifted_leg);
    if let Some(leg) = m.lifted_leg {
        w.u8(leg_tag(leg));
    }
    w.u8(m.legs_climbed);
    let count = m.support_polygon_m.len().min(usize::from(u16::MAX));
    w.u16(u16::try_from(count).unwrap_or(u16::MAX));
    for vertex in m.support_polygon_m.iter().take(count) {
        w.f64s(vertex);
    }
    w.opt_f64s(&m.target_cop_m);
    w.opt_f64s(&m.measured_cop_m);
    w.flag(&m.mos_m);
    if let Some(mos) = m.mos_m {
        w.f64(mos);
    }
    w.flag(&m.event);
    if let Some(event) = &m.event {
        let text = truncate_to_char_boundary(event, MAX_EVENT_BYTES);
        w.u16(u16::try_from(text.len()).unwrap_or(u16::MAX));
        w.bytes(text.as_bytes());
    }
}

fn get_planner_status(r: &mut Reader<'_>, header: Header) -> Result<PlannerStatus, DecodeError> {
    use f::planner_status as n;
    let tag = r.u8(n::PHASE)?;
    let phase = Phase::ALL
        .get(usize::from(tag))
        .copied()
        .ok_or(DecodeError::InvalidTag {
            field: n::PHASE,
            tag,
        })?;
    let lifted_leg = if r.flag(n::LIFTED_LEG)? {
        let tag = r.u8(n::LIFTED_LEG)?;
        Some(
            LegId::from_index(usize::from(tag)).ok_or(DecodeError::InvalidTag {
                field: n::LIFTED_LEG,
                tag,
            })?,
        )
    } else {
        None
    };
    let legs_climbed = r.u8(n::LEGS_CLIMBED)?;
    let count = usize::from(r.u16(n::SUPPORT_POLYGON_M)?);
    let needed = count * 16;
    if needed > r.remaining() {
        return Err(DecodeError::Truncated {
            needed,
            available: r.remaining(),
            field: n::SUPPORT_POLYGON_M,
        });
    }
    let mut support_polygon_m = Vec::with_capacity(count);
    for _ in 0..count {
        support_polygon_m.push(r.f64s(n::SUPPORT_POLYGON_M)?);
    }
    let target_cop_m = r.opt_f64s(n::TARGET_COP_M)?;
    let measured_cop_m = r.opt_f64s(n::MEASURED_COP_M)?;
    let mos_m = if r.flag(n::MOS_M)? {
        Some(r.f64(n::MOS_M)?)
    } else {
        None
    };
    let event = if r.flag(n::EVENT)? {
        let len = usize::from(r.u16(n::EVENT)?);
        if len > MAX_EVENT_BYTES {
            return Err(DecodeError::TooLong {
                field: n::EVENT,
                len,
                max: MAX_EVENT_BYTES,
            });
        }
        Some(r.str(len, n::EVENT)?.to_owned())
    } else {
        None
    };
    Ok(PlannerStatus {
        header,
        phase,
        lifted_leg,
        legs_climbed,
        support_polygon_m,
        target_cop_m,
        measured_cop_m,
        mos_m,
        event,
    })
}

/// Wire tag of a phase: its position in [`Phase::ALL`].
fn phase_tag(phase: Phase) -> u8 {
    phase as u8
}

/// Wire value of a leg: its index, 0 to 3.
fn leg_tag(leg: LegId) -> u8 {
    leg as u8
}

#[cfg(test)]
mod tests;
