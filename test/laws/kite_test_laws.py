"""A user's own control law for the tests: loaded by import path, ``kite_test_laws:HoldAngle``.

- Commands a fixed δ (rad), ``HOLD_DELTA`` or its setting ``hold_delta``, clamped to the range,
  r as measured; it reads the state (a feedback law to the node), so it answers only once
  ``joint_states`` come.
- Its ``reset`` counts the measurements it was reset on, so the node's resets can be seen.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

from kite_ros.control import ActuatorLimits, Command, Measurement
from kite_ros.model import KiteParams

HOLD_DELTA = math.radians(50.0)


class HoldAngle:
    """δ = ``hold_delta`` (rad; ``HOLD_DELTA``) within the range; the altitude is not looked at."""

    def __init__(self, params: KiteParams, limits: ActuatorLimits, setpoint: float,
                 period: float, settings: Mapping[str, Any] | None = None) -> None:
        unknown = set(settings or {}) - {"hold_delta"}
        if unknown:
            raise ValueError(f"HoldAngle has no setting {', '.join(sorted(unknown))}")
        self.limits = limits
        self.setpoint = setpoint
        self.hold_delta = float((settings or {}).get("hold_delta", HOLD_DELTA))
        self.resets = 0

    def reset(self, measurement: Measurement) -> None:
        self.resets += 1

    def update(self, measurement: Measurement) -> Command:
        lo, hi = self.limits.delta_range
        delta = min(max(self.hold_delta, lo), hi)
        return Command(delta, measurement.r, delta_saturated=delta != self.hold_delta)


def not_a_law(params: KiteParams, limits: ActuatorLimits, setpoint: float,
              period: float) -> object:
    """Builds something without ``reset``/``update``: make_law refuses it."""
    return object()
