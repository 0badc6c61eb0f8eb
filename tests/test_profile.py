"""The task profiler: transparent to asyncio, and it attributes processor time correctly."""

from __future__ import annotations

import asyncio
import math
import threading
import time
from collections.abc import Awaitable, Callable, Coroutine
from typing import Any

import pytest

from drivers.sim.config import SimConfig
from drivers.sim.world import load_world
from ductd import ctl
from ductd.backends import SimBackend, Simulation
from ductd.bus import topics
from ductd.bus.messages import DaemonStatus
from ductd.bus.session import endpoint_config
from ductd.clock import WallClock
from ductd.config import RobotConfig
from ductd.daemon import run_daemon
from ductd.profile import (
    EVENT_LOOP,
    OTHER_THREADS,
    PROCESS,
    UNNAMED,
    ProfiledCoroutine,
    ProfileSnapshot,
    ProfileWindow,
    TaskProfiler,
    TaskUsage,
    profile_json,
    profile_table,
    status_rows,
    status_table,
)
from ductd.tasks.state import DaemonState
from ductd.tasks.status import StatusTask

from .conftest import WORLDS

Wrap = Callable[[Coroutine[Any, Any, Any], str], Coroutine[Any, Any, Any]]


def burn_cpu(seconds: float) -> None:
    """Spin until this thread has used ``seconds`` of processor time."""
    end = time.thread_time() + seconds
    while time.thread_time() < end:
        pass


def both_ways(scenario: Callable[[Wrap], Awaitable[Any]]) -> tuple[Any, Any]:
    """The scenario's outcome with bare coroutines, and with every one profiled."""

    def bare(coro: Coroutine[Any, Any, Any], _name: str) -> Coroutine[Any, Any, Any]:
        return coro

    profiler = TaskProfiler()
    return asyncio.run(scenario(bare)), asyncio.run(scenario(profiler.wrap))  # type: ignore[arg-type]


# --- transparency ------------------------------------------------------------------


def test_a_return_value_comes_through() -> None:
    async def answer() -> int:
        await asyncio.sleep(0)
        return 42

    async def scenario(wrap: Wrap) -> Any:
        return await asyncio.create_task(wrap(answer(), "answer"))

    assert both_ways(scenario) == (42, 42)


def test_an_exception_comes_through_as_the_same_object() -> None:
    raised: list[BaseException] = []

    async def fail() -> None:
        await asyncio.sleep(0)
        error = ValueError("boom")
        raised.append(error)
        raise error

    async def scenario(wrap: Wrap) -> Any:
        try:
            await asyncio.create_task(wrap(fail(), "fail"))
        except ValueError as exc:
            return exc is raised[-1], str(exc)
        return None

    assert both_ways(scenario) == ((True, "boom"), (True, "boom"))


def test_cancellation_reaches_the_inner_coroutine_with_its_message() -> None:
    async def wait_forever(seen: list[str]) -> None:
        try:
            await asyncio.Event().wait()
        except asyncio.CancelledError as exc:
            seen.append(f"inner saw {exc.args}")
            raise

    async def scenario(wrap: Wrap) -> Any:
        seen: list[str] = []
        task = asyncio.create_task(wrap(wait_forever(seen), "w"))
        await asyncio.sleep(0)
        task.cancel("stop now")
        try:
            await task
        except asyncio.CancelledError:
            seen.append("awaiter saw CancelledError")
        return seen, task.cancelled()

    expected = (["inner saw ('stop now',)", "awaiter saw CancelledError"], True)
    assert both_ways(scenario) == (expected, expected)


def test_a_cancellation_the_coroutine_handles_ends_it_normally() -> None:
    async def tidy() -> str:
        try:
            await asyncio.sleep(10)
        except asyncio.CancelledError:
            await asyncio.sleep(0)  # an await while cleaning up
            return "cleaned up"
        return "slept"

    async def scenario(wrap: Wrap) -> Any:
        task = asyncio.create_task(wrap(tidy(), "tidy"))
        await asyncio.sleep(0)
        task.cancel()
        result = await task
        return result, task.cancelled(), task.cancelling()

    assert both_ways(scenario) == (("cleaned up", False, 1), ("cleaned up", False, 1))


