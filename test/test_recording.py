"""kite_ros.recording: bags written from real CDR, read back by rosbags and by mcap's reader."""

from __future__ import annotations

import contextlib
import dataclasses
import io
import math
import os
import pickle
import shutil
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
import yaml
from builtin_interfaces.msg import Time
from geometry_msgs.msg import Point, PoseStamped
from mcap.data_stream import ReadDataStream
from mcap.reader import make_reader
from mcap.records import Chunk, Message
from mcap.stream_reader import breakup_chunk
from rclpy.serialization import serialize_message
from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import Reader as RosbagsReader
from rosbags.typesys import Stores, get_typestore
from sensor_msgs.msg import Imu
from std_msgs.msg import Float64, String
from visualization_msgs.msg import Marker

from kite_ros.recording import (
    METADATA_VERSION,
    STORAGE_PLUGINS,
    BagError,
    BagReader,
    BagWriter,
    QosProfile,
    QosProfiles,
    message_definition,
    recover,
)
from kite_ros.recording.cli import main as kite_bag
from kite_ros.recording.msgdefs import type_hash

INFINITE = 2**63 - 1
RELIABLE = QosProfiles((QosProfile(deadline_ns=INFINITE, lifespan_ns=INFINITE,
                                   liveliness="automatic",
                                   liveliness_lease_duration_ns=INFINITE),))
BEST_EFFORT = QosProfiles((QosProfile(history="keep_last", depth=1, reliability="best_effort"),))
T0 = 1_700_000_000_000_000_000
TYPESTORE = get_typestore(Stores.ROS2_KILTED)


def _pose(i):
    m = PoseStamped()
    m.header.stamp = Time(sec=1_700_000_000 + i, nanosec=i * 1000)
    m.header.frame_id = "world"
    m.pose.position.x, m.pose.position.y, m.pose.position.z = 0.5 * i, -1.25 * i, 30.0 + i
    m.pose.orientation.w = math.cos(0.01 * i)
    m.pose.orientation.z = math.sin(0.01 * i)
    return m


def _imu(i):
    m = Imu()
    m.header.frame_id = "kite"
    m.angular_velocity.x = 0.1 * i
    m.orientation_covariance = [float(i + k) for k in range(9)]
    return m


def _marker(i):
    m = Marker()
    m.header.frame_id = "world"
    m.ns = "tether"
    m.id = i
    m.type = Marker.LINE_STRIP
    m.text = "é" * (i % 5)
    m.points = [Point(x=float(k), y=0.0, z=float(i)) for k in range(i % 7)]
    return m


# topic -> (type name, make message of index i, check a decoded rosbags message against i)
TOPICS = {
    "/kite/pose": ("geometry_msgs/msg/PoseStamped", _pose,
                   lambda d, i: (d.header.frame_id, d.pose.position.x, d.pose.position.z,
                                 d.header.stamp.sec) == ("world", 0.5 * i, 30.0 + i,
                                                         1_700_000_000 + i)),
    "/wind/speed": ("std_msgs/msg/Float64", lambda i: Float64(data=7.0 + 0.001 * i),
                    lambda d, i: d.data == 7.0 + 0.001 * i),
    "/kite/imu": ("sensor_msgs/msg/Imu", _imu,
                  lambda d, i: d.angular_velocity.x == 0.1 * i
                  and list(d.orientation_covariance) == [float(i + k) for k in range(9)]),
    "/tether/marker": ("visualization_msgs/msg/Marker", _marker,
                       lambda d, i: d.id == i and d.text == "é" * (i % 5)
                       and len(d.points) == i % 7),
    "/status": ("std_msgs/msg/String", lambda i: String(data=f"step {i}"),
                lambda d, i: d.data == f"step {i}"),
}


