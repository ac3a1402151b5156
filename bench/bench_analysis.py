"""Analysis speed: the vectorised stability map and orbit continuation against per-point loops.

    .venv/bin/python bench/bench_analysis.py [--grid 200] [--loop-cells 800] [--repeat 3]

1. The δ–W0 stability map (Fig. 8) on a grid × grid mesh by
   :func:`kite_ros.analysis.stability_map.stability_map` (one broadcast root search of eq. 23,
   stacked Jacobians, ``eigvals`` on the stack), against the plain loop a user would write with
   the model's per-point functions — ``useful_equilibrium``, ``jacobian``, ``np.linalg.eigvals``
   for each cell. The loop runs on ``--loop-cells`` random cells of the same grid and its time is
   scaled to the whole grid (it is linear in the number of cells); the cells' results are
   compared with the map's.
2. One branch of Fig. 9 (W0 = 6.5 m/s, from the lower Hopf point to the upper one) by
   :func:`kite_ros.analysis.orbits.continue_from_hopf`, with every shooting column integrated in
   one numpy array, against the same continuation with each column integrated by its own scalar
   RK4 loop (``batch=False``, plain floats, which is the model's fast single-kite path). The loop
   variant computes the first ``--loop-orbits`` orbits; its time per Newton iteration is scaled
   to the iterations of the whole branch (each iteration is one integration of every column).

The best of ``--repeat`` runs counts for the vectorised parts (the machine is shared and noisy).
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np

from kite_ros.analysis.bifurcation import continuous_params
from kite_ros.analysis.orbits import continue_from_hopf
from kite_ros.analysis.stability_map import hopf_points, stability_map
from kite_ros.model import Bridle, KiteParams, jacobian, useful_equilibrium


def best_of(repeat: int, function, *args, **kwargs):
    best, result = math.inf, None
    for _ in range(repeat):
        start = time.perf_counter()
        result = function(*args, **kwargs)
        best = min(best, time.perf_counter() - start)
    return best, result


def per_point_abscissa(params: KiteParams, delta: float, wind: float) -> float:
    try:
        eq = useful_equilibrium(params, delta, wind)
    except ValueError:
        return math.nan
    matrix = jacobian(params, eq.state, Bridle(delta, params.r), wind)
    return float(np.max(np.linalg.eigvals(matrix).real))


def bench_map(params: KiteParams, grid: int, loop_cells: int, repeat: int) -> None:
    delta = np.radians(np.linspace(10.0, 88.0, grid))
    wind = np.linspace(1.0, 16.0, grid)
    fast, result = best_of(repeat, stability_map, params, delta, wind)
    rng = np.random.default_rng(0)
    cells = rng.integers(0, grid, size=(loop_cells, 2))
    start = time.perf_counter()
    looped = [per_point_abscissa(params, delta[j], wind[i]) for i, j in cells]
    loop = (time.perf_counter() - start) * grid * grid / loop_cells
    mine = result.abscissa[cells[:, 0], cells[:, 1]]
    both = np.isfinite(mine) & np.isfinite(looped)
    same_existence = np.array_equal(np.isfinite(mine), np.isfinite(looped))
    print(f"stability map {grid} x {grid} ({grid * grid} cells)")
    print(f"  vectorised           {fast:8.2f} s")
    print(f"  per-point loop       {loop:8.2f} s  (scaled from {loop_cells} random cells)")
    print(f"  ratio loop/vectorised {loop / fast:7.1f}")
    print(f"  agreement on the sampled cells: existence {'same' if same_existence else 'DIFFERS'},"
          f" max |Δ max Re ν| = {np.max(np.abs(mine[both] - np.array(looped)[both])):.1e} 1/s")


def bench_branch(params: KiteParams, loop_orbits: int, repeat: int) -> None:
    smooth = continuous_params(params)
    found, _ = hopf_points(smooth, 6.5, np.radians(np.arange(55.0, 80.0, 0.25)))
    hopf = found[0]
    fast, branch = best_of(repeat, continue_from_hopf, smooth, hopf,
                           stall_angle=params.alpha_stall)
    start = time.perf_counter()
    partial = continue_from_hopf(smooth, hopf, stall_angle=params.alpha_stall,
                                 max_orbits=loop_orbits, batch=False)
    loop_part = time.perf_counter() - start
    loop = loop_part / partial.newton_iterations * branch.newton_iterations
    same = [abs(a.period - b.period) for a, b in zip(branch.orbits, partial.orbits)]
    print(f"Fig. 9 branch at W0 = 6.5 m/s: {len(branch.orbits)} orbits, "
          f"{branch.newton_iterations} Newton iterations, ended by {branch.ended_by}")
    print(f"  vectorised           {fast:8.2f} s")
    print(f"  per-column loop      {loop:8.2f} s  (scaled from {loop_orbits} orbits, "
          f"{partial.newton_iterations} iterations, {loop_part:.1f} s)")
    print(f"  ratio loop/vectorised {loop / fast:7.1f}")
    print(f"  agreement: max |Δ period| over the first {len(same)} orbits = {max(same):.1e} s")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--grid", type=int, default=200)
    parser.add_argument("--loop-cells", type=int, default=800)
    parser.add_argument("--loop-orbits", type=int, default=3)
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()
    params = KiteParams()
    bench_map(params, args.grid, args.loop_cells, args.repeat)
    bench_branch(params, args.loop_orbits, args.repeat)


if __name__ == "__main__":
    main()
