"""The simulated clock: ordering, fast-forward, pacing by the time scale."""

from __future__ import annotations

import asyncio
import contextlib
import itertools
import time

import pytest

from drivers.pacing import Pacer
from ductd.clock import SimClock, Wakeup, WallClock, sleep_until_or_set


async def _with_clock(clock: SimClock, main: object) -> object:
    runner = asyncio.create_task(clock.run())
    try:
        return await main  # type: ignore[misc]
    finally:
        runner.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await runner


def test_wakeups_happen_in_time_order_and_read_their_time() -> None:
    clock = SimClock(fast_forward=True)
    woke: list[tuple[str, float]] = []

    async def sleeper(name: str, t: float) -> None:
        await clock.sleep_until(t)
        woke.append((name, clock.now()))

    async def main() -> None:
        await asyncio.gather(sleeper("c", 3.0), sleeper("a", 1.0), sleeper("b", 2.0))

    asyncio.run(_with_clock(clock, main()))  # type: ignore[arg-type]
    assert woke == [("a", 1.0), ("b", 2.0), ("c", 3.0)]


def test_fast_forward_runs_far_faster_than_real_time() -> None:
    clock = SimClock(fast_forward=True)

    async def periodic() -> int:
        ticks = 0
        while clock.now() < 100.0:  # 100 simulated seconds at 100 Hz
            await clock.sleep(0.01)
            ticks += 1
        return ticks

    start = time.monotonic()
    ticks = asyncio.run(_with_clock(clock, periodic()))  # type: ignore[arg-type]
    assert ticks >= 10_000
    assert time.monotonic() - start < 50.0  # 100 s simulated; would be 100 s at real time


def test_fast_forward_lets_message_chains_finish_before_time_moves() -> None:
    """A producer and a consumer linked by a queue see no time pass between them."""
    clock = SimClock(fast_forward=True)
    lags: list[float] = []

    async def main() -> None:
        queue: asyncio.Queue[float] = asyncio.Queue()

        async def consumer() -> None:
            while True:
                sent = await queue.get()
                await asyncio.sleep(0)  # a few hops of work
                await asyncio.sleep(0)
                lags.append(clock.now() - sent)

        task = asyncio.create_task(consumer())
        for _ in range(200):
            await clock.sleep(0.01)
            queue.put_nowait(clock.now())
        await clock.sleep(0.01)
        task.cancel()

    asyncio.run(_with_clock(clock, main()))  # type: ignore[arg-type]
    assert len(lags) == 200
    assert max(lags) == 0.0


def test_time_scale_paces_against_the_wall_clock() -> None:
    clock = SimClock(time_scale=10.0)

    async def main() -> float:
        start = time.monotonic()
        await clock.sleep(1.0)  # one simulated second = 0.1 wall seconds at x10
        return time.monotonic() - start

    elapsed = asyncio.run(_with_clock(clock, main()))  # type: ignore[arg-type]
    assert elapsed >= 0.095  # never faster than the scale allows
    assert clock.now() == 1.0


def test_cancelled_sleepers_do_not_block_the_clock() -> None:
    clock = SimClock(fast_forward=True)

    async def main() -> float:
        doomed = asyncio.create_task(clock.sleep_until(5.0))
        await asyncio.sleep(0)
        doomed.cancel()
        await clock.sleep_until(10.0)
        return clock.now()

    assert asyncio.run(_with_clock(clock, main())) == 10.0  # type: ignore[arg-type]


def test_wall_clock_is_monotonic_seconds() -> None:
    clock = WallClock()

    async def main() -> float:
        a = clock.now()
        await clock.sleep(0.01)
        return clock.now() - a

    assert asyncio.run(main()) >= 0.009


def test_a_held_clock_resumes_at_its_pace_without_a_burst() -> None:
    clock = SimClock(time_scale=10.0)

    async def main() -> float:
        with clock.busy():
            sleeper = asyncio.create_task(clock.sleep(1.0))
            await asyncio.sleep(0.3)  # held: no simulated time passes
            assert clock.now() == 0.0
            released = time.monotonic()
        await sleeper
        return time.monotonic() - released

    elapsed = asyncio.run(_with_clock(clock, main()))  # type: ignore[arg-type]
    assert elapsed >= 0.095  # 1 simulated s at x10, not caught up at once


