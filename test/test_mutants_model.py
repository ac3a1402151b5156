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
from types import SimpleNamespace

import numpy as np
import pytest
from test_dynamics_derivation import free_pendulum, reeled_line_energy

from kite_ros.aero import TabulatedAero
from kite_ros.model import (
    KiteParams,
    equilibria,
    equilibrium,
    kite_pose,
    line_angle,
    load_params,
    lowest_wind_for_line_angle,
    minimum_wind,
    pitch_balance,
    pitch_for_line_angle,
    simulate,
    useful_equilibrium,
)
from kite_ros.model.checks import check_delta, check_in_range, check_line_angle, check_wind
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
from kite_ros.model.integrate import (
    Schedule,
    Trajectory,
    _checked,
    _sample,
    as_schedule,
    flight_events,
    rk4_batch,
    rk4_step,
)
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


def test_grid_roots_refine_and_check_on_the_scalar_function_given():
    # The grid is scanned with the array function; the refinement and its residual check
    # call the scalar one (the model's own float path), not the array function on floats.
    grid = np.linspace(0.0, 3.0, 31)
    arrays, floats = [], []

    def function(x):
        arrays.append(np.ndim(x))
        return np.cos(x)

    def scalar(x):
        floats.append(x)
        return math.cos(x)

    (root,) = grid_roots(function, grid, scalar)
    assert root == pytest.approx(math.pi / 2, abs=1e-12)
    assert arrays == [1] and len(floats) > 2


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


def _modes_of_line_shares(modes, l, r):
    """A = V Λ V⁻¹ from (eigenvalue, line share) pairs: each vector (q, λq) with q = (q_Γ, 1)
    of line share |q_Γ|·l / (|q_Γ|·l + r) as given; a complex eigenvalue brings its conjugate."""
    columns, values = [], []
    for lam, share in modes:
        q = np.array([share * r / ((1.0 - share) * l), 1.0])
        for root in ((lam, lam.conjugate()) if isinstance(lam, complex) else (lam,)):
            columns.append(np.array([q[0], root * q[0], q[1], root * q[1]]))
            values.append(root)
    vectors = np.array(columns, dtype=complex).T
    return (vectors @ np.diag(values) @ np.linalg.inv(vectors)).real


@pytest.mark.parametrize(("modes", "pitch", "pendulum"), [
    # Two complex modes, the pendulum's the faster: the line shares alone name them.
    ([(complex(-0.5, 20.0), 0.6), (complex(-0.05, 0.3), 0.4)], complex(-0.05, 0.3),
     complex(-0.5, 20.0)),
    # An overdamped pitch pair of shares 0.02 and 0.9 (mean 0.46) below a pendulum of 0.5.
    ([(-3.0, 0.02), (-20.0, 0.9), (complex(-0.05, 0.3), 0.5)], -3.0, complex(-0.05, 0.3)),
    # An overdamped pendulum pair of shares 0.5 and 0.99 (mean 0.745) above a pitch of 0.74.
    ([(-0.2, 0.5), (-0.5, 0.99), (complex(-2.0, 15.0), 0.74)], complex(-2.0, 15.0), -0.2),
], ids=["complex", "overdamped_pitch", "overdamped_pendulum"])
def test_eigenmodes_name_the_mode_of_the_larger_mean_line_share_the_pendulum(modes, pitch,
                                                                             pendulum):
    """The line share |v_Γ|·l / (|v_Γ|·l + |v_θ|·r) of each eigenvector, averaged over a real
    pair, orders the modes, whatever their speeds: close shares, so that a share scaled by
    |λ|, by the vector's norm or by another power of l or r would order them otherwise."""
    l, r = 100.0, 1.3
    found = {mode.name: mode.eigenvalue for mode in eigenmodes(_modes_of_line_shares(modes, l, r),
                                                               l, r)}
    assert found["pitch"] == pytest.approx(pitch, rel=1e-9)
    assert found["pendulum"] == pytest.approx(pendulum, rel=1e-9)


# --- integrate.py -----------------------------------------------------------------------------
# The schedules, the two integration paths and their events against hand formulas: the RK4
# combination of state_derivative's stages, the central differences of a quartic, the grids the
# paths sample, the fields of a Trajectory against the schedules it was given.

DELTA_45 = math.radians(45)

#: SCALAR's functions, but not SCALAR: the model functions run their own bodies, not the kernels.
GENERIC = SimpleNamespace(**vars(SCALAR))


def test_a_number_a_function_and_a_schedule_as_schedules():
    constant = as_schedule(2)
    assert constant.constant is True
    assert [constant.value(t) for t in (0.0, 7.5)] == [2.0, 2.0]
    assert type(constant.value(1.0)) is float
    assert (constant.rate(3.0), constant.accel(3.0)) == (0.0, 0.0)
    quartic = as_schedule(lambda t: np.float64(t) ** 4)
    assert quartic.constant is False
    assert quartic.value(2.0) == 16.0 and type(quartic.value(2.0)) is float
    # Central differences of step h = 1e-4: (f(t+h) − f(t−h)) / 2h = 4t³ + 4th², exact but for
    # rounding (~1e-11 here), and (f(t+h) − 2f(t) + f(t−h)) / h² = 12t² + 2h² (rounding ~4e-7).
    h = 1e-4
    assert quartic.rate(2.0) == pytest.approx(32.0 + 8.0 * h * h, abs=1e-9)
    assert quartic.rate(-1.0) == pytest.approx(-4.0 - 4.0 * h * h, abs=1e-9)
    assert quartic.accel(2.0) == pytest.approx(48.0, abs=1e-6)
    assert quartic.accel(-1.0) == pytest.approx(12.0, abs=1e-6)
    assert as_schedule(quartic) is quartic


