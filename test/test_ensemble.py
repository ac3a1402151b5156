"""Monte-Carlo ensembles (issue 10), pure parts: the spec, the draws, the batch laws and loop
against the scalar ones, the outputs, the CLI's errors. No Dask process here (see
test_ensemble_dask.py)."""

from __future__ import annotations

import csv
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from stacked_lookup import assert_stacked_lookup_is_each_tables

from kite_ros.actuator import MotorParams, ReelParams, Servo
from kite_ros.control import Lqr, Pid
from kite_ros.control.batch import (
    BatchLqr,
    BatchMeasurement,
    BatchPid,
    BatchServo,
    batch_kite,
)
from kite_ros.control.law import Measurement
from kite_ros.ensemble import (
    SpecError,
    draw,
    fly_run,
    load_spec,
    make_run,
    plan,
    run,
    run_task,
    wilson_interval,
    write_outputs,
)
from kite_ros.ensemble.report import write_rows
from kite_ros.ensemble.runs import design_kite, limits, setpoint, start_states
from kite_ros.model import KiteParams, useful_equilibrium
from kite_ros.simd import c_compiler

ROOT = Path(__file__).resolve().parents[1]
SMOKE = ROOT / "config" / "ensemble_smoke.yaml"
SHIPPED = [ROOT / "config" / "ensemble_gust.yaml", ROOT / "config" / "ensemble_turbulence.yaml"]


@pytest.fixture(scope="module")
def smoke():
    return load_spec(SMOKE)


@pytest.mark.parametrize("path", [SMOKE, *SHIPPED], ids=lambda p: p.name)
def test_shipped_specs_load(path):
    spec = load_spec(path)
    assert spec.runs >= 1 and spec.laws


def test_shipped_spec_sizes():
    gust, turbulence = (load_spec(p) for p in SHIPPED)
    assert gust.runs == 1000 and gust.wind.gust.shape == "ramp"
    assert [gust.kite_errors.mass.values, gust.kite_errors.cn_alpha.values] == [(-0.2, 0.2)] * 2
    assert turbulence.runs == 10_000 and turbulence.wind.turbulence.intensity.bounds[1] > 0


@pytest.mark.parametrize(("change", "field"), [
    ({"runs": 0}, "runs"),
    ({"runs": 2.5}, "runs"),
    ({"laws": ["pid", "nope"]}, "laws"),
    ({"wind": {"mean": "fast"}}, "wind.mean"),
    ({"wind": {"mean": {"uniform": [8.0, 7.0]}}}, "wind.mean"),
    ({"wind": {"gust": {"shape": "square"}}}, "wind.gust.shape"),
    ({"wind": {"turbulence": {"intensity": {"normal": [0.5, -1.0]}}}},
     "wind.turbulence.intensity"),
    ({"wind": {"turbulence": {"colour": "pink"}}}, "wind.turbulence.colour"),
    ({"kite_errors": {"mass": {"triangle": [0, 1]}}}, "kite_errors.mass"),
    ({"sensors": {"lag": -0.1}}, "sensors.lag"),
    ({"duration": math.nan}, "duration"),
    ({"delta0_deg": 85.0}, "delta0_deg"),
    ({"r_range": [1.3, 0.7]}, "r_range"),
    ({"kite": "no_such_kite.yaml"}, "kite"),
    ({"map": ["wind.mean", "sensors.lag"]}, "map"),
    ({"flights": 3}, "flights"),
])
def test_invalid_spec_names_the_field(change, field):
    with pytest.raises(SpecError) as error:
        load_spec({"runs": 4, **change})
    assert f"<mapping>: {field}:" in str(error.value)


def test_unreadable_spec_file(tmp_path):
    path = tmp_path / "broken.yaml"
    path.write_text("runs: [1,\n")
    with pytest.raises(SpecError, match=r"broken\.yaml: cannot read the spec"):
        load_spec(path)


