"""The simulator node over real DDS: what it publishes, its clock modes, inputs and flight states.

Each test starts ``kite-simulator`` (and, where needed, ``kite-wind``) as its own process in
this run's private domain and watches it with the in-process probe (see harness.py).
"""

from __future__ import annotations

import json
import math
import re
import signal
import time

import harness
import numpy as np
import pytest
from geometry_msgs.msg import PoseStamped, Vector3Stamped
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64, String
from std_srvs.srv import Trigger
from visualization_msgs.msg import Marker, MarkerArray

from kite_ros.bringup import cpu_seconds
from kite_ros.lockstep import LOCKSTEP_MATCH_WAIT_S
from kite_ros.model import Bridle, KiteParams, kite_pose, line_tension, useful_equilibrium
from kite_ros.model.pose import line_anchor_point
from kite_ros.nodes.common import EXIT_BAD_PARAMETER, topic_qos

pytestmark = pytest.mark.ros

STARTUP_S = 15.0
KITE = KiteParams()
EQ = useful_equilibrium(KITE, math.radians(55), 7.0)
FLOAT_TOPICS = ("line_angle", "altitude", "bridle_angle", "bridle_length", "angle_of_attack",
                "line_tension")
SIM_FAST = {"clock_mode": "sim", "real_time_factor": 10.0}


def stamp_s(message) -> float:
    return message.header.stamp.sec + message.header.stamp.nanosec * 1e-9


OTHER_TOPICS = {"pose": PoseStamped, "joint_states": JointState, "flight_state": String,
                "markers": MarkerArray}


def start(launch, probe, params=None, topics=FLOAT_TOPICS + tuple(OTHER_TOPICS),
          wait=("altitude",), deep=False, **kwargs):
    """Start the simulator with ``topics`` watched; wait until the ``wait`` topics match.

    The probe is one Python process: at a high speed-up it keeps up with a few topics only
    (a slow reader of a keep-last topic loses samples), so fast tests watch few. ``deep``:
    deep histories (:func:`harness.deep_qos`), which the middleware's threads fill, for a
    test that reads every sample after the fact (a CI run at load saw a 0.25 s bridle move
    at 10x go unseen in keep-last 10); a test that waits on the newest sample keeps
    the suite's keep-last 100, or it waits behind the backlog.
    """
    qos = harness.deep_qos() if deep else None
    inboxes = {name: probe.subscribe(f"/{name}", OTHER_TOPICS.get(name, Float64), qos)
               for name in topics}
    node = launch("simulator", params=params, **kwargs)
    for name in wait:
        if not probe.wait_for_publishers(f"/{name}", 1, timeout=STARTUP_S):
            pytest.fail(f"no publisher on /{name} in {STARTUP_S} s:\n{node.output()}")
    return node, inboxes


def flight(inboxes) -> list[dict]:
    return [json.loads(m.data) for m in inboxes["flight_state"].messages]


def last_flight(inboxes) -> dict:
    """The last flight state received, or {} before the first."""
    states = inboxes["flight_state"].messages
    return json.loads(states[-1].data) if states else {}


def assert_all_finite(inboxes) -> None:
    """Nothing published on the watched topics was NaN or infinite."""
    for name in (name for name in FLOAT_TOPICS if name in inboxes):
        values = [m.data for m in inboxes[name].messages]
        assert np.all(np.isfinite(values)), name
    for m in inboxes["pose"].messages if "pose" in inboxes else ():
        p, o = m.pose.position, m.pose.orientation
        assert np.all(np.isfinite([p.x, p.y, p.z, o.x, o.y, o.z, o.w]))
    for m in inboxes["joint_states"].messages if "joint_states" in inboxes else ():
        assert np.all(np.isfinite(list(m.position) + list(m.velocity)))
    for state in flight(inboxes) if "flight_state" in inboxes else ():
        assert math.isfinite(state["t"]) and math.isfinite(state["wind"])


