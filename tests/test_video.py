"""The video recording: frame index, frame poses, place lookup, both segment writers, the task.

The robot's recorder is tested against a stand-in ``picamera2`` package put into
``sys.modules``: it is not a mock of our code but an emulator of the library at its API
boundary, doing what picamera2 does there: an ``Output`` base class to subclass, an
``H264Encoder`` that stamps frames as picamera2's ``Encoder._timestamp`` does (microseconds
from the first frame's ``SensorTimestamp``, the first kept in ``firsttimestamp``), and a
``Picamera2`` whose ``start_encoder`` delivers Annex-B H.264 access units (SPS + PPS + IDR
on keyframes, every ``iperiod`` frames) on another thread while the camera is started, whose
``capture_array("lores")`` returns YUV420 frames with padded rows, and which holds its camera
exclusively (a second ``Picamera2`` of the same camera fails, as on the robot), so the tests
show that the preview driver and the recorder share one. What it cannot show is the real
encoder's bitstream, libcamera's timing or the sizes libcamera may adjust.
"""

from __future__ import annotations

import asyncio
import shutil
import sys
import threading
import types
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from PIL import Image

from drivers.base import DeviceError
from drivers.camera import Camera, CameraFrame
from drivers.camera.picam import PiCamera, lores_grey
from drivers.sim.config import SimConfig
from drivers.sim.world import load_world
from ductd.backends import SimBackend, Simulation, TaskContext
from ductd.bus import topics
from ductd.bus.messages import VelocityCommand
from ductd.bus.session import endpoint_config
from ductd.clock import SimClock, WallClock
from ductd.config import RobotConfig
from ductd.daemon import RunResult, run_daemon
from ductd.tasks.camera import make_video_writer, run_camera
from ductd.tasks.state import DaemonState, EventLog
from ductd.video.config import VideoConfig
from ductd.video.index import (
    INDEX_NAME,
    IndexWriter,
    RunFileError,
    Trajectory,
    filmed_near,
    filmed_near_many,
    frame_poses,
    index_text,
    make_index,
    poses_at,
    read_index,
    read_trajectory,
    trajectory_text,
)
from ductd.video.writer import H264Segments, PicameraRecorder, SimSegmentWriter, VideoWriter

# ------------------------------------------------------------------------ the index


def test_index_round_trip_through_the_writer(tmp_path: Path) -> None:
    rng = np.random.default_rng(1)
    rows = []
    t = 10.0
    for seg in range(3):
        for frame in range(int(rng.integers(1, 30))):
            t += float(rng.uniform(0.01, 0.6))
            rows.append((f"seg_{seg:05d}.h264", frame, round(t, 6)))
    writer = IndexWriter(tmp_path / INDEX_NAME)
    for row in rows[:5]:
        writer.append(*row)
    writer.extend(rows[5:])
    writer.close()
    index = read_index(tmp_path / INDEX_NAME)
    assert len(index) == len(rows)
    assert index.segment_names() == [r[0] for r in rows]
    assert index.frame.tolist() == [r[1] for r in rows]
    np.testing.assert_allclose(index.t_s, [r[2] for r in rows], atol=1e-9)
    assert index.segments == ("seg_00000.h264", "seg_00001.h264", "seg_00002.h264")
    assert (tmp_path / INDEX_NAME).read_text() == index_text(index)
    again = IndexWriter(tmp_path / INDEX_NAME)  # reopened: appends, no second header
    again.append("seg_00003.h264", 0, t + 1)
    again.close()
    assert read_index(tmp_path / INDEX_NAME).segments[-1] == "seg_00003.h264"


def test_index_ignores_a_line_cut_off_by_a_power_loss(tmp_path: Path) -> None:
    path = tmp_path / INDEX_NAME
    path.write_text("segment,frame,t_s\nseg_00000.webp,0,1.0\nseg_00000.webp,1,1.5\nseg_000")
    index = read_index(path)
    assert len(index) == 2 and index.t_s.tolist() == [1.0, 1.5]


@pytest.mark.parametrize(
    ("text", "line", "words"),
    [
        ("seg,frame,t\nseg_00000.webp,0,1.0\n", 1, "first line"),
        ("segment,frame,t_s\nseg_00000.webp,0\n", 2, "3 fields"),
        ("segment,frame,t_s\nseg_00000.webp,zero,1.0\n", 2, "numbers"),
        ("segment,frame,t_s\nseg_00000.webp,0,nan\n", 2, "finite"),
        ("segment,frame,t_s\n../etc/passwd,0,1.0\n", 2, "file name"),
        ("segment,frame,t_s\na.webp,0,1.0\na.webp,2,2.0\n", 3, "numbered"),
        ("segment,frame,t_s\na.webp,0,1.0\na.webp,1,0.5\n", 3, "backwards"),
    ],
)
def test_index_rejects_malformed_rows_naming_file_and_line(
    tmp_path: Path, text: str, line: int, words: str
) -> None:
    path = tmp_path / INDEX_NAME
    path.write_text(text)
    with pytest.raises(RunFileError) as caught:
        read_index(path)
    assert caught.value.line == line
    assert str(path) in str(caught.value) and words in str(caught.value)


# --------------------------------------------------------------- frames and poses


