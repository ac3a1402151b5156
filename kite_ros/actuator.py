"""The bridle motors: onboard servos that move δ and r towards the controller's commands.

No ROS here; the simulator is a shell over :class:`BridleMotor` (δ) and a :class:`Servo` on
:class:`ReelParams` (r). One servo step, :func:`servo_samples`, serves them, the ground winch
and the batch flights (on arrays, or compiled); only the parameters differ.

Model
-----
A second-order servo, ü = ω_n² (u_ref − u) − 2 ζ ω_n u̇, with u the position (δ in rad, r in m)
and u_ref the command clamped to the servo's range, and three limits of a real motor: its
acceleration (torque) |ü| ≤ a_max, its speed |u̇| ≤ v_max, and its end stops u_min ≤ u ≤ u_max.

The motor driver is digital: over one physics step of length dt it holds the acceleration
constant (a zero-order hold on torque). Within the step u is then an exact parabola, so u, u̇ and
ü at the start, middle and end of the step — the three instants RK4 evaluates the rheonomic
terms at — are consistent with each other, and the limits can be enforced exactly:

1. the servo's acceleration is clamped to ±a_max;
2. then to what keeps the end-of-step speed within ±v_max;
3. then to what keeps the motor able to stop before either end stop, in whole steps of held
   acceleration no larger than a_max (see :func:`_stoppable_accel`), a condition solved in
   closed form. Braking always satisfies it once it holds, so the motor never hits an end stop
   and u never leaves its range; it comes to rest on a stop with a last step of gentle braking.

The range wins over the speed limit when they conflict (that needs a state outside the limits,
e.g. an initial state the node was given).

Defaults
--------
- δ (:class:`MotorParams`): a hobby-class servo on the bridle arm, 25 rad/s, 60°/s, 20–80°.
- r (:class:`ReelParams`): a small geared reel on the front bridle leg ("winch" is kept for the
  ground winch of the main line). A 25 mm drum at about 380 rpm reels 0.5 m/s; ω_n = 15 rad/s
  (slower than δ's servo: a reel and its line carry more inertia), ζ = 0.9 like δ; 5 m/s²
  reaches full speed in 0.1 s. The range 0.7–1.3 m is ±30 % of the Table 1 bridle: it moves the
  holdable wind by about ±0.5 m/s at the section-6 setpoint (see the README), and keeps Q well
  away from the plate.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Any, ClassVar

import numpy as np

from kite_ros.model import Bridle
from kite_ros.model.scalar_math import traced_kernel
from kite_ros.parameter_fields import parameter

__all__ = [
    "BridleMotor",
    "MotorParams",
    "MotorState",
    "ReelParams",
    "Servo",
    "ServoParams",
    "bridle_samples",
    "servo_samples",
]

#: Largest ω_n·dt accepted: the zero-order-hold servo is then within a few per cent of the
#: continuous one and far from its discrete stability limit (ω_n·dt ≈ 2 at ζ = 1).
MAX_STEP_BANDWIDTH = 0.5



#: Position, rate and acceleration of a servo at one instant (rad or m, per s, per s²).
Sample = tuple[float, float, float]


@dataclass(frozen=True)
class ServoParams:
    """Dynamics and limits of a bridle servo; a subclass names its range.

    Attributes
    ----------
    natural_frequency
        Servo natural frequency ω_n (rad/s).
    damping
        Servo damping ratio ζ (dimensionless).
    rate_limit
        Largest speed |u̇| (rad/s or m/s).
    accel_limit
        Largest acceleration |ü| (rad/s² or m/s²).

    """

    #: What the servo moves, for messages.
    quantity: ClassVar[str] = "position"

    natural_frequency: float
    damping: float
    rate_limit: float
    accel_limit: float

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise ValueError(f"{f.name} must be a number, got {value!r}")
            if not math.isfinite(value) or value <= 0:
                raise ValueError(f"{f.name} must be positive and finite, got {value}")

    @property
    def range(self) -> tuple[float, float]:
        """(min, max) end stops."""
        raise NotImplementedError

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

    def clamp(self, value: float) -> float:
        """``value`` clamped to the servo's range."""
        lo, hi = self.range
        return min(max(value, lo), hi)