def test_checked_schedules_refuse_values_beyond_their_bounds_and_keep_the_rest():
    ramp = as_schedule(lambda t: t)
    checked = _checked(ramp, "x", (0.0, 1.0))
    assert (checked.value(0.0), checked.value(1.0), checked.value(0.5)) == (0.0, 1.0, 0.5)
    assert checked.rate is ramp.rate and checked.accel is ramp.accel
    assert checked.constant is False
    with pytest.raises(ValueError, match=r"^the x schedule returned 1\.5 at t = 1\.5 s$"):
        checked.value(1.5)
    with pytest.raises(ValueError, match=r"^the x schedule returned -0\.25 at t = -0\.25 s$"):
        checked.value(-0.25)
    undefined = _checked(as_schedule(lambda t: math.nan), "wind", (0.0, 1.0))
    with pytest.raises(ValueError, match=r"^the wind schedule returned nan at t = 0\.123457 s$"):
        undefined.value(0.1234567)
    constant = as_schedule(5.0)  # simulate checks a constant itself, once
    assert _checked(constant, "x", (0.0, 1.0)) is constant


def _eq45():
    params = KiteParams()
    return params, useful_equilibrium(params, DELTA_45, 6.0)


def test_simulate_refuses_bad_durations_steps_and_initial_states():
    params, eq = _eq45()
    for t_final in (0.0, -1.0, math.inf, math.nan):
        with pytest.raises(ValueError, match=rf"^t_final must be positive and finite, got "
                                             rf"{re.escape(str(t_final))}$"):
            simulate(params, t_final, DELTA_45, 6.0, x0=eq.state, dt=0.01)
    for dt in (0.0, -0.01, 1.5, math.inf, math.nan):
        with pytest.raises(ValueError, match=rf"^dt must be in \(0, 1\] s, got "
                                             rf"{re.escape(str(dt))}$"):
            simulate(params, 0.1, DELTA_45, 6.0, x0=eq.state, dt=dt)
    one = simulate(params, 0.5, DELTA_45, 6.0, x0=eq.state, dt=1.0)  # dt = 1 s is allowed
    assert one.t.tolist() == [0.0, 1.0]
    np.testing.assert_allclose(one.x[-1], eq.state, atol=1e-9)  # at rest, it stays there
    for x0 in ([0.9, 0.0, 0.1], [0.9, 0.0, 0.1, 0.0, 0.0], [0.9, math.inf, 0.1, 0.0]):
        with pytest.raises(ValueError, match=r"^x0 must be 4 finite numbers \(Γ, Γ̇, θ, θ̇\), "
                                             r"got \["):
            simulate(params, 0.1, DELTA_45, 6.0, x0=x0, dt=0.01)


def test_simulate_checks_each_schedule_by_its_name_and_bounds():
    params, eq = _eq45()

    def fly(**inputs):
        args = {"delta": DELTA_45, "wind": 6.0, **inputs}
        return simulate(params, 0.05, args.pop("delta"), args.pop("wind"), x0=eq.state, dt=0.01,
                        **args)

    def after(t0, before, later):
        return lambda t: before if t < t0 else later

    cases = [
        ({"delta": after(0.02, DELTA_45, 3.5)}, "the delta schedule returned 3.5 at t = 0.02 s"),
        ({"bridle_length": after(0.02, 1.0, 100.5)},
         "the r schedule returned 100.5 at t = 0.02 s"),
        ({"bridle_length": after(0.02, 1.0, -0.1)}, "the r schedule returned -0.1 at t = 0.02 s"),
        ({"l": after(0.02, 100.0, 0.5)}, "the l schedule returned 0.5 at t = 0.02 s"),
        ({"l": after(0.02, 100.0, 10000.5)}, "the l schedule returned 10000.5 at t = 0.02 s"),
        ({"wind": after(0.02, 6.0, 60.5)}, "the wind schedule returned 60.5 at t = 0.02 s"),
        ({"wind": after(0.02, 6.0, -0.5)}, "the wind schedule returned -0.5 at t = 0.02 s"),
        ({"wind": lambda t: t - 1.0}, "the wind schedule returned -1.0 at t = 0 s"),  # at once
        ({"l": lambda t: 1.0 + t}, "l must be within (1, 10000] m, got 1.0"),  # starts on r
        # constants, checked once: the line within (r, 10 km], the bridle within [0, l]
        ({"l": 1.0}, "l must be within (1, 10000] m, got 1.0"),
        ({"l": 10000.000000000002}, "l must be within (1, 10000] m, got 10000.000000000002"),
        ({"bridle_length": -0.5}, "bridle length r must be within [0, 100] m, got -0.5"),
        ({"bridle_length": 100.5}, "bridle length r must be within [0, 100] m, got 100.5"),
        ({"bridle_length": math.nan}, "bridle length r must be finite, got nan"),
        ({"delta": 0.0}, "delta"),
        ({"wind": 60.5}, "wind (W0) must be within [0, 60] m/s, got 60.5"),
    ]
    for inputs, words in cases:
        with pytest.raises(ValueError, match=re.escape(words)):
            fly(**inputs)
    # on their bounds, and within them, they fly
    assert fly(l=10000.0).l.tolist() == [10000.0] * 6
    assert fly(wind=after(0.02, 6.0, 60.0)).wind.tolist() == [6.0] * 2 + [60.0] * 4
    assert fly(wind=0.0).wind.tolist() == [0.0] * 6
    assert fly(bridle_length=lambda t: 0.9 + t).r == pytest.approx(0.9 + np.arange(6) * 0.01,
                                                                    rel=1e-15)


