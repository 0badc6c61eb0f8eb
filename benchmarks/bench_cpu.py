"""Processor use of the daemon at real-time rate, per task (plain script, not a test).

    python benchmarks/bench_cpu.py                      # 60 s, t_junction, out and back
    python benchmarks/bench_cpu.py --duration 20 --idle --world configs/worlds/loop.toml
    python benchmarks/bench_cpu.py --compare            # also a run without the profiler
    python benchmarks/bench_cpu.py --mission --duration 90   # the whole mission, as ductd sim

First the profiler's own cost per coroutine step (bare ``send`` and through the event loop).
Then the daemon runs in this process with the simulated twins, paced at real time
(``time_scale`` 1), for ``--duration`` wall seconds; an operator in another process (as
``ductctl`` would be) drives the robot out and back along the start duct (or, ``--idle``,
only listens) and keeps the status messages for the rates per topic. Every task is
profiled through :meth:`ductd.profile.TaskProfiler.installed` (the loop's task factory,
``run_daemon`` unmodified; should the daemon run its own profiler, the two nest and this
one's figures include the other's cost). The whole daemon's share of one core comes from
``time.process_time()`` and, as a cross-check, ``resource.getrusage`` over the same
window (set-up and shutdown excluded). Target: at most 10 % of one core.

``--mission`` measures what ``ductd sim --time-scale 1`` runs instead: the autonomous
mission (``--explorer``) drives the robot (the operator only listens), with everything
``ductd sim --out`` adds: the SLAM snapshots and pose file, the video, the MCAP recording
and ``sim-state.json``, all in a temporary run folder. Should the mission end before
``--duration``, the window closes when the daemon has stopped. ``--control-hz`` runs the
mission's tick at another rate (a study of what that rate costs).
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import multiprocessing
import resource
import sys
import tempfile
import time
import types
from collections.abc import Callable, Coroutine, Generator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

# runnable from a checkout as ``python benchmarks/bench_cpu.py`` (as bench_straight_duct.py)
sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from drivers.sim.config import SimConfig
from drivers.sim.world import load_world
from ductd.backends import Backend, SimBackend, Simulation
from ductd.bus import topics
from ductd.bus.messages import DaemonStatus, VelocityCommand
from ductd.bus.session import endpoint_config, open_bus
from ductd.clock import SimClock
from ductd.config import CONFIG_DIR, load_robot_config, load_sim_config
from ductd.daemon import RunResult, run_daemon
from ductd.mission.run import EXPLORERS, MissionOptions
from ductd.mission.simresume import StateKeepingSim
from ductd.profile import ProfileSnapshot, TaskProfiler, profile_json, profile_table
from ductd.tasks.mission import MissionSettings

TARGET_PERCENT = 10.0


# --- the profiler's cost per step ------------------------------------------------------


@types.coroutine
def _yield_once() -> Generator[None, None, None]:
    yield


async def _steps(n: int) -> None:
    for _ in range(n):
        await _yield_once()


def _drive(coro: Coroutine[Any, Any, None]) -> None:
    with contextlib.suppress(StopIteration):
        while True:
            coro.send(None)


def _best_us_per_step(run: Callable[[], None], steps: int, rounds: int = 7) -> float:
    run()  # warm up
    best_s = float("inf")
    for _ in range(rounds):
        start = time.perf_counter()
        run()
        best_s = min(best_s, time.perf_counter() - start)
    return 1e6 * best_s / steps


def bare_step_overhead_us(steps: int = 200_000) -> tuple[float, float]:
    """(µs per step driving a coroutine with send(), the same wrapped)."""
    profiler = TaskProfiler()
    bare = _best_us_per_step(lambda: _drive(_steps(steps)), steps)
    wrapped = _best_us_per_step(lambda: _drive(profiler.wrap(_steps(steps), "x")), steps)
    return bare, wrapped


def loop_step_overhead_us(tasks: int = 20, steps: int = 5_000) -> tuple[float, float]:
    """(µs per task step through the event loop, the same with every task profiled)."""

    async def spin() -> None:
        for _ in range(steps):
            await asyncio.sleep(0)

    async def many(profiled: bool) -> None:
        profiler = TaskProfiler()
        with profiler.installed() if profiled else contextlib.nullcontext():
            async with asyncio.TaskGroup() as tg:
                for i in range(tasks):
                    tg.create_task(spin(), name=f"spin{i}")

    def run(profiled: bool) -> Callable[[], None]:
        return lambda: asyncio.run(many(profiled))

    total = tasks * (steps + 1)
    return _best_us_per_step(run(False), total, 5), _best_us_per_step(run(True), total, 5)


# --- the daemon at real time -----------------------------------------------------------


async def _operator(
    endpoint: str, robot_id: str, drive: bool, until_s: float, linked: Any, stop: Any, out: Any
) -> None:
    """Drive out and back on the daemon's clock; average the status rates up to ``until_s``."""
    async with open_bus(endpoint_config(endpoint, listen=False), robot_id) as bus:
        commands = bus.publisher(topics.CMD_VEL)
        ticks = bus.subscribe(topics.CLOCK, depth=4)
        statuses = bus.subscribe(topics.STATUS, depth=64)
        await bus.wait_alive()
        await asyncio.sleep(0.2)  # let both sides learn each other's subscriptions
        linked.set()
        kept: list[DaemonStatus] = []
        while not stop.is_set():
            try:
                tick = await asyncio.wait_for(ticks.recv(), 0.2)
            except TimeoutError:
                continue
            while (status := statuses.poll()) is not None:
                if status.stamp_s <= until_s:
                    kept.append(status)
            if drive:
                # out and back along the start duct: 11 s forward, 9 s backward
                direction = 1.0 if tick.stamp_s % 20.0 < 11.0 else -1.0
                commands.put(VelocityCommand(v_m_s=0.05 * direction, w_rad_s=0.0, source="bench"))
        names = {name for s in kept for name in s.rates_hz}
        rates = {n: sum(s.rates_hz.get(n, 0.0) for s in kept) / len(kept) for n in names}
        out.put({"rates_hz": rates, "statuses": len(kept)})


