"""The batch laws' compiled update (``kite_ros.compiled.law_kernel``) against their numpy path.

The compiled update is the numpy path's own functions traced (``batch.interpolate``,
``Scheduled.of_columns``, ``BatchPid.period_update`` / ``BatchLqr.period_update`` with the
envelope guard's test) and run in C (``simd``) or numba. These tests hold it to the numpy
path period by period on flights whose readings wander off the tables, onto the stops, past
the top of the envelope and into NaN, and on random and edge inputs given to the kernel
itself (NaN and infinite readings, tables of one row, kites whose law does not answer).
"""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from kite_ros import simd
from kite_ros.compiled import law_kernel, numba_available
from kite_ros.control.batch import (
    LAW_INPUTS,
    BatchLqr,
    BatchMeasurement,
    BatchPid,
    interpolate,
)
from kite_ros.control.law import ActuatorLimits
from kite_ros.control.lqr import Lqr
from kite_ros.control.pid import Pid
from kite_ros.control.schedule import Scheduled
from kite_ros.model import KiteParams, useful_equilibrium

TOL = 1e-12  # the same operations in the same order; only libm's and numpy's cos may differ

KERNELS = [pytest.param("simd", marks=pytest.mark.skipif(simd.c_compiler() is None,
                                                         reason="no C compiler")),
           pytest.param("numba", marks=pytest.mark.skipif(not numba_available(),
                                                          reason="numba is not installed"))]
LAWS = [("pid", Pid, BatchPid), ("lqr", Lqr, BatchLqr)]


def _laws(name, scalar, batch, r_range, n):
    params = KiteParams()
    limits = ActuatorLimits((math.radians(20.0), math.radians(80.0)), r_range)
    trim = useful_equilibrium(params, math.radians(55.0), 7.0)
    held = params.l * math.sin(trim.gamma)
    return params, trim, held, [batch(name, scalar(params, limits, held, 0.05), n)
                                for _ in range(2)]


def _same(got, want, tol=TOL):
    got, want = np.asarray(got, dtype=float), np.asarray(want, dtype=float)
    assert np.array_equal(np.isnan(got), np.isnan(want))
    finite = ~np.isnan(want)
    # |got − want| ≤ tol (infinities equal only to themselves), as pytest.approx(abs=tol,
    # rel=0) would say: numpy's check in one pass, where approx built an object per element
    # (2 000 comparisons of 200–400 kites: 3 s of this file's 6 s of CPU).
    np.testing.assert_allclose(got[finite], want[finite], rtol=0, atol=tol, strict=True)


@pytest.mark.parametrize("kernel", KERNELS)
@pytest.mark.parametrize("name, scalar, batch", LAWS, ids=["pid", "lqr"])
@pytest.mark.parametrize("r_range", [None, (0.9, 1.1)], ids=["fixed_r", "reel"])
def test_compiled_law_is_the_numpy_law_period_by_period(kernel, name, scalar, batch, r_range):
    """60 periods of 200 kites: commands, flags and the laws' state, period by period."""
    n = 200
    params, trim, held, (reference, compiled) = _laws(name, scalar, batch, r_range, n)
    rng = np.random.default_rng(3)
    first = BatchMeasurement(rng.uniform(6.6, 8.1, n), np.full(n, trim.gamma), np.zeros(n),
                             np.full(n, trim.theta), np.zeros(n), np.full(n, trim.delta),
                             np.full(n, params.r), np.full(n, held), np.zeros(n), np.zeros(n))
    reference.reset(first)
    compiled.reset(first)
    compiled.kernel = law_kernel(kernel, compiled)
    capped = []
    pull_back = compiled.law.schedule.pull_back
    compiled.law.schedule.pull_back = lambda c, *a: capped.append(int(c.sum())) or pull_back(
        c, *a)
    wind = first.wind.copy()
    seen = {"invalid": 0, "delta_saturated": 0, "r_saturated": 0, "nan": 0}
    for step in range(60):
        # A random walk off the tables on both sides; NaN and infinite winds (no answer) at
        # every other period, a NaN pitch rate (a NaN command) at every third.
        wind = wind + rng.normal(0.0, 0.4, n)
        readings = wind.copy()
        if step % 2:
            readings[step % n], readings[(step + 1) % n] = math.nan, math.inf
        rate = rng.normal(0.0, 0.05, n)
        if step % 3 == 0:
            rate[(2 * step) % n] = math.nan
        m = BatchMeasurement(readings, trim.gamma + rng.normal(0.0, 0.05, n), rate,
                             trim.theta + rng.normal(0.0, 0.05, n), rng.normal(0.0, 0.1, n),
                             trim.delta + rng.normal(0.0, 0.1, n),
                             params.r + rng.normal(0.0, 0.05, n),
                             held + rng.normal(0.0, 1.0, n), rng.normal(0.0, 0.1, n),
                             rng.normal(0.0, 0.1, n))
        want = reference.update(m)
        got = compiled.update(m)
        valid = want[4]
        assert np.array_equal(got[4], valid)
        for g, w in zip(got[:2], want[:2]):
            _same(g[valid], w[valid])
        for g, w in zip(got[2:4], want[2:4]):
            assert np.array_equal(g[valid], w[valid])
        for state in compiled.STATE:
            _same(getattr(compiled, state), getattr(reference, state))
        seen["invalid"] += int((~valid).sum())
        seen["delta_saturated"] += int(want[2][valid].sum())
        seen["r_saturated"] += int(want[3][valid].sum())
        seen["nan"] += int(np.isnan(want[0][valid]).sum())
    assert sum(capped) > 100  # the envelope guard pulled commands back
    assert all(seen.values()) or (r_range is None and seen["r_saturated"] == 0)
    off_table = compiled.tables.at(readings, compiled.columns)[0].off_table
    assert off_table.any() and not off_table.all()


