"""``ductd sim --resume RUN_DIR``: the simulated robot carries on where a killed run left it.

On the robot, a daemon that dies leaves the robot where it stopped (the motors are
zeroed), and the restarted daemon finds it there. A simulation dies with its world, so
``ductd sim`` keeps the true pose on disk: ``sim-state.json`` (the world's name, the
pose in the map frame and in the world frame, the simulated time), rewritten every
``period_s`` of simulated time without fsync (a killed process loses nothing the kernel
already has; nobody power-cycles a simulation). The file is created atomically, padded
to a fixed size (JSON allows the trailing blanks), and then rewritten in place, one
``pwrite`` of the whole padded record at offset 0: a write within one page is copied
whole or not at all, so a killed process leaves the old state or the new one, never a
mix, and the writer spends no temporary file and rename five times a second (a state
that outgrows the record is written atomically again at a larger size). A resumed simulation
reads it (``read_sim_state``) and places the robot there (``SimWorld.place_in_map``),
at rest; the world's start pose stays the map's origin.
"""

from __future__ import annotations

import asyncio
import json
import math
import os
from pathlib import Path

from ..backends import SimBackend, Simulation, TaskContext
from ..config import RobotConfig
from ..slam.mapio import atomic_write_bytes
from ..slam.resume import ResumeError

SIM_STATE_NAME = "sim-state.json"
SIM_STATE_FORMAT = "ductd-sim-state"
SIM_STATE_VERSION = 1
#: The padded size of the state record (bytes, newline included): the state is ~250.
#: At most a page, so that one ``pwrite`` replaces it whole.
RECORD_BYTES = 512
PAGE_BYTES = 4096


class StateKeepingSim(SimBackend):
    """The simulation backend, plus a task writing ``sim-state.json`` into ``run_dir``."""

    def __init__(
        self, robot: RobotConfig, simulation: Simulation, run_dir: Path, period_s: float = 0.2
    ) -> None:
        super().__init__(robot, simulation)
        self.state_path = run_dir / SIM_STATE_NAME
        self.period_s = period_s

    def start_tasks(self, tg: asyncio.TaskGroup, ctx: TaskContext) -> None:
        super().start_tasks(tg, ctx)
        tg.create_task(self._keep_state(), name="sim-state")

    async def _keep_state(self) -> None:
        writer = StateFile(self.state_path)
        try:
            next_s = self.clock.now()
            while True:
                writer.write(self.state_text().encode())
                next_s += self.period_s
                await self.clock.sleep_until(next_s)
        finally:
            writer.close()

    def state_text(self) -> str:
        world = self.world
        in_map, truth = world.pose_in_map(), world.ground_truth()
        return json.dumps(
            {
                "format": SIM_STATE_FORMAT,
                "version": SIM_STATE_VERSION,
                "world": world.world.name,
                "t_s": world.time_s,
                "pose_in_map": [in_map.x, in_map.y, in_map.yaw],
                "pose_in_world": [truth.x, truth.y, truth.yaw],
                "fallen": world.fallen,
            }
        )


class StateFile:
    """One small file rewritten in place: either its old or its new content, always.

    The first write (and one that outgrows the record) creates the file atomically,
    padded with blanks to a fixed size; later ones overwrite that record with a single
    ``pwrite`` at offset 0 of the same size, within one page (see the module docstring).
    """

    def __init__(self, path: Path, record_bytes: int = RECORD_BYTES) -> None:
        self.path = path
        self.record_bytes = record_bytes
        self._fd: int | None = None

    def write(self, data: bytes) -> None:
        if len(data) + 1 > self.record_bytes:
            self.close()
            self.record_bytes = max(2 * self.record_bytes, len(data) + 1)
        record = data.ljust(self.record_bytes - 1) + b"\n"
        if self._fd is None or self.record_bytes > PAGE_BYTES:
            self.close()
            atomic_write_bytes(self.path, record, fsync=False)
            if self.record_bytes <= PAGE_BYTES:
                self._fd = os.open(self.path, os.O_WRONLY)
            return
        if os.pwrite(self._fd, record, 0) != len(record):  # pragma: no cover - a full disk
            self.close()  # the next write makes the file again, atomically
            raise OSError(f"{self.path}: short write")

    def close(self) -> None:
        if self._fd is not None:
            fd, self._fd = self._fd, None
            os.close(fd)


def read_sim_state(run_dir: Path, world_name: str) -> tuple[float, float, float]:
    """The map-frame pose ``sim-state.json`` in ``run_dir`` holds; ``ResumeError`` when
    it is missing or wrong, or belongs to another world."""
    path = run_dir / SIM_STATE_NAME
    try:
        state = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ResumeError(f"{path}: missing: the simulated robot's pose is unknown") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ResumeError(f"{path}: unreadable ({exc})") from None
    if not isinstance(state, dict) or state.get("format") != SIM_STATE_FORMAT:
        raise ResumeError(f"{path}: not a {SIM_STATE_FORMAT} file")
    if state.get("version") != SIM_STATE_VERSION:
        raise ResumeError(
            f"{path}: format version {state.get('version')!r}, this reads {SIM_STATE_VERSION}"
        )
    if state.get("world") != world_name:
        raise ResumeError(f"{path}: written in world {state.get('world')!r}, not {world_name!r}")
    if state.get("fallen"):
        raise ResumeError(f"{path}: the simulated robot had fallen: nothing to resume")
    pose = state.get("pose_in_map")
    if not (
        isinstance(pose, list)
        and len(pose) == 3
        and all(isinstance(v, (int, float)) and math.isfinite(v) for v in pose)
    ):
        raise ResumeError(f"{path}: 'pose_in_map' must be three finite numbers, got {pose!r}")
    return float(pose[0]), float(pose[1]), float(pose[2])
