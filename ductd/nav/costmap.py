"""Costmaps for navigating narrow ducts: obstacle, inflation, unknown and hazard layers.

A ``Costmap`` is a dense ``uint8`` array indexed ``[iy - iy0, ix - ix0]`` (row = y, row 0 at
the lowest y, the convention of ``ductd/slam/grid.py``): cell ``(ix, iy)`` covers
``[ix * res, (ix + 1) * res) x [iy * res, (iy + 1) * res)`` of the ``map`` frame. Cell values
follow costmap_2d:

- ``COST_LETHAL`` (254): an obstacle cell (a wall seen by the laser, a marked hazard);
- ``COST_INSCRIBED`` (253): the robot's centre here puts its body within the inscribed radius
  (half its width) of an obstacle. Lethal for planning; because every cell of a passage
  narrower than the robot is within that radius of a wall, such passages are lethal;
- 1..252: inflation, ``252 exp(-k (d - r_inscribed))`` for a centre-to-obstacle distance
  ``d`` up to ``inflation_radius_m``, so cost-aware paths keep to the duct centre;
- ``COST_UNKNOWN`` (255): never observed (and not within the inscribed radius of a wall).
  Not traversable unless ``plan_through_unknown``. With ``inflate_unknown`` (default)
  unknown cells are inflated like obstacles, because a passage whose walls were never seen
  must not look wide (a 0.12 m branch seen only end-on would otherwise be free); unknown
  cells touching an occupied cell are the wall's fringe and are not counted. The map edge
  is therefore lethal, and a goal there (an explorer's map-edge goal) is moved by the
  Navigator to the nearest free cell (``unknown_goal_snap_m``); ``wall_clearance_m``
  tells the two cases apart.

Every costmap also carries ``clearance_m``: the distance from each cell centre to the
nearest obstacle (capped a little beyond ``inflation_radius_m``), which the controller and
the path centring read by bilinear interpolation.

Three builders:

- ``GlobalCostmap``: the static layer from the SLAM grid (``OccupancyGrid.trinary``) plus the
  hazard layer. It keeps its own copy of the trinary map and refreshes only what the
  caller's pastes change (and the surroundings of new hazards), re-inflating the box of
  the changed cells padded by the inflation radius; the distance transform is
  ``scipy.ndimage.distance_transform_edt`` over the padded window.
- ``LocalCostmap``: a rolling window (``local_size_m``) of recent laser end points in the
  map frame, one averaged point per 1 cm voxel (repeated views average the ~1 cm laser
  noise out), aged out after ``local_history_s``, dropped outside the window, and cleared
  when a newer scan sees through them (costmap_2d's raytrace clearing, with a tolerance
  of several noise sigmas so walls are not biased outwards). ``build`` makes a dense
  ``local_grid_size_m`` grid around the robot whose clearance is the distance from each
  cell centre to the nearest point (a k-d tree query, less half a voxel), and the costmap
  answers exact point queries (``clearance_exact``) anywhere in the window: a 0.25 m
  duct measures 0.25 m, not "5 or 6 cells". ``scan_end_points`` turns a scan into those
  points, averaging neighbouring beams where the range is continuous. The navigator
  feeds it a scan every ``local_update_period_s`` (5 Hz) and rebuilds it at once when a
  hazard is marked. The window is wide (6 m) because the scanner never sees behind the
  robot: walls it backed away from must still be there when it turns beside them.
- ``DrivenFloor``: cells the footprint has covered or the arm's floor sensor has seen;
  the only floor the robot may back up over (the arm senses holes only ahead).
- ``HazardLayer``: holes, bars and bump contacts as lethal discs in the map frame. The
  laser cannot see them, so nothing ever clears them; both builders merge them in.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from functools import cached_property

import numpy as np
import numpy.typing as npt
from scipy.ndimage import binary_dilation, distance_transform_edt, label
from scipy.spatial import cKDTree

from ..slam.se2 import transform_points
from .config import NavConfig

FloatArray = npt.NDArray[np.float64]
F32Array = npt.NDArray[np.float32]
UInt8Array = npt.NDArray[np.uint8]
Int8Array = npt.NDArray[np.int8]
BoolArray = npt.NDArray[np.bool_]
IntArray = npt.NDArray[np.intp]

COST_FREE = 0
COST_MAX_INFLATED = 252
COST_INSCRIBED = 253
COST_LETHAL = 254
COST_UNKNOWN = 255

#: Trinary values of ``OccupancyGrid.trinary`` (the ROS OccupancyGrid convention).
GRID_UNKNOWN = -1
GRID_FREE = 0
GRID_OCCUPIED = 100

HAZARD_KINDS = ("hole", "bar", "bump", "contact")

#: Laser end points are kept on a grid this fine (one point per voxel, the newest).
VOXEL_M = 0.01
#: Growth step of the global costmap's arrays, in cells (avoids a copy per pasted window).
GROW_CELLS = 64
#: ``maybe_within``'s grid has this many cells per reach (finer: a tighter test, more cells).
NEAR_CELLS_PER_REACH = 8
#: ... and gives up (every point may be near) beyond this many cells.
NEAR_MAX_CELLS = 1 << 20
#: A hazard disc farther than the cap plus this from a query's box is left out of it.
HAZARD_REACH_SLACK_M = 0.001
#: Exact clearance queries of at least this many points first leave out those certainly
#: farther than the cap from every kept laser point (``maybe_within``): they come out at
#: the cap anyway, and an overlay of the 6 m window on the global grid (14 000 cells) is
#: mostly cells beyond the duct walls. Smaller queries (the dense local grid, the path
#: centring) lie in the duct, where the test would leave nothing out.
FAR_TEST_MIN_POINTS = 4096


# --------------------------------------------------------------------------- the costmap


@dataclass(frozen=True, eq=False)
class Costmap:
    """A cost array with its place in the map frame; see the module docstring."""

    cost: UInt8Array
    ix0: int
    iy0: int
    resolution_m: float
    clearance_m: F32Array
    revision: int = 0
    #: Distance to walls and hazards only (unknown cells not counted); None = clearance_m.
    wall_clearance_m: F32Array | None = None
    #: Exact clearance at points, when the builder has one (the local map's k-d tree),
    #: valid inside ``exact_bounds_xy`` (xmin, ymin, xmax, ymax), which may exceed the grid.
    exact: Callable[[FloatArray], FloatArray] | None = None
    exact_bounds_xy: tuple[float, float, float, float] | None = None

    @property
    def shape(self) -> tuple[int, int]:
        """(rows, cols) = (ny, nx)."""
        return (int(self.cost.shape[0]), int(self.cost.shape[1]))

    @property
    def origin_xy(self) -> tuple[float, float]:
        """Map-frame corner of cell ``[0, 0]``."""
        return (self.ix0 * self.resolution_m, self.iy0 * self.resolution_m)

    @property
    def bounds_xy(self) -> tuple[float, float, float, float]:
        """(xmin, ymin, xmax, ymax) covered by the cells."""
        ny, nx = self.shape
        x0, y0 = self.origin_xy
        return (x0, y0, x0 + nx * self.resolution_m, y0 + ny * self.resolution_m)

    def cells_of(self, xy: npt.ArrayLike) -> tuple[IntArray, IntArray]:
        """Array indices (rows, cols) of map-frame points ``(n, 2)``; may be out of range."""
        pts = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        cols = np.floor(pts[:, 0] / self.resolution_m).astype(np.intp) - self.ix0
        rows = np.floor(pts[:, 1] / self.resolution_m).astype(np.intp) - self.iy0
        return rows, cols

    def inside(self, rows: IntArray, cols: IntArray) -> BoolArray:
        ny, nx = self.shape
        return np.asarray((rows >= 0) & (rows < ny) & (cols >= 0) & (cols < nx), dtype=bool)

    def contains_xy(self, xy: npt.ArrayLike) -> BoolArray:
        """Which points fall on a cell of this costmap (NaN never does)."""
        rows, cols = self.cells_of(_nan_far(xy))
        return self.inside(rows, cols)

    def centres_of(self, rows: npt.ArrayLike, cols: npt.ArrayLike) -> FloatArray:
        """Map-frame centres ``(n, 2)`` of cells given by array indices."""
        r = np.asarray(rows, dtype=np.float64).reshape(-1)
        c = np.asarray(cols, dtype=np.float64).reshape(-1)
        res = self.resolution_m
        return np.column_stack([(c + self.ix0 + 0.5) * res, (r + self.iy0 + 0.5) * res])

    def cost_at(self, xy: npt.ArrayLike) -> UInt8Array:
        """Cost of the cell under each point; ``COST_UNKNOWN`` off the map."""
        rows, cols = self.cells_of(_nan_far(xy))
        inside = self.inside(rows, cols)
        out = np.full(rows.shape, COST_UNKNOWN, dtype=np.uint8)
        out[inside] = self.cost[rows[inside], cols[inside]]
        return out

    def clearance_at(self, xy: npt.ArrayLike, field_name: str = "clearance") -> FloatArray:
        """Distance to the nearest obstacle at each point (bilinear between cell centres);
        0 off the map (nothing is known to be clear there). ``field_name="wall"`` reads
        the wall clearance (unknown cells not counted as obstacles)."""
        pts = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        g = self.clearance_m
        if field_name != "clearance" and self.wall_clearance_m is not None:
            g = self.wall_clearance_m
        ny, nx = g.shape
        if nx < 2 or ny < 2:
            return np.zeros(len(pts))
        inv = 1.0 / self.resolution_m
        fx = pts[:, 0] * inv - (self.ix0 + 0.5)
        fy = pts[:, 1] * inv - (self.iy0 + 0.5)
        inside = (fx > -0.5) & (fx < nx - 0.5) & (fy > -0.5) & (fy < ny - 0.5)
        # clamped to the outer cell centres (in place: fx and fy are new arrays)
        np.minimum(np.maximum(fx, 0.0, out=fx), nx - 1.0, out=fx)
        np.minimum(np.maximum(fy, 0.0, out=fy), ny - 1.0, out=fy)
        everywhere = bool(inside.all())
        if not everywhere:
            outside = ~inside
            fx[outside] = 0.0  # NaN among them
            fy[outside] = 0.0
        c0 = np.minimum(fx.astype(np.intp), nx - 2)
        r0 = np.minimum(fy.astype(np.intp), ny - 2)
        tx = fx - c0
        ty = fy - r0
        flat = g.ravel()
        i = r0 * nx + c0
        a, b, c, d = flat[i], flat[i + 1], flat[i + nx], flat[i + nx + 1]
        out = a + (b - a) * tx + (c - a) * ty + (a - b - c + d) * (tx * ty)
        if not everywhere:
            out[outside] = 0.0
        return np.asarray(out, dtype=np.float64)

    def body_clearance(self, xy: npt.ArrayLike) -> FloatArray:
        """``clearance_at`` (finite points), and 0 where a point's cell is lethal: as
        ``footprint_clearance`` reads the body's perimeter, in one pass over the points
        (it runs on every candidate pose of every control step)."""
        pts = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        d = self.clearance_at(pts)
        ny, nx = self.cost.shape
        cols = np.floor(pts[:, 0] / self.resolution_m).astype(np.intp) - self.ix0
        rows = np.floor(pts[:, 1] / self.resolution_m).astype(np.intp) - self.iy0
        # a cell off the map reads the border of ``_lethal_bordered`` (not lethal)
        np.minimum(np.maximum(cols, -1, out=cols), nx, out=cols)
        np.minimum(np.maximum(rows, -1, out=rows), ny, out=rows)
        lethal = self._lethal_bordered.ravel()[(rows + 1) * (nx + 2) + (cols + 1)]
        d[lethal] = 0.0
        return d

    @cached_property
    def _lethal_bordered(self) -> BoolArray:
        """``cost == COST_LETHAL`` with a border of False cells round it (for
        ``body_clearance``; worked out once, as ``cost`` never changes)."""
        ny, nx = self.cost.shape
        mask = np.zeros((ny + 2, nx + 2), dtype=bool)
        mask[1:-1, 1:-1] = self.cost == COST_LETHAL
        return mask

    def clearance_exact(self, xy: npt.ArrayLike) -> FloatArray:
        """Exact clearance where the builder provides it (the local costmap), else the
        interpolated one. Interpolation between cell centres flattens the ridge of the
        clearance at a duct's centre by up to half a cell; the exact query does not."""
        pts = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        if self.exact is None or self.exact_bounds_xy is None:
            return self.clearance_at(pts)
        x0, y0, x1, y1 = self.exact_bounds_xy
        inside = (pts[:, 0] >= x0) & (pts[:, 0] < x1) & (pts[:, 1] >= y0) & (pts[:, 1] < y1)
        if inside.all():
            return np.array(self.exact(pts), dtype=np.float64)
        out = np.zeros(len(pts))
        if inside.any():
            out[inside] = self.exact(rows_where(pts, inside))
        return out

    def lethal_mask(self) -> BoolArray:
        """Cells a robot centre may not occupy (obstacle or inscribed)."""
        return np.asarray((self.cost >= COST_INSCRIBED) & (self.cost != COST_UNKNOWN), dtype=bool)

    def traversable_mask(self, allow_unknown: bool = False) -> BoolArray:
        if allow_unknown:
            return np.asarray((self.cost < COST_INSCRIBED) | (self.cost == COST_UNKNOWN), bool)
        return np.asarray(self.cost < COST_INSCRIBED, dtype=bool)


