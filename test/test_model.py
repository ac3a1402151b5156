"""The pure model: parameters, aerodynamics, equilibria, integration, pose, bad input."""

from __future__ import annotations

import math
import re
import subprocess
import sys
from dataclasses import replace

import numpy as np
import pytest
import yaml

from kite_ros.aero import FlatPlateAero, LinearAero, TabulatedAero, aero_from_dict
from kite_ros.model import (
    Bridle,
    KiteParams,
    as_schedule,
    equilibria,
    jacobian,
    kite_pose,
    line_angle,
    load_params,
    minimum_wind,
    modes,
    pitch_balance,
    rk4_batch,
    simulate,
    state_derivative,
    useful_equilibrium,
)
from kite_ros.model.scalar_math import SCALAR
from kite_ros.ros_env import config_dir

DELTA_45 = math.radians(45.0)


# --- parameters -------------------------------------------------------------------------------


def test_defaults_are_table_1():
    p = KiteParams()
    assert (p.m, p.c, p.A, p.r_g, p.r, p.l, p.x_com, p.rho, p.g) == (
        0.3, 0.8, 0.48, 0.19, 1.0, 100.0, 0.4, 1.225, 9.8,
    )  # fmt: skip
    assert p.inertia == pytest.approx(0.3 * 0.19**2)


@pytest.mark.parametrize(
    ("field", "value", "words"),
    [
        ("m", -1.0, "m must be positive"),
        ("A", float("nan"), "A must be finite"),
        ("l", 0.5, "r (bridle"),
        ("x_com", 0.9, "x_com must lie within the chord"),
        ("rho", "heavy", "rho must be a number"),
    ],
)
def test_bad_parameters_name_the_field(field, value, words):
    with pytest.raises(ValueError, match=re.escape(words)):
        KiteParams(**{field: value})


def test_shipped_table1_file_loads_to_the_defaults():
    path = config_dir() / "kite_table1.yaml"
    if not path.exists():
        pytest.skip("config/kite_table1.yaml is written with the simulator node")
    assert load_params(path) == KiteParams()


def test_load_params_from_yaml(tmp_path):
    path = tmp_path / "kite.yaml"
    path.write_text(
        yaml.safe_dump(
            {"kite": {"m": 0.35, "aero": {"model": "flat_plate", "alpha_stall_deg": 25.0}}}
        )
    )
    p = load_params(path)
    assert p.m == 0.35 and p.c == 0.8
    assert p.alpha_stall == pytest.approx(math.radians(25.0))


@pytest.mark.parametrize(
    ("text", "words"),
    [
        ("kite: {mass: 1}", "unknown kite parameter(s): mass"),
        ("kite: {m: -2}", "m must be positive"),
        ("kite: [1, 2", "cannot read kite parameters"),
        ("kite: {aero: {model: wing}}", "aero.model must be one of"),
        ("kite: {aero: {model: linear, alpha_stall_deg: 3}}", "unknown aero parameter(s)"),
        ("- 1\n- 2", "expected a mapping"),
    ],
)
def test_broken_parameter_files_give_clear_errors(tmp_path, text, words):
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    with pytest.raises(ValueError, match=re.escape(words)) as info:
        load_params(path)
    assert str(path) in str(info.value)


def test_missing_parameter_file_is_a_clear_error(tmp_path):
    with pytest.raises(ValueError, match="cannot read kite parameters"):
        load_params(tmp_path / "nowhere.yaml")


# --- aerodynamics -----------------------------------------------------------------------------


def test_flat_plate_attached_flow_is_the_linear_law_and_stall_drops_it():
    plate = FlatPlateAero()
    linear = plate.attached
    alpha = np.radians(np.linspace(-29, 29, 59))
    np.testing.assert_allclose(plate.coefficients(alpha)[0], linear.coefficients(alpha)[0])
    np.testing.assert_allclose(plate.coefficients(alpha)[1], linear.coefficients(alpha)[1])
    below, above = plate.coefficients(
        np.array([plate.alpha_stall - 1e-9, plate.alpha_stall + 1e-9])
    )[0]
    assert above < below  # the stall discontinuity
    assert plate.coefficients(math.pi / 2)[0] == pytest.approx(plate.cn_90)
    assert plate.coefficients(math.pi / 2)[1] == pytest.approx(0.5)  # broadside: mid-chord


