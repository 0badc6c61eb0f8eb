"""The mapping task's motion gate (off by default; here at 2 mm, 4 mrad, 0.5 s): scans
are matched only once the robot has moved (or turned) enough, or after
``max_interval_s``; every scan still goes into the live map."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest

from drivers.laser import LaserScan
from ductd.config import RobotConfig
from ductd.fusion.estimator import PoseEstimator
from ductd.slam.se2 import compose
from ductd.tasks.mapping import MappingSettings, MappingTask, laser_mounting
from ductd.tasks.state import DaemonState

from .test_slam_worlds import ROOM, URG_ANGLES, scan

#: Encoder counts per metre of wheel travel (1440 counts per turn, 0.03 m radius).
COUNTS_PER_M = 1440 / (2 * np.pi * 0.03)


GATED = MappingSettings(
    publish_period_s=1e9, min_travel_m=0.002, min_turn_rad=0.004, max_interval_s=0.5
)


class _NoBus:
    def put(self, message: object) -> None:
        del message


def mapping_task(settings: MappingSettings | None = None) -> MappingTask:
    robot = RobotConfig()
    return MappingTask(
        PoseEstimator(robot.fusion, robot.drive),
        None,  # type: ignore[arg-type]  # scans are handed to on_scan directly
        _NoBus(),  # type: ignore[arg-type]
        robot.laser,
        DaemonState(),
        settings=settings or GATED,
    )


def room_scan(task: MappingTask, stamp_s: float, x_m: float, rng: np.random.Generator) -> LaserScan:
    laser = compose(np.array([x_m, 0.0, 0.0]), laser_mounting(RobotConfig().laser))
    ranges = scan(ROOM, laser, noise_m=0.005, rng=rng).astype(np.float32)
    increment = float(URG_ANGLES[1] - URG_ANGLES[0])
    return LaserScan(stamp_s, float(URG_ANGLES[0]), increment, 0.02, 5.6, ranges)


def drive(task: MappingTask, scans: int, step_m: float, period_s: float = 0.1) -> int:
    """``scans`` scans at ``period_s``, the wheels moving ``step_m`` between them; how
    many went into the live map between keyframes."""
    rng = np.random.default_rng(4)
    counts = round(step_m * COUNTS_PER_M)
    task.estimator.on_encoders(0.0, 0, 0)
    live = 0
    add_scan = task.keeper.add_scan

    def counted(*args: Any, **kwargs: Any) -> None:
        nonlocal live
        live += 1
        add_scan(*args, **kwargs)

    task.keeper.add_scan = counted  # type: ignore[method-assign]
    for k in range(scans):
        stamp_s = period_s * (k + 1)
        task.estimator.on_encoders(stamp_s, counts, counts)
        x_m = counts * (k + 1) / COUNTS_PER_M
        task.on_scan(room_scan(task, stamp_s, x_m, rng))
    return live


def test_a_standing_robot_matches_a_scan_every_max_interval_and_maps_them_all() -> None:
    task = mapping_task()
    live = drive(task, scans=20, step_m=0.0)  # two seconds at 10 Hz, not moving
    counters = task.state.counters
    # the first scan, then one each half second: 0.1, 0.6, 1.1, 1.6 s
    assert counters["slam_scans"] == 4
    assert counters["slam_scans_skipped"] == 16
    assert task.slam.scan_count == 4
    assert len(task.slam.keyframes) == 1
    # every scan, matched or not, went into the live map (the first as its keyframe)
    assert live == 19


@pytest.mark.parametrize(("step_m", "every"), [(0.0012, 2), (0.003, 1), (0.01, 1)])
def test_a_moving_robot_has_its_scans_matched_once_it_moved_far_enough(
    step_m: float, every: int
) -> None:
    """Creeping at 0.012 m/s one scan in two is matched, from 0.03 m/s every one."""
    settings = GATED
    assert math.ceil(settings.min_travel_m / step_m) == every
    task = mapping_task(settings)
    live = drive(task, scans=30, step_m=step_m)
    counters = task.state.counters
    processed = counters["slam_scans"]
    assert counters["slam_scans"] + counters["slam_scans_skipped"] == 30
    assert processed == pytest.approx(30 / every, abs=2)
    assert counters["slam_matched"] >= processed - 1  # all but the first (no map yet)
    assert task.estimator.poses.map.x_m == pytest.approx(30 * step_m, abs=0.03)
    assert live + len(task.slam.keyframes) == 30  # every scan is in the live map


def test_by_default_every_scan_is_matched() -> None:
    task = mapping_task(MappingSettings(publish_period_s=1e9))
    drive(task, scans=10, step_m=0.0)
    assert task.state.counters["slam_scans"] == 10
    assert task.state.counters["slam_scans_skipped"] == 0


def test_the_gate_settings_are_checked() -> None:
    with pytest.raises(ValueError, match="must not be negative"):
        MappingSettings(min_travel_m=-0.01)
