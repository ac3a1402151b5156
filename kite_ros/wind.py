"""Wind profiles W0(t) and the anemometer model; pure Python, no ROS.

The wind blows along +x of the ``world`` frame (ENU, x downwind). A profile maps the time t in s
since the start of a run to the horizontal wind speed W0 in m/s, the paper's ``W_0`` of
equation (9). Every profile is a frozen dataclass validated on construction (a non-finite or
out-of-range field raises :class:`ValueError` naming the field) and is called on a float, giving
a float, or on a numpy array of times, giving an array of the same shape::

    >>> gust = Ramp(start=7.0, end=7.5, t_start=30.0, duration=5.0)
    >>> gust(32.5)
    7.25

:func:`profile_from_dict` builds a profile from the flat dict a ROS parameter set or a YAML file
gives; :func:`section6_gust` is the gust of the paper's section 6.
"""

from __future__ import annotations

import csv
import functools
import math
import numbers
from collections.abc import Mapping, Sequence
from dataclasses import MISSING, dataclass, field, fields
from pathlib import Path
from types import SimpleNamespace
from typing import Any, ClassVar

import numpy as np
from numpy.typing import ArrayLike, NDArray

MAX_SPEED = 60.0
"""Largest wind speed anywhere in the suite, m/s: a profile field, the wind node's parameters,
and what the model, the simulator and the controller accept (``kite_ros.model.checks``)."""

MAX_TIME = 1.0e6
"""Largest time a profile field may take, s (about 11.6 days)."""


SPEED_RANGE = (0.0, MAX_SPEED)
TIME_RANGE = (0.0, MAX_TIME)


def _meta(description: str, unit: str = "",
          bounds: tuple[float, float] | None = None) -> dict[str, Any]:
    """A profile field's metadata, what the wind node's parameter of that name says about it.

    ``description`` and ``unit`` (SI, radians) for the parameter's descriptor; ``bounds``: the
    inclusive range the parameter accepts (the profile's own checks may be stricter).
    """
    return {"description": description, "unit": unit, "range": bounds}


def _number(name: str, value: object, lo: float = -math.inf, hi: float = math.inf,
            *, lo_open: bool = False) -> float:
    """Return ``value`` as a float; raise a ValueError naming the field unless finite in range."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise ValueError(f"{name} must be a number, got {value!r}")
    number = float(value)
    if not math.isfinite(number):
        raise ValueError(f"{name} must be finite, got {number}")
    if number < lo or (lo_open and number == lo) or number > hi:
        bracket = "(" if lo_open else "["
        raise ValueError(f"{name} must be in {bracket}{lo:g}, {hi:g}], got {number:g}")
    return number


def _integer(name: str, value: object, lo: int, hi: int) -> int:
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise ValueError(f"{name} must be an integer, got {value!r}")
    if not lo <= int(value) <= hi:
        raise ValueError(f"{name} must be in [{lo}, {hi}], got {value}")
    return int(value)


def _speed(name: str, value: object) -> float:
    return _number(name, value, 0.0, MAX_SPEED)


def _time(name: str, value: object) -> float:
    return _number(name, value, 0.0, MAX_TIME)


def _duration(name: str, value: object) -> float:
    return _number(name, value, 0.0, MAX_TIME, lo_open=True)


#: The float counterparts of the numpy functions that the piecewise-linear profiles use
#: (``xp``, as in the model): a simulator asks for one time a step, where numpy on a 0-d array
#: costs ten times the arithmetic. Plain arithmetic only, so a float gives the very number the
#: array would (``kite_ros.model``'s SCALAR cannot be imported here: the model imports this
#: light module).
_FLOAT = SimpleNamespace(full_like=lambda t, value: value, where=lambda c, a, b: a if c else b,
                         minimum=min, maximum=max)


class WindProfile:
    """Base of the wind profiles: the scalar/array calling convention.

    Subclasses implement :meth:`_evaluate` on a float64 array of times; those that set
    ``_FLOATS`` also on a float with ``xp`` = the float functions above.
    """

    _FLOATS: ClassVar[bool] = False

    def __call__(self, t: ArrayLike) -> Any:
        """Return the wind speed W0 (m/s) at ``t`` (s): float for a scalar, else t's shape."""
        if self._FLOATS and isinstance(t, (int, float)):
            return float(self._evaluate(float(t), _FLOAT))  # type: ignore[call-arg]
        times = np.asarray(t, dtype=float)
        speed = self._evaluate(times)
        if times.ndim == 0:
            return float(speed)
        return speed

    def _evaluate(self, t: NDArray[np.float64]) -> NDArray[np.float64]:
        raise NotImplementedError


