"""The controller node over real DDS: the section-6 law, setpoints, stale wind, lockstep answers."""

from __future__ import annotations

import math
import re

import numpy as np
import pytest
from geometry_msgs.msg import Vector3Stamped
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool, Float64

from kite_ros.control import open_loop_delta
from kite_ros.model import KiteParams, useful_equilibrium
from kite_ros.nodes.common import EXIT_BAD_PARAMETER, topic_qos
from kite_ros.ros_env import config_dir

pytestmark = pytest.mark.ros

STARTUP_S = 15.0
KITE = KiteParams()
SECTION6 = {"delta_min_deg": 38.5, "delta_max_deg": 55.0}
RANGE = (math.radians(38.5), math.radians(55.0))
SETPOINT = KITE.l * math.sin(useful_equilibrium(KITE, math.radians(55), 7.0).gamma)


class Rig:
    """The controller under test, with the probe as its anemometer and its listener."""

    def __init__(self, launch, probe, params=None, **kwargs):
        self.probe = probe
        self.cmd = probe.subscribe("/bridle_angle_cmd", Float64)
        self.stamped = probe.subscribe("/bridle_angle_cmd/stamped", JointState)
        self.saturated = probe.subscribe("/saturated", Bool)
        self.node = launch("controller", params=params, **kwargs)
        self.wind = probe.publisher("/wind", Vector3Stamped)
        # Latched, as the controller's subscription: a publisher must be to match it.
        self.setpoint = probe.publisher("/altitude_setpoint", Float64, topic_qos(latched=True))
        for topic in ("/bridle_angle_cmd", "/saturated"):
            assert probe.wait_for_publishers(topic, 1, timeout=STARTUP_S), self.node.output()
        for topic in ("/wind", "/altitude_setpoint"):
            assert probe.wait_for_subscribers(topic, 1, timeout=STARTUP_S), self.node.output()

    def blow(self, speed: float, stamp_ns: int = 0) -> None:
        message = Vector3Stamped()
        message.header.stamp.sec, message.header.stamp.nanosec = divmod(stamp_ns, 10**9)
        message.vector.x = speed
        self.wind.publish(message)

    def settle_on(self, delta: float, timeout: float = 5.0) -> None:
        """Wait for the command to be ``delta`` (rad), then clear the inboxes."""
        assert self.probe.spin_until(
            lambda: self.cmd.messages and abs(self.cmd.messages[-1].data - delta) < 1e-9,
            timeout), (self.cmd.messages[-1:], self.node.output())


def test_the_law_with_the_section6_range(launch, probe):
    rig = Rig(launch, probe, params=SECTION6)
    probe.spin_for(0.5)
    assert len(rig.cmd) == 0  # no wind yet: no command
    assert "no wind message yet: no command yet" in rig.node.output()
    # 7 m/s at the default setpoint (the 55° equilibrium): 55°, not saturated.
    rig.blow(7.0)
    rig.settle_on(math.radians(55))
    assert probe.spin_until(lambda: rig.saturated.messages, 2.0)
    assert rig.saturated.messages[-1].data is False
    # The gust's 7.5 m/s asks for 37.7°: clamped to 38.5°, saturated (the paper's Fig. 12).
    rig.blow(7.5)
    rig.settle_on(math.radians(38.5))
    assert probe.spin_until(lambda: rig.saturated.messages[-1].data is True, 2.0)
    expected = open_loop_delta(KITE, SETPOINT, 7.5, RANGE)
    assert expected.saturated and math.degrees(expected.delta_required) < 38.5
    # In between: exactly the law.
    rig.blow(7.25)
    rig.settle_on(open_loop_delta(KITE, SETPOINT, 7.25, RANGE).delta)
    delta = rig.cmd.messages[-1].data
    assert probe.spin_until(lambda: rig.stamped.messages[-1].position[0] == delta, 2.0)
    assert list(rig.stamped.messages[-1].name) == ["bridle_angle"]
    # The rate: 20 Hz on the wall clock by default.
    rig.cmd.clear()
    probe.spin_for(1.0)
    assert 15 <= len(rig.cmd) <= 25
    assert "holding Q at 95.024 m" in rig.node.output()


