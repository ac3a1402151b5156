"""The Foxglove bridge over real DDS and a real WebSocket client speaking the Foxglove protocol.

``kite-foxglove`` runs as its own process beside a lockstep suite (test_suite_integration's
``Run``); :class:`FoxgloveClient` is a ``websockets`` client of the ``foxglove.websocket.v1``
subprotocol that subscribes, publishes, gets and sets parameters, calls services and drives
playback, and decodes the CDR it receives with rosbags. Every server listens on a free port
(``port:=0``, read from its log) so parallel runs never meet.
"""

from __future__ import annotations

import importlib.util
import json
import math
import re
import struct
import threading
import time
from pathlib import Path

import harness
import numpy as np
import pytest
import yaml
from harness import deep_qos
from mcap.reader import make_reader
from rosbags.rosbag2 import Reader as RosbagsReader
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from std_msgs.msg import Float64
from test_suite_integration import KITE, STARTUP_S, Run
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import connect

from kite_ros.analysis.cli import main as analyze
from kite_ros.analysis.recorded import read_run
from kite_ros.control import open_loop_delta
from kite_ros.nodes.common import EXIT_BAD_PARAMETER, topic_qos
from kite_ros.nodes.foxglove_bridge import Playback, decode_float64, split_parameter_name
from kite_ros.recording import BagReader, tf
from kite_ros.ros_env import config_dir

TYPESTORE = get_typestore(Stores.ROS2_KILTED)
REPO = Path(__file__).resolve().parent.parent
REFERENCE_BAG = REPO / "bags" / "reference" / "section6_gust"
RANGE = (math.radians(38.5), math.radians(55.0))


def cdr_float64(value: float) -> bytes:
    """std_msgs/msg/Float64 in little-endian CDR."""
    return b"\x00\x01\x00\x00" + struct.pack("<d", value)


