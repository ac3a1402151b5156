"""The wind node over real DDS, and the node infrastructure it stands on (kite_ros.nodes.common).

Each test starts ``kite-wind`` as its own process in this run's private domain and watches it
with the in-process probe (see harness.py).
"""

from __future__ import annotations

import math
import signal
import statistics
import sys
import time

import harness
import numpy as np
import pytest
from geometry_msgs.msg import Vector3Stamped
from rosgraph_msgs.msg import Clock

from kite_ros import wind
from kite_ros.nodes import wind as wind_node
from kite_ros.nodes.common import EXIT_BAD_PARAMETER, InputCheck, descriptor, topic_qos
from kite_ros.ros_env import config_dir

STARTUP_S = 15.0  # generous: start-up to first match is 0.4-0.9 s, but the machine is noisy


def _stamp_s(message: Vector3Stamped) -> float:
    return message.header.stamp.sec + message.header.stamp.nanosec * 1e-9


def _start(launch, probe, topics=("/wind",), **kwargs):
    """Start the wind node; subscribe the probe to ``topics`` and wait until they match.

    Deep reader histories: a probe stalled by a loaded machine loses no sample, so rates and
    counts measure the node, not the probe.
    """
    inboxes = [probe.subscribe(topic, Vector3Stamped, harness.deep_qos()) for topic in topics]
    node = launch("wind", **kwargs)
    for topic in topics:
        if not probe.wait_for_publishers(topic, 1, timeout=STARTUP_S):
            pytest.fail(f"no publisher on {topic} in {STARTUP_S} s:\n{node.output()}")
    return node, inboxes


def _collect(probe, inbox, count, timeout=10.0):
    assert probe.spin_until(lambda: len(inbox) >= count, timeout), \
        f"got {len(inbox)} of {count} messages in {timeout} s"
    return inbox.messages


def test_default_is_a_constant_7_m_s_at_20_hz(launch, probe):
    node, (measured, true) = _start(launch, probe, topics=("/wind", "/wind/true"))
    probe.spin_for(2.5)
    assert node.returncode is None
    messages = measured.messages
    assert len(messages) >= 30
    for message in messages + true.messages:
        assert message.header.frame_id == "world"
        assert (message.vector.x, message.vector.y, message.vector.z) == (7.0, 0.0, 0.0)
    stamps = np.array([_stamp_s(m) for m in messages])
    period = np.diff(stamps)
    # The timer's stamps: mean rate within 2 %, and no sample more than a period late.
    rate = (len(stamps) - 1) / (stamps[-1] - stamps[0])
    assert rate == pytest.approx(20.0, rel=0.02)
    assert np.max(period) < 0.1
    # Arrivals over the window: within 10 % of 20 Hz (DDS delivery on a loaded machine).
    received = np.array(measured.times)
    arrival_rate = (len(received) - 1) / (received[-1] - received[0])
    assert arrival_rate == pytest.approx(20.0, rel=0.1)
    assert "publishing Constant(speed=7.0) on /wind at 20 Hz" in node.output()


