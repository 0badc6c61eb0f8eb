"""``ductctl record info RUN``: what a recording holds, per channel and per file.

Reads every file through the same tolerant scan as recovery (:mod:`.mcapio`), so it
also describes a file still being written or left unfinished by a crash.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from mcap.records import Channel, Message, Schema

from .mcapio import ScanReport, recording_files, scan
from .writer import RECOVERY_METADATA


@dataclass
class ChannelSummary:
    topic: str
    schema: str  # schema name, or the message encoding for a schemaless channel
    messages: int = 0
    payload_bytes: int = 0
    first_ns: int | None = None
    last_ns: int | None = None

    def add(self, log_time_ns: int, size: int) -> None:
        self.messages += 1
        self.payload_bytes += size
        self.first_ns = log_time_ns if self.first_ns is None else min(self.first_ns, log_time_ns)
        self.last_ns = log_time_ns if self.last_ns is None else max(self.last_ns, log_time_ns)

    @property
    def duration_s(self) -> float:
        if self.first_ns is None or self.last_ns is None:
            return 0.0
        return (self.last_ns - self.first_ns) / 1e9

    @property
    def rate_hz(self) -> float:
        """Messages per second between the first and the last (0 for fewer than two)."""
        return (self.messages - 1) / self.duration_s if self.duration_s > 0 else 0.0


@dataclass
class FileSummary:
    path: Path
    report: ScanReport

    @property
    def recovery(self) -> dict[str, str] | None:
        return self.report.metadata.get(RECOVERY_METADATA)

    @property
    def state(self) -> str:
        if not self.report.finished:
            torn = self.report.torn_bytes
            tail = f", a torn tail of {torn} bytes" if torn else ""
            return f"unfinished (no footer: being written, or its writer died{tail})"
        recovery = self.recovery
        if recovery is not None:
            dropped = recovery.get("dropped_bytes", "?")
            reason = recovery.get("stop_reason", "")
            return f"recovered (dropped {dropped} bytes{': ' + reason if reason else ''})"
        return "complete"


@dataclass
class RecordingSummary:
    path: Path
    files: list[FileSummary] = field(default_factory=list)
    channels: dict[str, ChannelSummary] = field(default_factory=dict)

    @property
    def messages(self) -> int:
        return sum(c.messages for c in self.channels.values())


def summarise(path: Path | str) -> RecordingSummary:
    """Scan every file of a recording (a run directory or one ``.mcap`` file)."""
    summary = RecordingSummary(Path(path))
    for file in recording_files(path):
        report = ScanReport(file)
        schemas: dict[int, str] = {}
        channels: dict[int, ChannelSummary] = {}
        for record in scan(file, report):
            if isinstance(record, Schema):
                schemas[record.id] = record.name
            elif isinstance(record, Channel):
                label = schemas.get(record.schema_id) or record.message_encoding
                channels[record.id] = summary.channels.setdefault(
                    record.topic, ChannelSummary(record.topic, label)
                )
            elif isinstance(record, Message):
                channel = channels.get(record.channel_id)
                if channel is not None:
                    channel.add(record.log_time, len(record.data))
        summary.files.append(FileSummary(file, report))
    return summary


def _size(n: float) -> str:
    for unit in ("B", "kB", "MB", "GB"):
        if n < 1000 or unit == "GB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1000
    raise AssertionError  # pragma: no cover


def _seconds(ns: int | None) -> str:
    return "-" if ns is None else f"{ns / 1e9:.3f}"


def format_summary(summary: RecordingSummary) -> str:
    """A readable report: the files and their state, then one table row per channel."""
    lines = [f"recording {summary.path}: {len(summary.files)} file(s), {summary.messages} messages"]
    for f in summary.files:
        lines.append(f"  {f.path.name}  {_size(f.report.size_bytes):>9}  {f.state}")
    header = ("topic", "schema", "messages", "rate Hz", "first s", "last s", "duration s", "bytes")
    rows = [
        (
            c.topic,
            c.schema,
            str(c.messages),
            f"{c.rate_hz:.2f}",
            _seconds(c.first_ns),
            _seconds(c.last_ns),
            f"{c.duration_s:.3f}",
            _size(c.payload_bytes),
        )
        for c in sorted(summary.channels.values(), key=lambda c: c.topic)
    ]
    widths = [max(len(r[i]) for r in [header, *rows]) for i in range(len(header))]
    numeric = set(range(2, len(header)))

    def line(cells: tuple[str, ...]) -> str:
        return "  ".join(
            cell.rjust(w) if i in numeric else cell.ljust(w)
            for i, (cell, w) in enumerate(zip(cells, widths, strict=True))
        ).rstrip()

    lines += ["", line(header), line(tuple("-" * w for w in widths)), *map(line, rows)]
    return "\n".join(lines)
