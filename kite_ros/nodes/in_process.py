"""In-process delivery between the nodes of one process (``kite-suite``); rclpy has none.

- What rclcpp's intra-process communication does. A :class:`Bus` is made by
  ``run_nodes(..., in_process_delivery=True)`` before the nodes are built;
  :class:`~kite_ros.nodes.common.KiteNode` registers its volatile publishers and its
  subscriptions on it (:func:`current`).
- A publish on the bus hands the message object to the in-process subscriptions of the topic
  (type and QoS compatible): queued, run by the process's spin loop (:meth:`Bus.drain`) before
  its next DDS event, in publish order, as DDS gives them in lockstep. A message that its
  publisher refills and publishes again before it was delivered goes out as a copy of what was
  published (its CDR bytes deserialised).
- Recorders tap a topic (:meth:`Bus.tap`): each publish hands them the CDR bytes
  (:func:`cdr_bytes`, once) instead of a DDS take. Their DDS reader stays, for the graph and
  for outside publishers, and drops what came from the bus's publishers
  (:meth:`Bus.from_bus`).
- The topics still go out on DDS when a reader outside the bus is matched (the publisher's
  match count less the in-process readers). The in-process readers then get a copy from DDS
  too, which they drop while the topic has no publisher outside the bus. When it has one (a
  user's command beside the controller's), the bus leaves them to DDS for that topic while an
  outside reader is matched, so that they get each message once.
- Transient-local (latched) publishers stay on DDS: a late reader gets the last sample there.
"""

from __future__ import annotations

import functools
import importlib
import operator
import struct
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message, serialize_message
from rosidl_parser import definition

__all__ = ["Bus", "current"]

Tap = Callable[[bytes, int], None]
"""A recorder's intake: the CDR bytes of a message and its publish time (ns, wall clock)."""


_PRIMITIVE_FORMAT = {"boolean": "?", "int8": "b", "uint8": "B", "int16": "h", "uint16": "H",
                     "int32": "i", "uint32": "I", "int64": "q", "uint64": "Q", "float": "f",
                     "double": "d"}
"""struct codes of the primitives in CDR (XCDR1, little endian), each aligned to its size; octet
and char (bytes and str in Python), wchar and long double: none (taken from DDS instead)."""
_HEADER = b"\x00\x01\x00\x00"
"""The encapsulation header: CDR, little endian, no options (``serialize_message``'s)."""
_COUNT = struct.Struct("<I")

Encoder = Callable[[Any, bytearray], None]
"""Appends a value's CDR to a body, aligned relative to the body's start."""


def _pad(out: bytearray, n: int) -> None:
    pad = -len(out) % n
    if pad:
        out += bytes(pad)


def _type_encoder(kind: Any) -> Encoder:
    """The CDR encoder of a value of the rosidl type ``kind``; ValueError for the types above."""
    if isinstance(kind, definition.BasicType):
        if kind.typename not in _PRIMITIVE_FORMAT:
            raise ValueError(f"no CDR encoding for {kind.typename}")
        primitive = struct.Struct("<" + _PRIMITIVE_FORMAT[kind.typename])
        n, pack = primitive.size, primitive.pack

        def one(value: Any, out: bytearray) -> None:
            _pad(out, n)
            out += pack(value)

        return one
    if isinstance(kind, (definition.UnboundedString, definition.BoundedString)):
        def string(value: str, out: bytearray) -> None:
            data = value.encode("utf-8")
            _pad(out, 4)
            out += _COUNT.pack(len(data) + 1)
            out += data
            out.append(0)

        return string
    if isinstance(kind, definition.NamespacedType):
        return _message_encoder(_message_class(kind))
    if isinstance(kind, definition.AbstractNestedType):
        element = kind.value_type
        counted = isinstance(kind, definition.AbstractSequence)
        if isinstance(element, definition.BasicType):
            _type_encoder(element)  # refuses those without
            code = _PRIMITIVE_FORMAT[element.typename]
            n = struct.calcsize(code)

            def primitives(value: Any, out: bytearray) -> None:
                if counted:
                    _pad(out, 4)
                    out += _COUNT.pack(len(value))
                if len(value):  # an empty one is not aligned
                    _pad(out, n)
                    out += struct.pack(f"<{len(value)}{code}", *value)

            return primitives
        each = _type_encoder(element)

        def elements(value: Any, out: bytearray) -> None:
            if counted:
                _pad(out, 4)
                out += _COUNT.pack(len(value))
            for item in value:
                each(item, out)

        return elements
    raise ValueError(f"no CDR encoding for {kind}")


