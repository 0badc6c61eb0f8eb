"""Map Edge: the perimeter walk, clustering, openings on rasterised worlds, the explorer."""

from __future__ import annotations

import itertools
import math
from pathlib import Path

import numpy as np
import pytest

from drivers.sim.geometry import WorldGeometry
from drivers.sim.world import load_world, parse_world
from ductd.explore.harness import rasterise_world
from ductd.explore.mapedge import (
    MapEdgeConfig,
    MapEdgeExplorer,
    Opening,
    Rect,
    bridged,
    perimeter_openings,
    perimeter_walk,
    rect_cells,
    split_clusters,
)
from ductd.explore.types import Complete, Goal, TrinaryWindow
from ductd.slam.grid import FREE, OCCUPIED, UNKNOWN, OccupancyGrid

WORLDS = Path(__file__).resolve().parent.parent / "configs" / "worlds"


def world_map(name: str) -> TrinaryWindow:
    return rasterise_world(WorldGeometry(load_world(WORLDS / f"{name}.toml")))


def open_window(size: int = 120) -> TrinaryWindow:
    return TrinaryWindow(-size // 2, -size // 2, 0.05, np.zeros((size, size), dtype=np.int8))


# ------------------------------------------------------------------- the perimeter walk


@pytest.mark.parametrize("yaw", [0.0, math.pi / 2, -2.5])
def test_walk_goes_anticlockwise_from_the_rear_right_corner(yaw: float) -> None:
    tw = open_window()
    rect = Rect(0.0, 0.0, yaw, 2.0, 0.8)
    inside, u, v = rect_cells(tw, rect)
    cells, s, side = perimeter_walk(inside, u, v, rect)
    # sides in order: up the right edge, left along the front, down the left, right along the rear
    changes = [int(side[0])] + [int(b) for a, b in itertools.pairwise(side) if a != b]
    assert changes == [0, 1, 2, 3]
    assert np.all(np.diff(s) >= 0)
    # it starts at the rear-right corner and each step is to a neighbouring cell
    first = cells[0]
    cu, cv = u[first[0], first[1]], v[first[0], first[1]]
    assert cu < -1.8 and cv < -0.6
    assert np.abs(np.diff(cells, axis=0)).max() <= 1
    # anticlockwise seen from above: the signed area of the walk is positive
    xs = (tw.ix0 + cells[:, 1] + 0.5) * 0.05
    ys = (tw.iy0 + cells[:, 0] + 0.5) * 0.05
    area = 0.5 * np.sum(xs * np.roll(ys, -1) - np.roll(xs, -1) * ys)
    assert area > 0.0


def test_clusters_split_where_consecutive_cells_are_not_neighbours() -> None:
    cells = np.array([[0, 0], [0, 1], [0, 2], [0, 5], [0, 6], [3, 6], [4, 6]])
    runs = split_clusters(cells)
    assert [r.tolist() for r in runs] == [[0, 1, 2], [3, 4], [5, 6]]


def test_a_run_through_the_origin_corner_is_one_cluster() -> None:
    cells = np.array([[0, 0], [0, 1], [0, 5], [1, 5], [1, 0]])  # the last touches the first
    runs = split_clusters(cells)
    assert sorted(len(r) for r in runs) == [2, 3]
    assert any(set(r.tolist()) == {4, 0, 1} for r in runs)


def test_small_unknown_gaps_are_bridged_but_walls_are_not() -> None:
    free = np.array([1, 1, 0, 0, 1, 0, 1, 1], dtype=bool)
    unknown = np.array([0, 0, 1, 1, 0, 0, 0, 0], dtype=bool)  # cell 5 is a wall
    # pairs of consecutive free cells: (0, 1) adjacent, (1, 4) two unknown between,
    # (4, 6) a wall between, (6, 7) adjacent
    assert bridged(free, unknown, max_gap=3).tolist() == [True, True, False, True]
    assert bridged(free, unknown, max_gap=1).tolist() == [True, False, False, True]


# ------------------------------------------------------------------- openings in real worlds


def sides(view_openings: list[Opening]) -> list[str]:
    return [o.side for o in view_openings]


def test_straight_duct_has_two_openings_front_and_rear() -> None:
    tw = world_map("straight")  # map frame: x along the duct, walls at y = +-0.15
    view = perimeter_openings(tw, (2.7, 0.0, 0.0))
    wide = view.wide(0.18)
    assert sides(wide) == ["front", "rear"]
    front, rear = wide
    assert front.width_m == pytest.approx(0.30, abs=0.06)
    assert front.goal_xy is not None and rear.goal_xy is not None
    assert front.goal_xy[0] == pytest.approx(4.7, abs=0.1)
    assert rear.goal_xy[0] == pytest.approx(0.7, abs=0.1)
    assert abs(front.goal_xy[1]) <= 0.05  # the mean of the cross-section: the centre line


def test_t_junction_openings_in_walk_order() -> None:
    tw = world_map("t_junction")  # junction at map (2.7, 0), branch to +y
    view = perimeter_openings(tw, (2.7, 0.0, 0.0))
    wide = view.wide(0.18)
    assert sides(wide) == ["front", "left", "rear"]
    branch = wide[1]
    assert branch.goal_xy is not None
    assert branch.goal_xy[0] == pytest.approx(2.7, abs=0.1)
    assert branch.goal_xy[1] == pytest.approx(0.8, abs=0.1)


def test_window_follows_the_heading() -> None:
    tw = world_map("t_junction")
    view = perimeter_openings(tw, (2.7, 0.0, math.pi))  # facing back west: branch on the right
    assert sides(view.wide(0.18)) == ["right", "front", "rear"]


def test_crossroad_has_four_openings() -> None:
    tw = world_map("crossroad")  # the 4-way junction at world (6, 0) = map (5.75, 0)
    view = perimeter_openings(tw, (5.75, 0.0, 0.0))
    assert sides(view.wide(0.18)) == ["right", "front", "left", "rear"]


def test_dead_end_leaves_only_the_way_back() -> None:
    tw = world_map("hazard_wall")  # 1.3 m duct, end wall at map x = 1.0
    view = perimeter_openings(tw, (0.6, 0.0, 0.0))
    assert sides(view.wide(0.18)) == ["rear"] or view.wide(0.18) == []


NARROW = """
name = "narrow"
[start]
x = 0.3
y = 0.0
yaw = 0.0
[[duct]]
points = [[0.0, 0.0], [6.0, 0.0]]
width = 0.30
[[duct]]
points = [[3.0, 0.0], [3.0, 2.0]]
width = 0.12
"""


def test_a_branch_narrower_than_the_robot_is_no_opening() -> None:
    tw = rasterise_world(WorldGeometry(parse_world(NARROW)))
    view = perimeter_openings(tw, (2.7, 0.0, 0.0))
    assert any(o.side == "left" for o in view.openings)  # it is seen ...
    assert sides(view.wide(MapEdgeConfig().min_opening_m)) == ["front", "rear"]  # ... ignored


def test_goals_are_drivable_cells_even_when_the_mean_is_not() -> None:
    tw = world_map("l_bend")  # bend at map (3.7, 0): the duct crosses the front-left corner
    view = perimeter_openings(tw, (3.0, 0.0, 0.0))
    for o in view.wide(0.18):
        assert o.goal_cell is not None
        assert view.drivable[o.goal_cell]
        assert tw.values[o.goal_cell] == FREE


# ------------------------------------------------------------------- the explorer


def decide_at(ex: MapEdgeExplorer, tw: TrinaryWindow, pose: tuple[float, float, float]) -> object:
    return ex.decide(tw, pose, 0.0)


def seen_within(tw: TrinaryWindow, centre: tuple[float, float], radius_m: float) -> TrinaryWindow:
    """The map as a laser at ``centre`` would have it: nothing known beyond ``radius_m``."""
    ny, nx = tw.shape
    xs = (tw.ix0 + np.arange(nx) + 0.5) * tw.resolution_m
    ys = (tw.iy0 + np.arange(ny) + 0.5) * tw.resolution_m
    far = np.hypot(xs[None, :] - centre[0], ys[:, None] - centre[1]) > radius_m
    return TrinaryWindow(tw.ix0, tw.iy0, tw.resolution_m, np.where(far, UNKNOWN, tw.values))


CROSS = """
name = "cross"
[start]
x = 0.3
y = 0.0
yaw = 0.0
[[duct]]
points = [[0.0, 0.0], [10.0, 0.0]]
width = 0.40
[[duct]]
points = [[5.0, -5.0], [5.0, 5.0]]
width = 0.40
"""


def test_crossroad_pushes_every_branch_and_takes_the_leftmost() -> None:
    full = rasterise_world(WorldGeometry(parse_world(CROSS)))  # junction at map (4.7, 0)
    ex = MapEdgeExplorer(MapEdgeConfig(look_back_first=False, final_sweep=False))
    for x in (0.0, 1.9):  # coming from the west along the trunk, seeing 2.5 m around
        step = decide_at(ex, seen_within(full, (x, 0.0), 2.5), (x, 0.0, 0.0))
        assert isinstance(step, Goal) and step.reason == "continue"
    goal = decide_at(ex, seen_within(full, (4.7, 0.0), 2.5), (4.7, 0.0, 0.0))
    assert isinstance(goal, Goal) and goal.reason.startswith("branch")
    assert goal.y_m > 0.5 and abs(goal.x_m - 4.7) < 0.2  # north: the leftmost branch
    assert ex.counts["crossroads"] == 1
    # the other two wait on the stack in the order found: south (right edge), east (front)
    assert [(round(e.xy[0], 1), round(e.xy[1], 1)) for e in ex.stack] == [(4.7, -0.8), (6.7, 0.0)]
    # when the north branch ends, the robot goes back to the east one (top of the stack)
    ex.report_dead_end(4.7, 4.5, "bumper")
    back = decide_at(ex, seen_within(full, (4.7, 4.2), 2.5), (4.7, 4.2, math.pi / 2))
    assert isinstance(back, Goal) and back.reason.startswith("branch")
    assert back.xy == pytest.approx((6.7, 0.0), abs=0.1)


def test_an_opening_into_space_already_mapped_is_not_pushed() -> None:
    full = world_map("crossroad")  # the east arm ends 2 m past the junction
    ex = MapEdgeExplorer(MapEdgeConfig(look_back_first=False, final_sweep=False))
    for x in (0.0, 1.9, 3.9):
        decide_at(ex, seen_within(full, (x, 0.0), 2.5), (x, 0.0, 0.0))
    goal = decide_at(ex, seen_within(full, (5.5, 0.0), 2.4), (5.5, 0.0, 0.0))
    assert isinstance(goal, Goal)
    # east and south arms were seen to their end walls: nothing to go for; north goes on
    skipped = {(round(xy[0], 1), round(xy[1], 1)): why for xy, why in ex.skips if xy}
    assert skipped.get((7.5, -0.0)) == "mapped"
    assert skipped.get((5.7, -0.8)) == "mapped"
    assert goal.reason == "continue" and goal.y_m > 0.5
    assert ex.stack == []


def test_straight_duct_continues_without_caching() -> None:
    tw = world_map("straight")
    ex = MapEdgeExplorer(MapEdgeConfig(look_back_first=False))
    goal = decide_at(ex, tw, (0.0, 0.0, 0.0))
    assert isinstance(goal, Goal) and goal.reason == "continue" and goal.x_m > 1.5
    assert ex.stack == []


def test_first_decision_looks_behind() -> None:
    ex = MapEdgeExplorer()
    goal = decide_at(ex, world_map("straight"), (0.0, 0.0, 0.0))
    assert isinstance(goal, Goal) and goal.yaw_rad == pytest.approx(math.pi)
    assert (goal.x_m, goal.y_m) == (0.0, 0.0)


def test_everything_mapped_and_visited_is_complete() -> None:
    tw = world_map("hazard_wall")
    ex = MapEdgeExplorer(MapEdgeConfig(look_back_first=False))
    decision = decide_at(ex, tw, (0.3, 0.0, 0.0))
    assert isinstance(decision, Complete)


def test_goals_that_stop_moving_are_a_dead_end() -> None:
    # an unexplored stretch the robot never gets nearer to (the map does not change)
    values = world_map("straight40").values.copy()
    tw = world_map("straight40")
    unknown_from = 3.0
    ix = int(unknown_from / 0.05) - tw.ix0
    values[:, ix:] = np.where(values[:, ix:] == FREE, UNKNOWN, values[:, ix:])
    tw = TrinaryWindow(tw.ix0, tw.iy0, 0.05, values)
    ex = MapEdgeExplorer(MapEdgeConfig(look_back_first=False, final_sweep=False))
    decisions = [decide_at(ex, tw, (1.5, 0.0, 0.0)) for _ in range(6)]
    assert isinstance(decisions[-1], Complete)
    assert ex.counts["converged"] >= 1


def test_a_failed_goal_is_not_sent_again() -> None:
    tw = world_map("straight")
    ex = MapEdgeExplorer(MapEdgeConfig(look_back_first=False, final_sweep=False))
    goal = decide_at(ex, tw, (0.0, 0.0, 0.0))
    assert isinstance(goal, Goal)
    ex.report_failure(goal, "no path")
    again = decide_at(ex, tw, (0.0, 0.0, 0.0))
    assert not (isinstance(again, Goal) and math.dist(again.xy, goal.xy) < 0.3)


def test_a_hazard_cuts_off_the_branch_beyond_it() -> None:
    tw = world_map("straight")
    ex = MapEdgeExplorer(MapEdgeConfig(look_back_first=False, final_sweep=False))
    assert isinstance(decide_at(ex, tw, (0.5, 0.0, 0.0)), Goal)
    ex.report_hazard("hole", 1.2, 0.0)
    ex.report_dead_end(1.2, 0.0, "hole")
    decision = decide_at(ex, tw, (1.0, 0.0, 0.0))  # stopped facing the hole
    assert isinstance(decision, Complete)
    assert ex.topology.counts()["hole"] == 1


def test_bad_input_is_refused_with_a_clear_error() -> None:
    ex = MapEdgeExplorer()
    with pytest.raises(TypeError, match="OccupancyGrid or a TrinaryWindow"):
        ex.decide(np.zeros((3, 3)), (0.0, 0.0, 0.0), 0.0)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="finite"):
        ex.decide(OccupancyGrid(), (math.nan, 0.0, 0.0), 0.0)
    with pytest.raises(ValueError, match="hazard kind"):
        ex.report_hazard("lava", 0.0, 0.0)
    with pytest.raises(ValueError, match="-1, 0 or 100"):
        TrinaryWindow(0, 0, 0.05, np.full((2, 2), 7, dtype=np.int8))
    with pytest.raises(ValueError, match="half_width_m"):
        MapEdgeConfig(half_width_m=0.05)