def _set(obj: object, name: str, value: object) -> None:
    # Frozen dataclasses store their normalised (float) fields through object.__setattr__.
    object.__setattr__(obj, name, value)


@dataclass(frozen=True)
class Constant(WindProfile):
    """Steady wind: W0(t) = ``speed`` (m/s)."""

    speed: float = field(metadata=_meta("wind speed", "m/s", SPEED_RANGE))

    def __post_init__(self) -> None:
        _set(self, "speed", _speed("speed", self.speed))

    _FLOATS = True

    def _evaluate(self, t: Any, xp: Any = np) -> Any:
        return xp.full_like(t, self.speed)


@dataclass(frozen=True)
class Step(WindProfile):
    """Step change: ``before`` (m/s) for t < ``t_step`` (s), ``after`` (m/s) from then on."""

    before: float = field(metadata=_meta("speed before the step", "m/s", SPEED_RANGE))
    after: float = field(metadata=_meta("speed after the step", "m/s", SPEED_RANGE))
    t_step: float = field(metadata=_meta("time of the step", "s", TIME_RANGE))

    def __post_init__(self) -> None:
        _set(self, "before", _speed("before", self.before))
        _set(self, "after", _speed("after", self.after))
        _set(self, "t_step", _time("t_step", self.t_step))

    _FLOATS = True

    def _evaluate(self, t: Any, xp: Any = np) -> Any:
        return xp.where(t < self.t_step, self.before, self.after)


@dataclass(frozen=True)
class Ramp(WindProfile):
    """Linear change from ``start`` to ``end`` (m/s) over ``duration`` s beginning at ``t_start`` s.

    Held at ``start`` before and at ``end`` after the ramp.
    """

    start: float = field(metadata=_meta("initial speed", "m/s", SPEED_RANGE))
    end: float = field(metadata=_meta("final speed", "m/s", SPEED_RANGE))
    t_start: float = field(metadata=_meta("start time", "s", TIME_RANGE))
    duration: float = field(metadata=_meta("rise time", "s", TIME_RANGE))

    def __post_init__(self) -> None:
        _set(self, "start", _speed("start", self.start))
        _set(self, "end", _speed("end", self.end))
        _set(self, "t_start", _time("t_start", self.t_start))
        _set(self, "duration", _duration("duration", self.duration))

    _FLOATS = True

    def _evaluate(self, t: Any, xp: Any = np) -> Any:
        fraction = xp.minimum(xp.maximum((t - self.t_start) / self.duration, 0.0), 1.0)
        return self.start + (self.end - self.start) * fraction


@dataclass(frozen=True)
class OneMinusCosineGust(WindProfile):
    """The discrete "1-cosine" gust of the airworthiness codes (e.g. CS-25.341, MIL-F-8785C 3.7.4).

    W0(t) = base + amplitude/2 · (1 − cos(2π (t − t_start)/duration)) for t_start ≤ t ≤
    t_start + duration, ``base`` elsewhere: the wind rises smoothly to ``base + amplitude`` at
    mid-gust and returns to ``base``. A negative ``amplitude`` is a lull.

    Parameters
    ----------
    base : float
        Wind speed outside the gust, m/s.
    amplitude : float
        Peak gust increment, m/s; ``base + amplitude`` must be a valid speed.
    t_start : float
        Start of the gust, s.
    duration : float
        Gust length (the full 1-cosine period), s.

    """

    base: float = field(metadata=_meta("speed outside the gust", "m/s", SPEED_RANGE))
    amplitude: float = field(metadata=_meta("peak increment", "m/s", (-MAX_SPEED, MAX_SPEED)))
    t_start: float = field(metadata=_meta("start time", "s", TIME_RANGE))
    duration: float = field(metadata=_meta("length", "s", TIME_RANGE))

    def __post_init__(self) -> None:
        _set(self, "base", _speed("base", self.base))
        _set(self, "amplitude", _number("amplitude", self.amplitude,
                                        -self.base, MAX_SPEED - self.base))
        _set(self, "t_start", _time("t_start", self.t_start))
        _set(self, "duration", _duration("duration", self.duration))

    def _evaluate(self, t: NDArray[np.float64]) -> NDArray[np.float64]:
        phase = (t - self.t_start) / self.duration
        inside = (phase >= 0.0) & (phase <= 1.0)
        bump = 0.5 * self.amplitude * (1.0 - np.cos(2.0 * np.pi * phase))
        return self.base + np.where(inside, bump, 0.0)


