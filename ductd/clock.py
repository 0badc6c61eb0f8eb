"""The one clock every task and device is handed (see ``drivers.base.Clock``).

- :class:`WallClock`: real (monotonic) time, on the robot.
- :class:`SimClock`: simulated time. It only moves inside :meth:`SimClock.run`, which
  jumps to the earliest pending wake-up, either paced against the wall clock by a
  time-scale factor (simulated seconds per wall second), or, in fast-forward mode, as
  soon as every task is waiting (nothing else is ready to run on the event loop).

:func:`sleep_until_or_set` waits on either clock for a time or an event, whichever first
(a :class:`Wakeup` event: without helper tasks).
"""

from __future__ import annotations

import asyncio
import contextlib
import heapq
import itertools
import math
import time
from collections.abc import Callable, Iterator

from drivers.base import Clock


class Wakeup(asyncio.Event):
    """An ``asyncio.Event`` that :func:`sleep_until_or_set` waits on together with the
    clock without any helper task: :meth:`set` also completes the futures handed to
    :meth:`notify` (the motor task waits so twenty times a second)."""

    def __init__(self) -> None:
        super().__init__()
        self._notified: list[asyncio.Future[None]] = []

    def set(self) -> None:
        super().set()
        notified, self._notified = self._notified, []
        for future in notified:
            if not future.done():
                future.set_result(None)

    def notify(self, future: asyncio.Future[None]) -> None:
        """Complete ``future`` when the event is set (at once if it is)."""
        if self.is_set():
            if not future.done():
                future.set_result(None)
        else:
            self._notified.append(future)

    def forget(self, future: asyncio.Future[None]) -> None:
        with contextlib.suppress(ValueError):
            self._notified.remove(future)


async def sleep_until_or_set(clock: Clock, t_s: float, event: asyncio.Event) -> bool:
    """Wait until ``clock`` reads ``t_s`` or until ``event`` is set; True if the event was.

    A :class:`Wakeup` on one of this module's clocks: one future, completed by whichever
    comes first (the clock's ``wake_at``, the event's ``notify``). Otherwise the sleep and
    the event wait run as two child tasks, and the one still waiting is cancelled (a
    cancelled ``SimClock`` wake-up is dropped from its heap).
    """
    if event.is_set():
        return True
    wake_at = getattr(clock, "wake_at", None)
    if isinstance(event, Wakeup) and wake_at is not None:
        future: asyncio.Future[None] = asyncio.get_running_loop().create_future()
        event.notify(future)
        cancel = wake_at(t_s, future)
        try:
            await future
        finally:
            cancel()
            event.forget(future)
        return event.is_set()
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

    def wake_at(self, t_s: float, future: asyncio.Future[None]) -> Callable[[], None]:
        """Complete ``future`` once the clock reads ``t_s``; returns what cancels that."""
        loop = asyncio.get_running_loop()
        handle = loop.call_later(max(0.0, t_s - self.now()), _complete, future)
        return handle.cancel


def _complete(future: asyncio.Future[None]) -> None:
    if not future.done():
        future.set_result(None)


def _nothing() -> None:
    pass


