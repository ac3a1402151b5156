"""kite-analyze control: the EOG shape, the sensor model, the margins, the quick run's files."""

from __future__ import annotations

import csv
import math

import numpy as np
import pytest

from kite_ros.actuator import MotorParams
from kite_ros.analysis.cli import main
from kite_ros.analysis.control_study import (
    FULL_DELTA_RANGE,
    GUST_R_RANGE,
    setpoint_band,
    turbulence,
    turbulence_setpoint,
    turbulence_start,
)
from kite_ros.control.fly import DelayedSensors, true_measurement
from kite_ros.control.law import ActuatorLimits
from kite_ros.model import Bridle, KiteParams, jacobian, useful_equilibrium
from kite_ros.simulation import KiteSimulation
from kite_ros.wind import Anemometer, ExtremeOperatingGust, profile_from_dict


def test_eog_is_the_iec_61400_1_formula():
    gust = ExtremeOperatingGust(mean=7.0, magnitude=2.0, t_start=30.0)
    t = np.linspace(20.0, 50.0, 3001)
    tau = t - 30.0
    # IEC 61400-1 ed. 3, eq. 17: V = V_hub − 0.37 V_gust sin(3πt/T)(1 − cos(2πt/T)), T = 10.5 s.
    shape = np.sin(3 * np.pi * tau / 10.5) * (1 - np.cos(2 * np.pi * tau / 10.5))
    expected = np.where((tau >= 0) & (tau <= 10.5), 7.0 - 0.37 * 2.0 * shape, 7.0)
    np.testing.assert_allclose(gust(t), expected, rtol=0, atol=1e-12)
    assert gust(30.0 + 10.5 / 2) == pytest.approx(7.0 + 0.74 * 2.0, abs=1e-12)
    assert gust(29.0) == 7.0 and gust(41.0) == 7.0
    fine = gust(np.linspace(30.0, 40.5, 200001))
    assert fine.min() == pytest.approx(7.0 + ExtremeOperatingGust.DIP * 2.0, abs=1e-4)
    assert profile_from_dict({"profile": "eog", "mean": 7.0, "magnitude": 2.0,
                              "t_start": 30.0})(35.25) == gust(35.25)


def test_eog_refuses_a_gust_that_would_reverse_the_wind():
    with pytest.raises(ValueError, match="magnitude"):
        ExtremeOperatingGust(mean=1.0, magnitude=4.0, t_start=0.0)


def test_delayed_sensors_read_the_state_of_four_periods_before_with_seeded_noise():
    params = KiteParams()
    sim = KiteSimulation(params, MotorParams(), 0.01, math.radians(55.0), 7.0,
                         (math.radians(70.0), 0.0, math.radians(10.0), 0.0))
    sensors = DelayedSensors(0.2, Anemometer(0.3, seed=5))
    reference = Anemometer(0.3, seed=5)
    truths, readings = [], []
    for k in range(12):
        wind = 7.0 + 0.01 * k
        truths.append(true_measurement(sim, float(reference.measure(wind))))
        readings.append(sensors(sim, wind))
        sim.advance(5, wind)
    for k, reading in enumerate(readings):
        old = truths[max(0, k - 4)]  # 0.2 s = 4 periods of 0.05 s; the first reading until then
        assert reading.t == truths[k].t
        assert (reading.gamma, reading.theta_rate, reading.wind, reading.delta) == (
            old.gamma, old.theta_rate, old.wind, old.delta)
    assert readings[5].gamma != readings[4].gamma


def test_delayed_sensors_refuse_a_negative_delay():
    with pytest.raises(ValueError, match="delay"):
        DelayedSensors(-0.1)


# python-control (with scipy.signal: ~2.5 s of CPU) is imported by the tests that use it, not at
# collection, where every pytest-xdist worker would pay for it.


