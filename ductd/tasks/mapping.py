"""The mapping task: laser scans through SLAM, the map out on the bus and into files.

Each scan runs ``Slam.process`` inline with an ``EstimatorPrior`` over the fusion task's
own ``PoseEstimator``, so every accepted scan match corrects the fused pose the daemon
publishes. The scan path is bounded: the front end takes a few milliseconds, and the
loop-closure work is done one step per scan (one candidate verified, one optimisation,
part of a local grid's rebuild, see ``Slam``). The whole map is kept up to date
incrementally (``MapKeeper``: each keyframe inserted as it is made, a rebuild spread
over scans after a correction that moved it), published on ``map`` every
``publish_period_s`` of daemon time and served on a queryable. With an output folder,
snapshots are written every ``snapshot_period_s`` of daemon time by a worker thread from
a copy of the map (atomic files: a crash leaves the previous complete snapshot), and the
final map, trajectory and ``poses.txt`` when the task ends (the daemon stopping cancels
it). The time each scan takes is counted: ``slam_scan_max_us``, ``slam_scan_p95_us``
(over the last ``TIMING_WINDOW`` scans, refreshed every ``P95_EVERY``) and
``slam_scans_over_25ms``.

**The motion gate** (gmapping's linear/angular/temporal update thresholds; off unless
``MappingSettings`` sets them): a scan is matched (``Slam.process``) only once the odom
pose has moved ``min_travel_m`` or turned ``min_turn_rad`` since the last matched one, or
``max_interval_s`` after it, and never skipped while loop-closure work is queued. A
skipped scan (``slam_scans_skipped``) still goes into the live map at the fused pose, so
the navigator sees what it sees at the full scan rate; matching it would hardly move the
pose. It also goes into the SLAM's local grid and counts towards its field refresh
(``Slam.add_unmatched``). With 2 mm, 4 mrad
and 0.5 s, standing still the robot matches two scans a second instead of ten; on a
mission it stands still a fifth to a half of the time.

**Resuming after a restart.** With the snapshots the writer also saves the SLAM state
(``slam-state.npz`` and its keyframe chunks, ``ductd/slam/statefile.py``) and, every
``pose_period_s`` (half a second), the fused pose (``slam-pose.json``), so a daemon
that died can carry on in the same map frame. Handed a ``ResumePoint``
(``ductd/slam/resume.py``) the task restores the SLAM (keyframes, pose graph,
trajectory, local grid) and the live map, puts the fusion EKF at the saved pose, and
holds the motors (``motion_hold``, read by the mission) until the first scans are
relocalised against the restored map. A confident match moves the EKF there and
mapping goes on; after ``attempts`` refused matches the hold stays for good, the alarm
is set (``faulted``) and nothing more is mapped or saved (the saved state stays as it
was, for a later attempt).
"""

from __future__ import annotations

import collections
import logging
import math
import time
from collections.abc import Callable, Iterable
from concurrent.futures import Future, ThreadPoolExecutor, wait
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Literal

import numpy as np
import numpy.typing as npt

from drivers.laser import LaserScan
from drivers.spec import LaserSpec

from ..bus import topics
from ..bus.session import Bus, Publisher, Subscription
from ..fusion.estimator import PoseEstimator
from ..slam.dropouts import no_return_reach_m
from ..slam.grid import OccupancyGrid, TracedScan, merge_traced, trace_scan
from ..slam.mapio import SnapshotWriter, atomic_write_bytes, write_map
from ..slam.pipeline import ScanOutcome, Slam, SlamConfig, scan_points
from ..slam.prior import EstimatorPrior
from ..slam.replay import default_config, poses_text
from ..slam.resume import Relocalisation, RelocaliseConfig, ResumePoint, relocalise
from ..slam.se2 import compose, transform_points
from ..slam.statefile import RunFacts, SlamSnapshot, StateWriter
from .state import DaemonState, EventLog

log = logging.getLogger(__name__)
FloatArray = npt.NDArray[np.float64]

