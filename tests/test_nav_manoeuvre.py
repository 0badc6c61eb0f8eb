"""Manoeuvres through a mitred L-bend too narrow for a turn in place (``ductd/nav/manoeuvre.py``).

The bend: a duct along +x that turns to +y at the origin, walls seen as laser points every
5 mm. The truth is the duct's polygon: every footprint of a carried-out manoeuvre must stay
inside it, clear of its walls.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import pytest
import shapely
from shapely.geometry import Polygon

from ductd.config import RobotConfig
from ductd.nav.config import NavConfig
from ductd.nav.controller import (
    MANOEUVRE_MARGINS_M,
    PathFollower,
    can_turn_in_place,
    footprint_perimeter,
)
from ductd.nav.costmap import HazardLayer, LocalCostmap
from ductd.nav.escape import Escape
from ductd.nav.manoeuvre import GOAL_TOLERANCE_M, find_manoeuvre

CONFIG = NavConfig.for_robot(RobotConfig())
PERIMETER = footprint_perimeter(CONFIG)


def bend_interior(width_m: float) -> Polygon:
    """The duct's floor: from x = -1.5 along y = 0 to the corner, then up to y = 1.5."""
    h = width_m / 2.0
    return Polygon([(-1.5, -h), (h, -h), (h, 1.5), (-h, 1.5), (-h, h), (-1.5, h)])


def bend_points(width_m: float) -> np.ndarray:
    """The walls (not the open ends) as points every 5 mm."""
    h = width_m / 2.0
    ring = np.array([(-1.5, -h), (h, -h), (h, 1.5), (-h, 1.5), (-h, h), (-1.5, h)])
    out = []
    for a, b, is_wall in zip(ring, np.roll(ring, -1, axis=0), [1, 1, 0, 1, 1, 0], strict=True):
        if is_wall:
            n = max(2, math.ceil(np.hypot(*(b - a)) / 0.005) + 1)
            out.append(a + np.linspace(0.0, 1.0, n)[:, None] * (b - a))
    return np.vstack(out)


def bend_local(width_m: float, centre: tuple[float, float] = (0.0, 0.0)) -> LocalCostmap:
    local = LocalCostmap(CONFIG, HazardLayer())
    local.add_points(0.0, bend_points(width_m), centre)
    local.build(centre)
    return local


def straight_duct(
    half_width_m: float,
) -> tuple[Polygon, Callable[[float, float], LocalCostmap]]:
    """A straight duct along x from -1.5 to 1.5 m, its walls seen as points every 5 mm:
    its floor, and the local costmap built around a position."""
    h = half_width_m
    interior = Polygon([(-1.5, -h), (1.5, -h), (1.5, h), (-1.5, h)])
    xs = np.arange(-1.5, 1.5, 0.005)
    points = np.vstack([np.column_stack([xs, np.full_like(xs, s * h)]) for s in (1.0, -1.0)])

    def local_at(x: float, y: float) -> LocalCostmap:
        local = LocalCostmap(CONFIG, HazardLayer())
        local.add_points(0.0, points, (x, y))
        local.build((x, y))
        return local

    return interior, local_at


def true_clearance(interior: Polygon, pose: tuple[float, float, float]) -> float:
    """Distance from the footprint rectangle to the walls; 0 when it crosses them."""
    x, y, yaw = pose
    c, s = math.cos(yaw), math.sin(yaw)
    f, r, h = CONFIG.footprint_front_m, CONFIG.footprint_rear_m, CONFIG.footprint_half_width_m
    body = Polygon(
        [(x + c * a - s * b, y + s * a + c * b) for a, b in ((f, h), (f, -h), (-r, -h), (-r, h))]
    )
    if not interior.contains(body):
        return 0.0
    return float(shapely.distance(interior.exterior, body))


def carry_out(
    pose: tuple[float, float, float], steps: list[Escape]
) -> list[tuple[float, float, float]]:
    """Every footprint of the steps done exactly: turns every 0.01 rad, legs every 2 mm."""
    x, y, yaw = pose
    poses = [pose]
    for step in steps:
        turn = math.remainder(step.yaw_rad - yaw, 2 * math.pi)
        for t in np.linspace(0.0, 1.0, max(2, math.ceil(abs(turn) / 0.01) + 1))[1:]:
            poses.append((x, y, yaw + t * turn))
        yaw += turn
        for d in np.linspace(0.0, step.leg_m, max(2, math.ceil(abs(step.leg_m) / 0.002) + 1))[1:]:
            poses.append((x + d * math.cos(yaw), y + d * math.sin(yaw), yaw))
        x, y = x + step.leg_m * math.cos(yaw), y + step.leg_m * math.sin(yaw)
    return poses


@dataclass
class Drive:
    """What ``drive`` saw: the final pose and mode, the smallest true clearance met,
    whether a manoeuvre was made, and the commands in force (the cycle before's) when
    each manoeuvre started."""

    end: tuple[float, float, float]
    mode: str
    worst_m: float
    manoeuvred: bool
    moving_at_starts: list[tuple[float, float]]


