"""``ductd``: the daemon and the offline tools.

ductd sim [--world W] ...         the daemon with simulated twins over Zenoh
ductd world check|draw|generate   world files
ductd bench sim                   simulation speed benchmark
ductd report RUN_DIR              the inspection report of a run (HTML)
"""

from __future__ import annotations

import argparse
import asyncio
import json
import logging
import math
import os
import signal
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from drivers.base import DeviceError
from drivers.sim.config import SimConfig
from drivers.sim.world import WorldError, load_world

from .backends import RealBackend, SimBackend, Simulation
from .bus.session import BusError
from .config import (
    CONFIG_DIR,
    ConfigError,
    RobotConfig,
    load_robot_config,
    load_sim_config,
    resolve,
)
from .daemon import RunResult, run_daemon
from .mission import resolution as resolution_bench
from .mission.run import EXPLORERS, MissionOptions
from .mission.simresume import StateKeepingSim, read_sim_state
from .mission.simrun import write_mission_outputs
from .profile import TaskProfiler, profile_json
from .record import RecordingError
from .report import commands as report_commands
from .slam import commands as slam_commands
from .slam.mapio import atomic_write_bytes
from .slam.replay import default_config
from .slam.resume import (
    RUN_END_NAME,
    NothingToResume,
    ResumeError,
    ResumePoint,
    find_run_to_resume,
    load_resume_point,
)
from .tasks.mission import MissionSettings
from .tasks.state import DaemonState

log = logging.getLogger("ductd")

#: Outcomes after which ``ductd sim`` exits 0.
OK_OUTCOMES = {"stopped", "duration"}

#: ``ductd run --resume`` without a folder: find the run to resume (``find_run_to_resume``).
RESUME_AUTO = "auto"
#: Behaviour states in which a mission had not been started (or had been paused): a
#: resumed run waits for the operator then, as the run that died did.
NOT_RUNNING = {"starting", "manual", "idle", "paused"}


