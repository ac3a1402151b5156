"""The simulator node: the kite model, flown with the bridle motor, as ROS topics.

- A shell over :class:`kite_ros.simulation.KiteSimulation` (model, motor, flight states), paced
  by :class:`kite_ros.lockstep.Pacer` (wall or sim clock, ``end_time_s``, lockstep); the state's
  messages are built by :mod:`kite_ros.nodes.flight_msgs`.
- Frame ``world`` (ENU, x downwind, z up), ``kite`` at the centre of mass; SI units, radians.
- Publishes the state once a period: ``pose``, ``line_angle``, ``joint_states``, ``altitude``,
  ``bridle_angle``, ``angle_of_attack``, ``line_tension``, ``flight_state`` (JSON); ``markers``
  at ``marker_rate_hz``; ``/tf`` where tf2_msgs exists; ``/clock`` in ``clock_mode: sim``.
- Subscribes ``bridle_angle_cmd`` (Float64, rad), ``bridle_angle_cmd/stamped`` (JointState; its
  stamp answers a lockstep tick) and ``wind`` (Vector3Stamped, m/s, x = W0); bad input dropped.
- Service ``~/reset`` (std_srvs/Trigger): back to the initial state, the clock running on.
- Behaviour: README.md, "The nodes' behaviour"; tested in ``test/test_simulator_node.py`` and,
  without ROS, ``test/test_lockstep.py``.
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from geometry_msgs.msg import PoseStamped, Vector3Stamped
from rclpy.parameter import Parameter
from rclpy.time import Time
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64, String
from std_srvs.srv import Trigger
from visualization_msgs.msg import MarkerArray

from kite_ros.actuator import MotorParams
from kite_ros.lockstep import NS, WIND_BUFFER, Pacer, PacerConfig, Period, Plan, stamp_ns
from kite_ros.model import KiteParams, load_params
from kite_ros.model.checks import WIND_RANGE
from kite_ros.nodes.common import (
    InputCheck,
    KiteNode,
    Param,
    ParameterError,
    Topic,
    bind_parameters,
    declare_parameters,
    run_node,
    topic_qos,
)
from kite_ros.nodes.flight_msgs import HAVE_TF, STATE_TOPICS, state_messages
from kite_ros.simulation import KiteSimulation

FROZEN = {"zenith": "the line reached the zenith (Γ ≥ 90°), the model's validity limit",
          "ground": "the kite reached the ground", "non-finite": "the state became non-finite"}

PARAMETERS: dict[str, Param] = {
    "kite_params_file": Param(
        "", "YAML of kite parameters (kite_ros.model.load_params); empty: the paper's Table 1",
        read_only=True),
    "initial_delta_deg": Param(
        55.0, "initial bridle angle (and motor command)", "deg", (1.0, 179.0), read_only=True),
    "initial_state": Param(
        Parameter.Type.DOUBLE_ARRAY,
        "initial [Γ, Γ̇, θ, θ̇]; unset: the useful equilibrium of initial_delta_deg and wind_speed",
        "rad, rad/s", read_only=True),
    "wind_speed": Param(
        7.0, "wind before the first wind message, and the stale_wind fallback", "m/s", WIND_RANGE),
    "wind_timeout_s": Param(
        1.0, "a wind message older than this is stale; 0: never", "s", (0.0, 3600.0)),
    "stale_wind": Param("hold", "stale wind: hold the last one | fallback to wind_speed"),
    "physics_dt": Param(0.01, "RK4 step", "s", (1.0e-4, 0.1), read_only=True),
    "publish_rate_hz": Param(
        50.0, "state publication rate (an integer number of physics steps)", "Hz", (0.1, 1000.0),
        read_only=True),
    "marker_rate_hz": Param(
        10.0, "markers publication rate (sim time)", "Hz", (0.1, 1000.0), read_only=True),
    "clock_mode": Param(
        "wall", "wall: real time | sim: publish /clock, run at real_time_factor", read_only=True),
    "real_time_factor": Param(
        0.0, "sim mode: sim seconds per wall second; 0: as fast as possible", "", (0.0, 10000.0),
        read_only=True),
    "sim_start_time_s": Param(
        1.0, "sim mode: sim time of the initial state", "s", (0.0, 1.0e9), read_only=True),
    "end_time_s": Param(
        0.0,
        "sim time after the initial state at which the simulation holds (the last tick at or "
        "before it); 0: no end; raising it flies on",
        "s", (0.0, 1.0e9)),
    "lockstep": Param(False, "sim mode: wait for answers before each period", read_only=True),
    "lockstep_command": Param(
        True, "lockstep: wait for a bridle_angle_cmd/stamped at/after the state's time",
        read_only=True),
    "lockstep_wind_period_s": Param(
        0.0,
        "lockstep: also wait for a wind sample stamped after t - this; 0: do not wait for wind",
        "s", (0.0, 60.0), read_only=True),
    "lockstep_start_delay_s": Param(
        0.5,
        "lockstep: wall time between seeing the answering nodes and the first tick, for them to "
        "discover each other",
        "s", (0.0, 60.0), read_only=True),
    "lockstep_timeout_s": Param(
        1.0, "lockstep: longest wait for an answer (wall time)", "s", (0.001, 3600.0)),
    "motor_natural_frequency": Param(
        25.0, "bridle servo natural frequency", "rad/s", (0.1, 10000.0)),
    "motor_damping": Param(0.9, "bridle servo damping ratio", "", (0.01, 100.0)),
    "motor_rate_limit_deg_s": Param(60.0, "bridle motor speed limit", "deg/s", (0.01, 1.0e5)),
    "motor_accel_limit_deg_s2": Param(
        1800.0, "bridle motor acceleration limit", "deg/s^2", (0.01, 1.0e7)),
    "delta_min_deg": Param(20.0, "bridle motor lower end stop", "deg", (1.0, 179.0)),
    "delta_max_deg": Param(80.0, "bridle motor upper end stop", "deg", (1.0, 179.0)),
}

TOPICS: dict[str, Topic] = {
    "pose": Topic("publishes", PoseStamped, "the kite frame at the centre of mass, frame world",
                  "m, quaternion"),
    "line_angle": Topic("publishes", Float64, "Γ, the elevation of the line", "rad"),
    "joint_states": Topic("publishes", JointState,
                          "joints line_angle, pitch, bridle_angle (applied δ)", "rad, rad/s"),
    "altitude": Topic("publishes", Float64, "height of the centre of mass", "m"),
    "bridle_angle": Topic("publishes", Float64, "δ applied by the motor", "rad"),
    "angle_of_attack": Topic("publishes", Float64, "α", "rad"),
    "line_tension": Topic("publishes", Float64, "tension of the main line", "N"),
    "flight_state": Topic(
        "publishes", String,
        "one JSON object: t, stalled, past_zenith, on_ground, line_slack, frozen, wind, "
        "wind_stale"),
    "markers": Topic("publishes", MarkerArray, "the plate and the line, at marker_rate_hz", "m"),
    "/tf": Topic("publishes", "tf2_msgs/msg/TFMessage", "world → kite", "m, quaternion",
                 when="tf2_msgs installed"),
    "/clock": Topic("publishes", Clock, "sim time, once a period", qos="clock",
                    when="clock_mode: sim"),
    "bridle_angle_cmd": Topic("subscribes", Float64, "the motor's command δ, held", "rad"),
    "bridle_angle_cmd/stamped": Topic(
        "subscribes", JointState, "the same, joint bridle_angle; its stamp answers a lockstep tick",
        "rad"),
    "wind": Topic("subscribes", Vector3Stamped,
                  "the wind, x = W0, held (lockstep: samples kept for their ticks)", "m/s"),
    "~/reset": Topic("serves", Trigger, "fly again from the initial state"),
}


@dataclass(frozen=True)
class SimulatorConfig:
    """What the node runs on, built from its parameters by :func:`build_config`."""

    kite: KiteParams
    motor: MotorParams
    initial_delta: float
    initial_state: tuple[float, ...] | None
    physics_dt: float
    steps_per_publish: int
    marker_every: int
    pacer: PacerConfig


def motor_from(values: Mapping[str, Any]) -> MotorParams:
    """The motor of the node's parameters (degrees on the parameters, radians here)."""
    try:
        return MotorParams(
            natural_frequency=float(values["motor_natural_frequency"]),
            damping=float(values["motor_damping"]),
            rate_limit=math.radians(values["motor_rate_limit_deg_s"]),
            accel_limit=math.radians(values["motor_accel_limit_deg_s2"]),
            delta_min=math.radians(values["delta_min_deg"]),
            delta_max=math.radians(values["delta_max_deg"]))
    except ValueError as error:
        raise ValueError(f"motor parameters (motor_*, delta_min_deg, delta_max_deg): "
                         f"{error}") from None


