"""The interlock end to end: the daemon in simulation, an operator that keeps driving on.

For every trapdoor world (the bundled ones with holes and two generated with trapdoors)
the robot is put on the duct's axis facing each hole and commanded forward at the peak
speed, for seconds after it stops: it must stop with every support point (drive wheels,
casters) on the floor, by a margin measured from the ground truth, and the motors must
be commanded to zero within one floor-sensor period of the first hole sample, also with
every floor sample late by one period. Contacts (a bump, a low bar) and a low bar read by
the ceiling sensor stop it too, and backing away is allowed and releases the interlock.

These runs are in fast-forward with the operator inside the daemon's event loop (it
publishes ``cmd/vel`` on the daemon's own Zenoh session, as a task the backend starts):
simulated time then moves only when every task has done its work, so the timings
measured are the daemon's logic, not how fast this machine keeps a paced clock. One run
drives from a second Zenoh session over a socket (``tests/simrun.py``), paced.
"""

from __future__ import annotations

import asyncio
import dataclasses
import math
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import shapely

from drivers.sim.config import SimConfig
from drivers.sim.geometry import WorldGeometry
from drivers.sim.physics import Pose2D
from drivers.sim.world import Bar, Duct, Hole, StartPose, World, load_world
from drivers.sim.worldgen import generate_world, world_to_toml
from ductd.backends import SimBackend, Simulation, TaskContext
from ductd.bus import topics
from ductd.bus.messages import MotorState, VelocityCommand
from ductd.bus.session import Bus, Subscription, endpoint_config
from ductd.clock import SimClock
from ductd.config import RobotConfig
from ductd.daemon import RunResult, run_daemon

from .conftest import WORLDS
from .simrun import DriveFn, forward, run_sim

ROBOT = RobotConfig()
PEAK_M_S = ROBOT.limits.max_speed_m_s
FLOOR_PERIOD_S = 1.0 / ROBOT.rates.floor_hz
#: Metal-floor slip without bursts (a burst turns an open-loop robot into a wall).
STEADY = {"mean": 0.02, "std": 0.02, "burst_prob_per_s": 0.0}
#: Every floor sample one period late (measured on time, delivered a period later).
LATE_FLOOR = {"floor": {"late_prob": 1.0, "late_s": FLOOR_PERIOD_S}}
#: How far ahead of the hole's near edge the robot starts, longest that fits first.
RUN_UPS_M = (0.6, 0.45, 0.3)
#: Each case shortens its run-up by a different step of this, so the arm is at another
#: phase of its sweep (0.1 m of travel per 1 s sweep) when the tip reaches the hole.
PHASE_STEP_M = 0.017
#: The operator keeps commanding forward this long after the robot should have stopped.
KEEP_PUSHING_S = 2.5
#: Trace times are written with 6 decimals.
TRACE_EPS_S = 2e-6


# --------------------------------------------------------------------------- the runner

RECORDED = (topics.FLOOR, topics.MOTORS, topics.EVENTS, topics.SIM_EVENTS)
DRIVE_PERIOD_S = 0.1


@dataclass
class Run:
    result: RunResult
    truth: list[tuple[float, Pose2D]]  # (t, world pose) at every physics step
    messages: dict[str, list[Any]] = field(default_factory=dict)

    def of(self, name: str) -> list[Any]:
        return self.messages.get(name, [])


class _Operated(SimBackend):
    """The simulation plus an operator and recorders on the daemon's own bus."""

    def __init__(
        self, robot: RobotConfig, simulation: Simulation, drive: DriveFn, run: Run
    ) -> None:
        super().__init__(robot, simulation, SimClock(fast_forward=True))
        self._drive = drive
        self._run = run

    def start_tasks(self, tg: asyncio.TaskGroup, ctx: TaskContext) -> None:
        super().start_tasks(tg, ctx)
        for topic in RECORDED:
            tg.create_task(self._record(ctx.bus, topic), name=f"record-{topic.name}")
        tg.create_task(self._truth(), name="record-truth")
        tg.create_task(self._operate(ctx.bus), name="operator")

    async def _record(self, bus: Bus, topic: topics.Topic[Any]) -> None:
        store = self._run.messages.setdefault(topic.name, [])
        async for message in bus.subscribe(topic, depth=100_000):
            store.append(message)

    async def _truth(self) -> None:
        step_s = 1.0 / self.config.physics_hz
        while True:
            self._run.truth.append((self.clock.now(), self.world.ground_truth()))
            await self.clock.sleep(step_s)

    async def _operate(self, bus: Bus) -> None:
        commands = bus.publisher(topics.CMD_VEL)
        while True:
            await self.clock.sleep(DRIVE_PERIOD_S)
            command = self._drive(bus, self.clock.now())
            if command is not None:
                commands.put(command)


