"""A decoder of every hwlv frame kind, written from protocol/README.md alone.

Reads hex frames, one per line, from the file given as the first argument, and prints each
frame decoded as one JSON object per line, in the shape the Rust crate prints messages as JSON
(its serde derives): `{"kind": "sensor_readings", "header": {...}, ...}`. A frame the spec
refuses is printed as `{"refused": "<reason>"}`. The test `tests/conformance.rs` compares the
two field for field. Standard library only.
"""

import json
import math
import struct
import sys
import zlib

VERSION = 6
KINDS = {1: "sensor_readings", 2: "ground_truth", 3: "joint_targets", 4: "sensing_state",
         5: "leg_commands", 6: "planner_status", 7: "barrier"}
PHASES = ["idle", "driving", "step_detected", "redistributing", "relocating_support",
          "shifting_chassis", "confirm_unloaded", "climbing", "end_of_step", "touchdown",
          "reloading", "posture_adjust", "done", "failed", "safe_hold"]
LEGS = ["leg1", "leg2", "leg3", "leg4"]
MAX_EVENT_BYTES = 256


class Refused(Exception):
    pass


class Reader:
    def __init__(self, data: bytes, off: int):
        self.data = data
        self.off = off

    def take(self, fmt: str):
        size = struct.calcsize("<" + fmt)
        if self.off + size > len(self.data):
            raise Refused(f"truncated at byte {self.off}")
        values = struct.unpack_from("<" + fmt, self.data, self.off)
        self.off += size
        return values

    def u8(self):
        return self.take("B")[0]

    def u16(self):
        return self.take("H")[0]

    def u32(self):
        return self.take("I")[0]

    def u64(self):
        return self.take("Q")[0]

    def f64(self):
        (x,) = self.take("d")
        if not math.isfinite(x):
            raise Refused("NaN or inf")
        return x

    def f64s(self, k: int):
        return [self.f64() for _ in range(k)]

    def boolean(self):
        b = self.u8()
        if b not in (0, 1):
            raise Refused(f"bool {b}")
        return b == 1

    def option(self, read):
        flag = self.u8()
        if flag == 0:
            return None
        if flag != 1:
            raise Refused(f"option flag {flag}")
        return read()

    def string(self):
        n = self.u16()
        if self.off + n > len(self.data):
            raise Refused("truncated string")
        raw = self.data[self.off:self.off + n]
        self.off += n
        return raw.decode("utf-8")


def pose(r: Reader):
    return {"position_m": r.f64s(3), "orientation_xyzw": r.f64s(4)}


def sensor_readings(r: Reader):
    legs = [{
        "joint_angles_rad": r.f64s(3),
        "joint_rates_rad_s": r.f64s(3),
        "wheel_angle_rad": r.f64(),
        "wheel_rate_rad_s": r.f64(),
        "spring_extension_m": r.f64(),
        "spring_torsion_rad": r.f64(),
        "joint_goals_rad": r.f64s(3),
    } for _ in range(4)]
    imu = {"roll_rad": r.f64(), "pitch_rad": r.f64(), "roll_rate_rad_s": r.f64(),
           "pitch_rate_rad_s": r.f64()}
    return {"legs": legs, "imu": imu, "drives_holding": r.boolean()}


def ground_truth(r: Reader):
    out = {"chassis": pose(r), "chassis_linear_velocity_m_s": r.f64s(3),
           "chassis_angular_velocity_rad_s": r.f64s(3)}
    legs = []
    for _ in range(4):
        links = [pose(r) for _ in range(5)]
        contact = r.option(lambda: {"force_n": r.f64s(3), "point_m": r.f64s(3)})
        legs.append({"links": links, "contact": contact})
    out["legs"] = legs
    out["terrain_contacts"] = r.u32()
    out["centre_of_mass_m"] = r.f64s(3)
    return out


def wheel(r: Reader):
    tag = r.u8()
    if tag == 0:
        return {"mode": "brake"}
    if tag == 1:
        return {"mode": "velocity", "rad_s": r.f64()}
    if tag == 2:
        return {"mode": "free"}
    raise Refused(f"wheel tag {tag}")


def joint_targets(r: Reader):
    legs = [{"position_rad": r.f64s(3), "velocity_rad_s": r.f64s(3), "wheel": wheel(r)}
            for _ in range(4)]
    return {"legs": legs}