@dataclass(frozen=True)
class MotorParams(ServoParams):
    """The bridle-angle motor (SI units, radians); δ_min, δ_max its end stops, 0 < min < max < π."""

    quantity: ClassVar[str] = "bridle angle"

    natural_frequency: float = parameter(
        25.0, "motor_natural_frequency", "bridle servo natural frequency", "rad/s",
        (0.1, 10000.0))
    damping: float = parameter(0.9, "motor_damping", "bridle servo damping ratio", "",
                               (0.01, 100.0))
    rate_limit: float = parameter(
        math.radians(60.0), "motor_rate_limit_deg_s", "bridle motor speed limit", "deg/s",
        (0.01, 1.0e5), degrees=True)
    accel_limit: float = parameter(
        math.radians(1800.0), "motor_accel_limit_deg_s2", "bridle motor acceleration limit",
        "deg/s^2", (0.01, 1.0e7), degrees=True)
    delta_min: float = parameter(math.radians(20.0), "delta_min_deg",
                                 "bridle motor lower end stop", "deg", (1.0, 179.0),
                                 degrees=True)
    delta_max: float = parameter(math.radians(80.0), "delta_max_deg",
                                 "bridle motor upper end stop", "deg", (1.0, 179.0),
                                 degrees=True)

    def __post_init__(self) -> None:
        super().__post_init__()
        if not self.delta_min < self.delta_max < math.pi:
            raise ValueError(
                f"the motor range must satisfy 0 < delta_min < delta_max < 180°, got "
                f"[{math.degrees(self.delta_min):g}°, {math.degrees(self.delta_max):g}°]"
            )

    @property
    def range(self) -> tuple[float, float]:
        """(δ_min, δ_max) in rad."""
        return self.delta_min, self.delta_max


@dataclass(frozen=True)
class ReelParams(ServoParams):
    """The bridle-length reel (SI units: m, m/s, m/s²); r_min < r_max its end stops."""

    quantity: ClassVar[str] = "bridle length"

    natural_frequency: float = parameter(
        15.0, "reel_natural_frequency", "reel servo natural frequency", "rad/s", (0.1, 10000.0))
    damping: float = parameter(0.9, "reel_damping", "reel servo damping ratio", "",
                               (0.01, 100.0))
    rate_limit: float = parameter(0.5, "reel_rate_limit", "reel speed limit", "m/s",
                                  (1.0e-4, 1.0e3))
    accel_limit: float = parameter(5.0, "reel_accel_limit", "reel acceleration limit",
                                   "m/s^2", (1.0e-4, 1.0e5))
    r_min: float = parameter(0.7, "r_min", "reel lower end stop (bridle length)", "m",
                             (0.01, 100.0))
    r_max: float = parameter(1.3, "r_max", "reel upper end stop (bridle length)", "m",
                             (0.01, 100.0))

    def __post_init__(self) -> None:
        super().__post_init__()
        if not self.r_min < self.r_max:
            raise ValueError(f"the reel range must satisfy 0 < r_min < r_max, got "
                             f"[{self.r_min:g}, {self.r_max:g}] m")

    @property
    def range(self) -> tuple[float, float]:
        """(r_min, r_max) in m."""
        return self.r_min, self.r_max


@dataclass(frozen=True)
class MotorState:
    """Bridle angle δ (rad) and its rate δ̇ (rad/s)."""

    delta: float
    rate: float = 0.0


class Servo:
    """A servo in time: holds its position, speed and last command, advances by physics steps.

    Parameters
    ----------
    params
        The servo.
    position
        Initial position (rad or m), at rest; it is also the initial command.

    """

    def __init__(self, params: ServoParams, position: float) -> None:
        if not math.isfinite(position):
            raise ValueError(f"initial {params.quantity} must be finite, got {position}")
        self.params = params
        self.position = float(position)
        self.rate = 0.0
        self.command = float(position)

    @property
    def params(self) -> ServoParams:
        """The servo's dynamics and limits; a new value takes effect at the next step."""
        return self._params

    @params.setter
    def params(self, params: ServoParams) -> None:
        self._params = params
        self._step = _servo_step(params)

    def set_command(self, value: float) -> None:
        """Set the commanded position; a value outside the range is clamped to it."""
        if not math.isfinite(value):
            raise ValueError(f"{self.params.quantity} command must be finite, got {value}")
        self.command = float(value)

    def advance(self, dt: float) -> tuple[Sample, Sample, Sample]:
        """Advance by ``dt`` (s); (position, rate, acceleration) at the start, middle and end."""
        p0, v0, a0, p1, v1, a1, p2, v2, a2 = self._step(self.position, self.rate, self.command,
                                                        dt)
        self.position, self.rate = p2, v2
        return (p0, v0, a0), (p1, v1, a1), (p2, v2, a2)


class BridleMotor(Servo):
    """The bridle-angle servo, with δ's names: ``state`` and :meth:`step`."""

    def __init__(self, params: MotorParams, delta: float) -> None:
        super().__init__(params, delta)

    @property
    def state(self) -> MotorState:
        """Bridle angle (rad) and rate (rad/s) now."""
        return MotorState(self.position, self.rate)

    def step(self, dt: float, r: float) -> tuple[Bridle, Bridle, Bridle]:
        """Advance the motor by ``dt`` (s); the bridle (length ``r``, m) at start, middle, end.

        The three :class:`~kite_ros.model.Bridle` values are what
        :func:`kite_ros.model.rk4_step` takes as ``bridles``.
        """
        fixed = (r, 0.0, 0.0)
        return bridle_samples(self.advance(dt), (fixed, fixed, fixed))