def test_a_setpoint_above_the_range_publishes_the_upper_stop_saturated(launch, probe):
    """Issue 15: 0.1 m above the 7 m/s equilibrium of δ = 55° the law needs about 57.4°.

    The upper clamp is exercised with a margin of 2.4°, not a rounding accident at 55°.
    """
    expected = open_loop_delta(KITE, SETPOINT + 0.1, 7.0, RANGE)
    assert expected.saturated and math.degrees(expected.delta_required) > 57.0
    rig = Rig(launch, probe, params={**SECTION6, "altitude_setpoint": SETPOINT + 0.1,
                                     "wind_timeout_s": 0.0})
    rig.blow(7.0)
    rig.settle_on(math.radians(55))
    assert rig.cmd.messages[-1].data == RANGE[1] == expected.delta
    assert probe.spin_until(lambda: rig.saturated.messages, 2.0)
    assert rig.saturated.messages[-1].data is True
    # Back at the 55° equilibrium's own setpoint: 55°, no longer saturated.
    rig.setpoint.publish(Float64(data=SETPOINT))
    assert probe.spin_until(lambda: rig.saturated.messages[-1].data is False, 5.0), \
        rig.node.output()
    assert abs(rig.cmd.messages[-1].data - math.radians(55)) < 1e-9


def setpoint_parameter(probe) -> float:
    return probe.get_parameters("/controller", ["altitude_setpoint"])["altitude_setpoint"]


def test_setpoint_changes_and_unreachable_setpoints_are_refused(launch, probe):
    # The wind never goes stale here: one sample serves the whole test, however slow the machine.
    rig = Rig(launch, probe, params={**SECTION6, "wind_timeout_s": 0.0})
    # Unset, the parameter holds the default the controller computed: param get tells the truth.
    assert setpoint_parameter(probe) == SETPOINT
    rig.blow(7.0)
    rig.settle_on(math.radians(55))
    rig.setpoint.publish(Float64(data=94.3))
    rig.settle_on(open_loop_delta(KITE, 94.3, 7.0, RANGE).delta)
    good = rig.cmd.messages[-1].data
    # One source of truth: the topic's setpoint is the parameter now.
    assert setpoint_parameter(probe) == 94.3
    for bad, reason in ((100.0, "outside"), (150.0, "outside"), (0.0, "outside"),
                        (-5.0, "outside"), (99.9, "no unstalled pitch")):
        probe.spin_for(1.1)  # past the 1 s throttle of the topic's refusals
        rig.setpoint.publish(Float64(data=bad))
        assert probe.spin_until(
            lambda bad=bad: f"refused altitude setpoint {bad:g} m" in rig.node.output(), 5.0)
        assert reason in rig.node.output()
    # A flood of unreachable setpoints is refused throttled, those not shown counted.
    probe.spin_for(1.1)
    for k in range(20):
        rig.setpoint.publish(Float64(data=99.0 + 0.01 * k))
        probe.spin_for(0.02)
    assert rig.node.output().count("refused altitude setpoint 99.") == 1, rig.node.output()
    probe.spin_for(1.1)
    # One at a time: the latched topic keeps only the last sample, so a burst may lose all but
    # it (and the log is throttled: the inf that follows within a second is counted, not shown).
    rig.setpoint.publish(Float64(data=math.nan))
    assert probe.spin_until(
        lambda: "dropped a message on altitude_setpoint: data = nan is not finite"
        in rig.node.output(), 5.0), rig.node.output()
    assert re.search(r"data = nan is not finite \(\d+ more refused since the last warning\)",
                     rig.node.output()), rig.node.output()
    rig.setpoint.publish(Float64(data=math.inf))
    probe.spin_for(0.5)
    assert {m.data for m in rig.cmd.messages[-5:]} == {good}
    assert setpoint_parameter(probe) == 94.3  # a refused setpoint changed neither
    # The parameter sets it too, refused alike when unreachable.
    (result,) = probe.set_parameters("/controller", {"altitude_setpoint": 99.9})
    assert not result.successful and "altitude_setpoint" in result.reason
    (result,) = probe.set_parameters("/controller", {"altitude_setpoint": 94.8})
    assert result.successful, result.reason
    rig.settle_on(open_loop_delta(KITE, 94.8, 7.0, RANGE).delta)
    assert setpoint_parameter(probe) == 94.8
    (result,) = probe.set_parameters("/controller", {"delta_min_deg": 60.0})
    assert not result.successful and "delta_min_deg" in result.reason


