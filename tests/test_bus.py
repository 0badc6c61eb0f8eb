"""The bus: codecs round-trip and refuse bad bytes; sessions talk over a unix socket only."""

from __future__ import annotations

import asyncio
import json
import math
from pathlib import Path

import numpy as np
import pytest
import zenoh
from hypothesis import given
from hypothesis import strategies as st

from drivers.bumper import BumperState
from drivers.encoders import EncoderSample
from drivers.floor import FloorRange
from drivers.imu import ImuSample
from drivers.laser import LaserScan
from ductd.bus import topics
from ductd.bus.codec import MessageError
from ductd.bus.messages import DaemonStatus, VelocityCommand
from ductd.bus.session import BusError, decode_any, endpoint_config, load_zenoh_config, open_bus

from .conftest import CONFIGS

finite = st.floats(allow_nan=False, allow_infinity=False, width=64)
counts = st.integers(min_value=-(2**62), max_value=2**62)


@given(st.lists(st.floats(width=32, allow_nan=True), max_size=800), finite, counts)
def test_scan_round_trip(ranges: list[float], stamp: float, device_ms: int) -> None:
    scan = LaserScan(stamp, -2.08, 0.006, 0.02, 5.6, np.array(ranges, np.float32), device_ms)
    back = topics.SCAN.codec.decode(topics.SCAN.codec.encode(scan))
    assert back.stamp_s == stamp and back.device_stamp_ms == device_ms
    np.testing.assert_array_equal(back.ranges_m, scan.ranges_m)


@given(finite, counts, counts, counts, counts)
def test_encoder_round_trip(stamp: float, a: int, b: int, c: int, d: int) -> None:
    sample = EncoderSample(stamp, a, b, c, d)
    assert topics.ENCODERS.codec.decode(topics.ENCODERS.codec.encode(sample)) == sample


@given(finite, st.tuples(finite, finite, finite), st.tuples(finite, finite, finite), finite)
def test_imu_round_trip(stamp: float, acc: tuple, gyro: tuple, temp: float) -> None:  # type: ignore[type-arg]
    sample = ImuSample(stamp, acc, gyro, temp)
    assert topics.IMU.codec.decode(topics.IMU.codec.encode(sample)) == sample


@given(finite, st.none() | st.floats(0, 1), st.integers(0, 15))
def test_floor_round_trip_keeps_no_target(stamp: float, rng: float | None, status: int) -> None:
    sample = FloorRange(stamp, rng, status)
    back = topics.FLOOR.codec.decode(topics.FLOOR.codec.encode(sample))
    assert back == sample and back.no_target == (rng is None)


def test_bumper_round_trip() -> None:
    state = BumperState(1.5, (False, True))
    back = topics.BUMPER.codec.decode(topics.BUMPER.codec.encode(state))
    assert back == state and back.pressed


@pytest.mark.parametrize(
    ("topic", "payload", "match"),
    [
        (topics.SCAN, b"short", "shorter than its header"),
        (
            topics.SCAN,
            topics.SCAN.codec.encode(LaserScan(0, 0, 0.1, 0, 1, np.zeros(4, np.float32)))[:-2],
            "header says 4 beams",
        ),
        (topics.IMU, b"\x00" * 10, "10 bytes, expected 64"),
        (topics.CMD_VEL, b"not json", "Invalid JSON"),
        (topics.CMD_VEL, b'{"v_m_s": 0.1}', "w_rad_s: Field required"),
        (topics.CMD_VEL, b'{"v_m_s": 0.1, "w_rad_s": 0, "turbo": 1}', "turbo: unknown key"),
        (topics.CMD_VEL, b'{"v_m_s": NaN, "w_rad_s": 0}', "v_m_s"),
        (topics.CMD_VEL, b'{"v_m_s": 5.0, "w_rad_s": 0}', "less than or equal to 1"),
    ],
)
def test_malformed_payloads_are_refused_with_the_reason(topic, payload, match) -> None:  # type: ignore[no-untyped-def]
    with pytest.raises(MessageError, match=match) as caught:
        topic.codec.decode(payload)
    assert topic.codec.schema in str(caught.value)


