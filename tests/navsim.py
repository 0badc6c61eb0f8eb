"""Closed-loop navigation in the simulated duct: SimWorld physics driven by a Navigator.

No daemon and no bus: at every physics step (50 Hz) the arm sensors are read at the arm
tip (floor sensor, ceiling sensor, bumper) and reported to the navigator as the real task
would; at 10 Hz the laser's ranges (with the twin's noise and dropouts) become map-frame
end points for the local costmap; at 20 Hz the navigator steps on the ground-truth pose
and its command goes through the motor task's limits and ramps to the wheels.

The global map is an ``OccupancyGrid`` built beforehand by inserting laser scans taken at
ground-truth poses every 0.3 m along the reachable duct centrelines (four headings per
place, so the 240 degree scanner sees all round and every cell gets several updates).
That is a "perfect SLAM" map with the real grid's thresholds, noise-thickened walls and
half-cell quantisation, made in seconds; driving an explorer first would add minutes per
world and test the explorer, not navigation. Holes, low bars and bumps are not in it: the
laser does not see them, so the navigator discovers them with the arm, as on the robot.

Collisions and falls are the physics' own events (``drain_events``).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt
import shapely
from shapely.geometry.base import BaseGeometry

from drivers.laser.sim import noisy_ranges
from drivers.sim.config import SimConfig
from drivers.sim.geometry import WorldGeometry
from drivers.sim.physics import Pose2D, SimWorld
from drivers.sim.raycast import cast_rays, segments_near
from drivers.sim.world import World
from drivers.spec import RobotSpec
from ductd.config import RobotConfig
from ductd.motion import BodyVelocity, clamp_velocity, ramp_velocity, wheel_speeds
from ductd.nav.config import NavConfig
from ductd.nav.costmap import Costmap, scan_end_points
from ductd.nav.navigator import Navigator, NavOutput
from ductd.slam.grid import GridConfig, OccupancyGrid

FloatArray = npt.NDArray[np.float64]

CONTROL_HZ = 20.0
SCAN_HZ = 10.0


# --------------------------------------------------------------------------- frames


@dataclass(frozen=True)
class Frames:
    """World <-> map (the start pose) transforms of one world."""

    x0: float
    y0: float
    yaw0: float

    @classmethod
    def of(cls, world: World) -> Frames:
        return cls(world.start.x, world.start.y, world.start.yaw)

    def to_map(self, xy: npt.ArrayLike) -> FloatArray:
        p = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        c, s = math.cos(self.yaw0), math.sin(self.yaw0)
        dx, dy = p[:, 0] - self.x0, p[:, 1] - self.y0
        return np.column_stack([c * dx + s * dy, -s * dx + c * dy])

    def to_world(self, xy: npt.ArrayLike) -> FloatArray:
        p = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        c, s = math.cos(self.yaw0), math.sin(self.yaw0)
        return np.column_stack(
            [self.x0 + c * p[:, 0] - s * p[:, 1], self.y0 + s * p[:, 0] + c * p[:, 1]]
        )


# --------------------------------------------------------------------------- the prior map


def sample_points(region: BaseGeometry, spacing_m: float, rng: np.random.Generator) -> FloatArray:
    """Points on a jittered square lattice inside a region (world frame)."""
    if region.is_empty:
        return np.zeros((0, 2))
    xmin, ymin, xmax, ymax = region.bounds
    xs = np.arange(xmin, xmax + spacing_m, spacing_m)
    ys = np.arange(ymin, ymax + spacing_m, spacing_m)
    gx, gy = np.meshgrid(xs, ys)
    pts = np.column_stack([gx.ravel(), gy.ravel()])
    pts += rng.uniform(-0.3, 0.3, pts.shape) * spacing_m
    return pts[shapely.contains_xy(region, pts[:, 0], pts[:, 1])]


def centreline_points(geometry: WorldGeometry, robot: RobotSpec, spacing_m: float) -> FloatArray:
    """Points every ``spacing_m`` along the duct centrelines that the robot can reach."""
    reachable = geometry.reachable_floor(robot.body.width_m).buffer(-robot.body.width_m / 2)
    shapely.prepare(reachable)
    points = []
    for duct in geometry.world.ducts:
        line = shapely.LineString(duct.points)
        count = max(2, int(line.length / spacing_m) + 1)
        along = shapely.line_interpolate_point(line, np.linspace(0.0, line.length, count))
        points.append(shapely.get_coordinates(along))
    pts = np.vstack(points)
    return pts[shapely.contains_xy(reachable, pts[:, 0], pts[:, 1])]


def scan_map(
    world: World,
    geometry: WorldGeometry,
    robot: RobotSpec,
    sim: SimConfig,
    *,
    spacing_m: float = 0.30,
    seed: int = 0,
    resolution_m: float = 0.05,
) -> OccupancyGrid:
    """An occupancy grid (map frame) from noisy scans at poses over the reachable floor."""
    rng = np.random.default_rng(seed)
    frames = Frames.of(world)
    laser = robot.laser
    places = centreline_points(geometry, robot, spacing_m)
    segments = geometry.laser_segments(laser.height_m)
    index = geometry.laser_index(laser.height_m)
    steps = np.arange(laser.first_step, laser.last_step + 1, dtype=np.float64)
    beams = (steps - laser.front_step) * laser.angle_increment_rad
    grid = OccupancyGrid(GridConfig(resolution_m=resolution_m))
    noise = sim.noise
    for x, y in places:
        base = float(rng.uniform(-math.pi, math.pi))
        for yaw in (base, base + math.pi, base + math.pi / 2, base - math.pi / 2):
            ox, oy = x + laser.x_m * math.cos(yaw), y + laser.x_m * math.sin(yaw)
            near = segments_near(segments, index, (ox, oy), laser.range_max_m)
            true_m = cast_rays((ox, oy), yaw + beams, near, laser.range_max_m)
            ranges = noisy_ranges(
                true_m,
                rng,
                noise.laser_range_std_m,
                noise.laser_dropout_prob,
                laser.range_min_m,
                laser.range_max_m,
            ).astype(np.float64)
            ok = np.isfinite(ranges)
            a = yaw + beams[ok]
            ends = np.column_stack([ox + ranges[ok] * np.cos(a), oy + ranges[ok] * np.sin(a)])
            origin = frames.to_map([ox, oy])[0]
            grid.insert_scan(origin, frames.to_map(ends), np.ones(len(ends), dtype=bool))
    return grid


# --------------------------------------------------------------------------- goal sets


def hazard_shapes(geometry: WorldGeometry, robot: RobotSpec) -> BaseGeometry:
    """The hazards that stop the robot: holes, bumps it cannot climb, bars below its top."""
    bars = [
        shapely.LineString([tuple(row[:2]), tuple(row[2:])])
        for row, bottom in zip(geometry.bars, geometry.bar_bottoms_m, strict=True)
        if bottom < robot.body.height_m
    ]
    tall = geometry.bump_polygons_taller_than(robot.body.climb_height_m)
    return shapely.union_all([*geometry.holes, *tall, *bars])


def centre_space(
    geometry: WorldGeometry, robot: RobotSpec, margin_m: float, hazard_margin_m: float = 0.0
) -> BaseGeometry:
    """Where the robot's centre can be: the reachable floor eroded by half the width +
    ``margin_m``, and kept ``hazard_margin_m`` from the hazards (holes, tall bumps, low
    bars: the navigator marks what the arm finds as discs around the arm tip and keeps
    its centre an inscribed radius from them, so goals closer than that are refused)."""
    reachable = geometry.reachable_floor(robot.body.width_m)
    space = reachable.buffer(-(robot.body.width_m / 2.0 + margin_m))
    hazards = hazard_shapes(geometry, robot)
    if hazard_margin_m > 0.0 and not hazards.is_empty:
        space = space.difference(hazards.buffer(hazard_margin_m))
    return space


def unreachable_space(geometry: WorldGeometry, robot: RobotSpec, margin_m: float) -> BaseGeometry:
    """Interior where a robot centre could stand but that the start cannot reach (behind
    holes, low bars, tall bumps), plus narrow ducts' centrelines (too narrow to enter)."""
    half = robot.body.width_m / 2.0 + margin_m
    reachable = geometry.reachable_floor(robot.body.width_m).buffer(0.05)
    interior = geometry.interior
    if geometry.holes:
        interior = interior.difference(shapely.union_all(geometry.holes))
    behind = interior.buffer(-half).difference(reachable)
    narrow = [
        shapely.LineString(d.points).buffer(0.02)
        for d in geometry.world.ducts
        if d.width < robot.body.width_m
    ]
    pieces = [behind, *[n.difference(reachable) for n in narrow]]
    return shapely.union_all([p for p in pieces if not p.is_empty])


