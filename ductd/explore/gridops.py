"""Grid operations shared by the explorers: clearance, components, path costs, hazard cuts.

Everything works on dense boolean masks ``[iy, ix]`` cut from the map (a ``TrinaryWindow``):

- *clearance*: the Euclidean distance transform to the occupied cells, in metres between
  cell centres (a free cell beside a wall cell has 1 cell of clearance). A free cell is
  drivable when its clearance is at least the robot's half width: with 0.05 m cells a
  0.25 m duct always keeps cells of 0.10 m clearance, a 0.12 m duct never more than 0.05 m;
- *components*: 4-connected labels (no leak through a diagonal gap in a one-cell wall);
- *path cost*: Dijkstra (``scipy.sparse.csgraph``) over an 8-connected graph of a mask
  in which a diagonal step needs both of its orthogonal neighbours in the mask (no corner
  cutting); a step costs its length, optionally scaled up near walls;
- *hazard cuts*: a hole, a low bar or a bump found by the arm ends the branch. It is
  kept as a thick line across the duct through the point where it was found,
  perpendicular to the direction the robot came from, clipped at the first wall each side,
  and written into every window as occupied.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt
from scipy import ndimage, sparse
from scipy.sparse import csgraph

from ..slam.grid import FREE, OCCUPIED, UNKNOWN
from .types import TrinaryWindow

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]
IntArray = npt.NDArray[np.int64]

FOUR = ndimage.generate_binary_structure(2, 1)
EIGHT = ndimage.generate_binary_structure(2, 2)


def cell_centres(tw: TrinaryWindow) -> tuple[FloatArray, FloatArray]:
    """Map-frame x (nx,) and y (ny,) of the window's cell centres."""
    ny, nx = tw.shape
    res = tw.resolution_m
    xs = (tw.ix0 + np.arange(nx, dtype=np.float64) + 0.5) * res
    ys = (tw.iy0 + np.arange(ny, dtype=np.float64) + 0.5) * res
    return xs, ys


def to_cell(tw: TrinaryWindow, xy: tuple[float, float]) -> tuple[int, int]:
    """Window indices ``(iy, ix)`` of a map point (possibly outside the window)."""
    res = tw.resolution_m
    return (math.floor(xy[1] / res) - tw.iy0, math.floor(xy[0] / res) - tw.ix0)


def to_xy(tw: TrinaryWindow, iy: float, ix: float) -> tuple[float, float]:
    """Map-frame centre of window cell ``(iy, ix)`` (fractional indices allowed)."""
    res = tw.resolution_m
    return ((tw.ix0 + ix + 0.5) * res, (tw.iy0 + iy + 0.5) * res)


def inside(shape: tuple[int, int], iy: int, ix: int) -> bool:
    return 0 <= iy < shape[0] and 0 <= ix < shape[1]


def clearance_m(occupied: BoolArray, resolution_m: float) -> FloatArray:
    """Distance (m) from each cell centre to the nearest occupied cell centre (inf if none).

    Unknown cells are no obstacle here (as in the navigation's costmap): a duct seen only
    at a grazing angle still has drivable cells along its middle.
    """
    if not occupied.any():
        return np.full(occupied.shape, np.inf)
    return np.asarray(ndimage.distance_transform_edt(~occupied), dtype=np.float64) * resolution_m


def component_of(mask: BoolArray, iy: int, ix: int) -> BoolArray:
    """The 4-connected component of ``mask`` holding cell ``(iy, ix)`` (empty if not in it)."""
    if not inside(mask.shape, iy, ix) or not mask[iy, ix]:
        return np.zeros(mask.shape, dtype=bool)
    labels, _ = ndimage.label(mask, structure=FOUR)
    return np.asarray(labels == labels[iy, ix])


