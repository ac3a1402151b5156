"""Vectorised equilibria and branches against the model's own per-point functions."""

from __future__ import annotations

import math

import numpy as np
import pytest

from kite_ros.aero import FlatPlateAero, LinearAero
from kite_ros.analysis.branches import (
    delta_branches,
    equilibrium_grid,
    useful_equilibria,
    wind_branch,
)
from kite_ros.analysis.kites import (
    ALEXANDER_STEVENSON_DELTA,
    alexander_stevenson_kite,
    bridle_from_legs,
    continuous_stall,
)
from kite_ros.analysis.roots import bracketed_roots
from kite_ros.model import (
    Bridle,
    KiteParams,
    equilibria,
    line_angle,
    lowest_wind_for_line_angle,
    pitch_balance,
    state_derivative,
    useful_equilibrium,
)

PARAMS = KiteParams()


def test_bracketed_roots_finds_every_root_per_cell_and_drops_jumps():
    grid = np.linspace(0.0, 10.0, 1001)
    shift = np.array([0.0, 0.3, 0.7])
    roots = bracketed_roots(lambda s, c: np.sin(s + c), grid, (shift,))
    for k, c in enumerate(shift):
        expected = np.arange(0, 4) * math.pi - c
        expected = expected[(expected >= 0) & (expected <= 10)]
        found = roots[k][np.isfinite(roots[k])]
        np.testing.assert_allclose(found, expected, atol=1e-12)
    # A sign change without a zero (a jump) is not a root.
    step = bracketed_roots(lambda s, c: np.where(s < c, -1.0, 1.0), grid, (np.array([5.05]),))
    assert step.shape == (1, 0) or np.all(np.isnan(step))


def test_equilibrium_grid_matches_the_model_cell_by_cell():
    delta = np.radians(np.array([20.0, 45.0, 60.0, 72.0, 80.0, 85.0]))
    wind = np.array([3.0, 4.5, 6.5, 10.0])
    grid = equilibrium_grid(PARAMS, delta[None, :], wind[:, None])
    assert grid.theta.shape[:2] == (4, 6)
    for i, w in enumerate(wind):
        for j, d in enumerate(delta):
            expected = [e.theta for e in equilibria(PARAMS, d, w)]
            found = grid.theta[i, j][grid.airborne[i, j]]
            np.testing.assert_allclose(found, expected, atol=1e-10)


def test_useful_equilibria_match_useful_equilibrium_including_where_there_is_none():
    rng = np.random.default_rng(3)
    delta = np.radians(rng.uniform(5.0, 89.0, 150))
    wind = rng.uniform(1.0, 15.0, 150)
    theta, gamma = useful_equilibria(PARAMS, delta, wind)
    missing = 0
    for d, w, th, ga in zip(delta, wind, theta, gamma):
        try:
            eq = useful_equilibrium(PARAMS, d, w)
        except ValueError:
            assert np.isnan(th)
            missing += 1
            continue
        assert th == pytest.approx(eq.theta, abs=1e-10)
        assert ga == pytest.approx(eq.gamma, abs=1e-10)
    assert 0 < missing < 150  # both cases were exercised


def _assert_fixed_points(params, theta, gamma, delta, wind):
    residual = pitch_balance(params, theta, delta, wind)
    np.testing.assert_allclose(residual, 0.0, atol=1e-9)
    np.testing.assert_allclose(line_angle(params, theta, wind), gamma, atol=1e-12)
    zeros = np.zeros_like(theta)
    rates = state_derivative(params, (gamma, zeros, theta, zeros), Bridle(delta, params.r), wind)
    np.testing.assert_allclose(np.array(rates), 0.0, atol=1e-7)


def test_found_equilibria_are_fixed_points_of_the_equations_of_motion():
    delta = np.radians(np.linspace(30.0, 85.0, 12))
    wind = np.linspace(3.5, 12.0, 9)
    grid = equilibrium_grid(PARAMS, delta[None, :], wind[:, None])
    ok = grid.airborne
    d = np.broadcast_to(grid.delta[..., None], ok.shape)[ok]
    w = np.broadcast_to(grid.wind[..., None], ok.shape)[ok]
    assert ok.sum() > 50
    _assert_fixed_points(PARAMS, grid.theta[ok], grid.gamma[ok], d, w)


