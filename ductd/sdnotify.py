"""Tell systemd how the daemon is doing: sd_notify(3) without libsystemd.

Under ``Type=notify`` systemd passes ``$NOTIFY_SOCKET``, a unix datagram socket (a path,
or ``@name`` in the abstract namespace). Each datagram is newline-separated assignments:
``READY=1`` once the devices are open, ``STATUS=...`` a line shown by ``systemctl
status``, ``STOPPING=1`` when shutting down, ``WATCHDOG=1`` a keep-alive. With
``WatchdogSec=`` systemd also passes ``$WATCHDOG_USEC`` (and ``$WATCHDOG_PID``, the process
the watchdog is meant for) and kills the service when no keep-alive arrives in time.

:func:`run_notifier` is a task of the daemon's TaskGroup: it sends READY, then pings the
watchdog every half interval and the status every few seconds, **from the event loop**,
so a loop blocked by a stuck call stops the pings and systemd restarts the daemon (the
unit's ``ExecStopPost`` then zeroes the motors). Its deadlines are wall time
(``time.monotonic``), never the daemon's clock, which is simulated in simulation.

Outside systemd (no ``$NOTIFY_SOCKET``) everything here is a no-op. A failing send is
logged once and never raised: reporting to systemd must not stop the robot.
"""

from __future__ import annotations

import asyncio
import logging
import os
import socket
import time
from collections.abc import Callable, Mapping
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from .tasks.state import DaemonState

log = logging.getLogger(__name__)

#: Longest STATUS= text sent (systemctl shows one line).
STATUS_MAX_CHARS = 200


class NotifyError(ValueError):
    """The systemd environment variables could not be understood."""


def socket_address(value: str) -> str:
    """The ``AF_UNIX`` address of ``$NOTIFY_SOCKET``: ``@name`` is the abstract ``\\0name``."""
    if value.startswith("@"):
        return "\0" + value[1:]
    if not value.startswith("/"):
        raise NotifyError(f"NOTIFY_SOCKET={value!r}: neither an absolute path nor @abstract")
    return value


def watchdog_interval_s(environ: Mapping[str, str], pid: int | None = None) -> float | None:
    """The watchdog timeout systemd set for this process, in seconds, or None.

    None when ``$WATCHDOG_USEC`` is absent, or when ``$WATCHDOG_PID`` names another
    process (the variables were inherited from a parent under a watchdog).
    """
    usec = environ.get("WATCHDOG_USEC")
    if usec is None:
        return None
    watchdog_pid = environ.get("WATCHDOG_PID")
    if watchdog_pid is not None:
        try:
            meant_for = int(watchdog_pid)
        except ValueError:
            raise NotifyError(f"WATCHDOG_PID={watchdog_pid!r}: not a process id") from None
        if meant_for != (os.getpid() if pid is None else pid):
            return None
    try:
        interval_us = int(usec)
    except ValueError:
        raise NotifyError(f"WATCHDOG_USEC={usec!r}: not a whole number of µs") from None
    if interval_us <= 0:
        raise NotifyError(f"WATCHDOG_USEC={usec!r}: must be positive")
    return interval_us / 1e6


def status_field(text: str) -> str:
    """``STATUS=text`` on one line (a newline would start another assignment)."""
    one_line = " ".join(text.split())
    return "STATUS=" + one_line[:STATUS_MAX_CHARS]


class Notifier:
    """One datagram socket to systemd's notification socket (or nothing, outside systemd)."""

    def __init__(self, address: str | None, watchdog_s: float | None = None) -> None:
        self.address = address
        self.watchdog_s = watchdog_s if address is not None else None
        self.sent = 0
        self._failed = False
        self._socket: socket.socket | None = None
        if address is not None:
            sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)
            sock.setblocking(False)  # a full queue drops a datagram, never blocks the loop
            self._socket = sock

    @classmethod
    def from_environment(cls, environ: Mapping[str, str] | None = None) -> Notifier:
        """From ``$NOTIFY_SOCKET``, ``$WATCHDOG_USEC`` and ``$WATCHDOG_PID``."""
        env = os.environ if environ is None else environ
        value = env.get("NOTIFY_SOCKET")
        if not value:
            return cls(None)
        return cls(socket_address(value), watchdog_interval_s(env))

    @property
    def enabled(self) -> bool:
        return self._socket is not None

    def send(self, *fields: str) -> bool:
        """Send one datagram of ``KEY=value`` fields; True if systemd got it."""
        if self._socket is None or self.address is None or not fields:
            return False
        try:
            self._socket.sendto("\n".join(fields).encode(), self.address)
        except OSError as exc:
            if not self._failed:  # once: a vanished socket would otherwise flood the log
                log.warning("sd_notify to %r failed: %s", self.address, exc)
                self._failed = True
            return False
        self.sent += 1
        return True

    def ready(self, status: str | None = None) -> bool:
        return self.send("READY=1", *([status_field(status)] if status else []))

    def status(self, text: str) -> bool:
        return self.send(status_field(text))

    def stopping(self, status: str | None = None) -> bool:
        return self.send("STOPPING=1", *([status_field(status)] if status else []))

    def watchdog(self) -> bool:
        return self.send("WATCHDOG=1")

    def close(self) -> None:
        if self._socket is not None:
            self._socket.close()
            self._socket = None


