"""Nonlinear MPC of the kite on δ (and r, and the winch), with CasADi: Newton SQP, a dense QP.

No ROS here.

- Prediction model: the model's own equations (:func:`kite_ros.model.state_derivative` with
  ``xp=CASADI``, rheonomic terms included) driven by the bridle servos, each a second-order
  system δ̈ = ω_n² (δ_ref − δ) − 2 ζ ω_n δ̇ on the motor's command, with the servos of
  :class:`~kite_ros.control.law.ActuatorLimits` (their rate and acceleration limits become
  constraints). The measured δ̇, ṙ start the prediction.
- The ground winch, when ``limits.l_range`` is given: a third command, the line length, on the
  winch's servo (``limits.l_servo``: reel speed, acceleration and range limits, as the bridle's
  servos), l, l̇, l̈ entering the model as its rheonomic terms and Q = l·sin Γ the state's own
  l. The operating point is the cruise bridle (:attr:`NmpcParams.cruise_delta`) on the line
  that puts its Q on the setpoint; a line tension below :attr:`NmpcParams.tension_floor` and
  an |α| within :attr:`NmpcParams.stall_margin` of the stall are costed (one-sided, zero
  inside), and ``Command.line_length`` is the line commanded. Without ``l_range`` the law is
  the δ (and r) law, unchanged.
- Transcription: single shooting from the measured state, one interval per control period,
  RK4 with :attr:`NmpcParams.substeps` steps per interval; the commands are held over each
  interval (the motor's zero-order hold). Optionally coarse intervals after them
  (:attr:`NmpcParams.tail_intervals`), a whole number of periods each, one command each. The
  wind measured now is held over the horizon, or (:attr:`NmpcParams.wind_trend_window`)
  extrapolated on its recent trend, bounded.
- With the winch and :attr:`NmpcParams.hold_line`, the operating point keeps its line and
  takes the new wind with the bridle (δ and r; the high pitch of eq. 24 in a rising wind, as
  the optimal plan of :func:`kite_ros.analysis.winch_study.gust_bound` does);
  :attr:`NmpcParams.fold_margin` keeps that point off the top of the envelope in a lull.
- Constraints: the actuator ranges on commands and servo positions, the servo rate limits, and
  the servo acceleration limit at every node.
- Cost (dimensionless, each term over its scale): the error of the altitude of Q, l·sin Γ (m),
  l·Γ̇ (m/s), θ̇ (rad/s), the command moves, and a small pull of the commands to the
  operating point's: the equilibrium that holds the setpoint at the measured wind, with δ and r
  clear of their limits when r is a control (the pair that holds Q is not unique; this keeps
  both off their limits, and δ starts from the previous operating point's, not the kite's).
  The last node carries the infinite-horizon LQR cost-to-go about that point (discrete
  Riccati equation of the same transcription).
- Solver: sequential quadratic programming in the commands alone, warm-started from the
  previous plan shifted by one period, at most :attr:`NmpcParams.max_iterations` steps a
  period. Each step is a dense QP (DAQP) with the cost's exact Hessian (the dynamics'
  second-order term through the adjoints, eigenvalues clipped positive), the servo limits
  as linear constraints (the servo models are linear), and a backtracking line search. The
  prediction model, its derivatives and the cost are compiled to C once and cached on disk.
  Every command says what happened (:class:`NmpcCommand.status`): when the QP fails, the law
  falls back to the previous plan's next command, or holds the measured bridle when it has
  none.
"""

from __future__ import annotations

import hashlib
import logging
import math
import os
import shutil
import subprocess
import tempfile
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import Any, cast

import casadi
import numpy as np
from scipy.linalg import eigh
from scipy.optimize import brentq

from kite_ros.actuator import ServoParams
from kite_ros.control.law import ActuatorLimits, Command, Measurement, check_period, check_setpoint
from kite_ros.model import (
    Bridle,
    KiteParams,
    airflow,
    line_angle,
    line_tension,
    load_factor,
    lowest_wind_for_line_angle,
    pitch_balance,
    state_derivative,
)
from kite_ros.model.casadi_math import CASADI
from kite_ros.model.memo import memoized

__all__ = ["Nmpc", "NmpcCommand", "NmpcParams"]

#: Distance to a bound (rad or m) within which a command counts as on that limit.
_BOUND_TOL = 1e-6
#: Relative distance above the lowest wind that holds the setpoint within which the search grid
#: of the pitch may miss its two roots (they meet at the edge); the edge's own point is taken.
_EDGE_MARGIN = 0.01
#: Changes of wind (m/s), setpoint (m), r (m) and δ (rad) below which the operating point and
#: terminal cost are kept.
_REFERENCE_TOL = (1e-3, 1e-4, 1e-4, math.radians(0.1))
#: Fraction of each actuator's range, at either end, that the operating point keeps clear of
#: when r is a control, so that neither ends on a limit.
_BAND = 0.1
#: Solver options per QP solver (:attr:`NmpcParams.qp_solver`): quiet.
_QP_OPTIONS: dict[str, dict[str, Any]] = {
    "qpoases": {"printLevel": "none"},
    "osqp": {"osqp": {"verbose": False}},
}
#: How the generated C is compiled; -O1 builds in a fraction of -O2's time and runs as fast here.
_CFLAGS = ("-O1", "-shared", "-fPIC")

#: Doubling steps of :func:`_dare`, at most: 2⁶⁰ periods of the Riccati recursion.
_DARE_STEPS = 60

#: Smallest eigenvalue (relative to the largest) that :func:`_convexified` leaves.
_CONVEXIFY_FLOOR = 1e-8
#: Halvings of the Newton step, at most, in the backtracking line search on the cost.
_LINE_SEARCH_STEPS = 8

_LOG = logging.getLogger(__name__)

#: What :meth:`Nmpc._build` made, by configuration, least recently used first.
_BUILT: dict[tuple[Any, ...], dict[str, Any]] = {}
#: Configurations kept in :data:`_BUILT`, as many as :func:`_prediction_model` keeps.
_BUILT_SIZE = 32


def _cache_dir() -> Path:
    """Where compiled prediction models are kept: ``$XDG_CACHE_HOME/kite_ros/nmpc``."""
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "kite_ros" / "nmpc"


def _compiled(functions: list[casadi.Function], name: str) -> list[casadi.Function]:
    """``functions`` generated as C, compiled with the C compiler (``$CC``, else gcc), loaded.

    The shared object is cached in :func:`_cache_dir` under a hash of its source, the compiler
    flags and CasADi's version, so only the first law built for a kite pays the compiler; a
    change of the model or its parameters changes the source, hence the file. Without a
    compiler, or when it fails, the functions themselves are returned (CasADi's virtual machine:
    the same numbers, slower) and a warning is logged.
    """
    compiler = shutil.which(os.environ.get("CC") or "gcc")
    if compiler is None:
        _LOG.warning("NMPC: no C compiler (gcc or $CC) found; the prediction model is "
                     "interpreted, not compiled (slower)")
        return functions
    generator = casadi.CodeGenerator(f"{name}.c")
    for function in functions:
        generator.add(function)
    source = generator.dump()
    key = "\n".join([source, str(casadi.__version__), *_CFLAGS]).encode()  # type: ignore[attr-defined]
    directory = _cache_dir()
    library = directory / f"{name}_{hashlib.sha256(key).hexdigest()[:16]}.so"
    if not library.exists():
        try:
            directory.mkdir(parents=True, exist_ok=True)
            # Built aside and renamed into place, so that laws built in parallel never load a
            # half-written file.
            with tempfile.TemporaryDirectory(dir=directory) as build:
                c_file, built = Path(build) / f"{name}.c", Path(build) / f"{name}.so"
                c_file.write_text(source)
                subprocess.run([compiler, *_CFLAGS, str(c_file), "-o", str(built), "-lm"],
                               check=True, capture_output=True, timeout=600)
                os.replace(built, library)
        except (OSError, subprocess.SubprocessError) as error:
            detail = getattr(error, "stderr", b"") or b""
            _LOG.warning("NMPC: compiling the prediction model failed (%s %s); it is "
                         "interpreted instead (slower)", error, detail.decode(errors="replace"))
            return functions
    return [casadi.external(function.name(), str(library)) for function in functions]


