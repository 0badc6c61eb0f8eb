"""The recorder task: every message of ``duct/<robot_id>/**`` into the run's MCAP files.

A thin shell around :class:`ductd.record.RunRecorder`:

- One raw subscription on the robot's whole key space. The daemon's own publishers are
  in the same Zenoh session, so their samples reach the inbox inline, on the event
  loop's thread, within ``put`` (a remote command on Zenoh's thread, a few per second).
  The task does not wake per message: every ``drain_period_s`` of the daemon's clock it
  writes everything queued (waking for each of the ~300 messages a second cost more
  than writing them).
- Log time is the daemon's clock when a batch is written (simulated time in
  simulation, so the recording's times match the messages' own stamps), so it lags
  arrival by at most ``drain_period_s``; a batch keeps its arrival order.
- A wall-clock timer flushes at least every ``flush_period_s`` (also when nothing
  arrives) and, with ``fsync`` configured, fsyncs the file on a worker thread so the
  event loop never waits for the SD card.
- Files an earlier run left unfinished (a crash) are recovered on a worker thread while
  recording goes on, each reported as an event.
- Whatever ends the task (cancellation included), what is still queued is written and
  the file closed with its summary and footer. A write that fails (a full disk) is
  reported once as an error event and ends the recording, not the daemon.
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import logging
import os
from typing import Literal

from drivers.base import Clock

from ..bus.session import Bus, RawSample, _Inbox
from ..bus.topics import ROOT
from ..record.mcapio import RecordingError
from ..record.writer import RunRecorder
from .state import EventLog

log = logging.getLogger(__name__)

#: Samples queued for the recorder before the oldest are dropped (and counted): at the
#: daemon's ~300 messages per second, several seconds of a stalled loop.
INBOX_DEPTH = 16_384
#: How often queued messages are written, in seconds of the daemon's clock: ~30 messages
#: a batch; a shorter period costs a wake-up per batch and writes as much.
DRAIN_PERIOD_S = 0.1


class RecorderTask:
    """Subscribes when built (before any other task publishes); :meth:`run` records."""

    def __init__(
        self,
        bus: Bus,
        recorder: RunRecorder,
        clock: Clock,
        *,
        events: EventLog | None = None,
        counters: collections.Counter[str] | None = None,
        depth: int = INBOX_DEPTH,
        drain_period_s: float = DRAIN_PERIOD_S,
    ) -> None:
        self.recorder = recorder
        self.clock = clock
        self.events = events
        self.counters = counters
        self.drain_period_s = drain_period_s
        self.inbox = bus.subscribe_raw(f"{ROOT}/{bus.robot_id}/**", depth=depth)
        recorder.defer_fsync = True  # fsynced by the flush timer, off the loop

    async def run(self) -> None:
        """Record until cancelled; the recorder is closed on the way out."""
        try:
            async with asyncio.TaskGroup() as tg:
                tg.create_task(self._recover(), name="recorder-recovery")
                tg.create_task(_flush_periodically(self.recorder), name="recorder-flush")
                while True:
                    await self.clock.sleep(self.drain_period_s)
                    self._drain()
        except* (OSError, RecordingError) as failure:
            # recording is not worth the mission: say so and let the daemon go on
            why = "; ".join(str(exc) for exc in failure.exceptions)
            log.error("recording stopped: %s", why)
            self._emit("error", f"recording stopped: {why}")
        finally:
            try:
                self._drain()
            except (OSError, RecordingError) as exc:
                log.error("recording: the last messages were lost: %s", exc)
            try:
                self.recorder.close()
            except OSError as exc:
                log.error("recording: could not finish %s: %s", self.recorder.current_path, exc)

    async def _recover(self) -> None:
        """Files a crash left unfinished, recovered on a worker thread while recording."""
        if not self.recorder.unfinished:
            return
        try:
            reports = await asyncio.to_thread(self.recorder.recover_unfinished)
        except OSError as exc:  # the old files stay as they are; this run still records
            self._emit("error", f"recovering the last run's files failed: {exc}")
            return
        for report in reports:
            self._emit("error" if report.error else "info", report.describe())

    def _emit(self, level: Literal["info", "warning", "error"], message: str) -> None:
        if self.events is not None:
            self.events.emit(level, "recorder", message)

    def _drain(self) -> int:
        """Write everything queued now (one log time for the batch); the count written."""
        return _drain(self.inbox, self.recorder, self.clock, self.counters)


async def run_recorder(
    bus: Bus,
    recorder: RunRecorder,
    clock: Clock,
    *,
    events: EventLog | None = None,
    counters: collections.Counter[str] | None = None,
) -> None:
    """Record until cancelled (subscribing when it first runs; see :class:`RecorderTask`)."""
    await RecorderTask(bus, recorder, clock, events=events, counters=counters).run()


def _drain(
    inbox: _Inbox[RawSample],
    recorder: RunRecorder,
    clock: Clock,
    counters: collections.Counter[str] | None,
) -> int:
    if recorder.closed:
        return 0
    log_time_ns = round(clock.now() * 1e9)
    written = 0
    while (sample := inbox.get_nowait()) is not None:
        recorder.write(sample.key, sample.encoding, sample.payload, log_time_ns)
        written += 1
    if counters is not None:
        counters["recorded_messages"] = recorder.stats.messages
        counters["recorder_dropped"] = inbox.dropped
    return written


async def _flush_periodically(recorder: RunRecorder) -> None:
    while True:
        await asyncio.sleep(recorder.flush_due_in_s() + 1e-3)  # wall time, not the clock's
        if recorder.flush_due_in_s() == 0.0:
            recorder.flush()
        if recorder.config.fsync and (fd := recorder.fsync_handle()) is not None:
            await asyncio.to_thread(_fsync_and_close, fd)


def _fsync_and_close(fd: int) -> None:
    try:
        os.fsync(fd)
    finally:
        with contextlib.suppress(OSError):
            os.close(fd)
