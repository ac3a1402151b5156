"""Complete message definitions, as rosbag2 stores them in an MCAP schema.

A reader that does not know a type ahead of time (Foxglove, ``rosbags``, ``mcap`` tools) decodes
CDR from the schema text alone, so each schema carries the type's own definition followed by the
definition of every type it depends on, recursively. The text is built the way rosbag2's
``LocalMessageDefinitionSource`` builds it, so a bag from kite_ros and one from ``ros2 bag
record -s mcap`` carry byte-identical schemas:

- ``ros2msg``: the ``.msg`` file verbatim; then, for each dependency in sorted order, depth first,
  each type once, a newline, a line of 80 ``=``, ``MSG: <name as the field names it>`` and that
  file. A field written ``Point position`` inside ``geometry_msgs`` is named
  ``geometry_msgs/Point``; one written ``std_msgs/Header header`` is named ``std_msgs/Header``.
- ``ros2idl``: the fallback for a type that ships only an ``.idl`` file; every definition, the
  root included, is preceded by the delimiter with ``IDL: pkg/msg/Type``.

Share directories are found through ``AMENT_PREFIX_PATH`` and then ``sys.prefix`` (a venv with
ROS 2 from PyPI keeps them in ``<venv>/share`` and has no ``AMENT_PREFIX_PATH``).
"""

from __future__ import annotations

import json
import os
import re
import sys
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

from kite_ros.recording.errors import BagError

DELIMITER = "=" * 80 + "\n"
ENCODING_MSG = "ros2msg"
ENCODING_IDL = "ros2idl"

# The same three patterns as rosbag2, so the same dependencies are found in the same order.
_TYPE_NAME = re.compile(r"^([a-zA-Z0-9_]+)/(?:msg/|srv/)?([a-zA-Z0-9_]+)$")
_MSG_FIELD_TYPE = re.compile(r"(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+")
_IDL_INCLUDE = re.compile(r"(?:^|\n)#include\s+(?:\"|<)([a-zA-Z0-9_/]+)\.idl(?:\"|>)")
_PRIMITIVES = frozenset(
    "bool byte char float32 float64 int8 uint8 int16 uint16 int32 uint32 int64 uint64 string"
    .split()
)
_MAX_DEPTH = 50


class DefinitionNotFoundError(BagError):
    """No ``.msg`` or ``.idl`` file for a type in any share directory."""


@dataclass(frozen=True)
class MessageDefinition:
    """A type's complete definition: ``encoding`` is ``ros2msg`` or ``ros2idl``."""

    type_name: str
    encoding: str
    text: str


def share_prefixes() -> list[Path]:
    """List the prefixes searched for ``share/<pkg>/msg``: ``AMENT_PREFIX_PATH``, ``sys.prefix``."""
    found = [Path(p) for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    return [*found, Path(sys.prefix)]


def _find_file(package: str, name: str, extension: str) -> Path | None:
    for prefix in share_prefixes():
        candidate = prefix / "share" / package / "msg" / f"{name}{extension}"
        if candidate.is_file():
            return candidate
    return None


def _split(type_name: str) -> tuple[str, str]:
    match = _TYPE_NAME.match(type_name)
    if match is None:
        raise BagError(f"message type name not understood: {type_name!r} (want pkg/msg/Type)")
    return match.group(1), match.group(2)


def _msg_dependencies(text: str, package: str) -> list[str]:
    deps = set()
    for match in _MSG_FIELD_TYPE.finditer(text):
        field_type = match.group(1)
        if field_type in _PRIMITIVES:
            continue
        deps.add(field_type if "/" in field_type else f"{package}/{field_type}")
    return sorted(deps)


def _idl_dependencies(text: str) -> list[str]:
    return sorted(set(_IDL_INCLUDE.findall(text)))


def _load(type_name: str, extension: str) -> tuple[str, str]:
    package, name = _split(type_name)
    path = _find_file(package, name, extension)
    if path is None:
        raise DefinitionNotFoundError(
            f"no {extension} file for {type_name} in share/{package}/msg under "
            + ", ".join(str(p) for p in share_prefixes())
        )
    return path.read_text(encoding="utf-8"), package


def _full_text(root: str, extension: str, tag: str) -> str:
    seen: set[str] = set()

    def append(type_name: str, depth: int) -> str:
        if depth <= 0:
            raise BagError(f"recursion too deep resolving the definition of {root}")
        text, package = _load(type_name, extension)
        deps = (
            _msg_dependencies(text, package) if extension == ".msg" else _idl_dependencies(text)
        )
        for dep in deps:
            if dep not in seen:
                seen.add(dep)
                text += "\n" + DELIMITER + f"{tag}: {dep}\n" + append(dep, depth - 1)
        return text

    return append(root, _MAX_DEPTH)


@lru_cache(maxsize=256)
def message_definition(type_name: str) -> MessageDefinition:
    """Complete definition of ``type_name`` (``pkg/msg/Type``) from the installed interface files.

    Raises
    ------
    DefinitionNotFoundError
        Neither ``Type.msg`` nor ``Type.idl`` (for the type or a dependency) is installed.
    BagError
        The name is not of the ``pkg/msg/Type`` form.

    """
    _split(type_name)
    try:
        return MessageDefinition(type_name, ENCODING_MSG, _full_text(type_name, ".msg", "MSG"))
    except DefinitionNotFoundError:
        text = DELIMITER + f"IDL: {type_name}\n" + _full_text(type_name, ".idl", "IDL")
        return MessageDefinition(type_name, ENCODING_IDL, text)


@lru_cache(maxsize=256)
def type_hash(type_name: str) -> str:
    """Return the ``RIHS01_…`` type description hash of ``type_name``, ``""`` if not installed.

    rosidl installs it next to the ``.msg`` file (``Type.json``); it is the hash the graph
    reports for a publisher of that type and that rosbag2 stores as ``type_description_hash``.
    """
    package, name = _split(type_name)
    path = _find_file(package, name, ".json")
    if path is None:
        return ""
    try:
        hashes = json.loads(path.read_text(encoding="utf-8"))["type_hashes"]
        return next(str(h["hash_string"]) for h in hashes if h["type_name"] == type_name)
    except (OSError, ValueError, KeyError, TypeError, StopIteration):
        return ""