def _servo_accelerations(servos: tuple[tuple[ServoParams, tuple[float, float]], ...],
                         zz: Any, uu: Any) -> list[Any]:
    """Each servo's acceleration (second-order response to its command ``uu[i]``)."""
    return [servo.natural_frequency ** 2 * (uu[i] - zz[4 + 2 * i])
            - 2.0 * servo.damping * servo.natural_frequency * zz[5 + 2 * i]
            for i, (servo, _) in enumerate(servos)]


def _bridle_of(moves_r: bool, l_command: int | None, zz: Any, acc: list[Any],
               r_fixed: Any) -> Bridle:
    """The bridle (and line) of the prediction's state ``zz`` with servo accelerations ``acc``."""
    if moves_r:
        bridle = Bridle(zz[4], zz[6], zz[5], acc[0], zz[7], acc[1])
    else:
        bridle = Bridle(zz[4], r_fixed, zz[5], acc[0])
    if l_command is not None:
        i = l_command
        bridle = bridle._replace(l=zz[4 + 2 * i], l_rate=zz[5 + 2 * i], l_accel=acc[i])
    return bridle


@memoized(maxsize=32)  # ~2.3 MB a model with the winch; the pure suite builds 22
def _prediction_model(params: KiteParams,
                      servos: tuple[tuple[ServoParams, tuple[float, float]], ...],
                      moves_r: bool, l_command: int | None, period: float, substeps: int,
                      tail_periods: int,
                      ) -> tuple[casadi.Function, casadi.Function | None,
                                 tuple[casadi.Function, ...]]:
    """The prediction model of :class:`Nmpc`: its RK4 step over a control period, the tail's.

    Returns the step (z, u, W0, r) → z, the tail's step over ``tail_periods`` periods (``None``
    for 0) and, per kind (the period's, then the tail's), the linearised step (the end, ∂/∂z,
    ∂/∂u), its curvature (the Hessian in (z, u) of λᵀ F, F the step: the second-order term of
    the dynamics) and the step alone. It depends on the kite, the servos and the transcription
    alone, not on the weights: laws that differ in those share it (memoized; CasADi functions
    are immutable), which the symbolic Hessians made ~40 % of a law's construction.
    """
    nu = len(servos)
    nz = 4 + 2 * nu
    z = casadi.SX.sym("z", nz)
    u = casadi.SX.sym("u", nu)
    wind = casadi.SX.sym("wind")
    r_fixed = casadi.SX.sym("r_fixed")

    def rhs(zz: Any, uu: Any) -> Any:
        acc = _servo_accelerations(servos, zz, uu)
        kite = state_derivative(params, [zz[i] for i in range(4)],
                                _bridle_of(moves_r, l_command, zz, acc, r_fixed), wind, CASADI)
        servo_rates = []
        for i in range(nu):
            servo_rates += [zz[5 + 2 * i], acc[i]]
        return casadi.vertcat(*kite, *servo_rates)

    h = period / substeps
    zk = z
    for _ in range(substeps):
        k1 = rhs(zk, u)
        k2 = rhs(zk + 0.5 * h * k1, u)
        k3 = rhs(zk + 0.5 * h * k2, u)
        k4 = rhs(zk + h * k3, u)
        zk = zk + h / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    step = casadi.Function("step", [z, u, wind, r_fixed], [zk])
    linearised = casadi.Function("linearised", [z, u, wind, r_fixed],
                                 [zk, casadi.jacobian(zk, z), casadi.jacobian(zk, u)])
    steps = [(zk, linearised)]
    tail = None
    if tail_periods:
        tail_end = z
        for _ in range(tail_periods):
            tail_end = step(tail_end, u, wind, r_fixed)
        tail = casadi.Function("tail_step", [z, u, wind, r_fixed], [tail_end])
        steps.append((tail_end, casadi.Function(
            "tail_linearised", [z, u, wind, r_fixed],
            [tail_end, casadi.jacobian(tail_end, z), casadi.jacobian(tail_end, u)])))
    adjoint = casadi.SX.sym("adjoint", nz)
    zu = casadi.vertcat(z, u)
    functions: list[casadi.Function] = []
    for i, (end, step_linearised) in enumerate(steps):
        prefix = "" if i == 0 else "tail_"
        step_zu = casadi.Function("s", [zu, wind, r_fixed], [casadi.vertcat(end)])
        weighted = casadi.dot(adjoint, step_zu(zu, wind, r_fixed))
        functions += [step_linearised, casadi.Function(
            f"{prefix}curvature", [zu, wind, r_fixed, adjoint],
            [casadi.hessian(weighted, zu)[0]]),
            casadi.Function(f"{prefix}step_only", [z, u, wind, r_fixed], [end])]
    return step, tail, tuple(functions)


@dataclass(frozen=True)
class NmpcParams:
    """Horizon, transcription, weights and solver limits of :class:`Nmpc`.

    Attributes
    ----------
    horizon
        Prediction horizon (s); a whole number of control periods.
    substeps
        RK4 steps per control period in the prediction.
    altitude_scale, climb_scale, pitch_rate_scale
        Scales of the altitude error of Q (m), of l·Γ̇ (m/s) and of θ̇ (rad/s) in the cost.
    delta_move_scale, r_move_scale, line_move_scale
        Scales of one period's command move of δ (rad), r (m) and the winch's line (m).
    trim_weight
        Weight of the pull of the commands to the operating point's.
    pitch_rate_weight
        Weight of the θ̇ term.
    max_iterations
        SQP iterations per control period, at most; 1 is the real-time iteration.
    tolerance
        Largest step of the commands (rad, m) below which the plan counts as converged.
    qp_solver
        CasADi's QP solver (``conic`` plugin) for the dense QP of each step.
    compiled
        Compile the prediction model to C (cached on disk, see :func:`_compiled`); False, or no
        compiler, interprets it.
    sensor_lag
        Age of the measurements the law is given (s), rounded to whole control periods: each
        solve starts from the measured state rolled forward that many periods by the model,
        under the commands sent meanwhile (0: the measurement as it is).
    cruise_delta
        With the winch: the bridle angle (rad) of the operating point, where the winch puts Q
        on the setpoint (clamped clear of δ's limits).
    tension_floor, tension_scale
        With the winch: the line tension (N) below which the cost grows, and its scale (N).
    stall_margin, stall_scale
        With the winch: the margin (rad) below the stall angle of |α| past which the cost
        grows, and its scale (rad).
    tail_intervals, tail_interval
        Coarse intervals appended after the horizon's control periods (0: none), each
        ``tail_interval`` s long (a whole number of periods) with one command held, integrated
        in the periods' own RK4 steps (coarser steps mispredict the pitch: 1.2 rad off after
        0.25 s in two steps at 9 m/s). They let the prediction see seconds ahead for a few more
        commands; their stage costs are weighted by their length.
    wind_trend_window
        Time (s) of the anemometer's recent readings whose least-squares slope is the wind's
        trend Ẇ; the prediction then takes the wind as W + Ẇ·τ over the horizon (0: the wind
        measured now held, no trend).
    wind_trend_limit, wind_trend_horizon
        The bound on |Ẇ| (m/s²), and the time (s) ahead past which the trend is held: the
        wind at ``wind_trend_horizon`` is also the operating point's.
    hold_line
        With the winch: the operating point keeps the line of the previous one (after a reset,
        the measured) and puts Q on the setpoint with δ (either pitch of eq. 24, within δ's
        band); only where no δ does it, the band's end whose line is nearest and that line.
        False: the cruise bridle on the line that holds Q.
    hold_line_clearance
        The fraction of δ's and r's ranges, at either end, that the line-holding operating
        point keeps clear of.
    fold_margin
        With :attr:`hold_line`: where the line is too short at the wind for Γ below the
        highest line angle less this margin (rad), the operating point is the pitch of that
        lower Γ on its low-pitch side, on the longer line that holds Q (0: the highest line
        angle's pitch, the fold, where the linearisation is degenerate).

    """

    horizon: float = 1.0
    substeps: int = 1
    altitude_scale: float = 0.08
    climb_scale: float = 0.05
    pitch_rate_scale: float = 0.05
    delta_move_scale: float = math.radians(1.0)
    r_move_scale: float = 0.01
    trim_weight: float = 1e-3
    pitch_rate_weight: float = 0.1
    max_iterations: int = 3
    tolerance: float = 1e-6
    qp_solver: str = "daqp"
    compiled: bool = True
    sensor_lag: float = 0.0
    line_move_scale: float = 0.05
    cruise_delta: float = math.radians(30.0)
    tension_floor: float = 0.3
    tension_scale: float = 0.05
    stall_margin: float = math.radians(3.0)
    stall_scale: float = math.radians(0.5)
    tail_intervals: int = 0
    tail_interval: float = 0.25
    wind_trend_window: float = 0.0
    wind_trend_limit: float = 0.5
    wind_trend_horizon: float = 2.0
    hold_line: bool = False
    hold_line_clearance: float = 0.1
    fold_margin: float = 0.0


