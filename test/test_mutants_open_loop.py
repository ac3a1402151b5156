"""kite_ros.control.open_loop: refusals, the search range and the schedule (against mutmut).

The flight tests fly the law inside its range; these pin what they leave free: each refusal
and its message, the search range beyond the motor's and the knots of the schedule.
"""

from __future__ import annotations

import math
import re

import numpy as np
import pytest

from kite_ros.control.open_loop import DELTA_SEARCH, open_loop_delta, open_loop_schedule
from kite_ros.model import KiteParams, useful_equilibrium

PARAMS = KiteParams()
RANGE = (math.radians(20.0), math.radians(55.0))
TOP = PARAMS.l * math.sin(useful_equilibrium(PARAMS, math.radians(55.0), 7.0).gamma)


def test_the_search_range_is_one_to_89_degrees():
    assert DELTA_SEARCH == (math.radians(1.0), math.radians(89.0))


def test_a_setpoint_outside_the_line_is_refused_by_name():
    for altitude in (0.0, -1.0, PARAMS.l, PARAMS.l + 1.0, math.nan, math.inf):
        with pytest.raises(ValueError, match=re.escape(
                f"altitude setpoint must be within (0, l = {PARAMS.l:g}) m, got {altitude}")):
            open_loop_delta(PARAMS, altitude, 7.0, RANGE)
    # Just inside the line is a setpoint (too high to fly, which is another refusal).
    with pytest.raises(ValueError, match=r"^no unstalled pitch gives a line angle of 89\.997"):
        open_loop_delta(PARAMS, PARAMS.l * (1 - 1e-9), 7.0, RANGE)


def test_a_bad_motor_range_is_refused_by_name():
    for bad in ((0.0, 1.0), (-0.1, 1.0), (1.0, 1.0), (1.0, 0.5), (0.5, math.pi),
                (0.5, math.nan), (math.nan, 1.0), (0.5, math.inf)):
        with pytest.raises(ValueError, match=re.escape(
                f"delta_range must satisfy 0 < min < max < 180°, got {bad}")):
            open_loop_delta(PARAMS, TOP, 7.0, bad)
    # The widest range there is, and a narrow one, are accepted.
    assert open_loop_delta(PARAMS, TOP, 7.0, (1e-9, math.pi - 1e-9)).delta == pytest.approx(
        math.radians(55.0), abs=1e-6)
    narrow = open_loop_delta(PARAMS, TOP, 7.0, (math.radians(30.0), math.radians(30.5)))
    assert narrow.saturated and narrow.delta == math.radians(30.5)


def test_a_bad_wind_is_refused():
    with pytest.raises(ValueError, match="wind"):
        open_loop_delta(PARAMS, TOP, math.nan, RANGE)


def test_the_law_searches_past_a_narrow_motor_range_to_say_what_it_wanted():
    # The motor reaches only 30-31°; the law still finds the 55° it needs, and its line angle
    # and pitch are those of the setpoint's equilibrium.
    command = open_loop_delta(PARAMS, TOP, 7.0, (math.radians(30.0), math.radians(31.0)))
    assert command.delta_required == pytest.approx(math.radians(55.0), abs=1e-6)
    assert command.delta == math.radians(31.0) and command.saturated
    kite = useful_equilibrium(PARAMS, math.radians(55.0), 7.0)
    assert command.gamma == pytest.approx(math.asin(TOP / PARAMS.l), rel=1e-15)
    assert command.gamma == pytest.approx(kite.gamma, abs=1e-9)
    assert command.theta == pytest.approx(kite.theta, abs=1e-7)
    # Without a range the search range is the motor's: the default command is the solution.
    free = open_loop_delta(PARAMS, TOP - 0.5, 7.0)
    assert not free.saturated and free.delta == free.delta_required
    assert math.degrees(free.delta) == pytest.approx(47.843, abs=1e-3)


