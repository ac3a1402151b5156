"""The control-law protocol: what a law is built from, what it reads, what it commands.

- A law is built from the kite's :class:`~kite_ros.model.KiteParams`, the
  :class:`ActuatorLimits` and a setpoint (the altitude of Q, l·sin Γ, in m), and is told its
  control period.
- Each period it takes a :class:`Measurement` (what onboard and ground sensors give) and returns a
  :class:`Command` for the motors, with a saturation flag for each actuator. ``reset`` starts
  it afresh (integrators, held commands) from a measurement, before the first period; a law
  that was never reset resets itself on its first ``update``.
- The law never imports ROS: the same object runs in :func:`kite_ros.control.fly`, in an
  ensemble worker and in the controller node.
- :func:`make_law` builds a law from a name in :data:`kite_ros.control.LAWS` or from an import
  path ``package.module:Class`` (a user's own law), with the law's own settings by name
  (``settings``: a built-in law's :func:`settings_from` its settings dataclass, such as
  ``PidGains`` or ``NmpcParams``; a user's law takes them as its factory's ``settings``).
"""

from __future__ import annotations

import dataclasses
import difflib
import importlib
import inspect
import math
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Protocol, TypeVar, runtime_checkable

from kite_ros.actuator import MotorParams, ReelParams, ServoParams
from kite_ros.model import KiteParams
from kite_ros.winch import WinchParams

__all__ = ["SATURATION_TOL", "ActuatorLimits", "Command", "ControlLaw", "LawFactory",
           "Measurement", "TimedLaw", "check_period", "check_setpoint", "clamp", "make_law",
           "settings_from"]

S = TypeVar("S")

#: How far a command may be moved onto a stop and still not count as saturated (rad or m):
#: rounding error, not the range, put it there.
SATURATION_TOL = 1e-9


def clamp(want: float, bounds: tuple[float, float],
          trim_saturated: bool = False) -> tuple[float, bool]:
    """``want`` held to ``bounds`` (min, max), and whether the range limited it.

    Saturated: moved by more than :data:`SATURATION_TOL`, or left on a stop where the trim it
    is measured from is itself saturated (``trim_saturated``: the setpoint needs more than the
    range).
    """
    lo, hi = bounds
    held = min(max(want, lo), hi)
    return held, abs(held - want) > SATURATION_TOL or (trim_saturated and held in (lo, hi))


@dataclass(frozen=True)
class ActuatorLimits:
    """Ranges the motors can reach; a law clamps its commands to them.

    Attributes
    ----------
    delta_range
        (min, max) bridle angle δ (rad), 0 < min < max < π.
    r_range
        (min, max) bridle length r (m), or ``None``: r is not a control and stays at the value
        measured.
    delta_servo, r_servo
        The motors' dynamics (natural frequency, damping, speed and acceleration limits) that a
        model-based law designs with; their own end stops are ignored, the ranges above rule.
    l_range
        (min, max) main line length l (m) the ground winch reaches, or ``None``: the law does
        not command the winch (``Command.line_length`` stays None).
    l_servo
        The winch's dynamics, as ``delta_servo``.

    """

    delta_range: tuple[float, float]
    r_range: tuple[float, float] | None = None
    delta_servo: ServoParams = field(default_factory=MotorParams)
    r_servo: ServoParams = field(default_factory=ReelParams)
    l_range: tuple[float, float] | None = None
    l_servo: ServoParams = field(default_factory=WinchParams)

    def __post_init__(self) -> None:
        lo, hi = self.delta_range
        if not (math.isfinite(lo) and math.isfinite(hi) and 0.0 < lo < hi < math.pi):
            raise ValueError(f"delta_range must satisfy 0 < min < max < π rad, got "
                             f"{self.delta_range}")
        if self.r_range is not None:
            r_lo, r_hi = self.r_range
            if not (math.isfinite(r_lo) and math.isfinite(r_hi) and 0.0 < r_lo < r_hi):
                raise ValueError(f"r_range must satisfy 0 < min < max (m), got {self.r_range}")
        if self.l_range is not None:
            l_lo, l_hi = self.l_range
            if not (math.isfinite(l_lo) and math.isfinite(l_hi) and 0.0 < l_lo < l_hi):
                raise ValueError(f"l_range must satisfy 0 < min < max (m), got {self.l_range}")


