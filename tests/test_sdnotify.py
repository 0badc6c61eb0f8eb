"""sd_notify: datagrams to a real unix socket standing in for systemd's NOTIFY_SOCKET.

The watchdog pings come from the event loop: a loop blocked by a stuck call sends none.
"""

from __future__ import annotations

import asyncio
import contextlib
import itertools
import logging
import os
import socket
import threading
import time
import uuid
from collections.abc import Coroutine, Iterator
from pathlib import Path
from typing import Any

import pytest

from ductd.bus.messages import MotorState
from ductd.sdnotify import (
    STATUS_MAX_CHARS,
    Notifier,
    NotifyError,
    daemon_summary,
    run_notifier,
    watchdog_interval_s,
)
from ductd.tasks.state import DaemonState


class FakeSystemd:
    """A bound unix datagram socket; a thread stamps each datagram as it arrives."""

    def __init__(self, address: str) -> None:
        self.address = address
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.sock.bind(address)
        self.sock.settimeout(0.05)
        self.received: list[tuple[float, list[str]]] = []
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._receive, daemon=True)
        self._thread.start()

    def _receive(self) -> None:
        while not self._stop.is_set():
            try:
                data = self.sock.recv(4096)
            except TimeoutError:
                continue
            except OSError:
                return
            with self._lock:
                self.received.append((time.monotonic(), data.decode().split("\n")))

    def datagrams(self) -> list[tuple[float, list[str]]]:
        with self._lock:
            return list(self.received)

    def times_of(self, field: str) -> list[float]:
        return [t for t, fields in self.datagrams() if field in fields]

    def wait_for(self, count: int, timeout_s: float = 2.0) -> list[tuple[float, list[str]]]:
        deadline = time.monotonic() + timeout_s
        while len(self.datagrams()) < count and time.monotonic() < deadline:
            time.sleep(0.01)
        return self.datagrams()

    def wait_for_field(
        self, field: str, timeout_s: float = 2.0, count: int = 1
    ) -> list[tuple[float, list[str]]]:
        """Every datagram, once ``count`` with ``field`` have arrived (the sender may be done
        first)."""
        deadline = time.monotonic() + timeout_s
        while len(self.times_of(field)) < count and time.monotonic() < deadline:
            time.sleep(0.01)
        return self.datagrams()

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=1.0)
        self.sock.close()


@pytest.fixture
def systemd(short_tmp: Path) -> Iterator[FakeSystemd]:
    fake = FakeSystemd(str(short_tmp / "notify"))
    try:
        yield fake
    finally:
        fake.close()


def environment(address: str, watchdog_us: int | None = None) -> dict[str, str]:
    env = {"NOTIFY_SOCKET": address}
    if watchdog_us is not None:
        env.update(WATCHDOG_USEC=str(watchdog_us), WATCHDOG_PID=str(os.getpid()))
    return env


def run(coro: Coroutine[Any, Any, None], timeout_s: float = 10.0) -> None:
    asyncio.run(asyncio.wait_for(coro, timeout_s))


# -- outside systemd -----------------------------------------------------------------


def test_without_notify_socket_everything_is_a_no_op() -> None:
    notifier = Notifier.from_environment({})
    assert not notifier.enabled
    assert not notifier.ready("up") and not notifier.watchdog() and not notifier.stopping()
    assert notifier.sent == 0

    async def main() -> None:
        await run_notifier(lambda: "never asked", notifier=notifier)  # returns at once

    start = time.monotonic()
    run(main(), timeout_s=1.0)
    assert time.monotonic() - start < 0.5


# -- the datagrams -------------------------------------------------------------------


def test_each_notification_is_one_datagram_of_assignments(systemd: FakeSystemd) -> None:
    notifier = Notifier.from_environment(environment(systemd.address))
    assert notifier.enabled and notifier.watchdog_s is None
    assert notifier.ready("devices open")
    assert notifier.status("exploring")
    assert notifier.watchdog()
    assert notifier.stopping()
    notifier.close()
    got = [fields for _, fields in systemd.wait_for(4)]
    assert got == [
        ["READY=1", "STATUS=devices open"],
        ["STATUS=exploring"],
        ["WATCHDOG=1"],
        ["STOPPING=1"],
    ]