def test_a_task_group_cancels_the_siblings_of_a_failing_task() -> None:
    async def sibling(log: list[str]) -> None:
        try:
            await asyncio.sleep(10)
        except asyncio.CancelledError:
            log.append("sibling cancelled")
            raise

    async def failing() -> None:
        await asyncio.sleep(0.01)
        raise KeyError("lost")

    async def scenario(wrap: Wrap) -> Any:
        log: list[str] = []
        try:
            async with asyncio.TaskGroup() as tg:
                tg.create_task(wrap(sibling(log), "sibling"), name="sibling")
                tg.create_task(wrap(failing(), "failing"), name="failing")
        except* KeyError as group:
            log.append(f"group: {[repr(e) for e in group.exceptions]}")
        return log

    expected = ["sibling cancelled", "group: [\"KeyError('lost')\"]"]
    assert both_ways(scenario) == (expected, expected)


def test_awaits_of_every_kind_work_inside_and_a_wrapped_coroutine_can_be_awaited() -> None:
    profiler = TaskProfiler()

    async def double(x: int) -> int:
        await asyncio.sleep(0)
        return 2 * x

    async def busy() -> list[int]:
        loop = asyncio.get_running_loop()
        future: asyncio.Future[int] = loop.create_future()
        loop.call_later(0.01, future.set_result, 7)
        got = [await future, await double(3)]
        got += await asyncio.gather(double(4), asyncio.sleep(0.001, result=9))
        got.append(await asyncio.wait_for(double(5), 1.0))
        got.append(await profiler.wrap(double(6), "awaited directly"))
        return got

    async def scenario(wrap: Wrap) -> Any:
        return await asyncio.create_task(wrap(busy(), "busy"))

    profiled = asyncio.run(scenario(profiler.wrap))
    assert profiled == [7, 6, 8, 9, 10, 12]
    rows = {t.task: t for t in profiler.snapshot().tasks}
    assert rows["awaited directly"].wakeups == 2  # its own steps, run inside busy's steps


def test_task_introspection_and_close_pass_through() -> None:
    profiler = TaskProfiler()

    async def parked() -> None:
        await asyncio.Event().wait()

    async def main() -> tuple[str, int]:
        task: asyncio.Task[None] = asyncio.create_task(profiler.wrap(parked(), "parked"))
        await asyncio.sleep(0)
        described = repr(task)
        frames = len(task.get_stack())
        task.cancel()
        with pytest.raises(asyncio.CancelledError):
            await task
        return described, frames

    described, frames = asyncio.run(main())
    assert "parked" in described and frames >= 1
    inner = parked()
    wrapped = profiler.wrap(inner, "never started")
    wrapped.close()
    assert inner.cr_frame is None  # type: ignore[attr-defined]  # closed, never awaited
    once = profiler.wrap(parked(), "a")
    with pytest.raises(ValueError, match="profiled already"):
        profiler.wrap(once, "b")
    once.close()


# --- attribution -------------------------------------------------------------------


def test_processor_time_and_wakeups_go_to_the_task_that_used_them() -> None:
    profiler = TaskProfiler()

    async def busy() -> None:
        for _ in range(3):
            burn_cpu(0.03)
            await asyncio.sleep(0)

    async def idle() -> None:
        for _ in range(5):
            await asyncio.sleep(0.01)

    async def main() -> None:
        async with asyncio.TaskGroup() as tg:
            tg.create_task(profiler.wrap(busy(), "busy"), name="busy")
            tg.create_task(profiler.wrap(idle(), "idle"), name="idle")

    asyncio.run(main())
    snap = profiler.snapshot()
    rows = {t.task: t for t in snap.tasks}
    assert rows["busy"].wakeups == 4 and rows["idle"].wakeups == 6
    assert 0.09 <= rows["busy"].cpu_s < 0.13
    assert rows["busy"].wall_s >= rows["busy"].cpu_s * 0.9
    assert 0.03 <= rows["busy"].longest_step_s < 0.2
    assert rows["idle"].cpu_s < 0.01
    assert [t.task for t in snap.tasks] == ["busy", "idle"]  # most processor first
    assert snap.loop_thread_cpu_s >= snap.attributed_cpu_s - 1e-6
    assert snap.process_cpu_s >= snap.loop_thread_cpu_s - 1e-3


