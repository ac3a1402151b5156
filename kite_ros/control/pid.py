"""``pid``: the paper's feed-forward on the anemometer plus PID feedback on the altitude of Q.

- Feed-forward: :func:`~kite_ros.control.schedule.trim` at the measured W0 (the paper's law,
  with r taking over near δ's lower stop when r is a control), followed along W0 from the
  flight's own (θ, δ) as the ``lqr`` law does.
- Feedback: an altitude correction c = −(K_p e + I + K_d ė) (m), e = Q − setpoint,
  ė = l cos Γ · Γ̇. It is turned into bridle motion through the model's static sensitivities
  ∂Q/∂δ and ∂Q/∂r at the trim, which schedules the gains on W0: δ takes c / (∂Q/∂δ); what δ
  cannot give past its range, r takes (when r is a control).
- Anti-windup by back-calculation: dI/dt = K_i e − (c_applied − c) / T_t.
- SI units and radians.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from kite_ros.control.law import (
    ActuatorLimits,
    Command,
    Measurement,
    check_period,
    check_setpoint,
    clamp,
)
from kite_ros.control.schedule import GainSchedule, OperatingPoint, WindTable
from kite_ros.model import KiteParams, line_angle, pitch_balance

__all__ = ["Pid", "PidGains", "sensitivities"]

#: Smallest |∂Q/∂δ| (m/rad) the law divides by: near the top of the envelope the sensitivity
#: changes sign, and there δ has no static authority over Q.
_MIN_SENSITIVITY = 0.5
_STEP = 1e-6


@dataclass(frozen=True)
class PidGains:
    """Gains on the altitude error of Q, as a correction of the trim's altitude.

    Measured with ``fly``: on the section-6 gust (r free) K_p = 0.3, K_i = 0.02 /s leave the
    feed-forward's peak as it is (0.223 m) and end within 3 mm; K_p = 1 with K_i = 0.05 /s
    rings on δ's upper stop after a long saturation (±10 cm for minutes), K_p = 2 with
    K_i = 0.1 /s rings at ±9 cm in the gust. The derivative is off: on Γ̇, at the top of the
    envelope, δ's fast effect on Q has the opposite sign of its static one, and K_d = 1 s
    diverges (Q 5 m off). This is the weakness the control notes report for PID on Q.

    Attributes
    ----------
    proportional
        K_p (m per m of error).
    integral
        K_i (m per m·s of error, 1/s).
    derivative
        K_d (m per m/s of error rate, s).
    tracking_time
        Back-calculation time constant T_t (s).

    """

    proportional: float = 0.3
    integral: float = 0.02
    derivative: float = 0.0
    tracking_time: float = 2.0


def sensitivities(params: KiteParams, point: OperatingPoint) -> tuple[float, float]:
    """Static ∂Q/∂δ (m/rad) and ∂Q/∂r (m/m) at ``point``, along its branch of equilibria.

    From eq. 23 P(θ, δ, r) = 0 and eq. 24 Γ(θ): dθ/du = −(∂P/∂u)/(∂P/∂θ), dQ/du = l cos Γ ·
    Γ'(θ) · dθ/du, by central differences.
    """
    theta, delta, r, wind = point.theta, point.delta, point.r, point.wind

    def balance(th: float, d: float, rr: float) -> float:
        return float(pitch_balance(params, th, d, wind, rr))

    def diff(f: object, x: float) -> float:
        h = _STEP * max(1.0, abs(x))
        return (f(x + h) - f(x - h)) / (2.0 * h)  # type: ignore[operator]

    p_theta = diff(lambda th: balance(th, delta, r), theta)
    p_delta = diff(lambda d: balance(theta, d, r), delta)
    p_r = diff(lambda rr: balance(theta, delta, rr), r)
    gamma_theta = diff(lambda th: float(line_angle(params, th, wind)), theta)
    scale = params.l * math.cos(point.gamma) * gamma_theta / p_theta
    return -scale * p_delta, -scale * p_r


class Pid:
    """Feed-forward plus PID on the altitude of Q; see the module docstring."""

    def __init__(self, params: KiteParams, limits: ActuatorLimits, setpoint: float,
                 period: float, gains: PidGains = PidGains()) -> None:
        check_period(period)
        check_setpoint(params, setpoint)
        self.params = params
        self.limits = limits
        self.period = period
        self.gains = gains
        self.setpoint = setpoint
        #: Per wind: the operating point, then (∂Q/∂δ, ∂Q/∂r).
        self.schedule = GainSchedule(
            params, limits, lambda point: np.array(sensitivities(params, point)))
        self._integral = 0.0

    @property
    def table(self) -> WindTable | None:
        """The schedule's table for the current flight and setpoint (``None`` before reset)."""
        return self.schedule.table

    def reset(self, measurement: Measurement) -> None:
        """Clear the integral; the feed-forward follows this flight."""
        self._integral = 0.0
        self.schedule.reset(measurement, self.setpoint)

    def update(self, measurement: Measurement) -> Command:
        """Feed-forward and PID at the measured wind (clamped to the table's edge, flagged)."""
        if self.schedule.stale(self.setpoint):
            self.reset(measurement)
        m, k = measurement, self.gains
        at = self.schedule.at(m)
        delta_ref, r_ref = at.point[:2]
        g_delta, g_r = at.extra
        trim_delta_saturated = at.delta_saturated or at.off_table
        trim_r_saturated = at.r_saturated or at.off_table
        g_delta = math.copysign(max(abs(g_delta), _MIN_SENSITIVITY), g_delta)
        error = m.altitude_q - self.setpoint
        error_rate = self.params.l * math.cos(m.gamma) * m.gamma_rate
        wanted = -(k.proportional * error + self._integral + k.derivative * error_rate)
        # The feedback is measured from the trim within the ranges, so that a trim beyond them
        # (the setpoint unreachable) does not wind the integral up; it saturates all the same.
        delta, delta_saturated = clamp(delta_ref + wanted / g_delta, self.limits.delta_range,
                                       trim_delta_saturated)
        applied = (delta - delta_ref) * g_delta
        r, r_saturated = m.r, False
        if self.limits.r_range is not None and abs(g_r) > 0:
            r, r_saturated = clamp(r_ref + (wanted - applied) / g_r, self.limits.r_range,
                                   trim_r_saturated)
            applied += (r - r_ref) * g_r
        delta, r, capped = self.schedule.protect(m.wind, at, delta, r)
        if not (at.off_table or capped):  # the setpoint is not held: nothing to integrate
            self._integral += self.period * (
                k.integral * error - (applied - wanted) / k.tracking_time)
        uses_r = self.limits.r_range is not None
        return Command(delta, r, delta_saturated or at.off_table or capped,
                       r_saturated or ((at.off_table or capped) and uses_r),
                       off_table=at.off_table)
