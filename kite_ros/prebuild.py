"""``python -m kite_ros.prebuild``: build the default compiled kernels once, at installation.

The kernels are built lazily, at their first use, and cached under ``$KITE_ROS_CACHE``
(:func:`kite_ros.compiled.cache_dir`). The set-up step of the Makefile runs this module once, so
that a user's first ``make run`` or first ensemble does not pay numba's and gcc's first builds.
Any other kernel (another law, aerodynamic model or kernel choice) is still built at its
first use.

What is built, by flying the defaults for one short while (the same code paths, hence the same
kernels):

- ``make run``'s laws (:data:`kite_ros.scenario.COMPARED_LAWS`) with :func:`kite_ros.control.fly`
  on the Table 1 kite: the scalar model's C kernels (:mod:`kite_ros.scalar_c`);
- each shipped ensemble spec (``config/ensemble_*.yaml``), each of its laws, one run on the
  default kernel (``KITE_ROS_KERNEL``, else numba): the numba flight kernel and the laws'
  compiled updates (:mod:`kite_ros.compiled`).
"""

from __future__ import annotations

import functools
import sys
import time
from collections.abc import Callable, Sequence

import yaml

#: A short flight builds the same kernels as a long one: they depend on the law, the kite's
#: aerodynamic model and whether r is a control, not on the flight's length (s).
SHORT = 1.0


def steps() -> list[tuple[str, Callable[[], object]]]:
    """The short flights of the defaults (module doc): (name, flight) each."""
    from kite_ros.control import fly
    from kite_ros.ensemble import load_spec, run_task
    from kite_ros.model import KiteParams
    from kite_ros.ros_env import config_dir
    from kite_ros.scenario import COMPARED_LAWS

    flights: list[tuple[str, Callable[[], object]]] = [
        (f"fly {law}", functools.partial(fly, KiteParams(), law, 7.0, SHORT))
        for law in COMPARED_LAWS]
    for path in sorted(config_dir().glob("ensemble_*.yaml")):
        raw = yaml.safe_load(path.read_text())
        spec = load_spec({**raw, "runs": 1, "duration": SHORT,
                          "settle_time": min(raw.get("settle_time", 0.0), SHORT / 2)})
        flights += [(f"{path.name} {law}", functools.partial(run_task, spec, law, [0]))
                    for law in spec.laws]
    return flights


def build(say: bool = True) -> list[str]:
    """Fly :func:`steps`, building their kernels; each step's name and CPU time (s).

    The CPU time is this process's; gcc's (child processes) is not in it.
    """
    from kite_ros.compiled import cache_dir

    if say:
        print(f"kite_ros.prebuild: kernels to {cache_dir()}", flush=True)
    done = []
    for name, flight in steps():
        started = time.process_time()
        flight()
        done.append(f"{name}: {time.process_time() - started:.1f} s")
        if say:
            print(f"kite_ros.prebuild: {done[-1]}", flush=True)
    return done


def main(argv: Sequence[str] | None = None) -> int:
    """Build the default kernels (module doc); no arguments."""
    args = list(sys.argv[1:] if argv is None else argv)
    if args:
        print("usage: python -m kite_ros.prebuild  (no arguments)", file=sys.stderr)
        return 2
    build()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
