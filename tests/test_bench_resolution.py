"""``ductd bench resolution`` (the seed paper's Figure 13 in simulation): the map view at
another resolution, the join of decisions, transitions and truth into goal rows, the
aggregation, the arguments, and a short study through the command line."""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from ductd.behaviour.fsm import State, Transition
from ductd.cli import main
from ductd.mission.resolution import (
    BLUE,
    RED,
    DecisionRecord,
    GoalRow,
    ResampledGrid,
    RunRecord,
    RunSpec,
    covered_cells,
    goal_rows,
    map_view_at,
    nav_config_at,
    nice_ticks,
    parse_resolutions,
    plan_runs,
    summarise,
)
from ductd.nav.config import NavConfig
from ductd.slam.grid import FREE, OCCUPIED, OccupancyGrid

from .conftest import WORLDS


def duct_grid(seed: int = 0) -> OccupancyGrid:
    """A 5 cm SLAM grid of a 0.30 m straight duct seen from a few poses along it."""
    rng = np.random.default_rng(seed)
    grid = OccupancyGrid()
    angles = np.linspace(-2.0, 2.0, 240)
    for x0 in np.arange(0.2, 2.5, 0.25):
        s = np.sin(angles)
        side = np.where(s > 0, 0.15, -0.15)
        with np.errstate(divide="ignore"):
            reach = np.where(np.abs(s) > 1e-6, np.abs(side / s), 4.0)
        reach = np.minimum(reach, 4.0)
        ends = np.column_stack([x0 + reach * np.cos(angles), reach * s])
        ends += rng.normal(0.0, 0.005, ends.shape)
        grid.insert_scan((x0, 0.0), ends, reach < 4.0)
    return grid


def source_trinary_at(grid: OccupancyGrid, xy: np.ndarray) -> np.ndarray:
    win = grid.full_window()
    values = grid.trinary(win)
    cells = np.floor(xy / grid.resolution_m).astype(int) - (win.ix0, win.iy0)
    out = np.full(len(xy), -1, dtype=np.int8)
    ok = (
        (cells >= 0).all(axis=1) & (cells[:, 0] < values.shape[1]) & (cells[:, 1] < values.shape[0])
    )
    out[ok] = values[cells[ok, 1], cells[ok, 0]]
    return out


def view_cells(view: OccupancyGrid) -> tuple[np.ndarray, np.ndarray]:
    """Every cell of a view's full window: its trinary value and its square's corners."""
    win = view.full_window()
    values = view.trinary(win)
    rows, cols = np.mgrid[0 : values.shape[0], 0 : values.shape[1]]
    r = view.resolution_m
    lo = np.column_stack([(cols.ravel() + win.ix0) * r, (rows.ravel() + win.iy0) * r])
    return values.ravel(), lo


# ---------------------------------------------------------------- the view


def test_covered_cells_coarser_bin_grid_cells_by_centre_finer_take_the_one_under_theirs() -> None:
    lo, hi = covered_cells(-1, 4, 0.10, 0.05)  # [-10, 0), [0, 10), [10, 20), [20, 30) cm
    assert lo.tolist() == [-2, 0, 2, 4] and hi.tolist() == [0, 2, 4, 6]
    lo, hi = covered_cells(-2, 4, 0.07, 0.05)  # [-14, -7), [-7, 0), [0, 7), [7, 14) cm
    assert lo.tolist() == [-3, -1, 0, 1] and hi.tolist() == [-1, 0, 1, 3]  # centres 2.5 + 5k
    lo, hi = covered_cells(-1, 4, 0.02, 0.05)  # centres -1, 1, 3, 5 cm
    assert lo.tolist() == [-1, 0, 0, 1] and (hi - lo).tolist() == [1, 1, 1, 1]


@pytest.mark.parametrize("cm", [6, 7, 10])
def test_a_coarser_view_cell_is_the_most_occupied_grid_cell_centred_in_it(cm: int) -> None:
    grid = duct_grid()
    r = cm / 100
    view = ResampledGrid(grid, r)
    win = view.full_window()
    ny, nx = win.values.shape
    # scatter every grid cell's log-odds into the view cell holding its centre
    sx0, sy0 = math.floor(win.ix0 * r / 0.05) - 1, math.floor(win.iy0 * r / 0.05) - 1
    src = grid.window(sx0, sy0, math.ceil(nx * r / 0.05) + 3, math.ceil(ny * r / 0.05) + 3)
    rows, cols = np.mgrid[0 : src.values.shape[0], 0 : src.values.shape[1]]
    centres = (np.column_stack([cols.ravel() + sx0, rows.ravel() + sy0]) + 0.5) * 0.05
    cells = np.floor(centres / r).astype(int) - (win.ix0, win.iy0)
    inside = (cells >= 0).all(axis=1) & (cells[:, 0] < nx) & (cells[:, 1] < ny)
    expected = np.full((ny, nx), -np.inf, dtype=np.float32)
    np.maximum.at(expected, (cells[inside, 1], cells[inside, 0]), src.values.ravel()[inside])
    assert np.isfinite(expected).all()  # every view cell holds a grid cell's centre
    assert np.array_equal(win.values, expected)
    # so no wall is lost: every occupied grid cell lies in an occupied view cell
    full = grid.full_window()
    occ_rows, occ_cols = np.nonzero(grid.trinary(full) == OCCUPIED)
    occupied = (np.column_stack([occ_cols + full.ix0, occ_rows + full.iy0]) + 0.5) * 0.05
    assert len(occupied) > 20
    assert (source_trinary_at(view, occupied) == OCCUPIED).all()
    values, _ = view_cells(view)
    assert (values == FREE).sum() > 5


