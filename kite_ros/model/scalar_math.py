"""A numpy-like namespace over :mod:`math` for plain floats, and the model traced onto it.

- :data:`SCALAR`: the model's functions take ``xp``, the array namespace to compute with, so
  that one implementation of each equation serves both a batch of kites (``xp=numpy``,
  vectorised) and the simulator's single kite (``xp=SCALAR``), where numpy's per-call overhead
  on 0-d values would make the real-time loop several times slower.
- :func:`scalar_kernel`: a model function called with ``xp=SCALAR`` runs as a straight-line
  Python function of floats instead, traced from that same function (the tracer of
  :mod:`kite_ros.compiled`) with the kite's parameters folded in: the same operations on the
  same floats in the same order, so the same results bit for bit, without the calls, the
  ``xp`` look-ups and the :class:`~kite_ros.model.Bridle` field reads of each evaluation
  (an RK4 step of the Table 1 kite: 51 → 31 µs of CPU on a loaded 2-core machine). Traced
  once per kite, function and line (fixed or a winch's), in ~10 ms.
- A function that branches in Python on a value, a model without closed forms (tabulated),
  or a parameter object that is not a KiteParams keeps the generic path.
- Where a C compiler is there, each kernel runs as C (:mod:`kite_ros.scalar_c`, chosen by
  ``KITE_ROS_SCALAR``): the same floats bit for bit, its Python kernel called wherever Python
  would raise; the Python kernel (:func:`_run`) stays the reference.
"""

from __future__ import annotations

import functools
import math
import re
from collections.abc import Callable, Hashable, Sequence
from types import SimpleNamespace
from typing import Any

import numpy as np

__all__ = ["SCALAR", "clear_kernels", "scalar_kernel", "traced_kernel"]


def _where(condition: bool, a: float, b: float) -> float:
    return a if condition else b


def _interp(x: float, points: Any, values: Any) -> float:
    return float(np.interp(x, points, values))


SCALAR = SimpleNamespace(
    sin=math.sin,
    cos=math.cos,
    sqrt=math.sqrt,
    arctan2=math.atan2,
    where=_where,
    minimum=min,
    maximum=max,
    interp=_interp,
)

#: The fields of a Bridle, in order (``kite_ros.model.dynamics.Bridle._fields``).
_BRIDLE = ("delta", "r", "delta_rate", "delta_accel", "r_rate", "r_accel", "l", "l_rate",
           "l_accel")

#: What a traced function's inputs are, after ``params``: ``state`` (Γ, Γ̇, θ, θ̇), ``float``,
#: ``bridle`` (one Bridle, its nine fields), ``bridles`` (three), ``floats`` (three).
_WIDTH = {"state": 4, "float": 1, "bridle": 9, "bridles": 27, "floats": 3}

Kernel = Callable[..., tuple[Any, ...]]


def _straight_line(function: Callable[..., Any], params: Any, layout: tuple[str, ...],
                   fixed_line: bool, outputs: Callable[[Any], tuple[Any, ...]]) -> Kernel:
    """``function(params, *inputs, xp)`` traced on symbolic inputs, as Python source, run."""
    from kite_ros.compiled import trace
    from kite_ros.model.dynamics import Bridle

    names: list[str] = []
    for k, kind in enumerate(layout):
        if kind == "state":
            names += [f"x{k}_{i}" for i in range(4)]
        elif kind in ("bridle", "bridles"):
            names += [f"b{k}_{j}_{f}" for j in range(1 if kind == "bridle" else 3)
                      for f in _BRIDLE]
        else:
            names += [f"v{k}_{i}" for i in range(_WIDTH[kind])]

    def build(symbol: Callable[[str], Any], xp: Any) -> tuple[Any, ...]:
        def bridle(k: int, j: int) -> Any:
            # A fixed line is params.l, as line_length takes it: folded in like the kite's.
            return Bridle(*(None if fixed_line and f == "l" else symbol(f"b{k}_{j}_{f}")
                            for f in _BRIDLE))

        inputs: list[Any] = []
        for k, kind in enumerate(layout):
            if kind == "state":
                inputs.append(tuple(symbol(f"x{k}_{i}") for i in range(4)))
            elif kind == "float":
                inputs.append(symbol(f"v{k}_0"))
            elif kind == "floats":
                inputs.append(tuple(symbol(f"v{k}_{i}") for i in range(3)))
            elif kind == "bridle":
                inputs.append(bridle(k, 0))
            else:
                inputs.append(tuple(bridle(k, j) for j in range(3)))
        return outputs(function(params, *inputs, xp))

    return _kernel(trace("kernel", function, names, build), function.__name__)


