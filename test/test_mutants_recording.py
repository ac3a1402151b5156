"""kite_ros.recording against rosbag2's formats (against mutmut).

The QoS profiles as rosbag2 stores them: the version-9 mapping, key by key and in rosbag2's
order, durations as {sec, nsec} (``RMW_DURATION_INFINITE`` is {9223372036, 854775807}), the
version-8 integer policies as rmw's enum values (``rmw/types.h``), the channel metadata string
in block style as yaml-cpp writes it, and the errors a bad profile gives, by their messages.
The message definitions of a type that ships only ``.idl`` files, as rosbag2 writes them
(``ros2idl``: each file after its delimiter, the includes after the file that includes them).
``metadata.yaml`` as rosbag2 (yaml-cpp) writes it: block style, keys in rosbag2's order,
sequences indented under their key, no line folded, an empty map as ``~``.
The bag writer's checks and its files' spans, split bags by size and by time (small: one
message a chunk), a full disk, ``recover``'s report on cut and damaged files counted from the
files' own chunk indexes, and ``kite-bag info``'s whole text.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest
import yaml
from mcap.reader import make_reader

from kite_ros.recording import bag as bag_module
from kite_ros.recording.bag import BagReader, BagWriter, storage_plugin
from kite_ros.recording.errors import BagError
from kite_ros.recording.metadata import (
    BagMetadata,
    FileInformation,
    TopicInformation,
    ros_distro,
)
from kite_ros.recording.msgdefs import (
    DELIMITER,
    ENCODING_IDL,
    DefinitionNotFoundError,
    MessageDefinition,
    message_definition,
    share_prefixes,
)
from kite_ros.recording.protocol import BagMessage, SalvageReport, TopicMetadata
from kite_ros.recording.qos import DURATION_INFINITE_NS, QosProfile, QosProfiles

#: rmw's enums in order (rmw/types.h): the integers a metadata file of version 8 stores.
RMW_HISTORY = ["system_default", "keep_last", "keep_all", "unknown"]
RMW_RELIABILITY = ["system_default", "reliable", "best_effort", "unknown", "best_available"]
RMW_DURABILITY = ["system_default", "transient_local", "volatile", "unknown", "best_available"]
RMW_LIVELINESS = ["system_default", "automatic", None, "manual_by_topic", "unknown",
                  "best_available"]  # 2: manual_by_node, deprecated, without a string in rmw

ODD = QosProfile(history="keep_all", depth=3, reliability="best_effort",
                 durability="transient_local", deadline_ns=1_500_000_001,
                 lifespan_ns=DURATION_INFINITE_NS, liveliness="manual_by_topic",
                 liveliness_lease_duration_ns=999_999_999, avoid_ros_namespace_conventions=True)
ODD_DICT = {"history": "keep_all", "depth": 3, "reliability": "best_effort",
            "durability": "transient_local", "deadline": {"sec": 1, "nsec": 500_000_001},
            "lifespan": {"sec": 9223372036, "nsec": 854775807}, "liveliness": "manual_by_topic",
            "liveliness_lease_duration": {"sec": 0, "nsec": 999_999_999},
            "avoid_ros_namespace_conventions": True}


def test_the_defaults_are_a_reliable_volatile_keep_last_10_with_unspecified_durations():
    assert QosProfile().to_dict() == {
        "history": "keep_last", "depth": 10, "reliability": "reliable", "durability": "volatile",
        "deadline": {"sec": 0, "nsec": 0}, "lifespan": {"sec": 0, "nsec": 0},
        "liveliness": "system_default", "liveliness_lease_duration": {"sec": 0, "nsec": 0},
        "avoid_ros_namespace_conventions": False}
    assert DURATION_INFINITE_NS == 9223372036854775807


def test_a_profile_is_its_version_9_mapping_in_rosbag2s_key_order_and_back():
    assert ODD.to_dict() == ODD_DICT
    assert list(ODD.to_dict()) == list(ODD_DICT)
    assert QosProfile.from_dict(ODD_DICT) == ODD
    assert QosProfiles((ODD, QosProfile())).to_list() == [ODD_DICT, QosProfile().to_dict()]


def test_a_version_8_profile_has_rmws_enum_integers():
    for names, key in ((RMW_HISTORY, "history"), (RMW_RELIABILITY, "reliability"),
                       (RMW_DURABILITY, "durability"), (RMW_LIVELINESS, "liveliness")):
        for value, name in enumerate(names):
            if name is not None:
                assert getattr(QosProfile.from_dict({**ODD_DICT, key: value}), key) == name
        for value in (-1, len(names), True, False, 1.0, None):
            with pytest.raises(BagError, match=rf"^unknown {key} QoS policy {value!r}$"):
                QosProfile.from_dict({**ODD_DICT, key: value})


def test_policy_names_are_taken_in_any_case_and_nothing_else_is():
    upper = QosProfile.from_dict({**ODD_DICT, "history": "KEEP_ALL", "reliability": "Best_Effort",
                                  "durability": "TRANSIENT_LOCAL", "liveliness": "Automatic"})
    assert (upper.history, upper.reliability, upper.durability, upper.liveliness) == (
        "keep_all", "best_effort", "transient_local", "automatic")
    for key, value in (("liveliness", ""), ("history", "keep_some"), ("reliability", "durable"),
                       ("durability", "reliable"), ("liveliness", "manual_by_node")):
        with pytest.raises(BagError, match=rf"^unknown {key} QoS policy '{value}'$"):
            QosProfile.from_dict({**ODD_DICT, key: value})


def test_a_profile_takes_numbers_as_text_and_names_a_missing_or_bad_field():
    text = {**ODD_DICT, "depth": "7", "deadline": {"sec": "2", "nsec": "5"},
            "avoid_ros_namespace_conventions": 0}
    parsed = QosProfile.from_dict(text)
    assert (parsed.depth, parsed.deadline_ns) == (7, 2_000_000_005)
    assert parsed.avoid_ros_namespace_conventions is False
    for key in ODD_DICT:
        partial = {k: v for k, v in ODD_DICT.items() if k != key}
        with pytest.raises(BagError) as caught:
            QosProfile.from_dict(partial)
        assert str(caught.value) == f"malformed QoS profile {partial!r}: KeyError({key!r})"
    for key, bad, error in (("depth", "ten", ValueError), ("deadline", 5, TypeError),
                            ("lifespan", {"sec": 1}, KeyError)):
        with pytest.raises(BagError, match=rf"^malformed QoS profile .*: {error.__name__}\("):
            QosProfile.from_dict({**ODD_DICT, key: bad})


def test_the_channel_metadata_string_is_a_block_yaml_list_without_the_last_newline():
    profiles = QosProfiles((ODD, QosProfile()))
    text = profiles.to_yaml()
    assert not text.endswith("\n") and text.startswith("- history: keep_all\n  depth: 3\n")
    assert yaml.safe_load(text) == [ODD_DICT, QosProfile().to_dict()]
    assert QosProfiles.parse(text) == profiles
    assert QosProfiles.parse(profiles.to_list()) == profiles
    assert QosProfiles().to_yaml() == "[]" and QosProfiles.parse("[]") == QosProfiles()


def test_no_profiles_parse_as_none_and_anything_else_is_an_error():
    for empty in (None, "", "null", "~"):
        assert QosProfiles.parse(empty) == QosProfiles()
    for value, name in (("history: keep_last", "dict"), ("3", "int"), ({"a": 1}, "dict")):
        with pytest.raises(BagError, match=rf"^offered_qos_profiles must be a list, got {name}$"):
            QosProfiles.parse(value)
    with pytest.raises(BagError, match=r"^offered_qos_profiles is not YAML: "):
        QosProfiles.parse("- [unclosed")


def test_one_profiles_channel_metadata_string_is_yaml_cpps_block_style():
    assert QosProfiles((QosProfile(),)).to_yaml() == (
        "- history: keep_last\n  depth: 10\n  reliability: reliable\n  durability: volatile\n"
        "  deadline:\n    sec: 0\n    nsec: 0\n  lifespan:\n    sec: 0\n    nsec: 0\n"
        "  liveliness: system_default\n  liveliness_lease_duration:\n    sec: 0\n    nsec: 0\n"
        "  avoid_ros_namespace_conventions: false")


def test_a_type_with_only_idl_files_is_its_idl_and_its_includes(tmp_path, monkeypatch):
    msg = tmp_path / "share" / "kite_idl_only" / "msg"
    msg.mkdir(parents=True)
    root = ('#include "kite_idl_only/msg/Part.idl"\n\nmodule kite_idl_only { module msg {\n'
            "  struct Whole { kite_idl_only::msg::Part part; double x; };\n}; };\n")
    part = "module kite_idl_only { module msg {\n  struct Part { int32 n; };\n}; };\n"
    (msg / "Whole.idl").write_text(root, encoding="utf-8")
    (msg / "Part.idl").write_text(part, encoding="utf-8")
    monkeypatch.setenv("AMENT_PREFIX_PATH", str(tmp_path))
    definition = message_definition("kite_idl_only/msg/Whole")
    assert definition.encoding == ENCODING_IDL
    assert definition.text == (DELIMITER + "IDL: kite_idl_only/msg/Whole\n" + root + "\n"
                               + DELIMITER + "IDL: kite_idl_only/msg/Part\n" + part)


def _msg_package(tmp_path, package, files):
    msg = tmp_path / "share" / package / "msg"
    msg.mkdir(parents=True)
    for name, text in files.items():
        (msg / f"{name}.msg").write_text(text, encoding="utf-8")


@pytest.mark.parametrize(("length", "deep"), [(50, False), (51, True)])
def test_a_definition_nests_50_files_deep_and_no_deeper(tmp_path, monkeypatch, length, deep):
    package = f"kite_chain{length}"
    _msg_package(tmp_path, package, {f"T{k}": f"T{k + 1} next\nfloat64 x\n"
                                     for k in range(length - 1)}
                 | {f"T{length - 1}": "float64 x\n"})
    monkeypatch.setenv("AMENT_PREFIX_PATH", str(tmp_path))
    if deep:
        with pytest.raises(BagError, match=rf"^recursion too deep resolving the definition of "
                                           rf"{package}/msg/T0$"):
            message_definition(f"{package}/msg/T0")
    else:
        text = message_definition(f"{package}/msg/T0").text
        assert text.count(DELIMITER) == length - 1 and f"MSG: {package}/T49\n" in text


def test_a_dependency_met_twice_is_written_once_and_a_cycle_ends(tmp_path, monkeypatch):
    _msg_package(tmp_path, "kite_diamond", {"A": "B b\nC c\n", "B": "D d\n", "C": "D d\n",
                                            "D": "float64 x\n"})
    _msg_package(tmp_path, "kite_cycle", {"P": "Q q\n", "Q": "P p\n"})
    monkeypatch.setenv("AMENT_PREFIX_PATH", str(tmp_path))
    diamond = message_definition("kite_diamond/msg/A").text
    assert diamond == ("B b\nC c\n\n" + DELIMITER + "MSG: kite_diamond/B\nD d\n\n" + DELIMITER
                       + "MSG: kite_diamond/D\nfloat64 x\n\n" + DELIMITER
                       + "MSG: kite_diamond/C\nD d\n")
    cycle = message_definition("kite_cycle/msg/P").text
    assert cycle.startswith("Q q\n\n" + DELIMITER + "MSG: kite_cycle/Q\nP p\n")


def test_the_share_prefixes_are_ament_prefix_paths_then_sys_prefix(monkeypatch):
    monkeypatch.delenv("AMENT_PREFIX_PATH", raising=False)
    assert share_prefixes() == [Path(sys.prefix)]
    monkeypatch.setenv("AMENT_PREFIX_PATH", "")
    assert share_prefixes() == [Path(sys.prefix)]
    monkeypatch.setenv("AMENT_PREFIX_PATH", "/opt/a::/opt/b")
    assert share_prefixes() == [Path("/opt/a"), Path("/opt/b"), Path(sys.prefix)]


def test_a_type_with_no_file_names_the_prefixes_searched(tmp_path, monkeypatch):
    monkeypatch.setenv("AMENT_PREFIX_PATH", f"{tmp_path / 'a'}:{tmp_path / 'b'}")
    with pytest.raises(DefinitionNotFoundError) as caught:
        message_definition("kite_nowhere/msg/Missing")
    assert str(caught.value) == (f"no .idl file for kite_nowhere/msg/Missing in "
                                 f"share/kite_nowhere/msg under {tmp_path / 'a'}, "
                                 f"{tmp_path / 'b'}, {sys.prefix}")


LONG_NOTE = "a note " * 100  # 700 characters with spaces: yaml-cpp does not fold it

BAG = BagMetadata(
    storage_identifier="mcap", relative_file_paths=["run_0.mcap"],
    starting_time_ns=1_000_000_000_123, duration_ns=5_000, message_count=3,
    topics_with_message_count=[TopicInformation(TopicMetadata(
        "/kite/pose", "geometry_msgs/msg/PoseStamped", "cdr", QosProfiles(),
        "RIHS01_ab"), 3)],
    files=[FileInformation("run_0.mcap", 1_000_000_000_123, 5_000, 3)],
    compression_format="zstd", compression_mode="file", custom_data={"note": LONG_NOTE},
    ros_distro="jazzy", version=8)


def test_metadata_is_rosbag2s_block_yaml_in_its_key_order():
    assert BAG.serialized() == (
        "version: 8\nstorage_identifier: mcap\nduration:\n  nanoseconds: 5000\n"
        "starting_time:\n  nanoseconds_since_epoch: 1000000000123\nmessage_count: 3\n"
        "topics_with_message_count:\n  - topic_metadata:\n      name: /kite/pose\n"
        "      type: geometry_msgs/msg/PoseStamped\n      serialization_format: cdr\n"
        "      offered_qos_profiles: []\n      type_description_hash: RIHS01_ab\n"
        "    message_count: 3\ncompression_format: zstd\ncompression_mode: file\n"
        "relative_file_paths:\n  - run_0.mcap\nfiles:\n  - path: run_0.mcap\n"
        "    starting_time:\n      nanoseconds_since_epoch: 1000000000123\n"
        "    duration:\n      nanoseconds: 5000\n    message_count: 3\n"
        f"custom_data:\n  note: '{LONG_NOTE}'\nros_distro: jazzy\n")
    empty = BagMetadata("mcap", [], 0, 0, 0, [], [], ros_distro="kilted")
    assert "\ncustom_data: ~\n" in empty.serialized()


def test_metadata_reads_back_every_field():
    assert BagMetadata.from_dict(BAG.to_dict()) == BAG
    bare = dict(BAG.to_dict(), compression_format=None, compression_mode=None, ros_distro=None,
                custom_data=None)
    read = BagMetadata.from_dict(bare)
    assert (read.compression_format, read.compression_mode, read.ros_distro,
            read.custom_data) == ("", "", "", {})


def test_the_distribution_recorded_is_ros_distros_or_kilted(monkeypatch):
    monkeypatch.setenv("ROS_DISTRO", "jazzy")
    assert ros_distro() == "jazzy"
    assert BagMetadata("mcap", [], 0, 0, 0, [], []).ros_distro == "jazzy"
    monkeypatch.setenv("ROS_DISTRO", "")
    assert ros_distro() == "kilted"
    monkeypatch.delenv("ROS_DISTRO")
    assert ros_distro() == "kilted"


def test_metadata_read_names_the_file_and_what_is_wrong(tmp_path):
    with pytest.raises(BagError) as caught:
        BagMetadata.read(tmp_path)
    assert str(caught.value) == (f"{tmp_path}: no metadata.yaml (not a bag, or cut short: try "
                                 f"'kite-bag recover {tmp_path}')")
    path = tmp_path / "metadata.yaml"
    for text in ("- 1\n- 2\n", "other: {}\n", "rosbag2_bagfile_information: 3\n"):
        path.write_text(text, encoding="utf-8")
        with pytest.raises(BagError) as caught:
            BagMetadata.read(tmp_path)
        assert str(caught.value) == f"{path}: no 'rosbag2_bagfile_information' mapping"
    path.write_text("rosbag2_bagfile_information:\n  version: 10\n", encoding="utf-8")
    with pytest.raises(BagError) as caught:
        BagMetadata.read(tmp_path)
    assert str(caught.value) == f"{path}: metadata version 10 not supported (4..9)"
    path.write_text("rosbag2_bagfile_information:\n  version: 9\n", encoding="utf-8")
    with pytest.raises(BagError) as caught:
        BagMetadata.read(tmp_path)
    assert str(caught.value).startswith(f"{path}: malformed metadata: KeyError(")
    assert BAG.write(tmp_path) == path
    assert BagMetadata.read(tmp_path) == BAG


def test_metadata_from_a_mapping_says_metadata_where_no_file_is_named():
    with pytest.raises(BagError) as caught:
        BagMetadata.from_dict({})
    assert str(caught.value) == "metadata: malformed metadata: KeyError('version')"
    with pytest.raises(BagError) as caught:
        BagMetadata.from_dict({"version": 3})
    assert str(caught.value) == "metadata: metadata version 3 not supported (4..9)"


def test_metadata_reads_back_a_topics_format_profiles_and_no_hash_at_version_4():
    topic = TopicInformation(TopicMetadata("/wind", "std_msgs/msg/Float64", "ros1",
                                           QosProfiles((ODD,)), ""), 1)
    old = BagMetadata("mcap", [], 0, 0, 1, [topic], [], ros_distro="humble", version=4)
    assert BagMetadata.from_dict(old.to_dict()) == old
    assert BagMetadata.from_dict({**old.to_dict(), "version": "4"}).version == 4


def test_sizes_are_bytes_then_binary_units_to_one_decimal():
    from kite_ros.recording.cli import _human_size

    assert [_human_size(n) for n in (0, 1023, 1024, 1536, 1024**2 - 1, 1024**2, 5 * 1024**3,
                                     1024**4)] == [
        "0 B", "1023 B", "1.0 KiB", "1.5 KiB", "1024.0 KiB", "1.0 MiB", "5.0 GiB", "1024.0 GiB"]


# --- bag.py: the writer's checks, its files and their spans, split bags (small and fast) ---

STRING = "std_msgs/msg/String"


def _two_plugins(monkeypatch):
    """The storage table with a second row, a copy of MCAP's under another name and extension."""
    import dataclasses


    copy = dataclasses.replace(bag_module.MCAP, identifier="mcap_copy", extension=".mcx")
    monkeypatch.setitem(bag_module.STORAGE_PLUGINS, copy.identifier, copy)
    return copy


