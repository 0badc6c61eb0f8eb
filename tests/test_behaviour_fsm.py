"""The behaviour state machine: scripted missions, and random event sequences (hypothesis)
checked against its invariants."""

from __future__ import annotations

import itertools

from hypothesis import settings
from hypothesis import strategies as st
from hypothesis.stateful import RuleBasedStateMachine, invariant, rule

from ductd.behaviour import fsm
from ductd.behaviour.alarm import PATTERNS
from ductd.behaviour.energy import EnergyModel, should_return
from ductd.behaviour.fsm import AlarmKind, Behaviour, State

MOVING = (fsm.Navigate, fsm.NavigateHome)


def states_of(b: Behaviour) -> list[str]:
    return [str(t.target) for t in b.transitions]


def test_a_mission_explores_turns_away_from_a_hole_and_returns() -> None:
    b = Behaviour()
    assert fsm.ChooseGoal() in b.handle(fsm.Start(0.0))
    assert b.handle(fsm.GoalChosen(1.0, 2.0, 0.0, "the only opening")) == [fsm.Navigate(2.0, 0.0)]
    actions = b.handle(fsm.HoleSeen(5.0, 2.5, 0.0))
    assert b.state == State.HOLE_AREA
    assert fsm.MarkHazard("hole", 2.5, 0.0) in actions and fsm.TurnAround() in actions
    assert not any(isinstance(a, MOVING) for a in actions)
    assert b.handle(fsm.GoalChosen(6.0, 9.0, 9.0)) == []  # no goal while turning away
    assert fsm.ChooseGoal() in b.handle(fsm.ManoeuvreDone(8.0))
    assert b.handle(fsm.ExplorationComplete(9.0, "stack empty")) == [fsm.NavigateHome()]
    assert b.handle(fsm.NavSucceeded(20.0)) == [fsm.StopMotors("home")]
    assert b.state == State.DONE
    assert states_of(b)[-3:] == ["return", "snooze", "done"]
    assert all(t.reason for t in b.transitions)


def test_a_return_that_keeps_failing_ends_in_the_away_alarm() -> None:
    b = Behaviour()
    b.handle(fsm.Start(0.0))
    b.handle(fsm.BatteryLow(1.0, "0.1 Wh left"))
    assert b.state == State.RETURN and "battery" in b.transitions[-1].reason
    for k in range(b.config.max_return_failures):
        b.handle(fsm.NavFailed(2.0 + k, "no path"))
    assert b.state == State.ALARM and b.alarm_kind == AlarmKind.AWAY
    assert b.handle(fsm.Resume(9.0)) == [] and b.state == State.ALARM


def test_a_recovery_that_does_not_fit_carries_on_until_none_is_left() -> None:
    b = Behaviour()
    b.handle(fsm.Start(0.0))
    for k in range(b.config.max_recoveries):
        for j in range(b.config.max_goal_failures):
            b.handle(fsm.GoalChosen(k + 0.1 * j, 1.0, 0.0))
            b.handle(fsm.NavFailed(k + 0.1 * j + 0.05, "too close to a wall"))
        assert b.state == State.RECOVERY
        actions = b.handle(fsm.ManoeuvreDone(k + 0.5, False, "cannot back up: obstacle behind"))
        if k < b.config.max_recoveries - 1:
            assert b.state == State.SNOOZE and fsm.ChooseGoal() in actions
            assert "not possible here" in b.transitions[-1].reason
    assert b.state == State.ALARM and b.alarm_kind == AlarmKind.STUCK
    assert "recovery failed" in b.transitions[-1].reason


def test_progress_gives_the_recoveries_back() -> None:
    b = Behaviour()
    b.handle(fsm.Start(0.0))
    for k in range(3 * b.config.max_recoveries):
        b.handle(fsm.GoalChosen(k, 1.0, 0.0))
        b.handle(fsm.Stuck(k + 0.2, "no progress"))
        b.handle(fsm.ManoeuvreDone(k + 0.4, False, "no room to turn"))
        b.handle(fsm.GoalChosen(k + 0.5, 2.0, 0.0))
        b.handle(fsm.NavSucceeded(k + 0.8))
    assert b.state == State.SNOOZE


def test_repeated_recoveries_end_in_the_stuck_alarm() -> None:
    b = Behaviour()
    b.handle(fsm.Start(0.0))
    for k in range(b.config.max_recoveries + 1):
        b.handle(fsm.GoalChosen(k, 1.0, 0.0))
        b.handle(fsm.Stuck(k + 0.5, "no progress for 20 s"))
        if b.state == State.RECOVERY:
            b.handle(fsm.ManoeuvreDone(k + 0.7))
    assert b.state == State.ALARM and b.alarm_kind == AlarmKind.STUCK


def test_commands_are_refused_out_of_state() -> None:
    b = Behaviour()
    assert "not possible" in b.command_allowed("resume")
    assert b.command_allowed("start") == ""
    b.handle(fsm.Start(0.0))
    assert "not possible" in b.command_allowed("start")
    b.handle(fsm.Stop(1.0))
    assert "ended" in b.command_allowed("pause")


def test_alarm_patterns_differ_by_flash_count() -> None:
    def flashes(kind: AlarmKind) -> int:
        p = PATTERNS[kind]
        lit = [p.led_on(t / 100.0) for t in range(int(p.cycle_s * 100))]
        return sum(1 for a, b in itertools.pairwise(lit) if b and not a) + int(lit[0])

    assert [flashes(k) for k in AlarmKind] == [1, 2, 3, 4]
    assert PATTERNS[AlarmKind.STUCK].buzzer_on(0.1)
    assert not PATTERNS[AlarmKind.STUCK].buzzer_on(5.0)


