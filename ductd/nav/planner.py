"""Cost-aware grid planning on a costmap: search, smoothing, centring, blocked-path checks.

Search. The traversable cells (cost below ``COST_INSCRIBED``; unknown ones too with
``plan_through_unknown``) become the nodes of a sparse graph with 8-connected edges (a
diagonal only where both side cells are traversable, so a path never squeezes between two
lethal corners). An edge of length ``l`` between cells of cost ``a`` and ``b`` weighs
``l (1 + cost_weight (a + b) / 504)``. ``scipy.sparse.csgraph.dijkstra`` runs from the
*goal* over the whole graph in compiled code; the tree it returns gives the path from any
start, so a replan from a new robot position on an unchanged costmap is a walk up the tree.
The graph is cached per costmap (the same object, or one with the same cells and costs:
the local layer merged in often changes nothing between two replans) and the tree per
goal cell.

Smoothing. The cell path is shortcut by a level-synchronous Douglas-Peucker split: every
interval of the path is tested at once (its straight segment sampled every half cell); a
segment is kept when no sample costs more than the most expensive cell of the path it
replaces (so a shortcut never cuts into inflated cost) and none is lethal (sampled over a
band half a cell to either side, so no cell it touches is missed); the others split
at their middle and are tested in the next round. The vertices are then resampled every
``waypoint_spacing_m`` (corners kept).

Centring. ``centre_path`` moves each point of the path ahead sideways (along its normal,
at most ``centre_max_shift_m``) to where the local costmap's exact clearance is largest, up
to ``inscribed + centre_clearance_m``: in a narrow duct that is the centreline, in a wide one
the point stays put once it is that far from both walls. This is what keeps a 0.16 m robot
off the walls of a 0.25 m duct, where the 5 cm global grid cannot place the centre better
than half a cell.

``path_blocked`` says where a path first enters lethal cost; ``shortest_path_length_m``
is the unit-cost reference (only lethal cells avoided) the benchmarks compare against.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

from .config import NavConfig
from .costmap import COST_INSCRIBED, COST_MAX_INFLATED, COST_UNKNOWN, Costmap, rows_where

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.intp]

EMPTY_PATH = np.zeros((0, 2), dtype=np.float64)
EMPTY_PATH.flags.writeable = False

#: Half of the 8 neighbour offsets (row, col); the graph is undirected.
_HALF_NEIGHBOURS = ((0, 1), (1, 0), (1, 1), (1, -1))


@dataclass(frozen=True)
class PlanResult:
    """A plan, or why there is none."""

    ok: bool
    reason: str  # "" when ok
    path_xy: FloatArray = field(default_factory=lambda: EMPTY_PATH)  # start .. goal, smoothed
    grid_path_xy: FloatArray = field(default_factory=lambda: EMPTY_PATH)  # cell centres
    search_cost: float = math.inf  # the search's weighted length (metres when cost_weight=0)

    @property
    def length_m(self) -> float:
        return polyline_length_m(self.path_xy)


def polyline_length_m(path_xy: npt.ArrayLike) -> float:
    p = np.asarray(path_xy, dtype=np.float64).reshape(-1, 2)
    if len(p) < 2:
        return 0.0
    return float(np.hypot(*np.diff(p, axis=0).T).sum())


@dataclass
class _Graph:
    costmap: Costmap
    allow_unknown: bool
    node_of: npt.NDArray[np.int32]  # padded flat index -> node, -1 if not traversable
    cells: IntArray  # node -> padded flat index
    width: int  # padded row length
    matrix: csr_matrix


class GridPlanner:
    """8-connected Dijkstra on a costmap, with caches for replanning (see module doc)."""

    def __init__(self, config: NavConfig) -> None:
        self.config = config
        self._graph: _Graph | None = None
        self._tree_key: tuple[int, int] | None = None  # (id of graph, goal node)
        self._dist: FloatArray = np.zeros(0)
        self._pred: npt.NDArray[np.int32] = np.zeros(0, dtype=np.int32)

    # -- the public call ------------------------------------------------------------------

    def plan(self, costmap: Costmap, start_xy: npt.ArrayLike, goal_xy: npt.ArrayLike) -> PlanResult:
        """Plan from ``start_xy`` to ``goal_xy`` (map frame); never raises on bad points."""
        start = np.asarray(start_xy, dtype=np.float64).reshape(-1)[:2]
        goal = np.asarray(goal_xy, dtype=np.float64).reshape(-1)[:2]
        if not np.isfinite(start).all():
            return PlanResult(False, f"start {tuple(start)} is not finite")
        if not np.isfinite(goal).all():
            return PlanResult(False, f"goal {tuple(goal)} is not finite")
        allow_unknown = self.config.plan_through_unknown
        why = goal_problem(costmap, goal, allow_unknown)
        if why:
            return PlanResult(False, why)
        if not costmap.contains_xy(start)[0]:
            return PlanResult(False, f"start ({start[0]:.2f}, {start[1]:.2f}) is off the costmap")
        graph = self._graph_for(costmap, allow_unknown)
        goal_node = self._node_at(graph, goal)
        start_nodes = self._start_nodes(graph, start)
        if not len(start_nodes):
            return PlanResult(
                False,
                f"start ({start[0]:.2f}, {start[1]:.2f}) is in lethal cost and no free cell "
                f"lies within {self.config.start_escape_m:.2f} m",
            )
        dist, pred = self._tree(graph, goal_node)
        reached = start_nodes[np.isfinite(dist[start_nodes])]
        if not len(reached):
            return PlanResult(
                False,
                f"no path from ({start[0]:.2f}, {start[1]:.2f}) to ({goal[0]:.2f}, "
                f"{goal[1]:.2f}): {NOT_CONNECTED} (blocked by obstacles, hazards or "
                "unknown space)",
            )
        first = int(reached[0])
        nodes = _walk_tree(pred, first, goal_node)
        cells = graph.cells[nodes]
        rows, cols = cells // graph.width - 1, cells % graph.width - 1
        centres = costmap.centres_of(rows, cols)
        escaped = first != self._node_at(graph, start)
        head = [start[None, :], centres] if escaped else [start[None, :], centres[1:]]
        grid_path = np.vstack(head)
        grid_path[-1] = goal
        if len(grid_path) == 1:
            grid_path = np.vstack([start, goal])
        costs = costmap.cost_at(grid_path).astype(np.int64)
        smooth = shortcut_path(grid_path, costs, costmap)
        path = resample_path(smooth, self.config.waypoint_spacing_m)
        return PlanResult(True, "", path, grid_path, float(dist[first]))

    # -- graph and tree -------------------------------------------------------------------

    def _graph_for(self, costmap: Costmap, allow_unknown: bool) -> _Graph:
        g = self._graph
        if g is not None and g.allow_unknown == allow_unknown and _same_cells(g.costmap, costmap):
            return g
        self._graph = build_graph(costmap, allow_unknown, self.config.cost_weight)
        self._tree_key = None
        return self._graph

    def _tree(self, graph: _Graph, goal_node: int) -> tuple[FloatArray, npt.NDArray[np.int32]]:
        key = (id(graph), goal_node)
        if self._tree_key != key:
            dist, pred = dijkstra(
                graph.matrix, directed=False, indices=goal_node, return_predecessors=True
            )
            self._dist, self._pred = dist, pred
            self._tree_key = key
        return self._dist, self._pred

    @staticmethod
    def _node_at(graph: _Graph, xy: FloatArray) -> int:
        rows, cols = graph.costmap.cells_of(xy)
        return int(graph.node_of[(rows[0] + 1) * graph.width + cols[0] + 1])

    def _start_nodes(self, graph: _Graph, start: FloatArray) -> IntArray:
        """The start's node, or traversable nodes within ``start_escape_m``, nearest first."""
        node = self._node_at(graph, start)
        if node >= 0:
            return np.array([node], dtype=np.intp)
        costmap = graph.costmap
        res = costmap.resolution_m
        reach = math.ceil(self.config.start_escape_m / res)
        rows, cols = costmap.cells_of(start)
        dr, dc = np.mgrid[-reach : reach + 1, -reach : reach + 1]
        r, c = rows[0] + dr.ravel(), cols[0] + dc.ravel()
        inside = costmap.inside(r, c)
        r, c = r[inside], c[inside]
        nodes = graph.node_of[(r + 1) * graph.width + c + 1]
        centres = costmap.centres_of(r, c)
        d = np.hypot(centres[:, 0] - start[0], centres[:, 1] - start[1])
        ok = (nodes >= 0) & (d <= self.config.start_escape_m)
        order = np.argsort(d[ok], kind="stable")
        return nodes[ok][order].astype(np.intp)


