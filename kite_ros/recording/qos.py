"""QoS profiles as rosbag2 stores them: plain data, no rclpy.

rosbag2 keeps, per topic, the QoS profiles that the recorded publishers offered, so that a
player can offer the same ones. Since metadata version 9 (Jazzy, unchanged in Kilted) each profile
is a mapping whose policies are the lower-case names of ``rmw/qos_string_conversions.h``
(``keep_last``, ``reliable``, ``transient_local``, ``automatic``) and whose durations are
``{sec, nsec}``. ``metadata.yaml`` holds them as a YAML list; the MCAP channel metadata key
``offered_qos_profiles`` holds the same list dumped to a YAML string.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

import yaml

from kite_ros.recording.errors import BagError

_FAST_LOADER: Any = getattr(yaml, "CSafeLoader", yaml.SafeLoader)


def safe_load(text: str) -> Any:
    """``yaml.safe_load`` of ``text``, parsed by libyaml where PyYAML was built with it.

    The same constructors make the same values, five times as fast (a QoS string: 0.19
    against 0.97 ms; a reader parses one per topic and storage file). A document libyaml
    refuses is parsed again by PyYAML's own parser, so an error says what it always said.
    """
    if _FAST_LOADER is not yaml.SafeLoader:
        try:
            return yaml.load(text, Loader=_FAST_LOADER)
        except yaml.YAMLError:
            pass
    return yaml.safe_load(text)

HISTORY = ("system_default", "keep_last", "keep_all", "unknown")
RELIABILITY = ("system_default", "reliable", "best_effort", "unknown", "best_available")
DURABILITY = ("system_default", "transient_local", "volatile", "unknown", "best_available")
LIVELINESS = ("system_default", "automatic", "", "manual_by_topic", "unknown", "best_available")

#: ``RMW_DURATION_INFINITE`` in ns; what Fast DDS reports for "no deadline" and the like.
DURATION_INFINITE_NS = 2**63 - 1


def _duration_dict(ns: int) -> dict[str, int]:
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def _duration_ns(value: Any) -> int:
    return int(value["sec"]) * 1_000_000_000 + int(value["nsec"])


def _policy(value: Any, names: tuple[str, ...], what: str) -> str:
    # Version 8 and older stored the rmw enum's integer value.
    if isinstance(value, int) and not isinstance(value, bool) and 0 <= value < len(names):
        return names[value]
    if isinstance(value, str) and value.lower() in names and value:
        return value.lower()
    raise BagError(f"unknown {what} QoS policy {value!r}")


@dataclass(frozen=True)
class QosProfile:
    """One offered QoS profile; durations in ns (``0`` = unspecified, ``2**63 - 1`` = infinite)."""

    history: str = "keep_last"
    depth: int = 10
    reliability: str = "reliable"
    durability: str = "volatile"
    deadline_ns: int = 0
    lifespan_ns: int = 0
    liveliness: str = "system_default"
    liveliness_lease_duration_ns: int = 0
    avoid_ros_namespace_conventions: bool = False

    def to_dict(self) -> dict[str, Any]:
        """Return the mapping of a version-9 ``metadata.yaml``, keys in rosbag2's order."""
        return {
            "history": self.history,
            "depth": self.depth,
            "reliability": self.reliability,
            "durability": self.durability,
            "deadline": _duration_dict(self.deadline_ns),
            "lifespan": _duration_dict(self.lifespan_ns),
            "liveliness": self.liveliness,
            "liveliness_lease_duration": _duration_dict(self.liveliness_lease_duration_ns),
            "avoid_ros_namespace_conventions": self.avoid_ros_namespace_conventions,
        }

    @classmethod
    def from_dict(cls, value: Mapping[str, Any]) -> QosProfile:
        """Parse a version-9 mapping (or a version-8 one with integer policies)."""
        try:
            return cls(
                history=_policy(value["history"], HISTORY, "history"),
                depth=int(value["depth"]),
                reliability=_policy(value["reliability"], RELIABILITY, "reliability"),
                durability=_policy(value["durability"], DURABILITY, "durability"),
                deadline_ns=_duration_ns(value["deadline"]),
                lifespan_ns=_duration_ns(value["lifespan"]),
                liveliness=_policy(value["liveliness"], LIVELINESS, "liveliness"),
                liveliness_lease_duration_ns=_duration_ns(value["liveliness_lease_duration"]),
                avoid_ros_namespace_conventions=bool(value["avoid_ros_namespace_conventions"]),
            )
        except (KeyError, TypeError, ValueError) as exc:
            raise BagError(f"malformed QoS profile {dict(value)!r}: {exc!r}") from None


@dataclass(frozen=True)
class QosProfiles:
    """The profiles offered on one topic, in the order the publishers were found."""

    profiles: tuple[QosProfile, ...] = field(default_factory=tuple)

    def to_list(self) -> list[dict[str, Any]]:
        """List of mappings, as in ``metadata.yaml``."""
        return [p.to_dict() for p in self.profiles]

    def to_yaml(self) -> str:
        """Return the YAML string of the MCAP channel metadata ``offered_qos_profiles``."""
        if not self.profiles:
            return "[]"
        text = yaml.safe_dump(self.to_list(), sort_keys=False, default_flow_style=False)
        return text.rstrip("\n")  # yaml-cpp's Dump ends without a newline

    @classmethod
    def parse(cls, value: str | Iterable[Mapping[str, Any]] | None) -> QosProfiles:
        """From a YAML string (channel metadata, metadata v4–v8) or a list (metadata v9)."""
        if value is None or value == "":
            return cls()
        if isinstance(value, str):
            try:
                value = safe_load(value)
            except yaml.YAMLError as exc:
                raise BagError(f"offered_qos_profiles is not YAML: {exc}") from None
            if value is None:
                return cls()
        if not isinstance(value, list):
            raise BagError(f"offered_qos_profiles must be a list, got {type(value).__name__}")
        return cls(tuple(QosProfile.from_dict(item) for item in value))
