"""Speed of the ensembles (issue 10): closed-loop kite-steps per second on the LocalCluster.

    nice -n 10 .venv/bin/python bench/bench_ensemble.py [--runs N] [--duration S] [--task-size K]
        [--kernels numpy,numba,simd] [--baseline-ref REV [--pairs P]]

Everything against a baseline measured in the same run: today's ``rk4_batch`` (open loop,
1,000 kites, one core, this process) in kite-steps per second. The physics steps run on the
numpy path and on the compiled ones (``KITE_ROS_KERNEL=numpy|numba|simd``: numba's, one kite
at a time, :mod:`kite_ros.compiled`; the same steps in C's vector lanes, :mod:`kite_ros.simd`),
all in this run (compiled: the laws' update too, on the same kernel, and the envelope guard's
root-finding in numba; on simd the whole loop of control instants runs in C, the lookup's
indices and the selects too, but for the guard's pull-back and the tables' growth). CPU
seconds are counted beside the wall clock: on a machine shared with other jobs the kite-steps
per CPU second of a worker say what it would do alone.

0. With ``--baseline-ref REV``: one ``--profile-size``-run ``pid`` task of this tree and of git
   revision REV (unpacked by ``git archive`` into a temporary folder and imported from it with
   ``PYTHONPATH``, on this venv), each in a fresh process after 64 runs that build its tables
   and load its kernel, alternately, ``--pairs`` times per kernel: kite-steps per CPU second
   and each pair's ratio, so that a loaded machine moves both sides alike.
1. Task size: ``run_task`` of the turbulence spec's ``pid`` in this process, for several task
   sizes, tables already built: the per-task overhead against the work; then where a task's
   time goes (cProfile of one task): the law's updates, the physics steps (on simd: the C loop
   of control instants, law and physics in one), the winds' sampling, each as a share and in
   CPU per kite-step, and the physics' own rate, the ceiling of a worker whatever the rest
   costs (``--sizes``, ``--profile-size``).
2. The LocalCluster (loopback, one thread a worker): each kernel with 1 and with
   2 workers, on the same ensemble (``--task-size`` runs a task, so that 2 workers share
   several tasks of each law), each measured after every worker flew its first 64 runs of
   each law (which builds the worker's law tables and loads the kernel): kite-steps/s against
   the 10 M/s target, and the 2-worker/1-worker scaling (target ≥ 1.7×); and where the CPU of
   the ensemble went: the workers' and this process's (the client, and the LocalCluster's
   scheduler and nannies, which run in it; every thread, from the first task submitted to the
   last row back), and the share of the wall time the workers were on a CPU.
3. Memory: the workers' peak RSS after ensembles of N/4 and N runs of the 10,000-run spec's
   draws; bounded means the same peak (no trajectories are kept, rows only).

The machine's load (1-minute average) is printed with the figures: the machine is shared.
"""

from __future__ import annotations

import argparse
import cProfile
import math
import os
import pstats
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import yaml

from kite_ros.ensemble import load_spec, run, run_task
from kite_ros.ensemble.engine import local_cluster
from kite_ros.model import KiteParams, rk4_batch, useful_equilibrium

ROOT = Path(__file__).resolve().parents[1]
SPEC = ROOT / "config" / "ensemble_turbulence.yaml"
KERNELS = ("numpy", "numba", "simd")


def baseline(n: int = 1000, t_final: float = 5.0) -> float:
    """Open-loop kite-steps/s of ``rk4_batch`` (one core)."""
    params = KiteParams()
    eq = useful_equilibrium(params, math.radians(45.0), 7.0)
    x0 = np.repeat(eq.state[:, None], n, axis=1)
    delta = np.full(n, math.radians(45.0))
    start = time.perf_counter()
    rk4_batch(params, x0, t_final, 0.01, delta, 7.0)
    return n * round(t_final / 0.01) / (time.perf_counter() - start)


def spec_with(runs: int, duration: float, laws: tuple[str, ...] = ("pid",),
              task_size: int | None = None):
    data = yaml.safe_load(SPEC.read_text())
    data.update(runs=runs, duration=duration, settle_time=min(data["settle_time"], duration / 2),
                laws=list(laws))
    if task_size is not None:
        data["task_size"] = task_size
    return load_spec(data)


def load() -> str:
    return f"load {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores"


def steps_per_second(result) -> float:
    return result.kite_steps / result.wall_time


def _peak_rss() -> int:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss  # kB on Linux


def _cpu() -> float:
    return time.process_time()


def _warm(spec) -> None:
    for law in spec.laws:
        run_task(spec, law, range(min(64, spec.runs)))


def _kite_steps(rows) -> int:
    """The 10 ms physics steps a task's rows flew (a failed run has no finite duration)."""
    return sum(round(r["duration"] / 0.01) for r in rows if math.isfinite(r["duration"]))


