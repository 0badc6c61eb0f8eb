"""Clearing along beams without a return (ductd/slam/dropouts.py)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from ductd.slam.dropouts import no_return_reach_m


def test_a_dropout_between_two_returns_clears_only_to_the_wall() -> None:
    r = np.array([0.20, np.nan, 0.21, 0.22, np.nan, np.nan, 0.30])
    reach = no_return_reach_m(r, np.isfinite(r), 3.0, margin_m=0.05)
    assert reach[1] == pytest.approx(0.15)
    assert reach[4] == pytest.approx(0.17) and reach[5] == pytest.approx(0.17)
    assert reach[[0, 2, 3, 6]] == pytest.approx(r[[0, 2, 3, 6]])


def test_open_space_down_a_duct_clears_the_full_distance() -> None:
    r = np.array([4.0, 5.0] + [np.nan] * 8 + [5.2, 4.1])
    reach = no_return_reach_m(r, np.isfinite(r), 3.0)
    assert (reach[2:10] == 3.0).all()


def test_missing_beams_at_the_scan_ends_are_open() -> None:
    r = np.array([np.nan, 0.3, 0.3, np.nan])
    assert no_return_reach_m(r, np.isfinite(r), 3.0).tolist() == [3.0, 0.3, 0.3, 3.0]


def test_bad_shapes_are_refused() -> None:
    with pytest.raises(ValueError, match="3 ranges but 2 hit flags"):
        no_return_reach_m(np.ones(3), np.ones(2, dtype=bool), 3.0)


@given(st.lists(st.one_of(st.none(), st.floats(0.05, 5.0)), min_size=1, max_size=60))
def test_a_short_run_never_reaches_past_its_neighbours(values: list[float | None]) -> None:
    r = np.array([np.nan if v is None else v for v in values])
    hit = np.isfinite(r)
    reach = no_return_reach_m(r, hit, 3.0, max_run=3, margin_m=0.05)
    assert (reach >= 0.0).all()
    assert np.array_equal(reach[hit], r[hit])
    for i in np.flatnonzero(~hit):
        lo, hi = i, i
        while lo >= 0 and not hit[lo]:
            lo -= 1
        while hi < len(r) and not hit[hi]:
            hi += 1
        if lo >= 0 and hi < len(r) and hi - lo - 1 <= 3:
            assert reach[i] <= min(r[lo], r[hi]) - 0.05 + 1e-12 or reach[i] == 0.0
        else:
            assert reach[i] == 3.0
