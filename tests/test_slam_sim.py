"""SLAM in the daemon, in the simulated ducts with the default (realistic) slip and noise.

The whole daemon runs in fast-forward (``tests/simff.py``: the drive steers on ground
truth from inside the daemon's event loop; mapping never sees the truth):

* out and back along the featureless straight duct (``straight40.toml``; the full 40 m
  is ``benchmarks/bench_straight_duct.py``, here 12 m): the fused pose ends within 1 %
  of the distance travelled, the walls hold it across the duct and in heading all the
  way (the odometry alone drifts across), and no false closure slides it along the duct;
* around the loop of ``loop.toml``: the loop closes (corrections applied) and the final
  map has no doubled walls: its occupied cells, in the world frame through the start
  pose, lie along the world's true walls in one line each, within 3 cells of them.
"""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
import pytest

from drivers.sim.geometry import WorldGeometry
from drivers.sim.world import load_world
from ductd.bus import topics
from ductd.slam.mapio import PGM_OCCUPIED, read_pgm

from .drives import LOOP_ROUTE, OutAndBack, Route, travelled_m, wall_distances
from .simff import run_fast

ROOT = Path(__file__).resolve().parent.parent
WORLDS = ROOT / "configs" / "worlds"

pytestmark = pytest.mark.slow


def _wrap(angle: float) -> float:
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


def _at(stamps: np.ndarray, t_s: float) -> int:
    return min(int(np.searchsorted(stamps, t_s)), stamps.size - 1)


def test_straight_duct_out_and_back_ends_within_one_percent() -> None:
    drive = OutAndBack(12.0)
    run = run_fast(
        WORLDS / "straight40.toml",
        drive,
        lambda: drive.phase == "done",
        max_duration_s=400.0,
        daemon_options={"mapping": True, "interlock": False},  # a scripted drive
    )
    assert drive.phase == "done"
    truth, fused, odom = run.of("sim/pose"), run.of("pose"), run.of("odom")
    travelled = travelled_m(truth)
    assert travelled == pytest.approx(24.0, abs=0.5)
    end_error = math.hypot(fused[-1].x_m - truth[-1].x_m, fused[-1].y_m - truth[-1].y_m)
    assert end_error <= 0.01 * travelled
    stamps = np.array([p.stamp_s for p in truth])
    across, heading, odom_across = [], [], []
    for f, o in zip(fused[5:], odom[5:], strict=False):
        t = truth[_at(stamps, f.stamp_s)]
        # in the duct's frame (its axis is the map's x axis), whichever way the robot faces
        across.append(abs(f.y_m - t.y_m))
        heading.append(abs(_wrap(f.yaw_rad - t.yaw_rad)))
        odom_across.append(abs(o.y_m - t.y_m))
    assert max(across) < 0.05
    assert max(heading) < 0.05
    assert max(odom_across) > 2.0 * max(across)  # the walls did that, not the wheels
    counters = run.result.counters
    assert counters["slam_scans"] > 0.95 * len(run.of("sim/pose"))
    assert counters["slam_matched"] > 0.99 * counters["slam_scans"]


def _occupied_world_xy(map_dir: Path, start: tuple[float, float, float]) -> np.ndarray:
    """Centres of the occupied cells of ``map.pgm`` in the world frame (map = start pose)."""
    image = read_pgm(map_dir / "map.pgm")[::-1]  # row 0 = lowest y
    yaml = (map_dir / "map.yaml").read_text()
    resolution = float(re.search(r"resolution: ([-\d.]+)", yaml).group(1))  # type: ignore[union-attr]
    origin = re.search(r"origin: \[([-\d.]+), ([-\d.]+)", yaml)
    assert origin is not None
    rows, cols = np.nonzero(image == PGM_OCCUPIED)
    x = float(origin.group(1)) + (cols + 0.5) * resolution
    y = float(origin.group(2)) + (rows + 0.5) * resolution
    c, s = math.cos(start[2]), math.sin(start[2])
    return np.column_stack([start[0] + c * x - s * y, start[1] + s * x + c * y])


