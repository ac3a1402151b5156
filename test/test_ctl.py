"""kite-ctl over real DDS, against real node processes, run as a user runs it (a subprocess).

Each test starts the nodes it talks to (``launch``) and runs ``kite-ctl`` with the session's
loopback environment and domain. ``-m "not ros"`` leaves this file out (the fixtures mark it).
"""

from __future__ import annotations

import math
import re
import signal
import subprocess

import harness
import pytest
import yaml
from geometry_msgs.msg import Vector3Stamped
from std_msgs.msg import Float64

from kite_ros.control import open_loop_delta
from kite_ros.model import KiteParams
from kite_ros.nodes.common import topic_qos

pytestmark = pytest.mark.ros

STARTUP_S = 15.0


def ctl(ros_session, *args: str, timeout: float = 60.0) -> subprocess.CompletedProcess[str]:
    return subprocess.run([str(harness.BIN / "kite-ctl"), *args], capture_output=True, text=True,
                          env=ros_session.env(), timeout=timeout, check=False)


def one_error_line(result: subprocess.CompletedProcess[str]) -> str:
    lines = result.stderr.strip().splitlines()
    assert result.returncode == 1 and len(lines) == 1, (result.returncode, result.stderr)
    assert lines[0].startswith("kite-ctl: error: ")
    return lines[0]


@pytest.fixture
def wind(launch, probe):
    """A wind node blowing 5.5 m/s, once it publishes."""
    node = launch("wind", params={"speed": 5.5})
    assert probe.wait_for_publishers("/wind", 1, timeout=STARTUP_S), node.output()
    return node


def test_param_list_get_set(ros_session, wind, probe):
    listed = ctl(ros_session, "param", "list", "wind")
    assert listed.returncode == 0, listed.stderr
    names = listed.stdout.split()
    assert {"speed", "rate_hz", "profile", "use_sim_time"} <= set(names)
    assert names == sorted(names)
    got = ctl(ros_session, "param", "get", "wind", "speed")
    assert (got.returncode, got.stdout) == (0, "5.5\n"), got.stderr
    # "6" is an integer to YAML; the declared type (double) decides, as a user means it.
    result = ctl(ros_session, "param", "set", "/wind", "speed", "6")
    assert result.returncode == 0, result.stderr
    assert probe.get_parameters("/wind", ["speed"]) == {"speed": 6.0}
    assert "sped" in one_error_line(ctl(ros_session, "param", "get", "wind", "sped"))
    assert "did you mean speed?" in one_error_line(
        ctl(ros_session, "param", "set", "wind", "sped", "3"))
    refused = one_error_line(ctl(ros_session, "param", "set", "wind", "speed", "fast"))
    assert "refused speed = fast" in refused
    assert probe.get_parameters("/wind", ["speed"]) == {"speed": 6.0}


def test_param_dump_is_a_params_file_the_node_takes(ros_session, launch, probe, wind, tmp_path):
    assert ctl(ros_session, "param", "set", "wind", "speed", "6.25").returncode == 0
    dumped = ctl(ros_session, "param", "dump", "wind")
    assert dumped.returncode == 0, dumped.stderr
    document = yaml.safe_load(dumped.stdout)
    values = document["/wind"]["ros__parameters"]
    assert values["speed"] == 6.25 and values["profile"] == "constant"
    params_file = tmp_path / "wind.yaml"
    params_file.write_text(dumped.stdout)
    assert wind.stop() == 0
    inbox = probe.subscribe("/wind", Vector3Stamped)
    again = launch("wind", params_file=params_file)
    assert probe.wait_for_publishers("/wind", 1, timeout=STARTUP_S), again.output()
    assert probe.spin_until(lambda: len(inbox) >= 2, timeout=10.0), again.output()
    assert inbox.messages[-1].vector.x == 6.25
    assert probe.get_parameters("/wind", list(values)) == values


def test_topic_list_echo_hz(ros_session, wind):
    listed = ctl(ros_session, "topic", "list", "-t")
    assert listed.returncode == 0, listed.stderr
    assert "/wind [geometry_msgs/msg/Vector3Stamped]" in listed.stdout.splitlines()
    once = ctl(ros_session, "topic", "echo", "/wind", "--once")
    assert once.returncode == 0, once.stderr
    (message,) = [doc for doc in yaml.safe_load_all(once.stdout) if doc]
    assert message["vector"] == {"x": 5.5, "y": 0.0, "z": 0.0}
    assert message["header"]["frame_id"] == "world"
    three = ctl(ros_session, "topic", "echo", "wind", "-n", "3")
    assert three.returncode == 0, three.stderr
    assert len([doc for doc in yaml.safe_load_all(three.stdout) if doc]) == 3
    hz = ctl(ros_session, "topic", "hz", "/wind", "--duration", "3")
    assert hz.returncode == 0, hz.stderr
    rate = float(re.search(r"/wind: ([\d.]+) Hz", hz.stdout.splitlines()[-1])[1])
    assert 10.0 < rate < 30.0  # the wind node's 20 Hz, give or take a loaded machine


