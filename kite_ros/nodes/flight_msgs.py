"""The simulator's flight state as ROS messages.

- Frame ``world`` (ENU, x downwind, z up), child frame ``kite`` at the centre of mass; SI units,
  radians, as :class:`kite_ros.simulation.FlightSnapshot` has them.
- :data:`STATE_TOPICS`: the state topics and their types; :func:`state_messages`: one snapshot
  as their messages, in the order they are published.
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
STATE_TOPICS: dict[str, Any] = {
    **dict.fromkeys(FLOATS, Float64), "pose": PoseStamped, "joint_states": JointState,
    "flight_state": String, "markers": MarkerArray, **({"/tf": TFMessage} if HAVE_TF else {})}


def state_messages(params: KiteParams, snap: FlightSnapshot, stamp: Any, *, wind_stale: bool,
                   markers: bool, command_stale: bool = False,
                   waiting_for: tuple[str, ...] = (),
                   sensed: tuple[tuple[float, ...], float] | None = None) -> dict[str, Any]:
    """The messages of ``snap`` by topic, stamped ``stamp``; ``markers``: with ``markers``.

    ``sensed``: (Γ, Γ̇, θ, θ̇) and altitude as the sensors read them
    (:meth:`kite_ros.sensors.SensorModel.read`), for ``joint_states``, ``line_angle`` and
    ``altitude``; the other topics stay true.
    """
    (gamma, dgamma, theta, dtheta), altitude = sensed or (snap.state, snap.altitude)
    messages: dict[str, Any] = {
        name: Float64(data=float(value)) for name, value in zip(
            FLOATS, (gamma, altitude, snap.delta, snap.r, snap.alpha, snap.tension, snap.l,
                     snap.winch_power), strict=True)}
    pose = PoseStamped()
    pose.header.stamp, pose.header.frame_id = stamp, FRAME_ID
    p = snap.pose
    pose.pose.position.x, pose.pose.position.y, pose.pose.position.z = p.x, p.y, p.z
    o = pose.pose.orientation
    o.x, o.y, o.z, o.w = p.qx, p.qy, p.qz, p.qw
    messages["pose"] = pose
    joints = JointState()
    joints.header.stamp = stamp
    joints.name = list(JOINTS)
    joints.position = [gamma, theta, snap.delta, snap.r, snap.l]
    joints.velocity = [dgamma, dtheta, snap.delta_rate, snap.r_rate, snap.l_rate]
    messages["joint_states"] = joints
    messages["flight_state"] = String(data=json.dumps({
        "t": round(snap.t, 9), **snap.flags(), "frozen": snap.frozen, "wind": snap.wind,
        "wind_stale": wind_stale, "command_stale": command_stale,
        "waiting_for": list(waiting_for)}))
    if markers:
        messages["markers"] = marker_array(params, snap, stamp)
    if HAVE_TF:
        messages["/tf"] = transform(snap, stamp)
    return messages


def marker_array(params: KiteParams, snap: FlightSnapshot, stamp: Any) -> MarkerArray:
    """The kite as a plate (CUBE) and the line from the anchor through Q to the kite.

    Q is at the line's current length (the winch's), so the line is drawn as long as it is.
    """
    kite = Marker()
    kite.header.stamp, kite.header.frame_id = stamp, FRAME_ID
    kite.ns, kite.id, kite.type, kite.action = "kite", 0, Marker.CUBE, Marker.ADD
    kite.pose.position.x, kite.pose.position.z = snap.pose.x, snap.pose.z
    o = kite.pose.orientation
    o.x, o.y, o.z, o.w = snap.pose.qx, snap.pose.qy, snap.pose.qz, snap.pose.qw
    # A flat plate: chord along the kite's x, span A/c along y, thin along the normal.
    kite.scale.x, kite.scale.y, kite.scale.z = params.c, params.A / params.c, 0.02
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


def transform(snap: FlightSnapshot, stamp: Any) -> Any:
    """``world → kite`` as a TFMessage (only where tf2_msgs exists)."""
    message = TransformStamped()
    message.header.stamp, message.header.frame_id = stamp, FRAME_ID
    message.child_frame_id = CHILD_FRAME_ID
    t, r = message.transform.translation, message.transform.rotation
    t.x, t.y, t.z = snap.pose.x, snap.pose.y, snap.pose.z
    r.x, r.y, r.z, r.w = snap.pose.qx, snap.pose.qy, snap.pose.qz, snap.pose.qw
    return TFMessage(transforms=[message])
