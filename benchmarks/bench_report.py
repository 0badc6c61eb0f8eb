"""Cost of the inspection report and the place lookup for a long run (plain script).

    python benchmarks/bench_report.py                   # 300 m, 50 min, 15 fps video
    python benchmarks/bench_report.py --length 60 --fps 2

A synthetic run directory: a random rectilinear duct route of ``--length`` metres driven
at 0.1 m/s (trajectory at 10 Hz), an occupancy map of its bounding box at 0.05 m, a frame
index at ``--fps`` in 60 s segments (index only, no video files), hazards every 10 m, a
topology with a node per corner. Prints the time of each stage (reading, frame poses,
regions, page) and the page's size. The robot's recording at 15 fps is the big case.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np

from ductd.report.page import ReportBuilder
from ductd.report.rundir import load_run
from ductd.slam.mapio import PGM_FREE, PGM_UNKNOWN, pgm_bytes, yaml_text
from ductd.video.index import (
    IndexWriter,
    Trajectory,
    filmed_near,
    frame_poses,
    trajectory_text,
)

SPEED_M_S = 0.1
RESOLUTION_M = 0.05


def random_route(length_m: float, rng: np.random.Generator) -> np.ndarray:
    """Corner points of a rectilinear route of about ``length_m``."""
    points = [np.zeros(2)]
    heading = 0
    total = 0.0
    while total < length_m:
        leg = float(rng.uniform(2.0, 12.0))
        heading = (heading + int(rng.choice([-1, 1]))) % 4
        step = np.array([[1, 0], [0, 1], [-1, 0], [0, -1]][heading], dtype=float) * leg
        points.append(points[-1] + step)
        total += leg
    return np.array(points)


def write_run(folder: Path, length_m: float, fps: float, seed: int) -> tuple[int, int]:
    rng = np.random.default_rng(seed)
    corners = random_route(length_m, rng)
    legs = np.hypot(*np.diff(corners, axis=0).T)
    key_t = np.concatenate([[0.0], np.cumsum(legs / SPEED_M_S)])
    t = np.arange(0.0, key_t[-1], 0.1)
    xy = np.column_stack([np.interp(t, key_t, corners[:, k]) for k in range(2)])
    yaw = np.arctan2(np.gradient(xy[:, 1]), np.gradient(xy[:, 0]))
    pose = np.column_stack([xy, yaw])
    traj = Trajectory(t, pose, pose + rng.normal(0, 0.02, pose.shape))
    (folder / "trajectory.csv").write_text(trajectory_text(traj))

    lo = xy.min(axis=0) - 1.0
    size = np.ceil((xy.max(axis=0) + 1.0 - lo) / RESOLUTION_M).astype(int)
    image = np.full((size[1], size[0]), PGM_UNKNOWN, dtype=np.uint8)
    cells = np.floor((xy - lo) / RESOLUTION_M).astype(int)
    for dx in range(-3, 4):
        for dy in range(-3, 4):
            image[size[1] - 1 - np.clip(cells[:, 1] + dy, 0, size[1] - 1),
                  np.clip(cells[:, 0] + dx, 0, size[0] - 1)] = PGM_FREE  # fmt: skip
    (folder / "map.pgm").write_bytes(pgm_bytes(image))
    (folder / "map.yaml").write_text(yaml_text("map.pgm", RESOLUTION_M, (lo[0], lo[1])))

    every = max(1, round(10.0 / SPEED_M_S / 0.1))
    hazards = [
        {"kind": ["hole", "bar", "bump", "stuck"][k % 4], "x_m": float(x), "y_m": float(y),
         "t_s": float(tt), "detail": ""}
        for k, (x, y, tt) in enumerate(zip(xy[::every, 0], xy[::every, 1], t[::every], strict=True))
    ]  # fmt: skip
    (folder / "hazards.json").write_text(json.dumps(hazards))
    nodes = [
        {"id": k, "kind": "junction" if k else "start", "x_m": float(p[0]), "y_m": float(p[1])}
        for k, p in enumerate(corners)
    ]
    edges = [
        {"a": k, "b": k + 1, "length_m": float(legs[k]), "width_m": 0.3} for k in range(len(legs))
    ]
    (folder / "topology.json").write_text(json.dumps({"nodes": nodes, "edges": edges}))
    (folder / "report.json").write_text(json.dumps({"world": "random", "outcome": "returned"}))

    frames_t = np.arange(0.0, t[-1], 1.0 / fps)
    writer = IndexWriter(folder / "video" / "index.csv")
    segment = np.floor(frames_t / 60.0).astype(int)
    first = np.searchsorted(segment, segment)
    writer.extend(
        [
            (f"seg_{s:05d}.h264", int(k - f), float(tt))
            for k, (s, f, tt) in enumerate(zip(segment, first, frames_t, strict=True))
        ]
    )
    writer.close()
    return len(t), len(frames_t)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--length", type=float, default=300.0, help="route length, m")
    parser.add_argument("--fps", type=float, default=15.0, help="video frame rate")
    parser.add_argument("--seed", type=int, default=1)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        poses, frames = write_run(folder, args.length, args.fps, args.seed)
        print(f"run: {args.length:g} m route, {poses} poses, {frames} frames at {args.fps:g} fps")
        start = time.perf_counter()
        run = load_run(folder)
        read_s = time.perf_counter() - start
        assert run.video is not None
        start = time.perf_counter()
        frame_poses(run.video, run.trajectory)
        poses_s = time.perf_counter() - start
        start = time.perf_counter()
        x, y = run.trajectory.pose[len(run.trajectory) // 2, :2]
        spans = filmed_near(run.video, run.trajectory, float(x), float(y), 0.5)
        lookup_s = time.perf_counter() - start
        start = time.perf_counter()
        builder = ReportBuilder(run, folder / "report.html")
        regions_s = time.perf_counter() - start
        start = time.perf_counter()
        page = builder.build()
        page_s = time.perf_counter() - start
        assert builder.regions is not None
        print(f"read run folder      {read_s * 1e3:8.1f} ms")
        print(f"frame poses          {poses_s * 1e3:8.1f} ms")
        print(f"one place lookup     {lookup_s * 1e3:8.1f} ms ({len(spans)} spans)")
        print(
            f"filmed regions       {regions_s * 1e3:8.1f} ms ({len(builder.regions.cells)} regions)"
        )
        print(f"page (pictures+HTML) {page_s * 1e3:8.1f} ms, {len(page) / 1e6:.2f} MB, "
              f"map {run.map.width}x{run.map.height} cells")  # fmt: skip
        print(f"total                {(read_s + regions_s + page_s):8.2f} s")


if __name__ == "__main__":
    main()