@dataclass(frozen=True)
class ExtremeOperatingGust(WindProfile):
    """The extreme operating gust (EOG) of IEC 61400-1 (ed. 3, 6.3.2.2, eq. 17), any size.

    W0(t) = mean − 0.37 · magnitude · sin(3π τ/duration) · (1 − cos(2π τ/duration)), with
    τ = t − t_start, for 0 ≤ τ ≤ duration, ``mean`` elsewhere: a dip of 0.268 · magnitude at
    τ ≈ 0.234 duration, a rise to mean + 0.74 · magnitude at mid-gust, a second dip, back to
    ``mean``. The standard's V_gust (``magnitude``) and T = 10.5 s are for a wind turbine;
    here both are fields, to scale the shape to the kite.

    Parameters
    ----------
    mean : float
        Wind speed outside the gust (the standard's V_hub), m/s.
    magnitude : float
        V_gust, m/s; the wind must stay a valid speed through the dip and the peak.
    t_start : float
        Start of the gust, s.
    duration : float
        T, the gust's length, s (the standard's 10.5 s).

    """

    mean: float = field(metadata=_meta("speed outside the gust", "m/s", SPEED_RANGE))
    magnitude: float = field(metadata=_meta("V_gust of IEC 61400-1", "m/s", SPEED_RANGE))
    t_start: float = field(metadata=_meta("start time", "s", TIME_RANGE))
    duration: float = field(default=10.5, metadata=_meta("length T", "s", TIME_RANGE))

    #: Extremes of −0.37 sin(3πx)(1 − cos 2πx) over 0 ≤ x ≤ 1 (the dip; the peak at x = 1/2).
    DIP: ClassVar[float] = -0.2681
    PEAK: ClassVar[float] = 0.74

    def __post_init__(self) -> None:
        _set(self, "mean", _speed("mean", self.mean))
        _set(self, "magnitude", _number("magnitude", self.magnitude, 0.0,
                                        min(-self.mean / self.DIP,
                                            (MAX_SPEED - self.mean) / self.PEAK)))
        _set(self, "t_start", _time("t_start", self.t_start))
        _set(self, "duration", _duration("duration", self.duration))

    def _evaluate(self, t: NDArray[np.float64]) -> NDArray[np.float64]:
        phase = (t - self.t_start) / self.duration
        inside = (phase >= 0.0) & (phase <= 1.0)
        shape = np.sin(3.0 * np.pi * phase) * (1.0 - np.cos(2.0 * np.pi * phase))
        return self.mean - np.where(inside, 0.37 * self.magnitude * shape, 0.0)


@dataclass(frozen=True)
class Sinusoid(WindProfile):
    """Periodic wind: W0(t) = mean + amplitude · sin(2π t/period + phase).

    Parameters
    ----------
    mean : float
        Mean speed, m/s.
    amplitude : float
        Half the peak-to-peak variation, m/s, 0 ≤ amplitude ≤ mean (the wind never reverses).
    period : float
        Period, s.
    phase : float
        Phase at t = 0, rad.

    """

    mean: float = field(metadata=_meta("mean speed", "m/s", SPEED_RANGE))
    amplitude: float = field(metadata=_meta("half peak-to-peak", "m/s", SPEED_RANGE))
    period: float = field(metadata=_meta("period", "s", TIME_RANGE))
    phase: float = field(default=0.0, metadata=_meta("phase at t = 0", "rad",
                                                     (-2.0 * math.pi, 2.0 * math.pi)))

    def __post_init__(self) -> None:
        _set(self, "mean", _speed("mean", self.mean))
        _set(self, "amplitude", _number("amplitude", self.amplitude, 0.0,
                                        min(self.mean, MAX_SPEED - self.mean)))
        _set(self, "period", _duration("period", self.period))
        _set(self, "phase", _number("phase", self.phase, -2.0 * math.pi, 2.0 * math.pi))

    def _evaluate(self, t: NDArray[np.float64]) -> NDArray[np.float64]:
        return self.mean + self.amplitude * np.sin(2.0 * np.pi * t / self.period + self.phase)


SPECTRA = ("dryden", "von_karman")

# von Kármán's constant a = 1.339 in (1 + (a L Ω)²): it makes the spectrum integrate to σ².
_VON_KARMAN_A = 1.339


