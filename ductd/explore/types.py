"""What an explorer decides, and the interface every explorer offers the daemon.

An explorer is asked, while the robot stands still between two navigation goals (the
behaviour's Snooze state), where to go next: ``decide(map, pose, now_s)`` returns a
``Goal`` (a map-frame point the navigation should reach) or ``Complete`` (nothing left
to explore; the behaviour then drives home). What happened on the way is reported back:
``report_failure`` when navigation could not reach a goal, ``report_dead_end`` when the
branch ends where the robot stands (a bumper contact, a hole under the arm),
``report_hazard`` for every hazard the arm found. ``summary()`` gives the counts for the
mission report.

The map is either the SLAM ``OccupancyGrid`` itself or a ``TrinaryWindow`` (a dense
int8 copy of part of it with the ROS convention -1 unknown, 0 free, 100 occupied).
Explorers are plain synchronous objects: no clock reads, no I/O.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import numpy as np
import numpy.typing as npt

from ..slam.grid import FREE, OCCUPIED, UNKNOWN, GridWindow, OccupancyGrid

Int8Array = npt.NDArray[np.int8]

#: The robot of DESIGN.md: 0.16 m wide (the explorers never send it where it cannot fit).
ROBOT_WIDTH_M = 0.16


@dataclass(frozen=True, slots=True)
class Goal:
    """Go to ``(x_m, y_m)`` in the map frame; ``reason`` says why, ``branch_id`` which branch.

    ``yaw_rad``, when set, asks the robot to face that way once there: a frontier right
    beside the robot (behind it at the start) is seen by turning, not by driving.
    """

    x_m: float
    y_m: float
    reason: str
    branch_id: int
    yaw_rad: float | None = None  # face this way on arrival (to look at something), if set

    def __post_init__(self) -> None:
        if not (math.isfinite(self.x_m) and math.isfinite(self.y_m)):
            raise ValueError(f"goal position must be finite, got ({self.x_m}, {self.y_m})")
        if self.yaw_rad is not None and not math.isfinite(self.yaw_rad):
            raise ValueError(f"goal yaw must be finite or None, got {self.yaw_rad}")

    @property
    def xy(self) -> tuple[float, float]:
        return (self.x_m, self.y_m)


@dataclass(frozen=True, slots=True)
class Complete:
    """Exploration is over; ``reason`` says why (stack empty, no frontier left, ...)."""

    reason: str


Decision = Goal | Complete


@dataclass(frozen=True, slots=True)
class TrinaryWindow:
    """Cells ``ix0 .. ix0 + nx``, ``iy0 .. iy0 + ny`` of the map: ``values[iy - iy0, ix - ix0]``.

    Values follow ``ductd.slam.grid``: ``UNKNOWN`` (-1), ``FREE`` (0), ``OCCUPIED`` (100).
    """

    ix0: int
    iy0: int
    resolution_m: float
    values: Int8Array

    def __post_init__(self) -> None:
        if not (0.005 <= self.resolution_m <= 0.5):
            raise ValueError(f"resolution_m must be 0.005..0.5 m, got {self.resolution_m}")
        values = np.asarray(self.values)
        if values.ndim != 2:
            raise ValueError(f"values must be a 2-D [iy, ix] array, got shape {values.shape}")
        if values.dtype != np.int8:
            raise ValueError(f"values must be int8 (-1/0/100), got {values.dtype}")
        bad = ~np.isin(values, (UNKNOWN, FREE, OCCUPIED))
        if bad.any():
            iy, ix = np.argwhere(bad)[0]
            raise ValueError(
                f"values must be -1, 0 or 100; cell [{iy}, {ix}] holds {int(values[iy, ix])}"
            )

    @classmethod
    def of(cls, grid: OccupancyGrid, window: GridWindow) -> TrinaryWindow:
        return cls(window.ix0, window.iy0, window.resolution_m, grid.trinary(window))

    @property
    def shape(self) -> tuple[int, int]:
        ny, nx = self.values.shape
        return (int(ny), int(nx))

    @property
    def origin_xy(self) -> tuple[float, float]:
        """Map-frame coordinates of the lower-left corner of cell ``[0, 0]``."""
        return (self.ix0 * self.resolution_m, self.iy0 * self.resolution_m)

    def crop(self, ix0: int, iy0: int, nx: int, ny: int) -> TrinaryWindow:
        """Cells ``ix0 .. ix0 + nx`` x ``iy0 .. iy0 + ny``; cells outside this window unknown."""
        out = np.full((ny, nx), UNKNOWN, dtype=np.int8)
        my, mx = self.shape
        sx0, sy0 = max(ix0, self.ix0), max(iy0, self.iy0)
        sx1, sy1 = min(ix0 + nx, self.ix0 + mx), min(iy0 + ny, self.iy0 + my)
        if sx0 < sx1 and sy0 < sy1:
            out[sy0 - iy0 : sy1 - iy0, sx0 - ix0 : sx1 - ix0] = self.values[
                sy0 - self.iy0 : sy1 - self.iy0, sx0 - self.ix0 : sx1 - self.ix0
            ]
        return TrinaryWindow(ix0, iy0, self.resolution_m, out)


MapSource = OccupancyGrid | TrinaryWindow


def window_of(
    source: MapSource, centre_xy: tuple[float, float], half_size_m: float
) -> TrinaryWindow:
    """A square trinary window around a map point, from a grid or a larger window."""
    res = source.resolution_m
    half = math.ceil(half_size_m / res)
    ix = math.floor(centre_xy[0] / res)
    iy = math.floor(centre_xy[1] / res)
    if isinstance(source, OccupancyGrid):
        return TrinaryWindow.of(
            source, source.window(ix - half, iy - half, 2 * half + 1, 2 * half + 1)
        )
    return source.crop(ix - half, iy - half, 2 * half + 1, 2 * half + 1)


def whole_map(source: MapSource) -> TrinaryWindow:
    """Everything known: the grid's touched tiles, or the window itself."""
    if isinstance(source, OccupancyGrid):
        return TrinaryWindow.of(source, source.full_window())
    return source