def test_an_unknown_storage_names_every_supported_one(tmp_path, monkeypatch):
    _two_plugins(monkeypatch)
    with pytest.raises(BagError) as caught:
        storage_plugin("sqlite3")
    assert str(caught.value) == "storage 'sqlite3' is not supported (supported: mcap, mcap_copy)"
    (tmp_path / "run.db3").write_bytes(b"")
    with pytest.raises(BagError) as caught:
        BagReader(tmp_path / "run.db3")
    assert str(caught.value) == (f"{tmp_path / 'run.db3'}: not a storage file of a supported "
                                 "format (.mcap, .mcx)")


def test_the_writer_refuses_a_negative_limit_and_a_path_that_is_taken(tmp_path):
    for limits in ({"max_bag_size": -1}, {"max_bag_duration_ns": -1}):
        with pytest.raises(BagError) as caught:
            BagWriter(tmp_path / "negative", **limits)
        assert str(caught.value) == (f"{tmp_path / 'negative'}: max_bag_size and "
                                     "max_bag_duration must be >= 0")
    (tmp_path / "file").write_text("x")
    (tmp_path / "full").mkdir()
    (tmp_path / "full" / "x").write_text("x")
    for taken in ("file", "full"):
        with pytest.raises(BagError) as caught:
            BagWriter(tmp_path / taken)
        assert str(caught.value) == (f"{tmp_path / taken} exists already and is not an empty "
                                     "directory")


