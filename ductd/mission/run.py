"""Putting the autonomous mission into a daemon run: the navigator, the explorer, the
mission task and the trajectory trace, on top of the mapping task.

``MissionOptions`` is what the caller asks for (which explorer, the settings, where the
truth comes from in simulation); after the run it holds what the run produced (the
mission's record, the map, the trajectory), for ``ductd sim --out`` to write and score.
"""

from __future__ import annotations

import asyncio
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from drivers.base import Clock

from ..bus import topics
from ..bus.commands import CommandServer
from ..bus.session import Bus, Publisher
from ..config import RobotConfig
from ..nav.config import NavConfig
from ..nav.navigator import Navigator
from ..slam.grid import OccupancyGrid
from ..tasks.arm import ArmControl
from ..tasks.mapping import MappingTask
from ..tasks.mission import Explorer, MissionInputs, MissionSettings, MissionTask
from ..tasks.state import DaemonState, EventLog
from .resumed import remember_across_restarts
from .trace import Pose, TrajectoryTrace, trace_trajectory

EXPLORERS = ("mapedge", "frontier")


@dataclass
class MissionOptions:
    explorer: str = "mapedge"
    settings: MissionSettings = field(default_factory=MissionSettings)
    nav: NavConfig | None = None  # default: NavConfig.for_robot(robot)
    truth: Callable[[], Pose] | None = None  # simulation: the true pose, map frame
    trace_hz: float = 5.0
    # studies (``ductd bench resolution``): what the mission reads instead of the SLAM grid
    # (a view of it at another resolution), and a wrapper round the explorer (timing it)
    map_view: Callable[[OccupancyGrid], OccupancyGrid] | None = None
    wrap_explorer: Callable[[Explorer], Explorer] | None = None
    # filled in by the run
    task: MissionTask | None = None
    mapping: MappingTask | None = None
    trace: TrajectoryTrace = field(default_factory=TrajectoryTrace)


def make_explorer(name: str, nav: NavConfig) -> Explorer:
    """The explorer called ``name`` (see ``EXPLORERS``)."""
    if name == "mapedge":
        from ..explore.mapedge import MapEdgeExplorer

        return MapEdgeExplorer()
    if name == "frontier":
        from ..explore.frontier import FrontierExplorer

        return FrontierExplorer()
    raise ValueError(f"unknown explorer {name!r} (known: {', '.join(EXPLORERS)})")


def start_mission(
    tg: asyncio.TaskGroup,
    bus: Bus,
    clock: Clock,
    robot: RobotConfig,
    state: DaemonState,
    events: EventLog,
    publish: Callable[[topics.Topic[Any]], Publisher[Any]],
    mapping: MappingTask,
    arm: ArmControl,
    options: MissionOptions,
    shutdown: asyncio.Event,
) -> MissionTask:
    assert state.estimator is not None
    nav_config = options.nav or NavConfig.for_robot(robot)
    navigator = Navigator(nav_config)
    inputs = MissionInputs(
        scans=bus.subscribe_polled(topics.SCAN, depth=4),
        floor=bus.subscribe_polled(topics.FLOOR, depth=64),
        bumper=bus.subscribe_polled(topics.BUMPER, depth=64),
        ceiling=bus.subscribe_polled(topics.CEILING, depth=32),
        arm=bus.subscribe_polled(topics.SERVO, depth=16),
        battery=bus.subscribe_polled(topics.BATTERY, depth=4),
    )

    def on_end(outcome: str) -> None:
        shutdown.set()

    explorer = make_explorer(options.explorer, nav_config)
    if options.wrap_explorer is not None:
        explorer = options.wrap_explorer(explorer)
    view = options.map_view

    task = MissionTask(
        clock=clock,
        spec=robot.spec,
        estimator=state.estimator,
        grid=(lambda: view(mapping.keeper.grid)) if view else (lambda: mapping.keeper.grid),
        navigator=navigator,
        explorer=explorer,
        inputs=inputs,
        arm=arm,
        cmd_pub=publish(topics.CMD_VEL),
        mission_pub=publish(topics.MISSION),
        state=state,
        events=events,
        commands=CommandServer(bus.session, robot.robot_id),
        settings=options.settings,
        on_end=on_end,
        hold=mapping.motion_hold,
    )
    remember_across_restarts(task, mapping, clock.now())
    options.task = task
    options.mapping = mapping
    tg.create_task(task.run(), name="mission")
    tg.create_task(
        trace_trajectory(
            clock, state.estimator, options.trace, truth=options.truth, rate_hz=options.trace_hz
        ),
        name="trace",
    )
    return task
