"""Benchmark of the fleet over DDS on loopback (not a test): how many kites hold real time.

    .venv/bin/python bench/bench_fleet.py [--window-s 8] [--ladder 1,5,10,20,30,40,60,80]

Every run is in lockstep at 50 Hz (the simulators' default rate), a constant 7 m/s wind, the
open-loop law (``--law``), in a private ROS domain, loopback only (the test harness), each
bounded to ``--window-s`` of wall time after its first tick:

1. Baseline: one kite, the single-kite suite (``kite-simulator``, ``kite-controller``,
   ``kite-wind``, one process each), as fast as lockstep goes: its speed (sim s per wall s).
2. Lockstep speed at N = 10 (``kite-fleet-simulator``, ``kite-fleet-controller``), as a ratio to
   the baseline, and the kite-seconds flown per wall second (N × speed) against it.
3. The largest N that holds real time: N steps up the ladder as fast as lockstep goes until the
   speed drops below 1; one bisection between the last two rungs; then that N at
   ``real_time_factor: 1`` must fly ≥ 0.99 s of sim time per wall second.

Prints the load average before and after: the machine is shared. ``--profile DIR``: py-spy
(the ``bench`` extra) samples both fleet nodes of the N = 10 run for a few seconds and prints
their busiest frames; ``--only-ten`` stops after that run.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "test"))
sys.path.insert(0, str(Path(__file__).resolve().parent))

import harness
from bench_nodes import BIN, top_frames

RATE_HZ = 50.0
PERIOD_S = 1.0 / RATE_HZ
REAL_TIME = 0.99
"""Share of the wall clock a real-time run must fly (sim s per wall s)."""
TICK_S = os.sysconf("SC_CLK_TCK")
PROFILE_S = 5.0
"""Wall time py-spy samples each node (``--profile``)."""


def cpu_seconds(pid: int) -> float:
    """User + system CPU time of a process so far (s)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / TICK_S


TELEMETRY_EVERY = 1
"""Periods between two telemetry publications of the fleet (``--telemetry-every``)."""
LAW = "open_loop"
"""The controllers' law (``--law``)."""


def start(launcher, kites: int, rtf: float) -> dict:
    """The nodes of a run: the single-kite suite (``kites`` 0) or a fleet of ``kites``."""
    lockstep = {"clock_mode": "sim", "lockstep": True, "publish_rate_hz": RATE_HZ,
                "real_time_factor": rtf, "lockstep_timeout_s": 60.0}
    controller = {"use_sim_time": True, "lockstep": True, "rate_hz": RATE_HZ,
                  "lockstep_wind_period_s": PERIOD_S, "law": LAW}
    if kites == 0:
        return {"wind": launcher("wind", params={"use_sim_time": True, "rate_hz": RATE_HZ}),
                "controller": launcher("controller", params=controller),
                "simulator": launcher("simulator", params={
                    **lockstep, "lockstep_wind_period_s": PERIOD_S})}
    return {"controller": launcher("fleet-controller", params={**controller, "kites": kites}),
            "simulator": launcher("fleet-simulator", params={
                **lockstep, "kites": kites, "telemetry_rate_hz": RATE_HZ / TELEMETRY_EVERY})}


