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

from kite_ros.actuator import MotorParams, ReelParams
from kite_ros.aero import LinearAero, TabulatedAero
from kite_ros.compiled import (
    METRIC_ROWS,
    STATE_ROWS,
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
from kite_ros.control.batch import batch_kite, period_flags, physics_step, sample_metrics
from kite_ros.control.law import ActuatorLimits, Measurement
from kite_ros.control.schedule import Scheduled
from kite_ros.ensemble import load_spec, run_task
from kite_ros.model import (
    Bridle,
    KiteParams,
    pitch_balance,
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


def _rows(rng) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """N flights' rows (STATE_ROWS, METRIC_ROWS): random states, bridles, servos and metrics.

    Some flights are frozen already, some saturated; some stall, go slack or overrun the wind.
    """
    x = _states(rng)
    b = _bridle(rng)
    state = dict(zip(STATE_ROWS[:4], x)) | {
        "delta": b.delta, "r": b.r, "delta_rate": b.delta_rate, "delta_accel": b.delta_accel,
        "r_rate": b.r_rate, "r_accel": b.r_accel, "wind": rng.uniform(0.5, 15.0, N),
        "motor_position": rng.uniform(0.3, 1.4, N), "motor_rate": rng.normal(0, 2.0, N),
        "motor_command": rng.uniform(0.1, 1.6, N), "reel_position": rng.uniform(0.7, 1.3, N),
        "reel_rate": rng.normal(0, 0.3, N), "reel_command": rng.uniform(0.5, 1.5, N)}
    metrics = {name: rng.uniform(0.0, 5.0, N) for name in METRIC_ROWS}
    for flag in ("stalled", "slack", "alive", "saturated"):
        metrics[flag] = (rng.uniform(size=N) < 0.7).astype(float)
    metrics["frozen"] = np.where(metrics["alive"] > 0.0, 0.0, 2.0)
    return state, metrics


@pytest.mark.parametrize("aero", [KiteParams().aero, LinearAero()], ids=["flat_plate", "linear"])
def test_compiled_flight_steps_equal_numpy(aero):
    """Each traced step numba runs (flight_steps) against the numpy path's function, kite by kite.

    The steps: the period's flags, the metrics' sample (settling or not), the physics step with
    r fixed or reeled (the servos, RK4, the freeze checks).
    """
    rng = np.random.default_rng(5)
    plant, table = _kites(rng, aero)
    module = kernel_module(plant.aero)
    servo_rows = [float(v) for p in (MotorParams(), ReelParams())
                  for v in (p.natural_frequency, p.damping, p.rate_limit, p.accel_limit,
                            *p.range)]
    setpoint, dt = 94.0, 0.01
    wind = rng.uniform(0.5, 15.0, N)
    numpy_steps = {
        "flags": lambda s, m: period_flags(plant, s, m, np),
        "sample_settled": lambda s, m: sample_metrics(plant, s, m, setpoint, True, np),
        "sample": lambda s, m: sample_metrics(plant, s, m, setpoint, False, np),
        "step_fixed": lambda s, m: physics_step(plant, s, m, wind, dt, MotorParams(), None, np),
        "step_reel": lambda s, m: physics_step(plant, s, m, wind, dt, MotorParams(),
                                               ReelParams(), np)}
    extra = {"flags": (), "sample_settled": (setpoint,), "sample": (setpoint,),
             "step_fixed": ("w", dt, *servo_rows), "step_reel": ("w", dt, *servo_rows)}
    for name, numpy_step in numpy_steps.items():
        state, metrics = _rows(rng)
        rows = np.array([*(state[n] for n in STATE_ROWS), *(metrics[n] for n in METRIC_ROWS)])
        function = getattr(module, name)
        compiled = np.array([
            function(*table[:, j], *rows[:, j],
                     *(wind[j] if value == "w" else value for value in extra[name]))
            for j in range(N)]).T
        numpy_step(state, metrics)
        expected = np.array([*(state[n] for n in STATE_ROWS),
                             *(metrics[n] for n in METRIC_ROWS)])
        _close(compiled, expected)
        assert not np.array_equal(expected, rows), name  # the step changed some rows
    frozen = np.array(metrics["frozen"])
    assert {0.0, 2.0} <= set(np.unique(frozen))  # alive flights and frozen ones were stepped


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