async def run_notifier(
    summary: Callable[[], str],
    *,
    notifier: Notifier | None = None,
    status_every_s: float = 2.0,
    ready: bool = True,
    healthy: Callable[[], bool] | None = None,
) -> None:
    """READY, then WATCHDOG every half interval and STATUS every ``status_every_s``.

    Runs until cancelled; on the way out it sends STOPPING=1 (with the last summary).
    ``summary()`` is called on the loop and must be quick (a line from the daemon state);
    if it raises, the error is logged once and the pings go on. ``healthy()``, if given,
    gates each ping: while it is false (or raises) no ping goes out, so a daemon whose loop
    runs but whose vital task is stuck is restarted too.
    Returns at once outside systemd. Closes ``notifier`` when it ends.
    """
    if not status_every_s > 0.0:
        raise ValueError(f"status_every_s={status_every_s!r}: must be positive")
    notifier = Notifier.from_environment() if notifier is None else notifier
    if not notifier.enabled:
        return
    summary = _guarded(summary)
    is_healthy = _health_check(healthy)
    ping_s = notifier.watchdog_s / 2.0 if notifier.watchdog_s is not None else None
    try:
        if ready:
            notifier.ready(summary())
        now = time.monotonic()
        next_ping = now if ping_s is not None else float("inf")
        next_status = now + status_every_s
        while True:
            now = time.monotonic()
            fields: list[str] = []
            if now >= next_ping and ping_s is not None:
                if is_healthy():
                    fields.append("WATCHDOG=1")
                next_ping = now + ping_s  # from now: a late loop never sends a burst
            if now >= next_status:
                fields.append(status_field(summary()))
                next_status = now + status_every_s
            notifier.send(*fields)
            await asyncio.sleep(max(0.0, min(next_ping, next_status) - time.monotonic()))
    finally:
        try:
            notifier.stopping(summary())
        finally:
            notifier.close()


def _guarded(summary: Callable[[], str]) -> Callable[[], str]:
    """``summary`` that never raises: the status line is cosmetic, the watchdog is not."""
    failed = False

    def call() -> str:
        nonlocal failed
        try:
            return summary()
        except Exception as exc:
            if not failed:
                log.exception("sd_notify: the status summary failed")
                failed = True
            return f"(no summary: {type(exc).__name__})"

    return call


def _health_check(healthy: Callable[[], bool] | None) -> Callable[[], bool]:
    """``healthy`` that logs when the daemon turns unhealthy (an exception: unhealthy)."""
    was_healthy = True

    def check() -> bool:
        nonlocal was_healthy
        if healthy is None:
            return True
        why = "the health check says so"
        try:
            now_healthy = bool(healthy())
        except Exception as exc:
            why, now_healthy = f"the health check failed: {exc!r}", False
        if was_healthy and not now_healthy:  # once per episode, not once per ping
            log.error("sd_notify: unhealthy (%s): no watchdog pings, systemd will restart", why)
        elif now_healthy and not was_healthy:
            log.warning("sd_notify: healthy again, watchdog pings resume")
        was_healthy = now_healthy
        return now_healthy

    return check


def daemon_summary(state: DaemonState) -> str:
    """One status line: mode, fused pose, battery, motors (what ``systemctl status`` shows)."""
    parts = [state.mode]
    pose = state.estimate
    if pose is not None:
        parts.append(f"pose ({pose[0]:.2f}, {pose[1]:.2f}) m")
    if state.battery_v is not None:
        parts.append(f"battery {state.battery_v:.2f} V")
    motors = state.motors
    if motors is not None:
        if motors.stopped_reason:
            parts.append(f"motors stopped: {motors.stopped_reason}")
        else:
            parts.append(f"v {motors.v_m_s:+.2f} m/s w {motors.w_rad_s:+.2f} rad/s")
    rejected = state.counters.get("rejected_messages", 0)
    if rejected:
        parts.append(f"{rejected} rejected messages")
    return ", ".join(parts)