def test_wall_clock_publishes_the_equilibrium_on_every_topic(launch, probe):
    node, inboxes = start(launch, probe, wait=("altitude", "pose", "joint_states",
                                               "flight_state", "markers"))
    probe.spin_for(2.0)
    assert node.returncode is None, node.output()
    poses = inboxes["pose"].messages
    assert len(poses) >= 80
    # Wall time, 50 Hz: stamps 20 ms apart exactly, arrivals at 50 Hz within 10 %.
    stamps = np.array([stamp_s(m) for m in poses])
    assert abs(stamps[-1] - time.time()) < 1.0
    np.testing.assert_allclose(np.diff(stamps), 0.02, atol=1e-6)
    # The arrival rate as the least-squares slope of arrival time against count: a loaded
    # test process that takes a burst late moves the first or last arrival, and the rate from
    # those two alone, by more than 10 % (seen at load 5-6: 56.3 Hz from the end points).
    arrivals = np.array(inboxes["pose"].times)
    period = np.polyfit(np.arange(arrivals.size), arrivals, 1)[0]
    assert 1.0 / period == pytest.approx(50.0, rel=0.1)

    expected = kite_pose(KITE, EQ.gamma, EQ.theta, math.radians(55))
    pose = poses[-1]
    assert pose.header.frame_id == "world"
    p, o = pose.pose.position, pose.pose.orientation
    np.testing.assert_allclose([p.x, p.y, p.z, o.x, o.y, o.z, o.w], expected, atol=1e-9)
    assert inboxes["altitude"].messages[-1].data == pytest.approx(EQ.altitude, abs=1e-9)
    assert inboxes["line_angle"].messages[-1].data == pytest.approx(EQ.gamma, abs=1e-12)
    assert inboxes["bridle_angle"].messages[-1].data == pytest.approx(math.radians(55))
    assert inboxes["angle_of_attack"].messages[-1].data == pytest.approx(EQ.theta, abs=1e-9)
    # The published tension is the model's at the equilibrium (2.3095 N) to the 1e-9 the state
    # is held to, not merely inside a 0–10 N band; its terms of a moving bridle (2ṙφ̇ + rφ̈, zero
    # here) are checked against the sympy derivation in test_dynamics_derivation.py.
    at_rest = Bridle(math.radians(55), KITE.r, 0.0, 0.0, 0.0, 0.0)
    assert inboxes["line_tension"].messages[-1].data == pytest.approx(
        float(line_tension(KITE, tuple(EQ.state), at_rest, 7.0)), abs=1e-9)
    joints = inboxes["joint_states"].messages[-1]
    assert inboxes["bridle_length"].messages[-1].data == KITE.r
    assert list(joints.name) == ["line_angle", "pitch", "bridle_angle", "bridle_length",
                                 "line_length"]
    np.testing.assert_allclose(
        joints.position, [EQ.gamma, EQ.theta, math.radians(55), KITE.r, KITE.l], atol=1e-9)
    np.testing.assert_allclose(joints.velocity, [0, 0, 0, 0, 0], atol=1e-9)
    state = flight(inboxes)[-1]
    assert {k: state[k] for k in ("stalled", "past_zenith", "on_ground", "line_slack",
                                  "frozen", "wind", "wind_stale")} == {
        "stalled": False, "past_zenith": False, "on_ground": False, "line_slack": False,
        "frozen": None, "wind": 7.0, "wind_stale": False}
    # Markers at 10 Hz: the plate at the pose, the line anchor -> Q -> kite.
    markers = inboxes["markers"].messages
    assert 12 <= len(markers) <= 25
    plate, line = markers[-1].markers
    assert (plate.type, line.type) == (Marker.CUBE, Marker.LINE_STRIP)
    assert plate.header.frame_id == line.header.frame_id == "world"
    assert (plate.scale.x, plate.scale.y) == pytest.approx((0.8, 0.6))
    qx, _, qz = line_anchor_point(KITE, EQ.gamma)
    assert [(pt.x, pt.z) for pt in line.points[:2]] == [(0.0, 0.0), pytest.approx((qx, qz))]
    assert line.points[2].z == pytest.approx(plate.pose.position.z)
    assert "tf2_msgs is not installed" in node.output()
    assert probe.node.count_publishers("/clock") == 0


def test_sim_clock_runs_faster_than_real_time_and_holds_the_equilibrium(launch, probe):
    clock = probe.subscribe("/clock", Clock, topic_qos(clock=True))
    node, inboxes = start(launch, probe, params={"clock_mode": "sim", "real_time_factor": 20.0},
                          topics=("altitude", "pose"), wait=("altitude", "clock"), deep=True)
    wall = time.monotonic()
    probe.spin_for(3.0)
    wall = time.monotonic() - wall
    stamps = np.array([stamp_s(m) for m in inboxes["pose"].messages])
    sim_span = stamps[-1] - stamps[0]
    # Paced at 20: never faster. Slower as much as a loaded 2-core machine makes it (idle:
    # 19-20); only "well faster than real time" is asserted, the speed is bench/'s business.
    assert 3.0 < sim_span / wall < 21.0, node.output()
    # In order on the 20 ms grid of the publish period; the probe's deep history keeps what
    # reaches it, but the simulator's keep-last-100 writer may still drop for a starved reader.
    periods = np.diff(stamps) / 0.02
    np.testing.assert_allclose(periods, np.round(periods), atol=1e-6)
    assert np.all(np.round(periods) >= 1) and len(stamps) > 0.8 * (sim_span / 0.02)
    assert stamps[0] >= 1.0  # sim time starts at sim_start_time_s
    ticks = np.array([m.clock.sec + m.clock.nanosec * 1e-9 for m in clock.messages])
    assert len(ticks) > 100
    np.testing.assert_allclose(np.diff(ticks) / 0.02, np.round(np.diff(ticks) / 0.02), atol=1e-6)
    # Steady 7 m/s (the wind_speed parameter, no wind node): the equilibrium holds to 1 µm.
    altitude = np.array([m.data for m in inboxes["altitude"].messages])
    assert np.max(np.abs(altitude - EQ.altitude)) < 1e-6
    assert np.all(np.isfinite(altitude))


