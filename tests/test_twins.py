"""The simulated devices: pacing, values, noise-free truths, faults, life cycle."""

from __future__ import annotations

import asyncio
import dataclasses
import math
from collections.abc import Callable, Coroutine
from pathlib import Path
from typing import Any, TypeVar

import numpy as np
import pytest

from drivers.base import DeviceError, Sensor
from drivers.battery.sim import SimBattery
from drivers.bumper.sim import SimBumper
from drivers.camera.sim import SimCamera
from drivers.ceiling.sim import SimCeilingSensor, sharp_distance_m
from drivers.encoders.sim import SimEncoders
from drivers.floor.sim import SimFloorSensor
from drivers.imu.sim import GRAVITY_M_S2, SimImu
from drivers.laser.sim import SimLaser
from drivers.motors.sim import SimMotors
from drivers.servo.sim import SimServo
from drivers.sim.config import FaultSpec, NoiseSpec, SimConfig, SlipSpec
from drivers.sim.geometry import WorldGeometry
from drivers.sim.physics import SimWorld
from drivers.sim.twins import make_sim_devices
from drivers.sim.world import Bar, StartPose, load_world
from drivers.spec import DriveSpec, RobotSpec

from .conftest import WORLDS

T = TypeVar("T")

SILENT = NoiseSpec(
    laser_range_std_m=0.0,
    laser_dropout_prob=0.0,
    gyro_std_rad_s=0.0,
    gyro_bias_rad_s=0.0,
    gyro_bias_walk_rad_s2=0.0,
    accel_std_m_s2=0.0,
    floor_std_m=0.0,
    ceiling_std_m=0.0,
    battery_std_v=0.0,
)
EXACT = SimConfig(slip=SlipSpec(mean=0.0, std=0.0, burst_prob_per_s=0.0), motor_time_constant_s=0.0)


class ManualClock:
    """Simulated time that jumps ahead when awaited, stepping the world on the way."""

    def __init__(self, world: SimWorld | None = None) -> None:
        self.t_s = 0.0
        self.world = world

    def now(self) -> float:
        return self.t_s

    async def sleep(self, delay_s: float) -> None:
        await self.sleep_until(self.t_s + delay_s)

    async def sleep_until(self, t_s: float) -> None:
        if t_s > self.t_s:
            if self.world is not None:
                self.world.advance_to(t_s)
            self.t_s = t_s
        await asyncio.sleep(0)


def run(coroutine: Coroutine[Any, Any, T]) -> T:
    return asyncio.run(coroutine)


def make_world(
    name: str = "straight",
    sim: SimConfig = EXACT,
    robot: RobotSpec | None = None,
    **world_changes: Any,
) -> tuple[SimWorld, ManualClock]:
    world = dataclasses.replace(load_world(WORLDS / f"{name}.toml"), **world_changes)
    sim_world = SimWorld(
        world, WorldGeometry(world), robot or RobotSpec(), sim, np.random.default_rng(3)
    )
    return sim_world, ManualClock(sim_world)


async def read_n(sensor: Sensor[T], count: int) -> list[T]:
    return [await sensor.read() for _ in range(count)]


# ---------------------------------------------------------------------- sensors


def test_laser_sees_the_walls_abeam_in_a_straight_duct() -> None:
    world, clock = make_world()
    laser = SimLaser(world, clock, noise=SILENT)

    async def scan() -> list[Any]:
        async with laser:
            return await read_n(laser, 3)

    scans = run(scan())
    assert [s.stamp_s for s in scans] == pytest.approx([0.1, 0.2, 0.3])
    first = scans[0]
    assert first.ranges_m.dtype == np.float32 and first.ranges_m.shape == (682,)
    angles = first.angles_rad
    left = int(np.argmin(np.abs(angles - math.pi / 2)))
    assert angles[left] == pytest.approx(math.pi / 2)
    assert first.ranges_m[left] == pytest.approx(0.15, abs=1e-6)
    assert math.isnan(first.ranges_m[int(np.argmin(np.abs(angles)))])  # 5.65 m > range_max
    assert first.device_stamp_ms == 100