def test_decide_accepts_the_grid_itself() -> None:
    grid = OccupancyGrid()
    ends = np.array([[2.0 * math.cos(a), 2.0 * math.sin(a)] for a in np.linspace(-2, 2, 200)])
    for _ in range(4):
        grid.insert_scan((0.0, 0.0), ends, np.ones(len(ends), dtype=bool))
    ex = MapEdgeExplorer(MapEdgeConfig(look_back_first=False))
    assert isinstance(ex.decide(grid, (0.0, 0.0, 0.0), 0.0), Goal | Complete)
    assert OCCUPIED in grid.trinary()


# ------------------------------------------------------------------- loops (issue 6)

LONG_DUCT = """
name = "long-duct"
[start]
x = 0.3
y = 0.0
yaw = 0.0
[[duct]]
points = [[0.0, 0.0], [8.0, 0.0]]
width = 0.22
"""


def test_an_opening_ahead_that_continues_a_stack_entry_is_followed() -> None:
    """The only opening ahead continues a branch pushed a little way back (a crossroad),
    in a duct too narrow to turn round in: the robot drives on along it, not back to the
    top of the stack (a loop's east side was called a dead end from 1 m in, and the robot
    sent back round the loop)."""
    from ductd.explore.mapedge import StackEntry

    full = rasterise_world(WorldGeometry(parse_world(LONG_DUCT)))
    ex = MapEdgeExplorer(MapEdgeConfig(look_back_first=False, final_sweep=False))
    ahead = StackEntry((2.0, 0.0), branch_id=1, junction=None, from_junction_m=0.0)
    behind = StackEntry((-6.0, 3.0), branch_id=2, junction=None, from_junction_m=0.0)
    ex.stack = [ahead, behind]  # the branch ahead pushed first, another one on top
    goal = decide_at(ex, seen_within(full, (0.5, 0.0), 3.0), (0.5, 0.0, 0.0))
    assert isinstance(goal, Goal)
    assert goal.reason.startswith("continue") and goal.x_m > 2.0
    assert ex.stack == [behind]  # the entry ahead is on the way: it leaves the stack
    assert ex.counts["dead_ends"] == 0


