"""Many closed-loop flights at once: kites, motors and the ``pid``/``lqr`` laws on arrays.

- :class:`BatchKite`: N kites' parameters as arrays; the model's functions take it as
  ``params`` with ``xp=numpy`` (one implementation of each equation, vectorised over kites).
- :class:`BatchServo`: the servo of :mod:`kite_ros.actuator` on N motors, its own step
  (:func:`~kite_ros.actuator.servo_samples`) on arrays.
- :class:`BatchPid`, :class:`BatchLqr`: ``Pid.update`` and ``Lqr.update`` on N measurements,
  with the scalar laws' own tables (their ``GainSchedule.build``: ``trim``, ``sensitivities``
  and ``design_gain``), the schedule's lookup (``WindTable.at``'s operations on every
  table's rows at once, tested bit for bit against it; ``Scheduled.of``), the envelope guard
  (``GainSchedule.protect``; its root-finding compiled with the kernel:
  :func:`kite_ros.compiled.guard_crossings`) and the laws' formulas on arrays
  (``period_update``, with :func:`interpolate`: the numpy path, and what the compiled
  update traces, :func:`kite_ros.compiled.law_kernel`).
- :func:`fly_batch`: the loop of :func:`kite_ros.control.fly.closed_loop` with
  :class:`~kite_ros.control.fly.DelayedSensors`, on N kites; it returns per-flight metrics
  (:class:`BatchMetrics`), no trajectories, so its memory is O(N) plus the winds given; on
  the simd kernel its loop over the control instants runs in C (:class:`_CPeriods`).
- SI units and radians; the altitude is that of Q, l·sin Γ (m).
"""

from __future__ import annotations

import functools
import math
import operator
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass, fields
from types import SimpleNamespace
from typing import Any, NamedTuple

import numpy as np

from kite_ros.actuator import MotorParams, ReelParams, ServoParams, servo_samples
from kite_ros.compiled import (
    METRIC_ROWS,
    STATE_ROWS,
    CompileError,
    closed_loop_kernel,
    compiles,
    guard_crossings,
    kernel_choice,
    law_constants,
    law_kernel,
    numba_available,
    param_table,
)
from kite_ros.control.law import SATURATION_TOL, ActuatorLimits, Measurement, make_law
from kite_ros.control.lqr import Lqr
from kite_ros.control.pid import _MIN_SENSITIVITY, Pid
from kite_ros.control.schedule import (
    _HEAD,
    WIND_GRID,
    Scheduled,
    WindTable,
    envelope_capped,
    envelope_top,
    pitch_roots,
    reachable_setpoint,
    state_names,
)
from kite_ros.model import (
    Bridle,
    KiteParams,
    airflow,
    flight_events,
    line_tension,
    rk4_step,
)
from kite_ros.model.integrate import TERMINAL_EVENTS

__all__ = ["BATCH_LAWS", "FROZEN_CODES", "STATE_READINGS", "BatchKite", "BatchLqr",
           "BatchMeasurement", "BatchMetrics", "BatchPid", "BatchServo", "batch_kite",
           "fly_batch", "lag_periods"]

#: Frozen-simulation codes of :attr:`BatchMetrics.frozen` (0: flew to the end).
FROZEN_CODES = ("", "non-finite", *TERMINAL_EVENTS)


class _ArrayAero:
    """An aerodynamic model whose constants are arrays: the model's own ``coefficients``."""

    def __init__(self, model: Any, **changes: Any) -> None:
        for f in fields(model):
            setattr(self, f.name, getattr(model, f.name))
        for name, value in changes.items():
            if not hasattr(self, name):
                raise ValueError(f"the {type(model).__name__} aerodynamic model has no {name!r}")
            setattr(self, name, value)
        self._coefficients = type(model).coefficients
        self.model_type = type(model)  # for the compiled kernel (kite_ros.compiled)

    def coefficients(self, alpha: Any, xp: Any = np) -> tuple[Any, Any]:
        """``(C_N, x_COP/c)`` at ``alpha`` (rad), by the model's method on these constants."""
        return self._coefficients(self, alpha, xp)  # type: ignore[no-any-return]


@dataclass(frozen=True)
class BatchKite:
    """N kites' :class:`~kite_ros.model.KiteParams` fields, each a float or an (N,) array."""

    m: Any
    c: Any
    A: Any
    r_g: Any
    r: Any
    l: Any
    x_com: Any
    rho: Any
    g: Any
    aero: Any

    @property
    def alpha_stall(self) -> Any:
        """Stall angle (rad)."""
        return self.aero.alpha_stall

    @property
    def inertia(self) -> Any:
        """I_y = m·r_g² (kg·m²)."""
        return self.m * self.r_g**2


def batch_kite(kites: Sequence[KiteParams]) -> BatchKite:
    """The kites as one :class:`BatchKite`; they may differ in any number and aero constant."""
    if not kites:
        raise ValueError("batch_kite needs at least one kite")
    model: Any = kites[0].aero
    if any(type(k.aero) is not type(model) for k in kites):
        raise ValueError("the kites of a batch must share their aerodynamic model's type")

    def column(values: list[Any]) -> Any:
        first = values[0]
        if all(v is first for v in values) or (
                isinstance(first, (int, float)) and all(v == first for v in values)):
            return first  # shared: a float (or a model's table) instead of an array
        return np.array(values, dtype=float)

    aero = _ArrayAero(model, **{f.name: column([getattr(k.aero, f.name) for k in kites])
                                for f in fields(model)})
    values = {f.name: column([getattr(k, f.name) for k in kites])
              for f in fields(KiteParams) if f.name != "aero"}
    return BatchKite(aero=aero, **values)


class BatchServo:
    """N servos of one :class:`~kite_ros.actuator.ServoParams`: ``Servo`` on arrays."""

    def __init__(self, params: ServoParams, position: np.ndarray) -> None:
        self.params = params
        self.position = np.array(position, dtype=float)
        self.rate = np.zeros_like(self.position)
        self.command = self.position.copy()

    def advance(self, dt: float) -> tuple[tuple[Any, Any, Any], ...]:
        """Advance by ``dt`` (s); (position, rate, acceleration) at the start, middle and end."""
        samples = servo_samples(self.params, self.position, self.rate, self.command, dt)
        self.position, self.rate = samples[2][0], samples[2][1]
        return samples


class BatchMeasurement(NamedTuple):
    """:class:`~kite_ros.control.law.Measurement` of N kites, each field an (N,) array."""

    wind: np.ndarray
    gamma: np.ndarray
    gamma_rate: np.ndarray
    theta: np.ndarray
    theta_rate: np.ndarray
    delta: np.ndarray
    r: np.ndarray
    altitude_q: np.ndarray
    delta_rate: np.ndarray
    r_rate: np.ndarray


