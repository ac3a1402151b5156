"""The kites the paper's figures are drawn for, beyond Table 1, with their assumptions stated.

Alexander & Stevenson's kite (the paper's Fig. 3)
-------------------------------------------------
The paper gives: 6 kg, 27 m², front bridle 0.75c, aft bridle 1.0c, "r = 0.7289 m and
δ = 72.535°", centre of mass inferred at 0.5c. Reading the bridle figures as the lengths of the two
bridle legs, from the leading edge and from the trailing edge to the confluence point Q, the
triangle they form with the chord puts Q at 0.28125c along the chord and 0.6953c below it, so that
from the centre of mass at 0.5c

    r = 0.7289 c,    δ = 72.535°,

which are the paper's two numbers to all the digits it prints. The chord is therefore c = 1 m
(:func:`bridle_from_legs` does the geometry; a test holds it to the paper's digits). A square kite
of 27 m² (c ≈ 5.2 m) would need r ≈ 3.8 m for the same bridle, so it is not what was meant.
Not given, and only needed to mark stability (the equilibria do not depend on them): the line
length, taken as Table 1's 100 m, and the radius of gyration, that of a uniform plate about its
mid-chord, c/√12.

Up to three equilibria
----------------------
With the project's flat plate C_N drops abruptly at α_s, and a discontinuous C_N has no equilibrium
*at* the drop. The paper's Fig. 2 draws the drop as a steep but continuous fall, and through it
runs the third, middle equilibrium that joins the attached and the stalled branches.
:func:`continuous_stall` gives the project's plate with its drop spread over a small angle
(a table for :class:`kite_ros.aero.TabulatedAero`), so that the middle branch appears, as in the
paper; outside that angle the coefficients are the project's.
"""

from __future__ import annotations

import math

import numpy as np

from kite_ros.aero import FlatPlateAero, TabulatedAero
from kite_ros.model import KiteParams

__all__ = [
    "ALEXANDER_STEVENSON_DELTA",
    "alexander_stevenson_kite",
    "bridle_from_legs",
    "continuous_stall",
]

#: The bridle angle of the paper's Fig. 3 (rad).
ALEXANDER_STEVENSON_DELTA = math.radians(72.535)


def bridle_from_legs(front: float, aft: float, x_com: float) -> tuple[float, float]:
    """Bridle length and angle of a two-leg bridle, all lengths in chords.

    Parameters
    ----------
    front
        Length of the front leg, leading edge to the confluence point Q (chords).
    aft
        Length of the aft leg, trailing edge to Q (chords).
    x_com
        Centre of mass from the leading edge (chords).

    Returns
    -------
    r_over_c, delta : float
        Distance from Q to the centre of mass (chords) and the bridle angle δ (rad): the angle of
        G − Q to the chord line, measured from the trailing-edge direction, as in the paper's
        Fig. 1 (G = Q + r (cos(δ − θ), sin(δ − θ)) with the chord along the wind at θ = 0).

    """
    # Q below the chord: x² + y² = front², (1 − x)² + y² = aft².
    x = (1.0 + front**2 - aft**2) / 2.0
    depth_sq = front**2 - x**2
    if depth_sq <= 0:
        raise ValueError(f"bridle legs {front} and {aft} chords do not meet below the chord")
    depth = math.sqrt(depth_sq)
    along = x_com - x
    return math.hypot(along, depth), math.atan2(depth, along)


def continuous_stall(aero: FlatPlateAero, width: float = math.radians(2.0)) -> TabulatedAero:
    """The flat plate with its stall drop spread linearly over ``width`` (rad) above α_s.

    Parameters
    ----------
    aero
        The project's flat plate.
    width
        Angle (rad) over which C_N and x_COP go from their attached values at α_s to their
        separated values at α_s + width.

    Returns
    -------
    TabulatedAero
        Sampled every 0.05° on [−180°, 180°]; ``alpha_stall`` stays α_s.

    """
    alpha = np.radians(np.arange(-180.0, 180.0 + 1e-9, 0.05))
    stall = aero.alpha_stall
    inside = (np.abs(alpha) > stall) & (np.abs(alpha) < stall + width)
    corners = np.array([-stall - width, -stall, stall, stall + width])
    alpha = np.union1d(alpha[~inside], corners)
    cn, xcop = aero.coefficients(alpha)
    return TabulatedAero(alpha, cn, xcop, alpha_stall=stall)


def alexander_stevenson_kite(aero: FlatPlateAero | None = None) -> KiteParams:
    """Alexander & Stevenson's kite as the paper's Fig. 3 uses it (see the module notes).

    Parameters
    ----------
    aero
        Flat-plate model; the project's calibrated plate by default. Its stall drop is spread
        by :func:`continuous_stall`.

    """
    chord = 1.0  # m: the paper's r = 0.7289 m over the legs' r/c = 0.7289 (module notes)
    return KiteParams(
        m=6.0,
        A=27.0,
        c=chord,
        r=0.7289,
        x_com=0.5 * chord,
        r_g=chord / math.sqrt(12.0),
        l=100.0,
        aero=continuous_stall(aero or FlatPlateAero()),
    )
