"""The simulator node: the kite model, flown with the bridle motor, as ROS topics.

A thin shell over :class:`kite_ros.simulation.KiteSimulation` (model + motor + flight states).

Topics (relative names; frame ``world`` = ENU with x downwind, z up; SI units, radians)
    Published once per publish period: ``pose`` (geometry_msgs/PoseStamped, the ``kite`` frame
    at the centre of mass), ``line_angle`` (std_msgs/Float64, Γ), ``joint_states``
    (sensor_msgs/JointState: ``line_angle``, ``pitch``, ``bridle_angle``, positions rad and
    velocities rad/s), ``altitude`` (Float64, m, centre of mass), ``bridle_angle`` (Float64,
    applied δ), ``angle_of_attack`` (Float64, α), ``line_tension`` (Float64, N),
    ``flight_state`` (std_msgs/String, one JSON object: ``t`` (s), ``stalled``, ``past_zenith``,
    ``on_ground``, ``line_slack``, ``frozen`` (null or why), ``wind`` (m/s used),
    ``wind_stale``). At ``marker_rate_hz``: ``markers`` (visualization_msgs/MarkerArray: the kite
    as a plate, the line from the anchor through Q to the kite). If ``tf2_msgs`` is importable,
    ``/tf`` gets ``world → kite``; without it (the PyPI wheels have none) the node says so once.
    In ``clock_mode: sim``: ``/clock`` (rosgraph_msgs/Clock, clock QoS), once per period.

    Subscribed: ``bridle_angle_cmd`` (Float64, rad) and ``bridle_angle_cmd/stamped``
    (sensor_msgs/JointState, joint ``bridle_angle``; its stamp answers a lockstep step), the
    motor's command, held until the next one; ``wind`` (geometry_msgs/Vector3Stamped, m/s,
    x = W0), held; after ``wind_timeout_s`` without one it is stale (logged once) and the
    simulation holds it or, with ``stale_wind: fallback``, uses ``wind_speed``. Bad input (not
    finite, wind outside [0, 60] m/s, δ outside the motor's range) is dropped with a throttled
    warning; nothing the node publishes is ever NaN.

Service ``~/reset`` (std_srvs/Trigger)
    Back to the initial state (the equilibrium, or ``initial_state``; motor at rest on
    ``initial_delta_deg``), frozen or not: the clock runs on and the next period flies from
    there. The response says the time and, if it was frozen, why.

Time
    ``clock_mode: wall`` (default): real time; stamps are wall time. ``clock_mode: sim``: the
    node is the clock. Sim time starts at ``sim_start_time_s`` (ROS reads a zero time as "no
    clock yet") and runs ``real_time_factor`` times faster than the wall (0: as fast as it can);
    other nodes follow with ``use_sim_time: true``. ``lockstep: true`` (sim mode) makes a run
    reproducible: after publishing the state at t_k the simulator waits for a stamped bridle
    command with stamp ≥ t_k (``lockstep_command``) and, if ``lockstep_wind_period_s`` > 0, the
    tick's wind sample, the newest stamped at or before t_k and after t_k − that period, before
    integrating to t_k+1. That period is flown with the tick's sample (the newest stamped at or
    before t_k, after t_k − the period if it is > 0), the one the controller answered the tick
    from: wind samples are kept, like the controller's, in a stamp-ordered buffer
    (:data:`WIND_BUFFER`, also the ``wind`` queue's depth in lockstep; a duplicate stamp is
    ignored), so samples arriving ahead of their tick (a player faster than the lockstep pair)
    wait for it instead of being flown early. With no such sample (none yet, or a time-out) the
    latest wind received is flown, as out of lockstep; a tick's sample is stale when older than
    ``wind_timeout_s`` at the tick. The first tick
    goes out ``lockstep_start_delay_s`` after those publishers are seen (so that the answering
    nodes have matched each other too: a wind sample lost to a late match would leave its tick
    unanswered by the controller). While waiting it
    republishes ``/clock`` every 0.1 s (a lost clock message does not stall the run); after
    ``lockstep_timeout_s`` of wall time it goes on with what it has and says so (throttled).

    ``end_time_s`` > 0 (any mode): the simulation holds at the last tick at or before that
    much sim time after the initial state, publishing nothing more, and says so once; raising
    the parameter flies on from there (paced modes without a backlog; on the wall clock the
    stamps skip the hold). A scripted run gets exactly its duration, however loaded the machine.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from geometry_msgs.msg import Point, PoseStamped, Vector3Stamped
from rclpy.parameter import Parameter
from rclpy.time import Time
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64, String
from std_srvs.srv import Trigger
from visualization_msgs.msg import Marker, MarkerArray

from kite_ros.actuator import MotorParams
from kite_ros.lockstep import TickSamples
from kite_ros.model import KiteParams, load_params
from kite_ros.model.checks import WIND_RANGE
from kite_ros.nodes.common import (
    InputCheck,
    KiteNode,
    Param,
    Topic,
    bind_parameters,
    declare_parameters,
    run_node,
    topic_qos,
)
from kite_ros.simulation import FlightSnapshot, KiteSimulation

try:
    from geometry_msgs.msg import TransformStamped
    from tf2_msgs.msg import TFMessage
except ImportError:
    TFMessage = None

FRAME_ID = "world"
CHILD_FRAME_ID = "kite"
JOINTS = ("line_angle", "pitch", "bridle_angle")
CLOCK_MODES = ("wall", "sim")
STALE_WIND = ("hold", "fallback")
NS = 1_000_000_000
CLOCK_REPEAT_S = 0.1  # lockstep: republish the waiting /clock this often (wall s)
MAX_CATCH_UP_S = 1.0  # paced modes integrate at most this much sim time per timer callback
WIND_BUFFER = 500  # lockstep: wind samples kept for their ticks (and the wind queue's depth)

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
    wind_speed: float
    wind_timeout_s: float
    stale_wind: str
    physics_dt: float
    steps_per_publish: int
    marker_every: int
    clock_mode: str
    real_time_factor: float
    sim_start_ns: int
    end_ns: int
    lockstep: bool
    lockstep_command: bool
    lockstep_wind_period_s: float
    lockstep_start_delay_s: float
    lockstep_timeout_s: float

    @property
    def period_ns(self) -> int:
        """Publish period (ns): ``steps_per_publish`` physics steps."""
        return self.steps_per_publish * round(self.physics_dt * NS)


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


def _choice(values: Mapping[str, Any], name: str, choices: tuple[str, ...]) -> str:
    value = values[name]
    if value not in choices:
        raise ValueError(f"{name} must be one of {' | '.join(choices)}, got {value!r}")
    return str(value)


def build_config(values: Mapping[str, Any], initial: bool = True) -> SimulatorConfig:
    """Build and check the configuration; ``ValueError`` names the offending parameter.

    ``initial``: also check that the initial state exists (at start-up; the initial parameters
    are read-only, and a later motor range need not contain the initial bridle angle).
    """
    if values.get("use_sim_time"):
        raise ValueError("use_sim_time must be false: the simulator is the clock "
                         "(clock_mode: sim publishes /clock)")
    path = values["kite_params_file"]
    kite = load_params(path) if path else KiteParams()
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
    clock_mode = _choice(values, "clock_mode", CLOCK_MODES)
    lockstep = bool(values["lockstep"])
    if lockstep and clock_mode != "sim":
        raise ValueError("lockstep needs clock_mode: sim")
    if lockstep and not values["lockstep_command"] and not values["lockstep_wind_period_s"]:
        raise ValueError("lockstep with lockstep_command false and lockstep_wind_period_s 0 "
                         "waits for nothing")
    delta = math.radians(values["initial_delta_deg"])
    given = values.get("initial_state")
    initial_state = None if given is None or len(given) == 0 else tuple(given)
    wind_speed = float(values["wind_speed"])
    if initial:
        try:  # the initial state must exist: the equilibrium, or the given one
            KiteSimulation(kite, motor, dt, delta, wind_speed, initial_state)
        except ValueError as error:
            raise ValueError(f"initial_delta_deg / initial_state / wind_speed: {error}") \
                from None
    marker_every = max(1, round(rate / float(values["marker_rate_hz"])))
    return SimulatorConfig(
        kite=kite, motor=motor, initial_delta=delta, initial_state=initial_state,
        wind_speed=wind_speed, wind_timeout_s=float(values["wind_timeout_s"]),
        stale_wind=_choice(values, "stale_wind", STALE_WIND), physics_dt=dt,
        steps_per_publish=steps, marker_every=marker_every, clock_mode=clock_mode,
        real_time_factor=float(values["real_time_factor"]),
        sim_start_ns=round(float(values["sim_start_time_s"]) * NS),
        end_ns=round(float(values["end_time_s"]) * NS), lockstep=lockstep,
        lockstep_command=bool(values["lockstep_command"]),
        lockstep_wind_period_s=float(values["lockstep_wind_period_s"]),
        lockstep_start_delay_s=float(values["lockstep_start_delay_s"]),
        lockstep_timeout_s=float(values["lockstep_timeout_s"]))


def _stamp_ns(stamp: Any) -> int:
    return stamp.sec * NS + stamp.nanosec


def _time_msg(ns: int) -> Any:
    return Time(nanoseconds=ns).to_msg()


class SimulatorNode(KiteNode):
    """Integrates the kite and publishes its state; see the module docstring."""

    NODE_NAME = "simulator"

    def __init__(self) -> None:
        super().__init__(self.NODE_NAME)
        declare_parameters(self, PARAMETERS)
        self._running = False  # the initial state is checked at start-up only
        self.config = bind_parameters(
            self, lambda values: build_config(values, initial=not self._running), self._apply)
        self._running = True
        c = self.config
        self.sim = KiteSimulation(c.kite, c.motor, c.physics_dt, c.initial_delta,
                                  c.wind_speed, c.initial_state)
        qos = topic_qos()
        self._pub = {name: self.create_publisher(Float64, name, qos) for name in
                     ("line_angle", "altitude", "bridle_angle", "angle_of_attack",
                      "line_tension")}
        self._pose = self.create_publisher(PoseStamped, "pose", qos)
        self._joints = self.create_publisher(JointState, "joint_states", qos)
        self._flight = self.create_publisher(String, "flight_state", qos)
        self._markers = self.create_publisher(MarkerArray, "markers", qos)
        self._tf = self.create_publisher(TFMessage, "/tf", qos) if TFMessage else None
        self._clock_pub = (self.create_publisher(Clock, "/clock", topic_qos(clock=True))
                       if c.clock_mode == "sim" else None)
        self._cmd_check = self._delta_check("bridle_angle_cmd")
        self._stamped_check = self._delta_check("bridle_angle_cmd/stamped")
        self._wind_check = InputCheck(self, "wind", {"vector.x": WIND_RANGE})
        self.create_subscription(Float64, "bridle_angle_cmd", self._on_command, qos)
        self._stamped_sub = self.create_subscription(JointState, "bridle_angle_cmd/stamped",
                                                     self._on_stamped_command, qos)
        # Lockstep: samples running ahead of the ticks queue for them, none lost to the depth.
        wind_qos = topic_qos()
        if c.lockstep:
            wind_qos.depth = WIND_BUFFER
        self._wind_sub = self.create_subscription(Vector3Stamped, "wind", self._on_wind,
                                                  wind_qos)
        self.create_service(Trigger, "~/reset", self._on_reset)
        # Lockstep: the wind samples not yet behind the last period flown, by stamp.
        self._samples: TickSamples[float] = TickSamples(WIND_BUFFER)

        self._wind: float = c.wind_speed
        self._wind_received_ns: int | None = None  # sim time (ns since start) of the last one
        self._wind_stale = False
        self._answer_stamp_ns = -1
        self._published = 0  # periods published
        # Wall time of the initial state: now on the wall clock (the stamps' epoch is now too);
        # in sim mode at the first timer call, so that start-up does not count as lag.
        self._wall0 = time.monotonic() if c.clock_mode == "wall" else None
        self._epoch_ns = (c.sim_start_ns if c.clock_mode == "sim"
                          else self.get_clock().now().nanoseconds)
        self._started = not c.lockstep
        self._found_at: float | None = None  # lockstep: when the answering nodes were seen
        self._waiting_since = 0.0
        self._clock_sent = 0.0
        self._timeouts = 0
        self._frozen_logged = False
        if TFMessage is None:
            self.get_logger().info("tf2_msgs is not installed: no world -> kite on /tf "
                                   "(pose and markers carry the same information)")
        period = c.period_ns / NS
        if c.clock_mode == "wall":
            timer_period = period
        elif c.real_time_factor > 0:
            timer_period = period / c.real_time_factor
        else:
            timer_period = 0.0 if not c.lockstep else 0.01
        self._timer = self.create_timer(timer_period, self._on_timer)
        if self._started:
            self._publish()
        eq = self.sim.snapshot()
        self.get_logger().info(
            f"kite at Γ = {math.degrees(eq.state[0]):.3f}°, θ = {math.degrees(eq.state[2]):.3f}°,"
            f" altitude {eq.altitude:.3f} m, δ = {math.degrees(eq.delta):g}°, wind "
            f"{eq.wind:g} m/s; {c.clock_mode} clock"
            + (f" x{c.real_time_factor:g}" if c.clock_mode == "sim" and c.real_time_factor
               else "") + (", lockstep" if c.lockstep else "")
            + f", {1.0 / period:g} Hz, physics dt {c.physics_dt:g} s")

    # Parameters ----------------------------------------------------------------------------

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
        if self._timer.is_canceled() and not self._holding_at_end():
            self.get_logger().info(f"end_time_s = {config.end_ns / NS:g} s: flying on")
            self._reanchor_wall()
            self._timer.reset()

    # Inputs --------------------------------------------------------------------------------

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
        self._answer_stamp_ns = max(self._answer_stamp_ns, _stamp_ns(message.header.stamp))
        self._lockstep_advance()

    def _on_wind(self, message: Vector3Stamped) -> None:
        v = message.vector
        if not self._wind_check.accept({"vector.x": v.x, "vector.y": v.y, "vector.z": v.z}):
            return
        stamp_ns = _stamp_ns(message.header.stamp)
        if self.config.lockstep:
            dropped = self._samples.overflowed
            if not self._samples.add(stamp_ns, v.x):
                return  # a duplicate: its tick gets the sample already held
            if self._samples.overflowed > dropped:
                self.get_logger().warning(
                    f"more than {WIND_BUFFER} wind samples ahead of the ticks: dropping the "
                    "oldest", throttle_duration_sec=5.0)
        self._wind = v.x
        self._wind_received_ns = self._sim_ns()
        if self._wind_stale:
            self._wind_stale = False
            self.get_logger().info(f"wind messages are back ({v.x:g} m/s)")
        self._lockstep_advance()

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

    def _sim_ns(self) -> int:
        return self.sim.steps * round(self.config.physics_dt * NS)

    def _tick_ns(self) -> int:
        """Sim time (ns, the stamps' epoch) of the state published last: the pending tick."""
        return self._epoch_ns + self._published * self.config.period_ns

    def _tick_sample(self) -> tuple[int, float] | None:
        """Lockstep: the pending tick's wind sample (stamp ns, m/s), as the controller's."""
        if not self.config.lockstep:
            return None
        return self._samples.for_tick(self._tick_ns(),
                                      round(self.config.lockstep_wind_period_s * NS))

    def _current_wind(self) -> float:
        """The wind for the next period: in lockstep the tick's sample, else the latest."""
        c = self.config
        sample = self._tick_sample()
        if sample is not None:
            stamp_ns, wind = sample
            self._samples.release_before(stamp_ns)  # older ones serve no later tick
            age_s = (self._tick_ns() - stamp_ns) / NS
        elif self._wind_received_ns is None:
            return self._wind  # wind_speed until the first message
        else:
            wind = self._wind
            age_s = (self._sim_ns() - self._wind_received_ns) / NS
        if c.wind_timeout_s > 0 and age_s > c.wind_timeout_s:
            if not self._wind_stale:
                self._wind_stale = True
                what = (f"holding {wind:g} m/s" if c.stale_wind == "hold"
                        else f"falling back to wind_speed = {c.wind_speed:g} m/s")
                self.get_logger().warning(f"no wind message for {c.wind_timeout_s:g} s: {what}")
            if c.stale_wind == "fallback":
                return c.wind_speed
        return wind

    # Time ----------------------------------------------------------------------------------

    def _on_timer(self) -> None:
        c = self.config
        if c.lockstep:
            self._lockstep_advance()
            return
        if c.clock_mode == "sim" and c.real_time_factor == 0:
            if not self._holding_at_end():
                self._advance_period()
            return
        if self._wall0 is None:
            self._wall0 = time.monotonic()
        target_ns = (time.monotonic() - self._wall0) * self._speed() * NS
        budget = max(1, round(MAX_CATCH_UP_S * NS / c.period_ns))
        while (self._published + 1) * c.period_ns <= target_ns and budget > 0:
            if self._holding_at_end():
                return
            self._advance_period()
            budget -= 1
        if (self._published + 1) * c.period_ns <= target_ns:
            # Behind by more than MAX_CATCH_UP_S: drop the backlog, say so.
            self._reanchor_wall()
            self.get_logger().warning("cannot keep up with the requested speed: the "
                                      "simulation runs slower", throttle_duration_sec=5.0)

    def _speed(self) -> float:
        """Sim seconds per wall second of the paced modes (0: as fast as possible)."""
        return 1.0 if self.config.clock_mode == "wall" else self.config.real_time_factor

    def _reanchor_wall(self) -> None:
        """Paced modes: count wall time from the state published last (no backlog).

        On the wall clock the stamps move on by the wall time skipped, so they stay wall time.
        """
        if self._speed() == 0:
            return
        wall0 = time.monotonic() - self._published * self.config.period_ns / NS / self._speed()
        if self.config.clock_mode == "wall" and self._wall0 is not None:
            self._epoch_ns += round((wall0 - self._wall0) * NS)
        self._wall0 = wall0

    def _holding_at_end(self) -> bool:
        """Whether the next period would pass ``end_time_s``; if so the timer stops."""
        c = self.config
        if not c.end_ns or (self._published + 1) * c.period_ns <= c.end_ns:
            return False
        if not self._timer.is_canceled():
            self._timer.cancel()
            self.get_logger().info(
                f"end_time_s = {c.end_ns / NS:g} s reached: holding the state of "
                f"t = {self._published * c.period_ns / NS:g} s (raise end_time_s to fly on)")
        return True

    def _answered(self) -> bool:
        c = self.config
        if c.lockstep_command and self._answer_stamp_ns < self._tick_ns():
            return False
        return not round(c.lockstep_wind_period_s * NS) or self._tick_sample() is not None

    def _lockstep_advance(self) -> None:
        c = self.config
        if not c.lockstep:
            return
        now = time.monotonic()
        if not self._started:
            # Start once the answering nodes are there, so the first period is not a timeout.
            if c.lockstep_command and self._stamped_sub.get_publisher_count() == 0:
                return
            if c.lockstep_wind_period_s and self._wind_sub.get_publisher_count() == 0:
                return
            # They may not have matched each other yet (the controller the wind node, say):
            # a sample published before that match is lost, and its tick never answered.
            if self._found_at is None:
                self._found_at = now
            if now - self._found_at < c.lockstep_start_delay_s:
                return
            self._started = True
            self._wall0 = now
            self.get_logger().info("lockstep: answering nodes found, starting")
            self._publish()
            self._waiting_since = self._clock_sent = now
            return
        if self._holding_at_end():
            return
        if c.real_time_factor > 0 and self._wall0 is not None:  # paced: not ahead of the wall
            if (self._published + 1) * c.period_ns > (now - self._wall0) * c.real_time_factor * NS:
                return
        if not self._answered():
            if now - self._waiting_since < c.lockstep_timeout_s:
                if now - self._clock_sent >= CLOCK_REPEAT_S:
                    self._publish_clock()
                return
            self._timeouts += 1
            self.get_logger().warning(
                f"lockstep: no answer within {c.lockstep_timeout_s:g} s at t = "
                f"{(self._epoch_ns + self._published * c.period_ns) / NS:.3f} s; going on "
                f"with the last command and wind ({self._timeouts} time-outs so far)",
                throttle_duration_sec=5.0)
        self._advance_period()
        self._waiting_since = time.monotonic()

    def _advance_period(self) -> None:
        self.sim.advance(self.config.steps_per_publish, self._current_wind())
        if self.sim.frozen is not None and not self._frozen_logged:
            self._frozen_logged = True
            self.get_logger().error(
                f"simulation frozen at t = {self.sim.t:.3f} s: "
                + {"zenith": "the line reached the zenith (Γ ≥ 90°), the model's validity limit",
                   "ground": "the kite reached the ground",
                   "non-finite": "the state became non-finite"}[self.sim.frozen]
                + "; the last valid state is held (restart the node to fly again)")
        self._published += 1
        self._publish()

    # Outputs -------------------------------------------------------------------------------

    def _publish_clock(self) -> None:
        if self._clock_pub is not None:
            message = Clock()
            message.clock = _time_msg(self._epoch_ns + self._published * self.config.period_ns)
            self._clock_pub.publish(message)
            self._clock_sent = time.monotonic()

    def _publish(self) -> None:
        snap = self.sim.snapshot()
        stamp = _time_msg(self._epoch_ns + self._published * self.config.period_ns)
        gamma, dgamma, theta, dtheta = snap.state
        for name, value in (("line_angle", gamma), ("altitude", snap.altitude),
                            ("bridle_angle", snap.delta), ("angle_of_attack", snap.alpha),
                            ("line_tension", snap.tension)):
            self._pub[name].publish(Float64(data=float(value)))
        pose = PoseStamped()
        pose.header.stamp, pose.header.frame_id = stamp, FRAME_ID
        p = snap.pose
        pose.pose.position.x, pose.pose.position.y, pose.pose.position.z = p.x, p.y, p.z
        o = pose.pose.orientation
        o.x, o.y, o.z, o.w = p.qx, p.qy, p.qz, p.qw
        self._pose.publish(pose)
        joints = JointState()
        joints.header.stamp = stamp
        joints.name = list(JOINTS)
        joints.position = [gamma, theta, snap.delta]
        joints.velocity = [dgamma, dtheta, snap.delta_rate]
        self._joints.publish(joints)
        self._flight.publish(String(data=json.dumps({
            "t": round(snap.t, 9), **snap.flags(), "frozen": snap.frozen,
            "wind": snap.wind, "wind_stale": self._wind_stale})))
        if self._published % self.config.marker_every == 0:
            self._markers.publish(self._marker_array(snap, stamp))
        if self._tf is not None:
            self._tf.publish(self._transform(snap, stamp))
        self._publish_clock()

    def _marker_array(self, snap: FlightSnapshot, stamp: Any) -> MarkerArray:
        kite = Marker()
        kite.header.stamp, kite.header.frame_id = stamp, FRAME_ID
        kite.ns, kite.id, kite.type, kite.action = "kite", 0, Marker.CUBE, Marker.ADD
        kite.pose.position.x, kite.pose.position.z = snap.pose.x, snap.pose.z
        o = kite.pose.orientation
        o.x, o.y, o.z, o.w = snap.pose.qx, snap.pose.qy, snap.pose.qz, snap.pose.qw
        # A flat plate: chord along the kite's x, span A/c along y, thin along the normal.
        kite.scale.x, kite.scale.y, kite.scale.z = (self.sim.params.c,
                                                    self.sim.params.A / self.sim.params.c, 0.02)
        kite.color.r, kite.color.g, kite.color.b, kite.color.a = 0.9, 0.2, 0.1, 1.0
        line = Marker()
        line.header.stamp, line.header.frame_id = stamp, FRAME_ID
        line.ns, line.id, line.type, line.action = "line", 0, Marker.LINE_STRIP, Marker.ADD
        line.pose.orientation.w = 1.0
        line.scale.x = 0.05
        line.color.r = line.color.g = line.color.b = 0.2
        line.color.a = 1.0
        qx, _, qz = snap.anchor_q
        line.points = [Point(), Point(x=qx, z=qz), Point(x=snap.pose.x, z=snap.pose.z)]
        return MarkerArray(markers=[kite, line])

    def _transform(self, snap: FlightSnapshot, stamp: Any) -> Any:
        transform = TransformStamped()
        transform.header.stamp, transform.header.frame_id = stamp, FRAME_ID
        transform.child_frame_id = CHILD_FRAME_ID
        t, r = transform.transform.translation, transform.transform.rotation
        t.x, t.y, t.z = snap.pose.x, snap.pose.y, snap.pose.z
        r.x, r.y, r.z, r.w = snap.pose.qx, snap.pose.qy, snap.pose.qz, snap.pose.qw
        return TFMessage(transforms=[transform])


def main(args: list[str] | None = None) -> int:
    """Entry point of ``ros2 run kite_ros simulator`` / ``kite-simulator``."""
    return run_node(SimulatorNode, args, PARAMETERS, TOPICS)
