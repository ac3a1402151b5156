"""Running an ensemble: its tasks in this process, on an embedded LocalCluster, or on a cluster.

- :func:`run` submits the tasks of :func:`~kite_ros.ensemble.runs.plan` to a Dask client (the
  one given, or a LocalCluster on 127.0.0.1 made for the run), or runs them here
  (``serial=True``); the rows come back in plan order, so they are the same wherever they
  ran. A worker that dies loses nothing: the scheduler runs its tasks again elsewhere.
- :func:`connect` reaches a scheduler (``tcp://host:8786``) and checks that every worker has
  this version of kite_ros; :class:`EnsembleError` says what is wrong in one line.
- The kernel of the batched flights (``kernel``, else ``KITE_ROS_KERNEL``, else ``auto``; see
  :func:`kite_ros.compiled.kernel_choice`) goes with every task, and every worker must fly the
  one this client would: a worker that would fall back to another (no numba, no C compiler)
  is an :class:`EnsembleError` before any task runs, so the rows stay the same wherever they
  ran.
"""

from __future__ import annotations

import importlib.metadata
import logging
import math
import os
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any

from kite_ros.compiled import CompileError, kernel_choice
from kite_ros.control.fly import PHYSICS_DT
from kite_ros.ensemble.checks import EnsembleError, kernel_name
from kite_ros.ensemble.runs import plan, run_task
from kite_ros.ensemble.spec import EnsembleSpec

__all__ = ["EnsembleError", "EnsembleResult", "check_workers", "connect", "kernel_name",
           "local_cluster", "package_version", "run"]

#: Retries of a task that raised (a worker that dies is handled by the scheduler itself).
RETRIES = 2
#: The embedded LocalCluster's Dask settings that cost CPU and serve nothing here: the
#: workers' statistical profiler (a stack sample every 10 ms, for a dashboard there is not),
#: work stealing (the scheduler hands a task to a worker only when it has room for it, and
#: the tasks are few and long), the event loops' unresponsiveness tick (every 20 ms) and the
#: system monitors (every 0.5 s). An idle cluster of 2 workers: this process 4.1 → 1.8 % of a
#: core, each worker 3.3 → 0.9 % (10 s, 2026-12-18). Memory is still watched (the nanny's
#: own monitor, ``distributed.worker.memory.monitor-interval``).
QUIET = {"distributed.worker.profile.enabled": False,
         "distributed.scheduler.work-stealing": False,
         "distributed.admin.tick.interval": "1s",
         "distributed.admin.system-monitor.interval": "5s"}


@dataclass(frozen=True)
class EnsembleResult:
    """The rows of an ensemble (plan order: law by law, run by run) and how long it took.

    Attributes
    ----------
    spec
        The spec it ran.
    rows
        One dict per run and law: the drawn values and the metrics of
        :data:`~kite_ros.ensemble.runs.METRICS`.
    wall_time
        Seconds from the first task submitted to the last row back.
    workers
        Number of Dask workers (0: ran in this process).

    """

    spec: EnsembleSpec
    rows: list[dict[str, Any]]
    wall_time: float
    workers: int

    @property
    def kite_steps(self) -> int:
        """Physics steps flown, over every run and law."""
        durations = (row.get("duration", math.nan) for row in self.rows)
        return sum(round(d / PHYSICS_DT) for d in durations if math.isfinite(d))


def package_version() -> str:
    """The installed kite_ros version (what every worker must have too)."""
    return importlib.metadata.version("kite_ros")


def _worker_version() -> str:
    return package_version()


def connect(address: str, timeout: float = 10.0, worker_timeout: float = 60.0,
            kernel: str | None = None) -> Any:
    """A Dask client of the scheduler at ``address``, its workers checked.

    Raises :class:`EnsembleError` when the scheduler cannot be reached within ``timeout`` (s),
    has no worker after ``worker_timeout`` (s), or a worker runs another kite_ros version or
    cannot fly ``kernel`` as this client would (:func:`check_workers`).
    """
    from distributed import Client

    try:
        client = Client(address, timeout=timeout, set_as_default=False)
    except (OSError, TimeoutError) as error:
        raise EnsembleError(f"cannot reach the Dask scheduler at {address}: "
                            f"{str(error).splitlines()[0]}") from None
    try:
        check_workers(client, worker_timeout, kernel)
    except EnsembleError:
        client.close()
        raise
    return client


def check_workers(client: Any, timeout: float = 60.0, kernel: str | None = None) -> None:
    """:class:`EnsembleError` unless ``client`` has workers, all of this kite_ros version.

    And all flying ``kernel`` (None: ``KITE_ROS_KERNEL``, else ``auto``) as this client would.
    """
    try:
        client.wait_for_workers(1, timeout=timeout)
    except TimeoutError:
        raise EnsembleError(f"the Dask scheduler at {client.scheduler.address} has no worker "
                            f"after {timeout:g} s") from None
    mine = package_version()
    try:
        versions = client.run(_worker_version)
    except Exception as error:  # a worker that cannot import kite_ros at all
        raise EnsembleError(f"a Dask worker cannot run kite_ros: {error}") from None
    other = {address: v for address, v in versions.items() if v != mine}
    if other:
        address, version = sorted(other.items())[0]
        raise EnsembleError(f"Dask worker {address} has kite_ros {version}, this client "
                            f"{mine}: install the same version on every worker")
    name = kernel_name(kernel)
    here = _worker_kernel(name)
    theirs = {address: k for address, k in client.run(_worker_kernel, name).items() if k != here}
    if theirs:
        address, flies = sorted(theirs.items())[0]
        raise EnsembleError(f"Dask worker {address} cannot fly the {name} kernel as this client "
                            f"does ({here}): it has {flies}; install the same packages and "
                            f"compiler on every worker, or choose a kernel they all have")


