"""The ground winch studies (issue 9): modes against l, flight envelope, large gusts, pumping.

- :func:`modes_against_line` and :func:`hopf_band_against_line`: the model's stability at a
  given line length (``dataclasses.replace(params, l=...)``: with l constant the equations are
  those of a fixed line of that length; the equilibria do not depend on l, their modes do).
- :func:`flight_envelope`: the (W0, altitude of Q) that each actuator set holds in steady flight:
  a stable, unstalled point P with Q = l·sin Γ on the setpoint, for δ alone (r = params.r,
  l = params.l), δ and r, and δ, r and the winch's line range.
- :func:`gust_flights`: the 7 → 10 and 7 → 5.5 m/s ramps flown by ``pid`` with δ only, with δ
  and r, and in its winch mode.
- :func:`gust_bound`: the best any law can do in a large gust, the winch included: the smallest
  peak |Q error| of an open-loop plan over the whole ramp with the wind known in advance (an
  optimal-control problem; a lower bound on the peak of every causal law).
- :func:`steady_reeling_line_angle` and :func:`quasi_steady_drop_peak`: the highest line angle
  of the kite at rest on a line reeled at a steady speed, and the smallest peak |Q error| in a
  drop of a flight that is at every instant in such a steady state.
- :func:`pumping_demo`: an AWE pumping cycle (reel out at a held tension, bridle powered; reel
  in depowered) and its net energy per cycle from the winch power.
- SI units and radians inside; degrees only in column names that say so.
"""

from __future__ import annotations

import dataclasses
import math
import tempfile
import time
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Any, NamedTuple

import numpy as np

from kite_ros.actuator import MotorParams, ReelParams
from kite_ros.analysis.branches import useful_equilibria
from kite_ros.analysis.stability_map import hopf_points, point_stability
from kite_ros.control import Command, Flight, Measurement, TimedLaw, fly
from kite_ros.control.nmpc import NmpcParams
from kite_ros.control.planner import PlannerParams
from kite_ros.control.shooting import (
    PlanVariables,
    ShootingModel,
    add_plan,
    configure,
    peak_error,
    shooting_model,
    solve,
)
from kite_ros.control.winch_mode import CRUISE_DELTA, cruise_line
from kite_ros.model import (
    Bridle,
    KiteParams,
    airflow,
    line_tension,
    modes,
    state_derivative,
    useful_equilibrium,
)
from kite_ros.model.memo import memoized
from kite_ros.winch import HAND_WINCH, SMALL_GENERATOR, WinchParams
from kite_ros.wind import Ramp, WindProfile

__all__ = ["GUST_WINDS", "PumpingLaw", "WinchResults", "causal_gust_bound", "flight_envelope",
           "gust_bound", "gust_flights", "hopf_band_against_line", "modes_against_line",
           "nmpc_gust_flight", "planner_gust_flight", "planner_gust_flights", "pumping_demo",
           "quasi_steady_drop_peak", "section6_setpoint", "steady_reeling_line_angle",
           "winch_results", "winch_table_rows"]

FULL_DELTA_RANGE = (math.radians(20.0), math.radians(80.0))
R_RANGE = (0.7, 1.3)
#: The large gusts: 7 → 10 m/s and the drop 7 → 5.5 m/s, 5 s ramps at t = 20 s.
GUST_WINDS = {"gust_7_to_10": Ramp(7.0, 10.0, 20.0, 5.0),
              "drop_7_to_5.5": Ramp(7.0, 5.5, 20.0, 5.0)}
#: How close the issue asks the winch law to hold Q in the large gusts (m).
GUST_TOLERANCE = 0.5


def section6_setpoint(params: KiteParams) -> float:
    """The section-6 setpoint (m): Q of the δ = 55° equilibrium at 7 m/s on ``params.l``."""
    return params.l * math.sin(useful_equilibrium(params, math.radians(55.0), 7.0).gamma)


def modes_against_line(params: KiteParams, lengths: Sequence[float],
                       delta: float = math.radians(45.0), wind: float = 6.0
                       ) -> list[dict[str, Any]]:
    """Pitch and pendulum modes of P at (δ, W0) for each line length (m)."""
    rows = []
    for length in lengths:
        for mode in modes(replace(params, l=float(length)), delta, wind):
            rows.append({"l_m": float(length), "mode": mode.name, "eta_per_s": mode.eta,
                         "omega_rad_s": mode.omega,
                         "period_s": 2 * math.pi / mode.omega if mode.omega > 0 else math.inf})
    return rows


def hopf_band_against_line(params: KiteParams, lengths: Sequence[float],
                           winds: Sequence[float], delta_grid: np.ndarray
                           ) -> list[dict[str, Any]]:
    """Hopf points of P along δ at each (l, W0): where it loses and regains stability."""
    rows = []
    for length in lengths:
        kite = replace(params, l=float(length))
        for wind in winds:
            points, abscissa = hopf_points(kite, float(wind), delta_grid)
            unstable = np.isfinite(abscissa) & (abscissa > 0)
            rows.append({
                "l_m": float(length), "wind_m_s": float(wind),
                "hopf_delta_deg": " ".join(f"{math.degrees(p.delta):.3f}" for p in points),
                "unstable_delta_min_deg": (math.degrees(delta_grid[unstable].min())
                                           if unstable.any() else math.nan),
                "unstable_delta_max_deg": (math.degrees(delta_grid[unstable].max())
                                           if unstable.any() else math.nan),
            })
    return rows


def _stable_gammas(params: KiteParams, deltas: np.ndarray, winds: np.ndarray) -> np.ndarray:
    """Γ of a stable P on the (wind, δ) grid, NaN where there is none (shape (W, D))."""
    abscissa, _, _, gamma = point_stability(params, deltas[None, :], winds[:, None])
    return np.where(np.isfinite(abscissa) & (abscissa < 0), gamma, np.nan)


def _held(q: np.ndarray, altitudes: np.ndarray) -> np.ndarray:
    """Which altitudes lie between two neighbours of ``q`` (..., D) along its last axis, (A,)."""
    lo = np.fmin(q[..., :-1], q[..., 1:]).reshape(-1)
    hi = np.fmax(q[..., :-1], q[..., 1:]).reshape(-1)
    ok = np.isfinite(lo) & np.isfinite(hi)
    lo, hi = lo[ok], hi[ok]
    return np.array([bool(np.any((lo <= h) & (h <= hi))) for h in altitudes])


