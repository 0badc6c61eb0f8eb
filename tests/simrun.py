"""Running the daemon with simulated twins inside a test, plus a second Zenoh session.

The daemon runs in this process, paced at ``time_scale`` times real time (an operator in
another session cannot keep up with fast-forward: its commands would arrive late in
simulated time); the "operator" is a separate Zenoh session over a unix socket, as
``ductctl`` would be.
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
from collections.abc import Awaitable, Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from drivers.sim.config import SimConfig
from drivers.sim.world import load_world
from ductd.backends import SimBackend, Simulation
from ductd.bus import topics
from ductd.bus.codec import MessageError
from ductd.bus.messages import VelocityCommand
from ductd.bus.session import Bus, decode_any, endpoint_config, open_bus
from ductd.clock import SimClock
from ductd.config import RobotConfig
from ductd.daemon import RunResult, run_daemon

DriveFn = Callable[[Bus, float], VelocityCommand | None]


@dataclass
class Recorded:
    result: RunResult
    messages: dict[str, list[Any]] = field(default_factory=dict)

    def of(self, name: str) -> list[Any]:
        return self.messages.get(name, [])


async def _operator(
    endpoint: str,
    robot_id: str,
    drive: DriveFn | None,
    extra: Callable[[Bus, float], Awaitable[None]] | None,
    messages: dict[str, list[Any]],
    linked: asyncio.Event,
    stop: asyncio.Event,
) -> None:
    async with open_bus(endpoint_config(endpoint, listen=False), robot_id) as bus:
        everything = bus.subscribe_raw(f"duct/{robot_id}/**", depth=100_000)
        commands = bus.publisher(topics.CMD_VEL)
        ticks = bus.subscribe(topics.CLOCK, depth=4)
        await bus.wait_alive()
        await asyncio.sleep(0.2)  # let both sides learn each other's subscriptions
        linked.set()

        async def record() -> None:
            while True:
                sample = await everything.get()
                try:
                    topic, message = decode_any(sample)
                except MessageError:
                    continue  # what a test sent on purpose
                if topic is not None:
                    messages.setdefault(topic.name, []).append(message)

        recorder = asyncio.create_task(record())
        try:
            while not stop.is_set():
                try:
                    tick = await asyncio.wait_for(ticks.recv(), 0.2)
                except TimeoutError:
                    continue
                if drive is not None:
                    command = drive(bus, tick.stamp_s)
                    if command is not None:
                        commands.put(command)
                if extra is not None:
                    await extra(bus, tick.stamp_s)
            await asyncio.sleep(0.2)  # let the last samples arrive
        finally:
            recorder.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await recorder


def run_sim(
    world_path: Path,
    endpoint: str,
    *,
    duration_s: float,
    drive: DriveFn | None = None,
    extra: Callable[[Bus, float], Awaitable[None]] | None = None,
    robot: RobotConfig | None = None,
    time_scale: float = 8.0,
    daemon_options: dict[str, Any] | None = None,
    **sim_settings: Any,
) -> Recorded:
    """Run ``duration_s`` simulated seconds; record every message the daemon published."""
    robot = robot or RobotConfig()
    sim = SimConfig.model_validate({"time_scale": time_scale, "world": world_path, **sim_settings})
    world = load_world(world_path)
    messages: dict[str, list[Any]] = collections.defaultdict(list)

    async def main() -> RunResult:
        shutdown = asyncio.Event()
        stop = asyncio.Event()
        clock = SimClock(time_scale=time_scale)
        async with asyncio.TaskGroup() as tg:
            with clock.busy():  # simulated time waits until the operator is connected
                daemon = tg.create_task(
                    run_daemon(
                        robot,
                        endpoint_config(endpoint),
                        shutdown,
                        backend=SimBackend(robot, Simulation(world, sim), clock),
                        duration_s=duration_s,
                        **(daemon_options or {}),
                    )
                )
                linked = asyncio.Event()
                operator = tg.create_task(
                    _operator(endpoint, robot.robot_id, drive, extra, messages, linked, stop)
                )
                await asyncio.wait_for(linked.wait(), 30)
            result = await daemon
            stop.set()
            await operator
        return result

    result = asyncio.run(main())
    return Recorded(result, dict(messages))


def forward(speed_m_s: float, until_s: float = float("inf"), turn_rad_s: float = 0.0) -> DriveFn:
    def drive(_bus: Bus, t: float) -> VelocityCommand | None:
        if t >= until_s:
            return None
        return VelocityCommand(v_m_s=speed_m_s, w_rad_s=turn_rad_s, source="test")

    return drive
