"""How fast could the batch RK4 step be in SIMD lanes? (issue 10: 10 M kite-steps/s)

    nice -n 10 .venv/bin/python bench/bench_simd_step.py [--kites N] [--steps S]

A measurement for a design choice, not a path the suite flies. The compiled kernels
(:mod:`kite_ros.compiled`) run one kite at a time in numba, whose math calls stay scalar here
(llvmlite without SVML). This bench writes the same traced RK4 step (``traced_source``'s
``kite_step``: the model's own operations, in its order) as C, one loop over the kites, and
compiles it with gcc twice:

- *scalar*: ``-O3 -march=native``;
- *SIMD*: also ``-ffast-math -fopenmp -fdisable-tree-sincos``, so that gcc calls glibc's
  vector math (libmvec: ``_ZGVdN4v_sin``, ``_ZGVdN4vv_atan2``, 4 lanes with AVX2). Without
  ``-fdisable-tree-sincos`` gcc fuses the sine and cosine of one angle into ``sincos``, which
  has no vector variant, and the loop stays scalar; without ``-fopenmp`` glibc's headers do
  not declare the vector variants.

Each runs the same N kites S steps from perturbed trims in gusty winds, against
``rk4_step`` on numpy arrays of N kites (the baseline, same run); the states must agree with
the baseline's to 1e-9 (fast-math reorders and contracts operations: the measured difference
is ~1e-14). Without gcc it says so and exits 0.
"""

from __future__ import annotations

import argparse
import ast
import ctypes
import math
import os
import shutil
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np

from kite_ros.compiled import traced_source
from kite_ros.model import Bridle, KiteParams, rk4_step, useful_equilibrium

STATE = ("g", "dg", "th", "dth")
FLAGS = {"scalar": ["-O3", "-march=native"],
         "simd": ["-O3", "-march=native", "-ffast-math", "-fopenmp", "-fdisable-tree-sincos"]}
#: C for the traced operations that are not plain arithmetic.
CALLS = {"np.sin": "sin", "np.cos": "cos", "np.arctan2": "atan2", "np.minimum": "fmin",
         "np.maximum": "fmax", "np.sqrt": "sqrt", "abs": "fabs"}


class _ToC(ast.NodeTransformer):
    """A traced expression in C's names: a kite's own inputs read from locals, libm's calls."""

    def __init__(self, per_kite: set[str]) -> None:
        self.per_kite = per_kite

    def visit_Name(self, node: ast.Name) -> ast.Name:
        return ast.Name(f"{node.id}_v") if node.id in self.per_kite else node

    def visit_Call(self, node: ast.Call) -> ast.Call:
        self.generic_visit(node)
        return ast.Call(ast.Name(CALLS[ast.unparse(node.func)]), node.args, [])


def c_source(model: object) -> tuple[str, list[str], list[str]]:
    """The traced ``kite_step`` as a C loop over kites: source, scalar arguments, per-kite ones."""
    tree = ast.parse(traced_source(model))
    step = next(f for f in tree.body if isinstance(f, ast.FunctionDef) and f.name == "kite_step")
    arguments = [a.arg for a in step.args.args]
    per_kite = [a for a in arguments if a in STATE or a == "w" or a.startswith("b")]
    scalars = [a for a in arguments if a not in per_kite]
    lines = [f"    double {a}_v = {a}[k];" for a in per_kite]
    renamed = _ToC(set(per_kite))
    for statement in step.body:
        if isinstance(statement, ast.Return):
            outputs = [ast.unparse(renamed.visit(e))
                       for e in statement.value.elts]  # type: ignore[union-attr]
            continue
        target = statement.targets[0].id  # type: ignore[attr-defined]
        value = renamed.visit(statement.value)  # type: ignore[attr-defined]
        if isinstance(value, ast.IfExp):
            text = (f"({ast.unparse(value.test)}) ? ({ast.unparse(value.body)}) : "
                    f"({ast.unparse(value.orelse)})")
        else:
            text = ast.unparse(value)
        lines.append(f"    double {target} = {text};")
    lines += [f"    {a}[k] = {o};" for a, o in zip(STATE, outputs)]
    signature = ", ".join([*(f"double {a}" for a in scalars),
                           *(f"double *restrict {a}" for a in per_kite)])
    source = "\n".join([
        "#include <math.h>", "#include <stddef.h>",
        f"void batch_step(size_t n, int steps, {signature}) {{",
        "  for (int s = 0; s < steps; s++) {", "    #pragma omp simd",
        "    for (size_t k = 0; k < n; k++) {", *lines, "    }", "  }", "}", ""])
    return source, scalars, per_kite


