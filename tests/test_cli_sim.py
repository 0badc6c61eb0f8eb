"""``ductd sim`` and ``ductctl`` as separate processes, the way a person runs them."""

from __future__ import annotations

import asyncio
import itertools
import json
import math
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from ductd.bus import topics
from ductd.bus.session import load_zenoh_config, open_bus
from ductd.config import RobotConfig

from .conftest import CONFIGS, WORLDS


def _sim_config(folder: Path, *, time_scale: float) -> Path:
    path = folder / "sim.toml"
    path.write_text(
        f'world = "{WORLDS / "straight.toml"}"\n'
        f"time_scale = {time_scale}\n"
        f'motor_trace = "{folder / "motors.trace"}"\n'
        "[slip]\nmean = 0.0\nstd = 0.0\nburst_prob_per_s = 0.0\n",
        encoding="utf-8",
    )
    return path


@pytest.fixture
def daemon(short_tmp: Path, zenoh_files: tuple[Path, Path]) -> Iterator[subprocess.Popen[str]]:
    daemon_cfg, _ = zenoh_files
    command = [
        sys.executable, "-m", "ductd.cli", "sim", "--manual",
        "--config", str(CONFIGS / "robot.toml"),
        "--sim", str(_sim_config(short_tmp, time_scale=4.0)),
        "--zenoh", str(daemon_cfg),
    ]  # fmt: skip
    process = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        yield process
    finally:
        if process.poll() is None:
            process.kill()
        process.wait(10)


def _ductctl(tool_cfg: Path, *args: str, timeout: float = 60) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "ductd.ctl", "--config", str(tool_cfg), *args],
        capture_output=True,
        text=True,
        timeout=timeout,
    )


def _wait_for_status(tool_cfg: Path, deadline_s: float = 30.0) -> str:
    start = time.monotonic()
    while time.monotonic() - start < deadline_s:
        done = _ductctl(tool_cfg, "status", "--timeout", "1")
        if done.returncode == 0:
            return done.stdout
    pytest.fail("the daemon never answered ductctl status")


def _trace(short_tmp: Path) -> list[tuple[float, float, float]]:
    lines = (short_tmp / "motors.trace").read_text().split("\n")
    return [tuple(map(float, line.split())) for line in lines if line.strip()]  # type: ignore[misc]


class Listener:
    """A Zenoh subscriber in a thread of its own, recording telemetry while ductctl drives."""

    NAMES = ("sim/pose", "scan", "encoders", "imu")

    def __init__(self, tool_cfg: Path) -> None:
        self.tool_cfg = tool_cfg
        self.messages: dict[str, list[Any]] = {name: [] for name in self.NAMES}
        self.ready = threading.Event()
        self.stop = threading.Event()
        self.thread = threading.Thread(target=lambda: asyncio.run(self._listen()))

    async def _listen(self) -> None:
        async with open_bus(load_zenoh_config(self.tool_cfg), "duct1") as bus:
            subs = [bus.subscribe(topics.BY_NAME[name], depth=10_000) for name in self.NAMES]
            await asyncio.sleep(0.5)
            self.ready.set()
            while not self.stop.is_set():
                await asyncio.sleep(0.05)
                for name, sub in zip(self.NAMES, subs, strict=True):
                    while (message := sub.poll()) is not None:
                        self.messages[name].append(message)

    def __enter__(self) -> Listener:
        self.thread.start()
        assert self.ready.wait(20), "the listener never connected"
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop.set()
        self.thread.join(20)


def test_ductctl_drive_moves_the_robot_as_the_physics_says(
    daemon: subprocess.Popen[str], zenoh_files: tuple[Path, Path]
) -> None:
    _, tool_cfg = zenoh_files
    status = _wait_for_status(tool_cfg)
    assert "mode manual" in status and "rates" in status
    with Listener(tool_cfg) as heard:
        time.sleep(0.5)
        drive = _ductctl(tool_cfg, "drive", "--speed", "0.1", "--duration", "3")
        assert drive.returncode == 0, drive.stderr
        time.sleep(1.0)  # 4 simulated s: the robot settles (deadman, ramps)
    poses, scans = heard.messages["sim/pose"], heard.messages["scan"]
    ticks, imu = heard.messages["encoders"], heard.messages["imu"]
    # the commanded distance: 3 simulated s at 0.1 m/s (no slip in this sim config)
    travelled = poses[-1].x_m - poses[0].x_m
    assert travelled == pytest.approx(0.3, abs=0.04)
    # the wheels turned as far as the body went
    per_count = RobotConfig().drive.metres_per_count
    wheels = 0.5 * sum(t.left_delta + t.right_delta for t in ticks) * per_count
    assert wheels == pytest.approx(travelled, abs=0.005)
    # every sensor advanced at its rate over the simulated time heard
    span_s = poses[-1].stamp_s - poses[0].stamp_s
    assert len(imu) == pytest.approx(span_s * 50, rel=0.1)
    assert len(scans) == pytest.approx(span_s * 10, rel=0.15)
    assert all(b.stamp_s > a.stamp_s for a, b in itertools.pairwise(scans))
    # the scan shows the 0.30 m duct's walls 0.15 m either side
    scan = scans[-1]
    for side in (math.pi / 2, -math.pi / 2):
        beam = round((side - scan.angle_min_rad) / scan.angle_increment_rad)
        around = scan.ranges_m[beam - 3 : beam + 4]  # a beam may drop out (no return)
        assert np.nanmedian(around) == pytest.approx(0.15, abs=0.04)


