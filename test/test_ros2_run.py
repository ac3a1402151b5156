"""The ``ros2 run kite_ros <name>`` contract, checked the way ros2 run resolves an executable.

ros2cli (not on PyPI) finds ``<prefix>/lib/<package>/<name>`` under the prefix that
``ament_index_python.get_package_prefix`` gives for the package. The package is installed here as
colcon installs an ament_python package (``setup.py install --prefix ...
--single-version-externally-managed``, with setup.cfg putting the scripts in ``lib/kite_ros``),
from a copy of the source tree so that the shared work tree gets no build output.
"""

from __future__ import annotations

import ast
import os
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import harness
import pytest
from ament_index_python.packages import get_package_prefix, get_package_share_directory
from geometry_msgs.msg import Vector3Stamped

PACKAGE = "kite_ros"
SITE = f"lib/python{sys.version_info.major}.{sys.version_info.minor}/site-packages"


def _nodes() -> dict[str, str]:
    """setup.py's NODES dict, read without running setup()."""
    tree = ast.parse((harness.REPO / "setup.py").read_text())
    for statement in tree.body:
        if isinstance(statement, ast.Assign) and any(
                isinstance(target, ast.Name) and target.id == "NODES"
                for target in statement.targets):
            return ast.literal_eval(statement.value)
    raise AssertionError("setup.py has no NODES dict")


@pytest.fixture(scope="module")
def prefix(tmp_path_factory) -> Path:
    work = tmp_path_factory.mktemp("colcon")
    source, install = work / "src", work / "install"
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc", "*.egg-info")
    source.mkdir()
    for item in harness.REPO.iterdir():
        if item.is_file() and not item.name.startswith("."):
            shutil.copy2(item, source / item.name)
    for folder in ("resource", "config", PACKAGE):
        shutil.copytree(harness.REPO / folder, source / folder, ignore=ignore)
    result = subprocess.run(
        [sys.executable, "setup.py", "-q", "build", "--build-base", str(work / "build"),
         "egg_info", "--egg-base", str(work), "install", "--prefix", str(install),
         "--single-version-externally-managed", "--record", str(work / "files.txt")],
        cwd=source, capture_output=True, text=True, timeout=180, check=False)
    assert result.returncode == 0, result.stdout + result.stderr
    return install


@pytest.fixture
def ament_prefix(prefix, monkeypatch) -> Path:
    monkeypatch.setenv("AMENT_PREFIX_PATH", str(prefix))
    return prefix


def test_the_ament_index_finds_the_package(ament_prefix):
    assert Path(get_package_prefix(PACKAGE)) == ament_prefix
    share = Path(get_package_share_directory(PACKAGE))
    assert (share / "package.xml").is_file()
    for name in ("fastdds-localhost.xml", "wind.yaml", "wind_section6_gust.yaml"):
        assert (share / "config" / name).is_file(), name


def test_every_node_is_an_executable_in_lib_kite_ros(ament_prefix):
    nodes = _nodes()
    assert "wind" in nodes
    lib = Path(get_package_prefix(PACKAGE)) / "lib" / PACKAGE
    for name in nodes:
        path = lib / name
        assert path.is_file(), f"ros2 run {PACKAGE} {name}: no {path}"
        assert os.access(path, os.X_OK), f"{path} is not executable"
        assert f"'{name}'" in path.read_text(), f"{path} is not the {name} entry point"


def _installed_env(prefix: Path) -> dict[str, str]:
    # What sourcing the colcon install's setup script gives a shell.
    return {"AMENT_PREFIX_PATH": str(prefix), "PYTHONPATH": str(prefix / SITE)}


def test_the_installed_copy_is_the_one_that_runs(prefix, ros_session):
    probe_code = ("import kite_ros.nodes.wind as w, kite_ros.ros_env as e; "
                  "print(w.__file__); print(e.config_dir())")
    result = subprocess.run([sys.executable, "-c", probe_code], capture_output=True, text=True,
                            env=ros_session.env(_installed_env(prefix)), cwd="/", timeout=60,
                            check=True)
    module_file, config = result.stdout.split()
    assert Path(module_file).is_relative_to(prefix / SITE)
    assert Path(config) == prefix / "share" / PACKAGE / "config"


def test_ros2_run_wind_starts_publishes_and_stops(ament_prefix, launch, probe):
    executable = Path(get_package_prefix(PACKAGE)) / "lib" / PACKAGE / "wind"
    inbox = probe.subscribe("/wind", Vector3Stamped)
    node = launch("wind", executable=executable, params={"speed": 5.5},
                  env=_installed_env(ament_prefix))
    assert probe.wait_for_publishers("/wind", 1, timeout=15.0), node.output()
    assert probe.spin_until(lambda: len(inbox) >= 3, timeout=10.0)
    assert {m.vector.x for m in inbox.messages} == {5.5}
    assert node.stop() == 0, node.output()
    assert node.signals_sent == [signal.SIGINT]
    assert "Traceback" not in node.output()