def test_a_run_without_x0_starts_at_the_equilibrium_of_its_inputs_at_zero():
    params = KiteParams()
    delta, wind, r = (lambda t: DELTA_45 + 0.1 * t), (lambda t: 6.0 + t), (lambda t: 1.2 - 0.1 * t)
    for dt in (0.01, None):
        traj = simulate(params, 0.05, delta, wind, dt=dt, bridle_length=r)
        eq = useful_equilibrium(params, DELTA_45, 6.0, 1.2)
        np.testing.assert_array_equal(traj.x[0], eq.state)


def test_the_fixed_step_grid_and_its_half_step_samples():
    params, eq = _eq45()
    asked = []

    def wind(t):
        asked.append(np.array(t, dtype=float))
        return 6.0 + 0.0 * np.asarray(t)

    traj = simulate(params, 0.3, DELTA_45, wind, x0=eq.state, dt=0.1)  # 0.3 / 0.1 = 2.99…96
    np.testing.assert_array_equal(traj.t, np.arange(4) * 0.1)
    # a vectorised profile is asked at t = 0 (checked), once at the 2n + 1 half steps and once
    # at the output times
    assert len(asked) == 3 and asked[0] == 0.0
    np.testing.assert_array_equal(asked[1], np.arange(7) * 0.05)
    np.testing.assert_array_equal(asked[2], traj.t)
    assert len(simulate(params, 1.0, DELTA_45, 6.0, x0=eq.state, dt=0.1).t) == 11  # 10.0…02
    short = simulate(params, 0.25, DELTA_45, 6.0, x0=eq.state, dt=0.1)
    np.testing.assert_array_equal(short.t, np.arange(4) * 0.1)  # the last step passes t_final


def test_wind_samples_of_numbers_and_of_profiles_of_arrays_or_floats():
    times = np.array([0.0, 0.25, 0.5, 0.75])
    assert _sample(6, times).tolist() == [6.0] * 4
    assert _sample(lambda t: 6.0 + t, times).tolist() == [6.0, 6.25, 6.5, 6.75]
    # a profile of floats only: asked at each time (its branch cannot take an array)
    assert _sample(lambda t: 6.0 if t < 0.5 else 7.0, times).tolist() == [6.0, 6.0, 7.0, 7.0]
    assert _sample(lambda t: math.sqrt(36.0 + t), times)[1] == math.sqrt(36.25)  # TypeError
    assert _sample(lambda t: 5.0, times).tolist() == [5.0] * 4  # one number for the array
    assert _sample(lambda t: np.full(times.shape, 0.0) + np.where(t > 0.6, MAX_SPEED, 0.0),
                   times).tolist() == [0.0, 0.0, 0.0, MAX_SPEED]  # both bounds included
    bad = lambda t: np.where(t > 0.6, -1.0, np.where(t > 0.4, 60.5, 6.0))  # noqa: E731
    with pytest.raises(ValueError, match=r"^the wind schedule returned 60\.5 at t = 0\.5 s$"):
        _sample(bad, times)
    with pytest.raises(ValueError, match=r"^the wind schedule returned nan at t = 0\.25 s$"):
        _sample(lambda t: math.nan if t > 0.1 else 6.0, times)
    # whole numbers come back as floats, and a single time of a profile of floats is its value
    assert _sample(lambda t: np.full(t.shape, 6), times).dtype == np.float64
    assert _sample(lambda t: math.sqrt(36.0 + t), np.array([0.25])).tolist() == [math.sqrt(36.25)]


def _rk4_by_hand(params, x, dt, bridles, winds):
    """Classical RK4 written out: stages at the start, twice the middle, the end; 1-2-2-1 / 6."""
    x = np.array(x, dtype=float)
    k1 = np.array(state_derivative(params, tuple(x), bridles[0], winds[0], GENERIC))
    k2 = np.array(state_derivative(params, tuple(x + dt / 2 * k1), bridles[1], winds[1], GENERIC))
    k3 = np.array(state_derivative(params, tuple(x + dt / 2 * k2), bridles[1], winds[1], GENERIC))
    k4 = np.array(state_derivative(params, tuple(x + dt * k3), bridles[2], winds[2], GENERIC))
    return x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)