def _same_cells(a: Costmap, b: Costmap) -> bool:
    """Whether two costmaps have the same cells (place, size) and costs: a graph (and a
    search tree) built on one serves the other."""
    return a is b or (
        a.ix0 == b.ix0
        and a.iy0 == b.iy0
        and a.resolution_m == b.resolution_m
        and a.cost.shape == b.cost.shape
        and bool(np.array_equal(a.cost, b.cost))
    )


def build_graph(costmap: Costmap, allow_unknown: bool, cost_weight: float) -> _Graph:
    """The sparse graph of a costmap's traversable cells (see the module docstring)."""
    ny, nx = costmap.shape
    width = nx + 2
    trav = np.zeros((ny + 2, width), dtype=bool)
    trav[1:-1, 1:-1] = costmap.traversable_mask(allow_unknown)
    cost = np.zeros((ny + 2, width), dtype=np.float64)
    cell_cost = costmap.cost.astype(np.float64)
    cell_cost[costmap.cost == COST_UNKNOWN] = COST_MAX_INFLATED
    cost[1:-1, 1:-1] = cell_cost
    flat_trav = trav.ravel()
    cells = np.flatnonzero(flat_trav)
    node_of = np.full(flat_trav.size, -1, dtype=np.int32)
    node_of[cells] = np.arange(len(cells), dtype=np.int32)
    node_cost = cost.ravel()[cells]
    res = costmap.resolution_m
    sources, targets, weights = [], [], []
    for dr, dc in _HALF_NEIGHBOURS:
        neighbour = cells + dr * width + dc
        ok = flat_trav[neighbour]
        if dr and dc:  # diagonal: both side cells must be traversable too
            ok &= flat_trav[cells + dr * width] & flat_trav[cells + dc]
        src = np.flatnonzero(ok)
        dst = node_of[neighbour[ok]]
        step = res * (math.sqrt(2.0) if dr and dc else 1.0)
        mean_cost = (node_cost[src] + node_cost[dst]) / (2.0 * COST_MAX_INFLATED)
        sources.append(src)
        targets.append(dst)
        weights.append(step * (1.0 + cost_weight * mean_cost))
    n = len(cells)
    matrix = csr_matrix(
        (np.concatenate(weights), (np.concatenate(sources), np.concatenate(targets))),
        shape=(n, n),
    )
    return _Graph(costmap, allow_unknown, node_of, cells, width, matrix)


