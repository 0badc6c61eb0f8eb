"""``ductd bench resolution``: the seed paper's Figure 13, repeated in simulation.

The paper plots, against the costmap resolution (10 cm down to 1 cm in steps of one, 20
runs each, in the world of its Figure 11c), the average *iteration time* (goal
computation plus the robot's transit to the goal) and the average *error on reaching the
computed goal*. Here every run is the whole closed loop of ``ductd sim``: the daemon in
fast-forward with the simulated twins (sensor noise, wheel slip, physics), fusion, SLAM,
the explorer, the navigator and the behaviour state machine, one sensor/slip seed per run
(run ``k`` uses seed ``seed + k - 1`` at every resolution, so the resolutions are compared
on the same draws).

**The world.** Figure 11 is "a relatively simple environment, without obstacles and
branches"; the bundled world closest to it is ``l_bend`` (4 m, a mitred 90 degree bend,
3 m; 0.30 m wide), the default (``--world``).

**What the resolution changes.** The SLAM grid stays at its own 5 cm (the paper's map came
from gmapping, its costmaps were set apart): what varies is what the mission reads, as in
the paper, where the user picks the costmap resolution:

- the explorer's window (the Map Edge method's "custom costmap", where goals are computed)
  and the navigator's global costmap (planning, goal checks, inflation) read a view of the
  SLAM grid at the studied resolution (``ResampledGrid``; ``NavConfig.resolution_m``);
- the local costmap (``NavConfig.local_resolution_m``) stays at its 2.5 cm default: it is
  built from the laser points, not from the map, and it is the path follower's collision
  check, not where goals are computed; made as coarse as half a 10 cm cell it blocks the
  robot in a 0.30 m duct (it cannot back up nor turn), which would measure the follower.
  ``--local-follows`` makes it follow anyway, at the default ratio (half the global cell,
  not below 1 cm). Either way 5 cm is exactly the default configuration.

A coarser view cell is the maximum log-odds over the SLAM cells whose centres it holds
(each SLAM cell counts in exactly one view cell; the maximum is the rule of OctoMap's
coarser levels): a wall in a coarse cell makes it occupied, it is free only when all its
SLAM cells are, so a coarse map never loses a wall, and a wall does not spread into the
next view cell either (binning by overlap would grow it by up to a view cell wherever the
two grids' edges do not line up: at 6 cm that closed the 0.30 m duct at the start). A
finer view cell is the SLAM cell under its centre (the lookup of costmap_2d's static
layer): no new information, and the walls keep the SLAM cells' extent, so a finer view
loses the half cell of clearance that a 5 cm costmap's cell-centre distances grant. At
5 cm the view is the grid itself. In a 0.30 m duct the robot's centre has 7 cm either
side, about one cell: whether a cell centre lies 8 cm (the inscribed radius) from the
wall cells depends on how the cells fall (at 7 and 8 cm none does, and the robot cannot
leave its start). Cell-count settings of
the explorer (``MapEdgeConfig.max_gap_cells`` and the like) are counted in view cells, so
their reach in metres scales with the resolution: that is part of what a user choosing
the resolution gets.

**What is measured, per goal the explorer issues** (``resolution.csv``, one row each;
``runs.csv`` has one row per mission):
the explorer's ``decide`` is timed (processor time of the call, and its wall time; in
fast-forward the simulated clock stands still while it runs, so its cost is added from
the processor time); ``snooze_s`` is the simulated time the robot waited, stopped, from
entering ``snooze`` to the decision (the control tick, and the 1.5 s settle before the
first goal); ``transit_s`` the simulated time from the decision to the behaviour leaving
``navigate``. ``iteration_s = snooze_s + decide_cpu_s + transit_s``. The outcome is
``reached`` (the navigator reported the goal reached), ``failed`` (the navigator gave it
up), ``interrupted`` (a hazard, a dead end or a recovery took over) or ``unfinished``
(the mission ended first). For a reached goal, ``error_m`` is the distance from the
robot's true position (the simulator's ground truth in the map frame, from the run's
trajectory trace at the control rate, interpolated to the reach time) to the goal the
explorer computed; ``nav_error_m`` the same from the fused estimate (what the navigator
judged: its tolerance is 5 cm, more when it moved a goal off a wall) and ``loc_error_m``
the localisation error (truth to estimate) at that moment. Returns home (not explorer
goals) are left out.

**Per resolution** (the table and ``resolution.png``): the mean and sample standard
deviation over the reached goals of all runs pooled (``iteration_s``, ``error_m``), the
numbers of goals, of goals reached, of those reached that the navigator had moved (the
estimate ended more than ``MOVED_GOAL_M`` from the computed goal: their error says more
about the goal than about the driving), of runs that did not end ``complete`` (stuck,
timeout, ...), the mean explored fraction of the reachable floor (a run can end
``complete`` having missed part of the world: its explorer saw no opening left), and the
wall time of the runs. The plot is the paper's pair: iteration time (blue) and goal error
(red) against the resolution, with one standard deviation as error bars; drawn with
Pillow, like the run reports.

Every run also writes its run folder (``runs/r05-k01/``: map, trajectory, report; no
recording or video), and the daemon's log goes to ``run.log`` there.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import csv
import dataclasses
import io
import itertools
import logging
import math
import re
import sys
import tempfile
import time
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from multiprocessing import get_context
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
from PIL import Image, ImageDraw, ImageFont

from drivers.sim.config import SimConfig
from drivers.sim.world import load_world

from ..backends import SimBackend, Simulation
from ..behaviour.fsm import State, Transition
from ..bus.session import endpoint_config
from ..config import CONFIG_DIR, load_robot_config
from ..daemon import run_daemon
from ..nav.config import NavConfig
from ..slam.grid import GridWindow, OccupancyGrid
from ..slam.mapio import atomic_write_bytes
from ..tasks.mission import Explorer
from .run import EXPLORERS, MissionOptions
from .simrun import write_mission_outputs

FloatArray = npt.NDArray[np.float64]
F32Array = npt.NDArray[np.float32]
IntArray = npt.NDArray[np.int64]

RESOLUTIONS_CM = tuple(range(1, 11))
DEFAULT_WORLD = CONFIG_DIR / "worlds" / "l_bend.toml"
DEFAULT_RUNS = 20
DEFAULT_TIMEOUT_S = 1800.0
#: the trajectory trace's rate: the mission's control rate, so a reach tick has a sample
TRACE_HZ = 10.0

OUTCOMES = ("reached", "failed", "interrupted", "unfinished")
#: a reached goal whose estimate is farther than this from the computed goal was moved by
#: the navigator (off a wall, out of unknown space): the tolerance (5 cm) and 1 cm slack
MOVED_GOAL_M = 0.06
READ_ONLY = "a ResampledGrid is a read-only view: update its source grid"


# --------------------------------------------------------------------------- the map view


def _um(length_m: float) -> int:
    """A length in whole micrometres: cell edges compared exactly (cm resolutions)."""
    return round(length_m * 1e6)


def covered_cells(i0: int, n: int, res_m: float, src_res_m: float) -> tuple[IntArray, IntArray]:
    """For cells ``i0 .. i0 + n`` of size ``res_m`` along one axis, the source cells (size
    ``src_res_m``) each is read from, as ``lo`` (first) and ``hi`` (one past the last)
    index arrays: those whose centres it holds when the cells are coarser (at least one,
    and each source cell in exactly one cell), the one under its centre when they are
    finer (module docstring)."""
    r, s = _um(res_m), _um(src_res_m)
    i = np.arange(i0, i0 + n, dtype=np.int64)
    if r < s:
        lo = ((2 * i + 1) * r) // (2 * s)
        return lo, lo + 1
    # centre s (k + 1/2) in [i r, (i + 1) r)  <=>  ceil(i r / s - 1/2) <= k < ceil(...)
    lo = -((s - 2 * i * r) // (2 * s))
    hi = -((s - 2 * (i + 1) * r) // (2 * s))
    return lo, hi


def _max_over(values: F32Array, lo: IntArray, hi: IntArray, axis: int) -> F32Array:
    """``out[j] = max(values[lo[j] : hi[j]])`` along ``axis`` (ranges of a few cells)."""
    out = np.take(values, lo, axis=axis)
    for offset in range(1, int((hi - lo).max(initial=1))):
        idx = np.minimum(lo + offset, hi - 1)
        np.maximum(out, np.take(values, idx, axis=axis), out=out)
    return out


def resample_max(
    source: GridWindow, ix0: int, iy0: int, nx: int, ny: int, res_m: float
) -> F32Array:
    """Log-odds of the cells ``ix0 .. ix0 + nx`` x ``iy0 .. iy0 + ny`` of size ``res_m``
    (``[iy, ix]``): the maximum over the cells of ``source`` that ``covered_cells`` gives
    each; ``source`` must hold them all (see ``ResampledGrid.window``)."""
    lo_x, hi_x = covered_cells(ix0, nx, res_m, source.resolution_m)
    lo_y, hi_y = covered_cells(iy0, ny, res_m, source.resolution_m)
    if not (nx and ny):
        return np.zeros((ny, nx), dtype=np.float32)
    values = source.values
    sy, sx = values.shape
    if (
        lo_x[0] < source.ix0 or hi_x[-1] > source.ix0 + sx
        or lo_y[0] < source.iy0 or hi_y[-1] > source.iy0 + sy
    ):  # fmt: skip
        raise ValueError("the source window does not cover the cells asked for")
    cols = _max_over(values, lo_x - source.ix0, hi_x - source.ix0, axis=1)
    return _max_over(cols, lo_y - source.iy0, hi_y - source.iy0, axis=0)


class ResampledGrid(OccupancyGrid):
    """A read-only view of an ``OccupancyGrid`` at another resolution, computed per window
    when read (see the module docstring): what the explorer and the navigator read."""

    def __init__(self, source: OccupancyGrid, resolution_m: float) -> None:
        super().__init__(dataclasses.replace(source.config, resolution_m=resolution_m))
        self.source = source

    @property
    def tile_count(self) -> int:
        return self.source.tile_count

    @property
    def memory_bytes(self) -> int:
        return 0

    def bounds_cells(self) -> tuple[int, int, int, int]:
        sx0, sy0, sx1, sy1 = self.source.bounds_cells()
        if sx1 <= sx0 or sy1 <= sy0:
            return (0, 0, 0, 0)
        r, s = _um(self.resolution_m), _um(self.source.resolution_m)
        return (sx0 * s // r, sy0 * s // r, -(-sx1 * s // r), -(-sy1 * s // r))

    def window(self, ix0: int, iy0: int, nx: int, ny: int) -> GridWindow:
        res = self.resolution_m
        lo_x, hi_x = covered_cells(ix0, max(nx, 1), res, self.source.resolution_m)
        lo_y, hi_y = covered_cells(iy0, max(ny, 1), res, self.source.resolution_m)
        src = self.source.window(
            int(lo_x[0]), int(lo_y[0]), int(hi_x[-1] - lo_x[0]), int(hi_y[-1] - lo_y[0])
        )
        return GridWindow(ix0, iy0, res, resample_max(src, ix0, iy0, nx, ny, res))

    def copy(self) -> OccupancyGrid:
        return ResampledGrid(self.source.copy(), self.resolution_m)

    def insert_scan(
        self,
        origin_xy: npt.ArrayLike,
        endpoints_xy: npt.ArrayLike,
        hit: npt.ArrayLike,
        weight: float = 1.0,
    ) -> None:
        raise TypeError(READ_ONLY)

    def mark_free(self, points_xy: npt.ArrayLike) -> None:
        raise TypeError(READ_ONLY)

    def clear(self) -> None:
        raise TypeError(READ_ONLY)

    def drop_tiles_beyond(self, centre_xy: npt.ArrayLike, radius_m: float) -> int:
        raise TypeError(READ_ONLY)


def map_view_at(resolution_m: float) -> Callable[[OccupancyGrid], OccupancyGrid]:
    """What the mission reads instead of the SLAM grid: the grid itself at its own
    resolution, else a ``ResampledGrid`` of it (one per grid object: the mapping task
    swaps grids when it rebuilds the map)."""
    last: list[tuple[OccupancyGrid, OccupancyGrid]] = []

    def view(grid: OccupancyGrid) -> OccupancyGrid:
        if math.isclose(grid.resolution_m, resolution_m, rel_tol=1e-9):
            return grid
        if not last or last[0][0] is not grid:
            last[:] = [(grid, ResampledGrid(grid, resolution_m))]
        return last[0][1]

    return view


def nav_config_at(
    robot_nav: NavConfig, resolution_m: float, *, local_follows: bool = False
) -> NavConfig:
    """The navigation settings with the studied costmap resolution (module docstring)."""
    local = max(resolution_m / 2.0, 0.01) if local_follows else robot_nav.local_resolution_m
    values = {**robot_nav.model_dump(), "resolution_m": resolution_m}
    return NavConfig.model_validate({**values, "local_resolution_m": round(local, 6)})


# --------------------------------------------------------------------------- timing goals


@dataclass(frozen=True)
class DecisionRecord:
    """One call of the explorer's ``decide``."""

    t_s: float  # the daemon's clock
    cpu_s: float  # processor time of the call (this thread)
    wall_s: float
    x_m: float  # the goal; NaN when the decision was "complete"
    y_m: float
    reason: str

    @property
    def is_goal(self) -> bool:
        return math.isfinite(self.x_m)