@pytest.mark.parametrize("cm", [1, 2, 3, 4])
def test_a_finer_view_reads_the_grid_cell_under_each_of_its_cells(cm: int) -> None:
    grid = duct_grid()
    view = ResampledGrid(grid, cm / 100)
    values, lo = view_cells(view)
    centres = lo + cm / 200 + 1e-7  # a centre on a grid cell edge is in the upper cell
    assert np.array_equal(values, source_trinary_at(grid, centres))
    assert (values == OCCUPIED).sum() > 20


def test_the_view_covers_the_grid_and_is_read_only_and_5_cm_is_the_grid_itself() -> None:
    grid = duct_grid()
    ix0, iy0, ix1, iy1 = grid.bounds_cells()
    view = ResampledGrid(grid, 0.03)
    vx0, vy0, vx1, vy1 = view.bounds_cells()
    assert vx0 * 0.03 <= ix0 * 0.05 and vy0 * 0.03 <= iy0 * 0.05
    assert vx1 * 0.03 >= ix1 * 0.05 and vy1 * 0.03 >= iy1 * 0.05
    assert view.tile_count == grid.tile_count
    with pytest.raises(TypeError, match="read-only"):
        view.insert_scan((0.0, 0.0), np.array([[1.0, 0.0]]), np.array([True]))
    with pytest.raises(TypeError, match="read-only"):
        view.mark_free(np.array([[0.1, 0.0]]))
    assert map_view_at(0.05)(grid) is grid
    as_3 = map_view_at(0.03)
    assert as_3(grid) is as_3(grid) and as_3(grid).resolution_m == 0.03
    assert as_3(duct_grid(1)) is not as_3(grid)


def test_the_local_costmap_stays_at_its_default_unless_it_follows() -> None:
    base = NavConfig()
    for cm in (1, 5, 10):
        cfg = nav_config_at(base, cm / 100)
        assert cfg.resolution_m == cm / 100 and cfg.local_resolution_m == base.local_resolution_m
    follows = nav_config_at(base, 0.10, local_follows=True)
    assert follows.local_resolution_m == pytest.approx(0.05)
    assert nav_config_at(base, 0.01, local_follows=True).local_resolution_m == pytest.approx(0.01)
    assert nav_config_at(base, 0.05, local_follows=True) == base
    with pytest.raises(ValueError, match="resolution_m"):
        nav_config_at(base, 0.11)


# ---------------------------------------------------------------- goal rows

SPEC = RunSpec(3, 1, 7, WORLDS / "straight.toml", 60.0, None)


def T(t: float, a: State, b: State, reason: str) -> Transition:
    return Transition(t, a, b, reason)


def D(t: float, x: float, y: float, why: str = "", cpu: float = 0.01) -> DecisionRecord:
    return DecisionRecord(t, cpu, cpu * 1.5, x, y, why)


S, N, R = State.SNOOZE, State.NAVIGATE, State.RECOVERY


def trace_rows() -> np.ndarray:
    """A robot driving along x at 0.05 m/s, the estimate 2 cm to the left of the truth."""
    t = np.arange(0.0, 60.01, 0.1)
    x = 0.05 * t
    return np.column_stack([t, x, np.full_like(t, 0.02), 0 * t, x, 0 * t, 0 * t])


