"""kite_ros.control.fly: the closed loop on the simulated kite and motors (pure, no ROS)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from kite_ros.analysis.gust import PAPER_DELTA_RANGE, gust_response
from kite_ros.control import PHYSICS_DT, ActuatorLimits, Command, fly, open_loop_delta
from kite_ros.control.open_loop import OpenLoop
from kite_ros.model import KiteParams, useful_equilibrium
from kite_ros.wind import section6_gust

PARAMS = KiteParams()
DELTA_55 = math.radians(55)
START = useful_equilibrium(PARAMS, DELTA_55, 7.0)
SETPOINT = PARAMS.l * math.sin(START.gamma)


class CalmOnly(OpenLoop):
    """The open loop, refusing to answer above 7.2 m/s (as a law without a solution would)."""

    def update(self, measurement):
        if measurement.wind > 7.2:
            raise ValueError(f"no answer at {measurement.wind:.3f} m/s")
        return super().update(measurement)


class Drop:
    """Commands δ = 20°: a kite thrown up the line in a strong wind goes past the zenith."""

    setpoint = 0.0

    def reset(self, measurement):
        pass

    def update(self, measurement):
        return Command(math.radians(20), measurement.r)


def test_open_loop_through_the_paper_gust_matches_todays_result():
    flight = fly(PARAMS, "open_loop", section6_gust(), 120.0, delta_range=PAPER_DELTA_RANGE)
    assert flight.setpoint[0] == pytest.approx(SETPOINT, abs=1e-9)
    # The law wants 37.7° at 7.5 m/s, is held at 38.5° and says so; Q settles 0.07 m high, on
    # the equilibrium of 38.5° at 7.5 m/s.
    wanted = open_loop_delta(PARAMS, SETPOINT, 7.5)
    assert math.degrees(wanted.delta) == pytest.approx(37.7, abs=0.05)
    assert flight.delta[-1] == pytest.approx(PAPER_DELTA_RANGE[0], abs=1e-9)
    assert flight.saturated[-1] and not flight.saturated[0]
    on_stop = useful_equilibrium(PARAMS, PAPER_DELTA_RANGE[0], 7.5)
    assert flight.altitude_q[-1] == pytest.approx(PARAMS.l * math.sin(on_stop.gamma), abs=2e-3)
    assert flight.error[-1] == pytest.approx(0.07, abs=0.005)
    # and the whole run is the analysis's (a perfect motor following the law's spline): the
    # servo's lag of ~0.07 s while δ falls at 3.4°/s is worth about 2 cm of Q in the ramp.
    reference = gust_response(PARAMS, True, delta_range=PAPER_DELTA_RANGE, t_final=120.0)
    q = np.interp(flight.t, reference.trajectory.t, reference.line_altitude)
    assert np.max(np.abs(flight.altitude_q - q)) < 0.03
    assert abs(flight.altitude_q[-1] - q[-1]) < 1e-3
    assert flight.events == []


@pytest.fixture(scope="module")
def lqr_with_reel():
    """lqr through the section-6 gust, δ in the paper's range, r free: read by two tests."""
    return fly(PARAMS, "lqr", section6_gust(), 60.0, delta_range=PAPER_DELTA_RANGE,
               r_range=(0.7, 1.3))


def test_results_are_sampled_at_every_physics_step_with_commands_held(lqr_with_reel):
    flight = lqr_with_reel
    m = round(60.0 / PHYSICS_DT) + 1
    assert flight.t.shape == (m,) and flight.x.shape == (m, 4)
    for name in ("delta", "r", "delta_command", "r_command", "wind", "altitude_q", "setpoint",
                 "saturated"):
        assert getattr(flight, name).shape == (m,), name
    np.testing.assert_allclose(np.diff(flight.t), PHYSICS_DT, rtol=1e-9)
    # 20 Hz: the command changes only at the start of a period of 5 steps
    changes = np.flatnonzero(np.diff(flight.delta_command) != 0) + 1
    assert changes.size > 10 and np.all(changes % 5 == 0)
    np.testing.assert_allclose(flight.altitude_q, PARAMS.l * np.sin(flight.x[:, 0]))
    assert flight.saturated.dtype == bool


