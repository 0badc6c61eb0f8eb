"""The safety interlock as pure steps, and the motor task that asks it."""

from __future__ import annotations

import asyncio
import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.bumper import BumperState
from drivers.ceiling import CeilingRange
from drivers.ceiling.sim import in_valid_band, sharp_voltage_v
from drivers.ceiling.trinket import sharp_range_m
from drivers.floor import FloorRange
from drivers.servo import ServoState
from drivers.spec import RobotSpec
from ductd.bus.messages import LogEvent, MotorState, VelocityCommand
from ductd.clock import SimClock, sleep_until_or_set
from ductd.config import LimitsConfig
from ductd.interlock import (
    Interlock,
    InterlockConfig,
    Source,
    approach_rates,
    bumper_hazard,
    ceiling_hazard,
    floor_hazard,
)
from ductd.motion import BodyVelocity
from ductd.safety import SafetySensors
from ductd.tasks.motor import MotorTask
from ductd.tasks.state import DaemonState, EventLog

SPEC = RobotSpec()
CONFIG = InterlockConfig.from_spec(SPEC)
FLOOR_OK_M = SPEC.arm.floor_sensor_height_m
AHEAD = 0.0  # arm angle straight ahead: tip at (0.21, 0)
SIDE = SPEC.arm.sweep_half_angle_rad  # the sweep's left end: tip at (0.17, 0.08)
RETRACTED = SPEC.arm.retracted_angle_rad


def arm_at(stamp_s: float, angle_rad: float) -> ServoState:
    return ServoState(stamp_s, angle_rad, angle_rad)


def hole(stamp_s: float) -> FloorRange:
    return FloorRange(stamp_s, None, 7)


def floor_ok(stamp_s: float) -> FloorRange:
    return FloorRange(stamp_s, FLOOR_OK_M, 0)


def interlock_with_arm(angle_rad: float, t_s: float = 0.0) -> Interlock:
    interlock = Interlock(CONFIG)
    interlock.arm(arm_at(t_s, angle_rad))
    return interlock


FORWARD = BodyVelocity(0.1, 0.0)
BACK = BodyVelocity(-0.05, 0.0)
TURN = BodyVelocity(0.0, 1.0)


# --------------------------------------------------------------------------- readings


@pytest.mark.parametrize(
    ("sample", "expected"),
    [
        (FloorRange(0.0, 0.030, 0), ""),
        (FloorRange(0.0, 0.042, 0), ""),  # within the climbable height + noise
        (FloorRange(0.0, None, 7), "hole"),
        (FloorRange(0.0, None, 15), "hole"),
        (FloorRange(0.0, 0.030, 11), "doubtful floor reading"),
        (FloorRange(0.0, 0.200, 0), "floor drops away"),  # a garbage reading, say
        (FloorRange(0.0, 0.005, 0), "floor obstacle too tall"),
        (FloorRange(0.0, math.nan, 0), "implausible"),
    ],
)
def test_floor_readings(sample: FloorRange, expected: str) -> None:
    why = floor_hazard(sample, CONFIG.floor_nominal_m, CONFIG.floor_tolerance_m)
    assert why.startswith(expected) if expected else why == ""


def _twin_reading(distance_m: float) -> CeilingRange:
    """What the ceiling twin reports for a target ``distance_m`` above the sensor."""
    return CeilingRange(
        0.0, distance_m if in_valid_band(distance_m) else None, sharp_voltage_v(distance_m)
    )


def _real_reading(distance_m: float) -> CeilingRange:
    """What the real driver makes of the same voltage (it cannot tell a fold-back)."""
    voltage_v = sharp_voltage_v(distance_m)
    return CeilingRange(0.0, sharp_range_m(voltage_v), voltage_v)


def _ceiling(sample: CeilingRange) -> str:
    return ceiling_hazard(
        sample, CONFIG.ceiling_hazard_below_m, CONFIG.ceiling_far_v, CONFIG.ceiling_min_signal_v
    )


#: Below the robot's top (0.10 m) the bar is 0.05 m above the 0.05 m high sensor.
BELOW_TOP_M = SPEC.body.height_m - SPEC.arm.ceiling_sensor_height_m
#: The real driver's fold-back is caught down to this (a fold reads 0.0016 / d m).
REAL_FOLD_MIN_M = 0.04**2 / CONFIG.ceiling_hazard_below_m