class TimedExplorer:
    """An explorer that records every decision (``decisions``) and otherwise is the one
    it wraps (its other attributes, e.g. the topology, are passed through)."""

    def __init__(self, inner: Explorer) -> None:
        self.inner = inner
        self.decisions: list[DecisionRecord] = []

    def decide(self, grid: OccupancyGrid, pose: tuple[float, float, float], now_s: float) -> Any:
        cpu0, wall0 = time.thread_time(), time.perf_counter()
        decision = self.inner.decide(grid, pose, now_s)
        cpu_s, wall_s = time.thread_time() - cpu0, time.perf_counter() - wall0
        goal = hasattr(decision, "x_m")
        self.decisions.append(
            DecisionRecord(
                now_s,
                cpu_s,
                wall_s,
                float(decision.x_m) if goal else math.nan,
                float(decision.y_m) if goal else math.nan,
                str(getattr(decision, "reason", "")),
            )
        )
        return decision

    def report_failure(self, goal: Any, reason: str) -> None:
        self.inner.report_failure(goal, reason)

    def report_dead_end(self, x_m: float, y_m: float, reason: str) -> None:
        self.inner.report_dead_end(x_m, y_m, reason)

    def report_hazard(self, kind: str, x_m: float, y_m: float) -> None:
        self.inner.report_hazard(kind, x_m, y_m)

    def summary(self) -> dict[str, Any]:
        return self.inner.summary()

    def __getattr__(self, name: str) -> Any:
        return getattr(self.inner, name)


