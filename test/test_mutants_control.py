"""kite_ros.control.law and .winch_mode against their documented contracts (against mutmut).

The law protocol's checks are tested at their bounds and by their exact messages; the winch
mode period by period against its module docstring's formulas, written out here: the wind
low-passed as W̄ ← W̄ + (W − W̄)·min(1, T/τ), the target l* = h / sin Γ_c(W̄) clamped to the
winch's range, approached at no more than ``reel_speed``·T a period. The bridle law inside it
is a user's law that records what it was given, so that what the winch mode hands it is seen.
"""

from __future__ import annotations

import math
from dataclasses import replace
from decimal import Decimal
from fractions import Fraction

import numpy as np
import pytest
from scipy.optimize import brentq

from kite_ros.actuator import MotorParams, ReelParams
from kite_ros.aero import LinearAero
from kite_ros.control import ActuatorLimits, Command, Measurement
from kite_ros.control.law import check_period, check_setpoint, make_law, settings_from
from kite_ros.control.schedule import (
    ENVELOPE_MARGIN,
    WIND_GRID,
    GainSchedule,
    OperatingPoint,
    Scheduled,
    WindTable,
    _bridle_angle,
    _bridle_length,
    _nearest,
    envelope_top,
    linear_model,
    pitch_roots,
    reachable_setpoint,
    state_names,
    trim,
)
from kite_ros.control.winch_mode import (
    CRUISE_DELTA,
    REEL_SPEED,
    STABLE_DELTA_RANGE,
    TIME_CONSTANT,
    WinchMode,
    winch_capable,
)
from kite_ros.model import (
    KiteParams,
    jacobian,
    line_angle,
    load_factor,
    pitch_balance,
    state_derivative,
    useful_equilibrium,
)
from kite_ros.model.dynamics import Bridle
from kite_ros.model.scalar_math import SCALAR
from kite_ros.winch import SMALL_GENERATOR, WinchParams

PARAMS = KiteParams()
PERIOD = 0.05
DELTA_RANGE = (math.radians(10.0), math.radians(35.0))
L_RANGE = (20.0, 150.0)
SETPOINT = 80.0


class Recorder:
    """A user's bridle law: records how it was built and what it read, commands 33° and r."""

    def __init__(self, params, limits, setpoint, period):
        self.built = (params, limits, setpoint, period)
        self.setpoint = setpoint
        self.resets: list[Measurement] = []
        self.updates: list[Measurement] = []

    def reset(self, measurement):
        self.resets.append(measurement)

    def update(self, measurement):
        self.updates.append(measurement)
        return Command(math.radians(33.0), measurement.r, delta_saturated=True,
                       r_saturated=False, off_table=True)


def _measured(wind=7.0, line_length=None, t=0.0):
    gamma = math.radians(60.0)
    return Measurement(t=t, wind=wind, gamma=gamma, gamma_rate=0.0, theta=0.3, theta_rate=0.0,
                       delta=math.radians(30.0), r=1.0, altitude_q=PARAMS.l * math.sin(gamma),
                       line_length=line_length)


def _mode(l_range=L_RANGE, period=PERIOD, **kw):
    limits = ActuatorLimits(DELTA_RANGE, l_range=l_range)
    inner = Recorder(PARAMS, limits, SETPOINT, period)
    return WinchMode(inner, PARAMS, limits, period, **kw), inner


def _target(wind, setpoint=SETPOINT):
    """l* = h / sin Γ_c(W̄), Γ_c the cruise bridle's point P (checked an equilibrium)."""
    return setpoint / math.sin(useful_equilibrium(PARAMS, math.radians(30.0), wind).gamma)


# --- law.py: the protocol's checks ------------------------------------------------------------

@pytest.mark.parametrize("delta_range", [
    (0.0, 1.0), (-0.1, 1.0), (1.0, 1.0), (1.0, 0.5), (0.5, math.pi), (0.5, 4.0),
    (math.nan, 1.0), (0.5, math.nan), (-math.inf, 1.0), (0.5, math.inf)])
def test_a_bridle_range_outside_0_to_pi_or_not_ascending_is_refused(delta_range):
    with pytest.raises(ValueError) as error:
        ActuatorLimits(delta_range)
    assert str(error.value) == (f"delta_range must satisfy 0 < min < max < π rad, got "
                                f"{delta_range}")


@pytest.mark.parametrize("name", ["r_range", "l_range"])
@pytest.mark.parametrize("bad", [
    (0.0, 1.0), (-1.0, 1.0), (1.0, 1.0), (1.0, 0.5), (math.nan, 1.0), (0.5, math.nan),
    (-math.inf, 1.0), (0.5, math.inf)])
def test_a_bridle_or_line_length_range_not_positive_and_ascending_is_refused(name, bad):
    with pytest.raises(ValueError) as error:
        ActuatorLimits(DELTA_RANGE, **{name: bad})
    assert str(error.value) == f"{name} must satisfy 0 < min < max (m), got {bad}"


def test_ranges_just_inside_their_bounds_are_taken_and_the_defaults_are_documented():
    tiny, below_pi = 1e-300, math.nextafter(math.pi, 0.0)
    limits = ActuatorLimits((tiny, below_pi), r_range=(tiny, 1e300), l_range=(tiny, 1e300))
    assert limits.delta_range == (tiny, below_pi)
    bare = ActuatorLimits(DELTA_RANGE)
    assert bare.r_range is None and bare.l_range is None
    assert bare.delta_servo == MotorParams() and bare.r_servo == ReelParams()
    assert bare.l_servo == WinchParams()


@pytest.mark.parametrize(("flags", "saturated"), [
    ({}, False), ({"delta_saturated": True}, True), ({"r_saturated": True}, True),
    ({"line_saturated": True}, True), ({"off_table": True}, False)])
def test_a_command_is_saturated_when_any_one_actuator_is(flags, saturated):
    assert Command(0.5, 1.0, **flags).saturated is saturated


def test_a_command_defaults_to_no_flags_and_no_line():
    command = Command(0.5, 1.0)
    assert (command.delta_saturated, command.r_saturated, command.off_table,
            command.line_saturated) == (False, False, False, False)
    assert command.line_length is None


@pytest.mark.parametrize("setpoint", [0.0, -1.0, PARAMS.l, PARAMS.l + 1.0, math.nan, math.inf])
def test_a_setpoint_outside_0_to_l_is_refused_with_its_value(setpoint):
    with pytest.raises(ValueError) as error:
        check_setpoint(PARAMS, setpoint)
    assert str(error.value) == f"setpoint must be within (0, l = 100) m, got {setpoint}"


def test_a_setpoint_just_inside_0_to_l_is_taken():
    check_setpoint(PARAMS, 1e-300)
    check_setpoint(PARAMS, math.nextafter(PARAMS.l, 0.0))


@pytest.mark.parametrize("period", [0.0, -0.05, math.nan, math.inf])
def test_a_period_not_positive_and_finite_is_refused(period):
    with pytest.raises(ValueError) as error:
        check_period(period)
    assert str(error.value) == f"period must be positive and finite, got {period}"
    check_period(1e-300)


def test_make_law_reads_a_given_table_and_builds_with_its_arguments():
    limits = ActuatorLimits(DELTA_RANGE)
    law = make_law("mine", PARAMS, limits, SETPOINT, PERIOD, laws={"mine": Recorder})
    assert isinstance(law, Recorder)
    assert law.built == (PARAMS, limits, SETPOINT, PERIOD)
    with pytest.raises(ValueError) as error:  # the given table, not the package's
        make_law("pid", PARAMS, limits, SETPOINT, PERIOD, laws={"mine": Recorder, "a": Recorder})
    assert str(error.value) == ("unknown control law 'pid': use one of a, mine or an import "
                                "path package.module:Class")


def _raises_type_error(params, limits, setpoint, period):
    raise TypeError("no such argument")


def _not_a_law(params, limits, setpoint, period):
    return Command(0.5, 1.0)


def test_make_law_names_what_went_wrong_exactly():
    limits = ActuatorLimits(DELTA_RANGE)
    cases = {
        "kite_ros.no_such:Law": "control law 'kite_ros.no_such:Law': cannot import "
                                "'kite_ros.no_such': No module named 'kite_ros.no_such'",
        f"{__name__}:Missing": f"control law '{__name__}:Missing': '{__name__}' has no "
                               f"'Missing'",
        # Split at the first colon: the module's name has none.
        f"{__name__}:Recorder:x": f"control law '{__name__}:Recorder:x': '{__name__}' has no "
                                  f"'Recorder:x'",
        f"{__name__}:PARAMS": f"control law '{__name__}:PARAMS' is not a class or function",
        f"{__name__}:_raises_type_error": f"control law '{__name__}:_raises_type_error' "
                                          f"could not be built: no such argument",
        f"{__name__}:_not_a_law": f"control law '{__name__}:_not_a_law' does not implement the "
                                 f"ControlLaw protocol (a setpoint attribute, "
                                 f"reset(measurement) and update(measurement) -> Command)",
    }
    for spec, message in cases.items():
        with pytest.raises(ValueError) as error:
            make_law(spec, PARAMS, limits, SETPOINT, PERIOD)
        assert str(error.value) == message, spec
    # An import path is split at its first colon, and looked up in no table.
    law = make_law(f"{__name__}:Recorder", PARAMS, limits, SETPOINT, PERIOD, laws={})
    assert isinstance(law, Recorder) and law.built == (PARAMS, limits, SETPOINT, PERIOD)



def test_two_settings_for_a_law_that_takes_none_are_named_comma_separated():
    limits = ActuatorLimits(DELTA_RANGE)
    with pytest.raises(ValueError) as error:
        make_law(f"{__name__}:Recorder", PARAMS, limits, SETPOINT, PERIOD,
                 settings={"gain": 1.0, "lag": 0.2})
    assert str(error.value) == (f"control law '{__name__}:Recorder' takes no settings (given "
                                f"gain, lag)")


