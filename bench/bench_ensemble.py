"""Speed of the ensembles (issue 10): closed-loop kite-steps per second on the LocalCluster.

    nice -n 10 .venv/bin/python bench/bench_ensemble.py [--runs N] [--duration S]

Everything against a baseline measured in the same run: today's ``rk4_batch`` (open loop,
1,000 kites, one core, this process) in kite-steps per second.

1. Task size: ``run_task`` of the turbulence spec's ``pid`` in this process, for several task
   sizes, tables already built: the per-task overhead against the work.
2. The LocalCluster (loopback, one thread a worker) with 1 and with 2 workers on the same
   ensemble, each measured on its second pass (the first builds each worker's law tables):
   kite-steps/s, against the 10 M/s target, and the 2-worker/1-worker scaling (target ≥ 1.7×).
3. Memory: the workers' peak RSS after ensembles of N and 4N runs of the 10,000-run spec's
   draws; bounded means the same peak (no trajectories are kept, rows only).
"""

from __future__ import annotations

import argparse
import math
import resource
import time
from pathlib import Path

import numpy as np
import yaml

from kite_ros.ensemble import load_spec, run, run_task
from kite_ros.ensemble.engine import local_cluster
from kite_ros.model import KiteParams, rk4_batch, useful_equilibrium

ROOT = Path(__file__).resolve().parents[1]
SPEC = ROOT / "config" / "ensemble_turbulence.yaml"


def baseline(n: int = 1000, t_final: float = 5.0) -> float:
    """Open-loop kite-steps/s of ``rk4_batch`` (one core)."""
    params = KiteParams()
    eq = useful_equilibrium(params, math.radians(45.0), 7.0)
    x0 = np.repeat(eq.state[:, None], n, axis=1)
    delta = np.full(n, math.radians(45.0))
    start = time.perf_counter()
    rk4_batch(params, x0, t_final, 0.01, delta, 7.0)
    return n * round(t_final / 0.01) / (time.perf_counter() - start)


def spec_with(runs: int, duration: float, laws: tuple[str, ...] = ("pid",)):
    data = yaml.safe_load(SPEC.read_text())
    data.update(runs=runs, duration=duration, settle_time=min(data["settle_time"], duration / 2),
                laws=list(laws))
    return load_spec(data)


def steps_per_second(result) -> float:
    return result.kite_steps / result.wall_time


def _peak_rss() -> int:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss  # kB on Linux


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=400, help="runs of the cluster ensemble")
    parser.add_argument("--duration", type=float, default=10.0, help="flight time (s)")
    args = parser.parse_args()
    base = baseline()
    print(f"baseline: rk4_batch open loop, 1,000 kites, 1 core: {base / 1e6:.2f} M kite-steps/s")

    print("\n1. task size (pid, this process, tables built):")
    spec = spec_with(1000, args.duration)
    run_task(spec, "pid", range(0, 64))  # builds the tables these runs need
    for size in (25, 100, 250, 1000):
        start = time.perf_counter()
        rows = run_task(spec, "pid", range(size))
        elapsed = time.perf_counter() - start
        steps = sum(round(r["duration"] / 0.01) for r in rows if math.isfinite(r["duration"]))
        print(f"   {size:5d} runs a task: {steps / elapsed / 1e6:6.3f} M kite-steps/s "
              f"({steps / elapsed / base:.2f}x baseline), {elapsed / size * 1e3:.1f} ms a run")

    print(f"\n2. LocalCluster, {args.runs} runs of {args.duration:g} s, pid and lqr:")
    spec = spec_with(args.runs, args.duration, ("pid", "lqr"))
    rates = {}
    for workers in (1, 2):
        with local_cluster(workers) as client:
            run(spec, client)  # each worker builds its tables
            result = run(spec, client)
            rates[workers] = steps_per_second(result)
            if workers == 2:
                memory = dict(client.run(_peak_rss))
                small = spec_with(args.runs, args.duration, ("pid",))
                big = spec_with(4 * args.runs, args.duration, ("pid",))
                run(small, client)
                after_small = dict(client.run(_peak_rss))
                run(big, client)
                after_big = dict(client.run(_peak_rss))
        print(f"   {workers} worker(s): {rates[workers] / 1e6:6.3f} M kite-steps/s "
              f"({rates[workers] / base:.2f}x baseline; target 10 M/s: "
              f"{'met' if rates[workers] >= 1e7 else 'missed'})")
    scaling = rates[2] / rates[1]
    print(f"   2 workers / 1 worker: {scaling:.2f}x (target >= 1.7x: "
          f"{'met' if scaling >= 1.7 else 'missed'})")

    print("\n3. memory, peak RSS per worker (MB):")
    for name, values in (("after the timed runs", memory), (f"after {args.runs} runs",
                                                            after_small),
                         (f"after {4 * args.runs} runs", after_big)):
        print(f"   {name:>22}: " + ", ".join(f"{v / 1024:.0f}" for v in values.values()))
    print(f"   this client: {_peak_rss() / 1024:.0f} MB")


if __name__ == "__main__":
    main()
