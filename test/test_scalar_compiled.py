"""The C scalar kernels (``kite_ros.scalar_c``) against the Python kernels they are built from.

Every kernel a set of flights and model calls traces (the model's functions of three kites,
fixed and moving lines; the closed loop's physics step with a fixed bridle, a reel, a winch
and both; the servos: the 26 structures the whole pure suite builds) is built in C and
called on random inputs and on edge inputs (±inf, NaN, ±0.0, ±1e308, and inputs that are not
floats) beside its Python kernel: the same outputs bit for bit (NaN as NaN: its sign and
payload are the hardware's), of the same types, or the same exception with the same message.
The C must be the path taken: on a normal flight it never calls its Python kernel.
"""

from __future__ import annotations

import math
import random
import shutil
import struct
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest

from kite_ros import scalar_c
from kite_ros.aero import LinearAero
from kite_ros.control import fly
from kite_ros.model import (
    Bridle,
    KiteParams,
    flight_events,
    line_tension,
    rk4_step,
    scalar_math,
    simulate,
    state_derivative,
)
from kite_ros.model.equilibrium import line_angle, pitch_balance
from kite_ros.model.scalar_math import SCALAR, scalar_kernel
from kite_ros.winch import HAND_WINCH

pytestmark = pytest.mark.skipif(scalar_c._compiler() is None,
                                reason="no C compiler or no Python.h")

KITES = (KiteParams(), KiteParams(aero=LinearAero()),
         KiteParams(m=0.45, l=60.0, r=0.8, r_g=0.22, x_com=0.35))
EDGES = (math.inf, -math.inf, math.nan, 0.0, -0.0, 1e308, -1e308)
#: Inputs the C does not take: the Python kernel computes (or raises) on them.
NOT_FLOATS = (1, True, np.float64(0.5), None)


class Recorded:
    """A C kernel as built, its Python kernel, and the calls the C passed on to it."""

    def __init__(self, lean: str, python: Callable[..., Any],
                 build: Callable[..., Any]) -> None:
        self.lean, self.python, self.passed_on = lean, python, 0

        def counted(*args: Any, **kwargs: Any) -> Any:
            self.passed_on += 1
            return python(*args, **kwargs)

        self.c = build(lean, counted)


def _work() -> None:
    """The model's scalar kernels and the closed loop's, as the suite calls them."""
    rng = random.Random("work")
    for params in KITES:
        for line in (None, 100.0):
            x = (0.9, 0.1, 0.2, -0.3)
            bridle = Bridle(0.8, 1.0, 0.1, 0.2, 0.0, 0.0, line, 0.0, 0.0)
            state_derivative(params, x, bridle, 6.0, SCALAR)
            line_tension(params, x, bridle, 6.0, SCALAR)
            flight_events(params, x, bridle, 6.0, SCALAR)
            rk4_step(params, x, 0.01, (bridle,) * 3, (6.0, 6.0, 6.0), SCALAR)
        pitch_balance(params, 0.1, 0.8, 7.0, 1.0, SCALAR)
        pitch_balance(params, 0.1, 0.8, 7.0, xp=SCALAR)
        line_angle(params, 0.1, 7.0, SCALAR)
        simulate(params, 0.5, 0.8, 6.0 + rng.random(), (0.9, 0.0, 0.1, 0.0), dt=0.01)
    fly(KITES[0], "pid", 7.0, 0.5)
    fly(KITES[0], "lqr", 7.0, 0.5, r_range=(0.7, 1.3))
    fly(KITES[0], "pid", 7.0, 0.5, l=lambda t: 100.0 + t, winch=HAND_WINCH)
    fly(KITES[0], "lqr", 7.0, 0.5, r_range=(0.7, 1.3), l=lambda t: 100.0 + t, winch=HAND_WINCH)


@pytest.fixture(scope="module")
def recorded() -> list[Recorded]:
    made: dict[str, Recorded] = {}
    real = scalar_c.c_kernel

    def record(lean: str, python: Callable[..., Any]) -> Any:
        if lean not in made:
            made[lean] = Recorded(lean, scalar_math._python(lean, "reference"), real)
        return made[lean].c

    with pytest.MonkeyPatch.context() as patch:
        patch.setenv("KITE_ROS_SCALAR", "c")  # whatever the session's switch says
        patch.setattr(scalar_c, "c_kernel", record)
        scalar_math.clear_kernels()
        try:
            _work()
        finally:
            scalar_math.clear_kernels()
    return list(made.values())


