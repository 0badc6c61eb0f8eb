"""``ductd sim --out DIR``: a whole autonomous mission in simulation, then its run folder.

The daemon runs with the simulated twins over Zenoh (loopback) until the mission ends
(complete, stuck, fell, battery) or the timeout; then the map, the trajectory (estimate
and truth, both in the map frame), the hazards, the topology and ``report.json`` are
written to DIR. The report's figures that need the truth (explored fraction, return
error, collisions, falls) come from the simulation.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..backends import SimBackend, Simulation
from ..config import RobotConfig
from ..daemon import RunResult
from ..slam.grid import OccupancyGrid
from ..slam.mapio import atomic_write_bytes
from .outputs import Hazard, write_run_outputs
from .run import MissionOptions
from .scoring import explored_fraction, mark_body_floor


@dataclass(frozen=True)
class MissionFigures:
    """The headline figures of one simulated mission (``report.json``)."""

    report: dict[str, Any]

    @property
    def outcome(self) -> str:
        return str(self.report["outcome"])

    def line(self) -> str:
        r = self.report
        return (
            f"{r['world']}: {r['outcome']} with {r['explorer']} in {r['sim_time_s']:.0f} s sim "
            f"({r['wall_time_s']:.0f} s wall, x{r['speed_x']:.1f}), explored "
            f"{100 * r['explored_fraction']:.1f}%, path {r['path_length_m']:.1f} m, return "
            f"error {r['return_error_m']:.3f} m, {r['collisions']} collisions, "
            f"{r['falls']} falls, {r['goals']} goals, {r['dead_ends']} dead ends, "
            f"{r['holes_found']} holes, {r['bars_found']} bars"
        )


def final_grid(options: MissionOptions, robot: RobotConfig) -> OccupancyGrid:
    """The map after a last optimisation, at the corrected poses, with the floor the robot
    stood on (its footprint along the corrected trajectory) free."""
    assert options.mapping is not None
    slam = options.mapping.slam
    slam.finish()
    grid = slam.build_map()
    body = robot.body
    mark_body_floor(grid, slam.trajectory()[1], body.front_m, body.rear_m, body.width_m)
    return grid


def build_report(
    robot: RobotConfig,
    simulation: Simulation,
    backend: SimBackend,
    options: MissionOptions,
    result: RunResult,
    grid: OccupancyGrid,
) -> dict[str, Any]:
    world = simulation.world
    geometry = backend.world.geometry
    floor = geometry.reachable_floor(robot.body.width_m)
    start = (world.start.x, world.start.y, world.start.yaw)
    counters = result.counters
    mission = options.task
    record = mission.record if mission is not None else None
    summary = mission.explorer.summary() if mission is not None else {}
    hazards = record.hazards if record is not None else []
    truth = options.trace.array
    final = truth[-1, 4:6] if truth.shape[0] else (math.nan, math.nan)
    outcome = result.outcome
    if outcome == "duration":
        outcome = "timeout"
    return {
        "world": world.name,
        "explorer": options.explorer,
        "outcome": outcome,
        "sim_time_s": round(result.sim_time_s, 2),
        "wall_time_s": round(result.wall_time_s, 2),
        "speed_x": round(result.sim_time_s / max(result.wall_time_s, 1e-9), 2),
        "path_length_m": round(options.trace.path_length_m(), 3),
        "explored_fraction": round(explored_fraction(grid, floor, start), 4),
        "return_error_m": round(float(math.hypot(*final)), 4),
        "falls": int(counters.get("sim_fall", 0)),
        "collisions": int(sum(counters.get(f"sim_{k}", 0) for k in ("wall", "bar", "bump"))),
        "goals": record.goals if record is not None else 0,
        "goals_failed": record.goals_failed if record is not None else 0,
        "dead_ends": record.dead_ends if record is not None else 0,
        "branches": int(summary.get("branches", 0)),
        "holes_found": distinct_places(hazards, "hole"),
        "bars_found": distinct_places(hazards, "bar"),
        "bumps_found": distinct_places(hazards, "bump"),
        "centreline_m": round(geometry.centreline_length_m(), 2),
        "reachable_floor_m2": round(float(floor.area), 3),
        "transitions": [
            {"t_s": round(t.t_s, 2), "from": str(t.source), "to": str(t.target), "reason": t.reason}
            for t in (mission.behaviour.transitions if mission is not None else [])
        ],
        "explorer_summary": _jsonable(summary),
        "counters": {k: int(v) for k, v in sorted(counters.items()) if v},
    }


def distinct_places(hazards: Sequence[Hazard], kind: str, apart_m: float = 0.3) -> int:
    """How many separate hazards of ``kind``: one reading marks a hole wall to wall as
    several hazards, so marks closer than ``apart_m`` to a counted one are the same."""
    counted: list[tuple[float, float]] = []
    for h in hazards:
        if h.kind == kind and all(math.hypot(h.x_m - x, h.y_m - y) > apart_m for x, y in counted):
            counted.append((h.x_m, h.y_m))
    return len(counted)


def write_mission_outputs(
    out_dir: Path,
    robot: RobotConfig,
    simulation: Simulation,
    backend: SimBackend,
    options: MissionOptions,
    result: RunResult,
    profile: dict[str, Any] | None = None,
) -> MissionFigures:
    grid = final_grid(options, robot)
    report = build_report(robot, simulation, backend, options, result, grid)
    if profile is not None:
        report["profile"] = profile
    mission = options.task
    hazards = mission.record.hazards if mission is not None else []
    topology: dict[str, Any] = {"nodes": [], "edges": []}
    explorer = mission.explorer if mission is not None else None
    if explorer is not None and hasattr(explorer, "topology"):
        topology = json.loads(explorer.topology.to_json())
    write_run_outputs(out_dir, grid, options.trace, hazards, topology, report)
    atomic_write_bytes(out_dir / "world.toml", _world_text(simulation))
    return MissionFigures(report)


def _world_text(simulation: Simulation) -> bytes:
    from drivers.sim.worldgen import world_to_toml

    return world_to_toml(simulation.world).encode()


def _jsonable(value: Any) -> Any:
    return json.loads(json.dumps(value, default=str))