def _walk_tree(pred: npt.NDArray[np.int32], start: int, goal: int) -> IntArray:
    """Nodes from ``start`` up the predecessor tree of a search rooted at ``goal``."""
    nodes = [start]
    node = start
    limit = len(pred)
    while node != goal and len(nodes) <= limit:
        node = int(pred[node])
        if node < 0:
            break
        nodes.append(node)
    return np.asarray(nodes, dtype=np.intp)


#: ``GridPlanner.plan``'s words when no path joins the start and the goal.
NOT_CONNECTED = "the goal is not connected to the start"

#: ``goal_problem``'s words for a goal within the inscribed radius of a wall or hazard.
GOAL_TOO_CLOSE = "too close to a wall or hazard"


def goal_problem(costmap: Costmap, goal_xy: npt.ArrayLike, allow_unknown: bool) -> str:
    """Why a goal cannot be planned to ("" if it can)."""
    goal = np.asarray(goal_xy, dtype=np.float64).reshape(-1)[:2]
    if not np.isfinite(goal).all():
        return f"goal {tuple(goal)} is not finite"
    where = f"({goal[0]:.2f}, {goal[1]:.2f})"
    if not costmap.contains_xy(goal)[0]:
        x0, y0, x1, y1 = costmap.bounds_xy
        return f"goal {where} is outside the map ({x0:.2f}..{x1:.2f}, {y0:.2f}..{y1:.2f})"
    cost = int(costmap.cost_at(goal)[0])
    if cost == COST_UNKNOWN and not allow_unknown:
        return f"goal {where} is in unknown space"
    if COST_INSCRIBED <= cost < COST_UNKNOWN:
        clearance = float(costmap.clearance_at(goal)[0])
        what = "inside an obstacle or hazard" if cost > COST_INSCRIBED else GOAL_TOO_CLOSE
        return f"goal {where} is {what} (lethal cost, clearance {clearance:.2f} m)"
    return ""