def squeezed(costmap: Costmap, config: NavConfig) -> Costmap:
    """``costmap`` with the cells the map cannot rule out made passable, at the highest
    cost a passable cell has: those within the inscribed radius of an obstacle cell's
    centre (``COST_INSCRIBED``) by less than half a cell, where the obstacle may lie at
    the far side of its cell. A duct at an angle to the grid has its walls drawn as a
    staircase up to half a cell diagonal inside it: a 0.30 m duct at 45 degrees keeps a
    single chain of cells outside the inscribed radius, which one misplaced wall cell
    cuts. For a last-resort plan (the way home): the follower's checks against the laser
    points still decide whether the robot fits."""
    doubt = (costmap.cost == COST_INSCRIBED) & (
        costmap.clearance_m > config.inscribed_radius_m - costmap.resolution_m / 2.0
    )
    if not doubt.any():
        return costmap
    cost = costmap.cost.copy()
    cost[doubt] = COST_INSCRIBED - 1
    return replace(costmap, cost=cost)


def rows_where(xy: FloatArray, mask: BoolArray) -> FloatArray:
    """``xy[mask]`` for points (n, 2): the same rows, several times faster (numpy's
    boolean indexing copies rows of two one by one)."""
    return np.compress(mask, xy, axis=0)


def _nan_far(xy: npt.ArrayLike) -> FloatArray:
    """``np.nan_to_num(xy, nan=-1e18)``: NaN far off any map (for cell look-ups), and the
    points themselves, uncopied, when all are finite (the costly common case)."""
    pts = np.asarray(xy, dtype=np.float64)
    if np.isfinite(pts).all():
        return pts
    return np.nan_to_num(pts, nan=-1e18)


def nearest_traversable(costmap: Costmap, xy: npt.ArrayLike, radius_m: float) -> FloatArray | None:
    """Centre of the traversable cell nearest to ``xy`` within ``radius_m``, or None."""
    point = np.asarray(xy, dtype=np.float64).reshape(2)
    if not np.isfinite(point).all():
        return None
    reach = math.ceil(radius_m / costmap.resolution_m)
    rows, cols = costmap.cells_of(point)
    dr, dc = np.mgrid[-reach : reach + 1, -reach : reach + 1]
    r, c = rows[0] + dr.ravel(), cols[0] + dc.ravel()
    inside = costmap.inside(r, c)
    r, c = r[inside], c[inside]
    free = costmap.cost[r, c] < COST_INSCRIBED
    centres = costmap.centres_of(r[free], c[free])
    if not len(centres):
        return None
    d = np.hypot(centres[:, 0] - point[0], centres[:, 1] - point[1])
    best = int(np.argmin(d))
    if d[best] > radius_m:
        return None
    return np.asarray(centres[best], dtype=np.float64)