@dataclass(frozen=True)
class NmpcCommand(Command):
    """A :class:`~kite_ros.control.law.Command` that says how the MPC got it.

    Attributes
    ----------
    status
        ``"solved"``; ``"iteration_limit"`` (the SQP stopped at its limit; the plan, which
        meets the constraints, is used); ``"fallback_plan"`` (the QP failed: the previous
        plan's next command);
        ``"fallback_hold"`` (failed with no plan: the measured δ and r held).
    solver_status
        ``"converged"``, ``"iteration limit"`` or the error of the failed QP.
    iterations
        SQP iterations this period.
    solve_time
        Wall time of the solve (s).

    """

    status: str = "solved"
    solver_status: str = ""
    iterations: int = 0
    solve_time: float = 0.0


class _InPlace:
    """A CasADi Function evaluated on numpy arrays of its own (``Function.buffer``).

    Its dense inputs and outputs live in arrays the function reads and writes directly: a call
    copies the arguments in (column-major, CasADi's order) and returns copies of the outputs,
    shaped and C-ordered as ``DM.full()`` gives them. The same evaluation of the same function,
    so the same numbers bit for bit, without ``Function.__call__``'s conversions to DM and
    ``DM.full``'s back (measured: 131 µs an output of the Newton function, 0.2 ms a QP's call
    of its own). A failure raises ``RuntimeError``, as a call does.

    ``inputs``: the names of the inputs a call passes, in order (default: all); the others are
    zero, as a call's omitted inputs are.
    """

    def __init__(self, function: casadi.Function, inputs: tuple[str, ...] | None = None
                 ) -> None:
        self.function = function
        indices = (range(function.n_in()) if inputs is None
                   else [function.index_in(name) for name in inputs])
        # (CasADi's stubs give set_arg and set_res a size argument that its Python binding
        # does not take: it reads the size off the buffer.)
        buffer: Any
        buffer, self._evaluate = function.buffer()
        self._buffer = buffer
        self._inputs: list[np.ndarray] = []
        for i in indices:
            sparsity = function.sparsity_in(i)
            if not sparsity.is_dense():
                raise ValueError(f"{function.name()}: input {i} is not dense")
            flat = np.zeros(sparsity.numel())
            buffer.set_arg(i, flat.data)
            self._inputs.append(flat)
        self._outputs: list[tuple[np.ndarray, tuple[int, int]]] = []
        for j in range(function.n_out()):
            sparsity = function.sparsity_out(j)
            if not sparsity.is_dense():
                raise ValueError(f"{function.name()}: output {j} is not dense")
            flat = np.zeros(sparsity.numel())
            buffer.set_res(j, flat.data)
            self._outputs.append((flat, sparsity.shape))

    def __call__(self, *arguments: Any) -> list[np.ndarray]:
        """The outputs at ``arguments`` (numbers or arrays of the inputs' sizes)."""
        for flat, value in zip(self._inputs, arguments, strict=True):
            flat[:] = np.ravel(value, order="F")
        self._evaluate()
        return [flat.reshape(shape, order="F").copy(order="C") for flat, shape in self._outputs]


def _inside(value: float, bounds: tuple[float, float]) -> float:
    """``value`` clamped to ``bounds`` narrowed by :data:`_BAND` of their width at each end."""
    lo, hi = bounds
    margin = _BAND * (hi - lo)
    return min(max(value, lo + margin), hi - margin)


def _dare(a: np.ndarray, b: np.ndarray, q: np.ndarray, r: np.ndarray) -> np.ndarray:
    """The stabilising solution P of the discrete algebraic Riccati equation.

    P = AᵀPA − AᵀPB (R + BᵀPB)⁻¹ BᵀPA + Q, by the structured doubling algorithm (each step
    doubles the horizon of the Riccati recursion; quadratic convergence). It equals
    :func:`scipy.linalg.solve_discrete_are` to rounding (``test/test_nmpc.py``), but costs
    only 8×8 products and solves: scipy's QZ route spends a tenth of a core's second per call
    in threaded BLAS on a loaded machine, and the law recomputes P whenever its operating
    point moves.
    """
    eye = np.eye(a.shape[0])
    g = b @ np.linalg.solve(r, b.T)
    h = q
    # Unstabilisable, the recursion grows past any float: stop there (inf <= 1e-13 · inf
    # would pass the convergence test).
    with np.errstate(over="ignore", invalid="ignore"):
        for _ in range(_DARE_STEPS):
            w = eye + g @ h
            wa, wg = np.linalg.solve(w, a), np.linalg.solve(w, g)
            h_next = h + a.T @ h @ wa
            g = g + a @ wg @ a.T
            a = a @ wa
            if not np.all(np.isfinite(h_next)):
                break
            if np.max(np.abs(h_next - h)) <= 1e-13 * np.max(np.abs(h_next)):
                return h_next
            h = h_next
    raise ValueError("NMPC: the Riccati equation of the terminal cost did not converge "
                     "(operating point not stabilisable)")


def _convexified(hessian: np.ndarray) -> np.ndarray:
    """``hessian`` with its eigenvalues clipped to a small positive floor.

    The QP needs it positive definite; the exact Hessian need not be.
    LAPACK's relatively robust representation driver (``evr``): 0.4 ms of CPU for the 40×40
    Hessian on the loaded machine, where numpy's divide-and-conquer ``eigh`` took 11 ms.
    """
    eigenvalues, vectors = eigh(hessian, driver="evr")
    floor = _CONVEXIFY_FLOOR * max(float(eigenvalues.max()), 1.0)
    return (vectors * np.maximum(eigenvalues, floor)) @ vectors.T  # type: ignore[no-any-return]


def _nearest_root(f: Callable[[Any], Any], bracket: tuple[float, float],
                  near: float) -> float | None:
    """The root of ``f`` in ``bracket`` nearest ``near`` (``f`` takes arrays), or None."""
    grid = np.linspace(bracket[0], bracket[1], 721)
    values = f(grid)
    crossings = np.flatnonzero(np.sign(values[:-1]) != np.sign(values[1:]))
    if crossings.size == 0:
        return None
    roots = [brentq(lambda v: float(f(v)), grid[i], grid[i + 1]) for i in crossings]
    return float(min(roots, key=lambda v: abs(v - near)))


