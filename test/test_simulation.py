"""KiteSimulation (kite_ros.simulation): the pure core of the simulator node."""

from __future__ import annotations

import math

import numpy as np
import pytest

from kite_ros.actuator import BridleMotor, MotorParams, ReelParams, Servo, bridle_samples
from kite_ros.model import KiteParams, line_tension, rk4_step, simulate, useful_equilibrium
from kite_ros.model.dynamics import Bridle
from kite_ros.simulation import KiteSimulation

KITE = KiteParams()
MOTOR = MotorParams()
DELTA = math.radians(55)


def test_starts_at_the_equilibrium_and_matches_the_model_with_a_still_motor():
    sim = KiteSimulation(KITE, MOTOR, 0.01, DELTA, 6.5)
    eq = useful_equilibrium(KITE, DELTA, 6.5)
    np.testing.assert_allclose(sim.state, eq.state, atol=0)
    snap = sim.snapshot()
    assert snap.altitude == pytest.approx(eq.altitude, abs=1e-12)
    assert snap.alpha == pytest.approx(eq.theta, abs=1e-12)
    assert snap.tension == pytest.approx(line_tension(KITE, eq.state, Bridle(DELTA, 1.0), 6.5))
    assert snap.flags() == {"stalled": False, "past_zenith": False, "on_ground": False,
                            "line_slack": False}
    # A gust through advance() is the model's fixed-step path with the same wind.
    sim.advance(200, 7.5)
    reference = simulate(KITE, 2.0, DELTA, 7.5, x0=eq.state, dt=0.01).x[-1]
    np.testing.assert_allclose(sim.state, reference, rtol=0, atol=1e-12)
    assert sim.t == pytest.approx(2.0)


@pytest.mark.parametrize(("state", "wind", "reason"), [
    ((math.radians(85), 0.3, 0.1, 0.0), 12.0, "zenith"),
    ((math.radians(10), 0.0, 0.2, 0.0), 0.0, "ground"),
])
def test_terminal_events_freeze_the_last_valid_state(state, wind, reason):
    sim = KiteSimulation(KITE, MOTOR, 0.01, DELTA, wind, state)
    for _ in range(2000):
        before = sim.state
        sim.advance(1, wind)
        if sim.frozen:
            break
    assert sim.frozen == reason
    assert sim.state == before  # the step that crossed is not taken
    assert before[0] < math.pi / 2
    t = sim.t
    sim.advance(10, wind)
    assert sim.state == before and sim.t == pytest.approx(t + 0.1)  # time goes on
    snap = sim.snapshot()
    assert snap.past_zenith == (reason == "zenith") and snap.on_ground == (reason == "ground")
    assert all(math.isfinite(v) for v in (snap.alpha, snap.tension, snap.altitude))
    sim.restart()
    assert sim.frozen is None and sim.t == pytest.approx(t + 0.1) and sim.state == tuple(state)
    sim.advance(1, wind)
    assert sim.state != tuple(state) and sim.t == pytest.approx(t + 0.11)  # flying again
    sim.reset()
    assert sim.frozen is None and sim.t == 0.0 and sim.state == tuple(state)


def test_stall_and_slack_line_are_reported_not_hidden():
    # Pitched far up at rest in a strong wind: past stall; thrown down the line: slack.
    stalled = KiteSimulation(KITE, MOTOR, 0.01, DELTA, 10.0, (0.8, 0.0, 0.9, 0.0)).snapshot()
    assert stalled.stalled and stalled.frozen is None
    slack = KiteSimulation(KITE, MOTOR, 0.01, DELTA, 0.5, (0.5, 0.0, 0.0, 0.0)).snapshot()
    assert slack.tension < 0 and slack.line_slack


@pytest.mark.parametrize(("kwargs", "match"), [
    ({"delta": math.radians(10)}, "outside the motor's range"),
    ({"wind": 2.0}, "no unstalled equilibrium"),
    ({"state": (math.nan, 0, 0, 0)}, "finite"),
    ({"state": (math.radians(95), 0, 0, 0)}, "line angle"),
    ({"dt": 0.05}, "natural_frequency"),
])
def test_bad_initial_conditions_are_refused(kwargs, match):
    args = {"dt": 0.01, "delta": DELTA, "wind": 7.0, "state": None, **kwargs}
    with pytest.raises(ValueError, match=match):
        KiteSimulation(KITE, MOTOR, args["dt"], args["delta"], args["wind"], args["state"])


# --- the r motor ----------------------------------------------------------------------------

def test_without_a_reel_r_is_the_kites_and_a_still_reel_changes_nothing():
    plain = KiteSimulation(KITE, MOTOR, 0.01, DELTA, 7.0)
    reeled = KiteSimulation(KITE, MOTOR, 0.01, DELTA, 7.0, reel=ReelParams())
    assert plain.reel is None and reeled.reel is not None
    for sim in (plain, reeled):
        sim.advance(300, 7.5)
    assert reeled.state == plain.state  # bit for bit
    snap = reeled.snapshot()
    assert (snap.r, snap.r_rate) == (KITE.r, 0.0) == (plain.snapshot().r, plain.snapshot().r_rate)


