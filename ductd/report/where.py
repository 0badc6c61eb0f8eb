"""Where was this filmed: the map cut into square regions, each with its video spans.

A region is a ``cell_m`` square of the map frame (region ``(i, j)`` spans
``[i * cell_m, (i + 1) * cell_m)`` in x, likewise in y, so the page's script finds the
region of a click with two ``floor`` divisions). Its spans are the frames taken while
the robot was within ``radius_m`` of the region's centre (:func:`~ductd.video.index.
filmed_near_many`). Only the regions near some frame's pose are examined: every frame's
region and its neighbours out to ``radius_m``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from ..video.index import FilmedSpan, FrameIndex, Trajectory, filmed_near_many, frame_poses

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]


@dataclass(frozen=True)
class FilmedRegions:
    cell_m: float
    radius_m: float
    cells: IntArray  # (K, 2) region indices (i, j), each filmed at least once
    spans: list[list[FilmedSpan]]  # K lists, in time order

    @property
    def centres(self) -> FloatArray:
        return (self.cells.astype(np.float64) + 0.5) * self.cell_m


def filmed_regions(
    index: FrameIndex, traj: Trajectory, *, cell_m: float = 0.5, radius_m: float = 0.5
) -> FilmedRegions:
    if cell_m <= 0 or radius_m <= 0:
        raise ValueError("cell_m and radius_m must be positive")
    poses = frame_poses(index, traj)
    xy = poses[np.isfinite(poses[:, :2]).all(axis=1), :2]
    if xy.size == 0:
        return FilmedRegions(cell_m, radius_m, np.zeros((0, 2), np.int64), [])
    own = np.unique(np.floor(xy / cell_m).astype(np.int64), axis=0)
    reach = math.ceil(radius_m / cell_m)
    steps = np.arange(-reach, reach + 1)
    offsets = np.stack(np.meshgrid(steps, steps, indexing="ij"), axis=-1).reshape(-1, 2)
    candidates = np.unique((own[:, None, :] + offsets[None, :, :]).reshape(-1, 2), axis=0)
    centres = (candidates.astype(np.float64) + 0.5) * cell_m
    spans = filmed_near_many(index, poses, centres, radius_m)
    keep = np.array([bool(s) for s in spans], dtype=bool)
    return FilmedRegions(
        cell_m, radius_m, candidates[keep], [s for s, k in zip(spans, keep, strict=True) if k]
    )
