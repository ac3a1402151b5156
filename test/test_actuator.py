"""The bridle motor (kite_ros.actuator): servo response, limits, and the kinematics RK4 gets."""

from __future__ import annotations

import math

import numpy as np
import pytest

from kite_ros.actuator import (
    BridleMotor,
    MotorParams,
    ReelParams,
    Servo,
    bridle_samples,
    servo_samples,
)
from kite_ros.model import Bridle, KiteParams, rk4_step, simulate, useful_equilibrium
from kite_ros.model.scalar_math import SCALAR

DT = 0.01


def run(motor: BridleMotor, seconds: float, dt: float = DT) -> np.ndarray:
    """(t, δ, δ̇, δ̈) at the start, middle and end of every step."""
    rows = []
    for i in range(int(round(seconds / dt))):
        for s, bridle in zip((0.0, 0.5, 1.0), motor.step(dt, 1.0)):
            rows.append(((i + s) * dt, bridle.delta, bridle.delta_rate, bridle.delta_accel))
    return np.array(rows)


def test_step_response_of_the_unlimited_servo_matches_the_second_order_system():
    # Limits far away: the zero-order-hold servo is the continuous one within a few per cent.
    params = MotorParams(natural_frequency=10.0, damping=0.5, rate_limit=100.0,
                         accel_limit=1e4, delta_min=0.1, delta_max=3.0)
    motor = BridleMotor(params, 1.0)
    motor.set_command(1.1)
    t, delta, _, _ = run(motor, 3.0, dt=0.001).T
    wd = 10.0 * math.sqrt(1 - 0.25)
    exact = 1.1 - 0.1 * np.exp(-5.0 * t) * (np.cos(wd * t) + 5.0 / wd * np.sin(wd * t))
    np.testing.assert_allclose(delta, exact, atol=0.1 * 0.01)
    overshoot = (delta.max() - 1.1) / 0.1
    assert overshoot == pytest.approx(math.exp(-math.pi * 0.5 / math.sqrt(0.75)), rel=0.05)
    assert delta[-1] == pytest.approx(1.1, abs=1e-6)


def test_rate_and_acceleration_limits_hold():
    params = MotorParams(rate_limit=math.radians(60), accel_limit=math.radians(600))
    motor = BridleMotor(params, math.radians(55))
    motor.set_command(math.radians(38.5))
    t, delta, rate, accel = run(motor, 2.0).T
    assert np.max(np.abs(rate)) <= params.rate_limit * (1 + 1e-12)
    assert np.max(np.abs(accel)) <= params.accel_limit * (1 + 1e-12)
    # It cruises at the speed limit: 16.5° at 60°/s takes a bit more than 0.275 s.
    assert np.min(rate) == pytest.approx(-params.rate_limit)
    reached = t_first(delta, lambda d: d <= math.radians(38.5) + 1e-3)
    assert 0.275 < t[reached] < 0.5
    assert delta[-1] == pytest.approx(math.radians(38.5), abs=1e-6)


def t_first(values: np.ndarray, condition) -> int:
    return int(np.flatnonzero([condition(v) for v in values])[0])


@pytest.mark.parametrize("damping", [0.2, 0.9])
def test_the_motor_never_passes_its_end_stops(damping):
    # A lightly damped servo commanded to its end stop would overshoot it; the braking
    # constraint stops it at the stop instead, without exceeding the acceleration limit.
    params = MotorParams(damping=damping, rate_limit=math.radians(200),
                         accel_limit=math.radians(1000), delta_min=math.radians(38.5),
                         delta_max=math.radians(55))
    motor = BridleMotor(params, math.radians(54))
    for command in (math.radians(10), math.radians(170), math.radians(38.5), math.radians(55)):
        motor.set_command(command)
        _, delta, rate, accel = run(motor, 1.5).T
        assert np.all(delta >= params.delta_min - 1e-12)
        assert np.all(delta <= params.delta_max + 1e-12)
        assert np.max(np.abs(accel)) <= params.accel_limit * (1 + 1e-9)
        assert np.max(np.abs(rate)) <= params.rate_limit * (1 + 1e-9)
        assert np.max(np.abs(rate[-150:])) < 1e-6  # at rest where it ends, no chatter on a stop
    assert motor.state.delta == pytest.approx(params.delta_max, abs=1e-4)


