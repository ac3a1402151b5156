"""Real multi-process ROS 2 tests: node processes, an in-process probe node, a private domain.

Nothing here mocks ROS: nodes run as their own processes (the installed console scripts) and talk
to the probe over Fast DDS on loopback, in a ``ROS_DOMAIN_ID`` that this test run holds alone.

Use it through the fixtures of ``conftest.py``::

    def test_wind_publishes(launch, probe):
        node = launch("wind", params={"speed": 8.0})
        inbox = probe.subscribe("/wind", Vector3Stamped)
        assert probe.wait_for_publishers("/wind", 1, timeout=10)
        assert probe.spin_until(lambda: len(inbox) >= 5, timeout=5)
        assert inbox.messages[-1].vector.x == 8.0
        assert node.stop() == 0

- :func:`claim_domain_id` (:mod:`kite_ros.bringup`'s, shared with ``kite-scenario``) takes a
  domain no other kite_ros run on the machine uses (an exclusive ``flock`` on
  ``/tmp/kite_ros-domain-<id>.lock``, held until the process ends);
  ``conftest.py`` calls it once per session and exports it with the loopback environment.
- :class:`NodeProcess` is one node started with ``--ros-args``; stdout and stderr go to files the
  test reads (:meth:`NodeProcess.output`, :meth:`NodeProcess.wait_for_output`);
  :meth:`NodeProcess.stop` sends SIGINT, then SIGTERM, then SIGKILL, to our own pid only.
- :class:`Probe` is an rclpy node in the test process, in a context of its own: it subscribes
  (messages are kept with their receive times), publishes, waits for matches, and calls
  parameter services. Messages sent before discovery matches are lost (volatile durability):
  always ``wait_for_publishers``/``wait_for_subscribers`` before counting.
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

from kite_ros import bringup
from kite_ros.bringup import claim_domain_id
from kite_ros.ros_env import child_env, loopback_env

REPO = Path(__file__).resolve().parent.parent
BIN = Path(sys.executable).parent
"""The venv's bin directory, where pip put the ``kite-<node>`` console scripts."""

@dataclass
class Session:
    """The ROS environment of this test run, set by :func:`configure`."""

    domain_id: int
    log_dir: Path
    lock: IO[str] = field(repr=False)

    def env(self, extra: Mapping[str, str] | None = None) -> dict[str, str]:
        """Environment for a child process: ours, the loopback variables and our domain."""
        env = child_env(domain_id=self.domain_id, log_dir=str(self.log_dir))
        env.update({"PYTHONUNBUFFERED": "1", "RCUTILS_COLORIZED_OUTPUT": "0"})
        env.update(extra or {})
        return env

    def close(self) -> None:
        """Give the domain back (the lock also goes when the process ends)."""
        self.lock.close()


_session: Session | None = None


def configure(log_dir: Path) -> Session:
    """Claim a domain and put it, with the loopback variables, into this process's environment."""
    global _session
    if _session is None:
        domain_id, lock = claim_domain_id()
        log_dir.mkdir(parents=True, exist_ok=True)
        os.environ.update(loopback_env(domain_id=domain_id, log_dir=str(log_dir)))
        _session = Session(domain_id, log_dir, lock)
    return _session


def session() -> Session:
    """The session :func:`configure` set up (conftest does it at start-up)."""
    if _session is None:
        raise RuntimeError("harness.configure() has not run (is test/conftest.py loaded?)")
    return _session


def ros_args(params: Mapping[str, Any] | None = None, params_file: str | Path | None = None,
             namespace: str | None = None, remap: Mapping[str, str] | None = None,
             name: str | None = None) -> list[str]:
    """``--ros-args`` for a node: the orchestrator's, plus the namespace and node-name remaps."""
    remaps = {}
    if namespace is not None:
        remaps["__ns"] = namespace
    if name is not None:
        remaps["__node"] = name
    remaps.update(remap or {})
    files = [] if params_file is None else [params_file]
    return bringup.ros_args(params, files, remaps)