@pytest.mark.parametrize("line", [None, 97.0], ids=["fixed_line", "winch"])
def test_one_rk4_step_is_the_classical_formula_on_its_three_inputs(line):
    params = KiteParams()
    x, dt = (0.9, 0.05, 0.3, -0.4), 0.02
    moving = {} if line is None else {"l_rate": 0.7, "l_accel": -0.3}
    bridles = tuple(Bridle(0.8 + 0.01 * k, 1.0 + 0.02 * k, 0.3 - 0.1 * k, 2.0 * k, -0.1, 0.5,
                           None if line is None else line + 0.1 * k, **moving) for k in range(3))
    winds = (6.0, 6.5, 7.5)
    expected = _rk4_by_hand(params, x, dt, bridles, winds)
    generic = rk4_step(params, x, dt, bridles, winds, GENERIC)
    np.testing.assert_allclose(generic, expected, rtol=1e-14, atol=1e-15)
    # the kernel of SCALAR is the function's own body traced: the same floats, bit for bit
    assert rk4_step(params, x, dt, bridles, winds) == generic
    assert [type(v) for v in rk4_step(params, x, dt, bridles, winds)] == [float] * 4
    # numpy: two kites at once, each its own step
    other = (1.1, -0.2, 0.2, 0.3)
    stacked = tuple(np.array(pair) for pair in zip(x, other))
    both = rk4_step(params, stacked, dt, bridles, winds, np)
    np.testing.assert_allclose(np.array(both)[:, 0], expected, rtol=1e-13, atol=1e-14)
    np.testing.assert_allclose(np.array(both)[:, 1],
                               _rk4_by_hand(params, other, dt, bridles, winds),
                               rtol=1e-13, atol=1e-14)


@pytest.mark.parametrize("line", [None, 97.0], ids=["fixed_line", "winch"])
def test_scalar_steps_and_events_run_their_kernels(monkeypatch, line):
    """With SCALAR, rk4_step and flight_events run as traced straight-line code (the
    simulator's speed): once traced, a call evaluates no model function."""
    from kite_ros.model import integrate

    params = KiteParams()
    x = (0.9, 0.05, 0.3, -0.4)
    bridle = Bridle(0.8, 1.0, l=line)
    rk4_step(params, x, 0.01, (bridle,) * 3, (6.0,) * 3)  # traced here, if not before
    flight_events(params, x, bridle, 6.0, SCALAR)
    calls = []

    def counted(function):
        def wrapper(*args, **kwargs):
            calls.append(function.__name__)
            return function(*args, **kwargs)
        return wrapper

    for name in ("state_derivative", "airflow", "com_position"):
        monkeypatch.setattr(integrate, name, counted(getattr(integrate, name)))
    step = rk4_step(params, x, 0.01, (bridle,) * 3, (6.0,) * 3)
    events = flight_events(params, x, bridle, 6.0, SCALAR)
    assert calls == []
    assert step == rk4_step(params, x, 0.01, (bridle,) * 3, (6.0,) * 3, GENERIC)
    assert events == flight_events(params, x, bridle, 6.0, GENERIC)
    assert calls == ["state_derivative"] * 4 + ["airflow", "com_position"]  # the generic path


def test_flight_events_are_the_stall_margin_the_zenith_angle_and_the_height():
    params = KiteParams()
    x = np.array([[0.9, 1.5, -0.01], [0.0, 0.1, -2.0], [0.3, 0.5, 0.2], [0.0, -1.0, 0.4]])
    bridle = Bridle(np.array([0.8, 0.9, 0.7]), np.array([1.0, 1.2, 0.9]),
                    l=np.array([100.0, 50.0, 20.0]))
    wind = np.array([6.0, 8.0, 3.0])
    events = flight_events(params, x, bridle, wind)
    _, alpha = airflow(params, x, bridle, wind)
    np.testing.assert_allclose(events["stall"], params.alpha_stall - np.abs(alpha), rtol=1e-15)
    np.testing.assert_allclose(events["zenith"], math.pi / 2 - x[0], rtol=1e-15)
    height = bridle.l * np.sin(x[0]) + bridle.r * np.sin(bridle.delta - x[2])
    np.testing.assert_allclose(events["ground"], height, rtol=1e-14)
    for k in range(3):  # one kite at a time in floats: the same three numbers
        one = flight_events(params, tuple(x[:, k]), Bridle(*(f[k] for f in bridle[:2]),
                                                           l=bridle.l[k]), wind[k], SCALAR)
        assert list(one) == ["stall", "zenith", "ground"]
        assert [one[n] for n in one] == pytest.approx([events[n][k] for n in one], rel=1e-13)


def test_batch_of_kites_in_a_wind_of_time_against_single_kites():
    """rk4_batch takes the wind at t, t + dt/2 and t + dt of each step; a non-integer r."""
    params = KiteParams(r=1.3)
    deltas = [1, 1]  # ints, as a person might pass them: taken as floats (rad)
    x0 = np.stack([useful_equilibrium(params, 1.0, 6.0).state + [0.02 * k, 0, 0, 0]
                   for k in range(2)], axis=1)

    def wind(t):
        return 6.0 + 2.0 * math.sin(3.0 * t)

    times, states = rk4_batch(params, x0, 1.0, 0.01, deltas,
                              lambda t: np.array([wind(t), wind(t) + 1.0]))
    np.testing.assert_array_equal(times, np.arange(101) * 0.01)
    assert states.shape == (101, 4, 2)
    for k in range(2):
        single = simulate(params, 1.0, 1.0, (lambda t, k=k: wind(t) + k), x0=x0[:, k], dt=0.01)
        np.testing.assert_allclose(states[:, :, k], single.x, rtol=0, atol=1e-12)
    # a wind given as a number
    _, steady = rk4_batch(params, x0, 0.1, 0.01, deltas, 6.0)
    single = simulate(params, 0.1, 1.0, 6.0, x0=x0[:, 1], dt=0.01)
    np.testing.assert_allclose(steady[:, :, 1], single.x, rtol=0, atol=1e-12)