def turbulence_psd(frequency_hz: ArrayLike, intensity: float, length_scale: float,
                   mean: float, spectrum: str = "dryden") -> NDArray[np.float64]:
    """One-sided power spectral density of the longitudinal gust velocity u, (m/s)²/Hz.

    The MIL-F-8785C (Dryden) and MIL-HDBK-1797 (von Kármán) longitudinal spectra, written in
    spatial frequency Ω (rad/m) as

    - Dryden:      Φ_u(Ω) = σ_u² (2 L_u/π) / (1 + (L_u Ω)²)
    - von Kármán:  Φ_u(Ω) = σ_u² (2 L_u/π) / (1 + (1.339 L_u Ω)²)^(5/6)

    and turned into a temporal spectrum in Hz with Taylor's frozen-turbulence hypothesis,
    Ω = 2π f / V with V = ``mean``: S_u(f) = (2π/V) Φ_u(2π f/V). Both integrate over
    0 ≤ f < ∞ to σ_u².

    Parameters
    ----------
    frequency_hz : array_like
        Frequencies f ≥ 0, Hz.
    intensity : float
        σ_u, the standard deviation of u, m/s.
    length_scale : float
        L_u, the turbulence scale length, m.
    mean : float
        Mean wind speed V that carries the frozen turbulence past the kite, m/s (> 0).
    spectrum : {'dryden', 'von_karman'}
        Spectral form.

    """
    omega = 2.0 * np.pi * np.asarray(frequency_hz, dtype=float) / mean
    scale = intensity**2 * 2.0 * length_scale / np.pi * (2.0 * np.pi / mean)
    if spectrum == "dryden":
        return scale / (1.0 + (length_scale * omega) ** 2)
    if spectrum == "von_karman":
        return scale / (1.0 + (_VON_KARMAN_A * length_scale * omega) ** 2) ** (5.0 / 6.0)
    raise ValueError(f"spectrum must be one of {', '.join(SPECTRA)}, got {spectrum!r}")


