"""The systemd unit: ``systemd-analyze verify`` on the shipped file, its commands really run.

``systemd-analyze verify`` also checks that every program an ``Exec*=`` line names exists
and is executable. The unit names the robot's install paths (``/opt/ductd/venv/bin``), so
the shipped file is verified unchanged under ``--root`` of a temporary tree laid out as
``systemd/README.md`` installs it: the unit in ``/etc/systemd/system``, this machine's
own system units (the targets every service depends on), a stand-in for the
``pigpiod.service`` that Raspberry Pi OS's pigpiod package ships, and at each ``Exec*``
path a copy of the executable this checkout installs (the ``ductd`` console script and
the Python interpreter that has the package). Verify must succeed and print nothing (it
warns about unknown keys or bad values without failing). Controls show that the same
check fails when an executable is missing or a key is misspelt.

The ``ExecStopPost`` command line is then run as the unit would, after a motor client
was killed with SIGKILL while pigpiod (the fake one) kept its PWM running.
"""

from __future__ import annotations

import os
import re
import shlex
import shutil
import signal
import subprocess
import sys
import textwrap
from collections import defaultdict
from pathlib import Path

import pigpio
import pytest

from ductd.cli import build_parser
from ductd.config import load_robot_config

from .conftest import CONFIGS, ROOT
from .emulators.pigpiod import FakePigpiod

UNIT = ROOT / "systemd" / "ductd.service"
SYSUSERS = ROOT / "systemd" / "ductd.sysusers.conf"
HOST_UNITS = Path("/usr/lib/systemd/system")
SYSTEMD_ANALYZE = shutil.which("systemd-analyze")
needs_systemd = pytest.mark.skipif(
    SYSTEMD_ANALYZE is None or not HOST_UNITS.is_dir(),
    reason="systemd is not installed (apt-get install systemd); CI has it",
)


def read_unit(text: str) -> dict[str, dict[str, list[str]]]:
    """``{section: {key: [values in order]}}`` of a unit file (no line continuations)."""
    sections: dict[str, dict[str, list[str]]] = {}
    current: dict[str, list[str]] | None = None
    for number, raw in enumerate(text.splitlines(), 1):
        line = raw.strip()
        if not line or line.startswith(("#", ";")):
            continue
        assert not line.endswith("\\"), f"line {number}: continuations are not parsed here"
        if line.startswith("["):
            current = sections.setdefault(line.strip("[]"), defaultdict(list))
            continue
        assert current is not None, f"line {number}: a key before any section"
        key, _, value = line.partition("=")
        current[key.strip()].append(value.strip())
    return sections


def exec_argv(value: str) -> list[str]:
    """An ``Exec*=`` value as argv, its ``-@:+!`` prefixes dropped."""
    return shlex.split(value.lstrip("-@:+!"))


SERVICE = read_unit(UNIT.read_text(encoding="utf-8"))["Service"]
EXEC_KEYS = [key for key in SERVICE if key.startswith("Exec")]
EXECUTABLES = sorted({exec_argv(v)[0] for key in EXEC_KEYS for v in SERVICE[key]})


def installed_executable(unit_path: str) -> Path:
    """What the unit's program is on this machine: this checkout's console script or Python."""
    name = Path(unit_path).name
    if name == "python":
        return Path(sys.executable)
    local = Path(sys.executable).parent / name
    found = local if local.exists() else shutil.which(name)
    assert found is not None, f"{name} is not installed here (pip install -e .)"
    return Path(found)


def make_root(root: Path, *, skip: str | None = None) -> Path:
    """A root laid out as the README installs the unit; returns the unit's path in it."""
    shutil.copytree(HOST_UNITS, root / HOST_UNITS.relative_to("/"), symlinks=True)
    units = root / "etc/systemd/system"
    units.mkdir(parents=True)
    shutil.copy(UNIT, units / UNIT.name)
    (units / "pigpiod.service").write_text(
        "[Unit]\nDescription=stand-in for the pigpiod package's unit\n"
        "[Service]\nExecStart=/usr/bin/pigpiod -l\n",
        encoding="utf-8",
    )
    (root / "etc/sysusers.d").mkdir(parents=True)
    shutil.copy(SYSUSERS, root / "etc/sysusers.d/ductd.conf")
    for program in EXECUTABLES:
        if program == skip:
            continue
        target = root / program.lstrip("/")
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(installed_executable(program), target)
    return units / UNIT.name