def test_step_profile_at_the_configured_rate(launch, probe):
    t_step = 3.0
    node, (measured, true) = _start(
        launch, probe, topics=("/wind", "/wind/true"),
        params={"profile": "step", "before": 6.0, "after": 9.0, "t_step": t_step,
                "rate_hz": 40.0, "noise_std": 0.05, "noise_seed": 3})
    # The node takes its time origin just before it logs the start-up line, stamped in the same
    # (system) time as its messages.
    started = float(node.wait_for_output(r"\[INFO\] \[(\d+\.\d+)\] \[wind\]: publishing")[1])
    _collect(probe, true, 1)
    assert probe.spin_until(lambda: true.messages[-1].vector.x == 9.0, timeout=10.0)
    _collect(probe, true, len(true) + 40)
    probe.spin_for(0.1)  # the last /wind samples, sent just after their /wind/true twins
    stamps = np.array([_stamp_s(m) for m in true.messages])
    levels = np.array([m.vector.x for m in true.messages])
    t = stamps - started
    clear = np.abs(t - t_step) > 0.1  # the origin is known to the log line's precision
    np.testing.assert_array_equal(levels[clear], np.where(t[clear] < t_step, 6.0, 9.0))
    assert np.all(np.diff(levels) >= 0.0)  # one step up, no going back
    assert (len(stamps) - 1) / (stamps[-1] - stamps[0]) == pytest.approx(40.0, rel=0.02)
    # The measured topic carries the same samples plus the anemometer's seeded noise, one draw a
    # sample: the k-th reading is truth + σ·z_k with z from the seed. The probe may join after
    # the first samples, so the readings are a contiguous run of that sequence from some k0.
    truth_at = {_stamp_s(m): m.vector.x for m in true.messages}
    pairs = [(truth_at[_stamp_s(m)], m.vector.x) for m in measured.messages
             if _stamp_s(m) in truth_at]
    assert len(pairs) >= 40
    draws = np.random.default_rng(3).standard_normal(len(pairs) + 10_000)
    first_truth, first_reading = pairs[0]
    k0 = int(np.argmin(np.abs(first_truth + 0.05 * draws - first_reading)))
    expected = [truth + 0.05 * z for (truth, _), z in zip(pairs, draws[k0:])]
    assert [reading for _, reading in pairs] == expected


def test_section6_params_file(launch, probe):
    # The shipped file, with the gust brought forward to 0.5 s so the ramp shows in a short run.
    node, (true,) = _start(launch, probe, topics=("/wind/true",),
                           params_file=config_dir() / "wind_section6_gust.yaml",
                           params={"t_start": 0.5, "rate_hz": 50.0})
    node.wait_for_output(r"Ramp\(start=7\.0, end=7\.5, t_start=0\.5, duration=5\.0\)")
    probe.spin_for(2.0)
    samples = [(_stamp_s(m), m.vector.x) for m in true.messages if 7.0 < m.vector.x < 7.5]
    assert len(samples) > 50
    t, speed = np.array(samples).T
    slope = np.polyfit(t, speed, 1)[0]
    assert slope == pytest.approx(0.5 / 5.0, rel=0.01)  # (7.5 − 7.0) m/s over 5 s
    assert np.all(np.diff(speed) > 0)


def test_section6_file_as_shipped(launch, probe):
    node, (true,) = _start(launch, probe, topics=("/wind/true",),
                           params_file=config_dir() / "wind_section6_gust.yaml")
    node.wait_for_output(r"Ramp\(start=7\.0, end=7\.5, t_start=30\.0, duration=5\.0\)")
    assert {m.vector.x for m in _collect(probe, true, 5)} == {7.0}


@pytest.mark.parametrize(("params", "name"), [
    ({"rate_hz": -1.0}, "rate_hz"),
    ({"rate_hz": 0.0}, "rate_hz"),
    ({"speed": math.nan}, "speed"),
    ({"profile": "hurricane"}, "profile"),
    ({"profile": "step", "before": 7.0}, "after"),
    ({"profile": "sinusoid", "mean": 7.0, "amplitude": 9.0, "period": 3.0}, "amplitude"),
    ({"profile": "csv", "csv_path": "/nonexistent/wind.csv"}, "csv"),
    ({"noise_std": math.inf}, "noise_std"),
    ({"speed": 7}, "speed"),  # an integer where a double is declared
])
def test_bad_parameter_at_startup_exits_with_a_message(launch, params, name):
    node = launch("wind", params=params)
    assert node.wait(STARTUP_S) == EXIT_BAD_PARAMETER, node.output()
    output = node.output()
    assert "Traceback" not in output
    error_lines = [line for line in output.splitlines() if "[ERROR]" in line]
    assert len(error_lines) == 1, output
    assert name in error_lines[0]


