"""The ground winch: its limits, its load and power, slack line, and the winch in simulate/fly."""

from __future__ import annotations

import math

import numpy as np
import pytest

from kite_ros.actuator import MotorParams
from kite_ros.control import fly
from kite_ros.control.law import Command
from kite_ros.model import Bridle, KiteParams, line_tension, simulate
from kite_ros.simulation import KiteSimulation
from kite_ros.winch import HAND_WINCH, SMALL_GENERATOR, Winch, WinchParams

DELTA_30 = math.radians(30)


class _Bridle30:
    """A law that holds δ = 30° and leaves the winch to its schedule."""

    setpoint = 50.0

    def reset(self, measurement):
        pass

    def update(self, measurement):
        return Command(DELTA_30, measurement.r)


@pytest.mark.parametrize("params", [HAND_WINCH, SMALL_GENERATOR], ids=["hand", "generator"])
def test_winch_honours_speed_acceleration_and_range(params):
    """Commands far past both end stops: l̇, l̈ within their limits, l within [l_min, l_max]."""
    winch = Winch(params, 100.0)
    dt = 0.01
    samples = []
    for target in (-1e4, 1e4, params.l_min, 0.5 * (params.l_min + params.l_max)):
        winch.set_command(target)
        for _ in range(int(400 / params.rate_limit / dt)):
            samples.extend(winch.advance(dt))
    l, rate, accel = np.array(samples).T
    assert l.min() >= params.l_min - 1e-9 and l.max() <= params.l_max + 1e-9
    assert np.abs(rate).max() <= params.rate_limit * (1 + 1e-12)
    assert np.abs(accel).max() <= params.accel_limit * (1 + 1e-12)
    # it does reach both stops and its full speed
    assert l.min() == pytest.approx(params.l_min, abs=1e-3)
    assert l.max() == pytest.approx(params.l_max, abs=1e-3)
    assert np.abs(rate).max() == pytest.approx(params.rate_limit)


def test_winch_parameters_are_checked():
    with pytest.raises(ValueError, match="l_min < l_max"):
        WinchParams(l_min=50.0, l_max=40.0)
    with pytest.raises(ValueError, match="rate_limit"):
        WinchParams(rate_limit=math.nan)
    with pytest.raises(ValueError, match="outside the winch's range"):
        KiteSimulation(KiteParams(l=300.0), MotorParams(), 0.01, DELTA_30, 7.0,
                       winch=HAND_WINCH)
    with pytest.raises(ValueError, match="line length command must be finite"):
        Winch(HAND_WINCH, 100.0).set_command(math.nan)


def test_winch_load_torque_and_power():
    winch = Winch(SMALL_GENERATOR, 100.0)
    winch.rate = 2.0
    load = winch.load(30.0, 1.0)
    assert load.power == pytest.approx(60.0)
    assert load.torque == pytest.approx(0.025 * 30.0 + 0.002 / 0.025 * 1.0)
    assert not load.slack and not load.overloaded
    assert winch.load(-1.0, 0.0).slack
    assert winch.load(300.0, 0.0).overloaded


def test_slack_line_while_reeling_in_is_reported():
    """Reeling in at the generator's 4 m/s spins the line up (2l̇Γ̇) and the line goes slack.

    Flight reports it as a ``line_slack`` event at the step where the tension turns negative,
    with the reel speed (negative: reeling in); the simulation's snapshot flags it.
    """
    params = KiteParams()
    flight = fly(params, _Bridle30(), 7.0, 4.0, setpoint=50.0, delta0=DELTA_30,
                 l=lambda t: 100.0 if t < 2.0 else 20.0, winch=SMALL_GENERATOR)
    slack = [e for e in flight.events if e.kind == "line_slack"]
    assert slack, flight.events
    i = int(np.searchsorted(flight.t, slack[0].t))
    assert flight.tension[i] < 0.0 <= flight.tension[i - 1]
    reel_speed = np.gradient(flight.l, flight.t)
    assert reel_speed[i] < -1.0
    assert "l̇ = -" in slack[0].message
    # the simulator's own flag, over the same motion
    sim = KiteSimulation(params, MotorParams(), 0.01, DELTA_30, 7.0, winch=SMALL_GENERATOR)
    sim.advance(200, 7.0)
    sim.winch.set_command(20.0)  # type: ignore[union-attr]
    flags = []
    for _ in range(200):
        sim.advance(1, 7.0)
        snap = sim.snapshot()
        flags.append((snap.line_slack, snap.l_rate))
    assert any(slack and rate < 0 for slack, rate in flags)