def _add_config_args(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--config", type=Path, default=CONFIG_DIR / "robot.toml", help="robot config (TOML)"
    )
    parser.add_argument("--zenoh", type=Path, help="Zenoh config (default: from the robot config)")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="ductd", description=__doc__.split("\n\n")[0])
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    sub = parser.add_subparsers(dest="command", required=True)

    sim = sub.add_parser("sim", help="run the daemon with simulated twins")
    _add_config_args(sim)
    sim.add_argument("--sim", type=Path, default=CONFIG_DIR / "sim.toml", help="sim config")
    sim.add_argument("--world", type=Path, help="world file (default: the sim config's)")
    pace = sim.add_mutually_exclusive_group()
    pace.add_argument("--time-scale", type=float, help="simulated seconds per wall second")
    pace.add_argument("--fast-forward", action="store_true", help="as fast as possible")
    sim.add_argument(
        "--duration",
        type=float,
        help="stop after this many simulated seconds (a mission: when before --timeout)",
    )
    sim.add_argument("--seed", type=int, help="random seed (default: the sim config's)")
    sim.add_argument("--quiet", action="store_true", help="no progress lines")
    sim.add_argument(
        "--out", type=Path, help="run folder (default: runs/<world>-<date>); the mission's files"
    )
    sim.add_argument("--explorer", choices=EXPLORERS, default="mapedge", help="exploration method")
    sim.add_argument(
        "--timeout", type=float, default=4 * 3600.0, help="mission time limit, simulated s"
    )
    sim.add_argument(
        "--no-record", action="store_true", help="do not record the topics (MCAP) in the run folder"
    )
    sim.add_argument(
        "--manual",
        action="store_true",
        help="no mission: the robot waits for ductctl drive (the skeleton's behaviour)",
    )
    sim.add_argument(
        "--resume",
        type=Path,
        metavar="RUN_DIR",
        help="carry on the killed mission in RUN_DIR (same world): its map, its map frame, "
        "the simulated robot where it was",
    )

    run = sub.add_parser("run", help="run the daemon on the robot's hardware")
    _add_config_args(run)
    run.add_argument(
        "--autostart",
        action="store_true",
        help="start the mission at once (default: wait for cmd/start, e.g. ductctl start)",
    )
    run.add_argument(
        "--run-dir",
        type=Path,
        help="where this run's recording goes (default: $STATE_DIRECTORY or ./runs, /<date>)",
    )
    run.add_argument("--quiet", action="store_true", help="no progress lines")
    run.add_argument(
        "--resume",
        nargs="?",
        const=RESUME_AUTO,
        metavar="RUN_DIR",
        help="carry on a run that died, in its map frame: RUN_DIR, or (no value, the "
        "systemd restart path) the newest unfinished run of this boot if there is one",
    )

    check_hw = sub.add_parser("check-hardware", help="probe every configured device")
    check_hw.add_argument(
        "--config", type=Path, default=CONFIG_DIR / "robot.toml", help="robot config (TOML)"
    )
    check_hw.add_argument("--timeout", type=float, default=5.0, help="seconds per device")

    world = sub.add_parser("world", help="world files: check, draw, generate")
    wsub = world.add_subparsers(dest="world_command", required=True)
    check = wsub.add_parser("check", help="validate world files")
    check.add_argument("worlds", type=Path, nargs="+")
    draw = wsub.add_parser("draw", help="draw a world to PNG")
    draw.add_argument("world", type=Path)
    draw.add_argument("--out", type=Path, help="PNG path (default: beside the world)")
    draw.add_argument("--px-per-m", type=float, default=100.0)
    gen = wsub.add_parser("generate", help="generate a random duct network")
    gen.add_argument("--seed", type=int, default=0)
    gen.add_argument("--length", type=float, default=60.0, help="total duct length, m")
    gen.add_argument("--loops", action="store_true", help="allow cycles")
    gen.add_argument("--trapdoors", type=int, default=0)
    gen.add_argument("--bars", type=int, default=0)
    gen.add_argument("--bumps", type=int, default=0)
    gen.add_argument("--narrow", type=int, default=0, help="branches narrower than the robot")
    gen.add_argument("--out", type=Path, required=True, help="world file to write")

    slam_commands.add_replay_parser(sub)
    report_commands.add_report_parser(sub)

    bench = sub.add_parser("bench", help="benchmarks (print figures)")
    bsub = bench.add_subparsers(dest="bench_command", required=True)
    slam_commands.add_bench_parser(bsub)
    bexp = bsub.add_parser("explore", help="both explorers over a set of worlds, compared")
    _add_config_args(bexp)
    bexp.add_argument(
        "worlds",
        type=Path,
        nargs="*",
        help="world files or generated networks by name (gen-tree-40, gen-tree-60, gen-loop-50, "
        "gen-hazards-60, gen-300); default: bundled + generated",
    )
    bexp.add_argument("--explorer", choices=EXPLORERS, help="only this explorer")
    bexp.add_argument("--big", action="store_true", help="add the 300 m generated network")
    bexp.add_argument("--timeout", type=float, default=4 * 3600.0, help="per mission, sim s")
    bexp.add_argument("--out", type=Path, help="folder for the run folders (default: a temp)")
    bexp.add_argument(
        "--seeds",
        type=resolution_bench.at_least_one("seeds"),
        default=1,
        help="run each mission with the simulation's seeds 1 to N and sum them up (default 1)",
    )
    resolution_bench.add_bench_parser(bsub)
    bsim = bsub.add_parser("sim", help="simulated seconds per wall second, fast-forward")
    _add_config_args(bsim)
    bsim.add_argument("worlds", type=Path, nargs="*", help="default: every bundled world")
    bsim.add_argument("--duration", type=float, default=60.0, help="simulated seconds per world")
    bsim.add_argument(
        "--idle", action="store_true", help="the robot stands still (no velocity commands)"
    )
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(
        level=logging.DEBUG if args.verbose else logging.INFO,
        format="%(levelname)s %(name)s: %(message)s",
    )
    try:
        if args.command == "sim":
            return _sim(args)
        if args.command == "run":
            return _run(args)
        if args.command == "check-hardware":
            return _check_hardware(args)
        if args.command == "world":
            return _world(args)
        if args.command == "report":
            return report_commands.run_report(args)
        if args.command == "replay" or getattr(args, "bench_command", None) == "slam":
            return slam_commands.run(args)
        if args.command == "bench":
            if args.bench_command == "explore":
                from .mission.bench import bench_explore

                return bench_explore(args)
            if args.bench_command == "resolution":
                return resolution_bench.bench_resolution(args)
            from .bench import bench_sim

            return bench_sim(args)
    except (ConfigError, WorldError, BusError, DeviceError, RecordingError, ResumeError) as exc:
        print(f"ductd: error: {exc}", file=sys.stderr)
        return 2
    return 2


