"""The run recorder: round trip, flush bound, rotation, recovery of torn files, the lock."""

from __future__ import annotations

import io
import random
import shutil
import tempfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from mcap.exceptions import EndOfFile
from mcap.reader import NonSeekingReader, make_reader

from drivers.laser import LaserScan
from ductd.bus import topics
from ductd.bus.codec import MessageError
from ductd.bus.messages import MotorState, PoseEstimateMessage
from ductd.record import (
    RecordedMessage,
    RecorderConfig,
    RecordingError,
    RunRecorder,
    decode,
    iter_messages,
    recover,
)
from ductd.record.mcapio import is_finished, recording_files
from ductd.record.writer import RECOVERY_METADATA, recover_file

KEYS = ("duct/duct1/scan", "duct/duct1/imu", "duct/duct1/motors", "duct/duct1/x/unknown")
ENCODINGS = (
    topics.SCAN_CODEC.encoding,
    topics.IMU_CODEC.encoding,
    topics.MOTORS.codec.encoding,
    "zenoh/bytes",
)


class FakeWall:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def raw_only(**overrides: object) -> RecorderConfig:
    return RecorderConfig.model_validate({"foxglove": False, "fsync": False, **overrides})


messages_strategy = st.lists(
    st.tuples(
        st.integers(0, len(KEYS) - 1),
        st.binary(max_size=600),
        st.integers(0, 50_000_000),  # ns after the previous message
        st.booleans(),  # flush after it
    ),
    max_size=120,
)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(messages_strategy, st.sampled_from(["zstd", "lz4", "none"]))
def test_round_trip_keeps_bytes_keys_encodings_and_order(
    items: list[tuple[int, bytes, int, bool]], compression: str
) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        written: list[RecordedMessage] = []
        t = 0
        with RunRecorder(tmp, raw_only(compression=compression, max_file_bytes=1 << 16)) as rec:
            for which, payload, dt, flush in items:
                t += dt
                rec.write(KEYS[which], ENCODINGS[which], payload, t)
                written.append(RecordedMessage(KEYS[which], ENCODINGS[which], payload, t))
                if flush:
                    rec.flush()
        assert list(iter_messages(tmp)) == written
        assert all(is_finished(p) for p in recording_files(tmp))


def test_mcap_library_reads_the_files_complete_and_unfinished(tmp_path: Path) -> None:
    rec = RunRecorder(tmp_path, RecorderConfig(fsync=False))
    for i in range(50):
        rec.write(KEYS[2], ENCODINGS[2], motor_payload(i * 0.1), i * 100_000_000)
    rec.flush()
    rec.write(KEYS[2], ENCODINGS[2], motor_payload(99.0), 99 * 100_000_000)  # not flushed
    assert rec.current_path is not None
    crashed = rec.current_path.read_bytes()  # what a SIGKILL now would leave
    # the stream (non-seeking) reader reads a file with no summary nor footer, then
    # says EndOfFile where the footer should have been
    stream = []
    with pytest.raises(EndOfFile):
        for item in NonSeekingReader(io.BytesIO(crashed)).iter_messages(log_time_order=False):
            stream.append(item)
    assert [m.log_time for _, ch, m in stream if ch.topic == KEYS[2]] == [
        i * 100_000_000 for i in range(50)
    ]
    rec.close()
    with rec_file(tmp_path).open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        by_topic = {c.topic: c for c in summary.channels.values()}
        raw = by_topic[KEYS[2]]
        assert summary.statistics.channel_message_counts[raw.id] == 51
        assert raw.message_encoding == "json"
        assert summary.schemas[raw.schema_id].name == "duct.MotorState/v1"
        assert summary.schemas[raw.schema_id].encoding == "jsonschema"
        # the Foxglove views are there too, in Foxglove's schema names
        assert "/foxglove/scan" not in by_topic  # no scan was recorded


def motor_payload(stamp_s: float) -> bytes:
    m = MotorState(stamp_s=stamp_s, v_m_s=0.05, w_rad_s=0.0, left_m_s=0.05, right_m_s=0.05)
    return topics.MOTORS.codec.encode(m)


