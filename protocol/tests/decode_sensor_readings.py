#!/usr/bin/env python3
"""Checks the Python recipe of protocol/README.md against a golden SensorReadings frame.

Runs the README's ```python block exactly as written (so the documented recipe is the tested
one), decodes the hex file given as argument (default: tests/golden/sensor_readings.hex) and
prints one `name value...` line per field, floats with repr() (shortest round-trip form), for
tests/python_recipe.rs to compare with the Rust decoder. Standard library only.
"""

import pathlib
import sys

HERE = pathlib.Path(__file__).resolve().parent
README = HERE.parent / "README.md"


def recipe_source() -> str:
    text = README.read_text(encoding="utf-8")
    start = text.index("```python\n") + len("```python\n")
    end = text.index("\n```", start)
    return text[start:end]


def main() -> int:
    path = pathlib.Path(sys.argv[1]) if len(sys.argv) > 1 else HERE / "golden" / "sensor_readings.hex"
    namespace = {"__name__": "hwlv_readme_recipe"}
    exec(compile(recipe_source(), str(README), "exec"), namespace)
    frame = bytes.fromhex(path.read_text(encoding="ascii"))
    msg = namespace["decode_sensor_readings"](frame)

    def line(name, *values):
        print(name, *(repr(v) if isinstance(v, float) else str(v) for v in values))

    line("robot", msg["robot"])
    line("seq", msg["seq"])
    line("sim_time_ns", msg["sim_time_ns"])
    for i, leg in enumerate(msg["legs"]):
        for field, value in leg.items():
            line(f"legs[{i}].{field}", *(value if isinstance(value, list) else [value]))
    for field, value in msg["imu"].items():
        line(f"imu.{field}", value)
    line("drives_holding", msg["drives_holding"])

    # The recipe must also refuse what the Rust decoder refuses.
    for broken in (frame[:-1], frame + b"\0", frame[:4] + bytes([frame[4] + 1]) + frame[5:]):
        try:
            namespace["decode_sensor_readings"](broken)
        except (ValueError, IndexError, __import__("struct").error):
            pass
        else:
            print("the recipe accepted a broken frame", file=sys.stderr)
            return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