@dataclass(frozen=True)
class Turbulence(WindProfile):
    """Longitudinal turbulence on a mean wind, Dryden or von Kármán spectrum.

    W0(t) = mean + u(t), with u a zero-mean random signal whose one-sided spectrum is
    :func:`turbulence_psd` (MIL-F-8785C "Flying Qualities of Piloted Airplanes", 3.7.2, for the
    Dryden form; MIL-HDBK-1797, 3.7.2, for the von Kármán form), frozen turbulence convected at
    ``mean`` (Taylor's hypothesis).

    u is synthesised as a sum of sinusoids (Shinozuka's spectral representation) on the fixed
    frequency grid f_k = k/duration, k = 1 … duration·f_max, with amplitudes √(2 S_u(f_k) Δf) and
    phases drawn from ``seed``: the same seed always gives the same signal, it can be evaluated
    exactly at any t, and it repeats with period ``duration``. Its variance is σ_u² less the share
    of the spectrum outside [Δf/2, f_max]; for the Dryden form the low end misses about
    2 L_u/(mean · duration) of it, so choose ``duration`` ≫ L_u/mean. Evaluating costs
    O(duration·f_max) per time (≈ 9000 terms with the defaults).

    Parameters
    ----------
    mean : float
        Mean wind speed, m/s (> 0, it convects the turbulence).
    intensity : float
        σ_u, standard deviation of the longitudinal gust velocity, m/s. Large ratios
        intensity/mean can make W0 momentarily negative; that is not clipped.
    length_scale : float
        L_u, turbulence scale length, m (MIL-F-8785C gives L_u = h/(0.177 + 0.000823 h)^1.2 with
        h in ft below 1000 ft: about 150 m at 30 m altitude).
    spectrum : {'dryden', 'von_karman'}
        Spectral form.
    seed : int
        Seed of the random phases.
    duration : float
        Period of the synthesised signal, s; also the inverse of the frequency resolution.
    f_max : float
        Highest frequency synthesised, Hz.

    """

    mean: float = field(metadata=_meta("mean speed", "m/s", SPEED_RANGE))
    intensity: float = field(metadata=_meta("sigma_u, std of the gust velocity", "m/s",
                                            SPEED_RANGE))
    length_scale: float = field(metadata=_meta("scale length L_u", "m", (0.0, 1.0e5)))
    spectrum: str = field(default="dryden", metadata=_meta(" | ".join(SPECTRA)))
    seed: int = field(default=0, metadata=_meta("seed of the random phases", "",
                                                (0, 2**31 - 1)))
    duration: float = field(default=1800.0, metadata=_meta("synthesis period", "s",
                                                           TIME_RANGE))
    f_max: float = field(default=5.0, metadata=_meta("highest synthesised frequency", "Hz",
                                                     (0.0, 1000.0)))
    _frequencies: NDArray[np.float64] = field(init=False, repr=False, compare=False)
    _amplitudes: NDArray[np.float64] = field(init=False, repr=False, compare=False)
    _phases: NDArray[np.float64] = field(init=False, repr=False, compare=False)

    MAX_COMPONENTS: ClassVar[int] = 1_000_000
    _CHUNK: ClassVar[int] = 4_000_000  # times × components evaluated at once, bounds memory

    def __post_init__(self) -> None:
        _set(self, "mean", _number("mean", self.mean, 0.0, MAX_SPEED, lo_open=True))
        _set(self, "intensity", _number("intensity", self.intensity, 0.0, MAX_SPEED))
        _set(self, "length_scale", _number("length_scale", self.length_scale, 0.0, 1.0e5,
                                           lo_open=True))
        if self.spectrum not in SPECTRA:
            raise ValueError(f"spectrum must be one of {', '.join(SPECTRA)}, "
                             f"got {self.spectrum!r}")
        _set(self, "seed", _integer("seed", self.seed, 0, 2**63 - 1))
        _set(self, "duration", _number("duration", self.duration, 1.0, MAX_TIME))
        _set(self, "f_max", _number("f_max", self.f_max, 0.0, 1000.0, lo_open=True))
        count = round(self.duration * self.f_max)
        if not 1 <= count <= self.MAX_COMPONENTS:
            raise ValueError(f"duration · f_max must give 1..{self.MAX_COMPONENTS} frequency "
                             f"components, got {count} (duration={self.duration:g} s, "
                             f"f_max={self.f_max:g} Hz)")
        components = (self.duration, self.f_max, self.intensity, self.length_scale, self.mean,
                      self.spectrum)
        # An ensemble's turbulences share these (a grid cell's differ in their phases only).
        omega, amplitudes = (_components(*components) if count <= _SHARED_COMPONENTS
                             else _components.__wrapped__(*components))
        phases = np.random.default_rng(self.seed).uniform(0.0, 2.0 * np.pi, count)
        phases.setflags(write=False)
        for name, array in (("_frequencies", omega), ("_amplitudes", amplitudes),
                            ("_phases", phases)):
            _set(self, name, array)

    @property
    def synthesised_std(self) -> float:
        """Standard deviation of the synthesised u over one period, m/s (≤ intensity)."""
        return float(np.sqrt(0.5 * np.sum(self._amplitudes**2)))

    def on_grid(self, step: float, samples: int, start: float = 0.0) -> NDArray[np.float64]:
        """W0 (m/s) at t = start + j·step (s), j < samples: the same sum by one inverse FFT.

        A ``start`` turns each component's phase by ω_k·start. For many samples (ensembles):
        O(n log n) instead of O(n · components); equal to calling the profile to rounding.
        Fewer samples than a quarter of the period's take the chirp z-transform of
        :func:`_chirp_sum`: two FFTs of about samples + components points instead of one of
        the period. ``duration`` must be a whole number of ``step``s
        with every component below the grid's Nyquist frequency, else ``ValueError``.
        """
        size, count, chirped = self._grid(step, samples)
        coefficients = self._coefficients(start)
        if chirped:
            return self.mean + _chirp_sum(coefficients, size, samples)
        spectrum = np.zeros(size // 2 + 1, dtype=complex)
        spectrum[1:count + 1] = coefficients
        # Σ a_k cos(2π k j/size + φ_k) = Re(size · ifft(a_k e^{iφ_k}))_j = (size/2) · irfft_j:
        # the real transform, a quarter of the complex one's time.
        gust = np.fft.irfft(spectrum, n=size) * (0.5 * size)
        return self.mean + gust[np.arange(samples) % size]

    @staticmethod
    def on_grids(turbulences: Sequence[Turbulence], step: float, samples: int,
                 start: float = 0.0) -> NDArray[np.float64]:
        """Each turbulence's :meth:`on_grid` (``step`` s, ``samples``, ``start``), a row each (m/s).

        The same values; the chirp z-transforms of turbulences with the same period and
        components run as one FFT of their rows (numpy's per-row transforms: bit for bit
        those of one row), which saves the calls' overhead in an ensemble's task.
        """
        out = np.empty((len(turbulences), samples))
        chirped: dict[tuple[int, int], list[int]] = {}
        for j, turbulence in enumerate(turbulences):
            size, count, chirp = turbulence._grid(step, samples)
            if chirp:
                chirped.setdefault((size, count), []).append(j)
            else:
                out[j] = turbulence.on_grid(step, samples, start)
        for (size, _), rows in chirped.items():
            coefficients = np.array([turbulences[j]._coefficients(start) for j in rows])
            sums = _chirp_sum(coefficients, size, samples)
            for j, row in zip(rows, sums):
                out[j] = turbulences[j].mean + row
        return out

    def _grid(self, step: float, samples: int) -> tuple[int, int, bool]:
        """:meth:`on_grid`'s grid at ``step``, or ValueError.

        Returns (samples of the period, components, whether ``samples`` take the chirp
        z-transform).
        """
        size = round(self.duration / step)
        if size < 1 or abs(size * step - self.duration) > 1e-9 * self.duration:
            raise ValueError(f"duration ({self.duration:g} s) must be a whole number of "
                             f"steps ({step:g} s)")
        count = self._frequencies.size
        if 2 * count >= size:
            raise ValueError(f"step {step:g} s is too long for f_max = {self.f_max:g} Hz")
        return size, count, 4 * (samples + count) < size

    def _coefficients(self, start: float = 0.0) -> NDArray[np.complex128]:
        """a_k·e^{i(φ_k + ω_k·start)}: the complex amplitudes (m/s) the FFTs sum from ``start``.

        ``start`` (s) is reduced to one period first, as :meth:`_evaluate` reduces t.
        """
        if start == 0.0:
            return self._amplitudes * np.exp(1j * self._phases)
        shift = self._frequencies * math.fmod(start, self.duration)
        return self._amplitudes * np.exp(1j * (self._phases + shift))

    def _evaluate(self, t: NDArray[np.float64]) -> NDArray[np.float64]:
        # Reduced to one period first: exact periodicity, and cos(ω t) keeps its precision at
        # large t.
        flat = np.mod(t, self.duration).reshape(-1)
        gust = np.empty_like(flat)
        step = max(1, self._CHUNK // self._frequencies.size)
        for begin in range(0, flat.size, step):
            chunk = flat[begin:begin + step]
            angles = np.outer(chunk, self._frequencies) + self._phases
            gust[begin:begin + step] = np.cos(angles) @ self._amplitudes
        return self.mean + gust.reshape(t.shape)


#: Components up to which :class:`Turbulence` shares its frequencies and amplitudes (1 MB).
_SHARED_COMPONENTS = 65_536


@functools.lru_cache(maxsize=32)
def _components(duration: float, f_max: float, intensity: float, length_scale: float,
                mean: float, spectrum: str) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """:class:`Turbulence`'s angular frequencies (rad/s) and amplitudes (m/s), read-only."""
    count = round(duration * f_max)
    df = 1.0 / duration
    frequencies = df * np.arange(1, count + 1)
    psd = turbulence_psd(frequencies, intensity, length_scale, mean, spectrum)
    omega = np.asarray(2.0 * np.pi * frequencies, dtype=np.float64)
    amplitudes = np.asarray(np.sqrt(2.0 * psd * df), dtype=np.float64)
    omega.setflags(write=False)
    amplitudes.setflags(write=False)
    return omega, amplitudes


def _chirp_sum(coefficients: NDArray[np.complex128], size: int, samples: int
               ) -> NDArray[np.float64]:
    """Re Σ_k c_k e^{2πi k j/size} for k = 1 … K and j = 0 … samples − 1 (Bluestein).

    k j = (k² + j² − (j − k)²)/2 makes the sum a convolution of c_k V^{k²} with V^{−m²},
    V = e^{iπ/size}, by FFT; each phase m² is reduced modulo 2·size in integers first, so
    the chirp keeps the precision of a phase below 2π. ``coefficients`` (K,) or (M, K):
    each row's sum, (samples,) or (M, samples).
    """
    count = coefficients.shape[-1]
    inward, kernel, outward = _chirp(size, samples, count)
    weighted = np.zeros((*coefficients.shape[:-1], kernel.size), dtype=complex)
    weighted[..., 1:count + 1] = coefficients * inward
    # In place: a batch of rows is some MB, and each new temporary of that size costs fresh
    # pages (page faults) where the allocator hands it back to the system between batches.
    spectrum = np.fft.fft(weighted, out=weighted)
    spectrum *= kernel
    folded = np.fft.ifft(spectrum, out=spectrum)[..., :samples]
    return np.real(folded * outward)


def _phase(m: NDArray[np.int64], size: int) -> NDArray[np.complex128]:
    """V^{m²} = e^{iπ m²/size}, m² reduced modulo 2·size exactly (int64)."""
    return np.exp(1j * np.pi * ((m * m) % (2 * size)) / size)


@functools.lru_cache(maxsize=8)
def _chirp(size: int, samples: int, count: int) -> tuple[NDArray[np.complex128], ...]:
    """The chirps of :func:`_chirp_sum` (they depend on the sizes only).

    V^{k²} (k = 1 … count), the FFT of V^{−m²} at m = −count … samples − 1 wrapped on a fast
    length, and V^{j²} (j < samples).
    """
    from scipy.fft import next_fast_len  # ensembles only: the nodes need no scipy.fft

    length = next_fast_len(samples + count + 1)
    m = np.arange(-count, samples)
    kernel = np.zeros(length, dtype=complex)
    kernel[m % length] = np.conj(_phase(m, size))
    return (_phase(np.arange(1, count + 1), size), np.fft.fft(kernel),
            _phase(np.arange(samples), size))


@dataclass(frozen=True, eq=False)
class TimeSeries(WindProfile):
    """Measured or scripted wind: linear interpolation of (t, speed) samples, held at the ends.

    Parameters
    ----------
    t : array_like, shape (n,)
        Strictly increasing sample times, s (n ≥ 1).
    speed : array_like, shape (n,)
        Wind speed at those times, m/s.

    """

    t: NDArray[np.float64]
    speed: NDArray[np.float64]

    def __post_init__(self) -> None:
        times = np.array(self.t, dtype=float).reshape(-1)
        speeds = np.array(self.speed, dtype=float).reshape(-1)
        if times.size == 0:
            raise ValueError("t must hold at least one sample")
        if speeds.shape != times.shape:
            raise ValueError(f"speed must have as many samples as t ({times.size}), "
                             f"got {speeds.size}")
        for name, values in (("t", times), ("speed", speeds)):
            bad = np.flatnonzero(~np.isfinite(values))
            if bad.size:
                raise ValueError(f"{name} must be finite, sample {bad[0]} is {values[bad[0]]}")
        backwards = np.flatnonzero(np.diff(times) <= 0.0)
        if backwards.size:
            i = backwards[0] + 1
            raise ValueError(f"t must be strictly increasing, sample {i} ({times[i]:g} s) "
                             f"follows {times[i - 1]:g} s")
        out = np.flatnonzero((speeds < 0.0) | (speeds > MAX_SPEED))
        if out.size:
            raise ValueError(f"speed must be in [0, {MAX_SPEED:g}], sample {out[0]} is "
                             f"{speeds[out[0]]:g}")
        times.setflags(write=False)
        speeds.setflags(write=False)
        _set(self, "t", times)
        _set(self, "speed", speeds)

    @classmethod
    def from_csv(cls, path: str | Path) -> TimeSeries:
        """Read a CSV file with a header row naming the columns ``t`` (s) and ``speed`` (m/s).

        Other columns are ignored; blank lines and lines starting with ``#`` are skipped.
        Raises :class:`FileNotFoundError` for a missing file and :class:`ValueError`, naming the
        file and line, for a broken, empty or non-monotonic one.
        """
        path = Path(path)
        with path.open(newline="") as stream:
            rows = [(number, row) for number, row in enumerate(csv.reader(stream), start=1)
                    if row and "".join(row).strip() and not row[0].lstrip().startswith("#")]
        if not rows:
            raise ValueError(f"{path}: empty file, expected a header 't,speed' and data rows")
        header_line, header = rows[0]
        names = [name.strip() for name in header]
        missing = [name for name in ("t", "speed") if name not in names]
        if missing:
            raise ValueError(f"{path}:{header_line}: header must name the columns 't' and "
                             f"'speed', missing {', '.join(missing)} (got {header})")
        columns = names.index("t"), names.index("speed")
        if len(rows) == 1:
            raise ValueError(f"{path}: no data rows after the header")
        values = []
        for number, row in rows[1:]:
            try:
                values.append([float(row[column]) for column in columns])
            except (IndexError, ValueError):
                raise ValueError(f"{path}:{number}: expected numbers in columns t and speed, "
                                 f"got {row}") from None
        data = np.array(values)
        try:
            return cls(data[:, 0], data[:, 1])
        except ValueError as error:
            raise ValueError(f"{path}: {error}") from None

    def to_csv(self, path: str | Path) -> None:
        """Write the samples as a ``t,speed`` CSV file that :meth:`from_csv` reads back exactly."""
        with Path(path).open("w", newline="") as stream:
            writer = csv.writer(stream)
            writer.writerow(["t", "speed"])
            rows = zip(self.t.tolist(), self.speed.tolist(), strict=True)
            writer.writerows((repr(t), repr(s)) for t, s in rows)

    def _evaluate(self, t: NDArray[np.float64]) -> NDArray[np.float64]:
        return np.interp(t, self.t, self.speed)


PROFILES: dict[str, type[WindProfile]] = {
    "constant": Constant,
    "step": Step,
    "ramp": Ramp,
    "gust": OneMinusCosineGust,
    "eog": ExtremeOperatingGust,
    "sinusoid": Sinusoid,
    "turbulence": Turbulence,
    "csv": TimeSeries,
}
"""Profile names, as :func:`profile_from_dict` and the wind node's ``profile`` use them."""

CSV_PATH = "csv_path"
CSV_PATH_METADATA = _meta("file with columns t [s], speed [m/s]")
"""The ``csv`` profile's one field, a path (:class:`TimeSeries` itself holds the samples)."""


def profile_fields(profile: str) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """Return the (required, optional) field names of the profile called ``profile``.

    The ``csv`` profile has one required field, ``csv_path``.
    """
    if profile not in PROFILES:
        raise ValueError(f"profile must be one of {', '.join(PROFILES)}, got {profile!r}")
    if profile == "csv":
        return (CSV_PATH,), ()
    declared = [f for f in fields(PROFILES[profile]) if f.init]  # type: ignore[arg-type]
    required = tuple(f.name for f in declared if f.default is MISSING)
    optional = tuple(f.name for f in declared if f.default is not MISSING)
    return required, optional


def profile_from_dict(config: Mapping[str, Any]) -> WindProfile:
    """Build a profile from a flat dict: ``{'profile': 'step', 'before': 7, 'after': 8, ...}``.

    ``profile`` is one of :data:`PROFILES` (default ``'constant'``); the other keys are the
    fields of that profile (:func:`profile_fields`), ``csv_path`` for ``'csv'``. A missing
    required field, a key the profile does not have or an unreadable CSV file raises
    :class:`ValueError` naming it.
    """
    values = dict(config)
    profile = values.pop("profile", "constant")
    required, optional = profile_fields(profile)
    unknown = sorted(set(values) - set(required) - set(optional))
    if unknown:
        raise ValueError(f"unknown key(s) for the {profile!r} wind profile: {', '.join(unknown)}"
                         f" (it takes {', '.join(required + optional)})")
    missing = [name for name in required if name not in values]
    if missing:
        raise ValueError(f"the {profile!r} wind profile needs {', '.join(missing)}")
    if profile == "csv":
        path = values[CSV_PATH]
        if not isinstance(path, (str, Path)) or not str(path):
            raise ValueError(f"{CSV_PATH} must be a file path, got {path!r}")
        try:
            return TimeSeries.from_csv(path)
        except OSError as error:
            raise ValueError(f"{CSV_PATH}: cannot read {path}: {error.strerror}") from None
    return PROFILES[profile](**values)


def section6_gust() -> Ramp:
    """Return the gust of the paper's section 6: W0 = 7 m/s, rising to 7.5 m/s at t = 30 s.

    The paper gives the levels and the onset; its Fig. 11 is not numeric, so the 5 s linear rise
    is an assumption of this package (the same as ``config/wind_section6_gust.yaml``).
    """
    return Ramp(start=7.0, end=7.5, t_start=30.0, duration=5.0)


@dataclass
class Anemometer:
    """Wind sensor: the true speed plus zero-mean Gaussian noise, reproducible from ``seed``.

    Parameters
    ----------
    noise_std : float
        Standard deviation of the measurement noise, m/s (0 = perfect sensor).
    seed : int
        Seed of the noise sequence.

    """

    noise_std: float = 0.0
    seed: int = 0
    _rng: np.random.Generator = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        self.noise_std = _number("noise_std", self.noise_std, 0.0, MAX_SPEED)
        self.seed = _integer("seed", self.seed, 0, 2**63 - 1)
        self._rng = np.random.default_rng(self.seed)

    def measure(self, true_speed: ArrayLike) -> Any:
        """Return the sensor reading(s) for the true speed(s), m/s: float in, float out."""
        speed = np.asarray(true_speed, dtype=float)
        reading = speed + self.noise_std * self._rng.standard_normal(speed.shape)
        return float(reading) if speed.ndim == 0 else reading
