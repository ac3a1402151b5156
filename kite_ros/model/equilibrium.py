"""Equilibrium states of the kite with a fixed bridle (the paper's section 3, eqs. 23–25).

With δ̇ = ṙ = 0 and the kite at rest, the θ equation gives the pitch (eq. 23) and the Γ equation
then gives the line angle (eq. 24):

    cos(δ − θ) + β (σ − cos δ) C_N(θ) = 0,          tan Γ = (β C_N cos θ − 1) / (β C_N sin θ),

with β = ρ A W0² / (2 m g) and σ = x_cp(θ)/r (at rest α = θ). There can be none, one or three
solutions; the useful one (the paper's point P) is the one below stall.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.optimize import brentq, minimize_scalar

from kite_ros.model.checks import check_delta, check_line_angle, check_wind
from kite_ros.model.dynamics import Bridle, com_position
from kite_ros.model.memo import memoized
from kite_ros.model.params import KiteParams
from kite_ros.model.scalar_math import SCALAR, scalar_kernel

__all__ = [
    "Equilibrium",
    "bridle_for_pitch",
    "equilibria",
    "grid_roots",
    "line_angle",
    "line_angle_pitches",
    "load_factor",
    "lowest_wind_for_line_angle",
    "minimum_wind",
    "pitch_balance",
    "pitch_for_line_angle",
    "useful_equilibrium",
]

# Pitch angles searched for solutions of eq. 23 (rad). A grid this fine brackets every root of
# the flat-plate model (its roots are > 1° apart); each bracket is then refined by Brent's method.
_THETA_GRID = np.linspace(-math.pi / 2 + 1e-6, math.pi / 2 - 1e-6, 3601)
_ROOT_TOL = 1e-12


@dataclass(frozen=True)
class Equilibrium:
    """A fixed point of the kite.

    Attributes
    ----------
    theta
        Pitch θ (rad).
    gamma
        Line angle Γ (rad).
    alpha
        Angle of attack (rad); equal to θ at rest.
    altitude
        Height of the centre of mass above the ground (m).
    stalled
        Whether α is past the stall angle.
    delta, r, wind
        The bridle angle (rad), bridle length (m) and wind (m/s) it belongs to.

    """

    theta: float
    gamma: float
    alpha: float
    altitude: float
    stalled: bool
    delta: float
    r: float
    wind: float

    @property
    def state(self) -> np.ndarray:
        """The state vector (Γ, Γ̇, θ, θ̇) of this fixed point."""
        return np.array([self.gamma, 0.0, self.theta, 0.0])


def _single(value: Any) -> tuple[Any]:
    return (value,)


def load_factor(params: KiteParams, wind: Any) -> Any:
    """β = ρ A W0² / (2 m g): dynamic-pressure force per unit C_N over the weight (eq. 25)."""
    return params.rho * params.A * np.square(wind) / (2.0 * params.m * params.g)


def pitch_balance(
    params: KiteParams, theta: Any, delta: Any, wind: Any, r: Any = None, xp: Any = np
) -> Any:
    """Residual of eq. 23 (dimensionless): zero at an equilibrium pitch θ (rad)."""
    r = params.r if r is None else r
    if xp is SCALAR:  # this function traced into straight-line code (scalar_kernel)
        kernel = scalar_kernel(pitch_balance, params, ("float", "float", "float", "float"),
                               True, _single)
        if kernel is not None:
            return kernel(theta, delta, wind, r)[0]
    cn, xcop_over_c = params.aero.coefficients(theta, xp)
    sigma = (params.x_com - params.c * xcop_over_c) / r
    return xp.cos(delta - theta) + load_factor(params, wind) * (sigma - xp.cos(delta)) * cn


def line_angle(params: KiteParams, theta: Any, wind: Any, xp: Any = np) -> Any:
    """Line angle Γ (rad) of eq. 24 at pitch θ; its quadrant follows the line's pull.

    Γ lies in (−90°, 90°) when the line is in traction (β C_N sin θ > 0), outside otherwise.
    """
    if xp is SCALAR:  # traced, as pitch_balance
        kernel = scalar_kernel(line_angle, params, ("float", "float"), True, _single)
        if kernel is not None:
            return kernel(theta, wind)[0]
    force = load_factor(params, wind) * params.aero.coefficients(theta, xp)[0]
    return xp.arctan2(force * xp.cos(theta) - 1.0, force * xp.sin(theta))


def _make(params: KiteParams, theta: float, delta: float, r: float, wind: float) -> Equilibrium:
    gamma = float(line_angle(params, theta, wind))
    _, altitude = com_position(params, (gamma, 0.0, theta, 0.0), Bridle(delta, r))
    return Equilibrium(
        theta=theta,
        gamma=gamma,
        alpha=theta,
        altitude=float(altitude),
        stalled=abs(theta) > params.alpha_stall,
        delta=delta,
        r=r,
        wind=wind,
    )


def grid_roots(function: Any, grid: np.ndarray, scalar: Any = None) -> list[float]:
    """Roots of a scalar function bracketed on a grid, refined; jumps across a stall are not.

    ``scalar``: the same function on one float (its model calls with ``xp=SCALAR``), for the
    refinement and the check; numpy's overhead on 0-d values was two thirds of a root's cost.
    """
    return list(iter_roots(function, grid, scalar))


def iter_roots(function: Any, grid: np.ndarray, scalar: Any = None) -> Iterator[float]:
    """:func:`grid_roots` one at a time, lowest first: a caller that takes one refines no more."""
    at = scalar or (lambda s: float(function(s)))
    values = function(grid)
    for i in np.flatnonzero(np.sign(values[:-1]) * np.sign(values[1:]) <= 0):
        a, b = grid[i], grid[i + 1]
        if values[i] == 0.0:
            root = float(a)
        elif values[i + 1] == 0.0:
            continue  # found as the next bracket's left end
        else:
            root = brentq(at, a, b, xtol=_ROOT_TOL)
        scale = max(1.0, float(np.max(np.abs(values[i : i + 2]))))
        if abs(float(at(root))) < 1e-9 * scale:
            yield root


def equilibria(
    params: KiteParams, delta: float, wind: float, r: float | None = None
) -> list[Equilibrium]:
    """All equilibria of eqs. 23–24 with the kite airborne, sorted by pitch.

    Parameters
    ----------
    params
        Kite parameters.
    delta
        Bridle angle δ (rad).
    wind
        Wind speed W0 (m/s).
    r
        Bridle length (m); defaults to ``params.r``.

    Returns
    -------
    list of Equilibrium
        Empty when the wind cannot hold the kite up (no solution with the line in traction and
        0 < Γ < 90°), otherwise one or three solutions (possibly two at a fold).

    """
    return list(_airborne(params, delta, wind, r))


@functools.lru_cache(maxsize=16)
def _theta_grid(alpha_stall: float) -> np.ndarray:
    """:data:`_THETA_GRID`, with grid points on ±α_s for a stalling model (built once)."""
    if alpha_stall >= math.pi / 2:
        return _THETA_GRID
    # Grid points on ±α_s keep a root just below stall out of the bracket of the stall jump.
    grid = np.union1d(_THETA_GRID, [-alpha_stall, alpha_stall])
    grid.flags.writeable = False
    return grid


def _airborne(params: KiteParams, delta: float, wind: float,
              r: float | None) -> Iterator[Equilibrium]:
    """:func:`equilibria` one at a time, by pitch: :func:`useful_equilibrium` takes the first."""
    delta = float(check_delta(delta))
    wind = float(check_wind(wind))
    r = params.r if r is None else float(r)
    for theta in iter_roots(lambda th: pitch_balance(params, th, delta, wind, r),
                            _theta_grid(params.alpha_stall),
                            lambda th: pitch_balance(params, th, delta, wind, r, SCALAR)):
        eq = _make(params, theta, delta, r, wind)
        if 0.0 < eq.gamma < math.pi / 2:
            yield eq


@memoized(maxsize=1024)
def useful_equilibrium(
    params: KiteParams, delta: float, wind: float, r: float | None = None
) -> Equilibrium:
    """The paper's point P: the airborne equilibrium of lowest pitch below stall.

    Raises
    ------
    ValueError
        If there is none at this δ and W0 (the wind is too low, or every solution is stalled).

    """
    for eq in _airborne(params, delta, wind, r):
        if not eq.stalled:
            return eq
    raise ValueError(
        f"no unstalled equilibrium at delta = {math.degrees(delta):.6g}°, wind = {wind:.6g} m/s"
    )


def minimum_wind(params: KiteParams, delta: float, w_max: float = 40.0, tol: float = 1e-6) -> float:
    """Lowest wind (m/s) at which an unstalled airborne equilibrium exists: Fig. 8's line A.

    Found by bisection on W0 in (0, w_max]; raises ``ValueError`` if even ``w_max`` is not enough.
    """

    def holds(w: float) -> bool:
        return any(not eq.stalled for eq in equilibria(params, delta, w))

    if not holds(w_max):
        raise ValueError(f"no equilibrium up to {w_max} m/s at delta = {math.degrees(delta):.6g}°")
    lo, hi = 0.0, w_max
    while hi - lo > tol:
        mid = 0.5 * (lo + hi)
        lo, hi = (lo, mid) if holds(mid) else (mid, hi)
    return hi


def _unstalled_pitches(params: KiteParams) -> np.ndarray:
    """The 2001 pitches (rad) searched for a line angle: from 0 to the stall or 90°."""
    return np.linspace(1e-6, min(params.alpha_stall, math.pi / 2) - 1e-9, 2001)


def line_angle_pitches(params: KiteParams, gamma: float, wind: float) -> Iterator[float]:
    """The unstalled pitches θ (rad), lowest first, whose equilibrium line angle (eq. 24) is Γ.

    Γ(θ) rises to a maximum and falls again, so a Γ below the top has two pitches: the low one
    the kite flies (the paper's), the high one of the Hopf band near the top of the envelope.
    """
    return iter_roots(lambda th: line_angle(params, th, wind) - gamma, _unstalled_pitches(params),
                      lambda th: line_angle(params, th, wind, SCALAR) - gamma)


def pitch_for_line_angle(params: KiteParams, gamma: float, wind: float) -> float:
    """The unstalled pitch θ (rad) whose equilibrium line angle (eq. 24) is Γ (rad).

    Used by the open-loop control law. Raises ``ValueError`` when no pitch below stall gives Γ.
    """
    wind = float(check_wind(wind))
    check_line_angle(gamma)
    root = next(line_angle_pitches(params, gamma, wind), None)
    if root is None:
        raise ValueError(
            f"no unstalled pitch gives a line angle of {math.degrees(gamma):.6g}° "
            f"at wind = {wind:.6g} m/s"
        )
    # Γ rises with θ up to its maximum, then falls: the low-pitch root is the one the kite flies.
    return root


@memoized(maxsize=64)
def lowest_wind_for_line_angle(params: KiteParams, gamma: float) -> tuple[float, float]:
    """The lowest wind W0 (m/s) at which an unstalled pitch θ gives the line angle Γ, and θ.

    The edge of the winds that hold an altitude, where the two pitches of eq. 24 meet. In
    traction (β C_N sin θ > 0) eq. 24 gives Γ ≥ γ exactly where β C_N(θ) cos(θ + γ) ≥ cos γ;
    β is W0² times :func:`load_factor` at 1 m/s, so the edge is
    W0² = cos γ / (β(1 m/s) · max C_N(θ) cos(θ + γ)) over 0 < θ < min(α_stall, 90°), at the
    maximising θ. Raises ``ValueError`` for Γ outside (0°, 90°) or when no pitch pulls there.
    """
    check_line_angle(gamma)

    def lift(theta: Any) -> Any:
        return params.aero.coefficients(theta)[0] * np.cos(theta + gamma)

    grid = _unstalled_pitches(params)
    values = lift(grid)
    best = int(np.argmax(values))
    if values[best] <= 0.0:
        raise ValueError(f"no unstalled pitch pulls the kite to {math.degrees(gamma):.6g}°")
    # The maximum within the grid cells either side of the best grid point.
    bounds = (grid[max(best - 1, 0)], grid[min(best + 1, grid.size - 1)])
    theta = float(minimize_scalar(lambda th: -float(lift(th)), bounds=bounds, method="bounded",
                                  options={"xatol": 1e-12}).x)
    if float(lift(theta)) < values[best]:  # a kink of a tabulated C_N at the grid point
        theta = float(grid[best])
    return math.sqrt(math.cos(gamma) / (load_factor(params, 1.0) * float(lift(theta)))), theta


def bridle_for_pitch(
    params: KiteParams, theta: float, wind: float, delta_range: tuple[float, float]
) -> float:
    """The bridle angle δ (rad) within ``delta_range`` that makes θ an equilibrium (eq. 23).

    Raises ``ValueError`` when none in the range does.
    """
    lo, hi = delta_range
    grid = np.linspace(lo, hi, 721)
    root = next(iter_roots(lambda d: pitch_balance(params, theta, d, wind), grid,
                           lambda d: pitch_balance(params, theta, d, wind, xp=SCALAR)), None)
    if root is None:
        raise ValueError(
            f"no bridle angle in [{math.degrees(lo):.4g}°, {math.degrees(hi):.4g}°] holds "
            f"pitch {math.degrees(theta):.6g}° at wind = {wind:.6g} m/s"
        )
    return root