def build_config(values: Mapping[str, Any]) -> SimulatorConfig:
    """Build and check the configuration; ``ValueError`` names the offending parameter.

    The initial state is checked where it is made, by :func:`make_simulation`.
    """
    if values.get("use_sim_time"):
        raise ValueError("use_sim_time must be false: the simulator is the clock "
                         "(clock_mode: sim publishes /clock)")
    path = values["kite_params_file"]
    motor = motor_from(values)
    dt = float(values["physics_dt"])
    try:
        motor.check_step(dt)
    except ValueError as error:
        raise ValueError(f"physics_dt: {error}") from None
    rate = float(values["publish_rate_hz"])
    steps = round(1.0 / (rate * dt))
    if steps < 1 or abs(steps * dt * rate - 1.0) > 1e-9:
        raise ValueError(f"publish_rate_hz ({rate:g} Hz) must be 1/(n·physics_dt) for a whole "
                         f"n; physics_dt = {dt:g} s")
    given = values.get("initial_state")
    return SimulatorConfig(
        kite=load_params(path) if path else KiteParams(), motor=motor,
        initial_delta=math.radians(values["initial_delta_deg"]),
        initial_state=None if given is None or len(given) == 0 else tuple(given),
        physics_dt=dt, steps_per_publish=steps,
        marker_every=max(1, round(rate / float(values["marker_rate_hz"]))),
        pacer=PacerConfig.from_parameters(values, steps * round(dt * NS)))


