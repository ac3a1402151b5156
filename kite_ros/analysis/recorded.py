"""Time series of a recorded kite run, read from a rosbag2 MCAP bag.

The simulator publishes (names relative to its namespace): ``altitude`` (std_msgs/Float64, m),
``line_angle`` (Float64, rad), ``joint_states`` (sensor_msgs/JointState with joints
``line_angle``, ``pitch``, ``bridle_angle``), ``angle_of_attack`` (Float64, rad),
``bridle_angle`` (Float64, the applied δ, rad) and ``pose`` (geometry_msgs/PoseStamped, the
centre of mass); the controller ``bridle_angle_cmd`` (Float64, rad) and
``bridle_angle_cmd/stamped`` (JointState); the wind node ``wind`` (geometry_msgs/Vector3Stamped,
m/s, x = W0). Each quantity is taken from the first of its topics the bag has (see
:data:`SERIES`), matched by full name or, for a namespaced run, by the end of the name.

Messages are read with :class:`kite_ros.recording.BagReader` and decoded, in one pass, by
:func:`kite_ros.bag_ros.decode_messages` (rclpy), imported only when a bag is read, so the
rest of the analysis needs no ROS.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from kite_ros.recording import BagError, BagReader

__all__ = ["SERIES", "Series", "read_run"]


@dataclass(frozen=True)
class Series:
    """One recorded quantity.

    Attributes
    ----------
    name
        What it is (a key of :data:`SERIES`).
    topic
        The topic it came from.
    t
        Time (s): sim time since the first ``/clock`` message when the bag has ``/clock`` (a
        lockstep or sim-time run, whose log times are wall clock), else log time since the
        first message of the bag. :attr:`time_base` says which.
    values
        The values, in the unit of :data:`SERIES` (degrees for angles).
    time_base
        ``"sim"`` or ``"log"``.

    """

    name: str
    topic: str
    t: np.ndarray
    values: np.ndarray
    time_base: str = "log"
    stamps: np.ndarray | None = None
    """Header stamps (s, on the sim-time axis of ``t``) of a stamped topic in a sim-time bag:
    the time a sample is *for* (a lockstep wind sample is published ahead of its tick)."""


def _float64(message: Any) -> float:
    return float(message.data)


def _joint(name: str) -> Callable[[Any], float]:
    def get(message: Any) -> float:
        names = list(message.name)
        if name not in names:
            return math.nan
        return float(message.position[names.index(name)])

    return get


def _wind_x(message: Any) -> float:
    return float(message.vector.x)


def _pose_z(message: Any) -> float:
    return float(message.pose.position.z)


def _bool(message: Any) -> float:
    return float(bool(message.data))


#: The flags of the simulator's ``flight_state`` JSON that the run plots show.
FLIGHT_FLAGS = ("stalled", "frozen", "line_slack")


def _flight_flag(name: str) -> Callable[[Any], float]:
    def get(message: Any) -> float:
        try:
            return float(bool(json.loads(message.data)[name]))
        except (ValueError, KeyError, TypeError):
            return math.nan

    return get


#: Quantity → (label with unit, degrees?, [(topic, type, extractor), …] in order of preference).
SERIES: dict[str, tuple[str, bool, list[tuple[str, str, Callable[[Any], float]]]]] = {
    "altitude": (
        "altitude (m)",
        False,
        [
            ("/altitude", "std_msgs/msg/Float64", _float64),
            ("/pose", "geometry_msgs/msg/PoseStamped", _pose_z),
        ],
    ),
    "line_angle": (
        "line angle Γ (deg)",
        True,
        [
            ("/line_angle", "std_msgs/msg/Float64", _float64),
            ("/joint_states", "sensor_msgs/msg/JointState", _joint("line_angle")),
        ],
    ),
    "pitch": (
        "pitch θ (deg)",
        True,
        [("/joint_states", "sensor_msgs/msg/JointState", _joint("pitch"))],
    ),
    "angle_of_attack": (
        "angle of attack α (deg)",
        True,
        [("/angle_of_attack", "std_msgs/msg/Float64", _float64)],
    ),
    "bridle_angle": (
        "bridle angle δ applied (deg)",
        True,
        [
            ("/bridle_angle", "std_msgs/msg/Float64", _float64),
            ("/joint_states", "sensor_msgs/msg/JointState", _joint("bridle_angle")),
        ],
    ),
    "bridle_angle_joint": (
        "bridle angle δ applied, stamped (deg)",
        True,
        [("/joint_states", "sensor_msgs/msg/JointState", _joint("bridle_angle"))],
    ),
    "bridle_angle_cmd": (
        "bridle angle δ commanded (deg)",
        True,
        [
            ("/bridle_angle_cmd", "std_msgs/msg/Float64", _float64),
            ("/bridle_angle_cmd/stamped", "sensor_msgs/msg/JointState", _joint("bridle_angle")),
        ],
    ),
    "wind": ("wind W0 (m/s)", False, [("/wind", "geometry_msgs/msg/Vector3Stamped", _wind_x)]),
    "wind_true": ("true wind W0 (m/s)", False,
                  [("/wind/true", "geometry_msgs/msg/Vector3Stamped", _wind_x)]),
    "altitude_setpoint": ("altitude setpoint of Q (m)", False,
                          [("/altitude_setpoint", "std_msgs/msg/Float64", _float64)]),
    "line_tension": ("line tension (N)", False,
                     [("/line_tension", "std_msgs/msg/Float64", _float64)]),
    "saturated": ("saturated", False, [("/saturated", "std_msgs/msg/Bool", _bool)]),
    **{flag: (flag.replace("_", " "), False,
              [("/flight_state", "std_msgs/msg/String", _flight_flag(flag))])
       for flag in FLIGHT_FLAGS},
}


def _find_topic(names: list[str], wanted: str) -> str | None:
    if wanted in names:
        return wanted
    matches = [n for n in names if n.endswith(wanted)]  # a namespaced run: /kite/altitude
    return matches[0] if len(matches) == 1 else None


def read_run(bag: str | Path) -> tuple[dict[str, Series], list[str]]:
    """Read the recorded kite quantities of a bag.

    Parameters
    ----------
    bag
        The bag directory (or its ``.mcap`` file).

    Returns
    -------
    series : dict
        Quantity name → :class:`Series`, for those the bag has.
    missing : list of str
        The quantities it does not have, each with the topic(s) looked for.

    Raises
    ------
    kite_ros.recording.BagError
        If the bag cannot be read, a topic has an unexpected type, or a message does not decode.

    """
    from kite_ros.bag_ros import decode_messages

    with BagReader(bag) as reader:
        types = {t.name: t.type for t in reader.topics}
        plan: dict[str, tuple[str, Callable[[Any], float]]] = {}
        missing = []
        for quantity, (_, _, sources) in SERIES.items():
            for wanted, type_name, extract in sources:
                topic = _find_topic(list(types), wanted)
                if topic is None:
                    continue
                if types[topic] != type_name:
                    raise BagError(f"{bag}: topic {topic} has type {types[topic]}, expected "
                                   f"{type_name}")
                plan[quantity] = (topic, extract)
                break
            else:
                missing.append(f"{quantity} ({' or '.join(s[0] for s in sources)})")
        clock = _find_topic(list(types), "/clock")
        if clock is not None and types[clock] != "rosgraph_msgs/msg/Clock":
            clock = None
        topics = sorted({topic for topic, _ in plan.values()} | ({clock} if clock else set()))
        decoded = decode_messages(reader, topics)
        start = reader.start_time_ns
    to_time, base = _time_axis(decoded.get(clock, []) if clock else [], start)
    series = {}
    for quantity, (topic, extract) in plan.items():
        times = to_time(np.array([t - start for t, _ in decoded[topic]], dtype=float))
        values = np.array([extract(m) for _, m in decoded[topic]], dtype=float)
        if SERIES[quantity][1]:
            values = np.degrees(values)
        stamps = None
        if base == "sim" and decoded[topic] and hasattr(decoded[topic][0][1], "header"):
            first = decoded[clock][0][1].clock if clock else None
            origin = first.sec + first.nanosec * 1e-9 if first is not None else 0.0
            stamps = np.array([m.header.stamp.sec + m.header.stamp.nanosec * 1e-9 - origin
                               for _, m in decoded[topic]])
        series[quantity] = Series(quantity, topic, times, values, base, stamps)
    return series, missing


def _time_axis(
    clock: list[tuple[int, Any]], start_ns: int
) -> tuple[Callable[[np.ndarray], np.ndarray], str]:
    """Map log times (ns since ``start_ns``) to the plot's time axis (s).

    Where the bag has ``/clock``, each clock message pairs a log time with a sim time, and a
    message is placed at the sim time of its log time, interpolated between those pairs (the
    clock is monotonic). Times are taken relative to the start before they become floats, which
    would round an absolute epoch in ns to 256 ns.
    """
    if len(clock) >= 2:
        log = np.array([t - start_ns for t, _ in clock], dtype=float)
        sim = np.array([m.clock.sec + m.clock.nanosec * 1e-9 for _, m in clock])
        order = np.argsort(log, kind="stable")
        log, sim = log[order], np.maximum.accumulate(sim[order])
        return (lambda t: np.interp(t, log, sim) - sim[0]), "sim"
    return (lambda t: t * 1e-9), "log"