def test_ductctl_status_and_echo(
    daemon: subprocess.Popen[str], zenoh_files: tuple[Path, Path]
) -> None:
    _, tool_cfg = zenoh_files
    _wait_for_status(tool_cfg)
    time.sleep(0.5)  # the battery is read once a (simulated) second
    status = _wait_for_status(tool_cfg)
    for line in (
        "robot     duct1 (sim), mode manual",
        "pose      x 0.000 m",
        "battery   8.",
        "rates",
    ):
        assert line in status, status
    assert "stopped: waiting for a velocity command" in status
    echo = _ductctl(tool_cfg, "echo", "scan", "--count", "2", "--timeout", "10")
    assert echo.returncode == 0, echo.stderr
    assert echo.stdout.count("duct/duct1/scan: t=") == 2 and "beams=682" in echo.stdout
    echo = _ductctl(tool_cfg, "echo", "sim/**", "--count", "3", "--timeout", "10")
    assert echo.stdout.count("duct/duct1/sim/pose: {") == 3
    echo = _ductctl(tool_cfg, "echo", "encoders", "--count", "1", "--timeout", "10")
    assert set(json.loads(echo.stdout.split(": ", 1)[1])) == {
        "stamp_s", "left_delta", "right_delta", "left_total", "right_total"
    }  # fmt: skip


def test_ductctl_without_a_daemon_says_so(zenoh_files: tuple[Path, Path]) -> None:
    _, tool_cfg = zenoh_files
    done = _ductctl(tool_cfg, "status", "--timeout", "0.5")
    assert done.returncode == 1 and "is ductd running?" in done.stderr
    done = _ductctl(tool_cfg, "drive", "--speed", "0.1", "--duration", "1")
    assert done.returncode == 2 and "is ductd running?" in done.stderr


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_a_signal_while_driving_leaves_the_motors_at_zero(
    daemon: subprocess.Popen[str], zenoh_files: tuple[Path, Path], short_tmp: Path, sig: int
) -> None:
    _, tool_cfg = zenoh_files
    _wait_for_status(tool_cfg)
    driver = subprocess.Popen(
        [sys.executable, "-m", "ductd.ctl", "--config", str(tool_cfg),
         "drive", "--speed", "0.1", "--duration", "1000"],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )  # fmt: skip
    try:
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline:
            if any(left > 0.05 for _, left, _ in _trace(short_tmp)):
                break
            time.sleep(0.1)
        else:
            pytest.fail("the motors never moved")
        os.kill(daemon.pid, sig)
        output, _ = daemon.communicate(timeout=20)
    finally:
        driver.kill()
        driver.wait(10)
    assert daemon.returncode == 0, output
    _, left, right = _trace(short_tmp)[-1]
    assert (left, right) == (0.0, 0.0)
    assert "ductd sim: stopped" in output


def test_ductctl_drive_from_the_keyboard(zenoh_files: tuple[Path, Path]) -> None:
    """w drives forward, a turns left, space stops, q quits (a pseudo-terminal types)."""
    import pty

    daemon_cfg, tool_cfg = zenoh_files
    received: list[tuple[float, float]] = []

    async def main() -> None:
        async with open_bus(load_zenoh_config(daemon_cfg), "duct1") as bus:
            commands = bus.subscribe(topics.CMD_VEL, depth=1000)
            pid, fd = pty.fork()
            if pid == 0:  # the child: ductctl on the pseudo-terminal
                os.execv(
                    sys.executable,
                    [sys.executable, "-m", "ductd.ctl", "--config", str(tool_cfg), "drive"],
                )
            try:
                await asyncio.sleep(2.0)  # start-up and link
                for key, hold_s in ((b"w", 0.6), (b"a", 0.6), (b" ", 0.6), (b"q", 1.0)):
                    os.write(fd, key)
                    await asyncio.sleep(hold_s)
                _, code = await asyncio.to_thread(os.waitpid, pid, 0)
                assert os.waitstatus_to_exitcode(code) == 0
            finally:
                os.close(fd)
            while (command := commands.poll()) is not None:
                received.append((command.v_m_s, command.w_rad_s))

    asyncio.run(main())
    assert (0.08, 0.0) in received  # w
    assert (0.0, 0.8) in received  # a
    assert received[-1] == (0.0, 0.0)  # space, then the stop on quitting
    forward_at = received.index((0.08, 0.0))
    assert received.index((0.0, 0.8)) > forward_at


def test_a_mission_stops_at_its_duration(short_tmp: Path, zenoh_files: tuple[Path, Path]) -> None:
    """``ductd sim --duration 4`` (a mission, fast-forward) ends after 4 simulated seconds
    with the time limit as its outcome, its run folder written, and exits non-zero (not
    complete)."""
    daemon_cfg, _ = zenoh_files
    out = short_tmp / "run"
    command = [
        sys.executable, "-m", "ductd.cli", "sim", "--world", str(WORLDS / "straight.toml"),
        "--config", str(CONFIGS / "robot.toml"), "--zenoh", str(daemon_cfg),
        "--duration", "4", "--out", str(out), "--no-record", "--quiet",
    ]  # fmt: skip
    done = subprocess.run(command, capture_output=True, text=True, timeout=120)
    assert done.returncode == 1, done.stdout + done.stderr
    report = json.loads((out / "report.json").read_text(encoding="utf-8"))
    assert report["outcome"] == "timeout"
    assert 3.9 <= report["sim_time_s"] <= 4.5
