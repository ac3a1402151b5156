"""The simulator's configuration without DDS: its parameter rows come from the dataclasses."""

from __future__ import annotations

import math
from dataclasses import fields

import pytest

from kite_ros.actuator import MotorParams, ReelParams
from kite_ros.nodes import simulator
from kite_ros.sensors import SensorParams
from kite_ros.simulator_config import build_config, input_ranges, make_simulation, stamped_command

SERVOS = {MotorParams: False, ReelParams: True, SensorParams: True}  # class: read-only


def defaults() -> dict:
    return {name: row.default for name, row in simulator.PARAMETERS.items()
            if not hasattr(row.default, "name")} | {"initial_state": None}


def test_every_field_of_the_motor_reel_and_sensors_is_a_parameter_of_the_node():
    for cls, read_only in SERVOS.items():
        for f in fields(cls):
            row = simulator.PARAMETERS[f.metadata["parameter"]]
            degrees = f.metadata["degrees"]
            assert degrees == row.unit.startswith("deg"), f.name
            assert degrees == f.metadata["parameter"].endswith(("_deg", "_deg_s", "_deg_s2"))
            default = math.radians(row.default) if degrees else row.default
            assert default == pytest.approx(f.default, rel=1e-15), f.name
            assert (row.unit, row.range, row.read_only) == (
                f.metadata["unit"], f.metadata["range"], read_only), f.name
            assert row.description == f.metadata["description"]


def test_the_contract_of_the_generated_rows_is_kept():
    # Names, defaults, units and ranges a person types: as they were written by hand.
    rows = simulator.PARAMETERS
    assert rows["motor_rate_limit_deg_s"].default == 60.0
    assert rows["motor_accel_limit_deg_s2"].range == (0.01, 1.0e7)
    assert (rows["delta_min_deg"].default, rows["delta_max_deg"].default) == (20.0, 80.0)
    assert rows["sensor_seed"].range == (0, 2**31 - 1) and rows["sensor_seed"].default == 0
    assert not rows["motor_damping"].read_only and rows["reel_damping"].read_only


def test_the_default_parameters_build_the_default_servos_and_sensors():
    config = build_config(defaults())
    assert config.motor == MotorParams() and config.reel is None
    assert config.sensors == SensorParams()
    assert not config.sensors.model(config.publish_rate_hz).active
    reel = build_config(defaults() | {"reel_enabled": True}).reel
    assert reel == ReelParams()
    sensed = build_config(defaults() | {"sensor_latency_s": 0.1, "sensor_noise_pitch": 0.01})
    assert sensed.sensors.noise == (0.0, 0.0, 0.01, 0.0)
    assert sensed.sensors.model(50.0)._past.maxlen == 6  # 0.1 s at 50 Hz: 5 periods late


def test_a_bad_motor_or_reel_value_is_refused_naming_its_parameters():
    with pytest.raises(ValueError, match=r"delta_min_deg.*delta_max_deg.*motor range"):
        build_config(defaults() | {"delta_min_deg": 85.0})
    with pytest.raises(ValueError, match=r"r_min, r_max.*reel range"):
        build_config(defaults() | {"reel_enabled": True, "r_min": 1.5})
    with pytest.raises(ValueError, match="physics_dt"):
        build_config(defaults() | {"physics_dt": 0.05, "publish_rate_hz": 20.0})
    with pytest.raises(ValueError, match="initial_delta_deg / initial_state"):
        make_simulation(build_config(defaults() | {"initial_state": [math.nan, 0, 0, 0]}))


def test_a_stamped_command_gives_delta_and_r_or_says_why_not():
    assert stamped_command(["bridle_angle"], [0.9], False) == (0.9, None, None)
    assert stamped_command(["bridle_length", "bridle_angle"], [1.1, 0.9], True) == \
        (0.9, 1.1, None)
    with pytest.raises(ValueError, match="no position for joint 'bridle_angle'"):
        stamped_command(["bridle_angle"], [], False)
    with pytest.raises(ValueError, match="the reel is off"):
        stamped_command(["bridle_angle", "bridle_length"], [0.9, 1.0], False)
    with pytest.raises(ValueError, match="'bridle_length' without a position"):
        stamped_command(["bridle_angle", "bridle_length"], [0.9], True)
    # The winch's line, joint line_length, only with the winch on.
    command = stamped_command(["bridle_angle", "bridle_length", "line_length"],
                              [0.9, 1.1, 101.5], True, winch_on=True)
    assert command == (0.9, 1.1, 101.5) and command.line_length == 101.5
    assert stamped_command(["line_length", "bridle_angle"], [99.0, 0.9], False,
                           winch_on=True) == (0.9, None, 99.0)
    with pytest.raises(ValueError, match="'line_length' but the winch is off"):
        stamped_command(["bridle_angle", "line_length"], [0.9, 101.0], False)
    with pytest.raises(ValueError, match="'line_length' without a position"):
        stamped_command(["bridle_angle", "line_length"], [0.9], False, winch_on=True)


def test_telemetry_rate_decimates_by_whole_periods_and_refuses_what_it_cannot_do():
    assert build_config(defaults()).telemetry_every == 1  # 0: every period, as before
    assert build_config(defaults() | {"telemetry_rate_hz": 5.0}).telemetry_every == 10
    assert build_config(defaults() | {"telemetry_rate_hz": 50.0}).telemetry_every == 1
    for bad in (60.0, float("nan"), -1.0):
        with pytest.raises(ValueError, match="telemetry_rate_hz"):
            build_config(defaults() | {"telemetry_rate_hz": bad})


def test_input_ranges_follow_the_motor_reel_and_winch():
    ranges = input_ranges(build_config(defaults()))
    motor = MotorParams()
    assert ranges["bridle_angle_cmd"]["data"] == (motor.delta_min, motor.delta_max)
    assert ranges["bridle_angle_cmd/stamped"]["position"] == (motor.delta_min, motor.delta_max)
    assert ranges["bridle_length_cmd"]["data"] == (1.0, 1.0)  # no reel: only the kite's r
    reel = ReelParams()
    with_reel = input_ranges(build_config(defaults() | {"reel_enabled": True}))
    assert with_reel["bridle_angle_cmd/stamped"]["bridle_length"] == (reel.r_min, reel.r_max)
    with_winch = input_ranges(build_config(defaults() | {"winch_enabled": True, "l_min": 50.0,
                                                          "l_max": 120.0}))
    assert with_winch["bridle_angle_cmd/stamped"]["line_length"] == (50.0, 120.0)
    assert with_winch["line_length_cmd"]["data"] == (50.0, 120.0)
    assert set(ranges) == {"bridle_angle_cmd", "bridle_angle_cmd/stamped", "bridle_length_cmd",
                           "line_length_cmd", "wind"}
