"""Run recording: what it costs the daemon and how much it writes.

1. The simulated daemon in fast-forward on a world, driving out and back, for
   ``--seconds`` of simulated time, with and without the recorder task in its TaskGroup
   (each in a fresh process): processor time of the whole process (Zenoh's threads
   included), messages recorded, MB per simulated minute. The difference in processor
   time divided by the messages recorded is the recorder's cost per message on the bus.
2. The messages of that recording written again into a fresh :class:`RunRecorder`
   (no bus): µs per message, raw only and with the Foxglove views, per compression,
   MB per simulated minute, and the longest flush.
3. Reading: ``ductctl record info`` (a full scan) and recovering a copy cut short.

    python benchmarks/bench_record.py [--world t_junction] [--seconds 60] [--mapping]
"""

from __future__ import annotations

import argparse
import asyncio
import multiprocessing
import shutil
import tempfile
import time
from pathlib import Path
from typing import Any

from drivers.sim.config import SimConfig
from drivers.sim.world import load_world
from ductd.backends import SimBackend, Simulation, TaskContext
from ductd.bus import topics
from ductd.bus.messages import VelocityCommand
from ductd.bus.session import Bus, endpoint_config
from ductd.config import CONFIG_DIR, RobotConfig
from ductd.daemon import run_daemon
from ductd.profile import TaskProfiler
from ductd.record import RecorderConfig, RunRecorder, iter_messages
from ductd.record.info import summarise
from ductd.record.mcapio import recording_files
from ductd.record.writer import recover_file
from ductd.tasks.recorder import run_recorder


class BenchSim(SimBackend):
    """The simulation, a drive out and back on the daemon's clock, perhaps the recorder."""

    def __init__(self, run_dir: Path | None, *args: Any) -> None:
        super().__init__(*args)
        self.recorder = RunRecorder(run_dir, RecorderConfig()) if run_dir else None

    def start_tasks(self, tg: asyncio.TaskGroup, ctx: TaskContext) -> None:
        super().start_tasks(tg, ctx)
        if self.recorder is not None:
            tg.create_task(
                run_recorder(ctx.bus, self.recorder, self.clock, events=ctx.events),
                name="recorder",
            )
        tg.create_task(self._drive(ctx.bus))

    async def _drive(self, bus: Bus) -> None:
        commands = bus.publisher(topics.CMD_VEL)
        while True:
            direction = 1.0 if self.clock.now() % 20.0 < 11.0 else -1.0
            commands.put(VelocityCommand(v_m_s=0.08 * direction, w_rad_s=0.0, source="bench"))
            await self.clock.sleep(0.1)


def _daemon_run(world: str, seconds: float, run_dir: str | None, mapping: bool, queue: Any) -> None:
    robot = RobotConfig()
    world_path = CONFIG_DIR / "worlds" / f"{world}.toml"
    sim = SimConfig.model_validate({"fast_forward": True, "world": world_path})
    tmp = Path(tempfile.mkdtemp(prefix="ductd-", dir="/tmp"))
    backend = BenchSim(
        Path(run_dir) if run_dir else None, robot, Simulation(load_world(world_path), sim)
    )
    profiler = TaskProfiler()
    cpu0, wall0 = time.process_time(), time.perf_counter()
    result = asyncio.run(
        run_daemon(
            robot,
            endpoint_config(f"unixsock-stream/{tmp}/z.sock"),
            asyncio.Event(),
            backend=backend,
            duration_s=seconds,
            mapping=mapping,
            profiler=profiler,
        )
    )
    stats = backend.recorder.stats if backend.recorder else None
    # the recorder's own steps (draining, writing, flushing), as the profiler counted them
    task_cpu_s = sum(t.cpu_s for t in profiler.snapshot().tasks if t.task.startswith("recorder"))
    queue.put(
        {
            "cpu_s": time.process_time() - cpu0,
            "wall_s": time.perf_counter() - wall0,
            "sim_s": result.sim_time_s,
            "messages": stats.messages if stats else 0,
            "views": stats.views if stats else 0,
            "flushes": stats.flushes if stats else 0,
            "max_flush_ms": 1e3 * stats.max_flush_s if stats else 0.0,
            "task_cpu_s": task_cpu_s,
        }
    )
    shutil.rmtree(tmp, ignore_errors=True)


def daemon_run(world: str, seconds: float, run_dir: Path | None, mapping: bool) -> dict[str, Any]:
    ctx = multiprocessing.get_context("spawn")
    queue = ctx.Queue()
    process = ctx.Process(
        target=_daemon_run, args=(world, seconds, str(run_dir) if run_dir else None, mapping, queue)
    )
    process.start()
    out: dict[str, Any] = queue.get(timeout=600)
    process.join()
    return out


