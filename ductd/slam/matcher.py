"""Scan-to-local-map matching on a distance field, with the scan's own information.

The local map is a window of the occupancy grid turned into a *distance field*: for each
cell, the distance (m) to the nearest occupied cell (the Euclidean distance transform of
``scipy.ndimage``, truncated at ``max_distance_m``; ``truncated_distance_m`` gets the same
numbers faster). Matching minimises

    sum_i  rho( d(T(xi) p_i)^2 / sigma^2 )  +  (xi - xi_pred)^T P'^-1 (xi - xi_pred)

over the pose ``xi = (x, y, theta)`` with Gauss-Newton: ``d`` is read with bilinear
interpolation (value and gradient), ``rho`` is a Huber kernel, and ``P'`` is the motion
prediction's covariance widened by ``prior_floor_*``, so the result says what the scan
says (a filter fuses it with the same prediction: counted once, not twice).

The information of a match comes from the scan's own surface normals (a line fitted to
each point's neighbours along the scan, ``scan_normals``), counted only for the points
that landed on a mapped wall facing them (``_facing_walls``: not along a wall, not on
the end of a mapped wall, not in a corner). Its directions holding fewer than
``min_constraint_points`` ideal points are *free* (``constrained_basis``): along a
featureless duct, the translation along its walls. Gauss-Newton moves the pose only in
the constrained directions, the pose stays the prediction's along the free ones, the
returned covariance is ``max_variance`` along them and the returned information zero.
Noise matters here: 1 cm of range noise on beams millimetres apart would turn
two-point tangents anywhere, and the sum of those tilts is information along the duct
that is not there (a false loop closure, a filter sure of a position it does not know).

A correlative search (Olson 2009: every pose of a grid of poses scored at once against a
smoothed likelihood ``exp(-d^2 / 2 s^2)``, first on a coarse max-pooled copy, then at full
resolution around the best coarse cells) gives the seed when the prediction is poor, as
for loop closure, and the covariance of its response around the best pose: a ridge of
equally good poses along a duct spreads it along the duct. Both are vectorised over
points and over translations; the only Python loops run over candidate angles and
iterations.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from scipy import ndimage

from .grid import GridWindow
from .se2 import wrap_angle, wrap_angle_float

FloatArray = npt.NDArray[np.float64]
F32Array = npt.NDArray[np.float32]
BoolArray = npt.NDArray[np.bool_]
IntpArray = npt.NDArray[np.intp]

_EYE3 = np.eye(3)
_EYE3.setflags(write=False)


@dataclass(frozen=True, slots=True)
class MatcherConfig:
    occupied_logodds: float = 0.4  # cells above this count as walls for the field
    max_distance_m: float = 0.30  # distance field truncation; farther points are ignored
    sigma_m: float = 0.03  # per-point residual scale
    huber_m: float = 0.05  # residuals beyond this get linear (not quadratic) cost
    correlation: float = 8.0  # neighbouring points are not independent: info / this
    iterations: int = 12
    converged_step_m: float = 1e-4
    converged_step_rad: float = 1e-4
    hit_distance_m: float = 0.08  # a point this close to a wall counts for the score
    max_variance: float = 1e4  # cap of a covariance eigenvalue (m^2 or rad^2)
    max_points: int = 400  # points used for matching (evenly thinned)
    # the prediction's covariance is widened by these before it regularises the match, so
    # the match says what the scan says (a filter fuses it with the same prediction)
    prior_floor_m: float = 0.10
    prior_floor_rad: float = 0.10
    # surface normals: a line fitted to each point's scan neighbours within this radius
    normal_radius_m: float = 0.15
    # sparse points: this many gaps to a neighbour (0: off). Helps a SICK's sparse far
    # points (MIT CSAIL); on the URG's shorter, denser scans it loses closures (Mines)
    normal_spacing_radius: float = 0.0
    normal_max_radius_m: float = 1.0
    normal_max_neighbours: int = 48  # on each side, in scan order
    normal_min_points: int = 5
    normal_max_thickness: float = 0.25  # sd across / sd along the fitted line, at most
    # a point informs the pose only on a mapped wall that faces its way: a probe along
    # its normal must get away from the walls by this fraction of its length
    normal_probe_m: float = 0.15
    normal_min_alignment: float = 0.5
    # a direction of the pose with less information than this many ideal points (a point
    # on a wall facing it, at 1 m lever arm for the heading) is unconstrained: the match
    # does not move along it and its variance is max_variance
    min_constraint_points: float = 4.0
    rotation_scale_m: float = 1.0  # metres per radian when comparing directions


@dataclass(frozen=True, slots=True)
class MatchResult:
    pose: FloatArray  # (3,) map frame
    covariance: FloatArray  # (3, 3) from the scan alone; max_variance along free directions
    information: FloatArray  # (3, 3) from the scan alone; zero along free directions
    score: float  # fraction of points within hit_distance_m of a wall
    iterations: int
    points_used: int


class DistanceField:
    """Distance (m) to the nearest wall over a window, read with bilinear interpolation."""

    def __init__(self, window: GridWindow, occupied_logodds: float, max_distance_m: float) -> None:
        self.resolution_m = window.resolution_m
        self.origin_xy = window.origin_xy
        walls = window.values > occupied_logodds
        self.wall_count = int(np.count_nonzero(walls))
        self.max_distance_m = max_distance_m
        self.distance_m: F32Array = truncated_distance_m(walls, self.resolution_m, max_distance_m)
        # cells some beam has seen (and their neighbours): a point beyond the end of a
        # mapped wall lands in never-seen space, where the field's gradient would point
        # along the wall and invent a constraint along a featureless duct
        self.known: npt.NDArray[np.bool_] = dilate_cross(window.values != 0.0)
        self._known_flat = self.known.ravel()
        ny, nx = self.distance_m.shape
        self._flat = self.distance_m.ravel()
        self._nx, self._ny = nx, ny
        self._bounds_by_n: dict[int, tuple[FloatArray, FloatArray]] = {}  # _stacked_bounds

    @classmethod
    def from_window(cls, window: GridWindow, config: MatcherConfig) -> DistanceField:
        return cls(window, config.occupied_logodds, config.max_distance_m)

    def lookup(self, xy: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray, BoolArray]:
        """Distance, d/dx, d/dy at points ``(n, 2)``, and a mask of the points inside the
        field on or next to cells a beam has seen."""
        return self.lookup_stacked(np.concatenate([xy[:, 0], xy[:, 1]]))

    def lookup_stacked(
        self, xy: FloatArray
    ) -> tuple[FloatArray, FloatArray, FloatArray, BoolArray]:
        """``lookup`` of ``n`` points given *stacked*: ``xy`` (2n,) holds their x, then
        their y (one array op does both coordinates)."""
        left, right, frac, inside = self._cells(xy)
        n = inside.shape[0]
        fx, fy = frac[:n], frac[n:]
        # the slopes along the bottom row, then the top row, in float32 as the cells; then
        # float64 throughout (float32 to float64 is exact: these are the numbers of the
        # mixed float32 / float64 operations, without a cast in each of them)
        slopes = (right - left).astype(np.float64)
        rows = left.astype(np.float64)
        rows += slopes * np.concatenate([fx, fx])  # along the bottom row, then the top
        bottom = rows[:n]
        rise = rows[n:] - bottom
        value = bottom + rise * fy
        ddx = (slopes[:n] * (1.0 - fy) + slopes[n:] * fy) / self.resolution_m
        return value, ddx, rise / self.resolution_m, inside

    def values(self, xy: FloatArray) -> tuple[FloatArray, BoolArray]:
        """Distance (bilinear) at points ``(n, 2)`` and the ``lookup`` mask, no gradient."""
        return self.values_stacked(np.concatenate([xy[:, 0], xy[:, 1]]))

    def values_stacked(self, xy: FloatArray) -> tuple[FloatArray, BoolArray]:
        """``values`` of points given stacked (``lookup_stacked``)."""
        left, right, frac, inside = self._cells(xy)
        n = inside.shape[0]
        fx = frac[:n]
        rows = left + (right - left) * np.concatenate([fx, fx])  # the bottom row, the top
        bottom = rows[:n]
        return bottom + (rows[n:] - bottom) * frac[n:], inside

    def _cells(self, xy: FloatArray) -> tuple[F32Array, F32Array, FloatArray, BoolArray]:
        """For points given stacked (``lookup_stacked``): the field at the four cell
        centres around each point, stacked too: ``left`` (2n,) holds the centre below left
        of each point (``v00``), then the one above that (``v01``); ``right`` their right
        neighbours (``v10``, then ``v11``). Then the points' offsets (2n,: ``fx``, then
        ``fy``, 0..1) from ``v00``'s centre, and the ``lookup`` mask (inside the field,
        the cell holding the point known). Outside the field the cells read are cell 0's."""
        n = xy.shape[0] // 2
        origin, last = self._stacked_bounds(n)
        grid = xy - origin
        grid /= self.resolution_m
        grid -= 0.5
        corner = np.floor(grid)  # of the cell below left, x then y
        frac = grid - corner
        fits = (corner >= 0) & (corner < last)
        inside = fits[:n] & fits[n:]
        nx = self._nx
        idx = np.where(inside, corner[n:] * nx + corner[:n], 0).astype(np.intp)
        upper_half = frac > 0.5
        inside &= self._known_flat[idx + upper_half[:n] + upper_half[n:] * nx]
        cells = np.empty(2 * n, dtype=np.intp)  # of v00, then of v01 (a row up)
        cells[:n] = idx
        np.add(idx, nx, out=cells[n:])
        flat = self._flat
        return flat[cells], flat[cells + 1], frac, inside

    def _stacked_bounds(self, n: int) -> tuple[FloatArray, FloatArray]:
        """The field's origin and its last corner cells (``nx - 2``, ``ny - 2``: a corner
        needs its right and upper neighbours), stacked for ``n`` points; kept for the
        next calls with as many (a few sizes: the scan's points, its probes)."""
        bounds = self._bounds_by_n.get(n)
        if bounds is None:
            if len(self._bounds_by_n) >= 8:
                self._bounds_by_n.clear()
            origin = np.repeat(np.array(self.origin_xy, dtype=np.float64), n)
            last = np.repeat(np.array([self._nx - 1, self._ny - 1], dtype=np.float64), n)
            bounds = self._bounds_by_n[n] = (origin, last)
        return bounds

    def nearest(self, xy: FloatArray) -> FloatArray:
        """Distance at the cell holding each point (no interpolation); far outside the field."""
        ix = np.floor((xy[..., 0] - self.origin_xy[0]) / self.resolution_m).astype(np.intp)
        iy = np.floor((xy[..., 1] - self.origin_xy[1]) / self.resolution_m).astype(np.intp)
        inside = (ix >= 0) & (iy >= 0) & (ix < self._nx) & (iy < self._ny)
        out = self._flat[np.where(inside, iy * self._nx + ix, 0)].astype(np.float64)
        out[~inside] = self.max_distance_m
        return out


