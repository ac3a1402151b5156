"""kite_ros.control.batch against the scalar code it stands for (against mutmut).

test_ensemble checks the batch servo, laws, table lookup and flights bit for bit against the
scalar ones; these check what those comparisons leave open: the sensors' delay in whole control
periods against :class:`~kite_ros.control.fly.DelayedSensors` itself, servos that are
advanced before anyone commands them (a ``Servo`` starts commanded to where it is), and the
pid with r as a control (test_ensemble's spec keeps r fixed), kite by kite against the
scalar ``Pid``, and the kernel a flight takes when ``KITE_ROS_KERNEL`` asks.
"""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import yaml
from stacked_lookup import assert_stacked_lookup_is_each_tables

from kite_ros.actuator import MotorParams, ReelParams, Servo, servo_samples
from kite_ros.aero import LinearAero, TabulatedAero
from kite_ros.compiled import METRIC_ROWS, STATE_ROWS, CompileError, numba_available
from kite_ros.control import ActuatorLimits, Lqr, Measurement, Pid
from kite_ros.control.batch import (
    FROZEN_CODES,
    BatchKite,
    BatchLqr,
    BatchMeasurement,
    BatchPid,
    BatchServo,
    _kernel,
    batch_kite,
    fly_batch,
    lag_periods,
    period_flags,
    physics_step,
    sample_metrics,
)
from kite_ros.control.fly import PHYSICS_DT, DelayedSensors, fly_on, true_measurement
from kite_ros.control.pid import PidGains
from kite_ros.control.schedule import WIND_GRID, envelope_top
from kite_ros.ensemble import load_spec, run_task
from kite_ros.model import (
    Bridle,
    KiteParams,
    airflow,
    flight_events,
    line_tension,
    rk4_step,
    state_derivative,
    useful_equilibrium,
)
from kite_ros.simd import c_compiler
from kite_ros.simulation import KiteSimulation


@pytest.mark.parametrize("delay", [0.0, 5e-10, 0.01, 0.05, 0.05 + 5e-10, 0.07, 0.1, 0.25])
def test_lag_periods_is_the_delay_delayed_sensors_give_at_the_control_instants(delay):
    """DelayedSensors read at every period of 0.05 s: the reading handed over at each instant
    is that of the instant `lag_periods` periods before (the first one until then)."""
    period = 0.05
    steps = round(period / PHYSICS_DT)
    sim = KiteSimulation(KiteParams(), MotorParams(), PHYSICS_DT, math.radians(55), 6.0)
    sensors = DelayedSensors(delay)
    read_at = []
    for _ in range(12):
        read_at.append((sim.t, sensors(sim, 6.0 + sim.t).wind - 6.0))  # the wind stamps it
        sim.advance(steps, 6.0)
    lag = lag_periods(delay, period)
    for k, (now, seen) in enumerate(read_at):
        assert seen == pytest.approx(read_at[max(0, k - lag)][0], abs=1e-12), (k, now)


def test_batch_servos_never_commanded_hold_where_they_start_as_a_servo_does():
    for params, starts in ((MotorParams(), [0.5, 1.0]), (ReelParams(), [0.9, 1.2])):
        batch = BatchServo(params, np.array(starts))
        servos = [Servo(params, start) for start in starts]
        for _ in range(3):
            samples = batch.advance(PHYSICS_DT)
            for j, servo in enumerate(servos):
                assert [tuple(float(v[j]) for v in s) for s in samples] == \
                    [tuple(s) for s in servo.advance(PHYSICS_DT)]
        assert batch.position.tolist() == starts and batch.rate.tolist() == [0.0, 0.0]


def _batched(readings):
    """Scalar measurements, one per kite, as one BatchMeasurement."""
    return BatchMeasurement(*(np.array([getattr(m, f) for m in readings])
                              for f in BatchMeasurement._fields))


def _at_trim(params, n):
    """The trim of δ = 55° at 7 m/s, the Q it holds (m) and ``n`` copies of its measurement."""
    trim = useful_equilibrium(params, math.radians(55.0), 7.0)
    held = params.l * math.sin(trim.gamma)
    return trim, held, [Measurement(0.0, 7.0, trim.gamma, 0.0, trim.theta, 0.0, trim.delta,
                                    params.r, held)] * n


def _reset_kites(make_law, batch_class, name, first):
    """A scalar law (``make_law()``) per measurement of ``first``, each reset on its own, and
    the batch law of them all (``batch_class(name, make_law(), n)``) reset on ``first``."""
    laws = [make_law() for _ in first]
    for law, measurement in zip(laws, first):
        law.reset(measurement)
    batch = batch_class(name, make_law(), len(first))
    batch.reset(_batched(first))
    return laws, batch


# Not the lqr: the first build of its table with r costs 2.5 s (its Riccati designs).
def test_the_batch_pid_with_r_as_a_control_is_the_scalar_pid():
    """Readings around the trim, r anywhere in its range and beyond it, the winds on and off
    the table: each kite's δ, r and flags are its scalar law's."""
    params = KiteParams()  # test_mutants_pid_lqr's kite, limits and setpoint: its tables
    limits = ActuatorLimits((math.radians(20.0), math.radians(80.0)), (0.7, 1.3))
    rng = np.random.default_rng(5)
    n = 4
    trim, held, first = _at_trim(params, n)
    laws, batch = _reset_kites(lambda: Pid(params, limits, held, 0.05), BatchPid, "pid", first)

    def winds():
        # one kite in two off the table: its trim is flagged, so r's flag is r on a stop
        return np.where(np.arange(n) % 2 == 0, rng.uniform(1.0, 18.0, n),
                        rng.uniform(6.9, 7.2, n))

    r_saturated = 0
    for _ in range(15):
        gamma = trim.gamma + rng.normal(0, 0.01, n)
        readings = [Measurement(0.0, float(w), float(g), float(gr), float(th), float(tr),
                                float(d), float(r), params.l * math.sin(g), float(dr), float(rr))
                    for w, g, gr, th, tr, d, r, dr, rr in zip(
                        winds(), gamma, rng.normal(0, 0.01, n),
                        trim.theta + rng.normal(0, 0.005, n), rng.normal(0, 0.01, n),
                        trim.delta + rng.normal(0, 0.01, n), rng.uniform(0.6, 1.4, n),
                        rng.normal(0, 0.02, n), rng.normal(0, 0.02, n))]
        delta, r, d_sat, r_sat, valid = batch.update(_batched(readings))
        assert valid.all()
        for j, (law, m) in enumerate(zip(laws, readings)):
            command = law.update(m)
            assert delta[j] == pytest.approx(command.delta, abs=1e-12, rel=0)
            assert r[j] == pytest.approx(command.r, abs=1e-12, rel=0)
            assert (d_sat[j], r_sat[j]) == (command.delta_saturated, command.r_saturated)
            r_saturated += command.r_saturated
    assert 0 < r_saturated < 15 * n  # r at its stops and within them


def test_a_model_without_a_compiled_kernel_asked_for_numba_by_the_environment_is_refused(
        monkeypatch):
    table = TabulatedAero(np.radians([-90.0, 0.0, 90.0]), [-1.0, 0.0, 1.0], [0.5, 0.25, 0.5])
    tabulated = batch_kite([KiteParams(aero=table)])
    monkeypatch.delenv("KITE_ROS_KERNEL", raising=False)
    assert _kernel(tabulated, None) == "numpy"
    monkeypatch.setenv("KITE_ROS_KERNEL", "numba")
    if not numba_available():
        pytest.skip("numba is not installed")
    with pytest.raises(CompileError, match=r"^the TabulatedAero aerodynamic model has no "
                                           r"compiled kernel: use the numpy one "
                                           r"\(KITE_ROS_KERNEL=numpy\)$"):
        _kernel(tabulated, None)
    assert _kernel(tabulated, "numpy") == "numpy"
    assert _kernel(batch_kite([KiteParams()]), None) == "numba"
    assert _kernel(batch_kite([KiteParams()]), "numpy") == "numpy"  # the argument first


