"""The simulated ground truth: motion, slip, contacts, falls, sensor queries, battery."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import shapely
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.sim.config import SimConfig, SlipSpec
from drivers.sim.geometry import WorldGeometry
from drivers.sim.physics import Pose2D, SimWorld
from drivers.sim.world import Bar, Bump, StartPose, World, load_world
from drivers.spec import RobotSpec

from .conftest import WORLDS

NO_SLIP = SlipSpec(mean=0.0, std=0.0, burst_prob_per_s=0.0)
EXACT = SimConfig(slip=NO_SLIP, motor_time_constant_s=0.0, physics_hz=100.0)
ROBOT = RobotSpec()


def make_sim(world: World | str, sim: SimConfig = EXACT, robot: RobotSpec = ROBOT) -> SimWorld:
    if isinstance(world, str):
        world = load_world(WORLDS / f"{world}.toml")
    return SimWorld(world, WorldGeometry(world), robot, sim, np.random.default_rng(7))


def drive(sim: SimWorld, left_m_s: float, right_m_s: float, duration_s: float) -> None:
    sim.set_wheel_command(left_m_s, right_m_s)
    sim.advance_to(sim.time_s + duration_s)


def wheel_travel_m(sim: SimWorld) -> tuple[float, float]:
    radius_m = sim.robot.drive.wheel_radius_m
    left, right = sim.wheel_angle_rad
    return left * radius_m, right * radius_m


def test_driving_straight_without_slip_is_exact() -> None:
    sim = make_sim("straight")
    drive(sim, 0.1, 0.1, 10.0)
    pose = sim.pose_in_map()
    assert pose.x == pytest.approx(1.0, abs=1e-9)
    assert pose.y == pytest.approx(0.0, abs=1e-12)
    assert pose.yaw == pytest.approx(0.0, abs=1e-12)
    assert wheel_travel_m(sim) == pytest.approx((1.0, 1.0), abs=1e-9)
    assert sim.ground_truth().x == pytest.approx(0.3 + 1.0, abs=1e-9)


def test_motor_lag_and_default_slip_make_the_ground_fall_behind_the_wheels() -> None:
    sim = make_sim("straight", SimConfig(slip=SlipSpec(mean=0.05, std=0.02)))
    drive(sim, 0.1, 0.1, 10.0)
    ground_m = sim.pose_in_map().x
    left_m, right_m = wheel_travel_m(sim)
    assert 0.9 < ground_m < min(left_m, right_m) < 1.0
    assert ground_m == pytest.approx(0.95 * (left_m + right_m) / 2, rel=0.02)


def test_slip_bursts_hit_each_wheel_independently() -> None:
    slip = SlipSpec(mean=0.0, std=0.0, burst_prob_per_s=2.0, burst_slip=0.5, burst_s=0.3)
    sim = make_sim("straight", SimConfig(slip=slip, motor_time_constant_s=0.0))
    drive(sim, 0.1, 0.1, 5.0)
    assert sim.pose_in_map().x < 0.45  # bursts lost a good part of the 0.5 m
    assert abs(sim.pose_in_map().yaw) > 1e-3  # the wheels slipped differently


def test_turning_in_place() -> None:
    sim = make_sim("straight")
    drive(sim, -0.035, 0.035, 2.0)  # 0.07 m/s difference over 0.14 m: 0.5 rad/s
    pose = sim.pose_in_map()
    assert pose.yaw == pytest.approx(1.0, abs=1e-9)
    assert (pose.x, pose.y) == pytest.approx((0.0, 0.0), abs=1e-12)
    assert sim.yaw_rate_rad_s == pytest.approx(0.5)


def test_map_frame_is_the_start_pose() -> None:
    world = load_world(WORLDS / "straight.toml")
    sim = make_sim(dataclasses.replace(world, start=StartPose(2.0, 0.0, math.pi)))
    drive(sim, 0.1, 0.1, 5.0)
    assert sim.ground_truth().x == pytest.approx(1.5, abs=1e-9)
    assert sim.pose_in_map().x == pytest.approx(0.5, abs=1e-9)
    assert sim.pose_in_map().y == pytest.approx(0.0, abs=1e-9)


@pytest.mark.parametrize(
    ("world", "kind"), [("hazard_wall", "wall"), ("hazard_bump", "bump"), ("hazard_bar", "bar")]
)
def test_a_contact_stops_the_body_and_counts_one_event(world: str, kind: str) -> None:
    sim = make_sim(world)
    drive(sim, 0.1, 0.1, 15.0)
    front_m = sim.ground_truth().x + ROBOT.body.front_m
    assert 1.3 - 0.002 < front_m < 1.3  # stopped within one step of the obstacle at x = 1.3
    assert sim.counters == {"wall": 0, "bar": 0, "bump": 0, "fall": 0} | {kind: 1}
    (event,) = sim.drain_events()
    assert event.kind == kind
    assert event.x == pytest.approx(sim.ground_truth().x)
    assert sim.in_contact and sim.bumper_pressed()

    wheels_before = wheel_travel_m(sim)
    drive(sim, 0.1, 0.1, 2.0)  # keep pushing: the wheels turn, the body does not move
    assert sim.ground_truth().x + ROBOT.body.front_m == pytest.approx(front_m)
    assert wheel_travel_m(sim)[0] == pytest.approx(wheels_before[0] + 0.2)
    assert sim.drain_events() == []

    drive(sim, -0.1, -0.1, 1.0)  # back off, then hit it again: a second episode
    drive(sim, 0.1, 0.1, 2.0)
    assert sim.counters[kind] == 2


def test_low_bumps_and_high_bars_are_no_obstacles() -> None:
    world = load_world(WORLDS / "straight.toml")
    world = dataclasses.replace(
        world,
        bumps=(Bump(((1.0, -0.15), (1.1, -0.15), (1.1, 0.15), (1.0, 0.15)), 0.005),),
        bars=(Bar((2.0, -0.15), (2.0, 0.15), bottom=0.15),),
    )
    sim = make_sim(world)
    drive(sim, 0.1, 0.1, 30.0)
    assert sim.ground_truth().x > 3.0
    assert sim.counters == {"wall": 0, "bar": 0, "bump": 0, "fall": 0}


def test_driving_onto_a_hole_is_a_fall() -> None:
    sim = make_sim("hazard_hole")
    drive(sim, 0.1, 0.1, 15.0)
    assert sim.fallen
    assert sim.counters["fall"] == 1
    (event,) = sim.drain_events()
    assert event.kind == "fall"
    caster_x = sim.ground_truth().x + ROBOT.body.casters_m[0][0]
    assert 1.3 <= caster_x < 1.302  # the front caster just went over the edge at x = 1.3
    x_when_fallen = sim.ground_truth().x
    drive(sim, 0.1, 0.1, 2.0)
    assert sim.ground_truth().x == x_when_fallen
    assert sim.counters["fall"] == 1


def test_floor_sensor_sees_the_hole_before_the_wheels_reach_it() -> None:
    world = load_world(WORLDS / "hazard_hole.toml")
    sim = make_sim(world)
    assert sim.floor_range_m() == pytest.approx(ROBOT.arm.floor_sensor_height_m)
    # Arm tip 0.21 m ahead of base_link: over the hole (x >= 1.3) while the caster is not.
    sim = make_sim(dataclasses.replace(world, start=StartPose(1.15, 0.0, 0.0)))
    assert sim.arm_tip_xy()[0] == pytest.approx(1.36)
    assert sim.floor_range_m() is None
    drive(sim, 0.0, 0.0, 0.1)
    assert not sim.fallen


def test_ceiling_sensor_sees_the_ceiling_or_a_bar() -> None:
    world = load_world(WORLDS / "straight.toml")
    sim = make_sim(world)
    sensor_m = ROBOT.arm.ceiling_sensor_height_m
    assert sim.ceiling_range_m() == pytest.approx(0.30 - sensor_m)
    tip_x = sim.arm_tip_xy()[0]
    bar = Bar((tip_x, -0.15), (tip_x, 0.15), bottom=0.2)
    sim = make_sim(dataclasses.replace(world, bars=(bar,)))
    assert sim.ceiling_range_m() == pytest.approx(0.2 - sensor_m)


def test_the_arm_tip_touches_the_wall_before_the_body() -> None:
    sim = make_sim("hazard_wall")
    sim.set_wheel_command(0.1, 0.1)
    while not sim.bumper_pressed() and sim.time_s < 15.0:
        sim.step(0.01)
    tip_x = sim.arm_tip_xy()[0]
    assert 1.3 - 0.011 < tip_x < 1.3
    assert sim.counters["wall"] == 0


def test_the_arm_moves_at_the_servo_rate_and_is_clamped() -> None:
    sim = make_sim("straight")
    sim.set_arm_target(1.0)
    sim.advance_to(0.1)
    assert sim.arm_angle_rad == pytest.approx(ROBOT.arm.servo_rate_rad_s * 0.1)
    sim.advance_to(1.0)
    assert sim.arm_angle_rad == pytest.approx(1.0)
    sim.set_arm_target(5.0)
    assert sim.arm_target_rad == pytest.approx(math.pi / 2)


def test_battery_drains_faster_when_driving() -> None:
    idle, driving = make_sim("straight"), make_sim("straight")
    drive(idle, 0.0, 0.0, 10.0)
    drive(driving, 0.1, 0.1, 10.0)
    full_j = ROBOT.battery.capacity_wh * 3600.0
    assert full_j - idle.battery_energy_j == pytest.approx(ROBOT.battery.idle_w * 10.0)
    assert driving.battery_energy_j < idle.battery_energy_j
    assert driving.state_of_charge < idle.state_of_charge < 1.0


def test_laser_sees_the_walls_abeam_in_a_straight_duct() -> None:
    sim = make_sim("straight")
    ranges = sim.laser_ranges()
    angles = sim.beam_angles_rad
    assert ranges.shape == (682,)
    left = int(np.argmin(np.abs(angles - math.pi / 2)))
    right = int(np.argmin(np.abs(angles + math.pi / 2)))
    assert angles[left] == pytest.approx(math.pi / 2)
    assert ranges[left] == pytest.approx(0.15, abs=1e-6)
    assert ranges[right] == pytest.approx(0.15, abs=1e-6)
    front = int(np.argmin(np.abs(angles)))
    assert math.isinf(ranges[front])  # the end wall is 5.65 m away, beyond range_max


def _body_polygon(sim: SimWorld) -> shapely.Polygon:
    body = ROBOT.body
    half_width_m = body.width_m / 2
    local = [
        (body.front_m, half_width_m),
        (body.front_m, -half_width_m),
        (-body.rear_m, -half_width_m),
        (-body.rear_m, half_width_m),
    ]
    pose = sim.ground_truth()
    c, s = math.cos(pose.yaw), math.sin(pose.yaw)
    return shapely.Polygon([(pose.x + c * x - s * y, pose.y + s * x + c * y) for x, y in local])


@settings(max_examples=15, deadline=None)
@given(
    commands=st.lists(
        st.tuples(st.floats(-0.1, 0.1), st.floats(-0.1, 0.1), st.floats(0.2, 3.0)),
        min_size=1,
        max_size=8,
    )
)
def test_the_body_never_enters_a_wall_whatever_the_commands(
    commands: list[tuple[float, float, float]],
) -> None:
    """The clearance shortcut must never let the body through a wall."""
    sim = make_sim("l_bend", SimConfig())
    interior = sim.geometry.interior.buffer(1e-9)
    for left_m_s, right_m_s, duration_s in commands:
        sim.set_wheel_command(left_m_s, right_m_s)
        end_s = sim.time_s + duration_s
        while sim.time_s < end_s:
            sim.step(0.01)
            assert interior.contains(_body_polygon(sim))


# -- the floor and ceiling answers kept between readings ------------------------------------


def _floor_as_first_written(sim: SimWorld, x: float, y: float) -> float | None:
    if sim.geometry.is_hole(x, y):
        return None
    height_m = sim.robot.arm.floor_sensor_height_m
    under_m = [
        h for poly, h in sim.geometry.bumps if h < height_m and shapely.contains_xy(poly, x, y)
    ]
    return height_m - max(under_m, default=0.0)


def _ceiling_as_first_written(sim: SimWorld, x: float, y: float) -> float | None:
    from drivers.sim.physics import CEILING_BEAM_RADIUS_M
    from drivers.sim.raycast import point_segment_distances

    sensor_m = sim.robot.arm.ceiling_sensor_height_m
    ceiling_m = float(sim.geometry.ceiling_height_at(x, y))
    if math.isnan(ceiling_m):
        return None
    geometry = sim.geometry
    if len(geometry.bars):
        near = point_segment_distances(np.array([x]), np.array([y]), geometry.bars)[0]
        above = (near <= CEILING_BEAM_RADIUS_M) & (geometry.bar_bottoms_m > sensor_m)
        if above.any():
            ceiling_m = min(ceiling_m, float(geometry.bar_bottoms_m[above].min()))
    return ceiling_m - sensor_m


@pytest.mark.parametrize(
    "name", ["crossroad", "hazard_bar", "hazard_bump", "hazard_hole", "t_junction"]
)
def test_floor_and_ceiling_answers_kept_between_readings_are_the_exact_ones(name: str) -> None:
    """A random walk of the arm tip over the world (small steps, as the arm sweeps and the
    robot drives, and jumps): every reading equals the one worked out from scratch."""
    sim = make_sim(name)
    rng = np.random.default_rng(len(name))
    xmin, ymin, xmax, ymax = sim.geometry.bounds
    # start near every hazard edge too: the answers change there
    starts = [(float(rng.uniform(xmin, xmax)), float(rng.uniform(ymin, ymax))) for _ in range(6)]
    for polygon in [*sim.geometry.holes, *(p for p, _ in sim.geometry.bumps)]:
        starts += [tuple(c) for c in np.asarray(polygon.exterior.coords)[:4]]
    for row in sim.geometry.bars:
        starts.append((float(row[0]), float(row[1])))
    checked = 0
    for x0, y0 in starts:
        pose = (x0, y0, float(rng.uniform(-math.pi, math.pi)))
        for _ in range(150):
            step = rng.normal(0.0, 0.004, 2) if rng.random() > 0.02 else rng.normal(0.0, 0.3, 2)
            pose = (
                pose[0] + float(step[0]),
                pose[1] + float(step[1]),
                pose[2] + rng.normal(0, 0.05),
            )
            sim.pose = Pose2D(*pose)
            sim.arm_angle_rad = float(rng.uniform(-math.pi / 2, math.pi / 2))
            x, y = sim.arm_tip_xy()
            assert sim.floor_range_m() == _floor_as_first_written(sim, x, y)
            assert sim.ceiling_range_m() == _ceiling_as_first_written(sim, x, y)
            checked += 1
    assert checked >= 900