def test_branches_in_wind_and_in_delta_are_fixed_points():
    branch = wind_branch(PARAMS, math.radians(60.0))
    ok = branch.airborne
    assert ok.sum() > 500
    _assert_fixed_points(PARAMS, branch.theta[ok], branch.gamma[ok], branch.delta[ok],
                         branch.wind[ok])
    # Along the θ-parametrised branch the wind falls as pitch rises (Fig. 4).
    attached = ok & ~branch.stalled
    assert np.all(np.diff(branch.wind[attached]) < 0)
    for b in delta_branches(PARAMS, 7.5):
        ok = b.airborne
        if ok.any():
            _assert_fixed_points(PARAMS, b.theta[ok], b.gamma[ok], b.delta[ok], b.wind[ok])


def test_alexander_stevenson_bridle_and_three_equilibria():
    r_over_c, delta = bridle_from_legs(0.75, 1.0, 0.5)
    assert r_over_c == pytest.approx(0.7289, abs=5e-5)
    assert math.degrees(delta) == pytest.approx(72.535, abs=5e-4)
    kite = alexander_stevenson_kite()
    counts = {w: len(equilibria(kite, ALEXANDER_STEVENSON_DELTA, w)) for w in (3.0, 3.8, 6.0)}
    assert counts == {3.0: 2, 3.8: 3, 6.0: 1}
    low, middle, high = equilibria(kite, ALEXANDER_STEVENSON_DELTA, 3.8)
    assert not low.stalled and middle.stalled and high.stalled
    branch = wind_branch(kite, ALEXANDER_STEVENSON_DELTA)
    at = np.flatnonzero(branch.airborne)
    # The branch through all three is one curve; P is stable, the middle one is not.
    p = at[np.argmin(np.abs(branch.theta[at] - low.theta))]
    m = at[np.argmin(np.abs(branch.theta[at] - middle.theta))]
    assert branch.stable[p] and not branch.stable[m]


def test_continuous_stall_is_the_flat_plate_outside_the_drop():
    plate = FlatPlateAero()
    table = continuous_stall(plate, math.radians(2.0))
    alpha = np.radians(np.concatenate([np.linspace(-89, 29.9, 50), np.linspace(32.1, 170, 50)]))
    outside = (np.abs(alpha) <= plate.alpha_stall) | (np.abs(alpha) >= plate.alpha_stall +
                                                       math.radians(2.0))
    for got, want in zip(table.coefficients(alpha[outside]), plate.coefficients(alpha[outside])):
        np.testing.assert_allclose(got, want, atol=2e-6)
    inside = np.radians(31.0)
    cn, _ = table.coefficients(np.array([inside]))
    lo, hi = plate.coefficients(np.radians(30.0))[0], plate.coefficients(np.radians(32.0))[0]
    assert min(lo, hi) < cn[0] < max(lo, hi)


@pytest.mark.parametrize("aero", [FlatPlateAero(), LinearAero()], ids=["flat", "linear"])
@pytest.mark.parametrize("gamma_deg", [30.0, 60.0, 71.8, 85.0])
def test_lowest_wind_for_a_line_angle_is_where_eq_24_first_reaches_it(aero, gamma_deg):
    """Eq. 24 by brute force: a fine grid of pitches below stall reaches Γ a hair above the
    returned wind and not a hair below, and the returned pitch gives Γ there."""
    params = KiteParams().with_(aero=aero)
    gamma = math.radians(gamma_deg)
    wind, theta = lowest_wind_for_line_angle(params, gamma)
    grid = np.linspace(1e-6, min(params.alpha_stall, math.pi / 2) - 1e-9, 200_001)
    assert line_angle(params, grid, wind * (1 - 1e-4)).max() < gamma
    assert line_angle(params, grid, wind * (1 + 1e-4)).max() > gamma
    assert line_angle(params, theta, wind) == pytest.approx(gamma, abs=1e-9)
    assert 0.0 < theta < params.alpha_stall


def test_lowest_wind_for_a_line_angle_refuses_angles_out_of_range():
    for gamma in (0.0, -0.1, math.pi / 2, math.nan):
        with pytest.raises(ValueError, match="line angle"):
            lowest_wind_for_line_angle(KiteParams(), gamma)
