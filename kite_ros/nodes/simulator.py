"""The simulator node: the kite model, flown with the bridle motor, as ROS topics.

- A shell over :class:`kite_ros.simulation.KiteSimulation`, paced by
  :class:`kite_ros.lockstep.Pacer` (wall or sim clock, ``end_time_s``, lockstep), configured by
  :mod:`kite_ros.simulator_config`; sensors :class:`kite_ros.sensors.SensorModel`; messages
  :mod:`kite_ros.nodes.flight_msgs`.
- Frame ``world`` (ENU, x downwind, z up), ``kite`` at the centre of mass; SI units, radians.
- Topics and parameters: :data:`TOPICS`, :data:`PARAMETERS` (``kite-simulator --help``); bad
  input is dropped with a logged reason.
- Behaviour: README.md, "The nodes' behaviour"; tested in ``test/test_simulator_node.py`` and,
  without ROS, ``test/test_lockstep.py``, ``test/test_sensor_model.py``.
"""

from __future__ import annotations

import time

from geometry_msgs.msg import PoseStamped, Vector3Stamped
from rclpy.parameter import Parameter
from rclpy.time import Time
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64, String
from std_srvs.srv import Trigger
from visualization_msgs.msg import MarkerArray

from kite_ros.actuator import MotorParams, ReelParams
from kite_ros.lockstep import WIND_BUFFER, Pacer, Period, Plan, stamp_ns
from kite_ros.model.checks import WIND_RANGE
from kite_ros.nodes.common import (
    InputCheck,
    KiteNode,
    Param,
    ParameterError,
    Topic,
    bind_parameters,
    declare_parameters,
    field_parameters,
    run_node,
    topic_qos,
)
from kite_ros.nodes.flight_msgs import HAVE_TF, STATE_TOPICS, state_messages
from kite_ros.sensors import SensorParams
from kite_ros.simulator_config import (
    FROZEN,
    SimulatorConfig,
    build_config,
    describe,
    make_simulation,
    stamped_command,
)
from kite_ros.winch import WinchParams

CLOCK_OWNER_WAIT_S = 0.5
"""Sim mode: wall time (s) a new simulator looks for another ``/clock`` publisher before it
becomes the graph's clock (discovery on loopback usually takes a few hundred ms)."""
CLOCK_OWNER_WATCH_S = 5.0
"""Sim mode: for this long after start-up (wall s) a simulator still yields to another
``/clock`` publisher it discovers late, and stops (a loaded machine discovers slowly)."""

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
    "command_timeout_s": Param(
        1.0, "after a first bridle command, none for this long (sim time) is stale; 0: never",
        "s", (0.0, 3600.0)),
    "stale_command": Param(
        "hold", "stale commands: hold the last one | safe: command safe_delta_deg (and the "
        "kite's r)"),
    "safe_delta_deg": Param(55.0, "stale_command safe: the bridle angle commanded", "deg",
                            (1.0, 179.0)),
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
    **field_parameters(MotorParams),
    **field_parameters(SensorParams, read_only=True),
    "reel_enabled": Param(
        False, "move the bridle length r with the reel (bridle_length_cmd); false: r stays at "
        "the kite's r", read_only=True),
    **field_parameters(ReelParams, read_only=True),
    "winch_enabled": Param(
        False, "move the main line's length l with the ground winch (line_length_cmd); false: "
        "l stays at the kite's l", read_only=True),
    **field_parameters(WinchParams, read_only=True),
}

