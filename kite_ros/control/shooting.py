"""Direct multiple shooting of the kite with δ, r and the line moved by their accelerations.

No ROS here. The one transcription that the optimal-plan bounds
(:func:`kite_ros.analysis.winch_study.gust_bound`, ``causal_gust_bound``) and the receding
planner law (:mod:`kite_ros.control.planner`) build on.

- :func:`shooting_model`: the model's own equations (:func:`~kite_ros.model.state_derivative`)
  with x = (Γ, Γ̇, θ, θ̇, δ, δ̇, r, ṙ, l, l̇) and a = (δ̈, r̈, l̈), one interval's RK4 step
  (the wind linear within it) mapped over the intervals, and the loads (tension, α).
- :func:`add_plan`: one plan in a CasADi ``Opti``: nodes, piecewise-constant accelerations, a
  start state, the winds at the nodes (numbers or ``Opti`` parameters), every servo's range,
  speed and acceleration, tension floor and stall limit at the nodes, an optional end at rest.
- :func:`solve`: IPOPT on the problem: solution (the last iterate if it failed), status, CPU.
- SI units and radians.
"""

from __future__ import annotations

import os
import time
from collections.abc import Sequence
from typing import Any, NamedTuple

import casadi
import numpy as np

from kite_ros.actuator import ServoParams
from kite_ros.model import Bridle, KiteParams, airflow, line_tension, state_derivative
from kite_ros.model.casadi_math import CASADI

__all__ = ["PlanVariables", "ShootingModel", "add_plan", "configure", "peak_error",
           "shooting_model", "solve"]

#: The transcription's model: ``rhs(x, a, w)``, the mapped ``step(x, a, w_start, w_end)`` and
#: ``loads(x, a, w)`` (tension N, α rad).
ShootingModel = tuple[Any, Any, Any]


class PlanVariables(NamedTuple):
    """One plan's variables and expressions in an ``Opti``."""

    nodes: Any
    """The nodes, 10 × (n + 1)."""
    accels: Any
    """The accelerations, 3 × n."""
    error: Any
    """The Q error l·sin Γ − setpoint at the nodes (m), 1 × (n + 1)."""
    pull: Any
    """The accelerations' sum of squares, each over its limit."""
    violation: Any
    """With a ``penalty``: the sum over the nodes of the tension below the floor (N) and |α|
    over its limit (rad), to be costed; 0 otherwise."""


def shooting_model(params: KiteParams, n: int, period: float, substeps: int,
                   build: str | None = None) -> ShootingModel:
    """The plans' model, for :func:`add_plan`: ``rhs``, the mapped RK4 ``step`` and ``loads``.

    ``rhs(x, a, w)``; one interval's RK4 step of ``period`` (s) in ``substeps`` steps, mapped
    over ``n`` intervals, ``step(x, a, w_start, w_end)`` (the wind linear within it): the
    state at the interval's end, and the states after each of its substeps (10 × substeps,
    the end last; mapped, the intervals' side by side);
    ``loads(x, a, w)`` (tension N, α rad). ``build``: a directory where ``step`` and ``loads``
    are compiled to C, and so their derivatives (CasADi's JIT, the system's C compiler,
    ``-O1``; the caller removes it). x = (Γ, Γ̇, θ, θ̇, δ, δ̇, r, ṙ, l, l̇), a = (δ̈, r̈, l̈):
    the model's own equations with δ, r and l moved by their accelerations.
    """
    x = casadi.SX.sym("x", 10)
    a = casadi.SX.sym("a", 3)
    w = casadi.SX.sym("w")

    def parts(xx: Any, aa: Any) -> tuple[list[Any], Bridle]:
        return ([xx[i] for i in range(4)],
                Bridle(xx[4], xx[6], xx[5], aa[0], xx[7], aa[1], xx[8], xx[9], aa[2]))

    def rhs(xx: Any, aa: Any, ww: Any) -> Any:
        kite, bridle = parts(xx, aa)
        return casadi.vertcat(*state_derivative(params, kite, bridle, ww, CASADI),
                              xx[5], aa[0], xx[7], aa[1], xx[9], aa[2])

    w_start, w_end = casadi.SX.sym("w_start"), casadi.SX.sym("w_end")
    h = period / substeps
    xk = x
    path = []
    for j in range(substeps):
        w0, wm, w1 = (w_start + (w_end - w_start) * (j + f) / substeps for f in (0.0, 0.5, 1.0))
        k1 = rhs(xk, a, w0)
        k2 = rhs(xk + 0.5 * h * k1, a, wm)
        k3 = rhs(xk + 0.5 * h * k2, a, wm)
        k4 = rhs(xk + h * k3, a, w1)
        xk = xk + h / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        path.append(xk)
    compiled: dict[str, Any] = ({"jit": True, "compiler": "shell", "jit_cleanup": False,
                                 "jit_options": {"flags": ["-O1"], "verbose": False,
                                                 "cleanup": False,
                                                 "directory": build + os.sep}}
                                if build else {})
    step = casadi.Function("step", [x, a, w_start, w_end], [xk, casadi.horzcat(*path)],
                           compiled).map(n)
    kite, bridle = parts(x, a)
    loads = casadi.Function("loads", [x, a, w], [line_tension(params, kite, bridle, w, CASADI),
                                                 airflow(params, kite, bridle, w, CASADI)[1]],
                            compiled)
    return rhs, step, loads


