"""Compiled (numba) kernels generated from the model's own equations, and the kernel choice.

- Nothing here restates an equation. :func:`trace` runs a model function (``fly_batch``'s
  steps below, which call ``rk4_step``, ``flight_events``, ``airflow``, ``line_tension`` and
  the servo's ``servo_samples``; ``pitch_balance``) with ``xp`` a tracing namespace and
  every input a :class:`Symbol`; each operation it performs becomes one line of scalar
  Python (``t7 = t3 * t5``, ``t8 = np.sin(t7)``), in the model's own order, so the kernel
  computes what the numpy path computes, operation for operation.
- :func:`flight_steps`: ``fly_batch``'s numpy steps (``period_flags``, ``sample_metrics``,
  ``physics_step`` of :mod:`kite_ros.control.batch`) on one flight's rows, to trace; the
  numba loop (:data:`_LOOP`) and the SIMD kernel (:mod:`kite_ros.simd`) run them traced.
- :func:`closed_loop_kernel` writes the traced functions and the loop of
  :func:`kite_ros.control.batch.fly_batch`'s physics steps (:data:`_LOOP`) to a module
  named by the hash of its source, under ``$KITE_ROS_CACHE`` (default
  ``$XDG_CACHE_HOME/kite_ros``, ``~/.cache/kite_ros``), and compiles it with numba
  (``cache=True``: a process that finds the module and numba's cache beside it does not
  compile again). A model change changes the source, hence the module and its cache.
- :func:`guard_crossings`: the envelope guard's root-finding (``GainSchedule.protect``) on
  all the capped commands of a batch at once, on eq. 23's residual traced from
  ``pitch_balance``; the scalar laws' ``brentq`` stays the reference.
- :func:`law_kernel`: a batch law's update per control period (:func:`law_step`: its numpy
  path's ``batch.interpolate`` and ``period_update``, traced) in numba or, for ``simd``, in
  C (:func:`kite_ros.simd.law_update`), one loop over the kites.
- :func:`kernel_choice`: ``KITE_ROS_KERNEL`` = ``auto`` (numba where it imports, the default),
  ``numba`` (required: an error where it is missing), ``numpy`` (the reference path) or
  ``simd`` (the numpy path's steps traced into C and run in vector lanes: :mod:`kite_ros.simd`;
  a C compiler required).
  Aerodynamic models with closed forms (``FlatPlateAero``, ``LinearAero``) compile;
  others (``TabulatedAero``) fly on numpy.
- The numpy path stays the reference: ``test/test_compiled.py`` and ``test/test_simd.py``
  check that the kernels agree with it.
"""

from __future__ import annotations

import functools
import hashlib
import importlib.util
import math
import os
import sys
import tempfile
from collections.abc import Callable, Sequence
from dataclasses import fields
from pathlib import Path
from types import ModuleType, SimpleNamespace
from typing import Any

import numpy as np

__all__ = ["KERNELS", "METRIC_ROWS", "ROWS", "SERVO_FIELDS", "STATE_ROWS", "CompileError",
           "Symbol", "Tape", "aero_type", "cache_dir", "closed_loop_kernel", "compiles",
           "flight_steps", "guard_crossings", "kernel_choice", "kernel_module",
           "kernel_parameters", "law_constants", "law_kernel", "law_step", "numba_available",
           "param_table", "trace", "traced_kite", "traced_namespace", "traced_source"]

#: The values of ``KITE_ROS_KERNEL`` (and of ``fly_batch``'s ``kernel``).
KERNELS = ("auto", "numba", "numpy", "simd")

#: Rows of the flights' state array (N columns): the kite, its bridle, the simulator's wind,
#: the motor's and the reel's position, rate and command.
STATE_ROWS = ("gamma", "gamma_rate", "theta", "theta_rate", "delta", "r", "delta_rate",
              "delta_accel", "r_rate", "r_accel", "wind", "motor_position", "motor_rate",
              "motor_command", "reel_position", "reel_rate", "reel_command")
#: Rows of the flights' metric array (floats; the flags are 0.0 or 1.0, ``frozen`` a code).
METRIC_ROWS = ("peak", "square", "samples", "settled", "final", "at_limits", "delta_travel",
               "r_travel", "stalled", "slack", "frozen", "alive", "saturated")


