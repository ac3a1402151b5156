"""Bring-up of the node suite: the project's own small orchestrator of node processes.

``ros2 launch`` is not available here (``launch`` and ``launch_ros`` are not on PyPI), so this
module does what a launch file does for the suite, with plain processes:

- :func:`claim_domain_id` takes a ``ROS_DOMAIN_ID`` no other kite_ros run on the machine holds
  (an exclusive ``flock`` per domain), so parallel runs and test sessions never see each other;
- :class:`Bringup` starts each node's console script (``kite-<node>``, next to
  ``sys.executable``) with ``--ros-args --params-file ... -p ...``, all in one loopback
  environment (:func:`kite_ros.ros_env.child_env`) and one domain, each node's stdout and
  stderr into ``<log_dir>/<node>.log``; it waits for readiness on the ROS graph (through
  :class:`GraphWatcher`, a node of its own), aborts with the log tail of a node that dies early
  (:class:`NodeError`), and shuts the nodes down in the order the caller gives, a group at
  a time (the recorder last, so it keeps everything): SIGINT, then SIGTERM, then SIGKILL, to
  its own pids only;
- SIGINT and SIGTERM sent to the orchestrator are noted and raised as :class:`Interrupted` by
  the next check of whatever it is waiting on (every wait polls), so the caller's ``with``
  block ends and the same clean, ordered shutdown runs.

Nodes run in sessions of their own, so a Ctrl-C in the terminal reaches only the orchestrator,
which then stops them in order; each is also asked by the kernel (``PR_SET_PDEATHSIG``) to take a
SIGTERM if the orchestrator itself dies without cleaning up.
"""

from __future__ import annotations

import ctypes
import fcntl
import math
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import FrameType, TracebackType
from typing import IO, Any

from kite_ros.ros_env import bounded_teardown, child_env, loopback_env

__all__ = [
    "DOMAIN_IDS",
    "Bringup",
    "GraphWatcher",
    "Interrupted",
    "NodeError",
    "NodeProcess",
    "NodeSpec",
    "claim_domain_id",
    "cpu_seconds",
    "executable_path",
    "ros_args",
    "went_idle",
]

DOMAIN_IDS = range(1, 102)
"""Domains kite_ros runs claim; 0 is everybody's default domain and is never used."""

LOCK_PATTERN = "/tmp/kite_ros-domain-{}.lock"

STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGKILL)


def claim_domain_id(candidates: Sequence[int] = DOMAIN_IDS) -> tuple[int, IO[str]]:
    """Take a ROS domain id no other process holds; return it and the lock file to keep open.

    The lock (``flock`` on ``/tmp/kite_ros-domain-<id>.lock``) is held while the file stays open
    and goes when the process ends, however it ends. The search starts at a pid-dependent offset
    so that simultaneous runs rarely contend. :class:`RuntimeError` if every candidate is held.
    """
    offset = os.getpid() % len(candidates)
    for index in range(len(candidates)):
        domain_id = candidates[(offset + index) % len(candidates)]
        lock = open(LOCK_PATTERN.format(domain_id), "a")  # kept open: it is the lock
        try:
            fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            lock.close()
            continue
        lock.seek(0)
        lock.truncate()
        lock.write(f"{os.getpid()}\n")
        lock.flush()
        return domain_id, lock
    raise RuntimeError(f"every ROS domain id in {candidates} is held by another test run "
                       "or kite_ros run")


def executable_path(name: str) -> Path:
    """The console script ``name`` installed next to this interpreter (the venv's ``bin``)."""
    return Path(sys.executable).parent / name


def ros_args(params: Mapping[str, Any] | None = None,
             params_files: Iterable[str | Path] = (),
             remap: Mapping[str, str] | None = None) -> list[str]:
    """``--ros-args`` for a node: ``--params-file`` each, then ``-p`` each (so they win), ``-r``."""
    args = ["--ros-args"]
    for path in params_files:
        args += ["--params-file", str(path)]
    for key, value in (params or {}).items():
        args += ["-p", f"{key}:={_yaml_value(value)}"]
    for old, new in (remap or {}).items():
        args += ["-r", f"{old}:={new}"]
    return args


def _yaml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        if math.isnan(value):
            return ".nan"
        if math.isinf(value):
            return ".inf" if value > 0 else "-.inf"
        return repr(value)
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_yaml_value(item) if not isinstance(item, str) else f"'{item}'"
                               for item in value) + "]"
    return str(value)


