"""Aerodynamic coefficient models of the kite: normal-force coefficient and centre of pressure.

The paper treats the kite as a flat plate that produces only a normal force (its Fig. 2): a
normal-force coefficient C_N(α) and a centre-of-pressure position x_COP(α)/c measured from the
leading edge, both functions of the angle of attack α (rad). Figure 2 is not given numerically, so
the project follows a documented flat-plate model and calibrates its free constants to the paper's
eigenvalues (see :data:`CALIBRATION`).

Every model is a frozen dataclass with one method, :meth:`coefficients`, that returns
``(C_N, x_COP/c)`` and works on floats and on numpy arrays alike: ``xp`` is the math namespace to
use (:mod:`numpy` for arrays, :data:`kite_ros.model.scalar_math.SCALAR` for plain floats, which is
an order of magnitude faster for a single kite in the simulator's real-time loop,
:data:`kite_ros.model.casadi_math.CASADI` for CasADi symbols). No model branches in Python on
a value: every choice goes through ``xp``.

The models
----------
:class:`FlatPlateAero`
    Attached flow below the stall angle α_s: C_N = C_Nα·α, the centre of pressure moving aft
    linearly from x_0 with α, as on low-aspect-ratio plates. Separated flow above α_s: the
    classical plate-in-separated-flow law C_N = C_N,90·sin α (Hoerner, *Fluid-Dynamic Drag*, 1965,
    ch. 3, and *Fluid-Dynamic Lift*, 1985, ch. 17; Hoerner's low-aspect-ratio plates give
    C_N,90 ≈ 1.17), with the centre of pressure moving linearly from its value at stall to
    mid-chord at α = 90° (a plate broadside to the flow, by symmetry). The jump at α_s is the
    stall discontinuity the paper's section 5 discusses.
:class:`LinearAero`
    The paper's continuous variant (eq. 26): C_N = C_Nα·α for all α, with the attached-flow
    centre of pressure continued for all α. Used for the bifurcation study (vector field h₂).
:class:`TabulatedAero`
    User-supplied tables of α, C_N and x_COP/c, linearly interpolated.

C_N is odd in α and x_COP is even, so a kite flying "upside down" gets the mirrored plate.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from typing import Any, Protocol

import numpy as np

__all__ = [
    "CALIBRATION",
    "AeroModel",
    "FlatPlateAero",
    "LinearAero",
    "TabulatedAero",
    "aero_from_dict",
]

#: How the default flat-plate constants were calibrated (see ``bench/calibrate_aero.py``).
CALIBRATION = """
The default constants of FlatPlateAero/LinearAero (cn_alpha, xcop_0, xcop_slope) were fitted by
least squares so that the linearised Table 1 kite at δ = 45°, W0 = 6 m/s reproduces the paper's
Tables 2 and 3 (pitch η = -5.02 1/s, ω = 10.82 rad/s; pendulum η = -0.16 1/s, ω = 0.22 rad/s),
each target weighted by its own magnitude. The stall constants (alpha_stall, cn_90) do not enter
those eigenvalues; alpha_stall was chosen with the paper's section 5 and 6 in view (see README).
"""


class AeroModel(Protocol):
    """What the equations of motion need from an aerodynamic model."""

    @property
    def alpha_stall(self) -> float:
        """Stall angle α_s (rad); ``math.inf`` for a model that never stalls."""
        ...

    def coefficients(self, alpha: Any, xp: Any = np) -> tuple[Any, Any]:
        """Return ``(C_N, x_COP/c)`` at angle of attack ``alpha`` (rad)."""
        ...


def _require(condition: bool, message: str) -> None:
    if not condition:
        raise ValueError(message)


def _finite(name: str, value: float) -> float:
    value = float(value)
    _require(math.isfinite(value), f"{name} must be finite, got {value}")
    return value


@dataclass(frozen=True)
class LinearAero:
    """The continuous aerodynamics of the paper's eq. 26: C_N = C_Nα·α for every α.

    Parameters
    ----------
    cn_alpha
        Normal-force slope C_Nα (1/rad).
    xcop_0
        Centre of pressure at α = 0, as a fraction of the chord from the leading edge.
    xcop_slope
        Aft motion of the centre of pressure with |α| (chord fractions per rad).

    """

    cn_alpha: float = 2.585151
    xcop_0: float = 0.192899
    xcop_slope: float = 0.526714
    alpha_stall: float = field(default=math.inf, init=False)

    def __post_init__(self) -> None:
        _require(_finite("cn_alpha", self.cn_alpha) > 0, "cn_alpha must be positive")
        _finite("xcop_0", self.xcop_0)
        _finite("xcop_slope", self.xcop_slope)

    def coefficients(self, alpha: Any, xp: Any = np) -> tuple[Any, Any]:
        """Return ``(C_N, x_COP/c)`` at ``alpha`` (rad)."""
        return self.cn_alpha * alpha, self.xcop_0 + self.xcop_slope * abs(alpha)


@dataclass(frozen=True)
class FlatPlateAero:
    """Flat plate with stall: linear attached flow below α_s, C_N,90·sin α above it.

    Parameters
    ----------
    cn_alpha, xcop_0, xcop_slope
        The attached-flow law, as in :class:`LinearAero`.
    alpha_stall
        Stall angle α_s (rad).
    cn_90
        Separated-flow normal-force coefficient of the plate broadside to the flow.

    """

    cn_alpha: float = LinearAero.cn_alpha
    xcop_0: float = LinearAero.xcop_0
    xcop_slope: float = LinearAero.xcop_slope
    alpha_stall: float = math.radians(30.0)
    cn_90: float = 1.17

    def __post_init__(self) -> None:
        LinearAero(self.cn_alpha, self.xcop_0, self.xcop_slope)  # validates those constants
        _require(
            0 < _finite("alpha_stall", self.alpha_stall) < math.pi / 2,
            f"alpha_stall must be in (0, 90°), got {math.degrees(self.alpha_stall):.6g}°",
        )
        _require(_finite("cn_90", self.cn_90) > 0, "cn_90 must be positive")
        xcop_at_stall = self.xcop_0 + self.xcop_slope * self.alpha_stall
        _require(
            0 <= self.xcop_0 <= 1 and 0 <= xcop_at_stall <= 1,
            "xcop_0 and the centre of pressure at stall must lie on the chord (0..1)",
        )

    @property
    def attached(self) -> LinearAero:
        """The attached-flow law alone, continued past stall (the paper's h₂ vector field)."""
        return LinearAero(self.cn_alpha, self.xcop_0, self.xcop_slope)

    def coefficients(self, alpha: Any, xp: Any = np) -> tuple[Any, Any]:
        """Return ``(C_N, x_COP/c)`` at ``alpha`` (rad)."""
        size = abs(alpha)
        stalled = size > self.alpha_stall
        xcop_stall = self.xcop_0 + self.xcop_slope * self.alpha_stall
        # C_N,90·sin α is odd in α by itself, as C_N must be.
        cn = xp.where(stalled, self.cn_90 * xp.sin(alpha), self.cn_alpha * alpha)
        # Past stall the centre of pressure moves on to mid-chord at 90°, linearly in α.
        frac = xp.minimum((size - self.alpha_stall) / (math.pi / 2 - self.alpha_stall), 1.0)
        xcop = xp.where(
            stalled,
            xcop_stall + (0.5 - xcop_stall) * frac,
            self.xcop_0 + self.xcop_slope * size,
        )
        return cn, xcop


@dataclass(frozen=True)
class TabulatedAero:
    """Aerodynamics interpolated linearly in user-supplied tables.

    Parameters
    ----------
    alpha
        Angles of attack (rad), strictly increasing.
    cn
        C_N at those angles.
    xcop_over_c
        x_COP/c at those angles.
    alpha_stall
        Stall angle (rad) reported by the flight-state flags; ``inf`` if the table has none.

    Outside the table the end values are held.

    """

    alpha: Any
    cn: Any
    xcop_over_c: Any
    alpha_stall: float = math.inf

    def __post_init__(self) -> None:
        arrays = {}
        for name in ("alpha", "cn", "xcop_over_c"):
            values = np.asarray(getattr(self, name), dtype=float)
            _require(values.ndim == 1 and values.size >= 2, f"{name} must be a 1-D table of ≥ 2")
            _require(bool(np.all(np.isfinite(values))), f"{name} must be finite")
            arrays[name] = values
            object.__setattr__(self, name, values)
        _require(
            arrays["alpha"].size == arrays["cn"].size == arrays["xcop_over_c"].size,
            "alpha, cn and xcop_over_c must have the same length",
        )
        _require(bool(np.all(np.diff(arrays["alpha"]) > 0)), "alpha must be strictly increasing")
        _require(
            not math.isnan(float(self.alpha_stall)) and float(self.alpha_stall) > 0,
            "alpha_stall must be positive",
        )

    def coefficients(self, alpha: Any, xp: Any = np) -> tuple[Any, Any]:
        """Return ``(C_N, x_COP/c)`` at ``alpha`` (rad)."""
        return xp.interp(alpha, self.alpha, self.cn), xp.interp(alpha, self.alpha,
                                                                 self.xcop_over_c)


def aero_from_dict(spec: dict[str, Any]) -> AeroModel:
    """Build an aerodynamic model from a parameter-file mapping.

    ``spec['model']`` is ``flat_plate``, ``linear`` or ``tabulated``; angles a person types are in
    degrees and say so (``alpha_stall_deg``, ``alpha_deg``). Unknown keys are refused by name.
    """
    spec = dict(spec)
    kind = spec.pop("model", "flat_plate")
    if "alpha_stall_deg" in spec:
        spec["alpha_stall"] = math.radians(float(spec.pop("alpha_stall_deg")))
    if kind == "tabulated" and "alpha_deg" in spec:
        spec["alpha"] = np.radians(np.asarray(spec.pop("alpha_deg"), dtype=float))
    classes: dict[str, type] = {
        "flat_plate": FlatPlateAero,
        "linear": LinearAero,
        "tabulated": TabulatedAero,
    }
    if kind not in classes:
        raise ValueError(f"aero.model must be one of {sorted(classes)}, got {kind!r}")
    cls = classes[kind]
    allowed = {f.name for f in fields(cls) if f.init}
    unknown = sorted(set(spec) - allowed)
    if unknown:
        raise ValueError(f"unknown aero parameter(s) for {kind}: {', '.join(unknown)}")
    return cls(**spec)
