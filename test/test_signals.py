"""A burst of Ctrl-C: the first SIGINT stops a node cleanly, the rest are logged and ignored.

The recorder gets its burst while it holds a large open chunk (``flush_period_s`` 0, a chunk size
above what is sent), so that the later signals land while it compresses, writes and syncs it;
the machine is kept busy by bounded busy-loop children, as the soak that found the defect did.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator

import pytest
from harness import deep_qos
from rclpy.duration import Duration
from rosbags.rosbag2 import Reader as RosbagsReader
from std_msgs.msg import String

from kite_ros.nodes import signals

pytestmark = pytest.mark.ros

BURST = 5
GAP_S = 0.010
PAYLOAD = 64 * 1024
MESSAGES = 300  # ~20 MB in the open chunk
LOAD_S = 60.0


def burst(process, sig=signal.SIGINT, n=BURST, gap_s=GAP_S):
    for _ in range(n):
        process.send(sig)
        time.sleep(gap_s)


@pytest.fixture
def cpu_load() -> Iterator[None]:
    """One busy loop per core, each ending by itself after LOAD_S; killed by pid afterwards."""
    code = f"import time\nend = time.monotonic() + {LOAD_S}\nwhile time.monotonic() < end: pass"
    children = [subprocess.Popen([sys.executable, "-c", code], start_new_session=True)
                for _ in range(os.cpu_count() or 2)]
    try:
        yield
    finally:
        for child in children:
            child.kill()
            child.wait()


def _payload(i: int) -> str:
    # Not compressible to nothing: zstd has work to do on the chunk at close.
    return "".join(chr(33 + (i * 7919 + j * 104729) % 94) for j in range(PAYLOAD))


@pytest.mark.parametrize("loaded", [False, True], ids=["idle", "cpu-load"])
def test_recorder_finishes_its_bag_through_a_burst_of_sigint(launch, probe, tmp_path, request,
                                                             loaded):
    if loaded:
        request.getfixturevalue("cpu_load")
    bag = tmp_path / "burst"
    node = launch("recorder", params={"output": str(bag), "flush_period_s": 0.0,
                                      "chunk_size": 256 * 1024 * 1024, "compression": "zstd"})
    node.wait_for_output("recording to", timeout=30)
    publisher = probe.publisher("/big", String, deep_qos(MESSAGES))
    assert probe.wait_for_subscribers("/big", 1, timeout=30)
    texts = [_payload(i) for i in range(8)]
    for i in range(MESSAGES):
        publisher.publish(String(data=f"{i}:{texts[i % len(texts)]}"))
        if i % 10 == 9:
            probe.spin_for(0.01)
    assert publisher.wait_for_all_acked(Duration(seconds=30))
    probe.spin_for(1.0)  # the recorder drains its queue into the open chunk
    assert not list(bag.glob("*.mcap")) or (bag / "burst_0.mcap").stat().st_size < 1024 * 1024

    burst(node)
    code = node.wait(60)
    output = node.output()
    assert code == 0, output
    assert "Traceback" not in output, output
    assert "bag finalised" in output, output
    assert (bag / "metadata.yaml").is_file()
    with RosbagsReader(bag) as reader:
        received = [raw for _, _, raw in reader.messages()]
        assert reader.message_count == MESSAGES
    assert len(received) == MESSAGES


@pytest.mark.parametrize("name", ["wind", "simulator", "controller"])
def test_other_nodes_exit_0_on_a_burst_of_sigint_and_sigterm(launch, probe, name):
    node = launch(name)
    assert probe.spin_until(lambda: name in probe.node.get_node_names(), timeout=30), \
        node.output()
    burst(node, signal.SIGINT, n=3)
    burst(node, signal.SIGTERM, n=2)
    assert node.wait(30) == 0, node.output()
    assert "Traceback" not in node.output()


def test_stop_request_keeps_the_first_failure_code():
    stop = signals.StopRequest()
    assert not stop.requested
    stop.request(1)
    stop.request(0)
    stop.request(2)
    assert stop.requested and stop.exit_code == 1
    stop._on_signal(signal.SIGINT, None)  # logged, and nothing else changes
    assert stop.exit_code == 1
    fresh = signals.StopRequest()
    fresh._on_signal(signal.SIGTERM, None)
    assert fresh.requested and fresh.exit_code == 0
    fresh.request(1)  # a failure while stopping on a signal
    assert fresh.exit_code == 1


# A teardown that never ends: the middleware's participant teardown once spun for 12 min
# (ros_env.TEARDOWN_LIMIT_S). Here rclpy's own Node.destroy_node is made to hang, in the node's
# process only, and the limit is cut to 1 s.
HANGING_TEARDOWN = """
import sys, time
import rclpy.node
from kite_ros import ros_env
ros_env.TEARDOWN_LIMIT_S = 1.0
rclpy.node.Node.destroy_node = lambda self: time.sleep(60)
from kite_ros.nodes import recorder
raise SystemExit(recorder.main(["kite-recorder", *sys.argv[1:]]))
"""


def test_a_hung_teardown_ends_the_process_after_the_bag_is_finalised(launch, probe, tmp_path):
    bag = tmp_path / "hung"
    node = launch("recorder", params={"output": str(bag)},
                  executable=[sys.executable, "-c", HANGING_TEARDOWN])
    node.wait_for_output("recording to", timeout=30)
    publisher = probe.publisher("/hung", String, deep_qos(10))
    assert probe.wait_for_subscribers("/hung", 1, timeout=30)
    for i in range(10):
        publisher.publish(String(data=str(i)))
    assert publisher.wait_for_all_acked(Duration(seconds=30))
    probe.spin_for(0.5)
    started = time.monotonic()
    node.send(signal.SIGINT)
    code = node.wait(30)
    output = node.output()
    # The watchdog's end: status 1, every thread's stack, long before the 60 s "teardown".
    assert code == 1 and time.monotonic() - started < 30, output
    assert "Timeout (0:00:01)!" in output and "destroy_node" in output, output
    # And the bag was finalised before the teardown began.
    assert "bag finalised" in output, output
    with RosbagsReader(bag) as reader:
        assert [raw for _, _, raw in reader.messages()] and reader.message_count == 10
