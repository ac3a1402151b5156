"""The recorder node: topics of the ROS graph into a rosbag2 MCAP bag, as ``ros2 bag record``.

- One raw subscription per topic (CDR bytes straight into the file), typed from the graph,
  found on the graph event of its first publisher (:mod:`kite_ros.nodes.graph_events`), so a
  late publisher is recorded from its first matched message; a rescan every
  ``discovery_period_s`` is the safety net.
- Split bags as rosbag2's: ``max_bag_size`` (bytes) and ``max_bag_duration`` (s of log time);
  each file a complete MCAP, all listed in ``metadata.yaml``.
- A failed write (a full disk): one error line naming the file and the cause, exit code 1; the
  chunks written before stay for ``kite-bag recover --output DIR``.
- Subscription QoS from the publishers' offers, rosbag2's rule: reliable only if every publisher
  is, transient-local only if every one is; the offers are stored per topic (channel metadata,
  ``metadata.yaml``).
- Log time: the receive time (the middleware's; the node clock with ``use_sim_time``); publish
  time: the publisher's ``source_timestamp``.
- A wake-up drains its subscription (``take_batch`` at most, with ``take_message``, what the
  executor calls), then every other one (``take_batch`` 1: neither, rclpy's way): the
  executor rebuilds its wait set per wake-up, which costs far more than writing a message.
- Graph scan and flush run on a steady clock, so they go on while ``/clock`` stands still.
- Acknowledgements: every :data:`ACK_EVERY` ``/clock`` messages written it publishes the newest
  on ``~/recorded`` (the same bytes), which a lockstep simulator with ``lockstep_recorder`` waits
  for, so that a recorder that lags holds the loop back instead of losing what the writers'
  histories no longer hold. It does not record its own acknowledgements.
- SIGINT and SIGTERM finalise the bag (a burst of them too: later ones are logged and ignored);
  after a SIGKILL, ``kite-bag recover <bag>``.
"""

from __future__ import annotations

import ctypes
import functools
import threading
import time
from collections.abc import Mapping
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path
from typing import Any

import rclpy.logging
from rclpy.clock import Clock, ClockType
from rclpy.exceptions import InvalidHandle
from rclpy.parameter import Parameter
from rclpy.subscription import MessageInfo
from rclpy.topic_endpoint_info import TopicEndpointInfo
from rosgraph_msgs.msg import Clock as ClockMessage

from kite_ros.bag_ros import message_class, policy_name, profile_from_qos, subscription_qos
from kite_ros.lockstep import RECORDER_LAG
from kite_ros.nodes import in_process, signals
from kite_ros.nodes.common import (
    KiteNode,
    Param,
    ParameterError,
    Topic,
    bind_parameters,
    create_publisher,
    declare_parameters,
    run_node,
)
from kite_ros.nodes.graph_events import GraphEvents
from kite_ros.recording import BagError, BagWriter, QosProfiles, tf
from kite_ros.recording.storage_mcap import COMPRESSIONS, DEFAULT_CHUNK_SIZE

DEFAULT_EXCLUDE = ["/rosout", "/parameter_events"]

ACK_EVERY = RECORDER_LAG // 5
"""``/clock`` messages written per acknowledgement on ``~/recorded``: one per tick was a
wake-up of the lockstep simulator per tick. Well under :data:`~kite_ros.lockstep.RECORDER_LAG`,
so that a simulator waiting for the recorder always has one on its way: it waits only while the
recorder has more than ``RECORDER_LAG - ACK_EVERY`` ticks still to write."""

PARAMETERS: dict[str, Param] = {
    "topics": Param(Parameter.Type.STRING_ARRAY, "topics to record; empty: every topic found",
                    read_only=True),
    "exclude": Param(DEFAULT_EXCLUDE, "topics not recorded unless listed in 'topics'",
                     read_only=True),
    "output": Param("", "bag directory; empty: bags/kite_<date>-<time>", read_only=True),
    "compression": Param("zstd", f"chunk compression: {' | '.join(COMPRESSIONS)}",
                         read_only=True),
    "chunk_size": Param(DEFAULT_CHUNK_SIZE, "uncompressed chunk size", "bytes",
                        (1024, 256 * 1024 * 1024), read_only=True),
    "flush_period_s": Param(
        1.0, "write the open chunk at least this often, bounding what a SIGKILL loses (0: only "
        "when full)", "s", (0.0, 3600.0), read_only=True),
    "max_bag_size": Param(0, "split: begin the next storage file after this many bytes "
                          "(rosbag2's max_bag_size; 0: never)", "bytes", (0, 2**50),
                          read_only=True),
    "max_bag_duration": Param(0.0, "split: begin the next storage file after this much log "
                              "time (rosbag2's max_bag_duration; 0: never)", "s", (0.0, 1.0e7),
                              read_only=True),
    "discovery_period_s": Param(
        2.0, "period of a graph rescan for new topics, a safety net: graph events find them at "
        "once", "s", (0.05, 60.0), read_only=True),
    "queue_depth": Param(
        1000, "subscription history (keep-last): bursts wait there while the recorder writes",
        "messages", (1, 100000), read_only=True),
    "take_batch": Param(
        1000, "most messages taken from one subscription per wake-up (1: one per executor "
        "iteration, rclpy's way)", "messages", (1, 100000), read_only=True),
}