# --------------------------------------------------------------------------- closed loop


@dataclass
class GoalOutcome:
    goal_map: tuple[float, float]
    reachable: bool  # the goal was sampled from the reachable floor
    status: str  # succeeded | failed | refused | timeout | fell
    reason: str
    sim_time_s: float
    planned_length_m: float
    driven_length_m: float
    collisions: int
    falls: int
    clearance_samples_m: list[float] = field(default_factory=list)
    first_plan_xy: FloatArray = field(default_factory=lambda: np.zeros((0, 2)))
    # the costmap the first plan searched (the global one with the local layer laid over)
    first_plan_costmap: Costmap | None = None
    start_map: tuple[float, float] = (0.0, 0.0)


class ClosedLoop:
    """One SimWorld and one Navigator; goals are chained from wherever the robot stops."""

    def __init__(
        self,
        world: World,
        *,
        seed: int = 1,
        sim: SimConfig | None = None,
        nav: NavConfig | None = None,
        grid: OccupancyGrid | None = None,
    ) -> None:
        self.world = world
        self.geometry = WorldGeometry(world)
        robot_config = RobotConfig()
        self.robot = robot_config.spec
        self.limits = robot_config.limits
        self.sim_config = sim or SimConfig(seed=seed)
        self.sim = SimWorld(
            world, self.geometry, self.robot, self.sim_config, np.random.default_rng(seed)
        )
        self.frames = Frames.of(world)
        self.nav_config = nav or NavConfig.for_robot(robot_config)
        self.grid = grid or scan_map(world, self.geometry, self.robot, self.sim_config, seed=seed)
        self.navigator = Navigator(self.nav_config)
        self.rng = np.random.default_rng(seed + 1000)
        self.velocity = BodyVelocity()
        self.arm_mode = "sweep"
        self._sweep_side = 1.0
        self._next_sweep_s = 0.0
        self._next_control_s = 0.0
        self._next_scan_s = 0.0
        self.last_output: NavOutput | None = None
        self.wall_segments = np.vstack([self.geometry.walls])
        self.navigator.update_map(self.grid, 0.0, full=True)
        self._step_count = 0

    # -- sensors ------------------------------------------------------------------------

    def pose(self) -> tuple[float, float, float]:
        p = self.sim.pose_in_map()
        return (p.x, p.y, p.yaw)

    def scan_points_map(self) -> FloatArray:
        laser = self.robot.laser
        true_m = self.sim.laser_ranges()
        noise = self.sim_config.noise
        ranges = noisy_ranges(
            true_m,
            self.rng,
            noise.laser_range_std_m,
            noise.laser_dropout_prob,
            laser.range_min_m,
            laser.range_max_m,
        ).astype(np.float64)
        x, y, yaw = self.pose()
        laser_pose = (x + laser.x_m * math.cos(yaw), y + laser.x_m * math.sin(yaw), yaw)
        return scan_end_points(
            ranges,
            self.sim.beam_angles_rad,
            laser_pose,
            min_range_m=laser.range_min_m,
            max_range_m=laser.range_max_m,
        )

    def arm_tip_map(self) -> tuple[float, float]:
        tip = self.frames.to_map(self.sim.arm_tip_xy())[0]
        return (float(tip[0]), float(tip[1]))

    def _drive_arm(self, now_s: float) -> None:
        arm = self.robot.arm
        if self.arm_mode == "retract":
            self.sim.set_arm_target(arm.retracted_angle_rad)
            self._next_sweep_s = now_s
            return
        if now_s >= self._next_sweep_s:
            self.sim.set_arm_target(self._sweep_side * arm.sweep_half_angle_rad)
            self._sweep_side = -self._sweep_side
            self._next_sweep_s = now_s + arm.sweep_period_s / 2.0

    def clearance_m(self) -> float:
        """True distance from the body centre to the nearest wall (for the report)."""
        g = self.sim.ground_truth()
        rows = self.geometry.wall_index.query(g.x - 1.0, g.y - 1.0, g.x + 1.0, g.y + 1.0)
        if not len(rows):
            return 1.0
        from drivers.sim.raycast import point_segment_distances

        d = point_segment_distances(np.array([g.x]), np.array([g.y]), self.geometry.walls[rows])
        return float(d.min())

    # -- the loop -------------------------------------------------------------------------

    def step_physics(self) -> NavOutput | None:
        """One physics step with its sensor readings; the navigator when it is due."""
        sim = self.sim
        now = sim.time_s
        nav = self.navigator
        self._drive_arm(now)
        tip = self.arm_tip_map()
        nav.report_arm(
            now,
            tip,
            floor_range_m=sim.floor_range_m(),
            bumper_pressed=sim.bumper_pressed(),
            ceiling_range_m=sim.ceiling_range_m(),
            floor_sensor_height_m=self.robot.arm.floor_sensor_height_m,
            ceiling_sensor_height_m=self.robot.arm.ceiling_sensor_height_m,
        )
        points = None
        if now >= self._next_scan_s - 1e-9:
            # a scan the local costmap does not want yet is not turned into points (as
            # the mission task does: the costmap updates at ``local_update_period_s``)
            points = self.scan_points_map() if nav.scan_due(now) else None
            self._next_scan_s += 1.0 / SCAN_HZ
        output = None
        if points is not None:
            x, y, yaw = self.pose()
            laser_x = self.robot.laser.x_m
            laser_xy = (x + laser_x * math.cos(yaw), y + laser_x * math.sin(yaw))
            nav.add_scan(now, points, (x, y), laser_xy)
        if now >= self._next_control_s - 1e-9:
            self._next_control_s += 1.0 / CONTROL_HZ
            output = nav.step(now, self.pose(), (self.velocity.v_m_s, self.velocity.w_rad_s))
            self.arm_mode = output.arm
            self._command(output, 1.0 / CONTROL_HZ)
            self.last_output = output
        sim.step(sim.step_s)
        return output

    def _command(self, output: NavOutput, dt_s: float) -> None:
        lim = self.limits
        target = clamp_velocity(
            BodyVelocity(output.v_m_s, output.w_rad_s), lim.max_speed_m_s, lim.max_turn_rate_rad_s
        )
        self.velocity = ramp_velocity(
            self.velocity, target, lim.max_accel_m_s2, lim.max_turn_accel_rad_s2, dt_s
        )
        left, right = wheel_speeds(self.velocity, self.robot.drive.wheel_base_m)
        self.sim.set_wheel_command(left, right)

    def run_goal(
        self,
        goal_map: tuple[float, float],
        *,
        reachable: bool,
        timeout_s: float = 600.0,
        on_step: Callable[[ClosedLoop], None] | None = None,
    ) -> GoalOutcome:
        """Drive to one goal; returns when the navigator succeeds or fails, or on timeout."""
        sim = self.sim
        start_xy = self.pose()[:2]
        start_s = sim.time_s
        counters_before = dict(sim.counters)
        accepted = self.navigator.set_goal(goal_map[0], goal_map[1], hold=True)  # a goto
        outcome = GoalOutcome(goal_map, reachable, "refused", accepted.reason, 0.0, 0.0, 0.0, 0, 0)
        outcome.start_map = (float(start_xy[0]), float(start_xy[1]))
        if not accepted.accepted:
            return outcome
        driven = 0.0
        last = np.array(start_xy)
        planned = 0.0
        status = "timeout"
        reason = f"no result within {timeout_s:g} s"
        next_clearance_s = sim.time_s
        while sim.time_s - start_s < timeout_s:
            output = self.step_physics()
            if on_step is not None:
                on_step(self)
            if sim.fallen:
                status, reason = "fell", "the robot fell"
                break
            here = np.array(self.pose()[:2])
            driven += float(np.hypot(*(here - last)))
            last = here
            if sim.time_s >= next_clearance_s:
                outcome.clearance_samples_m.append(self.clearance_m())
                next_clearance_s += 0.5
            if output is None:
                continue
            if planned == 0.0 and len(output.path_xy):
                planned = float(np.hypot(*np.diff(output.path_xy, axis=0).T).sum())
                outcome.first_plan_xy = output.path_xy.copy()
                outcome.first_plan_costmap = self.navigator.plan_costmap
            if output.status in ("succeeded", "failed"):
                status, reason = output.status, output.reason
                break
        if status == "timeout":
            self.navigator.cancel()
        self._settle()
        events = sim.drain_events()
        outcome.status = status
        outcome.reason = reason
        outcome.sim_time_s = sim.time_s - start_s
        outcome.planned_length_m = planned
        outcome.driven_length_m = driven
        outcome.collisions = sum(
            sim.counters[k] - counters_before[k] for k in ("wall", "bar", "bump")
        )
        outcome.falls = (
            sim.counters["fall"]
            - counters_before["fall"]
            + sum(0 for e in events if e.kind == "fall")
        )
        return outcome

    def _settle(self) -> None:
        """A few idle control steps so the robot is at rest before the next goal."""
        for _ in range(10):
            self.step_physics()

    def world_pose(self) -> Pose2D:
        return self.sim.ground_truth()


