"""The daemon with its simulated twins, driven over Zenoh from a second session."""

from __future__ import annotations

import asyncio
import itertools
import math
from pathlib import Path

import numpy as np
import pytest

from drivers.sim.config import SimConfig
from drivers.sim.world import load_world
from ductd.backends import SimBackend, Simulation
from ductd.bus import topics
from ductd.bus.messages import VelocityCommand
from ductd.bus.session import Bus, endpoint_config, open_bus
from ductd.config import LimitsConfig, RobotConfig
from ductd.daemon import run_daemon

from .conftest import WORLDS
from .simrun import forward, run_sim

#: Metal-floor slip without the bursts: a burst turns an open-loop robot into the wall,
#: which is realistic but not what these tests are about.
STEADY = {"mean": 0.02, "std": 0.02, "burst_prob_per_s": 0.0}
#: The simulator's own collisions and falls: without the interlock, which stops the robot
#: before any of them (tests/test_interlock_sim.py).
NO_INTERLOCK = {"interlock": False}


@pytest.mark.parametrize(
    ("world", "kind"),
    [("hazard_wall", "wall"), ("hazard_bump", "bump"), ("hazard_bar", "bar")],
)
def test_driving_into_a_hazard_is_one_collision_published_and_counted(
    zenoh_endpoint: str, world: str, kind: str
) -> None:
    run = run_sim(
        WORLDS / f"{world}.toml",
        zenoh_endpoint,
        duration_s=16.0,
        drive=forward(0.1),
        slip=STEADY,
        daemon_options=NO_INTERLOCK,
    )
    events = run.of("sim/events")
    assert [e.kind for e in events] == [kind], events
    assert events[0].count == 1
    assert run.result.counters[f"sim_{kind}"] == 1
    assert run.result.outcome == "duration"
    # the body stopped at the obstacle: the true pose stops advancing
    poses = run.of("sim/pose")
    assert poses[-1].x_m == pytest.approx(poses[-20].x_m, abs=0.005)
    assert 0.3 < poses[-1].x_m < 1.5


def test_driving_into_a_hole_is_a_fall_that_ends_the_run(zenoh_endpoint: str) -> None:
    run = run_sim(
        WORLDS / "hazard_hole.toml",
        zenoh_endpoint,
        duration_s=30.0,
        drive=forward(0.1),
        slip=STEADY,
        daemon_options=NO_INTERLOCK,
    )
    assert [e.kind for e in run.of("sim/events")] == ["fall"]
    assert run.result.counters["sim_fall"] == 1
    assert run.result.outcome == "fell"
    assert run.result.sim_time_s < 20.0  # ended by the fall, not by the duration


def test_robot_moves_the_commanded_distance_and_sensors_advance(
    zenoh_endpoint: str, short_tmp: Path
) -> None:
    robot = RobotConfig()
    trace = short_tmp / "motors.trace"
    run = run_sim(
        WORLDS / "straight.toml",
        zenoh_endpoint,
        duration_s=6.0,
        drive=forward(0.1, until_s=4.0),
        robot=robot,
        slip={"mean": 0.0, "std": 0.0, "burst_prob_per_s": 0.0},
        motor_trace=trace,
    )
    poses = run.of("sim/pose")
    travelled = poses[-1].x_m - poses[0].x_m
    # what the motors were told, integrated over the trace (t, left, right per command)
    t, left_cmd, right_cmd = np.loadtxt(trace, ndmin=2).T
    commanded = float(np.sum(0.5 * (left_cmd[:-1] + right_cmd[:-1]) * np.diff(t)))
    assert commanded > 0.3  # about 4 s at 0.1 m/s
    assert travelled == pytest.approx(commanded, abs=0.01)  # the wheels lag 0.05 s
    assert abs(poses[-1].y_m) < 0.01
    ticks = run.of("encoders")
    per_count = robot.drive.metres_per_count
    left = sum(t.left_delta for t in ticks) * per_count
    right = sum(t.right_delta for t in ticks) * per_count
    assert left == pytest.approx(travelled, abs=0.01)
    assert right == pytest.approx(travelled, abs=0.01)
    imu = run.of("imu")
    assert len(imu) >= 0.9 * 6.0 * robot.rates.imu_hz
    disordered = [(a, b) for a, b in itertools.pairwise(imu) if b.stamp_s <= a.stamp_s]
    assert not disordered, (
        f"{len(disordered)} of {len(imu)} IMU stamps not increasing: {disordered[:5]}"
    )
    assert np.mean([s.accel_m_s2[2] for s in imu]) == pytest.approx(9.81, abs=0.05)
    scans = run.of("scan")
    assert len(scans) >= 0.9 * 6.0 * robot.laser.rate_hz
    scan = scans[-1]
    assert scan.ranges_m.size == 682
    left_beam = round((math.pi / 2 - scan.angle_min_rad) / scan.angle_increment_rad)
    right_beam = round((-math.pi / 2 - scan.angle_min_rad) / scan.angle_increment_rad)
    for beam in (left_beam, right_beam):  # a 0.30 m wide duct; a beam may drop out
        assert np.nanmedian(scan.ranges_m[beam - 3 : beam + 4]) == pytest.approx(0.15, abs=0.04)


