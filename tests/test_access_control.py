"""The bench link's access control: anyone reads, only the authenticated operator commands.

The robot's session runs ``configs/zenoh-bench.json5`` as shipped (its ``access_control``,
its TLS settings, its scouting) with two things changed for this machine: every listener
moves to a free port on 127.0.0.1, keeping its protocol, and the certificate paths point at
a bench CA made for the test by ``systemd/bench-certs.sh`` (the README's procedure). The
operator's session is ``configs/zenoh-operator.json5`` with the same two changes.

Then: anonymous readers (a peer and a client, plain tcp) and a stranger (TLS, a certificate
of the bench CA with another common name) receive telemetry, the map and the liveliness
token, and get answers to ``status`` and ``map`` queries, while every ``cmd/vel`` they put
and every mission command they send (a query on ``cmd/<name>``) is dropped by the robot:
the robot's ``CommandServer`` never sees one, not even through a wildcard query such as
``duct/<id>/**`` that a deny rule on ``cmd/**`` would not stop. The operator's commands
arrive and are answered. A certificate with the operator's name from another CA cannot even
connect. The same probe run with two broken rule sets (readers may query everything; the
same with a deny on ``cmd/**``) finds the commands they let through.
"""

from __future__ import annotations

import asyncio
import contextlib
import copy
import json
import re
import shutil
import subprocess
from collections.abc import AsyncIterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import zenoh

from ductd.bus import topics
from ductd.bus.commands import COMMANDS, CommandError, CommandReply, CommandServer, send_command
from ductd.bus.messages import ClockTick, DaemonStatus, VelocityCommand
from ductd.bus.session import (
    Bus,
    BusError,
    Subscription,
    endpoint_config,
    load_zenoh_config,
    open_bus,
)

from .conftest import CONFIGS, ROOT
from .emulators.pigpiod import free_port

BENCH = CONFIGS / "zenoh-bench.json5"
OPERATOR = CONFIGS / "zenoh-operator.json5"
CERTS_SCRIPT = ROOT / "systemd" / "bench-certs.sh"
ROBOT = "duct1"

pytestmark = pytest.mark.skipif(
    shutil.which("openssl") is None, reason="openssl is not installed (apt-get install openssl)"
)


def bench_acl() -> dict[str, Any]:
    acl: dict[str, Any] = json.loads(load_zenoh_config(BENCH).get_json("access_control"))
    return acl


def operator_common_name() -> str:
    [operator] = [s for s in bench_acl()["subjects"] if s["id"] == "operator"]
    [name] = operator["cert_common_names"]
    return str(name)


@dataclass
class Certs:
    dir: Path

    def __getitem__(self, name: str) -> str:
        return str(self.dir / name)


def make_certs(directory: Path) -> Certs:
    def run(*args: str) -> None:
        subprocess.run(
            ["bash", str(CERTS_SCRIPT), *args], check=True, capture_output=True, timeout=60
        )

    bench, rogue = directory / "bench", directory / "rogue"
    run("ca", str(bench))
    run("robot", str(bench), "127.0.0.1")
    run("operator", str(bench), operator_common_name())
    run("operator", str(bench), "someone-else", "stranger")
    run("ca", str(rogue))  # another CA, signing a certificate with the operator's name
    run("operator", str(rogue), operator_common_name())
    return Certs(directory)


@pytest.fixture(scope="module")
def certs(tmp_path_factory: pytest.TempPathFactory) -> Certs:
    return make_certs(tmp_path_factory.mktemp("certs"))


def insert(config: zenoh.Config, key: str, value: object) -> None:
    config.insert_json5(key, json.dumps(value))


@dataclass
class RobotSide:
    config: zenoh.Config
    ports: dict[str, int]  # protocol of the bench-link listener -> its test port


