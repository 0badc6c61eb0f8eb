"""Map files: ROS map_server ``map.pgm`` + ``map.yaml`` (trinary), ``map.png`` with the path.

Every file is written atomically: into a temporary file in the same folder, flushed and
fsynced, renamed over the target, then the folder fsynced, so a reader (or a power cut)
sees either the previous complete file or the new complete file, never a partial one.

PGM rows run from the top of the image, i.e. the highest y first; the YAML ``origin`` is
the map-frame pose of the lower-left pixel. Cell values: occupied 0, free 254, unknown 205.
"""

from __future__ import annotations

import io
import os
import tempfile
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt
from PIL import Image, ImageDraw

from .grid import FREE, OCCUPIED, GridWindow, OccupancyGrid

FloatArray = npt.NDArray[np.float64]

PGM_OCCUPIED = 0
PGM_FREE = 254
PGM_UNKNOWN = 205


def atomic_write_bytes(path: Path | str, data: bytes, *, fsync: bool = True) -> None:
    """Write ``data`` to ``path`` so that it is either the old or the new content.

    ``fsync`` false skips both fsyncs: still atomic for readers and against a killed
    process (the page cache outlives it), not against a power cut (the simulation's
    frequent state files)."""
    target = Path(path)
    folder = target.parent
    folder.mkdir(parents=True, exist_ok=True)
    fd, tmp_name = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=folder)
    try:
        os.fchmod(fd, 0o644)  # mkstemp's 0600 would hide the map from other users
        with os.fdopen(fd, "wb") as handle:
            handle.write(data)
            handle.flush()
            if fsync:
                os.fsync(handle.fileno())
        os.replace(tmp_name, target)
    except BaseException:
        Path(tmp_name).unlink(missing_ok=True)
        raise
    if fsync:
        _fsync_folder(folder)


def _fsync_folder(folder: Path) -> None:
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:  # some platforms cannot open folders; the rename is still atomic
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def trinary_image(grid: OccupancyGrid, window: GridWindow) -> npt.NDArray[np.uint8]:
    """PGM grey levels, top row = highest y."""
    tri = grid.trinary(window)
    out = np.full(tri.shape, PGM_UNKNOWN, dtype=np.uint8)
    out[tri == FREE] = PGM_FREE
    out[tri == OCCUPIED] = PGM_OCCUPIED
    return np.ascontiguousarray(out[::-1])


def pgm_bytes(image: npt.NDArray[np.uint8]) -> bytes:
    """Binary PGM (P5), 8-bit."""
    height, width = image.shape
    return f"P5\n{width} {height}\n255\n".encode("ascii") + image.tobytes()


def yaml_text(image_name: str, resolution_m: float, origin_xy: tuple[float, float]) -> str:
    return (
        f"image: {image_name}\n"
        f"resolution: {resolution_m:.6f}\n"
        f"origin: [{origin_xy[0]:.6f}, {origin_xy[1]:.6f}, 0.000000]\n"
        "negate: 0\n"
        "occupied_thresh: 0.65\n"
        "free_thresh: 0.196\n"
        "mode: trinary\n"
    )