def _outcome(kernel: Callable[..., Any], args: tuple[Any, ...]) -> tuple[Any, ...]:
    """What ``kernel(*args)`` gives: each output's type and bits (NaN as NaN), or its error."""
    try:
        out = kernel(*args)
    except Exception as error:  # the exception is the outcome compared
        return ("raises", type(error), str(error))

    def bits(value: Any) -> Any:
        if isinstance(value, float) and math.isnan(value):
            return "nan"
        return struct.pack("<d", value) if isinstance(value, float) else repr(value)

    return ("returns", type(out), tuple((type(v), bits(v)) for v in out))


def _c_of(source: str) -> Any:
    """The C kernel of a traced kernel's ``source`` (None where it has none), beside its Python."""
    return scalar_c.c_kernel(source, scalar_math._python(source, "test"))


def _inputs(rng: random.Random, n: int) -> list[Any]:
    return [rng.choice((rng.uniform(0.1, 1.5), rng.uniform(-3.0, 3.0), rng.uniform(2.0, 120.0)))
            for _ in range(n)]


def test_every_traced_kernel_has_its_c(recorded: list[Recorded]) -> None:
    # 3 kites × (4 functions × 2 lines + pitch balance ×2 + line angle) and the flights' kernels
    assert len(recorded) > 30
    assert all(r.c is not None for r in recorded), [r.lean[:60] for r in recorded if r.c is None]
    assert all(type(r.c).__name__ == "builtin_function_or_method" for r in recorded)


def test_c_kernels_equal_the_python_kernels_on_random_inputs(recorded: list[Recorded]) -> None:
    rng = random.Random("random inputs")
    returned = raised = 0
    for r in recorded:
        n = r.python.__code__.co_argcount
        by_c = 0
        for _ in range(300):
            args = tuple(_inputs(rng, n))
            before = r.passed_on
            want = _outcome(r.python, args)
            assert _outcome(r.c, args) == want, (r.lean[:80], args)
            returned += want[0] == "returns"
            raised += want[0] == "raises"
            if want[0] == "raises":
                assert r.passed_on == before + 1  # Python raised: the C gave up and said so
            by_c += r.passed_on == before
        assert by_c > 100, r.lean[:80]  # the compiled path is the one taken
    assert returned > 10 * raised  # random inputs rarely raise (edge inputs do)


def test_c_kernels_equal_the_python_kernels_on_edge_inputs(recorded: list[Recorded]) -> None:
    rng = random.Random("edge inputs")
    outcomes: set[str] = set()
    for r in recorded:
        n = r.python.__code__.co_argcount
        cases = [tuple([edge] * n) for edge in EDGES]
        for k in range(n):
            for edge in (*EDGES, *NOT_FLOATS):
                args = _inputs(rng, n)
                args[k] = edge
                cases.append(tuple(args))
        for _ in range(50):
            cases.append(tuple(rng.choice((*EDGES, *_inputs(rng, 3))) for _ in range(n)))
        cases += [tuple(_inputs(rng, n - 1)), tuple(_inputs(rng, n + 1))]  # a wrong count
        for args in cases:
            want = _outcome(r.python, args)
            assert _outcome(r.c, args) == want, (r.lean[:80], args)
            outcomes.add(want[0] if want[0] == "returns" else want[1].__name__)
    # Division by zero, math domain errors, wrong types and counts, as well as results.
    assert {"returns", "ZeroDivisionError", "ValueError", "TypeError"} <= outcomes


def test_keyword_arguments_go_to_the_python_kernel(recorded: list[Recorded]) -> None:
    r = recorded[0]
    n = r.python.__code__.co_argcount
    name = r.python.__code__.co_varnames[n - 1]
    args = _inputs(random.Random(0), n)
    want, before = r.python(*args), r.passed_on
    assert r.c(*args[:-1], **{name: args[-1]}) == want and r.passed_on == before + 1
    assert r.c(*args) == want and r.passed_on == before + 1


def test_a_closed_loop_flight_is_the_python_kernels_flight_and_runs_in_c(monkeypatch) -> None:
    def flight() -> Any:
        scalar_math.clear_kernels()
        return fly(KITES[0], "lqr", 7.0, 5.0, r_range=(0.7, 1.3))

    monkeypatch.setenv("KITE_ROS_SCALAR", "python")
    python = flight()
    monkeypatch.setenv("KITE_ROS_SCALAR", "c")
    passed_on: list[int] = []
    real = scalar_c.c_kernel

    def counting(lean: str, fallback: Callable[..., Any]) -> Any:
        def counted(*args: Any) -> Any:
            passed_on.append(1)
            return fallback(*args)
        return real(lean, counted)

    monkeypatch.setattr(scalar_c, "c_kernel", counting)
    compiled = flight()
    scalar_math.clear_kernels()
    for name in ("t", "x", "delta", "r", "altitude_q", "tension"):
        np.testing.assert_array_equal(getattr(compiled, name), getattr(python, name))
    assert passed_on == []  # every step in C


