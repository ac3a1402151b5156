"""The kite's physical parameters (the paper's Table 1), validated, loadable from YAML."""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any

import yaml

from kite_ros.aero import AeroModel, FlatPlateAero, aero_from_dict

__all__ = ["KiteParams", "load_params"]


@dataclass(frozen=True)
class KiteParams:
    """Physical parameters of a single-line kite, SI units; defaults are the paper's Table 1.

    Attributes
    ----------
    m
        Kite mass (kg).
    c
        Chord (m).
    A
        Area (m²).
    r_g
        Radius of gyration about the pitch axis (m); I_y = m·r_g².
    r
        Bridle length, confluence point Q to centre of mass (m).
    l
        Main line length, ground to Q (m).
    x_com
        Centre of mass from the leading edge, along the chord (m).
    rho
        Air density (kg/m³).
    g
        Gravity (m/s²).
    aero
        Aerodynamic model (:mod:`kite_ros.aero`), which also holds the stall angle.

    """

    m: float = 0.3
    c: float = 0.8
    A: float = 0.48
    r_g: float = 0.19
    r: float = 1.0
    l: float = 100.0
    x_com: float = 0.4
    rho: float = 1.225
    g: float = 9.8
    aero: AeroModel = field(default_factory=FlatPlateAero)

    def __post_init__(self) -> None:
        for f in fields(self):
            if f.name == "aero":
                continue
            value = getattr(self, f.name)
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise ValueError(f"{f.name} must be a number, got {value!r}")
            if not math.isfinite(value):
                raise ValueError(f"{f.name} must be finite, got {value}")
            if f.name != "x_com" and value <= 0:
                raise ValueError(f"{f.name} must be positive, got {value}")
        if not self.r < self.l:
            raise ValueError(f"r (bridle, {self.r} m) must be shorter than l (line, {self.l} m)")
        if not 0 <= self.x_com <= self.c:
            raise ValueError(f"x_com must lie within the chord [0, c={self.c}] m, got {self.x_com}")
        if not hasattr(self.aero, "coefficients"):
            raise ValueError(f"aero must be an aerodynamic model, got {self.aero!r}")

    @property
    def inertia(self) -> float:
        """Pitch moment of inertia about the centre of mass, I_y = m·r_g² (kg·m²)."""
        return self.m * self.r_g**2

    @property
    def alpha_stall(self) -> float:
        """Stall angle of the aerodynamic model (rad)."""
        return self.aero.alpha_stall

    def with_(self, **changes: Any) -> KiteParams:
        """A copy with some fields changed (validated again)."""
        return replace(self, **changes)


def load_params(source: str | Path | dict[str, Any]) -> KiteParams:
    """Load :class:`KiteParams` from a YAML file (or an already parsed mapping).

    The file holds a ``kite:`` mapping (or the fields at top level) with any of the dataclass
    fields; missing ones take the Table 1 defaults. ``aero:`` is a mapping for
    :func:`kite_ros.aero.aero_from_dict`. Unknown fields, non-numbers and out-of-range values
    raise ``ValueError`` naming the field and the file.
    """
    origin = "<mapping>"
    if isinstance(source, dict):
        data: Any = source
    else:
        origin = str(source)
        try:
            data = yaml.safe_load(Path(source).read_text())
        except (OSError, yaml.YAMLError) as exc:
            raise ValueError(f"cannot read kite parameters from {origin}: {exc}") from exc
    if isinstance(data, dict) and "kite" in data:
        data = data["kite"]
    if not isinstance(data, dict):
        raise ValueError(
            f"{origin}: expected a mapping of kite parameters, got {type(data).__name__}"
        )
    data = dict(data)
    known = {f.name for f in fields(KiteParams)}
    unknown = sorted(set(data) - known)
    if unknown:
        raise ValueError(f"{origin}: unknown kite parameter(s): {', '.join(unknown)}")
    try:
        if "aero" in data:
            if not isinstance(data["aero"], dict):
                raise ValueError("aero must be a mapping with a 'model' key")
            data["aero"] = aero_from_dict(data["aero"])
        return KiteParams(**data)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{origin}: {exc}") from exc
