"""The control laws measured in closed loop with :func:`kite_ros.control.fly` (no ROS).

- :func:`gust_study` — scenario 1: the section-6 gust (7 → 7.5 m/s), δ within the paper's
  38.5–55°, r free in 0.7–1.3 m; peak, final and RMS altitude error of Q, time at a limit.
- :func:`hopf_study` — scenario 3: W0 = 6.5 m/s, δ = 67° (inside the Hopf band), started 1° off
  in Γ; RMS of Γ about the equilibrium, and the kite with δ held (its limit cycle) beside.
- Plain functions returning rows (dicts, SI units, angles in degrees where the key says so) and
  the flights, for ``kite-analyze control`` to write as CSV and figures.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from kite_ros.analysis.gust import PAPER_DELTA_RANGE
from kite_ros.control import Flight, fly
from kite_ros.model import KiteParams, simulate, useful_equilibrium
from kite_ros.wind import section6_gust

__all__ = ["GUST_R_RANGE", "HOPF", "gust_study", "hopf_study"]

#: The reel's range in scenario 1 (m).
GUST_R_RANGE = (0.7, 1.3)
#: Scenario 3: wind (m/s), bridle angle (rad), offset of Γ at the start (rad), duration (s).
HOPF = {"wind": 6.5, "delta": math.radians(67.0), "offset": math.radians(1.0), "t_final": 300.0}


def _error_row(law: str, flight: Flight) -> dict[str, float | str]:
    error = flight.error
    dt = float(flight.t[1] - flight.t[0])
    lo, hi = (math.degrees(v) for v in PAPER_DELTA_RANGE)
    delta_end, r_end = math.degrees(flight.delta[-1]), float(flight.r[-1])
    tol = 1e-6
    return {
        "law": law,
        "peak_error_m": float(np.max(np.abs(error))),
        "final_error_m": float(error[-1]),
        "rms_error_m": float(np.sqrt(np.mean(error**2))),
        "time_at_limit_s": float(np.count_nonzero(flight.saturated) * dt),
        "delta_end_deg": delta_end,
        "r_end_m": r_end,
        "at_limit_end": int(min(delta_end - lo, hi - delta_end) < tol
                            or min(r_end - GUST_R_RANGE[0], GUST_R_RANGE[1] - r_end) < tol),
    }


def gust_study(params: KiteParams, laws: Sequence[str] = ("open_loop", "pid", "lqr"),
               t_final: float = 120.0, r_range: tuple[float, float] | None = GUST_R_RANGE,
               ) -> tuple[list[dict[str, float | str]], dict[str, Flight]]:
    """Scenario 1 for each law: one row each, and the flights by law name.

    ``r_range`` is the reel's (m), ``None`` for δ alone. The open loop never moves r (it is
    the paper's law); the others may.
    """
    rows, flights = [], {}
    for law in laws:
        flight = fly(params, law, section6_gust(), t_final, delta_range=PAPER_DELTA_RANGE,
                     r_range=r_range)
        rows.append(_error_row(law, flight))
        flights[law] = flight
    return rows, flights


def hopf_study(params: KiteParams, laws: Sequence[str] = ("open_loop", "lqr"),
               ) -> tuple[list[dict[str, float | str]], dict[str, Flight]]:
    """Scenario 3 for each law, plus a ``held`` row: δ held at 67° (the uncontrolled kite).

    r stays at ``params.r``; δ's range is the simulator's default, 20–80°. Rows give the RMS
    and largest |Γ − Γ_eq| (deg) over the whole run and over its last 100 s, and the δ range.
    """
    wind, delta, t_final = HOPF["wind"], HOPF["delta"], HOPF["t_final"]
    eq = useful_equilibrium(params, delta, wind)
    x0 = eq.state + np.array([HOPF["offset"], 0.0, 0.0, 0.0])

    def row(name: str, t: np.ndarray, gamma: np.ndarray, deltas: np.ndarray) -> dict:
        deviation = np.degrees(gamma - eq.gamma)
        late = t >= t[-1] - 100.0
        return {"law": name,
                "rms_gamma_deg": float(np.sqrt(np.mean(deviation**2))),
                "max_gamma_deg": float(np.max(np.abs(deviation))),
                "rms_gamma_last100_deg": float(np.sqrt(np.mean(deviation[late] ** 2))),
                "delta_min_deg": float(np.degrees(np.min(deltas))),
                "delta_max_deg": float(np.degrees(np.max(deltas)))}

    rows, flights = [], {}
    for law in laws:
        flight = fly(params, law, wind, t_final, delta0=delta, x0=x0)
        rows.append(row(law, flight.t, flight.x[:, 0], flight.delta))
        flights[law] = flight
    held = simulate(params, t_final, delta, wind, x0, dt=0.01)
    rows.append(row("held", held.t, held.x[:, 0], np.full(held.t.size, delta)))
    return rows, flights