def straight_out_and_back(rate_hz: float = 10.0) -> Trajectory:
    """0.1 m/s east for 60 s (x 0 -> 6), turn, back west for 60 s."""
    t = np.arange(0.0, 120.0 + 1e-9, 1.0 / rate_hz)
    x = np.where(t <= 60.0, 0.1 * t, 6.0 - 0.1 * (t - 60.0))
    yaw = np.where(t <= 60.0, 0.0, np.pi)
    pose = np.column_stack([x, np.zeros_like(x), yaw])
    return Trajectory(t, pose, np.full_like(pose, np.nan))


def test_trajectory_round_trip_with_and_without_truth(tmp_path: Path) -> None:
    traj = straight_out_and_back()
    truth = traj.pose + 0.01
    truth[::7] = np.nan  # a few rows without ground truth
    traj = Trajectory(traj.t_s, traj.pose, truth)
    path = tmp_path / "trajectory.csv"
    path.write_text(trajectory_text(traj))
    back = read_trajectory(path)
    np.testing.assert_allclose(back.pose, traj.pose, atol=1e-6)
    np.testing.assert_array_equal(np.isnan(back.truth), np.isnan(truth))
    assert back.has_truth
    robot = tmp_path / "robot.csv"
    robot.write_text("t,x,y,yaw,gt_x,gt_y,gt_yaw\n0,0,0,0,,,\n1,0.1,0,0,nan,nan,nan\n")
    assert not read_trajectory(robot).has_truth


@pytest.mark.parametrize(
    ("body", "words"),
    [
        ("0,0,0,0,,,\n0,0.1,0,0,,,\n", "increase"),
        ("0,0,0,0,,\n", "7 fields"),
        ("0,0,x,0,,,\n", "not a number"),
        ("0,0,nan,0,,,\n", "finite"),
    ],
)
def test_trajectory_rejects_malformed_rows(tmp_path: Path, body: str, words: str) -> None:
    path = tmp_path / "trajectory.csv"
    path.write_text("t,x,y,yaw,gt_x,gt_y,gt_yaw\n" + body)
    with pytest.raises(RunFileError, match=words) as caught:
        read_trajectory(path)
    assert str(path) in str(caught.value)


def test_frame_times_interpolate_poses_along_the_shorter_arc() -> None:
    t = np.array([0.0, 10.0, 20.0])
    pose = np.array([[0.0, 0.0, 3.0], [1.0, 2.0, -3.0], [3.0, 2.0, -3.0]])
    traj = Trajectory(t, pose, np.full_like(pose, np.nan))
    out = poses_at(traj, [2.5, 5.0, 15.0, 20.5, -0.5, 21.5, -2.0])
    np.testing.assert_allclose(out[0, :2], [0.25, 0.5])
    np.testing.assert_allclose(out[2, :2], [2.0, 2.0])
    # 3.0 -> -3.0 rad is a 0.28 rad turn through pi, not a 6 rad turn through 0
    assert abs(abs(out[1, 2]) - np.pi) < 1e-9
    np.testing.assert_allclose(out[3], pose[2])  # just after the end: the last pose
    np.testing.assert_allclose(out[4], pose[0])  # just before the start: the first
    assert np.isnan(out[5]).all() and np.isnan(out[6]).all()  # too far outside


def test_place_lookup_on_an_out_and_back_run() -> None:
    traj = straight_out_and_back()
    frames_t = np.arange(0.25, 120.0, 0.5)  # 2 fps, segments of 30 s
    seg = [f"seg_{int(t // 30):05d}.webp" for t in frames_t]
    counts: dict[str, int] = {}
    numbers = []
    for name in seg:
        numbers.append(counts.get(name, 0))
        counts[name] = numbers[-1] + 1
    index = make_index(seg, numbers, frames_t)
    spans = filmed_near(index, traj, 2.0, 0.0, 0.5)
    # out: x = 0.1 t within [1.5, 2.5] -> t in [15, 25]; back: 6 - 0.1 (t - 60) -> [95, 105]
    assert [(s.segment, s.start_s, s.end_s) for s in spans] == [
        ("seg_00000.webp", 15.25, 24.75),
        ("seg_00003.webp", 95.25, 104.75),
    ]
    assert spans[0].first_frame == 30 and spans[0].frames == 20
    assert spans[1].offset_s == pytest.approx(95.25 - 90.25)
    assert spans[0].closest_m == pytest.approx(0.025, abs=1e-9)
    # a place crossed by a segment boundary: x = 3.0 at t = 30 (and t = 90)
    at_boundary = filmed_near(index, traj, 3.0, 0.0, 0.3)
    assert [s.segment for s in at_boundary] == [
        "seg_00000.webp",
        "seg_00001.webp",
        "seg_00002.webp",
        "seg_00003.webp",
    ]
    assert filmed_near(index, traj, 2.0, 1.0, 0.5) == []  # off the path


def brute_force_spans(
    seg: list[str], frame: list[int], t: np.ndarray, xy: np.ndarray, point: np.ndarray, r: float
) -> list[tuple[str, int, int]]:
    spans: list[tuple[str, int, int]] = []
    current: list[Any] | None = None
    for k in range(len(t)):
        near = bool(np.hypot(*(xy[k] - point)) <= r)
        continues = (
            current is not None and near and seg[k] == current[0] and frame[k] == current[2] + 1
        )
        if continues:
            assert current is not None
            current[2] = frame[k]
            continue
        if current is not None:
            spans.append((current[0], current[1], current[2]))
            current = None
        if near:
            current = [seg[k], frame[k], frame[k]]
    if current is not None:
        spans.append((current[0], current[1], current[2]))
    return spans