class CompileError(RuntimeError):
    """The compiled kernel was asked for and cannot be had (no numba, an untraceable model)."""


class Tape:
    """The lines a traced computation emits, in order, each expression once."""

    def __init__(self) -> None:
        self.lines: list[str] = []
        self._seen: dict[str, Symbol] = {}

    def emit(self, expression: str) -> Symbol:
        """The symbol bound to ``expression``, a new line only if no line computed it yet.

        The same operation on the same operands gives the same float: cos Γ, used by several
        of the model's functions, is computed once a stage.
        """
        if expression not in self._seen:
            name = f"t{len(self.lines)}"
            self.lines.append(f"{name} = {expression}")
            self._seen[expression] = Symbol(self, name)
        return self._seen[expression]


def _operand(value: Any) -> str:
    if isinstance(value, Symbol):
        return value.name
    if isinstance(value, bool):
        return repr(value)
    number = float(value)
    if math.isinf(number):
        return "inf" if number > 0 else "(-inf)"
    if math.isnan(number):
        raise CompileError("a NaN constant in a traced function")
    return f"({number!r})"


class Symbol:
    """A traced float: arithmetic and comparisons on it are recorded on its :class:`Tape`."""

    __slots__ = ("name", "tape")

    def __init__(self, tape: Tape, name: str) -> None:
        self.tape = tape
        self.name = name

    def _binary(self, op: str, other: Any, reflected: bool = False) -> Symbol:
        if isinstance(other, np.ndarray):
            return NotImplemented  # type: ignore[return-value]  # numpy's, element by element
        a, b = self.name, _operand(other)
        return self.tape.emit(f"{b} {op} {a}" if reflected else f"{a} {op} {b}")

    def _logical(self, function: str, other: Any) -> Symbol:
        if isinstance(other, np.ndarray):
            return NotImplemented  # type: ignore[return-value]
        return self.tape.emit(f"np.{function}({self.name}, {_operand(other)})")

    def __add__(self, other: Any) -> Symbol:
        return self._binary("+", other)

    def __radd__(self, other: Any) -> Symbol:
        return self._binary("+", other, True)

    def __sub__(self, other: Any) -> Symbol:
        return self._binary("-", other)

    def __rsub__(self, other: Any) -> Symbol:
        return self._binary("-", other, True)

    def __mul__(self, other: Any) -> Symbol:
        return self._binary("*", other)

    def __rmul__(self, other: Any) -> Symbol:
        return self._binary("*", other, True)

    def __truediv__(self, other: Any) -> Symbol:
        return self._binary("/", other)

    def __rtruediv__(self, other: Any) -> Symbol:
        return self._binary("/", other, True)

    def __pow__(self, other: Any) -> Symbol:
        return self._binary("**", other)

    def __gt__(self, other: Any) -> Symbol:
        return self._binary(">", other)

    def __lt__(self, other: Any) -> Symbol:
        return self._binary("<", other)

    def __ge__(self, other: Any) -> Symbol:
        return self._binary(">=", other)

    def __le__(self, other: Any) -> Symbol:
        return self._binary("<=", other)

    def __eq__(self, other: Any) -> Symbol:  # type: ignore[override]
        return self._binary("==", other)

    def __ne__(self, other: Any) -> Symbol:  # type: ignore[override]
        return self._binary("!=", other)

    __hash__ = object.__hash__

    # numpy's operators on boolean arrays: logical, not bitwise, on a traced flag too.
    def __and__(self, other: Any) -> Symbol:
        return self._logical("logical_and", other)

    def __rand__(self, other: Any) -> Symbol:
        return self._logical("logical_and", other)

    def __or__(self, other: Any) -> Symbol:
        return self._logical("logical_or", other)

    def __ror__(self, other: Any) -> Symbol:
        return self._logical("logical_or", other)

    def __invert__(self) -> Symbol:
        return self.tape.emit(f"np.logical_not({self.name})")

    def __neg__(self) -> Symbol:
        return self.tape.emit(f"-{self.name}")

    def __abs__(self) -> Symbol:
        return self.tape.emit(f"abs({self.name})")

    def __bool__(self) -> bool:
        # A Python branch on a value cannot be traced: the model must branch through xp.where.
        raise CompileError("a traced function branched in Python on a value")


