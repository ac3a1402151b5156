"""Equations of motion of the single-line kite, from the Lagrangian of the paper (section 2).

Frame and coordinates
---------------------
Earth frame T: x downwind (the wind blows along +x), z up; the motion is in the x–z plane.
Generalised coordinates: Γ, the elevation of the main line above the ground (the paper's
"azimuth"), and θ, the kite's pitch (nose up positive). The state is x = (Γ, Γ̇, θ, θ̇) in rad and
rad/s. The bridle (length r from the confluence point Q to the centre of mass G, angle δ) and the
main line (length l, ground winch to Q) may move with time; their rates enter the equations (the
rheonomic terms), so they are part of :class:`Bridle`. A bridle without a line length uses
``params.l`` (fixed), and the equations are then exactly those of a fixed line.

Derivation (checked against a sympy derivation in ``test/test_dynamics_derivation.py``)
---------------------------------------------------------------------------------------
With φ = δ − θ and ψ = φ − Γ, the centre of mass is r_G = l·u(Γ) + r·u(φ), u(a) = (cos a, sin a),
so that ∂r_G/∂Γ = l·e(Γ) and ∂r_G/∂θ = −r·e(φ), with e(a) = (−sin a, cos a); l, δ and r are
given functions of time, not coordinates. For T = ½m|v_G|² + ½m r_g² θ̇² and V = m g z_G,
Lagrange's equations are m (∂r_G/∂q)·(a_G + g k) + m r_g² θ̈ δ_qθ = Q_q, where
a_G = (l̈ − l Γ̇²) u(Γ) + (2 l̇ Γ̇ + l Γ̈) e(Γ) + (r̈ − r φ̇²) u(φ) + (2 ṙ φ̇ + r φ̈) e(φ).
With e(Γ)·u(φ) = sin ψ, e(Γ)·e(φ) = cos ψ, e(φ)·u(Γ) = −sin ψ, collecting Γ̈ and θ̈:

    m [ l²          −l r cos ψ ] [Γ̈]   [ b_Γ ]
      [ −l r cos ψ   r² + r_g² ] [θ̈] = [ b_θ ],

    b_Γ = Q_Γ − m l (2l̇Γ̇ + (r̈ − rφ̇²) sin ψ + (2ṙφ̇ + rδ̈) cos ψ + g cos Γ),
    b_θ = Q_θ + m r ((lΓ̇² − l̈) sin ψ + 2l̇Γ̇ cos ψ + 2ṙφ̇ + rδ̈ + g cos φ),

whose determinant is m² l² (r_g² + r² sin² ψ), the paper's |A| (eq. 20). The winch adds the
Coriolis term 2l̇Γ̇ (reeling in spins the line up, as a skater pulling in her arms) and the line's
own acceleration l̈ along u(Γ), which only the pitch equation feels. The generalised
aerodynamic forces are Q_Γ = N l cos(Γ + θ) and Q_θ = N (x_cp − r cos δ) (eqs. 12–13), with the
normal force N = ½ ρ A |V_A|² C_N(α), V_A = v_G − W0 i, α = θ + atan(V_A·k / V_A·i) (eq. 11) and
x_cp = x_G − x_COP(α) (eq. 10). v_G = l̇ u(Γ) + l Γ̇ e(Γ) + ṙ u(φ) + r φ̇ e(φ) carries the
reeling speed into the airspeed.

The line pulls Q towards the winch with the tension T along −u(Γ); Q moves at l̇ u(Γ) + l Γ̇ e(Γ),
so the line does work −T l̇ on the kite: d(T + V)/dt = P_aero + P_bridle − T l̇, and T·l̇ is the
power the winch takes in (reel-out, positive) or gives (reel-in, negative).

All functions take ``xp``: numpy (the default, vectorised over any number of kites that share
the parameters) or :data:`~kite_ros.model.scalar_math.SCALAR` for plain floats.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np

from kite_ros.model.params import KiteParams
from kite_ros.model.scalar_math import SCALAR, scalar_kernel

__all__ = [
    "Bridle",
    "airflow",
    "com_position",
    "com_velocity",
    "energy",
    "generalised_forces",
    "line_length",
    "line_tension",
    "normal_force",
    "state_derivative",
]


class Bridle(NamedTuple):
    """Bridle and line geometry and their motion at one instant: the rheonomic inputs.

    Attributes
    ----------
    delta, delta_rate, delta_accel
        Bridle angle δ (rad) and its first and second time derivatives (rad/s, rad/s²).
    r, r_rate, r_accel
        Bridle length r (m) and its derivatives (m/s, m/s²).
    l, l_rate, l_accel
        Main line length l (m), ground winch to Q, and its derivatives (m/s, m/s²); ``l=None``
        is the fixed line of ``params.l`` (the rates must then be zero).

    """

    delta: Any
    r: Any
    delta_rate: Any = 0.0
    delta_accel: Any = 0.0
    r_rate: Any = 0.0
    r_accel: Any = 0.0
    l: Any = None
    l_rate: Any = 0.0
    l_accel: Any = 0.0


def line_length(params: KiteParams, bridle: Bridle) -> Any:
    """The main line length l (m) at this instant: ``bridle.l``, or ``params.l`` if it is None."""
    return params.l if bridle.l is None else bridle.l


def com_position(params: KiteParams, x: Any, bridle: Bridle, xp: Any = np) -> tuple[Any, Any]:
    """Centre of mass (x_G, z_G) in the earth frame (m), eq. 1."""
    gamma, theta = x[0], x[2]
    phi = bridle.delta - theta
    l = line_length(params, bridle)
    return (
        l * xp.cos(gamma) + bridle.r * xp.cos(phi),
        l * xp.sin(gamma) + bridle.r * xp.sin(phi),
    )


def com_velocity(params: KiteParams, x: Any, bridle: Bridle, xp: Any = np) -> tuple[Any, Any]:
    """Velocity of the centre of mass (ẋ_G, ż_G) in the earth frame (m/s), eq. 2."""
    gamma, dgamma, theta, dtheta = x[0], x[1], x[2], x[3]
    phi = bridle.delta - theta
    dphi = bridle.delta_rate - dtheta
    cos_phi, sin_phi = xp.cos(phi), xp.sin(phi)
    r_dphi = bridle.r * dphi
    l_dgamma = line_length(params, bridle) * dgamma
    cos_gamma, sin_gamma = xp.cos(gamma), xp.sin(gamma)
    # The reeling term comes last: with l̇ = 0 it adds an exact zero to the fixed-line sum.
    return (
        -l_dgamma * sin_gamma + bridle.r_rate * cos_phi - r_dphi * sin_phi
        + bridle.l_rate * cos_gamma,
        l_dgamma * cos_gamma + bridle.r_rate * sin_phi + r_dphi * cos_phi
        + bridle.l_rate * sin_gamma,
    )


def airflow(params: KiteParams, x: Any, bridle: Bridle, wind: Any, xp: Any = np) -> tuple[Any, Any]:
    """Squared airspeed |V_A|² (m²/s²) and angle of attack α (rad), eqs. 9 and 11.

    ``wind`` is W0 (m/s) along +x. The paper's α = θ + atan(V_A·k / V_A·i) assumes the air
    comes from upwind (V_A·i < 0); atan2 of the negated components is the same there and stays
    meaningful when the kite overruns the wind.
    """
    vx, vz = com_velocity(params, x, bridle, xp)
    ax = vx - wind
    return ax * ax + vz * vz, x[2] + xp.arctan2(-vz, -ax)


def normal_force(
    params: KiteParams, x: Any, bridle: Bridle, wind: Any, xp: Any = np
) -> tuple[Any, Any]:
    """Aerodynamic normal force N = ½ρA|V_A|²C_N(α) (N) along n, and its arm x_cp (m), eq. 10.

    x_cp = x_G − x_COP(α) is the distance from the centre of pressure to the centre of mass.
    """
    airspeed_sq, alpha = airflow(params, x, bridle, wind, xp)
    cn, xcop_over_c = params.aero.coefficients(alpha, xp)
    return (
        0.5 * params.rho * params.A * airspeed_sq * cn,
        params.x_com - params.c * xcop_over_c,
    )


def generalised_forces(
    params: KiteParams, x: Any, bridle: Bridle, wind: Any, xp: Any = np
) -> tuple[Any, Any]:
    """Generalised aerodynamic forces (Q_Γ, Q_θ) in N·m (eqs. 12–13)."""
    normal_force_, x_cp = normal_force(params, x, bridle, wind, xp)
    return (
        normal_force_ * line_length(params, bridle) * xp.cos(x[0] + x[2]),
        normal_force_ * (x_cp - bridle.r * xp.cos(bridle.delta)),
    )


def state_derivative(
    params: KiteParams, x: Any, bridle: Bridle, wind: Any, xp: Any = np
) -> tuple[Any, Any, Any, Any]:
    """Time derivative of the state, (Γ̇, Γ̈, θ̇, θ̈).

    Parameters
    ----------
    x
        State (Γ, Γ̇, θ, θ̇) in rad, rad/s: a sequence of four floats or arrays (leading axis).
    bridle
        Bridle geometry and motion at this instant.
    wind
        Wind speed W0 (m/s) along +x of the earth frame.
    params
        Kite parameters.
    xp
        numpy or :data:`~kite_ros.model.scalar_math.SCALAR` (then this function traced into
        straight-line code, :func:`~kite_ros.model.scalar_math.scalar_kernel`).
    """
    if xp is SCALAR:
        kernel = scalar_kernel(state_derivative, params, ("state", "bridle", "float"),
                               bridle.l is None)
        if kernel is not None:
            return kernel(*x, *bridle, wind)  # type: ignore[return-value]
    gamma, dgamma, theta, dtheta = x[0], x[1], x[2], x[3]
    l, g, r_g = line_length(params, bridle), params.g, params.r_g
    r, dr = bridle.r, bridle.r_rate
    dl, ddl = bridle.l_rate, bridle.l_accel
    phi = bridle.delta - theta
    dphi = bridle.delta_rate - dtheta
    psi = phi - gamma
    sin_psi, cos_psi = xp.sin(psi), xp.cos(psi)
    q_gamma, q_theta = generalised_forces(params, x, bridle, wind, xp)
    # Right-hand side b of M·q̈ = b, per unit mass. The winch terms come last in each sum: with
    # l̇ = l̈ = 0 they add exact zeros, so a fixed line gives today's numbers bit for bit.
    b_gamma = q_gamma / params.m - l * (
        (bridle.r_accel - r * dphi * dphi) * sin_psi
        + (2.0 * dr * dphi + r * bridle.delta_accel) * cos_psi
        + g * xp.cos(gamma)
        + 2.0 * dl * dgamma
    )
    b_theta = q_theta / params.m + r * (
        l * dgamma * dgamma * sin_psi + 2.0 * dr * dphi + r * bridle.delta_accel + g * xp.cos(phi)
        + (2.0 * dl * dgamma * cos_psi - ddl * sin_psi)
    )
    # M⁻¹ per unit mass: adj(M) / (l² (r_g² + r² sin²ψ)).
    det = l * l * (r_g * r_g + r * r * sin_psi * sin_psi)
    off = l * r * cos_psi
    gamma_accel = ((r * r + r_g * r_g) * b_gamma + off * b_theta) / det
    theta_accel = (off * b_gamma + l * l * b_theta) / det
    return dgamma, gamma_accel, dtheta, theta_accel


def line_tension(params: KiteParams, x: Any, bridle: Bridle, wind: Any, xp: Any = np) -> Any:
    """Tension of the main line (N); negative means the line would have to push.

    The line is a massless rod pinned at both ends, so the force it exerts on the kite is along
    −u(Γ). The Γ equation holds the line's moment about the ground; the tension follows from the
    kite's momentum balance along the line: T = u(Γ)·(F_aero − m g k − m a_G). The winch enters
    through l̈ in a_G and through l̇ in θ̈ and the airspeed; T·l̇ is the winch's power (W).
    """
    if xp is SCALAR:
        kernel = scalar_kernel(line_tension, params, ("state", "bridle", "float"),
                               bridle.l is None, _single)
        if kernel is not None:
            return kernel(*x, *bridle, wind)[0]
    gamma, dgamma, theta, dtheta = x[0], x[1], x[2], x[3]
    _, _, _, theta_accel = state_derivative(params, x, bridle, wind, xp)
    r, dr = bridle.r, bridle.r_rate
    phi = bridle.delta - theta
    dphi = bridle.delta_rate - dtheta
    ddphi = bridle.delta_accel - theta_accel
    # a_G projected on u(Γ), using u(Γ)·e(Γ) = 0, u(Γ)·u(φ) = cos ψ and u(Γ)·e(φ) = −sin ψ.
    psi = phi - gamma
    a_along = (
        -line_length(params, bridle) * dgamma * dgamma
        + (bridle.r_accel - r * dphi * dphi) * xp.cos(psi)
        - (2.0 * dr * dphi + r * ddphi) * xp.sin(psi)
        + bridle.l_accel
    )
    force, _ = normal_force(params, x, bridle, wind, xp)
    # n = (sin θ, cos θ), so n·u(Γ) = sin(Γ + θ); k·u(Γ) = sin Γ.
    return force * xp.sin(gamma + theta) - params.m * params.g * xp.sin(gamma) - params.m * a_along


def _single(value: Any) -> tuple[Any]:
    return (value,)


def energy(params: KiteParams, x: Any, bridle: Bridle, xp: Any = np) -> Any:
    """Mechanical energy T + V (J) with the ground at z = 0."""
    vx, vz = com_velocity(params, x, bridle, xp)
    _, z = com_position(params, x, bridle, xp)
    kinetic = 0.5 * params.m * (vx * vx + vz * vz) + 0.5 * params.inertia * x[3] * x[3]
    return kinetic + params.m * params.g * z
