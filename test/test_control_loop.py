"""The controller's loop without DDS: what the law is fed, holds, and lockstep answers."""

from __future__ import annotations

import math
from types import SimpleNamespace

import pytest

from kite_ros.control_loop import (
    ControlLoop,
    build_config,
    build_law,
    law_key,
    measurement,
    parse_law_settings,
    state_from,
)
from kite_ros.lockstep import NS, WARNING_PERIOD_S
from kite_ros.model import KiteParams, useful_equilibrium

MS = 1_000_000
EQ = useful_equilibrium(KiteParams(), math.radians(55.0), 7.0)
STATE = (EQ.gamma, 0.0, EQ.theta, 0.0, math.radians(55.0), 0.0, KiteParams().r, 0.0,
         KiteParams().l, 0.0)


def loop(law: str = "open_loop", lockstep: bool = False, **values) -> ControlLoop:
    config = build_config({"kite_params_file": "", "law": law, "rate_hz": 50.0,
                           "altitude_setpoint": None, "delta_min_deg": 20.0,
                           "delta_max_deg": 80.0, "r_min": None, "r_max": None,
                           "wind_timeout_s": 1.0, "lockstep": lockstep,
                           "lockstep_wind_period_s": 0.0, "use_sim_time": lockstep} | values)
    return ControlLoop(config, build_law(config))


def warnings(control: ControlLoop) -> list[str]:
    texts = [text for level, text in control.log if level == "warning"]
    control.log.clear()
    return texts


def test_the_state_of_joint_states_and_the_measurement_of_it():
    joints = SimpleNamespace(name=["pitch", "line_angle", "bridle_angle"],
                             position=[0.2, 1.1, 0.9], velocity=[0.01, 0.02, 0.03])
    state = state_from(joints, KiteParams())
    assert state == (1.1, 0.02, 0.2, 0.01, 0.9, 0.03, KiteParams().r, 0.0, KiteParams().l, 0.0)
    m = measurement(2.0, 7.0, state, KiteParams())
    assert m.altitude_q == KiteParams().l * math.sin(1.1) and m.delta_rate == 0.03
    # the winch's joint: Q at the applied line length
    wound = SimpleNamespace(name=[*joints.name, "line_length"], position=[*joints.position, 120.0],
                            velocity=[*joints.velocity, -0.5])
    m = measurement(2.0, 7.0, state_from(wound, KiteParams()), KiteParams())
    assert m.altitude_q == 120.0 * math.sin(1.1)
    assert (m.line_length, m.line_rate) == (120.0, -0.5)
    joints.velocity = [0.01]
    assert state_from(joints, KiteParams()) is None  # a joint without its velocity


def test_free_running_holds_without_wind_then_commands_then_holds_stale_wind_once():
    control = loop()
    assert control.on_timer(0) is None
    assert warnings(control) == ["no wind message yet: no command yet"]
    assert control.on_timer(20 * MS) is None and warnings(control) == []  # once an episode
    assert control.on_wind(0, 7.0, 30 * MS, 0.0) is None  # not lockstep: the timer answers
    answer = control.on_timer(40 * MS)
    assert answer is not None and answer.stamp_ns == 40 * MS
    assert control.log == [("info", "commanding again")]
    control.log.clear()
    held = control.on_timer(30 * MS + 2 * NS)  # the wind is 2 s old, the timeout 1 s
    assert held is not None and held.command == answer.command
    assert [w.split(":")[0] for w in warnings(control)] == ["wind older than 1 s"]
    control.on_timer(30 * MS + 3 * NS)
    assert warnings(control) == []


def test_the_command_is_the_laws_on_the_measurement_bit_for_bit():
    control, reference = loop(), loop()
    control.on_wind(0, 7.25, 0, 0.0)
    answer = control.on_timer(100 * MS)
    law = reference.law
    m = measurement(0.1, 7.25, reference._assumed_state(), reference.config.kite)
    law.reset(m)
    assert answer is not None and answer.command == law.update(m)