def test_sim_clock_paces_at_the_factor_asked(launch, probe):
    """At 3x, a factor this machine sustains, the sim clock runs 3x the wall clock to ±10 %.

    A run that is behind says so ("cannot keep up"); only then may it be slower. The window is
    judged on the stamps the probe received (sim time) against its own steady clock.
    """
    node, inboxes = start(launch, probe, params={"clock_mode": "sim", "real_time_factor": 3.0},
                          topics=("pose",), wait=("pose",))
    # The first tick comes after the clock-owner check (CLOCK_OWNER_WAIT_S), then past start-up.
    assert probe.spin_until(lambda: len(inboxes["pose"]) > 0, STARTUP_S), node.output()
    probe.spin_for(0.5)
    first = (time.monotonic(), stamp_s(inboxes["pose"].messages[-1]))
    probe.spin_for(4.0)
    last = (time.monotonic(), stamp_s(inboxes["pose"].messages[-1]))
    factor = (last[1] - first[1]) / (last[0] - first[0])
    if "cannot keep up" in node.output():
        assert factor < 3.3, node.output()
    else:
        # ±10 %: the two ends are each known to a publish period (20 ms of sim) and to the
        # probe's wake-up; a node pacing at 5x or 2x of 3x is far outside.
        assert factor == pytest.approx(3.0, rel=0.10), node.output()


def last_stamp(inbox) -> float:
    return stamp_s(inbox.messages[-1]) if inbox.messages else -1.0


def hold_at(probe, inboxes, end_s: float) -> float:
    """Set ``end_time_s``; wait until the node holds; the stamp it holds at (s)."""
    (result,) = probe.set_parameters("/simulator", {"end_time_s": end_s})
    assert result.successful, result.reason
    # The last tick at or before the end, on the 20 ms grid from sim_start_time_s (1 s).
    expected = 1.0 + math.floor(end_s / 0.02 + 1e-9) * 0.02
    assert probe.spin_until(lambda: last_stamp(inboxes["pose"]) >= expected - 1e-9, 10.0)
    return expected


def test_end_time_holds_on_the_last_tick_and_raising_it_flies_on(launch, probe):
    node, inboxes = start(launch, probe, params=SIM_FAST, topics=("pose",), wait=("pose",))
    assert probe.spin_until(lambda: inboxes["pose"].messages, STARTUP_S)
    # An end between two ticks, 10 s of sim time (1 s of wall time) ahead, so that the call
    # setting it lands before the run gets there (1.5 s ahead, a loaded run flew past it):
    # the last tick before it is held.
    expected = hold_at(probe, inboxes, last_stamp(inboxes["pose"]) - 1.0 + 10.011)
    node.wait_for_output(r"end_time_s = [\d.]+ s reached", timeout=5.0)
    count, cpu = len(inboxes["pose"].messages), cpu_seconds(node.pid)
    probe.spin_for(1.0)
    assert len(inboxes["pose"].messages) == count  # nothing more while held...
    assert cpu_seconds(node.pid) - cpu < 0.3  # ...and no busy loop
    assert last_stamp(inboxes["pose"]) == pytest.approx(expected, abs=1e-9)
    # Raised: it flies on from the held state, paced without a backlog (no burst, no warning;
    # before the hold a loaded machine may have made it say it cannot keep up).
    logged = len(node.output())
    wall = time.monotonic()
    expected = hold_at(probe, inboxes, expected - 1.0 + 1.0)
    assert time.monotonic() - wall > 0.09  # 1 s of sim time at x10
    stamps = np.array([stamp_s(m) for m in inboxes["pose"].messages])
    assert np.all(np.diff(stamps) > 0) and stamps[-1] == pytest.approx(expected, abs=1e-9)
    raised = node.output()[logged:]
    assert "flying on" in raised and "cannot keep up" not in raised
    # The kite was held, not reset: 7 m/s and 55° all along, still the equilibrium.
    z = [m.pose.position.z for m in inboxes["pose"].messages]
    assert np.max(np.abs(np.array(z) - EQ.altitude)) < 1e-6


