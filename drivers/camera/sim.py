"""Simulated camera: small synthetic grey frames that change with what lies ahead."""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from drivers.base import Clock
from drivers.camera import Camera, CameraFrame
from drivers.sim.config import FaultSpec
from drivers.sim.faults import FaultInjector, SampleStream, device_rng
from drivers.sim.physics import SimWorld

WIDTH_PX = 80
HEIGHT_PX = 60
SEAM_SPACING_M = 0.5  # duct sections are joined by a seam every half metre


def _frame_edge() -> npt.NDArray[np.float64]:
    """0 at the frame's centre, 1 at its border (the same for every frame)."""
    rows = np.abs(np.arange(HEIGHT_PX) - HEIGHT_PX / 2.0)[:, None] / (HEIGHT_PX / 2.0)
    cols = np.abs(np.arange(WIDTH_PX) - WIDTH_PX / 2.0)[None, :] / (WIDTH_PX / 2.0)
    edge: npt.NDArray[np.float64] = np.maximum(rows, cols)
    edge.setflags(write=False)
    return edge


_EDGE = _frame_edge()
_WALLS = 60.0 + 150.0 * _EDGE  # the lit walls, brighter towards the border
_WALLS.setflags(write=False)


def duct_view(
    range_ahead_m: float, travelled_m: float, rng: np.random.Generator
) -> npt.NDArray[np.uint8]:
    """A grey picture of a duct: lit walls around a dark opening whose size grows as the
    wall ahead gets closer, with seams sliding by as the robot travels."""
    edge, walls = _EDGE, _WALLS
    seam_phase = (travelled_m / SEAM_SPACING_M) % 1.0
    walls = np.where(np.abs(edge - seam_phase) < 0.03, 40.0, walls)
    opening = min(0.08 / max(range_ahead_m, 0.05), 0.95)  # relative size of the far end
    image = np.where(edge < opening, 25.0 + 150.0 * opening, walls)
    image += rng.normal(0.0, 3.0, image.shape)
    return np.clip(image, 0, 255).astype(np.uint8)


class SimCamera(Camera):
    """Preview frames at ``rates.camera_hz``."""

    def __init__(
        self,
        world: SimWorld,
        clock: Clock,
        *,
        rng: np.random.Generator | None = None,
        faults: FaultSpec | None = None,
    ) -> None:
        self._world = world
        self._rng = rng if rng is not None else device_rng(world.sim.seed, self.name)
        injector = FaultInjector(
            faults or world.sim.faults.camera, self._rng.spawn(1)[0], self.name
        )
        self._stream = SampleStream(
            self.name, clock, world.robot.rates.camera_hz, injector, self._measure, self._garbage
        )
        self._index = 0

    def identity(self) -> str:
        return f"simulated camera {WIDTH_PX}x{HEIGHT_PX}"

    async def open(self) -> None:
        self._stream.open()

    async def close(self) -> None:
        self._stream.close()

    async def read(self) -> CameraFrame:
        return await self._stream.next()

    def _measure(self, stamp_s: float) -> CameraFrame:
        world = self._world
        range_ahead_m = world.range_ahead_m()
        if math.isinf(range_ahead_m):
            range_ahead_m = world.robot.laser.range_max_m
        pose = world.pose_in_map()
        pixels = duct_view(range_ahead_m, math.hypot(pose.x, pose.y), self._rng)
        self._index += 1
        return CameraFrame(stamp_s, self._index, pixels)

    @staticmethod
    def _garbage(frame: CameraFrame, rng: np.random.Generator) -> CameraFrame:
        pixels = rng.integers(0, 256, frame.pixels.shape, dtype=np.uint8)
        return CameraFrame(frame.stamp_s, frame.index, pixels)
