"""``colcon build`` of the package (colcon-core + colcon-ros from PyPI), and what ros2 run uses.

The ``colcon_install`` fixture (conftest.py) builds the work tree as an ament_python package into
an install space in a temporary folder. Checked here: the ament index entry, the five node
executables in ``lib/kite_ros``, the share files (package.xml, config, launch), the ``kite-*``
tools in ``bin``, and that an installed node executable runs.
"""

from __future__ import annotations

import ast
import os
from importlib.metadata import distribution

import harness
import pytest

pytestmark = pytest.mark.ros

PACKAGE = "kite_ros"


def setup_py_dict(name: str) -> dict[str, str]:
    """A dict literal of setup.py (``NODES``, ``TOOLS``), read without running setup()."""
    tree = ast.parse((harness.REPO / "setup.py").read_text())
    for statement in tree.body:
        if isinstance(statement, ast.Assign) and any(
                isinstance(target, ast.Name) and target.id == name
                for target in statement.targets):
            return ast.literal_eval(statement.value)
    raise AssertionError(f"setup.py has no {name} dict")


NODES = setup_py_dict("NODES")


def test_colcon_builds_the_package_as_ament_python(colcon_install):
    assert "Starting >>> kite_ros" in colcon_install.output
    assert "Finished <<< kite_ros" in colcon_install.output
    # colcon-ros installs a marker and package.xml itself, with this warning, when setup.py
    # does not: setup.py must.
    assert "doesn't explicitly install" not in colcon_install.output, colcon_install.output


def test_the_ament_index_entry_and_the_share_files(colcon_install):
    prefix = colcon_install.prefix
    marker = prefix / "share" / "ament_index" / "resource_index" / "packages" / PACKAGE
    assert marker.is_file()
    share = prefix / "share" / PACKAGE
    assert (share / "package.xml").read_bytes() == (harness.REPO / "package.xml").read_bytes()
    for folder, pattern in (("config", "*.*"), ("launch", "*.launch.py")):
        shipped = sorted(p.name for p in (harness.REPO / folder).glob(pattern))
        assert shipped, folder
        assert sorted(p.name for p in (share / folder).iterdir() if p.is_file()) == shipped
    assert (share / "config" / "foxglove" / "kite.json").is_file()


def test_every_node_is_an_executable_in_lib_kite_ros(colcon_install):
    assert {"wind", "recorder", "player", "simulator", "controller"} <= set(NODES)
    lib = colcon_install.prefix / "lib" / PACKAGE
    assert sorted(p.name for p in lib.iterdir()) == sorted(NODES)
    for name, target in NODES.items():
        path = lib / name
        assert os.access(path, os.X_OK), f"{path} is not executable"
        module, function = target.split(":")
        assert f"from {module} import {function}\n" in path.read_text(), path


def test_only_kite_names_are_console_scripts():
    """pip and colcon put console scripts on PATH: no bare ``simulator`` to shadow other tools."""
    scripts = distribution(PACKAGE).entry_points.select(group="console_scripts")
    names = {script.name for script in scripts}
    assert {f"kite-{name}" for name in NODES} <= names
    assert {"kite-ctl", "kite-bag", "kite-analyze", "kite-scenario"} <= names
    assert all(name.startswith("kite-") for name in names), sorted(names)
    for name in NODES:
        assert not (harness.BIN / name).exists(), f"{harness.BIN / name} shadows other tools"


def test_the_colcon_install_has_the_kite_tools_in_bin(colcon_install):
    bin_dir = colcon_install.prefix / "bin"
    assert sorted(p.name for p in bin_dir.iterdir()) == sorted(
        script.name for script in
        distribution(PACKAGE).entry_points.select(group="console_scripts"))


def test_the_installed_simulator_prints_its_usage(colcon_install, launch):
    executable = colcon_install.prefix / "lib" / PACKAGE / "simulator"
    node = launch("simulator", executable=[executable, "--help"], env=colcon_install.env())
    assert node.wait(timeout=30) == 0, node.output()
    assert "usage" in node.output().lower(), node.output()
