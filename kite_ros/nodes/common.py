"""What every kite_ros node shares: QoS, parameter and topic tables, refusals, usage, main.

- A node module has a ``PARAMETERS: dict[str, Param]`` and a ``TOPICS: dict[str, Topic]`` table;
  its ``--help``, the README's parameter reference (:mod:`kite_ros.nodes.reference`) and its
  declarations all come from them.
- :class:`KiteNode` refuses live parameter changes with a reason naming the parameter.
- :func:`declare_parameters` refuses unknown overrides (``-p``, ``--params-file``) and wrong
  types at start-up; :func:`run_node` turns that into one error line and exit code 2.

A node module keeps to this shape (the ros2/examples and turtlesim one)::

    PARAMETERS = {"rate_hz": Param(20.0, "publish rate", "Hz", (0.1, 1000.0))}
    TOPICS = {"wind": Topic("publishes", Vector3Stamped, "the measured wind", "m/s")}

    class WindNode(KiteNode):
        def __init__(self):
            super().__init__("wind")
            declare_parameters(self, PARAMETERS)
            config = bind_parameters(self, build_config, self._apply)  # refuses bad values
            self._wind = create_publisher(self, TOPICS, "wind")
            ...

    def main(args=None):
        return run_node(WindNode, args, PARAMETERS, TOPICS)
"""

from __future__ import annotations

import difflib
import faulthandler
import inspect
import math
import sys
import threading
import time
import traceback
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any, Literal, TypeVar

import rclpy
from rcl_interfaces.msg import (
    FloatingPointRange,
    IntegerRange,
    ParameterDescriptor,
    SetParametersResult,
)
from rclpy.duration import Duration
from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
from rclpy.exceptions import InvalidParameterTypeException, ParameterException
from rclpy.executors import Executor, ExternalShutdownException, SingleThreadedExecutor
from rclpy.experimental import EventsExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions
from rclpy.subscription import Subscription

from kite_ros.nodes import in_process, signals
from kite_ros.parameter_fields import parameter_default
from kite_ros.ros_env import apply_loopback_defaults, bounded_teardown

T = TypeVar("T")

EXIT_OK = 0
EXIT_BAD_PARAMETER = 2
"""Exit code of a node whose parameters are refused at start-up."""


#: History of the data topics (keep-last, samples). A reliable writer can resend only what its
#: history still holds: in lockstep at 11x a 20-50 Hz topic is written at 220-550 Hz of wall
#: time, so keep-last 10 held 20-45 ms, less than the 0.1 s heartbeat of the network profiles,
#: and a burst the transport dropped under load (8 samples, seen in CI) was lost for good.
#: 100 samples hold 0.2-0.45 s at 11x and 5 s at 20 Hz of real time.
DATA_DEPTH = 100


def topic_qos(*, clock: bool = False, latched: bool = False) -> QoSProfile:
    """QoS of the suite's topics.

    Data topics are reliable, volatile, keep-last :data:`DATA_DEPTH` (a late subscriber gets no
    history, a slow one loses the oldest samples first). ``clock=True`` gives what a ``/clock``
    subscription needs, rclcpp's ``ClockQoS``: best effort, keep-last 1, so that a time source
    never queues stale time and matches any clock publisher (this suite's publish with
    :func:`clock_writer_qos`).
    ``latched=True``: reliable, transient-local, keep-last 1, as ``/map`` or
    ``/robot_description``: a subscriber that comes late still gets the last sample (publisher
    and subscription must both be latched to match).
    """
    if clock:
        return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                          reliability=ReliabilityPolicy.BEST_EFFORT,
                          durability=DurabilityPolicy.VOLATILE)
    if latched:
        return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                          reliability=ReliabilityPolicy.RELIABLE,
                          durability=DurabilityPolicy.TRANSIENT_LOCAL)
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=DATA_DEPTH,
                      reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)


