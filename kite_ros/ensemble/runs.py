"""One run of an ensemble: its draws, its kite, wind and sensors, its flight and its row.

- :func:`draw`: run i's values, from ``SeedSequence(spec.seed, spawn_key=(i,))`` and its grid
  cell; nothing else enters, so a run is reproducible alone.
- :func:`run_task`: what a Dask task computes: the rows of some runs under one law; ``pid``
  and ``lqr`` fly them together (:func:`kite_ros.control.batch.fly_batch`), the other laws
  one by one with :func:`kite_ros.control.fly.fly_on` (:func:`fly_run` gives that flight).
- Rows: :data:`METRICS` per run and law; e = Q − setpoint (m), times in s, δ travel in rad.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from kite_ros.actuator import MotorParams, ReelParams
from kite_ros.control.batch import (
    BATCH_LAWS,
    FROZEN_CODES,
    BatchKite,
    batch_kite,
    fly_batch,
    lag_periods,
)
from kite_ros.control.fly import PHYSICS_DT, DelayedSensors, Flight, fly_on
from kite_ros.control.law import ActuatorLimits, Measurement
from kite_ros.ensemble.spec import Distribution, EnsembleSpec
from kite_ros.model import KiteParams, airflow, line_tension, load_params, useful_equilibrium
from kite_ros.model.equilibrium import line_angle, pitch_balance
from kite_ros.model.scalar_math import SCALAR
from kite_ros.simulation import KiteSimulation
from kite_ros.wind import Anemometer, Constant, OneMinusCosineGust, Ramp, Turbulence, WindProfile

__all__ = ["METRICS", "GustyWind", "Run", "design_kite", "draw", "fly_run", "limits",
           "make_run", "plan", "run_task", "setpoint", "start_states"]

#: The metric columns of a row, in order (see :class:`kite_ros.control.batch.BatchMetrics`).
METRICS = ("peak_error", "rms_error", "final_error", "time_at_limits", "delta_travel",
           "r_travel", "stalled", "slack", "zenith", "ground", "law_errors", "duration",
           "success", "failure")
_NEWTON_STEPS = 12  # a fixed count: each run's start is then the same in any batch
#: Runs whose turbulences are sampled in one FFT: 8 rows of a turbulence spec's 24,500 points
#: (3 MB) stay in the cache; 1 row a call costs 1.6× their time, 32 rows 1.7× (bench machine).
_TURBULENCE_BATCH = 8


def draw(spec: EnsembleSpec, index: int) -> dict[str, float]:
    """Run ``index``'s values of every drawn field, and its turbulence and noise seeds."""
    if not 0 <= index < spec.runs:
        raise ValueError(f"run index must be in [0, {spec.runs}), got {index}")
    rng = np.random.default_rng(np.random.SeedSequence(spec.seed, spawn_key=(index,)))
    drawn, grid = _fields(spec)
    # The cell index % cells unravelled in C order (the last grid field fastest).
    coordinates: dict[str, int] = {}
    rest = index % math.prod(len(d.values) for _, d in grid)
    for name, dist in reversed(grid):
        rest, coordinates[name] = divmod(rest, len(dist.values))
    values: dict[str, float] = {}
    for name, dist in drawn:
        if dist.kind == "grid":
            values[name] = dist.values[coordinates[name]]
        elif dist.kind == "uniform":
            values[name] = float(rng.uniform(dist.values[0], dist.values[1]))
        elif dist.kind == "normal":
            values[name] = float(rng.normal(dist.values[0], dist.values[1]))
        else:
            values[name] = dist.values[0]
    values["turbulence_seed"] = int(rng.integers(2**31 - 1))
    values["noise_seed"] = int(rng.integers(2**62))
    return values


@functools.lru_cache(maxsize=8)
def _fields(spec: EnsembleSpec) -> tuple[list[tuple[str, Distribution]],
                                         list[tuple[str, Distribution]]]:
    return spec.distributions(), spec.grid_fields()