def add_plan(opti: Any, params: KiteParams, model: ShootingModel, start: Any, winds: Any,
             setpoint: Any,
             servos: Sequence[tuple[ServoParams, tuple[float, float]] | None],
             tension_floor: float, end_at_rest: bool,
             alpha_limit: float | None = None, soft: bool = False,
             end_cycle: int = 0, between: bool = False) -> PlanVariables:
    """One plan in ``opti``: its nodes, accelerations, Q error and pull.

    ``start``: the state at node 0 (10 numbers, or an ``Opti`` parameter); ``winds`` (m/s) at
    the n + 1 nodes (an array, or a 1 × (n + 1) parameter); ``setpoint``: the altitude of Q
    (m, a number or a parameter). ``servos``: for δ, r and l, the servo whose speed and
    acceleration limits bound the motion and its range, or ``None``: that one is held
    (acceleration 0). At every node but the last: tension ≥ ``tension_floor`` N and
    |α| ≤ ``alpha_limit`` (rad; the stall by default). ``end_at_rest``: the last node is an
    equilibrium in the last node's wind (every derivative zero). ``end_cycle``: the last node
    equals node n − ``end_cycle`` (every state; 0: no such end): the plan ends on a cycle of
    that many intervals, which its accelerations flown again repeat in a constant wind (a
    rest point is such a cycle; a kite pumped on the line is another). ``between``: the
    tension floor and the stall limit also after every RK4 substep of each interval, with
    its acceleration (the last one the interval's end): reeled at 10 m/s², the line's speed,
    and so the airspeed and the tension, change by 1 m/s within a 0.1 s interval. Returns the
    nodes
    (10 × (n + 1)) and accelerations (3 × n) variables, the Q error l·sin Γ − setpoint at the
    nodes (m, an expression to bound) and the accelerations' sum of squares, each over its
    limit. A numeric ``start`` is also the nodes' initial guess. ``soft``: the tension floor
    and the stall limit may be passed, by slacks whose sum is returned (``violation``) for the
    caller to cost (an exact penalty: with a weight above their multipliers the plan keeps
    them where it can, and a problem that cannot keep them still has a plan).
    """
    rhs, step, loads = model
    w = casadi.DM(np.asarray(winds, dtype=float)).T if isinstance(winds, np.ndarray) else winds
    n = w.shape[1] - 1
    nodes, accels = opti.variable(10, n + 1), opti.variable(3, n)
    opti.subject_to(nodes[:, 0] == start)
    ends, path = step(nodes[:, :n], accels, w[:, :n], w[:, 1:])
    opti.subject_to(nodes[:, 1:] == ends)
    tension, alpha = loads.map(n)(nodes[:, :n], accels, w[:, :n])
    if between:
        substeps = path.shape[1] // n
        # Each interval's acceleration and linear wind at its substeps' ends.
        spread = casadi.DM(np.kron(np.eye(n), np.ones((1, substeps))))
        share = casadi.DM(np.tile(np.arange(1, substeps + 1) / substeps, n)).T
        w_path = w[:, :n] @ spread + share * ((w[:, 1:] - w[:, :n]) @ spread)
        t_path, a_path = loads.map(n * substeps)(path, accels @ spread, w_path)
        tension, alpha = casadi.horzcat(tension, t_path), casadi.horzcat(alpha, a_path)
    checks = tension.shape[1]
    stall = params.alpha_stall if alpha_limit is None else alpha_limit
    violation: Any = 0.0
    if soft:
        below, over = opti.variable(1, checks), opti.variable(1, checks)
        opti.subject_to(below >= 0.0)
        opti.subject_to(over >= 0.0)
        opti.set_initial(below, 0.0)
        opti.set_initial(over, 0.0)
        opti.subject_to(tension + below >= tension_floor)
        opti.subject_to(opti.bounded(-stall - over, alpha, stall + over))
        violation = casadi.sum2(below) + casadi.sum2(over)
    else:
        opti.subject_to(tension >= tension_floor)
        opti.subject_to(opti.bounded(-stall, alpha, stall))
    scale: Any = 0.0
    for i, limits in enumerate(servos):
        if limits is None:
            opti.subject_to(accels[i, :] == 0.0)
            continue
        servo, (lo, hi) = limits
        opti.subject_to(opti.bounded(lo, nodes[4 + 2 * i, :], hi))
        opti.subject_to(opti.bounded(-servo.rate_limit, nodes[5 + 2 * i, :], servo.rate_limit))
        opti.subject_to(opti.bounded(-servo.accel_limit, accels[i, :], servo.accel_limit))
        scale += casadi.sumsqr(accels[i, :] / servo.accel_limit)
    if end_at_rest:
        opti.subject_to(rhs(nodes[:, n], casadi.DM.zeros(3), w[:, n]) == 0)
    if end_cycle:
        if not 0 < end_cycle <= n:
            raise ValueError(f"end_cycle ({end_cycle}) must be within the plan's {n} intervals")
        opti.subject_to(nodes[:, n] == nodes[:, n - end_cycle])
    if not isinstance(start, casadi.MX):
        opti.set_initial(nodes, np.tile(np.asarray(start, dtype=float)[:, None], (1, n + 1)))
    return PlanVariables(nodes, accels, nodes[8, :] * casadi.sin(nodes[0, :]) - setpoint, scale,
                         violation)