def _task_rates(spec, size: int) -> tuple[float, float]:
    """(kite-steps per wall second, per CPU second) of one ``pid`` task of ``size`` runs."""
    wall, cpu = time.perf_counter(), time.process_time()
    rows = run_task(spec, "pid", range(size))
    wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
    steps = _kite_steps(rows)
    return steps / wall, steps / cpu


def _tree(ref: str) -> Path:
    """Git revision ``ref`` of this repository, unpacked into a temporary folder."""
    folder = Path(tempfile.mkdtemp(prefix="kite_ros_ref_"))
    archive = subprocess.run(["git", "-C", str(ROOT), "archive", ref], check=True,
                             capture_output=True).stdout
    subprocess.run(["tar", "-x", "-C", str(folder)], input=archive, check=True)
    return folder


def _task_in(tree: Path, kernel: str, size: int, duration: float) -> float:
    """Kite-steps per CPU second of one ``size``-run ``pid`` task of ``tree``'s kite_ros.

    In a fresh process (this file's ``--one-task``), after 64 runs that build its tables.
    """
    env = {**os.environ, "PYTHONPATH": str(tree), "KITE_ROS_KERNEL": kernel}
    out = subprocess.run([sys.executable, str(Path(__file__).resolve()), "--one-task",
                          str(size), "--duration", str(duration)], env=env, check=True,
                         capture_output=True, text=True).stdout
    where, rate = out.split()[-2:]
    if Path(where) != tree.resolve():
        raise RuntimeError(f"the task imported kite_ros from {where}, not from {tree}")
    return float(rate)


def _one_task(size: int, duration: float) -> None:
    """``--one-task``: print this process's kite_ros and the CPU rate of one ``pid`` task."""
    import kite_ros

    spec = spec_with(max(size, 64), duration)
    run_task(spec, "pid", range(64))
    print(Path(kite_ros.__file__).resolve().parents[1], _task_rates(spec, size)[1])


def _pairs(ref: str, kernels: tuple[str, ...], size: int, duration: float, pairs: int) -> None:
    """Phase 0: this tree against ``ref``, alternately, one task a side a pair."""
    tree = _tree(ref)
    try:
        for kernel in kernels:
            ratios = []
            for pair in range(pairs):
                ours = _task_in(ROOT, kernel, size, duration)
                theirs = _task_in(tree, kernel, size, duration)
                ratios.append(ours / theirs)
                print(f"   {kernel:5} pair {pair + 1}: {ours / 1e6:.3f} M per CPU second, {ref} "
                      f"{theirs / 1e6:.3f} M: {ours / theirs:.2f}x ({load()})", flush=True)
            print(f"   {kernel:5} median {statistics.median(ratios):.2f}x {ref} "
                  f"({min(ratios):.2f}-{max(ratios):.2f}x)")
    finally:
        shutil.rmtree(tree, ignore_errors=True)


#: Where a task's time goes: (label, functions whose cumulative time it is, as ``file:name``).
_PARTS = (("law updates", ("batch.py:update",)),
          ("physics steps", ("batch.py:_physics_numpy", "batch.py:compiled")),
          ("control instants in C (simd: readings, lookup, law and physics)", ("simd.py:run",)),
          ("wind sampling (turbulence FFT)", ("wind.py:on_grids",)))


