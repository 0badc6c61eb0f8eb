"""Map Edge: the paper's exploration method (perimeter openings, a stack of branch points).

**The window (the paper's custom costmap).** Each decision cuts a fresh window from the
latest map: a rectangle centred on the robot, ``2 * half_length_m`` along the robot's
heading (within the laser's useful range) by ``2 * half_width_m`` across (wider than the
widest duct). The paper's figures are lost; its text says the branch taken first, the
last one found by the anticlockwise walk, "is usually the leftmost branch with respect to
the robot", which holds when the window is read in the robot's frame. So the window is
oriented by the robot's heading (not the map axes), and its *origin* is its rear-right
corner: the walk goes **up** the right edge (rear to front), **left** along the front
edge, **down** the left edge (front to rear) and **right** along the rear edge, which is
anticlockwise seen from above. The window is a mask over the map's own cells (no
resampling), its perimeter the mask's boundary cells sorted by arc length along the walk.

**Openings.** The free perimeter cells connected to the robot inside the window are
collected in walk order and split wherever two consecutive ones are not neighbours
(8-neighbourhood); a cluster that runs through the origin corner is joined with the first.
Each cluster is an opening; its goal is the cluster's mean, snapped to the nearest cell
the robot can stand on (clearance >= its half width) in its reachable part of the window.
Openings narrower than the robot plus a margin, or with no reachable cell near them, are
ignored.

**Decisions** (paper, plus what the issue adds):
- two or more openings (a crossroad): all are pushed in walk order onto the global stack
  of branch points; the robot goes to the top one (usually the leftmost), depth first;
- one opening: keep going along the same branch, nothing cached;
- none: a dead end. A dead end is also flagged when successive goals stop moving (their
  displacement converges towards zero) and when the behaviour reports one (bumper, hole,
  bar). The robot then pops the next branch point from the stack; when it is empty, the
  exploration is complete.

**Cycles.** Duct networks can loop; the paper's stack would revisit them forever. The
explorer keeps the robot's track (its poses at every decision, joined by straight
segments when they are close and joined by free cells) and:
- does not push an opening that leads into explored space: its goal lies within
  ``visited_radius_m`` of the track, or the free space beyond it (outside the window, away
  from the track, within ``probe_m``) is closed: already fully mapped, no frontier;
- does not push an opening that continues a branch already on the stack (the stack point
  lies on the robot's shortest path to the opening, or the opening on the path to it);
- drops stack entries whose branch has been mapped from elsewhere: the track passed
  through them, or the space beyond them is closed.

**Beyond the paper, for completeness.** The window also shows *frontiers* (free cells
beside open unknown space, reachable, inside the window): the mouth of a side branch the
laser only grazed, the duct beyond a bend. They count as potential branches too (pushed
after the openings, the nearest on top, so a mouth is looked into before the robot leaves
it behind); one not on the way to an opening, alone, is the next goal. Frontier goals carry
a heading (``Goal.yaw_rad``): look there. The very first decision turns the robot round (the
laser never saw behind the start pose). When the stack is empty, a last *sweep* looks for
a reachable frontier anywhere in the map (``frontier.frontier_targets``, cached, each
target re-checked on a small window before use), with stricter rules against the gaps that
grazing beams leave in walls. Goals that fail, and frontiers still there once the robot has
stood at their goal and looked, are blacklisted.

**Hazards** (a hole, a low bar, a tall bump found by the arm, a bumper contact) end the
branch: a cut across the duct is written into every later window (``gridops.HazardCuts``),
so the openings beyond it are no longer connected to the robot.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt
from scipy import ndimage

from ..slam.grid import FREE, OCCUPIED, UNKNOWN
from . import gridops
from .frontier import FrontierTarget, frontier_targets
from .topology import Topology, measure_widths
from .types import (
    ROBOT_WIDTH_M,
    Complete,
    Decision,
    Goal,
    MapSource,
    TrinaryWindow,
    check_hazard,
    check_map,
    check_pose,
    whole_map,
    window_of,
)

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]
IntArray = npt.NDArray[np.int64]

SIDES = ("right", "front", "left", "rear")


@dataclass(frozen=True, slots=True)
class MapEdgeConfig:
    """Map Edge parameters (metres, counts); defaults for the robot of DESIGN.md."""

    half_length_m: float = 2.0  # window half length along the heading (laser's useful range)
    half_width_m: float = 0.8  # window half width across (> widest duct 0.60 m / 2 + offset)
    robot_width_m: float = ROBOT_WIDTH_M
    opening_margin_m: float = 0.02  # openings narrower than robot + margin are ignored
    max_gap_cells: int = 3  # unknown cells bridged inside one opening
    clearance_m: float = 0.08  # a goal cell's clearance (the robot's half width)
    snap_max_m: float = 0.5  # farthest a goal is moved to a drivable cell
    visited_radius_m: float = 0.45  # the track marks this much around it as explored
    link_max_m: float = 3.0  # successive decision poses closer than this join the track
    probe_m: float = 1.5  # how far beyond an opening "already mapped?" looks
    min_frontier_cells: int = 2
    sweep_min_cells: int = 6  # smaller ones are mostly gaps in grazed walls
    sweep_open_cells: float = 2.0  # the sweep ignores unknown space within 0.1 m of a wall
    sweep_wall_gap_cells: int = 4  # ... and gaps up to 0.2 m in a straight wall
    on_the_way_m: float = 0.5  # a frontier this near the way to an opening is passed anyway
    look_back_first: bool = True  # first turn round at the start: the laser never saw behind
    robot_front_m: float = 0.11  # axle to the front edge (footprint, for turns in place)
    robot_rear_m: float = 0.11  # axle to the rear edge
    turn_margin_m: float = 0.02  # a turn in place keeps the footprint this far from walls
    min_look_turn_rad: float = 0.15  # a partial turn smaller than this shows nothing new
    # where the map says no full turn fits, look behind with the largest turns each way
    # (off: one "look behind" goal, turned only if the navigator finds room; partial turns
    # hinge on half-cell wall estimates, so a replayed map can choose differently)
    partial_look_turns: bool = False
    converge_m: float = 0.10  # successive goals closer than this are "not moving"
    converge_steps: int = 3  # ... this many times in a row: a dead end
    blacklist_radius_m: float = 0.3
    ahead_m: float = 0.3  # an opening this far ahead of the robot (along its heading) is ahead
    same_branch_tol_m: float = 0.3  # slack of the "on the shortest path" test
    final_sweep: bool = True
    junction_merge_m: float = 0.6

    def __post_init__(self) -> None:
        for name in ("half_length_m", "half_width_m", "robot_width_m", "clearance_m"):
            if not getattr(self, name) > 0.0:
                raise ValueError(f"MapEdgeConfig.{name} must be > 0, got {getattr(self, name)}")
        if self.half_width_m * 2.0 <= self.robot_width_m:
            raise ValueError("MapEdgeConfig.half_width_m must exceed half the robot width")
        if self.converge_steps < 1 or self.min_frontier_cells < 1:
            raise ValueError("MapEdgeConfig.converge_steps and min_frontier_cells must be >= 1")

    @property
    def min_opening_m(self) -> float:
        return self.robot_width_m + self.opening_margin_m


# ---------------------------------------------------------------------------- the window


@dataclass(frozen=True, slots=True)
class Rect:
    """The window rectangle: centre, heading and half sizes (map frame)."""

    cx: float
    cy: float
    yaw: float
    half_length_m: float
    half_width_m: float

    def uv(self, xs: FloatArray, ys: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Coordinates along (u, forward) and across (v, left) the robot."""
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        dx, dy = xs - self.cx, ys - self.cy
        return c * dx + s * dy, -s * dx + c * dy

    def arc(self, u: FloatArray, v: FloatArray) -> tuple[FloatArray, IntArray]:
        """Arc length along the anticlockwise walk from the rear-right corner, and the side."""
        r, h = self.half_length_m, self.half_width_m
        gaps = np.stack([v + h, r - u, h - v, u + r])  # right, front, left, rear
        side = np.argmin(gaps, axis=0)
        s = np.select(
            [side == 0, side == 1, side == 2],
            [u + r, 2 * r + (v + h), 2 * r + 2 * h + (r - u)],
            4 * r + 2 * h + (h - v),
        )
        return s, side