def test_a_status_text_cannot_inject_another_assignment(systemd: FakeSystemd) -> None:
    notifier = Notifier.from_environment(environment(systemd.address))
    notifier.status("fault\nREADY=1\nSTOPPING=1 " + "x" * 500)
    notifier.close()
    [(_, fields)] = systemd.wait_for(1)
    assert len(fields) == 1 and fields[0].startswith("STATUS=fault READY=1 STOPPING=1 x")
    assert len(fields[0]) == len("STATUS=") + STATUS_MAX_CHARS


def test_abstract_namespace_socket() -> None:
    name = f"ductd-test-{uuid.uuid4().hex}"
    fake = FakeSystemd("\0" + name)
    try:
        notifier = Notifier.from_environment({"NOTIFY_SOCKET": "@" + name})
        assert notifier.address == "\0" + name
        assert notifier.ready()
        notifier.close()
        assert [fields for _, fields in fake.wait_for(1)] == [["READY=1"]]
    finally:
        fake.close()


def test_a_vanished_socket_is_logged_once_and_never_raises(
    short_tmp: Path, caplog: pytest.LogCaptureFixture
) -> None:
    notifier = Notifier.from_environment({"NOTIFY_SOCKET": str(short_tmp / "gone")})
    with caplog.at_level(logging.WARNING, logger="ductd.sdnotify"):
        assert not notifier.watchdog()
        assert not notifier.watchdog()
    notifier.close()
    assert sum("sd_notify" in r.getMessage() for r in caplog.records) == 1


# -- the environment -----------------------------------------------------------------


def test_watchdog_interval_from_the_environment() -> None:
    me = os.getpid()
    assert watchdog_interval_s({}) is None
    assert watchdog_interval_s({"WATCHDOG_USEC": "5000000"}) == 5.0
    assert watchdog_interval_s({"WATCHDOG_USEC": "250000", "WATCHDOG_PID": str(me)}) == 0.25
    # inherited from a parent under a watchdog: not ours to feed
    assert watchdog_interval_s({"WATCHDOG_USEC": "250000", "WATCHDOG_PID": str(me + 1)}) is None


@pytest.mark.parametrize(
    ("env", "match"),
    [
        ({"WATCHDOG_USEC": "5s"}, "WATCHDOG_USEC='5s': not a whole number"),
        ({"WATCHDOG_USEC": "0"}, "WATCHDOG_USEC='0': must be positive"),
        ({"WATCHDOG_USEC": "100", "WATCHDOG_PID": "me"}, "WATCHDOG_PID='me': not a process"),
        ({"NOTIFY_SOCKET": "run/notify"}, "NOTIFY_SOCKET='run/notify': neither an absolute"),
    ],
)
def test_bad_environment_is_named(env: dict[str, str], match: str) -> None:
    with pytest.raises(NotifyError, match=match):
        Notifier.from_environment({"NOTIFY_SOCKET": "/run/systemd/notify", **env})


# -- the notifier task ---------------------------------------------------------------


def test_notifier_task_ready_pings_status_then_stopping(systemd: FakeSystemd) -> None:
    notifier = Notifier.from_environment(environment(systemd.address, watchdog_us=200_000))
    assert notifier.watchdog_s == 0.2
    calls = 0

    def summary() -> str:
        nonlocal calls
        calls += 1
        return f"summary {calls}"

    async def main() -> None:
        task = asyncio.create_task(run_notifier(summary, notifier=notifier, status_every_s=0.25))
        await asyncio.sleep(0.65)
        task.cancel()
        with pytest.raises(asyncio.CancelledError):
            await task

    run(main())
    got = systemd.wait_for_field("STOPPING=1")
    assert got[0][1] == ["READY=1", "STATUS=summary 1"]
    assert got[-1][1][0] == "STOPPING=1" and got[-1][1][1].startswith("STATUS=summary ")
    pings = systemd.times_of("WATCHDOG=1")
    assert 5 <= len(pings) <= 9  # every 0.1 s (half the interval) over 0.65 s
    gaps = [b - a for a, b in itertools.pairwise(pings)]
    assert max(gaps) < 0.2  # never a full interval without one
    statuses = [f for _, fields in got[1:-1] for f in fields if f.startswith("STATUS=")]
    assert statuses == ["STATUS=summary 2", "STATUS=summary 3"]  # at 0.25 s and 0.5 s
    assert not notifier.enabled  # closed on the way out