def test_the_writer_takes_an_empty_directory_and_makes_missing_parents(tmp_path):
    (tmp_path / "empty").mkdir()
    for path in (tmp_path / "empty", tmp_path / "a" / "b" / "run"):
        with BagWriter(path) as writer:
            assert (writer.max_bag_size, writer.max_bag_duration_ns) == (0, 0)
        assert {p.name for p in path.iterdir()} == {f"{path.name}_0.mcap", "metadata.yaml"}
    with BagWriter(tmp_path / "limits", max_bag_size=5, max_bag_duration_ns=7) as writer:
        assert (writer.max_bag_size, writer.max_bag_duration_ns) == (5, 7)


def test_an_empty_bag_and_one_from_log_time_0_start_at_0(tmp_path):
    with BagWriter(tmp_path / "empty") as writer:
        writer.add_topic("/status", STRING)
    metadata = writer.metadata()
    assert (metadata.starting_time_ns, metadata.duration_ns, metadata.message_count) == (0, 0, 0)
    assert metadata.files == [FileInformation("empty_0.mcap", 0, 0, 0)]
    with BagWriter(tmp_path / "zero") as writer:
        writer.add_topic("/status", STRING)
        for log_ns in (5, 0, 9):
            writer.write("/status", b"\x00\x01\x00\x00", log_ns)
    metadata = writer.metadata()
    assert (metadata.starting_time_ns, metadata.duration_ns) == (0, 9)
    assert metadata.files == [FileInformation("zero_0.mcap", 0, 9, 3)]
    with BagReader(tmp_path / "zero") as reader:  # no publish time given: 0
        assert [(m.log_time_ns, m.publish_time_ns) for m in reader.messages()] == [
            (0, 0), (5, 0), (9, 0)]


def test_a_topics_serialization_format_is_kept(tmp_path):
    with BagWriter(tmp_path / "run") as writer:
        assert writer.add_topic("/status", STRING, serialization_format="json"
                                ).serialization_format == "json"
        writer.write("/status", b"{}", 1)
    with BagReader(tmp_path / "run") as reader:
        assert reader.topic("/status").metadata.serialization_format == "json"


def _split_by(path, times, **limits):
    """A bag of two topics (the second never written) split by ``limits``; its metadata."""
    with BagWriter(path, chunk_size=1, **limits) as writer:
        writer.add_topic("/status", STRING)
        writer.add_topic("/quiet", "std_msgs/msg/Float64")
        for log_ns in times:
            writer.write("/status", log_ns.to_bytes(8, "little"), log_ns, log_ns - 1)
    return writer.metadata()


def _check_split(path, metadata, files):
    """The bag's files, each a complete MCAP with both topics, as ``files`` lists them."""
    assert metadata.files == files
    assert metadata.relative_file_paths == [f.path for f in files]
    assert BagMetadata.read(path) == metadata
    for file in files:
        with open(path / file.path, "rb") as stream:
            summary = make_reader(stream, validate_crcs=True).get_summary()
            assert sorted(c.topic for c in summary.channels.values()) == ["/quiet", "/status"]
            assert summary.statistics.message_count == file.message_count
            assert next(iter(summary.metadata_indexes)).name == "rosbag2"
    with BagReader(path) as reader:
        assert [(m.log_time_ns, m.publish_time_ns, m.data) for m in reader.messages()] == [
            (t, t - 1, t.to_bytes(8, "little")) for file in files
            for t in range(file.starting_time_ns, file.starting_time_ns + file.duration_ns + 1)
            if t in TIMES]


TIMES = (10, 11, 19, 20, 29, 30, 31)


def test_a_bag_splits_when_a_message_is_max_bag_duration_after_the_files_first(tmp_path):
    metadata = _split_by(tmp_path / "run", TIMES, max_bag_duration_ns=10)
    _check_split(tmp_path / "run", metadata, [
        FileInformation("run_0.mcap", 10, 9, 3), FileInformation("run_1.mcap", 20, 9, 2),
        FileInformation("run_2.mcap", 30, 1, 2)])
    assert (metadata.starting_time_ns, metadata.duration_ns, metadata.message_count) == (10, 21, 7)


