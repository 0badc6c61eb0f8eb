"""How far a laser beam without a return may clear the map.

A beam with no return is either open space beyond the scanner's range (straight down a
long duct) or a *dropout*: a return lost on a dark or glancing patch of wall, often only
0.2 m away. The live map clears a fixed distance along beams of the first kind, so that
the duct ahead is free before anything in it is in range. Along a dropout that clearing
runs straight through the wall and opens free space outside the duct, which the explorer
then chases.

The two are told apart by their neighbours: a dropout is a short run of missing beams
(at most ``max_run``) between two returns, and the wall it missed lies about as far as
theirs; its reach is the nearer of the two neighbouring ranges, less ``margin_m``. A longer
run of missing beams is open space and clears ``open_m``.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]


def _run_lengths(missing: BoolArray) -> npt.NDArray[np.int64]:
    """For every beam, the length of the run of consecutive missing beams it is in (0 for
    a beam with a return)."""
    starts = missing & ~np.concatenate([[False], missing[:-1]])
    run_id = np.cumsum(starts) * missing  # 0 for returns, 1.. for each run
    return np.where(missing, np.bincount(run_id)[run_id], 0).astype(np.int64)


def no_return_reach_m(
    ranges_m: npt.ArrayLike,
    hit: npt.ArrayLike,
    open_m: float,
    *,
    max_run: int = 3,
    margin_m: float = 0.05,
) -> FloatArray:
    """Clearing distance per beam: its range where ``hit``; for a missing beam in a run of
    at most ``max_run`` between two returns, the nearer neighbouring range less
    ``margin_m`` (at least 0); for any other missing beam, ``open_m``."""
    r = np.asarray(ranges_m, dtype=np.float64).reshape(-1)
    h = np.asarray(hit, dtype=bool).reshape(-1)
    if r.shape != h.shape:
        raise ValueError(f"{len(r)} ranges but {len(h)} hit flags")
    n = len(r)
    reach = np.where(h, r, float(open_m))
    if n == 0 or h.all() or not h.any():
        return reach
    idx = np.arange(n)
    # the nearest return on each side of every beam (-1 / n where there is none)
    left = np.maximum.accumulate(np.where(h, idx, -1))
    right = np.minimum.accumulate(np.where(h, idx, n)[::-1])[::-1]
    bounded = ~h & (left >= 0) & (right < n) & (_run_lengths(~h) <= max_run)
    near = np.minimum(r[np.clip(left, 0, n - 1)], r[np.clip(right, 0, n - 1)])
    reach[bounded] = np.maximum(near[bounded] - margin_m, 0.0)
    return reach