def least(runs: Any) -> dict[str, Any]:
    """The run that took the least processor time (the machine may be shared)."""
    return min(runs, key=lambda r: r["cpu_s"])


def dir_bytes(run_dir: Path) -> int:
    return sum(p.stat().st_size for p in recording_files(run_dir))


def rewrite(
    messages: list[Any], config: RecorderConfig, out: Path
) -> tuple[float, float, float, int]:
    """(µs per message, mean and longest flush ms, bytes) writing ``messages`` again, one
    flush per recorded second as on the robot (best of 3)."""
    best = (float("inf"), 0.0, 0.0, 0)
    for _ in range(3):
        shutil.rmtree(out, ignore_errors=True)
        recorder = RunRecorder(out, config)
        start = time.process_time()
        last_t = messages[0].log_time_ns
        for key, encoding, payload, t in messages:
            recorder.write(key, encoding, payload, t)
            if t - last_t >= 1_000_000_000:  # flush once per recorded second
                recorder.flush()
                last_t = t
        recorder.close()
        us = 1e6 * (time.process_time() - start) / len(messages)
        stats = recorder.stats
        mean_ms = 1e3 * stats.flush_s / max(stats.flushes, 1)
        best = min(best, (us, mean_ms, 1e3 * stats.max_flush_s, dir_bytes(out)))
    return best


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--world", default="t_junction")
    parser.add_argument("--seconds", type=float, default=60.0, help="simulated seconds")
    parser.add_argument("--mapping", action="store_true", help="run SLAM (adds the map topic)")
    parser.add_argument("--repeat", type=int, default=3, help="runs of each; the least counts")
    args = parser.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="ductd-bench-"))
    run_dir = tmp / "run"
    try:
        print(f"# {args.world}, {args.seconds:g} simulated s, fast-forward, mapping={args.mapping}")
        bare = least(
            daemon_run(args.world, args.seconds, None, args.mapping) for _ in range(args.repeat)
        )
        runs = []
        for _ in range(args.repeat):
            shutil.rmtree(run_dir, ignore_errors=True)
            runs.append(daemon_run(args.world, args.seconds, run_dir, args.mapping))
        rec = least(runs)
        minutes = rec["sim_s"] / 60.0
        size = dir_bytes(run_dir)
        print(
            f"daemon without recorder: {bare['cpu_s']:.2f} s processor, {bare['wall_s']:.2f} s wall"
        )
        print(
            f"daemon with recorder:    {rec['cpu_s']:.2f} s processor, {rec['wall_s']:.2f} s wall; "
            f"{rec['messages']} messages + {rec['views']} Foxglove views, "
            f"{rec['flushes']} flushes (longest {rec['max_flush_ms']:.1f} ms)"
        )
        extra_us = 1e6 * (rec["cpu_s"] - bare["cpu_s"]) / max(rec["messages"], 1)
        task_us = 1e6 * rec["task_cpu_s"] / max(rec["messages"], 1)
        print(
            f"recording overhead in the daemon: {extra_us:.1f} µs processor per bus message "
            f"(process with minus without; the recorder task's own steps: {task_us:.1f} µs); "
            f"{rec['messages'] / rec['sim_s']:.0f} messages per simulated s; "
            f"{size / 1e6 / minutes:.2f} MB per simulated minute (zstd, with views)"
        )

        messages = list(iter_messages(run_dir))
        print(f"\n# writing the {len(messages)} recorded messages again (no bus)")
        print("compression  views  µs/message  flush ms mean / max  MB/simulated min")
        for compression in ("zstd", "lz4", "none"):
            for views in (True, False):
                config = RecorderConfig(compression=compression, foxglove=views, fsync=False)
                us, mean_ms, max_ms, nbytes = rewrite(messages, config, tmp / "again")
                print(
                    f"{compression:<11}  {'yes' if views else 'no':<5}  {us:>10.1f}  "
                    f"{mean_ms:>9.2f} / {max_ms:>6.2f}  {nbytes / 1e6 / minutes:>16.2f}"
                )

        start = time.perf_counter()
        summary = summarise(run_dir)
        info_s = time.perf_counter() - start
        (first, *_) = recording_files(run_dir)
        torn = tmp / "torn.mcap"
        data = first.read_bytes()
        torn.write_bytes(data[: int(len(data) * 0.9)])
        start = time.perf_counter()
        report = recover_file(torn)
        recover_s = time.perf_counter() - start
        print(
            f"\nrecord info: {summary.messages} messages, {size / 1e6:.1f} MB in {info_s:.2f} s; "
            f"recovering 90% of {len(data) / 1e6:.1f} MB: {recover_s:.2f} s "
            f"({report.messages} messages kept, {report.dropped_bytes} bytes dropped)"
        )
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