class FoxgloveClient:
    """A Foxglove WebSocket client; a thread files everything the server sends."""

    def __init__(self, port: int) -> None:
        self._connection = connect(f"ws://127.0.0.1:{port}", subprotocols=["foxglove.sdk.v1"],
                                   max_size=None, open_timeout=10, proxy=None)
        self.ws = self._connection.__enter__()
        self.lock = threading.RLock()
        self.json: list[dict] = []
        self.data: dict[int, list[tuple[int, bytes]]] = {}  # subscription id -> (ns, payload)
        self.times: list[int] = []
        self.arrivals: dict[int, list[tuple[float, bytes]]] = {}  # wall time of receipt (s)
        self.service_responses: dict[int, bytes] = {}
        self.binary_other: list[bytes] = []
        self.channels: dict[str, dict] = {}
        self.services: dict[str, dict] = {}
        self.closed = False
        self.thread = threading.Thread(target=self._read, daemon=True)
        self.thread.start()

    def _read(self) -> None:
        try:
            for frame in self.ws:
                with self.lock:
                    if isinstance(frame, str):
                        message = json.loads(frame)
                        self.json.append(message)
                        if message["op"] == "advertise":
                            self.channels.update({c["topic"]: c for c in message["channels"]})
                        elif message["op"] == "advertiseServices":
                            self.services.update({s["name"]: s for s in message["services"]})
                    elif frame[0] == 1:
                        sub, ns = struct.unpack_from("<IQ", frame, 1)
                        self.data.setdefault(sub, []).append((ns, bytes(frame[13:])))
                        self.arrivals.setdefault(sub, []).append((time.time(),
                                                                  bytes(frame[13:])))
                    elif frame[0] == 2:
                        self.times.append(struct.unpack_from("<Q", frame, 1)[0])
                    elif frame[0] == 3:
                        _service, call, length = struct.unpack_from("<III", frame, 1)
                        self.service_responses[call] = bytes(frame[13 + length:])
                    else:
                        self.binary_other.append(bytes(frame))
        except ConnectionClosed:
            pass
        self.closed = True

    def wait(self, predicate, timeout: float = 15.0) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            with self.lock:
                if predicate():
                    return True
            time.sleep(0.02)
        return False

    def send(self, message: dict) -> None:
        self.ws.send(json.dumps(message))

    def subscribe(self, topics: list[str]) -> dict[str, int]:
        """Subscribe to ``topics`` once advertised; their subscription ids."""
        assert self.wait(lambda: all(t in self.channels for t in topics)), \
            f"not advertised: {set(topics) - set(self.channels)}"
        ids = {topic: i for i, topic in enumerate(topics)}
        self.send({"op": "subscribe", "subscriptions": [
            {"id": i, "channelId": self.channels[t]["id"]} for t, i in ids.items()]})
        return ids

    def decoded(self, sub: int, type_name: str) -> list:
        with self.lock:
            return [TYPESTORE.deserialize_cdr(raw, type_name) for _, raw in self.data.get(sub, [])]

    def ops(self, op: str) -> list[dict]:
        with self.lock:
            return [m for m in self.json if m["op"] == op]

    def parameters(self, request_id: str, timeout: float = 15.0) -> dict:
        assert self.wait(lambda: any(m.get("id") == request_id
                                     for m in self.json if m["op"] == "parameterValues"),
                         timeout), f"no parameterValues for {request_id}"
        reply = next(m for m in self.ops("parameterValues") if m.get("id") == request_id)
        return {p["name"]: p.get("value") for p in reply["parameters"]}

    def call(self, service: str, call_id: int, payload: bytes) -> bytes:
        assert self.wait(lambda: service in self.services), f"{service} not advertised"
        header = struct.pack("<BIII", 2, self.services[service]["id"], call_id, 3) + b"cdr"
        self.ws.send(header + payload)
        assert self.wait(lambda: call_id in self.service_responses), f"{service}: no answer"
        return self.service_responses[call_id]

    def playback(self, play: bool, speed: float = 1.0, seek_ns: int | None = None,
                 request_id: str = "r") -> None:
        self.ws.send(struct.pack("<BBfBQI", 3, 0 if play else 1, speed, seek_ns is not None,
                                 seek_ns or 0, len(request_id)) + request_id.encode())

    def close(self) -> None:
        self._connection.__exit__(None, None, None)
        self.thread.join(timeout=5)


def start_bridge(launch, **params):
    node = launch("foxglove", params={"port": 0, "discovery_period_s": 0.1, **params})
    port = int(node.wait_for_output(r"server on ws://127\.0\.0\.1:(\d+)", timeout=STARTUP_S)[1])
    return node, port


def assert_subsequence(part: list, whole: list) -> None:
    """``part`` is a contiguous run of ``whole``, and long enough to mean something."""
    assert len(part) >= 20, len(part)
    assert any(whole[i:i + len(part)] == part for i in range(len(whole) - len(part) + 1)), \
        (len(part), len(whole), sorted(set(part) - set(whole))[:5], part[:3], whole[:3])


# --- pure pieces ------------------------------------------------------------------------------

def test_float64_decoding_refuses_what_is_not_one():
    assert decode_float64("cdr", cdr_float64(94.6)) == 94.6
    assert decode_float64("cdr", b"\x00\x00\x00\x00" + struct.pack(">d", 2.5)) == 2.5
    assert decode_float64("json", b'{"data": 3}') == 3.0
    assert math.isnan(decode_float64("cdr", cdr_float64(math.nan)))  # the range check refuses
    for encoding, data in [("cdr", b"\x00\x01\x00"), ("cdr", cdr_float64(1.0) + b"\x00"),
                           ("cdr", b"\x07\x01\x00\x00" + bytes(8)), ("json", b"{"),
                           ("json", b'{"data": "x"}'), ("json", b'{"data": true}'),
                           ("json", b"[1]"), ("json", b"\xff")]:
        assert decode_float64(encoding, data) is None, (encoding, data)


