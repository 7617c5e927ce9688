#!/usr/bin/env python3
"""Times MuJoCo on the robot that hwlv-model exports as MJCF: the MuJoCo anchor for the plant's
step time, on the same robot from the same configuration.

Usage: python3 mujoco_bench.py --mjcf FILE [--steps N] [--json]

Two scenes, each started from the model's `stand` keyframe:

  standing       settle for 2000 steps, then time N steps;
  pressing_step  a box step (0.16 m high, its face 0.3 m ahead of the chassis centre) inserted at
                 the <!--TERRAIN--> marker; settle for 2000 steps, drive every wheel at 2 rad/s
                 (ctrl[12:16]) for 3000 steps so that the front wheels reach and press its face,
                 then time N steps, still driving.

Each figure is the median of 5 timed runs, each from a fresh reset. With --json one line:
{"mujoco": VERSION, "standing": {"step_us": ..., "real_time_factor": ...}, "pressing_step": {...}}
where real_time_factor = timestep / step time.
"""

import argparse
import json
import statistics
import sys
import time

try:
    import mujoco
except ImportError:
    sys.exit("error: the mujoco Python package is not installed (pip install mujoco)")

MARKER = "<!--TERRAIN-->"
STEP_GEOM = '<geom name="step" type="box" size="0.5 1 0.08" pos="0.8 0 0.08"/>'
SETTLE_STEPS = 2000
DRIVE_STEPS = 3000
DRIVE_RAD_S = 2.0
RUNS = 5
# The exported actuators: 12 joint servos, then the 4 wheel rates.
WHEELS = slice(12, 16)


def build(mjcf_text, terrain):
    """The model with `terrain` (MJCF geoms) at the marker."""
    if MARKER not in mjcf_text:
        sys.exit(f"error: the MJCF has no {MARKER} marker (is it hwlv-model's export?)")
    model = mujoco.MjModel.from_xml_string(mjcf_text.replace(MARKER, terrain, 1))
    if model.nu != 16:
        sys.exit(f"error: expected 16 actuators (12 servos, 4 wheels), the model has {model.nu}")
    return model


def advance(model, data, steps):
    """`steps` physics steps in one call where the bindings allow it (no Python loop to time)."""
    try:
        mujoco.mj_step(model, data, nstep=steps)
    except TypeError:
        for _ in range(steps):
            mujoco.mj_step(model, data)


def timed_run(model, drive, steps):
    """Resets to `stand`, settles (and drives), then times `steps` steps: seconds and the data."""
    data = mujoco.MjData(model)
    key = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_KEY, "stand")
    if key < 0:
        sys.exit("error: the MJCF has no keyframe named `stand`")
    mujoco.mj_resetDataKeyframe(model, data, key)
    advance(model, data, SETTLE_STEPS)
    if drive:
        data.ctrl[WHEELS] = DRIVE_RAD_S
        advance(model, data, DRIVE_STEPS)
    start = time.perf_counter()
    advance(model, data, steps)
    return time.perf_counter() - start, data


def step_contacts(model, data):
    """How many contacts touch the geom named `step`."""
    step = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "step")
    return sum(1 for c in data.contact[: data.ncon] if step in (c.geom1, c.geom2))


def scene(model, drive, steps):
    times = []
    for _ in range(RUNS):
        seconds, data = timed_run(model, drive, steps)
        times.append(seconds)
    step_s = statistics.median(times) / steps
    return {
        "step_us": round(step_s * 1e6, 3),
        "real_time_factor": round(model.opt.timestep / step_s, 2),
        # For the human-readable report only: where the last run ended.
        "_chassis_z_m": float(data.body("chassis").xpos[2]),
        "_step_contacts": step_contacts(model, data) if drive else 0,
    }


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--mjcf", required=True, help="the MJCF file hwlv-model exported")
    parser.add_argument("--steps", type=int, default=20000, help="steps timed per run (20000)")
    parser.add_argument("--json", action="store_true", help="print one JSON line")
    args = parser.parse_args()
    if args.steps <= 0:
        sys.exit("error: --steps must be positive")
    with open(args.mjcf, encoding="utf-8") as f:
        text = f.read()

    results = {
        "standing": scene(build(text, ""), False, args.steps),
        "pressing_step": scene(build(text, STEP_GEOM), True, args.steps),
    }
    if results["pressing_step"]["_step_contacts"] == 0:
        print("warning: no wheel presses the step in the pressing_step scene", file=sys.stderr)

    if args.json:
        line = {"mujoco": mujoco.__version__}
        for name, r in results.items():
            line[name] = {k: v for k, v in r.items() if not k.startswith("_")}
        print(json.dumps(line))
        return
    timestep = build(text, "").opt.timestep
    print(
        f"MuJoCo {mujoco.__version__}, {args.mjcf}: time step {timestep * 1e3:g} ms, "
        f"{args.steps} steps timed, median of {RUNS} runs"
    )
    for name, r in results.items():
        note = f"chassis at z = {r['_chassis_z_m']:.3f} m"
        if name == "pressing_step":
            note += f", {r['_step_contacts']} contacts on the step"
        print(
            f"  {name:<14} {r['step_us']:9.3f} us/step  {r['real_time_factor']:8.1f}x real time"
            f"  ({note})"
        )


if __name__ == "__main__":
    main()
