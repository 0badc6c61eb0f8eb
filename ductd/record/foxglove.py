"""Views of our messages in Foxglove's well-known schemas, so a recording opens as is.

Foxglove Studio recognises a channel by its schema name (``foxglove.LaserScan``, ...);
with the ``json`` message encoding the schema data is a JSON Schema. The schemas below
are built from the same small pieces Foxglove's own are (time, Vector3, Quaternion,
Pose) with Foxglove's exact field names; their optional provenance fields
(``message_id``, ``lineage``) are left out since nothing here fills them.

The converters are pure functions from one of our messages to a JSON-ready dict.
:class:`FoxgloveViews` adds the little state some views need: the latest odom pose (for
the ``map -> odom`` transform) and the trajectories drawn as ``foxglove.PosesInFrame``.

Frames: ``map`` (the start pose), ``odom`` (continuous odometry), ``base_link`` (the
robot, at the axle), ``laser`` (the scanner's mount); ``sim/base_link`` is the true pose
in simulation. A laser beam with no return (NaN for us) cannot be written in JSON and
Foxglove draws every range of a ``foxglove.LaserScan``: it is written as range 0 (a
point at the scanner, inside the robot) with intensity 0, every real return having
intensity 1.
"""

from __future__ import annotations

import base64
import json
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Final

import numpy as np
import numpy.typing as npt

from drivers.laser import LaserScan

from ..bus.messages import GroundTruthPose, LogEvent, PoseEstimateMessage, SimEventMessage
from ..bus.topics import OccupancyMap

JsonDict = dict[str, Any]

# --- the JSON schemas -----------------------------------------------------------------


def _number(description: str) -> JsonDict:
    return {"type": "number", "description": description}


def _object(title: str, description: str, properties: JsonDict, *, required: bool) -> JsonDict:
    schema: JsonDict = {
        "title": title,
        "description": description,
        "type": "object",
        "properties": properties,
    }
    if required:
        schema["required"] = list(properties)
    return schema


def _time(description: str) -> JsonDict:
    return {
        "type": "object",
        "title": "time",
        "description": description,
        "properties": {
            "sec": {"type": "integer", "minimum": 0},
            "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999},
        },
    }


def _vector3(description: str) -> JsonDict:
    props = {axis: _number(f"{axis} coordinate length") for axis in "xyz"}
    return _object("foxglove.Vector3", description, props, required=True)


def _quaternion(description: str) -> JsonDict:
    props = {axis: _number(f"{axis} value") for axis in "xyzw"}
    return _object("foxglove.Quaternion", description, props, required=True)


def _pose(description: str) -> JsonDict:
    props = {
        "position": _vector3("Point denoting position in 3D space"),
        "orientation": _quaternion("Quaternion denoting orientation in 3D space"),
    }
    return _object("foxglove.Pose", description, props, required=True)


def _enum(title: str, description: str, names: Sequence[str]) -> JsonDict:
    return {
        "title": title,
        "description": description,
        "oneOf": [{"title": name, "const": value} for value, name in enumerate(names)],
    }


def _message(
    title: str, description: str, properties: JsonDict, required: Sequence[str]
) -> JsonDict:
    return {
        "title": title,
        "description": description,
        "type": "object",
        "properties": properties,
        "required": list(required),
    }


#: foxglove.NumericType by value
NUMERIC_TYPES: Final[tuple[str, ...]] = (
    *("UNKNOWN", "UINT8", "INT8", "UINT16", "INT16"),
    *("UINT32", "INT32", "FLOAT32", "FLOAT64"),
)
INT8: Final = NUMERIC_TYPES.index("INT8")
LOG_LEVELS: Final = ("UNKNOWN", "DEBUG", "INFO", "WARNING", "ERROR", "FATAL")

LASER_SCAN = "foxglove.LaserScan"
GRID = "foxglove.Grid"
POSE_IN_FRAME = "foxglove.PoseInFrame"
POSES_IN_FRAME = "foxglove.PosesInFrame"
FRAME_TRANSFORM = "foxglove.FrameTransform"
LOG = "foxglove.Log"