def test_every_topic_key_is_under_duct_robot() -> None:
    for topic in topics.ALL_TOPICS:
        key = topic.key("r2")
        assert key.startswith("duct/r2/")
        assert topics.topic_for_key(key) is topic
    assert {t.name for t in topics.ALL_TOPICS if t.is_command} == {"cmd/vel"}


def test_shipped_zenoh_configs_are_loopback_without_multicast() -> None:
    # the bench link's configs reach a cabled machine: tests/test_access_control.py
    bench_link = {"zenoh-bench.json5", "zenoh-operator.json5"}
    for path in CONFIGS.glob("zenoh-*.json5"):
        config = load_zenoh_config(path)
        assert json.loads(config.get_json("scouting/multicast/enabled")) is False
        if path.name in bench_link:
            continue
        for section in ("listen/endpoints", "connect/endpoints"):
            for endpoint in json.loads(config.get_json(section)):
                assert endpoint.startswith(("tcp/127.0.0.1:", "unixsock-stream/")), endpoint


def test_a_config_with_multicast_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "z.json5"
    path.write_text('{ mode: "peer", listen: { endpoints: ["tcp/127.0.0.1:0"] } }')
    with pytest.raises(BusError, match=r"multicast\.enabled must be false"):
        load_zenoh_config(path)


def test_pub_sub_between_two_sessions_and_bad_messages_counted(zenoh_endpoint: str) -> None:
    async def main() -> None:
        async with (
            open_bus(endpoint_config(zenoh_endpoint), "r1") as daemon,
            open_bus(endpoint_config(zenoh_endpoint, listen=False), "r1") as tool,
        ):
            commands = daemon.subscribe(topics.CMD_VEL)
            await asyncio.sleep(0.3)  # let the link and the subscription's interest settle
            tool.publisher(topics.CMD_VEL).put(VelocityCommand(v_m_s=0.05, w_rad_s=0.1))
            received = await asyncio.wait_for(commands.recv(), 5.0)
            assert received.v_m_s == 0.05 and received.w_rad_s == 0.1
            tool.session.put(daemon.key(topics.CMD_VEL), b'{"v_m_s": "fast"}')
            tool.publisher(topics.CMD_VEL).put(VelocityCommand(v_m_s=0.02, w_rad_s=0.0))
            second = await asyncio.wait_for(commands.recv(), 5.0)
            assert second.v_m_s == 0.02  # the malformed one in between was skipped
            assert daemon.rejected["cmd/vel"] == 1

    asyncio.run(main())


def test_slow_reader_loses_the_oldest_not_the_newest(zenoh_endpoint: str) -> None:
    async def main() -> None:
        async with open_bus(endpoint_config(zenoh_endpoint), "r1") as bus:
            sub = bus.subscribe(topics.CMD_VEL, depth=4)
            pub = bus.publisher(topics.CMD_VEL)
            for i in range(10):
                pub.put(VelocityCommand(v_m_s=i / 100, w_rad_s=0.0))
            await asyncio.sleep(0)
            got = [(await sub.recv()).v_m_s for _ in range(4)]
            assert got == [0.06, 0.07, 0.08, 0.09]
            assert sub.dropped == 6

    asyncio.run(main())


def test_queryable_and_liveliness(zenoh_endpoint: str) -> None:
    status = DaemonStatus(stamp_s=1.0, robot_id="r1", mode="manual", backend="sim", uptime_s=1.0)

    async def main() -> None:
        async with (
            open_bus(endpoint_config(zenoh_endpoint), "r1") as daemon,
            open_bus(endpoint_config(zenoh_endpoint, listen=False), "r1") as tool,
        ):
            daemon.queryable(topics.STATUS, lambda: status)
            daemon.liveliness_token()
            await asyncio.sleep(0.3)
            answer = await tool.get(topics.STATUS, timeout_s=3.0)
            assert answer == status
            alive = await asyncio.to_thread(
                lambda: list(tool.session.liveliness().get("duct/r1/alive", timeout=3.0))
            )
            assert [str(r.ok.key_expr) for r in alive if r.ok is not None] == ["duct/r1/alive"]
            with pytest.raises(BusError, match="no answer"):
                await tool.get(topics.STATUS, robot_id="nobody", timeout_s=0.5)

    asyncio.run(main())