def test_a_dead_end_still_pops_the_top_of_the_stack() -> None:
    """A continuation *behind* the robot is no reason to go on: the branch ended."""
    from ductd.explore.mapedge import StackEntry

    full = rasterise_world(WorldGeometry(parse_world(LONG_DUCT)))
    values = full.values.copy()
    ix = int(2.0 / 0.05) - full.ix0  # a wall across the duct 1.7 m ahead of the robot
    values[:, ix] = np.where(values[:, ix] == FREE, OCCUPIED, values[:, ix])
    walled = TrinaryWindow(full.ix0, full.iy0, full.resolution_m, values)
    ex = MapEdgeExplorer(MapEdgeConfig(look_back_first=False, final_sweep=False))
    back = StackEntry((-0.1, 0.0), branch_id=1, junction=None, from_junction_m=0.0)
    other = StackEntry((-6.0, 3.0), branch_id=2, junction=None, from_junction_m=0.0)
    ex.stack = [back, other]
    goal = decide_at(ex, seen_within(walled, (1.5, 0.0), 3.0), (1.5, 0.0, 0.0))
    assert isinstance(goal, Goal) and goal.reason.startswith("branch")
    assert goal.xy == pytest.approx((-6.0, 3.0))
    assert ex.counts.get("continued", 0) == 0


