"""The compiled kernel (kite_ros.compiled) against the numpy path, its reference.

The kernel's functions are traced from the model's own (rk4_step, flight_events, airflow,
line_tension, the batch servo); these tests check that the compiled code computes what numpy
computes, to 1e-12, over random states, bridles, winds and kites, and in closed-loop ensemble
runs; and that the choice of kernel and its fallback to numpy behave as documented.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import yaml

from kite_ros.actuator import MotorParams, ReelParams
from kite_ros.aero import LinearAero, TabulatedAero
from kite_ros.compiled import (
    CompileError,
    Tape,
    kernel_choice,
    kernel_module,
    numba_available,
    param_table,
    trace,
)
from kite_ros.control.batch import batch_kite, servo_samples
from kite_ros.ensemble import load_spec, run_task
from kite_ros.model import Bridle, KiteParams, airflow, flight_events, line_tension, rk4_step

pytestmark = pytest.mark.skipif(not numba_available(), reason="numba is not installed")

SMOKE = Path(__file__).resolve().parents[1] / "config" / "ensemble_smoke.yaml"
N = 400


def _close(a, b) -> None:
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    assert np.array_equal(np.isnan(a), np.isnan(b))
    ok = ~np.isnan(a)
    assert np.all(np.abs(a[ok] - b[ok]) <= 1e-12 * np.maximum(1.0, np.abs(b[ok])))


def _kites(rng, aero) -> tuple[object, np.ndarray]:
    """N random kites around Table 1 (every parameter and aero constant perturbed)."""
    base = KiteParams(aero=aero)
    kites = [base.with_(m=base.m * rng.uniform(0.8, 1.2), r_g=base.r_g * rng.uniform(0.8, 1.2),
                        l=rng.uniform(20.0, 150.0), x_com=rng.uniform(0.3, 0.5),
                        aero=replace(aero, cn_alpha=aero.cn_alpha * rng.uniform(0.8, 1.2),
                                     xcop_0=aero.xcop_0 * rng.uniform(0.8, 1.2)))
             for _ in range(N)]
    plant = batch_kite(kites)
    return plant, param_table(plant, N)


def _states(rng) -> tuple[np.ndarray, ...]:
    # Past the stall angle too (|α| > α_s on some), and some kites overrunning the wind.
    return (rng.uniform(0.1, 1.5, N), rng.normal(0, 0.5, N), rng.uniform(-0.5, 1.2, N),
            rng.normal(0, 3.0, N))


def _bridle(rng) -> Bridle:
    return Bridle(rng.uniform(0.3, 1.4, N), rng.uniform(0.7, 1.3, N), rng.normal(0, 1, N),
                  rng.normal(0, 10, N), rng.normal(0, 0.3, N), rng.normal(0, 3, N))


def _each(function, table, *columns):
    """``function`` (a compiled scalar function) on each kite's column; outputs (k, N)."""
    out = [function(*table[:, j], *(float(c[j]) if np.ndim(c) else float(c) for c in columns))
           for j in range(N)]
    return np.array(out).T


@pytest.mark.parametrize("aero", [KiteParams().aero, LinearAero()], ids=["flat_plate", "linear"])
def test_compiled_model_functions_equal_numpy(aero):
    rng = np.random.default_rng(5)
    plant, table = _kites(rng, aero)
    module = kernel_module(plant.aero)
    x = _states(rng)
    bridles = (_bridle(rng), _bridle(rng), _bridle(rng))
    wind = rng.uniform(0.5, 15.0, N)
    dt = 0.01
    expected = rk4_step(plant, x, dt, bridles, (wind, wind, wind), np)
    _close(_each(module.kite_step, table, *x, dt, *bridles[0][:6], *bridles[1][:6],
                 *bridles[2][:6], wind), expected)
    events = flight_events(plant, x, bridles[0], wind, np)
    _close(_each(module.kite_events, table, *x, *bridles[0][:6], wind),
           [events["zenith"], events["ground"]])
    _, alpha = airflow(plant, x, bridles[0], wind, np)
    assert np.any(np.abs(alpha) > plant.alpha_stall) or isinstance(aero, LinearAero)
    _close(_each(module.kite_flags, table, *x, *bridles[0][:6], wind),
           [alpha, line_tension(plant, x, bridles[0], wind, np)])


