"""Time integration of the kite: fixed-step RK4 and adaptive (scipy), with flight events.

Inputs are *schedules*: a number (held constant) or a function of time in seconds. A bridle or
line-length schedule also supplies the first and second derivatives that the rheonomic equations
need: a :class:`Schedule` can give them exactly; for a plain function they are taken by central
differences.

Two integrators share one right-hand side (:func:`kite_ros.model.dynamics.state_derivative`):

- :func:`rk4_step` / the fixed-step path of :func:`simulate`, as the simulator node's real-time
  loop uses it (floats, no numpy overhead), and :func:`rk4_batch` for many kites at once;
- the adaptive path of :func:`simulate` (``scipy.integrate.solve_ivp``, DOP853), for analysis.

Events (each a sign change, detected by both paths): ``stall`` (|α| crosses α_s), ``zenith``
(Γ reaches 90°, where the model stops being valid) and ``ground`` (the centre of mass reaches
z = 0). ``zenith`` and ``ground`` end the simulation.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from scipy.integrate import solve_ivp

from kite_ros.model.checks import DELTA_RANGE, WIND_RANGE, check_delta, check_in_range, check_wind
from kite_ros.model.dynamics import (
    Bridle,
    airflow,
    com_position,
    line_tension,
    state_derivative,
)
from kite_ros.model.equilibrium import useful_equilibrium
from kite_ros.model.params import KiteParams
from kite_ros.model.scalar_math import SCALAR, scalar_kernel

__all__ = [
    "TERMINAL_EVENTS",
    "Schedule",
    "Trajectory",
    "as_schedule",
    "flight_events",
    "rk4_batch",
    "rk4_step",
    "simulate",
]

_DIFF_STEP = 1e-4  # s, for derivatives of a plain function of time

#: Longest main line accepted (m): far beyond any single-line kite, short enough to catch units.
LINE_LENGTH_MAX = 1.0e4


@dataclass(frozen=True)
class Schedule:
    """A scalar input as a function of time with its first two derivatives.

    ``value``, ``rate`` and ``accel`` map t (s) to the value and its derivatives. Build one with
    :func:`as_schedule`.
    """

    value: Callable[[float], float]
    rate: Callable[[float], float]
    accel: Callable[[float], float]
    constant: bool = False


ScheduleLike = float | Callable[[float], float] | Schedule


def as_schedule(source: ScheduleLike) -> Schedule:
    """A :class:`Schedule` from a number, a function of time, or a Schedule."""
    if isinstance(source, Schedule):
        return source
    if callable(source):
        f = source
        h = _DIFF_STEP
        return Schedule(
            value=lambda t: float(f(t)),
            rate=lambda t: (float(f(t + h)) - float(f(t - h))) / (2 * h),
            accel=lambda t: (float(f(t + h)) - 2 * float(f(t)) + float(f(t - h))) / (h * h),
        )
    value = float(source)
    return Schedule(lambda t: value, lambda t: 0.0, lambda t: 0.0, constant=True)


def _checked(schedule: Schedule, name: str, bounds: tuple[float, float]) -> Schedule:
    """The schedule, with every value it returns checked to be finite and within ``bounds``."""
    if schedule.constant:
        return schedule
    lo, hi = bounds
    source = schedule.value

    def value(t: float) -> float:
        v = source(t)
        if not (lo <= v <= hi):  # also False for NaN
            raise ValueError(f"the {name} schedule returned {v} at t = {t:.6g} s")
        return v

    return replace(schedule, value=value)


def _sample(wind: float | Callable[[Any], Any], times: np.ndarray) -> np.ndarray:
    """Wind speeds (m/s) at ``times``, checked; one call when the profile takes arrays."""
    values: np.ndarray
    if not callable(wind):
        values = np.full(times.shape, float(wind))
    else:
        try:
            values = np.asarray(wind(times), dtype=float)
        except (TypeError, ValueError):
            values = np.empty(0)
        if values.shape != times.shape:  # a function of scalar time only
            values = np.array([float(wind(t)) for t in times.tolist()])
    bad = ~((values >= WIND_RANGE[0]) & (values <= WIND_RANGE[1]))
    if np.any(bad):
        i = int(np.argmax(bad))
        raise ValueError(f"the wind schedule returned {values[i]} at t = {times[i]:.6g} s")
    return values


def _values(schedule: Schedule, times: np.ndarray,
            which: str = "value") -> np.ndarray:
    f = getattr(schedule, which)
    if schedule.constant:
        return np.full(times.shape, f(0.0))
    return np.array([f(t) for t in times.tolist()])


def _bridle_at(delta: Schedule, r: Schedule, line: Schedule | None, t: float) -> Bridle:
    if line is None:  # the fixed line of params.l
        return Bridle(
            delta=delta.value(t),
            r=r.value(t),
            delta_rate=delta.rate(t),
            delta_accel=delta.accel(t),
            r_rate=r.rate(t),
            r_accel=r.accel(t),
        )
    return Bridle(delta.value(t), r.value(t), delta.rate(t), delta.accel(t), r.rate(t),
                  r.accel(t), line.value(t), line.rate(t), line.accel(t))


def _bridles(delta: Schedule, r: Schedule, line: Schedule | None, times: np.ndarray) -> Bridle:
    """The inputs at ``times`` as one Bridle of arrays, rates included (the numpy path)."""
    def sampled(s: Schedule) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return _values(s, times), _values(s, times, "rate"), _values(s, times, "accel")

    (d, dd, ddd), (r_, dr, ddr) = sampled(delta), sampled(r)
    if line is None:
        return Bridle(d, r_, dd, ddd, dr, ddr)
    return Bridle(d, r_, dd, ddd, dr, ddr, *sampled(line))


def rk4_step(
    params: KiteParams,
    x: Any,
    dt: Any,
    bridles: tuple[Bridle, Bridle, Bridle],
    winds: tuple[Any, Any, Any],
    xp: Any = SCALAR,
) -> tuple[Any, Any, Any, Any]:
    """One classical Runge–Kutta step of length ``dt`` (s).

    ``x`` is (Γ, Γ̇, θ, θ̇); ``bridles`` and ``winds`` are the inputs at the start, middle and end
    of the step. With ``xp=numpy``, the state's four entries, ``dt``, the bridles and the winds
    may be arrays (broadcast together): it then advances many kites at once.
    """
    (b0, b1, b2), (w0, w1, w2) = bridles, winds
    if xp is SCALAR:  # this function traced into straight-line code (scalar_kernel)
        fixed_line = b0.l is None
        if fixed_line == (b1.l is None) == (b2.l is None):
            kernel = scalar_kernel(rk4_step, params, ("state", "float", "bridles", "floats"),
                                   fixed_line)
            if kernel is not None:
                return kernel(*x, dt, *b0, *b1, *b2, w0, w1, w2)  # type: ignore[return-value]
    g, dg, th, dth = x
    half = 0.5 * dt
    # Written out per component: generator expressions would double the cost of a step.
    k1 = state_derivative(params, x, b0, w0, xp)
    k2 = state_derivative(
        params,
        (g + half * k1[0], dg + half * k1[1], th + half * k1[2], dth + half * k1[3]),
        b1,
        w1,
        xp,
    )
    k3 = state_derivative(
        params,
        (g + half * k2[0], dg + half * k2[1], th + half * k2[2], dth + half * k2[3]),
        b1,
        w1,
        xp,
    )
    k4 = state_derivative(
        params, (g + dt * k3[0], dg + dt * k3[1], th + dt * k3[2], dth + dt * k3[3]), b2, w2, xp
    )
    sixth = dt / 6.0
    return (
        g + sixth * (k1[0] + 2.0 * (k2[0] + k3[0]) + k4[0]),
        dg + sixth * (k1[1] + 2.0 * (k2[1] + k3[1]) + k4[1]),
        th + sixth * (k1[2] + 2.0 * (k2[2] + k3[2]) + k4[2]),
        dth + sixth * (k1[3] + 2.0 * (k2[3] + k3[3]) + k4[3]),
    )


def rk4_batch(
    params: KiteParams,
    x0: np.ndarray,
    t_final: float,
    dt: float,
    delta: Any,
    wind: Callable[[float], Any] | Any,
) -> tuple[np.ndarray, np.ndarray]:
    """Integrate N kites at once with fixed-step RK4; returns times (M,) and states (M, 4, N).

    ``x0`` is (4, N); ``delta`` (rad) an array of N fixed bridle angles; ``wind`` a number, an
    array of N speeds (m/s), or a function of t returning either. The kites share ``params``.
    """
    x = tuple(np.array(x0, dtype=float))
    delta = np.asarray(delta, dtype=float)
    bridle = Bridle(delta, np.full_like(delta, params.r))
    wind_at = wind if callable(wind) else (lambda t: wind)
    steps = int(round(t_final / dt))
    times = np.arange(steps + 1) * dt
    out = np.empty((steps + 1, 4, delta.size))
    out[0] = np.array(x)
    for i in range(steps):
        t = times[i]
        winds = (wind_at(t), wind_at(t + 0.5 * dt), wind_at(t + dt))
        x = rk4_step(params, x, dt, (bridle, bridle, bridle), winds, np)
        out[i + 1] = np.array(x)
    return times, out


def flight_events(
    params: KiteParams, x: Any, bridle: Bridle, wind: Any, xp: Any = np
) -> dict[str, Any]:
    """Event functions, each crossing zero at its event: positive while the flight is normal.

    ``stall``: α_s − |α| (rad); ``zenith``: 90° − Γ (rad); ``ground``: z_G (m).
    """
    if xp is SCALAR:
        kernel = scalar_kernel(flight_events, params, ("state", "bridle", "float"),
                               bridle.l is None, _event_values)
        if kernel is not None:
            stall, zenith, ground = kernel(*x, *bridle, wind)
            return {"stall": stall, "zenith": zenith, "ground": ground}
    _, alpha = airflow(params, x, bridle, wind, xp)
    _, z = com_position(params, x, bridle, xp)
    return {
        "stall": params.alpha_stall - abs(alpha),
        "zenith": math.pi / 2 - x[0],
        "ground": z,
    }


def _event_values(events: dict[str, Any]) -> tuple[Any, Any, Any]:
    return events["stall"], events["zenith"], events["ground"]


TERMINAL_EVENTS = ("zenith", "ground")


@dataclass
class Trajectory:
    """Result of :func:`simulate`; unpacks as ``t, x = simulate(...)``.

    Attributes
    ----------
    t
        Times (s), shape (M,).
    x
        States (Γ, Γ̇, θ, θ̇) in rad, rad/s, shape (M, 4).
    delta
        Bridle angle applied at each time (rad), shape (M,).
    wind
        Wind speed at each time (m/s), shape (M,).
    r, l
        Bridle length and main line length applied at each time (m), shape (M,).
    tension
        Line tension at each time (N), shape (M,), with the bridle's and the winch's rates;
        negative where the rigid line of the model pushes (a real line would be slack).
    events
        ``(time, name)`` of each event, in order; ``stall`` is reported at each crossing.
    params
        The kite the trajectory belongs to.

    """

    t: np.ndarray
    x: np.ndarray
    delta: np.ndarray
    wind: np.ndarray
    r: np.ndarray
    params: KiteParams
    events: list[tuple[float, str]] = field(default_factory=list)
    l: np.ndarray = field(default_factory=lambda: np.empty(0))
    tension: np.ndarray = field(default_factory=lambda: np.empty(0))

    def __post_init__(self) -> None:
        if len(self.l) == 0:  # built without a line: the fixed one of params.l
            self.l = np.full(self.t.shape, self.params.l)

    def __iter__(self) -> Iterator[np.ndarray]:
        return iter((self.t, self.x))

    @property
    def altitude(self) -> np.ndarray:
        """Height of the centre of mass (m)."""
        return com_position(self.params, self.x.T, self._geometry())[1]

    @property
    def alpha(self) -> np.ndarray:
        """Angle of attack (rad); uses δ̇ = ṙ = l̇ = 0, exact for a fixed bridle and line."""
        return airflow(self.params, self.x.T, self._geometry(), self.wind)[1]

    def _geometry(self) -> Bridle:
        return Bridle(self.delta, self.r, l=self.l)

    @property
    def ended_by(self) -> str | None:
        """The terminal event that stopped the run, if any."""
        for _, name in reversed(self.events):
            if name in TERMINAL_EVENTS:
                return name
        return None


def simulate(
    params: KiteParams,
    t_final: float,
    delta: ScheduleLike,
    wind: float | Callable[[float], float],
    x0: Any = None,
    dt: float | None = None,
    *,
    bridle_length: ScheduleLike | None = None,
    l: ScheduleLike | None = None,
    max_step: float = 0.05,
    rtol: float = 1e-9,
    atol: float = 1e-11,
) -> Trajectory:
    """Integrate the kite from ``x0`` for ``t_final`` seconds.

    Parameters
    ----------
    params
        Kite parameters.
    t_final
        Duration (s).
    delta
        Bridle angle δ (rad): a number or a function of t (s → rad), or a :class:`Schedule`.
    wind
        Wind speed W0 (m/s): a number or a function of t (s → m/s).
    x0
        Initial state (Γ, Γ̇, θ, θ̇); ``None`` starts at the useful equilibrium of δ(0), W0(0).
    dt
        Fixed RK4 step (s), the simulator's path; ``None`` integrates adaptively (DOP853 with
        ``rtol``/``atol``, output every ``max_step`` at most), the analysis path.
    bridle_length
        Bridle length r (m) as a number or function of time; ``params.r`` by default.
    l
        Main line length (m), as the winch applies it: a number, a function of time or a
        :class:`Schedule` (whose rate and acceleration are then used exactly); ``None`` is the
        fixed line of ``params.l``. It must stay within (r, :data:`LINE_LENGTH_MAX`].
    max_step, rtol, atol
        Adaptive path only: largest step and output interval (s), relative and absolute
        tolerances of DOP853.

    Returns
    -------
    Trajectory
        Stops early at a terminal event (``zenith``, ``ground``).

    """
    if not (math.isfinite(t_final) and t_final > 0):
        raise ValueError(f"t_final must be positive and finite, got {t_final}")
    if dt is not None and not (math.isfinite(dt) and 0 < dt <= 1.0):
        raise ValueError(f"dt must be in (0, 1] s, got {dt}")
    delta_s = _checked(as_schedule(delta), "delta", DELTA_RANGE)
    r_s = _checked(
        as_schedule(params.r if bridle_length is None else bridle_length), "r", (0.0, params.l)
    )
    line_s = None if l is None else _checked(as_schedule(l), "l", (params.r, LINE_LENGTH_MAX))
    if line_s is not None and not params.r < line_s.value(0.0) <= LINE_LENGTH_MAX:
        raise ValueError(f"l must be within ({params.r:g}, {LINE_LENGTH_MAX:g}] m, got "
                         f"{line_s.value(0.0)}")
    wind_at = _checked(as_schedule(wind), "wind", WIND_RANGE).value
    check_delta(delta_s.value(0.0))
    check_wind(wind_at(0.0))
    # A constant r skips _checked's per-value check: a negative one flew silently, a NaN one
    # hung the adaptive path.
    check_in_range("bridle length r", r_s.value(0.0), 0.0, params.l, "m")
    if x0 is None:
        x0 = useful_equilibrium(params, delta_s.value(0.0), wind_at(0.0), r_s.value(0.0)).state
    x0 = np.asarray(x0, dtype=float)
    if x0.shape != (4,) or not np.all(np.isfinite(x0)):
        raise ValueError(f"x0 must be 4 finite numbers (Γ, Γ̇, θ, θ̇), got {x0}")
    if dt is None:
        t, x, events = _adaptive(params, t_final, x0, delta_s, r_s, line_s, wind_at, max_step,
                                 rtol, atol)
    else:
        t, x, events = _fixed(params, t_final, x0, delta_s, r_s, line_s, wind, dt)
    bridles = _bridles(delta_s, r_s, line_s, t)
    winds = _sample(wind, t)
    ls = np.full(t.shape, params.l) if line_s is None else bridles.l
    return Trajectory(t, x, bridles.delta, winds, bridles.r, params, events, ls,
                      line_tension(params, x.T, bridles, winds))


def _fixed(
    params: KiteParams,
    t_final: float,
    x0: np.ndarray,
    delta: Schedule,
    r: Schedule,
    line: Schedule | None,
    wind: float | Callable[[Any], Any],
    dt: float,
) -> tuple[np.ndarray, np.ndarray, list[tuple[float, str]]]:
    steps = int(math.ceil(t_final / dt - 1e-9))
    # Inputs at every half step, sampled before the loop: a vectorised wind profile is then
    # evaluated once, and a fixed bridle is built once, instead of three times a step.
    half_steps = np.arange(2 * steps + 1) * (0.5 * dt)
    winds = _sample(wind, half_steps).tolist()
    if delta.constant and r.constant and (line is None or line.constant):
        bridles = [_bridle_at(delta, r, line, 0.0)] * len(half_steps)
    else:
        bridles = [_bridle_at(delta, r, line, t) for t in half_steps.tolist()]
    x = (float(x0[0]), float(x0[1]), float(x0[2]), float(x0[3]))
    out = [x]
    events: list[tuple[float, str]] = []
    sign = {k: v > 0 for k, v in flight_events(params, x, bridles[0], winds[0], SCALAR).items()}
    for i in range(steps):
        b2, w2 = bridles[2 * i + 2], winds[2 * i + 2]
        x = rk4_step(
            params,
            x,
            dt,
            (bridles[2 * i], bridles[2 * i + 1], b2),
            (winds[2 * i], winds[2 * i + 1], w2),
        )
        t = (i + 1) * dt
        out.append(x)
        if not math.isfinite(x[0] + x[1] + x[2] + x[3]):  # NaN and inf propagate into the sum
            raise FloatingPointError(f"the state became non-finite at t = {t:.6g} s")
        stop = False
        for name, value in flight_events(params, x, b2, w2, SCALAR).items():
            if (value > 0) != sign[name]:
                sign[name] = value > 0
                events.append((t, name))
                stop = stop or name in TERMINAL_EVENTS
        if stop:
            break
    return np.arange(len(out)) * dt, np.array(out), events


def _adaptive(
    params: KiteParams,
    t_final: float,
    x0: np.ndarray,
    delta: Schedule,
    r: Schedule,
    line: Schedule | None,
    wind_at: Callable[[float], float],
    max_step: float,
    rtol: float,
    atol: float,
) -> tuple[np.ndarray, np.ndarray, list[tuple[float, str]]]:
    fixed = (_bridle_at(delta, r, line, 0.0)
             if delta.constant and r.constant and (line is None or line.constant) else None)

    def bridle_at(t: float) -> Bridle:
        return _bridle_at(delta, r, line, t) if fixed is None else fixed

    # state_derivative's own kernel, looked up once: the same floats in the same order.
    kernel = scalar_kernel(state_derivative, params, ("state", "bridle", "float"), line is None)

    def rhs(t: float, x: np.ndarray) -> tuple[float, ...]:
        if kernel is not None:
            return kernel(*x.tolist(), *bridle_at(t), wind_at(t))
        return state_derivative(params, x.tolist(), bridle_at(t), wind_at(t), SCALAR)

    # solve_ivp asks the three event functions in turn at the same (t, x): evaluated once.
    last: list[Any] = [None, None, {}]

    def event(name: str) -> Callable[[float, np.ndarray], float]:
        def f(t: float, x: np.ndarray) -> float:
            state = x.tolist()
            if last[0] != t or last[1] != state:
                last[:] = [t, state, flight_events(params, state, bridle_at(t), wind_at(t),
                                                   SCALAR)]
            return float(last[2][name])

        f.terminal = name in TERMINAL_EVENTS  # type: ignore[attr-defined]
        return f

    names = ("stall", "zenith", "ground")
    n_out = max(2, int(math.ceil(t_final / max_step)) + 1)
    sol = solve_ivp(
        rhs,
        (0.0, t_final),
        x0,
        method="DOP853",
        t_eval=np.linspace(0.0, t_final, n_out),
        events=[event(n) for n in names],
        rtol=rtol,
        atol=atol,
        max_step=max_step,
    )
    if sol.status < 0:
        raise FloatingPointError(f"integration failed: {sol.message}")
    events = sorted((float(te), name) for name, times in zip(names, sol.t_events) for te in times)
    t, x = sol.t, sol.y.T
    if sol.status == 1:  # a terminal event: end the output exactly where it happened
        k = max(
            (i for i, n in enumerate(names) if n in TERMINAL_EVENTS and len(sol.t_events[i])),
            key=lambda i: sol.t_events[i][-1],
        )
        t_end = sol.t_events[k][-1]
        keep = t < t_end
        t = np.append(t[keep], t_end)
        x = np.vstack([x[keep], sol.y_events[k][-1]])
    return t, x, events
