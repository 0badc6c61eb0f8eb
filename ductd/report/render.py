"""The report's pictures, drawn with Pillow and returned as PNG bytes.

Every picture of the map shares one pixel mapping (:class:`MapView`): the map's cells
scaled by an integer factor (or shrunk, for a very large map) so that the longer side is
about ``target_px``. Map cells keep their PGM grey (free white, occupied black, unknown
grey); the estimated path is red, the true path (simulation only) blue, the start a green
ring, the end a black square; hazards are numbered discs coloured by kind.
"""

from __future__ import annotations

import io
import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from PIL import Image, ImageDraw, ImageFont

from ..video.index import Trajectory, poses_at
from .rundir import Hazard, MapImage, Topology

FloatArray = npt.NDArray[np.float64]
RGB = tuple[int, int, int]

ESTIMATE = (220, 30, 30)
TRUTH = (30, 90, 230)
START = (0, 160, 0)
END = (0, 0, 0)
EDGE = (240, 140, 0)
FILMED = (60, 170, 90)

HAZARD_COLOURS: dict[str, RGB] = {
    "hole": (150, 0, 200),
    "bar": (255, 120, 0),
    "bump": (140, 90, 40),
    "dead_end": (0, 150, 150),
    "stuck": (230, 0, 110),
    "wall": (90, 90, 90),
}
NODE_COLOURS: dict[str, RGB] = {
    "start": START,
    "junction": (30, 90, 230),
    **{k: v for k, v in HAZARD_COLOURS.items() if k in ("dead_end", "hole", "bar", "bump")},
}
OTHER = (120, 120, 120)


def _font(size: int) -> ImageFont.FreeTypeFont | ImageFont.ImageFont:
    return ImageFont.load_default(size=size)


@dataclass(frozen=True)
class MapView:
    """Map cells to picture pixels: ``scale`` pixels per cell."""

    map: MapImage
    scale: float

    @classmethod
    def fit(cls, map_image: MapImage, target_px: int = 900, max_scale: int = 10) -> MapView:
        fit = target_px / max(map_image.width, map_image.height)
        scale = float(min(max_scale, math.floor(fit))) if fit >= 1 else fit
        return cls(map_image, scale)

    @property
    def size_px(self) -> tuple[int, int]:
        return (
            max(1, round(self.map.width * self.scale)),
            max(1, round(self.map.height * self.scale)),
        )

    def px(self, xy: npt.ArrayLike) -> FloatArray:
        return self.map.to_pixels(xy, self.scale)

    def base(self, *, faded: bool = False) -> Image.Image:
        grey = Image.fromarray(self.map.pixels, mode="L")
        if faded:  # lighter, so that drawings on top stand out
            lighter = np.clip(150.0 + 0.4 * self.map.pixels, 0, 255).astype(np.uint8)
            grey = Image.fromarray(lighter, mode="L")
        resample = Image.Resampling.NEAREST if self.scale >= 1 else Image.Resampling.BOX
        return grey.resize(self.size_px, resample).convert("RGB")

    @property
    def line_px(self) -> int:
        return max(2, round(min(self.scale, 6) / 2))


def png_bytes(image: Image.Image) -> bytes:
    buffer = io.BytesIO()
    image.save(buffer, format="PNG", optimize=True)
    return buffer.getvalue()


def _polyline(draw: ImageDraw.ImageDraw, px: FloatArray, colour: RGB, width: int) -> None:
    """Draw the finite runs of ``px`` (a NaN breaks the line)."""
    ok: npt.NDArray[np.bool_] = np.asarray(np.isfinite(px).all(axis=1))
    breaks = np.nonzero(np.diff(ok.astype(np.int8)) != 0)[0] + 1
    for run in np.split(np.arange(len(px)), breaks):
        if run.size > 1 and ok[run[0]]:
            draw.line([tuple(p) for p in px[run].tolist()], fill=colour, width=width, joint="curve")


def _decimate(points: FloatArray, max_points: int = 5000) -> FloatArray:
    step = max(1, math.ceil(len(points) / max_points))
    return points if step == 1 else np.vstack([points[::step], points[-1:]])


def draw_paths(image: Image.Image, view: MapView, traj: Trajectory) -> None:
    """The true path (if known) under the estimated one, the start and end marks."""
    draw = ImageDraw.Draw(image)
    width = view.line_px
    if traj.has_truth:
        _polyline(draw, view.px(_decimate(traj.truth[:, :2])), TRUTH, width)
    estimate = view.px(_decimate(traj.pose[:, :2]))
    _polyline(draw, estimate, ESTIMATE, width)
    r = max(4, 2 * width)
    x0, y0 = estimate[0]
    draw.ellipse([x0 - r, y0 - r, x0 + r, y0 + r], outline=START, width=max(2, width))
    x1, y1 = estimate[-1]
    draw.rectangle([x1 - r / 2, y1 - r / 2, x1 + r / 2, y1 + r / 2], fill=END)


def draw_hazards(image: Image.Image, view: MapView, hazards: list[Hazard]) -> None:
    """Numbered discs (1, 2, ... in the order of the hazard table)."""
    if not hazards:
        return
    draw = ImageDraw.Draw(image)
    radius = max(7, round(view.line_px * 3))
    font = _font(max(10, round(radius * 1.3)))
    centres = view.px([[h.x_m, h.y_m] for h in hazards])
    for number, (hazard, (cx, cy)) in enumerate(zip(hazards, centres, strict=True), start=1):
        colour = HAZARD_COLOURS.get(hazard.kind, OTHER)
        box = [cx - radius, cy - radius, cx + radius, cy + radius]
        draw.ellipse(box, fill=colour, outline=(255, 255, 255), width=2)
        draw.text((cx, cy), str(number), fill=(255, 255, 255), font=font, anchor="mm")


