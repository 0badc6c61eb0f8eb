"""SIGKILL a recording process: after recovery at most about a second is missing."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from ductd.ctl import main as ductctl
from ductd.record import decode, iter_messages, recover
from ductd.record.mcapio import is_finished, recording_files

from .conftest import ROOT
from .record_crash_child import WALL, WALL_KEY

#: The flush period is 1 s; the rest is the kill landing right before a flush.
MAX_LOSS_S = 1.2


def run_until_killed(args: list[str], after_ready_s: float) -> int:
    """Start the child, SIGKILL it ``after_ready_s`` after it says ready; the kill's
    wall time in ns."""
    child = subprocess.Popen(
        [sys.executable, "-m", "tests.record_crash_child", *args],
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
        killed_ns = time.time_ns()
        os.kill(child.pid, signal.SIGKILL)
        assert child.wait(10) == -signal.SIGKILL
        return killed_ns
    finally:
        if child.poll() is None:
            child.kill()
            child.wait()


def wall_stamps(run_dir: Path) -> list[tuple[int, int]]:
    return [WALL.unpack(m.payload) for m in iter_messages(run_dir, keys=[WALL_KEY])]


def test_sigkill_of_a_writing_process_loses_at_most_a_second(short_tmp: Path) -> None:
    run_dir = short_tmp / "run"
    killed_ns = run_until_killed(["writer", str(run_dir)], after_ready_s=2.3)
    (path,) = recording_files(run_dir)
    assert not is_finished(path)  # killed: no summary, no footer
    (report,) = recover(run_dir)
    assert is_finished(path) and report.error == ""
    stamps = wall_stamps(run_dir)
    indices = [i for i, _ in stamps]
    assert indices == list(range(len(indices)))  # a prefix: no hole, nothing reordered
    gap_s = (killed_ns - stamps[-1][1]) / 1e9
    assert 0.0 < gap_s <= MAX_LOSS_S, f"lost {gap_s:.3f} s"
    assert len(stamps) > 1000  # it had been recording for a few seconds


@pytest.mark.slow
def test_sigkill_of_the_simulated_daemon_during_a_mission(
    short_tmp: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    run_dir = short_tmp / "run"
    endpoint = f"unixsock-stream/{short_tmp}/z.sock"
    killed_ns = run_until_killed(["daemon", str(run_dir), endpoint], after_ready_s=3.0)
    assert not any(is_finished(p) for p in recording_files(run_dir))
    (report,) = recover(run_dir)
    assert report.error == "" and report.messages > 0
    stamps = wall_stamps(run_dir)
    gap_s = (killed_ns - stamps[-1][1]) / 1e9
    assert 0.0 < gap_s <= MAX_LOSS_S, f"lost {gap_s:.3f} s"
    # the mission is there: sensors, fusion, the simulation, the operator's commands
    counts: dict[str, int] = {}
    for message in iter_messages(run_dir):
        topic, _ = decode(message)
        name = topic.name if topic is not None else message.key
        counts[name] = counts.get(name, 0) + 1
    for name in ("scan", "encoders", "imu", "odom", "pose", "sim/pose", "motors", "cmd/vel"):
        assert counts.get(name, 0) > 0, (name, counts)
    assert counts["scan"] >= 20  # 10 Hz for over 2 s of real time
    # and it opens as a recovered recording
    capsys.readouterr()
    assert ductctl(["record", "info", str(run_dir)]) == 0
    text = capsys.readouterr().out
    assert "run-0001.mcap" in text and "recovered" in text
    assert "/foxglove/scan" in text and "foxglove.LaserScan" in text
