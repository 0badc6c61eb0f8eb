"""The geometry of a duct world, built once and shared by physics, laser and scoring.

``WorldGeometry(world)`` turns a ``World`` into the shapes and arrays the simulator asks
about many times per second: wall and bar segments for the ray caster, a grid index for
"which segments are near this box", and vectorised point tests (interior, hole, ceiling).

Polygon work (buffering, unions, differences, point-in-polygon) is done with shapely
(GEOS): it is exact, fast and handles the awkward cases (mitred joins, junctions of
different widths, boxes touching walls) that hand-written polygon code gets wrong.
Everything asked often is vectorised over numpy arrays; no Python loop per point or beam.

Conventions: lengths in metres, world frame (x east, y north); a segment array has rows
``x0, y0, x1, y1`` (float64, shape ``(N, 4)``).
"""

from __future__ import annotations

import math
from functools import cached_property

import numpy as np
import numpy.typing as npt
import shapely
from shapely.geometry import LineString, Point, Polygon
from shapely.geometry.base import BaseGeometry

from drivers.sim.world import World, duct_interior, duct_run_polygon

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.intp]
BoolArray = npt.NDArray[np.bool_]

ROBOT_BODY_HEIGHT_M = 0.10  # DESIGN.md robot: bars lower than this stop the body
ROBOT_CLIMB_HEIGHT_M = 0.01  # DESIGN.md robot: bumps taller than this stop it


def _empty_segments() -> FloatArray:
    return np.zeros((0, 4), dtype=np.float64)


def boundary_segments(geometry: BaseGeometry) -> FloatArray:
    """Every edge of every ring (exterior and interior) of a polygonal geometry, (N, 4)."""
    polygons = shapely.get_parts(geometry)
    rings = shapely.get_rings(polygons)  # exterior and interior rings of every polygon
    if len(rings) == 0:
        return _empty_segments()
    coords, ring_ids = shapely.get_coordinates(rings, return_index=True)
    same_ring = ring_ids[1:] == ring_ids[:-1]  # consecutive vertices of one ring make an edge
    segments = np.hstack([coords[:-1][same_ring], coords[1:][same_ring]])
    return np.ascontiguousarray(segments, dtype=np.float64)


#: Up to this many points, ``ceiling_height_at`` tests every duct directly (faster than
#: building points for the tree).
SCALAR_QUERY_MAX = 8