def _elementwise(record: Callable[..., Symbol], arity: int) -> Callable[..., Any]:
    """``record`` on traced floats, and element by element on arrays of them (numpy's rules)."""
    ufunc = np.frompyfunc(record, arity, 1)

    def call(*args: Any) -> Any:
        if any(isinstance(a, np.ndarray) for a in args):
            return ufunc(*args)
        return record(*args)

    return call


def _call(tape: Tape, function: str, arity: int) -> Callable[..., Any]:
    def record(*args: Any) -> Symbol:
        return tape.emit(f"np.{function}({', '.join(_operand(a) for a in args)})")
    return _elementwise(record, arity)


def traced_namespace(tape: Tape) -> SimpleNamespace:
    """The ``xp`` of a traced computation: numpy's scalar functions, recorded.

    Each also takes object arrays of traced floats (a row of a law's table), element by
    element with numpy's broadcasting.
    """
    def where(condition: Any, a: Any, b: Any) -> Symbol:
        return tape.emit(f"{_operand(a)} if {_operand(condition)} else {_operand(b)}")

    names = {"sin": 1, "cos": 1, "sqrt": 1, "arctan2": 2, "minimum": 2, "maximum": 2,
             "copysign": 2, "isfinite": 1}
    return SimpleNamespace(where=_elementwise(where, 3),
                           **{name: _call(tape, name, arity) for name, arity in names.items()})


def trace(name: str, function: Callable[..., Any], arguments: Sequence[str],
          build: Callable[[Callable[[str], Symbol], Any], Any]) -> str:
    """The source of ``def name(*arguments)``: ``function`` traced.

    ``build(symbol, xp)`` calls the model function with ``symbol(argument)`` for each input
    and returns its outputs (a tuple of symbols or numbers).
    """
    tape = Tape()
    symbols = {a: Symbol(tape, a) for a in arguments}

    def symbol(argument: str) -> Symbol:
        return symbols[argument]

    outputs = build(symbol, traced_namespace(tape))
    body = [f"    {line}" for line in tape.lines]
    result = ", ".join(_operand(v) for v in outputs)
    return "\n".join([f"def {name}({', '.join(arguments)}):", *body,
                      f"    return ({result},)", ""])


def aero_type(model: Any) -> type:
    """The model's class; a batch's arrays of constants (``_ArrayAero``) name theirs."""
    return getattr(model, "model_type", type(model))  # type: ignore[no-any-return]


def _aero_fields(model: Any) -> tuple[str, ...]:
    return tuple(f.name for f in fields(aero_type(model)))


def compiles(model: Any) -> bool:
    """Whether the aerodynamic model ``model`` has closed forms the kernel can trace."""
    from kite_ros.aero import FlatPlateAero, LinearAero

    return aero_type(model) in (FlatPlateAero, LinearAero)


def kernel_parameters(model: Any) -> tuple[str, ...]:
    """The traced inputs of a kite's parameters: ``p_<KiteParams field>``, ``a_<aero field>``."""
    from kite_ros.model import KiteParams

    kite = tuple(f"p_{f.name}" for f in fields(KiteParams) if f.name != "aero")
    return kite + tuple(f"a_{name}" for name in _aero_fields(model))


def param_table(params: Any, n: int) -> np.ndarray:
    """The kernel's parameter rows (n columns) of ``params``, a KiteParams or a BatchKite."""
    rows = [getattr(params, name[2:]) if name.startswith("p_") else
            getattr(params.aero, name[2:]) for name in kernel_parameters(params.aero)]
    return np.ascontiguousarray(
        np.array([np.broadcast_to(np.asarray(v, dtype=float), (n,)) for v in rows]))


def traced_kite(model: Any, symbol: Callable[[str], Symbol]) -> Any:
    """A kite of ``model``'s aerodynamics whose parameters are the traced inputs ``p_*``, ``a_*``.

    It stands for ``params`` in the model's functions (:func:`kernel_parameters` names them).
    """
    model_type: Any = aero_type(model)
    aero = SimpleNamespace(**{n: symbol(f"a_{n}") for n in _aero_fields(model)})
    values = {n[2:]: symbol(n) for n in kernel_parameters(model) if n.startswith("p_")}
    return SimpleNamespace(
        **values, alpha_stall=aero.alpha_stall,
        aero=SimpleNamespace(alpha_stall=aero.alpha_stall,
                             coefficients=lambda alpha, xp: model_type.coefficients(
                                 aero, alpha, xp)))