def test_a_bag_splits_when_its_file_has_reached_max_bag_size(tmp_path):
    # chunk_size=1: each message is a chunk, written at once, so the size after the first
    # message of a file is the same in every file; at exactly that size the file is full.
    with BagWriter(tmp_path / "probe", chunk_size=1) as probe:
        probe.add_topic("/status", STRING)
        probe.add_topic("/quiet", "std_msgs/msg/Float64")
        probe.write("/status", (10).to_bytes(8, "little"), 10, 9)
        one = probe._storage.size
    metadata = _split_by(tmp_path / "run", TIMES[:3], max_bag_size=one)
    _check_split(tmp_path / "run", metadata, [
        FileInformation("run_0.mcap", 10, 0, 1), FileInformation("run_1.mcap", 11, 0, 1),
        FileInformation("run_2.mcap", 19, 0, 1)])
    metadata = _split_by(tmp_path / "bigger", TIMES[:3], max_bag_size=one + 1)
    assert [f.message_count for f in metadata.files] == [2, 1]


def test_a_bag_in_several_files_reads_as_one(tmp_path):
    with BagWriter(tmp_path / "run", chunk_size=1, max_bag_duration_ns=3) as writer:
        for topic in ("/a", "/b"):
            writer.add_topic(topic, STRING)
        for log_ns in range(1, 7):
            for topic in ("/a", "/b"):
                writer.write(topic, topic.encode() + bytes([log_ns]), log_ns)
    assert [f.message_count for f in writer.metadata().files] == [6, 6]
    with BagReader(tmp_path / "run") as reader:
        assert (reader.message_count, reader.start_time_ns, reader.end_time_ns) == (12, 1, 6)
        assert [(t.name, t.message_count) for t in reader.topics] == [("/a", 6), ("/b", 6)]
        for selected in (["/b"], ["/a"], ["/a", "/b"]):
            assert [(m.topic, m.log_time_ns) for m in reader.messages(selected)] == [
                (topic, t) for t in range(1, 7) for topic in ("/a", "/b") if topic in selected]
        with pytest.raises(BagError) as caught:
            reader.messages(["/c"])
        assert str(caught.value) == f"{tmp_path / 'run'}: no topic /c (the bag has: /a, /b)"


def test_an_empty_bag_reads_as_empty_from_its_directory_and_its_file(tmp_path):
    BagWriter(tmp_path / "empty").close()
    for path in (tmp_path / "empty", tmp_path / "empty" / "empty_0.mcap"):
        with BagReader(path) as reader:
            assert (reader.message_count, reader.start_time_ns, reader.end_time_ns,
                    reader.duration_ns, reader.topics) == (0, 0, 0, 0, [])
            assert list(reader.messages()) == []
            with pytest.raises(BagError) as caught:
                reader.topic("/a")
            assert str(caught.value) == f"{path}: no topic /a (the bag has: none)"
            assert (reader.metadata is None) == path.is_file()


def test_a_closed_bag_takes_no_topic_and_closes_again_as_it_was(tmp_path):
    writer = BagWriter(tmp_path / "run")
    writer.add_topic("/a", STRING)
    first = writer.close()
    with pytest.raises(BagError) as caught:
        writer.add_topic("/b", STRING)
    assert str(caught.value) == f"{tmp_path / 'run'}: bag is closed"
    (tmp_path / "run" / "metadata.yaml").unlink()
    assert writer.close() == first
    assert not (tmp_path / "run" / "metadata.yaml").exists()  # not written a second time



def test_a_bag_stays_closed_however_often_it_is_closed_and_a_failed_one_once_closed(
        tmp_path, monkeypatch):
    import errno

    from kite_ros.recording import storage_mcap
    from kite_ros.recording.errors import StorageWriteError

    writer = BagWriter(tmp_path / "run")
    writer.add_topic("/a", STRING)
    first = writer.close()
    (tmp_path / "run" / "metadata.yaml").unlink()
    for _ in range(2):  # the second and third close: nothing written, still closed
        assert writer.close() == first
        assert not (tmp_path / "run" / "metadata.yaml").exists()
        with pytest.raises(BagError) as caught:
            writer.add_topic("/b", STRING)
        assert str(caught.value) == f"{tmp_path / 'run'}: bag is closed"
    # A failed bag refuses with its failure until it is closed; closed, it is closed.
    failing = BagWriter(tmp_path / "full", chunk_size=1)
    failing.add_topic("/a", STRING)

    def full(fd, data):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(storage_mcap.os, "write", full)
    with pytest.raises(StorageWriteError):
        failing.write("/a", b"lost", 1)
    monkeypatch.undo()
    failing.close()
    for _ in range(2):
        with pytest.raises(BagError) as caught:
            failing.add_topic("/b", STRING)
        assert type(caught.value) is BagError
        assert str(caught.value) == f"{tmp_path / 'full'}: bag is closed"
        failing.close()

def test_a_full_disk_fails_the_bag_which_then_writes_nothing(tmp_path, monkeypatch):
    import errno

    from kite_ros.recording import storage_mcap
    from kite_ros.recording.errors import StorageWriteError

    writer = BagWriter(tmp_path / "run", chunk_size=1)
    writer.add_topic("/a", STRING)
    writer.write("/a", b"kept", 1)
    size = writer._storage.size

    def full(fd, data):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(storage_mcap.os, "write", full)
    message = f"cannot write {tmp_path / 'run' / 'run_0.mcap'}: No space left on device"
    with pytest.raises(StorageWriteError) as caught:
        writer.write("/a", b"lost", 2)
    assert str(caught.value) == message and writer.failed is caught.value
    for call in (lambda: writer.write("/a", b"lost", 3), writer.flush, writer.split,
                 lambda: writer.add_topic("/b", STRING)):
        with pytest.raises(StorageWriteError) as again:
            call()
        assert again.value is caught.value
    monkeypatch.undo()
    assert writer.close().message_count == 1  # no error: the bag is left as it is
    assert writer.close().message_count == 1
    assert sorted(p.name for p in (tmp_path / "run").iterdir()) == ["run_0.mcap"]
    assert (tmp_path / "run" / "run_0.mcap").stat().st_size == size


# --- bag.recover and storage_mcap.salvage on small files, every count of the report ---

PROFILES = QosProfiles((ODD,))


def _chunks(path):
    """[(start offset, end offset, [(topic, log_ns, publish_ns, data)])] of each chunk."""
    from mcap.data_stream import ReadDataStream
    from mcap.records import Chunk, Message
    from mcap.stream_reader import breakup_chunk

    with open(path, "rb") as stream:
        summary = make_reader(stream).get_summary()
        topic_of = {cid: ch.topic for cid, ch in summary.channels.items()}
        out = []
        for index in summary.chunk_indexes:
            stream.seek(index.chunk_start_offset + 9)
            records = breakup_chunk(Chunk.read(ReadDataStream(stream)))
            out.append((index.chunk_start_offset, index.chunk_start_offset + index.chunk_length,
                        [(topic_of[r.channel_id], r.log_time, r.publish_time, r.data)
                         for r in records if isinstance(r, Message)]))
    return out


def _small_bag(path, times, **options):
    """Two topics, /a (ODD's QoS, a hash given) and /b, one message of each at every time."""
    with BagWriter(path, chunk_size=1, compression="none", **options) as writer:
        writer.add_topic("/a", STRING, PROFILES, type_description_hash="RIHS01_aa")
        writer.add_topic("/b", "std_msgs/msg/Float64")
        for log_ns in times:
            for topic in ("/a", "/b"):
                writer.write(topic, topic.encode() + log_ns.to_bytes(4, "little"), log_ns,
                             log_ns - 7)
    return writer


def _damage(path, chunk):
    """Flip one byte of the last message in ``chunk`` (start, end, …): its CRC fails."""
    data = bytearray(path.read_bytes())
    data[chunk[1] - 1] ^= 0xFF
    path.write_bytes(bytes(data))


