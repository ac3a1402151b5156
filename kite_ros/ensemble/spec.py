"""The ensemble specification: a YAML file validated into dataclasses, errors naming the field.

- :func:`load_spec` reads a file (or a parsed mapping) into an :class:`EnsembleSpec`; any
  problem raises :class:`SpecError` with the dotted field name (``wind.gust.amplitude: ...``).
- A drawn quantity is a :class:`Distribution`: a number, ``{uniform: [lo, hi]}``,
  ``{normal: [mean, std]}`` or ``{grid: [v1, v2, ...]}``. Grid fields are swept: the runs are
  dealt round-robin over the cells of their product (run i in cell i mod cells), the others
  are drawn per run.
- Units: SI; angles in degrees only in the ``*_deg`` fields a person types. Kite errors are
  relative (0.2 is +20 %).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import yaml

__all__ = ["Distribution", "EnsembleSpec", "GustSpec", "KiteErrors", "SensorSpec", "SpecError",
           "SuccessSpec", "TurbulenceSpec", "WindSpec", "load_spec"]

GUST_SHAPES = ("ramp", "one_minus_cosine", "none")
SPECTRA = ("dryden", "von_karman")


class SpecError(ValueError):
    """A spec that cannot be used; the message starts with the field's dotted name."""


@dataclass(frozen=True)
class Distribution:
    """How one quantity varies over the runs.

    Attributes
    ----------
    kind
        ``"fixed"``, ``"uniform"`` (values: lo, hi), ``"normal"`` (mean, std) or ``"grid"``
        (the values swept).
    values
        The parameters of ``kind`` (one value for ``"fixed"``).

    """

    kind: str
    values: tuple[float, ...]

    @property
    def nominal(self) -> float:
        """The design value: the number, the middle of the range, the mean, the middle cell."""
        if self.kind == "uniform":
            return 0.5 * (self.values[0] + self.values[1])
        if self.kind == "grid":
            return self.values[(len(self.values) - 1) // 2]
        return self.values[0]

    @property
    def bounds(self) -> tuple[float, float]:
        """Smallest and largest value it takes (±∞ for a normal with a spread)."""
        if self.kind == "normal":
            mean, std = self.values
            return (mean, mean) if std == 0 else (-math.inf, math.inf)
        return min(self.values), max(self.values)


def fixed(value: float) -> Distribution:
    """A quantity that does not vary."""
    return Distribution("fixed", (float(value),))


@dataclass(frozen=True)
class GustSpec:
    """A gust on the mean wind: a ``ramp`` (the paper's section 6) or a ``one_minus_cosine``.

    ``amplitude`` (m/s) is the rise of the ramp or the peak of the 1-cosine, ``start`` (s) its
    onset (the gust's phase), ``duration`` (s) its rise time or length.
    """

    shape: str = "none"
    amplitude: Distribution = field(default_factory=lambda: fixed(0.0))
    start: Distribution = field(default_factory=lambda: fixed(30.0))
    duration: Distribution = field(default_factory=lambda: fixed(5.0))


@dataclass(frozen=True)
class TurbulenceSpec:
    """Longitudinal turbulence (:class:`kite_ros.wind.Turbulence`) added to the wind.

    ``intensity`` σ_u (m/s; 0: none), ``length_scale`` L_u (m), ``spectrum``, ``f_max`` (Hz)
    and ``period`` (s) of the sum of sinusoids; each run draws its own phases.
    """

    intensity: Distribution = field(default_factory=lambda: fixed(0.0))
    length_scale: float = 150.0
    spectrum: str = "dryden"
    f_max: float = 1.0
    period: float = 600.0


@dataclass(frozen=True)
class WindSpec:
    """W0(t) = mean + gust(t) + turbulence u(t), in m/s."""

    mean: Distribution = field(default_factory=lambda: fixed(7.0))
    gust: GustSpec = field(default_factory=GustSpec)
    turbulence: TurbulenceSpec = field(default_factory=TurbulenceSpec)


@dataclass(frozen=True)
class KiteErrors:
    """Relative errors of the flown kite against the one the laws are designed on.

    ``cn_alpha`` scales C_Nα, ``mass`` m, ``xcop`` the centre of pressure's x_0, ``r_g`` the
    radius of gyration: the plant has (1 + error) times the design value.
    """

    cn_alpha: Distribution = field(default_factory=lambda: fixed(0.0))
    mass: Distribution = field(default_factory=lambda: fixed(0.0))
    xcop: Distribution = field(default_factory=lambda: fixed(0.0))
    r_g: Distribution = field(default_factory=lambda: fixed(0.0))


@dataclass(frozen=True)
class SensorSpec:
    """The sensors of ``DelayedSensors``: anemometer noise (m/s, std) and a lag (s)."""

    wind_noise: Distribution = field(default_factory=lambda: fixed(0.0))
    lag: Distribution = field(default_factory=lambda: fixed(0.0))


@dataclass(frozen=True)
class SuccessSpec:
    """When a run succeeds, e = Q − setpoint (m).

    It flies to the end, |e| ≤ ``peak_error`` after the settling time and |e| ≤
    ``final_error`` at the end.
    """

    peak_error: float = 2.0
    final_error: float = 0.2


@dataclass(frozen=True)
class EnsembleSpec:
    """A Monte-Carlo ensemble: every run flown by every law.

    Attributes
    ----------
    name
        A label for the outputs.
    runs
        Number of runs (draws); the rows are runs × laws.
    seed
        Master seed: run i draws from ``SeedSequence(seed, spawn_key=(i,))``.
    duration
        Flight time (s).
    settle_time
        The peak and RMS errors are measured from this time on (s): a kite that is not the
        design kite starts off the setpoint.
    laws
        Names in :data:`kite_ros.control.LAWS` or import paths ``package.module:Class``.
    setpoint
        Altitude of Q to hold (m); ``None``: the design kite's equilibrium at ``delta0_deg``
        in the nominal mean wind.
    delta0_deg
        Initial bridle angle (deg); each kite starts at its own equilibrium there.
    delta_range_deg, r_range
        δ's end stops (deg) and r's (m; ``None``: r is not a control).
    rate_hz
        Control rate (Hz).
    kite
        Kite YAML file (:func:`kite_ros.model.load_params`), relative to the spec; ``None``:
        Table 1.
    task_size
        Runs per Dask task for the batched laws (``pid``, ``lqr``); the others fly one run a
        task. Part of the spec, so that the rows do not depend on the cluster.
    map
        The two grid fields of the P(success) map (dotted names); ``None``: the first two grid
        fields, if there are two.

    """

    name: str = "ensemble"
    runs: int = 100
    seed: int = 0
    duration: float = 60.0
    settle_time: float = 0.0
    laws: tuple[str, ...] = ("pid", "lqr")
    setpoint: float | None = None
    delta0_deg: float = 55.0
    delta_range_deg: tuple[float, float] = (20.0, 80.0)
    r_range: tuple[float, float] | None = (0.7, 1.3)
    rate_hz: float = 20.0
    kite: str | None = None
    task_size: int = 250
    map: tuple[str, str] | None = None
    wind: WindSpec = field(default_factory=WindSpec)
    kite_errors: KiteErrors = field(default_factory=KiteErrors)
    sensors: SensorSpec = field(default_factory=SensorSpec)
    success: SuccessSpec = field(default_factory=SuccessSpec)

    def distributions(self) -> list[tuple[str, Distribution]]:
        """Every drawn quantity with its dotted name, in the fixed order runs draw them."""
        found: list[tuple[str, Distribution]] = []

        def walk(obj: Any, prefix: str) -> None:
            for f in fields(obj):
                value = getattr(obj, f.name)
                if isinstance(value, Distribution):
                    found.append((prefix + f.name, value))
                elif hasattr(value, "__dataclass_fields__"):
                    walk(value, f"{prefix}{f.name}.")

        walk(self, "")
        return found

    def grid_fields(self) -> list[tuple[str, Distribution]]:
        """The swept quantities, in spec order."""
        return [(name, d) for name, d in self.distributions() if d.kind == "grid"]

    def map_fields(self) -> tuple[str, str] | None:
        """The two fields of the P(success) map, or ``None``."""
        if self.map is not None:
            return self.map
        grid = [name for name, _ in self.grid_fields()]
        return (grid[0], grid[1]) if len(grid) >= 2 else None


class _Reader:
    """Reads one mapping of the YAML into a dataclass's fields, naming fields in errors."""

    def __init__(self, data: Any, path: str) -> None:
        if data is None:
            data = {}
        if not isinstance(data, Mapping):
            raise SpecError(f"{path or 'spec'}: expected a mapping, got {type(data).__name__}")
        self.data = dict(data)
        self.path = path

    def name(self, key: str) -> str:
        return f"{self.path}.{key}" if self.path else key

    def finish(self, cls: type) -> None:
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(self.data) - known)
        if unknown:
            raise SpecError(f"{self.name(unknown[0])}: unknown field (known: "
                            f"{', '.join(sorted(known))})")

    def has(self, key: str) -> bool:
        return key in self.data

    def number(self, key: str, default: float, lo: float = -math.inf, hi: float = math.inf,
               lo_open: bool = False) -> float:
        value = self.data.get(key, default)
        return _number(self.name(key), value, lo, hi, lo_open)

    def integer(self, key: str, default: int, lo: int, hi: int) -> int:
        value = self.data.get(key, default)
        if isinstance(value, bool) or not isinstance(value, int) or not lo <= value <= hi:
            raise SpecError(f"{self.name(key)}: expected an integer in [{lo}, {hi}], got "
                            f"{value!r}")
        return value

    def choice(self, key: str, default: str, choices: tuple[str, ...]) -> str:
        value = self.data.get(key, default)
        if value not in choices:
            raise SpecError(f"{self.name(key)}: expected one of {', '.join(choices)}, got "
                            f"{value!r}")
        return str(value)

    def pair(self, key: str, default: tuple[float, float] | None, lo: float, hi: float,
             allow_none: bool = False) -> tuple[float, float] | None:
        value = self.data.get(key, default)
        if value is None and allow_none:
            return None
        if not isinstance(value, (list, tuple)) or len(value) != 2:
            raise SpecError(f"{self.name(key)}: expected [min, max], got {value!r}")
        a, b = (_number(self.name(key), v, lo, hi) for v in value)
        if not a < b:
            raise SpecError(f"{self.name(key)}: expected min < max, got {value!r}")
        return a, b

    def distribution(self, key: str, default: Distribution, lo: float = -math.inf,
                     hi: float = math.inf) -> Distribution:
        value = self.data.get(key, default)
        name = self.name(key)
        if isinstance(value, Distribution):
            dist = value
        elif isinstance(value, Mapping):
            if len(value) != 1:
                raise SpecError(f"{name}: expected a number or one of {{uniform: [lo, hi]}}, "
                                f"{{normal: [mean, std]}}, {{grid: [values]}}, got {value!r}")
            ((kind, params),) = value.items()
            if kind not in ("uniform", "normal", "grid") or not isinstance(params, list):
                raise SpecError(f"{name}: expected uniform: [lo, hi], normal: [mean, std] or "
                                f"grid: [values], got {value!r}")
            numbers = tuple(_number(name, v) for v in params)
            if kind in ("uniform", "normal") and len(numbers) != 2:
                raise SpecError(f"{name}: {kind} takes two numbers, got {params!r}")
            if kind == "uniform" and not numbers[0] <= numbers[1]:
                raise SpecError(f"{name}: uniform needs lo ≤ hi, got {params!r}")
            if kind == "normal" and numbers[1] < 0:
                raise SpecError(f"{name}: normal needs std ≥ 0, got {params!r}")
            if kind == "grid" and not numbers:
                raise SpecError(f"{name}: grid needs at least one value")
            dist = Distribution(kind, numbers)
        else:
            dist = fixed(_number(name, value))
        low, high = dist.bounds
        if low < lo or high > hi:
            raise SpecError(f"{name}: values must lie within [{lo:g}, {hi:g}], got "
                            f"{dist.kind} {list(dist.values)}")
        return dist