def rect_cells(tw: TrinaryWindow, rect: Rect) -> tuple[BoolArray, FloatArray, FloatArray]:
    """The window's cells whose centre lies in the rectangle, and all cells' (u, v)."""
    xs, ys = gridops.cell_centres(tw)
    gx, gy = np.meshgrid(xs, ys)
    u, v = rect.uv(gx, gy)
    inside = (np.abs(u) <= rect.half_length_m) & (np.abs(v) <= rect.half_width_m)
    return inside, u, v


def perimeter_walk(
    inside: BoolArray, u: FloatArray, v: FloatArray, rect: Rect
) -> tuple[IntArray, FloatArray, IntArray]:
    """Boundary cells ``(k, 2)`` (iy, ix) of the mask in walk order, their arc length, side."""
    interior = ndimage.binary_erosion(inside, structure=gridops.FOUR, border_value=0)
    boundary = inside & ~interior
    cells = np.argwhere(boundary)
    s, side = rect.arc(u[boundary], v[boundary])
    order = np.lexsort((cells[:, 1], cells[:, 0], s))
    return cells[order], s[order], side[order]


def split_clusters(cells: IntArray, joined: BoolArray | None = None) -> list[IntArray]:
    """Runs of consecutive cells (walk order); index arrays into ``cells``.

    Two consecutive cells belong to one run when they are 8-neighbours, or when
    ``joined[k]`` says cells ``k`` and ``k + 1`` are bridged (see ``perimeter_openings``). A
    run that reaches the end of the walk and touches its first cell is joined to the first
    run (the perimeter is a closed loop).
    """
    if cells.shape[0] == 0:
        return []
    step = np.abs(np.diff(cells, axis=0)).max(axis=1)
    link = step <= 1
    if joined is not None:
        link |= joined
    breaks = np.nonzero(~link)[0] + 1
    runs = np.split(np.arange(cells.shape[0]), breaks)
    if len(runs) > 1 and np.abs(cells[-1] - cells[0]).max() <= 1:
        runs[0] = np.concatenate([runs[-1], runs[0]])
        runs.pop()
    return runs


def bridged(walk_free: BoolArray, walk_unknown: BoolArray, max_gap: int) -> BoolArray:
    """For consecutive free walk cells: is the gap between them at most ``max_gap`` unknown
    cells? (An unobserved cell in the middle of an opening does not split it; a wall does.)"""
    idx = np.nonzero(walk_free)[0]
    if idx.size < 2:
        return np.zeros(0, dtype=bool)
    gaps = np.diff(idx) - 1
    known = np.concatenate([[0], np.cumsum(~walk_unknown)])
    known_between = known[idx[1:]] - known[idx[:-1] + 1]
    return (gaps <= max_gap) & (known_between == 0)


@dataclass(frozen=True, slots=True)
class Opening:
    """One cluster of free perimeter cells: a potential branch."""

    order: int  # position in the walk
    side: str  # where most of its cells lie: right, front, left, rear
    cells: IntArray  # (k, 2) (iy, ix) in the window
    width_m: float  # its extent along the perimeter
    mean_xy: tuple[float, float]
    goal_xy: tuple[float, float] | None  # snapped to a drivable reachable cell
    goal_cell: tuple[int, int] | None


@dataclass
class WindowView:
    """Everything one decision derives from its window (reused by the explorer and tests)."""

    tw: TrinaryWindow
    rect: Rect
    inside: BoolArray
    free: BoolArray  # free and inside the rectangle
    component: BoolArray  # free cells connected to the robot inside the rectangle
    drivable: BoolArray  # component cells with clearance, connected to the robot
    robot_cell: tuple[int, int] | None
    openings: list[Opening]  # every cluster, wide or not
    perimeter: IntArray  # boundary cells in walk order
    clearance: FloatArray | None = None  # m, of every free cell of the window

    def wide(self, min_width_m: float) -> list[Opening]:
        return [o for o in self.openings if o.width_m >= min_width_m and o.goal_xy is not None]


