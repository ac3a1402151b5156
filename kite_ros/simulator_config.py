"""What the simulator node runs on, built from its parameters. No ROS.

- :func:`build_config` checks the parameter values (a mapping by name, SI units, degrees in the
  ``…_deg`` names) and returns a :class:`SimulatorConfig`; a ``ValueError`` names the parameter.
- The motor, reel and sensor parameters come from their dataclasses' fields
  (:mod:`kite_ros.parameter_fields`): :class:`~kite_ros.actuator.MotorParams`,
  :class:`~kite_ros.actuator.ReelParams`, :class:`~kite_ros.sensors.SensorParams`.
- :func:`make_simulation` builds the :class:`~kite_ros.simulation.KiteSimulation` of a config;
  :func:`stamped_command` reads a stamped command's joints (δ in rad, r and l in m).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple

from kite_ros.actuator import MotorParams, ReelParams
from kite_ros.lockstep import NS, PacerConfig
from kite_ros.model import KiteParams, load_params
from kite_ros.model.checks import WIND_RANGE
from kite_ros.parameter_fields import from_parameters
from kite_ros.sensors import SensorParams
from kite_ros.simulation import FlightSnapshot, KiteSimulation
from kite_ros.winch import WinchParams

__all__ = ["FROZEN", "SimulatorConfig", "StampedCommand", "build_config", "describe",
           "input_ranges", "make_simulation", "motor_from", "reel_from", "stamped_command",
           "winch_from"]

#: Why a simulation froze, by :attr:`KiteSimulation.frozen`.
FROZEN = {"zenith": "the line reached the zenith (Γ ≥ 90°), the model's validity limit",
          "ground": "the kite reached the ground", "non-finite": "the state became non-finite"}


@dataclass(frozen=True)
class SimulatorConfig:
    """What the node runs on, built from its parameters by :func:`build_config`."""

    kite: KiteParams
    motor: MotorParams
    reel: ReelParams | None
    initial_delta: float
    initial_state: tuple[float, ...] | None
    physics_dt: float
    steps_per_publish: int
    marker_every: int
    pacer: PacerConfig
    sensors: SensorParams
    publish_rate_hz: float
    safe_delta: float
    winch: WinchParams | None = None
    telemetry_every: int = 1
    """Periods between two publications of the telemetry topics (``telemetry_rate_hz``)."""


def motor_from(values: Mapping[str, Any]) -> MotorParams:
    """The motor of the node's parameters (degrees on the parameters, radians here)."""
    return from_parameters(MotorParams, values)


def reel_from(values: Mapping[str, Any]) -> ReelParams | None:
    """The reel of the node's parameters, or None when ``reel_enabled`` is false."""
    return from_parameters(ReelParams, values) if values["reel_enabled"] else None


def winch_from(values: Mapping[str, Any]) -> WinchParams | None:
    """The ground winch of the node's parameters, or None when ``winch_enabled`` is false."""
    return from_parameters(WinchParams, values) if values.get("winch_enabled") else None


def build_config(values: Mapping[str, Any]) -> SimulatorConfig:
    """Build and check the configuration; ``ValueError`` names the offending parameter.

    The initial state is checked where it is made, by :func:`make_simulation`.
    """
    if values.get("use_sim_time"):
        raise ValueError("use_sim_time must be false: the simulator is the clock "
                         "(clock_mode: sim publishes /clock)")
    path = values["kite_params_file"]
    motor = motor_from(values)
    dt = float(values["physics_dt"])
    reel = reel_from(values)
    winch = winch_from(values)
    try:
        motor.check_step(dt)
        if reel is not None:
            reel.check_step(dt)
        if winch is not None:
            winch.check_step(dt)
    except ValueError as error:
        raise ValueError(f"physics_dt: {error}") from None
    rate = float(values["publish_rate_hz"])
    steps = round(1.0 / (rate * dt))
    if steps < 1 or abs(steps * dt * rate - 1.0) > 1e-9:
        raise ValueError(f"publish_rate_hz ({rate:g} Hz) must be 1/(n·physics_dt) for a whole "
                         f"n; physics_dt = {dt:g} s")
    telemetry_hz = float(values.get("telemetry_rate_hz", 0.0))
    if not 0.0 <= telemetry_hz <= rate:  # also refuses NaN
        raise ValueError(f"telemetry_rate_hz must be in [0, publish_rate_hz = {rate:g}] Hz "
                         f"(0: publish_rate_hz), got {telemetry_hz:g}")
    given = values.get("initial_state")
    return SimulatorConfig(
        kite=load_params(path) if path else KiteParams(), motor=motor, reel=reel,
        initial_delta=math.radians(values["initial_delta_deg"]),
        initial_state=None if given is None or len(given) == 0 else tuple(given),
        physics_dt=dt, steps_per_publish=steps,
        marker_every=max(1, round(rate / float(values["marker_rate_hz"]))),
        pacer=PacerConfig.from_parameters(values, steps * round(dt * NS)),
        sensors=from_parameters(SensorParams, values), publish_rate_hz=rate,
        safe_delta=math.radians(values["safe_delta_deg"]), winch=winch,
        telemetry_every=max(1, round(rate / telemetry_hz)) if telemetry_hz else 1)