def inflate(clearance_m: npt.ArrayLike, config: NavConfig) -> UInt8Array:
    """Inflation cost of a centre-to-obstacle distance (0 means "on an obstacle")."""
    d = np.asarray(clearance_m, dtype=np.float64)
    r_in = config.inscribed_radius_m
    decay = COST_MAX_INFLATED * np.exp(-config.cost_scaling_per_m * np.maximum(d - r_in, 0.0))
    cost = np.where(d < config.inflation_radius_m, np.rint(decay), 0.0).astype(np.uint8)
    cost[d <= r_in] = COST_INSCRIBED
    cost[d <= 0.0] = COST_LETHAL
    return cost


def _capped_edt(obstacle: BoolArray, resolution_m: float, cap_m: float) -> F32Array:
    """Distance from each cell centre to the nearest ``obstacle`` cell centre, capped."""
    if not obstacle.any():
        return np.full(obstacle.shape, cap_m, dtype=np.float32)
    d = distance_transform_edt(~obstacle) * resolution_m
    return np.minimum(d, cap_m).astype(np.float32)


#: Unknown pockets of at most this many cells with only free cells round them are free.
UNKNOWN_SPECK_CELLS = 2
_EIGHT = np.ones((3, 3), dtype=bool)


def unknown_specks(unknown: BoolArray, obstacle: BoolArray, max_cells: int) -> BoolArray:
    """Unknown cells in pockets (8-connected) of at most ``max_cells`` cells that touch
    neither an obstacle nor the window's edge: every cell round them is free.

    A cell the laser never settled (the one under a scanner that stood still, a ray
    quantisation gap) cannot hide a wall when everything round it was seen free, yet as
    unknown it blocks the duct's centre and sends the path along the wall."""
    labels, count = label(unknown, structure=_EIGHT)
    if count == 0:
        return np.zeros_like(unknown)
    sizes = np.bincount(labels.ravel(), minlength=count + 1)
    bad = np.zeros(count + 1, dtype=bool)
    bad[0] = True
    bad[sizes > max_cells] = True
    bad[np.unique(labels[unknown & binary_dilation(obstacle, structure=_EIGHT)])] = True
    edge = np.concatenate([labels[0], labels[-1], labels[:, 0], labels[:, -1]])
    bad[np.unique(edge)] = True
    return np.asarray(~bad[labels], dtype=bool)


def _cost_layers(
    obstacle: BoolArray, unknown: BoolArray, resolution_m: float, config: NavConfig
) -> tuple[UInt8Array, F32Array, F32Array]:
    """Cost, clearance and wall clearance of a window from its obstacle and unknown masks.

    With ``inflate_unknown`` (and paths not allowed through unknown space) unknown cells
    count as obstacles for the inflation: a passage whose walls were never seen is not
    assumed to be wide. ``wall clearance`` ignores unknown cells. Unknown specks amid free
    space (``unknown_specks``) count as free.
    """
    if unknown.any():
        unknown = unknown & ~unknown_specks(unknown, obstacle, UNKNOWN_SPECK_CELLS)
    cap_m = config.inflation_radius_m + resolution_m
    wall = _capped_edt(obstacle, resolution_m, cap_m)
    clearance = wall
    if config.inflate_unknown and not config.plan_through_unknown and unknown.any():
        # an unknown cell touching an occupied one is the wall's fringe (mixed hits and
        # misses where the wall crosses it): the occupied cell already stands for it
        unseen = unknown & ~obstacle & ~binary_dilation(obstacle)
        clearance = np.minimum(wall, _capped_edt(unseen, resolution_m, cap_m))
    cost = inflate(clearance, config)
    near_wall = wall <= config.inscribed_radius_m
    cost[unknown & ~near_wall] = COST_UNKNOWN
    return cost, clearance, wall


# --------------------------------------------------------------------------- near points


def maybe_within(query_xy: FloatArray, points_xy: FloatArray, reach_m: float) -> BoolArray:
    """Which query points (n, 2) may lie within ``reach_m`` of one of ``points_xy`` (m, 2):
    False only where every point is farther than ``reach_m`` by more than a cell of the
    test's grid (``reach_m / NEAR_CELLS_PER_REACH``), so rounding never decides. Query
    points that are not finite are always True (left to the exact computation).

    The points are counted per cell of a grid over the query points' box, and each query
    point sums the square of cells around its own (a summed-area table): O(cells + n + m)
    instead of a search per point."""
    finite = np.isfinite(query_xy[:, 0]) & np.isfinite(query_xy[:, 1])
    if not finite.all():
        near = ~finite
        near[finite] = maybe_within(rows_where(query_xy, finite), points_xy, reach_m)
        return near
    if not len(query_xy) or not len(points_xy):
        return np.zeros(len(query_xy), dtype=bool)
    cell = reach_m / NEAR_CELLS_PER_REACH
    # |p - q| <= reach_m + cell on an axis puts floor(p / cell) at most this many cells
    # from floor(q / cell) (one more for the rounding of the divisions)
    r = NEAR_CELLS_PER_REACH + 2
    side = 2 * r + 1
    # column by column: numpy is slow over rows of two
    x0, y0 = float(query_xy[:, 0].min()), float(query_xy[:, 1].min())
    qx = np.floor((query_xy[:, 0] - x0) / cell).astype(np.intp)
    qy = np.floor((query_xy[:, 1] - y0) / cell).astype(np.intp)
    nx, ny = int(qx.max()) + 1, int(qy.max()) + 1
    width = nx + side
    if width * (ny + side) > NEAR_MAX_CELLS:
        return np.ones(len(query_xy), dtype=bool)
    px = np.floor((points_xy[:, 0] - x0) / cell)
    py = np.floor((points_xy[:, 1] - y0) / cell)
    ok = (px >= -r) & (px < nx + r) & (py >= -r) & (py < ny + r)
    # counts[1 + r + row, 1 + r + col]: a zero row and column in front, r cells of margin
    counts = np.zeros((ny + side, width), dtype=np.int32)
    counts[py[ok].astype(np.intp) + (r + 1), px[ok].astype(np.intp) + (r + 1)] = 1
    table = counts.cumsum(axis=0).cumsum(axis=1).ravel()
    # the square of side cells from the query point's cell - r (shifted: its own cell)
    i = qy * width + qx
    inside = table[i + side * width + side] - table[i + side] - table[i + side * width] + table[i]
    return np.asarray(inside > 0, dtype=bool)


# --------------------------------------------------------------------------- hazards


@dataclass(frozen=True, slots=True)
class Hazard:
    """A lethal disc the laser cannot see: where and why."""

    kind: str  # one of HAZARD_KINDS
    x: float
    y: float
    radius_m: float
    stamp_s: float | None = None

    def describe(self) -> str:
        return f"{self.kind} at ({self.x:.2f}, {self.y:.2f}) r={self.radius_m:.2f} m"


