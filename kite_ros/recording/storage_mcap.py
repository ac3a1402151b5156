"""MCAP storage, laid out as rosbag2's ``rosbag2_storage_mcap`` plugin lays it out.

- Header profile ``ros2``; one Schema per message type, ``name`` the type
  (``geometry_msgs/msg/PoseStamped``), ``encoding`` ``ros2msg`` (or ``ros2idl``), ``data`` the
  complete definition (:mod:`kite_ros.recording.msgdefs`).
- One Channel per topic, ``message_encoding`` ``cdr``, metadata ``offered_qos_profiles`` (a YAML
  string) and ``topic_type_hash``.
- Messages with ``log_time`` = receive time and ``publish_time`` = send time, in chunks
  (zstd, lz4 or none) with CRCs; chunk and message indexes, statistics and summary offsets.
- A Metadata record ``rosbag2`` whose ``serialized_metadata`` is the bag's metadata YAML.

Every completed chunk goes to the operating system as soon as it is complete (the file is
unbuffered in user space), so a process killed by SIGKILL leaves all completed chunks on disk;
:func:`recover` rebuilds a finalised file from them.
"""

from __future__ import annotations

import functools
import io
import mmap
import os
import struct
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path
from typing import BinaryIO

import mcap
from mcap.data_stream import ReadDataStream, RecordBuilder
from mcap.opcode import Opcode
from mcap.reader import make_reader
from mcap.records import Channel, Chunk, ChunkIndex, Message, MessageIndex, Schema
from mcap.stream_reader import breakup_chunk
from mcap.writer import CompressionType, Writer

from kite_ros.recording.errors import BagError, StorageWriteError
from kite_ros.recording.msgdefs import MessageDefinition
from kite_ros.recording.protocol import (
    BagMessage,
    SalvageReport,
    StoragePlugin,
    StorageSummary,
    TopicMetadata,
)
from kite_ros.recording.qos import QosProfiles

STORAGE_IDENTIFIER = "mcap"
FILE_EXTENSION = ".mcap"
PROFILE = "ros2"
MESSAGE_ENCODING = "cdr"
METADATA_RECORD = "rosbag2"
QOS_KEY = "offered_qos_profiles"
TYPE_HASH_KEY = "topic_type_hash"
MAGIC = bytes([137, 77, 67, 65, 80, 48, 13, 10])
COMPRESSIONS = {
    "zstd": CompressionType.ZSTD,
    "lz4": CompressionType.LZ4,
    "none": CompressionType.NONE,
}
#: mcap-cpp's default chunk size, which rosbag2 keeps.
DEFAULT_CHUNK_SIZE = 768 * 1024


@functools.cache
def _library() -> str:
    # Once per process: importlib.metadata keeps what each lookup reads, and a split bag opens a
    # file every max_bag_duration (12 kB per 16 files, measured).
    from importlib.metadata import version

    return f"kite_ros {version('kite_ros')}; {mcap.writer.LIBRARY_IDENTIFIER}"


class _UnbufferedFile:
    """A write-only file with no user-space buffer: each write reaches the kernel at once.

    The mcap writer buffers a chunk in memory and writes it whole, so this costs a handful of
    system calls per chunk and means that a SIGKILL loses only the chunk still being filled.
    """

    def __init__(self, path: Path) -> None:
        self._fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
        self._position = 0

    def write(self, data: bytes) -> int:
        view = memoryview(data)
        while view:
            written = os.write(self._fd, view)
            view = view[written:]
        self._position += len(data)
        return len(data)

    def tell(self) -> int:
        return self._position

    def flush(self) -> None:
        """Nothing is buffered."""

    def fsync(self) -> None:
        os.fsync(self._fd)

    def close(self) -> None:
        os.close(self._fd)


