"""The orchestrator (kite_ros.bringup): interruption, failing nodes, no orphans.

- ``kite-scenario`` interrupted by SIGINT (or SIGTERM) mid-run stops its nodes in order and
  leaves a finalised bag (an MCAP summary that ``mcap``'s reader finds, ``metadata.yaml``);
- a node that dies at start-up aborts the bring-up with its name, exit code and log tail, and
  every node started before it is stopped: no process is left behind.
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from mcap.reader import make_reader

from kite_ros.bringup import Bringup, NodeError, NodeSpec

pytestmark = pytest.mark.ros

BIN = Path(sys.executable).parent


def alive(pid: int) -> bool:
    """Whether ``pid`` is a live process (a zombie counts as gone)."""
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (OSError, IndexError):
        return False
    return state != "Z"


def node_pids(output: str) -> dict[str, int]:
    return {name: int(pid) for name, pid in re.findall(r"started (\w+) \(pid (\d+)\)", output)}


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_mid_run_leaves_a_finalised_bag(tmp_path, sig):
    bag = tmp_path / "bag"
    stderr_path = tmp_path / "stderr.txt"
    with stderr_path.open("w") as stderr:
        orchestrator = subprocess.Popen(
            [str(BIN / "kite-scenario"), "--law", "open_loop", "--duration", "600",
             "--output", str(bag),
             "--log-dir", str(tmp_path / "log")],
            stdout=subprocess.PIPE, stderr=stderr, text=True, cwd=tmp_path,
            start_new_session=True)
    try:
        deadline = time.monotonic() + 60
        while "flying" not in stderr_path.read_text():
            assert orchestrator.poll() is None, stderr_path.read_text()
            assert time.monotonic() < deadline, stderr_path.read_text()
            time.sleep(0.1)
        time.sleep(3.0)  # some ticks into the run
        orchestrator.send_signal(sig)
        out, _ = orchestrator.communicate(timeout=60)
    finally:
        if orchestrator.poll() is None:
            orchestrator.kill()
            orchestrator.wait()
    err = stderr_path.read_text()
    assert orchestrator.returncode == 128 + sig, err
    assert f"received {sig.name}" in err
    # Stopped in order, each by the first SIGINT, recorder last.
    stops = re.findall(r"stopped (\w+): exit code (-?\d+)(.*)", err)
    assert [name for name, _, _ in stops] == ["wind", "controller", "simulator", "recorder"]
    assert all(code == "0" and not rest for _, code, rest in stops), stops
    pids = node_pids(err)
    assert set(pids) == {"recorder", "controller", "wind", "simulator"}
    assert not [name for name, pid in pids.items() if alive(pid)]
    # The bag is finalised: metadata.yaml and an MCAP summary with the counts.
    assert (bag / "metadata.yaml").is_file()
    (storage,) = bag.glob("*.mcap")
    with storage.open("rb") as stream:
        summary = make_reader(stream, validate_crcs=True).get_summary()
    assert summary is not None and summary.statistics is not None
    assert summary.statistics.message_count > 100
    assert f"bag: {bag}" in out  # and summarised


def test_a_node_dying_at_start_up_aborts_with_its_log(tmp_path, ros_session):
    lines: list[str] = []
    bringup = Bringup(tmp_path / "log", ros_session.domain_id, log=lines.append,
                      stop_timeout=5.0)
    with pytest.raises(NodeError) as failure, bringup:
        bringup.start(NodeSpec("recorder", "kite-recorder",
                               params={"output": str(tmp_path / "bag")}))
        bringup.wait_ready("recorder")
        bringup.start(NodeSpec("wind", "kite-wind", params={"profile": "hurricane"},
                               publishes=("/wind",)))
        bringup.wait_ready("wind", timeout=30)
    message = str(failure.value)
    assert "node wind" in message and "exit code 2" in message
    assert "profile must be one of" in message  # the node's own words, from its log tail
    # The recorder, started before, was stopped cleanly (its bag finalised); nothing is left.
    assert bringup.exit_codes == {"wind": 2, "recorder": 0}
    assert (tmp_path / "bag" / "metadata.yaml").is_file()
    assert not [name for name, node in bringup.nodes.items() if alive(node.pid)]


def test_a_missing_executable_is_a_clear_error(tmp_path, ros_session):
    with pytest.raises(NodeError, match="kite-nonexistent not found"), \
            Bringup(tmp_path, ros_session.domain_id, log=lambda _line: None) as bringup:
        bringup.start(NodeSpec("ghost", "kite-nonexistent"))


def test_the_scenario_refuses_an_existing_bag(tmp_path):
    (tmp_path / "bag").mkdir()
    result = subprocess.run([str(BIN / "kite-scenario"), "--output", str(tmp_path / "bag")],
                            capture_output=True, text=True, timeout=60, cwd=tmp_path)
    assert result.returncode == 1
    assert "exists already" in result.stderr
    assert os.listdir(tmp_path / "bag") == []


def test_the_launch_file_names_files_and_executables_that_exist():
    """launch/kite.launch.py cannot run here (no launch_ros); check what it refers to."""
    import ast

    repo = Path(__file__).resolve().parent.parent
    source = (repo / "launch" / "kite.launch.py").read_text()
    tree = ast.parse(source)
    strings = {node.value for node in ast.walk(tree)
               if isinstance(node, ast.Constant) and isinstance(node.value, str)}
    configs = {s.removeprefix("/config/") for s in strings if s.startswith("/config/")}
    assert configs == {"scenario_section6_gust.yaml", "wind_section6_gust.yaml"}
    assert all((repo / "config" / name).is_file() for name in configs)
    executables = {kw.value.value for node in ast.walk(tree) if isinstance(node, ast.Call)
                   for kw in node.keywords if kw.arg == "executable"}
    assert executables == {"recorder", "controller", "wind", "simulator"}
    # what colcon installs in lib/kite_ros for ros2 run (test_colcon_build checks the install)
    assert all((repo / "ros2_run" / name).is_file() for name in executables)