TOPICS: dict[str, Topic] = {
    "(recorded topics)": Topic(
        "subscribes", None, "each topic in 'topics', or every one found but 'exclude', raw",
        qos="adapted"),
    "~/recorded": Topic(
        "publishes", ClockMessage, "the newest /clock time written to the bag, once every "
        f"{ACK_EVERY} written (a lockstep simulator's lockstep_recorder waits for it)",
        "s"),
}


@dataclass(frozen=True)
class RecorderConfig:
    """What the recorder runs on, from its parameters."""

    topics: tuple[str, ...]
    exclude: frozenset[str]
    output: Path
    compression: str
    chunk_size: int
    flush_period_s: float
    max_bag_size: int
    max_bag_duration_s: float
    discovery_period_s: float
    queue_depth: int
    take_batch: int


def default_output() -> Path:
    """``bags/kite_<YYYY_MM_DD-HH_MM_SS>``, rosbag2's naming under ``bags/``."""
    return Path("bags") / datetime.now().strftime("kite_%Y_%m_%d-%H_%M_%S")


def build_config(values: Mapping[str, Any]) -> RecorderConfig:
    """Check the parameters; :class:`ValueError` naming the bad one."""
    if values["compression"] not in COMPRESSIONS:
        raise ValueError(f"compression must be one of {sorted(COMPRESSIONS)}, "
                         f"got {values['compression']!r}")
    topics = tuple(values["topics"] or ())
    for name in topics:
        if not name.startswith("/"):
            raise ValueError(f"topics: {name!r} is not an absolute topic name")
    return RecorderConfig(
        topics=topics,
        exclude=frozenset(values["exclude"] or ()),
        output=Path(values["output"]) if values["output"] else default_output(),
        compression=values["compression"],
        chunk_size=int(values["chunk_size"]),
        flush_period_s=float(values["flush_period_s"]),
        max_bag_size=int(values["max_bag_size"]),
        max_bag_duration_s=float(values["max_bag_duration"]),
        discovery_period_s=float(values["discovery_period_s"]),
        queue_depth=int(values["queue_depth"]),
        take_batch=int(values["take_batch"]),
    )


