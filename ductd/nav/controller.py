"""Differential-drive path following: regulated pure pursuit that turns in place.

Each ``PathFollower.compute`` call (one control cycle) does, on the current path:

1. Progress: the nearest path point is searched from the last one forward (at most
   ``path_search_ahead_m``), so a path that loops back near itself is not short-cut.
2. Goal: within ``xy_goal_tolerance_m`` of the last point the robot stops, then turns in
   place to the goal heading if one was given.
3. Target: the point ``lookahead`` further along the path (speed x ``lookahead_time_s``,
   within ``lookahead_min_m .. lookahead_max_m``), but never past the next *sharp* vertex
   (turning more than ``sharp_corner_rad``) until the robot is within
   ``corner_reached_m`` of it: at a duct bend or a junction the robot drives to the corner
   and turns there instead of cutting it.
4. Mode, from the heading error to the target:
   - small: drive forward on the pure-pursuit arc ``curvature = 2 y / d^2``;
   - above ``rotate_heading_rad``: turn in place (until below ``rotate_done_rad``) when the
     footprint can turn there: its swept circle (0.136 m) is clear of the local costmap by
     ``rotate_margin_m``, or every footprint between the current and the wanted heading
     keeps ``collision_margin_m + rotate_margin_m`` (wheel slip moves the centre during a
     turn). A turn under way is re-checked for its next 0.3 rad only; if that is blocked
     it *unwinds* back to the heading it started from (just swept by the body, so clear
     whatever new laser points say) and no new turn starts on that spot;
   - target behind and no turn possible: back along the path on gentle arcs
     (``reverse_speed_m_s``), only when the caller allows it (the navigator allows it over
     floor already driven); else stop with ``needs_turn`` so the navigator can look for a
     turning spot (in a 0.25 m duct the swept circle never fits: the robot must reverse
     to a junction);
   - a forward arc that does not fit with the heading off: straighten up on the spot if
     that turn fits, else stop with ``needs_turn``;
   - next to the goal, if it lies nearly on the heading line: creep straight onto it;
   - whenever the above ends blocked: an *escape* (``escape.find_escape``), the turn in
     place and short straight leg (backwards only over driven floor) that fits and ends
     nearest the target, carried out to its end unless it blocks in turn; and when no
     escape helps, a *manoeuvre* (``manoeuvre.find_manoeuvre``): a search over position
     and heading for the partial turns and short legs that reach the path
     ``MANOEUVRE_AHEAD_M`` on (a mitred bend too narrow for any turn in place), judged
     by the exact clearance to the laser points and kept to space seen or driven; its
     steps are carried out one after the other, each dropped (and the rest with it)
     when the motion ahead would come nearer an obstacle than the search allowed.
5. Speed: peak ``max_speed_m_s``, reduced on tight arcs (turn-rate limit), with the heading
   error, near obstacles (body clearance below ``slow_clearance_m``) and near the goal.
6. Safety: the commanded arc is rolled out for ``collision_horizon_s`` and the footprint's
   perimeter (every 2 cm) looked up in the local costmap at each step (a sample in a cell
   holding a laser point counts as touching: interpolation cannot resolve the last
   millimetres before a wall); if it would come within ``collision_margin_m`` of an
   obstacle the speed is halved, then quartered, then the robot stops ("blocked": the
   navigator replans).
7. Limits: the output is ramped from the previous one by the acceleration limits.

Everything is a few small numpy operations on at most a few hundred points: well under a
millisecond per cycle.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from .config import NavConfig
from .costmap import Costmap, place_at_poses
from .escape import ESCAPE_STEP_M, MAX_LEG_M, Escape, find_escape
from .manoeuvre import footprint_min, manoeuvre_field, search_manoeuvre

FloatArray = npt.NDArray[np.float64]

#: Step of the rolled-out trajectory checked for collisions.
ROLLOUT_STEP_S = 0.1
#: Footprint perimeter sample spacing.
PERIMETER_STEP_M = 0.02
#: Slowest in-place turn (below it static friction would win).
MIN_TURN_RATE_RAD_S = 0.25
#: Tightest arc (1/m) when backing up, and the shortest lookahead then.
REVERSE_MAX_CURVATURE = 2.0
REVERSE_LOOKAHEAD_M = 0.2
#: After a turn had to be unwound, no new turn starts within this distance of that spot.
NO_TURN_RADIUS_M = 0.04
#: A turn under way is checked this far ahead (a new one all the way).
TURN_CONTINUE_RAD = 0.3
#: Heading step at which in-place turns are checked footprint by footprint.
TURN_CHECK_STEP_RAD = 0.1
#: An escape manoeuvre not finished in this long is dropped.
ESCAPE_TIMEOUT_S = 20.0
#: Leaving a contact, an escape is dropped when the clearance falls this much below its best.
ESCAPE_BACKSLIDE_M = 0.002
#: An escape's straight leg ends this close to its length.
ESCAPE_LEG_DONE_M = 0.005
#: A manoeuvre (``manoeuvre.py``, when no escape helps) aims this far along the path ...
MANOEUVRE_AHEAD_M = 0.45
#: ... and is not searched for a target nearer than this, nor away from a bend: where the
#: path from this far behind the progress point to the target turns less than this (the
#: directions measured over a few centimetres). The goal is a target wherever it is.
MANOEUVRE_MIN_M = 0.1
MANOEUVRE_BEND_BEHIND_M = 0.15
MANOEUVRE_MIN_BEND_RAD = 0.6
MANOEUVRE_MIN_SKEW_RAD = 0.15
MANOEUVRE_DIRECTION_M = 0.05
#: A manoeuvre's turn ends this close to its heading; its legs are checked this far ahead.
MANOEUVRE_YAW_TOL_RAD = 0.03
MANOEUVRE_CHECK_AHEAD_M = 0.03
#: The clearances a manoeuvre's search tries to keep, largest first (the laser points'
#: scatter at a bend's corner takes a centimetre off what the walls leave) ...
MANOEUVRE_MARGINS_M = (0.012, 0.006, 0.003)
#: ... its steps keep that much less, and after a failed search the next waits this long.
MANOEUVRE_SLACK_M = 0.002
MANOEUVRE_RETRY_S = 2.0
#: A manoeuvre rounds a bend: no heading of it is farther than this from the start's
#: (turning round in a duct too narrow for it is backing to a turning spot instead).
MANOEUVRE_MAX_TURN_RAD = 2.0
#: A manoeuvre not done in this long is dropped.
MANOEUVRE_TIMEOUT_S = 60.0

MODES = ("idle", "follow", "reverse", "rotate", "unwind", "align", "arrived", "blocked")


def wrap(angle_rad: float) -> float:
    return (angle_rad + math.pi) % (2.0 * math.pi) - math.pi


@dataclass(frozen=True, slots=True)
class Command:
    """One control cycle's output."""

    v_m_s: float
    w_rad_s: float
    mode: str  # one of MODES
    reason: str = ""
    needs_turn: bool = False  # blocked because a turn the path needs does not fit here

    @property
    def turning_in_place(self) -> bool:
        return self.mode in ("rotate", "unwind", "align")


