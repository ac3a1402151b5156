"""The simulator's sensor model without DDS: seeded noise, whole-period latency, truth untouched."""

from __future__ import annotations

import math

import numpy as np

from kite_ros.actuator import MotorParams
from kite_ros.model import KiteParams
from kite_ros.sensors import SensorModel
from kite_ros.simulation import KiteSimulation


def snapshots(n: int):
    sim = KiteSimulation(KiteParams(), MotorParams(), 0.01, math.radians(55), 7.0,
                         (1.2, 0.0, 0.2, 0.0))
    out = []
    for _ in range(n):
        out.append(sim.snapshot())
        sim.advance(2, 7.0)
    return out


def test_noise_is_seeded_and_of_its_sigma():
    snaps = snapshots(400)
    sigma = (0.01, 0.02, 0.005, 0.03)
    runs = [[SensorModel(sigma, 7, 0)] for _ in range(2)]
    readings = [[model[0].read(s) for s in snaps] for model in runs]
    assert readings[0] == readings[1]  # the same seed, the same readings
    other = [SensorModel(sigma, 8, 0).read(s) for s in snaps]
    assert other != readings[0]
    errors = np.array([r[0] for r in readings[0]]) - np.array([s.state for s in snaps])
    np.testing.assert_allclose(errors.std(axis=0), sigma, rtol=0.15)
    assert [r[1] for r in readings[0]] == [s.altitude for s in snaps]  # altitude: no noise


def test_latency_gives_the_state_of_whole_periods_before():
    snaps = snapshots(20)
    model = SensorModel((0.0, 0.0, 0.0, 0.0), 0, 3)
    assert model.active and not SensorModel((0.0,) * 4, 0, 0).active
    readings = [model.read(s) for s in snaps]
    for k, (state, altitude) in enumerate(readings):
        past = snaps[max(0, k - 3)]
        assert state == tuple(past.state) and altitude == past.altitude
