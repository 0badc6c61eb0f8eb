"""The status task: one summary of the daemon, published and served on a queryable."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any, Literal

from drivers.base import Clock

from ..bus.messages import ClockTick, DaemonStatus
from ..bus.session import Bus, Publisher
from ..bus.topics import CLOCK, STATUS
from ..profile import ProfileWindow, TaskProfiler, status_rows
from .state import DaemonState


def measure_rates(
    publishers: Sequence[Publisher[Any]], previous: dict[str, int], dt_s: float
) -> dict[str, float]:
    """Messages per second of each publisher since the previous call (updates ``previous``)."""
    rates: dict[str, float] = {}
    for pub in publishers:
        sent_before = previous.get(pub.topic.name, pub.sent)
        rates[pub.topic.name] = (pub.sent - sent_before) / dt_s if dt_s > 0 else 0.0
        previous[pub.topic.name] = pub.sent
    return rates


class StatusTask:
    def __init__(
        self,
        bus: Bus,
        clock: Clock,
        state: DaemonState,
        publishers: Callable[[], Sequence[Publisher[Any]]],
        *,
        backend: Literal["sim", "real"],
        period_s: float,
        time_scale: float,
        fast_forward: bool,
        profiler: TaskProfiler | None = None,
    ) -> None:
        self.bus = bus
        self.clock = clock
        self.state = state
        self.publishers = publishers
        self.backend = backend
        self.period_s = period_s
        self.time_scale = time_scale
        self.fast_forward = fast_forward
        self.profiler = profiler
        self._cpu_window = ProfileWindow(span_s=5.0)  # ``cpu`` covers the last ~5 wall s
        self.current: DaemonStatus | None = None
        self._start_s = clock.now()
        self._status_pub = bus.publisher(STATUS)
        self._clock_pub = bus.publisher(CLOCK)
        bus.queryable(STATUS, lambda: self.current)

    def snapshot(self, rates: dict[str, float]) -> DaemonStatus:
        now = self.clock.now()
        motors = self.state.motors
        counters = dict(self.state.counters)
        counters.update({f"rejected_{k}": v for k, v in self.bus.rejected.items()})
        cpu = None
        if self.profiler is not None:
            cpu = status_rows(self._cpu_window.update(self.profiler.snapshot()))
        return DaemonStatus(
            stamp_s=now,
            robot_id=self.bus.robot_id,
            mode=self.state.mode,
            backend=self.backend,
            uptime_s=now - self._start_s,
            pose=self.state.estimate,
            true_pose=self.state.pose,
            slipping=self.state.slipping,
            battery_v=self.state.battery_v,
            motors=(motors.left_m_s, motors.right_m_s) if motors else (0.0, 0.0),
            stopped_reason=motors.stopped_reason if motors else "",
            rates_hz=rates,
            counters=counters,
            time_scale=0.0 if self.fast_forward else self.time_scale,
            cpu=cpu,
        )

    async def run(self) -> None:
        previous: dict[str, int] = {}
        measure_rates(self.publishers(), previous, 0.0)
        last_s = self._start_s
        tick = ClockTick(
            stamp_s=0.0,
            time_scale=self.time_scale,
            fast_forward=self.fast_forward,
            simulated=self.backend == "sim",
        )
        while True:
            await self.clock.sleep(min(self.period_s, 0.1))
            now = self.clock.now()
            self._clock_pub.put(tick.model_copy(update={"stamp_s": now}))
            if now - last_s >= self.period_s:
                rates = measure_rates(self.publishers(), previous, now - last_s)
                last_s = now
                self.current = self.snapshot(rates)
                self._status_pub.put(self.current)
