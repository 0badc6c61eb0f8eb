"""The pose EKF: wheel odometry predicts, the gyro and scan-match poses correct.

State (map frame, REP-103 units)::

    x = [x_m, y_m, theta_rad, v_m_s, omega_rad_s, gyro_bias_rad_s]

``x, y, theta`` is the pose of ``base_link`` in ``map`` (origin = start pose). ``v`` and
``omega`` are the *average* speed and yaw rate over the last encoder interval. They carry
no dynamics of their own: each ``predict`` sets them from the wheel increments, with the
same noise that moves the pose. That shared noise is the point: it correlates ``omega``
with ``theta``, so a gyro reading (``z = omega + bias``) over the same interval corrects
the heading that the wheels got wrong, and, with the wheels' view of ``omega``, makes
the bias observable (quickly at rest, where the wheels say exactly zero; slowly while
driving). The bias is a random walk.

Two frames are reported, after REP-105:

* ``map``: the filter's pose, corrected by scan matches. It may jump when a match lands.
* ``odom``: continuous, never jumps. It is the ``map`` pose seen through the ``map -> odom``
  transform, and that transform changes *only* when a scan match is applied, by exactly the
  jump the match caused. So ``odom`` follows the predictions and the (small, continuous)
  gyro corrections, and drifts like dead reckoning. Its covariance is propagated by the
  same predictions and gyro updates but is never reduced by scan matches.

Every update is gated: the innovation ``y``, its covariance ``S`` and ``NIS = y' S^-1 y``
are computed first, and a measurement whose NIS exceeds the chi-square gate is rejected
and counted (``UpdateResult`` tells the caller either way). After
``pose_force_after`` consecutive gated scan matches the filter, not the matcher, is taken
to have diverged: the next match is applied with the pose covariance widened by the
disagreement (counted as forced). A scan match may come with *fixed* directions (along a
featureless duct): its update then cannot move the pose along them at all, even through
the state's correlations (the gain projected off them, the covariance in Joseph form). filterpy's
``ExtendedKalmanFilter.update`` does the accepted updates (Joseph form, a wrapping
``residual`` for the heading); the prediction is filterpy's ``predict`` with the
nonlinear motion model in ``predict_x``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from filterpy.kalman import ExtendedKalmanFilter
from numpy.typing import NDArray
from scipy.stats import chi2

from .config import FusionConfig

Array = NDArray[np.float64]
Pose = tuple[float, float, float]

STATE_DIM = 6
X, Y, THETA, V, OMEGA, BIAS = range(STATE_DIM)

#: A scan-match pose observes x, y, theta.
H_POSE: Array = np.hstack([np.eye(3), np.zeros((3, 3))])
#: A gyro observes omega + bias.
H_GYRO: Array = np.array([[0.0, 0.0, 0.0, 0.0, 1.0, 1.0]])
#: ``np.eye(STATE_DIM)``, built once (read-only: copy it to change it).
_IDENTITY: Array = np.eye(STATE_DIM)
_IDENTITY.setflags(write=False)


def wrap_angle(angle_rad: float) -> float:
    """``angle_rad`` brought into [-pi, pi)."""
    return (angle_rad + math.pi) % (2.0 * math.pi) - math.pi


def pose_residual(z: Array, hx: Array) -> Array:
    """``z - hx`` for (x, y, theta) column vectors, the heading difference wrapped."""
    y = z - hx
    y[2, 0] = wrap_angle(float(y[2, 0]))
    return y


def compose_pose(a: Pose, b: Pose) -> Pose:
    """``a ⊕ b``: pose ``b`` given in frame ``a``, expressed in ``a``'s parent frame."""
    c, s = math.cos(a[2]), math.sin(a[2])
    return (a[0] + c * b[0] - s * b[1], a[1] + s * b[0] + c * b[1], wrap_angle(a[2] + b[2]))


def invert_pose(a: Pose) -> Pose:
    """``a⁻¹``, so that ``compose_pose(a, invert_pose(a))`` is the identity."""
    c, s = math.cos(a[2]), math.sin(a[2])
    return (-c * a[0] - s * a[1], s * a[0] - c * a[1], wrap_angle(-a[2]))


def rotate_covariance(cov: Array, angle_rad: float) -> Array:
    """A 3x3 (x, y, theta) covariance seen from a frame rotated by ``-angle_rad``."""
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    out: Array = rot @ cov @ rot.T
    return 0.5 * (out + out.T)


