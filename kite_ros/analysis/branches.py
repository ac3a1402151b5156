"""Equilibria of the kite for many (δ, W0) at once, and equilibrium branches (Figs. 3, 4, 5, 9).

Everything here solves the model's eq. 23 (:func:`kite_ros.model.pitch_balance`) and gets the line
angle from eq. 24 (:func:`kite_ros.model.line_angle`); only the way the roots are searched differs
from :func:`kite_ros.model.equilibria`:

- :func:`useful_equilibria` and :func:`equilibrium_grid` search θ for every cell of a (δ, W0) grid
  in one broadcast evaluation (the stability map's 40 000 cells in well under a second);
- :func:`wind_branch` and :func:`delta_branches` turn the question round: for each pitch θ on a
  fine grid they find the wind (or the bridle angles) at which θ is an equilibrium. Because θ is a
  good parameter all along a branch, folds (where two equilibria meet and vanish, the origin of
  the paper's "up to three equilibria") come out as smooth curves with no continuation machinery.

The airborne test is the model's: an equilibrium counts when 0 < Γ < 90° (line in traction, kite
above the anchor); the useful one (point P) is the airborne one of lowest pitch below stall.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from kite_ros.analysis.linear import jacobians, spectra
from kite_ros.analysis.roots import bracketed_roots
from kite_ros.model import Bridle, KiteParams, com_position, line_angle, pitch_balance

__all__ = [
    "Branch",
    "EquilibriumGrid",
    "delta_branches",
    "equilibrium_grid",
    "stability_at",
    "useful_equilibria",
    "wind_branch",
]

_EDGE = 1e-6  # rad kept off ±90° of pitch, as in the model's search
#: Pitch step (rad) of the grids on which eq. 23 is bracketed: finer than the model's 0.05° is
#: not needed (roots of the flat-plate model are more than 1° apart except within a hair of a
#: fold), coarser would miss pairs of roots near folds.
THETA_STEP = math.radians(0.05)
_WIND_GRID = np.linspace(1e-3, 60.0, 1201)  # m/s; eq. 23 has at most one root in W0 > 0
_DELTA_GRID = np.linspace(1e-4, math.pi - 1e-4, 3601)  # rad; at most two roots in (0, 180°)


def _theta_grid(lo: float, hi: float) -> np.ndarray:
    return np.linspace(lo, hi, int(math.ceil((hi - lo) / THETA_STEP)) + 1)


def _airborne(gamma: Any) -> Any:
    return (gamma > 0.0) & (gamma < math.pi / 2)


def stability_at(
    params: KiteParams, gamma: np.ndarray, theta: np.ndarray, delta: Any, wind: Any, r: float
) -> tuple[np.ndarray, np.ndarray]:
    """Stability of fixed points (Γ, 0, θ, 0) at bridle angle δ (rad) and wind W0 (m/s).

    All arguments broadcast to one shape S. Returns the largest real part of the eigenvalues
    (1/s) and the |Im| of that eigenvalue (rad/s), shape S, NaN where Γ or θ is NaN.
    """
    gamma, theta = np.broadcast_arrays(gamma, theta)
    shape = gamma.shape
    delta = np.broadcast_to(delta, shape).reshape(-1)
    wind = np.broadcast_to(wind, shape).reshape(-1)
    ok = np.isfinite(theta.reshape(-1)) & np.isfinite(gamma.reshape(-1))
    abscissa = np.full(ok.size, np.nan)
    frequency = np.full(ok.size, np.nan)
    if ok.any():
        zeros = np.zeros(int(ok.sum()))
        states = np.array([gamma.reshape(-1)[ok], zeros, theta.reshape(-1)[ok], zeros])
        spectrum = spectra(jacobians(params, states, delta[ok], wind[ok], r))
        abscissa[ok], frequency[ok] = spectrum.abscissa, spectrum.frequency
    return abscissa.reshape(shape), frequency.reshape(shape)


@dataclass(frozen=True)
class EquilibriumGrid:
    """All equilibria of eq. 23–24 on a set of cells, up to K per cell, sorted by pitch.

    Attributes
    ----------
    delta, wind
        Bridle angle (rad) and wind (m/s) of each cell, shape S.
    theta, gamma
        Pitch and line angle (rad), shape S + (K,), NaN where a cell has fewer than K roots.
    airborne
        0 < Γ < 90°, shape S + (K,).
    stalled
        |θ| above the stall angle, shape S + (K,).

    """

    delta: np.ndarray
    wind: np.ndarray
    theta: np.ndarray
    gamma: np.ndarray
    airborne: np.ndarray
    stalled: np.ndarray

    @property
    def count(self) -> np.ndarray:
        """Number of airborne equilibria in each cell (0, 1, 2 at a fold, or 3), shape S."""
        return self.airborne.sum(axis=-1)


def equilibrium_grid(
    params: KiteParams, delta: Any, wind: Any, r: float | None = None
) -> EquilibriumGrid:
    """Every root of eq. 23 in θ ∈ (−90°, 90°) for each cell, with its Γ from eq. 24.

    Parameters
    ----------
    params
        Kite parameters.
    delta, wind
        Bridle angles (rad) and winds (m/s), broadcast to a common shape S.
    r
        Bridle length (m); ``params.r`` by default.

    Returns
    -------
    EquilibriumGrid
        The same solutions :func:`kite_ros.model.equilibria` finds cell by cell (it keeps the
        airborne ones only; here ``airborne`` says which they are).

    """
    r = params.r if r is None else float(r)
    delta, wind = np.asarray(delta, float), np.asarray(wind, float)
    grid = _theta_grid(-math.pi / 2 + _EDGE, math.pi / 2 - _EDGE)
    theta = bracketed_roots(
        lambda th, d, w: pitch_balance(params, th, d, w, r), grid, (delta, wind)
    )
    shape = theta.shape[:-1]
    gamma = line_angle(params, theta, np.broadcast_to(wind, shape)[..., None])
    finite = np.isfinite(theta)
    return EquilibriumGrid(
        delta=np.broadcast_to(delta, shape).copy(),
        wind=np.broadcast_to(wind, shape).copy(),
        theta=theta,
        gamma=gamma,
        airborne=finite & _airborne(np.where(finite, gamma, -1.0)),
        stalled=finite & (np.abs(np.where(finite, theta, 0.0)) > params.alpha_stall),
    )


def useful_equilibria(
    params: KiteParams, delta: Any, wind: Any, r: float | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Point P — the airborne equilibrium of lowest pitch below stall — for each cell.

    The vectorised :func:`kite_ros.model.useful_equilibrium`: only |θ| < α_s is searched, since no
    other root can be P.

    Parameters
    ----------
    params
        Kite parameters.
    delta, wind
        Bridle angles (rad) and winds (m/s), broadcast to a common shape S.
    r
        Bridle length (m); ``params.r`` by default.

    Returns
    -------
    theta, gamma : numpy.ndarray
        Pitch and line angle of P (rad), shape S; NaN where there is none (the wind is too low,
        or every solution is stalled — where :func:`~kite_ros.model.useful_equilibrium` raises).

    """
    r = params.r if r is None else float(r)
    delta, wind = np.asarray(delta, float), np.asarray(wind, float)
    top = min(params.alpha_stall, math.pi / 2 - _EDGE)
    grid = _theta_grid(-top, top)
    theta = bracketed_roots(
        lambda th, d, w: pitch_balance(params, th, d, w, r), grid, (delta, wind)
    )
    if theta.shape[-1] == 0:  # no cell has a root
        theta = np.full((*theta.shape[:-1], 1), np.nan)
    gamma = line_angle(params, theta, np.broadcast_to(wind, theta.shape[:-1])[..., None])
    ok = np.isfinite(theta) & _airborne(np.where(np.isfinite(theta), gamma, -1.0))
    first = np.argmax(ok, axis=-1)[..., None]
    found = np.take_along_axis(ok, first, axis=-1)[..., 0]
    pick = np.take_along_axis(theta, first, axis=-1)[..., 0]
    pick_gamma = np.take_along_axis(gamma, first, axis=-1)[..., 0]
    return np.where(found, pick, np.nan), np.where(found, pick_gamma, np.nan)


