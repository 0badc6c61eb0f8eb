"""The motor task: obeys velocity commands within the limits, with a deadman and the
safety interlock in the path.

The motors are commanded at ``control_hz``. A command older than ``deadman_s`` stops
them at once (no ramp: stop on doubt), and so does a safety sensor (bumper, floor,
ceiling) that has not been read for a few of its periods. With an interlock
(``ductd.interlock``) every command is also asked about: a refused one stops the motors
at once, an allowed one is ramped to through allowed velocities. The safety sensors'
samples come in through :meth:`MotorTask.safety_sample` as they arrive (the sensor
tasks' hook): a sample that trips the interlock wakes the task, which commands zero in
the same instant instead of at its next tick. Whatever ends the task, cancellation
included, the last thing it does is command zero.

Every stop (the reason the motors are held at zero changing kind: interlock, safety
sensor, deadman, no command yet) and every release is published on ``events`` and
counted (``motor_stops_<kind>``, ``motor_releases``); the interlock's own trips and
releases are too (``interlock_stops[_<sensor>]``, ``interlock_releases[_<sensor>]``).
"""

from __future__ import annotations

import math
from typing import Any

from drivers.base import Clock
from drivers.bumper import BumperState
from drivers.ceiling import CeilingRange
from drivers.floor import FloorRange
from drivers.motors import Motors
from drivers.servo import ServoState

from ..bus.messages import MotorState, VelocityCommand
from ..bus.session import PolledSubscription, Publisher, Subscription
from ..clock import Wakeup, sleep_until_or_set
from ..config import LimitsConfig
from ..interlock import Interlock, Transition
from ..motion import ZERO, BodyVelocity, clamp_velocity, ramp_velocity, wheel_speeds
from ..safety import SafetySensors
from .state import DaemonState, EventLog

#: Just past the deadman time, so the stop is certain when the task wakes for it.
DEADMAN_EPS_S = 1e-6

# The kinds of reason the motors are held at zero (events and counters name them).
SAFETY_SENSOR = "safety_sensor"
NO_COMMAND = "no_command"
DEADMAN = "deadman"
INTERLOCK = "interlock"


