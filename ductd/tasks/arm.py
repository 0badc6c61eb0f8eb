"""The arm task: sweeps the sensor arm side to side across the robot's width, or folds it.

Whoever drives the robot (navigation, recovery) asks for the arm through ``ArmControl``:
``"sweep"`` (the default: the floor and ceiling sensors scan the path ahead) or
``"retract"`` (folded close to the body, before the robot turns in place, so the arm
does not hit the duct walls). A change of request is obeyed at once, not at the end of
the current half sweep.
"""

from __future__ import annotations

from typing import Literal

from drivers.base import Clock
from drivers.servo import ArmServo
from drivers.spec import ArmSpec

from ..clock import Wakeup, sleep_until_or_set

ArmMode = Literal["sweep", "retract"]


class ArmControl:
    """The requested arm mode, shared between the arm task and whoever drives the robot."""

    def __init__(self) -> None:
        self._mode: ArmMode = "sweep"
        self.changed = Wakeup()

    @property
    def mode(self) -> ArmMode:
        return self._mode

    def request(self, mode: ArmMode) -> None:
        if mode != self._mode:
            self._mode = mode
            self.changed.set()


async def sweep_arm(
    servo: ArmServo, clock: Clock, arm: ArmSpec, control: ArmControl | None = None
) -> None:
    """Alternate between the two sweep limits every half period while sweeping is asked."""
    control = control or ArmControl()
    side = 1.0
    half_period_s = arm.sweep_period_s / 2.0
    next_s = clock.now()
    while True:
        if control.mode == "retract":
            await servo.set_target(arm.retracted_angle_rad)
        else:
            await servo.set_target(side * arm.sweep_half_angle_rad)
            side = -side
        next_s += half_period_s
        control.changed.clear()
        await sleep_until_or_set(clock, next_s, control.changed)
        if control.changed.is_set():
            next_s = clock.now()