# --------------------------------------------------------------------------- one run


@dataclass(frozen=True)
class RunSpec:
    resolution_cm: int
    run: int  # 1 .. runs
    seed: int
    world: Path
    timeout_s: float
    out_dir: Path | None  # the run folder; None: not written
    robot_config: Path = CONFIG_DIR / "robot.toml"
    explorer: str = "mapedge"
    local_follows: bool = False


@dataclass(frozen=True)
class GoalRow:
    """One explorer goal (see the module docstring for the columns)."""

    resolution_cm: int
    run: int
    seed: int
    goal: int  # 1 .. in the run
    reason: str  # why the explorer chose it
    goal_x_m: float
    goal_y_m: float
    decided_s: float
    snooze_s: float
    decide_cpu_s: float
    decide_wall_s: float
    transit_s: float
    iteration_s: float
    outcome: str  # OUTCOMES
    why: str  # the behaviour's reason for leaving ``navigate``
    error_m: float  # truth to goal, when reached (else NaN)
    nav_error_m: float  # estimate to goal
    loc_error_m: float  # truth to estimate


@dataclass(frozen=True)
class RunRecord:
    spec: RunSpec
    outcome: str  # the mission's
    sim_time_s: float
    wall_time_s: float
    collisions: int
    falls: int
    explored_fraction: float  # of the reachable floor (NaN without a run folder)
    goals: tuple[GoalRow, ...]

    @property
    def reached(self) -> list[GoalRow]:
        return [g for g in self.goals if g.outcome == "reached"]


