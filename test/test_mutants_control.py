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

import pytest

from kite_ros.actuator import MotorParams, ReelParams
from kite_ros.control import ActuatorLimits, Command, Measurement
from kite_ros.control.law import check_period, check_setpoint, make_law
from kite_ros.control.winch_mode import (
    CRUISE_DELTA,
    REEL_SPEED,
    STABLE_DELTA_RANGE,
    TIME_CONSTANT,
    WinchMode,
    winch_capable,
)
from kite_ros.model import KiteParams, useful_equilibrium
from kite_ros.winch import WinchParams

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
