//! Static names of every field, as they appear in [`DecodeError`](super::DecodeError)s.
//! Per-leg fields carry the leg's index: `sensor_readings.legs[2].joint_angles_rad`.

/// `["<msg>.legs[0].<field>", ..., "<msg>.legs[3].<field>"]`.
macro_rules! legs4 {
    ($msg:literal, $field:literal) => {
        [
            concat!($msg, ".legs[0].", $field),
            concat!($msg, ".legs[1].", $field),
            concat!($msg, ".legs[2].", $field),
            concat!($msg, ".legs[3].", $field),
        ]
    };
}

/// `names[leg][link]` = `"ground_truth.legs[<leg>].links[<link>].<field>"`.
macro_rules! leg_links {
    ($field:literal) => {
        [
            leg_links!(@leg "0", $field),
            leg_links!(@leg "1", $field),
            leg_links!(@leg "2", $field),
            leg_links!(@leg "3", $field),
        ]
    };
    (@leg $leg:literal, $field:literal) => {
        [
            concat!("ground_truth.legs[", $leg, "].links[0].", $field),
            concat!("ground_truth.legs[", $leg, "].links[1].", $field),
            concat!("ground_truth.legs[", $leg, "].links[2].", $field),
            concat!("ground_truth.legs[", $leg, "].links[3].", $field),
            concat!("ground_truth.legs[", $leg, "].links[4].", $field),
        ]
    };
}

