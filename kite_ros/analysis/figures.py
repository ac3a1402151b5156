"""The paper's figures, drawn from the analysis results (matplotlib, no display needed).

Each function takes results computed elsewhere in :mod:`kite_ros.analysis` and a file path, draws
one figure with labelled axes (angles in degrees, as the paper's axes), and writes it as PNG. The
figures are built on :class:`matplotlib.figure.Figure` directly, so nothing here touches pyplot's
global state or needs a display.

Line conventions, throughout: stable solid, unstable dashed; equilibria past the stall angle of
the kite in red; periodic orbits as dots (filled stable, open unstable), as AUTO draws them.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure

from kite_ros.analysis.bifurcation import BifurcationDiagram
from kite_ros.analysis.branches import Branch
from kite_ros.analysis.gust import PAPER_DELTA_RANGE, PAPER_GUST, GustResponse
from kite_ros.analysis.mode_shapes import mode_phasors
from kite_ros.analysis.orbits import PeriodicOrbit
from kite_ros.analysis.stability_map import HopfCurve, StabilityMap
from kite_ros.model import Mode

PAPER_LINE_B_DEG = 55.0
"""The paper's line B of Fig. 8: the useful equilibrium is unstable for δ above it."""
ROUND_OFF_MULTIPLIER = 1e-6
"""Floquet multipliers below this are round-off of a strongly damped mode: not printed."""

__all__ = [
    "plot_bifurcation",
    "plot_delta_branches",
    "plot_gust_response",
    "plot_gust_wind",
    "plot_mode",
    "plot_orbit",
    "plot_orbit_properties",
    "plot_recorded_run",
    "plot_saturation",
    "plot_stability_map",
    "plot_wind_branches",
    "save",
]

_DPI = 110
_ATTACHED, _STALLED = "tab:blue", "tab:red"