@pytest.mark.parametrize("winch", [False, True], ids=["fixed_line", "winch"])
@pytest.mark.parametrize("dt", [0.01, None], ids=["fixed", "adaptive"])
def test_a_trajectory_holds_the_inputs_it_flew(dt, winch):
    """δ, r, l and W0 of each sample are the schedules' values; the tension is the line's with
    the schedules' rates; the altitude is l·sin Γ + r·sin(δ − θ)."""
    params, eq = _eq45()
    schedules = [_moving(DELTA_45, 0.02, 2.0), _moving(1.0, 0.02, 2.0)]
    if winch:
        schedules.append(_moving(100.0, 0.5, 2.0))
    delta, r = schedules[:2]

    def wind(t):
        return 6.0 + 0.5 * np.sin(t)

    traj = simulate(params, 0.5, delta, wind, x0=eq.state, dt=dt, bridle_length=r,
                    l=schedules[2] if winch else None, max_step=0.1)
    t, x = traj
    assert t is traj.t and x is traj.x
    n = 51 if dt else 6
    np.testing.assert_allclose(t, np.linspace(0.0, 0.5, n), rtol=1e-15, atol=1e-15)
    assert traj.params is params and traj.events == [] and traj.ended_by is None
    np.testing.assert_array_equal(traj.delta, [delta.value(s) for s in t])
    np.testing.assert_array_equal(traj.r, [r.value(s) for s in t])
    np.testing.assert_array_equal(traj.l, [schedules[2].value(s) for s in t] if winch
                                  else [100.0] * n)
    np.testing.assert_array_equal(traj.wind, wind(t))
    for k in (0, n // 2, n - 1):
        assert traj.tension[k] == pytest.approx(line_tension(
            params, tuple(x[k]), _inputs_at(t[k], schedules), wind(t[k]), GENERIC), rel=1e-12)
    height = traj.l * np.sin(x[:, 0]) + traj.r * np.sin(traj.delta - x[:, 2])
    np.testing.assert_allclose(traj.altitude, height, rtol=1e-14)
    assert traj.altitude[0] > 60.0


def test_a_trajectory_built_without_a_line_has_the_kites():
    params = KiteParams(l=80.0)
    one = np.zeros(1)
    built = Trajectory(np.arange(3.0), np.zeros((3, 4)), np.ones(3), np.ones(3), np.ones(3),
                       params)
    assert built.l.tolist() == [80.0] * 3 and built.tension.size == 0
    single = Trajectory(one, np.zeros((1, 4)), one, one, one, params, l=np.array([50.0]))
    assert single.l.tolist() == [50.0]


def test_the_adaptive_output_grid_is_every_max_step_at_most():
    params, eq = _eq45()
    grid = simulate(params, 1.0, DELTA_45, 6.0, x0=eq.state, max_step=0.1).t
    np.testing.assert_allclose(grid, np.linspace(0.0, 1.0, 11), rtol=0, atol=1e-15)
    assert len(simulate(params, 0.95, DELTA_45, 6.0, x0=eq.state, max_step=0.1).t) == 11
    assert simulate(params, 0.05, DELTA_45, 6.0, x0=eq.state, max_step=0.2).t.tolist() == [
        0.0, 0.05]


@pytest.mark.parametrize("dt", [0.001, None], ids=["fixed", "adaptive"])
def test_events_are_the_sign_changes_of_the_event_functions(dt):
    """A nose-up kick stalls the kite and unstalls it; with no wind it then falls. Each event
    is a sign change of flight_events between two output samples (the fixed path reports it
    at the step that crossed, the adaptive path at its root, between the samples)."""
    params, eq = _eq45()
    traj = simulate(params, 30.0, DELTA_45, lambda t: 6.0 if t < 1.0 else 0.0,
                    x0=eq.state + [0, 0, 0, 8.0], dt=dt, max_step=0.01)
    assert traj.ended_by == "ground"
    names = [name for _, name in traj.events]
    assert names.count("stall") >= 2 and names[-1] == "ground" and "zenith" not in names
    times = [te for te, _ in traj.events]
    assert times == sorted(times) and times[-1] == traj.t[-1]
    values = flight_events(params, traj.x.T, Bridle(traj.delta, traj.r), traj.wind)
    for name in ("stall", "ground"):
        crossings = np.nonzero(np.diff(values[name] > 0))[0]
        found = [te for te, n in traj.events if n == name]
        if dt is None:  # the root is between the samples, the last (terminal) one on it
            assert len(found) == len(crossings) or name == "ground"
            for te, i in zip(found, crossings):
                assert traj.t[i] <= te <= traj.t[i + 1]
        else:
            np.testing.assert_array_equal(found, traj.t[crossings + 1])
    assert traj.altitude[-1] == pytest.approx(0.0, abs=1e-6 if dt is None else 0.05)
    if dt is None:
        assert np.all(np.diff(traj.t) > 0)


def test_a_state_that_overflows_stops_the_fixed_step_path_with_its_time():
    params, _ = _eq45()
    with pytest.raises(FloatingPointError,
                       match=r"^the state became non-finite at t = 0\.01 s$"):
        simulate(params, 0.05, DELTA_45, 6.0, x0=[0.5, 1e155, 0.3, 0.0], dt=0.01)


def _moving(value, amplitude, w):
    return Schedule(lambda t: value + amplitude * math.sin(w * t),
                    lambda t: amplitude * w * math.cos(w * t),
                    lambda t: -amplitude * w * w * math.sin(w * t))


def _inputs_at(t, schedules):
    """The Bridle of the schedules (δ, r[, l]) at t: each value with its rate and acceleration."""
    (d, dd, ddd), (r, dr, ddr), *line = [(s.value(t), s.rate(t), s.accel(t)) for s in schedules]
    return Bridle(d, r, dd, ddd, dr, ddr, *(line[0] if line else ()))


@pytest.mark.parametrize("winch", [False, True], ids=["fixed_line", "winch"])
def test_both_paths_fly_the_schedules_values_and_rates(winch):
    """The fixed path is RK4 on the inputs at t, t + dt/2, t + dt, each rate and acceleration
    as its schedule gives it; DOP853 at tight tolerances agrees with RK4 at a 1 ms step."""
    params, eq = _eq45()
    schedules = [_moving(DELTA_45, 0.05, 3.0), _moving(1.0, 0.05, 2.0)]
    if winch:
        schedules.append(_moving(100.0, 1.0, 1.5))
    line = {"l": schedules[2]} if winch else {}

    def wind(t):
        return 6.0 + 0.5 * math.sin(t)

    def by_hand(t_final, dt):
        x, out = tuple(eq.state), [tuple(eq.state)]
        for i in range(round(t_final / dt)):
            t = i * dt
            x = tuple(_rk4_by_hand(params, x, dt, [_inputs_at(s, schedules)
                                                   for s in (t, t + dt / 2, t + dt)],
                                   [wind(t), wind(t + dt / 2), wind(t + dt)]))
            out.append(x)
        return np.array(out)

    fixed = simulate(params, 0.05, schedules[0], wind, x0=eq.state, dt=0.01,
                     bridle_length=schedules[1], **line)
    np.testing.assert_allclose(fixed.x, by_hand(0.05, 0.01), rtol=1e-13, atol=1e-13)
    adaptive = simulate(params, 0.5, schedules[0], wind, x0=eq.state, bridle_length=schedules[1],
                        max_step=0.1, rtol=1e-11, atol=1e-12, **line)
    reference = by_hand(0.5, 0.001)[::100]
    # measured: within 1e-9 (θ̇ of the winch case; RK4's own error at 1 ms), 4e-11 without it
    np.testing.assert_allclose(adaptive.x, reference, rtol=0, atol=1e-8)
    # the defaults: output every 0.05 s, rtol 1e-9 and atol 1e-11 (measured within 5.7e-8)
    default = simulate(params, 0.5, schedules[0], wind, x0=eq.state, bridle_length=schedules[1],
                       **line)
    np.testing.assert_allclose(default.t, np.linspace(0.0, 0.5, 11), rtol=0, atol=1e-15)
    np.testing.assert_allclose(default.x[::2], reference, rtol=0, atol=2e-7)
    assert np.max(np.abs(reference[:, 3])) > 0.05  # the bridle's motion moves the kite


def test_the_first_step_that_crosses_an_event_reports_it():
    """The event functions' signs at the start are taken with the start's inputs: a bridle
    that swings the kite's centre of mass below the ground within the first half step (z =
    l·sin Γ + r·sin(δ − θ): 0.1 + sin(0.1) > 0 at δ(0) = 0.6, 0.1 + sin(−0.15) < 0 at δ(dt/2))
    is reported at the first step."""
    params = KiteParams()
    traj = simulate(params, 0.01, lambda t: 0.6 - 50.0 * t, 6.0, x0=[0.001, 0.0, 0.5, 0.0],
                    dt=0.01)
    assert traj.events == [(0.01, "ground")] and traj.ended_by == "ground"


@pytest.mark.parametrize("dt", [0.01, None], ids=["fixed", "adaptive"])
def test_a_constant_line_flies_as_the_kite_of_that_line(dt):
    params, eq = _eq45()
    x0 = eq.state + [0.05, 0.0, 0.0, 0.0]
    reeled = simulate(params, 1.0, DELTA_45, 6.0, x0=x0, dt=dt, l=80.0, max_step=0.1)
    shorter = simulate(params.with_(l=80.0), 1.0, DELTA_45, 6.0, x0=x0, dt=dt, max_step=0.1)
    np.testing.assert_allclose(reeled.x, shorter.x, rtol=0, atol=1e-10)
    assert np.ptp(reeled.x[:, 0]) > 1e-3  # it swings (at the 80 m line's rate, not 100 m's)


@pytest.mark.parametrize("function", [pitch_balance, line_angle])
def test_the_equilibrium_residuals_on_floats_run_their_traced_kernel(monkeypatch, function):
    # On floats (SCALAR) eq. 23's residual and eq. 24's line angle run as the straight-line
    # kernel traced from themselves (test_scalar_kernels: the same floats bit for bit): each
    # asks for its kernel, of its own function, on the kite, a float per input and the fixed
    # line, and returns that kernel's one output.
    calls = []

    def kernel(*inputs):
        return (sum(inputs),)

    monkeypatch.setattr("kite_ros.model.equilibrium.scalar_kernel",
                        lambda *arguments: calls.append(arguments) or kernel)
    params = KiteParams()
    inputs = (0.1, 0.9, 7.0, 1.2) if function is pitch_balance else (0.1, 7.0)
    assert function(params, *inputs, xp=SCALAR) == sum(inputs)
    ((traced, kite, layout, fixed_line, outputs),) = calls
    assert (traced, kite, layout, fixed_line) == (function, params, ("float",) * len(inputs), True)
    assert outputs(2.5) == (2.5,)
    if function is pitch_balance:  # r left out is params.r
        assert pitch_balance(params, 0.1, 0.9, 7.0, xp=SCALAR) == 0.1 + 0.9 + 7.0 + params.r


def test_equilibria_refine_their_pitches_on_eq_23_on_floats(monkeypatch):
    # The pitch grid is scanned on arrays; each root is refined by eq. 23's residual on floats
    # (xp=SCALAR: its traced kernel), at the kite's δ, W0 and r.
    scalars, kinds = [], []
    iter_roots, balance = equilibrium.iter_roots, equilibrium.pitch_balance

    def spied_roots(function, grid, scalar=None):
        scalars.append(scalar)
        return iter_roots(function, grid, scalar)

    def spied_balance(params, theta, delta, wind, r=None, xp=np):
        kinds.append(xp)
        return balance(params, theta, delta, wind, r, xp)

    monkeypatch.setattr(equilibrium, "iter_roots", spied_roots)
    monkeypatch.setattr(equilibrium, "pitch_balance", spied_balance)
    params = KiteParams()
    (eq,) = equilibria(params, math.radians(55.0), 7.0, 1.1)
    (scalar,) = scalars
    kinds.clear()
    assert scalar(eq.theta) == balance(params, eq.theta, math.radians(55.0), 7.0, 1.1, SCALAR)
    assert kinds == [SCALAR]


def test_the_first_steps_event_signs_are_taken_at_the_starts_wind():
    # Moving back along the wind at 2 m/s (l·Γ̇) in a 3 m/s wind, the kite is past the stall;
    # a wind of 12 m/s from a quarter step on puts it below: a stall crossing at the first
    # step's end, seen against the start's wind, not the mid-step one.
    params = KiteParams()
    x0 = (1.0, -0.02, 0.2, 0.0)
    dt = 0.01
    trajectory = simulate(params, 2 * dt, math.radians(55.0),
                          lambda t: np.where(np.asarray(t) < dt / 4, 3.0, 12.0), x0, dt=dt)
    assert trajectory.events == [(dt, "stall")]


def test_the_adaptive_path_of_a_kite_without_a_kernel_flies_its_own_wind():
    # Tabulated aerodynamics have no traced kernel: the adaptive path's right-hand side is the
    # model on floats, at each time's wind. Against the fixed RK4 step of 1 ms in a wind of
    # time: measured 1.3e-12 apart after 2 s.
    alpha = np.radians(np.linspace(-90.0, 90.0, 37))
    params = KiteParams(aero=TabulatedAero(alpha, *KiteParams().aero.coefficients(alpha)))
    eq = useful_equilibrium(params, math.radians(55.0), 7.0)
    x0 = eq.state + np.array([0.0, 0.05, 0.0, 0.0])

    def gusty(t):
        return 7.0 + 0.5 * np.sin(np.asarray(t))

    adaptive = simulate(params, 2.0, math.radians(55.0), gusty, x0)
    fixed = simulate(params, 2.0, math.radians(55.0), gusty, x0, dt=1e-3)
    assert adaptive.t[-1] == fixed.t[-1] == 2.0
    assert np.abs(adaptive.x[-1] - fixed.x[-1]).max() < 1e-9


@pytest.mark.parametrize("line", [None, 104.0], ids=["fixed_line", "winch"])
@pytest.mark.parametrize("function", [state_derivative, line_tension])
def test_the_model_on_floats_runs_its_traced_kernel(monkeypatch, function, line):
    # On floats (SCALAR) the right-hand side and the line tension run as the kernel traced from
    # themselves (test_scalar_kernels: bit for bit): each asks for its kernel, of its own
    # function, on the kite, with the state, the bridle and the wind, on the fixed line when
    # the bridle carries none; the kernel takes the state's, the bridle's and the wind's floats.
    calls, inputs = [], []

    def kernel(*values):
        inputs.append(values)
        return (1.5, 2.5, 3.5, 4.5)

    monkeypatch.setattr("kite_ros.model.dynamics.scalar_kernel",
                        lambda *arguments: calls.append(arguments) or kernel)
    params = KiteParams()
    x, bridle = (0.9, 0.1, 0.2, -0.3), Bridle(0.8, 1.1, l=line)
    got = function(params, x, bridle, 7.0, SCALAR)
    assert got == ((1.5, 2.5, 3.5, 4.5) if function is state_derivative else 1.5)
    ((traced, kite, layout, fixed_line, *outputs),) = calls
    assert (traced, kite, layout, fixed_line) == (function, params, ("state", "bridle", "float"),
                                                  line is None)
    assert inputs == [(*x, *bridle, 7.0)]
    if function is line_tension:
        assert outputs[0](2.5) == (2.5,)


def test_grid_roots_refines_a_root_to_half_its_tolerance():
    """brentq at xtol = 1e-12 ends with a step of xtol/2 towards the root, which leaves it
    within 5e-13 of it (``_ROOT_TOL``, not brentq's default 2e-12): roots of
    1e-4·sign(x − c)·√|x − c| (brentq approaches such a root in its slow steps; the scale
    keeps |f| at the root below grid_roots' check) at 30 places across the grid's cells."""
    grid = np.linspace(0.0, 1.0, 11)
    for k in range(30):
        c = 0.1 + k / 37

        def f(x, c=c):
            return 1e-4 * np.sign(x - c) * np.sqrt(np.abs(x - c))

        def f_scalar(x, c=c):
            return 1e-4 * math.copysign(math.sqrt(abs(x - c)), x - c)

        roots = grid_roots(f, grid, f_scalar)
        assert len(roots) == 1 and abs(roots[0] - c) <= 5e-13, (c, roots)


def test_the_adaptive_path_is_eighth_order_on_steps_of_at_most_max_step():
    """At loose tolerances (rtol 1e-4, atol 1e-7) the steps are those of max_step (0.05 s),
    and DOP853 (eighth order) on them is far more accurate than asked: Γ and Γ̇ of a swing
    (the 7 m/s trim of δ = 55°, Γ 0.2 rad and θ 0.1 rad off) within 1e-9 of the same flight
    at rtol 1e-13 (measured 1.1e-10 and 1.6e-10; RK45, fifth order, 3.6e-7 and 2.4e-7)."""
    params = KiteParams()
    delta = math.radians(55.0)
    x0 = np.array(useful_equilibrium(params, delta, 7.0).state) + [0.2, 0.0, 0.1, 0.0]
    reference = simulate(params, 2.0, delta, 7.0, x0, rtol=1e-13, atol=1e-15)
    loose = simulate(params, 2.0, delta, 7.0, x0, rtol=1e-4, atol=1e-7)
    assert np.array_equal(loose.t, reference.t) and loose.t.size == 41
    assert np.max(np.abs(loose.x[:, :2] - reference.x[:, :2])) < 1e-9


def test_the_adaptive_path_flies_a_gust_shorter_than_its_steps_in_steady_flight():
    """From the 7 m/s trim of δ = 55° DOP853's error estimate would let its steps grow past a
    second (1.19 s at the first); max_step (0.05 s) keeps them short enough to see a 0.2 s gust
    of +3 m/s at 0.45 s: against the fixed 1 ms RK4 step through the same gust, Γ within
    1e-5 rad and Γ̇ within 1e-4 rad/s (measured 1.4e-6 and 2.4e-5; the gust moves Γ by
    4e-3 rad)."""
    params = KiteParams()
    delta = math.radians(55.0)

    def gust(t):
        return 7.0 + (3.0 if 0.45 <= t < 0.65 else 0.0)

    fixed = simulate(params, 2.0, delta, gust, dt=1e-3)
    adaptive = simulate(params, 2.0, delta, gust)
    calm = simulate(params, 2.0, delta, 7.0)
    at = np.rint(adaptive.t / 1e-3).astype(int)
    assert np.allclose(fixed.t[at], adaptive.t, rtol=0, atol=1e-12)
    assert np.max(np.abs(fixed.x[at, 0] - adaptive.x[:, 0])) < 1e-5
    assert np.max(np.abs(fixed.x[at, 1] - adaptive.x[:, 1])) < 1e-4
    assert np.max(np.abs(calm.x[:, 0] - adaptive.x[:, 0])) > 2e-3


@pytest.mark.parametrize("gamma", [0.0, -0.1, math.pi / 2, 2.0, math.nan, -math.inf])
def test_a_line_angle_outside_0_to_90_degrees_is_refused_by_its_exact_message(gamma):
    """check_line_angle refuses Γ ≤ 0, Γ ≥ 90° and NaN, and so do its callers,
    pitch_for_line_angle and lowest_wind_for_line_angle, first (no other test of the model
    selection calls any of the three)."""
    message = (r"^line angle must be within \(0°, 90°\), got "
               + re.escape(f"{math.degrees(gamma):.6g}") + "°$")
    with pytest.raises(ValueError, match=message):
        check_line_angle(gamma)
    with pytest.raises(ValueError, match=message):
        pitch_for_line_angle(KiteParams(), gamma, 7.0)
    with pytest.raises(ValueError, match=message):
        lowest_wind_for_line_angle(KiteParams(), gamma)


def test_a_line_angle_just_inside_its_range_is_taken_as_it_is():
    """Γ = 1e-9 rad and 90° − 1e-9 rad pass check_line_angle unchanged (the same object);
    pitch_for_line_angle then solves eq. 24 (the pitch's line angle is Γ) and refuses 90° −
    1e-9 rad for want of an unstalled pitch, not for its range."""
    params = KiteParams()
    for gamma in (1e-9, math.pi / 2 - 1e-9, 1.2):
        assert check_line_angle(gamma) is gamma
    theta = pitch_for_line_angle(params, 1e-9, 7.0)
    assert float(line_angle(params, theta, 7.0)) == pytest.approx(1e-9, abs=1e-12)
    with pytest.raises(ValueError, match=r"^no unstalled pitch gives a line angle of 90° at "
                                         r"wind = 7 m/s$"):
        pitch_for_line_angle(params, math.pi / 2 - 1e-9, 7.0)
    wind, theta = lowest_wind_for_line_angle(params, 1.2)
    assert float(line_angle(params, theta, wind)) == pytest.approx(1.2, abs=1e-9)