def perimeter_openings(
    tw: TrinaryWindow,
    pose_xy_yaw: tuple[float, float, float],
    *,
    half_length_m: float = 2.0,
    half_width_m: float = 0.8,
    clearance_m: float = 0.08,
    snap_max_m: float = 0.5,
    max_gap_cells: int = 3,
) -> WindowView:
    """The anticlockwise perimeter walk of the window around the robot, clustered.

    Consecutive free cells that are not neighbours split clusters (the paper), except
    across a gap of at most ``max_gap_cells`` *unknown* cells: a laser beam straight down a
    duct often returns nothing, which leaves the centre of the duct far ahead unobserved.

    ``tw`` must cover the rectangle (cells outside it count as unknown). Returns every
    cluster of free perimeter cells connected to the robot; ``WindowView.wide`` keeps those
    wide enough and reachable.
    """
    x, y, yaw = pose_xy_yaw
    rect = Rect(x, y, yaw, half_length_m, half_width_m)
    res = tw.resolution_m
    inside, u, v = rect_cells(tw, rect)
    free_all = tw.values == FREE
    free = free_all & inside
    ry, rx = gridops.to_cell(tw, (x, y))
    robot = (ry, rx) if gridops.inside(tw.shape, ry, rx) and free[ry, rx] else None
    if robot is None:
        robot = gridops.nearest_cell(free, ry, rx, max_cells=0.3 / res)
    empty = np.zeros(tw.shape, dtype=bool)
    walk, s, side = perimeter_walk(inside, u, v, rect)
    if robot is None:
        return WindowView(tw, rect, inside, free, empty, empty, None, [], walk)
    component = gridops.component_of(free, *robot)
    clearance = gridops.clearance_m(tw.values == OCCUPIED, res)
    standable = component & (clearance >= clearance_m - 1e-9)
    start = robot if standable[robot] else gridops.nearest_cell(standable, *robot, 0.3 / res)
    drivable = gridops.component_of(standable, *start) if start is not None else empty
    on = component[walk[:, 0], walk[:, 1]]
    unknown_on_walk = tw.values[walk[:, 0], walk[:, 1]] == UNKNOWN
    cells, s_on, side_on = walk[on], s[on], side[on]
    joined = bridged(on, unknown_on_walk, max_gap_cells)
    openings = []
    for order, run in enumerate(split_clusters(cells, joined)):
        c = cells[run]
        # between the centres of the non-free cells bounding the run: n free cells across a
        # duct make (n + 1) cells; the wall cells themselves cover the rest of the duct
        width = float(s_on[run].max() - s_on[run].min()) + 2 * res
        if run.size > 1 and np.abs(np.diff(s_on[run])).max() > 2 * (
            rect.half_length_m + rect.half_width_m
        ):
            width = float(run.size + 1) * res  # joined across the origin corner
        my, mx = c[:, 0].mean(), c[:, 1].mean()
        snapped = gridops.nearest_cell(drivable, my, mx, max_cells=snap_max_m / res)
        if snapped is not None:
            snapped = gridops.centred(drivable, clearance, snapped, 0.15 / res)
        goal_xy = gridops.to_xy(tw, *snapped) if snapped is not None else None
        sides = np.bincount(side_on[run], minlength=4)
        openings.append(
            Opening(
                order=order,
                side=SIDES[int(np.argmax(sides))],
                cells=c,
                width_m=width,
                mean_xy=gridops.to_xy(tw, my, mx),
                goal_xy=goal_xy,
                goal_cell=snapped,
            )
        )
    return WindowView(tw, rect, inside, free, component, drivable, start, openings, walk, clearance)


# ---------------------------------------------------------------------------- the track


def segment_distances(px: FloatArray, py: FloatArray, segs: FloatArray) -> FloatArray:
    """Distance from each point (P,) to the nearest segment of ``segs`` (M, 4); inf if none."""
    if segs.shape[0] == 0:
        return np.full(np.shape(px), np.inf)
    x = np.asarray(px, dtype=np.float64).reshape(-1, 1)
    y = np.asarray(py, dtype=np.float64).reshape(-1, 1)
    ax, ay, bx, by = segs[:, 0], segs[:, 1], segs[:, 2], segs[:, 3]
    ex, ey = bx - ax, by - ay
    length_sq = np.maximum(ex * ex + ey * ey, 1e-12)
    t = np.clip(((x - ax) * ex + (y - ay) * ey) / length_sq, 0.0, 1.0)
    d = np.hypot(x - (ax + t * ex), y - (ay + t * ey)).min(axis=1)
    return d.reshape(np.shape(px))


@dataclass
class Track:
    """Where the robot has been: straight segments between decision poses (map frame)."""

    segments: list[tuple[float, float, float, float]] = field(default_factory=list)
    _array: FloatArray | None = None

    def add(self, a: tuple[float, float], b: tuple[float, float]) -> None:
        self.segments.append((a[0], a[1], b[0], b[1]))
        self._array = None

    @property
    def array(self) -> FloatArray:
        if self._array is None:
            self._array = np.array(self.segments, dtype=np.float64).reshape(-1, 4)
        return self._array

    def near(self, xmin: float, ymin: float, xmax: float, ymax: float, pad: float) -> FloatArray:
        segs = self.array
        if segs.shape[0] == 0:
            return segs
        keep = (
            (np.maximum(segs[:, 0], segs[:, 2]) >= xmin - pad)
            & (np.minimum(segs[:, 0], segs[:, 2]) <= xmax + pad)
            & (np.maximum(segs[:, 1], segs[:, 3]) >= ymin - pad)
            & (np.minimum(segs[:, 1], segs[:, 3]) <= ymax + pad)
        )
        return segs[keep]

    def distance(self, xy: FloatArray) -> FloatArray:
        pts = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        return segment_distances(pts[:, 0], pts[:, 1], self.array)

    def raster(self, tw: TrinaryWindow, radius_m: float) -> BoolArray:
        """Cells of the window within ``radius_m`` of the track (to half a cell).

        The nearby segments are sampled every half cell, their cells marked, and the marks
        grown by a distance transform: no per-cell distance to every segment.
        """
        x0, y0 = tw.origin_xy
        ny, nx = tw.shape
        res = tw.resolution_m
        segs = self.near(x0, y0, x0 + nx * res, y0 + ny * res, radius_m)
        if segs.shape[0] == 0:
            return np.zeros(tw.shape, dtype=bool)
        length = np.hypot(segs[:, 2] - segs[:, 0], segs[:, 3] - segs[:, 1])
        counts = np.maximum(np.ceil(length / (0.5 * res)).astype(np.int64), 1) + 1
        seg = np.repeat(np.arange(segs.shape[0]), counts)
        first = np.cumsum(counts) - counts
        t = (np.arange(int(counts.sum())) - np.repeat(first, counts)) / np.maximum(
            np.repeat(counts - 1, counts), 1
        )
        px = segs[seg, 0] + t * (segs[seg, 2] - segs[seg, 0])
        py = segs[seg, 1] + t * (segs[seg, 3] - segs[seg, 1])
        ix = np.floor(px / res).astype(np.int64) - tw.ix0
        iy = np.floor(py / res).astype(np.int64) - tw.iy0
        ok = (ix >= 0) & (ix < nx) & (iy >= 0) & (iy < ny)
        marks = np.zeros(tw.shape, dtype=bool)
        marks[iy[ok], ix[ok]] = True
        if not marks.any():  # the track passes just outside: exact distances, few cells
            xs, ys = gridops.cell_centres(tw)
            gx, gy = np.meshgrid(xs, ys)
            d = segment_distances(gx.ravel(), gy.ravel(), segs).reshape(tw.shape)
            return np.asarray(d <= radius_m)
        dist = ndimage.distance_transform_edt(~marks) * res
        return np.asarray(dist <= radius_m)


# ---------------------------------------------------------------------------- the explorer


@dataclass
class StackEntry:
    """A branch point still to visit."""

    xy: tuple[float, float]
    branch_id: int
    junction: int | None  # topology node the branch leaves from
    from_junction_m: float
    yaw: float | None = None  # look this way there (a frontier inside the window)
    aim: tuple[float, float] | None = None  # ... at this


