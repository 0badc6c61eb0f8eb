"""The costmap's shortcuts for points far from everything: they leave out only what
provably comes out at the cap, so the clearances are those of the plain computation."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from ductd.nav.costmap import HazardLayer, maybe_within


def _min_distance(query: np.ndarray, points: np.ndarray) -> np.ndarray:
    d = np.hypot(query[:, None, 0] - points[None, :, 0], query[:, None, 1] - points[None, :, 1])
    return np.asarray(d.min(axis=1))


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 10_000), reach_m=st.floats(0.02, 0.5), spread_m=st.floats(0.1, 5.0))
def test_maybe_within_never_leaves_out_a_point_within_reach(
    seed: int, reach_m: float, spread_m: float
) -> None:
    rng = np.random.default_rng(seed)
    points = rng.uniform(-spread_m, spread_m, (int(rng.integers(1, 60)), 2))
    query = rng.uniform(-1.5 * spread_m, 1.5 * spread_m, (400, 2))
    # some queries right at the reach, where rounding could decide
    near = points[rng.integers(0, len(points), 40)]
    angle = rng.uniform(0.0, 2 * np.pi, 40)
    query[:40] = near + reach_m * np.column_stack([np.cos(angle), np.sin(angle)])
    kept = maybe_within(query, points, reach_m)
    assert kept[_min_distance(query, points) <= reach_m].all()
    # and where its grid is not too fine for the box (then it keeps everything), it
    # leaves out most of what is far: the shortcut is worth having
    far = _min_distance(query, points) > 2.0 * reach_m
    cells_across = 3.0 * spread_m / (reach_m / 8.0) + 30.0
    if far.sum() > 50 and cells_across**2 < 0.9 * (1 << 20):
        assert (~kept[far]).mean() > 0.5


def test_maybe_within_keeps_points_that_are_not_finite() -> None:
    query = np.array([[np.nan, 0.0], [10.0, 10.0], [0.0, np.inf]])
    kept = maybe_within(query, np.zeros((1, 2)), 0.1)
    assert kept.tolist() == [True, False, True]
    assert not maybe_within(query[1:2], np.zeros((0, 2)), 0.1).any()


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 10_000), cap_m=st.floats(0.05, 0.4), big=st.booleans())
def test_capped_hazard_distance_is_the_capped_plain_distance(
    seed: int, cap_m: float, big: bool
) -> None:
    rng = np.random.default_rng(seed)
    layer = HazardLayer()
    for _ in range(int(rng.integers(1, 8))):
        layer.mark(
            str(rng.choice(["hole", "bar", "bump"])),
            rng.uniform(-2.0, 2.0, 2),
            float(rng.uniform(0.02, 0.2)),
        )
    n = 5000 if big else 300  # the large query takes the far-point test too
    query = rng.uniform(-3.0, 3.0, (n, 2))
    query[:3] = [np.nan, 0.0]
    expected = np.minimum(layer.distance_m(query), cap_m)
    got = layer.capped_distance_m(query, cap_m)
    np.testing.assert_array_equal(got, expected)
