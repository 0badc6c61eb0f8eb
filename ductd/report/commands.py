"""``ductd report RUN_DIR [--out FILE]``: writes the report page (``RUN_DIR/report.html``)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ..slam.mapio import atomic_write_bytes
from ..video.index import RunFileError
from .page import build_report
from .rundir import load_run


def add_report_parser(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    report = subparsers.add_parser("report", help="write the inspection report of a run (HTML)")
    report.add_argument("run_dir", type=Path, help="run folder (what `ductd sim --out` wrote)")
    report.add_argument("--out", type=Path, help="HTML file (default: RUN_DIR/report.html)")


def write_report(run_dir: Path, out: Path | None = None) -> Path:
    """Read ``run_dir``, write the page atomically, return its path."""
    run = load_run(run_dir)
    out_path = out if out is not None else run_dir / "report.html"
    page = build_report(run, out_path)
    atomic_write_bytes(out_path, page.encode("utf-8"))
    out_path.chmod(0o644)  # a report is for reading (the temporary file was private)
    return out_path


def run_report(args: argparse.Namespace) -> int:
    try:
        out_path = write_report(args.run_dir, args.out)
    except RunFileError as exc:
        print(f"ductd: error: {exc}", file=sys.stderr)
        return 2
    print(f"wrote {out_path}")
    return 0