def test_a_setpoint_sent_before_the_controller_starts_is_held(launch, probe):
    """The setpoint is latched: a controller that starts after it was sent still gets it."""
    latched = probe.publisher("/altitude_setpoint", Float64, topic_qos(latched=True))
    latched.publish(Float64(data=94.3))
    probe.spin_for(0.2)
    rig = Rig(launch, probe, params=SECTION6)
    assert rig.setpoint is latched
    rig.node.wait_for_output(r"altitude setpoint now 94\.3 m", timeout=STARTUP_S)
    rig.blow(7.0)
    rig.settle_on(open_loop_delta(KITE, 94.3, 7.0, RANGE).delta)
    assert setpoint_parameter(probe) == 94.3


def test_stale_and_bad_wind_hold_the_last_command(launch, probe):
    rig = Rig(launch, probe, params={**SECTION6, "wind_timeout_s": 0.5})
    for bad in (math.nan, math.inf, 61.0, -1.0):
        rig.blow(bad)
    probe.spin_for(0.5)
    assert len(rig.cmd) == 0
    assert "dropped a message on wind: vector.x = nan is not finite" in rig.node.output()
    rig.blow(7.25)
    delta = open_loop_delta(KITE, SETPOINT, 7.25, RANGE).delta
    rig.settle_on(delta)
    # The anemometer goes quiet: the command is held (still published), logged once.
    probe.spin_for(2.0)
    assert {m.data for m in rig.cmd.messages[-20:]} == {delta}
    assert rig.node.output().count("wind older than 0.5 s: holding δ = ") == 1
    rig.blow(7.0)
    rig.settle_on(math.radians(55))
    assert "commanding again" in rig.node.output()
    assert rig.node.returncode is None


def test_lockstep_answers_each_clock_tick_with_its_stamp(launch, probe):
    clock = probe.publisher("/clock", Clock, topic_qos(clock=True))
    rig = Rig(launch, probe, params={**SECTION6, "use_sim_time": True, "lockstep": True,
                                     "lockstep_wind_period_s": 0.05})
    assert probe.wait_for_subscribers("/clock", 1, timeout=STARTUP_S)

    def tick(ns: int) -> None:
        message = Clock()
        message.clock.sec, message.clock.nanosec = divmod(ns, 10**9)
        clock.publish(message)

    def answered(ns: int) -> bool:
        return any(m.header.stamp.sec * 10**9 + m.header.stamp.nanosec == ns
                   for m in rig.stamped.messages)

    def tick_until_answered(ns: int) -> bool:
        # /clock is best effort: a tick may be lost, so it is repeated (as the simulator does
        # while it waits) until the controller has answered it.
        for _ in range(50):
            tick(ns)
            if probe.spin_until(lambda: answered(ns), 0.1):
                return True
        return False

    rig.blow(7.0, stamp_ns=10**9)
    assert tick_until_answered(10**9), rig.node.output()
    # One /clock subscription: the lockstep one also sets the node's sim time (rclpy's time
    # source's is gone), so a tick wakes the node once.
    assert probe.spin_until(lambda: clock.get_subscription_count() == 1, 5.0)
    probe.spin_for(0.5)
    assert clock.get_subscription_count() == 1
    # The next tick is not answered until a wind sample of that tick (stamp > t − 0.05 s) comes.
    for _ in range(5):
        tick(1_050_000_000)
        probe.spin_for(0.1)
    assert not answered(1_050_000_000)
    rig.blow(7.5, stamp_ns=1_050_000_000)
    assert probe.spin_until(lambda: answered(1_050_000_000), 5.0)
    assert rig.stamped.messages[-1].position[0] == pytest.approx(math.radians(38.5))
    # Answers only to ticks, no timer of its own.
    probe.spin_for(0.5)
    stamps = {m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for m in rig.stamped.messages}
    assert stamps == {10**9, 1_050_000_000}
    assert np.all(np.isfinite([m.data for m in rig.cmd.messages]))