def _message_class(kind: Any) -> Any:
    """The Python class of the rosidl ``NamespacedType`` ``kind``."""
    return getattr(importlib.import_module(".".join(kind.namespaces)), kind.name)


def _leaves(msg_type: Any, prefix: str = "") -> list[tuple[str, Any]]:
    """The message's fields in CDR order, nested messages flattened: (dotted path, type)."""
    out: list[tuple[str, Any]] = []
    for name, kind in zip(msg_type.__slots__, msg_type.SLOT_TYPES):
        path = prefix + name.removeprefix("_")
        if isinstance(kind, definition.NamespacedType):
            out += _leaves(_message_class(kind), path + ".")
        else:
            out.append((path, kind))
    return out


def _block_encoder(leaves: list[tuple[str, str]]) -> Encoder:
    """Consecutive primitives (dotted path, struct code) as one ``struct`` pack.

    The padding between them depends on where the block starts: one format for each start
    offset modulo 8 (every alignment divides 8), taken by the body's length.
    """
    formats = []
    for start in range(8):
        offset, codes = start, "<"
        for _, code in leaves:
            n = struct.calcsize(code)
            pad = -offset % n
            codes += "x" * pad + code
            offset += pad + n
        formats.append(struct.Struct(codes).pack)
    get = operator.attrgetter(*(path for path, _ in leaves))
    if len(leaves) == 1:
        def one(value: Any, out: bytearray) -> None:
            out += formats[len(out) % 8](get(value))

        return one

    def block(value: Any, out: bytearray) -> None:
        out += formats[len(out) % 8](*get(value))

    return block


def _field_encoder(path: str, encode: Encoder) -> Encoder:
    """The encoder of the field at ``path`` (dotted) of a message."""
    get = operator.attrgetter(path)

    def field(value: Any, out: bytearray) -> None:
        encode(get(value), out)

    return field


@functools.cache
def _message_encoder(msg_type: Any) -> Encoder:
    """The CDR encoder of a message: runs of primitives packed at once, the rest one by one.

    ValueError for a message without fields (std_msgs/Empty: DDS sends a placeholder byte).
    """
    if not msg_type.SLOT_TYPES:
        raise ValueError(f"no CDR encoding for {msg_type.__name__}, a message without fields")
    parts: list[Encoder] = []
    run: list[tuple[str, str]] = []
    for path, kind in _leaves(msg_type):
        if isinstance(kind, definition.BasicType):
            _type_encoder(kind)  # refuses those without
            run.append((path, _PRIMITIVE_FORMAT[kind.typename]))
            continue
        if run:
            parts.append(_block_encoder(run))
            run = []
        parts.append(_field_encoder(path, _type_encoder(kind)))
    if run:
        parts.append(_block_encoder(run))

    def message(value: Any, out: bytearray) -> None:
        for encode in parts:
            encode(value, out)

    return message


@functools.cache
def _encodable(msg_type: Any) -> bool:
    """Whether :func:`cdr_bytes` encodes ``msg_type`` (else ``serialize_message`` copies it)."""
    try:
        _message_encoder(msg_type)
    except ValueError:
        return False
    return True


