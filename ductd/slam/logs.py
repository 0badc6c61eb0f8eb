"""Readers for recorded laser logs: CARMEN (``FLASER``, ``ROBOTLASER1``) and Mines ParisTech.

Each reader yields ``Scan`` records (ranges in metres, NaN where there is no return, the
beam angles in the laser frame, the odometry pose of the robot, the laser's mounting
pose) and fills a ``LogReport``. A line that cannot be read (wrong field count, a field
that is not a number, a non-finite pose or timestamp, time going backwards, a truncated
last line) is skipped and recorded with its line number and the reason; non-finite or
negative ranges become "no return" and are counted. Nothing here raises on bad data:
only a missing file raises ``OSError``.

CARMEN lines (the robot pose fields are ignored; odometry comes from the odom fields):

    FLASER n r1..rn x y theta odom_x odom_y odom_theta ipc_timestamp hostname logger_timestamp
    ROBOTLASER1 laser_type start_angle fov angular_res max_range accuracy remission_mode
        n r1..rn m v1..vm laser_x laser_y laser_theta robot_x robot_y robot_theta
        tv rv forward_safety side_safety turn_axis ipc_timestamp hostname logger_timestamp

``FLASER`` beams are spread evenly over 180 degrees, from -90 to +90. The timestamp used
is ``ipc_timestamp`` (the one Kümmerle et al.'s relations files use).

Mines ParisTech (``mines-exp2.dat``), whitespace-separated: field 0 the timestamp in
microseconds, fields 2 and 3 the left and right wheel ticks (wheel angle in degrees =
ticks * 180 / 2000), fields 24..705 the 682 URG-04LX ranges in mm (0 = no return). The
URG-04LX measures steps 44..725 of 1024 per turn, step 384 straight ahead. Wheel radius
77 mm, half axle 165 mm, laser 145 mm ahead of the axle; odometry is integrated here.

Measured on ``mines-exp2.dat`` (the SLAM trajectory against the odometry): the robot
moves and turns twice as far as the textbook differential drive gives for those
figures (wheel distance = ticks x pi / 2000 x 0.077 m, turn = (right - left) / 0.33 m),
consistently in translation and rotation; the wheel distances are therefore scaled by
``MINES_ODOMETRY_SCALE`` = 2, which reproduces the formulas of the BreezySLAM rover these
logs come with (distance = r (a_l + a_r), turn = r (a_r - a_l) / half axle). With the
textbook scale the scan matcher finds 1.7 times the odometry's travel per scan and the
map does not close; with 2, the SLAM path is 1.005 times the odometry's and the total
turn 0.98 times.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import numpy.typing as npt

from .se2 import between, compose, wrap_angle

FloatArray = npt.NDArray[np.float64]

CARMEN_NO_RETURN_M = 80.0  # SICK logs write 81.91 m where nothing came back
MINES_RANGE_FIELDS = slice(24, 706)
MINES_MIN_FIELDS = 706
MINES_WHEEL_RADIUS_M = 0.077
MINES_HALF_AXLE_M = 0.165
MINES_LASER_OFFSET_M = 0.145
MINES_MIN_RANGE_M = 0.02  # URG-04LX: smaller values are error codes
MINES_MAX_RANGE_M = 5.6
MINES_ODOMETRY_SCALE = 2.0  # see the module docstring
URG_STEPS_PER_TURN = 1024
URG_FRONT_STEP = 384
URG_FIRST_STEP = 44
URG_LAST_STEP = 725
MAX_SKIPPED_KEPT = 1000  # line numbers remembered per report (the count is exact)


@dataclass(frozen=True, slots=True)
class Scan:
    stamp_s: float
    ranges_m: FloatArray  # (n,), NaN = no return
    angles_rad: FloatArray  # (n,), laser frame, counter-clockwise from the laser's x axis
    odom_pose: FloatArray  # (3,), robot odometry pose
    laser_pose: FloatArray  # (3,), laser in the robot frame
    max_range_m: float
    line_no: int

    def points_xy(self) -> FloatArray:
        """End points of the beams with a return, in the robot frame (k, 2)."""
        ok = np.isfinite(self.ranges_m)
        r, a = self.ranges_m[ok], self.angles_rad[ok] + self.laser_pose[2]
        lx, ly = self.laser_pose[0], self.laser_pose[1]
        return np.column_stack([lx + r * np.cos(a), ly + r * np.sin(a)])


@dataclass
class LogReport:
    path: str
    format: str = "unknown"
    lines: int = 0
    scans: int = 0
    skipped_count: int = 0
    skipped: list[tuple[int, str]] = field(default_factory=list)
    bad_ranges: int = 0  # non-finite or negative ranges, read as "no return"
    bad_range_lines: list[int] = field(default_factory=list)
    ignored_lines: int = 0  # comments and message types not used (ODOM, PARAM, ...)

    def skip(self, line_no: int, reason: str) -> None:
        self.skipped_count += 1
        if len(self.skipped) < MAX_SKIPPED_KEPT:
            self.skipped.append((line_no, reason))

    def note_bad_ranges(self, line_no: int, count: int) -> None:
        self.bad_ranges += count
        if len(self.bad_range_lines) < MAX_SKIPPED_KEPT:
            self.bad_range_lines.append(line_no)

    def summary(self, max_listed: int = 10) -> str:
        parts = [
            f"{self.path}: {self.format}, {self.lines} lines, {self.scans} scans read, "
            f"{self.skipped_count} lines skipped, {self.bad_ranges} bad ranges "
            f"(treated as no return) on {len(self.bad_range_lines)} lines"
        ]
        for line_no, reason in self.skipped[:max_listed]:
            parts.append(f"  line {line_no}: skipped: {reason}")
        if self.skipped_count > max_listed:
            parts.append(f"  ... and {self.skipped_count - max_listed} more skipped lines")
        if self.bad_range_lines:
            shown = ", ".join(str(n) for n in self.bad_range_lines[:max_listed])
            parts.append(f"  bad ranges on lines {shown}")
        return "\n".join(parts)


class LogFormatError(ValueError):
    """The file is not a log this module can read."""


def detect_format(path: Path | str) -> str:
    """``"carmen"`` or ``"mines"`` from the first data line; ``LogFormatError`` otherwise."""
    with open(path, encoding="utf-8", errors="replace") as handle:
        for line in handle:
            tokens = line.split()
            if not tokens or tokens[0].startswith("#"):
                continue
            if tokens[0] in ("FLASER", "ROBOTLASER1", "ODOM", "PARAM", "SYNC") or tokens[
                0
            ].startswith(("RAWLASER", "ROBOTLASER", "LASER", "RLASER")):
                return "carmen"
            if len(tokens) >= MINES_MIN_FIELDS and _is_number(tokens[0]):
                return "mines"
            raise LogFormatError(f"{path}: neither a CARMEN nor a Mines log: {line[:60]!r}")
    raise LogFormatError(f"{path}: no data lines")


def read_log(path: Path | str, report: LogReport | None = None) -> Iterator[Scan]:
    """Scans of a CARMEN or Mines log (format detected from its first data line)."""
    rep = report if report is not None else LogReport(str(path))
    fmt = detect_format(path)
    rep.format = fmt
    if fmt == "carmen":
        yield from read_carmen(path, rep)
    else:
        yield from read_mines(path, rep)


def _lines(path: Path | str, report: LogReport) -> Iterator[tuple[int, str, bool]]:
    """(line number, text, complete) for each line; the last is incomplete if truncated."""
    with open(path, encoding="utf-8", errors="replace") as handle:
        for line_no, line in enumerate(handle, start=1):
            report.lines = line_no
            yield line_no, line, line.endswith("\n")


# -- CARMEN --------------------------------------------------------------------------


def read_carmen(path: Path | str, report: LogReport | None = None) -> Iterator[Scan]:
    rep = report if report is not None else LogReport(str(path))
    rep.format = "carmen"
    angle_cache: dict[tuple[int, float, float], FloatArray] = {}
    last_stamp = -math.inf
    for line_no, line, complete in _lines(path, rep):
        tokens = line.split()
        if not tokens or tokens[0].startswith("#"):
            rep.ignored_lines += 1
            continue
        kind = tokens[0]
        if kind not in ("FLASER", "ROBOTLASER1"):
            rep.ignored_lines += 1
            continue
        try:
            parsed = _parse_flaser(tokens) if kind == "FLASER" else _parse_robotlaser(tokens)
        except (ValueError, IndexError) as exc:
            reason = str(exc) if complete else f"truncated line ({exc})"
            rep.skip(line_no, f"{kind}: {reason}")
            continue
        ranges, start, step, max_range, odom, laser, stamp = parsed
        if not (np.isfinite(odom).all() and np.isfinite(laser).all() and math.isfinite(stamp)):
            rep.skip(line_no, f"{kind}: non-finite pose or timestamp")
            continue
        if stamp < last_stamp:
            rep.skip(line_no, f"{kind}: timestamp {stamp} before the previous {last_stamp}")
            continue
        last_stamp = stamp
        angles = _beam_angles(angle_cache, ranges.size, start, step)
        ranges = _clean_ranges(ranges, 0.0, max_range, line_no, rep)
        rep.scans += 1
        yield Scan(stamp, ranges, angles, odom, laser, max_range, line_no)


def _beam_angles(
    cache: dict[tuple[int, float, float], FloatArray], n: int, start: float, step: float
) -> FloatArray:
    """Beam angles, shared between the scans of one laser (same count, start, step)."""
    key = (n, start, step)
    if key not in cache:
        cache[key] = np.asarray(start + step * np.arange(n), dtype=np.float64)
    return cache[key]


_ParsedLaser = tuple[FloatArray, float, float, float, FloatArray, FloatArray, float]


def _parse_flaser(tokens: list[str]) -> _ParsedLaser:
    n = int(tokens[1])
    if n <= 1 or len(tokens) != n + 11:
        raise ValueError(f"expected {n + 11} fields for {n} ranges, got {len(tokens)}")
    ranges = np.array(tokens[2 : 2 + n], dtype=np.float64)
    rest = np.array(tokens[2 + n : 2 + n + 7], dtype=np.float64)
    odom = rest[3:6]
    stamp = float(rest[6])
    step = math.pi / (n - 1)
    return ranges, -math.pi / 2.0, step, CARMEN_NO_RETURN_M, odom, np.zeros(3), stamp


def _parse_robotlaser(tokens: list[str]) -> _ParsedLaser:
    start, _fov, step, max_range = (float(t) for t in tokens[2:6])
    n = int(tokens[8])
    ranges = np.array(tokens[9 : 9 + n], dtype=np.float64)
    m = int(tokens[9 + n])
    tail = 10 + n + m
    if n <= 0 or m < 0 or len(tokens) != tail + 14:
        raise ValueError(f"expected {tail + 14} fields for {n} ranges, got {len(tokens)}")
    values = np.array(tokens[tail : tail + 6], dtype=np.float64)
    laser_world, robot = values[0:3], values[3:6]
    stamp = float(tokens[tail + 11])  # after tv rv forward_safety side_safety turn_axis
    laser = between(robot, laser_world)
    no_return = max_range if max_range > 0 else CARMEN_NO_RETURN_M
    return ranges, start, step, no_return, robot, laser, stamp


def _clean_ranges(
    ranges: FloatArray, min_m: float, max_m: float, line_no: int, report: LogReport
) -> FloatArray:
    """NaN for no return (at or beyond max, at or below min); bad values counted."""
    bad = ~np.isfinite(ranges) | (ranges < 0.0)
    if bad.any():
        report.note_bad_ranges(line_no, int(bad.sum()))
    out = ranges.copy()
    with np.errstate(invalid="ignore"):
        out[bad | (ranges >= max_m) | (ranges <= min_m)] = np.nan
    return out


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


# -- Mines ParisTech -----------------------------------------------------------------


def urg_angles_rad() -> FloatArray:
    """Beam angles of the URG-04LX's 682 steps (44..725 of 1024, 384 straight ahead)."""
    steps = np.arange(URG_FIRST_STEP, URG_LAST_STEP + 1)
    return np.asarray((steps - URG_FRONT_STEP) * (2.0 * math.pi / URG_STEPS_PER_TURN))