def sim_settings(args: argparse.Namespace) -> tuple[RobotConfig, SimConfig, Simulation, Path]:
    """Everything ``ductd sim`` needs, validated before anything starts."""
    robot = load_robot_config(args.config)
    sim = load_sim_config(args.sim)
    overrides: dict[str, Any] = {}
    if args.time_scale is not None:
        overrides.update(time_scale=args.time_scale, fast_forward=False)
    if args.fast_forward:
        overrides.update(fast_forward=True, time_scale=1.0)
    if args.seed is not None:
        overrides["seed"] = args.seed
    if overrides:
        try:
            sim = SimConfig.model_validate({**sim.model_dump(), **overrides})
        except ValueError as exc:
            raise ConfigError("command line", ",".join(overrides), str(exc)) from None
    world_path = args.world if args.world is not None else resolve(args.sim, sim.world)
    world = load_world(world_path)
    zenoh_path = args.zenoh or resolve(args.config, robot.bus.zenoh_config)
    return robot, sim, Simulation(world, sim), zenoh_path


def run_with_signals(coro_factory: Any) -> Any:
    """Run the daemon; SIGINT and SIGTERM set its shutdown event (a clean stop)."""

    async def runner() -> Any:
        shutdown = asyncio.Event()
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(sig, shutdown.set)
        try:
            return await coro_factory(shutdown)
        finally:
            for sig in (signal.SIGINT, signal.SIGTERM):
                loop.remove_signal_handler(sig)

    return asyncio.run(runner())


def print_progress(state: DaemonState, sim_s: float, wall_s: float) -> None:
    speed = sim_s / wall_s if wall_s > 0 else 0.0
    pose = state.pose
    where = f"pose ({pose[0]:6.2f}, {pose[1]:6.2f}, {math.degrees(pose[2]):5.0f}°)" if pose else ""
    battery = f"battery {state.battery_v:.2f} V" if state.battery_v else ""
    motors = state.motors
    moving = ""
    if motors is not None:
        moving = f"v {motors.v_m_s:+.2f} m/s w {motors.w_rad_s:+.2f} rad/s"
        if motors.stopped_reason:
            moving = f"stopped: {motors.stopped_reason}"
    print(
        f"[{sim_s:8.1f} s sim, x{speed:5.1f}] {state.mode}  {where}  {battery}  {moving}",
        flush=True,
    )


