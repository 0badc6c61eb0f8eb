"""Navigation figures: planner, costmaps, controller, and closed loop in the simulator.

    python benchmarks/bench_nav.py            # everything (about 15-25 minutes)
    python benchmarks/bench_nav.py --quick    # planner, costmaps, controller, few goals

1. Planner: full replans (graph build + Dijkstra + path + smoothing) between random free
   cells of a 300 m generated network mapped at 5 cm, and replans from a new start on an
   unchanged costmap (the cached search tree); path length against the unit-cost shortest.
2. Costmaps: the global costmap from the whole grid, an incremental 12 m window refresh,
   a local costmap build per scan.
3. Closed loop (tests/navsim.py): SimWorld physics driven by the Navigator in every bundled
   world and in generated networks (loops, trapdoors, bars, bumps, narrow branches), goals
   chained from the reachable floor and from floor the start cannot reach: goals tried,
   succeeded, failed without a path, collisions, falls, mean clearance of the body centre
   from the walls, first-plan length over the unit-cost shortest path, controller time.
"""

from __future__ import annotations

import argparse
import math
import statistics
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from drivers.sim.config import SimConfig  # noqa: E402
from drivers.sim.geometry import WorldGeometry  # noqa: E402
from drivers.sim.world import load_world  # noqa: E402
from drivers.sim.worldgen import generate_world  # noqa: E402
from drivers.spec import RobotSpec  # noqa: E402
from ductd.nav.config import NavConfig  # noqa: E402
from ductd.nav.controller import PathFollower  # noqa: E402
from ductd.nav.costmap import GlobalCostmap, HazardLayer, MapPatch, build_costmap  # noqa: E402
from ductd.nav.planner import GridPlanner, shortest_path_length_m  # noqa: E402
from tests.navsim import WorldRun, run_world, scan_map  # noqa: E402


def stats_ms(samples_s: list[float]) -> str:
    ms = sorted(s * 1000.0 for s in samples_s)
    p95 = ms[min(len(ms) - 1, math.ceil(0.95 * len(ms)) - 1)]
    return (
        f"median {statistics.median(ms):7.2f}  p95 {p95:7.2f}  max {ms[-1]:7.2f} ms (n={len(ms)})"
    )


def bench_planner(pairs: int) -> None:
    world = generate_world(
        7, total_length_m=300.0, loops=True, trapdoors=2, bars=2, bumps=2, narrow_branches=2
    )
    geometry = WorldGeometry(world)
    t0 = time.perf_counter()
    grid = scan_map(world, geometry, RobotSpec(), SimConfig(), seed=1)
    map_s = time.perf_counter() - t0
    config = NavConfig()
    patch = MapPatch.from_grid(grid)
    ny, nx = patch.values.shape
    print(
        f"300 m network: {len(world.ducts)} duct runs, grid {nx} x {ny} cells at 5 cm, "
        f"mapped from scans in {map_s:.1f} s"
    )

    builds = []
    for _ in range(5):
        t = time.perf_counter()
        costmap = build_costmap(patch.values, patch.ix0, patch.iy0, config)
        builds.append(time.perf_counter() - t)
    print(f"  global costmap, whole grid:       {stats_ms(builds)}")
    layer = GlobalCostmap(config, HazardLayer())
    layer.replace(patch)
    layer.costmap()
    free = np.argwhere(costmap.cost < 200)
    rng = np.random.default_rng(0)
    windows = []
    for _ in range(10):
        r, c = free[rng.integers(len(free))]
        centre = costmap.centres_of([r], [c])[0]
        window = grid.window_around(centre, config.global_update_window_m / 2.0)
        t = time.perf_counter()
        layer.paste(MapPatch.from_grid(grid, window))
        layer.costmap()
        windows.append(time.perf_counter() - t)
    print(f"  global costmap, 12 m window:      {stats_ms(windows)}")

    full, cached, ratios = [], [], []
    for _ in range(pairs):
        a, b = free[rng.integers(len(free), size=2)]
        start = costmap.centres_of([a[0]], [a[1]])[0]
        goal = costmap.centres_of([b[0]], [b[1]])[0]
        planner = GridPlanner(config)
        t = time.perf_counter()
        result = planner.plan(costmap, start, goal)
        full.append(time.perf_counter() - t)
        if not result.ok:
            continue
        moved = result.path_xy[min(len(result.path_xy) - 1, 10)]
        t = time.perf_counter()
        planner.plan(costmap, moved, goal)
        cached.append(time.perf_counter() - t)
        shortest = shortest_path_length_m(costmap, start, goal, config)
        if shortest > 0.5:
            ratios.append(result.length_m / shortest)
    print(f"  full replan (graph + search):     {stats_ms(full)}")
    print(f"  replan from a new start (cached): {stats_ms(cached)}")
    print(
        f"  path length / unit-cost shortest: mean {np.mean(ratios):.3f}, max "
        f"{np.max(ratios):.3f} (n={len(ratios)})"
    )