def test_cancelling_the_paced_clock_stops_it() -> None:
    """The clock task ends when cancelled while it waits for a due time or a new waiter."""
    clock = SimClock(time_scale=1.0)

    async def main() -> bool:
        runner = asyncio.create_task(clock.run())
        sleeper = asyncio.create_task(clock.sleep(100.0))
        await asyncio.sleep(0.01)
        runner.cancel()
        await asyncio.wait([runner], timeout=1.0)
        sleeper.cancel()
        return runner.cancelled()

    assert asyncio.run(main())


def test_wakeups_a_float_rounding_apart_share_one_step_and_none_is_early() -> None:
    clock = SimClock(fast_forward=True)
    woke: list[tuple[str, float]] = []
    summed = 0.1 + 0.2  # 0.30000000000000004: one schedule's float sum, another's 0.3

    async def sleeper(name: str, t: float) -> None:
        await clock.sleep_until(t)
        woke.append((name, clock.now()))

    async def main() -> None:
        await asyncio.gather(sleeper("a", summed), sleeper("b", 0.3), sleeper("c", 0.4))

    assert summed > 0.3
    asyncio.run(_with_clock(clock, main()))  # type: ignore[arg-type]
    # one step for both, at the later of the two times: b a bit late, neither early
    assert woke == [("b", summed), ("a", summed), ("c", 0.4)]


@pytest.mark.parametrize("fast_forward", [True, False])
def test_a_wakeup_event_ends_the_wait_without_helper_tasks(fast_forward: bool) -> None:
    clock = SimClock(fast_forward=fast_forward, time_scale=20.0)
    event = Wakeup()
    seen: list[tuple[bool, float, int]] = []

    async def waiter() -> None:
        for until_s in (0.5, 1.0, 1.5):
            before = len(asyncio.all_tasks())
            woken = await sleep_until_or_set(clock, until_s, event)
            seen.append((woken, round(clock.now(), 6), len(asyncio.all_tasks()) - before))
            event.clear()

    async def setter() -> None:
        await clock.sleep_until(0.75)
        event.set()

    async def main() -> None:
        await asyncio.gather(waiter(), setter())

    asyncio.run(_with_clock(clock, main()))  # type: ignore[arg-type]
    # the time, then the event (at 0.75, before 1.0), then the time again
    assert [(w, t) for w, t, _ in seen] == [(False, 0.5), (True, 0.75), (False, 1.5)]
    assert all(extra <= 0 for _, _, extra in seen)  # (the setter's task ends meanwhile)


def test_a_wakeup_on_the_wall_clock() -> None:
    clock = WallClock()
    event = Wakeup()

    async def main() -> tuple[bool, bool]:
        timed_out = await sleep_until_or_set(clock, clock.now() + 0.01, event)
        asyncio.get_running_loop().call_later(0.01, event.set)
        woken = await sleep_until_or_set(clock, clock.now() + 5.0, event)
        return timed_out, woken

    start = time.monotonic()
    assert asyncio.run(main()) == (False, True)
    assert time.monotonic() - start < 2.0


def test_a_paced_clock_behind_the_wall_lets_each_woken_task_run_before_moving_on() -> None:
    """A stalled event loop puts the paced clock behind; catching up, it serves one
    instant at a time, so a periodic task woken late misses none of its ticks."""
    clock = SimClock(time_scale=8.0)
    ticks: dict[str, list[float]] = {"imu": [], "bumper": []}

    async def periodic(name: str, rate_hz: float, until_s: float) -> None:
        pacer = Pacer(clock, rate_hz)
        while clock.now() < until_s:
            await pacer.wait()
            ticks[name].append(clock.now())

    async def stall() -> None:
        for _ in range(5):
            await clock.sleep(0.3)
            time.sleep(0.015)  # noqa: ASYNC251 (the stall under test: 0.12 simulated s at x8)

    async def main() -> None:
        await asyncio.gather(periodic("imu", 50.0, 2.0), periodic("bumper", 33.0, 2.0), stall())

    asyncio.run(_with_clock(clock, main()))  # type: ignore[arg-type]
    for name, rate_hz in (("imu", 50.0), ("bumper", 33.0)):
        steps = [b - a for a, b in itertools.pairwise(ticks[name])]
        assert max(steps) == pytest.approx(1.0 / rate_hz), f"{name} missed ticks: {max(steps)}"
