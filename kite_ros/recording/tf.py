"""``/tf`` for bags: the ``world → kite`` transform of each recorded pose, as rosbag2 records it.

- Type ``tf2_msgs/msg/TFMessage`` with one ``geometry_msgs/msg/TransformStamped``: the header of
  the pose (frame ``world``, its stamp), child frame ``kite``, the pose's position (m) as the
  translation and its orientation (q(world→kite)) as the rotation.
- tf2_msgs has no PyPI wheel, so neither rclpy nor the installed interface files know it: the
  message is serialised with rosbags' CDR serializer and its Kilted typestore, the channel schema
  is rosbags' ``ros2msg`` definition of the type and the hash its ``RIHS01``, the ones a ROS
  install would give.
- Used by the recorder for :data:`TF_SOURCE` when no node publishes ``/tf`` itself (where
  tf2_msgs is installed the simulator does, and the recorder records that like any topic).
"""

from __future__ import annotations

from functools import lru_cache
from typing import Any

from rosbags.typesys import Stores, get_typestore

from kite_ros.recording.msgdefs import ENCODING_MSG, MessageDefinition

TF_TOPIC = "/tf"
TF_TYPE = "tf2_msgs/msg/TFMessage"
TF_SOURCE = "/pose"
"""The geometry_msgs/msg/PoseStamped topic whose poses become ``world → kite``."""
CHILD_FRAME = "kite"
POSE_TYPE = "geometry_msgs/msg/PoseStamped"


@lru_cache(maxsize=1)
def _store() -> Any:
    return get_typestore(Stores.ROS2_KILTED)


def tf_definition() -> MessageDefinition:
    """The complete ``ros2msg`` definition of ``tf2_msgs/msg/TFMessage``."""
    text, _ = _store().generate_msgdef(TF_TYPE, ros_version=2)
    return MessageDefinition(TF_TYPE, ENCODING_MSG, text)


def tf_type_hash() -> str:
    """The ``RIHS01_…`` type description hash of ``tf2_msgs/msg/TFMessage``."""
    return str(_store().hash_rihs01(TF_TYPE))


def tf_from_pose(pose_cdr: bytes, child_frame: str = CHILD_FRAME) -> bytes:
    """CDR of a TFMessage ``<pose frame> → child_frame`` from the CDR of a PoseStamped.

    Raises whatever rosbags raises for bytes that are not a PoseStamped.
    """
    store = _store()
    pose = store.deserialize_cdr(pose_cdr, POSE_TYPE)
    types = store.types
    position, orientation = pose.pose.position, pose.pose.orientation
    transform = types["geometry_msgs/msg/TransformStamped"](
        header=pose.header, child_frame_id=child_frame,
        transform=types["geometry_msgs/msg/Transform"](
            translation=types["geometry_msgs/msg/Vector3"](
                x=position.x, y=position.y, z=position.z),
            rotation=orientation))
    return bytes(store.serialize_cdr(types[TF_TYPE](transforms=[transform]), TF_TYPE))
