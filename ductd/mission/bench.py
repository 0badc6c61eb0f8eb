"""Running whole simulated missions in-process (tests, ``ductd bench explore``).

``run_mission`` is ``ductd sim --out`` without the command line: the daemon in
fast-forward on a unix-socket Zenoh endpoint, the mission until it ends, the run folder
written, the figures returned. ``bench_explore`` runs both explorers over a set of worlds
(the bundled ones and generated networks) and prints a comparison table.

With ``--seeds N`` each mission is run with the simulation's seeds 1 to N (its sensor
noise and slip) and a line per world and explorer sums them up (``seed_summary``). One
run per world says little about a change to the robot's behaviour: a mission is chaotic,
a millimetre more or less in one manoeuvre sends the robot down another branch first and
the SLAM builds another map (escape legs driven 1 mm further took ``y_junction`` from 99.4 to
80.9 % explored, while ``t_junction`` and ``gen-loop-50`` stayed the same).
"""

from __future__ import annotations

import argparse
import asyncio
import statistics
import tempfile
from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from drivers.sim.config import SimConfig
from drivers.sim.world import World, load_world
from drivers.sim.worldgen import generate_world

from ..backends import SimBackend, Simulation
from ..bus.session import endpoint_config
from ..config import CONFIG_DIR, RobotConfig, load_robot_config
from ..daemon import run_daemon
from ..profile import TaskProfiler, profile_json
from .run import EXPLORERS, MissionOptions
from .simrun import MissionFigures, write_mission_outputs


@dataclass(frozen=True)
class BenchWorld:
    world: World
    tree: bool  # no loops: the efficiency bound (1.1 x twice the centreline) applies


def generated_worlds(big: bool = False) -> list[BenchWorld]:
    """Seeded networks covering the issue's cases (loops, hazards, narrow branches, 300 m)."""
    worlds = [
        BenchWorld(generate_world(11, total_length_m=40.0, name="gen-tree-40"), True),
        BenchWorld(generate_world(12, total_length_m=60.0, name="gen-tree-60"), True),
        BenchWorld(generate_world(13, total_length_m=50.0, loops=True, name="gen-loop-50"), False),
        BenchWorld(
            generate_world(
                14, total_length_m=60.0, trapdoors=2, bars=2, bumps=1, narrow_branches=1,
                name="gen-hazards-60",
            ),
            False,
        ),
    ]  # fmt: skip
    if big:
        worlds.append(
            BenchWorld(
                generate_world(15, total_length_m=300.0, loops=True, trapdoors=2, bars=2,
                               narrow_branches=1, name="gen-300"),
                False,
            )
        )  # fmt: skip
    return worlds


async def run_mission_async(
    world: World,
    out_dir: Path,
    *,
    explorer: str = "mapedge",
    robot: RobotConfig | None = None,
    sim: SimConfig | None = None,
    timeout_s: float = 4 * 3600.0,
    record: bool = True,
) -> MissionFigures:
    robot = robot or load_robot_config(CONFIG_DIR / "robot.toml")
    sim = sim or SimConfig(fast_forward=True)
    simulation = Simulation(world, sim)
    backend = SimBackend(robot, simulation)
    options = MissionOptions(explorer=explorer, truth=backend.world.pose_in_map)
    profiler = TaskProfiler()
    with tempfile.TemporaryDirectory(prefix="ductd-", dir="/tmp") as tmp:
        result = await run_daemon(
            robot,
            endpoint_config(f"unixsock-stream/{tmp}/z.sock"),
            asyncio.Event(),
            backend=backend,
            duration_s=timeout_s,
            mission=options,
            map_dir=out_dir,
            video_dir=out_dir / "video",
            record_dir=out_dir / "recording" if record else None,
            profiler=profiler,
        )
    return write_mission_outputs(
        out_dir, robot, simulation, backend, options, result,
        profile=profile_json(profiler.snapshot()),
    )  # fmt: skip


