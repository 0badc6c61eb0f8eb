"""Grid planning: paths, failures with reasons, cost-awareness, smoothing, centring."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ductd.nav.config import NavConfig
from ductd.nav.costmap import COST_INSCRIBED, HazardLayer, LocalCostmap, build_costmap
from ductd.nav.planner import (
    GridPlanner,
    centre_path,
    path_blocked,
    polyline_length_m,
    resample_path,
    shortest_path_length_m,
)

from .test_nav_costmap import IX0, IY0, RES, corridor, wall_points

CONFIG = NavConfig()


def l_bend(width_m: float) -> np.ndarray:
    """Trinary [iy, ix], cell (0, 0) at (-0.5, -1.0): a corridor east along y = 0 to
    x = 1.5, then north along x = 1.5 to y = 0.9 (one-cell walls, unknown outside)."""
    nx, ny = 60, 40
    xs = (np.arange(nx) + 0.5) * RES - 0.5
    ys = (np.arange(ny) + 0.5) * RES - 1.0
    gx, gy = np.meshgrid(xs, ys)
    half = width_m / 2
    inside = ((np.abs(gy) < half) & (gx < 1.5 + half)) | ((np.abs(gx - 1.5) < half) & (gy > -half))
    inside &= (gx > -0.45) & (gy < 0.95)
    grid = np.full((ny, nx), -1, dtype=np.int8)
    grid[inside] = 0
    ring = np.zeros_like(inside)
    for dr in (-1, 0, 1):
        for dc in (-1, 0, 1):
            ring |= np.roll(np.roll(inside, dr, axis=0), dc, axis=1)
    grid[ring & ~inside] = 100
    return grid


def test_a_plan_runs_from_start_to_goal_through_free_cells() -> None:
    costmap = build_costmap(corridor(0.40), IX0, IY0, CONFIG)
    result = GridPlanner(CONFIG).plan(costmap, (0.0, 0.0), (2.0, 0.02))
    assert result.ok, result.reason
    np.testing.assert_allclose(result.path_xy[0], (0.0, 0.0))
    np.testing.assert_allclose(result.path_xy[-1], (2.0, 0.02))
    assert (costmap.cost_at(resample_path(result.path_xy, 0.01)) < COST_INSCRIBED).all()
    assert result.length_m == pytest.approx(2.0, abs=0.05)
    spacing = np.hypot(*np.diff(result.path_xy, axis=0).T)
    assert spacing.max() <= CONFIG.waypoint_spacing_m + 1e-9


@pytest.mark.parametrize(
    ("start", "goal", "why"),
    [
        ((0.0, 0.0), (9.0, 0.0), "outside the map"),
        ((0.0, 0.0), (1.0, 0.19), "too close to a wall"),
        ((0.0, 0.0), (1.0, 0.6), "unknown space"),
        ((0.0, 0.0), (math.nan, 0.0), "not finite"),
        ((0.0, 0.6), (1.0, 0.0), "no free cell"),
    ],
)
def test_impossible_plans_fail_with_the_reason(
    start: tuple[float, float], goal: tuple[float, float], why: str
) -> None:
    costmap = build_costmap(corridor(0.40), IX0, IY0, CONFIG)
    result = GridPlanner(CONFIG).plan(costmap, start, goal)
    assert not result.ok
    assert why in result.reason
    assert len(result.path_xy) == 0


def test_a_disconnected_goal_fails_and_says_so() -> None:
    grid = corridor(0.40)
    grid[:, 30] = 100  # a wall across the corridor at x = 1.0
    costmap = build_costmap(grid, IX0, IY0, CONFIG)
    result = GridPlanner(CONFIG).plan(costmap, (0.0, 0.0), (2.0, 0.0))
    assert not result.ok and "not connected" in result.reason


def test_a_start_just_inside_lethal_cost_escapes_to_the_nearest_free_cell() -> None:
    costmap = build_costmap(corridor(0.40), IX0, IY0, CONFIG)
    start = (0.0, 0.17)  # 5 cm from the wall cells: lethal for the centre
    assert costmap.cost_at([start])[0] >= COST_INSCRIBED
    result = GridPlanner(CONFIG).plan(costmap, start, (2.0, 0.0))
    assert result.ok
    np.testing.assert_allclose(result.path_xy[0], start)
    assert (costmap.cost_at(result.path_xy[3:]) < COST_INSCRIBED).all()


def mean_wall_clearance(costmap, path) -> float:  # type: ignore[no-untyped-def]
    return float(costmap.clearance_at(resample_path(path, 0.01), "wall").mean())


def test_cost_keeps_paths_off_the_walls_within_the_length_bound() -> None:
    costmap = build_costmap(l_bend(0.60), IX0, IY0, CONFIG)
    start, goal = (-0.3, 0.2), (1.3, 0.85)
    aware = GridPlanner(CONFIG).plan(costmap, start, goal)
    blind = GridPlanner(CONFIG.model_copy(update={"cost_weight": 0.0})).plan(costmap, start, goal)
    assert aware.ok and blind.ok
    assert (
        mean_wall_clearance(costmap, aware.path_xy)
        > mean_wall_clearance(costmap, blind.path_xy) + 0.03
    )
    shortest = shortest_path_length_m(costmap, start, goal, CONFIG)
    assert blind.search_cost == pytest.approx(shortest)
    assert aware.length_m <= (1.0 + CONFIG.cost_weight) * shortest
    assert aware.length_m <= 1.10 * shortest


def test_smoothing_never_cuts_into_more_cost_than_the_cell_path() -> None:
    costmap = build_costmap(l_bend(0.40), IX0, IY0, CONFIG)
    result = GridPlanner(CONFIG).plan(costmap, (0.0, 0.0), (1.5, 0.8))
    assert result.ok
    assert len(result.path_xy) > 10
    worst_cell = int(costmap.cost_at(resample_path(result.grid_path_xy, RES / 4)).max())
    smooth_cost = costmap.cost_at(resample_path(result.path_xy, RES / 4))
    assert int(smooth_cost.max()) <= worst_cell
    assert result.length_m < polyline_length_m(result.grid_path_xy)


def test_a_replan_from_a_new_start_reuses_the_search_and_agrees() -> None:
    costmap = build_costmap(l_bend(0.40), IX0, IY0, CONFIG)
    planner = GridPlanner(CONFIG)
    first = planner.plan(costmap, (0.0, 0.0), (1.5, 0.8))
    tree = planner._tree_key
    again = planner.plan(costmap, tuple(first.path_xy[10]), (1.5, 0.8))
    assert planner._tree_key == tree  # the same search tree
    fresh = GridPlanner(CONFIG).plan(costmap, tuple(first.path_xy[10]), (1.5, 0.8))
    np.testing.assert_allclose(again.path_xy, fresh.path_xy)


def test_path_blocked_finds_where_a_new_obstacle_cuts_the_path() -> None:
    grid = corridor(0.40)
    costmap = build_costmap(grid, IX0, IY0, CONFIG)
    result = GridPlanner(CONFIG).plan(costmap, (0.0, 0.0), (2.0, 0.0))
    assert path_blocked(costmap, result.path_xy) is None
    grid[:, 30] = 100
    blocked = build_costmap(grid, IX0, IY0, CONFIG)
    index = path_blocked(blocked, result.path_xy)
    assert index is not None
    assert 0.85 <= result.path_xy[index][0] <= 1.0  # at the inflated edge of the new wall
    assert path_blocked(blocked, result.path_xy, length_m=0.5) is None  # beyond the look


def test_centring_puts_the_path_on_the_centreline_of_a_narrow_duct() -> None:
    local = LocalCostmap(CONFIG, HazardLayer())
    local.add_points(0.0, wall_points(0.125), (0.0, 0.0))
    costmap = local.build((0.0, 0.0))
    xs = np.arange(-0.4, 0.8, 0.05)
    off = np.column_stack([xs, np.full_like(xs, 0.03)])  # 3 cm off in a 0.25 m duct
    centred = centre_path(off, costmap, CONFIG, 1, goal_shift_m=0.0)
    inner = centred[1:-3]
    assert np.abs(inner[:, 1]).max() < 0.006
    np.testing.assert_allclose(centred[-1], off[-1])  # the goal does not move
    wide = LocalCostmap(CONFIG, HazardLayer())
    wide.add_points(0.0, wall_points(0.30), (0.0, 0.0))
    kept = centre_path(off, wide.build((0.0, 0.0)), CONFIG, 1)
    np.testing.assert_allclose(kept, off)  # far enough from both walls: left alone
