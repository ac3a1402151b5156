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
- :data:`LAWS`: the laws by name.
"""

from kite_ros.control.fly import PHYSICS_DT, Flight, FlightEvent, closed_loop, fly, true_measurement
from kite_ros.control.law import (
    ActuatorLimits,
    Command,
    ControlLaw,
    LawFactory,
    Measurement,
    make_law,
)
from kite_ros.control.lqr import Lqr
from kite_ros.control.open_loop import (
    DELTA_SEARCH,
    BridleCommand,
    OpenLoop,
    open_loop_delta,
    open_loop_schedule,
)
from kite_ros.control.pid import Pid
from kite_ros.control.winch_mode import WinchMode, winch_capable
from kite_ros.model import KiteParams


def nmpc(params: KiteParams, limits: ActuatorLimits, setpoint: float,
         period: float) -> ControlLaw:
    """The :class:`~kite_ros.control.nmpc.Nmpc` law; CasADi is imported on first use."""
    from kite_ros.control.nmpc import Nmpc

    return Nmpc(params, limits, setpoint, period)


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
    "pid": winch_capable(Pid),
    "lqr": winch_capable(Lqr),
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
    "Measurement",
    "Nmpc",
    "OpenLoop",
    "Pid",
    "WinchMode",
    "closed_loop",
    "fly",
    "make_law",
    "open_loop_delta",
    "open_loop_schedule",
    "true_measurement",
]