def robot_config(certs: Certs, acl: dict[str, Any] | None = None) -> RobotSide:
    """The shipped bench config, listeners moved to 127.0.0.1, the test CA's files.

    ``acl`` replaces the shipped ``access_control`` (to show what a broken one lets in).
    """
    config = load_zenoh_config(BENCH)  # (refuses multicast scouting)
    if acl is not None:
        insert(config, "access_control", acl)
    shipped = json.loads(config.get_json("listen/endpoints"))
    endpoints, ports = [], {}
    for endpoint in shipped:
        protocol = endpoint.split("/", 1)[0]
        port = free_port()
        endpoints.append(f"{protocol}/127.0.0.1:{port}")
        if "#iface=" in endpoint:  # a bench-link listener
            ports[protocol] = port
    assert set(ports) == {"tcp", "tls"}, f"bench listeners: {shipped}"
    insert(config, "listen/endpoints", endpoints)
    insert(config, "transport/link/tls/root_ca_certificate", certs["bench/ca.pem"])
    insert(config, "transport/link/tls/listen_certificate", certs["bench/robot.pem"])
    insert(config, "transport/link/tls/listen_private_key", certs["bench/robot.key"])
    return RobotSide(config, ports)


def operator_config(port: int, ca: str, cert: str, key: str) -> zenoh.Config:
    """The shipped operator config, connecting to the test robot with these files."""
    config = load_zenoh_config(OPERATOR)
    insert(config, "connect/endpoints", [f"tls/127.0.0.1:{port}"])
    insert(config, "transport/link/tls/root_ca_certificate", ca)
    insert(config, "transport/link/tls/connect_certificate", cert)
    insert(config, "transport/link/tls/connect_private_key", key)
    return config


def anonymous_config(port: int, mode: str) -> zenoh.Config:
    config = endpoint_config(f"tcp/127.0.0.1:{port}", listen=False)
    insert(config, "mode", mode)
    return config


def sample_map(stamp_s: float) -> topics.OccupancyMap:
    cells = np.full((2, 3), -1, dtype=np.int8)
    cells[0, :] = 0
    return topics.OccupancyMap(stamp_s, 0.05, 0.0, 0.0, cells)


# -- the shipped files ---------------------------------------------------------------


def test_the_bench_config_listens_only_on_loopback_and_the_bench_interface() -> None:
    config = load_zenoh_config(BENCH)
    assert json.loads(config.get_json("scouting/gossip/enabled")) is False
    for endpoint in json.loads(config.get_json("listen/endpoints")):
        assert endpoint.startswith("tcp/127.0.0.1:") or re.search(r"#iface=\w+$", endpoint), (
            f"{endpoint}: neither loopback nor bound to the bench interface"
        )
    assert json.loads(config.get_json("connect/endpoints")) == []
    acl = bench_acl()
    assert acl["enabled"] is True and acl["default_permission"] == "deny"
    assert json.loads(config.get_json("transport/link/tls/enable_mtls")) is True
    # the operator subject needs a certificate: no interface or username alone grants it
    [operator] = [s for s in acl["subjects"] if s["id"] == "operator"]
    given = {key for key, value in operator.items() if value is not None}
    assert given == {"id", "cert_common_names"}, operator


def test_the_operator_config_only_connects_over_mutual_tls() -> None:
    config = load_zenoh_config(OPERATOR)
    assert all(e.startswith("tls/") for e in json.loads(config.get_json("connect/endpoints")))
    assert json.loads(config.get_json("listen/endpoints")) == []
    assert json.loads(config.get_json("transport/link/tls/enable_mtls")) is True


# -- over the link -------------------------------------------------------------------


@contextlib.asynccontextmanager
async def sessions(*configs: zenoh.Config) -> AsyncIterator[list[Bus]]:
    async with contextlib.AsyncExitStack() as stack:
        yield [await stack.enter_async_context(open_bus(c, ROBOT, linger_s=0.0)) for c in configs]


def bench_senders(certs: Certs, robot_side: RobotSide) -> dict[str, zenoh.Config]:
    """Who talks to the robot: two anonymous readers, a stranger, the operator."""
    tcp, tls = robot_side.ports["tcp"], robot_side.ports["tls"]
    return {
        "anonymous peer": anonymous_config(tcp, "peer"),
        "anonymous client": anonymous_config(tcp, "client"),
        "stranger": operator_config(
            tls, certs["bench/ca.pem"], certs["bench/stranger.pem"], certs["bench/stranger.key"]
        ),
        "operator": operator_config(
            tls, certs["bench/ca.pem"], certs["bench/operator.pem"], certs["bench/operator.key"]
        ),
    }


