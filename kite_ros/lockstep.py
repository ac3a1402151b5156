"""The simulator's clock and the lockstep bookkeeping, free of ROS.

- :class:`SimTimer`: when a periodic timer fires on a clock that jumps (the wind node's).
- :class:`TickSamples`: stamped samples kept, ordered by stamp, until their ``/clock`` tick.
- :class:`WindIntake`: the wind as the simulator and the controller both take it in lockstep,
  so that both fly a tick with the same sample (the newest stamped at or before the tick).
- :class:`Pacer`: when the simulator flies its next publish period and with which wind: pacing
  on the wall clock or at ``real_time_factor``, the ``end_time_s`` hold, the lockstep waits,
  ``/clock`` repeats and time-outs. The node feeds it events with plain numbers (stamps in ns,
  wall times in s from :func:`time.monotonic`) and carries out the :class:`Plan` it returns.
- Times: stamps and sim times in integer ns (:data:`NS` per second), wall times in float s.
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Generic, TypeVar

T = TypeVar("T")

__all__ = ["CLOCK_MODES", "CLOCK_OWNER_WAIT_S", "CLOCK_OWNER_WATCH_S", "NS", "RECORDER_LAG",
           "STALE_COMMAND", "STALE_WIND", "WIND_BUFFER", "Pacer", "PacerConfig", "Period", "Plan",
           "SimTimer", "Throttle", "TickSamples", "WindIntake", "clock_owner_refusal", "stamp_ns"]

NS = 1_000_000_000
"""Nanoseconds per second."""
WIND_BUFFER = 4000
"""Lockstep: most wind samples kept for the ticks to come (80 s at 50 Hz); also the depth of the
``wind`` subscription in lockstep, so that samples running ahead are not lost to the queue. A
player far ahead of a loaded lockstep pair must not push out the sample of a tick still to come:
that tick would wait for ever."""
CLOCK_OWNER_WAIT_S = 0.5
"""Sim mode: wall time (s) a new simulator looks for another ``/clock`` publisher before it
becomes the graph's clock (discovery on loopback usually takes a few hundred ms)."""
CLOCK_OWNER_WATCH_S = 5.0
"""Sim mode: for this long after start-up (wall s) a simulator still yields to another
``/clock`` publisher it discovers late, and stops (a loaded machine discovers slowly)."""
CLOCK_MODES = ("wall", "sim")
STALE_WIND = ("hold", "fallback")
STALE_COMMAND = ("hold", "safe")
CLOCK_REPEAT_S = 0.1
"""Lockstep: while waiting, ``/clock`` is sent again this often (wall s): it is best effort."""
MAX_CATCH_UP_S = 1.0
"""Paced modes: most sim time flown per timer call; a larger backlog is dropped, and said."""
LOCKSTEP_POLL_S = 0.05
"""Lockstep as fast as possible: the timer period (wall s) that starts the run and times out.
The ticks themselves come from the answers; the start, the ``/clock`` repeats
(:data:`CLOCK_REPEAT_S`) and the time-outs need no finer, and each timer wake-up costs the
simulator's executor about 0.3 ms of CPU (at 10 ms that was two wake-ups per tick at 20×)."""
WARNING_PERIOD_S = 5.0
"""Least wall time between two repeated warnings of one kind."""
LOCKSTEP_MATCH_WAIT_S = 5.0
"""Lockstep: the longest wait (wall s, from when the answering nodes are seen) for the writers
to match every subscription the graph shows on their topics; past it the run starts anyway,
and says how many were not matched (one with incompatible QoS never is)."""
RECORDER_LAG = 25
"""Lockstep with ``lockstep_recorder``: the most ticks the recorder's acknowledgement may lag
behind the pending tick. Well under the 100 samples a writer's history keeps for repairs
(``kite_ros.nodes.common.DATA_DEPTH``; a topic has one sample per tick, telemetry and answers
going out after their tick's ``/clock``), so that whatever a lagging recorder still has to
take, or to have resent, is still there: a separate recorder process under load lost ~20 of
1 201 ``/joint_states`` of a fast run to that history before. Enough for the acknowledgements
to be pipelined: the loop waits for none while the recorder keeps up."""
LOCKSTEP_WAIT_WARNING_S = 2.0
"""Lockstep: a wait for answers longer than this (wall s) is said, naming what is missing, and
again every :data:`WARNING_PERIOD_S` (a dead controller or wind node, with a long timeout)."""