def nearest_cell(
    mask: BoolArray, iy: float, ix: float, max_cells: float = math.inf
) -> tuple[int, int] | None:
    """The ``mask`` cell nearest (Euclidean) to ``(iy, ix)``, within ``max_cells``."""
    cells = np.argwhere(mask)
    if cells.shape[0] == 0:
        return None
    d2 = (cells[:, 0] - iy) ** 2 + (cells[:, 1] - ix) ** 2
    k = int(np.argmin(d2))
    if d2[k] > max_cells * max_cells:
        return None
    return (int(cells[k, 0]), int(cells[k, 1]))


def centred(
    drivable: BoolArray, clearance: FloatArray, cell: tuple[int, int], radius_cells: float
) -> tuple[int, int]:
    """The drivable cell of most clearance within ``radius_cells`` of ``cell`` (the goal moved
    towards the duct's centre line; the nearest such cell on ties)."""
    r = math.ceil(radius_cells)
    iy, ix = cell
    y0, y1 = max(iy - r, 0), min(iy + r + 1, drivable.shape[0])
    x0, x1 = max(ix - r, 0), min(ix + r + 1, drivable.shape[1])
    yy, xx = np.mgrid[y0:y1, x0:x1]
    d2 = (yy - iy) ** 2 + (xx - ix) ** 2
    ok = drivable[y0:y1, x0:x1] & (d2 <= radius_cells * radius_cells)
    if not ok.any():
        return cell
    score = np.where(ok, clearance[y0:y1, x0:x1] - 1e-6 * d2, -np.inf)
    k = int(np.argmax(score))
    return (int(yy.ravel()[k]), int(xx.ravel()[k]))


@dataclass(frozen=True, slots=True)
class CostGraph:
    """A Dijkstra graph over the cells of a mask; nodes are the mask's cells in row order."""

    shape: tuple[int, int]
    node_of: IntArray  # [iy, ix] -> node index, -1 outside the mask
    cells: IntArray  # node -> (iy, ix)
    graph: sparse.csr_matrix

    def node(self, iy: int, ix: int) -> int:
        if not inside(self.shape, iy, ix):
            return -1
        return int(self.node_of[iy, ix])

    def distances(self, sources: list[int], limit: float = math.inf) -> FloatArray:
        """Cost (m) from each source node to every cell, ``(len(sources), ny, nx)``; inf: none."""
        out = np.full((len(sources), *self.shape), np.inf)
        if not sources or self.cells.shape[0] == 0:
            return out
        dist = csgraph.dijkstra(self.graph, directed=True, indices=sources, limit=limit)
        dist = np.atleast_2d(dist)
        out[:, self.cells[:, 0], self.cells[:, 1]] = dist
        return out

    def path(self, source: int, target: int, limit: float = math.inf) -> IntArray | None:
        """Cells ``(k, 2)`` (iy, ix) of the cheapest path from ``source`` to ``target``."""
        if source < 0 or target < 0:
            return None
        dist, pred = csgraph.dijkstra(
            self.graph, directed=True, indices=source, return_predecessors=True, limit=limit
        )
        if not math.isfinite(dist[target]):
            return None
        nodes = [target]
        while nodes[-1] != source:
            nodes.append(int(pred[nodes[-1]]))
        return self.cells[np.array(nodes[::-1])]


