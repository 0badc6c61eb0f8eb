"""``PoseEstimator``: the EKF and the slip detector behind three plain method calls.

A thin async task feeds it from the bus and publishes what it returns::

    est = PoseEstimator(FusionConfig(), robot_config.drive)
    poses = est.on_encoders(t_s, d_left_counts, d_right_counts)
    est.on_gyro(t_s, omega_z_rad_s)  # buffered until the next encoder reading
    poses = est.on_scan_match(t_s, (x_m, y_m, yaw_rad), covariance_3x3)

Timing. The filter's clock is the last encoder time. Gyro samples are buffered and
applied, averaged, right after the encoder interval they fall in (``t_prev < t <= t``),
so the wheels and the gyro describe the same motion, both in the EKF and in the slip
detector. A scan-match pose stamped ``t_scan`` at or before the filter's time is brought
forward by the odometry since ``t_scan`` (kept for ``scan_history_s``); one older than
that is dropped and counted as stale.
"""

from __future__ import annotations

import bisect
import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from drivers.spec import DriveSpec

from .config import FusionConfig
from .ekf import Array, Pose, PoseEkf, UpdateResult, compose_pose, invert_pose, wrap_angle
from .slip import SlipDetector, SlipState


@dataclass(frozen=True)
class PoseEstimate:
    """A pose of ``base_link`` in one frame, with its (x, y, yaw) covariance."""

    stamp_s: float
    x_m: float
    y_m: float
    yaw_rad: float
    covariance: Array  # 3x3, read-only
    slipping: bool


@dataclass(frozen=True)
class Poses:
    """Both REP-105 views at one instant."""

    map: PoseEstimate  # corrected by scan matches, may jump
    odom: PoseEstimate  # continuous, drifts