class _PackedChunkIndexes:
    """Stands in for the mcap writer's list of Chunk Index records: it keeps their bytes.

    A one-file bag must keep one Chunk Index per chunk until the summary is written: 73 bytes
    + 10 per channel with messages in the chunk + the compression's name (177 B for 10 topics
    and zstd). mcap's writer keeps each as a dataclass with a dict and boxed ints, ~1 kB
    (tracemalloc: 62 kB/min at the suite's rate, one chunk a second). ``append`` serializes the
    record at once; ``finish`` iterates and calls ``write`` on each item, so the one item is
    this object, which writes them all.
    """

    def __init__(self) -> None:
        self.records = bytearray()
        self.count = 0

    def append(self, index: ChunkIndex) -> None:
        builder = RecordBuilder()
        index.write(builder)
        self.records += builder.end()
        self.count += 1

    def __len__(self) -> int:
        return self.count

    def __iter__(self) -> Iterator[_PackedChunkIndexes]:
        return iter((self,))

    def write(self, stream: RecordBuilder) -> None:
        stream.write(self.records)


#: The writer's private list that :class:`_PackedChunkIndexes` replaces (mcap is pinned; a test
#: checks the summary it writes).
_CHUNK_INDEXES_ATTRIBUTE = "_Writer__chunk_indices"

_MESSAGE_HEAD = struct.Struct("<BQHIQQ")
"""A Message record's head: opcode, record length, channel id, sequence, log and publish time
(what ``mcap.records.Message.write`` writes field by field, then the data)."""
_MESSAGE_FIELDS_SIZE = _MESSAGE_HEAD.size - 9  # the record length counts what follows it


class _MessageAppender:
    """``Writer.add_message`` for the chunked writer, in a few calls instead of about twenty.

    The recorder writes each message of the suite on its loop's pace (17 a period): mcap's
    method builds a ``Message`` dataclass and writes it through five ``RecordBuilder`` calls
    that each ``struct.pack`` one field, then seeks back to patch the length. This packs the
    head at once and updates the same state (statistics, the chunk's times and message index),
    so the file is byte for byte what ``add_message`` writes (a test compares them); the chunk
    is closed by the writer's own method, as ``add_message`` closes it.
    """

    def __init__(self, writer: Writer, chunk_size: int) -> None:
        self._statistics = writer._Writer__statistics  # type: ignore[attr-defined]
        self._chunk = writer._Writer__chunk_builder  # type: ignore[attr-defined]
        self._finalize_chunk = writer._Writer__finalize_chunk  # type: ignore[attr-defined]
        self._chunk_size = chunk_size

    def __call__(self, channel_id: int, log_time: int, data: bytes, publish_time: int) -> None:
        stats, chunk = self._statistics, self._chunk
        if stats.message_count == 0 or log_time < stats.message_start_time:
            stats.message_start_time = log_time
        if log_time > stats.message_end_time:
            stats.message_end_time = log_time
        stats.channel_message_counts[channel_id] += 1
        stats.message_count += 1
        if chunk.num_messages == 0 or log_time < chunk.message_start_time:
            chunk.message_start_time = log_time
        if log_time > chunk.message_end_time:
            chunk.message_end_time = log_time
        buffer = chunk.record_writer._buffer
        offset = buffer.tell()
        index = chunk.message_indices.get(channel_id)
        if index is None:
            index = chunk.message_indices[channel_id] = MessageIndex(channel_id, [])
        index.records.append((log_time, offset))
        chunk.num_messages += 1
        buffer.write(_MESSAGE_HEAD.pack(Opcode.MESSAGE, _MESSAGE_FIELDS_SIZE + len(data),
                                        channel_id, 0, log_time, publish_time))
        buffer.write(data)
        if offset + _MESSAGE_HEAD.size + len(data) > self._chunk_size:
            self._finalize_chunk()


