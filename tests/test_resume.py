"""A daemon that dies carries on in the same map frame: the SLAM state saved beside the
map, refused when damaged, the robot relocalised before it moves, and the whole thing
end to end (``ductd sim`` SIGKILLed mid-mission, then ``ductd sim --resume``)."""

from __future__ import annotations

import asyncio
import csv
import json
import math
import os
import shutil
import signal
import struct
import subprocess
import sys
import time
import zipfile
from collections.abc import AsyncIterator, Iterable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from drivers.laser import LaserScan
from ductd.bus import topics
from ductd.cli import main as ductd
from ductd.config import RobotConfig
from ductd.fusion.estimator import PoseEstimator
from ductd.record import decode, iter_messages
from ductd.record.mcapio import is_finished, recording_files
from ductd.slam.grid import OCCUPIED, OccupancyGrid
from ductd.slam.mapio import PGM_OCCUPIED, PGM_UNKNOWN, read_pgm
from ductd.slam.pipeline import OdometryPrior, Slam, SlamConfig
from ductd.slam.posegraph import LOOP
from ductd.slam.replay import default_config
from ductd.slam.resume import (
    NothingToResume,
    RelocaliseConfig,
    ResumeError,
    find_run_to_resume,
    load_resume_point,
    relocalise,
)
from ductd.slam.se2 import compose
from ductd.slam.statefile import (
    CHUNK_KEYFRAMES,
    CHUNKS_DIR,
    POSE_NAME,
    STATE_NAME,
    RunFacts,
    SlamSnapshot,
    StateWriter,
    boot_identity,
    load_state,
)
from ductd.tasks.mapping import MappingSettings, MappingTask
from ductd.tasks.state import DaemonState

from .conftest import ROOT, WORLDS, write_zenoh_config
from .test_slam_worlds import ROOM, URG_ANGLES, corridor, points, scan

CONFIG: SlamConfig = replace(default_config("urg"), loop_every_keyframes=6)


# -- a mapped room ---------------------------------------------------------------------


def room_path() -> list[tuple[float, float, float]]:
    """Along the 10 m room and back, turning in place at each end: 68 keyframes (one
    chunk and some), loops closed on the way back."""
    out = [(x, 0.5, 0.0) for x in np.arange(-1.0, 7.0, 0.1)]
    out += [(7.0, 0.5, a) for a in np.arange(0.0, math.pi, 0.2)]
    out += [(x, 0.5, math.pi) for x in np.arange(7.0, -1.0, -0.1)]
    out += [(-1.0, 0.5, a) for a in np.arange(math.pi, 2.0 * math.pi, 0.2)]
    return out


@dataclass
class Mapped:
    slam: Slam
    live: OccupancyGrid  # stands for the mapping task's live map
    halfway: SlamSnapshot  # a snapshot with no chunk complete yet


def facts_of(slam: Slam, mode: str = "navigate", outcome: str | None = None) -> RunFacts:
    stamps, poses = slam.trajectory()
    cov = np.diag([1e-4, 2e-4, 3e-5])
    return RunFacts(float(stamps[-1]), poses[-1], cov, mode, outcome, keyframes=len(slam.keyframes))


@pytest.fixture(scope="module")
def mapped() -> Mapped:
    path = room_path()
    prior = OdometryPrior()
    prior.reset(0.0, np.array(path[0]), np.zeros((3, 3)))  # the room's frame is the map's
    slam = Slam(CONFIG, prior)
    rng = np.random.default_rng(0)
    halfway = None
    for i, pose in enumerate(path):
        prior.add_odometry(0.1 * i, pose)
        slam.process(0.1 * i, scan(ROOM, pose, noise_m=0.01, rng=rng), URG_ANGLES)
        if i == 60:
            halfway = SlamSnapshot(facts_of(slam), slam.export_state(), slam.build_map())
    assert halfway is not None and len(halfway.slam.keyframes) <= CHUNK_KEYFRAMES
    assert len(slam.keyframes) > CHUNK_KEYFRAMES
    assert any(e.kind == LOOP for e in slam.graph.edges)
    return Mapped(slam, slam.build_map(), halfway)


def write_run(folder: Path, mapped: Mapped, **facts: object) -> SlamSnapshot:
    snapshot = SlamSnapshot(
        replace(facts_of(mapped.slam), **facts),  # type: ignore[arg-type]
        mapped.slam.export_state(),
        mapped.live,
    )
    writer = StateWriter(folder)
    writer.write_state(snapshot)
    writer.write_pose(snapshot.facts)
    return snapshot


