"""A user's own control law for the tests: loaded by import path, ``kite_test_laws:HoldAngle``.

- Commands a fixed δ (rad) ``HOLD_DELTA`` clamped to the range, r as measured; it reads the
  state (a feedback law to the node), so it answers only once ``joint_states`` come.
- Its ``reset`` counts the measurements it was reset on, so the node's resets can be seen.
"""

from __future__ import annotations

import math

from kite_ros.control import ActuatorLimits, Command, Measurement
from kite_ros.model import KiteParams

HOLD_DELTA = math.radians(50.0)


class HoldAngle:
    """δ = ``HOLD_DELTA`` within the range; the altitude is not looked at."""

    def __init__(self, params: KiteParams, limits: ActuatorLimits, setpoint: float,
                 period: float) -> None:
        self.limits = limits
        self.setpoint = setpoint
        self.resets = 0

    def reset(self, measurement: Measurement) -> None:
        self.resets += 1

    def update(self, measurement: Measurement) -> Command:
        lo, hi = self.limits.delta_range
        delta = min(max(HOLD_DELTA, lo), hi)
        return Command(delta, measurement.r, delta_saturated=delta != HOLD_DELTA)


def not_a_law(params: KiteParams, limits: ActuatorLimits, setpoint: float,
              period: float) -> object:
    """Builds something without ``reset``/``update``: make_law refuses it."""
    return object()
