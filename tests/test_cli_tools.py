"""The offline commands, and ``ductd sim`` refusing bad input before anything starts."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
from PIL import Image

from drivers.sim.world import load_world
from ductd.cli import main

from .conftest import CONFIGS, WORLDS


def test_world_check_draw_generate(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["world", "check", *map(str, sorted(WORLDS.glob("*.toml")))]) == 0
    assert "t_junction.toml: ok" in capsys.readouterr().out

    out = tmp_path / "loop.png"
    assert main(["world", "draw", str(WORLDS / "loop.toml"), "--out", str(out)]) == 0
    with Image.open(out) as image:
        assert image.width > 300 and image.height > 200

    generated = tmp_path / "big.toml"
    args = ["world", "generate", "--seed", "7", "--length", "300", "--loops", "--trapdoors", "2"]
    assert (
        main([*args, "--bars", "1", "--bumps", "1", "--narrow", "1", "--out", str(generated)]) == 0
    )
    world = load_world(generated)
    assert len(world.holes) == 2 and len(world.ducts) > 10
    again = tmp_path / "again.toml"
    assert main([*args, "--bars", "1", "--bumps", "1", "--narrow", "1", "--out", str(again)]) == 0
    assert again.read_text() == generated.read_text()  # seeded: the same network


def _sim(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "ductd.cli", "sim", "--manual", "--duration", "1", *args],
        capture_output=True,
        text=True,
        timeout=60,
    )


def test_sim_refuses_a_malformed_world_before_starting(tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text(
        'name = "bad"\n[start]\nx = 0.0\ny = 0.0\nyaw = 0.0\n'
        "[[duct]]\npoints = [[0, 0]]\nwidth = 0.3\n"
    )
    done = _sim("--world", str(bad))
    assert done.returncode == 2
    assert f"ductd: error: {bad}" in done.stderr and "duct[0].points" in done.stderr
    assert "ductd sim:" not in done.stdout  # nothing started


def test_sim_refuses_a_malformed_config_before_starting(tmp_path: Path) -> None:
    robot = tmp_path / "robot.toml"
    robot.write_text(
        (CONFIGS / "robot.toml").read_text().replace("max_speed_m_s = 0.10", "max_speed_m_s = 3")
    )
    (tmp_path / "zenoh-local.json5").write_text((CONFIGS / "zenoh-local.json5").read_text())
    done = _sim("--config", str(robot))
    assert done.returncode == 2
    assert "limits.max_speed_m_s" in done.stderr and str(robot) in done.stderr


def test_sim_refuses_a_zenoh_config_with_multicast(tmp_path: Path) -> None:
    zenoh = tmp_path / "z.json5"
    zenoh.write_text('{ mode: "peer" }')
    done = _sim("--zenoh", str(zenoh), "--world", str(WORLDS / "straight.toml"))
    assert done.returncode == 2 and "multicast.enabled must be false" in done.stderr
