"""The SLAM's fast paths give the very numbers of the straightforward formulas they
replace: the truncated distance field, the bilinear reads, the scan normals, the scalar
angle wrap, a scan traced once for two grids, the poses of a few graph nodes, the EKF
prior's prediction. Exact equality, not closeness: the maps and poses must not move."""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt
import pytest
from scipy import ndimage

from ductd.config import RobotConfig
from ductd.fusion.estimator import PoseEstimator
from ductd.slam.grid import GridConfig, OccupancyGrid, merge_traced, trace_scan
from ductd.slam.matcher import DistanceField, MatcherConfig, scan_normals, truncated_distance_m
from ductd.slam.pipeline import Slam, SlamConfig
from ductd.slam.posegraph import PoseGraph
from ductd.slam.prior import EstimatorPrior
from ductd.slam.se2 import compose, transform_points, wrap_angle, wrap_angle_float
from ductd.tasks.mapping import MapKeeper

from .test_slam_worlds import ROOM, URG_ANGLES, corridor, points, scan

FloatArray = npt.NDArray[np.float64]


def _scipy_field(walls: npt.NDArray[np.bool_], res: float, max_m: float) -> FloatArray:
    cells = ndimage.distance_transform_edt(~walls)
    return np.asarray(np.minimum(cells * res, max_m), dtype=np.float32)


@pytest.mark.parametrize("seed", range(6))
def test_truncated_distance_is_scipys_transform_truncated(seed: int) -> None:
    rng = np.random.default_rng(seed)
    for _ in range(40):
        shape = tuple(int(v) for v in rng.integers(1, 90, 2))
        walls = rng.random(shape) < rng.choice([0.002, 0.02, 0.2])
        res = float(rng.choice([0.01, 0.02, 0.05, 0.1]))
        max_m = float(rng.uniform(0.03, 0.6))
        got = truncated_distance_m(walls, res, max_m)
        if walls.any():
            assert np.array_equal(got, _scipy_field(walls, res, max_m))
        else:
            assert np.array_equal(got, np.full(shape, max_m, dtype=np.float32))


def test_truncated_distance_of_a_mapped_room() -> None:
    grid = OccupancyGrid()
    for pose in ([1.0, 0.3, 0.1], [4.0, 0.5, -0.2]):
        pts = transform_points(pose, points(scan(ROOM, pose)))
        grid.insert_scan(pose[:2], pts, np.ones(len(pts), bool))
    window = grid.window_around([2.0, 0.5], 7.0)
    walls = window.values > MatcherConfig().occupied_logodds
    assert walls.sum() > 100
    assert np.array_equal(truncated_distance_m(walls, 0.05, 0.3), _scipy_field(walls, 0.05, 0.3))


def _bilinear(field: DistanceField, xy: FloatArray) -> tuple[FloatArray, ...]:
    """The straightforward bilinear read: value, gradient, the mask."""
    res = field.resolution_m
    gx = (xy[:, 0] - field.origin_xy[0]) / res - 0.5
    gy = (xy[:, 1] - field.origin_xy[1]) / res - 0.5
    ix, iy = np.floor(gx), np.floor(gy)
    fx, fy = gx - ix, gy - iy
    ny, nx = field.distance_m.shape
    inside = (ix >= 0) & (iy >= 0) & (ix < nx - 1) & (iy < ny - 1)
    idx = np.where(inside, iy * nx + ix, 0).astype(np.intp)
    known = field.known.ravel()
    inside &= known[idx + np.where(fx > 0.5, 1, 0) + np.where(fy > 0.5, nx, 0)]
    flat = field.distance_m.ravel()
    v00, v10, v01, v11 = flat[idx], flat[idx + 1], flat[idx + nx], flat[idx + nx + 1]
    bottom = v00 + (v10 - v00) * fx
    top = v01 + (v11 - v01) * fx
    value = bottom + (top - bottom) * fy
    ddx = ((v10 - v00) * (1.0 - fy) + (v11 - v01) * fy) / res
    return value, ddx, (top - bottom) / res, inside