def truncated_distance_m(walls: BoolArray, resolution_m: float, max_distance_m: float) -> F32Array:
    """Distance (m, float32) from every cell to the nearest ``walls`` cell, at most
    ``max_distance_m`` (everywhere that without walls): the same numbers as
    ``min(ndimage.distance_transform_edt(~walls) * resolution_m, max_distance_m)``.

    The truncation makes it local: only walls fewer than ``cap`` cells away matter, so
    the squared distance in cells is found exactly by two passes of shifted minima over
    small integers, separable like the exact transforms: down the columns, the distance
    to the nearest wall in the column; then along the rows, the least
    ``dx^2 + column distance^2`` over the ``cap - 1`` columns either side. Anything
    ``cap`` or more cells away reads ``cap^2`` and is truncated like the scipy result.
    Only the walls' bounding box widened by ``cap`` is worked out (the rest is farther
    than that from every wall). A quarter of the time of the full transform on a whole
    local-map window, less on a duct's; windows where ``cap`` is large (a wide
    truncation on fine cells) take the scipy transform.
    """
    out = np.full(walls.shape, max_distance_m, dtype=np.float32)
    rows = np.flatnonzero(walls.any(axis=1))
    if rows.size == 0:
        return out
    # cap cells or more: beyond max_distance_m by at least a cell
    cap = math.ceil(max_distance_m / resolution_m) + 1
    if cap > 32:
        cells = ndimage.distance_transform_edt(~walls)
        return np.minimum(cells * resolution_m, max_distance_m).astype(np.float32)
    # only the walls' bounding box and cap cells around it can be nearer than that (the
    # box holds every wall, so the distances within it are the window's)
    cols = np.flatnonzero(walls.any(axis=0))
    r0, r1 = max(int(rows[0]) - cap, 0), int(rows[-1]) + cap + 1
    c0, c1 = max(int(cols[0]) - cap, 0), int(cols[-1]) + cap + 1
    near = walls[r0:r1, c0:c1]
    out[r0:r1, c0:c1] = _truncated_distance_near(near, resolution_m, cap, max_distance_m)
    return out