def test_laser_noise_is_quantised_to_millimetres_with_dropouts() -> None:
    world, clock = make_world()
    noise = NoiseSpec(laser_range_std_m=0.01, laser_dropout_prob=0.2)
    laser = SimLaser(world, clock, noise=noise)

    async def scan() -> Any:
        async with laser:
            return await laser.read()

    ranges = run(scan()).ranges_m.astype(np.float64)
    valid = ranges[np.isfinite(ranges)]
    np.testing.assert_allclose(valid * 1000.0, np.round(valid * 1000.0), atol=1e-3)
    assert 0.1 < np.isnan(ranges).mean() < 0.4


def test_encoders_agree_with_the_distance_driven() -> None:
    world, clock = make_world()
    encoders = SimEncoders(world, clock)
    metres_per_count = world.robot.drive.metres_per_count

    async def drive() -> Any:
        async with encoders:
            world.set_wheel_command(0.1, 0.1)
            samples = await read_n(encoders, 500)  # 10 s at 50 Hz
            return samples

    samples = run(drive())
    last = samples[-1]
    assert last.left_total * metres_per_count == pytest.approx(1.0, abs=metres_per_count)
    assert sum(s.left_delta for s in samples) == last.left_total
    assert world.pose_in_map().x == pytest.approx(1.0, abs=1e-6)


def test_encoders_survive_a_16_bit_counter_wrapping() -> None:
    robot = RobotSpec(drive=DriveSpec(counter_bits=16))
    world, clock = make_world(robot=robot, start=StartPose(5.0, 0.0, 0.0))
    encoders = SimEncoders(world, clock)
    counts_per_m = 1.0 / robot.drive.metres_per_count

    async def drive() -> Any:
        async with encoders:
            world.set_wheel_command(-0.1, -0.1)  # backwards: the counter wraps below 0 at once
            await read_n(encoders, 100)
            world.set_wheel_command(0.1, 0.1)  # then forwards across the wrap again...
            await read_n(encoders, 150)
            world.set_wheel_command(0.3, 0.3)  # ...and far enough to wrap past 2**16
            return await read_n(encoders, 1500)

    last = run(drive())[-1]
    expected_m = -0.2 + 0.3 + 0.3 * 30.0  # the body is blocked at the end, the wheels turn
    assert expected_m * counts_per_m > 2**16
    assert last.left_total == pytest.approx(expected_m * counts_per_m, abs=2)
    assert last.right_total == last.left_total


def test_imu_measures_rotation_gravity_and_bias() -> None:
    world, clock = make_world()
    noise = SILENT.model_copy(update={"gyro_bias_rad_s": 0.01})
    imu = SimImu(world, clock, noise=noise)

    async def turn() -> Any:
        async with imu:
            still = await imu.read()
            world.set_wheel_command(-0.035, 0.035)
            await read_n(imu, 10)
            return still, await imu.read()

    still, turning = run(turn())
    assert still.gyro_rad_s[2] == pytest.approx(0.01)
    assert still.accel_m_s2 == pytest.approx((0.0, 0.0, GRAVITY_M_S2))
    assert turning.gyro_rad_s[2] == pytest.approx(0.5 + 0.01)
    assert still.temperature_c == pytest.approx(30.0, abs=1.0)


def test_floor_sensor_reports_no_target_over_a_hole() -> None:
    world, clock = make_world("hazard_hole", start=StartPose(1.15, 0.0, 0.0))
    floor = SimFloorSensor(world, clock, noise=SILENT)

    async def read() -> Any:
        async with floor:
            over_hole = await floor.read()
            world.set_arm_target(math.pi / 2)
            return over_hole, (await read_n(floor, 30))[-1]

    over_hole, retracted = run(read())
    assert over_hole.range_m is None and over_hole.status == 7 and over_hole.no_target
    # Folded to the side, the tip (0.11 + 0 m ahead, 0.10 m left) is over floor again.
    assert retracted.range_m == pytest.approx(0.03) and retracted.status == 0


