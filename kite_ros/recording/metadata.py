"""``metadata.yaml``: rosbag2's description of a bag directory.

Written as rosbag2 Kilted writes it: ``version: 9`` — the layout introduced in Jazzy (QoS
policies as names in a list rather than a YAML string of integers) and still current in Kilted;
``rosbags`` 0.11 reads versions up to 9. The same mapping, without the top-level
``rosbag2_bagfile_information`` key, goes into the MCAP ``rosbag2`` metadata record.

Compression: with MCAP storage rosbag2 compresses chunks inside the file (storage option
``compression: Zstd``); ``compression_format``/``compression_mode`` then stay empty, because they
describe rosbag2's *own* file/message compression, which a reader would undo on top of MCAP's.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from kite_ros.recording.errors import BagError, StorageWriteError
from kite_ros.recording.protocol import TopicMetadata
from kite_ros.recording.qos import QosProfiles, safe_load

METADATA_FILENAME = "metadata.yaml"
METADATA_VERSION = 9
TOP_KEY = "rosbag2_bagfile_information"


def ros_distro() -> str:
    """Return the distribution to record: ``ROS_DISTRO``, else ``kilted`` (the PyPI wheels)."""
    return os.environ.get("ROS_DISTRO") or "kilted"


@dataclass(frozen=True)
class FileInformation:
    """One storage file of the bag."""

    path: str
    starting_time_ns: int
    duration_ns: int
    message_count: int


@dataclass(frozen=True)
class TopicInformation:
    """A topic and how many messages it has in the bag."""

    topic_metadata: TopicMetadata
    message_count: int


@dataclass(frozen=True)
class BagMetadata:
    """The content of ``metadata.yaml``."""

    storage_identifier: str
    relative_file_paths: list[str]
    starting_time_ns: int
    duration_ns: int
    message_count: int
    topics_with_message_count: list[TopicInformation]
    files: list[FileInformation]
    compression_format: str = ""
    compression_mode: str = ""
    custom_data: dict[str, str] = field(default_factory=dict)
    ros_distro: str = field(default_factory=ros_distro)
    version: int = METADATA_VERSION

    def to_dict(self) -> dict[str, Any]:
        """Return the inner mapping, keys in rosbag2's order."""
        return {
            "version": self.version,
            "storage_identifier": self.storage_identifier,
            "duration": {"nanoseconds": self.duration_ns},
            "starting_time": {"nanoseconds_since_epoch": self.starting_time_ns},
            "message_count": self.message_count,
            "topics_with_message_count": [
                {
                    "topic_metadata": {
                        "name": t.topic_metadata.name,
                        "type": t.topic_metadata.type,
                        "serialization_format": t.topic_metadata.serialization_format,
                        "offered_qos_profiles": t.topic_metadata.offered_qos_profiles.to_list(),
                        "type_description_hash": t.topic_metadata.type_description_hash,
                    },
                    "message_count": t.message_count,
                }
                for t in self.topics_with_message_count
            ],
            "compression_format": self.compression_format,
            "compression_mode": self.compression_mode,
            "relative_file_paths": list(self.relative_file_paths),
            "files": [
                {
                    "path": f.path,
                    "starting_time": {"nanoseconds_since_epoch": f.starting_time_ns},
                    "duration": {"nanoseconds": f.duration_ns},
                    "message_count": f.message_count,
                }
                for f in self.files
            ],
            "custom_data": dict(self.custom_data) or None,
            "ros_distro": self.ros_distro,
        }

    def serialized(self) -> str:
        """Return the YAML of the MCAP ``rosbag2`` record's ``serialized_metadata``."""
        return _dump(self.to_dict())

    def write(self, directory: Path) -> Path:
        """Write ``directory/metadata.yaml`` atomically (a reader never sees half a file)."""
        path = directory / METADATA_FILENAME
        tmp = path.with_suffix(".yaml.tmp")
        try:
            tmp.write_text(_dump({TOP_KEY: self.to_dict()}), encoding="utf-8")
            tmp.replace(path)
        except OSError as exc:
            tmp.unlink(missing_ok=True)
            raise StorageWriteError(f"cannot write {path}: {exc.strerror or exc}") from None
        return path

    @classmethod
    def read(cls, directory: Path) -> BagMetadata:
        """Parse ``directory/metadata.yaml``; :class:`BagError` if missing or malformed."""
        path = directory / METADATA_FILENAME
        if not path.is_file():
            raise BagError(f"{directory}: no {METADATA_FILENAME} (not a bag, or cut short: "
                           f"try 'kite-bag recover {directory}')")
        try:
            document = safe_load(path.read_text(encoding="utf-8"))
        except yaml.MarkedYAMLError as exc:
            line = exc.problem_mark.line + 1 if exc.problem_mark else "?"
            raise BagError(f"{path}: not valid YAML (line {line}: {exc.problem})") from None
        except (OSError, UnicodeDecodeError, yaml.YAMLError) as exc:
            raise BagError(f"{path}: unreadable: {exc}") from None
        if not isinstance(document, dict) or not isinstance(document.get(TOP_KEY), dict):
            raise BagError(f"{path}: no '{TOP_KEY}' mapping")
        return cls.from_dict(document[TOP_KEY], str(path))

    @classmethod
    def from_dict(cls, info: dict[str, Any], where: str = "metadata") -> BagMetadata:
        """Parse the inner mapping (versions 4 to 9)."""
        try:
            version = int(info["version"])
            if not 4 <= version <= METADATA_VERSION:
                raise BagError(f"{where}: metadata version {version} not supported (4..9)")
            topics = [
                TopicInformation(
                    TopicMetadata(
                        name=str(t["topic_metadata"]["name"]),
                        type=str(t["topic_metadata"]["type"]),
                        serialization_format=str(t["topic_metadata"]["serialization_format"]),
                        offered_qos_profiles=QosProfiles.parse(
                            t["topic_metadata"].get("offered_qos_profiles")
                        ),
                        type_description_hash=str(
                            t["topic_metadata"].get("type_description_hash") or ""
                        ),
                    ),
                    int(t["message_count"]),
                )
                for t in info["topics_with_message_count"] or []
            ]
            files = [
                FileInformation(
                    path=str(f["path"]),
                    starting_time_ns=int(f["starting_time"]["nanoseconds_since_epoch"]),
                    duration_ns=int(f["duration"]["nanoseconds"]),
                    message_count=int(f["message_count"]),
                )
                for f in info.get("files") or []
            ]
            return cls(
                storage_identifier=str(info["storage_identifier"]),
                relative_file_paths=[str(p) for p in info["relative_file_paths"]],
                starting_time_ns=int(info["starting_time"]["nanoseconds_since_epoch"]),
                duration_ns=int(info["duration"]["nanoseconds"]),
                message_count=int(info["message_count"]),
                topics_with_message_count=topics,
                files=files,
                compression_format=str(info.get("compression_format") or ""),
                compression_mode=str(info.get("compression_mode") or ""),
                custom_data={str(k): str(v) for k, v in (info.get("custom_data") or {}).items()},
                ros_distro=str(info.get("ros_distro") or ""),
                version=version,
            )
        except BagError:
            raise
        except (KeyError, TypeError, ValueError, AttributeError) as exc:
            raise BagError(f"{where}: malformed metadata: {exc!r}") from None


class _IndentedDumper(yaml.SafeDumper):
    """Indents block sequences under their key, as yaml-cpp (and so rosbag2) does."""

    def increase_indent(self, flow: bool = False, indentless: bool = False) -> None:
        super().increase_indent(flow, False)


# yaml-cpp writes an empty map as ``~``.
_IndentedDumper.add_representer(
    type(None), lambda dumper, _: dumper.represent_scalar("tag:yaml.org,2002:null", "~")
)


def _dump(data: dict[str, Any]) -> str:
    return yaml.dump(
        data, Dumper=_IndentedDumper, sort_keys=False, default_flow_style=False, width=4096
    )
