"""Mission scoring: the explored fraction against a world's true floor, hazard counting."""

from __future__ import annotations

import math

import numpy as np
import pytest

from drivers.sim.geometry import WorldGeometry
from drivers.sim.world import load_world
from ductd.mission.outputs import Hazard
from ductd.mission.scoring import (
    explored_fraction,
    footprint_points,
    mark_footprints,
    pose_error,
)
from ductd.mission.simrun import distinct_places
from ductd.slam.grid import OccupancyGrid

from .conftest import WORLDS


def test_explored_fraction_counts_the_floor_mapped_free() -> None:
    world = load_world(WORLDS / "straight.toml")  # 6 m x 0.30 m, start at x = 0.3 facing +x
    floor = WorldGeometry(world).reachable_floor(0.16)
    start = (world.start.x, world.start.y, world.start.yaw)
    grid = OccupancyGrid()
    body = footprint_points(0.11, 0.11, 0.16, grid.resolution_m, inset_m=0.0)
    assert explored_fraction(grid, floor, start) == 0.0
    # the robot's footprint swept along the first half of the duct (map frame: x from -0.3)
    poses = np.column_stack([np.arange(-0.3, 2.7, 0.02), np.zeros(150), np.zeros(150)])
    mark_footprints(grid, poses, body)
    half = explored_fraction(grid, floor, start)
    # a 0.16 m wide band of the 0.30 m duct (eroded by one cell) over half its length
    assert 0.3 < half < 0.6  # (whole cells: the band covers 4 to 5 of them across)
    for y in np.arange(-0.12, 0.13, 0.04):  # now all of it, wall to wall, end to end
        mark_footprints(grid, np.column_stack([np.arange(-0.3, 5.8, 0.02), np.full(305, y),
                                               np.zeros(305)]), body)  # fmt: skip
    assert explored_fraction(grid, floor, start) > 0.99


def test_one_hole_marked_wall_to_wall_counts_once() -> None:
    marks = [Hazard("hole", 1.0, y, 5.0) for y in (-0.1, -0.05, 0.0, 0.05, 0.1)]
    marks += [Hazard("hole", 3.0, 0.0, 9.0), Hazard("bar", 1.0, 0.0, 5.0)]
    assert distinct_places(marks, "hole") == 2
    assert distinct_places(marks, "bar") == 1
    assert distinct_places(marks, "bump") == 0
    assert math.isclose(marks[0].x_m, 1.0)


def test_pose_error_against_known_offsets() -> None:
    truth = np.column_stack([np.linspace(0.0, 1.0, 5), np.zeros(5), np.full(5, math.pi - 0.01)])
    estimate = truth.copy()
    estimate[:, 1] += [0.01, 0.02, 0.03, 0.04, 0.10]  # across the path
    estimate[:, 2] = -math.pi + 0.01  # 0.02 rad from the truth across the wrap
    estimate[2, 0] = math.nan  # no estimate there: left out
    err = pose_error(estimate, truth)
    assert err.poses == 4
    assert err.mean_m == pytest.approx((0.01 + 0.02 + 0.04 + 0.10) / 4)
    assert err.max_m == pytest.approx(0.10)
    assert err.heading_rms_rad == pytest.approx(0.02)
    steps = np.array([0.01, 0.02, 0.06])  # the error's change between the poses kept
    assert err.jitter_rms_m == pytest.approx(math.sqrt(np.mean(steps**2)))


def test_pose_error_refuses_what_it_cannot_compare() -> None:
    with pytest.raises(ValueError, match="3 estimated poses against 2"):
        pose_error(np.zeros((3, 3)), np.zeros((2, 3)))
    with pytest.raises(ValueError, match="no pose with both"):
        pose_error(np.full((2, 3), math.nan), np.zeros((2, 3)))
