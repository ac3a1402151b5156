"""Winch mode of a bridle law: the ground winch holds the altitude, δ and r shape the transient.

- The winch: Q = l·sin Γ, so the line that puts Q on the setpoint h at the measured Γ is
  l* = h / sin Γ. The command is l* plus the servo's lag, 2ζ/ω_n · dl*/dt (dl*/dt =
  −h cos Γ Γ̇ / sin² Γ), clamped to the winch's range. Γ settles where the bridle and the wind
  put it (the equilibria do not depend on l), and the line follows: this is how a kite flier
  holds altitude.
- The bridle law (``pid`` or ``lqr``, built for the kite's nominal line ``params.l`` and the
  setpoint) sees the flight as deviations from its design point: its Γ is the measured Γ minus a
  slow average of it (time constant ``time_constant``), plus its own setpoint's Γ, and its wind
  is the wind it was reset in. It damps the pendulum swing and the gust's transient and keeps its
  trim bridle, instead of hunting for a bridle that holds Q on a fixed line.
- SI units and radians.
"""

from __future__ import annotations

import math
from dataclasses import replace

from kite_ros.control.law import ActuatorLimits, Command, ControlLaw, LawFactory, Measurement
from kite_ros.model import KiteParams

__all__ = ["WinchMode", "winch_capable"]

#: Slow average of Γ (s): several pendulum periods (≈ 20–30 s on a 100 m line) would let the
#: law fight the swing for too long; 10 s hands the slow part to the winch within one swing.
TIME_CONSTANT = 10.0


class WinchMode:
    """``inner`` (a bridle law) with the winch holding the altitude; see the module docstring."""

    def __init__(self, inner: ControlLaw, params: KiteParams, limits: ActuatorLimits,
                 setpoint: float, period: float, time_constant: float = TIME_CONSTANT) -> None:
        if limits.l_range is None:
            raise ValueError("the winch mode needs the winch's range (limits.l_range)")
        self.inner = inner
        self.params = params
        self.limits = limits
        self.setpoint = setpoint
        self.period = period
        self.time_constant = time_constant
        self._design_gamma = math.asin(inner.setpoint / params.l)
        self._slow_gamma = self._design_gamma
        self._design_wind = math.nan

    def _inner_view(self, m: Measurement) -> Measurement:
        gamma = m.gamma - self._slow_gamma + self._design_gamma
        return replace(m, gamma=gamma, altitude_q=self.params.l * math.sin(gamma),
                       line_length=None, line_rate=0.0)

    def reset(self, measurement: Measurement) -> None:
        """Start afresh: the slow Γ on the measured one, the bridle law reset in its view."""
        self._slow_gamma = measurement.gamma
        self._design_wind = measurement.wind
        self.inner.reset(self._inner_view(measurement))

    def update(self, measurement: Measurement) -> Command:
        """The bridle law's command on its view, with the winch's line length."""
        if math.isnan(self._design_wind):
            self.reset(measurement)
        m = measurement
        self._slow_gamma += (m.gamma - self._slow_gamma) * min(1.0, self.period
                                                                / self.time_constant)
        command = self.inner.update(self._inner_view(m))
        lo, hi = self.limits.l_range  # type: ignore[misc]
        sin_g = math.sin(m.gamma)
        if sin_g <= self.setpoint / hi:  # the kite too low for the longest line
            return replace(command, line_length=hi, line_saturated=True)
        servo = self.limits.l_servo
        lag = 2.0 * servo.damping / servo.natural_frequency
        wanted = self.setpoint / sin_g - lag * self.setpoint * math.cos(m.gamma) \
            * m.gamma_rate / (sin_g * sin_g)
        length = min(max(wanted, lo), hi)
        return replace(command, line_length=length, line_saturated=length != wanted)


def winch_capable(factory: LawFactory) -> LawFactory:
    """``factory``, flying its :class:`WinchMode` when the limits give the winch's range."""

    def build(params: KiteParams, limits: ActuatorLimits, setpoint: float,
              period: float) -> ControlLaw:
        if limits.l_range is None:
            return factory(params, limits, setpoint, period)
        # The bridle law is designed on the nominal line, at the setpoint if that line reaches
        # it, else at a Q of 90 % of l.
        inner_setpoint = setpoint if setpoint < params.l else 0.9 * params.l
        inner = factory(params, replace(limits, l_range=None), inner_setpoint, period)
        return WinchMode(inner, params, limits, setpoint, period)

    build.__doc__ = factory.__doc__
    return build