def test_parameter_names_are_node_dot_name():
    assert split_parameter_name("/simulator.wind_speed") == ("/simulator", "wind_speed")
    assert split_parameter_name("/kite2/controller.a.b") == ("/kite2/controller", "a.b")
    for bad in ("simulator.x", "/simulator", "/simulator.", ""):
        assert split_parameter_name(bad) is None


def test_playback_plays_pauses_seeks_and_scales():
    times = [0, 10, 20, 30, 40]
    playback = Playback(times)
    assert list(playback.due(0.0)) == []  # paused at the start
    playback.command(True, 1.0, None, now_s=100.0)
    assert list(playback.due(100.0)) == [0]
    assert list(playback.due(100.0 + 25e-9)) == [1, 2]
    playback.command(False, 1.0, None, now_s=100.0 + 26e-9)
    assert list(playback.due(200.0)) == []  # paused: time stands
    assert playback.command(True, 2.0, 30, now_s=300.0)  # seek to 30 at 2x
    assert playback.current_ns == 30 and list(playback.due(300.0)) == [3]
    assert list(playback.due(300.0 + 5e-9)) == [4]  # 5 ns of wall time is 10 ns of bag
    assert playback.status().name == "Ended" and not playback.playing
    playback.command(True, math.nan, 0, now_s=400.0)  # a NaN speed keeps the last speed
    assert playback.speed == 2.0 and playback.index == 0


def test_bad_parameters_are_refused_at_start_up(launch, tmp_path):
    first, port = start_bridge(launch)
    taken = launch("foxglove", params={"port": port})
    assert taken.wait(15) == EXIT_BAD_PARAMETER, taken.output()
    assert f"cannot serve on 127.0.0.1:{port}" in taken.output()
    (tmp_path / "broken").mkdir()
    (tmp_path / "broken" / "metadata.yaml").write_text("not: [a bag")
    for params, message in [({"bag": str(tmp_path / "nowhere")}, "does not exist"),
                            ({"bag": str(tmp_path / "broken")}, "bag: "),
                            ({"delta_min_deg": 60.0, "delta_max_deg": 50.0}, "must be below")]:
        node = launch("foxglove", params={"port": 0, **params})
        assert node.wait(15) == EXIT_BAD_PARAMETER, node.output()
        assert message in node.output() and "Traceback" not in node.output()
    assert first.returncode is None  # the server that holds the port is unharmed


# --- the bridge over DDS ------------------------------------------------------------------------

