"""Reading MCAP files record by record, tolerating an unfinished or torn tail.

An MCAP file is the magic, then records (opcode u8, length u64, body), the data section
ending in a DataEnd record, a summary and a footer, then the magic again. A file whose
writer was killed has no summary or footer, and its last record may be cut short; the
``mcap`` library's stream reader reads such a file as long as its records are whole, but
does not notice a record cut short (it reads a short body without complaint). So the
scan here frames every record itself: a record is used only when its whole body is in
the file, and a chunk only when it decompresses and its CRC matches. Where the framing
breaks (a record runs past the end of the file, a zeroed tail) the scan stops and says
why; a chunk that is whole but does not check is skipped and counted.

Only the data section is yielded (schemas, channels, messages, metadata): the summary
repeats schemas and channels and is not needed.
"""

from __future__ import annotations

import io
import os
import re
import struct
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import BinaryIO

from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import Channel, Chunk, Message, Metadata, Schema
from mcap.stream_reader import breakup_chunk

MAGIC = b"\x89MCAP0\r\n"
_RECORD_HEADER = struct.Struct("<BQ")
_FOOTER_BYTES = _RECORD_HEADER.size + 8 + 8 + 4  # opcode, length, two offsets, CRC
#: No record of ours is anywhere near this: a larger length is a corrupt header.
MAX_RECORD_BYTES = 1 << 30

FILE_NAME = "run-{index:04d}.mcap"
_FILE_RE = re.compile(r"^run-(\d{4,})\.mcap$")

Record = Schema | Channel | Message | Metadata


class RecordingError(Exception):
    """A recording could not be written, read or recovered: says which file and why."""


def file_name(index: int) -> str:
    return FILE_NAME.format(index=index)


def file_index(path: Path) -> int | None:
    """The ``NNNN`` of ``run-NNNN.mcap``, or None for any other name."""
    match = _FILE_RE.match(path.name)
    return int(match.group(1)) if match else None


def recording_files(path: Path | str) -> list[Path]:
    """The MCAP files of a run directory in order (``run-0001.mcap``, ...), or ``[path]``."""
    path = Path(path)
    if path.is_dir():
        files = [p for p in path.iterdir() if file_index(p) is not None and p.is_file()]
        return sorted(files, key=lambda p: file_index(p) or 0)
    if path.is_file():
        return [path]
    raise RecordingError(f"{path}: no such recording (a run directory or an .mcap file)")


def is_finished(path: Path) -> bool:
    """Whether the file ends in a footer and the magic (its writer closed it)."""
    size = path.stat().st_size
    if size < 2 * len(MAGIC) + _FOOTER_BYTES:
        return False
    with path.open("rb") as f:
        f.seek(size - len(MAGIC) - _FOOTER_BYTES)
        tail = f.read()
    return tail[0] == Opcode.FOOTER and tail.endswith(MAGIC)


@dataclass
class ScanReport:
    """What a scan of one file found (filled in as the scan goes)."""

    path: Path
    size_bytes: int = 0
    finished: bool = False  # a footer: the writer closed the file
    data_end: bool = False  # the data section ended (DataEnd record seen)
    valid_bytes: int = 0  # end of the last whole record scanned
    chunks: int = 0
    bad_records: int = 0
    messages: int = 0
    stop_reason: str = ""  # why the scan stopped before the data section's end, if it did
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)

    @property
    def torn_bytes(self) -> int:
        """Bytes after the last whole record of an unfinished file (a cut-short tail)."""
        return 0 if self.finished or self.data_end else self.size_bytes - self.valid_bytes


def scan(path: Path, report: ScanReport | None = None) -> Iterator[Record]:
    """Yield the data section's schemas, channels, messages and metadata, in file order.

    Never raises for a damaged tail: it stops there and says why in ``report``. Raises
    :class:`RecordingError` only for a file that is not MCAP at all.
    """
    report = report if report is not None else ScanReport(path)
    report.size_bytes = path.stat().st_size
    report.finished = is_finished(path)
    with path.open("rb") as f:
        magic = f.read(len(MAGIC))
        if magic != MAGIC:
            if MAGIC.startswith(magic):  # the writer died before the magic was out
                report.stop_reason = f"only {len(magic)} bytes"
                return
            raise RecordingError(f"{path}: not an MCAP file (its first bytes are {magic!r})")
        report.valid_bytes = len(MAGIC)
        yield from _records(f, report)


def _records(f: BinaryIO, report: ScanReport) -> Iterator[Record]:
    offset = len(MAGIC)
    size = report.size_bytes
    while True:
        header = f.read(_RECORD_HEADER.size)
        if not header:
            return  # a clean end at a record boundary: unfinished, nothing torn
        if len(header) < _RECORD_HEADER.size:
            report.stop_reason = f"record header cut short at byte {offset}"
            return
        opcode, length = _RECORD_HEADER.unpack(header)
        body_start = offset + _RECORD_HEADER.size
        if opcode == 0 or length > MAX_RECORD_BYTES:
            report.stop_reason = f"corrupt record header at byte {offset} (opcode {opcode})"
            return
        if body_start + length > size:
            report.stop_reason = (
                f"record at byte {offset} cut short ({size - body_start} of {length} bytes)"
            )
            return
        body = f.read(length)
        offset = body_start + length
        report.valid_bytes = offset
        if opcode == Opcode.DATA_END:
            report.data_end = True
            return
        yield from _decode(opcode, body, report)


def _decode(opcode: int, body: bytes, report: ScanReport) -> Iterator[Record]:
    """The records of one whole record body (a chunk gives the records inside it)."""
    stream = ReadDataStream(io.BytesIO(body))
    try:
        if opcode == Opcode.CHUNK:
            records: list[Record] = [
                r
                for r in breakup_chunk(Chunk.read(stream), validate_crc=True)
                if isinstance(r, Schema | Channel | Message)
            ]
        elif opcode == Opcode.SCHEMA:
            records = [Schema.read(stream)]
        elif opcode == Opcode.CHANNEL:
            records = [Channel.read(stream)]
        elif opcode == Opcode.MESSAGE:
            records = [Message.read(stream, len(body))]
        elif opcode == Opcode.METADATA:
            records = [Metadata.read(stream)]
        else:
            return  # header, message indexes, attachments: not needed here
    # whatever a damaged body raises (CRC, decompression, a short field, bad UTF-8), the
    # record is unusable; the framing around it is intact, so the scan goes on
    except Exception as exc:
        report.bad_records += 1
        report.stop_reason = report.stop_reason or f"a damaged record ({exc})"
        return
    if opcode == Opcode.CHUNK:
        report.chunks += 1
    for record in records:
        if isinstance(record, Message):
            report.messages += 1
        elif isinstance(record, Metadata):
            report.metadata[record.name] = dict(record.metadata)
        yield record


def fsync_path(path: Path) -> None:
    """Make a file's content (or a directory's entries) durable."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)
