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
