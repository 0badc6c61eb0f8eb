"""The camera task: keeps a :class:`~ductd.video.writer.VideoWriter` recording.

In simulation the writer is fed the camera twin's frames from the ``camera`` topic; on
the robot picamera2 feeds the H.264 recorder itself (from the camera the preview driver
shares, see :func:`make_video_writer`) and the task only starts it, reports its progress
(``video_frames``, ``video_segments``, ``video_errors`` counters; problems on
``events``) and stops it when the daemon ends. A recording that cannot start or
write (no camera, no USB drive, a full drive) is reported and never stops the daemon.
"""

from __future__ import annotations

import asyncio
from pathlib import Path
from typing import Literal, Protocol

from drivers.base import Clock, DeviceError
from drivers.camera import Camera, CameraFrame
from drivers.camera.picam import PiCamera

from ..video.config import VideoConfig
from ..video.writer import PicameraRecorder, SimSegmentWriter, VideoWriter
from .state import DaemonState, EventLog


class FrameSource(Protocol):
    """Where a frame-fed writer's frames come from (a bus ``Subscription``)."""

    async def recv(self) -> CameraFrame: ...


def make_video_writer(
    config: VideoConfig,
    backend: Literal["sim", "real"],
    out_dir: Path,
    clock: Clock,
    camera: Camera | None = None,
) -> VideoWriter:
    """The simulation's WebP writer or the robot's H.264 recorder, configured.

    On the robot, ``camera`` is the preview driver (a :class:`PiCamera`): the recorder
    shares its one ``Picamera2`` (only one can hold the camera). Without it the recorder
    opens a camera of its own. In simulation ``camera`` is unused (frames come from the
    ``camera`` topic).
    """
    if backend == "sim":
        return SimSegmentWriter(out_dir, segment_s=config.segment_s, fps=config.sim_fps)
    if camera is not None and not isinstance(camera, PiCamera):
        raise TypeError(f"the robot's recorder shares a PiCamera, not a {type(camera).__name__}")
    return PicameraRecorder(
        out_dir,
        clock,
        segment_s=config.segment_s,
        fps=config.fps,
        size=config.size,
        bitrate_bps=config.bitrate_bps,
        keyframe_s=config.keyframe_s,
        camera=camera.shared_camera if camera is not None else None,
    )


async def run_camera(
    writer: VideoWriter,
    frames: FrameSource | None,
    clock: Clock,
    state: DaemonState,
    events: EventLog,
    *,
    report_every_s: float = 1.0,
) -> None:
    """Record until cancelled (or return at once, reported, if recording cannot start)."""
    if writer.pushes_frames and frames is None:
        raise ValueError(f"{type(writer).__name__} needs a frame source")
    try:
        if writer.pushes_frames:
            writer.start()
        else:
            await asyncio.to_thread(writer.start)
    except (DeviceError, OSError) as exc:
        state.counters["video_errors"] += 1
        events.emit("error", "camera", f"no video: {exc}")
        return
    events.emit("info", "camera", f"recording into {writer.out_dir}")
    try:
        if frames is not None and writer.pushes_frames:
            last_report_s = clock.now()
            while True:
                frame = await frames.recv()
                try:
                    writer.add_frame(frame)
                except (OSError, ValueError) as exc:
                    state.counters["video_errors"] += 1
                    events.emit("warning", "camera", f"frame {frame.index} not recorded: {exc}")
                if clock.now() - last_report_s >= report_every_s:
                    _report(writer, state, events)
                    last_report_s = clock.now()
        else:
            while True:
                await clock.sleep(report_every_s)
                _report(writer, state, events)
    finally:
        # the robot's recorder joins picamera2's encoder thread: not on the event loop
        # while the other tasks (the motors among them) are shutting down
        if writer.pushes_frames:
            writer.stop()
        else:
            await asyncio.to_thread(writer.stop)
        _report(writer, state, events)


def _report(writer: VideoWriter, state: DaemonState, events: EventLog) -> None:
    state.counters["video_frames"] = writer.frames_written
    state.counters["video_segments"] = writer.segments_written
    for message in writer.take_errors():
        state.counters["video_errors"] += 1
        events.emit("warning", "camera", message)