def test_batch_kite_shares_what_the_kites_share_and_stacks_the_rest_as_floats():
    table = TabulatedAero(np.radians([-90.0, 0.0, 90.0]), [-1.0, 0.0, 1.0], [0.5, 0.25, 0.5])
    same = batch_kite([KiteParams(aero=table), KiteParams(aero=table)])
    assert same.m == KiteParams().m and isinstance(same.m, float)
    assert same.aero.cn is table.cn  # a model's table, shared as it is
    apart = batch_kite([KiteParams(m=1, l=100), KiteParams(m=2, l=100.0)])
    assert apart.m.dtype == float and apart.m.tolist() == [1.0, 2.0]
    assert apart.l == 100  # equal numbers shared, of whatever type


# fly_batch's steps (period_flags, sample_metrics, physics_step) on the numpy path, kite by kite
# against what their docstrings say, each written out here on one kite's floats.
STEP_N = 12


def _step_rows(rng, n: int = STEP_N):
    """n flights' rows: random states, servos and metrics; flights alive and frozen."""
    state = {"gamma": rng.uniform(0.2, 1.4, n), "gamma_rate": rng.normal(0, 0.5, n),
             "theta": rng.uniform(-0.5, 1.2, n), "theta_rate": rng.normal(0, 3.0, n),
             "delta": rng.uniform(0.3, 1.4, n), "r": rng.uniform(0.7, 1.3, n),
             "delta_rate": rng.normal(0, 1, n), "delta_accel": rng.normal(0, 10, n),
             "r_rate": rng.normal(0, 0.3, n), "r_accel": rng.normal(0, 3, n),
             "wind": rng.uniform(0.5, 15.0, n), "motor_position": rng.uniform(0.3, 1.4, n),
             "motor_rate": rng.normal(0, 2.0, n), "motor_command": rng.uniform(0.1, 1.6, n),
             "reel_position": rng.uniform(0.7, 1.3, n), "reel_rate": rng.normal(0, 0.3, n),
             "reel_command": rng.uniform(0.5, 1.5, n)}
    metrics = {name: rng.uniform(0.5, 5.0, n) for name in METRIC_ROWS}
    for flag in ("stalled", "slack", "alive", "saturated"):
        metrics[flag] = (np.arange(n) % 3 != (0 if flag == "alive" else 1)).astype(float)
    metrics["frozen"] = np.where(metrics["alive"] > 0.0, 0.0, 2.0)
    return state, metrics


def _step_kites(rng, n: int = STEP_N):
    base = KiteParams()
    return [base.with_(m=base.m * rng.uniform(0.8, 1.2), l=rng.uniform(20.0, 150.0),
                       x_com=rng.uniform(0.3, 0.5)) for _ in range(n)]


def _copy(rows):
    return {name: np.array(value, dtype=float) for name, value in rows.items()}


@pytest.mark.parametrize("settling", [True, False])
def test_a_sample_adds_the_altitude_error_of_each_flight_alive(settling):
    rng = np.random.default_rng(21)
    kites = _step_kites(rng)
    state, metrics = _step_rows(rng)
    before = _copy(metrics)
    setpoint = 40.0
    sample_metrics(batch_kite(kites), state, metrics, setpoint, settling, np)
    for j, kite in enumerate(kites):
        error = kite.l * math.sin(state["gamma"][j]) - setpoint
        got = {name: float(metrics[name][j]) for name in METRIC_ROWS}
        was = {name: float(before[name][j]) for name in METRIC_ROWS}
        want = dict(was)
        if was["alive"] > 0.0:
            want["samples"] += 1.0
            want["final"] = error
            if settling:
                want["peak"] = max(was["peak"], abs(error))
                want["square"] += error * error
                want["settled"] += 1.0
            want["at_limits"] += 1.0 if was["saturated"] > 0.0 else 0.0
        assert got == pytest.approx(want, rel=1e-14, abs=0), j
    alive = before["alive"] > 0.0
    assert alive.any() and not alive.all() and (before["saturated"][alive] > 0).any()
    assert (before["saturated"][alive] == 0).any()
    # Both sides of the running peak: some errors above it, some below.
    error = batch_kite(kites).l * np.sin(state["gamma"]) - setpoint
    assert (np.abs(error) > before["peak"])[alive].any()
    assert (np.abs(error) < before["peak"])[alive].any()


def test_the_period_flags_are_stall_and_slack_of_the_flights_alive():
    rng = np.random.default_rng(22)
    kites = _step_kites(rng, 30)
    state, metrics = _step_rows(rng, 30)
    state["theta_rate"] = rng.normal(0, 30.0, 30)  # large rates: some slack lines
    for flag in ("stalled", "slack"):
        metrics[flag][::2] = 0.0  # flags down on frozen flights too: they stay down
    before = _copy(metrics)
    period_flags(batch_kite(kites), state, metrics, np)
    seen = {"stall": 0, "slack": 0, "frozen stall": 0, "frozen slack": 0}
    for j, kite in enumerate(kites):
        x = tuple(float(state[name][j]) for name in ("gamma", "gamma_rate", "theta",
                                                      "theta_rate"))
        bridle = Bridle(*(float(state[name][j]) for name in (
            "delta", "r", "delta_rate", "delta_accel", "r_rate", "r_accel")))
        wind = float(state["wind"][j])
        _, alpha = airflow(kite, x, bridle, wind)
        tension = line_tension(kite, x, bridle, wind)
        alive = before["alive"][j] > 0.0
        stalls, slack = abs(alpha) > kite.aero.alpha_stall, tension < 0.0
        seen["stall"] += alive and stalls and before["stalled"][j] == 0.0
        seen["slack"] += alive and slack and before["slack"][j] == 0.0
        seen["frozen stall"] += not alive and stalls and before["stalled"][j] == 0.0
        seen["frozen slack"] += not alive and slack and before["slack"][j] == 0.0
        assert metrics["stalled"][j] == (1.0 if alive and stalls else before["stalled"][j]), j
        assert metrics["slack"][j] == (1.0 if alive and slack else before["slack"][j]), j
        for name in METRIC_ROWS:
            if name not in ("stalled", "slack"):
                assert metrics[name][j] == before[name][j]
    assert all(seen.values()), seen  # flags raised here, not only kept; frozen ones not raised
    # and flights alive that neither stall nor go slack, their flags down
    assert any(before["alive"][j] > 0 and metrics["stalled"][j] == 0.0 for j in range(30))
    assert any(before["alive"][j] > 0 and metrics["slack"][j] == 0.0 for j in range(30))


@pytest.mark.parametrize("reeled", [False, True], ids=["fixed_r", "reel"])
def test_a_physics_step_is_the_servos_then_rk4_then_the_freeze_checks_kite_by_kite(reeled):
    """Each flight: the motors' servo steps, one RK4 step on the bridle they give, then the
    flight frozen (its code, its last state kept) where the step is not finite or crosses the
    zenith or the ground; the servos step on in frozen flights."""
    rng = np.random.default_rng(23 + reeled)
    kites = _step_kites(rng)
    state, metrics = _step_rows(rng)
    # Flights alive that freeze in this step: not finite, past the zenith, into the ground.
    state["gamma_rate"][1] = math.nan
    state["gamma"][2], state["gamma_rate"][2] = math.pi / 2 - 1e-4, 2.0
    for name, value in (("gamma", 1e-3), ("gamma_rate", -1.0), ("theta", 0.5),
                        ("theta_rate", 0.0), ("motor_position", 0.3), ("motor_rate", 0.0)):
        state[name][4] = value  # δ − θ < 0: Q a metre up, the kite's centre below ground
    before = _copy(state)
    was = _copy(metrics)
    motor, reel = MotorParams(), ReelParams() if reeled else None
    wind, dt = rng.uniform(3.0, 12.0, STEP_N), 0.01
    physics_step(batch_kite(kites), state, metrics, wind, dt, motor, reel, np)
    codes = []
    for j, kite in enumerate(kites):
        b = {name: float(before[name][j]) for name in STATE_ROWS}
        d = servo_samples(motor, b["motor_position"], b["motor_rate"], b["motor_command"], dt)
        q = ((b["r"], 0.0, 0.0),) * 3 if reel is None else servo_samples(
            reel, b["reel_position"], b["reel_rate"], b["reel_command"], dt)
        bridles = tuple(Bridle(d[i][0], q[i][0], d[i][1], d[i][2], q[i][1], q[i][2])
                        for i in range(3))
        w = float(wind[j])
        x = (b["gamma"], b["gamma_rate"], b["theta"], b["theta_rate"])
        new = rk4_step(kite, x, dt, bridles, (w, w, w), np)
        events = flight_events(kite, new, bridles[2], w)
        code = (1 if not all(math.isfinite(v) for v in new) else 2 if events["zenith"] <= 0
                else 3 if events["ground"] <= 0 else 0)
        alive = was["alive"][j] > 0.0
        want = dict(b)
        want["motor_position"], want["motor_rate"] = d[2][0], d[2][1]
        if reel is not None:
            want["reel_position"], want["reel_rate"] = q[2][0], q[2][1]
        want_m = {name: float(was[name][j]) for name in METRIC_ROWS}
        if alive and code:
            want_m["frozen"], want_m["alive"] = float(code), 0.0
            codes.append(code)
        elif alive:
            want.update(zip(("gamma", "gamma_rate", "theta", "theta_rate"), new))
            want.update(zip(("delta", "r", "delta_rate", "delta_accel", "r_rate", "r_accel"),
                            bridles[2]))
            want["wind"] = w
            want_m["delta_travel"] += abs(bridles[2].delta - b["delta"])
            want_m["r_travel"] += abs(bridles[2].r - b["r"])
        want = {name: float(value) for name, value in want.items()}
        got = {name: float(state[name][j]) for name in STATE_ROWS}
        got_m = {name: float(metrics[name][j]) for name in METRIC_ROWS}
        assert got == pytest.approx(want, rel=1e-12, abs=1e-12, nan_ok=True), j
        assert got_m == pytest.approx(want_m, rel=1e-12, abs=1e-12), j
    assert sorted(codes) == [1, 2, 3]
    assert FROZEN_CODES[1:] == ("non-finite", "zenith", "ground")
    moved = (metrics["alive"] > 0) & (was["alive"] > 0)
    assert moved.sum() >= 4
    if reeled:
        assert (metrics["r_travel"] != was["r_travel"])[moved].all()