def rec_file(run_dir: Path, index: int = 1) -> Path:
    return run_dir / f"run-{index:04d}.mcap"


def test_flush_is_due_every_period_of_wall_time(tmp_path: Path) -> None:
    wall = FakeWall()
    rec = RunRecorder(tmp_path, raw_only(flush_period_s=1.0), wall=wall)
    sizes = []
    for i in range(40):  # 4 s of messages at 10 Hz
        wall.t = i * 0.1
        rec.write(KEYS[1], ENCODINGS[1], bytes(72), i)
        sizes.append(rec_file(tmp_path).stat().st_size)
    assert rec.stats.flushes == 3  # at 1.0, 2.0, 3.0 s
    assert len(set(sizes)) == 4  # the file grew at each flush only (first: header)
    wall.t = 3.5
    assert rec.flush_due_in_s() == pytest.approx(0.5)
    rec.close()


def test_rotation_by_size_and_by_duration(tmp_path: Path) -> None:
    wall = FakeWall()
    by_size = tmp_path / "size"
    with RunRecorder(by_size, raw_only(max_file_bytes=1 << 16, max_file_s=None), wall=wall) as rec:
        for i in range(400):
            rec.write(KEYS[0], ENCODINGS[0], np.random.default_rng(i).bytes(1000), i)
            if i % 20 == 19:
                rec.flush()
    files = recording_files(by_size)
    assert [p.name for p in files[:3]] == ["run-0001.mcap", "run-0002.mcap", "run-0003.mcap"]
    assert len(files) >= 5 and all(is_finished(p) for p in files)
    assert [m.log_time_ns for m in iter_messages(by_size)] == list(range(400))

    by_time = tmp_path / "time"
    with RunRecorder(by_time, raw_only(max_file_s=10.0), wall=wall) as rec:
        for i in range(250):  # 25 s at 10 Hz: flushes every second, a new file every 10 s
            wall.t = 100.0 + i * 0.1
            rec.write(KEYS[1], ENCODINGS[1], bytes(72), i)
    assert len(recording_files(by_time)) == 3
    assert sum(1 for _ in iter_messages(by_time)) == 250


def test_a_new_recorder_continues_the_numbering(tmp_path: Path) -> None:
    for _ in range(2):
        with RunRecorder(tmp_path, raw_only()) as rec:
            rec.write(KEYS[1], ENCODINGS[1], bytes(72), 1)
    assert [p.name for p in recording_files(tmp_path)] == ["run-0001.mcap", "run-0002.mcap"]


def test_one_recorder_per_directory(tmp_path: Path) -> None:
    with RunRecorder(tmp_path, raw_only()):
        with pytest.raises(RecordingError, match="another recorder"):
            RunRecorder(tmp_path, raw_only())
        with pytest.raises(RecordingError, match="another recorder"):
            recover(tmp_path)
    RunRecorder(tmp_path, raw_only()).close()  # released


def test_writing_after_close_is_refused(tmp_path: Path) -> None:
    rec = RunRecorder(tmp_path, raw_only())
    rec.close()
    with pytest.raises(RecordingError, match="closed"):
        rec.write(KEYS[1], ENCODINGS[1], b"", 0)


# --- crashes: unfinished and torn files ---------------------------------------------------


def crashed_recording(
    tmp_path: Path, chunks: int = 12, per_chunk: int = 15
) -> tuple[bytes, list[tuple[int, int]], list[bytes]]:
    """An unfinished file (bytes), the (file size, messages) after each flush, payloads."""
    wall = FakeWall()
    src = tmp_path / "src"
    rec = RunRecorder(src, RecorderConfig(fsync=False), wall=wall)
    rng = np.random.default_rng(3)
    flushes: list[tuple[int, int]] = []
    payloads: list[bytes] = []
    scan = LaserScan(0.0, -2.0, 0.006, 0.02, 5.6, np.ones(682, np.float32))
    for c in range(chunks):
        for k in range(per_chunk):
            i = c * per_chunk + k
            scan.ranges_m[:] = rng.uniform(0.1, 5.0, 682)
            payload = topics.SCAN_CODEC.encode(scan)
            rec.write(KEYS[0], ENCODINGS[0], payload, i * 100_000_000)
            payloads.append(payload)
        rec.flush()
        assert rec.current_path is not None
        flushes.append((rec.current_path.stat().st_size, len(payloads)))
    assert rec.current_path is not None
    data = rec.current_path.read_bytes()
    rec.close()
    return data, flushes, payloads


