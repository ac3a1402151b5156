"""The in-process bus of kite-suite (kite_ros.nodes.in_process), with real rclpy nodes and DDS.

The nodes on the bus live in a context of their own in this process; the probe (another
context, another DDS participant) stands for the outside tools. A message must reach every
in-process subscriber once, in order, whether or not it also goes out on DDS; the recorder's
bytes must be DDS's, byte for byte (as a recorder process gets them: padded to 4 bytes).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from typing import Any

import pytest
import rclpy
from geometry_msgs.msg import Point, PoseStamped, Vector3Stamped
from rclpy.executors import SingleThreadedExecutor
from rclpy.experimental import EventsExecutor
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool, Empty, Float64, String
from visualization_msgs.msg import MarkerArray

from kite_ros.model import KiteParams
from kite_ros.nodes import in_process
from kite_ros.nodes.common import KiteNode, topic_qos
from kite_ros.nodes.flight_msgs import marker_array

pytestmark = pytest.mark.ros


class Suite:
    """Nodes on one bus in a context of their own, spun as ``run_nodes`` spins them."""

    def __init__(self) -> None:
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.bus = in_process.Bus()
        in_process.install(self.bus)
        self.executor = EventsExecutor(context=self.context)
        self.nodes: list[KiteNode] = []

    def node(self, name: str) -> KiteNode:
        node = KiteNode(name, context=self.context)
        self.nodes.append(node)
        self.executor.add_node(node)
        return node

    def spin_until(self, done: Callable[[], bool], timeout: float = 10.0) -> bool:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            self.bus.drain()
            if done():
                return True
            self.executor.spin_once(timeout_sec=0.01)
        return done()

    def spin_for(self, seconds: float) -> None:
        self.spin_until(lambda: False, seconds)

    def close(self) -> None:
        in_process.install(None)
        self.executor.shutdown(timeout_sec=1.0)
        for node in self.nodes:
            node.destroy_node()
        rclpy.try_shutdown(context=self.context)


@pytest.fixture
def suite(ros_session: Any) -> Iterator[Suite]:
    made = Suite()
    yield made
    made.close()


def values(received: list[Float64]) -> list[float]:
    return [m.data for m in received]


def test_messages_reach_the_in_process_subscriber_once_in_order_with_and_without_dds(
        suite: Suite, probe: Any) -> None:
    publisher = suite.node("talker").create_publisher(Float64, "/numbers", topic_qos())
    received: list[Float64] = []
    suite.node("listener").create_subscription(Float64, "/numbers", received.append,
                                               topic_qos())
    for k in range(5):
        publisher.publish(Float64(data=float(k)))
    assert received == []  # delivered by the spin loop, not inside publish
    assert suite.spin_until(lambda: len(received) == 5)
    inbox = probe.subscribe("/numbers", Float64)
    assert suite.spin_until(lambda: publisher.get_subscription_count() == 2)
    assert probe.wait_for_publishers("/numbers", 1)
    for k in range(5, 10):
        publisher.publish(Float64(data=float(k)))
    assert probe.spin_until(lambda: len(inbox) == 5, 10)
    suite.spin_for(0.5)  # the DDS copies of the in-process reader come in and are dropped
    assert values(received) == [float(k) for k in range(10)]
    assert values(inbox.messages) == [float(k) for k in range(5, 10)]


def test_a_message_refilled_before_its_delivery_arrives_as_it_was_published(
        suite: Suite) -> None:
    publisher = suite.node("talker").create_publisher(Float64, "/numbers", topic_qos())
    received: list[Float64] = []
    suite.node("listener").create_subscription(Float64, "/numbers", received.append,
                                               topic_qos())
    message = Float64(data=1.0)
    publisher.publish(message)
    message.data = 2.0
    publisher.publish(message)
    assert suite.spin_until(lambda: len(received) == 2)
    assert values(received) == [1.0, 2.0]


def test_an_outside_publisher_reaches_the_in_process_subscriber(suite: Suite,
                                                               probe: Any) -> None:
    received: list[Float64] = []
    suite.node("listener").create_subscription(Float64, "/numbers", received.append,
                                               topic_qos())
    outside = probe.publisher("/numbers", Float64)
    assert probe.wait_for_subscribers("/numbers", 1)
    assert suite.spin_until(lambda: suite.nodes[0].count_publishers("/numbers") == 1)
    outside.publish(Float64(data=7.0))
    assert suite.spin_until(lambda: len(received) == 1)
    suite.spin_for(0.3)
    assert values(received) == [7.0]


def test_a_latched_topic_reaches_a_late_subscriber_through_dds(suite: Suite,
                                                              probe: Any) -> None:
    publisher = suite.node("setter").create_publisher(Float64, "/setpoint",
                                                      topic_qos(latched=True))
    publisher.publish(Float64(data=3.0))
    suite.spin_for(0.2)
    received: list[Float64] = []
    suite.node("late").create_subscription(Float64, "/setpoint", received.append,
                                           topic_qos(latched=True))
    outside = probe.subscribe("/setpoint", Float64, topic_qos(latched=True))
    assert suite.spin_until(lambda: len(received) == 1)
    assert probe.spin_until(lambda: len(outside) == 1, 10)
    suite.spin_for(0.3)
    assert values(received) == [3.0] and values(outside.messages) == [3.0]


def test_a_tap_gets_the_bytes_dds_sends_and_the_tapped_reader_sees_them_as_the_bus_s(
        suite: Suite, probe: Any) -> None:
    """Each of the suite's message kinds, bytes for bytes; DDS's own copy is known by its gid."""
    params = KiteParams()
    joints = JointState(name=["line_angle", "pitch", "bridle_angle", "bridle_length",
                              "line_length"], position=[0.9, 0.1, 0.5, 1.2, 10.0],
                        velocity=[0.01, -0.02, 0.0, 0.0, 0.0])
    joints.header.frame_id = "world"
    wind = Vector3Stamped()
    wind.header.frame_id = "world"
    wind.vector.x = 7.0
    pose = PoseStamped()
    pose.header.frame_id = "world"
    pose.pose.position.z = 9.5
    drawn = marker_array(params)  # the line drawn, and text: blocks at other offsets
    drawn.markers[1].points = [Point(), Point(x=1.5, z=2.5), Point(x=3.0, z=40.0)]
    drawn.markers[0].text = "cerf-volant é"
    messages = [joints, JointState(name=["bridle_angle"], position=[0.4]), wind, pose,
                Float64(data=0.25), Bool(data=True), Clock(), String(data='{"t": 1.5}'),
                marker_array(params), MarkerArray(), drawn]
    talker, recorder = suite.node("talker"), suite.node("recorder")
    checked = 0
    for i, message in enumerate(messages):
        topic = f"/kind{i}"
        kind = type(message)
        publisher = talker.create_publisher(kind, topic, topic_qos())
        tapped: list[bytes] = []
        reader = recorder.create_subscription(kind, topic, lambda *_: None, topic_qos(),
                                              raw=True)
        assert suite.bus.tap(reader, lambda data, _ns, tapped=tapped: tapped.append(data))
        outside: list[tuple[bytes, Any]] = []
        # DDS's bytes: the probe records raw, with the writer's gid.
        probe.node.create_subscription(
            kind, topic, lambda d, info, outside=outside: outside.append((d, info)),
            topic_qos(), raw=True)
        assert suite.spin_until(lambda p=publisher: p.get_subscription_count() == 2)
        publisher.publish(message)
        assert probe.spin_until(lambda o=outside: len(o) == 1, 10), kind
        dds = outside[0][0]  # unpadded in one process; a recorder process gets it padded to 4
        assert tapped == [dds + bytes(-len(dds) % 4)], kind
        gid = bytes(outside[0][1]["publisher_gid"]["data"])
        assert suite.bus.from_bus(recorder, topic, gid)
        checked += 1
    assert checked == len(messages)
    # A message without fields: DDS sends a placeholder byte, which the bus leaves to DDS.
    empty = recorder.create_subscription(Empty, "/empty", lambda *_: None, topic_qos(),
                                         raw=True)
    assert not suite.bus.tap(empty, lambda *_: None)


def test_a_reader_outside_the_bus_in_the_same_process_is_not_taken_for_an_in_process_one(
        suite: Suite) -> None:
    """A raw reader that taps nothing counts as outside: the publisher then sends on DDS."""
    publisher = suite.node("talker").create_publisher(Float64, "/numbers", topic_qos())
    raw: list[bytes] = []
    suite.node("raw").create_subscription(Float64, "/numbers", raw.append, topic_qos(),
                                          raw=True)
    assert suite.spin_until(lambda: publisher.get_subscription_count() == 1)
    publisher.publish(Float64(data=5.0))
    assert suite.spin_until(lambda: len(raw) == 1)
    assert raw[0] == in_process.cdr_bytes(Float64(data=5.0))  # 12 bytes: no padding


def test_a_single_threaded_spin_of_the_suite_s_loop_is_the_same(ros_session: Any) -> None:
    """The bus works under a SingleThreadedExecutor too (the recorder's executor in the suite)."""
    context = rclpy.Context()
    rclpy.init(context=context)
    bus = in_process.Bus()
    in_process.install(bus)
    try:
        executor = SingleThreadedExecutor(context=context)
        talker, listener = KiteNode("talker", context=context), KiteNode("listener",
                                                                          context=context)
        executor.add_node(talker)
        executor.add_node(listener)
        publisher = talker.create_publisher(Float64, "/numbers", topic_qos())
        received: list[Float64] = []
        listener.create_subscription(Float64, "/numbers", received.append, topic_qos())
        for k in range(3):
            publisher.publish(Float64(data=float(k)))
        bus.drain()
        executor.spin_once(timeout_sec=0.1)
        assert values(received) == [0.0, 1.0, 2.0]
        executor.shutdown(timeout_sec=1.0)
        talker.destroy_node()
        listener.destroy_node()
    finally:
        in_process.install(None)
        rclpy.try_shutdown(context=context)
