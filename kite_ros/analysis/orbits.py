"""Periodic orbits of the kite, their stability and their continuation in δ (Figs. 9 and 10).

Method
------
A periodic orbit of period T at bridle angle δ is found by *multiple shooting*: K states x_k at
the times kT/K are unknowns, along with T (and δ when continuing), and Newton's method drives

    φ(x_k; T/K, δ) − x_{k+1} = 0   (k = 0 … K−1, x_K ≡ x_0),        Γ̇(x_0) = 0,

to zero, where φ is the flow of :func:`kite_ros.model.state_derivative` over one segment and the
second equation (the phase condition) starts the orbit at a turning point of the line. The K
segments are integrated together: every segment, and every finite-difference perturbation of its
start, of T and of δ that the Newton matrix needs, is one column of a single array advanced by the
model's vectorised :func:`kite_ros.model.rk4_step` (fixed step, T/(K·n) each, so the discrete flow
is a smooth function of T). The monodromy matrix is the product of the K segment Jacobians; its
eigenvalues are the Floquet multipliers, one of which is 1 (the flow along the orbit) — a check
on the accuracy that the tests hold.

Branches are continued in δ by pseudo-arclength from a Hopf point (the first step leaves the
equilibrium along the critical eigenvector), with step control. Along a branch the module marks
changes of stability, cyclic folds (δ turns back, a multiplier passes +1), period doublings and
torus bifurcations, and the end: the orbit reaching Γ = 90° (the model is invalid beyond), the
orbit shrinking back onto the equilibrium at another Hopf point, or the δ range. As in the paper
(section 5), continuation uses the continuous aerodynamics of eq. 26 (:class:`kite_ros.aero.
LinearAero`), and each orbit records its largest angle of attack so that the caller can check it
against the stall angle of the real kite: where α_max passes α_s the branch stops being a solution
of the kite with stall.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from kite_ros.analysis.stability_map import HopfPoint
from kite_ros.model import Bridle, KiteParams, airflow, rk4_step
from kite_ros.model.scalar_math import SCALAR

__all__ = [
    "BranchEvent",
    "OrbitBranch",
    "PeriodicOrbit",
    "Shooting",
    "continue_from_hopf",
    "orbit_at",
]

_FD_STATE = 1e-6  # rad or rad/s: finite-difference step on the segment starts
_FD_DELTA = 1e-6  # rad
_FD_PERIOD = 1e-6  # relative step on T
_COLUMNS = 13  # per segment: base, ±4 states, ±δ, ±T


@dataclass(frozen=True)
class PeriodicOrbit:
    """A periodic solution of the kite with a fixed bridle.

    Attributes
    ----------
    delta, wind
        Bridle angle (rad) and wind (m/s).
    period
        T (s).
    nodes
        The shooting states (K, 4) at t = kT/K; node 0 has Γ̇ = 0.
    t, x
        Dense orbit over one period: times (M,) in s and states (M, 4).
    multipliers
        Floquet multipliers (4,), complex, in decreasing modulus.
    alpha
        Angle of attack along the dense orbit (rad), shape (M,).

    """

    delta: float
    wind: float
    period: float
    nodes: np.ndarray
    t: np.ndarray
    x: np.ndarray
    multipliers: np.ndarray
    alpha: np.ndarray

    @property
    def gamma_max(self) -> float:
        """Largest line angle Γ on the orbit (rad)."""
        return float(self.x[:, 0].max())

    @property
    def gamma_min(self) -> float:
        """Smallest line angle on the orbit (rad)."""
        return float(self.x[:, 0].min())

    @property
    def amplitude(self) -> float:
        """Half the peak-to-peak swing of Γ (rad)."""
        return 0.5 * (self.gamma_max - self.gamma_min)

    @property
    def alpha_max(self) -> float:
        """Largest |α| on the orbit (rad)."""
        return float(np.abs(self.alpha).max())

    @property
    def trivial_multiplier(self) -> complex:
        """The multiplier closest to 1 (the phase direction): 1 for an exact orbit."""
        return complex(self.multipliers[np.argmin(np.abs(self.multipliers - 1.0))])

    @property
    def nontrivial_multipliers(self) -> np.ndarray:
        """The other three multipliers."""
        k = int(np.argmin(np.abs(self.multipliers - 1.0)))
        return np.delete(self.multipliers, k)

    @property
    def stable(self) -> bool:
        """Orbitally stable: every nontrivial multiplier inside the unit circle."""
        return bool(np.all(np.abs(self.nontrivial_multipliers) < 1.0))

    @property
    def unstable_count(self) -> int:
        """Number of multipliers outside the unit circle."""
        return int(np.sum(np.abs(self.nontrivial_multipliers) > 1.0))


class Shooting:
    """Multiple shooting for periodic orbits of one kite at one wind.

    Parameters
    ----------
    params
        Kite parameters; the paper's continuation uses the continuous aerodynamics (eq. 26).
    wind
        Wind speed W0 (m/s).
    segments
        K, the number of shooting segments.
    steps_per_segment
        RK4 steps in each segment (step T/(K·n)).
    batch
        Integrate all columns as one numpy array (the fast path) or one by one with plain floats
        (the reference the benchmark and the tests compare with).

    """

    def __init__(
        self,
        params: KiteParams,
        wind: float,
        segments: int = 40,
        steps_per_segment: int = 20,
        batch: bool = True,
    ) -> None:
        self.params = params
        self.wind = float(wind)
        self.segments = int(segments)
        self.steps = int(steps_per_segment)
        self.batch = batch

    def _integrate(
        self, x0: np.ndarray, duration: np.ndarray, delta: np.ndarray, keep: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Advance columns x0 (4, N) by ``duration`` (N,) s at bridle angles ``delta`` (N,).

        Returns the ends (4, N) and the path of the columns ``keep`` (n+1, 4, len(keep)).
        """
        # rk4_step's arithmetic broadcasts, so each column may have its own step (its own T).
        dt: Any = duration / self.steps
        winds = (self.wind, self.wind, self.wind)
        path = np.empty((self.steps + 1, 4, keep.size))
        path[0] = x0[:, keep]
        if self.batch:
            bridle = Bridle(delta, self.params.r)
            x: Any = tuple(x0)
            # A wild Newton iterate may overflow; it then fails the convergence test.
            with np.errstate(over="ignore", invalid="ignore"):
                for i in range(self.steps):
                    x = rk4_step(self.params, x, dt, (bridle, bridle, bridle), winds, np)
                    path[i + 1] = np.array([c[keep] for c in x])
            return np.array(x), path
        ends = np.empty_like(x0)
        where = {int(c): j for j, c in enumerate(keep)}
        for c in range(x0.shape[1]):
            bridle = Bridle(float(delta[c]), self.params.r)
            state: Any = tuple(float(v) for v in x0[:, c])
            h = float(dt[c])
            for i in range(self.steps):
                state = rk4_step(self.params, state, h, (bridle, bridle, bridle), winds, SCALAR)
                if c in where:
                    path[i + 1, :, where[c]] = state
            ends[:, c] = state
        return ends, path

    def flow(
        self, nodes: np.ndarray, period: float, delta: float
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Segment ends and their derivatives.

        Parameters
        ----------
        nodes
            Segment starts (K, 4).
        period
            T (s); each segment lasts T/K.
        delta
            Bridle angle (rad).

        Returns
        -------
        ends : (K, 4)
            φ(x_k).
        d_state : (K, 4, 4)
            ∂φ(x_k)/∂x_k.
        d_period : (K, 4)
            ∂φ(x_k)/∂T.
        d_delta : (K, 4)
            ∂φ(x_k)/∂δ.
        path : (K, n+1, 4)
            The states along each segment.

        """
        k = self.segments
        x0 = np.repeat(nodes.T[:, :, None], _COLUMNS, axis=2)  # (4, K, 13)
        for j in range(4):
            x0[j, :, 1 + j] += _FD_STATE
            x0[j, :, 5 + j] -= _FD_STATE
        deltas = np.full((k, _COLUMNS), float(delta))
        deltas[:, 9] += _FD_DELTA
        deltas[:, 10] -= _FD_DELTA
        h_period = _FD_PERIOD * period
        periods = np.full((k, _COLUMNS), float(period))
        periods[:, 11] += h_period
        periods[:, 12] -= h_period
        base = np.arange(k) * _COLUMNS
        ends, path = self._integrate(
            x0.reshape(4, -1), periods.reshape(-1) / k, deltas.reshape(-1), base
        )
        ends = ends.reshape(4, k, _COLUMNS)
        d_state = (ends[:, :, 1:5] - ends[:, :, 5:9]) / (2 * _FD_STATE)  # (4, K, 4)
        d_delta = (ends[:, :, 9] - ends[:, :, 10]) / (2 * _FD_DELTA)
        d_period = (ends[:, :, 11] - ends[:, :, 12]) / (2 * h_period)
        return (
            ends[:, :, 0].T,
            np.moveaxis(d_state, 1, 0),
            d_period.T,
            d_delta.T,
            np.moveaxis(path, 2, 0),
        )

    def residual(
        self, nodes: np.ndarray, period: float, delta: float
    ) -> tuple[np.ndarray, np.ndarray, tuple[np.ndarray, np.ndarray]]:
        """Shooting residual (4K+1,) and its Jacobian (4K+1, 4K+2) in (nodes, T, δ).

        Also returns (segment Jacobians (K, 4, 4), paths) for the multipliers and the orbit.
        """
        k = self.segments
        ends, d_state, d_period, d_delta, path = self.flow(nodes, period, delta)
        n = 4 * k
        residual = np.empty(n + 1)
        residual[:n] = (ends - np.roll(nodes, -1, axis=0)).reshape(-1)
        residual[n] = nodes[0, 1]
        matrix = np.zeros((n + 1, n + 2))
        for s in range(k):
            rows = slice(4 * s, 4 * s + 4)
            matrix[rows, 4 * s : 4 * s + 4] = d_state[s]
            nxt = (s + 1) % k
            matrix[rows, 4 * nxt : 4 * nxt + 4] -= np.eye(4)
            matrix[rows, n] = d_period[s]
            matrix[rows, n + 1] = d_delta[s]
        matrix[n, 1] = 1.0
        return residual, matrix, (d_state, path)

    def orbit(
        self,
        nodes: np.ndarray,
        period: float,
        delta: float,
        d_state: np.ndarray,
        path: np.ndarray,
    ) -> PeriodicOrbit:
        """Assemble a :class:`PeriodicOrbit` from a converged shooting solution."""
        monodromy = np.eye(4)
        for a in d_state:
            monodromy = a @ monodromy
        multipliers = np.linalg.eigvals(monodromy)
        multipliers = multipliers[np.argsort(-np.abs(multipliers))]
        n = self.steps
        x = np.concatenate([path[:, :n, :].reshape(-1, 4), path[-1:, n, :]])
        t = np.arange(x.shape[0]) * (period / (self.segments * n))
        bridle = Bridle(delta, self.params.r)
        _, alpha = airflow(self.params, x.T, bridle, self.wind)
        return PeriodicOrbit(
            delta=float(delta),
            wind=self.wind,
            period=float(period),
            nodes=nodes.copy(),
            t=t,
            x=x,
            multipliers=multipliers,
            alpha=np.asarray(alpha),
        )


@dataclass(frozen=True)
class BranchEvent:
    """Something that happens along a branch of periodic orbits.

    Attributes
    ----------
    kind
        ``'stability'`` (multipliers leave or enter the unit circle), ``'fold'`` (cyclic fold:
        δ turns back, a multiplier passes +1), ``'period-doubling'`` (a multiplier passes −1),
        ``'torus'`` (a complex pair crosses the unit circle), ``'stall'`` (α_max reaches the
        stall angle of the kite), ``'zenith'`` (Γ_max reaches 90°), ``'hopf'`` (the orbit has
        shrunk onto the equilibrium again).
    index
        Index of the first orbit of the branch past the event.
    delta, gamma_max, period
        Where it happens: bridle angle (rad), Γ_max (rad), period (s), interpolated between the
        two orbits that bracket it.

    """

    kind: str
    index: int
    delta: float
    gamma_max: float
    period: float


@dataclass
class OrbitBranch:
    """A branch of periodic orbits born at a Hopf point.

    Attributes
    ----------
    hopf
        The Hopf point it starts from.
    orbits
        The orbits in continuation order.
    events
        Bifurcations and the end of the branch, in order.
    ended_by
        Why the continuation stopped: ``'zenith'``, ``'stall'``, ``'hopf'``, ``'range'``,
        ``'steps'``, ``'period'`` or ``'failed'``.
    stall_angle
        α_s of the kite with stall (rad), against which α_max is checked.
    segments, steps_per_segment
        The shooting discretisation of the orbits.
    newton_iterations
        Newton iterations spent on the branch (each one integration of every segment).

    """

    hopf: HopfPoint
    orbits: list[PeriodicOrbit] = field(default_factory=list)
    events: list[BranchEvent] = field(default_factory=list)
    ended_by: str = ""
    stall_angle: float = math.inf
    segments: int = 40
    steps_per_segment: int = 20
    newton_iterations: int = 0

    @property
    def criticality(self) -> str:
        """``'supercritical'`` if the orbits born at the Hopf point are stable, else subcritical."""
        return "supercritical" if self.orbits and self.orbits[0].stable else "subcritical"

    @property
    def valid(self) -> np.ndarray:
        """Orbits below stall up to the first stall (the part that is a solution with stall)."""
        ok = np.array([o.alpha_max < self.stall_angle for o in self.orbits], dtype=bool)
        return np.cumprod(ok).astype(bool)

    def rows(self) -> list[dict[str, float]]:
        """CSV rows, one per orbit (angles in degrees)."""
        valid = self.valid
        rows = []
        for i, o in enumerate(self.orbits):
            mags = np.abs(o.nontrivial_multipliers)
            rows.append(
                {
                    "delta_deg": math.degrees(o.delta),
                    "wind_m_s": o.wind,
                    "period_s": o.period,
                    "gamma_max_deg": math.degrees(o.gamma_max),
                    "gamma_min_deg": math.degrees(o.gamma_min),
                    "alpha_max_deg": math.degrees(o.alpha_max),
                    "below_stall": int(valid[i]),
                    "stable": int(o.stable),
                    "trivial_multiplier_error": abs(o.trivial_multiplier - 1.0),
                    "multiplier_1_abs": float(mags[0]),
                    "multiplier_1_re": float(o.nontrivial_multipliers[0].real),
                    "multiplier_1_im": float(o.nontrivial_multipliers[0].imag),
                    "multiplier_2_abs": float(mags[1]),
                    "multiplier_3_abs": float(mags[2]),
                }
            )
        return rows


def _scale(segments: int, period: float) -> np.ndarray:
    """Weights of the pseudo-arclength norm: node states by 1/√K, T relative, δ in rad."""
    return np.concatenate([np.full(4 * segments, 1 / math.sqrt(segments)), [1 / period, 1.0]])


def _split(z: np.ndarray, segments: int) -> tuple[np.ndarray, float, float]:
    return z[: 4 * segments].reshape(segments, 4), float(z[-2]), float(z[-1])


def _interp(a: float, b: float, fa: float, fb: float) -> float:
    """Where the linear interpolant between (a, fa) and (b, fb) crosses zero, as a fraction."""
    return 0.0 if fa == fb else min(1.0, max(0.0, fa / (fa - fb)))


def continue_from_hopf(
    params: KiteParams,
    hopf: HopfPoint,
    *,
    delta_range: tuple[float, float] = (math.radians(20.0), math.radians(89.0)),
    stall_angle: float = math.inf,
    segments: int = 40,
    steps_per_segment: int = 20,
    first_step: float = 0.01,
    max_step: float = 0.04,
    min_step: float = 1e-5,
    max_orbits: int = 400,
    stop_at_stall: bool = True,
    batch: bool = True,
    progress: Callable[[int, PeriodicOrbit], None] | None = None,
) -> OrbitBranch:
    """Continue the branch of periodic orbits that a Hopf point gives birth to.

    Parameters
    ----------
    params
        Kite parameters (continuous aerodynamics, eq. 26, as the paper's section 5).
    hopf
        The Hopf point (from :func:`kite_ros.analysis.stability_map.hopf_points` with the same
        ``params``).
    delta_range
        The continuation stops when δ leaves this range (rad).
    stall_angle
        α_s of the kite with stall (rad), for the ``'stall'`` event and :attr:`OrbitBranch.valid`.
    segments, steps_per_segment
        Shooting discretisation (see :class:`Shooting`).
    first_step, max_step, min_step
        Pseudo-arclength steps in the scaled norm (node states in rad and rad/s averaged over the
        nodes, T relative, δ in rad).
    max_orbits
        Most orbits computed.
    stop_at_stall
        End the branch at the first orbit whose α_max passes ``stall_angle`` (kept, as the end
        point); beyond it the orbits are not solutions of the kite with stall.
    batch
        See :class:`Shooting`.
    progress
        Called with (count, orbit) after each orbit.

    Returns
    -------
    OrbitBranch
        Orbits in order along the branch; ``ended_by`` says why it stopped.

    """
    shooter = Shooting(params, hopf.wind, segments, steps_per_segment, batch)
    k = segments
    n = 4 * k
    period0 = hopf.period
    weights = _scale(k, period0)
    phases = np.exp(1j * hopf.frequency * np.arange(k) * period0 / k)
    direction = np.concatenate([(np.real(hopf.eigenvector[None, :] * phases[:, None])).ravel(),
                                [0.0, 0.0]])
    tangent = weights * direction
    tangent /= np.linalg.norm(tangent)
    z_prev = np.concatenate([np.tile(hopf.state, k), [period0, hopf.delta]])
    branch = OrbitBranch(hopf, [], [], "", stall_angle, segments, steps_per_segment)
    step = first_step
    started = False
    while len(branch.orbits) < max_orbits:
        z = z_prev + step * tangent / weights
        converged = False
        iterations = 0
        while iterations < 8:
            iterations += 1
            nodes, period, delta = _split(z, k)
            residual, matrix, (d_state, path) = shooter.residual(nodes, period, delta)
            arclength = float(np.dot(weights * (z - z_prev), tangent) - step)
            system = np.vstack([matrix, (tangent * weights)[None, :]])
            update = np.linalg.solve(system, -np.append(residual, arclength))
            z = z + update
            branch.newton_iterations += 1
            if not np.all(np.isfinite(z)) or np.linalg.norm(weights * update) > 10 * max_step:
                break
            if np.linalg.norm(weights * update) < 1e-10 and np.max(np.abs(residual)) < 1e-8:
                converged = True
                break
        if not converged:
            step *= 0.5
            if step < min_step:
                branch.ended_by = "failed"
                break
            continue
        nodes, period, delta = _split(z, k)
        orbit = shooter.orbit(nodes, period, delta, d_state, path)
        # New tangent: null vector of the shooting Jacobian, oriented along the old one.
        system = np.vstack([matrix / weights[None, :], tangent[None, :]])
        new_tangent = np.linalg.solve(system, np.append(np.zeros(n + 1), 1.0))
        new_tangent /= np.linalg.norm(new_tangent)
        if started and orbit.amplitude < 0.5 * branch.orbits[0].amplitude:
            # Shrunk back onto the equilibrium: another Hopf point. The orbit is not kept, as a
            # step this close to the trivial solution may have passed through zero amplitude.
            branch.ended_by = "hopf"
            branch.events.append(
                BranchEvent("hopf", len(branch.orbits), orbit.delta, orbit.gamma_max, orbit.period)
            )
            break
        _mark(branch, orbit, new_tangent, tangent)
        branch.orbits.append(orbit)
        started = True
        if progress:
            progress(len(branch.orbits), orbit)
        tangent, z_prev = new_tangent, z
        step = min(max_step, step * (1.3 if iterations <= 3 else 0.8 if iterations >= 6 else 1.0))
        if orbit.gamma_max >= math.pi / 2:
            branch.ended_by = "zenith"
            break
        if stop_at_stall and orbit.alpha_max >= stall_angle:
            branch.ended_by = "stall"
            break
        if not delta_range[0] <= orbit.delta <= delta_range[1]:
            branch.ended_by = "range"
            break
        if orbit.period > 20 * period0:
            branch.ended_by = "period"
            break
    else:
        branch.ended_by = "steps"
    return branch


def _mark(
    branch: OrbitBranch, orbit: PeriodicOrbit, tangent: np.ndarray, old_tangent: np.ndarray
) -> None:
    """Record the events between the last orbit of ``branch`` and ``orbit``."""
    if not branch.orbits:
        return
    prev = branch.orbits[-1]
    index = len(branch.orbits)

    def event(kind: str, fraction: float) -> None:
        branch.events.append(
            BranchEvent(
                kind,
                index,
                float(prev.delta + fraction * (orbit.delta - prev.delta)),
                float(prev.gamma_max + fraction * (orbit.gamma_max - prev.gamma_max)),
                float(prev.period + fraction * (orbit.period - prev.period)),
            )
        )

    if tangent[-1] * old_tangent[-1] < 0:
        event("fold", _interp(0, 1, old_tangent[-1], tangent[-1]))
    if prev.unstable_count != orbit.unstable_count:
        a, b = (np.abs(o.nontrivial_multipliers).max() - 1 for o in (prev, orbit))
        event("stability", _interp(0, 1, a, b))
        was = prev.nontrivial_multipliers[np.argmax(np.abs(prev.nontrivial_multipliers))]
        now = orbit.nontrivial_multipliers[np.argmax(np.abs(orbit.nontrivial_multipliers))]
        if abs(was.imag) > 1e-9 and abs(now.imag) > 1e-9:
            event("torus", _interp(0, 1, a, b))
        elif was.real < 0 and now.real < 0:
            event("period-doubling", _interp(0, 1, a, b))
    for kind, a, b in (
        ("stall", prev.alpha_max - branch.stall_angle, orbit.alpha_max - branch.stall_angle),
        ("zenith", prev.gamma_max - math.pi / 2, orbit.gamma_max - math.pi / 2),
    ):
        if a < 0 <= b:
            event(kind, _interp(0, 1, a, b))


def orbit_at(params: KiteParams, branch: OrbitBranch, delta: float) -> PeriodicOrbit:
    """The orbit of ``branch`` at bridle angle ``delta`` (rad), by Newton with δ held fixed.

    The first pair of consecutive orbits of the branch that brackets δ gives the initial guess.
    Raises ``ValueError`` if the branch does not reach δ.
    """
    orbits = branch.orbits
    for a, b in itertools.pairwise(orbits):
        if (a.delta - delta) * (b.delta - delta) <= 0:
            break
    else:
        raise ValueError(f"the branch does not reach delta = {math.degrees(delta):.6g}°")
    fraction = _interp(0, 1, a.delta - delta, b.delta - delta)
    nodes = a.nodes + fraction * (b.nodes - a.nodes)
    period = a.period + fraction * (b.period - a.period)
    segments = branch.segments
    shooter = Shooting(params, branch.hopf.wind, segments, branch.steps_per_segment)
    n = 4 * segments
    for _ in range(12):
        residual, matrix, (d_state, path) = shooter.residual(nodes, period, delta)
        update = np.linalg.solve(matrix[:, : n + 1], -residual)
        nodes = nodes + update[:n].reshape(segments, 4)
        period += float(update[n])
        if np.max(np.abs(update)) < 1e-11 and np.max(np.abs(residual)) < 1e-9:
            return shooter.orbit(nodes, period, delta, d_state, path)
    raise ValueError(f"no convergence to the orbit at delta = {math.degrees(delta):.6g}°")
