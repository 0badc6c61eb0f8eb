"""SLAM figures (plain script, not a test): time per scan and map memory.

    python benchmarks/bench_slam.py [--scans N]

1. Time per scan update on the 682-beam URG-04LX scans of ``mines-exp2.dat`` at 5 cm:
   the front end (scan match + grid update, with the field refreshes and keyframe
   bookkeeping it includes) with loop closure off, and the whole pipeline with loop
   closure (whose keyframe scans also verify candidates and rebuild the local map).
   Target for the front end: median <= 3 ms, p95 <= 8 ms.
2. Memory of a map of a 300 m duct network (``worldgen``, 300 m of centreline): URG-like
   scans every 0.1 m along every duct, inserted at the true poses; the figure is the
   bytes of the grid's tiles, and what a dense bounding-box array would take.
3. Standing still: the robot at rest for 6 s at the start of ``straight.toml`` (a 0.30 m
   duct, whose walls lie on cell boundaries), scans of the simulated URG-04LX with the
   simulation's range noise, zero odometry, the daemon's SLAM profile, five seeds: how
   far the SLAM pose wanders across the duct, at 5 cm and at 2.5 cm. The distance field
   is read between cell centres, so it is flat over the two cells either side of such a
   wall: within that band nothing holds the pose, and each scan mapped at the wandered
   pose moves the walls with it.
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import time
from pathlib import Path

import numpy as np

from drivers.laser.sim import noisy_ranges
from drivers.sim.config import SimConfig
from drivers.sim.geometry import WorldGeometry
from drivers.sim.physics import SimWorld
from drivers.sim.raycast import cast_rays, segments_near
from drivers.sim.world import load_world
from drivers.sim.worldgen import generate_world
from drivers.spec import RobotSpec
from ductd.slam.grid import OccupancyGrid
from ductd.slam.logs import read_log
from ductd.slam.pipeline import OdometryPrior, Slam, SlamConfig
from ductd.slam.replay import default_config

DATASETS = Path(__file__).resolve().parent.parent.parent / "shared" / "datasets"
WORLDS = Path(__file__).resolve().parent.parent / "configs" / "worlds"
URG_ANGLES = np.linspace(-2.0944, 2.0944, 682)


def time_pipeline(config: SlamConfig, log: Path, max_scans: int | None) -> np.ndarray:
    scans = list(read_log(log))[:max_scans]
    prior = OdometryPrior()
    slam = Slam(config, prior)
    durations = []
    for scan in scans:
        prior.add_odometry(scan.stamp_s, scan.odom_pose)
        start = time.perf_counter()
        slam.process(scan.stamp_s, scan.ranges_m, scan.angles_rad, scan.laser_pose)
        durations.append(time.perf_counter() - start)
    return np.array(durations) * 1e3


def report_timing(label: str, ms: np.ndarray) -> None:
    print(
        f"{label}: median {np.median(ms):.2f} ms, p95 {np.percentile(ms, 95):.2f} ms, "
        f"max {ms.max():.1f} ms over {ms.size} scans"
    )


def duct_network_memory(length_m: float, resolution_m: float, seed: int = 7) -> None:
    world = generate_world(seed, total_length_m=length_m, loops=True)
    geometry = WorldGeometry(world)
    segments = geometry.laser_segments(0.08)
    index = geometry.laser_index(0.08)
    grid = OccupancyGrid(
        dataclasses.replace(default_config("mines").grid, resolution_m=resolution_m)
    )
    centreline = 0.0
    scans = 0
    for duct in world.ducts:
        pts = np.array(duct.points, dtype=np.float64)
        for a, b in itertools.pairwise(pts):
            seg_len = float(np.hypot(*(b - a)))
            centreline += seg_len
            heading = float(np.arctan2(*(b - a)[::-1]))
            for s in np.arange(0.0, seg_len, 0.1):
                xy = a + (b - a) * (s / seg_len)
                near = segments_near(segments, index, (float(xy[0]), float(xy[1])), 5.6)
                ranges = cast_rays(xy, URG_ANGLES + heading, near, 5.6)
                ok = np.isfinite(ranges)
                ends = (
                    xy
                    + np.column_stack(
                        [np.cos(URG_ANGLES[ok] + heading), np.sin(URG_ANGLES[ok] + heading)]
                    )
                    * ranges[ok, None]
                )
                grid.insert_scan(xy, ends, np.ones(ends.shape[0], dtype=bool))
                scans += 1
    ix0, iy0, ix1, iy1 = grid.bounds_cells()
    dense = (ix1 - ix0) * (iy1 - iy0) * 4
    print(
        f"duct network: {centreline:.0f} m of centreline, {len(world.ducts)} runs, {scans} scans; "
        f"map at {resolution_m * 100:.0f} cm: {grid.tile_count} tiles, "
        f"{grid.memory_bytes / 1e6:.2f} MB (a dense float32 bounding box "
        f"{(ix1 - ix0) * resolution_m:.0f} x {(iy1 - iy0) * resolution_m:.0f} m would take "
        f"{dense / 1e6:.1f} MB)"
    )


def standing_drift_m(resolution_m: float, seed: int, seconds: float = 6.0) -> float:
    """The SLAM pose's distance across the duct (m, signed) after ``seconds`` at rest."""
    world = load_world(WORLDS / "straight.toml")
    robot = RobotSpec()
    sim_config = SimConfig()
    sim = SimWorld(world, WorldGeometry(world), robot, sim_config, np.random.default_rng(seed))
    laser = robot.laser
    angles = laser.angle_min_rad + laser.angle_increment_rad * np.arange(
        laser.beams, dtype=np.float64
    )
    mounting = (laser.x_m, laser.y_m, laser.yaw_rad)
    rng = np.random.default_rng(seed)
    prior = OdometryPrior()
    slam = Slam(default_config("urg", resolution_m), prior)  # the daemon's profile
    pose = np.zeros(3)
    for k in range(round(seconds * laser.rate_hz)):
        stamp_s = k / laser.rate_hz
        prior.add_odometry(stamp_s, np.zeros(3))
        ranges = noisy_ranges(
            sim.laser_ranges(),
            rng,
            sim_config.noise.laser_range_std_m,
            0.0,
            laser.range_min_m,
            laser.range_max_m,
        )
        pose = slam.process(stamp_s, ranges.astype(np.float64), angles, mounting).pose
    return float(pose[1])


