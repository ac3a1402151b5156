"""The simulator's flight state as ROS messages.

- Frame ``world`` (ENU, x downwind, z up), child frame ``kite`` at the centre of mass; SI units,
  radians, as :class:`kite_ros.simulation.FlightSnapshot` has them.
- :data:`STATE_TOPICS`: the state topics and their types, in the order they are published
  (:data:`FULL_RATE` first, then :data:`TELEMETRY`, then ``markers``).
- :class:`StateMessages`: one message object per topic, refilled for each snapshot (the
  simulator's; the state first, :meth:`~StateMessages.fill_state`, the rest once the tick is
  out, :meth:`~StateMessages.fill_rest`); :func:`state_messages`: one snapshot as new messages.
- ``/tf`` only where tf2_msgs is importable (the PyPI wheels have none): :data:`HAVE_TF`.
"""

from __future__ import annotations

import json
from typing import Any

from geometry_msgs.msg import Point, PoseStamped
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64, String
from visualization_msgs.msg import Marker, MarkerArray

from kite_ros.model import KiteParams
from kite_ros.simulation import FlightSnapshot

try:
    from geometry_msgs.msg import TransformStamped
    from tf2_msgs.msg import TFMessage
except ImportError:
    TFMessage = None

FRAME_ID = "world"
CHILD_FRAME_ID = "kite"
JOINTS = ("line_angle", "pitch", "bridle_angle", "bridle_length", "line_length")
HAVE_TF = TFMessage is not None
FLOATS = ("line_angle", "altitude", "bridle_angle", "bridle_length", "angle_of_attack",
          "line_tension", "line_length", "winch_power")
FULL_RATE = ("joint_states", "pose", "line_angle", *(("/tf",) if HAVE_TF else ()))
"""Published every period whatever ``telemetry_rate_hz`` says: the state a law or a viewer
follows. ``joint_states`` first: a feedback law waits for it before answering a tick."""
TELEMETRY = tuple(name for name in FLOATS if name not in FULL_RATE) + ("flight_state",)
"""Published at ``telemetry_rate_hz`` (default: every period); ``markers`` at its own rate."""
STATE_TOPICS: dict[str, Any] = {
    "joint_states": JointState, "pose": PoseStamped, "line_angle": Float64,
    **({"/tf": TFMessage} if HAVE_TF else {}),
    **dict.fromkeys(TELEMETRY[:-1], Float64), "flight_state": String, "markers": MarkerArray}