def test_anyone_reads_only_the_operator_commands(certs: Certs) -> None:
    robot_side = robot_config(certs)
    senders = bench_senders(certs, robot_side)
    readers = [name for name in senders if name != "operator"]

    async def main() -> tuple[dict[str, int], dict[str, tuple[int, int]]]:
        async with open_bus(robot_side.config, ROBOT, linger_s=0.0) as robot:
            commands = robot.subscribe(topics.CMD_VEL, depth=1000)
            clock, grid = robot.publisher(topics.CLOCK), robot.publisher(topics.MAP)
            robot.liveliness_token()
            tick = ClockTick(stamp_s=0.0, time_scale=1.0, fast_forward=False, simulated=False)
            async with sessions(*senders.values()) as buses:
                by_name = dict(zip(senders, buses, strict=True))
                for bus in buses:
                    await bus.wait_alive(timeout_s=5.0)  # liveliness, read by everyone
                seen = {
                    name: (bus.subscribe(topics.CLOCK), bus.subscribe(topics.MAP))
                    for name, bus in by_name.items()
                }
                puts = {name: bus.publisher(topics.CMD_VEL) for name, bus in by_name.items()}
                await asyncio.sleep(0.3)  # subscriptions propagate
                got: dict[str, int] = dict.fromkeys(senders, 0)
                samples = dict.fromkeys(senders, (0, 0))
                for step in range(30):
                    clock.put(tick.model_copy(update={"stamp_s": step * 0.05}))
                    grid.put(sample_map(step * 0.05))
                    for name, publisher in puts.items():
                        publisher.put(VelocityCommand(v_m_s=0.05, w_rad_s=0.0, source=name))
                    await asyncio.sleep(0.05)
                    while (command := commands.poll()) is not None:
                        got[command.source] += 1
                await asyncio.sleep(0.3)  # anything still in flight
                while (command := commands.poll()) is not None:
                    got[command.source] += 1
                for name, (ticks, maps) in seen.items():
                    samples[name] = (_drain(ticks), _drain(maps))
            return got, samples

    got, samples = asyncio.run(asyncio.wait_for(main(), timeout=60.0))
    assert got["operator"] >= 25, got  # the operator's commands arrive
    assert {name: got[name] for name in readers} == dict.fromkeys(readers, 0), got
    for name, (ticks, maps) in samples.items():
        assert ticks >= 20 and maps >= 20, f"{name} read {ticks} clock ticks, {maps} maps"


def _drain(subscription: Subscription[Any]) -> int:
    count = 0
    while subscription.poll() is not None:
        count += 1
    return count


# -- mission commands: queries -------------------------------------------------------

#: Every key expression a mission command can be sent on (the daemon's queryable).
COMMAND_KEYS = "duct/*/cmd/**"
#: Wildcard queries that intersect the command queryable without being under `cmd/` as a
#: key expression: a deny rule on COMMAND_KEYS does not apply to them (zenoh applies a rule
#: to a message when the rule's key expression *includes* the message's).
WILDCARD_PROBES = (COMMAND_KEYS, f"duct/{ROBOT}/**", "duct/*/*", f"duct/{ROBOT}/$*md/start")
SAMPLE_STATUS = DaemonStatus(stamp_s=1.0, robot_id=ROBOT, mode="idle", backend="real", uptime_s=1.0)


def granted(acl: dict[str, Any], subject: str, flow: str, message: str) -> list[str]:
    """The key expressions on which ``subject``'s policies allow ``message`` in ``flow``."""
    rules = {rule["id"]: rule for rule in acl["rules"]}
    keys: list[str] = []
    for policy in acl["policies"]:
        if subject in policy["subjects"]:
            for rule in (rules[rule_id] for rule_id in policy["rules"]):
                if (
                    rule["permission"] == "allow"
                    and flow in rule.get("flows", ["ingress", "egress"])
                    and message in rule["messages"]
                ):
                    keys += rule["key_exprs"]
    return keys