@dataclass(frozen=True)
class Measurement:
    """What the sensors give the law at one control instant (SI units, radians).

    Attributes
    ----------
    t
        Time (s).
    wind
        Wind speed W0 from the onboard anemometer (m/s).
    gamma, gamma_rate
        Line angle Γ and its rate (rad, rad/s), from the line-angle sensor.
    theta, theta_rate
        Pitch θ and its rate (rad, rad/s), from the IMU.
    delta
        Bridle angle δ the motor applies (rad).
    r
        Bridle length r the motor applies (m).
    altitude_q
        Altitude of the confluence point Q, l·sin Γ (m).
    delta_rate, r_rate
        The motors' speeds (rad/s, m/s), from their encoders (``joint_states`` velocities).
    line_length, line_rate
        Main line length l (m) and reel-out speed (m/s) from the winch's encoder; ``None`` when
        there is no winch (the line is the kite's ``params.l``).

    """

    t: float
    wind: float
    gamma: float
    gamma_rate: float
    theta: float
    theta_rate: float
    delta: float
    r: float
    altitude_q: float
    delta_rate: float = 0.0
    r_rate: float = 0.0
    line_length: float | None = None
    line_rate: float = 0.0


@dataclass(frozen=True)
class Command:
    """What a law commands for one period.

    Attributes
    ----------
    delta
        Bridle angle for the motor (rad), within its range.
    r
        Bridle length for the motor (m), within its range (the measured r when r is not a
        control).
    delta_saturated, r_saturated
        Whether the law wanted more than that actuator's range gives.
    off_table
        Whether the law met a wind outside the winds that hold the setpoint: it flies the
        nearest edge's operating point (``nmpc``: below the lowest such wind). A scheduled law
        (outside the winds of its table) takes that edge's gains too and flags its actuators
        saturated (no bridle in the ranges holds the setpoint there).
    line_length
        Line length for the ground winch (m), within its range; ``None`` when the law does not
        command the winch (the winch then holds, or follows its own schedule).
    line_saturated
        Whether the law wanted a line outside the winch's range.

    """

    delta: float
    r: float
    delta_saturated: bool = False
    r_saturated: bool = False
    off_table: bool = False
    line_length: float | None = None
    line_saturated: bool = False

    @property
    def saturated(self) -> bool:
        """Whether any actuator is at a limit the law wanted to pass."""
        return self.delta_saturated or self.r_saturated or self.line_saturated


@runtime_checkable
class ControlLaw(Protocol):
    """A control law: built by a :class:`LawFactory`, stepped once per control period."""

    setpoint: float
    """Altitude of Q to hold (m); the node and ``fly`` may change it between periods."""

    def reset(self, measurement: Measurement) -> None:
        """Start afresh from ``measurement``: clear integrators, take the applied δ and r."""
        ...

    def update(self, measurement: Measurement) -> Command:
        """The command for the period that starts at ``measurement.t``.

        Raises ``ValueError`` when the law cannot answer (for example, a non-finite
        measurement, or a setpoint no wind holds); the caller then keeps the last command and
        says why. The built-in laws answer in any finite wind, flagging what they cannot hold.
        """
        ...


class LawFactory(Protocol):
    """How a law is built: a class (or function) called with these arguments."""

    def __call__(self, params: KiteParams, limits: ActuatorLimits, setpoint: float,
                 period: float) -> ControlLaw:
        """The law for kite ``params``, motors ``limits``, ``setpoint`` (m), ``period`` (s)."""
        ...


class TimedLaw:
    """``law`` with every ``update`` timed: wall clock (``times``) and process CPU (``cpu``), s."""

    def __init__(self, law: ControlLaw) -> None:
        self.law = law
        self.times: list[float] = []
        self.cpu: list[float] = []

    @property
    def setpoint(self) -> float:
        """The wrapped law's setpoint (m)."""
        return float(self.law.setpoint)

    @setpoint.setter
    def setpoint(self, value: float) -> None:
        self.law.setpoint = value

    def reset(self, measurement: Measurement) -> None:
        """Reset the wrapped law."""
        self.law.reset(measurement)

    def update(self, measurement: Measurement) -> Command:
        """The wrapped law's command, its wall and CPU time recorded."""
        start, cpu = time.perf_counter(), time.process_time()
        command = self.law.update(measurement)
        self.times.append(time.perf_counter() - start)
        self.cpu.append(time.process_time() - cpu)
        return command


def check_setpoint(params: KiteParams, setpoint: float) -> None:
    """``ValueError`` unless the altitude of Q ``setpoint`` (m) is within (0, l)."""
    if not (math.isfinite(setpoint) and 0.0 < setpoint < params.l):
        raise ValueError(f"setpoint must be within (0, l = {params.l:g}) m, got {setpoint}")


