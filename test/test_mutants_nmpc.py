"""kite_ros.control.nmpc against the survivors of its mutation run (docs/mutation-testing.md).

Pure and fast: the helpers against their formulas, the compiled model's cache, the law's small
pieces on a law built without a compiler; the prediction step, the cost, its derivatives and
the constraints against the same written out in numpy on the model's own functions.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import time
from functools import partial

import casadi
import numpy as np
import pytest
from scipy.linalg import solve_discrete_are

from kite_ros.analysis.winch_study import FULL_DELTA_RANGE, R_RANGE, section6_setpoint
from kite_ros.control import ActuatorLimits, Measurement
from kite_ros.control.nmpc import (
    Nmpc,
    NmpcParams,
    _cache_dir,
    _compiled,
    _convexified,
    _dare,
    _InPlace,
    _inside,
    _nearest_root,
)
from kite_ros.model import (
    Bridle,
    KiteParams,
    airflow,
    line_angle,
    line_tension,
    pitch_balance,
    state_derivative,
    useful_equilibrium,
)
from kite_ros.winch import HAND_WINCH

PERIOD = 0.05
DELTA_RANGE = (math.radians(20.0), math.radians(80.0))


def test_inside_clamps_to_the_bounds_narrowed_by_a_tenth_at_each_end():
    assert [_inside(v, (2.0, 4.0)) for v in (1.0, 2.0, 2.5, 3.9, 9.0)] == pytest.approx(
        [2.2, 2.2, 2.5, 3.8, 3.8], abs=1e-15)
    assert _inside(-5.0, (-10.0, 0.0)) == -5.0


def test_dare_is_scipys_and_refuses_a_system_it_cannot_stabilise():
    rng = np.random.default_rng(3)
    a = rng.normal(size=(4, 4))
    b = rng.normal(size=(4, 2))
    q = np.diag([1.0, 2.0, 0.5, 3.0])
    r = np.diag([0.7, 1.3])
    expected = solve_discrete_are(a, b, q, r)
    np.testing.assert_allclose(_dare(a, b, q, r), expected, rtol=1e-9, atol=1e-9)
    # An unstable mode no input reaches: the recursion grows past any float. It once passed
    # the convergence test there (inf <= 1e-13 · inf) and returned P = inf.
    for a, b in (([[2.0]], [[0.0]]), ([[2.0, 0.0], [0.0, 0.5]], [[0.0], [1.0]])):
        with pytest.raises(ValueError) as caught:
            _dare(np.array(a), np.array(b), np.eye(len(a)), np.array([[1.0]]))
        assert str(caught.value) == ("NMPC: the Riccati equation of the terminal cost did "
                                     "not converge (operating point not stabilisable)")


def test_convexified_clips_the_eigenvalues_to_1e_8_of_the_largest_or_of_one():
    rotation = np.array([[math.cos(0.3), -math.sin(0.3)], [math.sin(0.3), math.cos(0.3)]])
    for eigenvalues, clipped in (([4.0, -1.0], [4e-8, 4.0]), ([0.5, -2.0], [1e-8, 0.5]),
                                 ([3.0, 2.0], [2.0, 3.0])):
        hessian = rotation @ np.diag(eigenvalues) @ rotation.T
        got = _convexified(hessian)
        np.testing.assert_allclose(np.linalg.eigvalsh(got), clipped, rtol=1e-6, atol=0.0)
        np.testing.assert_allclose(got, got.T, rtol=0.0, atol=1e-15)


def test_nearest_root_takes_the_root_nearest_or_none():
    assert _nearest_root(np.cos, (0.0, 10.0), 5.0) == pytest.approx(1.5 * math.pi, abs=1e-10)
    assert _nearest_root(np.cos, (0.0, 10.0), 7.0) == pytest.approx(2.5 * math.pi, abs=1e-10)
    assert _nearest_root(np.cos, (0.0, 10.0), -3.0) == pytest.approx(0.5 * math.pi, abs=1e-10)
    assert _nearest_root(np.cos, (2.0, 4.0), 3.0) is None
    assert _nearest_root(lambda v: v - 9.99, (0.0, 10.0), 0.0) == pytest.approx(9.99, abs=1e-10)


def test_the_cache_is_under_xdg_cache_home_else_the_home_cache(monkeypatch, tmp_path):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    assert _cache_dir() == tmp_path / "kite_ros" / "nmpc"
    monkeypatch.setenv("XDG_CACHE_HOME", "")
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    assert _cache_dir() == tmp_path / "home" / ".cache" / "kite_ros" / "nmpc"


def _square() -> casadi.Function:
    x = casadi.SX.sym("x")
    return casadi.Function("square", [x], [x * x + 1.0])


def test_compiled_builds_once_into_the_cache_and_loads_it(monkeypatch, tmp_path):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    monkeypatch.delenv("CC", raising=False)
    (loaded,) = _compiled([_square()], "mut_square")
    assert loaded.name() == "square" and float(loaded(3.0)) == 10.0
    directory = tmp_path / "kite_ros" / "nmpc"
    (library,) = directory.iterdir()  # the build directory is gone
    assert library.name.startswith("mut_square_") and library.suffix == ".so"
    assert len(library.stem) == len("mut_square_") + 16
    built = library.stat().st_mtime_ns
    (again,) = _compiled([_square()], "mut_square")
    assert float(again(-2.0)) == 5.0 and library.stat().st_mtime_ns == built


def test_compiled_falls_back_to_the_function_without_a_compiler_or_when_it_fails(
        monkeypatch, tmp_path, caplog):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    square = _square()
    monkeypatch.setenv("CC", "/nonexistent/cc")
    with caplog.at_level(logging.WARNING, logger="kite_ros.control.nmpc"):
        assert _compiled([square], "mut_square") == [square]
    assert caplog.messages == ["NMPC: no C compiler (gcc or $CC) found; the prediction model "
                               "is interpreted, not compiled (slower)"]
    caplog.clear()
    monkeypatch.setenv("CC", "false")  # a "compiler" that fails
    with caplog.at_level(logging.WARNING, logger="kite_ros.control.nmpc"):
        assert _compiled([square], "mut_square") == [square]
    (message,) = caplog.messages
    assert message.startswith("NMPC: compiling the prediction model failed (Command ")
    assert message.endswith("; it is interpreted instead (slower)")
    assert list((tmp_path / "kite_ros" / "nmpc").iterdir()) == []


def _matrix_function() -> casadi.Function:
    a, x, c = casadi.SX.sym("a", 2, 3), casadi.SX.sym("x", 3), casadi.SX.sym("c")
    return casadi.Function("f", [a, x, c], [casadi.mtimes(a, x) + c, a.T * c, casadi.sum1(x)],
                           ["a", "x", "c"], ["y", "at", "s"])


def test_in_place_gives_the_functions_outputs_bit_for_bit_as_dense_arrays():
    f = _matrix_function()
    a, x, c = np.arange(6.0).reshape(2, 3) / 7.0, np.array([0.3, -1.1, 2.5]), 1.9
    expected = [np.asarray(out) for out in f(a, x, c)]
    got = _InPlace(f)(a, x, c)
    assert [g.shape for g in got] == [(2, 1), (3, 2), (1, 1)]
    for g, e in zip(got, expected, strict=True):
        assert g.flags.c_contiguous and np.array_equal(g, e)
    again = _InPlace(f)
    first = again(a, x, c)
    first[0][:] = 0.0  # a copy: the next call is not changed by it
    assert np.array_equal(again(a, x, c)[0], expected[0])
    # Inputs by name, in the order given; the others are zero.
    only = _InPlace(f, ("c", "a"))
    for g, e in zip(only(c, a), f(a, np.zeros(3), c), strict=True):
        assert np.array_equal(g, np.asarray(e))
    with pytest.raises(ValueError):  # one argument too many
        only(c, a, x)


def test_in_place_refuses_a_sparse_input_or_output():
    x = casadi.SX.sym("x", casadi.Sparsity.diag(2))
    y = casadi.SX.sym("y", 2)
    with pytest.raises(ValueError) as caught:
        _InPlace(casadi.Function("g", [x], [casadi.sum2(x)]))
    assert str(caught.value) == "g: input 0 is not dense"
    sparse_out = casadi.Function("h", [y], [casadi.diag(y)])
    with pytest.raises(ValueError) as caught:
        _InPlace(sparse_out)
    assert str(caught.value) == "h: output 0 is not dense"


# --- the law's small pieces, on laws built without a compiler ----------------------------------

def _winch_law(**settings) -> tuple[KiteParams, Nmpc]:
    params = KiteParams()
    limits = ActuatorLimits(FULL_DELTA_RANGE, R_RANGE, l_range=(HAND_WINCH.l_min, HAND_WINCH.l_max),
                            l_servo=HAND_WINCH)
    return params, Nmpc(params, limits, section6_setpoint(params), PERIOD,
                        NmpcParams(compiled=False, **settings))


def _at(params: KiteParams, delta_deg: float, wind: float, **fields) -> Measurement:
    eq = useful_equilibrium(params, math.radians(delta_deg), wind)
    values = {"t": 0.0, "wind": wind, "gamma": eq.gamma, "gamma_rate": 0.0, "theta": eq.theta,
              "theta_rate": 0.0, "delta": math.radians(delta_deg), "r": params.r,
              "altitude_q": params.l * math.sin(eq.gamma), **fields}
    return Measurement(**values)


def _plain_law(**settings) -> Nmpc:
    params = KiteParams()
    setpoint = params.l * math.sin(useful_equilibrium(params, math.radians(55.0), 7.0).gamma)
    return Nmpc(params, ActuatorLimits(DELTA_RANGE), setpoint, PERIOD,
                NmpcParams(compiled=False, **settings))


def test_the_applied_commands_are_delta_then_r_then_the_line_the_kites_without_one():
    params, law = _winch_law()
    m = _at(params, 30.0, 7.0, r=1.05, line_length=101.5)
    assert law._applied(m).tolist() == [math.radians(30.0), 1.05, 101.5]
    unmeasured = dataclasses.replace(m, line_length=None)
    assert law._applied(unmeasured).tolist() == [math.radians(30.0), 1.05, params.l]
    plain = Nmpc(params, ActuatorLimits(DELTA_RANGE), law.setpoint, PERIOD,
                 NmpcParams(compiled=False))
    assert plain._applied(m).tolist() == [math.radians(30.0)]


def test_each_intervals_wind_is_the_trend_at_its_middle_bounded_by_the_trend_horizon():
    law = _plain_law(horizon=0.2, tail_intervals=3, tail_interval=0.5, wind_trend_window=1.0,
                     wind_trend_horizon=1.0)
    # Four periods of 0.05 s, then three of 0.5 s: middles 0.025 … 0.175 s, 0.45, 0.95, 1.45 s.
    middles = [0.025, 0.075, 0.125, 0.175, 0.45, 0.95, 1.0]
    nu = 1
    p = np.zeros(4 + nu + 2)
    p[0], p[2 + nu], p[3 + nu] = 7.0, 1.1, 0.4  # W0 (m/s), r (m), Ẇ (m/s²)
    winds, r_fixed = law._interval_winds(p)
    assert r_fixed == 1.1
    np.testing.assert_allclose(winds, [7.0 + 0.4 * t for t in middles], rtol=0.0, atol=1e-12)


def test_after_a_reset_the_first_move_is_costed_from_the_reset_bridle():
    # On the trim, the move cost alone pulls the first command off it, towards the last
    # command; after a reset that is the bridle measured at the reset.
    params = KiteParams()
    eq = useful_equilibrium(params, math.radians(55.0), 7.0)
    setpoint = params.l * math.sin(eq.gamma)
    commands = {}
    for reset_deg in (50.0, 55.0, 60.0):
        law = Nmpc(params, ActuatorLimits(DELTA_RANGE, (0.7, 1.3)), setpoint, PERIOD,
                   NmpcParams(compiled=False, max_iterations=10))
        law.reset(_at(params, reset_deg, 7.0))
        command = law.update(_at(params, 55.0, 7.0))
        assert command.status == "solved" and 0.7 <= command.r <= 1.3
        commands[reset_deg] = math.degrees(command.delta)
    assert commands[55.0] == pytest.approx(55.0, abs=1e-6)
    assert commands[50.0] < 54.0 and commands[60.0] > 56.0


def test_three_readings_make_a_trend_and_none_are_kept_without_a_window():
    params = KiteParams()
    setpoint = params.l * math.sin(useful_equilibrium(params, math.radians(55.0), 7.0).gamma)
    law = Nmpc(params, ActuatorLimits(DELTA_RANGE), setpoint, PERIOD,
               NmpcParams(compiled=False, wind_trend_window=1.0))
    slopes = [law._wind_trend(0.05 * k, 7.0 + 0.3 * 0.05 * k) for k in range(4)]
    assert slopes[:2] == [0.0, 0.0]
    assert slopes[2:] == pytest.approx([0.3, 0.3], abs=1e-9)
    none = Nmpc(params, ActuatorLimits(DELTA_RANGE), setpoint, PERIOD,
                NmpcParams(compiled=False))
    assert [none._wind_trend(0.05 * k, 7.0 + 0.1 * k) for k in range(5)] == [0.0] * 5


def test_the_law_refuses_each_setting_it_cannot_run_by_its_bound_and_message():
    tail = ("tail_intervals must be >= 0 and tail_interval a whole number of control periods of "
            "0.05 s, got {}, {}")
    trend = ("wind_trend_window, wind_trend_limit and wind_trend_horizon must be finite and "
             ">= 0")
    for settings, message in (
            ({"sensor_lag": -0.01}, "sensor_lag must be finite and >= 0 s, got -0.01"),
            ({"sensor_lag": math.nan}, "sensor_lag must be finite and >= 0 s, got nan"),
            ({"sensor_lag": math.inf}, "sensor_lag must be finite and >= 0 s, got inf"),
            ({"horizon": 0.074}, "the horizon (0.074 s) must span at least two control periods "
                                 "of 0.05 s"),
            ({"tail_intervals": -1}, tail.format(-1, 0.25)),
            ({"tail_intervals": 2, "tail_interval": 0.0}, tail.format(2, 0.0)),
            ({"tail_intervals": 2, "tail_interval": 0.07}, tail.format(2, 0.07)),
            ({"tail_intervals": 2, "tail_interval": math.inf}, tail.format(2, math.inf)),
            ({"wind_trend_window": -1.0}, trend), ({"wind_trend_limit": -0.5}, trend),
            ({"wind_trend_horizon": -2.0}, trend), ({"wind_trend_window": math.inf}, trend),
            ({"wind_trend_limit": math.nan}, trend)):
        with pytest.raises(ValueError) as caught:
            _plain_law(**settings)
        assert str(caught.value) == message, settings
    # At the bounds: taken.
    law = _plain_law(horizon=0.1, tail_intervals=1, tail_interval=0.05, wind_trend_window=0.0,
                     wind_trend_limit=0.0, wind_trend_horizon=0.0, sensor_lag=0.0)
    assert (law.fine_intervals, law.intervals) == (2, 3)
    assert not (law.moves_r or law.moves_l)


def test_the_trend_is_fitted_over_the_window_alone():
    # A 1 s window at 20 Hz holds 21 readings: a kink 21 readings back leaves the slope exact.
    law = _plain_law(wind_trend_window=1.0, wind_trend_limit=5.0)
    winds = [7.0] * 9 + [7.0 + 0.3 * 0.05 * k for k in range(1, 21)]
    slopes = [law._wind_trend(0.05 * k, w) for k, w in enumerate(winds)]
    assert slopes[-1] == pytest.approx(0.3, abs=1e-12)
    assert abs(slopes[-2] - 0.3) > 1e-3  # one reading of the flat part still in the window


def test_nearest_root_resolves_two_roots_a_five_hundredth_of_the_bracket_apart():
    def pair(v):
        return (v - 5.0) * (v - 5.02)

    assert _nearest_root(pair, (0.0, 10.0), 6.0) == pytest.approx(5.02, abs=1e-10)
    assert _nearest_root(pair, (0.0, 10.0), 4.0) == pytest.approx(5.0, abs=1e-10)


def test_dare_of_no_state_weight_on_a_stable_system_is_zero_and_scales_with_the_weights():
    a = np.array([[0.5, 0.2], [0.0, 0.8]])
    b = np.array([[0.0], [1.0]])
    r = np.array([[1.0]])
    assert np.array_equal(_dare(a, b, np.zeros((2, 2)), r), np.zeros((2, 2)))
    for scale in (1e-6, 1.0, 1e6):  # a relative convergence test: any scale converges
        q, rs = scale * np.diag([1.0, 2.0]), scale * r
        np.testing.assert_allclose(_dare(a, b, q, rs), solve_discrete_are(a, b, q, rs),
                                   rtol=1e-10, atol=0.0)


def test_the_initial_node_is_the_measured_state_within_the_servos_ranges_and_rates():
    params, law = _winch_law()
    servos = law._servos()
    (d_lo, _), (_, r_hi), (l_lo, l_hi) = (bounds for _, bounds in servos)
    d_rate, r_rate, l_rate = (servo.rate_limit for servo, _ in servos)
    inside = _at(params, 30.0, 7.0, r=1.05, line_length=101.5, delta_rate=0.1 * d_rate,
                 r_rate=-0.1 * r_rate, line_rate=0.2 * l_rate)
    expected = [inside.gamma, 0.0, inside.theta, 0.0, math.radians(30.0), 0.1 * d_rate, 1.05,
                -0.1 * r_rate, 101.5, 0.2 * l_rate]
    assert law._initial_node(inside).tolist() == expected
    outside = dataclasses.replace(inside, delta=d_lo - 0.01, r=r_hi + 0.01, line_length=None,
                                  delta_rate=-2.0 * d_rate, r_rate=3.0 * r_rate,
                                  line_rate=-5.0 * l_rate)
    assert law._initial_node(outside).tolist() == [
        inside.gamma, 0.0, inside.theta, 0.0, d_lo, -d_rate, r_hi, r_rate,
        params.l, -l_rate]  # no line measured: the kite's (inside the winch's range)
    assert l_lo < params.l < l_hi


def test_the_line_search_cost_is_the_newton_cost_with_a_tail_too():
    # The line search's cost of the commands (its own rollout, the tail's coarse step after
    # the control periods) against the Newton function's, at the plan and off it.
    law = _plain_law(horizon=0.2, tail_intervals=2, tail_interval=0.25, max_iterations=1)
    params = law.params
    calls = []
    newton = law._newton
    law._newton = lambda *arguments: calls.append(arguments) or newton(*arguments)
    law.update(_at(params, 55.0, 7.2, gamma_rate=0.01))
    z0, commands, p = calls[0]
    rng = np.random.default_rng(5)
    for _ in range(3):
        moved = commands + rng.normal(scale=math.radians(1.0), size=commands.shape)
        value = newton(z0, moved, p)[0].item()
        assert law._cost_value(z0, moved, p)[0].item() == pytest.approx(value, rel=1e-12)


def test_holding_the_line_the_first_operating_point_keeps_the_line_measured():
    params, law = _winch_law(hold_line=True)
    theta = useful_equilibrium(params, math.radians(30.0), 7.0).theta
    for line in (101.0, 104.0):
        law._terminal_key = None  # as after a reset: the anchors are the measured ones
        node = law._terminal(7.0, params.r, math.radians(30.0), theta, line)[:law._nz]
        assert node[8] == pytest.approx(line, abs=1e-6)
        assert line * math.sin(node[0]) == pytest.approx(law.setpoint, abs=1e-6)
    # The next one (a new wind) keeps the operating point's line, not the kite's.
    node = law._terminal(7.05, params.r, math.radians(30.0), theta, 101.0)[:law._nz]
    assert node[8] == pytest.approx(104.0, abs=1e-6)
    # On a winch with r fixed too (the line's command is then the third of the node's pairs).
    limits = ActuatorLimits(FULL_DELTA_RANGE, l_range=(HAND_WINCH.l_min, HAND_WINCH.l_max),
                            l_servo=HAND_WINCH)
    fixed = Nmpc(params, limits, law.setpoint, PERIOD,
                 NmpcParams(compiled=False, hold_line=True))
    assert fixed._terminal(7.0, params.r, math.radians(30.0), theta, 102.0)[6] == pytest.approx(
        102.0, abs=1e-6)
    node = fixed._terminal(7.05, params.r, math.radians(30.0), theta, 101.0)[:fixed._nz]
    assert node[6] == pytest.approx(102.0, abs=1e-6)


def test_the_next_operating_point_starts_from_the_last_ones_pitch_not_the_kites():
    # In the Hopf band (δ = 67°, 6.5 m/s) Q has a second equilibrium at a lower pitch
    # (δ = 51.3°, θ = 8.71°): a kite swinging towards it must not take the reference there.
    params = KiteParams()
    eq = useful_equilibrium(params, math.radians(67.0), 6.5)
    law = Nmpc(params, ActuatorLimits(DELTA_RANGE), params.l * math.sin(eq.gamma), PERIOD,
               NmpcParams(compiled=False))
    first = law._terminal(6.5, params.r, math.radians(67.0), eq.theta, params.l)
    assert first[2] == pytest.approx(eq.theta, abs=1e-9)
    assert first[law._nz] == pytest.approx(math.radians(67.0), abs=1e-6)
    swung = law._terminal(6.51, params.r, math.radians(51.3), math.radians(8.71), params.l)
    assert abs(math.degrees(swung[2] - eq.theta)) < 0.5
    assert abs(math.degrees(swung[law._nz]) - 67.0) < 1.0


def test_the_operating_point_is_kept_while_its_inputs_stay_within_their_tolerances():
    params = KiteParams()
    eq = useful_equilibrium(params, math.radians(55.0), 7.0)
    law = Nmpc(params, ActuatorLimits(DELTA_RANGE), params.l * math.sin(eq.gamma), PERIOD,
               NmpcParams(compiled=False))
    first = law._terminal(7.0, params.r, math.radians(55.0), eq.theta, params.l).copy()
    kept = law._terminal(7.0 + 5e-4, params.r + 5e-5, math.radians(55.04), eq.theta, params.l)
    assert np.array_equal(kept, first)
    moved = law._terminal(7.0 + 2e-3, params.r, math.radians(55.0), eq.theta, params.l)
    assert not np.array_equal(moved, first)


def test_with_r_fixed_the_operating_point_is_at_the_measured_r():
    params = KiteParams()
    eq = useful_equilibrium(params, math.radians(55.0), 7.0)
    law = Nmpc(params, ActuatorLimits(DELTA_RANGE), params.l * math.sin(eq.gamma), PERIOD,
               NmpcParams(compiled=False))
    value = law._terminal(7.0, 1.1, math.radians(55.0), eq.theta, params.l)
    theta, delta = value[2], value[law._nz]
    assert pitch_balance(params, theta, delta, 7.0, 1.1) == pytest.approx(0.0, abs=1e-9)
    assert abs(pitch_balance(params, theta, delta, 7.0, params.r)) > 1e-3
    # With the winch too: the cruise bridle's pitch at the measured r.
    limits = ActuatorLimits(FULL_DELTA_RANGE, l_range=(HAND_WINCH.l_min, HAND_WINCH.l_max),
                            l_servo=HAND_WINCH)
    winch = Nmpc(params, limits, section6_setpoint(params), PERIOD, NmpcParams(compiled=False))
    value = winch._terminal(7.0, 1.1, math.radians(30.0), eq.theta, 102.0)
    theta, delta = value[2], value[winch._nz]
    assert delta == pytest.approx(math.radians(30.0), abs=1e-12)
    assert pitch_balance(params, theta, delta, 7.0, 1.1) == pytest.approx(0.0, abs=1e-9)


def test_the_terminal_factor_is_the_cholesky_factor_of_the_riccati_cost_to_go():
    params = KiteParams()
    eq = useful_equilibrium(params, math.radians(55.0), 7.0)
    law = Nmpc(params, ActuatorLimits(DELTA_RANGE, (0.7, 1.3)), params.l * math.sin(eq.gamma),
               PERIOD, NmpcParams(compiled=False))
    value = law._terminal(7.0, params.r, math.radians(55.0), eq.theta, params.l)
    nz, nu = law._nz, law._nu
    z_ref, u_ref = value[:nz], value[nz:nz + nu]
    _, a, b = (np.asarray(m) for m in law._node_linearised(z_ref, u_ref, 7.0, params.r))
    weight = np.asarray(law._state_weight(z_ref, law.setpoint))
    cost_to_go = _dare(a, b, weight.T @ weight, law._move_weight)
    expected = solve_discrete_are(a, b, weight.T @ weight, law._move_weight)
    assert np.abs(cost_to_go - expected).max() < 1e-8 * np.abs(expected).max()
    factor = value[nz + nu:].reshape((nz, nz), order="F")
    assert np.array_equal(factor, np.tril(factor))
    # F·Fᵀ = P + 1e-9·I, P as Cholesky reads it (its lower triangle), to the factorisation's
    # rounding (measured 3.7e-9; P's entries reach 3e8 here, so eps · |P| is 7e-8).
    lower = np.tril(cost_to_go)
    assert np.abs(factor @ factor.T - (lower + np.tril(lower, -1).T)).max() < 1e-6


def test_the_terminal_factor_is_defined_where_the_cost_to_go_weighs_no_state(monkeypatch):
    # A cost-to-go P that weighs no state at all (singular): the ridge keeps F·Fᵀ = P + 1e-9·I
    # positive definite, so its factor is √1e-9 · I (a ridge taken off would fail there).
    params = KiteParams()
    eq = useful_equilibrium(params, math.radians(55.0), 7.0)
    law = _plain_law()
    monkeypatch.setattr("kite_ros.control.nmpc._dare", lambda a, b, q, r: np.zeros_like(a))
    value = law._terminal(7.0, params.r, math.radians(55.0), eq.theta, params.l)
    nz, nu = law._nz, law._nu
    factor = value[nz + nu:].reshape((nz, nz), order="F")
    np.testing.assert_allclose(factor, math.sqrt(1e-9) * np.eye(nz), rtol=1e-12, atol=0.0)


def test_compiled_keys_the_library_by_the_flags_and_casadis_version_beside_other_models(
        monkeypatch, tmp_path):
    # Two models in one cache, a change of the flags, a change of CasADi: each its own file,
    # each built in the cache directory itself (renamed into place there).
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    monkeypatch.delenv("CC", raising=False)
    directory = tmp_path / "kite_ros" / "nmpc"
    monkeypatch.setattr("tempfile.tempdir", str(tmp_path / "not_a_directory"))
    x = casadi.SX.sym("x")
    (cube,) = _compiled([casadi.Function("cube", [x], [x * x * x])], "mut_cube")
    (square,) = _compiled([_square()], "mut_square")  # the directory exists already
    assert (float(cube(2.0)), float(square(2.0))) == (8.0, 5.0)
    names = {path.name for path in directory.iterdir()}
    assert len(names) == 2
    monkeypatch.setattr("kite_ros.control.nmpc._CFLAGS", ("-O2", "-shared", "-fPIC"))
    (again,) = _compiled([_square()], "mut_square")
    assert float(again(3.0)) == 10.0
    monkeypatch.setattr(casadi, "__version__", "0.0.0-mut")
    _compiled([_square()], "mut_square")
    assert len(list(directory.iterdir())) == 4


def test_compiled_warns_with_the_compilers_own_error_and_each_failure_as_it_was(
        monkeypatch, tmp_path, caplog):
    # A compiler that fails with bytes that are not UTF-8 on stderr: its words in the warning.
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    failing = tmp_path / "failing_cc"
    failing.write_bytes(b"#!/bin/sh\nprintf 'cc: bad \\377 flag' >&2\nexit 3\n")
    failing.chmod(0o755)
    monkeypatch.setenv("CC", str(failing))
    square = _square()
    with caplog.at_level(logging.WARNING, logger="kite_ros.control.nmpc"):
        assert _compiled([square], "mut_square") == [square]
    (message,) = caplog.messages
    assert message.endswith(" returned non-zero exit status 3. cc: bad \ufffd flag); it is "
                            "interpreted instead (slower)")
    # A cache that cannot be made (its parent is a file): the OSError alone, no compiler words.
    caplog.clear()
    (tmp_path / "file").write_text("")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "file"))
    monkeypatch.delenv("CC")
    with caplog.at_level(logging.WARNING, logger="kite_ros.control.nmpc"):
        assert _compiled([square], "mut_square") == [square]
    path = tmp_path / "file" / "kite_ros" / "nmpc"
    assert caplog.messages == [f"NMPC: compiling the prediction model failed ([Errno 20] Not a "
                               f"directory: '{path}' ); it is interpreted instead (slower)"]


def test_each_operating_point_is_a_rest_point_of_the_prediction_model():
    # The node and commands of the operating point, stepped one period at their own wind by
    # the law's model: the same node (an equilibrium, every rate zero, the servos at rest on
    # their commands), r fixed and free, with the winch, holding the line, below the edge.
    params = KiteParams()
    eq = useful_equilibrium(params, math.radians(55.0), 7.0)
    setpoint = params.l * math.sin(eq.gamma)
    fixed = Nmpc(params, ActuatorLimits(DELTA_RANGE), setpoint, PERIOD,
                 NmpcParams(compiled=False))
    free = Nmpc(params, ActuatorLimits(DELTA_RANGE, (0.7, 1.3)), setpoint, PERIOD,
                NmpcParams(compiled=False))
    _, winch = _winch_law()
    _, holding = _winch_law(hold_line=True)
    cases = [(fixed, 7.0, 1.1, None), (fixed, 6.0, params.r, None), (free, 7.3, params.r, None),
             (winch, 8.0, params.r, None), (holding, 8.0, params.r, 102.6)]
    for law, wind, r, line in cases:
        node, commands, at = law._operating_point(wind, r, math.radians(55.0), eq.theta, line)
        assert node.shape == (law._nz,) and commands.shape == (law._nu,)
        assert np.all(node[1::2] == 0.0), (law.limits, wind)
        assert np.array_equal(node[4::2], commands)
        stepped = np.asarray(law._step(node, commands, at, r)).ravel()
        np.testing.assert_allclose(stepped, node, rtol=0.0, atol=1e-9)
        if at == wind:  # above the edge: Q on the setpoint (r fixed: at the measured r)
            line = commands[-1] if law.moves_l else params.l
            assert line * math.sin(node[0]) == pytest.approx(law.setpoint, abs=1e-6)
    # Just below the lowest wind that holds Q (6.9447 m/s), within 1 % of it: its operating
    # point, not a refusal (the 1 % is for winds above it whose roots the grid misses).
    _, _, at = fixed._operating_point(6.91, params.r, math.radians(55.0), eq.theta)
    assert at == pytest.approx(6.9447, abs=1e-4)
    # Holding the line with no line given: the kite's own, params.l.
    default = holding._operating_point(8.0, params.r, math.radians(55.0), eq.theta)
    given = holding._operating_point(8.0, params.r, math.radians(55.0), eq.theta, params.l)
    assert default[2] == given[2] and np.array_equal(default[0], given[0])
    assert np.array_equal(default[1], given[1]) and default[1][2] == pytest.approx(params.l)


def _cost_written_out(law: Nmpc, plan: np.ndarray, p: np.ndarray) -> float:
    """The plan's cost, the sum the law's docstring and settings describe, in numpy."""
    s, params = law.settings, law.params
    nz, nu, n = law._nz, law._nu, law.intervals
    stride = nz + nu
    servos = law._servos()
    wind, setpoint, u_prev = p[0], p[1], p[2:2 + nu]
    r_fixed, wind_rate = p[2 + nu], p[3 + nu]
    z_ref = p[4 + nu:4 + nu + nz]
    u_ref = p[4 + nu + nz:4 + 2 * nu + nz]
    factor = p[4 + 2 * nu + nz:].reshape((nz, nz), order="F")
    move_scales = [s.delta_move_scale] + [s.r_move_scale] * law.moves_r \
        + [s.line_move_scale] * law.moves_l
    total, previous = 0.0, u_prev
    for k in range(n):
        z, u = plan[k * stride:k * stride + nz], plan[k * stride + nz:(k + 1) * stride]
        weight = law._lengths[k]  # each term squared: the length itself
        wind_k = wind + wind_rate * law._trend_times[k]
        acc = [servo.natural_frequency ** 2 * (u[i] - z[4 + 2 * i])
               - 2.0 * servo.damping * servo.natural_frequency * z[5 + 2 * i]
               for i, (servo, _) in enumerate(servos)]
        line = params.l if law._l_command is None else z[4 + 2 * law._l_command]
        if k > 0:  # the first node is the measurement
            total += 0.5 * weight * (((line * math.sin(z[0]) - setpoint) / s.altitude_scale) ** 2
                                     + (line * z[1] / s.climb_scale) ** 2
                                     + s.pitch_rate_weight * (z[3] / s.pitch_rate_scale) ** 2)
        if law._l_command is not None:
            i = law._l_command
            bridle = Bridle(z[4], z[6] if law.moves_r else r_fixed, z[5], acc[0],
                            z[7] if law.moves_r else 0.0, acc[1] if law.moves_r else 0.0,
                            z[4 + 2 * i], z[5 + 2 * i], acc[i])
            tension = line_tension(params, z[:4], bridle, wind_k)
            alpha = airflow(params, z[:4], bridle, wind_k)[1]
            stall = params.alpha_stall - s.stall_margin
            total += 0.5 * weight * ((max(s.tension_floor - tension, 0.0) / s.tension_scale) ** 2
                                     + (max(abs(alpha) - stall, 0.0) / s.stall_scale) ** 2)
        for i, (_, (lo, hi)) in enumerate(servos):
            total += 0.5 * weight * s.trim_weight * ((u[i] - u_ref[i]) / (0.5 * (hi - lo))) ** 2
            total += 0.5 * ((u[i] - previous[i]) / move_scales[i]) ** 2 / weight
        previous = u
    total += 0.5 * float(np.sum((factor.T @ (plan[n * stride:] - z_ref)) ** 2))
    return total


@pytest.mark.parametrize("kind", ["r_fixed", "r_free_tail", "winch_margins"])
def test_the_cost_of_a_plan_is_its_formula_and_the_plan_the_models_rollout(kind):
    # Off the trim everywhere: every term of the cost non-zero (with the winch, the tension
    # floor and the stall margin active), a trend in the wind, the tail's coarse intervals.
    params = KiteParams()
    eq = useful_equilibrium(params, math.radians(55.0), 7.0)
    setpoint = params.l * math.sin(eq.gamma)
    settings = NmpcParams(compiled=False, horizon=0.2, wind_trend_window=1.0,
                          wind_trend_horizon=0.6, trim_weight=0.3, pitch_rate_weight=0.7)
    if kind == "r_fixed":
        law = Nmpc(params, ActuatorLimits(DELTA_RANGE), setpoint, PERIOD, settings)
    elif kind == "r_free_tail":
        law = Nmpc(params, ActuatorLimits(DELTA_RANGE, (0.7, 1.3)), setpoint, PERIOD,
                   dataclasses.replace(settings, tail_intervals=2, tail_interval=0.25))
    else:
        limits = ActuatorLimits(FULL_DELTA_RANGE, R_RANGE,
                                l_range=(HAND_WINCH.l_min, HAND_WINCH.l_max), l_servo=HAND_WINCH)
        law = Nmpc(params, limits, setpoint, PERIOD, dataclasses.replace(
            settings, tension_floor=5.0, stall_margin=math.radians(27.0), tail_intervals=1,
            tail_interval=0.1))
    nz, nu, n = law._nz, law._nu, law.intervals
    rng = np.random.default_rng(11)
    z0 = np.concatenate([[eq.gamma - 0.02, 0.03, eq.theta + 0.01, -0.02]]
                        + [[0.5 * (lo + hi) + 0.1 * (hi - lo), 0.01] for _, (lo, hi)
                           in law._servos()])
    centre = np.array([0.5 * (lo + hi) for _, (lo, hi) in law._servos()])
    width = np.array([hi - lo for _, (lo, hi) in law._servos()])
    commands = (centre + width * rng.uniform(-0.2, 0.2, size=(n, nu))).T
    z_ref = z0 + rng.normal(scale=0.02, size=nz)
    u_prev, u_ref = (centre + width * rng.uniform(-0.2, 0.2, size=nu) for _ in range(2))
    factor = np.tril(rng.normal(size=(nz, nz)))
    p = np.concatenate([[7.3, setpoint], u_prev, [1.05, 0.4], z_ref, u_ref,
                        factor.ravel(order="F")])
    outputs = law._newton(z0, commands, p)
    value, plan = outputs[0].item(), outputs[-1].ravel()
    # The plan: z0, then the model's step of each interval at its wind (a tail's, its own).
    stride = nz + nu
    node = z0
    for k in range(n):
        np.testing.assert_allclose(plan[k * stride:k * stride + nz], node, rtol=0, atol=1e-12)
        assert np.array_equal(plan[k * stride + nz:(k + 1) * stride], commands[:, k])
        step = law._step if k < law.fine_intervals else law._tail
        wind_k = 7.3 + 0.4 * law._trend_times[k]
        node = np.asarray(step(node, commands[:, k], wind_k, 1.05)).ravel()
    np.testing.assert_allclose(plan[n * stride:], node, rtol=0, atol=1e-12)
    expected = _cost_written_out(law, plan, p)
    assert value == pytest.approx(expected, rel=1e-12)
    assert law._cost_value(z0, commands, p)[0].item() == pytest.approx(expected, rel=1e-12)
    # The QP's constraints, linear in the commands (the servo models are linear): the servo
    # accelerations at every node within their limits, the servo states after the first node
    # within their ranges and rates; and the cost's gradient and exact Hessian in the commands.
    servos = law._servos()

    def levels(moved: np.ndarray) -> np.ndarray:
        rolled = law._newton(z0, moved, p)[-1].ravel()
        accelerations, states = [], []
        for k in range(n):
            z, u = rolled[k * stride:k * stride + nz], moved[:, k]
            accelerations += [servo.natural_frequency ** 2 * (u[i] - z[4 + 2 * i])
                              - 2.0 * servo.damping * servo.natural_frequency * z[5 + 2 * i]
                              for i, (servo, _) in enumerate(servos)]
            states += list(rolled[(k + 1) * stride + 4:(k + 1) * stride + nz])
        return np.array(accelerations + states)

    level = levels(commands)
    bounds = [[(lo, -servo.rate_limit), (hi, servo.rate_limit)] for servo, (lo, hi) in servos]
    lowest = [-servo.accel_limit for servo, _ in servos] * n \
        + [v for _ in range(n) for (lo_hi, _) in bounds for v in lo_hi]
    highest = [servo.accel_limit for servo, _ in servos] * n \
        + [v for _ in range(n) for (_, lo_hi) in bounds for v in lo_hi]
    rows, lower, upper, gradient, hessian = (np.asarray(outputs[i]) for i in (3, 4, 5, 2, 1))
    np.testing.assert_allclose(lower.ravel(), np.array(lowest) - level, rtol=0, atol=1e-9)
    np.testing.assert_allclose(upper.ravel(), np.array(highest) - level, rtol=0, atol=1e-9)
    flat = commands.T.ravel()
    steps = np.tile([1e-5, 1e-5, 1e-4][:nu], n)
    fd_rows, fd_gradient = np.empty(rows.shape), np.empty(flat.size)
    fd_hessian = np.empty((flat.size, flat.size))
    for j, h in enumerate(steps):
        ends = []
        for sign in (1.0, -1.0):
            moved = flat.copy()
            moved[j] += sign * h
            ends.append(moved.reshape(n, nu).T)
        fd_rows[:, j] = (levels(ends[0]) - levels(ends[1])) / (2.0 * h)
        plus, minus = law._newton(z0, ends[0], p), law._newton(z0, ends[1], p)
        fd_gradient[j] = (plus[0].item() - minus[0].item()) / (2.0 * h)
        fd_hessian[:, j] = (plus[2].ravel() - minus[2].ravel()) / (2.0 * h)
    # Measured, relative to the largest entry: rows 1.1e-11 (linear: rounding alone), gradient
    # 8.9e-8 and Hessian 2.0e-7 (the winch's: central differences' truncation).
    assert np.abs(fd_rows - rows).max() < 1e-9 * np.abs(rows).max()
    assert np.abs(fd_gradient - gradient.ravel()).max() < 1e-6 * np.abs(gradient).max()
    assert np.abs(fd_hessian - hessian).max() < 2e-6 * np.abs(hessian).max()


def _spied(law: Nmpc) -> list:
    """The outputs of every call of ``law``'s Newton function, in order."""
    outputs: list = []
    newton = law._newton
    law._newton = lambda *arguments: outputs.append(newton(*arguments)) or outputs[-1]
    return outputs


