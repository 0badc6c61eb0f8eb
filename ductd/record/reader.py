"""Reading a recording back: the raw bus messages, in time order, decoded with our codecs.

A recording is a run directory (``run-0001.mcap``, ``run-0002.mcap``, ...) or one file.
Files are read in order, each in log-time order (a stable sort: messages with the same
time keep the order they were recorded in). Only the raw channels (the bus keys) are
read back; the ``/foxglove/...`` views are for looking at, not for replay. An unfinished
file (a crash not yet recovered) is read up to its last whole chunk.

One file's messages are held in memory while it is read (a file is at most
``max_file_bytes`` of the recorder's config).
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any, NamedTuple

from mcap.records import Channel, Message

from ..bus.codec import MessageError
from ..bus.topics import Topic, topic_for_key
from .mcapio import ScanReport, recording_files, scan
from .writer import FOXGLOVE_PREFIX, split_encoding


class RecordedMessage(NamedTuple):
    key: str  # duct/<robot_id>/<topic>
    encoding: str  # the Zenoh encoding it travelled with
    payload: bytes
    log_time_ns: int


def _channel_encoding(channel: Channel) -> str:
    encoding = channel.metadata.get("encoding")
    if encoding:
        return encoding
    # a channel not written by us: say what MCAP says
    return channel.message_encoding


def iter_file(path: Path, report: ScanReport | None = None) -> list[RecordedMessage]:
    """The raw messages of one file, in log-time order."""
    channels: dict[int, tuple[str, str]] = {}
    out: list[RecordedMessage] = []
    for record in scan(path, report):
        if isinstance(record, Channel):
            if not record.topic.startswith(FOXGLOVE_PREFIX):
                channels[record.id] = (record.topic, _channel_encoding(record))
        elif isinstance(record, Message):
            channel = channels.get(record.channel_id)
            if channel is not None:
                out.append(RecordedMessage(channel[0], channel[1], record.data, record.log_time))
    out.sort(key=lambda m: m.log_time_ns)
    return out


def iter_messages(
    path: Path | str, *, keys: Iterable[str] | None = None
) -> Iterator[RecordedMessage]:
    """Every raw message of a recording (optionally of some keys only), in time order."""
    wanted = set(keys) if keys is not None else None
    for file in recording_files(path):
        for message in iter_file(file):
            if wanted is None or message.key in wanted:
                yield message


def decode(message: RecordedMessage) -> tuple[Topic[Any] | None, Any]:
    """(topic, decoded message), like ``decode_any`` for a live sample.

    Keys of no known topic give ``(None, payload)``. A message recorded with another
    schema version than this code decodes raises :class:`MessageError` naming both.
    """
    topic = topic_for_key(message.key)
    if topic is None:
        return None, message.payload
    schema = split_encoding(message.encoding)[1]
    if schema and schema != topic.codec.schema:
        raise MessageError(
            f"{message.key}: recorded as {schema}, this version decodes {topic.codec.schema}"
        )
    return topic, topic.codec.decode(message.payload)


def iter_decoded(
    path: Path | str, *, keys: Iterable[str] | None = None
) -> Iterator[tuple[Topic[Any] | None, Any, int]]:
    """(topic, message, log_time_ns) of every raw message; malformed ones raise."""
    for message in iter_messages(path, keys=keys):
        topic, decoded = decode(message)
        yield topic, decoded, message.log_time_ns
