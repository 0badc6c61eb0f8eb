"""The Navigator state machine: goals, statuses, the arm, hazards, map refresh, config."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pydantic import ValidationError

from ductd.config import RobotConfig
from ductd.nav.config import NavConfig
from ductd.nav.controller import rollout
from ductd.nav.costmap import COST_INSCRIBED, MapPatch, nearest_traversable, squeezed
from ductd.nav.navigator import GOAL_HELD, SQUEEZED, Navigator
from ductd.nav.planner import GOAL_TOO_CLOSE, NOT_CONNECTED, GridPlanner, goal_problem
from ductd.slam.grid import OccupancyGrid

from .test_nav_costmap import IX0, IY0, RES, corridor, wall_points

CONFIG = NavConfig()
DT = 0.05


def navigator_in_corridor(width_m: float = 0.6, **overrides: object) -> Navigator:
    nav = Navigator(CONFIG.model_copy(update=overrides) if overrides else CONFIG)
    nav.update_map(MapPatch(IX0, IY0, RES, corridor(width_m)), 0.0)
    return nav


def scan_of(width_m: float) -> np.ndarray:
    return wall_points(width_m / 2, -0.5, 2.5)


def run(nav: Navigator, pose, seconds: float, width_m: float = 0.6, scan=None):  # type: ignore[no-untyped-def]
    """Step the navigator on a kinematic robot; a scan of the corridor (or ``scan``, the
    same points every time) every other step."""
    outputs = []
    v = w = 0.0
    t = 0.0
    points_seen = scan_of(width_m) if scan is None else scan
    for k in range(round(seconds / DT)):
        points = points_seen if k % 2 == 0 else None
        out = nav.step(t, pose, (v, w), points)
        outputs.append(out)
        v, w = out.v_m_s, out.w_rad_s
        x, y, yaw = rollout(pose, v, w, [DT])[0]
        pose = (float(x), float(y), float(yaw))
        t += DT
        if out.status in ("succeeded", "failed"):
            break
    return pose, outputs


def test_without_a_goal_it_stays_idle_and_still() -> None:
    nav = navigator_in_corridor()
    out = nav.step(0.0, (0.0, 0.0, 0.0), (0.0, 0.0), scan_of(0.6))
    assert out.status == "idle" and out.v_m_s == 0.0 and out.w_rad_s == 0.0
    assert out.arm == "sweep"


@pytest.mark.parametrize(
    ("goal", "why"),
    [
        ((math.nan, 0.0), "finite"),
        ((math.inf, 0.0), "finite"),
        ((9.0, 0.0), "outside the map"),
        ((1.0, 0.31), "inside an obstacle"),
        ((1.0, 0.27), "too close to a wall"),
        ((1.0, 0.8), "unknown space"),
    ],
)
def test_bad_goals_are_refused_with_the_reason_and_change_nothing(
    goal: tuple[float, float], why: str
) -> None:
    nav = navigator_in_corridor()
    first = nav.set_goal(1.5, 0.0)
    assert first.accepted
    reply = nav.set_goal(*goal)
    assert not reply.accepted and why in reply.reason
    assert nav.goal == first.goal and nav.status == "planning"


def test_a_goal_before_any_map_is_refused() -> None:
    reply = Navigator(CONFIG).set_goal(1.0, 0.0)
    assert not reply.accepted and "no map" in reply.reason
    assert not Navigator(CONFIG).set_goal(0.0, 0.0, yaw=math.nan).accepted


def test_a_goal_at_the_edge_of_the_known_map_is_moved_onto_free_floor() -> None:
    grid = corridor(0.6)
    grid[:, 40:] = -1  # known up to x = 1.5 m only
    nav = Navigator(CONFIG)
    nav.update_map(MapPatch(IX0, IY0, RES, grid), 0.0)
    reply = nav.set_goal(1.55, 0.0)  # just beyond the edge, where an explorer aims
    assert reply.accepted and "edge" in reply.reason
    assert reply.goal is not None and reply.goal[0] < 1.5
    assert not nav.set_goal(2.5, 0.0).accepted  # far into the unknown: refused


def test_it_drives_to_a_goal_and_reports_progress() -> None:
    nav = navigator_in_corridor()
    assert nav.set_goal(1.5, 0.05).accepted
    pose, outputs = run(nav, (0.0, 0.0, 0.0), 60.0)
    assert outputs[-1].status == "succeeded" and outputs[-1].reason == "goal reached"
    assert math.hypot(pose[0] - 1.5, pose[1] - 0.05) <= CONFIG.xy_goal_tolerance_m
    remaining = [o.distance_remaining_m for o in outputs if o.status == "following"]
    assert remaining[0] > 1.3 and remaining[-1] < 0.15
    assert len(outputs[1].path_xy) > 10
    after = nav.step(100.0, pose, (0.0, 0.0), scan_of(0.6))
    assert after.status == "succeeded" and after.v_m_s == 0.0  # latched until a new goal


def test_the_arm_retracts_before_turning_in_place_and_sweeps_before_driving() -> None:
    nav = navigator_in_corridor()
    assert nav.set_goal(0.0, 0.0).accepted
    _, outputs = run(nav, (0.6, 0.0, 0.0), 60.0)  # the goal is behind: turn first
    assert outputs[-1].status == "succeeded"
    turning = [k for k, o in enumerate(outputs) if o.w_rad_s != 0.0 and o.v_m_s == 0.0]
    first_turn = turning[0]
    retract_from = next(k for k, o in enumerate(outputs) if o.arm == "retract")
    assert retract_from < first_turn
    assert (first_turn - retract_from) * DT >= CONFIG.arm_retract_s - 1e-9
    assert all(outputs[k].arm == "retract" for k in turning)
    first_forward = next(k for k, o in enumerate(outputs) if o.v_m_s > 0.0)
    sweep_from = max(k for k in range(first_forward) if outputs[k].arm == "retract") + 1
    assert (first_forward - sweep_from) * DT >= CONFIG.arm_sweep_s - 1e-9


def test_a_hole_under_the_arm_stops_the_robot_and_the_goal_behind_it_fails() -> None:
    nav = navigator_in_corridor(width_m=0.3)
    assert nav.set_goal(2.0, 0.0).accepted
    pose, outputs = run(nav, (0.0, 0.0, 0.0), 8.0, width_m=0.3)
    assert outputs[-1].status == "following" and outputs[-1].v_m_s > 0.05
    hazards = nav.report_arm(
        8.0, (pose[0] + 0.2, pose[1]), floor_range_m=None, bumper_pressed=False
    )
    assert hazards and all(h.kind == "hole" for h in hazards)
    span = [h.y for h in hazards]
    assert max(span) >= 0.1 - 1e-6 and min(span) <= -0.1 + 1e-6  # marked wall to wall
    out = nav.step(8.05, pose, (outputs[-1].v_m_s, 0.0), scan_of(0.3))
    assert out.v_m_s == 0.0 and out.w_rad_s == 0.0
    assert out.status == "failed" and "not connected" in out.reason
    nav.update_map(MapPatch(IX0, IY0, RES, corridor(0.3)), 9.0)  # the laser sees floor
    costmap = nav.global_map.costmap()
    assert costmap is not None
    assert costmap.cost_at([[hazards[0].x, hazards[0].y]])[0] == 254  # the hole stays
    assert nav.set_goal(2.0, 0.0).accepted  # free floor beyond the hole: a valid goal...
    again = nav.step(9.1, pose, (0.0, 0.0), scan_of(0.3))
    assert again.status == "failed" and "not connected" in again.reason  # ...cut off


def test_bumper_contacts_at_a_laser_wall_are_not_hazards() -> None:
    nav = navigator_in_corridor(width_m=0.3)
    nav.add_scan(0.0, scan_of(0.3), (0.5, 0.0))
    assert nav.report_arm(0.0, (0.6, 0.145), floor_range_m=0.03, bumper_pressed=True) == []
    marked = nav.report_arm(0.0, (0.6, 0.0), floor_range_m=0.03, bumper_pressed=True)
    assert [h.kind for h in marked] == ["contact"]
    bump = nav.report_arm(0.0, (0.9, 0.0), floor_range_m=0.012, bumper_pressed=False)
    assert [h.kind for h in bump] == ["bump"]  # 18 mm of floor obstacle: over the climb
    bar = nav.report_arm(
        0.0, (1.2, 0.0), floor_range_m=0.03, bumper_pressed=False, ceiling_range_m=0.03
    )  # something 8 cm above the floor
    assert [h.kind for h in bar] == ["bar"]
    assert len(nav.hazards) == 3


def test_cancel_stops_and_forgets_the_goal() -> None:
    nav = navigator_in_corridor()
    nav.set_goal(1.5, 0.0)
    run(nav, (0.0, 0.0, 0.0), 3.0)
    nav.cancel()
    out = nav.step(3.1, (0.2, 0.0, 0.0), (0.08, 0.0), scan_of(0.6))
    assert out.status == "idle" and out.v_m_s == 0.0 and out.goal is None


def test_a_non_finite_pose_stops_the_robot() -> None:
    nav = navigator_in_corridor()
    nav.set_goal(1.5, 0.0)
    run(nav, (0.0, 0.0, 0.0), 3.0)
    out = nav.step(3.1, (math.nan, 0.0, 0.0), (0.08, 0.0))
    assert out.v_m_s == 0.0 and out.w_rad_s == 0.0 and "not finite" in out.reason


def test_the_growing_grid_is_read_at_most_every_period() -> None:
    grid = OccupancyGrid()
    xs = np.arange(0.05, 3.0, 0.02)
    walls = np.vstack(
        [
            np.column_stack([xs, np.full_like(xs, 0.3)]),
            np.column_stack([xs, np.full_like(xs, -0.3)]),
        ]
    )
    for _ in range(6):
        grid.insert_scan((0.0, 0.0), walls, np.ones(len(walls), dtype=bool))
    nav = Navigator(CONFIG)
    assert nav.update_map(grid, 0.0)  # the first read takes it all
    assert nav.global_map.costmap() is not None
    assert not nav.update_map(grid, 0.5, robot_xy=(1.0, 0.0))  # too soon
    assert nav.update_map(grid, CONFIG.global_update_period_s + 0.1, robot_xy=(1.0, 0.0))
    assert nav.update_map(grid, 0.6, full=True)  # a loop closure: read it all now
    with pytest.raises(TypeError, match="OccupancyGrid"):
        nav.update_map("map.pgm", 1.0)


def test_dead_end_recovery_turns_the_robot_around() -> None:
    nav = navigator_in_corridor(width_m=0.6)
    reply = nav.start_dead_end_recovery(0.0)
    assert reply.accepted
    pose, outputs = run(nav, (1.0, 0.0, 0.0), 20.0)
    statuses = {o.status for o in outputs}
    assert "recovering" in statuses
    final = nav.step(20.0, pose, (0.0, 0.0), scan_of(0.6))
    assert final.status == "idle" and "turned around" in final.reason
    assert abs(abs(pose[2]) - math.pi) < 0.15 and pose[0] < 1.0 - 0.04


def test_config_refuses_unknown_keys_and_bad_values() -> None:
    with pytest.raises(ValidationError, match="extra"):
        NavConfig(speed=1.0)  # type: ignore[call-arg]
    with pytest.raises(ValidationError, match="resolution_m"):
        NavConfig(resolution_m=0.2)
    with pytest.raises(ValidationError, match="max_speed_m_s"):
        NavConfig(max_speed_m_s=0.2)
    with pytest.raises(ValidationError, match="inflation_radius_m"):
        NavConfig(inflation_radius_m=0.05)
    robot = NavConfig.for_robot(RobotConfig())
    assert robot.inscribed_radius_m == pytest.approx(0.08)
    assert robot.circumscribed_radius_m == pytest.approx(math.hypot(0.11, 0.08))


@pytest.mark.parametrize(
    ("yaw", "command", "is_wall"),
    [
        (0.8, (0.0, 1.0), True),  # turning in place, a rear corner at the wall
        (0.8, (0.05, 0.0), False),  # driving straight on: something ahead
        (0.0, (0.0, 1.0), False),  # turning, but the body 7 cm from both walls
    ],
)
def test_a_contact_met_turning_with_the_body_at_a_wall_is_that_wall(
    yaw: float, command: tuple[float, float], is_wall: bool
) -> None:
    """A turn in a 0.30 m duct sweeps the body within millimetres of the walls (some
    behind the scanner): a bumper contact then, the arm tip in mid-duct, is the body at
    a wall and marks nothing. Driving straight on, or with the body well clear of the
    walls, the same contact is something the laser does not see: a disc at the tip."""
    nav = navigator_in_corridor(width_m=0.3)
    pose = (0.5, 0.0, yaw)
    nav.step(0.0, pose, (0.0, 0.0), scan_of(0.3))
    nav.follower.reset_motion(command)
    marked = nav.report_arm(0.1, (0.62, 0.0), floor_range_m=0.03, bumper_pressed=True)
    assert (marked == []) == is_wall
    if not is_wall:
        assert [h.kind for h in marked][:1] == ["contact"]


def test_a_head_on_contact_spans_the_duct_but_never_floor_already_driven() -> None:
    """Driving on into something the laser does not see: marked wall to wall. Coming back
    down the same duct, a contact ahead lies on floor the body has been over, where
    nothing impassable can be: only the disc at the tip is marked."""
    nav = navigator_in_corridor(width_m=0.6)
    assert nav.set_goal(2.0, 0.0).accepted
    pose, outputs = run(nav, (0.0, 0.0, 0.0), 12.0)
    assert pose[0] > 0.9
    assert outputs[-1].v_m_s > 0.02 and abs(outputs[-1].w_rad_s) < 0.1
    ahead = nav.report_arm(12.0, (pose[0] + 0.21, pose[1]), floor_range_m=0.03, bumper_pressed=True)
    assert len(ahead) > 3 and max(h.y for h in ahead) - min(h.y for h in ahead) > 0.3
    nav.hazards.reset()
    assert nav.set_goal(0.0, 0.0).accepted
    t, v, w = 12.0, 0.0, 0.0
    while pose[0] > 0.6 and t < 50.0:  # back towards the start
        out = nav.step(t, pose, (v, w), scan_of(0.6))
        v, w = out.v_m_s, out.w_rad_s
        x, y, yaw = rollout(pose, v, w, [DT])[0]
        pose, t = (float(x), float(y), float(yaw)), t + DT
    assert out.status == "following" and out.v_m_s > 0.0 and abs(pose[2]) > 2.5
    back = nav.report_arm(t, (pose[0] - 0.21, pose[1]), floor_range_m=0.03, bumper_pressed=True)
    assert len(back) == 1 and back[0].kind == "contact"


def test_the_local_costmap_takes_a_scan_at_its_update_rate() -> None:
    """Scans every 0.1 s with a 0.2 s update period: every other one is due, also when
    they arrive a few milliseconds early; a period of 0 takes every scan."""
    nav = navigator_in_corridor(local_update_period_s=0.2)
    due = []
    for k in range(8):
        now = 0.1 * k - (0.004 if k % 3 == 0 else 0.0)  # some scans a little early
        due.append(nav.scan_due(now))
        if due[-1]:
            nav.add_scan(now, scan_of(0.6), (0.5, 0.0))
    assert due == [True, False, True, False, True, False, True, False]
    every = navigator_in_corridor(local_update_period_s=0.0)  # every scan
    assert every.scan_due(0.0)
    every.add_scan(0.0, scan_of(0.6), (0.5, 0.0))
    assert every.scan_due(0.05)


def test_a_hazard_is_in_the_follower_grid_at_the_next_step_without_a_scan() -> None:
    nav = navigator_in_corridor(local_update_period_s=0.2)
    nav.add_scan(0.0, scan_of(0.6), (0.5, 0.0))
    local = nav.local.costmap
    assert local is not None
    ahead = np.array([[0.8, 0.0]])
    assert local.clearance_at(ahead)[0] > 0.2  # the duct's middle, 0.3 m from the walls
    nav.set_goal(2.0, 0.0)
    marked = nav.report_arm(0.05, (0.8, 0.0), floor_range_m=0.012, bumper_pressed=False)
    assert marked and nav.local.hazards_changed
    nav.step(0.1, (0.5, 0.0, 0.0), (0.0, 0.0))  # no scan: not due yet
    rebuilt = nav.local.costmap
    assert rebuilt is not None and rebuilt is not local and not nav.local.hazards_changed
    assert rebuilt.clearance_at(ahead)[0] < 0.05  # the bump is in it


def test_walls_the_local_costmap_forgot_are_taken_from_the_map() -> None:
    """The map holds the corridor's walls (one-cell rows at y = +-0.3); without laser
    points near them (a recovery cleared them, or they were seen too long ago) the
    manoeuvre and escape checks read them from the map, half a cell nearer; once a scan
    shows them again, the laser points alone count."""
    nav = navigator_in_corridor(0.6)
    nav.step(0.0, (0.0, 0.0, 0.0), (0.0, 0.0), wall_points(0.5, -0.5, 2.5))  # far walls only
    forgotten = nav._forgotten_wall_clearance(np.array([[0.5, 0.0], [0.5, 0.2]]))
    wall_row_centre = 0.3 + RES / 2  # the first cell outside the free rows
    # the nearest cell centre is half a cell along x from the query points
    assert forgotten[0] == pytest.approx(math.hypot(wall_row_centre, RES / 2) - RES / 2)
    assert forgotten[1] == pytest.approx(math.hypot(wall_row_centre - 0.2, RES / 2) - RES / 2)
    nav.step(0.2, (0.0, 0.0, 0.0), (0.0, 0.0), scan_of(0.6))
    assert np.isinf(nav._forgotten_wall_clearance(np.array([[0.5, 0.0]]))).all()


def test_a_goal_the_map_and_the_laser_put_too_close_to_a_wall_fails_with_the_reason() -> None:
    """A loop closure moves the map under an accepted goal, and the laser agrees: the goal
    ends up within the inscribed radius of a wall, and the navigator fails it with
    ``GOAL_TOO_CLOSE``; the nearest traversable cell is accepted and reached."""
    nav = navigator_in_corridor(0.6)
    assert nav.set_goal(1.5, 0.2, hold=True).accepted
    shifted = MapPatch(IX0, IY0 - 1, RES, corridor(0.6))  # the walls 5 cm lower
    nav.update_map(shifted, 0.0)
    scan = wall_points(0.3, -0.5, 2.5) - (0.0, 0.05)  # the laser sees them there too
    pose, outputs = run(nav, (0.0, -0.05, 0.0), 30.0, scan=scan)
    assert outputs[-1].status == "failed"
    assert GOAL_TOO_CLOSE in outputs[-1].reason
    costmap = nav.global_map.costmap()
    assert costmap is not None
    near = nearest_traversable(costmap, (1.5, 0.2), 0.3)
    assert near is not None and math.hypot(near[0] - 1.5, near[1] - 0.2) <= 0.1
    assert nav.set_goal(float(near[0]), float(near[1])).accepted
    pose, outputs = run(nav, pose, 60.0, scan=scan)
    assert outputs[-1].status == "succeeded"


@pytest.mark.parametrize("hold", [True, False], ids=["held", "not-held"])
def test_a_goal_a_map_refresh_puts_too_close_to_a_wall_is_held_where_the_laser_clears_it(
    hold: bool,
) -> None:
    """The map's walls move 5 cm under an accepted goal, the laser still sees them where
    they were: 0.10 m from the goal, clear of the 0.08 m inscribed radius. A goal to hold
    (a goto, the way home) is held (planned to the nearest free cell, the last stretch
    judged by the laser) and reached, the body clear of the walls the laser sees; an
    explorer's goal fails with the reason."""
    nav = navigator_in_corridor(0.6)
    goal = (1.5, 0.2)
    assert nav.set_goal(*goal, hold=hold).accepted
    nav.update_map(MapPatch(IX0, IY0 - 1, RES, corridor(0.6)), 0.0)
    pose, outputs = run(nav, (0.0, 0.0, 0.0), 60.0)
    if not hold:
        assert outputs[-1].status == "failed" and GOAL_TOO_CLOSE in outputs[-1].reason
        return
    assert any(out.reason == GOAL_HELD for out in outputs)
    assert outputs[-1].status == "succeeded", outputs[-1].reason
    assert math.hypot(pose[0] - goal[0], pose[1] - goal[1]) <= CONFIG.xy_goal_tolerance_m
    assert pose[1] + CONFIG.footprint_half_width_m < 0.3  # inside the wall the laser sees


