"""Recorder memory over a soak (not a test): a split bag against one file, in the same run.

    .venv/bin/python bench/bench_recorder_memory.py [--minutes 30] [--split-s 60]
        [--rate 560] [--tracemalloc] [--variant-env KEY=VALUE ...]

Two ``kite-recorder`` processes record the same traffic at once: one writes one file, the other
splits every ``--split-s`` of log time (``max_bag_duration``); a third process subscribes as the
recorder does and writes nothing (the middleware's share of any growth, the baseline). An
in-process publisher sends ``--rate`` messages/s (default the suite's, :data:`SUITE_RATE`) over
:data:`TOPICS` topics (256-byte payloads published as CDR bytes) for ``--minutes``. Each
process's resident set (``VmRSS``) is sampled every 10 s; a least-squares line through the
samples of the second half of the run gives the growth, kB/min ± its standard error (which
understates the uncertainty: RSS moves in steps, so the residuals are correlated).

One file must keep a Chunk Index record per chunk (one chunk per ``flush_period_s``) until it is
closed: the script reads them back from the one-file bag and prints the bytes per chunk and per
minute that the format requires, against which that file's growth is judged. A split bag drops
them at each split, so its growth should be the baseline's. Target: split growth within the
noise of the baseline's; one file's growth no more than the index it must keep, plus the
baseline's.

``--tracemalloc`` runs both recorders under :mod:`tracemalloc` (a wrapper: the recorder itself
has no hook) and prints, per recorder, the allocations that grew most between the middle and
the end of the run: the Python share of the growth. It costs CPU and memory of its own, so its
RSS slopes are not the soak's. ``--variant-env`` adds a fourth recorder, split, with more
environment (glibc's ``MALLOC_MMAP_THRESHOLD_``, say): the share of the C heap's behaviour. Run it
under ``nice``.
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
TRACED_RECORDER = """
import os
import sys
import threading
import time
import tracemalloc

tracemalloc.start(1)


def report():
    time.sleep(float(os.environ["SOAK_TRACE_FROM_S"]))
    ignore = [tracemalloc.Filter(False, tracemalloc.__file__)]
    first = tracemalloc.take_snapshot().filter_traces(ignore)
    begun = time.monotonic()
    while True:
        time.sleep(30.0)
        snapshot = tracemalloc.take_snapshot().filter_traces(ignore)
        top = snapshot.compare_to(first, "lineno")
        minutes = (time.monotonic() - begun) / 60.0
        lines = [f"Python allocations, growth over the last {minutes:.1f} min: "
                 f"{sum(s.size_diff for s in top) / 1024:+.1f} kB"]
        lines += [f"    {s}" for s in top[:12]]
        path = os.environ["SOAK_TRACE_FILE"]
        with open(path + ".new", "w") as file:
            file.write("\\n".join(lines) + "\\n")
        os.replace(path + ".new", path)


threading.Thread(target=report, daemon=True).start()
from kite_ros.nodes.recorder import main

