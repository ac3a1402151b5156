"""kite-analyze: the bag subcommand on a recorded run, the modes subcommand, bad input."""

from __future__ import annotations

import csv
import math

import numpy as np
import pytest

from kite_ros.analysis.cli import main
from kite_ros.model import KiteParams, simulate
from kite_ros.recording import BagWriter


@pytest.fixture(scope="module")
def recorded_bag(tmp_path_factory):
    """A bag as the simulator would record it, from a simulated run (no /bridle_angle_cmd)."""
    from geometry_msgs.msg import Vector3Stamped
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64

    params = KiteParams()
    run = simulate(params, 20.0, math.radians(50.0), lambda t: 6.0 + 0.05 * t,
                   x0=[1.15, 0.0, 0.15, 0.0], dt=0.01)
    path = tmp_path_factory.mktemp("bags") / "run"
    t0 = 1_700_000_000_000_000_000
    topics = {
        "/altitude": "std_msgs/msg/Float64",
        "/line_angle": "std_msgs/msg/Float64",
        "/angle_of_attack": "std_msgs/msg/Float64",
        "/bridle_angle": "std_msgs/msg/Float64",
        "/joint_states": "sensor_msgs/msg/JointState",
        "/wind": "geometry_msgs/msg/Vector3Stamped",
    }
    with BagWriter(path) as bag:
        for name, kind in topics.items():
            bag.add_topic(name, kind)
        for i in range(0, run.t.size, 10):
            stamp = t0 + int(round(run.t[i] * 1e9))
            gamma, theta = run.x[i, 0], run.x[i, 2]
            values = {
                "/altitude": run.altitude[i],
                "/line_angle": gamma,
                "/angle_of_attack": run.alpha[i],
                "/bridle_angle": run.delta[i],
            }
            for name, value in values.items():
                bag.write(name, serialize_message(Float64(data=float(value))), stamp)
            joints = JointState(name=["line_angle", "pitch", "bridle_angle"],
                                position=[float(gamma), float(theta), float(run.delta[i])])
            bag.write("/joint_states", serialize_message(joints), stamp)
            wind = Vector3Stamped()
            wind.vector.x = float(run.wind[i])
            bag.write("/wind", serialize_message(wind), stamp)
    return path, run


def _read(path):
    with path.open() as f:
        return list(csv.DictReader(f))


def test_bag_plots_every_recorded_quantity_and_names_the_missing_one(recorded_bag, tmp_path,
                                                                     capsys):
    path, run = recorded_bag
    assert main(["--out", str(tmp_path), "bag", str(path)]) == 0
    err = capsys.readouterr().err
    assert "bridle_angle_cmd" in err and "not in the bag" in err
    png = tmp_path / "bag_run.png"
    assert png.stat().st_size > 20_000
    rows = _read(tmp_path / "bag_run.csv")
    quantities = {r["quantity"] for r in rows}
    assert quantities == {"altitude", "line_angle", "pitch", "angle_of_attack", "bridle_angle",
                          "bridle_angle_joint", "wind"}
    pitch = np.array([float(r["value"]) for r in rows if r["quantity"] == "pitch"])
    times = np.array([float(r["t_s"]) for r in rows if r["quantity"] == "pitch"])
    np.testing.assert_allclose(pitch, np.degrees(run.x[::10, 2]), atol=1e-9)
    np.testing.assert_allclose(times, run.t[::10], atol=1e-6)
    wind = [float(r["value"]) for r in rows if r["quantity"] == "wind"]
    np.testing.assert_allclose(wind, run.wind[::10])


@pytest.mark.parametrize("make", ["missing", "broken", "empty"])
def test_bad_bag_is_one_line_and_a_failing_status(tmp_path, capsys, make):
    bag = tmp_path / "bag"
    if make == "broken":
        bag.mkdir()
        (bag / "metadata.yaml").write_text("rosbag2_bagfile_information: [not, a, mapping")
    elif make == "empty":
        bag.mkdir()
    status = main(["--out", str(tmp_path / "out"), "bag", str(bag)])
    err = capsys.readouterr().err.strip().splitlines()
    assert status != 0
    assert len(err) == 1 and err[0].startswith("kite-analyze: ") and str(bag) in err[0]
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("after", [False, True], ids=["before", "after"])
def test_bad_parameter_file(tmp_path, capsys, after):
    bad = tmp_path / "kite.yaml"
    bad.write_text("kite:\n  m: -1\n")
    options = ["--out", str(tmp_path), "--params", str(bad)]
    assert main(["modes", *options] if after else [*options, "modes"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "m must be positive" in err[0]


@pytest.mark.parametrize("argv", [
    ["--quiet", "--out", "{out}", "modes", "--delta", "45", "--wind", "6"],
    ["modes", "--out", "{out}", "--delta", "45", "--quiet", "--wind", "6"],
    ["--out", "{elsewhere}", "modes", "--quiet", "--out", "{out}", "--delta", "45"],
], ids=["options-before", "options-after", "after-wins"])
def test_modes_subcommand_writes_tables_and_figures(tmp_path, capsys, argv):
    out = tmp_path / "out"
    argv = [a.format(out=out, elsewhere=tmp_path / "elsewhere") for a in argv]
    assert main(argv) == 0
    assert capsys.readouterr().err == ""  # --quiet, wherever it was given
    assert not (tmp_path / "elsewhere").exists()
    rows = {r["mode"]: r for r in _read(out / "tables_2_3_modes.csv")}
    assert float(rows["pitch"]["eta_1_s"]) == pytest.approx(-5.02, rel=0.01)
    assert float(rows["pendulum"]["omega_rad_s"]) == pytest.approx(0.22, rel=0.01)
    for name in ("fig06_pitch_mode.png", "fig07_pendulum_mode.png"):
        assert (out / name).stat().st_size > 10_000


def test_a_bag_with_clock_is_plotted_on_sim_time(tmp_path):
    """A lockstep run logs wall time; its /clock puts every sample back at its sim time."""
    from rclpy.serialization import serialize_message
    from rosgraph_msgs.msg import Clock
    from std_msgs.msg import Float64

    from kite_ros.analysis.recorded import read_run

    path = tmp_path / "lockstep"
    wall0 = 1_700_000_000_000_000_000
    with BagWriter(path) as bag:
        bag.add_topic("/clock", "rosgraph_msgs/msg/Clock")
        bag.add_topic("/altitude", "std_msgs/msg/Float64")
        for k in range(50):
            sim_s = 1.0 + 0.05 * k  # the simulator's clock starts at 1 s, 20 Hz ticks
            log = wall0 + k * 7_000_000  # 7 ms of wall time per tick: faster than real time
            clock = Clock()
            clock.clock.sec, clock.clock.nanosec = int(sim_s), round((sim_s % 1) * 1e9)
            bag.write("/clock", serialize_message(clock), log)
            bag.write("/altitude", serialize_message(Float64(data=90.0 + k)), log + 1_000_000)
    series, _ = read_run(path)
    altitude = series["altitude"]
    assert altitude.time_base == "sim"
    # sample k sits 1 ms of wall time after tick k: 1/7 of the way to tick k+1
    expected = 0.05 * np.arange(50) + 0.05 / 7
    np.testing.assert_allclose(altitude.t[:-1], expected[:-1], atol=1e-9)
    np.testing.assert_allclose(altitude.values, 90.0 + np.arange(50))
