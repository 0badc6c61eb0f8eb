"""Manoeuvres through tight spots: a search over (x, y, heading) for a differential drive.

Pure pursuit rounds a corner on arcs and turns in place where the heading error is large;
an escape (``escape.py``) adds one turn and one straight leg. Neither passes a mitred bend
in a duct so narrow that the swept circle of a turn in place does not fit at its corner
(a 0.25 m duct for a 0.22 x 0.16 m body: the circle needs 0.142 m of clearance, the
corner gives 0.125 m), although the bend is passable: its free configuration space is
connected with centimetres to spare, through a sequence of partial turns and short
straight legs (drive into the corner, turn a little, back a little, turn again, ...).

``find_manoeuvre`` searches that space (a hybrid A*, as in Nav2's Smac planner, with the
motions a differential drive makes in a tight spot): from the robot's pose, every node
may drive ``STEP_M`` straight ahead, back (over floor already driven only: the arm senses
holes only ahead), or turn in place by ``TURN_RAD`` either way; a successor is kept when
its footprint (and every ``TURN_SAMPLES`` footprint of a turn) keeps ``margin_m`` from
the local costmap's obstacles, or, below the margin, when it is clearer than its parent
(a body against the wall's noisy points may move out). Nodes are merged per
``CELL_M`` cell and heading step (headings are the start heading plus whole turn steps,
so turns are exact). The cost is the distance driven (backing counted ``REVERSE_FACTOR``
times), ``TURN_COST_M`` per turn step and ``SWITCH_COST_M`` per change between driving,
backing and turning (fewer, longer legs); the heuristic is the straight-line distance to
the target. The search ends at a node within ``GOAL_TOLERANCE_M`` of the target whose
heading is within ``goal_heading_tol_rad`` of the wanted one (a last turn then faces
exactly that way where it fits: left skewed in a narrow duct, the robot could neither
drive on nor straighten up), or after ``max_expansions``.

Clearance is the exact distance to the local costmap's points and hazard discs
(``Costmap.clearance_exact``), sampled once on a ``FIELD_CELL_M`` grid over the search's
box and interpolated: the costmap's own grid counts a cell holding a wall point as
touching, which takes up to a cell (2.5 cm) off every clearance, and such a bend has
about two centimetres to spare.

The result is a list of ``Escape`` steps (turn to a heading, then one straight leg), which
the path follower carries out one by one with the same exact clearance.
"""

from __future__ import annotations

import heapq
import math
from collections.abc import Callable

import numpy as np
import numpy.typing as npt

from .costmap import place_at_poses
from .escape import Escape

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]

#: A straight motion primitive (m) and an in-place turn step (rad).
STEP_M = 0.02
TURN_RAD = math.pi / 24
#: Footprints checked along one turn step (its end included).
TURN_SAMPLES = 3
#: Nodes closer than this (and at the same heading step) are one.
CELL_M = 0.015
#: Charges (m): per turn step, per change of motion kind; backing costs this factor more.
TURN_COST_M = 0.03
SWITCH_COST_M = 0.04
REVERSE_FACTOR = 1.5
#: The target is reached within this distance.
GOAL_TOLERANCE_M = 0.03
#: Below the margin, a successor must be this much clearer than its parent.
LEAVE_STEP_M = 0.001
#: The clearance field's cell, and how far around the start and the target it reaches.
FIELD_CELL_M = 0.01
FIELD_MARGIN_M = 0.35

FORWARD, BACKWARD, LEFT, RIGHT = 0, 1, 2, 3


def _successor_poses(x: float, y: float, yaw: float) -> FloatArray:
    """Poses (2 + 2 * TURN_SAMPLES, 3): the forward end, the backward end, the left turn's
    samples, the right turn's samples (each turn's last sample is its end)."""
    c, s = math.cos(yaw), math.sin(yaw)
    turns = np.arange(1, TURN_SAMPLES + 1) * (TURN_RAD / TURN_SAMPLES)
    out = np.empty((2 + 2 * TURN_SAMPLES, 3))
    out[0] = (x + STEP_M * c, y + STEP_M * s, yaw)
    out[1] = (x - STEP_M * c, y - STEP_M * s, yaw)
    out[2:, 0] = x
    out[2:, 1] = y
    out[2 : 2 + TURN_SAMPLES, 2] = yaw + turns
    out[2 + TURN_SAMPLES :, 2] = yaw - turns
    return out


