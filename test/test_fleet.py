"""The fleet: N kites in their namespaces, one simulator and one controller process for all.

- Pure: :class:`kite_ros.fleet.FleetSimulation` (the batch RK4 on arrays) flies each kite bit
  for bit as its own :class:`~kite_ros.simulation.KiteSimulation` (the scalar path) does.
- Over DDS, real processes: ``kite-fleet-simulator`` and ``kite-fleet-controller`` fly 3 kites
  in lockstep, each with its own setpoint and its own seeded turbulence. No cross-talk: each
  namespace carries its own kite's wind (the profile of its seed), and each kite's states and
  commands are, per stamp and with ``==``, those of a single-kite run (``kite-simulator``,
  ``kite-controller``, ``kite-wind``) with that kite's setpoint and seed; the three kites differ.
"""

from __future__ import annotations

import itertools
import math
import re

import harness
import pytest
from geometry_msgs.msg import Vector3Stamped
from sensor_msgs.msg import JointState

from kite_ros import wind
from kite_ros.actuator import MotorParams
from kite_ros.fleet import FleetSimulation, controller_configs, kite_winds, namespaces
from kite_ros.model import KiteParams
from kite_ros.scenario import KEY_TOPICS, node_specs, parse_args
from kite_ros.simulation import KiteSimulation

RATE_HZ = 20.0
DURATION_S = 3.0
TICKS = round(DURATION_S * RATE_HZ) + 1
SETPOINTS = (94.0, 94.5, 95.0)
TURBULENCE = {"profile": "turbulence", "mean": 7.4, "intensity": 0.2, "length_scale": 50.0,
              "seed": 11}
# Paced at real time: lockstep as fast as it goes outruns the probe's reading of 9 topics,
# and the nodes' keep-last writers then drop what it has not taken (the results are the
# same at any pace: lockstep).
LOCKSTEP = {"clock_mode": "sim", "lockstep": True, "publish_rate_hz": RATE_HZ,
            "real_time_factor": 1.0, "end_time_s": DURATION_S, "lockstep_timeout_s": 60.0,
            "lockstep_start_delay_s": 5.0}  # for the probe to match every kite's writers
CONTROLLER = {"use_sim_time": True, "lockstep": True, "rate_hz": RATE_HZ,
              "lockstep_wind_period_s": 1.0 / RATE_HZ}


def test_the_batch_fleet_flies_each_kite_bit_for_bit_as_its_own_simulation():
    params, motor = KiteParams(), MotorParams()

    def kite() -> KiteSimulation:
        return KiteSimulation(params, motor, 0.01, math.radians(55.0), 7.0)

    fleet, alone = FleetSimulation([kite() for _ in range(4)]), [kite() for _ in range(4)]
    for tick in range(1500):
        winds = [7.0 + 0.5 * math.sin(0.004 * tick * (i + 1)) for i in range(4)]
        for i in range(4):
            delta = math.radians(45.0 + 4 * i + 6 * math.sin(0.01 * tick * (i + 1)))
            fleet.kites[i].motor.set_command(delta)
            alone[i].motor.set_command(delta)
            alone[i].advance(2, winds[i])
        fleet.advance(2, winds)
    for mine, theirs in zip(fleet.kites, alone, strict=True):
        assert mine.state == theirs.state
        assert mine.bridle == theirs.bridle
    assert len({k.state for k in fleet.kites}) == 4


def test_a_frozen_kite_stops_alone():
    params, motor = KiteParams(), MotorParams()
    fleet = FleetSimulation([KiteSimulation(params, motor, 0.01, math.radians(55.0), 7.0)
                             for _ in range(2)])
    for _ in range(1000):  # no wind: kite 1 falls to the ground
        fleet.advance(2, [0.0, 7.0])
    assert fleet.kites[0].frozen is not None
    assert fleet.kites[1].frozen is None
    assert fleet.kites[0].t == fleet.kites[1].t == pytest.approx(20.0)


def test_namespaces_seeds_and_setpoints():
    assert namespaces(3) == ["/kite1", "/kite2", "/kite3"]
    with pytest.raises(ValueError, match="kites"):
        namespaces(0)
    profile = wind.profile_from_dict(TURBULENCE)
    shared = kite_winds(profile, 0.1, 4, 3, per_kite=False)
    assert all(p is profile and a.seed == 4 for p, a in shared)
    own = kite_winds(profile, 0.1, 4, 3, per_kite=True)
    assert [(p.seed, a.seed) for p, a in own] == [(11, 4), (12, 5), (13, 6)]  # type: ignore[attr-defined]
    values = {"kite_params_file": "", "law": "open_loop", "rate_hz": 20.0,
              "altitude_setpoint": None, "delta_min_deg": 20.0, "delta_max_deg": 80.0,
              "wind_timeout_s": 1.0, "lockstep": False, "lockstep_wind_period_s": 0.0,
              "kites": 3, "altitude_setpoints": list(SETPOINTS)}
    assert [c.setpoint for c in controller_configs(values)] == list(SETPOINTS)
    with pytest.raises(ValueError, match="one setpoint per kite"):
        controller_configs({**values, "altitude_setpoints": [90.0]})
    with pytest.raises(ValueError, match="altitude_setpoints"):
        controller_configs({**values, "altitude_setpoints": [90.0, 95.0, 1e4]})


