"""A pose graph over keyframes, optimised with sparse Gauss-Newton / Levenberg-Marquardt.

Each edge ``(i, j, z, Omega)`` says "node ``j`` seen from node ``i`` is at ``z``" with
information ``Omega``. Its error is ``e = t2v(Z^-1 (X_i^-1 X_j))``; writing ``R_i`` for
node i's rotation, ``t_ij = t_j - t_i`` and ``R_z`` for the measurement's rotation:

    e_xy = R_z^T (R_i^T t_ij - z_xy)        e_theta = theta_j - theta_i - z_theta
    de/dx_i = [[-R_z^T R_i^T, R_z^T dR_i^T/dtheta t_ij], [0, 0, -1]]
    de/dx_j = [[ R_z^T R_i^T, 0], [0, 0, 1]]

All edges are linearised at once (arrays of 3x3 blocks), the normal equations are built
as a ``scipy.sparse`` matrix from those blocks, node 0 is held fixed, and each step is
solved with ``scipy.sparse.linalg.spsolve``. A loop closure that survived its scan-match
check but disagrees with the optimised graph (its chi2 far above the 3-dof quantile) is
removed by ``prune_loops`` and the graph optimised again, so one wrong closure cannot fold
the map. (A robust kernel from the start would also mute the true closures of a long
drift, whose initial error is large.)
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
import numpy.typing as npt
from scipy import sparse
from scipy.sparse import csgraph
from scipy.sparse import linalg as sparse_linalg

from .se2 import between, wrap_angle

FloatArray = npt.NDArray[np.float64]

ODOMETRY = "odometry"
LOOP = "loop"


@dataclass(frozen=True, slots=True)
class Edge:
    i: int
    j: int
    measurement: FloatArray  # (3,) pose of j in the frame of i
    information: FloatArray  # (3, 3)
    kind: str = ODOMETRY


def _pins_translation(information: FloatArray) -> bool:
    """Whether an edge's information (3, 3) constrains both translations."""
    eigval = np.linalg.eigvalsh(0.5 * (information[:2, :2] + information[:2, :2].T))
    return bool(eigval[0] > 1e-9 * max(float(eigval[1]), 1e-300))


class _EdgeArrays(NamedTuple):
    i: npt.NDArray[np.intp]
    j: npt.NDArray[np.intp]
    measurement: FloatArray  # (m, 3)
    information: FloatArray  # (m, 3, 3)
    loop: npt.NDArray[np.bool_]


@dataclass(frozen=True, slots=True)
class OptimiseResult:
    iterations: int
    chi2_before: float
    chi2_after: float


