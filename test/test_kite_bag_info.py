"""``kite-bag info`` on a sim-time (lockstep) bag: the sim-time duration from /clock."""

from __future__ import annotations

import re

import pytest
from rclpy.serialization import serialize_message
from rosgraph_msgs.msg import Clock
from std_msgs.msg import Float64

from kite_ros.recording import BagError, BagWriter
from kite_ros.recording.cli import clock_ns, main

WALL0 = 1_700_000_000_000_000_000


def lockstep_bag(path, ticks=400, sim_step_ns=50_000_000, wall_step_ns=7_000_000):
    """A lockstep run: 20 Hz of sim time from 1 s, 7 ms of wall time per tick (7× real time)."""
    with BagWriter(path) as bag:
        bag.add_topic("/clock", "rosgraph_msgs/msg/Clock")
        bag.add_topic("/altitude", "std_msgs/msg/Float64")
        for k in range(ticks):
            sim = 10**9 + k * sim_step_ns
            clock = Clock()
            clock.clock.sec, clock.clock.nanosec = divmod(sim, 10**9)
            log = WALL0 + k * wall_step_ns
            bag.write("/clock", serialize_message(clock), log)
            bag.write("/altitude", serialize_message(Float64(data=90.0)), log + 1_000_000)
    return path


def info(capsys, bag) -> dict[str, str]:
    assert main(["info", str(bag)]) == 0
    lines = capsys.readouterr().out.splitlines()
    return {m[1]: m[2] for line in lines if (m := re.match(r"(\w[\w ]*):\s+(.*)", line))}


def test_a_lockstep_bag_shows_its_sim_time_beside_the_wall_clock(tmp_path, capsys):
    fields = info(capsys, lockstep_bag(tmp_path / "lockstep"))
    # wall clock: 399 ticks of 7 ms, and the last /altitude 1 ms after the last tick
    assert fields["Duration"] == "2.794000000s"
    assert fields["Sim duration"] == ("19.950000000s (/clock 1.000000000 s to 20.950000000 s; "
                                      "Duration is wall clock)")


def test_a_bag_without_clock_has_no_sim_duration(tmp_path, capsys):
    with BagWriter(tmp_path / "plain") as bag:
        bag.add_topic("/altitude", "std_msgs/msg/Float64")
        bag.write("/altitude", serialize_message(Float64(data=1.0)), WALL0)
        bag.write("/altitude", serialize_message(Float64(data=2.0)), WALL0 + 10**9)
    fields = info(capsys, tmp_path / "plain")
    assert fields["Duration"] == "1.000000000s"
    assert "Sim duration" not in fields


@pytest.mark.parametrize("sec, nanosec", [(0, 0), (1797196584, 431847997), (-3, 999_999_999)])
def test_clock_decoding_matches_rclpy(sec, nanosec):
    clock = Clock()
    clock.clock.sec, clock.clock.nanosec = sec, nanosec
    assert clock_ns(serialize_message(clock)) == sec * 10**9 + nanosec


def test_big_endian_clock():
    assert clock_ns(bytes([0, 0, 0, 0]) + (7).to_bytes(4, "big") + (5).to_bytes(4, "big")) == \
        7 * 10**9 + 5


@pytest.mark.parametrize("data", [b"", b"\x00\x01\x00\x00\x01\x00\x00\x00",
                                  b"\x07\x07\x00\x00" + bytes(8),
                                  b"\x00\x01\x00\x00" + bytes(4) + (10**9).to_bytes(4, "little")])
def test_a_broken_clock_message_is_a_bag_error(data):
    with pytest.raises(BagError, match="/clock"):
        clock_ns(data)


def test_a_broken_clock_in_a_bag_is_one_line_and_status_1(tmp_path, capsys):
    with BagWriter(tmp_path / "broken") as bag:
        bag.add_topic("/clock", "rosgraph_msgs/msg/Clock")
        bag.write("/clock", b"\x00\x01\x00\x00", WALL0)
    assert main(["info", str(tmp_path / "broken")]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"kite-bag: error: {tmp_path / 'broken'}: /clock: 4-byte message is not a "
                   "CDR Clock"]
