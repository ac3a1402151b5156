"""The simulator's ground winch over real DDS: line_length_cmd in; line_length, winch_power,
joint_states and the markers out. The simulator runs as its own process (harness ``launch``)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from harness import deep_qos
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64
from visualization_msgs.msg import MarkerArray

from kite_ros.control import fly
from kite_ros.model import KiteParams

pytestmark = pytest.mark.ros

STARTUP_S = 15.0
KITE = KiteParams()
SIM_FAST = {"clock_mode": "sim", "real_time_factor": 10.0}
TOPICS = {"line_length": Float64, "winch_power": Float64, "joint_states": JointState,
          "markers": MarkerArray}


def _start(launch, probe, params):
    inboxes = {name: probe.subscribe(f"/{name}", kind) for name, kind in TOPICS.items()}
    node = launch("simulator", params=params)
    for name in ("line_length", "joint_states"):
        if not probe.wait_for_publishers(f"/{name}", 1, timeout=STARTUP_S):
            pytest.fail(f"no publisher on /{name} in {STARTUP_S} s:\n{node.output()}")
    command = probe.publisher("/line_length_cmd", Float64)
    assert probe.wait_for_subscribers("/line_length_cmd", 1, timeout=STARTUP_S)
    return node, inboxes, command


def test_the_winch_takes_line_length_cmd_and_refuses_bad_ones(launch, probe):
    node, inboxes, command = _start(launch, probe, {**SIM_FAST, "winch_enabled": True,
                                                    "l_min": 50.0, "l_max": 150.0})
    for value in (math.nan, -10.0, 500.0):  # one a warning period (1 s), each its own line
        command.publish(Float64(data=value))
        probe.spin_for(1.2)
    output = node.output()
    assert "dropped a message on line_length_cmd: data = nan is not finite" in output
    assert "dropped a message on line_length_cmd: data = -10 is outside [50, 150]" in output
    assert "dropped a message on line_length_cmd: data = 500 is outside [50, 150]" in output
    assert node.returncode is None
    assert {m.data for m in inboxes["line_length"].messages} == {KITE.l}
    # A good one is obeyed within the hand winch's 1 m/s; the kite does work on the drum.
    command.publish(Float64(data=103.0))
    assert probe.spin_until(
        lambda: abs(inboxes["line_length"].messages[-1].data - 103.0) < 1e-3, 20.0), output
    joints = inboxes["joint_states"].messages[-1]
    assert joints.name[4] == "line_length"
    assert joints.position[4] == pytest.approx(103.0, abs=0.05)
    rates = [m.velocity[4] for m in inboxes["joint_states"].messages]
    assert 0.5 < max(rates) <= 1.0 + 1e-9
    assert max(m.data for m in inboxes["winch_power"].messages) > 0.1  # reeling out: P = T·l̇
    # the markers draw the line to Q at its new length
    line = next(m for m in inboxes["markers"].messages[-1].markers if m.ns == "line")
    q = line.points[1]
    assert math.hypot(q.x, q.z) == pytest.approx(inboxes["line_length"].messages[-1].data,
                                                 abs=0.2)
    assert node.returncode is None


def test_without_the_winch_a_line_command_is_refused(launch, probe):
    node, inboxes, command = _start(launch, probe, SIM_FAST)
    command.publish(Float64(data=110.0))
    probe.spin_for(1.5)
    assert "dropped a message on line_length_cmd: the winch is off" in node.output()
    assert {m.data for m in inboxes["line_length"].messages} == {KITE.l}
    assert {m.data for m in inboxes["winch_power"].messages} == {0.0}


def test_the_controllers_winch_mode_commands_the_simulators_winch(launch, probe):
    """pid with l_min/l_max publishes line_length_cmd; the simulator's winch follows it."""
    commands = probe.subscribe("/line_length_cmd", Float64)
    lengths = probe.subscribe("/line_length", Float64)
    nodes = {
        "simulator": launch("simulator", params={"winch_enabled": True, "l_min": 10.0,
                                                 "l_max": 150.0}),
        "controller": launch("controller", params={"law": "pid", "l_min": 10.0,
                                                   "l_max": 150.0}),
        "wind": launch("wind"),  # constant 7 m/s
    }

    def output() -> str:
        return "\n".join(f"--- {name}\n{node.output()}" for name, node in nodes.items())

    assert probe.wait_for_publishers("/line_length_cmd", 1, timeout=STARTUP_S), output()
    assert probe.spin_until(lambda: len(commands.messages) >= 20, 20.0), output()
    assert all(10.0 <= m.data <= 150.0 for m in commands.messages)
    # The winch mode walks the line (≤ 0.1 m/s) to the cruise bridle's line for Q = 95 m
    # (102.6 m at 7 m/s); the simulator's winch applies it.
    assert probe.spin_until(
        lambda: lengths.messages and lengths.messages[-1].data > KITE.l + 0.2, 20.0), output()
    assert commands.messages[-1].data > KITE.l
    assert all(node.returncode is None for node in nodes.values()), output()