@pytest.mark.parametrize("aero", [FlatPlateAero(), LinearAero()])
def test_coefficients_are_odd_and_even_and_scalar_equals_vector(aero):
    alpha = np.radians(np.linspace(0, 89, 90))
    cn, xcop = aero.coefficients(alpha)
    cn_neg, xcop_neg = aero.coefficients(-alpha)
    np.testing.assert_allclose(cn_neg, -cn)
    np.testing.assert_allclose(xcop_neg, xcop)
    for a, c, x in zip(alpha, cn, xcop):
        assert aero.coefficients(float(a), SCALAR) == pytest.approx((c, x), rel=1e-14)


def test_tabulated_aero_interpolates_and_validates():
    table = TabulatedAero(alpha=[0.0, 0.2, 0.4], cn=[0.0, 0.5, 0.6], xcop_over_c=[0.2, 0.3, 0.4])
    assert table.coefficients(0.1) == pytest.approx((0.25, 0.25))
    assert table.coefficients(0.1, SCALAR) == pytest.approx((0.25, 0.25))
    assert table.coefficients(1.0) == pytest.approx((0.6, 0.4))  # held past the end
    with pytest.raises(ValueError, match="strictly increasing"):
        TabulatedAero(alpha=[0.0, 0.0, 1.0], cn=[0, 1, 2], xcop_over_c=[0, 0, 0])
    with pytest.raises(ValueError, match="same length"):
        TabulatedAero(alpha=[0.0, 1.0], cn=[0, 1, 2], xcop_over_c=[0, 0])
    with pytest.raises(ValueError, match="cn must be finite"):
        TabulatedAero(alpha=[0.0, 1.0], cn=[0, float("nan")], xcop_over_c=[0, 0])
    spec = aero_from_dict(
        {
            "model": "tabulated",
            "alpha_deg": [0, 10, 20],
            "cn": [0, 0.4, 0.7],
            "xcop_over_c": [0.2] * 3,
        }
    )
    assert spec.coefficients(math.radians(5))[0] == pytest.approx(0.2)


def test_a_tabulated_copy_of_the_flat_plate_flies_the_same_kite():
    plate = FlatPlateAero()
    alpha = np.radians(np.linspace(-25, 25, 2001))
    cn, xcop = plate.coefficients(alpha)
    table = TabulatedAero(alpha, cn, xcop, alpha_stall=plate.alpha_stall)
    a = modes(KiteParams(), DELTA_45, 6.0)
    b = modes(KiteParams(aero=table), DELTA_45, 6.0)
    # Below stall C_N is linear and x_COP linear in |α|, which a linear table reproduces exactly:
    # what is left is the round-off of the Jacobian's central differences (measured 2.2e-11).
    for ma, mb in zip(a, b):
        assert mb.eigenvalue == pytest.approx(ma.eigenvalue, rel=1e-9)


# --- equilibria -------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("delta_deg", "wind"), [(30, 5.0), (45, 6.0), (55, 7.0), (70, 9.0), (80, 12.0)]
)
def test_equilibria_are_fixed_points_of_the_dynamics(delta_deg, wind):
    params = KiteParams()
    delta = math.radians(delta_deg)
    found = equilibria(params, delta, wind)
    assert found
    for eq in found:
        assert pitch_balance(params, eq.theta, delta, wind) == pytest.approx(0.0, abs=1e-10)
        assert math.tan(eq.gamma) == pytest.approx(
            math.tan(float(line_angle(params, eq.theta, wind))), rel=1e-12
        )
        derivative = state_derivative(params, eq.state, Bridle(delta, params.r), wind)
        assert np.max(np.abs(derivative)) < 1e-9
        assert 0 < eq.gamma < math.pi / 2
        assert eq.stalled == (abs(eq.alpha) > params.alpha_stall)