@dataclass
class PoseGraph:
    loop_cauchy_scale: float | None = None  # optional Cauchy kernel on loop edges (chi)
    _poses: list[FloatArray] = field(default_factory=list)
    edges: list[Edge] = field(default_factory=list)

    @property
    def node_count(self) -> int:
        return len(self._poses)

    @property
    def poses(self) -> FloatArray:
        """All node poses (n, 3)."""
        return np.array(self._poses, dtype=np.float64).reshape(-1, 3)

    def pose(self, node: int) -> FloatArray:
        return self._poses[node].copy()

    def poses_of(self, nodes: npt.ArrayLike) -> FloatArray:
        """The poses (m, 3) of ``nodes`` (m,): ``poses[nodes]``, gathering only those
        nodes (a few recent keyframes, not the whole graph)."""
        distinct, where = np.unique(np.asarray(nodes, dtype=np.intp), return_inverse=True)
        rows = np.array([self._poses[k] for k in distinct], dtype=np.float64).reshape(-1, 3)
        return rows[where.reshape(-1)]

    def copy(self) -> PoseGraph:
        """A graph with copies of the poses and the same (immutable) edges."""
        return PoseGraph(self.loop_cauchy_scale, [p.copy() for p in self._poses], list(self.edges))

    def set_poses(self, poses: npt.ArrayLike) -> None:
        """Replace the poses of the first ``len(poses)`` nodes (n, 3)."""
        rows = np.asarray(poses, dtype=np.float64).reshape(-1, 3)
        if rows.shape[0] > len(self._poses):
            raise ValueError(f"{rows.shape[0]} poses for a graph of {len(self._poses)} nodes")
        for k, row in enumerate(rows):
            self._poses[k] = row.copy()

    def remove_edges(self, edges: list[Edge]) -> None:
        """Drop these edges (the same objects, e.g. pruned from a ``copy``)."""
        gone = {id(e) for e in edges}
        self.edges = [e for e in self.edges if id(e) not in gone]

    def add_node(self, pose: npt.ArrayLike) -> int:
        self._poses.append(np.asarray(pose, dtype=np.float64).reshape(3).copy())
        return len(self._poses) - 1

    def add_edge(
        self,
        i: int,
        j: int,
        measurement: npt.ArrayLike,
        information: npt.ArrayLike,
        kind: str = ODOMETRY,
    ) -> Edge:
        n = len(self._poses)
        if not (0 <= i < n and 0 <= j < n and i != j):
            raise ValueError(f"edge {i}->{j} needs two distinct existing nodes (have {n})")
        info = np.asarray(information, dtype=np.float64).reshape(3, 3)
        edge = Edge(i, j, np.asarray(measurement, dtype=np.float64).reshape(3), info, kind)
        self.edges.append(edge)
        return edge

    def travel_m(
        self, source: int, target: int, loop_travel_m: float, turn_travel_m_per_rad: float
    ) -> float:
        """The shortest way from node ``source`` to node ``target`` through the graph,
        in metres of travel: an odometry edge counts its translation plus
        ``turn_travel_m_per_rad`` per radian of turn, a loop edge that pins both
        translations ``loop_travel_m``. What odometry could have drifted between two
        nodes grows with this, not with the travel along the trajectory: a closure since
        ties them closer. A closure along a featureless duct leaves the position along it
        free, so it is no shortcut (the drift along the duct keeps growing)."""
        if source == target:
            return 0.0
        shortest: dict[tuple[int, int], float] = {}  # one edge per pair: the shortest
        for e in self.edges:
            if e.kind == LOOP and not _pins_translation(e.information):
                continue
            weight = (
                loop_travel_m
                if e.kind == LOOP
                else math.hypot(e.measurement[0], e.measurement[1])
                + turn_travel_m_per_rad * abs(float(e.measurement[2]))
            )
            key = (min(e.i, e.j), max(e.i, e.j))
            shortest[key] = min(weight, shortest.get(key, math.inf))
        n = len(self._poses)
        pairs = np.array(list(shortest), dtype=np.intp).reshape(-1, 2)
        # a zero weight would read as no edge: every edge costs at least a micrometre
        weights = np.maximum(np.fromiter(shortest.values(), dtype=np.float64), 1e-6)
        graph = sparse.csr_matrix((weights, (pairs[:, 0], pairs[:, 1])), shape=(n, n))
        distances = csgraph.dijkstra(graph, directed=False, indices=source)
        return float(distances[target])

    def chi2(self) -> float:
        if not self.edges:
            return 0.0
        errors, info, _, _, _loop = self._edge_arrays(self.poses)
        return float(_chi2_terms(errors, info).sum())

    def optimise(self, max_iterations: int = 20, tolerance: float = 1e-6) -> OptimiseResult:
        """Levenberg-Marquardt on all nodes but node 0; updates the node poses."""
        if not self.edges or len(self._poses) < 2:
            return OptimiseResult(0, 0.0, 0.0)
        poses = self.poses
        static = self._static_arrays()
        chi2_start = self._robust_chi2(poses, static)
        current = chi2_start
        damping = 1e-4
        iterations = 0
        for iterations in range(1, max_iterations + 1):  # noqa: B007
            step = self._solve_step(poses, damping, static)
            candidate = poses + step
            candidate[:, 2] = wrap_angle(candidate[:, 2])
            trial = self._robust_chi2(candidate, static)
            if trial <= current:
                poses, improvement, current = candidate, current - trial, trial
                damping = max(damping / 10.0, 1e-9)
                if improvement <= tolerance * max(current, 1.0):
                    break
            else:
                damping *= 10.0
                if damping > 1e6:
                    break
        self._poses = [p.copy() for p in poses]
        return OptimiseResult(iterations, chi2_start, current)

    def edge_chi2(self) -> FloatArray:
        """Each edge's chi2 at the current poses (m,)."""
        if not self.edges:
            return np.zeros(0)
        errors, info, _, _, _ = self._edge_arrays(self.poses)
        return _chi2_terms(errors, info)

    def prune_loops(self, max_chi2: float) -> list[Edge]:
        """Remove the loop edges whose chi2 exceeds ``max_chi2`` (worst first, one at a
        time with re-optimisation, since one bad edge raises its neighbours' errors)."""
        removed: list[Edge] = []
        while True:
            chi2 = self.edge_chi2()
            loops = [k for k, e in enumerate(self.edges) if e.kind == LOOP]
            if not loops:
                return removed
            worst = max(loops, key=lambda k: chi2[k])
            if chi2[worst] <= max_chi2:
                return removed
            removed.append(self.edges.pop(worst))
            self.optimise()

    # -- internals ---------------------------------------------------------------------

    def _static_arrays(self) -> _EdgeArrays:
        """The edges as arrays (the part that does not depend on the poses)."""
        return _EdgeArrays(
            np.array([e.i for e in self.edges], dtype=np.intp),
            np.array([e.j for e in self.edges], dtype=np.intp),
            np.array([e.measurement for e in self.edges]).reshape(-1, 3),
            np.array([e.information for e in self.edges]).reshape(-1, 3, 3),
            np.array([e.kind == LOOP for e in self.edges], dtype=np.bool_),
        )

    def _edge_arrays(
        self, poses: FloatArray, static: _EdgeArrays | None = None
    ) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, npt.NDArray[np.bool_]]:
        """Errors (m, 3), information (m, 3, 3), Jacobians A, B (m, 3, 3), loop mask."""
        ii, jj, z, info, loop = static if static is not None else self._static_arrays()
        xi, xj = poses[ii], poses[jj]
        ci, si = np.cos(xi[:, 2]), np.sin(xi[:, 2])
        cz, sz = np.cos(z[:, 2]), np.sin(z[:, 2])
        dx = xj[:, 0] - xi[:, 0]
        dy = xj[:, 1] - xi[:, 1]
        # R_i^T t_ij and its derivative by theta_i
        lx, ly = ci * dx + si * dy, -si * dx + ci * dy
        dlx, dly = -si * dx + ci * dy, -ci * dx - si * dy
        ex, ey = lx - z[:, 0], ly - z[:, 1]
        errors = np.column_stack(
            [cz * ex + sz * ey, -sz * ex + cz * ey, wrap_angle(xj[:, 2] - xi[:, 2] - z[:, 2])]
        )
        m = len(self.edges)
        # R_z^T R_i^T = rotation by -(theta_z + theta_i)
        c, s = np.cos(z[:, 2] + xi[:, 2]), np.sin(z[:, 2] + xi[:, 2])
        a = np.zeros((m, 3, 3))
        b = np.zeros((m, 3, 3))
        b[:, 0, 0], b[:, 0, 1], b[:, 1, 0], b[:, 1, 1], b[:, 2, 2] = c, s, -s, c, 1.0
        a[:, :2, :2] = -b[:, :2, :2]
        a[:, 0, 2] = cz * dlx + sz * dly
        a[:, 1, 2] = -sz * dlx + cz * dly
        a[:, 2, 2] = -1.0
        return errors, info, a, b, loop

    def _robust_weights(
        self, errors: FloatArray, info: FloatArray, loop: npt.NDArray[np.bool_]
    ) -> FloatArray:
        chi2 = _chi2_terms(errors, info)
        weights = np.ones_like(chi2)
        if self.loop_cauchy_scale is None:
            return weights
        scale2 = self.loop_cauchy_scale**2
        weights[loop] = 1.0 / (1.0 + chi2[loop] / scale2)
        return weights

    def _robust_chi2(self, poses: FloatArray, static: _EdgeArrays | None = None) -> float:
        errors, info, _, _, loop = self._edge_arrays(poses, static)
        chi2 = _chi2_terms(errors, info)
        if self.loop_cauchy_scale is None:
            return float(chi2.sum())
        scale2 = self.loop_cauchy_scale**2
        robust = np.where(loop, scale2 * np.log1p(chi2 / scale2), chi2)
        return float(robust.sum())

    def _solve_step(
        self, poses: FloatArray, damping: float, static: _EdgeArrays | None = None
    ) -> FloatArray:
        static = static if static is not None else self._static_arrays()
        errors, info, a, b, loop = self._edge_arrays(poses, static)
        info = info * self._robust_weights(errors, info, loop)[:, None, None]
        ii, jj = static.i, static.j
        at, bt = a.transpose(0, 2, 1), b.transpose(0, 2, 1)
        blocks = {
            "ii": at @ info @ a,
            "ij": at @ info @ b,
            "ji": bt @ info @ a,
            "jj": bt @ info @ b,
        }
        rows_of = {"ii": (ii, ii), "ij": (ii, jj), "ji": (jj, ii), "jj": (jj, jj)}
        n = poses.shape[0]
        rows, cols, vals = [], [], []
        r3, c3 = np.meshgrid(np.arange(3), np.arange(3), indexing="ij")
        for key, block in blocks.items():
            bi, bj = rows_of[key]
            rows.append((3 * bi[:, None, None] + r3).ravel())
            cols.append((3 * bj[:, None, None] + c3).ravel())
            vals.append(block.ravel())
        gi = (at @ (info @ errors[:, :, None]))[:, :, 0]
        gj = (bt @ (info @ errors[:, :, None]))[:, :, 0]
        gradient = np.zeros(3 * n)
        np.add.at(gradient, (3 * ii[:, None] + np.arange(3)).ravel(), gi.ravel())
        np.add.at(gradient, (3 * jj[:, None] + np.arange(3)).ravel(), gj.ravel())
        hessian = sparse.coo_matrix(
            (np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(3 * n,) * 2
        ).tocsc()
        diag = hessian.diagonal()
        hessian = hessian + sparse.diags(damping * (diag + 1e-9))
        free = slice(3, 3 * n)  # node 0 is the anchor
        step = np.zeros(3 * n)
        step[free] = sparse_linalg.spsolve(hessian[free, free].tocsc(), -gradient[free])
        return step.reshape(n, 3)


def _chi2_terms(errors: FloatArray, info: FloatArray) -> FloatArray:
    return np.asarray(np.einsum("mi,mij,mj->m", errors, info, errors), dtype=np.float64)


def relative_pose(graph: PoseGraph, i: int, j: int) -> FloatArray:
    """Current estimate of node ``j`` in the frame of node ``i``."""
    return between(graph.pose(i), graph.pose(j))
