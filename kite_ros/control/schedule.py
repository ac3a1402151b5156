"""Operating points, linear models and gain tables over W0 for the scheduled laws (no ROS).

- :func:`trim`: the bridle (δ, r) that holds Q at the setpoint in a steady wind (model
  inversion); r, if it is a control, takes over when δ comes within a margin of its range.
- :func:`linear_model`: the continuous linearisation of the kite with both servos and the
  integral of the altitude error, from :func:`kite_ros.model.jacobian` and central differences
  of :func:`kite_ros.model.state_derivative` in the bridle's δ, δ̇, δ̈, r, ṙ, r̈.
- :class:`WindTable`: any per-wind quantity on a grid of W0, computed lazily (a row when the
  wind first needs it) and interpolated linearly; off its rows it clamps W0 to the nearest edge
  and says so.
- :class:`GainSchedule`: the table lifecycle ``pid`` and ``lqr`` share: operating points
  followed along W0 from the flight's own (θ, δ), started afresh on ``reset`` and when the
  setpoint changes.
- SI units, radians; the altitude is that of Q, l·sin Γ (m).
"""

from __future__ import annotations

import math
from bisect import bisect_right
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.optimize import brentq, minimize_scalar

from kite_ros.control.law import ActuatorLimits, Measurement, check_setpoint, clamp
from kite_ros.control.open_loop import DELTA_SEARCH
from kite_ros.model import (
    Bridle,
    KiteParams,
    jacobian,
    line_angle,
    load_factor,
    pitch_balance,
    state_derivative,
)
from kite_ros.model.equilibrium import grid_roots, line_angle_pitches
from kite_ros.model.memo import memoized
from kite_ros.model.scalar_math import SCALAR

__all__ = ["DELTA_MARGIN", "ENVELOPE_MARGIN", "WIND_GRID", "GainSchedule", "OperatingPoint",
           "Scheduled", "WindTable", "envelope_capped", "envelope_top", "linear_model",
           "pitch_roots", "reachable_setpoint", "state_names", "trim"]

#: How far inside its (lower, upper) limit (rad) the trim keeps δ when r can take over: at the
#: end of a rising gust, the paper's saturating case, both actuators are then off their limits,
#: with room for the feedback. None at the top: the section-6 kite starts on δ's upper stop
#: (55°), and a margin there would move the bridle at t = 0.
DELTA_MARGIN = (math.radians(2.0), 0.0)
#: The winds (m/s) the gain tables are computed at; the flyable part of it depends on the
#: setpoint. 0.1 m/s apart: the trim's δ changes by about 3° over a step, smoothly.
WIND_GRID = np.round(np.arange(3.0, 16.0 + 1e-9, 0.1), 10)
#: How close (rad) a scheduled law's reference pitch comes to the top of the envelope, the
#: pitch of the highest equilibrium line angle at a wind (:func:`envelope_top`). There ∂Γ/∂θ
#: is zero and changes sign: a law that asks for more altitude than the wind gives pushes the
#: kite over the top, where more δ lowers it, and stalls it (measured in 10 % turbulence). At
#: 0.75° the section-6 setpoint, 1.0° below the top at 7 m/s, is not touched.
ENVELOPE_MARGIN = math.radians(0.75)
_STEP = 1e-6  # relative step of the central differences


@dataclass(frozen=True)
class OperatingPoint:
    """A steady flight holding the setpoint.

    Attributes
    ----------
    wind
        W0 (m/s).
    gamma, theta
        Line angle and pitch (rad).
    delta, r
        Bridle angle (rad) and length (m), within the ranges.
    delta_saturated, r_saturated
        Whether holding the setpoint needs more than that range gives (the point then holds Q
        elsewhere: the kite settles off the setpoint).

    """

    wind: float
    gamma: float
    theta: float
    delta: float
    r: float
    delta_saturated: bool
    r_saturated: bool

    @property
    def state(self) -> np.ndarray:
        """(Γ, Γ̇, θ, θ̇) of the target (rad, rad/s)."""
        return np.array([self.gamma, 0.0, self.theta, 0.0])


def _nearest(roots: list[float], near: float | None, what: str) -> float:
    """The root nearest ``near``; the lowest one (the paper's choice) without a reference."""
    if not roots:
        raise ValueError(what)
    return roots[0] if near is None else min(roots, key=lambda v: abs(v - near))