def test_stalled_commands_stop_the_motors_within_the_deadman_time(zenoh_endpoint: str) -> None:
    limits = LimitsConfig(deadman_s=0.5)
    run = run_sim(
        WORLDS / "straight.toml",
        zenoh_endpoint,
        duration_s=5.0,
        drive=forward(0.08, until_s=2.0),
        robot=RobotConfig(limits=limits),
    )
    states = run.of("motors")
    moving = [s for s in states if s.left_m_s != 0.0]
    assert moving, "the robot never moved"
    stopped = [s for s in states if s.stamp_s > moving[-1].stamp_s]
    assert stopped and stopped[0].left_m_s == 0.0
    assert stopped[0].stopped_reason.startswith("deadman")
    # zero within the deadman time of the last command, give or take one control tick
    age = stopped[0].stamp_s - stopped[0].last_command_s
    assert 0.5 <= age <= 0.5 + 1.0 / limits.control_hz + 1e-9


def test_malformed_commands_are_logged_counted_and_ignored(zenoh_endpoint: str) -> None:
    bad = [
        b"not json",
        b'{"v_m_s": 0.1}',
        b'{"v_m_s": NaN, "w_rad_s": 0.0}',
        b'{"v_m_s": 0.1, "w_rad_s": 0.0, "boost": true}',
        b'{"v_m_s": 50, "w_rad_s": 0.0}',
    ]
    sent = []

    async def send_garbage(bus: Bus, t: float) -> None:
        if t >= 1.0 and not sent:
            for payload in bad:
                bus.session.put(bus.key(topics.CMD_VEL), payload)
            sent.append(t)

    run = run_sim(WORLDS / "straight.toml", zenoh_endpoint, duration_s=4.0, extra=send_garbage)
    assert run.result.counters["rejected_messages"] == len(bad)
    warnings = [e for e in run.of("events") if "malformed" in e.message]
    assert len(warnings) == len(bad)
    assert any("NaN" in w.message or "v_m_s" in w.message for w in warnings)
    poses = run.of("sim/pose")
    assert poses[-1].x_m == pytest.approx(0.0, abs=1e-9)  # nothing moved the robot
    assert all(s.left_m_s == 0.0 for s in run.of("motors"))
    assert VelocityCommand  # the valid form these payloads imitate


def test_the_daemon_keeps_running_through_device_faults(zenoh_endpoint: str) -> None:
    faults = {
        "laser": {"error_prob": 0.3, "drop_prob": 0.1},
        "imu": {"error_prob": 0.2, "late_prob": 0.2, "late_s": 0.005},
        "encoders": {"garbage_prob": 0.2, "stuck_prob": 0.05, "stuck_s": 0.2},
        "floor": {"error_prob": 0.2},
    }
    run = run_sim(
        WORLDS / "straight.toml",
        zenoh_endpoint,
        duration_s=10.0,
        drive=forward(0.05),
        faults=faults,
    )
    counters = run.result.counters
    assert run.result.outcome == "duration"
    assert counters["laser_errors"] > 10 and counters["imu_errors"] > 50
    assert counters["floor_errors"] > 50
    # the faulty sensors still published between their failures, the others in full
    assert 0.4 * 100 < len(run.of("scan")) < 0.8 * 100
    assert len(run.of("floor")) < 0.9 * 500
    assert len(run.of("ceiling")) >= 0.95 * 200
    assert any("simulated bus error" in e.message for e in run.of("events"))
    # and the robot drove on (stopping whenever the floor sensor missed 3 reads in a row)
    assert run.of("sim/pose")[-1].x_m > 0.25


