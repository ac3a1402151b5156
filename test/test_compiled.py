"""The compiled kernel (kite_ros.compiled) against the numpy path, its reference.

The kernel's functions are traced from the model's own (rk4_step, flight_events, airflow,
line_tension, the batch servo); these tests check that the compiled code computes what numpy
computes, to 1e-12, over random states, bridles, winds and kites, that the envelope guard's
compiled root-finding gives brentq's commands to its tolerance, and that closed-loop ensemble
runs give the numpy path's rows to 1e-9 (:data:`ROWS_TOL`); and that the choice of kernel
and its fallback to numpy behave as documented.
"""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import yaml

from kite_ros.actuator import MotorParams, ReelParams, servo_samples
from kite_ros.aero import LinearAero, TabulatedAero
from kite_ros.compiled import (
    CompileError,
    Tape,
    guard_crossings,
    kernel_choice,
    kernel_module,
    numba_available,
    param_table,
    trace,
)
from kite_ros.control import Lqr
from kite_ros.control.batch import batch_kite
from kite_ros.control.law import ActuatorLimits, Measurement
from kite_ros.control.schedule import Scheduled
from kite_ros.ensemble import load_spec, run_task
from kite_ros.model import (
    Bridle,
    KiteParams,
    airflow,
    flight_events,
    line_tension,
    pitch_balance,
    rk4_step,
    useful_equilibrium,
)

pytestmark = pytest.mark.skipif(not numba_available(), reason="numba is not installed")

SMOKE = Path(__file__).resolve().parents[1] / "config" / "ensemble_smoke.yaml"
N = 400


#: How far closed-loop rows of the compiled path may lie from the numpy path's: the envelope
#: guard's crossings are brentq's on numpy, to its xtol of 1e-9, and to rounding compiled.
ROWS_TOL = 1e-9


def _close(a, b, tol: float = 1e-12) -> None:
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    assert np.array_equal(np.isnan(a), np.isnan(b))
    ok = ~np.isnan(a)
    assert np.all(np.abs(a[ok] - b[ok]) <= tol * np.maximum(1.0, np.abs(b[ok])))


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
                _close(a[key], value, ROWS_TOL)
            else:
                assert a[key] == value, key
    assert any(row["time_at_limits"] > 0 for row in reference)  # the limits were reached


@pytest.mark.parametrize("r_range", [None, (0.7, 1.3)], ids=["fixed_r", "reel"])
def test_compiled_guard_crossings_equal_brentq(r_range):
    """GainSchedule.protect with the compiled crossings: brentq's command, to its xtol."""
    params = KiteParams()
    limits = ActuatorLimits((math.radians(20), math.radians(80)), r_range, MotorParams(),
                            ReelParams())
    law = Lqr(params, limits, 94.27, 0.05)
    trim = useful_equilibrium(params, math.radians(45), 7.0)
    law.reset(Measurement(0.0, 7.0, trim.gamma, 0.0, trim.theta, 0.0, trim.delta, params.r,
                          params.l * math.sin(trim.gamma)))
    rng = np.random.default_rng(9)
    n = 2000
    winds = rng.uniform(6.0, 9.0, n)
    at = Scheduled.of(*law.schedule.table.at(winds))
    # Commands around the top's bridle: most cross it, some do not, some far past it.
    delta = at.point[0] + rng.uniform(-0.1, 0.6, n)
    r = at.point[1] + (rng.uniform(-0.3, 0.3, n) if r_range else 0.0)
    expected = law.schedule.protect(winds, at, delta, r)
    compiled = law.schedule.protect(winds, at, delta, r, guard_crossings(params))
    capped = expected[2]
    assert np.array_equal(compiled[2], capped) and 200 < capped.sum() < n - 200
    span = np.abs(delta - at.point[0]) + np.abs(r - at.point[1])
    for got, want in zip(compiled[:2], expected[:2]):
        assert np.all(np.abs(got - want) <= 1e-9 * span + 1e-15)
        assert np.array_equal(got[~capped], want[~capped])
    # The compiled crossing is the root to rounding: the residual at the top vanishes there.
    residual = pitch_balance(params, at.top, compiled[0], winds, compiled[1])
    assert np.all(np.abs(residual[capped]) < 1e-13)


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
    from kite_ros.control.batch import _kernel, _physics

    table = TabulatedAero(np.radians([-90.0, 0.0, 90.0]), [-1.0, 0.0, 1.0], [0.5, 0.25, 0.5])
    plant = batch_kite([KiteParams(aero=table)])
    assert _kernel(plant, "auto") == "numpy"
    assert _physics(plant, "numpy").func.__name__ == "_physics_numpy"  # type: ignore[attr-defined]
    with pytest.raises(CompileError, match="TabulatedAero aerodynamic model has no compiled"):
        _kernel(plant, "numba")


def test_tracing_refuses_a_python_branch_on_a_value():
    def branchy(x):
        return (x if x > 0 else -x,)

    with pytest.raises(CompileError, match="branched in Python"):
        trace("f", branchy, ["x"], lambda s, xp: branchy(s("x")))
    tape = Tape()
    a = tape.emit("np.cos(x)")
    assert tape.emit("np.cos(x)") is a and len(tape.lines) == 1  # each expression once