def _operator_process(*args: Any) -> None:
    asyncio.run(_operator(*args))


@dataclass
class CpuRun:
    wall_s: float
    process_cpu_s: float
    rusage_cpu_s: float
    profile: ProfileSnapshot | None
    rates_hz: dict[str, float]
    result: RunResult
    sim_s: float  # simulated seconds in the window (less than wall_s on a busy machine)

    @property
    def percent(self) -> float:
        return 100.0 * self.process_cpu_s / self.wall_s

    @property
    def rusage_percent(self) -> float:
        return 100.0 * self.rusage_cpu_s / self.wall_s

    @property
    def per_sim_percent(self) -> float:
        """Processor seconds per simulated second: the share of one core at real time
        when the machine keeps up (robust to a loaded machine that makes time lag)."""
        return 100.0 * self.process_cpu_s / max(self.sim_s, 1e-9)


def _rusage_cpu_s() -> float:
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return usage.ru_utime + usage.ru_stime


@dataclass(frozen=True)
class MissionRun:
    """What ``--mission`` adds to the run: the mission and the outputs of ``ductd sim``."""

    explorer: str = "mapedge"
    control_hz: float | None = None  # None: the mission's default


def _daemon_options(mission: MissionRun | None, backend: Backend, run_dir: Path) -> dict[str, Any]:
    """``run_daemon``'s keywords for the run: nothing more, or what ``ductd sim`` passes."""
    if mission is None:
        return {}
    settings = (
        MissionSettings()
        if mission.control_hz is None
        else MissionSettings(control_hz=mission.control_hz)
    )
    assert isinstance(backend, SimBackend)
    return {
        "mission": MissionOptions(
            explorer=mission.explorer, settings=settings, truth=backend.world.pose_in_map
        ),
        "map_dir": run_dir,
        "video_dir": run_dir / "video",
        "record_dir": run_dir / "recording",
    }


async def run_real_time(
    world_path: Path,
    duration_s: float,
    *,
    drive: bool,
    profiled: bool,
    mission: MissionRun | None = None,
) -> CpuRun:
    robot = load_robot_config(CONFIG_DIR / "robot.toml")
    base = load_sim_config(CONFIG_DIR / "sim.toml")
    sim = SimConfig.model_validate(
        {**base.model_dump(), "world": world_path, "time_scale": 1.0, "fast_forward": False}
    )
    simulation = Simulation(load_world(world_path), sim)
    profiler = TaskProfiler()
    spawn = multiprocessing.get_context("spawn")
    linked, stop, out = spawn.Event(), spawn.Event(), spawn.Queue()
    with (
        tempfile.TemporaryDirectory(prefix="ductd-", dir="/tmp") as tmp,
        profiler.installed() if profiled else contextlib.nullcontext(),
    ):
        run_dir = Path(tmp) / "run"
        run_dir.mkdir()
        backend: Backend = (
            StateKeepingSim(robot, simulation, run_dir)
            if mission is not None
            else SimBackend(robot, simulation, SimClock(time_scale=1.0))
        )
        clock = backend.clock
        assert isinstance(clock, SimClock)
        endpoint = f"unixsock-stream/{tmp}/cpu.sock"
        operator = spawn.Process(
            target=_operator_process,
            args=(endpoint, robot.robot_id, drive, duration_s, linked, stop, out),
            daemon=True,
        )
        try:
            with clock.busy():  # simulated time starts once the operator is connected
                daemon = asyncio.create_task(
                    run_daemon(
                        robot,
                        endpoint_config(endpoint),
                        asyncio.Event(),
                        backend=backend,
                        duration_s=duration_s + 1.0,  # the window closes before shutdown
                        **_daemon_options(mission, backend, run_dir),
                    ),
                    name="supervisor",
                )
                await asyncio.sleep(0.1)
                operator.start()
                if not await asyncio.to_thread(linked.wait, 30.0):
                    daemon.cancel()
                    raise RuntimeError("the bench operator never connected")
                profiler.reset()
                wall0_s, cpu0_s, rusage0_s, sim0_s = (
                    time.perf_counter(),
                    time.process_time(),
                    _rusage_cpu_s(),
                    clock.now(),
                )
            # the window: ``duration_s``, or until a mission ends the daemon
            await asyncio.wait({daemon}, timeout=duration_s)
            wall_s, sim_s = time.perf_counter() - wall0_s, clock.now() - sim0_s
            cpu_s, rusage_s = time.process_time() - cpu0_s, _rusage_cpu_s() - rusage0_s
            snapshot = profiler.snapshot() if profiled else None
            result = await daemon
            stop.set()
            report = await asyncio.to_thread(out.get, True, 30.0)
        finally:
            stop.set()
            await asyncio.to_thread(operator.join, 10.0)
            if operator.is_alive():
                operator.kill()
    rates = report["rates_hz"]
    return CpuRun(
        wall_s,
        cpu_s,
        rusage_s,
        snapshot.with_topics(rates) if snapshot else None,
        rates,
        result,
        sim_s,
    )