def test_bad_parameter_in_the_params_file(launch, tmp_path):
    path = tmp_path / "bad.yaml"
    path.write_text("wind:\n  ros__parameters:\n    profile: ramp\n    start: 7.0\n"
                    "    end: 7.5\n    t_start: 30.0\n    duration: -5.0\n")
    node = launch("wind", params_file=path)
    assert node.wait(STARTUP_S) == EXIT_BAD_PARAMETER
    assert "duration" in node.output() and "Traceback" not in node.output()


def test_live_set_parameters(launch, probe):
    node, (true,) = _start(launch, probe, topics=("/wind/true",))
    _collect(probe, true, 2)
    refused = {"rate_hz": -5.0, "speed": math.nan, "profile": "hurricane", "noise_std": -1.0}
    for name, value in refused.items():
        (result,) = probe.set_parameters("/wind", {name: value})
        assert not result.successful, name
        assert name in result.reason, result.reason
    # Switching to a step needs its fields set with it: alone it is refused, naming them.
    (result,) = probe.set_parameters("/wind", {"profile": "step"})
    assert not result.successful and "before" in result.reason
    values = probe.get_parameters("/wind", ["profile", "speed", "rate_hz"])
    assert values == {"profile": "constant", "speed": 7.0, "rate_hz": 20.0}
    with pytest.raises(LookupError):
        probe.get_parameters("/wind", ["before"])  # declared (as a double), still unset
    assert {m.vector.x for m in true.messages} == {7.0}
    assert "refused parameter change" in node.output()

    (result,) = probe.set_parameters("/wind", {"speed": 8.5})
    assert result.successful
    assert probe.spin_until(lambda: true.messages[-1].vector.x == 8.5, timeout=5.0)

    (result,) = probe.set_parameters(
        "/wind", {"profile": "step", "before": 5.0, "after": 6.0, "t_step": 0.0,
                  "rate_hz": 50.0}, atomic=True)
    assert result.successful, result.reason
    assert probe.spin_until(lambda: true.messages[-1].vector.x == 6.0, timeout=5.0)
    true.clear()
    probe.spin_for(1.0)
    stamps = np.array([_stamp_s(m) for m in true.messages])
    assert (len(stamps) - 1) / (stamps[-1] - stamps[0]) == pytest.approx(50.0, rel=0.03)
    assert node.returncode is None


def test_namespace_remap(launch, probe):
    _, (inbox,) = _start(launch, probe, topics=("/kite2/wind",), namespace="/kite2",
                         params={"speed": 6.5})
    assert {m.vector.x for m in _collect(probe, inbox, 3)} == {6.5}
    assert probe.node.count_publishers("/wind") == 0
    (result,) = probe.set_parameters("/kite2/wind", {"speed": 6.0})
    assert result.successful


SIM_PROFILES = [
    {"profile": "step", "before": 7.0, "after": 9.0, "t_step": 2.0},
    {"profile": "turbulence", "mean": 7.0, "intensity": 1.0, "length_scale": 30.0, "seed": 5,
     "duration": 60.0, "f_max": 2.0},
]


