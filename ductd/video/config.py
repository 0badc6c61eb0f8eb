"""``[video]`` in ``robot.toml``: where and how the camera task records."""

from __future__ import annotations

from pathlib import Path

from pydantic import BaseModel, ConfigDict, Field, field_validator


class VideoConfig(BaseModel):
    """The recording; whether there is a camera at all is ``[devices.camera] enabled``."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    dir: Path = Field(
        Path("/media/usb/ductd/video"),
        description="folder of the segments and index.csv (the USB drive on the robot); "
        "a relative path is taken from the config file's folder",
    )
    segment_s: float = Field(
        60.0, ge=5.0, le=3600.0, description="a new segment starts after this many seconds"
    )
    fps: float = Field(15.0, ge=1.0, le=30.0, description="H.264 frame rate on the robot")
    size: tuple[int, int] = Field(
        (640, 480), description="H.264 frame width and height in pixels, on the robot"
    )
    bitrate_bps: int = Field(
        1_500_000, ge=100_000, le=25_000_000, description="H.264 bit rate, on the robot"
    )
    keyframe_s: float = Field(
        1.0, ge=0.1, le=60.0, description="seconds between H.264 keyframes (segments cut there)"
    )
    sim_fps: float = Field(
        2.0, gt=0.0, le=10.0, description="frame rate of the simulation's synthetic recording"
    )

    @field_validator("size")
    @classmethod
    def _even_size(cls, size: tuple[int, int]) -> tuple[int, int]:
        width, height = size
        if not (64 <= width <= 1920 and 64 <= height <= 1080):
            raise ValueError("width must be 64-1920 and height 64-1080 pixels")
        if width % 2 or height % 2:
            raise ValueError("width and height must be even (H.264 4:2:0)")
        return size