# --------------------------------------------------------------------------- smoothing


def _range_max_table(values: npt.NDArray[np.int64]) -> list[npt.NDArray[np.int64]]:
    """Sparse table for O(1) range maxima."""
    table = [values]
    span = 1
    while 2 * span <= len(values):
        prev = table[-1]
        table.append(np.maximum(prev[:-span], prev[span:]))
        span *= 2
    return table


def _range_max(
    table: list[npt.NDArray[np.int64]], lo: IntArray, hi: IntArray
) -> npt.NDArray[np.int64]:
    """Max of ``values[lo .. hi]`` (inclusive) for each pair."""
    length = hi - lo + 1
    level = np.floor(np.log2(length)).astype(np.intp)
    out = np.empty(len(lo), dtype=np.int64)
    for k in np.unique(level):
        sel = level == k
        row = table[int(k)]
        out[sel] = np.maximum(row[lo[sel]], row[hi[sel] - (1 << int(k)) + 1])
    return out


def segment_samples(
    a_xy: FloatArray, b_xy: FloatArray, step_m: float
) -> tuple[FloatArray, IntArray]:
    """Points every ``step_m`` (ends included) along each segment a->b, all segments at once.

    Returns the points and, per segment, the offset of its first point.
    """
    delta = b_xy - a_xy
    length = np.hypot(delta[:, 0], delta[:, 1])
    counts = np.ceil(length / step_m).astype(np.intp) + 1
    offsets = np.cumsum(counts) - counts
    seg = np.repeat(np.arange(len(counts)), counts)
    k = np.arange(int(counts.sum())) - offsets[seg]
    t = k / np.maximum(counts[seg] - 1, 1)
    return a_xy[seg] + delta[seg] * t[:, None], offsets


def _segment_max_cost(
    costmap: Costmap, a_xy: FloatArray, b_xy: FloatArray, res: float
) -> npt.NDArray[np.int64]:
    """Highest cell cost along each segment a->b, taken over a band half a cell to either
    side (samples every quarter cell), so no cell the segment touches is missed."""
    samples, offsets = segment_samples(a_xy, b_xy, res / 4.0)
    delta = b_xy - a_xy
    length = np.maximum(np.hypot(delta[:, 0], delta[:, 1]), 1e-12)
    normal = np.column_stack([-delta[:, 1], delta[:, 0]]) / length[:, None]
    counts = np.diff(np.append(offsets, len(samples)))
    side = np.repeat(normal, counts, axis=0) * (res / 2.0)
    cost = np.maximum(
        costmap.cost_at(samples).astype(np.int64),
        np.maximum(
            costmap.cost_at(samples + side).astype(np.int64),
            costmap.cost_at(samples - side).astype(np.int64),
        ),
    )
    return np.asarray(np.maximum.reduceat(cost, offsets), dtype=np.int64)


def shortcut_path(path_xy: FloatArray, path_costs: npt.ArrayLike, costmap: Costmap) -> FloatArray:
    """Vertices of a shortcut version of a cell path (see the module docstring)."""
    n = len(path_xy)
    if n <= 2:
        return path_xy.copy()
    costs = np.asarray(path_costs, dtype=np.int64)
    table = _range_max_table(costs)
    res = costmap.resolution_m
    keep = np.zeros(n, dtype=bool)
    lo = np.array([0], dtype=np.intp)
    hi = np.array([n - 1], dtype=np.intp)
    while len(lo):
        seg_max = _segment_max_cost(costmap, path_xy[lo], path_xy[hi], res)
        allowed = _range_max(table, lo, hi)
        ok = ((seg_max <= allowed) & (seg_max < COST_INSCRIBED)) | (hi - lo <= 1)
        keep[lo[ok]] = True
        keep[hi[ok]] = True
        mid = (lo[~ok] + hi[~ok]) // 2
        lo, hi = np.concatenate([lo[~ok], mid]), np.concatenate([mid, hi[~ok]])
    return path_xy[keep]


