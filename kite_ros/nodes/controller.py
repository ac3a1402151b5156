"""The controller node: a control law (:data:`kite_ros.control.LAWS` or a user's) in the loop.

- A thin shell over a :class:`kite_ros.control.ControlLaw` chosen by ``law`` (a name or an
  import path ``package.module:Class``; default ``open_loop``, the paper's law of section 6, which
  reads the anemometer only). Feedback laws also read ``joint_states`` (Γ, Γ̇, θ, θ̇ from joints
  ``line_angle``/``pitch``, the applied δ and r and their rates), which give the altitude of Q
  (l·sin Γ) too; the node builds the :class:`kite_ros.control.Measurement` from them.
- δ within [``delta_min_deg``, ``delta_max_deg``]; with ``r_min``/``r_max`` set (m) r is a
  control too and the node publishes ``bridle_length_cmd`` and the stamped joint
  ``bridle_length``. ``saturated``: any actuator at a limit the law wanted to pass.
- Commands at ``rate_hz`` on the node's clock or, with ``lockstep``, one stamped answer per
  ``/clock`` tick, from that tick's wind sample (:class:`kite_ros.lockstep.WindIntake`) and, for a
  feedback law, the state stamped at the tick (:class:`kite_ros.lockstep.TickSamples`): bit for
  bit reproducible. In lockstep the law runs every tick, designed for 1/``rate_hz``: set
  ``rate_hz`` to the simulator's ``publish_rate_hz``.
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

from kite_ros.control import (
    ActuatorLimits,
    Command,
    ControlLaw,
    Measurement,
    OpenLoop,
    make_law,
    open_loop_delta,
)
from kite_ros.lockstep import NS, WIND_BUFFER, TickSamples, WindIntake, stamp_ns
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
#: Lockstep: most state samples kept for the ticks to come (the simulator sends one per tick
#: and waits for its answer, so a few are ever ahead).
STATE_BUFFER = 64
#: The joints of ``joint_states`` a feedback law reads (bridle_length optional: r fixed).
STATE_JOINTS = ("line_angle", "pitch", "bridle_angle")
#: The fields of a state tuple (positions and velocities of those joints and bridle_length).
STATE_FIELDS = tuple(f"{joint}.{field}" for joint in (*STATE_JOINTS, "bridle_length")
                     for field in ("position", "velocity"))

PARAMETERS: dict[str, Param] = {
    "kite_params_file": Param(
        "", "YAML of kite parameters (kite_ros.model.load_params); empty: the paper's Table 1",
        read_only=True),
    "law": Param(
        "open_loop", "the control law: a name in kite_ros.control.LAWS (open_loop, pid, lqr, "
        "nmpc) or an import path package.module:Class"),
    "rate_hz": Param(
        20.0, "command rate (node clock); the law's design rate (lockstep: every tick)", "Hz",
        (0.1, 1000.0), read_only=True),
    "altitude_setpoint": Param(
        Parameter.Type.DOUBLE,
        "altitude of Q, l·sinΓ, to hold, also set by the altitude_setpoint topic; unset: the "
        "node sets it to the equilibrium at 55° and 7 m/s", "m",
        (0.0, 1.0e5)),
    "delta_min_deg": Param(20.0, "lowest bridle angle the motor gives", "deg", (1.0, 179.0)),
    "delta_max_deg": Param(80.0, "highest bridle angle the motor gives", "deg", (1.0, 179.0)),
    "r_min": Param(Parameter.Type.DOUBLE,
                   "shortest bridle length the reel gives; unset (with r_max): r is no control",
                   "m", (0.01, 100.0)),
    "r_max": Param(Parameter.Type.DOUBLE, "longest bridle length the reel gives", "m",
                   (0.01, 100.0)),
    "wind_timeout_s": Param(
        1.0, "a wind (or, for a feedback law, joint_states) message older than this is stale; "
        "0: never", "s", (0.0, 3600.0)),
    "lockstep": Param(
        False, "answer every /clock tick with a stamped command (use_sim_time)", read_only=True),
    "lockstep_wind_period_s": Param(
        0.0, "lockstep: wait for a wind sample stamped after the tick minus this; 0: do not wait",
        "s", (0.0, 60.0), read_only=True),
}

TOPICS: dict[str, Topic] = {
    "wind": Topic("subscribes", Vector3Stamped,
                  "the measured wind, x = W0 (lockstep: kept for their ticks)", "m/s"),
    "joint_states": Topic(
        "subscribes", JointState,
        "feedback laws: Γ, θ, applied δ and r and their rates (lockstep: the tick's own)",
        "rad, rad/s; m, m/s", when="law is not open_loop"),
    "altitude_setpoint": Topic(
        "subscribes", Float64,
        "height of Q to hold; an accepted one becomes the altitude_setpoint parameter", "m",
        qos="latched"),
    "/clock": Topic("subscribes", Clock, "ticks to answer, one stamped command each",
                    qos="clock", when="lockstep"),
    "bridle_angle_cmd": Topic("publishes", Float64, "the bridle angle command δ", "rad"),
    "bridle_length_cmd": Topic("publishes", Float64, "the bridle length command r", "m",
                               when="r_min/r_max set"),
    "bridle_angle_cmd/stamped": Topic(
        "publishes", JointState,
        "the same command(s), joint bridle_angle (and bridle_length with r_min/r_max), stamped "
        "with the time (tick) it answers", "rad, m"),
    "saturated": Topic("publishes", Bool, "the law asked for δ or r outside its range"),
}


@dataclass(frozen=True)
class ControllerConfig:
    """What the node runs on, built from its parameters by :func:`build_config`."""

    kite: KiteParams
    law_spec: str
    rate_hz: float
    setpoint: float
    delta_range: tuple[float, float]
    r_range: tuple[float, float] | None
    wind_timeout_s: float
    lockstep: bool
    lockstep_wind_period_s: float

    @property
    def limits(self) -> ActuatorLimits:
        """The motors' ranges the law is built with."""
        return ActuatorLimits(self.delta_range, self.r_range)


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
    r_lo, r_hi = values.get("r_min"), values.get("r_max")
    if (r_lo is None) != (r_hi is None):
        raise ValueError("r_min and r_max: set both (r is a control) or neither")
    r_range = None
    if r_lo is not None and r_hi is not None:
        if not float(r_lo) <= kite.r <= float(r_hi) or not r_lo < r_hi:
            raise ValueError(f"r_min, r_max ([{r_lo:g}, {r_hi:g}] m) must contain the kite's "
                             f"r = {kite.r:g} m, r_min < r_max")
        r_range = (float(r_lo), float(r_hi))
    setpoint = values.get("altitude_setpoint")
    setpoint = default_setpoint(kite) if setpoint is None else float(setpoint)
    if not 0.0 < setpoint < kite.l:
        raise ValueError(f"altitude_setpoint must be within (0, l = {kite.l:g}) m, "
                         f"got {setpoint:g}")
    if values["lockstep"] and not values.get("use_sim_time"):
        raise ValueError("lockstep needs use_sim_time: true (it answers /clock ticks)")
    return ControllerConfig(kite=kite, law_spec=str(values["law"]),
                            rate_hz=float(values["rate_hz"]), setpoint=setpoint,
                            delta_range=(lo, hi), r_range=r_range,
                            wind_timeout_s=float(values["wind_timeout_s"]),
                            lockstep=bool(values["lockstep"]),
                            lockstep_wind_period_s=float(values["lockstep_wind_period_s"]))