@given(st.floats(REAL_FOLD_MIN_M + 1e-4, BELOW_TOP_M))
def test_every_bar_below_the_top_reads_as_a_hazard_on_the_twin_and_the_real_driver(
    distance_m: float,
) -> None:
    assert _ceiling(_twin_reading(distance_m)).startswith("low bar")
    assert _ceiling(_real_reading(distance_m)).startswith("low bar")


@given(st.floats(0.006, REAL_FOLD_MIN_M))
def test_the_twin_shows_even_the_nearest_bars_by_their_voltage(distance_m: float) -> None:
    assert _ceiling(_twin_reading(distance_m)).startswith("low bar")


@given(st.floats(0.10, 0.36))  # ducts 0.15 to 0.40 m high, the sensor 0.05 m up
def test_every_duct_ceiling_is_clear(distance_m: float) -> None:
    assert _ceiling(_twin_reading(distance_m)) == ""
    assert _ceiling(_real_reading(distance_m)) == ""


def test_a_ceiling_sensor_without_signal_is_a_hazard() -> None:
    assert _ceiling(CeilingRange(0.0, None, 0.0)).startswith("no signal")
    assert _ceiling(CeilingRange(0.0, None, math.nan)).startswith("no signal")


@pytest.mark.parametrize(
    ("switches", "expected"),
    [((False, False), ""), ((True, False), "contact (left"), ((False, True), "contact (right")],
)
def test_bumper_readings(switches: tuple[bool, bool], expected: str) -> None:
    why = bumper_hazard(BumperState(0.0, switches))
    assert why.startswith(expected) if expected else why == ""


# --------------------------------------------------------------------------- latching


def test_a_hole_stops_forward_motion_and_says_where() -> None:
    interlock = interlock_with_arm(AHEAD)
    assert interlock.judge(FORWARD, 0.0) == ""
    transition = interlock.floor(hole(0.02))
    assert transition is not None and transition.kind == "stop" and transition.source == "floor"
    assert (
        transition.reason
        == "hole (floor sensor: no target, status 7) at the arm tip (+0.21, +0.00) m"
    )
    assert interlock.judge(FORWARD, 0.02).startswith("forward motion refused: floor: hole")
    assert interlock.limit(FORWARD, 0.02) == BodyVelocity(0.0, 0.0)
    assert interlock.floor(hole(0.04)) is None  # still the same stop


def test_the_arm_swinging_off_the_hole_or_retracting_does_not_release_it() -> None:
    interlock = interlock_with_arm(AHEAD)
    interlock.floor(hole(0.0))
    t = 0.0
    for angle in (SIDE, -SIDE, RETRACTED):
        for _ in range(20):
            t += 0.02
            interlock.arm(arm_at(t, angle))
            assert interlock.floor(floor_ok(t)) is None
    assert interlock.latched == ("floor",)
    interlock.arm(arm_at(t, RETRACTED))
    assert interlock.judge(TURN, t) == ""  # the turn the arm was retracted for


def test_release_takes_consecutive_clear_samples_where_the_hazard_was() -> None:
    interlock = interlock_with_arm(AHEAD)
    interlock.floor(hole(0.0))
    needed = CONFIG.clear_samples["floor"]
    t = 0.0
    for _ in range(needed - 1):
        t += 0.02
        assert interlock.floor(floor_ok(t)) is None
    interlock.floor(hole(t + 0.02))  # starts again
    t += 0.02
    for _ in range(needed - 1):
        t += 0.02
        assert interlock.floor(floor_ok(t)) is None
    interlock.arm(arm_at(t, SIDE))  # not informative: neither counts nor resets
    assert interlock.floor(floor_ok(t + 0.01)) is None
    interlock.arm(arm_at(t, AHEAD))
    released = interlock.floor(floor_ok(t + 0.02))
    assert released is not None and released.kind == "release"
    assert released.reason.startswith(f"floor clear for {needed} samples")
    assert interlock.latched == () and interlock.judge(FORWARD, t) == ""


def test_clear_samples_beyond_a_contact_do_not_release_it() -> None:
    """The twin's thin bar lets the tip swing past it; a real arm would be held."""
    interlock = interlock_with_arm(SIDE)
    interlock.bumper(BumperState(0.0, (True, True)))
    for i in range(1, 30):  # the tip ahead, 4 cm beyond where it touched
        interlock.arm(arm_at(0.02 * i, AHEAD))
        assert interlock.bumper(BumperState(0.02 * i, (False, False))) is None
    interlock.arm(arm_at(0.6, SIDE))
    clear = [interlock.bumper(BumperState(0.6 + 0.02 * i, (False, False))) for i in range(1, 6)]
    assert clear[-1] is not None and clear[-1].kind == "release"


