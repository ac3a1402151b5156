"""The kite's two eigenmodes at any (δ, W0): the paper's Tables 2 and 3 and Figs. 6 and 7.

The modes come from :func:`kite_ros.model.modes` (the Jacobian at point P, split into the pitch
and the pendulum mode). This module tabulates them next to the paper's values and draws their
shapes as *vector diagrams*: the complex amplitude of each state variable in the eigenvector,
relative to the mode's dominant angle, so that its length is the relative amplitude and its
direction the phase lead.
"""

from __future__ import annotations

import math

import numpy as np

from kite_ros.analysis.calibration import PAPER_DELTA, PAPER_MODES, PAPER_WIND
from kite_ros.model import KiteParams, Mode, modes

__all__ = ["PAPER_TABLES", "mode_phasors", "mode_table"]

#: The paper's Tables 2 and 3 (δ = 45°, W0 = 6 m/s): η (1/s), ω (rad/s), T½ (s), period (s).
PAPER_TABLES = {
    name: {
        "eta_1_s": PAPER_MODES[name][0],
        "omega_rad_s": PAPER_MODES[name][1],
        "half_life_s": half_life,
        "period_s": period,
    }
    for name, half_life, period in (("pitch", 0.14, 0.58), ("pendulum", 4.22, 29.2))
}

#: State variables of the eigenvector, with the labels the figures use.
COMPONENTS = ("Γ", "(dΓ/dt)/|ν|", "θ", "(dθ/dt)/|ν|")


def mode_phasors(mode: Mode) -> dict[str, complex]:
    """Complex amplitudes of Γ, θ and their rates in ``mode``, relative to its dominant angle.

    The rates are divided by |ν| so that all four are angles (rad per rad of the dominant one);
    the dominant angle (θ for the pitch mode, Γ for the pendulum mode, by the model's scaling)
    is 1 at phase 0.

    Returns
    -------
    dict
        ``{'Γ': …, '(dΓ/dt)/|ν|': …, 'θ': …, '(dθ/dt)/|ν|': …}`` complex numbers.

    """
    v = np.asarray(mode.vector, dtype=complex)
    reference = v[0] if abs(v[0]) >= abs(v[2]) else v[2]
    scale = abs(mode.eigenvalue)
    v = v / reference
    return {
        COMPONENTS[0]: complex(v[0]),
        COMPONENTS[1]: complex(v[1] / scale),
        COMPONENTS[2]: complex(v[2]),
        COMPONENTS[3]: complex(v[3] / scale),
    }


def _line_share(mode: Mode, params: KiteParams) -> float:
    """|Γ|·l / (|Γ|·l + |θ|·r): near 1 when the line swings, near 0 when the kite turns about Q."""
    line, bridle = abs(mode.vector[0]) * params.l, abs(mode.vector[2]) * params.r
    return float(line / (line + bridle))


def mode_table(
    params: KiteParams, delta: float = PAPER_DELTA, wind: float = PAPER_WIND
) -> list[dict[str, float | str]]:
    """Characteristics of both modes of point P, with the paper's where it gives them.

    Parameters
    ----------
    params
        Kite parameters.
    delta
        Bridle angle δ (rad); the paper's 45° by default.
    wind
        Wind speed W0 (m/s); the paper's 6 m/s by default.

    Returns
    -------
    list of dict
        One row per mode: η (1/s), ω (rad/s), T½ (s), period (s), the θ/Γ amplitude ratio and
        phase (deg), the line's share of the motion (|Γ|·l against |θ|·r, both in metres),
        and, at the paper's (δ, W0), the paper's values (``paper_*``) and the relative
        differences.

    """
    at_paper = math.isclose(delta, PAPER_DELTA) and math.isclose(wind, PAPER_WIND)
    rows: list[dict[str, float | str]] = []
    for mode in modes(params, delta, wind):
        ratio = mode.theta_over_gamma
        row: dict[str, float | str] = {
            "mode": mode.name,
            "delta_deg": math.degrees(delta),
            "wind_m_s": wind,
            "eta_1_s": mode.eta,
            "omega_rad_s": mode.omega,
            "half_life_s": mode.half_life,
            "period_s": mode.period,
            "theta_over_gamma": abs(ratio),
            "theta_phase_deg": math.degrees(np.angle(ratio)),
            "line_share": _line_share(mode, params),
            "stable": int(mode.stable),
        }
        if at_paper:
            for key, value in PAPER_TABLES[mode.name].items():
                row[f"paper_{key}"] = value
                row[f"rel_diff_{key}"] = (float(row[key]) - value) / abs(value)
        rows.append(row)
    return rows
