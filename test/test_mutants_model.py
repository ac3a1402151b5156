"""kite_ros.model.dynamics: energy and kinematics, fast enough for a mutation run.

test_dynamics_derivation's energy balances fly 100 s (100 000 fixed steps among them), which
mutmut's trampolines make too slow to run per mutant, so the mutation run leaves them out. These
are their short versions (5-10 s of the same free double pendulum and reeled line, the same
tolerances), plus the kinematics of eqs. 1-2 against finite differences, and so keep energy()
and the conservative terms of state_derivative under test in the mutation run as well.
"""

from __future__ import annotations

import math
import re

import numpy as np
import pytest
from test_dynamics_derivation import free_pendulum, reeled_line_energy

from kite_ros.model import (
    KiteParams,
    equilibria,
    kite_pose,
    line_angle,
    load_params,
    minimum_wind,
    pitch_balance,
    simulate,
)
from kite_ros.model.checks import check_delta, check_in_range, check_wind
from kite_ros.model.dynamics import (
    Bridle,
    airflow,
    com_position,
    com_velocity,
    energy,
    generalised_forces,
    line_tension,
    normal_force,
    state_derivative,
)
from kite_ros.model.equilibrium import grid_roots
from kite_ros.model.memo import memoized
from kite_ros.model.scalar_math import SCALAR
from kite_ros.model.stability import eigenmodes
from kite_ros.wind import MAX_SPEED


def test_the_centre_of_mass_moves_as_its_position_differentiates():
    params = KiteParams()
    x = np.array([0.9, 0.03, 0.35, -0.4])
    bridle = Bridle(0.95, 1.05, delta_rate=0.2, r_rate=-0.1, l=98.0, l_rate=0.7)

    def position(t):
        moved = x + t * np.array([x[1], 0.0, x[3], 0.0])
        return np.array(com_position(params, moved, Bridle(
            bridle.delta + t * bridle.delta_rate, bridle.r + t * bridle.r_rate,
            l=bridle.l + t * bridle.l_rate)))

    h = 1e-5
    expected = (position(h) - position(-h)) / (2 * h)
    got = np.array(com_velocity(params, x, bridle))
    np.testing.assert_allclose(got, expected, rtol=1e-8)
    assert np.array(com_velocity(params, x, bridle, SCALAR)) == pytest.approx(got, rel=1e-14)
    # Eq. 1 itself: Q at l along the line, G at r along φ = δ − θ.
    xg, zg = com_position(params, x, bridle)
    phi = bridle.delta - x[2]
    assert (xg, zg) == pytest.approx((98.0 * math.cos(0.9) + 1.05 * math.cos(phi),
                                      98.0 * math.sin(0.9) + 1.05 * math.sin(phi)), rel=1e-15)
    # A fixed line is params.l long.
    fixed = com_position(params, x, Bridle(0.95, 1.05))
    assert fixed[1] == pytest.approx(params.l * math.sin(0.9) + 1.05 * math.sin(phi), rel=1e-15)


def test_energy_is_kinetic_plus_potential_of_the_centre_of_mass():
    params = KiteParams()
    x = np.array([0.9, 0.03, 0.35, -0.4])
    bridle = Bridle(0.95, 1.05, delta_rate=0.2, r_rate=-0.1)
    vx, vz = com_velocity(params, x, bridle)
    _, zg = com_position(params, x, bridle)
    expected = (0.5 * params.m * (vx**2 + vz**2) + 0.5 * params.inertia * 0.4**2
                + params.m * params.g * zg)
    assert energy(params, x, bridle) == pytest.approx(expected, rel=1e-15)


def test_a_free_double_pendulum_keeps_its_energy_for_five_seconds():
    """The first 5 s of test_energy_conserved_without_aerodynamics, with its tolerance."""
    params, delta, x0 = free_pendulum()
    traj = simulate(params, 5.0, delta, 0.0, x0=x0, rtol=1e-11, atol=1e-12)
    assert traj.t[-1] == pytest.approx(5.0)
    e = energy(params, traj.x.T, Bridle(delta, params.r))
    assert np.ptp(e) / abs(e[0]) < 1e-8
    assert np.ptp(traj.x[:, 0]) > math.radians(30)  # it swings
    assert np.ptp(traj.x[:, 2]) > math.radians(30)  # and so does the bridle