def check_period(period: float) -> None:
    """``ValueError`` unless the control ``period`` (s) is positive and finite."""
    if not (math.isfinite(period) and period > 0):
        raise ValueError(f"period must be positive and finite, got {period}")


def _typed(kind: type, name: str, value: Any, default: Any) -> Any:
    """``value`` as the type of the field ``name``'s ``default``; ``ValueError`` if it is not."""
    if isinstance(default, bool):
        if isinstance(value, bool):
            return value
    elif isinstance(default, int):
        if isinstance(value, int) and not isinstance(value, bool):
            return value
    elif isinstance(default, float):
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            if not math.isfinite(value):
                raise ValueError(f"{kind.__name__}.{name} must be finite, got {value}")
            return float(value)
    elif isinstance(default, str):
        if isinstance(value, str):
            return value
    else:
        raise ValueError(f"{kind.__name__}.{name} cannot be set by name")
    wanted = {bool: "true or false", int: "an integer", float: "a number", str: "a string"}
    raise ValueError(f"{kind.__name__}.{name} takes {wanted[type(default)]} "
                     f"(default {default!r}), got {value!r}")


def settings_from(kind: type[S], settings: Mapping[str, Any]) -> S:
    """The settings dataclass ``kind`` with ``settings``' fields over its defaults.

    Each value must have the type of the field's default (an integer is taken for a float;
    floats must be finite). ``ValueError`` names an unknown field, with the closest one, or a
    value of the wrong type.
    """
    defaults = kind()
    names = [f.name for f in dataclasses.fields(kind)]  # type: ignore[arg-type]
    values = {}
    for name, value in settings.items():
        if name not in names:
            closest = difflib.get_close_matches(name, names, n=1, cutoff=0.0)
            raise ValueError(f"{kind.__name__} has no setting {name!r} (did you mean "
                             f"{closest[0]!r}? it has {', '.join(names)})")
        values[name] = _typed(kind, name, value, getattr(defaults, name))
    return dataclasses.replace(defaults, **values)  # type: ignore[type-var]


def make_law(spec: str, params: KiteParams, limits: ActuatorLimits, setpoint: float,
             period: float, laws: Mapping[str, LawFactory] | None = None,
             settings: Mapping[str, Any] | None = None) -> ControlLaw:
    """Build the law ``spec``: a name in ``laws`` or an import path ``package.module:Class``.

    ``laws`` defaults to :data:`kite_ros.control.LAWS`. ``settings``: the law's own settings
    by name, passed as its factory's ``settings`` keyword (empty or None: none passed, the
    law's defaults). Raises ``ValueError`` naming ``spec`` and what is wrong: an unknown name
    (with the known ones), a module or attribute that does not import, an object that is not a
    law, settings for a law that takes none, or a setting it refuses.
    """
    if laws is None:
        from kite_ros.control import LAWS  # the package's table, which imports this module

        laws = LAWS
    factory: Any  # a LawFactory, which may also take ``settings``
    if ":" in spec:
        module_name, _, attribute = spec.partition(":")
        try:
            factory = getattr(importlib.import_module(module_name), attribute)
        except ImportError as error:
            raise ValueError(f"control law {spec!r}: cannot import {module_name!r}: {error}") \
                from None
        except AttributeError:
            raise ValueError(f"control law {spec!r}: {module_name!r} has no {attribute!r}") \
                from None
    elif spec in laws:
        factory = laws[spec]
    else:
        raise ValueError(f"unknown control law {spec!r}: use one of {', '.join(sorted(laws))} "
                         f"or an import path package.module:Class")
    if not callable(factory):
        raise ValueError(f"control law {spec!r} is not a class or function")
    extra = {}
    if settings:
        try:
            signature = inspect.signature(factory)
        except ValueError:  # no signature to read (a builtin): let the call say
            signature = None
        if signature is not None and "settings" not in signature.parameters:
            raise ValueError(f"control law {spec!r} takes no settings (given "
                             f"{', '.join(settings)})")
        extra = {"settings": dict(settings)}
    try:
        law = factory(params, limits, setpoint, period, **extra)
    except (TypeError, ValueError) as error:
        raise ValueError(f"control law {spec!r} could not be built: {error}") from None
    if not isinstance(law, ControlLaw):
        raise ValueError(f"control law {spec!r} does not implement the ControlLaw protocol "
                         f"(a setpoint attribute, reset(measurement) and "
                         f"update(measurement) -> Command)")
    return law
