"""The NMPC law: its symbolic model is the model, its sign, its limits, its fallback, its loop."""

from __future__ import annotations

import dataclasses
import math

import casadi
import numpy as np
import pytest
from scipy.linalg import solve_discrete_are

from kite_ros.aero import FlatPlateAero, LinearAero, TabulatedAero
from kite_ros.control import ActuatorLimits, Measurement, fly, make_law
from kite_ros.control.fly import DelayedSensors, fly_on, true_measurement
from kite_ros.control.nmpc import _BUILT, Nmpc, NmpcParams, _dare
from kite_ros.model import (
    Bridle,
    KiteParams,
    lowest_wind_for_line_angle,
    state_derivative,
    useful_equilibrium,
)
from kite_ros.model.casadi_math import CASADI

PERIOD = 0.05
TABLE = TabulatedAero(alpha=np.radians([-90.0, 0.0, 10.0, 20.0, 30.0, 90.0]),
                      cn=[-1.2, 0.0, 0.45, 0.9, 1.2, 1.2],
                      xcop_over_c=[0.5, 0.2, 0.28, 0.36, 0.45, 0.5])


@pytest.mark.parametrize("aero", [FlatPlateAero(), LinearAero(), TABLE],
                         ids=["flat_plate", "linear", "tabulated"])