def test_the_schedule_is_the_law_at_every_tick_and_beyond_the_last():
    def wind(t):
        return 7.0 + 0.2 * math.sin(t)

    t_final, period = 2.0, 0.1
    schedule = open_loop_schedule(PARAMS, TOP - 0.5, wind, t_final, RANGE, period)
    for k in range(int(round((t_final + period) / period)) + 1):
        t = k * period
        expected = open_loop_delta(PARAMS, TOP - 0.5, wind(t), RANGE).delta
        assert schedule.value(t) == pytest.approx(expected, abs=1e-12), t
    # The default period is 50 ms: the spline passes through the law at each 50 ms tick.
    default = open_loop_schedule(PARAMS, TOP - 0.5, wind, 0.5, RANGE)
    for k in range(11):
        t = 0.05 * k
        expected = open_loop_delta(PARAMS, TOP - 0.5, wind(t), RANGE).delta
        assert default.value(t) == pytest.approx(expected, abs=1e-12), t
    # The default range is the search range: at 7.5 m/s the law leaves the paper's 38.5° stop.
    low = open_loop_schedule(PARAMS, TOP, lambda t: 7.5, 0.2)
    assert low.value(0.1) == pytest.approx(
        open_loop_delta(PARAMS, TOP, 7.5).delta_required, abs=1e-12)
    assert low.value(0.1) < math.radians(38.0)


def test_spline_schedule_picks_the_first_piece_of_any_spline():
    # open_loop_schedule's not-a-knot splines have the same cubic on their first two pieces;
    # a clamped spline does not, and before and on its first piece the first one is used.
    from scipy.interpolate import CubicSpline

    from kite_ros.control.open_loop import spline_schedule

    knots = np.array([0.0, 1.0, 2.0, 3.0])
    spline = CubicSpline(knots, [0.0, 1.0, 0.0, 2.0], bc_type="clamped")
    schedule = spline_schedule(spline)
    for t in (-0.5, 0.0, 0.3, 0.9, 1.5, 2.9, 3.5):
        assert schedule.value(t) == pytest.approx(float(spline(t)), abs=1e-12)
        assert schedule.rate(t) == pytest.approx(float(spline(t, 1)), abs=1e-12)
        assert schedule.accel(t) == pytest.approx(float(spline(t, 2)), abs=1e-12)


def test_the_law_object_keeps_what_it_was_built_with():
    from kite_ros.control import ActuatorLimits, OpenLoop

    limits = ActuatorLimits(RANGE)
    law = OpenLoop(PARAMS, limits, TOP, 0.1)
    assert (law.params, law.limits, law.setpoint, law.period) == (PARAMS, limits, TOP, 0.1)


def test_the_schedule_in_a_gust_is_the_spline_through_one_tick_past_t_final():
    # Knots at 0, period, …, t_final + period, one a tick (a not-a-knot spline): one knot
    # more or less moves the spline between its knots, in a varying wind.
    from scipy.interpolate import CubicSpline

    from kite_ros.control.open_loop import spline_schedule

    def gust(t):
        return 7.0 + 0.4 * math.sin(3.0 * t)

    t_final, period = 1.0, 0.1
    schedule = open_loop_schedule(PARAMS, TOP - 0.5, gust, t_final, RANGE, period)
    knots = np.array([k * period for k in range(12)])  # 0 … 1.1 s
    laws = [open_loop_delta(PARAMS, TOP - 0.5, gust(t), RANGE).delta for t in knots]
    expected = spline_schedule(CubicSpline(knots, laws))
    for t in np.linspace(0.0, 1.3, 27):
        assert schedule.value(t) == pytest.approx(expected.value(t), rel=1e-15, abs=0), t
        assert schedule.rate(t) == pytest.approx(expected.rate(t), rel=1e-12, abs=1e-15), t
    # the last tick's knot and no other past it: between 1.0 and 1.1 the spline is the law's
    # through the knots above, not one through more of them
    more = np.array([k * period for k in range(13)])
    longer = spline_schedule(CubicSpline(more, laws + [
        open_loop_delta(PARAMS, TOP - 0.5, gust(1.2), RANGE).delta]))
    assert abs(schedule.value(1.05) - longer.value(1.05)) > 1e-9


def test_the_schedule_saturates_at_the_motor_range_it_is_given():
    # The motor reaches only 30-31°: every knot is its 31° stop (the law wants 47.8°).
    narrow = (math.radians(30.0), math.radians(31.0))
    schedule = open_loop_schedule(PARAMS, TOP - 0.5, lambda t: 7.0, 0.2, narrow, 0.1)
    for t in (0.0, 0.05, 0.1, 0.2, 0.3):
        assert schedule.value(t) == pytest.approx(math.radians(31.0), abs=1e-15), t
    assert open_loop_delta(PARAMS, TOP - 0.5, 7.0, narrow).delta_required > math.radians(47.0)
