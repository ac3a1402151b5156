"""Bag directories as ``ros2 bag record -s mcap`` lays them out.

- ``<name>/metadata.yaml`` and ``<name>/<name>_0.mcap``;
- :class:`BagWriter` writes one, :class:`BagReader` reads one (metadata from ``metadata.yaml``,
  topics and messages from the storage file), :func:`recover` rebuilds one whose writer was
  killed;
- the storage format is a row of :data:`STORAGE_PLUGINS`, which all three use, chosen by the
  ``storage_identifier`` of ``metadata.yaml`` (or the file's extension), as rosbag2 chooses its
  storage plugin.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType

from kite_ros.recording.errors import BagError
from kite_ros.recording.metadata import (
    METADATA_FILENAME,
    BagMetadata,
    FileInformation,
    TopicInformation,
)
from kite_ros.recording.msgdefs import MessageDefinition, message_definition, type_hash
from kite_ros.recording.protocol import (
    BagMessage,
    SalvageReport,
    StoragePlugin,
    StorageReader,
    StorageWriter,
    TopicMetadata,
)
from kite_ros.recording.qos import QosProfiles
from kite_ros.recording.storage_mcap import PLUGIN as MCAP

#: Storage formats by ``storage_identifier``; the first is the default.
STORAGE_PLUGINS: dict[str, StoragePlugin] = {MCAP.identifier: MCAP}
DEFAULT_STORAGE = next(iter(STORAGE_PLUGINS))


def storage_plugin(identifier: str) -> StoragePlugin:
    """The plugin of ``identifier``; :class:`BagError` naming the supported ones."""
    try:
        return STORAGE_PLUGINS[identifier]
    except KeyError:
        raise BagError(f"storage '{identifier}' is not supported "
                       f"(supported: {', '.join(STORAGE_PLUGINS)})") from None


def _plugin_of_file(path: Path) -> StoragePlugin:
    for plugin in STORAGE_PLUGINS.values():
        if path.name.endswith(plugin.extension):
            return plugin
    raise BagError(f"{path}: not a storage file of a supported format "
                   f"({', '.join(p.extension for p in STORAGE_PLUGINS.values())})")


def storage_file_name(bag: Path, storage: str = DEFAULT_STORAGE) -> str:
    """``<name>_0.mcap`` for bag directory ``<name>``, as rosbag2 names its first file."""
    return f"{Path(bag).name}_0{storage_plugin(storage).extension}"


class BagWriter:
    """Write a rosbag2 bag directory with one MCAP file.

    Parameters
    ----------
    path
        The bag directory to create. It must not exist, or be an empty directory.
    compression
        MCAP chunk compression: ``"zstd"`` (default), ``"lz4"`` or ``"none"``.
    chunk_size
        Uncompressed bytes per chunk (default: the storage's). A SIGKILL loses at most the chunk
        being filled (and whatever came after the last :meth:`flush`).
    file_name
        Name of the storage file; default ``<name>_0.mcap``.
    storage
        A key of :data:`STORAGE_PLUGINS`; ``"mcap"``, the only one.

    Use as a context manager, or call :meth:`close`; only then are the MCAP summary and
    ``metadata.yaml`` written.

    """

    def __init__(
        self, path: str | os.PathLike[str], compression: str = "zstd",
        chunk_size: int | None = None, file_name: str | None = None,
        storage: str = DEFAULT_STORAGE,
    ) -> None:
        self.path = Path(path)
        self.plugin = storage_plugin(storage)
        if self.path.exists() and (not self.path.is_dir() or any(self.path.iterdir())):
            raise BagError(f"{self.path} exists already and is not an empty directory")
        try:
            self.path.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise BagError(f"cannot create bag directory {self.path}: {exc.strerror}") from None
        self.compression = compression
        self._storage: StorageWriter = self.plugin.open_writer(
            self.path / (file_name or storage_file_name(self.path, storage)), compression,
            chunk_size or self.plugin.default_chunk_size,
        )
        self._topics: dict[str, TopicMetadata] = {}
        self._counts: dict[str, int] = {}
        self._start_ns: int | None = None
        self._end_ns = 0
        self._closed = False

    @property
    def storage_path(self) -> Path:
        """The storage file."""
        return self._storage.path

    @property
    def message_count(self) -> int:
        """Messages written so far."""
        return sum(self._counts.values())

    def has_topic(self, name: str) -> bool:
        """Whether ``name`` was added."""
        return name in self._topics

    def add_topic(
        self,
        name: str,
        type: str,
        offered_qos_profiles: QosProfiles | None = None,
        serialization_format: str = "cdr",
        type_description_hash: str | None = None,
        definition: MessageDefinition | None = None,
    ) -> TopicMetadata:
        """Register a topic before writing to it.

        ``definition`` defaults to the complete ``ros2msg`` definition of ``type`` from the
        installed interface files (:func:`~kite_ros.recording.msgdefs.message_definition`),
        ``type_description_hash`` to the installed ``RIHS01_`` hash.
        """
        if type_description_hash is None:
            type_description_hash = type_hash(type)
        if self._closed:
            raise BagError(f"{self.path}: bag is closed")
        if name in self._topics:
            raise BagError(f"{self.path}: topic {name} added twice")
        topic = TopicMetadata(
            name=name, type=type, serialization_format=serialization_format,
            offered_qos_profiles=offered_qos_profiles or QosProfiles(),
            type_description_hash=type_description_hash,
        )
        self._storage.add_topic(topic, definition or message_definition(type))
        self._topics[name] = topic
        self._counts[name] = 0
        return topic

    def write(self, topic: str, data: bytes, log_time_ns: int, publish_time_ns: int = 0) -> None:
        """Append one CDR-serialized message; times in ns."""
        if topic not in self._counts:
            raise BagError(f"{self.path}: topic {topic} was not added")
        self._storage.write(topic, data, log_time_ns, publish_time_ns)
        self._counts[topic] += 1
        if self._start_ns is None or log_time_ns < self._start_ns:
            self._start_ns = log_time_ns
        if log_time_ns > self._end_ns:
            self._end_ns = log_time_ns

    def flush(self) -> None:
        """Write the chunk being filled, so that a SIGKILL from now on loses nothing so far."""
        self._storage.flush()

    def metadata(self) -> BagMetadata:
        """Return the bag's metadata as it stands."""
        start = self._start_ns or 0
        duration = self._end_ns - start if self._start_ns is not None else 0
        count = self.message_count
        file_name = self._storage.path.name
        return BagMetadata(
            storage_identifier=self.plugin.identifier,
            relative_file_paths=[file_name],
            starting_time_ns=start,
            duration_ns=duration,
            message_count=count,
            topics_with_message_count=[
                TopicInformation(t, self._counts[n]) for n, t in self._topics.items()
            ],
            files=[FileInformation(file_name, start, duration, count)],
        )

    def close(self) -> BagMetadata:
        """Finalise the MCAP file and write ``metadata.yaml``; safe to call twice."""
        metadata = self.metadata()
        if self._closed:
            return metadata
        self._closed = True
        self._storage.close(metadata.serialized())
        metadata.write(self.path)
        return metadata

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()


@dataclass(frozen=True)
class TopicSummary:
    """A topic of a bag: its metadata and message count."""

    metadata: TopicMetadata
    message_count: int

    @property
    def name(self) -> str:
        """Topic name."""
        return self.metadata.name

    @property
    def type(self) -> str:
        """Type name, ``pkg/msg/Type``."""
        return self.metadata.type


class BagReader:
    """Read a rosbag2 bag directory (or a single storage file of one, ``.mcap``).

    Raises :class:`BagError` for a missing or malformed ``metadata.yaml``, a missing, truncated
    or corrupt storage file, a storage not in :data:`STORAGE_PLUGINS`, or (in :meth:`messages`)
    an unknown topic.

    """

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = Path(path)
        if not self.path.exists():
            raise BagError(f"{self.path}: no such bag")
        if self.path.is_file():
            self.metadata: BagMetadata | None = None
            self.plugin = _plugin_of_file(self.path)
            files = [self.path]
        else:
            self.metadata = BagMetadata.read(self.path)
            try:
                self.plugin = storage_plugin(self.metadata.storage_identifier)
            except BagError as error:
                raise BagError(f"{self.path}: {error}") from None
            if self.metadata.compression_mode:
                raise BagError(f"{self.path}: rosbag2 {self.metadata.compression_mode} "
                               "compression is not supported (MCAP chunk compression is)")
            files = [self.path / Path(p).name for p in self.metadata.relative_file_paths]
            if not files:
                raise BagError(f"{self.path}: metadata.yaml lists no storage file")
        if len(files) != 1:
            raise BagError(f"{self.path}: split bags ({len(files)} files) are not supported")
        if not files[0].is_file():
            raise BagError(f"{self.path}: storage file {files[0].name} is missing")
        self._storage: StorageReader = self.plugin.open_reader(files[0])
        summary = self._storage.summary()
        self._topics = [
            TopicSummary(t, summary.topic_message_counts.get(t.name, 0))
            for t in self._storage.topics()
        ]
        self.message_count = summary.message_count
        self.start_time_ns = summary.start_time_ns
        self.end_time_ns = summary.end_time_ns

    @property
    def storage_identifier(self) -> str:
        """The storage format, as ``metadata.yaml`` names it (``mcap``)."""
        return self.plugin.identifier

    @property
    def storage_path(self) -> Path:
        """The storage file."""
        return self._storage.path

    @property
    def topics(self) -> list[TopicSummary]:
        """Topics with types, QoS and counts."""
        return list(self._topics)

    def topic(self, name: str) -> TopicSummary:
        """One topic; :class:`BagError` if the bag does not have it."""
        for topic in self._topics:
            if topic.name == name:
                return topic
        known = ", ".join(self.topic_names) or "none"
        raise BagError(f"{self.path}: no topic {name} (the bag has: {known})")

    @property
    def topic_names(self) -> list[str]:
        """Names of the topics."""
        return [t.name for t in self._topics]

    @property
    def duration_ns(self) -> int:
        """Last minus first log time."""
        return self.end_time_ns - self.start_time_ns

    def definitions(self) -> dict[str, MessageDefinition]:
        """Return the schema of each type, as stored."""
        return self._storage.definitions()

    def messages(self, topics: Iterable[str] | None = None) -> Iterator[BagMessage]:
        """Messages in log-time order, of all topics or of ``topics`` (each must exist)."""
        if topics is not None:
            topics = list(topics)
            for name in topics:
                self.topic(name)
        return self._storage.messages(topics)

    def close(self) -> None:
        """Close the file."""
        self._storage.close()

    def __enter__(self) -> BagReader:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()


@dataclass(frozen=True)
class RecoveryReport:
    """Outcome of :func:`recover`."""

    bag: Path
    recovered_messages: int
    complete_chunks: int
    damaged_chunks: int
    truncated_at: int | None
    original: Path
    topics: dict[str, int] = field(default_factory=dict)


def _storage_file_of(bag: Path) -> Path:
    """The one storage file of ``bag`` (no ``metadata.yaml`` to name it after a SIGKILL)."""
    if bag.is_file():
        return bag
    if not bag.is_dir():
        raise BagError(f"{bag}: no such bag")
    for plugin in STORAGE_PLUGINS.values():
        expected = bag / storage_file_name(bag, plugin.identifier)
        if expected.is_file():
            return expected
    extensions = tuple(p.extension for p in STORAGE_PLUGINS.values())
    candidates = sorted(p for p in bag.iterdir() if p.is_file() and p.name.endswith(extensions))
    if len(candidates) != 1:
        raise BagError(f"{bag}: expected one storage file ({', '.join(extensions)}), "
                       f"found {len(candidates)}")
    return candidates[0]


def recover(bag: str | os.PathLike[str], compression: str = "zstd") -> RecoveryReport:
    """Rebuild a bag whose storage file was cut short (writer killed) or has damaged chunks.

    Every message of every intact chunk (the storage plugin's ``salvage``) is copied into a new,
    finalised file of the same format (for MCAP: indexes, statistics, summary, ``rosbag2``
    record) that takes the original's name, and ``metadata.yaml`` is written. The original file
    is kept beside it as ``<name>_0.mcap.orig``. Raises :class:`BagError` if there is nothing
    to recover from.
    """
    bag_dir = Path(bag)
    source = _storage_file_of(bag_dir)
    plugin = _plugin_of_file(source)
    bag_dir = source.parent
    original = source.with_name(source.name + ".orig")
    if original.exists():
        raise BagError(f"{original} exists: a recovery was started before; move it away first")
    staging = bag_dir / ".recovering"
    if staging.exists():
        raise BagError(f"{staging} exists: remove it first")
    writer = BagWriter(staging, compression=compression, file_name=source.name,
                       storage=plugin.identifier)
    counts: dict[str, int] = {}

    def on_topic(topic: TopicMetadata, definition: MessageDefinition) -> None:
        writer.add_topic(topic.name, topic.type, topic.offered_qos_profiles,
                         topic.serialization_format, topic.type_description_hash, definition)
        counts[topic.name] = 0

    def on_message(message: BagMessage) -> None:
        writer.write(message.topic, message.data, message.log_time_ns, message.publish_time_ns)
        counts[message.topic] += 1

    try:
        report: SalvageReport = plugin.salvage(source, on_topic, on_message)
        writer.close()
        if not counts:
            raise BagError(f"{source}: no intact topic or message to recover")
    except BaseException:
        with contextlib.suppress(Exception):
            writer.close()
        _remove_tree(staging)
        raise
    source.replace(original)
    (staging / source.name).replace(source)
    (staging / METADATA_FILENAME).replace(bag_dir / METADATA_FILENAME)
    _remove_tree(staging)
    return RecoveryReport(
        bag=bag_dir, recovered_messages=report.messages, complete_chunks=report.complete_chunks,
        damaged_chunks=report.damaged_chunks, truncated_at=report.truncated_at,
        original=original, topics=counts,
    )


def _remove_tree(path: Path) -> None:
    if not path.exists():
        return
    for child in path.iterdir():
        child.unlink()
    path.rmdir()


__all__ = [
    "DEFAULT_STORAGE",
    "METADATA_FILENAME",
    "STORAGE_PLUGINS",
    "BagReader",
    "BagWriter",
    "RecoveryReport",
    "TopicSummary",
    "recover",
    "storage_file_name",
    "storage_plugin",
]
