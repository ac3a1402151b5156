"""The player node: a recorded bag published again, as ``ros2 bag play``.

- One publisher per topic, of its recorded type (the class imported by name) and QoS
  (:func:`kite_ros.bag_ros.playback_qos`, rosbag2's rule); raw CDR at the recorded log times
  scaled by ``rate``, once every publisher has ``wait_for_subscribers`` subscribers (or after
  ``wait_timeout_s``).
- Topic names go through the node's remapping (``-r /kite/pose:=/replay/pose``) and ``remap``.
- ``clock: true`` publishes ``/clock`` from the recorded times, for nodes with ``use_sim_time``.
- Exits by itself once the last message is published and acknowledged, unless looping.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import rclpy
from rclpy.parameter import Parameter
from rosgraph_msgs.msg import Clock

from kite_ros.bag_ros import message_class, playback_qos
from kite_ros.nodes.common import (
    KiteNode,
    Param,
    ParameterError,
    Topic,
    bind_parameters,
    clock_writer_qos,
    declare_parameters,
    run_node,
    wait_for_readers,
)
from kite_ros.recording import BagError, BagReader

PARAMETERS: dict[str, Param] = {
    "bag": Param("", "bag directory to play", read_only=True),
    "rate": Param(1.0, "playback speed factor", "", (0.01, 100.0), read_only=True),
    "start_offset": Param(0.0, "skip this much of the bag's start", "s", (0.0, 1.0e7),
                          read_only=True),
    "loop": Param(False, "play again from the start at the end", read_only=True),
    "topics": Param(Parameter.Type.STRING_ARRAY, "topics to play; empty: all", read_only=True),
    "remap": Param(Parameter.Type.STRING_ARRAY, "topic remappings 'old:=new'", read_only=True),
    "clock": Param(False, "publish /clock from the recorded times", read_only=True),
    "clock_rate_hz": Param(100.0, "/clock publication rate", "Hz", (1.0, 10000.0),
                           read_only=True),
    "delay_s": Param(0.0, "wait before playing", "s", (0.0, 3600.0), read_only=True),
    "wait_for_subscribers": Param(1, "subscribers each played topic waits for before playing; "
                                  "0: do not wait", "", (0, 1000), read_only=True),
    "wait_timeout_s": Param(10.0, "longest wait for subscribers, then play anyway with a "
                            "warning; 0: wait for ever", "s", (0.0, 86400.0), read_only=True),
}

TOPICS: dict[str, Topic] = {
    "(the bag's topics)": Topic(
        "publishes", None, "each topic of the bag (or of 'topics'), remapped, with its recorded "
        "type", qos="adapted"),
    "/clock": Topic("publishes", Clock, "the recorded times, at clock_rate_hz", qos="clock",
                    when="clock: true"),
}


@dataclass(frozen=True)
class PlayerConfig:
    """What the player runs on, from its parameters."""

    bag: Path
    rate: float
    start_offset_s: float
    loop: bool
    topics: tuple[str, ...]
    remap: dict[str, str]
    clock: bool
    clock_rate_hz: float
    delay_s: float
    wait_for_subscribers: int
    wait_timeout_s: float


def build_config(values: Mapping[str, Any]) -> PlayerConfig:
    """Check the parameters; :class:`ValueError` naming the bad one."""
    if not values["bag"]:
        raise ValueError("bag: no bag given (-p bag:=<directory>)")
    remap = {}
    for rule in values["remap"] or ():
        old, sep, new = rule.partition(":=")
        if not sep or not old or not new:
            raise ValueError(f"remap: {rule!r} is not 'old:=new'")
        remap[old] = new
    return PlayerConfig(
        bag=Path(values["bag"]), rate=float(values["rate"]),
        start_offset_s=float(values["start_offset"]), loop=bool(values["loop"]),
        topics=tuple(values["topics"] or ()), remap=remap, clock=bool(values["clock"]),
        clock_rate_hz=float(values["clock_rate_hz"]), delay_s=float(values["delay_s"]),
        wait_for_subscribers=int(values["wait_for_subscribers"]),
        wait_timeout_s=float(values["wait_timeout_s"]),
    )


class PlayerNode(KiteNode):
    """Publishes a bag on a thread of its own; shuts its context down when done."""

    NODE_NAME = "player"

    def __init__(self) -> None:
        # destroy_node may run on a half-built node
        self.reader: BagReader | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        super().__init__(self.NODE_NAME)
        declare_parameters(self, PARAMETERS)
        self.config = bind_parameters(self, build_config, lambda _config: None)
        try:
            self.reader = BagReader(self.config.bag)
            self.topics = [self.reader.topic(name) for name in self.config.topics] \
                if self.config.topics else self.reader.topics
        except BagError as error:
            raise ParameterError(f"bag: {error}") from None
        if self.config.start_offset_s * 1e9 > self.reader.duration_ns:
            raise ParameterError(f"start_offset: {self.config.start_offset_s} s is past the end of "
                                 f"the bag ({self.reader.duration_ns / 1e9:.3f} s)")
        self.publishers_by_topic: dict[str, Any] = {}
        for topic in self.topics:
            try:
                msg_type = message_class(topic.type)
            except BagError as error:
                raise ParameterError(f"bag: {topic.name}: {error}") from None
            name = self.config.remap.get(topic.name, topic.name)
            self.publishers_by_topic[topic.name] = self.create_publisher(
                msg_type, name, playback_qos(topic)
            )
        self.clock_publisher = (self.create_publisher(Clock, "/clock", clock_writer_qos())
                                if self.config.clock else None)
        self.published = 0
        self._thread = threading.Thread(target=self._play, name="player", daemon=True)
        self.get_logger().info(
            f"playing {self.config.bag} ({self.reader.message_count} messages, "
            f"{self.reader.duration_ns / 1e9:.3f} s) at rate {self.config.rate}: "
            + ", ".join(f"{t.name} -> {self.publishers_by_topic[t.name].topic_name}"
                        for t in self.topics)
        )
        self._thread.start()

    def _wait(self, seconds: float) -> bool:
        """Sleep ``seconds`` unless stopped; False once stopped."""
        return not self._stop.wait(max(0.0, seconds))

    def _publish_clock(self, bag_time_ns: int) -> None:
        if self.clock_publisher is not None:
            message = Clock()
            message.clock.sec, message.clock.nanosec = divmod(bag_time_ns, 1_000_000_000)
            self.clock_publisher.publish(message)

    def _short_of_subscribers(self) -> dict[str, int]:
        """Played topics with fewer than ``wait_for_subscribers`` subscribers: their counts."""
        counts = {p.topic_name: p.get_subscription_count()
                  for p in self.publishers_by_topic.values()}
        return {name: n for name, n in counts.items() if n < self.config.wait_for_subscribers}

    def _wait_for_subscribers(self) -> bool:
        """Wait until every played topic has its subscribers, or the timeout; False if stopped.

        A message published before a subscriber matched is lost to it (volatile durability),
        so playing at once would drop the start of the bag.
        """
        needed, timeout = self.config.wait_for_subscribers, self.config.wait_timeout_s
        if needed and self._short_of_subscribers():
            self.get_logger().info(
                f"waiting for {needed} subscriber{'s' * (needed > 1)} on each of "
                f"{len(self.publishers_by_topic)} topics"
                + (f" (at most {timeout:g} s)" if timeout else ""))
            start = time.monotonic()
            while short := self._short_of_subscribers():
                if timeout and time.monotonic() - start >= timeout:
                    self.get_logger().warning(
                        f"after {timeout:g} s still short of subscribers: "
                        + ", ".join(f"{name} ({n} of {needed})" for name, n in short.items())
                        + "; playing anyway")
                    break
                if not self._wait(0.02):
                    return False
            else:
                self.get_logger().info(
                    f"subscribers matched after {time.monotonic() - start:.2f} s")
        return self._wait(self.config.delay_s)

    def _play_once(self) -> bool:
        """Play the selection once; False if stopped on the way."""
        reader = self.reader
        assert reader is not None  # set in __init__ before the thread starts
        begin_ns = reader.start_time_ns + round(self.config.start_offset_s * 1e9)
        clock_period_s = 1.0 / self.config.clock_rate_hz
        wall_start = time.monotonic()
        next_clock = wall_start

        def bag_now_ns() -> int:
            return begin_ns + round((time.monotonic() - wall_start) * self.config.rate * 1e9)

        names = [t.name for t in self.topics]
        for message in reader.messages(names):
            if message.log_time_ns < begin_ns:
                continue
            due = wall_start + (message.log_time_ns - begin_ns) / 1e9 / self.config.rate
            while (now := time.monotonic()) < due:
                if self.clock_publisher is not None and now >= next_clock:
                    self._publish_clock(bag_now_ns())
                    next_clock += clock_period_s
                wait_until = min(due, next_clock) if self.clock_publisher is not None else due
                if not self._wait(wait_until - time.monotonic()):
                    return False
            if self._stop.is_set():
                return False
            if self.clock_publisher is not None:
                self._publish_clock(message.log_time_ns)
            self.publishers_by_topic[message.topic].publish(message.data)
            self.published += 1
        return True

    def _play(self) -> None:
        try:
            if not self._wait_for_subscribers():
                return
            while self._play_once() and self.config.loop:
                pass
            if self._stop.is_set():
                return
            # Before "done" (what a caller waits for): the readers have every sample.
            wait_for_readers([self])
            self.get_logger().info(f"done: published {self.published} messages")
        except BagError as error:
            self.get_logger().error(str(error))
        except Exception as error:  # a dying context while publishing ends playback too
            if not self._stop.is_set() and self.context.ok():
                self.get_logger().error(f"playback failed: {error!r}")
        finally:
            if not self._stop.is_set():
                rclpy.try_shutdown(context=self.context)

    def destroy_node(self) -> None:
        """Stop the playback thread and close the bag, then destroy the node."""
        self._stop.set()
        thread = self._thread
        if thread is not None and thread.is_alive() and threading.current_thread() is not thread:
            thread.join(timeout=5.0)
        if self.reader is not None:
            self.reader.close()
        super().destroy_node()


def main(args: list[str] | None = None) -> int:
    """Entry point of ``ros2 run kite_ros player`` / ``kite-player``."""
    return run_node(PlayerNode, args, PARAMETERS, TOPICS)


if __name__ == "__main__":
    raise SystemExit(main())
