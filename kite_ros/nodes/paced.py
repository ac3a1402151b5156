"""The shell shared by the simulator nodes: a :class:`~kite_ros.lockstep.Pacer`'s plans done.

- :class:`PacedNode`: what a :class:`~kite_ros.lockstep.Plan` says, in its order (log, safe
  command, start, periods, ``/clock`` repeats, timer hold and resume), for the single simulator
  (:mod:`kite_ros.nodes.simulator`) and the fleet (:mod:`kite_ros.nodes.fleet_simulator`).
- A period is integrated (:meth:`PacedNode._advance`), a kite that froze in it is said once,
  and the state is published (:meth:`PacedNode._publish`); stamps in ns of the node's clock.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Any

from rclpy.time import Time
from rosgraph_msgs.msg import Clock

from kite_ros.lockstep import Pacer, Period, Plan, stamp_ns
from kite_ros.nodes.common import KiteNode, log_lines, topic_qos
from kite_ros.simulation import KiteSimulation
from kite_ros.simulator_config import FROZEN

__all__ = ["PacedNode"]


class PacedNode(KiteNode):
    """A node whose periods a :class:`Pacer` decides; subclasses set the attributes below.

    ``_pacer``, ``_timer`` (the pacer's), ``_clock_pub`` (``/clock``, None on the wall clock)
    and :meth:`_simulations`, :meth:`_advance`, :meth:`_publish`, :meth:`_command_safe`.
    """

    _pacer: Pacer
    _timer: Any
    _clock_pub: Any = None
    _recorded_sub: Any = None

    def __init__(self, name: str) -> None:
        super().__init__(name)
        self._clock_msg = Clock()  # refilled for each tick: publish copies it
        self._frozen_logged: set[int] = set()
        self._telemetry_due = False  # the next state carries the telemetry, whatever its index

    # What a subclass flies -------------------------------------------------------------------

    def _simulations(self) -> Sequence[tuple[str, KiteSimulation]]:
        """Each kite's name in the log and its simulation."""
        raise NotImplementedError

    def _advance(self, period: Period) -> None:
        """Integrate one period."""
        raise NotImplementedError

    def _publish(self, index: int, ns: int, wind_stale: bool = False,
                 command_stale: bool = False, waiting_for: tuple[str, ...] = ()) -> None:
        """Publish state number ``index``, stamped ``ns``, with the pacer's flags."""
        raise NotImplementedError

    def _command_safe(self) -> None:
        """The commands stopped (``stale_command: safe``): command the safe ones."""
        raise NotImplementedError

    def _restarted(self) -> None:
        """The kites were reset (``~/reset``): the next state says at once that they fly.

        A flight that froze again within one telemetry period would otherwise go out frozen
        only; a new freeze is logged again.
        """
        self._frozen_logged.clear()
        self._telemetry_due = True

    def _telemetry(self, index: int, every: int, waiting_for: tuple[str, ...]) -> bool:
        """Whether state ``index`` carries the telemetry.

        Every ``every``-th does, and each while lockstep waits, and the first after a reset.
        """
        due, self._telemetry_due = self._telemetry_due, False
        return due or index % every == 0 or bool(waiting_for)

    # The recorder's acknowledgements (``lockstep_recorder``) --------------------------------

    def _subscribe_recorder(self) -> None:
        """Subscribe to the recorder's acknowledgements, if the pacer waits for them."""
        topic = self._pacer.config.lockstep_recorder
        if topic:
            self._recorded_sub = self.create_subscription(Clock, topic, self._on_recorded,
                                                          topic_qos())

    def _recorders(self) -> int:
        """How many publishers the acknowledgements have (0 without ``lockstep_recorder``)."""
        return 0 if self._recorded_sub is None else self._recorded_sub.get_publisher_count()

    def _on_recorded(self, message: Clock) -> None:
        self._carry_out(self._pacer.on_recorded(stamp_ns(message.clock), time.monotonic()))

    # What the pacer says -------------------------------------------------------------------

    def _carry_out(self, plan: Plan) -> None:
        log_lines(self.get_logger(), plan.log)
        if plan.safe_command:
            self._command_safe()
        if plan.publish:
            self._publish(self._pacer.published, self._pacer.tick_ns, self._pacer.wind_stale)
        for period in plan.periods:
            self._fly(period)
        if plan.clock:
            self._repeat_tick()
        if plan.hold:
            self._timer.cancel()
        if plan.resume:
            self._timer.reset()

    def _fly(self, period: Period) -> None:
        self._advance(period)
        for i, (name, sim) in enumerate(self._simulations()):
            if sim.frozen is not None and i not in self._frozen_logged:
                self._frozen_logged.add(i)
                self.get_logger().error(
                    f"{name} frozen at t = {sim.t:.3f} s: {FROZEN[sim.frozen]}; the last valid "
                    "state is held (call the ~/reset service to fly again)")
        self._publish(period.index, period.stamp_ns, period.wind_stale, period.command_stale,
                      period.waited_for)

    def _repeat_tick(self) -> None:
        """Lockstep, still waiting: the pending tick again, for a late subscriber."""
        self._publish_clock(self._pacer.tick_ns)

    def _publish_clock(self, ns: int) -> None:
        if self._clock_pub is not None:
            self._clock_msg.clock = Time(nanoseconds=ns).to_msg()
            self._clock_pub.publish(self._clock_msg)
