"""Lockstep bookkeeping, free of ROS: the stamped samples waiting for their ``/clock`` tick.

In lockstep each tick t_k is answered from *its* sample: the newest one stamped at or before
t_k (and, with a sample period > 0, after t_k minus that period). Samples can arrive ahead of
their tick (a player faster than the lockstep pair, a burst after a stall) or out of order;
:class:`TickSamples` keeps them ordered by stamp until their tick has passed. The controller
and the simulator both use it for the wind, so that they fly the same sample at each tick.
"""

from __future__ import annotations

import bisect
from typing import Generic, TypeVar

T = TypeVar("T")

__all__ = ["TickSamples"]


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
