"""Segment writers: the recording in files of ``segment_s`` seconds, plus ``index.csv``.

Two backends behind one interface (:class:`VideoWriter`), writing the same index:

- :class:`PicameraRecorder`, on the robot: picamera2 feeds the Pi's hardware H.264
  encoder (``H264Encoder``) into an ``Output`` of ours, which writes the raw H.264
  elementary stream into ``seg_NNNNN.h264`` files, starting a new file at the first
  keyframe after ``segment_s`` (the encoder repeats its SPS/PPS headers before every
  keyframe, so each segment decodes on its own). A frame's time comes from its request's
  ``SensorTimestamp`` (picamera2 passes it to the output in microseconds from the first
  frame and keeps the first one in ``encoder.firsttimestamp``), mapped onto the daemon's
  clock by the offset between that clock and the sensor's clock (``CLOCK_BOOTTIME``)
  measured when recording starts. The camera is the one the preview driver also uses
  (:class:`~drivers.camera.picam.SharedPicamera`: one ``Picamera2``, the recording on
  its main stream, the preview on its lores stream); the recorder attaches its encoder
  to it. picamera2 is imported only in :meth:`~PicameraRecorder.start`, so this module
  imports anywhere. Frames arrive on picamera2's encoder thread, which also writes the
  files and the index (the index writer is thread-safe).
- :class:`SimSegmentWriter`, in simulation: the camera twin's grey preview frames, taken
  at ``fps`` (2 by default), each segment one animated WebP (``seg_NNNNN.webp``) that any
  browser plays without ffmpeg, its frame durations the real gaps between frames. A
  segment is written whole (atomically) when it is complete, then its index rows.

Segment numbers continue after the highest already in the folder, so a restarted daemon
appends to the recording rather than overwriting it.
"""

from __future__ import annotations

import abc
import contextlib
import io
import logging
import os
import re
import threading
import time
from collections import deque
from collections.abc import Callable
from pathlib import Path
from typing import Any, ClassVar, Protocol

import numpy as np
import numpy.typing as npt
from PIL import Image

from drivers.base import DeviceError
from drivers.camera import CameraFrame
from drivers.camera.picam import PicameraSettings, SharedPicamera

from ..slam.mapio import atomic_write_bytes
from .index import INDEX_NAME, IndexWriter

log = logging.getLogger(__name__)

SEGMENT_PATTERN = re.compile(r"^seg_(\d{5,})\.(h264|webp)$")


class TimeSource(Protocol):
    def now(self) -> float: ...


def segment_name(number: int, extension: str) -> str:
    return f"seg_{number:05d}.{extension}"


def next_segment_number(folder: Path) -> int:
    """One past the highest segment number in ``folder`` (0 for a new folder)."""
    if not folder.is_dir():
        return 0
    numbers = [int(m.group(1)) for p in folder.iterdir() if (m := SEGMENT_PATTERN.match(p.name))]
    return max(numbers, default=-1) + 1


def boottime_s() -> float:
    """The clock of libcamera's ``SensorTimestamp`` (CLOCK_BOOTTIME; on a Pi that never
    suspends it equals CLOCK_MONOTONIC, the daemon's wall clock)."""
    return time.clock_gettime(time.CLOCK_BOOTTIME)