def cdr_bytes(msg: Any) -> bytes:
    """``msg``'s CDR bytes as a recorder process gets them from DDS.

    The 4 header bytes and the body, its alignment padding zeros, then zeros up to a multiple
    of 4 bytes (an RTPS DATA submessage carries the payload padded so; a reader in the
    publisher's own process gets it unpadded). Encoded here, in Python, with :mod:`struct`:
    ``serialize_message`` took 36-41 µs a message (Float64, JointState) against a few here,
    at 17 topics a lockstep tick; its buffer is also as long as the type support's estimate,
    which exceeds the body where a sequence of 8-byte elements is empty (a JointState without
    efforts: 8 bytes more, which rosbags refuses), and its padding is what the allocation had.
    ValueError for a type with a field of the kinds :data:`_PRIMITIVE_FORMAT` leaves out.
    """
    msg_type: Any = type(msg)
    body = bytearray()
    _message_encoder(msg_type)(msg, body)
    _pad(body, 4)
    return _HEADER + body


def _matches(publisher: QoSProfile, subscription: QoSProfile) -> bool:
    """Whether DDS would match the two QoS (reliability and durability, the ones that differ)."""
    if (subscription.reliability == ReliabilityPolicy.RELIABLE
            and publisher.reliability != ReliabilityPolicy.RELIABLE):
        return False
    return not (subscription.durability == DurabilityPolicy.TRANSIENT_LOCAL
                and publisher.durability != DurabilityPolicy.TRANSIENT_LOCAL)


@dataclass(frozen=True)
class _Reader:
    """An in-process DDS reader of a topic: a subscription delivered by the bus, or a tap."""

    subscription: Any
    msg_type: type
    qos: QoSProfile
    callback: Callable[[Any], None] | None = None
    tap: Tap | None = None


@dataclass
class _Sender:
    """A bus publisher's state: the last object published and how often it was published."""

    node: Any
    publisher: Any
    publish_dds: Callable[[Any], None]
    last: Any = None
    count: int = 0
    readers: tuple[_Reader, ...] | None = None  # the topic's readers when ``matched`` was made
    matched: tuple[int, list[Tap], list[Callable[[Any], None]]] = (0, [], [])


