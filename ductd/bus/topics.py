"""Every topic of the bus: its key under ``duct/<robot_id>/`` and its message codec.

Sensor samples travel as the drivers' own sample types, packed in binary; everything else
is JSON. ``cmd/...`` topics are the only ones a remote peer may write.
"""

from __future__ import annotations

import math
import operator
import struct
from dataclasses import dataclass
from typing import Any, Generic, TypeVar

import numpy as np
import numpy.typing as npt

from drivers.battery import BatteryState
from drivers.bumper import BumperState
from drivers.camera import CameraFrame
from drivers.ceiling import CeilingRange
from drivers.encoders import EncoderSample
from drivers.floor import FloorRange
from drivers.imu import ImuSample
from drivers.laser import LaserScan
from drivers.servo import ServoState

from .codec import Codec, MessageError, json_codec, struct_codec
from .messages import (
    ClockTick,
    DaemonStatus,
    GroundTruthPose,
    LogEvent,
    MissionState,
    MotorState,
    PoseEstimateMessage,
    SimEventMessage,
    VelocityCommand,
)

T = TypeVar("T")

ROOT = "duct"


@dataclass(frozen=True)
class Topic(Generic[T]):
    name: str  # the key after duct/<robot_id>/
    codec: Codec[T]

    def key(self, robot_id: str) -> str:
        return f"{ROOT}/{robot_id}/{self.name}"

    @property
    def is_command(self) -> bool:
        return self.name.startswith("cmd/")


def _none_to_nan(value: float | None) -> float:
    return math.nan if value is None else value


def _nan_to_none(value: float) -> float | None:
    return None if math.isnan(value) else value


# --- binary sensor codecs ----------------------------------------------------------

_SCAN_HEADER = struct.Struct("<dddddqI")
_SCAN_SCHEMA = "duct.LaserScan/v1"
MAX_BEAMS = 100_000


def _encode_scan(scan: LaserScan) -> bytes:
    ranges = np.ascontiguousarray(scan.ranges_m, dtype="<f4")
    header = _SCAN_HEADER.pack(
        scan.stamp_s,
        scan.angle_min_rad,
        scan.angle_increment_rad,
        scan.range_min_m,
        scan.range_max_m,
        scan.device_stamp_ms,
        ranges.size,
    )
    return header + ranges.tobytes()


def _decode_scan(payload: bytes) -> LaserScan:
    if len(payload) < _SCAN_HEADER.size:
        raise MessageError(f"{_SCAN_SCHEMA}: {len(payload)} bytes, shorter than its header")
    stamp, a_min, a_inc, r_min, r_max, dev_ms, n = _SCAN_HEADER.unpack_from(payload)
    if n > MAX_BEAMS or len(payload) != _SCAN_HEADER.size + 4 * n:
        raise MessageError(
            f"{_SCAN_SCHEMA}: header says {n} beams, payload holds "
            f"{(len(payload) - _SCAN_HEADER.size) / 4:g}"
        )
    if not all(math.isfinite(v) for v in (stamp, a_min, a_inc, r_min, r_max)):
        raise MessageError(f"{_SCAN_SCHEMA}: non-finite header field")
    ranges = np.frombuffer(payload, dtype="<f4", offset=_SCAN_HEADER.size).astype(np.float32)
    return LaserScan(stamp, a_min, a_inc, r_min, r_max, ranges, dev_ms)


SCAN_CODEC: Codec[LaserScan] = Codec(_SCAN_SCHEMA, True, _encode_scan, _decode_scan)

_FRAME_HEADER = struct.Struct("<dIHH")
_FRAME_SCHEMA = "duct.CameraFrame/v1"


def _encode_frame(frame: CameraFrame) -> bytes:
    h, w = frame.pixels.shape
    return _FRAME_HEADER.pack(frame.stamp_s, frame.index, w, h) + frame.pixels.tobytes()