def doubled_walls(
    cells_xy: np.ndarray, walls: np.ndarray, chunk_m: float = 1.0, bin_m: float = 0.05
) -> int:
    """How many 1 m stretches of the true walls have their mapped cells in two parallel
    lines at least 0.15 m apart (a wall mapped twice, as an unclosed loop leaves it): the
    cells near a wall (within 0.3 m, nearest to it, not within 0.3 m of its ends where
    the next wall's cells are as near) binned by their offset across it, in groups
    separated by two empty bins or more; a second group with at least half the cells of
    the largest (and 6) is a second line. A wall mapped thick, a little off or tilted is
    one group; stray cells are few."""
    count = 0
    a, b = walls[:, :2], walls[:, 2:]
    ab = b - a
    length = np.hypot(ab[:, 0], ab[:, 1])
    rel = cells_xy[:, None, :] - a[None, :, :]
    t = np.clip(np.sum(rel * ab, axis=2) / np.maximum(length**2, 1e-12), 0.0, 1.0)
    nearest = a + t[..., None] * ab
    dist = np.hypot(*(cells_xy[:, None, :] - nearest).transpose(2, 0, 1))
    owner = np.argmin(dist, axis=1)
    for k in range(walls.shape[0]):
        mine = (owner == k) & (dist[np.arange(len(cells_xy)), k] < 0.3)
        if mine.sum() < 8:
            continue
        normal = np.array([-ab[k, 1], ab[k, 0]]) / length[k]
        along = t[mine, k] * length[k]
        across = rel[mine, k] @ normal
        inner = (along >= 0.3) & (along <= length[k] - 0.3)
        for start in np.arange(0.0, length[k], chunk_m):
            here = across[inner & (along >= start) & (along < start + chunk_m)]
            bins = np.bincount(np.floor((here + 0.3) / bin_m).astype(int), minlength=13)
            groups, run, empty = [], 0, 0
            for n in [*bins, 0, 0]:
                empty = 0 if n else empty + 1
                run += int(n)
                if empty == 2 and run:
                    groups.append(run)
                    run = 0
            groups.sort(reverse=True)
            count += int(len(groups) >= 2 and groups[1] >= max(6, 0.5 * groups[0]))
    return count


def test_the_doubled_wall_check_sees_a_wall_mapped_twice() -> None:
    walls = np.array([[0.0, 0.0, 4.0, 0.0]])
    x = np.arange(0.025, 4.0, 0.05)
    thick = np.column_stack([np.concatenate([x, x]), np.concatenate([0 * x, 0 * x + 0.05])])
    tilted = np.column_stack([x, 0.03 * x])
    assert doubled_walls(thick, walls) == 0 and doubled_walls(tilted, walls) == 0
    ghost = np.column_stack([x[x > 2.0], np.full((x > 2.0).sum(), 0.2)])
    assert doubled_walls(np.vstack([thick, ghost]), walls) == 2


def test_loop_world_closes_its_loop_without_doubled_walls(tmp_path: Path) -> None:
    world_path = WORLDS / "loop.toml"
    drive = Route(LOOP_ROUTE)
    run = run_fast(
        world_path,
        drive,
        lambda: drive.done,
        max_duration_s=600.0,
        record=[topics.SIM_POSE, topics.POSE],
        # the scripted route brushes the arm against the junction's far wall
        daemon_options={"mapping": True, "map_dir": tmp_path, "interlock": False},
    )
    assert drive.done
    counters = run.result.counters
    assert counters["slam_loops"] >= 1
    truth, fused = run.of("sim/pose")[-1], run.of("pose")[-1]
    assert math.hypot(fused.x_m - truth.x_m, fused.y_m - truth.y_m) < 0.1
    world = load_world(world_path)
    occupied = _occupied_world_xy(tmp_path, (world.start.x, world.start.y, world.start.yaw))
    assert occupied.shape[0] > 800  # about 23 m of walls on both sides
    walls = WorldGeometry(world).walls
    assert doubled_walls(occupied, walls) == 0
    # and every wall where it is: within 3 cells (the lap's own distortion is 1-2 cells)
    assert np.mean(wall_distances(occupied, walls) > 0.15) < 0.02
    assert (tmp_path / "poses.txt").exists() and (tmp_path / "map.png").exists()