def report_standing_drift(seeds: int = 5) -> None:
    for resolution_m in (0.05, 0.025):
        drift_cm = np.array([standing_drift_m(resolution_m, seed) for seed in range(seeds)])
        print(
            f"standing still 6 s in a 0.30 m duct, grid {resolution_m * 100:.1f} cm: the pose "
            f"wanders {np.abs(drift_cm).mean() * 100:.2f} cm across the duct on average, "
            f"{np.abs(drift_cm).max() * 100:.2f} cm at most ({seeds} seeds: "
            + ", ".join(f"{d * 100:+.2f}" for d in drift_cm)
            + " cm)"
        )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--scans", type=int, help="use only the first N scans of the log")
    parser.add_argument("--length", type=float, default=300.0, help="duct network length, m")
    args = parser.parse_args()
    log = DATASETS / "mines-exp2.dat"
    if log.exists():
        mines = default_config("mines")
        front = dataclasses.replace(mines, loop_radius_m=0.0)
        report_timing(
            "front end (match + grid), URG 682 beams, 5 cm", time_pipeline(front, log, args.scans)
        )
        report_timing("whole pipeline with loop closure", time_pipeline(mines, log, args.scans))
    else:
        print(f"{log} not found: timing skipped")
    for resolution_m in (0.05, 0.02):
        duct_network_memory(args.length, resolution_m)
    report_standing_drift()


if __name__ == "__main__":
    main()
