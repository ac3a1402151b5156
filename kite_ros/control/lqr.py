"""``lqr``: gain-scheduled discrete LQR with integral action on the altitude error (no ROS).

- Design: at each wind of :data:`~kite_ros.control.schedule.WIND_GRID` the operating point is
  :func:`~kite_ros.control.schedule.trim` (the model inversion that also feeds forward the
  measured wind), the plant :func:`~kite_ros.control.schedule.linear_model` (kite, δ servo,
  r servo when r is a control, ∫(Q − setpoint) dt), discretised with a zero-order hold at the
  control period and solved by ``control.dlqr``; weights by Bryson's rule (:class:`LqrWeights`).
- Flight: u = u*(W0) − K(W0)·(z − z*(W0)), K and the operating point interpolated in the
  measured W0. z* includes the rates of the operating point, dz*/dW0 · dW0/dt (dW0/dt from
  successive anemometer readings): in a ramp the servos are asked to move with the trim
  instead of being held back. The integral stops while an actuator saturates (anti-windup).
- The tables (:class:`~kite_ros.control.schedule.GainSchedule`) start when the law is reset
  (the first measurement, if not before), and again for a new setpoint: the operating points
  are followed along W0 from the flight's own (θ, δ), so that a kite in the Hopf band stays on
  its branch of high pitch. Rows are designed when the wind first reaches them, so a
  setpoint change costs its tick two rows (about 50 ms of CPU), not the grid (0.4–0.65 s).
  Off the table the scheduling wind clamps to its edge, the command says so and the
  integral stops. The reference stays ``ENVELOPE_MARGIN`` below the top of the envelope, and a
  command that would trim the kite past the top is pulled back (``GainSchedule.protect``).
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
from kite_ros.control.schedule import (
    GainSchedule,
    OperatingPoint,
    WindTable,
    linear_model,
    state_names,
)
from kite_ros.model import KiteParams
from kite_ros.model.memo import memoized

__all__ = ["Lqr", "LqrWeights", "design_gain"]



@dataclass(frozen=True)
class LqrWeights:
    """Bryson scales: the deviation of each state (or command) worth one unit of cost.

    The altitude scale is a compromise measured with ``fly``: 0.25 m keeps the section-6 gust
    within 4 cm (0.02 m: 1.2 cm) and flies the Hopf band from 1° off in Γ (0.6 m of Q) with
    δ inside 60–77°; at 0.1 m that start drives δ into both stops and the kite diverges.

    Attributes
    ----------
    altitude
        Altitude error of Q (m); sets the weight of Γ.
    gamma_rate, theta, theta_rate
        rad/s, rad, rad/s.
    delta, delta_rate, r, r_rate
        Servo states about the trim (rad, rad/s, m, m/s).
    integral
        ∫(Q − setpoint) dt (m·s).
    delta_command, r_command
        Commands about the trim (rad, m).

    """

    altitude: float = 0.25
    gamma_rate: float = 0.02
    theta: float = math.radians(2.0)
    theta_rate: float = math.radians(80.0)
    delta: float = math.radians(10.0)
    delta_rate: float = math.radians(60.0)
    r: float = 0.2
    r_rate: float = 0.5
    integral: float = 0.625
    delta_command: float = math.radians(3.5)
    r_command: float = 0.1


@memoized(maxsize=4096)
def design_gain(params: KiteParams, point: OperatingPoint, limits: ActuatorLimits,
                period: float, weights: LqrWeights = LqrWeights()) -> np.ndarray:
    """The discrete LQR gain K (inputs × states of :func:`state_names`) about ``point``."""
    import control  # python-control (and the matplotlib it imports): ~1.5 s, paid only here

    a, b = linear_model(params, point, limits)
    plant = control.c2d(control.ss(a, b, np.eye(a.shape[0]), 0.0), period, method="zoh")
    scale = {
        "gamma": weights.altitude / (params.l * math.cos(point.gamma)),
        "gamma_rate": weights.gamma_rate, "theta": weights.theta,
        "theta_rate": weights.theta_rate, "delta": weights.delta,
        "delta_rate": weights.delta_rate, "r": weights.r, "r_rate": weights.r_rate,
        "altitude_error_integral": weights.integral,
    }
    q = np.diag([scale[name] ** -2.0 for name in state_names(limits)])
    commands = [weights.delta_command] + ([weights.r_command] if limits.r_range else [])
    r = np.diag(np.array(commands) ** -2.0)
    gain, _, _ = control.dlqr(plant.A, plant.B, q, r)
    gain = np.array(gain)
    gain.flags.writeable = False  # memoized: every caller gets this same array
    return gain


class Lqr:
    """Gain-scheduled LQR on (Γ, Γ̇, θ, θ̇, δ, δ̇, [r, ṙ,] ∫e); see the module docstring."""

    def __init__(self, params: KiteParams, limits: ActuatorLimits, setpoint: float,
                 period: float, weights: LqrWeights = LqrWeights()) -> None:
        check_period(period)
        self.params = params
        self.limits = limits
        self.period = period
        self.weights = weights
        check_setpoint(params, setpoint)
        self.setpoint = setpoint
        #: Per wind: the operating point, then K row by row.
        self.schedule = GainSchedule(
            params, limits,
            lambda point: design_gain(params, point, limits, period, weights).ravel())
        self._integral = 0.0
        self._wind = math.nan

    @property
    def table(self) -> WindTable | None:
        """The schedule's table for the current flight and setpoint (``None`` before reset)."""
        return self.schedule.table

    def reset(self, measurement: Measurement) -> None:
        """Clear the integral of the altitude error; the tables follow this flight."""
        self._integral = 0.0
        self._wind = measurement.wind
        self.schedule.reset(measurement, self.setpoint)

    def update(self, measurement: Measurement) -> Command:
        """The scheduled state feedback at the measured wind (clamped to the table, flagged)."""
        if self.schedule.stale(self.setpoint):
            self.reset(measurement)
        m = measurement
        at = self.schedule.at(m)
        wind_rate = (m.wind - self._wind) / self.period
        self._wind = m.wind
        delta_ref, r_ref, gamma_ref, theta_ref = at.point
        delta_rate_ref, r_rate_ref, _, theta_rate_ref = at.rate * wind_rate
        uses_r = self.limits.r_range is not None
        deviation = [m.gamma - gamma_ref, m.gamma_rate, m.theta - theta_ref,
                     m.theta_rate - theta_rate_ref, m.delta - delta_ref,
                     m.delta_rate - delta_rate_ref]
        if uses_r:
            deviation += [m.r - r_ref, m.r_rate - r_rate_ref]
        deviation.append(self._integral)
        gain = at.extra.reshape(2 if uses_r else 1, len(deviation))
        u = -gain @ np.array(deviation)
        # A trim already on a stop is a saturation too: the setpoint needs more than the range.
        # Off the table no bridle in the ranges holds the setpoint at this wind.
        delta, delta_saturated = clamp(delta_ref + float(u[0]), self.limits.delta_range,
                                       at.delta_saturated)
        delta_saturated = delta_saturated or at.off_table
        r, r_saturated = m.r, False
        if self.limits.r_range is not None:
            r, r_saturated = clamp(r_ref + float(u[1]), self.limits.r_range, at.r_saturated)
            r_saturated = r_saturated or at.off_table
        delta, r, capped = self.schedule.protect(m.wind, at, delta, r)
        delta_saturated = delta_saturated or capped
        r_saturated = r_saturated or (capped and uses_r)
        error = m.altitude_q - self.setpoint
        if not (delta_saturated or r_saturated):
            self._integral += error * self.period
        return Command(delta, r, delta_saturated, r_saturated, off_table=at.off_table)
