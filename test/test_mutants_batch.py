"""kite_ros.control.batch against the scalar code it stands for (against mutmut).

test_ensemble checks the batch servo, laws, table lookup and flights bit for bit against the
scalar ones; these check what those comparisons leave open: the sensors' delay in whole control
periods against :class:`~kite_ros.control.fly.DelayedSensors` itself, and servos that are
advanced before anyone commands them (a ``Servo`` starts commanded to where it is).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from kite_ros.actuator import MotorParams, ReelParams, Servo
from kite_ros.control.batch import BatchServo, lag_periods
from kite_ros.control.fly import PHYSICS_DT, DelayedSensors
from kite_ros.model import KiteParams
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
