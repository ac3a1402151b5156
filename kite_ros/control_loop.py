"""The controller node's loop without ROS: measurements in, the law's commands out.

- :func:`build_config`: the node's parameter values (by name; degrees in ``…_deg`` names) as a
  :class:`ControllerConfig`; ``ValueError`` names the offending parameter. The law's own
  settings come as comma-separated ``name=value`` items (:func:`parse_law_settings`, values
  read as YAML scalars), handed to :func:`~kite_ros.control.make_law`.
- :func:`state_from` and :func:`measurement`: ``joint_states`` as the law's
  :class:`~kite_ros.control.Measurement` (Γ, θ in rad, rates in rad/s, r in m, Q's altitude
  l·sin Γ in m).
- :class:`ControlLoop`: the wind and state held, the law run on them, holds and their reasons;
  in lockstep one answer per ``/clock`` tick from that tick's wind sample
  (:class:`~kite_ros.lockstep.WindIntake`) and state (:class:`~kite_ros.lockstep.TickSamples`),
  bit for bit reproducible. Events come as plain numbers: stamps and node-clock times in ns,
  wall times in s (:func:`time.monotonic`); what to log is left in :attr:`ControlLoop.log`.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import yaml

from kite_ros.control import (
    ActuatorLimits,
    Command,
    ControlLaw,
    Measurement,
    OpenLoop,
    make_law,
    open_loop_delta,
)
from kite_ros.lockstep import NS, Throttle, TickSamples, WindIntake
from kite_ros.model import KiteParams, load_params, useful_equilibrium

__all__ = ["DEFAULT_SETPOINT_AT", "STATE_BUFFER", "STATE_FIELDS", "STATE_JOINTS", "Answer",
           "ControlLoop", "ControllerConfig", "build_config", "build_law",
           "default_setpoint", "law_for", "law_key", "measurement", "parse_law_settings",
           "reads_state", "state_from"]

#: Where the default setpoint comes from: the equilibrium at δ = 55°, W0 = 7 m/s (section 6).
DEFAULT_SETPOINT_AT = (math.radians(55.0), 7.0)
#: Lockstep: most state samples kept for the ticks to come (the simulator sends one per tick
#: and waits for its answer, so a few are ever ahead).
STATE_BUFFER = 64
#: The joints of ``joint_states`` a feedback law reads (bridle_length and line_length optional:
#: r and l fixed at the kite's).
STATE_JOINTS = ("line_angle", "pitch", "bridle_angle")
OPTIONAL_JOINTS = ("bridle_length", "line_length")
#: The fields of a state tuple (positions and velocities of those joints).
STATE_FIELDS = tuple(f"{joint}.{field}" for joint in (*STATE_JOINTS, *OPTIONAL_JOINTS)
                     for field in ("position", "velocity"))
#: Wall time (s) between two warnings that a lockstep tick's wind sample is missing.
MISSING_WIND_PERIOD_S = 5.0


@dataclass(frozen=True)
class ControllerConfig:
    """What the node runs on, built from its parameters by :func:`build_config`."""

    kite: KiteParams
    law_spec: str
    rate_hz: float
    setpoint: float
    delta_range: tuple[float, float]
    r_range: tuple[float, float] | None
    wind_timeout_s: float
    lockstep: bool
    lockstep_wind_period_s: float
    l_range: tuple[float, float] | None = None
    law_settings: tuple[tuple[str, Any], ...] = ()

    @property
    def law_label(self) -> str:
        """The law and its settings, as the logs give them: ``nmpc (sensor_lag=0.2)``."""
        if not self.law_settings:
            return self.law_spec
        return f"{self.law_spec} ({', '.join(f'{k}={v}' for k, v in self.law_settings)})"

    @property
    def limits(self) -> ActuatorLimits:
        """The motors' ranges the law is built with."""
        return ActuatorLimits(self.delta_range, self.r_range, l_range=self.l_range)


