"""The run recorder: every bus message into chunked MCAP files, flushed about once a second.

- **Raw channels.** Each key (``duct/<robot_id>/scan``) gets a channel whose messages are
  the payload bytes exactly as they travelled, so a replay decodes them with the bus's
  own codecs. The Zenoh encoding is kept in the channel's metadata (``encoding``); JSON
  messages have the ``json`` message encoding and their pydantic model's JSON Schema (so
  Foxglove shows them too), binary ones have their schema name as message encoding
  (``duct.LaserScan/v1``) and no schema record.
- **Foxglove channels.** Scans, the map, poses and events are also written converted to
  Foxglove's well-known schemas on ``/foxglove/...`` channels (:mod:`.foxglove`).
- **Crash safety.** Messages collect in a chunk in memory; :meth:`RunRecorder.flush`
  (called at least every ``flush_period_s`` of wall time) closes the chunk, writes it
  and hands it to the OS, optionally fsynced. A killed writer leaves a file of whole
  chunks plus at most one chunk cut short, without summary or footer: the next
  :class:`RunRecorder` on the directory finds it (:meth:`RunRecorder.recover_unfinished`,
  or :func:`recover` without a recorder) and rewrites it into a complete file, keeping
  every whole chunk and dropping the torn tail.
- **Rotation.** A file is closed (summary, footer) and the next one opened once it
  passes ``max_file_bytes`` or ``max_file_s``: ``run-0001.mcap``, ``run-0002.mcap``...
  A run directory belongs to one recorder at a time (an advisory lock).

No asyncio or Zenoh here: :mod:`ductd.tasks.recorder` feeds it from the bus.
"""

from __future__ import annotations

import fcntl
import itertools
import os
import struct
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import IO, Any, Literal

import mcap
from mcap._chunk_builder import ChunkBuilder
from mcap.opcode import Opcode
from mcap.records import Channel, Message, MessageIndex, Metadata, Schema
from mcap.writer import LIBRARY_IDENTIFIER, CompressionType, Writer
from pydantic import BaseModel, ConfigDict, Field

from ..bus import messages as bus_messages
from ..bus.codec import MessageError
from ..bus.topics import Topic, topic_for_key
from . import foxglove
from .mcapio import (
    RecordingError,
    ScanReport,
    file_index,
    file_name,
    fsync_path,
    is_finished,
    recording_files,
    scan,
)

try:
    _VERSION = version("ductd")
except PackageNotFoundError:  # pragma: no cover - running from a source tree
    _VERSION = "0"

LIBRARY = f"ductd/{_VERSION} ({LIBRARY_IDENTIFIER})"
LOCK_NAME = "recording.lock"
RECORDING_METADATA = "ductd.recording"
RECOVERY_METADATA = "ductd.recovery"
RECOVERING_SUFFIX = ".recovering"
DAMAGED_SUFFIX = ".damaged"
FOXGLOVE_PREFIX = "/foxglove/"

_COMPRESSION = {
    "zstd": CompressionType.ZSTD,
    "lz4": CompressionType.LZ4,
    "none": CompressionType.NONE,
}