def same_grid(a: OccupancyGrid, b: OccupancyGrid) -> bool:
    (ka, ta), (kb, tb) = a.tile_arrays(), b.tile_arrays()
    return bool(np.array_equal(ka, kb) and np.array_equal(ta, tb))


# -- (a) the state file round trip -----------------------------------------------------


def test_the_state_file_gives_back_exactly_what_was_saved(tmp_path: Path, mapped: Mapped) -> None:
    saved = write_run(tmp_path, mapped)
    loaded = load_state(tmp_path, CONFIG.grid)
    assert same_grid(loaded.map_grid, saved.map_grid)
    assert same_grid(loaded.slam.local, saved.slam.local)
    a, b = saved.slam, loaded.slam
    assert len(b.keyframes) == len(a.keyframes) > CHUNK_KEYFRAMES
    for ka, kb in zip(a.keyframes, b.keyframes, strict=True):
        assert (kb.node, kb.stamp_s, kb.travel_m) == (ka.node, ka.stamp_s, ka.travel_m)
        assert kb.points_xy.dtype == np.float32 and np.array_equal(kb.points_xy, ka.points_xy)
        assert np.array_equal(kb.laser_pose, ka.laser_pose)
    assert np.array_equal(b.node_poses, a.node_poses)
    assert [(e.i, e.j, e.kind) for e in b.edges] == [(e.i, e.j, e.kind) for e in a.edges]
    assert all(
        np.array_equal(eb.measurement, ea.measurement)
        and np.array_equal(eb.information, ea.information)
        for ea, eb in zip(a.edges, b.edges, strict=True)
    )
    assert b.scan_stamps == a.scan_stamps and b.scan_keyframe == a.scan_keyframe
    assert np.array_equal(np.array(b.scan_relative), np.array(a.scan_relative))
    assert a.last_pose is not None and b.last_pose is not None
    assert b.travel_m == a.travel_m and np.array_equal(b.last_pose, a.last_pose)
    facts = loaded.facts
    assert np.array_equal(facts.pose, saved.facts.pose)
    assert np.array_equal(facts.covariance, saved.facts.covariance)
    assert (facts.mission_mode, facts.mission_outcome) == ("navigate", None)
    assert facts.boot_id == boot_identity()[0]
    # one chunk file holds the first 64 keyframes; the state file only the rest
    assert sorted(p.name for p in (tmp_path / CHUNKS_DIR).iterdir()) == ["kf-00000.npz"]
    with np.load(tmp_path / STATE_NAME) as npz:
        assert npz["tail_counts"].shape == (len(a.keyframes) - CHUNK_KEYFRAMES,)
    # a Slam restored from it has the same trajectory and builds the same map
    restored = Slam(CONFIG, OdometryPrior())
    restored.restore_state(loaded.slam)
    for x, y in zip(restored.trajectory(), mapped.slam.trajectory(), strict=True):
        assert np.array_equal(x, y)
    assert same_grid(restored.build_map(), mapped.slam.build_map())


def test_each_chunk_is_written_once(tmp_path: Path, mapped: Mapped) -> None:
    writer = StateWriter(tmp_path)
    writer.write_state(mapped.halfway)
    assert writer.chunks_written == 0 and not (tmp_path / CHUNKS_DIR).exists()
    halfway_bytes = writer.last_state_bytes
    final = SlamSnapshot(facts_of(mapped.slam), mapped.slam.export_state(), mapped.live)
    writer.write_state(final)
    chunk = tmp_path / CHUNKS_DIR / "kf-00000.npz"
    stamp = chunk.stat().st_mtime_ns
    writer.write_state(final)
    assert writer.chunks_written == 1 and chunk.stat().st_mtime_ns == stamp
    # what each snapshot writes stays about as small as the graph and the map
    assert writer.last_state_bytes < 3 * halfway_bytes
    # a writer carrying on a loaded state knows its chunks too
    loaded = load_state(tmp_path, CONFIG.grid)
    carrying_on = StateWriter(tmp_path, loaded.chunk_digests)
    carrying_on.write_state(final)
    assert carrying_on.chunks_written == 0
    assert len(load_state(tmp_path, CONFIG.grid).slam.keyframes) == len(mapped.slam.keyframes)