def test_a_setting_named_like_no_field_is_still_a_value_error_with_a_suggestion():
    # No field is close to "zzz" (every similarity 0): the message still suggests one of them
    # and lists them all, as for a near miss.
    from kite_ros.control.pid import PidGains

    with pytest.raises(ValueError, match=(
            r"^PidGains has no setting 'zzz' \(did you mean '(proportional|integral|derivative|"
            r"tracking_time)'\? it has proportional, integral, derivative, tracking_time\)$")):
        settings_from(PidGains, {"zzz": 1.0})

# --- winch_mode.py: winch_capable ----------------------------------------------------------------

def test_the_winch_mode_constants_are_the_documented_ones():
    assert CRUISE_DELTA == math.radians(30.0)
    assert STABLE_DELTA_RANGE == (math.radians(20.0), math.radians(40.0))
    assert (TIME_CONSTANT, REEL_SPEED) == (4.0, 0.1)


def test_without_the_winchs_range_the_factory_builds_the_bridle_law_alone():
    limits = ActuatorLimits(DELTA_RANGE)
    build = winch_capable(Recorder)
    assert build.__doc__ == Recorder.__doc__
    law = build(PARAMS, limits, SETPOINT, PERIOD)
    assert isinstance(law, Recorder) and law.built == (PARAMS, limits, SETPOINT, PERIOD)


@pytest.mark.parametrize(("delta_deg", "stable_deg"), [
    ((10.0, 35.0), (20.0, 35.0)), ((25.0, 80.0), (25.0, 40.0)), ((5.0, 60.0), (20.0, 40.0))])
def test_with_the_winchs_range_the_bridle_law_flies_the_stable_bridles_on_a_fixed_line(
        delta_deg, stable_deg):
    limits = ActuatorLimits(tuple(map(math.radians, delta_deg)), r_range=(0.7, 1.3),
                            l_range=L_RANGE)
    law = winch_capable(Recorder)(PARAMS, limits, SETPOINT, PERIOD)
    assert isinstance(law, WinchMode)
    assert (law.params, law.limits, law.period) == (PARAMS, limits, PERIOD)
    assert (law.cruise_delta, law.time_constant, law.reel_speed) == (
        CRUISE_DELTA, TIME_CONSTANT, REEL_SPEED)
    params, inner_limits, setpoint, period = law.inner.built
    assert params is PARAMS and (setpoint, period) == (SETPOINT, PERIOD)
    assert inner_limits == replace(limits, delta_range=tuple(map(math.radians, stable_deg)),
                                   l_range=None)


@pytest.mark.parametrize("delta_deg", [(45.0, 60.0), (40.0, 60.0), (5.0, 20.0), (5.0, 15.0)])
def test_a_bridle_range_that_does_not_overlap_the_stable_one_is_refused(delta_deg):
    limits = ActuatorLimits(tuple(map(math.radians, delta_deg)), l_range=L_RANGE)
    with pytest.raises(ValueError) as error:
        winch_capable(Recorder)(PARAMS, limits, SETPOINT, PERIOD)
    assert str(error.value) == "the winch mode needs a bridle range overlapping [20, 40]°"


@pytest.mark.parametrize(("setpoint", "design_l"), [
    (math.nextafter(PARAMS.l, 0.0), PARAMS.l), (PARAMS.l, L_RANGE[1]), (120.0, L_RANGE[1])])
def test_a_setpoint_at_or_above_the_kites_line_designs_the_bridle_law_on_the_longest(
        setpoint, design_l):
    limits = ActuatorLimits(DELTA_RANGE, l_range=L_RANGE)
    law = winch_capable(Recorder)(PARAMS, limits, setpoint, PERIOD)
    assert law.inner.built[0] == replace(PARAMS, l=design_l)
    assert law.params is PARAMS and law.setpoint == setpoint


# --- winch_mode.py: WinchMode ----------------------------------------------------------------

def test_the_winch_mode_needs_the_winchs_range():
    with pytest.raises(ValueError) as error:
        _mode(l_range=None)
    assert str(error.value) == "the winch mode needs the winch's range (limits.l_range)"


def test_the_setpoint_is_the_bridle_laws():
    mode, inner = _mode()
    assert mode.setpoint == SETPOINT
    mode.setpoint = 70.0
    assert inner.setpoint == 70.0 and mode.setpoint == 70.0


def test_the_first_update_resets_and_the_command_is_the_bridle_laws_with_the_line():
    mode, inner = _mode(reel_speed=1e6)
    first = _measured(line_length=90.0)
    command = mode.update(first)
    assert inner.resets == [first] and inner.updates == [first]
    # Reset on the measured wind, filtered once: still 7 m/s; reached at once at this speed.
    assert command.line_length == pytest.approx(_target(7.0), rel=1e-12)
    assert command.delta == math.radians(33.0) and command.r == 1.0
    assert command.delta_saturated and not command.r_saturated and command.off_table
    assert not command.line_saturated
    mode.update(_measured(t=PERIOD))
    assert len(inner.resets) == 1 and len(inner.updates) == 2


@pytest.mark.parametrize(("line_length", "start"), [(None, PARAMS.l), (90.0, 90.0)])
def test_the_line_starts_where_it_is_and_reels_at_its_speed(line_length, start):
    mode, _ = _mode()
    mode.reset(_measured(line_length=line_length))
    step = REEL_SPEED * PERIOD
    target = _target(7.0)  # 86.4 m: below both starts, reeled in
    for k in range(1, 4):
        command = mode.update(_measured(line_length=line_length, t=k * PERIOD))
        assert command.line_length == pytest.approx(start - k * step, abs=1e-12)
        assert not command.line_saturated
    # Upwards from below the target, at the same speed.
    mode.reset(_measured(line_length=80.0))
    assert mode.update(_measured()).line_length == pytest.approx(80.0 + step, abs=1e-12)
    # Within a step of the target: on it.
    mode.reset(_measured(line_length=target + 0.5 * step))
    assert mode.update(_measured()).line_length == pytest.approx(target, rel=1e-12)
    assert target < 90.0


@pytest.mark.parametrize("period", [PERIOD, 0.5])
def test_the_winch_follows_the_wind_low_passed_over_its_time_constant(period):
    mode, _ = _mode(period=period, reel_speed=1e6)
    mode.reset(_measured(wind=7.0))
    a = period / TIME_CONSTANT
    for k in range(1, 6):
        command = mode.update(_measured(wind=8.0, t=k * period))
        filtered = 8.0 - (8.0 - 7.0) * (1.0 - a) ** k  # the recursion, in closed form
        assert command.line_length == pytest.approx(_target(filtered), rel=1e-10)


def test_a_period_longer_than_the_time_constant_takes_the_wind_as_measured():
    mode, _ = _mode(period=8.0, time_constant=4.0, reel_speed=1e6)
    mode.reset(_measured(wind=7.0))
    assert mode.update(_measured(wind=8.0)).line_length == pytest.approx(_target(8.0),
                                                                        rel=1e-12)


@pytest.mark.parametrize(("l_range", "edge"), [((20.0, 60.0), 60.0), ((100.0, 150.0), 100.0)])
def test_a_target_off_the_winchs_range_is_clamped_and_flagged(l_range, edge):
    mode, _ = _mode(l_range=l_range, reel_speed=1e6)
    command = mode.update(_measured(line_length=90.0))
    assert command.line_length == edge and command.line_saturated


def test_with_no_flight_at_the_cruise_bridle_the_line_is_held_and_flagged():
    mode, inner = _mode(time_constant=PERIOD)  # the filter takes each wind as measured
    mode.reset(_measured(wind=7.0, line_length=90.0))
    mode.update(_measured(wind=7.0))
    held = 90.0 - REEL_SPEED * PERIOD
    command = mode.update(_measured(wind=1.0, line_length=50.0))  # no point P at 1 m/s
    assert command.line_length == held and command.line_saturated
    assert command.delta == math.radians(33.0) and command.off_table
    assert len(inner.updates) == 2


# --- schedule.py ----------------------------------------------------------------------------------
# The section-6 kite at its setpoint (Q at 95 m, P at δ = 55°, 7 m/s), as test_control_laws.

DELTA_55 = math.radians(55.0)
PAPER_RANGE = (math.radians(38.5), DELTA_55)
START = useful_equilibrium(PARAMS, DELTA_55, 7.0)
SIX = PARAMS.l * math.sin(START.gamma)


def _at_p(wind=7.0, theta=START.theta, delta=DELTA_55):
    return Measurement(t=0.0, wind=wind, gamma=START.gamma, gamma_rate=0.0, theta=theta,
                       theta_rate=0.0, delta=delta, r=1.0, altitude_q=SIX)


def test_the_state_names_are_the_linear_models_states_in_order():
    assert state_names(ActuatorLimits(PAPER_RANGE)) == (
        "gamma", "gamma_rate", "theta", "theta_rate", "delta", "delta_rate",
        "altitude_error_integral")
    assert state_names(ActuatorLimits(PAPER_RANGE, (0.7, 1.3))) == (
        "gamma", "gamma_rate", "theta", "theta_rate", "delta", "delta_rate", "r", "r_rate",
        "altitude_error_integral")


def _column(point, field, h):
    """∂ẋ/∂field of the kite, by central differences of step h (not the module's)."""
    bridle = Bridle(point.delta, point.r)
    value = getattr(bridle, field)
    up, down = (np.array(state_derivative(PARAMS, point.state,
                                          bridle._replace(**{field: value + s}), point.wind))
                for s in (h, -h))
    return (up - down) / (2.0 * h)


