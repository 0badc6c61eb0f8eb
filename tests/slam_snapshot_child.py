"""A mapping task writing map snapshots until it is killed (run by
``tests/test_slam_snapshots.py``).

``python -m tests.slam_snapshot_child MAP_DIR`` feeds ``MappingTask.on_scan`` scans of a
room (tests/test_slam_worlds.py) whose stamps advance half a second each, with a
snapshot due every half second; its map is first filled with 60 m x 60 m of rays, so
each snapshot takes a while to write and the writer thread is busy all the time. Prints
``ready`` once the first snapshot is on disk, then runs until killed.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

from drivers.laser import LaserScan
from ductd.config import RobotConfig
from ductd.fusion.estimator import PoseEstimator
from ductd.tasks.mapping import MappingSettings, MappingTask
from ductd.tasks.state import DaemonState

from .test_slam_worlds import ROOM, URG_ANGLES, scan


class _NoBus:
    def put(self, message: object) -> None:
        del message


def main(map_dir: Path) -> None:
    robot = RobotConfig()
    task = MappingTask(
        PoseEstimator(robot.fusion, robot.drive),
        None,  # type: ignore[arg-type]  # scans are handed to on_scan directly
        _NoBus(),  # type: ignore[arg-type]
        robot.laser,
        DaemonState(),
        map_dir=map_dir,
        settings=MappingSettings(publish_period_s=1e9, snapshot_period_s=0.5, png_scale=2),
    )
    rng = np.random.default_rng(0)
    for x in np.arange(-30.0, 30.0, 5.0):
        for y in np.arange(-30.0, 30.0, 5.0):
            angles = rng.uniform(-np.pi, np.pi, 400)
            reach = rng.uniform(1.0, 5.0, 400)
            ends = np.column_stack([x + reach * np.cos(angles), y + reach * np.sin(angles)])
            task.keeper.grid.insert_scan((x, y), ends, np.ones(400, dtype=bool))
    ready = False
    k = 0
    while True:
        ranges = scan(ROOM, (0.5, 0.3, 0.0), noise_m=0.01, rng=rng).astype(np.float32)
        increment = float(URG_ANGLES[1] - URG_ANGLES[0])
        task.on_scan(LaserScan(0.5 * k, float(URG_ANGLES[0]), increment, 0.02, 5.6, ranges))
        k += 1
        if not ready and (map_dir / "map.png").exists():
            print("ready", flush=True)
            ready = True
        time.sleep(0.002)


if __name__ == "__main__":
    main(Path(sys.argv[1]))
