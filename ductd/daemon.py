"""The supervisor: opens the bus and the devices, runs every task in one TaskGroup.

Shutdown is injected: the caller sets ``shutdown`` (on SIGINT/SIGTERM, a finished
simulation, a test). Whatever ends the run (that event, a task's exception, cancellation),
the motor task commands zero on its way out and every device is closed, motors
included, before the bus closes.
"""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path
from typing import Any

import zenoh

from drivers.base import Clock, Device
from drivers.devices import DeviceSet

from .backends import Backend, TaskContext
from .bus import topics
from .bus.session import Bus, Publisher, open_bus
from .clock import WallClock
from .config import RobotConfig
from .fusion.estimator import PoseEstimator
from .interlock import Interlock, InterlockConfig
from .mission.run import MissionOptions, start_mission
from .profile import TaskProfiler
from .record import RecorderConfig, RunRecorder
from .safety import SafetySensors
from .sdnotify import daemon_summary, run_notifier
from .slam.resume import ResumePoint
from .tasks.arm import ArmControl, sweep_arm
from .tasks.camera import make_video_writer, run_camera
from .tasks.fusion import run_fusion
from .tasks.indicators import run_indicators
from .tasks.mapping import MappingTask
from .tasks.motor import MotorTask
from .tasks.recorder import RecorderTask
from .tasks.sensors import publish_samples
from .tasks.state import DaemonState, EventLog
from .tasks.status import StatusTask

#: A safety sensor silent for this many of its sample periods stops the motors.
SAFETY_MAX_PERIODS = 3.0


class _Stop(Exception):
    """Raised inside the TaskGroup to end it once ``shutdown`` is set."""


@dataclass
class RunResult:
    outcome: str  # "stopped" (shutdown), "duration", "fell"
    sim_time_s: float  # seconds of the daemon's clock (simulated in simulation)
    wall_time_s: float  # from the start of the tasks, set-up excluded
    counters: dict[str, int] = field(default_factory=dict)


ProgressFn = Callable[[DaemonState, float, float], None]


