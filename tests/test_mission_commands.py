"""Mission commands against the running daemon: what is accepted, what is refused and
why, and that a refused command changes nothing."""

from __future__ import annotations

import asyncio
import json
from typing import Any

from ductd.bus.commands import MAX_COMMAND_BYTES, CommandReply, send_command
from ductd.bus.session import Bus
from ductd.mission.run import MissionOptions
from ductd.tasks.mission import MissionSettings

from .conftest import WORLDS
from .simrun import run_sim


def test_commands_are_answered_and_bad_ones_change_nothing(zenoh_endpoint: str) -> None:
    replies: list[tuple[str, CommandReply | str]] = []
    script: list[tuple[float, str, Any]] = [
        (2.0, "resume", {}),  # not paused: refused
        (2.5, "jump", {}),  # unknown command
        (3.0, "goto", {"x_m": float("nan"), "y_m": 0.0}),  # malformed (NaN)
        (3.5, "goto", {"x_m": 0.5, "y_m": 0.0, "speed": 1}),  # unknown key
        (4.0, "stop", {"source": "x" * MAX_COMMAND_BYTES}),  # oversized
        (4.5, "goto", {"x_m": 500.0, "y_m": 0.0}),  # outside the map
        (5.0, "start", {}),  # accepted: idle -> snooze
        (5.5, "start", {}),  # already started: refused
        (8.0, "pause", {}),  # accepted
        (9.0, "goto", {"x_m": 0.4, "y_m": 0.0}),  # paused: accepted
        (15.0, "stop", {}),  # accepted: the mission ends
    ]

    async def commander(bus: Bus, now_s: float) -> None:
        while script and now_s >= script[0][0]:
            _, name, payload = script.pop(0)
            raw = json.dumps(payload, allow_nan=True).encode()
            try:
                reply: CommandReply | str = await asyncio.to_thread(
                    send_command, bus.session, bus.robot_id, name, raw
                )
            except Exception as exc:  # the reply itself is what is tested
                reply = f"error: {exc}"
            replies.append((name, reply))

    options = MissionOptions(settings=MissionSettings(auto_start=False))
    run = run_sim(
        WORLDS / "straight.toml",
        zenoh_endpoint,
        duration_s=25.0,
        extra=commander,
        time_scale=4.0,
        daemon_options={"mission": options},
    )
    answers = {i: r for i, (_, r) in enumerate(replies)}
    assert len(replies) == 11, replies
    accepted = [isinstance(r, CommandReply) and r.accepted for _, r in replies]
    assert accepted == [False, False, False, False, False, False, True, False, True, True, True]
    reasons = [r.reason if isinstance(r, CommandReply) else r for _, r in replies]
    assert "not possible in state 'idle'" in reasons[0]
    assert "unknown command" in reasons[1]
    assert "x_m" in reasons[2]
    assert "speed: unknown key" in reasons[3]
    assert "bytes" in reasons[4]
    assert "goal refused" in reasons[5]
    assert "not possible" in reasons[7]
    assert isinstance(answers[6], CommandReply) and answers[6].state == "snooze"
    assert isinstance(answers[8], CommandReply) and answers[8].state == "paused"
    # the refused commands before ``start`` left the mission idle: nothing was entered
    assert options.task is not None
    transitions = options.task.behaviour.transitions
    assert transitions[0].reason == "mission started" and transitions[0].t_s >= 5.0
    states = [str(t.target) for t in transitions]
    assert states[-1] == "stopped" and "paused" in states and "navigate" in states
    counters = run.result.counters
    assert counters["mission_commands"] == 11
    assert counters["mission_commands_refused"] == 7
