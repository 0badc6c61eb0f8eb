"""Run recording: every bus message into MCAP files in a run directory, and reading them back.

- :mod:`.writer`: :class:`RunRecorder` (chunked MCAP, flushed about once a second,
  rotated) and :func:`recover` for a file left unfinished by a crash.
- :mod:`.foxglove`: Foxglove well-known-schema views of scans, the map, poses, events.
- :mod:`.reader`: the recorded bus messages back, in time order, for replay.
- :mod:`.info`: the summary ``ductctl record info`` prints.
- :mod:`.mcapio`: the tolerant record-by-record MCAP scan all of these share.
"""

from .mcapio import RecordingError, recording_files
from .reader import RecordedMessage, decode, iter_decoded, iter_messages
from .writer import RecorderConfig, RecoveryReport, RunRecorder, recover

__all__ = [
    "RecordedMessage",
    "RecorderConfig",
    "RecordingError",
    "RecoveryReport",
    "RunRecorder",
    "decode",
    "iter_decoded",
    "iter_messages",
    "recording_files",
    "recover",
]
