"""The outputs of an ensemble: rows as CSV (and Parquet), figures, a text summary.

- ``<name>_rows.csv`` (and ``.parquet`` where pyarrow is installed): one row per run and law.
- ``<name>_<metric>.png``: histogram and CDF of each metric, one curve per law.
- ``<name>_success_map.png``: P(success) over the spec's two mapped grid fields, per law.
- ``<name>_summary.txt``: per law, the success rate with its 95 % Wilson interval, the
  failures by code, and percentiles of the metrics.
- Units as in the rows: m, s, rad.
"""

from __future__ import annotations

import csv
import math
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np

from kite_ros.ensemble.engine import EnsembleResult

__all__ = ["PERCENTILES", "success_map", "summary", "wilson_interval", "write_outputs",
           "write_rows"]

#: Percentiles of the summary.
PERCENTILES = (5, 50, 95, 99)
_PLOTTED = ("peak_error", "rms_error", "final_error", "time_at_limits", "delta_travel")
_UNITS = {"peak_error": "m", "rms_error": "m", "final_error": "m", "time_at_limits": "s",
          "delta_travel": "rad", "r_travel": "m"}


def wilson_interval(successes: int, n: int, z: float = 1.959963984540054) -> tuple[float, float]:
    """The Wilson score interval of a proportion (95 % by default); (0, 1) for n = 0."""
    if n == 0:
        return 0.0, 1.0
    p = successes / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z / (1 + z * z / n) * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    return max(0.0, centre - half), min(1.0, centre + half)


def _columns(rows: list[dict[str, Any]]) -> list[str]:
    names: list[str] = []
    for row in rows:
        names += [k for k in row if k not in names]
    return names


def _by_law(result: EnsembleResult) -> dict[str, list[dict[str, Any]]]:
    return {law: [row for row in result.rows if row["law"] == law] for law in result.spec.laws}


def _values(rows: list[dict[str, Any]], metric: str) -> np.ndarray:
    values = np.array([float(row.get(metric, math.nan)) for row in rows])
    return values[np.isfinite(values)]


def summary(result: EnsembleResult) -> str:
    """The text summary (see the module docstring)."""
    spec = result.spec
    where = "this process" if result.workers == 0 else f"{result.workers} Dask worker(s)"
    steps = result.kite_steps
    lines = [f"ensemble {spec.name}: {spec.runs} runs x {len(spec.laws)} law(s), seed "
             f"{spec.seed}, {spec.duration:g} s each",
             f"flown on {where} in {result.wall_time:.1f} s: {steps} kite-steps, "
             f"{steps / max(result.wall_time, 1e-9) / 1e6:.2f} M kite-steps/s",
             f"success: flies to the end, |e| <= {spec.success.peak_error:g} m throughout "
             f"and <= {spec.success.final_error:g} m at the end (e = Q - setpoint)", ""]
    for law, rows in _by_law(result).items():
        n = len(rows)
        wins = sum(1 for row in rows if row["success"])
        lo, hi = wilson_interval(wins, n)
        lines.append(f"{law}: P(success) = {wins}/{n} = {wins / max(n, 1):.3f}, "
                     f"95 % Wilson interval [{lo:.3f}, {hi:.3f}]")
        failures = Counter(str(row["failure"]).split(":")[0] for row in rows
                           if not row["success"])
        if failures:
            lines.append("  failures: " + ", ".join(f"{code} {count}" for code, count
                                                    in sorted(failures.items())))
        header = "  " + " " * 16 + "".join(f"{f'p{p}':>12}" for p in PERCENTILES)
        lines.append(header)
        for metric in ("peak_error", "rms_error", "final_error", "time_at_limits",
                       "delta_travel", "r_travel"):
            values = _values(rows, metric)
            if metric == "final_error":
                values = np.abs(values)
            cells = (np.percentile(values, PERCENTILES) if values.size
                     else [math.nan] * len(PERCENTILES))
            name = f"|{metric}|" if metric == "final_error" else metric
            lines.append(f"  {name + ' (' + _UNITS[metric] + ')':<16}"
                         + "".join(f"{v:>12.4g}" for v in cells))
        lines.append("")
    fields = spec.map_fields()
    if fields is None:
        lines.append("no P(success) map: the spec has fewer than two grid fields")
    return "\n".join(lines) + "\n"


