"""Benchmark of the node suite over DDS on loopback (not a test): latency, jitter, CPU, speed-up.

    .venv/bin/python bench/bench_nodes.py [--lockstep-s 600] [--realtime-s 10]

1. Real time (``clock_mode: wall``, defaults, 50 Hz): the simulator's publish-period jitter as
   the probe receives ``/pose`` (and the stamps' own spacing), and the CPU of each node.
2. Lockstep (sim clock, the section-6 scenario: wind node at 50 Hz, controller, simulator): the
   round trip of one period — the simulator publishes a tick, the wind node samples it, the
   controller answers with its stamped command, the simulator integrates and publishes the
   next — as the wall time between successive ``/clock`` ticks (median, p99); the speed-up of
   the whole run (sim seconds per wall second) and the CPU of each node.
3. The same lockstep run with the three nodes composed in one ``kite-suite`` process (one
   executor), and its speed as a ratio to phase 2's, measured in the same run.

Outside phase 3 each node is its own process; all run in a private ROS domain, loopback only (the
test harness). Every phase is bounded by a wall-time limit.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "test"))

import harness

from kite_ros.ros_env import config_dir

BIN = Path(sys.executable).parent
TICK_S = os.sysconf("SC_CLK_TCK")


def cpu_seconds(pid: int) -> float:
    """User + system CPU time of a process so far (s)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / TICK_S


def stats_ms(values_s: np.ndarray) -> str:
    v = np.asarray(values_s) * 1e3
    return (f"median {np.median(v):.3f} ms, p99 {np.percentile(v, 99):.3f} ms, "
            f"max {np.max(v):.3f} ms (n = {len(v)})")


def realtime(launcher, probe, seconds: float) -> None:
    from geometry_msgs.msg import PoseStamped

    pose = probe.subscribe("/pose", PoseStamped)
    wind = launcher("wind", params={"speed": 7.0})
    controller = launcher("controller")
    simulator = launcher("simulator")
    assert probe.wait_for_publishers("/pose", 1, timeout=20), simulator.output()
    probe.spin_for(1.0)  # let start-up settle
    pose.clear()
    nodes = {"wind": wind, "controller": controller, "simulator": simulator}
    cpu0 = {name: cpu_seconds(node.pid) for name, node in nodes.items()}
    wall0 = time.monotonic()
    probe.spin_for(seconds)
    wall = time.monotonic() - wall0
    cpu = {name: (cpu_seconds(node.pid) - cpu0[name]) / wall for name, node in nodes.items()}
    arrivals = np.diff(pose.times)
    stamps = np.diff([m.header.stamp.sec + m.header.stamp.nanosec * 1e-9
                      for m in pose.messages])
    print(f"real time, 50 Hz, {seconds:g} s: {len(pose)} poses "
          f"({len(pose) / wall:.2f} Hz received)")
    print(f"  arrival period: {stats_ms(arrivals)}; jitter (std) "
          f"{np.std(arrivals) * 1e3:.3f} ms, p99 |period - 20 ms| "
          f"{np.percentile(np.abs(arrivals - 0.02), 99) * 1e3:.3f} ms")
    print(f"  stamp period: min {np.min(stamps) * 1e3:.6f} ms, max {np.max(stamps) * 1e3:.6f} ms")
    print("  CPU (fraction of one core): "
          + ", ".join(f"{name} {value * 100:.1f} %" for name, value in cpu.items()))
    for node in nodes.values():
        node.stop()


