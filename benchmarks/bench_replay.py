"""Replays of simulated missions against their truth (plain script, not a test).

    python benchmarks/bench_replay.py RUN_DIR [RUN_DIR ...] [--jobs N] [--out DIR]
    python benchmarks/bench_replay.py RUN_DIR ... --save before.json   # then, changed:
    python benchmarks/bench_replay.py RUN_DIR ... --against before.json

Each RUN_DIR is a run folder of ``ductd sim`` or ``ductd bench explore --out`` (it holds
``recording/``, ``trajectory.csv`` with the truth and ``world.toml``). Every recording is
replayed through the fusion and mapping code of this tree (``ductd replay``), and one row
per run gives the replayed poses against the truth (mean and p95 position error, heading
rms, scan-to-scan jitter), the explored fraction of the replayed map beside the mission's
own, and the processor time of the replay; a last row sums them up (means over the runs,
the least explored, how many reach 99 %). Run it on the same folders before and after a
change to fusion or SLAM: the runs' robot paths are fixed by their recordings, so the
figures differ only by what the change does. ``--save`` keeps the rows as JSON;
``--against`` a saved file puts each run's earlier figures beside the new ones, and the
summaries of both, over the runs the two have in common.
"""

from __future__ import annotations

import argparse
import json
import resource
import sys
import tempfile
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass
from pathlib import Path

from ductd.record.replay import replay_recording

#: A run counts as explored in the summary from this fraction of its floor on (issue 6).
EXPLORED_TARGET = 0.99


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


def summary(rows: list[Row]) -> str:
    """Means over the runs, the least explored run, how many reach ``EXPLORED_TARGET``."""
    n = len(rows)
    mean_mm = sum(r.mean_mm for r in rows) / n
    p95_mm = sum(r.p95_mm for r in rows) / n
    heading_mrad = sum(r.heading_mrad for r in rows) / n
    explored = [r.explored for r in rows if r.explored is not None]
    reached = sum(e >= EXPLORED_TARGET for e in explored)
    least = f"{100 * min(explored):.1f} %" if explored else "-"
    mean_explored = f"{100 * sum(explored) / len(explored):.2f} %" if explored else "-"
    return (
        f"{n} run{'s' if n != 1 else ''}: mean error {mean_mm:.1f} mm, p95 {p95_mm:.1f} mm, "
        f"heading rms {heading_mrad:.2f} mrad; explored {mean_explored} on average, least "
        f"{least}, {reached} of {len(explored)} at {100 * EXPLORED_TARGET:.0f} % or more; "
        f"{sum(r.cpu_s for r in rows):.0f} s of processor"
    )


def load_rows(path: Path) -> list[Row]:
    """Rows saved by ``--save``; a clear error for anything else."""
    try:
        data = json.loads(path.read_text())
        return [Row(**item) for item in data["rows"]]
    except (OSError, ValueError, KeyError, TypeError) as exc:
        why = f"{type(exc).__name__}: {exc}"
        raise SystemExit(f"bench_replay: {path}: not a file written by --save ({why})") from None


def print_against(rows: list[Row], earlier: list[Row]) -> None:
    """Each run's earlier and new mean error and explored fraction, then both summaries."""
    before = {r.run: r for r in earlier}
    common = [r for r in rows if r.run in before]
    if not common:
        print("--against: no run in common with the saved replays")
        return
    print(f"{'run':28s} {'mean mm':>15s} {'expl %':>15s}   (earlier -> now)")
    for r in common:
        b = before[r.run]
        print(
            f"{r.run:28s} {b.mean_mm:6.1f} -> {r.mean_mm:6.1f} "
            f"{_percent(b.explored):>6s} -> {_percent(r.explored):>6s}"
        )
    print(f"earlier: {summary([before[r.run] for r in common])}")
    print(f"now:     {summary(common)}")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("runs", nargs="+", type=Path, help="run folders of simulated missions")
    parser.add_argument("--jobs", type=int, default=1, help="replays at once (processes)")
    parser.add_argument("--out", type=Path, help="folder for the replays (default: a temp)")
    parser.add_argument("--save", type=Path, help="write the rows to this JSON file")
    parser.add_argument("--against", type=Path, help="compare with rows saved by --save")
    args = parser.parse_args()
    earlier = load_rows(args.against) if args.against is not None else None
    if args.jobs < 1:
        parser.error(f"--jobs must be at least 1, got {args.jobs}")
    if args.save is not None and not args.save.parent.is_dir():
        parser.error(f"--save: no folder {args.save.parent} (checked before the replays)")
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
    print(summary(rows))
    if args.save is not None:
        args.save.write_text(json.dumps({"rows": [asdict(r) for r in rows]}, indent=1) + "\n")
        print(f"rows saved to {args.save}")
    if earlier is not None:
        print()
        print_against(rows, earlier)
    return 0


if __name__ == "__main__":
    sys.exit(main())
