"""Test session set-up: a private ROS domain and the loopback environment for every ROS test.

The domain id is claimed before any test imports rclpy, and exported with the loopback variables
(``kite_ros.ros_env.loopback_env``) into ``os.environ``, so the in-process probe node and every
node process a test starts use it. Fixtures: ``ros_session`` (the :class:`harness.Session`),
``launch`` (a :class:`harness.Launcher` that stops its nodes after the test) and ``probe`` (a
:class:`harness.Probe`). See ``test/harness.py``. ``colcon_install`` builds the package once per
session with the real ``colcon build``.

Every test that starts ROS is marked ``ros``: those using these fixtures automatically, whole
files that start nodes otherwise by ``pytestmark = pytest.mark.ros``. ``pytest -m "not ros"``
runs the pure tests alone, on two pytest-xdist workers (:func:`pytest_cmdline_main`).
"""

from __future__ import annotations

import ast
import functools
import gc
import os
import shutil
import subprocess
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))

import harness

# One BLAS thread in the test processes (and the nodes and workers they start), set before
# numpy loads OpenBLAS (pytest and harness do not import it): the model's matrices are small
# (4-162 rows), and OpenBLAS's threads spin for each other on a loaded 2-core machine, where a
# 162 x 162 solve took 56 ms instead of 0.8 ms (measured at load 6; the orbit continuation is
# a hundred of them).
for _name in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_name, "1")

# Bytecode caches on, for this process and every one it starts. An environment with
# PYTHONDONTWRITEBYTECODE=1 (this machine's) makes each xdist worker, each node process and each
# Dask worker compile kite_ros again and pytest rewrite every test module again: a pure worker's
# collection took 9.2-9.9 s of CPU against 3.6-4.2 s with the caches, a node's imports 2.05 s
# against 1.65 s. The caches are the usual __pycache__ folders (gitignored).
sys.dont_write_bytecode = False
os.environ.pop("PYTHONDONTWRITEBYTECODE", None)

_LOG_DIR = Path(tempfile.mkdtemp(prefix="kite_ros-test-log-"))


#: Workers for ``-m "not ros"``: one per core of the 2-core machines this runs on.
PURE_WORKERS = 2


@pytest.hookimpl(tryfirst=True)
def pytest_cmdline_main(config: pytest.Config) -> None:
    """Run ``-m "not ros"`` on :data:`PURE_WORKERS` xdist workers unless told otherwise.

    Only the pure selection: the ROS tests share one DDS domain per session and time their
    nodes, so the full suite stays serial. An explicit ``-n``/``--dist``, ``-p no:xdist``,
    ``--pdb``, ``--collect-only`` or a run inside mutmut (which runs pytest in its own process
    and follows the tests there) keeps the serial run.
    """
    option = config.option
    if (not hasattr(option, "numprocesses") or option.numprocesses is not None
            or option.dist != "no" or option.tx
            or "".join((option.markexpr or "").split()) != "notros"
            or option.usepdb or option.collectonly or "mutmut" in sys.modules
            or "PYTEST_XDIST_WORKER" in os.environ):
        return
    # worksteal: an idle worker takes tests queued on the busy one, so a few long tests at
    # the end of one queue do not leave the other core idle (measured: load's fixed split
    # took 67 s where one process took 41 s).
    option.numprocesses, option.dist = PURE_WORKERS, "worksteal"
    option.tx = ["popen"] * PURE_WORKERS


def _pure_selection(config: pytest.Config) -> bool:
    return "".join((config.option.markexpr or "").split()) == "notros"