def cost_graph(
    mask: BoolArray, resolution_m: float, cell_cost: FloatArray | None = None
) -> CostGraph:
    """8-connected graph of ``mask``; a step costs its length x mean of its two cells' factors.

    ``cell_cost`` (same shape, >= 1) scales the steps into a cell (e.g. near walls).
    """
    ny, nx = mask.shape
    node_of = np.full(mask.shape, -1, dtype=np.int64)
    cells = np.argwhere(mask)
    node_of[cells[:, 0], cells[:, 1]] = np.arange(cells.shape[0])
    factor = np.ones(mask.shape) if cell_cost is None else cell_cost
    cy, cx = cells[:, 0], cells[:, 1]
    rows, cols, weights = [], [], []
    for dy, dx in ((0, 1), (1, 0), (1, 1), (1, -1)):
        ty, tx = cy + dy, cx + dx
        ok = (ty < ny) & (tx >= 0) & (tx < nx)
        ok[ok] = mask[ty[ok], tx[ok]]
        if dy and dx:  # diagonal: both orthogonal neighbours must be in the mask too
            ok[ok] = mask[cy[ok] + dy, cx[ok]] & mask[cy[ok], cx[ok] + dx]
        ay, ax, by, bx = cy[ok], cx[ok], ty[ok], tx[ok]
        step = resolution_m * (math.sqrt(2.0) if dy and dx else 1.0)
        w = step * 0.5 * (factor[ay, ax] + factor[by, bx])
        na, nb = node_of[ay, ax], node_of[by, bx]
        rows += [na, nb]
        cols += [nb, na]
        weights += [w, w]
    n = cells.shape[0]
    if rows:
        graph = sparse.csr_matrix(
            (np.concatenate(weights), (np.concatenate(rows), np.concatenate(cols))), shape=(n, n)
        )
    else:
        graph = sparse.csr_matrix((n, n))
    return CostGraph((ny, nx), node_of, cells.astype(np.int64), graph)


def wall_cost(clearance: FloatArray, min_clearance_m: float, weight: float = 3.0) -> FloatArray:
    """Step factor >= 1 that grows as clearance falls towards the robot's half width.

    Keeps paths near the duct's centre line (as the navigation's inflation does).
    """
    extra = np.clip(min_clearance_m * 2.0 - clearance, 0.0, None) / max(min_clearance_m, 1e-6)
    return 1.0 + weight * extra


def frontier_mask(
    free: BoolArray,
    unknown: BoolArray,
    occupied: BoolArray | None = None,
    open_cells: float = 2.0,
    wall_gap_cells: int = 2,
) -> BoolArray:
    """Free cells with a 4-neighbour in *open* unknown space.

    With ``occupied`` given, walls are first mended (``mended_walls``: gaps of up to
    ``wall_gap_cells`` in a straight wall line closed) and an unknown cell is open only if
    it lies at least ``open_cells`` cells from every wall cell: room for the robot. A wall
    line pierced by grazing beams leaves free cells beside unknown cells *in* the wall (or
    just behind it); those are not a way into unexplored duct, while the mouth of an unseen
    branch (at least a duct wide) or the unseen stretch of a duct ahead is.
    """
    if occupied is None:
        return free & ndimage.binary_dilation(unknown, structure=FOUR)
    walls = mended_walls(occupied, wall_gap_cells) & ~free  # free space is never sealed
    target = open_unknown(unknown, walls, open_cells)
    return free & ndimage.binary_dilation(target, structure=FOUR)


def mended_walls(occupied: BoolArray, gap_cells: int = 2) -> BoolArray:
    """Occupied cells plus gaps of up to ``gap_cells`` in straight wall lines (a closing
    along rows and along columns). Callers keep free cells free: the closing also bridges
    the two walls of a narrow duct, whose free inside must stay open."""
    if gap_cells <= 0:
        return occupied
    row = np.ones((1, gap_cells + 2), dtype=bool)
    rows = ndimage.binary_closing(occupied, structure=row, border_value=0)
    cols = ndimage.binary_closing(occupied, structure=row.T, border_value=0)
    return occupied | rows | cols


def open_unknown(
    unknown: BoolArray, occupied: BoolArray | None, open_cells: float = 2.0
) -> BoolArray:
    """Unknown cells at least ``open_cells`` from every occupied cell (see ``frontier_mask``)."""
    if occupied is None or not occupied.any():
        return unknown
    return unknown & (ndimage.distance_transform_edt(~occupied) >= open_cells)


# ------------------------------------------------------------------------------ hazards