def test_the_command_says_how_the_solve_went_and_what_it_flags():
    params = KiteParams()
    law = _plain_law(max_iterations=10)
    qp_calls = []
    solve_qp = law._solve_qp
    law._solve_qp = lambda *arguments: qp_calls.append(1) or solve_qp(*arguments)
    m = _at(params, 55.0, 7.05)
    before = time.perf_counter()
    command = law.update(m)
    elapsed = time.perf_counter() - before
    assert (command.status, command.solver_status) == ("solved", "converged")
    assert 2 <= command.iterations == len(qp_calls) < 10
    assert 0.0 < command.solve_time < elapsed
    # r fixed, no winch: r is the measured one, and neither it nor a line is flagged.
    assert command.r == m.r and command.line_length is None
    assert command.delta_saturated is False and command.r_saturated is False
    assert command.line_saturated is False and command.off_table is False
    # One step a period from off the trim: the iteration limit, said so.
    short = _plain_law(max_iterations=1)
    limited = short.update(_at(params, 55.0, 7.3))
    assert (limited.status, limited.solver_status, limited.iterations) == (
        "iteration_limit", "iteration limit", 1)


@pytest.mark.parametrize("tail", [0, 2])
def test_the_next_warm_start_is_the_plan_shifted_by_one_period(tail):
    # The plan of the last Newton call, shifted by one period with its end repeated; with a
    # tail, the first coarse interval's command also starts one period earlier.
    params = KiteParams()
    law = _plain_law(horizon=0.2, tail_intervals=tail, tail_interval=0.25, max_iterations=2)
    outputs = _spied(law)
    command = law.update(_at(params, 55.0, 7.2))
    plan = outputs[-1][-1].ravel()
    stride = law._nz + law._nu
    edge = law.fine_intervals * stride
    shifted = (np.concatenate([plan[stride:], plan[-stride:]]) if not tail else
               np.concatenate([plan[stride:edge], plan[edge:edge + stride], plan[edge:]]))
    assert np.array_equal(law._guess, shifted)
    assert command.delta == plan[law._nz]
    # The next period starts from its commands.
    calls = len(outputs)
    law.update(_at(params, 55.0, 7.2, t=PERIOD))
    assert np.array_equal(outputs[calls][-1].ravel()[law._u_index], shifted[law._u_index])