def test_a_hazard_seen_before_the_arm_angle_is_known_can_clear() -> None:
    interlock = Interlock(CONFIG)
    stop = interlock.ceiling(CeilingRange(0.0, None, 0.0))  # no signal, no arm angle yet
    assert stop is not None and "(+0.11, +0.00) m" in stop.reason  # at the front edge
    transitions = []
    for i in range(1, 4):
        interlock.arm(arm_at(0.05 * i, SIDE))
        transitions.append(interlock.ceiling(CeilingRange(0.05 * i, 0.25, 0.5)))
    assert transitions[-1] is not None and transitions[-1].kind == "release"


def test_each_sensor_latches_on_its_own() -> None:
    interlock = interlock_with_arm(AHEAD)
    interlock.floor(hole(0.0))
    stop = interlock.ceiling(CeilingRange(0.01, 0.03, 2.8))
    assert stop is not None and stop.source == "ceiling"
    assert interlock.latched == ("floor", "ceiling")
    for i in range(1, 10):  # the floor clears, the bar is still there
        interlock.floor(floor_ok(0.02 * i))
    assert interlock.latched == ("ceiling",)
    assert "ceiling: low bar" in interlock.judge(FORWARD, 0.2)


# --------------------------------------------------------------------------- what is allowed


def test_backing_away_is_allowed_and_sharp_backing_turns_are_not() -> None:
    interlock = interlock_with_arm(AHEAD)
    interlock.floor(hole(0.0))
    assert interlock.judge(BACK, 0.0) == ""
    assert interlock.judge(BodyVelocity(-0.05, 0.2), 0.0) == ""  # a gentle curve
    refused = interlock.judge(BodyVelocity(-0.05, 1.0), 0.0)
    assert refused.startswith("backing turn too sharp")
    assert interlock.judge(BodyVelocity(0.0, 0.0), 0.0) == ""


def test_turning_in_place_only_with_the_hazard_beyond_the_turning_body() -> None:
    interlock = interlock_with_arm(AHEAD)
    interlock.floor(hole(0.0))  # 0.21 m ahead: the wheels and casters turn within 0.09 m
    assert interlock.judge(TURN, 0.0) == ""
    blind = Interlock(CONFIG)  # no arm angle: the contact is taken at the front edge
    blind.bumper(BumperState(0.0, (True, False)))
    assert blind.judge(TURN, 0.0).startswith("turning in place refused")
    assert blind.judge(BACK, 0.0) == ""


hazard_angles = st.floats(-math.pi / 2, math.pi / 2)
sources = st.sampled_from(["floor", "ceiling", "bumper"])
velocities = st.builds(BodyVelocity, st.floats(-0.1, 0.1), st.floats(-1.0, 1.0))


def _latched(source: Source, angle_rad: float) -> Interlock:
    interlock = interlock_with_arm(angle_rad)
    if source == "floor":
        interlock.floor(hole(0.0))
    elif source == "ceiling":
        interlock.ceiling(CeilingRange(0.0, 0.02, 3.0))
    else:
        interlock.bumper(BumperState(0.0, (True, True)))
    return interlock


@settings(max_examples=300)
@given(sources, hazard_angles, velocities)
def test_what_is_allowed_never_brings_the_robot_nearer_the_hazard(
    source: Source, angle_rad: float, velocity: BodyVelocity
) -> None:
    interlock = _latched(source, angle_rad)
    point = CONFIG.tip_xy(angle_rad)
    guarded = np.array(CONFIG.support_xy if source == "floor" else CONFIG.footprint_xy)
    allowed = interlock.limit(velocity, 0.0)
    assert allowed.v_m_s <= 0.0
    if allowed.v_m_s < 0.0:  # backing: no guarded point gets nearer
        assert approach_rates(point, guarded, allowed).max() <= 1e-12
    elif allowed.w_rad_s != 0.0:  # turning in place: the point is beyond the turning body
        assert math.hypot(*point) >= np.hypot(*guarded.T).max() + CONFIG.turn_margin_m
    # allowed velocities are allowed, and stay so scaled down (a ramp passes through them)
    assert interlock.limit(allowed, 0.0) == allowed
    for scale in (0.1, 0.5):
        scaled = BodyVelocity(allowed.v_m_s * scale, allowed.w_rad_s * scale)
        assert interlock.judge(scaled, 0.0) == ""
    same = max(abs(allowed.v_m_s - velocity.v_m_s), abs(allowed.w_rad_s - velocity.w_rad_s))
    assert (interlock.judge(velocity, 0.0) == "") == (same <= 1e-9)


