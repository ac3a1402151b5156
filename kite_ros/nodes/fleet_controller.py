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
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool, Float64

from kite_ros.control_loop import Answer, ControllerConfig, ControlLoop, law_for, reads_state
from kite_ros.fleet import MAX_KITES, controller_configs, namespaces
from kite_ros.lockstep import stamp_ns
from kite_ros.nodes import controller
from kite_ros.nodes.common import (
    KiteNode,
    Param,
    Topic,
    bind_parameters,
    declare_parameters,
    heard,
    log_lines,
    run_node,
    topic_qos,
)
from kite_ros.nodes.control_io import LoopInputs, fill_stamped, input_qos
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
        qos = topic_qos()
        wind_qos, state_qos = input_qos(lockstep)
        self._cmd, self._stamped, self._saturated, self._inputs = [], [], [], []
        self._stamped_msg = JointState()  # refilled for each answer: publish copies it
        reads = any(reads_state(loop.law) for loop in self._loops)
        quiet, quiet_sub = QUIET_PUB, QUIET_SUB
        for i, ns in enumerate(self._namespaces):
            self._cmd.append(self.create_publisher(Float64, f"{ns}/bridle_angle_cmd", qos,
                                                   event_callbacks=quiet))
            self._stamped.append(self.create_publisher(
                JointState, f"{ns}/bridle_angle_cmd/stamped", qos, event_callbacks=quiet))
            self._saturated.append(self.create_publisher(Bool, f"{ns}/saturated", qos,
                                                         event_callbacks=quiet))
            self._inputs.append(LoopInputs(self, f"{ns}/"))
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
            f"{len(configs)} kites, law {configs[0].law_label}, holding Q at "
            + ", ".join(f"{c.setpoint:.3f}" for c in configs) + " m, "
            + ("lockstep" if lockstep else f"{configs[0].rate_hz:g} Hz"))

    def _build(self, values: Mapping[str, Any]) -> list[ControllerConfig]:
        configs = controller_configs({**values, "r_min": None, "r_max": None, "l_min": None,
                                      "l_max": None})
        if self._loops and len(configs) != len(self._loops):
            raise ValueError("kites is read-only")
        self._built = [(config, law_for(config, self._loops[i] if self._loops else None,
                                        f"kite {i + 1}: altitude setpoint"))
                       for i, config in enumerate(configs)]
        return configs

    def _apply(self, _configs: list[ControllerConfig]) -> None:
        for i, (loop, (config, law)) in enumerate(zip(self._loops, self._built, strict=True)):
            loop.apply(config, law)
            self._flush_log(i)

    # Inputs --------------------------------------------------------------------------------

    def _on_wind(self, i: int, message: Vector3Stamped) -> None:
        self._answer(i, self._inputs[i].on_wind(self._loops[i], message))

    def _on_state(self, i: int, message: JointState) -> None:
        self._answer(i, self._inputs[i].on_state(self._loops[i], message))

    def _on_setpoint(self, i: int, message: Float64) -> None:
        check = self._inputs[i].setpoint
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
        now = self.now_ns()
        for i, loop in enumerate(self._loops):
            self._answer(i, loop.on_timer(now))

    def _on_clock(self, message: Clock) -> None:
        tick, wall = stamp_ns(message.clock), time.monotonic()
        for i, loop in enumerate(self._loops):
            self._answer(i, loop.on_clock(tick, wall))

    # Output --------------------------------------------------------------------------------

    def _flush_log(self, i: int) -> None:
        log_lines(self.get_logger(), self._loops[i].log, f"{self._namespaces[i]}: ")
        self._loops[i].log.clear()

    def _answer(self, i: int, answer: Answer | None) -> None:
        if self._loops[i].log:
            self._flush_log(i)
        if answer is None:
            return
        # Only where someone listens: in lockstep the fleet simulator hears the stamped one only.
        command = answer.command
        if heard(self._stamped[i]):
            self._stamped[i].publish(fill_stamped(self._stamped_msg, answer, False))
        if heard(self._cmd[i]):
            self._cmd[i].publish(Float64(data=command.delta))
        if heard(self._saturated[i]):
            self._saturated[i].publish(Bool(data=command.saturated))


def main(args: list[str] | None = None) -> int:
    """Entry point of ``ros2 run kite_ros fleet_controller`` / ``kite-fleet-controller``."""
    return run_node(FleetControllerNode, args, PARAMETERS, TOPICS, events=True)