def lockstep(launcher, probe, sim_seconds: float, limit_s: float, composed: bool) -> float:
    """Fly the scenario in lockstep; return the speed-up (sim s per wall s)."""
    from rosgraph_msgs.msg import Clock

    from kite_ros.nodes.common import topic_qos

    clock = probe.subscribe("/clock", Clock, topic_qos(clock=True))
    scenario = config_dir() / "scenario_section6_gust.yaml"
    wind_file = config_dir() / "wind_section6_gust.yaml"
    wind_params = {"use_sim_time": True, "rate_hz": 50.0}
    simulator_params = {"lockstep_timeout_s": 60.0}
    if composed:  # one kite-suite process: per-node overrides, both files (sections per node)
        simulator = launcher(
            "suite", executable=[BIN / "kite-suite", "--nodes", "simulator,controller,wind"],
            params_file=scenario, extra_args=["--params-file", str(wind_file)],
            params={**{f"wind:{k}": v for k, v in wind_params.items()},
                    **{f"simulator:{k}": v for k, v in simulator_params.items()}})
        nodes = {"suite": simulator}
    else:
        wind = launcher("wind", params_file=wind_file, params=wind_params)
        controller = launcher("controller", params_file=scenario)
        simulator = launcher("simulator", params_file=scenario, params=simulator_params)
        nodes = {"wind": wind, "controller": controller, "simulator": simulator}
    assert probe.wait_for_publishers("/clock", 1, timeout=20), simulator.output()
    simulator.wait_for_output("lockstep: answering nodes found, starting", timeout=20)
    assert probe.spin_until(lambda: len(clock) > 0, 20)
    cpu0 = {name: cpu_seconds(node.pid) for name, node in nodes.items()}
    wall0 = time.monotonic()

    def sim_t() -> float:
        c = clock.messages[-1].clock
        return c.sec + c.nanosec * 1e-9 - 1.0

    t_start = sim_t()
    done = probe.spin_until(lambda: sim_t() >= sim_seconds, limit_s)
    wall = time.monotonic() - wall0
    cpu = {name: (cpu_seconds(node.pid) - cpu0[name]) / wall for name, node in nodes.items()}
    flown = sim_t() - t_start
    ticks = np.array([c.clock.sec + c.clock.nanosec * 1e-9 for c in clock.messages])
    times = np.array(clock.times)
    # Successive distinct ticks (a repeated tick, republished while waiting, would be a retry).
    step = np.flatnonzero(np.diff(ticks) > 0)
    period = np.diff(times[np.r_[0, step + 1]]) / np.maximum(np.round(
        np.diff(ticks[np.r_[0, step + 1]]) / 0.02), 1)
    layout = "one process (kite-suite)" if composed else "one process per node"
    print(f"lockstep, section-6 scenario, {layout}: {flown:.1f} s of sim time in {wall:.1f} s wall"
          f"{'' if done else ' (wall-time limit reached)'}: speed-up {flown / wall:.1f}x")
    print(f"  loop round trip per 20 ms period (tick -> wind -> controller -> simulator -> "
          f"tick): {stats_ms(period)}")
    print("  CPU (fraction of one core): "
          + ", ".join(f"{name} {value * 100:.1f} %" for name, value in cpu.items()))
    timeouts = "time-outs" in simulator.output()
    print(f"  lockstep time-outs: {'yes' if timeouts else 'none'}; "
          f"math check {'ok' if math.isfinite(flown) else 'bad'}")
    for node in nodes.values():
        node.stop()
    return flown / wall


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--realtime-s", type=float, default=10.0)
    parser.add_argument("--lockstep-s", type=float, default=600.0, help="sim seconds to fly")
    parser.add_argument("--limit-s", type=float, default=600.0, help="wall-time limit")
    args = parser.parse_args()
    log_dir = Path(tempfile.mkdtemp(prefix="kite_ros-bench-"))
    session = harness.configure(log_dir)
    print(f"ROS_DOMAIN_ID={session.domain_id} (loopback only), logs in {log_dir}")
    probe = harness.Probe("kite_bench")
    try:
        launcher = harness.Launcher(log_dir, session)
        try:
            realtime(launcher, probe, args.realtime_s)
        finally:
            launcher.stop_all()
        speed = {}
        for composed in (False, True):
            probe.close()
            probe = harness.Probe("kite_bench")
            launcher = harness.Launcher(log_dir, session)
            try:
                speed[composed] = lockstep(launcher, probe, args.lockstep_s, args.limit_s,
                                           composed)
            finally:
                launcher.stop_all()
        print(f"composition: one process is {speed[True] / speed[False]:.2f}x the lockstep "
              "speed of one process per node (same run)")
    finally:
        probe.close()
        session.close()


if __name__ == "__main__":
    main()