def test_recover_rewrites_an_unfinished_file_completely(tmp_path: Path) -> None:
    data, _, payloads = crashed_recording(tmp_path)
    run = tmp_path / "run"
    run.mkdir()
    rec_file(run).write_bytes(data)
    assert not is_finished(rec_file(run))
    with RunRecorder(run, raw_only()) as rec:  # a new start finds it and recovers it
        assert rec.unfinished == [rec_file(run)]
        (report,) = rec.recover_unfinished()
        rec.write(KEYS[1], ENCODINGS[1], bytes(72), 10**12)
    # every scan, its /foxglove/scan view and its base_link -> laser transform
    assert report.messages == 3 * len(payloads) and report.dropped_bytes == 0
    assert is_finished(rec_file(run))
    recovered = [m for m in iter_messages(run) if m.key == KEYS[0]]
    assert [m.payload for m in recovered] == payloads
    assert isinstance(decode(recovered[0])[1], LaserScan)
    with rec_file(run).open("rb") as f:
        reader = make_reader(f)
        assert RECOVERY_METADATA in {m.name for m in reader.iter_metadata()}
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        assert summary.statistics.message_count >= len(payloads)  # plus the Foxglove views
    # recording went on in the next file
    assert [m.key for m in iter_messages(rec_file(run, 2))] == [KEYS[1]]


def test_recovery_of_a_torn_tail_at_any_offset(tmp_path: Path) -> None:
    """Truncated anywhere: never crashes, keeps every chunk that is whole, in order."""
    data, flushes, payloads = crashed_recording(tmp_path, chunks=8, per_chunk=6)
    rng = random.Random(11)
    offsets = sorted({rng.randrange(0, len(data)) for _ in range(60)} | {0, 5, 8, 9, 20})
    offsets += [size for size, _ in flushes] + [size - 1 for size, _ in flushes]
    target = tmp_path / "torn.mcap"
    for offset in offsets:
        target.write_bytes(data[:offset])
        report = recover_file(target)
        assert report.error == ""
        got = [m.payload for m in iter_messages(target) if m.key == KEYS[0]]
        whole = max((n for size, n in flushes if size <= offset), default=0)
        after = min((n for size, n in flushes if size > offset), default=len(payloads))
        assert whole <= len(got) <= after, offset  # whole chunks kept, nothing invented
        assert got == payloads[: len(got)]
        assert report.messages >= len(got)
        assert is_finished(target)


def test_a_zeroed_or_garbage_tail_is_dropped(tmp_path: Path) -> None:
    data, _, payloads = crashed_recording(tmp_path, chunks=4, per_chunk=5)
    for tail in (bytes(4096), np.random.default_rng(0).bytes(777)):
        target = tmp_path / "tail.mcap"
        target.write_bytes(data + tail)
        report = recover_file(target)
        got = [m.payload for m in iter_messages(target) if m.key == KEYS[0]]
        assert got == payloads
        assert report.dropped_bytes == len(tail)


def test_a_damaged_chunk_in_the_middle_is_skipped_not_fatal(tmp_path: Path) -> None:
    data, flushes, payloads = crashed_recording(tmp_path, chunks=6, per_chunk=5)
    damaged = bytearray(data)
    middle = (flushes[2][0] + flushes[3][0]) // 2  # inside the fourth chunk's data
    damaged[middle] ^= 0xFF
    target = tmp_path / "damaged.mcap"
    target.write_bytes(bytes(damaged))
    report = recover_file(target)
    assert report.bad_records == 1
    got = [m.payload for m in iter_messages(target) if m.key == KEYS[0]]
    assert got == payloads[:15] + payloads[20:]