@dataclass(frozen=True)
class Branch:
    """A curve of equilibria parametrised by the pitch θ: 1-D arrays along the curve.

    NaN entries break the curve (no equilibrium for that θ in the range searched).

    Attributes
    ----------
    theta
        Pitch (rad); also the angle of attack, since the kite is at rest.
    delta
        Bridle angle (rad).
    wind
        Wind speed W0 (m/s).
    gamma
        Line angle Γ (rad), eq. 24.
    altitude
        Height of the centre of mass (m).
    airborne
        0 < Γ < 90°.
    stalled
        |θ| above the stall angle of the aerodynamic model.
    abscissa, frequency
        Largest real part of the linearisation's eigenvalues (1/s) and its |Im| (rad/s).

    """

    theta: np.ndarray
    delta: np.ndarray
    wind: np.ndarray
    gamma: np.ndarray
    altitude: np.ndarray
    airborne: np.ndarray
    stalled: np.ndarray
    abscissa: np.ndarray
    frequency: np.ndarray

    @property
    def stable(self) -> np.ndarray:
        """Asymptotically stable (all eigenvalues in the left half-plane)."""
        return self.abscissa < 0

    def rows(self) -> list[dict[str, float]]:
        """The airborne points as CSV rows (degrees for angles, as the paper's axes)."""
        keep = np.flatnonzero(self.airborne)
        return [
            {
                "theta_deg": math.degrees(self.theta[i]),
                "delta_deg": math.degrees(self.delta[i]),
                "wind_m_s": float(self.wind[i]),
                "gamma_deg": math.degrees(self.gamma[i]),
                "altitude_m": float(self.altitude[i]),
                "stalled": int(self.stalled[i]),
                "stable": int(self.stable[i]),
                "max_real_part_1_s": float(self.abscissa[i]),
            }
            for i in keep
        ]


