"""The paper's two-degree-of-freedom kite model, pure Python (no ROS).

Public API (units in each docstring; SI and radians throughout):

- :class:`KiteParams`, :func:`load_params` — the kite (Table 1 defaults), from YAML;
- :func:`state_derivative`, :class:`Bridle` — the equations of motion, rheonomic terms included;
- :func:`equilibria`, :func:`useful_equilibrium`, :func:`minimum_wind` — eqs. 23–24;
- :func:`modes`, :func:`jacobian` — linear stability, pitch and pendulum modes;
- :func:`simulate`, :func:`rk4_step`, :func:`rk4_batch` — time integration with flight events;
- :func:`kite_pose` — the centre of mass and attitude in the ``world`` frame.
"""

from kite_ros.model.dynamics import (
    Bridle,
    airflow,
    com_position,
    com_velocity,
    energy,
    generalised_forces,
    line_length,
    line_tension,
    state_derivative,
)
from kite_ros.model.equilibrium import (
    Equilibrium,
    bridle_for_pitch,
    equilibria,
    line_angle,
    load_factor,
    lowest_wind_for_line_angle,
    minimum_wind,
    pitch_balance,
    pitch_for_line_angle,
    useful_equilibrium,
)
from kite_ros.model.integrate import (
    Schedule,
    Trajectory,
    as_schedule,
    flight_events,
    rk4_batch,
    rk4_step,
    simulate,
)
from kite_ros.model.params import KiteParams, load_params
from kite_ros.model.pose import kite_pose
from kite_ros.model.stability import Mode, eigenmodes, jacobian, modes

__all__ = [
    "Bridle",
    "Equilibrium",
    "KiteParams",
    "Mode",
    "Schedule",
    "Trajectory",
    "airflow",
    "as_schedule",
    "bridle_for_pitch",
    "com_position",
    "com_velocity",
    "eigenmodes",
    "energy",
    "equilibria",
    "flight_events",
    "generalised_forces",
    "jacobian",
    "kite_pose",
    "line_angle",
    "line_length",
    "line_tension",
    "load_factor",
    "load_params",
    "lowest_wind_for_line_angle",
    "minimum_wind",
    "modes",
    "pitch_balance",
    "pitch_for_line_angle",
    "rk4_batch",
    "rk4_step",
    "simulate",
    "state_derivative",
    "useful_equilibrium",
]
