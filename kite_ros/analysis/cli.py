"""``kite-analyze``: regenerate the paper's results as figures (PNG) and numbers (CSV).

Usage::

    kite-analyze equilibria [--out DIR] [--params YAML]      # Figs. 3, 4, 5 and δ branches
    kite-analyze modes [--delta DEG] [--wind M/S]              # Tables 2, 3; Figs. 6, 7
    kite-analyze stability-map [--grid N] [--no-criticality]   # Fig. 8: lines A and B
    kite-analyze orbits [--winds 6.5 7.5 10] [--orbit-delta 67]  # Figs. 9 and 10
    kite-analyze gust                                          # Figs. 11, 12; saturation
    kite-analyze control [--quick] [--laws pid lqr] [--nmpc-long]  # closed loop 1-6, winch 7
    kite-analyze all                                           # everything above
    kite-analyze bag BAG_DIR                                   # plots of a recorded run

Figures and CSV files go to ``--out`` (``figures/`` by default), each CSV next to the figure of
the same name. ``--out``, ``--params`` and ``--quiet`` go before or after the subcommand.
Progress goes to stderr. A bad input (a missing or broken bag, a missing or invalid parameter
file) is one line on stderr and exit status 2.
"""

from __future__ import annotations

import argparse
import csv
import math
import sys
import time
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from kite_ros.compiled import KERNELS

__all__ = ["main"]


class Progress:
    """Simple progress lines on stderr: stages with the elapsed time, and fractions."""

    def __init__(self, enabled: bool = True) -> None:
        self.enabled = enabled
        self.start = time.perf_counter()
        self._last: dict[str, int] = {}

    def say(self, message: str) -> None:
        """Print one line with the time since the start."""
        if self.enabled:
            print(f"[{time.perf_counter() - self.start:7.1f} s] {message}", file=sys.stderr,
                  flush=True)

    def fraction(self, label: str) -> Callable[[float], None]:
        """A callback printing ``label`` at every further 20 % done."""

        def report(done: float) -> None:
            step = int(done * 5)
            if step > self._last.get(label, 0):
                self._last[label] = step
                self.say(f"{label}: {100 * step // 5} %")

        return report


def write_csv(path: Path, rows: Iterable[dict[str, Any]]) -> Path:
    """Write dict rows as CSV (columns in first-seen order; floats in full precision)."""
    rows = list(rows)
    columns: list[str] = []
    for row in rows:
        columns += [k for k in row if k not in columns]
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=columns)
        writer.writeheader()
        for row in rows:
            writer.writerow(
                {k: repr(float(v)) if isinstance(v, (float, np.floating)) else v
                 for k, v in row.items()}
            )
    return path


def _params(path: str | None) -> Any:
    from kite_ros.model import KiteParams, load_params

    if path is None:
        return KiteParams()
    if not Path(path).is_file():
        raise _InputError(f"{path}: no such parameter file")
    try:
        return load_params(path)
    except ValueError as exc:
        raise _InputError(str(exc)) from exc


def run_equilibria(params: Any, out: Path, progress: Progress) -> list[Path]:
    """Figs. 3–5 and the equilibria against δ."""
    from kite_ros.analysis import figures
    from kite_ros.analysis.branches import delta_branches, wind_branch
    from kite_ros.analysis.kites import ALEXANDER_STEVENSON_DELTA, alexander_stevenson_kite

    files = []
    kite = alexander_stevenson_kite()
    branch = wind_branch(kite, ALEXANDER_STEVENSON_DELTA)
    counts = _equilibrium_counts(branch)
    progress.say(f"Fig. 3: Alexander & Stevenson kite, {counts}")
    files.append(write_csv(out / "fig03_alexander_stevenson.csv", branch.rows()))
    files.append(figures.plot_wind_branches(
        [branch], "gamma", out / "fig03_alexander_stevenson.png",
        "Fig. 3: Γ against W0, Alexander & Stevenson kite (6 kg, 27 m², r = 0.7289 m, "
        "δ = 72.535°)", wind_range=(2.0, 12.0),
        note="c = 1 m (from the bridle legs), x_COM = 0.5c, r_g = c/√12, l = 100 m; "
             "stall drop spread over 2°\n" + counts,
    ))
    deltas_deg = (30.0, 45.0, 60.0, 72.0)
    branches = [wind_branch(params, math.radians(d)) for d in deltas_deg]
    labels = [f"δ = {d:g}°" for d in deltas_deg]
    rows = [row for b in branches for row in b.rows()]
    for name, quantity, title in (
        ("fig04_pitch_vs_wind", "theta", "Fig. 4: equilibrium pitch against W0 (Table 1 kite)"),
        ("fig05_altitude_vs_wind", "altitude", "Fig. 5: equilibrium altitude against W0 "
                                               "(Table 1 kite)"),
    ):
        files.append(write_csv(out / f"{name}.csv", rows))
        files.append(figures.plot_wind_branches(
            branches, quantity, out / f"{name}.png", title, labels,
            note="faded: past stall",
        ))
    progress.say("Figs. 4, 5: Table 1 kite at δ = 30, 45, 60, 72°")
    winds = (6.0, 6.5, 7.5, 10.0)
    by_wind = {w: delta_branches(params, w) for w in winds}
    files.append(write_csv(
        out / "equilibria_vs_delta.csv",
        [row for bs in by_wind.values() for b in bs for row in b.rows()],
    ))
    files.append(figures.plot_delta_branches(
        by_wind, out / "equilibria_vs_delta.png",
        "Equilibria against the bridle angle (Table 1 kite, flat plate with stall)",
    ))
    progress.say("equilibria against δ at W0 = 6, 6.5, 7.5, 10 m/s")
    return files


