"""Rows of the shipped ensemble specs, dumped and compared field by field: the bit-for-bit check.

    PYTHONPATH=$PWD .venv/bin/python bench/rows_check.py dump OUT.pkl [--kernels numpy numba simd]
    .venv/bin/python bench/rows_check.py compare A.pkl B.pkl

``dump`` runs every task (:func:`kite_ros.ensemble.runs.plan`) of ``config/ensemble_smoke.yaml``
as shipped, and of the gust and turbulence specs cut to 48 runs in tasks of 16 (their own 60 s
flights), under each of the spec's laws, on each kernel named, and pickles the rows. Run it once
on the base tree (a ``git archive`` of the base commit, with ``PYTHONPATH`` pointing at it) and
once on the change, then ``compare`` says how many rows differ in any field: exact equality of
type and value, NaN equal to NaN. A speed change that must keep the floats is run through this,
besides the tests: the tests compare a tree's kernels and paths with each other, so a change
shared by all of them (a refactor of what they all call) passes them and shows only here.
Exit status 1 when a row differs or the dumps hold different tasks.
"""

from __future__ import annotations

import argparse
import math
import pickle
import sys
from pathlib import Path
from typing import Any

import yaml

from kite_ros.ensemble import load_spec, run_task
from kite_ros.ensemble.runs import plan

CONFIG = Path(__file__).resolve().parent.parent / "config"
#: (spec, runs, task size): None keeps the shipped spec's.
SPECS = (("smoke", None, None), ("gust", 48, 16), ("turbulence", 48, 16))


def dump(path: Path, kernels: list[str]) -> None:
    """Pickle {(spec, kernel, law, indices): rows} of every task of :data:`SPECS`."""
    out: dict[tuple[Any, ...], list[dict[str, Any]]] = {}
    for name, runs, task_size in SPECS:
        data = yaml.safe_load((CONFIG / f"ensemble_{name}.yaml").read_text())
        if runs is not None:
            data.update(runs=runs, task_size=task_size)
        spec = load_spec(data)
        for kernel in kernels:
            for law, indices in plan(spec):
                out[name, kernel, law, indices] = run_task(spec, law, indices, kernel=kernel)
    path.write_bytes(pickle.dumps(out))
    print(f"{len(out)} tasks, {sum(len(rows) for rows in out.values())} rows -> {path}")


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    return type(a) is type(b) and bool(a == b)


def compare(first: Path, second: Path) -> int:
    """Print the rows that differ (the first few, with their fields) and how many; 1 if any."""
    a, b = (pickle.loads(p.read_bytes()) for p in (first, second))
    if a.keys() != b.keys():
        print("the dumps hold different tasks")
        return 1
    rows = differ = 0
    for key in a:
        for ra, rb in zip(a[key], b[key], strict=True):
            rows += 1
            fields = [f for f in ra.keys() | rb.keys() if not _same(ra.get(f), rb.get(f))]
            if fields:
                differ += 1
                if differ <= 5:
                    print("differs:", key[:3], ra.get("run"),
                          {f: (ra.get(f), rb.get(f)) for f in sorted(fields)})
    print(f"{rows} rows compared, {differ} differ (every field, exact)")
    return int(differ > 0)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    commands = parser.add_subparsers(dest="command", required=True)
    dumping = commands.add_parser("dump", help="run the specs and pickle their rows")
    dumping.add_argument("out", type=Path)
    dumping.add_argument("--kernels", nargs="+", default=["numpy", "numba", "simd"])
    comparing = commands.add_parser("compare", help="compare two dumps field by field")
    comparing.add_argument("first", type=Path)
    comparing.add_argument("second", type=Path)
    args = parser.parse_args()
    if args.command == "dump":
        dump(args.out, args.kernels)
        return 0
    return compare(args.first, args.second)


if __name__ == "__main__":
    sys.exit(main())