def test_callbacks_count_as_the_event_loop_and_threads_as_other_threads() -> None:
    profiler = TaskProfiler()

    async def main() -> None:
        loop = asyncio.get_running_loop()
        done: asyncio.Future[None] = loop.create_future()

        def callback() -> None:
            burn_cpu(0.04)
            done.set_result(None)

        loop.call_soon(callback)
        await done
        worker = threading.Thread(target=burn_cpu, args=(0.06,))
        worker.start()
        await asyncio.to_thread(worker.join)

    asyncio.run(main())
    snap = profiler.snapshot()
    assert snap.attributed_cpu_s == 0.0  # nothing was wrapped
    assert 0.04 <= snap.event_loop_cpu_s < 0.1
    assert 0.06 <= snap.other_threads_cpu_s < 0.12
    assert snap.process_cpu_s >= 0.1


def test_installed_profiles_every_new_task_and_children_count_for_their_creator() -> None:
    profiler = TaskProfiler()
    calls: list[str] = []

    def recording_factory(loop: asyncio.AbstractEventLoop, coro: Any, **kw: Any) -> Any:
        calls.append(type(coro).__name__)
        return asyncio.Task(coro, loop=loop, **kw)

    async def child() -> None:
        burn_cpu(0.02)
        await asyncio.sleep(0)

    async def parent() -> None:
        async with asyncio.TaskGroup() as tg:
            tg.create_task(child())  # unnamed: counts for "parent"
            tg.create_task(child(), name="named child")
        burn_cpu(0.01)

    async def main() -> tuple[Any, Any, Any]:
        loop = asyncio.get_running_loop()
        loop.set_task_factory(recording_factory)
        before = asyncio.create_task(child())  # before installing: not profiled
        with profiler.installed():
            async with asyncio.TaskGroup() as tg:
                tg.create_task(parent(), name="parent")
            orphan = asyncio.create_task(asyncio.sleep(0))  # from the unprofiled main task
            await orphan
        inside = loop.get_task_factory()
        await before
        return inside, before.get_coro(), orphan.get_coro()

    restored, before_coro, orphan_coro = asyncio.run(main())
    assert restored is recording_factory  # the previous factory is back
    assert "ProfiledCoroutine" in calls  # ... and it was called with the wrapped coroutine
    assert not isinstance(before_coro, ProfiledCoroutine)
    assert isinstance(orphan_coro, ProfiledCoroutine)
    rows = {t.task: t for t in profiler.snapshot().tasks}
    assert set(rows) == {"parent", "named child", UNNAMED}
    assert 0.03 <= rows["parent"].cpu_s < 0.06  # its own 10 ms and the unnamed child's 20 ms
    assert 0.02 <= rows["named child"].cpu_s < 0.04
    assert rows["parent"].wakeups == 2 + 2  # two steps of its own, two of the child's


def test_two_profilers_installed_one_inside_the_other_both_count_every_task() -> None:
    outer, inner = TaskProfiler(), TaskProfiler()

    async def work() -> None:
        burn_cpu(0.02)
        await asyncio.sleep(0)

    async def main() -> None:
        with outer.installed(), inner.installed():
            await asyncio.create_task(work(), name="work")
            await asyncio.create_task(outer.wrap(work(), "wrapped"), name="wrapped")

    asyncio.run(main())
    outer_rows = {t.task: t for t in outer.snapshot().tasks}
    inner_rows = {t.task: t for t in inner.snapshot().tasks}
    assert set(outer_rows) == set(inner_rows) == {"work", "wrapped"}
    for rows in (outer_rows, inner_rows):
        assert rows["work"].wakeups == rows["wrapped"].wakeups == 2
        assert 0.02 <= rows["work"].cpu_s < 0.04


