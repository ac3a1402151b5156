"""rosbag2 bags in MCAP, without a ROS runtime.

A bag is a directory ``<name>/`` with ``metadata.yaml`` and ``<name>_0.mcap``, laid out as
``ros2 bag record -s mcap`` lays it out (rosbag2 Kilted, metadata version 9), so that
``ros2 bag``, the ``rosbags`` library and Foxglove open it as it is.

- :class:`BagWriter` / :class:`BagReader`: write and read bags of CDR-serialized messages;
- :func:`recover`: rebuild a bag whose writer was killed, from its complete chunks;
- :func:`message_definition`: a type's complete ``ros2msg`` definition from the installed files;
- :class:`QosProfile` / :class:`QosProfiles`: offered QoS as rosbag2 stores it;
- :class:`BagError`: every failure, with a message that names the file.

The storage format is one module, :mod:`kite_ros.recording.storage_mcap`, behind the small
protocol of :mod:`kite_ros.recording.protocol`; the bag picks it from :data:`STORAGE_PLUGINS`.
Nothing here imports rclpy (:mod:`kite_ros.bag_ros` is the rclpy side).
"""

from kite_ros.recording.bag import (
    STORAGE_PLUGINS,
    BagReader,
    BagWriter,
    RecoveryReport,
    TopicSummary,
    recover,
)
from kite_ros.recording.errors import BagError
from kite_ros.recording.metadata import METADATA_VERSION, BagMetadata
from kite_ros.recording.msgdefs import MessageDefinition, message_definition
from kite_ros.recording.protocol import BagMessage, StoragePlugin, TopicMetadata
from kite_ros.recording.qos import QosProfile, QosProfiles

__all__ = [
    "METADATA_VERSION",
    "STORAGE_PLUGINS",
    "BagError",
    "BagMessage",
    "BagMetadata",
    "BagReader",
    "BagWriter",
    "MessageDefinition",
    "QosProfile",
    "QosProfiles",
    "RecoveryReport",
    "StoragePlugin",
    "TopicMetadata",
    "TopicSummary",
    "message_definition",
    "recover",
]
