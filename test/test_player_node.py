"""The player node over real DDS: timing, types, QoS, remapping, /clock; record → play → record;
play into a recorder started with it, by default, keeps every message."""

from __future__ import annotations

import sys
import time
from pathlib import Path

from geometry_msgs.msg import PoseStamped
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.serialization import serialize_message
from rosgraph_msgs.msg import Clock
from std_msgs.msg import Float64, String

sys.path.insert(0, str(Path(__file__).resolve().parent))

from test_recorder_node import assert_same, publish_suite, read_bag

from kite_ros.bag_ros import decode_messages
from kite_ros.recording import BagReader, BagWriter, QosProfile, QosProfiles

T0 = 1_700_000_000_000_000_000
PERIOD_NS = 20_000_000  # 50 Hz
N = 50
BEST_EFFORT = QosProfiles((QosProfile(history="unknown", depth=0, reliability="best_effort"),))


def _bag(path):
    """A 1 s bag: /kite/pose and /wind/speed at 50 Hz; the /wind/speed publisher was best effort."""
    with BagWriter(path) as bag:
        bag.add_topic("/kite/pose", "geometry_msgs/msg/PoseStamped")
        bag.add_topic("/wind/speed", "std_msgs/msg/Float64", BEST_EFFORT)
        for i in range(N):
            pose = PoseStamped()
            pose.header.frame_id = "world"
            pose.pose.position.x = float(i)
            bag.write("/kite/pose", serialize_message(pose), T0 + i * PERIOD_NS, T0 + i * PERIOD_NS)
            bag.write("/wind/speed", serialize_message(Float64(data=7.0 + i)),
                      T0 + i * PERIOD_NS + 1000)
    return path