def _sim(args: argparse.Namespace) -> int:
    if not args.manual:
        return _mission(args)
    robot, sim, simulation, zenoh_path = sim_settings(args)
    pace = "fast-forward" if sim.fast_forward else f"x{sim.time_scale:g} real time"
    print(
        f"ductd sim: world '{simulation.world.name}' ({simulation.world.source}), {pace}, "
        f"robot '{robot.robot_id}', bus {zenoh_path}. Ctrl-C stops.\n"
        "From another terminal: `ductctl status`, `ductctl echo scan`, "
        "`ductctl drive --speed 0.08 --duration 5`, or `ductctl drive` for the keyboard.",
        flush=True,
    )
    result: RunResult = run_with_signals(
        lambda shutdown: run_daemon(
            robot,
            zenoh_path,
            shutdown,
            backend=SimBackend(robot, simulation),
            duration_s=args.duration,
            progress=None if args.quiet else print_progress,
        )
    )
    counts = ", ".join(f"{k} {v}" for k, v in sorted(result.counters.items()) if v)
    print(
        f"ductd sim: {result.outcome} after {result.sim_time_s:.1f} s simulated "
        f"({result.wall_time_s:.1f} s wall). {counts}",
        flush=True,
    )
    return 0 if result.outcome in OK_OUTCOMES else 1


def _mission(args: argparse.Namespace) -> int:
    """The autonomous mission in simulation, until it ends; its run folder written."""
    if args.time_scale is None and not args.fast_forward:
        args.fast_forward = True  # headless by default: as fast as the tasks keep up
    robot, sim, simulation, zenoh_path = sim_settings(args)
    resume: ResumePoint | None = None
    if args.resume is not None:
        if args.out is not None and args.out.resolve() != args.resume.resolve():
            raise ResumeError("--resume RUN_DIR carries on in RUN_DIR: leave --out out")
        resume = load_resume_point(args.resume, default_config("urg").grid)
        placed = read_sim_state(args.resume, simulation.world.name)
    out_dir = (
        args.resume
        or args.out
        or Path("runs") / f"{simulation.world.name}-{time.strftime('%Y%m%d-%H%M%S')}"
    )
    out_dir.mkdir(parents=True, exist_ok=True)
    pace = "fast-forward" if sim.fast_forward else f"x{sim.time_scale:g} real time"
    print(
        f"ductd sim: mission in world '{simulation.world.name}' ({simulation.world.source}), "
        f"explorer {args.explorer}, {pace}, run folder {out_dir}. Ctrl-C stops.",
        flush=True,
    )
    backend = StateKeepingSim(robot, simulation, out_dir)
    if resume is not None:
        backend.world.place_in_map(*placed)
        print(f"ductd sim: resuming {resume.describe()}", flush=True)
    options = MissionOptions(explorer=args.explorer, truth=backend.world.pose_in_map)
    profiler = TaskProfiler()
    result: RunResult = run_with_signals(
        lambda shutdown: run_daemon(
            robot,
            zenoh_path,
            shutdown,
            backend=backend,
            duration_s=mission_time_limit_s(args.timeout, args.duration),
            progress=None if args.quiet else print_progress,
            progress_every_s=5.0,
            mission=options,
            map_dir=out_dir,
            video_dir=out_dir / "video",
            record_dir=None if args.no_record else out_dir / "recording",
            profiler=profiler,
            resume=resume,
        )
    )
    figures = write_mission_outputs(
        out_dir, robot, simulation, backend, options, result,
        profile=profile_json(profiler.snapshot()),
    )  # fmt: skip
    print(f"ductd sim: {figures.line()}", flush=True)
    print(f"ductd sim: wrote {out_dir}/ (report.json, map.png, trajectory.csv, ...)", flush=True)
    return 0 if figures.outcome == "complete" else 1


def mission_time_limit_s(timeout_s: float, duration_s: float | None) -> float:
    """A simulated mission ends at ``--timeout``, or at ``--duration`` when that is sooner
    (both simulated seconds)."""
    return timeout_s if duration_s is None else min(timeout_s, duration_s)


def resume_for_run(args: argparse.Namespace, runs: Path) -> ResumePoint | None:
    """What ``ductd run --resume`` carries on (``None``: a new run); ``ResumeError`` when
    the run to resume cannot be (a bad state file): never a new map frame over it."""
    if args.resume is None:
        return None
    if args.resume != RESUME_AUTO:
        return load_resume_point(Path(args.resume), default_config("urg").grid)
    run_dir, notes = find_run_to_resume(runs)
    for note in notes:
        log.info("resume: %s", note)
    if run_dir is None:
        log.info("resume: no unfinished run of this boot under %s: a new run", runs)
        return None
    try:
        return load_resume_point(run_dir, default_config("urg").grid)
    except NothingToResume as exc:
        log.info("resume: %s; a new run", exc)
        return None


