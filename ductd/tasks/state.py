"""What the tasks share inside one daemon: a few facts for the status summary, the log."""

from __future__ import annotations

import collections
import logging
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Literal

from ductd.bus.messages import LogEvent, MotorState
from ductd.bus.session import Publisher
from ductd.fusion.estimator import PoseEstimator

log = logging.getLogger("ductd")


@dataclass
class DaemonState:
    mode: str = "starting"
    pose: tuple[float, float, float] | None = None  # the simulation's ground truth
    estimate: tuple[float, float, float] | None = None  # the fused pose, map frame
    slipping: bool = False
    estimator: PoseEstimator | None = None  # shared by the fusion and mapping tasks
    battery_v: float | None = None
    motors: MotorState | None = None
    counters: collections.Counter[str] = field(default_factory=collections.Counter)
    outcome: str | None = None  # why the daemon is ending, once it is
    alarm: str | None = None  # the alarm the buzzer and LEDs sound (stuck, faulted, ...)


class EventLog:
    """Log lines for the operator, published on ``events``, repeats throttled."""

    def __init__(
        self, publisher: Publisher[LogEvent], now: Callable[[], float], repeat_s: float = 1.0
    ) -> None:
        self._publisher = publisher
        self._now = now
        self._repeat_s = repeat_s
        self._last: dict[str, float] = {}

    def emit(self, level: Literal["info", "warning", "error"], source: str, message: str) -> None:
        now = self._now()
        key = f"{source}:{message}"
        if now - self._last.get(key, -1e18) < self._repeat_s:
            return
        self._last[key] = now
        getattr(log, level)("%s: %s", source, message)
        self._publisher.put(LogEvent(stamp_s=now, level=level, source=source, message=message))