SCHEMAS: Final[dict[str, JsonDict]] = {
    LASER_SCAN: _message(
        LASER_SCAN,
        "A single scan from a planar laser range-finder",
        {
            "timestamp": _time("Timestamp of scan"),
            "frame_id": {"type": "string", "description": "Frame of reference"},
            "pose": _pose("Origin of scan relative to frame of reference"),
            "start_angle": _number("Bearing of first point, in radians"),
            "end_angle": _number("Bearing of last point, in radians"),
            "ranges": {
                "type": "array",
                "items": {"type": "number"},
                "description": "Distance of detections from origin",
            },
            "intensities": {
                "type": "array",
                "items": {"type": "number"},
                "description": "Intensity of detections",
            },
        },
        ("timestamp", "frame_id", "pose", "start_angle", "end_angle", "ranges", "intensities"),
    ),
    GRID: _message(
        GRID,
        "A 2D grid of data",
        {
            "timestamp": _time("Timestamp of grid"),
            "frame_id": {"type": "string", "description": "Frame of reference"},
            "pose": _pose("Origin of grid's corner relative to frame of reference"),
            "column_count": {"type": "integer", "minimum": 0, "description": "Number of columns"},
            "cell_size": _object(
                "foxglove.Vector2",
                "Size of single grid cell along x and y axes, relative to `pose`",
                {"x": _number("x coordinate length"), "y": _number("y coordinate length")},
                required=True,
            ),
            "row_stride": {"type": "integer", "minimum": 0, "description": "Bytes between rows"},
            "cell_stride": {"type": "integer", "minimum": 0, "description": "Bytes between cells"},
            "fields": {
                "type": "array",
                "description": "Fields in `data`",
                "items": _object(
                    "foxglove.PackedElementField",
                    "A field present within each element in a byte array of packed elements.",
                    {
                        "name": {"type": "string", "description": "Name of the field"},
                        "offset": {"type": "integer", "minimum": 0, "description": "Byte offset"},
                        "type": _enum(
                            "foxglove.NumericType", "Type of data in the field", NUMERIC_TYPES
                        ),
                    },
                    required=True,
                ),
            },
            "data": {
                "type": "string",
                "contentEncoding": "base64",
                "description": "Grid cell data, interpreted using `fields`, in row-major order",
            },
        },
        (
            "timestamp",
            "frame_id",
            "pose",
            "column_count",
            "cell_size",
            "row_stride",
            "cell_stride",
            "fields",
            "data",
        ),
    ),
    POSE_IN_FRAME: _message(
        POSE_IN_FRAME,
        "A timestamped pose for an object or reference frame in 3D space",
        {
            "timestamp": _time("Timestamp of pose"),
            "frame_id": {"type": "string", "description": "Frame of reference for pose"},
            "pose": _pose("Pose in 3D space"),
        },
        ("timestamp", "frame_id", "pose"),
    ),
    POSES_IN_FRAME: _message(
        POSES_IN_FRAME,
        "An array of timestamped poses for an object or reference frame in 3D space",
        {
            "timestamp": _time("Timestamp of pose"),
            "frame_id": {"type": "string", "description": "Frame of reference for poses"},
            "poses": {
                "type": "array",
                "items": _pose("A position and orientation in 3D space"),
                "description": "Poses in 3D space",
            },
        },
        ("timestamp", "frame_id", "poses"),
    ),
    FRAME_TRANSFORM: _message(
        FRAME_TRANSFORM,
        "A transform between two reference frames in 3D space",
        {
            "timestamp": _time("Timestamp of transform"),
            "parent_frame_id": {"type": "string", "description": "Name of the parent frame"},
            "child_frame_id": {"type": "string", "description": "Name of the child frame"},
            "translation": _vector3("Position of the child frame's origin in the parent"),
            "rotation": _quaternion("Orientation of the child frame in the parent frame"),
        },
        ("timestamp", "parent_frame_id", "child_frame_id", "translation", "rotation"),
    ),
    LOG: _message(
        LOG,
        "A log message",
        {
            "timestamp": _time("Timestamp of log message"),
            "level": _enum("foxglove.LogLevel", "Log level", LOG_LEVELS),
            "message": {"type": "string", "description": "Log message"},
            "name": {"type": "string", "description": "Process or node name"},
            "file": {"type": "string", "description": "Filename"},
            "line": {"type": "integer", "minimum": 0, "description": "Line number in the file"},
        },
        ("timestamp", "level", "message", "name", "file", "line"),
    ),
}


def schema_bytes(name: str) -> bytes:
    """The schema as written in the MCAP schema record (compact JSON)."""
    return json.dumps(SCHEMAS[name], separators=(",", ":")).encode()


#: What ``json.dumps(message, separators=(",", ":"), allow_nan=False)`` builds per call.
_ENCODER = json.JSONEncoder(separators=(",", ":"), allow_nan=False)


def encode(message: JsonDict) -> bytes:
    """Compact JSON; refuses NaN and infinities (not JSON), which no converter produces."""
    return _ENCODER.encode(message).encode()