def test_ceiling_sensor_sees_a_bar() -> None:
    tip_x = 0.3 + 0.11 + 0.10
    bar = Bar((tip_x, -0.15), (tip_x, 0.15), bottom=0.095)
    for bars, expected_m in (((), 0.25), ((bar,), 0.045)):
        world, clock = make_world(bars=bars)
        ceiling = SimCeilingSensor(world, clock, noise=SILENT)

        async def read(sensor: SimCeilingSensor = ceiling) -> Any:
            async with sensor:
                return await sensor.read()

        reading = run(read())
        assert reading.range_m == pytest.approx(expected_m)
        assert sharp_distance_m(reading.raw_v) == pytest.approx(expected_m)


def test_bumper_closes_at_the_wall() -> None:
    world, clock = make_world("hazard_wall")
    bumper = SimBumper(world, clock)

    async def drive() -> Any:
        async with bumper:
            free = await bumper.read()
            world.set_wheel_command(0.1, 0.1)
            while not (state := await bumper.read()).pressed:
                assert clock.now() < 20.0
            return free, state

    free, pressed = run(drive())
    assert free.switches == (False, False)
    assert pressed.switches == (True, True)
    assert world.counters["wall"] == 0  # the arm found it before the body


def test_servo_moves_at_its_rate_and_clamps() -> None:
    world, clock = make_world()
    servo = SimServo(world, clock)

    async def sweep() -> Any:
        async with servo:
            await servo.set_target(0.6)
            first = await servo.read()  # one servo period later
            states = await read_n(servo, 10)
            await servo.set_target(3.0)
            return first, states[-1], await servo.read()

    first, settled, clamped = run(sweep())
    period_s = 1.0 / world.robot.rates.servo_hz
    assert first.angle_rad == pytest.approx(world.robot.arm.servo_rate_rad_s * period_s)
    assert settled.angle_rad == pytest.approx(0.6)
    assert clamped.target_rad == pytest.approx(math.pi / 2)


def test_battery_reads_more_current_and_drains_faster_when_driving() -> None:
    readings = {}
    for speed in (0.0, 0.1):
        world, clock = make_world(sim=EXACT.model_copy(update={"noise": SILENT}))
        battery = SimBattery(world, clock)

        async def read(sensor: SimBattery = battery, w: SimWorld = world, v: float = speed) -> Any:
            async with sensor:
                w.set_wheel_command(v, v)
                return await read_n(sensor, 60)

        readings[speed] = run(read())
    idle, driving = readings[0.0], readings[0.1]
    assert idle[0].voltage_v < 8.4 and idle[0].current_a == pytest.approx(3.5 / 8.4, rel=1e-3)
    assert driving[-1].current_a > idle[-1].current_a
    assert idle[0].voltage_v - idle[-1].voltage_v < driving[0].voltage_v - driving[-1].voltage_v


def test_camera_frames_change_with_the_view() -> None:
    world, clock = make_world("hazard_wall")
    camera = SimCamera(world, clock)

    async def film() -> Any:
        async with camera:
            far = await camera.read()
            world.set_wheel_command(0.1, 0.1)
            await read_n(camera, 14)
            return far, await camera.read()

    far, near = run(film())
    assert far.pixels.shape == (60, 80) and far.pixels.dtype == np.uint8
    assert (far.index, near.index) == (1, 16)
    assert near.stamp_s == pytest.approx(8.0)
    assert np.abs(far.pixels.astype(int) - near.pixels.astype(int)).mean() > 10


# ---------------------------------------------------------------------- actuators


def test_motors_drive_the_world_and_trace_every_command(tmp_path: Path) -> None:
    trace = tmp_path / "motors.trace"
    world, clock = make_world(sim=EXACT.model_copy(update={"motor_trace": trace}))
    motors = SimMotors(world, clock)

    async def drive() -> None:
        async with motors:
            await motors.set_wheel_speeds(0.1, 0.05)
            assert motors.commanded == (0.1, 0.05)
            assert trace.read_text() == "0.000000 0.100000 0.050000\n"  # flushed at once
            await clock.sleep(1.0)
            await motors.set_wheel_speeds(0.1, 0.1)
            await clock.sleep(0.5)

    run(drive())
    assert trace.read_text().splitlines() == [
        "0.000000 0.100000 0.050000",
        "1.000000 0.100000 0.100000",
        "1.500000 0.000000 0.000000",
    ]
    assert world.wheel_command_m_s == (0.0, 0.0) and motors.commanded == (0.0, 0.0)
    assert world.pose_in_map().x > 0.1
    with pytest.raises(DeviceError):
        run(motors.set_wheel_speeds(0.1, 0.1))