def _write_bag(path, n=300, compression="zstd", chunk_size=4096):
    """Write n messages per topic, interleaved; return [(topic, i, log_ns, pub_ns, cdr)]."""
    written = []
    with BagWriter(path, compression=compression, chunk_size=chunk_size) as bag:
        for k, (topic, (type_name, _, _)) in enumerate(TOPICS.items()):
            bag.add_topic(topic, type_name, BEST_EFFORT if k == 1 else RELIABLE)
        for i in range(n):
            for k, (topic, (_, make, _)) in enumerate(TOPICS.items()):
                log_ns = T0 + i * 10_000_000 + k * 1000
                pub_ns = log_ns - 50_000 - k
                data = serialize_message(make(i))
                bag.write(topic, data, log_ns, pub_ns)
                written.append((topic, i, log_ns, pub_ns, data))
    return written


@pytest.fixture(scope="module")
def bag_path(tmp_path_factory):
    path = tmp_path_factory.mktemp("bags") / "run"
    return path, _write_bag(path)


def test_layout_and_metadata_yaml(bag_path):
    path, written = bag_path
    assert sorted(p.name for p in path.iterdir()) == ["metadata.yaml", "run_0.mcap"]
    info = yaml.safe_load((path / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert info["version"] == METADATA_VERSION == 9
    assert info["storage_identifier"] == "mcap"
    assert info["relative_file_paths"] == ["run_0.mcap"]
    assert info["message_count"] == len(written)
    log_times = [w[2] for w in written]
    assert info["starting_time"]["nanoseconds_since_epoch"] == min(log_times)
    assert info["duration"]["nanoseconds"] == max(log_times) - min(log_times)
    assert info["compression_format"] == "" and info["compression_mode"] == ""
    assert info["files"] == [{"path": "run_0.mcap",
                              "starting_time": {"nanoseconds_since_epoch": min(log_times)},
                              "duration": {"nanoseconds": max(log_times) - min(log_times)},
                              "message_count": len(written)}]
    assert info["ros_distro"] == os.environ.get("ROS_DISTRO", "kilted")
    topics = {t["topic_metadata"]["name"]: t for t in info["topics_with_message_count"]}
    assert list(topics) == list(TOPICS)
    for name, (type_name, _, _) in TOPICS.items():
        meta = topics[name]["topic_metadata"]
        assert meta["type"] == type_name and meta["serialization_format"] == "cdr"
        assert meta["type_description_hash"].startswith("RIHS01_")
        assert topics[name]["message_count"] == 300
    qos = topics["/kite/pose"]["topic_metadata"]["offered_qos_profiles"]
    assert qos == [{"history": "keep_last", "depth": 10, "reliability": "reliable",
                    "durability": "volatile",
                    "deadline": {"sec": 9223372036, "nsec": 854775807},
                    "lifespan": {"sec": 9223372036, "nsec": 854775807},
                    "liveliness": "automatic",
                    "liveliness_lease_duration": {"sec": 9223372036, "nsec": 854775807},
                    "avoid_ros_namespace_conventions": False}]
    assert topics["/wind/speed"]["topic_metadata"]["offered_qos_profiles"][0]["reliability"] \
        == "best_effort"


def test_rosbags_reader_reads_every_message(bag_path):
    path, written = bag_path
    with RosbagsReader(path) as reader:
        assert reader.message_count == len(written)
        assert {c.topic: (c.msgtype, c.msgcount) for c in reader.connections} == \
            {t: (v[0], 300) for t, v in TOPICS.items()}
        pose = next(c for c in reader.connections if c.topic == "/kite/pose")
        assert pose.ext.offered_qos_profiles[0].reliability.name == "RELIABLE"
        assert pose.ext.offered_qos_profiles[0].deadline.sec == 9223372036
        got = [(c.topic, t, bytes(raw)) for c, t, raw in reader.messages()]
    assert got == [(w[0], w[2], w[4]) for w in written]
    counters = dict.fromkeys(TOPICS, 0)
    for topic, _, raw in got:
        type_name, _, check = TOPICS[topic]
        assert check(TYPESTORE.deserialize_cdr(raw, type_name), counters[topic]), topic
        counters[topic] += 1


def test_embedded_definitions_decode_every_message(bag_path):
    """AnyReader builds its types from the schemas in the file alone, as Foxglove does."""
    path, written = bag_path
    with AnyReader([path]) as reader:
        counters = dict.fromkeys(TOPICS, 0)
        times = []
        for connection, timestamp, raw in reader.messages():
            times.append(timestamp)
            decoded = reader.deserialize(raw, connection.msgtype)
            i = counters[connection.topic]
            assert TOPICS[connection.topic][2](decoded, i)
            counters[connection.topic] += 1
        assert counters == dict.fromkeys(TOPICS, 300)
        assert times == [w[2] for w in written]


def test_mcap_reader_sees_rosbag2_layout(bag_path):
    path, written = bag_path
    with open(path / "run_0.mcap", "rb") as stream:
        reader = make_reader(stream, validate_crcs=True)
        header = reader.get_header()
        summary = reader.get_summary()
        assert header.profile == "ros2"
        assert summary.statistics.message_count == len(written)
        assert summary.statistics.message_start_time == written[0][2]
        assert summary.statistics.message_end_time == written[-1][2]
        assert len(summary.chunk_indexes) > 10
        assert all(c.compression == "zstd" for c in summary.chunk_indexes)
        schemas = {s.name: s for s in summary.schemas.values()}
        assert set(schemas) == {v[0] for v in TOPICS.values()}
        for name, schema in schemas.items():
            assert schema.encoding == "ros2msg"
            assert schema.data.decode() == message_definition(name).text
        for channel in summary.channels.values():
            assert channel.message_encoding == "cdr"
            assert summary.schemas[channel.schema_id].name == TOPICS[channel.topic][0]
            offered = yaml.safe_load(channel.metadata["offered_qos_profiles"])
            assert offered[0]["history"] == "keep_last"
            assert channel.metadata["topic_type_hash"] == type_hash(TOPICS[channel.topic][0])
        records = [m for m in reader.iter_metadata() if m.name == "rosbag2"]
        assert len(records) == 1
        embedded = yaml.safe_load(records[0].metadata["serialized_metadata"])
        on_disk = yaml.safe_load((path / "metadata.yaml").read_text())
        assert embedded == on_disk["rosbag2_bagfile_information"]
        got = [(ch.topic, m.log_time, m.publish_time, m.data)
               for _, ch, m in reader.iter_messages(log_time_order=True)]
    assert got == [(w[0], w[2], w[3], w[4]) for w in written]


def test_definition_matches_rosbag2_layout():
    text = message_definition("geometry_msgs/msg/PoseStamped").text
    share = Path(sys.prefix) / "share"
    blocks = text.split("\n" + "=" * 80 + "\n")
    assert blocks[0] == (share / "geometry_msgs/msg/PoseStamped.msg").read_text()
    names = [b.split("\n", 1)[0] for b in blocks[1:]]
    # rosbag2: dependencies sorted by the name the field uses, depth first, each once.
    assert names == ["MSG: geometry_msgs/Pose", "MSG: geometry_msgs/Point",
                     "MSG: geometry_msgs/Quaternion", "MSG: std_msgs/Header",
                     "MSG: builtin_interfaces/Time"]
    for block in blocks[1:]:
        head, body = block.split("\n", 1)
        package, name = head.removeprefix("MSG: ").split("/")
        assert body == (share / package / "msg" / f"{name}.msg").read_text()
    with pytest.raises(BagError, match=r"no \.idl file"):
        message_definition("geometry_msgs/msg/NoSuchType")
    with pytest.raises(BagError, match="not understood"):
        message_definition("not a type")


@pytest.mark.parametrize("compression", ["lz4", "none"])
def test_other_compressions(tmp_path, compression):
    written = _write_bag(tmp_path / "bag", n=40, compression=compression, chunk_size=2048)
    with open(tmp_path / "bag" / "bag_0.mcap", "rb") as stream:
        chunks = make_reader(stream).get_summary().chunk_indexes
    assert {c.compression for c in chunks} == {"" if compression == "none" else compression}
    with RosbagsReader(tmp_path / "bag") as reader:
        assert [bytes(raw) for _, _, raw in reader.messages()] == [w[4] for w in written]


def test_own_reader_and_errors(bag_path, tmp_path):
    path, written = bag_path
    with BagReader(path) as bag:
        assert bag.topic_names == list(TOPICS)
        assert bag.message_count == len(written)
        assert (bag.start_time_ns, bag.end_time_ns) == (written[0][2], written[-1][2])
        assert bag.topic("/status").message_count == 300
        got = [(m.topic, m.log_time_ns, m.publish_time_ns, m.data)
               for m in bag.messages(["/status"])]
        assert got == [(w[0], w[2], w[3], w[4]) for w in written if w[0] == "/status"]
        with pytest.raises(BagError, match="no topic /nope"):
            bag.messages(["/nope"])
    with pytest.raises(BagError, match="exists already"):
        BagWriter(path)
    with BagWriter(tmp_path / "w") as bag:
        bag.add_topic("/a", "std_msgs/msg/Float64")
        with pytest.raises(BagError, match="added twice"):
            bag.add_topic("/a", "std_msgs/msg/Float64")
        with pytest.raises(BagError, match="not added"):
            bag.write("/b", b"\0\1\0\0", 1)
    with BagReader(tmp_path / "w") as empty:
        assert empty.message_count == 0 and empty.topic("/a").message_count == 0


@pytest.mark.parametrize("times", [(-1, 0), (1, -5), (2**64, 0), (1.5, 0), (1, math.nan)])
def test_a_time_outside_mcaps_range_is_refused_and_the_bag_still_closes(tmp_path, times):
    # MCAP stores unsigned 64-bit nanoseconds; a bad time reached mcap's struct.pack, and the
    # message left in the open chunk made the close fail too, losing the recording.
    data = serialize_message(Float64(data=1.0))
    with BagWriter(tmp_path / "w") as bag:
        bag.add_topic("/a", "std_msgs/msg/Float64")
        bag.write("/a", data, 10, 9)
        name = "log time" if times[0] != 1 else "publish time"
        with pytest.raises(BagError, match=rf"/a: {name} .* ns is not an integer in \[0, 2\^64\)"):
            bag.write("/a", data, *times)
        bag.write("/a", data, 2**64 - 1, 0)
    with BagReader(tmp_path / "w") as back:
        assert [(m.log_time_ns, m.publish_time_ns) for m in back.messages(["/a"])] == [
            (10, 9), (2**64 - 1, 0)]


def test_storage_is_picked_from_the_table(bag_path, tmp_path, monkeypatch):
    """Writer, reader and recovery take the storage from STORAGE_PLUGINS, by name or extension."""
    path, _ = bag_path
    with BagReader(path) as bag:
        assert bag.storage_identifier == "mcap" and bag.plugin is STORAGE_PLUGINS["mcap"]
    with pytest.raises(BagError, match=r"storage 'sqlite3' is not supported \(supported: mcap\)"):
        BagWriter(tmp_path / "sqlite", storage="sqlite3")
    other = tmp_path / "other"
    shutil.copytree(path, other)
    metadata = other / "metadata.yaml"
    metadata.write_text(metadata.read_text().replace("storage_identifier: mcap",
                                                     "storage_identifier: sqlite3"))
    with pytest.raises(BagError, match=r"other: storage 'sqlite3' is not supported"):
        BagReader(other)
    (other / "run_0.mcap").rename(other / "run_0.db3")
    with pytest.raises(BagError, match="not a storage file of a supported format"):
        BagReader(other / "run_0.db3")

    # A second row (MCAP under another name and extension) is found by all three.
    copy = dataclasses.replace(STORAGE_PLUGINS["mcap"], identifier="mcap_copy", extension=".mcx")
    monkeypatch.setitem(STORAGE_PLUGINS, "mcap_copy", copy)
    bag = tmp_path / "copy"
    with BagWriter(bag, storage="mcap_copy") as writer:
        writer.add_topic("/x", "std_msgs/msg/Float64")
        for i in range(10):
            writer.write("/x", serialize_message(Float64(data=float(i))), T0 + i)
    assert sorted(p.name for p in bag.iterdir()) == ["copy_0.mcx", "metadata.yaml"]
    assert "storage_identifier: mcap_copy" in (bag / "metadata.yaml").read_text()
    with BagReader(bag) as reader:
        assert reader.plugin is copy and reader.message_count == 10
    with BagReader(bag / "copy_0.mcx") as reader:
        assert reader.plugin is copy
    (bag / "metadata.yaml").unlink()
    assert recover(bag).recovered_messages == 10
    assert (bag / "copy_0.mcx.orig").is_file()
    with BagReader(bag) as reader:
        assert reader.storage_identifier == "mcap_copy" and reader.message_count == 10


def _run_process(*args):
    """``kite-bag`` in its own process, as a user runs it."""
    return subprocess.run([sys.executable, "-m", "kite_ros.recording.cli", *map(str, args)],
                          capture_output=True, text=True, timeout=60)


def _run_cli(*args):
    """``kite-bag``'s ``main`` in this process: its status and what it printed, as a process's.

    What the tests check is the status and the text. A real process (:func:`_run_process`,
    in ``test_cli_info`` and once for an error) costs 0.15-0.2 s of CPU in imports alone; an
    exception escaping ``main`` (a traceback) fails the test here as it would there.
    """
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        status = kite_bag([str(arg) for arg in args])
    return subprocess.CompletedProcess(args, status, out.getvalue(), err.getvalue())


def _assert_one_line_error(result, pattern):
    assert result.returncode != 0
    assert "Traceback" not in result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    assert pattern in lines[0]


def test_cli_info(bag_path):
    path, written = bag_path
    result = _run_process("info", path)
    assert result.returncode == 0, result.stderr
    assert f"Messages:          {len(written)}" in result.stdout
    assert "Topic: /kite/pose" in result.stdout and "Count: 300" in result.stdout


def test_missing_metadata_and_corruption_are_clear_errors(bag_path, tmp_path):
    path, _ = bag_path
    bare = tmp_path / "bare"
    bare.mkdir()
    shutil.copy(path / "run_0.mcap", bare / "bare_0.mcap")
    with pytest.raises(BagError, match=r"no metadata\.yaml"):
        BagReader(bare)
    _assert_one_line_error(_run_cli("info", bare), "no metadata.yaml")
    _assert_one_line_error(_run_process("info", tmp_path / "nowhere"), "no such bag")

    broken = tmp_path / "broken"
    shutil.copytree(path, broken)
    (broken / "metadata.yaml").write_text("rosbag2_bagfile_information: [1, 2\n")
    _assert_one_line_error(_run_cli("info", broken), "metadata.yaml")

    # Damage inside a chunk: the CRC check catches it when the messages are read.
    damaged = tmp_path / "damaged"
    shutil.copytree(path, damaged)
    mcap_file = damaged / "damaged_0.mcap"
    (damaged / "run_0.mcap").rename(mcap_file)
    info = yaml.safe_load((path / "metadata.yaml").read_text())
    info["rosbag2_bagfile_information"]["relative_file_paths"] = [mcap_file.name]
    (damaged / "metadata.yaml").write_text(yaml.safe_dump(info))
    with open(path / "run_0.mcap", "rb") as stream:
        chunk = make_reader(stream).get_summary().chunk_indexes[3]
    data = bytearray(mcap_file.read_bytes())
    middle = chunk.chunk_start_offset + chunk.chunk_length // 2
    data[middle:middle + 8] = bytes(b ^ 0xFF for b in data[middle:middle + 8])
    mcap_file.write_bytes(bytes(data))
    with BagReader(damaged) as bag, pytest.raises(BagError, match="corrupt"):
        list(bag.messages())
    _assert_one_line_error(_run_cli("check", damaged), "corrupt")

    # Damage in the summary: opening fails.
    data[-40:-10] = b"\xff" * 30
    mcap_file.write_bytes(bytes(data))
    with pytest.raises(BagError, match="corrupt"):
        BagReader(damaged)
    _assert_one_line_error(_run_cli("info", damaged), "corrupt")

    garbage = tmp_path / "garbage"
    garbage.mkdir()
    (garbage / "garbage_0.mcap").write_bytes(b"not an mcap file at all")
    _assert_one_line_error(_run_cli("recover", garbage), "not an MCAP file")


def _chunk_messages(mcap_path):
    """[(chunk end offset, [(topic, log_ns, data), ...])] from mcap's own index of a good file."""
    out = []
    with open(mcap_path, "rb") as stream:
        reader = make_reader(stream)
        summary = reader.get_summary()
        topic_of = {cid: ch.topic for cid, ch in summary.channels.items()}
        for index in summary.chunk_indexes:
            stream.seek(index.chunk_start_offset + 9)
            chunk = Chunk.read(ReadDataStream(stream))
            messages = [(topic_of[r.channel_id], r.log_time, r.data)
                        for r in breakup_chunk(chunk) if isinstance(r, Message)]
            out.append((index.chunk_start_offset + index.chunk_length, messages))
    return out


def test_truncated_file_recovers_every_complete_chunk(bag_path, tmp_path):
    path, _ = bag_path
    chunks = _chunk_messages(path / "run_0.mcap")
    size = (path / "run_0.mcap").stat().st_size
    cuts = [chunks[0][0] - 1, chunks[0][0] + 3, chunks[5][0], chunks[len(chunks) // 2][0] - 100,
            chunks[-1][0] - 7, size - 300]
    for cut in cuts:
        bag = tmp_path / f"cut{cut}"
        bag.mkdir()
        data = (path / "run_0.mcap").read_bytes()[:cut]
        (bag / f"{bag.name}_0.mcap").write_bytes(data)  # as after a SIGKILL: no metadata.yaml
        with pytest.raises(BagError):
            BagReader(bag)
        result = _run_cli("recover", bag)
        expected = [m for end, messages in chunks if end <= cut for m in messages]
        if not expected:  # cut inside the first chunk: nothing to keep, and it says so
            _assert_one_line_error(result, "no intact topic or message")
            continue
        assert result.returncode == 0, result.stderr
        assert f"recovered {len(expected)} messages" in result.stdout
        with RosbagsReader(bag) as reader:
            got = [(c.topic, t, bytes(raw)) for c, t, raw in reader.messages()]
            assert reader.message_count == len(expected)
        assert got == expected
        assert (bag / f"{bag.name}_0.mcap.orig").stat().st_size == cut
        with BagReader(bag) as recovered:
            assert recovered.message_count == len(expected)


# The messages are serialized here and handed over in a pickle: the child imports only the
# writer (rclpy and std_msgs cost another process 0.2 s of CPU to import).
CHILD = textwrap.dedent("""
    import os, pickle, signal, sys
    from kite_ros.recording import BagWriter
    with open(sys.argv[2], "rb") as stream:
        values, lost = pickle.load(stream)
    bag = BagWriter(sys.argv[1], chunk_size=1 << 20)
    bag.add_topic("/x", "std_msgs/msg/Float64")
    for i, data in enumerate(values):
        bag.write("/x", data, 1000 + i, 0)
        if i % 2000 == 1999:
            bag.flush()
    bag.flush()
    for i in range(5):  # in the open chunk when the process dies: lost
        bag.write("/x", lost, 10**9 + i, 0)
    os.kill(os.getpid(), signal.SIGKILL)
""")


def test_sigkilled_writer_is_recovered(tmp_path):
    bag = tmp_path / "killed"
    messages = tmp_path / "messages.pickle"
    messages.write_bytes(pickle.dumps(
        ([serialize_message(Float64(data=float(i))) for i in range(5000)],
         serialize_message(Float64(data=-1.0)))))
    child = subprocess.run([sys.executable, "-c", CHILD, str(bag), str(messages)], timeout=60)
    assert child.returncode == -signal.SIGKILL
    assert not (bag / "metadata.yaml").exists()
    assert kite_bag(["recover", str(bag)]) == 0
    with AnyReader([bag]) as reader:
        values = [reader.deserialize(raw, c.msgtype).data for c, _, raw in reader.messages()]
    assert values == [float(i) for i in range(5000)]


def _write_split(path, **split):
    """300 messages per topic at 100 Hz over 3 s, as _write_bag, into a split bag."""
    written = []
    with BagWriter(path, chunk_size=4096, **split) as bag:
        for topic, (type_name, _, _) in TOPICS.items():
            bag.add_topic(topic, type_name, RELIABLE)
        for i in range(300):
            for k, (topic, (_, make, _)) in enumerate(TOPICS.items()):
                log_ns = T0 + i * 10_000_000 + k * 1000
                data = serialize_message(make(i))
                bag.write(topic, data, log_ns, log_ns - 1)
                written.append((topic, log_ns, data))
    return written


@pytest.mark.parametrize("split", [{"max_bag_duration_ns": 1_000_000_000},
                                   {"max_bag_size": 40_000}], ids=["duration", "size"])
def test_split_bag_every_file_complete_and_listed(tmp_path, split):
    path = tmp_path / "split"
    written = _write_split(path, **split)
    files = sorted(path.glob("*.mcap"), key=lambda p: int(p.stem.rsplit("_", 1)[1]))
    assert len(files) >= 3
    info = yaml.safe_load((path / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert info["relative_file_paths"] == [f.name for f in files]
    assert [f["path"] for f in info["files"]] == [f.name for f in files]
    assert sum(f["message_count"] for f in info["files"]) == len(written) == info["message_count"]
    per_file = []
    for file, listed in zip(files, info["files"], strict=True):
        with open(file, "rb") as stream:  # each one a complete MCAP with every topic
            reader = make_reader(stream, validate_crcs=True)
            summary = reader.get_summary()
            assert {c.topic for c in summary.channels.values()} == set(TOPICS)
            times = [m.log_time for _, _, m in reader.iter_messages()]
        assert summary.statistics.message_count == listed["message_count"] == len(times)
        assert listed["starting_time"]["nanoseconds_since_epoch"] == min(times)
        assert listed["duration"]["nanoseconds"] == max(times) - min(times)
        if "max_bag_duration_ns" in split:
            assert max(times) - min(times) < split["max_bag_duration_ns"]
        else:  # checked before each message: the last chunk began under the limit
            assert summary.chunk_indexes[-1].chunk_start_offset < split["max_bag_size"]
        per_file.append(times)
    assert [t for times in per_file for t in times] == [w[1] for w in written]
    with RosbagsReader(path) as reader:  # an independent reader opens the split bag
        got = [(c.topic, t, bytes(raw)) for c, t, raw in reader.messages()]
    assert got == written
    with BagReader(path) as bag:
        assert bag.message_count == len(written)
        assert len(bag.storage_paths) == len(files)
        assert [t.message_count for t in bag.topics] == [300] * len(TOPICS)
        assert [(m.topic, m.log_time_ns, m.data) for m in bag.messages()] == written
        assert [m.log_time_ns for m in bag.messages(["/status"])] == \
            [w[1] for w in written if w[0] == "/status"]
    result = _run_cli("info", path)
    assert result.returncode == 0, result.stderr
    assert all(f.name in result.stdout for f in files)
    assert f"Messages:          {len(written)}" in result.stdout


def test_split_bag_cut_short_is_recovered_into_one_file(tmp_path):
    path = tmp_path / "splitcut"
    written = _write_split(path, max_bag_duration_ns=1_000_000_000)
    files = sorted(path.glob("*.mcap"), key=lambda p: int(p.stem.rsplit("_", 1)[1]))
    (path / "metadata.yaml").unlink()
    last = files[-1]
    chunks = _chunk_messages(last)
    cut = chunks[2][0]
    last.write_bytes(last.read_bytes()[:cut])  # the last file as a SIGKILL leaves it
    kept = len(written) - sum(len(messages) for _, messages in chunks[3:])
    result = _run_cli("recover", path)
    assert result.returncode == 0, result.stderr
    with RosbagsReader(path) as reader:
        got = [(c.topic, t, bytes(raw)) for c, t, raw in reader.messages()]
    assert got == written[:kept]
    assert sorted(p.name for p in path.iterdir()) == sorted(
        ["metadata.yaml", files[0].name] + [f.name + ".orig" for f in files])