@pytest.mark.parametrize("after_s", [0.05, 0.5])
def test_a_kill_while_writing_leaves_a_state_that_loads(tmp_path: Path, after_s: float) -> None:
    # tests/slam_snapshot_child.py: a 60 m x 60 m map, a snapshot due every half second,
    # so the writer thread is always busy; killed once a first state file is there
    child = subprocess.Popen(
        [sys.executable, "-m", "tests.slam_snapshot_child", str(tmp_path)],
        cwd=ROOT,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
    )
    try:
        deadline = time.monotonic() + 30.0
        while not (tmp_path / STATE_NAME).exists() and time.monotonic() < deadline:
            assert child.poll() is None, child.stderr.read() if child.stderr else ""
            time.sleep(0.01)
        time.sleep(after_s)
        os.kill(child.pid, signal.SIGKILL)
        assert child.wait(10) == -signal.SIGKILL
    finally:
        if child.poll() is None:
            child.kill()
            child.wait()
    loaded = load_state(tmp_path, default_config("urg").grid)
    assert loaded.map_grid.tile_count > 300 and len(loaded.slam.keyframes) >= 1


# -- (b) bad files are refused, naming the file and the fault ------------------------


def rewrite_state(folder: Path, change: dict[str, Any]) -> None:
    """``slam-state.npz`` with some members replaced (``header`` as a dict)."""
    path = folder / STATE_NAME
    with np.load(path) as npz:
        members = {name: npz[name] for name in npz.files}
    header = json.loads(members["header"].tobytes())
    header.update(change.pop("header", {}))
    members["header"] = np.frombuffer(json.dumps(header).encode(), dtype=np.uint8)
    members.update(change)
    with path.open("wb") as f:
        np.savez(f, **members)


def truncate(path: Path) -> None:
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])