_GOAL_REASON = re.compile(r"goal \((-?[\d.]+), (-?[\d.]+)\)")


def _outcome_of(reason: str) -> str:
    if reason == "goal reached":
        return "reached"
    if reason.startswith("goal failed"):
        return "failed"
    return "interrupted"


def goal_rows(
    spec: RunSpec,
    decisions: Sequence[DecisionRecord],
    transitions: Sequence[Transition],
    trace: FloatArray,
) -> list[GoalRow]:
    """Join the explorer's goal decisions with the behaviour's transitions (each goal
    enters ``navigate`` with reason ``goal (x, y)`` at its decision's time, and its end
    is the next transition out of ``navigate``) and with the trajectory trace (rows ``t,
    x, y, yaw, gt_x, gt_y, gt_yaw``) at the end."""
    goals = [d for d in decisions if d.is_goal]
    rows: list[GoalRow] = []
    snooze_since = 0.0
    current: tuple[DecisionRecord, float] | None = None

    def finish(t_end: float, outcome: str, why: str) -> None:
        assert current is not None
        d, since = current
        error = nav_error = loc_error = math.nan
        if outcome == "reached":
            truth, estimate = _xy_at(trace, t_end, 4), _xy_at(trace, t_end, 1)
            error = math.dist(truth, (d.x_m, d.y_m))
            nav_error = math.dist(estimate, (d.x_m, d.y_m))
            loc_error = math.dist(truth, estimate)
        snooze_s = d.t_s - since
        transit_s = t_end - d.t_s
        rows.append(
            GoalRow(
                spec.resolution_cm, spec.run, spec.seed, len(rows) + 1, d.reason,
                d.x_m, d.y_m, d.t_s, snooze_s, d.cpu_s, d.wall_s, transit_s,
                snooze_s + d.cpu_s + transit_s, outcome, why, error, nav_error, loc_error,
            )
        )  # fmt: skip

    for t in transitions:
        if current is not None and t.source == State.NAVIGATE:
            finish(t.t_s, _outcome_of(t.reason), t.reason)
            current = None
        if t.source == State.SNOOZE and t.target == State.NAVIGATE:
            match = _GOAL_REASON.match(t.reason)
            if match is None:
                continue
            if len(rows) >= len(goals):
                raise ValueError(f"transition at {t.t_s:.2f} s ({t.reason!r}) has no decision")
            d = goals[len(rows)]
            gx, gy = float(match[1]), float(match[2])
            if abs(d.t_s - t.t_s) > 1e-6 or max(abs(gx - d.x_m), abs(gy - d.y_m)) > 0.006:
                raise ValueError(
                    f"transition at {t.t_s:.2f} s ({t.reason!r}) does not match the decision "
                    f"at {d.t_s:.2f} s of ({d.x_m:.3f}, {d.y_m:.3f})"
                )
            current = (d, snooze_since)
        if t.target == State.SNOOZE:
            snooze_since = t.t_s
    if current is not None:
        last_t = float(trace[-1, 0]) if trace.shape[0] else current[0].t_s
        finish(last_t, "unfinished", "the mission ended")
    return rows


def _xy_at(trace: FloatArray, t_s: float, column: int) -> tuple[float, float]:
    """Columns ``column, column + 1`` of the trace, interpolated at ``t_s``."""
    if trace.shape[0] == 0:
        return (math.nan, math.nan)
    t = trace[:, 0]
    return (
        float(np.interp(t_s, t, trace[:, column])),
        float(np.interp(t_s, t, trace[:, column + 1])),
    )


@contextlib.contextmanager
def _daemon_log(path: Path | None) -> Iterator[None]:
    """The daemon's log lines into ``path`` (not the terminal) during a run."""
    logger = logging.getLogger("ductd")
    saved = (logger.level, logger.propagate, logger.handlers[:])
    handler: logging.Handler = (
        logging.FileHandler(path) if path is not None else logging.NullHandler()
    )
    handler.setFormatter(logging.Formatter("%(levelname)s %(name)s: %(message)s"))
    logger.handlers[:] = [handler]
    logger.setLevel(logging.INFO)
    logger.propagate = False
    try:
        yield
    finally:
        handler.close()
        logger.setLevel(saved[0])
        logger.propagate = saved[1]
        logger.handlers[:] = saved[2]


