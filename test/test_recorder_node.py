"""The recorder node over real DDS: what a probe publishes is in the bag, byte for byte."""

from __future__ import annotations

import base64
import contextlib
import os
import signal
import subprocess
import time

import pytest
import yaml
from geometry_msgs.msg import PoseStamped
from harness import BIN, deep_qos
from mcap.exceptions import EndOfFile
from mcap.reader import make_reader
from mcap.records import Message as McapMessage
from mcap.stream_reader import StreamReader
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rosbags.rosbag2 import Reader as RosbagsReader
from rosbags.typesys import Stores, get_typestore
from std_msgs.msg import Float64, String

pytestmark = pytest.mark.ros

TYPESTORE = get_typestore(Stores.ROS2_KILTED)
N = 40
BEST_EFFORT = QoSProfile(depth=50, reliability=ReliabilityPolicy.BEST_EFFORT)
LATCHED = QoSProfile(depth=5, durability=DurabilityPolicy.TRANSIENT_LOCAL)


def _pose(i):
    m = PoseStamped()
    m.header.frame_id = "world"
    m.header.stamp.sec = i
    m.pose.position.x, m.pose.position.z = 0.25 * i, 20.0 + i
    return m


def publish_suite(probe, topics=("/kite/pose", "/wind/speed", "/kite/status"), n=N):
    """Publish n messages on each topic once the recorder matched; return what was sent."""
    makers = {
        "/kite/pose": (PoseStamped, None, _pose),
        "/wind/speed": (Float64, BEST_EFFORT, lambda i: Float64(data=7.0 + 0.01 * i)),
        "/kite/status": (String, LATCHED, lambda i: String(data=f"status {i}")),
        "/other": (Float64, None, lambda i: Float64(data=-float(i))),
    }
    publishers = {t: probe.publisher(t, makers[t][0], makers[t][1]) for t in topics}
    for topic in topics:
        assert probe.wait_for_subscribers(topic, 1, timeout=15), f"recorder never matched {topic}"
    sent = {t: [] for t in topics}
    for i in range(n):
        for topic in topics:
            message = makers[topic][2](i)
            publishers[topic].publish(message)
            sent[topic].append(message)
        probe.spin_for(0.003)
    for topic in topics:
        if topics and makers[topic][1] is not BEST_EFFORT:
            from rclpy.duration import Duration

            assert publishers[topic].wait_for_all_acked(Duration(seconds=5))
    probe.spin_for(1.0)  # the recorder's callbacks drain its queue
    return sent


