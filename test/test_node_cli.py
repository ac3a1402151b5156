"""The nodes' command line: --help, unknown arguments and parameters, refusals that name them.

``--help`` runs the real console scripts without ROS; the other tests start real node processes
in this run's private domain (see harness.py).
"""

from __future__ import annotations

import importlib
import re
import subprocess
import sys

import harness
import pytest
from rclpy.parameter import Parameter

from kite_ros.nodes import reference
from kite_ros.nodes.common import EXIT_BAD_PARAMETER, parameter_rows, topic_rows

NODES = tuple(reference.NODES)
STARTUP_S = 15.0
# What rclpy gives every node, not in the nodes' own tables.
STANDARD_TOPICS = {"/rosout", "/parameter_events"}


def tables(node: str):
    module = importlib.import_module(reference.NODES[node])
    return module.PARAMETERS, module.TOPICS


def cells(line: str) -> list[str]:
    """A usage line's cells: columns are two or more spaces apart, a cell has at most one."""
    return re.split(r"\s{2,}", line.strip())


def run(command, tmp_path, ros_session):
    """Run ``command`` in ``tmp_path`` with a log folder of its own; (result, log folder)."""
    log_dir = tmp_path / "log"
    log_dir.mkdir()
    result = subprocess.run([str(part) for part in command], cwd=tmp_path, capture_output=True,
                            text=True, timeout=60,
                            env=ros_session.env({"ROS_LOG_DIR": str(log_dir)}))
    return result, log_dir


@pytest.mark.parametrize("node", NODES)
@pytest.mark.parametrize("flag", ["--help", "-h", "--ros-args -p rate_hz:=5.0 --help"])
def test_help_prints_every_parameter_and_topic_and_starts_nothing(node, flag, tmp_path,
                                                                  ros_session):
    result, log_dir = run([harness.BIN / f"kite-{node}", *flag.split()], tmp_path, ros_session)
    assert result.returncode == 0, result.stderr
    assert result.stderr == ""
    lines = result.stdout.splitlines()
    assert lines[0].startswith(f"usage: kite-{node} [-h] [--ros-args")
    parameters, topics = tables(node)
    # Each parameter on a line of its own with its type, unit, range, default and whether it
    # changes live, then its description.
    for row in parameter_rows(parameters):
        line = next(i for i, text in enumerate(lines) if cells(text)[0] == row[0])
        assert cells(lines[line]) == list(row[:-1]), lines[line]
        assert lines[line + 1].strip() == row[-1]
    start = next(i for i, text in enumerate(lines) if text.startswith("Topics and services"))
    for row in topic_rows(topics):
        line = next(i for i, text in enumerate(lines) if i > start and cells(text)[0] == row[0])
        assert cells(lines[line]) == list(row[:-1]), lines[line]
        assert lines[line + 1].strip() == row[-1]
    assert "read-only" in result.stdout or node == "wind"
    # No ROS: rclpy.init would have opened a log file; the recorder would have made a bag.
    assert list(log_dir.iterdir()) == []
    assert sorted(p.name for p in tmp_path.iterdir()) == ["log"]


@pytest.mark.parametrize("node", NODES)
def test_help_through_the_main_that_ros2_run_calls(node, tmp_path, ros_session):
    code = (f"import sys; from {reference.NODES[node]} import main; "
            f"sys.argv = ['{node}', '--help', '--ros-args', '-p', 'rate:=2.0']; "
            "sys.exit(main())")
    result, log_dir = run([sys.executable, "-c", code], tmp_path, ros_session)
    assert result.returncode == 0, result.stderr
    assert result.stdout.startswith(f"usage: {node} [-h]")
    assert list(log_dir.iterdir()) == []


def test_an_argument_outside_ros_args_is_refused(tmp_path, ros_session):
    result, log_dir = run([harness.BIN / "kite-wind", "--speed", "8"], tmp_path, ros_session)
    assert result.returncode == EXIT_BAD_PARAMETER
    assert "unknown argument(s) --speed 8" in result.stderr
    assert "after --ros-args" in result.stderr
    assert list(log_dir.iterdir()) == []