@pytest.mark.parametrize("kernel", KERNELS)
@pytest.mark.parametrize("name, scalar, batch", LAWS, ids=["pid", "lqr"])
@pytest.mark.parametrize("r_range", [None, (0.9, 1.1)], ids=["fixed_r", "reel"])
def test_compiled_law_on_random_and_edge_inputs(kernel, name, scalar, batch, r_range):
    """The kernel's outputs against the numpy functions it is traced from, on any inputs."""
    n = 400
    _, _, _, (law, _) = _laws(name, scalar, batch, r_range, n)
    rng = np.random.default_rng(5)
    columns = law.columns
    X = np.empty((len(LAW_INPUTS) + len(law.STATE), n))
    X[:] = rng.normal(0.0, 1.0, X.shape)
    row = dict(zip((*LAW_INPUTS, *(f"state_{s}" for s in law.STATE)), X))
    row["wind"][:] = rng.uniform(2.0, 17.0, n)
    row["lo"][:], row["hi"][:] = rng.uniform(3.0, 7.0, n), rng.uniform(7.0, 16.0, n)
    row["grid_below"][:] = np.round(rng.uniform(3.0, 15.9, n), 1)
    row["grid_above"][:] = row["grid_below"] + 0.1
    row["single"][:] = rng.uniform(size=n) < 0.2
    row["valid"][:] = rng.uniform(size=n) < 0.8
    # Table rows: operating points near the design's, flags 0 or 1, gains of either sign.
    table = rng.normal(0.0, 1.0, (50, columns))
    table[:, 0] = rng.uniform(math.radians(15.0), math.radians(85.0), 50)
    table[:, 1] = rng.uniform(0.85, 1.15, 50)
    table[:, 2], table[:, 3] = rng.uniform(0.3, 1.2, 50), rng.uniform(0.1, 0.6, 50)
    table[:, 4:7] = rng.uniform(size=(50, 3)) < 0.3
    table[:, 7] = rng.uniform(0.3, 0.7, 50)
    table[:5, 8] = 0.0  # no sensitivity: the floor of |∂Q/∂δ|
    below, above = rng.integers(0, 50, n), rng.integers(0, 50, n)
    # Edges: NaN and infinite readings, a gain or a state of NaN, zeros, huge values.
    for k, (field, value) in enumerate([("gamma", math.nan), ("theta", math.inf),
                                        ("wind", -math.inf), ("altitude_q", 1e308),
                                        ("r", 0.0), ("state_integral", math.nan),
                                        ("delta", -0.0), ("wind", math.nan)]):
        row[field][10 * k:10 * k + 5] = value
    table[45, 9] = math.nan
    got = law_kernel(kernel, law)(X, table, below, above)
    c = SimpleNamespace(**law.constants)
    with np.errstate(all="ignore"):
        at = Scheduled.of_columns(*interpolate(
            row["wind"], row["lo"], row["hi"], row["grid_below"], row["grid_above"],
            row["single"] > 0.5, table[below].T, table[above].T, np))
        reading = BatchMeasurement(*(row[f] for f in BatchMeasurement._fields))
        want = law.period_update(c, law.law.params, at, reading,
                                 {s: row[f"state_{s}"] for s in law.STATE}, row["valid"] > 0.5,
                                 np)
    for j, output in enumerate((*law.OUTPUTS, *law.STATE)):
        _same(got[j], np.broadcast_to(want[output], (n,)))
    capped = got[law.OUTPUTS.index("capped")]
    assert 0 < capped.sum() < n
