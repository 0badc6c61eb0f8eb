"""A process that records until it is killed (run by ``tests/test_record_crash.py``).

``python -m tests.record_crash_child writer RUN_DIR`` writes a counter and the wall time
(``<qq``: index, ``time.time_ns()``) on ``duct/duct1/test/wall`` at about 1 kHz, plus
scans at 10 Hz, straight into a :class:`RunRecorder`.

``python -m tests.record_crash_child daemon RUN_DIR ENDPOINT`` runs the simulated daemon
at real time in the T-junction world, driving forward, with the recorder task in its
TaskGroup (as the daemon will run it) and a task stamping the wall time on the bus
every 20 ms.

Both print ``ready`` once the first flush is on disk, then run until killed.
"""

from __future__ import annotations

import asyncio
import struct
import sys
import time
from pathlib import Path

import numpy as np

from drivers.laser import LaserScan
from drivers.sim.config import SimConfig
from drivers.sim.world import load_world
from ductd.backends import SimBackend, Simulation, TaskContext
from ductd.bus import topics
from ductd.bus.codec import struct_codec
from ductd.bus.messages import VelocityCommand
from ductd.bus.session import Bus, endpoint_config
from ductd.config import RobotConfig
from ductd.daemon import run_daemon
from ductd.record import RecorderConfig, RunRecorder
from ductd.tasks.recorder import run_recorder

ROOT = Path(__file__).resolve().parent.parent
WALL_KEY = "duct/duct1/test/wall"
WALL = struct.Struct("<qq")
WALL_TOPIC = topics.Topic("test/wall", struct_codec("WallStamp", "qq", lambda m: m, lambda f: f))


def writer(run_dir: Path) -> None:
    recorder = RunRecorder(run_dir, RecorderConfig(fsync=False))
    scan = LaserScan(0.0, -2.0, 0.006, 0.02, 5.6, np.ones(682, np.float32))
    i = 0
    ready = False
    while True:
        now = time.time_ns()
        recorder.write(WALL_KEY, WALL_TOPIC.codec.encoding, WALL.pack(i, now), now)
        if i % 100 == 0:
            scan.ranges_m[:] = np.random.default_rng(i).uniform(0.1, 5.0, 682)
            recorder.write(
                "duct/duct1/scan", topics.SCAN_CODEC.encoding, topics.SCAN_CODEC.encode(scan), now
            )
        if not ready and recorder.stats.flushes:
            print("ready", flush=True)
            ready = True
        i += 1
        time.sleep(0.001)


class RecordingSim(SimBackend):
    """The simulation plus, in the daemon's TaskGroup, the recorder, a wall-time stamp
    and a forward drive."""

    def __init__(self, run_dir: Path, *args: object) -> None:
        super().__init__(*args)  # type: ignore[arg-type]
        self.recorder = RunRecorder(run_dir, RecorderConfig(fsync=False))

    def start_tasks(self, tg: asyncio.TaskGroup, ctx: TaskContext) -> None:
        super().start_tasks(tg, ctx)
        tg.create_task(
            run_recorder(ctx.bus, self.recorder, self.clock, events=ctx.events), name="recorder"
        )
        tg.create_task(self._stamp_and_drive(ctx.bus), name="stamp")

    async def _stamp_and_drive(self, bus: Bus) -> None:
        stamps = bus.publisher(WALL_TOPIC)
        commands = bus.publisher(topics.CMD_VEL)
        i = 0
        ready = False
        while True:
            stamps.put((i, time.time_ns()))
            if i % 5 == 0:
                commands.put(VelocityCommand(v_m_s=0.05, w_rad_s=0.0, source="crash-test"))
            if not ready and self.recorder.stats.flushes:
                print("ready", flush=True)
                ready = True
            i += 1
            await asyncio.sleep(0.02)


def daemon(run_dir: Path, endpoint: str) -> None:
    robot = RobotConfig()
    world_path = ROOT / "configs" / "worlds" / "t_junction.toml"
    sim = SimConfig.model_validate({"time_scale": 1.0, "world": world_path})
    backend = RecordingSim(run_dir, robot, Simulation(load_world(world_path), sim))
    asyncio.run(run_daemon(robot, endpoint_config(endpoint), asyncio.Event(), backend=backend))


if __name__ == "__main__":
    if sys.argv[1] == "writer":
        writer(Path(sys.argv[2]))
    else:
        daemon(Path(sys.argv[2]), sys.argv[3])