def test_the_switch(monkeypatch) -> None:
    layout = ("state", "float", "bridles", "floats")

    def kernel_type() -> str:
        scalar_math.clear_kernels()
        return type(scalar_kernel(rk4_step, KITES[0], layout, True)).__name__

    try:
        monkeypatch.delenv("KITE_ROS_KERNEL", raising=False)
        monkeypatch.delenv("KITE_ROS_SCALAR", raising=False)
        assert kernel_type() == "builtin_function_or_method"
        monkeypatch.setenv("KITE_ROS_KERNEL", "numpy")
        assert kernel_type() == "function"
        monkeypatch.setenv("KITE_ROS_SCALAR", "c")
        assert kernel_type() == "builtin_function_or_method"
        monkeypatch.setenv("KITE_ROS_SCALAR", "python")
        monkeypatch.delenv("KITE_ROS_KERNEL")
        assert kernel_type() == "function"
        monkeypatch.setenv("KITE_ROS_SCALAR", "fortran")
        with pytest.raises(ValueError, match="KITE_ROS_SCALAR must be one of auto, c, python"):
            kernel_type()
        monkeypatch.setenv("CC", "/nonexistent/cc")
        monkeypatch.setenv("KITE_ROS_SCALAR", "auto")
        assert kernel_type() == "function"  # no compiler: the Python kernels
        monkeypatch.setenv("KITE_ROS_SCALAR", "c")
        with pytest.raises(RuntimeError, match=r"KITE_ROS_SCALAR=c.*no C compiler"):
            kernel_type()
    finally:
        scalar_math.clear_kernels()


def test_kernels_the_c_would_compute_otherwise_keep_python(monkeypatch) -> None:
    monkeypatch.setenv("KITE_ROS_SCALAR", "c")

    def c_of(body: str) -> Any:
        source = f"def kernel(a, b):\n{body}\n    return (t1,)\n"
        return _c_of(source)

    assert c_of("    t0 = a > b\n    t1 = t0 + t0") is None  # True + True is 2, an int
    assert c_of("    t0 = a > b\n    t1 = -t0") is None
    assert c_of("    t0 = a ** b\n    t1 = t0 * a") is None
    assert c_of("    t0 = a > b\n    t1 = t0 if a else b") is None  # a bool or a float
    kernel = c_of("    t0 = a > b\n    t1 = t0 if a else (a < b)")
    assert kernel is not None and kernel(1.0, 2.0)[0] is False and kernel(0.0, 2.0)[0] is True


def test_one_build_per_structure_found_again_from_the_cache(tmp_path, monkeypatch) -> None:
    monkeypatch.setenv("KITE_ROS_CACHE", str(tmp_path))
    monkeypatch.setenv("KITE_ROS_SCALAR", "c")
    monkeypatch.setattr(scalar_c, "_BINDERS", {})
    source = "def kernel(a):\n    t0 = a * (0.25)\n    t1 = t0 / a\n    return (t1, t0,)\n"
    other = source.replace("(0.25)", "(3.0)")  # another kite's constant: the same structure
    quarter = _c_of(source)
    three = _c_of(other)
    assert quarter is not None and three is not None
    assert quarter(2.0) == (0.25, 0.5) and three(2.0) == (3.0, 6.0)
    assert len(list(tmp_path.glob("kite_ros_scalar_*.so"))) == 1
    assert len(list(tmp_path.glob("kite_ros_scalar_*.c"))) == 1  # the source, kept
    with pytest.raises(ZeroDivisionError):
        quarter(0.0)
    # A process that finds the library loads it: no compiler run.
    monkeypatch.setattr(scalar_c, "_BINDERS", {})

    def no_compiler(*args: Any, **kwargs: Any) -> Any:
        raise AssertionError(f"ran {args}")

    monkeypatch.setattr(scalar_c.subprocess, "run", no_compiler)
    again = _c_of(source)
    assert again is not None and again(2.0) == (0.25, 0.5)