def symmetric(p: Array) -> Array:
    return 0.5 * (p + p.T)


def condition_covariance(p: Array, floor: float) -> Array:
    """``p`` made exactly symmetric, and positive definite if rounding broke it."""
    p = 0.5 * (p + p.T)
    try:
        np.linalg.cholesky(p)
    except np.linalg.LinAlgError:
        values, vectors = np.linalg.eigh(p)
        p = (vectors * np.maximum(values, floor)) @ vectors.T
        p = 0.5 * (p + p.T)
    return p


@dataclass(frozen=True)
class UpdateResult:
    """What one gated update did: the caller may log, plot or count it."""

    accepted: bool
    nis: float  # normalised innovation squared, y' S^-1 y
    gate: float  # the chi-square threshold it was compared with
    innovation: Array = field(repr=False)  # y, heading wrapped (column vector)
    innovation_covariance: Array = field(repr=False)  # S
    forced: bool = False  # applied although gated (after too many consecutive rejections)
    valid: bool = True  # False: NaN/inf in the measurement, nothing was done


class _MotionEkf(ExtendedKalmanFilter):
    """filterpy's EKF with the differential-drive motion model as ``predict_x``.

    ``u = (ds_m, dtheta_rad, dt_s)``: travel and turn of the wheel odometry over ``dt_s``.
    """

    def predict_x(self, u: Any = 0) -> None:
        ds_m, dtheta_rad, dt_s = u
        x = self.x
        heading = x[THETA, 0] + 0.5 * dtheta_rad
        x[X, 0] += ds_m * math.cos(heading)
        x[Y, 0] += ds_m * math.sin(heading)
        x[THETA, 0] = wrap_angle(x[THETA, 0] + dtheta_rad)
        x[V, 0] = ds_m / dt_s
        x[OMEGA, 0] = dtheta_rad / dt_s