def save(fig: Figure, path: str | Path) -> Path:
    """Write ``fig`` as PNG to ``path`` (parents created) and return the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=_DPI, bbox_inches="tight")
    return path


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """(start, stop) of the runs of True in a boolean array."""
    edges = np.flatnonzero(np.diff(np.concatenate([[0], mask.astype(int), [0]])))
    return list(zip(edges[::2], edges[1::2]))


def _draw_branch(
    ax: Axes,
    x: np.ndarray,
    y: np.ndarray,
    branch: Branch,
    color: str | None = None,
    label: str | None = None,
    linewidth: float = 1.6,
) -> None:
    """Draw y(x) along a branch: solid where stable, dashed where not, red where stalled."""
    labelled = False
    valid = branch.airborne & np.isfinite(x) & np.isfinite(y)
    for stable in (True, False):
        for stalled in (False, True):
            mask = valid & (branch.stable == stable) & (branch.stalled == stalled)
            for a, b in _runs(mask):
                # Join each run to its neighbours where only the stability changes, so the
                # curve has no gap there; a stall is a jump and stays one.
                lo = a - 1 if a > 0 and branch.stalled[a - 1] == stalled else a
                hi = b + 1 if b < x.size and branch.stalled[b] == stalled else b
                keep = valid[lo:hi]
                ax.plot(
                    x[lo:hi][keep],
                    y[lo:hi][keep],
                    linestyle="-" if stable else "--",
                    color=_STALLED if stalled and color is None else (color or _ATTACHED),
                    alpha=0.55 if stalled and color is not None else 1.0,
                    linewidth=linewidth,
                    label=None if labelled else label,
                )
                labelled = True


def _style_legend(ax: Axes, extra: bool = True) -> None:
    handles, labels = ax.get_legend_handles_labels()
    if extra:
        handles += [
            ax.plot([], [], "k-")[0],
            ax.plot([], [], "k--")[0],
        ]
        labels += ["stable", "unstable"]
    ax.legend(handles, labels, fontsize=8, loc="best")


def plot_wind_branches(
    branches: Sequence[Branch],
    quantity: str,
    path: str | Path,
    title: str,
    labels: Sequence[str] | None = None,
    wind_range: tuple[float, float] = (0.0, 15.0),
    note: str | None = None,
) -> Path:
    """Equilibria against the wind (Figs. 3, 4, 5): ``quantity`` is gamma, theta or altitude."""
    fig = Figure(figsize=(6.4, 4.6), layout="constrained")
    ax = fig.add_subplot()
    colors = [None] if len(branches) == 1 else [f"C{k}" for k in range(len(branches))]
    for k, branch in enumerate(branches):
        y = {
            "gamma": np.degrees(branch.gamma),
            "theta": np.degrees(branch.theta),
            "altitude": branch.altitude,
        }[quantity]
        _draw_branch(ax, branch.wind, y, branch, colors[k], labels[k] if labels else None)
    ax.set_xlim(*wind_range)
    ax.set_xlabel("wind speed W0 (m/s)")
    ax.set_ylabel(
        {
            "gamma": "line angle Γ (deg)",
            "theta": "pitch θ = angle of attack (deg)",
            "altitude": "altitude of the centre of mass (m)",
        }[quantity]
    )
    ax.set_title(title, fontsize=10)
    ax.grid(alpha=0.3)
    if len(branches) == 1:
        ax.plot([], [], color=_ATTACHED, label="below stall")
        ax.plot([], [], color=_STALLED, label="past stall")
    _style_legend(ax)
    if note:
        ax.text(0.01, 0.01, note, transform=ax.transAxes, fontsize=7, va="bottom")
    return save(fig, path)


def plot_delta_branches(
    diagrams: dict[float, list[Branch]], path: str | Path, title: str
) -> Path:
    """Equilibria against the bridle angle, pitch and line angle, at several winds."""
    fig = Figure(figsize=(10, 4.4), layout="constrained")
    axes = fig.subplots(1, 2)
    for k, (wind, branches) in enumerate(sorted(diagrams.items())):
        for j, branch in enumerate(branches):
            label = f"W0 = {wind:g} m/s" if j == 0 else None
            x = np.degrees(branch.delta)
            _draw_branch(axes[0], x, np.degrees(branch.theta), branch, f"C{k}", label)
            _draw_branch(axes[1], x, np.degrees(branch.gamma), branch, f"C{k}", None)
    axes[0].set_ylabel("pitch θ (deg)")
    axes[1].set_ylabel("line angle Γ (deg)")
    for ax in axes:
        ax.set_xlabel("bridle angle δ (deg)")
        ax.grid(alpha=0.3)
    _style_legend(axes[0])
    axes[0].text(0.01, 0.99, "faded: past stall", transform=axes[0].transAxes, fontsize=7,
                 va="top")
    fig.suptitle(title, fontsize=10)
    return save(fig, path)


def plot_mode(mode: Mode, path: str | Path, title: str) -> Path:
    """Vector diagram of an eigenmode (Figs. 6 and 7): phasors of Γ, θ and their rates."""
    phasors = mode_phasors(mode)
    fig = Figure(figsize=(5.2, 5.2), layout="constrained")
    ax = fig.add_subplot()
    colors = {"Γ": "tab:blue", "θ": "tab:orange"}
    lines = []
    for name, value in phasors.items():
        base = "Γ" if "Γ" in name else "θ"
        dashed = "|ν|" in name
        ax.annotate(
            "",
            xy=(value.real, value.imag),
            xytext=(0, 0),
            arrowprops={
                "arrowstyle": "->",
                "color": colors[base],
                "linestyle": "--" if dashed else "-",
                "linewidth": 1.4 if dashed else 2.2,
            },
        )
        text = f"{name}: {abs(value):.3g} ∠ {math.degrees(np.angle(value)):.0f}°"
        lines.append(text)
        if abs(value) > 0.2:  # label long arrows at their tips; all are listed in the box
            ax.annotate(name, xy=(value.real, value.imag), fontsize=8, color=colors[base],
                        xytext=(4, 4), textcoords="offset points")
    ax.text(0.02, 0.02, "\n".join(lines), transform=ax.transAxes, fontsize=8, va="bottom",
            bbox={"facecolor": "white", "edgecolor": "0.8"})
    ax.add_patch(_circle())
    ax.set_xlim(-1.3, 1.3)
    ax.set_ylim(-1.3, 1.3)
    ax.set_aspect("equal")
    ax.axhline(0, color="0.7", linewidth=0.6)
    ax.axvline(0, color="0.7", linewidth=0.6)
    ax.set_xlabel("real part (relative amplitude)")
    ax.set_ylabel("imaginary part (relative amplitude)")
    ax.set_title(
        f"{title}\nν = {mode.eta:.3g} ± {mode.omega:.4g}i 1/s, T½ = {mode.half_life:.3g} s, "
        f"period = {mode.period:.3g} s",
        fontsize=9,
    )
    return save(fig, path)


def _circle() -> Any:
    from matplotlib.patches import Circle

    return Circle((0, 0), 1.0, fill=False, color="0.8", linestyle=":")


def plot_stability_map(
    stability: StabilityMap,
    line_a: tuple[np.ndarray, np.ndarray],
    line_b: HopfCurve,
    path: str | Path,
    title: str,
    criticality: Sequence[dict[str, Any]] = (),
) -> Path:
    """The δ–W0 plane (Fig. 8): where P is stable, unstable or absent; lines A and B."""
    fig = Figure(figsize=(7.2, 5.2), layout="constrained")
    ax = fig.add_subplot()
    status = np.where(stability.exists, np.where(stability.stable, 1.0, 2.0), 0.0)
    from matplotlib.colors import ListedColormap

    cmap = ListedColormap(["0.85", "#d8f0d0", "#f6c8c0"])
    ax.pcolormesh(
        np.degrees(stability.delta), stability.wind, status, cmap=cmap, vmin=-0.5, vmax=2.5,
        shading="nearest", rasterized=True,
    )
    delta_a, wind_a = line_a
    ax.plot(np.degrees(delta_a), wind_a, "k-", linewidth=1.8, label="line A: minimum wind")
    for k, segment in enumerate(line_b.segments):
        ax.plot(np.degrees(segment[:, 0]), segment[:, 1], color="tab:red", linewidth=1.8,
                label="line B: Hopf" if k == 0 else None)
    for row in criticality:
        for side in ("lower", "upper"):
            kind = row.get(f"{side}_criticality")
            if kind:
                ax.plot(row[f"{side}_delta_deg"], row["wind_m_s"], "o", color="tab:red",
                        markersize=4.5, markerfacecolor="tab:red" if kind == "supercritical"
                        else "white")
    ax.axvline(PAPER_LINE_B_DEG, color="tab:red", linestyle="--", linewidth=1.2,
               label=f"paper's line B: unstable above δ = {PAPER_LINE_B_DEG:g}°")
    if criticality:
        ax.plot([], [], "o", color="tab:red", markersize=4.5, label="supercritical Hopf")
        ax.plot([], [], "o", color="tab:red", markerfacecolor="white", markersize=4.5,
                label="subcritical Hopf")
    ax.fill_between([], [], color="#d8f0d0", label="P stable")
    ax.fill_between([], [], color="#f6c8c0", label="P unstable")
    ax.fill_between([], [], color="0.85", label="no unstalled equilibrium")
    ax.set_xlim(np.degrees(stability.delta[0]), np.degrees(stability.delta[-1]))
    ax.set_ylim(stability.wind[0], stability.wind[-1])
    ax.set_xlabel("bridle angle δ (deg)")
    ax.set_ylabel("wind speed W0 (m/s)")
    ax.set_title(title, fontsize=10)
    ax.legend(fontsize=8, loc="upper left")
    return save(fig, path)


def plot_bifurcation(
    diagrams: Sequence[BifurcationDiagram], path: str | Path, title: str,
    delta_range: tuple[float, float] = (50.0, 85.0),
) -> Path:
    """Γ_max against δ at each wind (Fig. 9): equilibria, Hopf points and periodic branches."""
    fig = Figure(figsize=(5.0 * len(diagrams), 4.8))
    axes = np.atleast_1d(fig.subplots(1, len(diagrams), sharey=True))
    for ax, diagram, letter in zip(axes, diagrams, "abcdefgh"):
        for branch in diagram.fixed_points:
            _draw_branch(ax, np.degrees(branch.delta), np.degrees(branch.gamma), branch, "k",
                         linewidth=1.2)
        for orbits in diagram.branches:
            valid = orbits.valid
            for orbit, ok in zip(orbits.orbits, valid):
                ax.plot(
                    math.degrees(orbit.delta), math.degrees(orbit.gamma_max), "o",
                    markersize=3.2, color="tab:green" if ok else "0.6",
                    markerfacecolor=("tab:green" if ok else "0.6") if orbit.stable else "white",
                )
            for event in orbits.events:
                marker = {"fold": "v", "stall": "X", "zenith": "^", "hopf": "s",
                          "stability": None, "period-doubling": "D", "torus": "P"}[event.kind]
                if marker:
                    ax.plot(math.degrees(event.delta), math.degrees(event.gamma_max), marker,
                            color="tab:purple", markersize=7, markerfacecolor="none")
        for hopf, kind in zip(diagram.hopf, diagram.criticality):
            ax.plot(math.degrees(hopf.delta), math.degrees(hopf.gamma), "s", color="tab:red",
                    markersize=6, markerfacecolor="tab:red" if kind == "supercritical"
                    else "white")
        ax.axhline(90.0, color="0.5", linewidth=0.7, linestyle=":")
        ax.set_xlim(*delta_range)
        ax.set_ylim(55, 92)
        ax.set_xlabel("bridle angle δ (deg)")
        ax.set_title(f"({letter}) W0 = {diagram.wind:g} m/s", fontsize=10)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("Γ_max (orbits), Γ (equilibria) (deg)")
    handles = [
        axes[0].plot([], [], "k-")[0], axes[0].plot([], [], "k--")[0],
        axes[0].plot([], [], "o", color="tab:green", markersize=4)[0],
        axes[0].plot([], [], "o", color="tab:green", markerfacecolor="white", markersize=4)[0],
        axes[0].plot([], [], "s", color="tab:red")[0],
        axes[0].plot([], [], "s", color="tab:red", markerfacecolor="white")[0],
        axes[0].plot([], [], "v", color="tab:purple", markerfacecolor="none")[0],
        axes[0].plot([], [], "X", color="tab:purple", markerfacecolor="none")[0],
        axes[0].plot([], [], "^", color="tab:purple", markerfacecolor="none")[0],
    ]
    labels = ["stable equilibrium", "unstable equilibrium", "stable orbit", "unstable orbit",
              "supercritical Hopf", "subcritical Hopf", "cyclic fold", "orbit stalls",
              "Γ_max = 90°"]
    if any(not ok for d in diagrams for b in d.branches for ok in b.valid):
        # Only when some are drawn: a legend entry for nothing misleads.
        handles.append(axes[0].plot([], [], "o", color="0.6", markersize=4)[0])
        labels.append("orbit past the kite's stall (grey)")
    fig.legend(handles, labels, loc="lower center", ncol=5, fontsize=8,
               bbox_to_anchor=(0.5, -0.08))
    fig.suptitle(title, fontsize=10)
    return save(fig, path)


def plot_orbit_properties(
    diagrams: Sequence[BifurcationDiagram], path: str | Path, title: str
) -> Path:
    """Period and the largest nontrivial Floquet multiplier along each periodic branch."""
    fig = Figure(figsize=(10, 4.2), layout="constrained")
    axes = fig.subplots(1, 2)
    for k, diagram in enumerate(diagrams):
        for j, branch in enumerate(diagram.branches):
            delta = [math.degrees(o.delta) for o in branch.orbits]
            period = [o.period for o in branch.orbits]
            largest = [float(np.abs(o.nontrivial_multipliers).max()) for o in branch.orbits]
            label = f"W0 = {diagram.wind:g} m/s" if j == 0 else None
            axes[0].plot(delta, period, ".-", color=f"C{k}", markersize=3, label=label)
            axes[1].plot(delta, largest, ".-", color=f"C{k}", markersize=3, label=label)
    axes[0].set_ylabel("period T (s)")
    axes[1].set_ylabel("largest nontrivial |Floquet multiplier|")
    axes[1].axhline(1.0, color="0.4", linewidth=0.8, linestyle=":")
    for ax in axes:
        ax.set_xlabel("bridle angle δ (deg)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle(title, fontsize=10)
    return save(fig, path)


def plot_orbit(orbit: PeriodicOrbit, path: str | Path, title: str, stall_angle: float) -> Path:
    """Projections of one periodic orbit (Fig. 10) and its time histories."""
    fig = Figure(figsize=(10, 7.6), layout="constrained")
    axes = fig.subplots(2, 2)
    x = orbit.x
    gamma, dgamma = np.degrees(x[:, 0]), np.degrees(x[:, 1])
    theta, dtheta = np.degrees(x[:, 2]), np.degrees(x[:, 3])
    axes[0, 0].plot(theta, gamma)
    axes[0, 0].set_xlabel("pitch θ (deg)")
    axes[0, 0].set_ylabel("line angle Γ (deg)")
    axes[0, 1].plot(gamma, dgamma)
    axes[0, 1].set_xlabel("line angle Γ (deg)")
    axes[0, 1].set_ylabel("dΓ/dt (deg/s)")
    axes[1, 0].plot(theta, dtheta)
    axes[1, 0].set_xlabel("pitch θ (deg)")
    axes[1, 0].set_ylabel("dθ/dt (deg/s)")
    ax = axes[1, 1]
    ax.plot(orbit.t, gamma, label="Γ")
    ax.plot(orbit.t, theta, label="θ")
    ax.plot(orbit.t, np.degrees(orbit.alpha), label="α")
    ax.axhline(math.degrees(stall_angle), color="tab:red", linestyle=":", label="α_s")
    ax.set_xlabel("time t (s)")
    ax.set_ylabel("angle (deg)")
    ax.legend(fontsize=8, ncol=2)
    for a in axes.flat:
        a.grid(alpha=0.3)
    for a in axes.flat[:3]:
        a.plot(*a.lines[0].get_xydata()[0], "ko", markersize=4)
    mags = np.abs(orbit.nontrivial_multipliers)
    shown = [m for m in mags if m >= ROUND_OFF_MULTIPLIER]
    small = len(mags) - len(shown)
    fig.suptitle(
        f"{title}\nT = {orbit.period:.3f} s, Γ from {math.degrees(orbit.gamma_min):.2f}° to "
        f"{math.degrees(orbit.gamma_max):.2f}°, α_max = {math.degrees(orbit.alpha_max):.2f}°, "
        f"|μ| = 1 (trivial){''.join(f', {m:.3g}' for m in shown)}"
        f"{f' and {small} below {ROUND_OFF_MULTIPLIER:g}' if small else ''} "
        f"({'stable' if orbit.stable else 'unstable'})",
        fontsize=9,
    )
    return save(fig, path)


def plot_gust_wind(response: GustResponse, path: str | Path) -> Path:
    """The wind through the gust (Fig. 11)."""
    fig = Figure(figsize=(6.4, 3.4), layout="constrained")
    ax = fig.add_subplot()
    ax.plot(response.trajectory.t, response.trajectory.wind)
    ax.set_xlabel("time t (s)")
    ax.set_ylabel("wind speed W0 (m/s)")
    ax.set_title("Fig. 11: wind velocity evolution (section-6 gust)", fontsize=10)
    ax.grid(alpha=0.3)
    return save(fig, path)


def plot_gust_response(responses: Sequence[GustResponse], path: str | Path) -> Path:
    """Altitude, bridle angle, pitch and line angle through the gust (Fig. 12), one colour a run."""
    fig = Figure(figsize=(10, 7.2), layout="constrained")
    axes = fig.subplots(2, 2, sharex=True)
    colors = ("tab:red", "tab:blue", "tab:green", "tab:purple")
    for response, color in zip(responses, colors):
        tr = response.trajectory
        if not response.controlled:
            label = "δ held (no control)"
        else:
            lo, hi = (math.degrees(v) for v in response.delta_range)
            label = f"open-loop law, δ in [{lo:.4g}°, {hi:.4g}°]"
        axes[0, 0].plot(tr.t, tr.altitude, color=color)
        axes[0, 0].plot(tr.t, response.line_altitude, color=color, linestyle=":")
        axes[0, 1].plot(tr.t, np.degrees(tr.delta), color=color, label=label)
        axes[1, 0].plot(tr.t, np.degrees(tr.x[:, 2]), color=color)
        axes[1, 1].plot(tr.t, np.degrees(tr.x[:, 0]), color=color)
    axes[0, 0].axhline(PAPER_GUST["uncontrolled_altitude"], color="0.5", linestyle="--",
                       linewidth=0.8, label="paper: uncontrolled climbs to 96 m")
    axes[0, 1].axhline(math.degrees(PAPER_GUST["delta_after"]), color="0.5", linestyle="--",
                       linewidth=0.8, label="paper: the law saturates at 38.5°")
    axes[0, 0].set_ylabel("altitude (m)")
    axes[0, 1].set_ylabel("bridle angle δ (deg)")
    axes[1, 0].set_ylabel("pitch θ (deg)")
    axes[1, 1].set_ylabel("line angle Γ (deg)")
    axes[0, 0].set_title("solid: centre of mass; dotted: point Q (l sin Γ, what the law holds)",
                         fontsize=8)
    for ax in axes.flat:
        ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=7, loc="center right")
    axes[0, 1].legend(fontsize=7, loc="center right")
    for ax in axes[1]:
        ax.set_xlabel("time t (s)")
    fig.suptitle("Fig. 12: behaviour of the kite against the gust (W0 7 → 7.5 m/s, δ0 = 55°)",
                 fontsize=10)
    return save(fig, path)


def plot_saturation(rows: Sequence[dict[str, float]], path: str | Path,
                    delta_range_deg: tuple[float, float]) -> Path:
    """The bridle angle the open-loop law needs against the size of a wind step."""
    fig = Figure(figsize=(6.4, 4.2), layout="constrained")
    ax = fig.add_subplot()
    gust = np.array([r["gust_m_s"] for r in rows])
    required = np.array([r["delta_required_deg"] for r in rows])
    ax.plot(gust, required, "b-", label="δ required by the law")
    for limit in delta_range_deg:
        ax.axhline(limit, color="0.4", linestyle=":", linewidth=0.9)
    lo, hi = (math.degrees(v) for v in PAPER_DELTA_RANGE)
    ax.axhspan(lo, hi, color="tab:orange", alpha=0.12, label="bridle range 38.5°–55° (scenario)")
    ax.plot(PAPER_GUST["gust"], math.degrees(PAPER_GUST["delta_after"]), "rs",
            label="paper: 0.5 m/s gust, saturated at 38.5°")
    step = float(np.min(np.diff(gust))) if gust.size > 1 else 0.0
    for k, (a, b) in enumerate(_runs(~np.isfinite(required))):
        ax.axvspan(gust[a] - 0.5 * step, gust[b - 1] + 0.5 * step, color="0.9",
                   label="the law has no solution" if k == 0 else None)
    ax.set_xlabel("wind step ΔW above 7 m/s (m/s)")
    ax.set_ylabel("bridle angle δ (deg)")
    ax.set_title("Open-loop law: δ needed to hold the altitude of the δ = 55°, 7 m/s trim",
                 fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    return save(fig, path)


def gust_start(t: np.ndarray, wind: np.ndarray, tolerance: float = 0.05) -> float | None:
    """When the wind starts to leave its initial value for good, or None if it never does.

    The gust is where the wind first differs from its initial value (the median over the first
    second, so anemometer noise does not count) by more than ``tolerance`` (m/s); its start is
    the last sample before that within a tenth of the tolerance, so a ramp is dated from its
    foot, not from where it crossed the tolerance.
    """
    if t.size < 2:
        return None
    deviation = np.abs(wind - float(np.median(wind[t <= t[0] + 1.0])))
    away = np.flatnonzero(deviation > tolerance)
    if not away.size:
        return None
    calm = np.flatnonzero(deviation[:away[0]] <= 0.1 * tolerance)
    return float(t[calm[-1]] if calm.size else t[away[0]])


def offline_flight(params: Any, series: dict[str, Any]) -> Any:
    """The model flown offline on the run's inputs: applied δ and (true) wind, or None.

    ``simulate`` with the simulator's fixed RK4 step from the useful equilibrium of the first δ
    and wind, as the simulator starts; only on sim time (log times of a lockstep run are wall
    clock and do not match the model's time).
    """
    from kite_ros.model import simulate
    from kite_ros.model.integrate import Schedule

    wind = series.get("wind_true") or series.get("wind")
    delta = series.get("bridle_angle_joint") or series.get("bridle_angle")
    if wind is None or delta is None or "sim" not in (wind.time_base, delta.time_base):
        return None
    # By stamp where there is one: the time a sample is for, not when it was received.
    wind_t = wind.stamps if wind.stamps is not None else wind.t
    delta_t = delta.stamps if delta.stamps is not None else delta.t
    t0 = max(float(wind_t[0]), float(delta_t[0]))
    t_final = min(float(wind_t[-1]), float(delta_t[-1])) - t0
    if t_final <= 0:
        return None
    # δ̇ and δ̈ enter the rheonomic terms: differentiate the samples, not the interpolant
    # (the second difference of a piecewise-linear curve is a train of spikes).
    # Samples that share a sim time (published while a lockstep tick waited): keep the last.
    t_last, index = np.unique(delta_t[::-1], return_index=True)
    value = np.radians(delta.values[::-1][index])
    rate = np.gradient(value, t_last)
    accel = np.gradient(rate, t_last)
    schedule = Schedule(value=lambda t: float(np.interp(t + t0, t_last, value)),
                        rate=lambda t: float(np.interp(t + t0, t_last, rate)),
                        accel=lambda t: float(np.interp(t + t0, t_last, accel)))
    trajectory = simulate(params, t_final, schedule,
                          lambda t: float(np.interp(t + t0, wind_t, wind.values)), dt=0.01)
    return t0, trajectory


def plot_recorded_run(series: dict[str, Any], missing: Sequence[str], path: str | Path,
                      title: str, params: Any = None) -> Path:
    """A recorded run (``kite-analyze bag``), drawn to judge the control.

    ``series`` maps the names of :data:`kite_ros.analysis.recorded.SERIES` to
    :class:`~kite_ros.analysis.recorded.Series`; a panel whose quantities are missing says so.
    Panels: Q's altitude l·sin Γ against the setpoint; the centre of mass's altitude; Γ and θ;
    α; δ commanded (dashed steps) against applied (solid), the limits the law hit and shaded
    intervals where it saturated; measured and true wind; the line tension; the flight-state
    flags. A dotted line marks the gust's start (from the wind) on every panel, and grey dashes
    the model flown offline on the recorded δ and wind (:func:`offline_flight`), so a departure
    of the nodes from the model shows at once. ``params``: the kite (Table 1 by default).
    """
    from kite_ros.analysis.recorded import FLIGHT_FLAGS, SERIES
    from kite_ros.model import KiteParams

    params = params if params is not None else KiteParams()
    fig = Figure(figsize=(11, 12), layout="constrained")
    axes = fig.subplots(4, 2, sharex=True)
    (q_ax, com_ax), (angle_ax, alpha_ax), (delta_ax, wind_ax), (tension_ax, flag_ax) = axes
    offline = offline_flight(params, series)
    model_style = {"color": "0.45", "linestyle": "--", "linewidth": 1.0}

    def draw(ax: Axes, name: str, label: str | None = None, **style: Any) -> bool:
        if name not in series:
            return False
        s = series[name]
        ax.plot(s.t, s.values, label=f"{label or SERIES[name][0]} [{s.topic}]", **style)
        return True

    def absent(ax: Axes, names: Sequence[str]) -> None:
        gone = [n for n in names if n not in series]
        if gone:
            ax.plot([], [], " ", label="not in the bag: " + ", ".join(gone))

    if "line_angle" in series:
        s = series["line_angle"]
        q_ax.plot(s.t, params.l * np.sin(np.radians(s.values)),
                  label=f"Q altitude l·sin Γ, l = {params.l:g} m [{s.topic}]")
    if "altitude_setpoint" in series:
        # A setpoint holds until the next one: draw each to the end of the run.
        s = series["altitude_setpoint"]
        end = max(float(other.t[-1]) for other in series.values() if other.t.size)
        q_ax.plot(np.append(s.t, end), np.append(s.values, s.values[-1]), color="tab:red",
                  linestyle="--", drawstyle="steps-post",
                  label=f"{SERIES['altitude_setpoint'][0]} [{s.topic}]")
    absent(q_ax, ["line_angle", "altitude_setpoint"])
    q_ax.set_ylabel("altitude of Q (m)")
    draw(com_ax, "altitude")
    absent(com_ax, ["altitude"])
    com_ax.set_ylabel(SERIES["altitude"][0])
    draw(angle_ax, "line_angle")
    draw(angle_ax, "pitch")
    absent(angle_ax, ["line_angle", "pitch"])
    angle_ax.set_ylabel("angle (deg)")
    draw(alpha_ax, "angle_of_attack")
    absent(alpha_ax, ["angle_of_attack"])
    alpha_ax.set_ylabel(SERIES["angle_of_attack"][0])
    if offline is not None:
        t0, tr = offline
        t = tr.t + t0
        q_ax.plot(t, params.l * np.sin(tr.x[:, 0]), label="model offline", **model_style)
        com_ax.plot(t, tr.altitude, label="model offline", **model_style)
        angle_ax.plot(t, np.degrees(tr.x[:, 0]), label="model offline Γ", **model_style)
        angle_ax.plot(t, np.degrees(tr.x[:, 2]), label="model offline θ", **model_style)

    draw(delta_ax, "bridle_angle", label="δ applied", color="tab:blue")
    draw(delta_ax, "bridle_angle_cmd", label="δ commanded", color="tab:orange",
         linestyle="--", drawstyle="steps-post")
    absent(delta_ax, ["bridle_angle", "bridle_angle_cmd"])
    if "saturated" in series:
        s = series["saturated"]
        on = s.values > 0.5
        for k, (a, b) in enumerate(_runs(on)):
            end = s.t[b] if b < s.t.size else s.t[-1]
            for ax in (delta_ax, q_ax):
                ax.axvspan(s.t[a], end, color="tab:orange", alpha=0.15,
                           label="the law saturated" if k == 0 and ax is delta_ax else None)
        if "bridle_angle_cmd" in series and on.any():
            cmd = series["bridle_angle_cmd"]
            held = np.interp(s.t[on], cmd.t, cmd.values)
            for k, limit in enumerate(sorted({round(float(v), 6) for v in held})[:2]):
                delta_ax.axhline(limit, color="0.3", linestyle=":", linewidth=0.9,
                                 label="δ limit the law hit" if k == 0 else None)
    delta_ax.set_ylabel("bridle angle δ (deg)")
    draw(wind_ax, "wind", label="measured")
    draw(wind_ax, "wind_true", label="true", linestyle="--")
    absent(wind_ax, ["wind", "wind_true"])
    wind_ax.set_ylabel("wind W0 (m/s)")
    draw(tension_ax, "line_tension")
    absent(tension_ax, ["line_tension"])
    tension_ax.set_ylabel(SERIES["line_tension"][0])
    for k, name in enumerate(("saturated", *FLIGHT_FLAGS)):
        if name in series:
            s = series[name]
            flag_ax.plot(s.t, 1.2 * k + 0.9 * s.values, drawstyle="steps-post",
                         label=f"{SERIES[name][0]} [{s.topic}]")
    absent(flag_ax, ["saturated", *FLIGHT_FLAGS])
    flag_ax.set_yticks([1.2 * k + 0.45 for k in range(1 + len(FLIGHT_FLAGS))],
                       [SERIES[n][0] for n in ("saturated", *FLIGHT_FLAGS)])
    flag_ax.set_ylabel("flags (raised: true)")

    wind = series.get("wind_true") or series.get("wind")
    # Dated by the samples' own stamps where the bag has them: log times put a lockstep run's
    # wind on sim time only to within the bursts in which the wind node publishes.
    gust = None if wind is None else gust_start(
        wind.t if wind.stamps is None else wind.stamps, wind.values)
    for ax in axes.flat:
        if gust is not None:
            ax.axvline(gust, color="tab:green", linestyle=":", linewidth=1.0,
                       label=f"gust starts, t = {gust:.2f} s" if ax is wind_ax else None)
        if ax is not flag_ax and ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=7)  # the flags' rows are named by their ticks
        ax.grid(alpha=0.3)
    for ax in axes[-1]:
        ax.set_xlabel("sim time since the first /clock message t (s)"
                      if any(s.time_base == "sim" for s in series.values())
                      else "time since the start of the bag t (s)")
    note = f"missing: {'; '.join(missing)}" if missing else "all quantities recorded"
    model = "grey dashes: the model flown offline on the recorded δ and wind" \
        if offline is not None else "no offline model: the bag has no /clock (sim time)"
    fig.suptitle(f"{title}\n{note}\n{model}", fontsize=9)
    return save(fig, path)