def check_pose(pose_xy_yaw: Any) -> tuple[float, float, float]:
    """``(x_m, y_m, yaw_rad)`` as floats; a clear error for anything else."""
    try:
        x, y, yaw = (float(v) for v in pose_xy_yaw)
    except (TypeError, ValueError):
        raise ValueError(f"pose must be (x_m, y_m, yaw_rad), got {pose_xy_yaw!r}") from None
    if not all(math.isfinite(v) for v in (x, y, yaw)):
        raise ValueError(f"pose must be finite, got ({x}, {y}, {yaw})")
    return (x, y, yaw)


def check_map(source: Any) -> MapSource:
    if not isinstance(source, OccupancyGrid | TrinaryWindow):
        raise TypeError(
            f"map must be an OccupancyGrid or a TrinaryWindow, got {type(source).__name__}"
        )
    return source


@runtime_checkable
class Explorer(Protocol):
    """What the daemon's explorer task calls (Map Edge and the frontier baseline)."""

    def decide(
        self, grid: MapSource, pose_xy_yaw: tuple[float, float, float], now_s: float
    ) -> Decision:
        """The next goal, or ``Complete``; ``pose_xy_yaw`` in the map frame."""
        ...

    def report_failure(self, goal: Goal, reason: str) -> None:
        """Navigation could not reach ``goal``: never send it there again."""
        ...

    def report_dead_end(self, x_m: float, y_m: float, reason: str) -> None:
        """The branch ends at ``(x_m, y_m)`` (bumper contact, hole, low bar)."""
        ...

    def report_hazard(self, kind: str, x_m: float, y_m: float) -> None:
        """The arm found a hazard (``hole``, ``bar``, ``bump``) at ``(x_m, y_m)``."""
        ...

    def summary(self) -> dict[str, Any]:
        """Counts for the report: goals, dead ends, branches, ..."""
        ...


HAZARD_KINDS = ("hole", "bar", "bump")


def check_hazard(kind: str, x_m: float, y_m: float) -> tuple[str, float, float]:
    if kind not in HAZARD_KINDS:
        raise ValueError(f"hazard kind must be one of {HAZARD_KINDS}, got {kind!r}")
    x, y = float(x_m), float(y_m)
    if not (math.isfinite(x) and math.isfinite(y)):
        raise ValueError(f"hazard position must be finite, got ({x_m}, {y_m})")
    return kind, x, y