def flight_envelope(params: KiteParams, winds: np.ndarray, altitudes: np.ndarray,
                    l_range: tuple[float, float], deltas: np.ndarray | None = None,
                    rs: np.ndarray | None = None) -> list[dict[str, Any]]:
    """For each (W0, altitude of Q): whether δ, δ + r and δ + r + winch hold it steadily.

    Held: some bridle (δ on ``deltas``, r on ``rs`` within 0.7–1.3 m) has a stable P, and a line
    length (``params.l``, or within ``l_range`` with the winch) puts Q = l·sin Γ on it.
    Between grid points Q is taken as continuous in δ (a stable neighbour pair brackets it).
    """
    deltas = np.radians(np.linspace(20.0, 80.0, 61)) if deltas is None else deltas
    rs = np.linspace(*R_RANGE, 7) if rs is None else rs
    per_r = np.stack([_stable_gammas(replace(params, r=float(r)), deltas, winds) for r in rs])
    nominal = _stable_gammas(params, deltas, winds)
    rows = []
    for i, wind in enumerate(winds):
        sin_nominal = np.sin(nominal[i])
        sin_all = np.sin(per_r[:, i, :])
        delta_only = _held(params.l * sin_nominal, altitudes)
        delta_r = _held(params.l * sin_all, altitudes) | _held(params.l * sin_all.T, altitudes)
        s = sin_all[np.isfinite(sin_all)]
        winch = ((altitudes[:, None] >= l_range[0] * s[None, :])
                 & (altitudes[:, None] <= l_range[1] * s[None, :])).any(axis=1) \
            if s.size else np.zeros(altitudes.shape, bool)
        for h, a, b, c in zip(altitudes, delta_only, delta_r, winch):
            rows.append({"wind_m_s": float(wind), "altitude_m": float(h), "delta": int(a),
                         "delta_r": int(b), "delta_r_winch": int(c)})
    return rows


def _summary(params: KiteParams, name: str, wind: str, flight: Flight) -> dict[str, Any]:
    bridle = Bridle(flight.delta, flight.r, l=flight.l)
    alpha = airflow(params, flight.x.T, bridle, flight.wind)[1]
    # α at the servos' and the winch's speeds too (differenced from the applied motion): a line
    # reeled at 1 m/s moves the airspeed by as much, which the column above leaves out.
    rates = [np.gradient(v, flight.t) for v in (flight.delta, flight.r, flight.l)]
    moving = Bridle(flight.delta, flight.r, rates[0], 0.0, rates[1], 0.0, flight.l, rates[2])
    alpha_moving = np.abs(airflow(params, flight.x.T, moving, flight.wind)[1])
    stalled_moving = np.flatnonzero(alpha_moving > params.alpha_stall)
    error = flight.error
    beyond = np.flatnonzero(np.abs(error) > GUST_TOLERANCE)
    frozen = [e.message for e in flight.events if e.kind == "frozen"]
    stalled = np.flatnonzero(np.abs(alpha) > params.alpha_stall)
    slack = np.flatnonzero(flight.tension < 0.0)
    held = not beyond.size and not frozen and not stalled.size and not slack.size
    # The same with α at the servos' and the winch's speeds: the stall a reeling winch meets.
    held_moving = not beyond.size and not frozen and not stalled_moving.size and not slack.size
    return {"actuators": name, "wind": wind, "held_within_0.5m": int(held),
            "held_within_0.5m_moving": int(held_moving),
            "peak_error_m": float(np.max(np.abs(error))), "final_error_m": float(error[-1]),
            "first_beyond_0.5m_s": float(flight.t[beyond[0]]) if beyond.size else math.nan,
            "first_stall_s": float(flight.t[stalled[0]]) if stalled.size else math.nan,
            "first_stall_moving_s": float(flight.t[stalled_moving[0]]) if stalled_moving.size
            else math.nan,
            "alpha_max_moving_deg": math.degrees(float(alpha_moving.max())),
            "first_slack_s": float(flight.t[slack[0]]) if slack.size else math.nan,
            "ended_by": frozen[0] if frozen else "",
            "end_s": float(flight.t[-1]),
            "l_min_m": float(flight.l.min()), "l_max_m": float(flight.l.max()),
            "delta_min_deg": math.degrees(float(flight.delta.min())),
            "delta_max_deg": math.degrees(float(flight.delta.max())),
            "tension_min_n": float(flight.tension.min())}


def gust_flights(params: KiteParams, t_final: float = 200.0, law: str = "pid",
                 winch: WinchParams = HAND_WINCH, winds: Sequence[str] = tuple(GUST_WINDS),
                 ) -> tuple[list[dict[str, Any]], dict[str, Flight]]:
    """The large gusts at the section-6 setpoint, flown with δ; δ + r; δ + r + winch.

    δ in 20–80° (the winch mode narrows it to its stable 20–40°), r in 0.7–1.3 m, the line in
    the winch's range. With the winch the kite starts at the cruise bridle on the line that puts
    its Q on the setpoint. ``winds``: the names of :data:`GUST_WINDS` to fly, all by default.
    """
    setpoint = section6_setpoint(params)
    start_line = cruise_line(params, setpoint, 7.0)
    rows, flights = [], {}
    for wind_name in winds:
        profile = GUST_WINDS[wind_name]
        runs = {
            "delta": fly(params, law, profile, t_final, setpoint=setpoint,
                         delta_range=FULL_DELTA_RANGE),
            "delta_r": fly(params, law, profile, t_final, setpoint=setpoint,
                           delta_range=FULL_DELTA_RANGE, r_range=R_RANGE),
            "delta_r_winch": fly(params, law, profile, t_final, setpoint=setpoint,
                                 delta_range=FULL_DELTA_RANGE, r_range=R_RANGE,
                                 delta0=CRUISE_DELTA, l=start_line,
                                 l_range=(winch.l_min, winch.l_max), winch=winch),
        }
        for name, flight in runs.items():
            flights[f"{wind_name}/{name}"] = flight
            rows.append(_summary(params, name, wind_name, flight))
    return rows, flights


def nmpc_gust_flight(params: KiteParams, wind_name: str, settings: NmpcParams | None = None,
                     winch: WinchParams = HAND_WINCH, t_final: float = 40.0,
                     ramp_start: float | None = None) -> tuple[dict[str, Any], Flight]:
    """A large gust flown by ``nmpc`` with δ, r and the winch; its summary and the flight.

    The start and ranges of :func:`gust_flights`' winch column (δ 20–80°, r 0.7–1.3 m, the
    line in ``winch``'s range, the cruise bridle on the start line). The summary adds the
    law's CPU time per control period (median, p99, s) and how many periods fell back.
    ``ramp_start``: the ramp's start (s) instead of :data:`GUST_WINDS`' 20 s (the kite starts
    in steady flight, so an earlier ramp is the same flight sooner).
    """
    from kite_ros.control import ActuatorLimits
    from kite_ros.control.nmpc import Nmpc

    setpoint = section6_setpoint(params)
    start_line = cruise_line(params, setpoint, 7.0)
    l_range = (winch.l_min, winch.l_max)
    limits = ActuatorLimits(FULL_DELTA_RANGE, R_RANGE, l_range=l_range, l_servo=winch)
    law = TimedLaw(Nmpc(params, limits, setpoint, 0.05, settings))
    wind = GUST_WINDS[wind_name]
    if ramp_start is not None:
        wind = dataclasses.replace(wind, t_start=ramp_start)
    flight = fly(params, law, wind, t_final, setpoint=setpoint,
                 delta_range=FULL_DELTA_RANGE, r_range=R_RANGE, delta0=CRUISE_DELTA,
                 l=start_line, l_range=l_range, winch=winch)
    row = _summary(params, "nmpc_winch", wind_name, flight)
    cpu = np.array(law.cpu)
    peak = int(np.argmax(np.abs(flight.error)))
    row.update({"peak_at_s": float(flight.t[peak]),
                "cpu_median_s": float(np.median(cpu)), "cpu_p99_s": float(np.percentile(cpu, 99)),
                "winch": "hand" if winch is HAND_WINCH else "generator"
                if winch is SMALL_GENERATOR else "other"})
    return row, flight