def test_an_exception_in_any_task_stops_the_motors(short_tmp: Path) -> None:
    """A task that fails takes the daemon down, and the motors are left at zero."""
    trace = short_tmp / "motors.trace"
    robot = RobotConfig()
    sim = SimConfig(world=WORLDS / "straight.toml", time_scale=1.0, motor_trace=trace)
    endpoint = f"unixsock-stream/{short_tmp}/z.sock"

    def failing_progress(*_: object) -> None:
        raise RuntimeError("a task failed")

    async def main() -> None:
        async with open_bus(endpoint_config(endpoint), robot.robot_id) as operator:
            commands = operator.publisher(topics.CMD_VEL)

            async def keep_driving() -> None:
                while True:
                    commands.put(VelocityCommand(v_m_s=0.1, w_rad_s=0.0))
                    await asyncio.sleep(0.05)

            driver = asyncio.create_task(keep_driving())
            try:
                await run_daemon(
                    robot,
                    endpoint_config(endpoint, listen=False),
                    asyncio.Event(),
                    backend=SimBackend(robot, Simulation(load_world(sim.world), sim)),
                    progress=failing_progress,
                    progress_every_s=1.0,
                )
            finally:
                driver.cancel()

    with pytest.raises(ExceptionGroup) as caught:
        asyncio.run(main())
    assert caught.group_contains(RuntimeError, match="a task failed")
    _, left, right = np.loadtxt(trace, ndmin=2).T
    assert left.max() > 0.05  # it was driving
    assert (left[-1], right[-1]) == (0.0, 0.0)


def test_a_bumper_that_cannot_be_read_keeps_the_motors_stopped(zenoh_endpoint: str) -> None:
    run = run_sim(
        WORLDS / "straight.toml",
        zenoh_endpoint,
        duration_s=3.0,
        drive=forward(0.1),
        faults={"bumper": {"error_prob": 1.0}},
    )
    states = run.of("motors")
    assert states and all(s.left_m_s == 0.0 and s.right_m_s == 0.0 for s in states)
    reasons = {s.stopped_reason for s in states} - {"daemon stopping"}
    assert all(r.startswith("waiting for the bumper (a safety sensor)") for r in reasons), reasons
    assert any(r.endswith(": bumper: simulated bus error") for r in reasons), reasons
    assert run.of("sim/pose")[-1].x_m == pytest.approx(0.0, abs=1e-9)


def test_the_fused_pose_follows_the_robot(zenoh_endpoint: str) -> None:
    """Wheels (slipping 2 ± 2% on metal) and gyro, fused: the map pose tracks the truth."""

    def weave(_bus: Bus, t: float) -> VelocityCommand | None:
        if t >= 10.0:
            return None
        return VelocityCommand(v_m_s=0.1, w_rad_s=0.2 * math.cos(t), source="test")

    run = run_sim(
        WORLDS / "straight.toml", zenoh_endpoint, duration_s=12.0, drive=weave, slip=STEADY
    )
    truth, fused = run.of("sim/pose")[-1], run.of("pose")[-1]
    travelled = math.hypot(truth.x_m, truth.y_m)
    assert travelled > 0.8
    assert math.hypot(fused.x_m - truth.x_m, fused.y_m - truth.y_m) < 0.05 * travelled
    assert abs(fused.yaw_rad - truth.yaw_rad) < 0.05
    odom = run.of("odom")
    assert odom and odom[-1].frame == "odom" and len(fused.covariance) == 9