#: How far a beam with no return clears the live map (see ``MapKeeper.add_scan``).
NO_RETURN_CLEAR_M = 3.0
#: The live map counts a hit only where 10 % of the beams reaching a cell end there
#: (``GridConfig.hit_min_share``): no noise specks in front of near walls for the planner.
LIVE_MAP_HIT_MIN_SHARE = 0.1

#: Scans are not mapped while the fused pose is farther than this from the start.
MAX_EXTENT_M = 5_000.0
#: Scans whose processing times make up ``slam_scan_p95_us``.
TIMING_WINDOW = 1000
#: ``slam_scan_p95_us`` is worked out again after this many timed scans.
P95_EVERY = 100
#: A scan taking longer than this is counted in ``slam_scans_over_25ms``.
SLOW_SCAN_S = 0.025
#: The pose file carries at most this many poses since the last state file.
MAX_RECENT_POSES = 600


@dataclass(frozen=True)
class MappingSettings:
    publish_period_s: float = 2.0  # the map topic, in daemon seconds
    snapshot_period_s: float = 10.0  # map files and the SLAM state in map_dir, daemon s
    pose_period_s: float = 0.5  # slam-pose.json in map_dir, in daemon seconds
    png_scale: int = 2
    # the motion gate (gmapping's linearUpdate / angularUpdate / temporalUpdate): a scan
    # is processed once the odom pose moved this far or turned this much since the last
    # processed one, or this long after it. Off by default (0, 0, 0: every scan): 2-3 cm
    # halve the matching while driving but mapped the loop world's walls less well, and
    # even a standing-still gate (2 mm, 4 mrad, 0.5 s) moved the loop world's map and
    # the mission tests' results past their limits in some runs
    min_travel_m: float = 0.0
    min_turn_rad: float = 0.0
    max_interval_s: float = 0.0

    def __post_init__(self) -> None:
        if min(self.min_travel_m, self.min_turn_rad, self.max_interval_s) < 0.0:
            raise ValueError("the motion gate's thresholds must not be negative")


def scan_angles(scan: LaserScan) -> FloatArray:
    """Beam angles in the laser frame: ``angle_min + i * increment``."""
    n = int(np.asarray(scan.ranges_m).size)
    return scan.angle_min_rad + np.arange(n, dtype=np.float64) * scan.angle_increment_rad


def laser_mounting(spec: LaserSpec) -> FloatArray:
    return np.array([spec.x_m, spec.y_m, spec.yaw_rad], dtype=np.float64)