def error_line(node) -> str:
    assert node.wait(STARTUP_S) == EXIT_BAD_PARAMETER, node.output()
    assert "Traceback" not in node.output()
    lines = [line for line in node.output().splitlines() if "[ERROR]" in line]
    assert len(lines) == 1, node.output()
    return lines[0]


@pytest.mark.parametrize(("node", "typo", "closest"), [
    ("wind", "rate_hx", "rate_hz"),
    ("controller", "altitude_setpiont", "altitude_setpoint"),
    ("simulator", "physics_td", "physics_dt"),
])
def test_an_unknown_parameter_on_the_command_line_exits_2_naming_the_closest(
        launch, node, typo, closest):
    line = error_line(launch(node, params={typo: 1.0}))
    assert f"unknown parameter '{typo}' (did you mean '{closest}'?)" in line


@pytest.mark.parametrize("section", ["wind", "/**"])
def test_an_unknown_parameter_in_a_params_file_exits_2_naming_the_closest(
        launch, tmp_path, section):
    path = tmp_path / "typo.yaml"
    path.write_text(f"{section}:\n  ros__parameters:\n    speed: 7.5\n    noise_sdt: 0.1\n")
    line = error_line(launch("wind", params_file=path))
    assert "unknown parameter 'noise_sdt' (did you mean 'noise_std'?)" in line


def test_a_params_file_section_of_another_node_is_not_this_nodes(launch, probe, tmp_path):
    path = tmp_path / "two.yaml"
    path.write_text("controller:\n  ros__parameters:\n    delta_min_deg: 38.5\n"
                    "wind:\n  ros__parameters:\n    speed: 7.5\n")
    node = launch("wind", params_file=path)
    node.wait_for_output(r"publishing Constant\(speed=7\.5\)", timeout=STARTUP_S)
    assert node.returncode is None


@pytest.mark.parametrize(("params", "name", "expected", "given"), [
    ({"rate_hz": 20}, "rate_hz", "double", "integer 20 (write 20.0)"),
    ({"before": 7}, "before", "double", "integer 7 (write 7.0)"),  # declared unset
    ({"noise_seed": 1.5}, "noise_seed", "integer", "double 1.5"),
    ({"profile": 3}, "profile", "string", "integer 3"),
])
def test_a_wrong_type_at_startup_exits_2_naming_parameter_and_type(launch, params, name,
                                                                   expected, given):
    line = error_line(launch("wind", params=params))
    assert f"{name} must be of type {expected}, got {given}" in line


def test_live_refusals_name_the_parameter_and_the_reason(launch, probe):
    node = launch("controller")
    assert probe.wait_for_subscribers("/altitude_setpoint", 1, timeout=STARTUP_S), node.output()
    cases = {
        # rclpy: "Wrong parameter type, expected 'Type.DOUBLE' got 'Type.INTEGER'"
        "rate_hz": (3, "rate_hz must be of type double, got integer 3 (write 3.0)"),
        "wind_timeout_s": ("2", "wind_timeout_s must be of type double, got string '2'"),
        "lockstep": (1, "lockstep must be of type bool, got integer 1"),
        # rclpy: "Invalid access to undeclared parameter(s): []"
        "delta_max": (60.0, "unknown parameter 'delta_max' (did you mean 'delta_max_deg'?)"),
        # rclpy: "Static parameter cannot be undeclared", without the name
        "delta_min_deg": (None, "delta_min_deg: Static parameter cannot be undeclared"),
        # rclpy's own reasons that name the parameter stay as they are
        "kite_params_file": ("x.yaml", "Trying to set a read-only parameter: kite_params_file"),
        "wind_timeout_s ": (5000.0, "Parameter wind_timeout_s out of range"),
    }
    for name, (value, reason) in cases.items():
        (result,) = probe.set_parameters("/controller", {name.strip(): value})
        assert not result.successful, name
        assert reason in result.reason, result.reason
    (result,) = probe.set_parameters("/controller", {"delta_max": 60.0, "rate_hz": 3},
                                     atomic=True)
    assert not result.successful
    assert "unknown parameter 'delta_max'" in result.reason, result.reason
    values = probe.get_parameters("/controller", ["rate_hz", "delta_min_deg", "lockstep"])
    assert values == {"rate_hz": 20.0, "delta_min_deg": 20.0, "lockstep": False}
    assert "refused parameter change: rate_hz must be of type double" in node.output()
    assert node.returncode is None


