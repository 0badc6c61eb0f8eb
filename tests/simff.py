"""The daemon with simulated twins in fast-forward, driven from inside its own event loop.

``tests/simrun.py`` drives from a second Zenoh session, which cannot follow a
fast-forward clock (its commands would arrive late in simulated time). Here the driver
and the recorders are tasks of the daemon's own ``TaskGroup`` (a ``SimBackend`` that
starts them with its own tasks), on the daemon's bus: a put in the same session is
delivered on the loop before the clock moves again, so the drive sees every ground-truth
pose at its simulated time and the run is as fast as the daemon's processing allows.
The drive steers on ground truth (``sim/pose``) only; the daemon under test never sees it.
"""

from __future__ import annotations

import asyncio
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from drivers.sim.config import SimConfig
from drivers.sim.world import load_world
from ductd.backends import SimBackend, Simulation, TaskContext
from ductd.bus import topics
from ductd.bus.session import Bus, endpoint_config
from ductd.clock import SimClock
from ductd.config import RobotConfig
from ductd.daemon import RunResult, run_daemon

from .simrun import DriveFn

DRIVE_PERIOD_S = 0.1


@dataclass
class FastRun:
    result: RunResult
    wall_s: float
    messages: dict[str, list[Any]] = field(default_factory=dict)

    def of(self, name: str) -> list[Any]:
        return self.messages.get(name, [])


class _DrivenBackend(SimBackend):
    """A ``SimBackend`` that also runs the drive and the recorders (see module doc)."""

    def __init__(
        self,
        robot: RobotConfig,
        simulation: Simulation,
        clock: SimClock,
        drive: DriveFn,
        done: Callable[[], bool],
        record: list[topics.Topic[Any]],
        messages: dict[str, list[Any]],
        linger_s: float,
    ) -> None:
        super().__init__(robot, simulation, clock)
        self._drive_fn = drive
        self._done = done
        self._record = record
        self._messages = messages
        self._linger_s = linger_s

    def start_tasks(self, tg: asyncio.TaskGroup, ctx: TaskContext) -> None:
        super().start_tasks(tg, ctx)
        for topic in self._record:
            tg.create_task(self._recorder(ctx.bus, topic), name=f"record-{topic.name}")
        tg.create_task(self._driver(ctx), name="test-drive")

    async def _recorder(self, bus: Bus, topic: topics.Topic[Any]) -> None:
        store = self._messages.setdefault(topic.name, [])
        async for message in bus.subscribe(topic, depth=100_000):
            store.append(message)

    async def _driver(self, ctx: TaskContext) -> None:
        commands = ctx.bus.publisher(topics.CMD_VEL)
        clock = self.clock
        finished_at: float | None = None
        while True:
            await clock.sleep(DRIVE_PERIOD_S)
            command = self._drive_fn(ctx.bus, clock.now())
            if command is not None:
                commands.put(command)
            if finished_at is None and self._done():
                finished_at = clock.now()
            if finished_at is not None and clock.now() - finished_at >= self._linger_s:
                ctx.shutdown.set()
                return


def run_fast(
    world_path: Path,
    drive: DriveFn,
    done: Callable[[], bool],
    *,
    max_duration_s: float,
    record: list[topics.Topic[Any]] | None = None,
    robot: RobotConfig | None = None,
    linger_s: float = 2.0,
    daemon_options: dict[str, Any] | None = None,
    **sim_settings: Any,
) -> FastRun:
    """Run until ``done()`` (plus ``linger_s``) or ``max_duration_s`` simulated seconds."""
    robot = robot or RobotConfig()
    sim = SimConfig.model_validate({"fast_forward": True, "world": world_path, **sim_settings})
    world = load_world(world_path)
    messages: dict[str, list[Any]] = {}
    wanted: list[topics.Topic[Any]] = (
        record if record is not None else [topics.SIM_POSE, topics.POSE, topics.ODOM]
    )

    async def main(folder: str) -> RunResult:
        clock = SimClock(fast_forward=True)
        backend = _DrivenBackend(
            robot, Simulation(world, sim), clock, drive, done, wanted, messages, linger_s
        )
        return await run_daemon(
            robot,
            endpoint_config(f"unixsock-stream/{folder}/z.sock"),
            asyncio.Event(),
            backend=backend,
            duration_s=max_duration_s,
            **(daemon_options or {}),
        )

    with tempfile.TemporaryDirectory(prefix="ductd-ff-", dir="/tmp") as folder:
        start = time.perf_counter()
        result = asyncio.run(main(folder))
        wall_s = time.perf_counter() - start
    return FastRun(result, wall_s, messages)
