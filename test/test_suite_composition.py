"""kite-suite: nodes in one process fly the lockstep run of separate processes, bit for bit.

``kite-scenario --composed`` runs recorder, simulator, controller and wind as nodes of one
``kite-suite`` process (an ``EventsExecutor``, the recorder on a thread of its own); without it,
each is a process of its own. In lockstep each tick is flown with the wind sample and the
command stamped with that tick, so which process delivers them, and when, must not change a
bit of what is computed: the states (``/pose``, ``/joint_states``, with the applied δ and r) and
commands (``/bridle_angle_cmd/stamped``) of the two bags are compared per stamp with ``==``,
read with rosbags (not kite_ros's reader). The law is ``lqr`` with r free, so the feedback path
(sensors, both motors) is in the comparison. The suite's recorder takes its nodes' messages from
the in-process bus: its bag holds what a recorder process records of the same run, byte for byte.
"""

from __future__ import annotations

import subprocess
import sys
from collections import Counter
from pathlib import Path

import pytest
from rosbags.highlevel import AnyReader

pytestmark = pytest.mark.ros

BIN = Path(sys.executable).parent
COMPARED = ("/pose", "/joint_states", "/bridle_angle_cmd/stamped", "/wind")


def fly(tmp: Path, *flags: str, topics: tuple[str, ...] | None = COMPARED) -> Path:
    """A ``kite-scenario`` run's bag; ``topics`` None: every topic (the scenario's default)."""
    bag = tmp / "bag"
    chosen = ["--topics", ",".join(topics)] if topics is not None else []
    result = subprocess.run(
        [str(BIN / "kite-scenario"), "--law", "lqr", "--duration", "8", "--gust-start", "2",
         *chosen, "--output", str(bag), "--log-dir", str(tmp / "log"), *flags],
        capture_output=True, text=True, timeout=240, cwd=tmp)
    assert result.returncode == 0, result.stdout + result.stderr
    return bag


def by_stamp(bag: Path) -> dict[str, dict[int, tuple]]:
    """topic -> {header stamp (ns): the message's numbers}; repeats of a stamp must agree."""
    out: dict[str, dict[int, tuple]] = {}
    with AnyReader([bag]) as reader:
        for connection, _log_ns, raw in reader.messages():
            message = reader.deserialize(raw, connection.msgtype)
            stamp = message.header.stamp.sec * 10**9 + message.header.stamp.nanosec
            if connection.topic == "/pose":
                p, q = message.pose.position, message.pose.orientation
                numbers = (p.x, p.y, p.z, q.x, q.y, q.z, q.w)
            elif connection.topic == "/wind":
                numbers = (message.vector.x, message.vector.y, message.vector.z)
            else:
                numbers = (tuple(message.name), tuple(message.position),
                           tuple(message.velocity), tuple(message.effort))
            seen = out.setdefault(connection.topic, {})
            assert seen.setdefault(stamp, numbers) == numbers, (connection.topic, stamp)
    return out


def test_help_lists_the_nodes_without_starting_ros():
    result = subprocess.run([str(BIN / "kite-suite"), "--help"], capture_output=True, text=True,
                            timeout=60)
    assert result.returncode == 0, result.stderr
    for name in ("recorder", "simulator", "controller", "wind"):
        assert f"  {name}" in result.stdout


def test_an_unknown_node_is_refused():
    result = subprocess.run([str(BIN / "kite-suite"), "--nodes", "simulator,wnid"],
                            capture_output=True, text=True, timeout=60)
    assert result.returncode == 2
    assert "unknown node(s) wnid" in result.stderr


def test_composed_lockstep_run_equals_the_separate_processes_bit_for_bit(tmp_path):
    (tmp_path / "apart").mkdir()
    (tmp_path / "one").mkdir()
    apart = by_stamp(fly(tmp_path / "apart"))
    composed = by_stamp(fly(tmp_path / "one", "--composed"))
    assert set(apart) == set(composed) == set(COMPARED)
    ticks = 8 * 20 + 1
    for topic in COMPARED:
        assert len(apart[topic]) == len(composed[topic]) == ticks, topic
        assert composed[topic] == apart[topic], topic


def raw_messages(bag: Path) -> dict[str, Counter[bytes]]:
    """topic -> how often each CDR payload is in the bag."""
    out: dict[str, Counter[bytes]] = {}
    with AnyReader([bag]) as reader:
        for connection, _log_ns, raw in reader.messages():
            out.setdefault(connection.topic, Counter())[bytes(raw)] += 1
    return out


def test_the_suite_s_recorder_records_what_a_recorder_process_records_of_the_same_run(
        tmp_path, launch, ros_session):
    """Every topic: the in-process recorder's bytes are DDS's, and it misses nothing."""
    outside = launch("recorder", params={"output": str(tmp_path / "outside"),
                                         "discovery_period_s": 0.05})
    outside.wait_for_output("recording to", timeout=60)
    (tmp_path / "one").mkdir()
    inside = raw_messages(fly(tmp_path / "one", "--composed", "--domain-id",
                              str(ros_session.domain_id), topics=None))
    assert outside.stop() == 0, outside.output()
    recorded = raw_messages(tmp_path / "outside")  # every topic, the scenario's fewer
    assert set(inside) <= set(recorded), outside.output()
    for topic, messages in inside.items():
        assert not recorded[topic] - messages, topic  # what the process got, the suite's has
    # The suite's has every tick; the process, which subscribed while the suite started (and
    # can lose a few under load, see the benchmark history), most: enough to compare.
    ticks = 8 * 20 + 1
    assert sum(inside["/joint_states"].values()) >= ticks
    assert sum(recorded["/joint_states"].values()) >= ticks // 2