def test_live_run_is_forwarded_as_the_probe_receives_it(launch, probe):
    bridge, port = start_bridge(launch, use_sim_time=True)
    client = FoxgloveClient(port)
    try:
        info = client.ops("serverInfo") or (client.wait(lambda: client.ops("serverInfo"))
                                            and client.ops("serverInfo"))
        assert {"clientPublish", "parameters", "services", "time"} <= \
            set(info[0]["capabilities"])
        altitude = probe.subscribe("/altitude", Float64, deep_qos())
        # The gust at 5 s moves the altitude. Paced at real time, as a user watches a run
        # live: faster, the bridge (one Python process sharing 2 cores with four others)
        # fell behind and the client missed poses (a gap in 364 of 599 at lockstep's 12-14x,
        # in 366 of 491 at 2x on a loaded machine, in clean-clone CI runs); the recorder is
        # the lossless path.
        run = Run(launch, probe, control=True, real_time_factor=1.0)
        subs = client.subscribe(["/pose", "/altitude", "/foxglove/transforms"])
        assert client.channels["/pose"]["schemaName"] == "geometry_msgs/msg/PoseStamped"
        assert client.channels["/pose"]["encoding"] == "cdr"
        assert client.channels["/pose"]["schemaEncoding"] == "ros2msg"
        run.fly_until(8.0)
        poses = client.decoded(subs["/pose"], "geometry_msgs/msg/PoseStamped")
        heights = [m.data for m in client.decoded(subs["/altitude"], "std_msgs/msg/Float64")]
        probe.spin_for(1.0)  # the probe then has everything the client had (and more)

        def key(m):
            p, q = m.pose.position, m.pose.orientation
            return (m.header.stamp.sec, m.header.stamp.nanosec, m.header.frame_id,
                    p.x, p.y, p.z, q.x, q.y, q.z, q.w)

        assert_subsequence([key(m) for m in poses], [key(m) for m in run.pose.messages])
        assert_subsequence(heights, [m.data for m in altitude.messages])
        assert max(heights) - min(heights) > 0.01  # the gust: a sequence that can misalign
        # Sim time: the server time follows /clock and the log times are on it.
        with client.lock:
            stamps = [ns for ns, _ in client.data[subs["/pose"]]]
            times = list(client.times)
        assert len(times) > 100 and times == sorted(times)
        assert abs(stamps[-1] - times[-1]) < 0.1e9
        assert times[-1] - times[0] > 4e9  # seconds of sim time, not of wall time
        # The frames: the kite where /pose puts it, the anchor at the origin.
        with client.lock:
            n_transforms = len(client.data.get(subs["/foxglove/transforms"], []))
        assert n_transforms >= len(poses) - 5
        assert client.channels["/foxglove/transforms"]["schemaName"] == \
            "foxglove.FrameTransforms"
        run.check_clean()
        assert bridge.returncode is None and "Traceback" not in bridge.output()
    finally:
        client.close()


