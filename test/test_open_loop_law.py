"""The paper's open-loop law at its limits: both clamps, the saturation flag, what it asked for.

At 7 m/s the equilibrium of δ = 55° puts Q at 95.024 m; 0.1 m higher needs δ = 57.41°, above a
55° end stop; 0.5 m lower needs 47.84°, inside it.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from kite_ros.control import ActuatorLimits, Measurement, OpenLoop, open_loop_delta
from kite_ros.model import KiteParams, useful_equilibrium

PARAMS = KiteParams()
RANGE = (math.radians(20.0), math.radians(55.0))
TOP = PARAMS.l * math.sin(useful_equilibrium(PARAMS, math.radians(55.0), 7.0).gamma)


def test_a_setpoint_above_the_range_clamps_to_the_upper_stop():
    command = open_loop_delta(PARAMS, TOP + 0.1, 7.0, RANGE)
    assert command.delta == RANGE[1]  # the clamp itself, not a solution that happens to be near
    assert command.saturated
    assert math.degrees(command.delta_required) == pytest.approx(57.405, abs=1e-3)


def test_a_setpoint_below_the_range_clamps_to_the_lower_stop():
    # 7.5 m/s with the top of a 38.5° stop: the paper's gust, which the law cannot follow
    low = (math.radians(38.5), math.radians(55.0))
    command = open_loop_delta(PARAMS, TOP, 7.5, low)
    assert command.delta == low[0]
    assert command.saturated
    assert command.delta_required < low[0] - math.radians(0.5)


def test_inside_the_range_the_command_is_the_solution_and_not_saturated():
    command = open_loop_delta(PARAMS, TOP - 0.5, 7.0, RANGE)
    assert not command.saturated
    assert command.delta == command.delta_required
    assert math.degrees(command.delta) == pytest.approx(47.843, abs=1e-3)


def test_on_the_stop_to_round_off_is_not_saturation():
    command = open_loop_delta(PARAMS, TOP, 7.0, RANGE)
    assert not command.saturated
    assert command.delta == pytest.approx(RANGE[1], abs=1e-9)


def test_the_law_object_reports_delta_saturation_and_keeps_r():
    law = OpenLoop(PARAMS, ActuatorLimits(RANGE), TOP + 0.1, 0.05)
    measured = Measurement(t=0.0, wind=7.0, gamma=1.25, gamma_rate=0.0, theta=0.2,
                           theta_rate=0.0, delta=RANGE[1], r=1.1, altitude_q=TOP)
    command = law.update(measured)
    assert command.delta == RANGE[1]
    assert command.delta_saturated and command.saturated and not command.r_saturated
    assert command.r == 1.1


def test_spline_schedule_is_scipys_spline_and_its_derivatives():
    """The schedule's own piece evaluation against scipy's PPoly, inside and beyond the knots.

    Measured gap 1.8e-15 (round-off of two Horner orders); 1e-12 still fails a wrong piece, a
    dropped coefficient or a wrong derivative factor by orders of magnitude.
    """
    from scipy.interpolate import CubicSpline

    from kite_ros.control.open_loop import spline_schedule

    knots = np.arange(0.0, 10.0, 0.05)
    spline = CubicSpline(knots, np.sin(knots) + 0.1 * knots**2)
    schedule = spline_schedule(spline)
    for t in np.random.default_rng(7).uniform(-1.0, 11.0, 500):
        assert schedule.value(t) == pytest.approx(float(spline(t)), abs=1e-12)
        assert schedule.rate(t) == pytest.approx(float(spline(t, 1)), abs=1e-12)
        assert schedule.accel(t) == pytest.approx(float(spline(t, 2)), abs=1e-12)
