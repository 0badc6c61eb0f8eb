"""How a simulated sensor delivers its samples: on time, or with an injected fault.

Every sensor twin owns a ``SampleStream``: it waits for the sensor's next due time on the
clock, asks its ``FaultInjector`` what goes wrong with this sample, measures the world and
hands the sample over. The faults (probabilities per sample, from ``FaultSpec``):

- error:   ``read`` raises ``DeviceError(device, "simulated bus error")``;
- drop:    the sample is lost, ``read`` waits for the next one;
- late:    the sample arrives ``late_s`` later (measured on time, stamped on arrival);
- stuck:   the values freeze at the last sample's for ``stuck_s`` (stamps still advance);
- garbage: the values are replaced by the twin's garbage generator.
"""

from __future__ import annotations

import dataclasses
import math
import zlib
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Generic, Protocol, TypeVar

import numpy as np

from drivers.base import Clock, DeviceError
from drivers.pacing import Pacer
from drivers.sim.config import FaultSpec


class Stamped(Protocol):
    @property
    def stamp_s(self) -> float: ...


SampleT = TypeVar("SampleT", bound=Stamped)
Garbage = Callable[[SampleT, np.random.Generator], SampleT]


def device_rng(seed: int, device_name: str) -> np.random.Generator:
    """A generator of its own for one device, reproducible from the simulation seed."""
    return np.random.default_rng([seed, zlib.crc32(device_name.encode())])


def restamped(sample: SampleT, stamp_s: float) -> SampleT:
    """The same values with another stamp (samples are frozen dataclasses)."""
    result: SampleT = dataclasses.replace(sample, stamp_s=stamp_s)  # type: ignore[type-var]
    return result


@dataclass(frozen=True, slots=True)
class TransportFault:
    """What happens to the next sample on its way: raised, lost or delayed."""

    error: bool = False
    drop: bool = False
    delay_s: float = 0.0


NO_FAULT = TransportFault()


class FaultInjector:
    """Draws one device's faults, sample by sample, from its own generator."""

    def __init__(self, spec: FaultSpec, rng: np.random.Generator, device_name: str) -> None:
        self.spec = spec
        self.device_name = device_name
        self._rng = rng
        self._stuck_until_s = -math.inf
        self._last: Any = None
        #: With every probability zero (the usual case) the draws are skipped entirely.
        self.enabled = any(
            p > 0.0
            for p in (
                spec.drop_prob,
                spec.late_prob,
                spec.error_prob,
                spec.stuck_prob,
                spec.garbage_prob,
            )
        )

    def transport(self) -> TransportFault:
        """Whether the next sample fails, is lost or is late."""
        if not self.enabled:
            return NO_FAULT
        spec = self.spec
        error_draw, drop_draw, late_draw = self._rng.random(3)
        return TransportFault(
            error=bool(error_draw < spec.error_prob),
            drop=bool(drop_draw < spec.drop_prob),
            delay_s=spec.late_s if late_draw < spec.late_prob else 0.0,
        )

    def error(self) -> DeviceError:
        return DeviceError(self.device_name, "simulated bus error")

    def values(self, sample: SampleT, garbage: Garbage[SampleT] | None = None) -> SampleT:
        """The sample as delivered: true, frozen at the last one (stuck), or garbage."""
        if not self.enabled:
            return sample
        spec = self.spec
        stuck_draw, garbage_draw = self._rng.random(2)
        now_s = sample.stamp_s
        if now_s >= self._stuck_until_s and stuck_draw < spec.stuck_prob:
            self._stuck_until_s = now_s + spec.stuck_s
        if now_s < self._stuck_until_s and self._last is not None:
            sample = restamped(self._last, now_s)
        elif garbage is not None and garbage_draw < spec.garbage_prob:
            sample = garbage(sample, self._rng)
        self._last = sample
        return sample


class SampleStream(Generic[SampleT]):
    """A simulated sensor's samples: paced at its rate, measured, passed through faults.

    ``measure(stamp_s)`` reads the world and builds a sample; ``garbage(sample, rng)``
    (optional) makes the nonsense a garbage fault delivers instead.
    """

    def __init__(
        self,
        device_name: str,
        clock: Clock,
        rate_hz: float,
        faults: FaultInjector,
        measure: Callable[[float], SampleT],
        garbage: Garbage[SampleT] | None = None,
    ) -> None:
        self.device_name = device_name
        self.clock = clock
        self.faults = faults
        self.pacer = Pacer(clock, rate_hz)
        self._measure = measure
        self._garbage = garbage
        self.is_open = False
        self.closed = False
        self._last_stamp_s: float | None = None

    def open(self) -> None:
        self.is_open = True
        self.closed = False
        self.pacer.restart()

    def close(self) -> None:
        self.is_open = False
        self.closed = True

    def require_open(self) -> None:
        if not self.is_open:
            state = "closed" if self.closed else "not open"
            raise DeviceError(self.device_name, f"device is {state}")

    async def next(self) -> SampleT:
        """Wait for and return the next delivered sample."""
        if not self.faults.enabled:
            return await self._next_on_time()
        while True:
            self.require_open()
            await self.pacer.wait()
            self.require_open()
            fault = self.faults.transport()
            if fault.error:
                raise self.faults.error()
            if fault.drop:
                continue
            now_s = self.clock.now()
            if self._last_stamp_s is not None and now_s <= self._last_stamp_s:
                # the pacer can wake twice in one simulated instant (seen under load on a
                # paced clock); a sensor samples at its own rate, never twice at once
                continue
            self._last_stamp_s = now_s
            sample = self._measure(now_s)
            if fault.delay_s > 0.0:
                await self.clock.sleep(fault.delay_s)
                sample = restamped(sample, self.clock.now())
            return self.faults.values(sample, self._garbage)

    async def _next_on_time(self) -> SampleT:
        """:meth:`next` without faults (every probability zero, the usual case): the same
        steps with the fault draws, which would all say "none", left out."""
        while True:
            self.require_open()
            await self.pacer.wait()
            self.require_open()
            now_s = self.clock.now()
            if self._last_stamp_s is not None and now_s <= self._last_stamp_s:
                continue  # never twice in one simulated instant (see ``next``)
            self._last_stamp_s = now_s
            return self._measure(now_s)
