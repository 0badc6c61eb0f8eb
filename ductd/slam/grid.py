"""A log-odds occupancy grid that grows as the robot goes.

Storage is a dictionary of square tiles (``TILE_CELLS`` x ``TILE_CELLS`` float32 cells):
a tile exists only once a beam has touched it, so the memory follows the explored area
(a 300 m duct network is a thin ribbon), not its bounding box. Cell ``(ix, iy)`` covers
``[ix * res, (ix + 1) * res) x [iy * res, (iy + 1) * res)`` in the ``map`` frame; arrays
returned by this module are indexed ``[iy, ix]`` (row = y), with row 0 at the lowest y.

A scan update works on one dense window (the bounding box of the scan): every beam is
sampled once per cell along its major axis (a Bresenham line; ``ray_step_cells`` sets
the spacing) from the origin up to half a cell before its end point, all beams at once
(``np.repeat`` builds the sample list); a cell is updated
at most once per scan, and a cell holding an end point is never cleared by the same
scan. Beams without a return are not used to clear space by default: in a metal duct a
missing return is as often a specular reflection off a wall as open space.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]
F32Array = npt.NDArray[np.float32]
BoolArray = npt.NDArray[np.bool_]
Int8Array = npt.NDArray[np.int8]
IntArray = npt.NDArray[np.int64]

TILE_CELLS = 64

#: Trinary cell values (the ROS ``OccupancyGrid`` convention).
UNKNOWN = -1
FREE = 0
OCCUPIED = 100


@dataclass(frozen=True, slots=True)
class GridConfig:
    resolution_m: float = 0.05
    logodds_hit: float = 0.85  # p = 0.70 per hit
    logodds_miss: float = -0.40  # p = 0.40 per pass-through
    logodds_min: float = -2.0
    logodds_max: float = 3.5
    occupied_thresh: float = 0.65
    free_thresh: float = 0.196
    ray_step_cells: float = 1.0  # sample spacing along a beam's major axis, in cells
    # in one scan a cell counts as hit only when at least this share of the beam samples
    # reaching it end in it (the others pass through). Beside a wall 0.12 m away some 60
    # beams cross each cell of the row in front of it, and the 1 cm range noise puts one
    # of them short there in a third of the scans: counted as hits (share 0), that row
    # fills with occupied specks that close a 0.25 m duct for the planner, so the live
    # map the navigator reads uses 0.1 (``ductd/tasks/mapping.py``). SLAM keeps 0: a wall
    # seen at a grazing angle far ahead is crossed by more beams than end on it, and
    # losing those cells bent the 40 m duct's map. The share applies only to cells within
    # hit_share_range_m of the scan's origin, where a cell subtends many beams.
    hit_min_share: float = 0.0
    hit_share_range_m: float = 0.5

    def __post_init__(self) -> None:
        if not 0.01 <= self.resolution_m <= 0.10:
            raise ValueError(f"resolution_m must be 0.01..0.10 m, got {self.resolution_m}")
        if not self.logodds_min < 0.0 < self.logodds_max:
            raise ValueError("need logodds_min < 0 < logodds_max")
        if not 0.0 < self.ray_step_cells <= 1.0:
            raise ValueError("ray_step_cells must be in (0, 1]")
        if not 0.0 <= self.hit_min_share < 1.0:
            raise ValueError("hit_min_share must be in [0, 1)")
        if not self.hit_share_range_m >= 0.0:
            raise ValueError("hit_share_range_m must be >= 0")


@dataclass(frozen=True, slots=True)
class GridWindow:
    """A dense copy of part of the grid: ``values[iy - iy0, ix - ix0]``."""

    ix0: int
    iy0: int
    resolution_m: float
    values: F32Array

    @property
    def origin_xy(self) -> tuple[float, float]:
        """Map-frame coordinates of the lower-left corner of cell ``[0, 0]``."""
        return (self.ix0 * self.resolution_m, self.iy0 * self.resolution_m)


@dataclass(frozen=True, slots=True)
class TracedScan:
    """A scan traced through the cells (``trace_scan``): per cell of the window
    ``lo .. lo + (nx, ny)`` (``[iy, ix]``), how many beam samples passed through it and
    how many hit end points it holds. Grids with the same cell size and ray step update
    from it as from the scan (``OccupancyGrid.insert_traced``)."""

    origin: FloatArray  # (2,) map frame
    lo: npt.NDArray[np.int64]  # (2,) cell (ix, iy) of the window's corner
    passed: IntArray  # (ny, nx)
    ended: IntArray  # (ny, nx)
    resolution_m: float
    ray_step_cells: float


def trace_scan(
    origin_xy: npt.ArrayLike,
    endpoints_xy: npt.ArrayLike,
    hit: npt.ArrayLike,
    resolution_m: float,
    config: GridConfig,
) -> TracedScan | None:
    """The cells a scan's beams pass through and end in (see ``insert_scan``), over the
    bounding box of the origin and end points (a cell of margin); ``None`` without any
    usable beam. Non-finite rows are ignored."""
    origin = np.asarray(origin_xy, dtype=np.float64).reshape(2)
    ends = np.asarray(endpoints_xy, dtype=np.float64).reshape(-1, 2)
    hits = np.asarray(hit, dtype=bool).reshape(-1)
    if not np.isfinite(ends).all():
        finite = np.isfinite(ends).all(axis=1)
        ends, hits = ends[finite], hits[finite]
    if ends.shape[0] == 0 or not np.isfinite(origin).all():
        return None
    res = resolution_m
    # the extremes column by column (an (n, 2) array's reduction along its rows is slow)
    low = np.array([ends[:, 0].min(), ends[:, 1].min()])
    high = np.array([ends[:, 0].max(), ends[:, 1].max()])
    lo = np.floor(np.minimum(low, origin) / res).astype(np.int64) - 1
    hi = np.floor(np.maximum(high, origin) / res).astype(np.int64) + 2
    nx, ny = int(hi[0] - lo[0]), int(hi[1] - lo[1])
    step = config.ray_step_cells
    passed = _ray_counts(origin, ends, step, res, res * 0.5, lo, nx, ny)
    ended = _counts(ends if hits.all() else ends[hits], lo, nx, ny, res)
    return TracedScan(origin, lo, passed, ended, res, step)


def merge_traced(a: TracedScan, b: TracedScan) -> TracedScan:
    """One scan traced in two parts from the same origin (e.g. its returns, then its
    beams without one): the counts of both over the union of their windows, as if traced
    at once."""
    if not (
        np.array_equal(a.origin, b.origin)
        and a.resolution_m == b.resolution_m
        and a.ray_step_cells == b.ray_step_cells
    ):
        raise ValueError("traced parts of different scans or grids")
    lo = np.minimum(a.lo, b.lo)
    hi = np.maximum(a.lo + a.passed.shape[::-1], b.lo + b.passed.shape[::-1])
    shape = (int(hi[1] - lo[1]), int(hi[0] - lo[0]))
    passed = np.zeros(shape, dtype=np.int64)
    ended = np.zeros(shape, dtype=np.int64)
    for part in (a, b):
        dx, dy = (int(v) for v in part.lo - lo)
        h, w = part.passed.shape
        passed[dy : dy + h, dx : dx + w] += part.passed
        ended[dy : dy + h, dx : dx + w] += part.ended
    return TracedScan(a.origin, lo, passed, ended, a.resolution_m, a.ray_step_cells)


class OccupancyGrid:
    """Log-odds occupancy in tiles created on demand."""

    def __init__(self, config: GridConfig | None = None) -> None:
        self.config = config or GridConfig()
        self._tiles: dict[tuple[int, int], F32Array] = {}

    @property
    def resolution_m(self) -> float:
        return self.config.resolution_m

    @property
    def tile_count(self) -> int:
        return len(self._tiles)

    @property
    def memory_bytes(self) -> int:
        """Bytes held by the cell arrays."""
        return sum(tile.nbytes for tile in self._tiles.values())

    def clear(self) -> None:
        self._tiles.clear()

    def copy(self) -> OccupancyGrid:
        """An independent copy (the tiles' cells copied), e.g. to write from another thread."""
        out = OccupancyGrid(self.config)
        out._tiles = {key: tile.copy() for key, tile in self._tiles.items()}
        return out

    def with_config(self, config: GridConfig) -> OccupancyGrid:
        """A copy that updates by ``config`` (same cell size), e.g. a map loaded with the
        SLAM grid's settings taken back as the live map."""
        if not math.isclose(config.resolution_m, self.resolution_m, rel_tol=1e-9):
            raise ValueError(
                f"cannot take a {self.resolution_m} m grid as a {config.resolution_m} m one"
            )
        out = self.copy()
        out.config = config
        return out

    def tile_arrays(self) -> tuple[npt.NDArray[np.int64], F32Array]:
        """Every tile, for saving: keys ``(t, 2)`` (tile x, tile y) and the log-odds
        ``(t, TILE_CELLS, TILE_CELLS)`` (copies, ``[iy, ix]`` within a tile)."""
        keys = sorted(self._tiles)
        if not keys:
            empty = np.zeros((0, TILE_CELLS, TILE_CELLS), dtype=np.float32)
            return np.zeros((0, 2), dtype=np.int64), empty
        return np.array(keys, dtype=np.int64), np.stack([self._tiles[k] for k in keys])

    @classmethod
    def from_tile_arrays(
        cls, config: GridConfig, keys: npt.ArrayLike, tiles: npt.ArrayLike
    ) -> OccupancyGrid:
        """The grid ``tile_arrays`` saved (copies of the cells); shapes are checked."""
        key_rows = np.asarray(keys, dtype=np.int64).reshape(-1, 2)
        cells = np.asarray(tiles, dtype=np.float32)
        if cells.shape != (key_rows.shape[0], TILE_CELLS, TILE_CELLS):
            raise ValueError(
                f"{key_rows.shape[0]} tile keys need cells of shape "
                f"({key_rows.shape[0]}, {TILE_CELLS}, {TILE_CELLS}), got {cells.shape}"
            )
        grid = cls(config)
        grid._tiles = {(int(k[0]), int(k[1])): cells[i].copy() for i, k in enumerate(key_rows)}
        if len(grid._tiles) != key_rows.shape[0]:
            raise ValueError("duplicate tile keys")
        return grid

    def drop_tiles_beyond(self, centre_xy: npt.ArrayLike, radius_m: float) -> int:
        """Forget the tiles whose centre is farther than ``radius_m``; returns how many."""
        cx, cy = (float(v) for v in np.asarray(centre_xy, dtype=np.float64)[:2])
        tile_m = TILE_CELLS * self.resolution_m
        far = [
            key
            for key in self._tiles
            if math.hypot((key[0] + 0.5) * tile_m - cx, (key[1] + 0.5) * tile_m - cy)
            > radius_m + tile_m
        ]
        for key in far:
            del self._tiles[key]
        return len(far)

    def cells_of(self, xy: npt.ArrayLike) -> npt.NDArray[np.int64]:
        """Integer cell indices ``(n, 2)`` (ix, iy) of map-frame points ``(n, 2)``."""
        pts = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        return np.floor(pts / self.resolution_m).astype(np.int64)

    def bounds_cells(self) -> tuple[int, int, int, int]:
        """``(ix0, iy0, ix1, iy1)`` (end exclusive) of the existing tiles; zeros if empty."""
        if not self._tiles:
            return (0, 0, 0, 0)
        keys = np.array(list(self._tiles), dtype=np.int64)
        lo = keys.min(axis=0) * TILE_CELLS
        hi = (keys.max(axis=0) + 1) * TILE_CELLS
        return (int(lo[0]), int(lo[1]), int(hi[0]), int(hi[1]))

    # -- dense windows -----------------------------------------------------------------

    def window(self, ix0: int, iy0: int, nx: int, ny: int) -> GridWindow:
        """Log-odds of cells ``ix0 .. ix0 + nx``, ``iy0 .. iy0 + ny`` (0 where unseen)."""
        out = np.zeros((ny, nx), dtype=np.float32)
        for tile, (sx, sy, dx, dy, w, h) in self._overlaps(ix0, iy0, nx, ny):
            out[dy : dy + h, dx : dx + w] = tile[sy : sy + h, sx : sx + w]
        return GridWindow(ix0, iy0, self.resolution_m, out)

    def window_around(self, centre_xy: npt.ArrayLike, half_size_m: float) -> GridWindow:
        """A square window centred on a map-frame point."""
        cx, cy = (float(v) for v in np.asarray(centre_xy, dtype=np.float64)[:2])
        half = math.ceil(half_size_m / self.resolution_m)
        ix, iy = math.floor(cx / self.resolution_m), math.floor(cy / self.resolution_m)
        return self.window(ix - half, iy - half, 2 * half + 1, 2 * half + 1)

    def full_window(self) -> GridWindow:
        """Everything mapped so far, cropped to the touched tiles' bounding box."""
        ix0, iy0, ix1, iy1 = self.bounds_cells()
        return self.window(ix0, iy0, ix1 - ix0, iy1 - iy0)

    def _store(self, window: GridWindow, touched: BoolArray) -> None:
        """Write a window back; tiles are created only where ``touched`` has a cell."""
        ny, nx = window.values.shape
        for tx in range(window.ix0 // TILE_CELLS, -(-(window.ix0 + nx) // TILE_CELLS)):
            for ty in range(window.iy0 // TILE_CELLS, -(-(window.iy0 + ny) // TILE_CELLS)):
                sx, dx, w = _span(tx, window.ix0, nx)
                sy, dy, h = _span(ty, window.iy0, ny)
                tile = self._tiles.get((tx, ty))
                if tile is None:
                    if not touched[dy : dy + h, dx : dx + w].any():
                        continue
                    tile = np.zeros((TILE_CELLS, TILE_CELLS), dtype=np.float32)
                    self._tiles[(tx, ty)] = tile
                tile[sy : sy + h, sx : sx + w] = window.values[dy : dy + h, dx : dx + w]

    def _overlaps(
        self, ix0: int, iy0: int, nx: int, ny: int
    ) -> list[tuple[F32Array, tuple[int, int, int, int, int, int]]]:
        found = []
        for tx in range(ix0 // TILE_CELLS, -(-(ix0 + nx) // TILE_CELLS)):
            for ty in range(iy0 // TILE_CELLS, -(-(iy0 + ny) // TILE_CELLS)):
                tile = self._tiles.get((tx, ty))
                if tile is None:
                    continue
                sx, dx, w = _span(tx, ix0, nx)
                sy, dy, h = _span(ty, iy0, ny)
                found.append((tile, (sx, sy, dx, dy, w, h)))
        return found

    # -- updates -----------------------------------------------------------------------

    def insert_scan(
        self,
        origin_xy: npt.ArrayLike,
        endpoints_xy: npt.ArrayLike,
        hit: npt.ArrayLike,
        weight: float = 1.0,
    ) -> None:
        """Clear the cells along each beam and mark the end points of beams with ``hit``.

        ``endpoints_xy`` (n, 2) in the map frame; a beam with ``hit == False`` only
        clears space (its end point is where clearing stops). Non-finite rows are ignored.
        ``weight`` scales both log-odds steps: a keyframe standing for the several scans
        taken near it counts as that many observations.
        """
        traced = trace_scan(origin_xy, endpoints_xy, hit, self.resolution_m, self.config)
        if traced is not None:
            self.insert_traced(traced, weight)

    def insert_traced(self, traced: TracedScan, weight: float = 1.0) -> None:
        """``insert_scan`` of a scan already traced (``trace_scan``, the same cell size
        and ray step as this grid's): the same update."""
        cfg = self.config
        lo, (ny, nx) = traced.lo, traced.passed.shape
        win = self.window(int(lo[0]), int(lo[1]), nx, ny)
        passed, ended = traced.passed, traced.ended
        occupied = ended > 0
        if cfg.hit_min_share > 0.0:
            near = _near_origin(traced.origin, lo, nx, ny, self.resolution_m, cfg.hit_share_range_m)
            occupied &= ~near | (ended >= cfg.hit_min_share * (ended + passed))
        free = (passed > 0) & ~occupied
        values = win.values
        np.add(values, np.float32(weight * cfg.logodds_miss), out=values, where=free)
        np.add(values, np.float32(weight * cfg.logodds_hit), out=values, where=occupied)
        touched = free | occupied
        np.clip(values, cfg.logodds_min, cfg.logodds_max, out=values)
        self._store(win, touched)

    def mark_free(self, points_xy: npt.ArrayLike) -> None:
        """The cells holding these map-frame points are free for certain (the robot's own
        footprint: it stands there). Non-finite points are ignored."""
        pts = np.asarray(points_xy, dtype=np.float64).reshape(-1, 2)
        pts = pts[np.isfinite(pts).all(axis=1)]
        if pts.shape[0] == 0:
            return
        res = self.resolution_m
        lo = np.floor(pts.min(axis=0) / res).astype(np.int64)
        hi = np.floor(pts.max(axis=0) / res).astype(np.int64) + 1
        nx, ny = int(hi[0] - lo[0]), int(hi[1] - lo[1])
        win = self.window(int(lo[0]), int(lo[1]), nx, ny)
        cells = _mark(pts, lo, nx, ny, res)
        win.values[cells] = np.float32(self.config.logodds_min)
        self._store(win, cells)

    # -- views -------------------------------------------------------------------------

    def probability(self, window: GridWindow | None = None) -> F32Array:
        """Occupancy probability of a window (default: the whole map), 0.5 where unseen."""
        win = window if window is not None else self.full_window()
        return np.asarray(1.0 / (1.0 + np.exp(-win.values)), dtype=np.float32)

    def trinary(self, window: GridWindow | None = None) -> Int8Array:
        """``OCCUPIED`` / ``FREE`` / ``UNKNOWN`` per cell, with the config's thresholds."""
        prob = self.probability(window)
        out = np.full(prob.shape, UNKNOWN, dtype=np.int8)
        out[prob > self.config.occupied_thresh] = OCCUPIED
        out[prob < self.config.free_thresh] = FREE
        return out


def _span(tile_index: int, start: int, count: int) -> tuple[int, int, int]:
    """Overlap of tile ``tile_index`` with cells ``start .. start + count``.

    Returns (offset in the tile, offset in the window, length).
    """
    tile_lo = tile_index * TILE_CELLS
    lo = max(tile_lo, start)
    hi = min(tile_lo + TILE_CELLS, start + count)
    return lo - tile_lo, lo - start, hi - lo


def _mark(points: FloatArray, lo: npt.NDArray[np.int64], nx: int, ny: int, res: float) -> BoolArray:
    """A window-sized mask with the cells holding ``points`` set."""
    mask = np.zeros(ny * nx, dtype=bool)
    if points.shape[0]:
        cells = np.floor(points / res).astype(np.int64) - lo
        mask[cells[:, 1] * nx + cells[:, 0]] = True
    return mask.reshape(ny, nx)


def _near_origin(
    origin: FloatArray, lo: npt.NDArray[np.int64], nx: int, ny: int, res: float, range_m: float
) -> BoolArray:
    """A window-sized mask of the cells whose centre is within ``range_m`` of ``origin``."""
    cx = (np.arange(nx) + lo[0] + 0.5) * res - origin[0]
    cy = (np.arange(ny) + lo[1] + 0.5) * res - origin[1]
    return np.asarray(cx[None, :] ** 2 + cy[:, None] ** 2 <= range_m**2, dtype=bool)


def _counts(
    points: FloatArray, lo: npt.NDArray[np.int64], nx: int, ny: int, res: float
) -> IntArray:
    """How many of ``points`` each cell of a window holds."""
    if not points.shape[0]:
        return np.zeros((ny, nx), dtype=np.int64)
    cells = np.floor(points / res).astype(np.int64) - lo
    return np.bincount(cells[:, 1] * nx + cells[:, 0], minlength=ny * nx).reshape(ny, nx)


def _beam_samples(
    origin: FloatArray, ends: FloatArray, step_cells: float, res: float, stop_short_m: float
) -> tuple[FloatArray, npt.NDArray[np.int64], FloatArray]:
    """The beams' unit vectors (n, 2), their sample counts (n,) and every sample's
    distance from ``origin`` (beam after beam): see ``ray_samples``."""
    delta = ends - origin
    length = np.hypot(delta[:, 0], delta[:, 1])
    with np.errstate(invalid="ignore", divide="ignore"):
        unit = delta / length[:, None]
        step = (step_cells * res) / np.maximum(np.abs(unit[:, 0]), np.abs(unit[:, 1]))
        counts = np.floor(np.maximum(length - stop_short_m, 0.0) / step)
    counts = np.where(length > 0.0, counts, 0.0).astype(np.int64)
    first = np.cumsum(counts) - counts
    # sample k of its beam at (k + 0.5) steps (k counted exactly in float64), in place
    dist = np.arange(int(counts.sum()), dtype=np.float64)
    dist -= np.repeat(first, counts)
    dist += 0.5
    dist *= np.repeat(step, counts)
    return unit, counts, dist


def _ray_counts(
    origin: FloatArray,
    ends: FloatArray,
    step_cells: float,
    res: float,
    stop_short_m: float,
    lo: npt.NDArray[np.int64],
    nx: int,
    ny: int,
) -> IntArray:
    """``_counts(ray_samples(...), lo, nx, ny, res)`` without the (n, 2) sample array: the
    same samples, the same cells (the same floating-point operations, x and y apart),
    in half the time. At ``step_cells`` 1 a beam samples a cell at most once."""
    unit, counts, dist = _beam_samples(origin, ends, step_cells, res, stop_short_m)
    if dist.size == 0:
        return np.zeros((ny, nx), dtype=np.int64)
    cells = []  # window cell columns, then rows (whole numbers, as float64: exact)
    for axis in (0, 1):
        coord = np.repeat(unit[:, axis], counts)
        coord *= dist
        coord += origin[axis]
        coord /= res
        np.floor(coord, out=coord)
        coord -= lo[axis]
        cells.append(coord)
    flat = cells[1]
    flat *= nx
    flat += cells[0]
    return np.bincount(flat.astype(np.intp), minlength=ny * nx).reshape(ny, nx)


def ray_samples(
    origin: FloatArray, ends: FloatArray, step_cells: float, res: float, stop_short_m: float
) -> FloatArray:
    """Points along each beam from ``origin`` to ``stop_short_m`` before its end, one every
    ``step_cells`` cells along the beam's major axis (a Bresenham line at 1 cell: every
    column, or row, it crosses is visited once).

    All beams at once: sample ``k`` of beam ``b`` sits at ``origin + (k + 0.5) step_b u_b``
    with ``step_b = step_cells * res / max(|u_b.x|, |u_b.y|)``.
    """
    unit, counts, dist = _beam_samples(origin, ends, step_cells, res, stop_short_m)
    if dist.size == 0:
        return np.empty((0, 2))
    beam = np.repeat(np.arange(counts.size), counts)
    return origin + unit[beam] * dist[:, None]