def test_the_reeled_line_work_balances_the_energy_for_ten_seconds():
    """test_energy_balance_with_the_winch_reeling on a faster line: ±5 m every 10 s, for 10 s."""
    run, kite_energy, winch_work = reeled_line_energy(5.0, 10.0, 10.0)
    assert run.t[-1] == pytest.approx(10.0)
    exchanged = np.ptp(winch_work)
    assert exchanged > 5.0
    balance = kite_energy - kite_energy[0] + winch_work
    assert np.max(np.abs(balance)) < 1e-8 * exchanged
    assert np.ptp(kite_energy) > 0.3 * exchanged


def test_scalar_evaluation_stays_in_plain_floats():
    """SCALAR is there so that the simulator's single kite avoids numpy's per-call overhead on 0-d
    values: every function of the dynamics must return Python floats with it, all the way down
    (a call that drops ``xp`` falls back to numpy and returns numpy scalars).
    """
    params = KiteParams()
    x = (0.9, 0.03, 0.35, -0.4)
    bridle = Bridle(0.95, 1.05, 0.2, 0.5, -0.1, 0.3, l=98.0, l_rate=0.7, l_accel=0.2)
    values = [*com_position(params, x, bridle, SCALAR), *com_velocity(params, x, bridle, SCALAR),
              energy(params, x, bridle, SCALAR)]
    for function in (airflow, normal_force, generalised_forces, state_derivative, line_tension):
        out = function(params, x, bridle, 6.0, SCALAR)
        values += list(out) if isinstance(out, tuple) else [out]
    assert [type(v).__name__ for v in values] == ["float"] * len(values)


@pytest.mark.parametrize(
    ("changes", "words"),
    [
        ({"m": 0.0}, "m must be positive, got 0.0"),  # zero is not positive
        ({"m": True}, "m must be a number, got True"),  # a bool is not a number here
        ({"r": 100.0}, "r (bridle, 100.0 m) must be shorter than l (line, 100.0 m)"),  # r = l
        ({"aero": "flat_plate"}, "aero must be an aerodynamic model, got 'flat_plate'"),
    ],
)
def test_parameters_at_their_limits_are_refused(changes, words):
    with pytest.raises(ValueError, match=f"^{re.escape(words)}$"):
        KiteParams(**changes)
    # with_ validates its copy as the constructor does
    with pytest.raises(ValueError, match=f"^{re.escape(words)}$"):
        KiteParams().with_(**changes)


def test_parameters_on_their_limits_are_accepted():
    # the centre of mass may sit on the leading or the trailing edge
    assert KiteParams(x_com=0.0).x_com == 0.0
    assert KiteParams(x_com=0.8).x_com == 0.8
    assert KiteParams().with_(m=0.35, x_com=0.0) == KiteParams(m=0.35, x_com=0.0)


def test_parameter_mappings_and_their_errors_name_their_origin(tmp_path):
    # the fields at top level, without a kite: mapping, from a mapping or a file
    assert load_params({"m": 0.35, "l": 50.0}) == KiteParams(m=0.35, l=50.0)
    path = tmp_path / "top.yaml"
    path.write_text("m: 0.35\nl: 50.0\n")
    assert load_params(path) == KiteParams(m=0.35, l=50.0)
    cases = [
        ({"mass": 1, "span": 2}, "<mapping>: unknown kite parameter(s): mass, span"),
        ({"aero": "flat_plate"}, "<mapping>: aero must be a mapping with a 'model' key"),
        ({"kite": [1, 2]}, "<mapping>: expected a mapping of kite parameters, got list"),
    ]
    for source, words in cases:
        with pytest.raises(ValueError, match=f"^{re.escape(words)}$"):
            load_params(source)


def test_range_checks_at_and_beyond_their_bounds():
    for wind in (0.0, MAX_SPEED):  # closed interval
        assert check_wind(wind) == wind
    words = "wind (W0) must be within [0, 60] m/s, got 60.5"
    with pytest.raises(ValueError, match=f"^{re.escape(words)}$"):
        check_wind(60.5)
    # None is no wind: a clear error, not a numpy TypeError
    with pytest.raises(ValueError, match=re.escape("wind (W0) must be finite, got None")):
        check_wind(None)
    with pytest.raises(ValueError, match=re.escape("delta (bridle angle) must be finite, got")):
        check_delta(None)
    for delta in (0.0, math.pi):  # open interval
        with pytest.raises(ValueError, match=re.escape("delta (bridle angle) must be within")):
            check_delta(delta)
    assert check_delta(1e-9) == 1e-9
    # without a unit, nothing stands between the range and the value
    with pytest.raises(ValueError, match=r"^x must be within \[0, 1\] *, got 5$"):
        check_in_range("x", 5, 0.0, 1.0)