def test_a_blocked_event_loop_stops_the_pings(systemd: FakeSystemd) -> None:
    notifier = Notifier.from_environment(environment(systemd.address, watchdog_us=200_000))
    blocked: list[float] = []

    async def main() -> None:
        task = asyncio.create_task(run_notifier(lambda: "ok", notifier=notifier))
        await asyncio.sleep(0.5)
        blocked.append(time.monotonic())
        time.sleep(0.8)  # noqa: ASYNC251 (on purpose: a stuck call blocks the whole loop)
        blocked.append(time.monotonic())
        await asyncio.sleep(0.5)
        task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await task

    run(main())
    systemd.wait_for_field("STOPPING=1")
    start, end = blocked
    pings = systemd.times_of("WATCHDOG=1")
    before = [t for t in pings if t < start]
    during = [t for t in pings if start + 0.05 < t < end]
    after = [t for t in pings if t >= end]
    assert len(before) >= 3 and len(after) >= 3
    assert during == []
    # the first ping after the block comes as soon as the loop runs again
    assert after[0] - end < 0.1


def test_a_failing_summary_does_not_stop_the_pings(
    systemd: FakeSystemd, caplog: pytest.LogCaptureFixture
) -> None:
    notifier = Notifier.from_environment(environment(systemd.address, watchdog_us=100_000))

    def summary() -> str:
        raise KeyError("battery")

    async def main() -> None:
        task = asyncio.create_task(run_notifier(summary, notifier=notifier, status_every_s=0.1))
        # five pings (every 50 ms), however long a busy machine takes to send them
        await asyncio.to_thread(systemd.wait_for_field, "WATCHDOG=1", 8.0, 5)
        task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await task

    with caplog.at_level(logging.ERROR, logger="ductd.sdnotify"):
        run(main())
    systemd.wait_for_field("STOPPING=1")
    assert len(systemd.times_of("WATCHDOG=1")) >= 5
    assert "STATUS=(no summary: KeyError)" in systemd.datagrams()[0][1]
    assert sum("summary failed" in r.getMessage() for r in caplog.records) == 1


def test_pings_stop_while_the_daemon_is_unhealthy(systemd: FakeSystemd) -> None:
    notifier = Notifier.from_environment(environment(systemd.address, watchdog_us=100_000))
    healthy = True
    window: list[float] = []

    def check() -> bool:
        if not healthy:
            return False
        if len(window) == 1:
            raise RuntimeError("motor task state unreadable")  # counts as unhealthy
        return True

    async def main() -> None:
        nonlocal healthy
        task = asyncio.create_task(run_notifier(lambda: "ok", notifier=notifier, healthy=check))
        await asyncio.sleep(0.3)
        window.append(time.monotonic())  # the check raises from now on
        await asyncio.sleep(0.2)
        healthy = False
        await asyncio.sleep(0.2)
        window.append(time.monotonic())
        healthy = True
        await asyncio.sleep(0.3)
        task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await task

    run(main())
    systemd.wait_for_field("STOPPING=1")
    start, end = window
    pings = systemd.times_of("WATCHDOG=1")
    assert len([t for t in pings if t < start]) >= 4
    assert [t for t in pings if start + 0.02 < t < end] == []
    assert len([t for t in pings if t > end]) >= 4  # healthy again: the pings resume


def test_daemon_summary_line() -> None:
    state = DaemonState(mode="manual", estimate=(1.234, -0.5, 0.1), battery_v=7.91)
    assert daemon_summary(state) == "manual, pose (1.23, -0.50) m, battery 7.91 V"
    state.motors = MotorState(
        stamp_s=1.0, v_m_s=0.0, w_rad_s=0.0, left_m_s=0.0, right_m_s=0.0, stopped_reason="bumper"
    )
    state.counters["rejected_messages"] = 2
    assert daemon_summary(state).endswith("motors stopped: bumper, 2 rejected messages")