@dataclass(frozen=True)
class NodeSpec:
    """One node of a bring-up.

    Attributes
    ----------
    name
        Label of the node in logs and messages (and its log file's name).
    executable
        Console script (resolved with :func:`executable_path`), or an absolute path.
    params_files
        ``--params-file`` arguments, in order.
    params
        ``-p name:=value`` overrides, applied after the files.
    remap
        ``-r old:=new`` remappings.
    publishes
        Topics this node must be publishing before it counts as ready (the graph shows a
        publisher of the node's name on each).
    arguments
        The program's own arguments, before ``--ros-args``.
    nodes
        Graph names of the nodes the process hosts (``kite-suite``: several); default
        ``(name,)``. Readiness, subscriptions and failures are asked by these names.

    """

    name: str
    executable: str
    params_files: tuple[str | Path, ...] = ()
    params: Mapping[str, Any] = field(default_factory=dict)
    remap: Mapping[str, str] = field(default_factory=dict)
    publishes: tuple[str, ...] = ()
    arguments: tuple[str, ...] = ()
    nodes: tuple[str, ...] = ()

    @property
    def hosted(self) -> tuple[str, ...]:
        """The graph names of the process's nodes."""
        return self.nodes or (self.name,)

    def command(self) -> list[str]:
        """The node's command line."""
        program = Path(self.executable) if os.path.isabs(self.executable) \
            else executable_path(self.executable)
        return [str(program), *self.arguments,
                *ros_args(self.params, self.params_files, self.remap)]


class NodeError(RuntimeError):
    """A node ended while the bring-up needed it, or did not get ready in time."""


class Interrupted(Exception):  # noqa: N818 (named for what happened, like KeyboardInterrupt)
    """The orchestrator received SIGINT or SIGTERM."""

    def __init__(self, signum: int) -> None:
        super().__init__(f"received {signal.Signals(signum).name}")
        self.signum = signum


def _parent_death_signal() -> Callable[[], None] | None:
    """A ``preexec_fn`` asking the kernel for SIGTERM when the orchestrator dies (Linux only)."""
    try:
        prctl = ctypes.CDLL(None, use_errno=True).prctl
    except (OSError, AttributeError):
        return None
    pr_set_pdeathsig = 1

    def preexec() -> None:
        prctl(pr_set_pdeathsig, int(signal.SIGTERM))

    return preexec


class NodeProcess:
    """A node running as a process of its own; stdout and stderr in one log file."""

    def __init__(self, spec: NodeSpec, log_path: Path, env: Mapping[str, str],
                 cwd: Path | None = None) -> None:
        self.spec = spec
        self.command = spec.command()
        self.log_path = log_path
        if not Path(self.command[0]).is_file():
            raise NodeError(f"{spec.name}: executable {self.command[0]} not found "
                             "(is the package installed in this environment?)")
        with log_path.open("wb") as log:
            self.process = subprocess.Popen(
                self.command, stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                env=dict(env), cwd=cwd, start_new_session=True,
                preexec_fn=_parent_death_signal())
        self.pid = self.process.pid
        self.started = time.monotonic()
        self.signals_sent: list[signal.Signals] = []

    @property
    def returncode(self) -> int | None:
        """Exit code once ended (negative: the signal that ended it), else None."""
        return self.process.poll()

    def log_tail(self, lines: int = 20) -> str:
        """The last ``lines`` lines the node wrote."""
        try:
            text = self.log_path.read_text(errors="replace")
        except OSError:
            return ""
        return "\n".join(text.splitlines()[-lines:])

    def stop(self, timeout: float = 5.0) -> int:
        """SIGINT, then SIGTERM, then SIGKILL, ``timeout`` s apart, to this pid; the exit code."""
        stop_processes([self], timeout)
        return self.process.wait()