@dataclass(frozen=True, eq=False)
class GustyWind(WindProfile):
    """W0(t) = ``base``(t) plus ``turbulence``'s zero-mean u(t) (m/s)."""

    base: WindProfile
    turbulence: Turbulence | None = None

    def _evaluate(self, t: NDArray[np.float64]) -> NDArray[np.float64]:
        speed = np.asarray(self.base(t), dtype=float)
        if self.turbulence is not None:
            speed = speed + (np.asarray(self.turbulence(t)) - self.turbulence.mean)
        return speed


@dataclass(frozen=True)
class Run:
    """Everything one flight needs (SI units, radians)."""

    index: int
    values: dict[str, float]
    params: KiteParams
    plant: KiteParams
    wind: WindProfile
    wind_noise: float
    lag: float


def design_kite(spec: EnsembleSpec) -> KiteParams:
    """The kite the laws are designed on: ``spec.kite`` or Table 1."""
    return KiteParams() if spec.kite is None else load_params(spec.kite)


def setpoint(spec: EnsembleSpec, params: KiteParams) -> float:
    """The altitude of Q held (m): the spec's, or the design kite's at δ0 in the nominal wind."""
    if spec.setpoint is not None:
        return spec.setpoint
    trim = useful_equilibrium(params, math.radians(spec.delta0_deg), spec.wind.mean.nominal)
    return params.l * math.sin(trim.gamma)


def limits(spec: EnsembleSpec) -> ActuatorLimits:
    """The motors' ranges, and their dynamics, as ``fly_on`` builds them."""
    lo, hi = (math.radians(v) for v in spec.delta_range_deg)
    reel = ReelParams() if spec.r_range is None else ReelParams(r_min=spec.r_range[0],
                                                                r_max=spec.r_range[1])
    return ActuatorLimits((lo, hi), spec.r_range, MotorParams(delta_min=lo, delta_max=hi), reel)


def make_run(spec: EnsembleSpec, index: int, params: KiteParams | None = None) -> Run:
    """Run ``index``: its drawn kite, wind and sensors. ``ValueError`` for an impossible draw."""
    params = design_kite(spec) if params is None else params
    v = draw(spec, index)
    aero = params.aero
    changes: dict[str, float] = {}
    for name, attribute in (("cn_alpha", "cn_alpha"), ("xcop", "xcop_0")):
        error = v[f"kite_errors.{name}"]
        if error != 0.0:
            if not hasattr(aero, attribute):
                raise ValueError(f"kite_errors.{name}: the {type(aero).__name__} model has no "
                                 f"{attribute}")
            changes[attribute] = getattr(aero, attribute) * (1.0 + error)
    plant = params.with_(m=params.m * (1.0 + v["kite_errors.mass"]),
                         r_g=params.r_g * (1.0 + v["kite_errors.r_g"]),
                         aero=replace(aero, **changes) if changes else aero)  # type: ignore[type-var]
    mean = v["wind.mean"]
    gust = spec.wind.gust
    base: WindProfile
    if gust.shape == "ramp":
        base = Ramp(start=mean, end=mean + v["wind.gust.amplitude"],
                    t_start=v["wind.gust.start"], duration=v["wind.gust.duration"])
    elif gust.shape == "one_minus_cosine":
        base = OneMinusCosineGust(base=mean, amplitude=v["wind.gust.amplitude"],
                                  t_start=v["wind.gust.start"],
                                  duration=v["wind.gust.duration"])
    else:
        base = Constant(mean)
    turbulence = None
    intensity = v["wind.turbulence.intensity"]
    if intensity > 0.0:
        t = spec.wind.turbulence
        turbulence = Turbulence(mean=mean, intensity=intensity, length_scale=t.length_scale,
                                spectrum=t.spectrum, seed=int(v["turbulence_seed"]),
                                duration=t.period, f_max=t.f_max)
    return Run(index, v, params, plant, GustyWind(base, turbulence),
               max(v["sensors.wind_noise"], 0.0), max(v["sensors.lag"], 0.0))


