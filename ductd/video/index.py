"""The frame index of a recording, and where each frame was taken.

``video/index.csv`` has one row per recorded frame, in recording order::

    segment,frame,t_s
    seg_00000.webp,0,12.500000

``segment`` is the segment's file name in the video folder, ``frame`` the frame's number
inside that segment (from 0), ``t_s`` the daemon clock's time of the exposure (the same
clock that stamps ``trajectory.csv``). Rows are appended as frames are written, so a
power cut loses at most the last, unterminated line, which the reader ignores.

A frame's pose is the trajectory interpolated at its time (x, y linearly, yaw along the
shorter arc). Which frames show a place is answered geometrically: the frames taken while
the robot was within a radius of it, grouped into spans of consecutive frames of one
segment. Everything runs on whole arrays; the only Python loops are over the spans found.
"""

from __future__ import annotations

import csv
import io
import math
import threading
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]

INDEX_NAME = "index.csv"
INDEX_HEADER = ("segment", "frame", "t_s")
TRAJECTORY_HEADER = ("t", "x", "y", "yaw", "gt_x", "gt_y", "gt_yaw")

#: A frame up to this long before the first or after the last trajectory row takes the
#: end pose; farther out it has no pose (NaN).
MAX_EXTRAPOLATE_S = 1.0


class RunFileError(ValueError):
    """A run file is unusable: names the file (and the line) and what is wrong."""

    def __init__(self, path: Path | str, reason: str, *, line: int | None = None) -> None:
        self.path = str(path)
        self.line = line
        self.reason = reason
        where = f", line {line}" if line is not None else ""
        super().__init__(f"{path}{where}: {reason}")


# --------------------------------------------------------------------------- the index


@dataclass(frozen=True)
class FrameIndex:
    """Every frame of a recording: ``segments[segment_id[i]]``, ``frame[i]``, ``t_s[i]``."""

    segments: tuple[str, ...]  # file names, in order of first appearance
    segment_id: IntArray  # (N,) index into ``segments``
    frame: IntArray  # (N,) frame number inside its segment
    t_s: FloatArray  # (N,) daemon clock

    def __len__(self) -> int:
        return int(self.t_s.size)

    def segment_names(self) -> list[str]:
        """The segment file name of every frame."""
        return [self.segments[i] for i in self.segment_id]

    def segment_start_s(self) -> FloatArray:
        """Time of each segment's first frame, by segment id."""
        start = np.full(len(self.segments), np.inf)
        np.minimum.at(start, self.segment_id, self.t_s)
        return start

    def frame_counts(self) -> IntArray:
        """Number of frames of each segment, by segment id."""
        return np.bincount(self.segment_id, minlength=len(self.segments)).astype(np.int64)


def make_index(segment: Sequence[str], frame: npt.ArrayLike, t_s: npt.ArrayLike) -> FrameIndex:
    """A :class:`FrameIndex` from per-frame columns."""
    names, ids = np.unique(np.asarray(segment, dtype=str), return_inverse=True)
    # keep the segments in order of first appearance, not alphabetical
    first = np.full(names.size, np.iinfo(np.int64).max)
    np.minimum.at(first, ids, np.arange(ids.size))
    order = np.argsort(first, kind="stable")
    rank = np.empty_like(order)
    rank[order] = np.arange(order.size)
    return FrameIndex(
        segments=tuple(str(n) for n in names[order]),
        segment_id=rank[ids].astype(np.int64),
        frame=np.asarray(frame, dtype=np.int64).reshape(-1),
        t_s=np.asarray(t_s, dtype=np.float64).reshape(-1),
    )


def index_text(index: FrameIndex) -> str:
    """The CSV text of ``index`` (header included)."""
    out = io.StringIO()
    out.write(",".join(INDEX_HEADER) + "\n")
    for name, frame, t in zip(index.segment_names(), index.frame, index.t_s, strict=True):
        out.write(index_row(name, int(frame), float(t)))
    return out.getvalue()