def test_draws_are_reproducible_per_run(smoke):
    first = [draw(smoke, i) for i in range(smoke.runs)]
    assert [draw(smoke, i) for i in reversed(range(smoke.runs))] == first[::-1]
    bigger = load_spec({**_mapping(SMOKE), "runs": 40})
    assert [draw(bigger, i) for i in range(smoke.runs)] == first  # run i does not see N
    assert len({d["noise_seed"] for d in first}) == smoke.runs
    # The grid fields are dealt round-robin over their cells.
    cells = [(d["wind.gust.amplitude"], d["kite_errors.cn_alpha"]) for d in first[:4]]
    assert sorted(cells) == [(0.3, -0.1), (0.3, 0.1), (0.6, -0.1), (0.6, 0.1)]
    other_seed = load_spec({**_mapping(SMOKE), "seed": 7})
    assert draw(other_seed, 0)["kite_errors.mass"] != first[0]["kite_errors.mass"]


def test_plan_is_fixed_by_the_spec(smoke):
    tasks = plan(smoke)
    assert [len(indices) for law, indices in tasks if law == "pid"] == [3, 3, 2]
    single = load_spec({**_mapping(SMOKE), "laws": ["open_loop"]})
    assert [indices for _, indices in plan(single)] == [(i,) for i in range(smoke.runs)]


def test_batch_servo_is_the_servo_bit_for_bit():
    rng = np.random.default_rng(3)
    for params, start in ((MotorParams(), math.radians(50)), (ReelParams(), 1.0)):
        lo, hi = params.range
        n = 16
        batch = BatchServo(params, np.full(n, start))
        servos = [Servo(params, start) for _ in range(n)]
        for _ in range(300):
            commands = rng.uniform(lo - 0.1, hi + 0.1, n)
            batch.command = commands
            for servo, command in zip(servos, commands):
                servo.set_command(float(command))
            samples = batch.advance(0.01)
            for j, servo in enumerate(servos):
                expected = servo.advance(0.01)
                assert [tuple(float(v[j]) if np.ndim(v) else float(v) for v in s)
                        for s in samples] == [tuple(s) for s in expected]


@pytest.mark.parametrize("name", ["pid", "lqr"])
def test_batch_law_equals_the_scalar_law(name, smoke):
    params = design_kite(smoke)
    held = setpoint(smoke, params)
    limit = limits(smoke)
    scalar_class, batch_class = {"pid": (Pid, BatchPid), "lqr": (Lqr, BatchLqr)}[name]
    trim = useful_equilibrium(params, math.radians(smoke.delta0_deg), 7.0)
    rng = np.random.default_rng(11)
    n = 6

    def measurements() -> list[Measurement]:
        gamma = trim.gamma + rng.normal(0, 0.01, n)
        # One kite in three reads a wind anywhere from below to above the table (the laws
        # clamp the scheduling wind to its edge and say off_table).
        winds = np.where(np.arange(n) % 3 == 0, rng.uniform(1.0, 18.0, n),
                         rng.uniform(6.95, 7.7, n))
        return [Measurement(0.0, float(w), float(g), float(gr), float(th), float(tr),
                            float(d), params.r, params.l * math.sin(g), float(dr), 0.0)
                for w, g, gr, th, tr, d, dr in zip(
                    winds, gamma, rng.normal(0, 0.01, n),
                    trim.theta + rng.normal(0, 0.005, n), rng.normal(0, 0.05, n),
                    trim.delta + rng.normal(0, 0.02, n), rng.normal(0, 0.1, n))]

    def batched(readings: list[Measurement]) -> BatchMeasurement:
        return BatchMeasurement(*(np.array([getattr(m, f) for m in readings])
                                  for f in BatchMeasurement._fields))

    first = [Measurement(0.0, 7.0, trim.gamma, 0.0, trim.theta, 0.0, trim.delta, params.r,
                         params.l * math.sin(trim.gamma))] * n
    laws = [scalar_class(params, limit, held, 0.05) for _ in range(n)]
    for law, m in zip(laws, first):
        law.reset(m)
    batch = batch_class(name, scalar_class(params, limit, held, 0.05), n)
    batch.reset(batched(first))
    off_table = 0
    for _ in range(40):
        readings = measurements()
        delta, r, d_sat, r_sat, valid = batch.update(batched(readings))
        assert valid.all()  # a finite wind always has an answer, on the table or at its edge
        for j, (law, m) in enumerate(zip(laws, readings)):
            command = law.update(m)
            off_table += command.off_table
            assert delta[j] == pytest.approx(command.delta, abs=1e-12, rel=0)
            assert r[j] == pytest.approx(command.r, abs=1e-12, rel=0)
            assert (d_sat[j], r_sat[j]) == (command.delta_saturated, command.r_saturated)
    assert 10 < off_table < 40 * n - 10