async def _run_async(spec: RunSpec) -> RunRecord:
    wall0 = time.perf_counter()
    robot = load_robot_config(spec.robot_config)
    simulation = Simulation(load_world(spec.world), SimConfig(fast_forward=True, seed=spec.seed))
    backend = SimBackend(robot, simulation)
    res_m = spec.resolution_cm / 100.0
    timed: list[TimedExplorer] = []

    def wrap(explorer: Explorer) -> Explorer:
        timed.append(TimedExplorer(explorer))
        return timed[-1]

    options = MissionOptions(
        explorer=spec.explorer,
        nav=nav_config_at(NavConfig.for_robot(robot), res_m, local_follows=spec.local_follows),
        truth=backend.world.pose_in_map,
        trace_hz=TRACE_HZ,
        map_view=map_view_at(res_m),
        wrap_explorer=wrap,
    )
    with tempfile.TemporaryDirectory(prefix="ductd-res-", dir="/tmp") as tmp:
        result = await run_daemon(
            robot,
            endpoint_config(f"unixsock-stream/{tmp}/z.sock"),
            asyncio.Event(),
            backend=backend,
            duration_s=spec.timeout_s,
            mission=options,
            map_dir=spec.out_dir,
        )
    if spec.out_dir is not None:
        report = write_mission_outputs(
            spec.out_dir, robot, simulation, backend, options, result
        ).report
        outcome, collisions, falls = report["outcome"], report["collisions"], report["falls"]
        explored = float(report["explored_fraction"])
    else:
        outcome = "timeout" if result.outcome == "duration" else result.outcome
        counters = result.counters
        collisions = sum(counters.get(f"sim_{k}", 0) for k in ("wall", "bar", "bump"))
        falls = counters.get("sim_fall", 0)
        explored = math.nan
    assert options.task is not None and timed
    rows = goal_rows(spec, timed[0].decisions, options.task.behaviour.transitions,
                     options.trace.array)  # fmt: skip
    return RunRecord(
        spec, str(outcome), result.sim_time_s, time.perf_counter() - wall0,
        int(collisions), int(falls), explored, tuple(rows),
    )  # fmt: skip


def run_once(spec: RunSpec) -> RunRecord:
    """One mission at one resolution (a process pool's unit of work)."""
    if spec.out_dir is not None:
        spec.out_dir.mkdir(parents=True, exist_ok=True)
    with _daemon_log(spec.out_dir / "run.log" if spec.out_dir is not None else None):
        return asyncio.run(_run_async(spec))


# --------------------------------------------------------------------------- the figures


@dataclass(frozen=True)
class ResolutionSummary:
    resolution_cm: int
    runs: int
    runs_incomplete: int  # missions that did not end ``complete``
    explored_mean: float  # fraction of the reachable floor mapped, mean over the runs
    goals: int
    reached: int
    moved: int  # reached, but the estimate ended beyond the tolerance from the computed goal
    iteration_mean_s: float
    iteration_std_s: float
    error_mean_m: float
    error_std_m: float
    decide_cpu_mean_s: float
    transit_mean_s: float
    wall_s: float

    @property
    def not_reached(self) -> int:
        return self.goals - self.reached


def _mean_std(values: Sequence[float]) -> tuple[float, float]:
    a = np.asarray(values, dtype=np.float64)
    if a.size == 0:
        return (math.nan, math.nan)
    return (float(a.mean()), float(a.std(ddof=1)) if a.size > 1 else math.nan)


def summarise(records: Sequence[RunRecord]) -> list[ResolutionSummary]:
    """Per resolution: the reached goals of all its runs pooled (module docstring)."""
    out = []
    for res in sorted({r.spec.resolution_cm for r in records}):
        runs = [r for r in records if r.spec.resolution_cm == res]
        reached = [g for r in runs for g in r.reached]
        it_mean, it_std = _mean_std([g.iteration_s for g in reached])
        err_mean, err_std = _mean_std([g.error_m for g in reached])
        out.append(
            ResolutionSummary(
                resolution_cm=res,
                runs=len(runs),
                runs_incomplete=sum(r.outcome != "complete" for r in runs),
                explored_mean=_mean_std([r.explored_fraction for r in runs])[0],
                goals=sum(len(r.goals) for r in runs),
                reached=len(reached),
                moved=sum(g.nav_error_m > MOVED_GOAL_M for g in reached),
                iteration_mean_s=it_mean,
                iteration_std_s=it_std,
                error_mean_m=err_mean,
                error_std_m=err_std,
                decide_cpu_mean_s=_mean_std([g.decide_cpu_s for g in reached])[0],
                transit_mean_s=_mean_std([g.transit_s for g in reached])[0],
                wall_s=sum(r.wall_time_s for r in runs),
            )
        )
    return out