class HazardLayer:
    """Persistent hazards in the map frame: marked, merged, never cleared by scans.

    ``revision`` grows by one per new hazard; ``generation`` changes only on ``reset``
    (a new run), so a builder knows whether to add hazards or start again.
    """

    def __init__(self, merge_m: float = 0.02) -> None:
        self.merge_m = float(merge_m)
        self._hazards: list[Hazard] = []
        self._xyr = np.zeros((0, 3), dtype=np.float64)
        self.revision = 0
        self.generation = 0

    def __len__(self) -> int:
        return len(self._hazards)

    @property
    def hazards(self) -> tuple[Hazard, ...]:
        """Every hazard, oldest first (for reports)."""
        return tuple(self._hazards)

    @property
    def xyr(self) -> FloatArray:
        """(n, 3) rows x, y, radius."""
        return self._xyr

    def mark(
        self, kind: str, xy: npt.ArrayLike, radius_m: float, stamp_s: float | None = None
    ) -> Hazard | None:
        """Mark a lethal disc; returns the new hazard, or None when an existing one of the
        same kind already covers it (within ``merge_m``, at least as large).

        Raises ValueError naming the problem for an unknown kind, a non-finite position or
        a negative or non-finite radius.
        """
        if kind not in HAZARD_KINDS:
            raise ValueError(f"hazard kind {kind!r} is not one of {', '.join(HAZARD_KINDS)}")
        point = np.asarray(xy, dtype=np.float64).reshape(-1)
        if point.shape != (2,) or not np.isfinite(point).all():
            raise ValueError(f"hazard position must be two finite numbers, got {xy!r}")
        if not (math.isfinite(radius_m) and radius_m >= 0.0):
            raise ValueError(f"hazard radius must be finite and >= 0, got {radius_m!r}")
        x, y = float(point[0]), float(point[1])
        for existing in self._hazards:
            if (
                existing.kind == kind
                and math.hypot(existing.x - x, existing.y - y) <= self.merge_m
                and existing.radius_m >= radius_m
            ):
                return None
        hazard = Hazard(kind, x, y, float(radius_m), stamp_s)
        self._hazards.append(hazard)
        self._xyr = np.vstack([self._xyr, [x, y, float(radius_m)]])
        self.revision += 1
        return hazard

    def since(self, count: int) -> tuple[Hazard, ...]:
        """Hazards marked after the first ``count``."""
        return tuple(self._hazards[count:])

    def reset(self) -> None:
        """Forget every hazard (a new run in another duct), never because of a scan."""
        self._hazards.clear()
        self._xyr = np.zeros((0, 3), dtype=np.float64)
        self.revision += 1
        self.generation += 1

    def distance_m(self, xy: npt.ArrayLike) -> FloatArray:
        """Distance from each point to the nearest hazard disc (0 inside; inf if none)."""
        pts = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        if not len(self._hazards):
            return np.full(len(pts), np.inf)
        h = self._xyr
        d = np.hypot(pts[:, None, 0] - h[None, :, 0], pts[:, None, 1] - h[None, :, 1])
        return np.asarray(np.maximum(d - h[None, :, 2], 0.0).min(axis=1), dtype=np.float64)

    def capped_distance_m(self, xy: npt.ArrayLike, cap_m: float) -> FloatArray:
        """``np.minimum(distance_m(xy), cap_m)``, the same numbers, from the hazard discs
        that may come within ``cap_m`` of the points' box only (a disc farther away gives
        more than the cap), and for a large query (``FAR_TEST_MIN_POINTS``) only at the
        points that one of them may come that near (``maybe_within``)."""
        pts = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        out = np.full(len(pts), cap_m)
        if not len(self._hazards) or not len(pts):
            return out
        finite = np.isfinite(pts[:, 0]) & np.isfinite(pts[:, 1])
        if not finite.all():  # as distance_m makes them (NaN stays NaN)
            out[~finite] = np.minimum(cap_m, self.distance_m(rows_where(pts, ~finite)))
        fin = rows_where(pts, finite)
        if not len(fin):
            return out
        h = self._xyr
        reach = h[:, 2] + cap_m + HAZARD_REACH_SLACK_M
        x, y = fin[:, 0], fin[:, 1]
        near_box = (h[:, 0] + reach >= x.min()) & (h[:, 0] - reach <= x.max())
        near_box &= (h[:, 1] + reach >= y.min()) & (h[:, 1] - reach <= y.max())
        if not near_box.any():
            return out
        h = h[near_box]
        ask = np.ones(len(fin), dtype=bool)
        if len(fin) >= FAR_TEST_MIN_POINTS:
            ask = maybe_within(fin, h[:, :2], float(reach[near_box].max()))
        q = rows_where(fin, ask)
        d = np.hypot(q[:, None, 0] - h[None, :, 0], q[:, None, 1] - h[None, :, 1])
        out[np.flatnonzero(finite)[ask]] = np.minimum(
            cap_m, np.maximum(d - h[None, :, 2], 0.0).min(axis=1)
        )
        return out

    def rasterise(self, ix0: int, iy0: int, nx: int, ny: int, resolution_m: float) -> BoolArray:
        """Cells (of a window) that a hazard disc touches (centre within radius plus half
        a cell diagonal: conservative, the disc never shrinks to the cells it covers)."""
        mask = np.zeros((ny, nx), dtype=bool)
        res = resolution_m
        for x, y, r0 in self._xyr:
            r = r0 + res * math.sqrt(0.5)
            c_lo = max(math.floor((x - r) / res) - ix0, 0)
            c_hi = min(math.floor((x + r) / res) - ix0 + 1, nx)
            r_lo = max(math.floor((y - r) / res) - iy0, 0)
            r_hi = min(math.floor((y + r) / res) - iy0 + 1, ny)
            if c_lo >= c_hi or r_lo >= r_hi:
                continue
            cx = (np.arange(c_lo, c_hi) + ix0 + 0.5) * res
            cy = (np.arange(r_lo, r_hi) + iy0 + 0.5) * res
            inside = np.hypot(cx[None, :] - x, cy[:, None] - y) <= r
            cell_c, cell_r = math.floor(x / res) - ix0, math.floor(y / res) - iy0
            if c_lo <= cell_c < c_hi and r_lo <= cell_r < r_hi:
                inside[cell_r - r_lo, cell_c - c_lo] = True
            mask[r_lo:r_hi, c_lo:c_hi] |= inside
        return mask


# --------------------------------------------------------------------------- global costmap


def build_costmap(
    trinary: npt.ArrayLike,
    ix0: int,
    iy0: int,
    config: NavConfig,
    hazards: HazardLayer | None = None,
    revision: int = 0,
) -> Costmap:
    """A costmap from a whole trinary grid window (-1 unknown, 0 free, 100 occupied).

    ``trinary`` is indexed ``[iy - iy0, ix - ix0]`` at ``config.resolution_m`` (the output of
    ``OccupancyGrid.trinary(window)`` with ``window.ix0, window.iy0``).
    """
    grid = _check_trinary(trinary)
    ny, nx = grid.shape
    res = config.resolution_m
    obstacle = grid == GRID_OCCUPIED
    if hazards is not None and len(hazards):
        obstacle |= hazards.rasterise(ix0, iy0, nx, ny, res)
    cost, clearance, wall = _cost_layers(obstacle, grid == GRID_UNKNOWN, res, config)
    return Costmap(cost, int(ix0), int(iy0), res, clearance, revision, wall)


def _check_trinary(trinary: npt.ArrayLike) -> Int8Array:
    grid = np.asarray(trinary)
    if grid.ndim != 2:
        raise ValueError(f"a trinary grid must be 2-D [iy, ix], got shape {grid.shape}")
    if grid.dtype != np.int8:
        if not np.isin(grid, (GRID_UNKNOWN, GRID_FREE, GRID_OCCUPIED)).all():
            raise ValueError("a trinary grid holds only -1 (unknown), 0 (free), 100 (occupied)")
        grid = grid.astype(np.int8)
    return grid


@dataclass(frozen=True, slots=True)
class MapPatch:
    """A window of the SLAM grid in trinary form, handed to ``GlobalCostmap.paste``."""

    ix0: int
    iy0: int
    resolution_m: float
    values: Int8Array  # [iy - iy0, ix - ix0]: -1 unknown, 0 free, 100 occupied

    @classmethod
    def from_grid(cls, grid: object, window: object | None = None) -> MapPatch:
        """From an ``OccupancyGrid`` and one of its ``GridWindow`` (default: everything)."""
        from ..slam.grid import GridWindow, OccupancyGrid

        if not isinstance(grid, OccupancyGrid):
            raise TypeError(f"expected an OccupancyGrid, got {type(grid).__name__}")
        win = grid.full_window() if window is None else window
        if not isinstance(win, GridWindow):
            raise TypeError(f"expected a GridWindow, got {type(win).__name__}")
        return cls(win.ix0, win.iy0, win.resolution_m, grid.trinary(win))


@dataclass
class _Box:
    """A cell box in global indices, end exclusive."""

    ix0: int
    iy0: int
    ix1: int
    iy1: int

    def union(self, other: _Box) -> _Box:
        return _Box(
            min(self.ix0, other.ix0),
            min(self.iy0, other.iy0),
            max(self.ix1, other.ix1),
            max(self.iy1, other.iy1),
        )