def _branch(
    params: KiteParams, theta: np.ndarray, delta: np.ndarray, wind: np.ndarray, r: float
) -> Branch:
    finite = np.isfinite(theta) & np.isfinite(delta) & np.isfinite(wind)
    theta = np.where(finite, theta, np.nan)
    gamma = np.where(finite, line_angle(params, theta, np.where(finite, wind, 1.0)), np.nan)
    airborne = finite & _airborne(np.where(finite, gamma, -1.0))
    gamma = np.where(airborne, gamma, np.nan)
    _, altitude = com_position(params, (gamma, 0.0, theta, 0.0), Bridle(delta, r))
    abscissa, frequency = stability_at(params, gamma, theta, delta, wind, r)
    return Branch(
        theta=theta,
        delta=np.asarray(delta, float),
        wind=np.asarray(wind, float),
        gamma=gamma,
        altitude=altitude,
        airborne=airborne,
        stalled=airborne & (np.abs(theta) > params.alpha_stall),
        abscissa=abscissa,
        frequency=frequency,
    )


def _pitch_range(theta_range: tuple[float, float] | None) -> np.ndarray:
    lo, hi = theta_range or (_EDGE, math.pi / 2 - _EDGE)
    return _theta_grid(lo, hi)


def wind_branch(
    params: KiteParams,
    delta: float,
    theta_range: tuple[float, float] | None = None,
    r: float | None = None,
) -> Branch:
    """All equilibria at bridle angle δ as W0 varies: the curves of the paper's Figs. 3–5.

    For each pitch θ on a fine grid the wind at which θ is an equilibrium is the root of eq. 23 in
    W0 (there is at most one, since eq. 23 is affine in W0²). Plotted against that wind, the pitch,
    Γ and altitude trace every branch through its folds.

    Parameters
    ----------
    params
        Kite parameters.
    delta
        Bridle angle δ (rad).
    theta_range
        (lowest, highest) pitch searched (rad); (0, 90°) by default.
    r
        Bridle length (m); ``params.r`` by default.

    Returns
    -------
    Branch
        Points in increasing θ; NaN wind where no W0 in (0, 60] m/s balances that θ.

    """
    r = params.r if r is None else float(r)
    theta = _pitch_range(theta_range)
    wind = bracketed_roots(
        lambda w, th: pitch_balance(params, th, delta, w, r), _WIND_GRID, (theta,), max_roots=1
    )[:, 0]
    return _branch(params, theta, np.full_like(theta, delta), wind, r)


def delta_branches(
    params: KiteParams,
    wind: float,
    theta_range: tuple[float, float] | None = None,
    r: float | None = None,
) -> list[Branch]:
    """All equilibria at wind W0 as the bridle angle δ varies (the fixed points of Fig. 9).

    For each pitch θ the bridle angles in (0°, 180°) that make θ an equilibrium are the roots of
    eq. 23 in δ; there are at most two (it is a sinusoid in δ plus a constant), so the result is
    two branches, the lower-δ root and the upper-δ root of each θ. Γ depends on θ and W0 only
    (eq. 24), so each branch is also a curve Γ(δ).

    Parameters
    ----------
    params
        Kite parameters.
    wind
        Wind speed W0 (m/s).
    theta_range
        (lowest, highest) pitch searched (rad); (0, 90°) by default.
    r
        Bridle length (m); ``params.r`` by default.

    Returns
    -------
    list of Branch
        ``[lower-δ roots, upper-δ roots]``, each in increasing θ.

    """
    r = params.r if r is None else float(r)
    theta = _pitch_range(theta_range)
    deltas = bracketed_roots(
        lambda d, th: pitch_balance(params, th, d, wind, r), _DELTA_GRID, (theta,), max_roots=2
    )
    winds = np.full_like(theta, float(wind))
    return [_branch(params, theta, deltas[:, k], winds, r) for k in range(2)]