@dataclass(slots=True)
class HazardCut:
    """A branch-ending hazard: a line across the duct through ``(x_m, y_m)``.

    ``across_rad`` is the line's direction (perpendicular to the way the robot came); None
    until it is known, when the hazard is kept as a disc of ``disc_m`` instead.
    """

    kind: str
    x_m: float
    y_m: float
    across_rad: float | None = None


@dataclass
class HazardCuts:
    """Every hazard found so far, written into windows as occupied cells.

    A hazard is reported where the arm found it; the direction the robot came from is
    taken at the next decision, from the pose the robot stopped at (it faces the hazard):
    ``orient(pose)``. The reports themselves carry no heading, and the pose of the previous
    decision can be far away and around corners.
    """

    half_length_m: float = 0.65  # more than the widest duct's half width plus an offset
    disc_m: float = 0.25  # an unoriented hazard's radius
    orient_within_m: float = 0.8
    cuts: list[HazardCut] = field(default_factory=list)

    def add(
        self, kind: str, x_m: float, y_m: float, approach_rad: float | None = None
    ) -> HazardCut:
        across = None if approach_rad is None else approach_rad + math.pi / 2.0
        cut = HazardCut(kind, float(x_m), float(y_m), across)
        self.cuts.append(cut)
        return cut

    def orient(self, pose_xy_yaw: tuple[float, float, float]) -> None:
        """Give unoriented hazards near the robot the direction from the robot to them."""
        x, y, yaw = pose_xy_yaw
        for cut in self.cuts:
            if cut.across_rad is not None:
                continue
            d = math.hypot(cut.x_m - x, cut.y_m - y)
            if d <= self.orient_within_m:
                approach = math.atan2(cut.y_m - y, cut.x_m - x) if d > 0.05 else yaw
                cut.across_rad = approach + math.pi / 2.0

    def __len__(self) -> int:
        return len(self.cuts)

    def apply(self, tw: TrinaryWindow) -> TrinaryWindow:
        """A copy of ``tw`` with every cut that touches it set occupied."""
        if not self.cuts:
            return tw
        res = tw.resolution_m
        ny, nx = tw.shape
        x0, y0 = tw.origin_xy
        margin = self.half_length_m + res
        near = [
            c
            for c in self.cuts
            if x0 - margin <= c.x_m <= x0 + nx * res + margin
            and y0 - margin <= c.y_m <= y0 + ny * res + margin
        ]
        if not near:
            return tw
        values = tw.values.copy()
        blocked = np.zeros(tw.shape, dtype=bool)
        steps = np.arange(0.0, self.half_length_m, res * 0.25)
        xs, ys = cell_centres(tw)
        for cut in near:
            if cut.across_rad is None:
                disc = (xs[None, :] - cut.x_m) ** 2 + (ys[:, None] - cut.y_m) ** 2
                blocked |= disc <= self.disc_m**2
                continue
            for sign in (1.0, -1.0):
                ux, uy = sign * math.cos(cut.across_rad), sign * math.sin(cut.across_rad)
                iy = np.floor((cut.y_m + uy * steps) / res).astype(np.int64) - tw.iy0
                ix = np.floor((cut.x_m + ux * steps) / res).astype(np.int64) - tw.ix0
                ok = (iy >= 0) & (iy < ny) & (ix >= 0) & (ix < nx)
                vals = np.full(steps.shape, UNKNOWN, dtype=np.int8)
                vals[ok] = values[iy[ok], ix[ok]]
                wall = np.nonzero(vals == OCCUPIED)[0]
                stop = int(wall[0]) if wall.size else steps.size
                keep = ok[:stop]
                blocked[iy[:stop][keep], ix[:stop][keep]] = True
        blocked = ndimage.binary_dilation(blocked, structure=EIGHT)
        values[blocked & (values != OCCUPIED)] = OCCUPIED
        return TrinaryWindow(tw.ix0, tw.iy0, res, values)