def planner_gust_flight(params: KiteParams, wind_name: str,
                        settings: PlannerParams | None = None,
                        winch: WinchParams = SMALL_GENERATOR, t_final: float = 40.0,
                        ramp_start: float | None = None) -> tuple[dict[str, Any], Flight, Any]:
    """A large gust flown by the receding planner (:class:`~kite_ros.control.planner.Planner`).

    The start and ranges of :func:`nmpc_gust_flight`. The summary adds the solves' CPU time
    (median, max and total, s), how many failed, the largest servo tracking error against the
    plan (δ rad, r m, l m) and the largest drift of Γ (rad) from the previous plan at a replan.
    Returns the summary, the flight and the law (its ``solves`` and ``tracking``).
    """
    from kite_ros.control import ActuatorLimits
    from kite_ros.control.planner import Planner

    setpoint = section6_setpoint(params)
    start_line = cruise_line(params, setpoint, 7.0)
    l_range = (winch.l_min, winch.l_max)
    limits = ActuatorLimits(FULL_DELTA_RANGE, R_RANGE, l_range=l_range, l_servo=winch)
    law = Planner(params, limits, setpoint, 0.05, settings)
    wind = GUST_WINDS[wind_name]
    if ramp_start is not None:
        wind = dataclasses.replace(wind, t_start=ramp_start)
    cpu = time.process_time()
    flight = fly(params, law, wind, t_final, setpoint=setpoint,
                 delta_range=FULL_DELTA_RANGE, r_range=R_RANGE, delta0=CRUISE_DELTA,
                 l=start_line, l_range=l_range, winch=winch)
    total = time.process_time() - cpu
    row = _summary(params, "planner", wind_name, flight)
    solves = np.array([s["cpu_s"] for s in law.solves])
    tracking = np.abs(np.array([r[1:] for r in law.tracking]))
    drift = np.array([s["drift"] for s in law.solves[1:]])
    peak = int(np.argmax(np.abs(flight.error)))
    row.update({"peak_at_s": float(flight.t[peak]), "solves": len(law.solves),
                "solves_failed": sum(not s["status"] == "solved" for s in law.solves),
                "solve_cpu_median_s": float(np.median(solves)),
                "solve_cpu_max_s": float(solves.max()), "cpu_total_s": total,
                "tracking_delta_max_rad": float(tracking[:, 0].max()),
                "tracking_r_max_m": float(tracking[:, 1].max()),
                "tracking_l_max_m": float(tracking[:, 2].max()),
                "drift_gamma_max_rad": float(np.abs(drift[:, 0]).max()) if drift.size
                else math.nan,
                "winch": "hand" if winch is HAND_WINCH else "generator"
                if winch is SMALL_GENERATOR else "other"})
    return row, flight, law


def _pumping_planner_flight(params: KiteParams, wind_name: str,
                            t_final: float) -> tuple[dict[str, Any], Flight]:
    from kite_ros.control.planner import PumpingPlannerParams

    row, flight, _ = planner_gust_flight(params, wind_name, PumpingPlannerParams(),
                                         SMALL_GENERATOR, t_final)
    return row, flight


def planner_gust_flights(params: KiteParams, t_final: float = 200.0,
                         workers: int | None = None) -> list[tuple[dict[str, Any], Flight]]:
    """Each of :data:`GUST_WINDS` flown by the pumping planner (:func:`planner_gust_flight`).

    Its own settings (:class:`~kite_ros.control.planner.PumpingPlannerParams`), the small
    generator. Each flight takes 15–30 min of CPU over 200 s (a solve a second, 4–7 s of CPU
    each), so they fly side by side in processes of their own, ``workers`` at most (default:
    one per wind, no more than the CPUs). Returns (summary, flight) per wind, in the order of
    :data:`GUST_WINDS`; the summaries' CPU times are each process's own.
    """
    import multiprocessing
    import os
    from concurrent.futures import ProcessPoolExecutor

    names = list(GUST_WINDS)
    workers = workers or min(len(names), os.cpu_count() or 1)
    if workers == 1:
        return [_pumping_planner_flight(params, name, t_final) for name in names]
    # spawn: a fresh interpreter, not a fork of one holding CasADi's and matplotlib's state.
    with ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn")) as pool:
        return list(pool.map(_pumping_planner_flight, [params] * len(names), names,
                             [t_final] * len(names)))


def gust_bound(params: KiteParams, wind_name: str, t_end: float = 60.0, period: float = 0.05,
               substeps: int = 2, winch: WinchParams | None = HAND_WINCH,
               tension_floor: float = 0.05, delta_range: tuple[float, float] = FULL_DELTA_RANGE,
               end_at_rest: bool = True) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """The smallest peak |Q error| any plan reaches in a large gust; the plan.

    The optimal-control problem, solved by direct multiple shooting (IPOPT), from the start of
    the ramp (the kite at rest at the cruise bridle on the start line of :func:`gust_flights`)
    to ``t_end`` (s), one interval per control ``period`` (s), RK4 with ``substeps`` steps:
    - the model's own equations (:func:`~kite_ros.model.state_derivative`), with δ, r and l
      moved by their accelerations, piecewise constant: every motion within the motors' and
      the winch's ranges, speed and acceleration limits (``MotorParams()`` within
      ``delta_range``, ``ReelParams()``, ``winch``; ``winch=None`` holds the start line) is
      allowed, so the servos' own dynamics only narrow the choice;
    - the wind of :data:`GUST_WINDS` known over the whole ramp (linear within an interval);
    - no slack line (tension ≥ ``tension_floor`` N) and no stall (|α| ≤ α_stall) at every node;
    - the plan ends at rest in an equilibrium, unless not ``end_at_rest`` (the kite does not
      carry the problem past the end);
    - minimised: the peak |l·sin Γ − setpoint| over the nodes (plus a 1e-6 pull on the
      accelerations, each over its limit, to make the plan unique).
    A causal law knows the wind only as it comes, and flies limited servos: the peak is a lower
    bound on every law's. Returns the summary row and the plan (``t``, ``x`` the nodes
    (Γ, Γ̇, θ, θ̇, δ, δ̇, r, ṙ, l, l̇) × time, ``accel`` (δ̈, r̈, l̈) × interval, ``wind``,
    ``tension``, ``alpha``). The one-scenario case of :func:`causal_gust_bound`.
    """
    rows, plans = causal_gust_bound(params, wind_name, (), t_end, period, substeps, winch,
                                    tension_floor, delta_range, end_at_rest)
    row = {"wind": wind_name, "solver": rows[0]["solver"]}
    row.update({k: v for k, v in rows[0].items() if k not in _CAUSAL_COLUMNS})
    return row, plans[0]


