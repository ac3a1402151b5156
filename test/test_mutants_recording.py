"""kite_ros.recording against rosbag2's formats (against mutmut).

The QoS profiles as rosbag2 stores them: the version-9 mapping, key by key and in rosbag2's
order, durations as {sec, nsec} (``RMW_DURATION_INFINITE`` is {9223372036, 854775807}), the
version-8 integer policies as rmw's enum values (``rmw/types.h``), the channel metadata string
in block style as yaml-cpp writes it, and the errors a bad profile gives, by their messages.
The message definitions of a type that ships only ``.idl`` files, as rosbag2 writes them
(``ros2idl``: each file after its delimiter, the includes after the file that includes them).
``metadata.yaml`` as rosbag2 (yaml-cpp) writes it: block style, keys in rosbag2's order,
sequences indented under their key, no line folded, an empty map as ``~``.
"""

from __future__ import annotations

import sys
from pathlib import Path

import pytest
import yaml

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
    message_definition,
    share_prefixes,
)
from kite_ros.recording.protocol import TopicMetadata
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
