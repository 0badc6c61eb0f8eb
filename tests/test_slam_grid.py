"""Occupancy grid: ray updates, growth, resolution, views."""

from __future__ import annotations

import numpy as np
import pytest

from ductd.slam.grid import (
    FREE,
    OCCUPIED,
    TILE_CELLS,
    UNKNOWN,
    GridConfig,
    OccupancyGrid,
    _counts,
    _ray_counts,
    ray_samples,
)


def _cell(grid: OccupancyGrid, x: float, y: float) -> float:
    ix, iy = grid.cells_of([x, y])[0]
    return float(grid.window(int(ix), int(iy), 1, 1).values[0, 0])


def test_beam_clears_its_path_and_marks_its_end() -> None:
    grid = OccupancyGrid()
    grid.insert_scan([0.0, 0.0], [[2.0, 0.0]], [True])
    cfg = grid.config
    assert _cell(grid, 2.0, 0.01) == pytest.approx(cfg.logodds_hit)
    for x in (0.1, 0.5, 1.0, 1.5, 1.9):
        assert _cell(grid, x, 0.01) == pytest.approx(cfg.logodds_miss)
    assert _cell(grid, 1.0, 0.5) == 0.0  # off the beam: untouched
    assert _cell(grid, 2.5, 0.01) == 0.0  # beyond the end: untouched


def test_no_return_beam_clears_but_does_not_mark() -> None:
    grid = OccupancyGrid()
    grid.insert_scan([0.0, 0.0], [[0.0, 1.0]], [False])
    assert _cell(grid, 0.01, 0.5) < 0.0
    assert _cell(grid, 0.01, 1.0) == 0.0


def test_each_cell_updated_once_per_scan_and_log_odds_clamped() -> None:
    grid = OccupancyGrid()
    angles = np.linspace(-0.01, 0.01, 50)  # 50 beams through the same cells
    ends = np.column_stack([2.0 * np.cos(angles), 2.0 * np.sin(angles)])
    grid.insert_scan([0.0, 0.0], ends, np.ones(50, bool))
    assert _cell(grid, 1.0, 0.0) == pytest.approx(grid.config.logodds_miss)
    for _ in range(30):
        grid.insert_scan([0.0, 0.0], [[2.0, 0.01]], [True])
    assert _cell(grid, 2.0, 0.01) == pytest.approx(grid.config.logodds_max)
    assert _cell(grid, 1.0, 0.01) == pytest.approx(grid.config.logodds_min)


def test_grid_grows_in_every_direction_with_tiles_only_where_seen() -> None:
    grid = OccupancyGrid()
    assert grid.memory_bytes == 0
    grid.insert_scan([0.0, 0.0], [[1.0, 0.0]], [True])
    first = grid.tile_count
    for end in ([-50.0, 0.0], [0.0, -30.0], [40.0, 40.0]):
        grid.insert_scan([0.0, 0.0], [end], [True])
        assert _cell(grid, end[0], end[1]) > 0.0
    assert grid.tile_count > first
    ix0, iy0, ix1, iy1 = grid.bounds_cells()
    box_tiles = (ix1 - ix0) * (iy1 - iy0) / TILE_CELLS**2
    assert grid.tile_count < 0.2 * box_tiles  # thin rays: a fraction of the bounding box
    assert grid.memory_bytes == grid.tile_count * TILE_CELLS**2 * 4


@pytest.mark.parametrize("resolution_m", [0.01, 0.025, 0.05, 0.10])
def test_resolution_sets_the_cell_size(resolution_m: float) -> None:
    grid = OccupancyGrid(GridConfig(resolution_m=resolution_m))
    grid.insert_scan([0.0, 0.0], [[1.0, 0.3]], [True])
    win = grid.full_window()
    occupied = np.argwhere(win.values > 0)
    assert len(occupied) == 1
    iy, ix = occupied[0]
    assert (win.ix0 + ix) * resolution_m <= 1.0 < (win.ix0 + ix + 1) * resolution_m
    assert (win.iy0 + iy) * resolution_m <= 0.3 < (win.iy0 + iy + 1) * resolution_m


def test_resolution_out_of_range_is_refused() -> None:
    with pytest.raises(ValueError, match="resolution_m"):
        GridConfig(resolution_m=0.2)


def test_trinary_and_probability_views() -> None:
    grid = OccupancyGrid()
    for _ in range(5):  # free needs 4 misses: 4 * -0.4 -> p = 0.17
        grid.insert_scan([0.0, 0.0], [[1.0, 0.02]], [True])
    win = grid.window(-5, -5, 40, 10)
    tri = grid.trinary(win)
    prob = grid.probability(win)
    assert set(np.unique(tri)) == {UNKNOWN, FREE, OCCUPIED}
    assert prob[tri == UNKNOWN].max() == pytest.approx(0.5)
    assert prob[tri == OCCUPIED].min() > 0.65
    assert prob[tri == FREE].max() < 0.196