def index_row(segment: str, frame: int, t_s: float) -> str:
    return f"{segment},{frame},{t_s:.6f}\n"


def read_index(path: Path | str) -> FrameIndex:
    """Read ``index.csv``; a malformed row is a :class:`RunFileError` naming its line.

    An unterminated last line (the recorder was cut off while writing it) is ignored.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise RunFileError(path, f"cannot read: {exc}") from None
    lines = text.split("\n")
    if lines and lines[-1] == "":
        lines.pop()
    elif lines:
        lines.pop()  # cut off mid-line
    if not lines or tuple(c.strip() for c in lines[0].split(",")) != INDEX_HEADER:
        raise RunFileError(path, f"the first line must be {','.join(INDEX_HEADER)}", line=1)
    names: list[str] = []
    frames: list[int] = []
    times: list[float] = []
    for number, row in enumerate(csv.reader(lines[1:]), start=2):
        if len(row) != 3:
            raise RunFileError(path, f"expected 3 fields, got {len(row)}", line=number)
        name = row[0].strip()
        if not name or "/" in name or "\\" in name or name.startswith("."):
            raise RunFileError(path, f"bad segment file name {row[0]!r}", line=number)
        try:
            frame = int(row[1])
            t = float(row[2])
        except ValueError:
            raise RunFileError(path, f"frame and t_s must be numbers: {row}", line=number) from None
        if frame < 0 or not math.isfinite(t):
            raise RunFileError(path, f"frame must be >= 0 and t_s finite: {row}", line=number)
        names.append(name)
        frames.append(frame)
        times.append(t)
    index = make_index(names, frames, times)
    _check_order(path, index)
    return index


def _check_order(path: Path, index: FrameIndex) -> None:
    """Frames of one segment are numbered 0, 1, 2 ... in file order, times non-decreasing."""
    ids = index.segment_id
    order = np.lexsort((np.arange(ids.size), ids))  # by segment, then by row
    first_of_segment = np.concatenate([[0], np.cumsum(index.frame_counts())[:-1]])
    expected = np.arange(ids.size) - first_of_segment[ids[order]]
    bad = np.nonzero(index.frame[order] != expected)[0]
    if bad.size:
        raise RunFileError(
            path,
            "frames of a segment must be numbered 0, 1, 2 ... in order",
            line=int(order[bad[0]]) + 2,
        )
    t = index.t_s[order]
    same = ids[order][1:] == ids[order][:-1]
    back = np.nonzero(same & (np.diff(t) < 0))[0]
    if back.size:
        raise RunFileError(
            path, "t_s goes backwards within a segment", line=int(order[back[0] + 1]) + 2
        )


class IndexWriter:
    """Appends rows to ``index.csv`` (header first if the file is new); thread-safe.

    Each row is flushed when written, so a reader (or a power cut) sees whole rows.
    """

    def __init__(self, path: Path | str) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        new = not self.path.exists() or self.path.stat().st_size == 0
        self._file = self.path.open("a", encoding="utf-8", newline="")
        self._lock = threading.Lock()
        self.rows = 0
        if new:
            self._file.write(",".join(INDEX_HEADER) + "\n")
            self._file.flush()

    def append(self, segment: str, frame: int, t_s: float) -> None:
        self.extend([(segment, frame, t_s)])

    def extend(self, rows: Sequence[tuple[str, int, float]]) -> None:
        with self._lock:
            self._file.write("".join(index_row(s, f, t) for s, f, t in rows))
            self._file.flush()
            self.rows += len(rows)

    def close(self) -> None:
        with self._lock:
            if not self._file.closed:
                self._file.flush()
                self._file.close()


# ----------------------------------------------------------------------- trajectories


@dataclass(frozen=True)
class Trajectory:
    """``trajectory.csv``: the estimated pose and (in simulation) the true pose, map frame."""

    t_s: FloatArray  # (N,) strictly increasing, daemon clock
    pose: FloatArray  # (N, 3) x_m, y_m, yaw_rad (estimate)
    truth: FloatArray  # (N, 3) NaN where unknown (always on the robot)

    def __len__(self) -> int:
        return int(self.t_s.size)

    @property
    def has_truth(self) -> bool:
        return bool(np.isfinite(self.truth[:, :2]).all(axis=1).any())

    def path_length_m(self) -> float:
        steps = np.diff(self.pose[:, :2], axis=0)
        return float(np.hypot(steps[:, 0], steps[:, 1]).sum())


def trajectory_text(traj: Trajectory) -> str:
    out = io.StringIO()
    out.write(",".join(TRAJECTORY_HEADER) + "\n")
    table = np.column_stack([traj.t_s, traj.pose, traj.truth])
    for row in table:
        out.write(",".join("" if math.isnan(v) else f"{v:.6f}" for v in row) + "\n")
    return out.getvalue()


def read_trajectory(path: Path | str) -> Trajectory:
    """Read ``trajectory.csv``; empty or ``nan`` ground-truth fields become NaN."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise RunFileError(path, f"cannot read: {exc}") from None
    rows = list(csv.reader(text.splitlines()))
    if not rows or tuple(c.strip() for c in rows[0]) != TRAJECTORY_HEADER:
        raise RunFileError(path, f"the first line must be {','.join(TRAJECTORY_HEADER)}", line=1)
    values = np.empty((len(rows) - 1, len(TRAJECTORY_HEADER)))
    for number, row in enumerate(rows[1:], start=2):
        if len(row) != len(TRAJECTORY_HEADER):
            raise RunFileError(
                path, f"expected {len(TRAJECTORY_HEADER)} fields, got {len(row)}", line=number
            )
        try:
            values[number - 2] = [float(v) if v.strip() else math.nan for v in row]
        except ValueError:
            raise RunFileError(path, f"not a number in {row}", line=number) from None
    if values.shape[0] == 0:
        raise RunFileError(path, "no poses")
    if not np.isfinite(values[:, :4]).all():
        bad = int(np.nonzero(~np.isfinite(values[:, :4]).all(axis=1))[0][0])
        raise RunFileError(path, "t, x, y and yaw must be finite", line=bad + 2)
    back = np.nonzero(np.diff(values[:, 0]) <= 0)[0]
    if back.size:
        raise RunFileError(path, "t must increase from row to row", line=int(back[0]) + 3)
    return Trajectory(values[:, 0], values[:, 1:4], values[:, 4:7])