def _truncated_distance_near(
    walls: BoolArray, resolution_m: float, cap: int, max_distance_m: float
) -> F32Array:
    """``truncated_distance_m`` of a window holding a wall, ``cap`` its cut-off (cells)."""
    small = np.uint8 if 2 * cap * cap < 256 else np.uint16  # holds cap^2 + (cap - 1)^2
    ny, nx = walls.shape
    pad = cap - 1  # outside the window: no wall
    tall = np.full((ny + 2 * pad, nx), cap, dtype=small)
    tall[pad : pad + ny][walls] = 0
    column = tall[pad : pad + ny].copy()  # cells to the nearest wall up or down, <= cap
    for d in range(1, cap):
        np.minimum(column, tall[pad + d : pad + d + ny] + small(d), out=column)
        np.minimum(column, tall[pad - d : pad - d + ny] + small(d), out=column)
    wide = np.full((ny, nx + 2 * pad), cap * cap, dtype=small)
    np.multiply(column, column, out=wide[:, pad : pad + nx])
    squared = wide[:, pad : pad + nx].copy()  # squared cells to the nearest wall
    for d in range(1, cap):
        np.minimum(squared, wide[:, pad + d : pad + d + nx] + small(d * d), out=squared)
        np.minimum(squared, wide[:, pad - d : pad - d + nx] + small(d * d), out=squared)
    np.minimum(squared, small(cap * cap), out=squared)
    # metres per squared distance, as scipy's sqrt of the integer sum times the cell size
    table = np.sqrt(np.arange(cap * cap + 1, dtype=np.float64)) * resolution_m
    return np.take(np.minimum(table, max_distance_m).astype(np.float32), squared)


def dilate_cross(mask: npt.NDArray[np.bool_]) -> npt.NDArray[np.bool_]:
    """``ndimage.binary_dilation(mask)`` (its default cross of 4 neighbours, nothing
    beyond the border) by four shifted ORs: the same cells, a tenth of the time."""
    out = mask.copy()
    out[1:, :] |= mask[:-1, :]
    out[:-1, :] |= mask[1:, :]
    out[:, 1:] |= mask[:, :-1]
    out[:, :-1] |= mask[:, 1:]
    return out


def thin_points(points_xy: FloatArray, max_points: int) -> FloatArray:
    """At most ``max_points`` points, evenly spread over the scan order."""
    n = points_xy.shape[0]
    if n <= max_points:
        return points_xy
    return points_xy.take(_thinned(n, max_points), axis=0)  # rows (faster than [ ])