def test_a_commanded_r_moves_the_kite_to_the_equilibrium_of_the_new_bridle():
    sim = KiteSimulation(KITE, MOTOR, 0.01, DELTA, 7.0, reel=ReelParams())
    assert sim.reel is not None
    sim.reel.set_command(1.1)
    sim.advance(20, 7.0)
    moving = sim.snapshot()
    assert 1.0 < moving.r < 1.1 and moving.r_rate > 0
    sim.advance(30000, 7.0)
    target = useful_equilibrium(KITE, DELTA, 7.0, 1.1)
    assert sim.snapshot().r == pytest.approx(1.1, abs=1e-9)
    assert sim.state[0] == pytest.approx(target.gamma, abs=math.radians(0.05))
    assert sim.state[2] == pytest.approx(target.theta, abs=math.radians(0.05))
    assert target.gamma < useful_equilibrium(KITE, DELTA, 7.0).gamma  # a longer bridle flies lower


def test_the_reel_motion_reaches_the_model_as_r_rate_and_r_accel():
    # The simulation's steps are rk4_step with the two servos' samples: ṙ, r̈ included.
    sim = KiteSimulation(KITE, MOTOR, 0.01, DELTA, 7.0, reel=ReelParams())
    assert sim.reel is not None
    sim.reel.set_command(1.3)
    motor, reel = BridleMotor(MOTOR, DELTA), Servo(ReelParams(), KITE.r)
    reel.set_command(1.3)
    x = sim.state
    rheonomic = 0.0
    for _ in range(100):
        bridles = bridle_samples(motor.advance(0.01), reel.advance(0.01))
        rheonomic = max(rheonomic, abs(bridles[1].r_accel))
        x = rk4_step(KITE, x, 0.01, bridles, (7.0, 7.0, 7.0))
        sim.advance(1, 7.0)
    assert sim.state == tuple(float(v) for v in x) and rheonomic > 1.0
    # and leaving ṙ, r̈ out gives another flight: the terms matter
    y = KiteSimulation(KITE, MOTOR, 0.01, DELTA, 7.0).state
    reel = Servo(ReelParams(), KITE.r)
    reel.set_command(1.3)
    for _ in range(100):
        r = [s[0] for s in reel.advance(0.01)]
        y = rk4_step(KITE, y, 0.01, tuple(Bridle(DELTA, v) for v in r), (7.0, 7.0, 7.0))
    assert abs(y[2] - sim.state[2]) > 1e-4


def test_a_reel_that_cannot_hold_the_kites_bridle_length_is_refused():
    with pytest.raises(ValueError, match="outside the reel's range"):
        KiteSimulation(KITE, MOTOR, 0.01, DELTA, 7.0, reel=ReelParams(r_min=1.1, r_max=1.3))
    with pytest.raises(ValueError, match="natural_frequency"):
        KiteSimulation(KITE, MOTOR, 0.01, DELTA, 7.0, reel=ReelParams(natural_frequency=80.0))


def _long_way(sim: KiteSimulation, steps: int, wind: float) -> None:
    """``advance`` as the fleet takes its steps: begin_step, rk4_step, end_step."""
    sim.wind = float(wind)
    for _ in range(steps):
        bridles = sim.begin_step()
        if bridles is not None:
            sim.end_step(rk4_step(sim.params, sim.state, sim.dt, bridles, (wind,) * 3), bridles)


def _everything(sim: KiteSimulation) -> tuple:
    servos = [s for s in (sim.motor, sim.reel, sim.winch) if s is not None]
    return (sim.steps, sim.state, sim.bridle, sim.frozen, sim.winch_energy,
            [(s.position, s.rate, s.command) for s in servos], sim.snapshot())


@pytest.mark.parametrize("servos", ["motor", "reel", "winch", "reel and winch"])
@pytest.mark.parametrize("start", [None, "zenith", "ground"])
def test_advance_is_the_begin_and_end_steps_bit_for_bit(servos, start):
    """``advance`` takes a step in one traced kernel: the same floats as the two halves."""
    from kite_ros.winch import SMALL_GENERATOR

    kwargs = {"reel": ReelParams() if "reel" in servos else None,
              "winch": SMALL_GENERATOR if "winch" in servos else None}
    state, wind = {None: (None, 7.0), "zenith": ((math.radians(85), 0.3, 0.1, 0.0), 12.0),
                   "ground": ((math.radians(10), 0.0, 0.2, 0.0), 0.5)}[start]
    fast, slow = (KiteSimulation(KITE, MOTOR, 0.01, DELTA, wind, state, **kwargs)
                  for _ in range(2))
    assert fast._step_kernel() is not None
    for k, (steps, w) in enumerate([(1, wind), (7, wind + 0.4), (40, wind - 0.3)] * 8):
        for sim in (fast, slow):
            sim.motor.set_command(math.radians(30 + 40 * (k % 2)))
            if sim.reel is not None:
                sim.reel.set_command(0.8 + 0.4 * (k % 2))
            if sim.winch is not None:
                sim.winch.set_command(95.0 + 10.0 * (k % 2))
        fast.advance(steps, w)
        _long_way(slow, steps, w)
        assert _everything(fast) == _everything(slow), (k, fast.frozen)
    assert fast.frozen == start


def test_a_step_the_kernel_cannot_take_is_taken_the_long_way(monkeypatch):
    """A kernel that raises (a math domain error, say) changes nothing: the step is the model's."""
    import kite_ros.simulation as simulation

    def refusing(*args):
        raise ValueError("math domain error")

    monkeypatch.setattr(simulation, "_physics_step", lambda *args: refusing)
    sim, reference = (KiteSimulation(KITE, MOTOR, 0.01, DELTA, 7.0) for _ in range(2))
    sim.motor.set_command(math.radians(40))
    reference.motor.set_command(math.radians(40))
    sim.advance(20, 7.3)
    _long_way(reference, 20, 7.3)
    assert _everything(sim) == _everything(reference)
    assert sim.state != KiteSimulation(KITE, MOTOR, 0.01, DELTA, 7.0).state
