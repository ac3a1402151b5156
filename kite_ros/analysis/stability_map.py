"""Stability of point P over the (δ, W0) plane: the paper's Fig. 8, its line A and its line B.

- :func:`stability_map` evaluates a whole grid at once: the useful equilibrium of every cell from
  one broadcast root search of eq. 23 (:func:`kite_ros.analysis.branches.useful_equilibria`), then
  a stack of Jacobians and their eigenvalues (:mod:`kite_ros.analysis.linear`).
- :func:`minimum_wind_curve` is line A, the lowest wind that holds the kite up at each δ: the
  model's :func:`kite_ros.model.minimum_wind`, bisected for all δ together.
- :func:`hopf_points` finds where P loses or regains stability along δ at a fixed wind, and
  :func:`hopf_curve` traces line B, the zero level of the largest real part across the grid, each
  point refined by bisection on its grid edge. A sign change of the largest real part is a Hopf
  point only if the equilibrium moves continuously across it and the critical eigenvalue is
  complex; a jump of P from one branch to another is reported as such, not as a bifurcation.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import contourpy
import numpy as np

from kite_ros.analysis.branches import stability_at, useful_equilibria
from kite_ros.model import Bridle, KiteParams, jacobian

__all__ = [
    "HopfCurve",
    "HopfPoint",
    "StabilityMap",
    "hopf_curve",
    "hopf_points",
    "minimum_wind_curve",
    "point_stability",
    "stability_map",
]

_BISECTIONS = 48
#: Largest pitch jump (rad) across a refined sign change that still counts as one equilibrium.
_CONTINUITY = 1e-6


def point_stability(
    params: KiteParams, delta: Any, wind: Any
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Point P and its stability at each (δ, W0).

    Parameters
    ----------
    params
        Kite parameters.
    delta, wind
        Bridle angles (rad) and winds (m/s), broadcast to a common shape S.

    Returns
    -------
    abscissa, frequency, theta, gamma : numpy.ndarray
        Largest real part of the eigenvalues (1/s), the |Im| of that eigenvalue (rad/s), and the
        pitch and line angle of P (rad), all of shape S and NaN where P does not exist.

    """
    theta, gamma = useful_equilibria(params, delta, wind)
    shape = theta.shape
    abscissa, frequency = stability_at(
        params, gamma, theta, np.broadcast_to(delta, shape), np.broadcast_to(wind, shape), params.r
    )
    return abscissa, frequency, theta, gamma


@dataclass(frozen=True)
class StabilityMap:
    """Stability of point P on a δ × W0 grid.

    Attributes
    ----------
    delta
        Bridle angles (rad), shape (Nδ,).
    wind
        Winds (m/s), shape (NW,).
    abscissa, frequency
        Largest real part (1/s) and its |Im| (rad/s), shape (NW, Nδ); NaN where P does not exist.
    theta, gamma
        Pitch and line angle of P (rad), shape (NW, Nδ).

    """

    delta: np.ndarray
    wind: np.ndarray
    abscissa: np.ndarray
    frequency: np.ndarray
    theta: np.ndarray
    gamma: np.ndarray

    @property
    def exists(self) -> np.ndarray:
        """Whether P exists (the wind holds the kite up below stall)."""
        return np.isfinite(self.theta)

    @property
    def stable(self) -> np.ndarray:
        """Whether P exists and is asymptotically stable."""
        return self.exists & (np.nan_to_num(self.abscissa, nan=1.0) < 0)

    def rows(self) -> list[dict[str, float]]:
        """One CSV row per cell (angles in degrees)."""
        out = []
        for i, w in enumerate(self.wind):
            for j, d in enumerate(self.delta):
                out.append(
                    {
                        "delta_deg": math.degrees(d),
                        "wind_m_s": float(w),
                        "exists": int(self.exists[i, j]),
                        "stable": int(self.stable[i, j]),
                        "max_real_part_1_s": float(self.abscissa[i, j]),
                        "frequency_rad_s": float(self.frequency[i, j]),
                        "theta_deg": math.degrees(self.theta[i, j]),
                        "gamma_deg": math.degrees(self.gamma[i, j]),
                    }
                )
        return out


