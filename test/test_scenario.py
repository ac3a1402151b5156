"""kite-scenario end to end: the whole suite flies the gust; the bag is checked by other readers.

The bag ``kite-scenario`` leaves is read with ``rosbags``' AnyReader (types from the schemas in
the file alone) and with ``mcap``'s own reader, never with kite_ros.recording, and compared
with the pure model: ``kite_ros.model.simulate`` with the same wind profile and the open-loop
law as a bridle schedule (``kite_ros.control.open_loop_schedule``), or δ = 55° without control.

Tolerances, from what separates the two: the node suite samples the wind and the law at 20 Hz
and the bridle motor (a 25 rad/s servo with rate limits) follows the command with a lag of about
0.07 s, while the model's schedule is a spline of the law through the same 20 Hz samples,
applied exactly. During the 5 s ramp δ falls at about 3.4°/s, so the lag is worth ~0.3-0.5°
of δ and about a centimetre of altitude; once the wind is steady both settle on the same
equilibrium.
"""

from __future__ import annotations

import math
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore

from kite_ros.control import fly, open_loop_delta, open_loop_schedule
from kite_ros.control_loop import default_setpoint
from kite_ros.model import KiteParams, simulate
from kite_ros.recording import BagWriter
from kite_ros.scenario import (
    CONTROLLER_TOPICS,
    DEFAULT_R_RANGE,
    RATE_HZ,
    SIM_START_S,
    SIMULATOR_TOPICS,
    TF_TOPICS,
    WIND_TOPICS,
    motor_range,
    node_specs,
    parse_args,
    setpoint_and_line,
    summarize,
)
from kite_ros.wind import Ramp

pytestmark = pytest.mark.ros

BIN = Path(sys.executable).parent
DURATION_S = 30.0
TYPESTORE = get_typestore(Stores.ROS2_KILTED)
GUST_START_S = 10.0
PERIOD_S = 1.0 / RATE_HZ
MOTOR_RANGE = motor_range()  # the paper's 38.5°-55°: the law saturates in the gust

ALTITUDE_TOL_M = 0.05
DELTA_TOL_RAMP_DEG = 1.0
# Three seconds after the ramp the motor rests on the 38.5° stop in the bag and in the model
# alike (measured gap 6e-15°); 1e-9° is round-off with room, and still fails a motor that has
# not settled or rests elsewhere.
DELTA_TOL_STEADY_DEG = 1e-9


def gust() -> Ramp:
    """The section-6 gust (config/wind_section6_gust.yaml) moved to GUST_START_S."""
    return Ramp(start=7.0, end=7.5, t_start=GUST_START_S, duration=5.0)


def run_scenario(tmp: Path, *flags: str) -> tuple[subprocess.CompletedProcess[str], Path]:
    bag = tmp / "bag"
    result = subprocess.run(
        [str(BIN / "kite-scenario"), "--duration", str(DURATION_S), "--gust-start",
         str(GUST_START_S), "--output", str(bag), "--log-dir", str(tmp / "log"),
         # One run: the open loop unless told (no --law is the main job, two runs).
         *(() if "--law" in flags or "--no-control" in flags else ("--law", "open_loop")),
         *flags],
        capture_output=True, text=True, timeout=240, cwd=tmp)
    return result, bag


def read_with_rosbags(bag: Path) -> dict[str, list[tuple[float, object]]]:
    """topic -> [(stamp or log time in s since the run's start, message)] via AnyReader."""
    out: dict[str, list[tuple[float, object]]] = {}
    with AnyReader([bag]) as reader:
        for connection, log_ns, raw in reader.messages():
            message = reader.deserialize(raw, connection.msgtype)
            header = getattr(message, "header", None)
            t = (header.stamp.sec + header.stamp.nanosec * 1e-9 - SIM_START_S
                 if header is not None else log_ns * 1e-9)
            out.setdefault(connection.topic, []).append((t, message))
    return out


def mcap_counts(bag: Path) -> tuple[Counter[str], dict[str, str]]:
    """Message counts by topic and schema names, from mcap's reader (CRCs checked)."""
    (storage,) = bag.glob("*.mcap")
    with storage.open("rb") as stream:
        reader = make_reader(stream, validate_crcs=True)
        summary = reader.get_summary()
        assert summary is not None, "the MCAP file has no summary: not finalised"
        counts: Counter[str] = Counter()
        for _schema, channel, _message in reader.iter_messages():
            counts[channel.topic] += 1
        schemas = {channel.topic: summary.schemas[channel.schema_id].name
                   for channel in summary.channels.values()}
    return counts, schemas