def masks(tw: TrinaryWindow) -> tuple[BoolArray, BoolArray]:
    """(free, unknown) masks of a window."""
    return tw.values == FREE, tw.values == UNKNOWN


@dataclass(frozen=True, slots=True)
class ClusterGoals:
    """One drivable goal per frontier cluster (arrays over clusters, window indices)."""

    goal_cells: IntArray  # (k, 2) iy, ix: the drivable cell to go to
    aim_cells: IntArray  # (k, 2): what to look at: the unknown space beside the cluster
    centres: FloatArray  # (k, 2): the cluster's centroid (fractional iy, ix)
    costs: FloatArray  # (k,) path cost from the robot to the goal, m
    sizes: IntArray  # (k,) frontier cells in the cluster


def cluster_goals(
    frontier: BoolArray,
    drivable: BoolArray,
    cost: FloatArray,
    resolution_m: float,
    *,
    min_cells: int,
    snap_max_m: float,
    clearance: FloatArray | None = None,
    centre_m: float = 0.15,
    unknown: BoolArray | None = None,
) -> ClusterGoals:
    """For each 8-connected frontier cluster of at least ``min_cells``, the cheapest drivable
    cell within ``snap_max_m`` of one of its cells (``cost``: path cost per cell, inf = no)."""
    labels, count = ndimage.label(frontier, structure=EIGHT)
    empty = ClusterGoals(
        np.zeros((0, 2), np.int64),
        np.zeros((0, 2), np.int64),
        np.zeros((0, 2)),
        np.zeros(0),
        np.zeros(0, np.int64),
    )
    if count == 0 or not drivable.any():
        return empty
    cells = np.argwhere(labels > 0)
    lab = labels[cells[:, 0], cells[:, 1]]
    sizes_all = np.bincount(lab, minlength=count + 1)
    big = sizes_all[lab] >= min_cells
    cells, lab = cells[big], lab[big]
    if cells.shape[0] == 0:
        return empty
    dist, (ny, nx) = ndimage.distance_transform_edt(~drivable, return_indices=True)
    gy, gx = ny[cells[:, 0], cells[:, 1]], nx[cells[:, 0], cells[:, 1]]
    snap_ok = dist[cells[:, 0], cells[:, 1]] * resolution_m <= snap_max_m
    c = np.where(snap_ok, cost[gy, gx], np.inf)
    order = np.lexsort((c, lab))  # by cluster, then cost
    lab_sorted = lab[order]
    first = np.concatenate([[True], lab_sorted[1:] != lab_sorted[:-1]])
    pick = order[first]
    keep = np.isfinite(c[pick])
    pick = pick[keep]
    ids = lab[pick]
    centres = np.asarray(ndimage.center_of_mass(frontier, labels, ids), dtype=np.float64).reshape(
        -1, 2
    )
    goal_cells = np.column_stack([gy[pick], gx[pick]]).astype(np.int64)
    aim_cells = cells[pick].astype(np.int64)
    if unknown is not None:  # look at the middle of the unknown space beside the cluster
        beside = ndimage.grey_dilation(labels, footprint=FOUR) * (unknown & (labels == 0))
        if beside.any():
            found = np.isin(ids, np.unique(beside))
            if found.any():
                mids = np.asarray(
                    ndimage.center_of_mass(beside > 0, beside, ids[found]), dtype=np.float64
                ).reshape(-1, 2)
                aim_cells[found] = np.round(mids).astype(np.int64)
    costs = c[pick]
    if clearance is not None:
        for k in range(goal_cells.shape[0]):
            moved = centred(drivable, clearance, tuple(goal_cells[k]), centre_m / resolution_m)
            if np.isfinite(cost[moved]):
                goal_cells[k] = moved
                costs[k] = cost[moved]
    return ClusterGoals(
        goal_cells=goal_cells,
        aim_cells=aim_cells,
        centres=centres,
        costs=costs,
        sizes=sizes_all[ids].astype(np.int64),
    )