def stability_map(
    params: KiteParams,
    delta: np.ndarray,
    wind: np.ndarray,
    progress: Callable[[float], None] | None = None,
    rows_per_block: int = 25,
) -> StabilityMap:
    """Evaluate the stability of P on the grid ``delta`` (rad) × ``wind`` (m/s).

    Parameters
    ----------
    params
        Kite parameters (their aerodynamic model decides stall; the paper's Fig. 8 is for the
        model with stall).
    delta
        Bridle angles (rad), shape (Nδ,).
    wind
        Winds (m/s), shape (NW,).
    progress
        Called with the fraction done after each block of wind rows.
    rows_per_block
        Wind rows evaluated together (bounds the memory: about 100 MB for 25 × 200 cells).

    """
    delta = np.asarray(delta, float)
    wind = np.asarray(wind, float)
    shape = (wind.size, delta.size)
    parts: list[np.ndarray] = [np.empty(shape) for _ in range(4)]
    for start in range(0, wind.size, rows_per_block):
        rows = slice(start, start + rows_per_block)
        values = point_stability(params, delta[None, :], wind[rows, None])
        for part, value in zip(parts, values):
            part[rows] = value
        if progress:
            progress(min(1.0, (start + rows_per_block) / wind.size))
    return StabilityMap(delta, wind, *parts)


def minimum_wind_curve(
    params: KiteParams, delta: Any, w_max: float = 40.0, tol: float = 1e-6
) -> np.ndarray:
    """Line A: the lowest wind (m/s) at which P exists, for each bridle angle (rad).

    The same bisection as :func:`kite_ros.model.minimum_wind`, for all δ together.

    Returns
    -------
    numpy.ndarray
        Shape of ``delta``; NaN where even ``w_max`` does not hold the kite up.

    """
    delta = np.asarray(delta, float)
    holds_max = np.isfinite(useful_equilibria(params, delta, w_max)[0])
    lo, hi = np.zeros_like(delta), np.full_like(delta, w_max)
    while np.max(hi - lo) > tol:
        mid = 0.5 * (lo + hi)
        holds = np.isfinite(useful_equilibria(params, delta, mid)[0])
        lo, hi = np.where(holds, lo, mid), np.where(holds, mid, hi)
    return np.where(holds_max, hi, np.nan)


