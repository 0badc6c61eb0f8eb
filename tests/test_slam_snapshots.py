"""Map snapshots survive a crash: killed while its writer thread is busy, the mapping
task leaves the previous complete map files (each replaced atomically), never a
half-written one."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from PIL import Image

from ductd.slam.mapio import read_pgm

ROOT = Path(__file__).resolve().parent.parent


def _kill_while_writing(map_dir: Path, after_ready_s: float) -> None:
    child = subprocess.Popen(
        [sys.executable, "-m", "tests.slam_snapshot_child", str(map_dir)],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        assert child.stdout is not None
        line = child.stdout.readline()  # blocks until "ready" (or the child dies)
        assert line.strip() == "ready", child.stderr.read() if child.stderr else line
        time.sleep(after_ready_s)
        os.kill(child.pid, signal.SIGKILL)
        assert child.wait(10) == -signal.SIGKILL
    finally:
        if child.poll() is None:
            child.kill()
            child.wait()


@pytest.mark.parametrize("after_ready_s", [0.13, 0.41, 0.77])
def test_a_crash_mid_run_leaves_complete_snapshot_files(
    tmp_path: Path, after_ready_s: float
) -> None:
    _kill_while_writing(tmp_path, after_ready_s)
    pgm = read_pgm(tmp_path / "map.pgm")  # a truncated file would not reshape
    yaml = (tmp_path / "map.yaml").read_text()
    assert re.search(r"^image: map\.pgm$", yaml, re.M)
    assert re.search(r"^origin: \[[-\d.]+, [-\d.]+, 0\.000000\]$", yaml, re.M)
    assert yaml.endswith("mode: trinary\n")
    with Image.open(tmp_path / "map.png") as png:
        png.load()  # a truncated PNG raises here
        assert png.size[0] >= pgm.shape[1] and png.size[1] >= pgm.shape[0]
    assert (pgm == 0).sum() > 100  # the room's walls, occupied
    # whatever the kill interrupted is a temporary file beside them, never a target
    # (beside the SLAM state a restart resumes from: tests/test_resume.py)
    targets = {"map.pgm", "map.yaml", "map.png", "slam-state.npz", "slam-pose.json"}
    others = {p.name for p in tmp_path.iterdir()} - targets
    assert all(name.startswith((".map.", ".slam-")) and name.endswith(".tmp") for name in others)