class MapEdgeExplorer:
    """The paper's Map Edge with cycle handling; see the module docstring."""

    def __init__(self, config: MapEdgeConfig | None = None) -> None:
        self.config = config or MapEdgeConfig()
        self.stack: list[StackEntry] = []
        self.track = Track()
        self.cuts = gridops.HazardCuts()
        self.topology = Topology(merge_m=self.config.junction_merge_m)
        self.blacklist: list[tuple[float, float]] = []
        self._recent: deque[tuple[float, float]] = deque(maxlen=self.config.converge_steps)
        self._last_pose: tuple[float, float, float] | None = None
        self._branch = 0
        self._next_branch = 1
        self._node: int | None = None  # the topology node the current run started from
        self._leg_m = 0.0
        self._widths: list[float] = []
        self._pending_dead_end = False
        self._look: tuple[tuple[float, float], tuple[float, float]] | None = None
        self.looked: list[tuple[float, float]] = []  # frontier goals reached and looked from
        self._sweep_cache: list[FrontierTarget] = []
        # the turns still to make at the start to look behind: (reason, heading)
        self._look_behind: list[tuple[str, float]] = []
        self._start_xy: tuple[float, float] | None = None
        # openings of this decision skipped as continuing a stack entry, with the entry
        self._continued: list[tuple[Opening, StackEntry]] = []
        self.counts: dict[str, int] = {
            "decisions": 0,
            "goals": 0,
            "crossroads": 0,
            "dead_ends": 0,
            "converged": 0,
            "branches": 0,
            "pushed": 0,
            "popped": 0,
            "dropped_visited": 0,
            "dropped_mapped": 0,
            "skipped_explored": 0,
            "skipped_duplicate": 0,
            "continued": 0,
            "partial_look_turns": 0,
            "frontier_goals": 0,
            "sweep_goals": 0,
            "sweep_searches": 0,
            "failures": 0,
            "hazards": 0,
            "blacklisted": 0,
        }
        self.goals: list[Goal] = []
        # the latest openings not pushed, and why (for tests and debugging)
        self.skips: deque[tuple[tuple[float, float] | None, str]] = deque(maxlen=500)
        self.dead_ends: list[tuple[float, float, str]] = []

    # -- reports -----------------------------------------------------------------------

    def report_failure(self, goal: Goal, reason: str) -> None:
        self.counts["failures"] += 1
        self._blacklist(goal.xy)
        self._recent.clear()

    def report_dead_end(self, x_m: float, y_m: float, reason: str) -> None:
        x, y = float(x_m), float(y_m)
        if not (math.isfinite(x) and math.isfinite(y)):
            raise ValueError(f"dead end position must be finite, got ({x_m}, {y_m})")
        kind = _hazard_kind(reason)
        self._cut(kind or "bump", x, y)
        self._end_branch_at(kind or "dead_end", x, y, reason)

    def report_hazard(self, kind: str, x_m: float, y_m: float) -> None:
        kind, x, y = check_hazard(kind, x_m, y_m)
        self.counts["hazards"] += 1
        self._cut(kind, x, y)
        self._end_branch_at(kind, x, y, kind)

    def summary(self) -> dict[str, Any]:
        return {
            "explorer": "mapedge",
            **self.counts,
            "stack": len(self.stack),
            "topology": self.topology.counts(),
        }

    # -- the decision ------------------------------------------------------------------

    def decide(
        self, grid: MapSource, pose_xy_yaw: tuple[float, float, float], now_s: float
    ) -> Decision:
        source = check_map(grid)
        pose = check_pose(pose_xy_yaw)
        cfg = self.config
        self.counts["decisions"] += 1
        self.cuts.orient(pose)
        reach = math.hypot(cfg.half_length_m, cfg.half_width_m) + cfg.visited_radius_m
        tw = self.cuts.apply(window_of(source, pose[:2], reach))
        view = perimeter_openings(
            tw,
            pose,
            half_length_m=cfg.half_length_m,
            half_width_m=cfg.half_width_m,
            clearance_m=cfg.clearance_m,
            snap_max_m=cfg.snap_max_m,
            max_gap_cells=cfg.max_gap_cells,
        )
        self._extend_track(view, pose)
        if self._look is not None:
            goal_xy, _ = self._look
            self._look = None
            if math.dist(goal_xy, pose[:2]) <= 0.15:
                self.looked.append(goal_xy)  # went there and looked
        visited = self.track.raster(tw, cfg.visited_radius_m)
        self._drop_visited_entries()

        if cfg.look_back_first and self.counts["decisions"] == 1:
            self._look_behind = self._look_behind_turns(tw, pose)
        if self._look_behind:
            self._recent.clear()
            name, look_yaw = self._look_behind.pop(0)
            return self._goal(self._start_xy or pose[:2], name, 0, look_yaw)
        if self._pending_dead_end:
            self._pending_dead_end = False
            return self._next_branch_point(source, pose, "dead end reported")

        self._continued = []
        wide = [o for o in view.wide(cfg.min_opening_m) if not self._blacklisted(o.goal_xy)]
        dist, rows = self._distances(view, wide)
        self._note_junction(view, wide, dist, pose)
        fresh = self._fresh_openings(source, view, wide, visited, dist, rows)
        openings: list[tuple[tuple[float, float], float | None, tuple[float, float] | None]] = [
            (o.goal_xy, None, None) for o in fresh if o.goal_xy is not None
        ]
        inner = self._interior_frontiers(view, dist, pose, [t[0] for t in openings])
        targets = openings + [(goal, yaw, aim) for goal, aim, yaw in inner]
        if len(targets) >= 2:
            self.counts["crossroads"] += 1
            # the openings in the order found (the last one, usually the leftmost, above the
            # others), then the frontiers inside the window, the nearest on top: a mouth the
            # laser only grazed is looked into before the robot leaves it behind
            for goal, yaw, aim in targets:
                self._push(goal, view, yaw, aim)
            return self._pop(source, pose, "crossroad")
        if len(targets) == 1:
            goal, yaw, aim = targets[0]
            if aim is not None:
                self.counts["frontier_goals"] += 1
                self._look = (goal, aim)
                return self._progress(source, pose, goal, "local frontier", yaw)
            return self._progress(source, pose, goal, "continue")
        ahead = self._continuation_ahead(tw, pose)
        if ahead is not None:
            return self._progress(source, pose, ahead.goal_xy, "continue (branch on the stack)")
        self._note_dead_end(view, dist, pose)
        return self._next_branch_point(source, pose, "dead end")

    # -- pieces of the decision ----------------------------------------------------------

    def _turn_limits(
        self, tw: TrinaryWindow, pose: tuple[float, float, float]
    ) -> tuple[float, float]:
        """``turn_limits`` for this robot's footprint and turn margin."""
        cfg = self.config
        return turn_limits(
            tw,
            pose,
            front_m=cfg.robot_front_m,
            rear_m=cfg.robot_rear_m,
            half_width_m=cfg.robot_width_m / 2.0,
            margin_m=cfg.turn_margin_m,
        )

    def _look_behind_turns(
        self, tw: TrinaryWindow, pose: tuple[float, float, float]
    ) -> list[tuple[str, float]]:
        """The turns in place that show the laser what lies behind the start pose.

        Turning round is best. A duct narrower than the robot's swept circle allows only
        part of a turn: then the largest turn each way that keeps the footprint clear of
        the walls (``turn_limits``): with the laser's 240 deg field of view a turn of
        ``a`` rad lets the beams reach ``a`` further back along one wall, then the other.
        Those partial turns are made only with ``partial_look_turns``; otherwise the one
        "look behind" goal asks for the full turn, which the navigator makes if it fits.
        """
        cfg = self.config
        self._start_xy = (pose[0], pose[1])
        left, right = self._turn_limits(tw, pose)
        if not cfg.partial_look_turns or left >= math.pi - 1e-6 or right >= math.pi - 1e-6:
            sign = 1.0 if left >= right else -1.0
            return [("look behind", math.remainder(pose[2] + sign * math.pi, 2 * math.pi))]
        turns = []
        for name, angle in (("look behind (left)", left), ("look behind (right)", -right)):
            if abs(angle) >= cfg.min_look_turn_rad:
                turns.append((name, math.remainder(pose[2] + angle, 2 * math.pi)))
        if turns:
            self.counts["partial_look_turns"] += len(turns)
            turns.append(("look behind (face ahead)", pose[2]))
        return turns

    def _goal(
        self, xy: tuple[float, float] | None, reason: str, branch: int, yaw: float | None = None
    ) -> Goal:
        assert xy is not None
        goal = Goal(float(xy[0]), float(xy[1]), reason, branch, yaw)
        self._recent.append(goal.xy)
        self.counts["goals"] += 1
        self.goals.append(goal)
        return goal

    def _progress(
        self,
        source: MapSource,
        pose: tuple[float, float, float],
        xy: tuple[float, float] | None,
        reason: str,
        yaw: float | None = None,
    ) -> Decision:
        """A goal along the current branch, unless successive goals stopped moving."""
        assert xy is not None
        recent = [*self._recent, (float(xy[0]), float(xy[1]))][-(self.config.converge_steps + 1) :]
        if len(recent) == self.config.converge_steps + 1 and _stalled(
            recent, self.config.converge_m
        ):
            # the costmap brings no new free space here: a dead end (the paper's test)
            self.counts["converged"] += 1
            self._blacklist(xy)
            return self._next_branch_point(source, pose, "goals converged")
        return self._goal(xy, reason, self._branch, yaw)

    def _next_branch_point(
        self, source: MapSource, pose: tuple[float, float, float], why: str
    ) -> Decision:
        self.counts["dead_ends"] += 1
        self._recent.clear()
        return self._pop(source, pose, why)

    def _pop(self, source: MapSource, pose: tuple[float, float, float], why: str) -> Decision:
        while self.stack:
            entry = self.stack.pop()
            if self._blacklisted(entry.xy):
                continue
            state = self._entry_state(source, entry)
            if state is not None:
                self.counts[f"dropped_{state}"] += 1
                continue
            self.counts["popped"] += 1
            self._branch = entry.branch_id
            self._node = entry.junction
            self._leg_m = entry.from_junction_m
            self._widths = []
            if entry.aim is not None:
                self._look = (entry.xy, entry.aim)
            return self._goal(entry.xy, f"branch ({why})", entry.branch_id, entry.yaw)
        if self.config.final_sweep:
            target = self._sweep_target(source, pose)
            if target is not None:
                self.counts["sweep_goals"] += 1
                self._look = (target.xy, target.aim_xy)
                self._branch = self._new_branch()
                self._node = None
                return self._goal(target.xy, f"sweep ({why})", self._branch, target.look_yaw)
        return Complete(
            "branch stack empty" + (", no frontier left" if self.config.final_sweep else "")
        )

    def _sweep_target(
        self, source: MapSource, pose: tuple[float, float, float]
    ) -> FrontierTarget | None:
        """The next frontier of the whole map, from a cache refreshed when it runs dry.

        A search of the whole map (``frontier.frontier_targets``) is the one costly step
        of the explorer; its targets are kept, nearest first, and each is checked again on
        a small window around it before it is used. The whole map is searched again only
        when no cached target is left, so at most a few times per mission.
        """
        cfg = self.config
        for refresh in (False, True):
            if refresh:
                self.counts["sweep_searches"] += 1
                tw = self.cuts.apply(whole_map(source))
                self._sweep_cache = frontier_targets(
                    tw,
                    pose[:2],
                    clearance_m=cfg.clearance_m,
                    min_cells=cfg.sweep_min_cells,
                    open_cells=cfg.sweep_open_cells,
                    wall_gap_cells=cfg.sweep_wall_gap_cells,
                )
            while self._sweep_cache:
                # the nearest to where the robot is now (the costs are from the search's pose)
                near = [math.dist(t.xy, pose[:2]) for t in self._sweep_cache]
                target = self._sweep_cache.pop(int(np.argmin(near)))
                if self._blacklisted(target.xy) or self._blacklisted(target.aim_xy):
                    continue
                if self._looked_from(target.xy):
                    self._blacklist(target.xy)  # looked from there already: still there
                    self._blacklist(target.aim_xy)
                    continue
                if self._still_frontier(source, target):
                    return target
        return None

    def _still_frontier(self, source: MapSource, target: FrontierTarget) -> bool:
        """Is there still a frontier next to the target's aim (on a small window)?"""
        cfg = self.config
        return self._frontier_near(
            source,
            target.aim_xy,
            cfg.sweep_min_cells,
            cfg.sweep_open_cells,
            cfg.sweep_wall_gap_cells,
            from_xy=target.xy,
        )

    def _frontier_near(
        self,
        source: MapSource,
        xy: tuple[float, float],
        min_cells: int,
        open_cells: float,
        wall_gap_cells: int = 2,
        from_xy: tuple[float, float] | None = None,
    ) -> bool:
        """At least ``min_cells`` frontier cells within 0.6 m of the point; with ``from_xy``
        (the goal the frontier is looked at from), only those joined to it by free space.

        A wall mapped twice (a drift corrected late) leaves a strip of free cells behind
        the wall with unknown space beside it: a frontier no robot can reach, which kept a
        branch alive after its real mouth was mapped, and sent the robot back to it.
        """
        near_m = 0.6
        half = near_m if from_xy is None else max(near_m, math.dist(xy, from_xy) + 0.4)
        tw = self.cuts.apply(window_of(source, xy, half))
        free = tw.values == FREE
        frontier = gridops.frontier_mask(
            free, tw.values == UNKNOWN, tw.values == OCCUPIED, open_cells, wall_gap_cells
        )
        xs, ys = gridops.cell_centres(tw)
        frontier &= (np.abs(ys - xy[1]) <= near_m)[:, None] & (np.abs(xs - xy[0]) <= near_m)[
            None, :
        ]
        if from_xy is not None and frontier.any():
            cy, cx = gridops.to_cell(tw, from_xy)
            start = gridops.nearest_cell(free, cy, cx, max_cells=0.3 / tw.resolution_m)
            if start is not None:  # else: no free cell there now, keep the frontier (doubt)
                frontier &= gridops.component_of(free, *start)
        return int(frontier.sum()) >= min_cells

    def _push(
        self,
        xy: tuple[float, float] | None,
        view: WindowView,
        yaw: float | None = None,
        aim: tuple[float, float] | None = None,
    ) -> None:
        assert xy is not None
        branch = self._new_branch()
        junction = self._node
        d = 0.0
        if junction is not None:
            n = self.topology.nodes[junction]
            d = math.hypot(n.x_m - xy[0], n.y_m - xy[1])
        self.stack.append(StackEntry((float(xy[0]), float(xy[1])), branch, junction, d, yaw, aim))
        self.counts["pushed"] += 1

    def _new_branch(self) -> int:
        branch = self._next_branch
        self._next_branch += 1
        self.counts["branches"] += 1
        return branch

    def _distances(
        self, view: WindowView, wide: list[Opening]
    ) -> tuple[FloatArray, list[FloatArray]]:
        """Path lengths in the window's free component from the robot and from each opening."""
        graph = gridops.cost_graph(view.component, view.tw.resolution_m)
        sources = []
        if view.robot_cell is not None:
            sources.append(graph.node(*view.robot_cell))
        sources += [graph.node(*o.goal_cell) for o in wide if o.goal_cell is not None]
        sources = [s if s >= 0 else 0 for s in sources]
        if not sources:
            inf = np.full(view.tw.shape, np.inf)
            return inf, [inf for _ in wide]
        dist = graph.distances(sources)
        return dist[0], [dist[i + 1] for i in range(len(wide))]

    def _fresh_openings(
        self,
        source: MapSource,
        view: WindowView,
        wide: list[Opening],
        visited: BoolArray,
        dist: FloatArray,
        rows: list[FloatArray],
    ) -> list[Opening]:
        """The openings worth a branch: not explored, not mapped, not already on the stack."""
        cfg = self.config
        fresh = []
        for o, row in zip(wide, rows, strict=True):
            assert o.goal_cell is not None and o.goal_xy is not None
            if (
                visited[o.goal_cell]
                or self.track.distance(np.array(o.goal_xy))[0] <= cfg.visited_radius_m
            ):
                self.counts["skipped_explored"] += 1
                self.skips.append((o.goal_xy, "visited"))
                continue
            entry = self._continues_stack_entry(view, o, dist, row)
            if entry is not None:
                self.counts["skipped_duplicate"] += 1
                self.skips.append((o.goal_xy, "duplicate"))
                self._continued.append((o, entry))
                continue
            if self._beyond_is_mapped(source, view, o):
                self.counts["skipped_explored"] += 1
                self.skips.append((o.goal_xy, "mapped"))
                continue
            fresh.append(o)
        return fresh

    def _continues_stack_entry(
        self, view: WindowView, o: Opening, dist: FloatArray, row: FloatArray
    ) -> StackEntry | None:
        """The stack entry whose branch the opening continues (the entry lies on the robot's
        shortest path to the opening, or the opening on the path to it), if any."""
        assert o.goal_cell is not None
        d_ro = dist[o.goal_cell]
        tol = self.config.same_branch_tol_m
        for entry in self.stack:
            cell = gridops.to_cell(view.tw, entry.xy)
            if not gridops.inside(view.tw.shape, *cell) or not math.isfinite(dist[cell]):
                continue
            d_rs, d_so = dist[cell], row[cell]
            if d_so <= tol * 2 or d_rs + d_so <= d_ro + tol or d_ro + d_so <= d_rs + tol:
                return entry
        return None

    def _continuation_ahead(
        self, tw: TrinaryWindow, pose: tuple[float, float, float]
    ) -> Opening | None:
        """Of the openings skipped because they continue a stack entry, the one ahead of the
        robot nearest its heading; its entry leaves the stack (the robot drives through it).

        With no fresh target left, the branch the robot is on still goes on when such an
        opening lies ahead: the entry was pushed from a crossroad a little way back and the
        robot has been driving along its branch since. Calling that a dead end would pop
        the top of the stack instead, often a branch behind the robot, and a robot that
        cannot turn in a narrow duct would be sent back along a loop it half explored.
        Where the robot can turn round (``turn_limits``) going back is cheap, and the
        paper's rule (dead end, pop the top of the stack) stands.
        """
        if not self._continued:
            return None
        left, right = self._turn_limits(tw, pose)
        if max(left, right) >= math.pi - 1e-6:
            return None
        x, y, yaw = pose
        best: tuple[float, Opening, StackEntry] | None = None
        for o, entry in self._continued:
            assert o.goal_xy is not None
            dx, dy = o.goal_xy[0] - x, o.goal_xy[1] - y
            if dx * math.cos(yaw) + dy * math.sin(yaw) <= self.config.ahead_m:
                continue
            off = abs(math.remainder(math.atan2(dy, dx) - yaw, 2 * math.pi))
            if entry in self.stack and (best is None or off < best[0]):
                best = (off, o, entry)
        if best is None:
            return None
        self.stack.remove(best[2])
        self.counts["continued"] += 1
        return best[1]

    def _beyond_is_mapped(self, source: MapSource, view: WindowView, o: Opening) -> bool:
        """The free space beyond the opening (outside the window, off the track) is closed."""
        cfg = self.config
        probe = self.cuts.apply(window_of(source, o.mean_xy, cfg.probe_m))
        inside, _, _ = rect_cells(probe, view.rect)
        free = probe.values == FREE
        seeds = np.zeros(probe.shape, dtype=bool)
        for cy, cx in o.cells:
            x, y = gridops.to_xy(view.tw, cy, cx)
            py, px = gridops.to_cell(probe, (x, y))
            if gridops.inside(probe.shape, py, px):
                seeds[py, px] = True
        visited = self.track.raster(probe, cfg.visited_radius_m)
        mask = free & ~visited & (~inside | seeds)
        return _closed(probe, mask, seeds & mask, cfg.min_frontier_cells)

    def _entry_state(self, source: MapSource, entry: StackEntry) -> str | None:
        """``visited`` (the track passed it), ``mapped`` (the space beyond is closed), or None."""
        cfg = self.config
        if entry.aim is not None:  # a frontier seen inside a window: is it still there?
            if self._frontier_near(
                source, entry.aim, cfg.min_frontier_cells, 2.0, from_xy=entry.xy
            ):
                return None
            return "mapped"
        if self.track.distance(np.array(entry.xy))[0] <= cfg.visited_radius_m:
            return "visited"
        probe = self.cuts.apply(window_of(source, entry.xy, cfg.probe_m))
        cy, cx = gridops.to_cell(probe, entry.xy)
        visited = self.track.raster(probe, cfg.visited_radius_m)
        mask = (probe.values == FREE) & ~visited
        seeds = np.zeros(probe.shape, dtype=bool)
        if gridops.inside(probe.shape, cy, cx):
            seeds[cy, cx] = True
        if (seeds & mask).any() and _closed(probe, mask, seeds & mask, cfg.min_frontier_cells):
            return "mapped"
        return None

    def _drop_visited_entries(self) -> None:
        if not self.stack or not self.track.segments:
            return
        last = np.array([self.track.segments[-1]])
        pts = np.array([e.xy for e in self.stack])
        near = segment_distances(pts[:, 0], pts[:, 1], last) <= self.config.visited_radius_m
        near &= np.array([e.aim is None for e in self.stack])  # frontiers: checked at pop
        if near.any():
            self.counts["dropped_visited"] += int(near.sum())
            self.stack = [e for e, gone in zip(self.stack, near, strict=True) if not gone]

    def _interior_frontiers(
        self,
        view: WindowView,
        dist: FloatArray,
        pose: tuple[float, float, float],
        on_the_way_to: list[tuple[float, float]],
    ) -> list[tuple[tuple[float, float], tuple[float, float], float]]:
        """Frontiers inside the window worth a look: (drivable goal, what to look at, yaw).

        The mouth of a side branch the laser only grazed does not reach the window's edge
        yet, nor does the duct beyond a bend: both show as free space beside unknown space.
        A frontier on the way to an opening is left out (the robot will see it passing).
        """
        cfg = self.config
        tw = view.tw
        unknown = (tw.values == UNKNOWN) & view.inside
        frontier = gridops.frontier_mask(view.component, unknown, tw.values == OCCUPIED)
        cost = np.where(view.drivable, dist, np.inf)
        found = gridops.cluster_goals(
            frontier,
            view.drivable,
            cost,
            tw.resolution_m,
            min_cells=cfg.min_frontier_cells,
            snap_max_m=cfg.snap_max_m,
            clearance=view.clearance,
            unknown=gridops.open_unknown(unknown, tw.values == OCCUPIED),
        )
        # the way to each opening, less its first 0.6 m: a frontier right beside the robot
        # is not passed on the way, whatever the direction
        ways_list = []
        for gx, gy in on_the_way_to:
            length = math.hypot(gx - pose[0], gy - pose[1])
            if length > 0.6:
                t = 0.6 / length
                ways_list.append(
                    (pose[0] + t * (gx - pose[0]), pose[1] + t * (gy - pose[1]), gx, gy)
                )
        ways = np.array(ways_list, dtype=np.float64).reshape(-1, 4)
        out = []
        for k in np.argsort(-found.costs, kind="stable"):  # the nearest last (on top)
            goal = gridops.to_xy(tw, *found.goal_cells[k])
            aim = gridops.to_xy(tw, *found.aim_cells[k])
            if self._blacklisted(goal) or self._blacklisted(aim):
                continue
            if self._looked_from(goal):
                self._blacklist(goal)  # looked from here already and it is still there
                self._blacklist(aim)
                continue
            if (
                segment_distances(np.array([aim[0]]), np.array([aim[1]]), ways)[0]
                < self.config.on_the_way_m
            ):
                continue
            yaw = math.atan2(aim[1] - goal[1], aim[0] - goal[0])
            here = math.dist(goal, pose[:2]) < cfg.converge_m
            if here and abs(math.remainder(yaw - pose[2], 2 * math.pi)) < 0.5:
                self._blacklist(aim)  # standing at it, facing it, and it stays: unreachable
                continue
            out.append((goal, aim, yaw))
        return out

    def _extend_track(self, view: WindowView, pose: tuple[float, float, float]) -> None:
        here = (pose[0], pose[1])
        last = self._last_pose
        linked = False
        if last is not None:
            gap = math.hypot(here[0] - last[0], here[1] - last[1])
            if gap <= self.config.link_max_m and _chord_free(view.tw, last[:2], here):
                self.track.add(last[:2], here)
                linked = True
                self._leg_m += gap
                self._sample_widths(view.tw, last[:2], here)
        if not linked:
            self.track.add(here, here)
        if not self.topology.nodes:
            self._node = self.topology.add_node("start", *here)
            self._leg_m = 0.0
        self._last_pose = pose

    def _sample_widths(
        self, tw: TrinaryWindow, a: tuple[float, float], b: tuple[float, float]
    ) -> None:
        length = math.hypot(b[0] - a[0], b[1] - a[1])
        if length < 1e-6:
            return
        n = max(int(length / 0.2), 1)
        t = (np.arange(n) + 0.5) / n
        pts = np.column_stack([a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1])])
        widths = measure_widths(tw, pts, np.full(n, math.atan2(b[1] - a[1], b[0] - a[0])))
        self._widths += [float(w) for w in widths if math.isfinite(w)]

    def _close_edge(self, node: int, extra_m: float = 0.0) -> None:
        if self._node is not None:
            width = float(np.median(self._widths)) if self._widths else None
            self.topology.add_edge(self._node, node, max(self._leg_m + extra_m, 0.0), width)
        self._node = node
        self._widths = []

    def _note_junction(
        self,
        view: WindowView,
        wide: list[Opening],
        dist: FloatArray,
        pose: tuple[float, float, float],
    ) -> None:
        """Three or more runs meet in the window: a junction node (merged if known)."""
        if len(wide) < 3 or view.robot_cell is None:
            return
        graph = gridops.cost_graph(view.component, view.tw.resolution_m)
        sources = [graph.node(*o.goal_cell) for o in wide if o.goal_cell is not None]
        rows = graph.distances([s for s in sources if s >= 0])
        total = rows.sum(axis=0)
        if not np.isfinite(total).any():
            return
        iy, ix = np.unravel_index(int(np.argmin(total)), total.shape)
        jx, jy = gridops.to_xy(view.tw, float(iy), float(ix))
        node = self.topology.add_node("junction", jx, jy)
        d = float(dist[iy, ix]) if math.isfinite(dist[iy, ix]) else 0.0
        ahead = (jx - pose[0]) * math.cos(pose[2]) + (jy - pose[1]) * math.sin(pose[2]) > 0
        if node != self._node:
            self._close_edge(node, d if ahead else -d)
            self._leg_m = -d if ahead else d

    def _note_dead_end(
        self, view: WindowView, dist: FloatArray, pose: tuple[float, float, float]
    ) -> None:
        """A run ends here: at a wall (dead end) or in explored space (a loop closed)."""
        x, y, yaw = pose
        ahead_visited = [
            o
            for o in view.wide(self.config.min_opening_m)
            if o.goal_xy is not None
            and (o.goal_xy[0] - x) * math.cos(yaw) + (o.goal_xy[1] - y) * math.sin(yaw) > 0.3
        ]
        if ahead_visited:
            gx, gy = ahead_visited[0].goal_xy  # type: ignore[misc]
            known = self.topology.nearest(gx, gy, within_m=2.5 * self.config.half_length_m)
            if known is not None:
                n = self.topology.nodes[known]
                self._close_edge(known, math.hypot(n.x_m - x, n.y_m - y))
                return
        reach = np.where(np.isfinite(dist), dist, -1.0)
        iy, ix = np.unravel_index(int(np.argmax(reach)), reach.shape)
        end = gridops.to_xy(view.tw, float(iy), float(ix)) if reach[iy, ix] > 0 else (x, y)
        node = self.topology.add_node("dead_end", *end)
        self._close_edge(node, float(max(reach[iy, ix], 0.0)))
        self.dead_ends.append((end[0], end[1], "no opening"))

    def _end_branch_at(self, kind: str, x: float, y: float, reason: str) -> None:
        node = self.topology.add_node(kind, x, y)
        extra = 0.0
        if self._last_pose is not None:
            extra = math.hypot(x - self._last_pose[0], y - self._last_pose[1])
        self._close_edge(node, extra)
        self.dead_ends.append((x, y, reason))
        self._pending_dead_end = True

    def _cut(self, kind: str, x: float, y: float) -> None:
        self.cuts.add(kind, x, y)  # oriented at the next decision (``HazardCuts.orient``)
        self._blacklist((x, y))

    def _looked_from(self, xy: tuple[float, float]) -> bool:
        if not self.looked:
            return False
        pts = np.asarray(self.looked)
        return bool((np.hypot(pts[:, 0] - xy[0], pts[:, 1] - xy[1]) <= 0.2).any())

    def _blacklist(self, xy: tuple[float, float]) -> None:
        self.counts["blacklisted"] += 1
        self.blacklist.append((float(xy[0]), float(xy[1])))

    def _blacklisted(self, xy: tuple[float, float] | None) -> bool:
        if xy is None or not self.blacklist:
            return False
        pts = np.asarray(self.blacklist)
        return bool(
            (np.hypot(pts[:, 0] - xy[0], pts[:, 1] - xy[1]) <= self.config.blacklist_radius_m).any()
        )