def test_margins_of_plants_with_known_crossovers():
    import control

    from kite_ros.analysis.margins import loop_margins

    # Tolerances: the margins are read off a 40 000-point frequency grid, interpolated.
    # L(s) = 2/(s + 1)³: phase −180° at ω = √3 where |L| = 1/4 (12.04 dB); |L| = 1 at
    # ω = √(2^(2/3) − 1), phase −3 atan ω.
    gm, pm, _ = loop_margins(control.tf([2.0], [1.0, 3.0, 3.0, 1.0]))
    assert gm == pytest.approx(20 * math.log10(4.0), abs=1e-4)
    assert pm == pytest.approx(180.0 - 3 * math.degrees(math.atan(math.sqrt(2 ** (2 / 3) - 1))),
                               abs=1e-4)
    # A sampled integrator one period late, L(z) = kT/(z (z − 1)): phase −180° at ωT = π/3
    # where |L| = kT; |L| = 1 at ωT = 2 asin(kT/2), phase margin 90° − 3 asin(kT/2).
    gm, pm, _ = loop_margins(control.tf([0.25], [1.0, -1.0, 0.0], 0.05))
    assert gm == pytest.approx(20 * math.log10(4.0), abs=1e-4)
    assert pm == pytest.approx(90.0 - 3 * math.degrees(math.asin(0.125)), abs=1e-4)


def test_disk_margin_is_the_balanced_sensitivity_peak_and_bounds_the_classical_margins():
    import control

    from kite_ros.analysis.margins import disk_margin, loop_margins

    loop = control.tf([2.0], [1.0, 3.0, 3.0, 1.0])
    alpha, gain_db, phase_deg = disk_margin(loop)
    s = 1j * np.logspace(-4, 3, 200_001)
    value = 2.0 / (s + 1.0) ** 3
    peak = np.max(np.abs((1.0 - value) / (1.0 + value))) / 2.0  # |(S − T)/2|
    assert alpha == pytest.approx(1.0 / peak, rel=1e-4)
    assert gain_db == pytest.approx(20 * math.log10((2 + alpha) / (2 - alpha)), rel=1e-9)
    assert phase_deg == pytest.approx(math.degrees(2 * math.atan(alpha / 2)), rel=1e-9)
    gm, pm, _ = loop_margins(loop)
    assert gain_db <= gm and phase_deg <= pm


#: The quick run's files by scenario (``control_<name>.png`` and ``.csv``).
SCENARIO_FILES = {1: "s1_gust", 2: "s2_larger_gusts", 3: "s3_hopf", 4: "s4_turbulence",
                  5: "s5_robustness", 6: "s6_margins"}


def _quick_run(out, scenario: int) -> list[dict[str, str]]:
    """``kite-analyze control --quick`` of one scenario: its figure, CSV and table rows.

    One run per scenario, not one of all six: the same files and rows, and the six runs
    (5-20 s each) spread over the pure suite's workers instead of one ~45 s test.
    """
    status = main(["control", "--quick", "--laws", "open_loop", "lqr", "--scenarios",
                   str(scenario), "--out", str(out), "--quiet"])
    assert status == 0
    for number, name in SCENARIO_FILES.items():
        for suffix in ("png", "csv"):
            path = out / f"control_{name}.{suffix}"
            assert path.stat().st_size > 0 if number == scenario else not path.exists()
    with (out / "control_table.csv").open() as f:
        table = list(csv.DictReader(f))
    assert (out / "control_table.md").read_text().count("\n") == len(table) + 2
    assert {row["scenario"].split()[0] for row in table} == {str(scenario)}
    return table


@pytest.mark.parametrize("scenario", [1, 3])
def test_quick_run_writes_a_figure_a_csv_and_a_row_per_law(tmp_path, scenario):
    table = _quick_run(tmp_path, scenario)
    assert {row["law"] for row in table} >= {"open_loop", "lqr"}