class McapStorageWriter:
    """Writes one MCAP file of a rosbag2 bag (see the module docstring for the layout).

    Parameters
    ----------
    path
        The ``.mcap`` file to create; it must not exist.
    compression
        ``"zstd"``, ``"lz4"`` or ``"none"``: chunk compression.
    chunk_size
        Bytes of uncompressed records after which a chunk is closed and written.

    """

    def __init__(self, path: Path, compression: str = "zstd", chunk_size: int = DEFAULT_CHUNK_SIZE):
        if compression not in COMPRESSIONS:
            raise BagError(
                f"compression must be one of {sorted(COMPRESSIONS)}, got {compression!r}"
            )
        if chunk_size <= 0:
            raise BagError(f"chunk_size must be positive, got {chunk_size}")
        self.path = Path(path)
        try:
            self._file = _UnbufferedFile(self.path)
        except FileExistsError:
            raise BagError(f"{self.path} exists already") from None
        except OSError as exc:
            raise BagError(f"cannot create {self.path}: {exc.strerror}") from None
        self._writer = Writer(
            self._file,  # type: ignore[arg-type]
            chunk_size=chunk_size,
            compression=COMPRESSIONS[compression],
            enable_crcs=True,
        )
        if getattr(self._writer, _CHUNK_INDEXES_ATTRIBUTE, None) != []:
            raise RuntimeError(f"mcap {mcap.__version__}: its Writer has no empty "
                               f"{_CHUNK_INDEXES_ATTRIBUTE} list to replace")
        self._chunk_indexes = _PackedChunkIndexes()
        setattr(self._writer, _CHUNK_INDEXES_ATTRIBUTE, self._chunk_indexes)
        self._add_message: Callable[[int, int, bytes, int], None]
        try:
            self._add_message = _MessageAppender(self._writer, chunk_size)
        except AttributeError:  # another mcap's Writer: its own add_message, the same bytes
            self._add_message = self._writer.add_message
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._closed = False
        try:
            self._writer.start(profile=PROFILE, library=_library())
        except OSError as exc:
            raise self._failure(exc) from None

    def _failure(self, exc: OSError) -> StorageWriteError:
        """The one error of a failed write (ENOSPC, EIO, ...); the file is closed, as it is.

        Everything the file held before (complete chunks) stays for ``kite-bag recover``;
        nothing more is written to it, not even the summary, which would fail the same way.
        """
        if not self._closed:
            self._closed = True
            self._file.close()
        return StorageWriteError(f"cannot write {self.path}: {exc.strerror or exc}")

    def add_topic(self, topic: TopicMetadata, definition: MessageDefinition) -> None:
        """Register a topic (a Channel), and its type's Schema the first time the type is seen."""
        if topic.name in self._channels:
            raise BagError(f"topic {topic.name} is registered already")
        self._check_open()
        try:
            schema_id = self._schemas.get(topic.type)
            if schema_id is None:
                schema_id = self._writer.register_schema(
                    name=topic.type, encoding=definition.encoding, data=definition.text.encode()
                )
                self._schemas[topic.type] = schema_id
            self._channels[topic.name] = self._writer.register_channel(
                topic=topic.name,
                message_encoding=topic.serialization_format,
                schema_id=schema_id,
                metadata={
                    QOS_KEY: topic.offered_qos_profiles.to_yaml(),
                    TYPE_HASH_KEY: topic.type_description_hash,
                },
            )
        except OSError as exc:
            raise self._failure(exc) from None

    @property
    def size(self) -> int:
        """Bytes in the file so far (the open chunk not counted)."""
        return self._file.tell()

    @property
    def index_bytes(self) -> int:
        """Bytes of Chunk Index records held for the summary (one per chunk written so far)."""
        return len(self._chunk_indexes.records)

    @property
    def chunk_count(self) -> int:
        """Chunks written so far."""
        return self._chunk_indexes.count

    def _check_open(self) -> None:
        if self._closed:
            raise BagError(f"{self.path}: the storage file is closed")

    def write(self, topic: str, data: bytes, log_time_ns: int, publish_time_ns: int) -> None:
        """Append one message; :class:`BagError` for an unregistered topic."""
        try:
            channel_id = self._channels[topic]
        except KeyError:
            raise BagError(f"topic {topic} was not added to the bag") from None
        self._check_open()
        try:
            self._add_message(channel_id, log_time_ns, data, publish_time_ns)
        except OSError as exc:
            raise self._failure(exc) from None

    def flush(self) -> None:
        """Close the open chunk and write it (a SIGKILL after this loses nothing so far)."""
        self._check_open()
        try:
            self._writer.flush()
        except OSError as exc:
            raise self._failure(exc) from None

    def close(self, serialized_metadata: str) -> None:
        """Write the ``rosbag2`` metadata record, the last chunk and the summary; fsync.

        :class:`BagError` naming the file and the cause if that fails (a full disk).
        """
        if self._closed:
            return
        try:
            self._writer.add_metadata(METADATA_RECORD, {"serialized_metadata": serialized_metadata})
            self._writer.finish()
            self._file.fsync()
        except OSError as exc:
            raise self._failure(exc) from None
        self._closed = True
        self._file.close()