def test_over_the_sensors_lag_the_first_update_takes_the_bridle_as_held():
    # Two periods of lag: before the first commands of a flight the measured bridle was held,
    # so the first solve starts from the measured state rolled two periods under it.
    params = KiteParams()
    law = _plain_law(sensor_lag=2 * PERIOD)
    m = _at(params, 55.0, 7.0, gamma_rate=0.02)
    starts = []
    initial_node = law._initial_node
    law._initial_node = lambda reading: starts.append(initial_node(reading)) or starts[-1]
    command = law.update(m)
    held = law._applied(m)
    node = np.array([m.gamma, m.gamma_rate, m.theta, m.theta_rate, m.delta, m.delta_rate])
    for _ in range(2):
        node = np.asarray(law._step(node, held, m.wind, m.r)).ravel()
    assert np.array_equal(starts[0], node)
    assert [u.tolist() for u in law._in_flight] == [held.tolist(), [command.delta]]


def _laws_of_each_kind(**settings) -> list[Nmpc]:
    """A law with r fixed, one with r free, one with the winch and r free, one with the winch
    and r fixed, each on ``settings`` (compiled=False)."""
    params = KiteParams()
    setpoint = section6_setpoint(params)
    winch = {"l_range": (HAND_WINCH.l_min, HAND_WINCH.l_max), "l_servo": HAND_WINCH}
    return [Nmpc(params, limits, setpoint, PERIOD, NmpcParams(compiled=False, **settings))
            for limits in (ActuatorLimits(DELTA_RANGE), ActuatorLimits(DELTA_RANGE, (0.7, 1.3)),
                           ActuatorLimits(FULL_DELTA_RANGE, R_RANGE, **winch),
                           ActuatorLimits(FULL_DELTA_RANGE, **winch))]