def stamp_ns(stamp: Any) -> int:
    """A ROS time message (``sec``, ``nanosec``) in ns."""
    return int(stamp.sec) * NS + int(stamp.nanosec)


def clock_owner_refusal(owners: Sequence[str], done: bool) -> str | None:
    """Sim mode: why a simulator may not own ``/clock``, or None (yet).

    ``owners``: the other ``/clock`` publishers as ``namespace/name`` (an endpoint discovered
    before its node's name has ``_NODE_NAME_UNKNOWN_``: its name is waited for until ``done``).
    One clock owner per graph: two would send time back and forth.
    """
    named = [o for o in owners if "_NODE_NAME_UNKNOWN_" not in o]
    if not owners or (len(named) < len(owners) and not done):
        return None
    return (f"clock_mode: sim, but /clock already has a publisher "
            f"({', '.join(named) or 'a node not yet named'}): one clock owner per graph "
            "(a sim-mode simulator or a player with clock: true); use another ROS_DOMAIN_ID, "
            "or clock_mode: wall")


def _subscription_counts(entries: Sequence[str] | None) -> dict[str, int]:
    """``lockstep_subscriptions``' ``TOPIC=COUNT`` entries as {topic: count}."""
    counts: dict[str, int] = {}
    for entry in entries or ():
        topic, sep, count = entry.partition("=")
        if not sep or not topic.startswith("/") or not count.isdecimal():
            raise ValueError(f"lockstep_subscriptions: {entry!r} is not TOPIC=COUNT (an absolute "
                             "topic name and a count of 0 or more)")
        if topic in counts:
            raise ValueError(f"lockstep_subscriptions: {topic} is given twice")
        counts[topic] = int(count)
    return counts


def _choice(values: Mapping[str, Any], name: str, choices: tuple[str, ...]) -> str:
    value = values[name]
    if value not in choices:
        raise ValueError(f"{name} must be one of {' | '.join(choices)}, got {value!r}")
    return str(value)


class SimTimer:
    """When a timer of ``period_ns`` fires on a clock that jumps (sim time), as rcl's does.

    Made at clock time ``start_ns``, it is due at ``start_ns`` plus each multiple of the period;
    :meth:`due` at a clock time past one or more of them fires it once (the missed calls are
    skipped, as rcl skips them). A clock gone back before the last call restarts it there.
    """

    def __init__(self, start_ns: int, period_ns: int) -> None:
        if period_ns <= 0:
            raise ValueError(f"the period must be positive, got {period_ns} ns")
        self.start_ns, self.period_ns = start_ns, period_ns
        self.next_ns = start_ns + period_ns

    def due(self, now_ns: int) -> bool:
        """Whether the timer fires at clock time ``now_ns`` (ns); if so, it is called now."""
        if now_ns < self.next_ns - self.period_ns:  # the clock went back past the last call
            self.start_ns, self.next_ns = now_ns, now_ns + self.period_ns
            return False
        if now_ns < self.next_ns:
            return False
        calls = (now_ns - self.start_ns) // self.period_ns
        self.next_ns = self.start_ns + (calls + 1) * self.period_ns
        return True


class Throttle:
    """At most one warning of each kind per :data:`WARNING_PERIOD_S` of wall time."""

    def __init__(self) -> None:
        self._last: dict[str, float] = {}

    def __call__(self, kind: str, now: float) -> bool:
        """Whether a warning of ``kind`` may go out at wall time ``now`` (s); if so, noted."""
        if now - self._last.get(kind, -math.inf) < WARNING_PERIOD_S:
            return False
        self._last[kind] = now
        return True


