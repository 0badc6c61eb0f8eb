"""Simulated Sharp GP2Y0A41SK0F at the arm tip: distance up to the ceiling or a bar."""

from __future__ import annotations

import numpy as np

from drivers.base import Clock
from drivers.ceiling import CeilingRange, CeilingSensor
from drivers.sim.config import FaultSpec, NoiseSpec
from drivers.sim.draws import NormalPool
from drivers.sim.faults import FaultInjector, SampleStream, device_rng
from drivers.sim.physics import SimWorld

# distance_cm ~= CURVE_CM * V ** CURVE_EXPONENT over the sensor's valid band
CURVE_CM = 12.08
CURVE_EXPONENT = -1.058
VALID_MIN_M = 0.04
VALID_MAX_M = 0.30
SUPPLY_V = 5.0


def sharp_voltage_v(distance_m: float) -> float:
    """Sensor output for a target at ``distance_m`` (the curve folds back below 4 cm)."""
    folded_m = max(distance_m, 1e-3)
    if folded_m < VALID_MIN_M:  # closer than the minimum reads like farther away
        folded_m = VALID_MIN_M * VALID_MIN_M / folded_m
    voltage_v: float = (folded_m * 100.0 / CURVE_CM) ** (1.0 / CURVE_EXPONENT)
    return min(voltage_v, SUPPLY_V)


def sharp_distance_m(voltage_v: float) -> float:
    """The curve inverted: distance for an output voltage."""
    return CURVE_CM * max(voltage_v, 1e-6) ** CURVE_EXPONENT / 100.0


def in_valid_band(distance_m: float) -> bool:
    return VALID_MIN_M <= distance_m <= VALID_MAX_M


class SimCeilingSensor(CeilingSensor):
    """Readings at ``rates.ceiling_hz``; ``range_m`` is None outside 4-30 cm."""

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
        injector = FaultInjector(
            faults or world.sim.faults.ceiling, self._rng.spawn(1)[0], self.name
        )
        self._stream = SampleStream(
            self.name, clock, world.robot.rates.ceiling_hz, injector, self._measure, self._garbage
        )

    def identity(self) -> str:
        return "simulated GP2Y0A41SK0F"

    async def open(self) -> None:
        self._stream.open()

    async def close(self) -> None:
        self._stream.close()

    async def read(self) -> CeilingRange:
        return await self._stream.next()

    def _measure(self, stamp_s: float) -> CeilingRange:
        true_m = self._world.ceiling_range_m()
        if true_m is None:
            return CeilingRange(stamp_s, None, 0.0)
        measured_m = true_m + self._noise_draws.normal(0.0, self._noise.ceiling_std_m)
        return CeilingRange(
            stamp_s, measured_m if in_valid_band(measured_m) else None, sharp_voltage_v(measured_m)
        )

    def _garbage(self, sample: CeilingRange, rng: np.random.Generator) -> CeilingRange:
        raw_v = float(rng.uniform(0.0, 3.3))
        distance_m = sharp_distance_m(raw_v)
        return CeilingRange(
            sample.stamp_s, distance_m if in_valid_band(distance_m) else None, raw_v
        )