@pytest.mark.parametrize("seed", range(5))
def test_vectorised_lookup_agrees_with_a_frame_by_frame_scan(seed: int) -> None:
    rng = np.random.default_rng(seed)
    n = 400
    t = np.cumsum(rng.uniform(0.05, 0.3, n))
    steps = rng.normal(0.0, 0.05, (n, 2))
    pose = np.column_stack([np.cumsum(steps, axis=0), np.zeros(n)])
    traj = Trajectory(t, pose, np.full_like(pose, np.nan))
    frames_t = np.sort(rng.uniform(t[0], t[-1], 300))
    seg, frame = [], []
    number, count = 0, 0
    for _ in frames_t:
        if count and rng.random() < 0.05:
            number, count = number + 1, 0
        seg.append(f"seg_{number:05d}.h264")
        frame.append(count)
        count += 1
    index = make_index(seg, frame, frames_t)
    fxy = frame_poses(index, traj)[:, :2]
    points = rng.uniform(fxy.min(axis=0), fxy.max(axis=0), (40, 2))
    fast = filmed_near_many(index, frame_poses(index, traj), points, 0.2, chunk_cells=1000)
    for point, spans in zip(points, fast, strict=True):
        expected = brute_force_spans(seg, frame, frames_t, fxy, point, 0.2)
        assert [(s.segment, s.first_frame, s.last_frame) for s in spans] == expected
        for s in spans:
            ids = [k for k in range(len(seg)) if seg[k] == s.segment]
            members = ids[s.first_frame : s.last_frame + 1]
            nearest = min(float(np.hypot(*(fxy[k] - point))) for k in members)
            assert s.closest_m == pytest.approx(nearest)


# --------------------------------------------------------------- simulation writer


def grey_frame(stamp_s: float, number: int, shape: tuple[int, int] = (60, 80)) -> CameraFrame:
    pixels = np.full(shape, (number * 17) % 256, dtype=np.uint8)
    return CameraFrame(stamp_s, number, pixels)


def webp_frames(path: Path) -> tuple[int, list[int]]:
    with Image.open(path) as image:
        durations = []
        n_frames = int(getattr(image, "n_frames", 1))
        for k in range(n_frames):
            image.seek(k)
            image.load()  # the frame's duration is known once it is decoded
            durations.append(int(image.info["duration"]))
        return n_frames, durations


def test_sim_writer_segments_and_index_agree(tmp_path: Path) -> None:
    writer = SimSegmentWriter(tmp_path / "video", segment_s=30.0, fps=2.0)
    writer.start()
    stamps = 5.0 + 0.5 * np.arange(140)  # 70 s at 2 fps
    for k, stamp in enumerate(stamps):
        writer.add_frame(grey_frame(float(stamp), k))
    writer.stop()
    index = read_index(tmp_path / "video" / INDEX_NAME)
    assert index.segments == ("seg_00000.webp", "seg_00001.webp", "seg_00002.webp")
    assert index.frame_counts().tolist() == [60, 60, 20]
    np.testing.assert_allclose(index.t_s, stamps, atol=1e-6)
    for i, name in enumerate(index.segments):
        n_frames, durations = webp_frames(tmp_path / "video" / name)
        assert n_frames == index.frame_counts()[i]
        assert durations == [500] * n_frames
    # the pictures are the frames, in order (lossy: compare the grey levels roughly)
    with Image.open(tmp_path / "video" / "seg_00001.webp") as image:
        image.seek(3)
        level = float(np.asarray(image.convert("L")).mean())
    assert abs(level - (63 * 17) % 256) < 4
    assert writer.frames_written == 140 and writer.segments_written == 3


def test_sim_writer_keeps_its_rate_and_cuts_on_a_size_change(tmp_path: Path) -> None:
    writer = SimSegmentWriter(tmp_path, segment_s=60.0, fps=2.0)
    writer.start()
    for k in range(50):  # 10 Hz for 5 s: every fifth frame kept
        writer.add_frame(grey_frame(0.1 * k, k))
    writer.add_frame(grey_frame(6.0, 50, shape=(30, 40)))
    writer.stop()
    index = read_index(tmp_path / INDEX_NAME)
    np.testing.assert_allclose(index.t_s, [0.0, 0.5, 1.0, 1.5, 2.0, 2.5, 3.0, 3.5, 4.0, 4.5, 6.0])
    assert index.frame_counts().tolist() == [10, 1]
    assert writer.frames_dropped == 40
    with Image.open(tmp_path / "seg_00001.webp") as image:
        assert image.size == (40, 30)


def test_sim_writer_continues_numbering_after_a_restart(tmp_path: Path) -> None:
    for run in range(2):
        writer = SimSegmentWriter(tmp_path, segment_s=10.0)
        writer.start()
        for k in range(30):
            writer.add_frame(grey_frame(100.0 * run + 0.5 * k, k))
        writer.stop()
    index = read_index(tmp_path / INDEX_NAME)
    assert index.segments == tuple(f"seg_{k:05d}.webp" for k in range(4))
    assert (tmp_path / INDEX_NAME).read_text().count("segment,frame,t_s") == 1
    assert len(index) == 60