def make_simulation(config: SimulatorConfig) -> KiteSimulation:
    """The simulation of ``config``; ``ValueError`` if its initial state does not exist."""
    try:
        return KiteSimulation(config.kite, config.motor, config.physics_dt,
                              config.initial_delta, config.pacer.wind_speed,
                              config.initial_state, config.reel, config.winch)
    except ValueError as error:
        raise ValueError(f"initial_delta_deg / initial_state / wind_speed / r_min / r_max / "
                         f"l_min / l_max: {error}") from None


def input_ranges(config: SimulatorConfig) -> dict[str, dict[str, tuple[float, float]]]:
    """The accepted range of each input field by topic (rad, m; the wind's in m/s).

    r without a reel and l without a winch: only the kite's own (the node refuses those
    commands before the check anyway).
    """
    m, reel, winch, kite = config.motor, config.reel, config.winch, config.kite
    delta = (m.delta_min, m.delta_max)
    r = (reel.r_min, reel.r_max) if reel is not None else (kite.r, kite.r)
    line = (winch.l_min, winch.l_max) if winch is not None else (kite.l, kite.l)
    return {"bridle_angle_cmd": {"data": delta},
            "bridle_angle_cmd/stamped": {"position": delta, "bridle_length": r,
                                         "line_length": line},
            "bridle_length_cmd": {"data": r},
            "line_length_cmd": {"data": line},
            "wind": {"vector.x": WIND_RANGE}}


class StampedCommand(NamedTuple):
    """The commands of one ``bridle_angle_cmd/stamped`` message.

    ``delta`` (rad); ``r`` and ``line_length`` (m), or ``None`` when the message has no
    ``bridle_length`` / ``line_length`` joint.
    """

    delta: float
    r: float | None
    line_length: float | None


def stamped_command(names: Sequence[str], positions: Sequence[float], reel_on: bool,
                    winch_on: bool = False) -> StampedCommand:
    """The commands of a ``bridle_angle_cmd/stamped`` message's joints; ``ValueError``: why not.

    ``names`` and ``positions`` are the message's; r only with the joint ``bridle_length``
    (and the reel on), l only with the joint ``line_length`` (and the winch on).
    """
    if "bridle_angle" not in names or names.index("bridle_angle") >= len(positions):
        raise ValueError("no position for joint 'bridle_angle'")
    delta = float(positions[names.index("bridle_angle")])
    optional: dict[str, float | None] = {}
    for joint, on, what in (("bridle_length", reel_on, "the reel is off (reel_enabled: false)"),
                            ("line_length", winch_on,
                             "the winch is off (winch_enabled: false)")):
        optional[joint] = None
        if joint not in names:
            continue
        if not on:
            raise ValueError(f"joint {joint!r} but {what}")
        if names.index(joint) >= len(positions):
            raise ValueError(f"joint {joint!r} without a position")
        optional[joint] = float(positions[names.index(joint)])
    return StampedCommand(delta, optional["bridle_length"], optional["line_length"])


def describe(config: SimulatorConfig, start: FlightSnapshot) -> str:
    """The start-up line: where the kite starts, the clock, the rates and the reel."""
    p = config.pacer
    return (f"kite at Γ = {math.degrees(start.state[0]):.3f}°, "
            f"θ = {math.degrees(start.state[2]):.3f}°, altitude {start.altitude:.3f} m, "
            f"δ = {math.degrees(start.delta):g}°, wind {start.wind:g} m/s; {p.clock_mode} clock"
            + (f" x{p.real_time_factor:g}" if p.clock_mode == "sim" and p.real_time_factor
               else "") + (", lockstep" if p.lockstep else "")
            + f", {NS / p.period_ns:g} Hz, physics dt {config.physics_dt:g} s"
            + (f", reel r in [{config.reel.r_min:g}, {config.reel.r_max:g}] m"
               if config.reel else "")
            + (f", winch l in [{config.winch.l_min:g}, {config.winch.l_max:g}] m"
               if config.winch else ""))