def test_leds_and_buzzer_record_changes() -> None:
    world, clock = make_world()
    devices = make_sim_devices(world, clock)

    async def signal() -> None:
        async with devices.leds, devices.buzzer:
            await devices.leds.set_level(0.5)
            await devices.leds.set_level(0.5)
            await clock.sleep(1.0)
            await devices.leds.set_level(2.0)
            await devices.buzzer.set_on(True)
            assert devices.leds.level == 1.0 and devices.buzzer.on

    run(signal())
    assert devices.leds.changes == [(0.0, 0.5), (1.0, 1.0), (1.0, 0.0)]
    assert devices.buzzer.changes == [(1.0, True), (1.0, False)]


# ---------------------------------------------------------------------- faults and life cycle

SensorFactory = Callable[..., Sensor[Any]]
SENSORS: dict[str, SensorFactory] = {
    "laser": SimLaser,
    "encoders": SimEncoders,
    "imu": SimImu,
    "floor": SimFloorSensor,
    "ceiling": SimCeilingSensor,
    "bumper": SimBumper,
    "servo": SimServo,
    "battery": SimBattery,
    "camera": SimCamera,
}


def values_of(sample: Any) -> dict[str, Any]:
    values = {f.name: getattr(sample, f.name) for f in dataclasses.fields(sample)}
    values.pop("stamp_s")
    values.pop("device_stamp_ms", None)
    return values


def same_values(a: Any, b: Any) -> bool:
    return all(
        np.array_equal(np.asarray(x), np.asarray(y), equal_nan=True)
        if isinstance(x, np.ndarray)
        else x == y
        for x, y in zip(values_of(a).values(), values_of(b).values(), strict=True)
    )


def faulty(name: str, **fault: Any) -> tuple[Sensor[Any], SimWorld, ManualClock]:
    world, clock = make_world(sim=SimConfig())
    sensor = SENSORS[name](world, clock, faults=FaultSpec(**fault))
    return sensor, world, clock


@pytest.mark.parametrize("name", SENSORS)
def test_error_fault_raises_a_device_error(name: str) -> None:
    sensor, _, _ = faulty(name, error_prob=1.0)

    async def read() -> None:
        async with sensor:
            await sensor.read()

    with pytest.raises(DeviceError, match="simulated bus error") as caught:
        run(read())
    assert caught.value.device == name


@pytest.mark.parametrize("name", ["laser", "imu", "encoders"])
def test_drop_fault_skips_samples(name: str) -> None:
    sensor, _, clock = faulty(name, drop_prob=1.0)

    async def read() -> None:
        async with sensor:
            await asyncio.wait_for(sensor.read(), timeout=0.2)

    with pytest.raises(TimeoutError):
        run(read())
    assert clock.now() > 10.0  # many periods went by without a sample


def test_drop_fault_leaves_gaps_in_the_stamps() -> None:
    sensor, _, _ = faulty("laser", drop_prob=0.5)

    async def read() -> list[Any]:
        async with sensor:
            return await read_n(sensor, 40)

    gaps = np.diff([0.0] + [s.stamp_s for s in run(read())])
    assert gaps.min() == pytest.approx(0.1) and gaps.max() >= 0.3 - 1e-9


@pytest.mark.parametrize("name", SENSORS)
def test_late_fault_stamps_later(name: str) -> None:
    on_time, _, _ = faulty(name)
    late, _, _ = faulty(name, late_prob=1.0, late_s=0.03)

    async def first(sensor: Sensor[Any]) -> Any:
        async with sensor:
            return await sensor.read()

    assert run(first(late)).stamp_s == pytest.approx(run(first(on_time)).stamp_s + 0.03)