def in_send_order(bag: Path, topic: str) -> list[object]:
    """``topic``'s messages in publish-time order, via mcap's reader and rosbags' CDR decoder.

    A sample the transport lost and resent is logged (receive time) after newer ones but keeps
    its send time: a topic without a stamp (/saturated) is only in order by the latter.
    """
    (storage,) = bag.glob("*.mcap")
    with storage.open("rb") as stream:
        sent = [(message.publish_time, message.log_time, schema.name, message.data)
                for schema, _channel, message in make_reader(stream).iter_messages(
                    topics=[topic], log_time_order=True)]
    return [TYPESTORE.deserialize_cdr(data, name) for _, _, name, data in sorted(sent)]


def stamps(messages: list[tuple[float, object]]) -> np.ndarray:
    return np.array([t for t, _ in messages])


def q_altitude(decoded: dict[str, list[tuple[float, object]]], line: float) -> np.ndarray:
    """l·sin Γ of each /joint_states message."""
    return np.array([line * math.sin(m.position[list(m.name).index("line_angle")])
                     for _, m in decoded["/joint_states"]])


def test_summary_reports_q_against_the_setpoint_and_the_centre_of_mass_apart(tmp_path):
    """Q = l·sin Γ from /joint_states against the setpoint, peak and final; /pose is the CoM."""
    from geometry_msgs.msg import PoseStamped
    from rclpy.serialization import serialize_message
    from rclpy.time import Time
    from sensor_msgs.msg import JointState

    line, setpoint, gust_at = 100.0, 95.0, 2.0
    q = [95.0, 95.0, 95.0, 95.4, 94.5, 95.1, 95.05]  # peak error -0.5 m at t = 2 s
    bag = tmp_path / "bag"
    with BagWriter(bag) as writer:
        writer.add_topic("/joint_states", "sensor_msgs/msg/JointState")
        writer.add_topic("/pose", "geometry_msgs/msg/PoseStamped")
        for i, h in enumerate(q):
            stamp = SIM_START_S + 0.5 * i
            states = JointState(name=["line_angle", "pitch", "bridle_angle"],
                                position=[math.asin(h / line), 0.2, math.radians(50.0 - i)])
            pose = PoseStamped()
            states.header.stamp = pose.header.stamp = Time(seconds=stamp).to_msg()
            pose.pose.position.z = h + 0.6 - 0.1 * i
            writer.write("/joint_states", serialize_message(states), 10 + i)
            writer.write("/pose", serialize_message(pose), 10 + i)
    summary = summarize(bag, gust_at, setpoint, line)
    assert summary.q_peak_error == pytest.approx(-0.5, abs=1e-9)
    assert summary.q_peak_time == pytest.approx(2.0)
    assert summary.q_final_error == pytest.approx(0.05, abs=1e-9)
    assert summary.com_before == pytest.approx(94.5 + 0.6 - 0.4)  # t = 2 s, the gust start
    assert summary.com_after == pytest.approx(95.05 + 0.6 - 0.6)
    assert summary.applied_delta == pytest.approx((math.radians(44.0), math.radians(50.0)))
    text = summary.format()
    assert ("height of Q (l·sin Γ, the height the law holds) against the controller's setpoint "
            "95.000 m (no controller ran): peak error -0.500 m at t = 2.00 s, final error "
            "+0.050 m (95.050 m at the end)") in text
    assert "altitude of the centre of mass (not what the law holds): 94.700 m at the gust " \
        "start (t = 2 s), 95.050 m at the end" in text


