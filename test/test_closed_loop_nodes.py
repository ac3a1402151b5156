"""The controller node with feedback laws over real DDS, in lockstep with simulator and wind.

- ``law:=lqr`` with r free in [0.7, 1.3] m flies the section-6 gust (from 5 s instead of 30 s)
  as :func:`kite_ros.control.fly` does with the same inputs, then holds a setpoint change.
- A user's law by import path (``test/laws`` on the controller's PYTHONPATH); bad names and
  paths: exit 2 at start-up, refused by ``set_parameters``.
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path

import numpy as np
import pytest
from geometry_msgs.msg import Vector3Stamped
from harness import deep_qos
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool, Float64, String

from kite_ros.control import fly
from kite_ros.model import KiteParams, useful_equilibrium
from kite_ros.nodes.common import EXIT_BAD_PARAMETER, topic_qos
from kite_ros.ros_env import config_dir
from kite_ros.wind import Ramp

STARTUP_S = 15.0
KITE = KiteParams()
START_S = 1.0  # the simulator's sim_start_time_s
PERIOD_S = 0.02
RANGE = (math.radians(38.5), math.radians(55.0))
R_RANGE = (0.7, 1.3)
SETPOINT = KITE.l * math.sin(useful_equilibrium(KITE, math.radians(55), 7.0).gamma)
GUST = Ramp(start=7.0, end=7.5, t_start=5.0, duration=5.0)
LAWS_DIR = Path(__file__).parent / "laws"


def held_gust(t: float) -> float:
    """The wind as the nodes fly it: the wind node's 50 Hz sample of each tick, held."""
    return GUST(math.floor(t / PERIOD_S + 1e-9) * PERIOD_S)


def stamp_s(message) -> float:
    return message.header.stamp.sec + message.header.stamp.nanosec * 1e-9 - START_S


def test_lqr_in_lockstep_flies_the_gust_as_fly_does_and_holds_a_setpoint_change(launch, probe):
    joints = probe.subscribe("/joint_states", JointState, deep_qos())
    flight = probe.subscribe("/flight_state", String, deep_qos())
    saturated = probe.subscribe("/saturated", Bool, deep_qos())
    lockstep = {"lockstep": True, "lockstep_wind_period_s": PERIOD_S}
    nodes = {
        "controller": launch("controller", params={
            "use_sim_time": True, **lockstep, "law": "lqr", "rate_hz": 1 / PERIOD_S,
            "delta_min_deg": 38.5, "delta_max_deg": 55.0, "r_min": 0.7, "r_max": 1.3}),
        # The lqr law builds its gain tables on its first tick and on a setpoint change (1-2 s,
        # more under load): the simulator waits for it, a time-out would break the lockstep.
        "simulator": launch("simulator", params={
            "clock_mode": "sim", **lockstep, "lockstep_timeout_s": 60.0,
            "sim_start_time_s": START_S, "delta_min_deg": 38.5, "delta_max_deg": 55.0,
            "reel_enabled": True, "r_min": 0.7, "r_max": 1.3})}

    def output() -> str:
        return "\n".join(f"--- {name}\n{node.output()}" for name, node in nodes.items())

    for topic in ("/joint_states", "/flight_state"):
        assert probe.wait_for_publishers(topic, 1, timeout=STARTUP_S), output()
    assert probe.wait_for_publishers("/bridle_angle_cmd/stamped", 1, STARTUP_S), output()
    nodes["wind"] = launch("wind", params_file=config_dir() / "wind_section6_gust.yaml",
                           params={"t_start": 5.0, "rate_hz": 50.0, "use_sim_time": True})

    def t_last() -> float:
        return stamp_s(joints.messages[-1]) if joints.messages else -1.0

    def fly_until(t: float, timeout: float = 120.0) -> None:
        assert probe.spin_until(lambda: t_last() >= t, timeout), \
            f"reached t = {t_last():.2f} s of {t} s\n{output()}"

    t_gust = 25.0
    fly_until(t_gust)
    t = np.array([stamp_s(m) for m in joints.messages])
    gamma = np.array([m.position[0] for m in joints.messages])
    r = np.array([m.position[3] for m in joints.messages])
    assert len(t) > 0.9 * t_gust / PERIOD_S  # the probe saw (nearly) every period
    pure = fly(KITE, "lqr", held_gust, t_gust, delta_range=RANGE, r_range=R_RANGE,
               rate_hz=1 / PERIOD_S)
    keep = t <= t_gust + 1e-9
    index = np.round(t[keep] / pure.t[1]).astype(int)
    q_nodes = KITE.l * np.sin(gamma[keep])
    difference = np.max(np.abs(q_nodes - pure.altitude_q[index]))
    print(f"lqr nodes vs fly over {t_gust:g} s: max |ΔQ| = {difference:.3g} m, "
          f"peak error {np.max(np.abs(q_nodes - SETPOINT)):.4f} m")
    # The same law, motors and held wind samples: the same flight to rounding (the nodes' law
    # sees t from sim_start_time_s, fly's from 0; nothing else differs).
    assert difference < 1e-9
    # And the flight is the law's: Q within 5 cm of the setpoint, r moved, back within 1 cm.
    assert np.max(np.abs(q_nodes - SETPOINT)) < 0.05
    assert abs(q_nodes[-1] - SETPOINT) < 0.01
    assert np.ptp(r) > 0.01
    assert saturated.messages and saturated.messages[-1].data is False

    # A setpoint change: the law rebuilds its table (the simulator waits), then holds it.
    setpoint = probe.publisher("/altitude_setpoint", Float64, topic_qos(latched=True))
    assert probe.wait_for_subscribers("/altitude_setpoint", 1, timeout=STARTUP_S)
    setpoint.publish(Float64(data=94.6))
    nodes["controller"].wait_for_output(r"altitude setpoint now 94\.6 m")
    changed_at = t_last()
    # changed_at is the probe's view, which lags the lockstep pair by several sim seconds at
    # its speed (11x and more): fly 60 s past it, the law settles within 1 cm in about 35 s,
    # and judge the last 5 s.
    fly_until(changed_at + 60.0)
    end = t_last()
    last = [KITE.l * math.sin(m.position[0]) for m in joints.messages
            if stamp_s(m) > end - 5.0]
    assert np.max(np.abs(np.array(last) - 94.6)) < 0.01
    for name, node in nodes.items():
        assert node.returncode is None, f"{name} ended:\n{node.output()}"
        assert "Traceback" not in node.output() and "time-outs" not in node.output()
    states = [json.loads(m.data) for m in flight.messages]
    assert states and not any(s["frozen"] or s["stalled"] or s["line_slack"] for s in states)