def pitch_roots(params: KiteParams, gamma: float, wind: float) -> list[float]:
    """The unstalled pitches (rad, ascending) whose equilibrium line angle (eq. 24) is Γ.

    Γ(θ) rises to a maximum and falls again, so a Γ below the top has two pitches: the low one
    the paper's law takes, and the high one of the Hopf band near the top of the envelope
    (:func:`~kite_ros.model.equilibrium.line_angle_pitches`, all of them).
    """
    return list(line_angle_pitches(params, gamma, wind))


def _pitch(params: KiteParams, gamma: float, wind: float, near: float | None) -> float:
    """The :func:`pitch_roots` root nearest ``near`` (the lowest without one)."""
    roots = pitch_roots(params, gamma, wind)
    return _nearest(roots, near, f"no unstalled pitch gives a line angle of "
                    f"{math.degrees(gamma):.6g}° at wind = {wind:.6g} m/s")


def _bridle_angle(params: KiteParams, theta: float, wind: float, r: float,
                  near: float | None) -> float:
    """A bridle angle (rad) that makes θ an equilibrium (eq. 23) with bridle length r."""
    grid = np.linspace(DELTA_SEARCH[0], DELTA_SEARCH[1], 721)
    roots = grid_roots(lambda d: pitch_balance(params, theta, d, wind, r), grid,
                       lambda d: pitch_balance(params, theta, d, wind, r, SCALAR))
    return _nearest(roots, near, f"no bridle angle holds pitch {math.degrees(theta):.6g}° at "
                    f"wind = {wind:.6g} m/s, r = {r:.4g} m")


def _bridle_length(params: KiteParams, theta: float, delta: float, wind: float) -> float:
    """The r (m) that makes θ an equilibrium at δ (eq. 23 solved for r); NaN if none."""
    cn, xcop_over_c = params.aero.coefficients(theta)
    force = float(load_factor(params, wind) * cn)
    arm = params.x_com - params.c * float(xcop_over_c)  # σ·r
    denominator = math.cos(delta) - math.cos(delta - theta) / force if force > 0 else math.nan
    r = arm / denominator if denominator != 0 else math.nan
    return r if 0.0 < r < params.l else math.nan


@memoized(maxsize=4096)
def envelope_top(params: KiteParams, wind: float) -> float:
    """The unstalled pitch (rad) whose equilibrium line angle (eq. 24) is highest at ``wind``."""
    grid = np.linspace(1e-6, min(params.alpha_stall, math.pi / 2) - 1e-9, 2001)
    i = int(np.argmax(line_angle(params, grid, wind)))
    bounds = (float(grid[max(i - 1, 0)]), float(grid[min(i + 1, grid.size - 1)]))
    found = minimize_scalar(lambda th: -float(line_angle(params, th, wind)), bounds=bounds,
                            method="bounded", options={"xatol": 1e-10})
    return float(found.x)


@memoized(maxsize=4096)
def reachable_setpoint(params: KiteParams, setpoint: float, wind: float,
                       theta_near: float | None = None) -> tuple[float, bool]:
    """The altitude of Q (m) a scheduled law aims for at ``wind``, and whether it is lowered.

    ``setpoint``, unless holding it takes the pitch within :data:`ENVELOPE_MARGIN` of the top
    of the envelope, or past it; then the altitude at that margin, on the side of the top the
    kite flies (the low pitches, or the high ones of the Hopf band when ``theta_near``, rad,
    is above the top).
    """
    top = envelope_top(params, wind)
    side = 1.0 if theta_near is not None and theta_near > top else -1.0
    highest = params.l * math.sin(float(line_angle(params, top + side * ENVELOPE_MARGIN, wind)))
    return (setpoint, False) if setpoint <= highest else (highest, True)