class Bus:
    """The in-process topics of one process; see the module docstring."""

    def __init__(self) -> None:
        self._readers: dict[str, tuple[_Reader, ...]] = {}
        self._senders: dict[tuple[str, str, str], _Sender] = {}  # (namespace, node, topic)
        self._queue: deque[tuple[Callable[[Any], None], Any, bytes | None, _Sender, int]] = \
            deque()
        self._from_bus: dict[bytes, bool] = {}

    # Registration (the nodes' create_* and destroy_*) -----------------------------------------

    def add_publisher(self, node: Any, publisher: Any) -> None:
        """Put a volatile ``publisher`` of ``node`` on the bus (its ``publish`` replaced)."""
        if publisher.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL:
            return
        topic = publisher.topic_name
        sender = _Sender(node, publisher, publisher.publish)
        self._senders[(node.get_namespace(), node.get_name(), topic)] = sender
        publisher.publish = lambda msg: self._publish(sender, topic, msg)

    def add_subscription(self, node: Any, subscription: Any) -> None:
        """Deliver the bus's messages on the subscription's topic to its callback too.

        Its DDS reader then drops what it gets while the topic has no publisher outside the
        bus: copies of what the bus delivered (a publisher with an outside reader sends on DDS
        too).
        """
        callback, topic = subscription.callback, subscription.topic_name

        def from_dds(msg: Any) -> None:
            if self.outside_publishers(node, topic):
                callback(msg)

        self._add(_Reader(subscription, subscription.msg_type, subscription.qos_profile,
                          callback=callback))
        subscription.callback = from_dds

    def tap(self, subscription: Any, tap: Tap) -> bool:
        """A recorder's raw ``subscription``: the bus's messages go to ``tap`` as CDR bytes.

        False (and no tap) for a type whose CDR bytes :func:`cdr_bytes` cannot make (wide
        characters): the subscription then takes them from DDS.
        """
        if not _encodable(subscription.msg_type):
            return False
        self._add(_Reader(subscription, subscription.msg_type, subscription.qos_profile,
                          tap=tap))
        return True

    def _add(self, reader: _Reader) -> None:
        topic = reader.subscription.topic_name
        # A new tuple: a recorder registers from its own thread while the loop publishes.
        self._readers[topic] = (*self._readers.get(topic, ()), reader)

    def remove_subscription(self, subscription: Any) -> None:
        """Forget ``subscription`` (before the node destroys it)."""
        for topic, readers in list(self._readers.items()):
            kept = tuple(r for r in readers if r.subscription is not subscription)
            if len(kept) != len(readers):
                self._readers[topic] = kept

    def on_bus(self, namespace: str, node: str, topic: str) -> bool:
        """Whether node ``namespace``/``node`` publishes ``topic`` on the bus."""
        return (namespace, node, topic) in self._senders

    def publishers_of(self, topic: str) -> int:
        """How many of the bus's publishers publish ``topic``."""
        return sum(key[2] == topic for key in self._senders)

    def outside_publishers(self, node: Any, topic: str) -> bool:
        """Whether ``node``'s graph shows a publisher of ``topic`` that is not on the bus.

        A latched publisher of this process is one (it stays on DDS).
        """
        return bool(node.count_publishers(topic) > self.publishers_of(topic))

    def from_bus(self, node: Any, topic: str, gid: bytes) -> bool:
        """Whether a message a DDS reader of ``node`` got on ``topic`` came from a bus publisher.

        ``gid``: the writer's, from the message info; looked up in the graph once per writer.
        """
        known = self._from_bus.get(gid)
        if known is None:
            for info in node.get_publishers_info_by_topic(topic):
                self._from_bus[bytes(info.endpoint_gid)] = self.on_bus(
                    info.node_namespace, info.node_name, topic)
            known = self._from_bus.get(gid)
        return bool(known)

    # Delivery ------------------------------------------------------------------------------

    @property
    def pending(self) -> int:
        """Messages queued for in-process subscriptions."""
        return len(self._queue)

    def drain(self) -> None:
        """Run the queued deliveries, in order, with those they queue in turn."""
        queue = self._queue
        while queue:
            callback, msg, data, sender, count = queue.popleft()
            if sender.last is msg and sender.count != count:
                assert data is not None
                msg = deserialize_message(data, type(msg))  # refilled since: what was sent
            callback(msg)

    def _publish(self, sender: _Sender, topic: str, msg: Any) -> None:
        publisher = sender.publisher
        readers = self._readers.get(topic, ())
        if readers is not sender.readers:
            matched = [r for r in readers if r.msg_type is publisher.msg_type
                       and _matches(publisher.qos_profile, r.qos)]
            sender.readers = readers
            sender.matched = (len(matched), [r.tap for r in matched if r.tap is not None],
                              [r.callback for r in matched if r.callback is not None])
        in_process, taps, subscribers = sender.matched
        on_dds = publisher.get_subscription_count() > in_process  # an outside reader
        if on_dds and subscribers and self.outside_publishers(sender.node, topic):
            subscribers = []  # their readers take it from DDS with the outside publisher's
        raw = isinstance(msg, bytes)
        data = msg if raw else None
        if data is None and (taps or subscribers):
            kind: Any = type(msg)
            data = cdr_bytes(msg) if taps or _encodable(kind) else serialize_message(msg)
        if taps:
            assert data is not None
            now_ns = time.time_ns()
            for tap in taps:
                tap(data, now_ns)
        if on_dds:
            sender.publish_dds(msg)
        if subscribers:
            assert data is not None
            if raw:
                msg = deserialize_message(data, publisher.msg_type)
            sender.count += 1
            sender.last = msg
            for callback in subscribers:
                self._queue.append((callback, msg, data, sender, sender.count))


_CURRENT: Bus | None = None


def current() -> Bus | None:
    """The bus of this process's nodes, if ``run_nodes`` made one."""
    return _CURRENT


def install(bus: Bus | None) -> None:
    """Make ``bus`` the one the nodes built from now on register on (None: none)."""
    global _CURRENT
    _CURRENT = bus