def stop_processes(processes: Sequence[NodeProcess], timeout: float = 5.0) -> None:
    """Stop the processes at once: SIGINT to each, then SIGTERM, then SIGKILL to those left.

    The signals are ``timeout`` s apart; each process is waited for by its own pid. Stopping
    several at once overlaps their shut-downs (each takes a few tenths of a second: its
    readers' acknowledgements, its participant's destruction).
    """
    for sig in STOP_SIGNALS:
        running = [p for p in processes if p.returncode is None]
        if not running:
            return
        for process in running:
            process.signals_sent.append(sig)
            process.process.send_signal(sig)
        deadline = time.monotonic() + timeout
        for process in running:
            try:
                process.process.wait(timeout=max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                continue


class GraphWatcher:
    """An rclpy node of the orchestrator, in a context of its own, that looks at the graph.

    It never installs signal handlers (the orchestrator owns SIGINT/SIGTERM) and spins only while
    the orchestrator waits. :meth:`watch_clock` keeps the latest ``/clock`` time.
    """

    def __init__(self, domain_id: int, name: str = "kite_bringup") -> None:
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.signals import SignalHandlerOptions

        self._rclpy = rclpy
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=domain_id,
                   signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node(name, context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.clock_ns: int | None = None
        self._closed = False

    def watch_clock(self) -> None:
        """Subscribe to ``/clock``; :attr:`clock_ns` is then the latest time seen (ns)."""
        from rosgraph_msgs.msg import Clock

        from kite_ros.nodes.common import topic_qos

        def on_clock(message: Clock) -> None:
            self.clock_ns = message.clock.sec * 1_000_000_000 + message.clock.nanosec

        self.node.create_subscription(Clock, "/clock", on_clock, topic_qos(clock=True))

    def spin_once(self, timeout: float) -> None:
        """Process callbacks for at most ``timeout`` s."""
        self.executor.spin_once(timeout_sec=timeout)

    def publisher_nodes(self, topic: str) -> set[str]:
        """Names of the nodes publishing ``topic``."""
        return {info.node_name for info in self.node.get_publishers_info_by_topic(topic)}

    def subscriber_nodes(self, topic: str) -> set[str]:
        """Names of the nodes subscribed to ``topic``."""
        return {info.node_name for info in self.node.get_subscriptions_info_by_topic(topic)}

    def subscription_counts(self, topics: Iterable[str]) -> dict[str, int]:
        """How many subscriptions this node's graph shows on each of ``topics`` (absolute)."""
        return {topic: self.node.count_subscribers(topic) for topic in topics}

    def set_parameters(self, node: str, values: Mapping[str, Any], timeout: float = 10.0,
                       spin: Callable[[float], None] | None = None) -> None:
        """Set parameters of ``node`` through its ``set_parameters`` service.

        :class:`RuntimeError` if the service does not answer in ``timeout`` s or refuses a
        value (with the node's reason). ``spin`` replaces :meth:`spin_once` while waiting.
        """
        from rcl_interfaces.srv import SetParameters
        from rclpy.parameter import Parameter

        wait = spin or self.spin_once
        client: Any = self.node.create_client(SetParameters, f"{node}/set_parameters")
        try:
            deadline = time.monotonic() + timeout
            while not client.service_is_ready():
                if time.monotonic() > deadline:
                    raise RuntimeError(f"{node}/set_parameters is not available")
                wait(0.02)
            request = SetParameters.Request()
            request.parameters = [Parameter(name, value=value).to_parameter_msg()
                                  for name, value in values.items()]
            future = client.call_async(request)
            while not future.done():
                if time.monotonic() > deadline:
                    raise RuntimeError(f"{node}/set_parameters did not answer in {timeout:g} s")
                wait(0.02)
            response = future.result()
            if response is None:  # the call failed (the node went away)
                raise RuntimeError(f"{node}/set_parameters failed: {future.exception()}")
            for name, result in zip(values, response.results):
                if not result.successful:
                    raise RuntimeError(f"{node} refused {name}: {result.reason}")
        finally:
            self.node.destroy_client(client)

    def node_names(self) -> set[str]:
        """Names of the nodes in the graph."""
        return set(self.node.get_node_names())

    def close(self) -> None:
        """Destroy the node and its context; safe to call twice."""
        if self._closed:
            return
        self._closed = True
        self.executor.shutdown(timeout_sec=1.0)
        with bounded_teardown():
            self.node.destroy_node()
            self._rclpy.try_shutdown(context=self.context)


class Bringup:
    """Starts nodes, watches them, and stops them in order; a context manager.

    Parameters
    ----------
    log_dir
        Directory of the node logs (``<name>.log``) and of ``ROS_LOG_DIR``; created.
    domain_id
        ``ROS_DOMAIN_ID`` of every node and of the watcher; see :func:`claim_domain_id`.
    cwd
        Working directory of the nodes (relative paths in their parameters start there).
    stop_timeout
        Seconds between the signals of a node's stop.
    log
        Where progress lines go (default: stderr).

    On leaving the ``with`` block, every node still running is stopped, in the groups of
    :attr:`stop_order` if the caller set it (one group after the other, the nodes of a group
    at once), then one by one in reverse start order, and the signal handlers the
    orchestrator replaced are restored.

    """

    def __init__(self, log_dir: Path, domain_id: int, *, cwd: Path | None = None,
                 stop_timeout: float = 5.0, log: Callable[[str], None] | None = None) -> None:
        self.log_dir = Path(log_dir)
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self.domain_id = domain_id
        self.cwd = cwd
        self.stop_timeout = stop_timeout
        self.env = child_env(domain_id=domain_id, log_dir=str(self.log_dir))
        self.env.update({"PYTHONUNBUFFERED": "1", "RCUTILS_COLORIZED_OUTPUT": "0"})
        self.nodes: dict[str, NodeProcess] = {}
        self.stop_order: Sequence[Sequence[str]] | None = None
        self.exit_codes: dict[str, int] = {}
        self._log = log or (lambda line: print(line, file=sys.stderr, flush=True))
        self._signal: int | None = None
        self._interrupt_raised = False
        self._previous_handlers: dict[int, Any] = {}
        self._watcher: GraphWatcher | None = None
        self._entered = False

    # set-up and tear-down -----------------------------------------------------------------

    def __enter__(self) -> Bringup:
        for sig in (signal.SIGINT, signal.SIGTERM):
            self._previous_handlers[sig] = signal.signal(sig, self._on_signal)
        # The watcher's participant must be loopback-only like the nodes'.
        os.environ.update(loopback_env(domain_id=self.domain_id, log_dir=str(self.log_dir)))
        self._entered = True
        return self

    @property
    def watcher(self) -> GraphWatcher:
        """The orchestrator's view of the graph, made at its first use.

        Not at ``__enter__``: the first nodes then start while it is built (rclpy's import and
        a participant, 0.7 s at load 5), and discovery overlaps their imports.
        """
        if not self._entered:  # its participant needs the loopback environment __enter__ sets
            raise RuntimeError("use Bringup as a context manager")
        if self._watcher is None:
            self._watcher = GraphWatcher(self.domain_id)
        return self._watcher

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 traceback: TracebackType | None) -> None:
        try:
            self.shutdown()
        finally:
            if self._watcher is not None:
                self._watcher.close()
            for sig, handler in self._previous_handlers.items():
                signal.signal(sig, handler)

    def _on_signal(self, signum: int, _frame: FrameType | None) -> None:
        # Only noted here: raising from a handler could land between a Popen and its
        # bookkeeping. Every wait polls check(), which raises Interrupted.
        if self._signal is None:
            self._signal = signum
            self._log(f"received {signal.Signals(signum).name}: shutting down")

    @property
    def interrupted(self) -> int | None:
        """The signal (SIGINT or SIGTERM) the orchestrator received, if any."""
        return self._signal

    # nodes ---------------------------------------------------------------------------------

    def start(self, spec: NodeSpec) -> NodeProcess:
        """Start the node of ``spec``; its log is ``<log_dir>/<name>.log``."""
        if spec.name in self.nodes:
            raise ValueError(f"a node named {spec.name!r} is already started")
        process = NodeProcess(spec, self.log_dir / f"{spec.name}.log", self.env, self.cwd)
        self.nodes[spec.name] = process
        self._log(f"started {spec.name} (pid {process.pid}): {' '.join(process.command)}")
        return process

    def check(self, allowed_to_end: Iterable[str] = ()) -> None:
        """Raise :class:`Interrupted` on a new signal, :class:`NodeError` if a node has ended.

        The error carries the node's log tail. Nodes in ``allowed_to_end`` may have ended.
        """
        if self._signal is not None and not self._interrupt_raised:
            self._interrupt_raised = True
            raise Interrupted(self._signal)
        allowed = set(allowed_to_end)
        for name, process in self.nodes.items():
            code = process.returncode
            if code is not None and name not in allowed:
                raise NodeError(self._failure(name, f"ended with exit code {code}"))

    def process_of(self, name: str) -> str:
        """The process (its spec's name) that hosts graph node ``name``, or ``name`` itself."""
        for process, started in self.nodes.items():
            if name in started.spec.hosted:
                return process
        return name

    def _failure(self, name: str, what: str) -> str:
        name = self.process_of(name)
        process = self.nodes[name]
        return (f"node {name} (pid {process.pid}) {what}; last lines of {process.log_path}:\n"
                + _indent(process.log_tail()))

    def wait_until(self, predicate: Callable[[], bool], timeout: float, what: str,
                   *, node: str | None = None) -> None:
        """Spin the watcher until ``predicate()`` holds.

        Raises :class:`NodeError` if a node ends meanwhile or ``timeout`` s pass (naming
        ``node``, if given, as the one that did not get ready), and :class:`Interrupted` on a
        signal.
        """
        deadline = time.monotonic() + timeout
        while not predicate():
            self.check()
            if time.monotonic() > deadline:
                if node is not None:
                    raise NodeError(self._failure(node, f"was not ready in {timeout:g} s "
                                                         f"({what})"))
                raise NodeError(f"timed out after {timeout:g} s waiting for {what}")
            self.watcher.spin_once(0.02)

    def wait_ready(self, name: str, timeout: float = 30.0) -> None:
        """Wait until the nodes of process ``name`` are in the graph and publish its topics.

        Every node the process hosts must be in the graph, and every topic of its spec must
        have a publisher among them.
        """
        spec = self.nodes[name].spec
        watcher = self.watcher
        hosted = set(spec.hosted)

        def ready() -> bool:
            if not hosted <= watcher.node_names():
                return False
            return all(hosted & watcher.publisher_nodes(t) for t in spec.publishes)

        self.wait_until(ready, timeout, f"{name} in the graph, publishing "
                        f"{', '.join(spec.publishes) or 'nothing required'}", node=name)
        self._log(f"{name} is ready")

    def wait_subscribed(self, subscriber: str, topics: Iterable[str],
                        timeout: float = 30.0) -> None:
        """Wait until node ``subscriber`` has a subscription on every one of ``topics``."""
        watcher = self.watcher
        topics = list(topics)
        self.wait_until(lambda: all(subscriber in watcher.subscriber_nodes(t) for t in topics),
                        timeout, f"{subscriber} subscribed to {', '.join(topics)}",
                        node=subscriber)

    def wait_idle(self, name: str, timeout: float = 10.0, window: float = 0.25,
                  cpu_fraction: float = 0.05) -> bool:
        """Wait until node ``name``'s process uses under ``cpu_fraction`` of a core over a window.

        A recorder that has written everything it was sent goes idle: this is how a caller
        knows it has caught up. False if it is still busy after ``timeout`` s.
        """
        def spin(seconds: float) -> None:
            end = time.monotonic() + seconds
            while time.monotonic() < end:
                self.check()
                self.watcher.spin_once(0.02)

        return went_idle(self.nodes[self.process_of(name)].pid, cpu_fraction, timeout, window,
                         spin)

    def stop(self, *names: str) -> dict[str, int]:
        """Stop these nodes at once (SIGINT → SIGTERM → SIGKILL); their exit codes.

        The codes are also in :attr:`exit_codes`.
        """
        processes = [self.nodes[name] for name in names]
        stop_processes(processes, self.stop_timeout)
        codes = {}
        for name, process in zip(names, processes):
            codes[name] = self.exit_codes[name] = process.process.wait()
            forced = [s.name for s in process.signals_sent[1:]]
            self._log(f"stopped {name}: exit code {codes[name]}"
                      + (f" (needed {', '.join(forced)})" if forced else ""))
        return codes

    def shutdown(self) -> dict[str, int]:
        """Stop every node still running: the groups of :attr:`stop_order`, then the others."""
        groups = [list(group) for group in self.stop_order or ()]
        grouped = {name for group in groups for name in group}
        groups += [[name] for name in reversed(self.nodes) if name not in grouped]
        # A second signal to the orchestrator must not cut a node's stop short.
        previous = {sig: signal.signal(sig, signal.SIG_IGN) for sig in (signal.SIGINT,
                                                                        signal.SIGTERM)}
        try:
            for group in groups:
                running = [name for name in group
                           if name in self.nodes and name not in self.exit_codes]
                if running:
                    self.stop(*running)
        finally:
            for sig, handler in previous.items():
                signal.signal(sig, handler)
        return self.exit_codes


def went_idle(pid: int, cpu_fraction: float, timeout: float = 10.0, window: float = 0.25,
              wait: Callable[[float], None] = time.sleep) -> bool:
    """Whether process ``pid`` used under ``cpu_fraction`` of a core over a ``window`` (s).

    Polled until ``timeout`` s, ``wait(window)`` between readings (a caller that must spin
    meanwhile passes its own); False if it is still busy then.
    """
    deadline = time.monotonic() + timeout
    last = cpu_seconds(pid)
    while time.monotonic() < deadline:
        wait(window)
        now = cpu_seconds(pid)
        if now - last < cpu_fraction * window:
            return True
        last = now
    return False


def cpu_seconds(pid: int) -> float:
    """User + system CPU time of ``pid`` (s), from ``/proc/<pid>/stat``; 0 if it is gone."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except (OSError, IndexError):
        return 0.0
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _indent(text: str) -> str:
    return "\n".join(f"    {line}" for line in text.splitlines()) or "    (no output)"