class MotorTask:
    def __init__(
        self,
        motors: Motors,
        clock: Clock,
        limits: LimitsConfig,
        wheel_base_m: float,
        commands: Subscription[VelocityCommand] | PolledSubscription[VelocityCommand],
        publisher: Publisher[MotorState],
        state: DaemonState,
        safety: SafetySensors | None = None,
        publish_every: int = 5,
        *,
        interlock: Interlock | None = None,
        events: EventLog | None = None,
    ) -> None:
        self.motors = motors
        self.clock = clock
        self.limits = limits
        self.wheel_base_m = wheel_base_m
        self.commands = commands
        self.publisher = publisher
        self.state = state
        self.safety = safety
        self.interlock = interlock
        self.events = events
        self.publish_every = publish_every
        self.velocity = ZERO
        self._target = ZERO
        self._last_command_s = -math.inf
        self._held_kind = ""  # the kind of reason the motors were last held at zero
        self._wake = Wakeup()

    # ------------------------------------------------------------------ sample hooks

    def safety_sample(self, name: str, sample: Any) -> None:
        """A safety sensor's (or the arm's) sample, as it arrives: freshness, interlock."""
        if self.safety is not None and name in self.safety.names:
            self.safety.seen(name, self.clock.now())
        interlock = self.interlock
        if interlock is None:
            return
        transition: Transition | None = None
        if isinstance(sample, FloorRange):
            transition = interlock.floor(sample)
        elif isinstance(sample, CeilingRange):
            transition = interlock.ceiling(sample)
        elif isinstance(sample, BumperState):
            transition = interlock.bumper(sample)
        elif isinstance(sample, ServoState):
            interlock.arm(sample)
        if transition is not None:
            self._report_transition(transition)
            if transition.kind == "stop":
                self._wake.set()  # act now, not at the next control tick

    def _report_transition(self, transition: Transition) -> None:
        counters = self.state.counters
        kind = "stops" if transition.kind == "stop" else "releases"
        counters[f"interlock_{kind}"] += 1
        counters[f"interlock_{kind}_{transition.source}"] += 1
        if self.events is not None:
            message = f"{transition.kind}: {transition.reason}"
            if transition.kind == "stop":
                self.events.emit("warning", "interlock", message)
            else:
                self.events.emit("info", "interlock", message)

    # ------------------------------------------------------------------ control

    def _hold(self, now_s: float) -> tuple[str, str]:
        """(kind, reason) the motors must be held at zero for, before the interlock."""
        if self.safety is not None and (missing := self.safety.missing(now_s)):
            return SAFETY_SENSOR, missing
        if self._last_command_s == -math.inf:
            return NO_COMMAND, "waiting for a velocity command"
        if now_s - self._last_command_s > self.limits.deadman_s:
            return DEADMAN, f"deadman: no velocity command for {self.limits.deadman_s:g} s"
        return "", ""

    def stopped_reason(self, now_s: float) -> str:
        return self._hold(now_s)[1]

    def _take_commands(self, now_s: float) -> None:
        command = self.commands.latest()
        if command is not None:
            self.state.counters["velocity_commands"] += 1
            self._target = clamp_velocity(
                BodyVelocity(command.v_m_s, command.w_rad_s),
                self.limits.max_speed_m_s,
                self.limits.max_turn_rate_rad_s,
            )
            self._last_command_s = now_s

    def update(self, now_s: float, dt_s: float) -> tuple[float, float, str]:
        """One control step: returns (left, right) wheel speeds and why they are zero."""
        self._take_commands(now_s)
        kind, reason = self._hold(now_s)
        if not kind and self.interlock is not None:
            refused = self.interlock.judge(self._target, now_s)
            if refused:
                kind, reason = INTERLOCK, f"interlock: {refused}"
        if kind:
            self.velocity = ZERO
        else:
            ramped = ramp_velocity(
                self.velocity,
                self._target,
                self.limits.max_accel_m_s2,
                self.limits.max_turn_accel_rad_s2,
                dt_s,
            )
            if self.interlock is not None:  # through allowed velocities only
                ramped = self.interlock.limit(ramped, now_s)
            self.velocity = ramped
        self._report_hold(kind, reason)
        left, right = wheel_speeds(self.velocity, self.wheel_base_m)
        return left, right, reason

    def _report_hold(self, kind: str, reason: str) -> None:
        """An event and a count when the kind of hold changes (a stop or a release)."""
        if kind == self._held_kind:
            return
        previous, self._held_kind = self._held_kind, kind
        counters = self.state.counters
        if kind:
            counters[f"motor_stops_{kind}"] += 1
        else:
            counters["motor_releases"] += 1
        if self.events is None:
            return
        if kind == NO_COMMAND:
            self.events.emit("info", "motors", f"stopped: {reason}")
        elif kind:
            self.events.emit("warning", "motors", f"stopped: {reason}")
        else:
            self.events.emit("info", "motors", f"released ({previous.replace('_', ' ')} cleared)")

    async def run(self) -> None:
        period_s = 1.0 / self.limits.control_hz
        tick = 0
        last_reason = None
        next_s = last_s = self.clock.now()
        last_s -= period_s
        try:
            while True:
                self._wake.clear()
                now_s = self.clock.now()
                left, right, reason = self.update(now_s, now_s - last_s)
                last_s = now_s
                await self.motors.set_wheel_speeds(left, right)
                on_tick = now_s >= next_s
                if (on_tick and tick % self.publish_every == 0) or reason != last_reason:
                    self._publish(now_s, left, right, reason)
                last_reason = reason
                if on_tick:
                    tick += 1
                while next_s <= now_s:
                    next_s += period_s
                # a stream that stops is caught at its deadline, not up to a tick after
                wake_s = next_s
                deadman_at_s = self._last_command_s + self.limits.deadman_s + DEADMAN_EPS_S
                if not reason and now_s < deadman_at_s < wake_s:
                    wake_s = deadman_at_s
                await sleep_until_or_set(self.clock, wake_s, self._wake)
        finally:
            self.velocity = ZERO
            await self.motors.stop()
            self._publish(self.clock.now(), 0.0, 0.0, "daemon stopping")

    def _publish(self, now_s: float, left: float, right: float, reason: str) -> None:
        message = MotorState(
            stamp_s=now_s,
            v_m_s=self.velocity.v_m_s,
            w_rad_s=self.velocity.w_rad_s,
            left_m_s=left,
            right_m_s=right,
            stopped_reason=reason,
            last_command_s=None if self._last_command_s == -math.inf else self._last_command_s,
        )
        self.state.motors = message
        self.publisher.put(message)