def _topic_from_channel(channel: Channel, schema: Schema | None) -> TopicMetadata:
    return TopicMetadata(
        name=channel.topic,
        type=schema.name if schema is not None else "",
        serialization_format=channel.message_encoding,
        offered_qos_profiles=QosProfiles.parse(channel.metadata.get(QOS_KEY)),
        type_description_hash=channel.metadata.get(TYPE_HASH_KEY, ""),
    )


def _check_complete(path: Path, stream: BinaryIO) -> None:
    """Raise :class:`BagError` unless the file starts and ends with the MCAP magic."""
    size = stream.seek(0, io.SEEK_END)
    stream.seek(0)
    head = stream.read(len(MAGIC))
    if head != MAGIC:
        raise BagError(f"{path}: not an MCAP file (bad magic)")
    stream.seek(max(0, size - len(MAGIC)))
    if size < 2 * len(MAGIC) or stream.read(len(MAGIC)) != MAGIC:
        raise BagError(f"{path}: truncated MCAP file (no footer); "
                       f"'kite-bag recover' rebuilds it from its complete chunks")
    stream.seek(0)


class McapStorageReader:
    """Reads one finalised MCAP file; :class:`BagError` for a truncated or corrupt one."""

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        try:
            self._stream: BinaryIO = open(self.path, "rb")
        except OSError as exc:
            raise BagError(f"cannot open {self.path}: {exc.strerror}") from None
        try:
            _check_complete(self.path, self._stream)
            self._reader = make_reader(self._stream, validate_crcs=True)
            summary = self._reader.get_summary()
            if summary is None or summary.statistics is None:
                raise BagError(f"{self.path}: MCAP file has no summary/statistics section")
            self._summary = summary
        except BagError:
            self._stream.close()
            raise
        except Exception as exc:
            self._stream.close()
            raise BagError(f"{self.path}: corrupt MCAP file: {exc!r}") from None

    def topics(self) -> list[TopicMetadata]:
        """Topics from the summary's channels, in channel-id order."""
        schemas = self._summary.schemas
        return [
            _topic_from_channel(ch, schemas.get(ch.schema_id))
            for _, ch in sorted(self._summary.channels.items())
        ]

    def definitions(self) -> dict[str, MessageDefinition]:
        """Return each type's schema: its encoding and complete definition text."""
        return {
            s.name: MessageDefinition(s.name, s.encoding, s.data.decode())
            for s in self._summary.schemas.values()
        }

    def summary(self) -> StorageSummary:
        """Return counts and time range from the Statistics record."""
        stats = self._summary.statistics
        assert stats is not None
        channels = self._summary.channels
        counts = {ch.topic: 0 for ch in channels.values()}
        for channel_id, count in stats.channel_message_counts.items():
            counts[channels[channel_id].topic] = count
        if stats.message_count == 0:
            return StorageSummary(0, 0, 0, counts)
        return StorageSummary(
            stats.message_count, stats.message_start_time, stats.message_end_time, counts
        )

    def messages(self, topics: Iterable[str] | None = None) -> Iterator[BagMessage]:
        """Messages in log-time order; :class:`BagError` on a corrupt chunk."""
        selection = None if topics is None else list(topics)
        try:
            for _, channel, message in self._reader.iter_messages(
                topics=selection, log_time_order=True
            ):
                yield BagMessage(
                    channel.topic, message.data, message.log_time, message.publish_time
                )
        except Exception as exc:  # mcap, zstd and lz4 each raise their own types on damage
            raise BagError(f"{self.path}: corrupt MCAP data: {exc!r}") from None

    def close(self) -> None:
        """Close the file."""
        self._stream.close()