def start_states(plants: Sequence[KiteParams], delta0: float, winds: np.ndarray,
                 guess: float) -> tuple[np.ndarray, np.ndarray]:
    """Each plant's equilibrium (Γ, 0, θ, 0) at ``delta0`` in ``winds`` (4, N), and where found.

    Newton on eq. 23 (:func:`~kite_ros.model.pitch_balance`) from ``guess`` (rad, the design
    kite's pitch), all kites at once: the useful equilibrium for the perturbations of a
    spec, at a fraction of ``useful_equilibrium``'s cost; a start that does not converge to
    an unstalled, airborne pitch is reported as not found.
    """
    kites: Any = batch_kite(list(plants))  # the model's functions take it as params
    theta = np.full(len(plants), guess)
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        for _ in range(_NEWTON_STEPS):
            h = 1e-7
            up = pitch_balance(kites, theta + h, delta0, winds)
            down = pitch_balance(kites, theta - h, delta0, winds)
            theta = theta - pitch_balance(kites, theta, delta0, winds) * (2.0 * h) / (up - down)
        gamma = line_angle(kites, theta, winds)
        residual = pitch_balance(kites, theta, delta0, winds)
    found = (np.isfinite(theta) & (np.abs(residual) < 1e-9) & (theta > 0)
             & (theta < kites.alpha_stall) & (gamma > 0) & (gamma < math.pi / 2))
    return np.array([gamma, np.zeros_like(theta), theta, np.zeros_like(theta)]), found


@dataclass
class _FlagSensors:
    """A sensor model that also notes the simulator's stall and slack-line states when read."""

    sensors: DelayedSensors
    stalled: bool = False
    slack: bool = False

    def __call__(self, sim: KiteSimulation, wind: float) -> Measurement:
        _, alpha = airflow(sim.params, sim.state, sim.bridle, sim.wind, SCALAR)
        tension = line_tension(sim.params, sim.state, sim.bridle, sim.wind, SCALAR)
        self.stalled = self.stalled or abs(alpha) > sim.params.alpha_stall
        self.slack = self.slack or tension < 0.0
        return self.sensors(sim, wind)


def _outcome(spec: EnsembleSpec, row: dict[str, Any]) -> dict[str, Any]:
    if row["failure"] == "":
        if not row["peak_error"] <= spec.success.peak_error:  # NaN too
            row["failure"] = "peak_error"
        elif abs(row["final_error"]) > spec.success.final_error:
            row["failure"] = "final_error"
    row["success"] = row["failure"] == ""
    return row


def _failed(run: Run, law: str, reason: str) -> dict[str, Any]:
    metrics: dict[str, Any] = {name: math.nan for name in METRICS}
    metrics.update(stalled=False, slack=False, zenith=False, ground=False, law_errors=0,
                   success=False, failure=reason)
    return {"run": run.index, "law": law, **_inputs(run), **metrics}


def _inputs(run: Run) -> dict[str, float]:
    return {name: value for name, value in run.values.items()}


def fly_run(spec: EnsembleSpec, run: Run, law: str, x0: np.ndarray | None = None
            ) -> tuple[Flight, _FlagSensors]:
    """The flight of ``run`` under ``law``, by ``fly_on`` (the full trajectory, for one run)."""
    if x0 is None:
        states, found = start_states([run.plant], math.radians(spec.delta0_deg),
                                     np.array([float(run.wind(0.0))]),
                                     _design_pitch(spec, run.params))
        if not found[0]:
            raise ValueError(f"run {run.index}: no equilibrium to start from")
        x0 = states[:, 0]
    period = 1.0 / spec.rate_hz
    sensors = _FlagSensors(DelayedSensors(lag_periods(run.lag, period) * period,
                                          Anemometer(run.wind_noise,
                                                     int(run.values["noise_seed"]))))
    r_range = spec.r_range
    flight = fly_on(run.plant, run.params, law, run.wind, spec.duration,
                    setpoint=setpoint(spec, run.params), delta0=math.radians(spec.delta0_deg),
                    delta_range=limits(spec).delta_range, r_range=r_range, x0=x0,
                    rate_hz=spec.rate_hz, sensors=sensors)
    return flight, sensors