def default_setpoint(kite: KiteParams) -> float:
    """l·sin Γ of the useful equilibrium at :data:`DEFAULT_SETPOINT_AT` (m)."""
    delta, wind = DEFAULT_SETPOINT_AT
    return kite.l * math.sin(useful_equilibrium(kite, delta, wind).gamma)


def _control_range(values: Mapping[str, Any], name: str, kite_value: float,
                   why: str) -> tuple[float, float] | None:
    """``(<name>_min, <name>_max)`` in m, or ``None`` when neither is set (not a control).

    ``ValueError`` when only one is set, or when they do not hold the kite's own ``kite_value``.
    """
    lo, hi = values.get(f"{name}_min"), values.get(f"{name}_max")
    if (lo is None) != (hi is None):
        raise ValueError(f"{name}_min and {name}_max: set both ({why}) or neither")
    if lo is None or hi is None:
        return None
    if not float(lo) <= kite_value <= float(hi) or not lo < hi:
        raise ValueError(f"{name}_min, {name}_max ([{lo:g}, {hi:g}] m) must contain the kite's "
                         f"{name} = {kite_value:g} m, {name}_min < {name}_max")
    return float(lo), float(hi)


def parse_law_settings(text: str) -> tuple[tuple[str, Any], ...]:
    """Comma-separated ``name=value`` items as ``(name, value)`` pairs, values YAML scalars.

    ``"sensor_lag=0.2, compiled=false"`` gives ``(("sensor_lag", 0.2), ("compiled", False))``;
    ``""``, none. ``ValueError`` (naming ``law_settings``) for an item without ``=``, a name
    that is not an identifier, a name given twice, or a value that is not a scalar.
    """
    pairs: dict[str, Any] = {}
    for item in filter(None, (part.strip() for part in text.split(","))):
        name, sep, given = item.partition("=")
        name = name.strip()
        if not sep or not re.fullmatch(r"[A-Za-z_]\w*", name):
            raise ValueError(f"law_settings: {item!r} is not name=value")
        if name in pairs:
            raise ValueError(f"law_settings: {name} is given twice")
        try:
            value = yaml.safe_load(given) if given.strip() else None
        except yaml.YAMLError:
            value = None
        if not isinstance(value, (bool, int, float, str)):
            raise ValueError(f"law_settings: {name}={given!r} is not a number, true/false or "
                             f"a word")
        pairs[name] = value
    return tuple(pairs.items())


def build_config(values: Mapping[str, Any]) -> ControllerConfig:
    """Build and check the configuration; ``ValueError`` names the offending parameter."""
    path = values["kite_params_file"]
    kite = load_params(path) if path else KiteParams()
    lo, hi = math.radians(values["delta_min_deg"]), math.radians(values["delta_max_deg"])
    if not lo < hi:
        raise ValueError(f"delta_min_deg ({values['delta_min_deg']:g}) must be below "
                         f"delta_max_deg ({values['delta_max_deg']:g})")
    r_range = _control_range(values, "r", kite.r, "r is a control")
    l_range = _control_range(values, "l", kite.l, "the winch is a control")
    setpoint = values.get("altitude_setpoint")
    setpoint = default_setpoint(kite) if setpoint is None else float(setpoint)
    top = kite.l if l_range is None else l_range[1]
    if not 0.0 < setpoint < top:
        raise ValueError(f"altitude_setpoint must be within (0, {top:g}) m (the longest line), "
                         f"got {setpoint:g}")
    if values["lockstep"] and not values.get("use_sim_time"):
        raise ValueError("lockstep needs use_sim_time: true (it answers /clock ticks)")
    return ControllerConfig(kite=kite, law_spec=str(values["law"]),
                            rate_hz=float(values["rate_hz"]), setpoint=setpoint,
                            delta_range=(lo, hi), r_range=r_range,
                            wind_timeout_s=float(values["wind_timeout_s"]),
                            lockstep=bool(values["lockstep"]),
                            lockstep_wind_period_s=float(values["lockstep_wind_period_s"]),
                            l_range=l_range,
                            law_settings=parse_law_settings(str(values.get("law_settings") or "")))


