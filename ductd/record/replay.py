"""``ductd replay RUN``: fusion, mapping and exploration decisions again, offline, from a
recording (a run's ``recording/`` folder or one ``.mcap`` file).

The recorded wheel counts and gyro rates feed a fresh ``PoseEstimator`` and the recorded
scans the same mapping code the daemon runs (``MappingTask.on_scan``: SLAM with the
estimator as its motion prior), so changed fusion or SLAM settings can be tried on a
field run without the robot. Wherever the recorded mission took a new goal (its
``mission`` topic), the explorer is asked again on the replayed map and pose, and both
goals are written side by side to ``decisions.csv``. Out come the map files,
``poses.txt`` and ``decisions.csv``; for a run of ``ductd sim``, which carries the truth,
also ``accuracy.json``: the replayed poses and map against it (``record/truth.py``).

A message that does not decode (a torn or foreign record) is counted and skipped.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from drivers.encoders import EncoderSample
from drivers.imu import ImuSample
from drivers.laser import LaserScan

from ..bus.codec import MessageError
from ..bus.messages import MissionState
from ..config import RobotConfig
from ..fusion.estimator import PoseEstimator
from ..mission.run import make_explorer
from ..nav.config import NavConfig
from ..slam.mapio import atomic_write_bytes, write_map
from ..slam.replay import poses_text
from ..tasks.mapping import MappingTask
from ..tasks.state import DaemonState
from .reader import decode, iter_messages
from .truth import TruthComparison, compare_with_truth, write_accuracy


class _Discard:
    """A publisher that keeps nothing (the replayed map is written at the end)."""

    def put(self, message: object) -> None:
        pass


@dataclass
class RecordingReplay:
    messages: int = 0
    skipped: Counter[str] = field(default_factory=Counter)
    scans: int = 0
    decisions: list[tuple[float, tuple[float, float], str]] = field(default_factory=list)
    out_dir: Path | None = None
    counters: dict[str, int] = field(default_factory=dict)
    truth: TruthComparison | None = None  # a simulated run's (``record/truth.py``)

    def summary(self) -> str:
        skipped = sum(self.skipped.values())
        agree = [d for d in self.decisions if d[2].startswith("goal")]
        return (
            f"{self.messages} messages ({skipped} skipped), {self.scans} scans, "
            f"{self.counters.get('slam_matched', 0)} matched, "
            f"{self.counters.get('slam_loops', 0)} loop closures; "
            f"{len(self.decisions)} recorded goals re-decided ({len(agree)} gave a goal)"
        )


def replay_recording(
    run: Path,
    out_dir: Path,
    *,
    robot: RobotConfig | None = None,
    explorer: str = "mapedge",
    progress: Callable[[str], None] | None = None,
) -> RecordingReplay:
    robot = robot or RobotConfig()
    estimator = PoseEstimator(robot.fusion, robot.drive)
    state = DaemonState()
    mapping = MappingTask(estimator, None, _Discard(), robot.laser, state)  # type: ignore[arg-type]
    decider = make_explorer(explorer, NavConfig.for_robot(robot))
    result = RecordingReplay(out_dir=out_dir)
    rows = ["t,recorded_x,recorded_y,replayed,replayed_x,replayed_y,distance_m"]
    last_goal: tuple[float, float] | None = None
    for raw in iter_messages(run):
        result.messages += 1
        try:
            topic, message = decode(raw)
        except MessageError as exc:
            result.skipped[str(exc).split(":")[0]] += 1
            continue
        if topic is None:
            result.skipped["unknown key"] += 1
            continue
        if isinstance(message, EncoderSample):
            estimator.on_encoders(message.stamp_s, message.left_delta, message.right_delta)
        elif isinstance(message, ImuSample):
            estimator.on_gyro(message.stamp_s, message.gyro_rad_s[2])
        elif isinstance(message, LaserScan):
            mapping.on_scan(message)
            result.scans += 1
            if progress is not None and result.scans % 500 == 0:
                progress(f"replay: {result.scans} scans, t = {message.stamp_s:.0f} s")
        elif isinstance(message, MissionState) and message.goal is not None:
            goal = (float(message.goal[0]), float(message.goal[1]))
            if message.state == "navigate" and goal != last_goal:
                last_goal = goal
                rows.append(_decide(decider, mapping, estimator, message.stamp_s, goal, result))
    result.counters = dict(state.counters)
    out_dir.mkdir(parents=True, exist_ok=True)
    mapping.slam.finish()
    stamps, poses = mapping.slam.trajectory()
    grid = mapping.slam.build_map()
    write_map(out_dir, grid, poses[:, :2], png_scale=2)
    atomic_write_bytes(out_dir / "poses.txt", poses_text(stamps, poses).encode())
    atomic_write_bytes(out_dir / "decisions.csv", ("\n".join(rows) + "\n").encode())
    recording_dir = run if run.is_dir() else run.parent
    result.truth = compare_with_truth(recording_dir.parent, stamps, poses, grid, robot)
    if result.truth is not None:
        write_accuracy(out_dir, result.truth)
    return result


def _decide(
    decider: Any,
    mapping: MappingTask,
    estimator: PoseEstimator,
    t_s: float,
    recorded: tuple[float, float],
    result: RecordingReplay,
) -> str:
    pose = estimator.poses.map
    grid = mapping.keeper.grid
    if grid.tile_count == 0:
        kind, x, y = "no map", math.nan, math.nan
    else:
        decision = decider.decide(grid, (pose.x_m, pose.y_m, pose.yaw_rad), t_s)
        if hasattr(decision, "x_m"):
            kind, x, y = "goal", float(decision.x_m), float(decision.y_m)
        else:
            kind, x, y = "complete", math.nan, math.nan
    result.decisions.append((t_s, recorded, kind))
    d = float(np.hypot(x - recorded[0], y - recorded[1])) if kind == "goal" else math.nan
    return f"{t_s:.2f},{recorded[0]:.3f},{recorded[1]:.3f},{kind},{x:.3f},{y:.3f},{d:.3f}"