@pytest.mark.parametrize("damping", [0.05, 0.2])
def test_a_motor_driven_to_its_end_stop_brakes_no_earlier_than_it_must(damping):
    # Never passing a stop is half of the braking rule; the other half is that it brakes at
    # the last moment. Bang-bang over 50° at 60°/s and 600°/s² takes 50/60 + 0.1 = 0.933 s;
    # braking in whole held steps adds a few steps (measured: at rest on the stop at 0.98 s).
    # A rule that brakes a step early, or on a wrong braking distance, arrives after 1.1 s.
    params = MotorParams(natural_frequency=40.0, damping=damping, rate_limit=math.radians(60),
                         accel_limit=math.radians(600), delta_min=math.radians(20),
                         delta_max=math.radians(80))
    motor = BridleMotor(params, math.radians(30))
    motor.set_command(math.radians(170))
    t, delta, rate, _ = run(motor, 1.5).T
    at_rest = t_first(np.stack([delta, rate], axis=1),
                      lambda s: abs(s[0] - params.delta_max) < 1e-9 and abs(s[1]) < 1e-9)
    bang_bang = math.radians(50) / params.rate_limit + params.rate_limit / params.accel_limit
    assert bang_bang < t[at_rest] <= bang_bang + 0.1
    assert np.all(delta <= params.delta_max + 1e-12)


def test_samples_within_a_step_are_consistent_kinematics():
    motor = BridleMotor(MotorParams(), math.radians(50))
    motor.set_command(math.radians(60))
    motor.step(DT, 1.0)
    b0, bm, b1 = motor.step(DT, 1.0)
    # Still accelerating (at the speed limit the acceleration is 0 and the parabola's
    # quadratic term would go unchecked): the term is 0.5·DT²·ä ≈ 9e-5 rad here.
    assert b0.delta_accel == bm.delta_accel == b1.delta_accel == MotorParams().accel_limit
    assert bm.delta_rate == pytest.approx(b0.delta_rate + 0.5 * DT * b0.delta_accel,
                                          rel=0, abs=1e-12)
    assert bm.delta == pytest.approx(
        b0.delta + 0.5 * DT * b0.delta_rate + 0.125 * DT**2 * b0.delta_accel, rel=0, abs=1e-12)
    assert b1.delta == pytest.approx(
        b0.delta + DT * b0.delta_rate + 0.5 * DT**2 * b0.delta_accel, rel=0, abs=1e-12)
    assert motor.state.delta == b1.delta and motor.state.rate == b1.delta_rate
    assert (b0.r, b0.r_rate, b0.r_accel) == (1.0, 0.0, 0.0)


def test_a_motor_at_rest_on_its_command_drives_the_kite_like_a_fixed_bridle():
    kite = KiteParams()
    delta = math.radians(55)
    motor = BridleMotor(MotorParams(), delta)
    x = tuple(useful_equilibrium(kite, delta, 6.5).state)
    for _ in range(300):
        x = rk4_step(kite, x, DT, motor.step(DT, kite.r), (6.5, 6.5, 6.5))
    reference = simulate(kite, 3.0, delta, 6.5, dt=DT).x[-1]
    np.testing.assert_allclose(x, reference, rtol=0, atol=1e-12)


def test_moving_bridle_reaches_the_new_equilibrium():
    # A slow δ change through the motor moves the kite to the equilibrium of the new angle.
    kite = KiteParams()
    motor = BridleMotor(MotorParams(rate_limit=math.radians(5)), math.radians(55))
    x = tuple(useful_equilibrium(kite, math.radians(55), 7.0).state)
    motor.set_command(math.radians(45))
    for _ in range(int(150 / DT)):
        x = rk4_step(kite, x, DT, motor.step(DT, kite.r), (7.0, 7.0, 7.0))
    target = useful_equilibrium(kite, math.radians(45), 7.0)
    assert motor.state.delta == pytest.approx(math.radians(45), abs=1e-9)
    assert x[0] == pytest.approx(target.gamma, abs=math.radians(0.1))
    assert x[2] == pytest.approx(target.theta, abs=math.radians(0.1))


@pytest.mark.parametrize(("changes", "name"), [
    ({"natural_frequency": 0.0}, "natural_frequency"),
    ({"damping": math.nan}, "damping"),
    ({"rate_limit": -1.0}, "rate_limit"),
    ({"accel_limit": math.inf}, "accel_limit"),
    ({"delta_min": 1.0, "delta_max": 0.5}, "range"),
    ({"delta_max": 3.5}, "range"),
    ({"delta_min": 0.5, "delta_max": 0.5}, "range"),  # an empty range is no range
    ({"delta_max": math.pi}, "range"),  # δ = 180° folds the bridle back on the plate
    ({"damping": True}, "damping"),
])
def test_bad_parameters_are_refused(changes, name):
    with pytest.raises(ValueError, match=name):
        MotorParams(**changes)


