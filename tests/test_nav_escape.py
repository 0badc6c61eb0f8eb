"""Escape manoeuvres (ductd/nav/escape.py): a turn in place and a short straight leg,
searched when path following is blocked.

The local costmap is built from laser-like points on the walls of a straight duct, so
what the search sees is what the robot would see; the checks use the duct's true walls.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ductd.config import RobotConfig
from ductd.nav.config import NavConfig
from ductd.nav.controller import footprint_clearance, footprint_perimeter, rollout
from ductd.nav.costmap import HazardLayer, LocalCostmap
from ductd.nav.escape import MIN_GAIN_M, Escape, find_escape

CONFIG = NavConfig.for_robot(RobotConfig())
PERIMETER = footprint_perimeter(CONFIG)


def duct_costmap(width_m: float, hazards: HazardLayer | None = None) -> LocalCostmap:
    """A straight duct along x (walls at y = +-width/2) seen as points every 5 mm."""
    xs = np.arange(-1.0, 1.0, 0.005)
    half = width_m / 2.0
    points = np.vstack(
        [
            np.column_stack([xs, np.full_like(xs, half)]),
            np.column_stack([xs, np.full_like(xs, -half)]),
        ]
    )
    local = LocalCostmap(CONFIG, hazards or HazardLayer())
    local.add_points(0.0, points, (0.0, 0.0))
    local.build((0.0, 0.0))
    return local


def clearance(local: LocalCostmap, poses: np.ndarray) -> np.ndarray:
    assert local.costmap is not None
    return footprint_clearance(local.costmap, poses, PERIMETER)


def true_body_clearance(width_m: float, pose: tuple[float, float, float]) -> float:
    """Distance from the footprint's corners to the duct's walls (the truth)."""
    _, y, yaw = pose
    c, s = math.cos(yaw), math.sin(yaw)
    f, r, h = CONFIG.footprint_front_m, CONFIG.footprint_rear_m, CONFIG.footprint_half_width_m
    ys = [y + s * a + c * b for a in (f, -r) for b in (h, -h)]
    return min(width_m / 2.0 - max(ys), min(ys) + width_m / 2.0)


def search(
    local: LocalCostmap,
    pose: tuple[float, float, float],
    target: tuple[float, float],
    floor_known: Callable[[np.ndarray], np.ndarray] | None = None,
) -> Escape | None:
    assert local.costmap is not None
    return find_escape(
        local.costmap,
        pose,
        target,
        lambda costmap, poses: footprint_clearance(costmap, poses, PERIMETER),
        turn_margin_m=CONFIG.collision_margin_m + CONFIG.rotate_margin_m,
        leg_margin_m=CONFIG.collision_margin_m,
        rear_m=CONFIG.footprint_rear_m,
        half_width_m=CONFIG.footprint_half_width_m,
        floor_known=floor_known,
    )


def test_skewed_against_a_wall_it_turns_away_then_drives_to_the_target() -> None:
    """Skewed 0.5 rad towards the left wall of a 0.30 m duct with the front corner 2 cm
    from it: the arc ahead hits the wall, and the target 10 cm ahead on the right is
    reached by turning right first."""
    local = duct_costmap(0.30)
    pose = (0.0, 0.0, 0.5)
    target = (0.10, -0.02)
    ahead = rollout(pose, 0.05, 0.0, np.arange(1, 9) * 0.1)
    assert clearance(local, ahead).min() < CONFIG.collision_margin_m  # straight on is blocked
    escape = search(local, pose, target)
    assert escape is not None
    assert escape.yaw_rad < pose[2] - 0.2  # turned right, away from the wall
    assert escape.leg_m > 0.0
    assert math.hypot(escape.end_xy[0] - target[0], escape.end_xy[1] - target[1]) < 0.04


def test_backing_is_only_over_driven_floor() -> None:
    """A hazard across a 0.27 m duct 0.20 m ahead and the target behind: no turn fits, so
    the only way is straight back, and only where the floor behind was driven."""
    hazards = HazardLayer()
    for y in np.arange(-0.12, 0.121, 0.04):
        hazards.mark("bump", (0.20, float(y)), CONFIG.contact_radius_m, 0.0)
    local = duct_costmap(0.27, hazards)
    pose = (0.0, 0.0, 0.0)
    target = (-0.30, 0.0)
    assert search(local, pose, target) is None  # no driven floor known: stay

    def driven(xy: np.ndarray) -> np.ndarray:
        return np.asarray((xy[:, 0] >= -0.6) & (np.abs(xy[:, 1]) <= 0.09))

    escape = search(local, pose, target, driven)
    assert escape is not None and escape.leg_m < -0.05
    assert abs(escape.yaw_rad) < 0.2

    def driven_short(xy: np.ndarray) -> np.ndarray:  # only the footprint's own floor
        return np.asarray(
            (xy[:, 0] >= -CONFIG.footprint_rear_m - 0.005) & (np.abs(xy[:, 1]) <= 0.09)
        )

    short = search(local, pose, target, driven_short)
    assert short is None or short.leg_m > -0.01


@settings(max_examples=60, deadline=None)
@given(
    width=st.floats(0.26, 0.45),
    y=st.floats(-0.04, 0.04),
    yaw=st.floats(-0.7, 0.7),
    tx=st.floats(-0.4, 0.4),
    ty=st.floats(-0.1, 0.1),
)
def test_every_escape_fits_the_duct_and_gains(
    width: float, y: float, yaw: float, tx: float, ty: float
) -> None:
    """Whatever the pose and target, an escape found keeps the body inside the true duct
    at every footprint of its turn and leg, and ends at least MIN_GAIN_M nearer (or,
    from closer to the walls than the margin, straight out to a pose clear of it)."""
    pose = (0.0, y, yaw)
    if true_body_clearance(width, pose) < 0.005:
        return  # the robot cannot stand there
    local = duct_costmap(width)
    escape = search(local, pose, (tx, ty), lambda xy: np.ones(len(xy), dtype=bool))
    if escape is None:
        return
    turn = np.linspace(0.0, escape.yaw_rad - yaw, 20)
    for a in turn:
        assert true_body_clearance(width, (0.0, y, yaw + a)) > 0.0
    for d in np.linspace(0.0, escape.leg_m, 20):
        p = (d * math.cos(escape.yaw_rad), y + d * math.sin(escape.yaw_rad), escape.yaw_rad)
        assert true_body_clearance(width, p) > 0.0
    before = math.hypot(tx, ty - y)
    after = math.hypot(escape.end_xy[0] - tx, escape.end_xy[1] - ty)
    if clearance(local, np.array([pose]))[0] >= CONFIG.collision_margin_m:
        assert before - after >= MIN_GAIN_M - 1e-9
    else:  # leaving a contact: straight out, to a pose clear of the margin
        assert escape.yaw_rad == pytest.approx(yaw)
        end = np.array([[escape.end_xy[0], escape.end_xy[1], escape.yaw_rad]])
        assert clearance(local, end)[0] >= CONFIG.collision_margin_m


def test_from_a_contact_it_moves_away_while_the_clearance_grows() -> None:
    """Skewed 0.3 rad with the front corner 1 mm from a 0.30 m duct's wall (closer than
    the margin by the costmap's estimate: every move "collides" from its first step), the
    robot still gets out: by footprints each clearer than the last, to a pose clear of
    the margin, without touching the true wall on the way."""
    local = duct_costmap(0.30)
    half = 0.15
    corner_y = CONFIG.footprint_front_m * math.sin(0.3) + CONFIG.footprint_half_width_m * math.cos(
        0.3
    )
    pose = (0.0, half - corner_y - 0.001, 0.3)
    assert clearance(local, np.array([pose]))[0] < CONFIG.collision_margin_m
    escape = search(local, pose, (0.3, 0.0), lambda xy: np.ones(len(xy), dtype=bool))
    assert escape is not None
    end = np.array([[escape.end_xy[0], escape.end_xy[1], escape.yaw_rad]])
    assert clearance(local, end)[0] >= CONFIG.collision_margin_m
    width = 2 * half
    for a in np.linspace(0.0, escape.yaw_rad - pose[2], 10):
        assert true_body_clearance(width, (0.0, pose[1], pose[2] + a)) > 0.0
    for d in np.linspace(0.0, escape.leg_m, 10):
        p = (d * math.cos(escape.yaw_rad), pose[1] + d * math.sin(escape.yaw_rad), escape.yaw_rad)
        assert true_body_clearance(width, p) > 0.0
