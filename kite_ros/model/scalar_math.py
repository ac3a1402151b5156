"""A numpy-like namespace over :mod:`math` for plain floats.

The model's functions take ``xp``, the array namespace to compute with, so that one
implementation of each equation serves both a batch of kites (``xp=numpy``, vectorised) and the
simulator's single kite (``xp=SCALAR``), where numpy's per-call overhead on 0-d values would make
the real-time loop several times slower.
"""

from __future__ import annotations

import math
from types import SimpleNamespace
from typing import Any

import numpy as np


def _where(condition: bool, a: float, b: float) -> float:
    return a if condition else b


def _interp(x: float, points: Any, values: Any) -> float:
    return float(np.interp(x, points, values))


SCALAR = SimpleNamespace(
    sin=math.sin,
    cos=math.cos,
    sqrt=math.sqrt,
    arctan2=math.atan2,
    where=_where,
    minimum=min,
    maximum=max,
    interp=_interp,
)
