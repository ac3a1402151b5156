"""Figures of ``kite-analyze control``: flights against time, the margins over the δ–W0 map.

- Heights are those of Q (l·sin Γ), errors against the law's setpoint, in m; angles in degrees.
- Each function writes one PNG and returns its path; matplotlib's Agg backend is set by the CLI.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from kite_ros.control import Flight

__all__ = ["plot_flights", "plot_margins", "plot_worst"]


def plot_flights(flights: Mapping[str, Flight], path: Path, title: str,
                 quantity: str = "error") -> Path:
    """One panel per group (the key's part before the last ``/``), one line per law.

    ``quantity``: ``"error"`` (Q − setpoint, m) or ``"gamma"`` (Γ, deg).
    """
    import matplotlib.pyplot as plt

    groups: dict[str, dict[str, Flight]] = {}
    for key, flight in flights.items():
        group, _, law = key.rpartition("/")
        groups.setdefault(group, {})[law] = flight
    fig, axes = plt.subplots(len(groups), 1, figsize=(9, 2.4 * len(groups) + 0.6),
                             squeeze=False, sharex=True)
    for ax, (group, runs) in zip(axes[:, 0], groups.items()):
        for law, flight in runs.items():
            values = flight.error if quantity == "error" else np.degrees(flight.x[:, 0])
            ax.plot(flight.t, values, lw=0.9, label=law)
        ax.set_ylabel("Q − setpoint (m)" if quantity == "error" else "Γ (deg)")
        ax.set_title(group or title, fontsize=9)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, ncol=5)
    axes[-1, 0].set_xlabel("t (s)")
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_margins(rows: Sequence[Mapping[str, Any]], path: Path,
                 hopf: tuple[float, float] | None = None) -> Path:
    """Gain (dB) and phase (deg) margins of each law over the δ–W0 grid, 6 dB / 45° contours."""
    import matplotlib.pyplot as plt

    laws = sorted({str(r["law"]) for r in rows})
    fig, axes = plt.subplots(len(laws), 2, figsize=(10, 3.6 * len(laws)), squeeze=False)
    for i, law in enumerate(laws):
        mine = [r for r in rows if r["law"] == law]
        winds = np.array([float(r["wind_m_s"]) for r in mine])
        deltas = np.array([float(r["delta_deg"]) for r in mine])
        for j, (key, target, unit) in enumerate((("gain_margin_db", 6.0, "dB"),
                                                 ("phase_margin_deg", 45.0, "°"))):
            ax = axes[i, j]
            values = np.array([float(r[key]) if r["stable"] else -math.inf for r in mine])
            shown = np.clip(np.where(np.isfinite(values), values, np.sign(values) * 99),
                            -10 if unit == "dB" else -90, 30 if unit == "dB" else 120)
            ok = np.abs(values) >= target  # a reduction (negative) margin counts too
            scatter = ax.scatter(winds, deltas, c=shown, cmap="RdYlGn", s=60, marker="s")
            ax.scatter(winds[~ok], deltas[~ok], facecolors="none", edgecolors="k", s=60,
                       marker="s", lw=0.8)
            fig.colorbar(scatter, ax=ax, label=f"{key.split('_')[0]} margin ({unit})")
            if hopf is not None:
                ax.axhspan(*hopf, color="b", alpha=0.08, label="Hopf band")
                ax.legend(fontsize=7, loc="lower right")
            ax.set_xlabel("W0 (m/s)")
            ax.set_ylabel("δ (deg)")
            ax.set_title(f"{law}: {key.split('_')[0]} margin; outlined: |margin| below "
                         f"{target:g} {unit} or closed loop unstable", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_worst(rows: Sequence[Mapping[str, Any]], path: Path) -> Path:
    """Scenario 5: each law's metric on each perturbed kite, per scenario (bars)."""
    import matplotlib.pyplot as plt

    scenarios = sorted({str(r["scenario"]) for r in rows})
    fig, axes = plt.subplots(1, len(scenarios), figsize=(6 * len(scenarios), 4), squeeze=False)
    for ax, scenario in zip(axes[0], scenarios):
        mine = [r for r in rows if r["scenario"] == scenario and "worst_of" not in r
                and "peak_error_m" in r]
        metric = "peak_error_m" if scenario == "gust" else "rms_error_m"
        laws = sorted({str(r["law"]) for r in mine})
        kites = sorted({str(r["kite"]) for r in mine})
        width = 0.8 / max(1, len(laws))
        for k, law in enumerate(laws):
            values = {str(r["kite"]): float(r[metric]) for r in mine if r["law"] == law}
            ax.bar(np.arange(len(kites)) + k * width, [values.get(s, np.nan) for s in kites],
                   width, label=law)
        ax.set_xticks(np.arange(len(kites)) + 0.4 - width / 2, kites, rotation=60, ha="right",
                      fontsize=6)
        ax.set_yscale("log")
        ax.set_ylabel(f"{metric} (m)")
        ax.set_title(f"{scenario}: perturbed kites, 0.2 s lag, anemometer noise", fontsize=9)
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