def test_pose_of_a_given_bridle_and_line_in_plain_floats():
    params = KiteParams()
    gamma, theta, delta, r, l = 0.7, 0.3, 0.9, 1.3, 60.0
    pose = kite_pose(params, gamma, theta, delta, r=r, l=l)
    assert (pose.x, pose.z) == pytest.approx(
        (l * math.cos(gamma) + r * math.cos(delta - theta),
         l * math.sin(gamma) + r * math.sin(delta - theta)), rel=1e-15)
    # the simulator publishes it each tick: plain floats (SCALAR), no numpy scalars
    assert [type(v).__name__ for v in pose] == ["float"] * 7


def test_equilibria_of_a_longer_bridle_are_fixed_points_of_its_dynamics():
    """At r ≠ params.r (= 1 m, where σ = x_cp/r and x_cp·r agree) the equilibria are those of
    the bridle asked for: fixed points of state_derivative with that bridle, at rest."""
    params = KiteParams()
    delta, wind, r = math.radians(40), 6.0, 1.3
    found = equilibria(params, delta, wind, r=r)
    assert found
    for eq in found:
        assert eq.r == r
        assert pitch_balance(params, eq.theta, delta, wind, r=r) == pytest.approx(0.0, abs=1e-10)
        derivative = state_derivative(params, eq.state, Bridle(delta, r), wind)
        assert np.max(np.abs(derivative)) < 1e-9
        assert eq.altitude == pytest.approx(com_position(params, eq.state, Bridle(delta, r))[1],
                                            rel=1e-15)


def test_pitch_balance_and_line_angle_evaluate_symbolically():
    """Eqs. 23-24 through ``xp`` all the way down (compiled.py traces pitch_balance so): with
    CasADi symbols they are expressions that evaluate to the numpy values."""
    import casadi

    from kite_ros.model.casadi_math import CASADI

    params = KiteParams()
    theta = casadi.SX.sym("theta")
    delta, wind = math.radians(40), 6.0
    balance = casadi.Function("balance", [theta], [pitch_balance(params, theta, delta, wind,
                                                                 xp=CASADI)])
    angle = casadi.Function("angle", [theta], [line_angle(params, theta, wind, xp=CASADI)])
    for pitch in (-0.2, 0.1, 0.3, 0.6):  # the stalled pitch 0.6 too
        assert float(balance(pitch)) == pytest.approx(
            float(pitch_balance(params, pitch, delta, wind)), rel=1e-13, abs=1e-15)
        assert float(angle(pitch)) == pytest.approx(float(line_angle(params, pitch, wind)),
                                                    rel=1e-13, abs=1e-15)


def test_minimum_wind_scales_as_the_square_root_of_the_mass():
    """The equilibria depend on W0 through β = ρAW0²/(2mg) alone (eqs. 23-25), so the minimum
    wind scales as √m: a kite 36 times lighter needs a sixth of it, below 1 m/s here."""
    params = KiteParams()
    delta = math.radians(45)
    w_min = minimum_wind(params, delta)
    light = minimum_wind(params.with_(m=params.m / 36), delta)
    assert light < 1.0
    assert light == pytest.approx(w_min / 6, abs=2e-6)  # each bisection stops within 1e-6
    # at δ = 100° no wind holds the kite (measured up to 40 m/s): the search stops at its default
    words = "no equilibrium up to 40.0 m/s at delta = 100°"
    with pytest.raises(ValueError, match=re.escape(words)):
        minimum_wind(params, math.radians(100))


def test_grid_roots_on_a_grid_point_across_a_jump_and_at_scale():
    grid = np.linspace(0.0, 1.0, 11)  # 0.5 is one of its points, exactly
    assert grid_roots(lambda x: x - 0.5, grid) == [0.5]  # once, not from both its brackets
    assert grid_roots(lambda x: x, grid) == [0.0]  # on the first point
    # A jump is not a root: its residual is the jump, above 1e-9 of the bracket's values
    # (at least 1e-9 absolute).
    assert grid_roots(lambda x: np.where(x < 0.55, -1.0, 1.0), grid) == []
    assert grid_roots(lambda x: np.where(x < 0.55, -1.5e-9, 1.5e-9), grid) == []
    # the bracket's own two values set the scale, not a large value next to it
    assert grid_roots(lambda x: np.where(x < 0.55, -1.0, 1.0) + np.where(x > 0.65, 1e10, 0.0),
                      grid) == []
    # a steep function's root is kept: its residual is small against its values
    (root,) = grid_roots(lambda x: 1e12 * (x - 1 / 3), grid)
    assert root == pytest.approx(1 / 3, abs=1e-12)
    # a grid value of exactly 1 is no root: Brent's method finds the root 1e-10 beyond it
    (root,) = grid_roots(lambda x: 1e10 * (0.5 - x) + 1.0, grid)
    assert root == pytest.approx(0.5 + 1e-10, abs=1e-12)


