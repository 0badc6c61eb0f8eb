"""The duct network as a graph, recorded while exploring.

Nodes are the places an explorer notices: the ``start``, ``junction`` s (three or more
openings around the robot), ``dead_end`` s, and the hazards that end a branch (``hole``,
``bar``, ``bump``). Edges are duct runs between two nodes, with the length the robot
travelled along them and their mean inner width.

A place found twice (a loop brings the robot back to a junction it already knows, two
decisions near the same junction) is merged: a new node of a compatible kind within
``merge_m`` of an existing one *is* that node (its position becomes the mean of the
sightings). Junctions merge with junctions and the start; a hazard with one of its kind
or with a dead end (which it then explains). An edge between two nodes already joined
is not added twice; an edge from a node to itself is dropped.

Width is measured on the map perpendicular to the run: from sample points on the run, a
march along the perpendicular both ways to the first non-free cell (``measure_widths``);
an edge's width is the median of its samples (samples at junctions, where the march runs
into a side branch, are long outliers the median ignores).

Export: ``{"nodes": [{"id", "kind", "x_m", "y_m"}], "edges": [{"a", "b", "length_m",
"width_m"}]}`` (``width_m`` is null when nothing could be measured).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from ..slam.grid import FREE
from .types import TrinaryWindow

FloatArray = npt.NDArray[np.float64]

NODE_KINDS = ("start", "junction", "dead_end", "hole", "bar", "bump")
_MERGES_WITH = {
    "start": {"start", "junction"},
    "junction": {"junction", "start"},
    "dead_end": {"dead_end", "hole", "bar", "bump"},
    "hole": {"hole", "dead_end"},
    "bar": {"bar", "dead_end"},
    "bump": {"bump", "dead_end"},
}


@dataclass
class Node:
    id: int
    kind: str
    x_m: float
    y_m: float
    sightings: int = 1


@dataclass
class Edge:
    a: int
    b: int
    length_m: float
    width_m: float | None


@dataclass
class Topology:
    """An incremental graph of the duct network (map frame)."""

    merge_m: float = 0.6
    nodes: list[Node] = field(default_factory=list)
    edges: list[Edge] = field(default_factory=list)

    def add_node(self, kind: str, x_m: float, y_m: float) -> int:
        """The id of a node of ``kind`` at the point: an existing one within ``merge_m``, or new."""
        if kind not in NODE_KINDS:
            raise ValueError(f"node kind must be one of {NODE_KINDS}, got {kind!r}")
        if not (math.isfinite(x_m) and math.isfinite(y_m)):
            raise ValueError(f"node position must be finite, got ({x_m}, {y_m})")
        near = self.nearest(x_m, y_m, kinds=_MERGES_WITH[kind], within_m=self.merge_m)
        if near is not None:
            node = self.nodes[near]
            n = node.sightings
            node.x_m = (node.x_m * n + x_m) / (n + 1)
            node.y_m = (node.y_m * n + y_m) / (n + 1)
            node.sightings = n + 1
            if node.kind == "dead_end" and kind != "dead_end":
                node.kind = kind  # a dead end explained by a hazard is that hazard
            return node.id
        node = Node(len(self.nodes), kind, float(x_m), float(y_m))
        self.nodes.append(node)
        return node.id

    def nearest(
        self,
        x_m: float,
        y_m: float,
        *,
        kinds: set[str] | None = None,
        within_m: float = math.inf,
    ) -> int | None:
        """The id of the nearest node (of one of ``kinds``) within ``within_m``, or None."""
        best, best_d = None, within_m
        for node in self.nodes:
            if kinds is not None and node.kind not in kinds:
                continue
            d = math.hypot(node.x_m - x_m, node.y_m - y_m)
            if d <= best_d:
                best, best_d = node.id, d
        return best

    def add_edge(self, a: int, b: int, length_m: float, width_m: float | None) -> bool:
        """Join two nodes by a run; False (nothing added) for a self loop or a known pair."""
        for node_id in (a, b):
            if not 0 <= node_id < len(self.nodes):
                raise ValueError(f"no node {node_id} (have {len(self.nodes)})")
        if not math.isfinite(length_m) or length_m < 0.0:
            raise ValueError(f"edge length must be finite and >= 0, got {length_m}")
        if a == b or self.joined(a, b):
            return False
        straight = math.hypot(
            self.nodes[a].x_m - self.nodes[b].x_m, self.nodes[a].y_m - self.nodes[b].y_m
        )
        width = None if width_m is None or not math.isfinite(width_m) else float(width_m)
        self.edges.append(Edge(a, b, max(float(length_m), straight), width))
        return True

    def joined(self, a: int, b: int) -> bool:
        return any({e.a, e.b} == {a, b} for e in self.edges)

    def degree(self, node_id: int) -> int:
        return sum(node_id in (e.a, e.b) for e in self.edges)

    def counts(self) -> dict[str, int]:
        out = {kind: 0 for kind in NODE_KINDS}
        for node in self.nodes:
            out[node.kind] += 1
        out["edges"] = len(self.edges)
        return out

    def to_dict(self) -> dict[str, Any]:
        return {
            "nodes": [
                {"id": n.id, "kind": n.kind, "x_m": round(n.x_m, 3), "y_m": round(n.y_m, 3)}
                for n in self.nodes
            ],
            "edges": [
                {
                    "a": e.a,
                    "b": e.b,
                    "length_m": round(e.length_m, 3),
                    "width_m": None if e.width_m is None else round(e.width_m, 3),
                }
                for e in self.edges
            ],
        }

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=1)


def measure_widths(
    tw: TrinaryWindow, points_xy: FloatArray, along_rad: FloatArray, max_m: float = 1.0
) -> FloatArray:
    """Inner width (m) at each point across the direction ``along_rad``; NaN if unmeasured.

    From each point, samples every quarter cell along both perpendiculars; the width is
    the sum of the distances to the first non-free sample each way (NaN when the point
    is not on a free cell or a side runs farther than ``max_m``).
    """
    pts = np.asarray(points_xy, dtype=np.float64).reshape(-1, 2)
    ang = np.broadcast_to(np.asarray(along_rad, dtype=np.float64), (pts.shape[0],))
    res = tw.resolution_m
    steps = np.arange(0.0, max_m, res * 0.25)
    ny, nx = tw.shape
    total = np.zeros(pts.shape[0])
    for sign in (1.0, -1.0):
        ux = -np.sin(ang) * sign
        uy = np.cos(ang) * sign
        sx = pts[:, 0, None] + ux[:, None] * steps[None, :]
        sy = pts[:, 1, None] + uy[:, None] * steps[None, :]
        ix = np.floor(sx / res).astype(np.int64) - tw.ix0
        iy = np.floor(sy / res).astype(np.int64) - tw.iy0
        ok = (ix >= 0) & (ix < nx) & (iy >= 0) & (iy < ny)
        free = np.zeros(sx.shape, dtype=bool)
        free[ok] = tw.values[iy[ok], ix[ok]] == FREE
        blocked = ~free
        first = np.argmax(blocked, axis=1)
        never = ~blocked.any(axis=1)
        side = steps[first]
        side[never | (first == 0)] = np.nan
        total += side
    return total