def peak_error(nodes: np.ndarray, setpoint: float, first: int = 0) -> float:
    """The largest |Q error| l·sin Γ − ``setpoint`` (m) of a plan's ``nodes`` from node ``first``.

    ``nodes``: 10 × (n + 1), as :func:`add_plan`'s (a solution's values or a guess); the
    numbers of :attr:`PlanVariables.error`.
    """
    return float(np.max(np.abs(nodes[8, first:] * np.sin(nodes[0, first:]) - setpoint)))


def configure(opti: Any, ipopt: dict[str, Any] | None = None, expand: bool = True) -> None:
    """IPOPT for ``opti``: 3000 iterations, tol 1e-8, silent; ``ipopt``: options over those.

    ``expand``: the problem as one SX graph (not with compiled functions, which it would
    inline).
    """
    opti.solver("ipopt", {"print_time": False, "expand": expand},
                {"max_iter": 3000, "print_level": 0, "sb": "yes", "tol": 1e-8, **(ipopt or {})})


def solve(opti: Any) -> tuple[Any, str, float, int]:
    """IPOPT on the configured ``opti``: solution, status, CPU (s) and iterations.

    The solution is the last iterate if IPOPT failed. The status: "solved" (IPOPT's
    Solve_Succeeded), IPOPT's return status if it stopped otherwise with a solution
    (Solved_To_Acceptable_Level), or "failed: " and the reason.
    """
    cpu = time.process_time()
    try:
        solution: Any = opti.solve()
        status = solution.stats()["return_status"]
        status = "solved" if status == "Solve_Succeeded" else status
    except RuntimeError as error:  # IPOPT did not converge: the last iterate, said so
        solution, status = opti.debug, f"failed: {str(error).splitlines()[-1]}"
    return solution, status, time.process_time() - cpu, int(solution.stats()["iter_count"])

