"""The kite in a gust, with and without the open-loop bridle control (the paper's section 6).

The paper starts the kite at its equilibrium in W0 = 7 m/s with δ = 55°, raises the wind to
7.5 m/s from t = 30 s (its Fig. 11) and compares the altitude with δ held and with δ set by the
open-loop law (Fig. 12): without control the kite climbs to about 96 m; with it the altitude holds,
δ falling to about 38.5°, where the paper notes the control saturates.

The wind is :func:`kite_ros.wind.section6_gust`; the law is :func:`kite_ros.control.
open_loop_delta`, applied along the known wind history by :func:`kite_ros.control.
open_loop_schedule` (a perfect anemometer and motor); the kite is integrated by
:func:`kite_ros.model.simulate`. Like the law, the setpoint is the altitude of the confluence
point Q, l·sin Γ, that the kite has at the start.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from kite_ros.control import DELTA_SEARCH, open_loop_delta, open_loop_schedule
from kite_ros.model import KiteParams, Trajectory, simulate, useful_equilibrium
from kite_ros.wind import section6_gust

__all__ = [
    "PAPER_DELTA_RANGE",
    "PAPER_GUST",
    "GustResponse",
    "gust_response",
    "required_bridle_angles",
]

#: The paper's section 6: start δ (rad), start wind (m/s), gust (m/s), the δ at which it says
#: the law saturates (rad) and the altitude the uncontrolled kite climbs to (m).
PAPER_GUST = {
    "delta": math.radians(55.0),
    "wind": 7.0,
    "gust": 0.5,
    "delta_after": math.radians(38.5),
    "uncontrolled_altitude": 96.0,
}
#: The bridle range the project reads into "δ may change between 55° and 38.5°" (rad): the motor
#: range of ``config/scenario_section6_gust.yaml``.
PAPER_DELTA_RANGE = (math.radians(38.5), math.radians(55.0))


@dataclass(frozen=True)
class GustResponse:
    """A run through the gust.

    Attributes
    ----------
    trajectory
        The simulated run (states, applied δ, wind).
    controlled
        Whether δ followed the open-loop law.
    delta_range
        The motor's range the law was clamped to (rad).
    setpoint
        Altitude of Q the law holds (m), l·sin Γ at the start.

    """

    trajectory: Trajectory
    controlled: bool
    delta_range: tuple[float, float]
    setpoint: float

    @property
    def line_altitude(self) -> np.ndarray:
        """Altitude of the confluence point Q, l·sin Γ (m): what the law controls."""
        return self.trajectory.params.l * np.sin(self.trajectory.x[:, 0])

    def rows(self) -> list[dict[str, float]]:
        """CSV rows, one per output time (angles in degrees)."""
        tr = self.trajectory
        altitude, alpha, q_alt = tr.altitude, tr.alpha, self.line_altitude
        return [
            {
                "t_s": float(tr.t[i]),
                "wind_m_s": float(tr.wind[i]),
                "delta_deg": math.degrees(tr.delta[i]),
                "gamma_deg": math.degrees(tr.x[i, 0]),
                "theta_deg": math.degrees(tr.x[i, 2]),
                "alpha_deg": math.degrees(alpha[i]),
                "altitude_m": float(altitude[i]),
                "line_altitude_m": float(q_alt[i]),
            }
            for i in range(tr.t.size)
        ]


def gust_response(
    params: KiteParams,
    controlled: bool,
    wind: Callable[[float], float] | None = None,
    delta0: float = PAPER_GUST["delta"],
    t_final: float = 120.0,
    max_step: float = 0.05,
    delta_range: tuple[float, float] = DELTA_SEARCH,
) -> GustResponse:
    """Fly the kite through a gust from its equilibrium, with δ held or set by the law.

    Parameters
    ----------
    params
        Kite parameters.
    controlled
        Apply the open-loop law (``True``) or hold δ = ``delta0``.
    wind
        Wind history t (s) → W0 (m/s); the paper's gust (:func:`kite_ros.wind.section6_gust`)
        by default.
    delta0
        Bridle angle (rad) the kite is trimmed at in the initial wind.
    t_final
        Duration (s).
    max_step
        Output interval and largest step of the adaptive integrator (s).
    delta_range
        The motor's range (rad) the law's command is clamped to; by default the law's whole
        search range, so that it does not saturate.

    """
    wind_at: Callable[[float], float] = wind if wind is not None else section6_gust()
    start = useful_equilibrium(params, delta0, float(wind_at(0.0)))
    setpoint = params.l * math.sin(start.gamma)
    if controlled:
        delta = open_loop_schedule(params, setpoint, wind_at, t_final, delta_range)
        trajectory = simulate(params, t_final, delta, wind_at, start.state, max_step=max_step)
    else:
        trajectory = simulate(params, t_final, delta0, wind_at, start.state, max_step=max_step)
    return GustResponse(trajectory, controlled, delta_range, setpoint)


def required_bridle_angles(
    params: KiteParams,
    gusts: np.ndarray,
    delta0: float = PAPER_GUST["delta"],
    wind0: float = PAPER_GUST["wind"],
    delta_range: tuple[float, float] = DELTA_SEARCH,
) -> list[dict[str, float]]:
    """The δ the open-loop law needs to hold the start altitude after a step of the wind.

    Parameters
    ----------
    params
        Kite parameters.
    gusts
        Wind increments ΔW (m/s) above ``wind0`` (negative for a lull).
    delta0, wind0
        The trim the setpoint is taken from: bridle angle (rad), wind (m/s).
    delta_range
        The motor's range (rad); a law outside it saturates.

    Returns
    -------
    list of dict
        Per gust: the δ required (deg, NaN when no bridle angle or no unstalled pitch holds the
        altitude at all), the δ commanded after clamping, whether it saturates, and the pitch
        the law aims at (deg).

    """
    start = useful_equilibrium(params, delta0, wind0)
    setpoint = params.l * math.sin(start.gamma)
    rows = []
    for gust in np.asarray(gusts, dtype=float):
        row = {"gust_m_s": float(gust), "wind_m_s": wind0 + float(gust)}
        try:
            command = open_loop_delta(params, setpoint, wind0 + float(gust), delta_range)
        except ValueError:
            row.update(
                delta_required_deg=math.nan,
                delta_command_deg=math.nan,
                saturated=1,
                reachable=0,
                theta_deg=math.nan,
            )
        else:
            row.update(
                delta_required_deg=math.degrees(command.delta_required),
                delta_command_deg=math.degrees(command.delta),
                saturated=int(command.saturated),
                reachable=1,
                theta_deg=math.degrees(command.theta),
            )
        rows.append(row)
    return rows