def _rear_points(pose: FloatArray, rear_m: float, half_width_m: float) -> FloatArray:
    """The rear edge's centre and corners (1 cm inside) at ``pose``: what leads when backing."""
    x, y, yaw = pose
    c, s = math.cos(yaw), math.sin(yaw)
    sides = np.array([0.0, half_width_m - 0.01, -(half_width_m - 0.01)])
    return np.column_stack([x - c * rear_m - s * sides, y - s * rear_m + c * sides])


def _wrap(angle: float) -> float:
    return math.remainder(angle, 2.0 * math.pi)


class ClearanceField:
    """Exact clearance sampled on a grid of ``FIELD_CELL_M`` over a box, read bilinearly;
    0 outside the box (nothing is known to be clear there)."""

    def __init__(
        self,
        clearance_xy: Callable[[FloatArray], FloatArray],
        box_xy: tuple[float, float, float, float],
        cell_m: float = FIELD_CELL_M,
    ) -> None:
        x0, y0, x1, y1 = box_xy
        self.cell_m = cell_m
        self.origin = (x0, y0)
        self.nx = max(2, math.ceil((x1 - x0) / cell_m))
        self.ny = max(2, math.ceil((y1 - y0) / cell_m))
        cx = x0 + cell_m * np.arange(self.nx)
        cy = y0 + cell_m * np.arange(self.ny)
        self.samples = np.column_stack([np.tile(cx, self.ny), np.repeat(cy, self.nx)])
        clearance = np.asarray(clearance_xy(self.samples), dtype=np.float64)
        self.values = clearance.reshape(self.ny, self.nx)

    def forget_unknown(self, known_xy: Callable[[FloatArray], BoolArray]) -> None:
        """Clearance 0 at the samples where ``known_xy`` is False (nothing known there)."""
        known = np.asarray(known_xy(self.samples), dtype=bool).reshape(self.ny, self.nx)
        self.values = np.where(known, self.values, 0.0)

    def at(self, xy: FloatArray) -> FloatArray:
        nx, ny = self.nx, self.ny
        fx = (xy[:, 0] - self.origin[0]) / self.cell_m
        fy = (xy[:, 1] - self.origin[1]) / self.cell_m
        inside = (fx >= 0.0) & (fx <= nx - 1) & (fy >= 0.0) & (fy <= ny - 1)
        c0 = np.floor(fx).astype(np.intp)
        r0 = np.floor(fy).astype(np.intp)
        np.minimum(np.maximum(c0, 0, out=c0), nx - 2, out=c0)  # np.clip, in place
        np.minimum(np.maximum(r0, 0, out=r0), ny - 2, out=r0)
        tx, ty = fx - c0, fy - r0
        flat = self.values.ravel()
        i = r0 * nx + c0
        a, b, c, d = flat[i], flat[i + 1], flat[i + nx], flat[i + nx + 1]
        out = a + (b - a) * tx + (c - a) * ty + (a - b - c + d) * (tx * ty)
        return np.where(inside, out, 0.0)


def footprint_min(
    clearance_xy: Callable[[FloatArray], FloatArray], poses: FloatArray, perimeter: FloatArray
) -> FloatArray:
    """Smallest clearance over the footprint's perimeter samples at each pose (n, 3)."""
    d = clearance_xy(place_at_poses(poses, perimeter))
    return np.asarray(d, dtype=np.float64).reshape(len(poses), len(perimeter)).min(axis=1)


def manoeuvre_field(
    clearance_xy: Callable[[FloatArray], FloatArray],
    pose: tuple[float, float, float],
    target_xy: tuple[float, float],
    *,
    bounds_xy: tuple[float, float, float, float] | None = None,
    space_known: Callable[[FloatArray], BoolArray] | None = None,
) -> ClearanceField | None:
    """The clearance a search from ``pose`` to ``target_xy`` reads: ``clearance_xy``
    sampled over the box around both (``FIELD_MARGIN_M``) within ``bounds_xy``, and 0
    where ``space_known`` is False; None when that box is empty. One field serves the
    searches at several margins."""
    x0, y0 = float(pose[0]), float(pose[1])
    tx, ty = float(target_xy[0]), float(target_xy[1])
    box = (
        min(x0, tx) - FIELD_MARGIN_M,
        min(y0, ty) - FIELD_MARGIN_M,
        max(x0, tx) + FIELD_MARGIN_M,
        max(y0, ty) + FIELD_MARGIN_M,
    )
    if bounds_xy is not None:
        box = (
            max(box[0], bounds_xy[0]),
            max(box[1], bounds_xy[1]),
            min(box[2], bounds_xy[2]),
            min(box[3], bounds_xy[3]),
        )
    if box[2] - box[0] < 2 * FIELD_CELL_M or box[3] - box[1] < 2 * FIELD_CELL_M:
        return None
    field = ClearanceField(clearance_xy, box)
    if space_known is not None:
        field.forget_unknown(space_known)
    return field