def _print_run(label: str, run: CpuRun) -> None:
    verdict = "ok" if run.percent <= TARGET_PERCENT else "OVER TARGET"
    print(
        f"{label}: whole daemon {run.percent:.2f} % of one core "
        f"(process_time {run.process_cpu_s:.2f} s, getrusage {run.rusage_percent:.2f} %) "
        f"over {run.wall_s:.1f} s wall, {run.sim_s:.1f} s simulated "
        f"({run.per_sim_percent:.2f} % per simulated second); "
        f"target <= {TARGET_PERCENT:g} %: {verdict}",
        flush=True,
    )
    if run.sim_s < 0.97 * run.wall_s:
        print(
            f"  (simulated time lagged the wall clock: the machine is busy; the figure per "
            f"simulated second, {run.per_sim_percent:.2f} %, is the one to compare)",
            flush=True,
        )


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--duration", type=float, default=60.0, help="wall seconds measured")
    parser.add_argument(
        "--world", type=Path, default=CONFIG_DIR / "worlds" / "t_junction.toml", help="world"
    )
    parser.add_argument("--idle", action="store_true", help="the operator sends no command")
    parser.add_argument(
        "--mission", action="store_true", help="the whole mission drives, as in ductd sim"
    )
    parser.add_argument("--explorer", choices=EXPLORERS, default="mapedge", help="(--mission)")
    parser.add_argument("--control-hz", type=float, help="(--mission) the mission's tick rate")
    parser.add_argument("--compare", action="store_true", help="also a run without profiler")
    parser.add_argument("--json", type=Path, help="write the profile (report.json form) here")
    parser.add_argument("--skip-overhead", action="store_true", help="no per-step figures")
    args = parser.parse_args()
    if not args.duration > 0:
        parser.error(f"--duration must be positive, got {args.duration}")
    if args.control_hz is not None and not (args.mission and args.control_hz > 0):
        parser.error("--control-hz needs --mission and a positive rate")
    mission = MissionRun(args.explorer, args.control_hz) if args.mission else None

    if not args.skip_overhead:
        bare, wrapped = bare_step_overhead_us()
        looped, looped_profiled = loop_step_overhead_us()
        print("profiler cost per coroutine step (best of rounds):")
        print(
            f"  send() only      {bare:6.3f} µs bare, {wrapped:6.3f} µs profiled: "
            f"+{wrapped - bare:.3f} µs"
        )
        print(
            f"  via event loop   {looped:6.3f} µs bare, {looped_profiled:6.3f} µs profiled: "
            f"+{looped_profiled - looped:.3f} µs"
        )
        print(flush=True)

    if mission is not None:
        rate = f", control at {mission.control_hz:g} Hz" if mission.control_hz else ""
        mode = f"the whole mission, explorer {mission.explorer}{rate}"
    else:
        mode = "idle" if args.idle else "driven out and back"
    drive = not args.idle and mission is None
    print(
        f"daemon at real time on {args.world.stem} ({mode}) for {args.duration:g} s ...", flush=True
    )
    run = asyncio.run(
        run_real_time(args.world, args.duration, drive=drive, profiled=True, mission=mission)
    )
    assert run.profile is not None
    print(profile_table(run.profile))
    print()
    _print_run("profiled", run)
    if args.compare:
        plain = asyncio.run(
            run_real_time(args.world, args.duration, drive=drive, profiled=False, mission=mission)
        )
        _print_run("without profiler", plain)
    if args.json:
        args.json.write_text(json.dumps(profile_json(run.profile), indent=2) + "\n")
        print(f"profile written to {args.json}")
    return 0 if run.percent <= TARGET_PERCENT else 1


if __name__ == "__main__":
    raise SystemExit(main())