def test_recover_rebuilds_a_cut_file_in_place_with_every_topic_as_it_was(tmp_path):
    bag = tmp_path / "run"
    _small_bag(bag, range(10, 20))
    file = bag / "run_0.mcap"
    chunks = _chunks(file)
    kept = [m for *_, messages in chunks[:6] for m in messages]
    _damage(file, chunks[2])
    lost = chunks[2][2]
    cut = chunks[6][0] + 5
    file.write_bytes(file.read_bytes()[:cut])
    (bag / "metadata.yaml").unlink()
    report = bag_module.recover(bag, compression="none")
    expected = [m for m in kept if m not in lost]
    assert (report.bag, report.recovered_messages, report.damaged_chunks,
            report.truncated_at, report.originals) == (
        bag, len(expected), 1, chunks[6][0], [bag / "run_0.mcap.orig"])
    assert report.complete_chunks == 5
    assert report.topics == {"/a": sum(m[0] == "/a" for m in expected),
                             "/b": sum(m[0] == "/b" for m in expected)}
    assert sorted(p.name for p in bag.iterdir()) == ["metadata.yaml", "run_0.mcap",
                                                     "run_0.mcap.orig"]
    assert (bag / "run_0.mcap.orig").stat().st_size == cut
    with BagReader(bag) as reader:
        assert [(m.topic, m.log_time_ns, m.publish_time_ns, m.data)
                for m in reader.messages()] == expected
        a, b = reader.topics
        assert (a.name, a.type, a.metadata.offered_qos_profiles,
                a.metadata.type_description_hash) == ("/a", STRING, PROFILES, "RIHS01_aa")
        assert (b.name, b.type, b.metadata.offered_qos_profiles) == (
            "/b", "std_msgs/msg/Float64", QosProfiles())
        assert reader.definitions()[STRING] == message_definition(STRING)
    with open(bag / "run_0.mcap", "rb") as stream:  # the compression asked for
        summary = make_reader(stream).get_summary()
        assert {index.compression for index in summary.chunk_indexes} == {""}


def test_recover_sums_the_report_over_the_files_of_a_bag_that_was_split(tmp_path):
    bag = tmp_path / "run"
    _small_bag(bag, range(10, 16), max_bag_duration_ns=3)
    files = [bag / "run_0.mcap", bag / "run_1.mcap"]
    chunks = [_chunks(file) for file in files]
    assert [len(c) for c in chunks] == [6, 6]
    _damage(files[0], chunks[0][1])
    _damage(files[1], chunks[1][4])
    cut = chunks[0][5][0] + 2  # the first file cut in its last chunk, the second one whole
    files[0].write_bytes(files[0].read_bytes()[:cut])
    (bag / "metadata.yaml").unlink()
    output = tmp_path / "out"
    report = bag_module.recover(bag, output=output)
    intact = chunks[0][:1] + chunks[0][2:5] + chunks[1][:4] + chunks[1][5:]
    expected = [m for *_, messages in intact for m in messages]
    assert (report.bag, report.originals, report.recovered_messages, report.complete_chunks,
            report.damaged_chunks, report.truncated_at) == (
        output, files, len(expected), len(intact), 2, chunks[0][5][0])
    assert report.topics == {"/a": sum(m[0] == "/a" for m in expected),
                             "/b": sum(m[0] == "/b" for m in expected)}
    assert sorted(p.name for p in bag.iterdir()) == ["run_0.mcap", "run_1.mcap"]
    with BagReader(output) as reader:
        assert reader.storage_paths == [output / "out_0.mcap"]
        assert [(m.topic, m.log_time_ns, m.publish_time_ns, m.data)
                for m in reader.messages()] == expected


def test_recover_refuses_a_staging_directory_or_originals_left_behind(tmp_path):
    bag = tmp_path / "run"
    _small_bag(bag, range(10, 13))
    (bag / ".recovering").mkdir()
    with pytest.raises(BagError) as caught:
        bag_module.recover(bag)
    assert str(caught.value) == f"{bag / '.recovering'} exists: remove it first"
    (bag / ".recovering").rmdir()
    (bag / "run_0.mcap.orig").write_bytes(b"")
    with pytest.raises(BagError) as caught:
        bag_module.recover(bag)
    assert str(caught.value) == (f"{bag / 'run_0.mcap.orig'} exists: a recovery was started "
                                 "before; move it away first")


def test_a_failed_recovery_leaves_an_empty_output_it_was_given_and_removes_one_it_made(tmp_path):
    bag = tmp_path / "run"
    bag.mkdir()
    (bag / "run_0.mcap").write_bytes(MAGIC_BYTES)  # a header, then nothing
    for made in (False, True):
        output = tmp_path / f"out{made}"
        if not made:
            output.mkdir()
        with pytest.raises(BagError) as caught:
            bag_module.recover(bag, output=output)
        assert str(caught.value) == f"{bag / 'run_0.mcap'}: no intact topic or message to recover"
        assert output.exists() is not made
        if not made:
            assert list(output.iterdir()) == []
    with pytest.raises(BagError):
        bag_module.recover(bag)
    assert sorted(p.name for p in bag.iterdir()) == ["run_0.mcap"]



def test_recover_refuses_an_output_that_is_a_file_or_holds_files_and_leaves_it_as_it_was(
        tmp_path):
    bag = tmp_path / "run"
    _small_bag(bag, range(10, 13))
    (tmp_path / "file").write_text("mine")
    (tmp_path / "full").mkdir()
    (tmp_path / "full" / "notes.txt").write_text("mine too")
    for taken in ("file", "full"):
        with pytest.raises(BagError) as caught:
            bag_module.recover(bag, output=tmp_path / taken)
        assert str(caught.value) == (f"{tmp_path / taken} exists already and is not an empty "
                                     "directory")
    assert (tmp_path / "file").read_text() == "mine"
    assert [p.name for p in (tmp_path / "full").iterdir()] == ["notes.txt"]
    assert (tmp_path / "full" / "notes.txt").read_text() == "mine too"
    assert sorted(p.name for p in bag.iterdir()) == ["metadata.yaml", "run_0.mcap"]

MAGIC_BYTES = bytes([137, 77, 67, 65, 80, 48, 13, 10])


# --- cli.py: kite-bag info's whole text, the Clock decoding's edges, check and recover ---

CLOCK = "rosgraph_msgs/msg/Clock"
WALL0 = 1_700_000_000_123_456_789  # Nov 14 2023 22:13:20.123 UTC


def _clock(ns, order="little"):
    """A CDR Clock: the encapsulation header of ``order``, then int32 sec, uint32 nanosec."""
    sec, nanosec = divmod(ns, 10**9)
    header = b"\x00\x01\x00\x00" if order == "little" else b"\x00\x00\x00\x00"
    return (header + sec.to_bytes(4, order, signed=True)
            + nanosec.to_bytes(4, order))


def test_a_stamp_is_utc_to_the_millisecond_and_the_nanoseconds_since_the_epoch(monkeypatch):
    import time

    from kite_ros.recording.cli import _stamp

    monkeypatch.setenv("TZ", "Asia/Tokyo")  # not the machine's zone: UTC all the same
    time.tzset()
    try:
        assert _stamp(WALL0) == "Nov 14 2023 22:13:20.123 (1700000000.123456789)"
        # 0.999999999 s is 1.000000 s as a float's microseconds: the second is not rounded up
        assert _stamp(999_999_999) == "Jan 01 1970 00:00:00.999 (0.999999999)"
        assert _stamp(WALL0 + 876_543_210) == "Nov 14 2023 22:13:20.999 (1700000000.999999999)"
    finally:
        monkeypatch.undo()
        time.tzset()


def test_kite_bag_info_prints_ros2_bag_infos_text(tmp_path, monkeypatch, capsys):
    from kite_ros.recording.cli import _human_size, main

    monkeypatch.setenv("ROS_DISTRO", "jazzy")
    bag = tmp_path / "run"
    with BagWriter(bag, max_bag_duration_ns=10**9) as writer:
        writer.add_topic(CLOCK_TOPIC, CLOCK)
        writer.add_topic("/kite/altitude", "std_msgs/msg/Float64")
        for k in range(3):  # sim time 1.5 s, 2.0 s, 2.5 s at 1.2 s of wall time each
            writer.write(CLOCK_TOPIC, _clock(1_500_000_000 + k * 500_000_000),
                         WALL0 + k * 1_200_000_000)
        writer.write("/kite/altitude", bytes(12), WALL0 + 5)
    size = _human_size(sum(p.stat().st_size for p in writer.storage_paths))
    assert main(["info", str(bag)]) == 0
    assert capsys.readouterr().out == (
        "Files:             run_0.mcap\n"
        "                   run_1.mcap\n"
        "                   run_2.mcap\n"
        f"Bag size:          {size}\n"
        "Storage id:        mcap\n"
        "ROS Distro:        jazzy\n"
        "Duration:          2.400000000s\n"
        "Sim duration:      1.000000000s (/clock 1.500000000 s to 2.500000000 s; Duration is "
        "wall clock)\n"
        "Start:             Nov 14 2023 22:13:20.123 (1700000000.123456789)\n"
        "End:               Nov 14 2023 22:13:22.523 (1700000002.523456789)\n"
        "Messages:          4\n"
        "Topic information: Topic: /clock         | Type: rosgraph_msgs/msg/Clock | Count: 3 | "
        "Serialization Format: cdr\n"
        "                   Topic: /kite/altitude | Type: std_msgs/msg/Float64 | Count: 1 | "
        "Serialization Format: cdr\n")
    assert main(["info", str(bag / "run_1.mcap")]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0] == "Files:             run_1.mcap"
    assert lines[3] == "ROS Distro:        unknown"  # a storage file alone has no metadata
    assert lines[5] == ("Sim duration:      0.000000000s (/clock 2.000000000 s to 2.000000000 s; "
                        "Duration is wall clock)")
    BagWriter(tmp_path / "empty").close()
    assert main(["info", str(tmp_path / "empty")]) == 0
    assert capsys.readouterr().out.splitlines()[-2:] == ["Messages:          0",
                                                         "Topic information: "]