def test_a_c_kernels_own_python_kernel_takes_what_the_c_passes_on(monkeypatch) -> None:
    # scalar_math._kernel's fallback, not the fixture's: keywords, non-floats and errors reach
    # the Python kernel it compiles, whose traceback names the traced function.
    source = "def kernel(a, b):\n    t0 = a / b\n    t1 = np.sin(t0)\n    return (t1, t0,)\n"
    monkeypatch.setenv("KITE_ROS_SCALAR", "c")
    kernel = scalar_math._kernel(source, "halve")
    assert type(kernel).__name__ == "builtin_function_or_method"
    want = (math.sin(0.5), 0.5)
    assert kernel(1.0, 2.0) == want and kernel(1.0, b=2.0) == want and kernel(a=1.0, b=2.0) == want
    assert kernel(1, 2.0) == want and kernel(np.float64(1.0), 2) == want
    with pytest.raises(ZeroDivisionError) as error:
        kernel(1.0, 0.0)
    assert error.traceback[-1].path == "<halve traced>"
    monkeypatch.setenv("KITE_ROS_SCALAR", "python")
    python = scalar_math._kernel(source, "halve")
    assert python(1.0, b=2.0) == want and python.__code__.co_filename == "<halve traced>"


def test_the_compiler_is_looked_up_again_on_another_path(tmp_path, monkeypatch) -> None:
    # The look-up is cached by ($CC, $PATH): a PATH without gcc finds none, whatever came before.
    monkeypatch.delenv("CC", raising=False)
    if shutil.which("gcc") is None:
        pytest.skip("the compiler is $CC alone")
    assert scalar_c._compiler() is not None
    monkeypatch.setenv("PATH", str(tmp_path))
    assert scalar_c._compiler() is None
    monkeypatch.setenv("KITE_ROS_SCALAR", "auto")
    assert scalar_c.scalar_choice() == "python"
    monkeypatch.setenv("KITE_ROS_SCALAR", "c")
    with pytest.raises(RuntimeError) as error:
        scalar_c.scalar_choice()
    assert str(error.value) == ("the C scalar kernels were asked for (KITE_ROS_SCALAR=c) but "
                                "there is no C compiler (gcc, or $CC) or no Python.h: "
                                "KITE_ROS_SCALAR=python")


def test_sine_and_cosine_of_one_angle_call_libms_sin_and_cos(tmp_path, monkeypatch) -> None:
    # Not glibc's sincos, which gcc would fuse them into (-fno-builtin-sin, -fno-builtin-cos):
    # the sin and cos that Python's math calls.
    monkeypatch.setenv("KITE_ROS_CACHE", str(tmp_path))
    monkeypatch.setenv("KITE_ROS_SCALAR", "c")
    monkeypatch.setattr(scalar_c, "_BINDERS", {})
    source = ("def kernel(a):\n    t0 = sin(a)\n    t1 = cos(a)\n    t2 = arctan2(t0, t1)\n"
              "    return (t0, t1, t2,)\n")
    kernel = _c_of(source)
    assert kernel is not None and kernel(0.5) == (math.sin(0.5), math.cos(0.5), 0.5)
    (library,) = tmp_path.glob("kite_ros_scalar_*.so")
    symbols = library.read_bytes()
    assert b"sincos" not in symbols
    assert b"\0sin\0" in symbols and b"\0cos\0" in symbols and b"\0atan2\0" in symbols
    assert b"libm.so" in symbols  # linked against libm (-lm), not left to the process's


def test_scalar_choice_names_the_kernels_an_empty_switch_is_auto(monkeypatch) -> None:
    monkeypatch.delenv("KITE_ROS_KERNEL", raising=False)
    monkeypatch.delenv("KITE_ROS_SCALAR", raising=False)
    assert scalar_c.scalar_choice() == "c"  # a compiler is there (the module's skipif)
    monkeypatch.setenv("KITE_ROS_SCALAR", "")
    assert scalar_c.scalar_choice() == "c"
    monkeypatch.setenv("KITE_ROS_KERNEL", "numpy")
    assert scalar_c.scalar_choice() == "python"
    monkeypatch.setenv("KITE_ROS_SCALAR", "c")
    assert scalar_c.scalar_choice() == "c"
    monkeypatch.setenv("KITE_ROS_SCALAR", "python")
    monkeypatch.delenv("KITE_ROS_KERNEL")
    assert scalar_c.scalar_choice() == "python"


