"""Winch mode of a bridle law: the ground winch holds the altitude, δ and r shape the transient.

- The winch, on the slow time scale: the equilibria of the kite do not depend on l, so at a
  cruise bridle δ_c the kite settles at Γ_c(W0) and Q = l·sin Γ_c. The winch's target is the
  line that puts that Q on the setpoint h, l* = h / sin Γ_c(W̄), at the anemometer's wind
  low-passed over ``time_constant`` (W̄), clamped to its range and approached at no more than
  ``reel_speed``.
- The bridle law (``pid`` or ``lqr``), built for the kite on its starting line, holds Q as it
  does without a winch, within the stable part of its range ``delta_range`` (the low bridle
  angles, where point P is stable from 5 to 10 m/s): it takes the gust's transient, and as the
  winch brings the line to l* its δ returns to δ_c.
- Why slow: the winch's motion enters the line's dynamics through the Coriolis term 2 l̇ Γ̇ and
  the airspeed. Reeling in as the kite climbs in a gust spins it further up (past the zenith at
  0.3 m/s and more, measured at 10 m/s); paying out as it falls back in a lull takes its little
  tension (about 1 N for this 0.3 kg kite) and it tumbles. Measured (README "Ground winch"):
  0.1 m/s keeps both the 7 → 10 and the 7 → 5.5 m/s ramps in flight.
- SI units and radians.
"""

from __future__ import annotations

import math
from dataclasses import replace

from kite_ros.control.law import ActuatorLimits, Command, ControlLaw, LawFactory, Measurement
from kite_ros.model import KiteParams, useful_equilibrium

__all__ = ["CRUISE_DELTA", "REEL_SPEED", "STABLE_DELTA_RANGE", "TIME_CONSTANT", "WinchMode",
           "cruise_line", "winch_capable"]

#: The cruise bridle angle (rad): P is stable at it from 5.5 to 10 m/s (pendulum mode
#: η ≤ −0.056 1/s), with the most margin above the lull's wind of the angles in 20–40°.
CRUISE_DELTA = math.radians(30.0)
#: The bridle's range in winch mode (rad): higher δ tumbles the kite in a 5.5 m/s lull.
STABLE_DELTA_RANGE = (math.radians(20.0), math.radians(40.0))
#: Low-pass time constant of the wind the winch follows (s).
TIME_CONSTANT = 4.0
#: Fastest approach of the line to its target (m/s).
REEL_SPEED = 0.1


def cruise_line(params: KiteParams, setpoint: float, wind: float,
                cruise_delta: float = CRUISE_DELTA) -> float:
    """The line (m) that puts Q on ``setpoint`` (m) at rest at ``cruise_delta`` in ``wind`` (m/s).

    h / sin Γ_c(W): the equilibria do not depend on l. Not clamped to a winch's range.

    Raises
    ------
    ValueError
        Where the kite has no unstalled rest point at that bridle and wind.

    """
    return setpoint / math.sin(useful_equilibrium(params, cruise_delta, wind).gamma)


class WinchMode:
    """``inner`` (a bridle law) with the winch holding the altitude; see the module docstring."""

    def __init__(self, inner: ControlLaw, params: KiteParams, limits: ActuatorLimits,
                 period: float, cruise_delta: float = CRUISE_DELTA,
                 time_constant: float = TIME_CONSTANT, reel_speed: float = REEL_SPEED) -> None:
        if limits.l_range is None:
            raise ValueError("the winch mode needs the winch's range (limits.l_range)")
        self.inner = inner
        self.params = params
        self.limits = limits
        self.period = period
        self.cruise_delta = cruise_delta
        self.time_constant = time_constant
        self.reel_speed = reel_speed
        self._wind = math.nan
        self._line = params.l

    @property
    def setpoint(self) -> float:
        """Altitude of Q to hold (m): the bridle law's."""
        return self.inner.setpoint

    @setpoint.setter
    def setpoint(self, value: float) -> None:
        self.inner.setpoint = value

    def reset(self, measurement: Measurement) -> None:
        """Start afresh: the wind filter on the measured wind, the line where it is."""
        self._wind = measurement.wind
        self._line = self.params.l if measurement.line_length is None \
            else measurement.line_length
        self.inner.reset(measurement)

    def update(self, measurement: Measurement) -> Command:
        """The bridle law's command, with the winch's line length."""
        if math.isnan(self._wind):
            self.reset(measurement)
        self._wind += (measurement.wind - self._wind) * min(1.0, self.period
                                                            / self.time_constant)
        command = self.inner.update(measurement)
        lo, hi = self.limits.l_range  # type: ignore[misc]
        try:
            wanted = cruise_line(self.params, self.setpoint, self._wind, self.cruise_delta)
        except ValueError:  # no flight at the cruise bridle: hold the line, say so
            return replace(command, line_length=self._line, line_saturated=True)
        target = min(max(wanted, lo), hi)
        step = self.reel_speed * self.period
        self._line = min(max(target, self._line - step), self._line + step)
        return replace(command, line_length=self._line, line_saturated=target != wanted)


def winch_capable(factory: LawFactory) -> LawFactory:
    """``factory``, flying its :class:`WinchMode` when the limits give the winch's range."""

    def build(params: KiteParams, limits: ActuatorLimits, setpoint: float,
              period: float) -> ControlLaw:
        if limits.l_range is None:
            return factory(params, limits, setpoint, period)
        lo, hi = limits.delta_range
        stable = (max(lo, STABLE_DELTA_RANGE[0]), min(hi, STABLE_DELTA_RANGE[1]))
        if not stable[0] < stable[1]:
            raise ValueError(f"the winch mode needs a bridle range overlapping "
                             f"{[round(math.degrees(v)) for v in STABLE_DELTA_RANGE]}°")
        # A setpoint above the kite's own line: the bridle law is designed on the longest.
        design = params if setpoint < params.l else replace(params, l=limits.l_range[1])
        inner = factory(design, replace(limits, delta_range=stable, l_range=None), setpoint,
                        period)
        return WinchMode(inner, params, limits, period)

    build.__doc__ = factory.__doc__
    return build
