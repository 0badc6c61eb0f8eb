"""The path follower: limits, turning in place, reversing, stopping, arriving."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ductd.nav.config import NavConfig
from ductd.nav.controller import (
    Command,
    PathFollower,
    can_turn_in_place,
    rollout,
    sharp_corners,
)
from ductd.nav.costmap import Costmap, HazardLayer, LocalCostmap

from .test_nav_costmap import wall_points

CONFIG = NavConfig()
DT = 0.05


def duct_builder(half_width_m: float, end_x_m: float | None = None) -> LocalCostmap:
    """A local costmap builder holding a straight duct along x (closed at ``end_x_m``)."""
    local = LocalCostmap(CONFIG, HazardLayer())
    pts = wall_points(half_width_m, -1.4, 2.6)
    if end_x_m is not None:
        ys = np.arange(-half_width_m, half_width_m, 0.004)
        end = np.column_stack([np.full_like(ys, end_x_m), ys])
        pts = np.vstack([pts[pts[:, 0] <= end_x_m], end])
    local.add_points(0.0, pts, (0.5, 0.0))
    return local


def duct(half_width_m: float, end_x_m: float | None = None) -> Costmap:
    """Local costmap (around the origin) of a straight duct along x."""
    return duct_builder(half_width_m, end_x_m).build((0.0, 0.0))


def straight_path(x0: float = 0.0, x1: float = 1.2) -> np.ndarray:
    xs = np.arange(x0, x1 + 1e-9, 0.05) if x1 > x0 else np.arange(x0, x1 - 1e-9, -0.05)
    return np.column_stack([xs, np.zeros_like(xs)])


def drive(
    follower: PathFollower,
    local: Costmap | LocalCostmap,
    pose: tuple[float, float, float],
    steps: int,
    reverse_allowed: bool = True,
) -> tuple[tuple[float, float, float], list[Command]]:
    """Integrate the commands kinematically (no slip) for ``steps`` cycles; a builder is
    re-centred on the robot every cycle, as the navigator does on every scan."""
    commands = []
    v = w = 0.0
    for _ in range(steps):
        costmap = local.build(pose[:2]) if isinstance(local, LocalCostmap) else local
        cmd = follower.compute(pose, (v, w), DT, costmap, reverse_allowed)
        commands.append(cmd)
        v, w = cmd.v_m_s, cmd.w_rad_s
        x, y, yaw = rollout(pose, v, w, [DT])[0]
        pose = (float(x), float(y), float(yaw))
    return pose, commands


def test_commands_respect_speed_turn_and_acceleration_limits() -> None:
    follower = PathFollower(CONFIG)
    rng = np.random.default_rng(1)
    xs = np.arange(0.0, 1.5, 0.05)
    follower.set_path(np.column_stack([xs, 0.04 * np.sin(4 * xs)]))
    pose, commands = drive(follower, duct_builder(0.3), (0.0, 0.0, 0.0), 200)
    del rng, pose
    v = np.array([c.v_m_s for c in commands])
    w = np.array([c.w_rad_s for c in commands])
    assert np.abs(v).max() <= CONFIG.max_speed_m_s + 1e-12
    assert np.abs(w).max() <= CONFIG.max_turn_rate_rad_s + 1e-12
    assert np.abs(np.diff(np.concatenate([[0.0], v]))).max() <= CONFIG.max_accel_m_s2 * DT + 1e-12
    assert np.abs(np.diff(np.concatenate([[0.0], w]))).max() <= (
        CONFIG.max_turn_accel_rad_s2 * DT + 1e-12
    )
    assert v.max() > 0.09  # it does reach its cruising speed on a clear path


def test_it_follows_a_path_and_arrives_within_tolerance() -> None:
    follower = PathFollower(CONFIG)
    follower.set_path(straight_path(0.0, 1.0))
    pose, commands = drive(follower, duct_builder(0.2), (0.0, 0.03, 0.1), 400)
    assert commands[-1].mode == "arrived"
    assert math.hypot(pose[0] - 1.0, pose[1]) <= CONFIG.xy_goal_tolerance_m
    assert commands[-1].v_m_s == 0.0 and commands[-1].w_rad_s == 0.0


def test_with_the_arm_against_a_wall_it_turns_to_the_path_instead_of_arcing() -> None:
    """A heading error too small for a turn in place normally gives an arc; with the arm
    pressed against a wall (``turn_first``) forward motion is refused, so it turns."""
    error = 0.5 * (CONFIG.rotate_done_rad + CONFIG.rotate_heading_rad)
    commands = {}
    for turn_first in (False, True):
        follower = PathFollower(CONFIG)
        follower.set_path(straight_path(0.0, 1.2))
        commands[turn_first] = follower.compute(
            (0.0, 0.0, error), (0.0, 0.0), DT, duct(0.3), turn_first=turn_first
        )
    assert commands[False].mode != "rotate" and commands[False].v_m_s > 0.0
    assert commands[True].mode == "rotate" and commands[True].v_m_s == 0.0
    assert commands[True].w_rad_s < 0.0  # towards the path


def test_it_turns_in_place_when_the_path_is_behind_and_there_is_room() -> None:
    follower = PathFollower(CONFIG)
    follower.set_path(straight_path(0.0, -1.0))
    cmd = follower.compute((0.0, 0.0, 0.0), (0.0, 0.0), DT, duct(0.3))
    assert cmd.mode == "rotate" and cmd.v_m_s == 0.0 and cmd.w_rad_s != 0.0
    pose, commands = drive(follower, duct(0.3), (0.0, 0.0, 0.0), 100)
    assert abs(abs(pose[2]) - math.pi) < CONFIG.rotate_heading_rad
    assert any(c.mode == "follow" and c.v_m_s > 0 for c in commands[-20:])


def test_in_a_duct_too_narrow_to_turn_it_backs_up_or_says_why_it_cannot() -> None:
    narrow = duct(0.125)  # 0.25 m: the 0.136 m swept circle does not fit
    assert not can_turn_in_place(narrow, (0.0, 0.0, 0.0), CONFIG, math.pi)
    follower = PathFollower(CONFIG)
    follower.set_path(straight_path(0.0, -1.0))
    pose, commands = drive(follower, narrow, (0.0, 0.0, 0.0), 60)
    assert all(c.mode != "rotate" for c in commands)
    assert commands[-1].mode == "reverse" and commands[-1].v_m_s < 0.0
    assert pose[0] < -0.05 and abs(pose[2]) < 0.2  # backed along the duct, not turned
    follower = PathFollower(CONFIG)
    follower.set_path(straight_path(0.0, -1.0))
    cmd = follower.compute((0.0, 0.0, 0.0), (0.0, 0.0), DT, narrow, reverse_allowed=False)
    assert cmd.mode == "blocked" and cmd.needs_turn and "never driven" in cmd.reason


def test_it_stops_before_a_wall_across_its_path() -> None:
    follower = PathFollower(CONFIG)
    follower.set_path(straight_path(0.0, 1.0))
    closed = duct_builder(0.2, end_x_m=0.4)  # a dead end 0.4 m ahead, path planned through it
    pose, commands = drive(follower, closed, (0.0, 0.0, 0.0), 200)
    assert commands[-1].mode == "blocked" and commands[-1].v_m_s == 0.0
    front = pose[0] + CONFIG.footprint_front_m
    assert 0.4 - CONFIG.collision_margin_m - 0.03 < front < 0.4  # close, never touching


def test_it_slows_down_between_close_walls() -> None:
    speeds = {}
    for half in (0.125, 0.3):
        follower = PathFollower(CONFIG)
        follower.set_path(straight_path(0.0, 1.5))
        _, commands = drive(follower, duct_builder(half), (0.0, 0.0, 0.0), 40)
        speeds[half] = commands[-1].v_m_s
    assert speeds[0.3] == pytest.approx(CONFIG.max_speed_m_s)
    assert speeds[0.125] < speeds[0.3] - 0.015


def test_it_turns_to_the_goal_heading_at_the_end() -> None:
    follower = PathFollower(CONFIG)
    follower.set_path(straight_path(0.0, 0.5), goal_yaw=math.pi / 2)
    pose, commands = drive(follower, duct_builder(0.3), (0.0, 0.0, 0.0), 300)
    assert commands[-1].mode == "arrived"
    assert abs(pose[2] - math.pi / 2) <= CONFIG.yaw_goal_tolerance_rad
    assert any(c.mode == "align" for c in commands)


@pytest.mark.parametrize("required", [True, False])
def test_a_goal_heading_that_does_not_fit_blocks_or_is_waived(required: bool) -> None:
    """In a 0.25 m duct no turn in place fits: a required goal heading blocks (the
    navigator replans and reports), a wished one (the explorer asking to look behind)
    is waived and the goal reached as the robot faces."""
    follower = PathFollower(CONFIG)
    follower.heading_required = required
    follower.set_path(straight_path(0.0, 0.5), goal_yaw=math.pi)
    pose, commands = drive(follower, duct_builder(0.125), (0.0, 0.0, 0.0), 300)
    assert abs(pose[0] - 0.5) <= CONFIG.xy_goal_tolerance_m
    assert abs(pose[2]) < 0.3  # never turned round
    if required:
        assert commands[-1].mode == "blocked"
        assert "goal heading" in commands[-1].reason
    else:
        assert commands[-1].mode == "arrived"
        assert "no room here to turn" in commands[-1].reason


def test_swept_circle_rule() -> None:
    assert can_turn_in_place(duct(0.3), (0.0, 0.0, 0.0), CONFIG)
    assert not can_turn_in_place(duct(0.14), (0.0, 0.0, 0.0), CONFIG)
    assert not can_turn_in_place(None, (0.0, 0.0, 0.0), CONFIG)


def test_sharp_corners_are_found_once_per_bend() -> None:
    leg1 = np.column_stack([np.arange(0.0, 1.0, 0.05), np.zeros(20)])
    leg2 = np.column_stack([np.ones(20), np.arange(0.0, 1.0, 0.05)])
    corners = sharp_corners(np.vstack([leg1, leg2]), 0.5)
    assert corners.sum() == 1
    assert np.flatnonzero(corners)[0] in (19, 20)
    assert sharp_corners(leg1, 0.5).sum() == 0


def test_without_a_local_costmap_it_does_not_move() -> None:
    follower = PathFollower(CONFIG)
    follower.set_path(straight_path())
    cmd = follower.compute((0.0, 0.0, 0.0), (0.0, 0.0), DT, None)
    assert cmd.mode == "blocked" and cmd.v_m_s == 0.0 and "blind" in cmd.reason


@pytest.mark.parametrize("dt_s", [0.02, 0.05, 0.2])
def test_ramps_scale_with_the_time_step(dt_s: float) -> None:
    follower = PathFollower(CONFIG)
    follower.set_path(straight_path())
    cmd = follower.compute((0.0, 0.0, 0.0), (0.0, 0.0), dt_s, duct(0.3))
    assert 0.0 < cmd.v_m_s <= CONFIG.max_accel_m_s2 * dt_s + 1e-12
