"""rclpy ↔ :mod:`kite_ros.recording`: message classes, QoS both ways, decoded messages.

- :func:`message_class`: the Python class of a ``pkg/msg/Type`` name;
- :func:`profile_from_qos` / :func:`qos_from_profile`: rclpy's ``QoSProfile`` ↔ the
  :class:`~kite_ros.recording.QosProfile` a bag stores;
- :func:`subscription_qos` (the recorder) and :func:`playback_qos` (the player): the QoS chosen
  from what the publishers offered, as rosbag2 chooses it;
- :func:`decode_messages`: the messages of some topics of an open bag, deserialised, in one pass
  (the scenario summary and ``kite-analyze bag`` read bags with it).

:mod:`kite_ros.recording` itself imports no rclpy; this module is where the two meet.
"""

from __future__ import annotations

import importlib
from collections.abc import Iterable
from typing import Any

from rclpy.duration import Duration
from rclpy.qos import (
    DurabilityPolicy,
    HistoryPolicy,
    LivelinessPolicy,
    QoSProfile,
    ReliabilityPolicy,
)
from rclpy.serialization import deserialize_message

from kite_ros.recording import BagError, BagReader, QosProfile, TopicSummary
from kite_ros.recording.qos import DURATION_INFINITE_NS

#: Depth the player offers on a volatile topic: a burst reaches a reliable subscriber whole.
PLAYBACK_DEPTH = 1000
#: Depth the player offers on a latched topic: a late joiner gets little history.
PLAYBACK_DEPTH_LATCHED = 10


def message_class(type_name: str) -> Any:
    """Import the Python class of ``pkg/msg/Type``; :class:`BagError` if it is not installed."""
    parts = type_name.split("/")
    if len(parts) != 3 or not all(parts):
        raise BagError(f"message type name not understood: {type_name!r}")
    package, kind, name = parts
    try:
        return getattr(importlib.import_module(f"{package}.{kind}"), name)
    except (ImportError, AttributeError):
        raise BagError(f"message type {type_name} is not installed") from None


def policy_name(policy: Any) -> str:
    """rosbag2's name of an rclpy QoS policy value (``reliable``, ``transient_local``, …)."""
    return str(policy.name).lower()


def profile_from_qos(qos: QoSProfile) -> QosProfile:
    """Convert an rclpy QoS profile (as the graph reports a publisher's) to rosbag2's record."""
    return QosProfile(
        history=policy_name(qos.history),
        depth=int(qos.depth),
        reliability=policy_name(qos.reliability),
        durability=policy_name(qos.durability),
        deadline_ns=qos.deadline.nanoseconds,
        lifespan_ns=qos.lifespan.nanoseconds,
        liveliness=policy_name(qos.liveliness),
        liveliness_lease_duration_ns=qos.liveliness_lease_duration.nanoseconds,
        avoid_ros_namespace_conventions=bool(qos.avoid_ros_namespace_conventions),
    )


def _duration(ns: int) -> Duration:
    # "Infinite" and "unspecified" mean the same to a publisher; unspecified is portable.
    return Duration(nanoseconds=0 if ns >= DURATION_INFINITE_NS else ns)


def qos_from_profile(profile: QosProfile, depth: int | None = None) -> QoSProfile:
    """Build the rclpy QoS that offers what ``profile`` records (``depth`` overrides its depth)."""
    history = HistoryPolicy[profile.history.upper()]
    if history not in (HistoryPolicy.KEEP_LAST, HistoryPolicy.KEEP_ALL):
        history = HistoryPolicy.KEEP_LAST
    return QoSProfile(
        history=history,
        depth=max(1, depth if depth is not None else profile.depth),
        reliability=ReliabilityPolicy[profile.reliability.upper()],
        durability=DurabilityPolicy[profile.durability.upper()],
        deadline=_duration(profile.deadline_ns),
        lifespan=_duration(profile.lifespan_ns),
        liveliness=LivelinessPolicy[profile.liveliness.upper()],
        liveliness_lease_duration=_duration(profile.liveliness_lease_duration_ns),
        avoid_ros_namespace_conventions=profile.avoid_ros_namespace_conventions,
    )