#: The columns :func:`causal_gust_bound` adds to a plan's summary.
_CAUSAL_COLUMNS = ("wind", "scenario", "wind_profile", "shared_until_s", "solver",
                   "causal_bound_m", "cpu_s", "iterations")


def causal_gust_bound(params: KiteParams, wind_name: str,
                      branches: Sequence[WindProfile] = (Ramp(7.0, 6.25, 20.0, 2.5),),
                      t_end: float = 60.0, period: float = 0.05, substeps: int = 2,
                      winch: WinchParams | None = HAND_WINCH, tension_floor: float = 0.05,
                      delta_range: tuple[float, float] = FULL_DELTA_RANGE,
                      end_at_rest: bool = True,
                      initial: Sequence[dict[str, np.ndarray]] | None = None,
                      ipopt: dict[str, Any] | None = None, jit: bool = False,
                      ) -> tuple[list[dict[str, Any]], list[dict[str, np.ndarray]]]:
    """The smallest peak |Q error| a causal law can reach on the worse of several winds; plans.

    A scenario tree (two-stage robust multiple shooting): one plan of :func:`gust_bound` per
    wind, the :data:`GUST_WINDS` ``wind_name`` first and then each of ``branches`` (winds that
    agree with it up to a time and then differ, e.g. the same ramp stopped early), on the same
    nodes from the main wind's ramp start to ``t_end`` (s), each with every limit of
    :func:`gust_bound` and ending at rest in its own final wind; and non-anticipativity: the
    accelerations of interval k are equal in the main plan and a branch's while their winds
    are equal at nodes 0..k (the plans' wind is linear between nodes, so that is on
    [t_0, t_k]; to 1e-12 m/s): a law deciding at t_k has seen only the wind up to t_k, and with
    equal controls from the same start the states are equal. Minimised: the largest peak
    |Q error| over the plans (one epigraph variable; the pull on the accelerations averaged
    over the plans, so that a branch equal to the main wind gives :func:`gust_bound`'s
    problem). Every causal law, even one that knows the state and the wind exactly and has
    ideal servos, peaks at least as high as the problem's minimum on one of the winds. IPOPT
    finds a local minimum (its plans are non-anticipative and keep every limit, so the minimum
    is at most that); that it is the global one is not certified.

    ``initial``: a warm start, one plan per scenario (``t``, ``x``, ``accel`` as returned;
    interpolated on these nodes, held past their ends; IPOPT then starts with its barrier
    parameter at 1e-5 and moves the start only 1e-8 off the bounds). ``ipopt``: IPOPT options
    over the defaults (e.g. ``linear_solver``: MUMPS by default; CasADi's build also has
    ``spral``, not the HSL solvers; ``print_level``). ``jit``: the model compiled to C (needs
    a C compiler; a minute to build; IPOPT's iterations 3× faster on the drop than the
    expanded graph's, in a thirtieth of its memory). Returns one row per plan (``scenario``
    0 the main wind; ``shared_until_s``, the last node where its wind is the main one's;
    ``peak_bound_m`` its own peak, ``causal_bound_m`` the largest; the solver's status, CPU
    time (s, IPOPT and the model's evaluations, not the compiler's) and iterations, the same in
    every row) and the plans (as :func:`gust_bound`'s).
    """
    import casadi

    main = GUST_WINDS[wind_name]
    n = round((t_end - main.t_start) / period)
    t = main.t_start + period * np.arange(n + 1)
    winds = [np.array([float(profile(v)) for v in t]) for profile in (main, *branches)]
    build = tempfile.TemporaryDirectory(prefix="kite_jit_") if jit else None
    model = shooting_model(params, n, period, substeps, build.name if build else None)
    opti = casadi.Opti()
    plans = [_add_plan(opti, params, model, w, winch, tension_floor, delta_range, end_at_rest)
             for w in winds]
    peak = opti.variable()
    shared = [n + 1]
    for branch, w in zip(plans[1:], winds[1:], strict=True):
        differs = np.flatnonzero(np.abs(w - winds[0]) > 1e-12)
        shared.append(int(differs[0]) if differs.size else n + 1)
        if shared[-1]:
            k = min(shared[-1], n)
            opti.subject_to(branch.accels[:, :k] == plans[0].accels[:, :k])
    for p in plans:
        opti.subject_to(opti.bounded(-peak, p.error, peak))
    opti.minimize(peak + 1e-6 * sum(p.pull for p in plans) / len(plans))
    guessed = []
    for (nodes, accels, *_), guess in zip(plans, initial or (), strict=False):
        x_guess = np.array([np.interp(t, guess["t"], row) for row in guess["x"]])
        opti.set_initial(nodes, x_guess)
        opti.set_initial(accels, np.array([np.interp(t[:-1], guess["t"][:-1], row)
                                           for row in guess["accel"]]))
        guessed.append(peak_error(x_guess, section6_setpoint(params)))
    opti.set_initial(peak, max(guessed, default=1.0))  # with a warm start, the guesses' peak
    start = {"mu_init": 1e-5, "bound_push": 1e-8, "bound_frac": 1e-8} if initial else {}
    configure(opti, {**start, **(ipopt or {})}, expand=not jit)
    solution, status, cpu, iterations = solve(opti)
    rows, results = [], []
    for i, ((nodes, accels, *_), w, until) in enumerate(zip(plans, winds, shared, strict=True)):
        row, plan = _plan_result(params, model, solution, nodes, accels, t, w)
        rows.append({"wind": wind_name, "scenario": i,
                     "wind_profile": repr(main if i == 0 else branches[i - 1]),
                     "shared_until_s": float(t[until - 1]) if until else math.nan,
                     "solver": status, **row, "cpu_s": cpu, "iterations": iterations})
        results.append(plan)
    bound = max(r["peak_bound_m"] for r in rows)
    for r in rows:
        r["causal_bound_m"] = bound
    if build:
        build.cleanup()
    return rows, results