def resample_path(vertices_xy: FloatArray, spacing_m: float) -> FloatArray:
    """Points every ``spacing_m`` along a polyline, its vertices kept."""
    v = np.asarray(vertices_xy, dtype=np.float64).reshape(-1, 2)
    if len(v) < 2:
        return v.copy()
    delta = np.diff(v, axis=0)
    length = np.hypot(delta[:, 0], delta[:, 1])
    counts = np.maximum(np.ceil(length / spacing_m).astype(np.intp), 1)
    seg = np.repeat(np.arange(len(counts)), counts)
    k = np.arange(int(counts.sum())) - np.repeat(np.cumsum(counts) - counts, counts)
    t = k / counts[seg]
    points = v[seg] + delta[seg] * t[:, None]
    return np.vstack([points, v[-1:]])


# --------------------------------------------------------------------------- centring


def centre_path(
    path_xy: FloatArray,
    local: Costmap,
    config: NavConfig,
    first: int = 0,
    length_m: float | None = None,
    forbid: Costmap | None = None,
    goal_shift_m: float = 0.0,
) -> FloatArray:
    """The path with its points from ``first`` on (over ``length_m``, default
    ``centre_ahead_m``) moved sideways towards the local clearance maximum (module doc).

    The last point (the goal) moves at most ``goal_shift_m`` (the caller keeps judging
    arrival against the real goal); a shift that lands on a lethal cell of ``forbid``
    (the global costmap) is not taken.
    """
    path = np.array(path_xy, dtype=np.float64, copy=True).reshape(-1, 2)
    n = len(path)
    if n < 3 or config.centre_max_shift_m <= 0.0:
        return path
    ahead = config.centre_ahead_m if length_m is None else length_m
    first = min(max(first, 1), n - 2)
    arc = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(path[first:], axis=0).T))])
    last = first + int(np.searchsorted(arc, ahead, side="right"))
    idx = np.arange(first, min(last, n))
    if not len(idx):
        return path
    nxt = np.minimum(idx + 1, n - 1)
    tangent = path[nxt] - path[idx - 1]
    norm = np.hypot(tangent[:, 0], tangent[:, 1])
    good = norm > 1e-9
    idx, tangent, norm = idx[good], tangent[good], norm[good]
    normal = np.column_stack([-tangent[:, 1], tangent[:, 0]]) / norm[:, None]
    step_m = 0.005
    count = max(1, round(config.centre_max_shift_m / step_m))
    shifts = np.linspace(-count * step_m, count * step_m, 2 * count + 1)
    # the goal moves at most goal_shift_m; the points before it blend towards that limit
    to_end = np.concatenate([np.cumsum(np.hypot(*np.diff(path[::-1], axis=0).T))[::-1], [0.0]])
    cap = np.minimum(config.centre_max_shift_m, goal_shift_m + to_end[idx])
    candidates = path[idx, None, :] + shifts[None, :, None] * normal[:, None, :]
    # clearance of each candidate: -2 beyond the cap, -1 on a lethal cell of ``forbid``,
    # else the local exact clearance, looked up (``_look_up``) only where it decides:
    # at the point's own place; over the whole row where that is short of the target
    # (elsewhere the point stays); where the smoothed shift lands
    within = np.abs(shifts)[None, :] <= cap[:, None] + 1e-9
    clearance = np.where(within, np.nan, -2.0)
    if forbid is not None:
        lethal = forbid.cost_at(candidates.reshape(-1, 2)).reshape(within.shape)
        clearance[within & (lethal >= COST_INSCRIBED) & (lethal != COST_UNKNOWN)] = -1.0
    target = config.inscribed_radius_m + config.centre_clearance_m
    centre_col = count
    rows = np.arange(len(idx))
    _look_up(clearance, candidates, local, rows, np.full(len(idx), centre_col))
    here = clearance[:, centre_col]
    chosen = np.zeros(len(idx))
    chosen_clear = here.copy()
    search = np.flatnonzero(here < target)
    if len(search):
        row_of = np.repeat(search, len(shifts))
        _look_up(clearance, candidates, local, row_of, np.tile(np.arange(len(shifts)), len(search)))
        score = np.minimum(clearance[search], target) - 1e-4 * np.abs(shifts)[None, :]
        best = np.argmax(score, axis=1)
        chosen[search] = shifts[best]
        chosen_clear[search] = clearance[search, best]
    # a light smoothing of the shifts; kept only where it does not lose clearance
    smoothed = chosen.copy()
    if len(chosen) >= 3:
        smoothed[1:-1] = (chosen[:-2] + chosen[1:-1] + chosen[2:]) / 3.0
    col = np.clip(np.rint(smoothed / step_m).astype(np.intp) + centre_col, 0, len(shifts) - 1)
    _look_up(clearance, candidates, local, rows, col)
    smooth_clear = clearance[rows, col]
    final = np.where(smooth_clear >= np.minimum(chosen_clear, target) - 1e-3, smoothed, chosen)
    path[idx] += final[:, None] * normal
    return path