def read_bag(path):
    """{topic: [decoded, ...]}, {topic: type}, {topic: offered QoS list} via rosbags."""
    with RosbagsReader(path) as reader:
        types = {c.topic: c.msgtype for c in reader.connections}
        counts = {c.topic: c.msgcount for c in reader.connections}
        decoded = {t: [] for t in types}
        for connection, _, raw in reader.messages():
            decoded[connection.topic].append(TYPESTORE.deserialize_cdr(raw, connection.msgtype))
    assert {t: len(v) for t, v in decoded.items()} == counts
    info = yaml.safe_load((path / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    qos = {t["topic_metadata"]["name"]: t["topic_metadata"]["offered_qos_profiles"]
           for t in info["topics_with_message_count"]}
    return decoded, types, qos


def messages_on_disk(storage):
    """Messages in the complete records of an MCAP file still being written."""
    count = 0
    with open(storage, "rb") as stream:
        try:
            for record in StreamReader(stream).records:
                count += isinstance(record, McapMessage)
        except EndOfFile:  # no footer yet: the file ends after its last flushed chunk
            pass
    return count


def assert_same(sent, decoded):
    for topic, messages in sent.items():
        got = decoded[topic]
        assert len(got) == len(messages), topic
        for original, copy in zip(messages, got, strict=True):
            if isinstance(original, PoseStamped):
                assert (copy.header.frame_id, copy.header.stamp.sec, copy.pose.position.x,
                        copy.pose.position.z) == (original.header.frame_id,
                                                  original.header.stamp.sec,
                                                  original.pose.position.x,
                                                  original.pose.position.z)
            else:
                assert copy.data == original.data, topic


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_records_every_message_and_finalises_on_signal(launch, probe, tmp_path, sig):
    bag = tmp_path / "bag"
    node = launch("recorder", params={"output": str(bag), "discovery_period_s": 0.1})
    node.wait_for_output("recording to", timeout=15)
    sent = publish_suite(probe)
    node.send(sig)
    assert node.wait(15) == 0, node.output()
    assert "Traceback" not in node.output()
    assert "bag finalised" in node.output()

    decoded, types, qos = read_bag(bag)
    assert set(types) == set(sent)  # not /rosout, not /parameter_events
    assert types == {"/kite/pose": "geometry_msgs/msg/PoseStamped",
                     "/wind/speed": "std_msgs/msg/Float64",
                     "/kite/status": "std_msgs/msg/String"}
    assert_same(sent, decoded)
    # The whole offered profile of each publisher, as rosbag2 writes it. DDS discovery carries no
    # history or depth (the graph, and so rosbag2, reports them unknown); the publishers left
    # deadline, lifespan and lease at their defaults, which the graph reports as infinite.
    infinite = {"sec": 9223372036, "nsec": 854775807}

    def profile(reliability, durability):
        return {"history": "unknown", "depth": 0, "reliability": reliability,
                "durability": durability, "deadline": infinite, "lifespan": infinite,
                "liveliness": "automatic", "liveliness_lease_duration": infinite,
                "avoid_ros_namespace_conventions": False}

    assert qos == {"/kite/pose": [profile("reliable", "volatile")],
                   "/wind/speed": [profile("best_effort", "volatile")],
                   "/kite/status": [profile("reliable", "transient_local")]}

    with open(bag / "bag_0.mcap", "rb") as stream:
        reader = make_reader(stream, validate_crcs=True)
        assert reader.get_header().profile == "ros2"
        times = [(m.log_time, m.publish_time) for _, _, m in reader.iter_messages()]
        channels = reader.get_summary().channels.values()
        assert {c.metadata["topic_type_hash"][:7] for c in channels} == {"RIHS01_"}
    assert len(times) == 3 * N
    for log_time, publish_time in times:  # publish time = source timestamp, before receipt
        assert 0 < publish_time <= log_time < publish_time + 1_000_000_000


def test_topic_selection_and_rosout_on_request(launch, probe, tmp_path):
    bag = tmp_path / "sel"
    node = launch("recorder", params={"output": str(bag), "topics": "['/other', '/rosout']",
                                      "discovery_period_s": 0.1})
    node.wait_for_output("recording /rosout", timeout=15)
    sent = publish_suite(probe, topics=("/other",), n=10)
    probe.publisher("/kite/pose", PoseStamped).publish(_pose(0))
    assert node.stop() == 0, node.output()
    decoded, types, _ = read_bag(bag)
    assert set(types) == {"/other", "/rosout"}
    assert types["/rosout"] == "rcl_interfaces/msg/Log"
    assert_same(sent, decoded)


def test_refuses_an_existing_bag(launch, tmp_path):
    (tmp_path / "taken").mkdir()
    (tmp_path / "taken" / "x").write_text("x")
    node = launch("recorder", params={"output": str(tmp_path / "taken")})
    assert node.wait(20) == 2
    assert "exists already" in node.output() and "Traceback" not in node.output()


def test_sim_time_without_clock_still_discovers_and_flushes(launch, probe, tmp_path):
    """Graph scan and flush run on a steady clock: no /clock, still a topic found and written.

    Log times stay on the node clock, which under sim time with no /clock reads 0.
    """
    bag = tmp_path / "sim"
    node = launch("recorder", params={"output": str(bag), "use_sim_time": True,
                                      "discovery_period_s": 0.1, "flush_period_s": 0.2})
    node.wait_for_output("recording to", timeout=15)
    probe.spin_for(1.5)  # the start-up scan is over: only the timer can find /other now
    assert probe.node.count_publishers("/clock") == 0
    sent = publish_suite(probe, topics=("/other",), n=10)
    node.wait_for_output("recording /other", timeout=5)
    storage = bag / "sim_0.mcap"
    # Flushed while running (the chunk is far from full): the messages are on disk already.
    assert messages_on_disk(storage) == len(sent["/other"])
    assert node.stop() == 0, node.output()
    decoded, types, _ = read_bag(bag)
    assert types == {"/other": "std_msgs/msg/Float64"}
    assert_same(sent, decoded)
    with open(storage, "rb") as stream:
        log_times = {m.log_time for _, _, m in make_reader(stream).iter_messages()}
    assert log_times == {0}


@contextlib.contextmanager
def small_tmpfs(path, size):
    """A tmpfs of ``size`` at ``path``, unmounted afterwards; skipped (failed under CI=true)
    where this process may not mount one."""
    path.mkdir()
    mounted = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(path)],
                             capture_output=True, text=True)
    if mounted.returncode != 0:
        reason = f"cannot mount a tmpfs (root needed): {mounted.stderr.strip()}"
        if os.environ.get("CI") == "true":
            pytest.fail(reason)
        pytest.skip(reason)
    try:
        yield path
    finally:
        subprocess.run(["umount", str(path)], check=True)