class _LastStageBlowsUp:
    """Linear aerodynamics but at the fourth evaluation (RK4's last stage): there a normal
    coefficient ``cn`` and the centre of pressure ``xcop`` (chords), whatever α is."""

    alpha_stall = math.inf

    def __init__(self, cn: float, xcop: float) -> None:
        self.linear, self.cn, self.xcop, self.calls = LinearAero(), cn, xcop, 0

    def coefficients(self, alpha, xp=np):
        self.calls += 1
        if self.calls == 4:
            return np.full_like(alpha, self.cn), np.full_like(alpha, self.xcop)
        return self.linear.coefficients(alpha, xp)


def test_a_step_whose_line_rate_alone_overflows_freezes_the_flight():
    # Γ̇ non-finite with Γ, θ and θ̇ finite: no physical kite found gives it (the batch.py rows
    # of docs/mutation-testing.md), so an aerodynamic model makes it at RK4's last stage, whose
    # Γ̈ feeds Γ̇ alone. With ψ = δ − θ − Γ at 90°, M⁻¹'s off-diagonal l·r·cos ψ is below
    # r² + r_g²: a b_Γ of 1.77e308 (the normal force's Q_Γ) overflows (r² + r_g²)·b_Γ, hence
    # Γ̈, but not l·r·cos ψ·b_Γ; the centre of pressure on the bridle point (Q_θ = 0) keeps θ̈
    # finite.
    base = KiteParams()
    delta, gamma, dt, wind = math.radians(60.0), 1.0, 0.01, 7.0
    x = (gamma, 0.0, delta - gamma - math.pi / 2, 0.0)
    bridle = Bridle(delta, base.r, 0.0, 0.0, 0.0, 0.0)
    linear = base.with_(aero=LinearAero())
    def stage(k, h):  # the state a stage evaluates: x + h·k
        return tuple(v + h * rate for v, rate in zip(x, k))

    k1 = state_derivative(linear, x, bridle, wind, np)
    k2 = state_derivative(linear, stage(k1, 0.5 * dt), bridle, wind, np)
    k3 = state_derivative(linear, stage(k2, 0.5 * dt), bridle, wind, np)
    x4 = stage(k3, dt)  # the last stage's state, where the model blows up
    airspeed_sq, _ = airflow(linear, x4, bridle, wind, np)
    cn = 1.77e308 * base.m / (0.5 * base.rho * base.A * airspeed_sq * base.l
                              * math.cos(x4[0] + x4[2]))
    aero = _LastStageBlowsUp(cn, (base.x_com - base.r * math.cos(delta)) / base.c)
    kites = BatchKite(m=base.m, c=base.c, A=base.A, r_g=base.r_g, r=base.r, l=base.l,
                      x_com=base.x_com, rho=base.rho, g=base.g, aero=aero)
    with np.errstate(over="ignore", invalid="ignore"):
        new = rk4_step(kites, tuple(np.array([v]) for v in x), dt, (bridle,) * 3, (wind,) * 3,
                       np)
    assert [bool(np.isfinite(v[0])) for v in new] == [True, False, True, True]
    assert aero.calls == 4
    rows = dict(zip(("gamma", "gamma_rate", "theta", "theta_rate"), x))
    rows.update(delta=delta, r=base.r, delta_rate=0.0, delta_accel=0.0, r_rate=0.0,
                r_accel=0.0, wind=wind, motor_position=delta, motor_rate=0.0,
                motor_command=delta)
    state = {name: np.array([float(value)]) for name, value in rows.items()}
    metrics = {name: np.zeros(1) for name in METRIC_ROWS}
    metrics["alive"][:] = 1.0
    aero.calls = 0
    with np.errstate(over="ignore", invalid="ignore"):
        physics_step(kites, state, metrics, np.array([wind]), dt, MotorParams(), None, np)
    assert aero.calls == 4
    assert FROZEN_CODES[int(metrics["frozen"][0])] == "non-finite"
    assert metrics["alive"][0] == 0.0
    assert [float(state[name][0]) for name in ("gamma", "gamma_rate", "theta",
                                               "theta_rate")] == list(x)  # the last valid


SMOKE = Path(__file__).resolve().parents[1] / "config" / "ensemble_smoke.yaml"


@pytest.mark.parametrize("r_range", [None, [0.7, 1.3]], ids=["fixed_r", "reel"])
def test_short_batched_pid_flights_are_the_scalar_flights_on_numpy(r_range, monkeypatch):
    """fly_batch (numpy's steps) against fly_on, run by run: three of the smoke ensemble's
    runs (gusts, turbulence, kite errors, noise, lag), 1.5 s, settled from 0.5 s."""
    monkeypatch.setenv("KITE_ROS_KERNEL", "numpy")
    spec = load_spec({**yaml.safe_load(SMOKE.read_text()), "duration": 1.5,
                      "r_range": r_range})
    indices = [0, 4, 5]
    batch = run_task(spec, "pid", indices)
    scalar = run_task(spec, "pid", indices, batch=False)
    for a, b in zip(batch, scalar, strict=True):
        assert a.keys() == b.keys()
        for key, value in b.items():
            if isinstance(value, float):
                assert a[key] == pytest.approx(value, abs=1e-9, rel=1e-9, nan_ok=True), key
            else:
                assert a[key] == value, key
    # the readings delayed by one period and by two
    assert {lag_periods(row["sensors.lag"], 0.05) for row in scalar} == {1, 2}