@pytest.mark.parametrize("name", ["pid", "lqr"])
def test_stacked_table_lookup_is_each_tables_bit_for_bit(name, smoke):
    """_Tables.at (every group's WindTable at once) against each group's own WindTable.at."""
    params = design_kite(smoke)
    scalar_class, batch_class = {"pid": (Pid, BatchPid), "lqr": (Lqr, BatchLqr)}[name]
    trim = useful_equilibrium(params, math.radians(smoke.delta0_deg), 7.0)
    rng = np.random.default_rng(4)
    n = 40
    # Starts over 1.5 m/s of wind (several grid winds: several groups, tables built lazily),
    # and two δ (more groups on the same grid wind).
    first = BatchMeasurement(
        wind=rng.uniform(6.6, 8.1, n), gamma=np.full(n, trim.gamma), gamma_rate=np.zeros(n),
        theta=np.full(n, trim.theta), theta_rate=np.zeros(n),
        delta=np.where(np.arange(n) % 2 == 0, trim.delta, trim.delta + 0.01),
        r=np.full(n, params.r), altitude_q=np.full(n, params.l * math.sin(trim.gamma)),
        delta_rate=np.zeros(n), r_rate=np.zeros(n))
    batch = batch_class(name, scalar_class(params, limits(smoke), setpoint(smoke, params),
                                           0.05), n)
    batch.reset(first)
    tables = batch.tables
    assert len(tables.groups) > 5
    columns = tables.groups[0][0].at(7.0)[0].size  # the schedule's head and the law's own
    wind = first.wind.copy()
    for step in range(60):
        # A random walk from the starts, off the tables' rows on both sides, and a NaN at
        # every other instant.
        wind = wind + rng.normal(0.0, 0.4, n)
        readings = wind.copy()
        if step % 2:
            readings[step % n] = math.nan
        got, valid = assert_stacked_lookup_is_each_tables(tables, readings, columns)
        assert np.all(got.point[:, ~valid] == 0.0)
    assert got.off_table.any() and not got.off_table.all()


def test_start_states_are_the_useful_equilibria(smoke):
    runs = [make_run(smoke, i) for i in range(smoke.runs)]
    winds = np.array([float(r.wind(0.0)) for r in runs])
    states, found = start_states([r.plant for r in runs], math.radians(45), winds, 0.2)
    assert found.all()
    for j, r in enumerate(runs):
        eq = useful_equilibrium(r.plant, math.radians(45), float(winds[j]))
        assert states[:, j] == pytest.approx(eq.state, abs=1e-9)


def test_batched_flights_equal_the_scalar_flights(smoke):
    """The rows of run_task's batch path (fly_batch) equal those of fly_on, run for run."""
    indices = list(range(smoke.runs))
    for law in ("pid", "lqr"):
        batch = run_task(smoke, law, indices)
        scalar = run_task(smoke, law, indices, batch=False)
        for a, b in zip(batch, scalar):
            assert a.keys() == b.keys()
            for key, value in a.items():
                if isinstance(value, float) and key not in ("wind.mean",):
                    assert value == pytest.approx(b[key], abs=1e-9, rel=1e-9, nan_ok=True), key
                else:
                    assert value == b[key], key


