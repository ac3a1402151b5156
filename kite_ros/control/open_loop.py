"""The paper's open-loop law (section 6): δ from the measured wind and the altitude setpoint.

The law: the controller knows the altitude h0 the kite must fly at
and measures the wind W0. Then

1. Γ = asin(h0 / l)                       (eq. 27, the line angle of that altitude),
2. θ such that eq. 24 gives that Γ at W0  (:func:`kite_ros.model.pitch_for_line_angle`),
3. δ such that eq. 23 holds for that θ    (:func:`kite_ros.model.bridle_for_pitch`),

and δ is imposed. It reuses the model's equilibrium equations; nothing is written twice. Like
the paper, it sets the altitude of the confluence point Q (l sin Γ); the centre of mass flies
r·sin(δ − θ) higher, under a metre for the Table 1 kite.
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.interpolate import CubicSpline

from kite_ros.control.law import ActuatorLimits, Command, Measurement, clamp
from kite_ros.model import KiteParams, Schedule, bridle_for_pitch, pitch_for_line_angle
from kite_ros.model.checks import check_wind
from kite_ros.model.memo import memoized

__all__ = ["DELTA_SEARCH", "BridleCommand", "OpenLoop", "open_loop_delta", "open_loop_schedule"]

#: Bridle angles (rad) searched for the law's solution before the motor's range is applied, so
#: that a saturated command can say how far outside the range the law wanted to go.
DELTA_SEARCH = (math.radians(1.0), math.radians(89.0))


@dataclass(frozen=True)
class BridleCommand:
    """Output of a bridle control law.

    Attributes
    ----------
    delta
        Command to send to the motor, within its range (rad).
    delta_required
        What the law asked for before clamping (rad).
    saturated
        Whether the range limited the command.
    gamma, theta
        Line angle and pitch the law aims at (rad).

    """

    delta: float
    delta_required: float
    saturated: bool
    gamma: float
    theta: float


@memoized(maxsize=4096)
def open_loop_delta(
    params: KiteParams,
    altitude: float,
    wind: float,
    delta_range: tuple[float, float] = DELTA_SEARCH,
) -> BridleCommand:
    """The paper's open-loop law: bridle angle that holds altitude ``altitude`` (m) at ``wind``.

    Parameters
    ----------
    params
        The kite.
    altitude
        Setpoint h0 (m), 0 < h0 < l.
    wind
        Measured wind W0 (m/s).
    delta_range
        (min, max) the motor can reach (rad); the command is clamped to it.

    Raises
    ------
    ValueError
        If the setpoint is unreachable: h0 outside (0, l), or no unstalled equilibrium at this
        wind flies at that line angle, or no bridle angle at all holds the needed pitch.

    """
    if not math.isfinite(altitude) or not 0.0 < altitude < params.l:
        raise ValueError(
            f"altitude setpoint must be within (0, l = {params.l:g}) m, got {altitude}"
        )
    lo, hi = delta_range
    if not (math.isfinite(lo) and math.isfinite(hi) and 0.0 < lo < hi < math.pi):
        raise ValueError(f"delta_range must satisfy 0 < min < max < 180°, got {delta_range}")
    check_wind(wind)
    gamma = math.asin(altitude / params.l)
    theta = pitch_for_line_angle(params, gamma, wind)
    required = bridle_for_pitch(
        params, theta, wind, (min(lo, DELTA_SEARCH[0]), max(hi, DELTA_SEARCH[1]))
    )
    delta, saturated = clamp(required, (lo, hi))
    return BridleCommand(delta, required, saturated, gamma, theta)


def open_loop_schedule(
    params: KiteParams,
    altitude: float,
    wind: Callable[[float], float],
    t_final: float,
    delta_range: tuple[float, float] = DELTA_SEARCH,
    period: float = 0.05,
) -> Schedule:
    """The open-loop law applied to a known wind history, as a bridle schedule for ``simulate``.

    The law is evaluated every ``period`` seconds from 0 to ``t_final`` (what a controller ticking
    at 1/period Hz with a perfect anemometer and motor would command) and joined by a cubic
    spline, so the rheonomic terms get smooth δ̇ and δ̈.
    """
    times = np.arange(0.0, t_final + 2 * period, period)
    deltas = [open_loop_delta(params, altitude, wind(t), delta_range).delta for t in times]
    return spline_schedule(CubicSpline(times, deltas))


def spline_schedule(spline: CubicSpline) -> Schedule:
    """A cubic spline as a :class:`Schedule`: its value, slope and curvature at a time (s).

    Evaluated here, one polynomial piece in Horner form, instead of through scipy's ``PPoly``
    call, which costs ~20 µs a scalar: the integrator asks three times per RK4 stage, and that
    was half the time of a flight. Beyond the knots the end pieces extend, as scipy's do. The
    piece of the last time asked is kept: the integrators ask for the value, the rate and the
    acceleration at each time in turn.
    """
    knots = [float(x) for x in spline.x]
    pieces = [(float(c3), float(c2), float(c1), float(c0)) for c3, c2, c1, c0 in spline.c.T]
    last = len(pieces) - 1
    # (t, its piece), replaced whole: a reader sees one time's pair, whichever thread wrote it.
    kept: list[tuple[float, tuple[float, float, float, float, float]]] = [
        (math.nan, (0.0, 0.0, 0.0, 0.0, 0.0))]

    def piece(t: float) -> tuple[float, float, float, float, float]:
        seen, found = kept[0]
        if seen == t:
            return found
        i = min(max(bisect.bisect_right(knots, t) - 1, 0), last)
        found = (t - knots[i], *pieces[i])
        kept[0] = (t, found)
        return found

    def value(t: float) -> float:
        dt, c3, c2, c1, c0 = piece(t)
        return ((c3 * dt + c2) * dt + c1) * dt + c0

    def rate(t: float) -> float:
        dt, c3, c2, c1, _ = piece(t)
        return (3.0 * c3 * dt + 2.0 * c2) * dt + c1

    def accel(t: float) -> float:
        dt, c3, c2, _, _ = piece(t)
        return 6.0 * c3 * dt + 2.0 * c2

    return Schedule(value=value, rate=rate, accel=accel)


class OpenLoop:
    """The open-loop law as a :class:`~kite_ros.control.law.ControlLaw`: it reads the wind only.

    r is not moved: the command keeps the measured bridle length.
    """

    def __init__(self, params: KiteParams, limits: ActuatorLimits, setpoint: float,
                 period: float) -> None:
        self.params = params
        self.limits = limits
        self.setpoint = setpoint
        self.period = period

    def reset(self, measurement: Measurement) -> None:
        """Nothing to clear: the law keeps no state."""

    def update(self, measurement: Measurement) -> Command:
        """δ of :func:`open_loop_delta` at the measured wind; ``ValueError`` if unreachable."""
        law = open_loop_delta(self.params, self.setpoint, measurement.wind,
                              self.limits.delta_range)
        return Command(law.delta, measurement.r, delta_saturated=law.saturated)