def run_mission(world: World, out_dir: Path, **kwargs: object) -> MissionFigures:
    out_dir.mkdir(parents=True, exist_ok=True)
    return asyncio.run(run_mission_async(world, out_dir, **kwargs))  # type: ignore[arg-type]


HEADER = (
    f"{'world':<16} {'explorer':<9} {'outcome':<9} {'explored':>8} {'path m':>7} "
    f"{'2xcl m':>7} {'ratio':>6} {'ret m':>6} {'coll':>4} {'fall':>4} {'goals':>5} "
    f"{'sim s':>7} {'x rt':>6}"
)


def table_row(figures: MissionFigures) -> str:
    r = figures.report
    twice = 2.0 * r["centreline_m"]
    return (
        f"{r['world']:<16} {r['explorer']:<9} {r['outcome']:<9} "
        f"{100 * r['explored_fraction']:7.1f}% {r['path_length_m']:7.1f} {twice:7.1f} "
        f"{r['path_length_m'] / twice:6.2f} {r['return_error_m']:6.3f} {r['collisions']:4d} "
        f"{r['falls']:4d} {r['goals']:5d} {r['sim_time_s']:7.0f} {r['speed_x']:6.1f}"
    )


def seed_summary(reports: list[dict[str, Any]]) -> str:
    """One line for the runs of a world and explorer with several seeds: how many
    outcomes of each kind, the explored fraction's least, median and largest, the
    collisions and falls over all runs, and the largest return error."""
    if not reports:
        raise ValueError("no runs to sum up")
    explored = [100.0 * float(r["explored_fraction"]) for r in reports]
    outcomes = Counter(str(r["outcome"]) for r in reports)
    kinds = ", ".join(f"{n} {outcome}" for outcome, n in sorted(outcomes.items()))
    collisions = sum(int(r["collisions"]) for r in reports)
    falls = sum(int(r["falls"]) for r in reports)
    worst_return = max(float(r["return_error_m"]) for r in reports)
    first = reports[0]
    return (
        f"{first['world']:<16} {first['explorer']:<9} {len(reports)} seeds: {kinds}; "
        f"explored {min(explored):.1f} / {statistics.median(explored):.1f} / "
        f"{max(explored):.1f} % (least / median / most); {collisions} collisions, "
        f"{falls} falls; return error at most {worst_return:.3f} m"
    )


def _named_world(path: Path) -> BenchWorld:
    """A world file, or one of the generated networks by name (``gen-tree-40``, ...)."""
    if not path.exists():
        generated = {bench.world.name: bench for bench in generated_worlds(big=True)}
        if str(path) in generated:
            return generated[str(path)]
    return BenchWorld(load_world(path), False)


def bench_explore(args: argparse.Namespace) -> int:
    if args.worlds:
        worlds = [_named_world(p) for p in args.worlds]
    else:
        bundled = sorted((CONFIG_DIR / "worlds").glob("*.toml"))
        worlds = [BenchWorld(load_world(p), False) for p in bundled]
        worlds += generated_worlds(big=args.big)
    explorers = [args.explorer] if args.explorer else list(EXPLORERS)
    out_root = args.out or Path(tempfile.mkdtemp(prefix="ductd-bench-explore-"))
    robot = load_robot_config(args.config)
    several = args.seeds > 1
    print(f"run folders under {out_root}\n{HEADER}", flush=True)
    summaries = []
    for bench in worlds:
        for explorer in explorers:
            reports = []
            for seed in range(1, args.seeds + 1):
                name = f"{bench.world.name}-{explorer}" + (f"-seed{seed}" if several else "")
                figures = run_mission(
                    bench.world,
                    out_root / name,
                    explorer=explorer,
                    robot=robot,
                    sim=SimConfig(fast_forward=True, seed=seed),
                    timeout_s=args.timeout,
                )
                notes = ("  (tree)" if bench.tree else "") + (f"  (seed {seed})" if several else "")
                print(table_row(figures) + notes, flush=True)
                reports.append(figures.report)
            if several:
                summaries.append(seed_summary(reports))
    if summaries:
        print("\n" + "\n".join(summaries), flush=True)
    return 0
