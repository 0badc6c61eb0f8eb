"""The SLAM front and back end: predict, match, map, keyframes, loop closure.

For each scan:

1. the ``MotionPrior`` predicts the robot pose at the scan's timestamp, with covariance
   (``OdometryPrior`` here: the last corrected pose moved by the odometry since; the
   fusion EKF implements the same protocol);
2. the scan is matched against the *local map* (a distance field of the local occupancy
   grid around the robot, refreshed every few scans) seeded by the prediction; a good
   match is handed back to the prior (``correct``), which returns the fused pose;
3. the scan is inserted into the local grid at that pose;
4. every ``keyframe_distance_m`` / ``keyframe_angle_rad`` of motion the scan becomes a
   keyframe: a pose-graph node with an odometry edge from the previous keyframe;
5. at a keyframe, keyframes within ``loop_radius_m`` of it but more than
   ``loop_min_travel_m`` back along the trajectory are loop candidates; each is checked
   by a correlative search plus a refinement against a map built from the candidate's
   neighbouring keyframes, and accepted with a high score when it pins the heading and
   at least one translation (``loop_min_rank``). Its information is the refinement's
   (zero along a direction the scan leaves free) minus every translation along which
   the search's response spreads wider than ``loop_max_search_sd_m`` (the ridge of a
   featureless duct): a closure along a duct constrains only across it and the heading,
   so a wrong position along it cannot fold the map. With ``loop_drift_m`` /
   ``loop_drift_rad`` set, a closure may correct the pose only by as much as odometry and
   scan matching can have drifted over the travel from the candidate (``loop_bounds``;
   the shortest way through the pose graph, so closures since shorten it):
   the search looks no farther, and a larger constrained correction is refused. In a
   network of look-alike ducts a metre apart, a short loop's candidate may lie in the
   next duct, where the best match is a copy of the robot's own duct moved across.
   Accepted closures trigger an optimisation (of a copy of the graph), pruning of
   closures the optimised graph disagrees with, and, when the keyframes near the robot
   moved, a rebuild of the local grid from the corrected keyframes; then the correction
   is applied (keyframes added meanwhile follow the newest optimised one rigidly) and
   the prior reset.

The loop-closure work is done in steps, ``loop_steps_per_scan`` per scan (one in the
daemon: a scan never waits for more than one of them; all at once in offline replays):
a candidate's submap, its search, the optimisation, ``loop_rebuild_keyframes_per_scan``
keyframes of the local grid's rebuild.

The local grid forgets tiles far from the robot (``local_keep_m``), so its size and the
matching cost stay bounded; the full map is built from all keyframes at their corrected
poses on demand (``build_map``). Every scan's pose is stored relative to its keyframe,
so the whole trajectory follows the corrections (``trajectory``).

``export_state`` / ``restore_state`` carry the keyframes, the pose graph, the trajectory
and the local grid over a restart of the daemon (``ductd/slam/statefile.py`` saves them),
so a restarted ``Slam`` maps on in the same frame and closes loops against the old part.
"""

from __future__ import annotations

import collections
import math
from dataclasses import dataclass, field, replace
from typing import Protocol

import numpy as np
import numpy.typing as npt

from .grid import GridConfig, OccupancyGrid, TracedScan, trace_scan
from .matcher import (
    DistanceField,
    MatcherConfig,
    SearchWindow,
    correlative_search,
    match_scan,
)
from .posegraph import LOOP, Edge, PoseGraph
from .se2 import between, compose, inverse, rotate_covariance, transform_points, wrap_angle

FloatArray = npt.NDArray[np.float64]


class MotionPrior(Protocol):
    """Where the robot is expected to be when a scan is taken (the EKF plugs in here)."""

    def predict(self, stamp_s: float) -> tuple[FloatArray, FloatArray]:
        """Predicted map-frame pose (3,) and its covariance (3, 3) at ``stamp_s``."""
        ...

    def correct(
        self, stamp_s: float, pose: FloatArray, covariance: FloatArray
    ) -> tuple[FloatArray, FloatArray]:
        """Fuse a scan-match pose with its covariance; returns the corrected pose and cov."""
        ...

    def reset(self, stamp_s: float, pose: FloatArray, covariance: FloatArray) -> None:
        """Jump to a pose (after a loop closure moved the map under the robot)."""
        ...


@dataclass(frozen=True, slots=True)
class OdometryNoise:
    """Odometry error growth: standard deviations per metre / radian moved."""

    trans_per_m: float = 0.10
    trans_per_rad: float = 0.01
    rot_per_rad: float = 0.20
    rot_per_m: float = 0.05
    floor_m: float = 1e-3
    floor_rad: float = 5e-4