class VideoWriter(abc.ABC):
    """Writes segments and the frame index into ``out_dir``.

    ``start`` and ``stop`` may block (call them off the event loop when that matters).
    A writer that ``pushes_frames`` is fed by :meth:`add_frame`; the others are fed by
    the camera itself. Errors while recording (a full or missing drive) never raise out
    of a frame callback: they are kept for :meth:`take_errors`.
    """

    pushes_frames: ClassVar[bool] = False

    def __init__(self, out_dir: Path | str) -> None:
        self.out_dir = Path(out_dir)
        self._frames = 0
        self._segment_count = 0
        self._errors: deque[str] = deque(maxlen=100)

    @property
    def frames_written(self) -> int:
        """Frames in finished index rows so far."""
        return self._frames

    @property
    def segments_written(self) -> int:
        """Segments started (robot) or written (simulation) so far."""
        return self._segment_count

    @abc.abstractmethod
    def start(self) -> None:
        """Open the folder (and the camera) and begin recording."""

    def add_frame(self, frame: CameraFrame) -> None:
        """One frame for a writer that ``pushes_frames``."""
        raise TypeError(f"{type(self).__name__} is fed by the camera, not by add_frame")

    @abc.abstractmethod
    def stop(self) -> None:
        """Finish the current segment and close everything; idempotent."""

    def take_errors(self) -> list[str]:
        """Errors since the last call (oldest first)."""
        errors = []
        while self._errors:
            errors.append(self._errors.popleft())
        return errors

    def _failed(self, what: str, exc: BaseException) -> None:
        message = f"{what}: {exc}"
        log.warning("video: %s", message)
        self._errors.append(message)


# ---------------------------------------------------------------- the simulation's


class SimSegmentWriter(VideoWriter):
    """Grey preview frames into animated WebP segments at ``fps`` (frames faster dropped)."""

    pushes_frames = True

    def __init__(
        self, out_dir: Path | str, *, segment_s: float = 60.0, fps: float = 2.0, quality: int = 80
    ) -> None:
        super().__init__(out_dir)
        if segment_s <= 0 or fps <= 0:
            raise ValueError("segment_s and fps must be positive")
        self.segment_s = segment_s
        self.period_s = 1.0 / fps
        self.quality = quality
        self.frames_dropped = 0
        self._index: IndexWriter | None = None
        self._number = 0
        self._pixels: list[npt.NDArray[np.uint8]] = []
        self._stamps: list[float] = []
        self._last_s = -np.inf

    def start(self) -> None:
        self.out_dir.mkdir(parents=True, exist_ok=True)
        self._number = next_segment_number(self.out_dir)
        self._index = IndexWriter(self.out_dir / INDEX_NAME)

    def add_frame(self, frame: CameraFrame) -> None:
        if self._index is None:
            raise RuntimeError("SimSegmentWriter.add_frame before start")
        stamp = float(frame.stamp_s)
        # 10% slack so that a camera at exactly ``fps`` is not decimated by jitter
        if not np.isfinite(stamp) or stamp < self._last_s + 0.9 * self.period_s:
            self.frames_dropped += 1
            return
        pixels = np.asarray(frame.pixels, dtype=np.uint8)
        if self._pixels and (
            stamp - self._stamps[0] >= self.segment_s or pixels.shape != self._pixels[0].shape
        ):
            self._flush()
        self._pixels.append(pixels.copy())
        self._stamps.append(stamp)
        self._last_s = stamp

    def stop(self) -> None:
        if self._index is None:
            return
        self._flush()
        self._index.close()
        self._index = None

    def _flush(self) -> None:
        """Write the pending frames as one segment, then their index rows."""
        if not self._pixels or self._index is None:
            return
        pixels, stamps = self._pixels, self._stamps
        self._pixels, self._stamps = [], []
        name = segment_name(self._number, "webp")
        try:
            path = self.out_dir / name
            data = webp_bytes(pixels, stamps, self.period_s, quality=self.quality)
            atomic_write_bytes(path, data)
            path.chmod(0o644)  # readable like the H.264 segments (the temporary was private)
            self._index.extend([(name, i, t) for i, t in enumerate(stamps)])
        except OSError as exc:
            self._failed(f"cannot write {self.out_dir / name}", exc)
            return
        self._number += 1
        self._segment_count += 1
        self._frames += len(stamps)


def webp_bytes(
    frames: list[npt.NDArray[np.uint8]],
    stamps_s: list[float],
    period_s: float,
    *,
    quality: int = 80,
) -> bytes:
    """An animated WebP: frame k shown for ``stamps[k+1] - stamps[k]`` (the last for
    ``period_s``), looping."""
    gaps = np.diff(np.asarray(stamps_s, dtype=np.float64), append=stamps_s[-1] + period_s)
    durations = [max(1, round(g * 1000.0)) for g in gaps]
    images = [Image.fromarray(f) for f in frames]
    buffer = io.BytesIO()
    images[0].save(
        buffer,
        format="WEBP",
        save_all=True,
        append_images=images[1:],
        duration=durations,
        loop=0,
        quality=quality,
    )
    return buffer.getvalue()