def test_goal_rows_join_decisions_transitions_and_truth() -> None:
    decisions = [
        D(1.5, 0.0, 0.0, "look behind"),
        D(10.0, 1.0, 0.0, "branch"),
        D(30.2, 2.0, 0.1, "continue", cpu=0.2),
        D(41.0, math.nan, math.nan, "complete"),
        D(50.0, 2.6, 0.0, "sweep"),
    ]
    transitions = [
        T(0.0, State.IDLE, S, "mission started"),
        T(1.5, S, N, "goal (0.00, 0.00): look behind"),
        T(9.9, N, S, "goal reached"),
        T(10.0, S, N, "goal (1.00, 0.00): branch"),
        T(20.0, N, S, "goal reached"),
        T(30.2, S, N, "goal (2.00, 0.10): continue"),
        T(35.0, N, R, "dead end: bump contact"),
        T(40.0, R, S, "recovered"),
        T(50.0, S, N, "goal (2.60, 0.00): sweep"),
    ]
    trace = trace_rows()
    rows = goal_rows(SPEC, decisions, transitions, trace)
    assert [r.outcome for r in rows] == ["reached", "reached", "interrupted", "unfinished"]
    first, second, third, last = rows
    assert first.snooze_s == pytest.approx(1.5) and first.transit_s == pytest.approx(8.4)
    assert second.snooze_s == pytest.approx(0.1) and second.transit_s == pytest.approx(10.0)
    assert second.iteration_s == pytest.approx(0.1 + 0.01 + 10.0)
    # at t = 20 s the truth is at (1.0, 0.0), the estimate at (1.0, 0.02)
    assert second.error_m == pytest.approx(0.0, abs=1e-9)
    assert second.nav_error_m == pytest.approx(0.02) and second.loc_error_m == pytest.approx(0.02)
    assert first.error_m == pytest.approx(math.hypot(0.05 * 9.9, 0.0))
    assert third.why == "dead end: bump contact" and math.isnan(third.error_m)
    assert third.iteration_s == pytest.approx(10.2 + 0.2 + 4.8)  # snooze since 20.0
    assert last.snooze_s == pytest.approx(10.0) and last.transit_s == pytest.approx(10.0)
    assert [r.goal for r in rows] == [1, 2, 3, 4] and {r.seed for r in rows} == {7}


def test_goal_rows_refuse_a_transition_that_does_not_match_its_decision() -> None:
    transitions = [T(0.0, State.IDLE, S, "started"), T(1.5, S, N, "goal (0.50, 0.00): x")]
    with pytest.raises(ValueError, match="does not match"):
        goal_rows(SPEC, [D(1.5, 0.0, 0.0)], transitions, trace_rows())
    with pytest.raises(ValueError, match="has no decision"):
        goal_rows(SPEC, [], transitions, trace_rows())


# ---------------------------------------------------------------- aggregation


def record(res: int, run: int, outcome: str, goals: list[tuple[float, float, str]]) -> RunRecord:
    """A run whose goals have these (iteration s, error m, outcome)."""
    spec = RunSpec(res, run, run, WORLDS / "straight.toml", 60.0, None)
    rows = tuple(
        GoalRow(
            resolution_cm=res,
            run=run,
            seed=run,
            reason="",
            why="",
            goal=k + 1,
            goal_x_m=0.0,
            goal_y_m=0.0,
            decided_s=0.0,
            snooze_s=0.1,
            decide_cpu_s=0.01,
            decide_wall_s=0.01,
            transit_s=it - 0.11,
            iteration_s=it,
            outcome=o,
            error_m=err,
            nav_error_m=err + 0.01,
            loc_error_m=0.0,
        )
        for k, (it, err, o) in enumerate(goals)
    )
    return RunRecord(spec, outcome, 100.0, 12.0 + run, 0, 0, 0.5 + 0.1 * run, rows)


def test_summaries_pool_the_reached_goals_of_every_run_per_resolution() -> None:
    nan = math.nan
    records = [
        record(5, 1, "complete", [(10.0, 0.04, "reached"), (20.0, 0.06, "reached")]),
        record(5, 2, "stuck", [(40.0, 0.11, "reached"), (99.0, nan, "failed")]),
        record(2, 1, "complete", [(7.0, 0.03, "reached")]),
    ]
    two, five = summarise(records)
    assert (two.resolution_cm, five.resolution_cm) == (2, 5)
    assert five.runs == 2 and five.runs_incomplete == 1
    assert five.goals == 4 and five.reached == 3 and five.not_reached == 1
    assert five.moved == 2  # estimates 0.07 and 0.12 m from their goals: beyond 0.06 m
    assert five.iteration_mean_s == pytest.approx(np.mean([10.0, 20.0, 40.0]))
    assert five.iteration_std_s == pytest.approx(np.std([10.0, 20.0, 40.0], ddof=1))
    assert five.error_mean_m == pytest.approx(np.mean([0.04, 0.06, 0.11]))
    assert five.error_std_m == pytest.approx(np.std([0.04, 0.06, 0.11], ddof=1))
    assert five.wall_s == pytest.approx(13.0 + 14.0)
    assert five.explored_mean == pytest.approx((0.6 + 0.7) / 2)
    assert two.reached == 1 and math.isnan(two.iteration_std_s)