def _rk4_written_out(law: Nmpc, z: np.ndarray, u: np.ndarray, wind: float, r_fixed: float,
                     periods: int = 1) -> np.ndarray:
    """``periods`` control periods of the law's RK4 (its substeps each) in numpy, on the
    model's own ``state_derivative`` and the servos' second-order equations."""
    servos = law._servos()

    def rhs(zz: np.ndarray) -> np.ndarray:
        acc = [servo.natural_frequency ** 2 * (u[i] - zz[4 + 2 * i])
               - 2.0 * servo.damping * servo.natural_frequency * zz[5 + 2 * i]
               for i, (servo, _) in enumerate(servos)]
        fields = {"delta": zz[4], "delta_rate": zz[5], "delta_accel": acc[0],
                  "r": zz[6] if law.moves_r else r_fixed}
        if law.moves_r:
            fields.update(r_rate=zz[7], r_accel=acc[1])
        if law.moves_l:
            i = law._l_command
            fields.update(l=zz[4 + 2 * i], l_rate=zz[5 + 2 * i], l_accel=acc[i])
        kite = state_derivative(law.params, zz[:4], Bridle(**fields), wind)
        servo_rates = [v for i in range(len(servos)) for v in (zz[5 + 2 * i], acc[i])]
        return np.concatenate([np.asarray(kite, dtype=float), servo_rates])

    h = law.period / law.settings.substeps
    for _ in range(periods * law.settings.substeps):
        k1 = rhs(z)
        k2 = rhs(z + 0.5 * h * k1)
        k3 = rhs(z + 0.5 * h * k2)
        k4 = rhs(z + h * k3)
        z = z + h / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    return z