class SegmentIndex:
    """A uniform grid hash over a segment array: which segments lie near a box, fast.

    Every segment is filed under each grid cell its bounding box overlaps. The cells are
    stored column by column (``cell = ix * ny + iy``) in CSR form, so one column's run of
    cells is one contiguous slice; a query walks the few columns it spans, then keeps the
    segments whose bounding box overlaps the query box (a superset of those crossing it).
    """

    def __init__(self, segments: FloatArray, cell_m: float = 1.0) -> None:
        self.segments = np.ascontiguousarray(segments, dtype=np.float64).reshape(-1, 4)
        self.cell_m = float(cell_m)
        seg = self.segments
        self.seg_xmin = np.minimum(seg[:, 0], seg[:, 2])
        self.seg_xmax = np.maximum(seg[:, 0], seg[:, 2])
        self.seg_ymin = np.minimum(seg[:, 1], seg[:, 3])
        self.seg_ymax = np.maximum(seg[:, 1], seg[:, 3])
        if len(seg) == 0:
            self.x0 = self.y0 = 0.0
            self.nx = self.ny = 1
            self.cell_start = np.zeros(2, dtype=np.intp)
            self.entries = np.zeros(0, dtype=np.intp)
            return
        self.x0, self.y0 = float(self.seg_xmin.min()), float(self.seg_ymin.min())
        ix0, ix1 = self._cells_x(self.seg_xmin), self._cells_x(self.seg_xmax)
        iy0, iy1 = self._cells_y(self.seg_ymin), self._cells_y(self.seg_ymax)
        self.nx, self.ny = int(ix1.max()) + 1, int(iy1.max()) + 1
        self.entries, self.cell_start = self._file_segments(ix0, ix1, iy0, iy1)

    def __len__(self) -> int:
        return len(self.segments)

    def _cells_x(self, x: FloatArray) -> IntArray:
        return np.floor((x - self.x0) / self.cell_m).astype(np.intp)

    def _cells_y(self, y: FloatArray) -> IntArray:
        return np.floor((y - self.y0) / self.cell_m).astype(np.intp)

    def _file_segments(
        self, ix0: IntArray, ix1: IntArray, iy0: IntArray, iy1: IntArray
    ) -> tuple[IntArray, IntArray]:
        """CSR arrays (entries, cell_start): segment ids sorted by cell, vectorised."""
        span_y = iy1 - iy0 + 1
        per_segment = (ix1 - ix0 + 1) * span_y
        segment_ids = np.repeat(np.arange(len(per_segment)), per_segment)
        first = np.repeat(np.cumsum(per_segment) - per_segment, per_segment)
        k = np.arange(len(segment_ids)) - first  # k-th cell of its segment's bounding box
        cells = (ix0[segment_ids] + k // span_y[segment_ids]) * self.ny + (
            iy0[segment_ids] + k % span_y[segment_ids]
        )
        order = np.argsort(cells, kind="stable")
        cell_start = np.searchsorted(cells[order], np.arange(self.nx * self.ny + 1))
        return segment_ids[order].astype(np.intp), cell_start.astype(np.intp)

    def query(self, xmin: float, ymin: float, xmax: float, ymax: float) -> IntArray:
        """Row indices (sorted, unique) of segments whose bounding box overlaps the box."""
        cx0 = max(math.floor((xmin - self.x0) / self.cell_m), 0)
        cx1 = min(math.floor((xmax - self.x0) / self.cell_m), self.nx - 1)
        cy0 = max(math.floor((ymin - self.y0) / self.cell_m), 0)
        cy1 = min(math.floor((ymax - self.y0) / self.cell_m), self.ny - 1)
        if cx0 > cx1 or cy0 > cy1 or len(self.segments) == 0:
            return np.zeros(0, dtype=np.intp)
        if (cx1 - cx0 + 1) * (cy1 - cy0 + 1) > len(self.entries):
            candidates = np.arange(len(self.segments))  # huge box: test every segment
        else:
            starts = self.cell_start[np.arange(cx0, cx1 + 1) * self.ny + cy0]
            stops = self.cell_start[np.arange(cx0, cx1 + 1) * self.ny + cy1 + 1]
            candidates = np.unique(
                np.concatenate([self.entries[a:b] for a, b in zip(starts, stops, strict=True)])
            )
        keep = (
            (self.seg_xmax[candidates] >= xmin)
            & (self.seg_xmin[candidates] <= xmax)
            & (self.seg_ymax[candidates] >= ymin)
            & (self.seg_ymin[candidates] <= ymax)
        )
        return candidates[keep]

    def query_segments(self, xmin: float, ymin: float, xmax: float, ymax: float) -> FloatArray:
        """The segments themselves (rows) near the box."""
        return self.segments[self.query(xmin, ymin, xmax, ymax)]


