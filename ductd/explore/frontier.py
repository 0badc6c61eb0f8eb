"""A frontier-exploration baseline (after ROS explore_lite), for comparison with Map Edge.

A *frontier* cell is a free cell with an unknown 4-neighbour. Frontier cells reachable
from the robot through free space are grouped into 8-connected clusters
(``scipy.ndimage.label``); clusters smaller than ``min_cells`` are noise (gaps in a wall
line) and ignored. Each cluster's goal is the drivable cell (clearance >= the robot's half
width, connected to the robot) nearest to its centroid. The robot goes to the cheapest
goal: by default the path cost of Dijkstra over the drivable cells (longer near walls), or
an injected ``cost_fn``. Goals that failed, or that the robot reached without the frontier
going away, are blacklisted; when no reachable, non-blacklisted frontier remains, the
exploration is ``Complete``.

The search is bounded: it first looks in a square window of ``search_m`` around the robot;
only if that window holds no frontier, or its best goal costs more than the distance to the
window's edge (a goal outside could then be cheaper), is the whole map searched.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from ..slam.grid import FREE, OCCUPIED, UNKNOWN
from . import gridops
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

#: ``cost_fn(robot_xy, goals_xy (k, 2)) -> costs (k,)``, inf where unreachable.
CostFn = Callable[[tuple[float, float], FloatArray], FloatArray]


@dataclass(frozen=True, slots=True)
class FrontierTarget:
    xy: tuple[float, float]  # the drivable goal
    aim_xy: tuple[float, float]  # the frontier cell it looks at
    cost_m: float
    size_cells: int

    @property
    def look_yaw(self) -> float:
        return math.atan2(self.aim_xy[1] - self.xy[1], self.aim_xy[0] - self.xy[0])


def drivable_space(
    tw: TrinaryWindow, robot_xy: tuple[float, float], clearance_m: float
) -> tuple[npt.NDArray[np.bool_], npt.NDArray[np.bool_], FloatArray, tuple[int, int]] | None:
    """(free component of the robot, drivable cells connected to it, clearance, start cell)."""
    res = tw.resolution_m
    free = tw.values == FREE
    ry, rx = gridops.to_cell(tw, robot_xy)
    start = (ry, rx) if gridops.inside(tw.shape, ry, rx) and free[ry, rx] else None
    if start is None:
        start = gridops.nearest_cell(free, ry, rx, max_cells=0.3 / res)
    if start is None:
        return None
    component = gridops.component_of(free, *start)
    clearance = gridops.clearance_m(tw.values == OCCUPIED, res)
    standable = component & (clearance >= clearance_m - 1e-9)
    begin = start if standable[start] else gridops.nearest_cell(standable, *start, 0.3 / res)
    if begin is None:
        return None
    return component, gridops.component_of(standable, *begin), clearance, begin


def frontier_targets(
    tw: TrinaryWindow,
    robot_xy: tuple[float, float],
    *,
    clearance_m: float = ROBOT_WIDTH_M / 2.0,
    min_cells: int = 4,
    snap_max_m: float = 0.4,
    cost_fn: CostFn | None = None,
    open_cells: float = 2.0,
    wall_gap_cells: int = 2,
) -> list[FrontierTarget]:
    """Every reachable frontier cluster of the window as a drivable goal, cheapest first."""
    res = tw.resolution_m
    space = drivable_space(tw, robot_xy, clearance_m)
    if space is None:
        return []
    component, drivable, clearance, begin = space
    frontier = gridops.frontier_mask(component, tw.values == UNKNOWN, tw.values == OCCUPIED)
    if cost_fn is None:
        factor = gridops.wall_cost(clearance, clearance_m)
        graph = gridops.cost_graph(drivable, res, factor)
        cost = graph.distances([graph.node(*begin)])[0]
    else:
        cost = np.where(drivable, 0.0, np.inf)  # any drivable cell; costs come from cost_fn
    found = gridops.cluster_goals(
        frontier,
        drivable,
        cost,
        res,
        min_cells=min_cells,
        snap_max_m=snap_max_m,
        clearance=clearance,
        unknown=gridops.open_unknown(tw.values == UNKNOWN, tw.values == OCCUPIED, open_cells),
    )
    goals = np.column_stack(
        [
            (tw.ix0 + found.goal_cells[:, 1] + 0.5) * res,
            (tw.iy0 + found.goal_cells[:, 0] + 0.5) * res,
        ]
    )
    aims = np.column_stack(
        [(tw.ix0 + found.aim_cells[:, 1] + 0.5) * res, (tw.iy0 + found.aim_cells[:, 0] + 0.5) * res]
    )
    costs = found.costs
    if cost_fn is not None and goals.shape[0]:
        costs = np.asarray(cost_fn((float(robot_xy[0]), float(robot_xy[1])), goals), float)
    order = np.argsort(costs, kind="stable")
    return [
        FrontierTarget(
            (float(goals[i, 0]), float(goals[i, 1])),
            (float(aims[i, 0]), float(aims[i, 1])),
            float(costs[i]),
            int(found.sizes[i]),
        )
        for i in order
        if math.isfinite(costs[i])
    ]


def _allowed(
    targets: list[FrontierTarget], blacklist: Sequence[tuple[float, float]], radius_m: float
) -> list[FrontierTarget]:
    if not blacklist:
        return targets
    pts = np.asarray(blacklist, dtype=np.float64)
    return [
        t
        for t in targets
        if not (np.hypot(pts[:, 0] - t.xy[0], pts[:, 1] - t.xy[1]) <= radius_m).any()
        and not (np.hypot(pts[:, 0] - t.aim_xy[0], pts[:, 1] - t.aim_xy[1]) <= radius_m).any()
    ]


def nearest_frontier(
    source: MapSource,
    pose_xy_yaw: tuple[float, float, float],
    *,
    clearance_m: float = ROBOT_WIDTH_M / 2.0,
    min_cells: int = 4,
    blacklist: Sequence[tuple[float, float]] = (),
    blacklist_radius_m: float = 0.3,
    cuts: gridops.HazardCuts | None = None,
    search_m: float = 6.0,
    cost_fn: CostFn | None = None,
    min_distance_m: float = 0.0,
    open_cells: float = 2.0,
) -> FrontierTarget | None:
    """The cheapest reachable, non-blacklisted frontier goal, or None (bounded search)."""
    robot = (float(pose_xy_yaw[0]), float(pose_xy_yaw[1]))
    apply = cuts.apply if cuts is not None else (lambda tw: tw)

    def search(tw: TrinaryWindow) -> list[FrontierTarget]:
        found = frontier_targets(
            apply(tw),
            robot,
            clearance_m=clearance_m,
            min_cells=min_cells,
            cost_fn=cost_fn,
            open_cells=open_cells,
        )
        found = [t for t in found if math.dist(t.xy, robot) >= min_distance_m]
        return _allowed(found, blacklist, blacklist_radius_m)

    local = window_of(source, robot, search_m)
    found = search(local)
    if found and found[0].cost_m <= search_m - 0.5:
        return found[0]
    everything = whole_map(source)
    if (
        everything.shape == local.shape
        and everything.ix0 == local.ix0
        and everything.iy0 == local.iy0
    ):
        return found[0] if found else None
    found = search(everything)
    return found[0] if found else None


@dataclass(frozen=True, slots=True)
class FrontierConfig:
    clearance_m: float = ROBOT_WIDTH_M / 2.0
    min_cells: int = 2
    blacklist_radius_m: float = 0.3
    search_m: float = 6.0
    reached_m: float = 0.15  # the robot is "at" its last goal within this
    same_goal_m: float = 0.20  # ... and the same goal again means no progress
    look_back_first: bool = True  # first turn round at the start: the laser never saw behind

    def __post_init__(self) -> None:
        if not (self.clearance_m > 0 and self.search_m > 1.0 and self.min_cells >= 1):
            raise ValueError("FrontierConfig: clearance_m > 0, search_m > 1, min_cells >= 1")


class FrontierExplorer:
    """Nearest reachable frontier with blacklisting (explore_lite), ``types.Explorer``."""

    def __init__(self, config: FrontierConfig | None = None, cost_fn: CostFn | None = None) -> None:
        self.config = config or FrontierConfig()
        self.cost_fn = cost_fn
        self.blacklist: list[tuple[float, float]] = []
        self.cuts = gridops.HazardCuts()
        self.goals: list[Goal] = []
        self.dead_ends: list[tuple[float, float, str]] = []
        self._last_goal: Goal | None = None
        self.looked: list[tuple[float, float]] = []  # goals reached (and looked from)
        self._last_pose: tuple[float, float, float] | None = None
        self.counts = {"decisions": 0, "goals": 0, "failures": 0, "blacklisted": 0, "hazards": 0}

    def decide(
        self, grid: MapSource, pose_xy_yaw: tuple[float, float, float], now_s: float
    ) -> Decision:
        source = check_map(grid)
        pose = check_pose(pose_xy_yaw)
        cfg = self.config
        self.counts["decisions"] += 1
        self._last_pose = pose
        self.cuts.orient(pose)
        last = self._last_goal
        if last is not None and math.dist(pose[:2], last.xy) <= cfg.reached_m:
            self.looked.append(last.xy)  # arrived and looked
        self._last_goal = None
        if cfg.look_back_first and self.counts["decisions"] == 1:
            yaw = math.remainder(pose[2] + math.pi, 2 * math.pi)
            return Goal(pose[0], pose[1], "look behind", 0, yaw)
        for _ in range(8):  # each pass may blacklist the goal it would repeat
            target = nearest_frontier(
                source,
                pose,
                clearance_m=cfg.clearance_m,
                min_cells=cfg.min_cells,
                blacklist=self.blacklist,
                blacklist_radius_m=cfg.blacklist_radius_m,
                cuts=self.cuts,
                search_m=cfg.search_m,
                cost_fn=self.cost_fn,
            )
            if target is None:
                return Complete("no reachable frontier left")
            if self._looked_from(target.xy):
                # looked from there already and it is still the best: cannot be resolved
                self._add_blacklist(target.xy)
                self._add_blacklist(target.aim_xy)
                continue
            goal = Goal(
                target.xy[0], target.xy[1], "nearest frontier", len(self.goals), target.look_yaw
            )
            self._last_goal = goal
            self.goals.append(goal)
            self.counts["goals"] += 1
            return goal
        return Complete("every frontier near the robot blacklisted")

    def report_failure(self, goal: Goal, reason: str) -> None:
        self.counts["failures"] += 1
        self._add_blacklist(goal.xy)

    def report_dead_end(self, x_m: float, y_m: float, reason: str) -> None:
        x, y = float(x_m), float(y_m)
        if not (math.isfinite(x) and math.isfinite(y)):
            raise ValueError(f"dead end position must be finite, got ({x_m}, {y_m})")
        self.dead_ends.append((x, y, reason))
        self._cut("bump", x, y)

    def report_hazard(self, kind: str, x_m: float, y_m: float) -> None:
        kind, x, y = check_hazard(kind, x_m, y_m)
        self.counts["hazards"] += 1
        self._cut(kind, x, y)

    def summary(self) -> dict[str, Any]:
        return {"explorer": "frontier", **self.counts, "dead_ends": len(self.dead_ends)}

    def _cut(self, kind: str, x: float, y: float) -> None:
        self.cuts.add(kind, x, y)  # oriented at the next decision (``HazardCuts.orient``)
        self._add_blacklist((x, y))

    def _looked_from(self, xy: tuple[float, float]) -> bool:
        if not self.looked:
            return False
        pts = np.asarray(self.looked)
        near = np.hypot(pts[:, 0] - xy[0], pts[:, 1] - xy[1]) <= self.config.same_goal_m
        return bool(near.any())

    def _add_blacklist(self, xy: tuple[float, float]) -> None:
        self.counts["blacklisted"] += 1
        self.blacklist.append((float(xy[0]), float(xy[1])))