def _lean_source(source: str) -> str:
    # np.sin(t3) → sin(t3), one global look-up: SCALAR's own functions are bound to the names.
    return _lean(re.sub(r"\bnp\.(\w+)\(", r"\1(", source))


def _python(lean: str, name: str) -> Kernel:
    namespace: dict[str, Any] = {**vars(SCALAR), "inf": math.inf}
    exec(compile(lean, f"<{name} traced>", "exec"), namespace)
    return namespace["kernel"]  # type: ignore[no-any-return]


def _run(source: str, name: str) -> Kernel:
    """The traced ``def kernel(...)`` of ``source``, compiled on :data:`SCALAR`: the reference."""
    return _python(_lean_source(source), name)


def _kernel(source: str, name: str) -> Kernel:
    """:func:`_run`'s kernel, as C where it can be (:func:`kite_ros.scalar_c.c_kernel`).

    The C computes the same floats and calls the Python kernel wherever Python would raise.
    """
    from kite_ros.scalar_c import c_kernel

    lean = _lean_source(source)
    compiled: list[Kernel] = []

    def python(*args: Any, **kwargs: Any) -> Any:
        # The C's rare calls of its Python kernel: compiled at the first (3.7 ms for a
        # physics step, more than the C costs to bind), the same kernel as _run's.
        if not compiled:
            compiled.append(_python(lean, name))
        return compiled[0](*args, **kwargs)

    return c_kernel(lean, python) or _python(lean, name)


#: A traced line (:func:`kite_ros.compiled.trace`: one operation on names and parenthesised
#: constants, no spaces within an operand).
_LINE = re.compile(r"    (\w+) = (.*)")
#: Operations on floats that cannot raise (overflow gives inf, not an exception): + − × and
#: comparisons, negation, abs, a conditional. A traced value that no output reads is dropped
#: only if it is one of these, so that a kernel raises exactly where its untrimmed self did (a
#: division by zero, a math domain error).
_CANNOT_RAISE = re.compile(r"\S+ (?:[-+*]|[<>]=?) \S+|-\w+|abs\(\w+\)|\S+ if \S+ else \S+")
_MIN_MAX = re.compile(r"(maximum|minimum)\((\S+), (\S+)\)")
_NAME = re.compile(r"[A-Za-z_]\w*")


def _lean(source: str) -> str:
    """The traced kernel ``source`` with the same results, bit for bit, in less time.

    - ``maximum(a, b)`` (``max``) is ``b if b > a else a`` and ``minimum(a, b)`` (``min``)
      ``b if b < a else a``: the builtins' own rule (the second item only if it compares
      greater, or less), NaN and signed zeros included, without a call (18 of them in a
      physics step).
    - A value no output reads is not computed, if computing it cannot raise (7 of a
      physics step's 592 lines).

    The same outputs, and the same exceptions, as the kernel as traced: compared on 228 000
    calls of the 57 kernels a part of the suite traces, with random, infinite, NaN and
    signed-zero inputs. A physics step of the Table 1 kite: 21.8 → 18.5 µs a call; the
    rewrite, on the source's text, costs 0.5 ms once (3.6 ms to compile the step either way;
    the same rewrite on its syntax tree took 16 ms, as much as the kernel saves in 5 000
    steps, and many kernels fly fewer).
    """
    head, *lines, result = source.rstrip("\n").split("\n")
    live = set(_NAME.findall(result))
    kept: list[str] = []
    for line in reversed(lines):
        match = _LINE.fullmatch(line)
        if match is None:
            raise ValueError(f"not a traced line: {line!r}")
        name, value = match.groups()
        if name not in live and _CANNOT_RAISE.fullmatch(value):
            continue
        live.update(_NAME.findall(value))
        pair = _MIN_MAX.fullmatch(value)
        if pair is not None:
            a, b = pair.group(2), pair.group(3)
            compare = ">" if pair.group(1) == "maximum" else "<"
            line = f"    {name} = {b} if {b} {compare} {a} else {a}"
        kept.append(line)
    return "\n".join([head, *reversed(kept), result, ""])