@memoized(maxsize=4096)
def trim(params: KiteParams, setpoint: float, wind: float, limits: ActuatorLimits,
         margin: tuple[float, float] = DELTA_MARGIN,
         near: tuple[float, float] | None = None) -> OperatingPoint:
    """The bridle that holds Q at ``setpoint`` (m) in a steady ``wind`` (m/s).

    r stays at ``params.r`` (clamped to its range) while the δ that needs is at least
    ``margin`` (lower, upper; rad) inside ``limits.delta_range``; past that δ stays at the
    margin and r, if a control, moves; past r's range both clamp and say so. Without r the
    margin is not used: δ clamps to its range. Raises ``ValueError`` when no unstalled pitch
    gives the setpoint's line angle at this wind, or no bridle angle holds it.

    ``near`` = (θ, δ) (rad) picks, where eqs. 23–24 have two solutions, the pitch and bridle
    angle nearest those (a branch followed from a flight); ``None`` takes the paper's, the
    lowest. In practice only the pitch has a choice: with the line above the ground
    (0 < Γ < 90°), eq. 23 is increasing in δ over 1–89° and has one root at most there, so
    δ's half of ``near`` is a tie-break that a flyable setpoint never needs
    (``test_mutants_control.py`` shows two close roots on a line below the ground).
    """
    check_setpoint(params, setpoint)
    gamma = math.asin(setpoint / params.l)
    theta_near, delta_near = (None, None) if near is None else near
    theta = _pitch(params, gamma, wind, theta_near)

    lo, hi = limits.delta_range

    def point(delta: float, r: float, r_saturated: bool = False) -> OperatingPoint:
        held, saturated = clamp(delta, (lo, hi))
        return OperatingPoint(wind, gamma, theta, held, r, saturated, r_saturated)

    if limits.r_range is None:
        return point(_bridle_angle(params, theta, wind, params.r, delta_near), params.r)
    r_lo, r_hi = limits.r_range
    r0 = min(max(params.r, r_lo), r_hi)
    free = _bridle_angle(params, theta, wind, r0, delta_near)
    if lo + margin[0] <= free <= hi - margin[1]:
        return point(free, r0)
    delta = min(max(free, lo + margin[0]), hi - margin[1])
    needed = _bridle_length(params, theta, delta, wind)
    if r_lo <= needed <= r_hi:
        return point(delta, needed)
    # A longer bridle needs a larger δ for the same pitch (Table-1-like kites): too little δ
    # calls for the longest r.
    r = r_hi if free < delta else r_lo
    return point(_bridle_angle(params, theta, wind, r, delta_near), r, True)


def state_names(limits: ActuatorLimits) -> tuple[str, ...]:
    """Names of the states of :func:`linear_model`, in order."""
    servo = ("delta", "delta_rate") + (("r", "r_rate") if limits.r_range is not None else ())
    return ("gamma", "gamma_rate", "theta", "theta_rate", *servo, "altitude_error_integral")


def linear_model(params: KiteParams, point: OperatingPoint,
                 limits: ActuatorLimits) -> tuple[np.ndarray, np.ndarray]:
    """Continuous-time (A, B) of the kite, its servos and ∫(Q − setpoint) dt about ``point``.

    The state is :func:`state_names` (Γ, Γ̇, θ, θ̇, δ, δ̇, [r, ṙ,] ∫e), the input the commands
    (δ_cmd[, r_cmd]). Each servo is the linear second-order system of
    :mod:`kite_ros.actuator` (limits left out), so the rheonomic δ̇, δ̈, ṙ, r̈ terms of the kite
    become terms in the servo states and the command.
    """
    bridle = Bridle(point.delta, point.r)
    x = point.state
    servos: list[tuple[str, float, float]] = [
        ("delta", limits.delta_servo.natural_frequency, limits.delta_servo.damping)]
    if limits.r_range is not None:
        servos.append(("r", limits.r_servo.natural_frequency, limits.r_servo.damping))
    n = 4 + 2 * len(servos) + 1
    a = np.zeros((n, n))
    b = np.zeros((n, len(servos)))
    a[:4, :4] = jacobian(params, x, bridle, point.wind)
    for k, (name, omega, zeta) in enumerate(servos):
        d_pos, d_rate, d_accel = (_input_column(params, x, bridle, point.wind, field)
                                  for field in (name, f"{name}_rate", f"{name}_accel"))
        i = 4 + 2 * k
        # ü = ω² (u − pos) − 2 ζ ω u̇, substituted in the kite's ∂f/∂ü column.
        a[:4, i] = d_pos - omega * omega * d_accel
        a[:4, i + 1] = d_rate - 2.0 * zeta * omega * d_accel
        b[:4, k] = omega * omega * d_accel
        a[i, i + 1] = 1.0
        a[i + 1, i], a[i + 1, i + 1] = -omega * omega, -2.0 * zeta * omega
        b[i + 1, k] = omega * omega
    a[n - 1, 0] = params.l * math.cos(point.gamma)  # d/dt ∫e = l cos Γ · ΔΓ
    return a, b


