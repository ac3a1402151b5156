"""Control laws for the kite, behind one protocol; no ROS here.

- :mod:`~kite_ros.control.law`: the :class:`ControlLaw` protocol, :class:`Measurement`,
  :class:`Command`, :class:`ActuatorLimits`, :func:`make_law` (a name or ``package.module:Class``);
- :mod:`~kite_ros.control.open_loop`: the paper's open-loop law of section 6;
- :mod:`~kite_ros.control.pid`: its feed-forward plus PID on the altitude of Q;
- :mod:`~kite_ros.control.lqr`: gain-scheduled discrete LQR with integral action;
- :mod:`~kite_ros.control.schedule`: trim (model inversion), linear models and tables over W0
  that ``pid`` and ``lqr`` share;
- :mod:`~kite_ros.control.winch_mode`: the winch mode of ``pid`` and ``lqr`` (the ground winch
  holds the altitude, the bridle shapes the transient);
- :mod:`~kite_ros.control.fly`: :func:`fly`, the closed loop on the simulated kite and motors;
- :data:`LAWS`: the laws by name; ``pid``, ``lqr`` and ``nmpc`` take their settings by name
  (:class:`PidGains`, :class:`LqrWeights`, ``NmpcParams``) through ``make_law``'s ``settings``.
"""

from collections.abc import Mapping
from functools import partial
from typing import Any

from kite_ros.control.fly import PHYSICS_DT, Flight, FlightEvent, closed_loop, fly, true_measurement
from kite_ros.control.law import (
    ActuatorLimits,
    Command,
    ControlLaw,
    LawFactory,
    Measurement,
    TimedLaw,
    make_law,
    settings_from,
)
from kite_ros.control.lqr import Lqr, LqrWeights
from kite_ros.control.open_loop import (
    DELTA_SEARCH,
    BridleCommand,
    OpenLoop,
    open_loop_delta,
    open_loop_schedule,
)
from kite_ros.control.pid import Pid, PidGains
from kite_ros.control.winch_mode import WinchMode, winch_capable
from kite_ros.model import KiteParams


def _pid(params: KiteParams, limits: ActuatorLimits, setpoint: float, period: float,
        settings: Mapping[str, Any] | None = None) -> ControlLaw:
    """:class:`Pid` with :class:`PidGains` ``settings`` (its winch mode with a winch range)."""
    gains = settings_from(PidGains, settings or {})
    return winch_capable(partial(Pid, gains=gains))(params, limits, setpoint, period)


def _lqr(params: KiteParams, limits: ActuatorLimits, setpoint: float, period: float,
        settings: Mapping[str, Any] | None = None) -> ControlLaw:
    """:class:`Lqr` with :class:`LqrWeights` ``settings`` (its winch mode with a winch range)."""
    weights = settings_from(LqrWeights, settings or {})
    return winch_capable(partial(Lqr, weights=weights))(params, limits, setpoint, period)


def nmpc(params: KiteParams, limits: ActuatorLimits, setpoint: float, period: float,
         settings: Mapping[str, Any] | None = None) -> ControlLaw:
    """:class:`~kite_ros.control.nmpc.Nmpc` with ``NmpcParams`` ``settings`` (CasADi: first use)."""
    from kite_ros.control.nmpc import Nmpc, NmpcParams

    return Nmpc(params, limits, setpoint, period, settings_from(NmpcParams, settings or {}))


def __getattr__(name: str) -> object:
    # ``kite_ros.control.Nmpc`` without importing CasADi with the package (half a second of
    # every node's and worker's start-up).
    if name == "Nmpc":
        from kite_ros.control.nmpc import Nmpc

        return Nmpc
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


#: The laws by name, as the controller node's ``law`` parameter and ``fly`` take them. ``pid``
#: and ``lqr`` fly their winch mode (:class:`WinchMode`) when the limits give a winch range.
LAWS: dict[str, LawFactory] = {
    "open_loop": OpenLoop,
    "pid": _pid,
    "lqr": _lqr,
    "nmpc": nmpc,
}

__all__ = [
    "DELTA_SEARCH",
    "LAWS",
    "PHYSICS_DT",
    "ActuatorLimits",
    "BridleCommand",
    "Command",
    "ControlLaw",
    "Flight",
    "FlightEvent",
    "LawFactory",
    "Lqr",
    "LqrWeights",
    "Measurement",
    "Nmpc",
    "OpenLoop",
    "Pid",
    "PidGains",
    "TimedLaw",
    "WinchMode",
    "closed_loop",
    "fly",
    "make_law",
    "open_loop_delta",
    "open_loop_schedule",
    "settings_from",
    "true_measurement",
]
