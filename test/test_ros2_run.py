"""The ``ros2 run kite_ros <name>`` contract, checked the way ros2 run resolves an executable.

ros2cli (not on PyPI) finds ``<prefix>/lib/<package>/<name>`` under the prefix that
``ament_index_python.get_package_prefix`` gives for the package. The prefix here is a real
``colcon build`` of the package (the ``colcon_install`` fixture, see test_colcon_build.py), and
the environment is what sourcing its setup script gives.
"""

from __future__ import annotations

import signal
import subprocess
import sys
from pathlib import Path

import pytest
from ament_index_python.packages import get_package_prefix, get_package_share_directory
from geometry_msgs.msg import Vector3Stamped

pytestmark = pytest.mark.ros

PACKAGE = "kite_ros"


@pytest.fixture
def ament_prefix(colcon_install, monkeypatch) -> Path:
    monkeypatch.setenv("AMENT_PREFIX_PATH", str(colcon_install.prefix))
    return colcon_install.prefix


def test_the_ament_index_finds_the_package(ament_prefix):
    assert Path(get_package_prefix(PACKAGE)) == ament_prefix
    share = Path(get_package_share_directory(PACKAGE))
    assert (share / "package.xml").is_file()
    for name in ("fastdds-localhost.xml", "wind.yaml", "wind_section6_gust.yaml"):
        assert (share / "config" / name).is_file(), name


def test_the_installed_copy_is_the_one_that_runs(colcon_install, ros_session):
    probe_code = ("import kite_ros.nodes.wind as w, kite_ros.ros_env as e; "
                  "print(w.__file__); print(e.config_dir())")
    result = subprocess.run([sys.executable, "-c", probe_code], capture_output=True, text=True,
                            env=ros_session.env(colcon_install.env()), cwd="/", timeout=60,
                            check=True)
    module_file, config = result.stdout.split()
    prefix = colcon_install.prefix
    assert Path(module_file).is_relative_to(prefix / "lib")
    assert Path(config) == prefix / "share" / PACKAGE / "config"


def test_ros2_run_wind_starts_publishes_and_stops(ament_prefix, colcon_install, launch, probe):
    executable = Path(get_package_prefix(PACKAGE)) / "lib" / PACKAGE / "wind"
    inbox = probe.subscribe("/wind", Vector3Stamped)
    node = launch("wind", executable=executable, params={"speed": 5.5},
                  env=colcon_install.env())
    assert probe.wait_for_publishers("/wind", 1, timeout=15.0), node.output()
    assert probe.spin_until(lambda: len(inbox) >= 3, timeout=10.0)
    assert {m.vector.x for m in inbox.messages} == {5.5}
    assert node.stop() == 0, node.output()
    assert node.signals_sent == [signal.SIGINT]
    assert "Traceback" not in node.output()