def clock_writer_qos() -> QoSProfile:
    """QoS of a ``/clock`` publisher: reliable, volatile, keep-last :data:`DATA_DEPTH`.

    Every ``/clock`` subscription (``topic_qos(clock=True)``, best effort, keep-last 1: a time
    source) matches it and still gets only the newest time, while a reliable reader (a recorder
    mirroring the offer, as rosbag2's does) gets every tick repaired as on the data topics.
    With rclcpp's best-effort ``ClockQoS`` on the writer too, a recorder under load lost ticks
    in bursts (a lockstep run at load 5-6: 445 of 601 ticks in the bag, every data topic whole).
    """
    return topic_qos()


def unmatched_subscriptions(node: Node, writers: Iterable[Any],
                            expected: Mapping[str, int] | None = None) -> int:
    """Subscriptions on the writers' topics that they have not matched yet.

    Per writer, those its node's graph shows, or ``expected[topic]`` (another node's count: an
    orchestrator's graph may show a subscription before this node's does) if more. A
    subscription appears in the graph before a writer has matched it, and a volatile writer's
    samples before the match are lost to it: a lockstep start waits for this to be 0 (graph
    queries: call it before the start, not every period).
    """
    expected = expected or {}
    return sum(max(0, node.count_subscribers(w.topic_name) - w.get_subscription_count(),
                   expected.get(w.topic_name, 0) - w.get_subscription_count())
               for w in writers)


QosKind = Literal["data", "clock", "latched", "adapted"]
"""A topic's QoS: :func:`topic_qos`'s three, or ``adapted`` (chosen per topic at run time)."""


@dataclass(frozen=True)
class Topic:
    """One row of a node's topic table (``TOPICS``, keyed by the topic name as the node uses it).

    Attributes
    ----------
    direction
        ``publishes``, ``subscribes`` or ``serves`` (a service).
    msg_type
        The message (or service) class, its ``pkg/msg/Name`` where the class may be missing, or
        None for topics found at run time (the recorder's, the player's).
    description
        What it carries.
    unit
        Units of its fields (SI, radians).
    qos
        ``data``, ``clock`` or ``latched`` (:func:`topic_qos`), or ``adapted``.
    when
        The condition under which the node has it (empty: always).

    """

    direction: Literal["publishes", "subscribes", "serves"]
    msg_type: type | str | None
    description: str
    unit: str = ""
    qos: QosKind = "data"
    when: str = ""

    @property
    def type_name(self) -> str:
        """``pkg/msg/Name`` (``pkg/srv/Name`` for a service); ``any`` for run-time topics."""
        if self.msg_type is None:
            return "any"
        if isinstance(self.msg_type, str):
            return self.msg_type
        package, kind = self.msg_type.__module__.split(".")[:2]
        return f"{package}/{kind}/{self.msg_type.__name__}"

    def profile(self) -> QoSProfile:
        """The QoS profile of a ``data``, ``clock`` or ``latched`` topic.

        A ``clock`` publisher is :func:`clock_writer_qos`'s, a ``clock`` subscription rclcpp's
        ``ClockQoS`` (:func:`topic_qos`).
        """
        if self.qos == "adapted":
            raise ValueError("an adapted QoS is chosen at run time")
        if self.qos == "clock" and self.direction == "publishes":
            return clock_writer_qos()
        return topic_qos(clock=self.qos == "clock", latched=self.qos == "latched")


def create_publisher(node: Node, topics: Mapping[str, Topic], name: str) -> Any:
    """A publisher for row ``name`` of ``topics``, with its type and QoS."""
    row = topics[name]
    assert row.direction == "publishes" and isinstance(row.msg_type, type), name
    return node.create_publisher(row.msg_type, name, row.profile())


def create_subscription(node: Node, topics: Mapping[str, Topic], name: str,
                        callback: Callable[[Any], None], qos: QoSProfile | None = None) -> Any:
    """A subscription to row ``name`` of ``topics``, with its type and QoS (or ``qos``)."""
    row = topics[name]
    assert row.direction == "subscribes" and isinstance(row.msg_type, type), name
    return node.create_subscription(row.msg_type, name, callback, qos or row.profile())