def ghost_strip_map() -> TrinaryWindow:
    """A duct along x (walls at y = +-0.2 m) and, behind its north wall, a strip of free
    cells with unknown space beyond: a wall mapped twice. Cells 0.05 m, map x -1 .. 4."""
    ny, nx = 40, 100
    values = np.full((ny, nx), UNKNOWN, dtype=np.int8)
    iy0, ix0 = -20, -20
    ys = (iy0 + np.arange(ny) + 0.5) * 0.05
    duct = np.abs(ys) < 0.2
    values[duct, :] = FREE
    values[np.abs(ys - 0.225) < 0.03, :] = OCCUPIED
    values[np.abs(ys + 0.225) < 0.03, :] = OCCUPIED
    values[:, 0] = OCCUPIED
    values[:, -1] = OCCUPIED
    values[np.abs(ys - 0.275) < 0.03, 30:60] = FREE  # the ghost strip, unknown beyond it
    return TrinaryWindow(ix0, iy0, 0.05, values)


def test_a_frontier_entry_behind_a_wall_is_dropped() -> None:
    from ductd.explore.mapedge import StackEntry

    tw = ghost_strip_map()
    ex = MapEdgeExplorer(MapEdgeConfig(look_back_first=False, final_sweep=False))
    entry = StackEntry((1.2, 0.0), 1, None, 0.0, yaw=math.pi / 2, aim=(1.2, 0.5))
    assert ex._entry_state(tw, entry) == "mapped"
    # the same strip joined to the duct (a real mouth) keeps the entry
    values = tw.values.copy()
    values[:, 44:48] = np.where(values[:, 44:48] == OCCUPIED, FREE, values[:, 44:48])
    mouth = TrinaryWindow(tw.ix0, tw.iy0, tw.resolution_m, values)
    assert ex._entry_state(mouth, entry) is None