# ---------------------------------------------------------------------------- helpers


def footprint_outline(
    front_m: float, rear_m: float, half_width_m: float, step_m: float
) -> FloatArray:
    """Points (n, 2) every ``step_m`` round the footprint rectangle (base_link frame)."""
    corners = [(front_m, half_width_m), (-rear_m, half_width_m)]
    corners += [(-rear_m, -half_width_m), (front_m, -half_width_m)]
    pts = []
    for (ax, ay), (bx, by) in zip(corners, corners[1:] + corners[:1], strict=True):
        n = max(math.ceil(math.hypot(bx - ax, by - ay) / step_m), 1)
        t = np.arange(n) / n
        pts.append(np.column_stack([ax + t * (bx - ax), ay + t * (by - ay)]))
    return np.vstack(pts)


def turn_limits(
    tw: TrinaryWindow,
    pose: tuple[float, float, float],
    *,
    front_m: float,
    rear_m: float,
    half_width_m: float,
    margin_m: float,
    step_rad: float = 0.05,
) -> tuple[float, float]:
    """How far (rad, up to pi) the robot can turn in place left and right from ``pose``
    with every footprint on the way at least ``margin_m`` from the occupied cells.

    A point's clearance is its distance to the centre of the occupied cell nearest its
    cell (a wall lies anywhere in its cell: half a cell either way; the navigation checks
    the turn again on its laser points and refuses it if it does not fit). Unknown cells
    are no obstacle, as in the navigation's turn test: the walls beside the robot are
    seen, the ones behind the laser's view are taken to run on straight.
    """
    occupied = tw.values == OCCUPIED
    res = tw.resolution_m
    if not occupied.any():
        return (math.pi, math.pi)
    _, (ny, nx) = ndimage.distance_transform_edt(~occupied, return_indices=True)
    xs, ys = gridops.cell_centres(tw)
    outline = footprint_outline(front_m, rear_m, half_width_m, res / 4.0)
    x, y, yaw = pose
    out = []
    for sign in (1.0, -1.0):
        reached = 0.0
        for a in [*np.arange(step_rad, math.pi, step_rad), math.pi]:
            c, s = math.cos(yaw + sign * a), math.sin(yaw + sign * a)
            px = x + c * outline[:, 0] - s * outline[:, 1]
            py = y + s * outline[:, 0] + c * outline[:, 1]
            ix = np.floor(px / res).astype(np.int64) - tw.ix0
            iy = np.floor(py / res).astype(np.int64) - tw.iy0
            ok = (ix >= 0) & (ix < tw.shape[1]) & (iy >= 0) & (iy < tw.shape[0])
            clear = np.full(px.shape, np.inf)
            wy, wx = ny[iy[ok], ix[ok]], nx[iy[ok], ix[ok]]  # the nearest wall cell's centre
            clear[ok] = np.hypot(px[ok] - xs[wx], py[ok] - ys[wy])
            if clear.min() < margin_m:
                break
            reached = float(a)
        out.append(reached)
    return (out[0], out[1])


