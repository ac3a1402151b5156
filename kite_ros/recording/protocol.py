"""The small protocol between a bag and its storage format.

A bag (:mod:`kite_ros.recording.bag`) is a directory with ``metadata.yaml`` and one storage file;
the storage format is one module behind :class:`StorageWriter` / :class:`StorageReader`
(only MCAP today, :mod:`kite_ros.recording.storage_mcap`). The types here are plain data.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

from kite_ros.recording.msgdefs import MessageDefinition
from kite_ros.recording.qos import QosProfiles


@dataclass(frozen=True)
class TopicMetadata:
    """What rosbag2 keeps per topic; ``type`` is ``pkg/msg/Type``."""

    name: str
    type: str
    serialization_format: str = "cdr"
    offered_qos_profiles: QosProfiles = field(default_factory=QosProfiles)
    type_description_hash: str = ""


@dataclass(frozen=True)
class BagMessage:
    """One serialized message; times in ns since the epoch (or of the sim clock)."""

    topic: str
    data: bytes
    log_time_ns: int
    publish_time_ns: int


@dataclass(frozen=True)
class StorageSummary:
    """Counts and time range of one storage file (``0, 0`` for an empty file)."""

    message_count: int
    start_time_ns: int
    end_time_ns: int
    topic_message_counts: dict[str, int]


class StorageWriter(Protocol):
    """Writes one storage file of a bag."""

    path: Path

    def add_topic(self, topic: TopicMetadata, definition: MessageDefinition) -> None:
        """Register a topic with the complete definition of its type."""

    def write(self, topic: str, data: bytes, log_time_ns: int, publish_time_ns: int) -> None:
        """Append one serialized message of a registered topic."""

    def flush(self) -> None:
        """Put everything buffered (the open chunk) into the file."""

    def close(self, serialized_metadata: str) -> None:
        """Store the bag metadata (rosbag2's YAML) in the file and finalise it."""


class StorageReader(Protocol):
    """Reads one complete storage file."""

    path: Path

    def topics(self) -> list[TopicMetadata]:
        """Topics in the file, in registration order."""

    def summary(self) -> StorageSummary:
        """Return counts and time range."""

    def messages(self, topics: Iterable[str] | None = None) -> Iterator[BagMessage]:
        """Messages in log-time order, optionally of some topics only."""

    def close(self) -> None:
        """Release the file."""
