"""SLAM in the daemon in the simulated ducts (script, not a test): figures to print.

    python benchmarks/bench_straight_duct.py [distance_m] [--paced TIME_SCALE]

1. Out and back along the 40 m featureless duct (``configs/worlds/straight40.toml``,
   default 40 m each way) with the default (realistic) slip and noise: the end error of
   the fused ``map`` pose and of the ``odom`` pose (wheels + gyro, no scan matches) as a
   fraction of the distance travelled (target 1 %), the largest error along the duct,
   across it and in heading on the way, and the loop closures. (The wheels' bias
   cancels out and back, so the end error alone flatters the along-duct count: the
   largest error along it, at the far end, is the one to watch.)
2. Around the loop of ``configs/worlds/loop.toml`` (``tests/drives.py`` ``LOOP_ROUTE``):
   the corrections applied, the end error, and the final map against the world's walls:
   stretches of wall mapped twice (``tests/test_slam_sim.py`` ``doubled_walls``), the
   fractions of occupied cells farther than 2 and 3 cells from a true wall.

Both run the whole daemon in fast-forward, the drive steering on ground truth from
inside its event loop (``tests/simff.py``); ``--paced`` runs the straight duct paced
instead, with the operator in a second Zenoh session (``tests/simrun.py``; above a time
scale of 8 this machine cannot keep up). For each run: the wall time and the time one
scan takes in the mapping task (``slam_scan_*`` counters: the worst, the p95 of the
last 1000, how many over 25 ms).
"""

from __future__ import annotations

import argparse
import math
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from drivers.sim.geometry import WorldGeometry  # noqa: E402
from drivers.sim.world import load_world  # noqa: E402
from ductd.bus import topics  # noqa: E402
from tests.drives import LOOP_ROUTE, OutAndBack, Route, travelled_m, wall_distances  # noqa: E402
from tests.simff import run_fast  # noqa: E402
from tests.simrun import run_sim  # noqa: E402
from tests.test_slam_sim import _occupied_world_xy, doubled_walls  # noqa: E402

WORLDS = ROOT / "configs" / "worlds"
OPTIONS = {"mapping": True, "interlock": False}  # scripted drives


def _timing(counters: dict[str, int]) -> str:
    return (
        f"scan time in the mapping task: worst {counters.get('slam_scan_max_us', 0) / 1e3:.1f} ms, "
        f"p95 {counters.get('slam_scan_p95_us', 0) / 1e3:.1f} ms (last 1000), "
        f"{counters.get('slam_scans_over_25ms', 0)} over 25 ms"
    )