def _equilibrium_counts(branch: Any) -> str:
    """Where a branch has one, two or three airborne equilibria per wind (for the figure note)."""
    winds = np.linspace(2.0, 12.0, 2001)
    # Count the branch's crossings of each wind level (each crossing is one equilibrium).
    along = branch.wind.copy()
    along[~branch.airborne] = np.nan
    ok = np.isfinite(along[:-1]) & np.isfinite(along[1:])
    lo = np.minimum(along[:-1], along[1:])[ok]
    hi = np.maximum(along[:-1], along[1:])[ok]
    count = ((winds[:, None] >= lo) & (winds[:, None] < hi)).sum(axis=1)
    three = winds[count >= 3]
    if not count.any():
        return "no equilibrium"
    if three.size:
        return f"three equilibria for W0 in [{three.min():.2f}, {three.max():.2f}] m/s"
    return "at most two equilibria per wind"


def run_modes(params: Any, out: Path, progress: Progress, delta_deg: float,
              wind: float) -> list[Path]:
    """Tables 2–3 and the vector diagrams of Figs. 6–7."""
    from kite_ros.analysis import figures
    from kite_ros.analysis.mode_shapes import mode_phasors, mode_table
    from kite_ros.model import modes

    delta = math.radians(delta_deg)
    try:
        found = modes(params, delta, wind)
    except ValueError as exc:  # no point P there, or δ, W0 out of range
        raise _InputError(str(exc)) from exc
    files = [write_csv(out / "tables_2_3_modes.csv", mode_table(params, delta, wind))]
    phasor_rows = [
        {"mode": m.name, "component": name, "amplitude": abs(v),
         "phase_deg": math.degrees(np.angle(v)), "re": v.real, "im": v.imag}
        for m in found for name, v in mode_phasors(m).items()
    ]
    files.append(write_csv(out / "fig06_07_mode_shapes.csv", phasor_rows))
    for mode, number in zip(found, (6, 7)):
        files.append(figures.plot_mode(
            mode, out / f"fig{number:02d}_{mode.name}_mode.png",
            f"Fig. {number}: {mode.name} mode at δ = {delta_deg:g}°, W0 = {wind:g} m/s",
        ))
        progress.say(f"{mode.name} mode: η = {mode.eta:.4g} 1/s, ω = {mode.omega:.4g} rad/s")
    return files


