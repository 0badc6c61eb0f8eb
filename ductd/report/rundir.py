"""Reading a run directory (what ``ductd sim --out DIR`` leaves) for the report.

Required: ``map.yaml`` (ROS map_server, with its image) and ``trajectory.csv``. Optional,
each reported as missing when absent: ``hazards.json``, ``topology.json``,
``report.json`` (with an optional ``profile``), ``video/index.csv``. A file that is there
but malformed is a :class:`~ductd.video.index.RunFileError` naming the file and what is
wrong; extra keys in the JSON files are tolerated (the explorer may add fields).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from ..slam.mapio import read_pgm
from ..video.index import INDEX_NAME, FrameIndex, RunFileError, Trajectory, read_index
from ..video.index import read_trajectory as _read_trajectory

FloatArray = npt.NDArray[np.float64]

HAZARD_KINDS = ("hole", "bar", "bump", "dead_end", "stuck", "wall")
NODE_KINDS = ("start", "junction", "dead_end", "hole", "bar", "bump")


@dataclass(frozen=True)
class MapImage:
    """The trinary map: ``pixels[row, col]``, row 0 the highest y (as in the PGM)."""

    pixels: npt.NDArray[np.uint8]
    resolution_m: float
    origin_xy: tuple[float, float]  # map-frame position of the lower-left corner

    @property
    def height(self) -> int:
        return int(self.pixels.shape[0])

    @property
    def width(self) -> int:
        return int(self.pixels.shape[1])

    def to_pixels(self, xy: npt.ArrayLike, scale: float) -> FloatArray:
        """Map-frame points (N, 2) to (column, row) pixel positions at ``scale``."""
        pts = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        col = (pts[:, 0] - self.origin_xy[0]) / self.resolution_m
        row = self.height - (pts[:, 1] - self.origin_xy[1]) / self.resolution_m
        return np.column_stack([col, row]) * scale


@dataclass(frozen=True)
class Hazard:
    kind: str
    x_m: float
    y_m: float
    t_s: float | None
    detail: str


@dataclass(frozen=True)
class Node:
    id: int
    kind: str
    x_m: float
    y_m: float


@dataclass(frozen=True)
class Edge:
    a: int
    b: int
    length_m: float
    width_m: float | None


@dataclass(frozen=True)
class Topology:
    nodes: tuple[Node, ...]
    edges: tuple[Edge, ...]

    def node(self, node_id: int) -> Node:
        return next(n for n in self.nodes if n.id == node_id)


@dataclass
class RunData:
    folder: Path
    map: MapImage
    trajectory: Trajectory
    hazards: list[Hazard] | None
    topology: Topology | None
    summary: dict[str, Any] | None
    video: FrameIndex | None
    video_dir: Path
    missing: list[str] = field(default_factory=list)  # optional files not found

    @property
    def profile(self) -> dict[str, Any] | None:
        if self.summary is None:
            return None
        profile = self.summary.get("profile")
        return profile if isinstance(profile, dict) else None


def load_run(folder: Path | str) -> RunData:
    """Everything the report shows, validated; raises :class:`RunFileError`."""
    folder = Path(folder)
    if not folder.is_dir():
        raise RunFileError(folder, "not a folder")
    missing: list[str] = []

    def optional(name: str) -> Path | None:
        path = folder / name
        if path.exists():
            return path
        missing.append(name)
        return None

    map_image = read_map(folder / "map.yaml")
    trajectory = _required(folder / "trajectory.csv", _read_trajectory)
    hazards_path = optional("hazards.json")
    topology_path = optional("topology.json")
    summary_path = optional("report.json")
    video_dir = folder / "video"
    index_path = optional(f"video/{INDEX_NAME}")
    return RunData(
        folder=folder,
        map=map_image,
        trajectory=trajectory,
        hazards=read_hazards(hazards_path) if hazards_path else None,
        topology=read_topology(topology_path) if topology_path else None,
        summary=read_summary(summary_path) if summary_path else None,
        video=read_index(index_path) if index_path else None,
        video_dir=video_dir,
        missing=missing,
    )


def _required(path: Path, reader: Any) -> Any:
    if not path.exists():
        raise RunFileError(path, "missing (every run directory has it)")
    return reader(path)


# ------------------------------------------------------------------------------ map


def read_map(yaml_path: Path) -> MapImage:
    """``map.yaml`` and the PGM it names (flat ROS map_server YAML, no YAML library)."""
    if not yaml_path.exists():
        raise RunFileError(yaml_path, "missing (every run directory has it)")
    try:
        text = yaml_path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise RunFileError(yaml_path, f"cannot read: {exc}") from None
    fields: dict[str, str] = {}
    for number, raw in enumerate(text.splitlines(), start=1):
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        key, sep, value = line.partition(":")
        if not sep:
            raise RunFileError(yaml_path, f"expected 'key: value', got {raw!r}", line=number)
        fields[key.strip()] = value.strip().strip("'\"")
    for key in ("image", "resolution", "origin"):
        if key not in fields:
            raise RunFileError(yaml_path, f"no '{key}'")
    try:
        resolution = float(fields["resolution"])
        origin = [float(v) for v in fields["origin"].strip("[]").split(",")]
    except ValueError:
        raise RunFileError(yaml_path, "resolution and origin must be numbers") from None
    if not (math.isfinite(resolution) and resolution > 0):
        raise RunFileError(yaml_path, f"resolution must be positive, got {resolution}")
    if len(origin) != 3 or not all(math.isfinite(v) for v in origin):
        raise RunFileError(yaml_path, f"origin must be [x, y, yaw], got {fields['origin']}")
    image_path = yaml_path.parent / fields["image"]
    if not image_path.exists():
        raise RunFileError(image_path, f"missing (named by {yaml_path.name})")
    try:
        pixels = read_pgm(image_path)
    except (OSError, ValueError, IndexError) as exc:
        raise RunFileError(image_path, f"not a readable 8-bit binary PGM ({exc})") from None
    if pixels.size == 0:
        raise RunFileError(image_path, "empty image")
    return MapImage(np.ascontiguousarray(pixels), resolution, (origin[0], origin[1]))


# ---------------------------------------------------------------------- JSON files


def _load_json(path: Path) -> Any:
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError) as exc:
        raise RunFileError(path, f"cannot read: {exc}") from None
    except json.JSONDecodeError as exc:
        raise RunFileError(path, f"not valid JSON: {exc.msg}", line=exc.lineno) from None


def _number(path: Path, where: str, value: Any, *, allow_none: bool = False) -> float | None:
    if value is None and allow_none:
        return None
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise RunFileError(path, f"{where} must be a finite number, got {value!r}")
    return float(value)


def _finite(path: Path, where: str, value: Any) -> float:
    number = _number(path, where, value)
    assert number is not None
    return number


def read_hazards(path: Path) -> list[Hazard]:
    data = _load_json(path)
    if not isinstance(data, list):
        raise RunFileError(path, "must be a list of hazards")
    hazards = []
    for i, item in enumerate(data):
        where = f"[{i}]"
        if not isinstance(item, dict):
            raise RunFileError(path, f"{where} must be an object")
        kind = item.get("kind")
        if not isinstance(kind, str) or not kind:
            raise RunFileError(path, f"{where}.kind must be one of {', '.join(HAZARD_KINDS)}")
        detail = item.get("detail", "")
        hazards.append(
            Hazard(
                kind=kind,
                x_m=_finite(path, f"{where}.x_m", item.get("x_m")),
                y_m=_finite(path, f"{where}.y_m", item.get("y_m")),
                t_s=_number(path, f"{where}.t_s", item.get("t_s"), allow_none=True),
                detail=detail if isinstance(detail, str) else json.dumps(detail),
            )
        )
    return hazards


def read_topology(path: Path) -> Topology:
    data = _load_json(path)
    if not isinstance(data, dict) or not isinstance(data.get("nodes"), list):
        raise RunFileError(path, "must be an object with 'nodes' and 'edges' lists")
    edges_data = data.get("edges", [])
    if not isinstance(edges_data, list):
        raise RunFileError(path, "'edges' must be a list")
    nodes = []
    for i, item in enumerate(data["nodes"]):
        where = f"nodes[{i}]"
        if not isinstance(item, dict):
            raise RunFileError(path, f"{where} must be an object")
        node_id = item.get("id")
        if isinstance(node_id, bool) or not isinstance(node_id, int):
            raise RunFileError(path, f"{where}.id must be an integer, got {node_id!r}")
        kind = item.get("kind")
        if not isinstance(kind, str):
            raise RunFileError(path, f"{where}.kind must be one of {', '.join(NODE_KINDS)}")
        nodes.append(
            Node(
                node_id,
                kind,
                _finite(path, f"{where}.x_m", item.get("x_m")),
                _finite(path, f"{where}.y_m", item.get("y_m")),
            )
        )
    ids = [n.id for n in nodes]
    if len(set(ids)) != len(ids):
        raise RunFileError(path, "node ids must be unique")
    edges = []
    for i, item in enumerate(edges_data):
        where = f"edges[{i}]"
        if not isinstance(item, dict):
            raise RunFileError(path, f"{where} must be an object")
        a, b = item.get("a"), item.get("b")
        if a not in ids or b not in ids:
            raise RunFileError(path, f"{where} joins {a!r} and {b!r}, not both known node ids")
        length = _finite(path, f"{where}.length_m", item.get("length_m"))
        width = _number(path, f"{where}.width_m", item.get("width_m"), allow_none=True)
        if length < 0 or (width is not None and width < 0):
            raise RunFileError(path, f"{where}: lengths and widths cannot be negative")
        edges.append(Edge(int(a), int(b), length, width))
    return Topology(tuple(nodes), tuple(edges))


def read_summary(path: Path) -> dict[str, Any]:
    data = _load_json(path)
    if not isinstance(data, dict):
        raise RunFileError(path, "must be a JSON object")
    profile = data.get("profile")
    if profile is not None:
        if not isinstance(profile, dict):
            raise RunFileError(path, "profile must be an object with 'tasks' and 'topics'")
        for key in ("tasks", "topics"):
            rows = profile.get(key, [])
            if not isinstance(rows, list) or not all(isinstance(r, dict) for r in rows):
                raise RunFileError(path, f"profile.{key} must be a list of objects")
    return data
