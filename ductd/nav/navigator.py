"""The Navigator: one pure state machine over the costmaps, planner, follower and recoveries.

It reads no clock and talks to no bus: the task shell passes the time, the pose, the laser
end points, the arm readings and the SLAM grid in, and publishes what ``step`` returns.

Statuses: ``idle`` (no goal), ``planning`` (a goal, no path yet), ``following``,
``recovering``, ``succeeded``, ``failed`` (with the reason). ``succeeded`` and ``failed``
stay until the next goal or ``cancel``.

Inputs, any time:

- ``update_map(source, now_s)``: the SLAM ``OccupancyGrid`` (read cheaply: a window of
  ``global_update_window_m`` around the robot at most every ``global_update_period_s``,
  the whole grid every ``global_full_refresh_s`` or when ``full=True``, e.g. after a loop
  closure), or a ``MapPatch`` (pasted as is), or a ``Costmap`` (taken as the static layer).
- ``add_scan(now_s, points_xy, robot_xy)``: one scan's end points in the map frame;
  ``scan_due(now_s)`` says whether the local costmap wants one yet (it updates at
  ``local_update_period_s``: the caller skips the scans in between, and the work of
  turning them into points).
- ``report_arm(now_s, tip_xy, floor_range_m, bumper_pressed, ceiling_range_m)``: the arm
  sensors at the arm tip. No floor under the tip marks a hole; a floor closer than the
  climb height a bump; a ceiling lower than the body a bar; a closed bumper away from any
  laser-seen wall a contact. Hazards persist (``hazards``) and make the robot stop and
  replan at the next step.
- ``set_goal(x, y, yaw=None)``: accepted, or refused with the reason and nothing changed
  (non-finite numbers, no map, outside the map, in unknown space farther than
  ``unknown_goal_snap_m`` from a free cell, inside a wall or hazard or too close to one).
  A goal at the edge of the known map is moved to the nearest free cell. With
  ``hold=True``, an accepted goal that a later map refresh puts too close to a wall or
  hazard is held where the local costmap's exact clearance says the body fits
  (``GOAL_HELD``): the plan ends at the free cell nearest it, and that clearance judges
  the last few centimetres.
- ``cancel()``; ``start_dead_end_recovery(now_s)`` (retract, back up, turn around).

Where a turn the path needs does not fit (narrow ducts), the navigator looks for a
*turning spot* within 0.45 m on driven floor where the swept circle fits (a junction, a
wider duct), drives there in a straight line and plans on from it. Backing up is allowed
only over driven floor (``driven``: the footprint's cells and the arm's floor readings).
A hole at the arm tip is marked across the duct, wall to wall, when ``hole_spans_duct``
(the seed paper: most trapdoors span the duct, the section becomes a dead end), and so
are a bump, a low bar and a bumper contact when ``contact_spans_duct``.

``step(now_s, pose, velocity, local_points_xy=None, map_update=None)`` then: replans at
``replan_period_s``, when the path ahead is blocked in the global costmap with the local
obstacles merged in, when the robot is off the path, after a new hazard, and when the
follower reports it is blocked; centres the path ahead on each new scan; follows it; and
starts the recovery sequence when the progress checker says stuck. The arm is asked to
retract before and during every turn in place (the turn waits ``arm_retract_s`` for it),
and to sweep otherwise (forward driving waits ``arm_sweep_s`` after a retraction).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np
import numpy.typing as npt
from scipy.spatial import cKDTree

from ..slam.se2 import transform_points
from .config import NavConfig
from .controller import Command, PathFollower, footprint_clearance, wrap
from .costmap import (
    COST_INSCRIBED,
    COST_LETHAL,
    COST_UNKNOWN,
    GRID_FREE,
    GRID_OCCUPIED,
    GRID_UNKNOWN,
    Costmap,
    DrivenFloor,
    GlobalCostmap,
    Hazard,
    HazardLayer,
    LocalCostmap,
    MapPatch,
    footprint_lattice,
    nearest_traversable,
    overlay_local,
    place_lattice,
    squeezed,
)
from .planner import (
    GOAL_TOO_CLOSE,
    NOT_CONNECTED,
    GridPlanner,
    PlanResult,
    centre_path,
    goal_problem,
    path_blocked,
    resample_path,
)
from .recovery import DONE, FAILED, RUNNING, DeadEndRecovery, ProgressChecker, RecoverySequence

FloatArray = npt.NDArray[np.float64]
Pose = tuple[float, float, float]

#: ``reason`` while the path runs through cells the map cannot rule out (``squeeze``).
SQUEEZED = (
    "the map holds no path: planned through cells less than half a cell too close to a "
    "wall, where the laser decides"
)

#: ``reason`` while a goal is held after a map refresh put it too close to a wall or hazard.
GOAL_HELD = (
    "the map now puts the goal too close to a wall or hazard: planned to the nearest free "
    "cell, and the local costmap's exact clearance judges the rest of the way"
)
#: A goal accepted earlier and since put too close to a wall or hazard by a map refresh is
#: kept when a traversable cell lies within this many cells of it: a wall cell can stand up
#: to a cell in front of the true wall (the neighbours and diagonal neighbours of the goal's).
GOAL_HOLD_CELLS = 1.5

STATUSES = ("idle", "planning", "following", "recovering", "succeeded", "failed")
ARM_SWEEP = "sweep"
ARM_RETRACT = "retract"

_EMPTY = np.zeros((0, 2))
_EMPTY.flags.writeable = False

#: A hole is marked across the duct at most this far either side of the tip, up to where
#: the laser sees a wall (within this distance of a laser point).
HOLE_SPAN_M = 0.7
#: A bumper contact spans the duct only when met driving on at most this turn rate.
CONTACT_SPAN_MAX_TURN_RAD_S = 0.15
HOLE_WALL_M = 0.02
#: A turning spot is looked for this far around the robot, with this much clearance to
#: spare beyond what a turn needs; its detour is kept at least this long before replanning.
TURN_SPOT_RADIUS_M = 0.45
TURN_SPOT_EXTRA_M = 0.004
TURN_SPOT_SPARE_M = 0.02
TURN_SPOT_HOLD_S = 20.0
#: Length of path checked for driven floor before backing up along it.
REVERSE_CHECK_M = 0.25
#: After the arm touched a wall, the follower turns to face the path this long.
WALL_CONTACT_TURN_S = 2.0
#: A wall cell of the map with no local laser point this near is one the local costmap
#: forgot (``_forgotten_wall_clearance``); farther than a cell and the map's and the laser
#: points' offsets (a few centimetres), so a wall both hold is never counted twice.
FORGOTTEN_WALL_M = 0.15
#: A map cell whose centre is within this many cells of a hazard disc is the disc's (half
#: the cell's diagonal: every cell the disc reaches into), not a wall.
HAZARD_CELL_REACH = math.sqrt(0.5)
#: After a "blocked" from the follower, replan at most this often.
BLOCKED_REPLAN_S = 1.0
#: A scan this much early for the local costmap's update period still counts (a third of
#: the URG's 10 Hz scan period).
LOCAL_UPDATE_SLACK_S = 0.03


@dataclass(frozen=True)
class GoalReply:
    """What ``set_goal`` says: accepted (maybe moved) or refused, and why."""

    accepted: bool
    reason: str
    goal: tuple[float, float, float | None] | None = None


@dataclass(frozen=True)
class NavOutput:
    """One step's result: the velocity command and everything a task publishes."""

    v_m_s: float
    w_rad_s: float
    arm: str  # "sweep" | "retract"
    status: str  # one of STATUSES
    reason: str
    path_xy: FloatArray = field(default_factory=lambda: _EMPTY)
    distance_remaining_m: float = 0.0
    goal: tuple[float, float, float | None] | None = None
    mode: str = "idle"  # the follower's mode (follow, reverse, rotate, align, blocked, ...)
    replanned: bool = False
    recoveries: int = 0