def test_reset_starts_from_zero_and_wrapped_tasks_go_on_counting() -> None:
    profiler = TaskProfiler()

    async def main() -> None:
        async def ticking() -> None:
            for _ in range(4):
                burn_cpu(0.01)
                await asyncio.sleep(0)

        task: asyncio.Task[None] = asyncio.create_task(profiler.wrap(ticking(), "ticking"))
        await asyncio.sleep(0)
        await asyncio.sleep(0)
        profiler.reset()
        assert profiler.snapshot().tasks == ()
        await task

    asyncio.run(main())
    (row,) = profiler.snapshot().tasks
    assert 1 <= row.wakeups <= 4 and row.cpu_s < 0.04


# --- snapshots, table, JSON, status ------------------------------------------------


def _snapshot(elapsed_s: float, motors_s: float, physics_s: float) -> ProfileSnapshot:
    return ProfileSnapshot(
        elapsed_s=elapsed_s,
        tasks=(
            TaskUsage("physics", physics_s, physics_s, int(50 * elapsed_s), 0.002),
            TaskUsage("motors", motors_s, motors_s, int(10 * elapsed_s), 0.001),
        ),
        loop_thread_cpu_s=1.5 * (motors_s + physics_s),
        process_cpu_s=2.0 * (motors_s + physics_s),
        topics={"scan": 10.0, "imu": 50.0},
    )


def test_since_and_the_window_give_the_recent_profile() -> None:
    early, late = _snapshot(10.0, 0.1, 0.5), _snapshot(20.0, 0.3, 0.6)
    delta = late.since(early)
    rows = {t.task: t for t in delta.tasks}
    assert delta.elapsed_s == pytest.approx(10.0)
    assert rows["motors"].cpu_s == pytest.approx(0.2) and rows["motors"].wakeups == 100
    assert [t.task for t in delta.tasks] == ["motors", "physics"]  # re-sorted
    assert delta.process_cpu_s == pytest.approx(0.6)
    window = ProfileWindow(span_s=5.0)
    assert window.update(early) is early  # nothing older yet: since the start
    steps = [_snapshot(10.0 + k, 0.1 + 0.01 * k, 0.5) for k in range(1, 12)]
    for step in steps:
        recent = window.update(step)
    assert 5.0 <= recent.elapsed_s <= 6.0
    assert recent.percent(next(t.cpu_s for t in recent.tasks if t.task == "motors")) == (
        pytest.approx(1.0)
    )
    with pytest.raises(ValueError, match="span_s"):
        ProfileWindow(span_s=0.0)


def test_json_and_table_agree_with_the_snapshot() -> None:
    snap = _snapshot(20.0, 0.3, 0.6)
    report = profile_json(snap)
    by_task = {t["task"]: t for t in report["tasks"]}
    assert by_task["motors"]["cpu_percent"] == pytest.approx(1.5)
    assert by_task["physics"]["wakeups"] == 1000 and by_task["physics"]["wakeups_hz"] == 50.0
    assert report["process_cpu_percent"] == pytest.approx(9.0)
    assert report["event_loop_cpu_percent"] == pytest.approx(2.25)
    assert report["other_threads_cpu_percent"] == pytest.approx(2.25)
    assert report["topics"] == [
        {"topic": "imu", "rate_hz": 50.0},
        {"topic": "scan", "rate_hz": 10.0},
    ]
    lines = profile_table(snap).splitlines()
    physics = next(line for line in lines if line.startswith("physics"))
    assert physics.split()[1:4] == ["3.00", "0.600", "50.0"]
    process = next(line for line in lines if line.startswith(PROCESS))
    assert process.split()[1:] == ["9.00", "1.800", "-", "-"]
    assert [line.split()[0] for line in lines[1:3]] == ["physics", "motors"]
    assert any(line.split() == ["imu", "50.00"] for line in lines)