def test_a_goal_beside_a_hole_marked_later_is_held_where_the_exact_disc_clears_it() -> None:
    """A hole marked after the goal was accepted: its disc's cells put the goal too close,
    the disc itself lies 0.10 m from it. The goal is held and reached, and the body
    keeps out of the disc."""
    nav = navigator_in_corridor(0.6)
    goal = (1.5, 0.0)
    assert nav.set_goal(*goal, hold=True).accepted
    nav.step(0.0, (0.0, 0.0, 0.0), (0.0, 0.0), scan_of(0.6))
    hole = nav.mark_hazard(0.0, "hole", (1.5, 0.15), 0.05)
    costmap = nav.global_map.costmap()
    assert costmap is not None and GOAL_TOO_CLOSE in goal_problem(costmap, goal, False)
    pose, outputs = run(nav, (0.0, 0.0, 0.0), 60.0)
    assert any(out.reason == GOAL_HELD for out in outputs)
    assert outputs[-1].status == "succeeded", outputs[-1].reason
    assert math.hypot(pose[0] - goal[0], pose[1] - goal[1]) <= CONFIG.xy_goal_tolerance_m
    assert abs(math.remainder(pose[2], math.pi)) < 0.2  # along the duct: the side faces it
    assert hole.y - hole.radius_m - (pose[1] + CONFIG.footprint_half_width_m) > 0.0