def test_client_commands_parameters_and_reset(launch, probe):
    run = Run(launch, probe, control=True, wind_file=config_dir() / "wind.yaml",
              wind_params={"speed": 7.0})
    bridge, port = start_bridge(launch, use_sim_time=True, delta_min_deg=38.5,
                                delta_max_deg=55.0)
    client = FoxgloveClient(port)
    try:
        assert client.wait(lambda: "/simulator/reset" in client.services), bridge.output()
        client.send({"op": "advertise", "channels": [
            {"id": 7, "topic": "/altitude_setpoint", "encoding": "cdr",
             "schemaName": "std_msgs/msg/Float64"},
            {"id": 8, "topic": "/not_a_command", "encoding": "cdr",
             "schemaName": "std_msgs/msg/Float64"},
            {"id": 9, "topic": "/bridle_angle_cmd", "encoding": "json",
             "schemaName": "std_msgs/msg/Float64"}]})
        assert probe.wait_for_subscribers("/altitude_setpoint", 1, timeout=STARTUP_S)
        bridge.wait_for_output(r"client \d+ publishes /altitude_setpoint")
        bridge.wait_for_output(r"refused client \d+ channel 8: topic /not_a_command")
        run.fly_until(1.0)
        # Bad input first: NaN, out of range, malformed, an unknown and a refused channel.
        for channel, payload in [(7, cdr_float64(math.nan)), (7, cdr_float64(150.0)),
                                 (7, b"\x00\x01"), (42, cdr_float64(94.0)),
                                 (8, cdr_float64(94.0)), (9, b'{"data": 3.0}')]:
            client.ws.send(struct.pack("<BI", 1, channel) + payload)
            probe.spin_for(1.1)  # the refusals are logged at most once a second
        bridge.wait_for_output(r"altitude_setpoint \(client\): data = nan is not finite")
        bridge.wait_for_output(r"altitude_setpoint \(client\): data = 150 is outside")
        bridge.wait_for_output(r"does not decode as std_msgs/msg/Float64")
        bridge.wait_for_output(r"unknown channel: 42")  # the SDK refuses it itself
        bridge.wait_for_output(r"channel 8, which it did not advertise \(or which was refused")
        bridge.wait_for_output(r"bridle_angle_cmd \(client\): data = 3 is outside")
        # Then a good setpoint: the controller takes it and the kite goes there.
        client.ws.send(struct.pack("<BI", 1, 7) + cdr_float64(94.6))
        run.nodes["controller"].wait_for_output(r"altitude setpoint now 94\.6 m")
        probe.spin_for(1.0)  # the probe reads up to now: run.t() is after the change
        changed_at = run.t()

        # Parameters through the nodes' services: read, set, and a refusal.
        client.send({"op": "getParameters", "id": "g1",
                     "parameterNames": ["/controller.delta_max_deg", "/simulator.physics_dt"]})
        assert client.parameters("g1") == {"/controller.delta_max_deg": 55.0,
                                           "/simulator.physics_dt": 0.01}
        client.send({"op": "subscribeParameterUpdates",
                     "parameterNames": ["/controller.wind_timeout_s"]})
        client.send({"op": "setParameters", "id": "s1", "parameters": [
            {"name": "/controller.wind_timeout_s", "value": 2}]})
        assert client.parameters("s1") == {"/controller.wind_timeout_s": 2.0}
        # The change also comes as an update, from /parameter_events.
        assert client.wait(lambda: any(
            m.get("id") is None and {"name": "/controller.wind_timeout_s", "value": 2.0,
                                     "type": "float64"} in m["parameters"]
            for m in client.json if m["op"] == "parameterValues")), client.ops("parameterValues")
        assert probe.get_parameters("/controller", ["wind_timeout_s"]) == \
            {"wind_timeout_s": 2.0}
        client.send({"op": "setParameters", "id": "s2", "parameters": [
            {"name": "/controller.delta_min_deg", "value": 60.0, "type": "float64"}]})
        assert client.parameters("s2") == {"/controller.delta_min_deg": 38.5}
        assert client.wait(lambda: any("refused delta_min_deg" in m["message"]
                                       for m in client.json if m["op"] == "status")), (
            client.ops("status"), bridge.output())
        client.send({"op": "getParameters", "id": "all", "parameterNames": []})
        everything = client.parameters("all")
        assert everything.get("/simulator.lockstep") is True, sorted(everything)
        assert "/wind.profile" in everything

        run.fly_until(changed_at + 35.0)
        t, q_altitude, delta = run.series()
        assert delta[-1] == pytest.approx(open_loop_delta(KITE, 94.6, 7.0, RANGE).delta,
                                          abs=1e-9)
        assert np.max(np.abs(q_altitude[t > changed_at + 30.0] - 94.6)) < 0.1

        # The simulator's reset, called through the bridge with a CDR Trigger request.
        # From the schemas the server advertised (rosbags' store has no std_srvs).
        store, names = get_typestore(Stores.ROS2_KILTED), {}
        for part in ("request", "response"):
            schema = client.services["/simulator/reset"][part]
            types = get_types_from_msg(schema["schema"], schema["schemaName"])
            store.register(types)
            names[part] = next(iter(types))  # rosbags files it as std_srvs/srv/msg/...
        request = store.serialize_cdr(store.types[names["request"]](), names["request"])
        answer = store.deserialize_cdr(client.call("/simulator/reset", 1, bytes(request)),
                                       names["response"])
        assert answer.success, answer.message
        run.nodes["simulator"].wait_for_output(r"reset")
        run.check_clean()
        assert "dropped a message on altitude_setpoint" not in \
            run.nodes["controller"].output()  # nothing bad was forwarded
        assert bridge.returncode is None and "Traceback" not in bridge.output()
        assert not client.closed  # bad input did not cost the client its connection
    finally:
        client.close()


