"""The node suite flying together over real DDS: wind, controller and simulator, in lockstep.

Each node is its own process; the simulator is the clock (sim time, as fast as the lockstep
allows) and waits every 20 ms period for the wind sample of that tick and, with the controller,
for its stamped answer. That makes each run reproducible and lets a test compare it with the
pure model. The section-6 gust starts at 5 s instead of 30 s to keep the runs short.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from geometry_msgs.msg import PoseStamped
from harness import deep_qos
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool, Float64, String

from kite_ros import wind
from kite_ros.control import open_loop_delta
from kite_ros.model import KiteParams, simulate, useful_equilibrium
from kite_ros.nodes.common import topic_qos
from kite_ros.ros_env import config_dir

pytestmark = pytest.mark.ros

STARTUP_S = 15.0
KITE = KiteParams()
START_S = 1.0  # the simulator's sim_start_time_s
PERIOD_S = 0.02
GUST = {"t_start": 5.0, "rate_hz": 50.0, "use_sim_time": True}
RANGE = (math.radians(38.5), math.radians(55.0))
EQ = useful_equilibrium(KITE, math.radians(55), 7.0)
SETPOINT = KITE.l * math.sin(EQ.gamma)
SECTION6_WIND = config_dir() / "wind_section6_gust.yaml"


class Run:
    """Wind node, optional controller, lockstep simulator; the probe records the flight.

    ``real_time_factor``: the simulator's pace (sim s per wall s; 0, as fast as it goes).
    """

    def __init__(self, launch, probe, *, control: bool, wind_params: dict | None = None,
                 wind_file=SECTION6_WIND, setpoint: float | None = None,
                 real_time_factor: float = 0.0):
        self.probe = probe
        # Deep histories: the run outpaces the one-process probe (see harness.deep_qos).
        self.pose = probe.subscribe("/pose", PoseStamped, deep_qos())
        self.joints = probe.subscribe("/joint_states", JointState, deep_qos())
        self.flight = probe.subscribe("/flight_state", String, deep_qos())
        self.saturated = probe.subscribe("/saturated", Bool, deep_qos())
        self.nodes = {}
        lockstep = {"lockstep": True, "lockstep_wind_period_s": PERIOD_S}
        if control:
            self.nodes["controller"] = launch(
                "controller", params={"use_sim_time": True, **lockstep,
                                      "delta_min_deg": 38.5, "delta_max_deg": 55.0,
                                      **({"altitude_setpoint": setpoint} if setpoint else {})})
        self.nodes["simulator"] = launch(
            "simulator", params={"clock_mode": "sim", **lockstep, "lockstep_command": control,
                                 "lockstep_timeout_s": 30.0, "sim_start_time_s": START_S,
                                 # Time for a recorder to subscribe to the wind before the
                                 # first tick: lockstep now flies a wall second in ~6 sim s.
                                 "lockstep_start_delay_s": 3.0,
                                 # 0: as fast as the loop goes; lockstep flies the same at
                                 # any pace.
                                 "real_time_factor": real_time_factor,
                                 "delta_min_deg": 38.5, "delta_max_deg": 55.0})
        for topic in ("/pose", "/joint_states", "/flight_state"):
            assert probe.wait_for_publishers(topic, 1, timeout=STARTUP_S), self.output()
        if control:
            assert probe.wait_for_publishers("/bridle_angle_cmd/stamped", 1, STARTUP_S)
        # The wind last: its first sample (the first tick's, published once) must reach the
        # controller, which is up by now; the simulator's clock starts when it sees the wind
        # (plus lockstep_start_delay_s for the wind's writer to match the others' readers).
        self.nodes["wind"] = launch("wind", params_file=wind_file,
                                    params={**GUST, **(wind_params or {})})

    def output(self) -> str:
        return "\n".join(f"--- {name}\n{node.output()}" for name, node in self.nodes.items())

    def t(self) -> float:
        """Sim time (s since the start of the flight) of the last state received."""
        if not self.pose.messages:
            return -1.0
        stamp = self.pose.messages[-1].header.stamp
        return stamp.sec + stamp.nanosec * 1e-9 - START_S

    def fly_until(self, t: float, timeout: float = 60.0) -> None:
        assert self.probe.spin_until(lambda: self.t() >= t, timeout), \
            f"reached t = {self.t():.2f} s of {t} s\n{self.output()}"

    def series(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Times (s), Q altitude l·sinΓ (m) and δ (rad) of every joint state received."""
        t = np.array([m.header.stamp.sec + m.header.stamp.nanosec * 1e-9 - START_S
                      for m in self.joints.messages])
        gamma = np.array([m.position[0] for m in self.joints.messages])
        delta = np.array([m.position[2] for m in self.joints.messages])
        return t, KITE.l * np.sin(gamma), delta

    def check_clean(self) -> None:
        for name, node in self.nodes.items():
            assert node.returncode is None, f"{name} ended:\n{node.output()}"
            assert "Traceback" not in node.output() and "time-outs" not in node.output()
        states = [json.loads(m.data) for m in self.flight.messages]
        assert states and not any(s["frozen"] or s["stalled"] or s["line_slack"]
                                  for s in states)