class NodeProcess:
    """A node running as its own process, with its output captured to files.

    Parameters
    ----------
    command : sequence of str
        Executable and arguments (e.g. ``[BIN/'kite-wind', '--ros-args', ...]``).
    log_prefix : Path
        ``<prefix>.out`` and ``<prefix>.err`` receive stdout and stderr.
    env : mapping
        The child's environment (see :meth:`Session.env`).
    """

    def __init__(self, command: Sequence[str], log_prefix: Path, env: Mapping[str, str],
                 cwd: Path | None = None) -> None:
        self.command = [str(part) for part in command]
        self.stdout_path = log_prefix.with_suffix(".out")
        self.stderr_path = log_prefix.with_suffix(".err")
        with self.stdout_path.open("wb") as out, self.stderr_path.open("wb") as err:
            self.started = time.monotonic()
            self.process = subprocess.Popen(self.command, stdout=out, stderr=err,
                                            stdin=subprocess.DEVNULL, env=dict(env),
                                            cwd=cwd or REPO, start_new_session=True)
        self.pid = self.process.pid
        self.signals_sent: list[signal.Signals] = []

    @property
    def returncode(self) -> int | None:
        """Exit code once the process has ended (negative: killed by that signal), else None."""
        return self.process.poll()

    def output(self) -> str:
        """Everything the node wrote so far, stdout then stderr."""
        return self.stdout_path.read_text(errors="replace") + \
            self.stderr_path.read_text(errors="replace")

    def wait_for_output(self, pattern: str, timeout: float = 10.0) -> re.Match[str]:
        """Wait until the output matches the regex ``pattern``; fail if it ends or times out."""
        deadline = time.monotonic() + timeout
        while True:
            match = re.search(pattern, self.output())
            if match:
                return match
            if self.returncode is not None:
                raise AssertionError(f"{self.command[0]} exited ({self.returncode}) before "
                                     f"printing {pattern!r}:\n{self.output()}")
            if time.monotonic() > deadline:
                raise AssertionError(f"{self.command[0]} printed no {pattern!r} in {timeout} s:"
                                     f"\n{self.output()}")
            time.sleep(0.05)

    def wait(self, timeout: float) -> int | None:
        """Wait for the process to end; its exit code, or None on timeout."""
        try:
            return self.process.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            return None

    def send(self, sig: signal.Signals) -> None:
        """Send ``sig`` to this node's own pid (never a group or a name)."""
        if self.returncode is None:
            self.signals_sent.append(sig)
            self.process.send_signal(sig)

    def stop(self, timeout: float = 5.0) -> int:
        """End the node: SIGINT, then SIGTERM, then SIGKILL, ``timeout`` s apart; its exit code.

        :attr:`signals_sent` tells which were needed.
        """
        for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGKILL):
            if self.returncode is not None:
                break
            self.send(sig)
            self.wait(timeout)
        code = self.process.wait()
        return code

    def shm_segments(self) -> set[Path]:
        """The Fast DDS shared-memory files (``/dev/shm/fastdds_*``) the process has mapped."""
        return _fastdds_mapped(Path(f"/proc/{self.pid}/maps"))


def deep_qos(depth: int = 10000) -> Any:
    """Reliable, keep-last ``depth``: a probe slower than a lockstep run still misses nothing.

    The suite's own QoS keeps 100 samples; a lockstep run publishes a period every few ms,
    faster than one Python process reading several topics takes them, and a keep-last reader
    loses the oldest once it falls that far behind. The middleware's threads fill this deep
    history instead.
    """
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth,
                      reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)


def fastdds_segments() -> set[Path]:
    """The Fast DDS shared-memory files (``/dev/shm/fastdds_*``) that exist now."""
    return set(Path("/dev/shm").glob("fastdds_*"))


def _fastdds_mapped(maps: Path) -> set[Path]:
    """The ``/dev/shm/fastdds_*`` files in a ``/proc/<pid>/maps``; none if the process is gone."""
    try:
        text = maps.read_text()
    except OSError:
        return set()
    return {Path(p) for p in re.findall(r"(/dev/shm/fastdds_\S+)", text)}