def test_non_finite_end_points_are_ignored() -> None:
    grid = OccupancyGrid()
    grid.insert_scan([0.0, 0.0], [[np.nan, 1.0], [np.inf, 0.0], [1.0, 0.0]], [True, True, True])
    assert grid.tile_count >= 1
    assert np.isfinite(grid.full_window().values).all()


def test_far_tiles_are_dropped() -> None:
    grid = OccupancyGrid()
    grid.insert_scan([0.0, 0.0], [[1.0, 0.0]], [True])
    grid.insert_scan([40.0, 0.0], [[41.0, 0.0]], [True])
    before = grid.tile_count
    assert grid.drop_tiles_beyond([40.0, 0.0], 5.0) > 0
    assert grid.tile_count < before
    assert _cell(grid, 41.0, 0.0) > 0.0


@pytest.mark.parametrize("step_cells", [1.0, 0.5])
def test_the_fused_ray_counts_count_the_ray_samples(step_cells: float) -> None:
    """``insert_scan`` clears with ``_ray_counts``: exactly the ray samples, per cell."""
    rng = np.random.default_rng(2)
    res = 0.05
    for _ in range(20):
        origin = rng.uniform(-3.0, 3.0, 2)
        angles = rng.uniform(-np.pi, np.pi, 300)
        reach = rng.uniform(0.0, 6.0, 300)
        reach[:5] = 0.0  # beams of no length
        ends = origin + np.column_stack([reach * np.cos(angles), reach * np.sin(angles)])
        lo = np.floor(np.minimum(ends.min(axis=0), origin) / res).astype(np.int64) - 1
        hi = np.floor(np.maximum(ends.max(axis=0), origin) / res).astype(np.int64) + 2
        nx, ny = int(hi[0] - lo[0]), int(hi[1] - lo[1])
        samples = ray_samples(origin, ends, step_cells, res, res * 0.5)
        expected = _counts(samples, lo, nx, ny, res)
        got = _ray_counts(origin, ends, step_cells, res, res * 0.5, lo, nx, ny)
        assert expected.any()
        assert np.array_equal(got, expected)


@pytest.mark.parametrize("share", [0.0, 0.1])
def test_short_readings_among_many_beams_beside_a_wall_are_noise(share: float) -> None:
    """A laser 0.125 m from a wall at y = 0.125 (mid-cell), scanned 200 times with 1 cm
    range noise. Some 60 beams per cell end on the wall beside it, and in many scans one
    of them ends short, in the row of cells in front of the wall. Counted as hits
    (share 0: any hit marks the cell) they leave that row occupied in places; with a
    10 % share of the beams reaching the cell it stays free. The wall row is occupied."""
    rng = np.random.default_rng(4)
    grid = OccupancyGrid(GridConfig(hit_min_share=share))
    angles = np.radians(np.arange(20.0, 160.0, 0.352))
    for _ in range(200):
        ranges = 0.125 / np.sin(angles) + rng.normal(0.0, 0.01, angles.size)
        ends = np.column_stack([ranges * np.cos(angles), ranges * np.sin(angles)])
        grid.insert_scan([0.0, 0.0], ends, np.ones(angles.size, dtype=bool))
    window = grid.full_window()
    rows = grid.trinary(window)
    ix = np.arange(-4, 4) - window.ix0  # x -0.2 .. 0.2
    front, wall = rows[1 - window.iy0, ix], rows[2 - window.iy0, ix]
    assert (wall == OCCUPIED).all()
    if share:
        assert (front == FREE).all()
    else:
        assert (front == OCCUPIED).any()


def test_a_grid_taken_with_other_settings_keeps_its_cells_and_updates_by_the_new_ones() -> None:
    grid = OccupancyGrid()
    grid.insert_scan([0.0, 0.0], [[1.0, 0.0]], [True])
    live = grid.with_config(GridConfig(hit_min_share=0.1))
    assert live.config.hit_min_share == 0.1 and grid.config.hit_min_share == 0.0
    assert _cell(live, 1.0, 0.01) == _cell(grid, 1.0, 0.01) > 0.0
    live.insert_scan([0.0, 0.0], [[0.0, 1.0]], [True])  # the copy's cells are its own
    assert _cell(grid, 0.01, 1.0) == 0.0 < _cell(live, 0.01, 1.0)
    with pytest.raises(ValueError, match=r"0\.05 m grid as a 0\.1 m"):
        grid.with_config(GridConfig(resolution_m=0.1))
