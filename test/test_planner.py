"""The receding-horizon planner law: it replans from the measured state and flies its plan."""

from __future__ import annotations

import math

import numpy as np
import pytest

from kite_ros.analysis.winch_study import (
    FULL_DELTA_RANGE,
    R_RANGE,
    section6_setpoint,
)
from kite_ros.control import ActuatorLimits, fly
from kite_ros.control.planner import Planner, PlannerParams
from kite_ros.control.winch_mode import CRUISE_DELTA
from kite_ros.model import KiteParams, useful_equilibrium
from kite_ros.winch import SMALL_GENERATOR
from kite_ros.wind import Ramp

#: A short plan (2 s of 0.1 s intervals, the expanded graph: no C compiler) replanned every
#: 0.5 s: the mechanism, not the drop's result.
SHORT = PlannerParams(horizon=2.0, replan=0.5, jit=False)
#: The drop's ramp (−0.3 m/s²) from 0.5 s.
DROP = Ramp(7.0, 5.5, 0.5, 5.0)


def _flight(settings: PlannerParams, t_final: float = 2.0):
    params = KiteParams()
    setpoint = section6_setpoint(params)
    line = setpoint / math.sin(useful_equilibrium(params, CRUISE_DELTA, 7.0).gamma)
    l_range = (SMALL_GENERATOR.l_min, SMALL_GENERATOR.l_max)
    limits = ActuatorLimits(FULL_DELTA_RANGE, R_RANGE, l_range=l_range,
                            l_servo=SMALL_GENERATOR)
    law = Planner(params, limits, setpoint, 0.05, settings)
    flight = fly(params, law, DROP, t_final, setpoint=setpoint, delta_range=FULL_DELTA_RANGE,
                 r_range=R_RANGE, delta0=CRUISE_DELTA, l=line, l_range=l_range,
                 winch=SMALL_GENERATOR)
    return law, flight


@pytest.fixture(scope="module")
def short_flight():
    return _flight(SHORT)


def test_the_planner_replans_from_the_measured_state_and_holds_the_drops_start(short_flight):
    law, flight = short_flight
    assert not [e for e in flight.events if e.kind == "law_error"]
    # A solve every 0.5 s, each solved.
    assert [s["t"] for s in law.solves] == pytest.approx([0.0, 0.5, 1.0, 1.5, 2.0])
    assert all(s["status"] == "solved" for s in law.solves)
    # The last plan starts where the kite and its servos were when it was made.
    start, nodes, _ = law.plan
    i = int(np.argmin(np.abs(flight.t - start)))
    measured = np.r_[flight.x[i, :2], flight.x[i, 2:4], flight.delta[i], flight.r[i],
                     flight.l[i]]
    np.testing.assert_allclose(nodes[[0, 1, 2, 3, 4, 6, 8], 0], measured, atol=1e-9)
    # The wind falls 0.45 m/s under the plans, which knew only the last reading: Q within
    # 1 cm, no stall, no slack (measured: 1.9 mm).
    assert np.abs(flight.error).max() < 0.01
    assert flight.tension.min() > 0.0


def test_the_servos_follow_the_plan_with_the_lead(short_flight):
    law, _ = short_flight
    lead = np.abs(np.array([r[1:] for r in law.tracking])).max(axis=0)
    plain, _ = _flight(PlannerParams(horizon=2.0, replan=0.5, jit=False, lead=False), 1.0)
    lag = np.abs(np.array([r[1:] for r in plain.tracking])).max(axis=0)
    # The positions alone leave the second-order servos behind the plan; the lead keeps them
    # on it (δ, r, l).
    assert np.all(lead < 0.5 * lag)


def test_the_trend_forecast_extrapolates_the_last_second(short_flight):
    law, _ = short_flight
    trend = law.forecast("trend")
    held = law.forecast("hold")
    assert np.all(held == held[0])
    ahead = SHORT.interval * np.arange(law.n + 1)
    # The ramp's −0.3 m/s², read over the last second, extrapolated for 2 s and then held.
    np.testing.assert_allclose(trend, held[0] - 0.3 * np.minimum(ahead, SHORT.trend_horizon),
                               atol=1e-9)