async def run_daemon(
    robot: RobotConfig,
    zenoh_config: zenoh.Config | Path,
    shutdown: asyncio.Event,
    *,
    backend: Backend,
    duration_s: float | None = None,
    progress: ProgressFn | None = None,
    progress_every_s: float = 2.0,
    mapping: bool = False,
    map_dir: Path | None = None,
    interlock: bool = True,
    profiler: TaskProfiler | None = None,
    mission: MissionOptions | None = None,
    video_dir: Path | None = None,
    record_dir: Path | None = None,
    recording: RecorderConfig | None = None,
    resume: ResumePoint | None = None,
) -> RunResult:
    """Run until ``shutdown`` is set (or ``duration_s`` seconds of the clock have passed).

    ``mapping`` runs SLAM in the daemon, its scan matches correcting the fused pose (always
    on with a mission); with ``map_dir`` it writes map snapshots there and the final map
    at the end. ``interlock`` false leaves the safety interlock out of the
    motor path: only for tests of the simulator's own collisions and falls. ``profiler``
    (a new one by default) counts every task's processor time and wake-ups; the status
    message carries the last few seconds of it (``ductctl status --cpu``). ``mission``
    runs the autonomous mission (mapping, navigation, exploration, behaviour) and collects
    what it produced into the options object. With a camera, ``video_dir`` records the
    inspection video there (segments and ``index.csv``). ``record_dir`` records every
    topic to rotated MCAP files there (an unfinished file from a crash is recovered).
    ``resume`` carries on a run that died from its saved SLAM state (mapping on, the
    motors held until relocalised: ``ductd/slam/resume.py``).
    """
    clock = backend.clock
    wall = WallClock()
    state = DaemonState()
    arm = ArmControl()
    mapping = mapping or mission is not None or resume is not None
    profiler = profiler if profiler is not None else TaskProfiler()
    bus_cm = open_bus(zenoh_config, robot.robot_id, queue_depth=robot.bus.queue_depth)
    # the devices close (motors at zero) before the bus does
    async with bus_cm as bus, contextlib.AsyncExitStack() as stack:
        stack.enter_context(profiler.installed())  # every task created from here on
        for device in backend.devices.all():
            await stack.enter_async_context(_opened(device))
        publishers: list[Publisher[Any]] = []

        def publish(topic: topics.Topic[Any]) -> Publisher[Any]:
            return _publish(bus, topic, publishers)

        events = EventLog(publish(topics.EVENTS), clock.now)
        recorder_task = None
        if record_dir is not None:
            recorder = stack.enter_context(
                RunRecorder(
                    record_dir,
                    recording,
                    laser_pose=(robot.laser.x_m, robot.laser.y_m, robot.laser.yaw_rad),
                    metadata={"robot_id": robot.robot_id, "backend": backend.kind},
                )
            )
            # subscribes here, before any task publishes
            recorder_task = RecorderTask(
                bus, recorder, clock, events=events, counters=state.counters
            )

        def on_reject(topic: str, why: str) -> None:
            state.counters["rejected_messages"] += 1
            events.emit("warning", "bus", why)

        bus.reject_listeners.append(on_reject)
        bus.liveliness_token()
        state.mode = "manual"
        wall_start, clock_start = wall.now(), clock.now()
        try:
            async with asyncio.TaskGroup() as tg:
                if recorder_task is not None:
                    tg.create_task(recorder_task.run(), name="recorder")
                backend.start_tasks(tg, TaskContext(bus, state, events, shutdown, publish))
                _start_device_tasks(
                    tg,
                    bus,
                    clock,
                    robot,
                    backend.devices,
                    state,
                    events,
                    publishers,
                    interlock=interlock,
                    arm=arm,
                )
                if mapping:
                    mapper = _start_mapping(
                        tg, bus, robot, state, events, publishers, map_dir, resume
                    )
                    if mission is not None:
                        start_mission(
                            tg, bus, clock, robot, state, events, publish, mapper, arm, mission,
                            shutdown,
                        )  # fmt: skip
                status = StatusTask(
                    bus,
                    clock,
                    state,
                    lambda: publishers,
                    backend=backend.kind,
                    period_s=1.0 / robot.bus.status_hz,
                    time_scale=backend.time_scale,
                    fast_forward=backend.fast_forward,
                    profiler=profiler,
                )
                tg.create_task(status.run(), name="status")
                tg.create_task(run_notifier(partial(daemon_summary, state)), name="sdnotify")
                if video_dir is not None and backend.devices.camera is not None:
                    writer = make_video_writer(
                        robot.video, backend.kind, video_dir, clock, backend.devices.camera
                    )
                    frames = (
                        bus.subscribe(topics.CAMERA, depth=16) if writer.pushes_frames else None
                    )
                    tg.create_task(run_camera(writer, frames, clock, state, events), name="video")
                if duration_s is not None:
                    tg.create_task(_end_after(clock, duration_s, state, shutdown), name="timer")
                if progress is not None:
                    tg.create_task(
                        _report(progress, state, clock, wall, progress_every_s), name="progress"
                    )
                tg.create_task(_wait(shutdown), name="shutdown")
        except* _Stop:
            pass
        wall_time_s = wall.now() - wall_start
        for key, count in backend.counters().items():
            state.counters[key] = count  # (Counter.update would add)
    return RunResult(
        outcome=state.outcome or "stopped",
        sim_time_s=clock.now() - clock_start,
        wall_time_s=wall_time_s,
        counters=dict(state.counters),
    )


