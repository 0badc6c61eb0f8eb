"""A replay against the simulation's truth, when the run folder carries it.

A ``ductd sim`` run folder holds the true trajectory (``trajectory.csv``'s ``gt_*``
columns), the world (``world.toml``) and what the mission scored (``report.json``). A
replay of its recording then says how far the replayed poses are from the truth and how
much of the reachable floor the replayed map holds as free, beside the recorded run's
own figures: a changed fusion or SLAM setting is judged on a recorded mission in minutes,
without running the mission again. A field run carries no truth, and gets none of this.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from drivers.sim.geometry import WorldGeometry
from drivers.sim.world import load_world

from ..config import RobotConfig
from ..mission.scoring import (
    PoseError,
    explored_fraction,
    mark_body_floor,
    pose_error,
)
from ..report.rundir import RunFileError, read_summary
from ..slam.grid import OccupancyGrid
from ..slam.mapio import atomic_write_bytes
from ..video.index import poses_at, read_trajectory

FloatArray = npt.NDArray[np.float64]

#: What ``compare_with_truth`` writes into the replay's output folder.
ACCURACY_NAME = "accuracy.json"


@dataclass(frozen=True)
class TruthComparison:
    replayed: PoseError  # the replayed poses (after the last optimisation)
    recorded: PoseError | None  # the poses the mission estimated, at the same instants
    explored_fraction: float | None  # of the replayed map (None: no world.toml)
    recorded_explored_fraction: float | None  # the mission's (report.json)

    def lines(self) -> list[str]:
        out = [f"against the truth: replayed {self.replayed.line()}"]
        if self.recorded is not None:
            out.append(f"                   recorded {self.recorded.line()}")
        if self.explored_fraction is not None:
            recorded = self.recorded_explored_fraction
            also = "" if recorded is None else f" (the mission's map: {100 * recorded:.1f} %)"
            out.append(
                f"explored fraction of the replayed map: {100 * self.explored_fraction:.1f} %{also}"
            )
        return out

    def json(self) -> dict[str, Any]:
        return {
            "replayed": asdict(self.replayed),
            "recorded": None if self.recorded is None else asdict(self.recorded),
            "explored_fraction": self.explored_fraction,
            "recorded_explored_fraction": self.recorded_explored_fraction,
        }


def compare_with_truth(
    run_dir: Path,
    stamps_s: FloatArray,
    poses: FloatArray,
    grid: OccupancyGrid,
    robot: RobotConfig,
) -> TruthComparison | None:
    """The replayed poses (n, 3) at ``stamps_s`` and map ``grid`` against the truth of
    ``run_dir`` (the recorded run's folder); None when it holds no true trajectory.
    Raises ``RunFileError`` for a ``trajectory.csv`` that does not read."""
    path = run_dir / "trajectory.csv"
    if not path.exists():
        return None
    trajectory = read_trajectory(path)
    if not np.isfinite(trajectory.truth).all(axis=1).any():
        return None  # a field run: no truth in the file
    truth = poses_at(trajectory, stamps_s, truth=True)
    recorded = poses_at(trajectory, stamps_s)
    inside = (stamps_s >= trajectory.t_s[0]) & (stamps_s <= trajectory.t_s[-1])
    replayed_error = pose_error(poses[inside], truth[inside])
    recorded_error = pose_error(recorded[inside], truth[inside])
    fraction = None
    world_path = run_dir / "world.toml"
    if world_path.exists():
        world = load_world(world_path)
        floor = WorldGeometry(world).reachable_floor(robot.body.width_m)
        scored = grid.copy()  # the floor the robot stood on is free, as in the mission's
        body = robot.body
        mark_body_floor(scored, poses, body.front_m, body.rear_m, body.width_m)
        fraction = explored_fraction(scored, floor, (world.start.x, world.start.y, world.start.yaw))
    return TruthComparison(replayed_error, recorded_error, fraction, _recorded_fraction(run_dir))


def _recorded_fraction(run_dir: Path) -> float | None:
    """The mission's explored fraction (``report.json``), None without the file; raises
    ``RunFileError`` for one that does not read or holds no number there."""
    path = run_dir / "report.json"
    if not path.exists():
        return None
    value = read_summary(path).get("explored_fraction")
    if not isinstance(value, (int, float)) or not math.isfinite(value):
        raise RunFileError(path, f"explored_fraction must be a number, got {value!r}")
    return float(value)


def write_accuracy(out_dir: Path, comparison: TruthComparison) -> Path:
    path = out_dir / ACCURACY_NAME
    atomic_write_bytes(path, (json.dumps(comparison.json(), indent=2) + "\n").encode())
    return path