def test_stalled_branch_appears_beside_the_useful_one():
    """δ = 55°, W0 = 5 m/s: point P and a stalled equilibrium (the paper's multiple states)."""
    found = equilibria(KiteParams(), math.radians(55), 5.0)
    assert [eq.stalled for eq in found] == [False, True]
    assert found[0].altitude > found[1].altitude


def test_no_equilibrium_below_the_minimum_wind():
    params = KiteParams()
    w_min = minimum_wind(params, DELTA_45)
    assert 2.0 < w_min < 5.0
    assert not [e for e in equilibria(params, DELTA_45, w_min - 1e-3) if not e.stalled]
    assert useful_equilibrium(params, DELTA_45, w_min + 1e-3).gamma > 0
    with pytest.raises(ValueError, match="no unstalled equilibrium"):
        useful_equilibrium(params, DELTA_45, w_min - 1e-3)
    assert equilibria(params, DELTA_45, 0.5) == []


@pytest.mark.parametrize(
    ("delta", "wind", "words"),
    [
        (float("nan"), 6.0, "delta (bridle angle) must be finite"),
        (math.radians(45), float("inf"), "wind (W0) must be finite"),
        (math.radians(45), -1.0, "wind (W0) must be within"),
        (math.radians(45), 500.0, "wind (W0) must be within"),
        (math.radians(190), 6.0, "delta (bridle angle) must be within"),
    ],
)
def test_bad_delta_or_wind_is_a_clear_error(delta, wind, words):
    with pytest.raises(ValueError, match=re.escape(words)):
        equilibria(KiteParams(), delta, wind)
    with pytest.raises(ValueError, match=re.escape(words)):
        simulate(KiteParams(), 1.0, delta, wind, x0=[1.0, 0, 0.1, 0])


# --- linear stability -------------------------------------------------------------------------


def test_jacobian_matches_a_simulated_small_perturbation():
    """The linearisation predicts how a tiny perturbation grows over 0.2 s."""
    params = KiteParams()
    eq = useful_equilibrium(params, DELTA_45, 6.0)
    a = jacobian(params, eq.state, Bridle(eq.delta, eq.r), 6.0)
    dx = np.array([1e-5, 0.0, 1e-5, 0.0])
    traj = simulate(params, 0.2, eq.delta, 6.0, x0=eq.state + dx, max_step=0.2)
    from scipy.linalg import expm

    predicted = expm(a * traj.t[-1]) @ dx
    np.testing.assert_allclose(traj.x[-1] - eq.state, predicted, rtol=1e-3, atol=1e-10)


def test_perturbed_kite_returns_to_equilibrium_at_the_pendulum_rate():
    params = KiteParams()
    eq = useful_equilibrium(params, DELTA_45, 6.0)
    pendulum = {m.name: m for m in modes(params, DELTA_45, 6.0)}["pendulum"]
    period = pendulum.period
    traj = simulate(params, 5.0 + 2 * period, eq.delta, 6.0, x0=eq.state + [0.01, 0, 0, 0])
    swing = np.abs(traj.x[:, 0] - eq.gamma)
    # peak swing over one whole period, then over the next: same phases, one period apart
    first = np.max(swing[(traj.t > 5) & (traj.t <= 5 + period)])
    second = np.max(swing[traj.t > 5 + period])
    assert second / first == pytest.approx(math.exp(pendulum.eta * period), rel=0.15)


# --- integration ------------------------------------------------------------------------------


def test_fixed_step_agrees_with_adaptive_through_a_gust():
    params = KiteParams()

    def wind(t):
        return 6.0 + (1.0 if t > 5.0 else 0.0) * min(1.0, (t - 5.0) / 2.0)

    adaptive = simulate(params, 40.0, DELTA_45, wind)
    fixed = simulate(params, 40.0, DELTA_45, wind, dt=0.01)
    for k in (0, 2):
        got = np.interp(adaptive.t, fixed.t, fixed.x[:, k])
        assert np.max(np.abs(got - adaptive.x[:, k])) < 1e-6
    assert adaptive.altitude[-1] > adaptive.altitude[0] + 1.0  # the gust did something