def test_end_time_on_the_wall_clock_keeps_stamps_on_wall_time(launch, probe):
    node, inboxes = start(launch, probe, params={"end_time_s": 0.5}, topics=("pose",),
                          wait=("pose",))
    node.wait_for_output(r"end_time_s = 0.5 s reached", timeout=STARTUP_S)
    probe.spin_for(1.5)
    (result,) = probe.set_parameters("/simulator", {"end_time_s": 1.0})
    assert result.successful, result.reason
    resumed = time.time()
    assert probe.spin_until(lambda: inboxes["pose"].messages and
                            last_stamp(inboxes["pose"]) > resumed, 5.0)
    # The stamps skip the hold: they are wall time again, not 1.5 s behind it.
    assert abs(last_stamp(inboxes["pose"]) - time.time()) < 0.3


def test_bridle_command_moves_the_motor_within_its_limits(launch, probe):
    node, inboxes = start(launch, probe, params={**SIM_FAST, "motor_rate_limit_deg_s": 20.0},
                          topics=("bridle_angle", "joint_states"), wait=("bridle_angle",),
                          deep=True)
    command = probe.publisher("/bridle_angle_cmd", Float64)
    assert probe.wait_for_subscribers("/bridle_angle_cmd", 1, timeout=STARTUP_S)
    inboxes["bridle_angle"].clear()
    command.publish(Float64(data=math.radians(45)))
    assert probe.spin_until(
        lambda: inboxes["bridle_angle"].messages and
        abs(inboxes["bridle_angle"].messages[-1].data - math.radians(45)) < 1e-6, 10.0)
    delta = np.array([m.data for m in inboxes["bridle_angle"].messages])
    # Monotonic down to the command but for the servo's overshoot: ζ = 0.9, braking from its
    # rate limit, it passes 45° by 2.22e-6 rad (BridleMotor alone, dt 0.01 s) and returns;
    # the return between two samples is at most that, whatever the sampling phase (1e-6 was
    # below it: 1.57e-6 seen).
    overshoot = 2.3e-6
    assert np.all(np.diff(delta) <= overshoot)
    assert np.min(delta) > math.radians(45) - overshoot
    rates = np.array([m.velocity[2] for m in inboxes["joint_states"].messages])
    assert np.min(rates) == pytest.approx(-math.radians(20), rel=1e-9)  # the rate limit
    assert node.returncode is None
    assert_all_finite(inboxes)


def test_wind_topic_drives_the_kite_and_staleness_is_logged_once(launch, probe):
    wind = probe.publisher("/wind", Vector3Stamped)
    node, inboxes = start(launch, probe, params={**SIM_FAST, "wind_timeout_s": 2.0,
                                                 "stale_wind": "fallback", "wind_speed": 6.0},
                          wait=("flight_state",))
    assert probe.wait_for_subscribers("/wind", 1, timeout=STARTUP_S)
    message = Vector3Stamped()
    message.vector.x = 7.5
    for _ in range(10):
        wind.publish(message)
        probe.spin_for(0.05)
    assert probe.spin_until(lambda: last_flight(inboxes).get("wind") == 7.5, 5.0)
    # No more wind: after 2 s of sim time the fallback (6 m/s) takes over, logged once.
    assert probe.spin_until(lambda: last_flight(inboxes).get("wind_stale"), 10.0)
    assert last_flight(inboxes).get("wind") == 6.0
    probe.spin_for(1.0)
    assert node.output().count("no wind message for 2 s: falling back to wind_speed") == 1
    # One message is fresh for 2 s of sim time, 0.2 s of wall time at 10x: any state flown
    # since may show it (the last one received may already be stale again on a loaded
    # machine, whose test process takes the states in bursts).
    seen = len(inboxes["flight_state"].messages)
    wind.publish(message)
    assert probe.spin_until(
        lambda: any(state.get("wind") == 7.5 for state in flight(inboxes)[seen:]), 5.0)
    assert "wind messages are back" in node.output()
    back = next(state for state in flight(inboxes)[seen:] if state.get("wind") == 7.5)
    assert not back.get("wind_stale")


