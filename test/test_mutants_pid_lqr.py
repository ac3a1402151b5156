"""kite_ros.control.pid and .lqr: one period of each law against its formula (against mutmut).

The flight tests check signs, saturation and anti-windup on whole flights; these check the
arithmetic of a single update against the module docstrings' formulas, term by term: the PID
correction and its back-calculation, the hand-over to r, the LQR state feedback with its
integral, and the flags. The schedule the laws read (their trim and columns) is taken as given
here; test_control_laws checks it against the model.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from kite_ros.control import ActuatorLimits, Measurement
from kite_ros.control.lqr import Lqr, LqrWeights, design_gain
from kite_ros.control.pid import Pid, PidGains, sensitivities
from kite_ros.control.schedule import OperatingPoint, trim
from kite_ros.model import KiteParams, useful_equilibrium

PARAMS = KiteParams()
PERIOD = 0.05
WIDE = (math.radians(20.0), math.radians(80.0))
R_RANGE = (0.7, 1.3)
START = useful_equilibrium(PARAMS, math.radians(55.0), 7.0)
SETPOINT = PARAMS.l * math.sin(START.gamma)


def _measured(error=0.0, gamma_rate=0.0, wind=7.0, **kw):
    gamma = math.asin((SETPOINT + error) / PARAMS.l)
    values = {"t": 0.0, "wind": wind, "gamma": gamma, "gamma_rate": gamma_rate,
              "theta": START.theta, "theta_rate": 0.0, "delta": math.radians(55.0), "r": 1.0,
              "altitude_q": SETPOINT + error}
    return Measurement(**{**values, **kw})


def test_the_documented_gains_and_weights_are_the_defaults():
    assert PidGains() == PidGains(proportional=0.3, integral=0.02, derivative=0.0,
                                  tracking_time=2.0)
    assert LqrWeights() == LqrWeights(
        altitude=0.25, gamma_rate=0.02, theta=math.radians(2.0), theta_rate=math.radians(80.0),
        delta=math.radians(10.0), delta_rate=math.radians(60.0), r=0.2, r_rate=0.5,
        integral=0.625, delta_command=math.radians(3.5), r_command=0.1)


def test_one_pid_period_is_the_feed_forward_minus_the_scaled_correction():
    gains = PidGains(proportional=0.3, integral=0.05, derivative=0.4, tracking_time=2.0)
    law = Pid(PARAMS, ActuatorLimits(WIDE), SETPOINT, PERIOD, gains)
    m = _measured(error=0.2, gamma_rate=0.01)
    law.reset(m)
    at = law.schedule.at(m)
    delta_ref, g_delta = at.point[0], at.extra[0]
    assert abs(g_delta) > 0.5  # above the floor the law puts on it
    e, e_rate = 0.2, PARAMS.l * math.cos(m.gamma) * 0.01
    wanted = -(0.3 * e + 0.4 * e_rate)
    first = law.update(m)
    assert first.delta == pytest.approx(delta_ref + wanted / g_delta, abs=1e-12)
    assert first.r == 1.0 and not first.saturated and not first.off_table
    # Unsaturated, the integral gains period·K_i·e, and enters the next correction.
    integral = PERIOD * 0.05 * e
    second = law.update(m)
    assert second.delta == pytest.approx(delta_ref - (0.3 * e + integral + 0.4 * e_rate)
                                         / g_delta, abs=1e-12)
    third = law.update(m)
    assert third.delta == pytest.approx(delta_ref - (0.3 * e + 2 * integral + 0.4 * e_rate)
                                        / g_delta, abs=1e-12)


def test_a_saturated_pid_period_backs_its_integral_off_by_the_clipped_part():
    gains = PidGains(proportional=2.0, integral=0.1, derivative=0.0, tracking_time=3.0)
    top = math.radians(56.0)
    law = Pid(PARAMS, ActuatorLimits((math.radians(20.0), top)), SETPOINT, PERIOD, gains)
    low = _measured(error=-1.0)  # 1 m low: the law wants to climb, past the 56° stop
    law.reset(low)
    at = law.schedule.at(low)
    delta_ref, g_delta = at.point[0], at.extra[0]
    wanted = -(2.0 * -1.0)
    assert delta_ref + wanted / g_delta > top
    clipped = law.update(low)
    assert clipped.delta == top and clipped.delta_saturated and not clipped.r_saturated
    applied = (top - delta_ref) * g_delta
    integral = PERIOD * (0.1 * -1.0 - (applied - wanted) / 3.0)
    # At the setpoint only the integral is left, and it shows in the command.
    at_setpoint = law.update(_measured(error=0.0))
    assert at_setpoint.delta == pytest.approx(delta_ref - integral / g_delta, abs=1e-12)
    assert not at_setpoint.saturated


def test_with_r_the_pid_hands_what_delta_cannot_give_to_r():
    gains = PidGains(proportional=2.0, integral=0.0, derivative=0.0, tracking_time=2.0)
    bottom = math.radians(50.0)
    law = Pid(PARAMS, ActuatorLimits((bottom, WIDE[1]), R_RANGE), SETPOINT, PERIOD, gains)
    high = _measured(error=0.2)  # 0.2 m high: the law wants to sink, past the 50° stop
    law.reset(high)
    at = law.schedule.at(high)
    (delta_ref, r_ref), (g_delta, g_r) = at.point[:2], at.extra
    wanted = -0.4
    assert delta_ref + wanted / g_delta < bottom
    command = law.update(high)
    assert command.delta == bottom and command.delta_saturated
    want_r = r_ref + (wanted - (bottom - delta_ref) * g_delta) / g_r
    assert R_RANGE[0] < want_r < R_RANGE[1]
    assert command.r == pytest.approx(want_r, abs=1e-12) and not command.r_saturated
    # δ and r together applied what was wanted, so nothing was backed off into the integral
    # (K_i = 0 here): the same reading gets the same command.
    again = law.update(high)
    assert again.delta == bottom
    assert again.r == pytest.approx(command.r, abs=1e-12)
    # Far more than r can give as well: both on their stops, both flagged.
    far = law.update(_measured(error=3.0))
    assert far.delta == bottom and far.r in R_RANGE and far.delta_saturated and far.r_saturated


def _lqr_expected(law, m, integral, wind_rate=0.0):
    at = law.schedule.at(m)
    delta_ref, r_ref, gamma_ref, theta_ref = at.point
    rates = at.rate * wind_rate
    uses_r = law.limits.r_range is not None
    deviation = [m.gamma - gamma_ref, m.gamma_rate, m.theta - theta_ref,
                 m.theta_rate - rates[3], m.delta - delta_ref, m.delta_rate - rates[0]]
    if uses_r:
        deviation += [m.r - r_ref, m.r_rate - rates[1]]
    deviation.append(integral)
    gain = at.extra.reshape(2 if uses_r else 1, len(deviation))
    u = -gain @ np.array(deviation)
    return delta_ref + u[0], (r_ref + u[1] if uses_r else m.r)


@pytest.mark.parametrize("r_range", [None, R_RANGE])
def test_one_lqr_period_is_the_state_feedback_and_its_integral(r_range):
    law = Lqr(PARAMS, ActuatorLimits(WIDE, r_range), SETPOINT, PERIOD)
    m = _measured(error=0.05, gamma_rate=0.002, theta_rate=0.01, delta_rate=0.02, r=1.01,
                  r_rate=0.003, theta=START.theta + 0.002, delta=math.radians(55.3))
    law.reset(m)
    first = law.update(m)
    delta, r = _lqr_expected(law, m, 0.0)
    assert first.delta == pytest.approx(delta, abs=1e-12)
    assert first.r == pytest.approx(r, abs=1e-12)
    assert not first.saturated and not first.off_table
    # The integral of the altitude error, and the feed-forward of the wind's rate.
    m2 = _measured(error=0.05, gamma_rate=0.002, theta_rate=0.01, delta_rate=0.02, r=1.01,
                   r_rate=0.003, theta=START.theta + 0.002, delta=math.radians(55.3),
                   wind=7.02)
    second = law.update(m2)
    delta, r = _lqr_expected(law, m2, 0.05 * PERIOD, wind_rate=0.02 / PERIOD)
    assert second.delta == pytest.approx(delta, abs=1e-12)
    assert second.r == pytest.approx(r, abs=1e-12)
    third = law.update(m2)
    delta, r = _lqr_expected(law, m2, 2 * 0.05 * PERIOD)
    assert third.delta == pytest.approx(delta, abs=1e-12)


def test_a_saturated_lqr_period_does_not_integrate():
    top = math.radians(55.5)
    law = Lqr(PARAMS, ActuatorLimits((math.radians(20.0), top)), SETPOINT, PERIOD)
    low = _measured(error=-1.0)
    law.reset(low)
    assert _lqr_expected(law, low, 0.0)[0] > top
    clipped = law.update(low)
    assert clipped.delta == top and clipped.delta_saturated and not clipped.r_saturated
    # Nothing integrated: on the trim, the next command is the trim's feedback without it.
    trim = _measured(error=0.0)
    after = law.update(trim)
    assert after.delta == pytest.approx(_lqr_expected(law, trim, 0.0)[0], abs=1e-12)


def test_the_laws_keep_what_they_were_built_with():
    # The batch laws of kite_ros.control.batch read them off the law.
    limits = ActuatorLimits(WIDE, R_RANGE)
    gains, weights = PidGains(integral=0.03), LqrWeights(altitude=0.2)
    pid = Pid(PARAMS, limits, SETPOINT, PERIOD, gains)
    lqr = Lqr(PARAMS, limits, SETPOINT, PERIOD, weights)
    for law in (pid, lqr):
        assert (law.params, law.limits, law.setpoint, law.period) == (
            PARAMS, limits, SETPOINT, PERIOD)
    assert pid.gains is gains and lqr.weights is weights


def test_the_lqr_gains_are_designed_with_its_own_weights():
    weights = LqrWeights(altitude=0.1, delta_command=math.radians(2.0))
    law = Lqr(PARAMS, ActuatorLimits(WIDE), SETPOINT, PERIOD, weights)
    m = _measured()
    law.reset(m)
    at = law.schedule.at(m)
    point = trim(PARAMS, SETPOINT, 7.0, ActuatorLimits(WIDE), near=(m.theta, m.delta))
    np.testing.assert_allclose(
        at.extra, design_gain(PARAMS, point, ActuatorLimits(WIDE), PERIOD, weights).ravel(),
        rtol=1e-9)
    assert not np.allclose(
        at.extra, design_gain(PARAMS, point, ActuatorLimits(WIDE), PERIOD).ravel(), rtol=1e-3)


PAPER = (math.radians(38.5), math.radians(55.0))


def test_the_lqr_feeds_the_rate_of_r_forward_where_r_follows_the_wind():
    # At 7.5 m/s on the paper's 38.5° stop r holds the setpoint and moves with the wind.
    limits = ActuatorLimits(PAPER, R_RANGE)
    law = Lqr(PARAMS, limits, SETPOINT, PERIOD)
    point = trim(PARAMS, SETPOINT, 7.5, limits)
    m = _measured(wind=7.5, theta=point.theta, delta=point.delta, r=point.r, r_rate=0.01)
    law.reset(m)
    law.update(m)
    m2 = _measured(wind=7.53, theta=point.theta, delta=point.delta, r=point.r, r_rate=0.01)
    assert abs(law.schedule.at(m2).rate[1]) > 0.01  # dr*/dW0
    second = law.update(m2)
    delta, r = _lqr_expected(law, m2, 0.0, wind_rate=0.03 / PERIOD)
    assert second.delta == pytest.approx(delta, abs=1e-12)
    assert second.r == pytest.approx(r, abs=1e-12)


@pytest.mark.parametrize("r_range", [None, R_RANGE])
def test_off_the_table_the_lqr_flags_its_actuators_even_inside_their_ranges(r_range):
    # 6.5 and 6.8 m/s hold no bridle at 95 m: the law flies the 7 m/s edge, δ inside its
    # range; at 6.8 m/s r too (1.15 m), so only being off the table flags it.
    for wind in (6.5, 6.8):
        law = Lqr(PARAMS, ActuatorLimits(WIDE, r_range), SETPOINT, PERIOD)
        law.reset(_measured())
        command = law.update(_measured(wind=wind))
        assert command.off_table
        assert WIDE[0] < command.delta < WIDE[1]
        assert command.delta_saturated
        assert command.r_saturated == (r_range is not None)
    assert r_range is None or R_RANGE[0] < command.r < R_RANGE[1]


def test_a_trim_on_its_stop_is_not_a_saturation_once_the_feedback_leaves_the_stop():
    # 7.5 m/s needs less than the paper's 38.5°: the trim sits on the stop, flagged. A kite far
    # below the setpoint makes the law climb off the stop: then nothing is saturated.
    law = Lqr(PARAMS, ActuatorLimits(PAPER), SETPOINT, PERIOD)
    point = trim(PARAMS, SETPOINT, 7.5, ActuatorLimits(PAPER))
    assert point.delta_saturated and point.delta == PAPER[0]
    m = _measured(wind=7.5, error=-0.5, theta=point.theta, delta=point.delta)
    law.reset(m)
    command = law.update(m)
    assert PAPER[0] < command.delta < PAPER[1]
    assert not command.delta_saturated
    # And on the stop the trim's saturation is the command's.
    m = _measured(wind=7.5, error=0.3, theta=point.theta, delta=point.delta)
    on_stop = law.update(m)
    assert on_stop.delta == PAPER[0] and on_stop.delta_saturated


def test_lqr_flags_r_clamped_to_its_stop_and_a_trim_of_r_on_its_stop():
    limits = ActuatorLimits(PAPER, R_RANGE)
    # r clamped: the trim is inside r's range, the feedback wants more.
    point = trim(PARAMS, SETPOINT, 7.5, limits)
    assert not point.r_saturated
    law = Lqr(PARAMS, limits, SETPOINT, PERIOD)
    m = _measured(wind=7.5, error=-1.0, theta=point.theta, delta=point.delta, r=point.r)
    law.reset(m)
    clamped = law.update(m)
    assert clamped.r == R_RANGE[0] and clamped.r_saturated
    assert PAPER[0] < clamped.delta < PAPER[1] and not clamped.delta_saturated
    # A trim of r on its stop (8 m/s needs a bridle longer than 1.3 m): the feedback that
    # takes r off the stop clears the flag.
    point = trim(PARAMS, SETPOINT, 8.0, limits)
    assert point.r_saturated and point.r == R_RANGE[1]
    law = Lqr(PARAMS, limits, SETPOINT, PERIOD)
    m = _measured(wind=8.0, error=-0.5, theta=point.theta, delta=point.delta, r=point.r)
    law.reset(m)
    inside = law.update(m)
    assert R_RANGE[0] < inside.r < R_RANGE[1]
    assert not inside.r_saturated


def test_a_pid_at_the_setpoint_on_a_trim_beyond_its_stops_says_it_is_saturated():
    # The wanted correction is zero, so the command is the trim itself, on the stop without
    # clamping: the trim's saturation is what flags it.
    law = Pid(PARAMS, ActuatorLimits(PAPER), SETPOINT, PERIOD)
    point = trim(PARAMS, SETPOINT, 7.5, ActuatorLimits(PAPER))
    assert point.delta_saturated
    m = _measured(wind=7.5, theta=point.theta, delta=point.delta)
    law.reset(m)
    command = law.update(m)
    assert command.delta == PAPER[0] and command.delta_saturated and not command.off_table
    # With r: at 8 m/s both are beyond their stops.
    limits = ActuatorLimits(PAPER, R_RANGE)
    point = trim(PARAMS, SETPOINT, 8.0, limits)
    assert point.r_saturated and point.r == R_RANGE[1]
    law = Pid(PARAMS, limits, SETPOINT, PERIOD)
    m = _measured(wind=8.0, theta=point.theta, delta=point.delta, r=point.r)
    law.reset(m)
    command = law.update(m)
    assert command.r == R_RANGE[1] and command.r_saturated and not command.off_table


def test_off_the_table_the_pid_flags_delta_and_integrates_nothing():
    # 6.5 m/s holds no bridle at 95 m: the law flies the table's edge, δ inside its range.
    law = Pid(PARAMS, ActuatorLimits(WIDE), SETPOINT, PERIOD)
    law.reset(_measured())
    off = _measured(wind=6.5, error=0.2)
    first = law.update(off)
    assert first.off_table and first.delta_saturated and not first.r_saturated
    assert WIDE[0] < first.delta < WIDE[1]
    # The setpoint is not held there, so the error is not integrated: the same command again.
    assert law.update(off).delta == first.delta


def test_the_static_sensitivities_are_the_equilibriums_at_a_bridle_far_from_params_r():
    # dQ/dδ and dQ/dr of the equilibrium at r = 0.75 m, by central differences of the
    # equilibrium itself (at r ≈ params.r = 1 m a ∂P/∂δ taken there would pass as well).
    delta, wind, r = math.radians(45.0), 7.5, 0.75
    eq = useful_equilibrium(PARAMS, delta, wind, r)
    point = OperatingPoint(wind, eq.gamma, eq.theta, delta, r, False, False)
    h = 1e-5

    def q(d, rr):
        return PARAMS.l * math.sin(useful_equilibrium(PARAMS, d, wind, rr).gamma)

    by_delta = (q(delta + h, r) - q(delta - h, r)) / (2 * h)
    by_r = (q(delta, r + h) - q(delta, r - h)) / (2 * h)
    assert sensitivities(PARAMS, point) == pytest.approx((by_delta, by_r), rel=1e-5)


def test_a_pid_trim_of_r_on_its_stop_is_no_saturation_once_r_leaves_the_stop():
    # δ in 40–50° and r in 0.9–1.05 m: at 7 m/s the trim's r is on its lower stop. A kite 1.5 m
    # above the setpoint clamps δ on its stop, and what δ cannot give takes r off its stop:
    # δ is flagged, r is not.
    limits = ActuatorLimits((math.radians(40.0), math.radians(50.0)), (0.9, 1.05))
    point = trim(PARAMS, SETPOINT, 7.0, limits)
    assert point.r_saturated and point.r == 0.9
    law = Pid(PARAMS, limits, SETPOINT, PERIOD)
    m = _measured(wind=7.0, error=1.5, theta=point.theta, delta=point.delta, r=point.r)
    law.reset(m)
    command = law.update(m)
    assert command.delta == math.radians(40.0) and command.delta_saturated
    assert 0.91 < command.r < 1.04 and not command.r_saturated and not command.off_table


def test_the_pid_hands_the_rest_to_r_where_q_moves_less_than_r():
    # 6.9 m/s is off the table: the law flies its edge row, whose ∂Q/∂r is −0.98 m/m (of
    # magnitude below 1). 1 m high, δ sinks onto its 50° stop and r takes what δ cannot give.
    gains = PidGains(proportional=0.3, integral=0.0, derivative=0.0, tracking_time=2.0)
    bottom = math.radians(50.0)
    law = Pid(PARAMS, ActuatorLimits((bottom, WIDE[1]), R_RANGE), SETPOINT, PERIOD, gains)
    high = _measured(error=1.0, wind=6.9)
    law.reset(high)
    at = law.schedule.at(high)
    (delta_ref, r_ref), (g_delta, g_r) = at.point[:2], at.extra
    assert at.off_table and 0.9 < abs(g_r) < 1.0
    command = law.update(high)
    assert command.delta == bottom
    want_r = r_ref + (-0.3 - (bottom - delta_ref) * g_delta) / g_r
    assert R_RANGE[0] < want_r < R_RANGE[1] and abs(want_r - high.r) > 0.03
    assert command.r == pytest.approx(want_r, abs=1e-12)