def test_fly_run_gives_one_run_alone(smoke):
    run_ = make_run(smoke, 5)
    flight, flags = fly_run(smoke, run_, "pid")
    row = run_task(smoke, "pid", [5], batch=False)[0]
    assert flight.t[-1] == pytest.approx(row["duration"])
    assert float(np.abs(flight.error[-1])) == pytest.approx(abs(row["final_error"]), abs=1e-12)
    assert flags.stalled == row["stalled"]


def test_wilson_interval():
    assert wilson_interval(8, 10) == pytest.approx((0.4902, 0.9433), abs=1e-4)
    assert wilson_interval(0, 20)[0] == 0.0 and wilson_interval(20, 20)[1] == 1.0
    assert wilson_interval(0, 0) == (0.0, 1.0)


def test_outputs(smoke, tmp_path, monkeypatch):
    import matplotlib

    matplotlib.use("Agg")
    spec = load_spec({**_mapping(SMOKE), "runs": 4, "laws": ["pid"], "duration": 1.0})
    result = run(spec, serial=True)
    files = write_outputs(result, tmp_path / "with")
    names = {f.name for f in files}
    assert {"smoke_rows.csv", "smoke_rows.parquet", "smoke_success_map.png",
            "smoke_summary.txt", "smoke_peak_error.png"} <= names
    with (tmp_path / "with" / "smoke_rows.csv").open() as stream:
        rows = list(csv.DictReader(stream))
    assert [int(r["run"]) for r in rows] == [0, 1, 2, 3]
    import pyarrow.parquet as pq

    assert pq.read_table(tmp_path / "with" / "smoke_rows.parquet").num_rows == 4
    text = (tmp_path / "with" / "smoke_summary.txt").read_text()
    assert "95 % Wilson interval" in text and "p95" in text
    monkeypatch.setitem(sys.modules, "pyarrow", None)  # as if pyarrow were not installed
    names = {f.name for f in write_rows(result, tmp_path / "without")}
    assert "smoke_rows.csv" in names and "smoke_rows.parquet" not in names


def test_cli_invalid_spec_is_one_line(tmp_path):
    spec = tmp_path / "bad.yaml"
    spec.write_text("runs: 10\nwind: {mean: {uniform: [9, 8]}}\n")
    done = subprocess.run([sys.executable, "-m", "kite_ros.analysis.cli", "ensemble", "--spec",
                           str(spec), "--out", str(tmp_path / "out")],
                          capture_output=True, text=True, timeout=120)
    assert done.returncode != 0
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and "wind.mean" in lines[0], done.stderr


def test_perturbed_kites_in_one_batch():
    kites = [KiteParams(), KiteParams().with_(m=0.36)]
    batch = batch_kite(kites)
    assert isinstance(batch.m, np.ndarray) and batch.l == 100.0


def _mapping(path: Path) -> dict:
    import yaml

    return yaml.safe_load(path.read_text())


def test_turbulence_on_grid_is_the_same_sum():
    from kite_ros.wind import Turbulence

    turbulence = Turbulence(mean=7.0, intensity=0.4, length_scale=150.0, seed=3,
                            duration=600.0, f_max=0.5)
    times = np.arange(130_000) * 0.005  # past one period: it repeats
    assert np.max(np.abs(turbulence.on_grid(0.005, times.size) - turbulence(times))) < 1e-12
    # Up to a quarter of the period, the chirp z-transform (a 60 s flight's half steps, and 3).
    for samples in (12_001, 3):
        assert np.max(np.abs(turbulence.on_grid(0.005, samples)
                             - turbulence(times[:samples]))) < 1e-13
    with pytest.raises(ValueError, match="whole number"):
        turbulence.on_grid(0.007, 10)
    with pytest.raises(ValueError, match="too long"):
        turbulence.on_grid(1.5, 10)


