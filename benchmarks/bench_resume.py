"""Resuming after a restart (plain script, not a test): the SLAM state's cost, and how well
the robot is found again.

    python benchmarks/bench_resume.py [--length 100] [--seed 7] [--trials 40]

1. A generated duct network (``worldgen``, ``--length`` m of centreline) mapped by the
   SLAM pipeline from URG-like scans every 0.1 m along every duct (each predicted at its
   true pose: the walk jumps from one duct to the next);
   then what the mapping task does each snapshot: ``export_state`` (on its loop), the
   state file written (first with every chunk, then as each later snapshot writes it:
   the state file alone), the pose file, and ``load_state`` on a restart.
2. Relocalisation in the live map (every scan inserted at its true pose, so that the
   errors are the relocalisation's own) from a scan at a random point of the network:
   with the pose file's pose (the robot ``--lag`` m further on, a small turn) and with
   a state file's (``--stale`` m further on, a bigger turn). Reported: how often a pose
   was accepted (and how often with one direction the scan leaves free taken from the
   pose file: along a featureless duct the error is then the lag) and its error, how
   often refused (the motors would stay stopped), and the time.
"""

from __future__ import annotations

import argparse
import itertools
import math
import tempfile
import time
from pathlib import Path

import numpy as np

from drivers.sim.geometry import WorldGeometry
from drivers.sim.raycast import cast_rays, segments_near
from drivers.sim.worldgen import generate_world
from ductd.slam.grid import OccupancyGrid
from ductd.slam.pipeline import OdometryPrior, Slam, scan_points
from ductd.slam.replay import default_config
from ductd.slam.resume import relocalise
from ductd.slam.se2 import transform_points
from ductd.slam.statefile import CHUNKS_DIR, RunFacts, SlamSnapshot, StateWriter, load_state

URG_ANGLES = np.linspace(-2.0944, 2.0944, 682)