class Navigator:
    """See the module docstring."""

    def __init__(self, config: NavConfig | None = None, hazards: HazardLayer | None = None) -> None:
        self.config = config or NavConfig()
        cfg = self.config
        self.hazards = hazards or HazardLayer(cfg.hazard_merge_m)
        self.global_map = GlobalCostmap(cfg, self.hazards)
        self.local = LocalCostmap(cfg, self.hazards)
        self.planner = GridPlanner(cfg)
        self._squeeze_planner = GridPlanner(cfg)  # its own graph cache (``squeezed`` maps)
        self._squeeze = False  # the current goal's (``set_goal``)
        self._hold = False  # the current goal's (``set_goal``)
        self._goal_held = False  # the path's last point is the goal beyond the plan's end
        self.follower = PathFollower(cfg)
        self.driven = DrivenFloor(cfg.resolution_m)
        self.footprint_floor = DrivenFloor(cfg.resolution_m)  # the body's cells only
        self.progress = ProgressChecker(cfg.progress_distance_m, cfg.progress_timeout_s)
        self.recovery = RecoverySequence(cfg)
        self.status = "idle"
        self.reason = ""
        self.goal: tuple[float, float, float | None] | None = None
        self.plan: PlanResult | None = None
        self.path = _EMPTY
        self.plan_count = 0
        self.plan_costmap: Costmap | None = None  # what the last plan searched
        self._pose: Pose | None = None
        self._next_replan_s = -math.inf
        self._last_blocked_replan_s = -math.inf
        self._wall_contact_s = -math.inf  # the last bumper contact a wall explained
        self._hazard_revision = self.hazards.revision
        self._new_scan = False
        self._local_scan_s = -math.inf  # when the local costmap last took a scan
        # the map's walls the local costmap forgot, per (global, local) costmap revision
        self._forgotten: tuple[tuple[int, int], cKDTree | None] | None = None
        self._arm = ARM_SWEEP
        self._arm_since_s = -math.inf
        self._map_read_s = -math.inf
        self._map_full_s = -math.inf
        self._dead_end: DeadEndRecovery | None = None
        self._last_now_s = -math.inf
        # the body's footprint points (base_link), placed at the pose every step: all of
        # it for the driven floor, half a cell in from the edges for the floor stood on
        step = 0.5 * cfg.resolution_m
        front, rear, half = cfg.footprint_front_m, cfg.footprint_rear_m, cfg.footprint_half_width_m
        self._body_lattice = footprint_lattice(front, rear, half, step)
        self._floor_lattice = footprint_lattice(front - step, rear - step, half - step, step)

    # ------------------------------------------------------------------ inputs

    def update_map(
        self,
        source: object,
        now_s: float,
        *,
        full: bool = False,
        robot_xy: tuple[float, float] | None = None,
    ) -> bool:
        """Take map news (see the module docstring); returns whether anything was read."""
        from ..slam.grid import OccupancyGrid

        if isinstance(source, MapPatch):
            self.global_map.paste(source)
            return True
        if isinstance(source, Costmap):
            self.global_map.replace(patch_from_costmap(source))
            return True
        if not isinstance(source, OccupancyGrid):
            raise TypeError(
                "map update must be an OccupancyGrid, a MapPatch or a Costmap, got "
                f"{type(source).__name__}"
            )
        cfg = self.config
        centre = robot_xy if robot_xy is not None else (self._pose[:2] if self._pose else None)
        if (
            full
            or centre is None
            or not self.global_map.has_map
            or now_s - self._map_full_s >= cfg.global_full_refresh_s
        ):
            self.global_map.replace(MapPatch.from_grid(source))
            self._map_full_s = self._map_read_s = now_s
            return True
        if now_s - self._map_read_s < cfg.global_update_period_s:
            return False
        window = source.window_around(
            np.asarray(centre, dtype=np.float64), cfg.global_update_window_m / 2.0
        )
        self.global_map.paste(MapPatch.from_grid(source, window))
        self._map_read_s = now_s
        return True

    def scan_due(self, now_s: float) -> bool:
        """Whether the local costmap takes a new scan at ``now_s``: ``local_update_period_s``
        after the last one, less ``LOCAL_UPDATE_SLACK_S`` (a scan a little early under
        timing jitter still counts, or a 5 Hz update would slip to every third scan)."""
        period_s = self.config.local_update_period_s
        return now_s - self._local_scan_s >= period_s - LOCAL_UPDATE_SLACK_S

    def add_scan(
        self,
        now_s: float,
        points_xy: npt.ArrayLike,
        robot_xy: npt.ArrayLike,
        laser_xy: npt.ArrayLike | None = None,
    ) -> None:
        """One scan's end points (map frame, e.g. from ``scan_end_points``); the local
        costmap is rebuilt around the robot. With the scanner's position ``laser_xy``
        the scan also clears older points it sees through."""
        centre = np.asarray(robot_xy, dtype=np.float64).reshape(-1)[:2]
        if not np.isfinite(centre).all():
            return
        self.local.add_points(now_s, points_xy, centre, laser_xy)
        self.local.build(centre)
        self._new_scan = True
        self._local_scan_s = now_s

    def move_map_frame(self, correction: tuple[float, float, float]) -> None:
        """A loop closure moved the map, and the robot's pose with it, by ``correction``
        (new map frame from old): the local laser points move with it (else the walls
        behind the robot would stand where the old frame put them, and a turn checked
        against them could hit the real ones), and the path is planned again."""
        self.local.move_frame(correction)
        if self._pose is not None:
            self.local.build(transform_points(correction, self._pose[:2])[0])
        self._next_replan_s = -math.inf

    def mark_hazard(
        self, now_s: float, kind: str, xy: tuple[float, float], radius_m: float | None = None
    ) -> Hazard | None:
        """Mark a hazard (default radius by kind); the robot stops and replans next step."""
        cfg = self.config
        if radius_m is None:
            radius_m = cfg.hole_radius_m if kind == "hole" else cfg.contact_radius_m
        return self.hazards.mark(kind, xy, radius_m, now_s)

    def report_arm(
        self,
        now_s: float,
        tip_xy: tuple[float, float],
        *,
        floor_range_m: float | None,
        bumper_pressed: bool,
        ceiling_range_m: float | None = None,
        floor_sensor_height_m: float = 0.03,
        ceiling_sensor_height_m: float = 0.05,
    ) -> list[Hazard]:
        """Turn the arm-tip readings into hazards (see the module docstring)."""
        cfg = self.config
        if not all(math.isfinite(v) for v in tip_xy):
            return []
        found: list[Hazard | None] = []
        if (
            floor_range_m is not None
            and floor_sensor_height_m - floor_range_m <= cfg.climb_height_m
        ):
            self.driven.add_points(np.array(tip_xy))  # floor the arm has seen
        if floor_range_m is None:
            for xy in self._across_duct(tip_xy) if cfg.hole_spans_duct else [tip_xy]:
                found.append(self.mark_hazard(now_s, "hole", xy))
        elif floor_sensor_height_m - floor_range_m > cfg.climb_height_m:
            found += self._mark_obstacle(now_s, "bump", tip_xy)
        if (
            ceiling_range_m is not None
            and ceiling_sensor_height_m + ceiling_range_m < cfg.body_height_m + cfg.bar_margin_m
        ):
            found += self._mark_obstacle(now_s, "bar", tip_xy)
        if bumper_pressed:
            if self.contact_is_wall(tip_xy) or self.contact_is_body_at_wall():
                self._wall_contact_s = now_s
            else:
                found += self._mark_obstacle(now_s, "contact", tip_xy)
        return [h for h in found if h is not None]

    def _mark_obstacle(
        self, now_s: float, kind: str, tip_xy: tuple[float, float]
    ) -> list[Hazard | None]:
        """A bump, bar or contact at the tip: across the duct when ``contact_spans_duct``.

        The floor and ceiling sensors name what they found; a bumper contact is only
        known to be something ahead when the robot was driving straight on into it (in a
        turn or a manoeuvre at a tight corner the arm also touches walls the laser points
        do not quite explain): otherwise it stays a disc at the tip. So does anything on
        a line across the duct that the robot's body has crossed before."""
        span = self.config.contact_spans_duct and (kind != "contact" or self._driving_on())
        spots = self._across_duct(tip_xy) if span else [tip_xy]
        if len(spots) > 1 and self.footprint_floor.contains(np.array(spots)).any():
            # the robot's body has crossed that line before (coming back through a duct
            # it drove): whatever is there does not span the duct
            spots = [tip_xy]
        return [self.mark_hazard(now_s, kind, xy) for xy in spots]

    def _across_duct(self, tip_xy: tuple[float, float]) -> list[tuple[float, float]]:
        """Points every hole radius on the line through the tip across the robot's heading,
        out to the laser-seen walls on both sides (at most ``HOLE_SPAN_M`` each way)."""
        if self._pose is None or self.local.costmap is None:
            return [tip_xy]
        step = max(self.config.hole_radius_m, 0.02)
        across = np.array([-math.sin(self._pose[2]), math.cos(self._pose[2])])
        offsets = np.arange(step, HOLE_SPAN_M + 1e-9, step)
        tip = np.asarray(tip_xy, dtype=np.float64)
        keep = [tip]
        for side in (1.0, -1.0):
            line = tip + side * offsets[:, None] * across
            wall = self.local.costmap.clearance_exact(line) <= HOLE_WALL_M
            stop = int(np.argmax(wall)) if wall.any() else len(line)
            keep.extend(line[:stop])
        return [(float(x), float(y)) for x, y in keep]

    def _driving_on(self) -> bool:
        """Whether the last command drove straight on (forward, at most
        ``CONTACT_SPAN_MAX_TURN_RAD_S`` of turn): a contact then is something ahead."""
        v, w = self.follower.last_command
        return v > 0.0 and abs(w) <= CONTACT_SPAN_MAX_TURN_RAD_S

    def contact_is_body_at_wall(self) -> bool:
        """Whether a bumper contact met while turning or backing (not driving straight on)
        is the body against a wall the laser sees: the footprint at the pose is within
        ``wall_contact_explain_m`` of a laser point. A turn in a tight duct sweeps the
        body within millimetres of the walls, some of them behind the scanner; a disc
        marked at the tip then (wherever the arm points) can close the duct the robot
        came by, the way home."""
        costmap = self.local.costmap
        if self._pose is None or costmap is None or self._driving_on():
            return False
        pose = np.array([self._pose], dtype=np.float64)
        clearance = float(footprint_clearance(costmap, pose, self.follower.perimeter)[0])
        return clearance <= self.config.wall_contact_explain_m

    def contact_is_wall(self, tip_xy: tuple[float, float]) -> bool:
        """Whether a bumper contact at the tip is a wall the laser sees: a recent laser
        point within ``wall_contact_explain_m``, or a wall of the global map (the tip is on
        or beyond an occupied cell, or that close to one)."""
        cfg = self.config
        tip = np.array(tip_xy, dtype=np.float64)
        if float(self.local.nearest_point_m(tip)[0]) <= cfg.wall_contact_explain_m:
            return True
        gmap = self.global_map.costmap()
        if gmap is None or not gmap.contains_xy(tip)[0]:
            return False
        if int(gmap.cost_at(tip)[0]) in (COST_LETHAL, COST_UNKNOWN):
            return True
        wall = float(gmap.clearance_at(tip, "wall")[0])
        return wall <= cfg.wall_contact_explain_m + gmap.resolution_m / 2.0

    # ------------------------------------------------------------------ goals

    def set_goal(
        self,
        x: float,
        y: float,
        yaw: float | None = None,
        *,
        heading_required: bool = True,
        squeeze: bool = False,
        hold: bool = False,
    ) -> GoalReply:
        """Accept a goal (map frame) or refuse it with the reason, changing nothing.
        ``heading_required`` False makes ``yaw`` a wish: the robot turns to it on arrival
        where the turn fits, and otherwise arrives facing as it is (the explorer asking
        to look somewhere, in a duct too narrow to turn in). ``squeeze``: where the map
        holds no path, plan through the cells it cannot rule out (``costmap.squeezed``)
        before failing; for the way home, where failing ends the mission away from it.
        ``hold``: when a later map refresh puts the goal too close to a wall or hazard,
        keep it where the local costmap's exact clearance says the body fits there
        (``GOAL_HELD``), rather than fail; for goals that must be reached (an operator's
        goto, the way home), not for an explorer's, which does better with its next."""
        for name, value in (("x", x), ("y", y)):
            if not isinstance(value, (int, float)) or not math.isfinite(value):
                return GoalReply(False, f"goal {name} must be a finite number, got {value!r}")
        if yaw is not None and (not isinstance(yaw, (int, float)) or not math.isfinite(yaw)):
            return GoalReply(False, f"goal yaw must be a finite number or None, got {yaw!r}")
        costmap = self.global_map.costmap()
        if costmap is None:
            return GoalReply(False, "no map yet: cannot judge the goal")
        goal = np.array([float(x), float(y)])
        note = ""
        snapped = self._snap_to_known(costmap, goal)
        if snapped is not None:
            moved = float(np.hypot(*(snapped - goal)))
            note = f"goal at the edge of the known map moved {moved:.2f} m to the nearest free cell"
            goal = snapped
        problem = goal_problem(costmap, goal, self.config.plan_through_unknown)
        if problem:
            return GoalReply(False, problem)
        self.goal = (float(goal[0]), float(goal[1]), None if yaw is None else wrap(float(yaw)))
        self.status = "planning"
        self.reason = note
        self.plan = None
        self.path = _EMPTY
        self.follower.clear()
        self.follower.heading_required = heading_required
        self._squeeze = squeeze
        self._hold = hold
        self.recovery.reset()
        self._dead_end = None
        self._next_replan_s = -math.inf
        if self._pose is not None:
            self.progress.reset(self._last_now_s, self._pose[:2])
        else:
            self.progress = ProgressChecker(
                self.config.progress_distance_m, self.config.progress_timeout_s
            )
        return GoalReply(True, note, self.goal)

    def _snap_to_known(self, costmap: Costmap, goal: FloatArray) -> FloatArray | None:
        """The nearest traversable cell when the goal is unknown or lethal only because of
        unknown space nearby (the map edge); None when the goal needs no snapping."""
        cfg = self.config
        if (
            cfg.plan_through_unknown
            or cfg.unknown_goal_snap_m <= 0.0
            or not costmap.contains_xy(goal)[0]
        ):
            return None
        cost = int(costmap.cost_at(goal)[0])
        wall = float(costmap.clearance_at(goal, "wall")[0])
        at_edge = cost == COST_UNKNOWN or (cost >= COST_INSCRIBED and wall > cfg.inscribed_radius_m)
        if not at_edge:
            return None
        return nearest_traversable(costmap, goal, cfg.unknown_goal_snap_m)

    def cancel(self) -> None:
        """Drop the goal (or a dead-end recovery); the next step commands zero."""
        self.goal = None
        self.status = "idle"
        self.reason = "cancelled"
        self.plan = None
        self.path = _EMPTY
        self.follower.clear()
        self.recovery.reset()
        self._dead_end = None

    def start_dead_end_recovery(self, now_s: float) -> GoalReply:
        """Retract the arm, back up ``backup_distance_m``, turn 180 degrees in place.

        The current goal (if any) is dropped; status is ``recovering`` until it ends in
        ``idle`` (done) or ``failed`` (with why)."""
        self.cancel()
        self._dead_end = DeadEndRecovery(self.config)
        self.status = "recovering"
        self.reason = "dead-end recovery"
        return GoalReply(True, "dead-end recovery started")

    # ------------------------------------------------------------------ the step

    def step(
        self,
        now_s: float,
        pose_xy_yaw: tuple[float, float, float],
        velocity: tuple[float, float] = (0.0, 0.0),
        local_points_xy: npt.ArrayLike | None = None,
        map_update: object | None = None,
    ) -> NavOutput:
        """One control cycle (see the module docstring)."""
        dt_s = (
            0.05
            if not math.isfinite(self._last_now_s)
            else min(max(now_s - self._last_now_s, 0.0), 0.5)
        )
        self._last_now_s = now_s
        pose = (float(pose_xy_yaw[0]), float(pose_xy_yaw[1]), float(pose_xy_yaw[2]))
        if not all(math.isfinite(v) for v in pose):
            self.follower.reset_motion()
            return self._output(0.0, 0.0, "pose is not finite: stopped", replanned=False)
        self._pose = pose
        body = place_lattice(pose, self._body_lattice)
        self.footprint_floor.add_cells(self.driven.add_points(body))
        if local_points_xy is not None:
            self.add_scan(now_s, local_points_xy, pose[:2])
        if map_update is not None:
            self.update_map(map_update, now_s, robot_xy=pose[:2])
        if self.local.hazards_changed:
            self.local.build(pose[:2])  # what the arm found is in the follower's grid at once
        # the floor under the body, half a cell in from its edges: free even where the
        # laser never saw it (behind the start pose)
        self.global_map.mark_floor(place_lattice(pose, self._floor_lattice))

        if self._dead_end is not None:
            return self._run_dead_end(now_s, pose)
        if self.goal is None or self.status in ("idle", "succeeded", "failed"):
            self.follower.reset_motion()
            return self._output(0.0, 0.0, self.reason)

        new_hazard = self.hazards.revision != self._hazard_revision
        self._hazard_revision = self.hazards.revision
        if self.status == "recovering":
            return self._run_recovery(now_s, pose)

        replanned = False
        if new_hazard or self._replan_due(now_s, pose):
            if new_hazard:
                self.follower.reset_motion()  # stop at once: something the laser cannot see
            if not self._replan(now_s, pose):
                return self._output(0.0, 0.0, self.reason, replanned=True)
            replanned = True
            if new_hazard:
                return self._output(0.0, 0.0, "hazard marked: replanned", replanned=True)
        if self._new_scan and self.local.costmap is not None and len(self.path):
            self._centre_ahead()
        self._new_scan = False

        # the arm touching a wall stops forward motion (the interlock): face the path
        # before driving on, or the arc keeps pressing the arm into the wall
        touching = now_s - self._wall_contact_s <= WALL_CONTACT_TURN_S
        command = self.follower.compute(
            pose,
            velocity,
            dt_s,
            self.local.costmap,
            self._reverse_allowed(pose),
            turn_first=touching,
            floor_known=self.driven.contains,
            space_known=self._space_known,
            map_clearance=self._forgotten_wall_clearance,
        )
        if command.mode == "arrived":
            self.status = "succeeded"
            self.reason = command.reason or "goal reached"
            self.follower.reset_motion()
            return self._output(0.0, 0.0, self.reason, replanned=replanned, mode="arrived")
        if command.mode == "blocked" and now_s - self._last_blocked_replan_s >= BLOCKED_REPLAN_S:
            self._last_blocked_replan_s = now_s
            if not (command.needs_turn and self._turn_spot_detour(now_s, pose)):
                self._next_replan_s = -math.inf  # replan next step
        # a manoeuvre's turns and short legs make little net progress: judged after it
        if not self.follower.in_manoeuvre and self.progress.stuck(now_s, pose[:2]):
            return self._begin_recovery(now_s, pose)
        v, w, arm = self._arm_gate(now_s, command)
        self.status = "following"
        reason = command.reason or self.reason
        return self._output(v, w, reason, replanned=replanned, mode=command.mode, arm=arm)

    def _space_known(self, xy: FloatArray) -> npt.NDArray[np.bool_]:
        """Which points were driven, or lie in cells of the global costmap the laser saw."""
        known = np.asarray(self.driven.contains(xy), dtype=bool)
        gmap = self.global_map.costmap()
        if gmap is not None:
            known |= gmap.cost_at(xy) != COST_UNKNOWN
        return known

    def _forgotten_wall_clearance(self, xy: FloatArray) -> FloatArray:
        """Distance from points (n, 2) to the global costmap's wall cells near the robot
        that the local costmap holds no laser point near (``FORGOTTEN_WALL_M``: seen
        longer ago than its history, or from outside its window), less half a cell (the
        wall may lie anywhere in it); inf where there are none. A hazard disc's cells are
        not walls (``HAZARD_CELL_REACH``): the local costmap holds the disc itself."""
        pts = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        gmap, local = self.global_map.costmap(), self.local.costmap
        if gmap is None or local is None or self._pose is None:
            return np.full(len(pts), np.inf)
        key = (gmap.revision, local.revision)
        if self._forgotten is None or self._forgotten[0] != key:
            walls = gmap.clearance_m if gmap.wall_clearance_m is None else gmap.wall_clearance_m
            rows, cols = np.nonzero(walls <= 0.0)
            centres = gmap.centres_of(rows, cols)
            half = self.config.local_size_m / 2.0
            near = (np.abs(centres - np.asarray(self._pose[:2])) <= half).all(axis=1)
            centres = centres[near]
            if len(centres) and len(self.hazards):
                # the cells a hazard disc made lethal: the local costmap holds the disc
                # itself, exactly (these cells, less half a cell, would grow it by 2.5 cm)
                reach = gmap.resolution_m * HAZARD_CELL_REACH
                centres = centres[self.hazards.capped_distance_m(centres, 2 * reach) > reach]
            if len(centres):
                centres = centres[self.local.nearest_point_m(centres) > FORGOTTEN_WALL_M]
            self._forgotten = (key, cKDTree(centres) if len(centres) else None)
        tree = self._forgotten[1]
        if tree is None:
            return np.full(len(pts), np.inf)
        d, _ = tree.query(pts, k=1)
        return np.maximum(np.asarray(d, dtype=np.float64) - gmap.resolution_m / 2.0, 0.0)

    def _reverse_allowed(self, pose: Pose) -> bool:
        """Backing up is allowed where the floor behind the robot, along the path, was
        driven or swept by the arm: the next ``REVERSE_CHECK_M`` of path plus the
        footprint's rear overhang (the rear edge leads when backing)."""
        path = self.path
        if not len(path):
            return False
        cfg = self.config
        first = max(self.follower.index, 0)
        count = math.ceil((REVERSE_CHECK_M + cfg.footprint_rear_m) / cfg.waypoint_spacing_m)
        stretch = path[first : first + max(2, count)]
        corner = self.follower.next_corner()
        if corner is not None and first < corner < first + len(stretch):
            # backing stops at the corner (the robot turns there): check up to it, and the
            # rear overhang beyond it along the leg that leads into it
            leg = path[corner] - path[max(corner - 1, first)]
            norm = float(np.hypot(*leg))
            tail = path[corner] + (leg / norm if norm > 0 else leg) * cfg.footprint_rear_m
            stretch = np.vstack([path[first : corner + 1], tail])
        return bool(self.driven.contains(stretch).all())

    def _turn_spot_detour(self, now_s: float, pose: Pose) -> bool:
        """The path needs a turn the robot cannot make here: find the nearest place on
        driven floor within ``TURN_SPOT_RADIUS_M`` where the swept circle fits (a junction,
        a wider duct), go there in a straight line and plan on from it. True if found."""
        cfg = self.config
        local = self.local.costmap
        gmap = self.global_map.costmap()
        if local is None or gmap is None or self.goal is None:
            return False
        step = cfg.resolution_m / 2.0
        reach = math.ceil(TURN_SPOT_RADIUS_M / step)
        offsets = np.arange(-reach, reach + 1) * step
        gx, gy = np.meshgrid(offsets + pose[0], offsets + pose[1])
        spots = np.column_stack([gx.ravel(), gy.ravel()])
        dist = np.hypot(spots[:, 0] - pose[0], spots[:, 1] - pose[1])
        spots, dist = spots[dist <= TURN_SPOT_RADIUS_M], dist[dist <= TURN_SPOT_RADIUS_M]
        spots, dist = spots[self.driven.contains(spots)], dist[self.driven.contains(spots)]
        if not len(spots):
            return False
        need = cfg.circumscribed_radius_m + cfg.rotate_margin_m + TURN_SPOT_EXTRA_M
        clearance = local.clearance_exact(spots)
        if not (clearance >= need).any():
            return False
        # the nearest spot with room to spare if there is one (a turn on the very edge of
        # fitting fails on the map's half-cell quantisation and the wheels' slip): in a
        # junction of two narrow ducts that is the mouth of the branch, not the crossing
        # of the centrelines
        want = min(need + TURN_SPOT_SPARE_M, float(clearance.max()))
        ok = clearance >= want
        for k in np.argsort(np.where(ok, dist, np.inf))[: int(ok.sum())]:
            spot = spots[k]
            leg = resample_path(np.vstack([pose[:2], spot]), cfg.waypoint_spacing_m)
            blocked = path_blocked(
                gmap, leg, 0, None, cfg.plan_through_unknown, local, cfg.inscribed_radius_m
            )
            if blocked is not None or not self.driven.contains(leg).all():
                continue
            onward = self.planner.plan(overlay_local(gmap, local, cfg), spot, self.goal[:2])
            if not onward.ok:
                continue
            self.path = np.vstack([leg[:-1], onward.path_xy])
            self.follower.set_path(self.path, self.goal[2], self.goal[:2])
            self._next_replan_s = now_s + max(cfg.replan_period_s, TURN_SPOT_HOLD_S)
            self.reason = f"turning spot {float(dist[k]):.2f} m away"
            return True
        return False

    # ------------------------------------------------------------------ planning

    def _replan_due(self, now_s: float, pose: Pose) -> bool:
        cfg = self.config
        if not len(self.path) or now_s >= self._next_replan_s:
            return True
        if self.follower.cross_track_m(pose) > cfg.off_path_replan_m:
            return True
        if self._new_scan and self.local.costmap is not None:
            gmap = self.global_map.costmap()
            if gmap is not None:
                first = max(self.follower.index, 0)
                blocked = path_blocked(
                    gmap,
                    self.path[:-1] if self._goal_held else self.path,  # the goal: known lethal
                    first,
                    cfg.local_size_m / 2.0,
                    cfg.plan_through_unknown,
                    local=self.local.costmap,
                    inscribed_radius_m=cfg.inscribed_radius_m,
                )
                if blocked is not None:
                    return True
        return False

    def _replan(self, now_s: float, pose: Pose) -> bool:
        """Plan from the pose to the goal; on failure set ``failed`` and the reason."""
        cfg = self.config
        assert self.goal is not None
        self._next_replan_s = now_s + cfg.replan_period_s
        gmap = self.global_map.costmap()
        if gmap is None:
            self.status = "planning"
            self.reason = "waiting for a map"
            return False
        goal = self.goal[:2]
        result = None
        if self.local.costmap is not None:
            merged = overlay_local(gmap, self.local.costmap, cfg)
            result = self.planner.plan(merged, pose[:2], goal)
            self.plan_costmap = merged
            if not result.ok and merged is not gmap:
                result = None  # the local layer may be noisy: try the global map alone
        if result is None:
            result = self.planner.plan(gmap, pose[:2], goal)
            self.plan_costmap = gmap
        searched = self.plan_costmap
        self._goal_held = False
        if not result.ok and self._hold and GOAL_TOO_CLOSE in result.reason and searched:
            held = self._plan_near_goal(searched, pose, goal)
            if held is not None:
                result, self._goal_held = held, True
                self.reason = GOAL_HELD
        if not result.ok and self._squeeze and NOT_CONNECTED in result.reason and searched:
            tight = squeezed(searched, cfg)
            if tight is not searched:
                through = self._squeeze_planner.plan(tight, pose[:2], goal)
                if through.ok:
                    result = through
                    self.plan_costmap = tight
                    self.reason = SQUEEZED
        self.plan_count += 1
        if not result.ok:
            self._fail(result.reason)
            return False
        self.plan = result
        self.path = result.path_xy
        self.follower.set_path(self.path, self.goal[2], self.goal[:2])
        if self.local.costmap is not None:
            self._centre_ahead()
        return True

    def _plan_near_goal(
        self, costmap: Costmap, pose: Pose, goal: tuple[float, ...]
    ) -> PlanResult | None:
        """A plan to the traversable cell nearest the goal (within ``GOAL_HOLD_CELLS``),
        the goal itself appended: ``set_goal`` accepted the goal, a map refresh has since
        put it too close to a wall or hazard, and the local costmap says otherwise (its
        exact clearance at the goal, to the laser's points and the hazard discs, is more
        than the inscribed radius). The follower judges the last stretch by that same
        clearance, and arrival by the goal. None without that evidence, or without such a
        cell or a plan to it."""
        xy = np.array(goal[:2], dtype=np.float64)
        hold_m = GOAL_HOLD_CELLS * costmap.resolution_m
        if not self._exactly_clear(xy, hold_m):
            return None
        near = nearest_traversable(costmap, xy, hold_m)
        if near is None:
            return None
        result = self.planner.plan(costmap, pose[:2], near)
        if not result.ok:
            return None
        return replace(result, path_xy=np.vstack([result.path_xy, xy]))

    def _exactly_clear(self, xy: FloatArray, hold_m: float) -> bool:
        """Whether the local costmap's exact clearance at ``xy`` exceeds the inscribed
        radius by at most ``hold_m``: what is nearest (a wall the laser saw, a hazard
        disc) lies a little farther than the map's cells put it. Nothing seen that near
        is no evidence: the map is believed."""
        local = self.local.costmap
        if local is None or local.exact_bounds_xy is None:
            return False
        x0, y0, x1, y1 = local.exact_bounds_xy
        if not (x0 <= xy[0] < x1 and y0 <= xy[1] < y1):
            return False
        clearance = float(local.clearance_exact(xy[None])[0])
        inscribed = self.config.inscribed_radius_m
        return inscribed < clearance <= inscribed + hold_m

    def _centre_ahead(self) -> None:
        local = self.local.costmap
        if local is None:
            return
        first = max(self.follower.index, 0) + 1
        centred = centre_path(
            self.path,
            local,
            self.config,
            first,
            forbid=self.global_map.costmap(),
            goal_shift_m=self.config.xy_goal_tolerance_m / 2.0,
        )
        self.path = centred
        self.follower.update_points(centred)

    def _fail(self, reason: str) -> None:
        self.status = "failed"
        self.reason = reason
        self.follower.clear()
        self.follower.reset_motion()

    # ------------------------------------------------------------------ recovery

    def _begin_recovery(self, now_s: float, pose: Pose) -> NavOutput:
        cfg = self.config
        if self.recovery.exhausted:
            idle = self.progress.idle_for_s(now_s)
            tried = "; ".join(self.recovery.history) or "none"
            self._fail(
                f"stuck: no progress of {cfg.progress_distance_m:.2f} m in {idle:.0f} s after "
                f"{self.recovery.attempts} recoveries ({tried})"
            )
            return self._output(0.0, 0.0, self.reason)
        kind = self.recovery.start(self.local, pose[:2])
        self.status = "recovering"
        self.reason = f"stuck: recovery {self.recovery.attempts} ({kind})"
        self.follower.reset_motion()
        return self._run_recovery(now_s, pose)

    def _run_recovery(self, now_s: float, pose: Pose) -> NavOutput:
        step = self.recovery.step(now_s, pose, self.local.costmap)
        if step.state == RUNNING:
            self._set_arm(now_s, step.arm)
            return self._output(
                step.v_m_s, step.w_rad_s, self.reason, arm=step.arm, mode="recovery"
            )
        # done or failed: back to planning from here; the progress clock restarts
        self.status = "following"
        self.progress.reset(now_s, pose[:2])
        self._next_replan_s = -math.inf
        self.follower.reset_motion()
        note = f"recovery {self.recovery.current_kind or 'step'} {step.state}"
        if step.reason:
            note += f": {step.reason}"
        self.reason = note
        return self._output(0.0, 0.0, note, arm=ARM_SWEEP, mode="recovery")

    def _run_dead_end(self, now_s: float, pose: Pose) -> NavOutput:
        assert self._dead_end is not None
        step = self._dead_end.step(now_s, pose, self.local.costmap)
        if step.state == RUNNING:
            self._set_arm(now_s, step.arm)
            return self._output(
                step.v_m_s, step.w_rad_s, "dead-end recovery", arm=step.arm, mode="recovery"
            )
        self._dead_end = None
        if step.state == DONE:
            self.status = "idle"
            self.reason = "dead-end recovery done: turned around"
        else:
            assert step.state == FAILED
            self.status = "failed"
            self.reason = f"dead-end recovery failed: {step.reason}"
        self._set_arm(now_s, ARM_SWEEP)
        self.follower.reset_motion()
        return self._output(0.0, 0.0, self.reason)

    # ------------------------------------------------------------------ the arm

    def _set_arm(self, now_s: float, arm: str) -> None:
        if arm != self._arm:
            self._arm = arm
            self._arm_since_s = now_s

    def _arm_gate(self, now_s: float, command: Command) -> tuple[float, float, str]:
        """Retract before turning in place (wait for it); sweep again before driving on."""
        cfg = self.config
        if command.turning_in_place:
            self._set_arm(now_s, ARM_RETRACT)
            if now_s - self._arm_since_s < cfg.arm_retract_s:
                self.follower.reset_motion()
                return 0.0, 0.0, ARM_RETRACT
            return command.v_m_s, command.w_rad_s, ARM_RETRACT
        if command.v_m_s <= 1e-9 and self._arm == ARM_RETRACT:
            # standing or backing between two turns: the arm (at the front) stays folded
            return command.v_m_s, command.w_rad_s, ARM_RETRACT
        self._set_arm(now_s, ARM_SWEEP)
        if command.v_m_s > 0.0 and now_s - self._arm_since_s < cfg.arm_sweep_s:
            self.follower.reset_motion()
            return 0.0, 0.0, ARM_SWEEP  # the arm is not sweeping ahead yet
        return command.v_m_s, command.w_rad_s, ARM_SWEEP

    # ------------------------------------------------------------------ output

    def _output(
        self,
        v: float,
        w: float,
        reason: str,
        *,
        replanned: bool = False,
        mode: str | None = None,
        arm: str | None = None,
    ) -> NavOutput:
        remaining = 0.0
        if self._pose is not None and len(self.path) and self.status not in ("succeeded", "idle"):
            remaining = self.follower.remaining_m(self._pose)
        return NavOutput(
            v_m_s=float(v),
            w_rad_s=float(w),
            arm=arm or self._arm,
            status=self.status,
            reason=reason,
            path_xy=self.path,
            distance_remaining_m=remaining,
            goal=self.goal,
            mode=mode or self.follower.mode,
            replanned=replanned,
            recoveries=self.recovery.attempts,
        )


def patch_from_costmap(costmap: Costmap) -> MapPatch:
    """A trinary map from a costmap: lethal cells occupied, unknown unknown, others free."""
    values = np.full(costmap.shape, GRID_FREE, dtype=np.int8)
    values[costmap.cost == COST_LETHAL] = GRID_OCCUPIED
    values[costmap.cost == COST_UNKNOWN] = GRID_UNKNOWN
    return MapPatch(costmap.ix0, costmap.iy0, costmap.resolution_m, values)
