"""The winch studies of kite-analyze winch: modes against l, the envelope, pumping energy."""

from __future__ import annotations

import math

import numpy as np
import pytest

from kite_ros.actuator import MotorParams, ReelParams
from kite_ros.analysis.winch_study import (
    GUST_TOLERANCE,
    GUST_WINDS,
    WinchResults,
    causal_gust_bound,
    flight_envelope,
    gust_bound,
    modes_against_line,
    pumping_demo,
    quasi_steady_drop_peak,
    steady_reeling_line_angle,
    winch_table_rows,
)
from kite_ros.model import KiteParams, line_angle, modes, simulate
from kite_ros.winch import HAND_WINCH
from kite_ros.wind import Ramp

#: A small scenario tree: the first 2 s of the drop on the fixed start line with δ held near
#: 30° (r moves), so that Q cannot be held exactly and the peak is not zero (1.4 mm). One RK4
#: step a 50 ms interval: what these tests check is the tree's structure, not the model's
#: accuracy, and the problem's derivatives cost half (the three solves 28 → 10 s of CPU).
SMALL_DROP = {"t_end": 22.0, "end_at_rest": False, "winch": None, "substeps": 1,
              "delta_range": (math.radians(29.9), math.radians(30.1))}
#: The same on 100 ms intervals (20, not 40), for the branch test: CasADi's build of the problem
#: and its derivatives, most of a solve's CPU, grows with them (its tree and warm start 5.6 s on
#: 50 ms, its own gust bound, tree and warm start 3.6 s on 100 ms). Not for the equal branch's
#: test: its 1e-6 between the two problems' optima no longer sees the pull left unaveraged over
#: the plans (that mutant's optima 1.4e-7 apart, against 6.4e-6 on 50 ms). At 200 ms the plans
#: part by only 0.07 after 21 s, below what the branch test asks.
COARSE_DROP = {**SMALL_DROP, "period": 0.1}
#: The drop's ramp (−0.3 m/s²) stopped at 21 s, at 6.7 m/s.
STOPPED_EARLY = Ramp(7.0, 6.7, 20.0, 1.0)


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
    # and it is a motion the kite and the actuators can make. One RK4 step an interval, as
    # SMALL_DROP: the limits and the slopes are the same claim (the slopes within 1.0e-3
    # against 1.06e-3 on two steps), the problem's build half the CPU (6.4 → 3.4 s at load
    # 7); the planner's tests fly the substeps' loop (4 an interval).
    params = KiteParams()
    row, plan = gust_bound(params, "gust_7_to_10", t_end=22.0, end_at_rest=False, substeps=1)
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


def test_a_branch_equal_to_the_main_wind_gives_the_gust_bound():
    row, plan = gust_bound(KiteParams(), "drop_7_to_5.5", **SMALL_DROP)
    assert row["solver"] == "solved"
    assert row["peak_bound_m"] > 1e-3
    rows, plans = causal_gust_bound(KiteParams(), "drop_7_to_5.5",
                                    (GUST_WINDS["drop_7_to_5.5"],), **SMALL_DROP)
    assert [r["solver"] for r in rows] == ["solved", "solved"]
    assert rows[1]["shared_until_s"] == pytest.approx(SMALL_DROP["t_end"])
    # Every interval shared: the two plans are one.
    np.testing.assert_allclose(plans[0]["accel"], plans[1]["accel"], atol=1e-8)
    np.testing.assert_allclose(plans[0]["x"], plans[1]["x"], atol=1e-8)
    # And gust_bound's problem, which IPOPT solves from another KKT system (the tree's copies
    # tied by equalities): measured 1.38654 against 1.38634 mm (1.38525 against 1.38505 mm
    # on two RK4 steps an interval), two local optima of this non-convex problem about 2e-7
    # apart in the objective (the peak plus the 1e-6 pull).
    assert rows[0]["causal_bound_m"] == pytest.approx(row["peak_bound_m"], abs=1e-6)
    np.testing.assert_allclose(plans[0]["x"], plan["x"], atol=1e-2)


