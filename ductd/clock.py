"""The one clock every task and device is handed (see ``drivers.base.Clock``).

- :class:`WallClock`: real (monotonic) time, on the robot.
- :class:`SimClock`: simulated time. It only moves inside :meth:`SimClock.run`, which
  jumps to the earliest pending wake-up, either paced against the wall clock by a
  time-scale factor (simulated seconds per wall second), or, in fast-forward mode, as
  soon as every task is waiting (nothing else is ready to run on the event loop).

:func:`sleep_until_or_set` waits on either clock for a time or an event, whichever first.
"""

from __future__ import annotations

import asyncio
import contextlib
import heapq
import itertools
import time
from collections.abc import Iterator

from drivers.base import Clock


async def sleep_until_or_set(clock: Clock, t_s: float, event: asyncio.Event) -> bool:
    """Wait until ``clock`` reads ``t_s`` or until ``event`` is set; True if the event was.

    Either clock: the sleep and the event wait run as two child tasks, and the one still
    waiting is cancelled (a cancelled ``SimClock`` wake-up is dropped from its heap).
    """
    if event.is_set():
        return True
    async with asyncio.TaskGroup() as tg:
        sleeper = tg.create_task(clock.sleep_until(t_s))
        waiter = tg.create_task(event.wait())
        await asyncio.wait((sleeper, waiter), return_when=asyncio.FIRST_COMPLETED)
        sleeper.cancel()
        waiter.cancel()
    return event.is_set()


class WallClock:
    """Monotonic wall time in seconds."""

    def now(self) -> float:
        return time.monotonic()

    async def sleep(self, delay_s: float) -> None:
        await asyncio.sleep(max(0.0, delay_s))

    async def sleep_until(self, t_s: float) -> None:
        await asyncio.sleep(max(0.0, t_s - self.now()))


class SimClock:
    """Simulated time, advanced by :meth:`run` (a task of the supervisor).

    ``time_scale`` is simulated seconds per wall second (2.0 runs twice as fast as real
    time); ``fast_forward`` ignores it and advances as fast as the tasks keep up. While
    anyone holds :meth:`busy` (work running on another thread, say), time stands still.
    """

    #: In paced mode, fall behind by more than this (wall seconds) and the clock stops
    #: trying to catch up: it slows down instead of bursting through simulated time.
    MAX_LAG_S = 0.02

    def __init__(self, *, time_scale: float = 1.0, fast_forward: bool = False) -> None:
        if not time_scale > 0.0:
            raise ValueError(f"time_scale must be positive, got {time_scale}")
        self.time_scale = time_scale
        self.fast_forward = fast_forward
        self._now_s = 0.0
        self._waiters: list[tuple[float, int, asyncio.Future[None]]] = []
        self._order = itertools.count()
        self._new_waiter = asyncio.Event()
        self._busy = 0
        self._released = asyncio.Event()
        self._released.set()

    def now(self) -> float:
        return self._now_s

    async def sleep(self, delay_s: float) -> None:
        await self.sleep_until(self._now_s + delay_s)

    async def sleep_until(self, t_s: float) -> None:
        if t_s <= self._now_s:
            await asyncio.sleep(0)
            return
        future: asyncio.Future[None] = asyncio.get_running_loop().create_future()
        heapq.heappush(self._waiters, (t_s, next(self._order), future))
        self._new_waiter.set()
        await future

    @contextlib.contextmanager
    def busy(self) -> Iterator[None]:
        """Hold simulated time still while work happens off the loop (or a test sets up)."""
        self._busy += 1
        self._released.clear()
        try:
            yield
        finally:
            self._busy -= 1
            if not self._busy:
                self._released.set()

    async def run(self) -> None:
        """Advance time for ever; cancel the task to stop the clock."""
        loop = asyncio.get_running_loop()
        wall0, sim0 = loop.time(), self._now_s
        while True:
            self._drop_cancelled()
            if not self._waiters:
                self._new_waiter.clear()
                await self._new_waiter.wait()
                continue
            if self._busy:
                await self._released.wait()
                wall0, sim0 = loop.time(), self._now_s  # time resumes from here
                continue
            t_next = self._waiters[0][0]
            if self.fast_forward:
                await self._until_idle()
                if self._waiters[0][0] < t_next or self._busy:
                    continue  # an earlier wake-up appeared, or work is still running
            else:
                wall_due = wall0 + (t_next - sim0) / self.time_scale
                lag = loop.time() - wall_due
                if lag > self.MAX_LAG_S:
                    wall0, sim0 = loop.time(), self._now_s  # re-anchor: slow down, don't burst
                    wall_due = wall0 + (t_next - sim0) / self.time_scale
                if wall_due > loop.time():
                    # Sleep until due or until a new waiter arrives. (Not asyncio.wait_for:
                    # on Python 3.11 it can swallow the cancellation that stops the clock.)
                    self._new_waiter.clear()
                    timer = loop.call_at(wall_due, self._new_waiter.set)
                    try:
                        await self._new_waiter.wait()
                    finally:
                        timer.cancel()
                    continue  # woke early for a new waiter, or on time: re-examine the heap
            self._advance_to(t_next)

    def _advance_to(self, t_s: float) -> None:
        self._now_s = max(self._now_s, t_s)
        while self._waiters and self._waiters[0][0] <= self._now_s:
            _, _, future = heapq.heappop(self._waiters)
            if not future.done():
                future.set_result(None)

    def _drop_cancelled(self) -> None:
        while self._waiters and self._waiters[0][2].done():
            heapq.heappop(self._waiters)

    async def _until_idle(self, max_spins: int = 200) -> None:
        """Yield until no other callback is ready to run on the event loop."""
        ready = getattr(asyncio.get_running_loop(), "_ready", None)
        for _ in range(max_spins):
            await asyncio.sleep(0)
            if ready is not None and not ready and not self._busy:
                return
        # Without access to the ready queue (another loop implementation) a fixed number
        # of spins lets several message hops complete before time moves.