CLOCK_TOPIC = "/clock"


def test_a_clock_is_refused_unless_its_header_is_cdrs_and_its_nanoseconds_are_under_a_second():
    from kite_ros.recording.cli import clock_ns

    body = (7).to_bytes(4, "little") + (5).to_bytes(4, "little")
    for header in (b"\x00\x02\x00\x00", b"\x01\x01\x00\x00", b"\x01\x00\x00\x00"):
        with pytest.raises(BagError) as caught:
            clock_ns(header + body)
        assert str(caught.value) == "/clock: 12-byte message is not a CDR Clock"
    assert clock_ns(b"\x00\x01\x07\x00" + body) == 7 * 10**9 + 5  # options: any bytes
    for order in ("little", "big"):
        assert clock_ns(_clock(-3 * 10**9 + 999_999_999, order)) == -2_000_000_001
        header = b"\x00\x01\x00\x00" if order == "little" else b"\x00\x00\x00\x00"
        for nanosec in (10**9, 2**31, 2**32 - 1):  # uint32: never negative
            with pytest.raises(BagError) as caught:
                clock_ns(header + bytes(4) + nanosec.to_bytes(4, order))
            assert str(caught.value) == f"/clock: nanosec {nanosec} out of range"


def test_the_sim_duration_needs_a_clock_topic_of_clocks_with_a_message(tmp_path, capsys):
    from kite_ros.recording.cli import main

    cases = {"other_name": [("/sim_clock", CLOCK, _clock(10**9))],
             "other_type": [(CLOCK_TOPIC, "std_msgs/msg/Float64", bytes(12))],
             "no_message": [(CLOCK_TOPIC, CLOCK, None)]}
    for name, topics in cases.items():
        with BagWriter(tmp_path / name) as writer:
            for topic, type_name, data in topics:
                writer.add_topic(topic, type_name)
                if data is not None:
                    writer.write(topic, data, WALL0)
        assert main(["info", str(tmp_path / name)]) == 0
        assert "Sim duration" not in capsys.readouterr().out, name


def _help(capsys, *argv):
    from kite_ros.recording.cli import main

    with pytest.raises(SystemExit) as caught:
        main([*argv, "--help"])
    assert caught.value.code == 0
    return capsys.readouterr().out


def test_kite_bags_help_names_the_command_its_verbs_and_their_arguments(capsys, monkeypatch):
    monkeypatch.setenv("COLUMNS", "100")  # argparse wraps at the terminal's width
    assert _help(capsys) == (
        "usage: kite-bag [-h] {info,check,recover} ...\n\n"
        "``kite-bag``: inspect and repair bags from the command line.\n\n"
        "positional arguments:\n  {info,check,recover}\n"
        "    info                print a bag's topics, counts and time range\n"
        "    check               read every message, verifying chunk CRCs\n"
        "    recover             rebuild a bag cut short, from its complete chunks\n\n"
        "options:\n  -h, --help            show this help message and exit\n")
    for verb in ("info", "check"):
        assert _help(capsys, verb) == (
            f"usage: kite-bag {verb} [-h] bag\n\npositional arguments:\n"
            "  bag         bag directory (or its .mcap file)\n\n"
            "options:\n  -h, --help  show this help message and exit\n")
    assert _help(capsys, "recover") == (
        "usage: kite-bag recover [-h] [--compression {zstd,lz4,none}] [--output DIR] bag\n\n"
        "positional arguments:\n  bag                   bag directory (or its .mcap file)\n\n"
        "options:\n  -h, --help            show this help message and exit\n"
        "  --compression {zstd,lz4,none}\n"
        "  --output DIR          write the recovered bag to this new directory and leave the "
        "original as it\n                        is (default: in place, the original kept as "
        "*.orig)\n")


def test_kite_bag_check_and_recover_say_what_they_did(tmp_path, capsys):
    from kite_ros.recording.cli import main

    bag = tmp_path / "run"
    _small_bag(bag, range(10, 14))
    assert main(["check", str(bag)]) == 0
    assert capsys.readouterr().out == f"{bag}: 8 messages, all chunks intact\n"
    file = bag / "run_0.mcap"
    chunks = _chunks(file)
    file.write_bytes(file.read_bytes()[:chunks[-1][0] + 3])
    (bag / "metadata.yaml").unlink()
    kept = sum(len(messages) for *_, messages in chunks[:-1])
    assert main(["recover", str(bag), "--output", str(tmp_path / "out")]) == 0
    assert capsys.readouterr().out == (
        f"recovered {kept} messages on 2 topics from {len(chunks) - 1} complete chunks (file "
        f"cut at byte {chunks[-1][0]}; 0 damaged chunks skipped) into {tmp_path / 'out'}; "
        "original left as it was\n")
    whole = len(_chunks(tmp_path / "out" / "out_0.mcap"))
    assert main(["recover", str(tmp_path / "out" / "out_0.mcap"), "--compression", "lz4"]) == 0
    assert capsys.readouterr().out == (
        f"recovered {kept} messages on 2 topics from {whole} complete chunks (file "
        f"ended on a record boundary; 0 damaged chunks skipped) into {tmp_path / 'out'}; "
        "original kept as out_0.mcap.orig\n")
    with open(tmp_path / "out" / "out_0.mcap", "rb") as stream:
        summary = make_reader(stream).get_summary()
        assert {index.compression for index in summary.chunk_indexes} == {"lz4"}


def test_kite_bag_recover_in_place_names_every_original_of_a_bag_in_two_files(tmp_path, capsys):
    from kite_ros.recording.cli import main

    bag = tmp_path / "run"
    _small_bag(bag, range(10, 16), max_bag_duration_ns=3)
    files = [bag / "run_0.mcap", bag / "run_1.mcap"]
    chunks = [_chunks(file) for file in files]
    assert [len(c) for c in chunks] == [6, 6]
    files[0].write_bytes(files[0].read_bytes()[:chunks[0][5][0] + 2])
    (bag / "metadata.yaml").unlink()
    intact = chunks[0][:5] + chunks[1]
    kept = sum(len(messages) for *_, messages in intact)
    assert main(["recover", str(bag), "--compression", "none"]) == 0
    assert capsys.readouterr().out == (
        f"recovered {kept} messages on 2 topics from {len(intact)} complete chunks (file cut at "
        f"byte {chunks[0][5][0]}; 0 damaged chunks skipped) into {bag}; original kept as "
        "run_0.mcap.orig, run_1.mcap.orig\n")
    assert sorted(p.name for p in bag.iterdir()) == [
        "metadata.yaml", "run_0.mcap", "run_0.mcap.orig", "run_1.mcap.orig"]


# --- storage_mcap.py: the writer's and reader's errors, unbuffered writes, salvage's edges ---


