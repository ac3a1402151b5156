"""Graph change events for an rclpy node, from rcl's graph guard condition.

- rcl triggers a node's graph guard condition (``rcl_node_get_graph_guard_condition``) each time
  the middleware's view of the graph changes: a node, publisher or subscription appears or goes.
  rclpy's executors never wait on it, and rclpy does not expose it; so a node that reacts to new
  topics polls the graph, and misses what is published before its next scan.
- :class:`GraphEvents` waits for it on a thread of its own, in an rcl wait set of its own
  (``ctypes`` calls into the ``librcl`` that rclpy loaded), and on each change triggers an
  rclpy guard condition of the node: the callback then runs in the node's executor, as any
  other callback, never on the waiting thread.
- :meth:`GraphEvents.stop` joins the thread; it must run before the node is destroyed.
"""

from __future__ import annotations

import ctypes
import threading
from collections.abc import Callable
from pathlib import Path

from rclpy.node import Node

RCL_RET_OK = 0
RCL_RET_TIMEOUT = 2
WAIT_NS = 100_000_000
"""Longest wait of the thread before it looks whether it should stop, ns."""


class _WaitSet(ctypes.Structure):
    """``rcl_wait_set_t`` (rcl/wait.h): six (array, size) pairs, then ``impl``."""

    _fields_ = [(name, ctypes.c_void_p) for name in (
        "subscriptions", "size_of_subscriptions", "guard_conditions",
        "size_of_guard_conditions", "timers", "size_of_timers", "clients", "size_of_clients",
        "services", "size_of_services", "events", "size_of_events", "impl")]


class _Allocator(ctypes.Structure):
    """``rcutils_allocator_t``: four function pointers and a state."""

    _fields_ = [(name, ctypes.c_void_p) for name in (
        "allocate", "deallocate", "reallocate", "zero_allocate", "state")]


def _loaded_library(name: str) -> ctypes.CDLL:
    """The ``lib<name>.so`` this process has mapped already (rclpy's), by its path."""
    for line in Path("/proc/self/maps").read_text().splitlines():
        path = line.split()[-1]
        if Path(path).name == f"lib{name}.so":
            return ctypes.CDLL(path)
    return ctypes.CDLL(f"lib{name}.so")


def _rcl() -> ctypes.CDLL:
    rcl = _loaded_library("rcl")
    rcl.rcl_get_zero_initialized_wait_set.restype = _WaitSet
    rcl.rcl_wait_set_init.argtypes = [ctypes.POINTER(_WaitSet), *[ctypes.c_size_t] * 6,
                                      ctypes.c_void_p, _Allocator]
    rcl.rcl_wait_set_fini.argtypes = [ctypes.POINTER(_WaitSet)]
    rcl.rcl_wait_set_clear.argtypes = [ctypes.POINTER(_WaitSet)]
    rcl.rcl_wait_set_add_guard_condition.argtypes = [ctypes.POINTER(_WaitSet), ctypes.c_void_p,
                                                     ctypes.c_void_p]
    rcl.rcl_wait.argtypes = [ctypes.POINTER(_WaitSet), ctypes.c_int64]
    rcl.rcl_node_get_graph_guard_condition.argtypes = [ctypes.c_void_p]
    rcl.rcl_node_get_graph_guard_condition.restype = ctypes.c_void_p
    for function in ("rcl_wait_set_init", "rcl_wait_set_fini", "rcl_wait_set_clear",
                     "rcl_wait_set_add_guard_condition", "rcl_wait"):
        getattr(rcl, function).restype = ctypes.c_int
    return rcl


class GraphEvents:
    """Call ``callback`` in ``node``'s executor after each change of the ROS graph.

    Raises :class:`OSError` if rcl's functions cannot be reached (then poll instead).
    """

    def __init__(self, node: Node, callback: Callable[[], None]) -> None:
        self._rcl = _rcl()
        rcutils = _loaded_library("rcutils")
        rcutils.rcutils_get_default_allocator.restype = _Allocator
        self._graph = self._rcl.rcl_node_get_graph_guard_condition(node.handle.pointer)
        if not self._graph:
            raise OSError("rcl_node_get_graph_guard_condition failed")
        context = node.context.handle
        if context is None:
            raise OSError("the node's context is shut down")
        self._wait_set = self._rcl.rcl_get_zero_initialized_wait_set()
        ret = self._rcl.rcl_wait_set_init(ctypes.byref(self._wait_set), 0, 1, 0, 0, 0, 0,
                                          context.pointer, rcutils.rcutils_get_default_allocator())
        if ret != RCL_RET_OK:
            raise OSError(f"rcl_wait_set_init failed ({ret})")
        self._changed = node.create_guard_condition(callback)
        self._stopping = threading.Event()
        self._thread = threading.Thread(target=self._run, name="graph-events", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        wait_set = ctypes.byref(self._wait_set)
        while not self._stopping.is_set():
            self._rcl.rcl_wait_set_clear(wait_set)
            self._rcl.rcl_wait_set_add_guard_condition(wait_set, self._graph, None)
            ret = self._rcl.rcl_wait(wait_set, WAIT_NS)  # ctypes lets go of the GIL meanwhile
            if ret == RCL_RET_OK and not self._stopping.is_set():
                self._changed.trigger()
            elif ret != RCL_RET_TIMEOUT:
                return  # the context went: nothing to wait for any more

    def stop(self) -> None:
        """End the thread and free the wait set (idempotent); before the node is destroyed."""
        if self._stopping.is_set():
            return
        self._stopping.set()
        self._thread.join()
        self._rcl.rcl_wait_set_fini(ctypes.byref(self._wait_set))
