"""SE(2) poses as ``(x_m, y_m, theta_rad)`` arrays: compose, invert, relative pose.

Vectorised over a leading axis: every function accepts one pose ``(3,)`` or a stack
``(n, 3)``. ``compose`` and ``inverse`` of single poses work in Python floats (the same
operations in the same order, so the same numbers, without numpy's cost per call).
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]


def wrap_angle(theta_rad: npt.ArrayLike) -> FloatArray:
    """Angles mapped into [-pi, pi)."""
    return np.asarray((np.asarray(theta_rad) + np.pi) % (2.0 * np.pi) - np.pi, dtype=np.float64)


def wrap_angle_float(theta_rad: float) -> float:
    """``wrap_angle`` of one angle as a Python float (the same number, without numpy's
    per-call cost: Python's float ``%`` rounds as numpy's)."""
    return (theta_rad + math.pi) % math.tau - math.pi


def compose(a: npt.ArrayLike, b: npt.ArrayLike) -> FloatArray:
    """``a ⊕ b``: pose ``b`` (expressed in frame ``a``) in the frame ``a`` is expressed in."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    c, s = np.cos(a[..., 2]), np.sin(a[..., 2])
    if a.shape == b.shape == (3,):  # two poses: the same numbers in Python floats, faster
        ax, ay, at = a.tolist()
        bx, by, bt = b.tolist()
        cf, sf = float(c), float(s)
        return np.array([ax + cf * bx - sf * by, ay + sf * bx + cf * by, wrap_angle_float(at + bt)])
    x = a[..., 0] + c * b[..., 0] - s * b[..., 1]
    y = a[..., 1] + s * b[..., 0] + c * b[..., 1]
    return np.stack([x, y, wrap_angle(a[..., 2] + b[..., 2])], axis=-1)


def inverse(a: npt.ArrayLike) -> FloatArray:
    """``⊖ a``: the pose whose composition with ``a`` is the identity."""
    a = np.asarray(a, dtype=np.float64)
    c, s = np.cos(a[..., 2]), np.sin(a[..., 2])
    if a.shape == (3,):  # one pose: the same numbers in Python floats, faster
        ax, ay, at = a.tolist()
        cf, sf = float(c), float(s)
        return np.array([-cf * ax - sf * ay, sf * ax - cf * ay, wrap_angle_float(-at)])
    x = -c * a[..., 0] - s * a[..., 1]
    y = s * a[..., 0] - c * a[..., 1]
    return np.stack([x, y, wrap_angle(-a[..., 2])], axis=-1)


def between(a: npt.ArrayLike, b: npt.ArrayLike) -> FloatArray:
    """``a ⊖ b`` in the Kümmerle sense: pose ``b`` expressed in the frame of ``a``."""
    return compose(inverse(a), b)


def transform_points(pose: npt.ArrayLike, points_xy: npt.ArrayLike) -> FloatArray:
    """Points ``(n, 2)`` given in the frame ``pose`` into the parent frame."""
    x, y, theta = (float(v) for v in np.asarray(pose, dtype=np.float64))
    pts = np.asarray(points_xy, dtype=np.float64).reshape(-1, 2)
    c, s = np.cos(theta), np.sin(theta)
    out = np.empty_like(pts)
    out[:, 0] = x + c * pts[:, 0] - s * pts[:, 1]
    out[:, 1] = y + s * pts[:, 0] + c * pts[:, 1]
    return out


def rotate_covariance(cov: npt.ArrayLike, theta_rad: float) -> FloatArray:
    """A 3x3 pose covariance expressed in a frame rotated by ``theta_rad``."""
    c, s = np.cos(theta_rad), np.sin(theta_rad)
    rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return np.asarray(rot @ np.asarray(cov, dtype=np.float64) @ rot.T, dtype=np.float64)