def png_bytes(
    image: npt.NDArray[np.uint8],
    window: GridWindow,
    trajectory_xy: FloatArray | None = None,
    scale: int = 1,
) -> bytes:
    """The trinary map as RGB PNG with the trajectory (red) and the start (green)."""
    rgb = Image.fromarray(image).convert("RGB")
    if scale > 1:
        rgb = rgb.resize((rgb.width * scale, rgb.height * scale), Image.Resampling.NEAREST)
    if trajectory_xy is not None and len(trajectory_xy) > 0:
        px = _pixels(np.asarray(trajectory_xy, dtype=np.float64), window, image.shape[0], scale)
        draw = ImageDraw.Draw(rgb)
        if len(px) > 1:
            draw.line([tuple(p) for p in px], fill=(220, 30, 30), width=max(1, scale // 2))
        x0, y0 = px[0]
        r = max(2, scale)
        draw.ellipse([x0 - r, y0 - r, x0 + r, y0 + r], outline=(0, 160, 0), width=2)
    buffer = io.BytesIO()
    rgb.save(buffer, format="PNG")
    return buffer.getvalue()


def _pixels(xy: FloatArray, window: GridWindow, height: int, scale: int) -> list[list[float]]:
    ox, oy = window.origin_xy
    col = (xy[:, 0] - ox) / window.resolution_m
    row = height - (xy[:, 1] - oy) / window.resolution_m
    return [[float(c) * scale, float(r) * scale] for c, r in zip(col, row, strict=True)]


@dataclass(frozen=True, slots=True)
class MapFiles:
    pgm: Path
    yaml: Path
    png: Path


def write_map(
    out_dir: Path | str,
    grid: OccupancyGrid,
    trajectory_xy: FloatArray | None = None,
    *,
    stem: str = "map",
    png_scale: int = 1,
) -> MapFiles:
    """``<stem>.pgm``, ``<stem>.yaml`` and ``<stem>.png`` of the whole grid, atomically."""
    folder = Path(out_dir)
    window = grid.full_window()
    if window.values.size == 0:  # nothing mapped yet: one unknown cell at the origin
        window = grid.window(0, 0, 1, 1)
    image = trinary_image(grid, window)
    files = MapFiles(folder / f"{stem}.pgm", folder / f"{stem}.yaml", folder / f"{stem}.png")
    atomic_write_bytes(files.pgm, pgm_bytes(image))
    atomic_write_bytes(
        files.yaml, yaml_text(files.pgm.name, grid.resolution_m, window.origin_xy).encode()
    )
    atomic_write_bytes(files.png, png_bytes(image, window, trajectory_xy, png_scale))
    return files


def read_pgm(path: Path | str) -> npt.NDArray[np.uint8]:
    """A binary 8-bit PGM written by ``pgm_bytes`` (for checks and tests)."""
    data = Path(path).read_bytes()
    fields: list[bytes] = []
    pos = 0
    while len(fields) < 4:
        while data[pos : pos + 1].isspace():
            pos += 1
        end = pos
        while not data[end : end + 1].isspace():
            end += 1
        fields.append(data[pos:end])
        pos = end
    if fields[0] != b"P5" or int(fields[3]) != 255:
        raise ValueError(f"{path}: not an 8-bit binary PGM")
    width, height = int(fields[1]), int(fields[2])
    pixels = np.frombuffer(data[pos + 1 : pos + 1 + width * height], dtype=np.uint8)
    return pixels.reshape(height, width)


class SnapshotWriter:
    """Writes the map files every ``period_s`` of *data* time (the caller's timestamps)."""

    def __init__(self, out_dir: Path | str, period_s: float, *, png_scale: int = 1) -> None:
        if period_s <= 0:
            raise ValueError("period_s must be positive")
        self.out_dir = Path(out_dir)
        self.period_s = period_s
        self.png_scale = png_scale
        self.written = 0
        self._last_s: float | None = None

    def due(self, stamp_s: float) -> bool:
        return self._last_s is None or stamp_s - self._last_s >= self.period_s

    def maybe_write(
        self,
        stamp_s: float,
        grid: OccupancyGrid | Callable[[], OccupancyGrid],
        trajectory_xy: FloatArray | Sequence[Sequence[float]] | None = None,
    ) -> bool:
        """Write if a period has passed since the last snapshot; returns whether it did.

        ``grid`` may be a callable returning the grid, called only when a snapshot is due
        (for maps that are costly to assemble).
        """
        if not self.due(stamp_s):
            return False
        if not isinstance(grid, OccupancyGrid):
            grid = grid()
        traj = None if trajectory_xy is None else np.asarray(trajectory_xy, dtype=np.float64)
        write_map(self.out_dir, grid, traj, png_scale=self.png_scale)
        self._last_s = stamp_s
        self.written += 1
        return True