def _number(name: str, value: Any, lo: float = -math.inf, hi: float = math.inf,
            lo_open: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise SpecError(f"{name}: expected a number, got {value!r}")
    number = float(value)
    if not math.isfinite(number) or number < lo or number > hi or (lo_open and number == lo):
        interval = f"{'(' if lo_open else '['}{lo:g}, {hi:g}]"
        raise SpecError(f"{name}: expected a finite number in {interval}, got {value!r}")
    return number


def _wind(data: Any) -> WindSpec:
    reader = _Reader(data, "wind")
    gust = _Reader(reader.data.get("gust"), "wind.gust")
    gust.finish(GustSpec)
    turbulence = _Reader(reader.data.get("turbulence"), "wind.turbulence")
    turbulence.finish(TurbulenceSpec)
    reader.finish(WindSpec)
    return WindSpec(
        mean=reader.distribution("mean", fixed(7.0), 0.5, 40.0),
        gust=GustSpec(
            shape=gust.choice("shape", "none", GUST_SHAPES),
            amplitude=gust.distribution("amplitude", fixed(0.0), -20.0, 20.0),
            start=gust.distribution("start", fixed(30.0), 0.0, 1e6),
            duration=gust.distribution("duration", fixed(5.0), 1e-3, 1e6)),
        turbulence=TurbulenceSpec(
            intensity=turbulence.distribution("intensity", fixed(0.0), 0.0, 10.0),
            length_scale=turbulence.number("length_scale", 150.0, 0.0, 1e5, lo_open=True),
            spectrum=turbulence.choice("spectrum", "dryden", SPECTRA),
            f_max=turbulence.number("f_max", 1.0, 0.0, 50.0, lo_open=True),
            period=turbulence.number("period", 600.0, 1.0, 1e5)))


def load_spec(source: str | Path | Mapping[str, Any]) -> EnsembleSpec:
    """Read and validate an ensemble spec (a YAML file, or its parsed mapping).

    Raises :class:`SpecError` naming the file and the field for an unreadable file, an unknown
    field, a value of the wrong type or out of range, an unknown law or an unreadable kite file.
    """
    origin, base = "<mapping>", Path.cwd()
    if isinstance(source, Mapping):
        data: Any = source
    else:
        origin, base = str(source), Path(source).resolve().parent
        try:
            data = yaml.safe_load(Path(source).read_text())
        except (OSError, yaml.YAMLError) as error:
            raise SpecError(f"{origin}: cannot read the spec: {error}") from None
    try:
        return _spec(data, base)
    except SpecError as error:
        raise SpecError(f"{origin}: {error}") from None


def _spec(data: Any, base: Path) -> EnsembleSpec:
    from kite_ros.control import LAWS

    top = _Reader(data, "")
    top.finish(EnsembleSpec)
    laws = top.data.get("laws", ["pid", "lqr"])
    if isinstance(laws, str):
        laws = [laws]
    if not isinstance(laws, list) or not laws or not all(isinstance(v, str) for v in laws):
        raise SpecError(f"laws: expected a list of law names, got {laws!r}")
    for law in laws:
        if law not in LAWS and ":" not in law:
            raise SpecError(f"laws: unknown law {law!r}: use {', '.join(LAWS)} or an import "
                            f"path package.module:Class")
    if len(set(laws)) != len(laws):
        raise SpecError(f"laws: a law is listed twice: {laws!r}")
    kite = top.data.get("kite")
    if kite is not None:
        if not isinstance(kite, str):
            raise SpecError(f"kite: expected a file path, got {kite!r}")
        path = Path(kite) if Path(kite).is_absolute() else base / kite
        if not path.is_file():
            raise SpecError(f"kite: no such file {path}")
        kite = str(path)
    setpoint = top.data.get("setpoint")
    if setpoint is not None:
        setpoint = top.number("setpoint", 0.0, 0.0, 1e4, lo_open=True)
    name = top.data.get("name", "ensemble")
    if not isinstance(name, str) or not name:
        raise SpecError(f"name: expected a text, got {name!r}")
    kite_errors = _Reader(top.data.get("kite_errors"), "kite_errors")
    kite_errors.finish(KiteErrors)
    sensors = _Reader(top.data.get("sensors"), "sensors")
    sensors.finish(SensorSpec)
    success = _Reader(top.data.get("success"), "success")
    success.finish(SuccessSpec)
    spec = EnsembleSpec(
        name=name,
        runs=top.integer("runs", 100, 1, 10_000_000),
        seed=top.integer("seed", 0, 0, 2**63 - 1),
        duration=top.number("duration", 60.0, 0.0, 1e5, lo_open=True),
        settle_time=top.number("settle_time", 0.0, 0.0, 1e5),
        laws=tuple(laws),
        setpoint=setpoint,
        delta0_deg=top.number("delta0_deg", 55.0, 0.0, 180.0, lo_open=True),
        delta_range_deg=top.pair("delta_range_deg", (20.0, 80.0), 0.0, 180.0),  # type: ignore[arg-type]
        r_range=top.pair("r_range", (0.7, 1.3), 0.0, 1e3, allow_none=True),
        rate_hz=top.number("rate_hz", 20.0, 0.0, 100.0, lo_open=True),
        kite=kite,
        task_size=top.integer("task_size", 250, 1, 100_000),
        wind=_wind(top.data.get("wind")),
        kite_errors=KiteErrors(**{
            f.name: kite_errors.distribution(f.name, fixed(0.0), -0.9, 10.0)
            for f in fields(KiteErrors)}),
        sensors=SensorSpec(
            wind_noise=sensors.distribution("wind_noise", fixed(0.0), 0.0, 10.0),
            lag=sensors.distribution("lag", fixed(0.0), 0.0, 10.0)),
        success=SuccessSpec(
            peak_error=success.number("peak_error", 2.0, 0.0, 1e4, lo_open=True),
            final_error=success.number("final_error", 0.2, 0.0, 1e4, lo_open=True)),
    )
    if spec.settle_time >= spec.duration:
        raise SpecError(f"settle_time: {spec.settle_time:g} s leaves nothing of the "
                        f"{spec.duration:g} s flight")
    lo, hi = spec.delta_range_deg
    if not lo <= spec.delta0_deg <= hi:
        raise SpecError(f"delta0_deg: {spec.delta0_deg:g} is outside delta_range_deg "
                        f"[{lo:g}, {hi:g}]")
    names = {name for name, _ in spec.distributions()}
    grid = {name for name, _ in spec.grid_fields()}
    chosen = top.data.get("map")
    if chosen is not None:
        if (not isinstance(chosen, list) or len(chosen) != 2
                or not all(isinstance(v, str) for v in chosen)):
            raise SpecError(f"map: expected two field names, got {chosen!r}")
        for item in chosen:
            if item not in names:
                raise SpecError(f"map: {item!r} is not a drawn field (fields: "
                                f"{', '.join(sorted(names))})")
            if item not in grid:
                raise SpecError(f"map: {item} must be a grid: [values] to be mapped")
        spec = EnsembleSpec(**{**{f.name: getattr(spec, f.name) for f in fields(spec)},
                               "map": (chosen[0], chosen[1])})
    return spec