TABLE_HEADER = (
    f"{'res cm':>6} {'runs':>4} {'incompl':>7} {'explored':>8} {'goals':>5} {'reached':>7} "
    f"{'moved':>5} "
    f"{'iter s':>7} {'± s':>6} {'transit s':>9} {'decide ms':>9} {'error m':>7} {'± m':>6} "
    f"{'wall s':>7}"
)


def table(summaries: Sequence[ResolutionSummary]) -> str:
    lines = [TABLE_HEADER]
    for s in summaries:
        lines.append(
            f"{s.resolution_cm:6d} {s.runs:4d} {s.runs_incomplete:7d} "
            f"{100 * s.explored_mean:7.1f}% {s.goals:5d} "
            f"{s.reached:7d} {s.moved:5d} {s.iteration_mean_s:7.2f} {s.iteration_std_s:6.2f} "
            f"{s.transit_mean_s:9.2f} {1000 * s.decide_cpu_mean_s:9.1f} "
            f"{s.error_mean_m:7.3f} {s.error_std_m:6.3f} {s.wall_s:7.0f}"
        )
    return "\n".join(lines)


CSV_COLUMNS = [f.name for f in dataclasses.fields(GoalRow)]


def goals_csv(records: Sequence[RunRecord]) -> str:
    """``resolution.csv``: one row per goal, runs in (resolution, run) order."""
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(CSV_COLUMNS)
    for record in sorted(records, key=lambda r: (r.spec.resolution_cm, r.spec.run)):
        for g in record.goals:
            writer.writerow(
                [f"{v:.4f}" if isinstance(v, float) else v for v in dataclasses.astuple(g)]
            )
    return buf.getvalue()


RUN_COLUMNS = [
    "resolution_cm", "run", "seed", "outcome", "explored_fraction", "goals", "reached",
    "sim_time_s", "wall_time_s", "collisions", "falls",
]  # fmt: skip


def runs_csv(records: Sequence[RunRecord]) -> str:
    """``runs.csv``: one row per mission."""
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(RUN_COLUMNS)
    for r in sorted(records, key=lambda r: (r.spec.resolution_cm, r.spec.run)):
        writer.writerow([
            r.spec.resolution_cm, r.spec.run, r.spec.seed, r.outcome,
            f"{r.explored_fraction:.4f}", len(r.goals), len(r.reached), f"{r.sim_time_s:.1f}",
            f"{r.wall_time_s:.1f}", r.collisions, r.falls,
        ])  # fmt: skip
    return buf.getvalue()


# --------------------------------------------------------------------------- the plot

BLUE = (30, 90, 230)
RED = (220, 30, 30)
INK = (40, 40, 40)
GRID = (225, 225, 225)


def nice_ticks(lo: float, hi: float, count: int = 5) -> list[float]:
    """Round tick values (1, 2 or 5 x a power of ten apart) covering ``lo .. hi``."""
    if not (math.isfinite(lo) and math.isfinite(hi)):
        return [0.0, 1.0]
    if hi <= lo:
        hi = lo + (abs(lo) or 1.0)
    raw = (hi - lo) / max(count, 1)
    power = 10.0 ** math.floor(math.log10(raw))
    step = next(m * power for m in (1.0, 2.0, 5.0, 10.0) if m * power >= raw)
    first = math.floor(lo / step) * step
    n = math.ceil((hi - first) / step - 1e-9)
    return [round(first + k * step, 10) for k in range(n + 1)]


def _panel(
    draw: ImageDraw.ImageDraw,
    box: tuple[int, int, int, int],
    xs: Sequence[int],
    means: Sequence[float],
    stds: Sequence[float],
    colour: tuple[int, int, int],
    title: str,
    y_label: str,
) -> None:
    font = ImageFont.load_default(size=14)
    small = ImageFont.load_default(size=12)
    left, top, right, bottom = box
    px0, py0, px1, py1 = left + 60, top + 30, right - 15, bottom - 45
    finite = [(m, 0.0 if not math.isfinite(s) else s) for m, s in zip(means, stds, strict=True)]
    finite = [(m, s) for m, s in finite if math.isfinite(m)]
    lo = min([m for m, _ in finite], default=0.0)  # times and distances: from 0 up
    hi = max([m + s for m, s in finite], default=1.0)
    ticks = nice_ticks(min(lo, 0.0), hi)
    y_lo, y_hi = ticks[0], ticks[-1]
    x_lo, x_hi = 0.5, 10.5

    def px(x: float) -> float:
        return px0 + (x - x_lo) / (x_hi - x_lo) * (px1 - px0)

    def py(y: float) -> float:
        return py1 - (y - y_lo) / max(y_hi - y_lo, 1e-12) * (py1 - py0)

    for t in ticks:
        draw.line([(px0, py(t)), (px1, py(t))], fill=GRID)
        draw.text((px0 - 6, py(t)), f"{t:g}", fill=INK, font=small, anchor="rm")
    for x in range(1, 11):
        draw.line([(px(x), py1), (px(x), py1 + 4)], fill=INK)
        draw.text((px(x), py1 + 7), str(x), fill=INK, font=small, anchor="mt")
    draw.rectangle([px0, py0, px1, py1], outline=INK)
    draw.text(((px0 + px1) / 2, top + 8), title, fill=INK, font=font, anchor="mt")
    draw.text(((px0 + px1) / 2, bottom - 18), "costmap resolution (cm)", fill=INK, font=font,
              anchor="mt")  # fmt: skip
    draw.text((left + 4, (py0 + py1) / 2), y_label, fill=INK, font=small, anchor="lm")
    for (xa, ma), (xb, mb) in itertools.pairwise(zip(xs, means, strict=True)):
        if math.isfinite(ma) and math.isfinite(mb):  # no line across a resolution without
            draw.line([(px(xa), py(ma)), (px(xb), py(mb))], fill=colour, width=2)
    for x, m, s in zip(xs, means, stds, strict=True):
        if not math.isfinite(m):
            continue
        if math.isfinite(s) and s > 0:
            low = max(m - s, y_lo)  # a bar below the axis is cut there
            draw.line([(px(x), py(low)), (px(x), py(m + s))], fill=colour, width=1)
            for y in (low, m + s):
                draw.line([(px(x) - 5, py(y)), (px(x) + 5, py(y))], fill=colour, width=1)
        draw.ellipse([px(x) - 4, py(m) - 4, px(x) + 4, py(m) + 4], fill=colour)