def run_stability_map(params: Any, out: Path, progress: Progress, grid: int,
                      criticality: bool) -> list[Path]:
    """Fig. 8: the δ–W0 map, lines A and B, and the Hopf criticality along line B."""
    from kite_ros.analysis import figures
    from kite_ros.analysis.bifurcation import criticality_scan
    from kite_ros.analysis.stability_map import hopf_curve, minimum_wind_curve, stability_map

    delta = np.radians(np.linspace(10.0, 88.0, grid))
    wind = np.linspace(1.0, 16.0, grid)
    started = time.perf_counter()
    stability = stability_map(params, delta, wind, progress.fraction("stability map"))
    progress.say(f"stability map {grid} × {grid}: {time.perf_counter() - started:.2f} s")
    fine = np.radians(np.linspace(10.0, 88.0, 4 * grid))
    line_a = (fine, minimum_wind_curve(params, fine))
    line_b = hopf_curve(params, stability)
    progress.say(f"line A ({fine.size} points), line B ({len(line_b.segments)} segment(s))")
    files = [
        write_csv(out / "fig08_stability_map.csv", stability.rows()),
        write_csv(out / "fig08_line_a.csv", [
            {"delta_deg": math.degrees(d), "minimum_wind_m_s": float(w)}
            for d, w in zip(*line_a)
        ]),
        write_csv(out / "fig08_line_b.csv", line_b.rows()),
    ]
    scan: list[dict[str, Any]] = []
    if criticality:
        scan, changes = criticality_scan(
            params, np.arange(6.25, 14.01, 0.5), progress=progress.fraction("Hopf criticality")
        )
        files.append(write_csv(out / "fig08_hopf_criticality.csv", scan))
        files.append(write_csv(out / "fig08_criticality_changes.csv", changes))
        for change in changes:
            side = ("lower", "upper")[int(change["hopf"])]
            progress.say(f"{side} Hopf point changes criticality at W0 ≈ "
                         f"{change['wind_m_s']:.2f} m/s")
    files.append(figures.plot_stability_map(
        stability, line_a, line_b, out / "fig08_stability_map.png",
        "Fig. 8: stability of P in the δ–W0 plane (Table 1 kite, flat plate with stall)", scan,
    ))
    return files


def run_orbits(params: Any, out: Path, progress: Progress, winds: Sequence[float],
               orbit_wind: float, orbit_delta_deg: float) -> list[Path]:
    """Fig. 9 (bifurcation diagrams at each wind) and Fig. 10 (one orbit)."""
    from kite_ros.analysis import figures
    from kite_ros.analysis.bifurcation import bifurcation_diagram, continuous_params
    from kite_ros.analysis.orbits import orbit_at

    diagrams = []
    for wind in winds:
        started = time.perf_counter()
        diagram = bifurcation_diagram(params, wind, progress=progress.say)
        progress.say(f"Fig. 9 at W0 = {wind:g} m/s: {time.perf_counter() - started:.1f} s")
        diagrams.append(diagram)
    orbit_rows, hopf_rows, event_rows, fixed_rows = [], [], [], []
    for diagram in diagrams:
        hopf_rows += diagram.hopf_rows()
        event_rows += diagram.event_rows()
        for k, branch in enumerate(diagram.branches):
            orbit_rows += [{"branch": k, **row} for row in branch.rows()]
        fixed_rows += [row for b in diagram.fixed_points for row in b.rows()]
    files = [
        write_csv(out / "fig09_orbits.csv", orbit_rows),
        write_csv(out / "fig09_hopf_points.csv", hopf_rows),
        write_csv(out / "fig09_events.csv", event_rows),
        write_csv(out / "fig09_equilibria.csv", fixed_rows),
        figures.plot_bifurcation(
            diagrams, out / "fig09_bifurcation.png",
            "Fig. 9: bifurcation diagrams (continuous aerodynamics, eq. 26)",
        ),
        figures.plot_orbit_properties(
            diagrams, out / "fig09_orbit_properties.png",
            "Periodic branches of Fig. 9: period and stability",
        ),
    ]
    delta = math.radians(orbit_delta_deg)
    smooth = continuous_params(params)
    orbit = None
    for diagram in diagrams:
        if not math.isclose(diagram.wind, orbit_wind):
            continue
        for branch in diagram.branches:
            try:
                orbit = orbit_at(smooth, branch, delta)
                break
            except ValueError:
                continue
    if orbit is None:
        progress.say(f"Fig. 10: no branch at W0 = {orbit_wind:g} m/s reaches "
                     f"δ = {orbit_delta_deg:g}° (skipped)")
        return files
    files.append(write_csv(out / "fig10_orbit.csv", [
        {"t_s": float(t), "gamma_deg": math.degrees(x[0]), "gamma_rate_deg_s": math.degrees(x[1]),
         "theta_deg": math.degrees(x[2]), "theta_rate_deg_s": math.degrees(x[3]),
         "alpha_deg": math.degrees(a)}
        for t, x, a in zip(orbit.t, orbit.x, orbit.alpha)
    ]))
    files.append(figures.plot_orbit(
        orbit, out / "fig10_orbit.png",
        f"Fig. 10: periodic orbit at δ = {orbit_delta_deg:g}°, W0 = {orbit_wind:g} m/s",
        params.alpha_stall,
    ))
    progress.say(f"Fig. 10: T = {orbit.period:.3f} s, Γ_max = "
                 f"{math.degrees(orbit.gamma_max):.2f}°, multipliers "
                 f"{np.round(np.abs(orbit.multipliers), 4)}")
    return files