def _decode_frame(payload: bytes) -> CameraFrame:
    if len(payload) < _FRAME_HEADER.size:
        raise MessageError(f"{_FRAME_SCHEMA}: {len(payload)} bytes, shorter than its header")
    stamp, index, w, h = _FRAME_HEADER.unpack_from(payload)
    if len(payload) != _FRAME_HEADER.size + w * h:
        raise MessageError(f"{_FRAME_SCHEMA}: header says {w}x{h} pixels, size disagrees")
    pixels = np.frombuffer(payload, np.uint8, offset=_FRAME_HEADER.size).reshape(h, w).copy()
    return CameraFrame(stamp, index, pixels)


FRAME_CODEC: Codec[CameraFrame] = Codec(_FRAME_SCHEMA, True, _encode_frame, _decode_frame)


@dataclass(frozen=True)
class OccupancyMap:
    """``map``: the trinary occupancy grid, like ROS ``nav_msgs/OccupancyGrid``.

    ``cells[row, col]`` (int8): -1 unknown, 0 free, 100 occupied; row 0 is the lowest y;
    cell ``[0, 0]`` has its lower-left corner at ``(origin_x_m, origin_y_m)`` in ``map``.
    """

    stamp_s: float
    resolution_m: float
    origin_x_m: float
    origin_y_m: float
    cells: npt.NDArray[np.int8]  # (height, width)

    @property
    def width(self) -> int:
        return int(self.cells.shape[1])

    @property
    def height(self) -> int:
        return int(self.cells.shape[0])


_MAP_HEADER = struct.Struct("<ddddII")
_MAP_SCHEMA = "duct.OccupancyMap/v1"
MAX_MAP_CELLS = 64_000_000
_MAP_VALUES = np.array([-1, 0, 100], dtype=np.int8)


def _encode_map(grid: OccupancyMap) -> bytes:
    cells = np.ascontiguousarray(grid.cells, dtype=np.int8)
    if cells.ndim != 2:
        raise ValueError(f"{_MAP_SCHEMA}: cells must be 2-D, got shape {cells.shape}")
    height, width = cells.shape
    header = _MAP_HEADER.pack(
        grid.stamp_s, grid.resolution_m, grid.origin_x_m, grid.origin_y_m, width, height
    )
    return header + cells.tobytes()


def _decode_map(payload: bytes) -> OccupancyMap:
    if len(payload) < _MAP_HEADER.size:
        raise MessageError(f"{_MAP_SCHEMA}: {len(payload)} bytes, shorter than its header")
    stamp, res, ox, oy, width, height = _MAP_HEADER.unpack_from(payload)
    cells = width * height
    if cells > MAX_MAP_CELLS or len(payload) != _MAP_HEADER.size + cells:
        raise MessageError(
            f"{_MAP_SCHEMA}: header says {width}x{height} cells, payload holds "
            f"{len(payload) - _MAP_HEADER.size}"
        )
    if not all(math.isfinite(v) for v in (stamp, res, ox, oy)):
        raise MessageError(f"{_MAP_SCHEMA}: non-finite header field")
    if not res > 0.0:
        raise MessageError(f"{_MAP_SCHEMA}: resolution must be positive, got {res}")
    values = np.frombuffer(payload, dtype=np.int8, offset=_MAP_HEADER.size)
    if not np.all(np.isin(values, _MAP_VALUES)):
        raise MessageError(f"{_MAP_SCHEMA}: cell values must be -1, 0 or 100")
    return OccupancyMap(stamp, res, ox, oy, values.reshape(height, width).copy())


MAP_CODEC: Codec[OccupancyMap] = Codec(_MAP_SCHEMA, True, _encode_map, _decode_map)


def _fields(*names: str) -> Any:
    """The named attributes of a message, as a tuple (``operator.attrgetter``)."""
    if len(names) == 1:
        return lambda message: (getattr(message, names[0]),)
    return operator.attrgetter(*names)