def _add_plan(opti: Any, params: KiteParams, model: ShootingModel, winds: np.ndarray,
              winch: WinchParams | None, tension_floor: float,
              delta_range: tuple[float, float], end_at_rest: bool) -> PlanVariables:
    """One plan of :func:`gust_bound` in ``opti`` (:func:`~kite_ros.control.shooting.add_plan`).

    ``winds`` (m/s) at the n + 1 nodes; the kite starts at rest at the cruise bridle on the
    start line, and the plan keeps every limit of :func:`gust_bound`.
    """
    setpoint = section6_setpoint(params)
    start = useful_equilibrium(params, CRUISE_DELTA, 7.0)
    x0 = [start.gamma, 0.0, start.state[2], 0.0, CRUISE_DELTA, 0.0, params.r, 0.0,
          setpoint / math.sin(start.gamma), 0.0]
    servos = ((MotorParams(), delta_range), (ReelParams(), R_RANGE),
              None if winch is None else (winch, (winch.l_min, winch.l_max)))
    return add_plan(opti, params, model, x0, winds, setpoint, servos, tension_floor,
                    end_at_rest)


def _plan_result(params: KiteParams, model: ShootingModel, solution: Any, nodes: Any,
                 accels: Any, t: np.ndarray,
                 winds: np.ndarray) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """A solved plan's summary (peak |Q error|, loads and ranges) and its arrays."""
    import casadi

    n = winds.size - 1
    xs, acc = np.asarray(solution.value(nodes)), np.asarray(solution.value(accels))
    t_load, a_load = (np.asarray(v).ravel()
                      for v in model[2].map(n)(xs[:, :n], acc, casadi.DM(winds[:-1]).T))
    plan = {"t": t, "x": xs, "accel": acc.reshape(3, n), "wind": winds, "tension": t_load,
            "alpha": a_load}
    row = {"peak_bound_m": peak_error(xs, section6_setpoint(params)),
           "tension_min_n": float(t_load.min()),
           "alpha_max_deg": math.degrees(float(np.max(np.abs(a_load)))),
           "l_min_m": float(xs[8].min()), "l_max_m": float(xs[8].max()),
           "reel_speed_max_m_s": float(np.max(np.abs(xs[9]))),
           "delta_min_deg": math.degrees(float(xs[4].min())),
           "delta_max_deg": math.degrees(float(xs[4].max())),
           "r_min_m": float(xs[6].min()), "r_max_m": float(xs[6].max())}
    return row, plan


@memoized(maxsize=256)
def _rest_points(params: KiteParams, wind: float, deltas: tuple[float, ...],
                 rs: tuple[float, ...]) -> tuple[np.ndarray, np.ndarray]:
    """(Γ, θ) (rad) of the fixed line's point P of every bridle, δ fastest, r by r.

    :func:`steady_reeling_line_angle`'s start, the same at every reel speed: a table of
    speeds at one wind (:func:`quasi_steady_drop_peak`) asks for it once per speed.
    Read-only arrays (memoized).
    """
    angles = np.array(deltas)
    theta = np.empty(angles.size * len(rs))
    gamma = np.empty_like(theta)
    for j, r_j in enumerate(rs):
        cells = slice(j * angles.size, (j + 1) * angles.size)
        theta[cells], gamma[cells] = useful_equilibria(params, angles, wind, r_j)
    gamma.flags.writeable = theta.flags.writeable = False
    return gamma, theta


def steady_reeling_line_angle(params: KiteParams, wind: float, reel_speed: float,
                              deltas: np.ndarray | None = None, rs: np.ndarray | None = None,
                              steps: int = 10) -> float:
    """The highest line angle Γ (rad) of the kite at rest on a line reeled at a steady speed.

    At rest: Γ̇ = θ̇ = 0 and l̈ = 0, the line reeled out at ``reel_speed`` (m/s; negative: in),
    so the kite moves along the line at that speed (an inertial frame: the equilibrium does not
    depend on l). For each bridle (δ on ``deltas``, default 20–80° every 1°; r on ``rs``,
    default 0.7–1.3 m in 7), the fixed line's point P (``reel_speed`` 0) is continued in the
    speed over ``steps`` steps by Newton's method on (Γ̈, θ̈) = 0 (each step until every
    cell's Newton step is below 1e-13 rad, at most 12 iterations: 5 at 7 m/s). The highest Γ of
    those that
    converge with the line in traction and |α| below the stall; NaN when none does.
    """
    deltas = np.radians(np.arange(20.0, 80.5, 1.0)) if deltas is None else deltas
    rs = np.linspace(*R_RANGE, 7) if rs is None else rs
    delta, r = (a.ravel() for a in np.meshgrid(deltas, rs))
    z = np.stack(_rest_points(params, wind, tuple(deltas.tolist()), tuple(rs.tolist())))

    def residual(zz: np.ndarray, speed: float) -> np.ndarray:
        bridle = Bridle(delta, r, l=params.l, l_rate=speed)
        derivative = state_derivative(params, (zz[0], 0.0, zz[1], 0.0), bridle, wind)
        return np.stack([derivative[1], derivative[3]])

    eps = 1e-7
    for speed in np.linspace(0.0, reel_speed, steps + 1)[1:]:
        for _ in range(12):
            f = residual(z, speed)
            columns = [(residual(z + eps * e[:, None], speed) - f) / eps
                       for e in np.eye(2)]
            # The 2×2 Newton step of every cell at once (Cramer's rule).
            a, b = columns[0]
            c, d = columns[1]
            det = a * d - b * c
            step = np.stack([d * f[0] - c * f[1], a * f[1] - b * f[0]]) / det
            z = z - step
            # Done when every cell still a number has converged (to 1e-13 rad: the next steps
            # only round); a cell gone to NaN or infinity stays there.
            if not np.any(np.abs(step[np.isfinite(step)]) > 1e-13):
                break
    bridle = Bridle(delta, r, l=params.l, l_rate=reel_speed)
    state = (z[0], 0.0, z[1], 0.0)
    alpha = airflow(params, state, bridle, wind)[1]
    ok = (np.all(np.abs(residual(z, reel_speed)) < 1e-9, axis=0) & (z[0] > 0.0)
          & (z[0] < 0.5 * math.pi) & (np.abs(alpha) < params.alpha_stall)
          & (line_tension(params, state, bridle, wind) > 0.0))
    return float(np.max(z[0][ok])) if ok.any() else math.nan