def run_operated(
    world_path: Path, socket_dir: Path, drive: DriveFn, duration_s: float, **sim_settings: Any
) -> Run:
    """``duration_s`` simulated seconds in fast-forward, ``drive`` polled every 0.1 s."""
    sim = SimConfig.model_validate({"fast_forward": True, "world": world_path, **sim_settings})
    run = Run(RunResult("", 0.0, 0.0), [])

    async def main() -> RunResult:
        backend = _Operated(ROBOT, Simulation(load_world(world_path), sim), drive, run)
        return await run_daemon(
            ROBOT,
            endpoint_config(f"unixsock-stream/{socket_dir}/z.sock"),
            asyncio.Event(),
            backend=backend,
            duration_s=duration_s,
        )

    run.result = asyncio.run(main())
    return run


# --------------------------------------------------------------------------- the worlds


def _support_xy() -> np.ndarray:
    half = ROBOT.drive.wheel_base_m / 2.0
    return np.array([(0.0, half), (0.0, -half), *ROBOT.body.casters_m], dtype=np.float64)


def _body_corners() -> np.ndarray:
    body = ROBOT.body
    return np.array(
        [
            (x, y)
            for x in (-body.rear_m, body.front_m)
            for y in (-body.width_m / 2, body.width_m / 2)
        ]
    )


def _in_world(points: np.ndarray, x: float, y: float, yaw: float) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    return np.c_[x + c * points[:, 0] - s * points[:, 1], y + s * points[:, 0] + c * points[:, 1]]


def _start_facing(world: World, hole: Hole, phase_m: float) -> tuple[StartPose, float]:
    """A start on the duct's axis facing ``hole`` and the run-up to its near edge: the
    longest of ``RUN_UPS_M`` (less ``phase_m``) with the body inside the duct and off
    holes all the way."""
    geometry = WorldGeometry(world)
    corners = np.array(hole.polygon, dtype=np.float64)
    sides = np.roll(corners, -1, axis=0) - corners
    lengths = np.hypot(sides[:, 0], sides[:, 1])
    shorter = int(np.argmin(lengths))  # a full-width hole is shorter along the duct
    along = sides[shorter] / lengths[shorter]
    centre = corners.mean(axis=0)
    half_m = lengths[shorter] / 2.0
    body = _body_corners()
    for run_up_m in (r - phase_m for r in RUN_UPS_M):
        for direction in (along, -along):
            start = centre - direction * (half_m + run_up_m)
            yaw = math.atan2(direction[1], direction[0])
            ok = True
            for s in np.arange(0.0, run_up_m - 0.15, 0.02):  # until the tip is at the hole
                x, y = start + direction * s
                pts = _in_world(body, x, y, yaw)
                if not geometry.in_interior(pts[:, 0], pts[:, 1]).all():
                    ok = False
                    break
                if geometry.is_hole(pts[:, 0], pts[:, 1]).any():
                    ok = False
                    break
            if ok:
                return StartPose(float(start[0]), float(start[1]), yaw), run_up_m
    raise AssertionError(f"no straight approach to the hole {hole.polygon} in {world.name}")


def _trapdoor_worlds() -> Iterator[tuple[str, World, int]]:
    for name in ("hazard_hole", "trapdoor", "crossroad"):
        world = load_world(WORLDS / f"{name}.toml")
        for index in range(len(world.holes)):
            yield name, world, index
    for seed in (3, 11):
        world = generate_world(seed, total_length_m=30.0, trapdoors=2)
        assert len(world.holes) == 2, world.description
        for index in range(len(world.holes)):
            yield world.name, world, index


CASES = [
    pytest.param(world, index, (case % 6) * PHASE_STEP_M, id=f"{name}-hole{index}")
    for case, (name, world, index) in enumerate(_trapdoor_worlds())
]


def _write_world(world: World, folder: Path, name: str) -> Path:
    path = folder / f"{name}.toml"
    path.write_text(world_to_toml(world), encoding="utf-8")
    return path


# --------------------------------------------------------------------------- measures


def _margin_m(hole: Hole, truth: list[tuple[float, Pose2D]]) -> float:
    """Nearest any support point came to the hole's edge over the run (ground truth)."""
    polygon = shapely.Polygon(hole.polygon)
    support = _support_xy()
    nearest = math.inf
    for t, pose in truth:
        pts = _in_world(support, pose.x, pose.y, pose.yaw)
        assert not shapely.contains_xy(polygon, pts[:, 0], pts[:, 1]).any(), f"over it at {t}"
        nearest = min(nearest, float(shapely.distance(polygon, shapely.points(pts)).min()))
    return nearest


