"""Scan matcher: recovers known offsets; covariance large along a featureless corridor,
even with range noise; the correlative search's covariance shows a corridor's ridge."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import ndimage

from ductd.slam.grid import OccupancyGrid
from ductd.slam.matcher import (
    DistanceField,
    MatcherConfig,
    SearchWindow,
    correlative_search,
    dilate_cross,
    match_scan,
    scan_normals,
)
from ductd.slam.se2 import transform_points

from .test_slam_worlds import ROOM, corridor, points, scan


def _field(segments: np.ndarray, pose: np.ndarray) -> DistanceField:
    grid = OccupancyGrid()
    for _ in range(3):
        pts = transform_points(pose, points(scan(segments, pose)))
        grid.insert_scan(pose[:2], pts, np.ones(len(pts), bool))
    return DistanceField.from_window(grid.window_around(pose[:2], 7.0), MatcherConfig())


@pytest.mark.parametrize(
    "offset", [(0.08, -0.06, 0.05), (-0.10, 0.05, -0.06), (0.0, 0.12, 0.0), (0.05, 0.0, 0.08)]
)
def test_match_recovers_a_known_offset(offset: tuple[float, float, float]) -> None:
    mapped_at = np.array([1.0, 0.3, 0.1])
    field = _field(ROOM, mapped_at)
    truth = mapped_at + np.array([0.3, -0.1, 0.05])
    rng = np.random.default_rng(3)
    pts = points(scan(ROOM, truth, noise_m=0.01, rng=rng))
    result = match_scan(field, pts, truth + np.array(offset), np.diag([0.1, 0.1, 0.1]))
    assert np.hypot(*(result.pose[:2] - truth[:2])) < 0.035  # 0.7 cell at 5 cm
    assert abs(result.pose[2] - truth[2]) < 0.01
    assert result.score > 0.8
    assert np.all(np.linalg.eigvalsh(result.covariance) > 0)
    assert np.sqrt(result.covariance[0, 0]) < 0.05


def test_covariance_is_large_along_a_straight_corridor_and_small_across() -> None:
    pose = np.array([0.0, 0.0, 0.0])
    field = _field(corridor(), pose)
    truth = np.array([0.2, 0.0, 0.0])
    prior = truth + np.array([0.1, 0.05, 0.03])
    result = match_scan(field, points(scan(corridor(), truth)), prior, np.diag([0.04, 0.04, 0.01]))
    eigval, eigvec = np.linalg.eigh(result.covariance[:2, :2])
    along = eigvec[:, np.argmax(eigval)]
    assert abs(along[0]) > 0.99  # the unconstrained direction is the corridor's axis
    assert np.sqrt(eigval.max()) > 1.0  # the scan says nothing along it
    assert np.sqrt(eigval.min()) < 0.02
    assert np.sqrt(result.covariance[2, 2]) < 0.02
    # across and heading are corrected (to the rasterised walls: within half a cell);
    # along the axis the prior is kept
    assert abs(result.pose[1] - truth[1]) < 0.025
    assert abs(result.pose[2] - truth[2]) < 0.02
    assert abs(result.pose[0] - prior[0]) < 0.05


def test_covariance_rotates_with_the_corridor() -> None:
    angle = np.pi / 4
    c, s = np.cos(angle), np.sin(angle)
    segs = corridor()
    rotated = np.column_stack(
        [
            c * segs[:, 0] - s * segs[:, 1],
            s * segs[:, 0] + c * segs[:, 1],
            c * segs[:, 2] - s * segs[:, 3],
            s * segs[:, 2] + c * segs[:, 3],
        ]
    )
    pose = np.array([0.0, 0.0, angle])
    field = _field(rotated, pose)
    result = match_scan(field, points(scan(rotated, pose)), pose, np.diag([0.04, 0.04, 0.01]))
    eigval, eigvec = np.linalg.eigh(result.covariance[:2, :2])
    axis = eigvec[:, np.argmax(eigval)]
    assert abs(abs(axis @ np.array([c, s])) - 1.0) < 1e-3
    assert np.sqrt(eigval.min()) < 0.02 and np.sqrt(eigval.max()) > 1.0


def test_correlative_search_finds_a_large_offset() -> None:
    mapped_at = np.array([1.0, 0.3, 0.1])
    field = _field(ROOM, mapped_at)
    truth = mapped_at + np.array([0.2, 0.1, -0.05])
    pts = points(scan(ROOM, truth))
    seed = truth + np.array([0.35, -0.3, 0.2])
    found = correlative_search(field, pts, seed, SearchWindow(half_xy_m=0.6, half_theta_rad=0.3))
    assert np.hypot(*(found.pose[:2] - truth[:2])) < 0.08
    assert abs(found.pose[2] - truth[2]) < 0.03
    refined = match_scan(field, pts, found.pose, np.diag([1.0, 1.0, 1.0]))
    assert np.hypot(*(refined.pose[:2] - truth[:2])) < 0.02


def test_empty_field_keeps_the_prior() -> None:
    grid = OccupancyGrid()
    field = DistanceField.from_window(grid.window_around([0.0, 0.0], 3.0), MatcherConfig())
    assert field.wall_count == 0
    prior = np.array([0.1, 0.2, 0.3])
    pts = np.array([[1.0, 0.0], [0.0, 1.0]])
    result = match_scan(field, pts, prior, np.eye(3) * 0.01)
    assert np.allclose(result.pose, prior)
    assert result.score == 0.0


def _noisy_field(
    segments: np.ndarray, poses: list[np.ndarray], rng: np.random.Generator
) -> DistanceField:
    grid = OccupancyGrid()
    for pose in poses:
        pts = transform_points(pose, points(scan(segments, pose, noise_m=0.01, rng=rng)))
        grid.insert_scan(pose[:2], pts, np.ones(len(pts), bool))
    return DistanceField.from_window(grid.window_around(poses[-1][:2], 7.0), MatcherConfig())


def test_range_noise_invents_no_information_along_a_corridor() -> None:
    """1 cm of range noise on beams a few millimetres apart (the walls next to the laser)
    must not turn into an along-axis constraint: the axis stays free, the pose along it
    stays the prior's, and across it the walls still constrain."""
    rng = np.random.default_rng(5)
    segs = corridor(width_m=0.30)
    field = _noisy_field(segs, [np.array([x, 0.0, 0.0]) for x in (0.0, 0.1, 0.2)], rng)
    truth = np.array([0.25, 0.01, 0.01])
    prior = truth + np.array([0.07, 0.03, 0.02])
    for _ in range(5):
        pts = points(scan(segs, truth, noise_m=0.01, rng=rng))
        result = match_scan(field, pts, prior, np.diag([0.04, 0.04, 0.01]))
        eigval, eigvec = np.linalg.eigh(result.covariance[:2, :2])
        free = np.append(eigvec[:, np.argmax(eigval)], 0.0)
        assert abs(free[0]) > 0.99
        assert np.sqrt(eigval.max()) > 10.0
        info = result.information
        assert abs(free @ info @ free) < 1e-9 * info[1, 1]  # none at all along the free axis
        # along x only what the heading error tilts over from across (0.02 rad at most)
        assert info[0, 0] < 0.02**2 * info[1, 1]
        moved = result.pose - prior
        assert abs(moved[:2] @ free[:2]) < 1e-9  # not moved along it either
        assert abs(moved[0]) < 1e-3
        assert abs(result.pose[1] - truth[1]) < 0.025
        assert abs(result.pose[2] - truth[2]) < 0.02