def quasi_steady_drop_peak(params: KiteParams, wind_name: str = "drop_7_to_5.5",
                           winch: WinchParams = HAND_WINCH, t_end: float = 60.0,
                           speeds: int = 11, winds: int = 7) -> dict[str, Any]:
    """The smallest peak |Q error| in a drop of a flight that is always at a steady state.

    A quasi-steady flight: at every instant the kite at rest on the line reeled at its
    current speed l̇ (:func:`steady_reeling_line_angle`), so Q = l·sin Γ with Γ at most
    Γ_max(W, l̇), which falls as the line is paid out. From the start line of
    :func:`gust_flights` at the ramp's start to ``t_end`` (s), the line paid out (0 ≤ l̇ ≤ the
    winch's speed; its acceleration and servo ignored, a relaxation) as fast as Q stays within
    the peak: a longer line only helps later, so that is the best such flight (reeling in is
    left out: it holds Q only while the line shortens, and a flight that ends at rest needs the
    line that holds Q at rest at the new wind). The peak is bisected to 1 mm; Γ_max is
    interpolated on ``winds`` winds over the ramp and ``speeds`` speeds from rest to the
    winch's. Not a bound on every law: a flight may hold Q beyond these steady states by its
    dynamics (the optimal plan of :func:`gust_bound` does). Returns the summary row.
    """
    profile = GUST_WINDS[wind_name]
    if profile.end >= profile.start:
        raise ValueError(f"{wind_name} is not a drop: the line is paid out only in a drop")
    setpoint = section6_setpoint(params)
    start_line = cruise_line(params, setpoint, 7.0)
    wind_grid = np.linspace(profile.end, profile.start, winds)
    speed_grid = np.linspace(0.0, winch.rate_limit, speeds)
    # Γ_max per (wind, speed); where no steady state exists, no Γ is reachable.
    table = np.nan_to_num(np.array([[steady_reeling_line_angle(params, float(w), float(v))
                                     for v in speed_grid] for w in wind_grid]), nan=-math.inf)
    times = np.arange(profile.t_start, t_end, 0.01)
    tops = np.array([[np.interp(float(profile(t)), wind_grid, table[:, k])
                      for k in range(speeds)] for t in times])

    def flight(peak: float) -> tuple[bool, float, float]:
        """(Q held within ``peak`` to t_end, the line at the end, the fastest speed used)."""
        line, fastest = start_line, 0.0
        for top in tops:
            need = math.asin(min((setpoint - peak) / line, 1.0))
            short = np.flatnonzero(top < need)
            if short.size and short[0] == 0:
                return False, line, fastest
            if short.size:  # Γ_max falls with the speed: where it meets the need
                k = short[0]
                speed = float(speed_grid[k - 1] + (speed_grid[k] - speed_grid[k - 1])
                              * (top[k - 1] - need) / (top[k - 1] - top[k]))
            else:
                speed = winch.rate_limit
            fastest = max(fastest, speed)
            line += speed * 0.01
        return True, line, fastest

    lo, hi = 0.0, 20.0
    while hi - lo > 1e-3:
        mid = 0.5 * (lo + hi)
        lo, hi = (lo, mid) if flight(mid)[0] else (mid, hi)
    _, line_end, fastest = flight(hi)
    return {"wind": wind_name, "quasi_steady_peak_m": hi, "l_end_m": line_end,
            "reel_speed_max_m_s": fastest,
            "gamma_max_start_deg": math.degrees(table[-1, 0]),
            "gamma_max_end_deg": math.degrees(table[0, 0]),
            "gamma_max_end_full_speed_deg": math.degrees(table[0, -1])}


@dataclass
class PumpingLaw:
    """An AWE pumping cycle for this kite; a :class:`~kite_ros.control.ControlLaw`.

    Reel-out: the bridle at ``power_delta`` (high tension), the reel speed adjusted every period
    to hold the line tension at ``tension`` (N), estimated from the model at the measured state
    and reel speed (integral action on the speed, gain ``gain`` m/s per N·s), up to the winch's
    speed. At ``l_high`` (m) the bridle goes to ``depower_delta`` and the winch reels in at
    ``reel_in_speed`` (m/s) to ``l_low``, then the next cycle starts. ``setpoint`` is unused
    (the protocol needs one).
    """

    params: KiteParams
    tension: float
    power_delta: float = math.radians(55.0)
    depower_delta: float = math.radians(20.0)
    l_low: float = 90.0
    l_high: float = 110.0
    reel_in_speed: float = 0.3
    gain: float = 0.2
    max_speed: float = 1.0
    period: float = 0.05
    setpoint: float = 50.0

    def __post_init__(self) -> None:
        self._out = True
        self._speed = 0.0
        self._line = self.l_low

    def reset(self, measurement: Measurement) -> None:
        """Start a reel-out from the measured line."""
        self._out, self._speed = True, 0.0
        self._line = self.params.l if measurement.line_length is None \
            else measurement.line_length

    def update(self, measurement: Measurement) -> Command:
        """The bridle of the phase and the next line length."""
        m = measurement
        line = self.params.l if m.line_length is None else m.line_length
        if self._out and line >= self.l_high:
            self._out = False
        elif not self._out and line <= self.l_low:
            self._out, self._speed = True, 0.0
        if self._out:
            bridle = Bridle(m.delta, m.r, m.delta_rate, 0.0, m.r_rate, 0.0, line, m.line_rate)
            tension = float(line_tension(self.params, (m.gamma, m.gamma_rate, m.theta,
                                                       m.theta_rate), bridle, m.wind))
            self._speed = min(max(self._speed + self.gain * (tension - self.tension)
                                  * self.period, 0.0), self.max_speed)
            self._line += self._speed * self.period
            return Command(self.power_delta, m.r, line_length=self._line)
        self._line -= self.reel_in_speed * self.period
        return Command(self.depower_delta, m.r, line_length=self._line)


def pumping_demo(params: KiteParams, wind: float = 7.0, cycles: int = 3,
                 winch: WinchParams = SMALL_GENERATOR) -> tuple[list[dict[str, Any]], Flight]:
    """Pumping cycles between 80 and 120 m of line at ``wind``; the net energy of each.

    The reel-out tension held is 80 % of the powered bridle's static tension at ``wind``.
    A cycle runs from one start of reel-out to the next; the energy is ∫T·l̇ dt of the winch
    power over it (positive: the kite gave more than the winch spent reeling in).
    """
    law = PumpingLaw(params, tension=0.0)
    static = useful_equilibrium(params, law.power_delta, wind)
    law.tension = 0.8 * float(line_tension(params, static.state,
                                           Bridle(law.power_delta, params.r), wind))
    kite = replace(params, l=law.l_low)
    # Long enough for the cycles: about 100 s each at 7 m/s (20 m out, 20 m in at 0.3 m/s).
    flight = fly(kite, law, wind, 110.0 * cycles + 10.0, setpoint=law.setpoint,
                 delta0=law.power_delta, l_range=(winch.l_min, winch.l_max), winch=winch,
                 l=law.l_low)
    # a cycle starts where the law powers the bridle for a reel-out (and at the start)
    powered = flight.delta_command > 0.5 * (law.power_delta + law.depower_delta)
    starts = np.r_[0, np.flatnonzero(powered[1:] & ~powered[:-1]) + 1]
    power = flight.winch_power
    rows = []
    for k in range(len(starts) - 1):
        a, b = starts[k], starts[k + 1]
        seg = slice(a, b + 1)
        t, p = flight.t[seg], power[seg]
        out = powered[a:b]
        dt = np.diff(t)
        pieces = 0.5 * (p[1:] + p[:-1]) * dt
        rows.append({"cycle": k + 1, "start_s": float(t[0]), "duration_s": float(t[-1] - t[0]),
                     "reel_out_energy_j": float(pieces[out].sum()),
                     "reel_in_energy_j": float(pieces[~out].sum()),
                     "net_energy_j": float(pieces.sum()),
                     "mean_power_w": float(pieces.sum() / (t[-1] - t[0])),
                     "tension_target_n": law.tension,
                     "tension_mean_out_n": float(np.mean(flight.tension[seg][1:][out]))
                     if out.any() else math.nan,
                     "tension_mean_in_n": float(np.mean(flight.tension[seg][1:][~out]))
                     if (~out).any() else math.nan,
                     "slack_steps": int(np.count_nonzero(flight.tension[seg] < 0))})
    return rows, flight


