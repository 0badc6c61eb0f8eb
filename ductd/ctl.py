"""``ductctl``: tools that talk to a running daemon over Zenoh.

ductctl echo KEYEXPR      print decoded telemetry live (e.g. ``scan``, ``sim/**``)
ductctl status            one summary: mode, pose, battery, rates per topic
ductctl status --cpu      ... and the processor profile per task
ductctl drive             velocity commands from the keyboard or from arguments
ductctl record info RUN   summarise a recording (a run directory or an .mcap file)
ductctl start|pause|resume|return|stop    mission commands, answered with the reason
ductctl goto X Y          drive to a point of the map frame (when idle or paused)
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import dataclasses
import json
import math
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from drivers.laser import LaserScan

from .bus import topics
from .bus.codec import MessageError
from .bus.commands import CommandError, send_command
from .bus.messages import ClockTick, DaemonStatus, VelocityCommand
from .bus.session import Bus, BusError, decode_any, open_bus
from .config import CONFIG_DIR
from .profile import status_table

DEFAULT_ZENOH = CONFIG_DIR / "zenoh-client.json5"


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="ductctl", description=__doc__.split("\n\n")[0])
    parser.add_argument("--config", type=Path, default=DEFAULT_ZENOH, help="Zenoh config")
    parser.add_argument("--robot", default="duct1", help="robot id (key duct/<robot>/...)")
    sub = parser.add_subparsers(dest="command", required=True)
    echo = sub.add_parser("echo", help="print decoded messages of a key expression")
    echo.add_argument("keyexpr", help="'scan', 'sim/**', or a full key 'duct/duct1/imu'")
    echo.add_argument("--count", type=int, help="stop after this many messages")
    echo.add_argument("--timeout", type=float, help="stop after this many wall seconds")
    status = sub.add_parser("status", help="print the daemon's status summary")
    status.add_argument("--timeout", type=float, default=3.0, help="wall seconds to wait")
    status.add_argument("--cpu", action="store_true", help="also the processor profile per task")
    drive = sub.add_parser("drive", help="send velocity commands")
    drive.add_argument("--speed", type=float, help="forward speed, m/s")
    drive.add_argument("--turn", type=float, default=0.0, help="turn rate, rad/s (left +)")
    drive.add_argument("--duration", type=float, help="seconds of the daemon's clock")
    drive.add_argument("--rate", type=float, default=10.0, help="commands per daemon second")
    for name, what in MISSION_COMMANDS.items():
        sub.add_parser(name, help=what)
    goto = sub.add_parser("goto", help="drive to a point of the map frame (idle or paused)")
    goto.add_argument("x", type=float, help="map-frame x, m")
    goto.add_argument("y", type=float, help="map-frame y, m")
    goto.add_argument("--yaw", type=float, help="heading on arrival, rad")
    record = sub.add_parser("record", help="recordings on this machine (no daemon needed)")
    record_sub = record.add_subparsers(dest="record_command", required=True)
    info = record_sub.add_parser("info", help="channels, counts, rates, times, file states")
    info.add_argument("run", type=Path, help="a run directory or one .mcap file")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.command == "record":
        return record_info(args.run)
    try:
        return asyncio.run(_run(args))
    except (BusError, MessageError) as exc:
        print(f"ductctl: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


async def _run(args: argparse.Namespace) -> int:
    async with open_bus(args.config, args.robot) as bus:
        if args.command == "echo":
            return await echo(bus, args.keyexpr, count=args.count, timeout_s=args.timeout)
        if args.command == "status":
            return await status(bus, timeout_s=args.timeout, cpu=args.cpu)
        if args.command in MISSION_COMMANDS or args.command == "goto":
            return await mission_command(bus, args)
        if args.speed is None and args.duration is None:
            return await drive_keyboard(bus)
        return await drive(bus, args.speed or 0.0, args.turn, args.duration, rate_hz=args.rate)
    return 2


# --- mission commands --------------------------------------------------------------

#: ``ductctl`` name -> what it does (the key is ``cmd/<name>``; ``return`` is ``return_home``).
MISSION_COMMANDS = {
    "start": "start the mission",
    "pause": "pause the mission (motors stopped; resume carries on)",
    "resume": "resume a paused mission",
    "return": "stop exploring and drive back to the start",
    "stop": "end the mission where the robot is",
}


async def mission_command(bus: Bus, args: argparse.Namespace) -> int:
    """Send one command, print the daemon's answer; exit 0 only when it was accepted."""
    name = "return_home" if args.command == "return" else args.command
    payload: dict[str, Any] = {"source": "ductctl"}
    if name == "goto":
        payload.update(x_m=args.x, y_m=args.y)
        if args.yaw is not None:
            payload["yaw_rad"] = args.yaw
    try:
        reply = await asyncio.to_thread(
            send_command, bus.session, bus.robot_id, name, json.dumps(payload).encode()
        )
    except CommandError as exc:
        print(f"ductctl: error: {exc}", file=sys.stderr)
        return 2
    verdict = "accepted" if reply.accepted else "refused"
    print(f"{name}: {verdict}: {reply.reason} (mission state: {reply.state or '?'})")
    return 0 if reply.accepted else 1


