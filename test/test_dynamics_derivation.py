"""The fast equations of motion against an independent symbolic derivation.

sympy builds T, V and the generalised forces from the kinematics of MODEL.md alone (r_G, the
plate normal, the air-relative velocity), with δ(t), r(t) and the line length l(t) (the ground
winch) as unknown functions of time, and forms Lagrange's equations. Nothing here is taken from
kite_ros.model.dynamics: the only shared piece is the aerodynamic coefficient model, evaluated at
the α that sympy computes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pytest

from kite_ros.aero import FlatPlateAero, LinearAero
from kite_ros.model import (
    Bridle,
    KiteParams,
    Schedule,
    energy,
    line_tension,
    simulate,
    state_derivative,
)
from kite_ros.model.scalar_math import SCALAR


@pytest.fixture(scope="module")
def derivation():
    import sympy as sp  # here, not at collection: only these tests need it

    t = sp.symbols("t")
    m, l, r_g, rho, area, g, x_com, chord, wind = sp.symbols("m l r_g rho A g x_com c W0")
    cn, xcop = sp.symbols("C_N xcop")  # values of the aero model at the α below
    gam = sp.Function("Gamma")(t)
    th = sp.Function("theta")(t)
    dl = sp.Function("delta")(t)
    rr = sp.Function("r")(t)
    ll = sp.Function("l")(t)  # the winch's line length; the symbol l stands for its value

    r_com = sp.Matrix(
        [ll * sp.cos(gam) + rr * sp.cos(dl - th), ll * sp.sin(gam) + rr * sp.sin(dl - th)]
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
    names = "G dG ddG T dT ddT D dD ddD R dR ddR dL ddL".split()
    sym = dict(zip(names, sp.symbols(names)))
    subs = [
        (gam.diff(t, 2), sym["ddG"]),
        (th.diff(t, 2), sym["ddT"]),
        (dl.diff(t, 2), sym["ddD"]),
        (rr.diff(t, 2), sym["ddR"]),
        (ll.diff(t, 2), sym["ddL"]),
        (gam.diff(t), sym["dG"]),
        (th.diff(t), sym["dT"]),
        (dl.diff(t), sym["dD"]),
        (rr.diff(t), sym["dR"]),
        (ll.diff(t), sym["dL"]),
        (gam, sym["G"]),
        (th, sym["T"]),
        (dl, sym["D"]),
        (rr, sym["R"]),
        (ll, l),
    ]
    # xreplace, not subs: the same expressions in 0.5 s instead of 2.5 s (lambdify printed the
    # same source from either for all five functions below, compared when this was changed).
    # A key is replaced where it stands whole, before its arguments are looked at, so Γ̈ is
    # never read as the derivative of a Γ already replaced.
    replace = dict(subs)
    eqs = [e.xreplace(replace) for e in eqs]
    # The equations are linear in the accelerations: M·(Γ̈, θ̈) = b, solved numerically below
    # (a symbolic solve of these expressions takes minutes and adds nothing).
    mass, rhs = sp.linear_eq_to_matrix(eqs, [sym["ddG"], sym["ddT"]])
    args = [sym[n] for n in names if n not in ("ddG", "ddT")]
    args += [m, l, r_g, rho, area, g, x_com, chord, wind, cn, xcop]
    mass_f = sp.lambdify(args, mass.tolist(), "math")
    rhs_f = sp.lambdify(args, rhs.tolist(), "math")

    def accel(*values):
        return np.linalg.solve(
            np.array(mass_f(*values), dtype=float), np.array(rhs_f(*values), dtype=float)
        ).ravel()

    alpha_f = sp.lambdify(args[:-2], alpha.xreplace(replace), "math")  # all but C_N, xcop
    energy_f = sp.lambdify(args, (kinetic + potential).xreplace(replace), "math")
    # Line tension from the kite's momentum balance along the line, with a_G = r̈_G differentiated
    # here: T = u(Γ)·(F − m g k − m a_G), the accelerations Γ̈, θ̈ as extra arguments.
    line = sp.Matrix([sp.cos(gam), sp.sin(gam)])  # the tension acts along −u(Γ)
    accel_com = r_com.diff(t, 2)
    tension = line.dot(force - m * g * sp.Matrix([0, 1]) - m * accel_com).xreplace(replace)
    tension_f = sp.lambdify([*args, sym["ddG"], sym["ddT"]], tension, "math")
    return accel, alpha_f, energy_f, tension_f


def _ordered(state, b):
    """The derivation's arguments of the motion, in lambdify's order:
    Γ Γ̇ θ θ̇ δ δ̇ δ̈ r ṙ r̈ l̇ l̈ (Γ̈ and θ̈ are the unknowns; l itself is with the constants)."""
    return (*state, b.delta, b.delta_rate, b.delta_accel, b.r, b.r_rate, b.r_accel, b.l_rate,
            b.l_accel)


def _constants(params, wind, b):
    """The derivation's constant arguments, in lambdify's order; l from the bridle."""
    return (params.m, params.l if b.l is None else b.l, params.r_g, params.rho, params.A,
            params.g, params.x_com, params.c, wind)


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
        # the winch: a line of 20–200 m reeling at up to 3 m/s
        l=rng.uniform(20.0, 200.0),
        l_rate=rng.uniform(-3.0, 3.0),
        l_accel=rng.uniform(-5.0, 5.0),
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
        consts = _constants(params, wind, b)
        ordered = _ordered(state, b)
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
        ordered = _ordered(state, b)
        consts = _constants(params, wind, b)
        expected = energy_f(*ordered, *consts, 0.0, 0.0)
        assert energy(params, state, b) == pytest.approx(expected, rel=1e-12, abs=1e-9)


@pytest.mark.parametrize("aero", [FlatPlateAero(), LinearAero()], ids=["flat_plate", "linear"])
def test_line_tension_matches_symbolic_momentum_balance(derivation, aero):
    """The tension at random states and bridle and winch motions, δ̇, δ̈, ṙ, r̈, l̇, l̈ non-zero.

    At equilibrium (the test below) the rate terms of a_G vanish, so only this test sees a wrong
    sign or factor in (2ṙφ̇ + rφ̈), (r̈ − rφ̇²), l̈ or the winch's 2l̇Γ̇.
    """
    accel, alpha_f, _, tension_f = derivation
    params = KiteParams(aero=aero)
    rng = np.random.default_rng(20261216)
    worst = 0.0
    for _ in range(300):
        state, b, wind = _random_case(rng)
        consts = _constants(params, wind, b)
        ordered = _ordered(state, b)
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

def free_pendulum() -> tuple[KiteParams, float, list[float]]:
    """(params, δ, x0) of the energy tests: C_N ≡ 0, hanging 40° out, the bridle turning."""
    return (KiteParams(aero=_no_aero()), math.radians(45),
            [math.radians(-90 + 40), 0.0, math.radians(20), 1.0])


def reeled_line_energy(amplitude: float, period: float, t_final: float):
    """The hanging kite (C_N ≡ 0, 40° out, bridle along the line) on a line reeled ±amplitude m
    about 100 m with ``period`` s, flown ``t_final`` s: (run, T + V, ∫T·l̇ dt) at its samples.
    """
    from scipy.integrate import cumulative_simpson

    params = KiteParams(aero=_no_aero())
    w = 2 * math.pi / period
    line = Schedule(value=lambda t: 100.0 + amplitude * math.sin(w * t),
                    rate=lambda t: amplitude * w * math.cos(w * t),
                    accel=lambda t: -amplitude * w * w * math.sin(w * t))
    delta = math.radians(45)
    x0 = [math.radians(-90 + 40), 0.0, delta + math.radians(90 - 40), 0.0]
    run = simulate(params, t_final, delta, 0.0, x0=x0, l=line, max_step=0.01, rtol=1e-11,
                   atol=1e-12)
    l_rate = np.array([line.rate(t) for t in run.t])
    kite_energy = energy(params, run.x.T, Bridle(delta, params.r, l=run.l, l_rate=l_rate))
    winch_work = cumulative_simpson(run.tension * l_rate, x=run.t, initial=0.0)
    return run, kite_energy, winch_work



def test_energy_conserved_without_aerodynamics():
    """With C_N ≡ 0 the kite is a double pendulum: T + V stays constant over 30 s.

    Upright, the line is an inverted pendulum and the kite falls to the ground, so it swings
    hanging below its anchor: Γ around −90°, 40° out, with the bridle swinging too. 30 s, not
    100 s: the line's swing (~20 s) is complete by then and Γ spans the same 82°; the drift
    measured 3e-12 at 30 s and 1e-11 at 100 s, so the 1e-8 bound is as far off either way,
    and a wrong term breaks it within one swing.
    """
    params, delta, x0 = free_pendulum()
    traj = simulate(params, 30.0, delta, 0.0, x0=x0, rtol=1e-11, atol=1e-12)
    assert traj.t[-1] == pytest.approx(30.0)
    e = energy(params, traj.x.T, Bridle(delta, params.r))
    assert np.ptp(e) / abs(e[0]) < 1e-8
    # the motion is real, not a kite at rest
    assert np.ptp(traj.x[:, 0]) > math.radians(50)
    # The fixed-step path converges to the same: this free double pendulum whirls its bridle
    # (θ spans > 200°), far from the simulator's regime, so it needs a step of 1 ms here.
    # 20 s of it, not 100 s (20 000 RK4 steps instead of 100 000): its drift grows steadily,
    # 1.7e-7 at 20 s and 7.4e-7 at 100 s (measured), so 2e-6 over 20 s is the old 1e-5 over
    # 100 s at the same rate, and the bridle has whirled by then.
    fixed = simulate(params, 20.0, delta, 0.0, x0=x0, dt=0.001)
    e_fixed = energy(params, fixed.x.T, Bridle(delta, params.r))
    assert np.ptp(fixed.x[:, 2]) > math.radians(200)
    assert np.ptp(e_fixed) / abs(e_fixed[0]) < 2e-6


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


# Today's numbers for a fixed line (δ, r moving), as float.hex, recorded from the fixed-line code
# before the winch terms existed: random cases of np.random.default_rng(99) drawn as in
# _random_case without l; per case (Γ̈, θ̈, tension, energy, α).
_FIXED_LINE_GOLDEN = [
    ("0x1.51c1b752a1cc7p+0", "0x1.e5e55ea3c20ccp+6", "0x1.a3bd8c27b4c44p+1",
     "0x1.9b8df9b52581ap+7", "0x1.923296fd74d68p-6"),
    ("0x1.a818d10b8bd6ep+2", "0x1.13a6db7f6835bp+8", "0x1.8262cc0fa6ac8p+2",
     "0x1.525df5bb5327fp+7", "0x1.4f16baeac98bfp+0"),
    ("-0x1.2d18b2995c060p+5", "-0x1.4331f15c31baap+11", "-0x1.6d5e33c60eb8ep+6",
     "0x1.9b1525c29a89fp+8", "-0x1.81fc770b9ae74p-1"),
    ("0x1.82c53dc702c38p+4", "-0x1.2fff96c7542e4p+11", "0x1.3667b49652873p+9",
     "0x1.21f1300696fd3p+8", "0x1.6095aad23fad5p+0"),
    ("-0x1.5ea0e2c607a92p-10", "0x1.45d0be6345613p+6", "-0x1.2a527282a4f16p+5",
     "0x1.15c5d205e7f4ap+8", "-0x1.4e850d1141e44p-1"),
    ("-0x1.7ee5f1f8fea97p+5", "-0x1.ba0ba5efa7218p+6", "-0x1.e0231f249d3d6p+8",
     "0x1.984f8560a014dp+8", "-0x1.27a97942dca67p+0"),
]


def test_fixed_line_reduces_exactly_to_the_fixed_line_equations():
    """l̇ = l̈ = 0 gives today's fixed-line numbers bit for bit, in both forms of a fixed line.

    A bridle without l (the fixed line of params.l), one with l = params.l and zero rates, and a
    kite whose params.l is the bridle's l all give exactly the recorded values.
    """
    from dataclasses import replace

    from kite_ros.model import airflow

    rng = np.random.default_rng(99)
    golden = iter(_FIXED_LINE_GOLDEN)
    for aero in (FlatPlateAero(), LinearAero()):
        params = KiteParams(aero=aero)
        for _ in range(3):
            state = (rng.uniform(0.1, 1.4), rng.uniform(-0.5, 0.5), rng.uniform(-0.6, 0.9),
                     rng.uniform(-3.0, 3.0))
            b = Bridle(rng.uniform(0.3, 1.4), rng.uniform(0.5, 1.5), rng.uniform(-1.0, 1.0),
                       rng.uniform(-5.0, 5.0), rng.uniform(-0.5, 0.5), rng.uniform(-2.0, 2.0))
            wind = rng.uniform(0.0, 15.0)
            expected = [float.fromhex(v) for v in next(golden)]
            long_line = replace(params, l=250.0)
            for kite, bridle in ((params, b), (params, b._replace(l=params.l)),
                                 (long_line, b._replace(l=250.0))):
                d = state_derivative(kite, state, bridle, wind, SCALAR)
                got = [d[1], d[3], line_tension(kite, state, bridle, wind, SCALAR),
                       energy(kite, state, bridle, SCALAR),
                       airflow(kite, state, bridle, wind, SCALAR)[1]]
                if kite is params:
                    assert got == expected
            # the long line: the same equations whether l comes from params or the bridle
            assert got == [*state_derivative(long_line, state, b, wind, SCALAR)[1::2],
                           line_tension(long_line, state, b, wind, SCALAR),
                           energy(long_line, state, b, SCALAR),
                           airflow(long_line, state, b, wind, SCALAR)[1]]
    # and a whole fixed-step flight with δ, r and W0 moving, to the last bit (recorded likewise)
    run = simulate(KiteParams(), 20.0, lambda t: math.radians(45 + 5 * math.sin(t)),
                   lambda t: 6.0 + 0.5 * math.sin(0.3 * t), x0=[0.9, 0.05, 0.3, 0.2], dt=0.01,
                   bridle_length=lambda t: 1.0 + 0.1 * math.sin(0.7 * t), l=100.0)
    assert [float(v).hex() for v in run.x[-1]] == [
        "0x1.0e76d234fdec5p+0", "-0x1.8322dfe30154bp-7", "0x1.1e74fa4eb9eefp-3",
        "0x1.0594d575d2cc1p-5"]
    np.testing.assert_array_equal(run.l, 100.0)


def test_energy_balance_with_the_winch_reeling():
    """With C_N ≡ 0, T + V changes by exactly the work of the line: d(T+V)/dt = −T·l̇.

    The hanging kite swinging 40° out, its line forced in and out by ±20 m (l̇ up to 2.5 m/s)
    over one 50 s cycle of the winch (two were flown before: the same work exchanged, 131 J,
    and the same 5e-12 relative balance, measured). It starts with the bridle along the line
    (φ = Γ), so the pitch mode is only driven by the winch and the tension stays smooth enough
    for Simpson's rule on 0.01 s samples (a whirling bridle, as above, puts 150 N spikes into
    T). The winch's work ∫T·l̇ dt must account for the kite's energy change at every sample.
    """
    run, kite_energy, winch_work = reeled_line_energy(20.0, 50.0, 50.0)
    assert run.t[-1] == pytest.approx(50.0)
    exchanged = np.ptp(winch_work)
    # the winch does real work: tens of joules, against a kite energy of the same order
    assert exchanged > 10.0
    balance = kite_energy - kite_energy[0] + winch_work
    # measured 6e-10 J; a winch term off by a factor moves it by joules
    assert np.max(np.abs(balance)) < 1e-8 * exchanged
    # without the line's work the energy is far from constant
    assert np.ptp(kite_energy) > 0.3 * exchanged
