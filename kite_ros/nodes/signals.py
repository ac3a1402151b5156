"""SIGINT and SIGTERM for the nodes: the first one stops the node cleanly, later ones are logged.

- rclpy's own handlers are off (``rclpy.init(signal_handler_options=SignalHandlerOptions.NO)``):
  they shut the context down from inside the handler while the executor may be mid-callback,
  then chain to the handler that was there before, Python's, which raises KeyboardInterrupt
  wherever the main thread is, also while the recorder writes its bag's summary. Under load,
  five SIGINTs 10 ms apart killed the recorder that way (exit -2, no ``metadata.yaml``).
- :data:`STOP` only notes the first signal; :func:`spin` sees it within :data:`POLL_S` and
  returns, and ``run_node`` then destroys the node and shuts the context down, in that order.
- Once stopping, a further SIGINT or SIGTERM is logged and ignored: the node finishes (the bag is
  completed) and exits 0. Only SIGKILL ends it sooner (a recorder's bag: ``kite-bag recover``).
- When ``run_node`` is done they are ignored outright (:meth:`StopRequest.ignore`): Python's own
  exit would otherwise give them their default action back, and one landing then killed a node
  that had finished cleanly (exit -15).
- A node that cannot go on (the recorder on a full disk) calls :func:`request_stop` with its
  exit code, after logging why.
"""

from __future__ import annotations

import signal
from collections.abc import Callable
from types import FrameType

import rclpy.logging
from rclpy.executors import Executor

SIGNALS = (signal.SIGINT, signal.SIGTERM)
POLL_S = 0.1
"""Longest wait in one ``spin_once``: a Python signal handler runs only between two waits."""


class StopRequest:
    """Whether, and why, the process should stop; the exit code it should give."""

    def __init__(self) -> None:
        self.requested = False
        self.exit_code = 0
        self.logger_name = "kite_ros"

    def install(self, logger_name: str) -> None:
        """Handle SIGINT and SIGTERM from now on; ``logger_name`` names the node in log lines."""
        self.logger_name = logger_name
        for sig in SIGNALS:
            signal.signal(sig, self._on_signal)

    def ignore(self) -> None:
        """Ignore SIGINT and SIGTERM for the rest of the process, its interpreter's exit included.

        Python's finalisation puts the default action back for signals that had a Python
        handler (a signal then kills the process: exit -2 or -15), but keeps an ignored one
        ignored.
        """
        for sig in SIGNALS:
            signal.signal(sig, signal.SIG_IGN)

    def request(self, exit_code: int = 0) -> None:
        """Ask :func:`spin` to return; the first non-zero exit code asked for is kept.

        A failure while stopping (the recorder's last write) still gives a non-zero exit.
        """
        self.requested = True
        if not self.exit_code:
            self.exit_code = exit_code

    def _on_signal(self, signum: int, _frame: FrameType | None) -> None:
        name = signal.Signals(signum).name
        if self.requested:
            # Only a line: raising here would interrupt the finalisation this signal waits for.
            rclpy.logging.get_logger(self.logger_name).warning(
                f"{name} received while shutting down: ignored, finishing first "
                "(SIGKILL stops at once)")
            return
        self.request(0)


STOP = StopRequest()
"""The process's one stop request (signal handlers are per process)."""


def request_stop(exit_code: int) -> None:
    """Stop the running node with ``exit_code`` (log the reason first)."""
    STOP.request(exit_code)


def spin(executor: Executor, before_wait: Callable[[], None] | None = None) -> None:
    """Spin ``executor`` until a stop is requested or its context is shut down.

    ``before_wait`` runs before each wait (an in-process bus's queued deliveries).
    """
    while not STOP.requested and executor.context.ok():
        if before_wait is not None:
            before_wait()
        executor.spin_once(timeout_sec=POLL_S)
