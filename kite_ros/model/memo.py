"""Memoised pure functions of frozen parameters (no ROS).

- :func:`memoized`: :func:`functools.lru_cache` for the solves that the laws, the studies and
  the tests repeat with the same arguments (operating points, gains, equilibria): a flight in a
  steady wind asks the same question every control period, and every flight of a study starts
  from the same equilibrium and builds the same gain-table rows.
- Only for functions whose result depends on their arguments alone and is immutable (frozen
  dataclasses, tuples, floats, read-only arrays): a hit returns the very object computed
  before.
- Arguments that cannot be hashed (a :class:`~kite_ros.aero.TabulatedAero`'s arrays) are
  computed every time, as without the cache.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any, TypeVar

__all__ = ["memoized"]

F = TypeVar("F", bound=Callable[..., Any])


def memoized(maxsize: int) -> Callable[[F], F]:
    """Decorate a pure function with an LRU cache of ``maxsize`` results (see the module)."""

    def wrap(function: F) -> F:
        cached = functools.lru_cache(maxsize=maxsize)(function)

        @functools.wraps(function)
        def call(*args: Any, **kwargs: Any) -> Any:
            try:
                hash((args, tuple(kwargs.items())))
            except TypeError:
                return function(*args, **kwargs)
            return cached(*args, **kwargs)

        call.cache_clear = cached.cache_clear  # type: ignore[attr-defined]
        call.cache_info = cached.cache_info  # type: ignore[attr-defined]
        return call  # type: ignore[return-value]

    return wrap