@pytest.mark.parametrize("config", SIM_PROFILES, ids=lambda c: c["profile"])
def test_sim_time(launch, probe, config):
    """With use_sim_time the profile runs on /clock: its time is sim time minus start_time."""
    clock = probe.publisher("/clock", Clock, topic_qos(clock=True))
    node, (true,) = _start(launch, probe, topics=("/wind/true",),
                           params={"use_sim_time": True, "rate_hz": 10.0, "start_time": 1000.0,
                                   **config})
    assert probe.wait_for_subscribers("/clock", 1, timeout=STARTUP_S)
    probe.spin_for(0.5)
    assert len(true) == 0  # no clock, no time: nothing published
    sim_ns = 1_000 * 10**9
    deadline = time.monotonic() + 10.0
    while (not true.messages or _stamp_s(true.messages[-1]) < 1_003.5) and \
            time.monotonic() < deadline:
        message = Clock()
        message.clock.sec, message.clock.nanosec = divmod(sim_ns, 10**9)
        clock.publish(message)
        sim_ns += 25_000_000  # 25 ms of sim time per 10 ms: 2.5 times real time
        probe.spin_for(0.01)
    stamps_ns = np.array([m.header.stamp.sec * 10**9 + m.header.stamp.nanosec
                          for m in true.messages])
    assert len(stamps_ns) > 20, node.output()
    assert stamps_ns[0] >= 1_000 * 10**9  # sim time, not wall time
    # The first reading, at start_time, publishes profile time 0; each sample is the profile at
    # its stamp.
    profile = wind.profile_from_dict(config)
    t = (stamps_ns - 1_000 * 10**9) * 1e-9
    speeds = np.array([m.vector.x for m in true.messages])
    np.testing.assert_allclose(speeds, profile(t), rtol=0, atol=1e-9)
    assert np.ptp(speeds) > 0.5
    assert statistics.median(np.diff(t)) == pytest.approx(0.1, abs=0.03)


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=lambda s: s.name)
def test_clean_exit_on_signal(launch, probe, sig):
    existing = harness.fastdds_segments()
    node, (inbox,) = _start(launch, probe)
    _collect(probe, inbox, 2)
    segments = node.shm_segments()
    sent = time.monotonic()
    node.send(sig)
    code = node.wait(5.0)
    elapsed = time.monotonic() - sent
    assert code == 0, node.output()
    assert node.signals_sent == [sig]
    assert elapsed < 2.0
    assert "Traceback" not in node.output()
    # Fast DDS removes the shared-memory segments it created on a clean exit. Those a live
    # process still maps (the probe, sharing ports with the node) are that process's to
    # remove, and those that were there before the node started (left by a node an earlier
    # test killed, whose stale locators the node was told of) were never the node's.
    assert segments, "the node mapped no /dev/shm/fastdds_* file"
    left = ({p for p in segments if p.exists()} - existing
            - harness.mapped_by_live_processes())
    assert not left


def test_stop_escalates_only_when_needed(launch, probe):
    node, _ = _start(launch, probe)
    assert node.stop() == 0, node.output()
    assert node.signals_sent == [signal.SIGINT]
    assert node.stop() == 0  # idempotent


def test_stop_escalates_to_sigterm_and_sigkill(launch, tmp_path):
    # A process deaf to SIGINT (and one deaf to both) is ended by the next signal in line.
    script = ("import signal, sys, time\n"
              "for name in sys.argv[1].split(','):\n"
              "    signal.signal(getattr(signal, name), signal.SIG_IGN)\n"
              "print('ready', flush=True)\n"
              "time.sleep(60)\n")
    for ignored, expected in (("SIGINT", -signal.SIGTERM), ("SIGINT,SIGTERM", -signal.SIGKILL)):
        process = launch("deaf", executable=[sys.executable, "-c", script, ignored])
        process.wait_for_output("ready")
        assert process.stop(timeout=0.5) == expected
        assert process.signals_sent[-1] == -expected


def test_every_profile_field_is_a_parameter_of_the_node():
    """The profile parameters come from the profile dataclasses, none is written by hand."""
    for profile in wind.PROFILES:
        required, optional = wind.profile_fields(profile)
        for name, (kind, meta) in wind_node.profile_field_metadata(profile).items():
            assert name in required + optional
            row = wind_node.PARAMETERS[name]
            assert row.type == kind, name
            assert row.unit == meta["unit"], name
            assert f"{profile}" in row.description and meta["description"] in row.description
            if meta["range"] is not None:
                lo, hi = row.range
                assert lo <= meta["range"][0] and meta["range"][1] <= hi, name
        assert set(required + optional) <= set(wind_node.PARAMETERS)
    # Unset but for the default profile's, so that an optional field takes the profile's default.
    assert wind_node.PARAMETERS["speed"].default == 7.0
    assert wind_node.PARAMETERS["spectrum"].default == wind_node.Parameter.Type.STRING
    assert "turbulence: dryden | von_karman (unset: dryden)" in \
        wind_node.PARAMETERS["spectrum"].description
    assert wind_node.PARAMETERS["duration"].description == (
        "ramp: rise time; gust: length; eog: length T (unset: 10.5); turbulence: synthesis "
        "period (unset: 1800.0)")