def test_bad_input_is_dropped_and_logged_and_nothing_nan_is_published(launch, probe):
    node, inboxes = start(launch, probe, params=SIM_FAST, wait=FLOAT_TOPICS + tuple(OTHER_TOPICS))
    wind = probe.publisher("/wind", Vector3Stamped)
    command = probe.publisher("/bridle_angle_cmd", Float64)
    stamped = probe.publisher("/bridle_angle_cmd/stamped", JointState)
    for topic in ("/wind", "/bridle_angle_cmd", "/bridle_angle_cmd/stamped"):
        assert probe.wait_for_subscribers(topic, 1, timeout=STARTUP_S)
    bad_winds = [math.nan, math.inf, -math.inf, 61.0, -0.5]
    bad_deltas = [math.nan, math.inf, math.radians(10), math.radians(85), -1.0]
    for value in bad_winds:
        message = Vector3Stamped()
        message.vector.x = value
        wind.publish(message)
    message = Vector3Stamped()
    message.vector.x, message.vector.z = 7.0, math.nan
    wind.publish(message)
    for value in bad_deltas:
        command.publish(Float64(data=value))
        joint = JointState(name=["bridle_angle"], position=[value])
        stamped.publish(joint)
    stamped.publish(JointState(name=["something_else"], position=[0.9]))
    probe.spin_for(2.0)
    output = node.output()
    assert "dropped a message on wind: vector.x = nan is not finite" in output
    assert "dropped a message on bridle_angle_cmd: data = nan is not finite" in output
    assert "dropped a message on bridle_angle_cmd/stamped: position = nan" in output
    assert node.returncode is None
    # Nothing bad got through: still 7 m/s (the parameter), δ at 55°, the equilibrium.
    assert flight(inboxes)[-1]["wind"] == 7.0
    assert {m.data for m in inboxes["bridle_angle"].messages} == {math.radians(55)}
    altitude = np.array([m.data for m in inboxes["altitude"].messages])
    assert np.max(np.abs(altitude - EQ.altitude)) < 1e-6
    assert_all_finite(inboxes)
    # A good command afterwards is obeyed, the node having survived the bad ones.
    command.publish(Float64(data=math.radians(50)))
    assert probe.spin_until(
        lambda: abs(inboxes["bridle_angle"].messages[-1].data - math.radians(50)) < 1e-6, 10.0)


def test_the_reel_takes_bridle_length_cmd_and_refuses_bad_ones(launch, probe):
    node, inboxes = start(launch, probe, params={**SIM_FAST, "reel_enabled": True},
                          topics=("bridle_length", "joint_states"),
                          wait=("bridle_length", "joint_states"))
    command = probe.publisher("/bridle_length_cmd", Float64)
    stamped = probe.publisher("/bridle_angle_cmd/stamped", JointState)
    for topic in ("/bridle_length_cmd", "/bridle_angle_cmd/stamped"):
        assert probe.wait_for_subscribers(topic, 1, timeout=STARTUP_S)
    for value in (math.nan, -0.5, 0.5, 1.5, math.inf):  # the default range is [0.7, 1.3] m
        command.publish(Float64(data=value))
        stamped.publish(JointState(name=["bridle_angle", "bridle_length"],
                                   position=[math.radians(55), value]))
    probe.spin_for(2.0)
    output = node.output()
    assert "dropped a message on bridle_length_cmd: data = nan is not finite" in output
    assert "dropped a message on bridle_angle_cmd/stamped: bridle_length = nan" in output
    assert {m.data for m in inboxes["bridle_length"].messages} == {KITE.r}
    # A good one is obeyed: the reel runs to it within its speed limit (0.5 m/s) and settles.
    command.publish(Float64(data=1.2))
    assert probe.spin_until(
        lambda: abs(inboxes["bridle_length"].messages[-1].data - 1.2) < 1e-6, 10.0), output
    joints = inboxes["joint_states"].messages[-1]
    assert joints.name[3] == "bridle_length"
    assert joints.position[3] == pytest.approx(1.2, abs=1e-4)  # maybe a period before
    rates = [m.velocity[3] for m in inboxes["joint_states"].messages]
    assert 0.0 < max(rates) <= 0.5 + 1e-9
    # And the stamped joint moves it too.
    stamped.publish(JointState(name=["bridle_angle", "bridle_length"],
                               position=[math.radians(55), 0.9]))
    assert probe.spin_until(
        lambda: abs(inboxes["bridle_length"].messages[-1].data - 0.9) < 1e-6, 10.0)
    assert node.returncode is None


def test_without_the_reel_a_length_command_is_refused(launch, probe):
    node, inboxes = start(launch, probe, params=SIM_FAST, topics=("bridle_length",),
                          wait=("bridle_length",))
    command = probe.publisher("/bridle_length_cmd", Float64)
    assert probe.wait_for_subscribers("/bridle_length_cmd", 1, timeout=STARTUP_S)
    command.publish(Float64(data=1.1))
    probe.spin_for(1.5)
    assert "dropped a message on bridle_length_cmd: the reel is off" in node.output()
    assert {m.data for m in inboxes["bridle_length"].messages} == {KITE.r}


