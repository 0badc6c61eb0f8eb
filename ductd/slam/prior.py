"""``EstimatorPrior``: the fusion EKF (``PoseEstimator``) as the SLAM ``MotionPrior``.

The EKF runs at the encoder rate and is fed by the fusion task; SLAM only reads it and
hands it scan matches, so one estimator instance serves both and every accepted match
corrects the pose the daemon publishes.

* ``predict``: the estimator's latest ``map`` pose and covariance (the scan's own stamp is
  at most one encoder period older; the matcher absorbs that).
* ``correct``: ``estimator.on_scan_match`` (gated there, brought forward from the scan's
  stamp by the odometry since), then the estimator's ``map`` pose and covariance. A
  translation the match leaves unconstrained (variance at least ``FREE_VARIANCE_M2``:
  along a featureless duct) is handed over as *fixed*: the update does not move the pose
  along it at all, so along the duct the wheels alone keep the count.
* ``reset``: after a loop closure moved the map under the robot, ``PoseEkf.reset_pose``:
  the pose jumps, the jump goes into ``map -> odom``, the ``odom`` pose stays continuous.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from ..fusion.estimator import PoseEstimate, PoseEstimator

FloatArray = npt.NDArray[np.float64]

#: A translation with at least this variance in a scan match is one it does not constrain.
FREE_VARIANCE_M2 = 100.0


def free_translations(covariance: FloatArray) -> FloatArray:
    """Pure translations ``(3, m)`` (unit columns) along which ``covariance`` is free."""
    eigval, eigvec = np.linalg.eigh(0.5 * (covariance[:2, :2] + covariance[:2, :2].T))
    free = eigvec[:, eigval >= FREE_VARIANCE_M2]
    out = np.zeros((3, free.shape[1]))
    out[:2] = free
    return out


def _pose_and_covariance(estimate: PoseEstimate) -> tuple[FloatArray, FloatArray]:
    pose = np.array([estimate.x_m, estimate.y_m, estimate.yaw_rad], dtype=np.float64)
    return pose, np.array(estimate.covariance, dtype=np.float64)


class EstimatorPrior:
    """A ``MotionPrior`` backed by the daemon's ``PoseEstimator`` (see module doc)."""

    def __init__(self, estimator: PoseEstimator) -> None:
        self.estimator = estimator
        self.corrections = 0  # scan matches handed over
        self.accepted = 0  # of those, accepted by the EKF's gate
        self.resets = 0

    def predict(self, stamp_s: float) -> tuple[FloatArray, FloatArray]:
        del stamp_s  # the latest estimate (see module doc)
        # the EKF's map pose and covariance as ``estimator.poses.map`` has them, without
        # working out the odom view too
        ekf = self.estimator.ekf
        return np.array(ekf.map_pose, dtype=np.float64), np.array(ekf.map_covariance)

    def correct(
        self, stamp_s: float, pose: FloatArray, covariance: FloatArray
    ) -> tuple[FloatArray, FloatArray]:
        before = self.estimator.ekf.accepted_pose_updates
        fixed = free_translations(np.asarray(covariance, dtype=np.float64))
        poses = self.estimator.on_scan_match(stamp_s, pose, covariance, fixed)
        self.corrections += 1
        self.accepted += int(self.estimator.ekf.accepted_pose_updates > before)
        return _pose_and_covariance(poses.map)

    def reset(self, stamp_s: float, pose: FloatArray, covariance: FloatArray) -> None:
        del stamp_s  # called inline right after the scan's match: the EKF has not moved
        self.estimator.ekf.reset_pose(pose, covariance)
        self.resets += 1