def test_step_length_is_checked_against_the_bandwidth():
    params = MotorParams(natural_frequency=25.0)
    params.check_step(0.02)
    # The message gives the product and the largest ω_n the step allows: 25·0.05 = 1.25, 0.5/0.05.
    with pytest.raises(ValueError, match=r"natural_frequency·dt = 1\.25 exceeds 0\.5.*"
                                         r"natural_frequency ≤ 10 rad/s at dt = 0\.05 s"):
        params.check_step(0.05)
    with pytest.raises(ValueError, match="positive"):
        params.check_step(0.0)


def test_command_must_be_finite_and_is_clamped_to_the_range():
    params = MotorParams()
    motor = BridleMotor(params, math.radians(50))
    with pytest.raises(ValueError, match="finite"):
        motor.set_command(math.nan)
    motor.set_command(3.0)
    run(motor, 3.0)
    assert motor.state.delta == pytest.approx(params.delta_max, abs=1e-6)
    assert isinstance(motor.step(DT, 1.0)[0], Bridle)


def test_a_command_past_the_end_stop_moves_the_motor_as_one_on_the_stop():
    # The clamp acts on the command itself, not only at the stops: the approach is the same.
    params = MotorParams(rate_limit=math.radians(600.0), accel_limit=math.radians(1.0e5))
    past, on = BridleMotor(params, math.radians(60)), BridleMotor(params, math.radians(60))
    past.set_command(params.delta_max + 0.5)
    on.set_command(params.delta_max)
    steps = [(past.advance(DT), on.advance(DT)) for _ in range(100)]
    assert all(a == b for a, b in steps)
    assert on.position == pytest.approx(params.delta_max, abs=1e-4)


# --- the bridle-length reel: the same servo on r --------------------------------------------

def run_reel(reel: Servo, seconds: float, dt: float = DT) -> np.ndarray:
    """(t, r, ṙ, r̈) at the start, middle and end of every step."""
    rows = []
    for i in range(int(round(seconds / dt))):
        for s, (r, rate, accel) in zip((0.0, 0.5, 1.0), reel.advance(dt)):
            rows.append(((i + s) * dt, r, rate, accel))
    return np.array(rows)


def test_reel_defaults_are_a_small_bridle_reel():
    params = ReelParams()
    assert (params.r_min, params.r_max) == (0.7, 1.3) and params.range == (0.7, 1.3)
    assert params.rate_limit == 0.5 and 10.0 <= params.natural_frequency <= 20.0
    params.check_step(0.01)  # the simulator's physics step


def test_reel_rate_and_acceleration_limits_hold_and_it_reaches_the_command():
    params = ReelParams()
    reel = Servo(params, 1.0)
    reel.set_command(1.25)
    t, r, rate, accel = run_reel(reel, 2.0).T
    assert np.max(np.abs(rate)) <= params.rate_limit * (1 + 1e-12)
    assert np.max(np.abs(accel)) <= params.accel_limit * (1 + 1e-12)
    assert np.max(rate) == pytest.approx(params.rate_limit)  # 0.25 m at 0.5 m/s: it cruises
    assert 0.5 < t[t_first(r, lambda v: v >= 1.25 - 1e-3)] < 0.8
    assert r[-1] == pytest.approx(1.25, abs=1e-6)


@pytest.mark.parametrize("damping", [0.2, 0.9])
def test_the_reel_never_leaves_its_range(damping):
    params = ReelParams(damping=damping, rate_limit=2.0, accel_limit=20.0)
    reel = Servo(params, 1.2)
    for command in (5.0, -3.0, 1.3, 0.7):
        reel.set_command(command)
        _, r, rate, _ = run_reel(reel, 2.0).T
        assert np.all((r >= params.r_min - 1e-12) & (r <= params.r_max + 1e-12))
        assert np.max(np.abs(rate)) <= params.rate_limit * (1 + 1e-9)
    assert reel.position == pytest.approx(params.r_min, abs=1e-4)


def test_delta_and_r_samples_make_one_bridle_per_instant():
    motor, reel = BridleMotor(MotorParams(), math.radians(50)), Servo(ReelParams(), 1.0)
    motor.set_command(math.radians(52))
    reel.set_command(1.1)
    b0, bm, b1 = bridle_samples(motor.advance(DT), reel.advance(DT))
    assert (b0.delta, b0.r) == (math.radians(50), 1.0)
    assert bm.r_rate == pytest.approx(0.5 * DT * b0.r_accel) and b1.r_accel == b0.r_accel > 0
    assert b1.delta_rate > 0 and (b1.delta, b1.r) == (motor.position, reel.position)