def traced_source(model: Any) -> str:
    """``kite_balance``, the envelope guard's residual, traced for ``model``'s aerodynamics.

    ``kite_balance(*kernel_parameters, theta, delta, wind, length)``: eq. 24's
    :func:`~kite_ros.model.pitch_balance` at the pitch θ (rad), bridle δ (rad), wind (m/s) and
    bridle length (m), which :data:`_GUARD`'s root-finding calls.
    """
    from kite_ros.model import pitch_balance

    names = kernel_parameters(model)

    def balance(s: Callable[[str], Symbol], xp: Any) -> Any:
        return (pitch_balance(traced_kite(model, s), s("theta"), s("delta"), s("wind"),
                              s("length"), xp),)

    return trace("kite_balance", pitch_balance, [*names, "theta", "delta", "wind", "length"],
                 balance)


#: The servos' constants as traced inputs, ``mo_*`` the bridle motor's, ``re_*`` the reel's.
SERVO_FIELDS = ("natural_frequency", "damping", "rate_limit", "accel_limit", "lo", "hi")
#: A flight's rows: the inputs and the outputs of :func:`flight_steps`' functions.
ROWS = (*STATE_ROWS, *METRIC_ROWS)

_Build = Callable[[Callable[[str], Symbol], Any], dict[str, Any]]


def flight_steps(model: Any) -> dict[str, tuple[tuple[str, ...], _Build]]:
    """``fly_batch``'s steps on one flight's rows, to trace: name → (inputs, build).

    The numpy path's own functions (:mod:`kite_ros.control.batch`): ``flags``
    (``period_flags``), ``sample_settled`` and ``sample`` (``sample_metrics`` past the
    settling time and before it), ``step_fixed`` and ``step_reel`` (``physics_step``, r fixed
    or reeled). Inputs: the kite's parameters (:func:`kernel_parameters`), its :data:`ROWS`,
    and ``setpoint`` (m; the samples) or ``w`` (m/s), ``dt`` (s) and the servos'
    :data:`SERVO_FIELDS` (the steps). ``build(symbol, xp)`` returns every row's value after.
    """
    from kite_ros.control import batch

    def rows(s: Callable[[str], Symbol]) -> tuple[dict[str, Any], dict[str, Any]]:
        return {n: s(n) for n in STATE_ROWS}, {n: s(n) for n in METRIC_ROWS}

    def servo(s: Callable[[str], Symbol], prefix: str) -> SimpleNamespace:
        return SimpleNamespace(**{f: s(f"{prefix}{f}") for f in SERVO_FIELDS[:4]},
                               range=(s(f"{prefix}lo"), s(f"{prefix}hi")))

    def flags(s: Callable[[str], Symbol], xp: Any) -> dict[str, Any]:
        state, metrics = rows(s)
        batch.period_flags(traced_kite(model, s), state, metrics, xp)
        return {**state, **metrics}

    def sample(settling: bool) -> _Build:
        def build(s: Callable[[str], Symbol], xp: Any) -> dict[str, Any]:
            state, metrics = rows(s)
            batch.sample_metrics(traced_kite(model, s), state, metrics, s("setpoint"),
                                 settling, xp)
            return {**state, **metrics}
        return build

    def step(uses_reel: bool) -> _Build:
        def build(s: Callable[[str], Symbol], xp: Any) -> dict[str, Any]:
            state, metrics = rows(s)
            batch.physics_step(traced_kite(model, s), state, metrics, s("w"), s("dt"),
                               servo(s, "mo_"), servo(s, "re_") if uses_reel else None, xp)
            return {**state, **metrics}
        return build

    flight = (*kernel_parameters(model), *ROWS)
    servos = tuple(f"{p}{f}" for p in ("mo_", "re_") for f in SERVO_FIELDS)
    stepping = (*flight, "w", "dt", *servos)
    return {"flags": (flight, flags),
            "sample_settled": ((*flight, "setpoint"), sample(True)),
            "sample": ((*flight, "setpoint"), sample(False)),
            "step_fixed": (stepping, step(False)), "step_reel": (stepping, step(True))}