def centreline_poses(world: object, step_m: float = 0.1) -> list[tuple[float, float, float]]:
    poses = []
    for duct in world.ducts:  # type: ignore[attr-defined]
        pts = np.array(duct.points, dtype=np.float64)
        for a, b in itertools.pairwise(pts):
            length = float(np.hypot(*(b - a)))
            heading = math.atan2(b[1] - a[1], b[0] - a[0])
            for s in np.arange(0.0, length, step_m):
                x, y = a + (b - a) * (s / length)
                poses.append((float(x), float(y), heading))
    return poses


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--length", type=float, default=100.0, help="duct network length, m")
    parser.add_argument("--seed", type=int, default=7)
    parser.add_argument("--trials", type=int, default=40, help="relocalisations per case")
    parser.add_argument("--lag", type=float, default=0.10, help="m moved since the pose file")
    parser.add_argument("--stale", type=float, default=0.80, help="m moved since the state")
    args = parser.parse_args()

    world = generate_world(args.seed, total_length_m=args.length, loops=True)
    geometry = WorldGeometry(world)
    segments, index = geometry.laser_segments(0.08), geometry.laser_index(0.08)
    rng = np.random.default_rng(args.seed)

    def ranges_at(pose: tuple[float, float, float]) -> np.ndarray:
        near = segments_near(segments, index, pose[:2], 5.6)
        r = cast_rays(pose[:2], URG_ANGLES + pose[2], near, 5.6)
        r = r + rng.normal(0.0, 0.01, r.shape)
        r[~np.isfinite(r)] = np.nan
        return r

    config = default_config("urg")
    poses = centreline_poses(world)
    prior = OdometryPrior()
    slam = Slam(config, prior)
    start = time.perf_counter()
    for i, pose in enumerate(poses):
        # the walk jumps from one duct to the next: the prediction is the true pose
        prior.reset(0.1 * i, np.array(pose), np.diag([1e-6, 1e-6, 1e-8]))
        slam.process(0.1 * i, ranges_at(pose), URG_ANGLES)
    # the live map the relocalisation reads, in the true frame (so that its errors are
    # the relocalisation's own): every scan at its true pose, as the mapping task keeps it
    live = OccupancyGrid(config.grid)
    for pose in poses:
        pts = scan_points(ranges_at(pose), URG_ANGLES, np.zeros(3), 0.05, 5.6)
        live.insert_scan(pose[:2], transform_points(np.array(pose), pts), np.ones(len(pts), bool))
    print(
        f"network: {args.length:.0f} m, {len(poses)} scans, {len(slam.keyframes)} keyframes, "
        f"{len(slam.graph.edges)} edges, {live.tile_count} map tiles "
        f"(mapped in {time.perf_counter() - start:.0f} s)"
    )

    stamps, traj = slam.trajectory()
    facts = RunFacts(float(stamps[-1]), traj[-1], np.eye(3) * 1e-4, "navigate", None)
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        t0 = time.perf_counter()
        export = slam.export_state()
        export_ms = (time.perf_counter() - t0) * 1e3
        writer = StateWriter(folder)
        t0 = time.perf_counter()
        writer.write_state(SlamSnapshot(facts, export, live))
        first_ms = (time.perf_counter() - t0) * 1e3
        t0 = time.perf_counter()
        size = writer.write_state(SlamSnapshot(facts, export, live))
        again_ms = (time.perf_counter() - t0) * 1e3
        chunks = list((folder / CHUNKS_DIR).glob("*.npz"))
        t0 = time.perf_counter()
        writer.write_pose(facts)
        pose_ms = (time.perf_counter() - t0) * 1e3
        t0 = time.perf_counter()
        loaded = load_state(folder, config.grid)
        load_ms = (time.perf_counter() - t0) * 1e3
        assert len(loaded.slam.keyframes) == len(slam.keyframes)
        print(
            f"export_state {export_ms:.2f} ms (the mapping task's loop); state file "
            f"{size / 1e3:.0f} kB, written in {again_ms:.0f} ms per snapshot ({first_ms:.0f} ms "
            f"the first time, with {len(chunks)} chunks of "
            f"{sum(c.stat().st_size for c in chunks) / 1e3:.0f} kB in all); pose file "
            f"{pose_ms:.1f} ms; load_state {load_ms:.0f} ms"
        )

    laser = np.zeros(3)
    for label, moved_m, turn_rad, fresh in (
        ("pose file", args.lag, 0.05, True),
        ("state file", args.stale, 0.3, False),
    ):
        errors, refused, took, partial = [], 0, [], 0
        for k in rng.choice(len(poses), size=args.trials, replace=False):
            truth = np.array(poses[k])
            saved = truth.copy()
            saved[:2] -= moved_m * np.array([math.cos(truth[2]), math.sin(truth[2])])
            saved[2] -= rng.uniform(-turn_rad, turn_rad)
            pts = scan_points(ranges_at(tuple(truth)), URG_ANGLES, laser, 0.05, 5.6)
            t0 = time.perf_counter()
            found = relocalise(live, pts, saved, config, along_free_ok=fresh)
            took.append(time.perf_counter() - t0)
            if found.ok:
                errors.append(math.hypot(*(found.pose[:2] - truth[:2])))
                partial += int(found.pinned < 3)
            else:
                refused += 1
        e = np.array(errors) if errors else np.array([math.nan])
        print(
            f"relocalisation from the {label} ({moved_m:.2f} m behind, up to "
            f"{math.degrees(turn_rad):.0f}° off): accepted {len(errors)}/{args.trials} "
            f"({partial} with the pose file's position along the duct or heading), error "
            f"median {1e3 * np.median(e):.0f} mm, max {1e3 * np.max(e):.0f} mm; refused "
            f"{refused}; {1e3 * np.median(took):.0f} ms each"
        )


if __name__ == "__main__":
    main()