class OdometryPrior:
    """The motion prior from wheel odometry alone: last corrected pose ⊕ odometry since."""

    def __init__(self, noise: OdometryNoise | None = None) -> None:
        self.noise = noise or OdometryNoise()
        self._odom: FloatArray | None = None  # latest odometry pose
        self._odom_at_fix: FloatArray | None = None
        self._fix = np.zeros(3)
        self._fix_cov = np.zeros((3, 3))

    def add_odometry(self, stamp_s: float, odom_pose: npt.ArrayLike) -> None:
        del stamp_s  # the latest reading is used; logs give one per scan
        self._odom = np.asarray(odom_pose, dtype=np.float64).reshape(3).copy()
        if self._odom_at_fix is None:
            self._odom_at_fix = self._odom.copy()

    def predict(self, stamp_s: float) -> tuple[FloatArray, FloatArray]:
        del stamp_s
        if self._odom is None or self._odom_at_fix is None:
            return self._fix.copy(), self._fix_cov + np.diag([1e-6, 1e-6, 1e-8])
        delta = between(self._odom_at_fix, self._odom)
        pose = compose(self._fix, delta)
        return pose, self._fix_cov + self._delta_covariance(delta, self._fix[2])

    def _delta_covariance(self, delta: FloatArray, heading_rad: float) -> FloatArray:
        n = self.noise
        dist = math.hypot(delta[0], delta[1])
        turn = abs(float(delta[2]))
        sd_t = n.floor_m + n.trans_per_m * dist + n.trans_per_rad * turn
        sd_r = n.floor_rad + n.rot_per_rad * turn + n.rot_per_m * dist
        local = np.diag([sd_t**2, sd_t**2, sd_r**2])
        return rotate_covariance(local, heading_rad)

    def correct(
        self, stamp_s: float, pose: FloatArray, covariance: FloatArray
    ) -> tuple[FloatArray, FloatArray]:
        predicted, predicted_cov = self.predict(stamp_s)
        fused, fused_cov = fuse_poses(predicted, predicted_cov, pose, covariance)
        self.reset(stamp_s, fused, fused_cov)
        return fused, fused_cov

    def reset(self, stamp_s: float, pose: FloatArray, covariance: FloatArray) -> None:
        del stamp_s
        self._fix = np.asarray(pose, dtype=np.float64).copy()
        self._fix_cov = np.asarray(covariance, dtype=np.float64).copy()
        self._odom_at_fix = None if self._odom is None else self._odom.copy()


