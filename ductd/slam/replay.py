"""``ductd replay``: run the SLAM pipeline offline over a recorded log and write the map.

Writes into ``out_dir``: ``map.pgm`` + ``map.yaml`` (ROS map_server, trinary), ``map.png``
(the map with the trajectory) and ``poses.txt`` (``timestamp x y theta`` per input scan,
the log's own timestamp, radians, map frame = the first scan's pose). Optionally writes
snapshots of the map every ``snapshot_period_s`` of log time while it runs.
"""

from __future__ import annotations

import dataclasses
import io
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt

from .grid import GridConfig
from .logs import LogReport, detect_format, read_log
from .mapio import MapFiles, SnapshotWriter, atomic_write_bytes, write_map
from .matcher import MatcherConfig
from .pipeline import OdometryPrior, Slam, SlamConfig, SlamStats

FloatArray = npt.NDArray[np.float64]

PROGRESS_EVERY_SCANS = 200
#: Loop-closure steps a replayed scan may take (``SlamConfig.loop_steps_per_scan``).
REPLAY_LOOP_STEPS = 10_000


@dataclass(frozen=True, slots=True)
class ReplayResult:
    scans: int
    report: LogReport
    stats: SlamStats
    out_dir: Path
    files: MapFiles
    poses_path: Path
    stamps_s: FloatArray
    poses: FloatArray
    seconds_per_scan: FloatArray  # wall time of each Slam.process call
    map_memory_bytes: int


def default_config(log_format: str, resolution_m: float = 0.05) -> SlamConfig:
    """Settings per log type: SICK (CARMEN) logs see far, the URG-04LX 5.6 m at most."""
    grid = GridConfig(resolution_m=resolution_m)
    if log_format == "carmen":
        return SlamConfig(
            # the 10 % hit share within 0.5 m of the laser (GridConfig.hit_min_share), as in
            # the daemon's live map: on mit-csail 0.0329 +- 0.0285 m against 0.0452 +-
            # 0.1090 m with any hit counted (the log's last turn-around then drifts 0.56 m
            # and its closures are refused); shares 0.1-0.2 within 0.5-2 m all give
            # 0.033-0.034 m. Not in the URG profile: there it took the 40 m duct's end
            # error from 0.065 to 0.26 m
            grid=dataclasses.replace(grid, hit_min_share=0.1),
            matcher=MatcherConfig(normal_spacing_radius=2.5),  # 0.5 deg beams out to 15 m
            max_range_m=15.0,
            loop_every_keyframes=5,
            loop_min_score=0.7,
            loop_prune_chi2=12.0,
            loop_information_scale=0.1,
        )
    # URG-04LX on a small robot: short range and fast turns, so a wider basin (0.5 m) and
    # points less correlated than on a SICK (measured on mines-exp2: straighter walls)
    return SlamConfig(
        grid=grid,
        matcher=MatcherConfig(max_distance_m=0.5, correlation=3.0),
        max_range_m=5.6,
        field_refresh_scans=4,
        field_margin_m=0.5,
        loop_radius_m=2.0,
        loop_min_travel_m=6.0,
        # the drift a closure may correct: true closures in recorded missions corrected
        # at most 0.27 m and 5 deg (6-40 m of travel since the candidate); false ones,
        # onto the next duct of a network on a 1 m grid, 0.35-0.8 m after 6-17 m
        # (tests/test_slam_loops.py has the case)
        loop_drift_m=(0.10, 0.015),
        loop_drift_rad=(math.radians(3.0), math.radians(0.15)),
    )


def replay_log(
    path: Path | str,
    out_dir: Path | str,
    *,
    resolution_m: float = 0.05,
    config: SlamConfig | None = None,
    max_scans: int | None = None,
    snapshot_period_s: float | None = None,
    progress: Callable[[str], None] | None = print,
    png_scale: int = 2,
) -> ReplayResult:
    """Replay a CARMEN or Mines log; see the module docstring for the files written."""
    log_path = Path(path)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    fmt = detect_format(log_path)
    # offline, nothing waits for a scan: all its loop-closure work is done with it
    cfg = config or dataclasses.replace(
        default_config(fmt, resolution_m), loop_steps_per_scan=REPLAY_LOOP_STEPS
    )
    if config is not None and config.grid.resolution_m != resolution_m:
        cfg = dataclasses.replace(
            config, grid=dataclasses.replace(config.grid, resolution_m=resolution_m)
        )
    report = LogReport(str(log_path))
    prior = OdometryPrior()
    slam = Slam(cfg, prior)
    snapshots = (
        SnapshotWriter(out, snapshot_period_s, png_scale=png_scale) if snapshot_period_s else None
    )
    durations: list[float] = []
    for scan in read_log(log_path, report):
        if max_scans is not None and len(durations) >= max_scans:
            break
        prior.add_odometry(scan.stamp_s, scan.odom_pose)
        start = time.perf_counter()
        slam.process(scan.stamp_s, scan.ranges_m, scan.angles_rad, scan.laser_pose)
        durations.append(time.perf_counter() - start)
        if snapshots is not None and snapshots.due(scan.stamp_s):
            snapshots.maybe_write(scan.stamp_s, slam.build_map, slam.trajectory()[1][:, :2])
        if progress is not None and len(durations) % PROGRESS_EVERY_SCANS == 0:
            progress(_progress_line(len(durations), slam, durations))
    slam.finish()
    stamps, poses = slam.trajectory()
    grid = slam.build_map()
    files = write_map(out, grid, poses[:, :2], png_scale=png_scale)
    poses_path = out / "poses.txt"
    atomic_write_bytes(poses_path, poses_text(stamps, poses).encode())
    if progress is not None:
        progress(report.summary())
        progress(_progress_line(len(durations), slam, durations) + " (done)")
    return ReplayResult(
        scans=len(durations),
        report=report,
        stats=slam.stats,
        out_dir=out,
        files=files,
        poses_path=poses_path,
        stamps_s=stamps,
        poses=poses,
        seconds_per_scan=np.array(durations),
        map_memory_bytes=grid.memory_bytes,
    )


def poses_text(stamps_s: FloatArray, poses: FloatArray) -> str:
    buffer = io.StringIO()
    for stamp, (x, y, theta) in zip(stamps_s, poses, strict=True):
        buffer.write(f"{stamp:.6f} {x:.6f} {y:.6f} {theta:.6f}\n")
    return buffer.getvalue()


def read_poses(path: Path | str) -> tuple[FloatArray, FloatArray]:
    """Stamps (n,) and poses (n, 3) of a ``poses.txt``."""
    data = np.loadtxt(path, dtype=np.float64, ndmin=2)
    if data.size == 0:
        return np.zeros(0), np.zeros((0, 3))
    return data[:, 0], data[:, 1:4]


def _progress_line(scans: int, slam: Slam, durations: list[float]) -> str:
    ms = np.array(durations[-PROGRESS_EVERY_SCANS:]) * 1e3
    median = float(np.median(ms)) if ms.size else math.nan
    s = slam.stats
    return (
        f"replay: {scans} scans, {s.keyframes} keyframes, {s.loops_accepted} loop closures "
        f"({s.loops_pruned} pruned), matched {s.matched}/{s.scans}, "
        f"{median:.1f} ms/scan (median of the last {ms.size})"
    )