def test_a_bag_is_served_with_playback_control(launch):
    with BagReader(REFERENCE_BAG) as reader:
        start, end = reader.start_time_ns, reader.end_time_ns
        poses = [m for m in reader.messages(["/pose"])]
    bridge, port = start_bridge(launch, bag=str(REFERENCE_BAG))
    client = FoxgloveClient(port)
    try:
        assert client.wait(lambda: client.ops("serverInfo"))
        info = client.ops("serverInfo")[0]
        assert "playbackControl" in info["capabilities"], info
        subs = client.subscribe(["/pose", "/wind"])
        time.sleep(0.5)
        assert not client.data.get(subs["/pose"])  # paused until the client plays
        middle = start + (end - start) // 2
        client.playback(True, speed=4.0, seek_ns=middle, request_id="seek")
        assert client.wait(lambda: len(client.data.get(subs["/pose"], [])) >= 50), \
            bridge.output()
        client.playback(False, speed=4.0, request_id="pause")
        bridge.wait_for_output(r"playback: paused")
        time.sleep(0.3)
        with client.lock:
            got = list(client.data[subs["/pose"]])
        time.sleep(0.5)
        with client.lock:
            assert len(client.data[subs["/pose"]]) == len(got)  # paused: nothing more
        # Played from the seek point on, bytes and log times as recorded.
        first = next(i for i, m in enumerate(poses) if m.log_time_ns >= middle)
        expected = [(m.log_time_ns, m.data) for m in poses[first:first + len(got)]]
        assert got == expected
        assert client.times and min(client.times) >= middle - 1
        assert re.search(r"playback: playing at 10\.\d+ s, speed 4, seek", bridge.output())
        assert bridge.returncode is None and "Traceback" not in bridge.output()
    finally:
        client.close()


# --- a recorded run: /tf in the bag, and the layout's message paths -----------------------------

@pytest.fixture(scope="module")
def recorded_run(tmp_path_factory, ros_session):
    """A bag of the whole suite in lockstep (every topic) with a setpoint published mid-run."""
    logs = tmp_path_factory.mktemp("recorded_run")
    launcher, probe = harness.Launcher(logs, ros_session), harness.Probe("kite_probe_rec")
    bag = logs / "bag"
    try:
        recorder = launcher("recorder", params={"output": str(bag), "discovery_period_s": 0.1,
                                                "use_sim_time": True})
        recorder.wait_for_output("recording to", timeout=STARTUP_S)
        run = Run(launcher, probe, control=True)  # the section-6 gust at 5 s
        setpoint = probe.publisher("/altitude_setpoint", Float64, topic_qos(latched=True))
        assert probe.wait_for_subscribers("/altitude_setpoint", 2, timeout=STARTUP_S)
        run.fly_until(2.0)
        setpoint.publish(Float64(data=95.7))
        run.fly_until(14.0)  # the law saturates at 38.5° during the ramp (5-10 s)
        run.check_clean()
        poses = list(run.pose.messages)
        for node in run.nodes.values():
            node.stop()
        assert recorder.stop() == 0, recorder.output()
        assert "bag finalised" in recorder.output()
    finally:
        launcher.stop_all()
        probe.close()
    return bag, poses


def test_the_bag_has_tf_world_to_kite_at_each_pose(recorded_run):
    bag, _ = recorded_run
    with RosbagsReader(bag) as reader:
        topics = {c.topic: c for c in reader.connections}
        assert topics["/tf"].msgtype == "tf2_msgs/msg/TFMessage"
        pose_conn, tf_conn = topics["/pose"], topics["/tf"]
        poses, tfs = [], []
        for connection, log_ns, raw in reader.messages([pose_conn, tf_conn]):
            message = TYPESTORE.deserialize_cdr(raw, connection.msgtype)
            (poses if connection is pose_conn else tfs).append((log_ns, message))
    assert len(poses) > 200 and len(tfs) == len(poses)
    for (pose_ns, pose), (tf_ns, tf_message) in zip(poses, tfs, strict=True):
        (transform,) = tf_message.transforms
        assert tf_ns == pose_ns
        assert (transform.header.frame_id, transform.child_frame_id) == ("world", "kite")
        assert transform.header.stamp == pose.header.stamp
        t, p = transform.transform.translation, pose.pose.position
        assert (t.x, t.y, t.z) == (p.x, p.y, p.z)
        r, q = transform.transform.rotation, pose.pose.orientation
        assert (r.x, r.y, r.z, r.w) == (q.x, q.y, q.z, q.w)
    # mcap's own reader: the schema rosbag2 would store, decoded from its text alone.
    with open(next(bag.glob("*.mcap")), "rb") as stream:
        reader = make_reader(stream)
        schema, channel, message = next(reader.iter_messages(topics=["/tf"]))
    assert (schema.name, schema.encoding, channel.message_encoding) == \
        ("tf2_msgs/msg/TFMessage", "ros2msg", "cdr")
    store = get_typestore(Stores.EMPTY)
    store.register(get_types_from_msg(schema.data.decode(), schema.name))
    decoded = store.deserialize_cdr(message.data, schema.name)
    assert decoded.transforms[0].child_frame_id == "kite"
    assert metadata_hash(bag, "/tf") == tf.tf_type_hash()