def start(params: KiteParams, n: int, seed: int) -> dict[str, np.ndarray]:
    """N kites about the δ = 45° trim at 7 m/s: Γ perturbed, winds 7 ± 0.5 m/s, bridles held."""
    rng = np.random.default_rng(seed)
    eq = useful_equilibrium(params, math.radians(45.0), 7.0)
    kites = {"g": eq.state[0] + 0.01 * rng.standard_normal(n), "dg": np.zeros(n),
             "th": np.full(n, eq.state[2]), "dth": np.zeros(n),
             "w": 7.0 + 0.5 * rng.standard_normal(n)}
    for stage in ("b0_", "b1_", "b2_"):
        kites |= {f"{stage}delta": np.full(n, math.radians(45.0)),
                  f"{stage}r": np.full(n, params.r)}
        kites |= {f"{stage}{f}": np.zeros(n) for f in ("delta_rate", "delta_accel", "r_rate",
                                                       "r_accel")}
    return kites


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--kites", type=int, default=1000)
    parser.add_argument("--steps", type=int, default=500)
    args = parser.parse_args()
    compiler = shutil.which(os.environ.get("CC") or "gcc")
    if compiler is None:
        print("no C compiler (gcc or $CC): nothing to measure")
        return
    params, dt, n, steps = KiteParams(), 0.01, args.kites, args.steps
    source, scalars, per_kite = c_source(params.aero)
    aero = params.aero
    values = {"dt": dt, **{f"p_{k}": getattr(params, k) for k in
                           ("m", "c", "A", "r_g", "r", "l", "x_com", "rho", "g")},
              **{f"a_{k}": getattr(aero, k) for k in
                 ("cn_alpha", "xcop_0", "xcop_slope", "alpha_stall", "cn_90")}}

    kites = start(params, n, 1)
    x = tuple(kites[a].copy() for a in STATE)
    bridle = Bridle(*(kites[f"b0_{f}"] for f in ("delta", "r", "delta_rate", "delta_accel",
                                                 "r_rate", "r_accel")))
    wind = kites["w"]
    began = time.perf_counter()
    for _ in range(steps):
        x = rk4_step(params, x, dt, (bridle, bridle, bridle), (wind, wind, wind), np)
    baseline = n * steps / (time.perf_counter() - began)
    reference = np.array(x)
    print(f"baseline: rk4_step on numpy arrays, {n} kites, {steps} steps: "
          f"{baseline / 1e6:.2f} M kite-steps/s (load {os.getloadavg()[0]:.1f} on "
          f"{os.cpu_count()} cores)")
    with tempfile.TemporaryDirectory() as build:
        c_file = Path(build) / "step.c"
        c_file.write_text(source)
        for name, flags in FLAGS.items():
            library = Path(build) / f"{name}.so"
            subprocess.run([compiler, *flags, "-fPIC", "-shared", str(c_file), "-o",
                            str(library), "-lm"], check=True, capture_output=True)
            symbols = subprocess.run(["nm", "-D", str(library)], capture_output=True,
                                     text=True).stdout if shutil.which("nm") else ""
            lanes = "vector math (libmvec)" if "_ZGV" in symbols else "scalar math"
            step = ctypes.CDLL(str(library)).batch_step
            step.argtypes = ([ctypes.c_size_t, ctypes.c_int] + [ctypes.c_double] * len(scalars)
                             + [ctypes.c_void_p] * len(per_kite))
            constants = [values[a] for a in scalars]
            warm = start(params, n, 1)
            step(n, 1, *constants, *(warm[a].ctypes.data for a in per_kite))
            kites = start(params, n, 1)
            began = time.perf_counter()
            step(n, steps, *constants, *(kites[a].ctypes.data for a in per_kite))
            rate = n * steps / (time.perf_counter() - began)
            error = float(np.abs(np.array([kites[a] for a in STATE]) - reference).max())
            verdict = "agrees" if error < 1e-9 else "DISAGREES"
            print(f"{name:>6} C ({lanes}): {rate / 1e6:.2f} M kite-steps/s on one core, "
                  f"{rate / baseline:.1f}x the baseline, {1e6 / rate:.3f} us a kite-step; "
                  f"max |state - baseline's| {error:.1e} ({verdict})")


if __name__ == "__main__":
    main()
