"""The one exception type of :mod:`kite_ros.recording`."""

from __future__ import annotations


class BagError(Exception):
    """A bag cannot be written, read or recovered; the message says which file and why."""


class StorageWriteError(BagError):
    """The storage file or ``metadata.yaml`` could not be written (a full disk, an I/O error).

    The message names the file and the cause. What the file held before stays on disk, and
    ``kite-bag recover`` rebuilds a bag from its complete chunks.
    """