def test_nice_ticks_are_round_and_cover_the_range() -> None:
    for lo, hi in ((0.0, 0.083), (0.0, 37.2), (2.5, 3.1), (0.0, 0.0)):
        ticks = nice_ticks(lo, hi)
        assert ticks[0] <= lo and ticks[-1] >= hi and len(ticks) >= 2
        step = ticks[1] - ticks[0]
        mantissa = step / 10 ** math.floor(math.log10(step))
        assert min(abs(mantissa - m) for m in (1.0, 2.0, 5.0)) < 1e-6


# ---------------------------------------------------------------- arguments


def test_resolutions_and_runs_out_of_range_are_refused_with_the_reason() -> None:
    assert parse_resolutions("10, 1,5") == [1, 5, 10]
    for text, why in (("0", r"outside 1\.\.10 cm"), ("11", r"outside 1\.\.10 cm"),
                      ("2.5", "whole number"), ("3,3", "repeat")):  # fmt: skip
        with pytest.raises(ValueError, match=why):
            parse_resolutions(text)
    world = WORLDS / "straight.toml"
    with pytest.raises(ValueError, match="runs must be at least 1"):
        plan_runs([5], 0, world=world, timeout_s=60.0, out_dir=None)
    with pytest.raises(ValueError, match=r"outside 1\.\.10 cm"):
        plan_runs([11], 1, world=world, timeout_s=60.0, out_dir=None)
    with pytest.raises(ValueError, match="does not exist"):
        plan_runs([5], 1, world=world.with_name("nowhere.toml"), timeout_s=60.0, out_dir=None)
    specs = plan_runs([3, 8], 2, world=world, timeout_s=60.0, out_dir=Path("out"), seed=5)
    assert [(s.resolution_cm, s.run, s.seed) for s in specs] == [
        (3, 1, 5), (3, 2, 6), (8, 1, 5), (8, 2, 6),
    ]  # fmt: skip
    assert specs[1].out_dir == Path("out/runs/r03-k02")


@pytest.mark.parametrize(
    ("args", "why"),
    [
        (["--resolutions", "0"], "resolution 0 cm is outside 1..10 cm"),
        (["--resolutions", "1,11"], "resolution 11 cm is outside 1..10 cm"),
        (["--runs", "0"], "runs must be at least 1"),
        (["--jobs", "0"], "jobs must be at least 1"),
        (["--timeout", "-5"], "timeout must be positive"),
    ],
)
def test_the_command_refuses_bad_arguments(
    args: list[str], why: str, capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["bench", "resolution", "--out", str(tmp_path / "out"), *args])
    assert exc.value.code == 2
    assert why in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


# ---------------------------------------------------------------- a short study


def test_a_short_study_writes_plausible_figures(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "study"
    code = main([
        "bench", "resolution", "--world", str(WORLDS / "straight.toml"), "--runs", "1",
        "--resolutions", "3,10", "--timeout", "40", "--out", str(out),
    ])  # fmt: skip
    assert code == 0
    printed = capsys.readouterr().out
    assert "res  3 cm  run  1/1" in printed and "res 10 cm  run  1/1" in printed
    with open(out / "resolution.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert {r["resolution_cm"] for r in rows} == {"3", "10"}
    for res in ("3", "10"):
        mine = [r for r in rows if r["resolution_cm"] == res]
        reached = [r for r in mine if r["outcome"] == "reached"]
        assert reached, mine
        assert mine[0]["reason"] == "look behind"  # the first decision turns round
        for r in mine:
            assert float(r["iteration_s"]) > 0.0 and float(r["transit_s"]) >= 0.0
            assert r["outcome"] in ("reached", "failed", "interrupted", "unfinished")
        for r in reached:
            assert 0.0 <= float(r["error_m"]) < 0.5
            assert float(r["nav_error_m"]) < 0.5 and math.isfinite(float(r["loc_error_m"]))
    with open(out / "runs.csv", newline="") as f:
        runs = list(csv.DictReader(f))
    assert [(r["resolution_cm"], r["run"]) for r in runs] == [("3", "1"), ("10", "1")]
    for run in runs:
        mine = [r for r in rows if r["resolution_cm"] == run["resolution_cm"]]
        assert int(run["goals"]) == len(mine) and 0.0 < float(run["explored_fraction"]) <= 1.0
        assert 0.0 < float(run["sim_time_s"]) <= 40.5
    assert (out / "runs" / "r03-k01" / "trajectory.csv").is_file()
    assert (out / "runs" / "r10-k01" / "run.log").stat().st_size > 0
    table = (out / "summary.txt").read_text().splitlines()
    assert len(table) == 3 and table[1].split()[0] == "3" and table[2].split()[0] == "10"
    with Image.open(out / "resolution.png") as image:
        assert image.size == (1100, 460)
        pixels = np.asarray(image.convert("RGB")).reshape(-1, 3)
    for colour in (BLUE, RED):
        assert (np.abs(pixels - np.array(colour)).sum(axis=1) < 30).sum() > 50
