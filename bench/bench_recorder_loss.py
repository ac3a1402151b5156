"""Recorder and player over DDS on loopback (not a test): loss, throughput, CPU, timing.

    .venv/bin/python bench/bench_recorder_loss.py [--seconds 3] [--sizes 16,1024,65536]
        [--factors 1,2,5,10,20,40] [--configs drain,single] [--parts 1,2,3]

1. Loss and throughput: an in-process publisher (the suite's QoS: reliable, volatile,
   keep-last 10) sends ``std_msgs/UInt8MultiArray`` messages of each size (serialised once,
   published as CDR bytes, so the Python publisher is not the limit) to a ``kite-recorder``
   process for ``--seconds`` at each rate of a ladder of multiples of the suite's normal rate
   (:data:`SUITE_RATE`, every topic of the real-time suite together; the target is no loss at
   10x); the bag's count against the number sent gives the loss. "sent" is the rate the
   publisher reached: when it falls short of the target, the publisher is the limit. Each step
   runs per recorder configuration (:data:`CONFIGS`) in the same run: ``drain`` (the default,
   a wake-up takes every queued message) and ``single`` (``take_batch:=1``, one message per
   executor iteration, as rclpy's executor does and the recorder did before). Bounded: at most
   ``--seconds`` per step plus the drain (<= 5 s for the acks, 0.5 s).
2. Recorder CPU at the suite's normal rate: the real nodes (wind, controller, simulator on the
   wall clock, their defaults) with the recorder taking every topic, for ``--seconds`` x 3.
3. Player timing: a bag of 100 Hz messages written with known log times is played by
   ``kite-player``; the receive times (probe, ``time.monotonic``) against the log times, the
   first message as origin, give the timing error (median, p99 of its absolute value).

Every node is its own process in a private ROS domain (the test harness), loopback only.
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

from kite_ros.bringup import cpu_seconds

SUITE_RATE = 50 * 9 + 10 + 2 * 20 + 3 * 20
"""Messages/s of the real-time suite: the simulator's nine 50 Hz topics and /markers at 10 Hz,
the wind's two and the controller's three topics at 20 Hz (/clock only in sim mode)."""

RATE_FACTORS = (1, 2, 5, 10, 20, 40)

CONFIGS: dict[str, dict[str, object]] = {"drain": {}, "single": {"take_batch": 1}}
"""Recorder parameters per configuration compared in part 1."""


def bag_count(bag: Path, topic: str) -> int:
    from kite_ros.recording import BagReader

    with BagReader(bag) as reader:
        return reader.topic(topic).message_count


def loss_step(launch, probe, tmp: Path, size: int, rate: float, seconds: float,
              config: str = "drain") -> str:
    from rclpy.serialization import serialize_message
    from std_msgs.msg import UInt8MultiArray

    from kite_ros.nodes.common import topic_qos

    bag = tmp / f"loss_{config}_{size}_{int(rate)}"
    topic = f"/bench_{config}_{size}_{int(rate)}"
    publisher = probe.publisher(topic, UInt8MultiArray, topic_qos())
    recorder = launch("recorder", params={"output": str(bag), "topics": [topic],
                                          "discovery_period_s": 0.05, **CONFIGS[config]})
    cpu0 = None
    deadline = time.monotonic() + 30
    while publisher.get_subscription_count() < 1:
        assert time.monotonic() < deadline, recorder.output()
        probe.spin_for(0.02)
    message = serialize_message(UInt8MultiArray(data=bytes(size)))
    count = round(rate * seconds)
    cpu0 = cpu_seconds(recorder.pid)
    start = time.monotonic()
    for i in range(count):
        due = start + i / rate
        while (now := time.monotonic()) < due:
            time.sleep(min(due - now, 0.001))
        publisher.publish(message)
    sent_s = time.monotonic() - start
    from rclpy.duration import Duration

    publisher.wait_for_all_acked(Duration(seconds=5))
    probe.spin_for(0.5)
    cpu = (cpu_seconds(recorder.pid) - cpu0) / (time.monotonic() - start)
    code = recorder.stop()
    assert code == 0, f"exit {code} after {recorder.signals_sent}:\n{recorder.output()}"
    got = bag_count(bag, topic)
    achieved = count / sent_s
    return (f"  {config:6s} {size:6d} B  target {rate:7.0f}/s  sent {achieved:7.0f}/s  "
            f"recorded {got:6d} of "
            f"{count:6d} ({100 * (count - got) / count:5.2f} % lost)  "
            f"{achieved * size / 1e6:7.2f} MB/s  recorder CPU {100 * cpu:5.1f} %")


def suite_cpu(launch, probe, tmp: Path, seconds: float) -> str:
    from geometry_msgs.msg import PoseStamped

    pose = probe.subscribe("/pose", PoseStamped)
    launch("wind")
    launch("controller")
    launch("simulator")
    assert probe.wait_for_publishers("/pose", 1, timeout=30)
    recorder = launch("recorder", params={"output": str(tmp / "suite")})
    recorder.wait_for_output(r"recording /wind/true", timeout=30)
    probe.spin_for(1.0)
    cpu0, wall0 = cpu_seconds(recorder.pid), time.monotonic()
    pose.clear()
    probe.spin_for(seconds)
    cpu = (cpu_seconds(recorder.pid) - cpu0) / (time.monotonic() - wall0)
    assert recorder.stop() == 0, recorder.output()
    from kite_ros.recording import BagReader

    with BagReader(tmp / "suite") as reader:
        rate = reader.message_count / (reader.duration_ns / 1e9)
    return (f"  recorder CPU {100 * cpu:.1f} % of a core at {rate:.0f} messages/s "
            f"(every topic of the real-time suite)")


def player_timing(launch, probe, tmp: Path, seconds: float) -> str:
    from rclpy.serialization import serialize_message
    from std_msgs.msg import Float64

    from kite_ros.nodes.common import topic_qos
    from kite_ros.recording import BagWriter

    bag = tmp / "timing"
    count = round(100 * seconds)
    with BagWriter(bag) as writer:
        writer.add_topic("/timed", "std_msgs/msg/Float64")
        for i in range(count):
            t_ns = 1_000_000_000 + i * 10_000_000
            writer.write("/timed", serialize_message(Float64(data=float(i))), t_ns, t_ns)
    inbox = probe.subscribe("/timed", Float64, topic_qos())
    player = launch("player", params={"bag": str(bag), "wait_for_subscribers": 1})
    assert probe.wait_for_publishers("/timed", 1, timeout=30)
    if not probe.spin_until(lambda: len(inbox) >= count, timeout=seconds + 60):
        return f"  received {len(inbox)} of {count} messages in {seconds + 60:g} s:\n" \
            + player.output()
    index = np.array([m.data for m in inbox.messages])
    received = np.array(inbox.times)
    expected = (index - index[0]) * 0.01
    late = (received - received[0]) - expected
    error = np.abs(late)
    # Every message but the first waits on the player's thread: the lag they share (the
    # first has none by construction) and the spread about it are reported apart.
    jitter = np.abs(late[1:] - np.median(late[1:]))
    player.stop()
    return (f"  {count} messages at 100 Hz: |timing error| median {1e3 * np.median(error):.3f} "
            f"ms, p99 {1e3 * np.percentile(error, 99):.3f} ms, max {1e3 * error.max():.3f} ms; "
            f"spread about the common lag of the 2nd message on: p99 "
            f"{1e3 * np.percentile(jitter, 99):.3f} ms")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=3.0)
    parser.add_argument("--sizes", default="16,1024,65536")
    parser.add_argument("--factors", default=",".join(map(str, RATE_FACTORS)),
                        help="multiples of the suite rate for part 1")
    parser.add_argument("--configs", default=",".join(CONFIGS),
                        help=f"recorder configurations for part 1: {', '.join(CONFIGS)}")
    parser.add_argument("--parts", default="1,2,3", help="which parts to run")
    args = parser.parse_args()
    sizes = [int(s) for s in args.sizes.split(",")]
    factors = [float(f) for f in args.factors.split(",")]
    configs = args.configs.split(",")
    parts = {int(p) for p in args.parts.split(",")}
    for config in configs:
        if config not in CONFIGS:
            parser.error(f"unknown configuration {config!r}")
    with tempfile.TemporaryDirectory(prefix="kite_bench_") as directory:
        tmp = Path(directory)
        session = harness.configure(tmp / "log")
        print(f"ROS_DOMAIN_ID={session.domain_id} (loopback only); suite rate {SUITE_RATE}/s")
        for title, run in (
                ("1. recorder loss and throughput", lambda launch, probe: [
                    print(loss_step(launch, probe, tmp, size, SUITE_RATE * factor,
                                    args.seconds, config), flush=True)
                    for size in sizes for factor in factors for config in configs]),
                ("2. recorder CPU at the suite's rate", lambda launch, probe: print(
                    suite_cpu(launch, probe, tmp, 3 * args.seconds), flush=True)),
                ("3. player timing", lambda launch, probe: print(
                    player_timing(launch, probe, tmp, args.seconds), flush=True))):
            if int(title[0]) not in parts:
                continue
            print(title, flush=True)
            launcher = harness.Launcher(tmp, session)
            probe = harness.Probe()
            try:
                run(launcher, probe)
            finally:
                launcher.stop_all()
                probe.close()


if __name__ == "__main__":
    main()
