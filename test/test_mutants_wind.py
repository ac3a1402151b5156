"""kite_ros.wind against its formulas and its messages, written against mutmut's survivors.

The turbulence as the sum its docstring writes (f_k = k/T, amplitudes √(2 S_u(f_k) Δf), phases
uniform on [0, 2π) from numpy's generator of the seed), the spectra against their formulas
written out, every check of a Turbulence and of a TimeSeries at its bounds with its exact
message, the field metadata the wind node's parameters are made from, and the CSV text.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from kite_ros import wind
from kite_ros.wind import TimeSeries, Turbulence, turbulence_psd


def _raises(message, factory):
    with pytest.raises(ValueError) as caught:
        factory()
    assert str(caught.value) == message


def _sum_of_cosines(mean, intensity, length_scale, spectrum, seed, duration, f_max, t):
    """W0(t) = mean + Σ_k √(2 S_u(f_k) Δf) cos(2π f_k t + φ_k), f_k = k/T, k = 1 … T·f_max."""
    count = round(duration * f_max)
    df = 1.0 / duration
    phases = np.random.default_rng(seed).uniform(0.0, 2.0 * math.pi, count)
    total = np.full(len(t), mean)
    for k in range(1, count + 1):
        f = k * df
        if spectrum == "dryden":
            psd = intensity**2 * 2 * length_scale / math.pi * (2 * math.pi / mean) / (
                1 + (length_scale * 2 * math.pi * f / mean) ** 2)
        else:
            psd = intensity**2 * 2 * length_scale / math.pi * (2 * math.pi / mean) / (
                1 + (1.339 * length_scale * 2 * math.pi * f / mean) ** 2) ** (5 / 6)
        total += math.sqrt(2 * psd * df) * np.cos(2 * math.pi * f * np.asarray(t)
                                                  + phases[k - 1])
    return total


@pytest.mark.parametrize("spectrum", ["dryden", "von_karman"])
def test_turbulence_is_the_sum_of_cosines_its_docstring_writes(spectrum):
    fields = {"mean": 6.5, "intensity": 1.3, "length_scale": 40.0, "spectrum": spectrum,
              "seed": 11, "duration": 20.0, "f_max": 1.5}
    profile = Turbulence(**fields)
    t = np.array([0.0, 0.37, 3.0, 19.99, 20.0, 57.25, -4.5])
    expected = _sum_of_cosines(**fields, t=t)
    np.testing.assert_allclose(profile(t), expected, rtol=0, atol=1e-12)
    assert profile(3.0) == pytest.approx(expected[2], abs=1e-12)
    f = np.arange(1, 31) / 20.0
    a = np.sqrt(2 * turbulence_psd(f, 1.3, 40.0, 6.5, spectrum) / 20.0)
    assert profile.synthesised_std == pytest.approx(math.sqrt(0.5 * np.sum(a**2)), rel=1e-14)


@pytest.mark.parametrize("chunk", [10, 100, Turbulence._CHUNK])
def test_turbulence_evaluates_many_times_in_chunks_as_one_sum(monkeypatch, chunk):
    # _CHUNK bounds times × components at once: 10 is fewer than the 30 components (one time a
    # chunk), 100 three times a chunk; the sum is the same.
    monkeypatch.setattr(Turbulence, "_CHUNK", chunk)
    fields = {"mean": 7.0, "intensity": 1.0, "length_scale": 100.0, "spectrum": "dryden",
              "seed": 2, "duration": 20.0, "f_max": 1.5}
    times = np.linspace(0.0, 45.0, 14).reshape(2, 7)
    values = Turbulence(**fields)(times)
    assert values.shape == (2, 7)
    np.testing.assert_allclose(values.reshape(-1), _sum_of_cosines(**fields, t=times.reshape(-1)),
                               rtol=0, atol=1e-12)


def test_turbulence_arrays_cannot_be_changed():
    profile = Turbulence(mean=7.0, intensity=1.0, length_scale=100.0, duration=10.0, f_max=1.0)
    for name in ("_frequencies", "_amplitudes", "_phases"):
        assert getattr(profile, name).flags.writeable is False, name
    np.testing.assert_allclose(profile._frequencies, 2 * math.pi * np.arange(1, 11) / 10.0,
                               rtol=1e-15, atol=0)


@pytest.mark.parametrize("spectrum", ["dryden", "von_karman"])
def test_the_spectra_are_their_formulas(spectrum):
    f = np.array([0.0, 0.01, 0.2, 3.0])
    sigma, length, mean = 1.7, 80.0, 9.0
    omega = 2 * math.pi * f / mean
    a = 1.0 if spectrum == "dryden" else 1.339
    power = 1.0 if spectrum == "dryden" else 5.0 / 6.0
    expected = sigma**2 * 2 * length / math.pi * (2 * math.pi / mean) / (
        1 + (a * length * omega) ** 2) ** power
    np.testing.assert_allclose(turbulence_psd(f, sigma, length, mean, spectrum), expected,
                               rtol=1e-14, atol=0)
    _raises("spectrum must be one of dryden, von_karman, got 'kolmogorov'",
            lambda: turbulence_psd(f, sigma, length, mean, "kolmogorov"))


TURBULENCE = {"mean": 7.0, "intensity": 1.0, "length_scale": 50.0, "duration": 10.0,
              "f_max": 1.0}


@pytest.mark.parametrize(("change", "message"), [
    ({"mean": 0.0}, "mean must be in (0, 60], got 0"),
    ({"mean": 60.5}, "mean must be in (0, 60], got 60.5"),
    ({"intensity": -0.5}, "intensity must be in [0, 60], got -0.5"),
    ({"intensity": 61.0}, "intensity must be in [0, 60], got 61"),
    ({"length_scale": 0.0}, "length_scale must be in (0, 100000], got 0"),
    ({"length_scale": 100000.5}, "length_scale must be in (0, 100000], got 100000"),
    ({"spectrum": "Dryden"}, "spectrum must be one of dryden, von_karman, got 'Dryden'"),
    ({"seed": -1}, "seed must be in [0, 9223372036854775807], got -1"),
    ({"seed": 2**63}, "seed must be in [0, 9223372036854775807], got 9223372036854775808"),
    ({"seed": True}, "seed must be an integer, got True"),
    ({"duration": 0.999}, "duration must be in [1, 1e+06], got 0.999"),
    ({"duration": 1.0e6 + 1.0}, "duration must be in [1, 1e+06], got 1e+06"),
    ({"f_max": 0.0}, "f_max must be in (0, 1000], got 0"),
    ({"f_max": 1000.5}, "f_max must be in (0, 1000], got 1000.5"),
    ({"duration": 1.0, "f_max": 0.49}, "duration · f_max must give 1..1000000 frequency "
     "components, got 0 (duration=1 s, f_max=0.49 Hz)"),
    ({"duration": 1.0e6, "f_max": 1.0000006}, "duration · f_max must give 1..1000000 frequency "
     "components, got 1000001 (duration=1e+06 s, f_max=1 Hz)"),
])
def test_a_turbulence_field_out_of_range_is_refused_with_its_bounds(change, message):
    _raises(message, lambda: Turbulence(**{**TURBULENCE, **change}))


@pytest.mark.parametrize("change", [
    {"mean": 60.0}, {"intensity": 0.0}, {"intensity": 60.0}, {"length_scale": 1.0e5},
    {"seed": 2**63 - 1}, {"duration": 1.0, "f_max": 1.0}, {"f_max": 1000.0, "duration": 1.0},
    {"duration": 2.0, "f_max": 0.5}, {"spectrum": "von_karman"},
])
def test_a_turbulence_field_on_its_bound_is_taken(change):
    profile = Turbulence(**{**TURBULENCE, **change})
    for name, value in change.items():
        assert getattr(profile, name) == value
    assert profile._frequencies.size == round(profile.duration * profile.f_max)


def test_a_turbulence_of_a_million_components_is_taken():
    profile = Turbulence(mean=7.0, intensity=1.0, length_scale=50.0, duration=1.0e6, f_max=1.0)
    assert profile._amplitudes.size == Turbulence.MAX_COMPONENTS == 1_000_000


@pytest.mark.parametrize(("t", "speed", "message"), [
    ([], [], "t must hold at least one sample"),
    ([0.0, 1.0], [7.0], "speed must have as many samples as t (2), got 1"),
    ([0.0, 1.0], [7.0, 7.0, 7.0], "speed must have as many samples as t (2), got 3"),
    ([0.0, math.nan, 2.0], [7.0] * 3, "t must be finite, sample 1 is nan"),
    ([0.0, 1.0, 2.0], [7.0, 7.0, -math.inf], "speed must be finite, sample 2 is -inf"),
    ([0.0, 2.0, 1.0, 0.5], [7.0] * 4, "t must be strictly increasing, sample 2 (1 s) follows 2 s"),
    ([0.0, 1.0, 1.0], [7.0] * 3, "t must be strictly increasing, sample 2 (1 s) follows 1 s"),
    ([0.0, 1.0, 2.0], [7.0, -0.5, 70.0], "speed must be in [0, 60], sample 1 is -0.5"),
    ([0.0, 1.0, 2.0], [7.0, 60.0, 60.25], "speed must be in [0, 60], sample 2 is 60.25"),
])
def test_a_time_series_is_refused_at_its_first_bad_sample(t, speed, message):
    _raises(message, lambda: TimeSeries(t, speed))


def test_a_time_series_takes_its_bounds_one_sample_and_any_shape_and_keeps_it_read_only():
    series = TimeSeries([[0.0, 1.0], [2.0, 3.0]], np.array([[0.0, 60.0], [30.0, 1.0]]))
    np.testing.assert_array_equal(series.t, [0.0, 1.0, 2.0, 3.0])
    np.testing.assert_array_equal(series.speed, [0.0, 60.0, 30.0, 1.0])
    assert series.t.dtype == series.speed.dtype == np.float64
    assert series.t.flags.writeable is False and series.speed.flags.writeable is False
    assert series(0.5) == 30.0
    one = TimeSeries([5], [7])
    assert (one(0.0), one(5.0), one(9.0)) == (7.0, 7.0, 7.0)
    given = np.array([0.0, 1.0])
    TimeSeries(given, given)
    assert given.flags.writeable  # the caller's array is copied, not frozen


def test_a_time_series_csv_is_its_header_and_each_samples_repr(tmp_path):
    path = tmp_path / "wind.csv"
    TimeSeries([0.0, 0.1, 2.0], [7.0, 7.25, 1.0 / 3.0]).to_csv(path)
    assert path.read_bytes() == b"t,speed\r\n0.0,7.0\r\n0.1,7.25\r\n2.0,0.3333333333333333\r\n"


def test_field_metadata_is_description_unit_and_range():
    metadata = {f.name: dict(f.metadata) for f in dataclasses.fields(wind.Sinusoid)}
    assert metadata["mean"] == {"description": "mean speed", "unit": "m/s", "range": (0.0, 60.0)}
    assert metadata["phase"] == {"description": "phase at t = 0", "unit": "rad",
                                 "range": (-2 * math.pi, 2 * math.pi)}
    spectrum = next(f for f in dataclasses.fields(Turbulence) if f.name == "spectrum")
    assert dict(spectrum.metadata) == {"description": "dryden | von_karman", "unit": "",
                                       "range": None}
    assert wind.CSV_PATH_METADATA == {"description": "file with columns t [s], speed [m/s]",
                                      "unit": "", "range": None}


def test_the_metadata_helper_and_the_spectrums_default():
    # _meta runs at import, before a mutant is switched on: only a call here tests it.
    assert wind._meta("d") == {"description": "d", "unit": "", "range": None}
    f = np.array([0.0, 0.3])
    np.testing.assert_array_equal(turbulence_psd(f, 1.0, 50.0, 7.0),
                                  turbulence_psd(f, 1.0, 50.0, 7.0, "dryden"))


def test_a_numpy_integer_seed_is_kept_as_an_int():
    turbulence = Turbulence(mean=7.0, intensity=0.1, length_scale=50.0, seed=np.int64(3),
                            duration=10.0)
    assert type(turbulence.seed) is int and turbulence.seed == 3
    sensor = wind.Anemometer(0.1, np.int64(4))
    assert type(sensor.seed) is int and sensor.seed == 4


def test_integer_samples_become_floats():
    series = TimeSeries(np.array([0, 1, 2]), np.array([7, 8, 9]))
    assert series.t.dtype == np.float64 and series.speed.dtype == np.float64
    listed = TimeSeries([0, 1], [7, 8])
    assert listed.t.dtype == np.float64 and listed.speed.dtype == np.float64


def test_blank_field_rows_and_indented_comments_are_skipped(tmp_path):
    path = tmp_path / "wind.csv"
    path.write_text("   # a comment after spaces\nt,speed\n , \n0.0,7.0\n  # more\n1.0,8.0\n")
    series = TimeSeries.from_csv(path)
    np.testing.assert_array_equal(series.t, [0.0, 1.0])
    np.testing.assert_array_equal(series.speed, [7.0, 8.0])


def test_integer_times_give_float_winds():
    # Times as integers (a list or an int64 array) are times in s like any other: the winds
    # are the profile's floats, not truncated to the times' integer type.
    for profile, expected in ((wind.Constant(7.5), [7.5, 7.5, 7.5]),
                              (wind.Step(3.5, 7.25, 1.0), [3.5, 7.25, 7.25]),
                              (wind.Ramp(6.0, 7.0, 0.0, 4.0), [6.0, 6.25, 6.5])):
        for times in ([0, 1, 2], np.arange(3)):
            got = profile(times)
            assert got.dtype == np.float64 and got.tolist() == expected


def test_a_float_time_runs_the_piecewise_linear_profiles_on_floats(monkeypatch):
    # One time as a float (the simulator's step): Constant, Step and Ramp run their formula on
    # the float functions (no numpy 0-d arrays), and give the float the array path gives.
    used = []

    def recorded(name, function):
        return lambda *arguments: used.append(name) or function(*arguments)

    floats = wind._FLOAT
    monkeypatch.setattr(wind, "_FLOAT", type(floats)(
        **{name: recorded(name, function) for name, function in vars(floats).items()}))
    for profile, t, names in ((wind.Constant(7.5), 3.0, ["full_like"]),
                              (wind.Step(3.5, 7.25, 1.0), 0.5, ["where"]),
                              (wind.Ramp(6.0, 7.0, 0.0, 4.0), 1.0, ["maximum", "minimum"])):
        used.clear()
        value = profile(t)
        assert type(value) is float and value == profile(np.array([t]))[0]
        assert used == names


def test_speeds_times_and_durations_are_taken_to_their_bounds_and_refused_past_them():
    # A speed from 0 (below 1 m/s too), a time up to MAX_TIME = 1e6 s and a duration up to it;
    # past MAX_TIME each is refused by name, its range and the value.
    assert wind.Constant(0.5).speed == 0.5 and wind.Constant(0.0).speed == 0.0
    assert wind.Step(1.0, 2.0, 1e6).t_step == 1e6
    assert wind.Ramp(6.0, 7.0, 0.0, 1e6).duration == 1e6
    _raises("t_step must be in [0, 1e+06], got 2e+06", lambda: wind.Step(1.0, 2.0, 2e6))
    _raises("duration must be in (0, 1e+06], got 2e+06", lambda: wind.Ramp(6.0, 7.0, 0.0, 2e6))


def test_the_one_minus_cosine_gust_ends_after_its_duration():
    # base 7 m/s, +2 m/s from t = 1 s for 2 s: the peak at 2 s, the base again from 3 s on
    # (at t = 4 s the phase is 1.5, where 1 − cos would be at its peak once more).
    gust = wind.OneMinusCosineGust(7.0, 2.0, 1.0, 2.0)
    assert gust(np.array([0.5, 1.0, 2.0, 3.0, 4.0])).tolist() == [7.0, 7.0, 9.0, 7.0, 7.0]


def test_the_eog_magnitude_keeps_the_dip_and_the_peak_valid_speeds():
    # magnitude in [0, min(mean / 0.2681, (60 − mean) / 0.74)]: the dip bounds it at a mean of
    # 7 m/s (26.11 m/s), the peak at 50 m/s (13.51 m/s).
    eog = wind.ExtremeOperatingGust
    assert [eog(7.0, m, 0.0).magnitude for m in (0.0, 0.5, 26.1)] == [0.0, 0.5, 26.1]
    assert eog(50.0, 13.5, 0.0).magnitude == 13.5
    _raises("magnitude must be in [0, 26.1097], got 26.2", lambda: eog(7.0, 26.2, 0.0))
    _raises("magnitude must be in [0, 26.1097], got -0.1", lambda: eog(7.0, -0.1, 0.0))
    _raises("magnitude must be in [0, 13.5135], got 13.6", lambda: eog(50.0, 13.6, 0.0))


def test_the_sinusoids_amplitude_and_phase_are_taken_to_their_bounds():
    # amplitude from 0 (below 1 m/s too); phase in [−2π, 2π], its ends included.
    assert wind.Sinusoid(7.0, 0.5, 2.0).amplitude == 0.5
    assert [wind.Sinusoid(7.0, 0.5, 2.0, phase).phase
            for phase in (-2.0 * math.pi, -1.0, 2.0 * math.pi)] == [-2.0 * math.pi, -1.0,
                                                                   2.0 * math.pi]
    for phase, shown in ((2.0 * math.pi + 0.01, "6.29319"), (-2.0 * math.pi - 0.01, "-6.29319")):
        _raises(f"phase must be in [-6.28319, 6.28319], got {shown}",
                lambda phase=phase: wind.Sinusoid(7.0, 0.5, 2.0, phase))


def test_profile_messages_list_the_names_comma_separated():
    _raises("profile must be one of constant, step, ramp, gust, eog, sinusoid, turbulence, csv, "
            "got 'nope'", lambda: wind.profile_fields("nope"))
    _raises("unknown key(s) for the 'step' wind profile: aa, zz (it takes before, after, t_step)",
            lambda: wind.profile_from_dict({"profile": "step", "before": 1.0, "after": 2.0,
                                            "t_step": 1.0, "zz": 1, "aa": 2}))


def test_the_anemometer_takes_any_int64_seed_and_reads_a_float_as_a_float():
    assert wind.Anemometer(0.1, 2**63 - 1).seed == 2**63 - 1
    assert wind.Anemometer(0.1, 1000).seed == 1000
    _raises(f"seed must be in [0, {2**63 - 1}], got {2**63}", lambda: wind.Anemometer(0.1, 2**63))
    reading = wind.Anemometer(0.1, 3).measure(7.0)
    assert type(reading) is float and abs(reading - 7.0) < 1.0