def find_manoeuvre(
    clearance_xy: Callable[[FloatArray], FloatArray],
    pose: tuple[float, float, float],
    target_xy: tuple[float, float],
    target_yaw: float | None,
    perimeter: FloatArray,
    *,
    margin_m: float,
    rear_m: float,
    half_width_m: float,
    bounds_xy: tuple[float, float, float, float] | None = None,
    floor_known: Callable[[FloatArray], BoolArray] | None = None,
    space_known: Callable[[FloatArray], BoolArray] | None = None,
    goal_heading_tol_rad: float = 0.15,
    max_turn_rad: float = math.inf,
    max_expansions: int = 6000,
) -> list[Escape] | None:
    """The cheapest sequence of turns and straight legs from ``pose`` to ``target_xy``
    (heading within ``goal_heading_tol_rad`` of ``target_yaw`` when given), as escape
    steps; ``None`` when the search finds none (see the module doc). ``clearance_xy``
    gives the exact clearance at points (n, 2), valid inside ``bounds_xy``;
    ``space_known`` tells which points the laser has seen or the robot has driven: the
    footprint stays there (the local costmap holds only the walls seen, so space never
    seen, behind the start, would look clear). No heading along the way differs from the
    start's by more than ``max_turn_rad``."""
    field = manoeuvre_field(
        clearance_xy, pose, target_xy, bounds_xy=bounds_xy, space_known=space_known
    )
    if field is None:
        return None
    return search_manoeuvre(
        field,
        pose,
        target_xy,
        target_yaw,
        perimeter,
        margin_m=margin_m,
        rear_m=rear_m,
        half_width_m=half_width_m,
        floor_known=floor_known,
        goal_heading_tol_rad=goal_heading_tol_rad,
        max_turn_rad=max_turn_rad,
        max_expansions=max_expansions,
    )


