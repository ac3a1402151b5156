"""Benchmark of the Foxglove bridge (not a test): its CPU at real time and its latency.

    .venv/bin/python bench/bench_foxglove.py [--seconds 15]

The suite runs in real time (``clock_mode: wall``, 50 Hz) with ``kite-foxglove`` and a
Foxglove WebSocket client (test_foxglove's) subscribed to every channel. Measured in the same
run:

- latency from publish to receipt of ``/pose`` (receive wall time minus the pose's stamp, which
  the simulator takes on the wall clock as it publishes): the client through the bridge, against
  a plain rclpy subscriber (the probe) of the same messages, the baseline;
- the bridge's CPU (fraction of one core) while it forwards the whole suite to the client,
  against the simulator's, which produces it.

Each node is its own process in a private ROS domain, loopback only (the test harness).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "test"))

import harness
from test_foxglove import TYPESTORE, FoxgloveClient, start_bridge

from kite_ros.bringup import cpu_seconds


def stats_ms(values_s: np.ndarray) -> str:
    v = np.asarray(values_s) * 1e3
    return (f"median {np.median(v):.3f} ms, p99 {np.percentile(v, 99):.3f} ms, "
            f"max {np.max(v):.3f} ms (n = {len(v)})")


def stamp_s(pose) -> float:
    return pose.header.stamp.sec + pose.header.stamp.nanosec * 1e-9


def run(seconds: float) -> None:
    from geometry_msgs.msg import PoseStamped

    logs = Path(tempfile.mkdtemp(prefix="bench_foxglove-"))
    session = harness.configure(logs)
    launcher, probe = harness.Launcher(logs, session), harness.Probe("bench_probe")
    client = None
    try:
        pose = probe.subscribe("/pose", PoseStamped)
        nodes = {"wind": launcher("wind", params={"speed": 7.0}),
                 "controller": launcher("controller"), "simulator": launcher("simulator")}
        assert probe.wait_for_publishers("/pose", 1, timeout=20), nodes["simulator"].output()
        bridge, port = start_bridge(launcher)
        nodes["foxglove"] = bridge
        client = FoxgloveClient(port)
        wanted = ["/pose", "/altitude", "/joint_states", "/markers", "/flight_state",
                  "/wind", "/bridle_angle_cmd", "/line_tension", "/foxglove/transforms"]
        subs = client.subscribe(wanted)
        probe.spin_for(2.0)  # start-up settles, every channel flows
        pose.clear()
        with client.lock:
            client.data.clear()
            client.arrivals.clear()
        offset = time.time() - time.monotonic()  # probe receive times are monotonic
        cpu0 = {name: cpu_seconds(node.pid) for name, node in nodes.items()}
        wall0 = time.monotonic()
        probe.spin_for(seconds)
        wall = time.monotonic() - wall0
        cpu = {name: (cpu_seconds(node.pid) - cpu0[name]) / wall for name, node in nodes.items()}
        with client.lock:
            received = list(client.arrivals.get(subs["/pose"], []))
            counts = {topic: len(client.data.get(sub, [])) for topic, sub in subs.items()}
        direct = np.array([t + offset - stamp_s(m) for t, m in zip(pose.times, pose.messages)])
        bridged = np.array([arrival - stamp_s(TYPESTORE.deserialize_cdr(
            raw, "geometry_msgs/msg/PoseStamped")) for arrival, raw in received])
        print(f"real time, 50 Hz, {seconds:g} s; the client received "
              + ", ".join(f"{t} {n}" for t, n in counts.items()))
        print(f"  /pose latency, plain rclpy subscriber (baseline): {stats_ms(direct)}")
        print(f"  /pose latency, Foxglove client through the bridge: {stats_ms(bridged)}")
        print(f"  median ratio bridge / baseline: {np.median(bridged) / np.median(direct):.2f}; "
              f"added by the bridge: {(np.median(bridged) - np.median(direct)) * 1e3:.2f} ms "
              "(the stamp is the state's time, so both include the simulator's own delay)")
        print("  CPU (fraction of one core): "
              + ", ".join(f"{name} {value * 100:.1f} %" for name, value in cpu.items()))
        print(f"  bridge CPU / simulator CPU: {cpu['foxglove'] / cpu['simulator']:.2f}")
    finally:
        if client is not None:
            client.close()
        launcher.stop_all()
        probe.close()
        session.close()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=15.0)
    run(parser.parse_args().seconds)


if __name__ == "__main__":
    main()
