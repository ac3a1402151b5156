"""Solve time of the NMPC law: its ``update`` over a gust flight, against one control period.

    .venv/bin/python bench/bench_control.py [--flight S]

The section-6 gust (7 → 7.5 m/s from t = 30 s, δ in 38.5–55°, r free in 0.7–1.3 m) is flown with
``kite_ros.control.fly`` at 20 Hz; every ``update`` of the law is timed. Reported against
baselines measured in the same run, so a loaded machine moves both sides alike:

1. the ``nmpc`` update: median, p99 and max (ms), and p99 over one control period (50 ms).
   Target: p99 < 1 (one period). Its CPU time too, with the load average: on a shared
   machine the wall time also counts the waits for a core;
2. the ``lqr`` update over the same flight, and one model evaluation
   (``state_derivative``, scalar path), as the ratio nmpc median / baseline.
"""

from __future__ import annotations

import argparse
import math
import os
import time

import numpy as np

from kite_ros.control import LAWS, ActuatorLimits, TimedLaw, fly
from kite_ros.control.nmpc import Nmpc
from kite_ros.model import Bridle, KiteParams, state_derivative, useful_equilibrium
from kite_ros.model.scalar_math import SCALAR
from kite_ros.wind import section6_gust

RATE_HZ = 20.0
DELTA_RANGE = (math.radians(38.5), math.radians(55.0))
R_RANGE = (0.7, 1.3)


def timed_flight(params: KiteParams, name: str, flight: float):
    eq = useful_equilibrium(params, DELTA_RANGE[1], 7.0)
    setpoint = params.l * math.sin(eq.gamma)
    limits = ActuatorLimits(DELTA_RANGE, R_RANGE)
    law = TimedLaw(LAWS[name](params, limits, setpoint, 1.0 / RATE_HZ))
    result = fly(params, law, section6_gust(), flight, setpoint=setpoint,
                 delta_range=DELTA_RANGE, r_range=R_RANGE, rate_hz=RATE_HZ)
    return np.array(law.times), np.array(law.cpu), result


def model_evaluation(params: KiteParams) -> float:
    eq = useful_equilibrium(params, DELTA_RANGE[1], 7.0)
    x, bridle, n = tuple(eq.state.tolist()), Bridle(DELTA_RANGE[1], params.r), 20000
    start = time.perf_counter()
    for _ in range(n):
        state_derivative(params, x, bridle, 7.0, SCALAR)
    return (time.perf_counter() - start) / n


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--flight", type=float, default=60.0, help="flight length (s)")
    args = parser.parse_args()
    params = KiteParams()
    period = 1.0 / RATE_HZ
    settings = Nmpc(params, ActuatorLimits(DELTA_RANGE, R_RANGE), 95.0, period).settings
    nmpc_times, nmpc_cpu, result = timed_flight(params, "nmpc", args.flight)
    lqr_times, _, _ = timed_flight(params, "lqr", args.flight)
    rhs = model_evaluation(params)
    ms = 1e3
    median, p99, worst = (float(np.percentile(nmpc_times, q)) for q in (50, 99, 100))
    error = np.abs(result.altitude_q - result.setpoint)
    print(f"nmpc update over a {args.flight:.0f} s gust flight ({nmpc_times.size} solves; "
          f"horizon {settings.horizon:g} s, {round(settings.horizon / period)} intervals of "
          f"{period * ms:.0f} ms, RK4 x{settings.substeps}): median {median * ms:.1f} ms, "
          f"p99 {p99 * ms:.1f} ms, max {worst * ms:.1f} ms; p99 / period {p99 / period:.2f}  "
          f"(target < 1)")
    cpu_median, cpu_p99 = (float(np.percentile(nmpc_cpu, q)) for q in (50, 99))
    print(f"  its CPU time (what it costs given a core; wall time includes waiting for one on a "
          f"loaded machine): median {cpu_median * ms:.1f} ms, p99 {cpu_p99 * ms:.1f} ms; "
          f"p99 / period {cpu_p99 / period:.2f}; load average {os.getloadavg()[0]:.1f} on "
          f"{os.cpu_count()} CPUs")
    print(f"baselines: lqr update median {np.median(lqr_times) * ms:.3f} ms "
          f"(nmpc/lqr {median / np.median(lqr_times):,.0f}x); one model evaluation "
          f"{rhs * 1e6:.1f} us (nmpc median = {median / rhs:,.0f} evaluations)")
    print(f"gust with nmpc: peak |Q - setpoint| {error.max() * 100:.2f} cm, final "
          f"{error[-1] * 100:.2f} cm  (targets 5 cm, 1 cm)")


if __name__ == "__main__":
    main()