def test_defaults_start_and_hold_at_the_equilibrium_of_delta0():
    flight = fly(PARAMS, "open_loop", 7.0, 5.0)
    np.testing.assert_allclose(flight.x[0], START.state, atol=0)
    np.testing.assert_allclose(flight.error, 0.0, atol=1e-9)
    np.testing.assert_allclose(flight.delta, DELTA_55, atol=1e-12)
    assert np.all(flight.r == PARAMS.r)


@pytest.mark.parametrize("law", ["open_loop", "pid", "lqr"])
def test_without_r_range_r_stays_at_the_kite_bridle_length(law):
    flight = fly(PARAMS, law, section6_gust(), 40.0, delta_range=PAPER_DELTA_RANGE)
    assert np.all(flight.r == PARAMS.r)


def test_with_r_range_the_reel_moves_r_within_its_range(lqr_with_reel):
    flight = lqr_with_reel
    assert flight.r.max() > PARAMS.r + 0.05 and np.all((flight.r >= 0.7) & (flight.r <= 1.3))


def test_a_law_that_raises_keeps_its_last_command_and_says_so():
    law = CalmOnly(PARAMS, ActuatorLimits(PAPER_DELTA_RANGE), SETPOINT, 0.05)
    flight = fly(PARAMS, law, section6_gust(), 45.0, delta_range=PAPER_DELTA_RANGE)
    kinds = [e.kind for e in flight.events]
    assert kinds == ["law_error"]
    failed = flight.events[0]
    assert 32.0 < failed.t < 32.1 and "no answer" in failed.message
    after = flight.t >= failed.t
    held = flight.delta_command[after]
    assert np.all(held == held[0]) and held[0] < DELTA_55  # the command it last gave


def test_a_law_that_recovers_is_recorded_too():
    def dip(t):
        return 7.0 + 0.4 * math.exp(-(((t - 5.0) / 1.5) ** 2))

    law = CalmOnly(PARAMS, ActuatorLimits(PAPER_DELTA_RANGE), SETPOINT, 0.05)
    flight = fly(PARAMS, law, dip, 12.0, delta_range=PAPER_DELTA_RANGE)
    assert [e.kind for e in flight.events] == ["law_error", "law_recovered"]


def test_the_flight_ends_where_the_simulation_freezes():
    flight = fly(PARAMS, Drop(), 12.0, 30.0, setpoint=SETPOINT,
                 x0=np.array([math.radians(85), 0.3, 0.1, 0.0]))
    # the line goes slack on the way up (reported); the flight ends at the zenith
    assert [e.kind for e in flight.events if not e.kind.startswith("line_")] == ["frozen"]
    assert flight.events[-1].message == "zenith"
    assert {"line_slack", "line_taut"} >= {e.kind for e in flight.events[:-1]}
    assert flight.t[-1] < 30.0 and flight.t.size == flight.x.shape[0]
    assert np.all(flight.x[:, 0] < math.pi / 2)
    assert flight.setpoint[-1] == SETPOINT  # fly sets an instance's setpoint


@pytest.mark.parametrize(("kwargs", "match"), [
    ({"rate_hz": 30.0}, "whole number of physics steps"),
    ({"rate_hz": 0.0}, "rate_hz"),
    ({"delta0": math.radians(85), "x0": START.state, "setpoint": SETPOINT},
     "outside the motor's range"),
    ({"r_range": (1.1, 1.3)}, "outside the reel's range"),
    ({"setpoint": 150.0}, "setpoint"),
    ({"law": "nope"}, "unknown control law 'nope'"),
    ({"law": object()}, "must be a name"),
    ({"wind": 2.0}, "no unstalled equilibrium"),
    ({"t_final": -1.0}, "t_final"),
])
def test_bad_arguments_are_refused(kwargs, match):
    args = {"law": "open_loop", "wind": 7.0, "t_final": 1.0, **kwargs}
    law, wind, t_final = args.pop("law"), args.pop("wind"), args.pop("t_final")
    with pytest.raises(ValueError, match=match):
        fly(PARAMS, law, wind, t_final, **args)