def make_simulation(config: SimulatorConfig) -> KiteSimulation:
    """The simulation of ``config``; ``ParameterError`` if its initial state does not exist."""
    try:
        return KiteSimulation(config.kite, config.motor, config.physics_dt,
                              config.initial_delta, config.pacer.wind_speed,
                              config.initial_state)
    except ValueError as error:
        raise ParameterError(f"invalid parameter: initial_delta_deg / initial_state / "
                             f"wind_speed: {error}") from None


class SimulatorNode(KiteNode):
    """Integrates the kite and publishes its state; see the module docstring."""

    NODE_NAME = "simulator"

    def __init__(self) -> None:
        super().__init__(self.NODE_NAME)
        declare_parameters(self, PARAMETERS)
        self.config = c = bind_parameters(self, build_config, self._apply)
        self.sim = make_simulation(c)
        self._pacer = Pacer(c.pacer, time.monotonic(), self.get_clock().now().nanoseconds)
        qos = topic_qos()
        self._state_pubs = {name: self.create_publisher(kind, name, qos)
                            for name, kind in STATE_TOPICS.items()}
        self._clock_pub = (self.create_publisher(Clock, "/clock", topic_qos(clock=True))
                           if c.pacer.clock_mode == "sim" else None)
        self._cmd_check = self._delta_check("bridle_angle_cmd")
        self._stamped_check = self._delta_check("bridle_angle_cmd/stamped")
        self._wind_check = InputCheck(self, "wind", {"vector.x": WIND_RANGE})
        self.create_subscription(Float64, "bridle_angle_cmd", self._on_command, qos)
        self._stamped_sub = self.create_subscription(JointState, "bridle_angle_cmd/stamped",
                                                     self._on_stamped_command, qos)
        # Lockstep: samples running ahead of the ticks queue for them, none lost to the depth.
        wind_qos = topic_qos()
        if c.pacer.lockstep:
            wind_qos.depth = WIND_BUFFER
        self._wind_sub = self.create_subscription(Vector3Stamped, "wind", self._on_wind,
                                                  wind_qos)
        self.create_service(Trigger, "~/reset", self._on_reset)
        self._frozen_logged = False
        if not HAVE_TF:
            self.get_logger().info("tf2_msgs is not installed: no world -> kite on /tf "
                                   "(pose and markers carry the same information)")
        self._timer = self.create_timer(c.pacer.timer_period_s, self._on_timer)
        if self._pacer.started:
            self._publish(0, self._pacer.tick_ns)
        eq, p = self.sim.snapshot(), c.pacer
        self.get_logger().info(
            f"kite at Γ = {math.degrees(eq.state[0]):.3f}°, θ = {math.degrees(eq.state[2]):.3f}°,"
            f" altitude {eq.altitude:.3f} m, δ = {math.degrees(eq.delta):g}°, wind "
            f"{eq.wind:g} m/s; {p.clock_mode} clock"
            + (f" x{p.real_time_factor:g}" if p.clock_mode == "sim" and p.real_time_factor
               else "") + (", lockstep" if p.lockstep else "")
            + f", {NS / p.period_ns:g} Hz, physics dt {c.physics_dt:g} s")

    def _delta_check(self, topic: str) -> InputCheck:
        m = self.config.motor
        return InputCheck(self, topic, {"data": (m.delta_min, m.delta_max),
                                        "position": (m.delta_min, m.delta_max)})

    def _apply(self, config: SimulatorConfig) -> None:
        self.config = config
        self.sim.set_motor_params(config.motor)
        self._cmd_check = self._delta_check("bridle_angle_cmd")
        self._stamped_check = self._delta_check("bridle_angle_cmd/stamped")
        self.get_logger().info("parameters updated")
        self._carry_out(self._pacer.reconfigure(config.pacer, time.monotonic()))

    # Inputs --------------------------------------------------------------------------------

    def _on_timer(self) -> None:
        # Lockstep starts once the answering nodes publish: count them until then.
        answerers = (0, 0) if self._pacer.started else (
            self._stamped_sub.get_publisher_count(), self._wind_sub.get_publisher_count())
        self._carry_out(self._pacer.on_timer(time.monotonic(), answerers))

    def _on_command(self, message: Float64) -> None:
        if self._cmd_check.accept({"data": message.data}):
            self.sim.motor.set_command(message.data)

    def _on_stamped_command(self, message: JointState) -> None:
        if "bridle_angle" not in message.name or \
                message.name.index("bridle_angle") >= len(message.position):
            self.get_logger().warning("dropped a message on bridle_angle_cmd/stamped: no "
                                      "position for joint 'bridle_angle'",
                                      throttle_duration_sec=1.0)
            return
        index = message.name.index("bridle_angle")
        if not self._stamped_check.accept({"position": message.position[index]}):
            return
        self.sim.motor.set_command(message.position[index])
        self._carry_out(self._pacer.on_command(stamp_ns(message.header.stamp), time.monotonic()))

    def _on_wind(self, message: Vector3Stamped) -> None:
        v = message.vector
        if self._wind_check.accept({"vector.x": v.x, "vector.y": v.y, "vector.z": v.z}):
            self._carry_out(self._pacer.on_wind(stamp_ns(message.header.stamp), v.x,
                                                time.monotonic()))

    def _on_reset(self, _request: Trigger.Request,
                  response: Trigger.Response) -> Trigger.Response:
        frozen = self.sim.frozen
        self.sim.restart()
        self._frozen_logged = False
        response.success = True
        response.message = (f"reset to the initial state at t = {self.sim.t:.3f} s"
                            + (f" (it was frozen: {frozen})" if frozen else ""))
        self.get_logger().info(response.message)
        return response

    # Outputs: what the pacer says ----------------------------------------------------------

    def _carry_out(self, plan: Plan) -> None:
        logger = self.get_logger()
        for level, text in plan.log:
            if level == "warning":  # one call site per severity: rclpy insists
                logger.warning(text)
            else:
                logger.info(text)
        if plan.publish:
            self._publish(self._pacer.published, self._pacer.tick_ns, self._pacer.wind_stale)
        for period in plan.periods:
            self._fly(period)
        if plan.clock:
            self._publish_clock(self._pacer.tick_ns)
        if plan.hold:
            self._timer.cancel()
        if plan.resume:
            self._timer.reset()

    def _fly(self, period: Period) -> None:
        self.sim.advance(self.config.steps_per_publish, period.wind)
        if self.sim.frozen is not None and not self._frozen_logged:
            self._frozen_logged = True
            self.get_logger().error(
                f"simulation frozen at t = {self.sim.t:.3f} s: {FROZEN[self.sim.frozen]}; the "
                "last valid state is held (call the ~/reset service to fly again)")
        self._publish(period.index, period.stamp_ns, period.wind_stale)

    def _publish(self, index: int, ns: int, wind_stale: bool = False) -> None:
        stamp = Time(nanoseconds=ns).to_msg()
        for name, message in state_messages(
                self.sim.params, self.sim.snapshot(), stamp, wind_stale=wind_stale,
                markers=index % self.config.marker_every == 0).items():
            self._state_pubs[name].publish(message)
        self._publish_clock(ns)

    def _publish_clock(self, ns: int) -> None:
        if self._clock_pub is not None:
            self._clock_pub.publish(Clock(clock=Time(nanoseconds=ns).to_msg()))


def main(args: list[str] | None = None) -> int:
    """Entry point of ``ros2 run kite_ros simulator`` / ``kite-simulator``."""
    return run_node(SimulatorNode, args, PARAMETERS, TOPICS)
