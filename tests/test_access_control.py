"""The bench link's access control: anyone reads, only the authenticated operator commands.

The robot's session runs ``configs/zenoh-bench.json5`` as shipped (its ``access_control``,
its TLS settings, its scouting) with two things changed for this machine: every listener
moves to a free port on 127.0.0.1, keeping its protocol, and the certificate paths point at
a bench CA made for the test by ``systemd/bench-certs.sh`` (the README's procedure). The
operator's session is ``configs/zenoh-operator.json5`` with the same two changes.

Then: anonymous readers (a peer and a client, plain tcp) and a stranger (TLS, a certificate
of the bench CA with another common name) receive telemetry, the map and the liveliness
token and may query, while every ``cmd/vel`` they put is dropped; the operator's arrive.
A certificate with the operator's name from another CA cannot even connect.
"""

from __future__ import annotations

import asyncio
import contextlib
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
from ductd.bus.messages import ClockTick, VelocityCommand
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


def robot_config(certs: Certs) -> RobotSide:
    """The shipped bench config, listeners moved to 127.0.0.1, the test CA's files."""
    config = load_zenoh_config(BENCH)  # (refuses multicast scouting)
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


def test_anyone_reads_only_the_operator_commands(certs: Certs) -> None:
    robot_side = robot_config(certs)
    tcp, tls = robot_side.ports["tcp"], robot_side.ports["tls"]
    senders = {
        "anonymous peer": anonymous_config(tcp, "peer"),
        "anonymous client": anonymous_config(tcp, "client"),
        "stranger": operator_config(
            tls, certs["bench/ca.pem"], certs["bench/stranger.pem"], certs["bench/stranger.key"]
        ),
        "operator": operator_config(
            tls, certs["bench/ca.pem"], certs["bench/operator.pem"], certs["bench/operator.key"]
        ),
    }
    readers = [name for name in senders if name != "operator"]

    async def main() -> tuple[dict[str, int], dict[str, tuple[int, int]], dict[str, float]]:
        async with open_bus(robot_side.config, ROBOT, linger_s=0.0) as robot:
            commands = robot.subscribe(topics.CMD_VEL, depth=1000)
            clock, grid = robot.publisher(topics.CLOCK), robot.publisher(topics.MAP)
            robot.liveliness_token()
            tick = ClockTick(stamp_s=0.0, time_scale=1.0, fast_forward=False, simulated=False)
            robot.queryable(topics.CLOCK, lambda: tick)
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
                queried = {
                    name: (await by_name[name].get(topics.CLOCK, timeout_s=2.0)).stamp_s
                    for name in readers
                }
            return got, samples, queried

    got, samples, queried = asyncio.run(asyncio.wait_for(main(), timeout=60.0))
    assert got["operator"] >= 25, got  # the operator's commands arrive
    assert {name: got[name] for name in readers} == dict.fromkeys(readers, 0), got
    for name, (ticks, maps) in samples.items():
        assert ticks >= 20 and maps >= 20, f"{name} read {ticks} clock ticks, {maps} maps"
    assert queried == dict.fromkeys(readers, 0.0)


def _drain(subscription: Subscription[Any]) -> int:
    count = 0
    while subscription.poll() is not None:
        count += 1
    return count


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
