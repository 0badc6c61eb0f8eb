"""Processor profile of the daemon: CPU time and wake-ups per task, message rates per topic.

Every task of the daemon runs on one thread, so the operating system cannot tell them
apart; the profiler measures each *coroutine step* instead. A task's coroutine is wrapped
in a :class:`ProfiledCoroutine`, a transparent proxy that the ``asyncio.Task`` drives
instead of the coroutine itself: around each ``send()``/``throw()`` it reads the thread's
processor clock (``time.thread_time``) and the wall clock (``time.perf_counter``) and adds
the differences to its task's row, one wake-up per step. Values, exceptions and
cancellation pass through untouched.

What no step accounts for is still counted, as three more rows:

- ``(event loop)``: the loop thread's processor time outside every step: callbacks run
  with ``call_soon``/``call_soon_threadsafe`` (Zenoh deliveries), timers, the loop itself;
- ``(other threads)``: the process minus the loop thread: Zenoh's own threads, executor
  workers (``asyncio.to_thread``);
- ``(process)``: ``time.process_time()``, every thread of the process.

Two ways in: :meth:`TaskProfiler.wrap` wraps one coroutine under a given name, and
:meth:`TaskProfiler.installed` sets the loop's task factory (a public asyncio hook) so that
every task created while it is installed is profiled under its task name; an unnamed task
(``Task-12``: the helpers a task starts, e.g. the arm's sleeper and waiter) counts towards
the task that created it. Percentages are of one core over the wall time the profile covers.
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import re
import threading
import time
from collections import deque
from collections.abc import Callable, Coroutine, Generator, Iterator, Mapping
from dataclasses import dataclass, field
from time import perf_counter, thread_time
from types import TracebackType
from typing import Any, NamedTuple, TypeVar

T = TypeVar("T")

EVENT_LOOP = "(event loop)"
OTHER_THREADS = "(other threads)"
PROCESS = "(process)"
UNNAMED = "(unnamed tasks)"

#: asyncio's name for a task nobody named.
_DEFAULT_TASK_NAME = re.compile(r"Task-\d+")


class _Usage:
    """One row being accumulated (mutable, updated on every step)."""

    __slots__ = ("cpu_s", "longest_s", "steps", "wall_s")

    def __init__(self) -> None:
        self.cpu_s = 0.0
        self.wall_s = 0.0
        self.steps = 0
        self.longest_s = 0.0


class ProfiledCoroutine(Coroutine[Any, Any, T]):
    """A coroutine that runs ``inner`` step by step, timing each step for ``profiler``.

    ``name`` None: the row is the name of the task running the first step (or, for an
    unnamed task, ``parent_key``), looked up at that first step, once asyncio has named it.
    """

    __slots__ = ("_coro", "_name", "_parent_key", "_profiler", "_usage")

    def __init__(
        self,
        inner: Coroutine[Any, Any, T],
        profiler: TaskProfiler,
        name: str | None = None,
        parent_key: str | None = None,
    ) -> None:
        self._coro = inner
        self._profiler = profiler
        self._name = name
        self._parent_key = parent_key
        self._usage: _Usage | None = None if name is None else profiler._row(name)

    @property
    def key(self) -> str | None:
        """The row this coroutine counts towards (None before its first step)."""
        return self._name

    def _resolve(self) -> _Usage:
        try:
            task = asyncio.current_task()
        except RuntimeError:  # stepped by hand, outside any event loop
            task = None
        name = task.get_name() if task is not None else UNNAMED
        if _DEFAULT_TASK_NAME.fullmatch(name):
            name = self._parent_key or UNNAMED
        self._name = name
        self._usage = self._profiler._row(name)
        return self._usage

    def send(self, value: Any = None) -> Any:
        usage = self._usage or self._resolve()
        cpu0_s, wall0_s = thread_time(), perf_counter()
        try:
            return self._coro.send(value)
        finally:
            wall_s = perf_counter() - wall0_s
            usage.cpu_s += thread_time() - cpu0_s
            usage.wall_s += wall_s
            usage.steps += 1
            if wall_s > usage.longest_s:
                usage.longest_s = wall_s

    __next__ = send  # ``await wrapped`` and PyIter_Send step through here too

    def throw(
        self,
        typ: Any,
        val: Any = None,
        tb: TracebackType | None = None,
    ) -> Any:
        usage = self._usage or self._resolve()
        cpu0_s, wall0_s = thread_time(), perf_counter()
        try:
            if val is None and tb is None:
                return self._coro.throw(typ)
            return self._coro.throw(typ, val, tb)
        finally:
            wall_s = perf_counter() - wall0_s
            usage.cpu_s += thread_time() - cpu0_s
            usage.wall_s += wall_s
            usage.steps += 1
            if wall_s > usage.longest_s:
                usage.longest_s = wall_s

    def close(self) -> None:
        self._coro.close()

    def __await__(self) -> Generator[Any, None, T]:
        return self  # an iterator with send/throw

    def __iter__(self) -> ProfiledCoroutine[T]:
        return self

    # what asyncio's task repr and get_stack() read from a coroutine
    @property
    def cr_frame(self) -> Any:
        return getattr(self._coro, "cr_frame", None)

    @property
    def cr_code(self) -> Any:
        return getattr(self._coro, "cr_code", None)

    @property
    def cr_running(self) -> bool:
        return bool(getattr(self._coro, "cr_running", False))

    @property
    def cr_await(self) -> Any:
        return getattr(self._coro, "cr_await", None)

    @property
    def __name__(self) -> str:
        return str(getattr(self._coro, "__name__", type(self._coro).__name__))

    def __repr__(self) -> str:
        return f"<profiled {self._coro!r}>"


# --- snapshots -----------------------------------------------------------------------


@dataclass(frozen=True)
class TaskUsage:
    """One task's share over the profile's span."""

    task: str
    cpu_s: float  # processor time inside its steps (of the loop thread)
    wall_s: float  # wall time inside its steps
    wakeups: int  # steps
    longest_step_s: float  # the longest step's wall time since the profile started


@dataclass(frozen=True)
class ProfileSnapshot:
    """What the profiler counted over ``elapsed_s`` wall seconds (plus message rates)."""

    elapsed_s: float
    tasks: tuple[TaskUsage, ...]  # most processor time first
    loop_thread_cpu_s: float  # the loop thread, steps included
    process_cpu_s: float  # every thread
    topics: Mapping[str, float] = field(default_factory=dict)  # published messages per s

    @property
    def attributed_cpu_s(self) -> float:
        return sum(t.cpu_s for t in self.tasks)

    @property
    def event_loop_cpu_s(self) -> float:
        """The loop thread outside every step (callbacks, timers, the loop itself)."""
        return max(0.0, self.loop_thread_cpu_s - self.attributed_cpu_s)

    @property
    def other_threads_cpu_s(self) -> float:
        """Every other thread of the process (Zenoh's, executor workers)."""
        return max(0.0, self.process_cpu_s - self.loop_thread_cpu_s)

    def percent(self, cpu_s: float) -> float:
        """``cpu_s`` as a percentage of one core over the span."""
        return 100.0 * cpu_s / self.elapsed_s if self.elapsed_s > 0 else 0.0

    def per_second(self, count: float) -> float:
        return count / self.elapsed_s if self.elapsed_s > 0 else 0.0

    @property
    def process_cpu_percent(self) -> float:
        return self.percent(self.process_cpu_s)

    def with_topics(self, rates_hz: Mapping[str, float]) -> ProfileSnapshot:
        return dataclasses.replace(self, topics=dict(rates_hz))

    def since(self, earlier: ProfileSnapshot) -> ProfileSnapshot:
        """The profile between ``earlier`` and this one (same profiler, no reset between)."""
        before = {t.task: t for t in earlier.tasks}
        tasks = []
        for t in self.tasks:
            b = before.get(t.task)
            if b is None:
                tasks.append(t)
                continue
            tasks.append(
                TaskUsage(
                    t.task,
                    cpu_s=t.cpu_s - b.cpu_s,
                    wall_s=t.wall_s - b.wall_s,
                    wakeups=t.wakeups - b.wakeups,
                    longest_step_s=t.longest_step_s,
                )
            )
        return ProfileSnapshot(
            elapsed_s=self.elapsed_s - earlier.elapsed_s,
            tasks=_by_cpu(tasks),
            loop_thread_cpu_s=self.loop_thread_cpu_s - earlier.loop_thread_cpu_s,
            process_cpu_s=self.process_cpu_s - earlier.process_cpu_s,
            topics=self.topics,
        )


def _by_cpu(tasks: list[TaskUsage]) -> tuple[TaskUsage, ...]:
    return tuple(sorted(tasks, key=lambda t: (-t.cpu_s, t.task)))


# --- the profiler --------------------------------------------------------------------


def _thread_cpu_clock() -> Callable[[], float]:
    """The calling thread's processor clock, readable from any thread where possible."""
    getcpuclockid = getattr(time, "pthread_getcpuclockid", None)
    if getcpuclockid is None:
        return time.thread_time  # (then snapshots must be taken on this thread)
    clock_id = getcpuclockid(threading.get_ident())
    return lambda: time.clock_gettime(clock_id)


class TaskProfiler:
    """Processor time and wake-ups per task of the event loop running on this thread.

    Create it on the loop's thread. ``snapshot()`` gives everything counted since the
    profiler was created or last ``reset()``.
    """

    def __init__(self) -> None:
        self._rows: dict[str, _Usage] = {}
        self._loop_thread_cpu = _thread_cpu_clock()
        self.reset()

    def reset(self) -> None:
        """Start the profile again from zero (wrapped coroutines keep counting)."""
        for usage in self._rows.values():
            usage.cpu_s = usage.wall_s = usage.longest_s = 0.0
            usage.steps = 0
        self._wall0_s = perf_counter()
        self._loop0_s = self._loop_thread_cpu()
        self._process0_s = time.process_time()

    def _row(self, name: str) -> _Usage:
        usage = self._rows.get(name)
        if usage is None:
            usage = self._rows[name] = _Usage()
        return usage

    def wrap(self, coro: Coroutine[Any, Any, T], name: str) -> ProfiledCoroutine[T]:
        """``coro``, profiled under ``name`` (e.g. ``tg.create_task(p.wrap(c, n), name=n)``)."""
        if self._profiles(coro):
            raise ValueError(f"coroutine {coro!r} is profiled already")
        return ProfiledCoroutine(coro, self, name)

    def _profiles(self, coro: object) -> bool:
        """Whether ``coro`` is wrapped for this profiler (perhaps inside another's wrapper)."""
        while isinstance(coro, ProfiledCoroutine):
            if coro._profiler is self:
                return True
            coro = coro._coro
        return False

    @contextlib.contextmanager
    def installed(self, loop: asyncio.AbstractEventLoop | None = None) -> Iterator[TaskProfiler]:
        """Profile every task created on ``loop`` (default: the running one) meanwhile.

        Sets the loop's task factory (calling the one already set, if any) and puts the
        previous one back on exit; tasks already profiled go on being counted. Profilers
        installed one inside the other each count every task (the outer one's steps then
        include the inner one's cost).
        """
        loop = loop or asyncio.get_running_loop()
        previous = loop.get_task_factory()

        def factory(loop: asyncio.AbstractEventLoop, coro: Any, **kwargs: Any) -> Any:
            if not self._profiles(coro):  # (another profiler's coroutine: nest them)
                coro = ProfiledCoroutine(coro, self, parent_key=_key_of(asyncio.current_task(loop)))
            if previous is not None:
                return previous(loop, coro, **kwargs)
            return asyncio.Task(coro, loop=loop, **kwargs)

        loop.set_task_factory(factory)
        try:
            yield self
        finally:
            loop.set_task_factory(previous)

    def snapshot(self, topics: Mapping[str, float] | None = None) -> ProfileSnapshot:
        tasks = [
            TaskUsage(name, u.cpu_s, u.wall_s, u.steps, u.longest_s)
            for name, u in self._rows.items()
            if u.steps
        ]
        return ProfileSnapshot(
            elapsed_s=perf_counter() - self._wall0_s,
            tasks=_by_cpu(tasks),
            loop_thread_cpu_s=self._loop_thread_cpu() - self._loop0_s,
            process_cpu_s=time.process_time() - self._process0_s,
            topics=dict(topics or {}),
        )


def _key_of(task: asyncio.Task[Any] | None) -> str | None:
    """The row a task's unnamed children count towards."""
    if task is None:
        return None
    coro = task.get_coro()
    if isinstance(coro, ProfiledCoroutine) and coro.key is not None:
        return coro.key
    name = task.get_name()
    return None if _DEFAULT_TASK_NAME.fullmatch(name) else name


class ProfileWindow:
    """The profile over about the last ``span_s`` wall seconds, from regular snapshots."""

    def __init__(self, span_s: float = 5.0) -> None:
        if not span_s > 0:
            raise ValueError(f"span_s must be positive, got {span_s}")
        self.span_s = span_s
        self._history: deque[ProfileSnapshot] = deque()

    def update(self, snapshot: ProfileSnapshot) -> ProfileSnapshot:
        history = self._history
        history.append(snapshot)
        while len(history) > 2 and snapshot.elapsed_s - history[1].elapsed_s >= self.span_s:
            history.popleft()
        oldest = history[0]
        return snapshot if oldest is snapshot else snapshot.since(oldest)


# --- rows, table, JSON, status -------------------------------------------------------


class ProfileRow(NamedTuple):
    """One line of the table; ``wakeups_hz`` and ``longest_step_ms`` NaN for the totals."""

    task: str
    cpu_percent: float
    cpu_s: float
    wakeups_hz: float
    longest_step_ms: float


def profile_rows(snapshot: ProfileSnapshot) -> list[ProfileRow]:
    """Tasks (most processor first), then the event loop, other threads, the process."""
    rows = [
        ProfileRow(
            t.task,
            snapshot.percent(t.cpu_s),
            t.cpu_s,
            snapshot.per_second(t.wakeups),
            1000.0 * t.longest_step_s,
        )
        for t in snapshot.tasks
    ]
    nan = float("nan")
    for name, cpu_s in (
        (EVENT_LOOP, snapshot.event_loop_cpu_s),
        (OTHER_THREADS, snapshot.other_threads_cpu_s),
        (PROCESS, snapshot.process_cpu_s),
    ):
        rows.append(ProfileRow(name, snapshot.percent(cpu_s), cpu_s, nan, nan))
    return rows


def format_table(rows: list[ProfileRow], topics: Mapping[str, float], caption: str = "") -> str:
    """The rows as text (like the seed paper's Table 1), then the message rates."""

    def number(value: float, fmt: str) -> str:
        return "-" if value != value else format(value, fmt)  # NaN: not applicable

    name_w = max([len(r.task) for r in rows] + [len("task")])
    lines = [
        f"{'task':<{name_w}}  {'CPU %':>6}  {'CPU s':>7}  {'wake-ups/s':>10}  {'longest ms':>10}"
    ]
    for r in rows:
        if r.task == PROCESS:
            lines.append("-" * len(lines[0]))
        lines.append(
            f"{r.task:<{name_w}}  {r.cpu_percent:6.2f}  {r.cpu_s:7.3f}  "
            f"{number(r.wakeups_hz, '10.1f'):>10}  {number(r.longest_step_ms, '10.2f'):>10}"
        )
    if caption:
        lines.append(caption)
    if topics:
        topic_w = max(len(k) for k in topics)
        lines.append("")
        lines.append(f"{'topic':<{topic_w}}  {'rate Hz':>8}")
        lines.extend(f"{k:<{topic_w}}  {v:8.2f}" for k, v in sorted(topics.items()))
    return "\n".join(lines)


def profile_table(snapshot: ProfileSnapshot) -> str:
    """A readable table: task, CPU % (of one core), CPU s, wake-ups/s, longest step."""
    caption = (
        f"over {snapshot.elapsed_s:.1f} s of wall time; CPU % of one core; "
        f"longest step since the profile started"
    )
    return format_table(profile_rows(snapshot), snapshot.topics, caption)


def profile_json(snapshot: ProfileSnapshot) -> dict[str, Any]:
    """The profile for ``report.json``."""
    return {
        "elapsed_s": snapshot.elapsed_s,
        "tasks": [
            {
                "task": t.task,
                "cpu_s": t.cpu_s,
                "cpu_percent": snapshot.percent(t.cpu_s),
                "wakeups": t.wakeups,
                "wakeups_hz": snapshot.per_second(t.wakeups),
                "longest_step_ms": 1000.0 * t.longest_step_s,
            }
            for t in snapshot.tasks
        ],
        "event_loop_cpu_percent": snapshot.percent(snapshot.event_loop_cpu_s),
        "other_threads_cpu_percent": snapshot.percent(snapshot.other_threads_cpu_s),
        "process_cpu_s": snapshot.process_cpu_s,
        "process_cpu_percent": snapshot.process_cpu_percent,
        "topics": [{"topic": k, "rate_hz": v} for k, v in sorted(snapshot.topics.items())],
    }


StatusRows = dict[str, tuple[float, float, float, float]]


def status_rows(snapshot: ProfileSnapshot) -> StatusRows:
    """The rows for ``DaemonStatus.cpu``: name -> (CPU %, CPU s, wake-ups/s, longest ms),
    with 0 for the wake-ups and longest step of the totals (JSON has no NaN)."""
    return {
        r.task: (
            r.cpu_percent,
            r.cpu_s,
            0.0 if r.wakeups_hz != r.wakeups_hz else r.wakeups_hz,
            0.0 if r.longest_step_ms != r.longest_step_ms else r.longest_step_ms,
        )
        for r in profile_rows(snapshot)
    }


def status_table(
    cpu: Mapping[str, tuple[float, float, float, float]], topics: Mapping[str, float]
) -> str:
    """The table of a status message's ``cpu`` rows (as ``ductctl status --cpu`` prints)."""
    totals = (EVENT_LOOP, OTHER_THREADS, PROCESS)
    nan = float("nan")
    rows = [ProfileRow(k, *v) for k, v in cpu.items() if k not in totals]
    rows.sort(key=lambda r: (-r.cpu_s, r.task))
    rows += [ProfileRow(k, cpu[k][0], cpu[k][1], nan, nan) for k in totals if k in cpu]
    caption = (
        "over the last few seconds of wall time; CPU % of one core; "
        "longest step since the daemon started"
    )
    return format_table(rows, topics, caption)