# --------------------------------------------------------------------- the robot's


class H264Segments:
    """The file side of the robot's recording: encoded frames into rotated segments.

    ``on_frame`` is called for every encoded frame, on the encoder's thread. Until the
    first keyframe nothing is written (a segment must start decodable); a segment ends
    at the first keyframe at least ``segment_s`` after its first frame. An error while
    writing closes the segment; the next keyframe opens a new one.
    """

    def __init__(
        self,
        out_dir: Path,
        index: IndexWriter,
        segment_s: float,
        first_number: int,
        on_error: Callable[[str, BaseException], None],
    ) -> None:
        self.out_dir = out_dir
        self.index = index
        self.segment_s = segment_s
        self.number = first_number
        self.on_error = on_error
        self.frames = 0
        self.segments = 0
        self._file: io.BufferedWriter | None = None
        self._name = ""
        self._frame_in_segment = 0
        self._segment_start_s = 0.0
        self._lock = threading.Lock()

    def on_frame(self, data: bytes, keyframe: bool, t_s: float) -> None:
        with self._lock:
            due = t_s - self._segment_start_s >= self.segment_s
            if self._file is not None and keyframe and due:
                self._close()
            if self._file is None:
                if not keyframe:
                    return
                self._open(t_s)
                if self._file is None:
                    return
            try:
                self._file.write(data)
                self._file.flush()
                self.index.append(self._name, self._frame_in_segment, t_s)
            except (OSError, ValueError) as exc:
                self.on_error(f"cannot write {self.out_dir / self._name}", exc)
                self._close()
                return
            self._frame_in_segment += 1
            self.frames += 1

    def close(self) -> None:
        with self._lock:
            self._close()

    def _open(self, t_s: float) -> None:
        name = segment_name(self.number, "h264")
        try:
            self._file = (self.out_dir / name).open("xb")
        except OSError as exc:
            self.on_error(f"cannot create {self.out_dir / name}", exc)
            self.number += 1  # do not retry the same name forever
            return
        self._name = name
        self.number += 1
        self.segments += 1
        self._frame_in_segment = 0
        self._segment_start_s = t_s

    def _close(self) -> None:
        handle, self._file = self._file, None
        if handle is None:
            return
        try:
            handle.flush()
            os.fsync(handle.fileno())
        except OSError as exc:
            self.on_error(f"cannot flush {self.out_dir / self._name}", exc)
        finally:
            with contextlib.suppress(OSError):
                handle.close()


def _segment_output_class(output_base: type) -> type:
    """A picamera2 ``Output`` subclass (its base class is only importable on the robot)."""

    class SegmentOutput(output_base):
        """Forwards every encoded video frame, with its time on the daemon clock."""

        def __init__(self, segments: H264Segments, to_daemon_s: Callable[[int], float]) -> None:
            super().__init__()
            self.segments = segments
            self.to_daemon_s = to_daemon_s

        def outputframe(
            self,
            frame: bytes,
            keyframe: bool = True,
            timestamp: int | None = None,
            packet: Any = None,
            audio: bool = False,
        ) -> None:
            if audio or frame is None or timestamp is None or not self.recording:
                return
            self.segments.on_frame(bytes(frame), bool(keyframe), self.to_daemon_s(int(timestamp)))

    return SegmentOutput