def run_gust(params: Any, out: Path, progress: Progress) -> list[Path]:
    """Figs. 11–12 and the saturation of the open-loop law."""
    from kite_ros.analysis import figures
    from kite_ros.analysis.gust import PAPER_DELTA_RANGE, gust_response, required_bridle_angles
    from kite_ros.control import DELTA_SEARCH

    without = gust_response(params, controlled=False)
    progress.say(f"gust without control: the centre of mass climbs to "
                 f"{without.trajectory.altitude.max():.2f} m")
    with_control = gust_response(params, controlled=True)
    final = math.degrees(with_control.trajectory.delta[-1])
    progress.say(f"gust with control: δ ends at {final:.2f}°")
    paper_range = PAPER_DELTA_RANGE
    limited = gust_response(params, controlled=True, delta_range=paper_range)
    offset = limited.line_altitude[-1] - limited.setpoint
    progress.say(f"gust with control limited to 38.5-55°: Q settles {offset:+.3f} m off")
    rows = [{"run": "no_control", **r} for r in without.rows()]
    rows += [{"run": "open_loop", **r} for r in with_control.rows()]
    rows += [{"run": "open_loop_38.5_55_deg", **r} for r in limited.rows()]
    gusts = np.round(np.arange(-1.0, 2.5001, 0.05), 10)
    saturation = required_bridle_angles(params, gusts)
    clamped_rows = required_bridle_angles(params, gusts, delta_range=paper_range)
    for row, clamped in zip(saturation, clamped_rows):
        row["delta_command_38.5_55_deg"] = clamped["delta_command_deg"]
        row["saturated_38.5_55_deg"] = clamped["saturated"]
    limits = tuple(math.degrees(v) for v in DELTA_SEARCH)
    return [
        write_csv(out / "fig12_gust_response.csv", rows),
        figures.plot_gust_wind(without, out / "fig11_gust_wind.png"),
        figures.plot_gust_response([without, with_control, limited],
                                   out / "fig12_gust_response.png"),
        write_csv(out / "fig12_saturation.csv", saturation),
        figures.plot_saturation(saturation, out / "fig12_saturation.png",
                                (limits[0], limits[1])),
    ]