# --------------------------------------------------------------------------- the arm


def test_forward_needs_an_arm_that_leads() -> None:
    interlock = Interlock(CONFIG)
    assert "no arm angle yet" in interlock.judge(FORWARD, 0.0)
    interlock.arm(arm_at(0.0, RETRACTED))
    assert "retracted" in interlock.judge(FORWARD, 0.0)
    assert interlock.judge(TURN, 0.0) == "" and interlock.judge(BACK, 0.0) == ""
    interlock.arm(arm_at(0.1, 3.0))  # a garbage estimate
    assert "implausible arm angle" in interlock.judge(FORWARD, 0.1)
    interlock.arm(arm_at(0.2, SIDE))
    assert interlock.judge(FORWARD, 0.2) == ""
    assert "too old" in interlock.judge(FORWARD, 0.2 + CONFIG.arm_max_age_s + 0.01)


def test_the_arm_estimate_moves_on_towards_its_target_at_the_servo_rate() -> None:
    interlock = Interlock(CONFIG)
    interlock.arm(ServoState(1.0, 0.0, 0.6))
    assert interlock.arm_angle_at(1.1) == pytest.approx(SPEC.arm.servo_rate_rad_s * 0.1)
    assert interlock.arm_angle_at(1.25) == pytest.approx(0.6)  # reached, and stays
    transition = interlock.floor(hole(1.1))  # where the tip was at the sample's stamp
    assert transition is not None and "(+0.21, +0.03) m" in transition.reason


def test_a_bad_config_is_refused() -> None:
    with pytest.raises(ValueError, match="clear_samples"):
        dataclasses.replace(CONFIG, clear_samples={"floor": 0, "ceiling": 3, "bumper": 5})
    with pytest.raises(ValueError, match="behind the arm's pivot"):
        dataclasses.replace(CONFIG, support_xy=((0.2, 0.0),))


# --------------------------------------------------------------------------- the motor task


class Commands:
    def __init__(self) -> None:
        self.queued: list[VelocityCommand] = []

    def latest(self) -> VelocityCommand | None:
        newest = self.queued[-1] if self.queued else None
        self.queued.clear()
        return newest


class Sink:
    def __init__(self) -> None:
        self.sent: list[object] = []

    def put(self, message: object) -> None:
        self.sent.append(message)


class StillClock:
    def __init__(self) -> None:
        self.t = 0.0

    def now(self) -> float:
        return self.t


def _motor_task() -> tuple[MotorTask, Commands, StillClock, Sink, DaemonState]:
    clock, commands, events = StillClock(), Commands(), Sink()
    state = DaemonState()
    safety = SafetySensors({"bumper": 0.06, "floor": 0.06, "ceiling": 0.15})
    task = MotorTask(
        motors=None,  # type: ignore[arg-type]  # update() never touches the driver
        clock=clock,  # type: ignore[arg-type]
        limits=LimitsConfig(),
        wheel_base_m=SPEC.drive.wheel_base_m,
        commands=commands,  # type: ignore[arg-type]
        publisher=Sink(),  # type: ignore[arg-type]
        state=state,
        safety=safety,
        interlock=Interlock(CONFIG),
        events=EventLog(events, clock.now),  # type: ignore[arg-type]
    )
    return task, commands, clock, events, state


def _all_sensors(task: MotorTask, t: float, floor: FloorRange | None = None) -> None:
    task.safety_sample("servo", arm_at(t, AHEAD))
    task.safety_sample("floor", floor or floor_ok(t))
    task.safety_sample("bumper", BumperState(t, (False, False)))
    task.safety_sample("ceiling", CeilingRange(t, 0.25, 0.5))