def _design_pitch(spec: EnsembleSpec, params: KiteParams) -> float:
    return useful_equilibrium(params, math.radians(spec.delta0_deg),
                              spec.wind.mean.nominal).theta


def _scalar_row(spec: EnsembleSpec, run: Run, law: str, x0: np.ndarray) -> dict[str, Any]:
    try:
        flight, flags = fly_run(spec, run, law, x0)
    except ValueError as error:
        return _failed(run, law, f"start: {error}")
    e = flight.error
    settled = e[math.ceil(spec.settle_time / PHYSICS_DT - 1e-9):]
    frozen = [event.message for event in flight.events if event.kind == "frozen"]
    law_errors = sum(1 for event in flight.events if event.kind == "law_error")
    row = {"run": run.index, "law": law, **_inputs(run),
           "peak_error": float(np.max(np.abs(settled))) if settled.size else math.nan,
           "rms_error": float(np.sqrt(np.mean(settled * settled))) if settled.size else math.nan,
           "final_error": float(e[-1]),
           "time_at_limits": float(np.count_nonzero(flight.saturated) * PHYSICS_DT),
           "delta_travel": float(np.sum(np.abs(np.diff(flight.delta)))),
           "r_travel": float(np.sum(np.abs(np.diff(flight.r)))),
           "stalled": flags.stalled, "slack": flags.slack,
           "zenith": "zenith" in frozen, "ground": "ground" in frozen,
           "law_errors": law_errors, "duration": float(flight.t[-1] - flight.t[0]),
           "success": False, "failure": frozen[0] if frozen else ""}
    return _outcome(spec, row)


def _batch_rows(spec: EnsembleSpec, runs: list[Run], law: str, x0: np.ndarray,
                kernel: str | None) -> list[dict[str, Any]]:
    dt = PHYSICS_DT
    period = 1.0 / spec.rate_hz
    steps = round(spec.duration / dt)
    every = round(period / dt)
    times = np.arange(steps + 1) * dt
    mid = times[:-1] + 0.5 * dt
    control = times[::every]
    # Run by run, one row a run (contiguous: a column of a (steps, N) array would take a
    # cache line a sample); fly_batch takes their transposes, (steps, N) views.
    wind_mid = np.empty((len(runs), steps))
    wind_control = np.empty((len(runs), control.size))
    noise = np.empty((len(runs), control.size + 1))
    for begin in range(0, len(runs), _TURBULENCE_BATCH):
        winds: list[GustyWind] = []
        for j, run in enumerate(runs[begin:begin + _TURBULENCE_BATCH], start=begin):
            assert isinstance(run.wind, GustyWind)
            winds.append(run.wind)
            wind_mid[j] = run.wind.base(mid)
            wind_control[j] = run.wind.base(control)
        gusty = [(j, wind.turbulence) for j, wind in enumerate(winds, start=begin)
                 if wind.turbulence is not None]
        mids, controls = turbulence_samples([t for _, t in gusty], dt, steps, every)
        for (j, turbulence), at_mid, at_control in zip(gusty, mids, controls):
            wind_mid[j] += at_mid - turbulence.mean  # u = speed − mean
            wind_control[j] += at_control - turbulence.mean
    for j, run in enumerate(runs):
        z = np.random.default_rng(int(run.values["noise_seed"])).standard_normal(control.size + 1)
        noise[j] = run.wind_noise * z
    lags = np.array([lag_periods(run.lag, period) for run in runs])
    plant: BatchKite = batch_kite([run.plant for run in runs])
    m = fly_batch(plant, runs[0].params, law, limits(spec), setpoint(spec, runs[0].params),
                  x0, math.radians(spec.delta0_deg), wind_mid.T, wind_control.T, spec.duration,
                  spec.rate_hz, noise.T, lags, dt, spec.settle_time, kernel)
    rows = []
    for j, run in enumerate(runs):
        if m.reset_failed[j]:
            rows.append(_failed(run, law, "start: the law cannot be reset at this wind"))
            continue
        frozen = FROZEN_CODES[int(m.frozen[j])]
        rows.append(_outcome(spec, {
            "run": run.index, "law": law, **_inputs(run),
            "peak_error": float(m.peak_error[j]), "rms_error": float(m.rms_error[j]),
            "final_error": float(m.final_error[j]), "time_at_limits": float(m.time_at_limits[j]),
            "delta_travel": float(m.delta_travel[j]), "r_travel": float(m.r_travel[j]),
            "stalled": bool(m.stalled[j]), "slack": bool(m.slack[j]),
            "zenith": frozen == "zenith", "ground": frozen == "ground",
            "law_errors": int(m.law_errors[j]), "duration": float(m.duration[j]),
            "success": False, "failure": frozen}))
    return rows