def bench_controller_alone() -> None:
    from ductd.nav.costmap import LocalCostmap

    config = NavConfig()
    follower = PathFollower(config)
    xs = np.arange(0.0, 5.0, 0.05)
    follower.set_path(np.column_stack([xs, 0.02 * np.sin(xs)]))
    local = LocalCostmap(config, HazardLayer())
    wall = np.arange(-1.5, 6.5, 0.005)
    pts = np.vstack(
        [
            np.column_stack([wall, np.full_like(wall, 0.15)]),
            np.column_stack([wall, np.full_like(wall, -0.15)]),
        ]
    )
    local.add_points(0.0, pts, (0.0, 0.0))
    builds = []
    for _ in range(20):
        t = time.perf_counter()
        costmap = local.build((0.0, 0.0))
        builds.append(time.perf_counter() - t)
    times = []
    pose = (0.0, 0.0, 0.0)
    for _ in range(500):
        t = time.perf_counter()
        follower.compute(pose, (0.08, 0.0), 0.05, costmap)
        times.append(time.perf_counter() - t)
    print(
        f"local costmap build ({config.local_grid_size_m:g} m grid, 0.30 m duct): "
        f"{stats_ms(builds)}"
    )
    print(f"controller cycle (follow, 0.30 m duct):        {stats_ms(times)}")


def bundled_worlds() -> list[Path]:
    return sorted((ROOT / "configs" / "worlds").glob("*.toml"))


def generated_worlds(count: int) -> list:
    worlds = []
    for k in range(count):
        worlds.append(
            generate_world(
                100 + k,
                total_length_m=45.0,
                loops=True,
                trapdoors=1 + k % 2,
                bars=1,
                bumps=1,
                narrow_branches=1,
            )
        )
    return worlds


def bench_closed_loop(quick: bool) -> None:
    runs: list[WorldRun] = []
    controller_s: list[float] = []
    step_s: list[float] = []
    jobs = [(load_world(p), 5 if not quick else 2, 2 if not quick else 1) for p in bundled_worlds()]
    jobs += [
        (w, 18 if not quick else 2, 4 if not quick else 1)
        for w in generated_worlds(9 if not quick else 1)
    ]
    original_compute = PathFollower.compute

    def timed_compute(self, *args, **kwargs):  # type: ignore[no-untyped-def]
        t = time.perf_counter()
        out = original_compute(self, *args, **kwargs)
        controller_s.append(time.perf_counter() - t)
        return out

    PathFollower.compute = timed_compute  # type: ignore[method-assign]
    try:
        for world, n_reachable, n_unreachable in jobs:
            run = run_world(world, n_reachable, n_unreachable)
            runs.append(run)
            ok = sum(o.status == "succeeded" for o in run.outcomes if o.reachable)
            n_reach = sum(o.reachable for o in run.outcomes)
            print(
                f"  {run.name:14s} goals {len(run.outcomes):3d}  reachable ok {ok}/{n_reach}  "
                f"collisions {run.collisions}  falls {run.falls}  "
                f"path ratio max {max(run.path_ratios, default=math.nan):.3f}  "
                f"wall {run.wall_s:6.1f} s (map {run.map_s:.1f} s)",
                flush=True,
            )
            for o in run.outcomes:
                if (o.status == "succeeded") != o.reachable or o.collisions or o.falls:
                    print(
                        f"      {'reachable' if o.reachable else 'unreachable'} goal "
                        f"({o.goal_map[0]:.2f}, {o.goal_map[1]:.2f}): {o.status}: {o.reason}"
                    )
    finally:
        PathFollower.compute = original_compute  # type: ignore[method-assign]

    outcomes = [o for r in runs for o in r.outcomes]
    reach = [o for o in outcomes if o.reachable]
    unreach = [o for o in outcomes if not o.reachable]
    clean_fail = [o for o in unreach if o.status in ("failed", "refused") and o.reason]
    clearance = [c for o in reach for c in o.clearance_samples_m]
    ratios = [x for r in runs for x in r.path_ratios]
    sim_s = sum(o.sim_time_s for o in outcomes)
    print()
    print(
        f"closed loop: {len(runs)} worlds, {len(outcomes)} goals tried "
        f"({len(reach)} reachable, {len(unreach)} without a path)"
    )
    print(
        f"  reachable goals succeeded:            {sum(o.status == 'succeeded' for o in reach)}"
        f" / {len(reach)}"
    )
    print(
        f"  goals without a path failed cleanly:  {len(clean_fail)} / {len(unreach)} "
        f"(refused at set_goal: {sum(o.status == 'refused' for o in unreach)})"
    )
    print(f"  collisions (wall, bar, bump):         {sum(o.collisions for o in outcomes)}")
    print(f"  falls:                                {sum(o.falls for o in outcomes)}")
    if clearance:
        print(
            f"  body centre to nearest wall:          mean {np.mean(clearance):.3f} m, "
            f"min {np.min(clearance):.3f} m (every 0.5 s of driving)"
        )
    if ratios:
        print(
            f"  first plan / unit-cost shortest path: mean {np.mean(ratios):.3f}, "
            f"p95 {np.percentile(ratios, 95):.3f}, max {np.max(ratios):.3f} (n={len(ratios)})"
        )
    print(
        f"  simulated {sim_s:.0f} s of driving in {sum(r.wall_s for r in runs):.0f} s of wall time"
    )
    if controller_s:
        print(f"  controller cycle in the loop:         {stats_ms(controller_s)}")
    del step_s


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="a few goals only")
    parser.add_argument("--skip-loop", action="store_true", help="no closed-loop runs")
    args = parser.parse_args()
    print("== planner and global costmap")
    bench_planner(20 if args.quick else 60)
    print("== local costmap and controller")
    bench_controller_alone()
    if not args.skip_loop:
        print("== closed loop")
        bench_closed_loop(args.quick)


if __name__ == "__main__":
    main()