def test_plays_with_timing_remap_and_clock(launch, probe, tmp_path):
    bag = _bag(tmp_path / "in")
    poses = probe.subscribe("/replay/pose", PoseStamped)
    winds = probe.subscribe("/wind/speed", Float64,
                            QoSProfile(depth=100, reliability=ReliabilityPolicy.BEST_EFFORT))
    clock = probe.subscribe("/clock", Clock,
                            QoSProfile(depth=100, reliability=ReliabilityPolicy.BEST_EFFORT))
    node = launch("player", params={"bag": str(bag), "clock": True, "clock_rate_hz": 50.0,
                                    "wait_for_subscribers": 1, "delay_s": 0.3},
                  remap={"/kite/pose": "/replay/pose"})
    assert probe.wait_for_publishers("/replay/pose", 1, timeout=15)
    assert probe.wait_for_publishers("/wind/speed", 1, timeout=15)
    assert probe.spin_until(lambda: node.returncode is not None, timeout=20), node.output()
    assert node.returncode == 0, node.output()
    probe.spin_for(0.3)
    assert [m.pose.position.x for m in poses.messages] == [float(i) for i in range(N)]
    assert [m.data for m in winds.messages] == [7.0 + i for i in range(N)]
    span = poses.times[-1] - poses.times[0]
    assert 0.8 < span < 1.5, span  # 49 periods of 20 ms at rate 1
    gaps = [b - a for a, b in zip(poses.times, poses.times[1:], strict=False)]
    assert sorted(gaps)[len(gaps) // 2] > 0.01  # paced, not a burst
    stamps = [m.clock.sec * 10**9 + m.clock.nanosec for m in clock.messages]
    assert len(stamps) >= N
    assert stamps == sorted(stamps)
    assert T0 <= stamps[0] and stamps[-1] <= T0 + N * PERIOD_NS


def test_rate_offset_and_selection(launch, probe, tmp_path):
    bag = _bag(tmp_path / "in")
    poses = probe.subscribe("/kite/pose", PoseStamped)
    node = launch("player", params={"bag": str(bag), "rate": 4.0, "start_offset": 0.5,
                                    "topics": "['/kite/pose']", "wait_for_subscribers": 1})
    assert probe.wait_for_publishers("/kite/pose", 1, timeout=15)
    assert probe.spin_until(lambda: node.returncode is not None, timeout=20), node.output()
    assert node.returncode == 0
    probe.spin_for(0.2)
    assert [m.pose.position.x for m in poses.messages] == [float(i) for i in range(25, N)]
    span = poses.times[-1] - poses.times[0]
    # 24 periods of 20 ms at rate 4: 0.12 s (a player pacing by √rate would take 0.24 s)
    assert 0.10 < span < 0.20, span
    assert probe.node.count_publishers("/wind/speed") == 0


def test_slow_playback_offers_the_recorded_qos_while_it_plays(launch, probe, tmp_path):
    bag = _bag(tmp_path / "in")
    poses = probe.subscribe("/kite/pose", PoseStamped)
    winds = probe.subscribe("/wind/speed", Float64,
                            QoSProfile(depth=100, reliability=ReliabilityPolicy.BEST_EFFORT))
    node = launch("player", params={"bag": str(bag), "rate": 0.5})
    assert probe.wait_for_publishers("/wind/speed", 1, timeout=15)
    assert probe.spin_until(lambda: len(poses) >= 5, timeout=15)
    # Still playing (about 2 s in all): the publisher the graph shows is the player's own.
    assert node.returncode is None
    offered = probe.node.get_publishers_info_by_topic("/wind/speed")
    assert len(offered) == 1
    assert offered[0].qos_profile.reliability == ReliabilityPolicy.BEST_EFFORT
    assert probe.node.get_publishers_info_by_topic("/kite/pose")[0].qos_profile.reliability \
        == ReliabilityPolicy.RELIABLE
    assert probe.spin_until(lambda: node.returncode is not None, timeout=20), node.output()
    assert node.returncode == 0, node.output()
    probe.spin_for(0.3)
    assert [m.pose.position.x for m in poses.messages] == [float(i) for i in range(N)]
    assert len(winds) > 0
    span = poses.times[-1] - poses.times[0]
    # 49 periods of 20 ms at rate 0.5: 1.96 s (√rate pacing would take 1.39 s)
    assert 1.8 < span < 2.2, span


def test_play_into_a_recorder_started_with_it_keeps_every_message(launch, tmp_path):
    """Both on their defaults, the recorder started once the player waits: the player waits
    for the recorder's subscriptions (which appear only once the recorder has seen the player's
    publishers), so nothing of the bag's start is lost, on a reliable, a best-effort and a
    latched topic. (Started in the other order, a loaded machine can let the recorder subscribe
    before the player first looks, and the player then has nothing to wait for: seen once at
    load 5-6, every message kept but no wait to test.)"""
    source, copy = tmp_path / "source", tmp_path / "copy"
    n = 300  # per topic, 5 ms apart: 600 messages/s over 1.5 s
    latched = QosProfiles((QosProfile(durability="transient_local"),))
    with BagWriter(source) as bag:
        bag.add_topic("/kite/pose", "geometry_msgs/msg/PoseStamped")
        bag.add_topic("/wind/speed", "std_msgs/msg/Float64", BEST_EFFORT)
        bag.add_topic("/kite/status", "std_msgs/msg/String", latched)
        for i in range(n):
            pose = PoseStamped()
            pose.pose.position.x = float(i)
            t = T0 + i * 5_000_000
            bag.write("/kite/pose", serialize_message(pose), t)
            bag.write("/wind/speed", serialize_message(Float64(data=float(i))), t + 1000)
            if i % 3 == 0:
                bag.write("/kite/status", serialize_message(String(data=f"status {i}")), t + 2000)
    player = launch("player", params={"bag": str(source)})
    player.wait_for_output(r"waiting for 1 subscriber on each of 3 topics \(at most 10 s\)",
                           timeout=60.0)
    recorder = launch("recorder", params={"output": str(copy)})
    assert player.wait(60) == 0, player.output()
    assert "subscribers matched after" in player.output(), player.output()
    assert "playing anyway" not in player.output()
    time.sleep(0.5)  # the recorder drains what it has taken
    assert recorder.stop() == 0, recorder.output()
    with BagReader(source) as a, BagReader(copy) as b:
        assert {t.name: t.message_count for t in b.topics} == \
            {t.name: t.message_count for t in a.topics} == \
            {"/kite/pose": n, "/wind/speed": n, "/kite/status": n // 3}
        # Decoded, not byte for byte: the wire pads a serialized String to 4 bytes.
        played, recorded = (decode_messages(r, r.topic_names) for r in (a, b))
    for topic, messages in played.items():
        assert [m for _, m in recorded[topic]] == [m for _, m in messages], topic


def test_without_subscribers_it_plays_after_the_timeout_with_a_warning(launch, tmp_path):
    bag = _bag(tmp_path / "in")
    node = launch("player", params={"bag": str(bag), "wait_timeout_s": 0.5,
                                    "topics": "['/kite/pose']"})
    assert node.wait(20) == 0, node.output()
    assert "after 0.5 s still short of subscribers: /kite/pose (0 of 1); playing anyway" \
        in node.output()
    assert f"done: published {N} messages" in node.output()


def test_bad_bag_or_topic_is_one_clear_error(launch, tmp_path):
    missing = launch("player", params={"bag": str(tmp_path / "nowhere")})
    bag = _bag(tmp_path / "in")
    unknown = launch("player", params={"bag": str(bag), "topics": "['/nope']"})
    for node, text in ((missing, "no such bag"), (unknown, "no topic /nope")):
        assert node.wait(20) == 2, node.output()
        assert text in node.output() and "Traceback" not in node.output()


def test_record_play_record_gives_the_same_messages(launch, probe, tmp_path):
    first, second = tmp_path / "first", tmp_path / "second"
    recorder = launch("recorder", params={"output": str(first), "discovery_period_s": 0.1})
    recorder.wait_for_output("recording to", timeout=15)
    sent = publish_suite(probe, n=30)
    assert recorder.stop() == 0, recorder.output()
    probe.close()  # its publishers must not be recorded a second time

    recorder = launch("recorder", params={"output": str(second), "discovery_period_s": 0.1})
    recorder.wait_for_output("recording to", timeout=15)
    player = launch("player", params={"bag": str(first), "wait_for_subscribers": 1})
    deadline = time.monotonic() + 30
    while player.returncode is None and time.monotonic() < deadline:
        time.sleep(0.05)
    assert player.returncode == 0, player.output()
    time.sleep(0.5)
    assert recorder.stop() == 0, recorder.output()

    decoded_first, types_first, _ = read_bag(first)
    decoded_second, types_second, qos_second = read_bag(second)
    assert types_second == types_first
    assert_same(sent, decoded_first)
    assert_same(sent, decoded_second)
    assert [p["reliability"] for p in qos_second["/wind/speed"]] == ["best_effort"]
    assert [p["durability"] for p in qos_second["/kite/status"]] == ["transient_local"]
    with BagReader(first) as a, BagReader(second) as b:
        for topic in sent:  # byte for byte; across topics the receive order may differ
            assert [m.data for m in a.messages([topic])] == [m.data for m in b.messages([topic])]
        assert abs(b.duration_ns - a.duration_ns) < 0.5 * a.duration_ns + 50_000_000
