"""The daemon on the real drivers, every device an emulator of its wire protocol.

The laser and the Trinket are pseudo-terminals (the Trinket runs its real firmware in
simavr), pigpiod is a socket on 127.0.0.1, and the SPI and I2C buses are register-level
emulators handed to the real drivers in place of spidev and smbus2.
"""

from __future__ import annotations

import asyncio
import collections
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest

from drivers.real import BusFactories, make_real_devices
from drivers.sim.config import SimConfig
from drivers.sim.world import load_world
from ductd.backends import RealBackend, SimBackend, Simulation
from ductd.bus import topics
from ductd.bus.messages import VelocityCommand
from ductd.bus.session import decode_any, endpoint_config, open_bus
from ductd.clock import WallClock
from ductd.config import RobotConfig, load_robot_config
from ductd.daemon import run_daemon
from ductd.hardware import format_table, probe_all

from .conftest import CONFIGS, WORLDS
from .emulators.i2c_devices import I2cBusEmulator, Mpu6050Model, Vl6180xModel
from .emulators.pigpiod import FakePigpiod
from .emulators.spi_ls7366r import Ls7366rBoard
from .emulators.urg import UrgEmulator
from .test_trinket import _sim_missing  # the firmware build's own check


@dataclass
class Hardware:
    robot: RobotConfig
    buses: BusFactories
    urg: UrgEmulator
    pigpiod: FakePigpiod
    board: Any
    floor: Vl6180xModel


@pytest.fixture
def hardware(short_tmp: Path) -> Iterator[Hardware]:
    reason = _sim_missing()
    if reason:
        pytest.skip(reason)
    from .emulators.trinket import SimavrBoard, build_sim

    build_sim()
    spi = Ls7366rBoard(bus=0)
    i2c = I2cBusEmulator(bus=1)
    imu = Mpu6050Model(0x68)
    imu.gyro_noise_rad_s, imu.accel_noise_m_s2 = 0.002, 0.02  # a real chip is never still
    i2c.attach(imu)
    floor = Vl6180xModel(0x29)
    i2c.attach(floor)
    with UrgEmulator(short_tmp / "ttyACM0") as urg, FakePigpiod() as pigpiod:
        board = SimavrBoard()
        try:
            # the ceiling sensor sees a duct's ceiling (0.5 V: 25 cm); at 0 V, no signal,
            # the interlock would hold the motors
            board.set_adc_mv(0, 500)
            base = load_robot_config(CONFIGS / "robot.toml")
            devices = base.devices.model_dump() | {
                "backend": "real",
                "laser": {"port": str(urg.link_path)},
                "trinket": {"port": board.port, "baud": 115200},
                "camera": {"enabled": False},
            }
            devices["gpio"] |= {"pigpiod_host": pigpiod.host, "pigpiod_port": pigpiod.port}
            robot = RobotConfig.model_validate(base.model_dump() | {"devices": devices})
            buses = BusFactories(spi=spi.spi_factory, smbus=i2c.smbus)
            yield Hardware(robot, buses, urg, pigpiod, board, floor)
        finally:
            board.close()


def test_check_hardware_lists_every_device_ok(hardware: Hardware) -> None:
    devices = make_real_devices(
        hardware.robot.devices, hardware.robot.spec, WallClock(), hardware.buses
    )
    probes = asyncio.run(probe_all(devices, hardware.robot.devices, timeout_s=10.0))
    table = format_table(probes)
    assert [p.device for p in probes if not p.ok] == [], table
    assert {p.device for p in probes} == {
        "laser", "encoders", "imu", "floor", "ceiling", "bumper", "leds", "buzzer", "motors",
        "servo", "battery",
    }  # fmt: skip
    assert "URG-04LX" in table and "0x68" in table and "ductd-trinket" in table


def test_check_hardware_names_what_failed(hardware: Hardware) -> None:
    hardware.pigpiod.stop()
    devices = make_real_devices(
        hardware.robot.devices, hardware.robot.spec, WallClock(), hardware.buses
    )
    probes = asyncio.run(probe_all(devices, hardware.robot.devices, timeout_s=5.0))
    failed = {p.device: p.reason for p in probes if not p.ok}
    assert set(failed) == {"bumper", "leds", "buzzer", "motors"}
    assert all("pigpio must be running as pigpiod" in why for why in failed.values())