@functools.lru_cache(maxsize=64)
def _thinned(n: int, max_points: int) -> npt.NDArray[np.intp]:
    """The indices ``thin_points`` keeps of ``n`` points (read-only; scans of a laser
    keep about as many points scan after scan)."""
    keep = np.linspace(0, n - 1, max_points).round().astype(np.intp)
    keep.setflags(write=False)
    return keep


def match_scan(
    field: DistanceField,
    points_xy: FloatArray,
    prior_pose: npt.ArrayLike,
    prior_covariance: npt.ArrayLike,
    config: MatcherConfig | None = None,
) -> MatchResult:
    """Refine ``prior_pose`` so the scan points ``(n, 2)`` (robot frame) lie on the walls.

    Only the directions the scan constrains (``constrained_basis``) are refined; along
    the others the pose stays at the prior and the covariance is ``max_variance``.
    """
    cfg = config or MatcherConfig()
    pts = thin_points(np.asarray(points_xy, dtype=np.float64).reshape(-1, 2), cfg.max_points)
    prior = np.asarray(prior_pose, dtype=np.float64).copy()
    floor = np.diag([cfg.prior_floor_m**2, cfg.prior_floor_m**2, cfg.prior_floor_rad**2])
    prior_cov = _regularised(np.asarray(prior_covariance, dtype=np.float64))
    prior_info = np.linalg.inv(prior_cov + floor)
    normals = scan_normals(pts, cfg)
    unit_info = 1.0 / (cfg.sigma_m**2 * cfg.correlation)  # one point, on a wall facing it
    # the directions to refine: those of the points near a mapped wall at the prior (a
    # few may be wrong, e.g. at the end of a mapped wall: the final check takes back
    # whatever the iterations moved along a direction that turns out free)
    pxy = pts.T.ravel()  # x, then y (stacked: one array op does both)
    linearised = _linearise(field, pxy, prior, cfg)
    seen = normals * (linearised[2] > 0.0)[:, None]
    basis = constrained_basis(_normal_information(seen, pts, prior, unit_info), unit_info, cfg)
    pose = prior.copy()
    iterations = 0
    if basis.shape[1]:
        basis_t, step_basis = basis.T, -basis
        x0, y0, theta0 = prior.tolist()
        x, y, theta = x0, y0, theta0
        for iterations in range(1, cfg.iterations + 1):
            if iterations > 1:
                linearised = _linearise(field, pxy, pose, cfg)
            residual, jac, weight = linearised
            weighted = (jac * weight[:, None]).T
            info_scan = weighted @ jac * unit_info
            grad_scan = weighted @ residual * unit_info
            offset = np.array([x - x0, y - y0, wrap_angle_float(theta - theta0)])
            hessian = basis_t @ (info_scan + prior_info) @ basis
            gradient = basis_t @ (grad_scan + prior_info @ offset)
            dx, dy, dtheta = (step_basis @ np.linalg.solve(hessian, gradient)).tolist()
            x, y, theta = x + dx, y + dy, wrap_angle_float(theta + dtheta)
            pose = np.array([x, y, theta])
            if abs(dx) + abs(dy) < cfg.converged_step_m and abs(dtheta) < cfg.converged_step_rad:
                break
    # the information of the points that landed on a wall facing them; whatever the
    # iterations moved along a direction those leave free is taken back
    on_wall = _facing_walls(field, pts, pose, normals, cfg.hit_distance_m, cfg)
    info = _normal_information(normals * on_wall[:, None], pts, pose, unit_info)
    final_basis = constrained_basis(info, unit_info, cfg)
    pose = _keep_along(prior, pose, final_basis, cfg)
    return MatchResult(
        pose=pose,
        covariance=covariance_in_basis(info, final_basis, cfg),
        information=information_in_basis(info, final_basis, cfg),
        score=_score(field, pts, pose, cfg.hit_distance_m),
        iterations=iterations,
        points_used=int(pts.shape[0]),
    )


def _facing_walls(
    field: DistanceField,
    pts: FloatArray,
    pose: FloatArray,
    normals: FloatArray,
    max_distance_m: float,
    cfg: MatcherConfig,
) -> BoolArray:
    """Points with a normal, within ``max_distance_m`` of a mapped wall that faces them
    (at ``pose``): a step of ``normal_probe_m`` along the normal, one way or the other,
    gets away from the walls by at least ``normal_min_alignment`` of the step, and a
    step of half that along the tangent, either way, stays as close to one. Not so for a
    point matched along a wall, onto the end of a mapped wall or into a corner."""
    out = np.zeros(pts.shape[0], dtype=np.bool_)
    has_normal = ((normals[:, 0] != 0.0) | (normals[:, 1] != 0.0)).nonzero()[0]
    if has_normal.size == 0:
        return out
    c, s = math.cos(pose[2]), math.sin(pose[2])
    p, n = pts.take(has_normal, axis=0), normals.take(has_normal, axis=0)
    wx = pose[0] + c * p[:, 0] - s * p[:, 1]
    wy = pose[1] + s * p[:, 0] + c * p[:, 1]
    nx = c * n[:, 0] - s * n[:, 1]
    ny = s * n[:, 0] + c * n[:, 1]
    probe = cfg.normal_probe_m
    # the point itself, then along the normal both ways, then along the tangent (-ny, nx)
    # both ways: rows of one lookup, the x of every probe, then the y
    step = np.array([0.0, probe, -probe, 0.5 * probe, -0.5 * probe])[:, None]
    probes = np.empty((2, 5, has_normal.size))
    probes[0, :3] = nx
    probes[0, 3:] = -ny
    probes[1, :3] = ny
    probes[1, 3:] = nx
    probes *= step
    probes[0] += wx
    probes[1] += wy
    values, inside = field.values_stacked(probes.ravel())
    d = values.reshape(5, -1)
    rise = np.maximum(d[1], d[2]) - d[0]
    along = np.maximum(d[3], d[4]) - d[0]
    close = d[0] < min(max_distance_m, 0.999 * field.max_distance_m)
    facing = rise >= cfg.normal_min_alignment * probe
    continues = along <= 0.5 * (1.0 - cfg.normal_min_alignment) * probe
    out[has_normal] = inside[: wx.shape[0]] & close & facing & continues
    return out


