"""kite_ros.aero: the edges and refusals the flight tests do not reach (written against mutmut).

Each test here killed mutants of ``aero.py`` that the rest of the pure suite let live: the
stall test at exactly α_s, the separated flow past 90°, and every refusal with its message.
"""

from __future__ import annotations

import math
import re

import numpy as np
import pytest

from kite_ros.aero import FlatPlateAero, LinearAero, TabulatedAero, aero_from_dict
from kite_ros.model.scalar_math import SCALAR


def test_the_stall_starts_above_alpha_stall_not_at_it():
    plate = FlatPlateAero()
    at = plate.alpha_stall
    cn, xcop = (float(v) for v in plate.coefficients(at))
    assert cn == pytest.approx(plate.cn_alpha * at, rel=1e-15)
    assert xcop == pytest.approx(plate.xcop_0 + plate.xcop_slope * at, rel=1e-15)
    assert plate.coefficients(at, SCALAR) == pytest.approx((cn, xcop), rel=1e-15)


def test_the_separated_centre_of_pressure_moves_linearly_to_mid_chord_and_stays_there():
    plate = FlatPlateAero(alpha_stall=math.radians(30.0))
    at_stall = plate.xcop_0 + plate.xcop_slope * plate.alpha_stall
    # Half-way from stall to 90° it is half-way from its value at stall to mid-chord.
    alpha = math.radians(60.0)
    cn, xcop = (float(v) for v in plate.coefficients(alpha))
    assert cn == pytest.approx(plate.cn_90 * math.sin(alpha), rel=1e-15)
    assert xcop == pytest.approx(at_stall + 0.5 * (0.5 - at_stall), rel=1e-14)
    # Past broadside (the kite tumbling) it stays at mid-chord, and C_N follows sin α down.
    for alpha in (math.radians(100.0), math.radians(150.0)):
        cn, xcop = (float(v) for v in plate.coefficients(alpha))
        assert xcop == pytest.approx(0.5, rel=1e-15)
        assert cn == pytest.approx(plate.cn_90 * math.sin(alpha), rel=1e-15)
        assert plate.coefficients(alpha, SCALAR) == pytest.approx((cn, xcop), rel=1e-15)


def test_linear_aero_is_exactly_its_formula_and_never_stalls():
    aero = LinearAero(cn_alpha=2.0, xcop_0=0.25, xcop_slope=0.5)
    assert aero.alpha_stall == math.inf
    assert aero.coefficients(-0.4) == pytest.approx((-0.8, 0.45), rel=1e-15)
    assert aero.coefficients(1.2, SCALAR) == pytest.approx((2.4, 0.85), rel=1e-15)


def _refused(message, make):
    with pytest.raises(ValueError, match=f"^{re.escape(message)}$"):
        make()


def test_linear_aero_refuses_each_bad_constant_by_name():
    _refused("cn_alpha must be positive", lambda: LinearAero(cn_alpha=0.0))
    _refused("cn_alpha must be positive", lambda: LinearAero(cn_alpha=-1.0))
    _refused("cn_alpha must be finite, got nan", lambda: LinearAero(cn_alpha=math.nan))
    _refused("xcop_0 must be finite, got inf", lambda: LinearAero(xcop_0=math.inf))
    _refused("xcop_slope must be finite, got nan", lambda: LinearAero(xcop_slope=math.nan))
    LinearAero(cn_alpha=1e-9, xcop_0=-5.0, xcop_slope=-1.0)  # any finite centre-of-pressure law


def test_flat_plate_refuses_each_bad_constant_by_name():
    _refused("cn_alpha must be positive", lambda: FlatPlateAero(cn_alpha=0.0))
    _refused("alpha_stall must be in (0, 90°), got 0°", lambda: FlatPlateAero(alpha_stall=0.0))
    _refused("alpha_stall must be in (0, 90°), got 90°",
             lambda: FlatPlateAero(alpha_stall=math.pi / 2))
    _refused("alpha_stall must be in (0, 90°), got -10°",
             lambda: FlatPlateAero(alpha_stall=math.radians(-10.0)))
    _refused("alpha_stall must be finite, got nan", lambda: FlatPlateAero(alpha_stall=math.nan))
    _refused("cn_90 must be positive", lambda: FlatPlateAero(cn_90=0.0))
    _refused("cn_90 must be finite, got inf", lambda: FlatPlateAero(cn_90=math.inf))
    chord = "xcop_0 and the centre of pressure at stall must lie on the chord (0..1)"
    _refused(chord, lambda: FlatPlateAero(xcop_0=-0.01, xcop_slope=0.0))
    _refused(chord, lambda: FlatPlateAero(xcop_0=1.01, xcop_slope=0.0))
    # Its attached-flow constants are checked one by one, each by its own name.
    _refused("xcop_0 must be finite, got nan", lambda: FlatPlateAero(xcop_0=math.nan))
    _refused("xcop_slope must be finite, got nan", lambda: FlatPlateAero(xcop_slope=math.nan))
    # x_0 past the trailing edge, x_COP at stall back on the chord.
    _refused(chord, lambda: FlatPlateAero(xcop_0=1.2, xcop_slope=-1.0, alpha_stall=0.5))
    # x_COP at stall past the trailing edge, x_0 on the chord.
    _refused(chord, lambda: FlatPlateAero(xcop_0=0.5, xcop_slope=2.0, alpha_stall=0.5))
    _refused(chord, lambda: FlatPlateAero(xcop_0=0.5, xcop_slope=-2.0, alpha_stall=0.5))
    # The edges themselves are on the chord, and α_s just inside (0, 90°) is accepted.
    FlatPlateAero(xcop_0=0.0, xcop_slope=0.0)
    FlatPlateAero(xcop_0=1.0, xcop_slope=0.0)
    FlatPlateAero(xcop_0=0.5, xcop_slope=1.0, alpha_stall=0.5)
    FlatPlateAero(xcop_0=0.5, xcop_slope=-1.0, alpha_stall=0.5)
    FlatPlateAero(alpha_stall=1e-6, cn_90=1e-9)
    FlatPlateAero(alpha_stall=math.pi / 2 - 1e-6, xcop_slope=0.0)


