"""The loopback-only ROS 2 environment every kite_ros process runs in.

Fast DDS multicasts discovery on every interface by default; these machines may only talk over
loopback. :func:`loopback_env` gives the variables that keep discovery and data on 127.0.0.1 and
shared memory, and :func:`apply_loopback_defaults` sets the ones a user has not set, so that every
executable of the package is safe even when started by hand. No ROS import here.

- ``FASTDDS_DEFAULT_PROFILES_FILE``: the shipped ``config/fastdds-localhost.xml`` (UDP on
  127.0.0.1, shared memory, unicast discovery with 127.0.0.1 as initial peer).
- ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``: the project's isolation rule, which keeps
  discovery on this host even where the profile is missing or broken. rmw_fastrtps then adds a
  UDPv4 transport of its own beside the profile's, without its interface whitelist: its two
  output sockets (send-only, ephemeral ports) are bound to 0.0.0.0 and the host's address, while
  everything the nodes listen on stays on 127.0.0.1 (``test/test_sockets.py``; README, "Sockets").

:func:`bounded_teardown` bounds the middleware's teardown of a process's nodes and context.
"""

from __future__ import annotations

import contextlib
import faulthandler
import os
import tempfile
from collections.abc import Iterator, Mapping
from pathlib import Path

PACKAGE = "kite_ros"
PROFILE_NAME = "fastdds-localhost.xml"

TEARDOWN_LIMIT_S = 10.0
"""Longest wall time (s) for a process's teardown of its nodes and context in the middleware.

Past it the process prints every thread's stack and ends with status 1 (``faulthandler``'s
watchdog, a C thread: the hung thread holds the GIL). Seen once in 15 simultaneous stops of
three nodes (session 15): a simulator's teardown spun 12 min at 64 % of a core in Fast DDS 3.2's
``DomainParticipant::set_listener``, which waits with no time limit for a discovery callback
that, to finish, needs the lock that loop keeps retaking (eProsima/Fast-DDS#6513). A normal
teardown takes well under a second; what must outlive a hang (the recorder's bag) is done
before it."""


@contextlib.contextmanager
def bounded_teardown() -> Iterator[None]:
    """Within: destroy the nodes and shut the context down, within :data:`TEARDOWN_LIMIT_S`."""
    faulthandler.dump_traceback_later(TEARDOWN_LIMIT_S, exit=True)
    try:
        yield
    finally:
        faulthandler.cancel_dump_traceback_later()


def config_dir() -> Path:
    """Directory of the package's shipped configuration files.

    The source tree (and an editable install) has ``config/`` next to the package; a colcon or
    wheel install has it in ``share/kite_ros/config`` under the install prefix.
    """
    source = Path(__file__).resolve().parent.parent / "config"
    if (source / PROFILE_NAME).is_file():
        return source
    for prefix in _prefixes():
        installed = prefix / "share" / PACKAGE / "config"
        if (installed / PROFILE_NAME).is_file():
            return installed
    raise FileNotFoundError(f"cannot find the {PACKAGE} config directory (looked in {source})")


def _prefixes() -> list[Path]:
    import sys

    found = [Path(p) for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    return [*found, Path(sys.prefix)]


def loopback_env(domain_id: int | None = None, log_dir: str | None = None) -> dict[str, str]:
    """Environment variables for a loopback-only ROS 2 process.

    Parameters
    ----------
    domain_id
        ``ROS_DOMAIN_ID`` (0..101). ``None`` leaves it out (the caller's value or ROS's 0).
    log_dir
        ``ROS_LOG_DIR``; rclpy cannot initialise without it or ``HOME``. ``None`` picks a
        ``kite_ros`` folder in the system's temporary directory.
    """
    env = {
        "RMW_IMPLEMENTATION": "rmw_fastrtps_cpp",
        "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST",
        "FASTDDS_DEFAULT_PROFILES_FILE": str(config_dir() / PROFILE_NAME),
        "ROS_LOG_DIR": log_dir or str(Path(tempfile.gettempdir()) / "kite_ros-log"),
    }
    if domain_id is not None:
        if not 0 <= domain_id <= 101:
            raise ValueError(f"ROS_DOMAIN_ID must be in 0..101, got {domain_id}")
        env["ROS_DOMAIN_ID"] = str(domain_id)
    return env


def child_env(base: Mapping[str, str] | None = None, **kwargs: object) -> dict[str, str]:
    """``base`` (default: this process's environment) with the loopback variables forced on."""
    env = dict(os.environ if base is None else base)
    env.update(loopback_env(**kwargs))  # type: ignore[arg-type]
    return env


def apply_loopback_defaults() -> None:
    """Set the loopback variables this process lacks; call before ``rclpy.init``.

    Values the user set are kept, so an explicit ``ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET`` on a
    real robot network still works.
    """
    for key, value in loopback_env().items():
        os.environ.setdefault(key, value)
    Path(os.environ["ROS_LOG_DIR"]).mkdir(parents=True, exist_ok=True)
