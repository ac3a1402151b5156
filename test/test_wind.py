"""Wind profiles: values at known times, vectorisation, validation, turbulence statistics, CSV."""

from __future__ import annotations

import itertools
import math
from pathlib import Path

import numpy as np
import pytest
import yaml
from scipy import integrate

from kite_ros import wind
from kite_ros.ros_env import config_dir
from kite_ros.wind import (
    Anemometer,
    Constant,
    OneMinusCosineGust,
    Ramp,
    Sinusoid,
    Step,
    TimeSeries,
    Turbulence,
    profile_from_dict,
    section6_gust,
    turbulence_psd,
)

# Profiles with known values: (profile, [(t, W0), ...]).
KNOWN = [
    (Constant(7.0), [(0.0, 7.0), (100.0, 7.0)]),
    (Step(before=7.0, after=8.0, t_step=10.0), [(0.0, 7.0), (9.999, 7.0), (10.0, 8.0), (50, 8.0)]),
    (Ramp(start=7.0, end=7.5, t_start=30.0, duration=5.0),
     [(0.0, 7.0), (30.0, 7.0), (31.0, 7.1), (32.5, 7.25), (35.0, 7.5), (99.0, 7.5)]),
    (Ramp(start=9.0, end=6.0, t_start=0.0, duration=3.0), [(0.0, 9.0), (1.0, 8.0), (10.0, 6.0)]),
    (OneMinusCosineGust(base=7.0, amplitude=2.0, t_start=10.0, duration=4.0),
     [(0.0, 7.0), (10.0, 7.0), (11.0, 8.0), (12.0, 9.0), (13.0, 8.0), (14.0, 7.0), (20.0, 7.0)]),
    (OneMinusCosineGust(base=7.0, amplitude=-1.0, t_start=0.0, duration=2.0), [(1.0, 6.0)]),
    (Sinusoid(mean=7.0, amplitude=1.0, period=8.0),
     [(0.0, 7.0), (2.0, 8.0), (4.0, 7.0), (6.0, 6.0), (8.0, 7.0)]),
    (Sinusoid(mean=7.0, amplitude=1.0, period=8.0, phase=math.pi / 2), [(0.0, 8.0), (4.0, 6.0)]),
    (TimeSeries([0.0, 10.0, 20.0], [5.0, 7.0, 6.0]),
     [(-5.0, 5.0), (0.0, 5.0), (5.0, 6.0), (10.0, 7.0), (15.0, 6.5), (20.0, 6.0), (30.0, 6.0)]),
]


@pytest.mark.parametrize(("profile", "samples"), KNOWN, ids=lambda p: type(p).__name__)
def test_known_values(profile, samples):
    for t, expected in samples:
        value = profile(t)
        assert isinstance(value, float)
        assert value == pytest.approx(expected, abs=1e-12), f"W0({t})"


ALL = [profile for profile, _ in KNOWN] + [Turbulence(mean=7.0, intensity=1.0, length_scale=50.0,
                                                      duration=100.0, f_max=2.0)]


@pytest.mark.parametrize("profile", ALL, ids=lambda p: type(p).__name__)
def test_vectorised_equals_scalar(profile):
    times = np.linspace(-1.0, 60.0, 24).reshape(4, 6)
    values = profile(times)
    assert isinstance(values, np.ndarray)
    assert values.shape == times.shape
    scalar = np.array([[profile(float(t)) for t in row] for row in times])
    np.testing.assert_allclose(values, scalar, rtol=0, atol=1e-12)
    assert profile([1.0, 2.0]).shape == (2,)