def poses_at(
    traj: Trajectory,
    t_s: npt.ArrayLike,
    *,
    truth: bool = False,
    max_extrapolate_s: float = MAX_EXTRAPOLATE_S,
) -> FloatArray:
    """Poses (M, 3) at times ``t_s``: interpolated, the end pose just outside, else NaN."""
    t = np.asarray(t_s, dtype=np.float64).reshape(-1)
    track = traj.truth if truth else traj.pose
    x = np.interp(t, traj.t_s, track[:, 0])
    y = np.interp(t, traj.t_s, track[:, 1])
    yaw = np.interp(t, traj.t_s, np.unwrap(track[:, 2]))
    yaw = (yaw + np.pi) % (2 * np.pi) - np.pi
    out = np.column_stack([x, y, yaw])
    outside = (t < traj.t_s[0] - max_extrapolate_s) | (t > traj.t_s[-1] + max_extrapolate_s)
    out[outside] = np.nan
    return out


def frame_poses(index: FrameIndex, traj: Trajectory, *, truth: bool = False) -> FloatArray:
    """The pose (N, 3) of every frame of ``index``."""
    return poses_at(traj, index.t_s, truth=truth)


# --------------------------------------------------------------------- where filmed


@dataclass(frozen=True)
class FilmedSpan:
    """Consecutive frames of one segment taken within the radius of a place."""

    segment: str
    first_frame: int
    last_frame: int
    start_s: float  # daemon clock
    end_s: float
    offset_s: float  # time of the first frame from the segment's first frame
    closest_m: float  # nearest approach of the robot to the place in this span

    @property
    def frames(self) -> int:
        return self.last_frame - self.first_frame + 1