class TickSamples(Generic[T]):
    """A stamp-ordered buffer of at most ``capacity`` samples (stamps in ns).

    A sample whose stamp is already held is a duplicate and not added. Past ``capacity`` the
    oldest sample is dropped and :attr:`overflowed` counts it (``add`` still returns True).
    """

    def __init__(self, capacity: int) -> None:
        if capacity < 1:
            raise ValueError(f"capacity must be at least 1, got {capacity}")
        self.capacity = capacity
        self.overflowed = 0
        """Samples dropped, over the buffer's life, because it was full."""
        self._stamps: list[int] = []
        self._values: list[T] = []

    def __len__(self) -> int:
        return len(self._stamps)

    @property
    def stamps(self) -> tuple[int, ...]:
        """The stamps held, oldest first."""
        return tuple(self._stamps)

    def add(self, stamp_ns: int, value: T) -> bool:
        """Keep ``value`` for its tick; False (and nothing kept) if ``stamp_ns`` is held."""
        i = bisect.bisect_left(self._stamps, stamp_ns)
        if i < len(self._stamps) and self._stamps[i] == stamp_ns:
            return False
        self._stamps.insert(i, stamp_ns)
        self._values.insert(i, value)
        if len(self._stamps) > self.capacity:
            del self._stamps[0], self._values[0]
            self.overflowed += 1
        return True

    def for_tick(self, tick_ns: int, period_ns: int = 0) -> tuple[int, T] | None:
        """The tick's sample as (stamp_ns, value): the newest stamped ≤ ``tick_ns``.

        With ``period_ns`` > 0 it must also be stamped after ``tick_ns - period_ns``; None when
        no sample held qualifies.
        """
        i = bisect.bisect_right(self._stamps, tick_ns) - 1
        if i < 0 or (period_ns > 0 and self._stamps[i] <= tick_ns - period_ns):
            return None
        return self._stamps[i], self._values[i]

    def has_newer(self, tick_ns: int) -> bool:
        """Whether a sample stamped after ``tick_ns`` is held."""
        return bool(self._stamps) and self._stamps[-1] > tick_ns

    def release_before(self, stamp_ns: int) -> int:
        """Drop the samples stamped before ``stamp_ns``; how many were dropped."""
        i = bisect.bisect_left(self._stamps, stamp_ns)
        del self._stamps[:i], self._values[:i]
        return i


class WindIntake:
    """Lockstep: the wind samples (m/s) a node keeps for its ticks.

    The simulator and the controller take the wind through one of these each, so that both fly
    a tick with the same sample: the newest stamped at or before the tick and, with
    ``period_ns`` > 0, after the tick minus that period.
    """

    def __init__(self, period_ns: int = 0, capacity: int = WIND_BUFFER) -> None:
        self.period_ns = period_ns
        self.samples: TickSamples[float] = TickSamples(capacity)
        self._throttle = Throttle()

    def receive(self, stamp: int, speed: float, now: float) -> tuple[bool, str | None]:
        """Keep a (checked) sample for its tick.

        Returns ``(kept, warning)``: ``kept`` is False for a stamp already held (the wind node
        re-sending while sim time stands still; the tick gets the sample held); ``warning``, at
        most every :data:`WARNING_PERIOD_S` of wall time ``now``, says the buffer overflowed.
        """
        dropped = self.samples.overflowed
        if not self.samples.add(stamp, speed):
            return False, None
        if self.samples.overflowed > dropped and self._throttle("overflow", now):
            return True, (f"more than {self.samples.capacity} wind samples ahead of the ticks: "
                          "dropping the oldest")
        return True, None

    def ready(self, tick_ns: int) -> bool:
        """Whether the tick's sample is in."""
        return self.samples.for_tick(tick_ns, self.period_ns) is not None

    def has_newer(self, tick_ns: int) -> bool:
        """Whether a sample stamped after the tick is in."""
        return self.samples.has_newer(tick_ns)

    def take(self, tick_ns: int) -> tuple[float, float] | None:
        """The tick's sample as (speed m/s, age s at the tick), or None if it is not in.

        The samples older than it are released: they serve no later tick.
        """
        sample = self.samples.for_tick(tick_ns, self.period_ns)
        if sample is None:
            return None
        stamp, speed = sample
        self.samples.release_before(stamp)
        return speed, (tick_ns - stamp) / NS