class WinchResults(NamedTuple):
    """What :func:`winch_results` wrote (``files``) and the rows of its three results."""

    files: list[Any]
    envelope: list[dict[str, Any]]
    """:func:`flight_envelope`'s rows."""
    gusts: list[dict[str, Any]]
    """The large gusts' rows (``winch_large_gusts.csv``)."""
    pumping: list[dict[str, Any]]
    """The pumping demo's cycles (``winch_pumping.csv``)."""


def run_winch(params: KiteParams, out: Any, progress: Any, quick: bool = False,
              bound: bool = False, causal: bool = False, planner: bool = False) -> list[Any]:
    """``kite-analyze winch``: :func:`winch_results`' files."""
    return winch_results(params, out, progress, quick, bound, causal, planner).files


def winch_results(params: KiteParams, out: Any, progress: Any, quick: bool = False,
                  bound: bool = False, causal: bool = False,
                  planner: bool = False) -> WinchResults:
    """Every study above as CSV and figures in ``out``: the paths and the results' rows.

    ``quick``: fewer line lengths, a coarse envelope, 100 s gusts, one pumping cycle. ``bound``:
    the large gusts' optimal-plan bound too (:func:`gust_bound`, ~40 min of CPU for the two),
    and the drop's quasi-steady peak (:func:`quasi_steady_drop_peak`, ~1 min). ``causal``: the
    drop's bound for causal laws (:func:`causal_gust_bound`, its default branch, compiled),
    ``winch_causal_bound.csv`` (a row per wind) and the plans, ``winch_causal_bound.npz``.
    ``planner``: the large gusts flown by the pumping planner too (:func:`planner_gust_flight`
    with :class:`~kite_ros.control.planner.PumpingPlannerParams` and the small generator, as
    long as pid's flights, side by side: :func:`planner_gust_flights`), rows ``planner`` of
    ``winch_large_gusts.csv`` beside pid's.
    """
    import matplotlib.pyplot as plt

    from kite_ros.analysis.cli import write_csv

    files = []
    lengths = [25.0, 100.0, 400.0] if quick else [25.0, 50.0, 100.0, 200.0, 300.0, 400.0]
    mode_rows = modes_against_line(params, lengths)
    files.append(write_csv(out / "winch_modes_vs_l.csv", mode_rows))
    winds = [6.5, 7.5, 10.0]
    grid = np.radians(np.linspace(10.0, 88.0, 80 if quick else 400))
    band_rows = hopf_band_against_line(params, lengths, winds, grid)
    files.append(write_csv(out / "winch_hopf_band_vs_l.csv", band_rows))
    progress.say("modes and Hopf band against l")
    fig, (ax_m, ax_h) = plt.subplots(1, 2, figsize=(11, 4.2))
    pend = [r for r in mode_rows if r["mode"] == "pendulum"]
    ax_m.plot([r["l_m"] for r in pend], [r["period_s"] for r in pend], "o-", label="period (s)")
    ax_m.plot([r["l_m"] for r in pend], [-1.0 / r["eta_per_s"] for r in pend], "s--",
              label="decay time −1/η (s)")
    ax_m.set(xlabel="line length l (m)", ylabel="s", xscale="log", yscale="log",
             title="Pendulum mode at δ = 45°, W0 = 6 m/s")
    ax_m.legend()
    for wind in winds:
        rows = [r for r in band_rows if r["wind_m_s"] == wind]
        ls = [r["l_m"] for r in rows]
        ax_h.fill_between(ls, [r["unstable_delta_min_deg"] for r in rows],
                          [r["unstable_delta_max_deg"] for r in rows], alpha=0.3,
                          label=f"P unstable, W0 = {wind:g} m/s")
    ax_h.set(xlabel="line length l (m)", ylabel="δ (deg)", xscale="log",
             title="Hopf band (δ where P is unstable) against l")
    ax_h.legend(fontsize=8)
    fig.tight_layout()
    files.append(out / "winch_modes_hopf_vs_l.png")
    fig.savefig(files[-1], dpi=120)
    plt.close(fig)

    env_winds = np.linspace(3.0, 15.0, 13 if quick else 49)
    altitudes = np.linspace(5.0, 195.0, 20 if quick else 96)
    l_range = (HAND_WINCH.l_min, HAND_WINCH.l_max)
    env = flight_envelope(params, env_winds, altitudes, l_range,
                          np.radians(np.linspace(20.0, 80.0, 25 if quick else 61)),
                          np.linspace(*R_RANGE, 3 if quick else 7))
    files.append(write_csv(out / "winch_flight_envelope.csv", env))
    progress.say("flight envelope")
    fig, ax = plt.subplots(figsize=(7, 5))
    for key, marker, size, label in (
            ("delta_r_winch", "s", 30, f"δ + r + winch (l {l_range[0]:g}–{l_range[1]:g} m)"),
            ("delta_r", "o", 14, "δ + r (r 0.7–1.3 m), l = 100 m"),
            ("delta", ".", 8, "δ only (20–80°), l = 100 m")):
        held = [r for r in env if r[key]]
        if held:
            ax.scatter([r["wind_m_s"] for r in held], [r["altitude_m"] for r in held],
                       marker=marker, s=size, label=label)
    ax.set(xlabel="W0 (m/s)", ylabel="altitude of Q held (m)",
           title="Steady flight envelope (stable, unstalled P)")
    ax.legend(fontsize=8, loc="lower right")
    fig.tight_layout()
    files.append(out / "winch_flight_envelope.png")
    fig.savefig(files[-1], dpi=120)
    plt.close(fig)

    gust_t_final = 100.0 if quick else 200.0
    gust_rows, flights = gust_flights(params, gust_t_final)
    laws = ["delta", "delta_r", "delta_r_winch"]
    if planner:
        laws.append("planner")
        for wind_name, (row, flight) in zip(GUST_WINDS, planner_gust_flights(
                params, gust_t_final), strict=True):
            flights[f"{wind_name}/planner"] = flight
            gust_rows.append(row)
    files.append(write_csv(out / "winch_large_gusts.csv", gust_rows))
    progress.say("large gusts: " + "; ".join(
        f"{r['wind']}/{r['actuators']} peak {r['peak_error_m']:.2f} m {r['ended_by']}"
        for r in gust_rows))
    if bound:  # the optimal plans: 6 and 36 min of CPU
        bound_rows = [gust_bound(params, name)[0] for name in GUST_WINDS]
        files.append(write_csv(out / "winch_gust_bound.csv", bound_rows))
        progress.say("large gusts, best plan with the wind known: " + "; ".join(
            f"{r['wind']} peak {r['peak_bound_m']:.3f} m" for r in bound_rows))
        steady_row = quasi_steady_drop_peak(params)
        files.append(write_csv(out / "winch_quasi_steady.csv", [steady_row]))
        progress.say(f"the drop through steady states only: peak "
                     f"{steady_row['quasi_steady_peak_m']:.2f} m")
    if causal:
        causal_rows, plans = causal_gust_bound(params, "drop_7_to_5.5", jit=True)
        files.append(write_csv(out / "winch_causal_bound.csv", causal_rows))
        arrays: dict[str, Any] = {f"{key}_{i}": plan[key] for i, plan in enumerate(plans)
                                  for key in ("x", "accel", "wind")}
        files.append(out / "winch_causal_bound.npz")
        np.savez(files[-1], t=plans[0]["t"], **arrays)
        # A local minimum of a non-convex problem: no law does better on these winds only if
        # IPOPT found the global one, so the line says what was found, not a certified bound.
        progress.say(f"the drop, causal laws: the best non-anticipative plans found peak at "
                     f"{causal_rows[0]['causal_bound_m']:.3f} m on the worse of "
                     f"{len(causal_rows)} winds ({causal_rows[0]['solver']}; a local minimum)")
    fig, axes = plt.subplots(2, 2, figsize=(11, 7), sharex=True)
    for col, wind_name in enumerate(GUST_WINDS):
        for name in laws:
            f = flights[f"{wind_name}/{name}"]
            axes[0, col].plot(f.t, f.error, label=name)
            axes[1, col].plot(f.t, f.l, label=name)
        axes[0, col].axhspan(-GUST_TOLERANCE, GUST_TOLERANCE, color="0.85")
        axes[0, col].set(ylabel="Q − setpoint (m)", title=wind_name, ylim=(-15, 15))
        axes[1, col].set(xlabel="t (s)", ylabel="line length l (m)")
        axes[0, col].legend(fontsize=8)
    fig.tight_layout()
    files.append(out / "winch_large_gusts.png")
    fig.savefig(files[-1], dpi=120)
    plt.close(fig)

    pump_rows, pump = pumping_demo(params, cycles=1 if quick else 3)
    files.append(write_csv(out / "winch_pumping.csv", pump_rows))
    progress.say("pumping: " + "; ".join(f"cycle {r['cycle']} {r['net_energy_j']:.1f} J"
                                         for r in pump_rows))
    fig, axes = plt.subplots(3, 1, figsize=(8, 7), sharex=True)
    axes[0].plot(pump.t, pump.l)
    axes[0].set(ylabel="l (m)", title="Pumping demo at 7 m/s (small generator)")
    axes[1].plot(pump.t, pump.tension)
    axes[1].set(ylabel="tension (N)")
    axes[2].plot(pump.t, pump.winch_power)
    axes[2].set(xlabel="t (s)", ylabel="winch power T·l̇ (W)")
    fig.tight_layout()
    files.append(out / "winch_pumping.png")
    fig.savefig(files[-1], dpi=120)
    plt.close(fig)
    return WinchResults(files, env, gust_rows, pump_rows)


