"""The fleet controller node: one control law per kite, each in its kite's namespace.

- One :class:`kite_ros.control_loop.ControlLoop` per kite (the controller node's loop: the
  same law, holds and lockstep answers), configured by :func:`kite_ros.fleet.controller_configs`
  from a single controller's parameters plus ``kites`` and per-kite ``altitude_setpoints``.
- Kite k's topics are a single controller's under ``/kite<k>`` (:data:`TOPICS`); one ``/clock``
  subscription answers every kite's tick. A kite's latched ``altitude_setpoint`` topic sets its
  entry of ``altitude_setpoints`` (a refused one changes nothing).
- δ within [``delta_min_deg``, ``delta_max_deg``]; no r or l control (the fleet flies the
  bridle motor only). SI units, radians. ``kite-fleet-controller --help`` lists the parameters.
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from typing import Any

from geometry_msgs.msg import Vector3Stamped
from rclpy.parameter import Parameter
from rclpy.time import Time
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool, Float64

from kite_ros.control_loop import (
    STATE_BUFFER,
    STATE_FIELDS,
    Answer,
    ControllerConfig,
    ControlLoop,
    build_law,
    law_key,
    reads_state,
    state_from,
)
from kite_ros.fleet import MAX_KITES, controller_configs, namespaces
from kite_ros.lockstep import WIND_BUFFER, stamp_ns
from kite_ros.model.checks import WIND_RANGE
from kite_ros.nodes import controller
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
from kite_ros.nodes.fleet_simulator import QUIET_PUB, QUIET_SUB

SHARED = tuple(name for name in controller.PARAMETERS
               if name not in ("r_min", "r_max", "l_min", "l_max"))
"""The controller's parameters a fleet takes, the same for every kite."""

PARAMETERS: dict[str, Param] = {
    "kites": Param(3, "number of kites, in namespaces /kite1 … /kite<kites>", "",
                   (1, MAX_KITES), read_only=True),
    **{name: controller.PARAMETERS[name] for name in SHARED},
    "altitude_setpoints": Param(
        Parameter.Type.DOUBLE_ARRAY,
        "each kite's altitude of Q to hold, kite 1 first (also set by its altitude_setpoint "
        "topic); unset: altitude_setpoint for every kite", "m"),
}

TOPICS: dict[str, Topic] = {
    **{f"/kite<k>/{name}": topic for name, topic in controller.TOPICS.items()
       if not name.startswith("/") and name not in ("bridle_length_cmd", "line_length_cmd",
                                                    "altitude_setpoint")},
    "/kite<k>/altitude_setpoint": Topic(
        "subscribes", Float64,
        "height of Q kite k holds; an accepted one becomes its entry of altitude_setpoints", "m",
        qos="latched"),
    "/clock": controller.TOPICS["/clock"],
}


