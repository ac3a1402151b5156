"""The winch studies of kite-analyze winch: modes against l, the envelope, pumping energy."""

from __future__ import annotations

import math

import numpy as np
import pytest

from kite_ros.analysis.winch_study import (
    GUST_TOLERANCE,
    flight_envelope,
    gust_bound,
    modes_against_line,
    pumping_demo,
    quasi_steady_drop_peak,
    steady_reeling_line_angle,
)
from kite_ros.model import KiteParams, line_angle, modes, simulate
from kite_ros.winch import HAND_WINCH


def test_modes_against_line_at_100_m_are_the_papers_and_the_pendulum_slows_with_l():
    params = KiteParams()
    rows = modes_against_line(params, [25.0, 100.0, 200.0])
    at_100 = {r["mode"]: r for r in rows if r["l_m"] == 100.0}
    for mode in modes(params, math.radians(45.0), 6.0):
        assert at_100[mode.name]["eta_per_s"] == mode.eta
    # Table 2: pendulum η = −0.16 1/s, ω = 0.22 rad/s at l = 100 m
    assert at_100["pendulum"]["eta_per_s"] == pytest.approx(-0.16, abs=0.005)
    assert at_100["pendulum"]["omega_rad_s"] == pytest.approx(0.22, abs=0.005)
    pendulum = [r["omega_rad_s"] for r in rows if r["mode"] == "pendulum"]
    pitch = [r["omega_rad_s"] for r in rows if r["mode"] == "pitch"]
    assert pendulum[0] > pendulum[1] > pendulum[2]  # a longer line swings slower
    assert max(pitch) - min(pitch) < 0.05 * pitch[0]  # the pitch mode hardly sees l


def test_the_winch_envelope_contains_the_bridles_and_covers_every_flyable_wind():
    params = KiteParams()
    winds = np.array([3.0, 4.0, 6.0, 8.0, 12.0])
    altitudes = np.linspace(5.0, 145.0, 29)
    rows = flight_envelope(params, winds, altitudes, (10.0, 150.0),
                           np.radians(np.linspace(20.0, 80.0, 31)), np.linspace(0.7, 1.3, 3))
    for row in rows:
        assert row["delta"] <= row["delta_r"] <= row["delta_r_winch"]
    for wind in winds[1:]:  # above the minimum wind of this bridle range (3–3.5 m/s)
        held = [r["altitude_m"] for r in rows if r["wind_m_s"] == wind and r["delta_r_winch"]]
        only_bridle = [r for r in rows if r["wind_m_s"] == wind and r["delta_r"]]
        # the winch holds a band of tens of metres where the bridle holds at most a few
        assert max(held) - min(held) > 40.0
        assert len(held) > 3 * max(1, len(only_bridle))
    # Q above the longest line, or flat on the ground, is out of reach
    assert not any(r["delta_r_winch"] for r in rows if r["altitude_m"] > 150.0)


def test_pumping_cycle_energy_is_the_winch_power_integrated():
    rows, flight = pumping_demo(KiteParams(), cycles=1)
    assert len(rows) >= 1
    cycle = rows[0]
    mask = (flight.t >= cycle["start_s"]) & (flight.t <= cycle["start_s"] + cycle["duration_s"])
    energy = np.trapezoid(flight.winch_power[mask], flight.t[mask])
    assert cycle["net_energy_j"] == pytest.approx(energy, rel=1e-9, abs=1e-9)
    assert cycle["net_energy_j"] == pytest.approx(cycle["reel_out_energy_j"]
                                                  + cycle["reel_in_energy_j"])
    assert cycle["reel_out_energy_j"] > 0 > cycle["reel_in_energy_j"]
    assert cycle["slack_steps"] == 0


def test_the_gust_bound_plan_obeys_the_model_and_the_limits():
    # The first 2 s of the 7 → 10 m/s ramp (the full problem takes minutes): the plan holds Q,
    # and it is a motion the kite and the actuators can make.
    params = KiteParams()
    row, plan = gust_bound(params, "gust_7_to_10", t_end=22.0, end_at_rest=False)
    assert row["solver"] == "solved"
    assert row["peak_bound_m"] < 0.01
    x = plan["x"]
    assert plan["tension"].min() >= 0.05 - 1e-6
    assert np.abs(plan["alpha"]).max() <= params.alpha_stall + 1e-6
    assert np.abs(x[9]).max() <= HAND_WINCH.rate_limit + 1e-6
    assert math.radians(20.0) - 1e-6 <= x[4].min() and x[4].max() <= math.radians(80.0) + 1e-6
    # The nodes are the model's motion: Γ̇ and θ̇ are the slopes of Γ and θ.
    dt = np.diff(plan["t"])
    for angle, rate in ((0, 1), (2, 3)):
        slope = np.diff(x[angle]) / dt
        np.testing.assert_allclose(slope, 0.5 * (x[rate][1:] + x[rate][:-1]), atol=2e-3)


def test_the_highest_steady_line_angle_falls_as_the_line_is_paid_out():
    params = KiteParams()
    # On a fixed line it is the top of eq. 24 (reached within δ's 20–80°): 72.1° at 7 m/s.
    pitches = np.linspace(1e-3, params.alpha_stall - 1e-3, 20001)
    top = float(np.max(line_angle(params, pitches, 7.0)))
    assert steady_reeling_line_angle(params, 7.0, 0.0) == pytest.approx(top, abs=1e-3)
    # Paying out takes the airspeed (the kite moves with the line): 72.1° → 64.3° at 0.5 m/s;
    # reeling in lifts it (82.5°).
    out, faster = (steady_reeling_line_angle(params, 7.0, v) for v in (0.5, 1.0))
    assert faster < out < top - math.radians(5.0)
    assert steady_reeling_line_angle(params, 7.0, -0.5) > top + math.radians(5.0)
    # One bridle's steady state is where the simulated kite settles on a line paid out at
    # that speed (δ = 45°, r = 1 m, 0.3 m/s: 64.58°, the simulation 64.58° after 60 s).
    delta = math.radians(45.0)
    steady = steady_reeling_line_angle(params, 7.0, 0.3, deltas=np.array([delta]),
                                       rs=np.array([params.r]))
    flight = simulate(params, 60.0, delta, 7.0, l=lambda t: 100.0 + 0.3 * t, dt=0.01)
    assert float(np.asarray(flight.x)[-1, 0]) == pytest.approx(steady, abs=math.radians(0.01))


def test_no_quasi_steady_flight_holds_the_drop_and_the_winch_speed_does_not_bind():
    # The drop 7 → 5.5 m/s flown through steady states only: Γ_max at 5.5 m/s (61.6°) needs
    # 108 m of line, but paying out faster than a few tenths of a m/s lowers Γ_max below the
    # line angle that holds Q. Measured: 3.46 m (3.47 m on this coarse table), the fastest
    # reel-out 0.57 m/s, under the hand winch's 1 m/s; the optimal plan's dynamics reach 0.43 m.
    row = quasi_steady_drop_peak(KiteParams(), t_end=40.0, speeds=6, winds=4)
    assert row["quasi_steady_peak_m"] > 4 * GUST_TOLERANCE
    assert row["reel_speed_max_m_s"] < HAND_WINCH.rate_limit
    assert row["gamma_max_end_deg"] == pytest.approx(61.6, abs=0.1)
    with pytest.raises(ValueError, match="not a drop"):
        quasi_steady_drop_peak(KiteParams(), "gust_7_to_10")