def law_step(law: Any) -> tuple[tuple[str, ...], tuple[str, ...], _Build, tuple[str, ...]]:
    """A batch law's update of one kite, to trace: (per-kite inputs, constants, build, outputs).

    ``law`` is a :class:`~kite_ros.control.batch.BatchPid` or ``BatchLqr``; what is traced is
    its own numpy path: :func:`~kite_ros.control.batch.interpolate` of the rows ``below_<c>``
    and ``above_<c>`` (columns c of its table, per-kite inputs too), ``Scheduled.of_columns``,
    then its ``period_update`` (the envelope guard's test included, on the design kite,
    traced :func:`traced_kite`). The per-kite inputs are ``batch.LAW_INPUTS``, its state
    (``state_<name>``) and the rows; the constants its ``CONSTANTS`` and the design kite's
    :func:`kernel_parameters`. The outputs: its ``OUTPUTS``, then its new ``STATE``.
    """
    from kite_ros.control import batch
    from kite_ros.control.schedule import Scheduled

    model = law.law.params.aero
    columns = law.columns
    rows = tuple(f"{side}_{c}" for side in ("below", "above") for c in range(columns))
    kite = (*batch.LAW_INPUTS, *(f"state_{name}" for name in law.STATE), *rows)
    outputs = (*law.OUTPUTS, *law.STATE)

    def build(s: Callable[[str], Symbol], xp: Any) -> dict[str, Any]:
        below, above = (np.array([s(f"{side}_{c}") for c in range(columns)], dtype=object)
                        for side in ("below", "above"))
        at = Scheduled.of_columns(*batch.interpolate(
            s("wind"), s("lo"), s("hi"), s("grid_below"), s("grid_above"), s("single"), below,
            above, xp))
        reading = SimpleNamespace(**{name: s(name) for name in batch.BatchMeasurement._fields})
        constants = SimpleNamespace(**{name: s(name) for name in law.CONSTANTS})
        state = {name: s(f"state_{name}") for name in law.STATE}
        after = law.period_update(constants, traced_kite(model, s), at, reading, state,
                                  s("valid"), xp)
        return {name: after[name] for name in outputs}

    return kite, (*law.CONSTANTS, *kernel_parameters(model)), build, outputs


def law_places(law: Any, constant: str, row: str, reading: str) -> Callable[[str], str]:
    """How generated code names each input of :func:`law_step` for ``law``.

    ``constant``, ``row`` and ``reading`` are formats: ``{i}`` the index among the constants or
    the per-kite inputs but the rows, ``{side}`` (``below``/``above``), ``{column}`` and
    ``{columns}`` a table row's element (numba indexes a 2-D array, C a flat one).
    """
    kite, constants, _, _ = law_step(law)
    readings = kite[:len(kite) - 2 * law.columns]

    def place(name: str) -> str:
        if name in constants:
            return constant.format(i=constants.index(name))
        if name.startswith(("below_", "above_")):
            side, column = name.split("_")
            return row.format(side=side, column=column, columns=law.columns)
        return reading.format(i=readings.index(name))

    return place


def law_constants(law: Any) -> np.ndarray:
    """The values of :func:`law_step`'s constants for ``law`` (its own, then its design kite's)."""
    return np.array([*law.constants.values(), *param_table(law.law.params, 1)[:, 0]])


# A batch law's compiled update (law_step traced: ``law_one``) on every kite, IEEE division
# as numpy's (a table of one row divides 0 by 0, and takes that row):
# X (per-kite inputs but the rows, × N), R the stacked rows of its tables, below and above
# each kite's two rows in R, K the constants; Y (outputs × N) is written.
_LAW_LOOP = '''
@numba.njit(cache=True, error_model="numpy")
def law_update(X, R, below, above, K, Y):
    for k in range(X.shape[1]):
        out = law_one(ALL_INPUTS)
        STORE_OUTPUTS
'''