def metadata_hash(bag, topic):
    info = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    return next(t["topic_metadata"]["type_description_hash"]
                for t in info["topics_with_message_count"] if t["topic_metadata"]["name"] == topic)


def test_tf_from_pose_refuses_bytes_that_are_not_a_pose():
    with pytest.raises(Exception):  # noqa: B017 - rosbags raises several kinds
        tf.tf_from_pose(b"\x00\x01\x00\x00\x01")


LAYOUT = REPO / "config" / "foxglove" / "kite.json"


def load_generator():
    spec = importlib.util.spec_from_file_location("make_layout", LAYOUT.with_name(
        "make_layout.py"))
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def layout_paths(node, found=None):
    """Every message path of a layout: plot and state series, raw-message and 3D topics."""
    found = [] if found is None else found
    if isinstance(node, dict):
        for key, value in node.items():
            if key in ("value", "topicPath") and isinstance(value, str):
                found.append(value)
            elif key == "topics" and isinstance(value, dict):
                found.extend(value)
            else:
                layout_paths(value, found)
    elif isinstance(node, list):
        for item in node:
            layout_paths(item, found)
    return found


def check_path(path, schemas, store, script_outputs):
    """None if ``path`` names a topic of the bag (or a script) and fields of its type."""
    topic = max((t for t in [*schemas, *script_outputs] if path == t or path.startswith(t + ".")),
                key=len, default=None)
    if topic is None:
        return f"{path}: no such topic"
    rest = path[len(topic) + 1:]
    if topic in script_outputs:
        fields = script_outputs[topic]
        return None if not rest or rest in fields else f"{path}: the script has no {rest}"
    type_name = schemas[topic]
    for segment in filter(None, rest.split(".")):
        match = re.fullmatch(r"(\w+)((?:\[\d+\])*)", segment)
        if match is None:
            return f"{path}: {segment!r} is not a field name"
        fields = dict(store.fielddefs[type_name][1])
        if match[1] not in fields:
            return f"{path}: {type_name} has no field {match[1]}"
        kind, detail = fields[match[1]]
        if match[2]:
            if kind not in (3, 4):  # Nodetype.ARRAY, Nodetype.SEQUENCE
                return f"{path}: {match[1]} is not an array"
            kind, detail = detail[0]
        if kind == 2:  # Nodetype.NAME: a message type
            type_name = detail
        elif segment != rest.split(".")[-1]:
            return f"{path}: {match[1]} has no fields"
    return None


