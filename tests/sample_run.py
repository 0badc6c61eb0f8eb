"""A plausible run directory for the report and video tests, built from the T-junction world.

The map is the world's duct interior rasterised at 0.05 m (free inside, occupied on the
cells bordering it, unknown elsewhere) in the map frame (the start pose); the true path
drives east to the junction, up the dead-end branch and back, to the end of the main
duct and home, at 0.1 m/s with turns in place; the estimate drifts from it by 1% of the
distance travelled. Video: the camera twin's synthetic view along the path at 2 fps,
written by the real simulation writer (``SimSegmentWriter``) into ``video/``.
"""

from __future__ import annotations

import itertools
import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import numpy.typing as npt
from PIL import Image

from drivers.camera import CameraFrame
from drivers.camera.sim import duct_view
from drivers.sim.geometry import WorldGeometry
from drivers.sim.world import load_world
from ductd.slam.mapio import PGM_FREE, PGM_OCCUPIED, PGM_UNKNOWN, pgm_bytes, yaml_text
from ductd.video.index import Trajectory, trajectory_text
from ductd.video.writer import SimSegmentWriter

WORLD = Path(__file__).resolve().parent.parent / "configs" / "worlds" / "t_junction.toml"
FloatArray = npt.NDArray[np.float64]

RESOLUTION_M = 0.05
SPEED_M_S = 0.1
TURN_RAD_S = 0.8
RATE_HZ = 10.0
#: The route in the map frame (the world's start is (0.3, 0) facing east).
WAYPOINTS = [(0.0, 0.0), (2.7, 0.0), (2.7, 1.6), (2.7, 0.0), (5.4, 0.0), (0.0, 0.0)]


@dataclass
class SampleRun:
    folder: Path
    trajectory: Trajectory
    hazards: list[dict[str, object]]
    topology: dict[str, object]
    frame_times_s: list[float] = field(default_factory=list)
    segment_s: float = 30.0


def route(rate_hz: float = RATE_HZ) -> tuple[FloatArray, FloatArray]:
    """(t_s, poses (N, 3)) along ``WAYPOINTS``: straight legs, turns in place between."""
    keys_t = [0.0]
    keys_pose = [np.array([*WAYPOINTS[0], 0.0])]
    yaw = 0.0
    for (x0, y0), (x1, y1) in itertools.pairwise(WAYPOINTS):
        heading = math.atan2(y1 - y0, x1 - x0)
        turn = math.remainder(heading - yaw, 2 * math.pi)
        keys_t.append(keys_t[-1] + abs(turn) / TURN_RAD_S)
        yaw += turn
        keys_pose.append(np.array([x0, y0, yaw]))
        keys_t.append(keys_t[-1] + math.hypot(x1 - x0, y1 - y0) / SPEED_M_S)
        keys_pose.append(np.array([x1, y1, yaw]))
    kt = np.array(keys_t)
    kp = np.array(keys_pose)
    t = np.arange(0.0, kt[-1], 1.0 / rate_hz)
    poses = np.column_stack([np.interp(t, kt, kp[:, k]) for k in range(3)])
    poses[:, 2] = (poses[:, 2] + np.pi) % (2 * np.pi) - np.pi
    return t, poses


def occupancy_image(
    geometry: WorldGeometry, shift_xy: tuple[float, float]
) -> tuple[npt.NDArray[np.uint8], tuple[float, float]]:
    """PGM grey levels (top row = highest y) and the map-frame origin of the lower left."""
    xmin, ymin, xmax, ymax = geometry.bounds
    margin = 0.3
    x0 = math.floor((xmin - margin - shift_xy[0]) / RESOLUTION_M) * RESOLUTION_M
    y0 = math.floor((ymin - margin - shift_xy[1]) / RESOLUTION_M) * RESOLUTION_M
    width = math.ceil((xmax + margin - shift_xy[0] - x0) / RESOLUTION_M)
    height = math.ceil((ymax + margin - shift_xy[1] - y0) / RESOLUTION_M)
    cx = x0 + (np.arange(width) + 0.5) * RESOLUTION_M + shift_xy[0]
    cy = y0 + (np.arange(height) + 0.5) * RESOLUTION_M + shift_xy[1]
    gx, gy = np.meshgrid(cx, cy)  # row 0 = lowest y
    inside = geometry.in_interior(gx.ravel(), gy.ravel()).reshape(gx.shape)
    padded = np.pad(inside, 1)
    near = np.zeros_like(inside)
    for dy in (-1, 0, 1):
        for dx in (-1, 0, 1):
            near |= padded[1 + dy : 1 + dy + height, 1 + dx : 1 + dx + width]
    image = np.full(inside.shape, PGM_UNKNOWN, dtype=np.uint8)
    image[near & ~inside] = PGM_OCCUPIED
    image[inside] = PGM_FREE
    return np.ascontiguousarray(image[::-1]), (x0, y0)