def test_the_batch_lqr_is_the_scalar_lqr_kite_by_kite_through_a_wind_it_cannot_read():
    """r fixed (a cheap table); readings around the trim, winds on and off the table, δ at its
    stops and within them; one kite reads a NaN wind once (the scalar law raises and keeps its
    state; the batch one says it did not answer and keeps its wind and integral)."""
    params = KiteParams()
    limits = ActuatorLimits((math.radians(40.0), math.radians(70.0)))
    rng = np.random.default_rng(8)
    n = 4
    trim, held, first = _at_trim(params, n)
    laws, batch = _reset_kites(lambda: Lqr(params, limits, held, 0.05), BatchLqr, "lqr", first)
    saturated = 0
    for step in range(12):
        winds = np.where(np.arange(n) == 3, rng.uniform(1.0, 18.0, n), rng.uniform(6.9, 7.3, n))
        if step == 5:
            winds[0] = math.nan
        gamma = trim.gamma + rng.normal(0, 0.02, n)
        readings = [Measurement(0.0, float(w), float(g), float(gr), float(th), float(tr),
                                float(d), params.r, params.l * math.sin(g) + float(e),
                                float(dr), 0.0)
                    for w, g, gr, th, tr, d, e, dr in zip(
                        winds, gamma, rng.normal(0, 0.02, n),
                        trim.theta + rng.normal(0, 0.02, n), rng.normal(0, 0.05, n),
                        trim.delta + rng.normal(0, 0.05, n), rng.normal(0, 1.0, n),
                        rng.normal(0, 0.1, n))]
        with np.errstate(invalid="ignore", divide="ignore"):  # as fly_batch calls it
            delta, r, d_sat, r_sat, valid = batch.update(_batched(readings))
        assert valid.tolist() == [step != 5, True, True, True]
        for j, (law, m) in enumerate(zip(laws, readings)):
            if not valid[j]:
                with pytest.raises(ValueError):
                    law.update(m)
                continue
            command = law.update(m)
            assert delta[j] == pytest.approx(command.delta, abs=1e-12, rel=0), (step, j)
            assert r[j] == command.r
            assert (d_sat[j], r_sat[j]) == (command.delta_saturated, command.r_saturated)
            saturated += command.delta_saturated
    assert 0 < saturated < 12 * n - 1


def _flight_metrics(flight, settle: float) -> dict[str, float]:
    """fly_batch's metrics of one scalar flight (as the ensemble's scalar rows take them)."""
    e = flight.error
    settled = e[math.ceil(settle / PHYSICS_DT - 1e-9):]
    frozen = [event.message for event in flight.events if event.kind == "frozen"]
    return {"peak_error": float(np.max(np.abs(settled))) if settled.size else math.nan,
            "rms_error": float(np.sqrt(np.mean(settled**2))) if settled.size else math.nan,
            "final_error": float(e[-1]),
            "time_at_limits": float(np.count_nonzero(flight.saturated) * PHYSICS_DT),
            "delta_travel": float(np.sum(np.abs(np.diff(flight.delta)))),
            "r_travel": float(np.sum(np.abs(np.diff(flight.r)))),
            "frozen": FROZEN_CODES.index(frozen[0]) if frozen else 0,
            "duration": float(flight.t[-1] - flight.t[0])}


@pytest.mark.parametrize("settle", [None, 0.3, 1.5, 5.0])
def test_fly_batch_counts_law_errors_freezes_a_flight_and_settles_as_fly_on(settle,
                                                                           monkeypatch):
    """Four kites at 7 m/s for 1.5 s, true sensors, against fly_on kite by kite: one reads NaN
    winds at control instants 3-4 and 8 (two law errors, its last command and flags held, as
    fly_on's law raising there), one starts at Γ̇ = −1.5 rad/s (it swings up past the zenith,
    frozen there; a NaN read after that is no law error), one at θ̇ = −20 rad/s (its line
    slack at the first instant). Settled from the last sample only: its RMS is |e|; past the
    end: no peak, no RMS; no settling time given: settled from the start."""
    monkeypatch.setenv("KITE_ROS_KERNEL", "numpy")
    given = {} if settle is None else {"settle": settle}
    settle = settle or 0.0
    params = KiteParams()
    limits = ActuatorLimits((math.radians(20.0), math.radians(80.0)))
    delta0 = math.radians(55.0)
    trim = useful_equilibrium(params, delta0, 7.0)
    held = params.l * math.sin(trim.gamma) + 1.0
    x0 = np.array([trim.state] * 4).T.copy()
    x0[1, 2] = -1.5  # Γ̇
    x0[3, 3] = -20.0  # θ̇
    t_final, dt = 1.5, PHYSICS_DT
    steps, controls = round(t_final / dt), round(t_final / dt) // 5 + 1
    wind_mid = np.full((steps, 4), 7.0)
    wind_control = np.full((controls, 4), 7.0)
    unread = (3, 4, 8)
    wind_control[list(unread), 1] = math.nan
    wind_control[-1, 2] = math.nan  # after its freeze: no law error counted
    with pytest.raises(ValueError, match=r"^winds must be \(150, 4\) and \(31, 4\), got "
                                         r"\(150, 3\) and \(31, 4\)$"):
        fly_batch(batch_kite([params] * 4), params, "pid", limits, held, x0, delta0,
                  wind_mid[:, :3], wind_control, t_final, **given)
    m = fly_batch(batch_kite([params] * 4), params, "pid", limits, held, x0, delta0, wind_mid,
                  wind_control, t_final, **given)
    assert m.law_errors.tolist() == [0, 2, 0, 0] and m.law_errors.dtype == int
    assert m.reset_failed.tolist() == [False] * 4

    def blind(sim, wind):
        """True readings, but no wind at the unread instants."""
        seen = math.nan if any(abs(sim.t - k * 0.05) < 1e-6 for k in unread) else wind
        return true_measurement(sim, seen)

    for j in range(4):
        flight = fly_on(params, params, "pid", 7.0, t_final, setpoint=held, delta0=delta0,
                        delta_range=limits.delta_range, x0=x0[:, j],
                        sensors=blind if j == 1 else true_measurement)
        want = _flight_metrics(flight, settle)
        got = {name: float(getattr(m, name)[j]) for name in want if name != "frozen"}
        got["frozen"] = int(m.frozen[j])
        assert got == pytest.approx(want, abs=1e-9, rel=1e-9, nan_ok=True), j
        errors = sum(event.kind == "law_error" for event in flight.events)
        assert errors == m.law_errors[j], j
    assert FROZEN_CODES[m.frozen[2]] == "zenith" and m.duration[2] < t_final
    assert m.frozen[0] == 0 and m.duration[0] == pytest.approx(t_final)
    assert m.stalled.tolist() == [False, False, True, False]  # the swing past the stall
    assert m.slack.tolist() == [False, False, False, True]
    assert np.isnan(m.peak_error).all() == (settle > t_final)
    if settle == t_final:
        assert m.rms_error[0] == pytest.approx(abs(m.final_error[0]), rel=1e-12)
    assert m.time_at_limits[0] > 0  # the raised setpoint takes δ to a stop


def test_kites_on_either_side_of_the_top_and_near_either_pitch_root_get_their_own_tables():
    """At 7 m/s the design kite's top is at θ = 0.157 rad and a setpoint of 96 m is beyond it:
    the reachable setpoint is lower below the top than above it, and eq. 24 has two pitch
    roots on each side. Kites started below the top, just above it (nearest the lower root)
    and well above it (nearest the upper one) each get the table their scalar Pid builds; a
    kite between the two sides' midpoints of their roots tells which side's roots were
    taken."""
    params = KiteParams()
    limits = ActuatorLimits((math.radians(20.0), math.radians(80.0)))
    held = 96.0
    top = envelope_top(params, 7.0)
    assert 0.156 < top < 0.157
    # 0.1577: above the top, nearer the upper of its side's roots, the lower of the other's
    thetas = [0.13, 0.157, 0.18, 0.13, 0.1577]
    trim = useful_equilibrium(params, math.radians(55.0), 7.0)
    first = [Measurement(0.0, 7.0, trim.gamma, 0.0, theta, 0.0, trim.delta, params.r,
                         params.l * math.sin(trim.gamma)) for theta in thetas]
    n = len(first)
    laws, batch = _reset_kites(lambda: Pid(params, limits, held, 0.05), BatchPid, "pid", first)
    assert batch.tables.group.tolist() == [0, 1, 2, 0, 2]
    trims = {tuple(table.at(7.0)[0][:4]) for table, _ in batch.tables.groups}
    assert len(trims) == 3  # three different tables: a kite given another's would show it
    rng = np.random.default_rng(9)
    for _ in range(4):
        readings = [replace(m, wind=float(w), gamma_rate=float(gr))
                    for m, w, gr in zip(first, rng.uniform(6.9, 7.3, n), rng.normal(0, 0.01, n))]
        delta, _, d_sat, _, valid = batch.update(_batched(readings))
        assert valid.all()
        for j, (law, m) in enumerate(zip(laws, readings)):
            command = law.update(m)
            assert delta[j] == pytest.approx(command.delta, abs=1e-12, rel=0), j
            assert d_sat[j] == command.delta_saturated