def test_the_mcap_writer_refuses_a_compression_a_chunk_size_and_a_path_it_cannot_take(tmp_path):
    from kite_ros.recording.storage_mcap import McapStorageWriter

    for options, message in (
            ({"compression": "gzip"},
             "compression must be one of ['lz4', 'none', 'zstd'], got 'gzip'"),
            ({"chunk_size": 0}, "chunk_size must be positive, got 0"),
            ({"chunk_size": -5}, "chunk_size must be positive, got -5")):
        with pytest.raises(BagError) as caught:
            McapStorageWriter(tmp_path / "a.mcap", **options)
        assert str(caught.value) == message
        assert not (tmp_path / "a.mcap").exists()
    McapStorageWriter(tmp_path / "a.mcap", chunk_size=1).close("")
    with pytest.raises(BagError) as caught:
        McapStorageWriter(tmp_path / "a.mcap")
    assert str(caught.value) == f"{tmp_path / 'a.mcap'} exists already"
    with pytest.raises(BagError) as caught:
        McapStorageWriter(tmp_path / "none" / "a.mcap")
    assert str(caught.value) == (f"cannot create {tmp_path / 'none' / 'a.mcap'}: No such file "
                                 "or directory")


def test_the_writers_message_append_writes_the_bytes_mcaps_add_message_writes(tmp_path):
    """The same messages through the storage's own append and through mcap's ``add_message``.

    Three topics, log times out of order (the statistics' and each chunk's start and end),
    published at other times, empty and odd-sized data, chunks that close mid-run (zstd and
    none): the two files are the same bytes, and mcap's reader gives the messages back.
    """
    def write(path, own):
        with BagWriter(path, chunk_size=300, compression=compression) as writer:
            writer.add_topic("/a", STRING, PROFILES, type_description_hash="RIHS01_aa")
            writer.add_topic("/b", "std_msgs/msg/Float64")
            writer.add_topic("/c", "std_msgs/msg/Float64")
            storage = writer._storage
            if not own:
                storage._add_message = storage._writer.add_message
            for k, log_ns in enumerate([50, 20, 70, 70, 10, 90, 30, 2**64 - 1, 0] * 6):
                writer.write(("/a", "/b", "/c")[k % 3], bytes(range(k % 13)) * (k % 5),
                             log_ns, (log_ns * 7 + k) % 2**64)
        return (path / "run_0.mcap").read_bytes()

    for compression in ("zstd", "none"):
        own = write(tmp_path / compression / "own" / "run", True)
        theirs = write(tmp_path / compression / "mcap" / "run", False)
        assert own == theirs, compression
        with open(tmp_path / compression / "own" / "run" / "run_0.mcap", "rb") as stream:
            reader = make_reader(stream)
            assert reader.get_summary().statistics.chunk_count > 2
            assert len(list(reader.iter_messages())) == 54


def test_a_writer_without_the_private_state_the_append_knows_falls_back_to_add_message(
        tmp_path, monkeypatch):
    from kite_ros.recording import storage_mcap

    def missing(self, writer, chunk_size):
        raise AttributeError("'Writer' object has no attribute '_Writer__chunk_builder'")

    monkeypatch.setattr(storage_mcap._MessageAppender, "__init__", missing)
    with BagWriter(tmp_path / "w", chunk_size=64) as writer:
        assert writer._storage._add_message == writer._storage._writer.add_message
        writer.add_topic("/a", "std_msgs/msg/Float64")
        for k in range(10):
            writer.write("/a", bytes([k]) * 20, k, k)
    with BagReader(tmp_path / "w") as reader:
        assert [m.data for m in reader.messages()] == [bytes([k]) * 20 for k in range(10)]


def test_numpy_integer_times_are_written_as_ints_and_the_bag_closes(tmp_path):
    import numpy as np

    with BagWriter(tmp_path / "w") as writer:
        writer.add_topic("/a", "std_msgs/msg/Float64")
        writer.write("/a", b"x", np.int64(5), np.uint64(3))
        writer.write("/a", b"y", np.uint64(2**64 - 1), True)
    with BagReader(tmp_path / "w") as reader:
        assert [(m.log_time_ns, m.publish_time_ns) for m in reader.messages()] == [
            (5, 3), (2**64 - 1, 1)]
        assert (reader.start_time_ns, reader.end_time_ns) == (5, 2**64 - 1)


def test_a_write_the_kernel_takes_in_pieces_is_written_whole(tmp_path, monkeypatch):
    from kite_ros.recording import storage_mcap

    real = storage_mcap.os.write
    sizes = []

    def seven_bytes_at_a_time(fd, data):
        sizes.append(len(data))
        return real(fd, bytes(data[:7]))

    monkeypatch.setattr(storage_mcap.os, "write", seven_bytes_at_a_time)
    writer = _small_bag(tmp_path / "run", range(10, 13))
    monkeypatch.undo()
    assert max(sizes) > 7  # the writes were longer than the pieces
    assert writer.metadata().message_count == 6
    with BagReader(tmp_path / "run") as reader:
        assert [m.log_time_ns for m in reader.messages()] == [10, 10, 11, 11, 12, 12]
    assert (tmp_path / "run" / "run_0.mcap").stat().st_size == writer._storage._file.tell()


def test_the_mcap_reader_names_a_missing_a_foreign_a_cut_and_an_unfinished_file(tmp_path):
    from kite_ros.recording.storage_mcap import MAGIC, McapStorageReader

    missing = tmp_path / "missing.mcap"
    with pytest.raises(BagError) as caught:
        McapStorageReader(missing)
    assert str(caught.value) == f"cannot open {missing}: No such file or directory"
    cut = ("truncated MCAP file (no footer); 'kite-bag recover' rebuilds it from its complete "
           "chunks")
    _small_bag(tmp_path / "run", range(10, 12))
    whole = (tmp_path / "run" / "run_0.mcap").read_bytes()
    for name, data, message in (
            ("foreign", b"PK\x03\x04" + whole[4:], "not an MCAP file (bad magic)"),
            ("empty", b"", "not an MCAP file (bad magic)"),
            ("magic", MAGIC, cut), ("magic_twice", MAGIC + MAGIC[:7] + b"\x00", cut),
            ("cut", whole[:-1], cut)):
        path = tmp_path / f"{name}.mcap"
        path.write_bytes(data)
        with pytest.raises(BagError) as caught:
            McapStorageReader(path)
        assert str(caught.value) == f"{path}: {message}", name
    two = tmp_path / "two.mcap"  # header magic, footer magic, nothing between: mcap refuses it
    two.write_bytes(MAGIC + MAGIC)
    with pytest.raises(BagError) as caught:
        McapStorageReader(two)
    assert str(caught.value).startswith(f"{two}: corrupt MCAP file: ")


def test_an_mcap_file_without_statistics_is_refused(tmp_path):
    from mcap.writer import Writer

    from kite_ros.recording.storage_mcap import McapStorageReader

    path = tmp_path / "bare.mcap"
    with open(path, "wb") as stream:
        writer = Writer(stream, use_statistics=False)
        writer.start(profile="ros2", library="test")
        writer.finish()
    with pytest.raises(BagError) as caught:
        McapStorageReader(path)
    assert str(caught.value) == f"{path}: MCAP file has no summary/statistics section"


def test_salvage_refuses_a_file_shorter_than_the_magic_or_without_it(tmp_path):
    from kite_ros.recording.storage_mcap import MAGIC, salvage

    for data, message in ((MAGIC[:7], "not an MCAP file (shorter than its magic)"),
                          (b"", "not an MCAP file (shorter than its magic)"),
                          (b"\x00" + MAGIC[1:], "not an MCAP file (bad magic)")):
        path = tmp_path / "x.mcap"
        path.write_bytes(data)
        with pytest.raises(BagError) as caught:
            salvage(path, lambda *_: None, lambda *_: None)
        assert str(caught.value) == f"{path}: {message}"
    path.write_bytes(MAGIC)
    assert salvage(path, lambda *_: None, lambda *_: None) == SalvageReport()


