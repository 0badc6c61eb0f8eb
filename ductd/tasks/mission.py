"""The mission task: the behaviour state machine, the explorer and the navigator, driven
on the daemon's clock.

Each tick (``control_hz``) it

1. answers the operator's commands (``cmd/start`` ... ``cmd/goto``, see
   ``ductd/bus/commands.py``): refused with the reason when malformed or out of state;
2. feeds the navigator: the SLAM map (``MappingTask.keeper.grid``), the newest scan's end
   points in the map frame, the arm-tip readings (holes, bumps, bars, contacts become
   persistent hazards, and hazard events for the state machine);
3. checks the battery against the energy needed to drive home (every few seconds);
4. in ``snooze`` asks the explorer for the next goal; otherwise steps the navigator and
   turns its status into state-machine events (succeeded, failed, manoeuvre done);
5. carries out the state machine's actions and publishes ``cmd/vel``, the arm request,
   the navigation status and every transition (``mission``).

When the state machine reaches a terminal state the mission's outcome is set; in
simulation (``end_when_done``) the daemon is then shut down; on the robot it stays up,
the motors stopped, the buzzer and LEDs saying why (the indicators task).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
import numpy.typing as npt

from drivers.base import Clock
from drivers.battery import BatteryState
from drivers.bumper import BumperState
from drivers.ceiling import CeilingRange
from drivers.floor import FloorRange
from drivers.laser import LaserScan
from drivers.servo import ServoState
from drivers.spec import RobotSpec

from ..behaviour import fsm
from ..behaviour.energy import EnergyModel, should_return
from ..bus.commands import CommandError, CommandReply, CommandServer, GotoCommand, parse_command
from ..bus.messages import MissionState, VelocityCommand
from ..bus.session import PolledSubscription, Publisher
from ..fusion.estimator import PoseEstimator
from ..mission.outputs import Hazard
from ..nav.costmap import MapPatch, nearest_traversable, scan_end_points
from ..nav.navigator import SQUEEZED, Navigator, NavOutput
from ..slam.grid import OccupancyGrid
from ..slam.se2 import compose, inverse, transform_points
from .arm import ArmControl
from .mapping import laser_mounting, scan_angles
from .state import DaemonState, EventLog

FloatArray = npt.NDArray[np.float64]
Pose = tuple[float, float, float]


class Explorer(Protocol):
    """What the mission needs of an explorer (``ductd/explore``)."""

    def decide(self, grid: OccupancyGrid, pose: Pose, now_s: float) -> Any: ...
    def report_failure(self, goal: Any, reason: str) -> None: ...
    def report_dead_end(self, x_m: float, y_m: float, reason: str) -> None: ...
    def report_hazard(self, kind: str, x_m: float, y_m: float) -> None: ...
    def summary(self) -> dict[str, Any]: ...


@dataclass(frozen=True)
class MissionSettings:
    control_hz: float = 10.0
    auto_start: bool = True  # simulation: start at once; the robot waits for cmd/start
    end_when_done: bool = True  # simulation: a terminal state ends the daemon
    home_tolerance_m: float = 0.05
    battery_check_s: float = 5.0
    cruise_speed_m_s: float = 0.08
    goal_snap_m: float = 0.3  # a refused goal is moved at most this far to a safe cell
    settle_s: float = 1.5  # wait this long after the start for the first scans to map


@dataclass
class MissionInputs:
    """The in-process subscriptions the mission polls each tick."""

    scans: PolledSubscription[LaserScan]
    floor: PolledSubscription[FloorRange]
    bumper: PolledSubscription[BumperState]
    ceiling: PolledSubscription[CeilingRange]
    arm: PolledSubscription[ServoState]
    battery: PolledSubscription[BatteryState]


@dataclass
class MissionRecord:
    """What the mission found and did, for the run's report."""

    hazards: list[Hazard] = field(default_factory=list)
    goals: int = 0
    goals_failed: int = 0
    dead_ends: int = 0
    outcome: str | None = None


#: A goal's map refresh covers at most this far either side of the robot-goal midpoint.
MAX_REFRESH_HALF_M = 15.0

