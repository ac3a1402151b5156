"""The section-6 gust and the open-loop law's reach."""

from __future__ import annotations

import math

import numpy as np
import pytest

from kite_ros.analysis.gust import PAPER_GUST, gust_response, required_bridle_angles
from kite_ros.model import KiteParams, useful_equilibrium
from kite_ros.wind import Ramp

PARAMS = KiteParams()


def test_required_bridle_angle_holds_the_altitude():
    rows = required_bridle_angles(PARAMS, np.array([0.0, 0.25, 0.5, 1.0, 2.0, -0.5]))
    start = useful_equilibrium(PARAMS, PAPER_GUST["delta"], PAPER_GUST["wind"])
    setpoint = PARAMS.l * math.sin(start.gamma)
    by_gust = {r["gust_m_s"]: r for r in rows}
    assert by_gust[0.0]["delta_required_deg"] == pytest.approx(55.0, abs=1e-6)
    for gust in (0.25, 0.5, 1.0):
        row = by_gust[gust]
        assert row["reachable"] and not row["saturated"]
        eq = useful_equilibrium(PARAMS, math.radians(row["delta_required_deg"]), 7.0 + gust)
        assert PARAMS.l * math.sin(eq.gamma) == pytest.approx(setpoint, abs=1e-6)
    # Stronger wind needs a smaller δ (the paper: δ must be reduced); the paper's 0.5 m/s gust
    # takes it from 55° to 38.5°.
    assert by_gust[1.0]["delta_required_deg"] < by_gust[0.5]["delta_required_deg"] < 55.0
    assert by_gust[0.5]["delta_required_deg"] == pytest.approx(38.5, abs=1.5)
    # Out of reach: 2 m/s needs δ below the law's search range; a lull needs a Γ the kite
    # cannot reach at 6.5 m/s.
    assert not by_gust[2.0]["reachable"] and not by_gust[-0.5]["reachable"]


def test_gust_without_control_climbs_and_with_control_holds():
    gust = Ramp(start=7.0, end=7.5, t_start=5.0, duration=5.0)
    without = gust_response(PARAMS, controlled=False, wind=gust, t_final=55.0)
    with_control = gust_response(PARAMS, controlled=True, wind=gust, t_final=55.0)
    assert without.setpoint == pytest.approx(with_control.setpoint)
    rise = without.line_altitude[-1] - without.setpoint
    assert rise > 0.8  # the paper's kite climbs to 96 m
    held = with_control.line_altitude
    assert abs(held[-1] - with_control.setpoint) < 0.05 * rise
    assert math.degrees(with_control.trajectory.delta[-1]) == pytest.approx(37.7, abs=0.5)
    assert np.all(without.trajectory.delta == PAPER_GUST["delta"])