def bridle_samples(
    delta: tuple[Sample, Sample, Sample], r: tuple[Sample, Sample, Sample],
    line: tuple[Sample, Sample, Sample] | None = None,
) -> tuple[Bridle, Bridle, Bridle]:
    """The three :class:`~kite_ros.model.Bridle` values of one step from δ's and r's samples.

    ``line``: the winch's (l, l̇, l̈) samples, or ``None`` for the fixed line of ``params.l``.
    """
    # Written out, through tuple.__new__: the generator and Bridle's keyword-default __new__
    # were a third of a servo step.
    (d0, d1, d2), (q0, q1, q2) = delta, r
    w0, w1, w2 = ((None, 0.0, 0.0),) * 3 if line is None else line
    new = tuple.__new__
    return (new(Bridle, (d0[0], q0[0], d0[1], d0[2], q0[1], q0[2], w0[0], w0[1], w0[2])),
            new(Bridle, (d1[0], q1[0], d1[1], d1[2], q1[1], q1[2], w1[0], w1[1], w1[2])),
            new(Bridle, (d2[0], q2[0], d2[1], d2[2], q2[1], q2[2], w2[0], w2[1], w2[2])))


def servo_samples(params: Any, position: Any, rate: Any, command: Any, dt: Any,
                  xp: Any = np) -> tuple[tuple[Any, Any, Any], ...]:
    """A servo's (position, rate, acceleration) at the start, middle and end of a step ``dt``.

    The servo's one step (the module docstring's limits 1–3), the acceleration held over the
    step: on floats (``xp=SCALAR``; :class:`Servo` runs it traced into straight-line code),
    on arrays of N servos (``xp=numpy``, the batch flights) or traced for the compiled
    kernel (:mod:`kite_ros.compiled`). ``params``: a :class:`ServoParams`.
    """
    lo, hi = params.range
    omega = params.natural_frequency
    command = xp.minimum(xp.maximum(command, lo), hi)
    accel = omega * omega * (command - position) - 2.0 * params.damping * omega * rate
    accel = xp.minimum(xp.maximum(accel, -params.accel_limit), params.accel_limit)
    accel = xp.minimum(xp.maximum(accel, (-params.rate_limit - rate) / dt),
                       (params.rate_limit - rate) / dt)
    upper = _stoppable_accel(hi - position, rate, dt, params.accel_limit, xp)
    lower = -_stoppable_accel(position - lo, -rate, dt, params.accel_limit, xp)
    # Bounds that cross (only by rounding, on a range a few floats wide: exactly, stopping
    # within the step, a = -v/dt, keeps both stops' invariants): split the difference.
    accel = xp.where(lower > upper, 0.5 * (lower + upper),
                     xp.minimum(xp.maximum(accel, lower), upper))

    def at(s: Any) -> tuple[Any, Any, Any]:
        return position + rate * s + 0.5 * accel * s * s, rate + accel * s, accel

    return at(0.0), at(0.5 * dt), at(dt)


def _servo_step(params: ServoParams) -> Any:
    """:func:`servo_samples` of ``params`` traced into a function of floats.

    (position, rate, command, dt) → the three samples' nine values: the operations of
    ``xp=SCALAR`` in the same order, without its calls and look-ups.
    """
    def build(symbol: Any, xp: Any) -> tuple[Any, ...]:
        samples = servo_samples(params, symbol("position"), symbol("rate"), symbol("command"),
                                symbol("dt"), xp)
        return tuple(value for sample in samples for value in sample)

    return traced_kernel(("servo_samples", params), servo_samples,
                         ("position", "rate", "command", "dt"), build)


def _stoppable_accel(room: Any, rate: Any, dt: Any, a_max: Any, xp: Any) -> Any:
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
    qa = dt * dt / (2.0 * a_max)
    qb = dt * dt + rate * dt / a_max
    qc = 1.5 * rate * dt + rate * rate / (2.0 * a_max) - room
    # (dt²/2a) a² + (dt² + v dt/a) a + (3 v dt/2 + v²/2a − room) = 0, larger root.
    root = (-qb + xp.sqrt(xp.maximum(qb * qb - 4.0 * qa * qc, 0.0))) / (2.0 * qa)
    return xp.where(0.5 * rate * dt > room, xp.maximum(-rate / dt, -a_max),
                    xp.maximum(root, -a_max))