def test_batch_kite_stacks_the_aero_constants_the_kites_differ_in():
    """An aero constant that differs is an array; the batch's coefficients are each kite's."""
    aero = replace(KiteParams().aero, cn_alpha=3.0, alpha_stall=0.4)
    kites = [KiteParams(), KiteParams().with_(m=2.0, aero=aero)]
    plant = batch_kite(kites)
    assert plant.aero.cn_alpha.tolist() == [KiteParams().aero.cn_alpha, 3.0]
    assert plant.alpha_stall.tolist() == [KiteParams().aero.alpha_stall, 0.4]
    assert plant.aero.cn_90 == KiteParams().aero.cn_90
    alpha = np.array([0.2, 0.2])
    cn, xcop = plant.aero.coefficients(alpha, np)
    for j, kite in enumerate(kites):
        assert (cn[j], xcop[j]) == kite.aero.coefficients(0.2, np)
    assert plant.inertia.tolist() == [k.m * k.r_g**2 for k in kites]
    with pytest.raises(ValueError, match=r"^the FlatPlateAero aerodynamic model has no "
                                         r"'span'$"):
        type(plant.aero)(KiteParams().aero, span=1.0)
    with pytest.raises(ValueError, match=r"^batch_kite needs at least one kite$"):
        batch_kite([])


def test_the_stacked_lookup_on_grid_winds_at_the_rows_edges_and_on_a_one_row_table():
    """_Tables.at against each group's WindTable.at, bit for bit, where the random walk of
    test_ensemble never goes: winds exactly on grid winds and on the built rows' edges, and
    a table of one row (reset at 16.4 m/s: no slope, the edge's row)."""
    params = KiteParams()
    limits = ActuatorLimits((math.radians(20.0), math.radians(80.0)))
    trim = useful_equilibrium(params, math.radians(55.0), 7.0)
    held = params.l * math.sin(trim.gamma)
    starts = np.array([7.0, 7.0, 16.4, 9.0])
    n = starts.size
    first = BatchMeasurement(
        wind=starts, gamma=np.full(n, trim.gamma), gamma_rate=np.zeros(n),
        theta=np.full(n, trim.theta), theta_rate=np.zeros(n),
        delta=np.array([trim.delta, trim.delta + 0.01, trim.delta, trim.delta]),
        r=np.full(n, params.r), altitude_q=np.full(n, held), delta_rate=np.zeros(n),
        r_rate=np.zeros(n))
    batch = BatchPid("pid", Pid(params, limits, held, 0.05), n)
    batch.reset(first)
    tables = batch.tables
    assert len(tables.groups) == 4
    columns = tables.groups[0][0].at(7.0)[0].size

    def check(readings):
        return assert_stacked_lookup_is_each_tables(tables, readings, columns)[0]

    grid = WIND_GRID
    single = tables.groups[tables.group[2]][0]
    got = check(np.array([7.0, 7.1, 16.6, 9.0]))
    assert single.first == single.last  # one row (its table ends where the kite cannot fly)
    assert np.all(got.rate[:, 2] == 0.0) and got.off_table[2]
    for _ in range(3):  # the rows' edges, exactly, and grid winds inside them
        edges = [(grid[t.first], grid[t.last]) for t, _ in tables.groups]
        g = tables.group
        check(np.array([edges[g[0]][0], edges[g[1]][1], 16.0, grid[np.searchsorted(grid, 9.3)]]))
        check(np.array([edges[g[0]][1], edges[g[1]][0], 17.0, edges[g[3]][1] + 0.05]))
        check(np.array([6.8, 7.3, math.nan, 8.6]))


def test_the_batch_pid_with_a_derivative_and_trims_past_its_stops_is_the_scalar_pid():
    """A derivative gain (off by default), δ's upper stop 1° above the start's trim and a
    narrow range of r, mostly on the table: large altitude errors take δ and r to their stops
    and back, kite by kite against the scalar Pid."""
    params = KiteParams()
    limits = ActuatorLimits((math.radians(20.0), math.radians(56.0)), (0.9, 1.1))
    gains = PidGains(proportional=0.3, integral=0.05, derivative=0.5)
    rng = np.random.default_rng(6)
    n = 6
    trim, held, first = _at_trim(params, n)
    laws, batch = _reset_kites(lambda: Pid(params, limits, held, 0.05, gains), BatchPid,
                               "pid", first)
    seen = np.zeros((2, 2), dtype=int)  # (δ flag, r flag) counts
    off = 0
    for _ in range(15):
        gamma = trim.gamma + rng.normal(0, 0.03, n)
        readings = [Measurement(0.0, float(w), float(g), float(gr), trim.theta, 0.0,
                                trim.delta, float(r), params.l * math.sin(g), 0.0, 0.0)
                    for w, g, gr, r in zip(rng.uniform(6.9, 7.3, n), gamma,
                                           rng.normal(0, 0.05, n), rng.uniform(0.9, 1.1, n))]
        delta, r, d_sat, r_sat, valid = batch.update(_batched(readings))
        assert valid.all()
        for j, (law, m) in enumerate(zip(laws, readings)):
            command = law.update(m)
            off += command.off_table
            assert delta[j] == pytest.approx(command.delta, abs=1e-12, rel=0)
            assert r[j] == pytest.approx(command.r, abs=1e-12, rel=0)
            assert (d_sat[j], r_sat[j]) == (command.delta_saturated, command.r_saturated)
            seen[int(command.delta_saturated), int(command.r_saturated)] += 1
    assert 0 < off < 15 * n // 4  # mostly on the table
    assert seen[1].sum() and seen[0].sum() and seen[:, 1].sum() and seen[:, 0].sum()


def test_fly_batch_runs_the_steps_of_the_kernel_it_is_given(monkeypatch):
    """``kernel`` first, then ``KITE_ROS_KERNEL``: numpy's steps run for ``numpy`` and not for
    ``numba``, whose flights (integer winds given: they are made floats) are numpy's to 1e-9;
    the SIMD kernel runs for ``simd`` alone; the guard's compiled crossings for both."""
    from kite_ros.control import batch as batch_module

    calls = []
    numpy_steps = batch_module._physics_numpy

    def spy(*arguments):
        calls.append(arguments[4])
        return numpy_steps(*arguments)

    monkeypatch.setattr(batch_module, "_physics_numpy", spy)
    params = KiteParams()
    limits = ActuatorLimits((math.radians(20.0), math.radians(80.0)))
    delta0 = math.radians(55.0)
    trim = useful_equilibrium(params, delta0, 7.0)
    held = params.l * math.sin(trim.gamma) + 1.0
    x0 = np.array([trim.state, trim.state]).T.copy()
    wind_mid, wind_control = np.full((50, 2), 7), np.full((11, 2), 7)

    def flown(kernel):
        calls.clear()
        m = fly_batch(batch_kite([params] * 2), params, "pid", limits, held, x0, delta0,
                      wind_mid, wind_control, 0.5, kernel=kernel)
        return m, len(calls)

    monkeypatch.setenv("KITE_ROS_KERNEL", "numba")
    reference, runs = flown("numpy")
    assert runs == 11 and np.all(reference.delta_travel > 0)
    if not numba_available():
        pytest.skip("numba is not installed")
    assert flown(None)[1] == 0
    monkeypatch.setenv("KITE_ROS_KERNEL", "numpy")
    assert flown(None)[1] == 11
    guards, lanes = [], []
    guard = batch_module.guard_crossings
    monkeypatch.setattr(batch_module, "guard_crossings",
                        lambda design: guards.append(design) or guard(design))
    compiled, runs = flown("numba")
    assert runs == 0
    for name in ("final_error", "delta_travel", "duration", "time_at_limits"):
        assert getattr(compiled, name) == pytest.approx(getattr(reference, name), abs=1e-9)
    assert guards == [params]  # the envelope guard's compiled crossings, on numba only
    flown("numpy")
    assert guards == [params]
    if c_compiler() is None:
        return
    from kite_ros import simd

    vector = simd.advance
    monkeypatch.setattr(simd, "advance", lambda *a: lanes.append(a[1]) or vector(*a))
    flown("numba")
    assert lanes == []
    assert flown("simd")[1] == 0 and lanes == [False] and guards == [params] * 3


