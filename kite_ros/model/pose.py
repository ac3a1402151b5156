"""The kite's pose in the ROS ``world`` frame.

Frames (REP-103)
----------------
``world``: ENU with x pointing downwind (east = downwind), y north, z up. It is the paper's earth
frame T as it stands: x downwind, z up, y = z × x completing a right-handed frame; its origin is
the line's ground anchor. The kite moves in the x–z plane (y = 0).

``kite``: origin at the centre of mass; x forward (towards the leading edge, into the wind), y to
the kite's left (along the span), z along the plate normal n = (sin θ, 0, cos θ), the direction of
the aerodynamic force for C_N > 0. At θ = 0 it is ``world`` turned 180° about z; a nose-up pitch
θ is then a rotation of −θ about the kite's own y axis (REP-103: positive about y is nose down).
So q(world→kite) = q_z(π) ⊗ q_y(−θ).
"""

from __future__ import annotations

import math
from typing import NamedTuple

from kite_ros.model.dynamics import Bridle, com_position
from kite_ros.model.params import KiteParams
from kite_ros.model.scalar_math import SCALAR

__all__ = ["Pose", "kite_pose", "line_anchor_point"]


class Pose(NamedTuple):
    """Position (m) and orientation quaternion (x, y, z, w) in ``world``."""

    x: float
    y: float
    z: float
    qx: float
    qy: float
    qz: float
    qw: float


def kite_pose(
    params: KiteParams, gamma: float, theta: float, delta: float, r: float | None = None,
    l: float | None = None,
) -> Pose:
    """Pose of the ``kite`` frame in ``world`` for line angle Γ, pitch θ, bridle angle δ (rad).

    ``r`` and ``l`` (m) default to ``params.r`` and ``params.l``.
    """
    bridle = Bridle(delta, params.r if r is None else r, l=l)
    x, z = com_position(params, (gamma, 0.0, theta, 0.0), bridle, SCALAR)
    # q_z(π) = (0, 0, 1, 0) times q_y(−θ) = (0, −sin θ/2, 0, cos θ/2) is (sin θ/2, 0, cos θ/2, 0).
    s, c = math.sin(theta / 2.0), math.cos(theta / 2.0)
    return Pose(x, 0.0, z, s, 0.0, c, 0.0)


def line_anchor_point(
    params: KiteParams, gamma: float, l: float | None = None
) -> tuple[float, float, float]:
    """The confluence point Q, where the main line meets the bridle, in ``world`` (m).

    ``l`` is the line length (m), ``params.l`` by default.
    """
    length = params.l if l is None else l
    return length * math.cos(gamma), 0.0, length * math.sin(gamma)
