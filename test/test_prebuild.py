"""kite_ros.prebuild: the defaults it flies at installation, and its command line."""

from __future__ import annotations

import yaml

from kite_ros import prebuild
from kite_ros.ros_env import config_dir
from kite_ros.scenario import COMPARED_LAWS


def test_the_prebuild_flies_make_runs_laws_and_every_shipped_ensemble_law():
    names = [name for name, _ in prebuild.steps()]
    expected = [f"fly {law}" for law in COMPARED_LAWS]
    specs = sorted(config_dir().glob("ensemble_*.yaml"))
    assert specs  # the shipped specs are found
    for path in specs:
        expected += [f"{path.name} {law}" for law in yaml.safe_load(path.read_text())["laws"]]
    assert names == expected


def test_the_prebuild_takes_no_arguments(capsys):
    assert prebuild.main(["--all"]) == 2
    assert "usage: python -m kite_ros.prebuild" in capsys.readouterr().err