def footprint_perimeter(config: NavConfig, step_m: float = PERIMETER_STEP_M) -> FloatArray:
    """Points (n, 2) around the footprint rectangle in base_link."""
    front, rear, half = (
        config.footprint_front_m,
        config.footprint_rear_m,
        config.footprint_half_width_m,
    )
    nx = max(2, math.ceil((front + rear) / step_m) + 1)
    ny = max(2, math.ceil(2 * half / step_m) + 1)
    xs = np.linspace(-rear, front, nx)
    ys = np.linspace(-half, half, ny)
    edges = [
        np.column_stack([xs, np.full(nx, half)]),
        np.column_stack([xs, np.full(nx, -half)]),
        np.column_stack([np.full(ny, front), ys]),
        np.column_stack([np.full(ny, -rear), ys]),
    ]
    return np.unique(np.vstack(edges), axis=0)


def footprint_clearance(local: Costmap, poses: FloatArray, perimeter: FloatArray) -> FloatArray:
    """Smallest perimeter clearance of the footprint at each pose (rows x, y, yaw).
    Interpolation cannot resolve the last millimetres before a line of laser points (a
    footprint edge could pass through it): a sample in a cell holding a point touches."""
    return np.asarray(_sample_clearance(local, poses, perimeter).min(axis=1), dtype=np.float64)


def backing_clearance(
    local: Costmap,
    pose: tuple[float, float, float],
    poses: FloatArray,
    perimeter: FloatArray,
    margin_m: float,
) -> float:
    """Smallest clearance over straight backing ``poses`` from ``pose``, of the footprint
    samples that can run into something: all of them, except side samples ahead of the
    rear corners that already touch (within ``margin_m`` at ``pose``) and get no closer
    (by ``ESCAPE_BACKSLIDE_M``). Those slide along the wall they touch, sweeping no new
    floor: judged by the smallest clearance alone, a body touching a side wall (or a
    few millimetres into it, in the estimate) could never back away along it. A wall
    that closes in towards the back reaches the rear corner first, which is judged as
    any other sample, and so is the rear edge."""
    here = _sample_clearance(local, np.array([pose]), perimeter)[0]
    along = _sample_clearance(local, poses, perimeter)
    rear = perimeter[:, 0].min()
    side = np.abs(perimeter[:, 1]) >= np.abs(perimeter[:, 1]).max() - 1e-9
    sliding = side & (perimeter[:, 0] > rear + 1e-9) & (here < margin_m)
    sliding &= along.min(axis=0) >= here - ESCAPE_BACKSLIDE_M
    judged = along[:, ~sliding]
    return float(judged.min()) if judged.size else math.inf


def _sample_clearance(local: Costmap, poses: FloatArray, perimeter: FloatArray) -> FloatArray:
    """``footprint_clearance`` per perimeter sample: (poses, samples)."""
    d = local.body_clearance(place_at_poses(poses, perimeter))
    return np.asarray(d.reshape(len(poses), len(perimeter)), dtype=np.float64)


def rollout(
    pose: tuple[float, float, float], v: float, w: float, times_s: npt.ArrayLike
) -> FloatArray:
    """Poses (n, 3) reached under constant (v, w) from ``pose`` after ``times_s``."""
    x, y, yaw = pose
    t = np.asarray(times_s, dtype=np.float64)
    out = np.empty((len(t), 3))
    out[:, 2] = th = yaw + w * t
    if abs(w) < 1e-6:
        out[:, 0] = x + v * t * math.cos(yaw)
        out[:, 1] = y + v * t * math.sin(yaw)
        return out
    r = v / w
    out[:, 0] = x + r * (np.sin(th) - math.sin(yaw))
    out[:, 1] = y - r * (np.cos(th) - math.cos(yaw))
    return out


def can_turn_in_place(
    local: Costmap | None,
    pose: tuple[float, float, float],
    config: NavConfig,
    to_yaw_rad: float | None = None,
    perimeter: FloatArray | None = None,
    centre_clearance_m: float | None = None,
    margin_m: float | None = None,
) -> bool:
    """Whether the footprint can turn about base_link here: its swept circle is clear of
    the local costmap by ``rotate_margin_m``, or (when a wanted heading is given) every
    footprint from the current heading to it keeps ``margin_m`` (default
    ``collision_margin_m + rotate_margin_m``: wheel slip moves the centre during a turn).
    No local costmap means nothing is known: not allowed."""
    if local is None:
        return False
    if centre_clearance_m is None:
        centre_clearance_m = float(local.clearance_exact(np.array(pose[:2]))[0])
    if centre_clearance_m >= config.circumscribed_radius_m + config.rotate_margin_m:
        return True
    if to_yaw_rad is None:
        return False
    turn = wrap(to_yaw_rad - pose[2])
    steps = max(2, math.ceil(abs(turn) / TURN_CHECK_STEP_RAD) + 1)
    yaws = pose[2] + np.linspace(0.0, turn, steps)
    poses = np.column_stack([np.full(steps, pose[0]), np.full(steps, pose[1]), yaws])
    per = footprint_perimeter(config) if perimeter is None else perimeter
    if margin_m is None:
        margin_m = config.collision_margin_m + config.rotate_margin_m
    return bool(footprint_clearance(local, poses, per).min() >= margin_m)