def test_fly_batch_takes_lags_and_noise_as_any_numbers_and_none_as_zeros(monkeypatch):
    """Whole periods given as floats are whole periods; no lag, no noise: zeros of each."""
    monkeypatch.setenv("KITE_ROS_KERNEL", "numpy")
    params = KiteParams()
    limits = ActuatorLimits((math.radians(20.0), math.radians(80.0)))
    delta0 = math.radians(55.0)
    trim = useful_equilibrium(params, delta0, 7.0)
    held = params.l * math.sin(trim.gamma) + 1.0
    x0 = np.array([trim.state, trim.state]).T.copy()
    wind_mid = 7.0 + 0.3 * np.sin(np.arange(50) * 0.2)[:, None] * np.ones(2)
    wind_control = np.vstack([wind_mid[::5], wind_mid[-1:]])  # (11, 2): the 11 instants

    def flown(**given):
        m = fly_batch(batch_kite([params] * 2), params, "pid", limits, held, x0, delta0,
                      wind_mid, wind_control, 0.5, **given)
        return np.array([m.final_error, m.delta_travel, m.peak_error])

    delayed = flown(lag=np.array([0, 2]))
    assert np.array_equal(flown(lag=np.array([0.0, 2.0])), delayed)
    assert not np.array_equal(delayed[:, 0], delayed[:, 1])
    assert np.array_equal(flown(), flown(lag=np.zeros(2), wind_noise=np.zeros((12, 2))))


def test_fly_batch_with_its_own_motor_ranges_a_reel_and_a_flight_that_overflows():
    """δ in 25–56° and r in 0.8–1.2 m (not the motors' defaults), 0.49 s (49 steps: no control
    instant at the 50th), against fly_on; a kite started at Γ̇ = 1e200 rad/s overflows in its
    first step and is frozen as non-finite, without a warning."""
    params = KiteParams()
    limits = ActuatorLimits((math.radians(25.0), math.radians(56.0)), (0.8, 1.2))
    delta0 = math.radians(55.0)
    trim = useful_equilibrium(params, delta0, 7.0)
    held = params.l * math.sin(trim.gamma) + 1.0
    x0 = np.array([trim.state, trim.state]).T.copy()
    x0[1, 1] = 1e200
    t_final = 0.49
    wind_mid, wind_control = np.full((49, 2), 7.0), np.full((10, 2), 7.0)
    m = fly_batch(batch_kite([params] * 2), params, "pid", limits, held, x0, delta0, wind_mid,
                  wind_control, t_final, kernel="numpy")
    flight = fly_on(params, params, "pid", 7.0, t_final, setpoint=held, delta0=delta0,
                    delta_range=limits.delta_range, r_range=limits.r_range, x0=x0[:, 0])
    want = _flight_metrics(flight, 0.0)
    got = {name: float(getattr(m, name)[0]) for name in want if name != "frozen"}
    got["frozen"] = int(m.frozen[0])
    assert got == pytest.approx(want, abs=1e-9, rel=1e-9, nan_ok=True)
    assert want["r_travel"] > 0 and want["time_at_limits"] > 0  # δ on its stop, r moving
    assert FROZEN_CODES[m.frozen[1]] == "non-finite" and m.duration[1] == 0.0


def test_the_batch_lqr_with_r_as_a_control_is_the_scalar_lqr():
    """r in 0.8–1.2 m, its rate fed back and forward: each kite's δ, r and flags are its
    scalar law's, on and off the table (its Riccati designs with r cost 2–3 s: two kites)."""
    params = KiteParams()
    limits = ActuatorLimits((math.radians(20.0), math.radians(80.0)), (0.8, 1.2))
    rng = np.random.default_rng(12)
    n = 2
    trim, held, first = _at_trim(params, n)
    laws, batch = _reset_kites(lambda: Lqr(params, limits, held, 0.05), BatchLqr, "lqr", first)
    r_saturated = 0
    for step in range(8):
        winds = np.array([rng.uniform(6.95, 7.25), rng.uniform(1.0, 18.0)])
        gamma = trim.gamma + rng.normal(0, 0.02, n)
        readings = [Measurement(0.0, float(w), float(g), float(gr), float(th), 0.0,
                                trim.delta, float(r), params.l * math.sin(g) + float(e), 0.0,
                                float(rr))
                    for w, g, gr, th, r, e, rr in zip(
                        winds, gamma, rng.normal(0, 0.02, n),
                        trim.theta + rng.normal(0, 0.01, n), rng.uniform(0.75, 1.25, n),
                        rng.normal(0, 1.0, n), rng.normal(0, 0.05, n))]
        delta, r, d_sat, r_sat, valid = batch.update(_batched(readings))
        assert valid.all()
        for j, (law, m) in enumerate(zip(laws, readings)):
            command = law.update(m)
            assert delta[j] == pytest.approx(command.delta, abs=1e-12, rel=0), (step, j)
            assert r[j] == pytest.approx(command.r, abs=1e-12, rel=0), (step, j)
            assert (d_sat[j], r_sat[j]) == (command.delta_saturated, command.r_saturated)
            r_saturated += command.r_saturated
    assert 0 < r_saturated < 8 * n


def _narrow_pid_flight(r_range: tuple[float, float], above: float):
    """A 1 s pid flight at 7 m/s, δ in 50–60° and r in ``r_range``, the setpoint ``above`` (m)
    the 55° trim's: ``fly_batch`` on numpy must give ``fly_on``'s metrics; ``fly_on``'s flight."""
    params = KiteParams()
    limits = ActuatorLimits((math.radians(50.0), math.radians(60.0)), r_range)
    delta0 = math.radians(55.0)
    trim = useful_equilibrium(params, delta0, 7.0)
    held = params.l * math.sin(trim.gamma) + above
    x0 = np.array([trim.state]).T.copy()
    m = fly_batch(batch_kite([params]), params, "pid", limits, held, x0, delta0,
                  np.full((100, 1), 7.0), np.full((21, 1), 7.0), 1.0, kernel="numpy")
    flight = fly_on(params, params, "pid", 7.0, 1.0, setpoint=held, delta0=delta0,
                    delta_range=limits.delta_range, r_range=limits.r_range, x0=x0[:, 0])
    want = _flight_metrics(flight, 0.0)
    got = {name: float(getattr(m, name)[0]) for name in want if name != "frozen"}
    got["frozen"] = int(m.frozen[0])
    assert got == pytest.approx(want, abs=1e-9, rel=1e-9, nan_ok=True)
    return flight


def test_fly_batch_on_narrow_motor_ranges_reaches_the_stops_fly_on_reaches():
    """δ in 50–60° and r in 0.98–1.02 m, the setpoint 2 m below the trim's: δ on its lower stop
    and r on its upper one, as in fly_on."""
    flight = _narrow_pid_flight((0.98, 1.02), -2.0)
    assert flight.delta.min() == pytest.approx(math.radians(50.0), abs=1e-12)
    assert flight.r.max() == pytest.approx(1.02, abs=1e-12)


def _on_the_stops(law_class, batch_class, r_range, readings_of):
    """Kites reset at the trim of δ = 55° at 7 m/s, under δ in 20–50° (and ``r_range``): the
    table's trim is on δ's upper stop (and r's lower one), flagged, on the table. One update
    at exactly 7 m/s (a grid wind: the row itself) of the readings ``readings_of(point)``
    (point: the table's δ*, r*, Γ*, θ* there), kite by kite against the scalar law."""
    params = KiteParams()
    limits = ActuatorLimits((math.radians(20.0), math.radians(50.0)), r_range)
    trim = useful_equilibrium(params, math.radians(55.0), 7.0)
    held = params.l * math.sin(trim.gamma)
    start = Measurement(0.0, 7.0, trim.gamma, 0.0, trim.theta, 0.0, trim.delta, params.r, held)
    probe = law_class(params, limits, held, 0.05)
    probe.reset(start)
    at = probe.schedule.at(start)
    assert at.delta_saturated and not at.off_table
    assert at.point[0] == limits.delta_range[1]
    assert at.r_saturated == (r_range is not None)
    readings = readings_of(params, held, [float(v) for v in at.point])
    laws, batch = _reset_kites(lambda: law_class(params, limits, held, 0.05), batch_class,
                               law_class.__name__.lower(), [start] * len(readings))
    delta, r, d_sat, r_sat, valid = batch.update(_batched(readings))
    assert valid.all()
    for j, (law, m) in enumerate(zip(laws, readings)):
        command = law.update(m)
        assert (delta[j], r[j]) == (command.delta, command.r), j
        assert (d_sat[j], r_sat[j]) == (command.delta_saturated, command.r_saturated), j
    return limits, delta, r, d_sat, r_sat


