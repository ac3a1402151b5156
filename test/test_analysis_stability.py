"""The vectorised stability map, lines A and B, and the mode tables, against the model."""

from __future__ import annotations

import math

import numpy as np
import pytest

from kite_ros.analysis.linear import jacobians, spectra
from kite_ros.analysis.mode_shapes import PAPER_TABLES, mode_phasors, mode_table
from kite_ros.analysis.stability_map import (
    hopf_curve,
    hopf_points,
    minimum_wind_curve,
    point_stability,
    stability_map,
)
from kite_ros.model import (
    Bridle,
    KiteParams,
    jacobian,
    minimum_wind,
    modes,
    rk4_batch,
    useful_equilibrium,
)

PARAMS = KiteParams()


@pytest.fixture(scope="module")
def coarse_map():
    delta = np.radians(np.linspace(20.0, 86.0, 45))
    return stability_map(PARAMS, delta, np.linspace(2.0, 14.0, 40))


def test_stacked_jacobians_equal_the_model_jacobian():
    rng = np.random.default_rng(1)
    states = rng.uniform([0.5, -0.2, 0.0, -1.0], [1.4, 0.2, 0.5, 1.0], size=(7, 4)).T
    delta = np.radians(rng.uniform(30, 80, 7))
    wind = rng.uniform(4, 12, 7)
    stack = jacobians(PARAMS, states, delta, wind)
    for k in range(7):
        expected = jacobian(PARAMS, states[:, k], Bridle(delta[k], PARAMS.r), wind[k])
        np.testing.assert_allclose(stack[k], expected, rtol=1e-9, atol=1e-9)


def test_map_cells_agree_with_per_point_modes(coarse_map):
    rng = np.random.default_rng(7)
    for _ in range(40):
        i, j = rng.integers(coarse_map.wind.size), rng.integers(coarse_map.delta.size)
        delta, wind = coarse_map.delta[j], coarse_map.wind[i]
        try:
            found = modes(PARAMS, delta, wind)
        except ValueError:
            assert not coarse_map.exists[i, j]
            continue
        assert coarse_map.exists[i, j]
        values = [m.eigenvalue for m in found]
        values += [v.conjugate() for v in values]
        assert coarse_map.abscissa[i, j] == pytest.approx(max(v.real for v in values), abs=1e-7)
        assert coarse_map.stable[i, j] == all(m.stable for m in found)
    assert coarse_map.stable.any() and (coarse_map.exists & ~coarse_map.stable).any()


def test_map_cells_agree_with_simulation_of_a_perturbed_kite(coarse_map):
    # Cells clearly inside the stable and the unstable regions (|max Re ν| > 0.012 1/s).
    candidates = np.argwhere(coarse_map.exists & (np.abs(np.nan_to_num(coarse_map.abscissa))
                                                  > 0.012))
    rng = np.random.default_rng(11)
    unstable = candidates[~coarse_map.stable[tuple(candidates.T)]]
    stable = candidates[coarse_map.stable[tuple(candidates.T)]]
    picks = np.vstack([unstable[rng.choice(len(unstable), 4, replace=False)],
                       stable[rng.choice(len(stable), 4, replace=False)]])
    delta = coarse_map.delta[picks[:, 1]]
    wind = coarse_map.wind[picks[:, 0]]
    x0 = np.array([useful_equilibrium(PARAMS, d, w).state for d, w in zip(delta, wind)]).T
    eq = x0.copy()
    x0[0] += 1e-4  # nudge the line
    t, x = rk4_batch(PARAMS, x0, 200.0, 0.04, delta, wind)
    size = np.abs(x[:, 0, :] - eq[0])
    early = size[(t > 10) & (t < 40)].max(axis=0)
    late = size[t > 170].max(axis=0)
    grows = late > early
    np.testing.assert_array_equal(grows, ~coarse_map.stable[picks[:, 0], picks[:, 1]])