# ------------------------------------------------------------ the robot's recorder


class FakePicamera2Library:
    """A stand-in ``picamera2`` (see the module docstring): modules and behaviour.

    As the real one, a camera is held by one ``Picamera2`` from its construction to its
    ``close`` (a second one fails in ``__init__``), ``configure`` needs a stopped camera,
    the lores stream must be YUV and no larger than main, frames flow (to encoders and
    captures) only while it is started, and ``capture_array("lores")`` returns YUV420 as
    ``height * 3 // 2`` rows of ``stride`` bytes (padding right of the picture). Where
    picamera2 would wait for ever (a capture from a stopped camera), the stand-in raises.
    """

    def __init__(self, *, frames: int, fps: float, sensor_start_s: float, lead_in: int = 0):
        self.frames = frames
        self.fps = fps
        self.sensor_start_ns = round(sensor_start_s * 1e9)
        self.lead_in = lead_in
        self.cameras: list[Any] = []  # every Picamera2 that opened its camera
        self.open_attempts = 0
        self.held: set[int] = set()  # camera numbers an open Picamera2 holds
        self.fail_capture = False
        self.emitted: list[tuple[bytes, bool, int]] = []  # (data, keyframe, sensor ns)
        self.done = threading.Event()
        self.modules = self._modules()

    def access_unit(self, k: int, keyframe: bool) -> bytes:
        body = bytes([k % 256]) * (40 + k % 7)
        if keyframe:
            return b"\0\0\0\x01\x67SPS" + b"\0\0\0\x01\x68PPS" + b"\0\0\0\x01\x65" + body
        return b"\0\0\0\x01\x41" + body

    @staticmethod
    def lores_frame(k: int, width: int, height: int, stride: int) -> np.ndarray:
        """Frame ``k`` of the lores stream as ``capture_array`` returns it."""
        yuv = np.full((height * 3 // 2, stride), 0xEE, dtype=np.uint8)  # 0xEE: padding
        rows, cols = np.mgrid[0:height, 0:width]
        yuv[:height, :width] = (3 * rows + 2 * cols + 7 * k) % 256
        yuv[height:, :width] = 128  # U and V planes: no colour
        return yuv

    def run_encoder(self, encoder: Any, output: Any) -> None:
        for k in range(self.frames):
            sensor_ns = self.sensor_start_ns + round(k * 1e9 / self.fps)
            keyframe = k >= self.lead_in and (k - self.lead_in) % encoder.iperiod == 0
            ts = int(sensor_ns / 1000)  # as picamera2's Encoder._timestamp
            if encoder.firsttimestamp is None:
                encoder.firsttimestamp = ts
            data = self.access_unit(k, keyframe)
            self.emitted.append((data, keyframe, sensor_ns))
            output.outputframe(data, keyframe, ts - encoder.firsttimestamp, None, False)
        self.done.set()

    def _modules(self) -> dict[str, types.ModuleType]:
        library = self

        class Output:
            def __init__(self, pts: Any = None) -> None:
                self.recording = False

            def start(self) -> None:
                self.recording = True

            def stop(self) -> None:
                self.recording = False

            def outputframe(self, frame: bytes, keyframe: bool = True, timestamp: Any = None,
                            packet: Any = None, audio: bool = False) -> None:  # fmt: skip
                pass

        class H264Encoder:
            def __init__(self, bitrate: int | None = None, repeat: bool = True,
                         iperiod: int | None = None, **kwargs: Any) -> None:  # fmt: skip
                self.bitrate, self.repeat, self.iperiod = bitrate, repeat, iperiod or 30
                self.firsttimestamp: int | None = None

        def stream(defaults: dict[str, Any], updates: Any) -> dict[str, Any] | None:
            if updates is None:
                return None
            bad = set(updates) - {"format", "size"}
            if bad:
                raise ValueError(f"Bad key {bad}: valid stream configuration keys are format, size")
            return defaults | dict(updates)

        class Picamera2:
            def __init__(self, camera_num: int = 0) -> None:
                library.open_attempts += 1
                if camera_num in library.held:
                    # libcamera's acquire fails: the camera is busy
                    raise RuntimeError("Camera __init__ sequence did not complete.")
                library.held.add(camera_num)
                self.camera_num = camera_num
                self.is_open = True
                self.started = False
                self.calls: list[str] = []
                self.config: dict[str, Any] | None = None
                self.lores_captures = 0
                self._encoders: dict[int, tuple[Any, Any, threading.Thread | None]] = {}
                library.cameras.append(self)

            def create_video_configuration(self, main: Any = None, lores: Any = None,
                                           controls: Any = None, **kwargs: Any
                                           ) -> dict[str, Any]:  # fmt: skip
                main_stream = stream({"format": "XBGR8888", "size": (1280, 720)}, main or {})
                assert main_stream is not None
                lores_stream = stream({"format": "YUV420", "size": main_stream["size"]}, lores)
                limits = {"FrameDurationLimits": (33333, 33333)}
                return {"use_case": "video", "main": main_stream, "lores": lores_stream,
                        "controls": limits | dict(controls or {}), "encode": "main"}  # fmt: skip

            def configure(self, config: dict[str, Any]) -> None:
                self.calls.append("configure")
                if self.started:
                    raise RuntimeError("Camera must be stopped before configuring")
                config = {k: (dict(v) if isinstance(v, dict) else v) for k, v in config.items()}
                main, lores = config["main"], config["lores"]
                if lores is not None:
                    if lores["format"] not in ("YUV420", "YVU420"):
                        raise RuntimeError("lores stream must be YUV")
                    if any(s > m for s, m in zip(lores["size"], main["size"], strict=True)):
                        raise RuntimeError("lores stream dimensions may not exceed main stream")
                    lores["stride"] = -(-lores["size"][0] // 64) * 64  # rows padded to 64 B
                main["stride"] = main["size"][0] * 4
                self.config = config

            def stream_configuration(self, name: str = "main") -> dict[str, Any]:
                assert self.config is not None
                return dict(self.config[name])

            def start(self) -> None:
                self.calls.append("start")
                if self.config is None:
                    raise RuntimeError("Camera has not been configured")
                self.started = True
                for key, (encoder, output, thread) in list(self._encoders.items()):
                    if thread is None:
                        self._encoders[key] = (encoder, output, self._run(encoder, output))

            def stop(self) -> None:
                self.calls.append("stop")
                self.started = False

            def capture_array(self, name: str = "main") -> np.ndarray:
                if not self.started:
                    raise RuntimeError("capture from a stopped camera (picamera2 would hang)")
                if library.fail_capture:
                    raise RuntimeError("Failed to queue a request")
                assert self.config is not None
                if self.config.get(name) is None:
                    raise RuntimeError(f"Stream {name!r} is not defined")
                assert name == "lores", "the stand-in only captures the lores stream"
                lores = self.config["lores"]
                self.lores_captures += 1
                width, height = lores["size"]
                return library.lores_frame(self.lores_captures, width, height, lores["stride"])

            def start_encoder(self, encoder: Any = None, output: Any = None, pts: Any = None,
                              quality: Any = None, name: Any = None) -> None:  # fmt: skip
                self.calls.append("start_encoder")
                if self.config is None:
                    raise RuntimeError("Encode stream main was not defined")
                encoder.firsttimestamp = None
                output.start()
                thread = self._run(encoder, output) if self.started else None
                self._encoders[id(encoder)] = (encoder, output, thread)

            def _run(self, encoder: Any, output: Any) -> threading.Thread:
                thread = threading.Thread(target=library.run_encoder, args=(encoder, output))
                thread.start()
                return thread

            def stop_encoder(self, encoders: Any = None) -> None:
                self.calls.append("stop_encoder")
                _, output, thread = self._encoders.pop(id(encoders))
                if thread is not None:
                    thread.join()
                output.stop()

            def close(self) -> None:
                if not self.is_open:
                    return
                self.calls.append("close")
                if self.started:
                    self.stop()
                self.is_open = False
                library.held.discard(self.camera_num)

        top = types.ModuleType("picamera2")
        encoders = types.ModuleType("picamera2.encoders")
        outputs = types.ModuleType("picamera2.outputs")
        top.Picamera2 = Picamera2  # type: ignore[attr-defined]
        encoders.H264Encoder = H264Encoder  # type: ignore[attr-defined]
        outputs.Output = Output  # type: ignore[attr-defined]
        top.encoders, top.outputs = encoders, outputs  # type: ignore[attr-defined]
        return {"picamera2": top, "picamera2.encoders": encoders, "picamera2.outputs": outputs}


class FixedClock:
    def __init__(self, now_s: float) -> None:
        self.now_s = now_s

    def now(self) -> float:
        return self.now_s


class StepClock(FixedClock):
    """A clock for the preview driver: sleeping moves it on at once."""

    async def sleep(self, delay_s: float) -> None:
        self.now_s += delay_s

    async def sleep_until(self, t_s: float) -> None:
        self.now_s = max(self.now_s, t_s)


@pytest.fixture
def fake_picamera2(monkeypatch: pytest.MonkeyPatch) -> FakePicamera2Library:
    library = FakePicamera2Library(frames=93, fps=15.0, sensor_start_s=5000.2, lead_in=3)
    for name, module in library.modules.items():
        monkeypatch.setitem(sys.modules, name, module)
    return library


def test_recorder_rotates_h264_segments_and_maps_sensor_time(
    tmp_path: Path, fake_picamera2: FakePicamera2Library
) -> None:
    recorder = PicameraRecorder(
        tmp_path,
        FixedClock(100.0),
        segment_s=1.9,
        fps=15.0,
        size=(640, 480),
        keyframe_s=1.0,
        sensor_clock_s=lambda: 5000.0,  # daemon clock = sensor clock - 4900 s
    )
    recorder.start()
    assert fake_picamera2.done.wait(5.0)
    recorder.stop()
    camera = fake_picamera2.cameras[0]
    # a camera of its own: opened, started, the encoder attached, detached, closed
    assert camera.calls == ["configure", "start", "start_encoder", "stop_encoder", "stop", "close"]
    assert camera.config["main"]["size"] == (640, 480)
    assert camera.config["lores"] is None  # nobody to preview for
    assert camera.config["controls"]["FrameRate"] == 15.0
    assert not camera.is_open
    index = read_index(tmp_path / INDEX_NAME)
    # 3 frames before the first keyframe are not recorded; keyframes every 15 frames
    # (1 s); a segment ends at the first keyframe 1.9 s after its start: 30 frames each
    assert index.segments == ("seg_00000.h264", "seg_00001.h264", "seg_00002.h264")
    assert index.frame_counts().tolist() == [30, 30, 30]
    recorded = fake_picamera2.emitted[3:]
    expected_t = [int(ns / 1000) / 1e6 - 4900.0 for _, _, ns in recorded]
    np.testing.assert_allclose(index.t_s, expected_t, atol=1e-6)
    for i, name in enumerate(index.segments):
        data = (tmp_path / name).read_bytes()
        assert data.startswith(b"\0\0\0\x01\x67")  # each segment opens with its SPS
        assert data == b"".join(d for d, _, _ in recorded[30 * i : 30 * (i + 1)])
    assert recorder.frames_written == 90 and recorder.segments_written == 3
    assert recorder.take_errors() == []


def test_recorder_without_picamera2_is_a_device_error(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setitem(sys.modules, "picamera2", None)
    recorder = PicameraRecorder(tmp_path, FixedClock(0.0))
    with pytest.raises(DeviceError, match="picamera2 is not installed"):
        recorder.start()


# ------------------------------------------ one camera for the preview and the recorder


def expected_preview(fake: FakePicamera2Library, k: int) -> np.ndarray:
    """The grey picture of lores frame ``k`` (160 x 120, stride 192)."""
    return fake.lores_frame(k, 160, 120, 192)[:120, :160]


def test_the_fake_camera_can_be_opened_only_once(fake_picamera2: FakePicamera2Library) -> None:
    picamera2 = fake_picamera2.modules["picamera2"].Picamera2
    first = picamera2()
    with pytest.raises(RuntimeError, match="did not complete"):
        picamera2()
    first.close()
    picamera2().close()  # free again once closed
    assert fake_picamera2.open_attempts == 3 and len(fake_picamera2.cameras) == 2


def test_preview_and_recorder_share_one_picamera2(
    tmp_path: Path, fake_picamera2: FakePicamera2Library
) -> None:
    clock = StepClock(10.0)
    driver = PiCamera(clock, rate_hz=2.0)

    async def scenario() -> tuple[list[CameraFrame], VideoWriter]:
        await driver.open()
        frames = [await driver.read()]
        recorder = make_video_writer(VideoConfig(segment_s=60.0), "real", tmp_path, clock, driver)
        await asyncio.to_thread(recorder.start)
        assert fake_picamera2.done.wait(5.0)
        frames.append(await driver.read())  # previews while recording
        await asyncio.to_thread(recorder.stop)
        frames.append(await driver.read())  # and after
        await driver.close()
        return frames, recorder

    frames, recorder = asyncio.run(scenario())
    assert fake_picamera2.open_attempts == 1  # the recorder did not open one of its own
    camera = fake_picamera2.cameras[0]
    assert camera.calls == ["configure", "start", "start_encoder", "stop_encoder", "stop", "close"]
    assert camera.config["main"]["size"] == (640, 480)
    assert camera.config["lores"]["size"] == (160, 120)
    assert camera.config["lores"]["format"] == "YUV420"
    assert camera.config["controls"]["FrameRate"] == 15.0
    assert not camera.is_open and driver.shared_camera.users == frozenset()
    # the preview frames are the Y planes of the lores frames, cut out of the stride
    assert [f.index for f in frames] == [1, 2, 3]
    assert [f.stamp_s for f in frames] == [10.5, 11.0, 11.5]
    for k, frame in enumerate(frames, start=1):
        assert frame.pixels.shape == (120, 160) and frame.pixels.dtype == np.uint8
        assert frame.pixels.flags.c_contiguous
        np.testing.assert_array_equal(frame.pixels, expected_preview(fake_picamera2, k))
    assert read_index(tmp_path / INDEX_NAME).frame_counts().tolist() == [90]
    assert recorder.frames_written == 90 and recorder.take_errors() == []


def test_a_recorder_with_a_camera_of_its_own_cannot_open_the_held_one(
    tmp_path: Path, fake_picamera2: FakePicamera2Library
) -> None:
    driver = PiCamera(StepClock(0.0), rate_hz=2.0)

    async def scenario() -> None:
        await driver.open()
        alone = make_video_writer(VideoConfig(), "real", tmp_path, StepClock(0.0))
        with pytest.raises(DeviceError, match="cannot start: Camera __init__"):
            alone.start()
        frame = await driver.read()  # the preview carries on
        assert frame.pixels.shape == (120, 160)
        await driver.close()
        alone.start()  # the camera is free now
        alone.stop()

    asyncio.run(scenario())
    assert fake_picamera2.open_attempts == 3 and len(fake_picamera2.cameras) == 2
    assert all(not c.is_open for c in fake_picamera2.cameras)


def test_the_recorder_may_open_the_shared_camera_first(
    tmp_path: Path, fake_picamera2: FakePicamera2Library
) -> None:
    clock = StepClock(0.0)
    driver = PiCamera(clock, rate_hz=2.0)
    recorder = make_video_writer(VideoConfig(), "real", tmp_path, clock, driver)
    recorder.start()  # opens the camera, with the preview stream for the driver
    camera = driver.shared_camera.picamera2
    assert camera is fake_picamera2.cameras[0] and camera.config["lores"]["size"] == (160, 120)

    async def preview() -> CameraFrame:
        await driver.open()
        return await driver.read()

    frame = asyncio.run(preview())
    np.testing.assert_array_equal(frame.pixels, expected_preview(fake_picamera2, 1))
    assert fake_picamera2.done.wait(5.0)
    recorder.stop()
    assert camera.is_open  # the driver still holds it
    asyncio.run(driver.close())
    assert camera.calls == ["configure", "start", "start_encoder", "stop_encoder", "stop", "close"]
    assert fake_picamera2.open_attempts == 1


def test_the_recorder_gets_its_video_settings_on_the_shared_camera(
    tmp_path: Path, fake_picamera2: FakePicamera2Library
) -> None:
    clock = StepClock(0.0)
    driver = PiCamera(clock, rate_hz=2.0)
    config = VideoConfig(size=(320, 240), fps=10.0)
    recorder = make_video_writer(config, "real", tmp_path, clock, driver)

    async def scenario() -> CameraFrame:
        await driver.open()
        await asyncio.to_thread(recorder.start)
        # nobody may change the camera under a running encoder
        with pytest.raises(DeviceError, match="records with"):
            driver.shared_camera.acquire("another", video_size=(800, 600))
        frame = await driver.read()
        await asyncio.to_thread(recorder.stop)
        await driver.close()
        return frame

    frame = asyncio.run(scenario())
    camera = fake_picamera2.cameras[0]
    assert camera.calls == [
        "configure", "start",  # for the driver, at the default settings
        "stop", "configure", "start",  # for the recorder's
        "start_encoder", "stop_encoder", "stop", "close",
    ]  # fmt: skip
    assert camera.config["main"]["size"] == (320, 240)
    assert camera.config["controls"]["FrameRate"] == 10.0
    assert camera.config["lores"]["size"] == (160, 120)
    assert frame.pixels.shape == (120, 160)
    assert fake_picamera2.open_attempts == 1


def test_a_recording_smaller_than_the_preview_is_refused(
    tmp_path: Path, fake_picamera2: FakePicamera2Library
) -> None:
    clock = StepClock(0.0)
    driver = PiCamera(clock, rate_hz=2.0)
    recorder = make_video_writer(VideoConfig(size=(128, 96)), "real", tmp_path, clock, driver)
    asyncio.run(driver.open())
    with pytest.raises(DeviceError, match="may not exceed video_size"):
        recorder.start()
    camera = fake_picamera2.cameras[0]
    assert camera.calls == ["configure", "start"] and camera.started  # left as it was
    assert driver.shared_camera.users == frozenset({"preview"})
    asyncio.run(driver.close())


def test_preview_driver_errors_are_device_errors(
    fake_picamera2: FakePicamera2Library, monkeypatch: pytest.MonkeyPatch
) -> None:
    driver = PiCamera(StepClock(0.0), rate_hz=2.0)

    async def scenario() -> None:
        with pytest.raises(DeviceError, match="not open"):
            await driver.read()
        await driver.open()
        fake_picamera2.fail_capture = True
        with pytest.raises(DeviceError, match="cannot capture: Failed to queue"):
            await driver.read()
        fake_picamera2.fail_capture = False
        assert (await driver.read()).index == 1
        await driver.close()
        await driver.close()  # idempotent

    asyncio.run(scenario())
    with pytest.raises(DeviceError, match="lores frame is uint8 \\(90, 192\\)"):
        lores_grey(np.zeros((90, 192), np.uint8), 160, 120)
    with pytest.raises(DeviceError, match="150 columns"):
        lores_grey(np.zeros((180, 150), np.uint8), 160, 120)
    with pytest.raises(DeviceError, match="float64"):
        lores_grey(np.zeros((180, 192)), 160, 120)
    monkeypatch.setitem(sys.modules, "picamera2", None)
    with pytest.raises(DeviceError, match="picamera2 is not installed"):
        asyncio.run(PiCamera(StepClock(0.0), rate_hz=2.0).open())


def test_the_robot_recorder_shares_only_a_picamera() -> None:
    class OtherCamera(Camera):
        async def open(self) -> None: ...

        async def close(self) -> None: ...

        async def read(self) -> CameraFrame:
            raise NotImplementedError

    with pytest.raises(TypeError, match="not a OtherCamera"):
        make_video_writer(VideoConfig(), "real", Path("."), StepClock(0.0), OtherCamera())


def test_h264_segments_survive_a_vanished_drive(tmp_path: Path) -> None:
    drive = tmp_path / "usb"
    drive.mkdir()
    errors: list[str] = []
    index = IndexWriter(tmp_path / INDEX_NAME)
    segments = H264Segments(drive, index, 1.0, 0, lambda what, exc: errors.append(what))
    segments.on_frame(b"P", False, 0.0)  # before any keyframe: dropped
    segments.on_frame(b"K0", True, 0.1)
    segments.on_frame(b"P1", False, 0.6)
    shutil.rmtree(drive)  # the USB drive is pulled
    segments.on_frame(b"K2", True, 1.2)  # the next segment cannot be created
    segments.on_frame(b"P3", False, 1.5)
    drive.mkdir()  # and put back
    segments.on_frame(b"K4", True, 2.0)
    segments.on_frame(b"P5", False, 2.5)
    segments.close()
    index.close()
    assert len(errors) == 1 and "seg_00001.h264" in errors[0]
    assert (drive / "seg_00002.h264").read_bytes() == b"K4P5"
    rows = read_index(tmp_path / INDEX_NAME)
    assert rows.segment_names() == ["seg_00000.h264"] * 2 + ["seg_00002.h264"] * 2
    assert rows.t_s.tolist() == [0.1, 0.6, 2.0, 2.5]


# -------------------------------------------------------------------------- the task


class QueueFrames:
    def __init__(self) -> None:
        self.queue: asyncio.Queue[CameraFrame] = asyncio.Queue()

    async def recv(self) -> CameraFrame:
        frame = await self.queue.get()
        self.queue.task_done()  # the task records it before it next awaits
        return frame


class Published:
    def __init__(self) -> None:
        self.messages: list[Any] = []

    def put(self, message: Any) -> None:
        self.messages.append(message)


def test_camera_task_records_topic_frames_until_cancelled(tmp_path: Path) -> None:
    async def scenario() -> tuple[DaemonState, Published]:
        state, published = DaemonState(), Published()
        events = EventLog(published, WallClock().now)  # type: ignore[arg-type]
        frames = QueueFrames()
        writer = SimSegmentWriter(tmp_path, segment_s=2.0)
        task = asyncio.create_task(run_camera(writer, frames, WallClock(), state, events))
        for k in range(10):
            await frames.queue.put(grey_frame(0.5 * k, k))
        await frames.queue.join()
        task.cancel()
        with pytest.raises(asyncio.CancelledError):
            await task
        return state, published

    state, published = asyncio.run(scenario())
    index = read_index(tmp_path / INDEX_NAME)
    assert index.frame_counts().tolist() == [4, 4, 2]  # 2 s segments, the last at stop
    assert state.counters["video_frames"] == 10 and state.counters["video_segments"] == 3
    assert any("recording into" in m.message for m in published.messages)


def test_camera_task_reports_a_recording_that_cannot_start(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setitem(sys.modules, "picamera2", None)

    async def scenario() -> tuple[DaemonState, Published]:
        state, published = DaemonState(), Published()
        events = EventLog(published, WallClock().now)  # type: ignore[arg-type]
        recorder = PicameraRecorder(tmp_path, WallClock())
        await asyncio.wait_for(run_camera(recorder, None, WallClock(), state, events), 5.0)
        return state, published

    state, published = asyncio.run(scenario())
    assert state.counters["video_errors"] == 1
    assert [m.level for m in published.messages] == ["error"]
    assert "no video" in published.messages[0].message


# ------------------------------------------------------------- in the simulated daemon


class _CameraBackend(SimBackend):
    """The simulation plus the camera task, started as the daemon would (see the report)."""

    def __init__(self, robot: RobotConfig, simulation: Simulation, video_dir: Path) -> None:
        super().__init__(robot, simulation, SimClock(fast_forward=True))
        self.writer = make_video_writer(VideoConfig(segment_s=5.0), "sim", video_dir, self.clock)
        self.truth: list[Any] = []

    def start_tasks(self, tg: asyncio.TaskGroup, ctx: TaskContext) -> None:
        super().start_tasks(tg, ctx)
        frames = ctx.bus.subscribe(topics.CAMERA, depth=16)
        tg.create_task(
            run_camera(self.writer, frames, self.clock, ctx.state, ctx.events), name="camera"
        )
        tg.create_task(self._drive_and_watch(ctx), name="test-drive")

    async def _drive_and_watch(self, ctx: TaskContext) -> None:
        commands = ctx.bus.publisher(topics.CMD_VEL)
        async for pose in ctx.bus.subscribe(topics.SIM_POSE, depth=1000):
            self.truth.append(pose)
            commands.put(VelocityCommand(v_m_s=0.08, w_rad_s=0.0))


def test_camera_task_in_the_simulated_daemon(tmp_path: Path, short_tmp: Path) -> None:
    world_path = Path(__file__).resolve().parent.parent / "configs/worlds/straight.toml"
    robot = RobotConfig()
    sim = SimConfig.model_validate({"fast_forward": True, "world": world_path})
    backend = _CameraBackend(robot, Simulation(load_world(world_path), sim), tmp_path)

    async def main() -> RunResult:
        return await run_daemon(
            robot,
            endpoint_config(f"unixsock-stream/{short_tmp}/z.sock"),
            asyncio.Event(),
            backend=backend,
            duration_s=12.0,
        )

    result = asyncio.run(main())
    index = read_index(tmp_path / INDEX_NAME)
    # the twin's 2 Hz frames, all kept, in 5 s segments, the last one written at shutdown
    assert 21 <= len(index) <= 25
    assert index.frame_counts()[:2].tolist() == [10, 10]
    assert np.all(np.diff(index.t_s) == pytest.approx(0.5, abs=1e-6))
    assert result.counters["video_frames"] == len(index)
    t = np.array([p.stamp_s for p in backend.truth])
    xyyaw = np.array([[p.x_m, p.y_m, p.yaw_rad] for p in backend.truth])
    poses = poses_at(Trajectory(t, xyyaw, np.full_like(xyyaw, np.nan)), index.t_s)
    assert np.isfinite(poses).all()  # every frame time maps to a pose
    assert poses[-1, 0] - poses[0, 0] > 0.5  # and the robot moved while filming