def test_the_batch_pid_on_a_trim_flagged_on_its_stop_flags_a_command_exactly_on_the_stop():
    """Q exactly at the setpoint, Γ̇ = 0 and no integral yet: the pid asks for the trim itself,
    δ* exactly on its upper stop, which is a saturation (the trim's flag); a command moved
    inside the range is none, one pushed past the stop is (clamped)."""
    def readings(params, held, point):
        trim = useful_equilibrium(params, math.radians(55.0), 7.0)
        return [Measurement(0.0, 7.0, trim.gamma, 0.0, trim.theta, 0.0, trim.delta, params.r,
                            held + dq) for dq in (0.0, 1.0, -1.0)]

    limits, delta, _, d_sat, _ = _on_the_stops(Pid, BatchPid, None, readings)
    hi = limits.delta_range[1]
    assert delta[0] == hi and delta[1] < hi - 0.1 and delta[2] == hi
    assert d_sat.tolist() == [True, False, True]


def test_the_batch_pid_on_a_trim_flagged_on_both_stops_flags_r_exactly_on_its_stop():
    """As above with r in 0.9–1.1 m: the trim is δ* = 50° and r* = 0.9 m, both flagged. The
    trim's own command is on both stops and both flags are up; a command that takes r off its
    stop (inside the range) has no r flag; one that moves δ inside and leaves r on its stop
    keeps r's."""
    def readings(params, held, point):
        trim = useful_equilibrium(params, math.radians(55.0), 7.0)
        return [Measurement(0.0, 7.0, trim.gamma, 0.0, trim.theta, 0.0, trim.delta, params.r,
                            held + dq) for dq in (0.0, 1.0, 0.1)]

    limits, delta, r, d_sat, r_sat = _on_the_stops(Pid, BatchPid, (0.9, 1.1), readings)
    hi, r_lo = limits.delta_range[1], limits.r_range[0]
    assert (delta[0], r[0]) == (hi, r_lo) and d_sat[0] and r_sat[0]
    assert delta[1] < hi - 0.1 and r[1] > r_lo and not d_sat[1] and not r_sat[1]
    assert delta[2] < hi and r[2] == r_lo and not d_sat[2] and r_sat[2]


def test_the_batch_lqr_on_a_trim_flagged_on_its_stop_flags_a_command_exactly_on_the_stop():
    """A reading exactly at the table's trim (δ* on its upper stop, flagged), no wind change
    and no integral: the lqr's correction is zero, δ is the stop, and that is a saturation; δ
    read 0.02 rad above the trim moves the command inside (no flag), below it past the stop."""
    def readings(params, held, point):
        d, r, gamma, theta = point
        return [Measurement(0.0, 7.0, gamma, 0.0, theta, 0.0, d + dd, r, held)
                for dd in (0.0, -0.02, 0.02)]

    limits, delta, _, d_sat, _ = _on_the_stops(Lqr, BatchLqr, None, readings)
    hi = limits.delta_range[1]
    assert delta[0] == hi and delta[1] < hi - 0.01 and delta[2] == hi
    assert d_sat.tolist() == [True, False, True]


def test_the_batch_pid_caps_its_commands_with_the_crossings_solver_it_is_given():
    """A setpoint of 96 m at 7 m/s (beyond the top) from below the top, the altitude error
    asking to climb: every command is pulled back to the top. The batch law's ``crossings``
    (the compiled solver fly_batch gives it; here the same brentq as ``GainSchedule.protect``
    on the columns it is handed) solves all of them in one call, and the commands are the
    scalar Pid's (its brentq, command by command) to the solvers' tolerance."""
    from scipy.optimize import brentq

    from kite_ros.model import pitch_balance

    params = KiteParams()
    limits = ActuatorLimits((math.radians(20.0), math.radians(80.0)))
    trim = useful_equilibrium(params, math.radians(55.0), 7.0)
    below = params.l * math.sin(trim.gamma)
    first = [Measurement(0.0, 7.0, trim.gamma, 0.0, 0.13, 0.0, trim.delta, params.r, below)] * 3
    laws, batch = _reset_kites(lambda: Pid(params, limits, 96.0, 0.05), BatchPid, "pid", first)
    calls = []

    def crossings(top, d0, dd, wind, r0, dr):
        calls.append(top.size)
        def balance(s, t, a, da, v, b, db):
            return pitch_balance(params, t, a + s * da, v, b + s * db)

        return np.array([brentq(balance, 0.0, 1.0, args=column, xtol=1e-12)
                         for column in zip(top, d0, dd, wind, r0, dr)])

    batch.crossings = crossings
    readings = [replace(m, altitude_q=below - dq) for m, dq in zip(first, (30.0, 10.0, 3.0))]
    delta, r, d_sat, _, valid = batch.update(_batched(readings))
    assert calls == [3] and valid.all() and d_sat.all()
    for j, (law, m) in enumerate(zip(laws, readings)):
        command = law.update(m)
        assert command.delta_saturated
        assert delta[j] == pytest.approx(command.delta, abs=1e-8, rel=0), j
        assert r[j] == command.r


def test_the_batch_lqr_with_r_following_the_wind_feeds_r_rate_forward_as_the_scalar_lqr():
    """δ in 20–50°, r in 0.7–1.3 m: at 7 m/s the trim needs δ past its margin, so r* follows
    the wind (dr*/dW0 ≠ 0 on the table). The wind changed since the reset gives r*'s rate,
    which the lqr subtracts from the measured r rate: kite by kite against the scalar Lqr."""
    params = KiteParams()
    limits = ActuatorLimits((math.radians(20.0), math.radians(50.0)), (0.7, 1.3))
    trim, held, first = _at_trim(params, 2)
    laws, batch = _reset_kites(lambda: Lqr(params, limits, held, 0.05), BatchLqr, "lqr", first)
    for winds in ((7.05, 7.02),):  # the rows of 7.0 and 7.1 m/s: their designs cost 1 s
        readings = [Measurement(0.0, w, trim.gamma, 0.0, trim.theta, 0.0, trim.delta, 1.0,
                                held, 0.0, 0.01) for w in winds]
        delta, r, d_sat, r_sat, valid = batch.update(_batched(readings))
        assert valid.all()
        for j, (law, m) in enumerate(zip(laws, readings)):
            assert law.schedule.at(m).rate[1] != 0.0
            command = law.update(m)
            assert delta[j] == pytest.approx(command.delta, abs=1e-12, rel=0), (winds, j)
            assert r[j] == pytest.approx(command.r, abs=1e-12, rel=0), (winds, j)
            assert (d_sat[j], r_sat[j]) == (command.delta_saturated, command.r_saturated)


def test_the_first_control_instants_flags_read_its_own_wind():
    """Two kites at the 7 m/s trim; the first reads 0.5 m/s at the first control instant (the
    line slack there: gravity pushes the kite down its line), 7 m/s everywhere after. Only it
    has a slack line (the flags of that instant are the simulator's at t = 0)."""
    params = KiteParams()
    delta0 = math.radians(55.0)
    trim = useful_equilibrium(params, delta0, 7.0)
    assert line_tension(params, trim.state, Bridle(delta0, params.r), 0.5) < 0.0
    assert line_tension(params, trim.state, Bridle(delta0, params.r), 7.0) > 0.0
    x0 = np.array([trim.state, trim.state]).T.copy()
    wind_control = np.full((3, 2), 7.0)
    wind_control[0, 0] = 0.5
    m = fly_batch(batch_kite([params] * 2), params, "pid",
                  ActuatorLimits((math.radians(20.0), math.radians(80.0))),
                  params.l * math.sin(trim.gamma), x0, delta0, np.full((10, 2), 7.0),
                  wind_control, 0.1, kernel="numpy")
    assert m.slack.tolist() == [True, False] and not m.stalled.any()
    assert m.frozen.tolist() == [0, 0] and m.law_errors.tolist() == [0, 0]