def law_env() -> dict[str, str]:
    return {"PYTHONPATH": str(LAWS_DIR)}


def test_a_user_law_by_import_path_and_law_changes(launch, probe):
    cmd = probe.subscribe("/bridle_angle_cmd", Float64)
    node = launch("controller", params={"law": "kite_test_laws:HoldAngle"}, env=law_env())
    wind = probe.publisher("/wind", Vector3Stamped)
    state = probe.publisher("/joint_states", JointState)
    assert probe.wait_for_publishers("/bridle_angle_cmd", 1, timeout=STARTUP_S), node.output()
    for topic in ("/wind", "/joint_states"):
        assert probe.wait_for_subscribers(topic, 1, timeout=STARTUP_S), node.output()
    node.wait_for_output(r"law kite_test_laws:HoldAngle")
    message = Vector3Stamped()
    message.vector.x = 7.0
    wind.publish(message)
    probe.spin_for(0.5)
    assert len(cmd) == 0  # a feedback law: nothing until the state comes
    assert "reads joint_states: none yet" in node.output()
    eq = useful_equilibrium(KITE, math.radians(55), 7.0)
    joints = JointState(name=["line_angle", "pitch", "bridle_angle", "bridle_length"],
                        position=[eq.gamma, eq.theta, math.radians(55), KITE.r],
                        velocity=[0.0, 0.0, 0.0, 0.0])

    def feed_until(predicate, timeout: float = 5.0) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            wind.publish(message)
            state.publish(joints)
            if probe.spin_until(predicate, 0.1):
                return True
        return False

    assert feed_until(lambda: cmd.messages and cmd.messages[-1].data == math.radians(50)), \
        node.output()
    # Bad ones are refused with make_law's reason, the law running on.
    for bad, reason in (("nope", "unknown control law 'nope'"),
                        ("no_such_module_here:Law", "cannot import 'no_such_module_here'"),
                        ("kite_test_laws:Missing", "has no 'Missing'"),
                        ("kite_test_laws:not_a_law", "does not implement the ControlLaw")):
        (result,) = probe.set_parameters("/controller", {"law": bad})
        assert not result.successful and reason in result.reason, result.reason
    assert probe.get_parameters("/controller", ["law"])["law"] == "kite_test_laws:HoldAngle"
    # Its own settings reach it (the law built again), a misspelt one is refused.
    (result,) = probe.set_parameters("/controller", {"law_settings": "hold_delta=0.8"})
    assert result.successful, result.reason
    assert feed_until(lambda: cmd.messages[-1].data == 0.8), node.output()
    assert "law now kite_test_laws:HoldAngle (hold_delta=0.8)" in node.output()
    (result,) = probe.set_parameters("/controller", {"law_settings": "hold_delt=0.7"})
    assert not result.successful and "no setting hold_delt" in result.reason, result.reason
    # A good one switches: the open loop at 7 m/s and the default setpoint commands 55°; it
    # takes no settings, so they go with it.
    (result,) = probe.set_parameters("/controller", {"law": "open_loop"})
    assert not result.successful and "takes no settings" in result.reason, result.reason
    (result,) = probe.set_parameters("/controller", {"law": "open_loop", "law_settings": ""},
                                     atomic=True)
    assert result.successful, result.reason
    assert feed_until(lambda: cmd.messages[-1].data == pytest.approx(math.radians(55), abs=1e-9))
    assert "law now open_loop" in node.output()
    assert node.returncode is None


@pytest.mark.parametrize(("law", "settings", "reason"), [
    ("nope", "", "unknown control law 'nope'"),
    ("no_such_module_here:Law", "", "cannot import 'no_such_module_here'"),
    ("kite_test_laws:not_a_law", "", "does not implement the ControlLaw"),
    ("pid", "proportionl=0.5", "PidGains has no setting 'proportionl' (did you mean "
                               "'proportional'?"),
    ("lqr", "altitude=high", "LqrWeights.altitude takes a number"),
    ("pid", "integral=0.01, proportional", "law_settings: 'proportional' is not name=value"),
])
def test_a_bad_law_at_startup_exits_2_with_the_reason(launch, law, settings, reason):
    params = {"law": law, **({"law_settings": settings} if settings else {})}
    node = launch("controller", params=params, env=law_env())
    assert node.wait(STARTUP_S) == EXIT_BAD_PARAMETER, node.output()
    error_lines = [line for line in node.output().splitlines() if "[ERROR]" in line]
    assert len(error_lines) == 1 and "law" in error_lines[0] and reason in error_lines[0], \
        node.output()
