"""The small protocol between a bag and its storage format.

- A bag (:mod:`kite_ros.recording.bag`) is a directory with ``metadata.yaml`` and one storage
  file or more (a split bag), whose format ``metadata.yaml`` names (``storage_identifier``, as
  rosbag2's plugins).
- A storage format is one module that provides a :class:`StoragePlugin`: a
  :class:`StorageWriter`, a :class:`StorageReader` and a salvage function for a damaged file.
  The bag picks it from ``kite_ros.recording.bag.STORAGE_PLUGINS`` by identifier (writing, and
  reading a directory) or file extension (reading or recovering a single file); only MCAP
  today, :mod:`kite_ros.recording.storage_mcap`.
- The other types here are plain data.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator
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

    @property
    def size(self) -> int:
        """Bytes in the file so far (the open chunk not counted)."""

    @property
    def index_bytes(self) -> int:
        """Bytes of index kept in memory for the file's summary, the one part that grows."""

    @property
    def chunk_count(self) -> int:
        """Chunks written to the file so far."""

    def close(self, serialized_metadata: str) -> None:
        """Store the bag metadata (rosbag2's YAML) in the file and finalise it."""


class StorageReader(Protocol):
    """Reads one complete storage file."""

    path: Path

    def topics(self) -> list[TopicMetadata]:
        """Topics in the file, in registration order."""

    def definitions(self) -> dict[str, MessageDefinition]:
        """Return the stored definition of each type, by type name."""

    def summary(self) -> StorageSummary:
        """Return counts and time range."""

    def messages(self, topics: Iterable[str] | None = None) -> Iterator[BagMessage]:
        """Messages in log-time order, optionally of some topics only."""

    def close(self) -> None:
        """Release the file."""


@dataclass
class SalvageReport:
    """What a storage's salvage function found in a damaged file."""

    messages: int = 0
    complete_chunks: int = 0
    damaged_chunks: int = 0
    truncated_at: int | None = None
    """Offset of the first incomplete record, ``None`` if the file ended on a record boundary."""


#: ``salvage(path, on_topic, on_message)``: hand on every intact topic and message of a file.
Salvage = Callable[
    [Path, Callable[[TopicMetadata, MessageDefinition], None], Callable[[BagMessage], None]],
    SalvageReport,
]


@dataclass(frozen=True)
class StoragePlugin:
    """One storage format, as a row of ``STORAGE_PLUGINS``.

    ``open_writer(path, compression, chunk_size)`` creates a file (``compression`` and
    ``chunk_size`` as the format understands them), ``open_reader(path)`` opens a complete one,
    ``salvage`` reads what is intact in a damaged one.
    """

    identifier: str
    """``storage_identifier`` in ``metadata.yaml`` (rosbag2's plugin name)."""
    extension: str
    """File extension with its dot, ``.mcap``."""
    default_chunk_size: int
    """Bytes of uncompressed messages per chunk unless the writer is told otherwise."""
    open_writer: Callable[[Path, str, int], StorageWriter]
    open_reader: Callable[[Path], StorageReader]
    salvage: Salvage