# --------------------------------------------------------------------------- goal sets


@dataclass
class WorldRun:
    """Outcomes of a chain of goals in one world, with the figures the benchmark reports."""

    name: str
    outcomes: list[GoalOutcome] = field(default_factory=list)
    path_ratios: list[float] = field(default_factory=list)  # first plan / unit-cost shortest
    map_s: float = 0.0
    wall_s: float = 0.0

    @property
    def collisions(self) -> int:
        return sum(o.collisions for o in self.outcomes)

    @property
    def falls(self) -> int:
        return sum(o.falls for o in self.outcomes)


def sample_goals(
    cl: ClosedLoop,
    rng: np.random.Generator,
    reachable: int,
    unreachable: int,
    margin_m: float = 0.02,
) -> list[tuple[tuple[float, float], bool]]:
    """Goals (map frame) from the reachable floor's centre space and from the floor the
    start cannot reach (behind holes, bars, bumps; narrow branches), shuffled.

    Reachable goals keep the navigator's hazard margin (the larger hazard disc radius plus
    the inscribed radius, 0.14 m by default) from every hazard: a goal 1 cm from a
    trapdoor's edge has a collision-free path, but a robot that marks what its arm finds
    with a safety disc refuses to stand there. Goals in that band are not sampled."""
    nav = cl.nav_config
    hazard_margin = max(nav.hole_radius_m, nav.contact_radius_m) + nav.inscribed_radius_m
    space = centre_space(cl.geometry, cl.robot, margin_m, hazard_margin)
    pts = sample_points(space, 0.1, rng)
    picks = [(p, True) for p in cl.frames.to_map(pts[rng.permutation(len(pts))[:reachable]])]
    if unreachable:
        space = unreachable_space(cl.geometry, cl.robot, margin_m)
        upts = sample_points(space, 0.05, rng) if not space.is_empty else np.zeros((0, 2))
        chosen = upts[rng.permutation(len(upts))[:unreachable]]
        picks += [(p, False) for p in cl.frames.to_map(chosen)]
    order = rng.permutation(len(picks))
    return [((float(picks[i][0][0]), float(picks[i][0][1])), picks[i][1]) for i in order]


