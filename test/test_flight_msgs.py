"""kite_ros.nodes.flight_msgs without DDS: one flight snapshot as the simulator's state messages."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from builtin_interfaces.msg import Time
from visualization_msgs.msg import Marker

from kite_ros.actuator import MotorParams
from kite_ros.model import KiteParams, kite_pose, useful_equilibrium
from kite_ros.nodes.flight_msgs import (
    FULL_RATE,
    HAVE_TF,
    STATE_TOPICS,
    TELEMETRY,
    StateMessages,
    state_messages,
)
from kite_ros.simulation import KiteSimulation

KITE = KiteParams()
DELTA = math.radians(55)


def snapshot():
    sim = KiteSimulation(KITE, MotorParams(), 0.01, DELTA, 7.0)
    return sim.snapshot()


def test_every_state_topic_gets_its_type_in_publication_order():
    stamp = Time(sec=12, nanosec=340_000_000)
    messages = state_messages(KITE, snapshot(), stamp, wind_stale=False, markers=True)
    assert list(messages) == list(STATE_TOPICS)
    assert all(isinstance(messages[name], kind) for name, kind in STATE_TOPICS.items())
    assert ("/tf" in messages) == HAVE_TF
    without = state_messages(KITE, snapshot(), stamp, wind_stale=False, markers=False)
    assert "markers" not in without and len(without) == len(messages) - 1


def test_the_equilibrium_as_messages():
    eq = useful_equilibrium(KITE, DELTA, 7.0)
    stamp = Time(sec=3, nanosec=20_000_000)
    m = state_messages(KITE, snapshot(), stamp, wind_stale=True, markers=True)
    p, o = m["pose"].pose.position, m["pose"].pose.orientation
    assert m["pose"].header.frame_id == "world" and m["pose"].header.stamp == stamp
    np.testing.assert_allclose([p.x, p.y, p.z, o.x, o.y, o.z, o.w],
                               kite_pose(KITE, eq.gamma, eq.theta, DELTA), atol=1e-9)
    assert m["line_angle"].data == pytest.approx(eq.gamma, abs=1e-12)
    assert m["altitude"].data == pytest.approx(p.z)
    assert m["bridle_angle"].data == DELTA
    joints = m["joint_states"]
    assert m["bridle_length"].data == KITE.r
    assert list(joints.name) == ["line_angle", "pitch", "bridle_angle", "bridle_length",
                                 "line_length"]
    np.testing.assert_allclose(joints.position, [eq.gamma, eq.theta, DELTA, KITE.r, KITE.l],
                               atol=1e-9)
    assert m["line_length"].data == KITE.l and m["winch_power"].data == 0.0
    state = json.loads(m["flight_state"].data)
    assert state == {"t": 0.0, "stalled": False, "past_zenith": False, "on_ground": False,
                     "line_slack": False, "frozen": None, "wind": 7.0, "wind_stale": True,
                     "command_stale": False, "waiting_for": []}
    plate, line = m["markers"].markers
    assert (plate.type, line.type) == (Marker.CUBE, Marker.LINE_STRIP)
    assert (plate.scale.x, plate.scale.y) == pytest.approx((KITE.c, KITE.A / KITE.c))
    assert (line.points[2].x, line.points[2].z) == pytest.approx((p.x, p.z))


def test_refilled_messages_are_the_fresh_ones_and_telemetry_can_be_left_out():
    sim = KiteSimulation(KITE, MotorParams(), 0.01, DELTA, 7.0)
    reused = StateMessages(KITE)
    for k in range(3):
        sim.advance(5, 7.0 + k)
        snap, stamp = sim.snapshot(), Time(sec=k, nanosec=5)
        fresh = state_messages(KITE, snap, stamp, wind_stale=False, markers=True)
        refilled = reused.fill(snap, stamp, wind_stale=False, markers=True)
        assert list(refilled) == list(fresh)
        for name, message in fresh.items():
            # Field by field (the generated __eq__): their CDR bytes may differ in the
            # alignment padding, which the serializer does not zero (seen once: pose, byte 24).
            assert refilled[name] == message, (k, name)
    lean = reused.fill(snap, stamp, wind_stale=False, markers=False, telemetry=False)
    assert list(lean) == list(FULL_RATE)
    assert list(STATE_TOPICS)[:len(FULL_RATE)] == list(FULL_RATE)
    assert set(TELEMETRY) | set(FULL_RATE) | {"markers"} == set(STATE_TOPICS)