class _Tables:
    """Each kite's table of the scalar law (its ``GainSchedule.build``), shared where equal.

    A scalar law builds its table when it is reset: from the grid wind nearest the measured
    one, the first row's pitch and bridle angle the roots of eqs. 23–24 nearest the measured
    (θ, δ) for the :func:`~kite_ros.control.schedule.reachable_setpoint` there (which depends
    on θ's side of the top of the envelope), the other rows following their neighbours. Kites
    that start at the same grid wind, on the same side of the top, nearest the same pitch root
    and with the same δ get the same table, so one is built per such group, from its first
    kite's reading; tables (lazy: rows built as the winds reach them) are kept per process
    (:data:`_TABLE_CACHE`) for the next batch of the same ensemble, unless the design's
    parameters cannot be hashed (a :class:`~kite_ros.aero.TabulatedAero`'s arrays): its
    tables are built for each batch.
    """

    def __init__(self, name: str, law: Pid | Lqr, reset: BatchMeasurement) -> None:
        params, setpoint = law.params, law.setpoint
        starts = np.argmin(np.abs(WIND_GRID[:, None] - reset.wind[None, :]), axis=0)
        keys: list[tuple[int, bool, int, float]] = []
        branches: dict[tuple[int, bool], np.ndarray] = {}
        tops = {int(i): envelope_top(params, float(WIND_GRID[i])) for i in np.unique(starts)}
        for k in range(reset.wind.size):
            start, theta = int(starts[k]), float(reset.theta[k])
            high = theta > tops[start]
            if (start, high) not in branches:
                aim, _ = reachable_setpoint(params, setpoint, float(WIND_GRID[start]), theta)
                branches[start, high] = np.array(pitch_roots(
                    params, math.asin(aim / params.l), float(WIND_GRID[start])))
            roots = branches[start, high]
            root = int(np.argmin(np.abs(roots - theta))) if roots.size else -1
            keys.append((start, high, root, float(reset.delta[k])))
        self.groups: list[tuple[WindTable, np.ndarray]] = []
        #: Kites whose law could not be reset (``reset`` raises ``ValueError``), (N,).
        self.failed = np.zeros(reset.wind.size, dtype=bool)
        #: Each kite's group (an index in :attr:`groups`; -1 where the law was not reset).
        self.group = np.full(reset.wind.size, -1)
        design: tuple[Any, ...] = (name, params, law.limits, setpoint, law.period)
        cache: dict[tuple[Any, ...], WindTable | None] = _TABLE_CACHE
        try:
            hash(design)
        except TypeError:  # a TabulatedAero's arrays: built every time, as memoized does
            design, cache = (), {}
        for key in sorted(set(keys)):
            members = np.array([k for k, other in enumerate(keys) if other == key])
            cached = (*design, *key)
            if cached not in cache:
                try:
                    cache[cached] = law.schedule.build(
                        _measurement(reset, int(members[0])), setpoint)
                except ValueError:
                    cache[cached] = None
            table = cache[cached]
            if table is None:
                self.failed[members] = True
            else:
                self.group[members] = len(self.groups)
                self.groups.append((table, members))
        # The groups' rows on one grid, (groups · grid winds, columns), filled as they are
        # built; the rows each group has in it (first, last; first > last: none yet), and the
        # grid rows asked of its table so far (asking again for those builds nothing).
        count = len(self.groups)
        self._rows = np.zeros((0, 0))
        self._first = np.zeros(count, dtype=int)
        self._last = np.full(count, -1)
        self._asked = (np.full(count, WIND_GRID.size), np.full(count, -1))
        # The kites that have a table, ordered by group, and where each group's begin there.
        self._answering = np.flatnonzero(self.group >= 0)
        self._order = np.argsort(self.group[self._answering], kind="stable")
        self._begins = np.searchsorted(self.group[self._answering][self._order],
                                       np.arange(count))

    def _grow(self, wind: np.ndarray, group: np.ndarray, columns: int, every: bool
              ) -> np.ndarray:
        """Build the rows ``WindTable.at`` would build for each group's winds; copy them in.

        ``every``: ``wind`` is that of every kite with a table (else of those in ``group``).
        Returns each wind's grid interval (the index of the grid wind at or below it; -1
        below the grid).
        """
        grid = WIND_GRID.size
        if self._rows.shape[1] != columns:
            self._rows = np.zeros((len(self.groups) * grid, columns))
            self._last[:] = -1
        i = np.searchsorted(WIND_GRID, wind, side="right") - 1
        if every:
            ordered = i[self._order]
            low = np.minimum.reduceat(ordered, self._begins)
            high = np.maximum.reduceat(ordered, self._begins)
        else:
            low = np.full(len(self.groups), grid)
            high = np.full(len(self.groups), -1)
            np.minimum.at(low, group, i)
            np.maximum.at(high, group, i)
        # As WindTable.at: rows up to the one past the highest wind, down to the lowest's.
        up, down = np.minimum(high + 1, grid - 1), np.maximum(low, 0)
        asked_down, asked_up = self._asked
        grows = (high >= 0) & ((up > asked_up) | (down < asked_down))
        for g in np.flatnonzero(grows):
            table = self.groups[g][0]
            # WindTable.at's own extension (private: the batch reads the table's rows itself).
            table._extend(1, int(up[g]))
            table._extend(-1, int(down[g]))
            asked_up[g], asked_down[g] = max(asked_up[g], up[g]), min(asked_down[g], down[g])
            if (table.first, table.last) != (self._first[g], self._last[g]):
                for k in range(table.first, table.last + 1):
                    self._rows[g * grid + k] = table._rows[k]
                self._first[g], self._last[g] = table.first, table.last
        return i

    def locate(self, wind: np.ndarray, columns: int) -> _Located:
        """Where ``WindTable.at`` of each kite's group reads its rows at ``wind`` (N,).

        Builds the rows it needs first (rows of ``columns`` values). The index half of
        :meth:`at`; :func:`interpolate` is the arithmetic half.
        """
        valid = np.isfinite(wind) & ~self.failed
        answering = np.flatnonzero(valid)
        every = answering.size == wind.size
        if not answering.size:
            return _Located(valid, answering, every, *(np.zeros(0),) * 6,
                            *(np.zeros(0, dtype=int),) * 2)
        w, g = (wind, self.group) if every else (wind[answering], self.group[answering])
        i = self._grow(w, g, columns, answering.size == self._answering.size)
        first, last = self._first[g], self._last[g]
        single = first == last
        # Off the rows the edge's wind: its row exactly (s is 0 or 1), no slope. The clamped
        # wind's interval is the wind's own held to the rows' (w is finite).
        i = np.minimum(np.maximum(i, first), last - 1)
        if single.any():
            i = np.where(single, first, i)
            above_i = np.where(single, first, i + 1)
        else:
            above_i = i + 1
        base = g * WIND_GRID.size
        return _Located(valid, answering, every, w, WIND_GRID[first], WIND_GRID[last],
                        WIND_GRID[i], WIND_GRID[above_i], single, base + i, base + above_i)

    def at(self, wind: np.ndarray, columns: int) -> tuple[Scheduled, np.ndarray]:
        """The schedules at ``wind`` (``GainSchedule.at`` on N kites), and where they answer.

        A row has ``columns`` values. Where the law does not answer (it could not be reset,
        or the wind is not finite: ``Pid.update``/``Lqr.update`` raise) the values are zeros.
        ``WindTable.at`` of every group at once: its operations, kite by kite, on the groups'
        rows stacked (``test_ensemble`` checks it bit for bit).
        """
        found = self.locate(wind, columns)
        valid, answering = found.valid, found.answering
        if answering.size:
            with np.errstate(invalid="ignore", divide="ignore"):
                row, slope, outside = interpolate(
                    found.wind, found.lo, found.hi, found.grid_below, found.grid_above,
                    found.single, self._rows[found.below].T, self._rows[found.above].T, np)
            if found.every:
                return Scheduled.of_columns(row, slope, outside), valid
        rows = np.zeros((columns, wind.size))
        slopes = np.zeros((columns, wind.size))
        off = np.zeros(wind.size, dtype=bool)
        if answering.size:
            rows[:, answering], slopes[:, answering], off[answering] = row, slope, outside
        return Scheduled.of_columns(rows, slopes, off), valid


