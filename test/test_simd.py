"""The SIMD kernel (kite_ros.simd) against the numpy path, its reference.

The kernel is the numpy path's own steps (``period_flags``, ``sample_metrics``,
``physics_step`` of kite_ros.control.batch) traced into C and run in vector lanes. These tests
check that whole closed-loop ensemble flights give the numpy path's rows to 1e-9 (as the numba
kernel's, :data:`test_compiled.ROWS_TOL`: the envelope guard's brentq) and the numba kernel's
to 1e-12, with flights that freeze among them, and that the control instants in one C loop give
the loop in Python's rows bit for bit; that physics steps equal the numpy path's to
1e-12 where a kite freezes; that the lanes are vector lanes (libmvec's sines are called); that
the generated C refuses what it cannot translate; and that the kernel's choice and errors
behave as documented.
"""

from __future__ import annotations

import ast
import functools
import math
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
import yaml

from kite_ros import simd
from kite_ros.actuator import MotorParams
from kite_ros.aero import TabulatedAero
from kite_ros.compiled import (
    METRIC_ROWS,
    STATE_ROWS,
    CompileError,
    kernel_choice,
    numba_available,
    param_table,
)
from kite_ros.control import batch
from kite_ros.control.batch import _physics_numpy, _servo_row, batch_kite
from kite_ros.ensemble import load_spec, run_task, runs
from kite_ros.model import KiteParams

pytestmark = pytest.mark.skipif(simd.c_compiler() is None, reason="no C compiler")

ROOT = Path(__file__).resolve().parents[1]
SMOKE = ROOT / "config" / "ensemble_smoke.yaml"
TURBULENCE = ROOT / "config" / "ensemble_turbulence.yaml"
ROWS_TOL = 1e-9


def _rough_spec(law: str, r_range: list[float] | None):
    """24 runs of 12 s in turbulence strong enough that some kites hit the ground or zenith."""
    data = yaml.safe_load(TURBULENCE.read_text())
    data.update(runs=24, duration=12.0, settle_time=2.0, r_range=r_range, laws=[law],
                task_size=24)
    data["wind"] = dict(data["wind"], mean={"grid": [5.5, 7.0, 12.0]})
    data["wind"]["turbulence"] = dict(data["wind"]["turbulence"],
                                      intensity={"grid": [0.4, 3.0]})
    return load_spec(data)


def _assert_rows_agree(got: list[dict], want: list[dict], tol: float) -> None:
    assert len(got) == len(want)
    for a, b in zip(got, want):
        assert a.keys() == b.keys()
        for key, value in b.items():
            if isinstance(value, float) and math.isnan(value):
                assert math.isnan(a[key]), key
            elif isinstance(value, float):
                assert abs(a[key] - value) <= tol * max(1.0, abs(value)), key
            else:
                assert a[key] == value, key


def _same(a: object, b: object) -> bool:
    """Equal values of one type, NaN equal to NaN: bit for bit, as rows go."""
    return type(a) is type(b) and (a == b or (isinstance(a, float) and math.isnan(a)
                                              and isinstance(b, float) and math.isnan(b)))


