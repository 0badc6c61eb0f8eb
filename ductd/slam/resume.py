"""Resuming a run after a restart: which run, from what, and where the robot is now.

The robot is alone in a duct: when the daemon dies (a crash, the watchdog, SIGKILL)
systemd starts it again, and it must carry on in the *same* map frame (the start pose,
the way home), not start a new map where it stands.

**From what.** ``load_resume_point`` reads a run folder's SLAM state
(``ductd/slam/statefile.py``: the live map, keyframes, pose graph, trajectory) and the
pose file written every half second. Anything wrong with them (missing, truncated,
corrupt, another version, NaN, a grid of another resolution) is a ``ResumeError``
naming the file and the fault, and the daemon refuses to start on that run rather
than map a new frame over it. A run that ended (``run-end.json`` written by ``ductd
run`` when it stops cleanly, ``report.json`` by ``ductd sim``) or whose mission had
ended (its outcome is in the files) is not resumed either.

**Which run** (``ductd run --resume`` with no folder, the systemd restart path):
``find_run_to_resume`` takes the newest run folder under the runs folder that holds a
state or pose file written *in this boot* (the kernel's boot id in the files; for a
file too damaged to say, its modification time against the boot's start) and has not
ended. A power cycle is a new boot: the robot may have been carried elsewhere, so
nothing is resumed without an explicit ``--resume RUN_DIR``.

**Where the robot is now.** The saved pose is a moment to a snapshot period old, and the
robot may have moved since (it stops when the daemon dies: the motors are zeroed). So
``relocalise`` matches the first scan against the restored map with the loop closure's
own tools: ``correlative_search`` over a window around the saved pose (every pose of
the window scored: +-1 m and +-34° around a state file's pose; around the pose file's,
what the robot can have done in the half second since, +-0.3 m and +-29°), refined by
``match_scan``. It accepts a match only with a high
score, the refinement near the search's best pose, and no other place fitting as well
across the duct (the search response's spread over the window, Olson 2009, as loop
closure judges ambiguity). Which directions the scan pins is the refined match's own
information (the matcher gives none along what a scan leaves free: the position along
a featureless duct, the heading when every wall point is close to the robot), and
along the duct a ridge of the search's response that the match does not pin near the
saved pose counts as free too. One free direction (``min_pinned``) is accepted only
when the saved pose is the pose file (about half a second of driving old): the saved
pose stands along it (``free_sd_m``, ``free_sd_rad``), the match is refined again from
there with the matcher keeping it, and the scan must fit there about as well as at its
own best pose (``max_score_drop``). The pose must also lie within the window, and
a match started at the saved pose itself must land on the same place (along what the
scan pins) or fit clearly worse: two places that fit as well are refused, however
sharp each looks. Otherwise the match is refused and the motors stay stopped.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import numpy.typing as npt

from .grid import GridConfig, OccupancyGrid
from .matcher import DistanceField, correlative_search, match_scan
from .pipeline import SlamConfig
from .statefile import (
    POSE_NAME,
    STATE_NAME,
    RunFacts,
    SlamSnapshot,
    SnapshotError,
    boot_identity,
    load_pose,
    load_state,
    read_state_facts,
)

FloatArray = npt.NDArray[np.float64]

#: Files that say a run ended: ``ductd run`` stopping cleanly, ``ductd sim``'s report.
RUN_END_NAME = "run-end.json"
END_MARKERS = (RUN_END_NAME, "report.json")


class ResumeError(Exception):
    """A run that cannot be resumed, and why (a message for the operator)."""


class NothingToResume(ResumeError):
    """The run ended (cleanly, or its mission did): a restart starts a new one."""


@dataclass(frozen=True)
class ResumePoint:
    """A loaded run to carry on: its SLAM state and where to look for the robot."""

    run_dir: Path
    snapshot: SlamSnapshot
    facts: RunFacts  # the newest of the pose file and the state file
    centre_from: str  # which file ``facts`` came from
    fresh: bool  # ``facts`` is the pose file: about half a second of motion old

    @property
    def centre(self) -> FloatArray:
        return self.facts.pose

    def describe(self) -> str:
        slam = self.snapshot.slam
        x, y, yaw = self.centre
        return (
            f"{self.run_dir}: {len(slam.keyframes)} keyframes, {len(slam.scan_stamps)} scans, "
            f"{self.snapshot.map_grid.tile_count} map tiles; last pose ({x:.2f}, {y:.2f}, "
            f"{math.degrees(yaw):.0f}°) from {self.centre_from}"
        )


def _newer(a: RunFacts, b: RunFacts) -> bool:
    """Whether ``a`` was written after ``b`` (the boot clock when both have it: the
    daemon's own clock restarts with a simulated process)."""
    if a.boot_id and a.boot_id == b.boot_id and math.isfinite(a.boottime_s + b.boottime_s):
        return a.boottime_s > b.boottime_s
    return a.stamp_s > b.stamp_s


def load_resume_point(run_dir: Path | str, grid_config: GridConfig) -> ResumePoint:
    """The run in ``run_dir``, checked (see the module doc); ``ResumeError`` if not."""
    folder = Path(run_dir)
    if not folder.is_dir():
        raise ResumeError(f"{folder}: no such run folder")
    for marker in END_MARKERS:
        if (folder / marker).exists():
            raise NothingToResume(f"{folder}: the run ended ({marker} is there): nothing to resume")
    try:
        snapshot = load_state(folder, grid_config)
        pose = load_pose(folder)
    except SnapshotError as exc:
        raise ResumeError(f"cannot resume: {exc}") from None
    facts, source, fresh = snapshot.facts, STATE_NAME, False
    if pose is not None and not _newer(facts, pose):
        facts, source, fresh = pose, POSE_NAME, True
    if facts.mission_outcome:
        raise NothingToResume(
            f"{folder}: the mission had ended ({facts.mission_outcome}): nothing to resume"
        )
    return ResumePoint(folder, snapshot, facts, source, fresh)


@dataclass(frozen=True)
class Candidate:
    run_dir: Path
    boottime_s: float  # when its newest state file was written, seconds since boot


def find_run_to_resume(runs_dir: Path | str) -> tuple[Path | None, list[str]]:
    """The run folder to resume after a restart in this boot (see the module doc), or
    ``None``; and a line per folder passed over, saying why."""
    boot_id, now_boot_s = boot_identity()
    notes: list[str] = []
    if not boot_id or not math.isfinite(now_boot_s):
        return None, ["no boot id on this system: nothing is resumed without --resume RUN_DIR"]
    boot_start_unix = time.time() - now_boot_s
    best: Candidate | None = None
    root = Path(runs_dir)
    for folder in sorted(p for p in root.iterdir() if p.is_dir()) if root.is_dir() else []:
        files = [folder / name for name in (STATE_NAME, POSE_NAME) if (folder / name).exists()]
        if not files:
            continue
        ended = [m for m in END_MARKERS if (folder / m).exists()]
        if ended:
            continue
        try:
            facts = _newest_facts(folder)
            this_boot = facts.boot_id == boot_id
            written = facts.boottime_s
        except SnapshotError:
            # too damaged to say: judged by the file's time; loading it will say what is wrong
            mtime = max(f.stat().st_mtime for f in files)
            this_boot, written = mtime >= boot_start_unix, mtime - boot_start_unix
        if not this_boot:
            notes.append(f"{folder}: written before this boot, not resumed")
            continue
        if best is None or written > best.boottime_s:
            best = Candidate(folder, written)
    return (best.run_dir if best is not None else None), notes


def _newest_facts(folder: Path) -> RunFacts:
    state = read_state_facts(folder) if (folder / STATE_NAME).exists() else None
    pose = load_pose(folder)
    if state is None:
        assert pose is not None
        return pose
    return pose if pose is not None and not _newer(state, pose) else state


# -- relocalisation ----------------------------------------------------------------------


@dataclass(frozen=True)
class RelocaliseConfig:
    """How hard to look for the robot after a restart, and what counts as found."""

    half_xy_m: float = 1.0  # search window around a state file's pose, either way
    half_theta_rad: float = 0.6
    # around a pose file's pose (half a second old): what the robot can do in that time
    fresh_half_xy_m: float = 0.30
    fresh_half_theta_rad: float = 0.50
    min_score: float = 0.55  # fraction of scan points on a mapped wall (as loop closure)
    max_refine_m: float = 0.20  # refinement this far from the search's best: not one peak
    # the search response's spread (sd) across the duct, at most (wider: another pose
    # fits as well); along it, wider is a ridge (a featureless duct, a far end wall)
    max_search_sd_m: float = 0.10
    # with a fresh pose file, what the scan leaves free is the file's, with this
    # uncertainty (half a second at 0.10 m/s, and the stop; a slow turn)
    free_sd_m: float = 0.15
    free_sd_rad: float = 0.03
    # with the saved pose along a free direction the scan must fit about as well as at
    # its own best pose: a score this much lower says the saved pose is wrong there
    max_score_drop: float = 0.10
    # two fits farther apart than this (along what the scan pins): two places
    same_place_m: float = 0.10
    same_place_rad: float = 0.05
    # at most one direction may come from the pose file: the scan pins the others
    min_pinned: int = 2
    attempts: int = 3  # scans tried before giving up


@dataclass(frozen=True)
class Relocalisation:
    ok: bool
    pose: FloatArray  # (3,) map frame: the match (ok) or the saved pose
    covariance: FloatArray  # (3, 3)
    score: float
    pinned: int  # directions the match pins (3: all; 2: free along a duct)
    reason: str  # what was found or why it was refused

    def moved_from(self, centre: FloatArray) -> tuple[float, float]:
        """Distance (m) and turn (rad) from ``centre``."""
        turn = math.remainder(float(self.pose[2] - centre[2]), math.tau)
        return math.hypot(*(self.pose[:2] - centre[:2])), turn


def relocalise(
    grid: OccupancyGrid,
    points_xy: FloatArray,
    centre: FloatArray,
    slam: SlamConfig,
    config: RelocaliseConfig | None = None,
    *,
    along_free_ok: bool = False,
    saved_covariance: FloatArray | None = None,
) -> Relocalisation:
    """Where a scan (robot-frame end points) lies in ``grid`` around ``centre`` (see the
    module doc); ``along_free_ok``: ``centre`` is recent enough to stand in along a
    direction the scan leaves free; ``saved_covariance``: its covariance (3, 3)."""
    cfg = config or RelocaliseConfig()
    centre = np.asarray(centre, dtype=np.float64).reshape(3)
    if saved_covariance is None:
        saved_covariance = np.zeros((3, 3))
    pts = np.asarray(points_xy, dtype=np.float64).reshape(-1, 2)

    def refused(why: str, score: float = 0.0) -> Relocalisation:
        return Relocalisation(False, centre.copy(), np.diag([1.0, 1.0, 1.0]), score, 0, why)

    if pts.shape[0] < slam.min_points:
        return refused(f"the scan has {pts.shape[0]} usable points (< {slam.min_points})")
    half_xy, half_theta = (
        (cfg.fresh_half_xy_m, cfg.fresh_half_theta_rad)
        if along_free_ok
        else (cfg.half_xy_m, cfg.half_theta_rad)
    )
    half = slam.max_range_m + half_xy + slam.field_margin_m
    field = DistanceField.from_window(grid.window_around(centre[:2], half), slam.matcher)
    if not field.wall_count:
        return refused("no mapped walls around the saved pose")
    window = replace(slam.loop_search, half_xy_m=half_xy, half_theta_rad=half_theta)
    found = correlative_search(field, pts, centre, window)
    refined = match_scan(field, pts, found.pose, np.diag([1.0, 1.0, 0.3]), slam.matcher)
    score = refined.score
    if score < cfg.min_score:
        return refused(f"the scan fits the map poorly (score {score:.2f} < {cfg.min_score})", score)
    if math.hypot(*(refined.pose[:2] - found.pose[:2])) > cfg.max_refine_m:
        return refused("the refined match left the search's best pose: no single peak", score)
    # which directions the scan pins: the refined match's information (its matcher gives
    # none along what the scan leaves free: the position along a featureless duct, the
    # heading when every wall point is near the robot) ...
    free = _null_directions(refined.information)
    # ... and whether another pose fits as well: the search's response spread over the
    # window (its translations; it is measured at one angle step either side only)
    eigval, eigvec = np.linalg.eigh(0.5 * (found.covariance[:2, :2] + found.covariance[:2, :2].T))
    sd_across, sd_along = (math.sqrt(max(float(v), 0.0)) for v in eigval)
    along = np.array([eigvec[0, 1], eigvec[1, 1], 0.0])  # the widest translation
    if sd_across > cfg.max_search_sd_m:
        return refused(f"another pose fits as well (search spread {sd_across:.2f} m)", score)
    ridge = sd_along > cfg.max_search_sd_m
    if not along_free_ok and (ridge or free.shape[1]):
        return refused(
            f"the scan leaves {_what_free(free, ridge)} open, and the saved pose is a whole "
            "snapshot period old",
            score,
        )
    near = math.hypot(*(refined.pose[:2] - centre[:2])) <= cfg.fresh_half_xy_m
    rest = along - free @ (free.T @ along)  # of the ridge, what the match pins
    if ridge and not near and float(np.hypot(*rest[:2])) > 0.5:
        # along the duct a match far from the recent saved pose: the saved one stands
        free = np.column_stack([free, rest / np.linalg.norm(rest)])
    if 3 - free.shape[1] < cfg.min_pinned:
        return refused(f"the scan leaves {_what_free(free, ridge)} open", score)
    # the robot cannot be beyond the window, nor where a second place fits as well: the
    # match started at the saved pose itself must agree along what the scan pins (the
    # search's spread is measured near its best pose only)
    offset = refined.pose - centre
    offset[2] = math.remainder(float(offset[2]), math.tau)
    offset -= free @ (free.T @ offset)  # (along the free directions: the saved pose's)
    if math.hypot(offset[0], offset[1]) > half_xy or abs(offset[2]) > half_theta:
        return refused(
            f"the best fit is {math.hypot(offset[0], offset[1]):.2f} m and "
            f"{math.degrees(abs(offset[2])):.0f}° from the saved pose: farther than the robot "
            "can have gone",
            score,
        )
    local = match_scan(field, pts, centre, np.diag([1.0, 1.0, 0.3]), slam.matcher)
    apart = local.pose - refined.pose
    apart[2] = math.remainder(float(apart[2]), math.tau)
    apart -= free @ (free.T @ apart)
    if (
        math.hypot(apart[0], apart[1]) > cfg.same_place_m or abs(apart[2]) > cfg.same_place_rad
    ) and local.score >= score - cfg.max_score_drop:
        return refused(
            f"the scan fits two places {math.hypot(apart[0], apart[1]):.2f} m and "
            f"{math.degrees(abs(apart[2])):.0f}° apart (scores {score:.2f}, {local.score:.2f})",
            score,
        )
    pose = refined.pose
    if free.shape[1]:
        # the saved pose (recent) along the free directions, the scan along the rest: a
        # second refinement from there keeps the free ones (as the matcher does)
        offset = centre - pose
        offset[2] = math.remainder(float(offset[2]), math.tau)
        seed = pose + free @ (free.T @ offset)
        again = match_scan(field, pts, seed, np.diag([1.0, 1.0, 0.3]), slam.matcher)
        pose = _keep(seed, again.pose, free)
        if again.score < max(cfg.min_score, score - cfg.max_score_drop):
            return refused(
                f"with the saved pose along {_what_free(free, False)} the scan fits worse "
                f"(score {again.score:.2f}, {score:.2f} at its own best)",
                again.score,
            )
        score = again.score
    cov = _covariance(refined.information, free, saved_covariance, cfg)
    pinned = 3 - free.shape[1]
    what = "every direction" if pinned == 3 else f"all but {_what_free(free, False)}"
    return Relocalisation(True, pose, cov, score, pinned, f"score {score:.2f}, pins {what}")


def _null_directions(info: FloatArray) -> FloatArray:
    """Unit pose-space directions (3, k) along which ``info`` has no information."""
    eigval, eigvec = np.linalg.eigh(0.5 * (info + info.T))
    null = eigval <= 1e-9 * max(float(eigval.max()), 1e-300)
    return np.asarray(eigvec[:, null], dtype=np.float64)


def _keep(seed: FloatArray, pose: FloatArray, free: FloatArray) -> FloatArray:
    """``pose`` with its components along ``free`` put back to ``seed``'s."""
    offset = seed - pose
    offset[2] = math.remainder(float(offset[2]), math.tau)
    out = pose + free @ (free.T @ offset)
    out[2] = math.remainder(float(out[2]), math.tau)
    return np.asarray(out, dtype=np.float64)


def _what_free(free: FloatArray, ridge: bool) -> str:
    parts = []
    if ridge or np.any(np.hypot(free[0], free[1]) > 0.5):
        parts.append("the position along the duct")
    if np.any(np.abs(free[2]) > 0.5):
        parts.append("the heading")
    return " and ".join(parts) or "a direction"


def _covariance(
    info: FloatArray, free: FloatArray, saved: FloatArray, cfg: RelocaliseConfig
) -> FloatArray:
    """The match's covariance (pseudo-inverse of ``info``), plus along each direction
    taken from the saved pose: a heading, the saved heading's variance and
    ``free_sd_rad``; a translation, ``free_sd_m`` along it. Each on its own axis (no
    correlation with the pinned directions: an update of those must not turn the
    heading). Floored at a centimetre and half a degree (the matcher counts correlated
    points as independent)."""
    eigval, eigvec = np.linalg.eigh(0.5 * (info + info.T))
    keep = eigval > 1e-9 * max(float(eigval.max()), 1e-300)
    cov = (eigvec[:, keep] / eigval[keep]) @ eigvec[:, keep].T
    for n in free.T:
        if abs(n[2]) > math.hypot(n[0], n[1]):
            cov[2, 2] += float(saved[2, 2]) + cfg.free_sd_rad**2
        else:
            t = np.array([n[0], n[1], 0.0]) / math.hypot(n[0], n[1])
            cov = cov + cfg.free_sd_m**2 * np.outer(t, t)
    cov = cov + np.diag([0.01**2, 0.01**2, math.radians(0.5) ** 2])
    return np.asarray(0.5 * (cov + cov.T), dtype=np.float64)