def test_moving_bridle_drives_the_kite_through_the_rheonomic_terms():
    """A fast δ oscillation excites the pitch although the wind is steady."""
    params = KiteParams()
    eq = useful_equilibrium(params, DELTA_45, 6.0)

    def delta(t):
        return DELTA_45 + math.radians(5.0) * math.sin(2 * math.pi * 1.5 * t)

    traj = simulate(params, 5.0, delta, 6.0, x0=eq.state)
    assert np.ptp(traj.x[:, 2]) > math.radians(2.0)
    # the same run with derivatives given exactly, not by finite differences
    omega = 2 * math.pi * 1.5
    amplitude = math.radians(5.0)

    def exact_rate(t):
        return amplitude * omega * math.cos(omega * t)

    def exact_accel(t):
        return -amplitude * omega**2 * math.sin(omega * t)

    exact = simulate(
        params, 5.0, replace(as_schedule(delta), rate=exact_rate, accel=exact_accel), 6.0,
        x0=eq.state,
    )
    np.testing.assert_allclose(traj.x, exact.x, atol=1e-5)
    # The rheonomic terms do the work: the same δ(t) with δ̇ = 0, δ̈ = 0, or both in the
    # equations flies another path (measured: θ differs by 0.118, 0.092 and 0.11 rad), far
    # beyond the 1e-5 above, so dropping either term fails here.
    def without(rate, accel):
        schedule = replace(as_schedule(delta), rate=rate, accel=accel)
        run = simulate(params, 5.0, schedule, 6.0, x0=eq.state)
        return np.max(np.abs(np.interp(exact.t, run.t, run.x[:, 2]) - exact.x[:, 2]))

    def zero(t):
        return 0.0

    assert without(zero, exact_accel) > 0.05
    assert without(exact_rate, zero) > 0.05
    assert without(zero, zero) > 0.05


def test_fixed_step_follows_a_moving_bridle_as_the_adaptive_path():
    """RK4's stages take the bridle at the start, middle and end of each step.

    A smooth δ(t) (1.5 Hz, ±5°) near the pitch mode: the fixed 10 ms path against DOP853 on the
    same grid. Measured: angles within 4.1e-7 rad, rates within 3.6e-6 rad/s (RK4's own error);
    the last stage taking the mid-step bridle instead gives 8e-4 rad and 8e-3 rad/s.
    """
    params = KiteParams()
    eq = useful_equilibrium(params, DELTA_45, 6.0)
    omega, amplitude = 2 * math.pi * 1.5, math.radians(5.0)
    schedule = replace(
        as_schedule(lambda t: DELTA_45 + amplitude * math.sin(omega * t)),
        rate=lambda t: amplitude * omega * math.cos(omega * t),
        accel=lambda t: -amplitude * omega**2 * math.sin(omega * t),
    )
    adaptive = simulate(params, 10.0, schedule, 6.0, x0=eq.state, max_step=0.01)
    fixed = simulate(params, 10.0, schedule, 6.0, x0=eq.state, dt=0.01)
    np.testing.assert_array_equal(adaptive.t, fixed.t)
    error = np.max(np.abs(adaptive.x - fixed.x), axis=0)
    assert error[0] < 1e-6 and error[2] < 1e-6
    assert error[1] < 1e-5 and error[3] < 1e-5


def test_batch_integration_matches_single_kites():
    params = KiteParams()
    deltas = np.radians([40.0, 45.0, 50.0])
    winds = np.array([5.5, 6.0, 7.0])
    x0 = np.stack(
        [useful_equilibrium(params, d, w).state + [0.02, 0, 0, 0] for d, w in zip(deltas, winds)],
        axis=1,
    )
    _, states = rk4_batch(params, x0, 10.0, 0.01, deltas, winds)
    for k in range(3):
        single = simulate(params, 10.0, deltas[k], winds[k], x0=x0[:, k], dt=0.01)
        np.testing.assert_allclose(states[:, :, k], single.x, rtol=0, atol=1e-12)