def test_a_lockstep_run_with_the_winch_is_the_pure_flight(launch, probe):
    """The stamped command carries the winch's l: the nodes fly what ``fly`` flies, to rounding.

    Before the line joint was in ``bridle_angle_cmd/stamped`` the simulator flew each period on
    whichever ``line_length_cmd`` had arrived, usually the previous period's.
    """
    period_s, start_s, t_end = 0.02, 1.0, 20.0
    joints = probe.subscribe("/joint_states", JointState, deep_qos())
    lockstep = {"lockstep": True, "lockstep_wind_period_s": period_s}
    winch = {"l_min": 10.0, "l_max": 150.0}
    nodes = {
        "controller": launch("controller", params={
            "use_sim_time": True, **lockstep, **winch, "law": "pid", "rate_hz": 1 / period_s}),
        "simulator": launch("simulator", params={
            "clock_mode": "sim", **lockstep, **winch, "winch_enabled": True,
            "lockstep_timeout_s": 60.0, "sim_start_time_s": start_s})}

    def output() -> str:
        return "\n".join(f"--- {name}\n{node.output()}" for name, node in nodes.items())

    assert probe.wait_for_publishers("/joint_states", 1, timeout=STARTUP_S), output()
    assert probe.wait_for_publishers("/bridle_angle_cmd/stamped", 1, STARTUP_S), output()
    nodes["wind"] = launch("wind", params={"rate_hz": 1 / period_s, "use_sim_time": True})

    def stamp_s(message) -> float:
        return message.header.stamp.sec + message.header.stamp.nanosec * 1e-9 - start_s

    assert probe.spin_until(lambda: joints.messages and stamp_s(joints.messages[-1]) >= t_end,
                            120.0), output()
    names = list(joints.messages[-1].name)
    t = np.array([stamp_s(m) for m in joints.messages])
    line = np.array([m.position[names.index("line_length")] for m in joints.messages])
    gamma = np.array([m.position[names.index("line_angle")] for m in joints.messages])
    keep = t <= t_end + 1e-9
    assert keep.sum() > 0.9 * t_end / period_s  # the probe saw (nearly) every period
    pure = fly(KITE, "pid", 7.0, t_end, rate_hz=1 / period_s, l_range=(10.0, 150.0))
    index = np.round(t[keep] / pure.t[1]).astype(int)
    assert np.ptp(pure.l) > 0.2  # the winch mode walks the line (≤ 0.1 m/s)
    assert np.max(np.abs(line[keep] - pure.l[index])) < 1e-9
    assert np.max(np.abs(line[keep] * np.sin(gamma[keep]) - pure.altitude_q[index])) < 1e-9
    for name, node in nodes.items():
        assert node.returncode is None, f"{name} ended:\n{node.output()}"
        assert "Traceback" not in node.output()