def _refine(
    params: KiteParams, start: np.ndarray, end: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Bisect the sign change of the largest real part on segments start → end in (δ, W0).

    ``start`` and ``end`` are (N, 2) arrays of (δ rad, W0 m/s) whose abscissae differ in sign.
    Returns the points (N, 2), the frequency there (rad/s) and whether P is continuous across
    (the pitch on both sides of the final bracket within :data:`_CONTINUITY`).
    """
    lo, hi = np.array(start, float), np.array(end, float)
    f_lo = point_stability(params, lo[:, 0], lo[:, 1])[0]
    for _ in range(_BISECTIONS):
        mid = 0.5 * (lo + hi)
        f_mid = point_stability(params, mid[:, 0], mid[:, 1])[0]
        left = (np.sign(f_mid) != np.sign(f_lo))[:, None]
        hi, lo = np.where(left, mid, hi), np.where(left, lo, mid)
        f_lo = np.where(left[:, 0], f_lo, f_mid)
    _, _, theta_lo, _ = point_stability(params, lo[:, 0], lo[:, 1])
    _, frequency, theta_hi, _ = point_stability(params, hi[:, 0], hi[:, 1])
    continuous = np.abs(theta_hi - theta_lo) < _CONTINUITY
    return 0.5 * (lo + hi), frequency, continuous


@dataclass(frozen=True)
class HopfPoint:
    """A Hopf bifurcation of P: a complex pair of eigenvalues on the imaginary axis.

    Attributes
    ----------
    delta, wind
        Bridle angle (rad) and wind (m/s).
    theta, gamma
        The equilibrium there (rad).
    eigenvalue
        The critical eigenvalue ν ≈ iω (1/s), Im > 0.
    eigenvector
        Its eigenvector over (Γ, Γ̇, θ, θ̇), scaled so that the Γ entry is 1.
    unstable_above
        Whether P is unstable on the larger-δ side (for points found along δ) or the larger-W0
        side (along W0).

    """

    delta: float
    wind: float
    theta: float
    gamma: float
    eigenvalue: complex
    eigenvector: np.ndarray
    unstable_above: bool

    @property
    def frequency(self) -> float:
        """ω (rad/s)."""
        return abs(self.eigenvalue.imag)

    @property
    def period(self) -> float:
        """2π/ω (s): the period of the orbits born here."""
        return 2.0 * math.pi / self.frequency

    @property
    def state(self) -> np.ndarray:
        """The fixed point (Γ, 0, θ, 0)."""
        return np.array([self.gamma, 0.0, self.theta, 0.0])


def _hopf_point(
    params: KiteParams, delta: float, wind: float, unstable_above: bool
) -> HopfPoint:
    _, _, theta, gamma = (float(v) for v in point_stability(params, delta, wind))
    matrix = jacobian(params, np.array([gamma, 0.0, theta, 0.0]), Bridle(delta, params.r), wind)
    values, vectors = np.linalg.eig(matrix)
    upper = np.flatnonzero(values.imag > 0)
    k = upper[np.argmin(np.abs(values[upper].real))]
    vector = vectors[:, k] / vectors[0, k]
    return HopfPoint(delta, wind, theta, gamma, complex(values[k]), vector, unstable_above)


def hopf_points(
    params: KiteParams, wind: float, delta_grid: np.ndarray
) -> tuple[list[HopfPoint], np.ndarray]:
    """Hopf points of P along δ at a fixed wind.

    Parameters
    ----------
    params
        Kite parameters.
    wind
        Wind speed W0 (m/s).
    delta_grid
        Bridle angles (rad) scanned for sign changes of the largest real part, increasing.

    Returns
    -------
    points : list of HopfPoint
        In increasing δ; sign changes across a jump of P, or of a real eigenvalue, are left out.
    abscissa : numpy.ndarray
        The largest real part (1/s) on ``delta_grid`` (NaN where P does not exist).

    """
    delta_grid = np.asarray(delta_grid, float)
    abscissa = point_stability(params, delta_grid, wind)[0]
    change = np.flatnonzero(
        np.isfinite(abscissa[:-1])
        & np.isfinite(abscissa[1:])
        & (np.sign(abscissa[:-1]) != np.sign(abscissa[1:]))
    )
    if change.size == 0:
        return [], abscissa
    start = np.column_stack([delta_grid[change], np.full(change.size, wind)])
    end = np.column_stack([delta_grid[change + 1], np.full(change.size, wind)])
    points, frequency, continuous = _refine(params, start, end)
    found = []
    for k, i in enumerate(change):
        if continuous[k] and frequency[k] > 0:
            found.append(_hopf_point(params, points[k, 0], wind, bool(abscissa[i + 1] > 0)))
    return found, abscissa


@dataclass(frozen=True)
class HopfCurve:
    """Line B: the (δ, W0) where P changes stability, as traced polylines.

    Attributes
    ----------
    segments
        List of (N, 3) arrays of (δ rad, W0 m/s, ω rad/s), each refined to the sign change; a
        polyline is cut where P jumps between branches (no Hopf point there).

    """

    segments: list[np.ndarray]

    def rows(self) -> list[dict[str, float]]:
        """CSV rows, one per traced point, with the segment number."""
        return [
            {
                "segment": k,
                "delta_deg": math.degrees(p[0]),
                "wind_m_s": float(p[1]),
                "frequency_rad_s": float(p[2]),
            }
            for k, segment in enumerate(self.segments)
            for p in segment
        ]


def hopf_curve(params: KiteParams, stability: StabilityMap) -> HopfCurve:
    """Trace line B through a :class:`StabilityMap`, refining every vertex on its grid edge.

    The zero level of the largest real part is first drawn by marching squares on the grid
    (contourpy); each vertex lies on a grid edge, along δ or along W0, and is bisected there to the
    exact sign change with the full model.
    """
    z = np.ma.masked_invalid(stability.abscissa)
    lines = contourpy.contour_generator(stability.delta, stability.wind, z).lines(0.0)
    segments = []
    for line in lines:
        line = np.asarray(line)
        # A vertex on an edge along δ sits exactly at a grid wind, one along W0 at a grid δ.
        k_w = np.clip(np.searchsorted(stability.wind, line[:, 1]), 1, stability.wind.size - 1)
        k_d = np.clip(np.searchsorted(stability.delta, line[:, 0]), 1, stability.delta.size - 1)
        near_w = np.argmin(
            np.abs(stability.wind[[k_w - 1, k_w]] - line[:, 1]), axis=0
        )
        on_wind_row = np.isclose(stability.wind[k_w - 1 + near_w], line[:, 1], rtol=0, atol=1e-9)
        w_row = stability.wind[k_w - 1 + near_w]
        start = np.where(
            on_wind_row[:, None],
            np.column_stack([stability.delta[k_d - 1], w_row]),
            np.column_stack([line[:, 0], stability.wind[k_w - 1]]),
        )
        end = np.where(
            on_wind_row[:, None],
            np.column_stack([stability.delta[k_d], w_row]),
            np.column_stack([line[:, 0], stability.wind[k_w]]),
        )
        points, frequency, continuous = _refine(params, start, end)
        ok = continuous & (frequency > 0)
        # Cut the polyline where P jumps: keep runs of consecutive good vertices.
        edges = np.flatnonzero(np.diff(np.concatenate([[0], ok.astype(int), [0]])))
        for a, b in zip(edges[::2], edges[1::2]):
            if b - a >= 2:
                segments.append(np.column_stack([points[a:b], frequency[a:b]]))
    return HopfCurve(segments)
