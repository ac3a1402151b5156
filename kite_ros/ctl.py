"""``kite-ctl``: a small ros2cli for the kite suite, built on rclpy (ros2cli is not on PyPI).

- ``kite-ctl setpoint 90``: publish ``altitude_setpoint`` (std_msgs/Float64, m), reliable and
  transient-local, wait until a subscriber has it;
- ``kite-ctl reset [NODE]``: call ``NODE/reset`` (std_srvs/Trigger; NODE ``simulator``);
- ``kite-ctl param list|get|set|dump NODE …``: through the node's rcl_interfaces parameter
  services; ``dump`` prints a params YAML that ``--params-file`` accepts;
- ``kite-ctl topic list [-t] | echo TOPIC [--once | -n N] | hz TOPIC [--window N] [--duration S]``:
  the graph, messages as YAML (type from the graph), the publishing rate.

Names are relative to ``--ns`` (``/`` by default), as for a node started there. ``--timeout S``
bounds every wait for the graph: a node, service, topic or subscriber that is not there within it
is one line on stderr and exit status 1; a usage error is status 2. The process runs in the
loopback-only environment of :mod:`kite_ros.ros_env`.
"""

from __future__ import annotations

import argparse
import difflib
import itertools
import math
import os
import signal
import statistics
import sys
import time
from collections import deque
from collections.abc import Callable, Sequence
from typing import Any

import yaml

from kite_ros.ros_env import apply_loopback_defaults, bounded_teardown

__all__ = ["main"]

SETPOINT_TOPIC = "altitude_setpoint"


class CtlError(Exception):
    """A failure to report as one line and exit status 1."""