def law_kernel(kernel: str, law: Any) -> Callable[[np.ndarray, np.ndarray, np.ndarray,
                                                  np.ndarray], np.ndarray]:
    """``law``'s update compiled: ``update(X, R, below, above)`` gives Y (module comment above).

    ``kernel``: ``numba`` (this module's loop) or ``simd`` (C in vector lanes,
    :func:`kite_ros.simd.law_update`). :class:`CompileError` where it cannot be had.
    """
    if not compiles(law.law.params.aero):
        raise CompileError(f"the {aero_type(law.law.params.aero).__name__} aerodynamic model "
                           f"is not compiled")
    constants = law_constants(law)
    outputs = len(law.OUTPUTS) + len(law.STATE)
    # What the traced code depends on (the constants are inputs): traced once a process.
    key = (kernel, type(law), aero_type(law.law.params.aero), law.uses_r, law.columns)
    if key not in _LAW_UPDATES:
        if kernel == "simd":
            from kite_ros import simd

            _LAW_UPDATES[key] = simd.law_update(law)
        elif numba_available():
            _LAW_UPDATES[key] = _kernel_module(_law_source(law)).law_update
        else:
            raise CompileError("numba is not installed")
    run = _LAW_UPDATES[key]

    def law_update(X: np.ndarray, R: np.ndarray, below: np.ndarray, above: np.ndarray
                   ) -> np.ndarray:
        Y = np.empty((outputs, X.shape[1]))
        run(X, R, below, above, constants, Y)
        return Y

    return law_update


_LAW_UPDATES: dict[tuple[Any, ...], Callable[..., None]] = {}


def _law_source(law: Any) -> str:
    """The numba module of ``law``'s :func:`law_step`, traced: ``law_one`` and its loop."""
    kite, constants, build, outputs = law_step(law)
    place = law_places(law, "K[{i}]", "R[{side}[k], {column}]", "X[{i}, k]")

    inputs = (*kite, *constants)
    source = trace("law_one", build, inputs,
                   lambda s, xp: tuple(build(s, xp).values()))
    loop = _LAW_LOOP.replace("ALL_INPUTS", ", ".join(place(n) for n in inputs)).replace(
        "STORE_OUTPUTS", "\n        ".join(f"Y[{j}, k] = out[{j}]"
                                           for j in range(len(outputs))))
    return ("# Generated by kite_ros.compiled from a batch law's numpy path: do not edit.\n"
            "import numba\nimport numpy as np\nfrom math import inf\n\n" + source
            + '\nlaw_one = numba.njit(cache=True, error_model="numpy")(law_one)\n' + loop)


# The physics steps of fly_batch between two control instants, flight by flight: the
# functions of flight_steps (the numpy path's own steps, traced) on each flight's rows in
# turn, the flight left at its first frozen step. ``winds`` is (N, steps): each flight's winds
# at the steps' middles, in a row.
_LOOP = '''
@numba.njit(cache=True)
def advance(P, S, M, winds, i0, i1, steps, first, setpoint, dt, motor, reel, uses_reel):
    UNPACK_SERVOS
    for j in range(S.shape[1]):
        if M[ALIVE, j] == 0.0:
            continue
        UNPACK_PARAMS
        UNPACK_ROWS
        ALL_ROWS = flags(ALL_PARAMS, ALL_ROWS)
        for i in range(i0, i1):
            if i >= first:
                ALL_ROWS = sample_settled(ALL_PARAMS, ALL_ROWS, setpoint)
            else:
                ALL_ROWS = sample(ALL_PARAMS, ALL_ROWS, setpoint)
            if i == steps:
                break
            if uses_reel:
                ALL_ROWS = step_reel(ALL_PARAMS, ALL_ROWS, winds[j, i], dt, ALL_SERVOS)
            else:
                ALL_ROWS = step_fixed(ALL_PARAMS, ALL_ROWS, winds[j, i], dt, ALL_SERVOS)
            if alive == 0.0:
                break
        STORE_ROWS
'''


