"""Command-line entry points: ``ductd replay LOG --out DIR`` and ``ductd bench slam``.

``add_parsers(subparsers)`` adds ``replay`` and ``bench``'s ``slam`` sub-command to the
CLI's parser; ``run(args)`` executes one and returns the exit status.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ..record.mcapio import RecordingError
from .bench import bench_slam
from .logs import LogFormatError
from .replay import replay_log


def add_replay_parser(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """``ductd replay LOG --out DIR``."""
    replay = subparsers.add_parser(
        "replay", help="run SLAM over a CARMEN or Mines log, or a run's MCAP recording"
    )
    replay.add_argument(
        "log",
        type=Path,
        help="log file (CARMEN .clf/.log, Mines .dat), or a recording (.mcap or its folder)",
    )
    replay.add_argument(
        "--explorer", default="mapedge", help="recordings: the explorer asked again"
    )
    replay.add_argument("--out", type=Path, required=True, help="output folder")
    replay.add_argument("--resolution", type=float, default=0.05, help="cell size, m")
    replay.add_argument("--max-scans", type=int, help="stop after this many scans")
    replay.add_argument(
        "--snapshot-every", type=float, help="write the map every this many seconds of log time"
    )
    replay.add_argument("--quiet", action="store_true", help="no progress lines")
    replay.set_defaults(slam_command="replay")


def add_bench_parser(bench_subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """``ductd bench slam LOG --relations FILE`` (under the CLI's ``bench``)."""
    slam = bench_subparsers.add_parser(
        "slam", help="relative-pose error (Kümmerle 2009) and time per scan"
    )
    slam.add_argument("log", type=Path)
    slam.add_argument("--relations", type=Path, required=True, help=".relations ground truth")
    slam.add_argument("--resolution", type=float, default=0.05, help="cell size, m")
    slam.add_argument("--max-scans", type=int, help="score only this many first scans")
    slam.add_argument("--out", type=Path, help="also keep the map files here")
    slam.add_argument("--quiet", action="store_true", help="no progress lines")
    slam.set_defaults(slam_command="bench-slam")


def add_parsers(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """``replay`` and a ``bench`` with its ``slam`` sub-command (for standalone parsers)."""
    add_replay_parser(subparsers)
    bench = subparsers.add_parser("bench", help="benchmarks")
    add_bench_parser(bench.add_subparsers(dest="bench_command", required=True))


def _is_recording(path: Path) -> bool:
    """An ``.mcap`` file, or a folder holding them (a run's ``recording/``)."""
    return path.suffix == ".mcap" or (path.is_dir() and any(path.glob("*.mcap")))


def run(args: argparse.Namespace) -> int:
    progress = None if getattr(args, "quiet", False) else print
    try:
        if args.slam_command == "replay" and _is_recording(args.log):
            from ..record.replay import replay_recording

            replayed = replay_recording(
                args.log, args.out, explorer=args.explorer, progress=progress
            )
            print(f"replayed {args.log}: {replayed.summary()}")
            accuracy = ""
            if replayed.truth is not None:
                for line in replayed.truth.lines():
                    print(line)
                accuracy = ", accuracy.json"
            print(
                f"wrote {args.out}/map.pgm, map.yaml, map.png, poses.txt, decisions.csv{accuracy}"
            )
            return 0
        if args.slam_command == "replay":
            result = replay_log(
                args.log,
                args.out,
                resolution_m=args.resolution,
                max_scans=args.max_scans,
                snapshot_period_s=args.snapshot_every,
                progress=progress,
            )
            print(
                f"wrote {result.files.pgm}, {result.files.yaml}, {result.files.png}, "
                f"{result.poses_path}"
            )
            return 0
        if args.slam_command == "bench-slam":
            bench = bench_slam(
                args.log,
                args.relations,
                resolution_m=args.resolution,
                out_dir=args.out,
                max_scans=args.max_scans,
                progress=progress,
            )
            print(bench.summary())
            return 0
    except (OSError, LogFormatError, ValueError, RecordingError) as exc:
        print(f"ductd: {exc}", file=sys.stderr)
        return 2
    print(f"ductd: unknown command {args.slam_command!r}", file=sys.stderr)
    return 2
