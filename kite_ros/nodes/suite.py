"""``kite-suite``: the suite's nodes in one process (ROS 2 composition).

- What a ``component_container`` does on a ROS 2 install, for this suite: the wind,
  controller and simulator nodes (and, with ``--nodes``, the recorder) are built in one process
  and spun by one ``EventsExecutor`` (the recorder, which that executor cannot take, by a
  ``SingleThreadedExecutor`` of its own on a second thread: ``run_nodes``). Each stays the
  node it is alone: its name, parameters, topics and services are unchanged.
- Between themselves the nodes deliver in process (:mod:`kite_ros.nodes.in_process`: the
  message objects to the subscribers, the CDR bytes to the recorder); a topic goes out on DDS
  while a reader outside the process is matched, so Foxglove, ``kite-ctl`` and a recorder
  process see it as from separate processes.
- Parameters: one ``--params-file`` holds a section per node (``simulator: ros__parameters:``,
  as the shipped ``config/*.yaml`` do); ``-p simulator:lockstep:=true`` sets one node's
  parameter, a bare ``-p name:=value`` every node's (and a node without it refuses it).
- Built in the order given (recorder first, so it is subscribed before the others publish),
  destroyed in the reverse order: SIGINT or SIGTERM stops the wind first and finalises the bag
  last, as ``kite-scenario`` stops separate processes.
- Lockstep runs are bit for bit the runs of separate processes: each tick's samples decide
  what is computed, not which process delivers them (``test/test_suite_composition.py``).
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Callable, Sequence
from pathlib import Path

from rclpy.node import Node

from kite_ros.nodes.common import EXIT_BAD_PARAMETER, run_nodes, summary

NODE_CLASSES = {
    "recorder": "kite_ros.nodes.recorder:RecorderNode",
    "simulator": "kite_ros.nodes.simulator:SimulatorNode",
    "controller": "kite_ros.nodes.controller:ControllerNode",
    "wind": "kite_ros.nodes.wind:WindNode",
}
"""The nodes a suite may host, by name, in the order they are built."""

DEFAULT_NODES = ("simulator", "controller", "wind")


def node_class(name: str) -> Callable[[], Node]:
    """The node class of ``name`` (a key of :data:`NODE_CLASSES`), imported on demand."""
    module, _, attribute = NODE_CLASSES[name].partition(":")
    factory: Callable[[], Node] = getattr(importlib.import_module(module), attribute)
    return factory


def build_order(names: Sequence[str]) -> list[str]:
    """``names`` in :data:`NODE_CLASSES` order; :class:`ValueError` for unknown or repeated ones."""
    unknown = [name for name in names if name not in NODE_CLASSES]
    if unknown:
        raise ValueError(f"unknown node(s) {', '.join(unknown)}; "
                         f"the suite hosts {', '.join(NODE_CLASSES)}")
    if len(set(names)) != len(names):
        raise ValueError(f"a node is named twice in {','.join(names)}")
    return [name for name in NODE_CLASSES if name in names]


class _Parser(argparse.ArgumentParser):
    """Lists the nodes in ``--help`` only: their summaries import every node module."""

    def format_help(self) -> str:
        nodes = "\n".join(f"  {name:<11}{summary(node_class(name))}" for name in NODE_CLASSES)
        self.epilog = f"nodes (each one's parameters and topics: kite-<node> --help):\n{nodes}"
        return super().format_help()


def parser(program: str) -> argparse.ArgumentParser:
    """The command line outside ``--ros-args``."""
    cli = _Parser(
        prog=program,
        usage=f"{program} [-h] [--nodes NAME[,NAME...]] [--ros-args [-p [NODE:]NAME:=VALUE]... "
              "[--params-file FILE]... [-r FROM:=TO]...]",
        description=__doc__.splitlines()[0].replace("``", ""),
        formatter_class=argparse.RawDescriptionHelpFormatter)
    cli.add_argument("--nodes", default=",".join(DEFAULT_NODES),
                     help=f"comma-separated nodes to host (default {','.join(DEFAULT_NODES)})")
    return cli


def main(args: list[str] | None = None) -> int:
    """Entry point of ``ros2 run kite_ros suite`` / ``kite-suite``."""
    argv = list(sys.argv if args is None else args)
    program = Path(argv[0]).name if argv else "kite-suite"
    own = argv[1:argv.index("--ros-args")] if "--ros-args" in argv else argv[1:]
    cli = parser(program)
    options = cli.parse_args(own)
    try:
        names = build_order([name for name in options.nodes.split(",") if name])
    except ValueError as error:
        cli.print_usage(sys.stderr)
        sys.stderr.write(f"{program}: error: --nodes: {error}\n")
        return EXIT_BAD_PARAMETER
    if not names:
        sys.stderr.write(f"{program}: error: --nodes names no node\n")
        return EXIT_BAD_PARAMETER
    ros = argv[argv.index("--ros-args"):] if "--ros-args" in argv else []
    return run_nodes([node_class(name) for name in names], [argv[0] if argv else program, *ros],
                     events=True, in_process_delivery=True)


if __name__ == "__main__":
    raise SystemExit(main())