@pytest.mark.parametrize("name", ["imu", "laser", "battery"])
def test_stuck_fault_repeats_the_values(name: str) -> None:
    sensor, _, _ = faulty(name, stuck_prob=1.0, stuck_s=1.0)

    async def read() -> list[Any]:
        async with sensor:
            return await read_n(sensor, 4)

    samples = run(read())
    assert all(same_values(samples[0], s) for s in samples[1:])
    assert len({s.stamp_s for s in samples}) == 4


@pytest.mark.parametrize("name", SENSORS)
def test_garbage_fault_differs_from_the_truth(name: str) -> None:
    honest, _, _ = faulty(name)
    garbled, _, _ = faulty(name, garbage_prob=1.0)

    async def first(sensor: Sensor[Any]) -> Any:
        async with sensor:
            return await sensor.read()

    truth, garbage = run(first(honest)), run(first(garbled))
    assert garbage.stamp_s == truth.stamp_s
    assert not same_values(truth, garbage)


@pytest.mark.parametrize("name", SENSORS)
def test_read_after_close_raises(name: str) -> None:
    world, clock = make_world()
    sensor = SENSORS[name](world, clock)

    async def use() -> None:
        async with sensor:
            await sensor.read()
        await sensor.read()

    with pytest.raises(DeviceError):
        run(use())


def test_make_sim_devices_is_complete_and_reproducible() -> None:
    def first_scan() -> Any:
        world, clock = make_world(sim=SimConfig(seed=11))
        devices = make_sim_devices(world, clock)
        assert [d.name for d in devices.all()] == [
            "laser",
            "encoders",
            "imu",
            "floor",
            "ceiling",
            "bumper",
            "leds",
            "buzzer",
            "motors",
            "servo",
            "battery",
            "camera",
        ]

        async def read() -> Any:
            for device in devices.all():
                await device.open()
            scan = await devices.laser.read()
            for device in devices.all():
                await device.close()
            return scan

        return run(read())

    a, b = first_scan(), first_scan()
    assert same_values(a, b)


def test_normal_pool_gives_what_scalar_normal_calls_give() -> None:
    from drivers.sim.draws import NormalPool

    scalar, pooled = np.random.default_rng([3, 9]), np.random.default_rng([3, 9])
    pool = NormalPool(pooled, block=64)  # several blocks
    stds = [0.002, 0.005, 1.0, 0.0]
    expected = [float(scalar.normal(0.0, stds[i % 4])) for i in range(1000)]
    assert [pool.normal(0.0, stds[i % 4]) for i in range(1000)] == expected
    assert pool.normal(0.25, 0.5) == float(scalar.normal(0.25, 0.5))


def test_floor_and_ceiling_noise_is_the_generator_s_own_normal_sequence() -> None:
    """The twins' noise from a pool: the values numpy's scalar normal() gave before."""
    sim = SimConfig()
    simworld, clock = make_world(sim=sim)
    floor = SimFloorSensor(simworld, clock, rng=np.random.default_rng([1, 2]))
    ceiling = SimCeilingSensor(simworld, clock, rng=np.random.default_rng([1, 3]))
    floor_rng, ceiling_rng = np.random.default_rng([1, 2]), np.random.default_rng([1, 3])
    floor_rng.spawn(1), ceiling_rng.spawn(1)  # as the twins' fault injectors do
    true_floor, true_ceiling = simworld.floor_range_m(), simworld.ceiling_range_m()
    assert true_floor is not None and true_ceiling is not None
    for i in range(1500):
        got = floor._measure(i / 50).range_m
        want = true_floor + float(floor_rng.normal(0.0, sim.noise.floor_std_m))
        assert got == min(max(round(want, 3), 0.0), 0.255)
        if i % 2:
            raw = ceiling._measure(i / 50)
            want = true_ceiling + float(ceiling_rng.normal(0.0, sim.noise.ceiling_std_m))
            assert raw.range_m == (want if 0.04 <= want <= 0.30 else None)
