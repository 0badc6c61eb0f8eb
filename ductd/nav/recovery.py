"""Getting unstuck: a progress checker and the recovery behaviours.

- ``ProgressChecker``: the robot is *stuck* when it has not moved ``progress_distance_m``
  from where it last made progress for ``progress_timeout_s`` (turning on the spot is not
  progress; the timeout is long enough for a retract-turn-sweep cycle).
- ``RotateRecovery`` (rotate_recovery): one full turn in place, so the laser sees all
  round and refreshes the local costmap; only when the footprint's swept circle
  (radius hypot(front, half width) = 0.136 m) is clear of the local costmap, else it
  fails at once with the measured clearance.
- ``DeadEndRecovery`` (the seed paper's): retract the sweeping arm (and wait for it), back
  up ``backup_distance_m`` while the rolled-out footprint stays clear (a side already
  touching a wall may slide back along it: ``backing_clearance``), then turn
  ``turn_rad`` (pi by default) in place if the swept circle allows, the arm still
  retracted; ``turn_rad=0`` makes it a plain back-up.
- ``clear_obstacles``: empties the local obstacle layer (the laser points) beyond 0.6 m of
  the robot (it cannot re-see the wall behind it); never the hazard layer, which scans
  cannot see.
- ``RecoverySequence``: what the navigator runs when stuck: clear the obstacle layer,
  then a rotation (skipped where it cannot turn), then a back-up; after ``max_recoveries``
  attempts the goal fails with the reason.

A behaviour's ``step(now_s, pose, local)`` returns a ``RecoveryStep``: the command, the
arm request and whether it is running, done or failed (with why). Time is passed in.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .config import NavConfig
from .controller import backing_clearance, footprint_perimeter, rollout, wrap
from .costmap import Costmap, LocalCostmap

Pose = tuple[float, float, float]

RUNNING = "running"
DONE = "done"
FAILED = "failed"


@dataclass(frozen=True, slots=True)
class RecoveryStep:
    v_m_s: float
    w_rad_s: float
    arm: str  # "sweep" | "retract"
    state: str  # RUNNING | DONE | FAILED
    reason: str = ""


class ProgressChecker:
    """No progress of ``distance_m`` within ``timeout_s`` means stuck."""

    def __init__(self, distance_m: float, timeout_s: float) -> None:
        self.distance_m = distance_m
        self.timeout_s = timeout_s
        self._xy: tuple[float, float] | None = None
        self._since_s = 0.0

    def reset(self, now_s: float, xy: tuple[float, float]) -> None:
        self._xy = (float(xy[0]), float(xy[1]))
        self._since_s = now_s

    def stuck(self, now_s: float, xy: tuple[float, float]) -> bool:
        """Update with the current position; True once the timeout has passed."""
        if self._xy is None:
            self.reset(now_s, xy)
            return False
        if math.hypot(xy[0] - self._xy[0], xy[1] - self._xy[1]) >= self.distance_m:
            self.reset(now_s, xy)
            return False
        return now_s - self._since_s >= self.timeout_s

    def idle_for_s(self, now_s: float) -> float:
        return now_s - self._since_s


def swept_circle_clear(local: Costmap | None, pose: Pose, config: NavConfig) -> tuple[bool, float]:
    """Whether the footprint may turn fully about base_link here, and the clearance."""
    if local is None:
        return False, 0.0
    clearance = float(local.clearance_exact(np.array(pose[:2]))[0])
    return clearance >= config.circumscribed_radius_m + config.rotate_margin_m, clearance


class RotateRecovery:
    """One full turn in place (see the module docstring)."""

    def __init__(self, config: NavConfig, turn_rad: float = 2.0 * math.pi) -> None:
        self.config = config
        self.turn_rad = turn_rad
        self._started_s: float | None = None
        self._turned = 0.0
        self._last_yaw = 0.0
        self._retract_since: float | None = None

    def step(self, now_s: float, pose: Pose, local: Costmap | None) -> RecoveryStep:
        cfg = self.config
        if self._started_s is None:
            ok, clearance = swept_circle_clear(local, pose, cfg)
            if not ok:
                return RecoveryStep(
                    0.0,
                    0.0,
                    "sweep",
                    FAILED,
                    f"cannot turn in place: clearance {clearance:.3f} m < swept circle "
                    f"{cfg.circumscribed_radius_m + cfg.rotate_margin_m:.3f} m",
                )
            self._started_s = now_s
            self._last_yaw = pose[2]
        if now_s - self._started_s > cfg.recovery_timeout_s:
            return RecoveryStep(0.0, 0.0, "sweep", FAILED, "rotation recovery timed out")
        if now_s - self._started_s < cfg.arm_retract_s:
            self._last_yaw = pose[2]
            return RecoveryStep(0.0, 0.0, "retract", RUNNING)
        self._turned += abs(wrap(pose[2] - self._last_yaw))
        self._last_yaw = pose[2]
        if self._turned >= abs(self.turn_rad) - 0.05:
            return RecoveryStep(0.0, 0.0, "sweep", DONE)
        ok, clearance = swept_circle_clear(local, pose, cfg)
        if not ok:
            return RecoveryStep(
                0.0, 0.0, "retract", FAILED, f"rotation stopped: clearance {clearance:.3f} m"
            )
        w = math.copysign(min(cfg.max_turn_rate_rad_s, 0.8), self.turn_rad)
        return RecoveryStep(0.0, w, "retract", RUNNING)


class DeadEndRecovery:
    """Retract the arm, back up, turn ``turn_rad`` in place (see the module docstring)."""

    def __init__(self, config: NavConfig, turn_rad: float = math.pi) -> None:
        self.config = config
        self.turn_rad = turn_rad
        self.perimeter = footprint_perimeter(config)
        self._phase = "retract"
        self._phase_s: float | None = None
        self._start_xy = (0.0, 0.0)
        self._turned = 0.0
        self._last_yaw = 0.0
        self._started_s: float | None = None

    @property
    def phase(self) -> str:
        return self._phase

    def step(self, now_s: float, pose: Pose, local: Costmap | None) -> RecoveryStep:
        cfg = self.config
        if self._started_s is None:
            self._started_s = now_s
            self._phase_s = now_s
        if now_s - self._started_s > cfg.recovery_timeout_s:
            return RecoveryStep(
                0.0, 0.0, "retract", FAILED, f"dead-end recovery timed out in {self._phase}"
            )
        assert self._phase_s is not None
        if self._phase == "retract":
            if now_s - self._phase_s < cfg.arm_retract_s:
                return RecoveryStep(0.0, 0.0, "retract", RUNNING)
            self._enter("backup", now_s, pose)
        if self._phase == "backup":
            moved = math.hypot(pose[0] - self._start_xy[0], pose[1] - self._start_xy[1])
            if moved >= cfg.backup_distance_m:
                self._enter("turn", now_s, pose)
            else:
                v = -cfg.backup_speed_m_s
                if local is None:
                    return RecoveryStep(
                        0.0, 0.0, "retract", FAILED, "no local costmap to back up on"
                    )
                times = np.arange(1, 6) * 0.1
                poses = rollout(pose, v, 0.0, times)
                ahead = backing_clearance(
                    local, pose, poses, self.perimeter, cfg.collision_margin_m
                )
                if ahead < cfg.collision_margin_m:
                    if moved > 0.0:
                        self._enter("turn", now_s, pose)  # backed up as far as it goes
                    else:
                        return RecoveryStep(
                            0.0,
                            0.0,
                            "retract",
                            FAILED,
                            f"cannot back up: obstacle behind (clearance {ahead:.3f} m)",
                        )
                else:
                    return RecoveryStep(v, 0.0, "retract", RUNNING)
        if self._phase == "turn":
            if abs(self.turn_rad) < 1e-6:
                return RecoveryStep(0.0, 0.0, "sweep", DONE)
            self._turned += abs(wrap(pose[2] - self._last_yaw))
            self._last_yaw = pose[2]
            remaining = abs(self.turn_rad) - self._turned
            if remaining <= 0.05:
                return RecoveryStep(0.0, 0.0, "sweep", DONE)
            ok, clearance = swept_circle_clear(local, pose, cfg)
            if not ok:
                return RecoveryStep(
                    0.0,
                    0.0,
                    "retract",
                    FAILED,
                    f"cannot turn around here: clearance {clearance:.3f} m < swept circle "
                    f"{cfg.circumscribed_radius_m + cfg.rotate_margin_m:.3f} m",
                )
            w = math.copysign(
                min(cfg.max_turn_rate_rad_s, max(0.3, 2.0 * remaining)), self.turn_rad
            )
            return RecoveryStep(0.0, w, "retract", RUNNING)
        return RecoveryStep(0.0, 0.0, "sweep", DONE)

    def _enter(self, phase: str, now_s: float, pose: Pose) -> None:
        self._phase = phase
        self._phase_s = now_s
        self._start_xy = (pose[0], pose[1])
        self._last_yaw = pose[2]


#: Clearing keeps the laser points this close to the robot (it cannot re-see behind it).
CLEAR_KEEP_M = 0.6


def clear_obstacles(local: LocalCostmap, robot_xy: tuple[float, float] | None = None) -> None:
    """Forget the local costmap's laser points beyond ``CLEAR_KEEP_M`` of the robot (all
    of them without a position); the hazard layer is never cleared."""
    local.clear(robot_xy, CLEAR_KEEP_M if robot_xy is not None else 0.0)


class RecoverySequence:
    """Escalating recoveries for a stuck robot: clear, rotate, back up; bounded."""

    KINDS = ("clear", "rotate", "backup")

    def __init__(self, config: NavConfig) -> None:
        self.config = config
        self.attempts = 0
        self.current: RotateRecovery | DeadEndRecovery | None = None
        self.current_kind = ""
        self.history: list[str] = []

    def reset(self) -> None:
        self.attempts = 0
        self.current = None
        self.current_kind = ""
        self.history.clear()

    @property
    def exhausted(self) -> bool:
        return self.attempts >= self.config.max_recoveries

    def start(self, local: LocalCostmap, robot_xy: tuple[float, float] | None = None) -> str:
        """Begin the next recovery; returns its kind ("" when exhausted)."""
        if self.exhausted:
            return ""
        kind = self.KINDS[min(self.attempts, len(self.KINDS) - 1)]
        self.attempts += 1
        self.current_kind = kind
        if kind == "clear":
            clear_obstacles(local, robot_xy)
            self.current = None
        elif kind == "rotate":
            self.current = RotateRecovery(self.config)
        else:
            self.current = DeadEndRecovery(self.config, turn_rad=0.0)
        return kind

    def step(self, now_s: float, pose: Pose, local: Costmap | None) -> RecoveryStep:
        if self.current is None:
            result = RecoveryStep(0.0, 0.0, "sweep", DONE)
        else:
            result = self.current.step(now_s, pose, local)
        if result.state != RUNNING:
            self.history.append(
                f"{self.current_kind}: {result.state}"
                + (f" ({result.reason})" if result.reason else "")
            )
            self.current = None
        return result