@pytest.mark.parametrize(("factory", "field"), [
    (lambda: Constant(float("nan")), "speed"),
    (lambda: Constant(-1.0), "speed"),
    (lambda: Constant(1e9), "speed"),
    (lambda: Constant("7"), "speed"),
    (lambda: Step(before=7.0, after=float("inf"), t_step=1.0), "after"),
    (lambda: Step(before=7.0, after=8.0, t_step=-1.0), "t_step"),
    (lambda: Ramp(start=7.0, end=8.0, t_start=0.0, duration=0.0), "duration"),
    (lambda: Ramp(start=7.0, end=8.0, t_start=float("nan"), duration=1.0), "t_start"),
    (lambda: OneMinusCosineGust(base=7.0, amplitude=-8.0, t_start=0.0, duration=1.0),
     "amplitude"),
    (lambda: OneMinusCosineGust(base=7.0, amplitude=1.0, t_start=0.0, duration=-2.0),
     "duration"),
    (lambda: Sinusoid(mean=7.0, amplitude=8.0, period=1.0), "amplitude"),
    (lambda: Sinusoid(mean=7.0, amplitude=1.0, period=0.0), "period"),
    (lambda: Sinusoid(mean=7.0, amplitude=1.0, period=1.0, phase=float("nan")), "phase"),
    (lambda: Turbulence(mean=0.0, intensity=1.0, length_scale=50.0), "mean"),
    (lambda: Turbulence(mean=7.0, intensity=-1.0, length_scale=50.0), "intensity"),
    (lambda: Turbulence(mean=7.0, intensity=1.0, length_scale=0.0), "length_scale"),
    (lambda: Turbulence(mean=7.0, intensity=1.0, length_scale=50.0, spectrum="kolmogorov"),
     "spectrum"),
    (lambda: Turbulence(mean=7.0, intensity=1.0, length_scale=50.0, seed=-1), "seed"),
    (lambda: Turbulence(mean=7.0, intensity=1.0, length_scale=50.0, seed=1.5), "seed"),
    (lambda: Turbulence(mean=7.0, intensity=1.0, length_scale=50.0, f_max=0.0), "f_max"),
    (lambda: Turbulence(mean=7.0, intensity=1.0, length_scale=50.0, duration=0.5), "duration"),
    (lambda: TimeSeries([0.0, 1.0], [7.0, float("nan")]), "speed"),
    (lambda: TimeSeries([0.0, 0.0], [7.0, 7.0]), "t"),
    (lambda: TimeSeries([0.0, 1.0], [7.0]), "speed"),
    (lambda: Anemometer(noise_std=-0.1), "noise_std"),
    (lambda: Anemometer(noise_std=float("nan")), "noise_std"),
])
def test_validation_names_the_field(factory, field):
    with pytest.raises(ValueError, match=rf"^{field} "):
        factory()


def test_profiles_are_frozen():
    profile = Constant(7.0)
    with pytest.raises(AttributeError):
        profile.speed = 8.0  # type: ignore[misc]


def test_profile_from_dict_builds_each_profile(tmp_path):
    csv_path = tmp_path / "wind.csv"
    TimeSeries([0.0, 1.0], [6.0, 8.0]).to_csv(csv_path)
    cases = [
        ({"speed": 7.0}, Constant(7.0)),  # the default profile is constant
        ({"profile": "constant", "speed": 7}, Constant(7.0)),
        ({"profile": "step", "before": 7.0, "after": 8.0, "t_step": 3.0}, Step(7.0, 8.0, 3.0)),
        ({"profile": "ramp", "start": 7.0, "end": 7.5, "t_start": 30.0, "duration": 5.0},
         section6_gust()),
        ({"profile": "gust", "base": 7.0, "amplitude": 1.0, "t_start": 1.0, "duration": 2.0},
         OneMinusCosineGust(7.0, 1.0, 1.0, 2.0)),
        ({"profile": "sinusoid", "mean": 7.0, "amplitude": 1.0, "period": 5.0},
         Sinusoid(7.0, 1.0, 5.0)),
        ({"profile": "turbulence", "mean": 7.0, "intensity": 0.5, "length_scale": 100.0,
          "spectrum": "von_karman", "seed": 4, "duration": 60.0, "f_max": 1.0},
         Turbulence(7.0, 0.5, 100.0, "von_karman", 4, 60.0, 1.0)),
    ]
    for config, expected in cases:
        assert profile_from_dict(config) == expected, config
    from_csv = profile_from_dict({"profile": "csv", "csv_path": str(csv_path)})
    assert from_csv(0.5) == pytest.approx(7.0)


@pytest.mark.parametrize(("config", "message"), [
    ({"profile": "constant", "speed": 7.0, "t_step": 1.0}, "unknown key.*t_step"),
    ({"profile": "step", "before": 7.0}, "needs after, t_step"),
    ({"profile": "hurricane"}, "profile must be one of"),
    ({"profile": "csv"}, "needs csv_path"),
    ({"profile": "csv", "csv_path": ""}, "csv_path must be a file path"),
    ({"profile": "csv", "csv_path": "/nonexistent/wind.csv"}, "^csv_path: cannot read"),
    ({"profile": "ramp", "start": 7.0, "end": 7.5, "t_start": 30.0, "duration": -5.0},
     "^duration "),
])
def test_profile_from_dict_errors(config, message):
    with pytest.raises(ValueError, match=message):
        profile_from_dict(config)


