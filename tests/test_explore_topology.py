"""The duct graph: merging places seen twice, edges, widths, JSON, and what Map Edge records."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from drivers.sim.geometry import WorldGeometry
from drivers.sim.world import load_world
from ductd.explore.harness import rasterise_world, run_exploration
from ductd.explore.mapedge import MapEdgeExplorer
from ductd.explore.topology import Topology, measure_widths

WORLDS = Path(__file__).resolve().parent.parent / "configs" / "worlds"


def test_a_place_found_twice_is_one_node() -> None:
    topo = Topology(merge_m=0.6)
    a = topo.add_node("junction", 2.0, 0.0)
    b = topo.add_node("junction", 2.3, 0.1)  # the same junction, seen again round a loop
    c = topo.add_node("junction", 3.5, 0.0)  # another one
    assert a == b != c
    assert topo.nodes[a].x_m == pytest.approx(2.15)
    assert topo.nodes[a].sightings == 2


def test_hazards_merge_only_with_their_kind_and_explain_dead_ends() -> None:
    topo = Topology()
    hole = topo.add_node("hole", 1.0, 0.0)
    assert topo.add_node("bar", 1.1, 0.0) != hole
    dead = topo.add_node("dead_end", 5.0, 0.0)
    assert topo.add_node("bump", 5.1, 0.0) == dead
    assert topo.nodes[dead].kind == "bump"


def test_edges_are_not_doubled_nor_self_loops() -> None:
    topo = Topology()
    a, b = topo.add_node("start", 0.0, 0.0), topo.add_node("junction", 3.0, 0.0)
    assert topo.add_edge(a, b, 3.2, 0.3)
    assert not topo.add_edge(b, a, 3.4, 0.3)
    assert not topo.add_edge(a, a, 1.0, 0.3)
    assert topo.degree(a) == 1
    assert topo.add_edge(a, topo.add_node("dead_end", 0.0, 4.0), 1.0, None)
    assert topo.edges[-1].length_m == pytest.approx(4.0)  # never shorter than the straight line


def test_bad_nodes_and_edges_are_refused() -> None:
    topo = Topology()
    with pytest.raises(ValueError, match="node kind"):
        topo.add_node("portal", 0.0, 0.0)
    with pytest.raises(ValueError, match="finite"):
        topo.add_node("start", float("nan"), 0.0)
    a = topo.add_node("start", 0.0, 0.0)
    with pytest.raises(ValueError, match="no node 7"):
        topo.add_edge(a, 7, 1.0, 0.3)
    with pytest.raises(ValueError, match="length"):
        topo.add_edge(a, topo.add_node("dead_end", 1.0, 0.0), -1.0, 0.3)


def test_json_export_has_the_documented_shape() -> None:
    topo = Topology()
    a, b = topo.add_node("start", 0.0, 0.0), topo.add_node("hole", 1.2345, 0.0)
    topo.add_edge(a, b, 1.25, None)
    data = json.loads(topo.to_json())
    assert set(data) == {"nodes", "edges"}
    assert data["nodes"][1] == {"id": 1, "kind": "hole", "x_m": 1.234, "y_m": 0.0} or data["nodes"][
        1
    ] == {"id": 1, "kind": "hole", "x_m": 1.235, "y_m": 0.0}
    assert data["edges"] == [{"a": 0, "b": 1, "length_m": 1.25, "width_m": None}]


@pytest.mark.parametrize(("name", "width"), [("straight", 0.30), ("loop", 0.35)])
def test_widths_measured_across_the_run(name: str, width: float) -> None:
    tw = rasterise_world(WorldGeometry(load_world(WORLDS / f"{name}.toml")))
    pts = np.array([[1.0, 0.0], [1.5, 0.0], [0.5, 0.0]])
    if name == "loop":  # the loop's south side, map frame: y = -2, running along x
        pts = np.array([[3.0, -2.0], [4.0, -2.0], [5.0, -2.0]])
    widths = measure_widths(tw, pts, np.zeros(3))
    assert np.all(np.abs(widths - width) <= 0.06)
    assert np.isnan(measure_widths(tw, np.array([[-5.0, -5.0]]), np.zeros(1))).all()


def test_map_edge_records_start_hazards_and_dead_ends() -> None:
    explorers: list[MapEdgeExplorer] = []

    def make() -> MapEdgeExplorer:
        explorers.append(MapEdgeExplorer())
        return explorers[-1]

    result = run_exploration(load_world(WORLDS / "trapdoor.toml"), make)
    assert result.outcome == "complete"
    counts = explorers[0].topology.counts()
    assert counts["start"] == 1
    assert counts["hole"] == 1
    assert counts["edges"] >= 1
    hole = next(n for n in explorers[0].topology.nodes if n.kind == "hole")
    assert hole.x_m == pytest.approx(2.7, abs=0.3) and hole.y_m == pytest.approx(1.5, abs=0.3)
    for edge in explorers[0].topology.to_dict()["edges"]:
        assert edge["length_m"] > 0.0
        assert edge["width_m"] is None or 0.15 <= edge["width_m"] <= 0.7