#: The navigator's reason when a dead-end recovery backed up but could not turn around.
TOO_NARROW_TO_TURN = "cannot turn around here"

OUTCOMES = {
    fsm.AlarmKind.STUCK: "stuck",
    fsm.AlarmKind.FAULTED: "faulted",
    fsm.AlarmKind.AWAY: "stuck",
    fsm.AlarmKind.FELL: "fell",
}


class MissionTask:
    def __init__(
        self,
        *,
        clock: Clock,
        spec: RobotSpec,
        estimator: PoseEstimator,
        grid: Callable[[], OccupancyGrid],
        navigator: Navigator,
        explorer: Explorer,
        inputs: MissionInputs,
        arm: ArmControl,
        cmd_pub: Publisher[VelocityCommand],
        mission_pub: Publisher[MissionState],
        state: DaemonState,
        events: EventLog,
        commands: CommandServer | None = None,
        settings: MissionSettings | None = None,
        on_end: Callable[[str], None] | None = None,
        hold: Callable[[], str | None] | None = None,
    ) -> None:
        self.clock = clock
        self.spec = spec
        self.estimator = estimator
        self.grid = grid
        self.navigator = navigator
        self.explorer = explorer
        self.inputs = inputs
        self.arm = arm
        self.cmd_pub = cmd_pub
        self.mission_pub = mission_pub
        self.state = state
        self.events = events
        self.commands = commands
        self.settings = settings or MissionSettings()
        self.on_end = on_end
        self.hold = hold  # a reason the robot must not move yet (relocalising), or None
        self.behaviour = fsm.Behaviour()
        self.record = MissionRecord()
        self.energy = EnergyModel(
            capacity_wh=spec.battery.capacity_wh,
            idle_w=spec.battery.idle_w,
            motor_w_per_m_s=spec.battery.motor_w_per_m_s,
            full_v=spec.battery.full_v,
            empty_v=spec.battery.empty_v,
        )
        self.laser_pose = laser_mounting(spec.laser)
        self._published_transitions = 0
        self._want_goal = False
        self._goal: tuple[float, float] | None = None
        self._decision: Any = None  # the explorer's last goal, for its failure report
        self._manoeuvre = False
        self._last_battery_check_s = -math.inf
        self._battery_v: float | None = None
        self._arm_angle: ServoState | None = None
        self._last_output: NavOutput | None = None
        self._map_loops = 0
        self._last_map_from_odom: npt.NDArray[np.float64] | None = None
        self._ended = False
        self._first_tick_s: float | None = None

    # ------------------------------------------------------------------ the loop

    async def run(self) -> None:
        period_s = 1.0 / self.settings.control_hz
        if self.settings.auto_start:
            self._apply(self.behaviour.handle(fsm.Start(self.clock.now())))
        next_s = self.clock.now()
        try:
            while True:
                self.tick(self.clock.now())
                next_s += period_s
                await self.clock.sleep_until(next_s)
        finally:
            self._send_velocity(0.0, 0.0)

    def tick(self, now_s: float) -> None:
        pose = self._pose()
        self._take_commands(now_s)
        if self.hold is not None and self.hold() is not None:
            self._send_velocity(0.0, 0.0)  # e.g. not relocalised after a restart
            self._publish_state(now_s)
            return
        self._feed_navigator(now_s, pose)
        self._check_battery(now_s, pose)
        b = self.behaviour
        if b.state in fsm.TERMINAL:
            self._send_velocity(0.0, 0.0)
            self._end(now_s)
        elif b.state == fsm.State.SNOOZE and self._want_goal:
            if self._map_ready(now_s):
                self._choose_goal(now_s, pose)
            else:
                self._send_velocity(0.0, 0.0)
        elif b.state in (fsm.State.IDLE, fsm.State.PAUSED, fsm.State.SNOOZE):
            self._send_velocity(0.0, 0.0)
        else:
            self._navigate(now_s, pose)
        self._publish_state(now_s)

    # ------------------------------------------------------------------ inputs

    def _pose(self) -> Pose:
        p = self.estimator.poses.map
        return (p.x_m, p.y_m, p.yaw_rad)

    def _take_commands(self, now_s: float) -> None:
        if self.commands is None:
            return
        while (pending := self.commands.poll()) is not None:
            self.state.counters["mission_commands"] += 1
            reply = self._command(now_s, pending.name, pending.payload)
            if not reply.accepted:
                self.state.counters["mission_commands_refused"] += 1
                self.events.emit("warning", "mission", f"refused {reply.reason}")
            pending.answer(reply)

    def _command(self, now_s: float, name: str, payload: bytes) -> CommandReply:
        b = self.behaviour
        try:
            command = parse_command(name, payload)
        except CommandError as exc:
            return CommandReply(command=name, accepted=False, reason=str(exc), state=b.state)
        why = b.command_allowed(name)
        if isinstance(command, GotoCommand) and not why:
            reply = self.navigator.set_goal(command.x_m, command.y_m, command.yaw_rad)
            self.navigator.cancel()
            if not reply.accepted:
                why = f"goal refused: {reply.reason}"
        if why:
            return CommandReply(command=name, accepted=False, reason=why, state=b.state)
        event: fsm.Event
        if isinstance(command, GotoCommand):
            event = fsm.Goto(now_s, command.x_m, command.y_m)
        elif name == "stop":
            event = fsm.Stop(now_s, at_home=self._at_home(self._pose()))
        else:
            event = {
                "start": fsm.Start,
                "pause": fsm.Pause,
                "resume": fsm.Resume,
                "return_home": fsm.ReturnHome,
            }[name](now_s)
        self._apply(b.handle(event))
        return CommandReply(command=name, accepted=True, reason="accepted", state=b.state)

    def _map_from_odom(self) -> npt.NDArray[np.float64]:
        """The ``map -> odom`` transform (x, y, yaw): where loop closures show up."""
        poses = self.estimator.poses
        in_map = np.array([poses.map.x_m, poses.map.y_m, poses.map.yaw_rad])
        in_odom = np.array([poses.odom.x_m, poses.odom.y_m, poses.odom.yaw_rad])
        return compose(in_map, inverse(in_odom))

    def _feed_navigator(self, now_s: float, pose: Pose) -> None:
        nav = self.navigator
        loops = self.state.counters["slam_loops"]
        full = loops != self._map_loops
        self._map_loops = loops
        map_from_odom = self._map_from_odom()
        if full and self._last_map_from_odom is not None:
            # the closure moved the pose: the navigator's local points go with it
            jump = compose(map_from_odom, inverse(self._last_map_from_odom))
            nav.move_map_frame((float(jump[0]), float(jump[1]), float(jump[2])))
        self._last_map_from_odom = map_from_odom
        grid = self.grid()
        if grid.tile_count:
            nav.update_map(grid, now_s, full=full, robot_xy=pose[:2])
        scan = None
        while (newest := self.inputs.scans.poll()) is not None:
            scan = newest
        if scan is not None and nav.scan_due(now_s):
            ranges = np.asarray(scan.ranges_m, dtype=np.float64)
            # smoothed over neighbouring beams: clearance is the distance to the nearest
            # point, and raw 1 cm range noise would make a narrow duct 2-3 cm narrower
            laser = compose(np.asarray(pose), self.laser_pose)
            laser_pose = (float(laser[0]), float(laser[1]), float(laser[2]))
            points = scan_end_points(ranges, scan_angles(scan), laser_pose, min_range_m=0.03)
            nav.add_scan(now_s, points, pose[:2], laser[:2])
        while (arm := self.inputs.arm.poll()) is not None:
            self._arm_angle = arm
        while (battery := self.inputs.battery.poll()) is not None:
            self._battery_v = battery.voltage_v
        self._arm_readings(now_s, pose)

    def _tip_xy(self, pose: Pose) -> tuple[float, float] | None:
        if self._arm_angle is None:
            return None
        arm = self.spec.arm
        a = self._arm_angle.angle_rad
        tip = np.array([self.spec.body.front_m + arm.length_m * math.cos(a),
                        arm.length_m * math.sin(a)])  # fmt: skip
        x, y = transform_points(np.asarray(pose), tip[None, :])[0]
        return (float(x), float(y))

    def _arm_readings(self, now_s: float, pose: Pose) -> None:
        tip = self._tip_xy(pose)
        floors = _drain(self.inputs.floor)
        bumpers = _drain(self.inputs.bumper)
        ceilings = _drain(self.inputs.ceiling)
        if tip is None:
            return
        floor = next((f for f in floors if f.range_m is None), floors[-1] if floors else None)
        bumper = next((b for b in bumpers if b.pressed), None)
        ceiling = min(
            (c for c in ceilings if c.range_m is not None),
            key=lambda c: c.range_m or math.inf,
            default=None,
        )
        if floor is None and bumper is None and ceiling is None:
            return
        arm = self.spec.arm
        found = self.navigator.report_arm(
            now_s,
            tip,
            floor_range_m=floor.range_m if floor is not None else arm.floor_sensor_height_m,
            bumper_pressed=bumper is not None,
            ceiling_range_m=ceiling.range_m if ceiling is not None else None,
            floor_sensor_height_m=arm.floor_sensor_height_m,
            ceiling_sensor_height_m=arm.ceiling_sensor_height_m,
        )
        for hazard in found:
            self._hazard_found(now_s, hazard.kind, float(hazard.x), float(hazard.y))

    def _hazard_found(self, now_s: float, kind: str, x: float, y: float) -> None:
        label = "bump" if kind == "contact" else kind
        self.record.hazards.append(Hazard(label, x, y, now_s))
        self.explorer.report_hazard(label, x, y)
        self.events.emit("warning", "mission", f"{label} at ({x:.2f}, {y:.2f})")
        if kind == "hole":
            event: fsm.Event = fsm.HoleSeen(now_s, x, y)
        else:
            event = fsm.Contact(now_s, label, x, y)
        self._apply(self.behaviour.handle(event))

    def _map_ready(self, now_s: float) -> bool:
        """A few scans mapped and the navigator holding the map: goals can be judged."""
        if self._first_tick_s is None:
            self._first_tick_s = now_s
        settled = now_s - self._first_tick_s >= self.settings.settle_s
        return settled and self.grid().tile_count > 0 and self.navigator.global_map.has_map

    def _check_battery(self, now_s: float, pose: Pose) -> None:
        if self._battery_v is None:
            return
        if now_s - self._last_battery_check_s < self.settings.battery_check_s:
            return
        self._last_battery_check_s = now_s
        home_m = self._path_home_m(pose)
        why = should_return(self.energy, self._battery_v, home_m, self.settings.cruise_speed_m_s)
        if why:
            self._apply(self.behaviour.handle(fsm.BatteryLow(now_s, why)))

    def _path_home_m(self, pose: Pose) -> float:
        costmap = self.navigator.global_map.costmap()
        if costmap is not None:
            plan = self.navigator.planner.plan(costmap, pose[:2], (0.0, 0.0))
            if plan.ok:
                return float(plan.length_m)
        return 1.5 * math.hypot(pose[0], pose[1])  # no plan: a pessimistic guess

    # ------------------------------------------------------------------ deciding

    def _choose_goal(self, now_s: float, pose: Pose) -> None:
        self._send_velocity(0.0, 0.0)
        self._want_goal = False
        decision = self.explorer.decide(self.grid(), pose, now_s)
        if hasattr(decision, "x_m"):
            self._decision = decision
            event: fsm.Event = fsm.GoalChosen(now_s, decision.x_m, decision.y_m, decision.reason)
        else:
            event = fsm.ExplorationComplete(now_s, getattr(decision, "reason", ""))
        self._apply(self.behaviour.handle(event))

    def _navigate(self, now_s: float, pose: Pose) -> None:
        motors = self.state.motors
        velocity = (motors.v_m_s, motors.w_rad_s) if motors is not None else (0.0, 0.0)
        out = self.navigator.step(now_s, pose, velocity)
        before = self._last_output
        if out.reason == SQUEEZED and (before is None or before.reason != SQUEEZED):
            self.state.counters["mission_squeezed_plans"] += 1
            self.events.emit("info", "mission", f"on the way home: {SQUEEZED}")
        self._last_output = out
        self.arm.request("retract" if out.arm == "retract" else "sweep")
        self._send_velocity(out.v_m_s, out.w_rad_s)
        event: fsm.Event | None = None
        if self._manoeuvre:
            if out.status == "idle":
                self._manoeuvre = False
                event = fsm.ManoeuvreDone(now_s, True)
            elif out.status == "failed" and TOO_NARROW_TO_TURN in out.reason:
                # backed up, but the duct is narrower than the swept circle: the robot
                # has moved away and drives the way back in reverse instead
                self._manoeuvre = False
                event = fsm.ManoeuvreDone(now_s, True, f"backed up only: {out.reason}")
            elif out.status == "failed":
                self._manoeuvre = False
                event = fsm.ManoeuvreDone(now_s, False, out.reason)
        elif out.status == "succeeded":
            event = fsm.NavSucceeded(now_s)
        elif out.status == "failed":
            event = fsm.NavFailed(now_s, out.reason)
        if event is not None:
            self._apply(self.behaviour.handle(event))

    # ------------------------------------------------------------------ acting

    def _apply(self, actions: list[fsm.Action]) -> None:
        now_s = self.clock.now()
        for action in actions:
            self._act(now_s, action)
        self._publish_transitions()

    def _act(self, now_s: float, action: fsm.Action) -> None:
        nav = self.navigator
        if isinstance(action, fsm.StopMotors):
            nav.cancel()
            self._manoeuvre = False
            self._send_velocity(0.0, 0.0)
        elif isinstance(action, fsm.ChooseGoal):
            self._want_goal = True
        elif isinstance(action, fsm.Navigate):
            # the explorer's wish to face a way on arrival (to look behind at the start, at
            # a frontier beside the robot) is passed on as a wish: where the turn does not
            # fit (a duct narrower than the swept circle), the robot arrives as it faces
            decision = self._decision
            yaw = getattr(decision, "yaw_rad", None) if decision is not None else None
            self._goal_to(now_s, action.x_m, action.y_m, yaw, hold=self.behaviour.goto_active)
        elif isinstance(action, fsm.NavigateHome):
            self._goal_to(now_s, 0.0, 0.0, squeeze=True, hold=True)
        elif isinstance(action, (fsm.TurnAround, fsm.RotateRecovery)):
            self._manoeuvre = True
            nav.start_dead_end_recovery(now_s)
        elif isinstance(action, fsm.MarkHazard):
            nav.mark_hazard(now_s, "contact" if action.kind in ("bump", "wall") else action.kind,
                            (action.x_m, action.y_m))  # fmt: skip
        elif isinstance(action, fsm.ReportDeadEnd):
            self.record.dead_ends += 1
            x, y, _ = self._pose()
            self.explorer.report_dead_end(x, y, action.why)
            self.record.hazards.append(Hazard("dead_end", x, y, now_s, action.why))
        elif isinstance(action, fsm.ReportGoalFailed):
            self.record.goals_failed += 1
            if self._decision is not None:
                self.explorer.report_failure(self._decision, action.why)
                self._decision = None
        elif isinstance(action, fsm.SoundAlarm):
            self.state.alarm = str(action.kind)
            if action.kind == fsm.AlarmKind.STUCK:
                x, y, _ = self._pose()
                self.record.hazards.append(Hazard("stuck", x, y, now_s))

    def _goal_to(
        self,
        now_s: float,
        x: float,
        y: float,
        yaw: float | None = None,
        *,
        squeeze: bool = False,
        hold: bool = False,
    ) -> None:
        """Navigate to a goal; ``squeeze`` (the way home): through the cells the map
        cannot rule out when it holds no other path; ``hold`` (the way home, an operator's
        goto): kept where the laser says the body fits when a map refresh puts it too
        close to a wall (``Navigator.set_goal``)."""
        self._refresh_map_towards(x, y)
        options = {"heading_required": False, "squeeze": squeeze, "hold": hold}
        reply = self.navigator.set_goal(x, y, yaw, **options)
        if not reply.accepted and (near := self._nearest_safe(x, y)) is not None:
            # an explorer's goal at a wall (the mean of an opening beside a corner, the
            # start pose after drift): the nearest cell the robot's centre may be on
            reply = self.navigator.set_goal(near[0], near[1], yaw, **options)
        self._goal = (x, y)
        self.record.goals += 1
        if not reply.accepted:
            self._apply(self.behaviour.handle(fsm.NavFailed(now_s, reply.reason)))

    def _refresh_map_towards(self, x: float, y: float) -> None:
        """The navigator's copy of the map, fresh between the robot and a new goal: the
        explorer chose the goal on the live map, which the navigator reads only every few
        seconds."""
        grid = self.grid()
        if not grid.tile_count or not (math.isfinite(x) and math.isfinite(y)):
            return
        px, py, _ = self._pose()
        centre = np.array([(px + x) / 2.0, (py + y) / 2.0])
        half_m = min(math.hypot(x - px, y - py) / 2.0 + 2.0, MAX_REFRESH_HALF_M)
        self.navigator.global_map.paste(
            MapPatch.from_grid(grid, grid.window_around(centre, half_m))
        )

    def _nearest_safe(self, x: float, y: float) -> tuple[float, float] | None:
        """The nearest traversable cell of the global costmap within ``goal_snap_m``."""
        costmap = self.navigator.global_map.costmap()
        if costmap is None:
            return None
        near = nearest_traversable(costmap, (x, y), self.settings.goal_snap_m)
        return None if near is None else (float(near[0]), float(near[1]))

    def _at_home(self, pose: Pose) -> bool:
        return math.hypot(pose[0], pose[1]) <= 2.0 * self.settings.home_tolerance_m

    def _send_velocity(self, v: float, w: float) -> None:
        self.cmd_pub.put(VelocityCommand(v_m_s=v, w_rad_s=w, source="mission"))

    # ------------------------------------------------------------------ publishing

    def _publish_transitions(self) -> None:
        for t in self.behaviour.transitions[self._published_transitions :]:
            self.events.emit("info", "mission", f"{t.source} -> {t.target}: {t.reason}")
        self._published_transitions = len(self.behaviour.transitions)
        self.state.mode = str(self.behaviour.state)

    def _publish_state(self, now_s: float) -> None:
        out = self._last_output
        last = self.behaviour.transitions[-1] if self.behaviour.transitions else None
        self.mission_pub.put(
            MissionState(
                stamp_s=now_s,
                state=str(self.behaviour.state),
                reason=last.reason if last is not None else "",
                goal=self._goal,
                nav_status=out.status if out is not None else "idle",
                nav_reason=out.reason if out is not None else "",
                distance_remaining_m=out.distance_remaining_m if out is not None else 0.0,
                hazards=len(self.record.hazards),
                goals=self.record.goals,
            )
        )

    def _end(self, now_s: float) -> None:
        if self._ended:
            return
        self._ended = True
        b = self.behaviour
        if b.state == fsm.State.ALARM and b.alarm_kind is not None:
            outcome = OUTCOMES[b.alarm_kind]
        elif b.state == fsm.State.DONE:
            last_return = next(
                (t for t in reversed(b.transitions) if t.target == fsm.State.RETURN), None
            )
            outcome = "battery" if last_return and "battery" in last_return.reason else "complete"
        else:
            outcome = "stopped"
        self.record.outcome = outcome
        if self.state.outcome is None:
            self.state.outcome = outcome
        self.events.emit("info", "mission", f"mission ended: {outcome}")
        if self.settings.end_when_done and self.on_end is not None:
            self.on_end(outcome)


def _drain(subscription: PolledSubscription[Any]) -> list[Any]:
    out = []
    while (message := subscription.poll()) is not None:
        out.append(message)
    return out
