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

import numpy as np
import pytest

from kite_ros.actuator import MotorParams, ReelParams, Servo
from kite_ros.aero import TabulatedAero
from kite_ros.compiled import CompileError, numba_available
from kite_ros.control import ActuatorLimits, Measurement, Pid
from kite_ros.control.batch import (
    BatchMeasurement,
    BatchPid,
    BatchServo,
    _kernel,
    batch_kite,
    lag_periods,
)
from kite_ros.control.fly import PHYSICS_DT, DelayedSensors
from kite_ros.model import KiteParams, useful_equilibrium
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


# Not the lqr: the first build of its table with r costs 2.5 s (its Riccati designs).
def test_the_batch_pid_with_r_as_a_control_is_the_scalar_pid():
    """Readings around the trim, r anywhere in its range and beyond it, the winds on and off
    the table: each kite's δ, r and flags are its scalar law's."""
    params = KiteParams()  # test_mutants_pid_lqr's kite, limits and setpoint: its tables
    limits = ActuatorLimits((math.radians(20.0), math.radians(80.0)), (0.7, 1.3))
    trim = useful_equilibrium(params, math.radians(55.0), 7.0)
    held = params.l * math.sin(trim.gamma)
    rng = np.random.default_rng(5)
    n = 4
    first = [Measurement(0.0, 7.0, trim.gamma, 0.0, trim.theta, 0.0, trim.delta, params.r,
                         held)] * n
    laws = [Pid(params, limits, held, 0.05) for _ in range(n)]
    for law in laws:
        law.reset(first[0])
    batch = BatchPid("pid", Pid(params, limits, held, 0.05), n)

    def batched(readings):
        return BatchMeasurement(*(np.array([getattr(m, f) for m in readings])
                                  for f in BatchMeasurement._fields))

    batch.reset(batched(first))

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
        delta, r, d_sat, r_sat, valid = batch.update(batched(readings))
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
