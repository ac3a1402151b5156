"""``kite-analyze``: regenerate the paper's results as figures (PNG) and numbers (CSV).

Usage::

    kite-analyze equilibria [--out DIR] [--params YAML]      # Figs. 3, 4, 5 and δ branches
    kite-analyze modes [--delta DEG] [--wind M/S]              # Tables 2, 3; Figs. 6, 7
    kite-analyze stability-map [--grid N] [--no-criticality]   # Fig. 8: lines A and B
    kite-analyze orbits [--winds 6.5 7.5 10] [--orbit-delta 67]  # Figs. 9 and 10
    kite-analyze gust                                          # Figs. 11, 12; saturation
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
    command("all", help="every figure above")
    bag = command("bag", help="plots of a recorded run")
    bag.add_argument("bag_dir", help="rosbag2 MCAP bag directory")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``kite-analyze``; returns the exit status."""
    args = _parser().parse_args(argv)
    progress = Progress(not args.quiet)
    out = Path(args.out)
    from kite_ros.recording import BagError

    try:
        if args.command == "bag":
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
    except (_InputError, BagError) as exc:
        print(f"kite-analyze: {exc}", file=sys.stderr)
        return 2
    for path in files:
        print(path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