sys.exit(main())
"""
"""A recorder with tracemalloc on, reporting every 30 s from SOAK_TRACE_FROM_S on."""


def rss_kb(pid: int) -> int:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
    raise RuntimeError(f"no VmRSS for pid {pid}")


def slope_kb_per_min(samples: list[tuple[float, int]], fit_from_s: float) -> tuple[float, float]:
    """Least-squares growth of the samples from ``fit_from_s`` on: (kB/min, standard error)."""
    points = np.array([(t, kb) for t, kb in samples if t >= fit_from_s], dtype=float)
    if len(points) < 4:
        raise SystemExit("too few samples in the second half: run longer")
    (slope, _), cov = np.polyfit(points[:, 0] / 60.0, points[:, 1], 1, cov=True)
    return float(slope), float(np.sqrt(cov[0, 0]))


def chunk_index_bytes(bag: Path) -> tuple[int, int]:
    """(chunks, bytes of their Chunk Index records) of a one-file bag: what its writer kept."""
    from mcap.data_stream import RecordBuilder
    from mcap.reader import make_reader

    total = chunks = 0
    for file in bag.glob("*.mcap"):
        with open(file, "rb") as stream:
            summary = make_reader(stream).get_summary()
        assert summary is not None
        for index in summary.chunk_indexes:
            builder = RecordBuilder()
            index.write(builder)
            total += len(builder.end())
            chunks += 1
    return chunks, total


def soak(launch, probe, tmp: Path, minutes: float, split_s: float, rate: float,
         traced: bool, variant_env: dict[str, str]) -> str:
    from rclpy.serialization import serialize_message
    from std_msgs.msg import UInt8MultiArray

    from kite_ros.nodes.common import topic_qos

    names = [f"/soak_{i}" for i in range(TOPICS)]
    publishers = [probe.publisher(name, UInt8MultiArray, topic_qos()) for name in names]
    split_name = f"split every {split_s:g} s"

    def recorder(name: str, params: dict, env: dict[str, str] | None = None) -> object:
        if not traced:
            return launch("recorder", params=params, env=env)
        return launch("recorder", params=params, executable=[sys.executable, "-c", TRACED_RECORDER],
                      env={**(env or {}), "SOAK_TRACE_FROM_S": str(minutes * 30),
                           "SOAK_TRACE_FILE": str(tmp / f"trace-{name.split()[0]}.txt")})

    recorders = {
        "no bag (subscriber)": launch("subscriber", executable=[sys.executable, "-c", SUBSCRIBER],
                                      env={"SOAK_TOPICS": ",".join(names)}),
        "one file": recorder("one file", {"output": str(tmp / "one"), "topics": names}),
        split_name: recorder(split_name, {"output": str(tmp / "split"), "topics": names,
                                          "max_bag_duration": split_s}),
    }
    variant = "split, " + " ".join(f"{k}={v}" for k, v in variant_env.items())
    if variant_env:
        recorders[variant] = recorder("variant", {"output": str(tmp / "variant"),
                                                  "topics": names, "max_bag_duration": split_s},
                                      variant_env)
    for publisher in publishers:
        deadline = time.monotonic() + 180  # a loaded machine, tracemalloc: slow starts
        while publisher.get_subscription_count() < len(recorders):
            assert time.monotonic() < deadline, {n: r.output() for n, r in recorders.items()}
            probe.spin_for(0.05)
    payload = serialize_message(UInt8MultiArray(data=bytes(range(256))))
    samples: dict[str, list[tuple[float, int]]] = {name: [] for name in recorders}
    start = time.monotonic()
    next_sample = start
    sent = 0
    period = TOPICS / rate
    while (now := time.monotonic()) - start < minutes * 60:
        for publisher in publishers:
            publisher.publish(payload)
        sent += TOPICS
        if now >= next_sample:
            for name, process in recorders.items():
                samples[name].append((now - start, rss_kb(process.pid)))
            next_sample += SAMPLE_S
        probe.spin_for(max(0.0, start + sent / rate - time.monotonic() - period / 2))
    probe.spin_for(2.0)
    traces = {path.name: path.read_text() for path in sorted(tmp.glob("trace-*.txt"))}
    codes = {name: process.stop(30) for name, process in recorders.items()}
    fit_from_s = minutes * 30
    lines = [f"{sent} messages over {minutes:g} min ({sent / (minutes * 60):.0f}/s), "
             f"{len(samples[next(iter(samples))])} samples, fit over the second half"
             + (" (under tracemalloc)" if traced else "")]
    slopes = {}
    for name, series in samples.items():
        slopes[name], error = slope_kb_per_min(series, fit_from_s)
        lines.append(f"  {name:<20} RSS {series[0][1]} kB at start, {series[-1][1]} kB at end; "
                     f"growth {slopes[name]:+.1f} ± {error:.1f} kB/min")
    middleware, one_file, split = (slopes[name] for name in
                                   ("no bag (subscriber)", "one file", split_name))
    chunks, index_bytes = chunk_index_bytes(tmp / "one")
    lines.append(f"  one file's index, which the format requires: {chunks} chunks × "
                 f"{index_bytes / max(chunks, 1):.0f} B = {index_bytes / 1024:.0f} kB, "
                 f"{index_bytes / 1024 / minutes:.1f} kB/min")
    lines.append(f"  above the subscriber's: one file {one_file - middleware:+.1f}, split "
                 f"{split - middleware:+.1f} kB/min"
                 + (f", {variant} {slopes[variant] - middleware:+.1f}" if variant_env else ""))
    files = sorted((tmp / "split").glob("*.mcap"))
    lines.append(f"  split bag: {len(files)} files; exit codes {codes}")
    for name, text in traces.items():
        lines.append(f"  {name}: {text.rstrip()}")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--minutes", type=float, default=30.0)
    parser.add_argument("--split-s", type=float, default=60.0)
    parser.add_argument("--rate", type=float, default=SUITE_RATE, help="messages/s")
    parser.add_argument("--tracemalloc", action="store_true",
                        help="run the recorders under tracemalloc and print what grew")
    parser.add_argument("--variant-env", action="append", default=[], metavar="KEY=VALUE",
                        help="a fourth recorder, split, with this environment (glibc's "
                             "MALLOC_* tunables, say); repeatable")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="kite_bench_") as directory:
        tmp = Path(directory)
        session = harness.configure(tmp / "log")
        print(f"ROS_DOMAIN_ID={session.domain_id} (loopback only)", flush=True)
        launcher = harness.Launcher(tmp, session)
        probe = harness.Probe()
        try:
            variant_env = dict(item.split("=", 1) for item in args.variant_env)
            print(soak(launcher, probe, tmp, args.minutes, args.split_s, args.rate,
                       args.tracemalloc, variant_env), flush=True)
        finally:
            launcher.stop_all()
            probe.close()


if __name__ == "__main__":
    main()
