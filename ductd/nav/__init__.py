"""Navigation in narrow ducts: costmaps, planner, path follower, recovery, Navigator.

Pure synchronous code over numpy: no Zenoh, no asyncio, no clock reads (time is passed
in). A task shell feeds a ``Navigator`` and publishes its ``NavOutput``::

    nav = Navigator(NavConfig.for_robot(robot_config))
    nav.update_map(slam_grid, now_s)                  # throttled inside; full=True after a
                                                      # loop closure
    nav.add_scan(now_s, scan_end_points(ranges, angles, laser_pose), robot_xy, laser_xy)
    nav.report_arm(now_s, tip_xy, floor_range_m=..., bumper_pressed=..., ceiling_range_m=...)
    reply = nav.set_goal(x, y, yaw=None)              # GoalReply(accepted, reason, goal)
    out = nav.step(now_s, (x, y, yaw), (v, w))        # NavOutput: v_m_s, w_rad_s, arm,
                                                      # status, reason, path_xy, ...

Modules: ``config`` (NavConfig), ``costmap`` (Costmap, HazardLayer, GlobalCostmap,
LocalCostmap, MapPatch, DrivenFloor, scan_end_points), ``planner`` (GridPlanner,
path_blocked, centre_path, shortest_path_length_m), ``controller`` (PathFollower),
``recovery`` (ProgressChecker, RotateRecovery, DeadEndRecovery, RecoverySequence),
``navigator`` (Navigator, NavOutput, GoalReply).
"""

from .config import NavConfig
from .costmap import Costmap, HazardLayer, MapPatch, scan_end_points
from .navigator import GoalReply, Navigator, NavOutput

__all__ = [
    "Costmap",
    "GoalReply",
    "HazardLayer",
    "MapPatch",
    "NavConfig",
    "NavOutput",
    "Navigator",
    "scan_end_points",
]
