"""nmpc with the ground winch: its line-holding operating point, its wind trend, the large gust."""

from __future__ import annotations

import math

import pytest

from kite_ros.analysis.winch_study import (
    FULL_DELTA_RANGE,
    GUST_TOLERANCE,
    R_RANGE,
    nmpc_gust_flight,
    section6_setpoint,
)
from kite_ros.control import ActuatorLimits
from kite_ros.control.nmpc import Nmpc, NmpcParams
from kite_ros.model import KiteParams, line_angle, pitch_balance
from kite_ros.winch import HAND_WINCH

PERIOD = 0.05
#: The line that puts Q of the cruise bridle (δ = 30°) at 7 m/s on the section-6 setpoint.
START_LINE = 102.58


def _law(**settings):
    params = KiteParams()
    limits = ActuatorLimits(FULL_DELTA_RANGE, R_RANGE, l_range=(HAND_WINCH.l_min, HAND_WINCH.l_max),
                            l_servo=HAND_WINCH)
    return params, Nmpc(params, limits, section6_setpoint(params), PERIOD, NmpcParams(**settings))


def test_the_line_holding_operating_point_takes_a_new_wind_with_the_bridle():
    # (The operating point alone: no solve, so the prediction model is not compiled.)
    params, law = _law(hold_line=True, hold_line_clearance=0.02, compiled=False)
    setpoint = law.setpoint
    # 10 m/s on the start line: the high pitch of eq. 24 (the optimal plan's: θ ≈ 19°, δ near
    # 80°, r short), an equilibrium with Q on the setpoint on the same line.
    node, commands, _ = law._winch_operating_point(10.0, params.r, math.radians(30.0),
                                                   math.radians(6.2), START_LINE)
    delta, r, line = commands
    assert line == pytest.approx(START_LINE, abs=1e-9)
    assert line * math.sin(node[0]) == pytest.approx(setpoint, abs=1e-6)
    assert math.degrees(node[2]) > 15.0 and math.degrees(delta) > 70.0 and r < params.r
    assert pitch_balance(params, node[2], delta, 10.0, r) == pytest.approx(0.0, abs=1e-9)
    # 5.5 m/s: no pitch lifts Q to the setpoint on the start line; the point is that of the
    # highest line angle, on the longer line that holds Q there.
    node, commands, _ = law._winch_operating_point(5.5, params.r, math.radians(30.0),
                                                   math.radians(6.2), START_LINE)
    highest = max(line_angle(params, math.radians(t / 10.0), 5.5) for t in range(1, 300))
    assert node[0] == pytest.approx(highest, abs=math.radians(0.1))
    assert commands[2] > START_LINE
    assert commands[2] * math.sin(node[0]) == pytest.approx(setpoint, abs=1e-6)
    # Without hold_line: the cruise bridle on its own line (the law before it).
    _, plain = _law(compiled=False)
    _, commands, _ = plain._winch_operating_point(10.0, params.r, math.radians(30.0),
                                                  math.radians(6.2), START_LINE)
    assert commands[0] == pytest.approx(math.radians(30.0)) and commands[2] < 98.0


def test_the_fold_margin_keeps_the_operating_point_off_the_highest_line_angle():
    params, law = _law(hold_line=True, hold_line_clearance=0.02, fold_margin=math.radians(2.0),
                       compiled=False)
    setpoint = law.setpoint
    pitches = [math.radians(t / 100.0) for t in range(1, 2900)]
    for wind in (5.5, 6.5):
        highest = max(line_angle(params, t, wind) for t in pitches)
        fold_theta = max(pitches, key=lambda t: line_angle(params, t, wind))
        node, commands, _ = law._winch_operating_point(wind, params.r, math.radians(30.0),
                                                       math.radians(6.2), START_LINE)
        # 2° below the highest line angle, on the low-pitch side, on the longer line that
        # holds Q there; an equilibrium of eq. 23.
        assert node[0] == pytest.approx(highest - math.radians(2.0), abs=1e-6)
        assert node[2] < fold_theta
        assert commands[2] > START_LINE
        assert commands[2] * math.sin(node[0]) == pytest.approx(setpoint, abs=1e-6)
        assert pitch_balance(params, node[2], commands[0], wind, commands[1]) == pytest.approx(
            0.0, abs=1e-9)
    # 6.5 m/s: the start line's Γ (67.9°) is within 2° of the highest (69.4°), so the line
    # counts as too short; without the margin the point stays on the start line.
    _, plain = _law(hold_line=True, hold_line_clearance=0.02, compiled=False)
    _, commands, _ = plain._winch_operating_point(6.5, params.r, math.radians(30.0),
                                                  math.radians(6.2), START_LINE)
    assert commands[2] == pytest.approx(START_LINE, abs=1e-9)


def test_the_wind_trend_is_the_slope_of_its_window_bounded():
    _, law = _law(wind_trend_window=1.0, wind_trend_limit=0.5, compiled=False)
    slopes = [law._wind_trend(0.05 * k, 7.0 + 0.3 * 0.05 * k) for k in range(40)]
    assert slopes[:2] == [0.0, 0.0]  # fewer than three readings: no trend
    assert slopes[-1] == pytest.approx(0.3, abs=1e-9)
    slopes = [law._wind_trend(2.0 + 0.05 * k, 7.0 - 2.0 * 0.05 * k) for k in range(40)]
    assert slopes[-1] == -0.5
    with pytest.raises(ValueError, match="wind_trend"):
        _law(wind_trend_window=-1.0, compiled=False)
    with pytest.raises(ValueError, match="tail"):
        _law(tail_intervals=2, tail_interval=0.0, compiled=False)


def test_nmpc_with_the_winch_holds_the_large_gust():
    # Issue 9's gust: 7 → 10 m/s over 5 s from t = 20 s at the section-6 setpoint, the hand
    # winch. With the line-holding operating point the law takes the new wind with the bridle
    # (δ to 80°, r shortened, the kite pitched up to ~20°: the optimal plan's strategy) and the
    # winch trims the line: measured peak 0.29 m at 23.7 s, min tension 0.51 N, 3e-5 m off at
    # 40 s. The bound is the target (0.5 m), not the measurement. With the winch
    # disabled it fails: the same law on a winch frozen at 1 mm/s peaks at 1.32 m and ends
    # 0.67 m off at 30 s (the winch's trim of ±0.3 m is needed); nmpc without the winch (no
    # l_range, the start line fixed) ends 3.9 m off, the line slack; session 9's winch law
    # (the cruise operating point) peaks at 2.2 m.
    # The ramp at 3 s instead of 20 s: the kite starts in steady flight, so this is the same
    # flight 17 s sooner (measured: the same peak to 1e-10 m, the same error 5 s after the ramp).
    row, _ = nmpc_gust_flight(KiteParams(), "gust_7_to_10",
                              NmpcParams(hold_line=True, hold_line_clearance=0.02), HAND_WINCH,
                              t_final=13.0, ramp_start=3.0)
    assert row["peak_error_m"] < GUST_TOLERANCE
    assert abs(row["final_error_m"]) < 0.05
    assert math.isnan(row["first_stall_s"]) and math.isnan(row["first_slack_s"])
    assert row["tension_min_n"] > 0.0
