"""The offline harness: both explorers finish small worlds, map them, fall nowhere."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from drivers.sim.geometry import WorldGeometry
from drivers.sim.world import load_world
from drivers.sim.worldgen import generate_world
from ductd.explore.frontier import FrontierExplorer
from ductd.explore.harness import HarnessConfig, is_tree, run_exploration
from ductd.explore.mapedge import MapEdgeExplorer
from ductd.explore.types import Explorer, Goal

WORLDS = Path(__file__).resolve().parent.parent / "configs" / "worlds"


@pytest.mark.parametrize("name", ["t_junction", "loop", "trapdoor", "l_bend"])
def test_map_edge_explores_bundled_worlds(name: str) -> None:
    result = run_exploration(load_world(WORLDS / f"{name}.toml"), MapEdgeExplorer)
    assert result.outcome == "complete", result.log
    assert result.explored_fraction >= 0.99
    assert result.falls == 0 and result.collisions == 0
    assert result.home_m < float("inf")  # a way home on the robot's own map
    if result.tree:
        assert result.tour_ratio <= 1.1


@pytest.mark.parametrize("name", ["t_junction", "trapdoor"])
def test_frontier_baseline_explores_bundled_worlds(name: str) -> None:
    result = run_exploration(load_world(WORLDS / f"{name}.toml"), FrontierExplorer)
    assert result.outcome == "complete"
    assert result.explored_fraction >= 0.99
    assert result.falls == 0


def test_a_small_generated_network_with_hazards() -> None:
    world = generate_world(5, total_length_m=30.0, trapdoors=1, bars=1, bumps=1, narrow_branches=1)
    result = run_exploration(world, MapEdgeExplorer)
    assert result.outcome == "complete"
    assert result.explored_fraction >= 0.99
    assert result.falls == 0 and result.collisions == 0


def test_hazards_are_found_by_the_arm_before_the_wheels_reach_them() -> None:
    result = run_exploration(load_world(WORLDS / "trapdoor.toml"), MapEdgeExplorer)
    assert result.hazards == 1
    assert result.summary["hazards"] == 1
    assert result.falls == 0


class _Reckless:
    """Drives straight on along the duct, whatever is there (to check the harness)."""

    def __init__(self) -> None:
        self.hazards: list[str] = []

    def decide(self, grid, pose, now_s):  # type: ignore[no-untyped-def]
        return Goal(pose[0] + 0.5, 0.0, "on", 0)

    def report_failure(self, goal, reason):  # type: ignore[no-untyped-def]
        raise RuntimeError("stop")

    def report_dead_end(self, x_m, y_m, reason):  # type: ignore[no-untyped-def]
        raise RuntimeError(reason)

    def report_hazard(self, kind, x_m, y_m):  # type: ignore[no-untyped-def]
        self.hazards.append(kind)

    def summary(self):  # type: ignore[no-untyped-def]
        return {"explorer": "reckless"}


def test_the_harness_reports_the_hole_to_the_explorer() -> None:
    reckless = _Reckless()

    def make() -> Explorer:
        return reckless

    with pytest.raises(RuntimeError, match="hole"):
        run_exploration(load_world(WORLDS / "hazard_hole.toml"), make)
    assert reckless.hazards == ["hole"]


def test_tree_detection_and_config_checks() -> None:
    assert is_tree(WorldGeometry(load_world(WORLDS / "t_junction.toml")))
    assert not is_tree(WorldGeometry(load_world(WORLDS / "loop.toml")))
    with pytest.raises(ValueError, match="fine_m"):
        HarnessConfig(fine_m=0.5, step_m=0.25)


def test_turns_that_do_not_fit_are_refused_when_checked() -> None:
    """With ``check_turns`` the harness makes a turn in place only if the footprint fits;
    Map Edge's partial look-behind turns in a 0.30 m duct fit (none refused at the start)."""
    world = load_world(WORLDS / "hazard_wall.toml")

    class TurnRound:
        def __init__(self) -> None:
            self.calls = 0

        def decide(self, grid: object, pose: tuple[float, float, float], now_s: float) -> object:
            self.calls += 1
            if self.calls == 1:  # straight into the wall: a half turn against it
                return Goal(pose[0], pose[1] - 0.06, "squeeze", 0, math.pi / 2)
            from ductd.explore.types import Complete

            return Complete("done")

        def report_failure(self, goal: Goal, reason: str) -> None: ...
        def report_dead_end(self, x_m: float, y_m: float, reason: str) -> None: ...
        def report_hazard(self, kind: str, x_m: float, y_m: float) -> None: ...
        def summary(self) -> dict[str, object]:
            return {"explorer": "turn-round"}

    checked = HarnessConfig(check_turns=True)
    refused = run_exploration(world, TurnRound, config=checked)  # type: ignore[arg-type]
    assert refused.summary["turns_refused"] == 1
    allowed = run_exploration(world, TurnRound)  # type: ignore[arg-type]
    assert allowed.summary["turns_refused"] == 0
    from ductd.explore.mapedge import MapEdgeConfig

    def partial() -> MapEdgeExplorer:
        return MapEdgeExplorer(MapEdgeConfig(partial_look_turns=True))

    mapedge = run_exploration(world, partial, config=checked)
    assert mapedge.summary["partial_look_turns"] == 2
    assert mapedge.summary["turns_refused"] == 0
