"""Operating points, linear models and gain tables over W0 for the scheduled laws (no ROS).

- :func:`trim`: the bridle (δ, r) that holds Q at the setpoint in a steady wind (model
  inversion); r, if it is a control, takes over when δ comes within a margin of its range.
- :func:`linear_model`: the continuous linearisation of the kite with both servos and the
  integral of the altitude error, from :func:`kite_ros.model.jacobian` and central differences
  of :func:`kite_ros.model.state_derivative` in the bridle's δ, δ̇, δ̈, r, ṙ, r̈.
- :class:`WindTable`: any per-wind quantity on a grid of W0, interpolated linearly.
- SI units, radians; the altitude is that of Q, l·sin Γ (m).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from kite_ros.control.law import ActuatorLimits, check_setpoint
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
from kite_ros.model.equilibrium import _roots  # the model's bracketing root search, reused

__all__ = ["DELTA_MARGIN", "WIND_GRID", "OperatingPoint", "WindTable", "linear_model",
           "state_names", "trim"]

#: How far inside its (lower, upper) limit (rad) the trim keeps δ when r can take over: at the
#: end of a rising gust, the paper's saturating case, both actuators are then off their limits,
#: with room for the feedback. None at the top: the section-6 kite starts on δ's upper stop
#: (55°), and a margin there would move the bridle at t = 0.
DELTA_MARGIN = (math.radians(2.0), 0.0)
#: The winds (m/s) the gain tables are computed at; the flyable part of it depends on the
#: setpoint. 0.1 m/s apart: the trim's δ changes by about 3° over a step, smoothly.
WIND_GRID = np.round(np.arange(3.0, 16.0 + 1e-9, 0.1), 10)
_STEP = 1e-6  # relative step of the central differences
_SATURATION_TOL = 1e-9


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


def _pitch(params: KiteParams, gamma: float, wind: float, near: float | None) -> float:
    """An unstalled pitch (rad) whose equilibrium line angle (eq. 24) is Γ.

    Γ(θ) rises to a maximum and falls again, so a Γ below the top has two pitches: the low one
    the paper's law takes, and the high one of the Hopf band near the top of the envelope.
    """
    top = min(params.alpha_stall, math.pi / 2) - 1e-9
    grid = np.linspace(1e-6, top, 2001)
    roots = _roots(lambda th: line_angle(params, th, wind) - gamma, grid)
    return _nearest(roots, near, f"no unstalled pitch gives a line angle of "
                    f"{math.degrees(gamma):.6g}° at wind = {wind:.6g} m/s")


def _bridle_angle(params: KiteParams, theta: float, wind: float, r: float,
                  near: float | None) -> float:
    """A bridle angle (rad) that makes θ an equilibrium (eq. 23) with bridle length r."""
    grid = np.linspace(DELTA_SEARCH[0], DELTA_SEARCH[1], 721)
    roots = _roots(lambda d: pitch_balance(params, theta, d, wind, r), grid)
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
    lowest.
    """
    check_setpoint(params, setpoint)
    gamma = math.asin(setpoint / params.l)
    theta_near, delta_near = (None, None) if near is None else near
    theta = _pitch(params, gamma, wind, theta_near)
    lo, hi = limits.delta_range

    def point(delta: float, r: float, r_saturated: bool = False) -> OperatingPoint:
        clamped = min(max(delta, lo), hi)
        return OperatingPoint(wind, gamma, theta, clamped, r,
                              abs(clamped - delta) > _SATURATION_TOL, r_saturated)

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
    """Rows (arrays) computed along a grid of W0 from a starting wind, interpolated linearly.

    ``build(wind, previous)`` returns the row at ``wind`` given the row of the neighbouring
    grid wind it continues from (``None`` for the first, at the grid wind nearest ``start``),
    or raises ``ValueError``: there is no row there, and the table ends on that side (a branch
    of operating points followed across a gap would be a guess). :meth:`at` raises
    ``ValueError`` off the rows.
    """

    def __init__(self, winds: Sequence[float] | np.ndarray, start: float,
                 build: Callable[[float, np.ndarray | None], np.ndarray]) -> None:
        self.winds = np.asarray(winds, dtype=float)
        first = int(np.argmin(np.abs(self.winds - start)))
        rows: dict[int, np.ndarray] = {first: np.asarray(build(float(self.winds[first]), None))}
        for direction in (1, -1):
            i = first + direction
            while 0 <= i < self.winds.size:
                try:
                    rows[i] = np.asarray(build(float(self.winds[i]), rows[i - direction]))
                except ValueError:
                    break
                i += direction
        self.first, self.last = min(rows), max(rows)
        self.values = np.stack([rows[i] for i in range(self.first, self.last + 1)])

    @property
    def flyable(self) -> tuple[float, float]:
        """The lowest and highest grid wind with a row (m/s)."""
        return float(self.winds[self.first]), float(self.winds[self.last])

    def at(self, wind: float) -> tuple[np.ndarray, np.ndarray]:
        """The row at ``wind`` (m/s), interpolated, and its slope d(row)/dW0 (per m/s)."""
        lo, hi = self.flyable
        if not (math.isfinite(wind) and lo <= wind <= hi):
            raise ValueError(f"no operating point at W0 = {wind:.4g} m/s: the setpoint is held "
                             f"from {lo:g} to {hi:g} m/s")
        if lo == hi:
            return self.values[0].copy(), np.zeros_like(self.values[0])
        winds = self.winds[self.first:self.last + 1]
        i = min(int(np.searchsorted(winds, wind, side="right")) - 1, winds.size - 2)
        width = winds[i + 1] - winds[i]
        s = (wind - winds[i]) / width
        slope = (self.values[i + 1] - self.values[i]) / width
        return (1.0 - s) * self.values[i] + s * self.values[i + 1], slope
