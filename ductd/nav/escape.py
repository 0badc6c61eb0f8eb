"""Escape manoeuvres: a turn in place then a short straight move, when following is blocked.

Pure pursuit drives towards a target point on arcs, and turns in place towards it when the
heading error is large. In a narrow duct both can be blocked at once: skewed against a
wall corner, the arc towards the target would hit it, and so would the turn towards it,
while the turn the *other* way and a few centimetres of straight driving would reach the
target (a goal just round a junction's corner), or backing straight down the robot's own
track would make room to turn (stopped in front of a hazard across the duct).

``find_escape`` searches exactly that set, which is every nearby position a differential
drive reaches in one turn and one straight leg: headings every ``HEADING_STEP_RAD`` within
+-``MAX_TURN_RAD`` of the current one, each reachable only if every footprint of the turn
(every ``TURN_SAMPLE_RAD``) keeps ``turn_margin_m`` from the local obstacles; then
straight legs of up to ``MAX_LEG_M`` forward, or backward when every point the rear edge
passes over is floor already driven (``floor_known``: the arm senses holes only ahead),
each footprint ``LEG_SAMPLE_M`` apart keeping ``leg_margin_m``. The manoeuvre whose end
is nearest the target wins (a little is charged per radian turned and for backing) if it
brings the robot at least ``MIN_GAIN_M`` nearer; otherwise there is none.

A robot already closer to the laser points than the margins (its corner against a wall's
noisy points after slip: every motion "collides" from the first step) may still back or
drive straight out, without turning: along such a leg each footprint below the margin
must be at least ``ESCAPE_STEP_M`` clearer than the one before it (or still in contact,
at zero, before the first clearer one: the costmap cannot tell the last millimetres), and
the leg must end clear of the margin. Along a wall that is locally straight, clearance
changes monotonically along a straight leg, so such a leg only moves away from it. The
shortest such leg is taken (the least motion that frees the robot; the nearer the target
among equal ones), whether or not it gains: following resumes from there.

All of it is one batch of footprint look-ups in the local costmap (a few thousand
points): about a millisecond, and only when the follower is blocked.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from .costmap import Costmap

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]

#: Candidate headings: every this much within +-MAX_TURN_RAD of the current one.
HEADING_STEP_RAD = 0.1
MAX_TURN_RAD = math.pi / 2
#: Footprints of a turn are checked this far apart.
TURN_SAMPLE_RAD = 0.05
#: Straight legs: footprints checked this far apart, up to this long.
LEG_SAMPLE_M = 0.01
MAX_LEG_M = 0.15
#: A manoeuvre must bring the robot at least this much nearer the target.
MIN_GAIN_M = 0.02
#: Below a margin, each footprint of a manoeuvre must be this much clearer than the last.
ESCAPE_STEP_M = 0.001
#: Score = distance left to the target + these charges.
TURN_CHARGE_M_PER_RAD = 0.01
REVERSE_CHARGE_M = 0.01


@dataclass(frozen=True, slots=True)
class Escape:
    """Turn in place to ``yaw_rad``, then drive ``leg_m`` straight (negative: backwards)."""

    yaw_rad: float
    leg_m: float
    end_xy: tuple[float, float]
    gain_m: float  # how much nearer the target the end is than the start

    def describe(self) -> str:
        way = "back" if self.leg_m < 0 else "ahead"
        return f"turn to {self.yaw_rad:.2f} rad, {abs(self.leg_m):.2f} m {way}"


def _cumulative_ok(
    clear: FloatArray, margin_m: float, start: FloatArray | None = None
) -> BoolArray:
    """Along axis 1 (increasing distance from the start): reachable while every sample so
    far keeps the margin. With ``start`` (the clearance per row where the motion starts,
    below the margin: leaving a contact) a sample may instead be ``ESCAPE_STEP_M`` clearer
    than the one before it, or at zero while every one before it was."""
    if start is None:
        return np.asarray(np.logical_and.accumulate(clear >= margin_m, axis=1), dtype=bool)
    before = np.concatenate([np.asarray(start, dtype=np.float64)[:, None], clear[:, :-1]], axis=1)
    in_contact = np.logical_and.accumulate(before <= 0.0, axis=1) & (clear <= 0.0)
    step_ok = (clear >= margin_m) | (clear >= before + ESCAPE_STEP_M) | in_contact
    return np.asarray(np.logical_and.accumulate(step_ok, axis=1), dtype=bool)


def find_escape(
    local: Costmap,
    pose: tuple[float, float, float],
    target_xy: tuple[float, float],
    footprint_clearance: Callable[[Costmap, FloatArray], FloatArray],
    *,
    turn_margin_m: float,
    leg_margin_m: float,
    rear_m: float,
    half_width_m: float,
    floor_known: Callable[[FloatArray], BoolArray] | None = None,
) -> Escape | None:
    """The best turn-then-straight manoeuvre towards ``target_xy`` (see the module doc).

    ``footprint_clearance(local, poses)`` gives the body clearance at each pose (n, 3).
    Backward legs are considered only with ``floor_known`` (which floor was driven)."""
    x, y, yaw = pose
    tx, ty = target_xy
    start_d = math.hypot(tx - x, ty - y)
    here = float(footprint_clearance(local, np.array([pose], dtype=np.float64))[0])

    # the turn: clearance of the footprint at every sampled heading, out both ways
    n_turn = round(MAX_TURN_RAD / TURN_SAMPLE_RAD)
    offsets = np.arange(1, n_turn + 1) * TURN_SAMPLE_RAD
    sweep = np.concatenate([offsets, -offsets])
    turn_poses = np.column_stack([np.full(2 * n_turn, x), np.full(2 * n_turn, y), yaw + sweep])
    turn_clear = footprint_clearance(local, turn_poses).reshape(2, n_turn)
    turn_ok = _cumulative_ok(turn_clear, turn_margin_m)  # (left, right) x samples
    every = max(1, round(HEADING_STEP_RAD / TURN_SAMPLE_RAD))
    picks = np.arange(every - 1, n_turn, every)
    headings = np.concatenate([[0.0], offsets[picks], -offsets[picks]])
    stuck = here < leg_margin_m  # touching now: straight out only, no turn
    reachable = np.concatenate([[True], turn_ok[0, picks], turn_ok[1, picks]])
    if stuck:
        reachable[1:] = False
    at_heading = np.concatenate([[here], turn_clear[0, picks], turn_clear[1, picks]])
    headings, at_heading = headings[reachable], at_heading[reachable]
    yaws = yaw + headings

    # the legs from each reachable heading, forward and back
    n_leg = round(MAX_LEG_M / LEG_SAMPLE_M)
    steps = np.arange(1, n_leg + 1) * LEG_SAMPLE_M
    legs = np.concatenate([steps, -steps]) if floor_known is not None else steps
    c, s = np.cos(yaws)[:, None], np.sin(yaws)[:, None]
    ex, ey = x + c * legs[None, :], y + s * legs[None, :]
    poses = np.column_stack([ex.ravel(), ey.ravel(), np.repeat(yaws, len(legs))])
    clear = footprint_clearance(local, poses).reshape(len(yaws), len(legs))
    ok = np.zeros_like(clear, dtype=bool)
    start = at_heading if stuck else None
    ok[:, :n_leg] = _cumulative_ok(clear[:, :n_leg], leg_margin_m, start)
    if floor_known is not None:
        back = _cumulative_ok(clear[:, n_leg:], leg_margin_m, start)
        # the rear edge (centre and both corners) leads when backing: over driven floor only
        rear = []
        for side in (0.0, half_width_m - 0.01, -(half_width_m - 0.01)):
            rx = ex[:, n_leg:] - c * rear_m - s * side
            ry = ey[:, n_leg:] - s * rear_m + c * side
            rear.append(floor_known(np.column_stack([rx.ravel(), ry.ravel()])))
        known = np.logical_and.reduce(rear).reshape(len(yaws), n_leg)
        ok[:, n_leg:] = back & np.logical_and.accumulate(known, axis=1)
    # touching now: only legs that end clear of the margin count, gain or not
    if stuck:
        ok &= clear >= leg_margin_m
    if not ok.any():
        return None
    dist = np.hypot(tx - ex, ty - ey)
    if stuck:
        score = np.abs(legs)[None, :] + 1e-3 * dist
    else:
        score = dist + TURN_CHARGE_M_PER_RAD * np.abs(headings)[:, None]
        score = score + np.where(legs < 0, REVERSE_CHARGE_M, 0.0)[None, :]
    score = np.where(ok, score, np.inf)
    i, j = np.unravel_index(int(np.argmin(score)), score.shape)
    gain = start_d - float(dist[i, j])
    if not math.isfinite(float(score[i, j])) or (gain < MIN_GAIN_M and not stuck):
        return None
    return Escape(float(yaws[i]), float(legs[j]), (float(ex[i, j]), float(ey[i, j])), gain)
