"""Monte-Carlo ensembles of closed-loop flights on Dask: seeded robustness studies of the laws.

- :func:`load_spec` / :class:`EnsembleSpec`: the YAML spec (:mod:`~kite_ros.ensemble.spec`).
- :func:`run`: the flights, on an embedded LocalCluster, a user's cluster (``client``) or in
  this process; every run's row is the same on each (:mod:`~kite_ros.ensemble.engine`).
- :func:`make_run`, :func:`fly_run`: one run alone, with its full trajectory
  (:mod:`~kite_ros.ensemble.runs`).
- :func:`write_outputs`: CSV/Parquet rows, figures, summary (:mod:`~kite_ros.ensemble.report`).
- ``kite-analyze ensemble --spec FILE --out DIR [--scheduler tcp://host:8786] [--workers N]``.

The names are imported from their modules when first used (PEP 562): importing the package,
or its light :mod:`~kite_ros.ensemble.spec` and :mod:`~kite_ros.ensemble.checks`, does not
import the flights (the control laws, the model, scipy: about 1 s of CPU).
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from kite_ros.ensemble.checks import EnsembleError
    from kite_ros.ensemble.engine import EnsembleResult, connect, package_version, run
    from kite_ros.ensemble.report import summary, wilson_interval, write_outputs
    from kite_ros.ensemble.runs import METRICS, draw, fly_run, make_run, plan, run_task
    from kite_ros.ensemble.spec import EnsembleSpec, SpecError, load_spec

__all__ = ["METRICS", "EnsembleError", "EnsembleResult", "EnsembleSpec", "SpecError", "connect",
           "draw", "fly_run", "load_spec", "make_run", "package_version", "plan", "run",
           "run_task", "summary", "wilson_interval", "write_outputs"]

_MODULES = {
    "checks": ("EnsembleError",),
    "engine": ("EnsembleResult", "connect", "package_version", "run"),
    "report": ("summary", "wilson_interval", "write_outputs"),
    "runs": ("METRICS", "draw", "fly_run", "make_run", "plan", "run_task"),
    "spec": ("EnsembleSpec", "SpecError", "load_spec"),
}
_HOME = {name: module for module, names in _MODULES.items() for name in names}


def __getattr__(name: str) -> Any:
    module = _HOME.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(f"{__name__}.{module}"), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted({*globals(), *__all__})
