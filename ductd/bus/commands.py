"""Mission commands: ``cmd/start``, ``cmd/pause``, ``cmd/resume``, ``cmd/return_home``,
``cmd/stop`` and ``cmd/goto``, each a Zenoh query that is answered.

A command is sent as a query on ``duct/<robot_id>/cmd/<name>`` with a JSON payload and
gets one reply, a ``CommandReply``: accepted or refused, with the reason and the mission
state after it. The daemon declares one queryable on ``cmd/**`` and hands each query to
the event loop through Zenoh's own FIFO (no Python runs on Zenoh's threads); the mission
task takes them on its tick, decides, and replies.

Whatever is wrong with a command is answered with the reason, counted, and changes
nothing: an unknown name under ``cmd/``, a payload over ``MAX_COMMAND_BYTES``, bad JSON,
an unknown key, a value out of range, or a command the mission cannot take in its state.
(``cmd/vel``, the velocity stream, is a plain publication, not one of these.)
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import zenoh
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

MAX_COMMAND_BYTES = 1024
COMMAND_ENCODING = "application/json;duct.CommandReply/v1"
#: Coordinates beyond this (metres from the start) cannot be in any duct network.
MAX_GOAL_M = 10_000.0


class _Command(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    source: str = Field("", max_length=64, description="who sent it (for the log)")


class PlainCommand(_Command):
    """``start``, ``pause``, ``resume``, ``return_home``, ``stop``: no arguments."""


class GotoCommand(_Command):
    """``goto``: drive to a point of the map frame (start pose = origin)."""

    x_m: float = Field(ge=-MAX_GOAL_M, le=MAX_GOAL_M, description="goal x, map frame")
    y_m: float = Field(ge=-MAX_GOAL_M, le=MAX_GOAL_M, description="goal y, map frame")
    yaw_rad: float | None = Field(None, description="goal heading; none = any heading")

    @field_validator("yaw_rad")
    @classmethod
    def _finite_yaw(cls, value: float | None) -> float | None:
        if value is not None and not math.isfinite(value):
            raise ValueError("must be finite")
        return value


class CommandReply(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    command: str
    accepted: bool
    reason: str
    state: str = Field("", description="the mission state after the command")


COMMANDS: dict[str, type[_Command]] = {
    "start": PlainCommand,
    "pause": PlainCommand,
    "resume": PlainCommand,
    "return_home": PlainCommand,
    "stop": PlainCommand,
    "goto": GotoCommand,
}


class CommandError(ValueError):
    """A command that cannot even be considered: unknown, oversized or malformed."""


def parse_command(name: str, payload: bytes) -> _Command:
    """The validated command ``name`` (``cmd/<name>``) or ``CommandError`` saying why not."""
    model = COMMANDS.get(name)
    if model is None:
        known = ", ".join(sorted(COMMANDS))
        raise CommandError(f"cmd/{name}: unknown command (known: {known}, and vel)")
    if len(payload) > MAX_COMMAND_BYTES:
        raise CommandError(f"cmd/{name}: payload of {len(payload)} bytes (max {MAX_COMMAND_BYTES})")
    try:
        return model.model_validate_json(payload or b"{}")
    except ValidationError as exc:
        first = exc.errors()[0]
        where = ".".join(str(p) for p in first["loc"]) or "payload"
        reason = "unknown key" if first["type"] == "extra_forbidden" else first["msg"]
        raise CommandError(f"cmd/{name}: {where}: {reason}") from None


@dataclass
class PendingCommand:
    """A command query waiting for the mission's answer (answer it exactly once)."""

    name: str
    payload: bytes
    _answer: Callable[[CommandReply], None]
    answered: bool = False

    def answer(self, reply: CommandReply) -> None:
        if not self.answered:
            self.answered = True
            self._answer(reply)


class CommandServer:
    """The daemon's queryable on ``cmd/**``; ``poll()`` gives the queries that arrived."""

    def __init__(self, session: zenoh.Session, robot_id: str, depth: int = 32) -> None:
        self.prefix = f"duct/{robot_id}/cmd/"
        self._queryable: Any = session.declare_queryable(
            f"{self.prefix}**", zenoh.handlers.FifoChannel(depth)
        )

    def poll(self) -> PendingCommand | None:
        query = self._queryable.try_recv()
        if query is None:
            return None
        key = str(query.key_expr)
        name = key[len(self.prefix) :] if key.startswith(self.prefix) else key
        payload = query.payload.to_bytes() if query.payload is not None else b""

        def answer(reply: CommandReply) -> None:
            query.reply(key, reply.model_dump_json().encode(), encoding=COMMAND_ENCODING)
            query.drop()

        return PendingCommand(name, payload, answer)

    def close(self) -> None:
        self._queryable.undeclare()


def send_command(
    session: zenoh.Session, robot_id: str, name: str, payload: bytes, timeout_s: float = 3.0
) -> CommandReply:
    """Send one command and wait for its reply (blocking; run it in a thread)."""
    key = f"duct/{robot_id}/cmd/{name}"
    for reply in session.get(key, payload=payload, timeout=timeout_s):
        if reply.ok is not None:
            return CommandReply.model_validate_json(reply.ok.payload.to_bytes())
        why = reply.err.payload.to_string() if reply.err is not None else "error"
        raise CommandError(f"{key}: {why}")
    raise CommandError(f"{key}: no answer within {timeout_s:g} s (is ductd running?)")