def test_fly_follows_the_l_schedule_within_the_winch_limits_and_counts_its_energy():
    params = KiteParams()
    flight = fly(params, _Bridle30(), 7.0, 20.0, setpoint=50.0, delta0=DELTA_30,
                 l=lambda t: 100.0 + 5.0 * math.sin(0.5 * t), winch=HAND_WINCH)
    assert flight.l[0] == 100.0
    speed = np.diff(flight.l) / np.diff(flight.t)
    assert np.abs(speed).max() <= HAND_WINCH.rate_limit + 1e-9
    # the applied line follows the command (2.5 m/s peak asked, 1 m/s allowed: it lags)
    assert np.ptp(flight.l) > 3.0
    np.testing.assert_allclose(flight.altitude_q, flight.l * np.sin(flight.x[:, 0]))
    power = flight.tension * np.gradient(flight.l, flight.t)
    assert flight.winch_energy == pytest.approx(np.trapezoid(power, flight.t), rel=0.02)
    # this light kite pulls about 1 N here: paying out at 1 m/s takes it all, and it is said
    slack_steps = np.flatnonzero((flight.tension[1:] < 0) & (flight.tension[:-1] >= 0)) + 1
    reported = [e.t for e in flight.events if e.kind == "line_slack"]
    np.testing.assert_allclose(reported, flight.t[slack_steps])


def test_fly_without_a_winch_is_the_fixed_line():
    params = KiteParams()
    plain = fly(params, "pid", 7.0, 5.0)
    same = fly(params, "pid", 7.0, 5.0, l=100.0)
    np.testing.assert_array_equal(plain.x, same.x)
    np.testing.assert_array_equal(plain.l, 100.0)
    np.testing.assert_array_equal(plain.l_command, 100.0)
    np.testing.assert_array_equal(plain.winch_power, 0.0)
    assert np.all(plain.tension > 0)


def test_simulate_rejects_a_bad_line_schedule():
    params = KiteParams()
    with pytest.raises(ValueError, match="l must be within"):
        simulate(params, 1.0, DELTA_30, 7.0, l=0.5)
    with pytest.raises(ValueError, match="the l schedule returned nan"):
        simulate(params, 1.0, DELTA_30, 7.0, dt=0.01, l=lambda t: 100.0 if t < 0.5 else math.nan)


def test_simulate_with_a_reeling_line_reports_l_and_tension():
    params = KiteParams()
    run = simulate(params, 10.0, DELTA_30, 7.0, dt=0.01, l=lambda t: 100.0 - 0.5 * t)
    np.testing.assert_allclose(run.l, 100.0 - 0.5 * run.t)
    assert run.tension.shape == run.t.shape and np.all(run.tension > 0)
    # the tension is the model's at the winch's rate (central differences of l(t): 1e-6 m/s)
    expected = line_tension(params, run.x.T, Bridle(DELTA_30, params.r, l=run.l, l_rate=-0.5),
                            7.0)
    np.testing.assert_allclose(run.tension, expected, rtol=1e-6)
    # and differs from the fixed line's at the same states: l̇ moves the airspeed
    fixed = line_tension(params, run.x.T, Bridle(DELTA_30, params.r, l=run.l), 7.0)
    assert np.min(np.abs(fixed - run.tension)) > 1e-3


def test_pid_winch_mode_flies_the_drop_that_grounds_the_bridle_alone():
    """7 → 5.5 m/s at the section-6 setpoint: δ + r hit the ground, the winch mode flies on.

    It does not hold Q within the issue's 0.5 m (peak 7.7 m, measured; README "Ground winch"),
    but it keeps the kite flying: no stall, no slack line, Q back within 2 m at 100 s.
    """
    from kite_ros.analysis.winch_study import gust_flights

    drop = "drop_7_to_5.5"
    # The drop alone: the 7 → 10 m/s gust's three 100 s flights are checked nowhere here.
    rows, _ = gust_flights(KiteParams(), t_final=100.0, winds=[drop])
    by = {(r["wind"], r["actuators"]): r for r in rows}
    assert by[(drop, "delta")]["ended_by"] == "ground"
    assert by[(drop, "delta_r")]["ended_by"] == "ground"
    winch = by[(drop, "delta_r_winch")]
    assert winch["ended_by"] == "" and winch["end_s"] == pytest.approx(100.0)
    assert math.isnan(winch["first_stall_s"]) and math.isnan(winch["first_slack_s"])
    assert abs(winch["final_error_m"]) < 2.0 and winch["peak_error_m"] < 10.0
    assert winch["l_max_m"] > winch["l_min_m"] + 5.0  # the winch did the work
    assert set(by) == {(drop, name) for name in ("delta", "delta_r", "delta_r_winch")}
