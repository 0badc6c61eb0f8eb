"""Closed loop: the Navigator drives the simulated robot (SimWorld physics, slip, contacts,
falls) to goals in bundled and generated duct worlds; see tests/navsim.py.

This is a representative subset (about 20 goals); ``benchmarks/bench_nav.py`` runs the
full set of more than 200 goals and prints the figures.
"""

from __future__ import annotations

import pytest

from drivers.sim.world import load_world
from drivers.sim.worldgen import generate_world

from .conftest import WORLDS
from .navsim import run_world

pytestmark = pytest.mark.slow


def check(run) -> None:  # type: ignore[no-untyped-def]
    assert run.outcomes, "no goal was tried"
    for o in run.outcomes:
        where = f"{run.name}: goal ({o.goal_map[0]:.2f}, {o.goal_map[1]:.2f})"
        assert o.collisions == 0, f"{where}: {o.collisions} collisions"
        assert o.falls == 0, f"{where}: fell"
        if o.reachable:
            assert o.status == "succeeded", f"{where}: {o.status}: {o.reason}"
        else:
            assert o.status in ("failed", "refused"), f"{where}: {o.status}"
            assert o.reason, f"{where}: failed without a reason"
    for ratio in run.path_ratios:
        assert ratio <= 1.10, f"{run.name}: path {ratio:.3f} x the shortest"


@pytest.mark.parametrize(
    ("name", "reachable", "unreachable"),
    [
        ("t_junction", 3, 0),
        ("l_bend", 2, 0),
        ("trapdoor", 2, 1),
        ("hazard_hole", 1, 1),
        ("hazard_bar", 1, 1),
        ("hazard_bump", 1, 1),
    ],
)
def test_bundled_worlds(name: str, reachable: int, unreachable: int) -> None:
    check(run_world(load_world(WORLDS / f"{name}.toml"), reachable, unreachable))


def test_a_generated_network_with_a_trapdoor_and_a_narrow_branch() -> None:
    world = generate_world(
        21, total_length_m=20.0, loops=True, trapdoors=1, bars=0, bumps=0, narrow_branches=1
    )
    run = run_world(world, 3, 2)
    check(run)
    assert any(not o.reachable for o in run.outcomes)


def test_turning_into_a_branch_as_narrow_as_the_main_duct() -> None:
    """Past a T junction of two 0.30 m ducts the robot must come back and turn into the
    branch: on the centreline the swept circle has 8 mm to spare, so it has to pick the
    roomier spot in the branch's mouth (and not give up on the junction)."""
    from .navsim import ClosedLoop

    loop = ClosedLoop(load_world(WORLDS / "t_junction.toml"), seed=1)
    # map frame = start pose (0.3, 0): the junction is at x = 2.7
    for goal in [(3.4, 0.0), (2.7, 0.83), (0.0, 0.0)]:
        outcome = loop.run_goal(goal, reachable=True, timeout_s=200.0)
        assert outcome.status == "succeeded", (goal, outcome.reason)
        assert outcome.collisions == 0 and outcome.falls == 0


WIDE_DUCT = """
name = "wide_{kind}"
[start]
x = 0.3
y = 0.0
yaw = 0.0
[[duct]]
points = [[0.0, 0.0], [3.0, 0.0]]
width = 0.60
{hazard}
"""
HAZARDS = {
    "bump": "[[bump]]\npolygon = [[1.5, -0.3], [1.6, -0.3], [1.6, 0.3], [1.5, 0.3]]\nheight = 0.04",
    "bar": "[[bar]]\nfrom = [1.5, -0.3]\nto = [1.5, 0.3]\nbottom = 0.05",
}


@pytest.mark.parametrize("kind", sorted(HAZARDS))
def test_a_hazard_across_a_wide_duct_ends_the_duct(kind: str) -> None:
    """A bump or low bar across a 0.60 m duct, met on the way to a goal beyond it: the
    arm's first contact is marked across the whole duct, so the goal fails with "no path"
    at once (a single disc sent the robot round it into the same obstacle, until it
    wedged with its swept circle against the mark), and the robot then drives back."""
    from drivers.sim.world import parse_world

    from .navsim import ClosedLoop

    world = parse_world(WIDE_DUCT.format(kind=kind, hazard=HAZARDS[kind]))
    loop = ClosedLoop(world, seed=2)
    beyond = loop.run_goal((1.7, 0.12), reachable=False, timeout_s=150.0)
    assert beyond.status == "failed", beyond.reason
    assert "no path" in beyond.reason
    assert beyond.collisions == 0 and beyond.falls == 0
    stamps = sorted({h.stamp_s for h in loop.navigator.hazards.hazards})
    assert stamps, "the arm met nothing"
    assert stamps[-1] - stamps[0] < 1.0, f"the robot met the {kind} again at {stamps}"
    spans = [h.y for h in loop.navigator.hazards.hazards]
    assert max(spans) - min(spans) > 0.4, "not marked across the duct"
    back = loop.run_goal((0.1, -0.05), reachable=True, timeout_s=150.0)
    assert back.status == "succeeded", back.reason
    assert back.collisions == 0 and back.falls == 0


def test_a_goal_beside_a_marked_trapdoor_is_reached() -> None:
    """bench_nav's gen-106: a junction whose east exit is a trapdoor, its edge marked by the
    arm as a row of hole discs; the goal 0.14 m short of the marks, where the body fits
    only along them. The map's costmap holds the discs' cells as lethal too; taken for
    walls the local costmap had forgotten (less half a cell, as such walls are), they grew
    every disc by 2.5 cm for the manoeuvres, whose steps were then refused at once: the
    robot backed and drove at the goal over and over until the recoveries ran out."""
    from .navsim import ClosedLoop

    world = generate_world(
        106, total_length_m=45.0, loops=True, trapdoors=1, bars=1, bumps=1, narrow_branches=1
    )
    loop = ClosedLoop(world, seed=3)
    loop.sim.place_in_map(1.70, -3.40, 1.5708)  # in the duct south of the junction
    marks = [(2.064 + 0.0043 * k, -2.819 - 0.0498 * k) for k in range(8)]
    for x, y in marks:  # where the arm found the trapdoor's edge in the benchmark
        loop.navigator.hazards.mark("hole", (x, y), 0.05)
    outcome = loop.run_goal((1.93, -2.97), reachable=True, timeout_s=120.0)
    assert outcome.status == "succeeded", outcome.reason
    assert outcome.collisions == 0 and outcome.falls == 0