# --- converters: one of our messages -> a Foxglove message ------------------------------

FRAME_MAP = "map"
FRAME_ODOM = "odom"
FRAME_BASE = "base_link"
FRAME_LASER = "laser"
FRAME_SIM_BASE = "sim/base_link"


def timestamp(stamp_s: float) -> JsonDict:
    """``{sec, nsec}`` of a time in seconds (clamped at 0: Foxglove's time is unsigned)."""
    total_ns = max(0, round(stamp_s * 1e9)) if math.isfinite(stamp_s) else 0
    sec, nsec = divmod(total_ns, 1_000_000_000)
    return {"sec": sec, "nsec": nsec}


def yaw_quaternion(yaw_rad: float) -> JsonDict:
    half = 0.5 * yaw_rad
    return {"x": 0.0, "y": 0.0, "z": math.sin(half), "w": math.cos(half)}


def pose_2d(x_m: float, y_m: float, yaw_rad: float) -> JsonDict:
    return {"position": {"x": x_m, "y": y_m, "z": 0.0}, "orientation": yaw_quaternion(yaw_rad)}


def laser_scan(scan: LaserScan, laser_pose: tuple[float, float, float]) -> bytes:
    """A scan in ``base_link``, the laser at its mounting pose ``(x_m, y_m, yaw_rad)``.

    Already JSON: the ranges are written as whole millimetres with an exponent
    (``1584e-3``, the URG-04LX's own resolution), which costs a third of formatting
    floats for the 682 beams ten times a second.
    """
    ranges = np.asarray(scan.ranges_m, dtype=np.float64)
    valid = np.isfinite(ranges)
    n = int(ranges.size)
    head = {
        "timestamp": timestamp(scan.stamp_s),
        "frame_id": FRAME_BASE,
        "pose": pose_2d(*laser_pose),
        "start_angle": scan.angle_min_rad,
        "end_angle": scan.angle_min_rad + max(n - 1, 0) * scan.angle_increment_rad,
    }
    mm = np.rint(np.where(valid, ranges, 0.0) * 1000.0).astype(np.int64)
    return b"".join(
        (
            encode(head)[:-1],
            b',"ranges":[',
            millimetres_json(mm),
            b'],"intensities":[',
            flags_json(valid),
            b"]}",
        )
    )