def search_manoeuvre(
    field: ClearanceField,
    pose: tuple[float, float, float],
    target_xy: tuple[float, float],
    target_yaw: float | None,
    perimeter: FloatArray,
    *,
    margin_m: float,
    rear_m: float,
    half_width_m: float,
    floor_known: Callable[[FloatArray], BoolArray] | None = None,
    goal_heading_tol_rad: float = 0.15,
    max_turn_rad: float = math.inf,
    max_expansions: int = 6000,
) -> list[Escape] | None:
    """``find_manoeuvre``'s search, on a field made by ``manoeuvre_field``."""
    x0, y0, yaw0 = (float(v) for v in pose)
    tx, ty = float(target_xy[0]), float(target_xy[1])

    def footprint_clearance(poses: FloatArray) -> FloatArray:
        return footprint_min(field.at, poses, perimeter)

    start_clear = float(footprint_clearance(np.array([[x0, y0, yaw0]]))[0])
    # node: x, y, heading step k (yaw = yaw0 + k * TURN_RAD), clearance, the motion into it
    xs, ys, ks, clears, kinds, parents = [x0], [y0], [0], [start_clear], [-1], [-1]
    best_g = {(0, 0, 0): 0.0}
    heap: list[tuple[float, float, int]] = [(math.hypot(tx - x0, ty - y0), 0.0, 0)]
    steps = round(2.0 * math.pi / TURN_RAD)
    expansions = 0
    while heap and expansions < max_expansions:
        _, g, node = heapq.heappop(heap)
        x, y, k = xs[node], ys[node], ks[node]
        key = (round((x - x0) / CELL_M), round((y - y0) / CELL_M), k % steps)
        if g > best_g.get(key, math.inf) + 1e-12:
            continue  # a cheaper way here was expanded already
        yaw = yaw0 + k * TURN_RAD
        if math.hypot(tx - x, ty - y) <= GOAL_TOLERANCE_M and (
            target_yaw is None or abs(_wrap(target_yaw - yaw)) <= goal_heading_tol_rad
        ):
            plan = _steps(xs, ys, ks, kinds, parents, node, yaw0, (x0, y0), (tx, ty))
            if target_yaw is not None:  # end facing exactly along the path, if that fits
                turn = _wrap(target_yaw - yaw)
                n = max(2, math.ceil(abs(turn) / (TURN_RAD / TURN_SAMPLES)) + 1)
                yaws = yaw + np.linspace(0.0, turn, n)[1:]
                align = np.column_stack([np.full(n - 1, x), np.full(n - 1, y), yaws])
                if float(footprint_clearance(align).min()) >= margin_m:
                    plan.append(Escape(_wrap(target_yaw), 0.0, (x, y), plan[-1].gain_m))
            return plan
        expansions += 1
        poses = _successor_poses(x, y, yaw)
        clear = footprint_clearance(poses)
        here = clears[node]
        for kind in (FORWARD, BACKWARD, LEFT, RIGHT):
            if kind == FORWARD:
                rows, cost, k_new = clear[0:1], STEP_M, k
            elif kind == BACKWARD:
                if (
                    floor_known is None
                    or not floor_known(_rear_points(poses[1], rear_m, half_width_m)).all()
                ):
                    continue
                rows, cost, k_new = clear[1:2], STEP_M * REVERSE_FACTOR, k
            elif kind == LEFT:
                rows, cost, k_new = clear[2 : 2 + TURN_SAMPLES], TURN_COST_M, k + 1
            else:
                rows, cost, k_new = clear[2 + TURN_SAMPLES :], TURN_COST_M, k - 1
            if abs(k_new) * TURN_RAD > max_turn_rad + 1e-9:
                continue
            worst = float(rows.min())
            if worst <= 0.0 or (worst < margin_m and worst < here + LEAVE_STEP_M):
                continue  # too near an obstacle, and not moving away from it
            if kinds[node] != kind:
                cost += SWITCH_COST_M
            end = poses[0] if kind == FORWARD else poses[1] if kind == BACKWARD else (x, y)
            nx, ny = float(end[0]), float(end[1])
            g_new = g + cost
            new_key = (round((nx - x0) / CELL_M), round((ny - y0) / CELL_M), k_new % steps)
            if g_new >= best_g.get(new_key, math.inf):
                continue
            best_g[new_key] = g_new
            xs.append(nx)
            ys.append(ny)
            ks.append(k_new)
            clears.append(float(rows[-1]))
            kinds.append(kind)
            parents.append(node)
            heapq.heappush(heap, (g_new + math.hypot(tx - nx, ty - ny), g_new, len(xs) - 1))
    return None


def _steps(
    xs: list[float],
    ys: list[float],
    ks: list[int],
    kinds: list[int],
    parents: list[int],
    node: int,
    yaw0: float,
    start_xy: tuple[float, float],
    target_xy: tuple[float, float],
) -> list[Escape]:
    """The motions back from ``node`` to the start, as escape steps: each run of turns and
    the straight run after it (one way) is one step."""
    chain = []
    while parents[node] >= 0:
        chain.append(node)
        node = parents[node]
    chain.reverse()
    start_d = math.hypot(target_xy[0] - start_xy[0], target_xy[1] - start_xy[1])
    steps: list[Escape] = []
    k = 0
    leg = 0.0
    leg_kind = -1
    for n in chain:
        kind = kinds[n]
        if kind in (LEFT, RIGHT):
            if leg != 0.0:
                steps.append(_escape(yaw0 + k * TURN_RAD, leg, xs[n], ys[n], target_xy, start_d))
                leg, leg_kind = 0.0, -1
            k = ks[n]
            continue
        if leg != 0.0 and kind != leg_kind:  # driving then backing without a turn
            p = parents[n]
            steps.append(_escape(yaw0 + k * TURN_RAD, leg, xs[p], ys[p], target_xy, start_d))
            leg = 0.0
        leg += STEP_M if kind == FORWARD else -STEP_M
        leg_kind = kind
    last = chain[-1] if chain else node
    if leg != 0.0 or not steps:
        steps.append(_escape(yaw0 + k * TURN_RAD, leg, xs[last], ys[last], target_xy, start_d))
    return steps


def _escape(
    yaw: float,
    leg_m: float,
    x: float,
    y: float,
    target_xy: tuple[float, float],
    start_d: float,
) -> Escape:
    gain = start_d - math.hypot(target_xy[0] - x, target_xy[1] - y)
    return Escape(_wrap(yaw), leg_m, (x, y), gain)
