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
import heapq
import numbers
import os
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType
from typing import Any

from kite_ros.recording.errors import BagError, StorageWriteError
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


@dataclass
class _FileSpan:
    """One storage file of a bag being written: its name, time range and count."""

    name: str
    start_ns: int | None = None
    end_ns: int = 0
    count: int = 0

    def info(self) -> FileInformation:
        start = self.start_ns or 0
        duration = self.end_ns - start if self.start_ns is not None else 0
        return FileInformation(self.name, start, duration, self.count)


class BagWriter:
    """Write a rosbag2 bag directory: one MCAP file, or several (a split bag).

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
        Name of the (first) storage file; default ``<name>_0.mcap``.
    storage
        A key of :data:`STORAGE_PLUGINS`; ``"mcap"``, the only one.
    max_bag_size
        Bytes after which the storage file is finalised and the next one begun,
        ``<name>_1.mcap``, ... (rosbag2's ``max_bag_size``; 0: never split on size). A file ends
        up to one chunk larger: the size is checked before each message.
    max_bag_duration_ns
        Log-time span of one storage file (rosbag2's ``max_bag_duration``; 0: never split on
        time).

    Each storage file is a complete MCAP (summary, statistics, ``rosbag2`` record) with every
    topic registered, and ``metadata.yaml`` lists them all (``relative_file_paths``, ``files``),
    rewritten at each split. Use as a context manager, or call :meth:`close`; only then is the
    last file finalised. A write that fails (a full disk) raises
    :class:`~kite_ros.recording.errors.StorageWriteError`; the bag is then :attr:`failed` and
    :meth:`close` writes nothing more.

    """

    def __init__(
        self, path: str | os.PathLike[str], compression: str = "zstd",
        chunk_size: int | None = None, file_name: str | None = None,
        storage: str = DEFAULT_STORAGE, max_bag_size: int = 0, max_bag_duration_ns: int = 0,
    ) -> None:
        self.path = Path(path)
        self.plugin = storage_plugin(storage)
        if max_bag_size < 0 or max_bag_duration_ns < 0:
            raise BagError(f"{self.path}: max_bag_size and max_bag_duration must be >= 0")
        if self.path.exists() and (not self.path.is_dir() or any(self.path.iterdir())):
            raise BagError(f"{self.path} exists already and is not an empty directory")
        try:
            self.path.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise BagError(f"cannot create bag directory {self.path}: {exc.strerror}") from None
        self.compression = compression
        self.chunk_size = chunk_size or self.plugin.default_chunk_size
        self.max_bag_size = max_bag_size
        self.max_bag_duration_ns = max_bag_duration_ns
        self._topics: dict[str, TopicMetadata] = {}
        self._definitions: dict[str, MessageDefinition] = {}
        self._counts: dict[str, int] = {}
        self._files: list[_FileSpan] = []
        self._closed = False
        self.failed: BagError | None = None
        """The write error that stopped the bag, if one did."""
        self._storage: StorageWriter = self._open_file(
            file_name or storage_file_name(self.path, storage))

    def _open_file(self, name: str) -> StorageWriter:
        with self._guarded():
            storage = self.plugin.open_writer(self.path / name, self.compression,
                                              self.chunk_size)
            self._files.append(_FileSpan(name))
            for topic_name, topic in self._topics.items():
                storage.add_topic(topic, self._definitions[topic_name])
        return storage

    @contextlib.contextmanager
    def _guarded(self) -> Iterator[None]:
        """Around each storage call: a write error marks the bag failed, and is raised."""
        if self.failed is not None:
            raise self.failed
        try:
            yield
        except StorageWriteError as error:
            self.failed = error
            raise

    @property
    def storage_path(self) -> Path:
        """The storage file being written."""
        return self._storage.path

    @property
    def storage_paths(self) -> list[Path]:
        """Every storage file so far, in order."""
        return [self.path / span.name for span in self._files]

    @property
    def index_bytes(self) -> int:
        """Bytes of index the current storage file keeps for its summary (its chunks' only).

        The one part of a bag's memory that grows with the file; a split starts it again.
        """
        return self._storage.index_bytes

    @property
    def chunk_count(self) -> int:
        """Chunks in the current storage file so far."""
        return self._storage.chunk_count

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
        definition = definition or message_definition(type)
        with self._guarded():
            self._storage.add_topic(topic, definition)
        self._topics[name] = topic
        self._definitions[name] = definition
        self._counts[name] = 0
        return topic

    def _split_due(self, log_time_ns: int) -> bool:
        span = self._files[-1]
        if span.count == 0:
            return False
        if self.max_bag_size and self._storage.size >= self.max_bag_size:
            return True
        return bool(self.max_bag_duration_ns and span.start_ns is not None
                    and log_time_ns - span.start_ns >= self.max_bag_duration_ns)

    def split(self) -> None:
        """Finalise the storage file being written and begin the next one."""
        metadata = self.metadata()
        with self._guarded():
            self._storage.close(metadata.serialized())
        self._storage = self._open_file(
            f"{self.path.name}_{len(self._files)}{self.plugin.extension}")
        with self._guarded():
            self.metadata().write(self.path)

    def write(self, topic: str, data: bytes, log_time_ns: int, publish_time_ns: int = 0) -> None:
        """Append one CDR-serialized message; times in ns, integers in [0, 2⁶⁴)."""
        if topic not in self._counts:
            raise BagError(f"{self.path}: topic {topic} was not added")
        # Checked before the storage sees them: MCAP stores unsigned 64-bit times, and a bad
        # one left in the open chunk would fail its every later flush and the close. Plain ints
        # in range first, at once: the general check took a third of a write's own time.
        if not (type(log_time_ns) is int and type(publish_time_ns) is int
                and 0 <= log_time_ns < 2**64 and 0 <= publish_time_ns < 2**64):
            log_time_ns, publish_time_ns = self._checked_times(topic, log_time_ns,
                                                               publish_time_ns)
        if (self.max_bag_size or self.max_bag_duration_ns) and self._split_due(log_time_ns):
            self.split()
        # _guarded's rule, inline: a generator context manager a message cost as much again
        # as the rest of this method.
        if self.failed is not None:
            raise self.failed
        try:
            self._storage.write(topic, data, log_time_ns, publish_time_ns)
        except StorageWriteError as error:
            self.failed = error
            raise
        self._counts[topic] += 1
        span = self._files[-1]
        span.count += 1
        if span.start_ns is None or log_time_ns < span.start_ns:
            span.start_ns = log_time_ns
        span.end_ns = max(span.end_ns, log_time_ns)

    def _checked_times(self, topic: str, log_time_ns: Any,
                       publish_time_ns: Any) -> tuple[int, int]:
        """Both times as ``int``; :class:`BagError` unless integers (any ``Integral``) in [0, 2⁶⁴).

        ``int``: a NumPy integer kept as it came reached ``metadata.yaml``, which YAML cannot
        write, and the bag did not close.
        """
        for name, value in (("log time", log_time_ns), ("publish time", publish_time_ns)):
            if not isinstance(value, numbers.Integral) or not 0 <= int(value) < 2**64:
                raise BagError(f"{self.path}: {topic}: {name} {value!r} ns is not an integer "
                               "in [0, 2^64)")
        return int(log_time_ns), int(publish_time_ns)

    def flush(self) -> None:
        """Write the chunk being filled, so that a SIGKILL from now on loses nothing so far."""
        with self._guarded():
            self._storage.flush()

    def metadata(self) -> BagMetadata:
        """Return the bag's metadata as it stands."""
        files = [span.info() for span in self._files]
        written = [span for span in self._files if span.start_ns is not None]
        start = min((span.start_ns or 0 for span in written), default=0)
        end = max((span.end_ns for span in written), default=0)
        return BagMetadata(
            storage_identifier=self.plugin.identifier,
            relative_file_paths=[f.path for f in files],
            starting_time_ns=start,
            duration_ns=end - start,
            message_count=self.message_count,
            topics_with_message_count=[
                TopicInformation(t, self._counts[n]) for n, t in self._topics.items()
            ],
            files=files,
        )

    def close(self) -> BagMetadata:
        """Finalise the storage file and write ``metadata.yaml``; safe to call twice.

        A bag that :attr:`failed` is left as it is (its complete chunks for ``kite-bag
        recover``); a failure now raises :class:`~kite_ros.recording.errors.StorageWriteError`.
        """
        metadata = self.metadata()
        if self._closed or self.failed is not None:
            self._closed = True
            return metadata
        self._closed = True
        with self._guarded():
            self._storage.close(metadata.serialized())
        with self._guarded():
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
    """Read a rosbag2 bag directory, split or not (or a single storage file of one, ``.mcap``).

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
        for file in files:
            if not file.is_file():
                raise BagError(f"{self.path}: storage file {file.name} is missing")
        self._storages: list[StorageReader] = []
        try:
            for file in files:
                self._storages.append(self.plugin.open_reader(file))
        except BagError:
            self.close()
            raise
        self._storage = self._storages[0]
        topics: dict[str, TopicMetadata] = {}
        counts: dict[str, int] = {}
        starts, ends = [], []
        self.message_count = 0
        for storage in self._storages:
            summary = storage.summary()
            for topic in storage.topics():
                topics.setdefault(topic.name, topic)
                counts[topic.name] = counts.get(topic.name, 0) + \
                    summary.topic_message_counts.get(topic.name, 0)
            self.message_count += summary.message_count
            if summary.message_count:
                starts.append(summary.start_time_ns)
                ends.append(summary.end_time_ns)
        self._topics = [TopicSummary(t, counts[name]) for name, t in topics.items()]
        self.start_time_ns = min(starts, default=0)
        self.end_time_ns = max(ends, default=0)

    @property
    def storage_identifier(self) -> str:
        """The storage format, as ``metadata.yaml`` names it (``mcap``)."""
        return self.plugin.identifier

    @property
    def storage_path(self) -> Path:
        """The (first) storage file."""
        return self._storage.path

    @property
    def storage_paths(self) -> list[Path]:
        """Every storage file, in order (more than one: a split bag)."""
        return [storage.path for storage in self._storages]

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
        definitions: dict[str, MessageDefinition] = {}
        for storage in self._storages:
            for name, definition in storage.definitions().items():
                definitions.setdefault(name, definition)
        return definitions

    def messages(self, topics: Iterable[str] | None = None) -> Iterator[BagMessage]:
        """Messages in log-time order, of all topics or of ``topics`` (each must exist)."""
        if topics is not None:
            topics = list(topics)
            for name in topics:
                self.topic(name)
        if len(self._storages) == 1:
            return self._storage.messages(topics)
        # A split bag's files follow each other in time; a merge keeps log-time order across a
        # boundary all the same. Each file reads only the selected topics it has.
        selected = None if topics is None else set(topics)
        streams = [storage.messages(None if selected is None else
                                    [t.name for t in storage.topics() if t.name in selected])
                   for storage in self._storages]
        return heapq.merge(*streams, key=lambda message: message.log_time_ns)

    def close(self) -> None:
        """Close the files."""
        for storage in self._storages:
            storage.close()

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
    originals: list[Path]
    """The source files: renamed ``*.orig`` (in place), or where they were (``output``)."""
    topics: dict[str, int] = field(default_factory=dict)


def _storage_files_of(bag: Path) -> list[Path]:
    """The storage files of ``bag`` in order (no ``metadata.yaml`` to name them after a SIGKILL).

    ``<name>_0.mcap``, ``<name>_1.mcap``, ... as the writer names them (a split bag), else the
    one storage file the directory has.
    """
    if bag.is_file():
        return [bag]
    if not bag.is_dir():
        raise BagError(f"{bag}: no such bag")
    for plugin in STORAGE_PLUGINS.values():
        numbered: list[Path] = []
        while (candidate := bag / f"{bag.name}_{len(numbered)}{plugin.extension}").is_file():
            numbered.append(candidate)
        if numbered:
            return numbered
    extensions = tuple(p.extension for p in STORAGE_PLUGINS.values())
    candidates = sorted(p for p in bag.iterdir() if p.is_file() and p.name.endswith(extensions))
    if len(candidates) != 1:
        raise BagError(f"{bag}: expected one storage file ({', '.join(extensions)}), "
                       f"found {len(candidates)}")
    return candidates


def recover(bag: str | os.PathLike[str], compression: str = "zstd",
            output: str | os.PathLike[str] | None = None) -> RecoveryReport:
    """Rebuild a bag whose storage file was cut short (writer killed) or has damaged chunks.

    Every message of every intact chunk of every storage file (the storage plugin's
    ``salvage``; a split bag's files in order) is copied into one new, finalised file of the
    same format (for MCAP: indexes, statistics, summary, ``rosbag2`` record), with
    ``metadata.yaml``. With ``output``, that is a new bag directory and the original is not
    touched (a full disk: write it elsewhere). Without, it is built in ``<bag>/.recovering``
    and then takes the first file's name, the originals kept beside it as ``*.orig``.

    On any failure (nothing to recover, a full disk) nothing is left behind that blocks a
    retry: the staging directory, or the ``output`` this call created, is removed and the
    originals are where they were. Raises :class:`BagError`.
    """
    sources = _storage_files_of(Path(bag))
    plugin = _plugin_of_file(sources[0])
    bag_dir = sources[0].parent
    if output is not None:
        target = Path(output)
        if target.exists() and (not target.is_dir() or any(target.iterdir())):
            raise BagError(f"{target} exists already and is not an empty directory")
        file_name = storage_file_name(target, plugin.identifier)
    else:
        target = bag_dir / ".recovering"
        file_name = sources[0].name
        for source in sources:
            original = source.with_name(source.name + ".orig")
            if original.exists():
                raise BagError(f"{original} exists: a recovery was started before; "
                               "move it away first")
        if target.exists():
            raise BagError(f"{target} exists: remove it first")
    created = not target.exists()
    counts: dict[str, int] = {}
    total = SalvageReport()
    try:
        writer = BagWriter(target, compression=compression, file_name=file_name,
                           storage=plugin.identifier)
        try:
            def on_topic(topic: TopicMetadata, definition: MessageDefinition) -> None:
                if not writer.has_topic(topic.name):
                    writer.add_topic(topic.name, topic.type, topic.offered_qos_profiles,
                                     topic.serialization_format, topic.type_description_hash,
                                     definition)
                    counts[topic.name] = 0

            def on_message(message: BagMessage) -> None:
                writer.write(message.topic, message.data, message.log_time_ns,
                             message.publish_time_ns)
                counts[message.topic] += 1

            for source in sources:
                report: SalvageReport = plugin.salvage(source, on_topic, on_message)
                total.messages += report.messages
                total.complete_chunks += report.complete_chunks
                total.damaged_chunks += report.damaged_chunks
                if report.truncated_at is not None:
                    total.truncated_at = report.truncated_at
            writer.close()
        except BaseException:
            with contextlib.suppress(Exception):
                writer.close()  # the file is removed below; this only releases it
            raise
        if not counts:
            raise BagError(f"{sources[0]}: no intact topic or message to recover")
    except BaseException as error:
        _remove_tree(target, keep_directory=not created)
        if isinstance(error, StorageWriteError):
            raise StorageWriteError(f"recovery failed: {error}; nothing was changed"
                                    + ("" if output is not None else
                                       " (write it elsewhere: --output DIR)")) from None
        raise
    if output is not None:
        return RecoveryReport(
            bag=target, recovered_messages=total.messages,
            complete_chunks=total.complete_chunks, damaged_chunks=total.damaged_chunks,
            truncated_at=total.truncated_at, originals=sources, topics=counts)
    originals = [source.with_name(source.name + ".orig") for source in sources]
    for source, original in zip(sources, originals, strict=True):
        source.replace(original)
    (target / file_name).replace(bag_dir / file_name)
    (target / METADATA_FILENAME).replace(bag_dir / METADATA_FILENAME)
    _remove_tree(target)
    return RecoveryReport(
        bag=bag_dir, recovered_messages=total.messages, complete_chunks=total.complete_chunks,
        damaged_chunks=total.damaged_chunks, truncated_at=total.truncated_at,
        originals=originals, topics=counts,
    )


def _remove_tree(path: Path, keep_directory: bool = False) -> None:
    """Remove the files of a flat directory this module wrote, and the directory itself."""
    if not path.exists():
        return
    for child in path.iterdir():
        child.unlink()
    if not keep_directory:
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