def descriptor(description: str, unit: str = "", lo: float | None = None,
               hi: float | None = None, *, read_only: bool = False) -> ParameterDescriptor:
    """Build a parameter descriptor with the unit in its description and an inclusive range.

    Integer bounds give an ``IntegerRange``, float bounds a ``FloatingPointRange`` (rclpy then
    refuses out-of-range values and NaN by itself); no bounds, no range (strings, booleans).
    """
    text = f"{description} [{unit}]" if unit else description
    result = ParameterDescriptor(description=text, read_only=read_only)
    if lo is None and hi is None:
        return result
    if lo is None or hi is None:
        raise ValueError("descriptor needs both bounds or neither")
    if isinstance(lo, int) and isinstance(hi, int):
        result.integer_range = [IntegerRange(from_value=lo, to_value=hi, step=0)]
    else:
        result.floating_point_range = [FloatingPointRange(from_value=float(lo),
                                                          to_value=float(hi), step=0.0)]
    return result


@dataclass(frozen=True)
class Param:
    """One row of a node's parameter table.

    Attributes
    ----------
    default
        The default value, or a ``Parameter.Type`` for a parameter with no value by default.
    description
        What it sets, for the descriptor and the node's usage.
    unit
        Its unit (``deg`` only where a person types it, and then in the name too).
    range
        Inclusive (lo, hi), or None (strings, booleans, arrays).
    read_only
        Fixed at start-up (a live change is refused).

    """

    default: Any
    description: str
    unit: str = ""
    range: tuple[float, float] | None = None
    read_only: bool = False

    def descriptor(self) -> ParameterDescriptor:
        """The ROS descriptor of this row."""
        lo, hi = self.range if self.range is not None else (None, None)
        return descriptor(self.description, self.unit, lo, hi, read_only=self.read_only)

    @property
    def type(self) -> Parameter.Type:
        """The parameter's ROS type (from the default, or the default itself if it is a type)."""
        if isinstance(self.default, Parameter.Type):
            return self.default
        return Parameter.Type.from_parameter_value(self.default)


def field_parameters(cls: type, *, read_only: bool = False) -> dict[str, Param]:
    """One row per field of the dataclass ``cls``, from its field metadata.

    The metadata is :func:`kite_ros.parameter_fields.parameter`'s: name, description, unit,
    range; the default is given in the parameter's unit.
    """
    return {f.metadata["parameter"]: Param(parameter_default(f), f.metadata["description"],
                                           f.metadata["unit"], f.metadata["range"],
                                           read_only=read_only)
            for f in fields(cls)}


class ParameterError(ValueError):
    """A parameter value a node refuses; the message names the parameter."""


def type_name(kind: Parameter.Type | int) -> str:
    """A person's name of a parameter type: ``double``, ``integer``, ``string[]``, ..."""
    name = Parameter.Type(kind).name.lower()
    return name.removesuffix("_array") + "[]" if name.endswith("_array") else name


def _type_refusal(name: str, value: Any, expected: Parameter.Type | int) -> str:
    given = Parameter.Type.from_parameter_value(value)
    hint = ""
    if Parameter.Type(expected) == Parameter.Type.DOUBLE and given == Parameter.Type.INTEGER:
        hint = f" (write {float(value)!r})"
    return (f"{name} must be of type {type_name(expected)}, got {type_name(given)} "
            f"{value!r}{hint}")


def _unknown_refusal(name: str, known: Sequence[str]) -> str:
    closest = difflib.get_close_matches(name, known, n=1, cutoff=0.0)
    suggestion = f" (did you mean '{closest[0]}'?)" if closest else ""
    return f"unknown parameter '{name}'{suggestion}"