def turbulence_samples(turbulences: Sequence[Turbulence], dt: float, steps: int, every: int
                       ) -> tuple[np.ndarray, np.ndarray]:
    """Each turbulence's W0 (m/s) at the steps' middles and at the control instants.

    Rows of ``steps`` samples at (i + ½)·``dt`` (s) and of steps // every + 1 at
    k·``every``·``dt``. By FFT (:meth:`~kite_ros.wind.Turbulence.on_grids`), on those two
    grids only: the same sum as calling it, to 1e-14 m/s. A period that is no whole number
    of steps or of control periods takes every half step's grid instead (twice the samples,
    most unused).
    """
    try:
        mids = Turbulence.on_grids(turbulences, dt, steps, 0.5 * dt)
        controls = Turbulence.on_grids(turbulences, every * dt, steps // every + 1)
    except ValueError:
        halves = Turbulence.on_grids(turbulences, 0.5 * dt, 2 * steps + 1)
        mids, controls = halves[:, 1::2], halves[:, ::2 * every]
    return mids, controls


def run_task(spec: EnsembleSpec, law: str, indices: Sequence[int], batch: bool = True,
             kernel: str | None = None) -> list[dict[str, Any]]:
    """The rows of runs ``indices`` under ``law``, in that order (one Dask task).

    ``batch=False`` flies ``pid`` and ``lqr`` one by one with ``fly_on`` too: the reference
    the batched flights are tested against. ``kernel``: ``fly_batch``'s (``auto``, ``numba``,
    ``numpy``, ``simd``; None: ``KITE_ROS_KERNEL``, see :func:`kite_ros.compiled.kernel_choice`).
    """
    params = design_kite(spec)
    runs, rows_by_run, started = [], {}, []
    for index in indices:
        try:
            runs.append(make_run(spec, index, params))
        except ValueError as error:
            rows_by_run[index] = {"run": index, "law": law, "failure": f"draw: {error}",
                                  "success": False}
    if runs:
        delta0 = math.radians(spec.delta0_deg)
        winds = np.array([float(run.wind(0.0)) for run in runs])
        x0, found = start_states([run.plant for run in runs], delta0, winds,
                                 _design_pitch(spec, params))
        for j, run in enumerate(runs):
            if not found[j]:
                rows_by_run[run.index] = _failed(run, law, "start: no equilibrium at δ0")
            else:
                started.append(j)
    flying = [runs[j] for j in started]
    if flying:
        states = x0[:, started]
        if batch and law in BATCH_LAWS:
            rows: list[dict[str, Any]] = _batch_rows(spec, flying, law, states, kernel)
        else:
            rows = [_scalar_row(spec, run, law, states[:, j]) for j, run in enumerate(flying)]
        rows_by_run.update((row["run"], row) for row in rows)
    return [rows_by_run[index] for index in indices]


def plan(spec: EnsembleSpec) -> list[tuple[str, tuple[int, ...]]]:
    """The tasks: (law, run indices); fixed by the spec alone, never by the cluster."""
    tasks = []
    for law in spec.laws:
        size = spec.task_size if law in BATCH_LAWS else 1
        for begin in range(0, spec.runs, size):
            tasks.append((law, tuple(range(begin, min(begin + size, spec.runs)))))
    return tasks