def test_a_build_that_fails_says_why_and_leaves_no_file(tmp_path, monkeypatch) -> None:
    # A compiler that fails: under auto the Python kernel, under c gcc's last line of stderr.
    cc = tmp_path / "bin" / "cc"
    cc.parent.mkdir()
    cc.write_text("#!/bin/sh\necho 'cc: first' >&2\necho 'cc: no such target' >&2\nexit 3\n")
    cc.chmod(0o755)
    cache = tmp_path / "cache"
    monkeypatch.setenv("CC", str(cc))
    monkeypatch.setenv("KITE_ROS_CACHE", str(cache))
    monkeypatch.setattr(scalar_c, "_BINDERS", {})
    source = "def kernel(a):\n    t0 = a * (0.5)\n    return (t0,)\n"
    monkeypatch.setenv("KITE_ROS_SCALAR", "auto")
    assert _c_of(source) is None
    monkeypatch.setattr(scalar_c, "_BINDERS", {})
    monkeypatch.setenv("KITE_ROS_SCALAR", "c")
    with pytest.raises(RuntimeError) as error:
        _c_of(source)
    assert str(error.value) == f"a C scalar kernel did not compile ({cc}): ['cc: no such target']"
    assert list(cache.iterdir()) == []


def test_a_kernel_not_of_the_traced_form_has_no_c(monkeypatch) -> None:
    # Only `name = expression` lines and a returned tuple: anything else keeps Python.
    # (Two targets: the C of the first is Python's; a read of the second has no C.)
    monkeypatch.setenv("KITE_ROS_SCALAR", "c")

    assert _c_of("def kernel(a):\n    t0 = t1 = a * (0.5)\n    return (t0, t1,)\n") is None
    assert _c_of("def kernel(a):\n    t0 = a * (0.5)\n    return t0\n") is None
    assert _c_of("def kernel(a):\n    t0 = a * (0.5)\n    t0 += a\n    return (t0,)\n") is None
    assert _c_of("def kernel(a):\n    t0, t1 = a, a\n    return (t0, t1,)\n") is None
    kernel = _c_of("def kernel(a):\n    t0 = a * (0.5)\n    return (t0,)\n")
    assert kernel is not None and kernel(3.0) == (1.5,)


def test_inf_is_a_float_of_the_c(monkeypatch) -> None:
    monkeypatch.setenv("KITE_ROS_SCALAR", "c")
    source = ("def kernel(a, b):\n    t0 = a if b else inf\n    t1 = -inf\n"
              "    t2 = t1 if b else a\n    return (t0, t2,)\n")
    kernel = _c_of(source)
    assert kernel is not None
    assert kernel(2.0, 1.0) == (2.0, -math.inf) and kernel(2.0, 0.0) == (math.inf, 2.0)


def test_a_bool_constant_is_a_bool_of_the_c(monkeypatch) -> None:
    monkeypatch.setenv("KITE_ROS_SCALAR", "c")
    source = ("def kernel(a, b):\n    t0 = a > b\n    t1 = t0 if b else True\n"
              "    return (t1, False,)\n")
    kernel = _c_of(source)
    assert kernel is not None
    for a, b in ((1.0, 2.0), (3.0, 2.0), (1.0, 0.0)):
        got = kernel(a, b)
        assert got == scalar_math._python(source, "test")(a, b)
        assert all(type(value) is bool for value in got)


def test_each_functions_value_is_a_float_of_the_c(monkeypatch) -> None:
    # Negated, in a conditional, under abs: each call's result is a float, as Python's.
    monkeypatch.setenv("KITE_ROS_SCALAR", "c")
    source = ("def kernel(a, b):\n    t0 = sin(a)\n    t1 = -t0\n    t2 = cos(a)\n"
              "    t3 = abs(t2)\n    t4 = sqrt(b)\n    t5 = t4 if a else t1\n"
              "    t6 = arctan2(a, b)\n    t7 = -t6\n    t8 = abs(t7)\n    t9 = -t8\n"
              "    return (t1, t3, t5, t9,)\n")
    python = scalar_math._python(source, "test")
    kernel = scalar_c.c_kernel(source, python)
    assert kernel is not None
    for a, b in ((0.5, 2.0), (0.0, 3.0), (-1.25, 0.5)):
        assert kernel(a, b) == python(a, b)


def test_calls_of_other_functions_keep_python(monkeypatch) -> None:
    # copysign and isfinite (traced_namespace's) take two arguments and one, as arctan2 and
    # abs do: they are not those.
    monkeypatch.setenv("KITE_ROS_SCALAR", "c")
    for call in ("copysign(a, b)", "isfinite(a)"):
        source = f"def kernel(a, b):\n    t0 = {call}\n    return (t0,)\n"
        assert _c_of(source) is None, call
