"""The recorder task on a real bus: two Zenoh sessions on a unix socket."""

from __future__ import annotations

import asyncio
import collections
import contextlib
import shutil
from pathlib import Path

import numpy as np

from drivers.laser import LaserScan
from ductd.bus import topics
from ductd.bus.messages import LogEvent, PoseEstimateMessage, VelocityCommand
from ductd.bus.session import endpoint_config, open_bus
from ductd.clock import WallClock
from ductd.record import RecorderConfig, RunRecorder, decode, iter_messages
from ductd.record.mcapio import is_finished, recording_files
from ductd.tasks.recorder import run_recorder
from ductd.tasks.state import EventLog

ROBOT = "duct1"


def scan(t: float) -> LaserScan:
    return LaserScan(t, -2.0, 0.006, 0.02, 5.6, np.full(682, 1.0, np.float32))


def pose(frame: str, t: float) -> PoseEstimateMessage:
    return PoseEstimateMessage(
        stamp_s=t, frame=frame, x_m=t, y_m=0.0, yaw_rad=0.0, covariance=(0.0,) * 9
    )


async def _stop(task: asyncio.Task[None]) -> None:
    task.cancel()
    with contextlib.suppress(asyncio.CancelledError):
        await task


def test_records_local_and_remote_messages_and_closes_on_cancel(
    zenoh_endpoint: str, short_tmp: Path
) -> None:
    run_dir = short_tmp / "run"
    counters: collections.Counter[str] = collections.Counter()

    async def main() -> None:
        async with (
            open_bus(endpoint_config(zenoh_endpoint), ROBOT) as bus,
            open_bus(endpoint_config(zenoh_endpoint, listen=False), ROBOT) as remote,
        ):
            clock = WallClock()
            recorder = RunRecorder(run_dir, RecorderConfig())  # fsync on, off the loop
            task = asyncio.create_task(run_recorder(bus, recorder, clock, counters=counters))
            await asyncio.sleep(0.5)  # both sessions learn the subscription
            scans, odom, poses = (bus.publisher(t) for t in (topics.SCAN, topics.ODOM, topics.POSE))
            commands = remote.publisher(topics.CMD_VEL)
            for i in range(30):
                t = clock.now()
                scans.put(scan(t))
                odom.put(pose("odom", t))
                poses.put(pose("map", t))
                commands.put(VelocityCommand(v_m_s=0.01 * i, w_rad_s=0.0, source="test"))
                await asyncio.sleep(0.01)
            await asyncio.sleep(0.3)
            await _stop(task)
            assert recorder.closed

    asyncio.run(main())
    (path,) = recording_files(run_dir)
    assert is_finished(path)  # closed with summary and footer on cancel
    by_key = collections.defaultdict(list)
    for message in iter_messages(run_dir):
        by_key[message.key].append(decode(message)[1])
    assert [len(by_key[f"duct/{ROBOT}/{n}"]) for n in ("scan", "odom", "pose", "cmd/vel")] == [
        30,
        30,
        30,
        30,
    ]
    assert [c.v_m_s for c in by_key[f"duct/{ROBOT}/cmd/vel"]] == [0.01 * i for i in range(30)]
    assert counters["recorded_messages"] == 120 and counters["recorder_dropped"] == 0


def test_idle_flush_and_recovery_events(zenoh_endpoint: str, short_tmp: Path) -> None:
    """With nothing arriving the timer still flushes; recoveries are announced as events."""
    run_dir = short_tmp / "run"
    # an earlier run that died: an unfinished file
    with RunRecorder(run_dir, RecorderConfig(fsync=False)) as earlier:
        earlier.write(f"duct/{ROBOT}/scan", topics.SCAN_CODEC.encoding, b"x", 1)
        earlier.flush()
        assert earlier.current_path is not None
        unfinished = earlier.current_path.read_bytes()
    (run_dir / "run-0001.mcap").write_bytes(unfinished)

    async def main() -> bytes:
        async with open_bus(endpoint_config(zenoh_endpoint), ROBOT) as bus:
            clock = WallClock()
            events = EventLog(bus.publisher(topics.EVENTS), clock.now)
            recorder = RunRecorder(run_dir, RecorderConfig(flush_period_s=0.5))
            task = asyncio.create_task(run_recorder(bus, recorder, clock, events=events))
            await asyncio.sleep(0.1)
            scans = bus.publisher(topics.SCAN)
            for i in range(5):
                scans.put(scan(float(i)))
            await asyncio.sleep(0.2)
            assert recorder.current_path is not None
            before_flush = recorder.current_path.read_bytes()
            await asyncio.sleep(1.0)  # nothing more arrives: the timer flushes
            after_flush = recorder.current_path.read_bytes()
            await _stop(task)
            assert len(after_flush) > len(before_flush)
            return after_flush

    flushed = asyncio.run(main())
    crash = short_tmp / "crash.mcap"
    crash.write_bytes(flushed)  # what a SIGKILL after that flush would have left
    got = [decode(m)[1] for m in iter_messages(crash)]
    assert [s.stamp_s for s in got if isinstance(s, LaserScan)] == [0.0, 1.0, 2.0, 3.0, 4.0]
    announced = [e for e in got if isinstance(e, LogEvent)]
    assert len(announced) == 1 and "run-0001.mcap: recovered" in announced[0].message
    assert [p.name for p in recording_files(run_dir)] == ["run-0001.mcap", "run-0002.mcap"]
    shutil.rmtree(run_dir)


def test_a_failing_disk_ends_the_recording_not_the_daemon(
    zenoh_endpoint: str, short_tmp: Path
) -> None:
    async def main() -> list[LogEvent]:
        async with open_bus(endpoint_config(zenoh_endpoint), ROBOT) as bus:
            clock = WallClock()
            events = EventLog(bus.publisher(topics.EVENTS), clock.now)
            seen = bus.subscribe(topics.EVENTS)
            recorder = RunRecorder(short_tmp / "run", RecorderConfig(fsync=False))

            def full_disk(*_args: object) -> None:
                raise OSError(28, "No space left on device")

            recorder.write = full_disk  # type: ignore[method-assign,assignment]
            task = asyncio.create_task(run_recorder(bus, recorder, clock, events=events))
            await asyncio.sleep(0.1)
            bus.publisher(topics.SCAN).put(scan(0.0))
            await asyncio.wait_for(task, 2.0)  # ends by itself, without raising
            assert recorder.closed
            return [await asyncio.wait_for(seen.recv(), 2.0)]

    (event,) = asyncio.run(main())
    assert event.level == "error" and "No space left on device" in event.message