class WorldGeometry:
    """Shapes and arrays of one world; build once, then ask vectorised questions."""

    def __init__(self, world: World, *, index_cell_m: float = 1.0) -> None:
        self.world = world
        self.index_cell_m = index_cell_m
        self.duct_polygons: list[BaseGeometry] = [duct_run_polygon(d) for d in world.ducts]
        self.duct_heights_m = np.array([d.height for d in world.ducts], dtype=np.float64)
        self.interior: BaseGeometry = shapely.simplify(duct_interior(world.ducts, world.boxes), 0.0)
        shapely.prepare(self.interior)
        self.walls: FloatArray = boundary_segments(self.interior)
        self.walls.flags.writeable = False  # shared by every user: read-only
        self.wall_index = SegmentIndex(self.walls, index_cell_m)

        self.bars: FloatArray = np.array(
            [(*b.start, *b.end) for b in world.bars], dtype=np.float64
        ).reshape(-1, 4)
        self.bars.flags.writeable = False
        self.bar_bottoms_m = np.array([b.bottom for b in world.bars], dtype=np.float64)
        self.bar_tops_m = self.bar_bottoms_m + np.array(
            [b.thickness for b in world.bars], dtype=np.float64
        )

        self.holes: list[Polygon] = [Polygon(h.polygon) for h in world.holes]
        self._holes_union: BaseGeometry = shapely.union_all(self.holes)
        shapely.prepare(self._holes_union)
        self.bumps: list[tuple[Polygon, float]] = [
            (Polygon(b.polygon), b.height) for b in world.bumps
        ]
        self.boxes: list[Polygon] = [Polygon(b.polygon) for b in world.boxes]

        self._duct_tree = shapely.STRtree(self.duct_polygons)
        self._duct_array = np.array(self.duct_polygons, dtype=object)
        shapely.prepare(self._duct_array)
        self._laser_cache: dict[float, tuple[FloatArray, SegmentIndex]] = {}
        self._reachable_cache: dict[tuple[float, float, float], BaseGeometry] = {}

    # ---------------------------------------------------------------- segments for the laser

    @property
    def bounds(self) -> tuple[float, float, float, float]:
        """(xmin, ymin, xmax, ymax) of the interior."""
        xmin, ymin, xmax, ymax = self.interior.bounds
        return (float(xmin), float(ymin), float(xmax), float(ymax))

    def bars_at_height(self, height_m: float) -> BoolArray:
        """Which bars' band [bottom, top] contains the height."""
        return (self.bar_bottoms_m <= height_m) & (height_m <= self.bar_tops_m)

    def _laser_entry(self, height_m: float) -> tuple[FloatArray, SegmentIndex]:
        key = float(height_m)
        if key not in self._laser_cache:
            segments = np.vstack([self.walls, self.bars[self.bars_at_height(key)]])
            segments.flags.writeable = False
            self._laser_cache[key] = (segments, SegmentIndex(segments, self.index_cell_m))
        return self._laser_cache[key]

    def laser_segments(self, height_m: float) -> FloatArray:
        """Walls plus the bars a beam plane at this height hits, (K, 4); cached per height."""
        return self._laser_entry(height_m)[0]

    def laser_index(self, height_m: float) -> SegmentIndex:
        """A ``SegmentIndex`` over ``laser_segments(height_m)`` (same row order)."""
        return self._laser_entry(height_m)[1]

    def segments_near(
        self, segments_id: str | float, xmin: float, ymin: float, xmax: float, ymax: float
    ) -> IntArray:
        """Rows near the box of ``walls`` (``segments_id="walls"``), ``bars`` (``"bars"``)
        or ``laser_segments(h)`` (``segments_id=h``, a beam-plane height in metres)."""
        if not isinstance(segments_id, str):
            return self.laser_index(segments_id).query(xmin, ymin, xmax, ymax)
        if segments_id == "walls":
            return self.wall_index.query(xmin, ymin, xmax, ymax)
        if segments_id == "bars":
            return self.bar_index.query(xmin, ymin, xmax, ymax)
        raise ValueError(f"unknown segments_id {segments_id!r} (use 'walls' or 'bars')")

    @cached_property
    def bar_index(self) -> SegmentIndex:
        return SegmentIndex(self.bars, self.index_cell_m)

    # ---------------------------------------------------------------- vectorised point tests

    def in_interior(self, xs: npt.ArrayLike, ys: npt.ArrayLike) -> BoolArray:
        """True where a point lies strictly inside the duct interior."""
        return np.asarray(shapely.contains_xy(self.interior, xs, ys), dtype=bool)

    def is_hole(self, xs: npt.ArrayLike, ys: npt.ArrayLike) -> BoolArray:
        """True where a point lies over a hole (no floor)."""
        if not self.holes:
            return np.zeros(np.broadcast(np.asarray(xs), np.asarray(ys)).shape, dtype=bool)
        return np.asarray(shapely.contains_xy(self._holes_union, xs, ys), dtype=bool)

    def ceiling_height_at(self, xs: npt.ArrayLike, ys: npt.ArrayLike) -> FloatArray:
        """Floor-to-ceiling height at each point: max over the ducts containing it, NaN outside
        the interior (and inside boxes)."""
        x_arr, y_arr = np.broadcast_arrays(np.asarray(xs, float), np.asarray(ys, float))
        px, py = x_arr.ravel(), y_arr.ravel()
        if px.size <= SCALAR_QUERY_MAX:  # a sensor's few points: test every (prepared) duct
            inside = shapely.contains_xy(self._duct_array[:, None], px[None, :], py[None, :])
            duct_ids, point_ids = np.nonzero(inside)
        else:  # many points (scoring, maps): let the tree pick the candidate ducts
            point_ids, duct_ids = self._duct_tree.query(
                shapely.points(px, py), predicate="intersects"
            )
        heights = np.full(px.shape, np.nan)
        np.fmax.at(heights, point_ids, self.duct_heights_m[duct_ids])
        if self.boxes:
            heights[~self.in_interior(px, py)] = np.nan
        return heights.reshape(x_arr.shape)

    def bump_polygons_taller_than(self, height_m: float) -> list[Polygon]:
        return [polygon for polygon, h in self.bumps if h > height_m]

    # ---------------------------------------------------------------- scoring helpers

    def centreline_length_m(self) -> float:
        """Total length of all duct centrelines (overlaps at junctions counted twice)."""
        return float(sum(LineString(d.points).length for d in self.world.ducts))

    def reachable_floor(
        self,
        robot_width_m: float,
        *,
        body_height_m: float = ROBOT_BODY_HEIGHT_M,
        climb_height_m: float = ROBOT_CLIMB_HEIGHT_M,
    ) -> BaseGeometry:
        """The floor a robot of this width can sweep, starting from the start pose.

        A simple disc-robot model (radius = width / 2), good enough for "explored fraction":
        1. free centre space = interior eroded by the radius, minus the blockers (holes,
           bumps taller than ``climb_height_m``, bars whose bottom is below ``body_height_m``)
           grown by the radius;
        2. keep the connected part that contains the start (or lies nearest to it);
        3. dilate it back by the radius and clip to the floor (interior minus holes).
        A duct narrower than the robot disappears in step 1.
        """
        key = (float(robot_width_m), float(body_height_m), float(climb_height_m))
        if key not in self._reachable_cache:
            self._reachable_cache[key] = self._compute_reachable(*key)
        return self._reachable_cache[key]

    def reachable_floor_area_m2(self, robot_width_m: float) -> float:
        return float(self.reachable_floor(robot_width_m).area)

    def _blockers(self, body_height_m: float, climb_height_m: float) -> BaseGeometry:
        low_bars = [
            LineString([tuple(row[:2]), tuple(row[2:])])
            for row, bottom in zip(self.bars, self.bar_bottoms_m, strict=True)
            if bottom < body_height_m
        ]
        return shapely.union_all(
            [*self.holes, *self.bump_polygons_taller_than(climb_height_m), *low_bars]
        )

    def _compute_reachable(
        self, robot_width_m: float, body_height_m: float, climb_height_m: float
    ) -> BaseGeometry:
        radius_m = robot_width_m / 2.0
        blockers = self._blockers(body_height_m, climb_height_m)
        centre_space = self.interior.buffer(-radius_m, join_style="mitre")
        if not blockers.is_empty:
            centre_space = centre_space.difference(blockers.buffer(radius_m))
        parts = list(shapely.get_parts(centre_space))
        if not parts:
            return Polygon()
        start = Point(self.world.start.x, self.world.start.y)
        reached = min(parts, key=lambda part: part.distance(start))
        floor = self.interior.difference(self._holes_union) if self.holes else self.interior
        return reached.buffer(radius_m).intersection(floor)
