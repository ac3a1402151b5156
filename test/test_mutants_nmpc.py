"""kite_ros.control.nmpc against the survivors of its mutation run (README, "Mutation testing").

Pure and fast: the helpers against their formulas, the compiled model's cache, the law's small
pieces on a law built without a compiler.
"""

from __future__ import annotations

import logging
import math

import casadi
import numpy as np
import pytest
from scipy.linalg import solve_discrete_are

from kite_ros.control.nmpc import _cache_dir, _compiled, _convexified, _dare, _inside, _nearest_root


def test_inside_clamps_to_the_bounds_narrowed_by_a_tenth_at_each_end():
    assert [_inside(v, (2.0, 4.0)) for v in (1.0, 2.0, 2.5, 3.9, 9.0)] == pytest.approx(
        [2.2, 2.2, 2.5, 3.8, 3.8], abs=1e-15)
    assert _inside(-5.0, (-10.0, 0.0)) == -5.0


def test_dare_is_scipys_and_refuses_a_system_it_cannot_stabilise():
    rng = np.random.default_rng(3)
    a = rng.normal(size=(4, 4))
    b = rng.normal(size=(4, 2))
    q = np.diag([1.0, 2.0, 0.5, 3.0])
    r = np.diag([0.7, 1.3])
    expected = solve_discrete_are(a, b, q, r)
    np.testing.assert_allclose(_dare(a, b, q, r), expected, rtol=1e-9, atol=1e-9)
    # An unstable mode no input reaches: the recursion grows past any float. It once passed
    # the convergence test there (inf <= 1e-13 · inf) and returned P = inf.
    for a, b in (([[2.0]], [[0.0]]), ([[2.0, 0.0], [0.0, 0.5]], [[0.0], [1.0]])):
        with pytest.raises(ValueError) as caught:
            _dare(np.array(a), np.array(b), np.eye(len(a)), np.array([[1.0]]))
        assert str(caught.value) == ("NMPC: the Riccati equation of the terminal cost did "
                                     "not converge (operating point not stabilisable)")


def test_convexified_clips_the_eigenvalues_to_1e_8_of_the_largest_or_of_one():
    rotation = np.array([[math.cos(0.3), -math.sin(0.3)], [math.sin(0.3), math.cos(0.3)]])
    for eigenvalues, clipped in (([4.0, -1.0], [4e-8, 4.0]), ([0.5, -2.0], [1e-8, 0.5]),
                                 ([3.0, 2.0], [2.0, 3.0])):
        hessian = rotation @ np.diag(eigenvalues) @ rotation.T
        got = _convexified(hessian)
        np.testing.assert_allclose(np.linalg.eigvalsh(got), clipped, rtol=1e-6, atol=0.0)
        np.testing.assert_allclose(got, got.T, rtol=0.0, atol=1e-15)


def test_nearest_root_takes_the_root_nearest_or_none():
    assert _nearest_root(np.cos, (0.0, 10.0), 5.0) == pytest.approx(1.5 * math.pi, abs=1e-10)
    assert _nearest_root(np.cos, (0.0, 10.0), 7.0) == pytest.approx(2.5 * math.pi, abs=1e-10)
    assert _nearest_root(np.cos, (0.0, 10.0), -3.0) == pytest.approx(0.5 * math.pi, abs=1e-10)
    assert _nearest_root(np.cos, (2.0, 4.0), 3.0) is None
    assert _nearest_root(lambda v: v - 9.99, (0.0, 10.0), 0.0) == pytest.approx(9.99, abs=1e-10)


def test_the_cache_is_under_xdg_cache_home_else_the_home_cache(monkeypatch, tmp_path):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    assert _cache_dir() == tmp_path / "kite_ros" / "nmpc"
    monkeypatch.setenv("XDG_CACHE_HOME", "")
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    assert _cache_dir() == tmp_path / "home" / ".cache" / "kite_ros" / "nmpc"


def _square() -> casadi.Function:
    x = casadi.SX.sym("x")
    return casadi.Function("square", [x], [x * x + 1.0])


def test_compiled_builds_once_into_the_cache_and_loads_it(monkeypatch, tmp_path):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    monkeypatch.delenv("CC", raising=False)
    (loaded,) = _compiled([_square()], "mut_square")
    assert loaded.name() == "square" and float(loaded(3.0)) == 10.0
    directory = tmp_path / "kite_ros" / "nmpc"
    (library,) = directory.iterdir()  # the build directory is gone
    assert library.name.startswith("mut_square_") and library.suffix == ".so"
    assert len(library.stem) == len("mut_square_") + 16
    built = library.stat().st_mtime_ns
    (again,) = _compiled([_square()], "mut_square")
    assert float(again(-2.0)) == 5.0 and library.stat().st_mtime_ns == built


def test_compiled_falls_back_to_the_function_without_a_compiler_or_when_it_fails(
        monkeypatch, tmp_path, caplog):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    square = _square()
    monkeypatch.setenv("CC", "/nonexistent/cc")
    with caplog.at_level(logging.WARNING, logger="kite_ros.control.nmpc"):
        assert _compiled([square], "mut_square") == [square]
    assert caplog.messages == ["NMPC: no C compiler (gcc or $CC) found; the prediction model "
                               "is interpreted, not compiled (slower)"]
    caplog.clear()
    monkeypatch.setenv("CC", "false")  # a "compiler" that fails
    with caplog.at_level(logging.WARNING, logger="kite_ros.control.nmpc"):
        assert _compiled([square], "mut_square") == [square]
    (message,) = caplog.messages
    assert message.startswith("NMPC: compiling the prediction model failed (Command ")
    assert message.endswith("; it is interpreted instead (slower)")
    assert list((tmp_path / "kite_ros" / "nmpc").iterdir()) == []
