"""The one exception type of :mod:`kite_ros.recording`."""

from __future__ import annotations


class BagError(Exception):
    """A bag cannot be written, read or recovered; the message says which file and why."""