def subscription_qos(offered: Iterable[QosProfile], depth: int) -> QoSProfile:
    """Choose a subscription QoS that matches every offered profile and gets the most from them.

    Reliable if every publisher is reliable (a reliable request would not match a best-effort
    publisher), transient-local if every publisher is (to get their latched samples);
    deadline and liveliness unspecified, which every offer satisfies.
    """
    offered = list(offered)
    reliable = bool(offered) and all(p.reliability == "reliable" for p in offered)
    latched = bool(offered) and all(p.durability == "transient_local" for p in offered)
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=depth,
        reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE,
    )


def playback_qos(topic: TopicSummary) -> QoSProfile:
    """Choose the QoS to offer on a played topic, as rosbag2's ``adapt_offer_to_recorded_offers``.

    The recorded publishers' profile if they all agree on the policies that decide
    compatibility (reliability, durability, deadline, liveliness), else rosbag2's default
    (reliable, volatile, keep-last 10); keep-last depth at least :data:`PLAYBACK_DEPTH`
    (:data:`PLAYBACK_DEPTH_LATCHED` if latched).
    """
    profiles = topic.metadata.offered_qos_profiles.profiles

    def key(p: QosProfile) -> tuple[Any, ...]:
        return (p.reliability, p.durability, p.deadline_ns, p.liveliness,
                p.liveliness_lease_duration_ns)

    if not profiles or any(key(p) != key(profiles[0]) for p in profiles):
        return qos_from_profile(QosProfile())
    # The graph reports no depth (0), so the recorded depth says little.
    latched = profiles[0].durability == "transient_local"
    depth = PLAYBACK_DEPTH_LATCHED if latched else PLAYBACK_DEPTH
    return qos_from_profile(profiles[0], depth=max(profiles[0].depth, depth))


def decode_messages(reader: BagReader, topics: Iterable[str],
                    send_order: Iterable[str] = ()) -> dict[str, list[tuple[int, Any]]]:
    """Deserialise every message of ``topics`` (each must be in the bag) in one pass.

    Returns topic → ``[(log time in ns, message), …]`` in log-time order; every topic asked for
    is a key, an empty list if it has no message. The topics in ``send_order`` are in publish-time
    order instead (ties in log order): a sample the transport lost and resent is logged when it
    arrives, after newer ones, but keeps the time its publisher sent it at, so a topic without a
    stamp is back in the order it was sent. :class:`BagError` if a type is not installed or a
    message does not decode, naming the topic.
    """
    names = list(dict.fromkeys(topics))
    classes = {name: message_class(reader.topic(name).type) for name in names}
    decoded: dict[str, list[tuple[int, Any]]] = {name: [] for name in names}
    sent: dict[str, list[int]] = {name: [] for name in send_order if name in decoded}
    if not names:
        return decoded
    for message in reader.messages(names):
        try:
            value = deserialize_message(message.data, classes[message.topic])
        except Exception as exc:  # rclpy raises bare errors for bad CDR
            raise BagError(f"{reader.path}: a message on {message.topic} does not decode: "
                           f"{exc}") from None
        decoded[message.topic].append((message.log_time_ns, value))
        if message.topic in sent:
            sent[message.topic].append(message.publish_time_ns)
    for name, publish_times in sent.items():
        order = sorted(range(len(publish_times)), key=publish_times.__getitem__)
        decoded[name] = [decoded[name][i] for i in order]
    return decoded


__all__ = [
    "PLAYBACK_DEPTH",
    "PLAYBACK_DEPTH_LATCHED",
    "decode_messages",
    "message_class",
    "playback_qos",
    "policy_name",
    "profile_from_qos",
    "qos_from_profile",
    "subscription_qos",
]