@pytest.mark.parametrize("law", ["pid", "lqr"])
@pytest.mark.parametrize("r_range", [None, [0.7, 1.3]], ids=["fixed_r", "reel"])
def test_simd_closed_loop_rows_equal_numpy_and_numba(law, r_range, monkeypatch):
    """Gusts and turbulence, kite errors, noise, lag; limits reached and flights frozen.

    Against the numpy path to :data:`ROWS_TOL` (its envelope guard is brentq's, to 1e-9),
    against the numba kernel, whose guard is the same compiled one, to 1e-12. The control
    instants in one C loop (simd.Periods, handing instants back for the guard's pull-back
    and the tables' lookups) give the rows of the loop in Python bit for bit.
    """
    smoke = load_spec({**yaml.safe_load(SMOKE.read_text()), "r_range": r_range})
    rough = _rough_spec(law, r_range)
    stops: list[tuple[int, int]] = []
    run = simd.Periods.run

    def counted(self, k0, k1, resume):
        k, why = run(self, k0, k1, resume)
        stops.append((k - k0, why))
        return k, why

    monkeypatch.setattr(simd.Periods, "run", counted)
    rows = {}
    for kernel in ("numpy", "simd", "simd-loop", "numba"):
        if kernel == "numba" and not numba_available():
            continue
        monkeypatch.setenv("KITE_ROS_KERNEL", kernel.split("-")[0])
        if kernel == "simd-loop":
            monkeypatch.setattr(runs, "fly_batch", functools.partial(batch.fly_batch,
                                                                     fused=False))
        for name, spec in (("smoke", smoke), ("rough", rough)):
            if kernel != "numpy" or name == "smoke":
                rows[name, kernel] = run_task(spec, law, list(range(spec.runs)))
        monkeypatch.setattr(runs, "fly_batch", batch.fly_batch)
    for name in ("smoke", "rough"):
        for a, b in zip(rows[name, "simd"], rows[name, "simd-loop"], strict=True):
            assert a.keys() == b.keys()
            assert all(_same(a[key], b[key]) for key in b), (a, b)
    # Flown to the end, handed back for a lookup and for the guard; most instants in C.
    assert {0, 1, 2} <= {why for _, why in stops}
    assert sum(flown for flown, _ in stops) > sum(1 for _, why in stops if why == 1)
    _assert_rows_agree(rows["smoke", "simd"], rows["smoke", "numpy"], ROWS_TOL)
    assert any(row["time_at_limits"] > 0 for row in rows["smoke", "numpy"])
    if numba_available():
        for name in ("smoke", "rough"):
            _assert_rows_agree(rows[name, "simd"], rows[name, "numba"], 1e-12)
    assert any(row["ground"] or row["zenith"] for row in rows["rough", "simd"])
    assert any(row["success"] for row in rows["rough", "simd"])


def test_the_kernel_runs_in_vector_lanes():
    """The library calls libmvec's vector sine (4 lanes with AVX2, 2 with SSE2)."""
    if shutil.which("nm") is None:
        pytest.skip("no nm to list the library's symbols")
    library = simd._library(simd.c_source(KiteParams().aero, True))
    symbols = subprocess.run(["nm", "-D", library._name], capture_output=True, text=True,
                             check=True).stdout
    assert "_ZGVdN4v_sin" in symbols or "_ZGVbN2v_sin" in symbols