def build_law(config: ControllerConfig) -> ControlLaw:
    """The law of ``config``; ``ValueError`` (make_law's, naming it) if it cannot be built."""
    try:
        return make_law(config.law_spec, config.kite, config.limits, config.setpoint,
                        1.0 / config.rate_hz, settings=dict(config.law_settings))
    except ValueError as error:
        raise ValueError(f"law: {error}") from None


def law_key(config: ControllerConfig) -> tuple[Any, ...]:
    """What a law is built from: a change of any of these builds a new one."""
    return (config.law_spec, config.kite, config.rate_hz, config.delta_range, config.r_range,
            config.l_range, config.law_settings)


def law_for(config: ControllerConfig, loop: ControlLoop | None, setpoint_name: str) -> ControlLaw:
    """The law ``config`` runs: ``loop``'s own (its state kept) unless what builds it changed.

    ``loop`` None: a new one. ``ValueError`` when ``config``'s setpoint, a new one, is out of
    ``loop``'s law's reach at its wind; the message starts with ``setpoint_name``.
    """
    if loop is not None and config.setpoint != loop.config.setpoint:
        reason = loop.unreachable(config.setpoint, config, loop.law)
        if reason is not None:
            raise ValueError(f"{setpoint_name} {config.setpoint:g} m: {reason}")
    if loop is not None and law_key(config) == law_key(loop.config):
        return loop.law
    law = build_law(config)
    law.setpoint = config.setpoint
    return law


def reads_state(law: ControlLaw) -> bool:
    """Whether ``law`` needs the kite's state (every law but the anemometer-only open loop)."""
    return not isinstance(law, OpenLoop)


class JointStateLike(Protocol):
    """What :func:`state_from` reads of a ``sensor_msgs/JointState``."""

    name: Sequence[str]
    position: Sequence[float]
    velocity: Sequence[float]


def state_from(message: JointStateLike, kite: KiteParams) -> tuple[float, ...] | None:
    """(Γ, Γ̇, θ, θ̇, δ, δ̇, r, ṙ, l, l̇) from ``joint_states``; None if a joint is missing.

    Without a ``bridle_length`` joint r is the kite's, at rest; without ``line_length``, l.
    """
    names = list(message.name)
    if not all(name in names for name in STATE_JOINTS):
        return None
    values = []
    for name in (*STATE_JOINTS, *OPTIONAL_JOINTS):
        if name not in names:
            values += [kite.r if name == "bridle_length" else kite.l, 0.0]
            continue
        i = names.index(name)
        if i >= len(message.position) or i >= len(message.velocity):
            return None
        values += [float(message.position[i]), float(message.velocity[i])]
    return tuple(values)


def measurement(t: float, wind: float, state: tuple[float, ...], kite: KiteParams) -> Measurement:
    """The law's measurement at ``t`` (s) from the wind (m/s) and a :func:`state_from` tuple."""
    gamma, gamma_rate, theta, theta_rate, delta, delta_rate, r, r_rate, l, l_rate = state
    return Measurement(t=t, wind=wind, gamma=gamma, gamma_rate=gamma_rate, theta=theta,
                       theta_rate=theta_rate, delta=delta, r=r,
                       altitude_q=l * math.sin(gamma), delta_rate=delta_rate,
                       r_rate=r_rate, line_length=l, line_rate=l_rate)


@dataclass(frozen=True)
class Answer:
    """A command to publish, stamped ``stamp_ns`` (the lockstep tick it answers, or now)."""

    stamp_ns: int
    command: Command