def fly(log_dir: Path, session, kites: int, window_s: float,
        rtf: float = 0.0, profile: Path | None = None) -> tuple[float, float]:
    """One bounded run; prints it and returns its speed (sim s per wall s) and the CPU (ms) of
    its busiest process per kite and period."""
    from rosgraph_msgs.msg import Clock

    from kite_ros.nodes.common import topic_qos

    probe = harness.Probe("kite_bench")
    launcher = harness.Launcher(log_dir, session)
    try:
        clock = probe.subscribe("/clock", Clock, topic_qos(clock=True))
        nodes = start(launcher, kites, rtf)
        simulator = nodes["simulator"]
        simulator.wait_for_output("lockstep: answering nodes found, starting", timeout=60)
        assert probe.spin_until(lambda: len(clock) > 0, 30), simulator.output()

        def sim_t() -> float:
            c = clock.messages[-1].clock
            return c.sec + c.nanosec * 1e-9

        # The window opens at the first answered tick: a law's one-off set-up (lqr imports
        # python-control and builds its schedule, seconds) is start-up, not speed.
        first = sim_t()
        assert probe.spin_until(lambda: sim_t() > first, 180), simulator.output()
        probe.spin_for(0.5)
        t0, wall0 = sim_t(), time.monotonic()
        cpu0 = {name: cpu_seconds(node.pid) for name, node in nodes.items()}
        spies = [] if profile is None else [subprocess.Popen(
            [str(BIN / "py-spy"), "record", "--pid", str(node.pid), "-d", f"{PROFILE_S:g}",
             "-r", "250", "-f", "raw", "--nonblocking", "-o", str(profile / f"{name}.txt")],
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL) for name, node in nodes.items()]
        probe.spin_for(window_s)
        for spy in spies:
            spy.wait()
        wall = time.monotonic() - wall0
        speed = (sim_t() - t0) / wall
        cpu = {name: (cpu_seconds(node.pid) - cpu0[name]) / wall for name, node in nodes.items()}
        periods = speed * wall / PERIOD_S
        per_kite_ms = {name: (cpu_seconds(node.pid) - cpu0[name]) / max(periods, 1) /
                       max(kites, 1) * 1e3 for name, node in nodes.items()}
        what = "single-kite suite" if kites == 0 else f"fleet of {kites:3d}"
        pace = "real time" if rtf else "as fast as lockstep goes"
        timeouts = "time-outs" in simulator.output()
        print(f"  {what}, {pace}: speed {speed:6.2f}x ({speed * max(kites, 1):7.1f} kite-s per "
              "wall s); CPU " + ", ".join(f"{n} {v * 100:.0f} %" for n, v in cpu.items())
              + "; CPU per kite-period " + ", ".join(f"{n} {v:.2f} ms"
                                                    for n, v in per_kite_ms.items())
              + (" (lockstep time-outs)" if timeouts else "")
              + f"; load {os.getloadavg()[0]:.1f}", flush=True)
        return speed, max(per_kite_ms.values())
    finally:
        launcher.stop_all()
        probe.close()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--window-s", type=float, default=8.0,
                        help="wall time measured per run, after its first tick")
    parser.add_argument("--ladder", default="1,5,10,20,30,40,60,80",
                        help="comma-separated fleet sizes to step up")
    parser.add_argument("--telemetry-every", type=int, default=1,
                        help="the fleet's telemetry every this many periods (its "
                             "telemetry_rate_hz = 50 / this; default 1: every topic every period)")
    parser.add_argument("--law", default="open_loop",
                        help="every controller's law (default open_loop, section 6's; lqr costs "
                             "a fraction of its equilibrium solve per update)")
    parser.add_argument("--profile", type=Path, help="py-spy the N = 10 run's nodes into DIR")
    parser.add_argument("--only-ten", action="store_true", help="stop after the N = 10 run")
    args = parser.parse_args()
    if args.profile:
        args.profile.mkdir(parents=True, exist_ok=True)
    global TELEMETRY_EVERY, LAW
    TELEMETRY_EVERY, LAW = args.telemetry_every, args.law
    ladder = [int(n) for n in args.ladder.split(",")]
    log_dir = Path(tempfile.mkdtemp(prefix="kite_ros-bench-fleet-"))
    session = harness.configure(log_dir)
    print(f"ROS_DOMAIN_ID={session.domain_id} (loopback only), logs in {log_dir}; "
          f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores; fleet "
          f"telemetry every {TELEMETRY_EVERY} periods, law {LAW}")
    try:
        print("1. baseline, lockstep 50 Hz:")
        single, single_cpu = fly(log_dir, session, 0, args.window_s)
        print("2. lockstep speed at N = 10:")
        ten, ten_cpu = fly(log_dir, session, 10, args.window_s, profile=args.profile)
        print(f"   N = 10: {ten:.2f}x real time, {ten / single:.2f} of the single kite's speed; "
              f"{10 * ten / single:.2f}x its kite-seconds per wall second (same run); the "
              f"busiest process's CPU per kite-period {ten_cpu:.2f} ms against {single_cpu:.2f} ms"
              f" (a core at 50 Hz would carry {1e3 / 50 / ten_cpu:.0f} kites at that cost)")
        if args.profile:
            for path in sorted(args.profile.glob("*.txt")):
                print(f"   py-spy, fleet {path.stem} (N = 10, lockstep):")
                print("\n".join(top_frames(path, 14)))
        if args.only_ten:
            return
        print("3. the largest N in real time at 50 Hz:")
        holds, fails = 0, None
        for n in ladder:
            if fly(log_dir, session, n, args.window_s)[0] < 1.0:
                fails = n
                break
            holds = n
        if fails is not None and holds and fails - holds > 1:
            middle = (holds + fails) // 2
            if fly(log_dir, session, middle, args.window_s)[0] >= 1.0:
                holds = middle
            else:
                fails = middle
        if holds:
            paced, _ = fly(log_dir, session, holds, args.window_s, rtf=1.0)
            verdict = "holds" if paced >= REAL_TIME else "does NOT hold"
            print(f"   largest N as fast as lockstep goes ≥ 1x: {holds}"
                  + (f" (N = {fails} did not)" if fails else " (the whole ladder)")
                  + f"; paced at real time it {verdict} ({paced:.3f}x); the single kite "
                  f"goes {single:.2f}x")
        else:
            print(f"   not even N = {ladder[0]} holds real time here")
    finally:
        session.close()
        print(f"load average {os.getloadavg()[0]:.2f} at the end")


if __name__ == "__main__":
    main()