def test_the_shipped_layout_is_generated_and_every_path_is_in_a_recorded_run(recorded_run):
    generator = load_generator()
    assert LAYOUT.read_text(encoding="utf-8") == generator.text(), \
        "config/foxglove/kite.json is stale: run config/foxglove/make_layout.py"
    layout = json.loads(LAYOUT.read_text(encoding="utf-8"))
    bag, _ = recorded_run
    store = get_typestore(Stores.EMPTY)
    with RosbagsReader(bag) as reader:
        schemas = {c.topic: c.msgtype for c in reader.connections}
        for connection in reader.connections:
            store.register(get_types_from_msg(connection.msgdef.data, connection.msgtype))
    scripts = {s["name"]: s["sourceCode"] for s in layout["userScripts"].values()}
    outputs = {}
    for source in scripts.values():
        inputs = json.loads(re.search(r"export const inputs = (\[.*?\]);", source)[1])
        assert set(inputs) <= set(schemas), f"script inputs not recorded: {inputs}"
        output = re.search(r'export const output = "(.*?)";', source)[1]
        outputs[output] = generator.SCRIPT_FIELDS if output == generator.SCRIPT_OUTPUT else ()
    for field in generator.SCRIPT_FIELDS:
        assert f"last.{field}" in scripts["kite"] or f"{field}:" in scripts["kite"], field
    paths = layout_paths(layout["content"])
    assert len(paths) >= 15, paths
    problems = [p for p in (check_path(path, schemas, store, outputs) for path in paths) if p]
    assert not problems, problems
    # The checker itself refuses what is wrong.
    for bad in ("/nope.data", "/pose.pose.posture.x", "/altitude.data.x", "/wind.vector[0]",
                "/studio_script/kite.nope"):
        assert check_path(bad, schemas, store, outputs), bad


def stamped_line_angle(bag):
    """Γ of every /joint_states message at its stamp (s since the first /clock), via rosbags."""
    stamps, gamma, origin = [], [], None
    with RosbagsReader(bag) as reader:
        wanted = [c for c in reader.connections if c.topic in ("/clock", "/joint_states")]
        for connection, _, raw in reader.messages(wanted):
            message = TYPESTORE.deserialize_cdr(raw, connection.msgtype)
            if connection.topic == "/clock":
                if origin is None:
                    origin = message.clock.sec + message.clock.nanosec * 1e-9
            else:
                stamps.append(message.header.stamp.sec + message.header.stamp.nanosec * 1e-9)
                gamma.append(message.position[0])
    return np.array(stamps) - origin, np.array(gamma)


def test_the_run_plots_judge_the_recorded_run(recorded_run, tmp_path):
    from kite_ros.analysis import figures  # matplotlib: only here, not at collection

    bag, _ = recorded_run
    series, missing = read_run(bag)
    assert not missing, missing
    assert {s.time_base for s in series.values()} == {"sim"}
    # Run's gust starts at 5 s of sim time (the first /clock is at 0). Log times place the
    # samples on sim time only to within the wind node's bursts (seen 0.25 s early and 0.66 s
    # late), so the gust is dated by the samples' stamps: to one wind period (50 ms).
    wind = series["wind_true"]
    assert wind.stamps is not None
    assert figures.gust_start(wind.stamps, wind.values) == pytest.approx(5.0, abs=0.051)
    # The model flown offline on the recorded δ and wind is the flight the nodes flew.
    t0, flight = figures.offline_flight(KITE, series)
    stamps, gamma = stamped_line_angle(bag)
    recorded_q = KITE.l * np.sin(np.interp(flight.t + t0, stamps, gamma))
    model_q = KITE.l * np.sin(flight.x[:, 0])
    error = np.max(np.abs(model_q - recorded_q))
    # Measured 2 mm over the gust and the saturation (δ̇, δ̈ of the replay are differences of
    # 50 Hz samples); a kite that did not fly the model is metres off.
    assert error < 0.01, error
    # Saturation is there to shade (the gust drives δ to the 38.5° stop) and the flags read.
    assert series["saturated"].values.max() == 1.0
    assert set(series["stalled"].values) == {0.0}
    assert series["altitude_setpoint"].values.tolist() == [95.7]
    assert analyze(["--out", str(tmp_path), "bag", str(bag)]) == 0
    assert (tmp_path / "bag_bag.png").stat().st_size > 50_000
