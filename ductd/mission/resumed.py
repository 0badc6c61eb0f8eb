"""What the mission remembers across a restart of the daemon, beside the map.

The SLAM state (``ductd/slam/statefile.py``) carries the map and the trajectory; the
mission's own memory would otherwise start empty, and two parts of it are about safety:

- **the hazards found** (holes, bars, bumps, dead ends): saved with the pose every half
  second (``MappingTask.hazard_source``); a resumed mission marks them again in the
  navigator's hazard layer, tells the explorer, and lists them in its record, so a
  trapdoor found before the crash is still avoided after it;
- **the floor driven over**: the navigator backs up only over floor the robot has
  driven on (the arm senses holes ahead only). A resumed mission marks the footprint
  along the restored trajectory and the poses the pose file carries since (the floor
  driven in the last seconds before the end), so it may still back out of a duct too
  narrow to turn in.

The explorer's own state (branch stacks) is not carried over: it starts again from the
restored map, which holds everything explored so far.
"""

from __future__ import annotations

import math

import numpy as np

from ..tasks.mapping import MappingTask
from ..tasks.mission import MissionTask
from .outputs import Hazard

#: Along the restored trajectory a footprint is marked every this far (or this turn).
FOOTPRINT_STEP_M = 0.025
FOOTPRINT_STEP_RAD = 0.1
#: Hazard kinds of the mission's record that the navigator avoids (as ``contact``: bumps).
NAV_KINDS = {"hole": "hole", "bar": "bar", "bump": "contact", "wall": "contact"}


def remember_across_restarts(task: MissionTask, mapping: MappingTask, now_s: float) -> None:
    """Save the mission's hazards with the pose from now on; after a restart
    (``mapping.resume``), restore the hazards and the driven floor first."""
    if mapping.resume is not None:
        restore_driven_floor(task, mapping)
        for kind, x, y, detail in mapping.resume.facts.hazards:
            restore_hazard(task, now_s, kind, x, y, detail)
    mapping.hazard_source = lambda: [(h.kind, h.x_m, h.y_m, h.detail) for h in task.record.hazards]


def restore_driven_floor(task: MissionTask, mapping: MappingTask) -> int:
    """The footprint along the restored trajectory (and the poses since, from the pose
    file) as driven floor; how many poses were marked."""
    assert mapping.resume is not None
    poses = np.vstack([mapping.slam.trajectory()[1], mapping.resume.facts.recent_poses])
    cfg = task.navigator.config
    last: np.ndarray | None = None
    marked = 0
    for pose in poses:
        if last is not None and (
            math.hypot(*(pose[:2] - last[:2])) < FOOTPRINT_STEP_M
            and abs(math.remainder(float(pose[2] - last[2]), math.tau)) < FOOTPRINT_STEP_RAD
        ):
            continue
        task.navigator.driven.add_footprint(
            (float(pose[0]), float(pose[1]), float(pose[2])),
            cfg.footprint_front_m,
            cfg.footprint_rear_m,
            cfg.footprint_half_width_m,
        )
        last, marked = pose, marked + 1
    return marked


def restore_hazard(
    task: MissionTask, now_s: float, kind: str, x: float, y: float, detail: str
) -> None:
    """One hazard of the run that died: in the record, the navigator, the explorer."""
    task.record.hazards.append(Hazard(kind, x, y, now_s, detail))
    if kind in NAV_KINDS:
        task.navigator.mark_hazard(now_s, NAV_KINDS[kind], (x, y))
        task.explorer.report_hazard("bump" if kind == "wall" else kind, x, y)
    elif kind == "dead_end":
        task.record.dead_ends += 1
        task.explorer.report_dead_end(x, y, detail or "dead end (before a restart)")
