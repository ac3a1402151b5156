"""kite_ros.lockstep.TickSamples: the stamp-ordered buffer of samples waiting for their tick."""

from __future__ import annotations

import pytest

from kite_ros.lockstep import TickSamples

MS = 1_000_000


def test_empty_buffer_has_no_sample_for_any_tick():
    samples: TickSamples[float] = TickSamples(10)
    assert len(samples) == 0
    assert samples.for_tick(100 * MS) is None
    assert samples.for_tick(100 * MS, 50 * MS) is None
    assert not samples.has_newer(0)
    assert samples.release_before(100 * MS) == 0


def test_the_tick_gets_the_newest_sample_at_or_before_it_even_with_later_ones_held():
    samples: TickSamples[float] = TickSamples(10)
    for stamp, value in ((150, 7.5), (50, 7.0), (100, 7.25), (200, 7.75)):  # out of order
        assert samples.add(stamp * MS, value)
    assert samples.stamps == (50 * MS, 100 * MS, 150 * MS, 200 * MS)
    assert samples.for_tick(100 * MS) == (100 * MS, 7.25)  # stamped at the tick
    assert samples.for_tick(120 * MS) == (100 * MS, 7.25)  # the newest before it
    assert samples.for_tick(10_000 * MS) == (200 * MS, 7.75)
    assert samples.for_tick(49 * MS) is None  # only newer ones
    assert samples.has_newer(49 * MS) and samples.has_newer(150 * MS)
    assert not samples.has_newer(200 * MS)


def test_with_a_period_the_sample_must_be_stamped_after_the_tick_minus_it():
    samples: TickSamples[str] = TickSamples(10)
    samples.add(100 * MS, "a")
    assert samples.for_tick(100 * MS, 50 * MS) == (100 * MS, "a")
    assert samples.for_tick(149 * MS, 50 * MS) == (100 * MS, "a")
    assert samples.for_tick(150 * MS, 50 * MS) is None  # exactly one period old: too old
    assert samples.for_tick(150 * MS, 0) == (100 * MS, "a")  # 0: however old
    assert samples.for_tick(150 * MS, -1) == (100 * MS, "a")


def test_a_duplicate_stamp_is_ignored_and_keeps_the_first_value():
    samples: TickSamples[float] = TickSamples(10)
    assert samples.add(100 * MS, 7.0)
    assert not samples.add(100 * MS, 9.0)
    assert len(samples) == 1
    assert samples.for_tick(100 * MS) == (100 * MS, 7.0)


def test_past_capacity_the_oldest_is_dropped_and_counted():
    samples: TickSamples[int] = TickSamples(3)
    for stamp in (1, 2, 3):
        assert samples.add(stamp, stamp)
    assert samples.overflowed == 0
    assert samples.add(4, 4)  # kept; the oldest goes
    assert samples.overflowed == 1
    assert samples.stamps == (2, 3, 4)
    assert samples.for_tick(1) is None
    assert samples.add(0, 0)  # older than all: kept, and the oldest (itself) dropped
    assert samples.overflowed == 2
    assert samples.stamps == (2, 3, 4)


def test_release_before_drops_the_older_samples_only():
    samples: TickSamples[int] = TickSamples(10)
    for stamp in (10, 20, 30, 40):
        samples.add(stamp, stamp)
    assert samples.release_before(30) == 2
    assert samples.stamps == (30, 40)
    assert samples.for_tick(35) == (30, 30)  # the released-at sample still serves its tick
    assert samples.release_before(30) == 0
    assert samples.release_before(1000) == 2
    assert len(samples) == 0
    assert samples.add(20, 20)  # a stamp released before is not a duplicate any more


def test_capacity_must_be_positive():
    with pytest.raises(ValueError, match="capacity"):
        TickSamples(0)