@functools.cache
def _marked_ros_as_a_whole(path: Path) -> bool:
    """Whether the test file's module-level ``pytestmark`` includes ``pytest.mark.ros``.

    Parsed only if its text names the mark (parsing every test file cost each worker 0.3 s of
    CPU), and once per file: pytest asks again for every directory and file argument given.
    """
    source = path.read_bytes()
    if b"pytest.mark.ros" not in source:
        return False
    for node in ast.parse(source, str(path)).body:
        if (isinstance(node, ast.Assign)
                and any(isinstance(t, ast.Name) and t.id == "pytestmark" for t in node.targets)):
            return any(isinstance(n, ast.Attribute) and n.attr == "ros"
                       and ast.unparse(n) == "pytest.mark.ros" for n in ast.walk(node.value))
    return False


def pytest_ignore_collect(collection_path: Path, config: pytest.Config) -> bool | None:
    """Under ``-m "not ros"``, skip the files marked ``ros`` as a whole instead of importing them.

    Their every test would be deselected anyway; importing them (rclpy, the nodes) and
    rewriting their asserts cost each xdist worker about 3 s of its collection.
    """
    if (_pure_selection(config) and collection_path.suffix == ".py"
            and collection_path.name.startswith("test_")
            and _marked_ros_as_a_whole(collection_path)):
        return True
    return None


def pytest_configure(config: pytest.Config) -> None:
    harness.configure(_LOG_DIR)


def pytest_sessionstart(session: pytest.Session) -> None:
    # A session in a process that ran the model before (mutmut's children fork from its own
    # process, after its stats run): the model's traced scalar kernels are traced again, from
    # the code as it is now (kite_ros.model.scalar_math.clear_kernels).
    scalar_math = sys.modules.get("kite_ros.model.scalar_math")
    if scalar_math is not None:
        scalar_math.clear_kernels()


def pytest_collection_finish(session: pytest.Session) -> None:
    # What collection made (modules, test functions, parameters) lives to the end: frozen out
    # of the cyclic collector, whose full passes then skip it. Measured on two xdist workers
    # of -m "not ros" (gc callbacks): 1.97 -> 1.03 s of CPU in full passes (9-12 a worker,
    # the tests' own gc.collect among them), each over 120 000-230 000 objects at the end
    # instead of 250 000-370 000.
    gc.freeze()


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


ROS_FIXTURES = frozenset({"ros_session", "launch", "probe"})


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    for item in items:
        if ROS_FIXTURES & set(getattr(item, "fixturenames", ())):
            item.add_marker(pytest.mark.ros)


@dataclass(frozen=True)
class ColconInstall:
    """A ``colcon build`` of this package: its install space and what colcon printed."""

    install_base: Path
    output: str

    @property
    def prefix(self) -> Path:
        """The package's own prefix (colcon's default isolated layout)."""
        return self.install_base / "kite_ros"

    def env(self) -> dict[str, str]:
        """What sourcing ``install/setup.sh`` in the venv's shell gives a child process.

        The ``ros2 run`` launchers start ``python3`` from PATH, as on a ROS install.
        """
        site = f"lib/python{sys.version_info.major}.{sys.version_info.minor}/site-packages"
        return {"AMENT_PREFIX_PATH": str(self.prefix), "PYTHONPATH": str(self.prefix / site),
                "PATH": os.pathsep.join([str(harness.BIN), os.environ.get("PATH", "")])}


@pytest.fixture(scope="session")
def colcon_install(tmp_path_factory: pytest.TempPathFactory) -> ColconInstall:
    """``colcon build`` of the work tree, with build, install and log spaces in a temporary folder.

    colcon runs ``setup.py`` with its build and egg-info folders in the build space, so the
    shared work tree gets no output.
    """
    work = tmp_path_factory.mktemp("colcon")
    result = subprocess.run(
        [str(harness.BIN / "colcon"), "--log-base", str(work / "log"), "build",
         "--base-paths", str(harness.REPO), "--build-base", str(work / "build"),
         "--install-base", str(work / "install"), "--event-handlers", "console_direct+"],
        cwd=work, capture_output=True, text=True, timeout=300, check=False)
    output = result.stdout + result.stderr
    assert result.returncode == 0, output
    return ColconInstall(work / "install", output)