def flip_a_byte(path: Path) -> None:
    """Flip one byte in the middle of the largest member's stored data (a byte in a zip
    header field nobody reads would go unnoticed, and prove nothing)."""
    data = bytearray(path.read_bytes())
    with zipfile.ZipFile(path) as archive:
        member = max(archive.infolist(), key=lambda info: info.compress_size)
    offset = member.header_offset
    name_len, extra_len = struct.unpack("<HH", bytes(data[offset + 26 : offset + 30]))
    start = offset + 30 + name_len + extra_len
    data[start + member.compress_size // 2] ^= 0xFF
    path.write_bytes(bytes(data))


def nan_pose(folder: Path) -> None:
    with np.load(folder / STATE_NAME) as npz:
        poses = npz["node_poses"].copy()
    poses[3, 1] = np.nan
    rewrite_state(folder, {"node_poses": poses})


def nan_pose_file(folder: Path) -> None:
    pose = json.loads((folder / POSE_NAME).read_text())
    pose["pose"][1] = math.nan
    (folder / POSE_NAME).write_text(json.dumps(pose))  # NaN, as Python's json writes it


BAD = {
    "truncated": (lambda d: truncate(d / STATE_NAME), STATE_NAME, "corrupt or truncated"),
    "corrupt": (lambda d: flip_a_byte(d / STATE_NAME), STATE_NAME, "corrupt or truncated"),
    "version": (
        lambda d: rewrite_state(d, {"header": {"version": 2}}),
        STATE_NAME,
        "format version 2, this daemon reads version 1",
    ),
    "nan": (nan_pose, STATE_NAME, "array 'node_poses' holds NaN or infinite values"),
    "shape": (
        lambda d: rewrite_state(d, {"kf_laser": np.zeros((3, 3))}),
        STATE_NAME,
        "array 'kf_laser' has shape (3, 3), expected",
    ),
    "resolution": (
        lambda d: rewrite_state(d, {"header": {"resolution_m": 0.04}}),
        STATE_NAME,
        "written with 0.04 m cells",
    ),
    "missing": (lambda d: (d / STATE_NAME).unlink(), STATE_NAME, "missing"),
    "chunk gone": (
        lambda d: (d / CHUNKS_DIR / "kf-00000.npz").unlink(),
        "kf-00000.npz",
        "missing",
    ),
    "chunk changed": (
        lambda d: flip_a_byte(d / CHUNKS_DIR / "kf-00000.npz"),
        "kf-00000.npz",
        "SHA-256 is not the one",
    ),
    "pose file": (nan_pose_file, POSE_NAME, "the pose or its covariance holds NaN"),
    "pose file garbage": (
        lambda d: (d / POSE_NAME).write_bytes(b"\x00\x01{"),
        POSE_NAME,
        "not JSON",
    ),
}


@pytest.mark.parametrize("fault", list(BAD))
def test_a_bad_state_file_is_refused_with_the_file_and_the_fault(
    tmp_path: Path, mapped: Mapped, fault: str
) -> None:
    damage, name, why = BAD[fault]
    write_run(tmp_path, mapped)
    load_resume_point(tmp_path, CONFIG.grid)  # fine before the damage
    damage(tmp_path)
    with pytest.raises(ResumeError) as refused:
        load_resume_point(tmp_path, CONFIG.grid)
    message = str(refused.value)
    assert name in message and why in message, message
    assert not isinstance(refused.value, NothingToResume)


def test_a_run_that_ended_is_not_resumed(tmp_path: Path, mapped: Mapped) -> None:
    write_run(tmp_path / "a", mapped, mission_outcome="complete")
    with pytest.raises(NothingToResume, match=r"the mission had ended \(complete\)"):
        load_resume_point(tmp_path / "a", CONFIG.grid)
    write_run(tmp_path / "b", mapped)
    (tmp_path / "b" / "run-end.json").write_text('{"outcome": "stopped"}\n')
    with pytest.raises(NothingToResume, match=r"run-end\.json"):
        load_resume_point(tmp_path / "b", CONFIG.grid)


def test_the_daemon_refuses_to_start_on_a_bad_snapshot(
    tmp_path: Path, mapped: Mapped, capsys: pytest.CaptureFixture[str]
) -> None:
    write_run(tmp_path, mapped)
    truncate(tmp_path / STATE_NAME)
    sim = ["sim", "--world", str(WORLDS / "l_bend.toml"), "--resume", str(tmp_path)]
    assert ductd(sim) == 2
    assert ductd(["run", "--resume", str(tmp_path)]) == 2
    errors = capsys.readouterr().err.strip().splitlines()
    assert len(errors) == 2
    for line in errors:
        assert line.startswith("ductd: error: cannot resume: ")
        assert f"{tmp_path / STATE_NAME}: corrupt or truncated" in line
    # nothing was started over the run: its files are as the damage left them
    assert not (tmp_path / "recording").exists() and not (tmp_path / "map.pgm").exists()


# -- which run a restart resumes ----------------------------------------------------------


def test_a_restart_resumes_the_newest_unfinished_run_of_this_boot(
    tmp_path: Path, mapped: Mapped
) -> None:
    write_run(tmp_path / "run-1", mapped)
    write_run(tmp_path / "run-2", mapped)  # written later in this boot
    write_run(tmp_path / "run-3", mapped)
    (tmp_path / "run-3" / "run-end.json").write_text("{}\n")  # stopped cleanly
    write_run(tmp_path / "run-4", mapped)
    pose = json.loads((tmp_path / "run-4" / POSE_NAME).read_text())
    (tmp_path / "run-4" / POSE_NAME).write_text(json.dumps({**pose, "boot_id": "another"}))
    rewrite_state(tmp_path / "run-4", {"header": {"boot_id": "another"}})
    (tmp_path / "empty").mkdir()
    chosen, notes = find_run_to_resume(tmp_path)
    assert chosen == tmp_path / "run-2"
    assert notes == [f"{tmp_path / 'run-4'}: written before this boot, not resumed"]
    # a newer run too damaged to say when it was written: judged by its file time, then
    # refused when loaded (not passed over for an older one)
    write_run(tmp_path / "run-5", mapped)
    (tmp_path / "run-5" / POSE_NAME).unlink()
    (tmp_path / "run-5" / STATE_NAME).write_bytes(b"PK\x03\x04 not a zip")
    chosen, _ = find_run_to_resume(tmp_path)
    assert chosen == tmp_path / "run-5"
    with pytest.raises(ResumeError, match="corrupt or truncated"):
        load_resume_point(chosen, CONFIG.grid)


# -- relocalisation -----------------------------------------------------------------------


@pytest.mark.parametrize(
    ("saved", "fresh"),
    [
        ((2.0, 0.5, 0.0), False),  # a state file's pose: 0.46 m and 17 degrees away
        ((2.2, 0.2, 0.2), True),  # the pose file's: 0.11 m and 6 degrees
    ],
)
def test_relocalisation_finds_the_robot_where_it_moved_to(
    mapped: Mapped, saved: tuple[float, float, float], fresh: bool
) -> None:
    truth = np.array([2.3, 0.15, 0.3])
    ranges = scan(ROOM, truth, noise_m=0.01, rng=np.random.default_rng(5))
    # the room pins every direction: found from either, in the window each is searched in
    found = relocalise(mapped.live, points(ranges), np.array(saved), CONFIG, along_free_ok=fresh)
    assert found.ok and found.pinned == 3, found.reason
    # the map was made by SLAM from noisy scans, so its own drift comes along (2-4 cm, and
    # about 1 degree: 1.06 with the loop windows bounded by the drift since the candidate)
    assert math.hypot(*(found.pose[:2] - truth[:2])) < 0.05
    assert abs(found.pose[2] - truth[2]) < math.radians(1.25)
    assert np.all(np.linalg.eigvalsh(found.covariance) > 0.0)


def corridor_map() -> OccupancyGrid:
    walls = corridor()
    grid = OccupancyGrid(CONFIG.grid)
    for x in np.arange(0.0, 4.0, 0.25):
        pts = points(scan(walls, (x, 0.013, 0.0)))
        grid.insert_scan((x, 0.013), pts + np.array([x, 0.013]), np.ones(len(pts), bool), 4.0)
    return grid


def test_along_a_featureless_duct_only_a_fresh_pose_stands_in(mapped: Mapped) -> None:
    grid = corridor_map()
    truth = np.array([1.7, 0.05, 0.1])
    saved = np.array([1.6, 0.0, 0.0])
    pts = points(scan(corridor(), truth, noise_m=0.01, rng=np.random.default_rng(1)))
    stale = relocalise(grid, pts, saved, CONFIG, along_free_ok=False)
    assert not stale.ok and "leaves the position along the duct open" in stale.reason
    assert np.array_equal(stale.pose, saved)
    fresh = relocalise(grid, pts, saved, CONFIG, along_free_ok=True)
    assert fresh.ok and fresh.pinned == 2, fresh.reason
    assert fresh.pose[0] == pytest.approx(saved[0], abs=1e-3)  # along: the saved pose's
    assert fresh.pose[1] == pytest.approx(truth[1], abs=0.02)  # across and heading: the scan
    assert fresh.pose[2] == pytest.approx(truth[2], abs=math.radians(1.0))
    assert math.sqrt(fresh.covariance[0, 0]) >= RelocaliseConfig().free_sd_m
    # and a scan of somewhere else does not fit at all
    elsewhere = points(scan(ROOM, (2.0, 0.5, 0.0)))
    wrong = relocalise(grid, elsewhere, saved, CONFIG, along_free_ok=True)
    assert not wrong.ok and "fits the map poorly" in wrong.reason


# -- the mapping task holds the robot until it is relocalised -----------------------


class _NoBus:
    def put(self, message: object) -> None:
        del message


LASER = RobotConfig().laser
LASER_POSE = np.array([LASER.x_m, LASER.y_m, LASER.yaw_rad])


def room_scans(pose: Iterable[float], count: int, first_s: float = 0.0) -> list[LaserScan]:
    laser = compose(np.asarray(pose, dtype=np.float64), LASER_POSE)
    rng = np.random.default_rng(3)
    increment = float(URG_ANGLES[1] - URG_ANGLES[0])
    return [
        LaserScan(
            first_s + 0.5 * k,
            float(URG_ANGLES[0]),
            increment,
            0.02,
            5.6,
            scan(ROOM, laser, noise_m=0.01, rng=rng).astype(np.float32),
        )
        for k in range(count)
    ]


def mapping_task(folder: Path, **kwargs: object) -> MappingTask:
    robot = RobotConfig()
    return MappingTask(
        PoseEstimator(robot.fusion, robot.drive),
        None,  # type: ignore[arg-type]  # fed by run_over
        _NoBus(),  # type: ignore[arg-type]
        robot.laser,
        DaemonState(mode="navigate"),
        map_dir=folder,
        settings=MappingSettings(publish_period_s=1e9, snapshot_period_s=1.0, pose_period_s=0.5),
        **kwargs,  # type: ignore[arg-type]
    )


def run_over(task: MappingTask, scans: list[LaserScan]) -> None:
    async def feed() -> AsyncIterator[LaserScan]:
        for item in scans:
            yield item

    task.scans = feed()  # type: ignore[assignment]
    asyncio.run(task.run())


def test_a_resumed_mapping_task_holds_the_motors_until_relocalised(tmp_path: Path) -> None:
    first = mapping_task(tmp_path)
    assert first.motion_hold() is None
    run_over(first, room_scans((0.0, 0.0, 0.0), 6))
    cells = first.keeper.grid.tile_arrays()
    point = load_resume_point(tmp_path, CONFIG.grid)
    assert point.fresh and point.centre_from == POSE_NAME
    # the robot moved 0.22 m and turned 16 degrees before it stopped (the half second
    # since the pose file, and its stop)
    moved = np.array([0.2, 0.1, 0.28])
    task = mapping_task(tmp_path, resume=point)
    assert task.motion_hold() == "relocalising after a restart"
    assert np.allclose(task.estimator.ekf.map_pose, point.centre)
    assert np.array_equal(task.keeper.grid.tile_arrays()[1], cells[1])
    restored = len(task.slam.keyframes)
    run_over(task, room_scans(moved, 4, first_s=10.0))
    assert task.motion_hold() is None and task.relocalisation_attempts == 1
    assert task.relocalisation is not None and task.relocalisation.ok
    assert np.allclose(task.relocalisation.pose, moved, atol=0.03)
    assert len(task.slam.keyframes) == restored + 1  # mapping went on from there
    assert np.allclose(load_state(tmp_path, CONFIG.grid).facts.pose, moved, atol=0.03)
    # and a second restart carries on from what the first left
    again = mapping_task(tmp_path, resume=load_resume_point(tmp_path, CONFIG.grid))
    assert len(again.slam.keyframes) == restored + 1
    run_over(again, room_scans(moved, 2, first_s=20.0))
    assert again.motion_hold() is None
    assert again.relocalisation is not None
    assert np.allclose(again.relocalisation.pose, moved, atol=0.03)


def test_a_failed_relocalisation_keeps_the_motors_stopped(tmp_path: Path) -> None:
    first = mapping_task(tmp_path)
    run_over(first, room_scans((0.0, 0.0, 0.0), 6))
    saved = {p.name: p.read_bytes() for p in tmp_path.iterdir() if p.is_file()}
    task = mapping_task(tmp_path, resume=load_resume_point(tmp_path, CONFIG.grid))
    # the daemon came back somewhere else: a featureless duct
    increment = float(URG_ANGLES[1] - URG_ANGLES[0])
    ranges = scan(corridor(), (0, 0, 0)).astype(np.float32)
    elsewhere = [
        LaserScan(t, float(URG_ANGLES[0]), increment, 0.02, 5.6, ranges)
        for t in np.arange(10.0, 15.0, 0.5)
    ]
    run_over(task, elsewhere)
    hold = task.motion_hold()
    assert hold is not None and hold.startswith("relocalisation after a restart failed")
    assert task.relocalisation_attempts == RelocaliseConfig().attempts
    assert task.state.alarm == "faulted"
    assert task.state.counters["slam_scans"] == 0  # nothing mapped at a pose not known
    # the run's files are as they were: a later attempt can still resume it
    assert {p.name: p.read_bytes() for p in tmp_path.iterdir() if p.is_file()} == saved


# -- (c) end to end: SIGKILL mid-mission, then ductd sim --resume ----------------------

#: The first run is killed this far into the mission (simulated s): in the first duct of
#: the L bend, driving towards the bend, about 2.7 m from the start.
KILL_AT_S = 45.0
#: The resumed run's length (simulated s).
RESUMED_S = 40.0


def sim_command(zenoh_cfg: Path, *args: str) -> list[str]:
    return [
        sys.executable, "-m", "ductd.cli", "sim", "--world", str(WORLDS / "l_bend.toml"),
        "--zenoh", str(zenoh_cfg), "--quiet", *args,
    ]  # fmt: skip


def kill_mid_mission(command: list[str], run_dir: Path, at_s: float) -> dict[str, object]:
    """Run ``ductd sim`` until its simulated robot is ``at_s`` into the mission, SIGKILL
    it; the simulation's last state."""
    log = (run_dir.parent / "first.log").open("w")
    child = subprocess.Popen(command, stdout=log, stderr=subprocess.STDOUT)
    deadline = time.monotonic() + 45.0
    try:
        while time.monotonic() < deadline:
            time.sleep(0.02)
            try:
                state = json.loads((run_dir / "sim-state.json").read_text())
            except (FileNotFoundError, json.JSONDecodeError):
                continue
            if state["t_s"] >= at_s:
                os.kill(child.pid, signal.SIGKILL)
                assert child.wait(10) == -signal.SIGKILL
                # what the killed process left behind is what the restart gets
                return dict(json.loads((run_dir / "sim-state.json").read_text()))
        pytest.fail(
            f"the mission never got {at_s} s in: {(run_dir.parent / 'first.log').read_text()}"
        )
    finally:
        if child.poll() is None:
            child.kill()
            child.wait()
        log.close()


def known_cells(pgm: Path, value: int | None = None) -> set[tuple[int, int]]:
    """Map-frame cell indices of the free and occupied cells (or those of ``value``) of a
    map.pgm + map.yaml."""
    image = read_pgm(pgm)[::-1]  # row 0 = lowest y
    lines = pgm.with_suffix(".yaml").read_text().splitlines()
    origin = next(line for line in lines if line.startswith("origin:"))
    ox, oy = (float(v) for v in origin.split("[")[1].split(",")[:2])
    iy, ix = np.nonzero(image != PGM_UNKNOWN if value is None else image == value)
    x0, y0 = round(ox / 0.05), round(oy / 0.05)
    return set(zip((ix + x0).tolist(), (iy + y0).tolist(), strict=True))


def grid_cells(grid: OccupancyGrid, value: int) -> set[tuple[int, int]]:
    window = grid.full_window()
    iy, ix = np.nonzero(grid.trinary(window) == value)
    return set(zip((ix + window.ix0).tolist(), (iy + window.iy0).tolist(), strict=True))


def map_message_cells(message: topics.OccupancyMap) -> set[tuple[int, int]]:
    iy, ix = np.nonzero(message.cells != -1)
    x0 = round(message.origin_x_m / message.resolution_m)
    y0 = round(message.origin_y_m / message.resolution_m)
    return set(zip((ix + x0).tolist(), (iy + y0).tolist(), strict=True))


@pytest.mark.slow
def test_a_killed_mission_resumes_in_its_map_frame(short_tmp: Path, zenoh_endpoint: str) -> None:
    zenoh_cfg = write_zenoh_config(short_tmp / "daemon.json5", zenoh_endpoint, listen=True)
    run_dir = short_tmp / "run"
    killed = kill_mid_mission(sim_command(zenoh_cfg, "--out", str(run_dir)), run_dir, KILL_AT_S)
    truth_at_kill = np.array(killed["pose_in_map"], dtype=np.float64)
    assert truth_at_kill[0] > 2.0  # well into the first duct
    mapped_before = known_cells(run_dir / "map.pgm")
    keyframes_before = len(load_state(run_dir, CONFIG.grid).slam.keyframes)
    shutil.copytree(run_dir, short_tmp / "killed")

    resumed = subprocess.run(
        sim_command(zenoh_cfg, "--resume", str(run_dir), "--timeout", str(RESUMED_S)),
        capture_output=True,
        text=True,
        timeout=60,
    )
    out = resumed.stdout + resumed.stderr
    assert resumed.returncode == 1, out  # a timeout (the mission is not complete)
    assert "resume: relocalised at" in out and "carrying on" in out, out

    # the first map it published already held the old part of the map
    (second,) = [p for p in recording_files(run_dir / "recording") if p.name == "run-0002.mcap"]
    first_map = next(
        decode(m)[1] for m in iter_messages(second, keys=[f"duct/{RobotConfig().robot_id}/map"])
    )
    first_cells = map_message_cells(first_map)
    recovered = len(mapped_before & first_cells) / len(mapped_before)
    assert recovered >= 0.98, recovered
    # the robot started where it had been killed, in the original map frame, and was
    # relocalised within a few centimetres of the truth before it moved
    with (run_dir / "trajectory.csv").open() as f:
        rows = np.array([[float(v) for v in row.values()] for row in csv.DictReader(f)])
    assert np.allclose(rows[0, 4:7], truth_at_kill, atol=1e-4)  # (4 decimals in the file)
    moving = np.flatnonzero(np.hypot(*(rows[:, 4:6] - truth_at_kill[:2]).T) > 0.01)
    before_moving = rows[1 : moving[0]]
    assert before_moving.shape[0] >= 1
    error_m = np.hypot(*(before_moving[:, 1:3] - before_moving[:, 4:6]).T)
    assert error_m.max() <= 0.10, error_m
    # it carried on (on into the bend or back over the floor it had driven: the explorer
    # decides), never far from the truth, mapping as it went, no collision
    report = json.loads((run_dir / "report.json").read_text())
    assert report["path_length_m"] > 0.5 and report["collisions"] == 0 and report["falls"] == 0
    assert np.hypot(*(rows[:, 1:3] - rows[:, 4:6]).T).max() <= 0.10
    assert len(load_state(run_dir, CONFIG.grid).slam.keyframes) > keyframes_before + 2
    # the final map (from the keyframes, re-observed where the robot drove again) has the
    # killed run's walls where they were: the map frame is the start's
    killed_slam = Slam(default_config("urg"), OdometryPrior())
    killed_slam.restore_state(load_state(short_tmp / "killed", CONFIG.grid).slam)
    walls_before = grid_cells(killed_slam.build_map(), OCCUPIED)
    walls_after = known_cells(run_dir / "map.pgm", PGM_OCCUPIED)
    near = {(x + dx, y + dy) for x, y in walls_after for dx in (-1, 0, 1) for dy in (-1, 0, 1)}
    walls_kept = len(walls_before & near) / len(walls_before)
    assert walls_kept >= 0.95, walls_kept
    assert {(ix, 0) for ix in range(0, 20)} <= known_cells(run_dir / "map.pgm")  # first metre
    # and the killed recording was recovered into a complete file
    files = recording_files(run_dir / "recording")
    assert [p.name for p in files] == ["run-0001.mcap", "run-0002.mcap"]
    assert all(is_finished(p) for p in files)
    print(
        f"\nresume: pose error before moving {1000 * error_m.max():.0f} mm, "
        f"{recovered:.1%} of {len(mapped_before)} mapped cells in the first map, "
        f"{report['path_length_m']:.2f} m driven after the restart, {walls_kept:.1%} of the "
        "walls kept in the final map"
    )


# -- sim-state.json rewritten in place ---------------------------------------------------


def test_sim_state_file_is_one_padded_record_rewritten_in_place(tmp_path: Path) -> None:
    from ductd.mission.simresume import (
        PAGE_BYTES,
        RECORD_BYTES,
        SIM_STATE_FORMAT,
        SIM_STATE_VERSION,
        StateFile,
        read_sim_state,
    )

    path = tmp_path / "sim-state.json"

    def state(t_s: float, x: float, name: str = "w") -> dict[str, Any]:
        return {
            "format": SIM_STATE_FORMAT,
            "version": SIM_STATE_VERSION,
            "world": name,
            "t_s": t_s,
            "pose_in_map": [x, -x / 3, 0.1],
            "pose_in_world": [1.0, 2.0, 3.0],
            "fallen": False,
        }

    writer = StateFile(path)
    try:
        long_state = state(1234.56789, -1.2345678901234567)
        writer.write(json.dumps(long_state).encode())
        inode = path.stat().st_ino
        assert json.loads(path.read_text()) == long_state
        short_state = state(0.2, 1.0)  # shorter: no stale bytes of the longer one remain
        writer.write(json.dumps(short_state).encode())
        assert json.loads(path.read_text()) == short_state
        assert path.stat().st_size == RECORD_BYTES and path.stat().st_ino == inode  # in place
        assert read_sim_state(tmp_path, "w") == (1.0, -1 / 3, 0.1)
        assert not [p for p in tmp_path.iterdir() if p != path]  # no temporary file left
        # a state that outgrows the record is written atomically again, larger
        big = state(3.0, 2.0, name="w" * (RECORD_BYTES + 10))
        writer.write(json.dumps(big).encode())
        assert json.loads(path.read_text()) == big and path.stat().st_ino != inode
        assert RECORD_BYTES < path.stat().st_size <= PAGE_BYTES
        writer.write(json.dumps(short_state).encode())
        assert json.loads(path.read_text()) == short_state
        huge = state(4.0, 3.0, name="w" * (2 * PAGE_BYTES))  # beyond a page: always atomic
        writer.write(json.dumps(huge).encode())
        writer.write(json.dumps(huge).encode())
        assert json.loads(path.read_text()) == huge
    finally:
        writer.close()
    writer.close()  # (twice is harmless)