def _start_device_tasks(
    tg: asyncio.TaskGroup,
    bus: Bus,
    clock: Clock,
    robot: RobotConfig,
    devices: DeviceSet,
    state: DaemonState,
    events: EventLog,
    publishers: list[Publisher[Any]],
    *,
    interlock: bool = True,
    arm: ArmControl | None = None,
) -> None:
    """One publishing task per sensor, the motor task (with the safety interlock unless
    ``interlock`` is false), fusion, the arm sweep, the indicators."""
    rates = robot.rates

    def battery_seen(sample: Any) -> None:
        state.battery_v = sample.voltage_v

    # The motors move only while the safety sensors are read: a few periods of silence
    # from any of them (a failing driver, a dead bus) stops them. Their samples, and the
    # arm's angle, also feed the interlock in the motor task as they arrive.
    safety = SafetySensors(
        {
            "bumper": SAFETY_MAX_PERIODS / rates.bumper_hz,
            "floor": SAFETY_MAX_PERIODS / rates.floor_hz,
            "ceiling": SAFETY_MAX_PERIODS / rates.ceiling_hz,
        }
    )
    motor = MotorTask(
        devices.motors,
        clock,
        robot.limits,
        robot.drive.wheel_base_m,
        bus.subscribe_polled(topics.CMD_VEL, depth=8),
        _publish(bus, topics.MOTORS, publishers),
        state,
        safety,
        interlock=Interlock(InterlockConfig.from_spec(robot.spec)) if interlock else None,
        events=events,
    )

    sensors: list[tuple[Any, Any, float, Callable[[Any], None] | None]] = [
        (devices.laser, topics.SCAN, robot.laser.rate_hz, None),
        (devices.encoders, topics.ENCODERS, rates.encoders_hz, None),
        (devices.imu, topics.IMU, rates.imu_hz, None),
        (devices.floor, topics.FLOOR, rates.floor_hz, None),
        (devices.ceiling, topics.CEILING, rates.ceiling_hz, None),
        (devices.bumper, topics.BUMPER, rates.bumper_hz, None),
        (devices.servo, topics.SERVO, rates.servo_hz, partial(motor.safety_sample, "servo")),
        (devices.battery, topics.BATTERY, rates.battery_hz, battery_seen),
    ]
    if devices.camera is not None:
        sensors.append((devices.camera, topics.CAMERA, rates.camera_hz, None))
    for device, topic, rate_hz, on_sample in sensors:
        on_error = None
        if device.name in safety.names:
            name = device.name
            on_sample = partial(motor.safety_sample, name)
            on_error = partial(safety.failed, name)
        tg.create_task(
            publish_samples(
                device,
                _publish(bus, topic, publishers),
                clock,
                state,
                events,
                retry_s=1.0 / rate_hz,
                on_sample=on_sample,
                on_error=on_error,
            ),
            name=device.name,
        )
    tg.create_task(motor.run(), name="motors")
    estimator = state.estimator = PoseEstimator(robot.fusion, robot.drive)
    tg.create_task(
        run_fusion(
            estimator,
            clock,
            bus.subscribe(topics.ENCODERS, depth=256),
            bus.subscribe(topics.IMU, depth=256),
            _publish(bus, topics.ODOM, publishers),
            _publish(bus, topics.POSE, publishers),
            state,
        ),
        name="fusion",
    )
    tg.create_task(sweep_arm(devices.servo, clock, robot.arm, arm), name="arm")
    tg.create_task(run_indicators(devices.leds, devices.buzzer, clock, state), name="indicators")


def _start_mapping(
    tg: asyncio.TaskGroup,
    bus: Bus,
    robot: RobotConfig,
    state: DaemonState,
    events: EventLog,
    publishers: list[Publisher[Any]],
    map_dir: Path | None,
    resume: ResumePoint | None = None,
) -> MappingTask:
    """SLAM on the scans, sharing the fusion task's estimator (scan matches correct it);
    ``resume``: restored from a run that died (it puts the estimator at its pose)."""
    assert state.estimator is not None
    mapping = MappingTask(
        state.estimator,
        bus.subscribe(topics.SCAN, depth=64),
        _publish(bus, topics.MAP, publishers),
        robot.laser,
        state,
        bus=bus,
        events=events,
        map_dir=map_dir,
        resume=resume,
    )
    tg.create_task(mapping.run(), name="mapping")
    return mapping


def _publish(
    bus: Bus, topic: topics.Topic[Any], publishers: list[Publisher[Any]]
) -> Publisher[Any]:
    publisher = bus.publisher(topic)
    publishers.append(publisher)
    return publisher


@contextlib.asynccontextmanager
async def _opened(device: Device) -> Any:
    await device.open()
    try:
        yield device
    finally:
        await device.close()


async def _wait(shutdown: asyncio.Event) -> None:
    await shutdown.wait()
    raise _Stop


async def _end_after(
    clock: Clock, duration_s: float, state: DaemonState, shutdown: asyncio.Event
) -> None:
    await clock.sleep(duration_s)
    if state.outcome is None:
        state.outcome = "duration"
    shutdown.set()


async def _report(
    progress: ProgressFn, state: DaemonState, clock: Clock, wall: WallClock, every_s: float
) -> None:
    start = wall.now()
    while True:
        await wall.sleep(every_s)
        progress(state, clock.now(), wall.now() - start)