def run_world(
    world: World,
    goals_reachable: int,
    goals_unreachable: int,
    *,
    seed: int = 3,
    timeout_per_m_s: float = 25.0,
) -> WorldRun:
    """Chain goals through one world (see ``sample_goals``) and collect the figures."""
    import time

    from ductd.nav.planner import shortest_path_length_m

    started = time.perf_counter()
    cl = ClosedLoop(world, seed=seed)
    run = WorldRun(world.name, map_s=time.perf_counter() - started)
    rng = np.random.default_rng(seed + 7)
    for goal, reachable in sample_goals(cl, rng, goals_reachable, goals_unreachable):
        start = cl.pose()[:2]
        timeout = 120.0 + timeout_per_m_s * math.hypot(goal[0] - start[0], goal[1] - start[1])
        outcome = cl.run_goal(goal, reachable=reachable, timeout_s=timeout)
        run.outcomes.append(outcome)
        # the shortest path on the grid the first plan searched: after a wedge the local
        # layer holds obstacles the global map does not
        costmap = outcome.first_plan_costmap
        if outcome.status == "succeeded" and len(outcome.first_plan_xy) and costmap is not None:
            shortest = shortest_path_length_m(costmap, start, goal, cl.nav_config)
            if math.isfinite(shortest) and shortest > 0.3:
                run.path_ratios.append(outcome.planned_length_m / shortest)
        if cl.sim.fallen:
            break
    run.wall_s = time.perf_counter() - started
    return run