def test_events_stall_zenith_and_ground():
    params = KiteParams()
    # a hard nose-up kick stalls it
    eq = useful_equilibrium(params, DELTA_45, 6.0)
    traj = simulate(params, 2.0, DELTA_45, 6.0, x0=eq.state + [0, 0, 0, 8.0])
    assert any(name == "stall" for _, name in traj.events)
    # no wind: it falls to the ground and the run ends there
    fall = simulate(params, 60.0, DELTA_45, 0.0, x0=eq.state)
    assert fall.ended_by == "ground"
    assert fall.altitude[-1] == pytest.approx(0.0, abs=1e-6)
    fixed = simulate(params, 60.0, DELTA_45, 0.0, x0=eq.state, dt=0.01)
    # the fixed-step path stops at the first step that reaches the ground (the tumbling fall
    # is too violent for a 10 ms step to follow the adaptive one to the millisecond)
    assert fixed.ended_by == "ground"
    assert fixed.altitude[-1] <= 0.0 < fixed.altitude[-2]
    # thrown over the top: the line passes the zenith and the model stops being valid
    over = simulate(params, 30.0, DELTA_45, 6.0, x0=[math.radians(80), 0.2, eq.theta, 0])
    assert over.ended_by == "zenith"
    assert over.x[-1, 0] == pytest.approx(math.pi / 2, abs=1e-6)


def test_non_finite_schedule_or_state_is_refused():
    params = KiteParams()
    with pytest.raises(ValueError, match="x0 must be 4 finite numbers"):
        simulate(params, 1.0, DELTA_45, 6.0, x0=[float("nan"), 0, 0, 0])
    with pytest.raises(ValueError, match=r"the wind schedule returned nan at t = 0\.5"):
        simulate(params, 1.0, DELTA_45, lambda t: 6.0 if t < 0.5 else float("nan"), dt=0.01)
    with pytest.raises(ValueError, match="t_final"):
        simulate(params, -1.0, DELTA_45, 6.0)


# --- pose ---------------------------------------------------------------------------------------


def test_pose_position_is_the_centre_of_mass_and_the_normal_points_along_n():
    from scipy.spatial.transform import Rotation

    params = KiteParams()
    gamma, theta, delta = 1.1, 0.2, DELTA_45
    pose = kite_pose(params, gamma, theta, delta)
    assert pose.x == pytest.approx(params.l * math.cos(gamma) + params.r * math.cos(delta - theta))
    assert pose.z == pytest.approx(params.l * math.sin(gamma) + params.r * math.sin(delta - theta))
    assert pose.y == 0.0
    rot = Rotation.from_quat([pose.qx, pose.qy, pose.qz, pose.qw])
    np.testing.assert_allclose(
        rot.apply([0, 0, 1]), [math.sin(theta), 0, math.cos(theta)], atol=1e-12
    )
    np.testing.assert_allclose(
        rot.apply([1, 0, 0]), [-math.cos(theta), 0, math.sin(theta)], atol=1e-12
    )
    assert math.hypot(math.hypot(pose.qx, pose.qy), math.hypot(pose.qz, pose.qw)) == pytest.approx(
        1
    )


# --- architecture -------------------------------------------------------------------------------


def test_physics_modules_import_no_ros():
    code = (
        "import sys, kite_ros.model, kite_ros.aero, kite_ros.control, kite_ros.wind,"
        " kite_ros.actuator, kite_ros.simulation, kite_ros.recording, kite_ros.analysis.orbits,"
        " kite_ros.analysis.stability_map;"
        "bad = [m for m in sys.modules if m.split('.')[0] in ('rclpy', 'rosidl_runtime_py')];"
        "print(bad); sys.exit(1 if bad else 0)"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert result.returncode == 0, result.stdout + result.stderr