def _record(
    robot: RobotConfig, backend: Any, endpoint: str, duration_s: float
) -> dict[str, list[Any]]:
    messages: dict[str, list[Any]] = collections.defaultdict(list)

    async def main() -> None:
        async with open_bus(endpoint_config(endpoint, listen=False), robot.robot_id) as operator:
            everything = operator.subscribe_raw(f"duct/{robot.robot_id}/**", depth=100_000)

            async def record() -> None:
                while True:
                    topic, message = decode_any(await everything.get())
                    if topic is not None:
                        messages[topic.name].append(message)

            recorder = asyncio.create_task(record())
            try:
                await run_daemon(
                    robot, endpoint_config(endpoint), asyncio.Event(), backend=backend,
                    duration_s=duration_s,
                )  # fmt: skip
                await asyncio.sleep(0.3)
            finally:
                recorder.cancel()

    asyncio.run(main())
    return messages


def _rate_hz(samples: list[Any]) -> float:
    stamps = [s.stamp_s for s in samples]
    return (len(stamps) - 1) / (stamps[-1] - stamps[0]) if len(stamps) > 2 else 0.0


SENSORS = ("scan", "encoders", "imu", "floor", "ceiling", "bumper", "arm", "battery")


def test_daemon_on_emulated_hardware_runs_as_on_the_twins(
    hardware: Hardware, short_tmp: Path
) -> None:
    robot = hardware.robot
    real = _record(
        robot, RealBackend(robot, buses=hardware.buses), f"unixsock-stream/{short_tmp}/r.sock", 4.0
    )
    sim_config = SimConfig(world=WORLDS / "straight.toml", time_scale=1.0)
    twins = _record(
        robot,
        SimBackend(robot, Simulation(load_world(sim_config.world), sim_config)),
        f"unixsock-stream/{short_tmp}/s.sock",
        4.0,
    )
    expected = set(twins) - {"sim/pose", "sim/events", "camera"}  # the simulation's own, no camera
    assert set(real) >= expected, f"missing on hardware: {expected - set(real)}"
    for name in SENSORS:
        if name == "battery":
            continue  # 1 Hz: too few samples in 4 s to compare a rate
        assert _rate_hz(real[name]) == pytest.approx(_rate_hz(twins[name]), rel=0.15), name
    assert len(real["battery"]) >= 2
    scan = real["scan"][-1]
    assert scan.ranges_m.size == 682
    assert real["status"][-1].backend == "real"


def test_an_unreadable_floor_sensor_stops_the_motors_and_says_why(
    hardware: Hardware, short_tmp: Path
) -> None:
    """The floor sensor vanishes from the bus while the robot drives: the motors stop."""
    robot = hardware.robot
    endpoint = f"unixsock-stream/{short_tmp}/f.sock"
    states: list[Any] = []
    duty_after: list[int] = []
    left_pwm = robot.devices.gpio.motor_pwm_pins[0]

    async def main() -> None:
        backend = RealBackend(robot, buses=hardware.buses)
        async with open_bus(endpoint_config(endpoint, listen=False), robot.robot_id) as operator:
            motors = operator.subscribe(topics.MOTORS, depth=1000)
            commands = operator.publisher(topics.CMD_VEL)

            async def drive_then_unplug() -> None:
                await operator.wait_alive()
                for i in range(40):  # 4 s of commands at 10 Hz
                    commands.put(VelocityCommand(v_m_s=0.08, w_rad_s=0.0))
                    if i == 15:
                        hardware.floor.faults.absent = True  # the sensor stops answering
                    if i == 35:
                        duty_after.append(hardware.pigpiod.hardware_pwm(left_pwm)[1])
                    await asyncio.sleep(0.1)

            driver = asyncio.create_task(drive_then_unplug())
            await run_daemon(
                robot, endpoint_config(endpoint), asyncio.Event(), backend=backend, duration_s=5.0
            )
            await driver
            while (state := motors.poll()) is not None:
                states.append(state)

    asyncio.run(main())
    moving = [s for s in states if s.left_m_s > 0.0]
    assert moving, "the robot never drove"
    stopped = [s for s in states if s.stamp_s > moving[-1].stamp_s and s.stopped_reason]
    assert stopped and "safety sensor floor unreadable" in stopped[0].stopped_reason
    assert "floor" in stopped[0].stopped_reason and "Remote I/O" in stopped[0].stopped_reason
    assert duty_after == [0]  # commands kept coming, the PWM stayed at zero
