"""The SLAM state a restarted daemon maps on from, in the same map frame: the files.

Three kinds of file sit in the run folder beside ``map.pgm``:

``slam-state.npz`` (every ``snapshot_period_s``)
    One numpy ``.npz`` (a zip; loaded with ``allow_pickle=False``, so it can never run
    code) written atomically (temporary file, fsync, rename, folder fsync: a crash leaves
    the previous complete file). Its member ``header`` is a small JSON document (format
    name, ``version``, counts, the fused map-frame pose with its covariance and stamp,
    the mission's state, the boot it was written in); the arrays are the live map's
    log-odds tiles and the SLAM local grid's (``OccupancyGrid.tile_arrays``), the pose
    graph (node poses, edges with their measurements and information), the keyframes'
    stamps, travel and laser mountings, and the scan points and per-scan rows of the
    keyframes not yet in a chunk. Everything is stored exactly as the pipeline holds it
    (float32 points and cells, float64 poses): the restored state is the saved one.
``slam-keyframes/kf-NNNNN.npz`` (written once each)
    The scan points and per-scan trajectory rows of keyframes ``64 N .. 64 N + 63``, the
    bulk of the state, which never changes once the next keyframe exists: each chunk is
    written once, and the state file lists every chunk with its SHA-256. So a snapshot
    writes the grid and the graph (a few hundred kB for a 300 m network) plus at most a
    chunk, not the whole history.
``slam-pose.json`` (every ``pose_period_s``, half a second)
    The fused pose, its covariance and the mission's state, so a restart knows where the
    robot was a moment before it died, not a whole snapshot period earlier; the hazards
    the mission found, and the trajectory since the state file's last scan (the floor
    driven since: ``ductd/mission/resumed.py``). The state file's header has the same
    facts as of its snapshot.

Loading checks everything before anything is used: the zip's CRCs (a truncated or
corrupt file), the format and version, every array's presence, type, shape and
finiteness (no NaN), the counts against each other, the grid's resolution against this
daemon's, each chunk against its digest. Any failure is a ``SnapshotError`` naming the
file and what is wrong with it.
"""

from __future__ import annotations

import hashlib
import io
import json
import math
import time
import zipfile
import zlib
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from .grid import TILE_CELLS, GridConfig, OccupancyGrid
from .mapio import atomic_write_bytes
from .pipeline import Keyframe, SlamExport
from .posegraph import LOOP, ODOMETRY, Edge

FloatArray = npt.NDArray[np.float64]

STATE_NAME = "slam-state.npz"
POSE_NAME = "slam-pose.json"
CHUNKS_DIR = "slam-keyframes"
STATE_FORMAT = "ductd-slam-state"
CHUNK_FORMAT = "ductd-slam-keyframes"
POSE_FORMAT = "ductd-slam-pose"
VERSION = 1
#: Keyframes per chunk file.
CHUNK_KEYFRAMES = 64


class SnapshotError(Exception):
    """A state file that cannot be used: ``path`` and what is wrong with it."""

    def __init__(self, path: Path, reason: str) -> None:
        super().__init__(f"{path}: {reason}")
        self.path = path
        self.reason = reason


@dataclass(frozen=True)
class RunFacts:
    """What a state or pose file says besides the SLAM itself."""

    stamp_s: float  # daemon time of the newest scan in it
    pose: FloatArray  # (3,) fused map-frame pose at that time
    covariance: FloatArray  # (3, 3)
    mission_mode: str  # the behaviour state (``DaemonState.mode``)
    mission_outcome: str | None  # set once the mission ended
    boot_id: str = ""  # the kernel's boot id when written ("" where there is none)
    boottime_s: float = math.nan  # CLOCK_BOOTTIME when written
    keyframes: int = 0
    # what the mission found, map frame: (kind, x_m, y_m, detail) each (holes, bars, ...)
    hazards: tuple[tuple[str, float, float, str], ...] = ()
    # the pose file: the trajectory since the state file's last scan (m, 3), map frame
    recent_poses: FloatArray = field(default_factory=lambda: np.zeros((0, 3)))


