"""A fleet of kites flown together: N kite simulations stepped by one batch RK4. No ROS.

- :func:`namespaces`: kite k (1-based) lives in the ROS namespace ``/kite<k>``; its topics are a
  single kite's (``/kite2/pose``, ``/kite2/bridle_angle_cmd/stamped``, …).
- :class:`FleetSimulation`: N :class:`~kite_ros.simulation.KiteSimulation` objects (motor,
  flight states, freezing, snapshots: one implementation) whose physics steps are integrated
  together by :func:`kite_ros.model.rk4_step` on numpy arrays, one element per kite. Each kite
  ends bit for bit where its own scalar simulation would (``test/test_fleet.py`` checks it).
- :func:`kite_winds`: the wind of each kite: one field for all, or per-kite turbulence and
  anemometer noise with seeds ``seed + k - 1`` and ``noise_seed + k - 1`` (kite 1 flies the
  single kite's seeds).
- :func:`controller_configs`: one :class:`~kite_ros.control_loop.ControllerConfig` per kite, the
  same but for each kite's ``altitude_setpoints`` entry.
- SI units, radians; frame ``world`` as for one kite.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from kite_ros.control_loop import ControllerConfig, build_config
from kite_ros.model import Bridle, rk4_step
from kite_ros.simulation import KiteSimulation
from kite_ros.wind import Anemometer, WindProfile

__all__ = ["MAX_KITES", "FleetSimulation", "controller_configs", "kite_winds", "namespaces",
           "stack_bridles"]

MAX_KITES = 1000
"""Most kites one fleet flies (a bound on what a parameter may ask, not a measured limit)."""


def namespaces(kites: int, prefix: str = "kite") -> list[str]:
    """The kites' namespaces, ``/kite1`` … ``/kite<kites>``; ``ValueError`` outside 1..MAX."""
    if not 1 <= kites <= MAX_KITES:
        raise ValueError(f"kites must be within [1, {MAX_KITES}], got {kites}")
    return [f"/{prefix}{k}" for k in range(1, kites + 1)]


def kite_winds(profile: WindProfile, noise_std: float, noise_seed: int, kites: int,
               per_kite: bool) -> list[tuple[WindProfile, Anemometer]]:
    """Each kite's wind profile and anemometer, kite 1 first.

    ``per_kite`` false: one wind field (the same profile for all) and one noise sequence each,
    all seeded ``noise_seed``. True: kite k's profile has ``seed + k - 1`` (profiles with a
    ``seed``: turbulence; others stay one field) and its anemometer ``noise_seed + k - 1``.
    """
    out = []
    has_seed = any(f.name == "seed" for f in dataclasses.fields(profile))  # type: ignore[arg-type]
    for k in range(kites):
        own: Any = profile
        if per_kite and has_seed:
            own = dataclasses.replace(own, seed=own.seed + k)
        out.append((own, Anemometer(noise_std, noise_seed + k if per_kite else noise_seed)))
    return out


def stack_bridles(bridles: Sequence[Bridle]) -> Bridle:
    """Many kites' bridles as one with an array per field (``l`` None when all are fixed)."""
    numbers = np.array([(*b[:6], b.l_rate, b.l_accel) for b in bridles], dtype=float).T
    lengths = [b.l for b in bridles]
    fixed = [length is None for length in lengths]
    if any(fixed) and not all(fixed):
        raise ValueError("a fleet's kites must all have a winch, or none")
    delta, r, delta_rate, delta_accel, r_rate, r_accel, l_rate, l_accel = numbers
    return Bridle(delta, r, delta_rate, delta_accel, r_rate, r_accel,
                  None if fixed[0] else np.array(lengths, dtype=float), l_rate, l_accel)


class FleetSimulation:
    """N kites stepped together; each is a :class:`KiteSimulation` of its own.

    Parameters
    ----------
    kites
        The kites' simulations, kite 1 first: one ``params`` and one ``dt`` for all.

    """

    def __init__(self, kites: Sequence[KiteSimulation]) -> None:
        if not kites:
            raise ValueError("a fleet needs at least one kite")
        first = kites[0]
        if any(k.params != first.params or k.dt != first.dt for k in kites):
            raise ValueError("a fleet's kites share their params and physics step")
        self.kites = list(kites)
        self.params = first.params
        self.dt = first.dt

    def advance(self, steps: int, winds: Sequence[float]) -> None:
        """Integrate ``steps`` physics steps, kite i's wind held at ``winds[i]`` (m/s).

        What :meth:`KiteSimulation.advance` does for one kite, the RK4 of all the kites that are
        not frozen done at once on arrays.
        """
        if len(winds) != len(self.kites):
            raise ValueError(f"{len(winds)} winds for {len(self.kites)} kites")
        for sim, wind in zip(self.kites, winds, strict=True):
            sim.wind = float(wind)
        for _ in range(steps):
            started = [(sim, sim.begin_step()) for sim in self.kites]
            live = [(sim, b) for sim, b in started if b is not None]
            if not live:
                continue
            x = tuple(np.array(v) for v in zip(*(sim.state for sim, _ in live), strict=True))
            bridles = tuple(stack_bridles([b[j] for _, b in live]) for j in range(3))
            w = np.array([sim.wind for sim, _ in live])
            x1 = rk4_step(self.params, x, self.dt, bridles, (w, w, w), np)  # type: ignore[arg-type]
            for i, (sim, b) in enumerate(live):
                sim.end_step((x1[0][i], x1[1][i], x1[2][i], x1[3][i]), b)


def controller_configs(values: Mapping[str, Any]) -> list[ControllerConfig]:
    """Each kite's controller configuration from the fleet controller's parameters, kite 1 first.

    The controller's parameters (:func:`kite_ros.control_loop.build_config`) plus ``kites`` and
    ``altitude_setpoints`` (m, one per kite; empty or None: ``altitude_setpoint`` for all).
    ``ValueError`` names the offending parameter.
    """
    kites = int(values["kites"])
    namespaces(kites)
    given = values.get("altitude_setpoints")
    if given is None or len(given) == 0:
        return [build_config(values)] * kites
    if len(given) != kites:
        raise ValueError(f"altitude_setpoints must hold one setpoint per kite ({kites}), got "
                         f"{len(given)}")
    try:
        return [build_config({**values, "altitude_setpoint": float(s)}) for s in given]
    except ValueError as error:
        raise ValueError(f"altitude_setpoints: {error}") from None