class MapKeeper:
    """The full map of a ``Slam``, kept current without rebuilding it for every request.

    Keyframes are inserted as they are made. A loop-closure correction that moves the
    keyframes by less than ``rebuild_shift_m`` (default half a cell) leaves the map as it
    is; a larger one starts a rebuild at the corrected poses, ``keyframes_per_scan``
    keyframes per scan (so no scan waits for the whole map), while the previous map stays
    in service; a further large correction restarts it.
    """

    def __init__(
        self, slam: Slam, *, keyframes_per_scan: int = 8, rebuild_shift_m: float | None = None
    ) -> None:
        self.slam = slam
        self.grid_config = replace(slam.config.grid, hit_min_share=LIVE_MAP_HIT_MIN_SHARE)
        self.grid = OccupancyGrid(self.grid_config)
        self.keyframes_per_scan = keyframes_per_scan
        self.rebuild_shift_m = (
            0.5 * slam.config.grid.resolution_m if rebuild_shift_m is None else rebuild_shift_m
        )
        self._inserted = 0  # keyframes in ``grid``
        self._next: OccupancyGrid | None = None  # the rebuild in progress
        self._next_inserted = 0
        self.rebuilds = 0  # completed

    @property
    def rebuilding(self) -> bool:
        return self._next is not None

    def restore(self, grid: OccupancyGrid) -> None:
        """The live map saved with the SLAM state, which holds every keyframe so far
        (loaded with the SLAM grid's settings: it goes on with the live map's own)."""
        self.grid = grid.with_config(self.grid_config)
        self._inserted = len(self.slam.keyframes)
        self._next = None

    def update(self, outcome: ScanOutcome) -> None:
        count = len(self.slam.keyframes)
        self._insert(self.grid, self._inserted, count)
        self._inserted = count
        if outcome.loop_closed and outcome.map_shift_m >= self.rebuild_shift_m:
            # from the next scan on: this one carried the correction's own work
            self._next = OccupancyGrid(self.grid_config)
            self._next_inserted = 0
        elif self._next is not None:
            end = min(self._next_inserted + self.keyframes_per_scan, count)
            self._insert(self._next, self._next_inserted, end)
            self._next_inserted = end
            if end == count:
                self.grid, self._next = self._next, None
                self.rebuilds += 1

    def add_scan(
        self,
        pose: FloatArray,
        ranges_m: FloatArray,
        angles_rad: FloatArray,
        laser_pose: FloatArray,
        *,
        no_return_clear_m: float = NO_RETURN_CLEAR_M,
        returns: TracedScan | None = None,
    ) -> None:
        """A scan between keyframes, once, at its corrected pose: the live map then holds
        every scan, so the space the robot is about to drive through is free as soon as
        it has been seen (a keyframe alone, one view, often leaves it unknown). A beam
        with no return clears ``no_return_clear_m`` along it (no hit): straight down a
        long duct nothing is in range, yet the centre of the duct ahead is open. A short
        run of missing beams between two returns is a dropout on the wall and clears
        only to the nearer neighbour's range (``slam.dropouts``). Rebuilds after loop closures
        and the final map use the keyframes only.

        ``returns``: the scan's returns already traced from ``pose`` (the SLAM's own
        update of its local grid, ``Slam.returns_traced_at``): only the beams without a
        return are traced here, and the map updates as if all were traced at once."""
        cfg = self.slam.config
        r = np.asarray(ranges_m, dtype=np.float64)
        with np.errstate(invalid="ignore"):
            hit = np.isfinite(r) & (r >= cfg.min_range_m) & (r <= cfg.max_range_m)
            missing = ~np.isfinite(r) | (r > cfg.max_range_m)
        origin = compose(pose, laser_pose)[:2]
        if returns is not None and not (
            np.array_equal(returns.origin, origin)
            and returns.resolution_m == self.grid.resolution_m
            and returns.ray_step_cells == self.grid_config.ray_step_cells
        ):
            returns = None
        if returns is not None and not missing.any():
            self.grid.insert_traced(returns)  # every beam with a return: traced already
            return
        use = hit | missing if returns is None else missing
        # a lone missing beam between two returns is a dropout on a wall, not open space:
        # it clears only to its neighbours' range, never through the wall
        reach = no_return_reach_m(np.where(hit, r, np.nan), hit, no_return_clear_m)[use]
        a = np.asarray(angles_rad, dtype=np.float64)[use] + laser_pose[2]
        local = np.column_stack(
            [laser_pose[0] + reach * np.cos(a), laser_pose[1] + reach * np.sin(a)]
        )
        ends = transform_points(pose, local)
        if returns is None:
            self.grid.insert_scan(origin, ends, hit[use])
            return
        rest = trace_scan(origin, ends, hit[use], self.grid.resolution_m, self.grid_config)
        self.grid.insert_traced(returns if rest is None else merge_traced(returns, rest))

    def _insert(self, grid: OccupancyGrid, first: int, end: int) -> None:
        """Keyframes ``first .. end`` into ``grid`` at their current poses."""
        if first >= end:
            return  # most scans: no new keyframe (and the graph's poses not gathered)
        poses = self.slam.graph.poses
        weight = self.slam.config.map_keyframe_weight
        for kf in self.slam.keyframes[first:end]:
            pose = poses[kf.node]
            origin = compose(pose, kf.laser_pose)[:2]
            ends = transform_points(pose, kf.points_xy.astype(np.float64))
            grid.insert_scan(origin, ends, np.ones(ends.shape[0], dtype=bool), weight)

    def message(self, stamp_s: float) -> topics.OccupancyMap:
        window = self.grid.full_window()
        if window.values.size == 0:
            window = self.grid.window(0, 0, 1, 1)
        cells = self.grid.trinary(window).astype(np.int8)
        ox, oy = window.origin_xy
        return topics.OccupancyMap(stamp_s, self.grid.resolution_m, ox, oy, cells)