def test_profile_fields():
    assert wind.profile_fields("ramp") == (("start", "end", "t_start", "duration"), ())
    assert wind.profile_fields("sinusoid") == (("mean", "amplitude", "period"), ("phase",))
    assert wind.profile_fields("csv") == (("csv_path",), ())
    assert set(wind.PROFILES) == {"constant", "step", "ramp", "gust", "eog", "sinusoid",
                                  "turbulence", "csv"}


def test_section6_gust_and_its_config_file_agree():
    gust = section6_gust()
    assert gust(0.0) == 7.0
    assert gust(30.0) == 7.0
    assert gust(35.0) == 7.5
    assert gust(100.0) == 7.5
    params = yaml.safe_load((config_dir() / "wind_section6_gust.yaml").read_text())
    from_file = profile_from_dict(params["wind"]["ros__parameters"])
    assert from_file == gust


def test_anemometer_noise_is_reproducible_and_has_the_stated_std():
    truth = np.full(20000, 7.0)
    first = Anemometer(noise_std=0.2, seed=3).measure(truth)
    again = Anemometer(noise_std=0.2, seed=3).measure(truth)
    other = Anemometer(noise_std=0.2, seed=4).measure(truth)
    np.testing.assert_array_equal(first, again)
    assert not np.allclose(first, other)
    assert np.mean(first) == pytest.approx(7.0, abs=0.01)  # 5 σ/√n
    assert np.std(first) == pytest.approx(0.2, rel=0.03)
    assert Anemometer().measure(7.25) == 7.25
    assert isinstance(Anemometer(0.1).measure(7.0), float)


# Turbulence statistics. L/V = 50/7 ≈ 7 s, duration T = 600 s ≫ L/V: the synthesis misses the
# spectrum below 1/(2T), 3 % of the variance for Dryden, 5 % for von Kármán, and 0.2 % above
# f_max = 2 Hz.
MEAN, SIGMA, SCALE = 7.0, 1.2, 50.0
PERIOD, F_MAX, FS = 600.0, 2.0, 8.0


def _series(spectrum: str, seed: int = 1) -> tuple[Turbulence, np.ndarray]:
    turbulence = Turbulence(mean=MEAN, intensity=SIGMA, length_scale=SCALE, spectrum=spectrum,
                            seed=seed, duration=PERIOD, f_max=F_MAX)
    times = np.arange(0.0, PERIOD, 1.0 / FS)
    return turbulence, turbulence(times)


def test_turbulences_share_their_components_read_only():
    """Equal parameters, other seeds: the same (shared, unwritable) components, their own phases."""
    kwargs = dict(mean=7.0, intensity=0.3, length_scale=150.0, duration=600.0, f_max=0.5)
    a, b = wind.Turbulence(seed=1, **kwargs), wind.Turbulence(seed=2, **kwargs)
    assert a._amplitudes is b._amplitudes and a._frequencies is b._frequencies
    assert not np.array_equal(a._phases, b._phases)
    for array in (a._amplitudes, a._frequencies, a._phases):
        with pytest.raises(ValueError):
            array[0] = 0.0
    # What they share is what each computed alone: the spectrum's amplitudes at k / duration.
    f = (1.0 / 600.0) * np.arange(1, 301)  # Δf · k, as the synthesis
    psd = wind.turbulence_psd(f, 0.3, 150.0, 7.0)
    np.testing.assert_array_equal(a._frequencies, 2.0 * np.pi * f)
    np.testing.assert_array_equal(a._amplitudes, np.sqrt(2.0 * psd * (1.0 / 600.0)))
    assert wind.Turbulence(seed=1, **{**kwargs, "intensity": 0.2})._amplitudes is not a._amplitudes


def test_turbulence_is_reproducible_from_the_seed():
    first, u1 = _series("dryden", seed=7)
    _, u2 = _series("dryden", seed=7)
    _, u3 = _series("dryden", seed=8)
    np.testing.assert_array_equal(u1, u2)
    assert np.corrcoef(u1, u3)[0, 1] < 0.3
    assert first(1234.5) == first(1234.5 - PERIOD)  # periodic with the synthesis duration