def test_a_goal_the_map_puts_too_close_to_a_wall_the_laser_never_saw_fails() -> None:
    """No laser points near the goal: no evidence against the map, which is believed."""
    nav = navigator_in_corridor(0.6)
    assert nav.set_goal(1.5, 0.2, hold=True).accepted
    nav.update_map(MapPatch(IX0, IY0 - 1, RES, corridor(0.6)), 0.0)
    scan = wall_points(0.3, -0.5, 0.6)  # walls seen only near the start
    _, outputs = run(nav, (0.0, 0.0, 0.0), 30.0, scan=scan)
    assert outputs[-1].status == "failed"
    assert GOAL_TOO_CLOSE in outputs[-1].reason


def two_rooms_and_a_diagonal() -> MapPatch:
    """Two 0.4 m rooms joined by a duct at 45 degrees drawn as the map draws it, four
    cells across: the middle ones 0.071 m from the wall cells' centres, inside the
    0.08 m inscribed radius by less than half a cell (cells [iy, ix], 5 cm, origin at
    cell (0, 0))."""
    n = 40
    grid = np.full((n, n), 100, dtype=np.int8)
    grid[1:9, 1:9] = 0
    grid[28:39, 28:39] = 0
    iy, ix = np.mgrid[0:n, 0:n]
    grid[(iy - ix >= -1) & (iy - ix <= 2) & (iy >= 6) & (iy <= 30)] = 0
    return MapPatch(0, 0, RES, grid)