class SimClock:
    """Simulated time, advanced by :meth:`run` (a task of the supervisor).

    ``time_scale`` is simulated seconds per wall second (2.0 runs twice as fast as real
    time); ``fast_forward`` ignores it and advances as fast as the tasks keep up. While
    anyone holds :meth:`busy` (work running on another thread, say), time stands still.
    """

    #: In paced mode, fall behind by more than this (wall seconds) and the clock stops
    #: trying to catch up: it slows down instead of bursting through simulated time.
    MAX_LAG_S = 0.02
    #: Wake-ups due within this much (simulated seconds) of the earliest are woken with
    #: it, all at the latest of their times (never early): the tasks' schedules at 50, 25,
    #: 20 and 10 Hz meet at the same instants, except for the last bits of their float
    #: sums, and one step of the clock instead of several serves them.
    COALESCE_S = 1e-6
    #: Paced and behind: at most this many turns of the event loop are waited for it to
    #: fall idle before the next instant is served anyway (a task that never stops
    #: yielding must not stop the clock).
    CATCH_UP_SPINS = 50

    def __init__(self, *, time_scale: float = 1.0, fast_forward: bool = False) -> None:
        if not time_scale > 0.0:
            raise ValueError(f"time_scale must be positive, got {time_scale}")
        self.time_scale = time_scale
        self.fast_forward = fast_forward
        self._now_s = 0.0
        self._waiters: list[tuple[float, int, asyncio.Future[None]]] = []
        self._order = itertools.count()
        self._new_waiter = asyncio.Event()
        #: A new wake-up earlier than this wakes the clock's task (paced: the time it
        #: sleeps towards; a later one is served when it wakes anyway).
        self._wake_before_s = math.inf
        #: Paced: the timer that serves the next wake-up, and the anchors its due time
        #: was computed from (a new earlier waiter moves the timer).
        self._timer: asyncio.Handle | None = None
        self._wall0_s = 0.0
        self._sim0_s = 0.0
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
        if t_s < self._wake_before_s:
            self._earlier_waiter(t_s)
        await future

    def wake_at(self, t_s: float, future: asyncio.Future[None]) -> Callable[[], None]:
        """Complete ``future`` once the clock reads ``t_s`` (with the other wake-ups then
        due; one already due, on the loop's next turn, as ``sleep_until`` yields once);
        returns what cancels that (nothing to undo: a done future leaves the heap)."""
        if t_s <= self._now_s:
            handle = asyncio.get_running_loop().call_soon(_complete, future)
            return handle.cancel
        heapq.heappush(self._waiters, (t_s, next(self._order), future))
        if t_s < self._wake_before_s:
            self._earlier_waiter(t_s)
        return _nothing

    def _earlier_waiter(self, t_s: float) -> None:
        """A wake-up earlier than the one the timer is set for (or any, without a timer):
        paced, the timer is moved to its due time (the same anchors; one already past
        wakes the clock's task to serve it); otherwise the task is woken."""
        timer = self._timer
        if timer is None:
            self._new_waiter.set()
            return
        loop = asyncio.get_running_loop()
        wall_due = self._wall0_s + (t_s - self._sim0_s) / self.time_scale
        if wall_due <= loop.time():
            self._new_waiter.set()  # due already: the task serves it (and disarms)
            return
        timer.cancel()
        self._timer = loop.call_at(wall_due, self._on_timer, loop)
        self._wake_before_s = t_s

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
        """Advance time for ever; cancel the task to stop the clock.

        Paced, a timer on the event loop does the advancing: when it fires, the
        wake-ups then due are woken and the timer is set for the next one (moved earlier
        by a new earlier waiter, ``_earlier_waiter``), so the clock's task does not wake
        at every instant; it takes over when there is nothing to wait for, while time is
        held (:meth:`busy`) and in fast-forward.
        """
        loop = asyncio.get_running_loop()
        self._wall0_s, self._sim0_s = loop.time(), self._now_s
        try:
            while True:
                self._drop_cancelled()
                if not self._waiters:
                    self._new_waiter.clear()
                    await self._new_waiter.wait()
                    continue
                if self._busy:
                    await self._released.wait()
                    self._wall0_s, self._sim0_s = loop.time(), self._now_s  # resumes here
                    continue
                if self.fast_forward:
                    t_next = self._waiters[0][0]
                    await self._until_idle()
                    if self._waiters[0][0] < t_next or self._busy:
                        continue  # an earlier wake-up appeared, or work is still running
                    self._advance_to(t_next)
                    continue
                if self._serve_paced(loop):
                    # the timer drives the clock until it hands back (nothing to wait for,
                    # time held) or a waiter is already due. (Not asyncio.wait_for: on
                    # Python 3.11 it can swallow the cancellation that stops the clock.)
                    self._new_waiter.clear()
                    await self._new_waiter.wait()
        finally:
            self._disarm()

    def _serve_paced(self, loop: asyncio.AbstractEventLoop) -> bool:
        """Wake the wake-ups of the next instant if it is due, and set the timer that
        serves the one after; False (no timer set) when there is nothing to wait for or
        time is held.

        Behind the wall clock (a stalled loop), the next instant is served only once the
        tasks just woken have run (``_on_catch_up``): a task woken late still gets to
        ask for its next tick before time passes it, as in fast-forward.
        """
        self._disarm()
        self._drop_cancelled()
        if not self._waiters or self._busy:
            return False
        t_next = self._waiters[0][0]
        wall_due = self._wall0_s + (t_next - self._sim0_s) / self.time_scale
        lag = loop.time() - wall_due
        if lag > self.MAX_LAG_S:
            # re-anchor: slow down, don't burst
            self._wall0_s, self._sim0_s = loop.time(), self._now_s
            wall_due = self._wall0_s + (t_next - self._sim0_s) / self.time_scale
        if wall_due > loop.time():
            self._timer = loop.call_at(wall_due, self._on_timer, loop)
            self._wake_before_s = t_next
            return True
        self._advance_to(t_next)
        # the woken tasks' steps are already queued; this callback comes after them
        self._timer = loop.call_soon(self._on_catch_up, loop, 0)
        self._wake_before_s = -math.inf  # a new waiter is seen when it runs
        return True

    def _on_timer(self, loop: asyncio.AbstractEventLoop) -> None:
        self._timer = None
        self._wake_before_s = math.inf
        if not self._serve_paced(loop):
            self._new_waiter.set()  # the clock's task takes over

    def _on_catch_up(self, loop: asyncio.AbstractEventLoop, spins: int) -> None:
        """Serve the next instant once nothing else is ready to run on the loop (what
        the woken tasks set off, such as a message to another task, included)."""
        ready = getattr(loop, "_ready", None)
        if ready and spins < self.CATCH_UP_SPINS:
            self._timer = loop.call_soon(self._on_catch_up, loop, spins + 1)
            return
        self._on_timer(loop)

    def _disarm(self) -> None:
        if self._timer is not None:
            self._timer.cancel()
            self._timer = None
        self._wake_before_s = math.inf

    def _advance_to(self, t_s: float) -> None:
        limit_s = max(self._now_s, t_s) + self.COALESCE_S
        while self._waiters and self._waiters[0][0] <= limit_s:
            due_s, _, future = heapq.heappop(self._waiters)
            if not future.done():  # (a cancelled sleeper is dropped)
                self._now_s = max(self._now_s, t_s, due_s)
                future.set_result(None)
        self._now_s = max(self._now_s, t_s)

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
