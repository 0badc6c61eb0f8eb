"""The PiCamera through picamera2, which exists only on the robot (imported at open).

Only one ``Picamera2`` can hold the camera (a second one fails to acquire it), yet two
users need it: this preview driver (small grey frames on the ``camera`` topic, a few a
second) and the camera task's H.264 recorder. So the camera has one owner,
:class:`SharedPicamera`, which opens it for its first user and closes it after its last.
It configures the camera once for both: ``create_video_configuration`` with the
recording on the ``main`` stream (encoded by the recorder's ``H264Encoder``, attached
with ``start_encoder``) and the preview on the small ``lores`` stream (which picamera2
requires to be YUV). The driver takes ``capture_array("lores")``: a YUV420 image of
``height * 3 // 2`` rows (the Y plane, then U and V) by ``stride`` bytes; the Y plane,
cut to the stream's width, is the grey picture :class:`~drivers.camera.CameraFrame`
carries.

A user that wants other video settings than the camera runs with (the recorder, with
the ``[video]`` size and frame rate) gets the camera reconfigured (stop, configure,
start) when no encoder is attached. One lock serialises everything done with the
camera, captures included, so a reconfiguration or the last close never happens under a
capture in flight. The owner's methods block: call them off the event loop.
"""

from __future__ import annotations

import asyncio
import contextlib
import threading
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
import numpy.typing as npt

from drivers.base import Clock, DeviceError
from drivers.camera import Camera, CameraFrame

WHERE = "CSI"


def _check_size(what: str, size: tuple[int, int]) -> None:
    width, height = size
    if not (16 <= width <= 4096 and 16 <= height <= 4096) or width % 2 or height % 2:
        raise ValueError(f"{what} must be even widths and heights of 16-4096 pixels, got {size}")


@dataclass(frozen=True, slots=True)
class PicameraSettings:
    """How the one camera runs: the recording's stream and the preview's."""

    video_size: tuple[int, int] = (640, 480)  # main stream, width x height in pixels
    fps: float = 15.0  # frames per second of every stream
    preview_size: tuple[int, int] | None = (160, 120)  # lores stream; None: no preview

    def __post_init__(self) -> None:
        _check_size("video_size", self.video_size)
        if not 0.0 < self.fps <= 120.0:
            raise ValueError(f"fps must be in (0, 120], got {self.fps}")
        if self.preview_size is not None:
            _check_size("preview_size", self.preview_size)
            if any(p > v for p, v in zip(self.preview_size, self.video_size, strict=True)):
                raise ValueError(
                    f"preview_size {self.preview_size} may not exceed video_size "
                    f"{self.video_size} (picamera2's lores stream is no larger than main)"
                )

    def configuration(self, camera: Any) -> Any:
        """picamera2's video configuration for these settings."""
        lores = None
        if self.preview_size is not None:
            lores = {"size": tuple(self.preview_size), "format": "YUV420"}
        return camera.create_video_configuration(
            main={"size": tuple(self.video_size)},
            lores=lores,
            controls={"FrameRate": float(self.fps)},
        )


def lores_grey(yuv: npt.ArrayLike, width: int, height: int) -> npt.NDArray[np.uint8]:
    """The grey picture (the Y plane, ``height`` x ``width``) of a YUV420 array as
    ``capture_array`` returns it: ``height * 3 // 2`` rows of ``stride >= width`` bytes."""
    array = np.asarray(yuv)
    rows = height * 3 // 2
    if array.dtype != np.uint8 or array.ndim != 2 or array.shape[0] < rows:
        raise DeviceError(
            "camera",
            f"lores frame is {array.dtype} {array.shape}, expected uint8 YUV420 of at least "
            f"{rows} rows x {width} columns for {width}x{height}",
            where=WHERE,
        )
    if array.shape[1] < width:
        raise DeviceError(
            "camera",
            f"lores frame has {array.shape[1]} columns, fewer than its width {width}",
            where=WHERE,
        )
    return np.ascontiguousarray(array[:height, :width])