@pytest.fixture(scope="module")
def controlled(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("scenario")
    started = time.monotonic()
    result, bag = run_scenario(tmp)
    wall = time.monotonic() - started
    assert result.returncode == 0, result.stdout + result.stderr
    return result, bag, wall


def test_every_topic_is_recorded_at_its_rate(controlled):
    _, bag, wall = controlled
    counts, schemas = mcap_counts(bag)
    # The open loop does not move r: no /bridle_length_cmd.
    assert set(counts) == set(SIMULATOR_TOPICS + CONTROLLER_TOPICS + WIND_TOPICS + TF_TOPICS) - {
        "/bridle_length_cmd"}
    assert schemas["/tf"] == "tf2_msgs/msg/TFMessage"
    assert counts["/tf"] == counts["/pose"]
    assert schemas["/pose"] == "geometry_msgs/msg/PoseStamped"
    assert schemas["/bridle_angle_cmd/stamped"] == "sensor_msgs/msg/JointState"
    decoded = read_with_rosbags(bag)
    ticks = round(DURATION_S * RATE_HZ)
    for topic in ("/pose", "/joint_states", "/bridle_angle_cmd/stamped", "/wind", "/wind/true"):
        # In stamp order: a sample the transport dropped under load and the writer resent
        # reaches the recorder after newer ones, and is logged (receive time) after them, as
        # rosbag2 logs it (seen in CI: 8 /pose samples logged after 4 newer ones).
        t = np.sort(stamps(decoded[topic]))
        if topic in WIND_TOPICS:
            # While the clock stands still the wind node repeats its last sample (same stamp).
            t = np.unique(t)
        # One message per lockstep tick, none missing, none twice, up to the last tick: the
        # simulator holds there (end_time_s), however late the orchestrator sees the clock.
        np.testing.assert_allclose(np.diff(t), PERIOD_S, atol=1e-6, err_msg=topic)
        assert t[-1] == pytest.approx(DURATION_S, abs=1e-6), topic
        # Only the wind may reach the recorder late, and why (issue 15 asked): kite-scenario
        # starts the clock once the graph shows the recorder's subscriptions to the wind topics,
        # but a subscription in the graph is not yet a match on the wind node's writer, and
        # samples written before the match are lost (volatile durability). The recorder now
        # subscribes on the graph event, yet a run at load ~3 (CI alongside) still lost the first
        # 0.70 s (14 ticks) of /wind. A tick-exact start needs the wind's samples kept for late
        # readers (transient local with a depth), not done; so the bound is the gust's start,
        # so that nothing the gust changes is lost.
        if topic in WIND_TOPICS:
            assert t[0] <= GUST_START_S - 2.0, topic
            assert counts[topic] >= len(t) >= ticks / 2
        else:
            assert t[0] == pytest.approx(0.0, abs=1e-9), topic
            assert counts[topic] == len(t) == ticks + 1, topic
    for topic in ("/altitude", "/bridle_angle", "/line_angle", "/flight_state"):
        assert counts[topic] == counts["/pose"], topic
    assert counts["/saturated"] == counts["/bridle_angle_cmd"] \
        == counts["/bridle_angle_cmd/stamped"]
    assert abs(counts["/markers"] - counts["/pose"] / 2) <= 2  # 10 Hz of 20
    assert counts["/clock"] >= counts["/pose"]  # a tick per period, repeated while waiting
    print(f"\nscenario wall time {wall:.1f} s for {DURATION_S:g} s simulated; "
          f"bag {sum(p.stat().st_size for p in bag.iterdir()) / 1024:.0f} KiB")


def test_wind_is_the_section6_gust(controlled):
    _, bag, _ = controlled
    decoded = read_with_rosbags(bag)
    t = stamps(decoded["/wind/true"])
    speed = np.array([m.vector.x for _, m in decoded["/wind/true"]])
    np.testing.assert_allclose(speed, gust()(t), atol=1e-12)


def test_controlled_flight_matches_the_model(controlled):
    result, bag, _ = controlled
    kite = KiteParams()
    h0 = default_setpoint(kite)
    schedule = open_loop_schedule(kite, h0, gust(), DURATION_S, MOTOR_RANGE, period=PERIOD_S)
    model = simulate(kite, DURATION_S, schedule, gust(), dt=0.01)
    decoded = read_with_rosbags(bag)
    t = stamps(decoded["/pose"])
    altitude = np.array([m.pose.position.z for _, m in decoded["/pose"]])
    model_altitude = np.interp(t, model.t, model.altitude)
    assert np.max(np.abs(altitude - model_altitude)) < ALTITUDE_TOL_M
    before = altitude[np.searchsorted(t, GUST_START_S)]
    assert before == pytest.approx(model_altitude[np.searchsorted(t, GUST_START_S)], abs=1e-3)
    assert altitude[-1] == pytest.approx(model.altitude[-1], abs=ALTITUDE_TOL_M)

    tj = stamps(decoded["/joint_states"])
    applied = np.array([m.position[list(m.name).index("bridle_angle")]
                        for _, m in decoded["/joint_states"]])
    gap_deg = np.degrees(np.abs(applied - np.interp(tj, model.t, model.delta)))
    assert gap_deg.max() < DELTA_TOL_RAMP_DEG
    settled = tj > GUST_START_S + 5.0 + 3.0
    assert gap_deg[settled].max() < DELTA_TOL_STEADY_DEG
    # The law at the gust's end, 7.5 m/s, wants 37.7°: below the paper's 38.5° stop, so it
    # saturates there, as the paper says it does.
    final = open_loop_delta(kite, h0, 7.5, MOTOR_RANGE)
    assert final.saturated and math.degrees(final.delta_required) < 38.5
    commanded = [m.position[0] for _, m in decoded["/bridle_angle_cmd/stamped"]]
    assert commanded[-1] == pytest.approx(final.delta, abs=1e-9)
    # In send order, the one order in which /saturated (no stamp) pairs with the commands.
    saturated = [m.data for m in in_send_order(bag, "/saturated")]
    command_times = np.array([m.header.stamp.sec + m.header.stamp.nanosec * 1e-9 - SIM_START_S
                              for m in in_send_order(bag, "/bridle_angle_cmd/stamped")])
    first = command_times[saturated.index(True)]
    # It saturates during the rise, where the law's δ crosses 38.5°, and stays so.
    law_at_first = open_loop_delta(kite, h0, float(gust()(first)), MOTOR_RANGE)
    law_before = open_loop_delta(kite, h0, float(gust()(first - PERIOD_S)), MOTOR_RANGE)
    assert law_at_first.saturated and not law_before.saturated
    assert all(saturated[saturated.index(True):])

    # The summary says the same: Q (what the law holds) against the setpoint, then the CoM.
    out = result.stdout
    assert f"bag: {bag}" in out
    setpoint, line = setpoint_and_line()
    assert setpoint == pytest.approx(h0, abs=1e-12) and line == kite.l
    q_error = q_altitude(decoded, line) - h0
    peak = int(np.argmax(np.abs(q_error)))
    assert (f"against the setpoint {h0:.3f} m: peak error {q_error[peak]:+.3f} m at "
            f"t = {tj[peak]:.2f} s, final error {q_error[-1]:+.3f} m") in out
    # Saturated at 38.5° while the law wants 37.7°: Q settles above its setpoint.
    assert 0.0 < q_error[-1] < 0.2
    assert f"centre of mass (not what the law holds): {before:.3f} m at the gust start" in out
    assert f"{altitude[-1]:.3f} m at the end" in out
    assert (f"δ commanded: {math.degrees(min(commanded)):.2f}° .. "
            f"{math.degrees(max(commanded)):.2f}°") in out
    assert (f"saturation: {sum(saturated)} of {len(saturated)} commands saturated "
            f"({sum(saturated) * PERIOD_S:.2f} s at a limit), first at t = {first:.2f} s") in out


def test_without_control_the_kite_climbs_as_the_model(tmp_path):
    result, bag = run_scenario(tmp_path, "--no-control")
    assert result.returncode == 0, result.stdout + result.stderr
    counts, _ = mcap_counts(bag)
    assert not set(CONTROLLER_TOPICS) & set(counts)
    model = simulate(KiteParams(), DURATION_S, math.radians(55.0), gust(), dt=0.01)
    decoded = read_with_rosbags(bag)
    t = stamps(decoded["/pose"])
    altitude = np.array([m.pose.position.z for _, m in decoded["/pose"]])
    np.testing.assert_allclose(altitude, np.interp(t, model.t, model.altitude),
                               atol=ALTITUDE_TOL_M)
    applied = {m.position[2] for _, m in decoded["/joint_states"]}
    assert applied == {math.radians(55.0)}
    # It climbs, towards the paper's "about 96 m" (the run ends before it has settled).
    assert altitude[-1] - altitude[np.searchsorted(t, GUST_START_S)] > 0.3
    q_error = q_altitude(decoded, KiteParams().l) - default_setpoint(KiteParams())
    assert (f"(no controller ran): peak error {q_error[np.argmax(np.abs(q_error))]:+.3f} m") \
        in result.stdout


def test_the_law_flags():
    main_job = parse_args([])
    assert main_job.compare and main_job.law == "open_loop" and main_job.r_range is None
    lqr = parse_args(["--law", "lqr"])
    assert not lqr.compare and lqr.r_range == DEFAULT_R_RANGE == (0.7, 1.3)
    assert parse_args(["--law", "lqr", "--fixed-r"]).r_range is None
    assert parse_args(["--law", "pid", "--r-range", "0.8", "1.2"]).r_range == (0.8, 1.2)
    assert parse_args(["--law", "open_loop"]).r_range is None
    tuned = parse_args(["--law", "pid", "--law-setting", "proportional=0.5",
                        "--law-setting", "integral=0.01"])
    assert tuned.law_settings == ("proportional=0.5", "integral=0.01")
    controller = node_specs(tuned, Path("bag"))["controller"]
    assert controller.params["law_settings"] == "proportional=0.5, integral=0.01"
    assert "law_settings" not in node_specs(lqr, Path("bag"))["controller"].params
    for bad in (["--law", "nope"], ["--law", "no_such_module:Law"], ["--no-control", "--law",
                                                                      "lqr"],
                ["--law", "lqr", "--r-range", "1.1", "1.3"],
                ["--law", "pid", "--law-setting", "proportionl=0.5"],
                ["--law-setting", "proportional=0.5"]):
        with pytest.raises(SystemExit) as exit_info:
            parse_args(bad)
        assert exit_info.value.code == 2


def test_law_lqr_flies_the_gust_as_fly_does_with_r_free(tmp_path):
    result, bag = run_scenario(tmp_path, "--law", "lqr")
    assert result.returncode == 0, result.stdout + result.stderr
    decoded = read_with_rosbags(bag)
    t = stamps(decoded["/joint_states"])
    q = q_altitude(decoded, KiteParams().l)
    held = gust()

    def wind(time_s: float) -> float:  # the wind node's sample of each 20 Hz tick, held
        return held(math.floor(time_s * RATE_HZ + 1e-9) / RATE_HZ)

    pure = fly(KiteParams(), "lqr", wind, DURATION_S, delta_range=MOTOR_RANGE,
               r_range=DEFAULT_R_RANGE, rate_hz=RATE_HZ)
    index = np.round(t / pure.t[1]).astype(int)
    # The same law, motors and samples in lockstep: the same flight to rounding.
    assert np.max(np.abs(q - pure.altitude_q[index])) < 1e-9
    error = q - default_setpoint(KiteParams())
    assert np.max(np.abs(error)) < 0.05 and abs(error[-1]) < 0.01
    assert "law: lqr" in result.stdout and "r applied: " in result.stdout
    assert f"RMS error {np.sqrt(np.mean(error ** 2)):.3f} m" in result.stdout
    assert "/bridle_length_cmd" in mcap_counts(bag)[0]


def test_the_summary_says_the_saturation_without_its_first_time_when_a_flag_is_missing():
    """A bag whose /saturated count differs from its stamped commands' (one lost): the count
    and the time at a limit are said, the first one's time (which needs the pairs) is not."""
    from kite_ros.scenario import ScenarioSummary

    summary = ScenarioSummary(
        bag=Path("bag"), size_bytes=2048, counts={"/bridle_angle_cmd/stamped": 1191,
                                                  "/saturated": 1200},
        t_first=0.0, t_last=60.0, gust_start=10.0, setpoint=94.8, saturated_count=40)
    text = summary.format()
    assert "saturation: 40 of 1200 commands saturated (2.00 s at a limit)\n" in text + "\n"
    assert "first at t" not in text


def test_the_summary_pairs_saturation_flags_with_commands_in_send_order(tmp_path):
    """A pair the transport lost and resent is logged after newer ones (receive time) but keeps
    its send time: the summary pairs /saturated (no stamp) with the stamped commands by the
    latter, so the first saturated command's time is the one sent, not the one logged first."""
    from rclpy.serialization import serialize_message
    from rclpy.time import Time
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Bool

    flags = [False, False, True, True, True]  # sent at ticks 0..4, saturated from t = 1 s
    flags_logged = [0, 2, 3, 1, 4]  # tick 1's flag arrives after tick 3's, its command did not
    bag = tmp_path / "bag"
    with BagWriter(bag) as writer:
        writer.add_topic("/bridle_angle_cmd/stamped", "sensor_msgs/msg/JointState")
        writer.add_topic("/saturated", "std_msgs/msg/Bool")
        for order, tick in enumerate(flags_logged):
            stamp = SIM_START_S + 0.5 * order
            command = JointState(name=["bridle_angle"], position=[0.7])
            command.header.stamp = Time(seconds=stamp).to_msg()
            writer.write("/bridle_angle_cmd/stamped", serialize_message(command),
                         2_000 + 10 * order, 1_000 + 10 * order)
            writer.write("/saturated", serialize_message(Bool(data=flags[tick])),
                         2_001 + 10 * order, 1_001 + 10 * tick)
    summary = summarize(bag, 0.0, 95.0, 100.0)
    assert summary.saturated_count == 3
    assert summary.saturated_first == pytest.approx(1.0)  # in log order: 0.5 s