def _keep_along(
    prior: FloatArray, pose: FloatArray, basis: FloatArray, cfg: MatcherConfig
) -> FloatArray:
    """``pose`` moved back to ``prior`` along every direction outside ``basis``."""
    if basis.shape[1] == 3:
        return pose
    scale = np.array([1.0, 1.0, 1.0 / cfg.rotation_scale_m])
    offset = pose - prior
    offset[2] = wrap_angle(offset[2])
    unit = basis / scale[:, None]
    kept = (unit @ (unit.T @ (offset / scale))) * scale
    out = prior + kept
    out[2] = float(wrap_angle(out[2]))
    return np.asarray(out, dtype=np.float64)


def _linearise(
    field: DistanceField, pxy: FloatArray, pose: FloatArray, cfg: MatcherConfig
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Residuals (n,), Jacobian (n, 3) and robust weights (n,) at ``pose`` of points given
    stacked: ``pxy`` (2n,) holds their x (robot frame), then their y."""
    c, s = math.cos(pose[2]), math.sin(pose[2])
    n = pxy.shape[0] // 2
    turned_c, turned_s = c * pxy, s * pxy  # c px, c py and s px, s py
    rx = turned_c[:n] - turned_s[n:]
    ry = turned_s[:n] + turned_c[n:]
    xy = np.empty(2 * n)  # map frame, stacked
    np.add(rx, pose[0], out=xy[:n])
    np.add(ry, pose[1], out=xy[n:])
    dist, ddx, ddy, inside = field.lookup_stacked(xy)
    jac = np.empty((n, 3))
    jac[:, 0] = ddx
    jac[:, 1] = ddy
    np.subtract(ddy * rx, ddx * ry, out=jac[:, 2])  # = -ddx ry + ddy rx, to the bit
    # Huber: 1 within huber_m, huber_m / |d| beyond (huber_m / huber_m is exactly 1)
    weight = cfg.huber_m / np.maximum(np.abs(dist), cfg.huber_m)
    # points far from every wall (new space, clutter) say nothing about the pose
    weight *= (dist < 0.999 * field.max_distance_m) & inside
    return dist, jac, weight


def scan_normals(pts: FloatArray, cfg: MatcherConfig) -> FloatArray:
    """Unit surface normals (n, 2) in the robot frame; ``(0, 0)`` where there is none.

    Each point's normal is that of a line fitted (principal axes of the scatter) to its
    scan-order neighbours within a radius: every consecutive neighbour out to the
    farthest one within it, found by bisection over the offset on each side. The radius
    is ``normal_radius_m``, or ``normal_spacing_radius`` times the gap to the nearer scan
    neighbour where the points are sparser (far away, at grazing incidence), at most
    ``normal_max_radius_m``. Points with too few neighbours, or a scatter too thick for
    a line (a corner, clutter), get no normal. A wide fit matters: neighbouring beams of
    a wall close to the laser are a few millimetres apart, and their range noise would
    turn the normal of a two-point tangent anywhere, inventing information along a
    featureless duct.
    """
    n = pts.shape[0]
    out = np.zeros((n, 2))
    if n < cfg.normal_min_points:
        return out
    index, base, sign, reach = _normal_rows(n, cfg.normal_max_neighbours)
    # squared radius of each row (rows [0, n) look back along the scan, rows [n, 2n) ahead)
    r2 = _normal_radius_squared(pts, cfg)
    centre = pts.take(base, axis=0)  # (2n, 2); ``take`` gathers rows faster than [ ]
    lo = np.zeros(2 * n, dtype=np.intp)
    end = reach + 1  # one past the top of each row's interval [lo, end)
    # each step at least halves every row's interval; a row already settled (a single
    # offset left, a point within the radius or the centre itself) stays as it is
    for _ in range(int(reach.max()).bit_length()):
        mid = (lo + end) >> 1
        offset_xy = pts.take(base + sign * mid, axis=0) - centre
        offset_xy *= offset_xy
        inside = offset_xy[:, 0] + offset_xy[:, 1] <= r2
        lo = np.where(inside, mid, lo)
        end = np.where(inside, end, mid)
    first, last = index - lo[:n], index + lo[n:] + 1  # window [first, last)
    terms = np.empty((5, n))  # x, y (centred), xx, yy, xy
    np.subtract(pts.T, pts.mean(axis=0)[:, None], out=terms[:2])
    np.multiply(terms[:2], terms[:2], out=terms[2:4])
    np.multiply(terms[0], terms[1], out=terms[4])
    sums = np.zeros((5, n + 1))  # their running sums (a window's: a difference)
    np.cumsum(terms, axis=1, out=sums[:, 1:])
    window = sums.take(last, axis=1) - sums.take(first, axis=1)
    count = (last - first).astype(np.float64)
    means = window / count  # of x, y, xx, yy, xy over each window
    variances = means[2:4] - means[:2] * means[:2]
    sxx, syy = variances[0], variances[1]
    sxy = means[4] - means[0] * means[1]
    diff = sxx - syy
    half_sum = 0.5 * (sxx + syy)
    root = np.sqrt((0.5 * diff) ** 2 + sxy**2)
    along = half_sum + root
    across = np.maximum(half_sum - root, 0.0)
    phi = 0.5 * np.arctan2(2.0 * sxy, diff)  # direction of the line
    ok = (
        (count >= cfg.normal_min_points)
        & (along > 0.0)
        & (across <= cfg.normal_max_thickness**2 * along)
    )
    out[:, 0] = np.where(ok, -np.sin(phi), 0.0)
    out[:, 1] = np.where(ok, np.cos(phi), 0.0)
    return out


@functools.lru_cache(maxsize=16)
def _normal_rows(n: int, max_neighbours: int) -> tuple[IntpArray, IntpArray, IntpArray, IntpArray]:
    """``scan_normals``' search rows for ``n`` points (read-only; cached, as scans keep
    about as many points): the point indices, then for each row its centre point, its
    direction along the scan and the farthest offset it may reach (rows [0, n) look
    back, rows [n, 2n) ahead)."""
    index = np.arange(n, dtype=np.intp)
    base = np.concatenate([index, index])
    sign = np.ones(2 * n, dtype=np.intp)
    sign[:n] = -1
    reach = np.minimum(np.concatenate([index, n - 1 - index]), max_neighbours)
    for rows in (index, base, sign, reach):
        rows.setflags(write=False)
    return index, base, sign, reach


def _normal_radius_squared(pts: FloatArray, cfg: MatcherConfig) -> FloatArray | float:
    """``scan_normals``' squared search radius of each row (2n,): ``normal_radius_m``, or
    ``normal_spacing_radius`` times the gap to the nearer scan neighbour, within
    ``normal_max_radius_m``. Without the spacing term (``normal_spacing_radius`` 0) one
    radius for all: the same number, as a float."""
    if cfg.normal_spacing_radius == 0.0:  # the clip of 0 * gap (the points are finite)
        radius_m = min(max(0.0, cfg.normal_radius_m), cfg.normal_max_radius_m)
        return radius_m * radius_m
    n = pts.shape[0]
    step = np.hypot(np.diff(pts[:, 0]), np.diff(pts[:, 1]))
    gap = np.empty(n)  # to the nearer scan neighbour
    gap[:-1] = step
    gap[-1] = np.inf
    np.minimum(gap[1:], step, out=gap[1:])
    radius = np.clip(cfg.normal_spacing_radius * gap, cfg.normal_radius_m, cfg.normal_max_radius_m)
    return np.concatenate([radius**2, radius**2])


def _normal_information(
    normals: FloatArray, pts: FloatArray, pose: FloatArray, unit_info: float
) -> FloatArray:
    """Point-to-line information (3, 3) of the scan at ``pose``: rows ``[n, n x p]`` of
    the map-frame normals and points. Free of the staircase a rasterised wall leaves in
    the distance field's gradient."""
    c, s = math.cos(pose[2]), math.sin(pose[2])
    jac = np.empty((pts.shape[0], 3))
    nx = np.subtract(c * normals[:, 0], s * normals[:, 1], out=jac[:, 0])
    ny = np.add(s * normals[:, 0], c * normals[:, 1], out=jac[:, 1])
    rx = c * pts[:, 0] - s * pts[:, 1]
    ry = s * pts[:, 0] + c * pts[:, 1]
    jac[:, 2] = -nx * ry + ny * rx
    return np.asarray(jac.T @ jac * unit_info, dtype=np.float64)


