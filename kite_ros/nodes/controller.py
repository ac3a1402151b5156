"""The controller node: the paper's open-loop altitude law (section 6) on the onboard anemometer.

- A thin shell over :func:`kite_ros.control.open_loop_delta`: from the setpoint h0 (the height
  of Q, l·sin Γ, as in the paper) and the measured W0, the bridle angle δ whose equilibrium is
  at h0, clamped to [``delta_min_deg``, ``delta_max_deg``] (``saturated`` says when).
- Commands at ``rate_hz`` on the node's clock or, with ``lockstep``, one stamped answer per
  ``/clock`` tick, from that tick's wind sample (:class:`kite_ros.lockstep.WindIntake`).
- One setpoint: the latched ``altitude_setpoint`` topic and the ``altitude_setpoint`` parameter
  are the same value (an accepted message sets the parameter; a refused one changes neither).
- Holds, refusals and lockstep waits: the README, "The nodes' behaviour".
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from geometry_msgs.msg import Vector3Stamped
from rclpy.parameter import Parameter
from rclpy.time import Time
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool, Float64

from kite_ros.control import BridleCommand, open_loop_delta
from kite_ros.lockstep import NS, WIND_BUFFER, WindIntake, stamp_ns
from kite_ros.model import KiteParams, load_params, useful_equilibrium
from kite_ros.model.checks import WIND_RANGE
from kite_ros.nodes.common import (
    InputCheck,
    KiteNode,
    Param,
    Topic,
    bind_parameters,
    create_publisher,
    create_subscription,
    declare_parameters,
    run_node,
    topic_qos,
)

#: Where the default setpoint comes from: the equilibrium at δ = 55°, W0 = 7 m/s (section 6).
DEFAULT_SETPOINT_AT = (math.radians(55.0), 7.0)

PARAMETERS: dict[str, Param] = {
    "kite_params_file": Param(
        "", "YAML of kite parameters (kite_ros.model.load_params); empty: the paper's Table 1",
        read_only=True),
    "rate_hz": Param(20.0, "command rate (node clock)", "Hz", (0.1, 1000.0), read_only=True),
    "altitude_setpoint": Param(
        Parameter.Type.DOUBLE,
        "altitude of Q, l·sinΓ, to hold, also set by the altitude_setpoint topic; unset: the "
        "node sets it to the equilibrium at 55° and 7 m/s", "m",
        (0.0, 1.0e5)),
    "delta_min_deg": Param(20.0, "lowest bridle angle the motor gives", "deg", (1.0, 179.0)),
    "delta_max_deg": Param(80.0, "highest bridle angle the motor gives", "deg", (1.0, 179.0)),
    "wind_timeout_s": Param(
        1.0, "a wind message older than this is stale; 0: never", "s", (0.0, 3600.0)),
    "lockstep": Param(
        False, "answer every /clock tick with a stamped command (use_sim_time)", read_only=True),
    "lockstep_wind_period_s": Param(
        0.0, "lockstep: wait for a wind sample stamped after the tick minus this; 0: do not wait",
        "s", (0.0, 60.0), read_only=True),
}

TOPICS: dict[str, Topic] = {
    "wind": Topic("subscribes", Vector3Stamped,
                  "the measured wind, x = W0 (lockstep: kept for their ticks)", "m/s"),
    "altitude_setpoint": Topic(
        "subscribes", Float64,
        "height of Q to hold; an accepted one becomes the altitude_setpoint parameter", "m",
        qos="latched"),
    "/clock": Topic("subscribes", Clock, "ticks to answer, one stamped command each",
                    qos="clock", when="lockstep"),
    "bridle_angle_cmd": Topic("publishes", Float64, "the bridle angle command δ", "rad"),
    "bridle_angle_cmd/stamped": Topic(
        "publishes", JointState,
        "the same command, joint bridle_angle, stamped with the time (tick) it answers", "rad"),
    "saturated": Topic("publishes", Bool, "the law asked for δ outside the range"),
}


@dataclass(frozen=True)
class ControllerConfig:
    """What the node runs on, built from its parameters by :func:`build_config`."""

    kite: KiteParams
    rate_hz: float
    setpoint: float
    delta_range: tuple[float, float]
    wind_timeout_s: float
    lockstep: bool
    lockstep_wind_period_s: float


def default_setpoint(kite: KiteParams) -> float:
    """l·sin Γ of the useful equilibrium at :data:`DEFAULT_SETPOINT_AT` (m)."""
    delta, wind = DEFAULT_SETPOINT_AT
    return kite.l * math.sin(useful_equilibrium(kite, delta, wind).gamma)


def build_config(values: Mapping[str, Any]) -> ControllerConfig:
    """Build and check the configuration; ``ValueError`` names the offending parameter."""
    path = values["kite_params_file"]
    kite = load_params(path) if path else KiteParams()
    lo, hi = math.radians(values["delta_min_deg"]), math.radians(values["delta_max_deg"])
    if not lo < hi:
        raise ValueError(f"delta_min_deg ({values['delta_min_deg']:g}) must be below "
                         f"delta_max_deg ({values['delta_max_deg']:g})")
    setpoint = values.get("altitude_setpoint")
    setpoint = default_setpoint(kite) if setpoint is None else float(setpoint)
    if not 0.0 < setpoint < kite.l:
        raise ValueError(f"altitude_setpoint must be within (0, l = {kite.l:g}) m, "
                         f"got {setpoint:g}")
    if values["lockstep"] and not values.get("use_sim_time"):
        raise ValueError("lockstep needs use_sim_time: true (it answers /clock ticks)")
    return ControllerConfig(kite=kite, rate_hz=float(values["rate_hz"]), setpoint=setpoint,
                            delta_range=(lo, hi),
                            wind_timeout_s=float(values["wind_timeout_s"]),
                            lockstep=bool(values["lockstep"]),
                            lockstep_wind_period_s=float(values["lockstep_wind_period_s"]))


class ControllerNode(KiteNode):
    """Publishes the open-loop bridle command; see the module docstring."""

    NODE_NAME = "controller"

    def __init__(self) -> None:
        super().__init__(self.NODE_NAME)
        declare_parameters(self, PARAMETERS)
        self._wind: float | None = None
        self.config = bind_parameters(self, self._build, self._apply)
        self._cmd = create_publisher(self, TOPICS, "bridle_angle_cmd")
        self._stamped = create_publisher(self, TOPICS, "bridle_angle_cmd/stamped")
        self._saturated = create_publisher(self, TOPICS, "saturated")
        self._wind_check = InputCheck(self, "wind", {"vector.x": WIND_RANGE})
        self._setpoint_check = InputCheck(self, "altitude_setpoint")
        # Lockstep: samples running ahead of the ticks queue for them, none lost to the depth.
        wind_qos = topic_qos()
        if self.config.lockstep:
            wind_qos.depth = WIND_BUFFER
        self.create_subscription(Vector3Stamped, "wind", self._on_wind, wind_qos)
        # Latched: a controller that starts after the last setpoint was sent still gets it.
        create_subscription(self, TOPICS, "altitude_setpoint", self._on_setpoint)
        self.setpoint = self.config.setpoint
        if self.get_parameter_or("altitude_setpoint").value is None:
            # The default the config computed, so that the parameter tells the truth.
            self.set_parameters([Parameter("altitude_setpoint", value=self.setpoint)])
        self._wind_received: Time | None = None
        self._command: BridleCommand | None = None
        self._solved_for: tuple[float, float, tuple[float, float]] | None = None
        self._holding: str | None = None  # why the last command is held, once logged
        self._pending_ns: int | None = None  # lockstep: the tick waiting for its answer
        self._answered_ns: int | None = None  # lockstep: the tick answered last
        # Lockstep: the wind samples not yet behind the last answered tick, by stamp.
        self._intake = WindIntake(round(self.config.lockstep_wind_period_s * NS))
        if self.config.lockstep:
            create_subscription(self, TOPICS, "/clock", self._on_clock)
        else:
            self.create_timer(1.0 / self.config.rate_hz, self._on_timer)
        lo, hi = self.config.delta_range
        self.get_logger().info(
            f"holding Q at {self.setpoint:.3f} m, δ within [{math.degrees(lo):g}°, "
            f"{math.degrees(hi):g}°], "
            + ("lockstep" if self.config.lockstep else f"{self.config.rate_hz:g} Hz"))

    def _build(self, values: Mapping[str, Any]) -> ControllerConfig:
        config = build_config(values)
        if self._wind is not None and config.setpoint != self.config.setpoint:
            reason = self._unreachable(config.setpoint, config)
            if reason is not None:
                raise ValueError(f"altitude_setpoint {config.setpoint:g} m: {reason}")
        return config

    def _apply(self, config: ControllerConfig) -> None:
        if config.setpoint != self.config.setpoint:
            self.setpoint = config.setpoint
            self.get_logger().info(f"altitude setpoint now {config.setpoint:g} m")
        self.config = config

    # Inputs --------------------------------------------------------------------------------

    def _on_wind(self, message: Vector3Stamped) -> None:
        v = message.vector
        if not self._wind_check.accept({"vector.x": v.x, "vector.y": v.y, "vector.z": v.z}):
            return
        if self.config.lockstep:
            kept, warning = self._intake.receive(stamp_ns(message.header.stamp), v.x,
                                                 time.monotonic())
            if warning is not None:
                self.get_logger().warning(warning)
            if not kept:
                return  # a duplicate: the tick it belongs to gets the sample already held
        self._wind = v.x
        self._wind_received = self.get_clock().now()
        if self._pending_ns is not None:
            self._try_answer()

    def _on_setpoint(self, message: Float64) -> None:
        if self._setpoint_check.accept({"data": message.data}):
            self._accept_setpoint(message.data)

    def _unreachable(self, altitude: float, config: ControllerConfig) -> str | None:
        """Why the law cannot hold ``altitude`` at the current wind, or None if it can."""
        if not 0.0 < altitude < config.kite.l:
            return f"outside (0, l = {config.kite.l:g}) m"
        if self._wind is not None:
            try:
                open_loop_delta(config.kite, altitude, self._wind, config.delta_range)
            except ValueError as error:
                return str(error)
        return None

    def _accept_setpoint(self, altitude: float) -> None:
        """Make ``altitude`` the setpoint parameter if the law reaches it at the current wind."""
        reason = self._unreachable(altitude, self.config)
        if reason is None:
            # Through the parameter, so that parameter and topic are one setpoint; _apply logs.
            (result,) = self.set_parameters([Parameter("altitude_setpoint", value=altitude)])
            reason = None if result.successful else result.reason
        if reason is not None:
            self.get_logger().warning(f"refused altitude setpoint {altitude:g} m: {reason}; "
                                      f"keeping {self.setpoint:g} m")

    # Output --------------------------------------------------------------------------------

    def _on_timer(self) -> None:
        self._publish(self.get_clock().now().to_msg())

    def _on_clock(self, message: Clock) -> None:
        tick_ns = stamp_ns(message.clock)
        if tick_ns == self._answered_ns:
            return  # repeated by a simulator whose answer is still on its way
        self._pending_ns = tick_ns
        self._try_answer()

    def _try_answer(self) -> None:
        pending = self._pending_ns
        if pending is None:
            return
        # The tick's sample: the newest stamped at or before the tick.
        sample = self._intake.take(pending)
        if sample is None:
            if self._intake.has_newer(pending):  # only newer ones: the tick's was lost or late
                period_ns = self._intake.period_ns
                self.get_logger().warning(
                    f"lockstep: no wind sample for the tick at {pending / NS:.3f} s (stamped "
                    + (f"after {(pending - period_ns) / NS:.3f} s and " if period_ns else "")
                    + "at or before it), only newer ones: waiting for it",
                    throttle_duration_sec=5.0)
            return
        self._pending_ns = None
        self._answered_ns = pending
        self._publish(Time(nanoseconds=pending).to_msg(), sample)

    def _hold(self, kind: str, why: str) -> None:
        """Keep the last command; log ``why`` once per episode of this ``kind``."""
        if self._holding != kind:
            self._holding = kind
            held = (f"holding δ = {math.degrees(self._command.delta):.3f}°"
                    if self._command is not None else "no command yet")
            self.get_logger().warning(f"{why}: {held}")

    def _current(self, sample: tuple[float, float] | None = None) -> BridleCommand | None:
        """The command for now: solved again when setpoint, wind or range changed.

        ``sample``: the wind (m/s) and its age (s) to use (a lockstep tick's); None: the last
        wind received, aged on the node's clock.
        """
        if sample is not None:
            wind, age_s = sample
        elif self._wind is None or self._wind_received is None:
            self._hold("no wind", "no wind message yet")
            return self._command
        else:
            wind = self._wind
            age_s = (self.get_clock().now() - self._wind_received).nanoseconds / NS
        timeout = self.config.wind_timeout_s
        if timeout > 0 and age_s > timeout:
            self._hold("stale", f"wind older than {timeout:g} s")
            return self._command
        key = (self.setpoint, wind, self.config.delta_range)
        if key != self._solved_for:
            try:
                self._command = open_loop_delta(self.config.kite, self.setpoint, wind,
                                                self.config.delta_range)
            except ValueError as error:
                self._hold("no solution", f"no solution at wind {wind:g} m/s ({error})")
                return self._command
            self._solved_for = key
        if self._holding is not None:
            self.get_logger().info("commanding again")
            self._holding = None
        return self._command

    def _publish(self, stamp: Any, sample: tuple[float, float] | None = None) -> None:
        command = self._current(sample)
        if command is None:
            return
        self._cmd.publish(Float64(data=command.delta))
        self._saturated.publish(Bool(data=command.saturated))
        stamped = JointState()
        stamped.header.stamp = stamp
        stamped.name = ["bridle_angle"]
        stamped.position = [command.delta]
        self._stamped.publish(stamped)


def main(args: list[str] | None = None) -> int:
    """Entry point of ``ros2 run kite_ros controller`` / ``kite-controller``."""
    return run_node(ControllerNode, args, PARAMETERS, TOPICS)
