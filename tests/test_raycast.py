"""Vectorised ray casting against a brute-force shapely reference."""

from __future__ import annotations

import math

import numpy as np
import pytest
import shapely
from hypothesis import assume, example, given, settings
from hypothesis import strategies as st

from drivers.sim import raycast
from drivers.sim.geometry import SegmentIndex
from drivers.sim.raycast import cast_rays, point_segment_distances, segments_near

TOLERANCE_M = 1e-5


def reference_range(
    origin: tuple[float, float],
    angle_rad: float,
    segments: np.ndarray,
    max_range_m: float,
    grow_m: float = 0.0,
) -> float:
    """One ray, one segment at a time, with shapely; segments lengthened by ``grow_m`` at
    both ends (negative: shortened), which brackets the answer in grazing cases."""
    ox, oy = origin
    far = (ox + max_range_m * math.cos(angle_rad), oy + max_range_m * math.sin(angle_rad))
    ray = shapely.LineString([origin, far])
    best = math.inf
    for x0, y0, x1, y1 in segments:
        length = math.hypot(x1 - x0, y1 - y0)
        ux, uy = (x1 - x0) / length, (y1 - y0) / length
        segment = shapely.LineString(
            [(x0 - grow_m * ux, y0 - grow_m * uy), (x1 + grow_m * ux, y1 + grow_m * uy)]
        )
        hit = ray.intersection(segment)
        if not hit.is_empty:
            best = min(best, shapely.Point(origin).distance(hit))
    return best


def test_a_wall_ahead() -> None:
    wall = np.array([[1.0, -1.0, 1.0, 1.0]])
    angles = np.array([0.0, math.pi / 4, math.pi, math.pi / 2, -math.pi / 4 - 0.01])
    ranges = cast_rays((0.0, 0.0), angles, wall, 5.0)
    assert ranges.dtype == np.float64
    assert ranges[0] == pytest.approx(1.0)
    assert ranges[1] == pytest.approx(math.sqrt(2.0))
    assert math.isinf(ranges[2])  # behind
    assert math.isinf(ranges[3])  # parallel
    assert math.isinf(ranges[4])  # passes below the segment's end


def test_the_nearest_segment_wins_and_max_range_cuts() -> None:
    walls = np.array([[3.0, -1.0, 3.0, 1.0], [2.0, -1.0, 2.0, 1.0]])
    assert cast_rays((0.0, 0.0), [0.0], walls, 5.0)[0] == pytest.approx(2.0)
    assert math.isinf(cast_rays((0.0, 0.0), [0.0], walls, 1.5)[0])
    assert cast_rays((0.5, 0.0), [0.0], walls, 1.5)[0] == pytest.approx(1.5)


def test_no_segments_or_no_beams() -> None:
    assert np.isinf(cast_rays((0.0, 0.0), [0.0, 1.0], np.zeros((0, 4)), 5.0)).all()
    assert cast_rays((0.0, 0.0), np.zeros(0), np.array([[1.0, -1.0, 1.0, 1.0]]), 5.0).size == 0


def test_a_full_scan_in_a_square_room() -> None:
    room = np.array(
        [[-1, -1, 1, -1], [1, -1, 1, 1], [1, 1, -1, 1], [-1, 1, -1, -1]], dtype=np.float64
    )
    angles = np.linspace(-2.0, 2.0, 682)
    ranges = cast_rays((0.0, 0.0), angles, room, 5.6)
    expected = 1.0 / np.maximum(np.abs(np.cos(angles)), np.abs(np.sin(angles)))
    np.testing.assert_allclose(ranges, expected, atol=TOLERANCE_M)


coordinate = st.floats(-5.0, 5.0, allow_nan=False)
segment = st.tuples(coordinate, coordinate, coordinate, coordinate).filter(
    lambda s: math.hypot(s[2] - s[0], s[3] - s[1]) > 0.05
)