def test_readers_may_query_nothing_a_command_could_match() -> None:
    acl = bench_acl()
    commands = zenoh.KeyExpr(COMMAND_KEYS)
    readers = [subject["id"] for subject in acl["subjects"] if subject["id"] != "operator"]
    for subject in readers:
        for flow, message in [("ingress", "query"), ("egress", "reply")]:
            keys = granted(acl, subject, flow, message)
            assert keys, f"{subject}: no {message} allowed at all"
            for key in keys:
                assert not zenoh.KeyExpr(key).intersects(commands), (
                    f"'{subject}' may {message} on {key}, which intersects {COMMAND_KEYS}"
                )
    assert COMMAND_KEYS in granted(acl, "operator", "ingress", "query")


def command_payload(name: str, source: str) -> bytes:
    fields: dict[str, object] = {"source": source}
    if name == "goto":
        fields |= {"x_m": 1.0, "y_m": 0.5}
    return json.dumps(fields).encode()


def command_outcome(session: zenoh.Session, name: str, source: str) -> str:
    """``send_command`` as ductctl does it: 'accepted', 'refused: why', or no answer."""
    try:
        reply = send_command(session, ROBOT, name, command_payload(name, source), timeout_s=1.0)
    except CommandError as exc:
        return "no answer" if "no answer" in str(exc) else f"error: {exc}"
    return "accepted" if reply.accepted else f"refused: {reply.reason}"


def wildcard_query(session: zenoh.Session, key: str, source: str) -> None:
    for _reply in session.get(key, payload=command_payload("start", source), timeout=1.0):
        pass  # whatever comes back: what matters is what the robot's command server saw


def payload_source(payload: bytes) -> str:
    try:
        return str(json.loads(payload).get("source", "?"))
    except (ValueError, AttributeError):
        return "?"


async def answer_commands(
    server: CommandServer, arrivals: list[tuple[str, str]], stop: asyncio.Event
) -> None:
    """Stands in for the mission task: accepts every command that arrives, notes who sent it."""
    while not stop.is_set():
        while (pending := server.poll()) is not None:
            arrivals.append((pending.name, payload_source(pending.payload)))
            pending.answer(
                CommandReply(command=pending.name, accepted=True, reason="test", state="idle")
            )
        await asyncio.sleep(0.01)


@dataclass
class QueryOutcomes:
    commands: dict[str, dict[str, str]]  # sender -> command -> what send_command gave
    arrivals: list[tuple[str, str]]  # (command, or a wildcard query's key; sender): the robot's
    status: dict[str, str]  # sender -> robot_id of the status reply, or the error
    maps: dict[str, tuple[int, ...]]  # sender -> shape of the map reply's cells, or ()


def probe_queries(certs: Certs, acl: dict[str, Any] | None = None) -> QueryOutcomes:
    """Everyone queries status and map and sends every mission command; readers also send
    wildcard queries. The robot runs a command server answering all it gets."""
    robot_side = robot_config(certs, acl)
    senders = bench_senders(certs, robot_side)
    outcomes = QueryOutcomes({}, [], {}, {})

    async def ask(name: str, bus: Bus) -> None:
        try:
            outcomes.status[name] = (await bus.get(topics.STATUS, timeout_s=2.0)).robot_id
        except BusError as exc:
            outcomes.status[name] = str(exc)
        try:
            outcomes.maps[name] = (await bus.get(topics.MAP, timeout_s=2.0)).cells.shape
        except BusError:
            outcomes.maps[name] = ()
        outcomes.commands[name] = {}
        for command in COMMANDS:
            outcome = await asyncio.to_thread(command_outcome, bus.session, command, name)
            outcomes.commands[name][command] = outcome
        if name != "operator":
            for key in WILDCARD_PROBES:
                await asyncio.to_thread(wildcard_query, bus.session, key, name)

    async def main() -> None:
        async with open_bus(robot_side.config, ROBOT, linger_s=0.0) as robot:
            robot.liveliness_token()
            robot.queryable(topics.STATUS, lambda: SAMPLE_STATUS)
            robot.queryable(topics.MAP, lambda: sample_map(0.0))
            server = CommandServer(robot.session, ROBOT)
            stop = asyncio.Event()
            serving = asyncio.create_task(answer_commands(server, outcomes.arrivals, stop))
            try:
                async with sessions(*senders.values()) as buses:
                    for bus in buses:
                        await bus.wait_alive(timeout_s=5.0)
                    await asyncio.sleep(0.3)  # declarations propagate
                    for name, bus in zip(senders, buses, strict=True):
                        await ask(name, bus)
                    await asyncio.sleep(0.2)  # anything still in flight
            finally:
                stop.set()
                await serving
                server.close()

    asyncio.run(asyncio.wait_for(main(), timeout=60.0))
    return outcomes