class PoseEkf:
    """Map-frame pose, velocities and gyro bias, with an odom-frame view (see module doc)."""

    def __init__(
        self,
        config: FusionConfig,
        wheel_base_m: float,
        initial_pose: Pose = (0.0, 0.0, 0.0),
    ) -> None:
        if not wheel_base_m > 0.0:
            raise ValueError(f"wheel_base_m must be positive, got {wheel_base_m}")
        self.config = config
        self.wheel_base_m = wheel_base_m
        self.pose_gate = float(chi2.ppf(config.gating.pose_gate_probability, 3))
        self.gyro_gate = float(chi2.ppf(config.gating.gyro_gate_probability, 1))

        self._kf = _MotionEkf(dim_x=STATE_DIM, dim_z=3)
        self._kf.x = np.array([[*initial_pose, 0.0, 0.0, 0.0]], dtype=float).T
        self._kf.x[THETA, 0] = wrap_angle(initial_pose[2])
        self._kf.P = np.diag(
            [
                config.initial_pose_std_m**2,
                config.initial_pose_std_m**2,
                config.initial_yaw_std_rad**2,
                1e-6,
                1e-6,
                config.gyro.bias_initial_std_rad_s**2,
            ]
        )
        self._kf.R = np.eye(3)
        # Dead-reckoning covariance of the same state: predictions and gyro updates only.
        self._p_odom: Array = self._kf.P.copy()
        self._map_to_odom: Pose = (0.0, 0.0, 0.0)

        self.accepted_pose_updates = 0
        self.gated_pose_updates = 0
        self.forced_pose_updates = 0
        self.invalid_pose_updates = 0
        self.accepted_gyro_updates = 0
        self.gated_gyro_updates = 0
        self.invalid_gyro_updates = 0
        self.consecutive_gated_poses = 0
        self.last_pose_update: UpdateResult | None = None
        self.last_gyro_update: UpdateResult | None = None

    # ------------------------------------------------------------------ prediction

    def predict(
        self, dt_s: float, d_left_m: float, d_right_m: float, *, slipping: bool = False
    ) -> None:
        """Move by one encoder interval: wheel travel ``d_left_m``, ``d_right_m`` over ``dt_s``.

        Process noise grows with the distance travelled and the angle turned (see
        ``config.OdometryNoise``), times ``slip_noise_scale`` when ``slipping``.
        """
        if not dt_s > 0.0 or not math.isfinite(dt_s):
            raise ValueError(f"dt_s must be positive and finite, got {dt_s}")
        if not (math.isfinite(d_left_m) and math.isfinite(d_right_m)):
            raise ValueError("wheel increments must be finite")
        ds_m = 0.5 * (d_left_m + d_right_m)
        dtheta_rad = (d_right_m - d_left_m) / self.wheel_base_m

        noise = self.config.odometry
        scale = noise.slip_noise_scale if slipping else 1.0
        travel_m, turn_rad = abs(ds_m), abs(dtheta_rad)
        var_ds = scale * (
            noise.odom_var_per_m_m * travel_m
            + noise.odom_var_per_rad_m * turn_rad
            + noise.odom_var_floor_m2_s * dt_s
        )
        var_dtheta = scale * (
            noise.yaw_var_per_m_rad * travel_m
            + noise.yaw_var_per_rad_rad * turn_rad
            + noise.yaw_var_floor_rad2_s * dt_s
        )

        heading = float(self._kf.x[THETA, 0]) + 0.5 * dtheta_rad
        c, s = math.cos(heading), math.sin(heading)
        f = _IDENTITY.copy()
        f[X, THETA] = -ds_m * s
        f[Y, THETA] = ds_m * c
        f[V, V] = 0.0
        f[OMEGA, OMEGA] = 0.0
        # Jacobian of the state with respect to the odometry (ds, dtheta).
        g = np.zeros((STATE_DIM, 2))
        g[X] = (c, -0.5 * ds_m * s)
        g[Y] = (s, 0.5 * ds_m * c)
        g[THETA, 1] = 1.0
        g[V, 0] = 1.0 / dt_s
        g[OMEGA, 1] = 1.0 / dt_s
        q = (g * (var_ds, var_dtheta)) @ g.T
        q[BIAS, BIAS] += self.config.gyro.bias_walk_rad_s2**2 * dt_s

        kf = self._kf
        kf.F = f
        kf.Q = q
        # filterpy's ``predict`` (predict_x, then P = F P F' + Q, the priors kept), with
        # the odom covariance moved by the same F and Q in the same matrix products: the
        # two 6x6 covariances stacked, each product done once for both (numpy multiplies
        # each matrix of a stack as it would alone: the same values as two calls).
        kf.predict_x((ds_m, dtheta_rad, dt_s))
        both = np.matmul(np.matmul(f, np.stack((kf.P, self._p_odom))), f.T) + q
        kf.x_prior = np.copy(kf.x)
        kf.P_prior = np.copy(both[0])
        # F P F' + Q with Q >= 0 stays positive definite: symmetrising is enough here (the
        # updates, which subtract, check definiteness).
        both = 0.5 * (both + both.transpose(0, 2, 1))
        kf.P, self._p_odom = both[0], both[1]

    # ------------------------------------------------------------------ updates

    def update_gyro(self, omega_z_rad_s: float, variance: float | None = None) -> UpdateResult:
        """Correct with a gyro z rate (raw: bias included). ``variance`` in rad²/s²;
        ``None`` takes ``config.gyro.gyro_var_rad2_s2``."""
        var = self.config.gyro.gyro_var_rad2_s2 if variance is None else variance
        if not (math.isfinite(omega_z_rad_s) and math.isfinite(var) and var > 0.0):
            self.invalid_gyro_updates += 1
            result = _invalid(self.gyro_gate, 1)
            self.last_gyro_update = result
            return result
        z = np.array([[omega_z_rad_s]])
        r = np.array([[var]])
        y, s, nis = self._innovation(z, H_GYRO, r, np.subtract)
        if nis > self.gyro_gate:
            self.gated_gyro_updates += 1
            result = UpdateResult(False, nis, self.gyro_gate, y, s)
        else:
            self._gyro_update(y, var)
            self.accepted_gyro_updates += 1
            result = UpdateResult(True, nis, self.gyro_gate, y, s)
        self.last_gyro_update = result
        return result

    def update_pose(
        self,
        z: tuple[float, float, float] | Array,
        R: Array,
        fixed: Array | None = None,
    ) -> UpdateResult:
        """Correct with a scan-match pose ``z = (x_m, y_m, theta_rad)`` in ``map`` and its
        3x3 covariance ``R`` (large along directions the scan cannot constrain).

        ``fixed`` (3, m): directions of the pose (columns, e.g. ``(1, 0, 0)`` along a
        duct on the x axis) the scan does not constrain at all. The update then does not
        move the pose along them, not even through the state's correlations (the gain is
        projected off them; the covariance follows in Joseph form, which holds for any
        gain): with the wheels the only reference along a featureless duct, a small
        heading correction must not slide the robot along it.
        """
        zv = np.asarray(z, dtype=float).reshape(3, 1)
        rm = np.asarray(R, dtype=float)
        if rm.shape != (3, 3):
            raise ValueError(f"R must be 3x3, got shape {rm.shape}")
        fixed_dirs = None if fixed is None else np.asarray(fixed, dtype=float).reshape(3, -1)
        if fixed_dirs is not None and fixed_dirs.shape[1] == 0:
            fixed_dirs = None
        if fixed_dirs is not None and not np.all(np.isfinite(fixed_dirs)):
            raise ValueError("fixed directions must be finite")
        if not (np.all(np.isfinite(zv)) and np.all(np.isfinite(rm))):
            self.invalid_pose_updates += 1
            result = _invalid(self.pose_gate, 3)
            self.last_pose_update = result
            return result
        rm = 0.5 * (rm + rm.T)
        y, s, nis = self._innovation(zv, H_POSE, rm, pose_residual)
        force_after = self.config.gating.pose_force_after
        forced = force_after > 0 and self.consecutive_gated_poses >= force_after
        if nis > self.pose_gate and not forced:
            self.gated_pose_updates += 1
            self.consecutive_gated_poses += 1
            result = UpdateResult(False, nis, self.pose_gate, y, s)
        else:
            forced = forced and nis > self.pose_gate
            if forced:
                # The filter, not the matcher, is taken to be wrong: widen the pose
                # uncertainty by the disagreement so the match pulls it most of the way.
                self._kf.P[:3, :3] += y @ y.T
            odom_before = self.odom_pose
            if fixed_dirs is None:
                self._kf.update(
                    zv, _constant(H_POSE), _observe(H_POSE), R=rm, residual=pose_residual
                )
            else:
                self._projected_update(y, rm, fixed_dirs)
            self._after_update()
            # The jump goes into map -> odom, so the odom pose does not move.
            self._map_to_odom = compose_pose(self.map_pose, invert_pose(odom_before))
            self.accepted_pose_updates += 1
            self.forced_pose_updates += int(forced)
            self.consecutive_gated_poses = 0
            result = UpdateResult(True, nis, self.pose_gate, y, s, forced=forced)
        self.last_pose_update = result
        return result

    def reset_pose(self, pose: tuple[float, float, float] | Array, covariance: Array) -> None:
        """Put the robot at ``pose`` in ``map`` with ``covariance`` (3x3), velocities and
        bias kept: what a loop closure does when it moves the map under the robot. The
        jump goes into ``map -> odom``, so the odom pose does not move."""
        z = np.asarray(pose, dtype=float).reshape(3)
        cov = np.asarray(covariance, dtype=float)
        if cov.shape != (3, 3) or not (np.all(np.isfinite(z)) and np.all(np.isfinite(cov))):
            raise ValueError(
                f"reset_pose needs a finite pose and a 3x3 covariance, got {cov.shape}"
            )
        odom_before = self.odom_pose
        kf = self._kf
        kf.x[X, 0], kf.x[Y, 0], kf.x[THETA, 0] = z[0], z[1], wrap_angle(float(z[2]))
        kf.P[:3, :3] = symmetric(cov)
        kf.P[:3, 3:] = 0.0
        kf.P[3:, :3] = 0.0
        kf.P = condition_covariance(kf.P, self.config.covariance_floor)
        self._map_to_odom = compose_pose(self.map_pose, invert_pose(odom_before))

    def _innovation(
        self, z: Array, h: Array, r: Array, residual: Any
    ) -> tuple[Array, Array, float]:
        y: Array = residual(z, h @ self._kf.x)
        s: Array = h @ self._kf.P @ h.T + r
        if s.shape == (1, 1):  # the gyro: no solve needed
            return y, s, float(y[0, 0] ** 2 / s[0, 0])
        nis = float((y.T @ np.linalg.solve(s, y))[0, 0])
        return y, s, nis

    def _projected_update(self, y: Array, r: Array, fixed: Array) -> None:
        """A pose update whose gain cannot move the pose along ``fixed`` (see update_pose)."""
        kf = self._kf
        s = H_POSE @ kf.P @ H_POSE.T + r
        gain = kf.P @ H_POSE.T @ np.linalg.inv(s)
        embed = np.zeros((STATE_DIM, fixed.shape[1]))
        embed[:3] = fixed
        basis, _ = np.linalg.qr(embed)
        gain = gain - basis @ (basis.T @ gain)
        i_kh = np.eye(STATE_DIM) - gain @ H_POSE
        kf.x = kf.x + gain @ y
        kf.P = symmetric(i_kh @ kf.P @ i_kh.T + gain @ r @ gain.T)
        kf.y, kf.S, kf.K = y, s, gain

    def _gyro_update(self, y: Array, var: float) -> None:
        """The accepted gyro update in closed form, on the filterpy filter's own state,
        and the same Joseph-form update of the odom covariance.

        The gyro corrects the filter at every odometry step; filterpy's general update
        (matrix inverse, identity rebuilt each call) costs several times this on the
        robot's processor. The result is the same Joseph-form update, and the filter's
        ``y``, ``S`` and ``K`` are set as filterpy sets them. The two covariances are
        stacked so that each matrix product is one call for both (numpy multiplies each
        matrix of a stack as it would alone: the same values as updating each alone).
        """
        kf = self._kf
        h = H_GYRO
        both = np.stack((kf.P, self._p_odom))
        pht = both @ h.T  # (2, 6, 1)
        s = h @ pht + var  # (2, 1, 1)
        k = pht / s
        kf.x = kf.x + k[0] * float(y[0, 0])
        i_kh = _IDENTITY - k @ h
        both = i_kh @ both @ i_kh.transpose(0, 2, 1) + (var * k) @ k.transpose(0, 2, 1)
        both = 0.5 * (both + both.transpose(0, 2, 1))
        kf.P, self._p_odom = both[0], both[1]
        kf.y, kf.S, kf.K = y, np.array([[float(s[0, 0, 0])]]), k[0]
        kf.x[THETA, 0] = wrap_angle(float(kf.x[THETA, 0]))

    def _after_update(self) -> None:
        self._kf.x[THETA, 0] = wrap_angle(float(self._kf.x[THETA, 0]))
        self._kf.P = condition_covariance(self._kf.P, self.config.covariance_floor)

    # ------------------------------------------------------------------ state

    @property
    def x(self) -> Array:
        """A copy of the state vector (6,)."""
        return self._kf.x[:, 0].copy()

    @property
    def P(self) -> Array:
        """A copy of the state covariance (6x6)."""
        return self._kf.P.copy()

    @property
    def map_pose(self) -> Pose:
        x = self._kf.x
        return (float(x[X, 0]), float(x[Y, 0]), float(x[THETA, 0]))

    @property
    def map_covariance(self) -> Array:
        """Covariance of (x, y, theta) in ``map``."""
        return self._kf.P[:3, :3].copy()

    @property
    def map_to_odom(self) -> Pose:
        """The ``map -> odom`` transform (pose of the odom origin in map)."""
        return self._map_to_odom

    @property
    def odom_pose(self) -> Pose:
        """Pose of ``base_link`` in ``odom``: continuous, never jumps."""
        return compose_pose(invert_pose(self._map_to_odom), self.map_pose)

    @property
    def odom_covariance(self) -> Array:
        """Dead-reckoning covariance of (x, y, theta) in ``odom`` (no scan matches)."""
        return rotate_covariance(self._p_odom[:3, :3], -self._map_to_odom[2])

    @property
    def gyro_bias_rad_s(self) -> float:
        return float(self._kf.x[BIAS, 0])

    @property
    def gyro_bias_std_rad_s(self) -> float:
        return math.sqrt(max(float(self._kf.P[BIAS, BIAS]), 0.0))

    @property
    def filter(self) -> ExtendedKalmanFilter:
        """The underlying filterpy filter (read it; changing it voids the guarantees)."""
        return self._kf


def _constant(h: Array) -> Any:
    return lambda _x: h


def _observe(h: Array) -> Any:
    return lambda x: h @ x


def _invalid(gate: float, dim: int) -> UpdateResult:
    nan_y = np.full((dim, 1), np.nan)
    nan_s = np.full((dim, dim), np.nan)
    return UpdateResult(False, math.nan, gate, nan_y, nan_s, valid=False)