class KiteNode(Node):
    """An rclpy node whose refusals of live parameter changes name the parameter and the reason.

    rclpy's own refusals, through the ``set_parameters`` services, say "Wrong parameter type,
    expected ... got ..." without the name, and "undeclared parameter(s): []" (its generator is
    consumed before the list is built). Both services call :meth:`set_parameters_atomically`,
    so the checks go there, before rclpy's.

    Its publishers and subscriptions watch no QoS events unless asked (``event_callbacks``):
    rclpy's default handlers (incompatible QoS and type, logged) are two waitables per endpoint,
    and the Python executor walks every waitable on every wake-up. For the simulator's 16
    publishers that was half the CPU of each wake-up (652 → 311 µs measured); the peer's own
    handlers (rclpy's and rclcpp's defaults) still report a mismatch.
    """

    def now_ns(self) -> int:
        """The node's clock now (ns; sim time with ``use_sim_time``)."""
        return int(self.get_clock().now().nanoseconds)

    def create_publisher(self, *args: Any, **kwargs: Any) -> Any:  # type: ignore[override]
        """:meth:`rclpy.node.Node.create_publisher`, without default event handlers.

        On the process's in-process bus, if it has one (:mod:`kite_ros.nodes.in_process`).
        """
        kwargs.setdefault("event_callbacks", PublisherEventCallbacks(use_default_callbacks=False))
        publisher = super().create_publisher(*args, **kwargs)
        bus = in_process.current()
        if bus is not None:
            bus.add_publisher(self, publisher)
        return publisher

    def create_subscription(self, *args: Any, **kwargs: Any) -> Any:  # type: ignore[override]
        """:meth:`rclpy.node.Node.create_subscription`, without default event handlers.

        Also delivered by the process's in-process bus, if it has one (not a raw one, a
        recorder taps the bus itself; nor one whose callback takes the message info, which
        the bus has not: DDS delivers to it).
        """
        kwargs.setdefault("event_callbacks",
                          SubscriptionEventCallbacks(use_default_callbacks=False))
        subscription = super().create_subscription(*args, **kwargs)
        bus = in_process.current()
        if (bus is not None and not subscription.raw
                and subscription._callback_type == Subscription.CallbackType.MessageOnly):
            bus.add_subscription(self, subscription)
        return subscription

    def destroy_subscription(self, subscription: Any) -> bool:
        """:meth:`rclpy.node.Node.destroy_subscription`, off the in-process bus first."""
        bus = in_process.current()
        if bus is not None:
            bus.remove_subscription(subscription)
        return super().destroy_subscription(subscription)

    def set_parameters_atomically(
            self, parameter_list: list[Parameter[Any]]) -> SetParametersResult:
        """Set ``parameter_list`` all at once; refused with a reason that names the parameter."""
        reason = self._refusal(parameter_list)
        if reason is None:
            result = super().set_parameters_atomically(parameter_list)
            names = [p.name for p in parameter_list]
            if result.successful or any(name in result.reason for name in names):
                return result
            reason = f"{', '.join(names)}: {result.reason}"
        self.get_logger().warning(f"refused parameter change: {reason}")
        return SetParametersResult(successful=False, reason=reason)

    def _refusal(self, parameter_list: list[Parameter[Any]]) -> str | None:
        for parameter in parameter_list:
            if not self.has_parameter(parameter.name):
                return _unknown_refusal(parameter.name, sorted(self._parameters))
            expected = self.describe_parameter(parameter.name)
            if (not expected.dynamic_typing and parameter.type_ != Parameter.Type.NOT_SET
                    and parameter.type_.value != expected.type):
                return _type_refusal(parameter.name, parameter.value, expected.type)
        return None


def heard(publisher: Any) -> bool:
    """Whether ``publisher`` has a subscriber now (one matched later gets the next message)."""
    return bool(publisher.get_subscription_count())


def log_lines(logger: Any, lines: Sequence[tuple[str, str]], prefix: str = "") -> None:
    """Log a pure module's ``(level, text)`` lines (``info``, ``warning``) after ``prefix``."""
    for level, text in lines:
        if level == "warning":  # one call site per severity: rclpy insists
            logger.warning(prefix + text)
        else:
            logger.info(prefix + text)


def declare_parameters(node: Node, table: Mapping[str, Param]) -> None:
    """Declare a node's parameters from its table, each with its descriptor.

    Refuses, with :class:`ParameterError` naming the parameter, an override (``-p``, a
    ``--params-file`` section for this node or ``/**``) of a parameter the node does not have
    (rclpy ignores those silently), with the closest valid name, and one of the wrong type.
    """
    known = sorted(set(table) | set(node._parameters))
    for name in node._parameter_overrides:
        if name not in known:
            raise ParameterError(_unknown_refusal(name, known))
    for name, row in table.items():
        try:
            node.declare_parameter(name, row.default, row.descriptor())
        except InvalidParameterTypeException:
            if name not in node._parameter_overrides:
                raise  # the table's own default does not fit its type: a bug, not user input
            given = node._parameter_overrides[name].value
            raise ParameterError(_type_refusal(name, given, row.type)) from None


