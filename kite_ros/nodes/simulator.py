"""The simulator node: the kite model, flown with the bridle motor, as ROS topics.

- A shell over :class:`kite_ros.simulation.KiteSimulation`, paced by
  :class:`kite_ros.lockstep.Pacer` (wall or sim clock, ``end_time_s``, lockstep; its plans
  carried out by :class:`kite_ros.nodes.paced.PacedNode`), configured by
  :mod:`kite_ros.simulator_config`; sensors :class:`kite_ros.sensors.SensorModel`; messages
  :mod:`kite_ros.nodes.flight_msgs`.
- Frame ``world`` (ENU, x downwind, z up), ``kite`` at the centre of mass; SI units, radians.
- Topics and parameters: :data:`TOPICS`, :data:`PARAMETERS`
  (:mod:`kite_ros.nodes.simulator_tables`, ``kite-simulator --help``); bad input is dropped
  with a logged reason. Each period refills one message per topic (:class:`StateMessages`); the
  telemetry nobody needs at full rate goes out at ``telemetry_rate_hz``, and a topic without a
  subscriber is not published (a late one gets the next message).
- Behaviour: README.md, "The nodes' behaviour"; tested in ``test/test_simulator_node.py`` and,
  without ROS, ``test/test_lockstep.py``, ``test/test_sensor_model.py``.
"""

from __future__ import annotations

import time
from functools import partial
from typing import Any

from geometry_msgs.msg import Vector3Stamped
from rclpy.time import Time
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64
from std_srvs.srv import Trigger

from kite_ros import lockstep
from kite_ros.lockstep import WIND_BUFFER, Pacer, Period, stamp_ns
from kite_ros.nodes.common import (
    InputCheck,
    ParameterError,
    bind_parameters,
    clock_writer_qos,
    declare_parameters,
    heard,
    run_node,
    topic_qos,
    unmatched_subscriptions,
)
from kite_ros.nodes.flight_msgs import HAVE_TF, STATE_TOPICS, TELEMETRY, StateMessages
from kite_ros.nodes.paced import PacedNode
from kite_ros.nodes.simulator_tables import PARAMETERS, TOPICS
from kite_ros.simulation import KiteSimulation
from kite_ros.simulator_config import (
    SimulatorConfig,
    build_config,
    describe,
    input_ranges,
    make_simulation,
    stamped_command,
)

__all__ = ["PARAMETERS", "TOPICS", "SimulatorNode", "main"]


