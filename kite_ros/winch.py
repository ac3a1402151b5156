"""The ground winch: a drum and its motor that reel the main line in and out.

No ROS here; :class:`~kite_ros.simulation.KiteSimulation` steps a :class:`Winch` beside the
bridle motors, and the simulator node is a shell over it.

Model
-----
- The line length l (m) is the drum's position, l̇ its reel-out speed (m/s, positive paying line
  out). The drive is a speed-controlled motor on the drum: the same second-order servo as the
  bridle motors (:class:`~kite_ros.actuator.Servo`), with a speed limit |l̇| ≤ v_max, an
  acceleration limit |l̈| ≤ a_max and end stops l_min ≤ l ≤ l_max that it brakes before.
  The winch is stiff: its motion is imposed on the kite (the rheonomic l(t) of the model), as a
  speed-controlled winch with a strong drive is in KiteModels.jl / WinchModels.jl.
- Its load is the line tension T (N) that the model computes at the winch's own l, l̇, l̈. The
  drum torque the motor must supply is τ = R·T + (J/R)·l̈ (drum radius R, inertia J at the drum,
  reel-out positive); past ``max_torque`` the drive is ``overloaded`` (reported: a real drive
  would slip or trip, the model keeps the imposed motion).
- Reel-out power P = T·l̇ (W): positive reeling out (the kite drives the winch: a pumping
  generator's output), negative reeling in (the motor works). A negative T is a slack line:
  the model's rigid line would push, a real line goes slack.

Defaults (SI)
-------------
- :data:`HAND_WINCH` (also ``WinchParams()``): a kite flier's hand reel. A 0.2 m diameter reel
  wound at 1.5 turns/s gives 1 m/s; a person lets line out faster than winds it (we use one
  limit, 1 m/s) and reacts in about a second (ω_n = 3 rad/s, ζ = 1); 2 m/s² is an arm's quick
  start. 10–150 m: a hobby reel holds 150 m of line, the last 10 m are kept. R = 0.1 m,
  J = 0.01 kg·m² (a 0.5 kg plastic reel), 10 N·m: a hand holds about 100 N on the reel.
- :data:`SMALL_GENERATOR`: a small pumping ground station scaled to this 0.3 kg kite from the
  settings users of WinchModels.jl know (there: 4000 N rated force, 8 m/s reel speed, a
  geared drum); here a 50 mm drum on a geared 200 W motor: 4 m/s, 10 m/s², ω_n = 8 rad/s,
  ζ = 0.9, 20–200 m, J = 0.002 kg·m², 5 N·m (100 N at the drum, 3× this kite's 30 N pull at
  10 m/s).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

from kite_ros.actuator import Servo, ServoParams
from kite_ros.parameter_fields import parameter

__all__ = ["HAND_WINCH", "SMALL_GENERATOR", "Winch", "WinchLoad", "WinchParams"]


@dataclass(frozen=True)
class WinchParams(ServoParams):
    """The ground winch (SI units: m, m/s, m/s², kg·m², N·m); l_min < l_max its end stops.

    Attributes (besides the servo's)
    --------------------------------
    l_min, l_max
        Shortest and longest line the drum allows (m).
    drum_radius
        Drum radius R (m).
    inertia
        Rotating inertia J of drum and motor at the drum (kg·m²).
    max_torque
        Largest drum torque the drive gives (N·m); past it the winch is overloaded.

    """

    quantity: ClassVar[str] = "line length"

    natural_frequency: float = parameter(
        3.0, "winch_natural_frequency", "winch servo natural frequency", "rad/s",
        (0.01, 10000.0))
    damping: float = parameter(1.0, "winch_damping", "winch servo damping ratio", "",
                               (0.01, 100.0))
    rate_limit: float = parameter(1.0, "winch_rate_limit", "winch reel speed limit", "m/s",
                                  (1.0e-4, 1.0e3))
    accel_limit: float = parameter(2.0, "winch_accel_limit", "winch acceleration limit",
                                   "m/s^2", (1.0e-4, 1.0e5))
    l_min: float = parameter(10.0, "l_min", "winch shortest line", "m", (0.01, 1.0e4))
    l_max: float = parameter(150.0, "l_max", "winch longest line", "m", (0.01, 1.0e4))
    drum_radius: float = parameter(0.1, "winch_drum_radius", "winch drum radius", "m",
                                   (1.0e-3, 10.0))
    inertia: float = parameter(0.01, "winch_inertia", "winch drum and motor inertia at the drum",
                               "kg m^2", (1.0e-6, 1.0e4))
    max_torque: float = parameter(10.0, "winch_max_torque", "winch drive's largest torque",
                                  "N m", (1.0e-3, 1.0e6))

    def __post_init__(self) -> None:
        super().__post_init__()
        if not self.l_min < self.l_max:
            raise ValueError(f"the winch range must satisfy 0 < l_min < l_max, got "
                             f"[{self.l_min:g}, {self.l_max:g}] m")

    @property
    def range(self) -> tuple[float, float]:
        """(l_min, l_max) in m."""
        return self.l_min, self.l_max


#: A kite flier's hand reel (see the module docstring).
HAND_WINCH = WinchParams()

#: A small pumping generator for this kite (see the module docstring).
SMALL_GENERATOR = WinchParams(natural_frequency=8.0, damping=0.9, rate_limit=4.0,
                              accel_limit=10.0, l_min=20.0, l_max=200.0, drum_radius=0.025,
                              inertia=0.002, max_torque=5.0)


@dataclass(frozen=True)
class WinchLoad:
    """What the line does to the winch at one instant.

    Attributes
    ----------
    tension
        Line tension T (N); negative: the line is slack.
    power
        Reel-out power T·l̇ (W); positive when the kite drives the winch.
    torque
        Drum torque the drive supplies, R·T + (J/R)·l̈ (N·m).
    slack, overloaded
        T < 0; |torque| above the drive's ``max_torque``.

    """

    tension: float
    power: float
    torque: float
    slack: bool
    overloaded: bool


class Winch(Servo):
    """The winch in time: line length, reel speed and command; advances by physics steps.

    ``position`` is l (m), ``rate`` l̇ (m/s); :meth:`advance` gives (l, l̇, l̈) at the start,
    middle and end of a step, as the bridle servos do.
    """

    params: WinchParams

    def __init__(self, params: WinchParams, length: float) -> None:
        if not params.l_min <= length <= params.l_max:
            raise ValueError(f"the line length {length:g} m is outside the winch's range "
                             f"[{params.l_min:g}, {params.l_max:g}] m")
        super().__init__(params, length)

    def load(self, tension: float, accel: float) -> WinchLoad:
        """The load of a line tension ``tension`` (N) at reel acceleration ``accel`` (m/s²)."""
        p = self.params
        torque = p.drum_radius * tension + p.inertia / p.drum_radius * accel
        return WinchLoad(tension=tension, power=tension * self.rate, torque=torque,
                         slack=tension < 0.0, overloaded=abs(torque) > p.max_torque)
