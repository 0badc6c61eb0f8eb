"""Pose graph: a synthetic loop with drift closes; a wrong closure is pruned."""

from __future__ import annotations

import numpy as np
import pytest

from ductd.slam.posegraph import LOOP, PoseGraph
from ductd.slam.se2 import between, compose, wrap_angle


def _square_loop(n_side: int = 10, step_m: float = 0.5) -> np.ndarray:
    poses = [np.zeros(3)]
    for k in range(4 * n_side):
        turn = np.pi / 2 if (k + 1) % n_side == 0 else 0.0
        poses.append(compose(poses[-1], [step_m, 0.0, turn]))
    return np.array(poses)


def _drifting_graph(truth: np.ndarray, seed: int = 0) -> PoseGraph:
    rng = np.random.default_rng(seed)
    info = np.diag([1 / 0.01**2, 1 / 0.01**2, 1 / 0.005**2])
    graph = PoseGraph()
    estimate = truth[0].copy()
    graph.add_node(estimate)
    for k in range(len(truth) - 1):
        z = between(truth[k], truth[k + 1]) + rng.normal(0, [0.01, 0.01, 0.005])
        z[2] += 0.01  # a gyro-like heading drift
        estimate = compose(estimate, z)
        graph.add_node(estimate)
        graph.add_edge(k, k + 1, z, info)
    return graph


def test_loop_closure_removes_the_drift() -> None:
    truth = _square_loop()
    graph = _drifting_graph(truth)
    end_error_before = np.hypot(*(graph.poses[-1, :2] - truth[-1, :2]))
    assert end_error_before > 0.5
    graph.add_edge(0, len(truth) - 1, between(truth[0], truth[-1]), np.eye(3) * 1e5, LOOP)
    result = graph.optimise()
    assert result.chi2_after < 0.01 * result.chi2_before
    errors = np.hypot(*(graph.poses[:, :2] - truth[:, :2]).T)
    assert errors.max() < 0.15
    assert np.hypot(*(graph.poses[-1, :2] - truth[-1, :2])) < 0.02
    assert abs(wrap_angle(graph.poses[-1, 2] - truth[-1, 2])) < 0.01
    assert np.allclose(graph.poses[0], truth[0])  # the anchor stays


def test_a_wrong_loop_closure_is_pruned() -> None:
    truth = _square_loop()
    graph = _drifting_graph(truth, seed=1)
    n = len(truth) - 1
    graph.add_edge(0, n, between(truth[0], truth[n]), np.eye(3) * 1e4, LOOP)
    bad = between(truth[5], truth[25]) + np.array([1.5, -1.0, 0.8])
    graph.add_edge(5, 25, bad, np.eye(3) * 1e4, LOOP)
    graph.optimise()
    removed = graph.prune_loops(max_chi2=30.0)
    assert [(e.i, e.j) for e in removed] == [(5, 25)]
    assert np.hypot(*(graph.poses[-1, :2] - truth[-1, :2])) < 0.05


def test_optimise_without_loops_keeps_the_odometry_chain() -> None:
    truth = _square_loop(n_side=3)
    graph = _drifting_graph(truth)
    before = graph.poses
    graph.optimise()
    assert np.allclose(graph.poses, before, atol=1e-6)


def test_travel_between_nodes_takes_the_shortest_way_through_closures() -> None:
    graph = PoseGraph()
    info = np.eye(3)
    for k in range(10):
        graph.add_node([float(k), 0.0, 0.0])
        if k:
            graph.add_edge(k - 1, k, [1.0, 0.0, 0.5 if k == 3 else 0.0], info)
    assert graph.travel_m(0, 9, 1.0, 0.1) == pytest.approx(9.05)  # along the chain
    graph.add_edge(0, 9, [9.0, 0.0, 0.0], info, LOOP)
    assert graph.travel_m(0, 9, 1.0, 0.1) == pytest.approx(1.0)  # the closure
    assert graph.travel_m(9, 0, 1.0, 0.1) == pytest.approx(1.0)  # either way
    assert graph.travel_m(1, 8, 1.0, 0.1) == pytest.approx(3.0)  # 1 -> 0 -> 9 -> 8
    assert graph.travel_m(2, 6, 1.0, 0.1) == pytest.approx(4.05)  # the chain is shorter
    assert graph.travel_m(4, 4, 1.0, 0.1) == 0.0
    along_a_duct = np.diag([0.0, 1.0, 1.0])  # leaves x free: no shortcut
    graph.add_edge(2, 6, [4.0, 0.0, 0.0], along_a_duct, LOOP)
    assert graph.travel_m(2, 6, 1.0, 0.1) == pytest.approx(4.05)