def salvage(
    path: Path,
    on_topic: Callable[[TopicMetadata, MessageDefinition], None],
    on_message: Callable[[BagMessage], None],
) -> SalvageReport:
    """Hand on every channel and message of every intact record of an MCAP file.

    Reads the data section record by record, in file order. A record whose length runs past the
    end of the file (a file cut short) ends the scan; a complete chunk whose CRC or compression
    is damaged is skipped and the scan goes on with the next record. A topic is handed to
    ``on_topic`` (with its schema) before its first message. Messages of the chunk that was being
    filled when the writer died never reached the file and cannot be salvaged.
    """
    report = SalvageReport()
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}

    def take(record: object) -> None:
        if isinstance(record, Schema):
            schemas.setdefault(record.id, record)
        elif isinstance(record, Channel) and record.id not in channels:
            channels[record.id] = record
            schema = schemas.get(record.schema_id)
            definition = MessageDefinition("", "", "")
            if schema is not None:
                text = schema.data.decode(errors="replace")
                definition = MessageDefinition(schema.name, schema.encoding, text)
            on_topic(_topic_from_channel(record, schema), definition)
        elif isinstance(record, Message) and record.channel_id in channels:
            on_message(BagMessage(channels[record.channel_id].topic, bytes(record.data),
                                  record.log_time, record.publish_time))
            report.messages += 1

    with open(path, "rb") as stream:
        size = stream.seek(0, io.SEEK_END)
        if size < len(MAGIC):
            raise BagError(f"{path}: not an MCAP file (shorter than its magic)")
        with mmap.mmap(stream.fileno(), 0, access=mmap.ACCESS_READ) as data:
            if data[: len(MAGIC)] != MAGIC:
                raise BagError(f"{path}: not an MCAP file (bad magic)")
            offset = len(MAGIC)
            while offset < size:
                if offset + 9 > size:
                    report.truncated_at = offset
                    break
                opcode = data[offset]
                length = int.from_bytes(data[offset + 1 : offset + 9], "little")
                end = offset + 9 + length
                if end > size:
                    report.truncated_at = offset
                    break
                if opcode == Opcode.FOOTER:
                    break
                body = ReadDataStream(io.BytesIO(data[offset + 9 : end]))
                try:
                    if opcode == Opcode.CHUNK:
                        records = breakup_chunk(Chunk.read(body), validate_crc=True)
                        for record in records:
                            take(record)
                        report.complete_chunks += 1
                    elif opcode == Opcode.SCHEMA:
                        take(Schema.read(body))
                    elif opcode == Opcode.CHANNEL:
                        take(Channel.read(body))
                    elif opcode == Opcode.MESSAGE:
                        take(Message.read(body, length))
                except Exception:  # damage inside one record (CRC, zstd, lz4, parse): skip it
                    report.damaged_chunks += opcode == Opcode.CHUNK
                offset = end
    return report


PLUGIN = StoragePlugin(
    identifier=STORAGE_IDENTIFIER, extension=FILE_EXTENSION, default_chunk_size=DEFAULT_CHUNK_SIZE,
    open_writer=McapStorageWriter, open_reader=McapStorageReader, salvage=salvage,
)
"""The MCAP row of :data:`kite_ros.recording.bag.STORAGE_PLUGINS`."""

__all__ = [
    "COMPRESSIONS",
    "DEFAULT_CHUNK_SIZE",
    "FILE_EXTENSION",
    "PLUGIN",
    "STORAGE_IDENTIFIER",
    "McapStorageReader",
    "McapStorageWriter",
    "salvage",
]