def test_sensor_noise_and_latency_reach_the_sensor_topics_only(launch, probe):
    sigma = 0.01
    node, inboxes = start(launch, probe, params={
        **SIM_FAST, "sensor_noise_line_angle": sigma, "sensor_seed": 5,
        "sensor_latency_s": 0.1}, topics=("line_angle", "joint_states", "pose"),
        wait=("line_angle", "joint_states", "pose"))
    assert probe.spin_until(lambda: len(inboxes["joint_states"]) >= 150, 20.0), node.output()
    joints = {stamp_s(m): m for m in inboxes["joint_states"].messages}
    gamma = np.array([m.position[0] for m in joints.values()])
    # At the equilibrium the latency shows nothing; the noise is there, of its σ, on Γ only.
    assert np.std(gamma - EQ.gamma) == pytest.approx(sigma, rel=0.3)
    theta = np.array([m.position[1] for m in joints.values()])
    assert np.max(np.abs(theta - EQ.theta)) < 1e-9
    lines = np.array([m.data for m in inboxes["line_angle"].messages])
    assert np.std(lines - EQ.gamma) == pytest.approx(sigma, rel=0.3)  # the same sensor
    # The pose stays true.
    expected = kite_pose(KITE, EQ.gamma, EQ.theta, math.radians(55))
    p = inboxes["pose"].messages[-1].pose.position
    np.testing.assert_allclose([p.x, p.y, p.z], expected[:3], atol=1e-9)


@pytest.mark.parametrize(("initial_state", "wind", "event"), [
    ([math.radians(85), 0.3, 0.1, 0.0], 12.0, "past_zenith"),
    ([math.radians(10), 0.0, 0.2, 0.0], 0.0, "on_ground"),
])
def test_terminal_flight_states_freeze_and_are_reported(launch, probe, initial_state, wind,
                                                        event):
    # The one unfrozen state after the reset is followed by frozen ones at 50 a second: a
    # keep-last reader that falls behind loses it (a loaded machine did), a deep one not.
    node, inboxes = start(launch, probe, params={**SIM_FAST, "initial_state": initial_state,
                                                 "wind_speed": wind},
                          topics=("flight_state", "line_angle"),
                          wait=("flight_state", "line_angle"), deep=True)
    assert probe.spin_until(lambda: any(s[event] for s in flight(inboxes)), 15.0), \
        node.output()
    probe.spin_for(0.5)
    states = flight(inboxes)
    first = next(i for i, s in enumerate(states) if s[event])
    assert all(s[event] and s["frozen"] for s in states[first:])
    assert states[-1]["t"] > states[first]["t"]  # time goes on while frozen
    held = {m.data for m in inboxes["line_angle"].messages[-10:]}
    assert len(held) == 1
    gamma = held.pop()
    assert gamma < math.pi / 2 and (event != "past_zenith" or gamma > math.radians(85))
    assert node.output().count("simulation frozen") == 1
    # It says how to fly again (issue 14: it used to say "restart the node").
    assert "(call the ~/reset service to fly again)" in node.output()
    assert "restart" not in node.output()
    # ~/reset flies again from the initial state, the clock running on: the same flight
    # freezes the same way a second time.
    t_frozen = states[-1]["t"]
    response = probe.call(Trigger, "/simulator/reset", Trigger.Request())
    reason = {"past_zenith": "zenith", "on_ground": "ground"}[event]
    assert response.success and f"it was frozen: {reason}" in response.message, \
        response.message
    assert probe.spin_until(lambda: any(not s["frozen"] and s["t"] > t_frozen
                                        for s in flight(inboxes)), 10.0)
    assert probe.spin_until(lambda: node.output().count("simulation frozen") == 2, 15.0)
    assert node.returncode is None
    assert_all_finite(inboxes)


@pytest.mark.parametrize(("params", "name"), [
    ({"physics_dt": 0.03}, "physics_dt"),  # too long for the 25 rad/s servo
    ({"publish_rate_hz": 30.0}, "publish_rate_hz"),  # not a whole number of 10 ms steps
    ({"initial_delta_deg": 10.0}, "initial_delta_deg"),  # outside the motor's range
    ({"initial_delta_deg": 55.0, "wind_speed": 2.0}, "wind_speed"),  # no equilibrium
    ({"clock_mode": "warp"}, "clock_mode"),
    ({"lockstep": True}, "lockstep"),  # needs the sim clock
    ({"kite_params_file": "/nonexistent.yaml"}, "nonexistent"),
    ({"delta_min_deg": 60.0, "delta_max_deg": 50.0}, "delta_min_deg"),
])
def test_bad_parameter_at_startup_exits_with_a_message(launch, params, name):
    node = launch("simulator", params=params)
    assert node.wait(STARTUP_S) == EXIT_BAD_PARAMETER, node.output()
    output = node.output()
    assert "Traceback" not in output
    error_lines = [line for line in output.splitlines() if "[ERROR]" in line]
    assert len(error_lines) == 1 and name in error_lines[0], output