@functools.lru_cache(maxsize=256)
def _kernel_of(function: Callable[..., Any], params: Any, layout: tuple[str, ...],
               fixed_line: bool, outputs: Callable[[Any], tuple[Any, ...]]) -> Kernel | None:
    from kite_ros.compiled import CompileError, compiles

    if not compiles(params.aero):
        return None
    try:
        return _straight_line(function, params, layout, fixed_line, outputs)
    except CompileError:  # a model that branches in Python: the generic path stays
        return None


#: The kernels by the identity of the kite's parameters (hashing a KiteParams costs more than
#: a small kernel's call); each entry holds its params, so an id is not reused while listed.
_BY_ID: dict[tuple[int, Any, bool], tuple[Any, Kernel | None]] = {}


def _as_tuple(value: Any) -> tuple[Any, ...]:
    return tuple(value)


def scalar_kernel(function: Callable[..., Any], params: Any, layout: tuple[str, ...],
                  fixed_line: bool,
                  outputs: Callable[[Any], tuple[Any, ...]] = _as_tuple) -> Kernel | None:
    """``function`` of the kite ``params`` as a straight-line function of floats, or None.

    ``function(params, *inputs, xp)`` is a model function whose inputs, after ``params``, are
    of the kinds of ``layout`` (``state``, ``float``, ``bridle``, ``bridles``, ``floats``: see
    :data:`_WIDTH`); the kernel takes them flattened, in that order, a Bridle as its nine
    fields, and returns ``outputs`` of the function's result (its tuple by default) as a
    tuple. ``fixed_line``: the bridles' ``l`` is None (the line of ``params.l``); the kernel
    then ignores the ``l`` it is passed. None where the kite cannot be traced (tabulated
    aerodynamics, a parameter object that is not a :class:`~kite_ros.model.KiteParams`).
    """
    key = (id(params), function, fixed_line)
    entry = _BY_ID.get(key)
    if entry is not None and entry[0] is params:
        return entry[1]
    from kite_ros.model.params import KiteParams

    kernel = None
    if type(params) is KiteParams:
        try:
            kernel = _kernel_of(function, params, layout, fixed_line, outputs)
        except TypeError:  # an unhashable aerodynamic model
            kernel = None
    if len(_BY_ID) >= 1024:
        _BY_ID.clear()
    _BY_ID[key] = (params, kernel)
    return kernel


#: Kernels of :func:`traced_kernel`, by their key.
_TRACED: dict[Hashable, Kernel] = {}


def traced_kernel(key: Hashable, function: Callable[..., Any], arguments: Sequence[str],
                  build: Callable[[Callable[[str], Any], Any], tuple[Any, ...]]) -> Kernel:
    """``function``'s computation on the floats ``arguments`` as a straight-line function.

    For functions of other parameters than a kite's (a servo's, say): ``build(symbol, xp)``
    calls ``function`` with ``symbol(name)`` for each argument, its parameters folded in,
    and returns its outputs as a flat tuple; the kernel takes the arguments in order and
    returns that tuple, computed by the same operations in the same order. Traced once per
    ``key`` (which must name the parameters folded in), until :func:`clear_kernels`.
    """
    from kite_ros.compiled import trace

    kernel = _TRACED.get(key)
    if kernel is None:
        if len(_TRACED) >= 1024:
            _TRACED.clear()
        kernel = _TRACED[key] = _kernel(trace("kernel", function, arguments, build),
                                        function.__name__)
    return kernel


def clear_kernels() -> None:
    """Forget every kernel: the next call traces the model functions as they are now.

    For a process that changes the model's code under it (mutmut's mutants, switched in a
    forked child): a kernel traced before holds the equations of then.
    """
    _BY_ID.clear()
    _TRACED.clear()
    _kernel_of.cache_clear()