def _run(args: argparse.Namespace) -> int:
    robot = load_robot_config(args.config)
    zenoh_path = args.zenoh or resolve(args.config, robot.bus.zenoh_config)
    runs = Path(os.environ.get("STATE_DIRECTORY", "runs"))
    resume = resume_for_run(args, runs)  # before any device is touched
    backend = RealBackend(robot)
    run_dir = args.run_dir or runs / time.strftime("run-%Y%m%d-%H%M%S")
    auto_start = args.autostart
    if resume is not None:
        run_dir = resume.run_dir
        auto_start = resume.facts.mission_mode not in NOT_RUNNING  # it was under way
        print(f"ductd: resuming {resume.describe()}", flush=True)
    print(f"ductd: robot '{robot.robot_id}' on its hardware, bus {zenoh_path}", flush=True)
    result: RunResult = run_with_signals(
        lambda shutdown: run_daemon(
            robot,
            zenoh_path,
            shutdown,
            backend=backend,
            progress=None if args.quiet else print_progress,
            video_dir=resolve(args.config, robot.video.dir),
            record_dir=run_dir / "recording",
            map_dir=run_dir,
            mission=MissionOptions(
                settings=MissionSettings(auto_start=auto_start, end_when_done=False)
            ),
            resume=resume,
        )
    )
    # a clean stop ends the run: the next start (a restart after a crash skips this) is
    # a new one. Not a resumed run that never relocalised: its files stay as they were,
    # for another attempt
    lost = result.counters.get("resume_restored", 0) > result.counters.get("resume_relocalised", 0)
    if not lost:
        end = {"outcome": result.outcome, "daemon_time_s": round(result.sim_time_s, 3)}
        atomic_write_bytes(run_dir / RUN_END_NAME, (json.dumps(end) + "\n").encode())
    print(f"ductd: {result.outcome} after {result.sim_time_s:.1f} s", flush=True)
    return 0 if result.outcome in OK_OUTCOMES else 1


def _check_hardware(args: argparse.Namespace) -> int:
    from drivers.real import make_real_devices

    from .clock import WallClock
    from .hardware import format_table, probe_all

    robot = load_robot_config(args.config)
    devices = make_real_devices(robot.devices, robot.spec, WallClock())
    probes = asyncio.run(probe_all(devices, robot.devices, args.timeout))
    print(format_table(probes))
    failed = [p.device for p in probes if not p.ok]
    if failed:
        print(f"{len(failed)} of {len(probes)} devices failed: {', '.join(failed)}")
    return 1 if failed else 0


def _world(args: argparse.Namespace) -> int:
    if args.world_command == "check":
        for path in args.worlds:
            world = load_world(path)
            print(
                f"{path}: ok ({world.name}: {len(world.ducts)} ducts, {len(world.holes)} holes, "
                f"{len(world.bars)} bars, {len(world.bumps)} bumps, {len(world.boxes)} boxes)"
            )
        return 0
    if args.world_command == "draw":
        from drivers.sim.render import render_world_png

        world = load_world(args.world)
        out = args.out or args.world.with_suffix(".png")
        render_world_png(world, out, px_per_m=args.px_per_m)
        print(f"wrote {out}")
        return 0
    from drivers.sim.worldgen import generate_world, world_to_toml

    world = generate_world(
        args.seed,
        total_length_m=args.length,
        loops=args.loops,
        trapdoors=args.trapdoors,
        bars=args.bars,
        bumps=args.bumps,
        narrow_branches=args.narrow,
    )
    args.out.write_text(world_to_toml(world), encoding="utf-8")
    print(f"wrote {args.out} ({world.name}: {len(world.ducts)} ducts)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