class _Located(NamedTuple):
    """:meth:`_Tables.locate`: the answering kites' winds, rows and grid winds (m/s)."""

    valid: np.ndarray  # (N,): the kite's law answers
    answering: np.ndarray  # the indices of those kites; the other fields are theirs
    every: bool  # every kite answers
    wind: np.ndarray
    lo: np.ndarray  # the lowest and highest grid wind of the group's rows
    hi: np.ndarray
    grid_below: np.ndarray  # the grid winds of the rows interpolated between
    grid_above: np.ndarray
    single: np.ndarray  # the group has a single row
    below: np.ndarray  # those rows' indices in the stacked rows
    above: np.ndarray


def interpolate(wind: Any, lo: Any, hi: Any, grid_below: Any, grid_above: Any, single: Any,
                below: Any, above: Any, xp: Any) -> tuple[Any, Any, Any]:
    """``WindTable.at``'s interpolation of the rows ``below`` and ``above``, columns first.

    ``wind`` clamped to [``lo``, ``hi``] (m/s) and interpolated between ``grid_below`` and
    ``grid_above``; ``single``: the table has one row (``below``). Returns the row, its slope
    per m/s (zero off the rows) and whether the wind is off them. On N kites the rows are
    (columns, N) and the rest (N,); traced (``xp`` of :mod:`kite_ros.compiled`), one kite's:
    the rows object arrays of traced floats.
    """
    outside = (wind < lo) | (wind > hi)
    clamped = xp.minimum(xp.maximum(wind, lo), hi)
    width = grid_above - grid_below
    s = (clamped - grid_below) / width
    row = (1.0 - s) * below + s * above
    slope = xp.where(outside, 0.0, (above - below) / width)
    return xp.where(single, below, row), xp.where(single, 0.0, slope), outside


#: Tables by (law, params, limits, setpoint, period, start grid index, side of the top,
#: pitch root, δ); ``None`` where the law cannot be reset.
_TABLE_CACHE: dict[tuple[Any, ...], WindTable | None] = {}


def _measurement(m: BatchMeasurement, k: int) -> Measurement:
    """Kite ``k``'s reading as the scalar laws take it (the time does not enter them)."""
    return Measurement(0.0, *(float(v[k]) for v in m))