def test_a_file_that_is_not_mcap_is_set_aside(tmp_path: Path) -> None:
    rec_file(tmp_path).write_bytes(b"this is not a recording at all")
    with RunRecorder(tmp_path, raw_only()) as rec:
        rec.write(KEYS[1], ENCODINGS[1], bytes(72), 0)  # recording goes on meanwhile
        (report,) = rec.recover_unfinished()
    assert "not an MCAP file" in report.error and "not recovered" in report.describe()
    assert (tmp_path / "run-0001.mcap.damaged").exists()
    assert [p.name for p in recording_files(tmp_path)] == ["run-0002.mcap"]


def test_an_interrupted_recovery_leaves_the_original_and_is_redone(tmp_path: Path) -> None:
    data, _, payloads = crashed_recording(tmp_path, chunks=3, per_chunk=4)
    run = tmp_path / "run"
    run.mkdir()
    rec_file(run).write_bytes(data)
    (run / "run-0001.mcap.recovering").write_bytes(data[:100])  # died while recovering
    (report,) = recover(run)
    assert report.messages == 3 * len(payloads)
    assert not (run / "run-0001.mcap.recovering").exists()
    assert recover(run) == []  # finished now: nothing more to do


# --- reading back --------------------------------------------------------------------------


def test_decode_refuses_another_schema_version(tmp_path: Path) -> None:
    pose = PoseEstimateMessage(
        stamp_s=1.0, frame="map", x_m=1.0, y_m=2.0, yaw_rad=0.5, covariance=(0.0,) * 9
    )
    with RunRecorder(tmp_path, raw_only()) as rec:
        payload = topics.POSE.codec.encode(pose)
        rec.write("duct/duct1/pose", topics.POSE.codec.encoding, payload, 1)
        rec.write("duct/duct1/pose", "application/json;duct.PoseEstimateMessage/v9", payload, 2)
        rec.write("duct/duct1/other", "zenoh/bytes", b"\x01\x02", 3)
    first, second, third = iter_messages(tmp_path)
    assert decode(first) == (topics.POSE, pose)
    with pytest.raises(MessageError, match=r"recorded as duct\.PoseEstimateMessage/v9"):
        decode(second)
    assert decode(third) == (None, b"\x01\x02")
    key, encoding, payload, t = first  # a plain tuple too
    assert (key, encoding, payload, t) == (
        "duct/duct1/pose",
        topics.POSE.codec.encoding,
        payload,
        1,
    )


def test_reading_a_missing_recording_names_it(tmp_path: Path) -> None:
    with pytest.raises(RecordingError, match="no such recording"):
        list(iter_messages(tmp_path / "nope"))


def test_reading_an_unfinished_file_stops_at_its_last_whole_chunk(tmp_path: Path) -> None:
    data, flushes, payloads = crashed_recording(tmp_path, chunks=3, per_chunk=4)
    target = tmp_path / "live.mcap"
    target.write_bytes(data[: flushes[1][0] + 100])  # the third chunk is half written
    got = [m.payload for m in iter_messages(target)]
    assert got == payloads[:8]
    assert not is_finished(target)  # reading does not change it
    shutil.rmtree(tmp_path / "src")


# --- ductctl record info ---------------------------------------------------------------------