# The envelope guard's crossings (GainSchedule.protect): for each capped command, the s in
# [0, 1] where eq. 23's residual at the top's pitch changes sign along the line from the
# operating point's bridle (s = 0) to the command (s = 1), the design kite's parameters in
# P[:, 0]. Regula falsi, Illinois variant (the end kept twice has its residual halved), with
# a bisection wherever two steps did not halve the bracket, to a bracket of 1e-15: the root
# to rounding, where brentq's (xtol 1e-9) is within 1e-9.
_GUARD = '''
@numba.njit(cache=True)
def crossings(P, top, d0, dd, w, r0, dr, out):
    j = 0
    for k in range(top.size):
        UNPACK_PARAMS
        a, b = 0.0, 1.0
        fa = kite_balance(ALL_PARAMS, top[k], d0[k] + a * dd[k], w[k], r0[k] + a * dr[k])[0]
        fb = kite_balance(ALL_PARAMS, top[k], d0[k] + b * dd[k], w[k], r0[k] + b * dr[k])[0]
        kept = 0
        widths = (2.0, 2.0)
        for _ in range(200):
            width = b - a
            if width <= 1e-15 or fa == 0.0 or fb == 0.0:
                break
            c = (a * fb - b * fa) / (fb - fa)
            if not (a < c < b) or width > 0.5 * widths[0]:
                c = 0.5 * (a + b)
            widths = (widths[1], width)
            fc = kite_balance(ALL_PARAMS, top[k], d0[k] + c * dd[k], w[k], r0[k] + c * dr[k])[0]
            if fc == 0.0:
                a, b = c, c
                break
            if (fc > 0.0) == (fb > 0.0):
                b, fb = c, fc
                if kept == -1:
                    fa *= 0.5
                kept = -1
            else:
                a, fa = c, fc
                if kept == 1:
                    fb *= 0.5
                kept = 1
        if fa == 0.0:
            out[k] = a
        elif fb == 0.0:
            out[k] = b
        else:
            out[k] = 0.5 * (a + b)
'''


def _loop(model: Any) -> str:
    names = kernel_parameters(model)
    servos = [f"{p}{f}" for p in ("mo_", "re_") for f in SERVO_FIELDS]
    state = {name: k for k, name in enumerate(STATE_ROWS)}
    metric = {name: k for k, name in enumerate(METRIC_ROWS)}

    def place(name: str) -> str:
        return f"S[{state[name]}, j]" if name in state else f"M[{metric[name]}, j]"

    lines = {
        "UNPACK_SERVOS": "\n    ".join(
            f"{name} = {'motor' if name.startswith('mo_') else 'reel'}[{k % 6}]"
            for k, name in enumerate(servos)),
        "UNPACK_PARAMS": "\n        ".join(f"{n} = P[{k}, j]" for k, n in enumerate(names)),
        "UNPACK_ROWS": "\n        ".join(f"{n} = {place(n)}" for n in ROWS),
        "STORE_ROWS": "\n        ".join(f"{place(n)} = {n}" for n in ROWS),
        "ALL_ROWS": ", ".join(ROWS), "ALL_PARAMS": ", ".join(names),
        "ALL_SERVOS": ", ".join(servos)}
    text = _LOOP + _GUARD
    for placeholder, replacement in lines.items():
        text = text.replace(placeholder, replacement)
    constants = "\n".join(f"{name.upper()} = {k}" for k, name in enumerate(METRIC_ROWS))
    return constants + "\n" + text


def _rows_source(model: Any) -> str:
    """:func:`flight_steps` traced: each a function of its inputs returning every row."""
    def every_row(build: _Build) -> Callable[[Callable[[str], Symbol], Any], tuple[Any, ...]]:
        def rows(s: Callable[[str], Symbol], xp: Any) -> tuple[Any, ...]:
            after = build(s, xp)  # once: a build per row traced the same lines 30 times over
            return tuple(after[row] for row in ROWS)

        return rows

    return "\n\n".join(trace(name, build, inputs, every_row(build))
                       for name, (inputs, build) in flight_steps(model).items())


def numba_available() -> bool:
    """Whether numba imports here."""
    return importlib.util.find_spec("numba") is not None