def test_echo_runs_until_ctrl_c(ros_session, wind, tmp_path):
    echo = harness.NodeProcess([harness.BIN / "kite-ctl", "topic", "echo", "/wind"],
                               tmp_path / "echo", ros_session.env())
    try:
        echo.wait_for_output(r"(?s)(x: 5\.5.*---.*){3}", timeout=20.0)
    finally:
        code = echo.stop()
    assert code == 0 and echo.signals_sent == [signal.SIGINT], echo.output()
    assert "Traceback" not in echo.output()


def test_missing_nodes_and_topics_are_one_line_and_status_1(ros_session):
    for args, words in (
        (["param", "list", "nobody"], "/nobody"),
        (["topic", "echo", "/nothing", "--once"], "no publisher of /nothing"),
        (["topic", "hz", "/nothing"], "no publisher of /nothing"),
        (["reset"], "/simulator/reset not available"),
        (["setpoint", "90"], "no subscriber on /altitude_setpoint"),
    ):
        line = one_error_line(ctl(ros_session, *args, "--timeout", "1"))
        assert words in line and "in 1 s" in line, line


@pytest.mark.parametrize("args", [["setpoint", "nan"], ["setpoint", "inf"],
                                  ["--timeout", "0", "topic", "list"],
                                  ["--ns", "kite2", "topic", "list"],
                                  ["topic", "echo", "/wind", "-n", "0"]])
def test_bad_arguments_are_usage_errors(ros_session, args):
    assert ctl(ros_session, *args).returncode == 2


def test_setpoint_reaches_the_controller(ros_session, launch, probe):
    kite = KiteParams()
    limits = (math.radians(38.5), math.radians(55.0))
    command = probe.subscribe("/bridle_angle_cmd", Float64)
    node = launch("controller", params={"delta_min_deg": 38.5, "delta_max_deg": 55.0})
    wind = probe.publisher("/wind", Vector3Stamped)
    assert probe.wait_for_subscribers("/wind", 1, timeout=STARTUP_S), node.output()
    assert probe.wait_for_subscribers("/altitude_setpoint", 1, timeout=STARTUP_S), node.output()
    gust = Vector3Stamped()
    gust.vector.x = 7.0
    wind.publish(gust)
    result = ctl(ros_session, "setpoint", "94.3")
    assert result.returncode == 0, result.stderr
    assert "/altitude_setpoint: 94.3 m, acknowledged by 1 subscriber" in result.stdout
    wind.publish(gust)
    delta = open_loop_delta(kite, 94.3, 7.0, limits).delta
    assert probe.spin_until(
        lambda: command.messages and abs(command.messages[-1].data - delta) < 1e-9, 10.0), \
        (command.messages[-1:], node.output())


def test_setpoint_in_a_namespace_reaches_a_latched_subscription(ros_session, probe):
    inbox = probe.subscribe("/kite2/altitude_setpoint", Float64, topic_qos(latched=True))
    result = ctl(ros_session, "--ns", "/kite2", "setpoint", "88", "--timeout", "20")
    assert result.returncode == 0, result.stderr
    assert probe.spin_until(lambda: len(inbox) >= 1, timeout=5.0)
    assert [m.data for m in inbox.messages] == [88.0]


def test_reset_and_a_namespace(ros_session, launch, probe):
    node = launch("simulator", namespace="/kite2")
    assert probe.wait_for_publishers("/kite2/altitude", 1, timeout=STARTUP_S), node.output()
    result = ctl(ros_session, "reset", "--ns", "/kite2")
    assert result.returncode == 0, result.stderr
    assert result.stdout.startswith("/kite2/simulator/reset: reset to the initial state")
    assert "/simulator/reset not available" in one_error_line(
        ctl(ros_session, "reset", "--timeout", "1"))
    got = ctl(ros_session, "--ns", "/kite2", "param", "get", "simulator", "use_sim_time")
    assert (got.returncode, got.stdout) == (0, "false\n"), got.stderr