def test_field_reads_are_the_bilinear_formula() -> None:
    grid = OccupancyGrid()
    pose = np.array([1.0, 0.3, 0.1])
    pts = transform_points(pose, points(scan(ROOM, pose)))
    grid.insert_scan(pose[:2], pts, np.ones(len(pts), bool))
    field = DistanceField.from_window(grid.window_around(pose[:2], 4.0), MatcherConfig())
    rng = np.random.default_rng(5)
    xy = np.vstack([pts + rng.normal(0.0, 0.05, pts.shape), rng.uniform(-5.0, 7.0, (500, 2))])
    want = _bilinear(field, xy)
    for got, expected in zip(field.lookup(xy), want, strict=True):
        assert np.array_equal(got, expected)
    value, inside = field.values(xy)
    assert np.array_equal(value, want[0]) and np.array_equal(inside, want[3])
    assert not inside.all() and inside.any()


def _normals(pts: FloatArray, cfg: MatcherConfig) -> FloatArray:
    """The straightforward scan normals: bisection until every row has settled."""
    n = pts.shape[0]
    out = np.zeros((n, 2))
    if n < cfg.normal_min_points:
        return out
    index = np.arange(n)
    step = np.hypot(*np.diff(pts, axis=0).T)
    gap = np.minimum(np.append(step, np.inf), np.insert(step, 0, np.inf))
    radius = np.clip(cfg.normal_spacing_radius * gap, cfg.normal_radius_m, cfg.normal_max_radius_m)
    sign = np.repeat([-1, 1], n)
    base = np.tile(index, 2)
    r2 = np.tile(radius**2, 2)
    centre = pts[base]
    lo = np.zeros(2 * n, dtype=np.intp)
    hi = np.minimum(np.concatenate([index, n - 1 - index]), cfg.normal_max_neighbours)
    while np.any(lo < hi):
        mid = (lo + hi + 1) // 2
        d = pts[base + sign * mid] - centre
        inside = d[:, 0] ** 2 + d[:, 1] ** 2 <= r2
        lo = np.where(inside, mid, lo)
        hi = np.where(inside, hi, mid - 1)
    first, last = index - lo[:n], index + lo[n:] + 1
    centred = pts - pts.mean(axis=0)
    x, y = centred[:, 0], centred[:, 1]
    sums = np.zeros((n + 1, 5))
    np.cumsum(np.column_stack([x, y, x * x, y * y, x * y]), axis=0, out=sums[1:])
    window = sums[last] - sums[first]
    count = (last - first).astype(np.float64)
    mx, my = window[:, 0] / count, window[:, 1] / count
    sxx = window[:, 2] / count - mx * mx
    syy = window[:, 3] / count - my * my
    sxy = window[:, 4] / count - mx * my
    root = np.sqrt((0.5 * (sxx - syy)) ** 2 + sxy**2)
    along = 0.5 * (sxx + syy) + root
    across = np.maximum(0.5 * (sxx + syy) - root, 0.0)
    phi = 0.5 * np.arctan2(2.0 * sxy, sxx - syy)
    ok = (
        (count >= cfg.normal_min_points)
        & (along > 0.0)
        & (across <= cfg.normal_max_thickness**2 * along)
    )
    out[:, 0] = np.where(ok, -np.sin(phi), 0.0)
    out[:, 1] = np.where(ok, np.cos(phi), 0.0)
    return out


@pytest.mark.parametrize("spacing", [0.0, 3.0])
def test_scan_normals_are_the_straightforward_fit(spacing: float) -> None:
    cfg = MatcherConfig(normal_spacing_radius=spacing)
    rng = np.random.default_rng(11)
    for k in range(12):
        world = ROOM if k % 2 else corridor()
        pose = np.array([rng.uniform(0.0, 4.0), rng.uniform(-0.1, 0.1), rng.uniform(-3, 3)])
        pts = points(scan(world, pose, noise_m=0.01, rng=rng))
        pts = pts[:: 1 + k % 3]  # sparser scans too
        assert np.array_equal(scan_normals(pts, cfg), _normals(pts, cfg))
    for n in (0, 3, 5, 7):
        pts = rng.uniform(-1.0, 1.0, (n, 2))
        assert np.array_equal(scan_normals(pts, cfg), _normals(pts, cfg))


def test_scalar_wrap_is_the_array_wrap() -> None:
    rng = np.random.default_rng(2)
    angles = np.concatenate(
        [
            rng.uniform(-20.0, 20.0, 2000),
            [0.0, -0.0, math.pi, -math.pi, 2 * math.pi, -2 * math.pi, 3 * math.pi, 1e-17],
            np.nextafter(math.pi, 0.0) * np.array([1.0, -1.0]),
        ]
    )
    for a in angles:
        assert wrap_angle_float(float(a)) == float(wrap_angle(a))