def test_the_return_starts_with_the_margin_not_at_empty() -> None:
    model = EnergyModel(capacity_wh=7.0, idle_w=3.5, motor_w_per_m_s=25.0, full_v=8.4,
                        empty_v=6.4)  # fmt: skip
    assert should_return(model, 8.4, 30.0, 0.08) == ""
    # 30 m at 0.08 m/s draws 5.5 W for 375 s: 0.57 Wh; x1.5 + reserve = 1.02 Wh
    assert should_return(model, 6.4 + 2.0 * 1.0 / 7.0, 30.0, 0.08) != ""  # 1.0 Wh left
    assert should_return(model, 6.4 + 2.0 * 1.1 / 7.0, 30.0, 0.08) == ""  # 1.1 Wh left


coords = st.floats(-20.0, 20.0, allow_nan=False)
reasons = st.text(max_size=8)


class BehaviourMachine(RuleBasedStateMachine):
    """Random event sequences; the invariants below must hold after every step."""

    def __init__(self) -> None:
        super().__init__()
        self.b = Behaviour()
        self.t = 0.0
        self.moving_in_hole_area = False
        self.left_terminal = False
        self.bad_return_exit: list[fsm.Transition] = []

    def send(self, make: type[fsm.Event], *args: object) -> None:
        self.t += 1.0
        before = self.b.state
        count = len(self.b.transitions)
        actions = self.b.handle(make(self.t, *args))
        if before in fsm.TERMINAL and (actions or self.b.state != before):
            self.left_terminal = True
        for transition in self.b.transitions[count:]:
            operator = transition.reason == "stopped by the operator"
            if (
                transition.source == State.RETURN
                and transition.target
                not in (
                    State.SNOOZE,
                    State.ALARM,
                    State.PAUSED,
                    State.STOPPED,
                )
                and not (operator and transition.target == State.DONE)
            ):
                self.bad_return_exit.append(transition)
        # moving while in the hole area, before the turn-away manoeuvre has finished
        moved = any(isinstance(a, MOVING) for a in actions)
        turning = before == State.HOLE_AREA and make is not fsm.ManoeuvreDone
        if moved and (turning or self.b.state == State.HOLE_AREA):
            self.moving_in_hole_area = True

    @rule()
    def start(self) -> None:
        self.send(fsm.Start)

    @rule()
    def pause(self) -> None:
        self.send(fsm.Pause)

    @rule()
    def resume(self) -> None:
        self.send(fsm.Resume)

    @rule()
    def return_home(self) -> None:
        self.send(fsm.ReturnHome)

    @rule(at_home=st.booleans())
    def stop(self, at_home: bool) -> None:
        self.send(fsm.Stop, at_home)

    @rule(x=coords, y=coords)
    def goto(self, x: float, y: float) -> None:
        self.send(fsm.Goto, x, y)

    @rule(x=coords, y=coords, why=reasons)
    def goal(self, x: float, y: float, why: str) -> None:
        self.send(fsm.GoalChosen, x, y, why)

    @rule(why=reasons)
    def complete(self, why: str) -> None:
        self.send(fsm.ExplorationComplete, why)

    @rule()
    def nav_ok(self) -> None:
        self.send(fsm.NavSucceeded)

    @rule(why=reasons)
    def nav_failed(self, why: str) -> None:
        self.send(fsm.NavFailed, why)

    @rule(why=reasons)
    def stuck(self, why: str) -> None:
        self.send(fsm.Stuck, why)

    @rule(why=reasons)
    def dead_end(self, why: str) -> None:
        self.send(fsm.DeadEnd, why)

    @rule(x=coords, y=coords)
    def hole(self, x: float, y: float) -> None:
        self.send(fsm.HoleSeen, x, y)

    @rule(kind=st.sampled_from(["bump", "bar", "wall"]), x=coords, y=coords)
    def contact(self, kind: str, x: float, y: float) -> None:
        self.send(fsm.Contact, kind, x, y)

    @rule(ok=st.booleans(), why=reasons)
    def manoeuvre_done(self, ok: bool, why: str) -> None:
        self.send(fsm.ManoeuvreDone, ok, why)

    @rule(why=reasons)
    def battery_low(self, why: str) -> None:
        self.send(fsm.BatteryLow, why)

    @rule(why=reasons)
    def fault(self, why: str) -> None:
        self.send(fsm.Fault, why)

    @rule()
    def fell(self) -> None:
        self.send(fsm.Fell)

    @rule()
    def home(self) -> None:
        self.send(fsm.HomeReached)

    @invariant()
    def never_moves_in_the_hole_area_before_turning_away(self) -> None:
        assert not self.moving_in_hole_area
        if self.b.state == State.HOLE_AREA:
            assert not self.b.turned_away

    @invariant()
    def nothing_leaves_a_terminal_state(self) -> None:
        assert not self.left_terminal

    @invariant()
    def return_ends_in_snooze_or_the_alarm(self) -> None:
        assert self.bad_return_exit == []
        ts = self.b.transitions
        for a, b in itertools.pairwise(ts):
            if a.source == State.RETURN and a.target == State.SNOOZE:
                assert b.target == State.DONE  # home reached: the mission ends there

    @invariant()
    def every_transition_has_a_reason_and_they_chain(self) -> None:
        ts = self.b.transitions
        assert all(t.reason for t in ts)
        for a, b in itertools.pairwise(ts):
            assert a.target == b.source
        if ts:
            assert ts[-1].target == self.b.state

    @invariant()
    def the_alarm_kind_is_set_exactly_in_the_alarm(self) -> None:
        assert (self.b.alarm_kind is not None) == (self.b.state == State.ALARM)


BehaviourMachine.TestCase.settings = settings(max_examples=300, stateful_step_count=60,
                                              deadline=None)  # fmt: skip
test_behaviour_machine = BehaviourMachine.TestCase
