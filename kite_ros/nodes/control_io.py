"""A :class:`~kite_ros.control_loop.ControlLoop`'s messages, for the controller nodes.

- :class:`LoopInputs`: one loop's checked ``wind`` and ``joint_states`` (and its setpoint
  topic's check), in a namespace; each message handed to the loop returns its answer, if any.
- :func:`input_qos`: the wind's and the state's QoS (lockstep: deep enough for the samples
  running ahead of their ticks).
- :func:`fill_stamped`: an answer as the stamped command (joint ``bridle_angle``, rad, with
  the reel ``bridle_length``, m, with the winch ``line_length``, m), stamped with the tick it
  answers.
"""

from __future__ import annotations

import time

from geometry_msgs.msg import Vector3Stamped
from rclpy.qos import QoSProfile
from rclpy.time import Time
from sensor_msgs.msg import JointState

from kite_ros.control_loop import STATE_BUFFER, STATE_FIELDS, Answer, ControlLoop, state_from
from kite_ros.lockstep import WIND_BUFFER, stamp_ns
from kite_ros.model.checks import WIND_RANGE
from kite_ros.nodes.common import InputCheck, KiteNode, topic_qos

__all__ = ["LoopInputs", "fill_stamped", "input_qos"]


def input_qos(lockstep: bool) -> tuple[QoSProfile, QoSProfile]:
    """The wind's and ``joint_states``' QoS: in lockstep none lost to the depth."""
    wind_qos, state_qos = topic_qos(), topic_qos()
    if lockstep:
        wind_qos.depth, state_qos.depth = WIND_BUFFER, STATE_BUFFER
    return wind_qos, state_qos


class LoopInputs:
    """The checks of one loop's inputs under ``prefix`` (``""`` or ``"/kite2/"``)."""

    def __init__(self, node: KiteNode, prefix: str = "") -> None:
        self._node = node
        self.wind = InputCheck(node, f"{prefix}wind", {"vector.x": WIND_RANGE})
        self.state = InputCheck(node, f"{prefix}joint_states")
        self.setpoint = InputCheck(node, f"{prefix}altitude_setpoint")

    def on_wind(self, loop: ControlLoop, message: Vector3Stamped) -> Answer | None:
        """A wind message for ``loop``: checked, then its answer (if it makes one)."""
        v = message.vector
        if not self.wind.accept({"vector.x": v.x, "vector.y": v.y, "vector.z": v.z}):
            return None
        return loop.on_wind(stamp_ns(message.header.stamp), v.x, self._node.now_ns(),
                            time.monotonic())

    def on_state(self, loop: ControlLoop, message: JointState) -> Answer | None:
        """A ``joint_states`` message for ``loop``: checked, then its answer (if any)."""
        state = state_from(message, loop.config.kite)
        if state is None:
            self.state.refuse("it needs joints line_angle, pitch and bridle_angle with "
                              "position and velocity")
            return None
        if not self.state.accept(dict(zip(STATE_FIELDS, state, strict=True))):
            return None
        return loop.on_state(stamp_ns(message.header.stamp), state, self._node.now_ns(),
                             time.monotonic())


def fill_stamped(message: JointState, answer: Answer, moves_r: bool) -> JointState:
    """``message`` refilled as ``answer``'s stamped command (publish copies it).

    Joint ``bridle_angle``, then ``bridle_length`` with ``moves_r`` and ``line_length`` when the
    law commands l.
    """
    command = answer.command
    message.header.stamp = Time(nanoseconds=answer.stamp_ns).to_msg()
    joints = {"bridle_angle": command.delta, "bridle_length": command.r if moves_r else None,
              "line_length": command.line_length}
    message.name = [name for name, value in joints.items() if value is not None]
    message.position = [value for value in joints.values() if value is not None]
    return message