def test_live_parameters_are_validated(launch, probe):
    node, inboxes = start(launch, probe, params=SIM_FAST)
    for values, name in (({"delta_max_deg": 10.0}, "motor"),
                         ({"motor_natural_frequency": 500.0}, "natural_frequency"),
                         ({"stale_wind": "forget"}, "stale_wind")):
        (result,) = probe.set_parameters("/simulator", values)
        assert not result.successful and name in result.reason, result.reason
    (result,) = probe.set_parameters("/simulator", {"physics_dt": 0.005})
    assert not result.successful  # read-only
    (result,) = probe.set_parameters("/simulator", {"delta_max_deg": 50.0})
    assert result.successful, result.reason
    # The new end stop pulls the bridle (at 55°) back into the range.
    assert probe.spin_until(
        lambda: abs(inboxes["bridle_angle"].messages[-1].data - math.radians(50)) < 1e-3, 10.0)
    assert node.returncode is None
    assert_all_finite(inboxes)


@pytest.mark.parametrize("node_name", ["simulator", "controller"])
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=lambda s: s.name)
def test_clean_exit_on_signal(launch, probe, node_name, sig):
    topic = "/altitude" if node_name == "simulator" else "/bridle_angle_cmd"
    probe.subscribe(topic, Float64)
    existing = harness.fastdds_segments()
    node = launch(node_name)
    assert probe.wait_for_publishers(topic, 1, timeout=STARTUP_S), node.output()
    probe.spin_for(0.3)
    segments = node.shm_segments()
    sent = time.monotonic()
    node.send(sig)
    code = node.wait(5.0)
    assert code == 0, node.output()
    assert time.monotonic() - sent < 2.0
    assert node.signals_sent == [sig]
    assert "Traceback" not in node.output()
    # A clean exit removes the node's Fast DDS shared-memory segments (as the wind node test
    # judges them: not those that were there before it, nor those a live process still maps).
    assert segments, "the node mapped no /dev/shm/fastdds_* file"
    left = ({p for p in segments if p.exists()} - existing
            - harness.mapped_by_live_processes())
    assert not left, left


def test_a_lockstep_simulator_left_without_answers_says_what_it_waits_for(launch, probe):
    """A dead controller under a long lockstep_timeout_s: a throttled warning, not silence."""
    probe.publisher("/bridle_angle_cmd/stamped", JointState)  # seen, but it never answers
    node, inboxes = start(launch, probe, params={
        "clock_mode": "sim", "lockstep": True, "lockstep_timeout_s": 3600.0,
        "lockstep_start_delay_s": 0.1}, topics=("flight_state",), wait=("flight_state",))
    waiting = (r"lockstep: waiting \d+\.\d s so far for a bridle_angle_cmd/stamped stamped at "
               r"or after the tick at t = 1\.000 s \(lockstep_timeout_s = 3600 s\)")
    assert probe.spin_until(lambda: re.search(waiting, node.output()), STARTUP_S), \
        node.output()
    assert {state["t"] for state in flight(inboxes)} <= {0.0}  # it flew nothing meanwhile
    # A timeout a person would accept, set live: the tick is flown without its answer, and its
    # state says what it lacked.
    (result,) = probe.set_parameters("/simulator", {"lockstep_timeout_s": 0.5})
    assert result.successful, result.reason
    assert probe.spin_until(lambda: last_flight(inboxes).get("t", 0.0) > 0.0, 10.0), \
        node.output()
    assert last_flight(inboxes)["waiting_for"] == [
        "a bridle_angle_cmd/stamped stamped at or after the tick"]