def filmed_near(
    index: FrameIndex, traj: Trajectory, x_m: float, y_m: float, radius_m: float
) -> list[FilmedSpan]:
    """Spans of frames taken while the robot was within ``radius_m`` of (x_m, y_m)."""
    return filmed_near_many(index, frame_poses(index, traj), np.array([[x_m, y_m]]), radius_m)[0]


def filmed_near_many(
    index: FrameIndex,
    frame_pose: FloatArray,
    points_xy: npt.ArrayLike,
    radius_m: float,
    *,
    chunk_cells: int = 4_000_000,
) -> list[list[FilmedSpan]]:
    """For each of M points, the spans of frames within ``radius_m`` (M lists, time order).

    ``frame_pose`` is :func:`frame_poses` of ``index`` (computed once by the caller).
    Distances are computed in chunks of points so that no more than ``chunk_cells``
    point x frame entries exist at once.
    """
    if radius_m <= 0:
        raise ValueError("radius_m must be positive")
    points = np.asarray(points_xy, dtype=np.float64).reshape(-1, 2)
    n = len(index)
    result: list[list[FilmedSpan]] = [[] for _ in range(points.shape[0])]
    if n == 0 or points.shape[0] == 0:
        return result
    order = np.argsort(index.t_s, kind="stable")
    ids, frame, t = index.segment_id[order], index.frame[order], index.t_s[order]
    xy = frame_pose[order, :2]
    seg_start = index.segment_start_s()[ids]
    # a run of frames may not continue across these boundaries
    breaks = np.ones(n + 1, dtype=bool)
    breaks[1:-1] = (ids[1:] != ids[:-1]) | (frame[1:] != frame[:-1] + 1)
    rows_per_chunk = max(1, chunk_cells // n)
    r2 = radius_m * radius_m
    for lo in range(0, points.shape[0], rows_per_chunk):
        block = points[lo : lo + rows_per_chunk]
        d2 = (block[:, None, 0] - xy[None, :, 0]) ** 2 + (block[:, None, 1] - xy[None, :, 1]) ** 2
        near = d2 <= r2  # NaN poses compare False
        padded = np.zeros((block.shape[0], n + 2), dtype=bool)
        padded[:, 1:-1] = near
        prev, cur, nxt = padded[:, :-2], padded[:, 1:-1], padded[:, 2:]
        starts = cur & (~prev | breaks[None, :-1])
        ends = cur & (~nxt | breaks[None, 1:])
        start_rows, start_cols = np.nonzero(starts)
        _, end_cols = np.nonzero(ends)  # row-major: the k-th end closes the k-th start
        if start_cols.size == 0:
            continue
        # nearest approach within each run: minimum of d2 over [start, end]
        dist = np.where(near, d2, np.inf)
        closest = _run_minima(dist, start_rows, start_cols, end_cols)
        for row, a, b, c in zip(start_rows, start_cols, end_cols, closest, strict=True):
            result[lo + int(row)].append(
                FilmedSpan(
                    segment=index.segments[int(ids[a])],
                    first_frame=int(frame[a]),
                    last_frame=int(frame[b]),
                    start_s=float(t[a]),
                    end_s=float(t[b]),
                    offset_s=float(t[a] - seg_start[a]),
                    closest_m=float(math.sqrt(c)),
                )
            )
    return result


def _run_minima(values: FloatArray, rows: IntArray, starts: IntArray, ends: IntArray) -> FloatArray:
    """min(values[row, start:end+1]) for each run, in one ``minimum.reduceat`` pass."""
    width = values.shape[1]
    flat = np.append(values.reshape(-1), np.inf)  # so that every run's stop is a valid index
    bounds = np.empty(2 * rows.size, dtype=np.int64)
    bounds[0::2] = rows * width + starts
    bounds[1::2] = rows * width + ends + 1
    return np.asarray(np.minimum.reduceat(flat, bounds)[0::2], dtype=np.float64)