def straight(distance_m: float, paced: float | None) -> None:
    drive = OutAndBack(distance_m)
    world = WORLDS / "straight40.toml"
    if paced is None:
        run = run_fast(
            world,
            drive,
            lambda: drive.phase == "done",
            max_duration_s=2.5 * distance_m / 0.1,
            record=[topics.SIM_POSE, topics.POSE, topics.ODOM],
            daemon_options=OPTIONS,
        )
        messages, counters, wall_s = run.messages, run.result.counters, run.wall_s
    else:
        with tempfile.TemporaryDirectory(prefix="ductd-", dir="/tmp") as folder:
            recorded = run_sim(
                world,
                f"unixsock-stream/{folder}/z.sock",
                duration_s=2.0 * distance_m / 0.1 + 20.0,
                drive=drive,
                time_scale=paced,
                daemon_options=OPTIONS,
            )
        messages, counters = recorded.messages, recorded.result.counters
        wall_s = recorded.result.wall_time_s
    truth, fused, odom = messages["sim/pose"], messages["pose"], messages["odom"]
    travelled = travelled_m(truth)
    fused_err = math.hypot(fused[-1].x_m - truth[-1].x_m, fused[-1].y_m - truth[-1].y_m)
    odom_err = math.hypot(odom[-1].x_m - truth[-1].x_m, odom[-1].y_m - truth[-1].y_m)
    stamps = np.array([p.stamp_s for p in truth])
    index = np.minimum(np.searchsorted(stamps, [f.stamp_s for f in fused]), stamps.size - 1)
    # fused minus true (x, y, yaw) at each fused pose's instant; along the duct the
    # wheels' bias cancels out and back, so the end error alone hides it
    true_xyt = np.array([(p.x_m, p.y_m, p.yaw_rad) for p in truth])[index]
    error = np.array([(f.x_m, f.y_m, f.yaw_rad) for f in fused]) - true_xyt
    along, across = np.abs(error[:, :2]).max(axis=0)
    turn = np.abs((error[:, 2] + math.pi) % (2 * math.pi) - math.pi).max()
    how = f"paced x{paced:g}" if paced else "fast-forward"
    print(f"straight duct, {distance_m:g} m out and back ({how})")
    print(f"  phase at the end: {drive.phase} (want done); wall {wall_s:.1f} s")
    print(f"  travelled {travelled:.2f} m; true end ({truth[-1].x_m:.3f}, {truth[-1].y_m:.3f})")
    print(f"  fused end error {fused_err:.3f} m = {100 * fused_err / travelled:.2f}% of travel")
    print(f"  odom  end error {odom_err:.3f} m = {100 * odom_err / travelled:.2f}% of travel")
    print(
        f"  fused on the way: along the duct at most {along:.3f} m, across at most "
        f"{across:.3f} m, heading {turn:.3f} rad"
    )
    print(
        f"  scans {counters.get('slam_scans', 0)}, matched {counters.get('slam_matched', 0)}, "
        f"corrections from loop closures {counters.get('slam_loops', 0)}"
    )
    print(f"  {_timing(counters)}")


def loop() -> None:
    world_path = WORLDS / "loop.toml"
    drive = Route(LOOP_ROUTE)
    with tempfile.TemporaryDirectory(prefix="ductd-map-", dir="/tmp") as folder:
        map_dir = Path(folder)
        run = run_fast(
            world_path,
            drive,
            lambda: drive.done,
            max_duration_s=600.0,
            record=[topics.SIM_POSE, topics.POSE, topics.ODOM],
            daemon_options={**OPTIONS, "map_dir": map_dir},
        )
        world = load_world(world_path)
        occupied = _occupied_world_xy(map_dir, (world.start.x, world.start.y, world.start.yaw))
    walls = WorldGeometry(world).walls
    distance = wall_distances(occupied, walls)
    truth, fused, odom = run.of("sim/pose")[-1], run.of("pose")[-1], run.of("odom")[-1]
    travelled = travelled_m(run.of("sim/pose"))
    fused_err = math.hypot(fused.x_m - truth.x_m, fused.y_m - truth.y_m)
    odom_err = math.hypot(odom.x_m - truth.x_m, odom.y_m - truth.y_m)
    counters = run.result.counters
    print("loop world")
    print(f"  route done: {drive.done}; wall {run.wall_s:.1f} s; travelled {travelled:.2f} m")
    print(f"  corrections from loop closures {counters.get('slam_loops', 0)}")
    print(f"  fused end error {fused_err:.3f} m, odom {odom_err:.3f} m")
    print(
        f"  map: {occupied.shape[0]} occupied cells; stretches of wall mapped twice "
        f"{doubled_walls(occupied, walls)}; farther than 2 cells from a true wall "
        f"{100 * np.mean(distance > 0.10):.1f}%, than 3 cells {100 * np.mean(distance > 0.15):.1f}%"
    )
    print(f"  {_timing(counters)}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("distance", nargs="?", type=float, default=40.0, help="m each way")
    parser.add_argument("--paced", type=float, help="time scale: run paced, not fast-forward")
    args = parser.parse_args()
    straight(args.distance, args.paced)
    loop()


if __name__ == "__main__":
    main()
