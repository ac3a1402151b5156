"""The control laws measured in closed loop with :func:`kite_ros.control.fly` (no ROS).

- :func:`gust_study` — scenario 1: the section-6 gust (7 → 7.5 m/s), δ within the paper's
  38.5–55°, r free in 0.7–1.3 m; peak, final and RMS altitude error of Q, time at a limit.
- :func:`hopf_study` — scenario 3: W0 = 6.5 m/s, δ = 67° (inside the Hopf band), started 1° off
  in Γ; RMS of Γ about the equilibrium, and the kite with δ held (its limit cycle) beside.
- :func:`larger_gust_study` — scenario 2: ±1 m/s ramps and 1-cosine gusts, the IEC EOG;
  :func:`turbulence_study` — scenario 4; :func:`robustness_study` — scenario 5 (perturbed
  kites, lagged and noisy sensors); margins (scenario 6) are :mod:`kite_ros.analysis.margins`.
- Plain functions returning rows (dicts, SI units, angles in degrees where the key says so) and
  the flights, for ``kite-analyze control`` to write as CSV and figures.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from kite_ros.aero import FlatPlateAero, LinearAero
from kite_ros.analysis.gust import PAPER_DELTA_RANGE
from kite_ros.control import Command, Flight, Measurement, fly
from kite_ros.control.fly import DelayedSensors, fly_on
from kite_ros.control.law import ActuatorLimits
from kite_ros.control.schedule import OperatingPoint, trim
from kite_ros.model import Bridle, KiteParams, airflow, simulate, useful_equilibrium
from kite_ros.winch import HAND_WINCH
from kite_ros.wind import (
    Anemometer,
    ExtremeOperatingGust,
    OneMinusCosineGust,
    Ramp,
    Turbulence,
    WindProfile,
    section6_gust,
)

__all__ = ["CORNERS", "GUST_R_RANGE", "HOPF", "WINCH_L_RANGE", "Held", "envelope_bound",
           "gust_set", "gust_study", "hopf_study", "larger_gust_study", "perturbed",
           "robustness_study", "setpoint_band", "turbulence", "turbulence_setpoint",
           "turbulence_start", "turbulence_study", "unheld_wind"]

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
               ) -> tuple[list[dict[str, Any]], dict[str, Flight]]:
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
               t_final: float | None = None,
               ) -> tuple[list[dict[str, Any]], dict[str, Flight]]:
    """Scenario 3 for each law, plus a ``held`` row: δ held at 67° (the uncontrolled kite).

    ``t_final`` (s) defaults to ``HOPF``'s 300 s. r stays at ``params.r``; δ's range is the
    simulator's default, 20–80°. Rows give the RMS
    and largest |Γ − Γ_eq| (deg) over the whole run and over its last 100 s, and the δ range.
    """
    wind, delta = HOPF["wind"], HOPF["delta"]
    t_final = HOPF["t_final"] if t_final is None else t_final
    eq = useful_equilibrium(params, delta, wind)
    x0 = eq.state + np.array([HOPF["offset"], 0.0, 0.0, 0.0])

    def row(name: str, t: np.ndarray, gamma: np.ndarray, deltas: np.ndarray) -> dict:
        deviation = np.degrees(gamma - eq.gamma)
        late = t >= t[-1] - min(100.0, t[-1] / 3.0)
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


#: Scenario 4's winch range (m): the hand winch's (:data:`kite_ros.winch.HAND_WINCH`).
WINCH_L_RANGE = HAND_WINCH.range
#: Scenario 4's mean wind (m/s) and its setpoint's line angle (rad), see
#: :func:`turbulence_setpoint`.
TURBULENCE_MEAN = 10.0
TURBULENCE_LINE_ANGLE = math.radians(70.0)
#: The simulator's δ range (rad), used by scenarios 2, 4 and 5 (the paper's is scenario 1's).
FULL_DELTA_RANGE = (math.radians(20.0), math.radians(80.0))


class Held:
    """The uncontrolled kite as a law: δ and r held where they were at the reset."""

    def __init__(self, setpoint: float) -> None:
        self.setpoint = setpoint
        self._command = Command(math.nan, math.nan)

    def reset(self, measurement: Measurement) -> None:
        """Hold the applied δ and r."""
        self._command = Command(measurement.delta, measurement.r)

    def update(self, measurement: Measurement) -> Command:
        """The held bridle."""
        return self._command


def _flight_row(params: KiteParams, flight: Flight) -> dict[str, float | int]:
    """Errors of Q, time at a limit, stall and ground contact of a flight."""
    error = flight.error
    dt = float(flight.t[1] - flight.t[0])
    delta_rate = np.gradient(flight.delta, dt)
    r_rate = np.gradient(flight.r, dt)
    _, alpha = airflow(params, flight.x.T, Bridle(flight.delta, flight.r, delta_rate, 0.0,
                                                  r_rate, 0.0), flight.wind)
    return {"peak_error_m": float(np.max(np.abs(error))),
            "final_error_m": float(error[-1]),
            "rms_error_m": float(np.sqrt(np.mean(error**2))),
            "time_at_limit_s": float(np.count_nonzero(flight.saturated) * dt),
            "stalled": int(np.any(np.abs(alpha) > params.alpha_stall)),
            "ground": int(any(e.kind == "frozen" for e in flight.events)),
            "law_errors": sum(e.kind == "law_error" for e in flight.events)}


def unheld_wind(params: KiteParams, setpoint: float, winds: np.ndarray,
                limits: ActuatorLimits) -> float | None:
    """The first wind of ``winds`` (m/s) at which no bridle within the ranges holds ``setpoint``.

    ``None`` when every one has an equilibrium at the setpoint (model inversion, :func:`trim`).
    """
    for wind in winds:
        try:
            point = trim(params, setpoint, float(wind), limits)
        except ValueError:
            return float(wind)
        if point.delta_saturated or point.r_saturated:
            return float(wind)
    return None


def gust_set(t_final: float) -> dict[str, WindProfile]:
    """Scenario 2's winds about 7 m/s: ±1 m/s ramps (5 s) and 1-cosine gusts (10 s), the EOG.

    The EOG keeps the standard's T = 10.5 s and is scaled so that it rises 1 m/s (V_gust =
    1/0.74 m/s), about what the kite can take at the section-6 setpoint.
    """
    onset = min(30.0, t_final / 4.0)
    return {"ramp_up": Ramp(7.0, 8.0, onset, 5.0), "ramp_down": Ramp(7.0, 6.0, onset, 5.0),
            "cosine_up": OneMinusCosineGust(7.0, 1.0, onset, 10.0),
            "cosine_down": OneMinusCosineGust(7.0, -1.0, onset, 10.0),
            "eog": ExtremeOperatingGust(7.0, 1.0 / ExtremeOperatingGust.PEAK, onset)}


def larger_gust_study(params: KiteParams, laws: Sequence[str], t_final: float = 90.0,
                      ) -> tuple[list[dict[str, Any]], dict[str, Flight]]:
    """Scenario 2: each wind of :func:`gust_set` with each law, at the section-6 setpoint.

    δ in 20–80°, r in 0.7–1.3 m. Where some wind of the profile has no equilibrium at the
    setpoint within those ranges, the row says so in ``verdict`` and its errors are left out;
    elsewhere the law holds Q if it ends within 1 cm of the setpoint.
    """
    setpoint = params.l * math.sin(useful_equilibrium(params, math.radians(55.0), 7.0).gamma)
    limits = ActuatorLimits(FULL_DELTA_RANGE, GUST_R_RANGE)
    rows, flights = [], {}
    for name, profile in gust_set(t_final).items():
        winds = np.asarray(profile(np.arange(0.0, t_final, 0.05)))
        grid = np.unique(np.round(winds, 2))
        ordered = grid[np.argsort(np.abs(grid - 7.0))]
        missing = unheld_wind(params, setpoint, ordered, limits)
        for law in laws:
            flight = fly(params, law, profile, t_final, setpoint=setpoint,
                         delta_range=FULL_DELTA_RANGE, r_range=GUST_R_RANGE)
            flights[f"{name}/{law}"] = flight
            row: dict[str, Any] = {"wind": name, "law": law}
            if missing is None:
                row.update(_flight_row(params, flight))
                settled = abs(row["final_error_m"]) <= 0.01 and not row["law_errors"]
                row["verdict"] = "held (ends within 1 cm)" if settled else "not held"
            else:
                row["verdict"] = (f"no equilibrium holds the setpoint at W0 = {missing:.2f} m/s "
                                  f"within δ 20–80°, r 0.7–1.3 m")
            rows.append(row)
    return rows, flights


def turbulence_setpoint(params: KiteParams) -> tuple[float, float]:
    """Scenario 4's (mean wind m/s, setpoint m): 10 m/s and Q at a line angle of 70°.

    The setpoint (93.97 m for Table 1's l) is held by a stable P with δ in 20–80° and r in
    0.7–1.3 m from 6.65 m/s to at least 14 m/s, from 7 m/s up on the pitched-up branch
    (:func:`turbulence_start`): δ 71–80°, θ 13–19°, r from 1 m down to 0.74 m as the wind
    rises. So the 10 % turbulence about 10 m/s stays within what δ and r can hold, and the
    15 % all but 0.2–0.4 % of the time (:func:`envelope_bound`, seeds 1 and 2). On the paper's
    low-pitch branch no setpoint is held over winds that wide (its Q range at a wind is 10 m
    wide at 6 m/s, 1.5 m at 10 m/s, and its lowest Q climbs 8 m from 7 to 10 m/s), and the
    earlier setting, Q of the δ = 35°, r = 1 m equilibrium at 7.5 m/s (94.80 m), lost its band
    in every lull below 6.9 m/s: 19 % of the time at 10 %, 30 % at 15 %.
    """
    return TURBULENCE_MEAN, params.l * math.sin(TURBULENCE_LINE_ANGLE)


def turbulence_start(params: KiteParams, wind: float, limits: ActuatorLimits) -> OperatingPoint:
    """Scenario 4's start: trimmed at its setpoint in ``wind`` (m/s), on the pitched-up branch.

    Where eqs. 23–24 hold the setpoint twice, the equilibrium nearest the δ = 80° one at the
    mean wind (θ about 18°): the branch past the top of the envelope, where the normal force
    leans downwind; ``ValueError`` where there is none.
    """
    _, setpoint = turbulence_setpoint(params)
    top = FULL_DELTA_RANGE[1]
    branch = useful_equilibrium(params, top, TURBULENCE_MEAN)
    return trim(params, setpoint, wind, limits, near=(float(branch.state[2]), top))


def turbulence(mean: float, intensity: float, t_final: float, seed: int = 1) -> Turbulence:
    """Von Kármán turbulence, σ = intensity·mean, L_u = 150 m, one period = ``t_final``."""
    return Turbulence(mean, intensity * mean, 150.0, "von_karman", seed, t_final, 2.0)


def _fly_held(plant: KiteParams, wind: Any, t_final: float, delta0: float,
              x0: np.ndarray | None, setpoint: float) -> Flight:
    return fly_on(plant, plant, Held(setpoint), wind, t_final, setpoint=setpoint,
                  delta0=delta0, delta_range=FULL_DELTA_RANGE, x0=x0)


def turbulence_study(params: KiteParams, laws: Sequence[str],
                     intensities: Sequence[float] = (0.05, 0.10, 0.15), t_final: float = 600.0,
                     winch_laws: Sequence[str] = (), seed: int = 1,
                     l_range: tuple[float, float] = WINCH_L_RANGE,
                     ) -> tuple[list[dict[str, Any]], dict[str, Flight]]:
    """Scenario 4: RMS error of Q in seeded turbulence, each law and the kite with δ held.

    ``winch_laws`` (``pid``, ``lqr``) are flown again in their winch mode (the hand winch within
    ``l_range``, m), as extra rows ``<law>+winch``; they are not among the laws the ``best``
    ratios pick from (those are δ and r alone), and carry ratios of their own,
    ``best_winch_over_open_loop`` and ``best_winch_over_held``, against the same baselines.
    """
    mean, setpoint = turbulence_setpoint(params)
    limits = ActuatorLimits(FULL_DELTA_RANGE, GUST_R_RANGE)
    rows, flights = [], {}
    for intensity in intensities:
        wind = turbulence(mean, intensity, t_final, seed)
        # Start trimmed at the setpoint in the wind of t = 0, so no start transient is counted.
        start = turbulence_start(params, float(wind(0.0)), limits)
        plant = params.with_(r=start.r)
        runs = {law: fly_on(plant, params, law, wind, t_final, setpoint=setpoint,
                            delta0=start.delta, delta_range=FULL_DELTA_RANGE,
                            r_range=GUST_R_RANGE, x0=start.state) for law in laws}
        runs["held"] = _fly_held(plant, wind, t_final, start.delta, start.state, setpoint)
        for law in winch_laws:
            runs[f"{law}+winch"] = fly_on(plant, params, law, wind, t_final, setpoint=setpoint,
                                          delta0=start.delta, delta_range=FULL_DELTA_RANGE,
                                          r_range=GUST_R_RANGE, x0=start.state, l_range=l_range)
        for law, flight in runs.items():
            flights[f"{intensity:.0%}/{law}"] = flight
            rows.append({"intensity": intensity, "seed": seed, "law": law,
                         **_flight_row(params, flight),
                         "line_min_m": float(np.min(flight.l)),
                         "line_max_m": float(np.max(flight.l))})
        rms = {str(row["law"]): float(row["rms_error_m"]) for row in rows[-len(runs):]}
        feedback = [law for law in laws if law != "open_loop"]
        winched = [f"{law}+winch" for law in winch_laws]
        for group, column in ((feedback, "best"), (winched, "best_winch")):
            if not group or "open_loop" not in rms:
                continue
            best = min(group, key=rms.__getitem__)
            for row in rows[-len(runs):]:
                row[column] = int(row["law"] == best)
                row[f"{column}_over_open_loop"] = rms[best] / rms["open_loop"]
                row[f"{column}_over_held"] = rms[best] / rms["held"]
    return rows, flights


def setpoint_band(params: KiteParams, winds: np.ndarray,
                  delta_range: tuple[float, float] = FULL_DELTA_RANGE,
                  r_range: tuple[float, float] = GUST_R_RANGE, n_delta: int = 241,
                  n_r: int = 25) -> tuple[np.ndarray, np.ndarray]:
    """The lowest and highest Q (m) of a stable, unstalled P at each wind, δ and r in range.

    P is found on a grid of ``n_delta`` bridle angles × ``n_r`` bridle lengths
    (:func:`~kite_ros.analysis.stability_map.point_stability`); NaN where none is stable.
    """
    from kite_ros.analysis.stability_map import point_stability

    deltas = np.linspace(*delta_range, n_delta)
    q = []
    for r in np.linspace(*r_range, n_r):
        abscissa, _, _, gamma = point_stability(params.with_(r=float(r)), deltas[None, :],
                                                winds[:, None])
        stable = np.isfinite(abscissa) & (abscissa < 0.0)
        q.append(np.where(stable, params.l * np.sin(gamma), np.nan))
    stacked = np.stack(q)
    with np.errstate(all="ignore"):
        return np.nanmin(stacked, axis=(0, 2)), np.nanmax(stacked, axis=(0, 2))


def envelope_bound(params: KiteParams, intensities: Sequence[float] = (0.05, 0.10, 0.15),
                   seeds: Sequence[int] = (1, 2), t_final: float = 600.0,
                   smoothing: Sequence[float] = (0.0, 5.0)) -> list[dict[str, Any]]:
    """How far scenario 4's wind takes the setpoint out of what δ and r can hold.

    Per intensity, seed and smoothing window (s): the fraction of the time the wind (a moving
    average over the window; 0: as it blows) lies where no stable P within δ 20–80°,
    r 0.7–1.3 m has Q at the setpoint, and the quasi-static floor of the RMS error: the RMS of
    the distance from the setpoint to the nearest Q those bridles hold in that wind. A law
    that keeps the kite near its equilibria cannot do better; the kite's inertia lets it ride
    through a lull shorter than its pendulum mode (~29 s), which the smoothed rows allow for.
    """
    mean, setpoint = turbulence_setpoint(params)
    winds = np.round(np.arange(3.0, 14.0 + 1e-9, 0.05), 6)
    lo, hi = setpoint_band(params, winds)
    holds = (lo <= setpoint) & (setpoint <= hi)
    band = (float(winds[holds].min()), float(winds[holds].max()))
    t = np.arange(0.0, t_final, 0.01)
    rows = []
    for seed in seeds:
        for intensity in intensities:
            blown = np.asarray(turbulence(mean, intensity, t_final, seed)(t))
            for window in smoothing:
                n = max(1, round(window / 0.01))
                # The signal is periodic over t_final: a circular moving average.
                v = blown if n == 1 else np.real(np.fft.ifft(
                    np.fft.fft(blown) * np.fft.fft(np.r_[np.ones(n), np.zeros(t.size - n)] / n)))
                low, high = np.interp(v, winds, lo), np.interp(v, winds, hi)
                gap = np.where(setpoint > high, setpoint - high,
                               np.where(setpoint < low, low - setpoint, 0.0))
                gap = np.where(np.isnan(gap), setpoint, gap)  # no stable P at all: no flight
                rows.append({"intensity": intensity, "seed": seed, "smoothing_s": window,
                             "band_lo_m_s": band[0], "band_hi_m_s": band[1],
                             "wind_min_m_s": float(v.min()), "wind_max_m_s": float(v.max()),
                             "outside_fraction": float(np.mean(gap > 0.0)),
                             "below_fraction": float(np.mean(v < band[0])),
                             "rms_floor_m": float(np.sqrt(np.mean(gap**2))),
                             "max_gap_m": float(gap.max())})
    return rows


#: Scenario 5's corners: C_Nα, mass and centre of pressure (x_COP/c) scaled by these.
CORNERS = tuple((cn, m, cop) for cn in (0.8, 1.2) for m in (0.8, 1.2) for cop in (0.9, 1.1))


def perturbed(params: KiteParams, cn: float, mass: float, cop: float) -> KiteParams:
    """``params`` with C_Nα × cn, mass × mass (and inertia with it) and x_COP/c × cop.

    The aerodynamics must be a :class:`~kite_ros.aero.FlatPlateAero` or
    :class:`~kite_ros.aero.LinearAero` (their constants are what is scaled).
    """
    aero = params.aero
    if not isinstance(aero, (FlatPlateAero, LinearAero)):
        raise ValueError(f"cannot perturb the aerodynamic model {type(aero).__name__}: "
                         f"use FlatPlateAero or LinearAero")
    return params.with_(m=params.m * mass, aero=dataclasses.replace(
        aero, cn_alpha=aero.cn_alpha * cn, xcop_0=aero.xcop_0 * cop,
        xcop_slope=aero.xcop_slope * cop))


def robustness_study(params: KiteParams, laws: Sequence[str], t_gust: float = 120.0,
                     t_turbulence: float = 600.0, intensity: float = 0.10,
                     corners: Sequence[tuple[float, float, float]] = CORNERS,
                     lag: float = 0.2, noise: float = 0.1, seed: int = 2,
                     scenarios: Sequence[str] = ("gust", "turbulence"),
                     ) -> tuple[list[dict[str, Any]], dict[str, Flight]]:
    """Scenario 5: scenarios 1 and 4 (one intensity) on perturbed kites, lagged noisy sensors.

    Each law is built on ``params``; each kite of ``corners`` starts trimmed at the setpoint
    (its own inversion, r in the reel's range). Sensors: every reading ``lag`` s old, the
    anemometer with ``noise`` m/s of Gaussian noise. One row per (law, corner, scenario), and
    per law a ``worst`` row for each scenario; ``scenarios`` picks ``gust`` and ``turbulence``.
    """
    gust_setpoint = params.l * math.sin(useful_equilibrium(params, PAPER_DELTA_RANGE[1],
                                                           7.0).gamma)
    mean, turb_setpoint = turbulence_setpoint(params)
    cases = (("gust", section6_gust(), t_gust, gust_setpoint, PAPER_DELTA_RANGE, "peak_error_m"),
             ("turbulence", turbulence(mean, intensity, t_turbulence), t_turbulence,
              turb_setpoint, FULL_DELTA_RANGE, "rms_error_m"))
    rows: list[dict[str, Any]] = []
    flights = {}
    for case, wind, t_final, setpoint, delta_range, metric in cases:
        if case not in scenarios:
            continue
        limits = ActuatorLimits(delta_range, GUST_R_RANGE)
        for law in laws:
            worst: dict[str, Any] | None = None
            for corner in corners:
                plant = perturbed(params, *corner)
                label = "C_Nα×{:g}, m×{:g}, x_COP×{:g}".format(*corner)
                row: dict[str, Any] = {"scenario": case, "law": law, "kite": label}
                try:
                    point = (trim(plant, setpoint, float(wind(0.0)), limits) if case == "gust"
                             else turbulence_start(plant, float(wind(0.0)), limits))
                except ValueError as error:
                    rows.append({**row, "verdict": f"no start: {error}"})
                    continue
                sensors = DelayedSensors(lag, Anemometer(noise, seed))
                flight = fly_on(plant.with_(r=point.r), params, law, wind, t_final,
                                setpoint=setpoint, delta0=point.delta, delta_range=delta_range,
                                r_range=GUST_R_RANGE, x0=point.state, sensors=sensors)
                flights[f"{case}/{law}/{label}"] = flight
                row.update(_flight_row(plant, flight))
                rows.append(row)
                if worst is None or row[metric] > worst[metric]:
                    worst = row
            if worst is not None:
                rows.append({**worst, "kite": f"worst: {worst['kite']}", "worst_of": metric})
    return rows, flights