def bind_parameters(node: Node, build: Callable[[Mapping[str, Any]], T],
                    apply: Callable[[T], None]) -> T:
    """Validate ``node``'s parameters now and on every later change.

    ``build`` gets every declared parameter's value by name (``None`` for a parameter declared
    with a type but no value) and returns what the node runs on, or raises :class:`ValueError`
    whose message names the offending parameter. Now, a refusal raises :class:`ParameterError`
    (``run_node`` turns it into a clear message and a non-zero exit). Later, a ``set_parameters``
    request that ``build`` refuses fails with that message as its reason and changes nothing; an
    accepted one calls ``apply`` with the new result once the values are stored.

    Returns
    -------
    The result of ``build`` on the start-up values.

    """

    def current() -> dict[str, Any]:
        return {name: parameter.value
                for name, parameter in node.get_parameters_by_prefix("").items()}

    try:
        config = build(current())
    except ValueError as error:
        raise ParameterError(f"invalid parameter: {error}") from None

    accepted: list[T] = []

    def on_set(parameters: list[Parameter[Any]]) -> SetParametersResult:
        values = current()
        values.update({parameter.name: parameter.value for parameter in parameters})
        try:
            candidate = build(values)
        except ValueError as error:
            node.get_logger().warning(f"refused parameter change: {error}")
            return SetParametersResult(successful=False, reason=str(error))
        accepted[:] = [candidate]
        return SetParametersResult(successful=True)

    def post_set(_parameters: list[Parameter[Any]]) -> None:
        if accepted:
            apply(accepted.pop())

    node.add_on_set_parameters_callback(on_set)
    node.add_post_set_parameters_callback(post_set)
    return config


class InputCheck:
    """Finite/range check of the fields of incoming messages on one topic.

    A callback asks ``check.accept({"vector.x": msg.vector.x, ...})`` and drops the message when
    it returns False; refusals are logged as warnings at most once per ``period_s``, with a count
    of those suppressed, so a stream of bad data neither crashes the node nor floods the log.

    Parameters
    ----------
    node : Node
        Node whose logger reports refusals.
    topic : str
        Topic name for the log message.
    ranges : mapping of str to (float, float)
        Inclusive (lo, hi) per field; a field not listed only has to be finite.
    period_s : float
        Least time between two warnings, s.

    """

    def __init__(self, node: Node, topic: str,
                 ranges: Mapping[str, tuple[float, float]] | None = None,
                 period_s: float = 1.0) -> None:
        self._logger = node.get_logger()
        self._topic = topic
        self._ranges = dict(ranges or {})
        self._period_s = period_s
        self._last_warning = -float("inf")
        self._suppressed = 0
        self.rejected = 0
        """Number of messages refused so far."""

    def accept(self, values: Mapping[str, float]) -> bool:
        """Return True if every value is finite and in its range, else log (throttled) and False."""
        problem = None
        for name, value in values.items():
            lo, hi = self._ranges.get(name, (-float("inf"), float("inf")))
            if not math.isfinite(value):
                problem = f"{name} = {value} is not finite"
            elif not lo <= value <= hi:
                problem = f"{name} = {value:g} is outside [{lo:g}, {hi:g}]"
            if problem:
                break
        if problem is None:
            return True
        self.refuse(problem)
        return False

    def refuse(self, problem: str) -> None:
        """Count a message refused for ``problem`` and log it, throttled, with those suppressed."""
        self.rejected += 1
        now = time.monotonic()
        if now - self._last_warning >= self._period_s:
            more = f" ({self._suppressed} more refused since the last warning)" \
                if self._suppressed else ""
            self._logger.warning(f"dropped a message on {self._topic}: {problem}{more}")
            self._last_warning = now
            self._suppressed = 0
        else:
            self._suppressed += 1


# Usage: the tables as text (``--help``) and as Markdown (the README's reference) -----------

PARAMETER_COLUMNS = ("parameter", "type", "unit", "range", "default", "changes", "description")
TOPIC_COLUMNS = ("topic", "direction", "type", "unit", "QoS", "description")