class Graph:
    """A hidden rclpy node in a context of its own, spun only while a verb waits."""

    def __init__(self, namespace: str, timeout: float) -> None:
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.signals import SignalHandlerOptions

        self._rclpy = rclpy
        self.timeout = timeout
        self.context = rclpy.Context()
        # Python's own SIGINT handling: Ctrl-C ends `topic echo` as a KeyboardInterrupt.
        rclpy.init(context=self.context, signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node(f"_kite_ctl_{os.getpid()}", namespace=namespace,
                                      context=self.context, enable_rosout=False,
                                      start_parameter_services=False)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        # Ctrl-C is taken between two spins, not inside one: a KeyboardInterrupt raised inside
        # rclpy's executor once left `topic echo` needing SIGTERM after SIGINT (a CI run).
        self.interrupted = False
        signal.signal(signal.SIGINT, self._interrupt)

    def _interrupt(self, _signum: int, _frame: Any) -> None:
        self.interrupted = True

    def spin_once(self, timeout: float) -> None:
        """One spin of ``timeout`` s at most; KeyboardInterrupt after it if Ctrl-C came."""
        self.executor.spin_once(timeout_sec=timeout)
        if self.interrupted:
            raise KeyboardInterrupt

    def close(self) -> None:
        """Destroy the node and shut its context down."""
        self.executor.shutdown(timeout_sec=1.0)
        with bounded_teardown():
            self.node.destroy_node()
            self._rclpy.try_shutdown(context=self.context)

    def spin_until(self, done: Callable[[], bool], timeout: float | None = None) -> bool:
        """Spin until ``done()`` (True) or ``timeout`` s (default ``--timeout``) pass (False)."""
        deadline = time.monotonic() + (self.timeout if timeout is None else timeout)
        while not done():
            left = deadline - time.monotonic()
            if left <= 0:
                return False
            self.spin_once(min(left, 0.05))
        return True

    def result(self, future: Any, what: str) -> Any:
        """The result of a service call, or :class:`CtlError` naming ``what``."""
        if not self.spin_until(future.done):
            raise CtlError(f"{what}: no answer in {self.timeout:g} s")
        response = future.result()
        if response is None:
            raise CtlError(f"{what}: the call failed ({future.exception()})")
        return response

    def node_name(self, name: str) -> str:
        """Fully qualified name of the node ``name`` (relative to the namespace)."""
        if name.startswith("/"):
            return name
        return f"{self.node.get_namespace().rstrip('/')}/{name}"

    def topic_name(self, name: str) -> str:
        """Fully qualified name of the topic ``name``."""
        return self.node.resolve_topic_name(name)

    def publishers(self, topic: str) -> list[Any]:
        """Wait for the publishers of ``topic`` (fully qualified) in the graph; their info."""
        if not self.spin_until(lambda: bool(self.node.get_publishers_info_by_topic(topic))):
            raise CtlError(f"no publisher of {topic} in {self.timeout:g} s")
        return list(self.node.get_publishers_info_by_topic(topic))


def setpoint(graph: Graph, altitude: float) -> str:
    """Publish the altitude setpoint (m) and wait until a subscriber has acknowledged it."""
    from rclpy.duration import Duration
    from std_msgs.msg import Float64

    from kite_ros.nodes.controller import TOPICS

    # The QoS (latched) the controller subscribes with: a late subscriber still gets it.
    publisher = graph.node.create_publisher(Float64, SETPOINT_TOPIC,
                                            TOPICS[SETPOINT_TOPIC].profile())
    topic = publisher.topic_name
    if not graph.spin_until(lambda: publisher.get_subscription_count() > 0):
        raise CtlError(f"no subscriber on {topic} in {graph.timeout:g} s (is the controller "
                       "running, in this namespace and ROS_DOMAIN_ID?)")
    publisher.publish(Float64(data=altitude))
    if not publisher.wait_for_all_acked(Duration(seconds=graph.timeout)):
        raise CtlError(f"{topic}: not acknowledged by its subscribers in {graph.timeout:g} s")
    count = publisher.get_subscription_count()
    return f"{topic}: {altitude:g} m, acknowledged by {count} subscriber{'s' * (count > 1)}"


def reset(graph: Graph, node: str) -> str:
    """Call ``node/reset`` (std_srvs/Trigger)."""
    from std_srvs.srv import Trigger

    service = f"{graph.node_name(node)}/reset"
    client: Any = graph.node.create_client(Trigger, service)
    if not graph.spin_until(client.service_is_ready):
        raise CtlError(f"service {service} not available in {graph.timeout:g} s")
    response = graph.result(client.call_async(Trigger.Request()), service)
    if not response.success:
        raise CtlError(f"{service} refused: {response.message}")
    return f"{service}: {response.message}"


class Parameters:
    """The parameter services of one remote node."""

    def __init__(self, graph: Graph, node: str) -> None:
        from rclpy.parameter_client import AsyncParameterClient

        self.graph = graph
        self.node = graph.node_name(node)
        self.client = AsyncParameterClient(graph.node, self.node)
        if not graph.spin_until(self.client.services_are_ready):
            raise CtlError(f"node {self.node}: its parameter services are not available in "
                           f"{graph.timeout:g} s (is it running, in this namespace and "
                           "ROS_DOMAIN_ID?)")

    def names(self) -> list[str]:
        """Every parameter name, sorted."""
        response = self.graph.result(self.client.list_parameters(),
                                     f"{self.node}/list_parameters")
        return sorted(response.result.names)

    def _unknown(self, name: str) -> CtlError:
        close = difflib.get_close_matches(name, self.names(), n=1)
        hint = f" (did you mean {close[0]}?)" if close else ""
        return CtlError(f"node {self.node} has no parameter {name}{hint}")

    def get(self, names: Sequence[str]) -> dict[str, Any]:
        """Values by name, as Python values, leaving out those declared without a value.

        :class:`CtlError` for an undeclared name (with the closest declared one).
        """
        from rclpy.parameter import parameter_value_to_python

        values = self._values(names)
        if values is None:  # the service answers all or nothing: ask name by name
            known = set(self.names())
            for name in names:
                if name not in known:
                    raise self._unknown(name)
            values = [(self._values([name]) or [None])[0] for name in names]
        return {name: _plain(parameter_value_to_python(value))
                for name, value in zip(names, values) if value is not None}

    def _values(self, names: Sequence[str]) -> list[Any] | None:
        """The ParameterValue of each name; None if one is undeclared or has no value."""
        from rcl_interfaces.msg import ParameterType

        response = self.graph.result(self.client.get_parameters(list(names)),
                                     f"{self.node}/get_parameters")
        values = list(response.values)
        if len(values) != len(names) or any(
                value.type == ParameterType.PARAMETER_NOT_SET for value in values):
            return None
        return values

    def set(self, name: str, text: str) -> str:
        """Set ``name`` from ``text`` (YAML, as ``ros2 param set``), in the declared type."""
        from rcl_interfaces.msg import Parameter as ParameterMsg
        from rcl_interfaces.msg import ParameterType
        from rclpy.parameter import get_parameter_value

        described = self.graph.result(self.client.describe_parameters([name]),
                                      f"{self.node}/describe_parameters").descriptors
        if not described or described[0].type == ParameterType.PARAMETER_NOT_SET:
            raise self._unknown(name)
        value = _as_declared(get_parameter_value(text), described[0].type, text)
        response = self.graph.result(
            self.client.set_parameters([ParameterMsg(name=name, value=value)]),
            f"{self.node}/set_parameters")
        result = response.results[0]
        if not result.successful:
            raise CtlError(f"node {self.node} refused {name} = {text}: {result.reason}")
        return f"{self.node}: {name} = {text}"


def _as_declared(value: Any, declared: int, text: str) -> Any:
    """Convert a guessed value to the declared type where no information is lost.

    ``ros2 param set`` guesses ``90`` as an integer, which a double parameter refuses.
    """
    from rcl_interfaces.msg import ParameterType

    if declared == ParameterType.PARAMETER_DOUBLE and value.type == ParameterType.PARAMETER_INTEGER:
        value.type, value.double_value = declared, float(value.integer_value)
    elif (declared == ParameterType.PARAMETER_DOUBLE_ARRAY
          and value.type == ParameterType.PARAMETER_INTEGER_ARRAY):
        value.type = declared
        value.double_array_value = [float(v) for v in value.integer_array_value]
    elif declared == ParameterType.PARAMETER_STRING and value.type != declared:
        value.type, value.string_value = declared, text
    return value


def _plain(value: Any) -> Any:
    """A message field or parameter value as plain Python, for YAML."""
    if hasattr(value, "get_fields_and_field_types"):
        return {name: _plain(getattr(value, name)) for name in value.get_fields_and_field_types()}
    if hasattr(value, "tolist"):  # array.array and numpy arrays, numpy scalars
        value = value.tolist()
    if isinstance(value, (list, tuple)):
        return [_plain(item) for item in value]
    if isinstance(value, bytes):
        return list(value)
    return value


def param(graph: Graph, args: argparse.Namespace) -> str:
    """``param list|get|set|dump NODE …``."""
    parameters = Parameters(graph, args.node)
    if args.action == "list":
        return "\n".join(f"  {name}" for name in parameters.names())
    if args.action == "get":
        value = parameters.get([args.name])
        if args.name not in value:
            raise CtlError(f"node {parameters.node}: {args.name} is declared without a value")
        return yaml.safe_dump(value[args.name]).removesuffix("...\n").strip()
    if args.action == "set":
        return parameters.set(args.name, args.value)
    values = parameters.get(parameters.names())
    return yaml.safe_dump({parameters.node: {"ros__parameters": values}},
                          default_flow_style=False).rstrip("\n")


def topic_list(graph: Graph, types: bool) -> str:
    """Topics in the graph, once discovery has settled.

    There is no daemon that knows the graph already: wait until another node is discovered and
    the topics have not changed for 1 s (or ``--timeout``, for an empty graph).
    """
    me = (graph.node.get_name(), graph.node.get_namespace())
    seen: list[Any] = []
    changed = time.monotonic()

    def settled() -> bool:
        nonlocal seen, changed
        topics = sorted(graph.node.get_topic_names_and_types())
        if topics != seen:
            seen, changed = topics, time.monotonic()
        others = set(graph.node.get_node_names_and_namespaces()) - {me}
        return bool(others) and time.monotonic() - changed >= 1.0

    graph.spin_until(settled)
    return "\n".join(f"{name} [{', '.join(kinds)}]" if types else name for name, kinds in seen)


def _subscribe(graph: Graph, topic: str, callback: Callable[[Any], None], raw: bool) -> None:
    """Subscribe to ``topic`` with its type from the graph and a QoS every publisher matches."""
    from kite_ros.bag_ros import message_class, profile_from_qos, subscription_qos
    from kite_ros.recording import BagError

    name = graph.topic_name(topic)
    publishers = graph.publishers(name)
    kinds = sorted({info.topic_type for info in publishers})
    if len(kinds) != 1:
        raise CtlError(f"{name} has publishers of several types: {', '.join(kinds)}")
    try:
        kind = message_class(kinds[0])
    except BagError as exc:
        raise CtlError(str(exc)) from exc
    qos = subscription_qos([profile_from_qos(info.qos_profile) for info in publishers], 100)
    graph.node.create_subscription(kind, name, callback, qos, raw=raw)


def topic_echo(graph: Graph, topic: str, count: int | None) -> None:
    """Print ``count`` messages (all until Ctrl-C if None) as YAML documents."""
    received = 0

    def show(message: Any) -> None:
        nonlocal received
        if count is None or received < count:
            received += 1
            print(yaml.safe_dump(_plain(message), default_flow_style=False, sort_keys=False)
                  + "---", flush=True)

    _subscribe(graph, topic, show, raw=False)
    if not graph.spin_until(lambda: received > 0):
        raise CtlError(f"no message on {graph.topic_name(topic)} in {graph.timeout:g} s")
    while count is None or received < count:
        graph.spin_once(0.1)


def topic_hz(graph: Graph, topic: str, window: int, duration: float) -> str:
    """Receive rate over the last ``window`` messages, printed every second for ``duration`` s."""
    stamps: deque[float] = deque(maxlen=window)
    _subscribe(graph, topic, lambda _data: stamps.append(time.monotonic()), raw=True)
    name = graph.topic_name(topic)
    if not graph.spin_until(lambda: len(stamps) > 0):
        raise CtlError(f"no message on {name} in {graph.timeout:g} s")
    line = ""
    end = time.monotonic() + duration
    while (left := end - time.monotonic()) > 0:
        graph.spin_until(lambda: False, timeout=min(1.0, left))
        gaps = [b - a for a, b in itertools.pairwise(stamps)]
        if not gaps:
            continue
        line = (f"{name}: {1.0 / statistics.fmean(gaps):.3f} Hz (min {min(gaps):.4f} s, "
                f"max {max(gaps):.4f} s, std dev {statistics.pstdev(gaps):.5f} s, "
                f"window {len(stamps)})")
        if left > 1.0:
            print(line, flush=True)
    if not line:
        raise CtlError(f"{name}: fewer than 2 messages in {duration:g} s")
    return line


def _finite(text: str) -> float:
    value = float(text)
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"must be a finite number, got {text}")
    return value