class SharedPicamera:
    """The robot's one ``Picamera2``, opened for its first user, closed after its last.

    picamera2 is imported at the first open. Every method blocks on the camera; all are
    thread-safe.
    """

    def __init__(self, settings: PicameraSettings | None = None, *, camera_num: int = 0) -> None:
        self._settings = settings or PicameraSettings()
        self._camera_num = camera_num
        self._camera: Any = None
        self._users: set[str] = set()
        self._encoders: list[Any] = []
        self._lock = threading.Lock()

    @property
    def settings(self) -> PicameraSettings:
        return self._settings

    @property
    def users(self) -> frozenset[str]:
        return frozenset(self._users)

    @property
    def picamera2(self) -> Any:
        """The running ``Picamera2`` (``None`` while nobody holds it)."""
        return self._camera

    def acquire(
        self, user: str, *, video_size: tuple[int, int] | None = None, fps: float | None = None
    ) -> None:
        """Hold the camera for ``user`` (again: no change), opening and starting it if it
        is closed. ``video_size``/``fps`` ask for other recording settings."""
        with self._lock:
            wanted = self._settings
            try:  # replace() checks them
                if video_size is not None:
                    wanted = replace(wanted, video_size=(int(video_size[0]), int(video_size[1])))
                if fps is not None:
                    wanted = replace(wanted, fps=float(fps))
            except ValueError as exc:
                raise DeviceError("camera", f"{user} asks for bad settings: {exc}") from None
            if self._camera is None:
                self._settings = wanted
                self._open()
            elif wanted != self._settings:
                self._reconfigure(wanted, user)
            self._users.add(user)

    def release(self, user: str) -> None:
        """``user`` is done; the last one's release stops and closes the camera."""
        with self._lock:
            self._users.discard(user)
            if self._users or self._camera is None:
                return
            camera, self._camera = self._camera, None
            self._encoders.clear()
            try:
                camera.stop()
                camera.close()
            except Exception as exc:  # picamera2 raises RuntimeError and libcamera errors
                raise DeviceError("camera", f"cannot close: {exc}", where=WHERE) from None

    def capture_lores(self) -> npt.NDArray[np.uint8]:
        """The next preview frame, grey, ``preview_size`` (as libcamera set it)."""
        with self._lock:
            camera = self._running()
            if self._settings.preview_size is None:
                raise DeviceError("camera", "configured without a preview stream", where=WHERE)
            try:
                yuv = camera.capture_array("lores")
                width, height = camera.stream_configuration("lores")["size"]
            except Exception as exc:
                raise DeviceError("camera", f"cannot capture: {exc}", where=WHERE) from None
            return lores_grey(yuv, int(width), int(height))

    def start_encoder(self, encoder: Any, output: Any) -> None:
        """Attach ``encoder`` (writing to ``output``) to the running camera."""
        with self._lock:
            self._running().start_encoder(encoder, output)
            self._encoders.append(encoder)

    def stop_encoder(self, encoder: Any) -> None:
        with self._lock:
            if encoder in self._encoders:
                self._encoders.remove(encoder)
            self._running().stop_encoder(encoder)

    def _running(self) -> Any:
        if self._camera is None:
            raise DeviceError("camera", "device is not open", where=WHERE)
        return self._camera

    def _open(self) -> None:
        try:
            from picamera2 import Picamera2  # type: ignore[import-not-found]
        except ImportError:
            raise DeviceError(
                "camera", "picamera2 is not installed (it exists only on the robot)"
            ) from None
        camera = None
        try:
            camera = Picamera2(self._camera_num)
            camera.configure(self._settings.configuration(camera))
            camera.start()
        except Exception as exc:  # picamera2 raises RuntimeError and libcamera errors
            if camera is not None:  # already failing: the first error is the one to report
                with contextlib.suppress(Exception):
                    camera.close()
            raise DeviceError("camera", f"cannot start: {exc}", where=WHERE) from None
        self._camera = camera

    def _reconfigure(self, wanted: PicameraSettings, user: str) -> None:
        if self._encoders:
            raise DeviceError(
                "camera",
                f"{user} asks for {wanted}, but the camera records with {self._settings}",
                where=WHERE,
            )
        camera = self._camera
        try:
            camera.stop()
            camera.configure(wanted.configuration(camera))
            camera.start()
        except Exception as exc:
            with contextlib.suppress(Exception):  # back to the settings it ran with
                camera.configure(self._settings.configuration(camera))
                camera.start()
            raise DeviceError("camera", f"cannot reconfigure: {exc}", where=WHERE) from None
        self._settings = wanted


class PiCamera(Camera):
    """Grey preview frames at ``rate_hz`` from the lores stream of the shared camera
    (the H.264 recording is the camera task's, on :attr:`shared_camera`)."""

    USER = "preview"

    def __init__(
        self,
        clock: Clock,
        *,
        rate_hz: float,
        size: tuple[int, int] = (160, 120),
        shared: SharedPicamera | None = None,
    ):
        self._clock = clock
        self._period_s = 1.0 / rate_hz
        self._shared = shared or SharedPicamera(PicameraSettings(preview_size=size))
        if self._shared.settings.preview_size is None:
            raise ValueError("the preview driver needs a camera with a preview_size")
        self._open = False
        self._index = 0
        self._next_s = 0.0

    @property
    def shared_camera(self) -> SharedPicamera:
        """The camera's owner, for the recorder to attach its encoder to."""
        return self._shared

    def identity(self) -> str:
        return "PiCamera (picamera2)"

    async def open(self) -> None:
        await asyncio.to_thread(self._shared.acquire, self.USER)
        self._open = True
        self._next_s = self._clock.now()

    async def close(self) -> None:
        if not self._open:
            return
        self._open = False
        await asyncio.to_thread(self._shared.release, self.USER)

    async def read(self) -> CameraFrame:
        if not self._open:
            raise DeviceError("camera", "device is not open")
        self._next_s += self._period_s
        await self._clock.sleep_until(self._next_s)
        grey = await asyncio.to_thread(self._shared.capture_lores)
        self._index += 1
        return CameraFrame(self._clock.now(), self._index, grey)