def test_quick_run_of_the_larger_gusts_says_where_no_equilibrium_holds(tmp_path):
    table = _quick_run(tmp_path, 2)
    assert {row["law"] for row in table} >= {"open_loop", "lqr"}
    assert {row["case"] for row in table} == {"ramp_up", "ramp_down", "cosine_up",
                                              "cosine_down", "eog"}
    # Below 7 m/s no bridle holds the section-6 setpoint: said, not measured.
    down = [row for row in table if row["case"] == "ramp_down"]
    assert down and all(row["verdict"].startswith("no equilibrium holds the setpoint at W0 = ")
                        and row["value"] == "" for row in down)


def test_quick_run_of_the_turbulence_rates_the_winch_mode_beside_the_laws(tmp_path):
    table = _quick_run(tmp_path, 4)
    assert {row["law"] for row in table} >= {"open_loop", "lqr"}
    # The winch mode is an extra row beside the δ/r laws, with its own ratios.
    winched = [row for row in table if row["law"] == "lqr+winch"]
    assert len(winched) == 1 and winched[0]["verdict"].startswith("best with the winch: ")


def test_quick_run_of_the_robustness_reports_the_worst_kite_per_case_and_law(tmp_path):
    table = _quick_run(tmp_path, 5)
    assert {(row["scenario"], row["law"]) for row in table} == {
        (f"5 robustness ({s})", law) for s in ("gust", "turbulence")
        for law in ("open_loop", "lqr")}


def test_quick_run_of_the_margins_rates_the_linear_laws(tmp_path):
    table = _quick_run(tmp_path, 6)
    assert {row["law"] for row in table} == {"pid", "lqr"}


def test_control_refuses_an_unknown_law(tmp_path, capsys):
    assert main(["control", "--quick", "--laws", "bang_bang", "--out", str(tmp_path)]) == 2
    assert "bang_bang" in capsys.readouterr().err


def test_setpoint_band_brackets_the_equilibria_it_is_built_from():
    params = KiteParams()
    winds = np.array([5.0, 7.0, 7.5])
    lo, hi = setpoint_band(params, winds, n_delta=61, n_r=3)
    # The grid holds δ = 55°, r = 1 m: its stable P at 7 and 7.5 m/s lies in the band.
    for i, wind in enumerate(winds[1:], start=1):
        q = params.l * math.sin(useful_equilibrium(params, math.radians(55.0), wind).gamma)
        assert lo[i] <= q <= hi[i]
    # More wind lifts the top of the band (the kite flies higher in a stronger wind).
    assert hi[0] < hi[1] < hi[2]


def test_scenario_4_setpoint_is_held_on_the_pitched_up_branch_over_the_10_percent_winds():
    # The setting of scenario 4 (turbulence_setpoint's reasoning): at every wind the 10 %
    # turbulence about 10 m/s blows (seed 1: 7.41-13.44 m/s), δ and r within their ranges
    # hold the setpoint with a stable P on the pitched-up branch, r taking over at δ's stop.
    params = KiteParams()
    mean, setpoint = turbulence_setpoint(params)
    assert mean == 10.0 and setpoint == pytest.approx(100.0 * math.sin(math.radians(70.0)))
    winds = np.asarray(turbulence(mean, 0.10, 600.0, 1)(np.arange(0.0, 600.0, 0.05)))
    assert 7.3 < winds.min() < 7.5 and 13.3 < winds.max() < 13.5
    limits = ActuatorLimits(FULL_DELTA_RANGE, GUST_R_RANGE)
    for wind in (winds.min(), 8.5, mean, 12.0, winds.max()):
        point = turbulence_start(params, float(wind), limits)
        assert not point.delta_saturated and not point.r_saturated, wind
        assert math.radians(70.0) < point.delta <= FULL_DELTA_RANGE[1]
        assert math.radians(12.0) < point.theta < math.radians(20.0)  # pitched up
        kite = params.with_(r=point.r)
        assert params.l * math.sin(point.gamma) == pytest.approx(setpoint, abs=1e-9)
        a = jacobian(kite, point.state, Bridle(point.delta, point.r), float(wind))
        assert np.max(np.linalg.eigvals(a).real) < 0.0, wind  # a stable P
