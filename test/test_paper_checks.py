"""The model against the paper's own numbers: Tables 2–3, Figures 4–5 trends, the section-6 gust.

Tolerances
----------
- Eigenvalues (Tables 2–3): 1 % on each η and ω. The calibrated default flat plate reaches
  0.11 % (see ``kite_ros.analysis.calibration``); 1 % leaves room for refactoring, not for a
  different model.
- T½ and period: the paper's T½ and T̃ are rounded from less rounded η, ω than it prints
  (−ln 2 / −0.16 = 4.33 s, but the table says 4.22 s; 2π/0.22 = 28.6 s against 29.2 s), so they
  are checked at 3 %.
- The gust: the paper reports "about 96 m" without control; we ask for ±1 m.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from kite_ros.analysis.calibration import PAPER_MODES, mode_residuals
from kite_ros.control import open_loop_delta, open_loop_schedule
from kite_ros.model import KiteParams, modes, simulate, useful_equilibrium
from kite_ros.wind import section6_gust

DELTA_45 = math.radians(45.0)
DELTA_55 = math.radians(55.0)


def test_calibrated_modes_match_tables_2_and_3():
    found = {m.name: m for m in modes(KiteParams(), DELTA_45, 6.0)}
    assert set(found) == {"pitch", "pendulum"}
    for name, (eta, omega) in PAPER_MODES.items():
        assert found[name].eta == pytest.approx(eta, rel=0.01), name
        assert found[name].omega == pytest.approx(omega, rel=0.01), name
        assert found[name].stable
    assert np.max(np.abs(mode_residuals(KiteParams()))) < 0.002


def test_half_lives_and_periods_match_the_tables():
    found = {m.name: m for m in modes(KiteParams(), DELTA_45, 6.0)}
    assert found["pitch"].half_life == pytest.approx(0.14, rel=0.03)
    assert found["pitch"].period == pytest.approx(0.58, rel=0.03)
    assert found["pendulum"].half_life == pytest.approx(4.22, rel=0.03)
    assert found["pendulum"].period == pytest.approx(29.2, rel=0.03)


def test_mode_shapes_as_the_paper_describes_them():
    """Pitch mode: "the angle Γ is not excited". Pendulum mode: Γ is, as much as θ."""
    found = {m.name: m for m in modes(KiteParams(), DELTA_45, 6.0)}
    pitch_gamma_over_theta = 1 / abs(found["pitch"].theta_over_gamma)
    pendulum_gamma_over_theta = 1 / abs(found["pendulum"].theta_over_gamma)
    assert pitch_gamma_over_theta < 0.02
    assert pendulum_gamma_over_theta > 0.5
    assert pendulum_gamma_over_theta > 50 * pitch_gamma_over_theta


def test_figures_4_and_5_pitch_falls_and_altitude_rises_with_wind():
    params = KiteParams()
    winds = np.linspace(4.0, 14.0, 21)
    for delta_deg in (40.0, 45.0, 55.0):
        eqs = [useful_equilibrium(params, math.radians(delta_deg), w) for w in winds]
        theta = np.array([e.theta for e in eqs])
        altitude = np.array([e.altitude for e in eqs])
        assert np.all(np.diff(theta) < 0), delta_deg
        assert np.all(np.diff(altitude) > 0), delta_deg
        assert all(not e.stalled for e in eqs)


def _gust_altitude_target():
    """h0 of the paper's law: the altitude of Q, l sin Γ, at the initial equilibrium."""
    params = KiteParams()
    eq = useful_equilibrium(params, DELTA_55, 7.0)
    return params, eq, params.l * math.sin(eq.gamma)


@pytest.fixture(scope="module")
def uncontrolled_gust():
    """The kite at δ = 55° through the section-6 gust, 150 s: read by two tests, flown once."""
    return simulate(KiteParams(), 150.0, DELTA_55, section6_gust())


def test_section6_gust_without_control_climbs_to_about_96_m(uncontrolled_gust):
    params, eq, _ = _gust_altitude_target()
    traj = uncontrolled_gust
    assert traj.ended_by is None
    before = np.interp(29.0, traj.t, traj.altitude)
    after = traj.altitude[-1]
    assert before == pytest.approx(eq.altitude, abs=1e-6)  # it sat in equilibrium until the gust
    assert after == pytest.approx(96.0, abs=1.0)
    assert after - before > 0.5
    # and it settles at the 7.5 m/s equilibrium, as the pure equilibrium predicts
    assert after == pytest.approx(useful_equilibrium(params, DELTA_55, 7.5).altitude, abs=0.05)


def test_section6_gust_with_open_loop_control_holds_the_altitude(uncontrolled_gust):
    params, _, h0 = _gust_altitude_target()
    wind = section6_gust()
    schedule = open_loop_schedule(params, h0, wind, 150.0)
    traj = simulate(params, 150.0, schedule, wind)
    assert traj.ended_by is None
    q_altitude = params.l * np.sin(traj.x[:, 0])
    # δ falls, by what the law gives at 7.5 m/s (the paper: from 55° to 38.5°)
    assert traj.delta[0] == pytest.approx(DELTA_55, abs=1e-6)
    assert math.degrees(traj.delta[-1]) == pytest.approx(38.5, abs=1.5)
    assert np.all(np.diff(traj.delta[traj.t > 30]) <= 1e-9)
    # the altitude comes back to h0 and the transient is far smaller than the uncontrolled climb
    assert q_altitude[-1] == pytest.approx(h0, abs=0.05)
    climb = params.l * math.sin(uncontrolled_gust.x[-1, 0]) - h0
    assert np.max(np.abs(q_altitude - h0)) < 0.5 * climb


def test_control_saturates_for_the_section6_gust_within_the_papers_range():
    """With the motor limited to [38.5°, 55°], 7.5 m/s asks for a little more than it can give."""
    params, _, h0 = _gust_altitude_target()
    motor = (math.radians(38.5), DELTA_55)
    calm = open_loop_delta(params, h0, 7.0, motor)
    assert not calm.saturated and calm.delta == pytest.approx(DELTA_55, abs=1e-6)
    gust = open_loop_delta(params, h0, 7.5, motor)
    assert gust.saturated and gust.delta == pytest.approx(motor[0])
    assert math.degrees(gust.delta_required) == pytest.approx(38.5, abs=1.5)
