"""The frontier baseline: frontier clusters, nearest reachable goal, blacklisting, completion."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import numpy.typing as npt
import pytest

from drivers.sim.geometry import WorldGeometry
from drivers.sim.world import load_world
from ductd.explore.frontier import (
    FrontierConfig,
    FrontierExplorer,
    frontier_targets,
    nearest_frontier,
)
from ductd.explore.harness import rasterise_world
from ductd.explore.types import Complete, Explorer, Goal, TrinaryWindow
from ductd.slam.grid import FREE, UNKNOWN

WORLDS = Path(__file__).resolve().parent.parent / "configs" / "worlds"


def world_map(name: str) -> TrinaryWindow:
    return rasterise_world(WorldGeometry(load_world(WORLDS / f"{name}.toml")))


def forget(tw: TrinaryWindow, keep: npt.NDArray[np.bool_]) -> TrinaryWindow:
    """Free cells outside ``keep`` become unknown (not yet seen)."""
    values = np.where((tw.values == FREE) & ~keep, UNKNOWN, tw.values).astype(np.int8)
    return TrinaryWindow(tw.ix0, tw.iy0, tw.resolution_m, values)


def xy_grid(tw: TrinaryWindow) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    ny, nx = tw.shape
    xs = (tw.ix0 + np.arange(nx) + 0.5) * tw.resolution_m
    ys = (tw.iy0 + np.arange(ny) + 0.5) * tw.resolution_m
    return np.meshgrid(xs, ys)


def test_explorers_follow_the_protocol() -> None:
    assert isinstance(FrontierExplorer(), Explorer)
    from ductd.explore.mapedge import MapEdgeExplorer

    assert isinstance(MapEdgeExplorer(), Explorer)


def test_the_nearest_frontier_wins() -> None:
    tw = world_map("straight")  # map x from -0.3 to 5.7
    gx, _ = xy_grid(tw)
    seen = forget(tw, (gx > 1.0) & (gx < 3.0))  # unknown both sides of the robot
    targets = frontier_targets(seen, (1.5, 0.0))
    assert len(targets) == 2
    assert targets[0].xy[0] < 1.5 < targets[1].xy[0]  # 0.5 m behind, then 1.5 m ahead
    assert targets[0].cost_m < targets[1].cost_m
    assert targets[0].aim_xy[0] < targets[0].xy[0]  # it looks towards the unknown


def test_a_fully_mapped_world_has_no_frontier() -> None:
    tw = world_map("t_junction")
    assert frontier_targets(tw, (1.0, 0.0)) == []
    ex = FrontierExplorer(FrontierConfig(look_back_first=False))
    assert isinstance(ex.decide(tw, (1.0, 0.0, 0.0), 0.0), Complete)


def test_wall_gaps_are_not_frontiers() -> None:
    tw = world_map("straight")
    values = tw.values.copy()
    # knock a 3-cell hole in the north wall: free beside unknown, but behind a wall
    _ny, nx = tw.shape
    wall_rows = np.nonzero((values == 100).sum(axis=1) > nx // 2)[0]
    row = int(wall_rows.max())
    values[row, 40:43] = UNKNOWN
    gapped = TrinaryWindow(tw.ix0, tw.iy0, tw.resolution_m, values)
    assert frontier_targets(gapped, (1.0, 0.0)) == []


def test_unreachable_frontiers_are_ignored() -> None:
    tw = world_map("straight")
    gx, _ = xy_grid(tw)
    values = forget(tw, gx < 4.0).values.copy()
    values[:, np.nonzero((gx[0] > 2.0) & (gx[0] < 2.1))[0]] = 100  # a wall across the duct
    blocked = TrinaryWindow(tw.ix0, tw.iy0, tw.resolution_m, values)
    assert frontier_targets(blocked, (1.0, 0.0)) == []


def test_a_cost_callback_decides_the_order() -> None:
    tw = world_map("straight")
    gx, _ = xy_grid(tw)
    seen = forget(tw, (gx > 1.0) & (gx < 3.0))

    def prefer_far_east(robot: tuple[float, float], goals: npt.NDArray[np.float64]):  # type: ignore[no-untyped-def]
        return -goals[:, 0]

    targets = frontier_targets(seen, (1.5, 0.0), cost_fn=prefer_far_east)
    assert targets[0].xy[0] > 2.5


def test_bounded_search_still_finds_a_far_frontier() -> None:
    tw = world_map("straight40")
    gx, _ = xy_grid(tw)
    seen = forget(tw, gx < 30.0)
    target = nearest_frontier(seen, (1.0, 0.0, 0.0), search_m=4.0)
    assert target is not None and target.xy[0] > 29.0


def test_blacklisted_goals_are_skipped_and_completion_follows() -> None:
    tw = world_map("straight")
    gx, _ = xy_grid(tw)
    seen = forget(tw, gx < 3.0)
    ex = FrontierExplorer(FrontierConfig(look_back_first=False))
    goal = ex.decide(seen, (1.0, 0.0, 0.0), 0.0)
    assert isinstance(goal, Goal) and goal.x_m > 2.0
    ex.report_failure(goal, "no path")
    assert isinstance(ex.decide(seen, (1.0, 0.0, 0.0), 0.0), Complete)


def test_reaching_a_frontier_that_stays_blacklists_it() -> None:
    tw = world_map("straight")
    gx, _ = xy_grid(tw)
    seen = forget(tw, gx < 3.0)  # the map never changes: the frontier stays
    ex = FrontierExplorer(FrontierConfig(look_back_first=False))
    goal = ex.decide(seen, (1.0, 0.0, 0.0), 0.0)
    assert isinstance(goal, Goal)
    again = ex.decide(seen, (goal.x_m, goal.y_m, 0.0), 1.0)  # arrived, looked
    assert isinstance(again, Complete)
    assert ex.counts["blacklisted"] >= 1
    assert ex.looked == [goal.xy]


def test_a_hazard_closes_the_way_beyond_it() -> None:
    tw = world_map("straight")
    gx, _ = xy_grid(tw)
    seen = forget(tw, gx < 3.0)
    ex = FrontierExplorer(FrontierConfig(look_back_first=False))
    assert isinstance(ex.decide(seen, (1.0, 0.0, 0.0), 0.0), Goal)
    ex.report_hazard("hole", 2.0, 0.0)
    assert isinstance(ex.decide(seen, (1.8, 0.0, 0.0), 1.0), Complete)


def test_first_decision_looks_behind_and_bad_input_is_refused() -> None:
    ex = FrontierExplorer()
    goal = ex.decide(world_map("straight"), (0.0, 0.0, 0.5), 0.0)
    assert isinstance(goal, Goal) and goal.yaw_rad == pytest.approx(0.5 - math.pi)
    with pytest.raises(ValueError, match="pose"):
        ex.decide(world_map("straight"), (0.0, 0.0), 0.0)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="hazard kind"):
        ex.report_hazard("spider", 0.0, 0.0)
    with pytest.raises(ValueError, match="search_m"):
        FrontierConfig(search_m=0.5)