def build_law(config: ControllerConfig) -> ControlLaw:
    """The law of ``config``; ``ValueError`` (make_law's, naming it) if it cannot be built."""
    try:
        return make_law(config.law_spec, config.kite, config.limits, config.setpoint,
                        1.0 / config.rate_hz)
    except ValueError as error:
        raise ValueError(f"law: {error}") from None


def law_key(config: ControllerConfig) -> tuple[Any, ...]:
    """What a law is built from: a change of any of these builds a new one."""
    return (config.law_spec, config.kite, config.rate_hz, config.delta_range, config.r_range)


def reads_state(law: ControlLaw) -> bool:
    """Whether ``law`` needs the kite's state (every law but the anemometer-only open loop)."""
    return not isinstance(law, OpenLoop)


def state_from(message: JointState, kite: KiteParams) -> tuple[float, ...] | None:
    """(Γ, Γ̇, θ, θ̇, δ, δ̇, r, ṙ) from ``joint_states``; None if a joint is missing.

    Without a ``bridle_length`` joint r is the kite's, at rest.
    """
    names = list(message.name)
    if not all(name in names for name in STATE_JOINTS):
        return None
    values = []
    for name in (*STATE_JOINTS, "bridle_length"):
        if name not in names:
            values += [kite.r, 0.0]
            continue
        i = names.index(name)
        if i >= len(message.position) or i >= len(message.velocity):
            return None
        values += [float(message.position[i]), float(message.velocity[i])]
    return tuple(values)