class Nmpc:
    """Nonlinear MPC on δ, on r when ``limits.r_range`` is given, on l when ``limits.l_range`` is.

    Parameters
    ----------
    params
        The kite.
    limits
        The actuator ranges.
    setpoint
        Altitude of Q to hold, l·sin Γ (m).
    period
        Control period (s); also the shooting interval.
    settings
        Horizon, weights and solver limits.

    """

    def __init__(self, params: KiteParams, limits: ActuatorLimits, setpoint: float,
                 period: float, settings: NmpcParams | None = None) -> None:
        check_period(period)
        check_setpoint(params, setpoint)
        self.params = params
        self.limits = limits
        self.setpoint = setpoint
        self.period = period
        self.settings = settings or NmpcParams()
        if not (math.isfinite(self.settings.sensor_lag) and self.settings.sensor_lag >= 0.0):
            raise ValueError(f"sensor_lag must be finite and >= 0 s, got "
                             f"{self.settings.sensor_lag}")
        intervals = round(self.settings.horizon / period)
        if intervals < 2:
            raise ValueError(f"the horizon ({self.settings.horizon} s) must span at least two "
                             f"control periods of {period} s")
        tail = self.settings
        self._tail_periods = round(tail.tail_interval / period) if math.isfinite(
            tail.tail_interval) else 0
        if not (tail.tail_intervals >= 0 and self._tail_periods >= 1
                and abs(self._tail_periods * period - tail.tail_interval) < 1e-9):
            raise ValueError(f"tail_intervals must be >= 0 and tail_interval a whole number of "
                             f"control periods of {period} s, got {tail.tail_intervals}, "
                             f"{tail.tail_interval}")
        if not all(math.isfinite(v) and v >= 0.0 for v in (
                tail.wind_trend_window, tail.wind_trend_limit, tail.wind_trend_horizon)):
            raise ValueError("wind_trend_window, wind_trend_limit and wind_trend_horizon must "
                             "be finite and >= 0")
        #: Control periods of the horizon; then the tail's coarse intervals.
        self.fine_intervals = intervals
        self.intervals = intervals + tail.tail_intervals
        durations = [period] * intervals + [tail.tail_interval] * tail.tail_intervals
        starts = np.concatenate([[0.0], np.cumsum(durations)[:-1]])
        #: Each interval's weight in the stage cost (its length in periods), and the time ahead
        #: (s, the interval's middle, at most the trend's horizon) at which its wind is taken.
        self._lengths = np.array(durations) / period
        self._trend_times = np.minimum(starts + 0.5 * np.array(durations),
                                       tail.wind_trend_horizon)
        # The anemometer's recent readings (t, W0) for the trend.
        self._winds: deque[tuple[float, float]] = deque(
            maxlen=max(round(tail.wind_trend_window / period) + 1, 1))
        self.moves_r = limits.r_range is not None
        self.moves_l = limits.l_range is not None
        #: Index of the winch's command among the commands (None: no winch).
        self._l_command = 1 + int(self.moves_r) if self.moves_l else None
        self._build()
        self._guess: np.ndarray | None = None
        self._sent: np.ndarray | None = None  # the last command
        # The commands sent over the sensors' lag, oldest first.
        self._in_flight: deque[np.ndarray] = deque(maxlen=round(self.settings.sensor_lag / period))
        self._terminal_key: tuple[float, ...] | None = None
        self._terminal_value = np.empty(0)
        self._off_envelope = False  # the operating point followed is the envelope's edge

    # --- the prediction model and the NLP, built once -----------------------------------------

    def _servos(self) -> list[tuple[ServoParams, tuple[float, float]]]:
        """The servos of the commands, in order: δ, then r and the winch when they move."""
        servos = [(self.limits.delta_servo, self.limits.delta_range)]
        if self.limits.r_range is not None:
            servos.append((self.limits.r_servo, self.limits.r_range))
        if self.limits.l_range is not None:
            servos.append((self.limits.l_servo, self.limits.l_range))
        return servos

    def _applied(self, m: Measurement) -> np.ndarray:
        """The commands' servo positions as measured: δ, then r and l when they are commands."""
        applied = [m.delta]
        if self.moves_r:
            applied.append(m.r)
        if self.moves_l:
            applied.append(self.params.l if m.line_length is None else m.line_length)
        return np.array(applied)

    def _build(self) -> None:
        """The prediction model, the cost, the Newton QP and the bounds; each law its buffers.

        What :meth:`_construct` makes depends on the kite, the limits, the period, the settings
        and the compiler alone (``setpoint`` is a parameter of the functions), and none of it
        changes after: a law of the same configuration as one built before takes that one's
        (:data:`_BUILT`, the last :data:`_BUILT_SIZE`; a study flies a law per case and wind,
        and each build was 33-97 ms of symbolic work, and the C generated again when compiled:
        the pure tests' 104 laws about 5 s of CPU at load 7); so :func:`_compiled`'s warnings
        come at a configuration's first build only. The buffers the functions are evaluated in
        (:class:`_InPlace`, with the QP solver's memory) are each law's own.
        """
        toolchain = ((shutil.which(os.environ.get("CC") or "gcc"), _cache_dir())
                     if self.settings.compiled else None)
        key: tuple[Any, ...] | None = (self.params, self.limits, self.period, self.settings,
                                       toolchain)
        built = None
        try:
            hash(key)
        except TypeError:  # a kite that cannot be hashed (a TabulatedAero's arrays)
            key = None
        if key is not None:
            built = _BUILT.pop(key, None)
        if built is None:
            before = set(vars(self))
            self._construct()
            built = {name: value for name, value in vars(self).items() if name not in before}
            for value in built.values():
                if isinstance(value, np.ndarray):
                    value.flags.writeable = False  # shared by the laws of this configuration
        else:
            vars(self).update(built)
        if key is not None:
            _BUILT[key] = built  # the most recent last
            while len(_BUILT) > _BUILT_SIZE:
                del _BUILT[next(iter(_BUILT))]
        self._solve_qp = _InPlace(self._qp, ("h", "g", "a", "lba", "uba", "lbx", "ubx"))
        self._newton = _InPlace(self._newton_of_plan)
        self._cost_value = _InPlace(self._value_of_plan)

    def _construct(self) -> None:
        s = self.settings
        servos = self._servos()
        nu = len(servos)
        nz = 4 + 2 * nu
        self._nz, self._nu = nz, nu
        n = self.intervals
        stride = nz + nu
        servo_tuple = tuple(servos)
        self._step, tail, dynamics = _prediction_model(
            self.params, servo_tuple, self.moves_r, self._l_command, self.period, s.substeps,
            self._tail_periods if s.tail_intervals else 0)
        if tail is not None:
            self._tail = tail
        z = casadi.SX.sym("z", nz)
        u = casadi.SX.sym("u", nu)
        wind = casadi.SX.sym("wind")
        r_fixed = casadi.SX.sym("r_fixed")

        def accelerations(zz: Any, uu: Any) -> list[Any]:
            return _servo_accelerations(servo_tuple, zz, uu)

        def bridle_of(zz: Any, acc: list[Any]) -> Bridle:
            return _bridle_of(self.moves_r, self._l_command, zz, acc, r_fixed)

        # The plan w = (z_0, u_0, z_1, u_1, ..., z_N), the cost's parameters p.
        w = casadi.SX.sym("w", n * stride + nz)
        zs = [w[k * stride:k * stride + nz] for k in range(n + 1)]
        us = [w[k * stride + nz:(k + 1) * stride] for k in range(n)]
        setpoint = casadi.SX.sym("setpoint")
        u_prev = casadi.SX.sym("u_prev", nu)
        wind_rate = casadi.SX.sym("wind_rate")
        z_ref = casadi.SX.sym("z_ref", nz)
        u_ref = casadi.SX.sym("u_ref", nu)
        terminal_factor = casadi.SX.sym("terminal_factor", nz, nz)
        move_scales = [s.delta_move_scale] + [s.r_move_scale] * self.moves_r \
            + [s.line_move_scale] * self.moves_l
        half_ranges = [0.5 * (hi - lo) for _, (lo, hi) in servos]

        def state_residuals(zz: Any) -> list[Any]:
            l = self.params.l if self._l_command is None else zz[4 + 2 * self._l_command]
            return [(l * casadi.sin(zz[0]) - setpoint) / s.altitude_scale,
                    l * zz[1] / s.climb_scale,
                    math.sqrt(s.pitch_rate_weight) * zz[3] / s.pitch_rate_scale]

        def margin_residuals(zz: Any, uu: Any, wind_k: Any) -> list[Any]:
            # With the winch: one-sided penalties (zero inside the margins) on a line tension
            # below the floor and on an angle of attack within the margin of the stall.
            if self._l_command is None:
                return []
            kite, bridle = [zz[i] for i in range(4)], bridle_of(zz, accelerations(zz, uu))
            tension = line_tension(self.params, kite, bridle, wind_k, CASADI)
            alpha = airflow(self.params, kite, bridle, wind_k, CASADI)[1]
            stall = self.params.alpha_stall - s.stall_margin
            return [casadi.fmax(s.tension_floor - tension, 0.0) / s.tension_scale,
                    casadi.fmax(casadi.fabs(alpha) - stall, 0.0) / s.stall_scale]

        # The stage cost's weight on the state, linearised, for the terminal cost (DARE).
        self._state_weight = casadi.Function(
            "state_weight", [z, setpoint],
            [casadi.jacobian(casadi.vertcat(*state_residuals(z)), z)])
        self._move_weight = np.diag([1.0 / scale ** 2 for scale in move_scales])

        # The cost is a stage cost per node (its state residuals, but the first node's, which
        # is the measurement; its margins; its pull to the trim) plus the command moves and the
        # terminal cost. The stage cost is generated for one node and mapped over the horizon:
        # the exact Hessian of the whole horizon's cost written out was 2.9 MB of C with the
        # winch (33 s of gcc), one node's is a twentieth of it.
        weight_sym = casadi.SX.sym("weight")
        state_on = casadi.SX.sym("state_on")
        wind_node = casadi.SX.sym("wind_node")
        trim_root = math.sqrt(s.trim_weight)
        stage_residual = casadi.vertcat(
            *[state_on * weight_sym * e for e in state_residuals(z)],
            *[weight_sym * e for e in margin_residuals(z, u, wind_node)],
            *[weight_sym * trim_root * (u[i] - u_ref[i]) / half_ranges[i] for i in range(nu)])
        zu = casadi.vertcat(z, u)
        stage_value = 0.5 * casadi.sumsqr(stage_residual)
        stage_hessian, stage_gradient = casadi.hessian(stage_value, zu)
        stage_inputs = [zu, wind_node, r_fixed, setpoint, u_ref, weight_sym, state_on]
        stage = casadi.Function("stage", stage_inputs,
                                [stage_value, stage_gradient, stage_hessian])
        stage_only = casadi.Function("stage_value", stage_inputs, [stage_value])

        moves: list[Any] = []
        servo_accelerations: list[Any] = []
        lbg: list[float] = []
        ubg: list[float] = []
        previous = u_prev
        for k in range(n):
            # A coarse interval stands for its length in periods: its node's state and
            # margins weigh that much, its move as the same rate spread over it.
            weight = math.sqrt(self._lengths[k])
            for i in range(nu):
                moves.append((us[k][i] - previous[i]) / move_scales[i] / weight)
            previous = us[k]
            servo_accelerations += accelerations(zs[k], us[k])
            for servo, _ in servos:
                lbg.append(-servo.accel_limit)
                ubg.append(servo.accel_limit)
        # Terminal cost: the infinite-horizon LQR cost-to-go about the operating point, so that
        # a horizon shorter than the pendulum mode still sees where the kite settles.
        moves.append(casadi.mtimes(terminal_factor.T, zs[n] - z_ref))
        p = casadi.vertcat(wind, setpoint, u_prev, r_fixed, wind_rate, z_ref, u_ref,
                           casadi.vec(terminal_factor))
        rest_value = 0.5 * casadi.sumsqr(casadi.vertcat(*moves))
        rest_hessian, rest_gradient = casadi.hessian(rest_value, w)
        rest = casadi.Function("moves", [w, p], [rest_value, rest_gradient, rest_hessian])
        rest_only = casadi.Function("moves_value", [w, p], [rest_value])
        # The line search needs only the cost: the rollout by the steps alone and the cost.
        functions = [stage, stage_only, rest, rest_only, *dynamics]
        if s.compiled:
            # The cost and the dynamics in files of their own: laws that differ only in their
            # weights, margins or horizon share the dynamics, whose curvature is the larger part
            # of the compiler's time (9 of 13 s with the winch).
            functions = (_compiled(functions[:4], f"kite_nmpc_cost_{nz}")
                         + _compiled(functions[4:], f"kite_nmpc_dynamics_{nz}"))
        residual_function, value_function = self._horizon_cost(functions[:4], p.numel())
        # (linearised step, curvature, step) of the control period, then of the tail.
        kinds = [functions[4 + 3 * i:7 + 3 * i] for i in range(len(dynamics) // 3)]
        linearised = kinds[0][0]
        self._node_linearised = linearised
        # The servo models are linear: their accelerations are a constant matrix times the plan.
        self._accel_matrix = casadi.Function(
            "accel", [w], [casadi.jacobian(casadi.vertcat(*servo_accelerations), w)])(0).full()
        self._accel_lo, self._accel_hi = np.array(lbg), np.array(ubg)

        # Bounds per node: free kite, servos in range and within their rate limits.
        z_lo = [-math.inf] * 4
        z_hi = [math.inf] * 4
        for servo, (lo, hi) in servos:
            z_lo += [lo, -servo.rate_limit]
            z_hi += [hi, servo.rate_limit]
        u_lo = [lo for _, (lo, _hi) in servos]
        u_hi = [hi for _, (_lo, hi) in servos]
        self._u_lo, self._u_hi = np.array(u_lo), np.array(u_hi)
        self._lbx = np.array((z_lo + u_lo) * n + z_lo)
        self._ubx = np.array((z_hi + u_hi) * n + z_hi)
        # Index sets of the plan: every command, the servo states after the first node (the
        # first is the measurement, fixed).
        self._u_index = np.array([k * stride + nz + i for k in range(n) for i in range(nu)])
        self._servo_index = np.array([k * stride + j for k in range(1, n + 1)
                                      for j in range(4, nz)])
        rows = self._accel_matrix.shape[0] + self._servo_index.size
        self._qp = casadi.conic("nmpc_qp", s.qp_solver, {
            "h": casadi.Sparsity.dense(n * nu, n * nu),
            "a": casadi.Sparsity.dense(rows, n * nu)},
            {"error_on_fail": True, "print_time": False, **_QP_OPTIONS.get(s.qp_solver, {})})
        fine = self.fine_intervals
        mapped = [(kinds[0][0], kinds[0][1].map(fine))]
        if n > fine:
            mapped.append((kinds[1][0], kinds[1][1].map(n - fine)))
        self._newton_of_plan = self._newton_function(mapped, residual_function)
        self._value_of_plan = self._value_function([kind[2] for kind in kinds], value_function)

    def _interval_winds(self, p: Any) -> tuple[list[Any], Any]:
        """Each interval's wind and the fixed bridle length r, from the cost's parameters ``p``.

        An interval's wind is the measured one on its trend, at the interval's trend time.
        """
        wind, r_fixed, wind_rate = p[0], p[2 + self._nu], p[3 + self._nu]
        return [wind + wind_rate * float(t) for t in self._trend_times], r_fixed

    def _horizon_cost(self, parts: list[casadi.Function], n_p: int
                      ) -> tuple[casadi.Function, casadi.Function]:
        """The cost of a plan from its parts: (w, p) -> (cost, gradient, Hessian), and -> cost.

        ``parts``: the stage cost of one node (with its gradient and Hessian in the node's
        state and command, and alone), then the moves' and terminal cost's (likewise, in w).
        The plan w = (z_0, u_0, ..., z_N) holds node k's (z_k, u_k) contiguously, so the stage
        gradients stack and the stage Hessians are the diagonal blocks.
        """
        stage, stage_only, rest, rest_only = parts
        nz, nu, n = self._nz, self._nu, self.intervals
        stride = nz + nu
        w = casadi.MX.sym("w", n * stride + nz)
        p = casadi.MX.sym("p", n_p)
        setpoint, u_ref = p[1], p[4 + nu + nz:4 + 2 * nu + nz]
        interval_winds, r_fixed = self._interval_winds(p)
        nodes = casadi.reshape(w[:n * stride], stride, n)
        winds = casadi.horzcat(*interval_winds)
        weights = casadi.DM(np.sqrt(self._lengths)).T
        state_on = casadi.DM([[0.0] + [1.0] * (n - 1)])
        arguments = [nodes, winds, r_fixed, setpoint, u_ref, weights, state_on]
        # (CasADi's stubs cannot type a Function's outputs.)
        values, gradients, hessians = cast(Any, stage.map(n)(*arguments))
        rest_value, rest_gradient, rest_hessian = cast(Any, rest(w, p))
        value = casadi.sum2(values) + rest_value
        gradient = casadi.vertcat(casadi.vec(gradients), casadi.MX(nz, 1)) + rest_gradient
        hessian = casadi.diagcat(*[hessians[:, k * stride:(k + 1) * stride] for k in range(n)],
                                 casadi.MX(nz, nz)) + rest_hessian
        only = casadi.sum2(cast(Any, stage_only.map(n)(*arguments))) + rest_only(w, p)
        return (casadi.Function("cost", [w, p], [value, gradient, hessian]),
                casadi.Function("cost_value", [w, p], [only]))

    def _value_function(self, steps: list[casadi.Function], cost: casadi.Function
                        ) -> casadi.Function:
        """The cost of the commands U from z0: (z0, U, p) -> cost, for the line search.

        ``steps``: the step of a control period, then the tail's if any.
        """
        nz, nu, n = self._nz, self._nu, self.intervals
        z0 = casadi.MX.sym("z0", nz)
        commands = casadi.MX.sym("U", nu, n)
        p = casadi.MX.sym("p", cost.size1_in(1))
        winds, r_fixed = self._interval_winds(p)
        parts, node = [], z0
        for k in range(n):
            parts += [node, commands[:, k]]
            step = steps[0] if k < self.fine_intervals else steps[1]
            node = step(node, commands[:, k], winds[k], r_fixed)
        return casadi.Function("value", [z0, commands, p], [cost(casadi.vertcat(*parts, node), p)])

    def _newton_function(self, steps: list[tuple[casadi.Function, casadi.Function]],
                         cost: casadi.Function) -> casadi.Function:
        """The Newton QP of the single-shooting problem: (z0, U, p) -> its data and the cost.

        ``steps``: the (linearised step, mapped curvature) of the control periods, then of the
        tail's coarse intervals if any.

        The plan's nodes are the model rolled out from the measured node z0 under the commands
        U (nu × N); the cost's gradient and exact Hessian in U follow from the sensitivities
        of the rollout (dz_k/dU) and the adjoints λ_k of the cost through the dynamics. The
        servo models are linear, so their ranges, rates and accelerations are linear in U.
        """
        nz, nu, n = self._nz, self._nu, self.intervals
        z0 = casadi.MX.sym("z0", nz)
        commands = casadi.MX.sym("U", nu, n)
        p = casadi.MX.sym("p", cost.size1_in(1))
        winds, r_fixed = self._interval_winds(p)
        fine = self.fine_intervals
        nodes, a_mats, b_mats = [z0], [], []
        for k in range(n):
            linearised = steps[0][0] if k < fine else steps[1][0]
            following, a_k, b_k = linearised(nodes[k], commands[:, k], winds[k], r_fixed)
            nodes.append(following)
            a_mats.append(a_k)
            b_mats.append(b_k)
        plan_parts = []
        for k in range(n):
            plan_parts += [nodes[k], commands[:, k]]
        plan = casadi.vertcat(*plan_parts, nodes[n])
        value, gradient, hessian = cost(plan, p)
        stride = nz + nu
        # Adjoints: λ_N = ∂f/∂z_N, λ_k = ∂f/∂z_k + A_kᵀ λ_{k+1}.
        adjoints: list[Any] = [None] * (n + 1)
        adjoints[n] = gradient[n * stride:n * stride + nz]
        for k in range(n - 1, 0, -1):
            adjoints[k] = (gradient[k * stride:k * stride + nz]
                           + casadi.mtimes(a_mats[k].T, adjoints[k + 1]))
        node_commands = casadi.vertcat(casadi.horzcat(*nodes[:n]), commands)
        spans = [(0, fine), (fine, n)][:len(steps)]
        blocks = casadi.horzcat(*[
            curvature(node_commands[:, a:b], casadi.horzcat(*winds[a:b]), r_fixed,
                      casadi.horzcat(*adjoints[1 + a:1 + b]))
            for (_, curvature), (a, b) in zip(steps, spans)])
        second_order = casadi.diagcat(*[blocks[:, k * stride:(k + 1) * stride]
                                        for k in range(n)], casadi.MX(nz, nz))
        # Sensitivities of the plan to the commands: dw/dU (T), in the plan's order.
        gain = casadi.MX(nz, n * nu)
        rows = []
        for k in range(n):
            rows += [gain, casadi.MX(casadi.DM.eye(n * nu)[k * nu:(k + 1) * nu, :])]
            gain = casadi.mtimes(a_mats[k], gain) + casadi.horzcat(
                casadi.MX(nz, k * nu), b_mats[k], casadi.MX(nz, (n - k - 1) * nu))
        t_map = casadi.vertcat(*rows, gain)
        full = hessian + second_order
        servo = self._servo_index.tolist()
        accel = casadi.DM(self._accel_matrix)
        level = casadi.vertcat(casadi.mtimes(accel, plan), plan[servo])
        return casadi.Function("newton", [z0, commands, p], [
            value,
            casadi.densify(casadi.mtimes([t_map.T, full, t_map])),
            casadi.mtimes(t_map.T, gradient),
            casadi.densify(casadi.vertcat(casadi.mtimes(accel, t_map), t_map[servo, :])),
            casadi.DM(np.concatenate([self._accel_lo, self._lbx[self._servo_index]])) - level,
            casadi.DM(np.concatenate([self._accel_hi, self._ubx[self._servo_index]])) - level,
            plan])

    # --- the operating point and the terminal cost ----------------------------------------------

    def _operating_point(self, wind: float, r_measured: float, delta_measured: float,
                         theta_measured: float, line: float | None = None
                         ) -> tuple[np.ndarray, np.ndarray, float]:
        """The equilibrium that holds the setpoint at ``wind``: node, commands, its wind.

        With r a control, δ is ``delta_measured`` (the caller's anchor) kept :data:`_BAND` clear
        of its limits and r solves eq. 23 (which is linear in 1/r); if that r is not as clear of
        its limits it is clamped so and δ solves eq. 23 instead. With r fixed, δ is the root of
        eq. 23 nearest the measured δ. A δ out of range is clamped: the equilibrium is
        then the nearest one the motors reach. Below the lowest wind that holds the setpoint
        (a lull, or a noisy reading at the envelope's edge) the operating point is that wind's,
        as a gain schedule clamps at its table's edge. ``ValueError`` when even that has no
        unstalled equilibrium. With the winch, :meth:`_winch_operating_point` on ``line`` (the
        anchor of :attr:`NmpcParams.hold_line`; None: ``params.l``).
        """
        params = self.params
        if self.moves_l:
            return self._winch_operating_point(wind, r_measured, delta_measured, theta_measured,
                                               params.l if line is None else line)
        gamma = math.asin(self.setpoint / params.l)
        # Near the top of the envelope eqs. 23 and 24 have two roots each (one either side of
        # the highest Q): the law keeps to the branch the kite flies on.
        theta = _nearest_root(lambda th: line_angle(params, th, wind) - gamma,
                              (1e-6, min(params.alpha_stall, math.pi / 2) - 1e-9),
                              theta_measured)
        if theta is None:
            edge_wind, edge_theta = lowest_wind_for_line_angle(params, gamma)
            # Just above the edge the two pitches lie within one cell of the search grid.
            if wind > edge_wind * (1.0 + _EDGE_MARGIN):
                raise ValueError(f"NMPC: no unstalled equilibrium holds Q at "
                                 f"{self.setpoint:.4g} m in a wind of {wind:.4g} m/s")
            wind, theta = edge_wind, edge_theta
        lo, hi = self.limits.delta_range

        def bridle_for_pitch(r: float) -> float:
            root = _nearest_root(lambda d: pitch_balance(params, theta, d, wind, r),
                                 (lo, hi), delta_measured)
            if root is not None:
                return root
            ends = pitch_balance(params, theta, np.array([lo, hi]), wind, r)
            return lo if abs(ends[0]) < abs(ends[1]) else hi

        if self.limits.r_range is not None:
            delta = _inside(delta_measured, (lo, hi))
            cn, xcop_over_c = params.aero.coefficients(theta)
            x_cp = params.x_com - params.c * xcop_over_c
            inverse = (math.cos(delta) - math.cos(delta - theta)
                       / (load_factor(params, wind) * cn)) / x_cp
            r = 1.0 / inverse if inverse > 0.0 else math.inf
            if _inside(r, self.limits.r_range) != r:
                r = _inside(r, self.limits.r_range)
                delta = bridle_for_pitch(r)
        else:
            r = r_measured
            delta = bridle_for_pitch(r)
        # With δ on a limit the equilibrium is not the setpoint's: the nearest the motors reach.
        theta_eq = _nearest_root(lambda th: pitch_balance(params, th, delta, wind, r),
                                 (1e-6, min(params.alpha_stall, math.pi / 2) - 1e-9), theta)
        if theta_eq is None:
            raise ValueError(f"NMPC: no unstalled equilibrium at δ = {math.degrees(delta):.4g}°, "
                             f"r = {r:.4g} m, wind {wind:.4g} m/s")
        node = [float(line_angle(params, theta_eq, wind)), 0.0, theta_eq, 0.0, delta, 0.0]
        commands = [delta]
        if self.moves_r:
            node += [r, 0.0]
            commands.append(r)
        return np.array(node), np.array(commands), wind

    def _winch_operating_point(self, wind: float, r_measured: float, delta_anchor: float,
                               theta_measured: float, line_anchor: float
                               ) -> tuple[np.ndarray, np.ndarray, float]:
        """With the winch: the equilibrium at the cruise bridle, on the line that holds Q.

        δ is :attr:`NmpcParams.cruise_delta` kept :data:`_BAND` clear of its limits, r the
        kite's own (``params.r`` kept as clear, or the measured r when it is not a control);
        the equilibria do not depend on l, so the line is setpoint / sin Γ, clamped to the
        winch's range (then the nearest Q the winch reaches). ``ValueError`` when the cruise
        bridle has no unstalled equilibrium at ``wind``.
        """
        params = self.params
        delta = _inside(self.settings.cruise_delta, self.limits.delta_range)
        r = r_measured
        if self.limits.r_range is not None:
            r = _inside(params.r, self.limits.r_range)
        if self.settings.hold_line:
            delta, r = self._line_holding_bridle(wind, r, delta_anchor, theta_measured,
                                                 line_anchor)
        theta = _nearest_root(lambda th: pitch_balance(params, th, delta, wind, r),
                              (1e-6, min(params.alpha_stall, math.pi / 2) - 1e-9),
                              theta_measured)
        if theta is None:
            raise ValueError(f"NMPC: no unstalled equilibrium at the cruise bridle "
                             f"δ = {math.degrees(delta):.4g}°, r = {r:.4g} m, wind {wind:.4g} m/s")
        gamma = float(line_angle(params, theta, wind))
        line = min(max(self.setpoint / math.sin(gamma), self.limits.l_range[0]),  # type: ignore[index]
                   self.limits.l_range[1])  # type: ignore[index]
        node = [gamma, 0.0, theta, 0.0, delta, 0.0]
        commands = [delta]
        if self.moves_r:
            node += [r, 0.0]
            commands.append(r)
        node += [line, 0.0]
        commands.append(line)
        return np.array(node), np.array(commands), wind

    def _line_holding_bridle(self, wind: float, r: float, delta_anchor: float,
                             theta_anchor: float, line: float) -> tuple[float, float]:
        """The bridle (δ, r) within their bands that puts Q on the setpoint on ``line``.

        The bands keep :attr:`NmpcParams.hold_line_clearance` of each range clear at either
        end. Of the pitches of eq. 24 for Γ = asin(setpoint / line) at ``wind``, those with a
        δ (eq. 23) in its band, the nearest ``theta_anchor``, at the r nearest ``r`` (within
        r's band when r is a control) that has one; with none, the bridle on the bands' edges
        whose equilibrium needs the line nearest ``line`` (the winch makes up the rest).
        """
        params = self.params

        def clear(bounds: tuple[float, float]) -> tuple[float, float]:
            margin = self.settings.hold_line_clearance * (bounds[1] - bounds[0])
            return bounds[0] + margin, bounds[1] - margin

        band = clear(self.limits.delta_range)
        rs = [r]
        if self.limits.r_range is not None:
            r_band = clear(self.limits.r_range)
            rs += sorted(np.linspace(r_band[0], r_band[1], 25), key=lambda v: abs(v - r))
        pitches = (1e-6, min(params.alpha_stall, math.pi / 2) - 1e-9)
        grid = np.linspace(*pitches, 721)
        gammas = line_angle(params, grid, wind)
        thetas = []
        if self.setpoint < line:
            gamma = math.asin(self.setpoint / line)
            gap = gammas - gamma
            thetas = [brentq(lambda th: float(line_angle(params, th, wind)) - gamma,
                             grid[i], grid[i + 1])
                      for i in np.flatnonzero(np.sign(gap[:-1]) != np.sign(gap[1:]))]
        highest = int(np.argmax(np.where(gammas < 0.5 * math.pi, gammas, -np.inf)))
        fold = self.settings.fold_margin
        if fold > 0.0 and self.setpoint < line \
                and math.asin(self.setpoint / line) > gammas[highest] - fold:
            thetas = []  # within the margin of the fold: the line counts as too short
        if not thetas and fold > 0.0:
            # Off the fold by the margin, on its low-pitch side: a longer line, a lower α.
            gap = gammas[:highest + 1] - (gammas[highest] - fold)
            below = np.flatnonzero(np.sign(gap[:-1]) != np.sign(gap[1:]))
            if below.size:
                target = float(gammas[highest] - fold)
                thetas = [brentq(lambda th: float(line_angle(params, th, wind)) - target,
                                 grid[below[-1]], grid[below[-1] + 1])]
        if not thetas:  # the line is too short at this wind: the highest line angle's pitch
            thetas = [float(grid[highest])]
        candidates: list[tuple[float, float, float, float]] = []  # (|θ − anchor|, |Δr|, δ, r)
        for theta in thetas:
            for r_try in rs:
                delta = _nearest_root(partial(pitch_balance, params, theta, wind=wind, r=r_try),
                                      band, delta_anchor)
                if delta is not None:
                    candidates.append((abs(theta - theta_anchor), abs(r_try - r), delta,
                                       float(r_try)))
                    break
        if candidates:
            _, _, delta, r_held = min(candidates)
            return delta, r_held
        edges: list[tuple[float, float, float]] = []  # (|needed line − line|, δ, r)
        for edge in band:
            for r_try in rs:
                theta = _nearest_root(partial(pitch_balance, params, delta=edge, wind=wind,
                                              r=r_try), pitches, theta_anchor)
                if theta is None:
                    continue
                gamma_edge = float(line_angle(params, theta, wind))
                if 0.0 < gamma_edge < math.pi:
                    edges.append((abs(self.setpoint / math.sin(gamma_edge) - line), edge,
                                  float(r_try)))
        if not edges:
            return band[0], r
        _, delta, r_held = min(edges)
        return delta, r_held

    def _terminal(self, wind: float, r_measured: float, delta_measured: float,
                  theta_measured: float, line_measured: float) -> np.ndarray:
        """Operating point and terminal-cost factor, as NLP parameters; cached while unchanged.

        The operating point's δ and θ start from the previous operating point's (after a
        reset, from the measured ones), not from the kite's:
        - with r a control, the pair (δ, r) that holds Q is a valley, and a reference that
          followed the kite along it fed the kite's swing back into the plan (a limit cycle of
          δ over 38.5–55° and r over 0.74–1.27 m, 13 s period, in the section-6 gust);
        - with r fixed, the setpoint may have two equilibria (two pitches, eq. 24), one in the
          Hopf band: a reference that took the root nearest the measured pitch let the plan
          carry the kite out of the band to the other one (δ 67° → 51.3° in 20 s at 6.5 m/s).
        """
        delta_anchor, theta_anchor = delta_measured, theta_measured
        line_anchor = line_measured
        if self._terminal_key is not None:
            delta_anchor = float(self._terminal_value[self._nz])
            theta_anchor = float(self._terminal_value[2])
            if self._l_command is not None:
                line_anchor = float(self._terminal_value[self._nz + self._l_command])
        key = (wind, self.setpoint, r_measured, delta_anchor)
        if self._terminal_key is not None and all(
                abs(a - b) < tol for a, b, tol in zip(key, self._terminal_key, _REFERENCE_TOL)):
            return self._terminal_value
        z_ref, u_ref, wind_ref = self._operating_point(wind, r_measured, delta_anchor,
                                                       theta_anchor, line_anchor)
        _, a, b = (np.asarray(m) for m in self._node_linearised(z_ref, u_ref, wind_ref,
                                                                 r_measured))
        weight = np.asarray(self._state_weight(z_ref, self.setpoint))
        cost_to_go = _dare(a, b, weight.T @ weight, self._move_weight)
        # P = F Fᵀ; a tiny ridge keeps the factor defined for the states P hardly weighs.
        factor = np.linalg.cholesky(cost_to_go + 1e-9 * np.eye(a.shape[0]))
        self._terminal_key = key
        self._terminal_value = np.concatenate([z_ref, u_ref, factor.ravel(order="F")])
        self._off_envelope = wind_ref != wind
        return self._terminal_value

    # --- one control period ---------------------------------------------------------------------

    def _initial_node(self, m: Measurement) -> np.ndarray:
        """The state now: the measured one, rolled forward over the sensors' lag.

        The roll-out is the model's under the commands sent meanwhile; then the servo positions
        are kept within their ranges and rates within limits: a measurement a hair outside a
        bound must not make the problem infeasible.
        """
        measured = [m.gamma, m.gamma_rate, m.theta, m.theta_rate, m.delta, m.delta_rate]
        if self.moves_r:
            measured += [m.r, m.r_rate]
        if self.moves_l:
            measured += [self.params.l if m.line_length is None else m.line_length,
                         m.line_rate]
        z0 = np.array(measured)
        for u in self._in_flight:
            z0 = np.asarray(self._step(z0, u, m.wind, m.r)).ravel()
        for i, (servo, (lo, hi)) in enumerate(self._servos()):
            z0[4 + 2 * i] = min(max(z0[4 + 2 * i], lo), hi)
            z0[5 + 2 * i] = min(max(z0[5 + 2 * i], -servo.rate_limit), servo.rate_limit)
        return z0

    def _wind_trend(self, t: float, wind: float) -> float:
        """Ẇ (m/s²): the least-squares slope of the readings of the trend's window, bounded.

        0 without a window (:attr:`NmpcParams.wind_trend_window`) or before three readings.
        """
        if self.settings.wind_trend_window <= 0.0:
            return 0.0
        self._winds.append((t, wind))
        if len(self._winds) < 3:
            return 0.0
        times, winds = np.array(self._winds).T
        slope = float(np.polyfit(times - times[-1], winds, 1)[0])
        limit = self.settings.wind_trend_limit
        return min(max(slope, -limit), limit)

    def reset(self, measurement: Measurement) -> None:
        """Forget the plan and the operating point followed; the applied δ, r are the last move."""
        self._guess = None
        self._terminal_key = None
        self._winds.clear()
        self._sent = self._applied(measurement)
        self._in_flight.clear()  # the next update takes the measured bridle as held over the lag

    def update(self, measurement: Measurement) -> NmpcCommand:
        """Solve the horizon from ``measurement``; the first command of the plan.

        Raises ``ValueError`` for a non-finite measurement.
        """
        m = measurement
        values = (m.wind, m.gamma, m.gamma_rate, m.theta, m.theta_rate, m.r, *self._applied(m),
                  m.line_rate)
        if not all(math.isfinite(v) for v in values):
            raise ValueError(f"NMPC: non-finite measurement {m}")
        nz, nu, n = self._nz, self._nu, self.intervals
        stride = nz + nu
        measured_u = self._applied(m)
        u_prev = self._sent if self._sent is not None else measured_u
        # Before the first commands of a flight (or of a reset) the bridle was held.
        while len(self._in_flight) < (self._in_flight.maxlen or 0):
            self._in_flight.appendleft(u_prev)
        z0 = self._initial_node(m)
        if self._guess is None:
            # A cold start: the model rolled out with the applied bridle held, a guess without
            # defects in the dynamics.
            nodes = [z0]
            for k in range(n):
                advance = self._step if k < self.fine_intervals else self._tail
                nodes.append(np.asarray(advance(nodes[-1], measured_u, m.wind, m.r)).ravel())
            guess = np.concatenate([np.concatenate([node, measured_u]) for node in nodes[:-1]]
                                   + [nodes[-1]])
        else:
            guess = self._guess
        plan = np.clip(guess, self._lbx, self._ubx)
        plan[:nz] = z0
        wind_rate = self._wind_trend(m.t, m.wind)
        # The operating point at the wind the trend predicts where the prediction holds it.
        reference = self._terminal(m.wind + wind_rate * self.settings.wind_trend_horizon, m.r,
                                   m.delta, m.theta, self._applied(m)[-1])
        p = np.concatenate([[m.wind, self.setpoint], u_prev, [m.r, wind_rate], reference])
        start = time.perf_counter()
        iterations, converged, usable, solver_status = 0, False, False, ""
        commands = plan[self._u_index].reshape(n, nu).T.copy()
        u_lo, u_hi = np.tile(self._u_lo, n), np.tile(self._u_hi, n)
        try:
            value, hessian, gradient, rows, lower, upper, rolled = self._newton(z0, commands, p)
            while iterations < self.settings.max_iterations and not converged:
                convex = _convexified(hessian)
                flat = commands.T.ravel()
                step = self._solve_qp(convex, gradient, rows, lower, upper, u_lo - flat,
                                      u_hi - flat)[0].ravel()
                iterations += 1
                # Converged on the QP's full step: a step the line search shortened (or could
                # not make descend) does not show that the plan is optimal.
                converged = float(np.max(np.abs(step))) < self.settings.tolerance
                slope = float(gradient.ravel() @ step)
                alpha = 1.0
                for _ in range(_LINE_SEARCH_STEPS):
                    trial = (flat + alpha * step).reshape(n, nu).T
                    trial_value = self._cost_value(z0, trial, p)[0].item()
                    if trial_value <= value.item() + 1e-4 * alpha * slope:
                        break
                    alpha *= 0.5
                commands = trial
                value, hessian, gradient, rows, lower, upper, rolled = self._newton(z0, trial, p)
                usable = True
            plan = rolled.ravel() if usable else plan
            solver_status = "converged" if converged else "iteration limit"
        except RuntimeError as error:  # the QP failed, or NaN in the model's evaluation
            solver_status = f"error: {error}"
        usable = usable and bool(np.all(np.isfinite(plan)))
        solve_time = time.perf_counter() - start

        if usable:
            status = "solved" if converged else "iteration_limit"
        elif self._guess is not None:
            status = "fallback_plan"
            plan = self._guess
        else:
            status = "fallback_hold"
            plan = guess
        u0 = plan[nz:nz + nu] if status != "fallback_hold" else measured_u
        u0 = np.clip(u0, self._u_lo, self._u_hi)
        # Warm start of the next period: the plan shifted by one period, its end repeated (with
        # a tail, the first coarse interval's command also starts one period earlier).
        if self.fine_intervals == n:
            self._guess = np.concatenate([plan[stride:], plan[-stride:]])
        else:
            edge = self.fine_intervals * stride
            self._guess = np.concatenate([plan[stride:edge], plan[edge:edge + stride],
                                          plan[edge:]])
        self._sent = u0
        self._in_flight.append(u0)
        at_limit = (np.abs(u0 - self._u_lo) < _BOUND_TOL) | (np.abs(u0 - self._u_hi) < _BOUND_TOL)
        line = self._l_command
        return NmpcCommand(
            delta=float(u0[0]),
            r=float(u0[1]) if self.moves_r else m.r,
            delta_saturated=bool(at_limit[0]),
            r_saturated=bool(at_limit[1]) if self.moves_r else False,
            off_table=self._off_envelope,
            line_length=None if line is None else float(u0[line]),
            line_saturated=False if line is None else bool(at_limit[line]),
            status=status,
            solver_status=solver_status,
            iterations=iterations,
            solve_time=solve_time,
        )
