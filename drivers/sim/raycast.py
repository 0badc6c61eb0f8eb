"""Planar ray casting against line segments, every beam against every segment at once.

A ray starts at ``origin`` and runs along the unit vector ``d = (cos a, sin a)``; a
segment runs from ``p`` to ``p + e``. They meet where ``origin + t d = p + u e`` with
``t >= 0`` (in front of the origin) and ``0 <= u <= 1`` (on the segment). With
``w = p - origin`` and the 2D cross product ``cross(a, b) = a.x b.y - a.y b.x``:

    t = cross(w, e) / cross(d, e)        u = cross(w, d) / cross(d, e)

The range of a beam is the smallest such ``t`` over all segments. Both are computed for
a (beams x segments) grid by broadcasting: no Python loop over beams or segments.

Nearest segments first: no hit on a segment is nearer than the segment's distance from
the origin, so the beams are cast at the ``NEAREST_FIRST`` nearest segments, and only
the beams that went farther than the next segment's distance are cast again at the
segments nearer than their range. Inside a duct the walls around the robot stop almost
every beam, and the many segments of the ducts beyond them (a few hundred in a large
network) are tried by the few beams along the duct only. The result is the same: each
beam's range is the minimum over every segment that could be nearer.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]
IndexArray = npt.NDArray[np.intp]


class SpatialIndex(Protocol):
    """What ray casting needs from a segment index (``geometry.SegmentIndex``)."""

    def query(self, xmin: float, ymin: float, xmax: float, ymax: float) -> IndexArray: ...


#: Pairs (beams x segments) evaluated per block. Temporaries of a block stay below the
#: allocator's mmap threshold (~128 KB), which makes a large speed difference.
_PAIRS_PER_BLOCK = 16384
#: Segments the first pass casts every beam at (the nearest to the origin).
NEAREST_FIRST = 16
#: Slack (m) comparing a float32 hit distance with a float64 segment distance.
_DISTANCE_SLACK_M = 1e-4


def cast_rays(
    origin_xy: tuple[float, float] | npt.ArrayLike,
    angles_rad: npt.ArrayLike,
    segments: npt.ArrayLike,
    max_range_m: float,
) -> FloatArray:
    """Distance along each ray (world-frame angles) to the nearest segment (K, 4).

    Returns float64 ranges, ``inf`` where no segment lies within ``max_range_m``.
    A ray parallel to a segment does not hit it. The intersection is computed in float32
    relative to the origin (errors ~1 µm at a few metres), which halves the memory traffic.
    """
    ox, oy = (float(v) for v in np.asarray(origin_xy, dtype=np.float64).reshape(-1)[:2])
    angles = np.asarray(angles_rad, dtype=np.float64).reshape(-1)
    segs = np.asarray(segments, dtype=np.float64).reshape(-1, 4)
    ranges = np.full(angles.shape, np.inf)
    if segs.shape[0] == 0 or angles.size == 0:
        return ranges
    if segs.shape[0] > NEAREST_FIRST:
        near_m = point_segment_distances(np.array([ox]), np.array([oy]), segs)[0]
        order = np.argsort(near_m, kind="stable")
        order = order[near_m[order] <= max_range_m + _DISTANCE_SLACK_M]  # none beyond range
        segs, near_m = segs[order], near_m[order]
    if segs.shape[0] <= NEAREST_FIRST:
        ranges = _cast(ox, oy, angles, segs)
    else:
        ranges = _cast(ox, oy, angles, segs[:NEAREST_FIRST])
        rest, rest_m = segs[NEAREST_FIRST:], near_m[NEAREST_FIRST:]
        beyond = np.flatnonzero(ranges >= rest_m[0] - _DISTANCE_SLACK_M)
        if beyond.size:
            reach = min(float(ranges[beyond].max()), max_range_m) + _DISTANCE_SLACK_M
            rest = rest[rest_m <= reach]
            ranges[beyond] = np.minimum(ranges[beyond], _cast(ox, oy, angles[beyond], rest))
    ranges[ranges > max_range_m] = np.inf
    return ranges


def _cast(ox: float, oy: float, angles: FloatArray, segs: FloatArray) -> FloatArray:
    """Nearest hit per beam (inf without one) over ``segs`` (K, 4), every pair tried."""
    ranges = np.full(angles.shape, np.inf)
    if segs.shape[0] == 0 or angles.size == 0:
        return ranges
    # Segments as columns (K, 1), relative to the origin; beams as rows (B,).
    wx = _column(segs[:, 0] - ox)
    wy = _column(segs[:, 1] - oy)
    ex = _column(segs[:, 2] - segs[:, 0])
    ey = _column(segs[:, 3] - segs[:, 1])
    w_cross_e = wx * ey - wy * ex  # (K, 1): the same for every beam
    dx = np.cos(angles).astype(np.float32)
    dy = np.sin(angles).astype(np.float32)

    beams_per_block = max(1, _PAIRS_PER_BLOCK // segs.shape[0])
    for first in range(0, angles.size, beams_per_block):
        block = slice(first, first + beams_per_block)
        ranges[block] = _nearest_hits(wx, wy, ex, ey, w_cross_e, dx[block], dy[block])
    return ranges


def _column(values: FloatArray) -> npt.NDArray[np.float32]:
    return values.astype(np.float32)[:, None]


def _nearest_hits(
    wx: npt.NDArray[np.float32],
    wy: npt.NDArray[np.float32],
    ex: npt.NDArray[np.float32],
    ey: npt.NDArray[np.float32],
    w_cross_e: npt.NDArray[np.float32],
    dx: npt.NDArray[np.float32],
    dy: npt.NDArray[np.float32],
) -> npt.NDArray[np.float32]:
    """Smallest hit distance per beam over all segments (K, 1) for beams (B,)."""
    denom = dx * ey  # cross(d, e), (K, B)
    denom -= dy * ex
    with np.errstate(divide="ignore", invalid="ignore"):
        t = w_cross_e / denom  # distance along the beam
        u = wx * dy  # position along the segment, 0..1 on it
        u -= wy * dx
        u /= denom
    # NaN (parallel, degenerate) fails every comparison, so it never counts as a hit.
    hit = t >= 0.0
    hit &= u >= 0.0
    hit &= u <= 1.0
    return np.min(t, axis=0, initial=np.inf, where=hit)


#: ``segments_near``'s margin beyond the radius (m): far above rounding, far below a wall.
NEAR_PAD_M = 1e-9


def segments_near(
    segments: FloatArray,
    index: SpatialIndex,
    origin_xy: tuple[float, float],
    radius_m: float,
) -> FloatArray:
    """The rows of ``segments`` that may lie within ``radius_m`` of ``origin_xy``.

    The box is ``NEAR_PAD_M`` wider than the radius: a distance computed in floating
    point can round down onto the radius for a segment whose box misses it by 1e-21 m."""
    ox, oy = origin_xy
    reach = radius_m + NEAR_PAD_M
    rows = index.query(ox - reach, oy - reach, ox + reach, oy + reach)
    return segments[np.asarray(rows, dtype=np.intp)]


def point_segment_distances(xs: FloatArray, ys: FloatArray, segments: FloatArray) -> FloatArray:
    """Distances (P, K) from each point to each segment."""
    px = np.asarray(xs, dtype=np.float64).reshape(-1, 1)
    py = np.asarray(ys, dtype=np.float64).reshape(-1, 1)
    ax, ay, bx, by = segments[:, 0], segments[:, 1], segments[:, 2], segments[:, 3]
    ex = bx - ax
    ey = by - ay
    length_sq = np.maximum(ex * ex + ey * ey, 1e-300)  # a point-like segment: u = 0
    u = np.clip(((px - ax) * ex + (py - ay) * ey) / length_sq, 0.0, 1.0)
    return np.asarray(np.hypot(ax + u * ex - px, ay + u * ey - py), dtype=np.float64)