def drive(
    follower: PathFollower,
    pose: tuple[float, float, float],
    local_at: Callable[[float, float], LocalCostmap],
    floor_known: Callable[[np.ndarray], np.ndarray],
    interior: Polygon,
) -> Drive:
    """Closed loop on unicycle kinematics at 10 Hz, the local costmap rebuilt around the
    robot every cycle, until the follower arrives (at most 300 s)."""
    x, y, yaw = pose
    dt = 0.1
    worst = math.inf
    manoeuvred = False
    mode = ""
    starts: list[tuple[float, float]] = []
    for _ in range(3000):
        local = local_at(x, y)
        before, was_manoeuvring = follower.last_command, follower.in_manoeuvre
        command = follower.compute(
            (x, y, yaw), follower.last_command, dt, local.costmap, floor_known=floor_known
        )
        if follower.in_manoeuvre and not was_manoeuvring:
            starts.append(before)
        manoeuvred |= command.reason.startswith("manoeuvre")
        mode = command.mode
        if mode == "arrived":
            break
        v, w = command.v_m_s, command.w_rad_s
        x += v * dt * math.cos(yaw + 0.5 * w * dt)
        y += v * dt * math.sin(yaw + 0.5 * w * dt)
        yaw += w * dt
        worst = min(worst, true_clearance(interior, (x, y, yaw)))
    return Drive((x, y, yaw), mode, worst, manoeuvred, starts)


def plan(
    local: LocalCostmap,
    pose: tuple[float, float, float],
    target: tuple[float, float],
    target_yaw: float | None,
    floor_known: bool = False,
) -> tuple[float, list[Escape]] | None:
    """The follower's search: the largest margin with a manoeuvre, and its steps."""
    costmap = local.costmap
    assert costmap is not None
    for margin in MANOEUVRE_MARGINS_M:
        steps = find_manoeuvre(
            costmap.clearance_exact,
            pose,
            target,
            target_yaw,
            PERIMETER,
            margin_m=margin,
            rear_m=CONFIG.footprint_rear_m,
            half_width_m=CONFIG.footprint_half_width_m,
            bounds_xy=costmap.exact_bounds_xy,
            floor_known=(lambda p: np.ones(len(p), dtype=bool)) if floor_known else None,
        )
        if steps:
            return margin, steps
    return None


@pytest.mark.parametrize("start_x", [-0.06, -0.02, 0.0])
def test_a_bend_without_room_to_turn_is_passed_by_partial_turns_and_legs(start_x: float) -> None:
    """0.25 m duct, driven in along the first leg: at the corner the swept circle of a
    turn in place does not fit, yet a sequence of turns and legs reaches the next leg
    facing along it, every footprint clear of the true walls by the margin the search
    kept."""
    width = 0.25
    interior = bend_interior(width)
    local = bend_local(width)
    pose = (start_x, 0.0, 0.0)
    assert local.costmap is not None
    assert not can_turn_in_place(local.costmap, pose, CONFIG, math.pi / 2, PERIMETER)
    found = plan(local, pose, (0.0, 0.4), math.pi / 2, floor_known=True)
    assert found is not None
    margin, steps = found
    poses = carry_out(pose, steps)
    worst = min(true_clearance(interior, p) for p in poses)
    assert worst >= margin - 0.002  # the field's interpolation, 1 cm cells
    x, y, yaw = poses[-1]
    assert math.hypot(x - 0.0, y - 0.4) <= GOAL_TOLERANCE_M + 1e-9
    assert abs(math.remainder(yaw - math.pi / 2, 2 * math.pi)) <= 0.4


def test_a_bend_the_body_cannot_pass_has_no_manoeuvre() -> None:
    """0.18 m duct: a 0.22 x 0.16 m rectangle cannot round its corner (a ladder of width
    0.16 rounds a right-angled corner of 0.18 m ducts only when shorter than 0.19 m)."""
    local = bend_local(0.18)
    assert plan(local, (-0.1, 0.0, 0.0), (0.0, 0.4), math.pi / 2) is None


def test_backing_needs_driven_floor() -> None:
    """Driven right into the corner: only backing out first makes room, and the search
    backs only over floor already driven (the arm senses holes only ahead)."""
    width = 0.25
    interior = bend_interior(width)
    local = bend_local(width)
    pose = (0.0, 0.0, 0.0)
    assert plan(local, pose, (0.0, 0.4), math.pi / 2) is None
    with_backing = plan(local, pose, (0.0, 0.4), math.pi / 2, floor_known=True)
    assert with_backing is not None
    margin, steps = with_backing
    assert steps[0].leg_m < 0.0
    assert min(true_clearance(interior, p) for p in carry_out(pose, steps)) >= margin - 0.002