def complete_chunk_messages(storage):
    """Messages in the complete chunks of a storage file cut short, by the mcap library alone."""
    count = 0
    with open(storage, "rb") as stream:
        try:
            for record in StreamReader(stream, skip_magic=False).records:
                count += isinstance(record, McapMessage)
        except Exception:
            pass
    return count


def test_full_disk_one_error_line_and_every_flushed_chunk_recoverable(launch, probe, tmp_path):
    with small_tmpfs(tmp_path / "disk", "1m") as disk:
        bag = disk / "full"
        node = launch("recorder", params={"output": str(bag), "flush_period_s": 0.1,
                                          "chunk_size": 64 * 1024, "compression": "none"})
        node.wait_for_output("recording to", timeout=30)
        publisher = probe.publisher("/fill", String, deep_qos(1000))
        assert probe.wait_for_subscribers("/fill", 1, timeout=30)
        payload = "".join(chr(33 + (i * 7919) % 94) for i in range(4096))
        sent = 0
        while node.returncode is None and sent < 2000:  # 8 MB for a 1 MB disk
            publisher.publish(String(data=f"{sent}:{payload}"))
            sent += 1
            probe.spin_for(0.002)
        code = node.wait(30)
        output = node.output()
        assert code not in (None, 0), output
        assert "Traceback" not in output, output
        errors = [line for line in output.splitlines() if "[ERROR]" in line]
        assert len(errors) == 1, output
        assert str(bag / "full_0.mcap") in errors[0] and "No space left on device" in errors[0]
        assert not (bag / "metadata.yaml").exists()
        on_disk = complete_chunk_messages(bag / "full_0.mcap")
        assert on_disk > 0

        # Recovering in place needs room the disk does not have: a clean failure, no leftovers.
        recover = subprocess.run([str(BIN / "kite-bag"), "recover", str(bag)],
                                 capture_output=True, text=True)
        assert recover.returncode == 1, recover
        assert "Traceback" not in recover.stderr
        assert len(recover.stderr.splitlines()) == 1, recover.stderr
        assert "No space left on device" in recover.stderr and "--output" in recover.stderr
        assert sorted(p.name for p in bag.iterdir()) == ["full_0.mcap"]

        elsewhere = tmp_path / "recovered"
        recover = subprocess.run([str(BIN / "kite-bag"), "recover", str(bag), "--output",
                                  str(elsewhere)], capture_output=True, text=True)
        assert recover.returncode == 0, recover
        assert sorted(p.name for p in bag.iterdir()) == ["full_0.mcap"]  # left as it was
    decoded, types, _ = read_bag(elsewhere)
    assert types == {"/fill": "std_msgs/msg/String"}
    assert len(decoded["/fill"]) == on_disk
    assert [m.data.split(":")[0] for m in decoded["/fill"]] == [str(i) for i in range(on_disk)]


def test_a_late_publisher_is_recorded_from_its_first_matched_message(launch, probe, tmp_path):
    """Graph events, not the rescan: with a 60 s rescan only an event can find the topic.

    The publisher appears after the recorder's start-up scan, waits (at most 10 s) for a
    subscriber to match, then publishes at ~1 kHz; ≥ 99.9 % must be in the bag.
    """
    bag = tmp_path / "late"
    node = launch("recorder", params={"output": str(bag), "discovery_period_s": 60.0})
    node.wait_for_output("recording to", timeout=30)
    probe.spin_for(1.0)  # the start-up scan is long over
    n = 2000
    publisher = probe.publisher("/late", Float64, deep_qos(n))
    assert probe.wait_for_subscribers("/late", 1, timeout=10), \
        f"the recorder did not subscribe to a new topic within 10 s:\n{node.output()}"
    for i in range(n):
        publisher.publish(Float64(data=float(i)))
        if i % 20 == 19:
            probe.spin_for(0.02)
    from rclpy.duration import Duration

    assert publisher.wait_for_all_acked(Duration(seconds=10))
    probe.spin_for(0.5)
    assert node.stop() == 0, node.output()
    decoded, _, _ = read_bag(bag)
    values = [m.data for m in decoded["/late"]]
    assert len(values) >= 0.999 * n
    assert values == [float(i) for i in range(n)][-len(values):]