def constrained_basis(info: FloatArray, unit_info: float, cfg: MatcherConfig) -> FloatArray:
    """The directions (3, k) of the pose that ``info`` constrains, as pose-space columns
    (orthonormal in metres and radians x ``rotation_scale_m``).

    A direction is constrained when it holds the information of at least
    ``min_constraint_points`` ideal points. The one degeneracy a planar scan has in
    practice, parallel walls, leaves a pure translation along them free: that direction
    is taken from the translation block alone (a heading component of it would be noise,
    and would let every heading correction slide the pose along the duct); the rest is
    split by the eigenvectors of what remains.
    """
    threshold = cfg.min_constraint_points * unit_info
    scale = np.array([1.0, 1.0, 1.0 / cfg.rotation_scale_m])  # u = pose / scale
    scaled = info * scale[:, None] * scale[None, :]
    t_val, t_vec = np.linalg.eigh(0.5 * (info[:2, :2] + info[:2, :2].T))
    candidates = _EYE3
    if t_val[1] < threshold:  # no wall at all: at most the heading
        candidates = np.array([[0.0], [0.0], [1.0]])
    elif t_val[0] < threshold:  # parallel walls: free along them
        candidates = np.array([[t_vec[0, 1], 0.0], [t_vec[1, 1], 0.0], [0.0, 1.0]])
    reduced = candidates.T @ scaled @ candidates
    eigval, eigvec = np.linalg.eigh(0.5 * (reduced + reduced.T))
    unit = candidates @ eigvec[:, eigval >= threshold]
    return np.asarray(unit * scale[:, None], dtype=np.float64)


