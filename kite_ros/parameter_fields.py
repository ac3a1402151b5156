"""Dataclass fields that name the node parameter setting them. No ROS.

- :func:`parameter` makes a field whose metadata holds the parameter's name, description, unit
  and inclusive range (in the parameter's unit), as :mod:`kite_ros.wind`'s profile fields do.
- ``degrees``: the parameter is in degrees (a name a person types, ``…_deg``), the field in
  radians; :func:`from_parameters` converts, and the node's table shows the default in degrees.
- The nodes build their parameter rows from these (``kite_ros.nodes.common.field_parameters``),
  so that a new field touches one file.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import Field, field, fields
from typing import Any, TypeVar

__all__ = ["from_parameters", "parameter", "parameter_default", "parameter_names"]

T = TypeVar("T")


def parameter(default: float, name: str, description: str, unit: str,
              bounds: tuple[float, float], *, degrees: bool = False) -> Any:
    """A field set by the node parameter ``name`` (``unit`` and ``bounds`` are the parameter's)."""
    return field(default=default, metadata={"parameter": name, "description": description,
                                            "unit": unit, "range": bounds,
                                            "degrees": degrees})


def parameter_default(f: Field[Any]) -> float:
    """The default of ``f``'s parameter, in the parameter's unit."""
    default = float(f.default)  # type: ignore[arg-type]
    if f.metadata["degrees"]:
        # As a person types it: the round trip through radians is an ulp off (60 → 59.999…).
        return round(math.degrees(default), 9)
    return f.default  # type: ignore[return-value]


def parameter_names(cls: type) -> tuple[str, ...]:
    """The parameters that set ``cls``'s fields, in field order."""
    return tuple(f.metadata["parameter"] for f in fields(cls))


def from_parameters(cls: type[T], values: Mapping[str, Any]) -> T:
    """A ``cls`` of the parameter ``values``; ``ValueError`` names the parameters."""
    kwargs: dict[str, Any] = {}
    for f in fields(cls):  # type: ignore[arg-type]
        value = values[f.metadata["parameter"]]
        if isinstance(f.default, int) and not isinstance(f.default, bool):
            kwargs[f.name] = int(value)
        else:
            kwargs[f.name] = math.radians(value) if f.metadata["degrees"] else float(value)
    try:
        return cls(**kwargs)
    except ValueError as error:
        raise ValueError(f"{', '.join(parameter_names(cls))}: {error}") from None