def test_turbulence_samples_are_the_sum_at_the_steps_middles_and_the_control_instants():
    """Both grids (chirped, from a start), and the half steps' grid where a period is no
    whole number of steps: the sum called at those times, to rounding."""
    from kite_ros.ensemble.runs import turbulence_samples
    from kite_ros.wind import Turbulence

    dt, steps, every = 0.01, 6000, 5
    for duration in (600.0, 600.005):  # the second only fits the half steps
        turbulences = [Turbulence(mean=7.0, intensity=0.4, length_scale=150.0, seed=seed,
                                  duration=duration, f_max=0.5) for seed in (3, 4)]
        mids, controls = turbulence_samples(turbulences, dt, steps, every)
        assert mids.shape == (2, steps) and controls.shape == (2, steps // every + 1)
        for turbulence, mid, control in zip(turbulences, mids, controls):
            assert np.max(np.abs(mid - turbulence((np.arange(steps) + 0.5) * dt))) < 1e-13
            assert np.max(np.abs(control - turbulence(np.arange(steps // every + 1)
                                                      * every * dt))) < 1e-13
    turbulence = turbulences[0]
    assert np.max(np.abs(turbulence.on_grid(0.005, 100, start=598.0)
                         - turbulence(598.0 + np.arange(100) * 0.005))) < 1e-13
    assert np.array_equal(turbulence.on_grid(0.005, 100, start=0.0),
                          turbulence.on_grid(0.005, 100))


def test_turbulences_on_grids_are_each_on_grid_bit_for_bit():
    from kite_ros.wind import Turbulence

    def gust(seed: int, duration: float = 600.0, mean: float = 7.0) -> Turbulence:
        return Turbulence(mean=mean, intensity=0.1 + 0.05 * seed, length_scale=150.0,
                          seed=seed, duration=duration, f_max=0.5)

    # Two periods (two batched FFTs), interleaved; one whose samples span its period (irfft).
    turbulences = [gust(1), gust(2, 300.0), gust(3, mean=7.6), gust(4, 300.0), gust(5, 30.0)]
    rows = Turbulence.on_grids(turbulences, 0.005, 12_001)
    assert rows.shape == (5, 12_001)
    for turbulence, row in zip(turbulences, rows):
        assert np.array_equal(row, turbulence.on_grid(0.005, 12_001))
    assert Turbulence.on_grids([], 0.005, 10).shape == (0, 10)
    with pytest.raises(ValueError, match="whole number"):
        Turbulence.on_grids([gust(1), gust(2)], 0.007, 10)


@pytest.mark.skipif(c_compiler() is None, reason="no C compiler")
def test_the_kernel_asked_for_flies_every_task(monkeypatch):
    """``run(kernel=...)`` reaches fly_batch: simd's rows are numpy's to 1e-9, not bit for bit."""
    monkeypatch.delenv("KITE_ROS_KERNEL", raising=False)
    spec = load_spec(SMOKE)
    reference = run(spec, serial=True, kernel="numpy").rows
    vectorised = run(spec, serial=True, kernel="simd").rows
    gaps = [abs(a[key] - value) / max(1.0, abs(value))
            for a, b in zip(vectorised, reference) for key, value in b.items()
            if isinstance(value, float) and math.isfinite(value)]
    assert 0.0 < max(gaps) <= 1e-9


def test_cli_kernel_errors_are_one_line(tmp_path, monkeypatch, capfd):
    """A kernel this machine cannot have, or no kernel at all by that name: one line, exit 2.

    Through the command's ``main`` in this process (the messages and the status are what is
    checked); a real ``kite-analyze`` process is :func:`test_cli_invalid_spec_is_one_line`'s,
    which takes the same path out (``EnsembleError``, one line, exit 2) after the spec.
    """
    from kite_ros.analysis.cli import main

    for extra, environment, says in (
            (["--kernel", "simd"], {"CC": str(tmp_path / "no-such-cc")}, "no C compiler"),
            ([], {"KITE_ROS_KERNEL": "fastest"}, "KITE_ROS_KERNEL must be one of")):
        with monkeypatch.context() as patch:
            for name, value in environment.items():
                patch.setenv(name, value)
            status = main(["ensemble", "--spec", str(SMOKE), "--out", str(tmp_path / "out"),
                           *extra])
        out, err = capfd.readouterr()
        assert status == 2, err
        lines = err.strip().splitlines()
        assert len(lines) == 1 and says in lines[0], err
        assert not out and not (tmp_path / "out").exists()