/// One name per leg.
pub(crate) type PerLeg = [&'static str; 4];

pub(crate) mod frame {
    pub(crate) const MAGIC: &str = "frame.magic";
    pub(crate) const VERSION: &str = "frame.version";
    pub(crate) const KIND: &str = "frame.kind";
    pub(crate) const RESERVED: &str = "frame.reserved";
    pub(crate) const LENGTH: &str = "frame.length";
    /// The bytes after the prefix, as declared by `frame.length`.
    pub(crate) const PAYLOAD: &str = "frame.payload";
    pub(crate) const CHECKSUM: &str = "frame.checksum";
}

pub(crate) mod header {
    pub(crate) const ROBOT: &str = "header.robot";
    pub(crate) const SEQ: &str = "header.seq";
    pub(crate) const SIM_TIME_NS: &str = "header.sim_time_ns";
}

pub(crate) mod sensor_readings {
    use super::PerLeg;
    pub(crate) const JOINT_ANGLES_RAD: PerLeg = legs4!("sensor_readings", "joint_angles_rad");
    pub(crate) const JOINT_RATES_RAD_S: PerLeg = legs4!("sensor_readings", "joint_rates_rad_s");
    pub(crate) const WHEEL_ANGLE_RAD: PerLeg = legs4!("sensor_readings", "wheel_angle_rad");
    pub(crate) const WHEEL_RATE_RAD_S: PerLeg = legs4!("sensor_readings", "wheel_rate_rad_s");
    pub(crate) const SPRING_EXTENSION_M: PerLeg = legs4!("sensor_readings", "spring_extension_m");
    pub(crate) const SPRING_TORSION_RAD: PerLeg = legs4!("sensor_readings", "spring_torsion_rad");
    pub(crate) const JOINT_GOALS_RAD: PerLeg = legs4!("sensor_readings", "joint_goals_rad");
    pub(crate) const IMU_ROLL_RAD: &str = "sensor_readings.imu.roll_rad";
    pub(crate) const IMU_PITCH_RAD: &str = "sensor_readings.imu.pitch_rad";
    pub(crate) const IMU_ROLL_RATE_RAD_S: &str = "sensor_readings.imu.roll_rate_rad_s";
    pub(crate) const IMU_PITCH_RATE_RAD_S: &str = "sensor_readings.imu.pitch_rate_rad_s";
    pub(crate) const DRIVES_HOLDING: &str = "sensor_readings.drives_holding";
}

pub(crate) mod ground_truth {
    use super::PerLeg;
    pub(crate) const CHASSIS_POSITION_M: &str = "ground_truth.chassis.position_m";
    pub(crate) const CHASSIS_ORIENTATION_XYZW: &str = "ground_truth.chassis.orientation_xyzw";
    pub(crate) const CHASSIS_LINEAR_VELOCITY_M_S: &str = "ground_truth.chassis_linear_velocity_m_s";
    pub(crate) const CHASSIS_ANGULAR_VELOCITY_RAD_S: &str =
        "ground_truth.chassis_angular_velocity_rad_s";
    pub(crate) const LINK_POSITION_M: [[&str; 5]; 4] = leg_links!("position_m");
    pub(crate) const LINK_ORIENTATION_XYZW: [[&str; 5]; 4] = leg_links!("orientation_xyzw");
    pub(crate) const CONTACT: PerLeg = legs4!("ground_truth", "contact");
    pub(crate) const CONTACT_FORCE_N: PerLeg = legs4!("ground_truth", "contact.force_n");
    pub(crate) const CONTACT_POINT_M: PerLeg = legs4!("ground_truth", "contact.point_m");
    pub(crate) const TERRAIN_CONTACTS: &str = "ground_truth.terrain_contacts";
    pub(crate) const CENTRE_OF_MASS_M: &str = "ground_truth.centre_of_mass_m";
}

pub(crate) mod joint_targets {
    use super::PerLeg;
    pub(crate) const POSITION_RAD: PerLeg = legs4!("joint_targets", "position_rad");
    pub(crate) const VELOCITY_RAD_S: PerLeg = legs4!("joint_targets", "velocity_rad_s");
    pub(crate) const WHEEL: PerLeg = legs4!("joint_targets", "wheel");
    pub(crate) const WHEEL_RAD_S: PerLeg = legs4!("joint_targets", "wheel.velocity.rad_s");
}

pub(crate) mod sensing_state {
    use super::PerLeg;
    pub(crate) const FORCE_SENSOR_N: PerLeg = legs4!("sensing_state", "force_sensor_n");
    pub(crate) const FORCE_WORLD_N: PerLeg = legs4!("sensing_state", "force_world_n");
    pub(crate) const CONTACT_FORCE_WORLD_N: PerLeg =
        legs4!("sensing_state", "contact_force_world_n");
    pub(crate) const ANKLE_PLATFORM_M: PerLeg = legs4!("sensing_state", "ankle_platform_m");
    pub(crate) const ANKLE_WORLD_M: PerLeg = legs4!("sensing_state", "ankle_world_m");
    pub(crate) const CONTACT: PerLeg = legs4!("sensing_state", "contact");
    pub(crate) const STEP_DETECTED: PerLeg = legs4!("sensing_state", "step_detected");
    pub(crate) const WHEEL_TRAVEL_M: PerLeg = legs4!("sensing_state", "wheel_travel_m");
    pub(crate) const COP_M: &str = "sensing_state.cop_m";
    pub(crate) const ROLL_RAD: &str = "sensing_state.roll_rad";
    pub(crate) const PITCH_RAD: &str = "sensing_state.pitch_rad";
    pub(crate) const SOURCE_SEQ: &str = "sensing_state.source_seq";
    pub(crate) const DRIVES_HOLDING: &str = "sensing_state.drives_holding";
}

pub(crate) mod leg_commands {
    use super::PerLeg;
    pub(crate) const COMMAND: PerLeg = legs4!("leg_commands", "command");
    pub(crate) const TIP_POSITION_TARGET_PLATFORM_M: PerLeg =
        legs4!("leg_commands", "tip_position.target_platform_m");
    pub(crate) const TIP_POSITION_MAX_SPEED_M_S: PerLeg =
        legs4!("leg_commands", "tip_position.max_speed_m_s");
    pub(crate) const TIP_VELOCITY_VELOCITY_WORLD_M_S: PerLeg =
        legs4!("leg_commands", "tip_velocity.velocity_world_m_s");
    pub(crate) const HYBRID_FORCE_FORCE_X_DESIRED_N: PerLeg =
        legs4!("leg_commands", "hybrid_force.force_x_desired_n");
    pub(crate) const HYBRID_FORCE_KP_M_S_PER_N: PerLeg =
        legs4!("leg_commands", "hybrid_force.kp_m_s_per_n");
    pub(crate) const HYBRID_FORCE_VELOCITY_Z_M_S: PerLeg =
        legs4!("leg_commands", "hybrid_force.velocity_z_m_s");
    pub(crate) const CHASSIS_SHIFT_DELTA_WORLD_M: PerLeg =
        legs4!("leg_commands", "chassis_shift.delta_world_m");
    pub(crate) const CHASSIS_SHIFT_MAX_SPEED_M_S: PerLeg =
        legs4!("leg_commands", "chassis_shift.max_speed_m_s");
    pub(crate) const DRIVE_WHEEL_RAD_S: PerLeg = legs4!("leg_commands", "drive.wheel_rad_s");
    pub(crate) const CHASSIS_VELOCITY_VELOCITY_WORLD_M_S: PerLeg =
        legs4!("leg_commands", "chassis_velocity.velocity_world_m_s");
    pub(crate) const SOURCE_SEQ: &str = "leg_commands.source_seq";
}

pub(crate) mod planner_status {
    pub(crate) const PHASE: &str = "planner_status.phase";
    pub(crate) const LIFTED_LEG: &str = "planner_status.lifted_leg";
    pub(crate) const LEGS_CLIMBED: &str = "planner_status.legs_climbed";
    pub(crate) const SUPPORT_POLYGON_M: &str = "planner_status.support_polygon_m";
    pub(crate) const TARGET_COP_M: &str = "planner_status.target_cop_m";
    pub(crate) const MEASURED_COP_M: &str = "planner_status.measured_cop_m";
    pub(crate) const MOS_M: &str = "planner_status.mos_m";
    pub(crate) const EVENT: &str = "planner_status.event";
}
