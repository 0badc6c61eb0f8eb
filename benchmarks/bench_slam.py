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
4. Driving towards a far end wall: from the start of ``straight.toml`` 2.5 m towards its
   far end (5.7 m away: it comes into the laser's range as the robot sets off), 1 cm a
   scan, *perfect* odometry, the simulation's range noise, the daemon's SLAM profile,
   five seeds: the SLAM pose's error along the duct at the end. Only that wall holds
   the pose along the duct, but once it makes the along-duct direction count, the side
   walls' points far ahead, seen at grazing incidence and without a scan normal, pull the
   matcher's step along the duct by their raw distance-field gradient (a rasterised
   wall's staircase, gaps the grazing beams cleared); the match's covariance, from scan
   normals only, does not see it, and the end wall is mapped closer scan by scan. (Put
   into the local grid only every 0.2 m of travel, the scans held the pose to 1 cm over
   3.5 m instead of 48 cm; in whole missions that gate helped some worlds and sent
   others' loop closures astray, so the daemon does not use it.)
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
from drivers.sim.physics import Pose2D, SimWorld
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


@dataclasses.dataclass
class _DuctRig:
    """The simulated URG-04LX at the start of ``straight.toml``, with the simulation's
    range noise, and the daemon's SLAM on an odometry prior."""

    sim: SimWorld
    noise_std_m: float
    angles_rad: np.ndarray
    mounting: tuple[float, float, float]
    rng: np.random.Generator
    prior: OdometryPrior
    slam: Slam

    @classmethod
    def at_start(cls, seed: int, resolution_m: float = 0.05) -> _DuctRig:
        world = load_world(WORLDS / "straight.toml")
        robot = RobotSpec()
        sim_config = SimConfig()
        sim = SimWorld(world, WorldGeometry(world), robot, sim_config, np.random.default_rng(seed))
        laser = robot.laser
        angles = laser.angle_min_rad + laser.angle_increment_rad * np.arange(
            laser.beams, dtype=np.float64
        )
        prior = OdometryPrior()
        slam = Slam(default_config("urg", resolution_m), prior)  # the daemon's profile
        mounting = (laser.x_m, laser.y_m, laser.yaw_rad)
        noise = sim_config.noise.laser_range_std_m
        return cls(sim, noise, angles, mounting, np.random.default_rng(seed), prior, slam)

    def scan(self, stamp_s: float, odometry: np.ndarray) -> np.ndarray:
        """The SLAM pose after a scan at ``stamp_s`` with the odometry pose ``odometry``."""
        laser = self.sim.robot.laser
        self.prior.add_odometry(stamp_s, odometry)
        ranges = noisy_ranges(
            self.sim.laser_ranges(), self.rng, self.noise_std_m, 0.0,
            laser.range_min_m, laser.range_max_m,
        )  # fmt: skip
        return self.slam.process(
            stamp_s, ranges.astype(np.float64), self.angles_rad, self.mounting
        ).pose


def standing_drift_m(resolution_m: float, seed: int, seconds: float = 6.0) -> float:
    """The SLAM pose's distance across the duct (m, signed) after ``seconds`` at rest."""
    rig = _DuctRig.at_start(seed, resolution_m)
    rate_hz = rig.sim.robot.laser.rate_hz
    pose = np.zeros(3)
    for k in range(round(seconds * rate_hz)):
        pose = rig.scan(k / rate_hz, np.zeros(3))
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


def far_wall_drift_m(seed: int, distance_m: float = 2.5, step_m: float = 0.01) -> float:
    """The SLAM pose's error along the duct (m, signed) after driving ``distance_m``
    towards the far end of ``straight.toml`` with perfect odometry."""
    rig = _DuctRig.at_start(seed)
    start = rig.sim.pose
    rate_hz = rig.sim.robot.laser.rate_hz
    error_m = 0.0
    for k, travelled_m in enumerate(np.arange(0.0, distance_m + 1e-9, step_m)):
        rig.sim.pose = Pose2D(start.x + float(travelled_m), start.y, start.yaw)
        pose = rig.scan(k / rate_hz, np.array([travelled_m, 0.0, 0.0]))
        error_m = float(pose[0] - travelled_m)
    return error_m


def report_far_wall_drift(seeds: int = 5) -> None:
    errors = np.array([far_wall_drift_m(seed) for seed in range(seeds)])
    print(
        "driving 2.5 m towards a duct's far end wall with perfect odometry: the pose is "
        f"{errors.mean() * 100:+.1f} cm off along the duct on average, "
        f"{np.abs(errors).max() * 100:.1f} cm at most ({seeds} seeds: "
        + ", ".join(f"{e * 100:+.1f}" for e in errors)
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
    report_far_wall_drift()


if __name__ == "__main__":
    main()