def stamp_ns(message) -> int:
    return message.header.stamp.sec * 10**9 + message.header.stamp.nanosec


def by_stamp(inbox) -> dict[int, tuple]:
    """{stamp: the message's numbers}; a repeated stamp must repeat the numbers."""
    out: dict[int, tuple] = {}
    for message in inbox.messages:
        if isinstance(message, Vector3Stamped):
            numbers: tuple = (message.vector.x,)
        else:
            numbers = (tuple(message.name), tuple(message.position), tuple(message.velocity))
        assert out.setdefault(stamp_ns(message), numbers) == numbers
    return out


TOPICS = {"joint_states": JointState, "bridle_angle_cmd/stamped": JointState,
          "wind": Vector3Stamped}


def fly(probe, prefixes, start) -> list[dict[str, dict[int, tuple]]]:
    """Subscribe to each prefix's topics, start the nodes, wait for every tick; by stamp."""
    inboxes = [{name: probe.subscribe(f"{prefix}/{name}", kind, harness.deep_qos())
                for name, kind in TOPICS.items()} for prefix in prefixes]
    nodes = start()
    assert probe.wait_for_publishers(f"{prefixes[-1]}/joint_states", 1, timeout=30)
    def ticks(inbox) -> int:
        return len({stamp_ns(m) for m in inbox.messages})

    done = probe.spin_until(lambda: all(ticks(b[n]) >= TICKS for b in inboxes for n in TOPICS),
                            timeout=120)
    probe.spin_for(0.5)  # nothing more may come: the simulators hold at end_time_s
    outputs = "\n".join(node.output()[-3000:] for node in nodes)
    assert done, ([{n: ticks(b[n]) for n in TOPICS} for b in inboxes], outputs)
    for node in nodes:
        assert node.stop() == 0, node.output()
    return [{name: by_stamp(box) for name, box in b.items()} for b in inboxes]


@pytest.mark.ros
def test_three_kites_in_lockstep_no_cross_talk_each_equals_its_single_kite_run(launch, probe):
    fleet = fly(probe, namespaces(3), lambda: [
        launch("fleet-simulator", params={"kites": 3, **LOCKSTEP, **TURBULENCE,
                                          "wind_per_kite": True}),
        launch("fleet-controller", params={"kites": 3, **CONTROLLER,
                                           "altitude_setpoints": list(SETPOINTS)})])
    for kite in fleet:
        assert all(len(kite[name]) == TICKS for name in TOPICS), {n: len(kite[n]) for n in kite}
    # Each namespace has its own kite's wind: the profile of its seed, at each tick.
    for k, kite in enumerate(fleet):
        profile = wind.profile_from_dict({**TURBULENCE, "seed": TURBULENCE["seed"] + k})
        assert kite["wind"] == {ns: (float(profile((ns - 10**9) * 1e-9)),) for ns in kite["wind"]}
    # Different setpoints and winds: the kites fly differently (so crossed wires would show).
    for name in ("joint_states", "bridle_angle_cmd/stamped", "wind"):
        assert len({tuple(sorted(kite[name].items())) for kite in fleet}) == 3, name
    for k, kite in enumerate(fleet):
        (alone,) = fly(probe, [""], lambda k=k: [
            launch("simulator", params={**LOCKSTEP, "lockstep_wind_period_s": 1.0 / RATE_HZ}),
            launch("controller", params={**CONTROLLER, "altitude_setpoint": SETPOINTS[k]}),
            launch("wind", params={**TURBULENCE, "seed": TURBULENCE["seed"] + k,
                                   "use_sim_time": True, "rate_hz": RATE_HZ})])
        for name in TOPICS:
            assert kite[name] == alone[name], (k + 1, name)