class PathFollower:
    """Regulated pure pursuit with in-place turns and reversing (see the module doc)."""

    def __init__(self, config: NavConfig) -> None:
        self.config = config
        self.perimeter = footprint_perimeter(config)
        self._rollout_times = (
            np.arange(1, math.ceil(config.collision_horizon_s / ROLLOUT_STEP_S) + 1)
            * ROLLOUT_STEP_S
        )
        self.path = np.zeros((0, 2))
        self._arc = np.zeros(0)
        self._corner = np.zeros(0, dtype=bool)
        self.goal_yaw: float | None = None
        #: False: the goal heading is a wish (turn to it where the turn fits, else arrive)
        self.heading_required = True
        self.goal_xy: tuple[float, float] | None = None
        self._turn_origin = 0.0
        self._no_turn_xy = (math.inf, math.inf)
        self.index = 0
        self.mode = "idle"
        self._last = (0.0, 0.0)
        #: Whether the command of the cycle before this one was zero: manoeuvre searches
        #: (tens, at worst hundreds of milliseconds) start only then, so that no motion
        #: is left running while the loop is busy with one.
        self._at_rest = True
        self.escape: Escape | None = None
        self._escape_leg_from: tuple[float, float] | None = None
        self._escape_s = 0.0
        self._escape_clear = -math.inf  # best body clearance seen during the escape
        self._manoeuvre: list[Escape] = []  # a manoeuvre's steps after the current one
        self._in_manoeuvre = False  # the escape is a manoeuvre's step
        self._manoeuvre_margin_m = 0.0  # the steps keep this much clearance
        self._manoeuvre_retry_s = -math.inf  # no search before (a failed one was made)
        self._clock_s = 0.0  # the sum of the cycles' dt (the follower's own clock)
        self._unwinding = False  # the manoeuvre's turn was blocked: turning back
        self._step_yaw0: float | None = None  # the heading the current step started from
        self._map_clearance: Callable[[FloatArray], FloatArray] | None = None  # compute()'s
        self._manoeuvre_since_s = 0.0  # when the manoeuvre under way was found
        self._researched_s = -math.inf  # when a blocked manoeuvre was last searched anew
        self._known: tuple[
            Callable[[FloatArray], npt.NDArray[np.bool_]] | None,
            Callable[[FloatArray], npt.NDArray[np.bool_]] | None,
        ] = (None, None)  # compute()'s floor_known and space_known

    # -- the path ---------------------------------------------------------------------

    def set_path(
        self,
        path_xy: npt.ArrayLike,
        goal_yaw: float | None = None,
        goal_xy: tuple[float, float] | None = None,
    ) -> None:
        """Follow this path (map frame, (n, 2)); progress restarts at its nearest point
        when the next ``compute`` runs. Arrival is judged against ``goal_xy`` (default
        the path's last point), which the path may end near rather than on."""
        path = np.asarray(path_xy, dtype=np.float64).reshape(-1, 2)
        if goal_xy is not None and goal_xy != self.goal_xy:
            self.drop_escape()  # a new goal: the manoeuvre was for the old one
        if goal_xy is not None:
            self.goal_xy = (float(goal_xy[0]), float(goal_xy[1]))
        elif len(path):
            self.goal_xy = (float(path[-1, 0]), float(path[-1, 1]))
        self.path = path
        self._arc = (
            np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(path, axis=0).T))])
            if len(path)
            else np.zeros(0)
        )
        self._corner = sharp_corners(path, self.config.sharp_corner_rad)
        self.goal_yaw = goal_yaw
        self.index = -1  # searched over the whole path next time
        if self.mode in ("arrived", "idle"):
            self.mode = "follow"

    def update_points(self, path_xy: FloatArray) -> None:
        """Replace the points of the same path (after centring); progress is kept."""
        if len(path_xy) != len(self.path):
            self.set_path(path_xy, self.goal_yaw, self.goal_xy)
            return
        self.path = np.asarray(path_xy, dtype=np.float64)
        self._arc = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(self.path, axis=0).T))])
        self._corner = sharp_corners(self.path, self.config.sharp_corner_rad)

    def clear(self) -> None:
        self.drop_escape()
        self.path = np.zeros((0, 2))
        self._arc = np.zeros(0)
        self._corner = np.zeros(0, dtype=bool)
        self.index = 0
        self.mode = "idle"

    @property
    def last_command(self) -> tuple[float, float]:
        """The (v, w) of the last command (after the ramps)."""
        return self._last

    def reset_motion(self, velocity: tuple[float, float] = (0.0, 0.0)) -> None:
        """Forget the previous command (the ramps start from ``velocity``)."""
        self._last = (float(velocity[0]), float(velocity[1]))

    @property
    def length_m(self) -> float:
        return float(self._arc[-1]) if len(self._arc) else 0.0

    def next_corner(self) -> int | None:
        """Index of the next sharp vertex after the progress point, if any."""
        ahead = np.flatnonzero(self._corner[max(self.index, 0) + 1 :])
        return int(ahead[0]) + max(self.index, 0) + 1 if len(ahead) else None

    def remaining_m(self, pose: tuple[float, float, float]) -> float:
        """Distance left along the path from the robot's progress point."""
        if not len(self.path):
            return 0.0
        i = max(self.index, 0)
        return float(
            self._arc[-1]
            - self._arc[i]
            + math.hypot(self.path[i, 0] - pose[0], self.path[i, 1] - pose[1])
        )

    def cross_track_m(self, pose: tuple[float, float, float]) -> float:
        if not len(self.path):
            return 0.0
        i = max(self.index, 0)
        return math.hypot(self.path[i, 0] - pose[0], self.path[i, 1] - pose[1])

    # -- one cycle --------------------------------------------------------------------

    def compute(
        self,
        pose: tuple[float, float, float],
        velocity: tuple[float, float],
        dt_s: float,
        local: Costmap | None,
        reverse_allowed: bool = True,
        turn_first: bool = False,
        floor_known: Callable[[FloatArray], npt.NDArray[np.bool_]] | None = None,
        space_known: Callable[[FloatArray], npt.NDArray[np.bool_]] | None = None,
        map_clearance: Callable[[FloatArray], FloatArray] | None = None,
    ) -> Command:
        """The command for this cycle (see the module docstring). ``reverse_allowed``
        False forbids backing up (the arm senses holes only ahead: the navigator allows it
        only over floor already driven). ``turn_first``: turn in place for any heading
        error above ``rotate_done_rad`` (the arm is against a wall: no arcs).
        ``floor_known`` tells which points are driven floor: escapes may back over it.
        ``space_known`` tells which points were seen or driven: a manoeuvre keeps the
        footprint there (all points, without it); ``map_clearance`` is the distance to
        walls the map holds but the local costmap does not (forgotten ones): manoeuvres
        keep clear of those too."""
        self._map_clearance = map_clearance
        self._known = (floor_known, space_known)
        self._clock_s += max(dt_s, 0.0)
        self._at_rest = self._last == (0.0, 0.0)
        if self.escape is not None and local is not None and len(self.path):
            command = self._run_escape(pose, dt_s, local)
            if command is not None:
                return command
        command = self._follow(pose, velocity, dt_s, local, reverse_allowed, turn_first)
        if command.mode != "blocked" or local is None or not len(self.path):
            return command
        escape = find_escape(
            local,
            pose,
            self._escape_target(pose),
            self._escape_clearance(pose),
            turn_margin_m=self.config.collision_margin_m + self.config.rotate_margin_m,
            leg_margin_m=self.config.collision_margin_m,
            rear_m=self.config.footprint_rear_m,
            half_width_m=self.config.footprint_half_width_m,
            floor_known=floor_known,
        )
        manoeuvre = False
        if escape is None:
            if not self._at_rest:
                return command  # braking: a search (which may take a while) starts at rest
            steps = self._find_manoeuvre(pose, local, floor_known, space_known)
            if not steps:
                return command
            escape, self._manoeuvre, manoeuvre = steps[0], steps[1:], True
            self._manoeuvre_since_s = self._clock_s
        self._start_escape(escape, manoeuvre)
        return self._run_escape(pose, dt_s, local) or command

    def _start_escape(self, escape: Escape, manoeuvre: bool = False) -> None:
        self.escape, self._escape_leg_from, self._escape_s = escape, None, 0.0
        self._escape_clear = -math.inf
        self._in_manoeuvre = manoeuvre
        self._unwinding = False
        self._step_yaw0 = None

    @property
    def in_manoeuvre(self) -> bool:
        """Whether a manoeuvre is under way (its turns and legs make little net progress:
        the navigator's progress check waits for it, at most ``MANOEUVRE_TIMEOUT_S``)."""
        return self.escape is not None and self._in_manoeuvre

    def drop_escape(self) -> None:
        self.escape = None
        self._escape_leg_from = None
        self._manoeuvre = []
        self._in_manoeuvre = False
        self._unwinding = False
        if self.mode in ("rotate", "reverse"):
            self.mode = "follow"

    def _run_manoeuvre_step(
        self, pose: tuple[float, float, float], dt_s: float, local: Costmap
    ) -> Command | None:
        """The next command of a manoeuvre's step (``_run_escape``'s counterpart), every
        footprint judged by the exact clearance the search used: the step is dropped (and
        the rest of the manoeuvre with it) when the motion ahead comes nearer than
        the margin the search kept (less ``MANOEUVRE_SLACK_M``) to an obstacle without
        moving away from it."""
        cfg = self.config
        step = self.escape
        assert step is not None
        if self._step_yaw0 is None:
            self._step_yaw0 = pose[2]
        if self._unwinding:
            reason = f"manoeuvre blocked: turning back to {step.yaw_rad:.2f} rad"
        else:
            reason = f"manoeuvre: {step.describe()} ({len(self._manoeuvre)} more)"
        clearance = self._obstacle_clearance(local)
        here = float(footprint_min(clearance, np.array([pose]), self.perimeter)[0])

        def safe(poses: FloatArray) -> bool:
            ahead = float(footprint_min(clearance, poses, self.perimeter).min())
            return ahead >= self._manoeuvre_margin_m or ahead > here + ESCAPE_STEP_M

        if self._escape_leg_from is None:
            error = wrap(step.yaw_rad - pose[2])
            if abs(error) > MANOEUVRE_YAW_TOL_RAD:
                reach = math.copysign(min(abs(error), TURN_CONTINUE_RAD), error)
                n = max(2, math.ceil(abs(reach) / 0.05) + 1)
                yaws = pose[2] + np.linspace(0.0, reach, n)
                poses = np.column_stack([np.full(n, pose[0]), np.full(n, pose[1]), yaws])
                if not self._unwinding and not safe(poses[1:]):
                    if not self._at_rest:  # stop turning first: the new search starts at rest
                        stop = self._out(0.0, 0.0, "rotate", dt_s)
                        return Command(stop.v_m_s, stop.w_rad_s, stop.mode, f"{reason}: blocked")
                    return self._research(pose, dt_s, local) or self._unwind(pose, dt_s, local)
                turn = self._turn(error, "rotate", dt_s)
                return Command(turn.v_m_s, turn.w_rad_s, turn.mode, reason)
            self._escape_leg_from = (pose[0], pose[1])
        start = self._escape_leg_from
        left = abs(step.leg_m) - math.hypot(pose[0] - start[0], pose[1] - start[1])
        if left <= ESCAPE_LEG_DONE_M:
            if self._manoeuvre:  # the manoeuvre's next step
                self._start_escape(self._manoeuvre.pop(0), manoeuvre=True)
                return self._run_manoeuvre_step(pose, dt_s, local)
            if self._unwinding:
                self._manoeuvre_retry_s = self._clock_s + MANOEUVRE_RETRY_S
            self.drop_escape()
            return None
        sign = -1.0 if step.leg_m < 0 else 1.0
        top = cfg.reverse_speed_m_s if sign < 0 else cfg.max_speed_m_s
        speed = min(cfg.min_speed_m_s + 0.5 * left, top)
        look = np.linspace(0.005, min(left, MANOEUVRE_CHECK_AHEAD_M), 4)
        c, s = math.cos(pose[2]), math.sin(pose[2])
        poses = np.column_stack(
            [pose[0] + sign * c * look, pose[1] + sign * s * look, np.full(len(look), pose[2])]
        )
        if not safe(poses):
            self._manoeuvre_retry_s = self._clock_s + MANOEUVRE_RETRY_S
            self.drop_escape()
            return None
        mode = "reverse" if sign < 0 else "follow"
        out = self._out(sign * speed, 0.0, mode, dt_s)
        self.mode = mode
        return Command(out.v_m_s, out.w_rad_s, mode, reason)

    def _escape_clearance(
        self, pose: tuple[float, float, float]
    ) -> Callable[[Costmap, FloatArray], FloatArray]:
        """The footprint clearance an escape is searched with: the local costmap's, and
        the distance to the walls only the map still holds when one lies within an
        escape's reach (a recovery's clearing, or the local history, dropped them: an
        escape backing into them would hit the wall behind)."""
        extra = self._map_clearance
        reach = self.config.circumscribed_radius_m + MAX_LEG_M + self.config.local_resolution_m
        if extra is None or float(extra(np.array([pose[:2]]))[0]) > reach:
            return lambda costmap, poses: footprint_clearance(costmap, poses, self.perimeter)

        def both(costmap: Costmap, poses: FloatArray) -> FloatArray:
            near = footprint_clearance(costmap, poses, self.perimeter)
            return np.minimum(near, footprint_min(extra, poses, self.perimeter))

        return both

    def _obstacle_clearance(self, local: Costmap) -> Callable[[FloatArray], FloatArray]:
        """Exact clearance at points for manoeuvres: to the local costmap's laser points
        and hazards, and to the walls only the map still holds (``map_clearance``)."""
        extra = self._map_clearance
        if extra is None:
            return local.clearance_exact

        def both(xy: FloatArray) -> FloatArray:
            return np.minimum(local.clearance_exact(xy), extra(xy))

        return both

    def _research(
        self, pose: tuple[float, float, float], dt_s: float, local: Costmap
    ) -> Command | None:
        """A manoeuvre's turn is blocked (new laser points nearer than the search saw): a
        new search from here, with what the laser shows now; its first command, or None
        when it finds nothing. At most one per cycle: the new manoeuvre's first turn may
        be as blocked (the search reads the clearance interpolated, this check exactly)."""
        if self._researched_s == self._clock_s:
            return None
        self._researched_s = self._clock_s
        since = self._manoeuvre_since_s
        steps = self._find_manoeuvre(pose, local, *self._known, retry=True)
        if not steps:
            return None
        self._manoeuvre = steps[1:]
        self._start_escape(steps[0], manoeuvre=True)
        self._manoeuvre_since_s = since  # the timeout counts from the first search
        return self._run_manoeuvre_step(pose, dt_s, local)

    def _unwind(
        self, pose: tuple[float, float, float], dt_s: float, local: Costmap
    ) -> Command | None:
        """A manoeuvre's turn is blocked half-way (new laser points nearer than the search
        saw): drop the rest and turn back to the heading the turn started from (swept by
        the body just now, so clear whatever the new points say); no new search for
        ``MANOEUVRE_RETRY_S`` after that. Left half-turned across a narrow duct, the robot
        could neither follow nor back."""
        back = self._step_yaw0 if self._step_yaw0 is not None else pose[2]
        self._manoeuvre = []
        self._start_escape(Escape(back, 0.0, (pose[0], pose[1]), 0.0), manoeuvre=True)
        self._unwinding = True
        self._step_yaw0 = back
        return self._run_manoeuvre_step(pose, dt_s, local)

    def _find_manoeuvre(
        self,
        pose: tuple[float, float, float],
        local: Costmap,
        floor_known: Callable[[FloatArray], npt.NDArray[np.bool_]] | None,
        space_known: Callable[[FloatArray], npt.NDArray[np.bool_]] | None,
        retry: bool = False,
    ) -> list[Escape] | None:
        """Turns and legs (``manoeuvre.find_manoeuvre``) to the path point
        ``MANOEUVRE_AHEAD_M`` on, facing along the path there (the goal, in any heading
        unless one is required, when it is nearer). The search keeps the largest of
        ``MANOEUVRE_MARGINS_M`` it can; the steps are then carried out keeping that
        margin less ``MANOEUVRE_SLACK_M``. After a failed search none is made for
        ``MANOEUVRE_RETRY_S`` (``retry``: a blocked manoeuvre's new search is)."""
        if self._clock_s < self._manoeuvre_retry_s and not retry:
            return None
        target = self._manoeuvre_target(pose, local)
        if target is None:
            return None
        cfg = self.config
        xy, yaw = target
        field = manoeuvre_field(
            self._obstacle_clearance(local),
            pose,
            xy,
            bounds_xy=local.exact_bounds_xy,
            space_known=space_known,
        )
        for margin_m in MANOEUVRE_MARGINS_M:
            if field is None:
                break
            steps = search_manoeuvre(
                field,
                pose,
                xy,
                yaw,
                self.perimeter,
                margin_m=margin_m,
                rear_m=cfg.footprint_rear_m,
                half_width_m=cfg.footprint_half_width_m,
                floor_known=floor_known,
                max_turn_rad=MANOEUVRE_MAX_TURN_RAD,
            )
            if steps:
                self._manoeuvre_margin_m = margin_m - MANOEUVRE_SLACK_M
                return steps
        self._manoeuvre_retry_s = self._clock_s + MANOEUVRE_RETRY_S
        return None

    def _manoeuvre_target(
        self, pose: tuple[float, float, float], local: Costmap
    ) -> tuple[tuple[float, float], float | None] | None:
        """See ``_find_manoeuvre``: the target point and heading; None away from a bend
        (the path from ``MANOEUVRE_BEND_BEHIND_M`` behind the progress point to the target
        turns less than ``MANOEUVRE_MIN_BEND_RAD``) unless the robot is skewed to the path
        (by ``MANOEUVRE_MIN_SKEW_RAD`` to 90 degrees: in a narrow duct it can then neither
        drive on nor turn straight), or when the target would be nearer than
        ``MANOEUVRE_MIN_M``; neither applies to the goal itself."""
        if len(self.path) < 2:
            return None
        i = max(self.index, 0)
        x0, y0, x1, y1 = local.exact_bounds_xy or local.bounds_xy
        inset = self.config.circumscribed_radius_m + local.resolution_m
        last = len(self.path) - 1
        j = i
        while (
            j < last
            and self._arc[j + 1] - self._arc[i] <= MANOEUVRE_AHEAD_M
            and x0 + inset <= self.path[j + 1, 0] <= x1 - inset
            and y0 + inset <= self.path[j + 1, 1] <= y1 - inset
        ):
            j += 1
        xy = (float(self.path[j, 0]), float(self.path[j, 1]))
        # the goal itself is a target however near and wherever it lies: blocked on the
        # way in, the robot may be facing a wall the goal is too near to reach head on
        at_goal = j == last
        if not at_goal and math.hypot(xy[0] - pose[0], xy[1] - pose[1]) < MANOEUVRE_MIN_M:
            return None
        behind = self._direction_at(self._arc[i] - MANOEUVRE_BEND_BEHIND_M)
        ahead = self._direction_at(self._arc[j] - 2 * MANOEUVRE_DIRECTION_M)
        skew = abs(wrap(pose[2] - self._direction_at(self._arc[i])))
        bend = abs(wrap(ahead - behind)) >= MANOEUVRE_MIN_BEND_RAD
        if not (bend or at_goal or MANOEUVRE_MIN_SKEW_RAD <= skew <= math.pi / 2):
            return None  # no bend, not skewed: backing, replanning and recovery do the rest
        if at_goal:  # any heading unless one is required
            return xy, self.goal_yaw if self.heading_required else None
        d = self.path[j + 1] - self.path[j]
        return xy, math.atan2(d[1], d[0])

    def _direction_at(self, arc_m: float) -> float:
        """The path's direction (rad) over ``MANOEUVRE_DIRECTION_M`` from ``arc_m`` on."""
        last = len(self.path) - 1
        a = min(int(np.searchsorted(self._arc, max(arc_m, 0.0))), last - 1)
        b = max(min(int(np.searchsorted(self._arc, arc_m + MANOEUVRE_DIRECTION_M)), last), a + 1)
        d = self.path[b] - self.path[a]
        return math.atan2(float(d[1]), float(d[0]))

    def _escape_target(self, pose: tuple[float, float, float]) -> tuple[float, float]:
        """The goal when it is near, else the lookahead point on the path."""
        cfg = self.config
        goal = self.path[-1] if self.goal_xy is None else self.goal_xy
        if math.hypot(goal[0] - pose[0], goal[1] - pose[1]) <= cfg.lookahead_max_m:
            return (float(goal[0]), float(goal[1]))
        target = self._target(pose, cfg.max_speed_m_s)
        return (float(target[0]), float(target[1]))

    def _run_escape(
        self, pose: tuple[float, float, float], dt_s: float, local: Costmap
    ) -> Command | None:
        """The escape's next command, or None when it is done or has to be dropped."""
        cfg = self.config
        escape = self.escape
        assert escape is not None
        self._escape_s += max(dt_s, 0.0)
        if self._escape_s > ESCAPE_TIMEOUT_S:
            self.drop_escape()
            return None
        if self._in_manoeuvre:
            if self._clock_s - self._manoeuvre_since_s > MANOEUVRE_TIMEOUT_S:
                self._manoeuvre_retry_s = self._clock_s + MANOEUVRE_RETRY_S
                self.drop_escape()
                return None
            return self._run_manoeuvre_step(pose, dt_s, local)
        reason = f"escape: {escape.describe()}"
        # closer to the points than the margin (leaving a contact): the manoeuvre was
        # searched footprint by footprint; it goes on while the clearance keeps growing
        here = float(footprint_clearance(local, np.array([pose]), self.perimeter)[0])
        leaving = here < cfg.collision_margin_m
        if leaving and here < self._escape_clear - ESCAPE_BACKSLIDE_M:
            self.drop_escape()
            return None
        self._escape_clear = max(self._escape_clear, here)
        if self._escape_leg_from is None:
            error = wrap(escape.yaw_rad - pose[2])
            if abs(error) > cfg.rotate_done_rad / 2:
                step = math.copysign(min(abs(error), TURN_CONTINUE_RAD), error)
                centre = float(local.clearance_exact(np.array(pose[:2]))[0])
                if not can_turn_in_place(
                    local, pose, cfg, pose[2] + step, self.perimeter, centre, cfg.collision_margin_m
                ):
                    self.drop_escape()
                    return None
                turn = self._turn(error, "rotate", dt_s, self._turn_limit(step, centre))
                return Command(turn.v_m_s, turn.w_rad_s, turn.mode, reason)
            self._escape_leg_from = (pose[0], pose[1])
        start = self._escape_leg_from
        left = abs(escape.leg_m) - math.hypot(pose[0] - start[0], pose[1] - start[1])
        if left <= ESCAPE_LEG_DONE_M:
            self.drop_escape()
            return None
        backwards = escape.leg_m < 0
        top = cfg.reverse_speed_m_s if backwards else cfg.max_speed_m_s
        speed = min(cfg.min_speed_m_s + 0.5 * left, top)
        mode = "reverse" if backwards else "follow"
        ahead = -1.0 if backwards else 1.0
        if leaving:
            slow = -cfg.min_speed_m_s if backwards else cfg.min_speed_m_s
            out = self._out(slow, 0.0, mode, dt_s)
            self.mode = mode
            return Command(out.v_m_s, out.w_rad_s, mode, reason)
        drive = self._arc_motion(
            pose, -speed if backwards else speed, ahead, 0.0, 1.0, left, local, dt_s, mode
        )
        if drive.mode == "blocked":
            self.drop_escape()
            return None
        return Command(drive.v_m_s, drive.w_rad_s, drive.mode, reason)

    def _follow(
        self,
        pose: tuple[float, float, float],
        velocity: tuple[float, float],
        dt_s: float,
        local: Costmap | None,
        reverse_allowed: bool,
        turn_first: bool,
    ) -> Command:
        """Regulated pure pursuit with in-place turns (steps 1-7 of the module doc)."""
        cfg = self.config
        if not len(self.path):
            return self._out(0.0, 0.0, "idle", dt_s)
        self._update_index(pose)
        goal = self.path[-1] if self.goal_xy is None else self.goal_xy
        to_goal = math.hypot(goal[0] - pose[0], goal[1] - pose[1])
        remaining = self.remaining_m(pose)
        if self.mode in ("arrived", "align") or (
            to_goal <= cfg.xy_goal_tolerance_m and remaining <= cfg.xy_goal_tolerance_m + 0.1
        ):
            return self._finish(pose, dt_s, local)
        if local is not None and to_goal < cfg.lookahead_min_m + cfg.xy_goal_tolerance_m:
            final = self._final_approach(pose, goal, remaining, local, dt_s, reverse_allowed)
            if final is not None:
                return final
        speed_for_look = abs(velocity[0])
        if self.mode == "reverse":
            speed_for_look = max(speed_for_look, REVERSE_LOOKAHEAD_M / self.config.lookahead_time_s)
        target = self._target(pose, speed_for_look)
        dx, dy = target[0] - pose[0], target[1] - pose[1]
        c, s = math.cos(pose[2]), math.sin(pose[2])
        tx, ty = c * dx + s * dy, -s * dx + c * dy
        dist = math.hypot(tx, ty)
        heading_error = math.atan2(ty, tx) if dist > 1e-6 else 0.0
        rotate_above = cfg.rotate_done_rad if turn_first else cfg.rotate_heading_rad
        want_turn = abs(heading_error) > rotate_above or (
            self.mode == "rotate" and abs(heading_error) > cfg.rotate_done_rad
        )
        if local is None:
            return self._out(0.0, 0.0, "blocked", dt_s, "no local costmap: not moving blind")
        if want_turn or self.mode == "unwind":
            centre = float(local.clearance_exact(np.array(pose[:2]))[0])
            if self.mode == "rotate":
                # a turn under way needs the plain margin for its next step only
                step = math.copysign(min(abs(heading_error), TURN_CONTINUE_RAD), heading_error)
                if can_turn_in_place(
                    local, pose, cfg, pose[2] + step, self.perimeter, centre, cfg.collision_margin_m
                ):
                    return self._turn(heading_error, "rotate", dt_s, self._turn_limit(step, centre))
                self.mode = "unwind"  # blocked half-way: back the way it came (swept just now)
            if self.mode == "unwind":
                back = wrap(self._turn_origin - pose[2])
                if abs(back) > cfg.rotate_done_rad:
                    # back over the headings the body has just swept: that space held the
                    # robot a moment ago, so new laser points in it (seen at the turn's new
                    # angles, noise in front of the walls) do not stop the unwinding; slow,
                    # as the margin is unknown
                    return self._turn(back, "unwind", dt_s, MIN_TURN_RATE_RAD_S * 1.5)
                self._no_turn_xy = (pose[0], pose[1])  # this turn does not fit here
                self.mode = "blocked"
            near_failed = math.hypot(pose[0] - self._no_turn_xy[0], pose[1] - self._no_turn_xy[1])
            if (
                want_turn
                and near_failed > NO_TURN_RADIUS_M
                and can_turn_in_place(
                    local, pose, cfg, pose[2] + heading_error, self.perimeter, centre
                )
            ):
                self._turn_origin = pose[2]
                step = heading_error
                return self._turn(heading_error, "rotate", dt_s, self._turn_limit(step, centre))
            if want_turn and abs(heading_error) > math.pi / 2:
                if not reverse_allowed:
                    return self._stop(
                        dt_s,
                        "the path is behind, the robot cannot turn here, and the floor behind "
                        "was never driven over",
                        needs_turn=True,
                    )
                return self._arc_motion(
                    pose, -cfg.reverse_speed_m_s, tx, ty, dist, remaining, local, dt_s, "reverse"
                )
        if self.mode == "reverse" and abs(heading_error) > math.pi / 2 - 0.2 and reverse_allowed:
            return self._arc_motion(
                pose, -cfg.reverse_speed_m_s, tx, ty, dist, remaining, local, dt_s, "reverse"
            )
        here = float(footprint_clearance(local, np.array([pose]), self.perimeter)[0])
        speed = self._forward_speed(heading_error, remaining, here)
        command = self._arc_motion(pose, speed, tx, ty, dist, remaining, local, dt_s, "follow")
        if command.mode == "blocked" and abs(heading_error) > cfg.rotate_done_rad:
            # the arc does not fit (skewed in a narrow duct): straighten up on the spot
            centre = float(local.clearance_exact(np.array(pose[:2]))[0])
            small = cfg.collision_margin_m  # a small turn: little slip drift to allow for
            if can_turn_in_place(
                local, pose, cfg, pose[2] + heading_error, self.perimeter, centre, small
            ):
                self._turn_origin = pose[2]
                limit = self._turn_limit(heading_error, centre)
                return self._turn(heading_error, "rotate", dt_s, limit)
            if abs(heading_error) > cfg.rotate_heading_rad / 2:
                return Command(command.v_m_s, command.w_rad_s, command.mode, command.reason, True)
        return command

    # -- pieces -----------------------------------------------------------------------

    def _update_index(self, pose: tuple[float, float, float]) -> None:
        path = self.path
        if self.index < 0:
            d = np.hypot(path[:, 0] - pose[0], path[:, 1] - pose[1])
            self.index = int(np.argmin(d))
            return
        stop = int(
            np.searchsorted(
                self._arc, self._arc[self.index] + self.config.path_search_ahead_m, side="right"
            )
        )
        window = path[self.index : max(stop, self.index + 1)]
        d = np.hypot(window[:, 0] - pose[0], window[:, 1] - pose[1])
        self.index += int(np.argmin(d))

    def _target(self, pose: tuple[float, float, float], speed: float) -> FloatArray:
        cfg = self.config
        look = min(max(speed * cfg.lookahead_time_s, cfg.lookahead_min_m), cfg.lookahead_max_m)
        i = self.index
        end = int(np.searchsorted(self._arc, self._arc[i] + look, side="left"))
        end = min(end, len(self.path) - 1)
        corners = np.flatnonzero(self._corner[i + 1 : end + 1]) + i + 1
        for k in corners:
            if (
                math.hypot(self.path[k, 0] - pose[0], self.path[k, 1] - pose[1])
                > cfg.corner_reached_m
            ):
                return self.path[k]
        if end <= i:
            return self.path[min(i + 1, len(self.path) - 1)]
        # interpolate on the segment that crosses the lookahead distance
        s_target = self._arc[i] + look
        if s_target >= self._arc[-1]:
            return self.path[-1]
        a, b = self.path[end - 1], self.path[end]
        seg = self._arc[end] - self._arc[end - 1]
        t = 0.0 if seg <= 0 else (s_target - self._arc[end - 1]) / seg
        return a + (b - a) * min(max(t, 0.0), 1.0)

    def _forward_speed(
        self, heading_error: float, remaining: float, body_clearance: float
    ) -> float:
        cfg = self.config
        v = cfg.max_speed_m_s
        v *= max(0.2, 1.0 - abs(heading_error) / cfg.rotate_heading_rad * 0.8)
        if cfg.slow_clearance_m > 0.0:
            span = cfg.max_speed_m_s - cfg.min_speed_m_s
            v = min(v, cfg.min_speed_m_s + span * max(body_clearance, 0.0) / cfg.slow_clearance_m)
        if remaining < cfg.approach_distance_m:
            v = min(
                v, max(cfg.min_speed_m_s, cfg.max_speed_m_s * remaining / cfg.approach_distance_m)
            )
        return max(min(v, cfg.max_speed_m_s), cfg.min_speed_m_s)

    def _arc_motion(
        self,
        pose: tuple[float, float, float],
        speed: float,
        tx: float,
        ty: float,
        dist: float,
        remaining: float,
        local: Costmap,
        dt_s: float,
        mode: str,
    ) -> Command:
        cfg = self.config
        curvature = 2.0 * ty / (dist * dist) if dist > 1e-6 else 0.0
        if mode == "reverse":  # backing up swings the front out: gentle arcs only
            curvature = min(max(curvature, -REVERSE_MAX_CURVATURE), REVERSE_MAX_CURVATURE)
        v = speed
        if mode == "reverse" and remaining < cfg.approach_distance_m:
            slow = cfg.reverse_speed_m_s * remaining / cfg.approach_distance_m
            v = -max(cfg.min_speed_m_s, min(abs(v), slow))
        w = v * curvature
        if abs(w) > cfg.max_turn_rate_rad_s:
            w = math.copysign(cfg.max_turn_rate_rad_s, w)
            v = w / curvature
        # the arc at full speed, else half, else quarter (each rolled out only when the
        # faster one would come too near)
        for k in (1.0, 0.5, 0.25):
            poses = rollout(pose, v * k, w * k, self._rollout_times)
            if footprint_clearance(local, poses, self.perimeter).min() >= cfg.collision_margin_m:
                self.mode = mode
                return self._out(v * k, w * k, mode, dt_s)
        return self._stop(
            dt_s, f"obstacle ahead: body clearance would fall below {cfg.collision_margin_m:.3f} m"
        )

    def _stop(self, dt_s: float, reason: str, needs_turn: bool = False) -> Command:
        self.mode = "blocked"
        out = self._out(0.0, 0.0, "blocked", dt_s, reason)
        return Command(out.v_m_s, out.w_rad_s, out.mode, out.reason, needs_turn)

    def _final_approach(
        self,
        pose: tuple[float, float, float],
        goal: npt.ArrayLike,
        remaining: float,
        local: Costmap,
        dt_s: float,
        reverse_allowed: bool,
    ) -> Command | None:
        """Next to the goal, pure pursuit's target swings wildly with every centimetre; if
        the goal lies nearly on the robot's heading line, creep straight onto it instead."""
        cfg = self.config
        g = np.asarray(goal, dtype=np.float64)
        dx, dy = g[0] - pose[0], g[1] - pose[1]
        c, s = math.cos(pose[2]), math.sin(pose[2])
        along, across = c * dx + s * dy, -s * dx + c * dy
        if abs(across) > 0.7 * cfg.xy_goal_tolerance_m or (along < 0.0 and not reverse_allowed):
            return None
        speed = min(
            cfg.min_speed_m_s + abs(along),
            cfg.reverse_speed_m_s if along < 0 else cfg.max_speed_m_s,
        )
        mode = "reverse" if along < 0 else "follow"
        v = math.copysign(speed, along)
        return self._arc_motion(
            pose, v, 1.0 if along >= 0 else -1.0, 0.0, 1.0, remaining, local, dt_s, mode
        )

    def _turn_limit(self, step: float, centre_clearance: float) -> float:
        """Turn rate allowed: full when the swept circle is clear, else slow enough to stop
        (at the turn acceleration limit, with some latency) within half the checked step."""
        cfg = self.config
        if centre_clearance >= cfg.circumscribed_radius_m + cfg.rotate_margin_m:
            return cfg.max_turn_rate_rad_s
        room = abs(step) / 2.0
        stop_rate = math.sqrt(2.0 * cfg.max_turn_accel_rad_s2 * room) * 0.7
        return max(MIN_TURN_RATE_RAD_S, min(cfg.max_turn_rate_rad_s, stop_rate))

    def _turn(
        self, heading_error: float, mode: str, dt_s: float, limit: float | None = None
    ) -> Command:
        cfg = self.config
        top = cfg.max_turn_rate_rad_s if limit is None else min(limit, cfg.max_turn_rate_rad_s)
        w = cfg.rotate_gain_per_s * heading_error
        w = math.copysign(min(max(abs(w), MIN_TURN_RATE_RAD_S), top), heading_error)
        # do not overshoot: stop turning when the remaining angle is smaller than a step
        if abs(heading_error) < abs(w) * dt_s:
            w = heading_error / max(dt_s, 1e-3)
        self.mode = mode
        return self._out(0.0, w, mode, dt_s)

    def _finish(
        self, pose: tuple[float, float, float], dt_s: float, local: Costmap | None
    ) -> Command:
        cfg = self.config
        if self.goal_yaw is None:
            self.mode = "arrived"
            return self._out(0.0, 0.0, "arrived", dt_s)
        error = wrap(self.goal_yaw - pose[2])
        if abs(error) <= cfg.yaw_goal_tolerance_rad and (
            self.mode != "align"
            or abs(error) <= cfg.yaw_goal_tolerance_rad / 2
            or abs(self._last[1]) < 0.05
        ):
            self.mode = "arrived"
            return self._out(0.0, 0.0, "arrived", dt_s)
        if not can_turn_in_place(local, pose, cfg, self.goal_yaw, self.perimeter):
            if not self.heading_required:
                self.mode = "arrived"
                return self._out(
                    0.0, 0.0, "arrived", dt_s, "goal reached; no room here to turn to its heading"
                )
            self.mode = "blocked"
            return self._out(
                0.0, 0.0, "blocked", dt_s, "cannot turn in place to the goal heading here"
            )
        return self._turn(error, "align", dt_s)

    def _out(self, v: float, w: float, mode: str, dt_s: float, reason: str = "") -> Command:
        cfg = self.config
        lv, lw = self._last
        dv = cfg.max_accel_m_s2 * max(dt_s, 0.0)
        dw = cfg.max_turn_accel_rad_s2 * max(dt_s, 0.0)
        v = min(max(v, lv - dv), lv + dv)
        w = min(max(w, lw - dw), lw + dw)
        v = min(max(v, -cfg.max_speed_m_s), cfg.max_speed_m_s)
        w = min(max(w, -cfg.max_turn_rate_rad_s), cfg.max_turn_rate_rad_s)
        self._last = (v, w)
        return Command(v, w, mode, reason)


def sharp_corners(path_xy: FloatArray, sharp_rad: float, span: int = 2) -> npt.NDArray[np.bool_]:
    """Path points where the path turns more than ``sharp_rad`` over +-``span`` points;
    each run of such points is reduced to its sharpest point."""
    n = len(path_xy)
    out = np.zeros(n, dtype=bool)
    if n < 2 * span + 1:
        return out
    before = path_xy[span:-span] - path_xy[: -2 * span]
    after = path_xy[2 * span :] - path_xy[span:-span]
    h0 = np.arctan2(before[:, 1], before[:, 0])
    h1 = np.arctan2(after[:, 1], after[:, 0])
    turn = np.abs((h1 - h0 + np.pi) % (2 * np.pi) - np.pi)
    sharp = turn > sharp_rad
    if not sharp.any():
        return out
    # runs of consecutive sharp points -> their sharpest member
    idx = np.flatnonzero(sharp)
    breaks = np.flatnonzero(np.diff(idx) > 1) + 1
    for run in np.split(idx, breaks):
        out[span + run[int(np.argmax(turn[run]))]] = True
    return out