def test_squeezed_opens_only_the_cells_the_map_cannot_rule_out() -> None:
    nav = Navigator(CONFIG)
    nav.update_map(two_rooms_and_a_diagonal(), 0.0)
    costmap = nav.global_map.costmap()
    assert costmap is not None
    tight = squeezed(costmap, CONFIG)
    opened = (costmap.cost == COST_INSCRIBED) & (tight.cost < COST_INSCRIBED)
    rows, cols = np.nonzero(opened)
    # the two middle rows of the diagonal's cells only (the outer ones touch a wall cell)
    assert len(rows) > 20 and np.isin(rows - cols, (0, 1)).all()
    assert np.allclose(costmap.clearance_m[opened], 0.05 * math.sqrt(2), atol=1e-6)
    unchanged = ~opened
    assert (tight.cost[unchanged] == costmap.cost[unchanged]).all()
    start, goal = (0.25, 0.25), (1.65, 1.65)
    assert NOT_CONNECTED in GridPlanner(CONFIG).plan(costmap, start, goal).reason
    assert GridPlanner(CONFIG).plan(tight, start, goal).ok


def test_a_squeezed_goal_is_planned_through_the_diagonal_and_others_fail() -> None:
    """``squeeze`` (the way home) plans through cells the map cannot rule out, and says
    so; without it the goal fails with the planner's reason."""
    for squeeze in (False, True):
        nav = Navigator(CONFIG)
        nav.update_map(two_rooms_and_a_diagonal(), 0.0)
        assert nav.set_goal(1.65, 1.65, squeeze=squeeze).accepted
        nav.step(0.0, (0.25, 0.25, math.pi / 4), (0.0, 0.0))
        if squeeze:
            assert nav.status != "failed" and nav.reason == SQUEEZED
            assert len(nav.path) > 10 and math.dist(nav.path[-1], (1.65, 1.65)) < 1e-9
        else:
            assert nav.status == "failed" and NOT_CONNECTED in nav.reason