def _value_text(value: Any) -> str:
    if isinstance(value, Parameter.Type):
        return "unset"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return f'"{value}"'
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_value_text(item) for item in value) + "]"
    return repr(value)


def _bound_text(bound: float) -> str:
    return str(bound) if isinstance(bound, int) else f"{bound:g}"


def parameter_rows(table: Mapping[str, Param]) -> list[tuple[str, ...]]:
    """One row of :data:`PARAMETER_COLUMNS` per parameter."""
    return [(name, type_name(row.type), row.unit or "—",
             "—" if row.range is None else
             f"[{_bound_text(row.range[0])}, {_bound_text(row.range[1])}]",
             _value_text(row.default), "read-only" if row.read_only else "live",
             row.description)
            for name, row in table.items()]


def topic_rows(topics: Mapping[str, Topic]) -> list[tuple[str, ...]]:
    """One row of :data:`TOPIC_COLUMNS` per topic."""
    return [(name, row.direction, row.type_name, row.unit or "—",
             "—" if row.direction == "serves" else row.qos,
             row.description + (f" ({row.when})" if row.when else ""))
            for name, row in topics.items()]


def _columns(header: tuple[str, ...], rows: Sequence[tuple[str, ...]]) -> list[str]:
    """A header and rows as text: every cell but the last in aligned columns, the last below."""
    cells = [header[:-1], *(row[:-1] for row in rows)]
    widths = [max(len(row[i]) for row in cells) for i in range(len(header) - 1)]

    def line(row: Sequence[str]) -> str:
        return "  " + "  ".join(cell.ljust(width) for cell, width in zip(row, widths)).rstrip()

    lines = [line(header[:-1])]
    for row in rows:
        lines += [line(row[:-1]), "      " + row[-1]]
    return lines


def summary(node_factory: Callable[[], Node]) -> str:
    """The first line of the node module's docstring."""
    module = inspect.getmodule(node_factory)
    doc = inspect.getdoc(module) if module is not None else None
    return doc.splitlines()[0].replace("``", "") if doc else ""


def usage(program: str, node_factory: Callable[[], Node], parameters: Mapping[str, Param],
          topics: Mapping[str, Topic]) -> str:
    """The node's ``--help``: what it is, its parameters and its topics."""
    lines = [f"usage: {program} [-h] [--ros-args [-p NAME:=VALUE]... [--params-file FILE]... "
             "[-r FROM:=TO]...]", "", summary(node_factory), "",
             "Parameters (set with -p NAME:=VALUE or a --params-file; 'live' ones also with "
             "set_parameters while it runs):"]
    lines += _columns(PARAMETER_COLUMNS, parameter_rows(parameters))
    lines += ["", "Topics and services (relative names follow the namespace, -r __ns:=/kite2; "
              "SI units, radians):"]
    lines += _columns(TOPIC_COLUMNS, topic_rows(topics))
    return "\n".join(lines) + "\n"


def _user_arguments(arguments: Sequence[str]) -> list[str]:
    """The arguments outside ``--ros-args ... [--]``, the ones rclpy leaves to the program."""
    outside, in_ros = [], False
    for argument in arguments:
        if argument == "--ros-args":
            in_ros = True
        elif in_ros and argument == "--":
            in_ros = False
        elif not in_ros:
            outside.append(argument)
    return outside


def run_node(node_factory: Callable[[], Node], args: list[str] | None,
             parameters: Mapping[str, Param], topics: Mapping[str, Topic], *,
             events: bool = False) -> int:
    """Run one node until SIGINT, SIGTERM or an external shutdown; return the exit code.

    ``args`` is the command line with the program name first (``None``: ``sys.argv``). ``-h`` or
    ``--help`` prints :func:`usage` and returns 0 without starting ROS; an argument outside
    ``--ros-args`` is refused with exit code 2.

    Otherwise runs the node with :func:`run_nodes` (``events``: on its ``EventsExecutor``).
    """
    argv = list(sys.argv if args is None else args)
    program = Path(argv[0]).name if argv else _node_name(node_factory)
    extra = _user_arguments(argv[1:])
    # Anywhere: rcl has no --help of its own and would start the node on one inside --ros-args.
    if "-h" in argv[1:] or "--help" in argv[1:]:
        sys.stdout.write(usage(program, node_factory, parameters, topics))
        return EXIT_OK
    if extra:
        sys.stderr.write(f"{program}: unknown argument(s) {' '.join(extra)}; parameters go "
                         f"after --ros-args (see {program} --help)\n")
        return EXIT_BAD_PARAMETER
    return run_nodes([node_factory], argv, events=events)