class StateMessages:
    """The state topics' messages of one kite, built once and refilled for each snapshot.

    ``publish`` serialises a message at once, so one object per topic serves every period: a
    period then sets the fields that change and builds nothing (the header frames, joint names
    and marker shapes are set here once).
    """

    def __init__(self, params: KiteParams) -> None:
        self.floats = {name: Float64() for name in FLOATS}
        self.pose = PoseStamped()
        self.pose.header.frame_id = FRAME_ID
        self.joints = JointState()
        self.joints.name = list(JOINTS)
        self.flight_state = String()
        self.markers = marker_array(params)
        self.tf = transform() if HAVE_TF else None

    def fill(self, snap: FlightSnapshot, stamp: Any, *, wind_stale: bool, markers: bool,
             telemetry: bool = True, command_stale: bool = False,
             waiting_for: tuple[str, ...] = (),
             sensed: tuple[tuple[float, ...], float] | None = None) -> dict[str, Any]:
        """The messages of ``snap`` by topic, in publication order, stamped ``stamp``.

        ``markers``: with ``markers``; ``telemetry``: with the :data:`TELEMETRY` topics.
        ``sensed``: (Γ, Γ̇, θ, θ̇) and altitude as the sensors read them
        (:meth:`kite_ros.sensors.SensorModel.read`), for ``joint_states``, ``line_angle`` and
        ``altitude``; the other topics stay true. :meth:`fill_state`, then :meth:`fill_rest`.
        """
        return {**self.fill_state(snap, stamp, sensed),
                **self.fill_rest(snap, stamp, wind_stale=wind_stale, markers=markers,
                                 telemetry=telemetry, command_stale=command_stale,
                                 waiting_for=waiting_for, sensed=sensed)}

    def fill_state(self, snap: FlightSnapshot, stamp: Any,
                   sensed: tuple[tuple[float, ...], float] | None = None) -> dict[str, Any]:
        """The :data:`FULL_RATE` messages of ``snap`` by topic, in that order (see :meth:`fill`)."""
        gamma, dgamma, theta, dtheta = sensed[0] if sensed else snap.state
        joints, pose, p = self.joints, self.pose, snap.pose
        joints.header.stamp = stamp
        joints.position = [gamma, theta, snap.delta, snap.r, snap.l]
        joints.velocity = [dgamma, dtheta, snap.delta_rate, snap.r_rate, snap.l_rate]
        pose.header.stamp = stamp
        position, o = pose.pose.position, pose.pose.orientation
        position.x, position.y, position.z = p.x, p.y, p.z
        o.x, o.y, o.z, o.w = p.qx, p.qy, p.qz, p.qw
        self.floats["line_angle"].data = float(gamma)
        messages: dict[str, Any] = {"joint_states": joints, "pose": pose,
                                    "line_angle": self.floats["line_angle"]}
        if self.tf is not None:
            messages["/tf"] = self.tf
            header, t = self.tf.transforms[0].header, self.tf.transforms[0].transform
            header.stamp = stamp
            t.translation.x, t.translation.y, t.translation.z = p.x, p.y, p.z
            t.rotation.x, t.rotation.y, t.rotation.z, t.rotation.w = p.qx, p.qy, p.qz, p.qw
        return messages

    def fill_rest(self, snap: FlightSnapshot, stamp: Any, *, wind_stale: bool, markers: bool,
                  telemetry: bool = True, command_stale: bool = False,
                  waiting_for: tuple[str, ...] = (),
                  sensed: tuple[tuple[float, ...], float] | None = None) -> dict[str, Any]:
        """The :data:`TELEMETRY` messages (``telemetry``), then ``markers``, by topic.

        See :meth:`fill`.
        """
        altitude = sensed[1] if sensed else snap.altitude
        p = snap.pose
        messages: dict[str, Any] = {}
        if telemetry:
            for name, value in zip(TELEMETRY[:-1], (
                    altitude, snap.delta, snap.r, snap.alpha, snap.tension, snap.l,
                    snap.winch_power), strict=True):
                message = messages[name] = self.floats[name]
                message.data = float(value)
            self.flight_state.data = json.dumps({
                "t": round(snap.t, 9), **snap.flags(), "frozen": snap.frozen, "wind": snap.wind,
                "wind_stale": wind_stale, "command_stale": command_stale,
                "waiting_for": list(waiting_for)})
            messages["flight_state"] = self.flight_state
        if markers:
            plate, line = self.markers.markers
            plate.header.stamp = line.header.stamp = stamp
            plate.pose.position.x, plate.pose.position.z = p.x, p.z
            o = plate.pose.orientation
            o.x, o.y, o.z, o.w = p.qx, p.qy, p.qz, p.qw
            qx, _, qz = snap.anchor_q
            line.points = [Point(), Point(x=qx, z=qz), Point(x=p.x, z=p.z)]
            messages["markers"] = self.markers
        return messages


def state_messages(params: KiteParams, snap: FlightSnapshot, stamp: Any, *, wind_stale: bool,
                   markers: bool, command_stale: bool = False,
                   waiting_for: tuple[str, ...] = (),
                   sensed: tuple[tuple[float, ...], float] | None = None) -> dict[str, Any]:
    """The messages of ``snap`` by topic, stamped ``stamp``, in new objects (every topic).

    See :meth:`StateMessages.fill`.
    """
    return StateMessages(params).fill(snap, stamp, wind_stale=wind_stale, markers=markers,
                                      command_stale=command_stale, waiting_for=waiting_for,
                                      sensed=sensed)


def marker_array(params: KiteParams) -> MarkerArray:
    """The kite as a plate (CUBE) and the line from the anchor through Q to the kite: shapes.

    :meth:`StateMessages.fill` places them; Q is at the line's current length (the winch's),
    so the line is drawn as long as it is.
    """
    kite = Marker()
    kite.header.frame_id = FRAME_ID
    kite.ns, kite.id, kite.type, kite.action = "kite", 0, Marker.CUBE, Marker.ADD
    # A flat plate: chord along the kite's x, span A/c along y, thin along the normal.
    kite.scale.x, kite.scale.y, kite.scale.z = params.c, params.A / params.c, 0.02
    kite.color.r, kite.color.g, kite.color.b, kite.color.a = 0.9, 0.2, 0.1, 1.0
    line = Marker()
    line.header.frame_id = FRAME_ID
    line.ns, line.id, line.type, line.action = "line", 0, Marker.LINE_STRIP, Marker.ADD
    line.pose.orientation.w = 1.0
    line.scale.x = 0.05
    line.color.r = line.color.g = line.color.b = 0.2
    line.color.a = 1.0
    return MarkerArray(markers=[kite, line])


def transform() -> Any:
    """``world → kite`` as a TFMessage, frames only (only where tf2_msgs exists)."""
    message = TransformStamped()
    message.header.frame_id = FRAME_ID
    message.child_frame_id = CHILD_FRAME_ID
    return TFMessage(transforms=[message])