def _stalled(recent: list[tuple[float, float]], converge_m: float) -> bool:
    pts = np.asarray(recent)
    return bool((np.hypot(*np.diff(pts, axis=0).T) < converge_m).all())


def _hazard_kind(reason: str) -> str | None:
    text = reason.lower()
    for kind in ("hole", "bar", "bump"):
        if kind in text:
            return kind
    if "bumper" in text or "contact" in text:
        return "bump"
    return None


def _chord_free(tw: TrinaryWindow, a: tuple[float, float], b: tuple[float, float]) -> bool:
    """No occupied cell on the straight line from ``a`` to ``b`` (cells outside: not free)."""
    length = math.hypot(b[0] - a[0], b[1] - a[1])
    n = max(int(length / (tw.resolution_m * 0.5)), 1) + 1
    t = np.linspace(0.0, 1.0, n)
    res = tw.resolution_m
    ix = np.floor((a[0] + t * (b[0] - a[0])) / res).astype(np.int64) - tw.ix0
    iy = np.floor((a[1] + t * (b[1] - a[1])) / res).astype(np.int64) - tw.iy0
    ny, nx = tw.shape
    ok = (ix >= 0) & (ix < nx) & (iy >= 0) & (iy < ny)
    if not ok.all():
        return False
    return not (tw.values[iy, ix] == OCCUPIED).any()


def _closed(tw: TrinaryWindow, mask: BoolArray, seeds: BoolArray, min_frontier: int) -> bool:
    """The part of ``mask`` connected to ``seeds`` is closed: it stays off the window's edges
    and no free cell of it touches open unknown space.

    Looser than the frontier used for goals (open when in doubt: either free cells beside
    unknown cells 1.5 cells from a wall, or free cells beside any unknown cell but not
    beside a wall): a branch called closed is never visited, one called open only costs a
    visit.
    """
    if not seeds.any():
        return False
    labels, _ = ndimage.label(mask, structure=gridops.FOUR)
    ids = np.unique(labels[seeds])
    region = np.isin(labels, ids[ids > 0])
    if region[0, :].any() or region[-1, :].any() or region[:, 0].any() or region[:, -1].any():
        return False
    unknown, occupied = tw.values == UNKNOWN, tw.values == OCCUPIED
    if gridops.frontier_mask(region, unknown, occupied, 1.5).any():
        return False  # free space next to open unknown space
    beside_unknown = region & ndimage.binary_dilation(unknown, structure=gridops.FOUR)
    away_from_walls = ~ndimage.binary_dilation(occupied, structure=gridops.EIGHT)
    return not (beside_unknown & away_from_walls).any()