class GlobalCostmap:
    """The static layer (a copy of the SLAM grid's trinary map) plus hazards, inflated.

    ``paste(patch)`` copies a window of the grid in (growing the arrays when it reaches
    outside them) and marks it dirty; new hazards mark their surroundings dirty.
    ``costmap()`` re-inflates the dirty box (padded by the inflation radius) and returns an
    immutable snapshot, the same object while nothing changed. So a task can paste the
    window around the robot every few seconds and pay for that window only.

    ``mark_floor(xy)`` records floor the robot's body has stood on: such a cell the map
    holds as unknown (the laser never sees the floor under and behind the robot, at the
    start pose above all) is free, in this paste and every later one. It never clears a
    cell the map holds as occupied.
    """

    def __init__(self, config: NavConfig, hazards: HazardLayer) -> None:
        self.config = config
        self.hazards = hazards
        self._trinary = np.zeros((0, 0), dtype=np.int8)
        self._floor = np.zeros((0, 0), dtype=np.bool_)  # stood on (mark_floor)
        self._cost = np.zeros((0, 0), dtype=np.uint8)
        self._clearance = np.zeros((0, 0), dtype=np.float32)
        self._wall = np.zeros((0, 0), dtype=np.float32)
        self._ix0 = 0
        self._iy0 = 0
        self._dirty: _Box | None = None
        self._hazard_count = 0
        self._hazard_generation = hazards.generation
        self._snapshot: Costmap | None = None
        self._revision = 0

    @property
    def has_map(self) -> bool:
        return self._trinary.size > 0

    def paste(self, patch: MapPatch) -> None:
        """Copy a trinary window of the grid in; cells outside it keep their values."""
        if not math.isclose(patch.resolution_m, self.config.resolution_m, rel_tol=1e-9):
            raise ValueError(
                f"map patch resolution {patch.resolution_m} m differs from the costmap's "
                f"{self.config.resolution_m} m"
            )
        values = _check_trinary(patch.values)
        ny, nx = values.shape
        if nx == 0 or ny == 0:
            return
        box = _Box(patch.ix0, patch.iy0, patch.ix0 + nx, patch.iy0 + ny)
        grew = self._grow_to(box)
        r0, c0 = box.iy0 - self._iy0, box.ix0 - self._ix0
        window = (slice(r0, r0 + ny), slice(c0, c0 + nx))
        new = np.where(self._floor[window] & (values == GRID_UNKNOWN), GRID_FREE, values)
        if grew:
            self._trinary[window] = new
            self._mark_dirty(box)  # the new cells' layers were never worked out
            return
        # only the cells that changed need their layers worked out again (a cell's cost
        # depends on the map within the inflation reach, which the rebuild pads by): a
        # 12 m window pasted every few seconds mostly repeats what the costmap holds
        rows, cols = np.nonzero(new != self._trinary[window])
        if not len(rows):
            return
        self._trinary[window] = new
        self._mark_dirty(
            _Box(
                box.ix0 + int(cols.min()),
                box.iy0 + int(rows.min()),
                box.ix0 + int(cols.max()) + 1,
                box.iy0 + int(rows.max()) + 1,
            )
        )

    def mark_floor(self, xy: npt.ArrayLike) -> None:
        """Points (n, 2, map frame) of floor the robot's body has stood on (see the class).
        Points outside the map so far are left out."""
        pts = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        pts = pts[np.isfinite(pts[:, 0]) & np.isfinite(pts[:, 1])]
        res = self.config.resolution_m
        ix = np.floor(pts[:, 0] / res).astype(np.int64)
        iy = np.floor(pts[:, 1] / res).astype(np.int64)
        self._mark_floor_cells(ix, iy)

    def _mark_floor_cells(self, ix: IntArray, iy: IntArray) -> None:
        ny, nx = self._trinary.shape
        ix, iy = ix - self._ix0, iy - self._iy0
        inside = (ix >= 0) & (ix < nx) & (iy >= 0) & (iy < ny)
        ix, iy = ix[inside], iy[inside]
        self._floor[iy, ix] = True
        unseen = self._trinary[iy, ix] == GRID_UNKNOWN
        if unseen.any():
            ux, uy = ix[unseen], iy[unseen]
            self._trinary[uy, ux] = GRID_FREE
            self._mark_dirty(
                _Box(
                    int(ux.min()) + self._ix0,
                    int(uy.min()) + self._iy0,
                    int(ux.max()) + self._ix0 + 1,
                    int(uy.max()) + self._iy0 + 1,
                )
            )

    def replace(self, patch: MapPatch) -> None:
        """Forget the static layer and take this window as the whole map; the floor
        stood on (``mark_floor``) stays."""
        floor_iy, floor_ix = np.nonzero(self._floor)
        floor_ix, floor_iy = floor_ix + self._ix0, floor_iy + self._iy0
        self._trinary = np.zeros((0, 0), dtype=np.int8)
        self._floor = np.zeros((0, 0), dtype=np.bool_)
        self._cost = np.zeros((0, 0), dtype=np.uint8)
        self._clearance = np.zeros((0, 0), dtype=np.float32)
        self._wall = np.zeros((0, 0), dtype=np.float32)
        self._dirty = None
        self.paste(patch)
        self._mark_floor_cells(floor_ix, floor_iy)

    def _grow_to(self, box: _Box) -> bool:
        """Make the arrays cover ``box``; whether they had to grow."""
        ny, nx = self._trinary.shape
        if nx and ny:
            have = _Box(self._ix0, self._iy0, self._ix0 + nx, self._iy0 + ny)
            if (
                box.ix0 >= have.ix0
                and box.iy0 >= have.iy0
                and box.ix1 <= have.ix1
                and box.iy1 <= have.iy1
            ):
                return False
            need = have.union(box)
        else:
            need = box
        g = GROW_CELLS
        new = _Box(
            (need.ix0 // g - (1 if nx else 0)) * g,
            (need.iy0 // g - (1 if ny else 0)) * g,
            (-(-need.ix1 // g) + (1 if nx else 0)) * g,
            (-(-need.iy1 // g) + (1 if ny else 0)) * g,
        )
        shape = (new.iy1 - new.iy0, new.ix1 - new.ix0)
        trinary = np.full(shape, GRID_UNKNOWN, dtype=np.int8)
        floor = np.zeros(shape, dtype=np.bool_)
        cost = np.full(shape, COST_UNKNOWN, dtype=np.uint8)
        clearance = np.zeros(shape, np.float32)  # unknown: nothing is known to be clear
        wall = np.full(shape, self.config.inflation_radius_m + self.config.resolution_m, np.float32)
        if nx and ny:
            old = (
                slice(self._iy0 - new.iy0, self._iy0 - new.iy0 + ny),
                slice(self._ix0 - new.ix0, self._ix0 - new.ix0 + nx),
            )
            trinary[old] = self._trinary
            floor[old] = self._floor
            cost[old] = self._cost
            clearance[old] = self._clearance
            wall[old] = self._wall
        self._trinary, self._floor = trinary, floor
        self._cost, self._clearance, self._wall = cost, clearance, wall
        self._ix0, self._iy0 = new.ix0, new.iy0
        self._snapshot = None
        return True

    def _mark_dirty(self, box: _Box) -> None:
        self._dirty = box if self._dirty is None else self._dirty.union(box)

    def _take_hazards(self) -> None:
        hazards = self.hazards
        if hazards.generation != self._hazard_generation:
            self._hazard_generation = hazards.generation
            self._hazard_count = 0
            ny, nx = self._trinary.shape
            self._mark_dirty(_Box(self._ix0, self._iy0, self._ix0 + nx, self._iy0 + ny))
        res = self.config.resolution_m
        for hazard in hazards.since(self._hazard_count):
            r = hazard.radius_m + res
            self._mark_dirty(
                _Box(
                    math.floor((hazard.x - r) / res),
                    math.floor((hazard.y - r) / res),
                    math.floor((hazard.x + r) / res) + 1,
                    math.floor((hazard.y + r) / res) + 1,
                )
            )
        self._hazard_count = len(hazards)

    def costmap(self) -> Costmap | None:
        """The current costmap (None before the first paste); re-inflates what changed."""
        if not self.has_map:
            return None
        self._take_hazards()
        if self._dirty is not None:
            self._rebuild(self._dirty)
            self._dirty = None
            self._snapshot = None
        if self._snapshot is None:
            self._revision += 1
            self._snapshot = Costmap(
                self._cost.copy(),
                self._ix0,
                self._iy0,
                self.config.resolution_m,
                self._clearance.copy(),
                self._revision,
                self._wall.copy(),
            )
        return self._snapshot

    def _rebuild(self, box: _Box) -> None:
        res = self.config.resolution_m
        pad = math.ceil(self.config.inflation_radius_m / res) + 2
        ny, nx = self._trinary.shape
        # rewritten: the dirty box grown by the inflation reach; read: that grown again
        ir0, ir1 = max(box.iy0 - self._iy0 - pad, 0), min(box.iy1 - self._iy0 + pad, ny)
        ic0, ic1 = max(box.ix0 - self._ix0 - pad, 0), min(box.ix1 - self._ix0 + pad, nx)
        pr0, pr1 = max(ir0 - pad, 0), min(ir1 + pad, ny)
        pc0, pc1 = max(ic0 - pad, 0), min(ic1 + pad, nx)
        grid = self._trinary[pr0:pr1, pc0:pc1]
        obstacle = grid == GRID_OCCUPIED
        if len(self.hazards):
            obstacle |= self.hazards.rasterise(
                self._ix0 + pc0, self._iy0 + pr0, pc1 - pc0, pr1 - pr0, res
            )
        cost, clearance, wall = _cost_layers(obstacle, grid == GRID_UNKNOWN, res, self.config)
        inner = (slice(ir0 - pr0, ir1 - pr0), slice(ic0 - pc0, ic1 - pc0))
        self._cost[ir0:ir1, ic0:ic1] = cost[inner]
        self._clearance[ir0:ir1, ic0:ic1] = clearance[inner]
        self._wall[ir0:ir1, ic0:ic1] = wall[inner]


def footprint_points(
    pose: tuple[float, float, float],
    front_m: float,
    rear_m: float,
    half_width_m: float,
    step_m: float,
) -> FloatArray:
    """Points (n, 2, map frame) every ``step_m`` over the footprint rectangle at ``pose``
    (``front_m`` ahead of base_link, ``rear_m`` behind, ``half_width_m`` either side)."""
    return place_lattice(pose, footprint_lattice(front_m, rear_m, half_width_m, step_m))


def footprint_lattice(
    front_m: float, rear_m: float, half_width_m: float, step_m: float
) -> FloatArray:
    """``footprint_points``' rectangle in base_link (n, 2): worked out once by a caller
    that places the same footprint every control step (``place_lattice``)."""
    xs = np.arange(-rear_m, front_m + 1e-9, step_m)
    ys = np.arange(-half_width_m, half_width_m + 1e-9, step_m)
    bx, by = np.meshgrid(xs, ys)
    return np.column_stack([bx.ravel(), by.ravel()])


def place_lattice(pose: tuple[float, float, float], lattice: FloatArray) -> FloatArray:
    """Base_link points (n, 2) at ``pose``, in the map frame."""
    c, s = math.cos(pose[2]), math.sin(pose[2])
    bx, by = lattice[:, 0], lattice[:, 1]
    out = np.empty((len(lattice), 2))
    out[:, 0] = pose[0] + c * bx - s * by
    out[:, 1] = pose[1] + s * bx + c * by
    return out


def place_at_poses(poses: FloatArray, body_xy: FloatArray) -> FloatArray:
    """Base_link points (m, 2) at each of ``poses`` (n, 3), in the map frame: (n * m, 2),
    pose by pose (``place_lattice`` for many poses at once)."""
    c, s = np.cos(poses[:, 2]), np.sin(poses[:, 2])
    px, py = body_xy[:, 0], body_xy[:, 1]
    out = np.empty((len(poses), len(body_xy), 2))
    out[:, :, 0] = poses[:, None, 0] + c[:, None] * px[None, :] - s[:, None] * py[None, :]
    out[:, :, 1] = poses[:, None, 1] + s[:, None] * px[None, :] + c[:, None] * py[None, :]
    return out.reshape(-1, 2)


class DrivenFloor:
    """Floor known to hold the robot: cells its footprint has covered and cells the arm's
    floor sensor has seen (map frame, ``resolution_m`` cells in a set). The arm senses
    holes only ahead, so backing up is safe only over this floor."""

    def __init__(self, resolution_m: float) -> None:
        self.resolution_m = resolution_m
        self._cells: set[int] = set()

    def __len__(self) -> int:
        return len(self._cells)

    def _keys(self, xy: FloatArray) -> list[int]:
        qx = np.floor(xy[:, 0] / self.resolution_m).astype(np.int64)
        qy = np.floor(xy[:, 1] / self.resolution_m).astype(np.int64)
        return ((qx << 32) ^ (qy & 0xFFFFFFFF)).tolist()

    def add_points(self, xy: npt.ArrayLike) -> list[int]:
        """Mark the cells under points (n, 2; non-finite ones are left out); returns the
        cells' keys, for ``add_cells`` of another floor of the same resolution."""
        pts = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        finite = np.isfinite(pts[:, 0]) & np.isfinite(pts[:, 1])
        keys = self._keys(pts if finite.all() else pts[finite])
        self._cells.update(keys)
        return keys

    def add_cells(self, keys: list[int]) -> None:
        """Mark cells by the keys another floor's ``add_points`` returned."""
        self._cells.update(keys)

    def add_footprint(
        self, pose: tuple[float, float, float], front_m: float, rear_m: float, half_width_m: float
    ) -> None:
        """Mark the cells under the footprint rectangle at ``pose``."""
        points = footprint_points(pose, front_m, rear_m, half_width_m, self.resolution_m / 2.0)
        self._cells.update(self._keys(points))

    def contains(self, xy: npt.ArrayLike) -> BoolArray:
        pts = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        return np.array([k in self._cells for k in self._keys(pts)], dtype=bool)

    def clear(self) -> None:
        self._cells.clear()


# --------------------------------------------------------------------------- local costmap


@dataclass
class _Voxels:
    """One averaged laser point per voxel: its key, mean position, weight, newest stamp."""

    keys: npt.NDArray[np.int64] = field(default_factory=lambda: np.zeros(0, np.int64))
    xy: FloatArray = field(default_factory=lambda: np.zeros((0, 2)))
    weight: FloatArray = field(default_factory=lambda: np.zeros(0))
    stamp_s: FloatArray = field(default_factory=lambda: np.zeros(0))


#: A voxel's mean forgets slowly after this many observations (a running average).
VOXEL_MAX_WEIGHT = 20.0


def _voxel_keys(xy: FloatArray) -> npt.NDArray[np.int64]:
    qx = np.floor(xy[:, 0] / VOXEL_M).astype(np.int64)
    qy = np.floor(xy[:, 1] / VOXEL_M).astype(np.int64)
    return (qx << 32) ^ (qy & 0xFFFFFFFF)


def _unique_inverse(keys: npt.NDArray[np.int64]) -> tuple[npt.NDArray[np.int64], IntArray]:
    """``np.unique(keys, return_inverse=True)``, the same arrays, by a stable sort: the
    kept voxels' keys come sorted, so it merges the new points' keys in (np.unique's
    quicksort starts over, at twice the cost)."""
    order = np.argsort(keys, kind="stable")
    ordered = keys[order]
    first = np.ones(len(keys), dtype=bool)
    np.not_equal(ordered[1:], ordered[:-1], out=first[1:])
    inverse = np.empty(len(keys), dtype=np.intp)
    inverse[order] = np.cumsum(first) - 1
    return ordered[first], inverse


def _merge_voxels(xy: FloatArray, weight: FloatArray, stamp_s: FloatArray) -> _Voxels:
    """One point per voxel: the weighted mean of the points in it (repeated views
    average the laser noise out instead of piling up noisy extremes), their total weight
    (capped: a running average) and the newest stamp."""
    unique, inverse = _unique_inverse(_voxel_keys(xy))
    total = np.bincount(inverse, weights=weight, minlength=len(unique))
    mean = np.empty((len(unique), 2))
    mean[:, 0] = np.bincount(inverse, weights=weight * xy[:, 0], minlength=len(unique)) / total
    mean[:, 1] = np.bincount(inverse, weights=weight * xy[:, 1], minlength=len(unique)) / total
    newest = np.full(len(unique), -np.inf)
    np.maximum.at(newest, inverse, stamp_s)
    return _Voxels(unique, mean, np.minimum(total, VOXEL_MAX_WEIGHT), newest)


def _smoothed_ranges(r: FloatArray, valid: BoolArray, half: int, edge_jump_m: float) -> FloatArray:
    """``scan_end_points``' smoothing of ``r`` (NaN where not ``valid``): the window of
    ``2 * half + 1`` beams' largest, smallest, sum and count, as running maxima and sums
    of shifted slices (one pass per window offset; ``nanmax`` and friends over a sliding
    window view cost three times as much)."""
    m = len(r) - 2 * half
    high = np.where(valid, r, -np.inf)
    low = np.where(valid, r, np.inf)
    zeroed = np.where(valid, r, 0.0)
    top, bottom, total = high[:m].copy(), low[:m].copy(), zeroed[:m].copy()
    count = valid[:m].astype(np.intp)
    for k in range(1, 2 * half + 1):
        np.maximum(top, high[k : k + m], out=top)
        np.minimum(bottom, low[k : k + m], out=bottom)
        total += zeroed[k : k + m]
        count += valid[k : k + m]
    centre = r[half:-half]
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = total / count
        ok = valid[half:-half] & (count > half) & (top - bottom <= edge_jump_m + 0.03 * centre)
    smoothed = np.full_like(r, np.nan)  # the scan's first and last beams are dropped
    smoothed[half:-half] = np.where(ok, mean, centre)
    return smoothed


def scan_end_points(
    ranges_m: npt.ArrayLike,
    angles_rad: npt.ArrayLike,
    laser_pose: tuple[float, float, float],
    *,
    min_range_m: float = 0.02,
    max_range_m: float = 5.6,
    smooth_beams: int = 7,
    edge_jump_m: float = 0.06,
) -> FloatArray:
    """Map-frame end points ``(k, 2)`` of one scan's usable beams, for the local costmap.

    ``laser_pose`` is the scanner's pose in the map frame, ``angles_rad`` the beam angles in
    the laser frame. Each range is replaced by the mean of the ``smooth_beams`` around it
    where more than half of them are valid and those lie within ``edge_jump_m`` (+3 % of
    the range) of each other: the scanner's ~1 cm noise would otherwise make the *nearest*
    point, which is what clearance measures, 2 cm too close, and a 0.30 m duct too narrow
    to turn in.
    Edges (jumps), dropouts and the scan's ends keep their raw range.
    """
    r = np.asarray(ranges_m, dtype=np.float64).reshape(-1)
    a = np.asarray(angles_rad, dtype=np.float64).reshape(-1)
    if r.shape != a.shape:
        raise ValueError(f"{len(r)} ranges but {len(a)} beam angles")
    with np.errstate(invalid="ignore"):
        valid = np.isfinite(r) & (r >= min_range_m) & (r <= max_range_m)
    r = np.where(valid, r, np.nan)
    half = smooth_beams // 2
    if half > 0 and len(r) > 2 * half:
        r = _smoothed_ranges(r, valid, half, edge_jump_m)
    keep = np.isfinite(r)
    x, y, yaw = laser_pose
    theta = yaw + a[keep]
    return np.column_stack([x + r[keep] * np.cos(theta), y + r[keep] * np.sin(theta)])


#: A kept point this far (or more) in front of a new return at its bearing is cleared. Wide
#: enough (several noise sigmas) that clearing does not bias walls outwards by removing
#: only the inner half of their noisy points.
CLEAR_TOLERANCE_M = 0.03
#: Bearings farther than this from every new return are not judged (gaps, dropouts).
CLEAR_BEARING_RAD = 0.01


def _within_box(xy: FloatArray, centre: FloatArray, half_m: float) -> BoolArray:
    """Which points (n, 2) lie within ``half_m`` of ``centre`` on both axes (NaN and inf
    never do); column by column, as numpy is slow over rows of two."""
    inside = np.abs(xy[:, 0] - centre[0]) <= half_m
    inside &= np.abs(xy[:, 1] - centre[1]) <= half_m
    return inside


def _seen_through(origin: FloatArray, new_xy: FloatArray, old_xy: FloatArray) -> BoolArray:
    """Which old points lie in free space according to a new scan from ``origin``: the
    new range at their bearing (interpolated between the two nearest returns) is longer
    than theirs by ``CLEAR_TOLERANCE_M``."""
    nx, ny = new_xy[:, 0] - origin[0], new_xy[:, 1] - origin[1]
    bearing = np.arctan2(ny, nx)
    order = np.argsort(bearing)
    bearing, rng = bearing[order], np.hypot(nx[order], ny[order])
    ox, oy = old_xy[:, 0] - origin[0], old_xy[:, 1] - origin[1]
    b_old = np.arctan2(oy, ox)
    r_old = np.hypot(ox, oy)
    j = np.clip(np.searchsorted(bearing, b_old), 1, len(bearing) - 1)
    b0, b1 = bearing[j - 1], bearing[j]
    near = (b_old >= b0) & (b_old <= b1)
    near &= (b_old - b0 <= CLEAR_BEARING_RAD) & (b1 - b_old <= CLEAR_BEARING_RAD)
    t = np.where(b1 > b0, (b_old - b0) / np.maximum(b1 - b0, 1e-12), 0.0)
    r_new = rng[j - 1] + (rng[j] - rng[j - 1]) * t
    return np.asarray(near & (r_old < r_new - CLEAR_TOLERANCE_M), dtype=bool)


class LocalCostmap:
    """Rolling window around the robot from recent laser end points (map frame).

    ``add_points`` keeps one point per 1 cm voxel (the newest) and drops what is older than
    ``local_history_s`` or outside the window around the last centre; ``build`` makes the
    costmap around a centre: clearance = exact distance from each cell centre to the
    nearest kept point or hazard disc, cost = its inflation, cells holding a point lethal.
    ``clear`` empties the obstacle points (a recovery), never the hazards.
    """

    def __init__(self, config: NavConfig, hazards: HazardLayer) -> None:
        self.config = config
        self.hazards = hazards
        self._voxels = _Voxels()
        self._tree: cKDTree | None = None
        self._tree_points = np.zeros((0, 2))
        self.costmap: Costmap | None = None
        self._revision = 0
        self._built_hazards = hazards.revision  # the hazard layer the costmap holds

    @property
    def point_count(self) -> int:
        return len(self._voxels.keys)

    def points(self) -> FloatArray:
        return self._voxels.xy

    @property
    def hazards_changed(self) -> bool:
        """Whether a hazard was marked since the costmap was built (it is then stale)."""
        return self.costmap is not None and self._built_hazards != self.hazards.revision

    def clear(self, centre_xy: npt.ArrayLike | None = None, keep_within_m: float = 0.0) -> None:
        """Forget the laser points (the obstacle layer) farther than ``keep_within_m`` from
        ``centre_xy`` (all of them without a centre); hazards stay. Keep the robot's
        surroundings when clearing: the scanner cannot see behind the robot."""
        v = self._voxels
        if centre_xy is None or keep_within_m <= 0.0 or not len(v.keys):
            self._voxels = _Voxels()
        else:
            c = np.asarray(centre_xy, dtype=np.float64).reshape(2)
            near = np.hypot(v.xy[:, 0] - c[0], v.xy[:, 1] - c[1]) <= keep_within_m
            self._voxels = _Voxels(v.keys[near], v.xy[near], v.weight[near], v.stamp_s[near])
        self._tree = None
        self._tree_points = np.zeros((0, 2))

    def add_points(
        self,
        stamp_s: float,
        points_xy: npt.ArrayLike,
        centre_xy: npt.ArrayLike,
        origin_xy: npt.ArrayLike | None = None,
    ) -> None:
        """Add one scan's end points (map frame, (n, 2); non-finite rows are ignored).

        With the scanner's position ``origin_xy``, kept points that this scan sees through
        (more than ``CLEAR_TOLERANCE_M`` in front of its return at that bearing) are
        dropped: the raytrace clearing of costmap_2d's obstacle layer, which also keeps old
        noisy points from piling up in front of the walls.
        """
        pts = np.asarray(points_xy, dtype=np.float64).reshape(-1, 2)
        centre = np.asarray(centre_xy, dtype=np.float64).reshape(2)
        half = self.config.local_size_m / 2.0 + self.config.inflation_radius_m
        pts = rows_where(pts, _within_box(pts, centre, half))  # never a non-finite one
        v = self._voxels
        keep = v.stamp_s >= stamp_s - self.config.local_history_s
        keep &= _within_box(v.xy, centre, half)
        kept_xy = rows_where(v.xy, keep)
        if origin_xy is not None and len(pts) >= 2 and len(kept_xy):
            origin = np.asarray(origin_xy, dtype=np.float64).reshape(2)
            seen = _seen_through(origin, pts, kept_xy)  # only the kept are judged
            keep[keep] = ~seen
            kept_xy = rows_where(kept_xy, ~seen)
        # merge: each voxel's point is the weighted mean of its observations, so repeated
        # views average the laser noise out instead of piling up noisy extremes
        self._voxels = _merge_voxels(
            np.concatenate([kept_xy, pts]),
            np.concatenate([v.weight[keep], np.ones(len(pts))]),
            np.concatenate([v.stamp_s[keep], np.full(len(pts), float(stamp_s))]),
        )
        self._tree = None

    def move_frame(self, correction: tuple[float, float, float]) -> None:
        """The map frame jumped under the kept points (a loop closure moved the map and
        the pose with it): move them rigidly by ``correction`` (x, y, yaw: new map frame
        from old, about the old origin), so the walls they stand for stay where the robot
        now thinks it is relative to them."""
        v = self._voxels
        if not len(v.keys):
            return
        self._voxels = _merge_voxels(transform_points(correction, v.xy), v.weight, v.stamp_s)
        self._tree = None

    def nearest_point_m(self, xy: npt.ArrayLike) -> FloatArray:
        """Distance from each point to the nearest kept laser point (inf when none)."""
        pts = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        tree = self._kdtree()
        if tree is None:
            return np.full(len(pts), np.inf)
        d, _ = tree.query(pts, k=1)
        return np.asarray(d, dtype=np.float64)

    def _kdtree(self) -> cKDTree | None:
        """The k-d tree of the kept points, built once per scan (on first use). Sliding
        midpoint splits, boxes not shrunk to the points and 32-point leaves build in less
        than half the time of the defaults (median splits, shrunk boxes, 16-point leaves)
        and query no slower here; nearest distances do not depend on the tree's shape.
        The tree keeps the points uncopied: a voxel set is replaced, never changed."""
        if self._tree is None and len(self._voxels.keys):
            self._tree_points = self._voxels.xy
            self._tree = cKDTree(
                self._tree_points,
                leafsize=32,
                balanced_tree=False,
                compact_nodes=False,
                copy_data=False,
            )
        return self._tree

    def build(self, centre_xy: npt.ArrayLike) -> Costmap:
        """The local costmap centred on ``centre_xy`` (also kept as ``self.costmap``): a
        dense grid of ``local_grid_size_m`` whose exact queries (``clearance_exact``)
        cover the whole rolling window of ``local_size_m``."""
        cfg = self.config
        res = cfg.local_resolution_m
        centre = np.asarray(centre_xy, dtype=np.float64).reshape(2)
        n = math.ceil(cfg.local_grid_size_m / res)
        ix0 = math.floor(centre[0] / res) - n // 2
        iy0 = math.floor(centre[1] / res) - n // 2
        cx = (np.arange(n) + ix0 + 0.5) * res
        cy = (np.arange(n) + iy0 + 0.5) * res
        cells = np.column_stack([np.tile(cx, n), np.repeat(cy, n)])
        clearance = self.exact_clearance_m(cells)
        occupied = np.zeros((n, n), dtype=bool)
        if self._kdtree() is not None:
            cols = np.floor(self._tree_points[:, 0] / res).astype(np.intp) - ix0
            rows = np.floor(self._tree_points[:, 1] / res).astype(np.intp) - iy0
            ok = (rows >= 0) & (rows < n) & (cols >= 0) & (cols < n)
            occupied[rows[ok], cols[ok]] = True
        clearance_grid = clearance.reshape(n, n).astype(np.float32)
        cost = inflate(clearance_grid, cfg)
        cost[occupied] = COST_LETHAL
        half = cfg.local_size_m / 2.0
        self._revision += 1
        self._built_hazards = self.hazards.revision
        self.costmap = Costmap(
            cost,
            ix0,
            iy0,
            res,
            clearance_grid,
            self._revision,
            exact=self.exact_clearance_m,
            exact_bounds_xy=(
                centre[0] - half,
                centre[1] - half,
                centre[0] + half,
                centre[1] + half,
            ),
        )
        return self.costmap

    def exact_clearance_m(self, xy: npt.ArrayLike) -> FloatArray:
        """Distance from each point to the nearest kept laser point (less half a voxel) or
        hazard disc, capped a little beyond the inflation radius."""
        pts = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        cap_m = self.config.inflation_radius_m + self.config.local_resolution_m
        d = np.full(len(pts), cap_m)
        tree = self._kdtree()
        if tree is not None:
            # a large query leaves out the points certainly farther than the cap from
            # every kept point: the tree finds nothing within the bound for them, and
            # they keep the cap (FAR_TEST_MIN_POINTS)
            ask = None
            if len(pts) >= FAR_TEST_MIN_POINTS:
                ask = maybe_within(pts, self._tree_points, cap_m)
            asked = pts if ask is None else rows_where(pts, ask)
            found, _ = tree.query(asked, k=1, distance_upper_bound=cap_m)
            # points are a voxel apart along a wall: a point on the wall line can be half
            # a voxel from the nearest of them, so that much is taken off (conservative:
            # at a turning robot's 0.14 m the true bound is a fraction of a millimetre, but
            # the extra 5 mm keeps it from starting turns in a 0.30 m duct, where the
            # swept circle has 7 mm to spare and the noisy points end the turn half-way)
            near_m = np.minimum(cap_m, np.maximum(found - VOXEL_M / 2.0, 0.0))
            if ask is None:
                d = near_m
            else:
                d[ask] = near_m
        if len(self.hazards):
            d = np.minimum(d, self.hazards.capped_distance_m(pts, cap_m))
        return np.asarray(d, dtype=np.float64)


def overlay_local(global_map: Costmap, local: Costmap, config: NavConfig) -> Costmap:
    """The global costmap with the local obstacles merged in (max of the costs).

    Each global cell inside the local rolling window (``local.exact_bounds_xy``, else its
    grid) takes the inflation of the local exact clearance at its centre when that is
    higher. Returns ``global_map`` itself when nothing changes, so a planner's cache stays
    valid in a static world.
    """
    res = global_map.resolution_m
    lx0, ly0, lx1, ly1 = local.exact_bounds_xy or local.bounds_xy
    ny, nx = global_map.shape
    c0 = max(math.ceil(lx0 / res) - global_map.ix0, 0)
    c1 = min(math.floor(lx1 / res) - global_map.ix0, nx)
    r0 = max(math.ceil(ly0 / res) - global_map.iy0, 0)
    r1 = min(math.floor(ly1 / res) - global_map.iy0, ny)
    if c0 >= c1 or r0 >= r1:
        return global_map
    rows, cols = np.mgrid[r0:r1, c0:c1]
    centres = global_map.centres_of(rows.ravel(), cols.ravel())
    local_clear = local.clearance_exact(centres).reshape(rows.shape)
    local_cost = inflate(local_clear, config)
    window = global_map.cost[r0:r1, c0:c1]
    known = window != COST_UNKNOWN
    raise_cost = known & (local_cost > window)
    # an unknown cell that the local map shows within the inscribed radius becomes lethal
    raise_cost |= ~known & (local_cost >= COST_INSCRIBED)
    if not raise_cost.any():
        return global_map
    cost = global_map.cost.copy()
    merged = window.copy()
    merged[raise_cost] = local_cost[raise_cost]
    cost[r0:r1, c0:c1] = merged
    clearance = global_map.clearance_m.copy()
    clearance[r0:r1, c0:c1] = np.minimum(clearance[r0:r1, c0:c1], local_clear)
    return Costmap(
        cost,
        global_map.ix0,
        global_map.iy0,
        res,
        clearance.astype(np.float32),
        global_map.revision,
        global_map.wall_clearance_m,
    )