class RecorderNode(KiteNode):
    """Records topics to a bag until shut down; :meth:`destroy_node` finalises the bag."""

    NODE_NAME = "recorder"
    GUARD_CONDITIONS = True
    """It waits on the graph's guard condition (:mod:`kite_ros.nodes.graph_events`), which
    rclpy's ``EventsExecutor`` does not take; its raw callbacks take the message info, which
    that executor fails on too (``SystemError: null argument to internal routine``, rclpy
    9.1.2). So it is spun by a ``SingleThreadedExecutor`` (``run_nodes``)."""

    def __init__(self) -> None:
        self.bag: BagWriter | None = None  # destroy_node may run on a half-built node
        self._recorded: dict[str, Any] = {}  # topic → its subscription (None: not recorded)
        self._graph_events: GraphEvents | None = None
        self._finished = False
        # The bag is written from this node's thread and, in-process, from the bus's publishers.
        self._lock = threading.RLock()
        self._bus = in_process.current()
        self._tapped: set[str] = set()  # topics the bus hands over (their DDS copies dropped)
        self._parked: dict[str, Any] = {}  # tapped readers out of the executor (_park)
        super().__init__(self.NODE_NAME)
        declare_parameters(self, PARAMETERS)
        self.config = bind_parameters(self, build_config, lambda _config: None)
        self._sim_time = bool(self.get_parameter("use_sim_time").value)
        try:
            self.bag = BagWriter(
                self.config.output, self.config.compression, self.config.chunk_size,
                max_bag_size=self.config.max_bag_size,
                max_bag_duration_ns=round(self.config.max_bag_duration_s * 1e9),
            )
        except BagError as error:
            raise ParameterError(f"output: {error}") from None
        self._tf_from: str | None = None
        self._ack_pub = create_publisher(self, TOPICS, "~/recorded")
        self._clock_written: bytes | None = None  # the newest /clock written, not yet said
        self._clocks_unsaid = 0  # /clock messages written since the last acknowledgement
        self._unflushed = 0
        self._next_trim = time.monotonic() + TRIM_PERIOD_S
        self.get_logger().info(f"recording to {self.config.output}")
        self._scan_graph()
        try:
            self._graph_events = GraphEvents(self, self._scan_graph)
        except OSError as error:
            self.get_logger().warning(f"no graph events ({error}): new topics are found by the "
                                      f"rescan every {self.config.discovery_period_s} s only")
        # Steady, not the node clock: under sim time the node clock stands still until /clock
        # moves, and discovery and flushing must not wait for it.
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(self.config.discovery_period_s, self._scan_graph, clock=steady)
        if self.config.flush_period_s > 0:
            self.create_timer(self.config.flush_period_s, self._flush, clock=steady)

    def _wanted(self, topic: str) -> bool:
        if topic == self._ack_pub.topic_name:
            return False  # its own acknowledgements
        if self.config.topics:
            return topic in self.config.topics
        return topic not in self.config.exclude

    def _scan_graph(self) -> None:
        if self.bag is None:  # stopped on a write error
            return
        bus = self._bus
        for topic in [t for t in self._parked
                      if bus is not None and bus.outside_publishers(self, t)]:
            self._unpark(topic)
        for topic, _types in self.get_topic_names_and_types():
            if topic in self._recorded or not self._wanted(topic):
                continue
            publishers = self.get_publishers_info_by_topic(topic)
            if publishers:
                self._subscribe(topic, publishers)

    def _subscribe(self, topic: str, publishers: list[TopicEndpointInfo]) -> None:
        types = {p.topic_type for p in publishers}
        if len(types) != 1:
            self.get_logger().warning(f"not recording {topic}: publishers disagree on its type "
                                      f"({', '.join(sorted(types))})")
            self._recorded[topic] = None
            return
        type_name = types.pop()
        offered = QosProfiles(tuple(profile_from_qos(p.qos_profile) for p in publishers))
        try:
            msg_type = message_class(type_name)
            assert self.bag is not None
            self.bag.add_topic(topic, type_name, offered,
                               type_description_hash=str(publishers[0].topic_type_hash))
        except BagError as error:
            if self.bag is not None and self.bag.failed is not None:
                self._stop_on(error)
                return
            self.get_logger().warning(f"not recording {topic}: {error}")
            self._recorded[topic] = None
            return
        qos = subscription_qos(offered.profiles, self.config.queue_depth)
        self._recorded[topic] = subscription = self.create_subscription(
            msg_type, topic, functools.partial(self._on_message, topic), qos, raw=True
        )
        if self._bus is not None and self._bus.tap(
                subscription, functools.partial(self._on_bus_message, topic)):
            self._tapped.add(topic)
            self._park(topic, subscription)
        self.get_logger().info(f"recording {topic} [{type_name}] "
                               f"({policy_name(qos.reliability)}, "
                               f"{policy_name(qos.durability)})")
        if topic == tf.TF_SOURCE and self._wanted(tf.TF_TOPIC) and \
                tf.TF_TOPIC not in self._recorded:
            # No node publishes /tf (no tf2_msgs wheel): world → kite from each pose instead.
            assert self.bag is not None
            try:
                self.bag.add_topic(tf.TF_TOPIC, tf.TF_TYPE, offered,
                                   definition=tf.tf_definition(),
                                   type_description_hash=tf.tf_type_hash())
            except BagError as error:
                self._stop_on(error)
                return
            self._recorded[tf.TF_TOPIC] = None
            self._tf_from = topic

    def _park(self, topic: str, subscription: Any) -> None:
        """Keep a tapped topic's reader out of the executor while only the bus publishes it.

        It stays in the graph (an orchestrator waits for the recorder's subscriptions, a
        publisher's start for its matches), but what DDS hands it then is only what the bus
        delivered already (a publisher with an outside reader sends on DDS too): a wake-up of
        this node's executor for each, its wait set walked in Python, took the interpreter from
        the loop at every tick. :meth:`_unpark` when a publisher outside the bus appears.
        """
        assert self._bus is not None
        if not self._bus.outside_publishers(self, topic):
            self._subscriptions.remove(subscription)
            self._parked[topic] = subscription
            self._wake_executor()

    def _unpark(self, topic: str) -> None:
        """Back into the executor: what it holds from the bus is dropped there."""
        subscription = self._parked.pop(topic)
        self._subscriptions.append(subscription)
        self._wake_executor()

    def _on_message(self, topic: str, data: bytes, info: MessageInfo) -> None:
        """Record the message taken, what else waits on its subscription, then on the others.

        One wake-up (a wait-set walk in Python) serves them all; the executor's takes then find
        the others empty and call nothing. With ``take_batch`` 1, only the one message.

        In-process (``kite-suite``), what the bus's publishers sent is recorded from the bus
        (:meth:`_on_bus_message`) and skipped here, where DDS delivers it too when an outside
        reader has the publisher on DDS.
        """
        if self.bag is None:
            return
        sim_clock = self.get_clock() if self.get_parameter("use_sim_time").value else None
        try:
            self._take(topic, data, info, sim_clock)
            # take_batch 1 is rclpy's way: one message a wake-up.
            others = list(self._recorded.items()) if self.config.take_batch > 1 else []
            for other, subscription in others:
                if subscription is None or other == topic or other in self._parked:
                    continue
                with subscription.handle:
                    message = subscription.handle.take_message(subscription.msg_type, True)
                if message is not None:
                    self._take(other, message[0], message[1], sim_clock)
        except InvalidHandle:
            pass  # a subscription went (shutdown) between two takes
        except BagError as error:
            self._stop_on(error)
        self._acknowledge()

    def _take(self, topic: str, data: bytes, info: MessageInfo, sim_clock: Clock | None) -> None:
        """Record ``data`` and what else waits on ``topic``'s subscription (``take_batch``)."""
        subscription = self._recorded.get(topic)
        handle = subscription.handle if subscription is not None else None
        msg_type = subscription.msg_type if subscription is not None else None
        bus = self._bus if topic in self._tapped else None
        taken = 0
        while True:
            gid = info.get("publisher_gid")
            if bus is None or gid is None or not bus.from_bus(self, topic, bytes(gid["data"])):
                if sim_clock is not None:
                    log_ns = sim_clock.now().nanoseconds
                else:
                    log_ns = info["received_timestamp"] or time.time_ns()
                self._write(topic, data, log_ns, info["source_timestamp"])
            taken += 1
            if handle is None or taken >= self.config.take_batch:
                return
            with handle:
                message = handle.take_message(msg_type, True)
            if message is None:
                return
            data, info = message

    def _on_bus_message(self, topic: str, data: bytes, publish_ns: int) -> None:
        """Record a message an in-process node published (its CDR bytes, from the bus)."""
        if self.bag is None:
            return
        sim_clock = self.get_clock() if self._sim_time else None
        log_ns = sim_clock.now().nanoseconds if sim_clock is not None else time.time_ns()
        try:
            self._write(topic, data, log_ns, publish_ns)
        except BagError as error:
            self._stop_on(error)
        self._acknowledge()

    def _write(self, topic: str, data: bytes, log_ns: int, publish_ns: int) -> None:
        """One message into the bag (and world → kite from a pose), under the bag's lock."""
        with self._lock:
            bag = self.bag
            if bag is None:
                return
            bag.write(topic, data, log_ns, publish_ns)
            if topic == "/clock":
                self._clock_written = data
                self._clocks_unsaid += 1
            if topic == self._tf_from:
                bag.write(tf.TF_TOPIC, tf.tf_from_pose(data), log_ns, publish_ns)
            self._unflushed += 1

    def _acknowledge(self) -> None:
        """Say the newest ``/clock`` tick written (``~/recorded``), once :data:`ACK_EVERY` were.

        After a batch, not after each write: a recorder that lags says where it is once.
        """
        with self._lock:
            if self._clocks_unsaid < ACK_EVERY:
                return
            data, self._clock_written, self._clocks_unsaid = self._clock_written, None, 0
        self._ack_pub.publish(data)

    def _drain(self) -> None:
        """Record what the readers still hold: messages delivered before the stop, not taken.

        A stop (a signal) ends the spin between two callbacks; what the middleware had already
        received and acknowledged would otherwise be lost with the readers.
        """
        for topic, subscription in list(self._recorded.items()):
            if subscription is None:
                continue
            while self.bag is not None:
                try:
                    with subscription.handle:
                        message = subscription.handle.take_message(subscription.msg_type, True)
                except InvalidHandle:
                    break
                if message is None:
                    break
                self._on_message(topic, *message)

    def _flush(self) -> None:
        with self._lock:
            if self.bag is not None and self._unflushed:
                try:
                    self.bag.flush()
                except BagError as error:
                    self._stop_on(error)
                self._unflushed = 0
        if time.monotonic() >= self._next_trim:
            self._next_trim = time.monotonic() + TRIM_PERIOD_S
            release_free_heap()

    def _stop_on(self, error: BagError) -> None:
        """A write failed (a full disk): one error line, no more writing, exit code 1.

        The storage file keeps every chunk written before; it is not finalised (that would
        fail the same way), and ``kite-bag recover`` rebuilds a bag from it.
        """
        with self._lock:
            bag, self.bag = self.bag, None
        where = bag.path if bag is not None else self.config.output
        self.get_logger().error(
            f"{error}; recording stopped, the bag is not finalised: 'kite-bag recover "
            f"--output DIR {where}' rebuilds it from the chunks written before")
        signals.request_stop(1)

    def close_bag(self, name: str) -> None:
        """Finalise the bag (idempotent); logs what it holds, as ``<name>_bag``.

        ``name`` is the node's, taken before :meth:`destroy_node` (it is gone afterwards).
        """
        with self._lock:
            bag, self.bag = self.bag, None
        if bag is None:
            return
        try:
            metadata = bag.close()
        except BagError as error:
            rclpy.logging.get_logger(f"{name}_bag").error(
                f"{error}; the bag is not finalised: 'kite-bag recover --output DIR "
                f"{bag.path}' rebuilds it from the chunks written before")
            signals.request_stop(1)
            return
        counts = ", ".join(f"{t.topic_metadata.name}: {t.message_count}"
                           for t in metadata.topics_with_message_count)
        # Usually runs after the context is shut down, when the node's logger can no longer
        # reach /rosout: a logger of its own prints to the console only.
        rclpy.logging.get_logger(f"{name}_bag").info(
            f"bag finalised: {bag.path} ({metadata.message_count} messages; "
            f"{counts or 'no topics'})"
        )

    def finish(self) -> None:
        """Stop recording and finalise the bag (idempotent), before the node's teardown.

        The readers go first: a Fast DDS thread serving them once crashed the process (SIGSEGV)
        while the bag was being written and synced, leaving it without ``metadata.yaml``. With
        the readers gone, finalising is plain file work, and ``run_node`` ignores further
        signals while it runs (:mod:`kite_ros.nodes.signals`). The bag is final before the
        middleware tears the node down, which can hang (``ros_env.TEARDOWN_LIMIT_S``).
        """
        if self._finished:
            return
        self._finished = True
        name = self.get_name()
        if self._graph_events is not None:
            self._graph_events.stop()  # its thread waits on the node's graph guard condition
        try:
            self._drain()
            for topic in list(self._parked):
                self._unpark(topic)  # destroy_subscription knows only the node's own list
            for topic, subscription in list(self._recorded.items()):
                if subscription is not None:
                    self._recorded[topic] = None
                    self.destroy_subscription(subscription)
        finally:
            self.close_bag(name)

    def destroy_node(self) -> None:
        """Finalise the bag (:meth:`finish`), then destroy the node."""
        self.finish()
        super().destroy_node()