def covariance_in_basis(info: FloatArray, basis: FloatArray, cfg: MatcherConfig) -> FloatArray:
    """Covariance (3, 3) of ``info`` restricted to the directions ``basis``
    (``constrained_basis``); ``max_variance`` along every other direction."""
    scale = np.array([1.0, 1.0, 1.0 / cfg.rotation_scale_m])
    unit = basis / scale[:, None]  # orthonormal columns in u = pose / scale
    k = unit.shape[1]
    free = _orthogonal_complement(unit)
    cov_u = free @ free.T * cfg.max_variance
    if k:
        scaled_info = info * scale[:, None] * scale[None, :]
        reduced = unit.T @ scaled_info @ unit
        reduced_cov = covariance_from_information(reduced, cfg.max_variance)
        cov_u = cov_u + unit @ reduced_cov @ unit.T
    cov = cov_u * scale[:, None] * scale[None, :]
    return np.asarray(0.5 * (cov + cov.T), dtype=np.float64)


def information_in_basis(info: FloatArray, basis: FloatArray, cfg: MatcherConfig) -> FloatArray:
    """``info`` (3, 3) with every direction outside ``basis`` (``constrained_basis``)
    projected out: a rank-deficient information, zero along the free directions."""
    scale = np.array([1.0, 1.0, 1.0 / cfg.rotation_scale_m])
    unit = basis / scale[:, None]
    projector = unit @ unit.T  # in u = pose / scale
    scaled = info * scale[:, None] * scale[None, :]
    kept = projector @ scaled @ projector
    out = kept / scale[:, None] / scale[None, :]
    return np.asarray(0.5 * (out + out.T), dtype=np.float64)


def _orthogonal_complement(unit: FloatArray) -> FloatArray:
    """Orthonormal columns spanning what the orthonormal columns ``unit`` (3, k) do not
    (none at all for three of them: the projector's eigenvalues are all about 0)."""
    if unit.shape[1] == 3:
        return np.zeros((3, 0))
    projector = np.eye(3) - unit @ unit.T
    eigval, eigvec = np.linalg.eigh(projector)
    return np.asarray(eigvec[:, eigval > 0.5], dtype=np.float64)


def _score(field: DistanceField, pts: FloatArray, pose: FloatArray, hit_m: float) -> float:
    if pts.shape[0] == 0:
        return 0.0
    c, s = math.cos(pose[2]), math.sin(pose[2])
    world = np.empty_like(pts)
    world[:, 0] = pose[0] + c * pts[:, 0] - s * pts[:, 1]
    world[:, 1] = pose[1] + s * pts[:, 0] + c * pts[:, 1]
    # the share of hits: their count over the points (np.mean of the mask, exactly)
    return int(np.count_nonzero(field.nearest(world) <= hit_m)) / pts.shape[0]


def _regularised(cov: FloatArray) -> FloatArray:
    return np.asarray(0.5 * (cov + cov.T) + np.eye(3) * 1e-9, dtype=np.float64)


def covariance_from_information(info: FloatArray, max_variance: float) -> FloatArray:
    """Inverse of a (possibly singular) information matrix, eigenvalues capped."""
    sym = 0.5 * (info + info.T)
    eigval, eigvec = np.linalg.eigh(sym)
    variances = 1.0 / np.maximum(eigval, 1.0 / max_variance)
    return np.asarray((eigvec * variances) @ eigvec.T, dtype=np.float64)


# -- correlative search (seeding, loop closure) ----------------------------------------


@dataclass(frozen=True, slots=True)
class SearchWindow:
    half_xy_m: float = 0.5
    half_theta_rad: float = 0.3
    step_theta_rad: float = 0.01
    coarse_factor: int = 4  # coarse translation step = this many cells
    likelihood_sigma_m: float = 0.05
    max_points: int = 200
    keep_coarse: int = 6  # coarse cells refined at full resolution
    # the covariance: the response at full resolution over +-half_xy_m around the best
    # pose (and one angle step either side), each pose weighted by
    # exp(response_points * (score - best)) (the points are not independent)
    response_points: float = 60.0


@dataclass(frozen=True, slots=True)
class SearchResult:
    pose: FloatArray
    score: float  # mean likelihood of the points at the best pose, 0..1
    covariance: FloatArray  # from the spread of the scores (Olson 2009)


