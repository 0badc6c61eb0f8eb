"""Offline exploration harness: an explorer against a world, with perfect motion, no physics.

This is how the explorers are tuned; the closed-loop run in the daemon comes later. It reads
the simulation's truth (``drivers.sim``) and so is used only by tests and benchmarks.

One run (``run_exploration``):
1. the map is a fresh ``OccupancyGrid`` in the map frame (origin = start pose, as the
   robot's own map); the robot's pose is exact;
2. at every decision the explorer gets the grid and the pose; a ``Goal`` is planned on the
   *map* (Dijkstra over free cells with clearance >= the robot's half width from occupied
   cells, away from detected hazards, longer near walls) and the robot "teleports" along
   the path (smoothed, heading along it); when new scans block the next metre of the path,
   it is planned again from there, as the navigation would; a goal with ``yaw_rad`` ends
   with a turn in place (scanning on the way round); with ``check_turns`` only when the
   footprint fits inside the duct, 12 mm from its walls, at every heading of the turn
   (the navigation's test), else the turn is not made (``summary["turns_refused"]``),
   and a goal within ``here_m`` of the robot is reached where it stands (no drive to the
   cell's centre, which would turn the robot towards it);
3. on the way, every ``fine_m`` (2 cm), the arm's sweep is tested against the world: a hole
   under it, a low bar (bottom below the body's top) over it, a bump taller than the robot
   can climb against it: the robot stops there, the hazard is reported
   (``report_hazard`` then ``report_dead_end``), and the planner keeps away from it from
   then on. Falls (a wheel or caster over a hole) and collisions (the footprint leaving
   the interior, under a low bar or on a tall bump) are counted, never corrected;
4. a laser scan is ray-cast from the world (``drivers.sim.raycast`` on
   ``WorldGeometry.laser_segments`` at the scan plane's height) every ``step_m`` of travel
   and every ``turn_rad`` of turning, and inserted into the grid (beams without a return
   clear nothing, as the mapping pipeline does by default);
5. ``Complete`` ends the run; then a path home is planned on the final map.

Measured: outcome, explored fraction (``ductd.mission.scoring.explored_fraction`` over
``WorldGeometry.reachable_floor(robot width)``), path length, the path home, centreline
length, whether the network is a tree (its interior has no hole), goals, dead ends,
hazards, falls, collisions, navigation failures, and wall time per decision.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt
import shapely
from shapely.geometry import LineString, Polygon

from drivers.sim.geometry import WorldGeometry
from drivers.sim.raycast import cast_rays, segments_near
from drivers.sim.world import World
from drivers.spec import RobotSpec

from ..mission.scoring import explored_fraction, world_to_map
from ..slam.grid import FREE, OCCUPIED, UNKNOWN, GridConfig, OccupancyGrid
from . import gridops
from .types import Complete, Explorer, Goal, TrinaryWindow

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]


@dataclass(frozen=True, slots=True)
class HarnessConfig:
    step_m: float = 0.25  # travel between two scans
    turn_rad: float = 0.6  # turning between two scans
    fine_m: float = 0.02  # hazard / fall / collision test spacing
    resolution_m: float = 0.05
    clearance_m: float = 0.08  # planner: the robot's half width
    hazard_keep_out_m: float = 0.14  # planner: axle distance kept from a known hazard
    max_decisions: int = 3000
    max_replans: int = 40  # per goal
    here_m: float = 0.05  # with check_turns: a goal this near is reached where it stands
    check_turns: bool = False  # refuse turns in place the footprint does not fit (see 2.)
    max_path_factor: float = 6.0  # give up after this x centreline length (+ 20 m)
    beam_stride: int = 1  # use every n-th laser beam
    repeats: int = 4  # insertions per scan pose: at 10 Hz and 0.1 m/s the laser sees each
    # place ~25 times per 0.25 m; 4 insertions saturate the log-odds as those would

    def __post_init__(self) -> None:
        if not (0.0 < self.fine_m <= self.step_m):
            raise ValueError("HarnessConfig: need 0 < fine_m <= step_m")


@dataclass
class RunResult:
    world: str
    explorer: str
    outcome: str  # complete, fell, timeout, stuck
    reason: str
    explored_fraction: float
    path_m: float
    home_m: float  # length of the path home planned on the final map (inf: none)
    centreline_m: float
    tree: bool
    goals: int
    dead_ends: int
    hazards: int
    falls: int
    collisions: int
    failures: int
    decide_ms_mean: float
    decide_ms_max: float
    decide_ms_p95: float
    wall_s: float
    summary: dict[str, Any] = field(default_factory=dict)
    trajectory: FloatArray | None = None  # (n, 2) map frame
    grid: OccupancyGrid | None = None
    log: list[str] = field(default_factory=list)  # one line per decision
    contact_at: list[tuple[float, ...]] = field(default_factory=list)  # map-frame poses

    @property
    def tour_ratio(self) -> float:
        """(exploration + path home) / (2 x centreline length)."""
        return (self.path_m + self.home_m) / (2.0 * self.centreline_m)

    def row(self) -> dict[str, Any]:
        return {
            "world": self.world,
            "explorer": self.explorer,
            "outcome": self.outcome,
            "explored": round(self.explored_fraction, 4),
            "path_m": round(self.path_m, 1),
            "home_m": round(self.home_m, 1),
            "centre_m": round(self.centreline_m, 1),
            "tree": self.tree,
            "tour/2c": round(self.tour_ratio, 3),
            "goals": self.goals,
            "dead_ends": self.dead_ends,
            "hazards": self.hazards,
            "falls": self.falls,
            "collisions": self.collisions,
            "failures": self.failures,
            "ms_mean": round(self.decide_ms_mean, 2),
            "ms_p95": round(self.decide_ms_p95, 2),
            "ms_max": round(self.decide_ms_max, 2),
        }


# ---------------------------------------------------------------------------- world helpers


def is_tree(geometry: WorldGeometry) -> bool:
    """A duct network without loops: its interior has no interior ring."""
    return all(len(p.interiors) == 0 for p in shapely.get_parts(geometry.interior))


def rasterise_world(
    geometry: WorldGeometry, resolution_m: float = 0.05, *, map_frame: bool = True
) -> TrinaryWindow:
    """The world as a perfectly mapped trinary window: interior free, its border cells walls.

    Cells whose centre lies inside the interior are free, the cells 8-adjacent to them
    occupied, everything else unknown. In the map frame (start pose) unless ``map_frame``
    is false.
    """
    start = geometry.world.start
    pose = (start.x, start.y, start.yaw) if map_frame else (0.0, 0.0, 0.0)
    xmin, ymin, xmax, ymax = geometry.bounds
    corners = world_to_map(np.array([[xmin, ymin], [xmin, ymax], [xmax, ymin], [xmax, ymax]]), pose)
    lo = np.floor(corners.min(axis=0) / resolution_m).astype(int) - 2
    hi = np.floor(corners.max(axis=0) / resolution_m).astype(int) + 3
    nx, ny = int(hi[0] - lo[0]), int(hi[1] - lo[1])
    mx = (lo[0] + np.arange(nx) + 0.5) * resolution_m
    my = (lo[1] + np.arange(ny) + 0.5) * resolution_m
    gx, gy = np.meshgrid(mx, my)
    wx, wy = map_to_world(gx, gy, pose)
    free = geometry.in_interior(wx, wy)
    from scipy import ndimage

    wall = ndimage.binary_dilation(free, structure=gridops.EIGHT) & ~free
    values = np.full(free.shape, UNKNOWN, dtype=np.int8)
    values[free] = FREE
    values[wall] = OCCUPIED
    return TrinaryWindow(int(lo[0]), int(lo[1]), resolution_m, values)


def map_to_world(
    x: FloatArray, y: FloatArray, start_xyyaw: tuple[float, float, float]
) -> tuple[FloatArray, FloatArray]:
    sx, sy, syaw = start_xyyaw
    c, s = math.cos(syaw), math.sin(syaw)
    return sx + c * x - s * y, sy + s * x + c * y


# ---------------------------------------------------------------------------- the robot


class _Robot:
    """Truth of the simulated robot: pose in the world, sensing, hazard tests."""

    def __init__(self, world: World, geometry: WorldGeometry, spec: RobotSpec) -> None:
        self.world = world
        self.geometry = geometry
        self.spec = spec
        start = world.start
        self.start = (start.x, start.y, start.yaw)
        laser = spec.laser
        steps = np.arange(laser.first_step, laser.last_step + 1, dtype=np.float64)
        self.beams = (steps - laser.front_step) * laser.angle_increment_rad
        self.segments = geometry.laser_segments(laser.height_m)
        self.index = geometry.laser_index(laser.height_m)
        body = spec.body
        self.low_bars = [i for i, b in enumerate(world.bars) if b.bottom < body.height_m]
        self.tall_bumps = [i for i, b in enumerate(world.bumps) if b.height > body.climb_height_m]
        arm = spec.arm
        angles = np.linspace(-arm.sweep_half_angle_rad, arm.sweep_half_angle_rad, 5)
        self.arm_xy = np.column_stack(
            [body.front_m + arm.length_m * np.cos(angles), arm.length_m * np.sin(angles)]
        )
        half = spec.drive.wheel_base_m / 2.0
        self.support_xy = np.array([(0.0, half), (0.0, -half), *body.casters_m])
        fx, rx, hw = body.front_m, -body.rear_m, body.width_m / 2.0
        ring = [(fx, hw), (fx, -hw), (rx, -hw), (rx, hw)]
        pts = []
        for (ax, ay), (bx, by) in zip(ring, ring[1:] + ring[:1], strict=True):
            for t in np.linspace(0.0, 1.0, 6, endpoint=False):
                pts.append((ax + t * (bx - ax), ay + t * (by - ay)))
        self.footprint_xy = np.array(pts)
        self.footprint = Polygon(ring)
        self.turn_margin_m = 0.012  # the navigation's collision + rotate margins
        self.disc_r = body.width_m / 2.0
        angles = np.linspace(0.0, 2 * math.pi, 16, endpoint=False)
        self.disc_xy = self.disc_r * np.column_stack([np.cos(angles), np.sin(angles)])
        shapes = [LineString([world.bars[i].start, world.bars[i].end]) for i in self.low_bars] + [
            Polygon(world.bumps[i].polygon) for i in self.tall_bumps
        ]
        self.blockers = shapely.union_all(shapes) if shapes else None

    def to_world(self, pose_map: FloatArray) -> FloatArray:
        """Map-frame poses (n, 3) as world-frame poses."""
        x, y = map_to_world(pose_map[:, 0], pose_map[:, 1], self.start)
        return np.column_stack([x, y, pose_map[:, 2] + self.start[2]])

    def body_points(self, poses_w: FloatArray, local: FloatArray) -> tuple[FloatArray, FloatArray]:
        """World x, y (n, k) of body-frame points at each pose."""
        c, s = np.cos(poses_w[:, 2:3]), np.sin(poses_w[:, 2:3])
        x = poses_w[:, 0:1] + c * local[None, :, 0] - s * local[None, :, 1]
        y = poses_w[:, 1:2] + s * local[None, :, 0] + c * local[None, :, 1]
        return x, y

    def scan(self, pose_w: FloatArray, stride: int) -> tuple[FloatArray, FloatArray, BoolArray]:
        """Laser origin, end points and hit flags, world frame."""
        laser = self.spec.laser
        x, y, yaw = (float(v) for v in pose_w)
        ox = x + math.cos(yaw) * laser.x_m - math.sin(yaw) * laser.y_m
        oy = y + math.sin(yaw) * laser.x_m + math.cos(yaw) * laser.y_m
        angles = yaw + laser.yaw_rad + self.beams[::stride]
        segs = segments_near(self.segments, self.index, (ox, oy), laser.range_max_m)
        ranges = cast_rays((ox, oy), angles, segs, laser.range_max_m)
        hit = np.isfinite(ranges)
        r = np.where(hit, ranges, laser.range_max_m)
        ends = np.column_stack([ox + r * np.cos(angles), oy + r * np.sin(angles)])
        return np.array([ox, oy]), ends, hit

    def first_hazard(
        self, poses_w: FloatArray, known: set[tuple[str, int]]
    ) -> tuple[int, str, int, tuple[float, float]] | None:
        """First pose whose arm finds an unknown hazard: (index, kind, id, world xy)."""
        ax, ay = self.body_points(poses_w, self.arm_xy)
        n = poses_w.shape[0]
        first: tuple[int, str, int, tuple[float, float]] | None = None

        def consider(hit: BoolArray, kind: str, ident: int) -> None:
            nonlocal first
            rows = np.nonzero(hit.any(axis=1))[0]
            if rows.size and (first is None or rows[0] < first[0]):
                k = int(rows[0])
                j = int(np.nonzero(hit[k])[0][0])
                first = (k, kind, ident, (float(ax[k, j]), float(ay[k, j])))

        for i, hole in enumerate(self.geometry.holes):
            if ("hole", i) not in known:
                consider(np.asarray(shapely.contains_xy(hole, ax, ay)), "hole", i)
        for i in self.low_bars:
            if ("bar", i) not in known:
                b = self.world.bars[i]
                seg = np.array([[*b.start, *b.end]])
                d = _point_segment(ax.ravel(), ay.ravel(), seg).reshape(n, -1)
                consider(d <= 0.02, "bar", i)
        for i in self.tall_bumps:
            if ("bump", i) not in known:
                poly = Polygon(self.world.bumps[i].polygon)
                consider(np.asarray(shapely.contains_xy(poly, ax, ay)), "bump", i)
        return first

    def falls(self, poses_w: FloatArray) -> BoolArray:
        sx, sy = self.body_points(poses_w, self.support_xy)
        return np.asarray(np.asarray(self.geometry.is_hole(sx, sy)).any(axis=1), dtype=bool)

    def can_turn(self, pose_map: FloatArray, to_yaw_rad: float, step_rad: float = 0.05) -> bool:
        """Whether the footprint turns in place from ``pose_map`` to ``to_yaw_rad`` (the short
        way round, as the controller does) inside the interior, ``turn_margin_m`` from the
        walls at every step: the navigation refuses a turn that does not fit."""
        turn = math.remainder(to_yaw_rad - float(pose_map[2]), 2 * math.pi)
        steps = max(2, math.ceil(abs(turn) / step_rad) + 1)
        yaws = float(pose_map[2]) + np.linspace(0.0, turn, steps)
        poses = np.column_stack([np.full(steps, pose_map[0]), np.full(steps, pose_map[1]), yaws])
        fx, fy = self.body_points(self.to_world(poses), self.footprint_xy)
        pts = shapely.points(fx.ravel(), fy.ravel())
        inside = shapely.contains(self.geometry.interior, pts)
        clear = shapely.distance(self.geometry.interior.boundary, pts) >= self.turn_margin_m
        return bool((inside & clear).all())

    def contacts(self, poses_w: FloatArray) -> BoolArray:
        """The body's inscribed disc (radius = half width) outside the interior, or touching
        a low bar or a tall bump, per pose. (Heading and turning in place are the
        controller's business; this tests that goals and paths keep the robot's clearance.)"""
        fx, fy = self.body_points(poses_w, self.disc_xy)
        out = ~np.asarray(self.geometry.in_interior(fx, fy)).all(axis=1)
        if self.blockers is not None:
            d = shapely.distance(shapely.points(poses_w[:, 0], poses_w[:, 1]), self.blockers)
            out |= np.asarray(d) < self.disc_r
        return np.asarray(out, dtype=bool)


def _point_segment(px: FloatArray, py: FloatArray, seg: FloatArray) -> FloatArray:
    from .mapedge import segment_distances

    return segment_distances(px, py, seg)


# ---------------------------------------------------------------------------- planning


class _Planner:
    """Shortest drivable path on the current map, away from known hazards."""

    def __init__(self, config: HarnessConfig) -> None:
        self.config = config
        self.keep_out: list[tuple[float, float, float, float]] = []  # map-frame boxes... (segments)

    def block(self, segments_map: FloatArray) -> None:
        for row in segments_map:
            self.keep_out.append(tuple(float(v) for v in row))  # type: ignore[arg-type]

    def plan(
        self, grid: OccupancyGrid, start_xy: tuple[float, float], goal_xy: tuple[float, float]
    ) -> FloatArray | None:
        """Map-frame points (n, 2) from the start to the goal, or None."""
        margin = 1.5
        res = grid.resolution_m
        lo = np.floor((np.minimum(start_xy, goal_xy) - margin) / res).astype(int)
        hi = np.floor((np.maximum(start_xy, goal_xy) + margin) / res).astype(int) + 1
        window = grid.window(int(lo[0]), int(lo[1]), int(hi[0] - lo[0]), int(hi[1] - lo[1]))
        path = self._plan_in(TrinaryWindow.of(grid, window), start_xy, goal_xy)
        if path is None:
            path = self._plan_in(TrinaryWindow.of(grid, grid.full_window()), start_xy, goal_xy)
        return path

    def drivable(self, tw: TrinaryWindow) -> BoolArray:
        """Free cells with the robot's clearance from walls, away from known hazards."""
        cfg = self.config
        free = tw.values == FREE
        clearance = gridops.clearance_m(tw.values == OCCUPIED, tw.resolution_m)
        out = free & (clearance >= cfg.clearance_m - 1e-9)
        if self.keep_out:
            xs, ys = gridops.cell_centres(tw)
            gx, gy = np.meshgrid(xs, ys)
            from .mapedge import segment_distances

            d = segment_distances(gx.ravel(), gy.ravel(), np.array(self.keep_out))
            out &= d.reshape(tw.shape) > cfg.hazard_keep_out_m
        return out

    def blocked(self, grid: OccupancyGrid, points: FloatArray) -> bool:
        """Does any of the path's points (map frame) lie off the drivable cells now?"""
        res = grid.resolution_m
        lo = np.floor((points.min(axis=0) - 0.3) / res).astype(int)
        hi = np.floor((points.max(axis=0) + 0.3) / res).astype(int) + 1
        window = grid.window(int(lo[0]), int(lo[1]), int(hi[0] - lo[0]), int(hi[1] - lo[1]))
        tw = TrinaryWindow.of(grid, window)
        drivable = self.drivable(tw)
        cells = np.floor(points / res).astype(int)
        iy, ix = cells[:, 1] - tw.iy0, cells[:, 0] - tw.ix0
        return not bool(drivable[iy, ix].all())

    def _plan_in(
        self, tw: TrinaryWindow, start_xy: tuple[float, float], goal_xy: tuple[float, float]
    ) -> FloatArray | None:
        cfg = self.config
        res = tw.resolution_m
        drivable = self.drivable(tw)
        clearance = gridops.clearance_m(tw.values == OCCUPIED, res)
        sy, sx = gridops.to_cell(tw, start_xy)
        start = gridops.nearest_cell(drivable, sy, sx, max_cells=0.25 / res)
        gy, gx = gridops.to_cell(tw, goal_xy)
        goal = gridops.nearest_cell(drivable, gy, gx, max_cells=0.3 / res)
        if start is None or goal is None:
            return None
        graph = gridops.cost_graph(drivable, res, gridops.wall_cost(clearance, cfg.clearance_m))
        cells = graph.path(graph.node(*start), graph.node(*goal))
        if cells is None:
            return None
        pts = np.array([gridops.to_xy(tw, cy, cx) for cy, cx in cells])
        return np.vstack([np.asarray(start_xy)[None, :], pts])


