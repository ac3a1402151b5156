"""The controller node: a control law (:data:`kite_ros.control.LAWS` or a user's) in the loop.

- A thin shell over :class:`kite_ros.control_loop.ControlLoop` (the measurements, the law run
  on them, holds, the lockstep answer of each ``/clock`` tick) and the law chosen by ``law`` (a
  name or an import path ``package.module:Class``; default ``open_loop``, the paper's law of
  section 6, which reads the anemometer only; feedback laws also read ``joint_states``).
- δ within [``delta_min_deg``, ``delta_max_deg``]; with ``r_min``/``r_max`` set (m) r is a
  control too (``bridle_length_cmd``, the stamped joint ``bridle_length``). SI units, radians.
- One setpoint: the latched ``altitude_setpoint`` topic and the ``altitude_setpoint`` parameter
  are the same value (an accepted message sets the parameter; a refused one changes neither).
- Topics and parameters: :data:`TOPICS`, :data:`PARAMETERS` (``kite-controller --help``); holds,
  refusals and lockstep waits: the README, "The nodes' behaviour".
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping
from typing import Any

from geometry_msgs.msg import Vector3Stamped
from rclpy.parameter import Parameter
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool, Float64

from kite_ros.control import ControlLaw
from kite_ros.control_loop import Answer, ControllerConfig, ControlLoop, build_config, law_for
from kite_ros.lockstep import stamp_ns
from kite_ros.nodes.common import (
    KiteNode,
    Param,
    Topic,
    bind_parameters,
    create_publisher,
    create_subscription,
    declare_parameters,
    heard,
    log_lines,
    run_node,
)
from kite_ros.nodes.control_io import LoopInputs, fill_stamped, input_qos

PARAMETERS: dict[str, Param] = {
    "kite_params_file": Param(
        "", "YAML of kite parameters (kite_ros.model.load_params); empty: the paper's Table 1",
        read_only=True),
    "law": Param(
        "open_loop", "the control law: a name in kite_ros.control.LAWS (open_loop, pid, lqr, "
        "nmpc) or an import path package.module:Class"),
    "law_settings": Param(
        "", "the law's own settings, comma-separated name=value (SI units, radians), e.g. "
        "'sensor_lag=0.2, horizon=1.5': the fields of pid's PidGains, lqr's LqrWeights, nmpc's "
        "NmpcParams (kite_ros.control), a user's law its factory's settings; empty: the law's "
        "defaults"),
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
    "l_min": Param(Parameter.Type.DOUBLE,
                   "shortest line the ground winch gives; unset (with l_max): l is no control "
                   "(pid and lqr fly their winch mode when set)", "m", (0.01, 1.0e4)),
    "l_max": Param(Parameter.Type.DOUBLE, "longest line the ground winch gives", "m",
                   (0.01, 1.0e4)),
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
        "the same command(s), joint bridle_angle (and bridle_length with r_min/r_max, "
        "line_length with l_min/l_max), stamped with the time (tick) it answers", "rad, m"),
    "line_length_cmd": Topic("publishes", Float64,
                             "the ground winch's command l, when the law commands it", "m",
                             when="l_min/l_max set"),
    "saturated": Topic("publishes", Bool, "the law asked for δ, r or l outside its range"),
}


class ControllerNode(KiteNode):
    """Runs the law on the measurements and publishes its commands; see the module docstring."""

    NODE_NAME = "controller"

    def __init__(self) -> None:
        super().__init__(self.NODE_NAME)
        declare_parameters(self, PARAMETERS)
        self._loop: ControlLoop | None = None
        self._built: tuple[ControllerConfig, ControlLaw] | None = None
        config = bind_parameters(self, self._build, self._apply)
        self._loop = ControlLoop(config, self._take_built(config))
        self._cmd = create_publisher(self, TOPICS, "bridle_angle_cmd")
        self._length_cmd = create_publisher(self, TOPICS, "bridle_length_cmd")
        self._line_cmd = create_publisher(self, TOPICS, "line_length_cmd")
        self._stamped = create_publisher(self, TOPICS, "bridle_angle_cmd/stamped")
        self._stamped_msg = JointState()  # refilled for each answer: publish copies it
        self._saturated = create_publisher(self, TOPICS, "saturated")
        self._inputs = LoopInputs(self)
        wind_qos, state_qos = input_qos(config.lockstep)
        self.create_subscription(Vector3Stamped, "wind", self._on_wind, wind_qos)
        create_subscription(self, TOPICS, "joint_states", self._on_state, state_qos)
        # Latched: a controller that starts after the last setpoint was sent still gets it.
        create_subscription(self, TOPICS, "altitude_setpoint", self._on_setpoint)
        if self.get_parameter_or("altitude_setpoint").value is None:
            # The default the config computed, so that the parameter tells the truth.
            self.set_parameters([Parameter("altitude_setpoint", value=config.setpoint)])
        if config.lockstep:
            self._own_clock_subscription()
            create_subscription(self, TOPICS, "/clock", self._on_clock)
        else:
            self.create_timer(1.0 / config.rate_hz, self._on_timer)
        lo, hi = config.delta_range
        self.get_logger().info(
            f"law {config.law_label}, holding Q at {config.setpoint:.3f} m, δ within "
            f"[{math.degrees(lo):g}°, {math.degrees(hi):g}°]"
            + (f", r within [{config.r_range[0]:g}, {config.r_range[1]:g}] m"
               if config.r_range else "")
            + ", " + ("lockstep" if config.lockstep else f"{config.rate_hz:g} Hz"))

    @property
    def loop(self) -> ControlLoop:
        """The law in its loop (built with the start-up parameters)."""
        assert self._loop is not None
        return self._loop

    @property
    def config(self) -> ControllerConfig:
        """The configuration the loop runs on."""
        return self.loop.config

    def _build(self, values: Mapping[str, Any]) -> ControllerConfig:
        config = build_config(values)
        self._built = (config, law_for(config, self._loop, "altitude_setpoint"))
        return config

    def _take_built(self, config: ControllerConfig) -> ControlLaw:
        assert self._built is not None and self._built[0] is config
        law = self._built[1]
        self._built = None
        return law

    def _apply(self, config: ControllerConfig) -> None:
        self.loop.apply(config, self._take_built(config))
        self._flush_log()

    # Inputs --------------------------------------------------------------------------------

    def _on_wind(self, message: Vector3Stamped) -> None:
        self._answer(self._inputs.on_wind(self.loop, message))

    def _on_state(self, message: JointState) -> None:
        self._answer(self._inputs.on_state(self.loop, message))

    def _on_setpoint(self, message: Float64) -> None:
        if self._inputs.setpoint.accept({"data": message.data}):
            self._accept_setpoint(message.data)

    def _accept_setpoint(self, altitude: float) -> None:
        """Make ``altitude`` the setpoint parameter if the law reaches it at the current wind."""
        loop = self.loop
        reason = loop.unreachable(altitude, loop.config, loop.law)
        if reason is None:
            # Through the parameter, so that parameter and topic are one setpoint; _apply logs.
            (result,) = self.set_parameters([Parameter("altitude_setpoint", value=altitude)])
            reason = None if result.successful else result.reason
        if reason is not None:
            self._inputs.setpoint.refuse(f"refused altitude setpoint {altitude:g} m: {reason}; "
                                        f"keeping {loop.setpoint:g} m")

    def _on_timer(self) -> None:
        self._answer(self.loop.on_timer(self.now_ns()))

    def _own_clock_subscription(self) -> None:
        """Lockstep: one ``/clock`` subscription, ours, which also sets the node's sim time.

        rclpy's time source subscribes to ``/clock`` for ``use_sim_time`` (best effort, depth
        1, as ours): each tick then woke the node twice, the time source's callback often
        first, on the loop's critical path. Its subscription goes; :meth:`_on_clock` hands each
        tick to it (``clock_callback``, what its subscription called) before answering.
        """
        source = self._time_source
        if source._clock_sub is not None:
            self.destroy_subscription(source._clock_sub)
            source._clock_sub = None

    def _on_clock(self, message: Clock) -> None:
        self._time_source.clock_callback(message)  # the node's sim time: see above
        self._answer(self.loop.on_clock(stamp_ns(message.clock), time.monotonic()))

    # Output --------------------------------------------------------------------------------

    def _flush_log(self) -> None:
        log_lines(self.get_logger(), self.loop.log)
        self.loop.log.clear()

    def _answer(self, answer: Answer | None) -> None:
        self._flush_log()
        if answer is None:
            return
        command, moves_r = answer.command, self.config.r_range is not None
        # The stamped command first: it answers a lockstep tick, the rest can follow. A topic
        # nobody hears is not published (a late subscriber gets the next command).
        if heard(self._stamped):
            self._stamped.publish(fill_stamped(self._stamped_msg, answer, moves_r))
        if heard(self._cmd):
            self._cmd.publish(Float64(data=command.delta))
        if moves_r and heard(self._length_cmd):
            self._length_cmd.publish(Float64(data=command.r))
        if command.line_length is not None and heard(self._line_cmd):
            self._line_cmd.publish(Float64(data=command.line_length))
        if heard(self._saturated):
            self._saturated.publish(Bool(data=command.saturated))

def main(args: list[str] | None = None) -> int:
    """Entry point of ``ros2 run kite_ros controller`` / ``kite-controller``."""
    return run_node(ControllerNode, args, PARAMETERS, TOPICS, events=True)
