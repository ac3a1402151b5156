"""Test session set-up: a private ROS domain and the loopback environment for every ROS test.

The domain id is claimed before any test imports rclpy, and exported with the loopback variables
(``kite_ros.ros_env.loopback_env``) into ``os.environ``, so the in-process probe node and every
node process a test starts use it. Fixtures: ``ros_session`` (the :class:`harness.Session`),
``launch`` (a :class:`harness.Launcher` that stops its nodes after the test) and ``probe`` (a
:class:`harness.Probe`). See ``test/harness.py``.
"""

from __future__ import annotations

import shutil
import sys
import tempfile
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))

import harness

_LOG_DIR = Path(tempfile.mkdtemp(prefix="kite_ros-test-log-"))


def pytest_configure(config: pytest.Config) -> None:
    harness.configure(_LOG_DIR)


def pytest_unconfigure(config: pytest.Config) -> None:
    harness.session().close()
    shutil.rmtree(_LOG_DIR, ignore_errors=True)


def pytest_report_header(config: pytest.Config) -> str:
    return f"ROS_DOMAIN_ID={harness.session().domain_id} (loopback only)"


@pytest.fixture(scope="session")
def ros_session() -> harness.Session:
    return harness.session()


@pytest.fixture
def launch(tmp_path: Path, ros_session: harness.Session):
    launcher = harness.Launcher(tmp_path, ros_session)
    yield launcher
    launcher.stop_all()


@pytest.fixture
def probe():
    node = harness.Probe()
    yield node
    node.close()