class ControlLoop:
    """The law in the loop: what it is fed, when it runs, and what is held when it cannot.

    Parameters
    ----------
    config
        The node's configuration.
    law
        The law built for it (:func:`build_law`).

    """

    def __init__(self, config: ControllerConfig, law: ControlLaw) -> None:
        self.config = config
        self.law = law
        self.setpoint = config.setpoint
        self.log: list[tuple[str, str]] = []
        """(level ``info`` | ``warning``, text) to log, oldest first; the node empties it."""
        self.command: Command | None = None
        """The last command, held while the law cannot run."""
        self._wind: float | None = None
        self._wind_received_ns: int | None = None
        self._state: tuple[float, ...] | None = None
        self._state_received_ns: int | None = None
        self._measured: Measurement | None = None  # the last measurement the law ran on
        self._fresh = True  # the law is reset on its next measurement
        self._holding: str | None = None  # why the last command is held, once logged
        self._pending_ns: int | None = None  # lockstep: the tick waiting for its answer
        self._answered_ns: int | None = None  # lockstep: the tick answered last
        self._period_warned = False
        # Lockstep: the wind samples and states not yet behind the last answered tick, by stamp.
        self._intake = WindIntake(round(config.lockstep_wind_period_s * NS))
        self._states: TickSamples[tuple[float, ...]] = TickSamples(STATE_BUFFER)
        self._throttle = Throttle()

    @property
    def wind(self) -> float | None:
        """The last wind received (m/s), or None."""
        return self._wind

    def apply(self, config: ControllerConfig, law: ControlLaw) -> None:
        """Run on a new configuration and its law (the same object when it was kept)."""
        if law is not self.law:
            self.law = law
            self.log.append(("info", f"law now {config.law_label}"))
            if self._measured is not None:
                # From the current measurement: the new law takes over where the kite is.
                law.reset(self._measured)
                self._fresh = False
            else:
                self._fresh = True
        if config.setpoint != self.config.setpoint:
            self.setpoint = law.setpoint = config.setpoint
            self.log.append(("info", f"altitude setpoint now {config.setpoint:g} m"))
        self.config = config

    def unreachable(self, altitude: float, config: ControllerConfig,
                    law: ControlLaw) -> str | None:
        """Why ``law`` cannot hold ``altitude`` (m) at the current wind, or None if it can.

        The open loop is checked at the wind now; a feedback law says so when it runs.
        """
        top = config.kite.l if config.l_range is None else config.l_range[1]
        if not 0.0 < altitude < top:
            return f"outside (0, l = {top:g}) m"
        if self._wind is not None and not reads_state(law):
            try:
                open_loop_delta(config.kite, altitude, self._wind, config.delta_range)
            except ValueError as error:
                return str(error)
        return None

    # Events ----------------------------------------------------------------------------------

    def on_wind(self, stamp_ns: int, wind: float, now_ns: int, wall_s: float) -> Answer | None:
        """A (checked) wind sample (m/s) stamped ``stamp_ns``, received at node time ``now_ns``."""
        if self.config.lockstep:
            kept, warning = self._intake.receive(stamp_ns, wind, wall_s)
            if warning is not None:
                self.log.append(("warning", warning))
            if not kept:
                return None  # a duplicate: the tick it belongs to gets the sample already held
        self._wind = wind
        self._wind_received_ns = now_ns
        return self._try_answer(wall_s)

    def on_state(self, stamp_ns: int, state: tuple[float, ...], now_ns: int,
                 wall_s: float) -> Answer | None:
        """A (checked) :func:`state_from` tuple stamped ``stamp_ns``, received at ``now_ns``."""
        if self.config.lockstep:
            self._states.add(stamp_ns, state)
        self._state = state
        self._state_received_ns = now_ns
        return self._try_answer(wall_s)

    def on_clock(self, tick_ns: int, wall_s: float) -> Answer | None:
        """Lockstep: a ``/clock`` tick to answer; the answer once its samples are in."""
        if tick_ns == self._answered_ns:
            return None  # repeated by a simulator whose answer is still on its way
        if (self._answered_ns is not None and not self._period_warned
                and tick_ns - self._answered_ns != round(NS / self.config.rate_hz)):
            self._period_warned = True
            self.log.append((
                "warning",
                f"lockstep: ticks {(tick_ns - self._answered_ns) / NS:g} s apart, but the law "
                f"is designed for rate_hz = {self.config.rate_hz:g} Hz: set rate_hz to the "
                "simulator's publish_rate_hz"))
        self._pending_ns = tick_ns
        return self._try_answer(wall_s)

    def on_timer(self, now_ns: int) -> Answer | None:
        """Free running: the command for node time ``now_ns``, or the one held."""
        command = self._current(now_ns / NS, now_ns)
        return None if command is None else Answer(now_ns, command)

    # The law --------------------------------------------------------------------------------

    def _try_answer(self, wall_s: float) -> Answer | None:
        pending = self._pending_ns
        if pending is None:
            return None
        state = None
        if reads_state(self.law):
            # The state stamped at the tick, which the simulator sends before the tick itself.
            held = self._states.for_tick(pending, 1)
            if held is None:
                return None
            state = held[1]
        # The tick's sample: the newest stamped at or before the tick.
        sample = self._intake.take(pending)
        if sample is None:
            # Only newer ones: the tick's was lost or late.
            if self._intake.has_newer(pending) and self._throttle("missing wind", wall_s):
                period_ns = self._intake.period_ns
                self.log.append((
                    "warning",
                    f"lockstep: no wind sample for the tick at {pending / NS:.3f} s (stamped "
                    + (f"after {(pending - period_ns) / NS:.3f} s and " if period_ns else "")
                    + "at or before it), only newer ones: waiting for it"))
            return None
        self._pending_ns = None
        self._answered_ns = pending
        self._states.release_before(pending + 1)
        command = self._current(pending / NS, None, sample, state)
        return None if command is None else Answer(pending, command)

    def _current(self, t: float, now_ns: int | None, sample: tuple[float, float] | None = None,
                 state: tuple[float, ...] | None = None) -> Command | None:
        """The law's command for time ``t`` (s), or the last one held (with the reason logged).

        ``sample``: the wind (m/s) and its age (s) to use, and ``state`` the kite's (a lockstep
        tick's); None: the last ones received, aged to node time ``now_ns``.
        """
        law, timeout = self.law, self.config.wind_timeout_s
        if sample is not None:
            wind, age_s = sample
        elif self._wind is None or self._wind_received_ns is None or now_ns is None:
            self._hold("no wind", "no wind message yet")
            return self.command
        else:
            wind, age_s = self._wind, (now_ns - self._wind_received_ns) / NS
        if timeout > 0 and age_s > timeout:
            self._hold("stale", f"wind older than {timeout:g} s")
            return self.command
        if state is None and reads_state(law):
            if self._state is None or self._state_received_ns is None or now_ns is None:
                self._hold("no state", f"law {self.config.law_spec} reads joint_states: none yet")
                return self.command
            if timeout > 0 and (now_ns - self._state_received_ns) / NS > timeout:
                self._hold("stale state", f"joint_states older than {timeout:g} s")
                return self.command
            state = self._state
        if state is None:  # the open loop reads the wind only: the rest is what is known
            state = self._state or self._assumed_state()
        m = measurement(t, wind, state, self.config.kite)
        try:
            if self._fresh:
                law.reset(m)
                self._fresh = False
            command = law.update(m)
        except ValueError as error:
            self._hold("no solution", f"law {self.config.law_spec} at wind {wind:g} m/s: {error}")
            return self.command
        self._measured = m
        self.command = command
        if self._holding is not None:
            self.log.append(("info", "commanding again"))
            self._holding = None
        return command

    def _assumed_state(self) -> tuple[float, ...]:
        """For a wind-only law before any joint_states: Q at the setpoint, δ as commanded."""
        kite, lo_hi = self.config.kite, self.config.delta_range
        delta = self.command.delta if self.command is not None else sum(lo_hi) / 2
        return (math.asin(self.setpoint / kite.l), 0.0, 0.0, 0.0, delta, 0.0, kite.r, 0.0,
                kite.l, 0.0)

    def _hold(self, kind: str, why: str) -> None:
        """Keep the last command; log ``why`` once per episode of this ``kind``."""
        if self._holding != kind:
            self._holding = kind
            held = (f"holding δ = {math.degrees(self.command.delta):.3f}°"
                    if self.command is not None else "no command yet")
            self.log.append(("warning", f"{why}: {held}"))