def _scan_ends(pose: FloatArray, ranges: FloatArray) -> FloatArray:
    return transform_points(pose, points(ranges))


def test_a_scan_traced_in_two_parts_updates_as_at_once() -> None:
    """Returns traced once, beams without a return traced apart and merged: the same
    cells, for the SLAM's grid and for the live map's (hit share on)."""
    rng = np.random.default_rng(8)
    for config in (GridConfig(), GridConfig(hit_min_share=0.1)):
        whole, parts = OccupancyGrid(config), OccupancyGrid(config)
        for _ in range(8):
            pose = np.array([rng.uniform(-1.0, 6.0), rng.uniform(-0.5, 1.5), rng.uniform(-3, 3)])
            ends = _scan_ends(pose, scan(ROOM, pose, max_range_m=3.0))
            misses = transform_points(pose, rng.uniform(-3.0, 3.0, (40, 2)))
            hits = np.concatenate([np.ones(len(ends), bool), np.zeros(len(misses), bool)])
            whole.insert_scan(pose[:2], np.vstack([ends, misses]), hits)
            a = trace_scan(pose[:2], ends, np.ones(len(ends), bool), 0.05, config)
            b = trace_scan(pose[:2], misses, np.zeros(len(misses), bool), 0.05, config)
            assert a is not None and b is not None
            parts.insert_traced(merge_traced(a, b))
        for got, want in zip(parts.tile_arrays(), whole.tile_arrays(), strict=True):
            assert np.array_equal(got, want)


def test_the_live_map_takes_the_slams_traced_returns() -> None:
    """``MapKeeper.add_scan`` with the returns ``Slam.process`` traced gives the map it
    gives tracing every beam itself (a corridor: beams with no return clear 3 m)."""
    slam = Slam(SlamConfig())
    shared, alone = MapKeeper(slam), MapKeeper(slam)
    laser = np.array([0.1, 0.0, 0.0])
    rng = np.random.default_rng(4)
    traced = 0
    for k in range(30):
        odom = np.array([0.05 * k, 0.0, 0.0])
        ranges = scan(corridor(), compose(odom, laser), noise_m=0.01, rng=rng)
        outcome = slam.process(0.1 * k, ranges, URG_ANGLES, laser)
        returns = slam.returns_traced_at(outcome.pose)
        traced += returns is not None
        shared.add_scan(outcome.pose, ranges, URG_ANGLES, laser, returns=returns)
        alone.add_scan(outcome.pose, ranges, URG_ANGLES, laser)
    assert traced == 30
    assert slam.returns_traced_at(np.array([9.0, 9.0, 0.0])) is None
    for got, want in zip(shared.grid.tile_arrays(), alone.grid.tile_arrays(), strict=True):
        assert np.array_equal(got, want)


def test_poses_of_some_nodes_are_those_rows_of_all_poses() -> None:
    graph = PoseGraph()
    rng = np.random.default_rng(0)
    for _ in range(50):
        graph.add_node(rng.normal(size=3))
    for nodes in ([3], [49, 0, 3, 3, 7], list(range(50)), list(rng.integers(0, 50, 600))):
        index = np.array(nodes)
        assert np.array_equal(graph.poses_of(index), graph.poses[index])


def test_the_estimator_prior_predicts_the_estimators_map_pose() -> None:
    """``EstimatorPrior.predict`` reads the EKF directly: the pose and covariance of
    ``estimator.poses.map``."""
    robot = RobotConfig()
    estimator = PoseEstimator(robot.fusion, robot.drive)
    prior = EstimatorPrior(estimator)
    rng = np.random.default_rng(6)
    for _ in range(5):
        root = rng.normal(0.0, 0.1, (3, 3))
        estimator.ekf.reset_pose(rng.normal(0.0, 3.0, 3), root @ root.T + np.eye(3) * 1e-4)
        pose, cov = prior.predict(0.0)
        want = estimator.poses.map
        assert np.array_equal(pose, [want.x_m, want.y_m, want.yaw_rad])
        assert np.array_equal(cov, want.covariance)
        assert cov.flags.writeable