def _digit_table(limit: int) -> npt.NDArray[np.uint32]:
    """For each value below ``limit`` (10**4), its decimal digits right-aligned in four
    bytes, the unused leading bytes 0 (a byte no digit has), read as one uint32."""
    values = np.arange(limit, dtype=np.int64)
    columns = (values[:, None] // np.array([1000, 100, 10, 1])) % 10 + ord("0")
    digits = 1 + (values >= 10) + (values >= 100) + (values >= 1000)
    columns[np.arange(4)[None, :] < (4 - digits)[:, None]] = 0
    return np.ascontiguousarray(columns, dtype=np.uint8).view(np.uint32).ravel()


#: Up to this many millimetres (10 m, beyond any scanner here) the table path is taken.
_TABLE_LIMIT = 10_000
_DIGITS = _digit_table(_TABLE_LIMIT)
_MM_SUFFIX = np.frombuffer(b"e-3,", dtype=np.uint32)[0]


def millimetres_json(mm: npt.NDArray[np.int64]) -> bytes:
    """``b"1584e-3,0e-3,..."``: the values joined, each ``str(v) + "e-3"``.

    The same bytes as ``"e-3,".join(map(str, mm)) + "e-3"``, built from a table of
    digits with a few array operations instead of formatting 682 Python ints (values
    outside 0..9999, which no scan of ours has, take that plain way).
    """
    n = int(mm.size)
    if n == 0:
        return b""
    if int(mm.min()) < 0 or int(mm.max()) >= _TABLE_LIMIT:
        return ("e-3,".join(map(str, mm.tolist())) + "e-3").encode()
    rows = np.empty((n, 2), dtype=np.uint32)  # per value: 4 digit bytes, then "e-3,"
    rows[:, 0] = _DIGITS[mm]
    rows[:, 1] = _MM_SUFFIX
    flat = rows.view(np.uint8).ravel()
    return flat[flat != 0][:-1].tobytes()  # the padding dropped, and the last ","


def flags_json(flags: npt.NDArray[np.bool_]) -> bytes:
    """``b"1,0,1,..."``: one digit per flag, the same bytes as
    ``",".join("1" if v else "0" for v in flags)``."""
    n = int(flags.size)
    if n == 0:
        return b""
    out = np.full(2 * n - 1, ord(","), dtype=np.uint8)
    out[0::2] = np.where(flags, ord("1"), ord("0"))
    return out.tobytes()


def grid(occupancy: OccupancyMap, frame_id: str = FRAME_MAP) -> JsonDict:
    """The trinary map as an INT8 ``occupancy`` field: -1 unknown, 0 free, 100 occupied.

    Row 0 of our cells is the lowest y, as Foxglove's rows (from the grid's corner along
    +y), so the bytes go as they are.
    """
    cells = np.ascontiguousarray(occupancy.cells, dtype=np.int8)
    return {
        "timestamp": timestamp(occupancy.stamp_s),
        "frame_id": frame_id,
        "pose": pose_2d(occupancy.origin_x_m, occupancy.origin_y_m, 0.0),
        "column_count": occupancy.width,
        "cell_size": {"x": occupancy.resolution_m, "y": occupancy.resolution_m},
        "row_stride": occupancy.width,
        "cell_stride": 1,
        "fields": [{"name": "occupancy", "offset": 0, "type": INT8}],
        "data": base64.b64encode(cells.tobytes()).decode("ascii"),
    }


def pose_in_frame(
    stamp_s: float, x_m: float, y_m: float, yaw_rad: float, frame_id: str
) -> JsonDict:
    return {
        "timestamp": timestamp(stamp_s),
        "frame_id": frame_id,
        "pose": pose_2d(x_m, y_m, yaw_rad),
    }


def poses_in_frame(stamp_s: float, poses: npt.NDArray[np.float64], frame_id: str) -> JsonDict:
    """``poses`` ``(n, 3)``: x_m, y_m, yaw_rad."""
    half = 0.5 * poses[:, 2]
    qz, qw = np.sin(half), np.cos(half)
    return {
        "timestamp": timestamp(stamp_s),
        "frame_id": frame_id,
        "poses": [
            {
                "position": {"x": x, "y": y, "z": 0.0},
                "orientation": {"x": 0.0, "y": 0.0, "z": z, "w": w},
            }
            for x, y, z, w in zip(
                poses[:, 0].tolist(), poses[:, 1].tolist(), qz.tolist(), qw.tolist(), strict=True
            )
        ],
    }


def frame_transform(
    stamp_s: float, parent: str, child: str, x_m: float, y_m: float, yaw_rad: float
) -> JsonDict:
    """``child``'s origin and orientation in ``parent``."""
    return {
        "timestamp": timestamp(stamp_s),
        "parent_frame_id": parent,
        "child_frame_id": child,
        "translation": {"x": x_m, "y": y_m, "z": 0.0},
        "rotation": yaw_quaternion(yaw_rad),
    }


def map_to_odom(
    map_pose: tuple[float, float, float], odom_pose: tuple[float, float, float]
) -> tuple[float, float, float]:
    """The ``odom`` frame in ``map``, from base_link's pose in each: ``map ⊕ ⊖odom``."""
    mx, my, myaw = map_pose
    ox, oy, oyaw = odom_pose
    yaw = myaw - oyaw
    c, s = math.cos(yaw), math.sin(yaw)
    return mx - (c * ox - s * oy), my - (s * ox + c * oy), math.atan2(math.sin(yaw), math.cos(yaw))


_LEVELS = {"info": LOG_LEVELS.index("INFO"), "warning": LOG_LEVELS.index("WARNING")}
_LEVELS["error"] = LOG_LEVELS.index("ERROR")


def log_event(event: LogEvent) -> JsonDict:
    return {
        "timestamp": timestamp(event.stamp_s),
        "level": _LEVELS[event.level],
        "message": event.message,
        "name": event.source,
        "file": "",
        "line": 0,
    }


def sim_event_log(event: SimEventMessage) -> JsonDict:
    detail = f" ({event.detail})" if event.detail else ""
    return {
        "timestamp": timestamp(event.stamp_s),
        "level": LOG_LEVELS.index("WARNING"),
        "message": f"{event.kind} #{event.count} at ({event.x_m:.3f}, {event.y_m:.3f}) m{detail}",
        "name": "sim",
        "file": "",
        "line": 0,
    }


# --- the stateful part ------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class View:
    """One Foxglove message to record: its channel topic, schema name and JSON bytes."""

    channel: str
    schema: str
    body: bytes


def _view(channel: str, schema: str, message: JsonDict) -> View:
    return View(channel, schema, encode(message))


@dataclass
class PathTrace:
    """A trajectory, kept at ``min_step_m`` spacing, drawn every ``period_s`` of its stamps."""

    frame_id: str
    min_step_m: float = 0.05
    max_points: int = 2000
    period_s: float = 2.0
    _poses: list[tuple[float, float, float]] = field(default_factory=list)
    _last_emit_s: float = -math.inf

    def add(self, stamp_s: float, x_m: float, y_m: float, yaw_rad: float) -> JsonDict | None:
        if (
            not self._poses
            or math.hypot(x_m - self._poses[-1][0], y_m - self._poses[-1][1]) >= self.min_step_m
        ):
            self._poses.append((x_m, y_m, yaw_rad))
            if len(self._poses) > self.max_points:
                del self._poses[: len(self._poses) - self.max_points]
        if stamp_s - self._last_emit_s < self.period_s:
            return None
        self._last_emit_s = stamp_s
        return poses_in_frame(stamp_s, np.array(self._poses, dtype=np.float64), self.frame_id)


class FoxgloveViews:
    """The Foxglove messages that one of our decoded messages gives, by topic name."""

    def __init__(self, laser_pose: tuple[float, float, float] = (0.05, 0.0, 0.0)) -> None:
        self.laser_pose = laser_pose
        self._odom: tuple[float, float, float] | None = None
        self._path = PathTrace(FRAME_MAP)
        self._true_path = PathTrace(FRAME_MAP)

    def views(self, topic: str, message: Any) -> list[View]:
        if topic == "scan" and isinstance(message, LaserScan):
            return [
                View("/foxglove/scan", LASER_SCAN, laser_scan(message, self.laser_pose)),
                _view(
                    "/foxglove/tf",
                    FRAME_TRANSFORM,
                    frame_transform(message.stamp_s, FRAME_BASE, FRAME_LASER, *self.laser_pose),
                ),
            ]
        if topic == "map" and isinstance(message, OccupancyMap):
            return [_view("/foxglove/map", GRID, grid(message))]
        if topic == "odom" and isinstance(message, PoseEstimateMessage):
            return self._odom_views(message)
        if topic == "pose" and isinstance(message, PoseEstimateMessage):
            return self._pose_views(message)
        if topic == "sim/pose" and isinstance(message, GroundTruthPose):
            return self._true_pose_views(message)
        if topic == "events" and isinstance(message, LogEvent):
            return [_view("/foxglove/log", LOG, log_event(message))]
        if topic == "sim/events" and isinstance(message, SimEventMessage):
            return [_view("/foxglove/log", LOG, sim_event_log(message))]
        return []

    def _odom_views(self, m: PoseEstimateMessage) -> list[View]:
        self._odom = (m.x_m, m.y_m, m.yaw_rad)
        return [
            _view(
                "/foxglove/odom", POSE_IN_FRAME, pose_in_frame(m.stamp_s, *self._odom, FRAME_ODOM)
            ),
            _view(
                "/foxglove/tf",
                FRAME_TRANSFORM,
                frame_transform(m.stamp_s, FRAME_ODOM, FRAME_BASE, *self._odom),
            ),
        ]

    def _pose_views(self, m: PoseEstimateMessage) -> list[View]:
        pose = (m.x_m, m.y_m, m.yaw_rad)
        out = [_view("/foxglove/pose", POSE_IN_FRAME, pose_in_frame(m.stamp_s, *pose, FRAME_MAP))]
        if self._odom is not None:
            out.append(
                _view(
                    "/foxglove/tf",
                    FRAME_TRANSFORM,
                    frame_transform(
                        m.stamp_s, FRAME_MAP, FRAME_ODOM, *map_to_odom(pose, self._odom)
                    ),
                )
            )
        path = self._path.add(m.stamp_s, *pose)
        if path is not None:
            out.append(_view("/foxglove/path", POSES_IN_FRAME, path))
        return out

    def _true_pose_views(self, m: GroundTruthPose) -> list[View]:
        pose = (m.x_m, m.y_m, m.yaw_rad)
        out = [
            _view("/foxglove/sim/pose", POSE_IN_FRAME, pose_in_frame(m.stamp_s, *pose, FRAME_MAP)),
            _view(
                "/foxglove/tf",
                FRAME_TRANSFORM,
                frame_transform(m.stamp_s, FRAME_MAP, FRAME_SIM_BASE, *pose),
            ),
        ]
        path = self._true_path.add(m.stamp_s, *pose)
        if path is not None:
            out.append(_view("/foxglove/sim/path", POSES_IN_FRAME, path))
        return out
