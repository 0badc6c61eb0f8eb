"""Mission commands: validation of every kind of bad command, and the query round trip."""

from __future__ import annotations

import asyncio
import json

import pytest
from hypothesis import given
from hypothesis import strategies as st

from ductd.bus.commands import (
    COMMANDS,
    MAX_COMMAND_BYTES,
    CommandError,
    CommandReply,
    CommandServer,
    GotoCommand,
    PlainCommand,
    parse_command,
    send_command,
)
from ductd.bus.session import endpoint_config, open_bus


def test_plain_commands_accept_an_empty_payload() -> None:
    for name in ("start", "pause", "resume", "return_home", "stop"):
        assert parse_command(name, b"") == PlainCommand()
    assert parse_command("stop", b'{"source": "bench"}').source == "bench"


def test_goto_carries_its_goal() -> None:
    command = parse_command("goto", b'{"x_m": 1.5, "y_m": -0.25}')
    assert isinstance(command, GotoCommand)
    assert (command.x_m, command.y_m, command.yaw_rad) == (1.5, -0.25, None)


@pytest.mark.parametrize(
    ("name", "payload", "says"),
    [
        ("jump", b"{}", "unknown command"),
        ("vel/extra", b"{}", "unknown command"),
        ("start", b"{not json", "start"),
        ("start", b'{"speed": 1}', "speed: unknown key"),
        ("goto", b'{"x_m": 1}', "y_m"),
        ("goto", b'{"x_m": NaN, "y_m": 0}', "x_m"),
        ("goto", b'{"x_m": 1e9, "y_m": 0}', "x_m"),
        ("goto", b'{"x_m": 0, "y_m": 0, "yaw_rad": "left"}', "yaw_rad"),
        ("stop", b" " * (MAX_COMMAND_BYTES + 1), "bytes"),
    ],
)
def test_bad_commands_are_refused_with_the_reason(name: str, payload: bytes, says: str) -> None:
    with pytest.raises(CommandError, match=says):
        parse_command(name, payload)


@given(st.sampled_from(sorted(COMMANDS)), st.binary(max_size=2 * MAX_COMMAND_BYTES))
def test_any_bytes_give_a_command_or_a_command_error(name: str, payload: bytes) -> None:
    try:
        command = parse_command(name, payload)
    except CommandError as exc:
        assert str(exc).startswith(f"cmd/{name}:")
    else:
        assert isinstance(command, COMMANDS[name])


@given(st.floats(-1e4, 1e4), st.floats(-1e4, 1e4))
def test_goto_round_trips(x_m: float, y_m: float) -> None:
    payload = json.dumps({"x_m": x_m, "y_m": y_m}).encode()
    command = parse_command("goto", payload)
    assert isinstance(command, GotoCommand)
    assert (command.x_m, command.y_m) == (x_m, y_m)


def test_a_command_query_is_answered_by_the_server(zenoh_endpoint: str) -> None:
    async def main() -> list[CommandReply]:
        async with (
            open_bus(endpoint_config(zenoh_endpoint), "r1") as robot,
            open_bus(endpoint_config(zenoh_endpoint, listen=False), "r1") as tool,
        ):
            server = CommandServer(robot.session, "r1")
            seen: list[tuple[str, bytes]] = []

            async def serve() -> None:
                while True:
                    pending = server.poll()
                    if pending is None:
                        await asyncio.sleep(0.01)
                        continue
                    seen.append((pending.name, pending.payload))
                    try:
                        parse_command(pending.name, pending.payload)
                    except CommandError as exc:
                        pending.answer(CommandReply(command=pending.name, accepted=False,
                                                    reason=str(exc)))  # fmt: skip
                    else:
                        pending.answer(CommandReply(command=pending.name, accepted=True,
                                                    reason="ok", state="snooze"))  # fmt: skip

            await asyncio.sleep(0.3)
            server_task = asyncio.create_task(serve())
            try:
                replies = [
                    await asyncio.to_thread(
                        send_command, tool.session, "r1", "goto", b'{"x_m": 1, "y_m": 2}'
                    ),
                    await asyncio.to_thread(send_command, tool.session, "r1", "fly", b"{}"),
                ]
            finally:
                server_task.cancel()
                with pytest.raises(asyncio.CancelledError):
                    await server_task
                server.close()
            assert seen == [("goto", b'{"x_m": 1, "y_m": 2}'), ("fly", b"{}")]
            return replies

    goto, fly = asyncio.run(main())
    assert goto.accepted and goto.state == "snooze"
    assert not fly.accepted and "unknown command" in fly.reason
