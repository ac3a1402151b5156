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
- The tables are computed when the law is reset (the first measurement, if not before), and
  again for a new setpoint: the operating points are followed along W0 from the flight's own
  (θ, δ), so that a kite in the Hopf band stays on its branch of high pitch.
- SI units and radians.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import control
import numpy as np

from kite_ros.control.law import ActuatorLimits, Command, Measurement, check_period, check_setpoint
from kite_ros.control.schedule import (
    WIND_GRID,
    OperatingPoint,
    WindTable,
    linear_model,
    state_names,
    trim,
)
from kite_ros.model import KiteParams

__all__ = ["Lqr", "LqrWeights", "design_gain"]

_SATURATION_TOL = 1e-9  # rad or m: a command on a stop to rounding error has not saturated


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
    theta_rate: float = math.radians(20.0)
    delta: float = math.radians(10.0)
    delta_rate: float = math.radians(60.0)
    r: float = 0.2
    r_rate: float = 0.5
    integral: float = 0.625
    delta_command: float = math.radians(5.0)
    r_command: float = 0.1


def design_gain(params: KiteParams, point: OperatingPoint, limits: ActuatorLimits,
                period: float, weights: LqrWeights = LqrWeights()) -> np.ndarray:
    """The discrete LQR gain K (inputs × states of :func:`state_names`) about ``point``."""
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
    return np.asarray(gain)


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
        self.table: WindTable | None = None
        self._table_setpoint = math.nan
        self._integral = 0.0
        self._wind = math.nan

    def build_table(self, measurement: Measurement) -> WindTable:
        """Per wind: (δ*, r*, Γ*, θ*, δ saturated, r saturated, K…), from this flight."""
        m = measurement

        def row(wind: float, previous: np.ndarray | None) -> np.ndarray:
            near = (m.theta, m.delta) if previous is None else (previous[3], previous[0])
            point = trim(self.params, self.setpoint, wind, self.limits, near=near)
            gain = design_gain(self.params, point, self.limits, self.period, self.weights)
            head = [point.delta, point.r, point.gamma, point.theta,
                    float(point.delta_saturated), float(point.r_saturated)]
            return np.concatenate([head, gain.ravel()])

        return WindTable(WIND_GRID, m.wind, row)

    def reset(self, measurement: Measurement) -> None:
        """Clear the integral of the altitude error; the tables follow this flight."""
        self._integral = 0.0
        self._wind = measurement.wind
        self.table = self.build_table(measurement)
        self._table_setpoint = self.setpoint

    def update(self, measurement: Measurement) -> Command:
        """The scheduled state feedback at the measured wind; ``ValueError`` off the table."""
        if self.table is None or self._table_setpoint != self.setpoint:
            self.reset(measurement)
        assert self.table is not None
        m = measurement
        row, slope = self.table.at(m.wind)
        wind_rate = (m.wind - self._wind) / self.period
        self._wind = m.wind
        delta_ref, r_ref, gamma_ref, theta_ref = row[:4]
        delta_rate_ref, r_rate_ref, _, theta_rate_ref = slope[:4] * wind_rate
        uses_r = self.limits.r_range is not None
        deviation = [m.gamma - gamma_ref, m.gamma_rate, m.theta - theta_ref,
                     m.theta_rate - theta_rate_ref, m.delta - delta_ref,
                     m.delta_rate - delta_rate_ref]
        if uses_r:
            deviation += [m.r - r_ref, m.r_rate - r_rate_ref]
        deviation.append(self._integral)
        gain = row[6:].reshape(2 if uses_r else 1, len(deviation))
        u = -gain @ np.array(deviation)
        lo, hi = self.limits.delta_range
        want_delta = delta_ref + float(u[0])
        delta = min(max(want_delta, lo), hi)
        delta_saturated = abs(delta - want_delta) > _SATURATION_TOL
        # A trim already on a stop is a saturation too: the setpoint needs more than the range.
        delta_saturated = delta_saturated or (row[4] > 0.5 and delta in (lo, hi))
        r, r_saturated = m.r, False
        if self.limits.r_range is not None:
            r_lo, r_hi = self.limits.r_range
            want_r = r_ref + float(u[1])
            r = min(max(want_r, r_lo), r_hi)
            r_saturated = (abs(r - want_r) > _SATURATION_TOL
                           or (row[5] > 0.5 and r in (r_lo, r_hi)))
        error = m.altitude_q - self.setpoint
        if not (delta_saturated or r_saturated):
            self._integral += error * self.period
        return Command(delta, r, delta_saturated, r_saturated)