def test_steady_wind_holds_the_equilibrium_altitude(launch, probe):
    run = Run(launch, probe, control=True, wind_file=config_dir() / "wind.yaml",
              wind_params={"speed": 7.0})
    run.fly_until(20.0)
    t, q_altitude, delta = run.series()
    assert len(t) > 0.9 * 20.0 / PERIOD_S  # the probe saw (nearly) every period
    np.testing.assert_allclose(q_altitude, SETPOINT, atol=1e-6)
    np.testing.assert_allclose(delta, math.radians(55), atol=1e-9)
    z = np.array([m.pose.position.z for m in run.pose.messages])
    np.testing.assert_allclose(z, EQ.altitude, atol=1e-6)
    run.check_clean()


def test_gust_without_controller_climbs_as_the_pure_model_predicts(launch, probe):
    run = Run(launch, probe, control=False)
    run.fly_until(35.0)
    t, q_altitude, delta = run.series()
    assert np.all(delta == math.radians(55))
    # The pure model with the same profile (the wind node's clock starts with the flight) and δ.
    profile = wind.profile_from_dict({"profile": "ramp", "start": 7.0, "end": 7.5,
                                      "t_start": 5.0, "duration": 5.0})
    pure = simulate(KITE, 35.0, math.radians(55), profile, dt=0.01)
    expected = np.interp(t, pure.t, KITE.l * np.sin(pure.x[:, 0]))
    # The node holds each 50 Hz wind sample for its period; the model sees the ramp itself.
    assert np.max(np.abs(q_altitude - expected)) < 0.01
    climb = q_altitude[t > 15.0].mean() - SETPOINT
    assert climb == pytest.approx(np.mean(expected[t > 15.0]) - SETPOINT, abs=0.005)
    assert climb > 0.9  # the 0.5 m/s gust lifts the uncontrolled kite by about a metre
    run.check_clean()


def test_gust_with_controller_returns_to_the_setpoint(launch, probe):
    run = Run(launch, probe, control=True)
    run.fly_until(45.0)
    t, q_altitude, delta = run.series()
    # δ falls with the gust, to the range's end: the law asks for 37.7° at 7.5 m/s.
    assert np.all(delta[t < 5.0] == math.radians(55))
    assert delta[-1] == pytest.approx(math.radians(38.5), abs=1e-9)
    assert np.all(np.diff(delta) <= 1e-6)
    assert run.saturated.messages[-1].data is True
    # The altitude returns: within the 7 cm the saturation leaves (the 38.5° equilibrium at
    # 7.5 m/s), where the uncontrolled kite is a metre up.
    last = q_altitude[t > 35.0]
    floor = KITE.l * math.sin(useful_equilibrium(KITE, RANGE[0], 7.5).gamma) - SETPOINT
    assert 0.0 < floor < 0.1
    assert np.max(np.abs(last - SETPOINT - floor)) < 0.03
    assert np.max(q_altitude) - SETPOINT < 0.5
    run.check_clean()


def test_setpoint_change_is_followed(launch, probe):
    run = Run(launch, probe, control=True, wind_file=config_dir() / "wind.yaml",
              wind_params={"speed": 7.0})
    setpoint = probe.publisher("/altitude_setpoint", Float64, topic_qos(latched=True))
    assert probe.wait_for_subscribers("/altitude_setpoint", 1, timeout=STARTUP_S)
    run.fly_until(1.0)
    setpoint.publish(Float64(data=94.6))
    assert run.nodes["controller"].wait_for_output(r"altitude setpoint now 94\.6 m")
    changed_at = run.t()
    run.fly_until(changed_at + 35.0)
    t, q_altitude, delta = run.series()
    assert delta[-1] == pytest.approx(open_loop_delta(KITE, 94.6, 7.0, RANGE).delta, abs=1e-9)
    last = q_altitude[t > changed_at + 30.0]
    assert np.max(np.abs(last - 94.6)) < 0.1
    run.check_clean()


def test_a_lockstep_run_is_reproducible(launch, probe):
    runs = []
    for _ in range(2):
        run = Run(launch, probe, control=True, wind_params={"t_start": 1.0})
        run.fly_until(6.0)
        t, q_altitude, _ = run.series()
        runs.append(dict(zip(np.round(t, 6), q_altitude)))
        run.check_clean()
        for name, node in run.nodes.items():
            # stopped mid-stream, under traffic: still a clean exit
            assert node.stop() == 0, f"{name}:\n{node.output()}"
        for inbox in (run.pose, run.joints, run.flight, run.saturated):
            inbox.clear()
    # The probe may miss the first periods of a run (the simulator starts its clock when it
    # sees the wind node and the controller, not the probe); compare the periods both have.
    common = sorted(set(runs[0]) & set(runs[1]))
    assert len(common) > 0.5 * 6.0 / PERIOD_S
    assert max(abs(runs[0][k] - runs[1][k]) for k in common) == 0.0
    assert np.ptp([runs[0][k] for k in common]) > 0.01  # the gust did move the kite
