"""The bridle motor: the onboard electric servo that moves δ towards the controller's command.

No ROS here; the simulator node is a shell over :class:`BridleMotor`.

Model
-----
A second-order servo, δ̈ = ω_n² (δ_ref − δ) − 2 ζ ω_n δ̇, with δ_ref the command clamped to the
motor's range, and three limits of a real motor: its acceleration (torque) |δ̈| ≤ a_max, its speed
|δ̇| ≤ v_max, and its end stops δ_min ≤ δ ≤ δ_max.

The motor driver is digital: over one physics step of length dt it holds the acceleration
constant (a zero-order hold on torque). Within the step δ is then an exact parabola, so δ, δ̇ and
δ̈ at the start, middle and end of the step — the three instants RK4 evaluates the rheonomic
terms at — are consistent with each other, and the limits can be enforced exactly:

1. the servo's acceleration is clamped to ±a_max;
2. then to what keeps the end-of-step speed within ±v_max;
3. then to what keeps the motor able to stop before either end stop, in whole steps of held
   acceleration no larger than a_max (see :func:`_stoppable_accel`), a condition solved in
   closed form. Braking always satisfies it once it holds, so the motor never hits an end stop
   and δ never leaves its range; it comes to rest on a stop with a last step of gentle braking.

The range wins over the speed limit when they conflict (that needs a state outside the limits,
e.g. an initial state the node was given).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

from kite_ros.model import Bridle

__all__ = ["BridleMotor", "MotorParams", "MotorState"]

#: Largest ω_n·dt accepted: the zero-order-hold servo is then within a few per cent of the
#: continuous one and far from its discrete stability limit (ω_n·dt ≈ 2 at ζ = 1).
MAX_STEP_BANDWIDTH = 0.5


@dataclass(frozen=True)
class MotorParams:
    """Parameters of the bridle motor (SI units, radians).

    Attributes
    ----------
    natural_frequency
        Servo natural frequency ω_n (rad/s).
    damping
        Servo damping ratio ζ (dimensionless).
    rate_limit
        Largest speed |δ̇| (rad/s).
    accel_limit
        Largest acceleration |δ̈| (rad/s²).
    delta_min, delta_max
        End stops of δ (rad), 0 < min < max < π.

    """

    natural_frequency: float = 25.0
    damping: float = 0.9
    rate_limit: float = math.radians(60.0)
    accel_limit: float = math.radians(1800.0)
    delta_min: float = math.radians(20.0)
    delta_max: float = math.radians(80.0)

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise ValueError(f"{f.name} must be a number, got {value!r}")
            if not math.isfinite(value) or value <= 0:
                raise ValueError(f"{f.name} must be positive and finite, got {value}")
        if not self.delta_min < self.delta_max < math.pi:
            raise ValueError(
                f"the motor range must satisfy 0 < delta_min < delta_max < 180°, got "
                f"[{math.degrees(self.delta_min):g}°, {math.degrees(self.delta_max):g}°]"
            )

    def check_step(self, dt: float) -> None:
        """Raise ``ValueError`` if a physics step of ``dt`` (s) is too long for this servo."""
        if not (math.isfinite(dt) and dt > 0):
            raise ValueError(f"the physics step must be positive and finite, got {dt}")
        if self.natural_frequency * dt > MAX_STEP_BANDWIDTH:
            raise ValueError(
                f"natural_frequency·dt = {self.natural_frequency * dt:.3g} exceeds "
                f"{MAX_STEP_BANDWIDTH}: use a shorter physics step or a slower servo "
                f"(natural_frequency ≤ {MAX_STEP_BANDWIDTH / dt:.3g} rad/s at dt = {dt:g} s)"
            )

    def clamp(self, delta: float) -> float:
        """``delta`` (rad) clamped to the motor's range."""
        return min(max(delta, self.delta_min), self.delta_max)