class MappingTask:
    """Feeds ``Slam`` from the ``scan`` topic; see the module doc."""

    def __init__(
        self,
        estimator: PoseEstimator,
        scans: Subscription[LaserScan],
        map_pub: Publisher[topics.OccupancyMap],
        laser: LaserSpec,
        state: DaemonState,
        *,
        bus: Bus | None = None,
        events: EventLog | None = None,
        config: SlamConfig | None = None,
        map_dir: Path | None = None,
        settings: MappingSettings | None = None,
        resume: ResumePoint | None = None,
        relocalisation: RelocaliseConfig | None = None,
    ) -> None:
        self.estimator = estimator
        self.prior = EstimatorPrior(estimator)
        self.slam = Slam(config or default_config("urg"), self.prior)
        self.keeper = MapKeeper(self.slam)
        self.scans = scans
        self.map_pub = map_pub
        self.laser_pose = laser_mounting(laser)
        self.state = state
        self.events = events
        self.map_dir = map_dir
        self.settings = settings or MappingSettings()
        self.latest: topics.OccupancyMap | None = None  # read by the queryable's thread
        self._last_publish_s: float | None = None
        self._gate_pose: FloatArray | None = None  # odom pose of the last processed scan
        self._gate_stamp_s = -math.inf
        self._snapshots = (
            SnapshotWriter(
                map_dir, self.settings.snapshot_period_s, png_scale=self.settings.png_scale
            )
            if map_dir is not None
            else None
        )
        self._writer = ThreadPoolExecutor(max_workers=1, thread_name_prefix="map-snapshot")
        self._snapshot: Future[bool] | None = None
        self._pose_writer = ThreadPoolExecutor(max_workers=1, thread_name_prefix="slam-pose")
        self._pose_write: Future[None] | None = None
        self._last_pose_s: float | None = None
        self._state_scans = 0  # scans in the trajectory of the last state file
        self.scan_seconds: collections.deque[float] = collections.deque(maxlen=TIMING_WINDOW)
        self._timed_scans = 0
        self.resume = resume
        self.relocalisation_config = relocalisation or RelocaliseConfig()
        self.relocalisation_attempts = 0
        self.relocalisation: Relocalisation | None = None  # the last attempt's
        self._hold: str | None = None
        #: What the mission found, saved with the pose (set by the mission's glue).
        self.hazard_source: Callable[[], Iterable[tuple[str, float, float, str]]] | None = None
        known = resume.snapshot.chunk_digests if resume is not None else ()
        self._states = StateWriter(map_dir, known) if map_dir is not None else None
        if resume is not None:
            self._restore(resume)
        if bus is not None:
            bus.queryable(topics.MAP, lambda: self.latest)

    # -- resuming ----------------------------------------------------------------------

    def motion_hold(self) -> str | None:
        """Why the robot must not move yet (``None``: it may): relocalising after a
        restart, or a relocalisation that failed."""
        return self._hold

    def _restore(self, point: ResumePoint) -> None:
        """The saved SLAM and live map; the EKF at the saved pose, widened to the search
        window (it is only a guess until relocalised)."""
        self.slam.restore_state(point.snapshot.slam)
        self._state_scans = self.slam.scan_count
        self.keeper.restore(point.snapshot.map_grid)
        cfg = self.relocalisation_config
        guess = np.diag([cfg.half_xy_m**2, cfg.half_xy_m**2, cfg.half_theta_rad**2]) / 4.0
        self.estimator.ekf.reset_pose(point.centre, guess)
        self._hold = "relocalising after a restart"
        self.state.counters["resume_restored"] += 1
        self._emit("info", f"resuming {point.describe()}; relocalising, motors held")

    def _relocalise(self, scan: LaserScan) -> bool:
        """One relocalisation attempt on ``scan``; whether mapping may go on with it."""
        assert self.resume is not None
        cfg = self.slam.config
        points = scan_points(
            np.asarray(scan.ranges_m, dtype=np.float64),
            scan_angles(scan),
            self.laser_pose,
            cfg.min_range_m,
            cfg.max_range_m,
        )
        centre = self.resume.centre
        found = relocalise(
            self.keeper.grid,
            points,
            centre,
            cfg,
            self.relocalisation_config,
            along_free_ok=self.resume.fresh,
            saved_covariance=self.resume.facts.covariance,
        )
        self.relocalisation_attempts += 1
        self.relocalisation = found
        if found.ok:
            self.estimator.ekf.reset_pose(found.pose, found.covariance)
            self._hold = None
            self.state.counters["resume_relocalised"] += 1
            moved_m, turn_rad = found.moved_from(centre)
            x, y, yaw = found.pose
            self._emit(
                "info",
                f"resume: relocalised at ({x:.3f}, {y:.3f}, {math.degrees(yaw):.1f}°), "
                f"{moved_m:.2f} m and {math.degrees(turn_rad):.0f}° from the saved pose "
                f"({found.reason}); carrying on",
            )
            return True
        self.state.counters["resume_refused_matches"] += 1
        if self.relocalisation_attempts < self.relocalisation_config.attempts:
            self._emit("warning", f"resume: relocalisation attempt refused: {found.reason}")
            return False
        self._hold = f"relocalisation after a restart failed: {found.reason}"
        if self.state.alarm is None:
            self.state.alarm = "faulted"
        self._emit("error", f"resume: {self._hold}; the motors stay stopped")
        return False

    def _emit(self, level: Literal["info", "warning", "error"], message: str) -> None:
        if self.events is not None:
            self.events.emit(level, "mapping", message)
        else:
            getattr(log, level)("mapping: %s", message)

    async def run(self) -> None:
        try:
            async for scan in self.scans:
                self.on_scan(scan)
        finally:
            self.wait_for_snapshot()
            self._writer.shutdown(wait=True)
            self._pose_writer.shutdown(wait=True)
            if self.map_dir is not None:
                self.write_final()

    def on_scan(self, scan: LaserScan) -> None:
        start = time.perf_counter()
        if self._process(scan):
            self._timed(time.perf_counter() - start)

    def _process(self, scan: LaserScan) -> bool:
        if self._hold is not None:
            if self.relocalisation_attempts >= self.relocalisation_config.attempts:
                return False  # failed for good: nothing is mapped at a pose not known
            self._publish_due(scan.stamp_s)
            if not self._relocalise(scan):
                return False
        ranges = np.asarray(scan.ranges_m, dtype=np.float64)
        predicted, _ = self.prior.predict(scan.stamp_s)
        if not np.all(np.isfinite(predicted)) or np.hypot(*predicted[:2]) > MAX_EXTENT_M:
            # faulty encoders can throw the estimate far away: mapping there would
            # allocate a grid the size of the error
            self.state.counters["slam_wild_pose"] += 1
            return False
        odom = np.asarray(self.estimator.ekf.odom_pose, dtype=np.float64)
        angles = scan_angles(scan)
        if self._gated(scan.stamp_s, odom):
            # not matched, but into the local grid and the live map all the same (at the
            # fused pose): the navigator sees free space as soon as at the full scan rate
            self.state.counters["slam_scans_skipped"] += 1
            self.slam.add_unmatched(predicted, ranges, angles, self.laser_pose)
            self.keeper.add_scan(predicted, ranges, angles, self.laser_pose)
            self._after_scan(scan.stamp_s)
            return False
        try:
            outcome = self.slam.process(scan.stamp_s, ranges, angles, self.laser_pose)
        # a bad scan (or a wild pose from faulty encoders) must not stop the daemon
        except (ValueError, np.linalg.LinAlgError, MemoryError) as exc:
            self.state.counters["slam_errors"] += 1
            if self.events is not None:
                self.events.emit("warning", "mapping", f"scan skipped: {exc}")
            return False
        self.state.counters["slam_scans"] += 1
        self.state.counters["slam_matched"] += int(outcome.matched)
        self.state.counters["slam_loops"] += int(outcome.loop_closed)
        rebuilding = self.keeper.rebuilding
        self.keeper.update(outcome)
        if not outcome.keyframe:
            self.keeper.add_scan(
                outcome.pose,
                ranges,
                angles,
                self.laser_pose,
                returns=self.slam.returns_traced_at(outcome.pose),
            )
        self._gate_pose, self._gate_stamp_s = odom, scan.stamp_s
        if self.keeper.rebuilding and not rebuilding and self.events is not None:
            self.events.emit(
                "info", "mapping", f"loop closed: map moved {outcome.map_shift_m:.2f} m, rebuilding"
            )
        self._after_scan(scan.stamp_s)
        return True

    def _gated(self, stamp_s: float, odom: FloatArray) -> bool:
        """Whether the motion gate skips the scan at ``stamp_s`` (see ``MappingSettings``):
        the robot moved less than the thresholds since the last processed scan, and that
        was less than ``max_interval_s`` ago, and no loop-closure work is waiting.
        Matching it would hardly move the fused pose, and the map holds that view. The
        motion is the ``odom`` pose's (wheels and gyro): smooth, where the fused pose
        jitters by the matches' few millimetres even standing still."""
        last, cfg = self._gate_pose, self.settings
        if last is None or stamp_s - self._gate_stamp_s >= cfg.max_interval_s:
            return False
        if self.slam.loop_work_pending or self.keeper.rebuilding:
            return False  # that work is done a step per processed scan
        moved_m = math.hypot(odom[0] - last[0], odom[1] - last[1])
        turned_rad = abs(math.remainder(float(odom[2] - last[2]), math.tau))
        return moved_m < cfg.min_travel_m and turned_rad < cfg.min_turn_rad

    def _after_scan(self, stamp_s: float) -> None:
        """What is due on the daemon's clock with each scan: the map topic, a snapshot,
        the pose file."""
        self._publish_due(stamp_s)
        self._maybe_snapshot(stamp_s)
        self._maybe_save_pose(stamp_s)

    def _publish_due(self, stamp_s: float) -> None:
        last = self._last_publish_s
        if last is None or stamp_s - last >= self.settings.publish_period_s:
            self.latest = self.keeper.message(stamp_s)
            self.map_pub.put(self.latest)
            self._last_publish_s = stamp_s

    def _timed(self, seconds: float) -> None:
        self.scan_seconds.append(seconds)
        counters = self.state.counters
        micros = math.ceil(seconds * 1e6)
        counters["slam_scan_max_us"] = max(counters["slam_scan_max_us"], micros)
        counters["slam_scans_over_25ms"] += int(seconds > SLOW_SCAN_S)
        self._timed_scans += 1
        if self._timed_scans % P95_EVERY == 0:
            p95 = float(np.percentile(np.fromiter(self.scan_seconds, float), 95))
            counters["slam_scan_p95_us"] = math.ceil(p95 * 1e6)

    def _maybe_snapshot(self, stamp_s: float) -> None:
        """Hand a copy of the map to the writer thread when a snapshot is due (and the
        previous one is written)."""
        writer = self._snapshots
        if writer is None or not writer.due(stamp_s):
            return
        if self._snapshot is not None:
            if not self._snapshot.done():
                return
            self._snapshot_finished(self._snapshot)
        grid, trajectory = self.keeper.grid.copy(), self.trajectory_xy().copy()
        state = SlamSnapshot(self.facts(stamp_s), self.slam.export_state(), grid)
        self._state_scans = self.slam.scan_count  # the pose file carries the poses after
        self._snapshot = self._writer.submit(self._write_snapshot, stamp_s, grid, trajectory, state)

    def _write_snapshot(
        self, stamp_s: float, grid: OccupancyGrid, trajectory: FloatArray, state: SlamSnapshot
    ) -> bool:
        """On the writer thread: the map files, then the SLAM state."""
        assert self._snapshots is not None and self._states is not None
        self._snapshots.maybe_write(stamp_s, grid, trajectory)
        self._states.write_state(state)
        return True

    def facts(self, stamp_s: float, *, recent: bool = False) -> RunFacts:
        """The fused pose and the mission's state, for the state and pose files;
        ``recent``: with the trajectory since the last state file (the pose file: the
        floor driven since, ``ductd/mission/resumed.py``)."""
        pose = self.estimator.poses.map
        first = max(self._state_scans, self.slam.scan_count - MAX_RECENT_POSES)
        return RunFacts(
            stamp_s=stamp_s,
            pose=np.array([pose.x_m, pose.y_m, pose.yaw_rad]),
            covariance=np.array(pose.covariance, dtype=np.float64),
            mission_mode=self.state.mode,
            mission_outcome=self.state.outcome,
            keyframes=len(self.slam.keyframes),
            hazards=tuple(self.hazard_source()) if self.hazard_source is not None else (),
            recent_poses=self.slam.poses_since(first) if recent else np.zeros((0, 3)),
        )

    def _maybe_save_pose(self, stamp_s: float) -> None:
        """``slam-pose.json`` every ``pose_period_s``, on its own thread (never queued
        behind a snapshot)."""
        if self._states is None:
            return
        last = self._last_pose_s
        if last is not None and stamp_s - last < self.settings.pose_period_s:
            return
        if self._pose_write is not None:
            if not self._pose_write.done():
                return
            self._pose_written(self._pose_write)
        self._last_pose_s = stamp_s
        facts = self.facts(stamp_s, recent=True)
        self._pose_write = self._pose_writer.submit(self._states.write_pose, facts)

    def _pose_written(self, future: Future[None]) -> None:
        self._pose_write = None
        error = future.exception()
        if error is not None:
            self.state.counters["slam_pose_errors"] += 1
            self._emit("warning", f"pose file failed: {error}")

    def _snapshot_finished(self, future: Future[bool]) -> None:
        self._snapshot = None
        error = future.exception()
        if error is None:
            self.state.counters["slam_snapshots"] += 1
            return
        self.state.counters["slam_snapshot_errors"] += 1
        log.warning("mapping: snapshot failed: %s", error)
        if self.events is not None:
            self.events.emit("warning", "mapping", f"snapshot failed: {error}")

    def wait_for_snapshot(self) -> None:
        """Block until the snapshot being written (if any) is on disk."""
        if self._snapshot is not None:
            future = self._snapshot
            wait([future])
            self._snapshot_finished(future)

    def trajectory_xy(self) -> FloatArray:
        return self.slam.trajectory()[1][:, :2]

    def write_final(self) -> None:
        """The final map (after a last optimisation), its PNG with the path, ``poses.txt``,
        and the SLAM state as it ends. Not while held by a relocalisation: the files of
        the run it was to resume stay as they were."""
        assert self.map_dir is not None
        if self._hold is not None:
            log.warning("mapping: not relocalised, %s left as it was", self.map_dir)
            return
        if self._pose_write is not None:
            wait([self._pose_write])
            self._pose_written(self._pose_write)
        self.slam.finish()
        stamps, poses = self.slam.trajectory()
        write_map(
            self.map_dir, self.slam.build_map(), poses[:, :2], png_scale=self.settings.png_scale
        )
        atomic_write_bytes(self.map_dir / "poses.txt", poses_text(stamps, poses).encode())
        if self._states is not None and stamps.size:
            facts = self.facts(float(stamps[-1]))
            self._states.write_state(
                SlamSnapshot(facts, self.slam.export_state(), self.keeper.grid)
            )
            self._states.write_pose(facts)
        log.info("mapping: final map written to %s", self.map_dir)