def test_split_bag_by_duration_is_played_back(launch, probe, tmp_path):
    bag = tmp_path / "split"
    node = launch("recorder", params={"output": str(bag), "max_bag_duration": 0.5,
                                      "flush_period_s": 0.1})
    node.wait_for_output("recording to", timeout=30)
    publisher = probe.publisher("/tick", Float64, deep_qos(1000))
    assert probe.wait_for_subscribers("/tick", 1, timeout=10)
    n = 150
    for i in range(n):  # 1.5 s at 100 Hz: three files or more
        publisher.publish(Float64(data=float(i)))
        probe.spin_for(0.01)
    from rclpy.duration import Duration

    assert publisher.wait_for_all_acked(Duration(seconds=10))
    probe.spin_for(0.5)
    assert node.stop() == 0, node.output()
    files = sorted(p.name for p in bag.glob("*.mcap"))
    assert len(files) >= 3, files
    info = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert sorted(info["relative_file_paths"]) == files
    decoded, _, _ = read_bag(bag)
    assert [m.data for m in decoded["/tick"]] == [float(i) for i in range(n)]

    inbox = probe.subscribe("/tick", Float64, deep_qos(1000))
    player = launch("player", params={"bag": str(bag), "rate": 4.0})
    assert probe.spin_until(lambda: len(inbox) >= n, timeout=30), (len(inbox), player.output())
    assert [m.data for m in inbox.messages] == [float(i) for i in range(n)]
    assert player.wait(30) == 0, player.output()


BURST_N = 300


def test_a_stop_records_what_the_readers_hold_already(launch, probe, tmp_path):
    """A burst the middleware has acknowledged, then a signal at once: all of it is in the bag.

    300 messages of 100 kB of noise reach the recorder's reader faster than its callbacks take
    them (one per executor iteration, ``take_batch: 1``, each compressed into the bag); the
    signal then ends the spin with many still in the reader, and the recorder drains them
    before it lets the reader go.
    """
    from rclpy.duration import Duration

    bag = tmp_path / "bag"
    node = launch("recorder", params={"output": str(bag), "discovery_period_s": 0.1,
                                      "queue_depth": BURST_N, "take_batch": 1})
    node.wait_for_output("recording to", timeout=15)
    publisher = probe.publisher("/burst", String, deep_qos(BURST_N))
    assert probe.wait_for_subscribers("/burst", 1, timeout=15)
    node.wait_for_output("recording /burst", timeout=15)
    noise = base64.b64encode(os.urandom(75_000)).decode()  # 100 kB that zstd cannot shrink
    for i in range(BURST_N):
        publisher.publish(String(data=f"{i:04d}{noise}"))
    assert publisher.wait_for_all_acked(Duration(seconds=10))
    node.send(signal.SIGINT)
    assert node.wait(30) == 0, node.output()
    decoded, _, _ = read_bag(bag)
    # In log-time order: a fragmented sample's receipt is its last fragment's, not in order.
    got = sorted(int(m.data[:4]) for m in decoded["/burst"])
    assert got == list(range(BURST_N)), f"lost: {sorted(set(range(BURST_N)) - set(got))}"


