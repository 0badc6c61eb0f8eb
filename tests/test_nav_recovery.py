"""Progress checking and the recovery behaviours (rotate, dead end, clear, sequence)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ductd.nav.config import NavConfig
from ductd.nav.controller import (
    backing_clearance,
    footprint_clearance,
    footprint_perimeter,
    rollout,
    wrap,
)
from ductd.nav.costmap import HazardLayer, LocalCostmap
from ductd.nav.recovery import (
    DONE,
    FAILED,
    RUNNING,
    DeadEndRecovery,
    ProgressChecker,
    RecoverySequence,
    RotateRecovery,
)

from .test_nav_controller import duct_builder

CONFIG = NavConfig()
DT = 0.05


def run(behaviour, local: LocalCostmap, pose, seconds: float):  # type: ignore[no-untyped-def]
    """Step a behaviour with kinematic integration; returns (pose, steps)."""
    steps = []
    t = 0.0
    while t < seconds:
        step = behaviour.step(t, pose, local.build(pose[:2]))
        steps.append(step)
        if step.state != RUNNING:
            break
        x, y, yaw = rollout(pose, step.v_m_s, step.w_rad_s, [DT])[0]
        pose = (float(x), float(y), float(wrap(yaw)))
        t += DT
    return pose, steps


def test_progress_checker_says_stuck_only_after_the_timeout_without_moving() -> None:
    checker = ProgressChecker(0.05, 10.0)
    assert not checker.stuck(0.0, (0.0, 0.0))
    assert not checker.stuck(9.0, (0.04, 0.0))
    assert checker.stuck(10.5, (0.04, 0.0))
    assert not checker.stuck(11.0, (0.06, 0.0))  # moved: the clock restarts
    assert not checker.stuck(20.0, (0.06, 0.0))
    assert checker.stuck(21.5, (0.06, 0.0))


def test_rotate_recovery_turns_a_full_circle_where_it_fits() -> None:
    _, steps = run(RotateRecovery(CONFIG), duct_builder(0.35), (0.0, 0.0, 0.0), 30.0)
    assert steps[-1].state == DONE
    assert all(s.v_m_s == 0.0 for s in steps)
    turned = sum(abs(s.w_rad_s) * DT for s in steps)
    assert turned >= 2 * math.pi - 0.1
    first_turn = next(i for i, s in enumerate(steps) if s.w_rad_s != 0.0)
    assert first_turn * DT >= CONFIG.arm_retract_s - 1e-9  # the arm folds first
    assert all(s.arm == "retract" for s in steps[:first_turn])


def test_rotate_recovery_refuses_where_the_swept_circle_does_not_fit() -> None:
    _, steps = run(RotateRecovery(CONFIG), duct_builder(0.125), (0.0, 0.0, 0.0), 5.0)
    assert len(steps) == 1 and steps[0].state == FAILED
    assert "swept circle" in steps[0].reason and steps[0].w_rad_s == 0.0


def test_dead_end_recovery_retracts_backs_up_then_turns_around() -> None:
    local = duct_builder(0.30)
    start = (0.5, 0.0, 0.0)
    pose, steps = run(DeadEndRecovery(CONFIG), local, start, 40.0)
    assert steps[-1].state == DONE
    phases = [("retract" if s.v_m_s == 0 and s.w_rad_s == 0 else "move") for s in steps]
    moving = phases.index("move")
    assert moving * DT >= CONFIG.arm_retract_s - 1e-9
    assert all(s.arm == "retract" for s in steps[:-1])  # folded throughout
    backs = [s for s in steps if s.v_m_s < 0]
    assert backs and all(s.w_rad_s == 0.0 for s in backs)
    assert math.hypot(pose[0] - start[0], pose[1] - start[1]) >= CONFIG.backup_distance_m - 0.002
    assert abs(abs(wrap(pose[2] - start[2])) - math.pi) < 0.1


def test_dead_end_recovery_fails_with_the_reason_where_it_cannot_turn() -> None:
    _, steps = run(DeadEndRecovery(CONFIG), duct_builder(0.125), (0.5, 0.0, 0.0), 40.0)
    assert steps[-1].state == FAILED
    assert "cannot turn around" in steps[-1].reason


def test_the_sequence_escalates_and_is_bounded_and_clearing_keeps_hazards() -> None:
    hazards = HazardLayer()
    local = LocalCostmap(CONFIG, hazards)
    xs = np.arange(-1.4, 1.4, 0.01)
    local.add_points(0.0, np.column_stack([xs, np.full_like(xs, 0.2)]), (0.0, 0.0))
    hazards.mark("hole", (0.3, 0.0), 0.05)
    sequence = RecoverySequence(CONFIG)
    kinds = []
    while not sequence.exhausted:
        kinds.append(sequence.start(local, (0.0, 0.0)))
    assert kinds == ["clear", "rotate", "backup"][: CONFIG.max_recoveries]
    assert sequence.start(local, (0.0, 0.0)) == ""
    assert len(hazards) == 1  # never cleared
    kept = local.points()
    assert len(kept) and (np.hypot(*kept.T) <= 0.6 + 1e-9).all()


def _line(x0: float, y0: float, x1: float, y1: float) -> np.ndarray:
    n = max(2, round(math.hypot(x1 - x0, y1 - y0) / 0.004))
    return np.column_stack([np.linspace(x0, x1, n), np.linspace(y0, y1, n)])


@pytest.mark.parametrize(
    ("walls", "backs"),
    [
        # a side wall 3 mm into the right edge (in the estimate), nothing behind
        ([(-0.04, -0.077, 0.10, -0.077)], True),
        # the same, and a wall across the duct 1.5 cm behind the rear edge
        ([(-0.04, -0.077, 0.10, -0.077), (-0.125, -0.2, -0.125, 0.2)], False),
        # a wall closing in towards the back: it touches the rear corner
        ([(-0.115, -0.079, 0.20, -0.10)], False),
    ],
)
def test_backing_slides_along_a_touching_side_wall_only(
    walls: list[tuple[float, float, float, float]], backs: bool
) -> None:
    """Backing straight: a side touching a wall (the smallest clearance 0) may slide back
    along it; something behind, or a wall closing in towards the back, still stops it."""
    local = LocalCostmap(CONFIG, HazardLayer())
    local.add_points(0.0, np.vstack([_line(*w) for w in walls]), (0.0, 0.0))
    costmap = local.build((0.0, 0.0))
    pose = (0.0, 0.0, 0.0)
    poses = rollout(pose, -0.03, 0.0, np.arange(1, 6) * 0.1)
    perimeter = footprint_perimeter(CONFIG)
    assert footprint_clearance(costmap, np.array([pose]), perimeter)[0] < 0.006
    clearance = backing_clearance(costmap, pose, poses, perimeter, CONFIG.collision_margin_m)
    assert (clearance >= CONFIG.collision_margin_m) == backs
