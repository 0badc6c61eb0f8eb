"""Simulated VL6180X at the arm tip: the floor's distance, or no target over a hole."""

from __future__ import annotations

import numpy as np

from drivers.base import Clock
from drivers.floor import FloorRange, FloorSensor
from drivers.sim.config import FaultSpec, NoiseSpec
from drivers.sim.draws import NormalPool
from drivers.sim.faults import FaultInjector, SampleStream, device_rng
from drivers.sim.physics import SimWorld

STATUS_VALID = 0
STATUS_NO_CONVERGENCE = 7  # no target: what the sensor says over a hole
MAX_RANGE_M = 0.255  # RESULT__RANGE_VAL is one byte of millimetres


class SimFloorSensor(FloorSensor):
    """Single shots at ``rates.floor_hz``, whole millimetres."""

    def __init__(
        self,
        world: SimWorld,
        clock: Clock,
        *,
        rng: np.random.Generator | None = None,
        noise: NoiseSpec | None = None,
        faults: FaultSpec | None = None,
    ) -> None:
        self._world = world
        self._noise = noise or world.sim.noise
        self._rng = rng if rng is not None else device_rng(world.sim.seed, self.name)
        # the noise: only it draws from this generator (the injector has a spawned one)
        self._noise_draws = NormalPool(self._rng)
        injector = FaultInjector(faults or world.sim.faults.floor, self._rng.spawn(1)[0], self.name)
        self._stream = SampleStream(
            self.name, clock, world.robot.rates.floor_hz, injector, self._measure, self._garbage
        )

    def identity(self) -> str:
        return "simulated VL6180X"

    async def open(self) -> None:
        self._stream.open()

    async def close(self) -> None:
        self._stream.close()

    async def read(self) -> FloorRange:
        return await self._stream.next()

    def _measure(self, stamp_s: float) -> FloorRange:
        true_m = self._world.floor_range_m()
        if true_m is None:
            return FloorRange(stamp_s, None, STATUS_NO_CONVERGENCE)
        measured_m = true_m + self._noise_draws.normal(0.0, self._noise.floor_std_m)
        measured_m = min(max(round(measured_m, 3), 0.0), MAX_RANGE_M)
        return FloorRange(stamp_s, measured_m, STATUS_VALID)

    def _garbage(self, sample: FloorRange, rng: np.random.Generator) -> FloorRange:
        return FloorRange(sample.stamp_s, round(float(rng.uniform(0.0, MAX_RANGE_M)), 3), 0)