def mapped_by_live_processes() -> set[Path]:
    """The ``/dev/shm/fastdds_*`` files some live process (the probe, another node) has mapped."""
    return set().union(*map(_fastdds_mapped, Path("/proc").glob("[0-9]*/maps")))


class Launcher:
    """Starts nodes for one test and stops every one of them afterwards (the ``launch`` fixture).

    ``launch("wind", params={...}, params_file=..., namespace=..., extra_args=[...])`` starts
    ``<venv>/bin/kite-wind --ros-args ...``; ``executable=`` (a path, or a command as a list)
    runs another program instead, the ``--ros-args`` appended to it.
    """

    def __init__(self, log_dir: Path, session_: Session) -> None:
        self.log_dir = log_dir
        self.session = session_
        self.nodes: list[NodeProcess] = []

    def __call__(self, node: str, *, params: Mapping[str, Any] | None = None,
                 params_file: str | Path | None = None, namespace: str | None = None,
                 remap: Mapping[str, str] | None = None, name: str | None = None,
                 extra_args: Sequence[str] = (),
                 executable: str | Path | Sequence[str] | None = None,
                 env: Mapping[str, str] | None = None) -> NodeProcess:
        if executable is None:
            program = [str(BIN / f"kite-{node}")]
        elif isinstance(executable, (str, Path)):
            program = [str(executable)]
        else:
            program = [str(part) for part in executable]
        command = [*program, *ros_args(params, params_file, namespace, remap, name),
                   *extra_args]
        prefix = self.log_dir / f"{node}-{len(self.nodes)}"
        process = NodeProcess(command, prefix, self.session.env(env))
        self.nodes.append(process)
        return process

    def stop_all(self) -> None:
        for process in self.nodes:
            process.stop()


@dataclass
class Received:
    """One message the probe got, with its receive time (``time.monotonic()``, s)."""

    time: float
    message: Any


class Inbox:
    """Messages received on one topic, in order."""

    def __init__(self) -> None:
        self.received: list[Received] = []

    def __len__(self) -> int:
        return len(self.received)

    def __iter__(self) -> Iterator[Received]:
        return iter(self.received)

    @property
    def messages(self) -> list[Any]:
        return [item.message for item in self.received]

    @property
    def times(self) -> list[float]:
        return [item.time for item in self.received]

    def clear(self) -> None:
        self.received.clear()

    def _append(self, message: Any) -> None:
        self.received.append(Received(time.monotonic(), message))


