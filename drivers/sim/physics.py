"""The simulated robot in its duct: the one ground truth every twin reads.

``SimWorld`` holds the robot's true state (pose, wheel speeds and angles, arm, battery,
clock) and advances it with ``step(dt_s)``:

1. the wheels follow the motor command with a first-order lag;
2. each wheel slips on the metal floor (ground speed = wheel speed x (1 - slip));
3. differential-drive kinematics give the candidate pose;
4. the body rectangle at that pose is tested against walls, low bars and tall bumps: on
   contact the body stays where it was (the wheels still turn) and a contact event is
   counted once per contact episode;
5. a support point (drive wheel or caster) over a hole makes the robot fall.

The exact contact test (step 4) is skipped while the robot provably cannot have reached
anything since the last test: at each test we record the clearance (distance from the body
rectangle and the support points to the nearest obstacle or hole edge); no body point can
move further than ``|translation| + |rotation| x reach`` where reach is the farthest body
point from base_link, so while that bound stays below the clearance nothing can touch.

The sensor queries (``laser_ranges``, ``floor_range_m``, ...) are pure functions of the
state; the twins add noise, quantisation, pacing and faults.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import numpy.typing as npt
import shapely
from shapely.geometry import Polygon

from drivers.sim.config import SimConfig
from drivers.sim.draws import DrawPool
from drivers.sim.geometry import SegmentIndex, WorldGeometry, boundary_segments
from drivers.sim.raycast import cast_rays, point_segment_distances, segments_near
from drivers.sim.world import World
from drivers.spec import RobotSpec

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]

EVENT_KINDS = ("wall", "bar", "bump", "fall")
_OBSTACLE_KINDS = ("wall", "bar", "bump")  # index = obstacle kind code

#: Beyond this distance from the body nothing is looked up; it caps the clearance, so the
#: exact contact test runs at least every CLEARANCE_HORIZON_M of motion.
CLEARANCE_HORIZON_M = 0.3
#: A contact episode ends only once the body is this far from the obstacle again, so a
#: body pivoting against a wall (one wheel slipping) is one collision, not many.
CONTACT_RELEASE_M = 0.005
#: Obstacles and hole edges are looked up this far around the robot, then reused while the
#: robot stays well inside that square.
NEARBY_LOOKUP_M = 1.0
#: The arm's contact switches close when the tip comes this close to an obstacle.
BUMPER_REACH_M = 0.01
#: The ceiling sensor's beam sees a bar this close (horizontally) to the arm tip.
CEILING_BEAM_RADIUS_M = 0.015
ARM_LIMIT_RAD = math.pi / 2


class Pose2D(NamedTuple):
    x: float
    y: float
    yaw: float  # radians, counter-clockwise


@dataclass(frozen=True, slots=True)
class SimEvent:
    """Something that happened to the robot: a contact ("wall", "bar", "bump") or "fall"."""

    stamp_s: float
    kind: str
    x: float
    y: float
    detail: str = ""


def wrap_angle(angle_rad: float) -> float:
    """Angle folded into [-pi, pi)."""
    return (angle_rad + math.pi) % (2.0 * math.pi) - math.pi


def compose(pose: Pose2D, x_m: float, y_m: float) -> tuple[float, float]:
    """A point given in the body frame of ``pose``, in the frame ``pose`` lives in."""
    c, s = math.cos(pose.yaw), math.sin(pose.yaw)
    return pose.x + c * x_m - s * y_m, pose.y + s * x_m + c * y_m


def segments_to_body(segments: FloatArray, pose: Pose2D) -> FloatArray:
    """World-frame segments (K, 4) expressed in the body frame of ``pose``."""
    c, s = math.cos(pose.yaw), math.sin(pose.yaw)
    dx = segments[:, 0::2] - pose.x  # (K, 2): x0, x1
    dy = segments[:, 1::2] - pose.y
    out = np.empty_like(segments)
    out[:, 0::2] = c * dx + s * dy
    out[:, 1::2] = -s * dx + c * dy
    return out


def segments_cross_box(
    segments: FloatArray, xmin: float, xmax: float, ymin: float, ymax: float
) -> BoolArray:
    """Which segments (K, 4) touch the axis-aligned box (separating-axis test).

    A segment misses the box exactly when the box's x or y extent, or the segment's
    normal, separates them.
    """
    x0, y0, x1, y1 = segments[:, 0], segments[:, 1], segments[:, 2], segments[:, 3]
    overlap_x = (np.minimum(x0, x1) <= xmax) & (np.maximum(x0, x1) >= xmin)
    overlap_y = (np.minimum(y0, y1) <= ymax) & (np.maximum(y0, y1) >= ymin)
    normal_x, normal_y = y0 - y1, x1 - x0
    centre_x, centre_y = (xmin + xmax) / 2.0, (ymin + ymax) / 2.0
    half_x, half_y = (xmax - xmin) / 2.0, (ymax - ymin) / 2.0
    offset = np.abs(normal_x * (centre_x - x0) + normal_y * (centre_y - y0))
    straddles = offset <= half_x * np.abs(normal_x) + half_y * np.abs(normal_y)
    return np.asarray(overlap_x & overlap_y & straddles, dtype=bool)


def box_segment_distances(
    segments: FloatArray, xmin: float, xmax: float, ymin: float, ymax: float
) -> FloatArray:
    """Distance (K,) from the axis-aligned box to each segment; 0 where they touch.

    Two disjoint convex shapes are closest at a vertex of one of them: so the distance is
    the smaller of (segment end to box) and (box corner to segment).
    """
    ends_x = segments[:, 0::2]
    ends_y = segments[:, 1::2]
    out_x = np.maximum(np.maximum(xmin - ends_x, ends_x - xmax), 0.0)
    out_y = np.maximum(np.maximum(ymin - ends_y, ends_y - ymax), 0.0)
    end_to_box = np.hypot(out_x, out_y).min(axis=1)
    corners_x = np.array([xmin, xmax, xmax, xmin])
    corners_y = np.array([ymin, ymin, ymax, ymax])
    corner_to_segment = point_segment_distances(corners_x, corners_y, segments).min(axis=0)
    distance = np.minimum(end_to_box, corner_to_segment)
    distance[segments_cross_box(segments, xmin, xmax, ymin, ymax)] = 0.0
    return distance


class NearbyRows:
    """Rows of a ``SegmentIndex`` near a point, re-queried only after moving away.

    A query returns every segment whose bounding box meets the square of half-side
    ``lookup_m`` around where it was made; later requests for a smaller square that fits
    inside it are answered from that result (a superset of the exact answer).
    """

    def __init__(self, index: SegmentIndex, lookup_m: float) -> None:
        self.index = index
        self.lookup_m = lookup_m
        self._centre = (math.inf, math.inf)
        self._rows = np.zeros(0, dtype=np.intp)

    def near(self, x: float, y: float, radius_m: float) -> npt.NDArray[np.intp]:
        """Rows of every segment whose bounding box meets the square ``radius_m`` around."""
        cx, cy = self._centre
        if max(abs(x - cx), abs(y - cy)) + radius_m > self.lookup_m:
            half_m = max(self.lookup_m, radius_m)
            self._rows = self.index.query(x - half_m, y - half_m, x + half_m, y + half_m)
            self._centre = (x, y)
        return self._rows


#: A cached sensor answer is reused only while the point is this much inside the disc
#: where it provably holds (the distances are floats; the point tests are exact).
_CACHE_MARGIN_M = 1e-9


class _PointAnswer:
    """A sensor's answer at a point, reused while the point stays where it cannot change.

    The answer depends on the point only through which side of some edges it lies on
    (inside or outside polygons, strictly) and through distances to a few segments
    compared with a threshold: after an exact evaluation the clearance (the distance to
    the nearest edge, capped at ``horizon_m``, and the margin of each such comparison) is
    kept, and while the point stays within it the same answer is returned. The same
    value as evaluating again, for less: the tip moves a few millimetres per reading.
    """

    def __init__(self, edges: FloatArray, horizon_m: float = NEARBY_LOOKUP_M / 2) -> None:
        self.edges = np.ascontiguousarray(edges, dtype=np.float64).reshape(-1, 4)
        self.horizon_m = horizon_m
        self._nearby = (
            NearbyRows(SegmentIndex(self.edges), NEARBY_LOOKUP_M) if len(self.edges) else None
        )
        self._xy = (math.inf, math.inf)
        self._radius_m = -math.inf
        self.value: float | None = None

    def holds_at(self, x: float, y: float) -> bool:
        cx, cy = self._xy
        return math.hypot(x - cx, y - cy) < self._radius_m

    def store(self, x: float, y: float, value: float | None, margin_m: float = math.inf) -> None:
        """Keep ``value``, exact at ``(x, y)``; ``margin_m`` bounds it further."""
        clearance_m = min(self.horizon_m, margin_m)
        if self._nearby is not None:
            rows = self._nearby.near(x, y, self.horizon_m)
            if rows.size:
                distances = point_segment_distances(np.array([x]), np.array([y]), self.edges[rows])
                clearance_m = min(clearance_m, float(distances.min()))
        self._xy = (x, y)
        self._radius_m = clearance_m - _CACHE_MARGIN_M
        self.value = value


class _Obstacles:
    """What stops the body, as one segment array with a kind and a description per row."""

    def __init__(self, geometry: WorldGeometry, robot: RobotSpec) -> None:
        body = robot.body
        rows = [geometry.walls]
        kinds = [np.zeros(len(geometry.walls), dtype=np.intp)]
        details = ["wall"] * len(geometry.walls)
        low_bars = geometry.bar_bottoms_m < body.height_m
        rows.append(geometry.bars[low_bars])
        kinds.append(np.ones(int(low_bars.sum()), dtype=np.intp))
        details += [f"bar, bottom {b:.3f} m" for b in geometry.bar_bottoms_m[low_bars]]
        self.tall_bumps: list[Polygon] = []
        for polygon, height in geometry.bumps:
            if height <= body.climb_height_m:
                continue
            shapely.prepare(polygon)
            self.tall_bumps.append(polygon)
            edges = boundary_segments(polygon)
            rows.append(edges)
            kinds.append(np.full(len(edges), 2, dtype=np.intp))
            details += [f"bump, height {height:.3f} m"] * len(edges)
        self.segments: FloatArray = np.vstack(rows)
        self.kinds = np.concatenate(kinds)
        self.details = details
        self.index = SegmentIndex(self.segments)
        self.nearby = NearbyRows(self.index, NEARBY_LOOKUP_M)


class SimWorld:
    """Ground truth of the simulated robot; ``step`` advances it, queries read it."""

    def __init__(
        self,
        world: World,
        geometry: WorldGeometry,
        robot: RobotSpec,
        sim: SimConfig,
        rng: np.random.Generator,
    ) -> None:
        self.world = world
        self.geometry = geometry
        self.robot = robot
        self.sim = sim
        self._rng = rng
        self._draws = DrawPool(rng)

        start = world.start
        self.start_pose = Pose2D(start.x, start.y, start.yaw)
        self.pose = self.start_pose
        self.time_s = 0.0
        self.fallen = False
        self.wheel_command_m_s = (0.0, 0.0)
        self.wheel_speed_m_s = (0.0, 0.0)  # wheel surface speeds (what the encoders see)
        self.wheel_angle_rad = (0.0, 0.0)  # each wheel's own rotation since power-on
        self.arm_angle_rad = 0.0
        self.arm_target_rad = 0.0
        self.battery_energy_j = robot.battery.capacity_wh * 3600.0
        self.power_w = robot.battery.idle_w
        self.yaw_rate_rad_s = 0.0  # the body's true rate (0 while blocked)
        self.body_accel_m_s2 = (0.0, 0.0)  # body-frame acceleration of base_link
        self.counters: dict[str, int] = dict.fromkeys(EVENT_KINDS, 0)
        self._events: list[SimEvent] = []
        self._contact_kinds: frozenset[str] = frozenset()
        self._velocity_world_m_s = (0.0, 0.0)
        self._slip_burst_left_s = [0.0, 0.0]

        self._setup_body(robot)
        self._obstacles = _Obstacles(geometry, robot)
        self._bumper_nearby = NearbyRows(self._obstacles.index, NEARBY_LOOKUP_M)
        self._tip_checked_xy = (math.inf, math.inf)
        self._tip_clearance_m = 0.0
        self._hole_edges = boundary_segments(shapely.union_all(geometry.holes))
        self._nearby_holes = NearbyRows(SegmentIndex(self._hole_edges), NEARBY_LOOKUP_M)
        self._setup_arm_sensors(geometry, robot)
        self._laser_segments = geometry.laser_segments(robot.laser.height_m)
        self._laser_index = geometry.laser_index(robot.laser.height_m)
        laser = robot.laser
        steps = np.arange(laser.first_step, laser.last_step + 1, dtype=np.float64)
        self._beam_angles_rad: FloatArray = (steps - laser.front_step) * laser.angle_increment_rad

        # Clearance bookkeeping for skipping the exact contact test (see module docstring).
        self._moved_m = 0.0  # path length since the last exact test
        self._turned_rad = 0.0  # rotation since the last exact test
        self._clearance_m = self._inspect(self.pose)[1]

    def _setup_body(self, robot: RobotSpec) -> None:
        body = robot.body
        self._box = (-body.rear_m, body.front_m, -body.width_m / 2.0, body.width_m / 2.0)
        half_base = robot.drive.wheel_base_m / 2.0
        support = [(0.0, half_base), (0.0, -half_base), *body.casters_m]
        self._support_xy = np.array(support, dtype=np.float64)
        corners = np.array([(x, y) for x in self._box[:2] for y in self._box[2:]], dtype=np.float64)
        self._reach_m = float(np.hypot(*np.vstack([corners, self._support_xy]).T).max())

    def _setup_arm_sensors(self, geometry: WorldGeometry, robot: RobotSpec) -> None:
        """What the floor and ceiling sensors' answers change across (``_PointAnswer``)."""
        floor_height_m = robot.arm.floor_sensor_height_m
        self._low_bumps = [(poly, h) for poly, h in geometry.bumps if h < floor_height_m]
        floor_edges = [boundary_segments(poly) for poly, _ in self._low_bumps]
        if geometry.holes:
            floor_edges.append(boundary_segments(shapely.union_all(geometry.holes)))
        self._floor_answer = _PointAnswer(np.vstack([np.zeros((0, 4)), *floor_edges]))
        # ceiling: inside which ducts (and, with boxes, the interior), and which bars above
        ceiling_edges = [boundary_segments(poly) for poly in geometry.duct_polygons]
        if geometry.boxes:
            ceiling_edges.append(geometry.walls)
        self._ceiling_answer = _PointAnswer(np.vstack([np.zeros((0, 4)), *ceiling_edges]))
        sensor_m = robot.arm.ceiling_sensor_height_m
        self._bars_above = geometry.bar_bottoms_m > sensor_m

    # ------------------------------------------------------------------ commands

    def set_wheel_command(self, left_m_s: float, right_m_s: float) -> None:
        """Wheel surface speeds the motors are driven at (the motor twin calls this)."""
        self.wheel_command_m_s = (float(left_m_s), float(right_m_s))

    def set_arm_target(self, angle_rad: float) -> None:
        """Where the arm servo moves to, clamped to +-90 degrees."""
        self.arm_target_rad = min(max(float(angle_rad), -ARM_LIMIT_RAD), ARM_LIMIT_RAD)

    # ------------------------------------------------------------------ time

    @property
    def step_s(self) -> float:
        return 1.0 / self.sim.physics_hz

    def advance_to(self, t_s: float) -> None:
        """Step at ``sim.physics_hz`` until ``time_s`` reaches ``t_s``."""
        dt_s = self.step_s
        while self.time_s < t_s - 1e-9:
            self.step(dt_s)

    def step(self, dt_s: float) -> None:
        """Advance the world by ``dt_s`` seconds."""
        self._step_motors(dt_s)
        self._step_arm(dt_s)
        self._step_battery(dt_s)
        left_m_s, right_m_s = self._ground_speeds(dt_s)
        if self.fallen:
            self._set_body_motion(self.pose, 0.0, dt_s)
        else:
            self._move_body(left_m_s, right_m_s, dt_s)
        self.time_s += dt_s

    def _step_motors(self, dt_s: float) -> None:
        tau_s = self.sim.motor_time_constant_s
        gain = 1.0 if tau_s <= 0.0 else 1.0 - math.exp(-dt_s / tau_s)
        radius_m = self.robot.drive.wheel_radius_m
        left, right = self.wheel_speed_m_s
        command_left, command_right = self.wheel_command_m_s
        angle_left, angle_right = self.wheel_angle_rad
        left = left + gain * (command_left - left)
        right = right + gain * (command_right - right)
        self.wheel_speed_m_s = (left, right)
        # the speed the body uses turns the wheel
        self.wheel_angle_rad = (
            angle_left + left / radius_m * dt_s,
            angle_right + right / radius_m * dt_s,
        )

    def _step_arm(self, dt_s: float) -> None:
        max_move = self.robot.arm.servo_rate_rad_s * dt_s
        error = self.arm_target_rad - self.arm_angle_rad
        self.arm_angle_rad += min(max(error, -max_move), max_move)

    def _step_battery(self, dt_s: float) -> None:
        battery = self.robot.battery
        left, right = self.wheel_speed_m_s
        self.power_w = battery.idle_w + battery.motor_w_per_m_s * (abs(left) + abs(right))
        self.battery_energy_j = max(0.0, self.battery_energy_j - self.power_w * dt_s)

    def _ground_speeds(self, dt_s: float) -> tuple[float, float]:
        """Wheel speeds after slip, drawn independently per wheel."""
        slip = self.sim.slip
        ratios = [slip.mean, slip.mean]
        draws = self._draws
        if slip.std > 0.0:
            ratios = [draws.normal(slip.mean, slip.std), draws.normal(slip.mean, slip.std)]
        if slip.burst_prob_per_s > 0.0:
            start_prob = -math.expm1(-slip.burst_prob_per_s * dt_s)
            starts = (draws.uniform() < start_prob, draws.uniform() < start_prob)
            for wheel in (0, 1):
                if self._slip_burst_left_s[wheel] <= 0.0 and starts[wheel]:
                    self._slip_burst_left_s[wheel] = slip.burst_s
                if self._slip_burst_left_s[wheel] > 0.0:
                    ratios[wheel] = slip.burst_slip
                    self._slip_burst_left_s[wheel] -= dt_s
        left, right = self.wheel_speed_m_s
        return (
            left * (1.0 - min(max(ratios[0], 0.0), 1.0)),
            right * (1.0 - min(max(ratios[1], 0.0), 1.0)),
        )

    def _move_body(self, left_m_s: float, right_m_s: float, dt_s: float) -> None:
        speed_m_s = 0.5 * (left_m_s + right_m_s)
        turn_rad = (right_m_s - left_m_s) / self.robot.drive.wheel_base_m * dt_s
        heading = self.pose.yaw + 0.5 * turn_rad
        distance_m = speed_m_s * dt_s
        candidate = Pose2D(
            self.pose.x + distance_m * math.cos(heading),
            self.pose.y + distance_m * math.sin(heading),
            wrap_angle(self.pose.yaw + turn_rad),
        )
        self._moved_m += abs(distance_m)
        self._turned_rad += abs(turn_rad)
        if self._moved_m + self._turned_rad * self._reach_m < self._clearance_m:
            self._contact_kinds = frozenset()
            self._set_body_motion(candidate, turn_rad, dt_s)
            return

        contacts, clearance_m = self._inspect(candidate)
        self._moved_m = self._turned_rad = 0.0
        if contacts:
            self._clearance_m = 0.0
            for kind, detail in contacts.items():
                if kind not in self._contact_kinds:
                    self._record(kind, detail)
            self._contact_kinds = frozenset(contacts)
            self._set_body_motion(self.pose, 0.0, dt_s)
            return
        if clearance_m > CONTACT_RELEASE_M:
            self._contact_kinds = frozenset()  # clear of it: the next touch is a new episode
        self._clearance_m = clearance_m
        self._set_body_motion(candidate, turn_rad, dt_s)
        if self.geometry.holes and self._over_hole(candidate):
            self.fallen = True
            self._record("fall", "support point over a hole")

    def _set_body_motion(self, pose: Pose2D, turn_rad: float, dt_s: float) -> None:
        """Accept the new pose; derive the rates the IMU measures."""
        vx = (pose.x - self.pose.x) / dt_s
        vy = (pose.y - self.pose.y) / dt_s
        ax = (vx - self._velocity_world_m_s[0]) / dt_s
        ay = (vy - self._velocity_world_m_s[1]) / dt_s
        c, s = math.cos(pose.yaw), math.sin(pose.yaw)
        self.body_accel_m_s2 = (c * ax + s * ay, -s * ax + c * ay)
        self._velocity_world_m_s = (vx, vy)
        self.yaw_rate_rad_s = turn_rad / dt_s
        self.pose = pose

    def _record(self, kind: str, detail: str) -> None:
        self.counters[kind] += 1
        self._events.append(SimEvent(self.time_s, kind, self.pose.x, self.pose.y, detail))

    # ------------------------------------------------------------------ contact and holes

    def _inspect(self, pose: Pose2D) -> tuple[dict[str, str], float]:
        """Obstacles the body touches at ``pose`` (kind -> detail) and its clearance."""
        radius_m = self._reach_m + CLEARANCE_HORIZON_M
        clearance_m = CLEARANCE_HORIZON_M
        contacts: dict[str, str] = {}
        obstacles = self._obstacles
        rows = obstacles.nearby.near(pose.x, pose.y, radius_m)
        if rows.size:
            distances = box_segment_distances(
                segments_to_body(obstacles.segments[rows], pose), *self._box
            )
            for row in rows[distances <= 0.0]:
                kind = _OBSTACLE_KINDS[obstacles.kinds[row]]
                contacts.setdefault(kind, obstacles.details[row])
            clearance_m = min(clearance_m, float(distances.min()))
        if self._hole_edges.size:
            near = self._hole_edges[self._nearby_holes.near(pose.x, pose.y, radius_m)]
            if near.size:
                xs, ys = self._support_points(pose)
                distances = point_segment_distances(xs, ys, near)
                clearance_m = min(clearance_m, float(distances.min()))
        return contacts, clearance_m

    def _support_points(self, pose: Pose2D) -> tuple[FloatArray, FloatArray]:
        c, s = math.cos(pose.yaw), math.sin(pose.yaw)
        bx, by = self._support_xy[:, 0], self._support_xy[:, 1]
        return pose.x + c * bx - s * by, pose.y + s * bx + c * by

    def _over_hole(self, pose: Pose2D) -> bool:
        return bool(self.geometry.is_hole(*self._support_points(pose)).any())

    @property
    def in_contact(self) -> bool:
        """Whether the body was blocked by an obstacle in the last step."""
        return bool(self._contact_kinds)

    # ------------------------------------------------------------------ truth

    def drain_events(self) -> list[SimEvent]:
        """Events since the previous call, oldest first."""
        events, self._events = self._events, []
        return events

    def ground_truth(self) -> Pose2D:
        """Pose of base_link in the world frame."""
        return self.pose

    def place_in_map(self, x_m: float, y_m: float, yaw_rad: float) -> None:
        """Put the robot, at rest, at a pose in the map frame (relative to the world's
        start pose, which stays the map's origin): a simulated restart carries on where
        the run that died left the robot."""
        if not all(math.isfinite(v) for v in (x_m, y_m, yaw_rad)):
            raise ValueError(f"cannot place the robot at ({x_m}, {y_m}, {yaw_rad})")
        start = self.start_pose
        c, s = math.cos(start.yaw), math.sin(start.yaw)
        self.pose = Pose2D(
            start.x + c * x_m - s * y_m,
            start.y + s * x_m + c * y_m,
            wrap_angle(start.yaw + yaw_rad),
        )
        self.wheel_command_m_s = self.wheel_speed_m_s = (0.0, 0.0)
        self._velocity_world_m_s = (0.0, 0.0)
        self._moved_m = self._turned_rad = 0.0
        self._clearance_m = self._inspect(self.pose)[1]

    def pose_in_map(self) -> Pose2D:
        """Pose relative to the start pose (the map frame: x forward, y left at start)."""
        start = self.start_pose
        c, s = math.cos(start.yaw), math.sin(start.yaw)
        dx, dy = self.pose.x - start.x, self.pose.y - start.y
        return Pose2D(c * dx + s * dy, -s * dx + c * dy, wrap_angle(self.pose.yaw - start.yaw))

    @property
    def state_of_charge(self) -> float:
        """Remaining battery energy, 0..1."""
        return self.battery_energy_j / (self.robot.battery.capacity_wh * 3600.0)

    # ------------------------------------------------------------------ sensor queries

    @property
    def beam_angles_rad(self) -> FloatArray:
        """Beam angles in the laser frame, first_step .. last_step."""
        return self._beam_angles_rad

    def laser_pose(self) -> Pose2D:
        laser = self.robot.laser
        x, y = compose(self.pose, laser.x_m, laser.y_m)
        return Pose2D(x, y, self.pose.yaw + laser.yaw_rad)

    def laser_ranges(self, angles_rad: FloatArray | None = None) -> FloatArray:
        """True ranges (inf: nothing within range_max) along the laser's beams.

        ``angles_rad`` (laser frame) defaults to every beam of the scanner.
        """
        laser = self.robot.laser
        origin = self.laser_pose()
        beams = self._beam_angles_rad if angles_rad is None else angles_rad
        segments = segments_near(
            self._laser_segments, self._laser_index, (origin.x, origin.y), laser.range_max_m
        )
        return cast_rays((origin.x, origin.y), origin.yaw + beams, segments, laser.range_max_m)

    def range_ahead_m(self) -> float:
        """True laser range straight ahead (inf when nothing within range)."""
        return float(self.laser_ranges(np.zeros(1))[0])

    def arm_tip_xy(self) -> tuple[float, float]:
        """World position of the arm tip (pivot at the front edge, centre line)."""
        arm = self.robot.arm
        return compose(
            self.pose,
            self.robot.body.front_m + arm.length_m * math.cos(self.arm_angle_rad),
            arm.length_m * math.sin(self.arm_angle_rad),
        )

    def floor_range_m(self) -> float | None:
        """Floor sensor to the floor (or a low bump) below the tip; None over a hole.

        The answer changes only across a hole's or a low bump's edge: it is kept while
        the tip stays nearer to where it was worked out than to any such edge."""
        x, y = self.arm_tip_xy()
        answer = self._floor_answer
        if answer.holds_at(x, y):
            return answer.value
        value = self._floor_range_at(x, y)
        answer.store(x, y, value)
        return value

    def _floor_range_at(self, x: float, y: float) -> float | None:
        if self.geometry.is_hole(x, y):
            return None
        height_m = self.robot.arm.floor_sensor_height_m
        under_m = [h for poly, h in self._low_bumps if shapely.contains_xy(poly, x, y)]
        return height_m - max(under_m, default=0.0)

    def ceiling_range_m(self) -> float | None:
        """Ceiling sensor up to the ceiling, or to a bar above the tip; None outside.

        The answer changes only across a duct's edge (a box's, with boxes) or where a
        bar above comes within the beam's radius: it is kept while the tip stays nearer
        to where it was worked out than to any of those."""
        x, y = self.arm_tip_xy()
        answer = self._ceiling_answer
        if answer.holds_at(x, y):
            return answer.value
        value, margin_m = self._ceiling_range_at(x, y)
        answer.store(x, y, value, margin_m)
        return value

    def _ceiling_range_at(self, x: float, y: float) -> tuple[float | None, float]:
        """The ceiling range at a tip position, and how far the nearest bar above is from
        entering or leaving the beam (inf without bars)."""
        sensor_m = self.robot.arm.ceiling_sensor_height_m
        geometry = self.geometry
        margin_m = math.inf
        near = None
        if len(geometry.bars):
            near = point_segment_distances(np.array([x]), np.array([y]), geometry.bars)[0]
            if self._bars_above.any():
                margin_m = float(np.abs(near[self._bars_above] - CEILING_BEAM_RADIUS_M).min())
        ceiling_m = float(geometry.ceiling_height_at(x, y))
        if math.isnan(ceiling_m):
            return None, margin_m
        if near is not None:
            above = (near <= CEILING_BEAM_RADIUS_M) & self._bars_above
            if above.any():
                ceiling_m = min(ceiling_m, float(geometry.bar_bottoms_m[above].min()))
        return ceiling_m - sensor_m, margin_m

    def bumper_pressed(self) -> bool:
        """Whether the arm's contact switches close: tip at an obstacle, or body blocked.

        Every obstacle the tip can touch is bounded by a segment of ``_obstacles`` (walls,
        box and bump edges, low bars), so after an exact check the tip cannot reach one
        before it has moved the measured clearance: until then the check is skipped.
        """
        if self._contact_kinds:
            return True
        x, y = self.arm_tip_xy()
        cx, cy = self._tip_checked_xy
        if math.hypot(x - cx, y - cy) < self._tip_clearance_m - BUMPER_REACH_M:
            return False
        self._tip_checked_xy = (x, y)
        self._tip_clearance_m = 0.0
        if not self.geometry.in_interior(x, y):
            return True
        if any(shapely.contains_xy(polygon, x, y) for polygon in self._obstacles.tall_bumps):
            return True
        rows = self._bumper_nearby.near(x, y, BUMPER_REACH_M)
        if not rows.size:
            self._tip_clearance_m = NEARBY_LOOKUP_M / 2  # nothing within the looked-up square
            return False
        near = self._obstacles.segments[rows]
        clearance_m = float(point_segment_distances(np.array([x]), np.array([y]), near).min())
        self._tip_clearance_m = min(clearance_m, NEARBY_LOOKUP_M / 2)
        return clearance_m <= BUMPER_REACH_M