TOPICS: dict[str, Topic] = {
    "pose": Topic("publishes", PoseStamped, "the kite frame at the centre of mass, frame world",
                  "m, quaternion"),
    "line_angle": Topic("publishes", Float64, "Γ, the elevation of the line", "rad"),
    "joint_states": Topic("publishes", JointState,
                          "joints line_angle, pitch, bridle_angle (applied δ), bridle_length "
                          "(applied r), line_length (applied l)", "rad, rad/s; m, m/s"),
    "altitude": Topic("publishes", Float64, "height of the centre of mass", "m"),
    "bridle_angle": Topic("publishes", Float64, "δ applied by the motor", "rad"),
    "bridle_length": Topic("publishes", Float64, "r applied by the reel (the kite's r when off)",
                           "m"),
    "angle_of_attack": Topic("publishes", Float64, "α", "rad"),
    "line_tension": Topic("publishes", Float64, "tension of the main line", "N"),
    "line_length": Topic("publishes", Float64,
                         "main line length l the winch applies (the kite's l when off)", "m"),
    "winch_power": Topic("publishes", Float64,
                         "reel-out power T·l̇ (positive: the kite drives the winch; 0 when off)",
                         "W"),
    "flight_state": Topic(
        "publishes", String,
        "one JSON object: t, stalled, past_zenith, on_ground, line_slack, frozen, wind, "
        "wind_stale, command_stale, waiting_for (lockstep: the answers a state was flown "
        "without, after lockstep_timeout_s)"),
    "markers": Topic("publishes", MarkerArray,
                     "the plate and the line at its current length, at marker_rate_hz", "m"),
    "/tf": Topic("publishes", "tf2_msgs/msg/TFMessage", "world → kite", "m, quaternion",
                 when="tf2_msgs installed"),
    "/clock": Topic("publishes", Clock, "sim time, once a period", qos="clock",
                    when="clock_mode: sim"),
    "bridle_angle_cmd": Topic("subscribes", Float64, "the motor's command δ, held", "rad"),
    "bridle_length_cmd": Topic(
        "subscribes", Float64, "the reel's command r, held (refused while reel_enabled is false)",
        "m"),
    "line_length_cmd": Topic(
        "subscribes", Float64,
        "the winch's command l, held (refused while winch_enabled is false, or outside "
        "[l_min, l_max])", "m"),
    "bridle_angle_cmd/stamped": Topic(
        "subscribes", JointState,
        "the same, joint bridle_angle (and bridle_length, m, with the reel); its stamp answers a "
        "lockstep tick", "rad, m"),
    "wind": Topic("subscribes", Vector3Stamped,
                  "the wind, x = W0, held (lockstep: samples kept for their ticks)", "m/s"),
    "~/reset": Topic("serves", Trigger, "fly again from the initial state"),
}