class RecorderConfig(BaseModel):
    """How runs are recorded (``[recording]`` in the robot config)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    flush_period_s: float = Field(
        1.0, gt=0.0, le=60.0, description="wall seconds between flushes: what a crash can lose"
    )
    chunk_bytes: int = Field(
        4 << 20, ge=4096, le=256 << 20, description="a chunk closes at this size between flushes"
    )
    max_file_bytes: int = Field(
        64 << 20, ge=1 << 16, description="rotate to the next file past this size"
    )
    max_file_s: float | None = Field(
        600.0, gt=0.0, description="rotate to the next file after this many wall seconds"
    )
    compression: Literal["zstd", "lz4", "none"] = Field(
        "zstd", description="chunk compression (zstd: smallest, lz4: cheapest)"
    )
    foxglove: bool = Field(True, description="also write Foxglove views of scans, map, poses")
    fsync: bool = Field(
        True, description="fsync at every flush (survives power loss, not only a crash)"
    )


@dataclass
class RecorderStats:
    messages: int = 0  # raw messages written
    payload_bytes: int = 0
    views: int = 0  # Foxglove messages written
    malformed: int = 0  # raw messages recorded whose payload did not decode (no view)
    files: int = 0
    flushes: int = 0
    flush_s: float = 0.0  # wall time spent in flushes (closing chunks, compressing)
    max_flush_s: float = 0.0


@dataclass(frozen=True)
class RecoveryReport:
    """What recovering one unfinished file kept and lost."""

    path: Path
    original_bytes: int
    dropped_bytes: int  # the torn tail: bytes after the last whole record
    messages: int
    chunks: int
    bad_records: int
    orphaned: int  # messages whose channel record was in a damaged chunk
    first_log_time_ns: int | None
    last_log_time_ns: int | None
    stop_reason: str
    error: str = ""  # not recovered at all (not an MCAP file): set aside as .damaged

    def describe(self) -> str:
        if self.error:
            return f"{self.path.name}: not recovered: {self.error}"
        span = ""
        if self.first_log_time_ns is not None and self.last_log_time_ns is not None:
            span = f", t {self.first_log_time_ns / 1e9:.3f}..{self.last_log_time_ns / 1e9:.3f} s"
        lost = f"dropped a torn tail of {self.dropped_bytes} bytes" if self.dropped_bytes else ""
        if self.bad_records or self.orphaned:
            lost += f"{', ' if lost else ''}{self.bad_records} damaged records"
            lost += f", {self.orphaned} orphaned messages"
        return (
            f"{self.path.name}: recovered {self.messages} messages in {self.chunks} chunks"
            f"{span}; {lost or 'nothing lost'}"
            + (f" ({self.stop_reason})" if self.stop_reason else "")
        )


# --- schemas of our own messages ----------------------------------------------------------


def _json_models() -> dict[str, type[BaseModel]]:
    """``duct.<Model>/v1`` -> model, for every JSON message of the bus."""
    models = {}
    for value in vars(bus_messages).values():
        if (
            isinstance(value, type)
            and issubclass(value, BaseModel)
            and value.__module__ == bus_messages.__name__
            and not value.__name__.startswith("_")
        ):
            models[f"duct.{value.__name__}/v1"] = value
    return models


JSON_MODELS = _json_models()


def split_encoding(encoding: str) -> tuple[str, str]:
    """``application/json;duct.MotorState/v1`` -> (``application/json``, ``duct.MotorState/v1``)."""
    kind, _, schema = encoding.partition(";")
    return kind, schema


@dataclass(frozen=True)
class _RawChannel:
    message_encoding: str
    schema_name: str  # "" for none
    schema_encoding: str
    schema_data: bytes
    metadata: dict[str, str]


def raw_channel(key: str, encoding: str) -> _RawChannel:
    """How the raw messages of ``key`` with Zenoh ``encoding`` are described in MCAP."""
    kind, schema = split_encoding(encoding)
    metadata = {"encoding": encoding}
    if kind == "application/json":
        model = JSON_MODELS.get(schema)
        if model is not None:
            data = foxglove.encode(model.model_json_schema())
            return _RawChannel("json", schema, "jsonschema", data, metadata)
        return _RawChannel("json", "", "", b"", metadata)
    return _RawChannel(schema or kind or "application/octet-stream", "", "", b"", metadata)


# --- appending messages ---------------------------------------------------------------------

#: The mcap releases whose writer internals :class:`MessageAppender` knows.
_FAST_MCAP_VERSIONS = frozenset({"1.6.0"})
#: A Message record's head: opcode, record length, channel id, sequence, log and publish
#: times (what ``mcap.records.Message.write`` writes field by field).
_MESSAGE_HEAD = struct.Struct("<BQHIQQ")
_MESSAGE_FIELDS_BYTES = 2 + 4 + 8 + 8
#: A MessageIndex record's head: opcode, record length, channel id, entries' length.
_INDEX_HEAD = struct.Struct("<BQHI")


class _PackedMessageIndex(MessageIndex):
    """A chunk's message index for one channel, written in two packs instead of two small
    writes per message (``MessageIndex.write``'s bytes exactly)."""

    def write(self, stream: Any) -> None:
        records = self.records
        n = len(records)
        stream.write(_INDEX_HEAD.pack(Opcode.MESSAGE_INDEX, 6 + 16 * n, self.channel_id, 16 * n))
        stream.write(struct.pack(f"<{2 * n}Q", *itertools.chain.from_iterable(records)))


class MessageAppender:
    """``writer.add_message(channel, t, data, t)`` with the same effect, a few times faster.

    The ``mcap`` writer builds a ``Message`` record object per message and writes it in
    six small writes with a seek back for the length (and, when the chunk closes, two
    more per message for its index); at the daemon's ~350 records a second that is most
    of the recorder's own cost. Here the record is packed at once into the chunk in
    progress (the index when the chunk closes, too), and the writer's statistics, the
    chunk's message index and the chunk rotation are updated exactly as
    ``Writer.add_message`` does: the file
    is the same byte for byte (``tests/test_record.py`` compares them). Only for the
    ``mcap`` releases whose internals this knows (``_FAST_MCAP_VERSIONS``) and a chunked
    writer; otherwise it calls ``add_message``.
    """

    def __init__(self, writer: Writer) -> None:
        self.writer = writer
        builder = getattr(writer, "_Writer__chunk_builder", None)
        self.fast = (
            getattr(mcap, "__version__", "") in _FAST_MCAP_VERSIONS
            and isinstance(builder, ChunkBuilder)
            and hasattr(writer, "_Writer__statistics")
            and hasattr(writer, "_Writer__maybe_finalize_chunk")
        )

    def add(self, channel_id: int, log_time_ns: int, data: bytes) -> None:
        writer = self.writer
        if not self.fast:
            writer.add_message(channel_id, log_time_ns, data, log_time_ns)
            return
        stats = writer._Writer__statistics  # type: ignore[attr-defined]
        if stats.message_count == 0:
            stats.message_start_time = log_time_ns
        else:
            stats.message_start_time = min(log_time_ns, stats.message_start_time)
        stats.message_end_time = max(log_time_ns, stats.message_end_time)
        stats.channel_message_counts[channel_id] += 1
        stats.message_count += 1
        builder: ChunkBuilder = writer._Writer__chunk_builder  # type: ignore[attr-defined]
        if builder.num_messages == 0:
            builder.message_start_time = log_time_ns
        else:
            builder.message_start_time = min(builder.message_start_time, log_time_ns)
        builder.message_end_time = max(builder.message_end_time, log_time_ns)
        buffer = builder.record_writer._buffer
        index = builder.message_indices.get(channel_id)
        if not index:
            index = builder.message_indices[channel_id] = _PackedMessageIndex(
                channel_id=channel_id, records=[]
            )
        index.records.append((log_time_ns, buffer.tell()))
        builder.num_messages += 1
        buffer.write(
            _MESSAGE_HEAD.pack(
                Opcode.MESSAGE,
                _MESSAGE_FIELDS_BYTES + len(data),
                channel_id,
                0,
                log_time_ns,
                log_time_ns,
            )
        )
        buffer.write(data)
        writer._Writer__maybe_finalize_chunk()  # type: ignore[attr-defined]


# --- one open file --------------------------------------------------------------------------


class _OpenFile:
    """One MCAP file being written: its writer, schemas and channels."""

    def __init__(
        self, path: Path, config: RecorderConfig, metadata: dict[str, str], opened_s: float
    ) -> None:
        self.path = path
        self.opened_s = opened_s
        self.stream: IO[bytes] = path.open("xb")
        self.writer = Writer(
            self.stream,
            chunk_size=config.chunk_bytes,
            compression=_COMPRESSION[config.compression],
        )
        self.writer.start(library=LIBRARY)
        self.writer.add_metadata(RECORDING_METADATA, metadata)
        self.add_message = MessageAppender(self.writer).add
        self.schemas: dict[str, int] = {}
        self.channels: dict[tuple[str, str], int] = {}

    def schema(self, name: str, encoding: str, data: bytes) -> int:
        if not name:
            return 0
        sid = self.schemas.get(name)
        if sid is None:
            sid = self.schemas[name] = self.writer.register_schema(name, encoding, data)
        return sid

    def raw(self, key: str, encoding: str) -> int:
        cid = self.channels.get((key, encoding))
        if cid is None:
            ch = raw_channel(key, encoding)
            sid = self.schema(ch.schema_name, ch.schema_encoding, ch.schema_data)
            cid = self.writer.register_channel(key, ch.message_encoding, sid, ch.metadata)
            self.channels[(key, encoding)] = cid
        return cid

    def view(self, topic: str, schema: str) -> int:
        cid = self.channels.get((topic, schema))
        if cid is None:
            sid = self.schema(schema, "jsonschema", foxglove.schema_bytes(schema))
            cid = self.writer.register_channel(topic, "json", sid)
            self.channels[(topic, schema)] = cid
        return cid

    def size(self) -> int:
        return self.stream.tell()

    def close(self, *, fsync: bool = True) -> None:
        try:
            self.writer.finish()
            self.stream.flush()
            if fsync:
                os.fsync(self.stream.fileno())
        finally:
            self.stream.close()


# --- the recorder ---------------------------------------------------------------------------

_VIEW_TOPICS = frozenset({"scan", "map", "odom", "pose", "sim/pose", "events", "sim/events"})


class RunRecorder:
    """Writes one run directory; see the module docstring. Use as a context manager."""

    def __init__(
        self,
        run_dir: Path | str,
        config: RecorderConfig | None = None,
        *,
        laser_pose: tuple[float, float, float] = (0.05, 0.0, 0.0),
        metadata: dict[str, str] | None = None,
        wall: Callable[[], float] = time.monotonic,
    ) -> None:
        self.run_dir = Path(run_dir)
        self.config = config or RecorderConfig()
        self.metadata = dict(metadata or {})
        self.stats = RecorderStats()
        self._wall = wall
        self.run_dir.mkdir(parents=True, exist_ok=True)
        self._lock = _lock(self.run_dir)
        #: Files an earlier recorder left unfinished: see :meth:`recover_unfinished`.
        self.unfinished = _unfinished(self.run_dir)
        self.recovered: list[RecoveryReport] = []
        self._next_index = next_index(self.run_dir)
        self._file: _OpenFile | None = None
        self._views = foxglove.FoxgloveViews(laser_pose) if self.config.foxglove else None
        self._topics: dict[str, Topic[Any] | None] = {}
        self._last_flush_s = wall()
        self._closed = False
        #: Set by a caller that fsyncs off its event loop (:meth:`fsync_handle`): then
        #: :meth:`flush` never waits for the storage itself.
        self.defer_fsync = False

    def recover_unfinished(self) -> list[RecoveryReport]:
        """Rewrite the files an earlier recorder left unfinished into complete ones.

        Touches only those files, never the one being written: safe to run on a worker
        thread while recording goes on (the recorder task does, so that a large file
        does not hold up the start).
        """
        pending, self.unfinished = self.unfinished, []
        self.recovered += [recover_file(p) for p in pending]
        return self.recovered

    # -- writing -------------------------------------------------------------------------
    def write(self, key: str, encoding: str, payload: bytes, log_time_ns: int) -> None:
        """Record one bus message (and its Foxglove views); flushes when one is due."""
        if self._closed:
            raise RecordingError(f"{self.run_dir}: the recorder is closed")
        f = self._file or self._open_next()
        f.add_message(f.raw(key, encoding), log_time_ns, payload)
        self.stats.messages += 1
        self.stats.payload_bytes += len(payload)
        if self._views is not None:
            self._write_views(f, key, encoding, payload, log_time_ns)
        if self.flush_due_in_s() == 0.0:
            self.flush()

    def _write_views(
        self, f: _OpenFile, key: str, encoding: str, payload: bytes, log_time_ns: int
    ) -> None:
        assert self._views is not None
        if key not in self._topics:
            topic = topic_for_key(key)
            self._topics[key] = topic if topic is not None and topic.name in _VIEW_TOPICS else None
        topic = self._topics[key]
        if topic is None or split_encoding(encoding)[1] != topic.codec.schema:
            return
        try:
            message = topic.codec.decode(payload)
        except MessageError:
            self.stats.malformed += 1  # recorded raw as it came; nothing to show
            return
        for view in self._views.views(topic.name, message):
            channel = f.view(view.channel, view.schema)
            f.add_message(channel, log_time_ns, view.body)
            self.stats.views += 1

    def flush_due_in_s(self) -> float:
        """Wall seconds until the next flush is due (0 when it is)."""
        return max(0.0, self._last_flush_s + self.config.flush_period_s - self._wall())

    def flush(self) -> None:
        """Write the chunk in progress and hand it to the OS; rotate if the file is full.

        With ``fsync`` in the config (and ``defer_fsync`` unset) it also waits until the
        data is on the storage.
        """
        start = self._wall()
        self._last_flush_s = start
        f = self._file
        if f is None:
            return
        f.writer.flush()
        if self.config.fsync and not self.defer_fsync:
            os.fsync(f.stream.fileno())
        if f.size() >= self.config.max_file_bytes or (
            self.config.max_file_s is not None and start - f.opened_s >= self.config.max_file_s
        ):
            self._file = None
            # a power loss before the OS writes the footer back leaves an unfinished
            # file, which the next start recovers: not worth stalling the loop for
            f.close(fsync=self.config.fsync and not self.defer_fsync)
        elapsed = self._wall() - start
        self.stats.flushes += 1
        self.stats.flush_s += elapsed
        self.stats.max_flush_s = max(self.stats.max_flush_s, elapsed)

    def fsync_handle(self) -> int | None:
        """A duplicate of the current file's descriptor to fsync off the event loop (the
        caller closes it), or None when no file is open."""
        return os.dup(self._file.stream.fileno()) if self._file is not None else None

    def _open_next(self) -> _OpenFile:
        index = self._next_index
        self._next_index += 1
        metadata = {
            **self.metadata,
            "file_index": str(index),
            "opened_unix_s": f"{time.time():.3f}",
        }
        self._file = _OpenFile(self.run_dir / file_name(index), self.config, metadata, self._wall())
        fsync_path(self.run_dir)  # the new entry survives a power loss
        self.stats.files += 1
        return self._file

    @property
    def closed(self) -> bool:
        return self._closed

    @property
    def current_path(self) -> Path | None:
        return self._file.path if self._file is not None else None

    # -- closing ---------------------------------------------------------------------------
    def close(self) -> None:
        """Finish the current file (summary, footer) and release the directory."""
        if self._closed:
            return
        self._closed = True
        try:
            if self._file is not None:
                f, self._file = self._file, None
                f.close()
        finally:
            self._lock.close()

    def __enter__(self) -> RunRecorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _lock(run_dir: Path) -> IO[bytes]:
    handle = (run_dir / LOCK_NAME).open("ab")
    try:
        fcntl.flock(handle.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        handle.close()
        raise RecordingError(f"{run_dir}: another recorder is writing this directory") from None
    return handle


def next_index(run_dir: Path) -> int:
    """One past the highest ``run-NNNN`` in the directory (set-aside files included)."""
    indices = [
        file_index(p.with_name(p.name.split(".mcap")[0] + ".mcap")) or 0
        for p in run_dir.iterdir()
        if p.name.startswith("run-") and ".mcap" in p.name
    ]
    return max(indices, default=0) + 1


# --- recovery ---------------------------------------------------------------------------------


def recover(run_dir: Path | str) -> list[RecoveryReport]:
    """Rewrite every unfinished file of a run directory into a complete one.

    Refuses (:class:`RecordingError`) while a recorder holds the directory.
    """
    run_dir = Path(run_dir)
    lock = _lock(run_dir)
    try:
        return [recover_file(p) for p in _unfinished(run_dir)]
    finally:
        lock.close()


def _unfinished(run_dir: Path) -> list[Path]:
    """The files without a footer (call with the directory locked)."""
    for leftover in run_dir.glob(f"*{RECOVERING_SUFFIX}"):
        leftover.unlink()  # a recovery that was itself interrupted: its original is intact
    return [p for p in recording_files(run_dir) if not is_finished(p)]


def recover_file(path: Path) -> RecoveryReport:
    """Rewrite one unfinished file in place (atomically) with every record that is whole.

    A file that is not MCAP at all is renamed ``.damaged`` and reported, never raised:
    a bad file from an earlier run must not stop the daemon from recording this one.
    """
    report = ScanReport(path)
    tmp = path.with_name(path.name + RECOVERING_SUFFIX)
    copied = _Copy()
    try:
        with tmp.open("wb") as out:
            writer = Writer(out, compression=CompressionType.ZSTD)
            writer.start(library=LIBRARY)
            for record in scan(path, report):
                copied.add(writer, record)
            writer.add_metadata(RECOVERY_METADATA, _recovery_metadata(report, copied))
            writer.finish()
            out.flush()
            os.fsync(out.fileno())
    except RecordingError as exc:
        tmp.unlink(missing_ok=True)
        path.rename(path.with_name(path.name + DAMAGED_SUFFIX))
        return RecoveryReport(
            path, report.size_bytes, 0, 0, 0, 0, 0, None, None, "", error=str(exc)
        )
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    os.replace(tmp, path)
    fsync_path(path.parent)
    return RecoveryReport(
        path=path,
        original_bytes=report.size_bytes,
        dropped_bytes=report.torn_bytes,
        messages=copied.messages,
        chunks=report.chunks,
        bad_records=report.bad_records,
        orphaned=copied.orphaned,
        first_log_time_ns=copied.first_ns,
        last_log_time_ns=copied.last_ns,
        stop_reason=report.stop_reason,
    )


@dataclass
class _Copy:
    """Records copied into a new writer, with the ids renumbered."""

    schemas: dict[int, int] = field(default_factory=lambda: {0: 0})
    channels: dict[int, int] = field(default_factory=dict)
    messages: int = 0
    orphaned: int = 0
    first_ns: int | None = None
    last_ns: int | None = None

    def add(self, writer: Writer, record: Schema | Channel | Message | Metadata) -> None:
        if isinstance(record, Schema):
            self.schemas[record.id] = writer.register_schema(
                record.name, record.encoding, record.data
            )
        elif isinstance(record, Channel):
            self.channels[record.id] = writer.register_channel(
                record.topic,
                record.message_encoding,
                self.schemas.get(record.schema_id, 0),
                dict(record.metadata),
            )
        elif isinstance(record, Message):
            channel = self.channels.get(record.channel_id)
            if channel is None:
                self.orphaned += 1
                return
            writer.add_message(
                channel, record.log_time, record.data, record.publish_time, record.sequence
            )
            self.messages += 1
            t = record.log_time
            self.first_ns = t if self.first_ns is None else min(self.first_ns, t)
            self.last_ns = t if self.last_ns is None else max(self.last_ns, t)
        elif record.name != RECOVERY_METADATA:
            writer.add_metadata(record.name, dict(record.metadata))


def _recovery_metadata(report: ScanReport, copied: _Copy) -> dict[str, str]:
    return {
        "recovered_unix_s": f"{time.time():.3f}",
        "original_bytes": str(report.size_bytes),
        "dropped_bytes": str(report.torn_bytes),
        "messages": str(copied.messages),
        "chunks": str(report.chunks),
        "bad_records": str(report.bad_records),
        "orphaned": str(copied.orphaned),
        "stop_reason": report.stop_reason,
        "last_log_time_ns": "" if copied.last_ns is None else str(copied.last_ns),
    }