def test_memoized_keeps_maxsize_results_and_computes_unhashable_arguments():
    calls = []

    @memoized(maxsize=2)
    def square(x):
        calls.append(x)
        return x * x

    assert [square(3), square(3)] == [9, 9] and calls == [3]
    square(4)
    square(5)  # the third distinct argument evicts the least recently used, 3
    assert square(3) == 9 and calls == [3, 4, 5, 3]
    assert square.cache_info().maxsize == 2
    square.cache_clear()
    assert square.cache_info().currsize == 0
    total = memoized(maxsize=1)(lambda values: sum(values))
    assert total([1, 2]) == 3  # a list cannot be hashed: computed, not cached


def _oscillator(omega, zeta):
    """The 2×2 companion block of q̈ + 2ζωq̇ + ω²q = 0."""
    return np.array([[0.0, 1.0], [-omega * omega, -2.0 * zeta * omega]])


@pytest.mark.parametrize(("zeta_pitch", "zeta_line"), [(0.3, 0.05), (1.5, 0.05), (2.0, 3.0)])
def test_eigenmodes_of_two_uncoupled_oscillators_are_their_closed_forms(zeta_pitch, zeta_line):
    """Γ and θ uncoupled: the pendulum mode is the line's oscillator (eigenvector on Γ alone),
    the pitch mode the bridle's; an overdamped mode reports its slower root."""
    def slowest(omega, zeta):
        root = np.sqrt(complex(zeta * zeta - 1.0))
        return -zeta * omega + omega * root if zeta > 1 else complex(-zeta * omega,
                                                                     omega * abs(root))

    w_line, w_pitch, l, r = 0.3, 16.0, 100.0, 1.0
    matrix = np.zeros((4, 4))
    matrix[:2, :2] = _oscillator(w_line, zeta_line)
    matrix[2:, 2:] = _oscillator(w_pitch, zeta_pitch)
    pitch, pendulum = eigenmodes(matrix, l, r)
    assert (pitch.name, pendulum.name) == ("pitch", "pendulum")
    assert pitch.eigenvalue == pytest.approx(slowest(w_pitch, zeta_pitch), rel=1e-12)
    assert pendulum.eigenvalue == pytest.approx(slowest(w_line, zeta_line), rel=1e-12)
    # each vector scaled to its own coordinate, the other one untouched
    np.testing.assert_allclose(pitch.vector[[0, 2]], [0.0, 1.0], atol=1e-12)
    np.testing.assert_allclose(pendulum.vector[[0, 2]], [1.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(pitch.vector[3], pitch.eigenvalue, rtol=1e-12)
    np.testing.assert_allclose(pendulum.vector[1], pendulum.eigenvalue, rtol=1e-12)


@pytest.mark.parametrize("pitch_of_line", [50.0, 90.0])
def test_eigenmodes_scale_each_vector_by_the_larger_of_l_gamma_and_r_theta(pitch_of_line):
    """A coupled system built from its modes, A = V Λ V⁻¹ with v = (q, λq) for q = (q_Γ, q_θ):
    each mode comes back with its eigenvalue and v / q_Γ if |q_Γ|·l ≥ |q_θ|·r, else v / q_θ.
    The pendulum mode's θ share (50 or 90 rad per rad of Γ, r = 1.3 m against l = 100 m) puts
    |q_θ|·r below and above |q_Γ|·l = 100."""
    l, r = 100.0, 1.3
    shapes = {"pendulum": (complex(-0.05, 0.3), np.array([1.0, pitch_of_line])),
              "pitch": (complex(-2.0, 15.0), np.array([0.001, 1.0]))}
    columns, values = [], []
    for lam, q in shapes.values():
        for root in (lam, lam.conjugate()):
            columns.append(np.array([q[0], root * q[0], q[1], root * q[1]]))
            values.append(root)
    vectors = np.array(columns).T
    matrix = (vectors @ np.diag(values) @ np.linalg.inv(vectors)).real
    found = {mode.name: mode for mode in eigenmodes(matrix, l, r)}
    assert list(found) == ["pitch", "pendulum"]
    for name, (lam, q) in shapes.items():
        mode = found[name]
        assert mode.eigenvalue == pytest.approx(lam, rel=1e-9)
        scale = q[0] if abs(q[0]) * l >= abs(q[1]) * r else q[1]
        np.testing.assert_allclose(mode.vector, [q[0] / scale, lam * q[0] / scale,
                                                 q[1] / scale, lam * q[1] / scale], rtol=1e-9)