def _look_up(
    clearance: FloatArray, candidates: FloatArray, local: Costmap, rows: IntArray, cols: IntArray
) -> None:
    """``centre_path``'s lazy clearance: the local exact clearance of the candidates at
    ``[rows, cols]`` that are not looked up yet (NaN), filled in."""
    todo = np.isnan(clearance[rows, cols])
    r, c = rows[todo], cols[todo]
    if len(r):
        clearance[r, c] = local.clearance_exact(candidates[r, c])


# --------------------------------------------------------------------------- checks


def path_blocked(
    costmap: Costmap,
    path_xy: npt.ArrayLike,
    first: int = 0,
    length_m: float | None = None,
    allow_unknown: bool = False,
    local: Costmap | None = None,
    inscribed_radius_m: float = 0.08,
) -> int | None:
    """Index of the first path point from ``first`` (over ``length_m``, default all) whose
    cell, or the cell half-way to the next point, is lethal (or unknown, unless allowed);
    None when the path is clear. Points off the costmap are not judged. With ``local``
    a point also counts as blocked where the local exact clearance (inside the local
    rolling window) is within ``inscribed_radius_m``."""
    path = np.asarray(path_xy, dtype=np.float64).reshape(-1, 2)[first:]
    if not len(path):
        return None
    if length_m is not None:
        arc = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(path, axis=0).T))])
        path = path[: int(np.searchsorted(arc, length_m, side="right"))]
    mids = (path[:-1] + path[1:]) / 2.0 if len(path) > 1 else np.zeros((0, 2))
    points = np.empty((len(path) + len(mids), 2))
    points[0::2] = path
    points[1::2] = mids
    on_map = costmap.contains_xy(points)
    cost = costmap.cost_at(points)
    bad = on_map & (cost >= COST_INSCRIBED)
    if allow_unknown:
        bad &= cost != COST_UNKNOWN
    if local is not None:
        judged = local.exact_bounds_xy or local.bounds_xy
        x0, y0, x1, y1 = judged
        inside = (points[:, 0] >= x0) & (points[:, 0] < x1) & (points[:, 1] >= y0)
        inside &= points[:, 1] < y1
        if inside.any():
            bad[inside] |= local.clearance_exact(rows_where(points, inside)) <= inscribed_radius_m
    hits = np.flatnonzero(bad)
    if not len(hits):
        return None
    return first + int(hits[0]) // 2


def shortest_path_length_m(
    costmap: Costmap, start_xy: npt.ArrayLike, goal_xy: npt.ArrayLike, config: NavConfig
) -> float:
    """Length of the shortest 8-connected cell path avoiding only lethal cells (inf if none):
    the reference a cost-aware path is compared with."""
    unit = config.model_copy(update={"cost_weight": 0.0})
    result = GridPlanner(unit).plan(costmap, start_xy, goal_xy)
    return result.search_cost if result.ok else math.inf
