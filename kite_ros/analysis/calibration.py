"""Calibration of the default flat-plate constants against the paper's Tables 2 and 3.

The paper's Fig. 2 (C_N and x_COP against α) is not given numerically, so the attached-flow
constants of :class:`kite_ros.aero.FlatPlateAero` (C_Nα, x_COP at α = 0 and its slope) are the ones
that make the linearised Table 1 kite at δ = 45°, W0 = 6 m/s have the paper's eigenvalues. Run
``python -m kite_ros.analysis.calibration`` to redo the fit; the defaults in ``aero.py`` are its
result, and ``test/test_paper_checks.py`` holds the residual to the tolerance the README states.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
from scipy.optimize import least_squares

from kite_ros.aero import FlatPlateAero
from kite_ros.model.params import KiteParams
from kite_ros.model.stability import modes

__all__ = ["PAPER_MODES", "calibrate_flat_plate", "mode_residuals"]

#: Tables 2 and 3 at δ = 45°, W0 = 6 m/s: (η in 1/s, ω in rad/s) for each mode.
PAPER_MODES = {"pitch": (-5.02, 10.82), "pendulum": (-0.16, 0.22)}
PAPER_DELTA = math.radians(45.0)
PAPER_WIND = 6.0


def mode_residuals(params: KiteParams) -> np.ndarray:
    """Relative errors (η, ω of pitch, then of pendulum) of the model against Tables 2–3."""
    found = {m.name: m for m in modes(params, PAPER_DELTA, PAPER_WIND)}
    errors = []
    for name, (eta, omega) in PAPER_MODES.items():
        errors += [(found[name].eta - eta) / abs(eta), (found[name].omega - omega) / abs(omega)]
    return np.array(errors)


def calibrate_flat_plate(start: FlatPlateAero | None = None) -> tuple[FlatPlateAero, np.ndarray]:
    """Least-squares fit of (cn_alpha, xcop_0, xcop_slope); returns the model and its residuals."""
    start = start or FlatPlateAero()
    base = KiteParams(aero=start)

    def residuals(v: np.ndarray) -> np.ndarray:
        aero = replace(start, cn_alpha=v[0], xcop_0=v[1], xcop_slope=v[2])
        return mode_residuals(replace(base, aero=aero))

    x0 = np.array([start.cn_alpha, start.xcop_0, start.xcop_slope])
    fit = least_squares(residuals, x0, bounds=([0.5, 0.0, 0.0], [8.0, 0.5, 2.0]), xtol=1e-12)
    best = replace(start, cn_alpha=fit.x[0], xcop_0=fit.x[1], xcop_slope=fit.x[2])
    return best, fit.fun


if __name__ == "__main__":
    aero, res = calibrate_flat_plate()
    print(f"cn_alpha = {aero.cn_alpha:.6f} 1/rad")
    print(f"xcop_0 = {aero.xcop_0:.6f}, xcop_slope = {aero.xcop_slope:.6f} 1/rad")
    print("relative residuals (pitch η, ω, pendulum η, ω):", np.round(res, 5))