def test_space_never_seen_is_not_entered() -> None:
    """The local costmap holds only the walls seen: with the second leg unknown (beyond
    y = 0.2), a manoeuvre that needs to swing the body there is not made."""
    local = bend_local(0.25)
    costmap = local.costmap
    assert costmap is not None

    def search(known: object) -> list[Escape] | None:
        return find_manoeuvre(
            costmap.clearance_exact,
            (-0.06, 0.0, 0.0),
            (0.0, 0.4),
            math.pi / 2,
            PERIMETER,
            margin_m=MANOEUVRE_MARGINS_M[-1],
            rear_m=CONFIG.footprint_rear_m,
            half_width_m=CONFIG.footprint_half_width_m,
            bounds_xy=costmap.exact_bounds_xy,
            floor_known=lambda p: np.ones(len(p), dtype=bool),
            space_known=known,  # type: ignore[arg-type]
        )

    assert search(lambda p: np.ones(len(p), dtype=bool)) is not None
    assert search(lambda p: p[:, 1] <= 0.2) is None


def test_the_follower_rounds_the_bend() -> None:
    """Closed loop (unicycle kinematics, the local costmap rebuilt around the robot): the
    follower along the bend's centreline gets blocked at the corner and carries out a
    manoeuvre to the next leg, never touching the true walls."""
    width = 0.25
    interior = bend_interior(width)
    path = np.vstack(
        [
            np.column_stack([np.linspace(-0.6, 0.0, 25), np.zeros(25)]),
            np.column_stack([np.zeros(24), np.linspace(0.025, 0.6, 24)]),
        ]
    )

    def driven(xy: np.ndarray) -> np.ndarray:  # the first leg, driven in along
        return np.asarray((xy[:, 0] <= 0.125) & (np.abs(xy[:, 1]) <= 0.125), dtype=bool)

    follower = PathFollower(CONFIG)
    follower.set_path(path)
    run = drive(
        follower, (-0.6, 0.0, 0.0), lambda x, y: bend_local(width, (x, y)), driven, interior
    )
    assert run.mode == "arrived"
    assert math.hypot(run.end[0] - 0.0, run.end[1] - 0.6) <= CONFIG.xy_goal_tolerance_m + 0.01
    assert run.manoeuvred
    assert run.worst_m > 0.0
    # it came at the corner at speed; each search (which may hold the loop for a while)
    # waited until the robot was stopped
    assert run.moving_at_starts == [(0.0, 0.0)] * len(run.moving_at_starts)


def test_skewed_in_a_narrow_duct_the_follower_straightens_up() -> None:
    """0.25 m straight duct, the robot 0.35 rad off the duct's axis (its front corner
    1 cm from the wall): no arc ahead fits and no turn in place does, yet partial turns
    and short legs put it straight, and it drives on to the goal."""
    interior, local_at = straight_duct(0.25 / 2.0)
    path = np.column_stack([np.linspace(-0.4, 0.8, 49), np.zeros(49)])
    follower = PathFollower(CONFIG)
    follower.set_path(path)
    assert true_clearance(interior, (0.0, 0.0, 0.35)) < 0.015

    run = drive(
        follower,
        (0.0, 0.0, 0.35),
        local_at,
        lambda p: np.asarray(p[:, 0] <= 0.0, dtype=bool),
        interior,
    )
    assert run.mode == "arrived"
    assert math.hypot(run.end[0] - 0.8, run.end[1]) <= CONFIG.xy_goal_tolerance_m + 0.01
    assert run.manoeuvred
    assert run.worst_m > 0.0


def test_a_goal_too_near_the_wall_to_reach_head_on_is_reached_by_a_manoeuvre() -> None:
    """0.5 m duct, the goal 0.10 m from its wall and the robot coming at it at 0.98 rad to
    the wall: its front corner would cross the wall before the axle reached the goal, so
    it stops blocked 5 cm short (the goal's tolerance: 3 cm). Along the duct the body
    fits there (0.08 m half width). A manoeuvre to the goal itself, however near it is,
    turns the robot and puts it on the goal without touching the wall."""
    h = 0.25
    interior, local_at = straight_duct(h)
    goal = (0.0, h - 0.10)
    start = (-0.10, 0.0, math.atan2(goal[1], 0.10))
    path = np.column_stack([np.linspace(start[0], goal[0], 16), np.linspace(0.0, goal[1], 16)])
    tolerance_m = 0.03
    follower = PathFollower(CONFIG.model_copy(update={"xy_goal_tolerance_m": tolerance_m}))
    follower.set_path(path)
    run = drive(
        follower,
        start,
        local_at,
        lambda p: np.asarray(np.abs(p[:, 0]) <= 0.3, dtype=bool),
        interior,
    )
    assert run.mode == "arrived"
    assert math.hypot(run.end[0] - goal[0], run.end[1] - goal[1]) <= tolerance_m + 0.005
    assert run.manoeuvred
    assert run.worst_m > 0.0