def test_the_attached_law_of_a_plate_is_its_linear_part():
    plate = FlatPlateAero(cn_alpha=3.0, xcop_0=0.2, xcop_slope=0.4)
    assert plate.attached == LinearAero(3.0, 0.2, 0.4)


def test_tabulated_aero_refuses_each_bad_table_by_name():
    good = {"alpha": [0.0, 1.0], "cn": [0.0, 1.0], "xcop_over_c": [0.2, 0.3]}
    for name in good:
        _refused(f"{name} must be a 1-D table of ≥ 2", lambda n=name: TabulatedAero(**{
            **good, n: [0.5]}))
        _refused(f"{name} must be a 1-D table of ≥ 2", lambda n=name: TabulatedAero(**{
            **good, n: [[0.0, 1.0]]}))
        _refused(f"{name} must be finite", lambda n=name: TabulatedAero(**{
            **good, n: [0.0, math.inf]}))
    _refused("alpha, cn and xcop_over_c must have the same length",
             lambda: TabulatedAero(**{**good, "xcop_over_c": [0.2, 0.3, 0.4]}))
    _refused("alpha must be strictly increasing",
             lambda: TabulatedAero(**{**good, "alpha": [1.0, 0.0]}))
    for stall in (0.0, -1.0, math.nan):
        _refused("alpha_stall must be positive",
                 lambda s=stall: TabulatedAero(**good, alpha_stall=s))
    table = TabulatedAero(**good, alpha_stall=0.3)
    assert table.alpha_stall == 0.3
    assert isinstance(table.alpha, np.ndarray) and table.alpha.dtype == float
    assert table.coefficients(-1.0) == pytest.approx((0.0, 0.2))  # held before the start


def test_aero_from_dict_defaults_to_the_flat_plate_and_converts_degrees():
    assert aero_from_dict({}) == FlatPlateAero()
    plate = aero_from_dict({"alpha_stall_deg": 20, "cn_90": 1.0})
    assert plate == FlatPlateAero(alpha_stall=math.radians(20.0), cn_90=1.0)
    assert aero_from_dict({"model": "linear", "cn_alpha": 2.0}) == LinearAero(cn_alpha=2.0)
    table = aero_from_dict({"model": "tabulated", "alpha_deg": [0, 90], "cn": [0, 1],
                            "xcop_over_c": [0.2, 0.5], "alpha_stall_deg": 30})
    np.testing.assert_allclose(table.alpha, [0.0, math.pi / 2], rtol=1e-15)
    assert table.alpha_stall == pytest.approx(math.radians(30.0), rel=1e-15)
    # The caller's mapping is not consumed.
    spec = {"model": "flat_plate", "alpha_stall_deg": 25}
    aero_from_dict(spec)
    assert spec == {"model": "flat_plate", "alpha_stall_deg": 25}


def test_aero_from_dict_refuses_unknown_models_and_keys_by_name():
    _refused("aero.model must be one of ['flat_plate', 'linear', 'tabulated'], got 'wing'",
             lambda: aero_from_dict({"model": "wing"}))
    _refused("unknown aero parameter(s) for linear: alpha_stall, bogus",
             lambda: aero_from_dict({"model": "linear", "bogus": 1, "alpha_stall_deg": 3}))
    # alpha_deg is a table's; a plate refuses it by its own name.
    _refused("unknown aero parameter(s) for flat_plate: alpha_deg",
             lambda: aero_from_dict({"alpha_deg": [0, 1]}))


def test_tables_are_stored_as_floats_and_take_numbers_written_as_text():
    # A parameter file may quote its numbers; the table reads them as float() does.
    table = TabulatedAero(alpha=["0", "0.5"], cn=[0, 1], xcop_over_c=["0.25", "0.5"])
    for values in (table.alpha, table.cn, table.xcop_over_c):
        assert isinstance(values, np.ndarray) and values.dtype == np.float64
    assert table.coefficients(0.25) == pytest.approx((0.5, 0.375), rel=1e-15)
    spec = aero_from_dict({"model": "tabulated", "alpha_deg": ["0", "90"], "cn": [0, 1],
                           "xcop_over_c": [0.2, 0.5]})
    np.testing.assert_allclose(spec.alpha, [0.0, math.pi / 2], rtol=1e-15)