def success_map(result: EnsembleResult, law: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(x values, y values, P(success) of shape (y, x)) over the spec's map fields."""
    fields = result.spec.map_fields()
    if fields is None:
        raise ValueError("the spec has no two grid fields to map")
    grids = dict(result.spec.grid_fields())
    xs, ys = grids[fields[0]].values, grids[fields[1]].values
    wins = np.zeros((len(ys), len(xs)))
    counts = np.zeros((len(ys), len(xs)))
    for row in result.rows:
        if row["law"] != law or fields[0] not in row:
            continue
        i, j = ys.index(row[fields[1]]), xs.index(row[fields[0]])
        counts[i, j] += 1
        wins[i, j] += bool(row["success"])
    with np.errstate(invalid="ignore"):
        return np.array(xs), np.array(ys), wins / counts


def write_rows(result: EnsembleResult, out: Path) -> list[Path]:
    """Write the rows as CSV, and Parquet where pyarrow is installed; the paths written."""
    out.mkdir(parents=True, exist_ok=True)
    name = result.spec.name
    files = []
    columns = _columns(result.rows)
    path = out / f"{name}_rows.csv"
    with path.open("w", newline="") as stream:
        writer = csv.DictWriter(stream, fieldnames=columns, restval="")
        writer.writeheader()
        writer.writerows(result.rows)
    files.append(path)
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError:
        pass
    else:
        path = out / f"{name}_rows.parquet"
        pq.write_table(pa.Table.from_pylist([{c: row.get(c) for c in columns}
                                             for row in result.rows]), path)
        files.append(path)
    return files


def write_outputs(result: EnsembleResult, out: Path) -> list[Path]:
    """Write the rows, the figures and the summary into ``out``; the paths written."""
    import matplotlib.pyplot as plt

    files = write_rows(result, out)
    name = result.spec.name
    by_law = _by_law(result)
    for metric in _PLOTTED:
        fig, (hist, cdf) = plt.subplots(1, 2, figsize=(10, 4))
        for law, rows in by_law.items():
            values = _values(rows, metric)
            if not values.size:
                continue
            hist.hist(values, bins=40, histtype="step", label=law)
            ordered = np.sort(values)
            cdf.step(ordered, np.arange(1, ordered.size + 1) / ordered.size, where="post",
                     label=law)
        label = f"{metric} ({_UNITS[metric]})"
        hist.set(xlabel=label, ylabel="runs", title=f"{name}: {metric}")
        cdf.set(xlabel=label, ylabel="fraction of runs", title="CDF")
        hist.legend()
        cdf.grid(True, alpha=0.3)
        fig.tight_layout()
        path = out / f"{name}_{metric}.png"
        fig.savefig(path, dpi=100)
        plt.close(fig)
        files.append(path)
    fields = result.spec.map_fields()
    if fields is not None:
        fig, axes = plt.subplots(1, len(by_law), figsize=(5 * len(by_law), 4), squeeze=False)
        for ax, law in zip(axes[0], by_law):
            xs, ys, p = success_map(result, law)
            mesh = ax.pcolormesh(np.arange(xs.size + 1), np.arange(ys.size + 1), p,
                                 vmin=0.0, vmax=1.0, cmap="viridis")
            ax.set_xticks(np.arange(xs.size) + 0.5, [f"{v:g}" for v in xs])
            ax.set_yticks(np.arange(ys.size) + 0.5, [f"{v:g}" for v in ys])
            ax.set(xlabel=fields[0], ylabel=fields[1], title=f"{law}: P(success)")
            fig.colorbar(mesh, ax=ax)
        fig.tight_layout()
        path = out / f"{name}_success_map.png"
        fig.savefig(path, dpi=100)
        plt.close(fig)
        files.append(path)
    path = out / f"{name}_summary.txt"
    path.write_text(summary(result))
    files.append(path)
    return files