def test_line_a_is_the_model_minimum_wind():
    delta = np.radians([15.0, 27.0, 45.0, 70.0, 85.0])
    curve = minimum_wind_curve(PARAMS, delta)
    for d, w in zip(delta, curve):
        # Where P ends at the stall angle (δ above ~27°) the model's pitch grid has no point at
        # α_s, so a root within 2e-5° below it shares a bracket with the stall jump and is
        # missed: the model's line A is then up to ~1e-5 m/s high. Here α_s is a grid point.
        assert w == pytest.approx(minimum_wind(PARAMS, d), abs=5e-5)
        assert w <= minimum_wind(PARAMS, d) + 3e-6
        with pytest.raises(ValueError):
            useful_equilibrium(PARAMS, d, w - 1e-3)
        useful_equilibrium(PARAMS, d, w + 1e-3)


def test_a_complex_pair_crosses_the_imaginary_axis_at_each_hopf_point():
    found, _ = hopf_points(PARAMS, 7.5, np.radians(np.arange(40.0, 88.0, 0.5)))
    below_stall = [h for h in found if h.theta < PARAMS.alpha_stall]
    assert len(below_stall) == 2
    for hopf in below_stall:
        assert abs(hopf.eigenvalue.real) < 1e-6 and hopf.frequency > 0.1
        side = 1.0 if hopf.unstable_above else -1.0
        for offset, should_grow in ((side, True), (-side, False)):
            d = hopf.delta + math.radians(0.2) * offset
            pendulum = next(m for m in modes(PARAMS, d, 7.5) if m.name == "pendulum")
            assert (pendulum.eta > 0) == should_grow
            assert pendulum.omega == pytest.approx(hopf.frequency, rel=0.05)


def test_line_b_points_are_on_the_stability_boundary(coarse_map):
    curve = hopf_curve(PARAMS, coarse_map)
    points = np.vstack([s[:, :2] for s in curve.segments])
    assert len(points) > 20
    abscissa, frequency, _, _ = point_stability(PARAMS, points[:, 0], points[:, 1])
    np.testing.assert_allclose(abscissa, 0.0, atol=1e-9)
    assert np.all(frequency > 0.1)
    # The unstable region starts above about 6.2 m/s and between about 60 and 76 degrees.
    assert 6.0 < points[:, 1].min() < 6.5
    assert 59 < np.degrees(points[:, 0]).min() and np.degrees(points[:, 0]).max() < 77


def test_mode_table_and_shapes():
    rows = {r["mode"]: r for r in mode_table(PARAMS)}
    for name, paper in PAPER_TABLES.items():
        assert rows[name]["eta_1_s"] == pytest.approx(paper["eta_1_s"], rel=0.01)
        assert rows[name]["omega_rad_s"] == pytest.approx(paper["omega_rad_s"], rel=0.01)
    # The paper's words: the pitch mode leaves the line calm, the pendulum mode swings it.
    assert rows["pitch"]["line_share"] < 0.5 < 0.95 < rows["pendulum"]["line_share"]
    for mode in modes(PARAMS, math.radians(45.0), 6.0):
        phasors = mode_phasors(mode)
        dominant = max(abs(phasors["Γ"]), abs(phasors["θ"]))
        assert dominant == pytest.approx(1.0)
        unit = mode.eigenvalue / abs(mode.eigenvalue)
        # An eigenvector's rate entries are ν times its angle entries.
        assert phasors["(dΓ/dt)/|ν|"] == pytest.approx(unit * phasors["Γ"], abs=1e-6)
        assert phasors["(dθ/dt)/|ν|"] == pytest.approx(unit * phasors["θ"], abs=1e-6)


def test_spectrum_of_a_known_matrix():
    matrix = np.array([[0.0, 1.0, 0, 0], [-4.0, -0.2, 0, 0], [0, 0, -1.0, 0], [0, 0, 0, -3.0]])
    spectrum = spectra(matrix[None])
    assert spectrum.abscissa[0] == pytest.approx(-0.1)
    assert spectrum.frequency[0] == pytest.approx(math.sqrt(4 - 0.01))
    assert spectrum.stable[0]
