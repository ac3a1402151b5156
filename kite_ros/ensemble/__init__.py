"""Monte-Carlo ensembles of closed-loop flights on Dask: seeded robustness studies of the laws.

- :func:`load_spec` / :class:`EnsembleSpec`: the YAML spec (:mod:`~kite_ros.ensemble.spec`).
- :func:`run`: the flights, on an embedded LocalCluster, a user's cluster (``client``) or in
  this process; every run's row is the same on each (:mod:`~kite_ros.ensemble.engine`).
- :func:`make_run`, :func:`fly_run`: one run alone, with its full trajectory
  (:mod:`~kite_ros.ensemble.runs`).
- :func:`write_outputs`: CSV/Parquet rows, figures, summary (:mod:`~kite_ros.ensemble.report`).
- ``kite-analyze ensemble --spec FILE --out DIR [--scheduler tcp://host:8786] [--workers N]``.
"""

from kite_ros.ensemble.engine import EnsembleError, EnsembleResult, connect, package_version, run
from kite_ros.ensemble.report import summary, wilson_interval, write_outputs
from kite_ros.ensemble.runs import METRICS, draw, fly_run, make_run, plan, run_task
from kite_ros.ensemble.spec import EnsembleSpec, SpecError, load_spec

__all__ = ["METRICS", "EnsembleError", "EnsembleResult", "EnsembleSpec", "SpecError", "connect",
           "draw", "fly_run", "load_spec", "make_run", "package_version", "plan", "run",
           "run_task", "summary", "wilson_interval", "write_outputs"]
