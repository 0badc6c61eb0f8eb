"""How well a simulated mission did: pure functions over the map, the trajectory and the world.

These read the simulation's truth (the world's geometry, the true trajectory) and so are
used only by ``ductd sim`` and the benchmarks, never by the robot's decisions.

Explored fraction: the share of the reachable duct floor (``WorldGeometry.reachable_floor``
for the robot's width, so branches it cannot enter and floor beyond holes and low bars do
not count) that the final map holds as free. A map cell holding a wall also covers up to
one cell of floor beside it, which no map at that resolution can call free; so the floor
is first eroded by one cell at the walls, and the remainder is sampled on a fine lattice
(a quarter cell), each sample looked up in the map (map frame = start pose).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import shapely
from shapely.geometry.base import BaseGeometry

from ..slam.grid import FREE, OccupancyGrid

FloatArray = npt.NDArray[np.float64]


def world_to_map(xy_world: FloatArray, start_xyyaw: tuple[float, float, float]) -> FloatArray:
    """World-frame points (n, 2) in the map frame (origin and x axis = the start pose)."""
    sx, sy, syaw = start_xyyaw
    c, s = math.cos(syaw), math.sin(syaw)
    d = np.asarray(xy_world, dtype=np.float64) - (sx, sy)
    return np.column_stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]])


def floor_samples(floor: BaseGeometry, resolution_m: float) -> FloatArray:
    """Lattice points (n, 2) every quarter cell inside ``floor`` eroded by one cell."""
    core = floor.buffer(-resolution_m, join_style="mitre")
    if core.is_empty:
        return np.zeros((0, 2))
    step = resolution_m / 4.0
    x0, y0, x1, y1 = core.bounds
    xs = np.arange(x0 + step / 2, x1, step)
    ys = np.arange(y0 + step / 2, y1, step)
    gx, gy = np.meshgrid(xs, ys)
    inside = shapely.contains_xy(core, gx, gy)
    return np.column_stack([gx[inside], gy[inside]])


def explored_fraction(
    grid: OccupancyGrid,
    floor_world: BaseGeometry,
    start_xyyaw: tuple[float, float, float],
) -> float:
    """Share of the reachable floor (world frame) that ``grid`` (map frame) holds as free."""
    samples = floor_samples(floor_world, grid.resolution_m)
    if samples.shape[0] == 0:
        return 1.0
    cells = grid.cells_of(world_to_map(samples, start_xyyaw))
    window = grid.full_window()
    if window.values.size == 0:
        return 0.0
    trinary = grid.trinary(window)
    ix = cells[:, 0] - window.ix0
    iy = cells[:, 1] - window.iy0
    ny, nx = trinary.shape
    inside = (ix >= 0) & (ix < nx) & (iy >= 0) & (iy < ny)
    free = np.zeros(samples.shape[0], dtype=bool)
    free[inside] = trinary[iy[inside], ix[inside]] == FREE
    return float(free.mean())


@dataclass(frozen=True)
class PoseError:
    """How far estimated poses are from the true ones (the same instants)."""

    poses: int
    mean_m: float  # position error
    p95_m: float
    max_m: float
    heading_rms_rad: float
    jitter_rms_m: float  # rms change of the position error from one pose to the next

    def line(self) -> str:
        return (
            f"pose error mean {1000 * self.mean_m:.1f} mm, p95 {1000 * self.p95_m:.1f} mm, "
            f"max {1000 * self.max_m:.1f} mm; heading rms "
            f"{1000 * self.heading_rms_rad:.2f} mrad; jitter rms "
            f"{1000 * self.jitter_rms_m:.2f} mm ({self.poses} poses)"
        )


def pose_error(estimate: FloatArray, truth: FloatArray) -> PoseError:
    """``PoseError`` of poses (n, 3) against the truth (n, 3); rows with a NaN are left
    out. Headings are compared modulo a turn."""
    est = np.asarray(estimate, dtype=np.float64).reshape(-1, 3)
    true = np.asarray(truth, dtype=np.float64).reshape(-1, 3)
    if est.shape != true.shape:
        raise ValueError(f"{est.shape[0]} estimated poses against {true.shape[0]} true ones")
    keep = np.isfinite(est).all(axis=1) & np.isfinite(true).all(axis=1)
    if not keep.any():
        raise ValueError("no pose with both an estimate and the truth")
    d = est[keep, :2] - true[keep, :2]
    e = np.hypot(d[:, 0], d[:, 1])
    turn = np.angle(np.exp(1j * (est[keep, 2] - true[keep, 2])))
    step = np.hypot(*np.diff(d, axis=0).T) if d.shape[0] > 1 else np.zeros(1)
    return PoseError(
        poses=int(keep.sum()),
        mean_m=float(e.mean()),
        p95_m=float(np.percentile(e, 95)),
        max_m=float(e.max()),
        heading_rms_rad=float(np.sqrt(np.mean(turn**2))),
        jitter_rms_m=float(np.sqrt(np.mean(step**2))),
    )


def footprint_points(
    front_m: float, rear_m: float, width_m: float, resolution_m: float, inset_m: float = 0.01
) -> FloatArray:
    """Points (n, 2) every half cell over the robot's body rectangle (base_link frame),
    ``inset_m`` inside its edges: the floor the robot stands on."""
    step = resolution_m / 2.0
    xs = np.arange(-rear_m + inset_m, front_m - inset_m + 1e-9, step)
    ys = np.arange(-width_m / 2.0 + inset_m, width_m / 2.0 - inset_m + 1e-9, step)
    gx, gy = np.meshgrid(xs, ys)
    return np.column_stack([gx.ravel(), gy.ravel()])


def mark_footprints(grid: OccupancyGrid, poses: FloatArray, body_xy: FloatArray) -> None:
    """Mark the floor under the robot at every pose (n, 3) free in ``grid``."""
    poses = np.asarray(poses, dtype=np.float64).reshape(-1, 3)
    poses = poses[np.isfinite(poses).all(axis=1)]
    if poses.shape[0] == 0:
        return
    c, s = np.cos(poses[:, 2]), np.sin(poses[:, 2])
    x = poses[:, 0, None] + c[:, None] * body_xy[None, :, 0] - s[:, None] * body_xy[None, :, 1]
    y = poses[:, 1, None] + s[:, None] * body_xy[None, :, 0] + c[:, None] * body_xy[None, :, 1]
    grid.mark_free(np.column_stack([x.ravel(), y.ravel()]))


def mark_body_floor(
    grid: OccupancyGrid, poses: FloatArray, front_m: float, rear_m: float, width_m: float
) -> None:
    """Mark free in ``grid`` the floor a body of this size stood on at every pose (n, 3),
    as a mission's final map is scored."""
    mark_footprints(grid, poses, footprint_points(front_m, rear_m, width_m, grid.resolution_m))


def path_length_m(xy: FloatArray) -> float:
    """Length of a polyline (n, 2)."""
    xy = np.asarray(xy, dtype=np.float64)
    if xy.shape[0] < 2:
        return 0.0
    return float(np.hypot(*np.diff(xy, axis=0).T).sum())


def trajectory_csv(
    t_s: FloatArray, estimate: FloatArray, truth: FloatArray
) -> str:  # fmt: skip
    """``t,x,y,yaw,gt_x,gt_y,gt_yaw`` rows (both poses in the map frame)."""
    rows = np.column_stack([t_s, estimate, truth])
    lines = ["t,x,y,yaw,gt_x,gt_y,gt_yaw"]
    lines += [",".join(f"{v:.4f}" for v in row) for row in rows]
    return "\n".join(lines) + "\n"
