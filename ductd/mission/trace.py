"""The mission's trajectory: the fused pose and, in simulation, the true pose, over time.

``TrajectoryTrace`` is a growable record of ``(t, x, y, yaw)`` for the estimate and the
truth (NaN where there is no truth, on the robot), sampled by ``trace_trajectory`` at a
fixed rate of the daemon's clock. It gives ``trajectory.csv`` and the path length.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import numpy.typing as npt

from drivers.base import Clock

from ..fusion.estimator import PoseEstimator
from .scoring import path_length_m, trajectory_csv

FloatArray = npt.NDArray[np.float64]
Pose = tuple[float, float, float]
NAN_POSE: Pose = (math.nan, math.nan, math.nan)


class TrajectoryTrace:
    """Rows of ``t, x, y, yaw, gt_x, gt_y, gt_yaw`` (map frame), appended in time order."""

    def __init__(self) -> None:
        self._rows: list[tuple[float, ...]] = []

    def __len__(self) -> int:
        return len(self._rows)

    def add(self, t_s: float, estimate: Pose, truth: Pose | None = None) -> None:
        self._rows.append((t_s, *estimate, *(truth or NAN_POSE)))

    @property
    def array(self) -> FloatArray:
        if not self._rows:
            return np.zeros((0, 7))
        return np.array(self._rows, dtype=np.float64)

    def estimate_xy(self) -> FloatArray:
        return self.array[:, 1:3]

    def truth_xy(self) -> FloatArray:
        return self.array[:, 4:6]

    def path_length_m(self) -> float:
        """Along the truth where there is one (simulation), else along the estimate."""
        rows = self.array
        if rows.shape[0] and np.isfinite(rows[:, 4]).all():
            return path_length_m(rows[:, 4:6])
        return path_length_m(rows[:, 1:3])

    def csv(self) -> str:
        rows = self.array
        return trajectory_csv(rows[:, 0], rows[:, 1:4], rows[:, 4:7])


async def trace_trajectory(
    clock: Clock,
    estimator: PoseEstimator,
    trace: TrajectoryTrace,
    *,
    truth: Callable[[], Pose] | None = None,
    rate_hz: float = 5.0,
) -> None:
    """Sample the fused map pose (and the truth) every ``1 / rate_hz`` daemon seconds."""
    period_s = 1.0 / rate_hz
    next_s = clock.now()
    while True:
        pose = estimator.poses.map
        trace.add(clock.now(), (pose.x_m, pose.y_m, pose.yaw_rad), truth() if truth else None)
        next_s += period_s
        await clock.sleep_until(next_s)
