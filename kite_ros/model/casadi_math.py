"""A numpy-like namespace over CasADi, so the model's equations evaluate symbolically.

- The model's functions take ``xp``; with ``xp=CASADI`` and CasADi symbols (``SX``/``MX``) for
  the state, bridle motion or wind they return expressions of the same equations the simulator
  integrates (one implementation), which CasADi differentiates exactly for the NMPC law.
- Mirrors :data:`kite_ros.model.scalar_math.SCALAR`; ``where`` is ``casadi.if_else`` (both
  branches are built, one is taken), ``interp`` is linear with the end values held, like
  :func:`numpy.interp`.
"""

from __future__ import annotations

from types import SimpleNamespace
from typing import Any

import casadi


def _interp(x: Any, points: Any, values: Any) -> Any:
    lo, hi = float(points[0]), float(points[-1])
    # pw_lin extrapolates; numpy.interp holds the end values, so clamp first.
    return casadi.pw_lin(casadi.fmin(casadi.fmax(x, lo), hi), casadi.DM(list(points)),
                         casadi.DM(list(values)))


CASADI = SimpleNamespace(
    sin=casadi.sin,
    cos=casadi.cos,
    sqrt=casadi.sqrt,
    arctan2=casadi.atan2,
    where=casadi.if_else,
    minimum=casadi.fmin,
    maximum=casadi.fmax,
    abs=casadi.fabs,
    interp=_interp,
)