@dataclass(frozen=True)
class PacerConfig:
    """How the simulator's clock runs: the node's parameters of the same names, in s or ns.

    ``period_ns`` is the publish period; ``end_ns`` 0: no end; ``lockstep_wind_period_ns`` 0:
    lockstep does not wait for wind.
    """

    period_ns: int
    clock_mode: str
    real_time_factor: float
    sim_start_ns: int
    end_ns: int
    lockstep: bool
    lockstep_command: bool
    lockstep_wind_period_ns: int
    lockstep_start_delay_s: float
    lockstep_timeout_s: float
    wind_speed: float
    wind_timeout_s: float
    stale_wind: str
    command_timeout_s: float = 0.0
    stale_command: str = "hold"
    lockstep_hold: bool = False
    lockstep_subscriptions: Mapping[str, int] = field(default_factory=dict)
    """Lockstep: subscriptions per topic (fully qualified) that the node's writers must have
    matched before the first tick, as an orchestrator counted them in its own graph."""
    lockstep_recorder: str = ""
    """Lockstep: the topic of a recorder's acknowledgements (the ``/clock`` times it wrote)
    to wait for, at most :data:`RECORDER_LAG` ticks behind; empty: none."""

    @classmethod
    def from_parameters(cls, values: Mapping[str, Any], period_ns: int) -> PacerConfig:
        """From the simulator node's parameter values; ``ValueError`` names a bad one."""
        clock_mode = _choice(values, "clock_mode", CLOCK_MODES)
        lockstep = bool(values["lockstep"])
        if lockstep and clock_mode != "sim":
            raise ValueError("lockstep needs clock_mode: sim")
        if lockstep and not values["lockstep_command"] and not values["lockstep_wind_period_s"]:
            raise ValueError("lockstep with lockstep_command false and lockstep_wind_period_s 0 "
                             "waits for nothing")
        hold = bool(values.get("lockstep_hold", False))
        if hold and not lockstep:
            raise ValueError("lockstep_hold needs lockstep: true")
        recorder = str(values.get("lockstep_recorder", ""))
        if recorder and not lockstep:
            raise ValueError("lockstep_recorder needs lockstep: true")
        return cls(
            period_ns=period_ns, clock_mode=clock_mode,
            real_time_factor=float(values["real_time_factor"]),
            sim_start_ns=round(float(values["sim_start_time_s"]) * NS),
            end_ns=round(float(values["end_time_s"]) * NS), lockstep=lockstep,
            lockstep_command=bool(values["lockstep_command"]),
            lockstep_wind_period_ns=round(float(values["lockstep_wind_period_s"]) * NS),
            lockstep_start_delay_s=float(values["lockstep_start_delay_s"]),
            lockstep_timeout_s=float(values["lockstep_timeout_s"]),
            wind_speed=float(values["wind_speed"]),
            wind_timeout_s=float(values["wind_timeout_s"]),
            stale_wind=_choice(values, "stale_wind", STALE_WIND),
            command_timeout_s=float(values.get("command_timeout_s", 0.0)),
            stale_command=_choice({"stale_command": "hold", **values}, "stale_command",
                                  STALE_COMMAND),
            lockstep_hold=hold,
            lockstep_subscriptions=_subscription_counts(values.get("lockstep_subscriptions")),
            lockstep_recorder=recorder)

    @property
    def speed(self) -> float:
        """Sim seconds per wall second of the paced modes (0: as fast as possible)."""
        return 1.0 if self.clock_mode == "wall" else self.real_time_factor

    @property
    def timer_period_s(self) -> float:
        """The node's timer period (wall s): a period, a scaled one, or 0 (as fast as it can)."""
        period = self.period_ns / NS
        if self.speed > 0:
            return period / self.speed
        return LOCKSTEP_POLL_S if self.lockstep else 0.0


@dataclass(frozen=True)
class Period:
    """One publish period to fly: integrate it at ``wind`` (m/s), then publish the state.

    ``index``: the state's number (periods since the initial state); ``stamp_ns``: its stamp;
    ``wind_stale``: whether the wind was stale when it was chosen; ``command_stale``: whether
    the bridle commands had stopped (``command_timeout_s``); ``waited_for``: lockstep, the
    answers it was flown without, after ``lockstep_timeout_s`` (empty when all came).
    """

    index: int
    stamp_ns: int
    wind: float
    wind_stale: bool
    command_stale: bool = False
    waited_for: tuple[str, ...] = ()