def test_lockstep_answers_a_tick_once_its_state_and_wind_are_in():
    control = loop("pid", lockstep=True)
    tick = 1 * NS
    assert control.on_clock(tick, 0.0) is None  # nothing in yet
    assert control.on_wind(tick, 7.0, tick, 0.0) is None  # the state stamped at the tick too
    answer = control.on_state(tick, STATE, tick, 0.0)
    assert answer is not None and answer.stamp_ns == tick
    assert control.on_clock(tick, 0.0) is None  # a repeat of the tick answered
    again = loop("pid", lockstep=True)  # the same events in another order: the same answer
    again.on_state(tick, STATE, tick, 0.0)
    again.on_wind(tick, 7.0, tick, 0.0)
    replay = again.on_clock(tick, 0.0)
    assert replay is not None and replay.command == answer.command


def test_lockstep_uses_the_ticks_own_wind_and_warns_of_a_wrong_period():
    control = loop(lockstep=True)
    for stamp, speed in ((0, 7.0), (20 * MS, 7.5), (40 * MS, 8.0)):
        control.on_wind(stamp, speed, 0, 0.0)
    first = control.on_clock(20 * MS, 0.0)
    reference = loop()
    m = measurement(0.02, 7.5, reference._assumed_state(), reference.config.kite)
    reference.law.reset(m)
    assert first is not None and first.command == reference.law.update(m)
    assert warnings(control) == []
    assert control.on_clock(60 * MS, 0.0) is not None  # 40 ms after: the law is built for 20
    assert ["ticks 0.04 s apart" in w for w in warnings(control)] == [True]
    control.on_clock(100 * MS, 0.0)
    assert warnings(control) == []  # said once


def test_lockstep_waits_for_a_late_wind_sample_and_says_so_throttled():
    control = loop(lockstep=True, lockstep_wind_period_s=0.02)
    control.on_wind(50 * MS, 7.0, 0, 0.0)  # newer than the tick only
    assert control.on_clock(20 * MS, 1.0) is None
    assert ["no wind sample for the tick at 0.020 s" in w for w in warnings(control)] == [True]
    control.on_wind(60 * MS, 7.0, 0, 1.1)
    assert warnings(control) == []  # within WARNING_PERIOD_S
    control.on_wind(70 * MS, 7.0, 0, 1.0 + WARNING_PERIOD_S)
    assert len(warnings(control)) == 1
    assert control.on_wind(15 * MS, 7.0, 0, 7.0) is not None  # the late one: answered


def test_law_settings_are_comma_separated_names_and_yaml_scalars():
    assert parse_law_settings("") == parse_law_settings(" , ") == ()
    assert parse_law_settings("sensor_lag=0.2, compiled=false,qp_solver=qrqp , substeps=2") == (
        ("sensor_lag", 0.2), ("compiled", False), ("qp_solver", "qrqp"), ("substeps", 2))
    for text, match in (("sensor_lag", "'sensor_lag' is not name=value"),
                        ("2x=1", "'2x=1' is not name=value"),
                        ("a=1, a=2", "a is given twice"),
                        ("a=[1", "a='\\[1' is not a number"),
                        ("a=", "a='' is not a number"),
                        ("a={b: 1}", "a='{b: 1}' is not a number, true/false or a word")):
        with pytest.raises(ValueError, match=f"law_settings: {match}"):
            parse_law_settings(text)


def test_law_settings_reach_the_law_and_a_change_builds_a_new_one():
    control = loop("pid", law_settings="proportional=0.5")
    assert control.law.gains.proportional == 0.5
    assert control.config.law_label == "pid (proportional=0.5)"
    assert loop("pid").config.law_label == "pid"
    assert law_key(control.config) != law_key(loop("pid").config)
    with pytest.raises(ValueError, match="law: control law 'pid' could not be built: PidGains "
                                         "has no setting 'proportionl'"):
        loop("pid", law_settings="proportionl=0.5")