def test_casadi_evaluation_is_the_numpy_model(aero):
    params = KiteParams(aero=aero)
    x, b, w = casadi.SX.sym("x", 4), casadi.SX.sym("b", 6), casadi.SX.sym("w")
    symbolic = state_derivative(params, [x[i] for i in range(4)],
                                Bridle(*[b[i] for i in range(6)]), w, CASADI)
    f = casadi.Function("f", [x, b, w], [casadi.vertcat(*symbolic)])
    rng = np.random.default_rng(8)
    for _ in range(200):
        # States across attached and stalled flow, bridles moving in δ and r.
        state = rng.uniform([0.2, -0.3, -0.6, -2.0], [1.5, 0.3, 0.9, 2.0])
        bridle = rng.uniform([0.4, 0.6, -1.0, -20.0, -0.5, -5.0], [1.4, 1.4, 1.0, 20.0, 0.5, 5.0])
        wind = rng.uniform(3.0, 12.0)
        expected = np.array(state_derivative(params, state, Bridle(*bridle), wind))
        got = np.asarray(f(state, bridle, wind)).ravel()
        np.testing.assert_allclose(got, expected, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("delta, wind, r_range", [(55.0, 7.0, (0.7, 1.3)), (67.0, 6.5, None)],
                         ids=["gust_r_free", "hopf_band_r_fixed"])
def test_terminal_riccati_is_scipys(delta, wind, r_range):
    # The law's own doubling solver against scipy's QZ one, on the transcription's
    # linearisation at the operating points of the gust (r free) and of the Hopf band, where
    # the pendulum mode is unstable (largest |eigenvalue| of A just above 1).
    params = KiteParams()
    eq = useful_equilibrium(params, math.radians(delta), wind)
    setpoint = params.l * math.sin(eq.gamma)
    # (No solve: the prediction model is not compiled.)
    law = Nmpc(params, ActuatorLimits((math.radians(20.0), math.radians(80.0)), r_range),
               setpoint, PERIOD, NmpcParams(compiled=False))
    z_ref, u_ref, at = law._operating_point(wind, params.r, math.radians(delta), eq.theta)
    assert at == wind
    _, a, b = (np.asarray(m) for m in law._node_linearised(z_ref, u_ref, wind, params.r))
    weight = np.asarray(law._state_weight(z_ref, setpoint))
    q = weight.T @ weight
    expected = solve_discrete_are(a, b, q, law._move_weight)
    got = _dare(a, b, q, law._move_weight)
    assert np.abs(got - expected).max() < 1e-8 * np.abs(expected).max()


def _law(limits, **settings):
    params = KiteParams()
    eq = useful_equilibrium(params, math.radians(55.0), 7.0)
    setpoint = params.l * math.sin(eq.gamma)
    return params, eq, Nmpc(params, limits, setpoint, PERIOD, NmpcParams(**settings))


def _measurement(params, eq, delta, wind, gamma_offset=0.0):
    gamma = eq.gamma + gamma_offset
    return Measurement(0.0, wind, gamma, 0.0, eq.theta, 0.0, delta, params.r,
                       params.l * math.sin(gamma))


def test_wind_up_moves_delta_down():
    limits = ActuatorLimits((math.radians(20.0), math.radians(80.0)))
    # A cold start: more SQP steps than a warm-started period needs.
    params, eq, law = _law(limits, max_iterations=10)
    delta = math.radians(55.0)
    calm = law.update(_measurement(params, eq, delta, 7.0))
    law.reset(_measurement(params, eq, delta, 7.0))
    gust = law.update(_measurement(params, eq, delta, 7.1))
    assert calm.status == gust.status == "solved"
    # At the equilibrium the law holds δ; in more wind it lowers δ (the open-loop law's sign).
    assert abs(calm.delta - delta) < math.radians(0.05)
    assert gust.delta < delta - math.radians(0.02)
    assert not (calm.saturated or gust.saturated)


def test_laws_of_one_configuration_share_their_functions_and_fly_alike_on_their_own_buffers():
    # A law built like one before takes that one's functions and bounds (not its buffers or
    # state): interleaved, two such laws give the commands of a law built alone, bit for bit.
    limits = ActuatorLimits((math.radians(20.0), math.radians(80.0)))
    params, eq, first = _law(limits, max_iterations=10)
    _, _, second = _law(limits, max_iterations=10)
    assert second._newton_of_plan is first._newton_of_plan and second._lbx is first._lbx
    assert second._newton is not first._newton and second._solve_qp is not first._solve_qp
    assert not second._lbx.flags.writeable
    _BUILT.clear()
    _, _, alone = _law(limits, max_iterations=10)
    assert alone._newton_of_plan is not first._newton_of_plan
    delta = math.radians(55.0)
    for wind in (7.0, 7.1, 7.05):
        got = [dataclasses.replace(law.update(_measurement(params, eq, delta, wind)),
                                   solve_time=0.0) for law in (first, second, alone)]
        assert got[0] == got[1] == got[2]


def test_saturation_is_flagged_at_the_limit():
    # 7.5 m/s needs δ ≈ 38° at r = 1 m; a motor stopped at 54° cannot follow.
    limits = ActuatorLimits((math.radians(54.0), math.radians(55.0)))
    params, eq, law = _law(limits)
    command = law.update(_measurement(params, eq, math.radians(55.0), 7.5))
    assert command.delta == pytest.approx(math.radians(54.0), abs=1e-6)
    assert command.delta_saturated and not command.r_saturated


def test_a_failed_solve_falls_back_and_says_so():
    # δ at its upper stop and still moving up at the servo's full rate: within one period the
    # acceleration limit cannot stop it (π/3 rad/s needs 21 rad/s² over 50 ms and the motor
    # would still overshoot), so no plan keeps δ in range and the QP is infeasible.
    limits = ActuatorLimits((math.radians(20.0), math.radians(80.0)))
    params, eq, law = _law(limits)
    delta = math.radians(80.0)
    overshooting = dataclasses.replace(_measurement(params, eq, delta, 7.0),
                                       delta_rate=limits.delta_servo.rate_limit)
    first = law.update(overshooting)
    assert first.status == "fallback_hold"
    assert first.solver_status.startswith("error")
    assert first.delta == delta
    second = law.update(overshooting)
    assert second.status == "fallback_plan"


def test_below_the_lowest_wind_that_holds_q_it_flies_the_edge_and_flags_it():
    # The section-6 setpoint is held from 6.943 m/s up (lowest_wind_for_line_angle); a noisy
    # anemometer at that edge reads less half the time. Like a gain schedule at its table's edge
    # the law takes the edge's operating point and says so, instead of raising every period.
    limits = ActuatorLimits((math.radians(20.0), math.radians(80.0)))
    params, eq, law = _law(limits, max_iterations=10)
    delta = math.radians(55.0)
    edge, _ = lowest_wind_for_line_angle(params, eq.gamma)
    assert 6.9 < edge < 7.0
    held = law.update(_measurement(params, eq, delta, 7.0))
    assert not held.off_table
    for wind in (edge * 1.0005, 6.8, 5.0):
        law.reset(_measurement(params, eq, delta, wind))
        lull = law.update(_measurement(params, eq, delta, wind))
        assert lull.status in ("solved", "iteration_limit")
        assert lull.off_table == (wind < edge)
        assert limits.delta_range[0] <= lull.delta <= limits.delta_range[1]
        if wind > 6.0:
            # A little less wind than the setpoint needs: the bridle goes up, toward more lift
            # (in 5 m/s the kite falls whatever δ does, and the plan's first move is down).
            assert lull.delta > delta + math.radians(1.0)


def test_told_the_sensors_lag_it_solves_from_the_state_now():
    # Readings 0.2 s old (DelayedSensors) while the kite swings back from 2° off; told the lag,
    # the law rolls each reading forward over the four commands sent since. The simulator's true
    # state at each control instant is the reference: the rolled state must be ten times nearer
    # to it than the reading is (measured: 130× in Γ, 18× in Γ̇, 24× in θ, 29× in θ̇; the rest
    # is the model's servo against the plant's).
    params = KiteParams()
    eq = useful_equilibrium(params, math.radians(55.0), 7.0)
    limits = ActuatorLimits((math.radians(20.0), math.radians(80.0)))
    law = Nmpc(params, limits, params.l * math.sin(eq.gamma), PERIOD, NmpcParams(sensor_lag=0.2))
    delayed = DelayedSensors(0.2)
    truth, readings, solved_from = {}, {}, {}

    def sensors(sim, wind):
        truth[round(sim.t, 6)] = true_measurement(sim, wind)
        reading = delayed(sim, wind)
        readings[round(sim.t, 6)] = reading
        return reading

    initial_node = law._initial_node
    law._initial_node = lambda m: solved_from.setdefault(round(m.t, 6), initial_node(m))
    x0 = np.array([eq.gamma + math.radians(2.0), 0.0, eq.theta, 0.0])
    fly_on(params, params, law, 7.0, 2.0, setpoint=law.setpoint, delta0=math.radians(55.0),
           x0=x0, sensors=sensors)
    rolled, stale = [], []
    for t, z in solved_from.items():
        if t < 0.2 + 1e-9:
            continue  # the reset's guess: the bridle held before the flight
        now, reading = truth[t], readings[t]
        state = np.array([now.gamma, now.gamma_rate, now.theta, now.theta_rate])
        rolled.append(np.abs(z[:4] - state))
        stale.append(np.abs(np.array([reading.gamma, reading.gamma_rate, reading.theta,
                                      reading.theta_rate]) - state))
    rolled, stale = np.array(rolled).max(axis=0), np.array(stale).max(axis=0)
    print(f"\n|rolled - true| max {rolled}, |reading - true| max {stale}")
    assert len(solved_from) >= 40
    assert np.all(rolled < 0.1 * stale)
    with pytest.raises(ValueError, match="sensor_lag"):
        Nmpc(params, limits, law.setpoint, PERIOD, NmpcParams(sensor_lag=-0.1))


def test_registered_and_rejects_bad_input():
    limits = ActuatorLimits((math.radians(20.0), math.radians(80.0)))
    params = KiteParams()
    law = make_law("nmpc", params, limits, 90.0, PERIOD)
    assert isinstance(law, Nmpc)
    eq = useful_equilibrium(params, math.radians(55.0), 7.0)
    with pytest.raises(ValueError, match="non-finite"):
        law.update(_measurement(params, eq, math.nan, 7.0))
    with pytest.raises(ValueError, match="horizon"):
        Nmpc(params, limits, 90.0, PERIOD, NmpcParams(horizon=0.05))


def test_holds_the_hopf_band_better_than_open_loop():
    # W0 = 6.5 m/s, δ = 67°: the pendulum mode grows at about +0.008 1/s, so the open-loop
    # kite keeps swinging on its ~29 s period (measured: 0.43° at most over 14-20 s; the 1°
    # start also excites the pitch mode, which decays). The 300 s target (RMS of Γ < 0.1°)
    # needs a decay from 1° with a time constant of at most 6 s, which leaves 0.1° at 14 s;
    # the bound is twice that.
    params = KiteParams()
    delta, wind = math.radians(67.0), 6.5
    eq = useful_equilibrium(params, delta, wind)
    x0 = eq.state.copy()
    x0[0] += math.radians(1.0)
    # The default weights: the same law flies scenario 1's gust (altitude_scale 0.08 m meets
    # both; the earlier 0.2 m needed climb_scale 0.2 here, which let the gust peak reach 22 cm).
    nmpc = Nmpc(params, ActuatorLimits((math.radians(20.0), math.radians(80.0))),
                params.l * math.sin(eq.gamma), PERIOD)
    errors, flights = {}, {}
    for name, law in (("open_loop", "open_loop"), ("nmpc", nmpc)):
        flight = flights[name] = fly(params, law, wind, 20.0, delta0=delta, x0=x0)
        late = flight.t > 14.0
        errors[name] = float(np.degrees(np.abs(flight.x[late, 0] - eq.gamma)).max())
    assert errors["open_loop"] > 0.4, errors
    assert errors["nmpc"] < 0.2, errors
    assert errors["nmpc"] < 0.5 * errors["open_loop"], errors
    # It holds *this* equilibrium, in the band: Q has a second one at this wind, δ = 51.3°,
    # θ = 8.71°, stable, which a reference following the measured pitch led the plan to
    # (δ 51.5° at 20 s). Here δ never goes halfway from the band's lower edge (60.7° at
    # 6.5 m/s; the 1° start takes it briefly to 59.95°) to that trim, and ends on the band's
    # δ = 67° and pitch 12.83° (measured 0.04°).
    flight = flights["nmpc"]
    assert np.degrees(flight.delta.min()) > 0.5 * (60.7 + 51.3)
    assert abs(math.degrees(flight.delta[-1] - delta)) < 0.5
    assert abs(math.degrees(flight.x[-1, 2] - eq.theta)) < 0.5


def test_without_a_compiler_the_model_is_interpreted(monkeypatch, caplog):
    # $CC names a compiler that does not exist: the law says so and solves as before, with
    # CasADi's virtual machine instead of the compiled model.
    monkeypatch.setenv("CC", "/nonexistent/cc")
    # A memo of its own: the law is built here (a law of a configuration built before takes
    # that one's functions, and says nothing again).
    monkeypatch.setattr("kite_ros.control.nmpc._BUILT", {})
    limits = ActuatorLimits((math.radians(20.0), math.radians(80.0)))
    with caplog.at_level("WARNING", logger="kite_ros.control.nmpc"):
        params, eq, law = _law(limits, max_iterations=10)
    assert "no C compiler" in caplog.text
    command = law.update(_measurement(params, eq, math.radians(55.0), 7.1))
    assert command.status == "solved"
    assert command.delta < math.radians(55.0)


def test_holds_q_with_r_free_without_swinging_along_the_valley():
    # The bench's gust ranges at a constant 7 m/s, from the equilibrium at δ = 55° (on the
    # stop), r = 1 m. The pairs (δ, r) that hold Q form a valley; an operating point that
    # followed the measured δ along it made a limit cycle (δ 45–55°, r 0.74–1.0 m, Q off by
    # up to 3.7 cm within 16 s). Held: Q within 1 cm and the bridle still once settled.
    params = KiteParams()
    delta_range, r_range = (math.radians(38.5), math.radians(55.0)), (0.7, 1.3)
    eq = useful_equilibrium(params, delta_range[1], 7.0)
    setpoint = params.l * math.sin(eq.gamma)
    law = Nmpc(params, ActuatorLimits(delta_range, r_range), setpoint, PERIOD)
    flight = fly(params, law, 7.0, 16.0, setpoint=setpoint, delta0=delta_range[1],
                 delta_range=delta_range, r_range=r_range)
    late = flight.t > 8.0
    assert np.abs(flight.error[late]).max() < 0.01
    assert np.ptp(flight.delta[late]) < math.radians(1.0)


def _winch_law(**settings):
    # The winch study's start: the cruise bridle δ = 30° at 7 m/s, on the line that puts Q on
    # the section-6 setpoint.
    params = KiteParams()
    setpoint = params.l * math.sin(useful_equilibrium(params, math.radians(55.0), 7.0).gamma)
    eq = useful_equilibrium(params, math.radians(30.0), 7.0)
    kite = dataclasses.replace(params, l=setpoint / math.sin(eq.gamma))
    limits = ActuatorLimits((math.radians(20.0), math.radians(80.0)), l_range=(10.0, 150.0))
    return kite, eq, Nmpc(kite, limits, setpoint, PERIOD, NmpcParams(**settings))


def test_with_the_winch_it_holds_the_trim_and_its_operating_point_is_the_cruise_line():
    kite, eq, law = _winch_law(max_iterations=10)
    delta = math.radians(30.0)
    trim = Measurement(0.0, 7.0, eq.gamma, 0.0, eq.theta, 0.0, delta, kite.r, law.setpoint,
                       line_length=kite.l)
    command = law.update(trim)
    assert command.status == "solved"
    # On the trim the law holds the line and the bridle.
    assert command.line_length == pytest.approx(kite.l, abs=1e-3)
    assert abs(command.delta - delta) < math.radians(0.05)
    assert not command.saturated
    # In 10 m/s the kite at the cruise bridle flies higher on the line: the operating point is
    # the shorter line that puts Q back on the setpoint (eqs. 23-24 do not depend on l).
    z_ref, u_ref, at = law._operating_point(10.0, kite.r, delta, eq.theta)
    high = useful_equilibrium(kite, delta, 10.0)
    assert at == 10.0
    assert z_ref[0] == pytest.approx(high.gamma, abs=1e-6)
    assert u_ref[-1] == pytest.approx(law.setpoint / math.sin(high.gamma), rel=1e-6)
    assert u_ref[-1] < kite.l - 5.0
    # A measured line outside the winch's range is clamped into it, never infeasible.
    z0 = law._initial_node(dataclasses.replace(trim, line_length=200.0))
    assert z0[-2] == 150.0
    # Without the winch's range the law leaves the line alone.
    params, eq55, plain = _law(ActuatorLimits((math.radians(20.0), math.radians(80.0))))
    assert plain.update(_measurement(params, eq55, math.radians(55.0), 7.0)).line_length is None


def test_the_newton_data_are_the_derivatives_of_the_plans_cost():
    # The cost's gradient and exact Hessian in the commands, assembled from one node's stage
    # cost mapped over the horizon, the moves and terminal cost, and the adjoints and
    # curvature of the rollout, against central differences of the cost alone. The tension
    # floor above the trim's tension (2.3 N) makes its margin active, and smooth, at every node.
    kite, eq, law = _winch_law(tension_floor=5.0, compiled=False)
    calls = []
    newton = law._newton
    law._newton = lambda *arguments: calls.append(arguments) or newton(*arguments)
    law.update(Measurement(0.0, 7.5, eq.gamma - 0.02, 0.01, eq.theta, 0.0, math.radians(30.0),
                           kite.r, law.setpoint, line_length=kite.l))
    z0, commands, p = calls[0]
    value, hessian, gradient = newton(z0, commands, p)[:3]
    assert law._cost_value(z0, commands, p)[0].item() == pytest.approx(value.item(), rel=1e-12)
    flat = commands.T.ravel()
    n, nu = commands.shape[1], commands.shape[0]
    # Steps of 1e-5 rad in δ and 1e-4 m in the line: their truncation error is far below the
    # tolerances, their rounding too.
    steps = np.tile([1e-5, 1e-4], n)
    fd_gradient, fd_hessian = np.empty(flat.size), np.empty((flat.size, flat.size))
    for j, h in enumerate(steps):
        ends = []
        for sign in (1.0, -1.0):
            moved = flat.copy()
            moved[j] += sign * h
            ends.append(moved.reshape(n, nu).T)
        fd_gradient[j] = (law._cost_value(z0, ends[0], p)[0].item()
                          - law._cost_value(z0, ends[1], p)[0].item()) / (2.0 * h)
        fd_hessian[:, j] = (newton(z0, ends[0], p)[2].ravel()
                            - newton(z0, ends[1], p)[2].ravel()) / (2.0 * h)
    scale = np.abs(gradient).max()
    assert np.abs(fd_gradient - gradient.ravel()).max() < 1e-6 * scale
    assert np.abs(fd_hessian - hessian).max() < 1e-5 * np.abs(hessian).max()
    assert np.abs(hessian - hessian.T).max() < 1e-9 * np.abs(hessian).max()
