"""Nonlinear MPC of the kite on δ (and r), with CasADi and IPOPT; no ROS here.

- Prediction model: the model's own equations (:func:`kite_ros.model.state_derivative` with
  ``xp=CASADI``, rheonomic terms included) driven by the bridle servos, each a second-order
  system δ̈ = ω_n² (δ_ref − δ) − 2 ζ ω_n δ̇ on the motor's command, with the servos of
  :class:`~kite_ros.control.law.ActuatorLimits` (their rate and acceleration limits become
  constraints). The measured δ̇, ṙ start the prediction.
- Transcription: multiple shooting, one interval per control period, RK4 with
  :attr:`NmpcParams.substeps` steps per interval; the commands are held over each interval (the
  motor's zero-order hold). The wind measured now is held over the horizon.
- Constraints: the actuator ranges on commands and servo positions, the servo rate limits, and
  the servo acceleration limit at every node.
- Cost (dimensionless, each term over its scale): the error of the altitude of Q, l·sin Γ (m),
  l·Γ̇ (m/s), θ̇ (rad/s), the command moves, and a small pull of the commands to the
  operating point's: the equilibrium that holds the setpoint at the measured wind, with δ and r
  clear of their limits when r is a control (the pair that holds Q is not unique; this keeps
  both off their limits). The last node carries the infinite-horizon LQR
  cost-to-go about that point (discrete Riccati equation of the same transcription).
- Solver: IPOPT, warm-started from the previous solution shifted by one period, with a bounded
  iteration count. Every command says what happened (:class:`NmpcCommand.status`): when the
  solver fails, the law falls back to the previous plan's next command, or holds the measured
  bridle when it has none.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import casadi
import numpy as np
from scipy.optimize import brentq

from kite_ros.actuator import ServoParams
from kite_ros.control.law import ActuatorLimits, Command, Measurement, check_period, check_setpoint
from kite_ros.model import (
    Bridle,
    KiteParams,
    line_angle,
    load_factor,
    pitch_balance,
    state_derivative,
)
from kite_ros.model.casadi_math import CASADI

__all__ = ["Nmpc", "NmpcCommand", "NmpcParams"]

#: Distance to a bound (rad or m) within which a command counts as on that limit.
_BOUND_TOL = 1e-6
#: Changes of wind (m/s), setpoint (m), r (m) and δ (rad) below which the operating point and
#: terminal cost are kept.
_REFERENCE_TOL = (1e-3, 1e-4, 1e-4, math.radians(0.1))
#: Fraction of each actuator's range, at either end, that the operating point keeps clear of
#: when r is a control, so that neither ends on a limit.
_BAND = 0.1
#: Largest constraint violation (rad, m, rad/s) of an iterate the solver stopped on early that
#: the law still uses.
_FEASIBLE_TOL = 1e-6
#: Doubling steps of :func:`_dare`, at most: 2⁶⁰ periods of the Riccati recursion.
_DARE_STEPS = 60


@dataclass(frozen=True)
class NmpcParams:
    """Horizon, transcription, weights and solver limits of :class:`Nmpc`.

    Attributes
    ----------
    horizon
        Prediction horizon (s); a whole number of control periods.
    substeps
        RK4 steps per control period in the prediction.
    altitude_scale, climb_scale, pitch_rate_scale
        Scales of the altitude error of Q (m), of l·Γ̇ (m/s) and of θ̇ (rad/s) in the cost.
    delta_move_scale, r_move_scale
        Scales of one period's command move of δ (rad) and r (m).
    trim_weight
        Weight of the pull of the commands to the operating point's.
    pitch_rate_weight
        Weight of the θ̇ term.
    max_iterations
        IPOPT's iteration limit per control period.

    """

    horizon: float = 1.0
    substeps: int = 1
    altitude_scale: float = 0.2
    climb_scale: float = 0.05
    pitch_rate_scale: float = 0.05
    delta_move_scale: float = math.radians(1.0)
    r_move_scale: float = 0.01
    trim_weight: float = 1e-3
    pitch_rate_weight: float = 0.1
    max_iterations: int = 15


@dataclass(frozen=True)
class NmpcCommand(Command):
    """A :class:`~kite_ros.control.law.Command` that says how the MPC got it.

    Attributes
    ----------
    status
        ``"solved"``; ``"iteration_limit"`` (IPOPT stopped at its limit on a feasible plan, which
        is used); ``"fallback_plan"`` (the solver failed: the previous plan's next command);
        ``"fallback_hold"`` (failed with no plan: the measured δ and r held).
    solver_status
        IPOPT's own return status.
    iterations
        IPOPT iterations this period.
    solve_time
        Wall time of the solve (s).

    """

    status: str = "solved"
    solver_status: str = ""
    iterations: int = 0
    solve_time: float = 0.0


def _inside(value: float, bounds: tuple[float, float]) -> float:
    """``value`` clamped to ``bounds`` narrowed by :data:`_BAND` of their width at each end."""
    lo, hi = bounds
    margin = _BAND * (hi - lo)
    return min(max(value, lo + margin), hi - margin)


def _dare(a: np.ndarray, b: np.ndarray, q: np.ndarray, r: np.ndarray) -> np.ndarray:
    """The stabilising solution P of the discrete algebraic Riccati equation.

    P = AᵀPA − AᵀPB (R + BᵀPB)⁻¹ BᵀPA + Q, by the structured doubling algorithm (each step
    doubles the horizon of the Riccati recursion, so it converges quadratically). It equals
    :func:`scipy.linalg.solve_discrete_are` to 1e-10 (``test/test_nmpc.py``) but costs only
    8×8 products and solves: scipy's QZ route took 16 ms of CPU (100 ms of wall time) per call
    on the loaded 2-core machine, most of it in threaded BLAS, and the law solves it again
    whenever its operating point moves, which in a transient is every period.
    """
    eye = np.eye(a.shape[0])
    g = b @ np.linalg.solve(r, b.T)
    h = q
    for _ in range(_DARE_STEPS):
        w = eye + g @ h
        wa, wg = np.linalg.solve(w, a), np.linalg.solve(w, g)
        h_next = h + a.T @ h @ wa
        g = g + a @ wg @ a.T
        a = a @ wa
        if np.max(np.abs(h_next - h)) <= 1e-13 * np.max(np.abs(h_next)):
            return h_next
        h = h_next
    raise ValueError("NMPC: the Riccati equation of the terminal cost did not converge")


def _nearest_root(f: Callable[[Any], Any], bracket: tuple[float, float],
                  near: float) -> float | None:
    """The root of ``f`` in ``bracket`` nearest ``near`` (``f`` takes arrays), or None."""
    grid = np.linspace(bracket[0], bracket[1], 721)
    values = f(grid)
    crossings = np.flatnonzero(np.sign(values[:-1]) != np.sign(values[1:]))
    if crossings.size == 0:
        return None
    roots = [brentq(lambda v: float(f(v)), grid[i], grid[i + 1]) for i in crossings]
    return float(min(roots, key=lambda v: abs(v - near)))


class Nmpc:
    """Nonlinear MPC on δ, and on r when ``limits.r_range`` is given.

    Parameters
    ----------
    params
        The kite.
    limits
        The actuator ranges.
    setpoint
        Altitude of Q to hold, l·sin Γ (m).
    period
        Control period (s); also the shooting interval.
    settings
        Horizon, weights and solver limits.

    """

    def __init__(self, params: KiteParams, limits: ActuatorLimits, setpoint: float,
                 period: float, settings: NmpcParams | None = None) -> None:
        check_period(period)
        check_setpoint(params, setpoint)
        self.params = params
        self.limits = limits
        self.setpoint = setpoint
        self.period = period
        self.settings = settings or NmpcParams()
        intervals = round(self.settings.horizon / period)
        if intervals < 2:
            raise ValueError(f"the horizon ({self.settings.horizon} s) must span at least two "
                             f"control periods of {period} s")
        self.intervals = intervals
        self.moves_r = limits.r_range is not None
        self._build()
        self._guess: np.ndarray | None = None
        self._multipliers: tuple[np.ndarray, np.ndarray] | None = None
        self._sent: np.ndarray | None = None  # the last command
        self._terminal_key: tuple[float, float, float, float] | None = None
        self._terminal_value = np.empty(0)

    # --- the prediction model and the NLP, built once -----------------------------------------

    def _servos(self) -> list[tuple[ServoParams, tuple[float, float]]]:
        servos = [(self.limits.delta_servo, self.limits.delta_range)]
        if self.limits.r_range is not None:
            servos.append((self.limits.r_servo, self.limits.r_range))
        return servos

    def _build(self) -> None:
        s = self.settings
        servos = self._servos()
        nu = len(servos)
        nz = 4 + 2 * nu
        z = casadi.SX.sym("z", nz)
        u = casadi.SX.sym("u", nu)
        wind = casadi.SX.sym("wind")
        r_fixed = casadi.SX.sym("r_fixed")

        def accelerations(zz: Any, uu: Any) -> list[Any]:
            return [servo.natural_frequency ** 2 * (uu[i] - zz[4 + 2 * i])
                    - 2.0 * servo.damping * servo.natural_frequency * zz[5 + 2 * i]
                    for i, (servo, _) in enumerate(servos)]

        def rhs(zz: Any, uu: Any) -> Any:
            acc = accelerations(zz, uu)
            if self.moves_r:
                bridle = Bridle(zz[4], zz[6], zz[5], acc[0], zz[7], acc[1])
            else:
                bridle = Bridle(zz[4], r_fixed, zz[5], acc[0])
            kite = state_derivative(self.params, [zz[i] for i in range(4)], bridle, wind,
                                    CASADI)
            servo_rates = []
            for i in range(nu):
                servo_rates += [zz[5 + 2 * i], acc[i]]
            return casadi.vertcat(*kite, *servo_rates)

        h = self.period / s.substeps
        zk = z
        for _ in range(s.substeps):
            k1 = rhs(zk, u)
            k2 = rhs(zk + 0.5 * h * k1, u)
            k3 = rhs(zk + 0.5 * h * k2, u)
            k4 = rhs(zk + h * k3, u)
            zk = zk + h / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        self._step = casadi.Function("step", [z, u, wind, r_fixed], [zk])

        n = self.intervals
        setpoint = casadi.SX.sym("setpoint")
        u_prev = casadi.SX.sym("u_prev", nu)
        z_ref = casadi.SX.sym("z_ref", nz)
        u_ref = casadi.SX.sym("u_ref", nu)
        terminal_factor = casadi.SX.sym("terminal_factor", nz, nz)
        zs = [casadi.SX.sym(f"z{k}", nz) for k in range(n + 1)]
        us = [casadi.SX.sym(f"u{k}", nu) for k in range(n)]
        move_scales = [s.delta_move_scale, s.r_move_scale][:nu]
        half_ranges = [0.5 * (hi - lo) for _, (lo, hi) in servos]
        l = self.params.l

        def state_residuals(zz: Any) -> list[Any]:
            return [(l * casadi.sin(zz[0]) - setpoint) / s.altitude_scale,
                    l * zz[1] / s.climb_scale,
                    math.sqrt(s.pitch_rate_weight) * zz[3] / s.pitch_rate_scale]

        # The stage cost's weight on the state, linearised, for the terminal cost (DARE).
        self._state_weight = casadi.Function(
            "state_weight", [z, setpoint],
            [casadi.jacobian(casadi.vertcat(*state_residuals(z)), z)])
        self._linear = casadi.Function(
            "linear", [z, u, wind, r_fixed], [casadi.jacobian(zk, z), casadi.jacobian(zk, u)])
        self._move_weight = np.diag([1.0 / scale ** 2 for scale in move_scales])

        residuals: list[Any] = []
        constraints = []
        lbg: list[float] = []
        ubg: list[float] = []
        previous = u_prev
        trim_root = math.sqrt(s.trim_weight)
        for k in range(n):
            if k > 0:
                residuals += state_residuals(zs[k])
            for i in range(nu):
                residuals.append((us[k][i] - previous[i]) / move_scales[i])
                residuals.append(trim_root * (us[k][i] - u_ref[i]) / half_ranges[i])
            previous = us[k]
            constraints.append(self._step(zs[k], us[k], wind, r_fixed) - zs[k + 1])
            lbg += [0.0] * nz
            ubg += [0.0] * nz
            for i, (servo, _) in enumerate(servos):
                constraints.append(accelerations(zs[k], us[k])[i])
                lbg.append(-servo.accel_limit)
                ubg.append(servo.accel_limit)
        # Terminal cost: the infinite-horizon LQR cost-to-go about the operating point, so that
        # a horizon shorter than the pendulum mode still sees where the kite settles.
        residuals.append(casadi.mtimes(terminal_factor.T, zs[n] - z_ref))

        variables = []
        for k in range(n):
            variables += [zs[k], us[k]]
        variables.append(zs[n])
        x = casadi.vertcat(*variables)
        p = casadi.vertcat(wind, setpoint, u_prev, r_fixed, z_ref, u_ref,
                           casadi.vec(terminal_factor))
        residual = casadi.vertcat(*residuals)
        g = casadi.vertcat(*constraints)
        nlp = {"x": x, "f": casadi.sumsqr(residual), "g": g, "p": p}
        options: dict[str, Any] = {
            "print_time": False,
            "ipopt": {
                "print_level": 0,
                "max_iter": s.max_iterations,
                "tol": 1e-6,
                "acceptable_tol": 1e-4,
                "warm_start_init_point": "yes",
                "mu_init": 1e-4,
                "sb": "yes",
            },
        }
        self._solver = casadi.nlpsol("nmpc", "ipopt", nlp, options)
        self._lbg = np.array(lbg)
        self._ubg = np.array(ubg)
        self._nz, self._nu = nz, nu

        # Bounds per node: free kite, servos in range and within their rate limits.
        z_lo = [-math.inf] * 4
        z_hi = [math.inf] * 4
        for servo, (lo, hi) in servos:
            z_lo += [lo, -servo.rate_limit]
            z_hi += [hi, servo.rate_limit]
        u_lo = [lo for _, (lo, _hi) in servos]
        u_hi = [hi for _, (_lo, hi) in servos]
        self._u_lo, self._u_hi = np.array(u_lo), np.array(u_hi)
        self._lbx = np.array((z_lo + u_lo) * n + z_lo)
        self._ubx = np.array((z_hi + u_hi) * n + z_hi)

    # --- the operating point and the terminal cost ----------------------------------------------

    def _operating_point(self, wind: float, r_measured: float, delta_measured: float,
                         theta_measured: float) -> tuple[np.ndarray, np.ndarray]:
        """The equilibrium that holds the setpoint at ``wind``: its node and its commands.

        With r a control, δ is the measured δ kept :data:`_BAND` clear of its limits and r
        solves eq. 23 (which is linear in 1/r); if that r is not as clear of its limits it is
        clamped so and δ solves eq. 23 instead. With r fixed, δ is the
        root of eq. 23 nearest the measured δ. A δ out of range is clamped: the equilibrium is
        then the nearest one the motors reach. ``ValueError`` when the setpoint has no unstalled
        equilibrium at all.
        """
        params = self.params
        gamma = math.asin(self.setpoint / params.l)
        # Near the top of the envelope eqs. 23 and 24 have two roots each (one either side of
        # the highest Q): the law keeps to the branch the kite flies on.
        theta = _nearest_root(lambda th: line_angle(params, th, wind) - gamma,
                              (1e-6, min(params.alpha_stall, math.pi / 2) - 1e-9),
                              theta_measured)
        if theta is None:
            raise ValueError(f"NMPC: no unstalled equilibrium holds Q at {self.setpoint:.4g} m "
                             f"in a wind of {wind:.4g} m/s")
        lo, hi = self.limits.delta_range

        def bridle_for_pitch(r: float) -> float:
            root = _nearest_root(lambda d: pitch_balance(params, theta, d, wind, r),
                                 (lo, hi), delta_measured)
            if root is not None:
                return root
            ends = pitch_balance(params, theta, np.array([lo, hi]), wind, r)
            return lo if abs(ends[0]) < abs(ends[1]) else hi

        if self.limits.r_range is not None:
            delta = _inside(delta_measured, (lo, hi))
            cn, xcop_over_c = params.aero.coefficients(theta)
            x_cp = params.x_com - params.c * xcop_over_c
            inverse = (math.cos(delta) - math.cos(delta - theta)
                       / (load_factor(params, wind) * cn)) / x_cp
            r = 1.0 / inverse if inverse > 0.0 else math.inf
            if _inside(r, self.limits.r_range) != r:
                r = _inside(r, self.limits.r_range)
                delta = bridle_for_pitch(r)
        else:
            r = r_measured
            delta = bridle_for_pitch(r)
        # With δ on a limit the equilibrium is not the setpoint's: the nearest the motors reach.
        theta_eq = _nearest_root(lambda th: pitch_balance(params, th, delta, wind, r),
                                 (1e-6, min(params.alpha_stall, math.pi / 2) - 1e-9), theta)
        if theta_eq is None:
            raise ValueError(f"NMPC: no unstalled equilibrium at δ = {math.degrees(delta):.4g}°, "
                             f"r = {r:.4g} m, wind {wind:.4g} m/s")
        node = [float(line_angle(params, theta_eq, wind)), 0.0, theta_eq, 0.0, delta, 0.0]
        commands = [delta]
        if self.moves_r:
            node += [r, 0.0]
            commands.append(r)
        return np.array(node), np.array(commands)

    def _terminal(self, wind: float, r_measured: float, delta_measured: float,
                  theta_measured: float) -> np.ndarray:
        """Operating point and terminal-cost factor, as NLP parameters; cached while unchanged."""
        key = (wind, self.setpoint, r_measured, delta_measured)
        if self._terminal_key is not None and all(
                abs(a - b) < tol for a, b, tol in zip(key, self._terminal_key, _REFERENCE_TOL)):
            return self._terminal_value
        z_ref, u_ref = self._operating_point(wind, r_measured, delta_measured,
                                             theta_measured)
        a, b = (np.asarray(m) for m in self._linear(z_ref, u_ref, wind, r_measured))
        weight = np.asarray(self._state_weight(z_ref, self.setpoint))
        cost_to_go = _dare(a, b, weight.T @ weight, self._move_weight)
        # P = F Fᵀ; a tiny ridge keeps the factor defined for the states P hardly weighs.
        factor = np.linalg.cholesky(cost_to_go + 1e-9 * np.eye(a.shape[0]))
        self._terminal_key = key
        self._terminal_value = np.concatenate([z_ref, u_ref, factor.ravel(order="F")])
        return self._terminal_value

    # --- one control period ---------------------------------------------------------------------

    def _initial_node(self, m: Measurement) -> np.ndarray:
        """The measured state; the servo positions within their ranges and rates within limits.

        A measurement a hair outside a bound must not make the problem infeasible.
        """
        measured = [m.gamma, m.gamma_rate, m.theta, m.theta_rate, m.delta, m.delta_rate]
        if self.moves_r:
            measured += [m.r, m.r_rate]
        z0 = np.array(measured)
        for i, (servo, (lo, hi)) in enumerate(self._servos()):
            z0[4 + 2 * i] = min(max(z0[4 + 2 * i], lo), hi)
            z0[5 + 2 * i] = min(max(z0[5 + 2 * i], -servo.rate_limit), servo.rate_limit)
        return z0

    def reset(self, measurement: Measurement) -> None:
        """Forget the plan (no warm start, no fallback plan); the applied δ, r are the last move."""
        self._guess = None
        self._multipliers = None
        self._sent = np.array([measurement.delta, measurement.r][:self._nu])

    def update(self, measurement: Measurement) -> NmpcCommand:
        """Solve the horizon from ``measurement``; the first command of the plan.

        Raises ``ValueError`` for a non-finite measurement.
        """
        m = measurement
        values = (m.wind, m.gamma, m.gamma_rate, m.theta, m.theta_rate, m.delta, m.r)
        if not all(math.isfinite(v) for v in values):
            raise ValueError(f"NMPC: non-finite measurement {m}")
        z0 = self._initial_node(m)
        nz, nu, n = self._nz, self._nu, self.intervals
        stride = nz + nu
        measured_u = np.array([m.delta, m.r][:nu])
        u_prev = self._sent if self._sent is not None else measured_u
        if self._guess is None:
            # A cold start: the model rolled out with the applied bridle held, a guess without
            # defects in the dynamics.
            nodes = [z0]
            for _ in range(n):
                nodes.append(np.asarray(self._step(nodes[-1], measured_u, m.wind, m.r)).ravel())
            guess = np.concatenate([np.concatenate([node, measured_u]) for node in nodes[:-1]]
                                   + [nodes[-1]])
        else:
            guess = self._guess
        guess = np.clip(guess, self._lbx, self._ubx)
        lbx, ubx = self._lbx.copy(), self._ubx.copy()
        lbx[:nz] = ubx[:nz] = guess[:nz] = z0
        reference = self._terminal(m.wind, m.r, m.delta, m.theta)
        p = np.concatenate([[m.wind, self.setpoint], u_prev, [m.r], reference])
        kwargs: dict[str, Any] = {}
        if self._multipliers is not None:
            kwargs = {"lam_x0": self._multipliers[0], "lam_g0": self._multipliers[1]}
        start = time.perf_counter()
        try:
            solution = self._solver(x0=guess, p=p, lbx=lbx, ubx=ubx, lbg=self._lbg,
                                    ubg=self._ubg, **kwargs)
            stats = self._solver.stats()
            solver_status = str(stats["return_status"])
            iterations = int(stats["iter_count"])
            x_opt = np.asarray(solution["x"]).ravel()
            g_opt = np.asarray(solution["g"]).ravel()
            violation = max(float(np.max(self._lbg - g_opt, initial=0.0)),
                            float(np.max(g_opt - self._ubg, initial=0.0)))
            usable = bool(stats["success"]) or violation < _FEASIBLE_TOL
            usable = usable and bool(np.all(np.isfinite(x_opt)))
        except RuntimeError as error:  # CasADi raises on NaN in the model's evaluation
            solver_status, iterations, usable = f"error: {error}", 0, False
        solve_time = time.perf_counter() - start

        if usable:
            status = "solved" if solver_status == "Solve_Succeeded" else "iteration_limit"
            u0 = x_opt[nz:nz + nu]
            plan = x_opt
            self._multipliers = (np.asarray(solution["lam_x"]).ravel(),
                                 np.asarray(solution["lam_g"]).ravel())
        elif self._guess is not None:
            status = "fallback_plan"
            plan = self._guess
            u0 = plan[nz:nz + nu]
            self._multipliers = None
        else:
            status = "fallback_hold"
            plan = guess
            u0 = np.clip(measured_u, self._u_lo, self._u_hi)
            self._multipliers = None
        u0 = np.clip(u0, self._u_lo, self._u_hi)
        # Warm start of the next period: the plan shifted by one interval, its end repeated.
        self._guess = np.concatenate([plan[stride:], plan[-stride:]])
        self._sent = u0
        at_limit = (np.abs(u0 - self._u_lo) < _BOUND_TOL) | (np.abs(u0 - self._u_hi) < _BOUND_TOL)
        return NmpcCommand(
            delta=float(u0[0]),
            r=float(u0[1]) if self.moves_r else m.r,
            delta_saturated=bool(at_limit[0]),
            r_saturated=bool(at_limit[1]) if self.moves_r else False,
            status=status,
            solver_status=solver_status,
            iterations=iterations,
            solve_time=solve_time,
        )
