"""The check shared by the batch-law tests: a stacked table lookup is each table's own."""

from __future__ import annotations

import numpy as np

from kite_ros.control.schedule import Scheduled


def assert_stacked_lookup_is_each_tables(tables, readings, columns):
    """``tables.at(readings, columns)`` against each table group's own lookup, bit for bit.

    The kites whose reading is NaN are left out of the comparison (they get no row, and
    ``valid`` says so). Returns what the stacked lookup gave and ``valid``.
    """
    got, valid = tables.at(readings, columns)
    assert np.array_equal(valid, np.isfinite(readings))
    for table, members in tables.groups:
        answering = members[np.isfinite(readings[members])]
        if not answering.size:
            continue
        want = Scheduled.of(*table.at(readings[answering]))
        for field in ("point", "rate", "extra"):
            assert np.array_equal(getattr(got, field)[:, answering], getattr(want, field))
        for field in ("delta_saturated", "r_saturated", "off_table", "top"):
            assert np.array_equal(getattr(got, field)[answering], getattr(want, field))
    return got, valid
