"""Input checks shared by the model's public functions: a bad input is a ValueError naming it."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from kite_ros.wind import MAX_SPEED

#: Bridle angles the model accepts (rad): the bridle must point ahead of the line.
DELTA_RANGE = (0.0, math.pi)
#: Wind speeds the model accepts (m/s), the limit of the wind profiles too; beyond this the kite
#: model is meaningless. (The constant lives in the light ``kite_ros.wind``, which the wind node
#: imports without the model.)
WIND_RANGE = (0.0, MAX_SPEED)


def check_in_range(name: str, value: Any, lo: float, hi: float, unit: str = "") -> Any:
    """Return ``value`` if it is finite and within [lo, hi], else raise ``ValueError`` naming it.

    Works on floats and arrays (every element is checked).
    """
    array = np.asarray(value, dtype=float)
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{name} must be finite, got {value}")
    if np.any(array < lo) or np.any(array > hi):
        raise ValueError(f"{name} must be within [{lo:g}, {hi:g}] {unit}, got {value}".strip())
    return value


def check_delta(delta: Any) -> Any:
    """Validate a bridle angle δ (rad)."""
    if not np.all(np.isfinite(np.asarray(delta, dtype=float))):
        raise ValueError(f"delta (bridle angle) must be finite, got {delta}")
    array = np.asarray(delta, dtype=float)
    if np.any(array <= DELTA_RANGE[0]) or np.any(array >= DELTA_RANGE[1]):
        raise ValueError(
            f"delta (bridle angle) must be within (0°, 180°), got {np.degrees(array)}°"
        )
    return delta


def check_wind(wind: Any) -> Any:
    """Validate a wind speed W0 (m/s)."""
    return check_in_range("wind (W0)", wind, *WIND_RANGE, unit="m/s")


def check_line_angle(gamma: float) -> float:
    """Validate a line angle Γ (rad) of an airborne kite: within (0°, 90°)."""
    if not 0.0 < gamma < math.pi / 2:
        raise ValueError(f"line angle must be within (0°, 90°), got {math.degrees(gamma):.6g}°")
    return gamma
