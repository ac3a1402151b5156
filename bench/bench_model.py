"""Speed of the model: right-hand side, the simulator's fixed-step path, and batch integration.

    .venv/bin/python bench/bench_model.py [--repeat R] [--flight S]

Everything is reported against a baseline measured in the same run, so a noisy machine moves
both sides alike:

1. right-hand-side evaluations per second: the scalar path the simulator uses
   (``xp=SCALAR``) against the same function on numpy 1-element arrays;
2. a 600 s flight (the section-6 gust, δ = 55°) with the fixed-step RK4 at the simulator's
   default step (10 ms), against a plain ``scipy.integrate.solve_ivp`` (RK45, default
   tolerances) of the same model and inputs; reported as simulated seconds per wall second.
   Target: the fixed-step path ≥ 200× real time on one core;
3. batch: N kites at once with ``rk4_batch`` (vectorised across kites), against a Python loop
   over single kites with the scalar RK4, as kite-steps per second. Target ≥ 1e6 kite-steps/s.

Each figure is the best of R runs (the least disturbed by other load).
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np
from scipy.integrate import solve_ivp

from kite_ros.model import (
    Bridle,
    KiteParams,
    rk4_batch,
    simulate,
    state_derivative,
    useful_equilibrium,
)
from kite_ros.model.scalar_math import SCALAR
from kite_ros.wind import section6_gust

SIMULATOR_DT = 0.01  # s, the simulator node's default physics step
DELTA = math.radians(55.0)


def best_of(repeat: int, fn) -> float:
    times = []
    for _ in range(repeat):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return min(times)


def bench_rhs(params: KiteParams, repeat: int) -> None:
    eq = useful_equilibrium(params, DELTA, 7.0)
    bridle = Bridle(DELTA, params.r)
    scalar_x = tuple(eq.state.tolist())
    array_x = tuple(np.array([v]) for v in eq.state)
    n = 20000

    def scalar() -> None:
        for _ in range(n):
            state_derivative(params, scalar_x, bridle, 7.0, SCALAR)

    def array() -> None:
        for _ in range(n):
            state_derivative(params, array_x, bridle, 7.0, np)

    t_scalar, t_array = best_of(repeat, scalar), best_of(repeat, array)
    print(
        f"rhs evaluations/s: scalar {n / t_scalar:,.0f}, numpy 1-element {n / t_array:,.0f}"
        f"  (ratio {t_array / t_scalar:.1f}x)"
    )


def bench_flight(params: KiteParams, repeat: int, flight: float) -> None:
    wind = section6_gust()
    eq = useful_equilibrium(params, DELTA, wind(0.0))
    bridle = Bridle(DELTA, params.r)

    def fixed() -> None:
        simulate(params, flight, DELTA, wind, dt=SIMULATOR_DT)

    def plain_solve_ivp() -> None:
        solve_ivp(
            lambda t, x: state_derivative(params, x, bridle, wind(t)),
            (0.0, flight),
            eq.state,
        )

    t_fixed, t_ivp = best_of(repeat, fixed), best_of(repeat, plain_solve_ivp)
    print(
        f"{flight:.0f} s flight: fixed-step RK4 (dt = {SIMULATOR_DT * 1e3:.0f} ms) "
        f"{flight / t_fixed:,.0f}x real time; plain solve_ivp {flight / t_ivp:,.0f}x; "
        f"ratio {t_ivp / t_fixed:.2f}  (target fixed-step >= 200x)"
    )


def bench_batch(params: KiteParams, repeat: int) -> None:
    n_kites, t_final = 10_000, 1.0
    deltas = np.radians(np.linspace(35.0, 60.0, n_kites))
    winds = np.linspace(6.0, 9.0, n_kites)
    x0 = np.stack([useful_equilibrium(params, d, w).state for d, w in zip(deltas[:1], winds[:1])])
    x0 = np.repeat(x0.T, n_kites, axis=1)
    steps = round(t_final / SIMULATOR_DT)

    def batch() -> None:
        rk4_batch(params, x0, t_final, SIMULATOR_DT, deltas, winds)

    n_loop = 50

    def loop() -> None:
        for k in range(n_loop):
            simulate(params, t_final, deltas[k], winds[k], x0=x0[:, k], dt=SIMULATOR_DT)

    t_batch, t_loop = best_of(repeat, batch), best_of(repeat, loop)
    rate_batch = n_kites * steps / t_batch
    rate_loop = n_loop * steps / t_loop
    print(
        f"batch of {n_kites:,} kites: {rate_batch:,.0f} kite-steps/s; Python loop over kites "
        f"{rate_loop:,.0f} kite-steps/s; ratio {rate_batch / rate_loop:.0f}x  (target >= 1e6)"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--flight", type=float, default=600.0, help="flight length (s)")
    args = parser.parse_args()
    params = KiteParams()
    bench_rhs(params, args.repeat)
    bench_flight(params, args.repeat, args.flight)
    bench_batch(params, args.repeat)


if __name__ == "__main__":
    main()