def kernel_choice(kernel: str | None = None) -> str:
    """``numba``, ``numpy`` or ``simd``: ``kernel`` or else ``KITE_ROS_KERNEL`` (module doc)."""
    wanted = kernel or os.environ.get("KITE_ROS_KERNEL", "auto") or "auto"
    if wanted not in KERNELS:
        raise ValueError(f"KITE_ROS_KERNEL must be one of {', '.join(KERNELS)}, got {wanted!r}")
    if wanted == "numba" and not numba_available():
        raise CompileError("the numba kernel was asked for (KITE_ROS_KERNEL=numba) but numba "
                           "is not installed: pip install numba, or KITE_ROS_KERNEL=numpy")
    if wanted == "simd":
        from kite_ros.simd import c_compiler

        if c_compiler() is None:
            raise CompileError("the SIMD kernel was asked for (KITE_ROS_KERNEL=simd) but there "
                               "is no C compiler (gcc, or $CC): KITE_ROS_KERNEL=numba or numpy")
    if wanted == "auto":
        return "numba" if numba_available() else "numpy"
    return wanted


def cache_dir() -> Path:
    """The compiled kernels' folder (made if missing): ``$KITE_ROS_CACHE``, else the user's cache.

    A home that cannot be written: a folder of this user's under the temporary one.
    """
    root = os.environ.get("KITE_ROS_CACHE")
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    folder = Path(root) if root else Path(base) / "kite_ros"
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError:
        folder = Path(tempfile.gettempdir()) / f"kite_ros-{os.getuid()}"
        folder.mkdir(parents=True, exist_ok=True)
    return folder


@functools.lru_cache(maxsize=8)
def _kernel_module(source: str) -> ModuleType:
    digest = hashlib.sha256(source.encode()).hexdigest()[:16]
    name = f"kite_ros_kernel_{digest}"
    if name in sys.modules:
        return sys.modules[name]
    path = cache_dir() / f"{name}.py"
    # Written once: numba's cache is keyed on the file's time stamp, so it must not change.
    if not path.exists() or path.read_text() != source:
        partial = path.with_suffix(f".{os.getpid()}.tmp")
        partial.write_text(source)
        partial.replace(path)  # atomic: workers starting together read a whole file
    spec = importlib.util.spec_from_file_location(name, path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module


def closed_loop_kernel(model: Any) -> Callable[..., None]:
    """The compiled ``advance`` of ``fly_batch`` for ``model``'s type of aerodynamics.

    Its arguments: see :data:`_LOOP`; :class:`CompileError` if it cannot be had.
    """
    return kernel_module(model).advance  # type: ignore[no-any-return]


def guard_crossings(params: Any) -> Callable[..., np.ndarray]:
    """The compiled crossings of ``GainSchedule.protect`` for the design kite ``params``.

    ``crossings(top, δ0, Δδ, W0, r0, Δr)`` (arrays of the capped commands) gives each one's
    s in [0, 1] (:data:`_GUARD`); :class:`CompileError` if it cannot be had.
    """
    solve = kernel_module(params.aero).crossings
    table = param_table(params, 1)

    def crossings(*columns: np.ndarray) -> np.ndarray:
        arrays = [np.ascontiguousarray(c, dtype=float) for c in columns]
        out = np.empty(arrays[0].size)
        solve(table, *arrays, out)
        return out

    return crossings


def kernel_module(model: Any) -> ModuleType:
    """The compiled module of ``model``'s type of aerodynamics.

    It holds ``advance``, ``crossings``, the traced ``kite_balance`` (see
    :func:`traced_source`) and :func:`flight_steps`' functions, each of its inputs returning
    every one of :data:`ROWS`. Built once per type and process (the source is traced anew
    only for a new type).
    """
    if not numba_available():
        raise CompileError("numba is not installed")
    if not compiles(model):
        raise CompileError(f"the {aero_type(model).__name__} aerodynamic model is not "
                           f"compiled")
    return _module_of(aero_type(model))


@functools.lru_cache(maxsize=8)
def _module_of(model_type: type) -> ModuleType:
    model = SimpleNamespace(model_type=model_type)  # the type is all the tracing reads
    header = ("# Generated by kite_ros.compiled from the model's equations: do not edit.\n"
              "import numba\nimport numpy as np\nfrom math import inf\n\n")
    names = ("kite_balance", *flight_steps(model))
    jitted = "\n".join(f"{name} = numba.njit(cache=True)({name})" for name in names)
    source = (header + traced_source(model) + "\n\n" + _rows_source(model) + "\n" + jitted
              + "\n\n" + _loop(model))
    return _kernel_module(source)
