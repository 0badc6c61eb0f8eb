"""Shortcuts of the SLAM front end give the very numbers of the general formulas: single
poses composed in Python floats as in a stack, the covariance of a fully constrained match
without the eigen-decomposition of its (empty) free space, the match score as a count,
the trace's window from per-column extremes. Exact equality, not closeness: the maps and
poses must not move."""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt
import pytest

from ductd.slam.grid import GridConfig, OccupancyGrid, trace_scan
from ductd.slam.matcher import (
    DistanceField,
    MatcherConfig,
    constrained_basis,
    covariance_from_information,
    covariance_in_basis,
)
from ductd.slam.matcher import _score as match_score
from ductd.slam.se2 import between, compose, inverse, transform_points

from .test_slam_worlds import ROOM, points, scan

FloatArray = npt.NDArray[np.float64]


def _poses(rng: np.random.Generator, n: int) -> FloatArray:
    poses = rng.normal(0.0, 5.0, (n, 3)) * 10.0 ** rng.uniform(-3.0, 1.0, (n, 1))
    poses[:8, 2] = [0.0, -0.0, math.pi, -math.pi, 2 * math.pi, 3 * math.pi, 1e-17, -1e-17]
    return poses


def test_single_poses_compose_as_a_stack_does() -> None:
    rng = np.random.default_rng(4)
    a, b = _poses(rng, 3000), _poses(rng, 3000)
    stacked = compose(a, b), inverse(a), between(a, b)
    for k in range(a.shape[0]):
        single = compose(a[k], b[k]), inverse(a[k]), between(a[k], b[k])
        for got, want in zip(single, stacked, strict=True):
            assert got.shape == (3,) and got.tobytes() == want[k].tobytes()
    assert compose(list(a[0]), tuple(b[0])).tobytes() == stacked[0][0].tobytes()


def _covariance_general(info: FloatArray, basis: FloatArray, cfg: MatcherConfig) -> FloatArray:
    """``covariance_in_basis`` with the free directions always from an eigh."""
    scale = np.array([1.0, 1.0, 1.0 / cfg.rotation_scale_m])
    unit = basis / scale[:, None]
    eigval, eigvec = np.linalg.eigh(np.eye(3) - unit @ unit.T)
    free = eigvec[:, eigval > 0.5]
    cov_u = free @ free.T * cfg.max_variance
    if unit.shape[1]:
        reduced = unit.T @ (info * scale[:, None] * scale[None, :]) @ unit
        cov_u = cov_u + unit @ covariance_from_information(reduced, cfg.max_variance) @ unit.T
    cov = cov_u * scale[:, None] * scale[None, :]
    return np.asarray(0.5 * (cov + cov.T), dtype=np.float64)


@pytest.mark.parametrize("rotation_scale_m", [1.0, 0.3])
def test_covariance_in_a_full_basis_is_the_general_formula(rotation_scale_m: float) -> None:
    cfg = MatcherConfig(rotation_scale_m=rotation_scale_m)
    unit_info = 1.0 / (cfg.sigma_m**2 * cfg.correlation)
    rng = np.random.default_rng(9)
    ranks = set()
    for _ in range(300):
        jac = rng.normal(0.0, 1.0, (int(rng.integers(1, 40)), 3)) * rng.uniform(0.0, 1.0, 3)
        info = jac.T @ jac * unit_info
        basis = constrained_basis(info, unit_info, cfg)
        ranks.add(basis.shape[1])
        got = covariance_in_basis(info, basis, cfg)
        assert got.tobytes() == _covariance_general(info, basis, cfg).tobytes()
    assert {2, 3} <= ranks  # a full basis (the shortcut) and a free direction


def test_match_score_is_the_mean_of_the_hits() -> None:
    pose = np.array([1.0, 0.3, 0.1])
    grid = OccupancyGrid()
    pts = points(scan(ROOM, pose))
    grid.insert_scan(pose[:2], transform_points(pose, pts), np.ones(len(pts), bool))
    field = DistanceField.from_window(grid.window_around(pose[:2], 4.0), MatcherConfig())
    rng = np.random.default_rng(1)
    for _ in range(20):
        moved = pose + rng.normal(0.0, [0.05, 0.05, 0.03])
        c, s = math.cos(moved[2]), math.sin(moved[2])
        world = np.column_stack(
            [
                moved[0] + c * pts[:, 0] - s * pts[:, 1],
                moved[1] + s * pts[:, 0] + c * pts[:, 1],
            ]
        )
        want = float(np.mean(field.nearest(world) <= 0.08))
        got = match_score(field, pts, moved, 0.08)
        assert type(got) is float and got == want
        assert 0.0 < got <= 1.0


def test_a_traced_scans_window_is_the_bounding_box_of_its_beams() -> None:
    rng = np.random.default_rng(6)
    for _ in range(30):
        origin = rng.uniform(-3.0, 3.0, 2)
        ends = origin + rng.normal(0.0, 2.0, (int(rng.integers(1, 300)), 2))
        ends[rng.random(len(ends)) < 0.05] = np.nan  # ignored rows
        traced = trace_scan(origin, ends, np.ones(len(ends), bool), 0.05, GridConfig())
        finite = ends[np.isfinite(ends).all(axis=1)]
        if not len(finite):
            assert traced is None
            continue
        assert traced is not None
        lo = np.floor(np.minimum(finite.min(axis=0), origin) / 0.05).astype(np.int64) - 1
        hi = np.floor(np.maximum(finite.max(axis=0), origin) / 0.05).astype(np.int64) + 2
        assert np.array_equal(traced.lo, lo)
        assert traced.passed.shape == (hi[1] - lo[1], hi[0] - lo[0])
        assert traced.ended.sum() == len(finite)