def test_a_node_stopped_while_the_recorder_lags_leaves_its_last_samples_in_the_bag(launch,
                                                                                    tmp_path):
    """The wind node at 1 kHz, the recorder stopped (SIGSTOP) 2 s, then the wind node stopped.

    Its samples of those 2 s did not all reach the stopped reader (its queue overflowed);
    a reliable writer repairs such losses only while it exists. The stopping node waits for its
    readers' acknowledgements (``wait_for_readers``) and the profile's 0.1 s heartbeat has the
    reader ask for what it missed: the bag ends at the stop. Before, it ended 1.9-2.0 s early.
    """
    from rosbags.highlevel import AnyReader

    bag = tmp_path / "bag"
    recorder = launch("recorder", params={"output": str(bag), "topics": ["/wind"],
                                          "discovery_period_s": 0.1})
    recorder.wait_for_output("recording to", timeout=30)
    wind = launch("wind", params={"rate_hz": 1000.0})
    recorder.wait_for_output("recording /wind", timeout=30)
    time.sleep(1.0)
    os.kill(recorder.pid, signal.SIGSTOP)
    try:
        time.sleep(2.0)
        stopped_at = time.time()
        wind.send(signal.SIGINT)
        time.sleep(0.3)
    finally:
        os.kill(recorder.pid, signal.SIGCONT)
    assert wind.wait(20) == 0, wind.output()
    assert "not acknowledged" not in wind.output()
    recorder.send(signal.SIGINT)
    assert recorder.wait(30) == 0, recorder.output()
    with AnyReader([bag]) as reader:
        stamps = [m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec
                  for m in (reader.deserialize(raw, c.msgtype) for c, _, raw in reader.messages())]
    assert max(stamps) > stopped_at - 0.1, f"the bag ends {stopped_at - max(stamps):.2f} s early"


def test_a_recorder_process_that_lags_loses_nothing_of_a_fast_lockstep_run(launch, tmp_path):
    """``kite-scenario``'s nodes, a process each, as fast as the loop goes; the recorder stopped
    (SIGSTOP) 1.5 s mid-run, then every message of every tick is in its bag.

    The simulator waits for the recorder's acknowledgements (``lockstep_recorder``, at most
    ``RECORDER_LAG`` ticks behind), so the writers' keep-last histories still hold whatever the
    recorder has to have resent. Before, the loop ran on: at 6x a 1.5 s stop is 180 ticks, more
    than the 100 samples a writer keeps, and a lagging recorder process lost ~20 of 1 201
    ``/joint_states`` in 2 of 5 bench runs.
    """
    from rosbags.highlevel import AnyReader

    from kite_ros import scenario

    duration_s = 30.0
    ticks = round(duration_s * scenario.RATE_HZ) + 1
    bag = tmp_path / "bag"
    specs = scenario.node_specs(scenario.ScenarioConfig(duration_s=duration_s), bag)
    assert specs["simulator"].params["lockstep_recorder"] == scenario.RECORDER_ACKS
    nodes = {}
    for name in ("recorder", "simulator", "controller", "wind"):
        spec = specs[name]
        nodes[name] = launch(name, executable=BIN / spec.executable, params=spec.params,
                             params_file=(spec.params_files or (None,))[0])
        if name == "recorder":
            nodes[name].wait_for_output("recording to", timeout=60)
    simulator, recorder = nodes["simulator"], nodes["recorder"]
    simulator.wait_for_output("lockstep: answering nodes found, starting", timeout=120)
    time.sleep(0.3)
    os.kill(recorder.pid, signal.SIGSTOP)
    try:
        time.sleep(1.5)
    finally:
        os.kill(recorder.pid, signal.SIGCONT)
    simulator.wait_for_output(r"end_time_s = 30 s reached", timeout=240)
    for group in scenario.STOP_ORDER:
        for name in group:
            nodes[name].send(signal.SIGINT)
        for name in group:
            assert nodes[name].wait(60) == 0, nodes[name].output()
    assert "time-outs" not in simulator.output()
    stamps: dict[str, list[int]] = {}
    with AnyReader([bag]) as reader:
        for connection, _log_ns, raw in reader.messages():
            message = reader.deserialize(raw, connection.msgtype)
            stamp = getattr(message, "header", None)
            stamp = message.clock if connection.topic == "/clock" else (
                stamp.stamp if stamp is not None else None)
            stamps.setdefault(connection.topic, []).append(
                -1 if stamp is None else stamp.sec * 10**9 + stamp.nanosec)
    counts = {topic: len(set(values)) if values[0] >= 0 else len(values)
              for topic, values in stamps.items()}
    every_tick = ("/clock", "/joint_states", "/pose", "/line_angle", "/altitude",
                  "/flight_state", "/bridle_angle_cmd/stamped", "/bridle_angle_cmd", "/wind")
    assert {topic: counts.get(topic) for topic in every_tick} == dict.fromkeys(every_tick, ticks)
    assert len(stamps["/joint_states"]) == ticks  # and none twice