class _BatchLaw:
    """What the batch laws share: the scalar law they vectorise, limits, state per kite.

    A period's update is :meth:`period_update` (the law's formulas, ``xp`` numpy or traced) on
    the schedule :meth:`_Tables.at` gives, then the envelope guard's pull-back of the capped
    commands (``GainSchedule.pull_back``); with :attr:`kernel` set, the lookup's arithmetic
    and :meth:`period_update` run compiled (:func:`kite_ros.compiled.law_kernel`), traced from
    them.
    """

    #: The law's constants (:attr:`constants`), inputs of its compiled update.
    CONSTANTS: tuple[str, ...] = ("setpoint", "period", "delta_lo", "delta_hi", "r_lo", "r_hi")
    #: The per-kite state :meth:`period_update` takes and returns beside the reading.
    STATE: tuple[str, ...] = ("integral",)
    #: What :meth:`period_update` returns, by name, before the new state.
    OUTPUTS = ("delta", "r", "delta_saturated", "r_saturated", "capped", "top", "delta_ref",
               "r_ref")

    def __init__(self, name: str, law: Pid | Lqr, n: int) -> None:
        self.name = name
        self.law = law
        self.limits: ActuatorLimits = law.limits
        self.setpoint = float(law.setpoint)
        self.period = float(law.period)
        self.uses_r = law.limits.r_range is not None
        self.integral = np.zeros(n)
        self.tables: _Tables | None = None
        #: The envelope guard's solver of all capped commands at once (compiled), or None:
        #: ``GainSchedule.protect``'s ``brentq``, command by command.
        self.crossings: Callable[..., np.ndarray] | None = None
        #: The compiled update (:func:`kite_ros.compiled.law_kernel`), or None: numpy's.
        self.kernel: Callable[..., np.ndarray] | None = None
        r_lo, r_hi = law.limits.r_range or (math.nan, math.nan)
        #: The values of :attr:`CONSTANTS` (rad, m, s, and the gains).
        self.constants = dict(zip(self.CONSTANTS, (
            self.setpoint, self.period, *law.limits.delta_range, r_lo, r_hi,
            *self._gains())))

    def _gains(self) -> tuple[float, ...]:
        return ()

    @property
    def columns(self) -> int:
        """The values of a row of the law's table: the schedule's head and the law's own."""
        return _HEAD + 2

    def period_update(self, c: Any, design: Any, at: Scheduled, m: Any, state: dict[str, Any],
                      valid: Any, xp: Any) -> dict[str, Any]:
        """One period of the law on the schedule ``at``: :attr:`OUTPUTS` and the new state.

        ``c`` holds :attr:`CONSTANTS`, ``design`` is the design kite, ``m`` the reading,
        ``state`` :attr:`STATE` and ``valid`` where the law answers: (N,) arrays with
        ``xp`` numpy, one kite's traced floats with a traced ``xp``.
        """
        raise NotImplementedError

    def update(self, m: BatchMeasurement) -> tuple[np.ndarray, ...]:
        """(δ, r, δ saturated, r saturated, answered): the scalar law's ``update`` per kite.

        Where the law does not answer (the scalar law raises) the outputs are meaningless
        and the state is kept.
        """
        assert self.tables is not None
        n = m.wind.size
        state = {name: getattr(self, name) for name in self.STATE}
        if self.kernel is not None:
            out = self._compiled(m, state)
        else:
            at, valid = self.tables.at(m.wind, self.columns)
            c = SimpleNamespace(**self.constants)
            with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
                values = self.period_update(c, self.law.params, at, m, state, valid, np)
            # (N,) arrays, where a formula gave a constant (no r: r never saturates).
            out = {name: np.broadcast_to(value, (n,)).astype(bool if name in _FLAGS else float)
                   for name, value in values.items()}
            out["valid"] = valid
        for name in self.STATE:
            setattr(self, name, out[name])
        delta, r = self.pull_back(out, m.wind)
        return delta, r, out["delta_saturated"], out["r_saturated"], out["valid"]

    def pull_back(self, out: dict[str, Any], wind: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The commands (δ rad, r m) of the outputs ``out``, those it capped pulled back.

        ``GainSchedule.pull_back`` at the measured ``wind`` (m/s), by :attr:`crossings`.
        """
        delta, r = out["delta"], out["r"]
        if out["capped"].any():
            delta, r, _ = self.law.schedule.pull_back(out["capped"], wind, out["top"],
                                                      out["delta_ref"], out["r_ref"], delta,
                                                      r, self.crossings)
        return delta, r

    def _compiled(self, m: BatchMeasurement, state: dict[str, Any]) -> dict[str, Any]:
        """:meth:`update`'s outputs and state from the compiled kernel (:attr:`kernel`)."""
        assert self.tables is not None and self.kernel is not None
        n = m.wind.size
        found = self.tables.locate(m.wind, self.columns)
        inputs = np.empty((len(LAW_INPUTS) + len(self.STATE), n))
        for j, value in enumerate(m):
            inputs[j] = value
        inputs[len(m)] = found.valid
        rows = inputs[len(m) + 1:len(LAW_INPUTS)]
        located = (found.lo, found.hi, found.grid_below, found.grid_above, found.single)
        if found.every:
            for j, value in enumerate(located):
                rows[j] = value
            below, above = found.below, found.above
        else:  # the others read the first row, to no effect: their law does not answer
            below, above = np.zeros(n, dtype=np.int64), np.zeros(n, dtype=np.int64)
            rows[:] = 0.0
            rows[-1] = 1.0  # single
            for j, value in enumerate(located):
                rows[j, found.answering] = value
            below[found.answering], above[found.answering] = found.below, found.above
        for j, name in enumerate(self.STATE):
            inputs[len(LAW_INPUTS) + j] = state[name]
        table = self.tables._rows
        if table.shape[0] == 0:  # no kite has a table: nothing to read
            table = np.zeros((1, self.columns))
        out = self.kernel(inputs, table, np.ascontiguousarray(below, dtype=np.int64),
                          np.ascontiguousarray(above, dtype=np.int64))
        result: dict[str, Any] = dict(zip((*self.OUTPUTS, *self.STATE), out))
        for name in _FLAGS:
            result[name] = result[name] != 0.0
        result["valid"] = found.valid
        return result

    def _capped(self, design: Any, m: Any, at: Scheduled, delta: Any, r: Any, xp: Any) -> Any:
        """Whether the envelope guard pulls the command back (``GainSchedule.protect``)."""
        return envelope_capped(design, m.wind, at.top, at.point[0], at.point[1], at.point[3],
                               delta, r, xp)


def _clamp(want: Any, lo: Any, hi: Any, trim_saturated: Any, xp: Any) -> tuple[Any, Any]:
    """``want`` held to [``lo``, ``hi``], and whether it saturated there.

    Saturated: clamped by more than rounding, or on a stop where the trim itself is saturated
    (``trim_saturated``), as the scalar laws.
    """
    held = xp.minimum(xp.maximum(want, lo), hi)
    return held, (abs(held - want) > SATURATION_TOL) | (
        trim_saturated & ((held == lo) | (held == hi)))


#: The flags among a batch law's outputs (the compiled update gives them as 0.0 or 1.0).
_FLAGS = ("delta_saturated", "r_saturated", "capped")
#: The inputs of a batch law's compiled update, kite by kite, before its state: the reading
#: (:class:`BatchMeasurement`), whether the law answers, and :class:`_Located`'s winds.
LAW_INPUTS = (*BatchMeasurement._fields, "valid", "lo", "hi", "grid_below", "grid_above",
              "single")


class BatchPid(_BatchLaw):
    """:class:`~kite_ros.control.pid.Pid` on N kites (its gains, tables and formulas)."""

    CONSTANTS = (*_BatchLaw.CONSTANTS, "k_proportional", "k_integral", "k_derivative",
                 "tracking_time")

    def _gains(self) -> tuple[float, ...]:
        assert isinstance(self.law, Pid)
        k = self.law.gains
        return (k.proportional, k.integral, k.derivative, k.tracking_time)

    def reset(self, m: BatchMeasurement) -> None:
        """Clear the integrals; the tables follow the flights (``Pid.reset``)."""
        self.integral = np.zeros(m.wind.size)
        self.tables = _Tables(self.name, self.law, m)

    def period_update(self, c: Any, design: Any, at: Scheduled, m: Any, state: dict[str, Any],
                      valid: Any, xp: Any) -> dict[str, Any]:
        """``Pid.update``'s formulas (see :meth:`_BatchLaw.period_update`)."""
        integral = state["integral"]
        delta_ref, r_ref = at.point[0], at.point[1]
        g_delta, g_r = at.extra[0], at.extra[1]
        trim_delta_saturated = at.delta_saturated | at.off_table
        trim_r_saturated = at.r_saturated | at.off_table
        g_delta = xp.copysign(xp.maximum(abs(g_delta), _MIN_SENSITIVITY), g_delta)
        error = m.altitude_q - c.setpoint
        error_rate = design.l * xp.cos(m.gamma) * m.gamma_rate
        wanted = -(c.k_proportional * error + integral + c.k_derivative * error_rate)
        want_delta = delta_ref + wanted / g_delta
        delta, delta_saturated = _clamp(want_delta, c.delta_lo, c.delta_hi, trim_delta_saturated,
                                        xp)
        applied = (delta - delta_ref) * g_delta
        r, r_saturated = m.r, False
        if self.uses_r:
            moves = abs(g_r) > 0
            divisor = xp.where(moves, g_r, 1.0)
            want_r = r_ref + (wanted - applied) / divisor
            clamped, clamped_saturated = _clamp(want_r, c.r_lo, c.r_hi, trim_r_saturated, xp)
            r = xp.where(moves, clamped, m.r)
            r_saturated = moves & clamped_saturated
            applied = xp.where(moves, applied + (r - r_ref) * g_r, applied)
        capped = self._capped(design, m, at, delta, r, xp)
        held = valid & ~(at.off_table | capped)  # elsewhere the setpoint is not held
        step = c.period * (c.k_integral * error - (applied - wanted) / c.tracking_time)
        lost = at.off_table | capped
        return {"delta": delta, "r": r, "delta_saturated": delta_saturated | lost,
                "r_saturated": r_saturated | (lost & self.uses_r), "capped": capped,
                "top": at.top, "delta_ref": delta_ref, "r_ref": r_ref,
                "integral": xp.where(held, integral + step, integral)}


class BatchLqr(_BatchLaw):
    """:class:`~kite_ros.control.lqr.Lqr` on N kites (its tables of trims and gains)."""

    STATE = ("integral", "wind")

    def __init__(self, name: str, law: Pid | Lqr, n: int) -> None:
        super().__init__(name, law, n)
        self.wind = np.zeros(n)
        self.states = len(state_names(self.limits))
        self.inputs = 2 if self.uses_r else 1

    @property
    def columns(self) -> int:
        """The values of a row of the law's table: the schedule's head and the gains."""
        return _HEAD + self.inputs * self.states

    def reset(self, m: BatchMeasurement) -> None:
        """Clear the integrals, take the winds; the tables follow the flights (``Lqr.reset``)."""
        self.integral = np.zeros(m.wind.size)
        self.wind = m.wind.copy()
        self.tables = _Tables(self.name, self.law, m)

    def period_update(self, c: Any, design: Any, at: Scheduled, m: Any, state: dict[str, Any],
                      valid: Any, xp: Any) -> dict[str, Any]:
        """``Lqr.update``'s formulas (see :meth:`_BatchLaw.period_update`)."""
        integral, wind = state["integral"], state["wind"]
        wind_rate = (m.wind - wind) / c.period
        delta_ref, r_ref, gamma_ref, theta_ref = at.point
        delta_rate_ref, r_rate_ref, _, theta_rate_ref = at.rate * wind_rate
        deviation = [m.gamma - gamma_ref, m.gamma_rate, m.theta - theta_ref,
                     m.theta_rate - theta_rate_ref, m.delta - delta_ref,
                     m.delta_rate - delta_rate_ref]
        if self.uses_r:
            deviation += [m.r - r_ref, m.r_rate - r_rate_ref]
        deviation.append(integral)
        # u = −K (z − z*), K row by row in the table's columns; summed in the states' order.
        gain = at.extra
        u = [-functools.reduce(operator.add, (gain[i * self.states + j] * deviation[j]
                                              for j in range(self.states)))
             for i in range(self.inputs)]
        delta, delta_saturated = _clamp(delta_ref + u[0], c.delta_lo, c.delta_hi,
                                        at.delta_saturated, xp)
        # As Lqr.update: a trim on a stop, or off the table, is a saturation too.
        delta_saturated = delta_saturated | at.off_table
        r, r_saturated = m.r, False
        if self.uses_r:
            r, r_saturated = _clamp(r_ref + u[1], c.r_lo, c.r_hi, at.r_saturated, xp)
            r_saturated = r_saturated | at.off_table
        capped = self._capped(design, m, at, delta, r, xp)
        delta_saturated = delta_saturated | capped
        r_saturated = r_saturated | (capped & self.uses_r)
        error = m.altitude_q - c.setpoint
        holds = valid & ~(delta_saturated | r_saturated)
        return {"delta": delta, "r": r, "delta_saturated": delta_saturated,
                "r_saturated": r_saturated, "capped": capped, "top": at.top,
                "delta_ref": delta_ref, "r_ref": r_ref,
                "integral": xp.where(holds, integral + error * c.period, integral),
                "wind": xp.where(valid, m.wind, wind)}


#: The laws :func:`fly_batch` vectorises, by name.
BATCH_LAWS: dict[str, tuple[type[Pid] | type[Lqr], type[BatchPid] | type[BatchLqr]]] = {
    "pid": (Pid, BatchPid),
    "lqr": (Lqr, BatchLqr),
}


@dataclass(frozen=True)
class BatchMetrics:
    """What :func:`fly_batch` measures of each flight, (N,) arrays; e = Q − setpoint (m).

    Attributes
    ----------
    peak_error, rms_error, final_error
        max |e| and √(mean e²) over the samples from the settling time on (NaN if the flight
        ended before), e at the last sample (m).
    time_at_limits
        Time with an actuator at a limit the law wanted to pass (s).
    delta_travel, r_travel
        Σ|Δδ| (rad) and Σ|Δr| (m) of the applied bridle.
    stalled, slack
        |α| past the stall angle / a negative line tension at some control instant.
    frozen
        Index in :data:`FROZEN_CODES`: why the simulation froze (0: it did not).
    law_errors
        Times the law stopped answering (``"law_error"`` events of ``closed_loop``: the last
        command is held until it answers again).
    duration
        Time flown (s) until the end or the freeze.
    reset_failed
        The law could not be reset on the first reading (``fly_on`` raises ``ValueError``
        there): the other metrics of that flight mean nothing.

    """

    peak_error: np.ndarray
    rms_error: np.ndarray
    final_error: np.ndarray
    time_at_limits: np.ndarray
    delta_travel: np.ndarray
    r_travel: np.ndarray
    stalled: np.ndarray
    slack: np.ndarray
    frozen: np.ndarray
    law_errors: np.ndarray
    duration: np.ndarray
    reset_failed: np.ndarray


def fly_batch(plant: BatchKite, params: KiteParams, law: str, limits: ActuatorLimits,
              setpoint: float, x0: np.ndarray, delta0: float, wind_mid: np.ndarray,
              wind_control: np.ndarray, t_final: float, rate_hz: float = 20.0,
              wind_noise: np.ndarray | None = None, lag: np.ndarray | None = None,
              dt: float = 0.01, settle: float = 0.0, kernel: str | None = None,
              fused: bool = True) -> BatchMetrics:
    """Fly N kites ``plant`` under ``law`` (``"pid"`` or ``"lqr"``, designed on ``params``).

    The flights are those of :func:`kite_ros.control.fly.fly_on` with ``x0`` (4, N), δ
    starting at ``delta0`` (rad) and the motors of ``limits``' ranges, and with
    ``DelayedSensors(lag, Anemometer(noise))``: ``wind_mid`` (steps, N) is the true wind at
    each physics step's middle, ``wind_control`` (K, N) at each control instant (K = steps /
    steps per period + 1), ``wind_noise`` (K + 1, N) the anemometer's noise (m/s) of the reset
    reading and of each control instant, ``lag`` (N,) the sensors' delay in whole control
    periods (``DelayedSensors`` rounds a delay up to them). The peak and RMS errors are those
    from ``settle`` (s) on. ``kernel`` (``auto``, ``numba``, ``numpy``, ``simd``; ``None``: the
    ``KITE_ROS_KERNEL`` variable, see :func:`kite_ros.compiled.kernel_choice`) chooses how the
    physics steps between control instants run: compiled (numba, one flight at a time, or C in
    vector lanes, :mod:`kite_ros.simd`) or on numpy arrays (the reference); with numba or simd
    the laws' update runs compiled too, on the same kernel (:func:`kite_ros.compiled.law_kernel`:
    the schedule's interpolation, the formulas, the envelope guard's test), and the guard's
    root-finding is numba's (:func:`kite_ros.compiled.guard_crossings`) where numba imports,
    else the scalar laws' ``brentq``. With simd and ``fused`` the control instants run in one
    C loop too (:class:`kite_ros.simd.Periods`: the readings, the lookup's indices, the law,
    the selects and the physics), which hands an instant back only for the guard's pull-back
    or for table rows to build; ``fused=False`` runs the loop here, one call of each kernel an
    instant (the same floats: ``test_simd`` checks it bit for bit). Returns
    :class:`BatchMetrics`.
    """
    scalar_law, batch_law = BATCH_LAWS[law]
    period = 1.0 / rate_hz
    steps_per_period = round(period / dt)
    steps = round(t_final / dt)
    n = x0.shape[1]
    controls = steps // steps_per_period + 1
    if wind_mid.shape != (steps, n) or wind_control.shape != (controls, n):
        raise ValueError(f"winds must be ({steps}, {n}) and ({controls}, {n}), got "
                         f"{wind_mid.shape} and {wind_control.shape}")
    choice = _kernel(plant, kernel)
    physics = _physics(plant, choice)
    # The winds flight by flight, one row a flight (the kernel reads them so; a transposed
    # array, as run_task gives, is not copied).
    wind_by_kite = np.ascontiguousarray(wind_mid.T, dtype=float)
    noise = np.zeros((controls + 1, n)) if wind_noise is None else wind_noise
    lags = np.zeros(n, dtype=int) if lag is None else np.asarray(lag, dtype=int)
    built = make_law(law, params, limits, setpoint, period, {law: scalar_law})
    controller = batch_law(law, built, n)  # type: ignore[arg-type]
    if choice in ("numba", "simd") and numba_available() and compiles(params.aero):
        controller.crossings = guard_crossings(params)
    if choice in ("numba", "simd") and compiles(params.aero):
        controller.kernel = law_kernel(choice, controller)
    motor = MotorParams(delta_min=limits.delta_range[0], delta_max=limits.delta_range[1])
    reel = None if limits.r_range is None else ReelParams(r_min=limits.r_range[0],
                                                          r_max=limits.r_range[1])
    r_fixed = np.broadcast_to(np.asarray(plant.r, dtype=float), (n,))
    # The flights' state and metrics, one column a flight (rows: compiled.STATE_ROWS and
    # METRIC_ROWS); both physics paths advance them in place.
    state = np.zeros((len(STATE_ROWS), n))
    state[_S["gamma"]:_S["theta_rate"] + 1] = x0
    for row in ("delta", "motor_position", "motor_command"):
        state[_S[row]] = float(delta0)
    for row in ("r", "reel_position", "reel_command"):
        state[_S[row]] = r_fixed
    state[_S["wind"]] = wind_control[0]
    metrics = np.zeros((len(METRIC_ROWS), n))
    metrics[_M["alive"]] = 1.0
    size = int(lags.max()) + 1
    fields_count = len(BatchMeasurement._fields)
    history = np.empty((size, fields_count, n))
    # Where field f of kite j lies in a slot of the history, flattened: a delayed reading is
    # one gather from the flat history, (late mod size) slots on.
    offsets = np.arange(fields_count)[:, None] * n + np.arange(n)
    history_flat = history.reshape(-1)

    def true_reading(k: int, noise_row: int, into: np.ndarray) -> np.ndarray:
        # The wind and the altitude of Q; the other fields are the state's rows of their name
        # (simd.periods_source reads them so too).
        np.add(wind_control[k], noise[noise_row], out=into[_READ["wind"]])
        np.multiply(plant.l, np.sin(state[_S["gamma"]]), out=into[_READ["altitude_q"]])
        for field, row in _READ_ROWS:
            into[field] = state[row]
        return into

    def reading(k: int) -> BatchMeasurement:
        true_reading(k, k + 1, history[k % size])
        late = k - lags
        chosen = history_flat[(late % size) * (fields_count * n) + offsets]
        if k < size - 1:  # some readings still from before the first: the reset's
            chosen = np.where(late >= 0, chosen, first_reading)
        return BatchMeasurement(*chosen)

    first = math.ceil(settle / dt - 1e-9)
    law_errors = np.zeros(n, dtype=np.int64)
    failing = np.zeros(n)  # 1.0 where the law did not answer at the last instant

    def instant(k: int) -> None:
        """Control instant k: the law's update on the reading, then the period's physics."""
        begin = k * steps_per_period
        delta, r, d_sat, r_sat, valid = controller.update(reading(k))
        alive = metrics[_M["alive"]] > 0.0
        answered = valid & alive
        law_errors[:] += alive & ~valid & (failing == 0.0)
        failing[:] = ~valid
        for row, value in (("motor_command", delta), ("reel_command", r)):
            state[_S[row]] = np.where(answered, value, state[_S[row]])
        metrics[_M["saturated"]] = np.where(answered, d_sat | r_sat, metrics[_M["saturated"]])
        physics(state, metrics, wind_by_kite, begin, min(begin + steps_per_period, steps + 1),
                steps, first, float(setpoint), float(dt), motor, reel)

    with np.errstate(invalid="ignore", over="ignore", divide="ignore"):
        first_reading = true_reading(0, 0, np.empty((fields_count, n)))
        controller.reset(BatchMeasurement(*first_reading))
        tables = controller.tables
        assert tables is not None
        in_c = None
        if fused and choice == "simd" and controller.kernel is not None:
            in_c = _CPeriods(controller, plant, state, metrics, wind_by_kite, wind_control,
                             noise, lags, history, first_reading, law_errors, failing,
                             (steps, steps_per_period, first, float(setpoint), float(dt)),
                             motor, reel)
        k = 0
        while k < controls:
            if in_c is None:
                instant(k)
                k += 1
            else:
                k = in_c.fly(k, controls, instant)
    m = dict(zip(METRIC_ROWS, metrics))
    none = m["settled"] == 0
    return BatchMetrics(peak_error=np.where(none, np.nan, m["peak"]),
                        rms_error=np.where(none, np.nan,
                                           np.sqrt(m["square"] / np.maximum(m["settled"], 1))),
                        final_error=m["final"].copy(),
                        time_at_limits=m["at_limits"] * dt, delta_travel=m["delta_travel"].copy(),
                        r_travel=m["r_travel"].copy(), stalled=m["stalled"] > 0,
                        slack=m["slack"] > 0, frozen=m["frozen"].astype(int),
                        law_errors=law_errors, duration=(m["samples"] - 1) * dt,
                        reset_failed=tables.failed)


_S = {name: k for k, name in enumerate(STATE_ROWS)}
_M = {name: k for k, name in enumerate(METRIC_ROWS)}
_READ = {name: k for k, name in enumerate(BatchMeasurement._fields)}
#: The reading's fields that are copies of the state's rows of the same name: all but the
#: wind (the anemometer's, not the simulator's ``wind`` row) and the altitude of Q.
STATE_READINGS = tuple(name for name in BatchMeasurement._fields
                       if name in _S and name != "wind")
_READ_ROWS = tuple((_READ[name], _S[name]) for name in STATE_READINGS)


class _CPeriods:
    """``fly_batch``'s control instants in C (:class:`kite_ros.simd.Periods`), on its arrays.

    :meth:`fly` runs instants in C until one needs Python: the envelope guard's pull-back
    (:meth:`_BatchLaw.pull_back`, then C resumes the instant), or a lookup that builds or
    copies table rows (:meth:`_Tables.locate`, then C flies the instant again; where that is
    not enough, ``fly_batch``'s own ``instant`` flies it). The law's state lives in
    :attr:`law_state` while C flies, in the law's attributes while Python does.
    """

    def __init__(self, law: _BatchLaw, plant: BatchKite, state: np.ndarray,
                 metrics: np.ndarray, winds: np.ndarray, wind_control: np.ndarray,
                 noise: np.ndarray, lags: np.ndarray, history: np.ndarray,
                 first_reading: np.ndarray, law_errors: np.ndarray, failing: np.ndarray,
                 sizes: tuple[int, int, int, float, float], motor: MotorParams,
                 reel: ReelParams | None) -> None:
        from kite_ros import simd

        tables = law.tables
        assert tables is not None
        self.law, self.tables = law, tables
        n, groups = state.shape[1], len(tables.groups)
        self.outputs = (*law.OUTPUTS, *law.STATE)
        self.x = np.zeros((len(LAW_INPUTS) + len(law.STATE), n))
        self.y = np.zeros((len(self.outputs), n))
        self.law_state = np.array([getattr(law, name) for name in law.STATE], dtype=float)
        #: Each group's table: its first and last rows, whether it may grow up and down.
        self.edges = np.zeros((4, groups), dtype=np.int64)
        steps, steps_per_period, first, setpoint, dt = sizes
        count = {"n": n, "size": history.shape[0], "steps": steps, "spp": steps_per_period,
                 "first": first, "grid": WIND_GRID.size, "groups": groups,
                 "stride": winds.shape[1], "setpoint": setpoint, "dt": dt}
        asked_down, asked_up = tables._asked
        arrays = {
            "P": param_table(plant, n), "S": state, "M": metrics, "winds": winds,
            "motor": _servo_row(motor), "reel": _servo_row(reel or motor),
            "wind_control": np.ascontiguousarray(wind_control, dtype=float),
            "noise": np.ascontiguousarray(noise, dtype=float), "history": history,
            "first_reading": first_reading, "failed": tables.failed.astype(float),
            "wind_grid": np.ascontiguousarray(WIND_GRID), "K": law_constants(law),
            "X": self.x, "Y": self.y, "law_state": self.law_state, "failing": failing,
            "lags": np.ascontiguousarray(lags, dtype=np.int64), "group": tables.group,
            "rows_first": tables._first, "rows_last": tables._last,
            "asked_down": asked_down, "asked_up": asked_up,
            "table_first": self.edges[0], "table_last": self.edges[1],
            "open_up": self.edges[2], "open_down": self.edges[3],
            "low": np.zeros(groups, dtype=np.int64), "high": np.zeros(groups, dtype=np.int64),
            "below": np.zeros(n, dtype=np.int64), "above": np.zeros(n, dtype=np.int64),
            "law_errors": law_errors, "R": self._rows()}
        self.periods = simd.Periods(law, count, arrays, simd.advance(
            plant.aero, reel is not None).function, simd.law_function(law))
        self._looked_up = -1  # the last instant whose lookup Python did

    def _rows(self) -> np.ndarray:
        rows = self.tables._rows
        return rows if rows.shape[0] else np.zeros((1, self.law.columns))

    def fly(self, k: int, controls: int, instant: Callable[[int], None]) -> int:
        """Fly from instant ``k`` on; returns the next instant to fly (``controls``: done)."""
        self.periods.point("R", self._rows())
        for g, (table, _) in enumerate(self.tables.groups):
            self.edges[:, g] = (table.first, table.last, table._open[1], table._open[-1])
        k, why = self.periods.run(k, controls, False)
        while why == 2:  # capped commands: the guard's pull-back, then the rest in C
            out = dict(zip(self.outputs, self.y))
            out["capped"] = out["capped"] != 0.0
            delta, r = self.law.pull_back(out, self.x[_READ["wind"]])
            self.y[self.outputs.index("delta")] = delta
            self.y[self.outputs.index("r")] = r
            k, why = self.periods.run(k, controls, True)
        if why == 1 and k != self._looked_up:
            # The lookup builds or copies rows: Python's (``locate`` on the wind read, which
            # C left in X), then C flies the instant from its reading again.
            self.tables.locate(self.x[_READ["wind"]].copy(), self.law.columns)
            self._looked_up = k
        elif why == 1:  # still not flyable in C (a group with no rows): Python's loop
            for j, name in enumerate(self.law.STATE):
                setattr(self.law, name, self.law_state[j].copy())
            instant(k)
            self.law_state[:] = [getattr(self.law, name) for name in self.law.STATE]
            k += 1
        return k
_Physics = Callable[[np.ndarray, np.ndarray, np.ndarray, int, int, int, int, float, float,
                     MotorParams, "ReelParams | None"], None]


def _kernel(plant: BatchKite, kernel: str | None) -> str:
    """:func:`fly_batch`'s kernel (``numba``, ``numpy``, ``simd``), compiled where possible."""
    choice = kernel_choice(kernel)
    if choice in ("numba", "simd") and not compiles(plant.aero):
        if (kernel or os.environ.get("KITE_ROS_KERNEL")) == choice:
            model = getattr(plant.aero, "model_type", type(plant.aero))
            raise CompileError(f"the {model.__name__} aerodynamic model has no "
                               f"compiled kernel: use the numpy one (KITE_ROS_KERNEL=numpy)")
        choice = "numpy"
    return choice


def _physics(plant: BatchKite, choice: str) -> _Physics:
    """The physics steps of :func:`fly_batch` on the kernel ``choice``."""
    if choice == "numpy":
        return functools.partial(_physics_numpy, plant)
    tables: dict[int, np.ndarray] = {}
    kernels: dict[bool, Callable[..., None]] = {}

    def kernel(uses_reel: bool) -> Callable[..., None]:
        """The compiled steps, with or without the reel (the SIMD kernel has one of each)."""
        if uses_reel not in kernels:
            if choice == "simd":
                from kite_ros import simd

                kernels[uses_reel] = simd.advance(plant.aero, uses_reel)
            else:
                kernels[uses_reel] = functools.partial(_numba_advance,
                                                       closed_loop_kernel(plant.aero), uses_reel)
        return kernels[uses_reel]

    def compiled(state: np.ndarray, metrics: np.ndarray, wind: np.ndarray, begin: int,
                 end: int, steps: int, first: int, setpoint: float, dt: float,
                 motor: MotorParams, reel: ReelParams | None) -> None:
        n = state.shape[1]
        if n not in tables:
            tables[n] = param_table(plant, n)
        kernel(reel is not None)(tables[n], state, metrics, wind, begin, end, steps, first,
                                 setpoint, dt, _servo_row(motor), _servo_row(reel or motor))

    return compiled


def _numba_advance(advance: Callable[..., None], uses_reel: bool, *arguments: Any) -> None:
    advance(*arguments, uses_reel)


def _servo_row(params: ServoParams) -> np.ndarray:
    lo, hi = params.range
    return np.array([params.natural_frequency, params.damping, params.rate_limit,
                     params.accel_limit, lo, hi])


def _physics_numpy(kites: Any, state: np.ndarray, metrics: np.ndarray, wind: np.ndarray,
                   begin: int, end: int, steps: int, first: int, setpoint: float, dt: float,
                   motor: MotorParams, reel: ReelParams | None) -> None:
    """Physics steps ``begin`` to ``end`` (excluded) of :func:`fly_batch`, on numpy arrays."""
    s = {name: state[k].copy() for k, name in enumerate(STATE_ROWS)}
    m = {name: metrics[k].copy() for k, name in enumerate(METRIC_ROWS)}
    period_flags(kites, s, m, np)
    for i in range(begin, end):
        sample_metrics(kites, s, m, setpoint, i >= first, np)
        if i == steps:
            break
        physics_step(kites, s, m, wind[:, i], dt, motor, reel, np)
    for k, name in enumerate(STATE_ROWS):
        state[k] = s[name]
    for k, name in enumerate(METRIC_ROWS):
        metrics[k] = m[name]


# fly_batch's flights between two control instants, one physics step at a time, on the rows
# of its state and metric arrays (``s``, ``m``: a value per row, each an (N,) array, or a
# traced float of one flight; compiled.STATE_ROWS and METRIC_ROWS), updated in place. The
# numpy path runs them on arrays; the compiled kernels are them traced
# (kite_ros.compiled.flight_steps), one flight at a time in numba or in C's vector lanes.
_BRIDLE_ROWS = ("delta", "r", "delta_rate", "delta_accel", "r_rate", "r_accel")
_KITE_ROWS = ("gamma", "gamma_rate", "theta", "theta_rate")


def period_flags(kites: Any, s: dict[str, Any], m: dict[str, Any], xp: Any) -> None:
    """The flight states the simulator reports, at a control instant: stall and slack line."""
    x = tuple(s[name] for name in _KITE_ROWS)
    bridle = Bridle(*(s[name] for name in _BRIDLE_ROWS))
    _, alpha = airflow(kites, x, bridle, s["wind"], xp)
    tension = line_tension(kites, x, bridle, s["wind"], xp)
    alive = m["alive"] > 0.0
    m["stalled"] = xp.where(alive, xp.where(abs(alpha) > kites.alpha_stall, 1.0, m["stalled"]),
                            m["stalled"])
    m["slack"] = xp.where(alive, xp.where(tension < 0.0, 1.0, m["slack"]), m["slack"])


def sample_metrics(kites: Any, s: dict[str, Any], m: dict[str, Any], setpoint: Any,
                   settling: bool, xp: Any) -> None:
    """One physics step's sample of the altitude error (m), on the flights alive.

    ``settling``: the step is past the settling time, so the peak and RMS count it.
    """
    error = kites.l * xp.sin(s["gamma"]) - setpoint
    alive = m["alive"] > 0.0
    m["samples"] = m["samples"] + xp.where(alive, 1.0, 0.0)
    m["final"] = xp.where(alive, error, m["final"])
    if settling:
        m["peak"] = xp.where(alive, xp.maximum(m["peak"], abs(error)), m["peak"])
        m["square"] = m["square"] + xp.where(alive, error * error, 0.0)
        m["settled"] = m["settled"] + xp.where(alive, 1.0, 0.0)
    m["at_limits"] = m["at_limits"] + xp.where(alive, xp.where(m["saturated"] > 0.0, 1.0, 0.0),
                                               0.0)


def physics_step(kites: Any, s: dict[str, Any], m: dict[str, Any], w: Any, dt: Any,
                 motor: Any, reel: Any, xp: Any) -> None:
    """One physics step ``dt`` (s) in the wind ``w`` (m/s): the servos, RK4, the freeze checks.

    A flight whose step is not finite, or crosses the zenith or the ground, is frozen at its
    last valid state (``m["frozen"]``: its code in :data:`FROZEN_CODES`); the servos step on.
    ``reel`` None: r is fixed (no reel).
    """
    alive = m["alive"] > 0.0
    x = tuple(s[name] for name in _KITE_ROWS)
    delta_s = servo_samples(motor, s["motor_position"], s["motor_rate"], s["motor_command"], dt,
                            xp)
    s["motor_position"], s["motor_rate"] = delta_s[2][0], delta_s[2][1]
    if reel is None:
        r_s: tuple[tuple[Any, Any, Any], ...] = ((s["r"], 0.0, 0.0),) * 3
    else:
        r_s = servo_samples(reel, s["reel_position"], s["reel_rate"], s["reel_command"], dt, xp)
        s["reel_position"], s["reel_rate"] = r_s[2][0], r_s[2][1]
    b0, b1, b2 = (Bridle(d[0], q[0], d[1], d[2], q[1], q[2]) for d, q in zip(delta_s, r_s))
    new = rk4_step(kites, x, dt, (b0, b1, b2), (w, w, w), xp)
    finite = xp.isfinite(new[0]) * xp.isfinite(new[1]) * xp.isfinite(new[2]) * xp.isfinite(new[3])
    events = flight_events(kites, new, b2, w, xp)
    reason = xp.where(finite, 0.0, 1.0)
    for code, name in enumerate(TERMINAL_EVENTS, start=2):
        reason = xp.where(reason > 0.0, reason, xp.where(events[name] <= 0.0, float(code), 0.0))
    stops = xp.where(alive, reason > 0.0, False)
    m["frozen"] = xp.where(stops, reason, m["frozen"])
    alive = xp.where(stops, False, alive)
    m["alive"] = xp.where(alive, 1.0, 0.0)
    for name, value in zip(_KITE_ROWS, new):
        s[name] = xp.where(alive, value, s[name])
    applied_delta, applied_r = s["delta"], s["r"]
    # The line is the design's fixed one (l None): only δ and r and their motion.
    for name, value in zip(_BRIDLE_ROWS, b2[:6]):
        s[name] = xp.where(alive, value, s[name])
    s["wind"] = xp.where(alive, w, s["wind"])
    m["delta_travel"] = m["delta_travel"] + xp.where(alive, abs(s["delta"] - applied_delta), 0.0)
    m["r_travel"] = m["r_travel"] + xp.where(alive, abs(s["r"] - applied_r), 0.0)


def lag_periods(delay: float, period: float) -> int:
    """Whole control periods by which ``DelayedSensors(delay)`` delays its readings."""
    return max(0, math.ceil((delay - 1e-9) / period))