def plot_png(summaries: Sequence[ResolutionSummary], title: str = "") -> bytes:
    """The paper's two graphs: mean iteration time (blue) and mean goal error (red)
    against the costmap resolution, one standard deviation as error bars."""
    width, height = 1100, 460
    image = Image.new("RGB", (width, height), "white")
    draw = ImageDraw.Draw(image)
    xs = [s.resolution_cm for s in summaries]
    _panel(
        draw,
        (0, 20, width // 2, height),
        xs,
        [s.iteration_mean_s for s in summaries],
        [s.iteration_std_s for s in summaries],
        BLUE,
        "average iteration time",
        "s",
    )
    _panel(
        draw,
        (width // 2, 20, width, height),
        xs,
        [s.error_mean_m for s in summaries],
        [s.error_std_m for s in summaries],
        RED,
        "average error on reaching the goal",
        "m",
    )
    if title:
        draw.text((width / 2, 6), title, fill=INK, font=ImageFont.load_default(size=13),
                  anchor="mt")  # fmt: skip
    buf = io.BytesIO()
    image.save(buf, format="PNG")
    return buf.getvalue()


# --------------------------------------------------------------------------- the study


def parse_resolutions(text: str) -> list[int]:
    """``"1,5,10"`` (centimetres, 1..10) -> ``[1, 5, 10]``; a clear error otherwise."""
    values = []
    for part in text.split(","):
        part = part.strip()
        try:
            value = int(part)
        except ValueError:
            raise ValueError(
                f"resolution {part!r} is not a whole number of centimetres (1..10)"
            ) from None
        if value not in RESOLUTIONS_CM:
            raise ValueError(f"resolution {value} cm is outside 1..10 cm")
        values.append(value)
    if len(set(values)) != len(values):
        raise ValueError(f"resolutions {text!r} repeat a value")
    return sorted(values)


def plan_runs(
    resolutions_cm: Sequence[int],
    runs: int,
    *,
    world: Path,
    timeout_s: float,
    out_dir: Path | None,
    seed: int = 1,
    robot_config: Path = CONFIG_DIR / "robot.toml",
    explorer: str = "mapedge",
    local_follows: bool = False,
) -> list[RunSpec]:
    """Every (resolution, run), run ``k`` with seed ``seed + k - 1``; refused with the
    reason when an argument is out of range."""
    if runs < 1:
        raise ValueError(f"runs must be at least 1, got {runs}")
    if not resolutions_cm:
        raise ValueError("no resolution to study")
    for res in resolutions_cm:
        if res not in RESOLUTIONS_CM:
            raise ValueError(f"resolution {res} cm is outside 1..10 cm")
    if not (math.isfinite(timeout_s) and timeout_s > 0):
        raise ValueError(f"timeout must be a positive number of simulated seconds, got {timeout_s}")
    if explorer not in EXPLORERS:
        raise ValueError(f"unknown explorer {explorer!r} (known: {', '.join(EXPLORERS)})")
    if not world.is_file():
        raise ValueError(f"world file {world} does not exist")
    return [
        RunSpec(
            res, k, seed + k - 1, world, timeout_s,
            out_dir / "runs" / f"r{res:02d}-k{k:02d}" if out_dir is not None else None,
            robot_config, explorer, local_follows,
        )
        for res in resolutions_cm
        for k in range(1, runs + 1)
    ]  # fmt: skip


def progress_line(record: RunRecord, runs: int) -> str:
    s = record.spec
    reached = record.reached
    error = _mean_std([g.error_m for g in reached])[0]
    return (
        f"res {s.resolution_cm:2d} cm  run {s.run:2d}/{runs}  seed {s.seed:3d}  "
        f"goals {len(record.goals):3d} ({len(record.goals) - len(reached)} not reached)  "
        f"mean error {error:6.3f} m  {record.outcome:<8}  explored "
        f"{100 * record.explored_fraction:5.1f}%  sim {record.sim_time_s:6.0f} s  "
        f"wall {record.wall_time_s:5.0f} s"
    )


def run_study(
    specs: Sequence[RunSpec],
    *,
    jobs: int = 1,
    progress: Callable[[RunRecord], None] | None = None,
) -> list[RunRecord]:
    """Every run, ``jobs`` at a time (separate processes when more than one)."""
    if jobs < 1:
        raise ValueError(f"jobs must be at least 1, got {jobs}")
    records: list[RunRecord] = []
    if jobs == 1:
        for spec in specs:
            records.append(run_once(spec))
            if progress is not None:
                progress(records[-1])
        return records
    with ProcessPoolExecutor(max_workers=jobs, mp_context=get_context("spawn")) as pool:
        futures = [pool.submit(run_once, spec) for spec in specs]
        for future in as_completed(futures):
            records.append(future.result())
            if progress is not None:
                progress(records[-1])
    return sorted(records, key=lambda r: (r.spec.resolution_cm, r.spec.run))


def write_results(
    out_dir: Path, records: Sequence[RunRecord], title: str
) -> list[ResolutionSummary]:
    summaries = summarise(records)
    atomic_write_bytes(out_dir / "resolution.csv", goals_csv(records).encode())
    atomic_write_bytes(out_dir / "runs.csv", runs_csv(records).encode())
    atomic_write_bytes(out_dir / "resolution.png", plot_png(summaries, title))
    atomic_write_bytes(out_dir / "summary.txt", (table(summaries) + "\n").encode())
    return summaries


# --------------------------------------------------------------------------- the command


def _resolutions_arg(text: str) -> list[int]:
    try:
        return parse_resolutions(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def at_least_one(what: str) -> Callable[[str], int]:
    """An argparse type for a count ``what``: a whole number of at least 1."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{what}: not a whole number: {text!r}") from None
        if value < 1:
            raise argparse.ArgumentTypeError(f"{what} must be at least 1, got {value}")
        return value

    return parse


def _positive_s(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"timeout must be a number of seconds, got {text!r}"
        ) from None
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"timeout must be positive, got {text}")
    return value


def add_bench_parser(bench_subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """``ductd bench resolution`` (under the CLI's ``bench``)."""
    p = bench_subparsers.add_parser(
        "resolution",
        help="the seed paper's Figure 13: iteration time and goal error vs costmap resolution",
    )
    p.add_argument(
        "--config", type=Path, default=CONFIG_DIR / "robot.toml", help="robot config (TOML)"
    )
    p.add_argument("--world", type=Path, default=DEFAULT_WORLD, help="world file (default: l_bend)")
    p.add_argument(
        "--runs", type=at_least_one("runs"), default=DEFAULT_RUNS, help="runs per resolution"
    )
    p.add_argument(
        "--resolutions",
        type=_resolutions_arg,
        default=list(RESOLUTIONS_CM),
        help="costmap resolutions in cm, e.g. 1,5,10 (default: 1..10)",
    )
    p.add_argument(
        "--jobs", type=at_least_one("jobs"), default=1, help="runs in parallel (processes)"
    )
    p.add_argument(
        "--timeout", type=_positive_s, default=DEFAULT_TIMEOUT_S, help="per mission, simulated s"
    )
    p.add_argument("--seed", type=int, default=1, help="seed of run 1 (run k: seed + k - 1)")
    p.add_argument("--explorer", choices=EXPLORERS, default="mapedge")
    p.add_argument(
        "--local-follows",
        action="store_true",
        help="the local costmap's cell follows (half the global one); default: kept at 2.5 cm",
    )
    p.add_argument("--out", type=Path, help="output folder (default: runs/bench-resolution-<date>)")


def bench_resolution(args: argparse.Namespace) -> int:
    out_dir: Path = args.out or Path("runs") / f"bench-resolution-{time.strftime('%Y%m%d-%H%M%S')}"
    try:
        specs = plan_runs(
            args.resolutions, args.runs, world=args.world, timeout_s=args.timeout,
            out_dir=out_dir, seed=args.seed, robot_config=args.config,
            explorer=args.explorer, local_follows=args.local_follows,
        )  # fmt: skip
    except ValueError as exc:
        print(f"ductd bench resolution: error: {exc}", file=sys.stderr)
        return 2
    out_dir.mkdir(parents=True, exist_ok=True)
    world = load_world(args.world).name
    print(
        f"costmap resolution study: world {world}, {len(args.resolutions)} resolutions x "
        f"{args.runs} runs, {args.jobs} at a time, timeout {args.timeout:.0f} s sim; "
        f"output in {out_dir}",
        flush=True,
    )
    wall0 = time.perf_counter()
    records = run_study(
        specs, jobs=args.jobs, progress=lambda r: print(progress_line(r, args.runs), flush=True)
    )
    title = f"{world}, {args.runs} runs per resolution, explorer {args.explorer}"
    summaries = write_results(out_dir, records, title)
    print(f"\n{table(summaries)}\n")
    print(
        f"wall time {time.perf_counter() - wall0:.0f} s; wrote {out_dir}/resolution.csv, "
        f"runs.csv, resolution.png, summary.txt, runs/",
        flush=True,
    )
    return 0
