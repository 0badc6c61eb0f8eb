"""JSON messages: commands, daemon state and simulation ground truth."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field


class _Message(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


class VelocityCommand(_Message):
    """``cmd/vel``: body velocity in base_link; the motor task clamps it to the limits."""

    v_m_s: float = Field(ge=-1.0, le=1.0, description="forward speed")
    w_rad_s: float = Field(ge=-10.0, le=10.0, description="turn rate, positive to the left")
    source: str = Field("", max_length=64, description="who sent it (for the log)")


class MotorState(_Message):
    """``motors``: what the motor task is commanding and why."""

    stamp_s: float
    v_m_s: float
    w_rad_s: float
    left_m_s: float
    right_m_s: float
    stopped_reason: str = Field("", description="why the motors are held at zero, if they are")
    last_command_s: float | None = Field(None, description="when the last command arrived")


class GroundTruthPose(_Message):
    """``sim/pose``: the simulated robot's true pose, in the map frame (start pose = origin)."""

    stamp_s: float
    x_m: float
    y_m: float
    yaw_rad: float
    world_x_m: float
    world_y_m: float
    world_yaw_rad: float


class PoseEstimateMessage(_Message):
    """``odom`` and ``pose``: the fused pose of base_link in the odom or the map frame."""

    stamp_s: float
    frame: Literal["odom", "map"]
    x_m: float
    y_m: float
    yaw_rad: float
    covariance: tuple[float, ...] = Field(description="3x3 (x, y, yaw), row-major")
    slipping: bool = Field(False, description="wheel slip detected: odometry down-weighted")


class SimEventMessage(_Message):
    """``sim/events``: a collision or a fall, with the running count of its kind."""

    stamp_s: float
    kind: Literal["wall", "bar", "bump", "fall"]
    x_m: float
    y_m: float
    detail: str = ""
    count: int = Field(ge=1)


class ClockTick(_Message):
    """``clock``: the daemon's time, so tools can act in simulated seconds."""

    stamp_s: float
    time_scale: float
    fast_forward: bool
    simulated: bool


class LogEvent(_Message):
    """``events``: something an operator should know (a refused message, a device fault)."""

    stamp_s: float
    level: Literal["info", "warning", "error"]
    source: str
    message: str


class DaemonStatus(_Message):
    """``status``: one summary of the daemon, published periodically and served on query."""

    stamp_s: float
    robot_id: str
    mode: str
    backend: Literal["sim", "real"]
    uptime_s: float
    pose: tuple[float, float, float] | None = Field(
        None, description="fused x, y, yaw in the map frame"
    )
    true_pose: tuple[float, float, float] | None = Field(
        None, description="simulation only: the true x, y, yaw in the map frame"
    )
    slipping: bool = False
    battery_v: float | None = None
    motors: tuple[float, float] = (0.0, 0.0)
    stopped_reason: str = ""
    rates_hz: dict[str, float] = Field(default_factory=dict)
    counters: dict[str, int] = Field(default_factory=dict)
    time_scale: float = 1.0
    cpu: dict[str, tuple[float, float, float, float]] | None = Field(
        None,
        description="processor profile of the last few wall seconds, when the daemon runs "
        "its profiler: per task, then '(event loop)', '(other threads)', '(process)': "
        "(CPU % of one core, CPU s, wake-ups per s, longest step ms); see ductd/profile.py",
    )


class MissionState(_Message):
    """``mission``: the behaviour state, the goal and the navigation status."""

    stamp_s: float
    state: str = Field(description="behaviour state (idle, snooze, navigate, ...)")
    reason: str = Field("", description="why the last transition happened")
    goal: tuple[float, float] | None = Field(None, description="current goal, map frame")
    nav_status: str = "idle"
    nav_reason: str = ""
    distance_remaining_m: float = 0.0
    hazards: int = Field(0, ge=0, description="hazards found so far")
    goals: int = Field(0, ge=0, description="goals sent so far")