def verify(root: Path) -> tuple[int, str]:
    assert SYSTEMD_ANALYZE is not None
    done = subprocess.run(
        [
            SYSTEMD_ANALYZE,
            "verify",
            "--man=no",
            f"--root={root}",
            f"/etc/systemd/system/{UNIT.name}",
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )
    return done.returncode, (done.stdout + done.stderr).strip()


# -- systemd-analyze verify ----------------------------------------------------------


@needs_systemd
def test_the_shipped_unit_passes_systemd_analyze_verify(tmp_path: Path) -> None:
    make_root(tmp_path)
    code, output = verify(tmp_path)
    assert (code, output) == (0, "")


@needs_systemd
def test_verify_fails_when_the_stop_command_is_missing(tmp_path: Path) -> None:
    stop_program = exec_argv(SERVICE["ExecStopPost"][0])[0]
    make_root(tmp_path, skip=stop_program)
    code, output = verify(tmp_path)
    assert code != 0 and f"Command {stop_program} is not executable" in output


@needs_systemd
def test_verify_reports_a_misspelt_key(tmp_path: Path) -> None:
    unit = make_root(tmp_path)
    unit.write_text(
        unit.read_text(encoding="utf-8").replace("WatchdogSec=", "WatchDogSec="), encoding="utf-8"
    )
    _code, output = verify(tmp_path)
    assert "Unknown key 'WatchDogSec'" in output  # (exit code 0: hence the empty output check)


@needs_systemd
def test_security_exposure_is_reported(tmp_path: Path) -> None:
    """``systemd-analyze security`` offline: print the exposure score of the hardening."""
    assert SYSTEMD_ANALYZE is not None
    make_root(tmp_path)
    done = subprocess.run(
        [
            SYSTEMD_ANALYZE,
            "security",
            "--offline=yes",
            f"--root={tmp_path}",
            "--no-pager",
            f"/etc/systemd/system/{UNIT.name}",
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )
    match = re.search(r"Overall exposure level for \S+: ([\d.]+)", done.stdout + done.stderr)
    assert match is not None, done.stdout + done.stderr
    print(f"systemd-analyze security: exposure {match.group(1)} (0 best, 10 worst)")
    assert float(match.group(1)) < 2.0  # 1.5 as shipped


# -- what the unit says --------------------------------------------------------------


def test_exec_start_is_ductd_run_on_the_installed_config() -> None:
    [start] = SERVICE["ExecStart"]
    argv = exec_argv(start)
    assert Path(argv[0]).name == "ductd"
    args = build_parser().parse_args(argv[1:])  # every option exists
    assert args.command == "run" and args.config == Path("/etc/ductd/robot.toml")
    assert SERVICE["Type"] == ["notify"] and SERVICE["Restart"] == ["on-failure"]
    assert SERVICE["WatchdogSec"], "the daemon pings the watchdog"


def test_the_unit_runs_after_pigpiod_which_the_stop_command_needs() -> None:
    unit = read_unit(UNIT.read_text(encoding="utf-8"))["Unit"]
    assert "pigpiod.service" in unit["Requires"] and "pigpiod.service" in unit["After"]


def test_stop_command_targets_the_configured_motor_pins() -> None:
    argv = exec_argv(SERVICE["ExecStopPost"][0])
    assert argv[1:3] == ["-m", "drivers.motors.stop_pigpio"]
    gpio = load_robot_config(CONFIGS / "robot.toml").devices.gpio
    options = " ".join(argv[3:])
    assert f"--host {gpio.pigpiod_host}" in options
    assert f"--port {gpio.pigpiod_port}" in options
    assert "--pins " + " ".join(map(str, gpio.motor_pwm_pins)) in options


def test_every_configured_device_is_allowed() -> None:
    """Each device node of robot.toml's [devices] is in a class the unit's DeviceAllow names."""
    allowed = {v.split()[0] for v in SERVICE["DeviceAllow"]}
    assert SERVICE["DevicePolicy"] == ["closed"]
    devices = load_robot_config(CONFIGS / "robot.toml").devices
    needed = {"char-spidev", "char-i2c"}  # /dev/spidev{bus}.{cs}, /dev/i2c-{bus}
    for port in (devices.laser.port, devices.trinket.port):
        name = Path(port).name
        if re.fullmatch(r"serial\d", name):  # the Pi's UART alias: PL011 or mini UART
            needed |= {"char-ttyAMA", "char-ttyS"}
        else:
            tty = re.fullmatch(r"(tty[A-Za-z]+)\d+", name)
            assert tty is not None, f"{port}: which device class? (extend this test)"
            needed.add(f"char-{tty.group(1)}")
    assert needed <= allowed, f"not allowed: {sorted(needed - allowed)}"


def test_sysusers_puts_the_user_in_the_device_groups() -> None:
    lines = [
        line.split()
        for line in SYSUSERS.read_text(encoding="utf-8").splitlines()
        if line and not line.startswith("#")
    ]
    [user] = [fields[1] for fields in lines if fields[0] == "u"]
    groups = {fields[2] for fields in lines if fields[0] == "m" and fields[1] == user}
    assert SERVICE["User"] == [user]
    assert set(SERVICE["SupplementaryGroups"][0].split()) <= groups
    assert {"spi", "i2c", "gpio", "dialout"} <= groups


# -- ExecStopPost, run --------------------------------------------------------------

CRASHING_DAEMON = textwrap.dedent(
    """
    import asyncio, os, signal, sys
    from drivers.motors.pigpio_motors import PigpioMotors
    from drivers.wiring import GpioPins

    async def main():
        motors = PigpioMotors(GpioPins(pigpiod_host="127.0.0.1", pigpiod_port=int(sys.argv[1])))
        await motors.open()
        await motors.set_wheel_speeds(0.08, -0.05)
        print("driving", flush=True)
        os.kill(os.getpid(), signal.SIGKILL)  # no close(), no finally: a hard crash

    asyncio.run(main())
    """
)


def test_exec_stop_post_zeroes_the_motors_a_killed_daemon_left_running(tmp_path: Path) -> None:
    gpio = load_robot_config(CONFIGS / "robot.toml").devices.gpio
    left, right = gpio.motor_pwm_pins
    # the package as this session imports it (in the robot's venv it is installed)
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    with FakePigpiod() as pigpiod:
        crashed = subprocess.run(
            [sys.executable, "-c", CRASHING_DAEMON, str(pigpiod.port)],
            cwd=tmp_path,
            env=env,
            capture_output=True,
            text=True,
            timeout=30,
        )
        assert crashed.returncode == -signal.SIGKILL and "driving" in crashed.stdout
        assert pigpiod.hardware_pwm(left)[1] > 0 and pigpiod.hardware_pwm(right)[1] > 0

        # The unit's command line; its interpreter is this one (which has the package), and
        # pigpiod is the fake's address (later options win in argparse).
        argv = exec_argv(SERVICE["ExecStopPost"][0])
        argv = [sys.executable, *argv[1:], "--host", pigpiod.host, "--port", str(pigpiod.port)]
        stopped = subprocess.run(
            argv, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=30
        )
        assert stopped.returncode == 0, stopped.stderr
        for pin in (left, right):
            assert pigpiod.hardware_pwm(pin) == (0, 0)
            assert pigpiod.mode(pin) == pigpio.OUTPUT and pigpiod.level(pin) == 0
