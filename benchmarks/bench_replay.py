"""Replays of simulated missions against their truth (plain script, not a test).

    python benchmarks/bench_replay.py RUN_DIR [RUN_DIR ...] [--jobs N] [--out DIR]

Each RUN_DIR is a run folder of ``ductd sim`` or ``ductd bench explore --out`` (it holds
``recording/``, ``trajectory.csv`` with the truth and ``world.toml``). Every recording is
replayed through the fusion and mapping code of this tree (``ductd replay``), and one row
per run gives the replayed poses against the truth (mean and p95 position error, heading
rms, scan-to-scan jitter), the explored fraction of the replayed map beside the mission's
own, and the processor time of the replay. Run it on the same folders before and after a
change to fusion or SLAM: the runs' robot paths are fixed by their recordings, so the
figures differ only by what the change does.
"""

from __future__ import annotations

import argparse
import resource
import sys
import tempfile
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path

from ductd.record.replay import replay_recording


@dataclass(frozen=True)
class Row:
    run: str
    scans: int
    mean_mm: float
    p95_mm: float
    heading_mrad: float
    jitter_mm: float
    explored: float | None
    mission_explored: float | None
    mission_mean_mm: float | None
    cpu_s: float


def replay_one(run_dir: Path, out_root: Path) -> Row:
    """One run folder replayed into ``out_root / its name``."""
    usage0 = resource.getrusage(resource.RUSAGE_SELF)
    cpu0 = usage0.ru_utime + usage0.ru_stime
    replayed = replay_recording(run_dir / "recording", out_root / run_dir.name)
    usage = resource.getrusage(resource.RUSAGE_SELF)
    cpu_s = usage.ru_utime + usage.ru_stime - cpu0
    truth = replayed.truth
    if truth is None:
        raise RuntimeError(f"{run_dir}: no true trajectory in trajectory.csv (a field run?)")
    return Row(
        run=run_dir.name,
        scans=replayed.scans,
        mean_mm=1000 * truth.replayed.mean_m,
        p95_mm=1000 * truth.replayed.p95_m,
        heading_mrad=1000 * truth.replayed.heading_rms_rad,
        jitter_mm=1000 * truth.replayed.jitter_rms_m,
        explored=truth.explored_fraction,
        mission_explored=truth.recorded_explored_fraction,
        mission_mean_mm=None if truth.recorded is None else 1000 * truth.recorded.mean_m,
        cpu_s=cpu_s,
    )


def _percent(value: float | None) -> str:
    return "-" if value is None else f"{100 * value:.1f}"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("runs", nargs="+", type=Path, help="run folders of simulated missions")
    parser.add_argument("--jobs", type=int, default=1, help="replays at once (processes)")
    parser.add_argument("--out", type=Path, help="folder for the replays (default: a temp)")
    args = parser.parse_args()
    if args.jobs < 1:
        parser.error(f"--jobs must be at least 1, got {args.jobs}")
    for run in args.runs:
        if not (run / "recording").is_dir() or not (run / "trajectory.csv").is_file():
            parser.error(f"{run}: no recording/ or trajectory.csv (a run folder of ductd sim?)")
    with tempfile.TemporaryDirectory(prefix="bench-replay-") as tmp:
        out_root = args.out or Path(tmp)
        out_root.mkdir(parents=True, exist_ok=True)
        print(f"replaying {len(args.runs)} recordings, {args.jobs} at a time ...", flush=True)
        with ProcessPoolExecutor(max_workers=args.jobs) as pool:
            futures = [pool.submit(replay_one, run, out_root) for run in args.runs]
            rows = []
            for future in futures:
                row = future.result()
                rows.append(row)
                print(f"  {row.run}: done ({row.scans} scans, {row.cpu_s:.1f} s)", flush=True)
    print()
    header = (
        f"{'run':28s} {'scans':>6s} {'mean mm':>8s} {'p95 mm':>7s} {'head mrad':>9s} "
        f"{'jit mm':>7s} {'expl %':>7s} {'mission %':>9s} {'mission mm':>10s} {'cpu s':>6s}"
    )
    print(header)
    print("-" * len(header))
    for r in rows:
        mission_mm = "-" if r.mission_mean_mm is None else f"{r.mission_mean_mm:.1f}"
        print(
            f"{r.run:28s} {r.scans:6d} {r.mean_mm:8.1f} {r.p95_mm:7.1f} {r.heading_mrad:9.2f} "
            f"{r.jitter_mm:7.2f} {_percent(r.explored):>7s} {_percent(r.mission_explored):>9s} "
            f"{mission_mm:>10s} {r.cpu_s:6.1f}"
        )
    print()
    print(
        "mean / p95: replayed position error against the truth; head: heading rms; jit: rms "
        "change of the error from scan to scan; expl: explored fraction of the replayed map; "
        "mission: the recorded mission's own figures"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
