"""A slow observer of a robot's zenoh network (eclipse-zenoh 1.10.2): a client of the router at
argv[1] that subscribes to the robots' telemetry (ground truth, planner status) and their log
batches, and sleeps 2 ms per sample. It prints "ready"
once subscribed, and the number of samples it took when its standard input closes."""
import json
import os
import sys
import time

import zenoh

conf = zenoh.Config()
conf.insert_json5("mode", '"client"')
conf.insert_json5("connect/endpoints", json.dumps([sys.argv[1]]))
session = zenoh.open(conf)
taken = 0


def on_sample(_sample):
    global taken
    taken += 1
    time.sleep(0.002)


subscribers = [
    session.declare_subscriber(key, on_sample)
    for key in ["hwlv/*/plant/truth", "hwlv/*/planner/status", "hwlv/*/*/*/log"]
]
print("ready", flush=True)
sys.stdin.read()
print(taken, flush=True)
# At once: the samples still queued for the callback would take seconds to sleep through.
os._exit(0)