class SimulatorNode(KiteNode):
    """Integrates the kite and publishes its state; see the module docstring."""

    NODE_NAME = "simulator"

    def __init__(self) -> None:
        super().__init__(self.NODE_NAME)
        declare_parameters(self, PARAMETERS)
        self.config = c = bind_parameters(self, build_config, self._apply)
        try:
            self.sim = make_simulation(c)
        except ValueError as error:
            raise ParameterError(f"invalid parameter: {error}") from None
        self._sensors = c.sensors.model(c.publish_rate_hz)
        self._pacer = Pacer(c.pacer, time.monotonic(), self.get_clock().now().nanoseconds)
        qos = topic_qos()
        self._state_pubs = {name: self.create_publisher(kind, name, qos)
                            for name, kind in STATE_TOPICS.items()}
        self._clock_pub = None
        self._clock_watch_until = self._clock_watched = 0.0
        if c.pacer.clock_mode == "sim":
            self._refuse_second_clock(CLOCK_OWNER_WAIT_S)
            self._clock_pub = self.create_publisher(Clock, "/clock", topic_qos(clock=True))
            self._clock_watch_until = time.monotonic() + CLOCK_OWNER_WATCH_S
        self._cmd_check = self._delta_check("bridle_angle_cmd")
        self._stamped_check = self._delta_check("bridle_angle_cmd/stamped")
        self._wind_check = InputCheck(self, "wind", {"vector.x": WIND_RANGE})
        self._reel_check = self._length_check("bridle_length_cmd")
        self._stamped_reel_check = self._length_check("bridle_angle_cmd/stamped")
        self.create_subscription(Float64, "bridle_angle_cmd", self._on_command, qos)
        self.create_subscription(Float64, "bridle_length_cmd", self._on_length_command, qos)
        winch = c.winch
        self._line_check = InputCheck(self, "line_length_cmd", {
            "data": (winch.l_min, winch.l_max) if winch is not None else (c.kite.l,) * 2})
        self.create_subscription(Float64, "line_length_cmd", self._on_line_command, qos)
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
        self.get_logger().info(describe(c, self.sim.snapshot()))

    def _refuse_second_clock(self, wait_s: float) -> None:
        """One clock owner per graph: two would send time back and forth."""
        deadline = time.monotonic() + wait_s
        ours = ((self.get_namespace(), self.get_name()) if self._clock_pub is not None
                else None)
        while True:
            owners = [f"{info.node_namespace.rstrip('/')}/{info.node_name}"
                      for info in self.get_publishers_info_by_topic("/clock")
                      if (info.node_namespace, info.node_name) != ours]
            # An endpoint can be discovered before its node's name: wait for the name a little.
            named = [o for o in owners if "_NODE_NAME_UNKNOWN_" not in o]
            done = time.monotonic() >= deadline
            if owners and (len(named) == len(owners) or done):
                raise ParameterError(
                    f"clock_mode: sim, but /clock already has a publisher "
                    f"({', '.join(named) or 'a node not yet named'}): one clock owner per graph "
                    "(a sim-mode simulator or a player with clock: true); use another "
                    "ROS_DOMAIN_ID, or clock_mode: wall")
            if done:
                return
            time.sleep(0.05)

    def _delta_check(self, topic: str) -> InputCheck:
        m = self.config.motor
        return InputCheck(self, topic, {"data": (m.delta_min, m.delta_max),
                                        "position": (m.delta_min, m.delta_max)})

    def _length_check(self, topic: str) -> InputCheck:
        reel = self.config.reel
        r_range = (reel.r_min, reel.r_max) if reel is not None else (self.config.kite.r,) * 2
        return InputCheck(self, topic, {"data": r_range, "bridle_length": r_range})

    def _apply(self, config: SimulatorConfig) -> None:
        self.config = config
        self.sim.set_motor_params(config.motor)
        self._cmd_check = self._delta_check("bridle_angle_cmd")
        self._stamped_check = self._delta_check("bridle_angle_cmd/stamped")
        self.get_logger().info("parameters updated")
        self._carry_out(self._pacer.reconfigure(config.pacer, time.monotonic()))

    # Inputs --------------------------------------------------------------------------------

    def _on_timer(self) -> None:
        now = time.monotonic()
        if now < self._clock_watch_until and now >= self._clock_watched + 0.1:
            self._clock_watched = now  # a graph query, ten times a second at most
            self._refuse_second_clock(0.0)
        # Lockstep starts once the answering nodes publish: count them until then.
        answerers = (0, 0) if self._pacer.started else (
            self._stamped_sub.get_publisher_count(), self._wind_sub.get_publisher_count())
        self._carry_out(self._pacer.on_timer(time.monotonic(), answerers))

    def _on_command(self, message: Float64) -> None:
        if self._cmd_check.accept({"data": message.data}):
            self.sim.motor.set_command(message.data)
            self._carry_out(self._pacer.command_received())

    def _on_length_command(self, message: Float64) -> None:
        if self.sim.reel is None:
            self._reel_check.refuse("the reel is off (reel_enabled: false)")
        elif self._reel_check.accept({"data": message.data}):
            self.sim.reel.set_command(message.data)
            self._carry_out(self._pacer.command_received())

    def _on_line_command(self, message: Float64) -> None:
        if self.sim.winch is None:
            self._line_check.refuse("the winch is off (winch_enabled: false)")
        elif self._line_check.accept({"data": message.data}):
            self.sim.winch.set_command(message.data)

    def _on_stamped_command(self, message: JointState) -> None:
        try:
            delta, length = stamped_command(list(message.name), message.position,
                                            self.sim.reel is not None)
        except ValueError as error:
            self._stamped_check.refuse(str(error))
            return
        if not self._stamped_check.accept({"position": delta}) or (
                length is not None and
                not self._stamped_reel_check.accept({"bridle_length": length})):
            return
        # Both commands from the one message that answers the tick: lockstep stays bit for bit.
        self.sim.motor.set_command(delta)
        if length is not None and self.sim.reel is not None:
            self.sim.reel.set_command(length)
        self._carry_out(self._pacer.command_received())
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
        if plan.safe_command:
            self.sim.motor.set_command(self.config.safe_delta)
            if self.sim.reel is not None:
                self.sim.reel.set_command(self.config.kite.r)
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
        self._publish(period.index, period.stamp_ns, period.wind_stale, period.command_stale,
                      period.waited_for)

    def _publish(self, index: int, ns: int, wind_stale: bool = False,
                 command_stale: bool = False, waiting_for: tuple[str, ...] = ()) -> None:
        stamp = Time(nanoseconds=ns).to_msg()
        snap = self.sim.snapshot()
        messages = state_messages(
            self.sim.params, snap, stamp, wind_stale=wind_stale, command_stale=command_stale,
            waiting_for=waiting_for,
            markers=index % self.config.marker_every == 0,
            sensed=self._sensors.read(snap) if self._sensors.active else None)
        for name, message in messages.items():
            self._state_pubs[name].publish(message)
        self._publish_clock(ns)

    def _publish_clock(self, ns: int) -> None:
        if self._clock_pub is not None:
            self._clock_pub.publish(Clock(clock=Time(nanoseconds=ns).to_msg()))


def main(args: list[str] | None = None) -> int:
    """Entry point of ``ros2 run kite_ros simulator`` / ``kite-simulator``."""
    return run_node(SimulatorNode, args, PARAMETERS, TOPICS)