@pytest.mark.parametrize("r_range", [None, (0.7, 1.3)])
def test_the_linear_model_is_the_kite_with_its_servos_entry_by_entry(r_range):
    servo = MotorParams(natural_frequency=7.0, damping=0.6)
    reel = ReelParams(natural_frequency=3.0, damping=0.9)
    limits = ActuatorLimits(PAPER_RANGE, r_range, delta_servo=servo, r_servo=reel)
    point = OperatingPoint(7.2, 1.2, 0.45, 0.75, 1.1, False, False)
    a, b = linear_model(PARAMS, point, limits)
    servos = [("delta", servo)] + ([("r", reel)] if r_range else [])
    n = 4 + 2 * len(servos) + 1
    expected_a, expected_b = np.zeros((n, n)), np.zeros((n, len(servos)))
    expected_a[:4, :4] = jacobian(PARAMS, point.state, Bridle(point.delta, point.r), 7.2)
    for k, (name, params) in enumerate(servos):
        w2, two_zw = params.natural_frequency ** 2, 2 * params.damping * params.natural_frequency
        pos, rate, accel = (_column(point, f, 1e-5) for f in
                            (name, f"{name}_rate", f"{name}_accel"))
        i = 4 + 2 * k
        expected_a[:4, i] = pos - w2 * accel  # ü = ω²(u − pos) − 2ζω u̇ in ∂f/∂ü
        expected_a[:4, i + 1] = rate - two_zw * accel
        expected_b[:4, k] = w2 * accel
        expected_a[i, i + 1] = 1.0
        expected_a[i + 1, i], expected_a[i + 1, i + 1] = -w2, -two_zw
        expected_b[i + 1, k] = w2
    expected_a[n - 1, 0] = PARAMS.l * math.cos(1.2)
    assert a.shape == expected_a.shape and b.shape == expected_b.shape
    np.testing.assert_allclose(a, expected_a, rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(b, expected_b, rtol=1e-6, atol=1e-9)
    assert np.all(np.abs(expected_a[[1, 3], 4:n - 1]) > 1e-6)  # each servo state is felt
    assert np.all(a[(expected_a == 0.0)] == 0.0) and np.all(b[(expected_b == 0.0)] == 0.0)


def _rows(calls, lo=6.95, hi=8.05):
    def build(wind, previous):
        calls.append((wind, None if previous is None else previous.tolist()))
        if wind < lo or wind > hi:
            raise ValueError(f"no row at {wind:g}")
        return [wind * wind, 0.0 if previous is None else previous[1] + 1.0]
    return build


def test_wind_table_interpolates_between_rows_and_is_exact_on_them_and_at_its_edges():
    table = WindTable(WIND_GRID, 7.0, _rows([]))
    table.flyable  # noqa: B018  (builds the rows 7.0 .. 8.0)
    cases = [7.0, 7.04, 7.1, 7.37, 7.9, 7.96, 8.0]
    rows, slopes, offs = table.at(np.array(cases))
    for k, wind in enumerate(cases):
        # The grid interval [w0, w1] holding the wind (the last one for 8.0 m/s); the second
        # column counts the rows from 7 m/s.
        j = min(max(i for i, g in enumerate(WIND_GRID) if g <= wind), 49)
        w0, w1 = float(WIND_GRID[j]), float(WIND_GRID[j + 1])
        s = (wind - w0) / (w1 - w0)
        expected = [(1 - s) * w0 * w0 + s * w1 * w1, j - 40 + s]
        slope = [(w1 * w1 - w0 * w0) / (w1 - w0), 1.0 / (w1 - w0)]
        for row, rate, off in (table.at(wind), (rows[k], slopes[k], offs[k])):
            assert not off, wind
            np.testing.assert_allclose(row, expected, rtol=1e-12, atol=1e-12)
            np.testing.assert_allclose(rate, slope, rtol=1e-9)
    for wind, edge in ((6.9999, 7.0), (8.0001, 8.0), (-5.0, 7.0), (99.0, 8.0)):
        for row, rate, off in (table.at(wind), tuple(v[0] for v in table.at(np.array([wind])))):
            assert off and not np.any(rate)
            np.testing.assert_allclose(row, [edge * edge, round((edge - 7.0) * 10)],
                                       rtol=1e-12)


def test_wind_table_builds_only_the_rows_asked_for_each_from_its_neighbour():
    for lookup in (lambda table, w: table.at(w), lambda table, w: table.at(np.array([w]))):
        calls = []
        table = WindTable(WIND_GRID, 7.32, _rows(calls))
        assert calls == [(pytest.approx(7.3), None)] and table.first == table.last == 43
        lookup(table, 7.45)  # needs 7.4 and 7.5: two rows up, none down
        assert [w for w, _ in calls] == pytest.approx([7.3, 7.4, 7.5])
        assert calls[2][1] == [pytest.approx(7.4 ** 2), 1.0]
        lookup(table, 7.21)  # needs 7.2
        assert [w for w, _ in calls] == pytest.approx([7.3, 7.4, 7.5, 7.2])
        assert (table.first, table.last) == (42, 45)
        lookup(table, 3.0)  # down to 7.0, then 6.9 has none: stops there for good
        assert [w for w, _ in calls][4:] == pytest.approx([7.1, 7.0, 6.9])
        lookup(table, 2.0)
        assert len(calls) == 7 and table.first == 40


def test_wind_table_on_a_short_grid_never_builds_past_its_ends():
    calls = []
    table = WindTable([1.0, 2.0, 3.0], 2.6, _rows(calls, 0.0, 99.0))
    assert [w for w, _ in calls] == [3.0]
    assert table.at(99.0)[2] and [w for w, _ in calls] == [3.0]
    assert table.flyable == (1.0, 3.0) and [w for w, _ in calls] == [3.0, 2.0, 1.0]
    assert table.at(0.0)[2] and len(calls) == 3
    ties = []
    WindTable([1.0, 2.0, 3.0], 2.5, _rows(ties, 0.0, 99.0))
    assert ties == [(2.0, None)]  # equally near: the lower wind first
    below = []
    table = WindTable([1.0, 2.0, 3.0], 0.0, _rows(below, 0.0, 99.0))
    assert table.at(np.array([0.5]))[2].tolist() == [True] and len(below) == 1


def test_wind_table_says_which_winds_have_no_row_and_refuses_non_finite_winds():
    with pytest.raises(ValueError) as error:
        WindTable([1.0, 2.0, 3.0], 1.0, _rows([], 5.0, 6.0))
    assert str(error.value) == "no operating point at any W0 from 1 to 3 m/s: no row at 1"
    table = WindTable([1, 2], 1.0, _rows([], 0.0, 6.0))
    assert table.winds.dtype == float
    for bad in (math.nan, math.inf, -math.inf):
        with pytest.raises(ValueError) as error:
            table.at(bad)
        assert str(error.value) == f"the wind must be finite, got {bad}"
    with pytest.raises(ValueError) as error:
        table.at(np.array([1.0, math.nan]))
    assert str(error.value) == "the wind must be finite, got [ 1. nan]"


def test_a_table_of_one_row_is_flat_everywhere():
    table = WindTable([1.0, 2.0, 3.0], 2.0, _rows([], 1.5, 2.5))
    for wind in (1.0, 2.0, 2.7):
        row, slope, off = table.at(wind)
        assert row.tolist() == [4.0, 0.0] and slope.tolist() == [0.0, 0.0]
        assert off == (wind != 2.0)
    rows, slopes, offs = table.at(np.array([1.0, 2.0, 2.7]))
    assert rows.tolist() == [[4.0, 0.0]] * 3 and not slopes.any() and slopes.shape == (3, 2)
    assert offs.tolist() == [True, False, True]


def _head(delta, r, gamma, theta, flags, top, *extra):
    return np.array([delta, r, gamma, theta, *flags, top, *extra])


def test_scheduled_reads_the_rows_columns_and_flags_for_one_kite_and_for_n():
    row = _head(0.7, 1.1, 1.2, 0.4, (1.0, 0.0, 0.0), 0.5, 11.0, 12.0)
    slope = np.arange(10.0)
    one = Scheduled.of(row, slope, False)
    assert one.point.tolist() == [0.7, 1.1, 1.2, 0.4] and one.rate.tolist() == [0, 1, 2, 3]
    assert (one.delta_saturated, one.r_saturated, one.off_table) == (True, False, False)
    assert one.top == 0.5 and isinstance(one.top, float) and one.extra.tolist() == [11, 12]
    assert Scheduled.of(row, slope, True).off_table is True
    lowered = Scheduled.of(_head(0.7, 1.1, 1.2, 0.4, (0.0, 1.0, 1.0), 0.5), slope[:8], False)
    assert (lowered.delta_saturated, lowered.r_saturated, lowered.off_table) == (
        False, True, True)
    rows = np.stack([row, _head(0.6, 1.0, 1.1, 0.3, (0.0, 1.0, 1.0), 0.45, 21.0, 22.0),
                     _head(0.6, 1.0, 1.1, 0.3, (0.0, 0.0, 0.0), 0.45, 31.0, 32.0)])
    many = Scheduled.of(rows, np.stack([slope] * 3), np.array([False, False, True]))
    assert many.point.shape == (4, 3) and many.point[:, 1].tolist() == [0.6, 1.0, 1.1, 0.3]
    assert many.rate[:, 2].tolist() == [0, 1, 2, 3]
    assert many.delta_saturated.tolist() == [True, False, False]
    assert many.r_saturated.tolist() == [False, True, False]
    assert many.off_table.tolist() == [False, True, True]
    assert many.top.tolist() == [0.5, 0.45, 0.45]
    assert many.extra.tolist() == [[11, 21, 31], [12, 22, 32]]


def test_a_gain_schedule_is_stale_until_reset_for_its_setpoint():
    limits = ActuatorLimits(PAPER_RANGE)
    schedule = GainSchedule(PARAMS, limits, lambda point: [point.wind])
    assert (schedule.params, schedule.limits) == (PARAMS, limits)
    assert schedule.table is None and math.isnan(schedule.setpoint) and schedule.stale(SIX)
    with pytest.raises(RuntimeError) as error:
        schedule.at(_at_p())
    assert str(error.value) == "GainSchedule.at before reset"
    schedule.reset(_at_p(), SIX)
    assert schedule.setpoint == SIX and isinstance(schedule.table, WindTable)
    assert not schedule.stale(SIX) and schedule.stale(SIX - 1.0)
    with pytest.raises(ValueError, match="setpoint must be within"):
        schedule.build(_at_p(), PARAMS.l)


def test_a_gain_schedules_rows_are_the_trims_with_the_laws_columns():
    limits = ActuatorLimits(PAPER_RANGE, (0.7, 1.3))
    schedule = GainSchedule(PARAMS, limits, lambda point: [2.0 * point.delta, point.wind])
    schedule.reset(_at_p(), SIX)
    for wind in (7.0, 7.3, 6.8):  # 6.8 m/s: the reference lowered below the setpoint
        row = schedule.table.at(wind)[0]
        aim, lowered = reachable_setpoint(PARAMS, SIX, wind)
        point = trim(PARAMS, aim, wind, limits)
        np.testing.assert_allclose(row, [point.delta, point.r, point.gamma, point.theta,
                                         point.delta_saturated, point.r_saturated, lowered,
                                         envelope_top(PARAMS, wind), 2.0 * point.delta, wind],
                                   rtol=1e-9, atol=1e-12)
        assert lowered == (wind == 6.8)
        at = schedule.at(_at_p(wind))
        assert at.extra.tolist() == pytest.approx([2.0 * point.delta, wind], rel=1e-9)


def test_a_gain_schedule_from_a_kite_in_the_hopf_band_follows_the_high_pitches():
    limits = ActuatorLimits((math.radians(20.0), math.radians(80.0)))
    low, high = pitch_roots(PARAMS, START.gamma, 7.0)
    assert low == pytest.approx(START.theta, abs=1e-9)
    delta_high = trim(PARAMS, SIX, 7.0, limits, near=(high, DELTA_55)).delta
    schedule = GainSchedule(PARAMS, limits, lambda point: [])
    schedule.reset(_at_p(theta=high, delta=delta_high), SIX)
    for wind in (7.0, 7.3, 7.6):
        row = schedule.table.at(wind)[0]
        assert row[3] > envelope_top(PARAMS, wind) + ENVELOPE_MARGIN  # the high branch
        assert float(line_angle(PARAMS, row[3], wind)) == pytest.approx(START.gamma, abs=1e-9)
        assert float(pitch_balance(PARAMS, row[3], row[0], wind, 1.0)) == pytest.approx(
            0.0, abs=1e-9)


def test_the_pitches_of_a_line_angle_are_both_roots_of_eq_24_below_stall():
    roots = pitch_roots(PARAMS, START.gamma, 7.0)
    assert len(roots) == 2 and roots[0] < envelope_top(PARAMS, 7.0) < roots[1]
    assert roots[1] < PARAMS.alpha_stall
    for theta in roots:
        assert float(line_angle(PARAMS, theta, 7.0)) == pytest.approx(START.gamma, abs=1e-10)
    with pytest.raises(ValueError) as error:
        trim(PARAMS, SIX, 6.0, ActuatorLimits(PAPER_RANGE))
    assert str(error.value) == (f"no unstalled pitch gives a line angle of "
                                f"{math.degrees(START.gamma):.6g}° at wind = 6 m/s")


def test_the_bridle_angle_and_length_solve_eq_23():
    theta = START.theta
    delta = _bridle_angle(PARAMS, theta, 7.0, 1.0, None)
    assert delta == pytest.approx(DELTA_55, abs=1e-9)
    assert float(pitch_balance(PARAMS, theta, delta, 7.0, 1.0)) == pytest.approx(0.0, abs=1e-12)
    for d in (math.radians(50.0), math.radians(60.0)):
        r = _bridle_length(PARAMS, theta, d, 7.0)
        assert 0.0 < r < PARAMS.l
        assert float(pitch_balance(PARAMS, theta, d, 7.0, r)) == pytest.approx(0.0, abs=1e-12)
    assert _bridle_length(PARAMS, theta, DELTA_55, 7.0) == pytest.approx(1.0, abs=1e-9)
    assert math.isnan(_bridle_length(PARAMS, -0.2, DELTA_55, 7.0))  # no lift: no r
    with pytest.raises(ValueError) as error:
        _bridle_angle(PARAMS, 0.05, 7.0, 1.0, None)  # too low a pitch for any δ
    assert str(error.value) == ("no bridle angle holds pitch 2.86479° at wind = 7 m/s, "
                                "r = 1 m")


def test_the_nearest_root_or_the_lowest():
    assert _nearest([0.1, 0.5, 0.9], None, "none") == 0.1
    assert _nearest([0.1, 0.5, 0.9], 0.6, "none") == 0.5
    assert _nearest([0.1, 0.5, 0.9], 0.8, "none") == 0.9
    with pytest.raises(ValueError) as error:
        _nearest([], 0.5, "no root here")
    assert str(error.value) == "no root here"


def test_the_top_protection_of_n_kites_is_each_kites_and_solves_its_crossing():
    limits = ActuatorLimits((math.radians(20.0), math.radians(80.0)), (0.7, 1.3))
    schedule = GainSchedule(PARAMS, limits, lambda point: [])
    schedule.reset(_at_p(), SIX)
    winds = np.array([6.8, 6.8, 7.0, 6.9])
    at = Scheduled.of(*schedule.table.at(winds))
    wanted_delta = np.array([math.radians(80.0), float(at.point[0, 1]), math.radians(75.0),
                             math.radians(78.0)])
    wanted_r = np.array([1.3, float(at.point[1, 1]), 1.0, 1.2])
    delta, r, capped = schedule.protect(winds, at, wanted_delta, wanted_r)
    seen = []

    def crossings(top, d0, dd, w, r0, dr):
        seen.append([v.tolist() for v in (top, d0, dd, w, r0, dr)])
        return np.array([brentq(lambda s, k=k: float(pitch_balance(
            PARAMS, top[k], d0[k] + s * dd[k], w[k], r0[k] + s * dr[k])), 0.0, 1.0, xtol=1e-12)
            for k in range(top.size)])

    by_solver = schedule.protect(winds, at, wanted_delta, wanted_r, crossings)
    k = np.flatnonzero(capped)
    assert seen and seen[0][3] == winds[k].tolist()
    assert seen[0][1] == at.point[0, k].tolist() and seen[0][4] == at.point[1, k].tolist()
    np.testing.assert_allclose(seen[0][2], wanted_delta[k] - at.point[0, k])
    np.testing.assert_allclose(seen[0][5], wanted_r[k] - at.point[1, k])
    assert seen[0][0] == at.top[k].tolist()
    np.testing.assert_allclose(by_solver[0], delta, atol=1e-8)
    np.testing.assert_allclose(by_solver[1], r, atol=1e-8)
    assert by_solver[2].tolist() == capped.tolist()
    assert capped.tolist()[:2] == [True, False]
    for j in range(4):
        one = Scheduled.of(*schedule.table.at(float(winds[j])))
        d1, r1, c1 = schedule.protect(float(winds[j]), one, float(wanted_delta[j]),
                                      float(wanted_r[j]))
        assert c1 == capped[j] and d1 == pytest.approx(delta[j], abs=1e-12)
        assert r1 == pytest.approx(r[j], abs=1e-12)
        if c1:  # on the line from the trim's bridle, trimming the top
            s = (d1 - one.point[0]) / (wanted_delta[j] - one.point[0])
            assert 0.0 < s < 1.0
            assert r1 == pytest.approx(one.point[1] + s * (wanted_r[j] - one.point[1]),
                                       abs=1e-12)
            assert abs(float(pitch_balance(PARAMS, one.top, d1, winds[j], r1))) < 1e-9
        else:
            assert (d1, r1) == (wanted_delta[j], wanted_r[j])


def test_the_bridle_length_is_a_length_between_0_and_l_or_nan():
    theta = 0.3
    # A load factor below 1 (β C_N = 0.31 at 2 m/s): eq. 23 still has its r.
    r = _bridle_length(PARAMS, theta, math.radians(120.0), 2.0)
    assert 0.0 < r < PARAMS.l
    assert float(pitch_balance(PARAMS, theta, math.radians(120.0), 2.0, r)) == pytest.approx(
        0.0, abs=1e-12)
    assert math.isnan(_bridle_length(PARAMS, 0.0, 1.0, 7.0))  # C_N = 0: no force, no r
    assert math.isnan(_bridle_length(PARAMS, theta, math.radians(100.0), 7.0))  # r < 0
    # The ends of (0, l) are out: r exactly l (the same kite on a line of that length), and
    # r exactly 0 (the centre of mass on the centre of pressure: no arm).
    r = _bridle_length(PARAMS, theta, math.radians(30.0), 4.0)
    assert _bridle_length(replace(PARAMS, l=math.nextafter(r, 2.0)), theta,
                          math.radians(30.0), 4.0) == r
    assert math.isnan(_bridle_length(replace(PARAMS, l=r), theta, math.radians(30.0), 4.0))
    no_arm = replace(PARAMS, x_com=PARAMS.c * float(PARAMS.aero.coefficients(theta)[1]))
    assert math.isnan(_bridle_length(no_arm, theta, 1.0, 7.0))


def test_a_flag_is_raised_past_half_way_between_a_flagged_and_a_clear_row():
    # Interpolated at the middle wind between a saturated row and a clear one, a flag is 0.5:
    # not yet raised.
    half = Scheduled.of(_head(0.7, 1.1, 1.2, 0.4, (0.5, 0.5, 0.5), 0.5), np.zeros(8), False)
    assert (half.delta_saturated, half.r_saturated, half.off_table) == (False, False, False)
    many = Scheduled.of(_head(0.7, 1.1, 1.2, 0.4, (0.5, 0.5, 0.5), 0.5)[None, :],
                        np.zeros((1, 8)), np.array([False]))
    assert not (many.delta_saturated[0] or many.r_saturated[0] or many.off_table[0])


# pitch_balance is exactly 0.0 (both namespaces) at δ = 55°, r = 1 m, 7 m/s and this pitch.
EXACT_TOP = 0.13921829541082031


def _scheduled(top, theta_ref):
    return Scheduled(np.array([DELTA_55, 1.0, START.gamma, theta_ref]), np.zeros(4), False,
                     False, False, top, np.zeros(0))


def _protect_both(schedule, at, delta, r):
    """The one-kite and the N-kite paths, the second's answer for its one kite."""
    many = Scheduled(at.point[:, None], at.rate[:, None], np.array([False]), np.array([False]),
                     np.array([False]), np.array([at.top]), np.zeros((0, 1)))
    d, rr, capped = schedule.protect(np.array([7.0]), many, np.array([delta]), np.array([r]))
    return schedule.protect(7.0, at, delta, r), (float(d[0]), float(rr[0]), bool(capped[0]))


def test_a_trim_on_the_top_or_a_reference_pitch_on_it_is_left_alone():
    assert pitch_balance(PARAMS, EXACT_TOP, DELTA_55, 7.0, 1.0, SCALAR) == 0.0
    assert float(pitch_balance(PARAMS, EXACT_TOP, DELTA_55, 7.0, 1.0)) == 0.0
    schedule = GainSchedule(PARAMS, ActuatorLimits((math.radians(20.0), math.radians(80.0))),
                            lambda point: [])
    # The trim's bridle trims the top itself: nothing to pull back, whichever way δ goes.
    for delta in (math.radians(45.0), math.radians(65.0)):
        for answer in _protect_both(schedule, _scheduled(EXACT_TOP, EXACT_TOP - 0.05), delta,
                                    1.0):
            assert answer == (delta, 1.0, False)
    # A reference pitch exactly on the top is on neither side: left alone; just below, the
    # same command (it trims past the top at 0.2 rad) is pulled back.
    wanted = math.radians(80.0)
    for answer in _protect_both(schedule, _scheduled(0.2, 0.2), wanted, 1.0):
        assert answer == (wanted, 1.0, False)
    for answer in _protect_both(schedule, _scheduled(0.2, math.nextafter(0.2, 0.0)), wanted,
                                1.0):
        assert answer[2] and DELTA_55 < answer[0] < wanted


def test_the_pitches_are_searched_up_to_the_stall_or_90_degrees_and_finely():
    # No root at or past the stall: the line angle of a pitch 5e-10 rad past it has only the
    # low, unstalled one.
    stall = PARAMS.alpha_stall
    beyond = float(line_angle(PARAMS, stall + 5e-10, 7.0))
    assert all(theta < stall for theta in pitch_roots(PARAMS, beyond, 7.0))
    # Without a stall (the linear model) up to 90°: the high root of 1.4 rad (80°) is found.
    linear = replace(PARAMS, aero=LinearAero())
    roots = pitch_roots(linear, float(line_angle(linear, 1.4, 7.0)), 7.0)
    assert len(roots) == 2 and roots[1] == pytest.approx(1.4, abs=1e-9)
    # Two roots 0.3° apart, across the top of the envelope: both found.
    top = envelope_top(PARAMS, 7.0)
    near_top = float(line_angle(PARAMS, top - 0.0025, 7.0))
    roots = pitch_roots(PARAMS, near_top, 7.0)
    assert len(roots) == 2 and roots[0] == pytest.approx(top - 0.0025, abs=1e-9)
    assert roots[1] == pytest.approx(top + 0.0025, abs=2e-4)


def test_the_bridle_angle_is_the_one_for_the_bridle_length_given():
    theta = START.theta
    at_1, at_12 = (_bridle_angle(PARAMS, theta, 7.0, r, None) for r in (1.0, 1.2))
    assert at_12 > at_1 + math.radians(1.0)  # longer bridle: more δ for the same pitch
    assert float(pitch_balance(PARAMS, theta, at_12, 7.0, 1.2)) == pytest.approx(0.0,
                                                                                abs=1e-12)


def test_a_lowered_reference_in_the_hopf_band_stays_on_the_high_side_of_the_top():
    # Below 7 m/s the setpoint is out of reach and the reference is lowered to the margin
    # beside the top: on the high side for a kite followed along the high branch.
    limits = ActuatorLimits((math.radians(20.0), math.radians(80.0)))
    high = pitch_roots(PARAMS, START.gamma, 7.0)[1]
    delta_high = trim(PARAMS, SIX, 7.0, limits, near=(high, DELTA_55)).delta
    schedule = GainSchedule(PARAMS, limits, lambda point: [])
    schedule.reset(_at_p(theta=high, delta=delta_high), SIX)
    for wind in (6.9, 6.8, 6.6):
        row = schedule.table.at(wind)[0]
        top = envelope_top(PARAMS, wind)
        assert row[6] == 1.0 and row[3] > top  # lowered, high side
        assert row[2] == pytest.approx(float(line_angle(PARAMS, top + ENVELOPE_MARGIN, wind)),
                                       abs=1e-9)


def test_a_gain_schedules_rows_are_floats_whatever_numbers_the_law_gives():
    schedule = GainSchedule(PARAMS, ActuatorLimits(PAPER_RANGE),
                            lambda point: [Fraction(1, 3), Decimal("0.25")])
    schedule.reset(_at_p(), SIX)
    row = schedule.table.at(7.0)[0]
    assert row.dtype == np.float64 and row[8:].tolist() == [1 / 3, 0.25]


def test_wind_table_on_a_grid_wind_gives_its_row_and_the_slope_above_it():
    for lookup in (lambda table, w: table.at(w), lambda table, w: table.at(np.array([w]))):
        calls = []
        table = WindTable(WIND_GRID, 7.3, _rows(calls))
        row, slope, off = lookup(table, float(WIND_GRID[44]))  # 7.4 m/s, on the grid
        assert [w for w, _ in calls] == pytest.approx([7.3, 7.4, 7.5])
        w0, w1 = float(WIND_GRID[44]), float(WIND_GRID[45])
        np.testing.assert_allclose(np.ravel(row), [w0 * w0, 1.0], rtol=1e-12)
        np.testing.assert_allclose(np.ravel(slope), [(w1 * w1 - w0 * w0) / (w1 - w0),
                                                     1.0 / (w1 - w0)], rtol=1e-9)
        assert not np.any(off)


def test_wind_table_takes_winds_of_any_numeric_type():
    table = WindTable(WIND_GRID, 7.0, _rows([]))
    rows, _, off = table.at([Fraction(7, 1), Decimal("7.5")])
    assert rows[:, 0].tolist() == pytest.approx([49.0, 56.25]) and not off.any()


@pytest.mark.parametrize(("start", "wind", "expected", "edge", "index"), [
    (1.0, 2.5, 0.5 * (4.0 + 9.0), "last", 2), (3.0, 1.5, 0.5 * (1.0 + 4.0), "first", 0)],
    ids=["last", "first"])
def test_wind_table_reaches_the_grid_wind_at_its_edge_from_one_wind_and_from_n(
        start, wind, expected, edge, index):
    for lookup in (lambda table, w: table.at(w), lambda table, w: table.at(np.array([w]))):
        table = WindTable([1.0, 2.0, 3.0], start, _rows([], 0.0, 99.0))
        row, _, off = lookup(table, wind)
        assert not np.any(off) and np.ravel(row)[0] == pytest.approx(expected)
        assert getattr(table, edge) == index


def test_wind_table_starts_at_the_lower_of_two_equally_near_winds_on_a_long_grid():
    calls = []
    WindTable(np.arange(20.0), 5.5, _rows(calls, 0.0, 99.0))
    assert calls == [(5.0, None)]


def test_wind_table_started_next_to_its_first_or_last_wind_still_builds_it():
    for lookup in (lambda table, w: table.at(w), lambda table, w: table.at(np.array([w]))):
        for wind, expected in ((2.5, 0.5 * (4.0 + 9.0)), (1.5, 0.5 * (1.0 + 4.0))):
            table = WindTable([1.0, 2.0, 3.0], 2.0, _rows([], 0.0, 99.0))
            row, _, off = lookup(table, wind)
            assert not np.any(off) and np.ravel(row)[0] == pytest.approx(expected)


# --- fly.py -----------------------------------------------------------------------------------
# The closed loop's bookkeeping against what it was given: a scripted law whose answers and
# errors are chosen, the zero-order hold of its commands, the wind of each step, the events,
# the arrays of a Flight; fly_on's arguments and the law it builds (an import path to a law
# defined here records how it was built).

from kite_ros.actuator import MotorParams as _MotorParams  # noqa: E402
from kite_ros.control.fly import (  # noqa: E402
    PHYSICS_DT,
    DelayedSensors,
    FlightEvent,
    _with_slack_events,
    closed_loop,
    fly,
    fly_on,
    true_measurement,
)
from kite_ros.model import line_tension, simulate  # noqa: E402
from kite_ros.simulation import KiteSimulation  # noqa: E402
from kite_ros.wind import Anemometer  # noqa: E402

DELTA_55 = math.radians(55)


class Scripted:
    """A law that answers its script in turn (the last answer from then on); an exception in
    the script is raised instead. Records what it is given."""

    built: list = []  # noqa: RUF012  (fly_on's import-path law: how each one was built)

    def __init__(self, params=None, limits=None, setpoint=50.0, period=None, script=None):
        Scripted.built.append((params, limits, setpoint, period))
        self.setpoint = setpoint
        self.script = list(script or [Command(DELTA_55, 1.0)])
        self.seen: list[Measurement] = []
        self.reset_with = None

    def reset(self, measurement):
        self.reset_with = measurement

    def update(self, measurement):
        self.seen.append(measurement)
        answer = self.script[min(len(self.seen), len(self.script)) - 1]
        if isinstance(answer, Exception):
            raise answer
        return answer


def _sim(winch=None, state=None, reel=None):
    return KiteSimulation(KiteParams(), _MotorParams(), PHYSICS_DT, DELTA_55, 6.0, state, reel,
                          winch)


def test_true_measurement_reads_the_simulation_as_it_is():
    for winch in (None, WinchParams()):
        sim = _sim(winch)
        if winch is not None:
            sim.winch.set_command(101.0)
        sim.motor.set_command(math.radians(58))
        sim.advance(5, 6.5)
        m = true_measurement(sim, 7.25)
        bridle = sim.bridle
        assert (m.t, m.wind) == (sim.t, 7.25)
        assert (m.gamma, m.gamma_rate, m.theta, m.theta_rate) == sim.state
        assert (m.delta, m.r, m.delta_rate, m.r_rate) == (bridle.delta, bridle.r,
                                                          bridle.delta_rate, bridle.r_rate)
        assert m.delta_rate > 0.0
        if winch is None:
            assert (m.line_length, m.line_rate) == (None, 0.0)
            assert m.altitude_q == 100.0 * math.sin(sim.state[0])
        else:
            assert (m.line_length, m.line_rate) == (bridle.l, bridle.l_rate)
            assert m.line_rate > 0.0 and m.line_length > 100.0
            assert m.altitude_q == bridle.l * math.sin(sim.state[0])


def test_delayed_sensors_read_what_was_seen_delay_seconds_before():
    for delay, words in ((-0.01, "-0.01"), (math.nan, "nan"), (math.inf, "inf")):
        with pytest.raises(ValueError,
                           match=rf"^delay must be finite and non-negative, got {words}$"):
            DelayedSensors(delay)
    sim = _sim()
    sensors = DelayedSensors(0.03, Anemometer())
    readings, truths = [], []
    for k in range(8):
        truths.append(true_measurement(sim, 6.0 + k))
        readings.append(sensors(sim, 6.0 + k))
        sim.motor.set_command(DELTA_55 + 0.01 * k)
        sim.advance(1, 6.0)
    for k, reading in enumerate(readings):
        assert reading.t == truths[k].t  # stamped when read
        seen = truths[max(0, k - 3)]  # three steps of 0.01 s before, the oldest one until then
        assert replace(reading, t=seen.t) == seen
    assert DelayedSensors(0.0)(sim, 6.0) == true_measurement(sim, 6.0)
    noisy = DelayedSensors(0.0, Anemometer(noise_std=0.5, seed=3))
    expected = Anemometer(noise_std=0.5, seed=3).measure(6.0)
    assert noisy(sim, 6.0).wind == expected


def test_closed_loop_refuses_a_bad_duration_or_period():
    for t_final in (0.0, -1.0, math.nan, math.inf):
        with pytest.raises(ValueError, match=r"^t_final must be positive and finite, got "):
            closed_loop(_sim(), Scripted(), lambda t: 6.0, t_final, 0.05)
    for period in (0.015, 0.004, 0.0500001):
        with pytest.raises(ValueError, match=rf"^the control period \({period:g} s\) must be a "
                                             r"whole number of physics steps \(0\.01 s\)$"):
            closed_loop(_sim(), Scripted(), lambda t: 6.0, 0.1, period)
    assert len(closed_loop(_sim(), Scripted(), lambda t: 6.0, 0.1, 0.01).t) == 11


def test_closed_loop_holds_each_answer_for_a_period_and_records_the_flight():
    sim = _sim()
    x0 = sim.state
    answers = [Command(DELTA_55, 1.0), Command(DELTA_55, 1.0, delta_saturated=True),
               ValueError("no answer"), ValueError("still none"), Command(DELTA_55, 1.0)]
    law = Scripted(script=answers)
    flight = closed_loop(sim, law, lambda t: 6.0, 0.2, 0.04)
    np.testing.assert_array_equal(flight.t, np.arange(21) * 0.01)
    assert law.reset_with == true_measurement(_sim(), 6.0)
    assert [m.t for m in law.seen] == pytest.approx([0.0, 0.04, 0.08, 0.12, 0.16, 0.2])
    assert law.seen[1] == true_measurement(_sim_after(4), 6.0)
    # the answer of each period held over its four steps; an error keeps the last command
    assert flight.saturated.tolist() == [False] * 4 + [True] * 12 + [False] * 5
    assert flight.events == [FlightEvent(pytest.approx(0.08), "law_error", "no answer"),
                             FlightEvent(pytest.approx(0.16), "law_recovered", "")]
    assert flight.delta_command.tolist() == [DELTA_55] * 21
    assert flight.r_command.tolist() == [1.0] * 21 and flight.l_command.tolist() == [100.0] * 21
    # δ held where the motor rests: the kite flies as simulate flies it, step for step
    reference = simulate(KiteParams(), 0.2, DELTA_55, 6.0, x0=x0, dt=0.01)
    np.testing.assert_allclose(flight.x, reference.x, rtol=0, atol=1e-12)
    assert flight.delta.tolist() == [DELTA_55] * 21 and flight.r.tolist() == [1.0] * 21
    assert flight.l.tolist() == [100.0] * 21
    np.testing.assert_allclose(flight.altitude_q, 100.0 * np.sin(flight.x[:, 0]), rtol=1e-15)
    np.testing.assert_allclose(flight.tension, line_tension(
        KiteParams(), flight.x.T, Bridle(flight.delta, flight.r), flight.wind), rtol=1e-13)
    assert flight.setpoint.tolist() == [50.0] * 21
    assert flight.winch_power.tolist() == [0.0] * 21
    np.testing.assert_allclose(flight.error, flight.altitude_q - 50.0, rtol=0, atol=0)


def _sim_after(steps):
    sim = _sim()
    sim.advance(steps, 6.0)
    return sim


def test_closed_loop_winds_setpoints_and_a_first_answer_that_fails():
    """W(0) before the first step, then each step's mid-step wind; the law's setpoint as it
    changes; the motors' first positions while the law has not answered."""
    sim = _sim()

    def wind(t):
        return 6.0 + t

    class Moving(Scripted):
        def update(self, measurement):
            self.setpoint = 50.0 + measurement.t
            return super().update(measurement)

    law = Moving(script=[ValueError("not yet"), Command(math.radians(60), 1.0)])
    flight = closed_loop(sim, law, wind, 0.1, 0.05)
    assert flight.wind.tolist() == pytest.approx([6.0] + [6.005 + 0.01 * k for k in range(10)],
                                                 rel=1e-15)
    assert [m.wind for m in law.seen] == pytest.approx([6.0, 6.05, 6.1], rel=1e-15)
    assert law.reset_with.wind == 6.0
    assert flight.delta_command.tolist() == [DELTA_55] * 5 + [math.radians(60)] * 6
    assert flight.setpoint.tolist() == pytest.approx([50.0] * 5 + [50.05] * 5 + [50.1])
    assert flight.events[0] == FlightEvent(0.0, "law_error", "not yet")
    assert flight.events[1].kind == "law_recovered" and flight.events[1].t == pytest.approx(0.05)
    assert flight.delta[-1] > DELTA_55  # the motor follows the command


def test_closed_loop_stops_where_the_kite_freezes():
    sim = _sim(state=(math.radians(89.5), 0.1, 0.2, 0.0))
    flight = closed_loop(sim, Scripted(), lambda t: 6.0, 1.0, 0.05)
    assert flight.events[-1].kind == "frozen" and flight.events[-1].message == "zenith"
    n = len(flight.t)
    assert 1 < n < 101 and flight.events[-1].t == pytest.approx(n * 0.01)
    assert len(flight.x) == len(flight.tension) == len(flight.wind) == n
    assert np.all(flight.x[:, 0] < math.pi / 2)


def test_slack_events_go_after_the_loop_events_of_their_instant():
    t = np.arange(6) * 0.1
    tension = np.array([1.0, -0.5, -0.2, 2.0, 3.0, -1.0])
    l_rate = np.array([0.0, 0.25, 0.5, 0.75, 1.0, 1.25])
    loop = [FlightEvent(0.1, "law_error", "a"), FlightEvent(0.25, "law_recovered", ""),
            FlightEvent(0.3, "law_error", "b"), FlightEvent(0.55, "frozen", "ground")]
    merged = _with_slack_events(loop, t, tension, l_rate, True)
    assert [(e.t, e.kind) for e in merged] == [
        (0.1, "law_error"), (0.1, "line_slack"), (0.25, "law_recovered"), (0.3, "law_error"),
        (pytest.approx(0.3), "line_taut"), (0.5, "line_slack"), (0.55, "frozen")]
    assert merged[1].message == "T = -0.5 N at l̇ = 0.25 m/s"
    assert merged[4].message == "T = 2 N at l̇ = 0.75 m/s"
    assert merged[5].message == "T = -1 N at l̇ = 1.25 m/s"
    fixed = _with_slack_events([], t, tension, l_rate, False)
    assert fixed[0].message == "T = -0.5 N at l̇ = 0 m/s"
    assert _with_slack_events(loop, t, np.abs(tension), l_rate, True) == loop
    starts_slack = _with_slack_events([], t[:2], np.array([-1.0, -2.0]), l_rate[:2], True)
    assert [(e.t, e.kind) for e in starts_slack] == [(0.0, "line_slack")]
    # the loop's events after the last change keep their order
    tail = _with_slack_events([FlightEvent(0.0, "law_error", "a"),
                               FlightEvent(0.45, "law_recovered", ""),
                               FlightEvent(0.5, "frozen", "ground")],
                              t, np.array([1.0, 1.0, -1.0, -1.0, -1.0, -1.0]), l_rate, True)
    assert [e.kind for e in tail] == ["law_error", "line_slack", "law_recovered", "frozen"]


def test_a_winch_follows_the_line_schedule_and_its_power_is_tension_times_reel_speed():
    sim = _sim(WinchParams())
    flight = closed_loop(sim, Scripted(), lambda t: 6.0, 0.5, 0.05,
                         line=lambda t: 100.0 + 2.0 * t)
    np.testing.assert_allclose(flight.l_command, 100.0 + 2.0 * flight.t, rtol=1e-15)
    assert flight.l[0] == 100.0 and flight.l[-1] > 100.05
    np.testing.assert_allclose(flight.altitude_q, flight.l * np.sin(flight.x[:, 0]), rtol=1e-15)
    speed = flight.winch_power / flight.tension  # l̇, against the line's own differences
    np.testing.assert_allclose(np.diff(flight.l) / 0.01, 0.5 * (speed[1:] + speed[:-1]),
                               rtol=0, atol=2e-3)
    assert np.max(speed) > 0.3
    # a law that commands the line takes over from the schedule
    law = Scripted(script=[Command(DELTA_55, 1.0, line_length=99.0)])
    taken = closed_loop(_sim(WinchParams()), law, lambda t: 6.0, 0.2, 0.05,
                        line=lambda t: 120.0)
    assert taken.l_command.tolist() == [99.0] * 21 and taken.l[-1] < 100.0
    # without a winch the law's line is not followed
    ignored = closed_loop(_sim(), Scripted(script=[Command(DELTA_55, 1.0, line_length=99.0)]),
                          lambda t: 6.0, 0.1, 0.05)
    assert ignored.l_command.tolist() == [100.0] * 11 and ignored.l.tolist() == [100.0] * 11


def test_fly_on_refuses_bad_arguments_with_their_messages():
    params = KiteParams()
    for rate in (0.0, -20.0, math.nan, math.inf):
        with pytest.raises(ValueError, match=r"^rate_hz must be positive and finite, got "):
            fly(params, Scripted(), 6.0, 0.1, rate_hz=rate)
    for l, words in ((1.0, "1.0"), (lambda t: 0.5, "0.5"), (math.nan, "nan")):
        with pytest.raises(ValueError, match=rf"^l must be a finite line length above r = 1 m, "
                                             rf"got {words}$"):
            fly(params, Scripted(), 6.0, 0.1, l=l)
    with pytest.raises(ValueError,
                       match=r"^law must be a name, an import path or a ControlLaw, got 3$"):
        fly(params, 3, 6.0, 0.1)
    with pytest.raises(ValueError, match=r"^setpoint must be within \(0, l = 100\) m, got 100"):
        fly(params, Scripted(), 6.0, 0.1, setpoint=100.0)
    # with a winch range the setpoint may be up to its longest line
    assert fly(params, Scripted(), 6.0, 0.1, setpoint=100.0, l_range=(50.0, 120.0)).setpoint[0] \
        == 100.0


def test_fly_on_builds_the_law_on_params_and_flies_the_plant():
    params, plant = KiteParams(), KiteParams(m=0.33)
    Scripted.built.clear()
    flight = fly_on(plant, params, "test_mutants_control:Scripted", lambda t: 6.0 + t, 0.1,
                    delta_range=(math.radians(30), math.radians(70)), r_range=(0.9, 1.1),
                    rate_hz=10.0, l=80.0, l_range=(70.0, 90.0))
    ((built_params, limits, setpoint, period),) = Scripted.built
    trim = useful_equilibrium(replace(plant, l=80.0), DELTA_55, 6.0)
    assert built_params == replace(params, l=80.0)
    assert setpoint == 80.0 * math.sin(trim.gamma) and period == 0.1
    assert limits.delta_range == (math.radians(30), math.radians(70))
    assert limits.r_range == (0.9, 1.1) and limits.l_range == (70.0, 90.0)
    assert (limits.delta_servo.delta_min, limits.delta_servo.delta_max) == limits.delta_range
    assert (limits.r_servo.r_min, limits.r_servo.r_max) == (0.9, 1.1)
    assert (limits.l_servo.l_min, limits.l_servo.l_max) == (70.0, 90.0)
    np.testing.assert_array_equal(flight.x[0], trim.state)  # the plant's equilibrium at 80 m
    assert flight.l.tolist() == [80.0] * 11 and flight.wind[0] == 6.0
    # no ranges: the reel and the winch are the defaults, r and l not controls
    Scripted.built.clear()
    fly(params, "test_mutants_control:Scripted", 6.0, 0.1)
    ((_, limits, setpoint, period),) = Scripted.built
    assert limits.r_range is None and limits.l_range is None and period == 0.05
    assert limits.r_servo == ReelParams() and limits.l_servo == WinchParams()
    assert setpoint == 100.0 * math.sin(useful_equilibrium(params, DELTA_55, 6.0).gamma)


def test_fly_sets_a_given_laws_setpoint_and_clamps_at_the_motors_ranges():
    params = KiteParams()
    law = Scripted(setpoint=10.0, script=[Command(math.radians(85), 1.3)])
    flight = fly(params, law, 6.0, 0.5, setpoint=40.0, delta0=math.radians(50),
                 delta_range=(math.radians(20), math.radians(52)), r_range=(0.9, 1.05),
                 x0=np.array([0.9, 0.0, 0.2, 0.0]))
    assert law.setpoint == 40.0 and flight.setpoint.tolist() == [40.0] * 51
    assert flight.x[0].tolist() == [0.9, 0.0, 0.2, 0.0]
    assert flight.delta[0] == math.radians(50)
    assert flight.delta[-1] == pytest.approx(math.radians(52), abs=1e-9)  # the motor's stop
    assert flight.r[-1] == pytest.approx(1.05, abs=1e-9)  # the reel's stop
    assert law.seen[0].wind == 6.0 and len(law.seen) == 11  # 20 Hz
    # a line schedule brings the default winch; a number, a fixed line of that length
    reeled = fly(params, Scripted(), 6.0, 0.2, l=lambda t: 100.0 - 5.0 * t)
    assert reeled.l[-1] < 100.0 and reeled.l_command[-1] == pytest.approx(99.0)
    fixed = fly(params, Scripted(), 6.0, 0.1, l=90.0)
    assert fixed.l.tolist() == [90.0] * 11 and fixed.l_command.tolist() == [90.0] * 11


def test_the_tension_is_the_lines_at_each_steps_moving_bridle_and_winch():
    """T at each recorded step is `line_tension` of that step's state, bridle (δ, r with their
    rates and accelerations), line (l, l̇, l̈) and wind, one call a step on floats (the docstring
    of `_tension`); the power is T·l̇, and 0 without a winch."""
    for winch in (None, WinchParams()):
        law = Scripted(script=[Command(math.radians(60), 1.2, line_length=103.0)])
        flight = closed_loop(_sim(winch, reel=ReelParams()), law, lambda t: 6.0 + 0.5 * t,
                             0.3, 0.05)
        twin = _sim(winch, reel=ReelParams())  # the same commands, stepped by hand
        twin.motor.set_command(math.radians(60))
        twin.reel.set_command(1.2)
        if winch is not None:
            twin.winch.set_command(103.0)
        tension, bridles = [], []
        for i in range(len(flight.t)):
            tension.append(float(line_tension(twin.params, twin.state, twin.bridle, twin.wind,
                                              SCALAR)))
            bridles.append(twin.bridle)
            twin.advance(1, 6.0 + 0.5 * (i + 0.5) * PHYSICS_DT)
        moving = ("delta_rate", "delta_accel", "r_rate", "r_accel", "l_rate", "l_accel")
        rates = {name: [getattr(b, name) for b in bridles] for name in moving}
        np.testing.assert_allclose(flight.tension, tension, rtol=1e-12, atol=1e-12)
        if winch is None:
            assert flight.winch_power.tolist() == [0.0] * len(flight.t)
            assert all(np.any(rates[name]) for name in moving[:4])  # the motors move
        else:
            assert all(np.any(rates[name]) for name in moving)  # and so does the winch
            np.testing.assert_allclose(flight.winch_power,
                                       np.multiply(tension, rates["l_rate"]),
                                       rtol=1e-12, atol=1e-12)
            assert np.max(np.abs(flight.winch_power)) > 0.1


def test_a_line_schedule_leaves_the_bridle_commands_as_the_law_gave_them():
    flight = closed_loop(_sim(WinchParams()), Scripted(script=[Command(DELTA_55, 1.0)]),
                         lambda t: 6.0, 0.1, 0.05, line=lambda t: 100.0 + t)
    assert flight.delta_command.tolist() == [DELTA_55] * 11
    assert flight.r_command.tolist() == [1.0] * 11


def test_a_tension_of_exactly_zero_is_not_slack():
    t = np.arange(4) * 0.1
    no_change = _with_slack_events([], t, np.array([1.0, 0.0, 0.0, 2.0]), np.zeros(4), False)
    assert no_change == []
    assert [e.kind for e in _with_slack_events(
        [], t, np.array([1.0, -1e-300, 0.0, 2.0]), np.zeros(4), False)] == ["line_slack",
                                                                            "line_taut"]


def test_slack_events_after_every_loop_event():
    t = np.arange(4) * 0.1
    merged = _with_slack_events([FlightEvent(0.0, "law_error", "a")], t,
                                np.array([1.0, 1.0, -1.0, -1.0]), np.zeros(4), False)
    assert [(e.t, e.kind) for e in merged] == [(0.0, "law_error"), (0.2, "line_slack")]


def test_a_flights_slack_events_are_where_its_tension_changes_sign_at_the_reel_speed():
    """A generator reeling out in a light wind slackens the line and takes it up again: each
    change of sign of the recorded tension is an event giving T and l̇ = P / T at that step."""
    law = Scripted(script=[Command(DELTA_55, 1.0, line_length=150.0)])
    flight = closed_loop(_sim(SMALL_GENERATOR), law, lambda t: 3.0, 0.2, 0.05)
    slack = flight.tension < 0.0
    changes = [i for i in range(len(slack)) if slack[i] != (slack[i - 1] if i else False)]
    assert len(changes) >= 3
    expected = [(flight.t[i], "line_slack" if slack[i] else "line_taut",
                 f"T = {flight.tension[i]:.3g} N at l̇ = "
                 f"{flight.winch_power[i] / flight.tension[i]:.3g} m/s") for i in changes]
    assert [(e.t, e.kind, e.message) for e in flight.events] == expected
    assert all(not e.message.endswith("l̇ = 0 m/s") for e in flight.events)


def test_a_period_off_a_whole_number_of_steps_by_2e_8_of_itself_is_refused():
    with pytest.raises(ValueError, match=r"^the control period \(0\.05 s\) must be a whole"):
        closed_loop(_sim(), Scripted(), lambda t: 6.0, 0.1, 0.05 + 1e-9)
    assert len(closed_loop(_sim(), Scripted(), lambda t: 6.0, 0.1, 3 * 0.01).t) == 11


def test_before_the_laws_first_answer_the_winch_holds_its_command_or_follows_the_schedule():
    """A law failing from the start: no flag raised (it asked for nothing), the winch kept on
    the command it had, or on the line schedule when there is one."""
    sim = _sim(WinchParams())
    sim.winch.set_command(104.0)
    failing = Scripted(script=[ValueError("not yet")])
    held = closed_loop(sim, failing, lambda t: 6.0, 0.1, 0.05)
    assert held.l_command.tolist() == [104.0] * 11
    assert held.saturated.dtype == bool and held.saturated.tolist() == [False] * 11
    scheduled = closed_loop(_sim(WinchParams()), Scripted(script=[ValueError("not yet")]),
                            lambda t: 6.0, 0.1, 0.05, line=lambda t: 100.0 + 2.0 * t)
    np.testing.assert_allclose(scheduled.l_command, 100.0 + 2.0 * scheduled.t, rtol=1e-15)


def test_fly_takes_the_winch_it_is_given():
    """SMALL_GENERATOR reels 0.5 m in 0.5 s; the hand winch's 2 m/s² cannot pass 0.25 m."""
    flight = fly(KiteParams(), Scripted(), 6.0, 0.5, l=lambda t: 100.0 + 4.0 * t,
                 winch=SMALL_GENERATOR)
    assert flight.l[-1] - 100.0 > 0.3


def test_fly_on_flies_at_20_hz_by_default_and_at_any_positive_rate():
    law = Scripted()
    fly_on(KiteParams(), KiteParams(), law, 6.0, 0.1)
    assert [m.t for m in law.seen] == pytest.approx([0.0, 0.05, 0.1])
    slow = Scripted()
    fly(KiteParams(), slow, 6.0, 2.0, rate_hz=0.5)
    assert [m.t for m in slow.seen] == pytest.approx([0.0, 2.0])


def test_fly_with_a_start_and_no_setpoint_holds_the_equilibriums_altitude():
    x0 = np.array([0.9, 0.0, 0.2, 0.0])
    flight = fly(KiteParams(), Scripted(), 6.0, 0.1, x0=x0)
    trim = useful_equilibrium(KiteParams(), DELTA_55, 6.0)
    assert flight.setpoint.tolist() == [100.0 * math.sin(trim.gamma)] * 11
    assert flight.x[0].tolist() == x0.tolist()


def test_a_line_schedule_starts_the_kite_on_its_value_at_0():
    reeled = fly(KiteParams(), Scripted(), 6.0, 0.1, l=lambda t: 95.0 + 5.0 * t)
    assert reeled.l[0] == 95.0
    with pytest.raises(ValueError, match=r"^l must be a finite line length above r = 1 m, got "
                                         r"0\.5$"):
        fly(KiteParams(), Scripted(), 6.0, 0.1, l=lambda t: 0.5 + 100.0 * t)


def test_true_measurement_reads_the_reels_rate():
    sim = _sim(reel=ReelParams())
    sim.reel.set_command(1.2)
    sim.advance(5, 6.0)
    m = true_measurement(sim, 6.0)
    assert m.r_rate == sim.bridle.r_rate and m.r_rate > 0.0


def test_delayed_sensors_without_delay_read_the_present_every_time():
    sim = _sim()
    sensors = DelayedSensors(0.0)
    for _ in range(4):
        assert sensors(sim, 6.0) == true_measurement(sim, 6.0)
        sim.motor.set_command(math.radians(60))
        sim.advance(1, 6.0)


def test_a_flights_commands_setpoints_and_flags_are_floats_and_bools_whatever_the_law_gives():
    # A law may answer in exact numbers (Fractions), keep an integer setpoint and flag with
    # 0 and 1: the flight's columns are float64 and bool all the same, with those values.
    answers = [Command(Fraction(11, 12), Fraction(1), delta_saturated=1),
               Command(Fraction(23, 24), Fraction(9, 8), r_saturated=0)]
    law = Scripted(setpoint=50, script=answers)
    flight = closed_loop(_sim(reel=ReelParams()), law, lambda t: 6.0, 0.1, 0.05)
    for column in (flight.delta_command, flight.r_command, flight.l_command, flight.setpoint):
        assert column.dtype == np.float64
    assert flight.saturated.dtype == np.bool_
    assert flight.delta_command.tolist() == [11 / 12] * 5 + [23 / 24] * 6
    assert flight.r_command.tolist() == [1.0] * 5 + [1.125] * 6
    assert flight.setpoint.tolist() == [50.0] * 11
    assert flight.saturated.tolist() == [True] * 5 + [False] * 6


def test_fly_with_a_setpoint_and_a_start_needs_no_equilibrium_at_the_first_wind():
    # At 3 m/s the 55° bridle has no unstalled equilibrium: the default setpoint and start
    # would need one, but both are given.
    with pytest.raises(ValueError, match="no unstalled equilibrium at delta = 55°, wind = 3"):
        useful_equilibrium(KiteParams(), DELTA_55, 3.0)
    x0 = np.array([0.9, 0.0, 0.2, 0.0])
    flight = fly(KiteParams(), Scripted(), 3.0, 0.1, setpoint=60.0, x0=x0)
    assert flight.x[0].tolist() == x0.tolist()
    assert flight.setpoint.tolist() == [60.0] * len(flight.t) and len(flight.t) > 1


def test_scheduled_reads_each_flag_from_its_own_column():
    slope = np.zeros(8)
    for flags in ((0.0, 0.0, 1.0), (0.0, 1.0, 0.0), (1.0, 0.0, 0.0)):
        one = Scheduled.of(_head(0.7, 1.1, 1.2, 0.4, flags, 0.5), slope, False)
        assert (one.delta_saturated, one.r_saturated, one.off_table) == tuple(
            f == 1.0 for f in flags)
    rows = np.stack([_head(0.7, 1.1, 1.2, 0.4, flags, 0.5)
                     for flags in ((0.0, 0.0, 1.0), (0.0, 1.0, 0.0), (1.0, 0.0, 0.0))])
    many = Scheduled.of(rows, np.zeros((3, 8)), np.zeros(3, dtype=bool))
    assert many.delta_saturated.tolist() == [False, False, True]
    assert many.r_saturated.tolist() == [False, True, False]
    assert many.off_table.tolist() == [True, False, False]


def test_a_pitch_with_two_bridle_angles_close_together_gives_both_nearest_first():
    # Eq. 23 in δ is R·cos(δ − φ) + C, with A = cos θ − F, B = sin θ, R = √(A² + B²),
    # φ = atan2(B, A) and C = F·σ (F = β·C_N, σ = (x_com − c·x_cp/c)/r). A pitch whose line
    # angle is above the ground has F·cos θ > 1, so φ > 90° and [1°, 89°] holds one root; a
    # kite at 1 m/s (below the ground: only eq. 23 here) with its centre of mass ahead of the
    # centre of pressure (σ < 0) and a 3 cm bridle has two, φ ∓ h, for the r that makes
    # −C/R = cos h. At h = 0.3° they are 0.6° apart, between two points of a 50-point grid.
    kite = replace(PARAMS, x_com=0.05)
    theta, wind, h = 0.4, 1.0, math.radians(0.3)
    cn, xcop_over_c = kite.aero.coefficients(theta)
    force = float(load_factor(kite, wind) * cn)
    arm = kite.x_com - kite.c * float(xcop_over_c)
    a, b = math.cos(theta) - force, math.sin(theta)
    phi = math.atan2(b, a)
    r = -force * arm / (math.hypot(a, b) * math.cos(h))
    assert arm < 0 and 0.03 < r < 0.032 and math.degrees(phi) == pytest.approx(25.47, abs=0.01)
    low, high = phi - h, phi + h
    for delta in (low, high):
        assert float(pitch_balance(kite, theta, delta, wind, r)) == pytest.approx(0, abs=1e-14)
    assert _bridle_angle(kite, theta, wind, r, None) == pytest.approx(low, abs=1e-10)
    assert _bridle_angle(kite, theta, wind, r, phi + 0.1) == pytest.approx(high, abs=1e-10)
    assert _bridle_angle(kite, theta, wind, r, phi - 0.001) == pytest.approx(low, abs=1e-10)
