"""The fast equations of motion against an independent symbolic derivation.

sympy builds T, V and the generalised forces from the kinematics of MODEL.md alone (r_G, the
plate normal, the air-relative velocity), with δ(t) and r(t) as unknown functions of time, and
forms Lagrange's equations. Nothing here is taken from kite_ros.model.dynamics: the only shared
piece is the aerodynamic coefficient model, evaluated at the α that sympy computes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pytest
import sympy as sp

from kite_ros.aero import FlatPlateAero, LinearAero
from kite_ros.model import Bridle, KiteParams, energy, line_tension, simulate, state_derivative
from kite_ros.model.scalar_math import SCALAR


@pytest.fixture(scope="module")
def derivation():
    t = sp.symbols("t")
    m, l, r_g, rho, area, g, x_com, chord, wind = sp.symbols("m l r_g rho A g x_com c W0")
    cn, xcop = sp.symbols("C_N xcop")  # values of the aero model at the α below
    gam = sp.Function("Gamma")(t)
    th = sp.Function("theta")(t)
    dl = sp.Function("delta")(t)
    rr = sp.Function("r")(t)

    r_com = sp.Matrix(
        [l * sp.cos(gam) + rr * sp.cos(dl - th), l * sp.sin(gam) + rr * sp.sin(dl - th)]
    )
    v_com = r_com.diff(t)
    kinetic = (
        sp.Rational(1, 2) * m * (v_com.dot(v_com))
        + sp.Rational(1, 2) * m * r_g**2 * th.diff(t) ** 2
    )
    potential = m * g * r_com[1]
    lagrangian = kinetic - potential

    v_air = v_com - sp.Matrix([wind, 0])
    alpha = th + sp.atan2(-v_air[1], -v_air[0])
    normal = sp.Matrix([sp.sin(th), sp.cos(th)])
    force = sp.Rational(1, 2) * rho * area * (v_air.dot(v_air)) * cn * normal
    moment = sp.Rational(1, 2) * rho * area * (v_air.dot(v_air)) * cn * (x_com - chord * xcop)
    # Virtual work of the force at G and of the pitching moment (ω = θ̇ j).
    q_gamma = force.dot(r_com.diff(gam))
    q_theta = force.dot(r_com.diff(th)) + moment

    eqs = []
    for q, force_q in ((gam, q_gamma), (th, q_theta)):
        dq = q.diff(t)
        eqs.append(sp.diff(lagrangian.diff(dq), t) - lagrangian.diff(q) - force_q)

    # Replace derivatives by plain symbols, then solve for the accelerations.
    names = "G dG ddG T dT ddT D dD ddD R dR ddR".split()
    sym = dict(zip(names, sp.symbols(names)))
    subs = [
        (gam.diff(t, 2), sym["ddG"]),
        (th.diff(t, 2), sym["ddT"]),
        (dl.diff(t, 2), sym["ddD"]),
        (rr.diff(t, 2), sym["ddR"]),
        (gam.diff(t), sym["dG"]),
        (th.diff(t), sym["dT"]),
        (dl.diff(t), sym["dD"]),
        (rr.diff(t), sym["dR"]),
        (gam, sym["G"]),
        (th, sym["T"]),
        (dl, sym["D"]),
        (rr, sym["R"]),
    ]
    eqs = [e.subs(subs) for e in eqs]
    # The equations are linear in the accelerations: M·(Γ̈, θ̈) = b, solved numerically below
    # (a symbolic solve of these expressions takes minutes and adds nothing).
    mass, rhs = sp.linear_eq_to_matrix(eqs, [sym["ddG"], sym["ddT"]])
    args = [sym[n] for n in names if not n.startswith("dd") or n in ("ddD", "ddR")]
    args += [m, l, r_g, rho, area, g, x_com, chord, wind, cn, xcop]
    mass_f = sp.lambdify(args, mass.tolist(), "math")
    rhs_f = sp.lambdify(args, rhs.tolist(), "math")

    def accel(*values):
        return np.linalg.solve(
            np.array(mass_f(*values), dtype=float), np.array(rhs_f(*values), dtype=float)
        ).ravel()

    alpha_f = sp.lambdify(
        [*args[:10], m, l, r_g, rho, area, g, x_com, chord, wind], alpha.subs(subs), "math"
    )
    energy_f = sp.lambdify(args, (kinetic + potential).subs(subs), "math")
    # Line tension from the kite's momentum balance along the line, with a_G = r̈_G differentiated
    # here: T = u(Γ)·(F − m g k − m a_G), the accelerations Γ̈, θ̈ as extra arguments.
    line = sp.Matrix([sp.cos(gam), sp.sin(gam)])
    accel_com = r_com.diff(t, 2)
    tension = line.dot(force - m * g * sp.Matrix([0, 1]) - m * accel_com).subs(subs)
    tension_f = sp.lambdify([*args, sym["ddG"], sym["ddT"]], tension, "math")
    return accel, alpha_f, energy_f, tension_f


def _constants(params, wind):
    """The derivation's constant arguments, in lambdify's order."""
    return (params.m, params.l, params.r_g, params.rho, params.A, params.g, params.x_com,
            params.c, wind)


def _random_case(rng):
    state = (
        rng.uniform(0.1, 1.4),
        rng.uniform(-0.5, 0.5),
        rng.uniform(-0.6, 0.9),
        rng.uniform(-3.0, 3.0),
    )
    bridle = Bridle(
        delta=rng.uniform(0.3, 1.4),
        r=rng.uniform(0.5, 1.5),
        delta_rate=rng.uniform(-1.0, 1.0),
        delta_accel=rng.uniform(-5.0, 5.0),
        r_rate=rng.uniform(-0.5, 0.5),
        r_accel=rng.uniform(-2.0, 2.0),
    )
    return state, bridle, rng.uniform(0.0, 15.0)


@pytest.mark.parametrize("aero", [FlatPlateAero(), LinearAero()], ids=["flat_plate", "linear"])
def test_fast_rhs_matches_symbolic_lagrangian(derivation, aero):
    accel, alpha_f, _, _ = derivation
    params = KiteParams(aero=aero)
    rng = np.random.default_rng(20261213)
    worst = 0.0
    for _ in range(300):
        state, b, wind = _random_case(rng)
        consts = _constants(params, wind)
        # lambdify's argument order: G dG T dT D dD ddD R dR ddR (ddG, ddT are the unknowns)
        ordered = (*state, b.delta, b.delta_rate, b.delta_accel, b.r, b.r_rate, b.r_accel)
        alpha = alpha_f(*ordered, *consts)
        cn, xcop = aero.coefficients(alpha, SCALAR)
        expected = accel(*ordered, *consts, cn, xcop)
        for xp in (SCALAR, np):
            got = state_derivative(params, state, b, wind, xp)
            for e, g_ in zip(expected, (got[1], got[3])):
                worst = max(worst, abs(g_ - e) / max(1.0, abs(e)))
    assert worst < 1e-9


def test_energy_matches_symbolic(derivation):
    _, _, energy_f, _ = derivation
    params = KiteParams()
    rng = np.random.default_rng(7)
    for _ in range(50):
        state, b, wind = _random_case(rng)
        ordered = (*state, b.delta, b.delta_rate, b.delta_accel, b.r, b.r_rate, b.r_accel)
        consts = _constants(params, wind)
        expected = energy_f(*ordered, *consts, 0.0, 0.0)
        assert energy(params, state, b) == pytest.approx(expected, rel=1e-12, abs=1e-9)


@pytest.mark.parametrize("aero", [FlatPlateAero(), LinearAero()], ids=["flat_plate", "linear"])
def test_line_tension_matches_symbolic_momentum_balance(derivation, aero):
    """The tension at random states and bridle motions, δ̇, δ̈, ṙ, r̈ all non-zero.

    At equilibrium (the test below) the rate terms of a_G vanish, so only this test sees a wrong
    sign or factor in (2ṙφ̇ + rφ̈) or (r̈ − rφ̇²).
    """
    accel, alpha_f, _, tension_f = derivation
    params = KiteParams(aero=aero)
    rng = np.random.default_rng(20261216)
    worst = 0.0
    for _ in range(300):
        state, b, wind = _random_case(rng)
        consts = _constants(params, wind)
        ordered = (*state, b.delta, b.delta_rate, b.delta_accel, b.r, b.r_rate, b.r_accel)
        cn, xcop = aero.coefficients(alpha_f(*ordered, *consts), SCALAR)
        gamma_accel, theta_accel = accel(*ordered, *consts, cn, xcop)
        expected = tension_f(*ordered, *consts, cn, xcop, gamma_accel, theta_accel)
        for xp in (SCALAR, np):
            got = float(line_tension(params, state, b, wind, xp))
            worst = max(worst, abs(got - expected) / max(1.0, abs(expected)))
    # Both sides are the same quantity in double precision (measured worst 2.3e-13); a wrong
    # rate term moves it by order m·r·φ̇² ≈ 0.1 N or more.
    assert worst < 1e-9


@dataclass(frozen=True)
class _NoAero:
    """C_N ≡ 0 (x_COP at mid-chord, never used): a free double pendulum.

    The same as a zero table, without a table lookup per call (they cost 40 % of these runs).
    """

    alpha_stall: float = math.inf

    def coefficients(self, alpha, xp=np):
        return 0.0 * alpha, 0.5 + 0.0 * alpha


def _no_aero():
    return _NoAero()


def test_energy_conserved_without_aerodynamics():
    """With C_N ≡ 0 the kite is a double pendulum: T + V stays constant over 100 s.

    Upright, the line is an inverted pendulum and the kite falls to the ground, so it swings
    hanging below its anchor: Γ around −90°, 40° out, with the bridle swinging too.
    """
    params = KiteParams(aero=_no_aero())
    x0 = [math.radians(-90 + 40), 0.0, math.radians(20), 1.0]
    delta = math.radians(45)
    traj = simulate(params, 100.0, delta, 0.0, x0=x0, rtol=1e-11, atol=1e-12)
    assert traj.t[-1] == pytest.approx(100.0)
    e = energy(params, traj.x.T, Bridle(delta, params.r))
    assert np.ptp(e) / abs(e[0]) < 1e-8
    # the motion is real, not a kite at rest
    assert np.ptp(traj.x[:, 0]) > math.radians(50)
    # The fixed-step path converges to the same: this free double pendulum whirls its bridle
    # (θ spans > 200°), far from the simulator's regime, so it needs a step of 1 ms here.
    fixed = simulate(params, 100.0, delta, 0.0, x0=x0, dt=0.001)
    e_fixed = energy(params, fixed.x.T, Bridle(delta, params.r))
    assert np.ptp(e_fixed) / abs(e_fixed[0]) < 1e-5


def test_line_tension_at_equilibrium_balances_forces():
    """At rest the line carries the resultant of weight and aerodynamic force."""
    from kite_ros.model import useful_equilibrium

    params = KiteParams()
    eq = useful_equilibrium(params, math.radians(45), 6.0)
    tension = line_tension(params, eq.state, Bridle(eq.delta, eq.r), 6.0)
    beta_cn = params.rho * params.A * 36.0 / 2 * params.aero.coefficients(eq.theta)[0]
    weight = params.m * params.g
    expected = math.hypot(beta_cn * math.sin(eq.theta), beta_cn * math.cos(eq.theta) - weight)
    assert tension == pytest.approx(expected, rel=1e-9)


def test_free_kite_swings_at_the_closed_form_double_pendulum_frequencies():
    """An end-to-end check the model code did not produce: small swings of the hanging kite.

    With C_N ≡ 0 and no wind the kite hangs below the anchor (Γ = −90°, G below Q: φ = δ − θ =
    −90°). For small deviations a = Γ + 90°, b = φ + 90°, T = ½m(l ȧ + r ḃ)² + ½m r_g² ḃ² and
    V = ½ m g (l a² + r b²) + const, so the normal modes solve det(K − ω²M) = 0 with
    M = [[l², l r], [l r, r² + r_g²]] and K = g·diag(l, r). Each mode, started alone at 1e-4 rad,
    must swing at its ω in the fixed-step integration the simulator uses.
    """
    params = KiteParams(aero=_no_aero())
    l, r, r_g, g = params.l, params.r, params.r_g, params.g
    delta = math.radians(45)
    mass = np.array([[l * l, l * r], [l * r, r * r + r_g * r_g]])
    stiffness = g * np.diag([l, r])
    omega_sq, shapes = np.linalg.eig(np.linalg.solve(mass, stiffness))
    for w2, (a, b) in zip(omega_sq.real, shapes.real.T):
        omega = math.sqrt(w2)
        period = 2 * math.pi / omega
        scale = 1e-4 / max(abs(a), abs(b))
        # θ = δ − φ, so b > 0 lowers θ
        x0 = [-math.pi / 2 + scale * a, 0.0, delta + math.pi / 2 - scale * b, 0.0]
        dt = period / 2000
        run = simulate(params, 3 * period, delta, 0.0, x0=x0, dt=dt)
        gamma = run.x[:, 0] + math.pi / 2
        # a pure mode: cos(ωt) in both coordinates, with the mode's ratio
        expected = scale * a * np.cos(omega * run.t)
        # Measured 1.1e-8 (pendulum mode, 20.2 s) and 1.2e-6 (pitch mode, 0.38 s) of the
        # amplitude: the swing's own nonlinearity and RK4; 10 % more r_g² in the mass matrix
        # gives 0.8.
        np.testing.assert_allclose(gamma, expected, atol=1e-5 * scale * abs(a))
