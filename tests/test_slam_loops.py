"""Loop closure: ambiguity (a duct's ridge) removed from a closure's information, and the
loop-closure work spread over scans (one step per scan) while a loop still closes, and the
drift bounds that keep a look-alike duct beside the robot from folding the map."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from ductd.slam import pipeline
from ductd.slam.pipeline import OdometryPrior, Slam, loop_information, well_constrained
from ductd.slam.posegraph import PoseGraph
from ductd.slam.se2 import between, compose

from .test_slam_worlds import URG_ANGLES, scan


def test_a_ridge_in_the_search_removes_that_direction_from_a_closure() -> None:
    info = np.diag([400.0, 1e5, 1e4])  # the refined match claims a little along x
    ridge = np.diag([0.3**2, 0.01**2, 0.005**2])  # but the search found a ridge along x
    kept = loop_information(info, ridge, max_search_sd_m=0.1)
    assert kept[0, 0] == pytest.approx(0.0, abs=1e-9)
    assert kept[1, 1] == pytest.approx(1e5) and kept[2, 2] == pytest.approx(1e4)
    sharp = np.diag([0.02**2, 0.02**2, 0.005**2])
    np.testing.assert_allclose(loop_information(info, sharp, 0.1), info)
    # a ridge at 45 degrees takes out that direction, not x or y alone
    c = math.sqrt(0.5)
    rot = np.array([[c, -c, 0.0], [c, c, 0.0], [0.0, 0.0, 1.0]])
    diagonal = loop_information(np.diag([1e5, 1e5, 1e4]), rot @ ridge @ rot.T, 0.1)
    along = np.array([c, c, 0.0])
    assert along @ diagonal @ along == pytest.approx(0.0, abs=1e-6)
    across = np.array([-c, c, 0.0])
    assert across @ diagonal @ across == pytest.approx(1e5)


def test_a_closure_needs_the_heading_and_one_translation() -> None:
    assert well_constrained(np.diag([1e4, 1e4, 1e4]), 0.05, 0.03)
    assert well_constrained(np.diag([0.0, 1e4, 1e4]), 0.05, 0.03)  # along a duct
    assert not well_constrained(np.diag([0.0, 0.0, 1e4]), 0.05, 0.03)  # no translation
    assert not well_constrained(np.diag([0.0, 1e4, 0.0]), 0.05, 0.03)  # no heading
    assert not well_constrained(np.diag([0.0, 100.0, 1e4]), 0.05, 0.03)  # 0.1 m: too loose


def _loop_world(width_m: float = 0.4) -> np.ndarray:
    """A 6 m x 4 m rectangular duct loop (centreline corners (0,0) (6,0) (6,4) (0,4))
    with a short dead-end spur off its west side: segments x0 y0 x1 y1."""
    h = width_m / 2.0

    def rectangle(x0: float, y0: float, x1: float, y1: float) -> list[list[float]]:
        return [[x0, y0, x1, y0], [x1, y0, x1, y1], [x1, y1, x0, y1], [x0, y1, x0, y0]]

    outer = rectangle(-h, -h, 6.0 + h, 4.0 + h)
    inner = rectangle(h, h, 6.0 - h, 4.0 - h)
    # the spur at y = 2 on the west side: the outer wall gets a gap, the spur two walls
    west = [[-h, -h, -h, 2.0 - h], [-h, 2.0 + h, -h, 4.0 + h]]
    spur = [
        [-h, 2.0 - h, -1.5, 2.0 - h],
        [-h, 2.0 + h, -1.5, 2.0 + h],
        [-1.5, 2.0 - h, -1.5, 2.0 + h],
    ]
    return np.array([s for s in outer if s[0] != -h or s[2] != -h] + west + spur + inner)


def _route(step_m: float = 0.05, turn_rad: float = 0.1) -> list[np.ndarray]:
    """Poses once around the loop and on past the start (turning in place at corners)."""
    corners = [(0.0, 0.0), (6.0, 0.0), (6.0, 4.0), (0.0, 4.0), (0.0, 0.0), (6.0, 0.0)]
    poses: list[np.ndarray] = []
    heading = 0.0
    for (x0, y0), (x1, y1) in itertools.pairwise(corners):
        target = math.atan2(y1 - y0, x1 - x0)
        while abs(math.remainder(target - heading, 2 * math.pi)) > 1e-9:
            delta = math.remainder(target - heading, 2 * math.pi)
            heading += math.copysign(min(turn_rad, abs(delta)), delta)
            poses.append(np.array([x0, y0, heading]))
        length = math.hypot(x1 - x0, y1 - y0)
        for k in range(int(length / step_m)):
            d = k * step_m
            poses.append(np.array([x0 + d * math.cos(target), y0 + d * math.sin(target), target]))
    return poses


def test_a_loop_closes_with_one_step_of_loop_work_per_scan(monkeypatch: pytest.MonkeyPatch) -> None:
    rng = np.random.default_rng(11)
    world = _loop_world()
    truth = _route()
    calls: dict[str, int] = {"verify": 0, "optimise": 0}
    per_scan: list[dict[str, int]] = []
    verify, optimise = pipeline.Slam._verify_loop, PoseGraph.optimise

    def counting_verify(self: Slam, *args: object) -> object:
        calls["verify"] += 1
        return verify(self, *args)  # type: ignore[arg-type]

    def counting_optimise(self: PoseGraph, *args: object, **kwargs: object) -> object:
        calls["optimise"] += 1
        return optimise(self, *args, **kwargs)  # type: ignore[arg-type]

    monkeypatch.setattr(pipeline.Slam, "_verify_loop", counting_verify)
    monkeypatch.setattr(PoseGraph, "optimise", counting_optimise)
    prior = OdometryPrior()
    slam = Slam(prior=prior)
    odom = truth[0].copy()
    for k, pose in enumerate(truth):
        if k:
            step = between(truth[k - 1], pose)
            # wheels overcount by 3 % and the heading drifts: odometry alone ends far off
            noisy = step * np.array([1.03, 1.0, 1.0])
            noisy[2] += 0.0005 * math.hypot(step[0], step[1]) / 0.05 + rng.normal(0, 0.0005)
            odom = compose(odom, noisy)
        prior.add_odometry(float(k), odom)
        ranges = scan(world, pose, noise_m=0.01, rng=rng)
        before = dict(calls)
        slam.process(0.1 * k, ranges, URG_ANGLES)
        per_scan.append({key: calls[key] - before[key] for key in calls})
    assert slam.stats.loops_accepted >= 1 and slam.stats.corrections >= 1
    assert max(c["verify"] for c in per_scan) == 1
    assert max(c["optimise"] for c in per_scan) == 1
    assert not any(c["verify"] and c["optimise"] for c in per_scan)
    start = truth[0]
    _, poses = slam.trajectory()
    expected = np.array([between(start, p) for p in truth])
    error = np.hypot(*(poses[:, :2] - expected[:, :2]).T)
    drift = np.hypot(*(between(start, odom)[:2] - expected[-1, :2]))
    assert drift > 0.5  # odometry alone
    assert error[-1] < 0.1 and np.percentile(error, 95) < 0.15


def test_the_drift_bounds_grow_with_travel_and_stop_at_the_search_window() -> None:
    window = pipeline.SearchWindow(half_xy_m=0.5, half_theta_rad=0.3)
    assert pipeline.loop_bounds(6.0, (0.1, 0.03), (0.05, 0.003), window) == pytest.approx(
        (0.28, 0.068)
    )
    assert pipeline.loop_bounds(40.0, (0.1, 0.03), (0.05, 0.003), window) == pytest.approx(
        (0.5, 0.17)
    )
    assert pipeline.loop_bounds(6.0, None, None, window) == (0.5, 0.3)
    assert pipeline.loop_bounds(-1.0, (0.1, 0.03), None, window) == (0.1, 0.3)


def test_a_slide_along_the_free_direction_is_no_correction() -> None:
    free_x = np.diag([0.0, 1e4, 1e4])
    guess = np.array([1.0, 2.0, 0.1])
    moved = pipeline.constrained_correction
    shift, turn = moved(guess, guess + np.array([0.4, 0.0, 0.0]), free_x)
    assert shift == pytest.approx(0.0, abs=1e-12) and turn == pytest.approx(0.0)
    shift, turn = moved(guess, guess + np.array([0.4, -0.3, -0.05]), free_x)
    assert shift == pytest.approx(0.3) and turn == pytest.approx(-0.05)
    shift, _ = moved(guess, guess + np.array([0.3, 0.4, 0.0]), np.eye(3))
    assert shift == pytest.approx(0.5)


def _twin_ducts(separation_m: float = 0.45, width_m: float = 0.25) -> np.ndarray:
    """Two look-alike parallel ducts (A along y = 0, B along y = separation_m), closed at
    x = -0.5 and joined by a cross duct at x = 10: segments x0 y0 x1 y1 (walls off the
    cell boundaries, as real walls are)."""
    h, s = width_m / 2.0, separation_m
    return np.array([0.0, 0.013, 0.0, 0.013]) + np.array(
        [
            [-0.5, -h, 10.0 + h, -h],  # A's south wall, on into the cross duct's
            [-0.5, h, 10.0 - h, h],  # A's north wall
            [-0.5, s - h, 10.0 - h, s - h],  # B's south wall
            [-0.5, s + h, 10.0 + h, s + h],  # B's north wall
            [-0.5, -h, -0.5, h],  # A's end
            [-0.5, s - h, -0.5, s + h],  # B's end
            [10.0 + h, -h, 10.0 + h, s + h],  # the cross duct's far wall
            [10.0 - h, h, 10.0 - h, s - h],  # between the ducts at the cross duct
        ]
    )


def _out_and_back(separation_m: float, step_m: float = 0.05) -> list[np.ndarray]:
    """East along A to the cross duct, over to B, west along B to its end."""
    poses = [np.array([x, 0.0, 0.0]) for x in np.arange(0.0, 10.0, step_m)]
    poses += [np.array([10.0, 0.0, h]) for h in np.arange(0.1, math.pi / 2, 0.1)]
    poses += [np.array([10.0, y, math.pi / 2]) for y in np.arange(0.0, separation_m, step_m)]
    poses += [np.array([10.0, separation_m, h]) for h in np.arange(math.pi / 2, math.pi, 0.1)]
    poses += [np.array([x, separation_m, math.pi]) for x in np.arange(10.0, 0.0, -step_m)]
    return poses


def _drive(slam: Slam, prior: OdometryPrior, world: np.ndarray, truth: list[np.ndarray]) -> None:
    rng = np.random.default_rng(5)
    for k, pose in enumerate(truth):
        prior.add_odometry(0.1 * k, pose)
        slam.process(0.1 * k, scan(world, pose, noise_m=0.005, rng=rng), URG_ANGLES)


@pytest.mark.parametrize("bounded", [False, True])
def test_a_look_alike_duct_beside_the_robot_is_not_a_loop_closure(bounded: bool) -> None:
    """Back along duct B, the keyframes of duct A are 0.45 m away and 8 m or more back
    along the way: loop candidates, whose submap is a perfect copy of B moved 0.45 m.
    Unbounded, the search takes the copy and folds B onto A; with drift bounds (0.20 m
    after 10 m), a 0.45 m correction is refused and B stays where it is."""
    world = _twin_ducts(0.45)
    truth = _out_and_back(0.45)
    drift = {"loop_drift_m": (0.1, 0.01), "loop_drift_rad": (0.05, 0.001)} if bounded else {}
    # exact odometry and no scan matching (no score reaches 1.1): only a loop closure can
    # move a pose
    config = pipeline.SlamConfig(loop_min_travel_m=8.0, min_match_score=1.1, **drift)  # type: ignore[arg-type]
    prior = OdometryPrior()
    slam = Slam(config, prior)
    _drive(slam, prior, world, truth)
    slam.finish()
    _, poses = slam.trajectory()
    error = np.hypot(*(poses[:, :2] - np.array(truth)[:, :2]).T)
    if bounded:
        assert slam.stats.loop_candidates > 0
        assert error.max() < 0.05
    else:
        assert slam.stats.loops_accepted > 0 and error.max() > 0.3