def sensing_state(r: Reader):
    legs = [{
        "force_sensor_n": r.f64s(3),
        "force_world_n": r.f64s(3),
        "contact_force_world_n": r.option(lambda: r.f64s(3)),
        "ankle_platform_m": r.f64s(3),
        "ankle_world_m": r.f64s(3),
        "contact": r.boolean(),
        "step_detected": r.boolean(),
        "wheel_travel_m": r.f64(),
    } for _ in range(4)]
    return {"legs": legs, "cop_m": r.option(lambda: r.f64s(2)), "roll_rad": r.f64(),
            "pitch_rad": r.f64(), "source_seq": r.u64(), "drives_holding": r.boolean()}


def command(r: Reader):
    tag = r.u8()
    if tag == 0:
        return {"command": "hold"}
    if tag == 1:
        return {"command": "tip_position", "target_platform_m": r.f64s(3),
                "max_speed_m_s": r.f64()}
    if tag == 2:
        return {"command": "tip_velocity", "velocity_world_m_s": r.f64s(3)}
    if tag == 3:
        return {"command": "hybrid_force", "force_x_desired_n": r.f64(),
                "kp_m_s_per_n": r.f64(), "velocity_z_m_s": r.f64()}
    if tag == 4:
        return {"command": "chassis_shift", "delta_world_m": r.f64s(3),
                "max_speed_m_s": r.f64()}
    if tag == 5:
        return {"command": "drive", "wheel_rad_s": r.f64()}
    if tag == 6:
        return {"command": "brake"}
    if tag == 7:
        return {"command": "coast"}
    if tag == 8:
        return {"command": "chassis_velocity", "velocity_world_m_s": r.f64s(3)}
    raise Refused(f"command tag {tag}")


def leg_commands(r: Reader):
    legs = [command(r) for _ in range(4)]
    return {"legs": legs, "source_seq": r.u64()}


def planner_status(r: Reader):
    phase = r.u8()
    if phase >= len(PHASES):
        raise Refused(f"phase {phase}")

    def leg():
        i = r.u8()
        if i > 3:
            raise Refused(f"lifted_leg {i}")
        return LEGS[i]

    out = {"phase": PHASES[phase], "lifted_leg": r.option(leg), "legs_climbed": r.u8()}
    out["support_polygon_m"] = [r.f64s(2) for _ in range(r.u16())]
    out["target_cop_m"] = r.option(lambda: r.f64s(2))
    out["measured_cop_m"] = r.option(lambda: r.f64s(2))
    out["mos_m"] = r.option(r.f64)

    def event():
        text = r.string()
        if len(text.encode("utf-8")) > MAX_EVENT_BYTES:
            raise Refused("event over 256 bytes")
        return text

    out["event"] = r.option(event)
    return out


BODIES = {1: sensor_readings, 2: ground_truth, 3: joint_targets, 4: sensing_state,
          5: leg_commands, 6: planner_status, 7: lambda r: {}}


def decode(frame: bytes) -> dict:
    if len(frame) < 12:
        raise Refused("shorter than the prefix")
    magic, version, kind, reserved, length = struct.unpack_from("<4sHBBI", frame, 0)
    if magic != b"HWLV":
        raise Refused("magic")
    if version != VERSION:
        raise Refused(f"version {version}")
    if len(frame) < 16:
        raise Refused("shorter than the prefix and checksum")
    (checksum,) = struct.unpack_from("<I", frame, len(frame) - 4)
    frame = frame[:-4]
    if zlib.crc32(frame) != checksum:
        raise Refused("checksum")
    if kind not in KINDS:
        raise Refused(f"kind {kind}")
    if reserved != 0:
        raise Refused("reserved byte")
    if len(frame) != 12 + length:
        raise Refused("length")
    r = Reader(frame, 12)
    n = r.u8()
    if not 1 <= n <= 64 or r.off + n > len(frame):
        raise Refused("robot length")
    robot = frame[r.off:r.off + n].decode("utf-8")
    if not all(c.isascii() and (c.isalnum() or c in "_-") for c in robot):
        raise Refused("robot id")
    r.off += n
    seq, sim_time_ns = r.u64(), r.u64()
    body = BODIES[kind](r)
    if r.off != len(frame):
        raise Refused("trailing bytes")
    return {"kind": KINDS[kind],
            "header": {"robot": robot, "seq": seq, "sim_time_ns": sim_time_ns}, **body}


def main():
    with open(sys.argv[1]) as f:
        for line in f:
            line = line.strip()
            if not line:
                continue
            try:
                out = decode(bytes.fromhex(line))
            except (Refused, UnicodeDecodeError) as e:
                out = {"refused": str(e)}
            print(json.dumps(out))


if __name__ == "__main__":
    main()