def correlative_search(
    field: DistanceField,
    points_xy: FloatArray,
    centre_pose: npt.ArrayLike,
    window: SearchWindow | None = None,
) -> SearchResult:
    """Best pose of a grid of poses around ``centre_pose``, coarse to fine."""
    win = window or SearchWindow()
    pts = thin_points(np.asarray(points_xy, dtype=np.float64).reshape(-1, 2), win.max_points)
    centre = np.asarray(centre_pose, dtype=np.float64)
    res = field.resolution_m
    likelihood = np.exp(-0.5 * (field.distance_m / win.likelihood_sigma_m) ** 2).astype(np.float32)
    coarse = ndimage.maximum_filter(likelihood, size=win.coarse_factor, origin=0)
    thetas = centre[2] + np.arange(
        -win.half_theta_rad, win.half_theta_rad + 1e-9, win.step_theta_rad
    )
    coarse_step = win.coarse_factor * res
    n_coarse = math.ceil(win.half_xy_m / coarse_step)
    offsets = np.arange(-n_coarse, n_coarse + 1, dtype=np.float64) * coarse_step
    coarse_scores = np.stack(
        [_grid_scores(coarse, field, pts, theta, centre[:2], offsets, offsets) for theta in thetas]
    )  # (angles, ny, nx)
    flat_best = np.argsort(coarse_scores.ravel())[::-1][: win.keep_coarse]
    fine = (np.arange(win.coarse_factor, dtype=np.float64) - 0.5 * (win.coarse_factor - 1)) * res
    best_score, best_pose = -1.0, centre.copy()
    for flat in flat_best:
        a, iy, ix = np.unravel_index(flat, coarse_scores.shape)
        base = centre[:2] + np.array([offsets[ix], offsets[iy]])
        for theta in thetas[max(a - 1, 0) : a + 2]:
            scores = _grid_scores(likelihood, field, pts, theta, base, fine, fine)
            j = int(np.argmax(scores))
            jy, jx = divmod(j, scores.shape[1])
            if scores[jy, jx] > best_score:
                best_score = float(scores[jy, jx])
                best_pose = np.array([base[0] + fine[jx], base[1] + fine[jy], theta])
    return SearchResult(
        pose=np.array([best_pose[0], best_pose[1], float(wrap_angle(best_pose[2]))]),
        score=best_score,
        covariance=_response_covariance(likelihood, field, pts, best_pose, win),
    )


def _response_covariance(
    likelihood: F32Array, field: DistanceField, pts: FloatArray, best: FloatArray, win: SearchWindow
) -> FloatArray:
    """Covariance (3, 3) of the search response around ``best`` (Olson 2009).

    Every translation within ``half_xy_m`` at full resolution, at the best angle and one
    step either side, is scored; the poses weighted by ``exp(response_points * (score -
    max))`` give the covariance about their weighted mean. A ridge of equally good poses
    (a featureless duct) spreads along it; a sharp peak (a corner) gives about a cell.
    """
    res = field.resolution_m
    n = math.floor(win.half_xy_m / res)
    offsets = np.arange(-n, n + 1, dtype=np.float64) * res
    angles = best[2] + np.array([-1.0, 0.0, 1.0]) * win.step_theta_rad
    scores = np.stack(
        [
            _grid_scores(likelihood, field, pts, theta, best[:2], offsets, offsets)
            for theta in angles
        ]
    )  # (angles, ny, nx)
    weights = np.exp(win.response_points * (scores - scores.max()))
    da, dy, dx = np.meshgrid(angles - best[2], offsets, offsets, indexing="ij")
    poses = np.column_stack([dx.ravel(), dy.ravel(), da.ravel()])
    w = weights.ravel()
    mean = w @ poses / w.sum()
    diff = poses - mean
    cov = (diff * w[:, None]).T @ diff / w.sum()
    floor = np.diag([(res**2) / 12.0, (res**2) / 12.0, (win.step_theta_rad**2) / 12.0])
    return np.asarray(cov + floor, dtype=np.float64)


def _grid_scores(
    table: F32Array,
    field: DistanceField,
    pts: FloatArray,
    theta: float,
    base_xy: FloatArray,
    offsets_x: FloatArray,
    offsets_y: FloatArray,
) -> FloatArray:
    """Mean of ``table`` under the rotated points for every translation (ny, nx)."""
    c, s = math.cos(theta), math.sin(theta)
    res = field.resolution_m
    gx = (c * pts[:, 0] - s * pts[:, 1] + base_xy[0] - field.origin_xy[0]) / res
    gy = (s * pts[:, 0] + c * pts[:, 1] + base_xy[1] - field.origin_xy[1]) / res
    ix = np.floor(gx[None, :] + (offsets_x / res)[:, None]).astype(np.intp)  # (nx, n)
    iy = np.floor(gy[None, :] + (offsets_y / res)[:, None]).astype(np.intp)  # (ny, n)
    ny_f, nx_f = table.shape
    okx = (ix >= 0) & (ix < nx_f)
    oky = (iy >= 0) & (iy < ny_f)
    ixc = np.clip(ix, 0, nx_f - 1)
    iyc = np.clip(iy, 0, ny_f - 1)
    values = table[iyc[:, None, :], ixc[None, :, :]]  # (ny, nx, n)
    values = values * (oky[:, None, :] & okx[None, :, :])
    return np.asarray(values.mean(axis=2), dtype=np.float64)