def map_picture(view: MapView, traj: Trajectory, hazards: list[Hazard] | None) -> bytes:
    image = view.base()
    draw_paths(image, view, traj)
    draw_hazards(image, view, hazards or [])
    return png_bytes(image)


def topology_picture(view: MapView, topology: Topology) -> bytes:
    """Branches as orange lines labelled with number and length, nodes by kind and id."""
    image = view.base(faded=True)
    draw = ImageDraw.Draw(image)
    font = _font(13)
    width = max(3, view.line_px + 1)
    positions = {n.id: view.px([[n.x_m, n.y_m]])[0] for n in topology.nodes}
    for edge in topology.edges:
        a, b = positions[edge.a], positions[edge.b]
        draw.line([tuple(a), tuple(b)], fill=EDGE, width=width)
    for number, edge in enumerate(topology.edges, start=1):
        mid = (positions[edge.a] + positions[edge.b]) / 2
        label = f"b{number} {edge.length_m:.1f} m"
        draw.text(tuple(mid), label, fill=(0, 0, 0), font=font, anchor="mm",
                  stroke_width=3, stroke_fill=(255, 255, 255))  # fmt: skip
    radius = max(6, 2 * view.line_px)
    for node in topology.nodes:
        cx, cy = positions[node.id]
        colour = NODE_COLOURS.get(node.kind, OTHER)
        draw.ellipse([cx - radius, cy - radius, cx + radius, cy + radius], fill=colour)
        draw.text((cx + radius + 2, cy - radius - 2), str(node.id), fill=(0, 0, 0), font=font,
                  anchor="ld", stroke_width=2, stroke_fill=(255, 255, 255))  # fmt: skip
    return png_bytes(image)


def where_picture(view: MapView, traj: Trajectory, cells_xy: FloatArray, cell_m: float) -> bytes:
    """The map with the filmed regions shaded green and the path, for clicking on."""
    image = view.base()
    overlay = Image.new("RGBA", image.size, (0, 0, 0, 0))
    draw = ImageDraw.Draw(overlay)
    half = cell_m / 2
    corners_lo = view.px(cells_xy + np.array([-half, half]))  # top-left: low x, high y
    corners_hi = view.px(cells_xy + np.array([half, -half]))
    for (x0, y0), (x1, y1) in zip(corners_lo.tolist(), corners_hi.tolist(), strict=True):
        draw.rectangle([x0, y0, x1, y1], fill=(*FILMED, 70))
    image = Image.alpha_composite(image.convert("RGBA"), overlay).convert("RGB")
    _polyline(ImageDraw.Draw(image), view.px(_decimate(traj.pose[:, :2])), ESTIMATE, 1)
    return png_bytes(image)


def error_plot(traj: Trajectory, width_px: int = 860, height_px: int = 240) -> bytes | None:
    """Position error of the estimate against the truth over time, or None without truth."""
    if not traj.has_truth:
        return None
    truth = poses_at(traj, traj.t_s, truth=True)
    error = np.hypot(traj.pose[:, 0] - truth[:, 0], traj.pose[:, 1] - truth[:, 1])
    ok = np.isfinite(error)
    t, error = traj.t_s[ok], error[ok]
    image = Image.new("RGB", (width_px, height_px), (255, 255, 255))
    draw = ImageDraw.Draw(image)
    font = _font(12)
    left, right, top, bottom = 60, 15, 12, 36
    x_span = max(float(t[-1] - t[0]), 1e-9)
    y_max = _nice_ceiling(float(error.max()) if error.size else 0.0)
    px_x = left + (t - t[0]) / x_span * (width_px - left - right)
    px_y = height_px - bottom - error / y_max * (height_px - top - bottom)
    draw.rectangle([left, top, width_px - right, height_px - bottom], outline=(0, 0, 0))
    for k in range(5):  # y ticks
        value = y_max * k / 4
        y = height_px - bottom - k / 4 * (height_px - top - bottom)
        draw.line([left - 4, y, left, y], fill=(0, 0, 0))
        draw.text((left - 6, y), f"{value:.2f}", fill=(0, 0, 0), font=font, anchor="rm")
    x_step = _nice_ceiling(x_span / 6)
    for value in np.arange(math.ceil(t[0] / x_step) * x_step, t[-1] + 1e-9, x_step):
        x = left + (value - t[0]) / x_span * (width_px - left - right)
        draw.line([x, height_px - bottom, x, height_px - bottom + 4], fill=(0, 0, 0))
        draw.text((x, height_px - bottom + 6), f"{value:g}", fill=(0, 0, 0), font=font,
                  anchor="ma")  # fmt: skip
    draw.text((left, height_px - 4), "daemon time, s", fill=(0, 0, 0), font=font, anchor="ld")
    draw.text((4, top), "m", fill=(0, 0, 0), font=font, anchor="la")
    points = np.column_stack([px_x, px_y])
    _polyline(draw, _decimate(points, 4000), ESTIMATE, 2)
    return png_bytes(image)


def _nice_ceiling(value: float) -> float:
    """The smallest of 1, 2, 2.5, 5 x 10^k at or above ``value`` (at least 0.01)."""
    value = max(value, 0.01)
    power = 10 ** math.floor(math.log10(value))
    for step in (1.0, 2.0, 2.5, 5.0, 10.0):
        if step * power >= value * (1 - 1e-12):
            return step * power
    return 10 * power