# ------------------------------------------------------- looking behind the start (issue 6)


NARROW_DUCT = """
name = "narrow-duct"
[start]
x = 0.5
y = 0.0
yaw = 0.0
[[duct]]
points = [[0.0, 0.0], [3.0, 0.0]]
width = 0.22
"""


def narrow_map() -> TrinaryWindow:
    """0.22 m wide, mapped with its walls 0.125 m from the centre line: the robot's 0.272 m
    swept circle does not fit, a turn of about 15 degrees each way does."""
    return rasterise_world(WorldGeometry(parse_world(NARROW_DUCT)))


def test_turn_limits_in_a_duct_narrower_than_the_swept_circle() -> None:
    from ductd.explore.mapedge import turn_limits

    narrow = narrow_map()
    size = dict(front_m=0.11, rear_m=0.11, half_width_m=0.08, margin_m=0.02)
    left, right = turn_limits(narrow, (0.0, 0.0, 0.0), **size)
    assert 0.15 < left < 1.0 and 0.15 < right < 1.0
    assert turn_limits(open_window(), (0.0, 0.0, 0.0), **size) == (math.pi, math.pi)
    # nearer the right wall it turns less to the right
    _, towards = turn_limits(narrow, (0.0, -0.02, 0.0), **size)
    assert towards < right


def test_in_a_narrow_duct_the_robot_looks_behind_with_partial_turns() -> None:
    from ductd.explore.mapedge import MapEdgeConfig

    tw = narrow_map()
    ex = MapEdgeExplorer(MapEdgeConfig(partial_look_turns=True))
    yaws = []
    for _ in range(3):
        goal = decide_at(ex, tw, (0.0, 0.0, 0.0))
        assert isinstance(goal, Goal) and goal.reason.startswith("look behind")
        assert (goal.x_m, goal.y_m) == (0.0, 0.0)
        yaws.append(goal.yaw_rad)
    assert yaws[0] is not None and yaws[1] is not None
    assert 0.15 < yaws[0] < 1.0 and -1.0 < yaws[1] < -0.15 and yaws[2] == 0.0
    assert ex.counts["partial_look_turns"] == 2
