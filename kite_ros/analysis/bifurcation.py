"""Bifurcation diagrams in δ at a fixed wind (the paper's Fig. 9) and the criticality of line B.

:func:`bifurcation_diagram` puts together, for one W0, what Fig. 9 draws: the equilibria as δ
varies with their stability, the Hopf points of point P, and the branch of periodic orbits born
at each Hopf point, continued until it reaches another Hopf point, stalls or reaches Γ = 90°.
As in the paper, all of this is computed with the continuous aerodynamics of eq. 26 (the
project's attached-flow law continued past stall, ``FlatPlateAero.attached``), and the stall
angle of the real kite decides which part of each branch is a solution of the kite with stall.

:func:`criticality_scan` follows the two Hopf points of line B in W0 and says where each is
supercritical (stable orbits born on the unstable side) or subcritical (unstable orbits born on
the stable side), locating the changes (generalised Hopf points) by bisection in W0.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from kite_ros.analysis.branches import Branch, delta_branches
from kite_ros.analysis.orbits import OrbitBranch, continue_from_hopf
from kite_ros.analysis.stability_map import HopfPoint, hopf_points
from kite_ros.model import KiteParams

__all__ = [
    "BifurcationDiagram",
    "bifurcation_diagram",
    "continuous_params",
    "criticality",
    "criticality_scan",
]

#: δ range scanned for Hopf points and allowed to the continuation (rad).
DELTA_RANGE = (math.radians(30.0), math.radians(88.0))
_DELTA_SCAN_STEP = math.radians(0.25)
#: Two Hopf points closer than this in δ (rad) are the same one.
_SAME_HOPF = math.radians(0.05)


def continuous_params(params: KiteParams) -> KiteParams:
    """The kite with the continuous aerodynamics of eq. 26 (the paper's vector field h₂).

    A model with an ``attached`` law (the flat plate) is replaced by it; a model without stall is
    kept as it is. Anything else (a table with its own stall) is refused, since eq. 26 needs the
    attached-flow slope.
    """
    if math.isinf(params.alpha_stall):
        return params
    attached = getattr(params.aero, "attached", None)
    if attached is None:
        raise ValueError(
            f"{type(params.aero).__name__} has no attached-flow law to continue past stall"
        )
    return params.with_(aero=attached)


def criticality(hopf: HopfPoint, branch: OrbitBranch, at_end: bool = False) -> str:
    """``'supercritical'`` or ``'subcritical'`` from the side of δ the orbits lie on.

    Orbits that exist where the equilibrium is unstable make a supercritical Hopf point. With
    ``at_end`` the Hopf point is the one the branch ends at, judged by its last orbit.
    """
    if not branch.orbits:
        return "unknown"
    orbit = branch.orbits[-1] if at_end else branch.orbits[0]
    above = orbit.delta > hopf.delta
    return "supercritical" if above == hopf.unstable_above else "subcritical"


@dataclass
class BifurcationDiagram:
    """Fig. 9 at one wind.

    Attributes
    ----------
    wind
        W0 (m/s).
    fixed_points
        Equilibria as δ varies (continuous aerodynamics), see
        :func:`kite_ros.analysis.branches.delta_branches`.
    hopf
        Every Hopf point of P found along δ, increasing in δ.
    branches
        The periodic branches, each from one of ``hopf``.
    criticality
        ``'supercritical'``, ``'subcritical'`` or ``'stalled'`` (P is past the kite's stall there,
        so no branch is followed) for each Hopf point.
    stall_angle
        α_s of the kite with stall (rad).

    """

    wind: float
    fixed_points: list[Branch]
    hopf: list[HopfPoint]
    branches: list[OrbitBranch] = field(default_factory=list)
    criticality: list[str] = field(default_factory=list)
    stall_angle: float = math.inf

    def hopf_rows(self) -> list[dict[str, float | str]]:
        """CSV rows, one per Hopf point."""
        return [
            {
                "wind_m_s": self.wind,
                "delta_deg": math.degrees(h.delta),
                "theta_deg": math.degrees(h.theta),
                "gamma_deg": math.degrees(h.gamma),
                "omega_rad_s": h.frequency,
                "period_s": h.period,
                "unstable_above": int(h.unstable_above),
                "criticality": c,
            }
            for h, c in zip(self.hopf, self.criticality)
        ]

    def event_rows(self) -> list[dict[str, float | str]]:
        """CSV rows, one per event on the periodic branches (folds, stability, ends)."""
        return [
            {
                "wind_m_s": self.wind,
                "branch": k,
                "event": e.kind,
                "delta_deg": math.degrees(e.delta),
                "gamma_max_deg": math.degrees(e.gamma_max),
                "period_s": e.period,
            }
            for k, b in enumerate(self.branches)
            for e in b.events
        ]


def bifurcation_diagram(
    params: KiteParams,
    wind: float,
    delta_range: tuple[float, float] = DELTA_RANGE,
    progress: Callable[[str], None] | None = None,
    **continuation: object,
) -> BifurcationDiagram:
    """Equilibria, Hopf points and periodic branches in δ at one wind (Fig. 9).

    Parameters
    ----------
    params
        The kite with stall; its stall angle marks where branches stop being physical, and its
        attached-flow law is the continuous model the branches are computed with.
    wind
        W0 (m/s).
    delta_range
        δ range (rad) scanned for Hopf points and allowed to the continuation.
    progress
        Called with a short message as each branch is done.
    **continuation
        Passed to :func:`kite_ros.analysis.orbits.continue_from_hopf`.

    """
    smooth = continuous_params(params)
    fixed = delta_branches(smooth, wind, (math.radians(0.01), math.radians(85.0)))
    grid = np.arange(delta_range[0], delta_range[1] + 1e-12, _DELTA_SCAN_STEP)
    found, _ = hopf_points(smooth, wind, grid)
    diagram = BifurcationDiagram(wind, fixed, found, stall_angle=params.alpha_stall)
    labels: dict[int, str] = {}
    for i, hopf in enumerate(found):
        if i in labels:
            continue
        if abs(hopf.theta) >= params.alpha_stall:
            labels[i] = "stalled"
            continue
        branch = continue_from_hopf(
            smooth,
            hopf,
            delta_range=delta_range,
            stall_angle=params.alpha_stall,
            **continuation,  # type: ignore[arg-type]
        )
        diagram.branches.append(branch)
        labels[i] = criticality(hopf, branch)
        if branch.ended_by == "hopf":
            end = branch.events[-1].delta
            for j, other in enumerate(found):
                if j not in labels and abs(other.delta - end) < 20 * _SAME_HOPF:
                    labels[j] = criticality(other, branch, at_end=True)
        if progress:
            progress(
                f"W0 = {wind:g} m/s: branch from δ = {math.degrees(hopf.delta):.3f}° "
                f"({labels[i]}), {len(branch.orbits)} orbits, ended by {branch.ended_by}"
            )
    diagram.criticality = [labels[i] for i in range(len(found))]
    return diagram


def _classified_hopf(
    params: KiteParams, wind: float, delta_range: tuple[float, float]
) -> list[tuple[HopfPoint, str]]:
    """The Hopf points of P below stall at one wind, in increasing δ, with their criticality."""
    smooth = continuous_params(params)
    grid = np.arange(delta_range[0], delta_range[1] + 1e-12, _DELTA_SCAN_STEP)
    found, _ = hopf_points(smooth, wind, grid)
    out = []
    for hopf in found:
        if abs(hopf.theta) >= params.alpha_stall:
            continue
        # One small orbit is enough: its side of the Hopf point is the criticality.
        branch = continue_from_hopf(
            smooth, hopf, delta_range=delta_range, max_orbits=1, stop_at_stall=False
        )
        out.append((hopf, criticality(hopf, branch)))
    return out


def criticality_scan(
    params: KiteParams,
    winds: np.ndarray,
    delta_range: tuple[float, float] = DELTA_RANGE,
    tol: float = 0.01,
    progress: Callable[[float], None] | None = None,
) -> tuple[list[dict[str, float | str]], list[dict[str, float | int]]]:
    """Criticality of the lower and upper Hopf points of line B over a range of winds.

    Parameters
    ----------
    params
        The kite with stall.
    winds
        W0 values (m/s), increasing.
    delta_range
        δ range scanned (rad).
    tol
        Width (m/s) to which a change of criticality is bisected.
    progress
        Called with the fraction done.

    Returns
    -------
    scan : list of dict
        Per wind: the δ of the lower and upper Hopf points (deg) and their criticality.
    changes : list of dict
        Per change of criticality: which Hopf point (0 lower, 1 upper) and the wind (m/s).

    """
    scan: list[dict[str, float | str]] = []
    kinds: list[list[str]] = []
    for n, wind in enumerate(winds):
        found = _classified_hopf(params, float(wind), delta_range)
        row: dict[str, float | str] = {"wind_m_s": float(wind)}
        for k, name in enumerate(("lower", "upper")):
            hopf, kind = found[k] if k < len(found) else (None, "")
            row[f"{name}_delta_deg"] = math.degrees(hopf.delta) if hopf else math.nan
            row[f"{name}_criticality"] = kind
        scan.append(row)
        kinds.append([kind for _, kind in found])
        if progress:
            progress((n + 1) / len(winds))
    changes: list[dict[str, float | int]] = []
    for k in range(2):
        for a in range(len(winds) - 1):
            ka, kb = kinds[a], kinds[a + 1]
            if len(ka) == len(kb) == 2 and ka[k] != kb[k]:
                lo, hi = float(winds[a]), float(winds[a + 1])
                while hi - lo > tol:
                    mid = 0.5 * (lo + hi)
                    types = [kind for _, kind in _classified_hopf(params, mid, delta_range)]
                    if len(types) != 2:
                        break
                    lo, hi = (mid, hi) if types[k] == ka[k] else (lo, mid)
                changes.append({"hopf": k, "wind_m_s": 0.5 * (lo + hi)})
    return scan, changes