class SimulatorNode(PacedNode):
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
        self._messages = StateMessages(self.sim.params)
        self._clock_watch_until = self._clock_watched = 0.0
        if c.pacer.clock_mode == "sim":
            self._refuse_second_clock(lockstep.CLOCK_OWNER_WAIT_S)
            self._clock_pub = self.create_publisher(Clock, "/clock", clock_writer_qos())
            self._clock_watch_until = time.monotonic() + lockstep.CLOCK_OWNER_WATCH_S
        self._make_checks()
        self.create_subscription(Float64, "bridle_angle_cmd", self._on_command, qos)
        self.create_subscription(Float64, "bridle_length_cmd", self._on_length_command, qos)
        self.create_subscription(Float64, "line_length_cmd", self._on_line_command, qos)
        self._stamped_sub = self.create_subscription(JointState, "bridle_angle_cmd/stamped",
                                                     self._on_stamped_command, qos)
        # Lockstep: samples running ahead of the ticks queue for them, none lost to the depth.
        wind_qos = topic_qos()
        if c.pacer.lockstep:
            wind_qos.depth = WIND_BUFFER
        self._wind_sub = self.create_subscription(Vector3Stamped, "wind", self._on_wind,
                                                  wind_qos)
        self._subscribe_recorder()
        self.create_service(Trigger, "~/reset", self._on_reset)
        if not HAVE_TF:
            self.get_logger().info("tf2_msgs is not installed: no world -> kite on /tf "
                                   "(pose and markers carry the same information)")
        self._timer = self.create_timer(c.pacer.timer_period_s, self._on_timer)
        if self._pacer.started:
            self._publish(0, self._pacer.tick_ns)
        self.get_logger().info(describe(c, self.sim.snapshot()))

    def _refuse_second_clock(self, wait_s: float) -> None:
        deadline = time.monotonic() + wait_s
        ours = ((self.get_namespace(), self.get_name()) if self._clock_pub is not None
                else None)
        while True:
            done = time.monotonic() >= deadline
            refusal = lockstep.clock_owner_refusal(
                [f"{info.node_namespace.rstrip('/')}/{info.node_name}"
                 for info in self.get_publishers_info_by_topic("/clock")
                 if (info.node_namespace, info.node_name) != ours], done)
            if refusal is not None:
                raise ParameterError(refusal)
            if done:
                return
            time.sleep(0.05)

    def _make_checks(self) -> None:
        self._checks = {topic: InputCheck(self, topic, ranges)
                        for topic, ranges in input_ranges(self.config).items()}

    def _apply(self, config: SimulatorConfig) -> None:
        self.config = config
        self.sim.set_motor_params(config.motor)
        self._make_checks()
        self.get_logger().info("parameters updated")
        self._carry_out(self._pacer.reconfigure(config.pacer, time.monotonic()))

    # Inputs --------------------------------------------------------------------------------

    def _on_timer(self) -> None:
        now = time.monotonic()
        if now < self._clock_watch_until and now >= self._clock_watched + 0.1:
            self._clock_watched = now  # a graph query, ten times a second at most
            self._refuse_second_clock(0.0)
        # Lockstep starts once the answering nodes publish and every subscriber is matched.
        if self._pacer.started:
            self._carry_out(self._pacer.on_timer(time.monotonic()))
            return
        answerers = (self._stamped_sub.get_publisher_count(), self._wind_sub.get_publisher_count(),
                     self._recorders())
        writers = [*self._state_pubs.values(), *([self._clock_pub] if self._clock_pub else [])]
        self._carry_out(self._pacer.on_timer(time.monotonic(), answerers,
                                             partial(unmatched_subscriptions, self, writers)))

    def _on_command(self, message: Float64) -> None:
        if self._checks["bridle_angle_cmd"].accept({"data": message.data}):
            self.sim.motor.set_command(message.data)
            self._carry_out(self._pacer.command_received())

    def _on_length_command(self, message: Float64) -> None:
        check = self._checks["bridle_length_cmd"]
        if self.sim.reel is None:
            check.refuse("the reel is off (reel_enabled: false)")
        elif check.accept({"data": message.data}):
            self.sim.reel.set_command(message.data)
            self._carry_out(self._pacer.command_received())

    def _on_line_command(self, message: Float64) -> None:
        check = self._checks["line_length_cmd"]
        if self.sim.winch is None:
            check.refuse("the winch is off (winch_enabled: false)")
        elif check.accept({"data": message.data}):
            self.sim.winch.set_command(message.data)

    def _on_stamped_command(self, message: JointState) -> None:
        check = self._checks["bridle_angle_cmd/stamped"]
        try:
            command = stamped_command(list(message.name), message.position,
                                      self.sim.reel is not None, self.sim.winch is not None)
        except ValueError as error:
            check.refuse(str(error))
            return
        fields = {"position": command.delta, "bridle_length": command.r,
                  "line_length": command.line_length}
        if not check.accept({k: v for k, v in fields.items() if v is not None}):
            return
        # Every command from the one message that answers the tick: lockstep stays bit for bit.
        self.sim.motor.set_command(command.delta)
        if command.r is not None and self.sim.reel is not None:
            self.sim.reel.set_command(command.r)
        if command.line_length is not None and self.sim.winch is not None:
            self.sim.winch.set_command(command.line_length)
        self._carry_out(self._pacer.command_received())
        self._carry_out(self._pacer.on_command(stamp_ns(message.header.stamp), time.monotonic()))

    def _on_wind(self, message: Vector3Stamped) -> None:
        v = message.vector
        if self._checks["wind"].accept({"vector.x": v.x, "vector.y": v.y, "vector.z": v.z}):
            self._carry_out(self._pacer.on_wind(stamp_ns(message.header.stamp), v.x,
                                                time.monotonic()))

    def _on_reset(self, _request: Trigger.Request,
                  response: Trigger.Response) -> Trigger.Response:
        frozen = self.sim.frozen
        self.sim.restart()
        self._restarted()
        response.success = True
        response.message = (f"reset to the initial state at t = {self.sim.t:.3f} s"
                            + (f" (it was frozen: {frozen})" if frozen else ""))
        self.get_logger().info(response.message)
        return response

    # Outputs: what the pacer says ----------------------------------------------------------

    def _simulations(self) -> list[tuple[str, KiteSimulation]]:
        return [("simulation", self.sim)]

    def _advance(self, period: Period) -> None:
        self.sim.advance(self.config.steps_per_publish, period.wind)

    def _command_safe(self) -> None:
        self.sim.motor.set_command(self.config.safe_delta)
        if self.sim.reel is not None:
            self.sim.reel.set_command(self.config.kite.r)

    def _publish(self, index: int, ns: int, wind_stale: bool = False,
                 command_stale: bool = False, waiting_for: tuple[str, ...] = ()) -> None:
        """The state, then the tick, then the rest; a topic nobody hears is not published.

        The tick right after the state a law reads (``joint_states``): the answers need nothing
        else, and the rest is built and sent while they are on their way. An unheard topic's
        ``publish()`` cost 20-40 µs (the message converted and serialised for nobody).
        """
        stamp = Time(nanoseconds=ns).to_msg()
        snap = self.sim.snapshot()
        c, pubs = self.config, self._state_pubs
        sensed = self._sensors.read(snap) if self._sensors.active else None
        state = self._messages.fill_state(snap, stamp, sensed)
        self._send(pubs["joint_states"], state.pop("joint_states"))
        self._publish_clock(ns)
        for name, message in state.items():
            self._send(pubs[name], message)
        telemetry = self._telemetry(index, c.telemetry_every, waiting_for)
        rest = self._messages.fill_rest(
            snap, stamp, wind_stale=wind_stale, command_stale=command_stale,
            waiting_for=waiting_for, sensed=sensed,
            markers=index % c.marker_every == 0 and heard(pubs["markers"]),
            telemetry=telemetry and any(heard(pubs[name]) for name in TELEMETRY))
        for name, message in rest.items():
            self._send(pubs[name], message)

    @staticmethod
    def _send(publisher: Any, message: Any) -> None:
        if heard(publisher):
            publisher.publish(message)


def main(args: list[str] | None = None) -> int:
    """Entry point of ``ros2 run kite_ros simulator`` / ``kite-simulator``."""
    return run_node(SimulatorNode, args, PARAMETERS, TOPICS, events=True)