def test_a_new_profile_is_one_dataclass(monkeypatch):
    """A profile added to kite_ros.wind alone gets its parameters, with their metadata."""
    from dataclasses import dataclass, field

    @dataclass(frozen=True)
    class Gusty(wind.WindProfile):
        peak: float = field(metadata=wind._meta("peak speed", "m/s", wind.SPEED_RANGE))
        gusts: int = field(default=3, metadata=wind._meta("number of gusts", "", (1, 10)))

    monkeypatch.setitem(wind.PROFILES, "gusty", Gusty)
    table = wind_node.profile_parameters()
    assert table["peak"].unit == "m/s" and table["peak"].range == wind.SPEED_RANGE
    assert table["gusts"].type == wind_node.Parameter.Type.INTEGER
    assert table["gusts"].description == "gusty: number of gusts (unset: 3)"


# Infrastructure -------------------------------------------------------------------------------


def test_descriptor_ranges_and_units():
    double = descriptor("publish rate", "Hz", 0.1, 1000.0)
    assert double.description == "publish rate [Hz]"
    assert (double.floating_point_range[0].from_value,
            double.floating_point_range[0].to_value) == (0.1, 1000.0)
    assert not double.integer_range
    integer = descriptor("seed", "", 0, 10)
    assert integer.description == "seed"
    assert integer.integer_range[0].to_value == 10 and not integer.floating_point_range
    assert not descriptor("name").floating_point_range
    with pytest.raises(ValueError, match="both bounds"):
        descriptor("x", "m", 0.0, None)


def test_topic_qos():
    from rclpy.qos import DurabilityPolicy, ReliabilityPolicy

    data, clock = topic_qos(), topic_qos(clock=True)
    assert (data.reliability, data.depth, data.durability) == (
        ReliabilityPolicy.RELIABLE, 100, DurabilityPolicy.VOLATILE)
    assert (clock.reliability, clock.depth) == (ReliabilityPolicy.BEST_EFFORT, 1)


def test_input_check_refuses_and_throttles(probe):
    check = InputCheck(probe.node, "/wind", {"vector.x": (0.0, 100.0)}, period_s=60.0)
    assert check.accept({"vector.x": 7.0, "vector.y": 0.0})
    assert not check.accept({"vector.x": math.nan})
    assert not check.accept({"vector.x": 7.0, "vector.y": math.inf})
    assert not check.accept({"vector.x": -1.0})
    assert not check.accept({"vector.x": 101.0})
    assert check.accept({"vector.x": 100.0})
    assert check.rejected == 4
    assert check._suppressed == 3  # one warning logged, three held back by the throttle


def test_domain_ids_are_exclusive(ros_session):
    import os

    assert os.environ["ROS_DOMAIN_ID"] == str(ros_session.domain_id)
    assert os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST"
    other, lock = harness.claim_domain_id()
    try:
        assert other != ros_session.domain_id
        assert 1 <= other <= 101
    finally:
        lock.close()
    with pytest.raises(RuntimeError, match="held by another test run"):
        harness.claim_domain_id([ros_session.domain_id])


RAMP = {"profile": "ramp", "start": 7.0, "end": 9.0, "t_start": 0.0, "duration": 2000.0}