def _input_column(params: KiteParams, x: np.ndarray, bridle: Bridle, wind: float,
                  field: str) -> np.ndarray:
    """∂ẋ/∂(one bridle quantity) (4,) by central differences."""
    value = getattr(bridle, field)
    h = _STEP * max(1.0, abs(value))
    up = np.array(state_derivative(params, x, bridle._replace(**{field: value + h}), wind))
    down = np.array(state_derivative(params, x, bridle._replace(**{field: value - h}), wind))
    return (up - down) / (2.0 * h)


class WindTable:
    """Rows (arrays) along a grid of W0 from a starting wind, computed lazily, interpolated.

    ``build(wind, previous)`` returns the row at ``wind`` given the row of the neighbouring
    grid wind it continues from (``None`` for the first), or raises ``ValueError``: there is no
    row there, and the table ends on that side (a branch of operating points followed across a
    gap would be a guess). The first row is at the grid wind nearest ``start`` that has one
    (nearest first); ``ValueError`` if no grid wind has a row. The others are built, outward
    and in order, when :meth:`at` first needs them, so that a new table costs a row or two, not
    the grid: in the controller node a setpoint change does not block a control period.
    """

    def __init__(self, winds: Sequence[float] | np.ndarray, start: float,
                 build: Callable[[float, np.ndarray | None], np.ndarray]) -> None:
        self.winds = np.asarray(winds, dtype=float)
        self._grid = self.winds.tolist()  # for bisect in :meth:`_at_one`
        self._build = build
        self._rows: dict[int, np.ndarray] = {}
        errors = []
        for i in np.argsort(np.abs(self.winds - start), kind="stable"):
            try:
                self._rows[int(i)] = np.asarray(build(float(self.winds[i]), None))
            except ValueError as error:
                errors.append(str(error))
                continue
            break
        if not self._rows:
            raise ValueError(f"no operating point at any W0 from {self.winds[0]:g} to "
                             f"{self.winds[-1]:g} m/s: {errors[0]}")
        first = next(iter(self._rows))
        self.first, self.last = first, first
        self._stacked: np.ndarray | None = None  # the rows first..last, until one is added
        self._open = {1: first < self.winds.size - 1, -1: first > 0}

    def _extend(self, direction: int, index: int) -> None:
        """Build rows on side ``direction`` (±1) until ``index`` or the table's end."""
        edge = self.last if direction > 0 else self.first
        while self._open[direction] and (index - edge) * direction > 0:
            nxt = edge + direction
            try:
                self._rows[nxt] = np.asarray(self._build(float(self.winds[nxt]),
                                                         self._rows[edge]))
            except ValueError:
                self._open[direction] = False
                break
            edge = nxt
            self._stacked = None
            self._open[direction] = 0 <= edge + direction < self.winds.size
        if direction > 0:
            self.last = edge
        else:
            self.first = edge

    @property
    def flyable(self) -> tuple[float, float]:
        """The lowest and highest grid wind with a row (m/s); builds the whole table."""
        self._extend(1, self.winds.size - 1)
        self._extend(-1, 0)
        return float(self.winds[self.first]), float(self.winds[self.last])

    def at(self, wind: Any) -> tuple[np.ndarray, np.ndarray, Any]:
        """The row at ``wind`` (m/s), interpolated, its slope d(row)/dW0, and if off the rows.

        Off the rows (``wind`` outside the winds that have one) the row is the nearest edge's
        and the slope zero. ``wind`` may be an (N,) array (N kites on one table): the rows and
        slopes are then (N, columns), the flags (N,). ``ValueError`` for a non-finite wind.
        """
        if np.ndim(wind) == 0:
            return self._at_one(float(wind))
        winds = np.atleast_1d(np.asarray(wind, dtype=float))
        if not np.isfinite(winds).all():
            raise ValueError(f"the wind must be finite, got {wind}")
        i = np.searchsorted(self.winds, winds, side="right") - 1
        self._extend(1, min(int(i.max()) + 1, self.winds.size - 1))
        self._extend(-1, max(int(i.min()), 0))
        lo, hi = self.winds[self.first], self.winds[self.last]
        off = (winds < lo) | (winds > hi)
        rows = self._stacked_rows()
        if self.first == self.last:
            row, slope = np.repeat(rows, winds.size, axis=0), np.zeros((winds.size, rows.shape[1]))
        else:
            # Off the rows the edge's wind: its row exactly (s is 0 or 1), no slope.
            w = np.minimum(np.maximum(winds, lo), hi)
            i = np.minimum(np.maximum(np.searchsorted(self.winds, w, side="right") - 1,
                                      self.first), self.last - 1)
            width = self.winds[i + 1] - self.winds[i]
            s = ((w - self.winds[i]) / width)[:, None]
            below, above = rows[i - self.first], rows[i + 1 - self.first]
            row = (1.0 - s) * below + s * above
            slope = np.where(off[:, None], 0.0, (above - below) / width[:, None])
        return row, slope, off

    def _stacked_rows(self) -> np.ndarray:
        """The rows ``first``..``last`` as one array, stacked once until a row is added."""
        if self._stacked is None:
            self._stacked = np.stack([self._rows[k] for k in range(self.first, self.last + 1)])
        return self._stacked

    def _at_one(self, wind: float) -> tuple[np.ndarray, np.ndarray, bool]:
        """:meth:`at` of one wind, on floats: the same arithmetic at a fifth of numpy's cost.

        A control period of a scalar law calls it once; on (1,) arrays numpy's per-call
        overhead made it as costly as the five physics steps of the period.
        """
        if not math.isfinite(wind):
            raise ValueError(f"the wind must be finite, got {wind}")
        grid = self.winds
        i = bisect_right(self._grid, wind) - 1  # np.searchsorted(..., side="right") - 1
        self._extend(1, min(i + 1, grid.size - 1))
        self._extend(-1, max(i, 0))
        lo, hi = float(grid[self.first]), float(grid[self.last])
        off = wind < lo or wind > hi
        rows = self._stacked_rows()
        if self.first == self.last:
            return rows[0].copy(), np.zeros(rows.shape[1]), off
        w = min(max(wind, lo), hi)
        i = min(max(bisect_right(self._grid, w) - 1, self.first), self.last - 1)
        width = float(grid[i + 1] - grid[i])
        s = (w - float(grid[i])) / width
        below, above = rows[i - self.first], rows[i + 1 - self.first]
        row = (1.0 - s) * below + s * above
        slope = np.zeros(rows.shape[1]) if off else (above - below) / width
        return row, slope, off