def test_salvage_takes_records_outside_chunks_and_stops_at_a_cut_header(tmp_path):
    from mcap.writer import Writer

    from kite_ros.recording.storage_mcap import salvage

    path = tmp_path / "flat.mcap"
    with open(path, "wb") as stream:
        writer = Writer(stream, use_chunking=False)
        writer.start(profile="ros2", library="test")
        schema = writer.register_schema(name=STRING, encoding="ros2msg", data=b"string data\n")
        channel = writer.register_channel(topic="/a", message_encoding="cdr", schema_id=schema,
                                          metadata={"offered_qos_profiles": PROFILES.to_yaml(),
                                                    "topic_type_hash": "RIHS01_aa"})
        bare = writer.register_channel(topic="/b", message_encoding="json", schema_id=0)
        for log_ns, channel_id in ((5, channel), (6, bare), (7, channel)):
            writer.add_message(channel_id, log_ns, bytes([log_ns]), log_ns - 1)
        writer.finish()
    topics, messages = [], []
    data = path.read_bytes()
    report = salvage(path, lambda topic, definition: topics.append((topic, definition)),
                     messages.append)
    assert report == SalvageReport(messages=3, complete_chunks=0, damaged_chunks=0)
    assert topics == [
        (TopicMetadata("/a", STRING, "cdr", PROFILES, "RIHS01_aa"),
         MessageDefinition(STRING, "ros2msg", "string data\n")),
        (TopicMetadata("/b", "", "json", QosProfiles(), ""), MessageDefinition("", "", ""))]
    assert messages == [BagMessage("/a", b"\x05", 5, 4), BagMessage("/b", b"\x06", 6, 5),
                        BagMessage("/a", b"\x07", 7, 6)]
    offsets = _record_offsets(data)
    last_message = offsets[7]  # magic, header, schema, two channels, then the three messages
    for cut, truncated_at in ((last_message + 8, last_message), (last_message + 9, last_message),
                              (last_message, None)):
        path.write_bytes(data[:cut])
        report = salvage(path, lambda *_: None, lambda *_: None)
        assert (report.messages, report.truncated_at) == (2, truncated_at), cut


def _record_offsets(data):
    """Offsets of the records after the magic: opcode, 8-byte length, body."""
    offsets, offset = [0], 8
    while offset < len(data) - 8:
        offsets.append(offset)
        offset += 9 + int.from_bytes(data[offset + 1:offset + 9], "little")
    return offsets


def test_kite_bag_without_a_verb_is_a_usage_error(capsys):
    from kite_ros.recording.cli import main

    with pytest.raises(SystemExit) as caught:
        main([])
    assert caught.value.code == 2
    assert capsys.readouterr().err.endswith(
        "kite-bag: error: the following arguments are required: verb\n")


def test_an_mcap_file_is_rw_r__r__and_names_its_library(tmp_path):
    import stat
    from importlib.metadata import version

    import mcap

    umask = os.umask(0)
    try:
        _small_bag(tmp_path / "run", range(10, 12))
    finally:
        os.umask(umask)
    file = tmp_path / "run" / "run_0.mcap"
    assert stat.S_IMODE(file.stat().st_mode) == 0o644
    with open(file, "rb") as stream:
        header = make_reader(stream).get_header()
    assert (header.profile, header.library) == (
        "ros2", f"kite_ros {version('kite_ros')}; {mcap.writer.LIBRARY_IDENTIFIER}")


def test_topics_of_one_type_share_its_schema_and_each_chunk_is_counted(tmp_path):
    with BagWriter(tmp_path / "run", chunk_size=1) as writer:
        for topic in ("/a", "/b", "/c"):
            writer.add_topic(topic, STRING)
        writer.add_topic("/d", "std_msgs/msg/Float64")
        assert writer.chunk_count == 0
        for log_ns in range(10, 15):
            writer.write("/a", b"\x00\x01\x00\x00", log_ns)
        count = writer.chunk_count
    with open(tmp_path / "run" / "run_0.mcap", "rb") as stream:
        summary = make_reader(stream).get_summary()
    assert count == len(summary.chunk_indexes) == 5
    assert sorted(s.name for s in summary.schemas.values()) == ["std_msgs/msg/Float64", STRING]
    schema_of = {c.topic: c.schema_id for c in summary.channels.values()}
    assert schema_of["/a"] == schema_of["/b"] == schema_of["/c"] != schema_of["/d"]


def test_a_closed_mcap_file_takes_nothing_more_and_closes_again_as_a_no_op(tmp_path):
    from kite_ros.recording.storage_mcap import McapStorageWriter

    path = tmp_path / "a.mcap"
    storage = McapStorageWriter(path)
    storage.add_topic(TopicMetadata("/a", STRING), message_definition(STRING))
    storage.close("")
    size = path.stat().st_size
    for call in (lambda: storage.write("/a", b"", 1, 1), storage.flush,
                 lambda: storage.add_topic(TopicMetadata("/b", STRING),
                                           message_definition(STRING))):
        with pytest.raises(BagError) as caught:
            call()
        assert str(caught.value) == f"{path}: the storage file is closed"
    storage.close("again")
    assert path.stat().st_size == size


def test_a_damaged_chunk_is_found_when_its_messages_are_read(tmp_path):
    _small_bag(tmp_path / "run", range(10, 14))
    file = tmp_path / "run" / "run_0.mcap"
    _damage(file, _chunks(file)[1])
    with BagReader(tmp_path / "run") as reader:  # the summary is intact: it opens
        with pytest.raises(BagError) as caught:
            list(reader.messages())
        assert str(caught.value).startswith(f"{file}: corrupt MCAP data: ")


def test_an_empty_mcap_files_summary_is_zeros_and_a_bad_schema_text_is_salvaged_replaced(
        tmp_path):
    from mcap.writer import Writer

    from kite_ros.recording.protocol import StorageSummary
    from kite_ros.recording.storage_mcap import McapStorageReader, salvage

    BagWriter(tmp_path / "empty").close()
    with BagWriter(tmp_path / "topic") as writer:
        writer.add_topic("/a", STRING)
    for name, counts in (("empty", {}), ("topic", {"/a": 0})):
        reader = McapStorageReader(tmp_path / name / f"{name}_0.mcap")
        assert reader.summary() == StorageSummary(0, 0, 0, counts)
        reader.close()
    path = tmp_path / "latin1.mcap"
    with open(path, "wb") as stream:
        mcap_writer = Writer(stream, use_chunking=False)
        mcap_writer.start(profile="ros2", library="test")
        schema = mcap_writer.register_schema(name=STRING, encoding="ros2msg",
                                             data=b"# caf\xe9\nstring data\n")
        mcap_writer.register_channel(topic="/a", message_encoding="cdr", schema_id=schema)
        mcap_writer.finish()
    definitions = []
    salvage(path, lambda topic, definition: definitions.append(definition), lambda _: None)
    assert definitions == [MessageDefinition(STRING, "ros2msg", "# caf\ufffd\nstring data\n")]


def test_salvage_skips_a_message_of_an_unknown_channel_and_keeps_the_rest_of_its_chunk(tmp_path):
    from mcap.writer import Writer

    from kite_ros.recording.storage_mcap import salvage

    path = tmp_path / "unknown.mcap"
    with open(path, "wb") as stream:
        writer = Writer(stream)
        writer.start(profile="ros2", library="test")
        schema = writer.register_schema(name=STRING, encoding="ros2msg", data=b"string data\n")
        channel = writer.register_channel(topic="/a", message_encoding="cdr", schema_id=schema)
        for log_ns, channel_id in ((1, channel), (2, channel + 98), (3, channel)):
            writer.add_message(channel_id, log_ns, bytes([log_ns]), log_ns)
        writer.finish()
    messages = []
    assert salvage(path, lambda *_: None, messages.append) == SalvageReport(
        messages=2, complete_chunks=1, damaged_chunks=0)
    assert [m.log_time_ns for m in messages] == [1, 3]


def test_recover_keeps_the_definition_of_a_type_that_is_not_installed(tmp_path):
    custom = MessageDefinition("kite_mut/msg/Custom", "ros2msg", "float64 x\n")
    bag = tmp_path / "run"
    with BagWriter(bag, chunk_size=1) as writer:
        writer.add_topic("/x", custom.type_name, type_description_hash="RIHS01_cc",
                         definition=custom)
        for log_ns in (10, 11, 12):
            writer.write("/x", bytes(12), log_ns)
    (bag / "metadata.yaml").unlink()
    bag_module.recover(bag)
    with BagReader(bag) as reader:
        assert reader.definitions() == {custom.type_name: custom}
        assert reader.topic("/x").metadata.type_description_hash == "RIHS01_cc"
        assert reader.message_count == 3