def _stop_latency_s(floor: list[Any], trace: Path) -> tuple[float, float]:
    """(first hole sample's stamp, time from it to the first zero command after it)."""
    holes = [s for s in floor if s.range_m is None]
    assert holes, "the floor sensor never saw the hole"
    first_s = holes[0].stamp_s
    t, left, right = np.loadtxt(trace, ndmin=2).T
    after = (t >= first_s - TRACE_EPS_S) & (left == 0.0) & (right == 0.0)
    assert after.any(), "the motors were never commanded to zero after the hole"
    before = t < first_s - TRACE_EPS_S
    assert left[before][-1] == pytest.approx(PEAK_M_S)  # at the peak speed until then
    return first_s, float(t[after][0] - first_s)


def _moved_m(truth: list[tuple[float, Pose2D]], after_s: float) -> float:
    poses = [pose for t, pose in truth if t >= after_s]
    assert poses
    return math.dist(poses[0][:2], poses[-1][:2])


# --------------------------------------------------------------------------- the holes


@pytest.mark.parametrize("late", [False, True], ids=["on-time", "floor-late"])
@pytest.mark.parametrize(("world", "hole_index", "phase_m"), CASES)
def test_the_robot_stops_before_every_hole_at_peak_speed(
    short_tmp: Path, world: World, hole_index: int, phase_m: float, late: bool
) -> None:
    hole = world.holes[hole_index]
    start, run_up_m = _start_facing(world, hole, phase_m)
    path = _write_world(dataclasses.replace(world, start=start), short_tmp, "facing")
    trace = short_tmp / "motors.trace"
    run = run_operated(
        path,
        short_tmp,
        forward(PEAK_M_S),
        run_up_m / PEAK_M_S + KEEP_PUSHING_S,
        slip=STEADY,
        motor_trace=trace,
        **({"faults": LATE_FLOOR} if late else {}),
    )
    counters = run.result.counters
    assert run.result.outcome == "duration" and counters["sim_fall"] == 0
    assert run.of("sim/events") == []
    margin_m = _margin_m(hole, run.truth)
    first_hole_s, latency_s = _stop_latency_s(run.of("floor"), trace)
    print(f"{world.name} hole {hole_index} late={late}: margin {margin_m:.3f} m, ", end="")
    print(f"latency {max(latency_s, 0.0) * 1e3:.1f} ms, run-up {run_up_m:.3f} m")
    # zero is commanded within one floor period of the hole sample's arrival
    assert latency_s <= FLOOR_PERIOD_S + TRACE_EPS_S
    # the tip leads the front caster by 0.08 m or more; stopping from 0.1 m/s takes ~1 cm
    assert margin_m > 0.05
    # the interlock stopped it on the floor sensor, and held while the operator pushed on
    assert counters.get("interlock_stops_floor", 0) == 1
    assert counters.get("interlock_releases", 0) == 0
    stops = [e for e in run.of("events") if e.source == "interlock"]
    assert len(stops) == 1 and stops[0].message.startswith("stop: hole"), stops
    states: list[MotorState] = run.of("motors")
    held = [s for s in states if s.stamp_s > first_hole_s + TRACE_EPS_S]
    assert held and all(s.left_m_s == 0.0 == s.right_m_s for s in held)
    assert all(s.stopped_reason.startswith("interlock: forward motion refused") for s in held[:-1])
    assert _moved_m(run.truth, first_hole_s + 0.3) < 0.001  # pushed on for seconds: no creep


def test_a_remote_operator_is_stopped_at_the_hole_too(zenoh_endpoint: str, short_tmp: Path) -> None:
    """The same from a second Zenoh session over a socket, on a paced clock."""
    time_scale = 5.0
    trace = short_tmp / "motors.trace"
    run = run_sim(
        WORLDS / "hazard_hole.toml",
        zenoh_endpoint,
        duration_s=11.0,
        drive=forward(PEAK_M_S),
        slip=STEADY,
        motor_trace=trace,
        time_scale=time_scale,
    )
    assert run.result.outcome == "duration" and run.result.counters["sim_fall"] == 0
    hole = load_world(WORLDS / "hazard_hole.toml").holes[0]
    truth = [
        (p.stamp_s, Pose2D(p.world_x_m, p.world_y_m, p.world_yaw_rad)) for p in run.of("sim/pose")
    ]
    assert _margin_m(hole, truth) > 0.05
    _, latency_s = _stop_latency_s(run.of("floor"), trace)
    # a paced clock behind the wall serves each instant once the loop has done the last
    # one's work: the same bound as in fast-forward
    assert latency_s <= FLOOR_PERIOD_S + TRACE_EPS_S