def _breakdown(spec, size: int) -> str:
    """Each part's share of a task's time and its CPU per kite-step (cProfile of one task).

    The physics' own rate says what no change outside it can beat: a worker that did nothing
    else would fly that many kite-steps per CPU second.
    """
    profile = cProfile.Profile()
    steps = _kite_steps(profile.runcall(run_task, spec, "pid", range(size)))
    stats = pstats.Stats(profile).stats  # type: ignore[attr-defined]
    total = sum(ct for (_, _, name), (_, _, _, ct, _) in stats.items() if name == "run_task")
    parts = []
    for label, names in _PARTS:
        spent = sum(ct for (path, _, name), (_, _, _, ct, _) in stats.items()
                    if f"{Path(path).name}:{name}" in names and "kite_ros" in path)
        if spent == 0:
            continue  # not on this kernel's path
        parts.append(f"{label} {spent / total:.0%} ({spent / steps * 1e6:.3f} us a kite-step"
                     + (f", alone {steps / spent / 1e6:.2f} M per CPU second)"
                        if label.startswith(("physics", "control")) else ")"))
    return ", ".join(parts) + f"; in all {total / steps * 1e6:.3f} us a kite-step (profiled)"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=2000, help="runs of the cluster ensemble")
    parser.add_argument("--duration", type=float, default=60.0,
                        help="flight time (s; the turbulence spec's: 60)")
    parser.add_argument("--task-size", type=int, default=1000,
                        help="runs a task of the cluster ensemble (the turbulence spec's)")
    parser.add_argument("--sizes", default="200,1000,2000",
                        help="runs a task of the task-size measurement, comma-separated")
    parser.add_argument("--profile-size", type=int, default=1000,
                        help="runs of the profiled task")
    parser.add_argument("--kernels", default=",".join(KERNELS),
                        help=f"the kernels to measure, of {','.join(KERNELS)}")
    parser.add_argument("--baseline-ref", help="a git revision to measure the task against")
    parser.add_argument("--pairs", type=int, default=3,
                        help="alternate task pairs against --baseline-ref, per kernel")
    parser.add_argument("--one-task", type=int, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.one_task is not None:
        _one_task(args.one_task, args.duration)
        return
    kernels = tuple(k for k in KERNELS if k in args.kernels.split(","))
    base = baseline()
    print(f"baseline: rk4_batch open loop, 1,000 kites, 1 core: {base / 1e6:.2f} M kite-steps/s "
          f"({load()})")

    if args.baseline_ref:
        print(f"\n0. one {args.profile_size}-run pid task ({args.duration:g} s flights), this tree "
              f"against {args.baseline_ref}, fresh processes, alternately:")
        _pairs(args.baseline_ref, kernels, args.profile_size, args.duration, args.pairs)

    print(f"\n1. task size (pid, {args.duration:g} s flights, this process, tables built), wall "
          f"and per CPU second ({load()}):")
    sizes = [int(size) for size in args.sizes.split(",")]
    spec = spec_with(max(*sizes, args.profile_size), args.duration)
    for kernel in kernels:
        os.environ["KITE_ROS_KERNEL"] = kernel
        run_task(spec, "pid", range(0, 64))  # builds the tables these runs need, the kernel
        for size in sizes:
            wall, cpu = _task_rates(spec, size)
            print(f"   {kernel:5} {size:4d} runs a task: {wall / 1e6:6.3f} M kite-steps/s "
                  f"({wall / base:.2f}x baseline), {cpu / 1e6:6.3f} M per CPU second")
        print(f"   {kernel:5} where {args.profile_size} runs' time goes: "
              f"{_breakdown(spec, args.profile_size)}")

    print(f"\n2. LocalCluster, {args.runs} runs of {args.duration:g} s, pid and lqr, "
          f"{args.task_size} runs a task:")
    spec = spec_with(args.runs, args.duration, ("pid", "lqr"), args.task_size)
    rates = {}
    for kernel, workers in ((k, w) for k in kernels for w in (1, 2)):
        os.environ["KITE_ROS_KERNEL"] = kernel  # the workers start with it
        with local_cluster(workers) as client:
            client.run(_warm, spec)  # every worker builds its tables, loads the kernel
            before = client.run(_cpu)
            here = _cpu()  # the LocalCluster's scheduler and nannies run in this process
            result = run(spec, client)
            cpu = sum(client.run(_cpu).values()) - sum(before.values())
            here = _cpu() - here
            rates[kernel, workers] = steps_per_second(result)
            per_cpu = result.kite_steps / cpu
            if (kernel, workers) == (kernels[-1], 2):
                memory = dict(client.run(_peak_rss))
                small = spec_with(args.runs // 4, args.duration, ("pid",))
                big = spec_with(args.runs, args.duration, ("pid",))
                run(small, client)
                after_small = dict(client.run(_peak_rss))
                run(big, client)
                after_big = dict(client.run(_peak_rss))
        rate = rates[kernel, workers]
        print(f"   {kernel:5} {workers} worker(s): {rate / 1e6:6.3f} M kite-steps/s "
              f"({rate / base:.2f}x baseline; target 10 M/s: "
              f"{'met' if rate >= 1e7 else 'missed'}); {per_cpu / 1e6:.3f} M per worker CPU "
              f"second, {workers * per_cpu / 1e6:.3f} M/s for {workers} idle core(s); "
              f"{load()}")
        print(f"         CPU: workers {cpu:.2f} s, this process (client, scheduler, nannies) "
              f"{here:.2f} s ({here / (cpu + here):.0%} of both); the workers on CPU "
              f"{cpu / (workers * result.wall_time):.0%} of the wall time")
    for kernel, other in (("numba", "numpy"), ("simd", "numpy"), ("simd", "numba")):
        if (kernel, 2) in rates and (other, 2) in rates:
            print(f"   {kernel} / {other}, 2 workers: "
                  f"{rates[kernel, 2] / rates[other, 2]:.2f}x")
    for kernel in kernels:
        scaling = rates[kernel, 2] / rates[kernel, 1]
        print(f"   {kernel:5} 2 workers / 1 worker: {scaling:.2f}x (target >= 1.7x: "
              f"{'met' if scaling >= 1.7 else 'missed'})")

    print("\n3. memory, peak RSS per worker (MB):")
    for name, values in (("after the timed runs", memory),
                         (f"after {args.runs // 4} runs", after_small),
                         (f"after {args.runs} runs", after_big)):
        print(f"   {name:>22}: " + ", ".join(f"{v / 1024:.0f}" for v in values.values()))
    print(f"   this client: {_peak_rss() / 1024:.0f} MB")


if __name__ == "__main__":
    main()