def measurement(t: float, wind: float, state: tuple[float, ...], kite: KiteParams) -> Measurement:
    """The law's measurement at ``t`` (s) from the wind (m/s) and a :func:`state_from` tuple."""
    gamma, gamma_rate, theta, theta_rate, delta, delta_rate, r, r_rate = state
    return Measurement(t=t, wind=wind, gamma=gamma, gamma_rate=gamma_rate, theta=theta,
                       theta_rate=theta_rate, delta=delta, r=r,
                       altitude_q=kite.l * math.sin(gamma), delta_rate=delta_rate,
                       r_rate=r_rate)


class ControllerNode(KiteNode):
    """Runs the law on the measurements and publishes its commands; see the module docstring."""

    NODE_NAME = "controller"

    def __init__(self) -> None:
        super().__init__(self.NODE_NAME)
        declare_parameters(self, PARAMETERS)
        self._wind: float | None = None
        self._law: ControlLaw | None = None
        self._built: tuple[ControllerConfig, ControlLaw] | None = None
        self.config = bind_parameters(self, self._build, self._apply)
        self._law = self._take_built(self.config)
        self._cmd = create_publisher(self, TOPICS, "bridle_angle_cmd")
        self._length_cmd = create_publisher(self, TOPICS, "bridle_length_cmd")
        self._stamped = create_publisher(self, TOPICS, "bridle_angle_cmd/stamped")
        self._saturated = create_publisher(self, TOPICS, "saturated")
        self._wind_check = InputCheck(self, "wind", {"vector.x": WIND_RANGE})
        self._state_check = InputCheck(self, "joint_states")
        self._setpoint_check = InputCheck(self, "altitude_setpoint")
        # Lockstep: samples running ahead of the ticks queue for them, none lost to the depth.
        wind_qos, state_qos = topic_qos(), topic_qos()
        if self.config.lockstep:
            wind_qos.depth, state_qos.depth = WIND_BUFFER, STATE_BUFFER
        self.create_subscription(Vector3Stamped, "wind", self._on_wind, wind_qos)
        create_subscription(self, TOPICS, "joint_states", self._on_state, state_qos)
        # Latched: a controller that starts after the last setpoint was sent still gets it.
        create_subscription(self, TOPICS, "altitude_setpoint", self._on_setpoint)
        self.setpoint = self.config.setpoint
        if self.get_parameter_or("altitude_setpoint").value is None:
            # The default the config computed, so that the parameter tells the truth.
            self.set_parameters([Parameter("altitude_setpoint", value=self.setpoint)])
        self._wind_received: Time | None = None
        self._state: tuple[float, ...] | None = None
        self._state_received: Time | None = None
        self._command: Command | None = None
        self._measured: Measurement | None = None  # the last measurement the law ran on
        self._fresh = True  # the law is reset on its next measurement
        self._holding: str | None = None  # why the last command is held, once logged
        self._pending_ns: int | None = None  # lockstep: the tick waiting for its answer
        self._answered_ns: int | None = None  # lockstep: the tick answered last
        self._period_warned = False
        # Lockstep: the wind samples and states not yet behind the last answered tick, by stamp.
        self._intake = WindIntake(round(self.config.lockstep_wind_period_s * NS))
        self._states: TickSamples[tuple[float, ...]] = TickSamples(STATE_BUFFER)
        if self.config.lockstep:
            create_subscription(self, TOPICS, "/clock", self._on_clock)
        else:
            self.create_timer(1.0 / self.config.rate_hz, self._on_timer)
        c = self.config
        lo, hi = c.delta_range
        self.get_logger().info(
            f"law {c.law_spec}, holding Q at {self.setpoint:.3f} m, δ within "
            f"[{math.degrees(lo):g}°, {math.degrees(hi):g}°]"
            + (f", r within [{c.r_range[0]:g}, {c.r_range[1]:g}] m" if c.r_range else "")
            + ", " + ("lockstep" if c.lockstep else f"{c.rate_hz:g} Hz"))

    def _build(self, values: Mapping[str, Any]) -> ControllerConfig:
        config = build_config(values)
        current = self._law
        if current is not None and config.setpoint != self.config.setpoint:
            reason = self._unreachable(config.setpoint, config, current)
            if reason is not None:
                raise ValueError(f"altitude_setpoint {config.setpoint:g} m: {reason}")
        if current is None or law_key(config) != law_key(self.config):
            law = build_law(config)
            law.setpoint = config.setpoint
        else:
            law = current
        self._built = (config, law)
        return config

    def _take_built(self, config: ControllerConfig) -> ControlLaw:
        assert self._built is not None and self._built[0] is config
        law = self._built[1]
        self._built = None
        return law

    def _apply(self, config: ControllerConfig) -> None:
        law = self._take_built(config)
        if law is not self._law:
            self._law = law
            self.get_logger().info(f"law now {config.law_spec}")
            if self._measured is not None:
                # From the current measurement: the new law takes over where the kite is.
                law.reset(self._measured)
                self._fresh = False
            else:
                self._fresh = True
        if config.setpoint != self.config.setpoint:
            self.setpoint = law.setpoint = config.setpoint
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

    def _on_state(self, message: JointState) -> None:
        state = state_from(message, self.config.kite)
        if state is None:
            self.get_logger().warning(
                "dropped a message on joint_states: it needs joints line_angle, pitch and "
                "bridle_angle with position and velocity", throttle_duration_sec=1.0)
            return
        if not self._state_check.accept(dict(zip(STATE_FIELDS, state, strict=True))):
            return
        if self.config.lockstep:
            self._states.add(stamp_ns(message.header.stamp), state)
        self._state = state
        self._state_received = self.get_clock().now()
        if self._pending_ns is not None:
            self._try_answer()

    def _on_setpoint(self, message: Float64) -> None:
        if self._setpoint_check.accept({"data": message.data}):
            self._accept_setpoint(message.data)

    def _unreachable(self, altitude: float, config: ControllerConfig,
                     law: ControlLaw) -> str | None:
        """Why the law cannot hold ``altitude`` at the current wind, or None if it can.

        The open loop is checked at the wind now; a feedback law says so when it runs.
        """
        if not 0.0 < altitude < config.kite.l:
            return f"outside (0, l = {config.kite.l:g}) m"
        if self._wind is not None and not reads_state(law):
            try:
                open_loop_delta(config.kite, altitude, self._wind, config.delta_range)
            except ValueError as error:
                return str(error)
        return None

    def _accept_setpoint(self, altitude: float) -> None:
        """Make ``altitude`` the setpoint parameter if the law reaches it at the current wind."""
        assert self._law is not None
        reason = self._unreachable(altitude, self.config, self._law)
        if reason is None:
            # Through the parameter, so that parameter and topic are one setpoint; _apply logs.
            (result,) = self.set_parameters([Parameter("altitude_setpoint", value=altitude)])
            reason = None if result.successful else result.reason
        if reason is not None:
            self.get_logger().warning(f"refused altitude setpoint {altitude:g} m: {reason}; "
                                      f"keeping {self.setpoint:g} m")

    # Output --------------------------------------------------------------------------------

    def _on_timer(self) -> None:
        now = self.get_clock().now()
        self._publish(now.to_msg(), now.nanoseconds / NS)

    def _on_clock(self, message: Clock) -> None:
        tick_ns = stamp_ns(message.clock)
        if tick_ns == self._answered_ns:
            return  # repeated by a simulator whose answer is still on its way
        if (self._answered_ns is not None and not self._period_warned
                and tick_ns - self._answered_ns != round(NS / self.config.rate_hz)):
            self._period_warned = True
            self.get_logger().warning(
                f"lockstep: ticks {(tick_ns - self._answered_ns) / NS:g} s apart, but the law "
                f"is designed for rate_hz = {self.config.rate_hz:g} Hz: set rate_hz to the "
                "simulator's publish_rate_hz")
        self._pending_ns = tick_ns
        self._try_answer()

    def _try_answer(self) -> None:
        pending = self._pending_ns
        if pending is None:
            return
        assert self._law is not None
        state = None
        if reads_state(self._law):
            # The state stamped at the tick, which the simulator sends before the tick itself.
            held = self._states.for_tick(pending, 1)
            if held is None:
                return
            state = held[1]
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
        self._states.release_before(pending + 1)
        self._publish(Time(nanoseconds=pending).to_msg(), pending / NS, sample, state)

    def _hold(self, kind: str, why: str) -> None:
        """Keep the last command; log ``why`` once per episode of this ``kind``."""
        if self._holding != kind:
            self._holding = kind
            held = (f"holding δ = {math.degrees(self._command.delta):.3f}°"
                    if self._command is not None else "no command yet")
            self.get_logger().warning(f"{why}: {held}")

    def _age_s(self, received: Time) -> float:
        return (self.get_clock().now() - received).nanoseconds / NS

    def _current(self, t: float, sample: tuple[float, float] | None = None,
                 state: tuple[float, ...] | None = None) -> Command | None:
        """The law's command for time ``t`` (s), or the last one held (with the reason logged).

        ``sample``: the wind (m/s) and its age (s) to use, and ``state`` the kite's (a lockstep
        tick's); None: the last ones received, aged on the node's clock.
        """
        law, timeout = self._law, self.config.wind_timeout_s
        assert law is not None
        if sample is not None:
            wind, age_s = sample
        elif self._wind is None or self._wind_received is None:
            self._hold("no wind", "no wind message yet")
            return self._command
        else:
            wind, age_s = self._wind, self._age_s(self._wind_received)
        if timeout > 0 and age_s > timeout:
            self._hold("stale", f"wind older than {timeout:g} s")
            return self._command
        if state is None and reads_state(law):
            if self._state is None or self._state_received is None:
                self._hold("no state", f"law {self.config.law_spec} reads joint_states: none yet")
                return self._command
            if timeout > 0 and self._age_s(self._state_received) > timeout:
                self._hold("stale state", f"joint_states older than {timeout:g} s")
                return self._command
            state = self._state
        if state is None:  # the open loop reads the wind only: the rest is what is known
            state = self._state or self._assumed_state()
        m = measurement(t, wind, state, self.config.kite)
        try:
            if self._fresh:
                law.reset(m)
                self._fresh = False
            command = law.update(m)
        except ValueError as error:
            self._hold("no solution", f"law {self.config.law_spec} at wind {wind:g} m/s: {error}")
            return self._command
        self._measured = m
        self._command = command
        if self._holding is not None:
            self.get_logger().info("commanding again")
            self._holding = None
        return command

    def _assumed_state(self) -> tuple[float, ...]:
        """For a wind-only law before any joint_states: Q at the setpoint, δ as commanded."""
        kite, lo_hi = self.config.kite, self.config.delta_range
        delta = self._command.delta if self._command is not None else sum(lo_hi) / 2
        return (math.asin(self.setpoint / kite.l), 0.0, 0.0, 0.0, delta, 0.0, kite.r, 0.0)

    def _publish(self, stamp: Any, t: float, sample: tuple[float, float] | None = None,
                 state: tuple[float, ...] | None = None) -> None:
        command = self._current(t, sample, state)
        if command is None:
            return
        moves_r = self.config.r_range is not None
        self._cmd.publish(Float64(data=command.delta))
        if moves_r:
            self._length_cmd.publish(Float64(data=command.r))
        self._saturated.publish(Bool(data=command.saturated))
        stamped = JointState()
        stamped.header.stamp = stamp
        stamped.name = ["bridle_angle", "bridle_length"] if moves_r else ["bridle_angle"]
        stamped.position = [command.delta, command.r] if moves_r else [command.delta]
        self._stamped.publish(stamped)


def main(args: list[str] | None = None) -> int:
    """Entry point of ``ros2 run kite_ros controller`` / ``kite-controller``."""
    return run_node(ControllerNode, args, PARAMETERS, TOPICS)