def test_lockstep_hold_keeps_the_first_tick_until_released_and_says_so(launch, probe):
    """The orchestrator's start gate: held however long, started once set false, both logged."""
    probe.publisher("/bridle_angle_cmd/stamped", JointState)  # seen, but it never answers
    node, inboxes = start(launch, probe, params={
        "clock_mode": "sim", "lockstep": True, "lockstep_hold": True,
        "lockstep_start_delay_s": 0.0, "lockstep_timeout_s": 0.2},
        topics=("flight_state",), wait=("flight_state",))
    assert probe.spin_until(lambda: "lockstep: holding the first tick until lockstep_hold is "
                                    "set false" in node.output(), STARTUP_S), node.output()
    probe.spin_for(1.5)  # the answering publisher is there: without the hold it would start
    assert flight(inboxes) == [] and "starting" not in node.output()
    # Released as kite-scenario releases it: with the subscriptions its graph shows (the probe's).
    results = probe.set_parameters("/simulator", {"lockstep_subscriptions": ["/flight_state=1"],
                                                  "lockstep_hold": False})
    assert all(r.successful for r in results), [r.reason for r in results]
    assert probe.spin_until(lambda: last_flight(inboxes).get("t", 0.0) > 0.0, 10.0), \
        node.output()
    assert "lockstep: the hold is released (lockstep_hold = false)" in node.output()
    assert "lockstep: answering nodes found, starting\n" in node.output() + "\n"


def test_a_release_waits_for_the_subscriptions_an_orchestrator_counted(launch, probe):
    """Subscriptions another graph showed and this node's writers have not matched: waited for.

    Three counted on flight_state where only the probe's exists: the start waits out
    LOCKSTEP_MATCH_WAIT_S and says that 2 were never matched.
    """
    probe.publisher("/bridle_angle_cmd/stamped", JointState)
    node, inboxes = start(launch, probe, params={
        "clock_mode": "sim", "lockstep": True, "lockstep_hold": True,
        "lockstep_start_delay_s": 0.0, "lockstep_timeout_s": 0.2},
        topics=("flight_state",), wait=("flight_state",))
    assert probe.spin_until(lambda: "holding the first tick" in node.output(), STARTUP_S), \
        node.output()
    results = probe.set_parameters("/simulator", {"lockstep_subscriptions": ["/flight_state=3"],
                                                  "lockstep_hold": False})
    assert all(r.successful for r in results), [r.reason for r in results]
    released = time.monotonic()
    assert probe.spin_until(lambda: last_flight(inboxes).get("t", 0.0) > 0.0, 15.0), \
        node.output()
    assert time.monotonic() - released >= LOCKSTEP_MATCH_WAIT_S - 0.5
    said = re.search(r"lockstep: answering nodes found, starting with 2 subscription\(s\) in the "
                     r"graph not matched after (\d+\.\d) s", node.output())
    assert said and float(said[1]) >= LOCKSTEP_MATCH_WAIT_S, node.output()


def test_a_dead_controller_on_the_wall_clock_makes_the_command_stale_then_safe(launch, probe):
    """turtlesim's command timeout: flagged, logged once, the safe δ commanded, then back."""
    cmd = probe.publisher("/bridle_angle_cmd", Float64)
    node, inboxes = start(launch, probe, params={
        "command_timeout_s": 0.5, "stale_command": "safe", "safe_delta_deg": 40.0},
        topics=("flight_state", "bridle_angle"), wait=("flight_state",))
    assert probe.wait_for_subscribers("/bridle_angle_cmd", 1, timeout=STARTUP_S)
    probe.spin_for(0.5)
    assert not last_flight(inboxes)["command_stale"]  # no command yet: the initial one holds
    cmd.publish(Float64(data=math.radians(50.0)))  # then the controller dies
    assert probe.spin_until(lambda: last_flight(inboxes).get("command_stale"), 5.0), \
        node.output()
    assert node.output().count("no bridle command for 0.5 s: going to the safe command") == 1
    assert probe.spin_until(lambda: abs(inboxes["bridle_angle"].messages[-1].data
                                        - math.radians(40.0)) < 1e-6, 5.0)
    cmd.publish(Float64(data=math.radians(50.0)))
    assert probe.spin_until(lambda: not last_flight(inboxes)["command_stale"], 5.0)
    assert "bridle commands are back" in node.output()


def test_a_second_sim_clock_in_the_graph_is_refused(launch, probe):
    """One clock owner per graph: a second sim-mode simulator exits, naming the first."""
    first, _ = start(launch, probe, params={"clock_mode": "sim", "real_time_factor": 1.0},
                     topics=(), wait=("clock",))
    time.sleep(5.5)  # past the first one's own watch (CLOCK_OWNER_WATCH_S): it is the owner
    second = launch("simulator", name="simulator2", params={"clock_mode": "sim"})
    assert second.wait(STARTUP_S) == EXIT_BAD_PARAMETER, second.output()
    # Named once discovery has the first node's name (within the 0.5 s it looks).
    assert re.search(r"/clock already has a publisher \((/simulator|a node not yet named)\): "
                     r"one clock owner per graph", second.output()), second.output()
    assert first.returncode is None and probe.node.count_publishers("/clock") == 1