def test_a_restarted_wind_node_continues_its_profile(launch, probe):
    """The profile's time is the clock's minus start_time, not the time since the node started.

    Issue 14: a restarted wind node replayed its profile from t = 0. Sim time (default origin:
    the simulator's sim_start_time_s, 1 s) and the wall clock (start_time anchors it).
    """
    profile = wind.profile_from_dict(RAMP)
    anchor = time.time() - 500.0  # the run started 500 s ago
    for restart in range(2):
        node, (true,) = _start(launch, probe, topics=("/wind/true",),
                               params={**RAMP, "start_time": anchor, "rate_hz": 20.0})
        messages = _collect(probe, true, 5)
        node.send(signal.SIGINT)
        assert node.wait(5.0) == 0, node.output()
        t = np.array([_stamp_s(m) for m in messages]) - anchor
        assert np.all(t > 500.0), restart
        np.testing.assert_allclose([m.vector.x for m in messages], profile(t), atol=1e-6)
    clock = probe.publisher("/clock", Clock, topic_qos(clock=True))
    node, (true,) = _start(launch, probe, topics=("/wind/true",),
                           params={**RAMP, "use_sim_time": True})
    assert probe.wait_for_subscribers("/clock", 1, timeout=STARTUP_S)
    sim_ns = 601 * 10**9  # a node started while the run is at profile time 600 s
    deadline = time.monotonic() + 10.0
    while len(true) < 3 and time.monotonic() < deadline:
        message = Clock()
        message.clock.sec, message.clock.nanosec = divmod(sim_ns, 10**9)
        clock.publish(message)
        sim_ns += 25_000_000
        probe.spin_for(0.01)
    assert len(true) >= 3, node.output()
    t = np.array([_stamp_s(m) for m in true.messages]) - 1.0
    assert t[0] >= 600.0
    np.testing.assert_allclose([m.vector.x for m in true.messages], profile(t), atol=1e-9)


def test_sample_ahead_sends_each_ticks_sample_a_tick_early_and_the_same(launch, probe):
    """sample_ahead: at tick k the sample of tick k+1 goes out; by stamp, the samples are the
    ones a node without it sends at their own ticks, noise included, bit for bit."""
    clock = probe.publisher("/clock", Clock, topic_qos(clock=True))
    params = {**RAMP, "use_sim_time": True, "rate_hz": 20.0, "noise_std": 0.3, "noise_seed": 4}
    inboxes = {}
    for name, ahead in (("plain", False), ("ahead", True)):
        inboxes[name] = probe.subscribe(f"/{name}/wind", Vector3Stamped, harness.deep_qos())
        launch("wind", namespace=f"/{name}", params={**params, "sample_ahead": ahead})
        assert probe.wait_for_publishers(f"/{name}/wind", 1, timeout=STARTUP_S)
    assert probe.wait_for_subscribers("/clock", 2, timeout=STARTUP_S)

    def stamps(name):
        return {m.header.stamp.sec * 10**9 + m.header.stamp.nanosec
                for m in inboxes[name].messages}

    ticks = [1_000 * 10**9 + k * 50_000_000 for k in range(20)]
    for k, tick in enumerate(ticks):
        if k > 0:  # the ahead node sent this tick's sample at the tick before
            assert tick in stamps("ahead"), k
        message = Clock()
        message.clock.sec, message.clock.nanosec = divmod(tick, 10**9)
        deadline = time.monotonic() + 20.0
        # Sent again until answered, as the simulator does: /clock is best effort, and a
        # repeated tick moves no timer.
        while not (tick in stamps("plain") and tick + 50_000_000 in stamps("ahead")):
            assert time.monotonic() < deadline, (k, sorted(stamps("plain")))
            clock.publish(message)
            probe.spin_for(0.05)
    by_stamp = {name: {m.header.stamp.sec * 10**9 + m.header.stamp.nanosec: m.vector.x
                       for m in inboxes[name].messages} for name in inboxes}
    assert set(by_stamp["plain"]) == set(ticks)
    assert set(by_stamp["ahead"]) == {*ticks, ticks[-1] + 50_000_000}
    assert all(by_stamp["ahead"][t] == by_stamp["plain"][t] for t in ticks)
    assert len(set(by_stamp["plain"].values())) > 10  # the noise is in it
