"""What every kite_ros node shares: QoS, parameter descriptors and validation, input checks, main.

A node module keeps to this shape (the ros2/examples and turtlesim one)::

    PARAMETERS = {"rate_hz": Param(20.0, "publish rate", "Hz", (0.1, 1000.0))}

    class WindNode(Node):
        def __init__(self):
            super().__init__("wind")
            declare_parameters(self, PARAMETERS)
            config = bind_parameters(self, build_config, self._apply)  # refuses bad values
            ...

    def main(args=None):
        return run_node(WindNode, args)
"""

from __future__ import annotations

import faulthandler
import math
import signal
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, TypeVar

import rclpy
from rcl_interfaces.msg import (
    FloatingPointRange,
    IntegerRange,
    ParameterDescriptor,
    SetParametersResult,
)
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from kite_ros.ros_env import apply_loopback_defaults

T = TypeVar("T")

EXIT_OK = 0
EXIT_BAD_PARAMETER = 2
"""Exit code of a node whose parameters are refused at start-up."""


def topic_qos(*, clock: bool = False) -> QoSProfile:
    """QoS of the suite's topics.

    Data topics are reliable, volatile, keep-last 10 (a late subscriber gets no history, a slow
    one loses the oldest samples first). ``clock=True`` gives what ``/clock`` needs, rclcpp's
    ``ClockQoS``: best effort, keep-last 1, so that a time source never queues stale time and a
    best-effort subscriber such as rclpy's own time source matches it.
    """
    if clock:
        return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                          reliability=ReliabilityPolicy.BEST_EFFORT,
                          durability=DurabilityPolicy.VOLATILE)
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                      reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)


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


def declare_parameters(node: Node, table: Mapping[str, Param]) -> None:
    """Declare a node's parameters from its table, each with its descriptor."""
    for name, row in table.items():
        node.declare_parameter(name, row.default, row.descriptor())


class ParameterError(ValueError):
    """A parameter value a node refuses; the message names the parameter."""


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
        return False


def _interrupt(_signum: int, _frame: object) -> None:
    raise KeyboardInterrupt


def run_node(node_factory: Callable[[], Node], args: list[str] | None = None) -> int:
    """Run one node until SIGINT, SIGTERM or an external shutdown; return the exit code.

    Sets the loopback ROS environment defaults, initialises rclpy with ``args`` (``None``: the
    command line, so ``--ros-args`` work), builds the node and spins it on a
    ``SingleThreadedExecutor``. SIGINT and SIGTERM end it cleanly with 0 and no traceback: rclpy's
    own handlers shut the context down and ours turns SIGTERM into the KeyboardInterrupt SIGINT
    gives (it also covers a SIGTERM that arrives before rclpy is initialised). A signal that lands
    mid-spin can make ``spin`` raise a ``RuntimeError`` (``RCLError`` "context is not valid", or
    a failed take) instead of ``ExternalShutdownException``: once the context is shut down that is
    the same clean exit. Parameters refused at start-up are logged as one error line and give
    :data:`EXIT_BAD_PARAMETER`.
    """
    apply_loopback_defaults()
    faulthandler.enable()  # a crash in the middleware leaves its Python stack in the node's log
    signal.signal(signal.SIGTERM, _interrupt)
    node: Node | None = None
    executor: SingleThreadedExecutor | None = None
    try:
        rclpy.init(args=args)
        node = node_factory()
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except RuntimeError:
        # A signal landing mid-spin surfaces as RCLError ("context is not valid") or, under
        # traffic, as a failed take on a subscription whose context just went. Once the context
        # is shut down both are the clean exit the signal asked for; before, they are real errors.
        if rclpy.ok():
            raise
    except (ParameterError, ParameterException) as error:
        name = node.get_name() if node is not None else _node_name(node_factory)
        rclpy.logging.get_logger(name).error(str(error))
        return EXIT_BAD_PARAMETER
    finally:
        try:
            if executor is not None:
                executor.shutdown(timeout_sec=1.0)
            if node is not None:
                node.destroy_node()
            rclpy.try_shutdown()
        except KeyboardInterrupt:
            pass
    return EXIT_OK


def _node_name(node_factory: Callable[[], Node]) -> str:
    return str(getattr(node_factory, "NODE_NAME", getattr(node_factory, "__name__", "node")))