@dataclass(frozen=True)
class Scheduled:
    """What a :class:`GainSchedule` gives at the measured wind.

    Attributes
    ----------
    point
        The operating point's (δ*, r*, Γ*, θ*) (rad, m, rad, rad), interpolated.
    rate
        d(δ*, r*, Γ*, θ*)/dW0 (per m/s); zero off the table.
    delta_saturated, r_saturated
        Whether the trim needs more than that actuator's range (the setpoint is not held).
    off_table
        Whether the setpoint is not held at this wind: the wind is outside the table's (the
        scheduling wind is clamped to its nearest edge), or the reference is lowered below
        the setpoint, which would take the kite over the top of the envelope.
    top
        The pitch of the top of the envelope at this wind (rad), :func:`envelope_top`.
    extra
        The law's own columns (gains, sensitivities), interpolated.

    On N kites (:meth:`of` N rows) each field gains a last axis of N: ``point`` and ``rate``
    are (4, N), ``extra`` (columns, N), the flags and ``top`` (N,) arrays.

    """

    point: np.ndarray
    rate: np.ndarray
    delta_saturated: Any
    r_saturated: Any
    off_table: Any
    top: Any
    extra: np.ndarray

    @classmethod
    def of(cls, row: np.ndarray, slope: np.ndarray, off: Any) -> Scheduled:
        """From a :class:`GainSchedule` table's :meth:`WindTable.at` at one wind or at N."""
        head, rate = row.T, slope.T  # columns first, with or without the kites' axis
        if np.ndim(off) == 0:
            flags = head[4:7] > 0.5
            return cls(head[:4], rate[:4], bool(flags[0]), bool(flags[1]),
                       off or bool(flags[2]), float(head[7]), head[_HEAD:])
        return cls.of_columns(head, rate, off)

    @classmethod
    def of_columns(cls, head: Any, rate: Any, off: Any) -> Scheduled:
        """:meth:`of` from the rows' columns first: (columns, N) arrays, (N,) flags.

        Or, traced, one kite's columns (an object array of traced floats) and its flag.
        """
        # Row by row: an object array's comparison would ask its traced floats for a bool.
        flags = [head[k] > 0.5 for k in (4, 5, 6)]
        return cls(head[:4], rate[:4], flags[0], flags[1], off | flags[2], head[7],
                   head[_HEAD:])