def _positive(kind: type) -> Callable[[str], Any]:
    def parse(text: str) -> Any:
        value = kind(text)
        if not value > 0:
            raise argparse.ArgumentTypeError(f"must be positive, got {text}")
        return value

    return parse


def _namespace(text: str) -> str:
    if not text.startswith("/"):
        raise argparse.ArgumentTypeError(f"must start with '/', got {text}")
    return text.rstrip("/") or "/"


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="kite-ctl", description=__doc__.splitlines()[0])
    common = argparse.ArgumentParser(add_help=False)
    # Before the verb (with defaults) or after it, as ros2cli takes them.
    for target, defaults in ((parser, True), (common, False)):
        target.add_argument("--ns", type=_namespace,
                            default="/" if defaults else argparse.SUPPRESS,
                            help="namespace that names are relative to (default /)")
        target.add_argument("--timeout", type=_positive(float),
                            default=5.0 if defaults else argparse.SUPPRESS,
                            help="seconds to wait for a node, topic or subscriber (default 5)")
    verbs = parser.add_subparsers(dest="verb", required=True)
    sub = verbs.add_parser("setpoint", parents=[common], help="send the altitude setpoint")
    sub.add_argument("altitude", type=_finite, help="setpoint altitude (m)")
    sub = verbs.add_parser("reset", parents=[common], help="reset the simulator")
    sub.add_argument("node", nargs="?", default="simulator", help="node (default simulator)")
    sub = verbs.add_parser("param", parents=[common], help="a node's parameters")
    actions = sub.add_subparsers(dest="action", required=True)
    for action, help_text in (("list", "parameter names"), ("get", "one value"),
                              ("set", "set one value"), ("dump", "all, as a params file")):
        act = actions.add_parser(action, parents=[common], help=help_text)
        act.add_argument("node", help="node name (relative to --ns, or absolute)")
        if action in ("get", "set"):
            act.add_argument("name", help="parameter name")
        if action == "set":
            act.add_argument("value", help="new value, as YAML (90, 55.0, true, [1, 2], text)")
    sub = verbs.add_parser("topic", parents=[common], help="topics")
    actions = sub.add_subparsers(dest="action", required=True)
    act = actions.add_parser("list", parents=[common], help="topics in the graph")
    act.add_argument("-t", "--show-types", action="store_true", help="with their types")
    act = actions.add_parser("echo", parents=[common], help="print messages as YAML")
    act.add_argument("topic")
    count = act.add_mutually_exclusive_group()
    count.add_argument("--once", dest="count", action="store_const", const=1,
                       help="one message, then exit")
    count.add_argument("-n", dest="count", type=_positive(int), help="N messages, then exit")
    act = actions.add_parser("hz", parents=[common], help="publishing rate")
    act.add_argument("topic")
    act.add_argument("--window", type=_positive(int), default=100,
                     help="messages the rate is averaged over (default 100)")
    act.add_argument("--duration", type=_positive(float), default=5.0,
                     help="seconds to measure for (default 5)")
    return parser


def run(graph: Graph, args: argparse.Namespace) -> str | None:
    """Carry out one verb; the text to print."""
    if args.verb == "setpoint":
        return setpoint(graph, args.altitude)
    if args.verb == "reset":
        return reset(graph, args.node)
    if args.verb == "param":
        return param(graph, args)
    if args.action == "list":
        return topic_list(graph, args.show_types)
    if args.action == "echo":
        topic_echo(graph, args.topic, args.count)
        return None
    return topic_hz(graph, args.topic, args.window, args.duration)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``kite-ctl``; the exit status."""
    args = _parser().parse_args(argv)
    apply_loopback_defaults()
    graph = Graph(args.ns, args.timeout)
    try:
        text = run(graph, args)
    except CtlError as exc:
        print(f"kite-ctl: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 0 if args.verb == "topic" else 130
    finally:
        graph.close()
    if text:
        print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
