"""The controller node: the paper's open-loop altitude law (section 6) on the onboard anemometer.

A thin shell over :func:`kite_ros.control.open_loop_delta`: from the altitude setpoint h0 and
the measured wind W0 it computes the bridle angle δ that makes h0 the kite's equilibrium, clamps
it to the motor's range and publishes it. Like the paper, h0 is the height of the confluence
point Q, l·sin Γ (the centre of mass flies r·sin(δ − θ) higher, under a metre).

Topics (relative names; SI units, radians)
    Subscribed: ``wind`` (geometry_msgs/Vector3Stamped, m/s, x = W0), ``altitude_setpoint``
    (std_msgs/Float64, m). Published at ``rate_hz`` (on the node's clock, so sim time with
    ``use_sim_time``): ``bridle_angle_cmd`` (Float64, rad), ``bridle_angle_cmd/stamped``
    (sensor_msgs/JointState, joint ``bridle_angle``, the same command with its stamp) and
    ``saturated`` (std_msgs/Bool: the law asked for more than the range gives).

Behaviour
    A setpoint outside (0, l), or one no unstalled equilibrium reaches at the current wind, is
    refused with its reason logged; the last good setpoint and command stay. Until the first
    wind message nothing is published; when the wind is older than ``wind_timeout_s`` (or the
    law has no solution at the new wind) the last command is held and republished, logged once
    per episode. With ``lockstep: true`` (and ``use_sim_time``, against a simulator in lockstep)
    the node answers every ``/clock`` tick instead of running a timer: one command stamped
    with that tick's time, computed from *that tick's* wind sample, the newest one stamped at
    or before the tick, found in a short stamp-ordered buffer (:data:`WIND_BUFFER`) of the
    samples received. Samples that arrive ahead of their tick (a player faster than the
    lockstep pair, a burst after a stall) wait there for their tick, and a tick whose sample
    has not come yet is not answered with a newer one: it waits for it. With
    ``lockstep_wind_period_s`` > 0 the tick's sample must also be stamped after the tick minus
    that period (0: any sample at or before the tick, however old). A sample whose stamp is
    already in the buffer (the wind node re-sending while sim time stands still) is a
    duplicate and ignored; a ``/clock`` tick repeated by a simulator still waiting (``/clock``
    is best effort, so a tick may be lost) is answered if it has not been yet, and only once:
    the answer is reliable, so a recording holds one command per tick. In lockstep the wind's
    age (for ``wind_timeout_s``) is the tick's time minus the sample's stamp, and the ``wind``
    subscription keeps :data:`WIND_BUFFER` samples instead of 10, so that samples ahead are not
    dropped. A tick whose sample is lost for good is not answered (a warning says so): the
    simulator's ``lockstep_timeout_s`` then ends the wait.
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from geometry_msgs.msg import Vector3Stamped
from rclpy.node import Node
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
    Param,
    bind_parameters,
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
        "altitude of Q, l·sinΓ, to hold; unset: the equilibrium at 55° and 7 m/s", "m",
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


class ControllerNode(Node):
    """Publishes the open-loop bridle command; see the module docstring."""

    NODE_NAME = "controller"

    def __init__(self) -> None:
        super().__init__(self.NODE_NAME)
        declare_parameters(self, PARAMETERS)
        self._wind: float | None = None
        self.config = bind_parameters(self, self._build, self._apply)
        qos = topic_qos()
        self._cmd = self.create_publisher(Float64, "bridle_angle_cmd", qos)
        self._stamped = self.create_publisher(JointState, "bridle_angle_cmd/stamped", qos)
        self._saturated = self.create_publisher(Bool, "saturated", qos)
        self._wind_check = InputCheck(self, "wind", {"vector.x": WIND_RANGE})
        self._setpoint_check = InputCheck(self, "altitude_setpoint")
        # Lockstep: samples running ahead of the ticks queue for them, none lost to the depth.
        wind_qos = topic_qos()
        if self.config.lockstep:
            wind_qos.depth = WIND_BUFFER
        self.create_subscription(Vector3Stamped, "wind", self._on_wind, wind_qos)
        self.create_subscription(Float64, "altitude_setpoint", self._on_setpoint, qos)
        self.setpoint = self.config.setpoint
        self._wind_received: Time | None = None
        self._command: BridleCommand | None = None
        self._solved_for: tuple[float, float, tuple[float, float]] | None = None
        self._holding: str | None = None  # why the last command is held, once logged
        self._pending_ns: int | None = None  # lockstep: the tick waiting for its answer
        self._answered_ns: int | None = None  # lockstep: the tick answered last
        # Lockstep: the wind samples not yet behind the last answered tick, by stamp.
        self._intake = WindIntake(round(self.config.lockstep_wind_period_s * NS))
        if self.config.lockstep:
            self.create_subscription(Clock, "/clock", self._on_clock, topic_qos(clock=True))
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
            self._accept_setpoint(message.data, self.config)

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

    def _accept_setpoint(self, altitude: float, config: ControllerConfig) -> bool:
        """Take ``altitude`` as the setpoint if the law reaches it at the current wind."""
        reason = self._unreachable(altitude, config)
        if reason is not None:
            self.get_logger().warning(f"refused altitude setpoint {altitude:g} m: {reason}; "
                                      f"keeping {self.setpoint:g} m")
            return False
        self.setpoint = altitude
        self.get_logger().info(f"altitude setpoint now {altitude:g} m")
        return True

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
    return run_node(ControllerNode, args)