class Probe:
    """An rclpy node inside the test process, on a context and executor of its own.

    It spins only while a test waits in :meth:`spin_for`, :meth:`spin_until` or the ``wait_for``
    helpers, so callbacks never race the test's assertions.
    """

    def __init__(self, name: str = "kite_probe") -> None:
        import rclpy
        from rclpy.executors import SingleThreadedExecutor

        self._rclpy = rclpy
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node(name, context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.inboxes: dict[str, Inbox] = {}
        self._subscriptions: dict[str, Any] = {}
        self._publishers: dict[str, Any] = {}
        self._closed = False

    def close(self) -> None:
        """Destroy the probe node and its context; safe to call twice."""
        if self._closed:
            return
        self._closed = True
        self.executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()
        self._rclpy.try_shutdown(context=self.context)

    def _qos(self, qos: Any) -> Any:
        if qos is not None:
            return qos
        from kite_ros.nodes.common import topic_qos

        return topic_qos()

    def subscribe(self, topic: str, msg_type: type, qos: Any = None) -> Inbox:
        """Subscribe to ``topic`` and return its inbox (also in ``inboxes[resolved name]``)."""
        inbox = Inbox()
        subscription = self.node.create_subscription(msg_type, topic, inbox._append,
                                                     self._qos(qos))
        self.inboxes[self._resolve(topic)] = inbox
        self._subscriptions[self._resolve(topic)] = subscription
        return inbox

    def _resolve(self, topic: str) -> str:
        return self.node.resolve_topic_name(topic)

    def publisher(self, topic: str, msg_type: type, qos: Any = None) -> Any:
        """Create (once) and return a publisher on ``topic``."""
        name = self._resolve(topic)
        if name not in self._publishers:
            self._publishers[name] = self.node.create_publisher(msg_type, topic, self._qos(qos))
        return self._publishers[name]

    def spin_for(self, seconds: float) -> None:
        """Process callbacks for ``seconds``."""
        deadline = time.monotonic() + seconds
        while (left := deadline - time.monotonic()) > 0:
            self.executor.spin_once(timeout_sec=min(left, 0.05))

    def spin_until(self, predicate: Callable[[], bool], timeout: float) -> bool:
        """Process callbacks until ``predicate()`` holds (True) or ``timeout`` s pass (False)."""
        deadline = time.monotonic() + timeout
        while not predicate():
            left = deadline - time.monotonic()
            if left <= 0:
                return False
            self.executor.spin_once(timeout_sec=min(left, 0.05))
        return True

    def wait_for_publishers(self, topic: str, n: int = 1, timeout: float = 10.0) -> bool:
        """Wait until ``n`` publishers match the probe's subscription to ``topic``.

        Counts matched publishers (``get_publisher_count``) if the probe subscribes to
        ``topic``, else publishers in the graph.
        """
        subscription = self._subscriptions.get(self._resolve(topic))
        count = subscription.get_publisher_count if subscription is not None else \
            (lambda: self.node.count_publishers(topic))
        return self.spin_until(lambda: count() >= n, timeout)

    def wait_for_subscribers(self, topic: str, n: int = 1, timeout: float = 10.0) -> bool:
        """Wait until ``n`` subscribers match the probe's publisher on ``topic``.

        Counts matched subscriptions (``get_subscription_count``) if the probe publishes on
        ``topic``, else subscriptions in the graph.
        """
        publisher = self._publishers.get(self._resolve(topic))
        count = publisher.get_subscription_count if publisher is not None else \
            (lambda: self.node.count_subscribers(topic))
        return self.spin_until(lambda: count() >= n, timeout)

    def call(self, service_type: type, service: str, request: Any, timeout: float = 10.0) -> Any:
        """Call ``service`` once it is there; its response (AssertionError on a time-out)."""
        client = self.node.create_client(service_type, service)
        try:
            if not self.spin_until(client.service_is_ready, timeout):
                raise AssertionError(f"service {service} not available in {timeout} s")
            future = client.call_async(request)
            if not self.spin_until(future.done, timeout):
                raise AssertionError(f"service {service} did not answer in {timeout} s")
            return future.result()
        finally:
            self.node.destroy_client(client)

    def set_parameters(self, node: str, values: Mapping[str, Any], *, atomic: bool = False,
                       timeout: float = 10.0) -> list[Any]:
        """Call ``<node>/set_parameters`` (one by one) or ``set_parameters_atomically``.

        Returns the ``SetParametersResult`` list: one per value, or one for an atomic set.
        """
        from rcl_interfaces.srv import SetParameters, SetParametersAtomically
        from rclpy.parameter import Parameter

        service_type = SetParametersAtomically if atomic else SetParameters
        request = service_type.Request()
        request.parameters = [Parameter(name, value=value).to_parameter_msg()
                              for name, value in values.items()]
        service = f"{node}/set_parameters{'_atomically' if atomic else ''}"
        response = self.call(service_type, service, request, timeout)
        return [response.result] if atomic else list(response.results)

    def get_parameters(self, node: str, names: Sequence[str],
                       timeout: float = 10.0) -> dict[str, Any]:
        """Call ``<node>/get_parameters``; the values by name.

        The service answers all or nothing: :class:`LookupError` if one name is undeclared or
        declared without a value.
        """
        from rcl_interfaces.srv import GetParameters
        from rclpy.parameter import parameter_value_to_python

        request = GetParameters.Request()
        request.names = list(names)
        response = self.call(GetParameters, f"{node}/get_parameters", request, timeout)
        if len(response.values) != len(names):
            raise LookupError(f"{node} has no value for one of {', '.join(names)}")
        return {name: parameter_value_to_python(value)
                for name, value in zip(names, response.values, strict=True)}