def test_lockstep_answers_a_tick_with_that_ticks_wind_sample(launch, probe):
    """Samples ahead of their tick, out of order, or re-sent: each tick gets its own."""
    clock = probe.publisher("/clock", Clock, topic_qos(clock=True))
    rig = Rig(launch, probe, params={**SECTION6, "use_sim_time": True, "lockstep": True,
                                     "lockstep_wind_period_s": 0.02})
    assert probe.wait_for_subscribers("/clock", 1, timeout=STARTUP_S)
    t0 = 1_000_000_000
    tick_ns = [t0 + k * 20_000_000 for k in range(5)]  # 1.00, 1.02, ... 1.08 s
    winds = [7.0, 7.1, 7.2, 7.3, 7.15]
    expected = [open_loop_delta(KITE, SETPOINT, w, RANGE).delta for w in winds]
    assert len(set(expected)) == len(expected)  # each sample gives its own command

    def stamp_ns(m) -> int:
        return m.header.stamp.sec * 10**9 + m.header.stamp.nanosec

    def answers(ns: int) -> list[float]:
        return [m.position[0] for m in rig.stamped.messages if stamp_ns(m) == ns]

    def tick(ns: int) -> None:
        message = Clock()
        message.clock.sec, message.clock.nanosec = divmod(ns, 10**9)
        clock.publish(message)

    def tick_until_answered(ns: int) -> bool:
        for _ in range(50):  # /clock is best effort: repeat the tick, as the simulator does
            tick(ns)
            if probe.spin_until(lambda: answers(ns), 0.1):
                return True
        return False

    # Two samples ahead of the first tick: the tick is not answered with either of them.
    rig.blow(winds[1], stamp_ns=tick_ns[1])
    rig.blow(winds[2], stamp_ns=tick_ns[2])
    for _ in range(5):
        tick(tick_ns[0])
        probe.spin_for(0.1)
    assert answers(tick_ns[0]) == [], rig.node.output()
    assert "no wind sample for the tick at 1.000 s" in rig.node.output()
    # Its own sample comes late: answered from it, not from the newest (7.2 m/s).
    rig.blow(winds[0], stamp_ns=tick_ns[0])
    assert probe.spin_until(lambda: answers(tick_ns[0]), 5.0), rig.node.output()
    assert answers(tick_ns[0])[0] == expected[0] == math.radians(55)
    # The next ticks, with a later sample already in: each from its own.
    for k in (1, 2):
        assert tick_until_answered(tick_ns[k]), rig.node.output()
        assert answers(tick_ns[k])[0] == expected[k]
    # A re-send of tick 2's stamp (here even with another value) is ignored, and so is the
    # tick repeated by a simulator still waiting: it has its answer, one per tick.
    rig.blow(7.4, stamp_ns=tick_ns[2])
    for _ in range(5):
        tick(tick_ns[2])
        probe.spin_for(0.1)
    assert answers(tick_ns[2]) == [expected[2]]
    # Out of order: 1.08 s before 1.06 s; each tick still gets its own.
    rig.blow(winds[4], stamp_ns=tick_ns[4])
    rig.blow(winds[3], stamp_ns=tick_ns[3])
    for k in (3, 4):
        assert tick_until_answered(tick_ns[k]), rig.node.output()
        assert set(answers(tick_ns[k])) == {expected[k]}
    # Every tick was answered once, with its command.
    for ns, delta in zip(tick_ns, expected, strict=True):
        assert answers(ns) == [delta]
    assert {stamp_ns(m) for m in rig.stamped.messages} == set(tick_ns)


@pytest.mark.parametrize(("params", "name"), [
    ({"altitude_setpoint": 120.0}, "altitude_setpoint"),
    ({"delta_min_deg": 60.0, "delta_max_deg": 50.0}, "delta_min_deg"),
    ({"lockstep": True}, "use_sim_time"),
])
def test_bad_parameter_at_startup_exits_with_a_message(launch, params, name):
    node = launch("controller", params=params)
    assert node.wait(STARTUP_S) == EXIT_BAD_PARAMETER, node.output()
    error_lines = [line for line in node.output().splitlines() if "[ERROR]" in line]
    assert len(error_lines) == 1 and name in error_lines[0], node.output()


def test_scenario_file_configures_the_section6_range(launch, probe):
    rig = Rig(launch, probe, params_file=config_dir() / "scenario_section6_gust.yaml",
              params={"lockstep": False, "use_sim_time": False})
    rig.blow(7.5)
    rig.settle_on(math.radians(38.5))
    assert "δ within [38.5°, 55°]" in rig.node.output()