@dataclass(frozen=True)
class MotorState:
    """Bridle angle δ (rad) and its rate δ̇ (rad/s)."""

    delta: float
    rate: float = 0.0


class BridleMotor:
    """The motor in time: holds its state and the last command, advances by physics steps.

    Parameters
    ----------
    params
        The motor.
    delta
        Initial bridle angle (rad), at rest; it is also the initial command.

    """

    def __init__(self, params: MotorParams, delta: float) -> None:
        if not math.isfinite(delta):
            raise ValueError(f"initial bridle angle must be finite, got {delta}")
        self.params = params
        self.state = MotorState(float(delta))
        self.command = float(delta)

    def set_command(self, delta: float) -> None:
        """Set the commanded δ (rad); a value outside the range is clamped to it."""
        if not math.isfinite(delta):
            raise ValueError(f"bridle angle command must be finite, got {delta}")
        self.command = float(delta)

    def acceleration(self, dt: float) -> float:
        """The acceleration (rad/s²) the motor holds over the next step of ``dt`` (s)."""
        p = self.params
        delta, rate = self.state.delta, self.state.rate
        omega = p.natural_frequency
        accel = omega * omega * (p.clamp(self.command) - delta) - 2.0 * p.damping * omega * rate
        accel = min(max(accel, -p.accel_limit), p.accel_limit)
        accel = min(max(accel, (-p.rate_limit - rate) / dt), (p.rate_limit - rate) / dt)
        upper = _stoppable_accel(p.delta_max - delta, rate, dt, p.accel_limit)
        lower = -_stoppable_accel(delta - p.delta_min, -rate, dt, p.accel_limit)
        if lower > upper:  # a range narrower than one braking distance: split the difference
            return 0.5 * (lower + upper)
        return min(max(accel, lower), upper)

    def step(self, dt: float, r: float) -> tuple[Bridle, Bridle, Bridle]:
        """Advance the motor by ``dt`` (s); the bridle (length ``r``, m) at start, middle, end.

        The three :class:`~kite_ros.model.Bridle` values are what
        :func:`kite_ros.model.rk4_step` takes as ``bridles``.
        """
        accel = self.acceleration(dt)
        delta, rate = self.state.delta, self.state.rate

        def at(s: float) -> Bridle:
            return Bridle(delta + rate * s + 0.5 * accel * s * s, r, rate + accel * s, accel)

        samples = (at(0.0), at(0.5 * dt), at(dt))
        end = samples[2]
        self.state = MotorState(end.delta, end.delta_rate)
        return samples


def _stoppable_accel(room: float, rate: float, dt: float, a_max: float) -> float:
    """Largest constant acceleration over ``dt`` that keeps the motor short of an end stop.

    ``room`` (rad) is the distance to the end stop ahead, ``rate`` (rad/s) the speed towards it.
    In whole steps of held acceleration a motor at speed v stops within
    D(v) = v²/(2 a_max) + v dt/2: braking at a_max, then a last step of a = −v'/dt that ends at
    rest. A state can stop if D(v) ≤ room, and braking keeps that true from step to step, so
    this is the invariant the motor keeps: after the step, at speed v1 = v + a dt, having moved
    d = v dt + a dt²/2, d + D(max(v1, 0)) ≤ room. With v1 ≥ 0 this is a quadratic in a,
    increasing; its larger root is the bound. A state that breaks the invariant (by rounding, on
    a stop) stops within the step, braking at a_max at most.
    """
    if 0.5 * rate * dt > room:
        return max(-rate / dt, -a_max)
    # (dt²/2a) a² + (dt² + v dt/a) a + (3 v dt/2 + v²/2a − room) = 0, larger root.
    qa = dt * dt / (2.0 * a_max)
    qb = dt * dt + rate * dt / a_max
    qc = 1.5 * rate * dt + rate * rate / (2.0 * a_max) - room
    root = (-qb + math.sqrt(max(qb * qb - 4.0 * qa * qc, 0.0))) / (2.0 * qa)
    return max(root, -a_max)
