"""The behaviour state machine of the mission (the seed paper's states, plus what a robot
left alone in a duct also needs: pause, operator commands, terminal alarms).

States
    idle        waiting for ``start`` (or a ``goto``)
    snooze      between two navigation steps: the explorer picks the next goal
    navigate    driving to an exploration goal (or an operator's ``goto`` point)
    hole_area   a hole was found: it is marked, the branch is a dead end; the robot turns
                away (the only motion allowed here) and then carries on with the stack
    recovery    stuck: rotate recovery; dead end: retract the arm, back up, turn 180°;
                a manoeuvre that does not fit is counted and the mission carries on,
                until ``max_recoveries`` in a row have been used
    return      driving back to the start pose
    paused      the operator paused; ``resume`` goes back to what was interrupted
    done        terminal: the mission ended at home (or the operator stopped it there)
    stopped     terminal: the operator stopped the mission away from home
    alarm       terminal: stuck beyond recovery, faulted, fell, or finished away from home;
                the buzzer and LEDs say which (``alarm_kind``)

``Behaviour.handle(event)`` returns the actions for the task shell to carry out, and
records every transition with its reason. It reads no clock: time comes in the events.

Invariants (checked by the property-based test):
- in ``hole_area`` no ``Navigate``/``NavigateHome`` is issued before the turn-away is done;
- ``return`` ends only in ``snooze`` (home reached, then ``done``) or ``alarm``, unless the
  operator pauses or stops it (``paused``, ``stopped``, or ``done`` when stopped at home);
- nothing leaves a terminal state.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import StrEnum


class State(StrEnum):
    IDLE = "idle"
    SNOOZE = "snooze"
    NAVIGATE = "navigate"
    HOLE_AREA = "hole_area"
    RECOVERY = "recovery"
    RETURN = "return"
    PAUSED = "paused"
    DONE = "done"
    STOPPED = "stopped"
    ALARM = "alarm"


TERMINAL = frozenset({State.DONE, State.STOPPED, State.ALARM})


class AlarmKind(StrEnum):
    STUCK = "stuck"  # stuck beyond recovery
    FAULTED = "faulted"  # a device or the software failed
    AWAY = "away_from_home"  # finished (or the return failed) away from the start
    FELL = "fell"


# -- events ------------------------------------------------------------------------------


@dataclass(frozen=True)
class Event:
    t_s: float


@dataclass(frozen=True)
class Start(Event):
    pass


@dataclass(frozen=True)
class Pause(Event):
    pass


@dataclass(frozen=True)
class Resume(Event):
    pass


@dataclass(frozen=True)
class ReturnHome(Event):
    pass


@dataclass(frozen=True)
class Stop(Event):
    at_home: bool = False


@dataclass(frozen=True)
class Goto(Event):
    x_m: float = 0.0
    y_m: float = 0.0


@dataclass(frozen=True)
class GoalChosen(Event):
    x_m: float = 0.0
    y_m: float = 0.0
    why: str = ""


@dataclass(frozen=True)
class ExplorationComplete(Event):
    why: str = ""


@dataclass(frozen=True)
class NavSucceeded(Event):
    pass


@dataclass(frozen=True)
class NavFailed(Event):
    why: str = ""


@dataclass(frozen=True)
class Stuck(Event):
    why: str = ""


@dataclass(frozen=True)
class DeadEnd(Event):
    why: str = ""


@dataclass(frozen=True)
class HoleSeen(Event):
    x_m: float = 0.0
    y_m: float = 0.0


@dataclass(frozen=True)
class Contact(Event):
    kind: str = "bump"  # "bump" | "bar" | "wall"
    x_m: float = 0.0
    y_m: float = 0.0


@dataclass(frozen=True)
class ManoeuvreDone(Event):
    ok: bool = True
    why: str = ""


@dataclass(frozen=True)
class BatteryLow(Event):
    why: str = ""


@dataclass(frozen=True)
class Fault(Event):
    why: str = ""


@dataclass(frozen=True)
class Fell(Event):
    pass


@dataclass(frozen=True)
class HomeReached(Event):
    pass


# -- actions -----------------------------------------------------------------------------


@dataclass(frozen=True)
class Action:
    pass


@dataclass(frozen=True)
class StopMotors(Action):
    why: str


@dataclass(frozen=True)
class Navigate(Action):
    x_m: float
    y_m: float


@dataclass(frozen=True)
class NavigateHome(Action):
    pass


@dataclass(frozen=True)
class ChooseGoal(Action):
    """Ask the explorer for the next goal (answer with GoalChosen/ExplorationComplete)."""


@dataclass(frozen=True)
class MarkHazard(Action):
    kind: str
    x_m: float
    y_m: float


@dataclass(frozen=True)
class ReportDeadEnd(Action):
    why: str


@dataclass(frozen=True)
class ReportGoalFailed(Action):
    why: str


@dataclass(frozen=True)
class TurnAround(Action):
    """Retract the arm, back up a few centimetres, turn 180° in place (ManoeuvreDone)."""


@dataclass(frozen=True)
class RotateRecovery(Action):
    """Turn in place to clear the local view (answer with ManoeuvreDone)."""


@dataclass(frozen=True)
class SoundAlarm(Action):
    kind: AlarmKind


@dataclass(frozen=True)
class Transition:
    t_s: float
    source: State
    target: State
    reason: str


@dataclass
class BehaviourConfig:
    max_goal_failures: int = 3  # consecutive failed goals before a rotate recovery
    max_recoveries: int = 3  # consecutive recoveries without progress before the alarm
    max_return_failures: int = 3  # failed attempts to plan/drive home before the alarm


@dataclass
class Behaviour:
    config: BehaviourConfig = field(default_factory=BehaviourConfig)
    state: State = State.IDLE
    transitions: list[Transition] = field(default_factory=list)
    alarm_kind: AlarmKind | None = None
    turned_away: bool = True  # False from a hole until the turn-away manoeuvre is done
    return_pending: str = ""  # a return asked for while turning away from a hole
    goto_active: bool = False
    _paused_from: State = State.IDLE
    _goal_failures: int = 0
    _recoveries: int = 0
    _return_failures: int = 0
    _exploration_complete: bool = False

    # -- the one entry point -----------------------------------------------------------

    def handle(self, event: Event) -> list[Action]:
        if self.state in TERMINAL:
            return []
        handler = getattr(self, f"_on_{type(event).__name__}", None)
        if handler is None:
            return []
        actions: list[Action] = handler(event)
        return actions

    def command_allowed(self, command: str) -> str:
        """Why ``command`` cannot be taken now ("" when it can)."""
        s = self.state
        if s in TERMINAL:
            return f"the mission has ended ({s})"
        allowed = {
            "start": {State.IDLE},
            "pause": set(State) - TERMINAL - {State.PAUSED, State.IDLE},
            "resume": {State.PAUSED},
            "return_home": set(State) - TERMINAL - {State.RETURN, State.IDLE},
            "stop": set(State) - TERMINAL,
            "goto": {State.IDLE, State.PAUSED},
        }
        if command not in allowed:
            return f"unknown command {command!r}"
        if s not in allowed[command]:
            return f"'{command}' is not possible in state '{s}'"
        return ""

    # -- helpers -----------------------------------------------------------------------

    def _go(self, t_s: float, target: State, reason: str) -> None:
        self.transitions.append(Transition(t_s, self.state, target, reason))
        self.state = target

    def _alarm(self, t_s: float, kind: AlarmKind, reason: str) -> list[Action]:
        self._go(t_s, State.ALARM, reason)
        self.alarm_kind = kind
        return [StopMotors(reason), SoundAlarm(kind)]

    def _snooze(self, t_s: float, reason: str) -> list[Action]:
        if self.return_pending:
            why, self.return_pending = self.return_pending, ""
            return self._return(t_s, why)
        self._go(t_s, State.SNOOZE, reason)
        return [StopMotors(reason), ChooseGoal()]

    def _return(self, t_s: float, reason: str) -> list[Action]:
        self._go(t_s, State.RETURN, reason)
        self.goto_active = False
        self._return_failures = 0
        return [NavigateHome()]

    # -- operator ----------------------------------------------------------------------

    def _on_Start(self, e: Start) -> list[Action]:
        if self.state != State.IDLE:
            return []
        return self._snooze(e.t_s, "mission started")

    def _on_Pause(self, e: Pause) -> list[Action]:
        if self.state in (State.PAUSED, State.IDLE):
            return []
        self._paused_from = self.state
        self._go(e.t_s, State.PAUSED, "paused by the operator")
        return [StopMotors("paused")]

    def _on_Resume(self, e: Resume) -> list[Action]:
        if self.state != State.PAUSED:
            return []
        back = self._paused_from
        reason = "resumed by the operator"
        if back == State.RETURN:
            return self._return(e.t_s, reason)
        if back == State.HOLE_AREA and not self.turned_away:
            self._go(e.t_s, State.HOLE_AREA, reason)
            return [TurnAround()]
        if back == State.IDLE:
            self._go(e.t_s, State.IDLE, reason)
            return []
        return self._snooze(e.t_s, reason)  # navigate, recovery, snooze: decide afresh

    def _on_ReturnHome(self, e: ReturnHome) -> list[Action]:
        if self.state in (State.RETURN, State.IDLE):
            return []
        reason = "return asked by the operator"
        if self.state == State.HOLE_AREA and not self.turned_away:
            self.return_pending = reason
            return []
        return self._return(e.t_s, reason)

    def _on_Stop(self, e: Stop) -> list[Action]:
        target = State.DONE if e.at_home else State.STOPPED
        self._go(e.t_s, target, "stopped by the operator")
        return [StopMotors("stopped by the operator")]

    def _on_Goto(self, e: Goto) -> list[Action]:
        if self.state not in (State.IDLE, State.PAUSED):
            return []
        self._paused_from = State.PAUSED if self.state == State.PAUSED else State.IDLE
        self.goto_active = True
        self._go(e.t_s, State.NAVIGATE, f"goto ({e.x_m:.2f}, {e.y_m:.2f}) asked by the operator")
        return [Navigate(e.x_m, e.y_m)]

    # -- exploration -------------------------------------------------------------------

    def _on_GoalChosen(self, e: GoalChosen) -> list[Action]:
        if self.state != State.SNOOZE:
            return []
        why = f": {e.why}" if e.why else ""
        self._go(e.t_s, State.NAVIGATE, f"goal ({e.x_m:.2f}, {e.y_m:.2f}){why}")
        return [Navigate(e.x_m, e.y_m)]

    def _on_ExplorationComplete(self, e: ExplorationComplete) -> list[Action]:
        if self.state != State.SNOOZE:
            return []
        self._exploration_complete = True
        return self._return(e.t_s, f"exploration complete{': ' + e.why if e.why else ''}")

    def _on_NavSucceeded(self, e: NavSucceeded) -> list[Action]:
        if self.state == State.NAVIGATE:
            self._goal_failures = 0
            self._recoveries = 0
            if self.goto_active:
                self.goto_active = False
                back = self._paused_from
                self._go(e.t_s, back, "goto reached")
                return [StopMotors("goto reached")]
            return self._snooze(e.t_s, "goal reached")
        if self.state == State.RETURN:
            return self._on_HomeReached(HomeReached(e.t_s))
        return []

    def _on_NavFailed(self, e: NavFailed) -> list[Action]:
        if self.state == State.NAVIGATE:
            if self.goto_active:
                self.goto_active = False
                self._go(e.t_s, self._paused_from, f"goto failed: {e.why}")
                return [StopMotors("goto failed")]
            self._goal_failures += 1
            actions: list[Action] = [ReportGoalFailed(e.why)]
            if self._goal_failures >= self.config.max_goal_failures:
                return actions + self._recover(e.t_s, "stuck", f"goals keep failing: {e.why}")
            return actions + self._snooze(e.t_s, f"goal failed: {e.why}")
        if self.state == State.RETURN:
            self._return_failures += 1
            if self._return_failures >= self.config.max_return_failures:
                return self._alarm(e.t_s, AlarmKind.AWAY, f"cannot get home: {e.why}")
            return [NavigateHome()]
        return []

    def _on_Stuck(self, e: Stuck) -> list[Action]:
        if self.state in (State.NAVIGATE, State.SNOOZE):
            return self._recover(e.t_s, "stuck", e.why or "no progress")
        if self.state == State.RETURN:
            return self._on_NavFailed(NavFailed(e.t_s, e.why or "stuck"))
        if self.state == State.RECOVERY:
            return self._alarm(e.t_s, AlarmKind.STUCK, f"stuck during recovery: {e.why}")
        return []

    def _on_DeadEnd(self, e: DeadEnd) -> list[Action]:
        if self.state not in (State.NAVIGATE, State.SNOOZE):
            return []
        return [ReportDeadEnd(e.why), *self._recover(e.t_s, "dead_end", e.why or "dead end")]

    def _recover(self, t_s: float, kind: str, reason: str) -> list[Action]:
        self._recoveries += 1
        if self._recoveries > self.config.max_recoveries:
            return self._alarm(t_s, AlarmKind.STUCK, f"stuck beyond recovery: {reason}")
        self._goal_failures = 0
        self._go(t_s, State.RECOVERY, f"{kind.replace('_', ' ')}: {reason}")
        manoeuvre: Action = TurnAround() if kind == "dead_end" else RotateRecovery()
        return [StopMotors(reason), manoeuvre]

    # -- hazards -----------------------------------------------------------------------

    def _on_HoleSeen(self, e: HoleSeen) -> list[Action]:
        mark = MarkHazard("hole", e.x_m, e.y_m)
        if self.state == State.NAVIGATE and not self.goto_active:
            self.turned_away = False
            self._go(e.t_s, State.HOLE_AREA, f"hole at ({e.x_m:.2f}, {e.y_m:.2f})")
            return [StopMotors("hole ahead"), mark, ReportDeadEnd("hole"), TurnAround()]
        if self.state == State.NAVIGATE:  # an operator's goto: stop there
            self.goto_active = False
            self._go(e.t_s, self._paused_from, "goto stopped: hole ahead")
            return [StopMotors("hole ahead"), mark]
        if self.state == State.RETURN:
            return [StopMotors("hole ahead"), mark, NavigateHome()]  # replan around it
        return [mark]

    def _on_Contact(self, e: Contact) -> list[Action]:
        mark = MarkHazard(e.kind, e.x_m, e.y_m)
        if self.state == State.NAVIGATE and not self.goto_active:
            return [
                mark,
                ReportDeadEnd(f"{e.kind} contact"),
                *self._recover(e.t_s, "dead_end", f"{e.kind} contact"),
            ]
        if self.state == State.RETURN:
            return [StopMotors(f"{e.kind} contact"), mark, NavigateHome()]
        return [mark]

    def _on_ManoeuvreDone(self, e: ManoeuvreDone) -> list[Action]:
        if self.state == State.HOLE_AREA:
            self.turned_away = True
            if not e.ok:
                return self._alarm(e.t_s, AlarmKind.STUCK, f"cannot turn away: {e.why}")
            return self._snooze(e.t_s, "turned away from the hole")
        if self.state == State.RECOVERY:
            if not e.ok and self._recoveries >= self.config.max_recoveries:
                return self._alarm(e.t_s, AlarmKind.STUCK, f"recovery failed: {e.why}")
            if not e.ok:
                # the manoeuvre did not fit here (no room to back up or turn): the robot
                # has not moved, so carry on with the next goal; the recovery still
                # counts, and the next one that fails this way with none left is the alarm
                return self._snooze(e.t_s, f"recovery not possible here ({e.why}); carrying on")
            return self._snooze(e.t_s, "recovered")
        return []

    # -- higher priority ---------------------------------------------------------------

    def _on_BatteryLow(self, e: BatteryLow) -> list[Action]:
        if self.state in (State.RETURN, State.IDLE, State.PAUSED):
            return []
        reason = f"battery: {e.why}" if e.why else "battery low"
        if self.state == State.HOLE_AREA and not self.turned_away:
            self.return_pending = reason
            return []
        return self._return(e.t_s, reason)

    def _on_Fault(self, e: Fault) -> list[Action]:
        return self._alarm(e.t_s, AlarmKind.FAULTED, f"fault: {e.why}")

    def _on_Fell(self, e: Fell) -> list[Action]:
        return self._alarm(e.t_s, AlarmKind.FELL, "fell into a hole")

    def _on_HomeReached(self, e: HomeReached) -> list[Action]:
        if self.state != State.RETURN:
            return []
        self._go(e.t_s, State.SNOOZE, "home reached")
        self._go(e.t_s, State.DONE, "mission complete" if self._exploration_complete else
                 "back home")  # fmt: skip
        return [StopMotors("home")]