def test_compiled_servo_equals_numpy():
    rng = np.random.default_rng(8)
    module = kernel_module(KiteParams().aero)
    for params in (MotorParams(), ReelParams()):
        lo, hi = params.range
        position = rng.uniform(lo, hi, N)
        rate = rng.normal(0, params.rate_limit, N)
        command = rng.uniform(lo - 0.2, hi + 0.2, N)  # beyond the stops too
        row = np.array([params.natural_frequency, params.damping, params.rate_limit,
                        params.accel_limit, lo, hi])[:, None] * np.ones(N)
        expected = [v for sample in servo_samples(params, position, rate, command, 0.01)
                    for v in sample]
        _close(_each(module.servo_step, row, position, rate, command, 0.01), expected)


@pytest.mark.parametrize("law", ["pid", "lqr"])
@pytest.mark.parametrize("r_range", [None, [0.7, 1.3]], ids=["fixed_r", "reel"])
def test_compiled_closed_loop_rows_equal_numpy(law, r_range, monkeypatch):
    """Whole ensemble flights (turbulence, gusts, kite errors, noise, lag): the same rows."""
    spec = load_spec({**yaml.safe_load(SMOKE.read_text()), "r_range": r_range})
    indices = list(range(spec.runs))
    monkeypatch.setenv("KITE_ROS_KERNEL", "numpy")
    reference = run_task(spec, law, indices)
    monkeypatch.setenv("KITE_ROS_KERNEL", "numba")
    compiled = run_task(spec, law, indices)
    assert len(compiled) == len(reference) == spec.runs
    for a, b in zip(compiled, reference):
        assert a.keys() == b.keys()
        for key, value in b.items():
            if isinstance(value, float):
                _close(a[key], value)
            else:
                assert a[key] == value, key
    assert any(row["time_at_limits"] > 0 for row in reference)  # the limits were reached


def test_kernel_choice_and_fallback(monkeypatch):
    monkeypatch.delenv("KITE_ROS_KERNEL", raising=False)
    assert kernel_choice() == "numba"
    assert kernel_choice("numpy") == "numpy"
    monkeypatch.setenv("KITE_ROS_KERNEL", "numpy")
    assert kernel_choice() == "numpy"
    monkeypatch.setenv("KITE_ROS_KERNEL", "fortran")
    with pytest.raises(ValueError, match="KITE_ROS_KERNEL must be one of"):
        kernel_choice()
    monkeypatch.setattr("kite_ros.compiled.numba_available", lambda: False)
    monkeypatch.setenv("KITE_ROS_KERNEL", "auto")
    assert kernel_choice() == "numpy"  # numba missing: the numpy path, silently
    with pytest.raises(CompileError, match="numba is not installed"):
        kernel_choice("numba")


def test_a_model_without_closed_form_flies_on_numpy(monkeypatch):
    from kite_ros.control.batch import _physics

    table = TabulatedAero(np.radians([-90.0, 0.0, 90.0]), [-1.0, 0.0, 1.0], [0.5, 0.25, 0.5])
    plant = batch_kite([KiteParams(aero=table)])
    assert _physics(plant, "auto").func.__name__ == "_physics_numpy"  # type: ignore[attr-defined]
    with pytest.raises(CompileError, match="TabulatedAero aerodynamic model has no compiled"):
        _physics(plant, "numba")


def test_tracing_refuses_a_python_branch_on_a_value():
    def branchy(x):
        return (x if x > 0 else -x,)

    with pytest.raises(CompileError, match="branched in Python"):
        trace("f", branchy, ["x"], lambda s, xp: branchy(s("x")))
    tape = Tape()
    a = tape.emit("np.cos(x)")
    assert tape.emit("np.cos(x)") is a and len(tape.lines) == 1  # each expression once