def resolved(name: str) -> str:
    return name if name.startswith("/") else f"/{name}"


@pytest.mark.parametrize("node", ["simulator", "wind", "controller"])
def test_the_topics_table_is_what_the_node_has(launch, probe, node):
    """The graph's view of a running node, on default parameters, against its TOPICS table."""
    _, topics = tables(node)
    process = launch(node)
    node_api = probe.node

    def endpoints():
        publishers = node_api.get_publisher_names_and_types_by_node(node, "/")
        subscriptions = node_api.get_subscriber_names_and_types_by_node(node, "/")
        services = node_api.get_service_names_and_types_by_node(node, "/")
        return {
            "publishes": {n: t for n, t in publishers if n not in STANDARD_TOPICS},
            "subscribes": {n: t for n, t in subscriptions if n not in STANDARD_TOPICS},
            "serves": {n: t for n, t in services
                       if not n.startswith(f"/{node}/") or n == f"/{node}/reset"},
        }

    def expected(always: bool):
        table = {"publishes": {}, "subscribes": {}, "serves": {}}
        for name, row in topics.items():
            if not always or not row.when:
                table[row.direction][resolved(name.replace("~", node))] = [row.type_name]
        return table

    def complete() -> bool:
        try:
            have = endpoints()
        except Exception:  # the node is not in the graph yet
            return False
        return all(set(names) <= set(have[kind]) for kind, names in expected(True).items())

    assert probe.spin_until(complete, STARTUP_S), process.output()
    probe.spin_for(0.5)
    have, table = endpoints(), expected(False)
    for kind in have:
        for name, types in have[kind].items():
            assert table[kind].get(name) == types, (kind, name, types)
    assert process.returncode is None


def test_type_names_come_from_the_classes():
    _, topics = tables("simulator")
    assert topics["pose"].type_name == "geometry_msgs/msg/PoseStamped"
    assert topics["~/reset"].type_name == "std_srvs/srv/Trigger"
    assert topics["/tf"].type_name == "tf2_msgs/msg/TFMessage"
    parameters, _ = tables("controller")
    assert parameters["altitude_setpoint"].type == Parameter.Type.DOUBLE


def test_the_readme_reference_is_the_code():
    readme = (harness.REPO / "README.md").read_text()
    assert reference.section(readme) == reference.render(), \
        "README.md is out of date: run python -m kite_ros.nodes.reference"
    for node in NODES:
        parameters, topics = tables(node)
        section = reference.section(readme)
        assert all(f"| `{name}` |" in section for name in [*parameters, *topics])


def test_the_reference_tool_checks_and_rewrites(tmp_path):
    readme = tmp_path / "README.md"
    readme.write_text(f"# x\n\n{reference.BEGIN}\nold\n{reference.END}\n\nafter\n")
    assert reference.main([str(readme), "--check"]) == 1
    assert reference.main([str(readme)]) == 0
    assert reference.main([str(readme), "--check"]) == 0
    text = readme.read_text()
    assert text.startswith("# x\n\n") and text.endswith("\n\nafter\n")
    assert reference.section(text) == reference.render()
    readme.write_text("no markers")
    assert reference.main([str(readme)]) == 2