def test_a_kite_frozen_alone_keeps_its_last_state_as_on_numpy():
    """One kite thrown (Γ̇ = 100 rad/s) freezes on its last valid state; the others fly on."""
    params = KiteParams()
    n, k = 8, 3
    plant = batch_kite([params] * n)
    S = np.zeros((len(STATE_ROWS), n))
    rows = {name: S[j] for j, name in enumerate(STATE_ROWS)}
    rows["gamma"][:], rows["theta"][:], rows["wind"][:] = 1.0, 0.3, 7.0
    rows["gamma_rate"][k] = 100.0
    for name in ("delta", "motor_position", "motor_command"):
        rows[name][:] = math.radians(45.0)
    for name in ("r", "reel_position", "reel_command"):
        rows[name][:] = params.r
    M = np.zeros((len(METRIC_ROWS), n))
    metrics = {name: M[j] for j, name in enumerate(METRIC_ROWS)}
    metrics["alive"][:] = 1.0
    S_numpy, M_numpy = S.copy(), M.copy()
    motor = MotorParams()
    winds = np.full((n, 10), 7.0)
    simd.advance(plant.aero, False)(param_table(plant, n), S, M, winds, 0, 5, 10, 0, 70.0,
                                    0.01, _servo_row(motor), _servo_row(motor))
    _physics_numpy(plant, S_numpy, M_numpy, winds, 0, 5, 10, 0, 70.0, 0.01, motor, None)
    assert metrics["alive"][k] == 0.0 and metrics["frozen"][k] > 0.0
    assert rows["gamma"][k] == 1.0 and rows["gamma_rate"][k] == 100.0  # its state before
    others = np.arange(n) != k
    assert np.all(metrics["alive"][others] == 1.0) and np.all(metrics["frozen"][others] == 0.0)
    assert np.all(metrics["samples"][others] == 5.0) and metrics["samples"][k] == 1.0
    assert np.all(rows["gamma"][others] != 1.0)
    assert np.array_equal(M[METRIC_ROWS.index("frozen")], M_numpy[METRIC_ROWS.index("frozen")])
    assert np.allclose(S, S_numpy, rtol=1e-12, atol=1e-12)
    assert np.allclose(M, M_numpy, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("uses_reel", [False, True], ids=["fixed_r", "reel"])
def test_carried_sines_give_the_kernel_without_them_bit_for_bit(uses_reel):
    """advance with a step's sines and cosines of Γ carried to the next (simd._carries) gives
    the C that computes them again, bit for bit: S and M, over calls that sample before and
    past the settling step and end on the last step, for 1 to 9 kites (every shape of the
    vector loops' last lanes), with kites that freeze (their carried values are kept ones)."""
    params = KiteParams()
    motor = MotorParams()
    source = simd.c_source(params.aero, uses_reel)
    assert "C[0 * n + k]" in source  # something is carried
    carried = simd.Advance(simd._library(source).advance)
    computed = simd.Advance(simd._library(
        simd.c_source(params.aero, uses_reel, carry=False)).advance)
    rng = np.random.default_rng(21)
    for n in range(1, 10):
        plant = batch_kite([params] * n)
        S = np.zeros((len(STATE_ROWS), n))
        rows = {name: S[j] for j, name in enumerate(STATE_ROWS)}
        rows["gamma"][:] = rng.uniform(0.2, 1.4, n)
        rows["theta"][:] = rng.uniform(-0.2, 0.5, n)
        rows["gamma_rate"][:] = rng.normal(0.0, 0.5, n)
        rows["gamma_rate"][n // 2] = 100.0  # thrown: it freezes
        rows["wind"][:] = 7.0
        for name in ("delta", "motor_position", "motor_command"):
            rows[name][:] = rng.uniform(0.6, 1.0, n)
        for name in ("r", "reel_position", "reel_command"):
            rows[name][:] = params.r
        M = np.zeros((len(METRIC_ROWS), n))
        M[METRIC_ROWS.index("alive")] = 1.0
        winds = rng.uniform(4.0, 12.0, (n, 12))
        arrays = {"carried": (S.copy(), M.copy()), "computed": (S.copy(), M.copy())}
        for i0, i1 in ((0, 5), (5, 10), (10, 13)):
            for kernel, (s, m) in zip((carried, computed), arrays.values()):
                kernel(param_table(plant, n), s, m, winds, i0, i1, 12, 4, 70.0, 0.01,
                       _servo_row(motor), _servo_row(motor))
        (s1, m1), (s2, m2) = arrays.values()
        assert m1[METRIC_ROWS.index("alive")][n // 2] == 0.0
        assert np.array_equal(s1.view(np.int64), s2.view(np.int64)), n
        assert np.array_equal(m1.view(np.int64), m2.view(np.int64)), n


def test_translation_refuses_what_it_does_not_know():
    with pytest.raises(CompileError, match="no C for"):
        simd._c(ast.parse("t1 // t2", mode="eval").body, frozenset())
    assert (simd._c(ast.parse("t1 if t2 > 0.5 else -inf", mode="eval").body, frozenset({"t2"}))
            == "((v_t2 > 0.5) ? t1 : (-INFINITY))")
    assert simd._c(ast.parse("np.minimum(abs(t1), True)", mode="eval").body,
                   frozenset()) == "kr_min(fabs(t1), 1.0)"


def test_simd_choice_and_errors(monkeypatch):
    assert kernel_choice("simd") == "simd"
    monkeypatch.setenv("KITE_ROS_KERNEL", "simd")
    assert kernel_choice() == "simd"
    monkeypatch.setenv("CC", "/nonexistent/cc")
    with pytest.raises(CompileError, match="no C compiler"):
        kernel_choice()
    monkeypatch.delenv("CC")
    # A model without closed forms: asked for by name, an error that says what to use.
    from kite_ros.control.batch import _kernel

    table = TabulatedAero(np.radians([-90.0, 0.0, 90.0]), [-1.0, 0.0, 1.0], [0.5, 0.25, 0.5])
    tabulated = batch_kite([KiteParams(aero=table)])
    assert _kernel(tabulated, "auto") == "numpy"
    with pytest.raises(CompileError, match="TabulatedAero aerodynamic model has no compiled"):
        _kernel(tabulated, "simd")
    with pytest.raises(CompileError, match="not compiled"):
        simd.advance(tabulated.aero, False)
    plant = batch_kite([KiteParams()] * 2)
    with pytest.raises(ValueError, match="C-contiguous"):  # a Fortran-ordered state
        simd.advance(plant.aero, False)(
            param_table(plant, 2), np.asfortranarray(np.zeros((len(STATE_ROWS), 2))),
            np.zeros((len(METRIC_ROWS), 2)), np.zeros((2, 4)), 0, 1, 4, 0, 70.0, 0.01,
            np.zeros(6), np.zeros(6))
