"""Closed-loop flight without ROS: a law flies the simulated kite through its motors.

- :func:`fly` builds the kite, its motors and the law, and flies; :func:`closed_loop` is the
  loop itself, on a :class:`~kite_ros.simulation.KiteSimulation` (the simulator node's core) and
  a sensor model (:func:`true_measurement`, noise-free, by default).
- The law runs every control period on a :class:`~kite_ros.control.law.Measurement`; its
  command is held (zero-order hold) until the next period. Physics steps of
  :data:`PHYSICS_DT` (the node's default) integrate the kite and the motors; the wind of each
  step is its mid-step value.
- The ground winch (optional): a law that commands ``line_length`` drives it; otherwise it
  follows the ``l`` schedule given to :func:`fly`, or holds. Its motion is limited by its servo
  (speed, acceleration, end stops), so the flight's ``l`` is what it applied.
- SI units and radians; the altitude is that of Q, l·sin Γ (m), at the line length applied.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from kite_ros.actuator import MotorParams, ReelParams
from kite_ros.control.law import ActuatorLimits, ControlLaw, Measurement, check_setpoint, make_law
from kite_ros.model import Bridle, KiteParams, line_tension, useful_equilibrium
from kite_ros.simulation import KiteSimulation
from kite_ros.winch import HAND_WINCH, WinchParams
from kite_ros.wind import Anemometer

__all__ = ["PHYSICS_DT", "DelayedSensors", "Flight", "FlightEvent", "Sensors", "closed_loop",
           "fly", "fly_on", "true_measurement"]

#: Physics step (s): the simulator node's default ``physics_dt``.
PHYSICS_DT = 0.01

#: A sensor model: (simulation, true wind in m/s) → what the law measures.
Sensors = Callable[[KiteSimulation, float], Measurement]


@dataclass(frozen=True)
class FlightEvent:
    """Something that happened in a flight.

    Attributes
    ----------
    t
        Time (s).
    kind
        ``"law_error"`` (the law raised ``ValueError``: the last command is kept),
        ``"law_recovered"`` (it answers again), ``"line_slack"`` (the tension went negative:
        a real line would go slack; the message gives the reel speed), ``"line_taut"`` (positive
        again) or ``"frozen"`` (zenith, ground or non-finite: the flight ends there).
    message
        What the law or the simulation said.

    """

    t: float
    kind: str
    message: str


@dataclass(frozen=True)
class Flight:
    """A closed-loop flight, sampled at every physics step (M samples, the start included).

    Attributes
    ----------
    t
        Simulation times (s), (M,); ``fly`` starts at 0.
    x
        States (Γ, Γ̇, θ, θ̇) in rad, rad/s, (M, 4).
    delta, r
        Bridle angle (rad) and length (m) as the motors apply them, (M,).
    delta_command, r_command
        What the law commands, held over each control period, (M,).
    wind
        Wind W0 the kite flew in (m/s), (M,).
    altitude_q
        Altitude of Q, l·sin Γ (m), (M,).
    setpoint
        The altitude the law holds (m), (M,).
    saturated
        Whether any actuator is at a limit the law wanted to pass, (M,) bool.
    events
        Law errors, slack line and the end of the flight, in time order.
    l, l_command
        Line length the winch applies and its command (m), (M,); ``params.l`` without a winch.
    tension
        Line tension (N), (M,), with the motors' and the winch's rates; negative: slack line.
    winch_power
        Reel-out power T·l̇ (W), (M,): positive when the kite drives the winch.

    """

    t: np.ndarray
    x: np.ndarray
    delta: np.ndarray
    r: np.ndarray
    delta_command: np.ndarray
    r_command: np.ndarray
    wind: np.ndarray
    altitude_q: np.ndarray
    setpoint: np.ndarray
    saturated: np.ndarray
    events: list[FlightEvent]
    l: np.ndarray
    l_command: np.ndarray
    tension: np.ndarray
    winch_power: np.ndarray

    @property
    def error(self) -> np.ndarray:
        """Altitude error of Q against the setpoint (m), (M,)."""
        return self.altitude_q - self.setpoint

    @property
    def winch_energy(self) -> float:
        """Work the winch took from the line over the flight, ∫T·l̇ dt (J), trapezoid rule."""
        p = self.winch_power
        return float(np.sum(0.5 * (p[1:] + p[:-1]) * np.diff(self.t)))


def true_measurement(sim: KiteSimulation, wind: float) -> Measurement:
    """What perfect sensors give: the true state, the applied δ and r, the true wind."""
    gamma, gamma_rate, theta, theta_rate = sim.state
    bridle = sim.bridle
    length = sim.params.l if bridle.l is None else float(bridle.l)
    return Measurement(t=sim.t, wind=wind, gamma=gamma, gamma_rate=gamma_rate, theta=theta,
                       theta_rate=theta_rate, delta=bridle.delta, r=bridle.r,
                       altitude_q=length * math.sin(gamma), delta_rate=bridle.delta_rate,
                       r_rate=bridle.r_rate,
                       line_length=None if sim.winch is None else length,
                       line_rate=0.0 if sim.winch is None else float(bridle.l_rate))


@dataclass
class DelayedSensors:
    """A sensor model: every reading ``delay`` s old, the wind through an anemometer.

    Called at the control instants, it returns the true measurement (:func:`true_measurement`)
    taken ``delay`` s before (the oldest one it has until then), stamped with the time it is
    read; its wind is ``anemometer``'s reading of the true wind at that older time. Seeded
    through the anemometer: the same flight gives the same readings.
    """

    delay: float
    anemometer: Anemometer = field(default_factory=Anemometer)
    _line: deque[Measurement] = field(init=False, repr=False, default_factory=deque)

    def __post_init__(self) -> None:
        if not (math.isfinite(self.delay) and self.delay >= 0.0):
            raise ValueError(f"delay must be finite and non-negative, got {self.delay}")

    def __call__(self, sim: KiteSimulation, wind: float) -> Measurement:
        """The reading at ``sim.t`` of what the sensors saw ``delay`` s earlier."""
        now = sim.t
        self._line.append(true_measurement(sim, float(self.anemometer.measure(wind))))
        # 1e-9 s: sample times are sums of physics steps, a delay of whole periods must hit them.
        while len(self._line) > 1 and self._line[1].t <= now - self.delay + 1e-9:
            self._line.popleft()
        return replace(self._line[0], t=now)


def closed_loop(sim: KiteSimulation, law: ControlLaw, wind: Callable[[float], float],
                t_final: float, period: float, sensors: Sensors = true_measurement,
                line: Callable[[float], float] | None = None) -> Flight:
    """Fly ``sim`` under ``law`` for ``t_final`` (s), the law called every ``period`` (s).

    ``line``: the winch's command (m) as a function of time, every physics step, while the law
    commands no line length; ``None`` holds the winch where it is.

    ``wind`` is a function of the simulation's time (s); ``period`` must be a whole number of
    ``sim.dt``. The law is reset on the first measurement. A law that raises ``ValueError``
    keeps its last command (the motors' initial positions before the first answer), recorded
    in the events. When the simulation freezes, the flight
    ends there.
    """
    if not (math.isfinite(t_final) and t_final > 0):
        raise ValueError(f"t_final must be positive and finite, got {t_final}")
    steps_per_period = round(period / sim.dt)
    if steps_per_period < 1 or abs(steps_per_period * sim.dt - period) > 1e-9 * period:
        raise ValueError(f"the control period ({period:g} s) must be a whole number of physics "
                         f"steps ({sim.dt:g} s)")
    steps = round(t_final / sim.dt)
    # One row a physics step, appended to lists and made arrays after the flight: eight numpy
    # item assignments a step cost ~4 µs, as much as a tenth of the step itself.
    t: list[float] = []
    x: list[tuple[float, float, float, float]] = []
    applied: list[tuple[Any, Any, Any]] = []
    commanded: list[tuple[Any, Any, Any]] = []
    rates: list[tuple[Any, ...]] = []  # δ̇, δ̈, ṙ, r̈, l̇, l̈: the bridle the tension is taken at
    winds: list[float] = []
    setpoint: list[float] = []
    saturated: list[bool] = []
    events: list[FlightEvent] = []
    bridle = sim.bridle
    winch = sim.winch
    command = (bridle.delta, bridle.r, sim.params.l if winch is None else winch.command)
    law_line = False
    flags = False
    failing = False
    t0 = sim.t
    law.reset(sensors(sim, float(wind(t0))))
    for i in range(steps + 1):
        now = sim.t
        if i % steps_per_period == 0:
            try:
                answer = law.update(sensors(sim, float(wind(now))))
            except ValueError as error:
                if not failing:
                    events.append(FlightEvent(now, "law_error", str(error)))
                failing = True
            else:
                if failing:
                    events.append(FlightEvent(now, "law_recovered", ""))
                failing = False
                law_line = answer.line_length is not None and winch is not None
                command = (answer.delta, answer.r,
                           answer.line_length if law_line else command[2])  # type: ignore[assignment]
                flags = answer.saturated
                sim.motor.set_command(answer.delta)
                if sim.reel is not None:
                    sim.reel.set_command(answer.r)
                if law_line:
                    winch.set_command(command[2])  # type: ignore[union-attr]
        if winch is not None and line is not None and not law_line:
            command = (command[0], command[1], float(line(now)))
            winch.set_command(command[2])
        bridle = sim.bridle
        t.append(now)
        x.append(sim.state)
        winds.append(sim.wind)
        applied.append((bridle.delta, bridle.r, sim.params.l if bridle.l is None else bridle.l))
        rates.append((bridle.delta_rate, bridle.delta_accel, bridle.r_rate, bridle.r_accel,
                      bridle.l_rate, bridle.l_accel))
        commanded.append(command)
        setpoint.append(law.setpoint)
        saturated.append(flags)
        if i == steps:
            break
        sim.advance(1, float(wind(now + 0.5 * sim.dt)))
        if sim.frozen is not None:
            events.append(FlightEvent(sim.t, "frozen", sim.frozen))
            steps = i
            break
    t_, x_ = np.array(t, dtype=float), np.array(x, dtype=float)
    winds_ = np.array(winds, dtype=float)
    applied_, rates_ = np.array(applied, dtype=float), np.array(rates, dtype=float)
    commanded_ = np.array(commanded, dtype=float)
    tension, power = _tension(sim, x_, applied_, rates_, winds_)
    events = _with_slack_events(events, t_, tension, rates_[:, 4], winch is not None)
    winds_[0] = float(wind(t0))  # before the first step the kite sat in the initial wind
    return Flight(t=t_, x=x_, delta=applied_[:, 0], r=applied_[:, 1],
                  delta_command=commanded_[:, 0], r_command=commanded_[:, 1],
                  wind=winds_, altitude_q=applied_[:, 2] * np.sin(x_[:, 0]),
                  setpoint=np.array(setpoint, dtype=float),
                  saturated=np.array(saturated, dtype=bool), events=events,
                  l=applied_[:, 2], l_command=commanded_[:, 2], tension=tension,
                  winch_power=power)


def _tension(sim: KiteSimulation, x: np.ndarray, applied: np.ndarray, rates: np.ndarray,
             winds: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The line tension (N) and the winch power T·l̇ (W) at every recorded step, at once.

    :func:`~kite_ros.model.line_tension` on the flight's arrays, after the loop: the same
    arithmetic as one call a step on floats, at a fraction of its cost (a fifth of a flight's).
    """
    line = (applied[:, 2], rates[:, 4], rates[:, 5]) if sim.winch is not None else ()
    bridle = Bridle(applied[:, 0], applied[:, 1], *rates[:, :4].T, *line)
    tension = np.asarray(line_tension(sim.params, x.T, bridle, winds, np), dtype=float)
    power = tension * rates[:, 4] if sim.winch is not None else np.zeros(tension.size)
    return tension, power


def _with_slack_events(events: list[FlightEvent], t: np.ndarray, tension: np.ndarray,
                       l_rate: np.ndarray, winch: bool) -> list[FlightEvent]:
    """``events`` with a ``line_slack``/``line_taut`` event where the tension changes sign.

    Each goes after the loop's events of its own instant (a law's answer comes first) and
    before the later ones (``frozen`` is stamped at the end of its step).
    """
    slack = tension < 0.0
    changes = np.flatnonzero(slack != np.concatenate([[False], slack[:-1]]))
    if changes.size == 0:
        return events
    merged: list[FlightEvent] = []
    pending = iter(events)
    event = next(pending, None)
    for i in changes.tolist():
        while event is not None and event.t <= t[i]:
            merged.append(event)
            event = next(pending, None)
        rate = float(l_rate[i]) if winch else 0.0
        merged.append(FlightEvent(float(t[i]), "line_slack" if slack[i] else "line_taut",
                                  f"T = {tension[i]:.3g} N at l̇ = {rate:.3g} m/s"))
    if event is not None:
        merged.append(event)
    merged.extend(pending)
    return merged


def fly(params: KiteParams, law: str | ControlLaw, wind: float | Callable[[float], float],
        t_final: float, *, setpoint: float | None = None, delta0: float = math.radians(55),
        delta_range: tuple[float, float] = (math.radians(20), math.radians(80)),
        r_range: tuple[float, float] | None = None, x0: np.ndarray | None = None,
        rate_hz: float = 20.0, l: float | Callable[[float], float] | None = None,
        l_range: tuple[float, float] | None = None, winch: WinchParams | None = None) -> Flight:
    """Fly the kite in closed loop with the simulator's motors; every angle in radians.

    Parameters
    ----------
    params
        The kite.
    law
        A name in :data:`kite_ros.control.LAWS`, an import path ``package.module:Class``, or a
        :class:`~kite_ros.control.law.ControlLaw` (its setpoint is set to ``setpoint``).
    wind
        W0 (m/s): a number or a function of time (s).
    t_final
        Duration (s).
    setpoint
        Altitude of Q to hold (m); ``None``: that of the useful equilibrium of ``delta0`` in
        ``wind(0)`` with r = ``params.r``.
    delta0
        Initial bridle angle (rad), within ``delta_range``; the motor starts at rest on it.
    delta_range
        The δ motor's end stops (rad).
    r_range
        The reel's end stops (m), containing ``params.r``; ``None`` keeps r at ``params.r``.
    x0
        Initial state (Γ, Γ̇, θ, θ̇); ``None`` starts at that equilibrium.
    rate_hz
        Control rate (Hz); 1/rate_hz must be a whole number of :data:`PHYSICS_DT`.
    l
        Main line length (m): a number (a fixed line of that length, ``params.l`` by default)
        or a function of time, the ground winch's command while the law commands none.
    l_range
        The winch's end stops (m), containing the starting line; with it the law may command
        the winch (``pid`` and ``lqr`` fly their winch mode). ``None``: a law cannot.
    winch
        The winch's dynamics (:data:`~kite_ros.winch.HAND_WINCH` by default); its range is
        replaced by ``l_range`` when that is given. A winch is there when ``l`` is a function
        or ``l_range`` is given.

    Returns
    -------
    Flight
        Sampled at every physics step; see :class:`Flight`.

    Raises
    ------
    ValueError
        Bad arguments, a law that cannot be built, or no equilibrium for the default setpoint
        or start.

    """
    return fly_on(params, params, law, wind, t_final, setpoint=setpoint, delta0=delta0,
                  delta_range=delta_range, r_range=r_range, x0=x0, rate_hz=rate_hz, l=l,
                  l_range=l_range, winch=winch)


def fly_on(plant: KiteParams, params: KiteParams, law: str | ControlLaw,
           wind: float | Callable[[float], float], t_final: float, *,
           setpoint: float | None = None, delta0: float = math.radians(55),
           delta_range: tuple[float, float] = (math.radians(20), math.radians(80)),
           r_range: tuple[float, float] | None = None, x0: np.ndarray | None = None,
           rate_hz: float = 20.0, sensors: Sensors = true_measurement,
           l: float | Callable[[float], float] | None = None,
           l_range: tuple[float, float] | None = None, winch: WinchParams | None = None,
           ) -> Flight:
    """:func:`fly` with a law designed on ``params`` flying the kite ``plant``, through ``sensors``.

    For robustness studies: the law is built from ``params`` (the nominal kite), the simulation
    from ``plant`` (the kite as it is; its ``r`` is where the reel starts), and the law reads
    ``sensors`` (:data:`Sensors`, e.g. :class:`DelayedSensors`). The default setpoint and start
    are the plant's; ``sensors`` defaults to perfect ones. The other arguments, the result and
    the errors are those of :func:`fly`.
    """
    wind_at: Callable[[float], float] = wind if callable(wind) else _constant(float(wind))
    if not (math.isfinite(rate_hz) and rate_hz > 0):
        raise ValueError(f"rate_hz must be positive and finite, got {rate_hz}")
    line = l if callable(l) else None
    if l is not None:  # the kite starts on the line it is given
        start = float(line(0.0)) if line is not None else float(l)  # type: ignore[arg-type]
        if not (math.isfinite(start) and plant.r < start):
            raise ValueError(f"l must be a finite line length above r = {plant.r:g} m, got "
                             f"{start}")
        plant, params = replace(plant, l=start), replace(params, l=start)
    winch_params = None
    if line is not None or l_range is not None:
        winch_params = winch or HAND_WINCH
        if l_range is not None:
            winch_params = replace(winch_params, l_min=l_range[0], l_max=l_range[1])
    if setpoint is None or x0 is None:
        trim = useful_equilibrium(plant, delta0, float(wind_at(0.0)))
        setpoint = params.l * math.sin(trim.gamma) if setpoint is None else setpoint
    check_setpoint(params if l_range is None else replace(params, l=max(params.l, l_range[1])),
                   setpoint)
    motor = MotorParams(delta_min=delta_range[0], delta_max=delta_range[1])
    reel = None if r_range is None else ReelParams(r_min=r_range[0], r_max=r_range[1])
    sim = KiteSimulation(plant, motor, PHYSICS_DT, delta0, float(wind_at(0.0)),
                         None if x0 is None else tuple(float(v) for v in x0), reel, winch_params)
    period = 1.0 / rate_hz
    if isinstance(law, str):
        limits = ActuatorLimits(delta_range, r_range, motor, reel or ReelParams(), l_range,
                                winch_params or HAND_WINCH)
        law = make_law(law, params, limits, setpoint, period)
    elif not isinstance(law, ControlLaw):
        raise ValueError(f"law must be a name, an import path or a ControlLaw, got {law!r}")
    else:
        law.setpoint = setpoint
    return closed_loop(sim, law, wind_at, t_final, period, sensors, line)


def _constant(value: float) -> Callable[[float], float]:
    return lambda t: value