#: What each actuator set of the envelope is called in a table.
ENVELOPE_NAMES = {"delta": "δ only", "delta_r": "δ + r", "delta_r_winch": "δ + r + winch"}
#: What each actuator set of the large gusts (each a law) is called in a table.
ACTUATOR_NAMES = {**ENVELOPE_NAMES, "delta_r_winch": "δ + r + winch (pid)",
                  "planner": "δ + r + winch (PumpingPlanner, small generator)"}


def winch_table_rows(result: WinchResults, planner_flown: bool) -> list[dict[str, Any]]:
    """The three results of issue 9 as rows of ``kite-analyze control``'s table.

    Columns: scenario, case, law, metric, value, target, verdict. The envelope's target is
    the issue's (with the winch every wind above the smallest it holds); a large gust is held
    within :data:`GUST_TOLERANCE` without stall (α with the servos' and the winch's rates) or
    slack line; the pumping cycles are reported, whatever their sign.
    """
    rows: list[dict[str, Any]] = []
    winds = sorted({r["wind_m_s"] for r in result.envelope})
    for key, name in ENVELOPE_NAMES.items():
        held = sorted({r["wind_m_s"] for r in result.envelope if r[key]})
        value = (f"{len(held)} of {len(winds)} winds, {held[0]:g}–{held[-1]:g} m/s" if held
                 else f"none of {len(winds)} winds")
        if key == "delta_r_winch":
            above = [w for w in winds if held and w >= held[0]]
            target = "every wind above the smallest held"
            verdict = "met" if held and held == above else "not met"
        else:
            target, verdict = "", "shown beside"
        rows.append({"scenario": "7 winch: envelope", "case": "", "law": name,
                     "metric": "winds with an altitude held in steady flight", "value": value,
                     "target": target, "verdict": verdict})
    for row in result.gusts:
        faults = [f"{what} at {row[key]:.1f} s" for key, what in (
            ("first_stall_moving_s", "stall"), ("first_slack_s", "slack"))
            if not math.isnan(row[key])]
        faults += [row["ended_by"]] if row["ended_by"] else []
        winch_law = row["actuators"] in ("delta_r_winch", "planner")
        gust_held = bool(row["held_within_0.5m_moving"])
        rows.append({"scenario": "7 winch: large gusts", "case": row["wind"],
                     "law": ACTUATOR_NAMES[row["actuators"]],
                     "metric": "peak |Q - setpoint| (m)",
                     "value": f"{row['peak_error_m']:.3f}" + "".join(f"; {f}" for f in faults),
                     "target": f"<= {GUST_TOLERANCE:g} m, no stall, no slack",
                     "verdict": ("met" if gust_held else "not met") if winch_law
                     else "shown beside: " + ("held" if gust_held else "fails")})
    if not planner_flown:
        rows += [{"scenario": "7 winch: large gusts", "case": name,
                  "law": ACTUATOR_NAMES["planner"], "metric": "peak |Q - setpoint| (m)",
                  "value": "", "target": f"<= {GUST_TOLERANCE:g} m, no stall, no slack",
                  "verdict": "not flown with --quick (about 47 min of CPU)"}
                 for name in GUST_WINDS]
    for row in result.pumping:
        rows.append({"scenario": "7 winch: pumping", "case": f"cycle {row['cycle']}",
                     "law": "reel out at constant tension, in at low tension",
                     "metric": "net energy from the winch (J)",
                     "value": f"{row['net_energy_j']:.1f}", "target": "reported",
                     "verdict": "shown"})
    return rows