def run_control(params: Any, out: Path, progress: Progress, quick: bool,
                laws: Sequence[str], nmpc_long: bool,
                scenarios: Sequence[int] = (1, 2, 3, 4, 5, 6, 7)) -> list[Path]:
    """The closed-loop scenarios of issue 8 and the winch's results of issue 9 (7).

    A CSV and a figure each, and one table over them. Scenario 7 is ``kite-analyze winch``'s
    study (:func:`~kite_ros.analysis.winch_study.winch_results`) beside the δ and r results,
    the large gusts flown by the pumping planner too unless ``quick``.
    """
    from kite_ros.analysis import control_figures as cf
    from kite_ros.analysis import control_study as cs
    from kite_ros.analysis.margins import margin_grid

    files: list[Path] = []
    table: list[dict[str, Any]] = []
    rows: list[dict[str, Any]]
    flights: dict[str, Any]
    long_laws = [law for law in laws if nmpc_long or law != "nmpc"]
    skipped = [law for law in laws if law not in long_laws]
    not_flown = ("not flown: nmpc runs at about 0.7x real time (a 600 s flight takes ~7 min); "
                 "--nmpc-long flies it")

    def save(name: str, rows: list[dict[str, Any]]) -> None:
        files.append(write_csv(out / f"control_{name}.csv", rows))

    # 1: the section-6 gust
    if 1 in scenarios:
        rows, flights = cs.gust_study(params, laws, t_final=45.0 if quick else 120.0)
        save("s1_gust", rows)
        files.append(cf.plot_flights(flights, out / "control_s1_gust.png",
                                     "Scenario 1: section-6 gust, δ 38.5-55°, r 0.7-1.3 m"))
        for row in rows:
            met = (row["peak_error_m"] <= 0.05 and abs(row["final_error_m"]) <= 0.01
                   and not row["at_limit_end"])
            table.append({"scenario": "1 gust 7->7.5 m/s", "case": "", "law": row["law"],
                          "metric": "peak / final |Q - setpoint| (m)",
                          "value": f"{row['peak_error_m']:.3f} / {row['final_error_m']:+.4f}",
                          "target": "<= 0.05 / <= 0.01, off limits at end",
                          "verdict": "met" if met else "not met"})
        progress.say("scenario 1: " + ", ".join(f"{r['law']} peak {r['peak_error_m']:.3f} m"
                                               for r in rows))

    # 2: larger gusts up and down
    if 2 in scenarios:
        rows, flights = cs.larger_gust_study(params, laws, t_final=30.0 if quick else 90.0)
        save("s2_larger_gusts", rows)
        files.append(cf.plot_flights(flights, out / "control_s2_larger_gusts.png",
                                     "Scenario 2: ±1 m/s ramps, 1-cosine gusts, IEC EOG "
                                     "(δ 20-80°, r 0.7-1.3 m)"))
        for row in rows:
            held = "peak_error_m" in row
            table.append({"scenario": "2 larger gusts", "case": row["wind"], "law": row["law"],
                          "metric": "peak |Q - setpoint| (m)",
                          "value": f"{row['peak_error_m']:.3f}" if held else "",
                          "target": "held where an equilibrium exists", "verdict": row["verdict"]})
        progress.say("scenario 2: done")

    # 3: the Hopf band
    if 3 in scenarios:
        hopf_laws = [law for law in laws if law != "pid"]
        rows, flights = cs.hopf_study(params, hopf_laws, t_final=20.0 if quick else None)
        save("s3_hopf", rows)
        files.append(cf.plot_flights({f"/{k}": v for k, v in flights.items()},
                                     out / "control_s3_hopf.png",
                                     "Scenario 3: W0 = 6.5 m/s, δ = 67° (Hopf band), Γ 1° off",
                                     quantity="gamma"))
        for row in rows:
            table.append({"scenario": "3 Hopf band", "case": "", "law": row["law"],
                          "metric": "RMS of Γ - Γ_eq (deg)", "value": f"{row['rms_gamma_deg']:.3f}",
                          "target": "< 0.1 (lqr, nmpc)",
                          "verdict": ("met" if row["rms_gamma_deg"] < 0.1 else "not met")
                          if row["law"] in ("lqr", "nmpc") else "shown beside"})
        if "pid" in laws:
            table.append({"scenario": "3 Hopf band", "case": "", "law": "pid",
                          "metric": "RMS of Γ - Γ_eq (deg)", "value": "", "target": "",
                          "verdict": "not flown: the target is for lqr and nmpc (pid on Q alone "
                                     "does not stabilise the band, scenario 6)"})
        progress.say("scenario 3: " + ", ".join(f"{r['law']} {r['rms_gamma_deg']:.3f}°"
                                               for r in rows))

    # 4: turbulence
    if 4 in scenarios:
        intensities = (0.10,) if quick else (0.05, 0.10, 0.15)
        # pid and lqr fly again in their winch mode: extra rows, the baselines unchanged.
        winch_laws = [law for law in ("pid", "lqr") if law in long_laws]
        rows, flights = cs.turbulence_study(params, long_laws, intensities,
                                            t_final=30.0 if quick else 600.0,
                                            winch_laws=winch_laws)
        if not quick:  # what δ and r can hold in these winds (~1 min of CPU)
            save("s4_envelope_bound", cs.envelope_bound(params, intensities))
        rows += [{"intensity": i, "law": law, "verdict": not_flown}
                 for i in intensities for law in skipped]
        save("s4_turbulence", rows)
        files.append(cf.plot_flights(flights, out / "control_s4_turbulence.png",
                                     f"Scenario 4: von Kármán turbulence about "
                                     f"{cs.turbulence_setpoint(params)[0]:g} m/s, seeded"))
        for row in rows:
            if "rms_error_m" not in row:
                table.append({"scenario": "4 turbulence", "case": f"{row['intensity']:.0%}",
                              "law": row["law"], "metric": "RMS |Q - setpoint| (m)", "value": "",
                              "target": "", "verdict": row["verdict"]})
                continue
            ratios = ""
            for key, what in (("best", "best"), ("best_winch", "best with the winch")):
                if row.get(key):
                    ratios = (f"{what}: {row[key + '_over_open_loop']:.3f}x open loop, "
                              f"{row[key + '_over_held']:.3f}x held")
                    ok = (row[key + "_over_open_loop"] <= 0.3 and row[key + "_over_held"] <= 0.1
                          and not row["stalled"] and not row["ground"])
                    ratios += "; met" if ok else "; not met"
            table.append({"scenario": "4 turbulence", "case": f"{row['intensity']:.0%}",
                          "law": row["law"], "metric": "RMS |Q - setpoint| (m)",
                          "value": f"{row['rms_error_m']:.4f}"
                                   + (" stalled" if row["stalled"] else "")
                                   + (" ground" if row["ground"] else ""),
                          "target": "best <= 0.3x open loop, <= 0.1x held", "verdict": ratios})
        progress.say("scenario 4: done")

    # 5: robustness
    if 5 in scenarios:
        corners = cs.CORNERS[::7] if quick else cs.CORNERS
        rows, flights = cs.robustness_study(params, long_laws, t_gust=45.0 if quick else 120.0,
                                            t_turbulence=30.0 if quick else 600.0,
                                            corners=corners)
        rows += [{"scenario": s, "law": law, "kite": "", "verdict": not_flown}
                 for s in ("gust", "turbulence") for law in skipped]
        save("s5_robustness", rows)
        files.append(cf.plot_worst(rows, out / "control_s5_robustness.png"))
        for row in rows:
            if "worst_of" in row or "verdict" in row:
                metric = row.get("worst_of", "")
                table.append({"scenario": f"5 robustness ({row['scenario']})",
                              "case": row.get("kite", ""), "law": row["law"],
                              "metric": f"worst {metric} (m)" if metric else "",
                              "value": f"{row[metric]:.4f}" if metric else "",
                              "target": "worst case reported", "verdict": row.get("verdict", "")})
        progress.say("scenario 5: done")

    # 6: margins
    if 6 in scenarios:
        deltas = list(np.radians([45.0, 67.0] if quick else np.arange(40.0, 77.6, 2.5)))
        winds = [6.5, 8.0] if quick else list(np.arange(6.0, 10.01, 0.5))
        rows = list(margin_grid(params, deltas, winds))
        save("s6_margins", rows)
        files.append(cf.plot_margins(rows, out / "control_s6_margins.png", hopf=(60.7, 75.5)))
        for law in ("pid", "lqr"):
            mine = [r for r in rows if r["law"] == law]
            # |…|: a negative gain margin is a reduction the loop tolerates, a negative phase
            # margin a crossover past −180°; both count by their distance.
            good = [r for r in mine if r["stable"] and abs(r["gain_margin_db"]) >= 6.0
                    and abs(r["phase_margin_deg"]) >= 45.0]
            table.append({"scenario": "6 margins", "case": f"{len(mine)} grid points", "law": law,
                          "metric": "points with |GM| >= 6 dB, |PM| >= 45 deg, stable",
                          "value": f"{len(good)}/{len(mine)}",
                          "target": "all where the law flies",
                          "verdict": "met" if mine and len(good) == len(mine) else "not met"})
            disk = [r for r in mine if r["stable"] and r["disk_gain_margin_db"] >= 6.0
                    and r["disk_phase_margin_deg"] >= 45.0]
            worst = min(mine, key=lambda r: r["disk_margin"]) if mine else None
            table.append({"scenario": "6 margins", "case": f"{len(mine)} grid points", "law": law,
                          "metric": "points with disk margins >= 6 dB, 45 deg, stable",
                          "value": f"{len(disk)}/{len(mine)}" + (
                              f" (worst {worst['disk_gain_margin_db']:.2f} dB, "
                              f"{worst['disk_phase_margin_deg']:.1f} deg)" if worst else ""),
                          "target": "all where the law flies",
                          "verdict": "met" if mine and len(disk) == len(mine) else "not met"})
        progress.say("scenario 6: done")

    # 7: the ground winch beside δ and r (issue 9): envelope, large gusts, pumping
    if 7 in scenarios:
        from kite_ros.analysis.winch_study import winch_results, winch_table_rows

        result = winch_results(params, out, progress, quick, planner=not quick)
        files += result.files
        table += winch_table_rows(result, planner_flown=not quick)
        progress.say("scenario 7: done")
    files.append(write_csv(out / "control_table.csv", table))
    files.append(_write_markdown(out / "control_table.md", table))
    return files


