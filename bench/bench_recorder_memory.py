"""Recorder memory over a soak (not a test): a split bag against one file, in the same run.

    .venv/bin/python bench/bench_recorder_memory.py [--minutes 30] [--split-s 60]
        [--warmup-s 60]

Two ``kite-recorder`` processes record the same traffic at once: the baseline writes one file
(as before splitting existed), the other splits every ``--split-s`` of log time
(``max_bag_duration``); a third process subscribes as the recorder does and writes nothing (the
middleware's share of any growth). An in-process publisher sends the suite's normal rate
(:data:`SUITE_RATE` messages/s over :data:`TOPICS` topics, 256-byte payloads published as CDR
bytes) for ``--minutes``. Each recorder's resident set (``VmRSS``) is sampled every 10 s; after
``--warmup-s`` a least-squares line through the samples gives the growth, kB/min, of each, and
their ratio. One file keeps an index entry per chunk (one chunk per ``flush_period_s``) in
memory until it is closed; a split bag drops them at each split, so its growth should be ~0.
Target: split growth <= 10 % of the baseline's, and < 10 kB/min. Run it under ``nice``.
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

SUITE_RATE = 560
"""Messages/s of the real-time suite (see bench_recorder_loss.py)."""
TOPICS = 10
SAMPLE_S = 10.0
SUBSCRIBER = """
import os
import sys
import rclpy
import rclpy.executors
from rclpy.qos import QoSProfile
from std_msgs.msg import UInt8MultiArray
rclpy.init(args=sys.argv)
node = rclpy.create_node("soak_subscriber")
topics = os.environ["SOAK_TOPICS"].split(",")
for topic in topics:
    node.create_subscription(UInt8MultiArray, topic, lambda data: None, QoSProfile(depth=1000),
                             raw=True)
try:
    rclpy.spin(node)
except (KeyboardInterrupt, rclpy.executors.ExternalShutdownException):
    pass
"""
"""The middleware's share: the recorder's subscriptions (raw, keep-last 1000), and no bag."""


def rss_kb(pid: int) -> int:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
    raise RuntimeError(f"no VmRSS for pid {pid}")


def slope_kb_per_min(samples: list[tuple[float, int]], warmup_s: float) -> float:
    points = np.array([(t, kb) for t, kb in samples if t >= warmup_s], dtype=float)
    if len(points) < 3:
        raise SystemExit("too few samples after the warm-up: run longer")
    return float(np.polyfit(points[:, 0] / 60.0, points[:, 1], 1)[0])


def soak(launch, probe, tmp: Path, minutes: float, split_s: float, warmup_s: float) -> str:
    from rclpy.serialization import serialize_message
    from std_msgs.msg import UInt8MultiArray

    from kite_ros.nodes.common import topic_qos

    names = [f"/soak_{i}" for i in range(TOPICS)]
    publishers = [probe.publisher(name, UInt8MultiArray, topic_qos()) for name in names]
    recorders = {
        "no bag (subscriber)": launch("subscriber", executable=[sys.executable, "-c", SUBSCRIBER],
                                      env={"SOAK_TOPICS": ",".join(names)}),
        "one file": launch("recorder", params={"output": str(tmp / "one"), "topics": names}),
        f"split every {split_s:g} s": launch("recorder", params={
            "output": str(tmp / "split"), "topics": names, "max_bag_duration": split_s}),
    }
    for publisher in publishers:
        deadline = time.monotonic() + 30
        while publisher.get_subscription_count() < len(recorders):
            assert time.monotonic() < deadline, {n: r.output() for n, r in recorders.items()}
            probe.spin_for(0.05)
    payload = serialize_message(UInt8MultiArray(data=bytes(range(256))))
    samples: dict[str, list[tuple[float, int]]] = {name: [] for name in recorders}
    start = time.monotonic()
    next_sample = start
    sent = 0
    period = TOPICS / SUITE_RATE
    while (now := time.monotonic()) - start < minutes * 60:
        for publisher in publishers:
            publisher.publish(payload)
        sent += TOPICS
        if now >= next_sample:
            for name, recorder in recorders.items():
                samples[name].append((now - start, rss_kb(recorder.pid)))
            next_sample += SAMPLE_S
        probe.spin_for(max(0.0, start + sent / SUITE_RATE - time.monotonic() - period / 2))
    probe.spin_for(2.0)
    codes = {name: recorder.stop(30) for name, recorder in recorders.items()}
    lines = [f"{sent} messages over {minutes:g} min ({sent / (minutes * 60):.0f}/s), "
             f"{len(samples[next(iter(samples))])} samples, fit after {warmup_s:g} s"]
    slopes = {}
    for name, series in samples.items():
        slopes[name] = slope_kb_per_min(series, warmup_s)
        lines.append(f"  {name:<20} RSS {series[0][1]} kB at start, {series[-1][1]} kB at end; "
                     f"growth {slopes[name]:+.1f} kB/min")
    middleware, baseline, split = slopes.values()
    ratio = split / baseline if baseline else float("nan")
    lines.append(f"  split / one file growth: {ratio:.2f}; the recorder's own, above the "
                 f"subscriber's: one file {baseline - middleware:+.1f}, split "
                 f"{split - middleware:+.1f} kB/min")
    files = sorted((tmp / "split").glob("*.mcap"))
    lines.append(f"  split bag: {len(files)} files; exit codes {codes}")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--minutes", type=float, default=30.0)
    parser.add_argument("--split-s", type=float, default=60.0)
    parser.add_argument("--warmup-s", type=float, default=60.0)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="kite_bench_") as directory:
        tmp = Path(directory)
        session = harness.configure(tmp / "log")
        print(f"ROS_DOMAIN_ID={session.domain_id} (loopback only)", flush=True)
        launcher = harness.Launcher(tmp, session)
        probe = harness.Probe()
        try:
            print(soak(launcher, probe, tmp, args.minutes, args.split_s, args.warmup_s),
                  flush=True)
        finally:
            launcher.stop_all()
            probe.close()


if __name__ == "__main__":
    main()
