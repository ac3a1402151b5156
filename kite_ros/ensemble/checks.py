"""What refuses an ensemble before anything flies: :class:`EnsembleError` and the kernel asked for.

Apart from :mod:`~kite_ros.ensemble.engine` (which re-exports both) so that ``kite-analyze``
reports a bad ``--kernel`` or ``KITE_ROS_KERNEL`` without importing the flights, the model and
scipy first (0.5-0.9 s of CPU a refusal instead of 1.2-1.8 s, measured at load 3).
"""

from __future__ import annotations

import os

from kite_ros.compiled import CompileError, kernel_choice

__all__ = ["EnsembleError", "kernel_name"]


class EnsembleError(RuntimeError):
    """An ensemble that cannot run: no scheduler, workers of another version, a failed task."""


def kernel_name(kernel: str | None = None) -> str:
    """The kernel an ensemble asks for: ``kernel``, else ``KITE_ROS_KERNEL``, else ``auto``.

    :class:`EnsembleError` for a name :func:`~kite_ros.compiled.kernel_choice` refuses, or one
    this process cannot have.
    """
    name = kernel or os.environ.get("KITE_ROS_KERNEL") or "auto"
    try:
        kernel_choice(name)
    except (ValueError, CompileError) as error:
        raise EnsembleError(str(error)) from None
    return name