def test_the_status_message_carries_the_rows_and_ductctl_prints_them() -> None:
    snap = _snapshot(5.0, 0.05, 0.1)
    rows = status_rows(snap)
    assert list(rows) == ["physics", "motors", EVENT_LOOP, OTHER_THREADS, PROCESS]
    assert rows["physics"] == pytest.approx((2.0, 0.1, 50.0, 2.0))
    assert rows[PROCESS][2:] == (0.0, 0.0)  # JSON has no NaN
    status = DaemonStatus(
        stamp_s=1.0, robot_id="r", mode="manual", backend="sim", uptime_s=1.0, cpu=rows
    )
    decoded = topics.STATUS.codec.decode(topics.STATUS.codec.encode(status))
    assert decoded.cpu == pytest.approx(rows)
    text = status_table(decoded.cpu or {}, {"scan": 10.0})
    assert text == ctl.format_cpu(decoded.model_copy(update={"rates_hz": {"scan": 10.0}}))
    lines = text.splitlines()
    assert lines[1].split()[:4] == ["physics", "2.00", "0.100", "50.0"]
    assert next(line for line in lines if line.startswith(PROCESS)).split()[-2:] == ["-", "-"]
    assert "no processor profile" in ctl.format_cpu(status.model_copy(update={"cpu": None}))
    assert ctl.build_parser().parse_args(["status", "--cpu"]).cpu is True
    assert ctl.build_parser().parse_args(["status"]).cpu is False
    with pytest.raises(ValueError, match="cpu"):
        DaemonStatus(
            stamp_s=1.0,
            robot_id="r",
            mode="m",
            backend="sim",
            uptime_s=1.0,
            cpu={"x": (math.nan, 0.0, 0.0, 0.0)},
        )


class _FakeBus:
    """What the status task uses of the bus."""

    robot_id = "r"

    def __init__(self) -> None:
        self.sent: list[Any] = []
        self.rejected: dict[str, int] = {}

    def publisher(self, topic: Any) -> Any:
        bus = self

        class Pub:
            sent = 0

            def put(self, message: Any) -> None:
                bus.sent.append(message)

        return Pub()

    def queryable(self, topic: Any, current: Any) -> None:
        pass


def test_the_status_task_reports_the_profile_when_it_has_a_profiler() -> None:
    async def main() -> tuple[DaemonStatus, DaemonStatus]:
        profiler = TaskProfiler()

        async def work() -> None:
            burn_cpu(0.01)

        await asyncio.create_task(profiler.wrap(work(), "work"))
        bus: Any = _FakeBus()
        with_profiler = StatusTask(
            bus,
            WallClock(),
            DaemonState(),
            list,
            backend="sim",
            period_s=0.5,
            time_scale=1.0,
            fast_forward=False,
            profiler=profiler,
        )
        without = StatusTask(
            bus,
            WallClock(),
            DaemonState(),
            list,
            backend="sim",
            period_s=0.5,
            time_scale=1.0,
            fast_forward=False,
        )
        return with_profiler.snapshot({}), without.snapshot({})

    profiled, plain = asyncio.run(main())
    assert plain.cpu is None
    assert profiled.cpu is not None
    assert next(iter(profiled.cpu)) == "work" and profiled.cpu["work"][1] >= 0.01


# --- the daemon, every task profiled -----------------------------------------------


def test_the_whole_daemon_runs_profiled_and_every_task_gets_its_row(zenoh_endpoint: str) -> None:
    robot = RobotConfig()
    world = WORLDS / "t_junction.toml"
    sim = SimConfig(world=world, fast_forward=True)
    profiler = TaskProfiler()

    async def main() -> Any:
        with profiler.installed():
            return await asyncio.create_task(
                run_daemon(
                    robot,
                    endpoint_config(zenoh_endpoint),
                    asyncio.Event(),
                    backend=SimBackend(robot, Simulation(load_world(world), sim)),
                    duration_s=3.0,
                ),
                name="supervisor",
            )

    result = asyncio.run(main())
    assert result.outcome == "duration"
    snap = profiler.snapshot()
    rows = {t.task: t for t in snap.tasks}
    for name in ("supervisor", "clock", "physics", "motors", "fusion", "status", "arm"):
        assert rows[name].wakeups > 0, name
    for name in ("laser", "encoders", "imu", "floor", "ceiling", "bumper", "battery"):
        assert rows[name].wakeups > 0, name
    assert UNNAMED not in rows  # the arm's helpers count for the arm
    assert rows["encoders"].wakeups >= 50 * 3.0 * 0.9  # 50 Hz for 3 simulated seconds
    assert snap.attributed_cpu_s <= snap.loop_thread_cpu_s + 1e-3
    assert snap.loop_thread_cpu_s <= snap.process_cpu_s + 1e-3