def test_decode_any_by_key() -> None:
    from ductd.bus.session import RawSample

    payload = topics.CMD_VEL.codec.encode(VelocityCommand(v_m_s=0.0, w_rad_s=math.pi))
    topic, message = decode_any(RawSample("duct/x/cmd/vel", "application/json", payload))
    assert topic is topics.CMD_VEL and message.w_rad_s == pytest.approx(math.pi)
    assert decode_any(RawSample("duct/x/unknown", "", b"raw")) == (None, b"raw")
    assert zenoh  # the real library is what these tests exercise


def test_polled_subscription_keeps_the_newest_and_refuses_bad_payloads(
    zenoh_endpoint: str,
) -> None:
    async def main() -> None:
        async with (
            open_bus(endpoint_config(zenoh_endpoint), "r1") as daemon,
            open_bus(endpoint_config(zenoh_endpoint, listen=False), "r1") as tool,
        ):
            commands = daemon.subscribe_polled(topics.CMD_VEL, depth=3)
            await asyncio.sleep(0.3)
            assert commands.poll() is None
            pub = tool.publisher(topics.CMD_VEL)
            for i in range(5):
                pub.put(VelocityCommand(v_m_s=i / 100, w_rad_s=0.0))
            tool.session.put(daemon.key(topics.CMD_VEL), b"{broken")
            await asyncio.sleep(0.3)
            # the ring kept the newest three: 0.03, 0.04 and the broken one
            newest = commands.latest()
            assert newest is not None and newest.v_m_s == 0.04
            assert commands.rejected == 1 and daemon.rejected["cmd/vel"] == 1
            assert commands.poll() is None

    asyncio.run(main())


def test_own_messages_reach_own_subscribers_once_as_a_remote_session_sees_them(
    zenoh_endpoint: str,
) -> None:
    """A bus's own puts go to its callback subscribers directly (not through Zenoh): each
    once, in order, with the key and encoding another session's subscription sees; a
    subscription made after the publisher gets the puts from then on; polled ones still
    get them through Zenoh."""

    async def main() -> None:
        async with (
            open_bus(endpoint_config(zenoh_endpoint), "r1") as daemon,
            open_bus(endpoint_config(zenoh_endpoint, listen=False), "r1") as tool,
        ):
            raw = daemon.subscribe_raw("duct/r1/**", depth=64)
            remote_raw = tool.subscribe_raw("duct/r1/**", depth=64)
            other_robot = daemon.subscribe_raw("duct/r2/**", depth=64)
            encoders = daemon.publisher(topics.ENCODERS)
            typed = daemon.subscribe(topics.ENCODERS, depth=64)  # after the publisher
            polled = daemon.subscribe_polled(topics.ENCODERS, depth=64)
            await asyncio.sleep(0.3)
            samples = [EncoderSample(i / 50, i, -i, 10 * i, -10 * i) for i in range(5)]
            for sample in samples:
                encoders.put(sample)
            command = VelocityCommand(v_m_s=0.01, w_rad_s=0.0)
            daemon.publisher(topics.CMD_VEL).put(command)
            assert [await typed.recv() for _ in samples] == samples
            assert typed.poll() is None  # once each: not again through Zenoh
            assert [polled.poll() for _ in samples] == samples
            mine = [raw.get_nowait() for _ in range(6)]
            assert raw.get_nowait() is None and other_robot.get_nowait() is None
            await asyncio.sleep(0.3)
            theirs = [remote_raw.get_nowait() for _ in range(6)]
            assert mine == theirs
            assert [s.key for s in mine if s is not None] == ["duct/r1/encoders"] * 5 + [
                "duct/r1/cmd/vel"
            ]
            assert mine[-1] is not None and mine[-1].encoding == topics.CMD_VEL.codec.encoding
            # what another session publishes still arrives, once
            tool.publisher(topics.ENCODERS).put(samples[0])
            assert await asyncio.wait_for(typed.recv(), 5.0) == samples[0]
            assert (await raw.get()).key == "duct/r1/encoders"
            await asyncio.sleep(0.2)
            assert typed.poll() is None and raw.get_nowait() is None

    asyncio.run(main())