def _resample(points: FloatArray, spacing_m: float) -> FloatArray:
    """Poses (n, 3) every ``spacing_m`` along a polyline, smoothed, yaw along the path."""
    seg = np.hypot(*np.diff(points, axis=0).T)
    keep = np.concatenate([[True], seg > 1e-9])
    points = points[keep]
    if points.shape[0] < 2:
        return np.zeros((0, 3))
    s = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(points, axis=0).T))])
    n = max(math.ceil(s[-1] / spacing_m), 1)
    t = np.linspace(0.0, s[-1], n + 1)
    x = np.interp(t, s, points[:, 0])
    y = np.interp(t, s, points[:, 1])
    k = 5  # +-0.1 m moving average (ends kept)
    if x.size > 2 * k + 1:
        kernel = np.ones(2 * k + 1) / (2 * k + 1)
        xs = np.convolve(np.pad(x, k, mode="edge"), kernel, mode="valid")
        ys = np.convolve(np.pad(y, k, mode="edge"), kernel, mode="valid")
        w = np.clip(np.minimum(np.arange(x.size), np.arange(x.size)[::-1]) / k, 0.0, 1.0)
        x, y = w * xs + (1 - w) * x, w * ys + (1 - w) * y
    # heading along the path over +-0.2 m (a pure-pursuit lookahead), not cell to cell
    ahead = np.minimum(np.arange(x.size) + 10, x.size - 1)
    behind = np.maximum(np.arange(x.size) - 10, 0)
    yaw = np.arctan2(y[ahead] - y[behind], x[ahead] - x[behind])
    return np.column_stack([x, y, yaw])