#: Columns of a :class:`GainSchedule` row before the law's own.
_HEAD = 8


def envelope_capped(params: Any, wind: Any, top: Any, delta_ref: Any, r_ref: Any,
                    theta_ref: Any, delta: Any, r: Any, xp: Any = np) -> Any:
    """Whether :meth:`GainSchedule.protect` pulls the command (δ rad, r m) back.

    On the low-pitch side of the top (``theta_ref``, the operating point's pitch, below
    ``top``, rad), the command is capped where eq. 23's residual at the top's pitch changes
    sign on the line from the operating point's bridle (``delta_ref``, ``r_ref``) to it, at
    ``wind`` (m/s). ``xp``: numpy, or a traced namespace (:mod:`kite_ros.compiled`) on one
    kite's traced floats.
    """
    def balance(s: float) -> Any:
        return pitch_balance(params, top, delta_ref + s * (delta - delta_ref), wind,
                             r_ref + s * (r - r_ref), xp)

    inside = balance(0.0)
    return ((theta_ref < top) & (inside != 0.0)
            & (xp.copysign(1.0, balance(1.0)) != xp.copysign(1.0, inside)))


class GainSchedule:
    """The operating points of a setpoint over W0 and a law's own columns, for one flight.

    Each row is (δ*, r*, Γ*, θ*, δ* saturated, r* saturated, lowered, :func:`envelope_top`,
    *``columns(point)``):
    the :func:`trim` at that wind for the :func:`reachable_setpoint` (the setpoint, or lower
    where it would take the kite over the top of the envelope: ``lowered``), followed along W0
    from the flight's own (θ, δ) at the wind of :meth:`reset` (so that a kite in the Hopf band
    stays on its branch of high pitch), then the law's columns. The law resets it (and its own
    integrators) when :meth:`stale`: first, and when its setpoint changes.
    """

    def __init__(self, params: KiteParams, limits: ActuatorLimits,
                 columns: Callable[[OperatingPoint], np.ndarray]) -> None:
        self.params = params
        self.limits = limits
        self.columns = columns
        self.table: WindTable | None = None
        self.setpoint = math.nan

    def reset(self, measurement: Measurement, setpoint: float) -> None:
        """Start a new table for ``setpoint`` (m) from this flight's (θ, δ) at its wind."""
        self.table = self.build(measurement, setpoint)
        self.setpoint = setpoint

    def build(self, measurement: Measurement, setpoint: float) -> WindTable:
        """A table for ``setpoint`` (m) from this flight's (θ, δ) at its wind; kept nowhere."""
        check_setpoint(self.params, setpoint)
        m = measurement

        def row(wind: float, previous: np.ndarray | None) -> np.ndarray:
            near = (m.theta, m.delta) if previous is None else (previous[3], previous[0])
            aim, lowered = reachable_setpoint(self.params, setpoint, wind, near[0])
            point = trim(self.params, aim, wind, self.limits, near=near)
            head = [point.delta, point.r, point.gamma, point.theta,
                    float(point.delta_saturated), float(point.r_saturated), float(lowered),
                    envelope_top(self.params, wind)]
            return np.concatenate([head, np.asarray(self.columns(point), dtype=float)])

        return WindTable(WIND_GRID, m.wind, row)

    def stale(self, setpoint: float) -> bool:
        """Whether the law must :meth:`reset` first: no table yet, or one for another setpoint."""
        return self.table is None or setpoint != self.setpoint

    def at(self, measurement: Measurement) -> Scheduled:
        """The schedule at the measured wind; ``RuntimeError`` before :meth:`reset`."""
        if self.table is None:
            raise RuntimeError("GainSchedule.at before reset")
        return Scheduled.of(*self.table.at(measurement.wind))

    def protect(self, wind: Any, at: Scheduled, delta: Any, r: Any,
                crossings: Callable[..., np.ndarray] | None = None
                ) -> tuple[Any, Any, Any]:
        """The command (δ rad, r m) kept from trimming the kite past the top of the envelope.

        On the low-pitch side of the top (the operating point's pitch below it), a bridle
        whose equilibrium pitch at ``wind`` is above the top is pulled back, along the line
        from the operating point's bridle, to the one that trims the top: past it more δ
        lowers the kite, and a feedback asking to climb would push it on into a stall (the
        pitch mode, about 4 1/s, follows the bridle's trim within a quarter second). Returns
        the command and whether it was pulled back. The high-pitch side (the Hopf band) is
        left alone: below its top lies the low side, which is stable. On N kites (``at`` of
        N rows, the others (N,) arrays or floats) each is (N,). ``crossings(top, δ0, Δδ, W0,
        r0, Δr)``, if given, solves the capped commands' crossings all at once (the batch
        laws' compiled solver, tested against this ``brentq``): the s in [0, 1] of each.
        """
        delta_ref, r_ref, theta_ref = at.point[[0, 1, 3]]
        if all(np.ndim(v) == 0 for v in (wind, at.top, delta_ref, delta, r)):
            return self._protect_one(float(wind), float(at.top), float(delta_ref),
                                     float(r_ref), float(theta_ref), delta, r)
        shape = np.broadcast(wind, at.top, delta_ref, r_ref, delta, r).shape
        w, top, d0, r0, d1, r1, theta0 = (
            np.broadcast_to(v, shape).ravel()
            for v in (wind, at.top, delta_ref, r_ref, delta, r, theta_ref))
        capped = envelope_capped(self.params, w, top, d0, r0, theta0, d1, r1, np)
        return self.pull_back(capped, w, top, d0, r0, d1, r1, crossings)

    def pull_back(self, capped: np.ndarray, w: np.ndarray, top: np.ndarray, d0: np.ndarray,
                  r0: np.ndarray, d1: np.ndarray, r1: np.ndarray,
                  crossings: Callable[..., np.ndarray] | None = None
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`protect`'s second half on (N,) arrays: the ``capped`` commands pulled back.

        ``capped`` is :func:`envelope_capped`'s; the others its arguments. Returns the
        commands (δ rad, r m), new arrays, and ``capped``.
        """
        k = np.flatnonzero(capped)
        if crossings is not None:
            s = crossings(top[k], d0[k], d1[k] - d0[k], w[k], r0[k], r1[k] - r0[k])
        else:  # where the line crosses the top: one by one
            # On floats and the scalar namespace: the same residual at a tenth of the cost of
            # numpy's 0-d arithmetic (a few per cent of an ensemble's kites are capped).
            s = np.array([brentq(lambda s, t=t, a=a, da=da, v=v, b=b, db=db: pitch_balance(
                self.params, t, a + s * da, v, b + s * db, SCALAR), 0.0, 1.0, xtol=1e-9)
                for t, a, da, v, b, db in zip(*(x.tolist() for x in (
                    top[k], d0[k], d1[k] - d0[k], w[k], r0[k], r1[k] - r0[k])))])
        delta_out, r_out = d1.copy(), r1.copy()
        delta_out[k], r_out[k] = d0[k] + s * (d1[k] - d0[k]), r0[k] + s * (r1[k] - r0[k])
        return delta_out, r_out, capped

    def _protect_one(self, wind: float, top: float, d0: float, r0: float, theta_ref: float,
                     delta: Any, r: Any) -> tuple[Any, Any, bool]:
        """:meth:`protect` of one kite, on floats (the residual in the scalar namespace).

        The same test and the same ``brentq`` as the arrays' path, without numpy's overhead
        on (1,) arrays, which cost a scalar law more than its control period's physics.
        """
        d1, r1 = float(delta), float(r)

        def balance(s: float) -> float:
            return pitch_balance(self.params, top, d0 + s * (d1 - d0), wind,
                                 r0 + s * (r1 - r0), SCALAR)

        inside = balance(0.0)
        if not (theta_ref < top and inside != 0.0
                and math.copysign(1.0, balance(1.0)) != math.copysign(1.0, inside)):
            return delta, r, False
        s = brentq(balance, 0.0, 1.0, xtol=1e-9)
        return d0 + s * (d1 - d0), r0 + s * (r1 - r0), True