def fuse_poses(
    a: FloatArray, cov_a: FloatArray, b: FloatArray, cov_b: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """Information-weighted mean of two pose estimates (angles about ``a``)."""
    info_a = np.linalg.inv(cov_a + np.eye(3) * 1e-12)
    info_b = np.linalg.inv(cov_b + np.eye(3) * 1e-12)
    cov = np.linalg.inv(info_a + info_b)
    diff = b - a
    diff[2] = float(wrap_angle(diff[2]))
    pose = a + cov @ (info_b @ diff)
    pose[2] = float(wrap_angle(pose[2]))
    return pose, 0.5 * (cov + cov.T)


@dataclass(frozen=True, slots=True)
class SlamConfig:
    grid: GridConfig = field(default_factory=GridConfig)
    matcher: MatcherConfig = field(default_factory=MatcherConfig)
    min_range_m: float = 0.05
    max_range_m: float = 5.6  # beams beyond are left out of matching and mapping
    min_points: int = 20
    min_match_score: float = 0.25  # below: the scan is mapped at the predicted pose
    field_refresh_scans: int = 4
    field_refresh_m: float = 0.5
    field_margin_m: float = 1.0
    local_keep_m: float = 12.0  # local grid tiles farther than this are dropped
    keyframe_distance_m: float = 0.25
    keyframe_angle_rad: float = 0.25
    odometry_edge_sd_m: tuple[float, float] = (0.01, 0.05)  # sd = a + b * distance
    odometry_edge_sd_rad: tuple[float, float] = (0.005, 0.05)  # sd = a + b * |turn|
    loop_radius_m: float = 3.0
    loop_min_travel_m: float = 8.0
    loop_candidates: int = 2
    loop_every_keyframes: int = 2
    loop_submap_keyframes: int = 12  # either side of the candidate
    loop_submap_stride: int = 2  # every this many of them go into its submap
    loop_search: SearchWindow = field(default_factory=SearchWindow)
    loop_min_score: float = 0.55
    loop_max_sd_m: float = 0.05
    loop_max_sd_rad: float = 0.03
    loop_max_search_sd_m: float = 0.10  # wider spread of the search's scores: ambiguous
    # 2: a closure may leave one translation free (along a featureless duct: it then
    # constrains across it and the heading); 3: only closures constrained every way
    loop_min_rank: int = 2
    # the drift a closure may correct, a + b * (travel since the candidate, m): None = the
    # whole loop_search window, whatever the travel
    loop_drift_m: tuple[float, float] | None = None
    loop_drift_rad: tuple[float, float] | None = None
    loop_prune_chi2: float = 30.0
    loop_information_scale: float = 1.0
    # bounded work per scan: the loop-closure steps (verify one candidate, optimise, part
    # of the local grid's rebuild) run one per scan, so a scan never waits for them all
    loop_steps_per_scan: int = 1  # offline replays take them all at once
    loop_rebuild_keyframes_per_scan: int = 12
    # a correction moving the keyframes near the robot less than this (m, a turn counted
    # at loop_shift_lever_m) is applied without rebuilding the local grid
    loop_shift_rebuild_m: float = 0.02
    loop_shift_lever_m: float = 3.0
    # In the full map each keyframe counts as this many observations: it stands for the
    # scans taken between it and the next (at 0.1 m/s and 0.25 m spacing, ~25), and one
    # keyframe's view must be enough to call a cell free (4 x -0.40 < logit(0.196)).
    map_keyframe_weight: float = 4.0


#: The drift bounds' travel between two keyframes (``PoseGraph.travel_m``): a loop edge
#: counts as this much travel (its own error), a turn this much per radian.
LOOP_EDGE_TRAVEL_M = 1.0
TURN_TRAVEL_M_PER_RAD = 0.1


@dataclass(frozen=True, slots=True)
class Keyframe:
    node: int
    stamp_s: float
    points_xy: npt.NDArray[np.float32]  # robot frame
    laser_pose: FloatArray
    travel_m: float  # distance travelled when it was taken


@dataclass(frozen=True, slots=True)
class ScanOutcome:
    pose: FloatArray
    covariance: FloatArray
    matched: bool
    score: float
    keyframe: bool
    loop_closed: bool  # a loop-closure correction was applied with this scan
    map_shift_m: float = 0.0  # how far it moved the keyframes at most (lever as configured)


@dataclass
class SlamStats:
    scans: int = 0
    matched: int = 0
    keyframes: int = 0
    loop_candidates: int = 0
    loops_accepted: int = 0
    loops_pruned: int = 0
    corrections: int = 0  # optimised graphs applied
    local_rebuilds: int = 0


@dataclass(frozen=True)
class SlamExport:
    """What a ``Slam`` needs to carry on after a restart (``Slam.export_state``,
    ``Slam.restore_state``; saved by ``ductd/slam/statefile.py``).

    Taken on the mapping task's thread, so it is cheap: the keyframes, edges and per-scan
    rows are immutable once made and are shared, not copied (the lists are shallow
    copies); the local grid and the node poses are copies. In-flight loop-closure work
    (queued candidates, a correction waiting for its local grid) is not part of it: the
    loop edges already accepted are, and ``loop_edges_pending`` says an optimisation was
    still due, so a restored ``Slam`` optimises again at its next loop step.
    """

    keyframes: list[Keyframe]
    node_poses: FloatArray  # (n, 3), node k = keyframe k
    edges: list[Edge]
    scan_stamps: list[float]
    scan_keyframe: list[int]
    scan_relative: list[FloatArray]  # (3,) each: the scan's pose in its keyframe's frame
    local: OccupancyGrid
    travel_m: float
    last_pose: FloatArray | None
    loop_edges_pending: bool


@dataclass
class _PendingCorrection:
    """An optimised graph waiting for its local grid, rebuilt a few keyframes per scan."""

    poses: FloatArray  # (n, 3) optimised poses of the first n nodes
    grid: OccupancyGrid
    todo: list[int]  # keyframes still to insert


class Slam:
    def __init__(self, config: SlamConfig | None = None, prior: MotionPrior | None = None) -> None:
        self.config = config or SlamConfig()
        self.prior: MotionPrior = prior if prior is not None else OdometryPrior()
        self.local = OccupancyGrid(self.config.grid)
        self.graph = PoseGraph()
        self.keyframes: list[Keyframe] = []
        self.stats = SlamStats()
        self._stamps: list[float] = []
        self._scan_keyframe: list[int] = []
        self._scan_relative: list[FloatArray] = []
        self._field: DistanceField | None = None
        self._field_centre = np.zeros(2)
        self._scans_since_field = 0
        self._travel_m = 0.0
        self._last_pose: FloatArray | None = None
        self._loop_queue: collections.deque[tuple[int, int]] = collections.deque()
        # searched next: candidate, current, the submap's field, the search window
        self._loop_submap: tuple[int, int, DistanceField, SearchWindow] | None = None
        self._loop_edges_added = False
        self._pending: _PendingCorrection | None = None
        # the pose and the traced returns of the last scan mapped by ``process``
        self._last_trace: tuple[FloatArray, TracedScan | None] | None = None

    # -- per scan ----------------------------------------------------------------------

    def process(
        self,
        stamp_s: float,
        ranges_m: FloatArray,
        angles_rad: FloatArray,
        laser_pose: npt.ArrayLike = (0.0, 0.0, 0.0),
    ) -> ScanOutcome:
        """One scan (laser-frame ranges, NaN = no return); odometry already given to the prior."""
        cfg = self.config
        laser = np.asarray(laser_pose, dtype=np.float64)
        points = scan_points(ranges_m, angles_rad, laser, cfg.min_range_m, cfg.max_range_m)
        predicted, predicted_cov = self.prior.predict(stamp_s)
        pose, cov, matched, score = predicted, predicted_cov, False, 0.0
        if self.keyframes and points.shape[0] >= cfg.min_points:
            local_field = self._local_field(predicted)
            if local_field.wall_count:
                result = match_scan(local_field, points, predicted, predicted_cov, cfg.matcher)
                score = result.score
                if score >= cfg.min_match_score:
                    pose, cov = self.prior.correct(stamp_s, result.pose, result.covariance)
                    matched = True
        traced = trace_scan(
            compose(pose, laser)[:2],
            transform_points(pose, points),
            np.ones(points.shape[0], dtype=bool),
            cfg.grid.resolution_m,
            cfg.grid,
        )
        if traced is not None:
            self.local.insert_traced(traced)
        self._last_trace = (pose.copy(), traced)
        self._scans_since_field += 1
        if self._last_pose is not None:
            self._travel_m += math.hypot(*(pose[:2] - self._last_pose[:2]))
        self._last_pose = pose.copy()
        relative = self._relative_to_keyframe(pose)
        is_keyframe = self._wants_keyframe(relative)
        if is_keyframe:
            self._add_keyframe(stamp_s, pose, points, laser)
        else:
            assert relative is not None
            self._record_scan(stamp_s, len(self.keyframes) - 1, relative)
        shift = self._loop_work(is_keyframe)
        loop_closed = shift is not None
        if loop_closed:
            pose = self._pose_of_scan(len(self._stamps) - 1)
            self.prior.reset(stamp_s, pose, cov)
            self._last_pose = pose.copy()
        self.stats.scans += 1
        self.stats.matched += int(matched)
        return ScanOutcome(
            pose, cov, matched, score, is_keyframe, loop_closed, 0.0 if shift is None else shift
        )

    def returns_traced_at(self, pose: FloatArray) -> TracedScan | None:
        """The returns of the last scan ``process`` mapped, traced through the cells
        (``grid.trace_scan``), if it mapped them at exactly ``pose``: a live map of the
        same cells (``MapKeeper.add_scan``) takes them as they are. ``None`` otherwise
        (no scan yet, another pose, no returns)."""
        if self._last_trace is None or not np.array_equal(self._last_trace[0], pose):
            return None
        return self._last_trace[1]

    def add_unmatched(
        self,
        pose: FloatArray,
        ranges_m: FloatArray,
        angles_rad: FloatArray,
        laser_pose: npt.ArrayLike = (0.0, 0.0, 0.0),
    ) -> None:
        """A scan not matched (a caller's motion gate skipped it), into the local grid at
        ``pose`` (the prior's prediction): the walls the next matches see are built from
        as many scans as without the gate, and the matching field is refreshed after as
        many scans (``field_refresh_scans``, matched or not): it never lags what the robot
        has seen. Not a keyframe, not in the trajectory."""
        cfg = self.config
        laser = np.asarray(laser_pose, dtype=np.float64)
        points = scan_points(ranges_m, angles_rad, laser, cfg.min_range_m, cfg.max_range_m)
        if points.shape[0]:
            self._insert(self.local, np.asarray(pose, dtype=np.float64), points, laser)
        self._scans_since_field += 1

    @property
    def loop_work_pending(self) -> bool:
        """Whether loop-closure work is queued for the next scans (a candidate to verify,
        an optimisation, a local grid's rebuild): a caller that skips scans should not."""
        return bool(
            self._pending is not None
            or self._loop_queue
            or self._loop_submap is not None
            or self._loop_edges_added
        )

    def _local_field(self, around: FloatArray) -> DistanceField:
        cfg = self.config
        moved = float(np.hypot(*(around[:2] - self._field_centre)))
        if (
            self._field is None
            or self._scans_since_field >= cfg.field_refresh_scans
            or moved > cfg.field_refresh_m
        ):
            half = cfg.max_range_m + cfg.field_refresh_m + cfg.field_margin_m
            window = self.local.window_around(around[:2], half)
            self._field = DistanceField.from_window(window, cfg.matcher)
            self._field_centre = around[:2].copy()
            self._scans_since_field = 0
        return self._field

    def _insert(
        self,
        grid: OccupancyGrid,
        pose: FloatArray,
        points: FloatArray,
        laser: FloatArray,
        weight: float = 1.0,
    ) -> None:
        origin = compose(pose, laser)[:2]
        ends = transform_points(pose, points)
        grid.insert_scan(origin, ends, np.ones(ends.shape[0], dtype=bool), weight)

    # -- keyframes and trajectory ------------------------------------------------------

    def _relative_to_keyframe(self, pose: FloatArray) -> FloatArray | None:
        """``pose`` in the frame of the newest keyframe (``None`` before the first)."""
        if not self.keyframes:
            return None
        return between(self.graph.pose(len(self.keyframes) - 1), pose)

    def _wants_keyframe(self, rel: FloatArray | None) -> bool:
        """Whether a scan at ``rel`` from the newest keyframe (``_relative_to_keyframe``)
        is far enough from it to become one."""
        if rel is None:
            return True
        return bool(
            math.hypot(rel[0], rel[1]) >= self.config.keyframe_distance_m
            or abs(rel[2]) >= self.config.keyframe_angle_rad
        )

    def _add_keyframe(
        self, stamp_s: float, pose: FloatArray, points: FloatArray, laser: FloatArray
    ) -> None:
        node = self.graph.add_node(pose)
        if node > 0:
            z = between(self.graph.pose(node - 1), pose)
            self.graph.add_edge(node - 1, node, z, self._odometry_information(z))
        self.keyframes.append(
            Keyframe(node, stamp_s, points.astype(np.float32), laser.copy(), self._travel_m)
        )
        self.stats.keyframes += 1
        self._record_scan(stamp_s, node, np.zeros(3))
        self._drop_far_tiles(pose)

    def _odometry_information(self, z: FloatArray) -> FloatArray:
        a_m, b_m = self.config.odometry_edge_sd_m
        a_r, b_r = self.config.odometry_edge_sd_rad
        sd_m = a_m + b_m * math.hypot(z[0], z[1])
        sd_r = a_r + b_r * abs(float(z[2]))
        return np.diag([1.0 / sd_m**2, 1.0 / sd_m**2, 1.0 / sd_r**2])

    def _record_scan(self, stamp_s: float, keyframe: int, relative: FloatArray) -> None:
        self._stamps.append(stamp_s)
        self._scan_keyframe.append(keyframe)
        self._scan_relative.append(relative)

    def _pose_of_scan(self, index: int) -> FloatArray:
        return compose(self.graph.pose(self._scan_keyframe[index]), self._scan_relative[index])

    def trajectory(self) -> tuple[FloatArray, FloatArray]:
        """Timestamps (n,) and corrected poses (n, 3) of every processed scan."""
        if not self._stamps:
            return np.zeros(0), np.zeros((0, 3))
        poses = compose(
            self.graph.poses[np.array(self._scan_keyframe)], np.array(self._scan_relative)
        )
        return np.array(self._stamps), poses

    def _drop_far_tiles(self, pose: FloatArray) -> None:
        self.local.drop_tiles_beyond(pose[:2], self.config.local_keep_m)

    # -- loop closure ------------------------------------------------------------------

    def _loop_work(self, is_keyframe: bool) -> float | None:
        """Up to ``loop_steps_per_scan`` steps of loop-closure work (``_loop_step``);
        the largest map shift of the corrections applied, ``None`` without any."""
        shift: float | None = None
        queue_new = is_keyframe
        for _ in range(self.config.loop_steps_per_scan):
            worked, moved = self._loop_step(queue_new)
            queue_new = False
            if moved is not None:
                shift = moved if shift is None else max(shift, moved)
            if not worked:
                break
        return shift

    def _loop_step(self, queue_new: bool) -> tuple[bool, float | None]:
        """One step of loop-closure work: whether there was any, and the map shift when
        a correction was applied.

        In order of priority: a pending correction's local grid gets the next keyframes
        (applied once complete); a queued candidate is verified; verified closures are
        optimised; with ``queue_new`` at every ``loop_every_keyframes``-th keyframe, new
        candidates are queued and the first verified.
        """
        cfg = self.config
        if self._pending is not None:
            return True, self._continue_rebuild()
        if self._loop_queue or self._loop_submap is not None:
            self._verify_next()
            return True, None
        if self._loop_edges_added:
            self._loop_edges_added = False
            return True, self._optimise()
        current = len(self.keyframes) - 1
        if queue_new and current % cfg.loop_every_keyframes == 0:
            self._loop_queue.extend((c, current) for c in self._loop_candidates(current))
            if self._loop_queue:
                self._verify_next()
                return True, None
        return False, None

    def _verify_next(self) -> None:
        """The next half of a candidate's verification: its submap, or its search."""
        if self._loop_submap is not None:
            candidate, current, local_field, window = self._loop_submap
            self._loop_submap = None
            edge = self._verify_loop(candidate, current, local_field, window)
            if edge is not None:
                z, info = edge
                self.graph.add_edge(candidate, current, z, info, LOOP)
                self.stats.loops_accepted += 1
                self._loop_edges_added = True
            return
        candidate, current = self._loop_queue.popleft()
        self.stats.loop_candidates += 1
        window = self._loop_window(candidate, current)
        submap_field = self._loop_field(candidate, current, window.half_xy_m)
        if submap_field is not None:
            self._loop_submap = (candidate, current, submap_field, window)

    def _optimise(self) -> float | None:
        """Optimise a copy of the graph; apply it now if it hardly moves the keyframes
        near the robot, else once their local grid is rebuilt (``_continue_rebuild``)."""
        cfg = self.config
        trial = self.graph.copy()
        trial.optimise()
        removed = trial.prune_loops(cfg.loop_prune_chi2)
        self.stats.loops_pruned += len(removed)
        self.graph.remove_edges(removed)
        poses = trial.poses
        moved = pose_shift(self.graph.poses[: len(poses)], poses, cfg.loop_shift_lever_m)
        near = np.hypot(*(poses[:, :2] - poses[-1, :2]).T) <= cfg.local_keep_m
        if float(moved[near].max()) < cfg.loop_shift_rebuild_m:
            return self._apply(poses, None)
        todo = [int(k) for k in np.flatnonzero(near)]
        self._pending = _PendingCorrection(poses, OccupancyGrid(cfg.grid), todo)
        return None

    def _continue_rebuild(self) -> float | None:
        pending = self._pending
        assert pending is not None
        chunk = pending.todo[: self.config.loop_rebuild_keyframes_per_scan]
        del pending.todo[: len(chunk)]
        for k in chunk:
            kf = self.keyframes[k]
            self._insert(
                pending.grid, pending.poses[k], kf.points_xy.astype(np.float64), kf.laser_pose
            )
        if pending.todo:
            return None
        self._pending = None
        return self._apply(pending.poses, pending.grid)

    def _apply(self, poses: FloatArray, local: OccupancyGrid | None) -> float:
        """The optimised poses of the first n nodes; the nodes added since follow the
        newest of those rigidly. ``local``: the local grid rebuilt at ``poses`` (the
        keyframes added since are inserted here). Returns the largest shift."""
        old = self.graph.poses
        n = poses.shape[0]
        correction = compose(poses[n - 1], inverse(old[n - 1]))  # old frame -> new frame
        later = compose(correction, old[n:]) if old.shape[0] > n else np.zeros((0, 3))
        new = np.vstack([poses, later])
        self.graph.set_poses(new)
        if local is not None:
            for k in range(n, len(self.keyframes)):
                kf = self.keyframes[k]
                self._insert(local, new[k], kf.points_xy.astype(np.float64), kf.laser_pose)
            self.local = local
            self._field = None
            self.stats.local_rebuilds += 1
        self.stats.corrections += 1
        return float(pose_shift(old, new, self.config.loop_shift_lever_m).max())

    def _loop_candidates(self, current: int) -> list[int]:
        cfg = self.config
        if current < 2:
            return []
        poses = self.graph.poses
        travel = np.array([kf.travel_m for kf in self.keyframes])
        dist = np.hypot(*(poses[:current, :2] - poses[current, :2]).T)
        far_along = travel[current] - travel[:current] >= cfg.loop_min_travel_m
        near = np.flatnonzero(far_along & (dist <= cfg.loop_radius_m))
        if near.size == 0:
            return []
        order = near[np.argsort(dist[near])]
        chosen: list[int] = []
        for node in order:  # spread the candidates apart along the trajectory
            if all(abs(travel[node] - travel[c]) > 2.0 for c in chosen):
                chosen.append(int(node))
            if len(chosen) >= cfg.loop_candidates:
                break
        return chosen

    def _loop_field(self, candidate: int, current: int, reach_m: float) -> DistanceField | None:
        """The distance field of a submap of the keyframes around ``candidate`` (those
        at least half ``loop_min_travel_m`` of travel before ``current``), covering the
        scan of ``current`` moved up to ``reach_m``."""
        cfg = self.config
        travel_now = self.keyframes[current].travel_m
        lo = max(0, candidate - cfg.loop_submap_keyframes)
        hi = min(current, candidate + cfg.loop_submap_keyframes + 1)
        members = [
            k
            for k in range(lo, hi, cfg.loop_submap_stride)
            if travel_now - self.keyframes[k].travel_m >= 0.5 * cfg.loop_min_travel_m
        ]
        if not members:
            return None
        submap = OccupancyGrid(cfg.grid)
        for k in members:
            kf = self.keyframes[k]
            self._insert(submap, self.graph.pose(k), kf.points_xy.astype(np.float64), kf.laser_pose)
        guess = self.graph.pose(current)
        half = cfg.max_range_m + reach_m + cfg.field_margin_m
        local_field = DistanceField.from_window(submap.window_around(guess[:2], half), cfg.matcher)
        return local_field if local_field.wall_count else None

    def _loop_window(self, candidate: int, current: int) -> SearchWindow:
        """The loop search window for ``candidate -> current``: ``loop_search`` narrowed
        to the drift bounds over the travel between them (``loop_bounds``)."""
        cfg = self.config
        travel_m = 0.0
        if cfg.loop_drift_m is not None or cfg.loop_drift_rad is not None:
            travel_m = self.graph.travel_m(
                candidate, current, LOOP_EDGE_TRAVEL_M, TURN_TRAVEL_M_PER_RAD
            )
        half_xy_m, half_theta_rad = loop_bounds(
            travel_m, cfg.loop_drift_m, cfg.loop_drift_rad, cfg.loop_search
        )
        return replace(cfg.loop_search, half_xy_m=half_xy_m, half_theta_rad=half_theta_rad)

    def _verify_loop(
        self, candidate: int, current: int, local_field: DistanceField, window: SearchWindow
    ) -> tuple[FloatArray, FloatArray] | None:
        """The loop edge ``candidate -> current`` from a search of ``current``'s scan in
        ``local_field`` (``_loop_field``) over ``window`` (``_loop_window``), or ``None``
        when the match does not hold."""
        cfg = self.config
        guess = self.graph.pose(current)
        points = self.keyframes[current].points_xy.astype(np.float64)
        found = correlative_search(local_field, points, guess, window)
        refined = match_scan(local_field, points, found.pose, np.diag([1.0, 1.0, 0.3]), cfg.matcher)
        if (
            refined.score < cfg.loop_min_score
            or np.hypot(*(refined.pose[:2] - found.pose[:2])) > 2.0 * cfg.grid.resolution_m * 4
        ):
            return None
        info = loop_information(refined.information, found.covariance, cfg.loop_max_search_sd_m)
        if not well_constrained(info, cfg.loop_max_sd_m, cfg.loop_max_sd_rad, cfg.loop_min_rank):
            return None
        shift_m, turn_rad = constrained_correction(guess, refined.pose, info)
        if shift_m > window.half_xy_m or abs(turn_rad) > window.half_theta_rad:
            return None  # more than the drift since the candidate: another place alike
        z = between(self.graph.pose(candidate), refined.pose)
        # the edge's error is expressed in the frame of the measured pose
        info = rotate_covariance(info, -float(refined.pose[2])) * cfg.loop_information_scale
        return z, 0.5 * (info + info.T)

    # -- saving and restoring (a restart carries on in the same map frame) -------------

    def export_state(self) -> SlamExport:
        """A consistent copy of what ``restore_state`` needs (see ``SlamExport``)."""
        pending = self._pending is not None or self._loop_edges_added
        return SlamExport(
            keyframes=list(self.keyframes),
            node_poses=self.graph.poses,
            edges=list(self.graph.edges),
            scan_stamps=list(self._stamps),
            scan_keyframe=list(self._scan_keyframe),
            scan_relative=list(self._scan_relative),
            local=self.local.copy(),
            travel_m=self._travel_m,
            last_pose=None if self._last_pose is None else self._last_pose.copy(),
            loop_edges_pending=pending,
        )

    @property
    def scan_count(self) -> int:
        """Scans in the trajectory so far."""
        return len(self._stamps)

    def poses_since(self, first: int) -> FloatArray:
        """Corrected poses (m, 3) of the scans ``first ..`` (the end of the trajectory)."""
        first = max(first, 0)
        if first >= len(self._stamps):
            return np.zeros((0, 3))
        nodes = np.array(self._scan_keyframe[first:])
        return compose(self.graph.poses_of(nodes), np.array(self._scan_relative[first:]))

    def restore_state(self, state: SlamExport) -> None:
        """Carry on from ``state`` (a fresh ``Slam`` only): keyframes, pose graph, the
        trajectory, the local grid. Checks that the pieces fit together."""
        if self.keyframes or self._stamps:
            raise ValueError("restore_state needs a Slam that has not processed any scan")
        n = len(state.keyframes)
        poses = np.asarray(state.node_poses, dtype=np.float64).reshape(-1, 3)
        if poses.shape[0] != n or any(kf.node != k for k, kf in enumerate(state.keyframes)):
            raise ValueError(f"{poses.shape[0]} node poses for {n} keyframes (node k = keyframe k)")
        m = len(state.scan_stamps)
        if not (len(state.scan_keyframe) == len(state.scan_relative) == m):
            raise ValueError("scan stamps, keyframes and relative poses differ in length")
        if m and not all(0 <= k < n for k in state.scan_keyframe):
            raise ValueError("a scan refers to a keyframe that does not exist")
        graph = PoseGraph()
        for pose in poses:
            graph.add_node(pose)
        for edge in state.edges:
            graph.add_edge(edge.i, edge.j, edge.measurement, edge.information, edge.kind)
        self.graph = graph
        self.keyframes = list(state.keyframes)
        self._stamps = [float(t) for t in state.scan_stamps]
        self._scan_keyframe = [int(k) for k in state.scan_keyframe]
        self._scan_relative = [
            np.asarray(r, dtype=np.float64).reshape(3) for r in state.scan_relative
        ]
        self.local = state.local.copy()
        self._field = None
        self._scans_since_field = 0
        self._travel_m = float(state.travel_m)
        self._last_pose = None if state.last_pose is None else np.array(state.last_pose, float)
        self._loop_edges_added = bool(state.loop_edges_pending)
        self.stats.keyframes = n

    # -- the map -----------------------------------------------------------------------

    def finish(self) -> None:
        """The loop-closure work still queued, then a last optimisation (no-op without
        loop closures)."""
        while self._loop_queue or self._loop_submap is not None:
            self._verify_next()
        if self._pending is not None:
            self.graph.set_poses(self._pending.poses)
            self._pending = None
        if any(e.kind == LOOP for e in self.graph.edges):
            self.graph.optimise()
            removed = self.graph.prune_loops(self.config.loop_prune_chi2)
            self.stats.loops_pruned += len(removed)

    def build_map(self, grid_config: GridConfig | None = None) -> OccupancyGrid:
        """All keyframes inserted at their corrected poses into a new grid."""
        grid = OccupancyGrid(grid_config or self.config.grid)
        poses = self.graph.poses
        weight = self.config.map_keyframe_weight
        for kf in self.keyframes:
            points = kf.points_xy.astype(np.float64)
            self._insert(grid, poses[kf.node], points, kf.laser_pose, weight)
        return grid


def pose_shift(before: FloatArray, after: FloatArray, lever_m: float) -> FloatArray:
    """How far each pose moved (n,): translation plus the turn at ``lever_m``."""
    turn = np.abs(wrap_angle(after[:, 2] - before[:, 2]))
    return np.asarray(np.hypot(*(after[:, :2] - before[:, :2]).T) + lever_m * turn)


def loop_information(
    match_information: FloatArray, search_covariance: FloatArray, max_search_sd_m: float
) -> FloatArray:
    """A loop closure's information (3, 3, map frame): the refined match's, minus every
    translation along which the correlative search's scores spread wider than
    ``max_search_sd_m`` (a ridge of equally good poses along a duct: Olson 2009's
    covariance of the response), so an ambiguous direction carries no information."""
    eigval, eigvec = np.linalg.eigh(0.5 * (search_covariance[:2, :2] + search_covariance[:2, :2].T))
    info = match_information.copy()
    for k in np.flatnonzero(eigval > max_search_sd_m**2):
        direction = np.array([eigvec[0, k], eigvec[1, k], 0.0])
        projector = np.eye(3) - np.outer(direction, direction)
        info = projector @ info @ projector
    return np.asarray(0.5 * (info + info.T), dtype=np.float64)


def loop_bounds(
    travel_m: float,
    drift_m: tuple[float, float] | None,
    drift_rad: tuple[float, float] | None,
    search: SearchWindow,
) -> tuple[float, float]:
    """The largest translation (m) and turn (rad) a loop closure may correct after
    ``travel_m`` of travel: ``a + b * travel`` for each ``(a, b)`` drift bound, capped by
    the search window (a bound of ``None``: the window's)."""
    travel_m = max(travel_m, 0.0)
    half_xy = search.half_xy_m if drift_m is None else drift_m[0] + drift_m[1] * travel_m
    half_theta = (
        search.half_theta_rad if drift_rad is None else drift_rad[0] + drift_rad[1] * travel_m
    )
    return min(half_xy, search.half_xy_m), min(half_theta, search.half_theta_rad)


def constrained_correction(
    guess: FloatArray, measured: FloatArray, information: FloatArray
) -> tuple[float, float]:
    """How far a loop closure moves the pose ``guess`` to ``measured`` (both map frame)
    along the translations ``information`` (3, 3, map frame) constrains (m), and its turn
    (rad). Along a featureless duct the closure leaves the position free, so a slide along
    it is no correction at all."""
    shift = np.asarray(measured[:2], dtype=np.float64) - guess[:2]
    eigval, eigvec = np.linalg.eigh(0.5 * (information[:2, :2] + information[:2, :2].T))
    keep = eigval > 1e-9 * max(float(eigval.max()), 1e-300)
    shift_m = float(np.linalg.norm(eigvec[:, keep].T @ shift)) if keep.any() else 0.0
    return shift_m, float(wrap_angle(float(measured[2]) - float(guess[2])))


def well_constrained(
    information: FloatArray, max_sd_m: float, max_sd_rad: float, min_rank: int = 2
) -> bool:
    """True when ``information`` pins the heading and at least one translation (and has
    at least ``min_rank`` constrained directions): its pseudo-inverse's heading sd and the
    sd of its best translation within bounds (a closure along a featureless duct
    constrains only across it and the heading)."""
    eigval, eigvec = np.linalg.eigh(0.5 * (information + information.T))
    keep = eigval > 1e-9 * max(float(eigval.max()), 1e-300)
    if keep.sum() < max(2, min_rank):
        return False
    cov = (eigvec[:, keep] / eigval[keep]) @ eigvec[:, keep].T
    translation = np.linalg.eigvalsh(cov[:2, :2])
    constrained = translation[translation > 1e-12]
    return bool(
        constrained.size > 0
        and math.sqrt(float(constrained.min())) <= max_sd_m
        and math.sqrt(max(float(cov[2, 2]), 0.0)) <= max_sd_rad
    )


def scan_points(
    ranges_m: FloatArray,
    angles_rad: FloatArray,
    laser_pose: FloatArray,
    min_range_m: float,
    max_range_m: float,
) -> FloatArray:
    """End points (k, 2) in the robot frame of the beams with a usable return."""
    r = np.asarray(ranges_m, dtype=np.float64)
    with np.errstate(invalid="ignore"):
        ok = np.isfinite(r) & (r >= min_range_m) & (r <= max_range_m)
    a = np.asarray(angles_rad, dtype=np.float64)[ok] + laser_pose[2]
    r = r[ok]
    out = np.empty((r.shape[0], 2))
    out[:, 0] = laser_pose[0] + r * np.cos(a)
    out[:, 1] = laser_pose[1] + r * np.sin(a)
    return out