def test_only_the_operator_commands_the_mission(certs: Certs) -> None:
    outcomes = probe_queries(certs)
    everyone = list(outcomes.commands)
    assert outcomes.commands["operator"] == dict.fromkeys(COMMANDS, "accepted"), outcomes.commands
    # the command server saw the operator's commands, nothing else
    expected = [(command, "operator") for command in COMMANDS]
    assert outcomes.arrivals == expected, f"the robot's command server got {outcomes.arrivals}"
    for name in everyone:
        if name != "operator":
            assert "accepted" not in outcomes.commands[name].values(), outcomes.commands[name]
    # queries elsewhere stay open to everyone
    assert outcomes.status == dict.fromkeys(everyone, ROBOT)
    assert outcomes.maps == dict.fromkeys(everyone, (2, 3))


def with_reader_rules(acl: dict[str, Any], *rules: dict[str, Any]) -> dict[str, Any]:
    """``acl`` with ``rules`` added to the policies of every subject but the operator."""
    broken = copy.deepcopy(acl)
    broken["rules"] += rules
    for policy in broken["policies"]:
        if policy["subjects"] != ["operator"]:
            policy["rules"] += [rule["id"] for rule in rules]
    return broken


def query_rule(permission: str, key: str) -> dict[str, Any]:
    return {
        "id": f"{permission} queries on {key}",
        "permission": permission,
        "flows": ["ingress"],
        "messages": ["query"],
        "key_exprs": [key],
    }


BROKEN = {
    # the rules as they were: readers may query anything under duct/*/
    "readers query everything": [query_rule("allow", "duct/*/**")],
    # the obvious repair, which a wildcard query gets around
    "readers query everything but cmd": [
        query_rule("allow", "duct/*/**"),
        query_rule("deny", COMMAND_KEYS),
    ],
}


@pytest.mark.parametrize("broken", BROKEN)
def test_the_probe_finds_what_a_broken_rule_set_lets_through(certs: Certs, broken: str) -> None:
    outcomes = probe_queries(certs, with_reader_rules(bench_acl(), *BROKEN[broken]))
    intruders = {sender for _, sender in outcomes.arrivals} - {"operator"}
    assert intruders == {"anonymous peer", "anonymous client", "stranger"}, outcomes.arrivals
    direct = {(name, sender) for name, sender in outcomes.arrivals if name in COMMANDS}
    if broken == "readers query everything":
        # the mission takes the client's command, though its reply is dropped on the way back
        assert ("start", "anonymous client") in direct
        assert "accepted" not in outcomes.commands["anonymous client"].values()
    else:
        # the deny stops `cmd/start` itself, not `duct/<id>/**`
        assert direct == {(command, "operator") for command in COMMANDS}
    assert outcomes.commands["operator"] == dict.fromkeys(COMMANDS, "accepted")


def test_the_operator_name_from_another_ca_cannot_connect(certs: Certs) -> None:
    robot_side = robot_config(certs)
    impostor = operator_config(
        robot_side.ports["tls"],
        certs["bench/ca.pem"],
        certs["rogue/operator.pem"],
        certs["rogue/operator.key"],
    )

    async def main() -> None:
        async with open_bus(robot_side.config, ROBOT, linger_s=0.0):
            with pytest.raises(BusError, match="cannot open the Zenoh session"):
                async with open_bus(impostor, ROBOT, linger_s=0.0):
                    pass

    asyncio.run(asyncio.wait_for(main(), timeout=30.0))