def test_kite_scenario_kites_flags_and_nodes(tmp_path):
    config = parse_args(["--kites", "3", "--law", "lqr", "--turbulence", "0.4"])
    assert (config.kites, config.turbulence, config.r_range, config.topics) == (
        3, 0.4, None, KEY_TOPICS)  # a fleet flies the bridle motor only
    specs = node_specs(config, tmp_path / "bag")
    assert set(specs) == {"recorder", "fleet_simulator", "fleet_controller"}
    simulator = specs["fleet_simulator"].params
    assert (simulator["kites"], simulator["wind_per_kite"], simulator["profile"],
            simulator["intensity"]) == (3, True, "turbulence", 0.4)
    assert specs["fleet_controller"].params["law"] == "lqr"
    assert specs["recorder"].params["topics"] == [
        f"/kite{k}{t}" for k in (1, 2, 3) for t in KEY_TOPICS]
    assert "/kite3/bridle_angle_cmd/stamped" in specs["fleet_controller"].publishes
    one_field = node_specs(parse_args(["--kites", "2"]), tmp_path / "bag")
    assert one_field["fleet_simulator"].params["profile"] == "ramp"
    assert one_field["fleet_simulator"].params["wind_per_kite"] is False
    for bad in (["--kites", "2", "--no-control"], ["--kites", "2", "--composed"],
                ["--turbulence", "0.5"], ["--kites", "0", "--turbulence", "0.5"],
                ["--kites", "2", "--turbulence", "0.5"],  # the open loop: refused
                ["--kites", "2", "--turbulence", "0.5", "--law", "open_loop"],
                ["--kites", "1001"]):
        with pytest.raises(SystemExit):
            parse_args(bad)


@pytest.mark.ros
def test_a_kites_setpoint_topic_sets_its_entry_only(launch, probe):
    from std_msgs.msg import Float64

    from kite_ros.nodes.common import topic_qos

    node = launch("fleet-controller", params={"kites": 2, "altitude_setpoints": [94.0, 95.0]})
    setpoint = probe.publisher("/kite2/altitude_setpoint", Float64, topic_qos(latched=True))
    assert probe.wait_for_subscribers("/kite2/altitude_setpoint", 1, timeout=20), node.output()

    def setpoints() -> list[float]:
        return list(probe.get_parameters("/fleet_controller", ["altitude_setpoints"])
                    ["altitude_setpoints"])

    setpoint.publish(Float64(data=94.5))
    assert probe.spin_until(lambda: setpoints() == [94.0, 94.5], timeout=10), node.output()
    setpoint.publish(Float64(data=math.nan))  # refused, with a logged reason; nothing changes
    node.wait_for_output("/kite2/altitude_setpoint", timeout=10)
    assert setpoints() == [94.0, 94.5]
    (result,) = probe.set_parameters("/fleet_controller", {"altitude_setpoints": [94.0]})
    assert not result.successful and "one setpoint per kite" in result.reason
    assert node.stop() == 0, node.output()


@pytest.mark.ros
def test_on_the_wall_clock_every_kite_flies_and_is_commanded(launch, probe):
    from geometry_msgs.msg import PoseStamped
    from std_msgs.msg import Float64

    poses = [probe.subscribe(f"/kite{k}/pose", PoseStamped) for k in (1, 2)]
    commands = [probe.subscribe(f"/kite{k}/bridle_angle_cmd", Float64) for k in (1, 2)]
    simulator = launch("fleet-simulator", params={"kites": 2, "telemetry_rate_hz": 10.0})
    controller = launch("fleet-controller", params={"kites": 2,
                                                    "altitude_setpoints": [94.0, 95.0]})
    assert probe.wait_for_publishers("/kite2/pose", 1, timeout=20), simulator.output()
    assert probe.spin_until(lambda: all(len(box) >= 20 for box in poses + commands), 60), (
        simulator.output(), controller.output())
    # The same wind, different setpoints: only the second kite's law holds the higher Q.
    first, second = (box.messages[-1].data for box in commands)
    assert first < second
    stamps = [m.header.stamp.sec + m.header.stamp.nanosec * 1e-9 for m in poses[0].messages]
    # At least a period apart: a loaded machine makes the wall clock skip (the Pacer re-anchors
    # on the wall time, and says so).
    assert all(b - a >= 0.02 - 1e-6 for a, b in itertools.pairwise(stamps)), stamps
    assert controller.stop() == 0 and simulator.stop() == 0


@pytest.mark.ros
def test_kite_scenario_flies_a_fleet_and_records_every_kite(tmp_path):
    import subprocess

    result = subprocess.run(
        [str(harness.BIN / "kite-scenario"), "--kites", "2", "--law", "lqr",
         "--turbulence", "0.3", "--duration", "2", "--output", str(tmp_path / "bag"),
         "--log-dir", str(tmp_path / "log")],
        capture_output=True, text=True, timeout=240, cwd=tmp_path)
    assert result.returncode == 0, result.stdout + result.stderr
    ticks = (2 * 20) + 1  # the scenario's 20 Hz tick, the initial state included
    for k in (1, 2):
        for topic in ("joint_states", "pose", "bridle_angle_cmd/stamped"):
            assert re.search(rf"/kite{k}/{topic}\s+{ticks}\b", result.stdout), result.stdout
        assert re.search(rf"  /kite{k}: RMS error \d+\.\d+ m, final error [+-]\d+\.\d+ m, "
                         rf"{ticks} states", result.stdout), result.stdout
