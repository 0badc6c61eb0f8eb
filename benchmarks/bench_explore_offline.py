"""Offline exploration benchmark: Map Edge and the frontier baseline on every world.

Runs ``ductd.explore.harness.run_exploration`` (perfect motion, ray-cast laser, the
robot's own occupancy grid) on every bundled world (``configs/worlds/*.toml``) and on
generated networks (``drivers.sim.worldgen.generate_world``: trees, loops, trapdoors in
branches, low bars, tall bumps, branches narrower than the robot, up to 300 m), and
prints one table row per world and explorer:

- outcome (``complete`` is the goal), explored fraction of the reachable floor, falls,
  collisions, navigation failures;
- path length, the path home planned on the final map, the centreline length, and on
  tree-shaped networks the tour ratio ``(path + home) / (2 x centreline)`` (a depth-first
  tour of a tree driving every duct to its end and back is exactly 1.0);
- goals, dead ends, hazards found, wall time per decision (mean, p95, max).

    python benchmarks/bench_explore_offline.py              # everything (minutes)
    python benchmarks/bench_explore_offline.py --quick      # bundled worlds, two small networks
    python benchmarks/bench_explore_offline.py --explorer mapedge --world loop
    python benchmarks/bench_explore_offline.py --check-turns   # turns in place must fit
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable
from pathlib import Path

from drivers.sim.world import World, load_world
from drivers.sim.worldgen import generate_world
from ductd.explore.frontier import FrontierExplorer
from ductd.explore.harness import HarnessConfig, RunResult, run_exploration
from ductd.explore.mapedge import MapEdgeExplorer
from ductd.explore.types import Explorer

ROOT = Path(__file__).resolve().parent.parent
WORLDS = ROOT / "configs" / "worlds"

EXPLORERS: dict[str, Callable[[], Explorer]] = {
    "mapedge": MapEdgeExplorer,
    "frontier": FrontierExplorer,
}

#: (name, generate_world keyword arguments)
GENERATED: list[tuple[str, dict[str, object]]] = [
    ("tree30-s1", {"seed": 1, "total_length_m": 30.0}),
    ("tree60-s2", {"seed": 2, "total_length_m": 60.0}),
    ("tree60-s3-narrow", {"seed": 3, "total_length_m": 60.0, "narrow_branches": 3}),
    ("loops60-s4", {"seed": 4, "total_length_m": 60.0, "loops": True}),
    ("trap60-s5", {"seed": 5, "total_length_m": 60.0, "trapdoors": 2, "bars": 2, "bumps": 2}),
    (
        "mixed100-s6",
        {
            "seed": 6,
            "total_length_m": 100.0,
            "loops": True,
            "trapdoors": 2,
            "bars": 2,
            "bumps": 1,
            "narrow_branches": 2,
        },
    ),
    ("tree150-s7", {"seed": 7, "total_length_m": 150.0}),
    (
        "big300-s8",
        {
            "seed": 8,
            "total_length_m": 300.0,
            "loops": True,
            "trapdoors": 2,
            "bars": 2,
            "bumps": 2,
            "narrow_branches": 1,
        },
    ),
    ("tree300-s9", {"seed": 9, "total_length_m": 300.0}),
]
QUICK = {"tree30-s1", "loops60-s4"}

COLUMNS = [
    ("world", 18),
    ("explorer", 9),
    ("outcome", 9),
    ("explored", 8),
    ("falls", 5),
    ("collisions", 10),
    ("failures", 8),
    ("path_m", 7),
    ("home_m", 7),
    ("centre_m", 8),
    ("tour/2c", 7),
    ("goals", 5),
    ("dead_ends", 9),
    ("hazards", 7),
    ("ms_mean", 7),
    ("ms_p95", 6),
    ("ms_max", 6),
]


def worlds(quick: bool, only: str | None) -> list[tuple[str, World]]:
    out: list[tuple[str, World]] = []
    for path in sorted(WORLDS.glob("*.toml")):
        out.append((path.stem, load_world(path)))
    for name, kwargs in GENERATED:
        if quick and name not in QUICK:
            continue
        seed = int(kwargs["seed"])  # type: ignore[call-overload]
        rest = {k: v for k, v in kwargs.items() if k != "seed"}
        out.append((name, generate_world(seed, name=name, **rest)))  # type: ignore[arg-type]
    if only is not None:
        out = [(n, w) for n, w in out if only in n]
    return out


def cell(result: RunResult, key: str) -> str:
    value = result.row()[key]
    if key == "tour/2c" and not result.tree:
        return "-"
    return str(value)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="bundled worlds + 2 small networks")
    parser.add_argument("--explorer", choices=[*EXPLORERS, "both"], default="both")
    parser.add_argument("--world", help="only worlds whose name contains this")
    parser.add_argument(
        "--check-turns",
        action="store_true",
        help="refuse turns in place the footprint does not fit (as the navigation does)",
    )
    args = parser.parse_args(argv)
    names = list(EXPLORERS) if args.explorer == "both" else [args.explorer]
    config = HarnessConfig(check_turns=args.check_turns)
    print(" ".join(f"{title:>{width}}" for title, width in COLUMNS))
    results: list[RunResult] = []
    started = time.perf_counter()
    for world_name, world in worlds(args.quick, args.world):
        for explorer in names:
            result = run_exploration(world, EXPLORERS[explorer], name=world_name, config=config)
            results.append(result)
            print(" ".join(f"{cell(result, key):>{width}}" for key, width in COLUMNS), flush=True)
    print()
    for explorer in names:
        mine = [r for r in results if r.explorer == explorer]
        if not mine:
            continue
        complete = sum(r.outcome == "complete" for r in mine)
        good = sum(r.explored_fraction >= 0.99 for r in mine)
        trees = [r.tour_ratio for r in mine if r.tree and r.centreline_m > 0]
        worst_ms = max(r.decide_ms_max for r in mine)
        mean_ms = sum(r.decide_ms_mean for r in mine) / len(mine)
        print(
            f"{explorer}: {complete}/{len(mine)} complete, {good}/{len(mine)} explored >= 0.99, "
            f"falls {sum(r.falls for r in mine)}, collisions {sum(r.collisions for r in mine)}, "
            f"tree tour ratio max {max(trees):.3f} mean {sum(trees) / len(trees):.3f}"
            if trees
            else f"{explorer}: {complete}/{len(mine)} complete",
        )
        print(f"  decision wall time: mean of means {mean_ms:.1f} ms, worst {worst_ms:.1f} ms")
    print(f"total {time.perf_counter() - started:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