def wheel_distance_m(ticks: float) -> float:
    """Distance rolled by a wheel for a tick count (angle degrees = ticks * 180 / 2000),
    with the measured ``MINES_ODOMETRY_SCALE``."""
    return math.radians(ticks * 180.0 / 2000.0) * MINES_WHEEL_RADIUS_M * MINES_ODOMETRY_SCALE


def read_mines(path: Path | str, report: LogReport | None = None) -> Iterator[Scan]:
    rep = report if report is not None else LogReport(str(path))
    rep.format = "mines"
    angles = urg_angles_rad()
    laser = np.array([MINES_LASER_OFFSET_M, 0.0, 0.0])
    pose = np.zeros(3)
    last: tuple[float, float, float] | None = None  # (stamp, left, right)
    for line_no, line, complete in _lines(path, rep):
        tokens = line.split()
        if not tokens:
            rep.ignored_lines += 1
            continue
        try:
            if len(tokens) < MINES_MIN_FIELDS:
                raise ValueError(f"expected at least {MINES_MIN_FIELDS} fields, got {len(tokens)}")
            stamp_s = float(tokens[0]) * 1e-6
            left, right = float(tokens[2]), float(tokens[3])
            ranges_mm = np.array(tokens[MINES_RANGE_FIELDS], dtype=np.float64)
        except ValueError as exc:
            reason = str(exc) if complete else f"truncated line ({exc})"
            rep.skip(line_no, reason)
            continue
        if not all(math.isfinite(v) for v in (stamp_s, left, right)):
            rep.skip(line_no, "non-finite timestamp or wheel ticks")
            continue
        if last is not None and stamp_s < last[0]:
            rep.skip(line_no, f"timestamp {stamp_s} s before the previous {last[0]} s")
            continue
        if last is not None:
            pose = integrate_differential(
                pose,
                wheel_distance_m(left - last[1]),
                wheel_distance_m(right - last[2]),
                2.0 * MINES_HALF_AXLE_M,
            )
        last = (stamp_s, left, right)
        ranges = _clean_ranges(ranges_mm * 1e-3, MINES_MIN_RANGE_M, math.inf, line_no, rep)
        rep.scans += 1
        yield Scan(stamp_s, ranges, angles, pose.copy(), laser, MINES_MAX_RANGE_M, line_no)


def integrate_differential(
    pose: FloatArray, left_m: float, right_m: float, wheel_base_m: float
) -> FloatArray:
    """Pose after the wheels rolled ``left_m`` and ``right_m`` (arc, midpoint heading)."""
    distance = 0.5 * (left_m + right_m)
    turn = (right_m - left_m) / wheel_base_m
    step = np.array([distance * math.cos(0.5 * turn), distance * math.sin(0.5 * turn), turn])
    out = compose(pose, step)
    out[2] = float(wrap_angle(out[2]))
    return out