@pytest.mark.parametrize("spectrum", ["dryden", "von_karman"])
def test_turbulence_mean_and_intensity(spectrum):
    turbulence, series = _series(spectrum)
    assert np.mean(series) == pytest.approx(MEAN, abs=1e-9)  # one whole period: exact mean
    assert np.std(series) == pytest.approx(turbulence.synthesised_std, rel=1e-6)
    # The grid f_k = k/T covers [1/(2T), f_max]: the variance is the model's integral over it.
    captured, _ = integrate.quad(
        lambda f: float(turbulence_psd(f, SIGMA, SCALE, MEAN, spectrum)), 0.5 / PERIOD, F_MAX,
        limit=200)
    assert np.std(series) == pytest.approx(math.sqrt(captured), rel=0.01)
    assert np.std(series) == pytest.approx(SIGMA, rel=0.05)


def test_psd_integrates_to_the_variance():
    for spectrum in wind.SPECTRA:
        total, _ = integrate.quad(
            lambda f, s=spectrum: float(turbulence_psd(f, SIGMA, SCALE, MEAN, s)), 0, np.inf,
            limit=200)
        assert total == pytest.approx(SIGMA**2, rel=1e-3), spectrum


@pytest.mark.parametrize(("spectrum", "slope"), [("dryden", -2.0), ("von_karman", -5.0 / 3.0)])
def test_turbulence_spectrum_follows_the_model(spectrum, slope):
    from scipy import signal  # here, not at collection: ~1.5 s of CPU on every xdist worker

    _, series = _series(spectrum)
    frequency, estimate = signal.welch(series, fs=FS, nperseg=1024)
    model = turbulence_psd(frequency, SIGMA, SCALE, MEAN, spectrum)
    # Octave bands from 0.03 Hz (four Welch bins) to 1.5 Hz: the band-averaged estimate is
    # within 25 % of the model's (Welch bias from the Hann window and leakage).
    edges = 0.03 * 2.0 ** np.arange(0, 6)
    for low, high in itertools.pairwise(edges):
        band = (frequency >= low) & (frequency < high)
        ratio = np.mean(estimate[band]) / np.mean(model[band])
        assert ratio == pytest.approx(1.0, abs=0.25), f"{spectrum} {low:.3f}-{high:.3f} Hz"
    # The inertial-range slope tells Dryden (−2) from von Kármán (−5/3).
    high_band = (frequency > 0.3) & (frequency < 1.5)
    fitted = np.polyfit(np.log(frequency[high_band]), np.log(estimate[high_band]), 1)[0]
    assert fitted == pytest.approx(slope, abs=0.12)


def test_time_series_csv_round_trip(tmp_path):
    original = TimeSeries(np.linspace(0.0, 10.0, 11), 7.0 + 0.1 * np.arange(11) ** 1.5)
    path = tmp_path / "wind.csv"
    original.to_csv(path)
    loaded = TimeSeries.from_csv(path)
    np.testing.assert_array_equal(loaded.t, original.t)
    np.testing.assert_array_equal(loaded.speed, original.speed)


def test_time_series_csv_tolerates_comments_and_extra_columns(tmp_path):
    path = tmp_path / "mast.csv"
    path.write_text("# mast 3, 10 m\nspeed, gust_flag, t\n7.0, 0, 0\n\n8.0, 1, 2\n")
    loaded = TimeSeries.from_csv(path)
    assert loaded(1.0) == pytest.approx(7.5)


@pytest.mark.parametrize(("text", "message"), [
    ("", "empty file"),
    ("# only a comment\n", "empty file"),
    ("t,speed\n", "no data rows"),
    ("time,wind\n0,7\n", "missing t, speed"),
    ("t,speed\n0,7\n1,abc\n", r":3: expected numbers"),
    ("t,speed\n0,7\n1\n", r":3: expected numbers"),
    ("t,speed\n0,7\n2,7\n1,7\n", "strictly increasing, sample 2"),
    ("t,speed\n0,7\n1,-3\n", r"speed must be in \[0, 60\], sample 1"),
])
def test_broken_csv_is_refused_clearly(tmp_path, text, message):
    path = tmp_path / "broken.csv"
    path.write_text(text)
    with pytest.raises(ValueError, match=message) as error:
        TimeSeries.from_csv(path)
    assert str(path) in str(error.value)