# --------------------------------------------------------------------------- contacts, bars


class ForwardThenBack:
    """Forward at the peak speed until the interlock has held the motors ``hold_s``, then
    back at ``back_m_s`` for ``back_s``, then nothing."""

    def __init__(self, hold_s: float = 1.0, back_m_s: float = -0.05, back_s: float = 2.0):
        self.hold_s, self.back_m_s, self.back_s = hold_s, back_m_s, back_s
        self.held_since_s: float | None = None
        self.backing_since_s: float | None = None
        self._motors: Subscription[MotorState] | None = None

    def __call__(self, bus: Bus, t: float) -> VelocityCommand | None:
        if self._motors is None:
            self._motors = bus.subscribe(topics.MOTORS, depth=1000)
        while (state := self._motors.poll()) is not None:
            if state.stopped_reason.startswith("interlock"):
                self.held_since_s = self.held_since_s or state.stamp_s
        held_s = None if self.held_since_s is None else t - self.held_since_s
        if self.backing_since_s is None and held_s is not None and held_s >= self.hold_s:
            self.backing_since_s = t
        if self.backing_since_s is None:
            return VelocityCommand(v_m_s=PEAK_M_S, w_rad_s=0.0, source="test")
        if t - self.backing_since_s < self.back_s:
            return VelocityCommand(v_m_s=self.back_m_s, w_rad_s=0.0, source="test")
        return None


def _straight_with_bar(bottom_m: float) -> World:
    return World(
        name="bar_test",
        start=StartPose(0.3, 0.0, 0.0),
        ducts=(Duct(((0.0, 0.0), (3.0, 0.0)), 0.30, 0.30),),
        bars=(Bar((1.3, -0.15), (1.3, 0.15), bottom_m),),
    )


def _contact_run(path: Path, socket_dir: Path) -> tuple[Run, ForwardThenBack]:
    drive = ForwardThenBack()
    return run_operated(path, socket_dir, drive, 14.0, slip=STEADY), drive


def _check_stop_then_backing_away(run: Run, drive: ForwardThenBack, source: str) -> None:
    counters = run.result.counters
    assert run.of("sim/events") == []  # the body never touched it
    assert counters.get(f"interlock_stops_{source}", 0) >= 1
    assert drive.held_since_s is not None and drive.backing_since_s is not None
    start_x = run.truth[0][1].x
    at_stop = [pose.x for t, pose in run.truth if t <= drive.backing_since_s][-1]
    assert at_stop - start_x > 0.5  # it drove up to the obstacle first
    pushed = [(t, pose) for t, pose in run.truth if t <= drive.backing_since_s]
    assert _moved_m(pushed, drive.held_since_s + 0.2) < 0.001  # no creeping while pushed
    # backing away is allowed: it backed, and the interlock released
    assert run.truth[-1][1].x < at_stop - 0.05
    releases = [
        e
        for e in run.of("events")
        if e.source == "interlock" and e.message.startswith(f"release: {source}")
    ]
    assert releases and releases[-1].stamp_s > drive.backing_since_s


@pytest.mark.parametrize("world", ["hazard_bump", "hazard_bar"])
def test_a_contact_stops_the_robot_and_backing_away_releases_it(
    short_tmp: Path, world: str
) -> None:
    run, drive = _contact_run(WORLDS / f"{world}.toml", short_tmp)
    _check_stop_then_backing_away(run, drive, "bumper")
    events = run.of("events")
    assert any(e.source == "interlock" and e.message.startswith("stop: contact") for e in events)


@pytest.mark.parametrize("bottom_m", [0.095, 0.085], ids=["in-band", "folded-back"])
def test_a_low_bar_read_by_the_ceiling_sensor_stops_the_robot(
    short_tmp: Path, bottom_m: float
) -> None:
    """0.045 m above the sensor it is read directly; 0.035 m is inside the Sharp
    sensor's fold-back (under 4 cm), out of its band."""
    path = _write_world(_straight_with_bar(bottom_m), short_tmp, "bar")
    run, drive = _contact_run(path, short_tmp)
    _check_stop_then_backing_away(run, drive, "ceiling")
    first = next(e for e in run.of("events") if e.source == "interlock")
    assert first.message.startswith("stop: low bar"), first
