"""The fusion task: wheel encoders and the gyro into the pose estimator, poses out."""

from __future__ import annotations

from typing import Literal

from drivers.base import Clock
from drivers.encoders import EncoderSample
from drivers.imu import ImuSample

from ..bus.messages import PoseEstimateMessage
from ..bus.session import Publisher, Subscription
from ..fusion.estimator import PoseEstimate, PoseEstimator
from .state import DaemonState


def pose_message(estimate: PoseEstimate, frame: Literal["odom", "map"]) -> PoseEstimateMessage:
    return PoseEstimateMessage(
        stamp_s=estimate.stamp_s,
        frame=frame,
        x_m=estimate.x_m,
        y_m=estimate.y_m,
        yaw_rad=estimate.yaw_rad,
        covariance=tuple(float(v) for v in estimate.covariance.ravel()),
        slipping=estimate.slipping,
    )


async def run_fusion(
    estimator: PoseEstimator,
    clock: Clock,
    encoders: Subscription[EncoderSample],
    imu: Subscription[ImuSample],
    odom_pub: Publisher[PoseEstimateMessage],
    pose_pub: Publisher[PoseEstimateMessage],
    state: DaemonState,
    *,
    step_hz: float = 25.0,
    publish_every: int = 5,
) -> None:
    """Step the estimator at ``step_hz`` on what arrived since the last step.

    Each step takes every queued gyro sample, then the encoder counts since the last step
    (summed, stamped with the newest reading): 25 Hz is plenty for a robot at 0.1 m/s,
    and one wake-up per step instead of one per sample saves most of the task's cost.
    The odom and map poses are published every ``publish_every`` steps.
    """
    period_s = 1.0 / step_hz
    next_s = clock.now()
    step = 0
    while True:
        next_s += period_s
        await clock.sleep_until(next_s)
        while (gyro := imu.poll()) is not None:
            estimator.on_gyro(gyro.stamp_s, gyro.gyro_rad_s[2])
        newest: EncoderSample | None = None
        left = right = 0
        while (sample := encoders.poll()) is not None:
            newest, left, right = sample, left + sample.left_delta, right + sample.right_delta
        if newest is None:
            continue
        estimator.advance_encoders(newest.stamp_s, left, right)
        state.slipping = estimator.slip.slipping  # (what the poses would say)
        if step % publish_every == 0:
            poses = estimator.poses  # built only when published
            odom_pub.put(pose_message(poses.odom, "odom"))
            pose_pub.put(pose_message(poses.map, "map"))
            state.estimate = (poses.map.x_m, poses.map.y_m, poses.map.yaw_rad)
        step += 1