@settings(max_examples=150, deadline=None)
@given(
    origin=st.tuples(st.floats(-2.0, 2.0), st.floats(-2.0, 2.0)),
    angles=st.lists(st.floats(-math.pi, math.pi), min_size=1, max_size=25),
    segments=st.lists(segment, min_size=1, max_size=12),
    max_range_m=st.floats(0.5, 10.0),
)
def test_matches_a_brute_force_reference(
    origin: tuple[float, float],
    angles: list[float],
    segments: list[tuple[float, float, float, float]],
    max_range_m: float,
) -> None:
    segs = np.array(segments, dtype=np.float64)
    clearance_m = point_segment_distances(np.array([origin[0]]), np.array([origin[1]]), segs)
    assume(clearance_m.min() > 1e-3)  # a scanner is never inside a wall
    for angle in angles:  # keep away from grazing, nearly parallel rays
        ex, ey = segs[:, 2] - segs[:, 0], segs[:, 3] - segs[:, 1]
        sines = np.abs(math.cos(angle) * ey - math.sin(angle) * ex) / np.hypot(ex, ey)
        assume(sines.min() > 0.01)
    ranges = cast_rays(origin, angles, segs, max_range_m)
    for angle, got in zip(angles, ranges, strict=True):
        near = reference_range(origin, angle, segs, max_range_m + TOLERANCE_M, TOLERANCE_M)
        far = reference_range(origin, angle, segs, max_range_m - TOLERANCE_M, -TOLERANCE_M)
        assert near - TOLERANCE_M <= got, (angle, got, near, far)
        assert got <= far + TOLERANCE_M, (angle, got, near, far)


def test_nearest_segments_first_gives_the_ranges_of_every_pair_tried(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """Hundreds of segments (a large network's, around a scanner in a duct): the two
    passes (``NEAREST_FIRST``) give exactly what trying every beam at every one gives."""
    rng = np.random.default_rng(5)
    duct = np.array([[-3.0, -0.2, 3.0, -0.2], [-3.0, 0.2, 3.0, 0.2], [3.0, -0.2, 3.0, 0.2]])
    starts = rng.uniform(-8.0, 8.0, (300, 2))
    ends = starts + rng.uniform(-1.5, 1.5, (300, 2))
    beyond = np.hstack([starts, ends])
    beyond = beyond[np.minimum(np.abs(beyond[:, 1]), np.abs(beyond[:, 3])) > 0.5]
    segs = np.vstack([duct, beyond])
    angles = np.linspace(-2.0944, 2.0944, 682)
    for origin, yaw, max_range_m in [((0.0, 0.0), 0.0, 5.6), ((1.0, 0.1), 2.5, 8.0)]:
        fast = cast_rays(origin, angles + yaw, segs, max_range_m)
        monkeypatch.setattr(raycast, "NEAREST_FIRST", 10**6)
        every = cast_rays(origin, angles + yaw, segs, max_range_m)
        monkeypatch.undo()
        assert np.array_equal(fast, every)
        assert np.isfinite(fast).mean() > 0.5  # the duct's walls stop most beams
        assert (fast > 1.0).any()  # and some, out of the duct, went on to farther ones


@settings(max_examples=50, deadline=None)
@given(
    segments=st.lists(segment, min_size=1, max_size=40),
    centre=st.tuples(st.floats(-5.0, 5.0), st.floats(-5.0, 5.0)),
    radius_m=st.floats(0.01, 4.0),
)
# a distance that rounds down onto the radius: the segment's box misses the query's by 3e-21
@example(segments=[(0.0, -3.2399368022057636e-21, 0.0, -1.0)], centre=(0.0, 1.0), radius_m=1.0)
def test_the_index_keeps_every_segment_within_the_radius(
    segments: list[tuple[float, float, float, float]],
    centre: tuple[float, float],
    radius_m: float,
) -> None:
    segs = np.array(segments, dtype=np.float64)
    near = segments_near(segs, SegmentIndex(segs, cell_m=1.0), centre, radius_m)
    distances = point_segment_distances(np.array([centre[0]]), np.array([centre[1]]), segs)[0]
    within = {tuple(row) for row in segs[distances <= radius_m]}
    assert within <= {tuple(row) for row in near}


def test_point_segment_distances() -> None:
    segs = np.array([[0.0, 0.0, 2.0, 0.0], [5.0, 5.0, 5.0, 5.0]])
    distances = point_segment_distances(np.array([1.0, 3.0]), np.array([1.0, 0.0]), segs)
    np.testing.assert_allclose(distances[:, 0], [1.0, 1.0])
    np.testing.assert_allclose(distances[:, 1], [math.hypot(4, 4), math.hypot(2, 5)])