@dataclass(frozen=True)
class SlamSnapshot:
    """A whole resumable state: the SLAM, the live map, the facts."""

    facts: RunFacts
    slam: SlamExport
    map_grid: OccupancyGrid
    chunk_digests: tuple[str, ...] = ()  # of the chunk files it was loaded with


# -- where and when ----------------------------------------------------------------------


def boot_identity() -> tuple[str, float]:
    """The kernel's boot id and seconds since boot (suspend included): a restart in the
    same boot can tell how long ago a file was written; ``("", nan)`` elsewhere. (Facts
    about the file, not the daemon's time: that comes from its clock.)"""
    try:
        boot_id = Path("/proc/sys/kernel/random/boot_id").read_text().strip()
    except OSError:
        return "", math.nan
    clock = getattr(time, "CLOCK_BOOTTIME", None)
    return boot_id, float(time.clock_gettime(clock)) if clock is not None else math.nan


# -- writing -----------------------------------------------------------------------------


def _npz_bytes(arrays: Mapping[str, npt.ArrayLike], header: dict[str, Any]) -> bytes:
    buffer = io.BytesIO()
    payload = {"header": np.frombuffer(json.dumps(header).encode(), dtype=np.uint8)}
    payload.update({k: np.asarray(v) for k, v in arrays.items()})
    np.savez_compressed(buffer, **payload)  # type: ignore[arg-type]
    return buffer.getvalue()


def _facts_json(facts: RunFacts) -> dict[str, Any]:
    """The facts as JSON, stamped with the boot they are written in."""
    boot_id, boottime_s = boot_identity()
    facts = replace(facts, boot_id=boot_id, boottime_s=boottime_s)
    return {
        "stamp_s": float(facts.stamp_s),
        "pose": [float(v) for v in facts.pose],
        "covariance": [float(v) for v in np.asarray(facts.covariance).ravel()],
        "mission_mode": facts.mission_mode,
        "mission_outcome": facts.mission_outcome,
        "boot_id": facts.boot_id,
        "boottime_s": None if math.isnan(facts.boottime_s) else facts.boottime_s,
        "keyframes": int(facts.keyframes),
        "hazards": [[k, float(x), float(y), d] for k, x, y, d in facts.hazards],
        "recent_poses": np.asarray(facts.recent_poses, dtype=np.float64).round(5).tolist(),
    }


def _points_of(keyframes: list[Keyframe]) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.int64]]:
    counts = np.array([kf.points_xy.shape[0] for kf in keyframes], dtype=np.int64)
    if not keyframes:
        return np.zeros((0, 2), dtype=np.float32), counts
    points = np.concatenate([kf.points_xy.reshape(-1, 2) for kf in keyframes]).astype(np.float32)
    return points, counts


def _scan_rows(state: SlamExport, first_kf: int, end_kf: int) -> dict[str, npt.ArrayLike]:
    """The per-scan rows of keyframes ``first_kf .. end_kf`` (contiguous: a scan belongs
    to the newest keyframe when it is taken)."""
    kf = np.asarray(state.scan_keyframe, dtype=np.int64)
    lo, hi = np.searchsorted(kf, [first_kf, end_kf])
    relative = state.scan_relative[lo:hi]
    return {
        "scan_stamps": np.asarray(state.scan_stamps[lo:hi], dtype=np.float64),
        "scan_keyframe": kf[lo:hi],
        "scan_relative": np.array(relative, dtype=np.float64).reshape(-1, 3),
    }