ENCODER_CODEC = struct_codec(
    "EncoderSample",
    "dqqqq",
    _fields("stamp_s", "left_delta", "right_delta", "left_total", "right_total"),
    lambda f: EncoderSample(*f),
)
IMU_CODEC = struct_codec(
    "ImuSample",
    "d3d3dd",
    lambda m: (m.stamp_s, *m.accel_m_s2, *m.gyro_rad_s, m.temperature_c),
    lambda f: ImuSample(f[0], (f[1], f[2], f[3]), (f[4], f[5], f[6]), f[7]),
)
FLOOR_CODEC = struct_codec(
    "FloorRange",
    "ddi",
    lambda m: (m.stamp_s, _none_to_nan(m.range_m), m.status),
    lambda f: FloorRange(f[0], _nan_to_none(f[1]), f[2]),
)
CEILING_CODEC = struct_codec(
    "CeilingRange",
    "ddd",
    lambda m: (m.stamp_s, _none_to_nan(m.range_m), m.raw_v),
    lambda f: CeilingRange(f[0], _nan_to_none(f[1]), f[2]),
)
BUMPER_CODEC = struct_codec(
    "BumperState",
    "d??",
    lambda m: (m.stamp_s, *m.switches),
    lambda f: BumperState(f[0], (f[1], f[2])),
)
SERVO_CODEC = struct_codec(
    "ServoState", "ddd", _fields("stamp_s", "angle_rad", "target_rad"), lambda f: ServoState(*f)
)
BATTERY_CODEC = struct_codec(
    "BatteryState", "ddd", _fields("stamp_s", "voltage_v", "current_a"), lambda f: BatteryState(*f)
)

# --- the topics --------------------------------------------------------------------

SCAN = Topic("scan", SCAN_CODEC)
ENCODERS = Topic("encoders", ENCODER_CODEC)
IMU = Topic("imu", IMU_CODEC)
FLOOR = Topic("floor", FLOOR_CODEC)
CEILING = Topic("ceiling", CEILING_CODEC)
BUMPER = Topic("bumper", BUMPER_CODEC)
SERVO = Topic("arm", SERVO_CODEC)
BATTERY = Topic("battery", BATTERY_CODEC)
CAMERA = Topic("camera", FRAME_CODEC)
MAP = Topic("map", MAP_CODEC)
MOTORS = Topic("motors", json_codec(MotorState))
ODOM = Topic("odom", json_codec(PoseEstimateMessage))
POSE = Topic("pose", json_codec(PoseEstimateMessage))
STATUS = Topic("status", json_codec(DaemonStatus))
CLOCK = Topic("clock", json_codec(ClockTick))
EVENTS = Topic("events", json_codec(LogEvent))
MISSION = Topic("mission", json_codec(MissionState))
SIM_POSE = Topic("sim/pose", json_codec(GroundTruthPose))
SIM_EVENTS = Topic("sim/events", json_codec(SimEventMessage))
CMD_VEL = Topic("cmd/vel", json_codec(VelocityCommand))

ALL_TOPICS: tuple[Topic[Any], ...] = (
    SCAN,
    ENCODERS,
    IMU,
    FLOOR,
    CEILING,
    BUMPER,
    SERVO,
    BATTERY,
    CAMERA,
    MAP,
    MOTORS,
    ODOM,
    POSE,
    STATUS,
    CLOCK,
    EVENTS,
    MISSION,
    SIM_POSE,
    SIM_EVENTS,
    CMD_VEL,
)

BY_NAME: dict[str, Topic[Any]] = {t.name: t for t in ALL_TOPICS}


def topic_for_key(key: str) -> Topic[Any] | None:
    """The topic a full key ``duct/<robot_id>/<name>`` belongs to, if any."""
    parts = key.split("/", 2)
    if len(parts) < 3 or parts[0] != ROOT:
        return None
    return BY_NAME.get(parts[2])
