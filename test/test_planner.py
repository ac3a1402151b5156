"""The receding-horizon planner law: it replans from the measured state and flies its plan."""

from __future__ import annotations

import dataclasses
import math

import casadi
import numpy as np
import pytest

from kite_ros.analysis.winch_study import (
    FULL_DELTA_RANGE,
    R_RANGE,
    section6_setpoint,
)
from kite_ros.control import ActuatorLimits, Measurement, fly, make_law
from kite_ros.control.planner import Planner, PlannerParams, PumpingPlanner
from kite_ros.control.shooting import add_plan, shooting_model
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


#: The short plan ending on a cycle of 0.5 s instead of at rest.
CYCLE = PlannerParams(horizon=2.0, replan=0.5, jit=False, terminal="cycle", cycle=0.5)


@pytest.fixture(scope="module")
def cycle_flight():
    return _flight(CYCLE, 0.5)


def test_a_cycle_end_closes_each_plan_on_itself_and_repeats_it_past_the_end(cycle_flight):
    law, flight = cycle_flight
    assert [s["status"] for s in law.solves] == ["solved"] * 2
    start, nodes, _ = law.plan
    # The last node is the node one cycle (5 intervals) before it, in every state.
    assert law.cycle == 5
    np.testing.assert_allclose(nodes[:, -1], nodes[:, -1 - law.cycle], rtol=0, atol=1e-9)
    # Not at rest there: the plan is free to end moving (a rest point would also do).
    assert np.abs(nodes[1::2, -1]).max() > 1e-6
    # Past its end the plan flown is its last cycle again.
    plan = law._plan
    end = start + CYCLE.horizon
    for t in (end + 0.13, end + 0.5 + 0.27, end + 3.0 + 0.41):
        later = law._servo_state(plan, t)
        np.testing.assert_allclose(later, law._servo_state(plan, t - 0.5 * math.ceil(
            (t - end) / 0.5)), atol=1e-12)
    assert np.abs(flight.error).max() < 0.01
    assert flight.tension.min() > 0.0


def test_the_terminal_cycle_must_be_whole_intervals_within_the_horizon():
    params = KiteParams()
    limits = ActuatorLimits(FULL_DELTA_RANGE, R_RANGE, l_range=(20.0, 200.0),
                            l_servo=SMALL_GENERATOR)
    for cycle in (0.25, 2.5, 0.0):
        with pytest.raises(ValueError, match="cycle"):
            Planner(params, limits, 95.0, 0.05,
                    PlannerParams(horizon=2.0, jit=False, terminal="cycle", cycle=cycle))
    with pytest.raises(ValueError, match="terminal"):
        Planner(params, limits, 95.0, 0.05, PlannerParams(horizon=2.0, jit=False,
                                                           terminal="free"))


def test_the_checks_between_the_nodes_are_the_substeps_states():
    params = KiteParams()
    coarse = shooting_model(params, 3, 0.1, 4)
    fine = shooting_model(params, 1, 0.025, 1)
    x = np.array([1.18, 0.02, 0.1, -0.3, 0.6, 0.1, 1.0, -0.05, 102.6, 1.2])
    accels = np.array([[0.5, -1.0, 2.0], [0.1, 0.0, -0.2], [9.0, -10.0, 4.0]])
    winds = np.array([7.0, 6.9, 6.8, 6.8])
    ends, path = (np.asarray(v) for v in coarse[1](np.c_[x, x, x], accels, winds[:3],
                                                  winds[1:]))
    # The first interval's substeps, one 25 ms RK4 step at a time, the wind linear within it.
    state = x
    for j in range(4):
        state = np.asarray(fine[1](state, accels[:, 0], 7.0 - 0.025 * j,
                                   7.0 - 0.025 * (j + 1))[0]).ravel()
        np.testing.assert_allclose(path[:, j], state, rtol=1e-12, atol=1e-12)
    np.testing.assert_array_equal(path[:, 3::4], ends)
    # With `between` the floor and the stall limit hold after each substep too: 4 × 3 more
    # of each.
    counts = []
    for between in (False, True):
        opti = casadi.Opti()
        add_plan(opti, params, coarse, x, winds, 95.0, (None, None, None), 0.05, False,
                 between=between)
        counts.append(opti.ng)
    assert counts[1] - counts[0] == 2 * 12


def test_the_pumping_planner_is_a_law_by_import_path_on_its_own_defaults():
    params = KiteParams()
    limits = ActuatorLimits(FULL_DELTA_RANGE, R_RANGE, l_range=(20.0, 200.0),
                            l_servo=SMALL_GENERATOR)
    law = make_law("kite_ros.control.planner:PumpingPlanner", params, limits, 95.0, 0.05,
                   settings={"horizon": 2.0, "cycle": 1.0})
    assert isinstance(law, PumpingPlanner)
    s = law.settings
    # The names given go over the pumping defaults, the others stay theirs.
    assert (s.horizon, s.cycle) == (2.0, 1.0)
    assert (s.terminal, s.between, s.tension_floor, s.jit) == ("cycle", True, 1.0, False)
    assert (s.forecast, s.replan_wind, s.rest_weight) == ("trend", 0.1, 1e-2)
    assert law.cycle == 10


def test_the_rest_pull_moves_a_resting_plan_toward_the_cruise_line_and_a_wind_event_replans():
    params = KiteParams()
    setpoint = section6_setpoint(params)
    limits = ActuatorLimits(FULL_DELTA_RANGE, R_RANGE, l_range=(20.0, 200.0),
                            l_servo=SMALL_GENERATOR)
    # At rest with Q on the setpoint, 5° above the cruise bridle: a shorter line, Γ nearer the
    # zenith. Without the pull nothing moves it (measured: 0.15 mm in 1 s).
    delta = CRUISE_DELTA + math.radians(5.0)
    eq = useful_equilibrium(params, delta, 7.0)
    line = setpoint / math.sin(eq.gamma)
    law = Planner(params, limits, setpoint, 0.05,
                  PlannerParams(horizon=0.6, replan=0.5, jit=False, terminal="cycle", cycle=0.3,
                                rest_weight=1.0, replan_wind=0.1))
    cruise = setpoint / math.sin(useful_equilibrium(params, CRUISE_DELTA, 7.0).gamma)
    assert law.rest_line(7.0, line) == pytest.approx(cruise, rel=1e-12)
    assert cruise > line + 0.5
    # No rest point at 2 m/s: no pull (the measured line).
    assert law.rest_line(2.0, line) == line
    at_rest = Measurement(0.0, 7.0, eq.gamma, 0.0, eq.theta, 0.0, delta, eq.r, setpoint,
                          line_length=line)
    law.update(at_rest)
    _, nodes, _ = law.plan
    # The plan's end pays out toward the cruise bridle's line (measured: +4.6 cm in 0.6 s).
    assert nodes[8, -1] > line + 0.01
    # A reading 0.05 m/s off the plan's wind is flown on; 0.15 m/s replans at once, and the
    # next scheduled solve is a replan period after it (at 0.6 s, not 0.5 s).
    for k, wind in enumerate([7.05] + [6.85] * 10, start=1):
        law.update(dataclasses.replace(at_rest, t=0.05 * k, wind=wind))
    assert [s["t"] for s in law.solves] == pytest.approx([0.0, 0.1])
    assert law.solves[-1]["wind"] == 6.85