TRIM_PERIOD_S = 60.0
"""How often (s, steady time, at a flush) the recorder hands the C heap's free pages back.

Measured (``bench/bench_recorder_memory.py``'s traffic, split every 60 s, 24 min, second half,
load 5-8): a trim every 60 s, +5.3 ± 3.3 and +0.7 ± 2.1 kB/min, against +14.0 ± 0.4 and
+20.1 ± 0.5 kB/min without, in the same runs; a subscriber writing nothing, flat in both."""


@functools.cache
def _malloc_trim() -> Any:
    try:
        return ctypes.CDLL(None).malloc_trim
    except (OSError, AttributeError):  # a C library without it (musl, macOS)
        return None


def release_free_heap() -> None:
    """Return the C heap's free pages to the system (glibc's ``malloc_trim(0)``; elsewhere none).

    The chunk buffers (hundreds of kB, freed at each chunk) and the middleware's small blocks
    share glibc's heap; the free pages between live blocks stay resident until trimmed.
    """
    trim = _malloc_trim()
    if trim is not None:
        trim(0)


def main(args: list[str] | None = None) -> int:
    """Entry point of ``ros2 run kite_ros recorder`` / ``kite-recorder``."""
    return run_node(RecorderNode, args, PARAMETERS, TOPICS)


if __name__ == "__main__":
    raise SystemExit(main())