@pytest.mark.parametrize(("changes", "name"), [
    ({"r_min": 1.3, "r_max": 0.7}, "reel range"),
    ({"r_min": 1.0, "r_max": 1.0}, "reel range"),
    ({"r_min": -0.1}, "r_min"),
    ({"rate_limit": 0.0}, "rate_limit"),
])
def test_bad_reel_parameters_are_refused(changes, name):
    with pytest.raises(ValueError, match=name):
        ReelParams(**changes)


def test_reel_command_must_be_finite():
    with pytest.raises(ValueError, match="bridle length command must be finite"):
        Servo(ReelParams(), 1.0).set_command(math.inf)


@pytest.mark.parametrize("params", [MotorParams(), ReelParams(),
                                    ReelParams(r_min=0.999, r_max=1.001)],
                         ids=["motor", "reel", "narrow_reel"])
def test_the_servo_on_floats_is_its_step_on_arrays_bit_for_bit(params):
    # Servo.advance runs servo_samples traced into straight-line code; the batch flights run
    # it on arrays. Both must be the same operations: random states, near and on the stops,
    # at and past the speed limit, commands beyond the range; the narrow reel's range is
    # shorter than one braking distance (the bounds still do not cross: see
    # test_bounds_that_cross_by_rounding_split_the_difference).
    rng = np.random.default_rng(3)
    lo, hi = params.range
    n = 2000
    position = np.concatenate([rng.uniform(lo, hi, n - 4), [lo, hi, lo, hi]])
    rate = np.concatenate([rng.normal(0.0, 1.5 * params.rate_limit, n - 4),
                           [0.0, 0.0, -params.rate_limit, params.rate_limit]])
    command = rng.uniform(lo - 0.3, hi + 0.3, n)
    arrays = servo_samples(params, position, rate, command, 0.01)
    branches = set()
    for j in range(n):
        servo = Servo(params, position[j])
        servo.rate, servo.command = float(rate[j]), float(command[j])
        traced = servo.advance(0.01)
        plain = servo_samples(params, float(position[j]), float(rate[j]), float(command[j]),
                              0.01, SCALAR)
        expected = tuple(tuple(float(v[j]) for v in sample) for sample in arrays)
        assert traced == plain == expected, j
        assert (servo.position, servo.rate) == expected[2][:2]
        accel = traced[0][2]
        branches.add("limited" if abs(accel) == params.accel_limit else "free")
    assert branches == {"limited", "free"}


def test_bounds_that_cross_by_rounding_split_the_difference():
    # In exact arithmetic the two end stops' bounds never cross: stopping within the step
    # (a = −v/dt) keeps both invariants, so lower ≤ −v/dt ≤ upper. Rounded, on a range one
    # float wide (r_max the float after r_min), they can: the servo then takes their midpoint.
    # Moving up from r_min at 3.1 such widths a step, with a stiff reel, the two bounds are
    # ±1.4e-11 m/s² and cross; each written out from _stoppable_accel's docstring (braking
    # at a_max, then a last step of −v'/dt; the larger root of its quadratic).
    lo = 2.0
    hi = math.nextafter(lo, 3.0)
    params = ReelParams(accel_limit=1e5, r_min=lo, r_max=hi)
    a, dt = params.accel_limit, DT
    position, rate = lo, 3.1 * (hi - lo) / DT

    def bound(room, v):
        if 0.5 * v * dt > room:
            return max(-v / dt, -a)
        qa, qb = dt * dt / (2.0 * a), dt * dt + v * dt / a
        qc = 1.5 * v * dt + v * v / (2.0 * a) - room
        return max((-qb + math.sqrt(max(qb * qb - 4.0 * qa * qc, 0.0))) / (2.0 * qa), -a)

    upper, lower = bound(hi - position, rate), -bound(position - lo, -rate)
    assert lower > upper and upper == pytest.approx(-1.3767e-11, rel=1e-4)
    assert lower == pytest.approx(-1.3553e-11, rel=1e-4)
    accel = 0.5 * (lower + upper)
    expected = tuple((position + rate * s + 0.5 * accel * s * s, rate + accel * s, accel)
                     for s in (0.0, 0.5 * dt, dt))
    assert servo_samples(params, position, rate, hi, dt, SCALAR) == expected
    arrays = servo_samples(params, np.array([position]), np.array([rate]), np.array([hi]), dt)
    assert tuple(tuple(float(v[0]) for v in sample) for sample in arrays) == expected
    servo = Servo(params, position)
    servo.rate, servo.command = rate, hi
    assert servo.advance(dt) == expected
