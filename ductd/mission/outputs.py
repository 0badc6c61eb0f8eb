"""What a mission leaves in its run folder, written atomically (temporary file, rename).

``map.pgm`` + ``map.yaml`` (ROS map_server, map frame = start pose), ``map.png`` (the map
with the estimated path in red, the true path in blue when there is one, the start in
green and every hazard found as a numbered marker), ``trajectory.csv``, ``hazards.json``,
``topology.json`` and ``report.json``.
"""

from __future__ import annotations

import io
import json
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
from PIL import Image, ImageDraw

from ..slam.grid import GridWindow, OccupancyGrid
from ..slam.mapio import atomic_write_bytes, trinary_image, write_map
from .trace import TrajectoryTrace

FloatArray = npt.NDArray[np.float64]

#: Marker colours of the hazard kinds on ``map.png``.
HAZARD_COLOURS = {
    "hole": (200, 0, 200),
    "bar": (230, 140, 0),
    "bump": (230, 200, 0),
    "wall": (120, 60, 0),
    "dead_end": (0, 150, 150),
    "stuck": (255, 0, 0),
}


@dataclass(frozen=True)
class Hazard:
    """Something found on the way, in the map frame."""

    kind: str  # one of HAZARD_COLOURS
    x_m: float
    y_m: float
    t_s: float
    detail: str = ""


def hazards_json(hazards: Sequence[Hazard]) -> str:
    return json.dumps([asdict(h) for h in hazards], indent=1) + "\n"


def _pixels(xy: FloatArray, window: GridWindow, height: int, scale: int) -> FloatArray:
    ox, oy = window.origin_xy
    col = (xy[:, 0] - ox) / window.resolution_m
    row = height - (xy[:, 1] - oy) / window.resolution_m
    return np.column_stack([col, row]) * scale


def map_picture(
    grid: OccupancyGrid,
    trace: TrajectoryTrace,
    hazards: Sequence[Hazard],
    *,
    scale: int = 3,
) -> bytes:
    """``map.png``: the trinary map, both paths, the start, the numbered hazards."""
    window = grid.full_window()
    if window.values.size == 0:
        window = grid.window(0, 0, 1, 1)
    image = trinary_image(grid, window)
    height = image.shape[0]
    rgb = Image.fromarray(image).convert("RGB")
    rgb = rgb.resize((rgb.width * scale, rgb.height * scale), Image.Resampling.NEAREST)
    draw = ImageDraw.Draw(rgb)
    for xy, colour in ((trace.truth_xy(), (60, 90, 230)), (trace.estimate_xy(), (220, 30, 30))):
        xy = xy[np.isfinite(xy).all(axis=1)]
        if xy.shape[0] > 1:
            px = _pixels(xy, window, height, scale)
            draw.line([(float(a), float(b)) for a, b in px], fill=colour, width=max(1, scale // 2))
    x0, y0 = _pixels(np.zeros((1, 2)), window, height, scale)[0]
    r = 2 * scale
    draw.ellipse([x0 - r, y0 - r, x0 + r, y0 + r], outline=(0, 170, 0), width=2)
    if hazards:
        xy = np.array([(h.x_m, h.y_m) for h in hazards], dtype=np.float64)
        for number, (hazard, (px, py)) in enumerate(
            zip(hazards, _pixels(xy, window, height, scale), strict=True), start=1
        ):
            colour = HAZARD_COLOURS.get(hazard.kind, (0, 0, 0))
            draw.rectangle([px - r, py - r, px + r, py + r], outline=colour, width=2)
            draw.text((px + r + 1, py - r), str(number), fill=colour)
    buffer = io.BytesIO()
    rgb.save(buffer, format="PNG")
    return buffer.getvalue()


def write_run_outputs(
    out_dir: Path,
    grid: OccupancyGrid,
    trace: TrajectoryTrace,
    hazards: Sequence[Hazard],
    topology: dict[str, Any],
    report: dict[str, Any],
) -> None:
    """Every file of the run folder (see the module doc)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    write_map(out_dir, grid, trace.estimate_xy())
    atomic_write_bytes(out_dir / "map.png", map_picture(grid, trace, hazards))
    atomic_write_bytes(out_dir / "trajectory.csv", trace.csv().encode())
    atomic_write_bytes(out_dir / "hazards.json", hazards_json(hazards).encode())
    atomic_write_bytes(out_dir / "topology.json", (json.dumps(topology, indent=1) + "\n").encode())
    atomic_write_bytes(out_dir / "report.json", (json.dumps(report, indent=1) + "\n").encode())