def test_fly_batch_on_a_narrow_reel_range_reaches_its_lower_stop_as_fly_on():
    """δ in 50–60°, r in 0.995–1.02 m, the setpoint 2 m above the trim's: δ goes to its upper
    stop and r to its lower one (the reel's range is the law's), as in fly_on."""
    flight = _narrow_pid_flight((0.995, 1.02), 2.0)
    assert flight.r.min() == 0.995 and np.count_nonzero(flight.r == 0.995) > 20
    assert flight.delta.max() == pytest.approx(math.radians(60.0), abs=1e-12)


def _stacked_pid(params, starts, deltas, held):
    """A batch pid of ``params`` (δ in 20–80°, setpoint ``held``) reset at the winds
    ``starts`` (m/s) with the bridle angles ``deltas``, at ``params``' 55° trim at 7 m/s."""
    trim = useful_equilibrium(params, math.radians(55.0), 7.0)
    n = len(starts)
    first = BatchMeasurement(
        wind=np.array(starts, dtype=float), gamma=np.full(n, trim.gamma),
        gamma_rate=np.zeros(n), theta=np.full(n, trim.theta), theta_rate=np.zeros(n),
        delta=np.array(deltas), r=np.full(n, params.r), altitude_q=np.full(n, held),
        delta_rate=np.zeros(n), r_rate=np.zeros(n))
    limits = ActuatorLimits((math.radians(20.0), math.radians(80.0)))
    batch = BatchPid("pid", Pid(params, limits, held, 0.05), n)
    batch.reset(first)
    return batch.tables


def test_the_stacked_lookup_in_the_grids_first_cell_and_on_the_last_row_a_table_can_build(
        monkeypatch):
    """_Tables.at against each group's WindTable.at, bit for bit: a table started on the grid's
    first row (3 m/s) whose first lookup, in its first cell, gives it exactly rows 0 and 1; a
    table started at 7 m/s asked first in that cell (it grows down to row 0); and a table
    grown as far up as it can (8.4 m/s: the design kite has no trim above) read exactly on
    its last row (on the table, with the slope of its last cell). New tables: not the ones
    earlier tests grew (the process's cache)."""
    from kite_ros.control import batch as batch_module
    from kite_ros.control.batch import _HEAD

    monkeypatch.setattr(batch_module, "_TABLE_CACHE", {})

    params = KiteParams()
    trim = useful_equilibrium(params, math.radians(55.0), 7.0)
    held = params.l * math.sin(trim.gamma)
    tables = _stacked_pid(params, [3.0, 7.0, 7.0], [trim.delta, trim.delta, trim.delta + 0.01],
                          held)
    assert tables.group.tolist() == [0, 1, 2]
    columns = _HEAD + 2

    def check(readings):
        return assert_stacked_lookup_is_each_tables(tables, np.array(readings), columns)[0]

    check([3.05, 3.05, 9.0])
    first, top = tables.groups[0][0], tables.groups[2][0]
    assert (first.first, first.last) == (0, 1)
    assert tables.groups[1][0].first == 0
    assert WIND_GRID[top.last] == pytest.approx(8.4, abs=1e-12)
    got = check([3.0, 3.1, WIND_GRID[top.last]])
    assert top.last == tables.groups[2][0].last  # it could not grow
    assert not got.off_table[2] and got.rate[3, 2] != 0.0  # dθ*/dW0 of its last cell


def test_the_stacked_lookup_up_to_the_grids_last_row(monkeypatch):
    """A kite four times as heavy flies to 16 m/s, the grid's last wind: read just below it,
    its table grows to that row; read exactly on it, the row itself, on the table."""
    from kite_ros.control import batch as batch_module

    monkeypatch.setattr(batch_module, "_TABLE_CACHE", {})
    base = KiteParams()
    heavy = base.with_(m=4.0 * base.m)
    trim = useful_equilibrium(heavy, math.radians(55.0), 15.0)
    held = heavy.l * math.sin(trim.gamma)
    tables = _stacked_pid(heavy, [15.0, 15.0], [trim.delta, trim.delta + 0.01], held)
    from kite_ros.control.batch import _HEAD

    for readings in ([15.95, 15.0], [16.0, 15.95]):
        got = assert_stacked_lookup_is_each_tables(tables, np.array(readings), _HEAD + 2)[0]
        assert tables.groups[0][0].last == WIND_GRID.size - 1
    assert not got.off_table.any() and WIND_GRID[-1] == 16.0


def test_kites_whose_law_cannot_be_reset_get_no_table_and_no_group():
    """A design with a stall at 0.1 rad: a kite read above the top of its envelope (θ = 0.3
    rad) has no operating point at any grid wind (eq. 24 has no unstalled pitch on that
    side: the scalar Pid's reset raises), so it is flagged, in no group (-1), and never
    answered; the kites read below the top get their scalar law's tables and commands."""
    base = KiteParams()
    params = base.with_(aero=replace(base.aero, alpha_stall=0.1))
    limits = ActuatorLimits((math.radians(20.0), math.radians(80.0)))
    held = 95.0
    first = [Measurement(0.0, 7.0, 1.25, 0.0, theta, 0.0, delta, params.r, held)
             for theta, delta in ((0.05, 0.96), (0.3, 0.96), (0.06, 0.97))]
    with pytest.raises(ValueError, match=r"^no operating point at any W0 from 3 to 16 m/s: "):
        Pid(params, limits, held, 0.05).reset(first[1])
    laws = [Pid(params, limits, held, 0.05) for _ in first]
    for law, m in zip(laws, first):
        if m.theta < 0.1:
            law.reset(m)
    batch = BatchPid("pid", Pid(params, limits, held, 0.05), len(first))
    batch.reset(_batched(first))
    assert batch.tables.failed.tolist() == [False, True, False]
    assert batch.tables.group.tolist() == [0, -1, 1]
    readings = [replace(m, wind=w) for m, w in zip(first, (7.05, 7.0, 6.9))]
    with np.errstate(invalid="ignore", divide="ignore"):  # as fly_batch calls it
        delta, r, d_sat, r_sat, valid = batch.update(_batched(readings))
    assert valid.tolist() == [True, False, True]
    for j in (0, 2):
        command = laws[j].update(readings[j])
        assert (delta[j], r[j]) == (command.delta, command.r), j
        assert (d_sat[j], r_sat[j]) == (command.delta_saturated, command.r_saturated), j


def test_the_batch_laws_take_a_tabulated_design_whose_parameters_cannot_be_hashed():
    """A TabulatedAero's arrays make its KiteParams unhashable: the batch pid builds its tables
    without the process's cache (a bug fixed in session 17: the cache's lookup raised
    TypeError), and a kite read above its top at 3 m/s, where eq. 24 has no pitch root on
    that side, gets its scalar law's table: kite by kite its commands."""
    angles = np.radians([-90.0, -30.0, 0.0, 30.0, 60.0, 90.0])
    params = KiteParams(aero=TabulatedAero(angles, 2.5 * np.sin(angles), 0.25 + 0.0 * angles,
                                           alpha_stall=math.radians(20.0)))
    with pytest.raises(TypeError):
        hash(params)
    limits = ActuatorLimits((math.radians(20.0), math.radians(80.0)))
    trim = useful_equilibrium(params, math.radians(55.0), 7.0)
    held = params.l * math.sin(trim.gamma)
    above = envelope_top(params, 3.0) + 0.01
    first = [Measurement(0.0, 3.0, trim.gamma, 0.0, above, 0.0, trim.delta, params.r, held),
             Measurement(0.0, 7.0, trim.gamma, 0.0, trim.theta, 0.0, trim.delta, params.r, held)]
    from kite_ros.control.schedule import pitch_roots, reachable_setpoint

    aim, _ = reachable_setpoint(params, held, 3.0, above)
    assert pitch_roots(params, math.asin(aim / params.l), 3.0) == []
    laws, batch = _reset_kites(lambda: Pid(params, limits, held, 0.05), BatchPid, "pid", first)
    assert batch.tables.group.tolist() == [0, 1]
    delta, r, d_sat, r_sat, valid = batch.update(_batched(first))
    assert valid.all()
    for j, (law, m) in enumerate(zip(laws, first)):
        command = law.update(m)
        assert (delta[j], r[j]) == (command.delta, command.r), j
        assert (d_sat[j], r_sat[j]) == (command.delta_saturated, command.r_saturated), j