# ---------------------------------------------------------------------------- a run


def run_exploration(
    world: World,
    make_explorer: Callable[[], Explorer],
    *,
    name: str = "",
    config: HarnessConfig | None = None,
    spec: RobotSpec | None = None,
    geometry: WorldGeometry | None = None,
) -> RunResult:
    """Explore ``world`` with a fresh explorer until ``Complete``, a fall or the limits."""
    cfg = config or HarnessConfig()
    spec = spec or RobotSpec()
    geometry = geometry or WorldGeometry(world)
    robot = _Robot(world, geometry, spec)
    explorer = make_explorer()
    grid = OccupancyGrid(GridConfig(resolution_m=cfg.resolution_m))
    planner = _Planner(cfg)
    start_w = robot.start
    centreline = geometry.centreline_length_m()
    max_path = cfg.max_path_factor * centreline + 20.0

    pose = np.array([0.0, 0.0, 0.0])  # map frame
    trajectory = [pose[:2].copy()]
    known: set[tuple[str, int]] = set()
    path_m = 0.0
    falls = collisions = failures = hazards = turns_refused = 0
    decide_s: list[float] = []
    log: list[str] = []
    contact_at: list[tuple[float, ...]] = []
    outcome, reason = "timeout", "decision limit"
    started = time.perf_counter()

    def insert(pose_map: FloatArray) -> None:
        origin_w, ends_w, hit = robot.scan(robot.to_world(pose_map[None, :])[0], cfg.beam_stride)
        origin = world_to_map(origin_w[None, :], start_w)[0]
        ends = world_to_map(ends_w[hit], start_w)
        for _ in range(cfg.repeats):
            grid.insert_scan(origin, ends, np.ones(ends.shape[0], dtype=bool))

    insert(pose)
    in_contact = False
    for _ in range(cfg.max_decisions):
        t0 = time.perf_counter()
        decision = explorer.decide(
            grid, (float(pose[0]), float(pose[1]), float(pose[2])), path_m / 0.1
        )
        decide_s.append(time.perf_counter() - t0)
        log.append(f"({pose[0]:.2f},{pose[1]:.2f},{pose[2]:.2f}) -> {decision}")
        if isinstance(decision, Complete):
            outcome, reason = "complete", decision.reason
            break
        goal: Goal = decision
        arrived = False
        for _attempt in range(cfg.max_replans):
            points = planner.plan(grid, (float(pose[0]), float(pose[1])), goal.xy)
            if points is None:
                break
            poses = _resample(points, cfg.fine_m)
            here = math.dist(goal.xy, (float(pose[0]), float(pose[1]))) <= cfg.here_m
            if cfg.check_turns and here:
                poses = np.zeros((0, 3))  # already there (to a cell): turn on the spot only
            if poses.shape[0] == 0:
                poses = pose[None, :].copy()
            else:
                poses[0, 2] = poses[1, 2] if poses.shape[0] > 1 else pose[2]
            if goal.yaw_rad is not None:  # turn in place on arrival to look, if it fits
                if not cfg.check_turns or robot.can_turn(poses[-1], goal.yaw_rad):
                    poses = np.vstack([poses, [poses[-1, 0], poses[-1, 1], goal.yaw_rad]])
                else:
                    turns_refused += 1
            poses_w = robot.to_world(poses)
            found = robot.first_hazard(poses_w, known)
            stop = poses.shape[0] - 1 if found is None else found[0]
            fell = robot.falls(poses_w[: stop + 1])
            if fell.any():
                stop = int(np.nonzero(fell)[0][0])
            # drive, scanning every step_m of travel or turn_rad of turning; a path that
            # the new scans block is cut there and planned again (as the navigation does)
            travelled = np.concatenate(
                [[0.0], np.cumsum(np.hypot(*np.diff(poses[: stop + 1, :2], axis=0).T))]
            )
            last_s, last_yaw = 0.0, pose[2]
            blocked = False
            for k in range(stop + 1):
                turn = abs(math.remainder(poses[k, 2] - last_yaw, 2 * math.pi))
                if travelled[k] - last_s >= cfg.step_m or turn >= cfg.turn_rad or k == stop:
                    if turn >= cfg.turn_rad:  # a turn in place: scan on the way round too
                        delta = math.remainder(poses[k, 2] - last_yaw, 2 * math.pi)
                        for a in np.linspace(
                            last_yaw, last_yaw + delta, int(turn / cfg.turn_rad) + 2
                        )[1:-1]:
                            insert(np.array([poses[k, 0], poses[k, 1], a]))
                    insert(poses[k])
                    last_s, last_yaw = travelled[k], poses[k, 2]
                    ahead = poses[k + 1 : k + 1 + int(1.0 / cfg.fine_m), :2]
                    if k < stop and ahead.shape[0] and planner.blocked(grid, ahead):
                        stop, blocked = k, True
                        break
            touching = robot.contacts(poses_w[: stop + 1])
            rising = touching & ~np.concatenate([[in_contact], touching[:-1]])
            collisions += int(rising.sum())
            contact_at += [tuple(np.round(poses[k], 2)) for k in np.nonzero(rising)[0]]
            in_contact = bool(touching[-1]) if touching.size else in_contact
            path_m += float(travelled[stop])
            pose = poses[stop].copy()
            trajectory.append(pose[:2].copy())
            if blocked and not fell[: stop + 1].any():
                continue
            arrived = True
            break
        if not arrived:
            failures += 1
            explorer.report_failure(goal, "no path")
            continue
        if fell[: stop + 1].any():
            falls += 1
            outcome, reason = "fell", "a wheel over a hole"
            break
        if found is not None and found[0] == stop:
            _, kind, ident, (hx, hy) = found
            known.add((kind, ident))
            hazards += 1
            hm = world_to_map(np.array([[hx, hy]]), start_w)[0]
            planner.block(_hazard_segments(world, kind, ident, start_w))
            explorer.report_hazard(kind, float(hm[0]), float(hm[1]))
            explorer.report_dead_end(float(hm[0]), float(hm[1]), kind)
        if path_m > max_path:
            outcome, reason = "timeout", f"path over {max_path:.0f} m"
            break

    home = planner.plan(grid, (float(pose[0]), float(pose[1])), (0.0, 0.0))
    home_m = math.inf if home is None else float(np.hypot(*np.diff(home, axis=0).T).sum())
    floor = geometry.reachable_floor(spec.body.width_m)
    fraction = explored_fraction(grid, floor, start_w)
    summary = {**explorer.summary(), "turns_refused": turns_refused}
    ms = np.array(decide_s) * 1e3 if decide_s else np.zeros(1)
    return RunResult(
        world=name or world.name,
        explorer=str(summary.get("explorer", type(explorer).__name__)),
        outcome=outcome,
        reason=reason,
        explored_fraction=fraction,
        path_m=path_m,
        home_m=home_m,
        centreline_m=centreline,
        tree=is_tree(geometry),
        goals=int(summary.get("goals", 0)),
        dead_ends=int(summary.get("dead_ends", 0)),
        hazards=hazards,
        falls=falls,
        collisions=collisions,
        failures=failures,
        decide_ms_mean=float(ms.mean()),
        decide_ms_max=float(ms.max()),
        decide_ms_p95=float(np.percentile(ms, 95)),
        wall_s=time.perf_counter() - started,
        summary=summary,
        trajectory=np.array(trajectory),
        grid=grid,
        log=log,
        contact_at=contact_at,
    )


def _hazard_segments(
    world: World, kind: str, ident: int, start_w: tuple[float, float, float]
) -> FloatArray:
    """The hazard's outline as map-frame segments (rows x0, y0, x1, y1)."""
    if kind == "bar":
        b = world.bars[ident]
        pts = np.array([b.start, b.end])
    else:
        poly = world.holes[ident].polygon if kind == "hole" else world.bumps[ident].polygon
        pts = np.array([*poly, poly[0]])
    m = world_to_map(pts, start_w)
    return np.hstack([m[:-1], m[1:]])