@dataclass
class Plan:
    """What the node does after an event, in this order.

    Attributes
    ----------
    log
        ``(level, text)`` lines to log (``info``, ``warning``), already throttled.
    publish
        Publish the current state again (its stamp :attr:`Pacer.tick_ns`): the lockstep start.
    periods
        The periods to fly and publish, oldest first.
    clock
        Send ``/clock`` at :attr:`Pacer.tick_ns` again (lockstep, still waiting).
    hold
        Stop the timer: ``end_time_s`` is reached, nothing happens until it is raised.
    resume
        Start the timer again (``end_time_s`` was raised).

    """

    log: list[tuple[str, str]] = field(default_factory=list)
    publish: bool = False
    periods: list[Period] = field(default_factory=list)
    clock: bool = False
    hold: bool = False
    resume: bool = False
    safe_command: bool = False
    """The commands stopped and ``stale_command`` is ``safe``: command the safe δ and r now."""


class Pacer:
    """When the simulator flies its next period, and with which wind.

    - Wall clock: one period per period of wall time; stamps are wall time from ``wall_ns``
      (the node's clock at start-up). Sim clock: stamps from ``sim_start_ns``, at
      ``real_time_factor`` (0: one period per timer call). A paced mode behind the wall flies
      up to :data:`MAX_CATCH_UP_S` of its backlog per call, then drops the rest and says so.
    - ``end_ns``: the state held is the last one at or before that much sim time; the timer
      stops (:attr:`Plan.hold`) until :meth:`reconfigure` raises it (paced modes fly on without a
      backlog; on the wall clock the stamps skip the hold, staying wall time).
    - Lockstep (sim clock): the first state goes out ``lockstep_start_delay_s`` after the
      answering publishers are seen and, with ``lockstep_hold``, after the hold is released
      (:meth:`reconfigure` with it false; both said), once the node's writers have matched
      every subscription the graph shows and the ``lockstep_subscriptions`` an orchestrator
      counted (at most :data:`LOCKSTEP_MATCH_WAIT_S` later; said if not). Each next period
      waits for a stamped command at or after the pending tick (``lockstep_command``) and, with
      ``lockstep_wind_period_ns``, the tick's wind sample; meanwhile ``/clock`` is repeated
      every :data:`CLOCK_REPEAT_S`, a wait past :data:`LOCKSTEP_WAIT_WARNING_S` is said (what
      is missing, throttled), and after ``lockstep_timeout_s`` it flies on with what it has and
      says so (throttled). With ``lockstep_recorder`` a period also waits until the recorder
      has written the tick :data:`RECORDER_LAG` ticks before (:meth:`on_recorded`), so that a
      recorder that lags holds the loop back instead of losing messages.
    - Commands: none for ``command_timeout_s`` of sim time after one came is stale: said
      once, flagged on each period, then held or (``stale_command: safe``) replaced by the
      node's safe command (:attr:`Plan.safe_command`) until the next one.
    - Wind: in lockstep a period is flown with its tick's sample (:class:`WindIntake`); with
      none (none yet, or a time-out), and out of lockstep, with the latest wind received;
      ``wind_speed`` before the first. Older than ``wind_timeout_s`` it is stale: said once,
      then held or (``stale_wind: fallback``) replaced by ``wind_speed``.
    """

    def __init__(self, config: PacerConfig, now: float, wall_ns: int) -> None:
        self.config = config
        self.published = 0
        """Periods flown since the initial state."""
        self.started = not config.lockstep
        """Whether the initial state is out (lockstep starts once the answering nodes are in)."""
        self.holding = False
        """Whether the timer is stopped at ``end_ns``."""
        self.wind_stale = False
        self.command_stale = False
        """Whether the bridle commands stopped for ``command_timeout_s`` (sim time)."""
        self._command_received_ns: int | None = None  # sim time (since start) of the last one
        self.timeouts = 0
        """Lockstep: periods flown without their answer."""
        self.intake = WindIntake(config.lockstep_wind_period_ns)
        self._epoch_ns = config.sim_start_ns if config.clock_mode == "sim" else wall_ns
        # Wall time of the initial state: now on the wall clock; in sim mode at the first timer
        # call (lockstep: at the start), so that start-up does not count as lag.
        self._wall0: float | None = now if config.clock_mode == "wall" else None
        self._wind = config.wind_speed
        self._wind_received_ns: int | None = None  # sim time (since start) of the last one
        self._answer_ns = -1  # lockstep: the newest stamp of a command received
        self._recorded_ns = -1  # lockstep_recorder: the newest tick the recorder wrote
        self._found_at: float | None = None  # lockstep: when the answering nodes were seen
        self._hold_said = False  # lockstep_hold: whether the hold has been said
        self._waiting_since = 0.0
        self._clock_sent = 0.0
        self._throttle = Throttle()

    @property
    def tick_ns(self) -> int:
        """Stamp (ns) of the state published last: in lockstep, the tick waiting for answers."""
        return self._epoch_ns + self.published * self.config.period_ns

    # Events --------------------------------------------------------------------------------

    def on_timer(self, now: float, answerers: tuple[int, ...] = (0, 0),
                 unmatched: Callable[[Mapping[str, int]], int] | None = None) -> Plan:
        """The node's timer fired at wall time ``now``.

        ``answerers``: lockstep, before the start: how many publishers the stamped command, the
        wind and (a third count) the recorder's acknowledgements have (the run starts once those
        it waits for are there). ``unmatched(expected)``:
        how many subscriptions on the node's topics its writers have not matched yet, of those
        the graph shows or, if more, of ``expected`` (``lockstep_subscriptions``, given by the
        Pacer) per topic (the run waits for them, at most :data:`LOCKSTEP_MATCH_WAIT_S`); asked
        only when the run could start otherwise, since it queries the graph.
        """
        c, plan = self.config, Plan()
        if c.lockstep:
            self._lockstep(plan, now, answerers, unmatched)
        elif c.speed == 0:
            if not self._holding_at_end(plan):
                self._fly(plan, now)
        else:
            if self._wall0 is None:
                self._wall0 = now
            target_ns = (now - self._wall0) * c.speed * NS
            budget = max(1, round(MAX_CATCH_UP_S * NS / c.period_ns))
            while (self.published + 1) * c.period_ns <= target_ns and budget > 0:
                if self._holding_at_end(plan):
                    return plan
                self._fly(plan, now)
                budget -= 1
            if (self.published + 1) * c.period_ns <= target_ns:
                self._reanchor_wall(now)
                if self._throttle("slow", now):
                    plan.log.append(("warning", "cannot keep up with the requested speed: the "
                                                "simulation runs slower"))
        return plan

    def on_command(self, stamp: int, now: float) -> Plan:
        """A stamped bridle command (stamp in ns) came in: it answers the ticks up to its stamp."""
        self._answer_ns = max(self._answer_ns, stamp)
        plan = Plan()
        self._lockstep(plan, now)
        return plan

    def on_recorded(self, stamp: int, now: float) -> Plan:
        """``lockstep_recorder``: the recorder wrote the ``/clock`` tick ``stamp`` (ns)."""
        self._recorded_ns = max(self._recorded_ns, stamp)
        plan = Plan()
        self._lockstep(plan, now)
        return plan

    def command_received(self) -> Plan:
        """A bridle command (on any command topic) came in: the commands are fresh again."""
        plan = Plan()
        self._command_received_ns = self.published * self.config.period_ns
        if self.command_stale:
            self.command_stale = False
            plan.log.append(("info", "bridle commands are back"))
        return plan

    def on_wind(self, stamp: int, speed: float, now: float) -> Plan:
        """A (checked) wind message came in: ``speed`` m/s, stamped ``stamp`` ns."""
        plan = Plan()
        if self.config.lockstep:
            kept, warning = self.intake.receive(stamp, speed, now)
            if warning is not None:
                plan.log.append(("warning", warning))
            if not kept:
                return plan  # a duplicate: its tick gets the sample already held
        self._wind = speed
        self._wind_received_ns = self.published * self.config.period_ns
        if self.wind_stale:
            self.wind_stale = False
            plan.log.append(("info", f"wind messages are back ({speed:g} m/s)"))
        self._lockstep(plan, now)
        return plan

    def reconfigure(self, config: PacerConfig, now: float) -> Plan:
        """The live parameters changed (the read-only ones are as before)."""
        was_held = self.config.lockstep_hold
        self.config, plan = config, Plan()
        if config.lockstep_hold != was_held:
            if self.started:
                plan.log.append(("warning", f"lockstep_hold = {config.lockstep_hold}: the run "
                                            "has started, there is no first tick to hold"))
            elif config.lockstep_hold:
                self._hold_said = False  # said at the next timer call
            else:
                plan.log.append(("info", "lockstep: the hold is released (lockstep_hold = "
                                         "false); starting once the answering nodes are in"))
        if self.holding and not self._holding_at_end(plan):
            self.holding = False
            plan.log.append(("info", f"end_time_s = {config.end_ns / NS:g} s: flying on"))
            self._reanchor_wall(now)
            plan.resume = True
        return plan

    # The machine ---------------------------------------------------------------------------

    def _lockstep(self, plan: Plan, now: float, answerers: tuple[int, ...] | None = None,
                  unmatched: Callable[[Mapping[str, int]], int] | None = None) -> None:
        c = self.config
        if not c.lockstep:
            return
        if not self.started:
            if answerers is None:
                return  # only the timer starts the run: it knows who is there
            if c.lockstep_hold:
                self._found_at = None  # the start delay counts from the release
                if not self._hold_said:
                    self._hold_said = True
                    plan.log.append(("info", "lockstep: holding the first tick until "
                                             "lockstep_hold is set false"))
                return
            commands, winds, *recorders = answerers
            if ((c.lockstep_command and commands == 0)
                    or (c.lockstep_wind_period_ns and winds == 0)
                    or (c.lockstep_recorder and not sum(recorders))):
                return
            # They may not have matched each other yet (the controller the wind node, say): a
            # sample published before that match is lost, and its tick never answered.
            if self._found_at is None:
                self._found_at = now
            waited = now - self._found_at
            if waited < c.lockstep_start_delay_s:
                return
            # A subscription in the graph that a writer has not matched yet (the recorder's,
            # say) would lose the samples before the match (volatile durability).
            left = 0 if unmatched is None else unmatched(c.lockstep_subscriptions)
            if left and waited < LOCKSTEP_MATCH_WAIT_S:
                return
            self.started = True
            self._wall0 = self._waiting_since = self._clock_sent = now
            plan.log.append(("info", "lockstep: answering nodes found, starting") if not left
                            else ("warning", f"lockstep: answering nodes found, starting with "
                                             f"{left} subscription(s) in the graph not "
                                             f"matched after {waited:.1f} s"))
            plan.publish = True
            return
        if self._holding_at_end(plan):
            return
        if c.speed > 0 and self._wall0 is not None:  # paced: not ahead of the wall
            if (self.published + 1) * c.period_ns > (now - self._wall0) * c.speed * NS:
                return
        if not self._answered():
            waited = now - self._waiting_since
            if waited < c.lockstep_timeout_s:
                if waited >= LOCKSTEP_WAIT_WARNING_S and self._throttle("waiting", now):
                    plan.log.append((
                        "warning",
                        f"lockstep: waiting {waited:.1f} s so far for "
                        f"{' and '.join(self.waiting_for)} at t = {self.tick_ns / NS:.3f} s "
                        f"(lockstep_timeout_s = {c.lockstep_timeout_s:g} s)"))
                if now - self._clock_sent >= CLOCK_REPEAT_S:
                    plan.clock = True
                    self._clock_sent = now
                return
            self.timeouts += 1
            missing = self.waiting_for
            if self._throttle("timeout", now):
                plan.log.append((
                    "warning",
                    f"lockstep: no answer within {c.lockstep_timeout_s:g} s at t = "
                    f"{self.tick_ns / NS:.3f} s; going on with the last command and wind "
                    f"({self.timeouts} time-outs so far)"))
            self._fly(plan, now, missing)
        else:
            self._fly(plan, now)
        self._waiting_since = now

    @property
    def waiting_for(self) -> tuple[str, ...]:
        """Lockstep: the answers the pending tick still lacks (topic names); () otherwise."""
        c = self.config
        if not (c.lockstep and self.started):
            return ()
        missing = []
        if c.lockstep_command and self._answer_ns < self.tick_ns:
            missing.append("a bridle_angle_cmd/stamped stamped at or after the tick")
        if c.lockstep_wind_period_ns and not self.intake.ready(self.tick_ns):
            missing.append("the tick's wind sample")
        behind_ns = self.tick_ns - RECORDER_LAG * c.period_ns
        if c.lockstep_recorder and behind_ns >= self._epoch_ns and self._recorded_ns < behind_ns:
            missing.append(f"the recorder's acknowledgement of t = {behind_ns / NS:.3f} s on "
                           f"{c.lockstep_recorder}")
        return tuple(missing)

    def _answered(self) -> bool:
        return not self.waiting_for

    def _holding_at_end(self, plan: Plan) -> bool:
        """Whether the next period would pass ``end_ns``; if so the timer stops."""
        c = self.config
        if not c.end_ns or (self.published + 1) * c.period_ns <= c.end_ns:
            return False
        if not self.holding:
            self.holding = plan.hold = True
            plan.log.append(("info", f"end_time_s = {c.end_ns / NS:g} s reached: holding the "
                                     f"state of t = {self.published * c.period_ns / NS:g} s "
                                     "(raise end_time_s to fly on)"))
        return True

    def _reanchor_wall(self, now: float) -> None:
        """Paced modes: count wall time from the state published last (no backlog).

        On the wall clock the stamps move on by the wall time skipped, so they stay wall time.
        """
        speed = self.config.speed
        if speed == 0:
            return
        wall0 = now - self.published * self.config.period_ns / NS / speed
        if self.config.clock_mode == "wall" and self._wall0 is not None:
            self._epoch_ns += round((wall0 - self._wall0) * NS)
        self._wall0 = wall0

    def _fly(self, plan: Plan, now: float, waited_for: tuple[str, ...] = ()) -> None:
        wind = self._wind_for_period(plan)
        self._check_command(plan)
        self.published += 1
        plan.periods.append(Period(self.published, self.tick_ns, wind, self.wind_stale,
                                   self.command_stale, waited_for))
        self._clock_sent = now

    def _check_command(self, plan: Plan) -> None:
        """Mark the commands stale once none came for ``command_timeout_s`` of sim time.

        Before the first command the node flies its initial one: that is not stale.
        """
        c = self.config
        if self.command_stale or c.command_timeout_s <= 0 or self._command_received_ns is None:
            return
        age_s = (self.published * c.period_ns - self._command_received_ns) / NS
        if age_s <= c.command_timeout_s:
            return
        self.command_stale = True
        plan.safe_command = c.stale_command == "safe"
        plan.log.append(("warning", f"no bridle command for {c.command_timeout_s:g} s: " + (
            "going to the safe command (safe_delta_deg; r: the kite's)" if plan.safe_command
            else "holding the last one")))

    def _wind_for_period(self, plan: Plan) -> float:
        """The wind for the next period: in lockstep the tick's sample, else the latest."""
        c = self.config
        sample = self.intake.take(self.tick_ns) if c.lockstep else None
        if sample is not None:
            wind, age_s = sample
        elif self._wind_received_ns is None:
            return self._wind  # wind_speed until the first message
        else:
            wind = self._wind
            age_s = (self.published * c.period_ns - self._wind_received_ns) / NS
        if c.wind_timeout_s > 0 and age_s > c.wind_timeout_s:
            if not self.wind_stale:
                self.wind_stale = True
                what = (f"holding {wind:g} m/s" if c.stale_wind == "hold"
                        else f"falling back to wind_speed = {c.wind_speed:g} m/s")
                plan.log.append(("warning", f"no wind message for {c.wind_timeout_s:g} s: {what}"))
            if c.stale_wind == "fallback":
                return c.wind_speed
        return wind