def test_a_hole_sample_stops_the_motors_at_once_and_is_published() -> None:
    task, commands, clock, events, state = _motor_task()
    for i in range(40):  # 0.8 s of driving at the peak speed
        clock.t = 0.02 * i
        _all_sensors(task, clock.t)
        commands.queued.append(VelocityCommand(v_m_s=0.1, w_rad_s=0.0))
        left, right, reason = task.update(clock.t, 0.02)
    assert (left, right, reason) == (pytest.approx(0.1), pytest.approx(0.1), "")
    clock.t += 0.01  # between two control ticks
    task.safety_sample("floor", hole(clock.t))
    assert task._wake.is_set()  # the task is woken for this sample, not the next tick
    left, right, reason = task.update(clock.t, 0.01)
    assert (left, right) == (0.0, 0.0)
    assert reason.startswith("interlock: forward motion refused: floor: hole")
    assert state.counters["interlock_stops_floor"] == 1
    assert state.counters["motor_stops_interlock"] == 1
    logged = [e for e in events.sent if isinstance(e, LogEvent)]
    assert [e.source for e in logged][-2:] == ["interlock", "motors"]
    assert logged[-2].message.startswith("stop: hole") and logged[-2].level == "warning"
    # backing away: allowed, ramped within the acceleration limit
    speeds = []
    for _ in range(10):
        clock.t += 0.05
        _all_sensors(task, clock.t, floor=hole(clock.t))
        commands.queued.append(VelocityCommand(v_m_s=-0.05, w_rad_s=0.0))
        left, _, reason = task.update(clock.t, 0.05)
        speeds.append(left)
        assert reason == ""
    assert speeds[0] == pytest.approx(-0.25 * 0.05) and speeds[-1] == pytest.approx(-0.05)
    # the floor clears where the hole was: released, published, forward again
    for _ in range(CONFIG.clear_samples["floor"]):
        clock.t += 0.02
        task.safety_sample("floor", floor_ok(clock.t))
    assert state.counters["interlock_releases_floor"] == 1
    assert any(
        isinstance(e, LogEvent) and e.message.startswith("release: floor") for e in events.sent
    )
    _all_sensors(task, clock.t)
    commands.queued.append(VelocityCommand(v_m_s=0.1, w_rad_s=0.0))
    assert task.update(clock.t, 0.05)[2] == ""


def test_a_silent_ceiling_sensor_stops_the_motors_like_the_others() -> None:
    task, commands, clock, _, state = _motor_task()
    _all_sensors(task, 0.0)
    commands.queued.append(VelocityCommand(v_m_s=0.1, w_rad_s=0.0))
    assert task.update(0.0, 0.05)[2] == ""
    clock.t = 0.2  # floor and bumper still read, the ceiling not since 0.0
    task.safety_sample("floor", floor_ok(0.2))
    task.safety_sample("bumper", BumperState(0.2, (False, False)))
    task.safety_sample("servo", arm_at(0.2, AHEAD))
    commands.queued.append(VelocityCommand(v_m_s=0.1, w_rad_s=0.0))
    left, _, reason = task.update(0.2, 0.05)
    assert left == 0.0 and reason.startswith("safety sensor ceiling unreadable")
    assert state.counters["motor_stops_safety_sensor"] == 1


def test_a_stale_command_still_stops_the_motors() -> None:
    task, commands, clock, _, state = _motor_task()
    commands.queued.append(VelocityCommand(v_m_s=0.1, w_rad_s=0.0))
    for i in range(30):
        clock.t = 0.05 * i
        _all_sensors(task, clock.t)
        left, _, reason = task.update(clock.t, 0.05)
    assert left == 0.0 and reason.startswith("deadman")
    assert state.counters["motor_stops_deadman"] == 1


# --------------------------------------------------------------------------- the clock helper


def test_sleep_until_or_set_wakes_on_the_event_or_the_time() -> None:
    async def main() -> tuple[bool, float, bool, float]:
        clock = SimClock(fast_forward=True)
        event = asyncio.Event()
        async with asyncio.TaskGroup() as tg:
            ticking = tg.create_task(clock.run())

            async def set_at(t_s: float) -> None:
                await clock.sleep_until(t_s)
                event.set()

            tg.create_task(set_at(0.3))
            woken = await sleep_until_or_set(clock, 1.0, event)
            woken_at = clock.now()
            event.clear()
            timed_out = await sleep_until_or_set(clock, 1.5, event)
            timed_out_at = clock.now()
            ticking.cancel()
        return woken, woken_at, timed_out, timed_out_at

    woken, woken_at, timed_out, timed_out_at = asyncio.run(main())
    assert woken and woken_at == pytest.approx(0.3)
    assert not timed_out and timed_out_at == pytest.approx(1.5)


def test_motor_state_carries_the_interlock_reason() -> None:
    task, commands, _, _, state = _motor_task()
    _all_sensors(task, 0.0, floor=hole(0.0))
    commands.queued.append(VelocityCommand(v_m_s=0.1, w_rad_s=0.0))
    _, _, reason = task.update(0.0, 0.05)
    task._publish(0.0, 0.0, 0.0, reason)
    published = state.motors
    assert isinstance(published, MotorState) and published.stopped_reason.startswith("interlock")
