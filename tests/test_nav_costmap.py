"""Costmaps: inflation, unknown space, hazards, incremental refresh, the local window."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.sim.config import SimConfig
from drivers.sim.geometry import WorldGeometry
from drivers.sim.world import Duct, StartPose, World
from drivers.spec import RobotSpec
from ductd.nav.config import NavConfig
from ductd.nav.costmap import (
    COST_INSCRIBED,
    COST_LETHAL,
    COST_UNKNOWN,
    Costmap,
    GlobalCostmap,
    HazardLayer,
    LocalCostmap,
    MapPatch,
    _Box,
    build_costmap,
    inflate,
    scan_end_points,
)
from ductd.nav.planner import GridPlanner

from .navsim import Frames, scan_map

CONFIG = NavConfig()
RES = CONFIG.resolution_m


def corridor(width_m: float, length_m: float = 3.0, unknown_outside: bool = True) -> np.ndarray:
    """A trinary grid [iy, ix] of a straight corridor along x centred on y = 0, with
    one-cell walls, free inside, unknown (or free) outside; cell (0, 0) at (-0.5, -1.0)."""
    nx, ny = round(length_m / RES), round(2.0 / RES)
    ys = (np.arange(ny) + 0.5) * RES - 1.0
    grid = np.full((ny, nx), -1 if unknown_outside else 0, dtype=np.int8)
    inside = np.abs(ys) < width_m / 2
    grid[inside, :] = 0
    wall_rows = [int(np.argmax(inside)) - 1, int(len(inside) - np.argmax(inside[::-1]))]
    grid[wall_rows, :] = 100
    return grid


IX0, IY0 = round(-0.5 / RES), round(-1.0 / RES)


def test_inflation_is_lethal_inside_the_inscribed_radius_and_decays_beyond() -> None:
    d = np.array([0.0, 0.04, 0.08, 0.09, 0.12, 0.2, 0.3])
    cost = inflate(d, CONFIG)
    assert cost[0] == COST_LETHAL
    assert cost[1] == cost[2] == COST_INSCRIBED
    assert 0 < cost[3] < COST_INSCRIBED
    assert cost[3] > cost[4] > cost[5]  # decays away from the wall
    assert cost[6] == 0  # beyond inflation_radius_m


def test_corridor_centre_is_cheapest_and_wall_band_lethal() -> None:
    costmap = build_costmap(corridor(0.40), IX0, IY0, CONFIG)
    ys = np.arange(-0.19, 0.19, 0.01)
    cost = costmap.cost_at(np.column_stack([np.full_like(ys, 1.0), ys])).astype(int)
    centre = cost[np.argmin(np.abs(ys))]
    assert centre == cost.min()
    near_wall = np.abs(ys) > 0.2 - CONFIG.inscribed_radius_m + RES
    assert (cost[near_wall] >= COST_INSCRIBED).all()
    assert (cost[np.abs(ys) < 0.05] < COST_INSCRIBED).all()


def test_unknown_cells_are_not_traversable_and_the_map_edge_is_inflated() -> None:
    grid = corridor(0.40)
    grid[:, 30:] = -1  # the corridor is known only up to x = 1.0 m
    costmap = build_costmap(grid, IX0, IY0, CONFIG)
    assert costmap.cost_at([[1.5, 0.0]])[0] == COST_UNKNOWN
    # just before the edge: lethal because of the unknown cells, not because of a wall
    edge = np.array([[0.97, 0.0]])
    assert costmap.cost_at(edge)[0] >= COST_INSCRIBED
    assert costmap.clearance_at(edge, "wall")[0] > CONFIG.inscribed_radius_m
    lenient = CONFIG.model_copy(update={"inflate_unknown": False})
    assert build_costmap(grid, IX0, IY0, lenient).cost_at(edge)[0] < COST_INSCRIBED


def test_bad_trinary_input_is_refused_with_the_reason() -> None:
    with pytest.raises(ValueError, match="2-D"):
        build_costmap(np.zeros(5), 0, 0, CONFIG)
    with pytest.raises(ValueError, match=r"-1 .*0 .*100"):
        build_costmap(np.full((3, 3), 7), 0, 0, CONFIG)


def narrow_branch_world() -> World:
    return World(
        name="narrow",
        description="a 0.30 m duct with a 0.12 m branch",
        start=StartPose(0.3, 0.0, 0.0),
        ducts=(
            Duct(((0.0, 0.0), (4.0, 0.0)), 0.30, 0.30),
            Duct(((2.0, 0.0), (2.0, 1.2)), 0.12, 0.30),
        ),
        holes=(),
        bars=(),
        bumps=(),
        source="<test>",
    )


def test_a_branch_narrower_than_the_robot_is_lethal_in_the_scanned_map() -> None:
    world = narrow_branch_world()
    geometry = WorldGeometry(world)
    grid = scan_map(world, geometry, RobotSpec(), SimConfig(), seed=2)
    patch = MapPatch.from_grid(grid)
    costmap = build_costmap(patch.values, patch.ix0, patch.iy0, CONFIG)
    frames = Frames.of(world)
    branch = frames.to_map(np.column_stack([np.full(12, 2.0), np.linspace(0.25, 1.1, 12)]))
    main = frames.to_map(np.column_stack([np.linspace(0.5, 3.6, 20), np.zeros(20)]))
    assert (costmap.cost_at(branch) >= COST_INSCRIBED).all()
    assert (costmap.cost_at(main) < COST_INSCRIBED).mean() == 1.0
    planner = GridPlanner(CONFIG)
    assert planner.plan(costmap, main[0], main[-1]).ok
    result = planner.plan(costmap, main[0], branch[-1])
    assert not result.ok and "lethal" in result.reason


def test_hazard_marks_are_checked_and_merged() -> None:
    layer = HazardLayer(merge_m=0.02)
    with pytest.raises(ValueError, match="kind"):
        layer.mark("puddle", (0.0, 0.0), 0.05)
    with pytest.raises(ValueError, match="finite"):
        layer.mark("hole", (math.nan, 0.0), 0.05)
    with pytest.raises(ValueError, match="radius"):
        layer.mark("hole", (0.0, 0.0), -0.1)
    first = layer.mark("hole", (1.0, 0.0), 0.05, stamp_s=3.0)
    assert first is not None and first.stamp_s == 3.0
    assert layer.mark("hole", (1.01, 0.0), 0.05) is None  # the same hole
    assert layer.mark("bump", (1.01, 0.0), 0.05) is not None  # another kind
    assert len(layer) == 2 and layer.revision == 2
    assert layer.distance_m([[1.0, 0.2]])[0] == pytest.approx(0.14, abs=0.011)


def current(layer: GlobalCostmap) -> Costmap:
    costmap = layer.costmap()
    assert costmap is not None
    return costmap


def test_hazards_stay_lethal_when_the_laser_map_says_free() -> None:
    layer = HazardLayer()
    costmaps = GlobalCostmap(CONFIG, layer)
    grid = corridor(0.60)
    costmaps.paste(MapPatch(IX0, IY0, RES, grid))
    assert current(costmaps).cost_at([[1.0, 0.0]])[0] < COST_INSCRIBED
    layer.mark("hole", (1.0, 0.0), 0.05)
    assert current(costmaps).cost_at([[1.0, 0.0]])[0] == COST_LETHAL
    for _ in range(3):  # new scans of the same free floor: the hole stays
        costmaps.paste(MapPatch(IX0, IY0, RES, grid))
        assert current(costmaps).cost_at([[1.0, 0.0]])[0] == COST_LETHAL
        assert current(costmaps).cost_at([[1.0, 0.12]])[0] >= COST_INSCRIBED  # inflated


def test_pasting_windows_gives_the_same_costmap_as_one_build() -> None:
    grid = corridor(0.35, length_m=6.0)
    grid[5:15, 40:50] = 100  # an obstacle near one window's border
    whole = build_costmap(grid, IX0, IY0, CONFIG)
    pieces = GlobalCostmap(CONFIG, HazardLayer())
    pieces.paste(MapPatch(IX0, IY0, RES, grid[:, :45]))
    assert pieces.costmap() is pieces.costmap()  # unchanged: the same snapshot
    pieces.paste(MapPatch(IX0 + 45, IY0, RES, grid[:, 45:]))
    merged = current(pieces)
    # away from the grid's ends (beyond them the layer holds unknown cells, inflated)
    xs, ys = np.meshgrid(np.arange(-0.15, 5.2, 0.05), np.arange(-0.95, 0.95, 0.05))
    pts = np.column_stack([xs.ravel(), ys.ravel()])
    np.testing.assert_array_equal(merged.cost_at(pts), whole.cost_at(pts))


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_a_paste_works_out_only_what_changed_and_the_layers_are_as_rebuilt(seed: int) -> None:
    """Windows pasted over a map (some repeating it, some changing a few cells, one
    reaching past its edge): the costmap equals one whose every paste rebuilds the whole
    window; a paste that changes nothing keeps the same snapshot."""
    rng = np.random.default_rng(seed)
    grid = corridor(0.40, length_m=4.0)
    incremental = GlobalCostmap(CONFIG, HazardLayer())
    reference = GlobalCostmap(CONFIG, HazardLayer())
    for layer in (incremental, reference):
        layer.paste(MapPatch(IX0, IY0, RES, grid))
    for _ in range(6):
        ny, nx = grid.shape
        r0, c0 = int(rng.integers(0, ny - 4)), int(rng.integers(-3, nx - 4))
        h, w = int(rng.integers(4, ny - r0 + 1)), int(rng.integers(4, 24))
        window = np.full((h, w), -1, np.int8)
        inside = grid[r0 : r0 + h, max(c0, 0) : c0 + w]
        window[:, max(-c0, 0) : max(-c0, 0) + inside.shape[1]] = inside
        if rng.random() < 0.7:  # a few cells of news
            k = int(rng.integers(1, 4))
            window[rng.integers(0, h, k), rng.integers(0, w, k)] = rng.choice([-1, 0, 100], k)
        before = current(incremental)
        patch = MapPatch(IX0 + c0, IY0 + r0, RES, window)
        incremental.paste(patch)
        reference.paste(patch)
        reference._mark_dirty(_Box(IX0 + c0, IY0 + r0, IX0 + c0 + w, IY0 + r0 + h))
        after, full = current(incremental), current(reference)
        np.testing.assert_array_equal(after.cost, full.cost)
        np.testing.assert_array_equal(after.clearance_m, full.clearance_m)
        assert after.wall_clearance_m is not None and full.wall_clearance_m is not None
        np.testing.assert_array_equal(after.wall_clearance_m, full.wall_clearance_m)
        if c0 >= 0 and np.array_equal(window, grid[r0 : r0 + h, c0 : c0 + w]):
            assert after is before  # nothing changed: the planner's cache stays valid
        grid = np.full_like(grid, -1)
        grid[...] = incremental._trinary[
            IY0 - incremental._iy0 : IY0 - incremental._iy0 + grid.shape[0],
            IX0 - incremental._ix0 : IX0 - incremental._ix0 + grid.shape[1],
        ]


def test_floor_the_body_stood_on_is_free_in_every_later_paste() -> None:
    """The start pose with unknown floor behind it (the laser sees only ahead and aside):
    its cost is that of unknown space until the body's floor is marked, and stays low
    through later pastes and a full replace; an occupied cell under the marks stays."""
    grid = corridor(0.40)
    grid[:, : round(0.9 / RES)] = -1  # x < 0.4 never seen
    grid[17, 15] = 100  # a wall cell (x 0.25..0.30, y -0.15..-0.10) the marks must not clear
    layer = GlobalCostmap(CONFIG, HazardLayer())
    layer.paste(MapPatch(IX0, IY0, RES, grid))
    start = [[0.35, 0.0]]
    assert current(layer).cost_at(start)[0] == COST_UNKNOWN
    xs, ys = np.meshgrid(np.arange(0.22, 0.52, 0.02), np.arange(-0.14, 0.15, 0.02))
    layer.mark_floor(np.column_stack([xs.ravel(), ys.ravel()]))
    assert current(layer).cost_at(start)[0] < COST_INSCRIBED
    assert current(layer).cost_at([[0.27, -0.12]])[0] == COST_LETHAL  # the wall cell
    for update in (layer.paste, layer.replace):
        update(MapPatch(IX0, IY0, RES, grid))
        assert current(layer).cost_at(start)[0] < COST_INSCRIBED
        assert current(layer).cost_at([[0.1, 0.0]])[0] == COST_UNKNOWN  # never stood on


def test_a_patch_of_another_resolution_is_refused() -> None:
    with pytest.raises(ValueError, match="resolution"):
        GlobalCostmap(CONFIG, HazardLayer()).paste(MapPatch(0, 0, 0.1, np.zeros((4, 4), np.int8)))


def wall_points(half_width_m: float, x0: float = -1.5, x1: float = 1.5) -> np.ndarray:
    xs = np.arange(x0, x1, 0.004)
    return np.vstack(
        [
            np.column_stack([xs, np.full_like(xs, half_width_m)]),
            np.column_stack([xs, np.full_like(xs, -half_width_m)]),
        ]
    )


def test_local_costmap_measures_a_duct_to_the_millimetre() -> None:
    local = LocalCostmap(CONFIG, HazardLayer())
    local.add_points(0.0, wall_points(0.125), (0.0, 0.0))
    costmap = local.build((0.0, 0.0))
    centre = costmap.clearance_exact([[0.0, 0.0]])[0]
    assert centre == pytest.approx(0.125, abs=0.006)  # minus at most half a voxel
    assert costmap.cost_at([[0.0, 0.125]])[0] == COST_LETHAL
    assert costmap.cost_at([[0.0, 0.0]])[0] < COST_INSCRIBED  # a 0.25 m duct is passable
    assert costmap.cost_at([[0.0, 0.06]])[0] >= COST_INSCRIBED


def test_local_clearing_keeps_the_robots_surroundings_and_the_hazards() -> None:
    hazards = HazardLayer()
    local = LocalCostmap(CONFIG, hazards)
    local.add_points(0.0, wall_points(0.15), (0.0, 0.0))
    hazards.mark("bump", (0.5, 0.0), 0.05)
    before = local.point_count
    local.clear((0.0, 0.0), 0.5)
    assert 0 < local.point_count < before
    assert (np.hypot(*local.points().T) <= 0.5).all()
    costmap = local.build((0.0, 0.0))
    assert costmap.clearance_exact([[0.5, 0.0]])[0] == 0.0  # the hazard is still there


def test_the_local_window_remembers_a_wall_behind_a_robot_that_drove_off() -> None:
    """The end wall behind a robot that starts at a dead end, drives 2.5 m away and
    backs all the way into the corner again: the 240 degree scanner never sees it on
    the way back, so the local map must still hold it when the robot gets there (it
    turns there: the wall is what the rear swings towards)."""
    local = LocalCostmap(CONFIG, HazardLayer())
    end_wall = np.column_stack([np.full(31, -0.15), np.linspace(-0.15, 0.15, 31)])
    local.add_points(0.0, end_wall, (0.0, 0.0))
    for k, x in enumerate(np.arange(0.1, 2.51, 0.1)):  # side walls ahead, as it goes
        local.add_points(1.0 + k, wall_points(0.15, x, x + 2.0), (x, 0.0))
    costmap = local.build((0.0, 0.0))  # back at the corner, before any new scan
    assert costmap.clearance_exact([[0.0, 0.0]])[0] == pytest.approx(0.15, abs=0.006)


def test_local_points_move_with_the_map_frame() -> None:
    """A loop closure moves the map frame: the kept walls move rigidly with it."""
    local = LocalCostmap(CONFIG, HazardLayer())
    local.add_points(0.0, wall_points(0.15), (0.0, 0.0))
    before = local.points().copy()
    local.move_frame((0.10, -0.05, math.pi / 2))  # a quarter turn about the old origin
    moved = local.points()
    expected = np.column_stack([0.10 - before[:, 1], -0.05 + before[:, 0]])
    # the points are re-binned into 1 cm voxels, so compare the clouds both ways
    costmap = local.build((0.10, -0.05))
    assert np.abs(costmap.clearance_exact(expected)).max() <= 0.006
    assert abs(len(moved) - len(before)) <= 0.05 * len(before)
    # the walls ran along x at y = +-0.15; now along y at x = 0.10 -+ 0.15
    assert costmap.clearance_exact([[0.10, -0.05]])[0] == pytest.approx(0.15, abs=0.006)
    assert costmap.clearance_exact([[0.10, 0.30]])[0] == pytest.approx(0.15, abs=0.006)


def test_old_points_a_new_scan_sees_through_are_cleared() -> None:
    local = LocalCostmap(CONFIG, HazardLayer())
    ghost = np.array([[0.5, 0.0]])  # something once seen 0.5 m ahead
    local.add_points(0.0, ghost, (0.0, 0.0), origin_xy=(0.0, 0.0))
    angles = np.linspace(-0.3, 0.3, 101)  # the scanner's 6 mrad beam spacing
    far = np.column_stack([1.5 * np.cos(angles), 1.5 * np.sin(angles)])  # now seen past it
    local.add_points(0.1, far, (0.0, 0.0), origin_xy=(0.0, 0.0))
    d = np.hypot(local.points()[:, 0] - 0.5, local.points()[:, 1])
    assert d.min() > 0.5


def test_scan_smoothing_takes_the_noise_out_but_keeps_edges() -> None:
    rng = np.random.default_rng(4)
    angles = np.linspace(-1.0, 1.0, 600)
    true = 0.5 / np.cos(angles)  # a flat wall 0.5 m ahead
    true[300:320] = 2.0  # a gap: an edge on each side
    noisy = true + rng.normal(0.0, 0.01, true.shape)
    noisy[100] = np.nan
    raw = scan_end_points(noisy, angles, (0.0, 0.0, 0.0), smooth_beams=1)
    smooth = scan_end_points(noisy, angles, (0.0, 0.0, 0.0))
    on_wall = np.abs(smooth[:, 0] - 0.5) < 0.05
    assert np.std(smooth[on_wall, 0]) < np.std(raw[np.abs(raw[:, 0] - 0.5) < 0.05, 0]) / 2
    assert (np.abs(smooth[:, 0] - 2.0 * np.cos(angles[310])) < 0.2).sum() >= 10  # gap kept
    assert np.isfinite(smooth).all()
    with pytest.raises(ValueError, match="angles"):
        scan_end_points(noisy, angles[:-1], (0.0, 0.0, 0.0))


def test_an_unknown_speck_amid_free_space_does_not_block_the_duct() -> None:
    """One cell never settled by the laser in the middle of a 0.40 m duct: as unknown it
    narrowed the duct to a strip along the wall; with free cells all round it is free.
    A pocket touching a wall, or bigger than two cells, stays unknown."""
    from ductd.config import RobotConfig
    from ductd.nav.costmap import COST_UNKNOWN, build_costmap, unknown_specks

    config = NavConfig.for_robot(RobotConfig())
    grid = np.zeros((12, 40), dtype=np.int8)  # 0.60 m x 2 m at 5 cm, walls on rows 1, 10
    grid[:2] = 100
    grid[10:] = 100
    grid[5, 20] = -1  # the speck, on the centreline
    grid[2, 30] = -1  # beside the wall
    grid[5:7, 8:10] = -1  # a 4-cell pocket
    specks = unknown_specks(grid == -1, grid == 100, 2)
    assert specks[5, 20] and not specks[2, 30] and not specks[5:7, 8:10].any()
    cost = build_costmap(grid, 0, 0, config)
    centre = cost.centres_of([5], [20])
    assert int(cost.cost_at(centre)[0]) != COST_UNKNOWN
    assert float(cost.clearance_at(centre)[0]) > 0.1
    assert int(cost.cost_at(cost.centres_of([2], [30]))[0]) != 0
    assert int(cost.cost_at(cost.centres_of([5], [8]))[0]) == COST_UNKNOWN


def _smoothed_reference(
    ranges: np.ndarray, angles: np.ndarray, half: int, edge_jump_m: float = 0.06
) -> np.ndarray:
    """``scan_end_points``' smoothing written with NaN reductions over a window view."""
    valid = np.isfinite(ranges) & (ranges >= 0.02) & (ranges <= 5.6)
    r = np.where(valid, ranges, np.nan)
    windows = np.lib.stride_tricks.sliding_window_view(r, 2 * half + 1)
    count = np.isfinite(windows).sum(axis=1)
    with np.errstate(invalid="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        spread = np.nanmax(windows, axis=1) - np.nanmin(windows, axis=1)
        mean = np.nanmean(windows, axis=1)
        centre = r[half:-half]
        ok = np.isfinite(centre) & (count > half) & (spread <= edge_jump_m + 0.03 * centre)
    smoothed = np.full_like(r, np.nan)
    smoothed[half:-half] = np.where(ok, mean, centre)
    keep = np.isfinite(smoothed)
    return np.column_stack(
        [smoothed[keep] * np.cos(angles[keep]), smoothed[keep] * np.sin(angles[keep])]
    )


@settings(max_examples=60, deadline=None)
@given(
    st.lists(
        st.one_of(
            st.floats(0.0, 6.0),
            st.just(math.nan),
            st.just(math.inf),
        ),
        min_size=8,
        max_size=80,
    ),
    st.sampled_from([1, 2, 3]),
)
def test_scan_smoothing_matches_the_nan_reductions(values: list[float], half: int) -> None:
    ranges = np.asarray(values)
    angles = np.linspace(-1.0, 1.0, len(ranges))
    fast = scan_end_points(ranges, angles, (0.0, 0.0, 0.0), smooth_beams=2 * half + 1)
    np.testing.assert_array_equal(fast, _smoothed_reference(ranges, angles, half))


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_body_clearance_is_the_interpolated_clearance_zeroed_on_lethal_cells(seed: int) -> None:
    rng = np.random.default_rng(seed)
    local = LocalCostmap(CONFIG, HazardLayer())
    local.add_points(0.0, rng.uniform(-0.6, 0.6, (int(rng.integers(1, 60)), 2)), (0.0, 0.0))
    costmap = local.build((0.0, 0.0))
    pts = rng.uniform(-0.7, 0.7, (200, 2))  # some beyond the grid
    expected = costmap.clearance_at(pts)
    expected[costmap.cost_at(pts) == COST_LETHAL] = 0.0
    np.testing.assert_array_equal(costmap.body_clearance(pts), expected)