def test_record_info_summarises_channels_and_file_states(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from ductd.ctl import main as ductctl

    wall = FakeWall()
    run = tmp_path / "run"
    with RunRecorder(run, raw_only(max_file_s=10.0), wall=wall) as rec:
        for i in range(150):  # 15 s of motors at 10 Hz: file 1 rotates after 10 s
            wall.t = i * 0.1
            rec.write(KEYS[2], ENCODINGS[2], motor_payload(i * 0.1), i * 100_000_000)
    # a third file, left unfinished by a crash, and a copy of it that was recovered
    data, _, payloads = crashed_recording(tmp_path, chunks=2, per_chunk=5)
    rec_file(run, 3).write_bytes(data)
    rec_file(run, 4).write_bytes(data[:-10])  # cut in the last chunk's message index
    recover_file(rec_file(run, 4))

    assert ductctl(["record", "info", str(run)]) == 0
    out = capsys.readouterr().out
    lines = {line.split()[0]: line for line in out.splitlines() if line.strip()}
    assert "complete" in lines["run-0001.mcap"] and "complete" in lines["run-0002.mcap"]
    assert "unfinished" in lines["run-0003.mcap"]
    assert "recovered (dropped" in lines["run-0004.mcap"]
    motors = lines[KEYS[2]].split()
    # topic, schema, messages, rate, first, last, duration, bytes (value unit)
    assert motors[1] == "duct.MotorState/v1"
    assert motors[2:7] == ["150", "10.00", "0.000", "14.900", "14.900"]
    scans = lines[KEYS[0]].split()
    assert scans[1] == "duct.LaserScan/v1" and scans[2] == str(2 * len(payloads))
    assert lines["/foxglove/scan"].split()[1] == "foxglove.LaserScan"


def test_record_info_names_a_bad_path(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from ductd.ctl import main as ductctl

    assert ductctl(["record", "info", str(tmp_path / "nothing")]) == 2
    assert "no such recording" in capsys.readouterr().err
    (tmp_path / "x.mcap").write_bytes(b"PK\x03\x04 a zip, not a recording")
    assert ductctl(["record", "info", str(tmp_path / "x.mcap")]) == 2
    assert "not an MCAP file" in capsys.readouterr().err


# -- the message appender: the mcap writer's own add_message, byte for byte -----------------


@pytest.mark.parametrize("chunk_size", [4096, 1 << 20])
def test_message_appender_writes_the_bytes_add_message_writes(chunk_size: int) -> None:
    from mcap.writer import CompressionType, Writer

    from ductd.record.writer import MessageAppender

    rng = random.Random(chunk_size)
    messages = [
        (rng.randrange(3), rng.randrange(0, 10**12), rng.randbytes(rng.randrange(0, 3000)))
        for _ in range(600)
    ]
    messages += [(1, 5, b""), (0, 0, b"x")]  # an empty payload, time zero out of order

    def written(fast: bool) -> bytes:
        out = io.BytesIO()
        writer = Writer(out, chunk_size=chunk_size, compression=CompressionType.ZSTD)
        writer.start(library="test")
        schema = writer.register_schema("s", "jsonschema", b"{}")
        channels = [writer.register_channel(f"/c{i}", "json", schema) for i in range(3)]
        appender = MessageAppender(writer)
        assert appender.fast
        for i, (channel, t, data) in enumerate(messages):
            if i == 300:
                writer.flush()  # the chunk in progress closes mid-way
            if fast:
                appender.add(channels[channel], t, data)
            else:
                writer.add_message(channels[channel], t, data, t)
        writer.finish()
        return out.getvalue()

    fast = written(True)
    assert fast == written(False)
    reader = make_reader(io.BytesIO(fast))
    got = [
        (m.channel_id, m.log_time, m.data) for _, _, m in reader.iter_messages(log_time_order=False)
    ]
    assert len(got) == len(messages)


def test_message_appender_falls_back_without_chunks() -> None:
    from mcap.writer import Writer

    from ductd.record.writer import MessageAppender

    out = io.BytesIO()
    writer = Writer(out, use_chunking=False)
    writer.start(library="test")
    channel = writer.register_channel("/c", "json", 0)
    appender = MessageAppender(writer)
    assert not appender.fast
    appender.add(channel, 7, b"{}")
    writer.finish()
    ((_, _, message),) = list(make_reader(io.BytesIO(out.getvalue())).iter_messages())
    assert (message.log_time, message.publish_time, message.data) == (7, 7, b"{}")