def test_missing_csv_file():
    with pytest.raises(FileNotFoundError):
        TimeSeries.from_csv(Path("/nonexistent/wind.csv"))


def test_the_wind_node_refuses_what_the_simulator_and_the_controller_would_drop():
    """One wind-speed limit: the model's WIND_RANGE, which the simulator and the controller check
    every wind message against (test_simulator_node sees 61 m/s dropped), bounds the profiles
    and the wind node's parameters too."""
    from kite_ros.model.checks import WIND_RANGE, check_wind
    from kite_ros.nodes import wind as wind_node

    top = WIND_RANGE[1]
    above = math.nextafter(top, math.inf)
    assert wind.MAX_SPEED == top
    check_wind(top)
    with pytest.raises(ValueError, match="wind"):
        check_wind(above)
    assert profile_from_dict({"profile": "constant", "speed": top})(0.0) == top
    for fields in ({"profile": "constant", "speed": above},
                   {"profile": "step", "before": 7.0, "after": above, "t_step": 1.0},
                   {"profile": "sinusoid", "mean": 50.0, "amplitude": 10.5, "period": 10.0},
                   {"profile": "gust", "base": 55.0, "amplitude": 5.5, "t_start": 1.0,
                    "duration": 1.0}):
        with pytest.raises(ValueError, match="must be in"):
            profile_from_dict(fields)
    for name in ("speed", "before", "after", "start", "end", "base", "mean"):
        assert wind_node.PARAMETERS[name].range == WIND_RANGE, name


# One valid set of fields for each profile of wind.PROFILES but csv (whose one field is a path).
VALID_FIELDS = {
    "constant": {"speed": 7},
    "step": {"before": 7, "after": 8, "t_step": 3},
    "ramp": {"start": 7, "end": 8, "t_start": 30, "duration": 5},
    "gust": {"base": 7, "amplitude": 1, "t_start": 1, "duration": 2},
    "eog": {"mean": 7, "magnitude": 1, "t_start": 1, "duration": 10},
    "sinusoid": {"mean": 7, "amplitude": 1, "period": 5, "phase": 1},
    "turbulence": {"mean": 7, "intensity": 1, "length_scale": 100, "duration": 60, "f_max": 2},
}
# Fields that are not a number: the spectrum's name and the seed, an integer.
NOT_FLOATS = {"spectrum", "seed"}


@pytest.mark.parametrize("name", sorted(VALID_FIELDS))
def test_every_numeric_field_is_checked_under_its_name_and_kept_as_a_float(name):
    # Each field's own check, not just some: NaN in any numeric field is refused in a message
    # that starts with that field's name, and integers and numpy scalars are stored as float
    # (what the node's parameter and a YAML file give is an int as often as a float).
    required, optional = wind.profile_fields(name)
    numeric = [f for f in required + optional if f not in NOT_FLOATS]
    assert set(numeric) == set(VALID_FIELDS[name]), "the table above misses a field"
    profile = wind.PROFILES[name](**{k: np.int64(v) for k, v in VALID_FIELDS[name].items()})
    for field_name in numeric:
        value = getattr(profile, field_name)
        assert type(value) is float and value == VALID_FIELDS[name][field_name], field_name
        with pytest.raises(ValueError, match=rf"^{field_name} "):
            wind.PROFILES[name](**{**VALID_FIELDS[name], field_name: math.nan})


def test_anemometer_fields_are_checked_under_their_names_and_kept_as_numbers():
    anemometer = Anemometer(noise_std=np.int64(1), seed=np.int64(3))
    assert type(anemometer.noise_std) is float and anemometer.noise_std == 1.0
    assert type(anemometer.seed) is int and anemometer.seed == 3
    # The seed given is the sequence's seed: the same readings as numpy's generator of it.
    expected = 7.0 + np.random.default_rng(3).standard_normal(4)
    np.testing.assert_array_equal(anemometer.measure(np.full(4, 7.0)), expected)
    for field_name, bad in (("noise_std", math.nan), ("noise_std", 61.0), ("seed", -1)):
        with pytest.raises(ValueError, match=rf"^{field_name} "):
            Anemometer(**{field_name: bad})