def test_the_plans_agree_until_their_winds_differ_and_the_bound_is_not_lower():
    row, _ = gust_bound(KiteParams(), "drop_7_to_5.5", **COARSE_DROP)
    rows, plans = causal_gust_bound(KiteParams(), "drop_7_to_5.5", (STOPPED_EARLY,),
                                    **COARSE_DROP)
    assert [r["solver"] for r in rows] == ["solved", "solved"]
    assert rows[1]["shared_until_s"] == pytest.approx(21.0)
    main, branch = plans
    np.testing.assert_array_equal(main["t"], branch["t"])
    shared = int(np.searchsorted(main["t"], 21.0 + 1e-9))  # nodes 0..10, intervals 0..10
    np.testing.assert_allclose(main["wind"][:shared], branch["wind"][:shared], atol=1e-12)
    assert np.all(main["wind"][shared:] < branch["wind"][shared:])
    # A law deciding at 21.0 s has seen the same wind in both: the same accelerations on
    # every interval that starts by then, so the same states; then the plans part.
    np.testing.assert_allclose(main["accel"][:, :shared], branch["accel"][:, :shared],
                               atol=1e-8)
    np.testing.assert_allclose(main["x"][:, :shared], branch["x"][:, :shared], atol=1e-8)
    assert np.abs(main["accel"][:, shared] - branch["accel"][:, shared]).max() > 0.1
    # The bound is the worse plan's peak, and no lower than the main wind's alone (less the
    # 1e-6 pull on the accelerations, which the tree's main plan may trade against its peak).
    assert rows[0]["causal_bound_m"] == max(r["peak_bound_m"] for r in rows)
    limits = np.array([MotorParams().accel_limit, ReelParams().accel_limit])
    pull = float(np.sum((main["accel"][:2] / limits[:, None]) ** 2))
    assert rows[0]["causal_bound_m"] >= row["peak_bound_m"] - 1e-6 * pull - 1e-8
    # A warm start on these plans starts IPOPT on them (stopped before its first step).
    again, started = causal_gust_bound(KiteParams(), "drop_7_to_5.5", (STOPPED_EARLY,),
                                       initial=plans, ipopt={"max_iter": 0}, **COARSE_DROP)
    assert again[0]["solver"].startswith("failed") and again[0]["iterations"] == 0
    for p, s in zip(plans, started, strict=True):
        np.testing.assert_allclose(s["x"], p["x"], atol=1e-6)
        np.testing.assert_allclose(s["accel"], p["accel"], atol=1e-6)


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


def _gust_row(actuators: str, wind: str, peak: float, stall: float = math.nan,
              slack: float = math.nan) -> dict[str, object]:
    held = peak <= GUST_TOLERANCE and math.isnan(stall) and math.isnan(slack)
    return {"actuators": actuators, "wind": wind, "peak_error_m": peak,
            "held_within_0.5m_moving": int(held), "first_stall_moving_s": stall,
            "first_slack_s": slack, "ended_by": ""}


def test_kite_analyze_controls_winch_rows_judge_the_winch_laws_and_show_the_others():
    envelope = [{"wind_m_s": w, "altitude_m": 95.0, "delta": w == 7.0, "delta_r": w in (6.0, 7.0),
                 "delta_r_winch": w >= 4.0} for w in (3.0, 4.0, 6.0, 7.0, 10.0)]
    gusts = [_gust_row("delta", "drop", 12.0, stall=25.2, slack=25.2),
             _gust_row("delta_r_winch", "drop", 7.7),
             _gust_row("planner", "drop", 0.41), _gust_row("planner", "rise", 0.6)]
    pumping = [{"cycle": 1, "net_energy_j": -3.25}]
    rows = winch_table_rows(WinchResults([], envelope, gusts, pumping), planner_flown=True)
    by = {(r["scenario"], r["case"], r["law"]): r for r in rows}
    winch_envelope = by[("7 winch: envelope", "", "δ + r + winch")]
    assert winch_envelope["value"] == "4 of 5 winds, 4–10 m/s"
    assert winch_envelope["verdict"] == "met"
    assert by[("7 winch: envelope", "", "δ only")]["verdict"] == "shown beside"
    assert by[("7 winch: large gusts", "drop", "δ only")]["verdict"] == "shown beside: fails"
    assert by[("7 winch: large gusts", "drop", "δ only")]["value"] == (
        "12.000; stall at 25.2 s; slack at 25.2 s")
    assert by[("7 winch: large gusts", "drop", "δ + r + winch (pid)")]["verdict"] == "not met"
    planner = "δ + r + winch (PumpingPlanner, small generator)"
    assert by[("7 winch: large gusts", "drop", planner)]["verdict"] == "met"
    assert by[("7 winch: large gusts", "rise", planner)]["verdict"] == "not met"
    assert by[("7 winch: pumping", "cycle 1", "reel out at constant tension, in at low tension")][
        "value"] == "-3.2"
    # a gap in the winch's winds above its smallest is not "every wind"
    gapped = [dict(r, delta_r_winch=r["delta_r_winch"] and r["wind_m_s"] != 6.0)
              for r in envelope]
    rows = winch_table_rows(WinchResults([], gapped, [], []), planner_flown=False)
    assert [r["verdict"] for r in rows if r["law"] == "δ + r + winch"] == ["not met"]
    assert sorted(r["case"] for r in rows if r["law"] == planner) == sorted(GUST_WINDS)