def _write_markdown(path: Path, rows: Sequence[dict[str, Any]]) -> Path:
    columns = list(rows[0]) if rows else []
    lines = ["| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]
    lines += ["| " + " | ".join(str(row.get(c, "")).replace("|", "\\|") for c in columns) + " |"
              for row in rows]
    path.write_text("\n".join(lines) + "\n")
    return path


def run_bag(bag: str, out: Path, progress: Progress) -> list[Path]:
    """Plots and CSV of a recorded run."""
    from kite_ros.analysis import figures
    from kite_ros.analysis.recorded import read_run

    series, missing = read_run(bag)
    if not series:
        raise _InputError(f"{bag}: none of the kite's topics is in the bag "
                          f"(looked for {'; '.join(missing)})")
    for line in missing:
        progress.say(f"not in the bag: {line}")
    name = Path(bag).resolve().name
    rows = [
        {"quantity": s.name, "topic": s.topic, "t_s": float(t), "value": float(v)}
        for s in series.values() for t, v in zip(s.t, s.values)
    ]
    return [
        write_csv(out / f"bag_{name}.csv", rows),
        figures.plot_recorded_run(series, missing, out / f"bag_{name}.png",
                                  f"Recorded run: {name}"),
    ]


class _InputError(Exception):
    """A bad input: reported as one line, exit status 2."""


def _grid_size(text: str) -> int:
    value = int(text)
    if not 10 <= value <= 2000:
        raise argparse.ArgumentTypeError(f"grid must be within [10, 2000], got {value}")
    return value


def _add_common_options(parser: argparse.ArgumentParser, defaults: bool) -> None:
    """``--out``, ``--params``, ``--quiet``; ``defaults=False`` leaves them unset when absent."""

    def default(value: Any) -> Any:
        return value if defaults else argparse.SUPPRESS

    parser.add_argument("--out", default=default("figures"),
                        help="output directory (default: figures)")
    parser.add_argument("--params", default=default(None),
                        help="kite parameter YAML (default: Table 1, calibrated)")
    parser.add_argument("--quiet", action="store_true", default=default(False),
                        help="no progress on stderr")


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="kite-analyze",
        description="Reproduce the single-line kite paper's results from the model.",
    )
    _add_common_options(parser, defaults=True)
    # The same options after the subcommand; without defaults there, so that a value given
    # before the subcommand is not overwritten by the subcommand's default.
    common = argparse.ArgumentParser(add_help=False)
    _add_common_options(common, defaults=False)
    commands = parser.add_subparsers(dest="command", required=True)

    def command(name: str, help: str) -> argparse.ArgumentParser:
        return commands.add_parser(name, help=help, parents=[common])

    command("equilibria", help="Figs. 3-5 and equilibria against δ")
    modes = command("modes", help="Tables 2-3, Figs. 6-7")
    modes.add_argument("--delta", type=float, default=45.0, help="bridle angle (deg)")
    modes.add_argument("--wind", type=float, default=6.0, help="wind speed (m/s)")
    smap = command("stability-map", help="Fig. 8")
    smap.add_argument("--grid", type=_grid_size, default=200, help="grid points per axis")
    smap.add_argument("--no-criticality", action="store_true",
                      help="skip the Hopf criticality scan along line B")
    orbits = command("orbits", help="Figs. 9-10")
    orbits.add_argument("--winds", type=float, nargs="+", default=[6.5, 7.5, 10.0],
                        help="wind speeds of the bifurcation diagrams (m/s)")
    orbits.add_argument("--orbit-wind", type=float, default=6.5, help="Fig. 10 wind (m/s)")
    orbits.add_argument("--orbit-delta", type=float, default=67.0, help="Fig. 10 δ (deg)")
    command("gust", help="Figs. 11-12 and the control's saturation")
    ctl = command("control", help="closed-loop scenarios 1-6 (issue 8) and 7, the ground winch "
                                  "beside them (issue 9): CSV, figures, table")
    ctl.add_argument("--quick", action="store_true",
                     help="short flights, one intensity, two kites, a 2 x 2 margin grid")
    ctl.add_argument("--laws", nargs="+", default=None,
                     help="laws to fly (default: every law in kite_ros.control.LAWS)")
    ctl.add_argument("--scenarios", type=int, nargs="+", choices=range(1, 8),
                     default=[1, 2, 3, 4, 5, 6, 7],
                     help="which scenarios (default: all seven; 7 is kite-analyze winch's "
                          "study with the large gusts flown by the pumping planner too, about "
                          "50 min of CPU, two processes side by side, the planner left out "
                          "with --quick)")
    ctl.add_argument("--nmpc-long", action="store_true",
                     help="fly nmpc in the 600 s scenarios 4 and 5 too (about 7 min a flight)")
    winch = command("winch", help="the ground winch (issue 9): modes against l, envelope, "
                                  "large gusts, pumping")
    winch.add_argument("--quick", action="store_true",
                       help="fewer line lengths, a coarse envelope, short gusts, one cycle")
    winch.add_argument("--gust-bound", action="store_true",
                       help="also the large gusts' optimal-plan bound, the wind known, and "
                            "the drop's quasi-steady peak (about 40 min of CPU)")
    winch.add_argument("--causal-bound", action="store_true",
                       help="also the drop's bound for causal laws: the drop and the same ramp "
                            "stopped at 6.25 m/s, one plan each, equal until the winds part "
                            "(compiled; about 16 min of CPU)")
    winch.add_argument("--planner", action="store_true",
                       help="also the large gusts flown by the pumping planner with the small "
                            "generator, beside pid's rows (about 47 min of CPU, the two "
                            "winds side by side)")
    command("all", help="every figure above")
    ensemble = command("ensemble", help="Monte-Carlo flights of the laws on Dask (issue 10)")
    ensemble.add_argument("--spec", required=True, help="ensemble spec YAML "
                          "(config/ensemble_*.yaml)")
    ensemble.add_argument("--scheduler", default=None,
                          help="Dask scheduler address, e.g. tcp://host:8786 (default: an "
                               "embedded LocalCluster)")
    ensemble.add_argument("--workers", type=int, default=None,
                          help="LocalCluster worker processes (default: one per CPU)")
    ensemble.add_argument("--kernel", default=None, choices=KERNELS,
                          help="the batched flights' kernel, the same on every worker "
                               "(default: $KITE_ROS_KERNEL, else auto; simd is the fastest)")
    bag = command("bag", help="plots of a recorded run")
    bag.add_argument("bag_dir", help="rosbag2 MCAP bag directory")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``kite-analyze``; returns the exit status."""
    args = _parser().parse_args(argv)
    progress = Progress(not args.quiet)
    out = Path(args.out)
    from kite_ros.ensemble.checks import EnsembleError
    from kite_ros.recording import BagError

    try:
        if args.command == "ensemble":
            from kite_ros.ensemble.cli import run_ensemble

            files = run_ensemble(args.spec, out, args.scheduler, args.workers, not args.quiet,
                                 args.kernel)
        elif args.command == "bag":
            if not Path(args.bag_dir).exists():
                raise _InputError(f"{args.bag_dir}: no such bag directory")
            files = run_bag(args.bag_dir, out, progress)
        else:
            import matplotlib

            matplotlib.use("Agg")
            params = _params(args.params)
            files = []
            if args.command in ("equilibria", "all"):
                files += run_equilibria(params, out, progress)
            if args.command == "modes":
                files += run_modes(params, out, progress, args.delta, args.wind)
            elif args.command == "all":
                files += run_modes(params, out, progress, 45.0, 6.0)
            if args.command == "stability-map":
                files += run_stability_map(params, out, progress, args.grid,
                                           not args.no_criticality)
            elif args.command == "all":
                files += run_stability_map(params, out, progress, 200, True)
            if args.command == "orbits":
                files += run_orbits(params, out, progress, args.winds, args.orbit_wind,
                                    args.orbit_delta)
            elif args.command == "all":
                files += run_orbits(params, out, progress, [6.5, 7.5, 10.0], 6.5, 67.0)
            if args.command in ("gust", "all"):
                files += run_gust(params, out, progress)
            if args.command == "control":
                from kite_ros.control import LAWS

                laws = args.laws or list(LAWS)
                unknown = [law for law in laws if law not in LAWS]
                if unknown:
                    raise _InputError(f"unknown law(s) {', '.join(unknown)}: use "
                                      f"{', '.join(LAWS)}")
                files += run_control(params, out, progress, args.quick, laws, args.nmpc_long,
                                     sorted(set(args.scenarios)))
            if args.command == "winch":
                from kite_ros.analysis.winch_study import run_winch

                files += run_winch(params, out, progress, args.quick, args.gust_bound,
                                   args.causal_bound, args.planner)
    except (_InputError, BagError, EnsembleError) as exc:
        print(f"kite-analyze: {exc}", file=sys.stderr)
        return 2
    for path in files:
        print(path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