def test_scan_normals_of_noisy_walls() -> None:
    rng = np.random.default_rng(2)
    pts = points(scan(corridor(width_m=0.30), np.zeros(3), noise_m=0.01, rng=rng))
    normals = scan_normals(pts, MatcherConfig())
    has = np.any(normals != 0.0, axis=1)
    assert has.mean() > 0.4  # the far, sparse points at grazing incidence have none
    # the walls are parallel to x: every normal is (0, +-1)
    tilt = np.abs(normals[has, 0])
    assert np.median(tilt) < 0.02 and np.percentile(tilt, 90) < 0.06


def test_an_unmapped_end_wall_does_not_pin_the_pose_along_the_duct() -> None:
    """The map was made facing +x (the end wall behind the start never seen); a scan
    facing -x sees that end wall. Placed near the end of the mapped walls, its points
    land on mapped free space or the walls' ends, not on a wall facing them: no
    along-axis information (that would be a false loop closure)."""
    end = np.array([[-0.35, -0.15, -0.35, 0.15]])
    segs = np.vstack([corridor(width_m=0.30, centre_y_m=0.0), end])
    segs[:2, 0] = -0.35  # the side walls start at the end wall
    rng = np.random.default_rng(9)
    field = _noisy_field(segs, [np.array([x, 0.0, 0.0]) for x in (0.0, 0.5, 1.0, 1.5)], rng)
    truth = np.array([2.5, 0.0, np.pi])
    pts = points(scan(segs, truth, noise_m=0.01, rng=rng))
    for shift in (0.0, 0.15, 0.3):
        seed = truth + np.array([shift, 0.0, 0.0])
        result = match_scan(field, pts, seed, np.diag([1.0, 1.0, 0.3]))
        assert np.sqrt(result.covariance[0, 0]) > 10.0
        assert abs(result.pose[0] - seed[0]) < 1e-3


def test_search_covariance_spreads_along_a_corridor_only() -> None:
    rng = np.random.default_rng(4)
    segs = corridor(width_m=0.30)
    field = _noisy_field(segs, [np.array([x, 0.0, 0.0]) for x in (-0.5, 0.0, 0.5)], rng)
    pose = np.array([0.1, 0.0, 0.0])
    found = correlative_search(field, points(scan(segs, pose, noise_m=0.01, rng=rng)), pose)
    eigval, eigvec = np.linalg.eigh(found.covariance[:2, :2])
    assert abs(eigvec[0, np.argmax(eigval)]) > 0.95
    assert np.sqrt(eigval.max()) > 0.15  # a ridge along the axis: ambiguous
    assert np.sqrt(eigval.min()) < 0.03
    room = _noisy_field(ROOM, [np.array([1.0, 0.3, 0.1])], rng)
    truth = np.array([1.1, 0.35, 0.12])
    found = correlative_search(room, points(scan(ROOM, truth, noise_m=0.01, rng=rng)), truth)
    assert np.sqrt(np.linalg.eigvalsh(found.covariance[:2, :2]).max()) < 0.05


@pytest.mark.parametrize("shape", [(285, 285), (1, 6), (6, 1), (2, 2), (40, 7)])
def test_the_known_mask_dilation_is_scipys(shape: tuple[int, int]) -> None:
    rng = np.random.default_rng(sum(shape))
    for density in (0.02, 0.3):
        mask = rng.random(shape) < density
        assert np.array_equal(dilate_cross(mask), ndimage.binary_dilation(mask))