class PicameraRecorder(VideoWriter):
    """The robot's H.264 recording through picamera2 (see the module docstring).

    ``camera`` is the robot's one camera (:class:`~drivers.camera.picam.SharedPicamera`),
    shared with the preview driver: the recorder holds it while recording (asking for its
    ``size`` and ``fps``), attaches its encoder with ``start_encoder`` and detaches it
    with ``stop_encoder``; the camera closes when its last user lets go. Without one the
    recorder has a camera of its own, without a preview stream.
    """

    USER = "recorder"

    def __init__(
        self,
        out_dir: Path | str,
        clock: TimeSource,
        *,
        segment_s: float = 60.0,
        fps: float = 15.0,
        size: tuple[int, int] = (640, 480),
        bitrate_bps: int = 1_500_000,
        keyframe_s: float = 1.0,
        camera: SharedPicamera | None = None,
        sensor_clock_s: Callable[[], float] = boottime_s,
    ) -> None:
        super().__init__(out_dir)
        self.clock = clock
        self.segment_s = segment_s
        self.fps = fps
        self.size = size
        self.bitrate_bps = bitrate_bps
        self.iperiod = max(1, round(fps * keyframe_s))
        self.sensor_clock_s = sensor_clock_s
        self.camera = camera or SharedPicamera(
            PicameraSettings(video_size=size, fps=fps, preview_size=None)
        )
        self._held = False
        self._encoder: Any = None
        self._segments: H264Segments | None = None
        self._index: IndexWriter | None = None
        self._offset_s = 0.0  # daemon clock minus sensor clock
        self._first_us: int | None = None

    def start(self) -> None:
        try:
            from picamera2.encoders import H264Encoder  # type: ignore[import-not-found]
            from picamera2.outputs import Output  # type: ignore[import-not-found]
        except ImportError:
            raise DeviceError(
                "camera", "picamera2 is not installed (it exists only on the robot)"
            ) from None
        self.out_dir.mkdir(parents=True, exist_ok=True)
        self._index = IndexWriter(self.out_dir / INDEX_NAME)
        first = next_segment_number(self.out_dir)
        self._segments = H264Segments(
            self.out_dir, self._index, self.segment_s, first, self._failed
        )
        self._first_us = None
        output = _segment_output_class(Output)(self._segments, self._to_daemon_s)
        try:
            self.camera.acquire(self.USER, video_size=(self.size[0], self.size[1]), fps=self.fps)
            self._held = True
            # known before the first frame, which may come before start_encoder returns
            self._encoder = H264Encoder(bitrate=self.bitrate_bps, repeat=True, iperiod=self.iperiod)
            self._offset_s = self.clock.now() - self.sensor_clock_s()
            self.camera.start_encoder(self._encoder, output)
        except DeviceError:
            self._release()
            raise
        except Exception as exc:  # picamera2 raises RuntimeError and libcamera errors
            self._release()
            raise DeviceError("camera", f"cannot start recording: {exc}", where="CSI") from None

    def _to_daemon_s(self, timestamp_us: int) -> float:
        """picamera2's frame timestamp (us from the first frame) to the daemon clock."""
        first = getattr(self._encoder, "firsttimestamp", None)
        if not isinstance(first, int):
            # no absolute sensor time: anchor the first frame at its arrival
            if self._first_us is None:
                self._first_us = round(self.sensor_clock_s() * 1e6) - timestamp_us
                log.warning("video: encoder has no firsttimestamp; frame times from arrival")
            first = self._first_us
        return (first + timestamp_us) / 1e6 + self._offset_s

    def stop(self) -> None:
        if self._segments is None:
            return
        try:
            if self._encoder is not None:
                self.camera.stop_encoder(self._encoder)
        except Exception as exc:  # the camera may already be gone; the files still close
            self._failed("cannot stop the encoder", exc)
        finally:
            self._release()

    def _release(self) -> None:
        if self._segments is not None:
            self._segments.close()
            self._frames = self._segments.frames
            self._segment_count = self._segments.segments
        if self._index is not None:
            self._index.close()
        if self._held:
            self._held = False
            try:
                self.camera.release(self.USER)
            except Exception as exc:
                self._failed("cannot close the camera", exc)
        self._encoder = self._segments = self._index = None

    @property
    def frames_written(self) -> int:
        return self._segments.frames if self._segments is not None else self._frames

    @property
    def segments_written(self) -> int:
        return self._segments.segments if self._segments is not None else self._segment_count