class StateWriter:
    """Writes ``slam-state.npz`` and its chunks (and ``slam-pose.json``) into a folder.

    Remembers the chunks it wrote (or that a loaded state listed), so each is written
    once. Meant for one thread (the mapping task's writer); ``write_pose`` may run on
    another.
    """

    def __init__(self, out_dir: Path | str, known_chunks: tuple[str, ...] = ()) -> None:
        self.out_dir = Path(out_dir)
        self._chunks: list[str] = list(known_chunks)
        self.last_state_bytes = 0
        self.chunks_written = 0

    def write_state(self, snapshot: SlamSnapshot) -> int:
        """The state file (and any chunk newly complete); returns its size in bytes."""
        state = snapshot.slam
        n = len(state.keyframes)
        complete = max(0, (n - 1) // CHUNK_KEYFRAMES)  # keyframe 64 (k + 1) exists
        for k in range(len(self._chunks), complete):
            self._chunks.append(self._write_chunk(state, k))
        first_tail = len(self._chunks) * CHUNK_KEYFRAMES
        tail_points, tail_counts = _points_of(state.keyframes[first_tail:])
        map_keys, map_tiles = snapshot.map_grid.tile_arrays()
        local_keys, local_tiles = state.local.tile_arrays()
        edges = state.edges
        grid = snapshot.map_grid.config
        header = {
            "format": STATE_FORMAT,
            "version": VERSION,
            **_facts_json(snapshot.facts),
            "resolution_m": grid.resolution_m,
            "tile_cells": TILE_CELLS,
            "keyframes": n,
            "edges": len(edges),
            "scans": len(state.scan_stamps),
            "chunk_keyframes": CHUNK_KEYFRAMES,
            "chunks": [
                {"name": _chunk_name(k), "sha256": digest} for k, digest in enumerate(self._chunks)
            ],
            "travel_m": float(state.travel_m),
            "last_pose": None if state.last_pose is None else [float(v) for v in state.last_pose],
            "loop_edges_pending": state.loop_edges_pending,
        }
        arrays: dict[str, npt.ArrayLike] = {
            "map_keys": map_keys,
            "map_tiles": map_tiles,
            "local_keys": local_keys,
            "local_tiles": local_tiles,
            "node_poses": np.asarray(state.node_poses, dtype=np.float64).reshape(-1, 3),
            "kf_stamp": np.array([kf.stamp_s for kf in state.keyframes], dtype=np.float64),
            "kf_travel": np.array([kf.travel_m for kf in state.keyframes], dtype=np.float64),
            "kf_laser": np.array(
                [kf.laser_pose for kf in state.keyframes], dtype=np.float64
            ).reshape(-1, 3),
            "edge_ij": np.array([(e.i, e.j) for e in edges], dtype=np.int64).reshape(-1, 2),
            "edge_loop": np.array([e.kind == LOOP for e in edges], dtype=np.bool_),
            "edge_z": np.array([e.measurement for e in edges], dtype=np.float64).reshape(-1, 3),
            "edge_info": np.array([e.information for e in edges], dtype=np.float64).reshape(
                -1, 3, 3
            ),
            "tail_points": tail_points,
            "tail_counts": tail_counts,
            **{f"tail_{k}": v for k, v in _scan_rows(state, first_tail, n + 1).items()},
        }
        data = _npz_bytes(arrays, header)
        atomic_write_bytes(self.out_dir / STATE_NAME, data)
        self.last_state_bytes = len(data)
        return len(data)

    def _write_chunk(self, state: SlamExport, k: int) -> str:
        first, end = k * CHUNK_KEYFRAMES, (k + 1) * CHUNK_KEYFRAMES
        points, counts = _points_of(state.keyframes[first:end])
        header = {"format": CHUNK_FORMAT, "version": VERSION, "chunk": k, "first_keyframe": first}
        data = _npz_bytes(
            {"points": points, "counts": counts, **_scan_rows(state, first, end)}, header
        )
        atomic_write_bytes(self.out_dir / CHUNKS_DIR / _chunk_name(k), data)
        self.chunks_written += 1
        return hashlib.sha256(data).hexdigest()

    def write_pose(self, facts: RunFacts) -> None:
        """``slam-pose.json``, atomically."""
        text = json.dumps({"format": POSE_FORMAT, "version": VERSION, **_facts_json(facts)})
        atomic_write_bytes(self.out_dir / POSE_NAME, (text + "\n").encode())


def _chunk_name(k: int) -> str:
    return f"kf-{k:05d}.npz"


# -- reading -----------------------------------------------------------------------------


@dataclass
class _Npz:
    """The members of one ``.npz`` and its JSON header, checked as they are taken."""

    path: Path
    header: dict[str, Any]
    arrays: dict[str, npt.NDArray[Any]] = field(default_factory=dict)

    def take(
        self, name: str, dtype: type | np.dtype[Any], shape: tuple[int | None, ...]
    ) -> npt.NDArray[Any]:
        array = self.arrays.get(name)
        if array is None:
            raise SnapshotError(self.path, f"array '{name}' is missing")
        if array.dtype != np.dtype(dtype):
            raise SnapshotError(self.path, f"array '{name}' is {array.dtype}, expected {dtype}")
        if len(array.shape) != len(shape) or any(
            want is not None and got != want for got, want in zip(array.shape, shape, strict=True)
        ):
            want_text = "(" + ", ".join("n" if s is None else str(s) for s in shape) + ")"
            raise SnapshotError(
                self.path, f"array '{name}' has shape {array.shape}, expected {want_text}"
            )
        if array.dtype.kind == "f" and not np.all(np.isfinite(array)):
            raise SnapshotError(self.path, f"array '{name}' holds NaN or infinite values")
        return array


def _read_npz(path: Path, data: bytes, expected_format: str) -> _Npz:
    try:
        with np.load(io.BytesIO(data), allow_pickle=False) as npz:
            arrays = {name: npz[name] for name in npz.files}
    except (zipfile.BadZipFile, zlib.error, EOFError, OSError, ValueError, KeyError) as exc:
        raise SnapshotError(path, f"corrupt or truncated ({type(exc).__name__}: {exc})") from None
    return _Npz(path, _header(path, arrays.pop("header", None), expected_format), arrays)


def _header(path: Path, raw: npt.NDArray[Any] | None, expected_format: str) -> dict[str, Any]:
    """The JSON header member of a ``.npz``, of the format and version this reads."""
    if raw is None or raw.dtype != np.uint8 or raw.ndim != 1:
        raise SnapshotError(path, "no header: not a ductd SLAM state file")
    try:
        header = json.loads(raw.tobytes().decode())
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise SnapshotError(path, f"unreadable header ({exc})") from None
    if not isinstance(header, dict) or header.get("format") != expected_format:
        raise SnapshotError(path, f"not a {expected_format} file")
    _check_version(path, header)
    return header


def _check_version(path: Path, header: dict[str, Any]) -> None:
    version = header.get("version")
    if version != VERSION:
        raise SnapshotError(
            path, f"format version {version!r}, this daemon reads version {VERSION}"
        )


def _number(path: Path, header: dict[str, Any], key: str, *, optional: bool = False) -> float:
    value = header.get(key)
    if value is None and optional:
        return math.nan
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise SnapshotError(path, f"header '{key}' must be a finite number, got {value!r}")
    return float(value)


def _text(path: Path, header: dict[str, Any], key: str, *, optional: bool = False) -> str | None:
    value = header.get(key)
    if value is None and optional:
        return None
    if not isinstance(value, str):
        raise SnapshotError(path, f"header '{key}' must be a string, got {value!r}")
    return value


def _facts(path: Path, header: dict[str, Any]) -> RunFacts:
    pose = header.get("pose")
    cov = header.get("covariance")
    if not (isinstance(pose, list) and len(pose) == 3 and isinstance(cov, list) and len(cov) == 9):
        raise SnapshotError(path, "header 'pose' needs 3 numbers and 'covariance' 9")
    try:
        pose_a = np.array(pose, dtype=np.float64)
        cov_a = np.array(cov, dtype=np.float64).reshape(3, 3)
    except (TypeError, ValueError):
        raise SnapshotError(path, "header 'pose' and 'covariance' must be numbers") from None
    if not (np.all(np.isfinite(pose_a)) and np.all(np.isfinite(cov_a))):
        raise SnapshotError(path, "the pose or its covariance holds NaN or infinite values")
    if not np.allclose(cov_a, cov_a.T, atol=1e-9) or np.linalg.eigvalsh(cov_a).min() < -1e-9:
        raise SnapshotError(path, "the pose covariance is not symmetric positive semi-definite")
    keyframes = _number(path, header, "keyframes")
    hazards = _hazards(path, header.get("hazards", []))
    try:
        recent = np.array(header.get("recent_poses", []), dtype=np.float64).reshape(-1, 3)
    except (TypeError, ValueError):
        raise SnapshotError(path, "header 'recent_poses' must be rows of 3 numbers") from None
    if not np.all(np.isfinite(recent)):
        raise SnapshotError(path, "header 'recent_poses' holds NaN or infinite values")
    return RunFacts(
        stamp_s=_number(path, header, "stamp_s"),
        pose=pose_a,
        covariance=cov_a,
        mission_mode=_text(path, header, "mission_mode") or "",
        mission_outcome=_text(path, header, "mission_outcome", optional=True),
        boot_id=_text(path, header, "boot_id") or "",
        boottime_s=_number(path, header, "boottime_s", optional=True),
        keyframes=int(keyframes),
        hazards=hazards,
        recent_poses=recent,
    )


def _hazards(path: Path, value: Any) -> tuple[tuple[str, float, float, str], ...]:
    def ok(row: Any) -> bool:
        return (
            isinstance(row, list)
            and len(row) == 4
            and isinstance(row[0], str)
            and isinstance(row[3], str)
            and all(
                isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
                for v in row[1:3]
            )
        )

    if not isinstance(value, list) or not all(ok(row) for row in value):
        raise SnapshotError(path, "header 'hazards' must be [kind, x_m, y_m, detail] rows")
    return tuple((str(k), float(x), float(y), str(d)) for k, x, y, d in value)


def _read_bytes(path: Path) -> bytes:
    try:
        return path.read_bytes()
    except FileNotFoundError:
        raise SnapshotError(path, "missing") from None
    except OSError as exc:
        raise SnapshotError(path, f"cannot be read ({exc.strerror})") from None


def load_pose(run_dir: Path | str) -> RunFacts | None:
    """``slam-pose.json`` of a run folder; ``None`` when there is none."""
    path = Path(run_dir) / POSE_NAME
    if not path.exists():
        return None
    try:
        header = json.loads(_read_bytes(path).decode())
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise SnapshotError(path, f"not JSON ({exc})") from None
    if not isinstance(header, dict) or header.get("format") != POSE_FORMAT:
        raise SnapshotError(path, f"not a {POSE_FORMAT} file")
    _check_version(path, header)
    return _facts(path, header)


def read_state_facts(run_dir: Path | str) -> RunFacts:
    """Only the header's facts of ``slam-state.npz`` (reads that member alone)."""
    path = Path(run_dir) / STATE_NAME
    try:
        with np.load(path, allow_pickle=False) as npz:
            raw = npz["header"] if "header" in npz.files else None
    except FileNotFoundError:
        raise SnapshotError(path, "missing") from None
    except (zipfile.BadZipFile, zlib.error, EOFError, OSError, ValueError, KeyError) as exc:
        raise SnapshotError(path, f"corrupt or truncated ({type(exc).__name__}: {exc})") from None
    return _facts(path, _header(path, raw, STATE_FORMAT))


def load_state(run_dir: Path | str, grid_config: GridConfig) -> SlamSnapshot:
    """``slam-state.npz`` of a run folder and its chunks, checked (see the module doc)."""
    folder = Path(run_dir)
    path = folder / STATE_NAME
    npz = _read_npz(path, _read_bytes(path), STATE_FORMAT)
    header = npz.header
    facts = _facts(path, header)
    resolution = _number(path, header, "resolution_m")
    if abs(resolution - grid_config.resolution_m) > 1e-9 or header.get("tile_cells") != TILE_CELLS:
        raise SnapshotError(
            path,
            f"written with {resolution} m cells in tiles of {header.get('tile_cells')}; this "
            f"daemon maps with {grid_config.resolution_m} m cells in tiles of {TILE_CELLS}",
        )
    if header.get("chunk_keyframes") != CHUNK_KEYFRAMES:
        raise SnapshotError(path, f"chunks of {header.get('chunk_keyframes')} keyframes")
    n = int(_number(path, header, "keyframes"))
    n_edges = int(_number(path, header, "edges"))
    n_scans = int(_number(path, header, "scans"))
    tile = (None, TILE_CELLS, TILE_CELLS)
    map_grid = _grid(npz, "map", grid_config, tile)
    local = _grid(npz, "local", grid_config, tile)
    node_poses = npz.take("node_poses", np.float64, (n, 3))
    kf_stamp = npz.take("kf_stamp", np.float64, (n,))
    kf_travel = npz.take("kf_travel", np.float64, (n,))
    kf_laser = npz.take("kf_laser", np.float64, (n, 3))
    edges = _edges(npz, n, n_edges)
    chunk_list = header.get("chunks")
    if not isinstance(chunk_list, list):
        raise SnapshotError(path, "header 'chunks' must be a list")
    points: list[npt.NDArray[np.float32]] = []
    rows: list[dict[str, npt.NDArray[Any]]] = []
    digests: list[str] = []
    for k, entry in enumerate(chunk_list):
        chunk_points, chunk_rows, digest = _load_chunk(folder, path, k, entry)
        points += chunk_points
        rows.append(chunk_rows)
        digests.append(digest)
    first_tail = len(chunk_list) * CHUNK_KEYFRAMES
    if first_tail > n:
        raise SnapshotError(path, f"{len(chunk_list)} chunks for only {n} keyframes")
    tail_counts = npz.take("tail_counts", np.int64, (n - first_tail,))
    tail_points = npz.take("tail_points", np.float32, (int(tail_counts.sum()), 2))
    points += _split(npz.path, tail_points, tail_counts)
    rows.append(_rows(npz, "tail_"))
    stamps = np.concatenate([r["scan_stamps"] for r in rows])
    scan_kf = np.concatenate([r["scan_keyframe"] for r in rows])
    relative = np.concatenate([r["scan_relative"] for r in rows])
    if stamps.shape[0] != n_scans:
        raise SnapshotError(path, f"{stamps.shape[0]} scan rows, the header says {n_scans}")
    if n_scans and (np.any(np.diff(scan_kf) < 0) or scan_kf[0] < 0 or scan_kf[-1] >= n):
        raise SnapshotError(path, "scan rows refer to keyframes out of order or out of range")
    keyframes = [
        Keyframe(k, float(kf_stamp[k]), points[k], kf_laser[k].copy(), float(kf_travel[k]))
        for k in range(n)
    ]
    last_pose = header.get("last_pose")
    try:
        last = None if last_pose is None else np.array(last_pose, dtype=np.float64).reshape(3)
    except (TypeError, ValueError):
        raise SnapshotError(path, "header 'last_pose' must be 3 numbers") from None
    if last is not None and not np.all(np.isfinite(last)):
        raise SnapshotError(path, "header 'last_pose' holds NaN or infinite values")
    slam = SlamExport(
        keyframes=keyframes,
        node_poses=node_poses,
        edges=edges,
        scan_stamps=[float(t) for t in stamps],
        scan_keyframe=[int(k) for k in scan_kf],
        scan_relative=list(relative),
        local=local,
        travel_m=_number(path, header, "travel_m"),
        last_pose=last,
        loop_edges_pending=bool(header.get("loop_edges_pending", False)),
    )
    return SlamSnapshot(facts, slam, map_grid, tuple(digests))


def _grid(
    npz: _Npz, prefix: str, config: GridConfig, tile: tuple[int | None, ...]
) -> OccupancyGrid:
    tiles = npz.take(f"{prefix}_tiles", np.float32, tile)
    keys = npz.take(f"{prefix}_keys", np.int64, (tiles.shape[0], 2))
    if tiles.size and (
        tiles.min() < config.logodds_min - 1e-6 or tiles.max() > config.logodds_max + 1e-6
    ):
        raise SnapshotError(npz.path, f"'{prefix}_tiles' log-odds outside the grid's limits")
    try:
        return OccupancyGrid.from_tile_arrays(config, keys, tiles)
    except ValueError as exc:
        raise SnapshotError(npz.path, f"'{prefix}' grid: {exc}") from None


def _edges(npz: _Npz, n: int, n_edges: int) -> list[Edge]:
    ij = npz.take("edge_ij", np.int64, (n_edges, 2))
    loop = npz.take("edge_loop", np.bool_, (n_edges,))
    z = npz.take("edge_z", np.float64, (n_edges, 3))
    info = npz.take("edge_info", np.float64, (n_edges, 3, 3))
    if n_edges and (ij.min() < 0 or ij.max() >= n or np.any(ij[:, 0] == ij[:, 1])):
        raise SnapshotError(npz.path, "an edge joins nodes that do not exist (or a node to itself)")
    return [
        Edge(int(a), int(b), z[k].copy(), info[k].copy(), LOOP if loop[k] else ODOMETRY)
        for k, (a, b) in enumerate(ij)
    ]


def _rows(npz: _Npz, prefix: str) -> dict[str, npt.NDArray[Any]]:
    stamps = npz.take(f"{prefix}scan_stamps", np.float64, (None,))
    return {
        "scan_stamps": stamps,
        "scan_keyframe": npz.take(f"{prefix}scan_keyframe", np.int64, (stamps.shape[0],)),
        "scan_relative": npz.take(f"{prefix}scan_relative", np.float64, (stamps.shape[0], 3)),
    }


def _split(
    path: Path, points: npt.NDArray[np.float32], counts: npt.NDArray[np.int64]
) -> list[npt.NDArray[np.float32]]:
    if np.any(counts < 0):
        raise SnapshotError(path, "negative point counts")
    return [p.copy() for p in np.split(points, np.cumsum(counts)[:-1])] if counts.size else []


def _load_chunk(
    folder: Path, state_path: Path, k: int, entry: Any
) -> tuple[list[npt.NDArray[np.float32]], dict[str, npt.NDArray[Any]], str]:
    if not (isinstance(entry, dict) and entry.get("name") == _chunk_name(k)):
        raise SnapshotError(state_path, f"chunk {k} is listed as {entry!r}")
    path = folder / CHUNKS_DIR / _chunk_name(k)
    data = _read_bytes(path)
    digest = hashlib.sha256(data).hexdigest()
    if digest != entry.get("sha256"):
        raise SnapshotError(
            path, f"its SHA-256 is not the one {state_path.name} lists (changed or corrupt)"
        )
    npz = _read_npz(path, data, CHUNK_FORMAT)
    if npz.header.get("chunk") != k or npz.header.get("first_keyframe") != k * CHUNK_KEYFRAMES:
        raise SnapshotError(path, f"holds chunk {npz.header.get('chunk')!r}, expected {k}")
    counts = npz.take("counts", np.int64, (CHUNK_KEYFRAMES,))
    points = npz.take("points", np.float32, (int(counts.sum()), 2))
    return _split(path, points, counts), _rows(npz, ""), digest