def write_sample_run(
    folder: Path,
    *,
    video: bool = True,
    hazards: bool = True,
    topology: bool = True,
    summary: bool = True,
    profile: bool = True,
    segment_s: float = 30.0,
) -> SampleRun:
    """Write a run directory into ``folder`` (created); optional parts can be left out."""
    folder.mkdir(parents=True, exist_ok=True)
    world = load_world(WORLD)
    geometry = WorldGeometry(world)
    shift = (world.start.x, world.start.y)
    image, origin = occupancy_image(geometry, shift)
    (folder / "map.pgm").write_bytes(pgm_bytes(image))
    (folder / "map.yaml").write_text(yaml_text("map.pgm", RESOLUTION_M, origin))
    Image.fromarray(image).save(folder / "map.png")

    t, truth = route()
    travelled = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(truth[:, :2], axis=0).T))])
    drift = 0.01 * travelled
    estimate = truth.copy()
    estimate[:, 0] += drift * 0.6
    estimate[:, 1] -= drift * 0.8
    estimate[:, 2] = np.angle(np.exp(1j * (truth[:, 2] + 0.002 * travelled)))
    traj = Trajectory(t, estimate, truth)
    (folder / "trajectory.csv").write_text(trajectory_text(traj))

    def when(x: float, y: float) -> float:
        return float(t[np.argmin(np.hypot(truth[:, 0] - x, truth[:, 1] - y))])

    hazard_list: list[dict[str, object]] = [
        {"kind": "bump", "x_m": 1.5, "y_m": 0.0, "t_s": when(1.5, 0.0), "detail": "8 mm seam"},
        {"kind": "dead_end", "x_m": 2.7, "y_m": 1.75, "t_s": when(2.7, 1.6), "detail": "branch"},
        {"kind": "stuck", "x_m": 4.0, "y_m": 0.05, "t_s": when(4.0, 0.0), "detail": "wheel slip"},
        {"kind": "wall", "x_m": 5.6, "y_m": 0.0, "t_s": when(5.4, 0.0), "detail": "end of duct"},
    ]
    if hazards:
        (folder / "hazards.json").write_text(json.dumps(hazard_list, indent=1))
    topo: dict[str, object] = {
        "nodes": [
            {"id": 0, "kind": "start", "x_m": 0.0, "y_m": 0.0},
            {"id": 1, "kind": "junction", "x_m": 2.7, "y_m": 0.0, "degree": 3},
            {"id": 2, "kind": "dead_end", "x_m": 2.7, "y_m": 1.85},
            {"id": 3, "kind": "dead_end", "x_m": 5.65, "y_m": 0.0},
        ],
        "edges": [
            {"a": 0, "b": 1, "length_m": 2.7, "width_m": 0.30, "explored": True},
            {"a": 1, "b": 2, "length_m": 1.85, "width_m": 0.29},
            {"a": 1, "b": 3, "length_m": 2.95, "width_m": 0.31},
        ],
        "explorer": "map_edge",
    }
    if topology:
        (folder / "topology.json").write_text(json.dumps(topo, indent=1))
    if summary:
        report: dict[str, object] = {
            "world": "t_junction",
            "explorer": "map_edge",
            "outcome": "returned",
            "sim_time_s": float(t[-1]),
            "wall_time_s": 21.5,
            "path_length_m": traj.path_length_m(),
            "explored_fraction": 0.97,
            "return_error_m": 0.08,
            "falls": 0,
            "collisions": 0,
            "goals": 5,
            "dead_ends": 2,
            "branches": 3,
            "holes_found": 0,
            "bars_found": 0,
        }
        if profile:
            report["profile"] = {
                "tasks": [
                    {"task": "mapping", "cpu_s": 12.5, "cpu_percent": 31.0, "wakeups": 1400},
                    {"task": "fusion", "cpu_s": 3.1, "cpu_percent": 7.7, "wakeups": 7000},
                ],
                "topics": [{"topic": "scan", "rate_hz": 10.0}, {"topic": "imu", "rate_hz": 50.0}],
            }
        (folder / "report.json").write_text(json.dumps(report, indent=1))
    run = SampleRun(folder, traj, hazard_list, topo, segment_s=segment_s)
    if video:
        run.frame_times_s = write_sample_video(folder / "video", traj, segment_s=segment_s)
    return run


def write_sample_video(
    video_dir: Path, traj: Trajectory, *, fps: float = 2.0, segment_s: float = 30.0
) -> list[float]:
    """The camera twin's view along ``traj`` through ``SimSegmentWriter``; frame times."""
    rng = np.random.default_rng(7)
    writer = SimSegmentWriter(video_dir, segment_s=segment_s, fps=fps)
    writer.start()
    times = np.arange(traj.t_s[0] + 0.25, traj.t_s[-1], 1.0 / fps)
    travelled = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(traj.truth[:, :2], axis=0).T))])
    for number, stamp in enumerate(times):
        ahead_m = 0.3 + (np.sin(stamp / 7.0) + 1.0)  # a plausible, changing wall distance
        along = float(np.interp(stamp, traj.t_s, travelled))
        writer.add_frame(CameraFrame(float(stamp), number, duct_view(ahead_m, along, rng)))
    writer.stop()
    return [float(s) for s in times]