class PoseEstimator:
    """Wheel odometry + gyro + scan-match fusion (see module doc)."""

    def __init__(
        self,
        config: FusionConfig | None = None,
        drive: DriveSpec | None = None,
        initial_pose: Pose = (0.0, 0.0, 0.0),
    ) -> None:
        self.config = config or FusionConfig()
        self.drive = drive or DriveSpec()
        self.metres_per_count = self.drive.metres_per_count
        self.ekf = PoseEkf(self.config, self.drive.wheel_base_m, initial_pose)
        self.slip = SlipDetector(self.config.slip)

        self._t_s: float | None = None  # time of the last encoder reading
        self._pending_counts = (0, 0)  # counts whose interval had no positive length
        self._gyro: list[tuple[float, float, float]] = []  # (t_s, omega_rad_s, variance)
        self._odom_history: deque[tuple[float, Pose]] = deque()
        self._travel_m = 0.0  # signed wheel travel since start
        # Accepted matches of the last scan_window_s: (t_s, z (3,), R (3x3), travel_m).
        self._scans: deque[tuple[float, Array, Array, float]] = deque()
        self.stale_scan_matches = 0

    # ------------------------------------------------------------------ inputs

    def on_encoders(self, t_s: float, d_left_counts: int, d_right_counts: int) -> Poses:
        """Encoder increments (counts, forward positive) since the previous reading."""
        self.advance_encoders(t_s, d_left_counts, d_right_counts)
        return self.poses

    def advance_encoders(self, t_s: float, d_left_counts: int, d_right_counts: int) -> None:
        """:meth:`on_encoders` without building the poses (read :attr:`poses` when they
        are wanted: the same values, for a caller that publishes every few readings)."""
        if self._t_s is None:  # the first reading only starts the clock
            self._t_s = t_s
            self._odom_history.append((t_s, self.ekf.odom_pose))
            return
        left = d_left_counts + self._pending_counts[0]
        right = d_right_counts + self._pending_counts[1]
        dt_s = t_s - self._t_s
        if not dt_s > 0.0:  # duplicate or out-of-order stamp: carry the counts over
            self._pending_counts = (left, right)
            return
        self._pending_counts = (0, 0)
        d_left_m = left * self.metres_per_count
        d_right_m = right * self.metres_per_count

        gyro = self._take_gyro(t_s)
        if gyro is not None:
            wheel_rate = (d_right_m - d_left_m) / self.drive.wheel_base_m / dt_s
            self.slip.update_yaw_rate(
                t_s,
                dt_s,
                wheel_rate,
                gyro[0] - self.ekf.gyro_bias_rad_s,
                self.ekf.gyro_bias_std_rad_s,
            )
        else:
            self.slip.advance(t_s)
        self.ekf.predict(dt_s, d_left_m, d_right_m, slipping=self.slip.slipping)
        if gyro is not None:
            self.ekf.update_gyro(*gyro)

        self._t_s = t_s
        self._travel_m += 0.5 * (d_left_m + d_right_m)
        self._remember_odom(t_s)

    def on_gyro(self, t_s: float, omega_z_rad_s: float, variance: float | None = None) -> None:
        """A raw gyro z rate (bias included); ``variance`` in rad²/s², ``None``: config.

        Only buffered: it is applied with the encoder interval it falls in, so the poses
        change at the next ``on_encoders``.
        """
        var = self.config.gyro.gyro_var_rad2_s2 if variance is None else variance
        self._gyro.append((t_s, omega_z_rad_s, var))

    def on_scan_match(
        self,
        t_s: float,
        pose: Pose | Array,
        covariance: Array,
        fixed: Array | None = None,
    ) -> Poses:
        """A scan-match pose (x_m, y_m, yaw_rad) in ``map``, stamped with the scan's time;
        ``fixed`` (3, m): pure translations the scan does not constrain at all (see
        ``PoseEkf.update_pose``; a translation stays one when brought forward)."""
        z = np.asarray(pose, dtype=float).reshape(3)
        r = np.asarray(covariance, dtype=float)
        moved = self._bring_forward(t_s, z, r)
        if moved is None:
            self.stale_scan_matches += 1
            return self.poses
        z, r = moved
        result = self.ekf.update_pose(z, r, fixed)
        if result.accepted:
            self._check_travel(t_s, z, r)
        return self.poses

    # ------------------------------------------------------------------ outputs

    @property
    def poses(self) -> Poses:
        stamp = self._t_s if self._t_s is not None else 0.0
        slipping = self.slip.slipping
        return Poses(
            map=_estimate(stamp, self.ekf.map_pose, self.ekf.map_covariance, slipping),
            odom=_estimate(stamp, self.ekf.odom_pose, self.ekf.odom_covariance, slipping),
        )

    @property
    def slip_state(self) -> SlipState:
        return self.slip.state

    @property
    def last_pose_update(self) -> UpdateResult | None:
        return self.ekf.last_pose_update

    # ------------------------------------------------------------------ internals

    def _take_gyro(self, t_s: float) -> tuple[float, float] | None:
        """Mean rate and its variance of the buffered samples up to ``t_s``."""
        mine = [g for g in self._gyro if g[0] <= t_s]
        if not mine:
            return None
        self._gyro = [g for g in self._gyro if g[0] > t_s]
        n = len(mine)
        omega = math.fsum(g[1] for g in mine) / n
        variance = math.fsum(g[2] for g in mine) / (n * n)
        return omega, variance

    def _remember_odom(self, t_s: float) -> None:
        history = self._odom_history
        history.append((t_s, self.ekf.odom_pose))
        while len(history) > 2 and history[1][0] < t_s - self.config.scan_history_s:
            history.popleft()

    def _odom_at(self, t_s: float) -> Pose | None:
        """The odom pose at ``t_s``, interpolated in the history; ``None`` if too old."""
        history = self._odom_history
        if not history or t_s < history[0][0]:
            return None
        times = [h[0] for h in history]
        i = bisect.bisect_right(times, t_s)
        if i >= len(history):
            return history[-1][1]
        (t0, a), (t1, b) = history[i - 1], history[i]
        w = (t_s - t0) / (t1 - t0)
        dyaw = wrap_angle(b[2] - a[2])
        return (a[0] + w * (b[0] - a[0]), a[1] + w * (b[1] - a[1]), wrap_angle(a[2] + w * dyaw))

    def _bring_forward(self, t_s: float, z: Array, r: Array) -> tuple[Array, Array] | None:
        """``z`` moved from ``t_s`` to the filter's time by the odometry in between."""
        if self._t_s is None or t_s >= self._t_s:
            return z, r
        then = self._odom_at(t_s)
        if then is None:
            return None
        delta = compose_pose(invert_pose(then), self.ekf.odom_pose)
        moved = compose_pose((float(z[0]), float(z[1]), float(z[2])), delta)
        c, s = math.cos(z[2]), math.sin(z[2])
        jac = np.array(
            [
                [1.0, 0.0, -s * delta[0] - c * delta[1]],
                [0.0, 1.0, c * delta[0] - s * delta[1]],
                [0.0, 0.0, 1.0],
            ]
        )
        return np.array(moved), jac @ r @ jac.T

    def _check_travel(self, t_s: float, z: Array, r: Array) -> None:
        """Wheel travel vs matched displacement along the heading, over the window."""
        scans = self._scans
        scans.append((t_s, z, r, self._travel_m))
        window_s = self.config.slip.scan_window_s
        while len(scans) > 2 and scans[1][0] <= t_s - window_s:
            scans.popleft()
        t0, z0, r0, travel0 = scans[0]
        if t_s - t0 < window_s - 1e-9 or t_s - t0 > 2.0 * window_s:
            return
        yaw = self.ekf.map_pose[2]
        u = np.array([math.cos(yaw), math.sin(yaw)])
        scan_travel = float(u @ (z[:2] - z0[:2]))
        var = float(u @ (r[:2, :2] + r0[:2, :2]) @ u)
        self.slip.update_travel(t_s, self._travel_m - travel0, scan_travel, math.sqrt(var))


def _estimate(stamp_s: float, pose: Pose, covariance: Array, slipping: bool) -> PoseEstimate:
    covariance.setflags(write=False)
    return PoseEstimate(stamp_s, pose[0], pose[1], pose[2], covariance, slipping)