def _worker_kernel(name: str) -> str:
    """The kernel ``name`` resolves to in this process, or why it cannot be had."""
    try:
        return kernel_choice(name)
    except (ValueError, CompileError) as error:
        return f"no {name} kernel ({error})"


@contextmanager
def local_cluster(workers: int | None = None, kernel: str | None = None) -> Iterator[Any]:
    """A client of a LocalCluster of ``workers`` processes (default: the CPUs), loopback only.

    Its workers checked as :func:`check_workers` does, for ``kernel``.
    """
    import dask
    from distributed import Client, LocalCluster

    count = workers or os.cpu_count() or 1
    # No dashboard; the scheduler's HTTP routes (health, metrics) on a free loopback port
    # instead of their default 8787, which another cluster may hold. glibc's own heap trimming
    # instead of Dask's MALLOC_TRIM_THRESHOLD_=65536, under which the laws' per-instant arrays
    # went back to the kernel and faulted in again at every instant (one 1,000-run task: 0.3-0.5
    # M page faults against 3-5 thousand, 0.74-0.83 M kite-steps per CPU second against
    # 1.02-1.13 M); the task bounds the memory either way.
    environ = {name: value for name, value in
               dask.config.get("distributed.nanny.pre-spawn-environ").items()
               if name != "MALLOC_TRIM_THRESHOLD_"}
    with dask.config.set({"distributed.nanny.pre-spawn-environ": environ, **QUIET}):
        cluster = LocalCluster(n_workers=count, threads_per_worker=1, processes=True,
                               host="127.0.0.1", dashboard_address=None,
                               scheduler_kwargs={"dashboard_address": "127.0.0.1:0"},
                               silence_logs=logging.ERROR)
    client = Client(cluster, set_as_default=False)
    try:
        check_workers(client, kernel=kernel)
        yield client
    finally:
        client.close()
        cluster.close()


def run(spec: EnsembleSpec, client: Any = None, *, workers: int | None = None,
        serial: bool = False, progress: bool = False, kernel: str | None = None
        ) -> EnsembleResult:
    """Fly the ensemble ``spec``; see the module docstring.

    Parameters
    ----------
    spec
        The ensemble (:func:`~kite_ros.ensemble.load_spec`).
    client
        A ``distributed.Client``; ``None``: an embedded LocalCluster.
    workers
        Processes of that LocalCluster (default: one per CPU).
    serial
        Run every task here, in order, without Dask (the reference the clusters must equal).
    progress
        A progress bar with the time left on stderr (tqdm).
    kernel
        The batched flights' kernel (``auto``, ``numba``, ``numpy``, ``simd``; None:
        ``KITE_ROS_KERNEL``, else ``auto``), the same in every task.

    """
    name = kernel_name(kernel)
    if serial:
        return _run_serial(spec, progress, name)
    if client is None:
        with local_cluster(workers, name) as own:
            return _run_dask(spec, own, progress, name)
    check_workers(client, kernel=name)
    return _run_dask(spec, client, progress, name)


def _bar(spec: EnsembleSpec, enabled: bool) -> Any:
    from tqdm import tqdm

    return tqdm(total=spec.runs * len(spec.laws), unit="flight", disable=not enabled,
                desc=spec.name, smoothing=0.1)


def _run_serial(spec: EnsembleSpec, progress: bool, kernel: str) -> EnsembleResult:
    start = time.perf_counter()
    rows: list[dict[str, Any]] = []
    with _bar(spec, progress) as bar:
        for law, indices in plan(spec):
            rows += run_task(spec, law, indices, kernel=kernel)
            bar.update(len(indices))
    return EnsembleResult(spec, rows, time.perf_counter() - start, 0)


def _run_dask(spec: EnsembleSpec, client: Any, progress: bool, kernel: str) -> EnsembleResult:
    from distributed import as_completed

    tasks = plan(spec)
    start = time.perf_counter()
    # The spec goes with each task (it is small): scattered data would be lost with the
    # workers holding it, and the tasks that need it with them.
    futures = [client.submit(run_task, spec, law, indices, kernel=kernel, retries=RETRIES,
                             pure=False) for law, indices in tasks]
    order = {future.key: i for i, future in enumerate(futures)}
    results: list[list[dict[str, Any]] | None] = [None] * len(futures)
    try:
        with _bar(spec, progress) as bar:
            for future in as_completed(futures, loop=client.loop):
                i = order[future.key]
                try:
                    results[i] = future.result()
                except Exception as error:
                    law, indices = tasks[i]
                    raise EnsembleError(f"task {law} runs {indices[0]}–{indices[-1]} failed: "
                                        f"{type(error).__name__}: {error}") from None
                bar.update(len(tasks[i][1]))
    finally:
        client.cancel(futures)
    rows = [row for chunk in results if chunk is not None for row in chunk]
    workers = len(client.scheduler_info().get("workers", {}))
    return EnsembleResult(spec, rows, time.perf_counter() - start, workers)