def test_the_prediction_step_is_rk4_of_the_model_and_the_servos():
    # Each law's step (two substeps a period here), its tail's three periods, and the
    # linearised step's Jacobians against central differences of the step.
    rng = np.random.default_rng(17)
    eq = useful_equilibrium(KiteParams(), math.radians(40.0), 7.0)
    for law in _laws_of_each_kind(substeps=2, tail_intervals=1, tail_interval=3 * PERIOD):
        servos = law._servos()
        positions = [lo + rng.uniform(0.3, 0.7) * (hi - lo) for _, (lo, hi) in servos]
        z = np.concatenate([[eq.gamma + 0.05, 0.02, eq.theta - 0.03, 0.1]]
                           + [[x, 0.05 * servo.rate_limit]
                              for x, (servo, _) in zip(positions, servos, strict=True)])
        u = np.array([x + rng.uniform(-0.01, 0.01) * (hi - lo)
                      for x, (_, (lo, hi)) in zip(positions, servos, strict=True)])
        stepped = np.asarray(law._step(z, u, 7.4, 1.07)).ravel()
        np.testing.assert_allclose(stepped, _rk4_written_out(law, z, u, 7.4, 1.07),
                                   rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(np.asarray(law._tail(z, u, 7.4, 1.07)).ravel(),
                                   _rk4_written_out(law, z, u, 7.4, 1.07, periods=3),
                                   rtol=1e-11, atol=1e-11)
        following, a, b = (np.asarray(m) for m in law._node_linearised(z, u, 7.4, 1.07))
        assert np.array_equal(following.ravel(), stepped)
        for matrix, point, other in ((a, z, u), (b, u, z)):
            for j in range(point.size):
                h = 1e-6 * max(1.0, abs(point[j]))
                ends = []
                for sign in (1.0, -1.0):
                    moved = point.copy()
                    moved[j] += sign * h
                    args = (moved, other) if point is z else (other, moved)
                    ends.append(np.asarray(law._step(*args, 7.4, 1.07)).ravel())
                np.testing.assert_allclose(matrix[:, j], (ends[0] - ends[1]) / (2 * h),
                                           rtol=1e-5, atol=1e-6 * np.abs(matrix).max())


def test_the_terminal_costs_weights_are_the_stage_costs_linearised():
    # The state weight (the Jacobian of the state residuals) written out, and the move weight
    # the inverse squares of the move scales.
    s = NmpcParams(altitude_scale=0.07, climb_scale=0.04, pitch_rate_scale=0.03,
                   pitch_rate_weight=0.6, delta_move_scale=0.02, r_move_scale=0.03,
                   line_move_scale=0.4)
    settings = {k: v for k, v in dataclasses.asdict(s).items() if k != "compiled"}
    for law in _laws_of_each_kind(**settings):
        nz = law._nz
        z = np.linspace(0.3, 1.2, nz)
        z[-2] = 101.0 if law.moves_l else z[-2]
        line = z[4 + 2 * law._l_command] if law.moves_l else law.params.l
        expected = np.zeros((3, nz))
        expected[0, 0] = line * math.cos(z[0]) / s.altitude_scale
        expected[1, 1] = line / s.climb_scale
        expected[2, 3] = math.sqrt(s.pitch_rate_weight) / s.pitch_rate_scale
        if law.moves_l:
            expected[0, 4 + 2 * law._l_command] = math.sin(z[0]) / s.altitude_scale
            expected[1, 4 + 2 * law._l_command] = z[1] / s.climb_scale
        np.testing.assert_allclose(np.asarray(law._state_weight(z, 60.0)), expected,
                                   rtol=1e-14, atol=0.0)
        scales = [s.delta_move_scale] + [s.r_move_scale] * law.moves_r \
            + [s.line_move_scale] * law.moves_l
        np.testing.assert_allclose(law._move_weight, np.diag([1.0 / v ** 2 for v in scales]),
                                   rtol=1e-15, atol=0.0)


def test_a_bridle_the_motor_cannot_reach_is_clamped_to_the_nearer_end_of_its_range():
    # Q at 7 m/s and r = 1.1 m needs δ = 57.4° (at 7.5 m/s and r = 1 m, 37.7°): with r fixed
    # and no root in δ's range, the operating point takes the end of the range nearer it, at
    # the measured r (at r = 0.7 m the residual of eq. 23 is 0.034 at 46° and 0.057 at 48°;
    # at params.r = 1 m, −0.107 and −0.084: there the other end is nearer).
    params = KiteParams()
    eq = useful_equilibrium(params, math.radians(55.0), 7.0)
    setpoint = params.l * math.sin(eq.gamma)
    for (lo_deg, hi_deg), wind, r, end_deg in (((54.0, 55.0), 7.5, params.r, 54.0),
                                              ((20.0, 30.0), 7.0, 1.1, 30.0),
                                              ((60.0, 70.0), 7.0, 1.1, 60.0),
                                              ((46.0, 48.0), 7.0, 0.7, 46.0)):
        limits = ActuatorLimits((math.radians(lo_deg), math.radians(hi_deg)))
        law = Nmpc(params, limits, setpoint, PERIOD, NmpcParams(compiled=False))
        node, commands, at = law._operating_point(wind, r, math.radians(55.0), eq.theta)
        assert at == wind
        assert math.degrees(commands[0]) == pytest.approx(end_deg, abs=1e-9)
        assert pitch_balance(params, node[2], commands[0], wind, r) == pytest.approx(0.0,
                                                                                   abs=1e-9)


def test_the_line_holding_bridle_takes_the_pitch_nearest_its_anchor_at_the_nearest_r():
    # On the start line at 7 m/s both pitches of eq. 24 have a δ in its band (δ = 30° low,
    # 73.9° high): the anchor picks one, at r itself. At 10 m/s no δ holds Q at r = 1 m: the
    # r is the band's grid point nearest it that has one, every nearer grid point none.
    params = KiteParams()
    limits = ActuatorLimits(FULL_DELTA_RANGE, R_RANGE,
                            l_range=(HAND_WINCH.l_min, HAND_WINCH.l_max), l_servo=HAND_WINCH)
    law = Nmpc(params, limits, section6_setpoint(params), PERIOD,
               NmpcParams(compiled=False, hold_line=True, hold_line_clearance=0.02))
    line = 102.58
    gamma = math.asin(law.setpoint / line)
    for anchor_deg, delta_deg in ((6.2, 29.973), (12.0, 73.853), (25.0, 73.853)):
        delta, r = law._line_holding_bridle(7.0, params.r, math.radians(30.0),
                                            math.radians(anchor_deg), line)
        assert (math.degrees(delta), r) == (pytest.approx(delta_deg, abs=1e-3), params.r)
        # At an r off the band's grid: that r itself.
        delta, r = law._line_holding_bridle(7.0, 0.99, math.radians(30.0),
                                            math.radians(anchor_deg), line)
        assert r == 0.99 and abs(math.degrees(delta) - delta_deg) < 3.0
    delta, r = law._line_holding_bridle(10.0, params.r, math.radians(30.0), math.radians(6.2),
                                        line)
    band = (R_RANGE[0] + 0.012, R_RANGE[1] - 0.012)
    grid = np.linspace(*band, 25)
    assert np.min(np.abs(grid - r)) < 1e-12 and r < params.r
    deltas = np.linspace(math.radians(21.2), math.radians(78.8), 2001)
    pitches = np.linspace(1e-6, params.alpha_stall - 1e-9, 20001)
    gap = line_angle(params, pitches, 10.0) - gamma
    thetas = pitches[np.flatnonzero(np.sign(gap[:-1]) != np.sign(gap[1:]))]
    assert thetas.size == 2
    for v in grid[np.abs(grid - params.r) < abs(r - params.r) - 1e-12]:
        for theta in thetas:
            balance = pitch_balance(params, theta, deltas, 10.0, v)
            assert np.all(np.sign(balance) == np.sign(balance[0])), v
    assert pitch_balance(params, law._winch_operating_point(
        10.0, params.r, math.radians(30.0), math.radians(6.2), line)[0][2], delta, 10.0,
        r) == pytest.approx(0.0, abs=1e-9)


def test_with_r_free_an_anchor_no_finite_r_balances_takes_r_at_the_top_of_its_band():
    # δ = 90° (a range up to 110°): eq. 23's 1/r is negative, no r > 0 balances the pitch, so
    # r is the top of its band (1.24 m for 0.7–1.3 m) and δ the root there (60.03°), as for
    # an anchor of 65° whose r (1.64 m) is past the band.
    params = KiteParams()
    eq = useful_equilibrium(params, math.radians(55.0), 7.0)
    law = Nmpc(params, ActuatorLimits((math.radians(20.0), math.radians(110.0)), (0.7, 1.3)),
               params.l * math.sin(eq.gamma), PERIOD, NmpcParams(compiled=False))
    for anchor_deg in (90.0, 65.0):
        node, commands, _ = law._operating_point(7.0, params.r, math.radians(anchor_deg),
                                                 eq.theta)
        assert commands[1] == pytest.approx(1.24, abs=1e-12)
        assert math.degrees(commands[0]) == pytest.approx(60.034, abs=1e-3)
        assert pitch_balance(params, node[2], commands[0], 7.0, 1.24) == pytest.approx(
            0.0, abs=1e-9)


def test_outside_the_fold_margin_the_line_holding_point_keeps_its_line():
    # The start line's Γ (67.9°) is 4.3° below the highest line angle at 7 m/s and 13.3° below
    # it at 10 m/s: a fold margin of 2° leaves the point on that line, as without one.
    params = KiteParams()
    limits = ActuatorLimits(FULL_DELTA_RANGE, R_RANGE,
                            l_range=(HAND_WINCH.l_min, HAND_WINCH.l_max), l_servo=HAND_WINCH)
    points = {}
    for fold in (0.0, math.radians(2.0)):
        law = Nmpc(params, limits, section6_setpoint(params), PERIOD,
                   NmpcParams(compiled=False, hold_line=True, hold_line_clearance=0.02,
                              fold_margin=fold))
        for wind in (7.0, 10.0):
            node, commands, _ = law._winch_operating_point(wind, params.r, math.radians(30.0),
                                                           math.radians(6.2), 102.58)
            assert commands[2] == pytest.approx(102.58, abs=1e-9)
            points[fold, wind] = (node, commands)
    for wind in (7.0, 10.0):
        for a, b in zip(points[0.0, wind], points[math.radians(2.0), wind], strict=True):
            assert np.array_equal(a, b)


def test_a_fold_margin_smaller_than_a_grid_cell_is_still_taken_below_the_fold():
    # A margin of 1e-7 rad: the line angle a margin below the grid's highest lies within one
    # cell of it on either side. The point is on the low-pitch side, at exactly that Γ.
    params = KiteParams()
    limits = ActuatorLimits(FULL_DELTA_RANGE, R_RANGE,
                            l_range=(HAND_WINCH.l_min, HAND_WINCH.l_max), l_servo=HAND_WINCH)
    law = Nmpc(params, limits, section6_setpoint(params), PERIOD,
               NmpcParams(compiled=False, hold_line=True, hold_line_clearance=0.02,
                          fold_margin=1e-7))
    grid = np.linspace(1e-6, min(params.alpha_stall, math.pi / 2) - 1e-9, 721)
    gammas = line_angle(params, grid, 5.5)
    highest = int(np.argmax(gammas))
    node, _, _ = law._winch_operating_point(5.5, params.r, math.radians(30.0),
                                            math.radians(6.2), 102.58)
    assert node[0] == pytest.approx(gammas[highest] - 1e-7, abs=1e-12)
    assert grid[highest - 1] < node[2] < grid[highest]


def _recorded(calls: list, function, *arguments):
    """``function(*arguments)``, its arguments appended to ``calls``."""
    calls.append(arguments)
    return function(*arguments)


def test_a_cold_start_plans_from_the_measured_bridle_clamped_into_range():
    # The first plan holds the measured bridle, clamped into the motor's range (a reading a
    # hair outside it, either side); the first Newton point is those commands.
    params = KiteParams()
    for delta in (DELTA_RANGE[0] - 1e-3, DELTA_RANGE[1] + 1e-3):
        law = _plain_law(horizon=0.1, max_iterations=1)
        calls: list = []
        law._newton = partial(_recorded, calls, law._newton)
        m = dataclasses.replace(_at(params, 55.0, 7.0), delta=delta)
        law.update(m)
        clamped = min(max(delta, DELTA_RANGE[0]), DELTA_RANGE[1])
        assert calls[0][1].tolist() == [[clamped, clamped]]


@pytest.mark.parametrize("horizon", [1.0, 2.0])
def test_the_update_predicts_on_the_winds_trend_and_takes_its_operating_point_there(horizon):
    # Readings rising at 0.3 m/s² over three periods: the cost's parameters carry that slope,
    # and the operating point is the one of the wind the trend gives at its horizon, W + Ẇ·τ
    # (at τ = 1 s alone Ẇ·τ and Ẇ / τ agree).
    params = KiteParams()
    law = _plain_law(wind_trend_window=1.0, wind_trend_horizon=horizon, max_iterations=1)
    calls, terminals = [], []
    newton, terminal = law._newton, law._terminal
    law._newton = lambda *arguments: calls.append(arguments) or newton(*arguments)
    law._terminal = lambda *arguments: terminals.append(arguments) or terminal(*arguments)
    for k in range(3):
        law.update(_at(params, 55.0, 7.0 + 0.3 * PERIOD * k, t=PERIOD * k))
    p = calls[-1][2]
    nu = law._nu
    assert p[0] == pytest.approx(7.0 + 0.3 * 2 * PERIOD, abs=1e-12)
    assert p[3 + nu] == pytest.approx(0.3, abs=1e-9)
    assert terminals[-1][0] == pytest.approx(7.0 + 0.3 * 2 * PERIOD + 0.3 * horizon, abs=1e-9)
    assert [t[0] for t in terminals[:2]] == [7.0, 7.0 + 0.3 * PERIOD]  # no trend before three


@pytest.mark.parametrize("side", [0, 1])
def test_a_failed_cold_start_holds_the_measured_servos_clamped_and_flags_each(side):
    # The winch law's first solve fails (the Newton function raising, as a NaN in the model's
    # evaluation does) from δ, r and the line each just outside its range: fallback_hold,
    # every command at the nearer end of its range and flagged there, r and line included.
    params, law = _winch_law()
    outside = 1.0 if side else -1.0
    lines = (HAND_WINCH.l_min, HAND_WINCH.l_max)
    m = dataclasses.replace(_at(params, 40.0, 7.0), delta=FULL_DELTA_RANGE[side] + 0.05 * outside,
                            r=R_RANGE[side] + 0.05 * outside, line_length=lines[side] + outside)

    def failing(*_):
        raise RuntimeError("NaN in the model")

    law._newton = failing
    command = law.update(m)
    assert (command.status, command.solver_status) == ("fallback_hold", "error: NaN in the model")
    assert (command.delta, command.r, command.line_length) == (
        FULL_DELTA_RANGE[side], R_RANGE[side], lines[side])
    assert command.delta_saturated is True and command.r_saturated is True
    assert command.line_saturated is True


def test_the_next_move_is_costed_from_the_command_sent_not_the_servos_reading():
    # From a bridle 3° off the trim the first command moves visibly towards it; the second
    # solve's previous command (the cost's p[2]) is that command, not the bridle measured.
    params = KiteParams()
    law = _plain_law(max_iterations=3)
    calls: list = []
    law._newton = partial(_recorded, calls, law._newton)
    m = dataclasses.replace(_at(params, 55.0, 7.0), delta=math.radians(52.0))
    first = law.update(m)
    assert abs(first.delta - m.delta) > math.radians(0.1)
    assert calls[0][2][2] == m.delta  # the first move is costed from the bridle held
    law.update(dataclasses.replace(m, t=PERIOD))
    assert calls[-1][2][2] == first.delta


def test_holding_the_line_the_first_update_takes_the_operating_point_on_the_measured_line():
    params, law = _winch_law(hold_line=True, max_iterations=1)
    lines: list = []
    operating_point = law._operating_point
    law._operating_point = lambda *arguments: lines.append(arguments[4]) or operating_point(
        *arguments)
    line = params.l + 1.5
    law.update(_at(params, 40.0, 7.0, line_length=line))
    assert lines == [line]


def test_the_plans_commands_stay_in_range_when_the_optimum_lies_beyond():
    # δ's range ends at 40° and the setpoint is 55°'s: the optimum lies beyond the range, and
    # each QP step is bounded so that the plan's commands stay within it.
    params = KiteParams()
    setpoint = params.l * math.sin(useful_equilibrium(params, math.radians(55.0), 7.0).gamma)
    hi = math.radians(40.0)
    law = Nmpc(params, ActuatorLimits((math.radians(20.0), hi)), setpoint, PERIOD,
               NmpcParams(compiled=False, max_iterations=3))
    m = _at(params, 39.0, 7.0)
    for k in range(3):
        law.update(dataclasses.replace(m, t=PERIOD * k))
    assert law._guess[law._u_index].max() <= hi + 1e-9


def _scripted_line_search(law: Nmpc, script) -> tuple[list, list]:
    """``law``'s line search given the trial costs ``script(alpha, value, slope)``.

    The QP's steps and the Newton values are the law's own; each trial's α is read back from
    its commands (a power of two). Returns the trial α's of each SQP iteration and the QP's
    calls' step bounds with the commands they started from.
    """
    newton, solve_qp = law._newton, law._solve_qp
    state: dict = {}
    alphas: list = []
    bounds: list = []

    def spied_newton(z0, commands, p):
        out = newton(z0, commands, p)
        state["value"], state["gradient"] = out[0], out[2]
        state["flat"] = np.asarray(commands).T.ravel().copy()
        return out

    def spied_qp(*arguments):
        out = solve_qp(*arguments)
        state["step"] = out[0].ravel()
        bounds.append((state["flat"], arguments[5], arguments[6]))
        alphas.append([])
        return out

    def cost_value(z0, trial, p):
        step = state["step"]
        moved = np.asarray(trial).T.ravel() - state["flat"]
        alpha = 2.0 ** round(math.log2(float(moved @ step) / float(step @ step)))
        alphas[-1].append(alpha)
        slope = float(state["gradient"].ravel() @ step)
        return [np.array(script(alpha, state["value"].item(), slope))]

    law._newton, law._solve_qp, law._cost_value = spied_newton, spied_qp, cost_value
    return alphas, bounds


def test_the_line_search_halves_the_full_step_until_the_armijo_test_passes():
    # Trial costs scripted about the Armijo line v + 1e-4·α·slope (slope < 0): the search
    # starts at the QP's full step, halves it, and takes the first α at or below the line.
    params = KiteParams()
    m = _at(params, 55.0, 7.3)
    armijo = 1e-4
    cases = [
        # Too high until α = 1/8, then far below.
        (lambda a, v, s: v + 1.0 if a > 0.2 else v - 1.0, [1.0, 0.5, 0.25, 0.125]),
        # Exactly on the line at the full step: taken.
        (lambda a, v, s: v + armijo * a * s, [1.0]),
        # Above v by half the line's drop: a rise, refused.
        (lambda a, v, s: v - 0.5 * armijo * a * s if a == 1.0 else v - 1.0, [1.0, 0.5]),
        # At α = 1/2, a drop of 1e-4·|slope|: below the line 0.5e-4·|slope| below v, taken.
        (lambda a, v, s: v + 1.0 if a == 1.0 else (v + armijo * s if a == 0.5 else v - 1.0),
         [1.0, 0.5]),
        # Never below the line: 8 halvings, the last trial taken.
        (lambda a, v, s: v + 1.0, [2.0 ** -k for k in range(8)]),
    ]
    for script, expected in cases:
        law = _plain_law(horizon=0.1, max_iterations=1)
        alphas, bounds = _scripted_line_search(law, script)
        command = law.update(m)
        assert alphas == [expected]
        (flat, lower, upper), = bounds
        n = law.intervals
        np.testing.assert_array_equal(lower, np.tile(law._u_lo, n) - flat)
        np.testing.assert_array_equal(upper, np.tile(law._u_hi, n) - flat)
        assert command.iterations == 1


@pytest.mark.parametrize("qp_solver", ["daqp", "qpoases"])
def test_an_update_prints_nothing(qp_solver, capfd):
    # Neither CasADi's timings nor the QP solver's own iteration log (qpOASES prints its
    # banner when the solver is made, not when it solves).
    params = KiteParams()
    law = _plain_law(horizon=0.1, max_iterations=2, qp_solver=qp_solver)
    capfd.readouterr()
    command = law.update(_at(params, 55.0, 7.3))
    assert command.iterations == 2
    assert capfd.readouterr() == ("", "")


def test_the_compiled_libraries_name_each_function_once(monkeypatch):
    # The generated C of a law with a tail holds the period's step functions and the tail's;
    # casadi.external loads a symbol by its name, so within a library every name is distinct.
    libraries: list = []
    monkeypatch.setattr("kite_ros.control.nmpc._compiled",
                        lambda functions, name: libraries.append((name, functions)) or functions)
    # A memo of its own: this law is built whatever was built before it, and its uncompiled
    # functions are not handed to a later law of the same configuration.
    monkeypatch.setattr("kite_ros.control.nmpc._BUILT", {})
    params = KiteParams()
    Nmpc(params, ActuatorLimits(DELTA_RANGE), 50.0, PERIOD,
         NmpcParams(horizon=0.1, tail_intervals=1, tail_interval=0.1))
    assert [name for name, _ in libraries] == ["kite_nmpc_cost_6", "kite_nmpc_dynamics_6"]
    names = [function.name() for _, functions in libraries for function in functions]
    assert len(names) == 4 + 2 * 3 and len(set(names)) == len(names)