def run_nodes(node_factories: Sequence[Callable[[], Node]], argv: list[str], *,
              events: bool = False, in_process_delivery: bool = False) -> int:
    """Run nodes in one process on one executor until SIGINT, SIGTERM or an external shutdown.

    The shared part of :func:`run_node` and :mod:`kite_ros.nodes.suite` (composition): sets the
    loopback ROS environment defaults, initialises rclpy with ``argv`` (so ``--ros-args`` work;
    a ``-p node:name:=value`` or a params-file section reaches the node of that name only),
    builds the nodes in the order given, spins them on one ``SingleThreadedExecutor`` and, at
    the end, finishes them (a node's ``finish()``, if it has one: the recorder finalises its bag)
    and destroys them, each in the reverse order (a recorder built first goes last), the
    teardown bounded in time (:func:`kite_ros.ros_env.bounded_teardown`).
    SIGINT and SIGTERM end it cleanly with 0 and no traceback, through the project's own
    handlers (:mod:`kite_ros.nodes.signals`; rclpy's are off): the spin returns, the nodes are
    destroyed, then the context is shut down; signals during that are logged and ignored.
    ``events``: rclpy's ``EventsExecutor`` instead (its C++ queue of events rebuilds no wait set
    per wake-up, a Python walk over every endpoint: the fleet nodes' N kites' endpoints made
    that most of their CPU, and it halves the single loop's round trip). Spun in the same
    ``spin_once`` loop, where it idles (0.3–0.5 % of a core measured, against 0.9–1.6 %); its
    own ``spin()`` busy-loops here. It takes no guard conditions, so a node that waits on
    graph events (the recorder) cannot use it: with ``events``, a node whose class sets
    ``GUARD_CONDITIONS`` true is spun by a ``SingleThreadedExecutor`` of its own on a second
    thread (:func:`kite_ros.nodes.signals.spin` there too), the others by the
    ``EventsExecutor`` (``kite-suite``: the recorder's walk over its own endpoints only, not
    over every node's, at every wake-up of any of them). A node
    that called :func:`~kite_ros.nodes.signals.request_stop` makes it exit with the code it
    gave. Parameters refused at start-up are logged as one error line, naming the node, and give
    :data:`EXIT_BAD_PARAMETER`. ``in_process_delivery``: the nodes deliver to each other through an
    in-process bus (:mod:`kite_ros.nodes.in_process`), drained between two waits of the spin.
    """
    apply_loopback_defaults()
    faulthandler.enable()  # a crash in the middleware leaves its Python stack in the node's log
    signals.STOP.install(_node_name(node_factories[0]) if len(node_factories) == 1 else "suite")
    nodes: list[Node] = []
    executor: Executor | None = None
    side: _SideSpin | None = None
    bus = in_process.Bus() if in_process_delivery else None
    in_process.install(bus)
    try:
        rclpy.init(args=argv, signal_handler_options=SignalHandlerOptions.NO)
        executor = EventsExecutor() if events else SingleThreadedExecutor()
        for factory in node_factories:
            nodes.append(factory())
            if events and getattr(factory, "GUARD_CONDITIONS", False):
                side = side or _SideSpin()
                side.executor.add_node(nodes[-1])
            else:
                executor.add_node(nodes[-1])
        if side is not None:
            side.start()
        signals.spin(executor, bus.drain if bus is not None else None)
    except ExternalShutdownException:
        pass
    except (ParameterError, ParameterException) as error:
        name = _node_name(node_factories[min(len(nodes), len(node_factories) - 1)])
        rclpy.logging.get_logger(name).error(str(error))
        return EXIT_BAD_PARAMETER
    finally:
        if side is not None:
            side.stop()  # before any node goes: its thread may be in a callback
        if executor is not None:
            executor.shutdown(timeout_sec=1.0)
        wait_for_readers(nodes)
        for node in reversed(nodes):
            finish = getattr(node, "finish", None)  # the recorder finalises its bag here
            if finish is not None:
                finish()
        _tear_down(nodes)
        in_process.install(None)
        signals.STOP.ignore()
    return signals.STOP.exit_code


