"""Replay: the recorded wind of the reference bag, played into a fresh simulator and controller.

``bags/reference/section6_gust`` (see ``bags/README.md``) holds a lockstep run of the section-6
gust. Here the player publishes its ``/wind`` from just before the gust, and a fresh lockstep
simulator (starting its clock at the stamp of the first replayed sample) and controller fly it
again, with the executables and parameters of the recorded run (``kite_ros.scenario``); the
probe collects the commanded and applied δ and the altitude. In lockstep each tick waits for
the wind sample stamped with that tick, and both the controller (answering the tick) and the
simulator (flying the period after it) use that sample even when later ones have come already
(both keep them in a stamp-ordered buffer, :class:`kite_ros.lockstep.TickSamples`), so the run
is driven by the recorded stamps, not by the player's wall-clock timing. The player runs at 3x
the recorded pace (the recording itself ran about 6x real time), ahead of the lockstep pair, so
a node that flew or answered with the latest sample instead of the tick's fails this test
(measured with the simulator of before: 160 periods flown with a later wind, altitude 1.1 m off).

How close, and why: the commanded δ is a pure function of the recorded wind sample (and of the
parameters), so it is reproduced to round-off: bit for bit on the machine that recorded the bag,
within 2e-15 rad on another CPU (numpy and libm take other SIMD paths there). The fresh
simulator starts from the equilibrium at 55°, 7 m/s with the motor at rest, where the recorded
run had been sitting at the law's δ for 7 m/s for 27 s; those differ at most by the law's solver
tolerance, and in practice not at all: measured, the applied δ of the 261 ticks matches bit for
bit on the recording machine (1.3e-15 rad on another), and the altitude too (1.4e-14 m), over
the whole window: each period is flown with the recorded sample of its tick (the test checks
that too, from the wind ``/flight_state`` reports), so the state follows the recorded one.
(When the simulator still flew the latest sample it held, a player ahead of it made it fly later
winds and the altitude departed, by up to 0.18 m.)

Record → play → record giving the same messages is ``test_player_node.py``'s
``test_record_play_record_gives_the_same_messages``.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest
from geometry_msgs.msg import PoseStamped, Vector3Stamped
from harness import deep_qos
from sensor_msgs.msg import JointState
from std_msgs.msg import String

from kite_ros.bag_ros import decode_messages
from kite_ros.recording import BagReader
from kite_ros.scenario import RATE_HZ, ScenarioConfig, node_specs

pytestmark = pytest.mark.ros

REFERENCE = Path(__file__).resolve().parent.parent / "bags" / "reference" / "section6_gust"
REPLAY_FROM_STAMP_S = 28.0  # sim time 27 s of the run, 3 s before the gust
REPLAY_TO_STAMP_S = 41.0  # through the 5 s rise and 6 s of settling
PERIOD_S = 1.0 / RATE_HZ

DEEP = deep_qos()


def stamp_s(message) -> float:
    return message.header.stamp.sec + message.header.stamp.nanosec * 1e-9


def by_stamp(messages) -> dict[int, object]:
    return {round(stamp_s(m) * RATE_HZ): m for m in messages}


def replay_offset_s() -> float:
    """Log time (s from the bag's start) of the recorded wind sample stamped REPLAY_FROM."""
    from rclpy.serialization import deserialize_message

    with BagReader(REFERENCE) as reader:
        for message in reader.messages(["/wind"]):
            sample = deserialize_message(message.data, Vector3Stamped)
            if stamp_s(sample) >= REPLAY_FROM_STAMP_S - 1e-9:
                return (message.log_time_ns - reader.start_time_ns) / 1e9
    raise AssertionError("the reference bag has no wind at the replay start")


# The bag is committed: a checkout without it may skip, CI (CI=true) must not.
@pytest.mark.skipif(not (REFERENCE / "metadata.yaml").is_file() and os.environ.get("CI") != "true",
                    reason="bags/reference/section6_gust is not in this checkout")
def test_replayed_wind_reproduces_the_recorded_bridle_angles(launch, probe):
    commands = probe.subscribe("/bridle_angle_cmd/stamped", JointState, DEEP)
    states = probe.subscribe("/joint_states", JointState, DEEP)
    poses = probe.subscribe("/pose", PoseStamped, DEEP)
    flight = probe.subscribe("/flight_state", String, DEEP)
    # The executables and parameters of the recorded run, the clock starting at the replay.
    specs = node_specs(ScenarioConfig(), Path("unused"))
    for name, extra in (("controller", {}),
                        ("simulator", {"sim_start_time_s": REPLAY_FROM_STAMP_S})):
        spec = specs[name]
        (params_file,) = spec.params_files
        # No recorder here: a simulator told to wait for its acknowledgements never starts.
        params = {key: value for key, value in spec.params.items() if key != "lockstep_recorder"}
        launch(name, params={**params, **extra}, params_file=params_file)
    assert probe.wait_for_publishers("/joint_states", 1, timeout=20)
    assert probe.wait_for_publishers("/bridle_angle_cmd/stamped", 1, timeout=20)
    launch("player", params={"bag": str(REFERENCE), "topics": ["/wind"], "rate": 3.0,
                             "start_offset": replay_offset_s(), "wait_for_subscribers": 2,
                             "delay_s": 1.5})

    def done() -> bool:  # each topic through the window's end (they may arrive in any order)
        return all(inbox.messages and stamp_s(inbox.messages[-1]) >= REPLAY_TO_STAMP_S - 1e-9
                   for inbox in (commands, states, poses)) and bool(flight.messages) and \
            json.loads(flight.messages[-1].data)["t"] >= \
            REPLAY_TO_STAMP_S - REPLAY_FROM_STAMP_S - 1e-9
    assert probe.spin_until(done, timeout=90), f"replayed up to {len(commands)} commands"

    with BagReader(REFERENCE) as reader:
        recorded = {topic: by_stamp([m for _, m in pairs]) for topic, pairs in decode_messages(
            reader, ["/bridle_angle_cmd/stamped", "/joint_states", "/pose", "/wind"]).items()}
    recorded_commands = recorded["/bridle_angle_cmd/stamped"]
    recorded_states = recorded["/joint_states"]
    recorded_poses = recorded["/pose"]
    recorded_wind = {k: m.vector.x for k, m in recorded["/wind"].items()}
    replayed_commands = by_stamp(commands.messages)
    ticks = sorted(k for k in replayed_commands if k <= round(REPLAY_TO_STAMP_S * RATE_HZ))
    # Every tick of the window, once, from the first replayed sample on.
    assert ticks == list(range(round(REPLAY_FROM_STAMP_S * RATE_HZ), ticks[-1] + 1))
    assert len(ticks) >= (REPLAY_TO_STAMP_S - REPLAY_FROM_STAMP_S) * RATE_HZ

    cmd_gap = np.array([replayed_commands[k].position[0] - recorded_commands[k].position[0]
                        for k in ticks])
    replayed_states = by_stamp(states.messages)
    replayed_poses = by_stamp(poses.messages)
    delta_gap = np.array([replayed_states[k].position[2] - recorded_states[k].position[2]
                          for k in ticks])
    altitude_gap = np.array([replayed_poses[k].pose.position.z
                             - recorded_poses[k].pose.position.z for k in ticks])
    # The wind the simulator flew over each period, (k - 1, k], against the sample of tick k - 1.
    flown = {round((REPLAY_FROM_STAMP_S + s["t"]) * RATE_HZ): s["wind"]
             for s in (json.loads(m.data) for m in flight.messages)}
    other_wind = [k for k in ticks[1:] if flown.get(k) != recorded_wind[k - 1]]
    swing = max(recorded_commands[k].position[0] for k in ticks) - \
        min(recorded_commands[k].position[0] for k in ticks)
    print(f"\nreplay of {len(ticks)} ticks: commanded δ max |gap| {np.abs(cmd_gap).max():.3g} "
          f"rad, applied δ {np.abs(delta_gap).max():.3g} rad, altitude "
          f"{np.abs(altitude_gap).max():.3g} m (δ swing {np.degrees(swing):.2f}°); simulator "
          f"flew another wind than the recorded one in {len(other_wind)} periods")
    assert np.degrees(swing) > 15.0  # the window holds the gust's response, saturation too
    assert np.abs(cmd_gap).max() < 1e-12  # round-off; a later wind sample moves δ by > 1e-4
    # Measured on another CPU than the recording's: 1.3e-15 rad and 1.4e-14 m (numpy's and libm's
    # SIMD paths); 1e-9 leaves room for that and still fails a node that flies a later sample.
    assert np.abs(delta_gap).max() < 1e-9
    assert other_wind == [], f"periods flown with another wind than their tick's: {other_wind}"
    assert np.abs(altitude_gap).max() < 1e-9
