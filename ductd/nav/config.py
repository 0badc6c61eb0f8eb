"""Navigation settings: one pydantic model, ``NavConfig``, with the robot's defaults.

The defaults are the robot of DESIGN.md (footprint 0.22 m x 0.16 m around the axle centre,
peak speed 0.10 m/s, turn rate 1 rad/s) in 0.25-0.60 m ducts. ``NavConfig.for_robot``
takes the footprint and the motion limits from a ``RobotConfig`` so the two never disagree.
Every field has a unit in its name, a description and a constraint; unknown keys are refused.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

from pydantic import BaseModel, ConfigDict, Field, model_validator

if TYPE_CHECKING:
    from ..config import RobotConfig


class NavConfig(BaseModel):
    """``[nav]``: costmaps, planner, path follower, recovery."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    # -- footprint (base_link = axle centre, x forward) --------------------------------
    footprint_front_m: float = Field(
        0.11, gt=0.0, le=1.0, description="axle centre forward to the front edge"
    )
    footprint_rear_m: float = Field(
        0.11, gt=0.0, le=1.0, description="axle centre back to the rear edge"
    )
    footprint_half_width_m: float = Field(
        0.08, gt=0.0, le=0.5, description="half the body width: the inscribed radius"
    )

    # -- costmaps ------------------------------------------------------------------------
    resolution_m: float = Field(
        0.05, ge=0.01, le=0.10, description="global costmap cell size (the SLAM grid's)"
    )
    local_resolution_m: float = Field(
        0.025, ge=0.01, le=0.10, description="local rolling-window costmap cell size"
    )
    local_size_m: float = Field(
        6.0,
        ge=1.0,
        le=12.0,
        description=(
            "side of the rolling window of laser points kept around the robot: the walls "
            "behind it, which the 240 degree scanner never sees when it backs up, stay "
            "known for 3 m of reversing (with 3 m, a robot backing 2 m down a dead-end "
            "leg turned in the bend blind to the wall behind it)"
        ),
    )
    local_grid_size_m: float = Field(
        0.9,
        ge=0.6,
        le=12.0,
        description=(
            "side of the dense local clearance grid the path follower reads: its farthest "
            "look is an escape leg (0.15 m) plus the footprint's reach, under 0.3 m"
        ),
    )
    local_update_period_s: float = Field(
        0.2,
        ge=0.0,
        le=2.0,
        description=(
            "the local costmap takes the newest scan at most this often (the path "
            "follower still runs on every control step against it); 0: every scan. 0.2 "
            "is ROS's local costmap rate, and a percent of a core less than every scan"
        ),
    )
    local_history_s: float = Field(
        120.0,
        ge=0.0,
        le=3600.0,
        description=(
            "laser end points older than this leave the local map (they also leave it when "
            "outside the window or seen through by a newer scan); long, because the 240 "
            "degree scanner never sees the wall behind a robot that stands still"
        ),
    )
    inflation_radius_m: float = Field(
        0.24,
        gt=0.0,
        le=2.0,
        description="distance from an obstacle beyond which a cell costs nothing",
    )
    cost_scaling_per_m: float = Field(
        14.0,
        gt=0.0,
        le=200.0,
        description="exponential decay rate of the inflation cost beyond the inscribed radius",
    )
    plan_through_unknown: bool = Field(
        False, description="let paths cross unknown cells (otherwise they are not traversable)"
    )
    inflate_unknown: bool = Field(
        True,
        description=(
            "unknown cells are inflated like obstacles (a passage whose walls were never "
            "seen is not assumed wide); ignored with plan_through_unknown"
        ),
    )
    unknown_goal_snap_m: float = Field(
        0.30,
        ge=0.0,
        le=2.0,
        description=(
            "a goal in unknown space (an explorer's map-edge goal) is moved to the nearest "
            "traversable known cell within this distance"
        ),
    )
    start_escape_m: float = Field(
        0.15,
        ge=0.0,
        le=1.0,
        description="a start in lethal cost plans from the nearest free cell within this",
    )
    global_update_period_s: float = Field(
        2.0, ge=0.0, le=60.0, description="at most one global costmap refresh from the grid per"
    )
    global_update_window_m: float = Field(
        12.0,
        ge=2.0,
        le=100.0,
        description="side of the grid window read around the robot at each refresh",
    )
    global_full_refresh_s: float = Field(
        30.0, ge=1.0, le=3600.0, description="the whole grid is re-read at least this often"
    )

    # -- hazards ---------------------------------------------------------------------------
    hole_radius_m: float = Field(
        0.05, ge=0.0, le=0.5, description="lethal disc marked where the floor sensor sees a hole"
    )
    hole_spans_duct: bool = Field(
        True,
        description=(
            "a hole seen at the arm tip is marked across the duct, wall to wall (most "
            "trapdoors span the duct: the section becomes a dead end)"
        ),
    )
    contact_spans_duct: bool = Field(
        True,
        description=(
            "a bump or a low bar at the arm tip, or a bumper contact (not a laser-seen "
            "wall) met driving straight on, is marked across the duct, wall to wall, as "
            "holes are (bars hang across ducts and bumps lie across them: a single disc "
            "would send the robot round it, into the same obstacle a few centimetres aside)"
        ),
    )
    contact_radius_m: float = Field(
        0.06, ge=0.0, le=0.5, description="lethal disc marked at a bumper contact or low bar"
    )
    hazard_merge_m: float = Field(
        0.02, ge=0.0, le=0.5, description="a new mark this close to one of its kind is the same"
    )
    wall_contact_explain_m: float = Field(
        0.035,
        ge=0.0,
        le=0.2,
        description="a bumper contact this close to a laser-seen wall is that wall, not a hazard",
    )
    climb_height_m: float = Field(
        0.01, ge=0.0, le=0.1, description="floor bumps up to this height are driven over"
    )
    body_height_m: float = Field(
        0.10, gt=0.0, le=1.0, description="a bar lower than this (plus margin) blocks the body"
    )
    bar_margin_m: float = Field(
        0.01, ge=0.0, le=0.2, description="headroom wanted above the body under a bar"
    )

    # -- planner ---------------------------------------------------------------------------
    cost_weight: float = Field(
        0.3,
        ge=0.0,
        le=100.0,
        description=(
            "edge cost = length x (1 + cost_weight x cell cost / 252); it bounds the path "
            "length at (1 + cost_weight) x the shortest"
        ),
    )
    replan_period_s: float = Field(
        2.0, gt=0.0, le=60.0, description="the path is replanned at least this often"
    )
    waypoint_spacing_m: float = Field(
        0.05, ge=0.01, le=0.5, description="spacing of the followed path's points"
    )
    centre_clearance_m: float = Field(
        0.06,
        ge=0.0,
        le=0.5,
        description="clearance beyond the inscribed radius the path is pushed to, when it can",
    )
    centre_max_shift_m: float = Field(
        0.06, ge=0.0, le=0.3, description="farthest a path point moves sideways when centred"
    )
    centre_ahead_m: float = Field(
        1.5, ge=0.0, le=10.0, description="length of the path ahead centred on each scan"
    )

    # -- controller ------------------------------------------------------------------------
    max_speed_m_s: float = Field(0.10, ge=0.05, le=0.10, description="peak forward speed")
    min_speed_m_s: float = Field(
        0.02, gt=0.0, le=0.10, description="slowest forward speed while following"
    )
    reverse_speed_m_s: float = Field(
        0.05, gt=0.0, le=0.10, description="speed when backing along the path"
    )
    max_turn_rate_rad_s: float = Field(1.0, gt=0.0, le=3.0, description="peak turn rate")
    max_accel_m_s2: float = Field(0.25, gt=0.0, le=5.0, description="linear acceleration")
    max_turn_accel_rad_s2: float = Field(3.0, gt=0.0, le=50.0, description="angular acceleration")
    lookahead_min_m: float = Field(
        0.10, gt=0.0, le=2.0, description="shortest pure-pursuit lookahead"
    )
    lookahead_max_m: float = Field(
        0.25, gt=0.0, le=3.0, description="longest pure-pursuit lookahead"
    )
    lookahead_time_s: float = Field(
        2.5, gt=0.0, le=20.0, description="lookahead = speed x this, within min..max"
    )
    rotate_heading_rad: float = Field(
        0.6, gt=0.0, le=math.pi, description="turn in place when the heading error exceeds this"
    )
    rotate_done_rad: float = Field(
        0.12, gt=0.0, le=math.pi, description="an in-place turn ends below this heading error"
    )
    rotate_gain_per_s: float = Field(
        2.5, gt=0.0, le=50.0, description="in-place turn rate per radian of heading error"
    )
    sharp_corner_rad: float = Field(
        0.5,
        gt=0.0,
        le=math.pi,
        description="the lookahead stops at a path vertex turning more than this",
    )
    corner_reached_m: float = Field(
        0.02, gt=0.0, le=0.3, description="a sharp vertex is reached within this distance"
    )
    slow_clearance_m: float = Field(
        0.07,
        ge=0.0,
        le=1.0,
        description="below this body clearance the speed is scaled down towards min_speed",
    )
    collision_margin_m: float = Field(
        0.006, ge=0.0, le=0.2, description="body clearance a predicted pose must keep"
    )
    rotate_margin_m: float = Field(
        0.006,
        ge=0.0,
        le=0.2,
        description=(
            "extra clearance a turn in place needs before it starts (beyond the swept "
            "circle, or beyond collision_margin_m for every footprint of the turn)"
        ),
    )
    collision_horizon_s: float = Field(
        0.8, gt=0.0, le=5.0, description="how far ahead the commanded motion is checked"
    )
    approach_distance_m: float = Field(
        0.25, gt=0.0, le=2.0, description="speed falls towards min_speed within this of the goal"
    )
    xy_goal_tolerance_m: float = Field(
        0.05, gt=0.0, le=1.0, description="the goal position is reached within this"
    )
    yaw_goal_tolerance_rad: float = Field(
        0.15, gt=0.0, le=math.pi, description="the goal heading is reached within this"
    )
    path_search_ahead_m: float = Field(
        0.6,
        gt=0.0,
        le=10.0,
        description="the nearest path point is searched this far past the last one",
    )
    off_path_replan_m: float = Field(
        0.15, gt=0.0, le=2.0, description="farther than this from the path forces a replan"
    )

    # -- arm -------------------------------------------------------------------------------
    arm_retract_s: float = Field(
        0.9, ge=0.0, le=10.0, description="time the arm needs to retract before a turn in place"
    )
    arm_sweep_s: float = Field(
        0.6, ge=0.0, le=10.0, description="time the arm needs to sweep again before driving on"
    )

    # -- progress and recovery -------------------------------------------------------------
    progress_distance_m: float = Field(
        0.05, gt=0.0, le=2.0, description="moving this far counts as progress"
    )
    progress_timeout_s: float = Field(
        12.0, gt=0.0, le=600.0, description="no progress for this long means stuck"
    )
    max_recoveries: int = Field(
        3, ge=0, le=20, description="recovery attempts before the goal fails"
    )
    backup_distance_m: float = Field(
        0.05, ge=0.0, le=1.0, description="how far the dead-end recovery backs up"
    )
    backup_speed_m_s: float = Field(0.03, gt=0.0, le=0.10, description="backing-up speed")
    recovery_timeout_s: float = Field(
        20.0, gt=0.0, le=600.0, description="a recovery that takes longer than this fails"
    )

    @property
    def inscribed_radius_m(self) -> float:
        """Radius of the largest circle inside the footprint (centre at base_link)."""
        return min(self.footprint_half_width_m, self.footprint_front_m, self.footprint_rear_m)

    @property
    def circumscribed_radius_m(self) -> float:
        """Radius swept by the footprint turning in place about base_link."""
        return math.hypot(
            max(self.footprint_front_m, self.footprint_rear_m), self.footprint_half_width_m
        )

    @model_validator(mode="after")
    def _consistent(self) -> NavConfig:
        if self.inflation_radius_m <= self.inscribed_radius_m:
            raise ValueError(
                f"inflation_radius_m ({self.inflation_radius_m}) must exceed the inscribed "
                f"radius ({self.inscribed_radius_m})"
            )
        if self.lookahead_min_m > self.lookahead_max_m:
            raise ValueError("lookahead_min_m must not exceed lookahead_max_m")
        if self.min_speed_m_s > self.max_speed_m_s:
            raise ValueError("min_speed_m_s must not exceed max_speed_m_s")
        if self.rotate_done_rad >= self.rotate_heading_rad:
            raise ValueError("rotate_done_rad must be below rotate_heading_rad")
        if self.local_size_m < 4 * self.inflation_radius_m:
            raise ValueError("local_size_m must be at least 4 x inflation_radius_m")
        if self.local_grid_size_m > self.local_size_m:
            raise ValueError("local_grid_size_m must not exceed local_size_m")
        return self

    @classmethod
    def for_robot(cls, robot: RobotConfig, **overrides: Any) -> NavConfig:
        """Footprint, heights and motion limits taken from ``robot``; ``overrides`` win."""
        body = robot.body
        limits = robot.limits
        values: dict[str, Any] = {
            "footprint_front_m": body.front_m,
            "footprint_rear_m": body.rear_m,
            "footprint_half_width_m": body.width_m / 2.0,
            "climb_height_m": body.climb_height_m,
            "body_height_m": body.height_m,
            "max_speed_m_s": max(0.05, min(0.10, limits.max_speed_m_s)),
            "max_turn_rate_rad_s": limits.max_turn_rate_rad_s,
            "max_accel_m_s2": limits.max_accel_m_s2,
            "max_turn_accel_rad_s2": limits.max_turn_accel_rad_s2,
        }
        values.update(overrides)
        return cls(**values)