def _tear_down(nodes: Sequence[Node]) -> None:
    """Destroy ``nodes`` in the reverse order, then shut the context down (bounded in time)."""
    with bounded_teardown():
        for node in reversed(nodes):
            node.destroy_node()
        rclpy.try_shutdown()


ACK_TIMEOUT_S = 2.0
"""How long (s) a stopping process waits for its readers to acknowledge what it has published.

A reliable writer repairs what its readers missed (a slow reader's full queue drops samples,
which a NACK then asks for again) only while it exists: a node stopped while the recorder lagged
took the samples of its last moments with it (a recorder stopped 2 s with SIGSTOP while the
wind node published at 1 kHz, then the wind node stopped: the bag ended 2.0 s, then 1.9 s before
the stop; in ``kite-scenario`` at load 8 the lqr run's commands ended 2.3 s of sim time early)."""


def wait_for_readers(nodes: Sequence[Node], timeout: float = ACK_TIMEOUT_S) -> None:
    """Wait until every reader has acknowledged every sample of the nodes' reliable publishers.

    ``timeout`` s at most in all (DDS acknowledgements: the spin need not run); a warning names
    the topics still waiting when the time is up (a reader stopped, or gone unnoticed).
    """
    deadline = time.monotonic() + timeout
    waiting = []
    for node in nodes:
        for publisher in node.publishers:
            if publisher.qos_profile.reliability != ReliabilityPolicy.RELIABLE:
                continue
            remaining = max(0.0, deadline - time.monotonic())
            if not publisher.wait_for_all_acked(Duration(seconds=remaining)):
                waiting.append(publisher.topic_name)
    if waiting:
        nodes[0].get_logger().warning(
            f"stopping with samples not acknowledged by every reader after {timeout:g} s, on "
            f"{', '.join(sorted(set(waiting)))}: a reader stopped or gone; they may be lost")


SIDE_PAUSE_S = 0.0005
"""Pause (s) of the second thread of :func:`run_nodes` after each callback, the GIL let go.

Messages gather meanwhile, so that one wait (a walk over the node's endpoints in Python) and
one callback (the recorder drains its subscription) serve several, and the nodes of the loop
run without the thread taking the interpreter at every message. ``kite-suite`` lockstep with
the recorder, three runs against no pause at load 3.7-5.5: 5.5x -> 10.6x, 5.1x -> 8.0x,
7.6x -> 13.5x; 2 ms was slower than 0.5 ms (8.4x)."""


class _SideSpin:
    """A ``SingleThreadedExecutor`` spun on a thread of its own until the stop request.

    It pauses :data:`SIDE_PAUSE_S` after each callback.

    An exception there (other than an external shutdown) is logged and stops the process
    with exit code 1.
    """

    def __init__(self) -> None:
        self.executor = SingleThreadedExecutor()
        self._thread = threading.Thread(target=self._run, name="guard-condition-nodes",
                                        daemon=True)

    def start(self) -> None:
        self._thread.start()

    def _run(self) -> None:
        try:
            while not signals.STOP.requested and self.executor.context.ok():
                self.executor.spin_once(timeout_sec=signals.POLL_S)
                time.sleep(SIDE_PAUSE_S)
        except ExternalShutdownException:
            pass
        except Exception:  # any failure there: said, and the process stops
            rclpy.logging.get_logger("suite").error(
                f"a node's executor thread failed:\n{traceback.format_exc()}")
            signals.request_stop(1)

    def stop(self) -> None:
        """Ask the thread to end (the stop request), join it, shut its executor down."""
        if self._thread.is_alive():
            signals.STOP.request(0)
            self._thread.join()
        self.executor.shutdown(timeout_sec=1.0)


def _node_name(node_factory: Callable[[], Node]) -> str:
    return str(getattr(node_factory, "NODE_NAME", getattr(node_factory, "__name__", "node")))