# --- record ------------------------------------------------------------------------


def record_info(run: Path) -> int:
    from .record.info import format_summary, summarise
    from .record.mcapio import RecordingError

    try:
        print(format_summary(summarise(run)))
    except (RecordingError, OSError) as exc:
        print(f"ductctl: error: {exc}", file=sys.stderr)
        return 2
    return 0


# --- echo --------------------------------------------------------------------------


def full_key(bus: Bus, keyexpr: str) -> str:
    return (
        keyexpr
        if keyexpr.startswith(f"{topics.ROOT}/")
        else f"{topics.ROOT}/{bus.robot_id}/{keyexpr}"
    )


def describe(message: Any) -> str:
    """One line of text for any decoded message."""
    if isinstance(message, LaserScan):
        valid = message.ranges_m[np.isfinite(message.ranges_m)]
        front = message.ranges_m[message.ranges_m.size // 2]
        span = f"{valid.min():.3f}..{valid.max():.3f} m" if valid.size else "no returns"
        return (
            f"t={message.stamp_s:.3f} beams={message.ranges_m.size} valid={valid.size} "
            f"range {span} front={front:.3f} m"
        )
    if hasattr(message, "model_dump"):
        return json.dumps(message.model_dump(), default=str)
    if dataclasses.is_dataclass(message) and not isinstance(message, type):
        fields = dataclasses.asdict(message)
        if "pixels" in fields:
            fields["pixels"] = f"{message.pixels.shape[1]}x{message.pixels.shape[0]}"  # type: ignore[attr-defined]
        return json.dumps(fields, default=str)
    return repr(message)


async def echo(bus: Bus, keyexpr: str, *, count: int | None, timeout_s: float | None) -> int:
    inbox = bus.subscribe_raw(full_key(bus, keyexpr), depth=256)
    seen = 0

    async def loop() -> None:
        nonlocal seen
        while count is None or seen < count:
            sample = await inbox.get()
            try:
                topic, message = decode_any(sample)
            except MessageError as exc:
                print(f"{sample.key}: MALFORMED: {exc}", flush=True)
                continue
            text = (
                describe(message) if topic else f"<{len(sample.payload)} bytes {sample.encoding}>"
            )
            print(f"{sample.key}: {text}", flush=True)
            seen += 1

    with contextlib.suppress(TimeoutError):
        await asyncio.wait_for(loop(), timeout_s)
    return 0 if seen or count is None else 1


# --- status ------------------------------------------------------------------------


def format_status(s: DaemonStatus) -> str:
    lines = [
        f"robot     {s.robot_id} ({s.backend}), mode {s.mode}, up {s.uptime_s:.1f} s "
        f"(t={s.stamp_s:.1f} s, {'fast-forward' if s.time_scale == 0 else f'x{s.time_scale:g}'})",
    ]
    if s.pose:
        x, y, yaw = s.pose
        slip = " (wheels slipping)" if s.slipping else ""
        lines.append(
            f"pose      x {x:.3f} m, y {y:.3f} m, yaw {math.degrees(yaw):.1f}° (map){slip}"
        )
    if s.true_pose:
        x, y, yaw = s.true_pose
        lines.append(
            f"truth     x {x:.3f} m, y {y:.3f} m, yaw {math.degrees(yaw):.1f}° (simulation)"
        )
    lines.append(f"battery   {s.battery_v:.2f} V" if s.battery_v else "battery   unknown")
    motors = f"motors    left {s.motors[0]:+.3f} m/s, right {s.motors[1]:+.3f} m/s"
    lines.append(motors + (f" (stopped: {s.stopped_reason})" if s.stopped_reason else ""))
    lines.append("rates     " + ", ".join(f"{k} {v:.1f} Hz" for k, v in sorted(s.rates_hz.items())))
    if s.counters:
        lines.append("counters  " + ", ".join(f"{k} {v}" for k, v in sorted(s.counters.items())))
    return "\n".join(lines)


def format_cpu(s: DaemonStatus) -> str:
    if s.cpu is None:
        return "cpu       no processor profile in the status (the daemon runs without it)"
    return status_table(s.cpu, s.rates_hz)


async def status(bus: Bus, *, timeout_s: float, cpu: bool = False) -> int:
    try:
        current = await bus.get(topics.STATUS, timeout_s=timeout_s)
    except BusError:
        sub = bus.subscribe(topics.STATUS)
        try:
            current = await asyncio.wait_for(sub.recv(), timeout_s)
        except TimeoutError:
            print(
                f"ductctl: no status from robot '{bus.robot_id}' (is ductd running?)",
                file=sys.stderr,
            )
            return 1
    print(format_status(current))
    if cpu:
        print("\n" + format_cpu(current))
    return 0


# --- drive -------------------------------------------------------------------------


async def _first_tick(ticks: Any, robot_id: str, timeout_s: float = 5.0) -> ClockTick:
    try:
        tick: ClockTick = await asyncio.wait_for(ticks.recv(), timeout_s)
    except TimeoutError:
        raise BusError(f"no clock heard from robot '{robot_id}' (is ductd running?)") from None
    return tick


async def drive(
    bus: Bus, speed: float, turn: float, duration_s: float | None, *, rate_hz: float
) -> int:
    """Send (speed, turn) for ``duration_s`` seconds of the daemon's clock, then stop."""
    command = VelocityCommand(v_m_s=speed, w_rad_s=turn, source="ductctl")
    commands = bus.publisher(topics.CMD_VEL)
    ticks = bus.subscribe(topics.CLOCK, depth=4)
    start = (await _first_tick(ticks, bus.robot_id)).stamp_s
    period = 1.0 / rate_hz
    next_send = start
    end = start + duration_s if duration_s is not None else math.inf
    print(f"driving v={speed:+.3f} m/s w={turn:+.3f} rad/s from t={start:.2f} s", flush=True)
    try:
        while True:
            now = (await ticks.recv()).stamp_s
            if now >= end:
                break
            if now >= next_send:
                commands.put(command)
                next_send = now + period
    finally:
        commands.put(VelocityCommand(v_m_s=0.0, w_rad_s=0.0, source="ductctl"))
    print(f"stopped at t={now:.2f} s", flush=True)
    return 0


KEYS = {"w": (1, 0), "s": (-1, 0), "a": (0, 1), "d": (0, -1), " ": (0, 0)}


async def drive_keyboard(bus: Bus, speed: float = 0.08, turn: float = 0.8) -> int:
    """w/s forward/back, a/d turn, space stop, q quit; commands repeat while a key is held."""
    if not sys.stdin.isatty():
        print("ductctl drive: no terminal; give --speed/--turn/--duration", file=sys.stderr)
        return 2
    import termios
    import tty

    commands = bus.publisher(topics.CMD_VEL)
    loop = asyncio.get_running_loop()
    keys: asyncio.Queue[str] = asyncio.Queue()
    fd = sys.stdin.fileno()
    saved = termios.tcgetattr(fd)
    tty.setcbreak(fd)
    loop.add_reader(fd, lambda: keys.put_nowait(sys.stdin.read(1)))
    print("w/s forward/back, a/d turn, space stop, q quit", flush=True)
    v = w = 0.0
    try:
        while True:
            try:
                key = await asyncio.wait_for(keys.get(), 0.1)
            except TimeoutError:
                key = ""
            if key == "q":
                break
            if key in KEYS:
                dv, dw = KEYS[key]
                v, w = (dv * speed, dw * turn) if key != " " else (0.0, 0.0)
            commands.put(VelocityCommand(v_m_s=v, w_rad_s=w, source="ductctl-keys"))
    finally:
        loop.remove_reader(fd)
        termios.tcsetattr(fd, termios.TCSADRAIN, saved)
        commands.put(VelocityCommand(v_m_s=0.0, w_rad_s=0.0, source="ductctl-keys"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