class FleetControllerNode(KiteNode):
    """Runs one law per kite and publishes each kite's commands; see the module docstring."""

    NODE_NAME = "fleet_controller"

    def __init__(self) -> None:
        super().__init__(self.NODE_NAME)
        declare_parameters(self, PARAMETERS)
        self._loops: list[ControlLoop] = []
        self._built: list[tuple[ControllerConfig, Any]] = []
        configs = bind_parameters(self, self._build, self._apply)
        self._loops = [ControlLoop(config, law) for config, law in self._built]
        self._namespaces = namespaces(len(configs))
        lockstep = configs[0].lockstep
        qos, wind_qos, state_qos = topic_qos(), topic_qos(), topic_qos()
        if lockstep:  # samples running ahead of the ticks queue for them
            wind_qos.depth, state_qos.depth = WIND_BUFFER, STATE_BUFFER
        self._cmd, self._stamped, self._saturated, self._checks = [], [], [], []
        reads = any(reads_state(loop.law) for loop in self._loops)
        quiet, quiet_sub = QUIET_PUB, QUIET_SUB
        for i, ns in enumerate(self._namespaces):
            self._cmd.append(self.create_publisher(Float64, f"{ns}/bridle_angle_cmd", qos,
                                                   event_callbacks=quiet))
            self._stamped.append(self.create_publisher(
                JointState, f"{ns}/bridle_angle_cmd/stamped", qos, event_callbacks=quiet))
            self._saturated.append(self.create_publisher(Bool, f"{ns}/saturated", qos,
                                                         event_callbacks=quiet))
            self._checks.append((InputCheck(self, f"{ns}/wind", {"vector.x": WIND_RANGE}),
                                 InputCheck(self, f"{ns}/joint_states"),
                                 InputCheck(self, f"{ns}/altitude_setpoint")))
            self.create_subscription(Vector3Stamped, f"{ns}/wind",
                                     lambda m, i=i: self._on_wind(i, m), wind_qos,
                                     event_callbacks=quiet_sub)
            if reads:  # the open loop reads the anemometer only: no state callbacks
                self.create_subscription(JointState, f"{ns}/joint_states",
                                         lambda m, i=i: self._on_state(i, m), state_qos,
                                         event_callbacks=quiet_sub)
            self.create_subscription(Float64, f"{ns}/altitude_setpoint",
                                     lambda m, i=i: self._on_setpoint(i, m),
                                     topic_qos(latched=True), event_callbacks=quiet_sub)
        if self.get_parameter_or("altitude_setpoints").value is None:
            self.set_parameters([Parameter("altitude_setpoints",
                                           value=[c.setpoint for c in configs])])
        if lockstep:
            self.create_subscription(Clock, "/clock", self._on_clock, topic_qos(clock=True))
        else:
            self.create_timer(1.0 / configs[0].rate_hz, self._on_timer)
        self.get_logger().info(
            f"{len(configs)} kites, law {configs[0].law_spec}, holding Q at "
            + ", ".join(f"{c.setpoint:.3f}" for c in configs) + " m, "
            + ("lockstep" if lockstep else f"{configs[0].rate_hz:g} Hz"))

    def _build(self, values: Mapping[str, Any]) -> list[ControllerConfig]:
        configs = controller_configs({**values, "r_min": None, "r_max": None, "l_min": None,
                                      "l_max": None})
        if self._loops and len(configs) != len(self._loops):
            raise ValueError("kites is read-only")
        built = []
        for i, config in enumerate(configs):
            loop = self._loops[i] if self._loops else None
            if loop is not None and config.setpoint != loop.config.setpoint:
                reason = loop.unreachable(config.setpoint, config, loop.law)
                if reason is not None:
                    raise ValueError(f"kite {i + 1}: altitude setpoint {config.setpoint:g} m: "
                                     f"{reason}")
            if loop is None or law_key(config) != law_key(loop.config):
                law = build_law(config)
                law.setpoint = config.setpoint
            else:
                law = loop.law
            built.append((config, law))
        self._built = built
        return configs

    def _apply(self, _configs: list[ControllerConfig]) -> None:
        for i, (loop, (config, law)) in enumerate(zip(self._loops, self._built, strict=True)):
            loop.apply(config, law)
            self._flush_log(i)

    # Inputs --------------------------------------------------------------------------------

    def _on_wind(self, i: int, message: Vector3Stamped) -> None:
        v = message.vector
        if self._checks[i][0].accept({"vector.x": v.x, "vector.y": v.y, "vector.z": v.z}):
            self._answer(i, self._loops[i].on_wind(stamp_ns(message.header.stamp), v.x,
                                                   self._now_ns(), time.monotonic()))

    def _on_state(self, i: int, message: JointState) -> None:
        loop = self._loops[i]
        state = state_from(message, loop.config.kite)
        if state is None:
            self._checks[i][1].refuse("it needs joints line_angle, pitch and bridle_angle with "
                                      "position and velocity")
            return
        if self._checks[i][1].accept(dict(zip(STATE_FIELDS, state, strict=True))):
            self._answer(i, loop.on_state(stamp_ns(message.header.stamp), state,
                                          self._now_ns(), time.monotonic()))

    def _on_setpoint(self, i: int, message: Float64) -> None:
        check = self._checks[i][2]
        if not check.accept({"data": message.data}):
            return
        setpoints = [loop.config.setpoint for loop in self._loops]
        setpoints[i] = message.data
        # Through the parameter, so that parameter and topic are one setpoint; _apply logs.
        (result,) = self.set_parameters([Parameter("altitude_setpoints", value=setpoints)])
        if not result.successful:
            check.refuse(f"refused altitude setpoint {message.data:g} m: {result.reason}; "
                         f"keeping {self._loops[i].setpoint:g} m")

    def _on_timer(self) -> None:
        now = self._now_ns()
        for i, loop in enumerate(self._loops):
            self._answer(i, loop.on_timer(now))

    def _on_clock(self, message: Clock) -> None:
        tick, wall = stamp_ns(message.clock), time.monotonic()
        for i, loop in enumerate(self._loops):
            self._answer(i, loop.on_clock(tick, wall))

    # Output --------------------------------------------------------------------------------

    def _now_ns(self) -> int:
        return int(self.get_clock().now().nanoseconds)

    def _flush_log(self, i: int) -> None:
        logger, log = self.get_logger(), self._loops[i].log
        for level, text in log:
            if level == "warning":  # one call site per severity: rclpy insists
                logger.warning(f"{self._namespaces[i]}: {text}")
            else:
                logger.info(f"{self._namespaces[i]}: {text}")
        log.clear()

    def _answer(self, i: int, answer: Answer | None) -> None:
        if self._loops[i].log:
            self._flush_log(i)
        if answer is None:
            return
        command = answer.command
        self._cmd[i].publish(Float64(data=command.delta))
        self._saturated[i].publish(Bool(data=command.saturated))
        stamped = JointState()
        stamped.header.stamp = Time(nanoseconds=answer.stamp_ns).to_msg()
        stamped.name = ["bridle_angle"]
        stamped.position = [command.delta]
        self._stamped[i].publish(stamped)


def main(args: list[str] | None = None) -> int:
    """Entry point of ``ros2 run kite_ros fleet_controller`` / ``kite-fleet-controller``."""
    return run_node(FleetControllerNode, args, PARAMETERS, TOPICS)

