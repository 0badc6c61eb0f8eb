"""Foxglove views: the converted messages match the embedded schemas and mean the right thing."""

from __future__ import annotations

import base64
import dataclasses
import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from mcap.reader import make_reader

from drivers.laser import LaserScan
from ductd.bus import topics
from ductd.bus.messages import GroundTruthPose, LogEvent, PoseEstimateMessage, SimEventMessage
from ductd.record import RecorderConfig, RunRecorder
from ductd.record import foxglove as fx
from ductd.slam.se2 import compose

try:
    import jsonschema  # type: ignore[import-untyped]
except ImportError:  # pragma: no cover - jsonschema is optional
    jsonschema = None


def _check_required(schema: dict[str, Any], value: Any, where: str = "") -> None:
    """Without jsonschema: the required fields and the basic types, recursively."""
    kind = schema.get("type")
    if kind == "object":
        assert isinstance(value, dict), where
        for name in schema.get("required", []):
            assert name in value, f"{where}.{name} missing"
        for name, sub in schema.get("properties", {}).items():
            if name in value:
                _check_required(sub, value[name], f"{where}.{name}")
    elif kind == "array":
        assert isinstance(value, list), where
        for i, item in enumerate(value[:50]):
            _check_required(schema["items"], item, f"{where}[{i}]")
    elif kind == "number":
        assert isinstance(value, int | float) and math.isfinite(value), where
    elif kind == "integer":
        assert isinstance(value, int) and value >= schema.get("minimum", value), where
    elif kind == "string":
        assert isinstance(value, str), where
    elif "oneOf" in schema:
        assert value in [option["const"] for option in schema["oneOf"]], where


def validate(message: dict[str, Any], schema: dict[str, Any]) -> None:
    json.loads(fx.encode(message))  # valid JSON, no NaN
    if jsonschema is not None:
        jsonschema.validate(message, schema)
    _check_required(schema, message)


def scan_with_gaps() -> LaserScan:
    ranges = np.linspace(0.2, 5.0, 682).astype(np.float32)
    ranges[::10] = np.nan
    return LaserScan(12.25, -2.0944, 0.006136, 0.02, 5.6, ranges, 1234)


def test_schemas_are_foxglove_names_with_the_fields_studio_reads() -> None:
    assert set(fx.SCHEMAS) == {
        "foxglove.LaserScan",
        "foxglove.Grid",
        "foxglove.PoseInFrame",
        "foxglove.PosesInFrame",
        "foxglove.FrameTransform",
        "foxglove.Log",
    }
    for name, schema in fx.SCHEMAS.items():
        assert schema["title"] == name
        assert json.loads(fx.schema_bytes(name)) == schema
        if jsonschema is not None:
            jsonschema.Draft202012Validator.check_schema(schema)
    scan = fx.SCHEMAS["foxglove.LaserScan"]["properties"]
    assert {"timestamp", "frame_id", "pose", "start_angle", "end_angle", "ranges"} <= set(scan)
    transform = fx.SCHEMAS["foxglove.FrameTransform"]["properties"]
    assert {"parent_frame_id", "child_frame_id", "translation", "rotation"} <= set(transform)


def test_laser_scan_view() -> None:
    scan = scan_with_gaps()
    view = json.loads(fx.laser_scan(scan, (0.05, 0.0, 0.0)))
    validate(view, fx.SCHEMAS[fx.LASER_SCAN])
    assert view["timestamp"] == {"sec": 12, "nsec": 250_000_000}
    assert view["frame_id"] == "base_link"
    assert view["pose"]["position"] == {"x": 0.05, "y": 0.0, "z": 0.0}
    assert view["end_angle"] == pytest.approx(-2.0944 + 681 * 0.006136)
    ranges, intensities = np.array(view["ranges"]), np.array(view["intensities"])
    gaps = np.isnan(scan.ranges_m)
    assert ranges.size == intensities.size == 682
    assert np.all(ranges[gaps] == 0.0) and np.all(intensities[gaps] == 0.0)
    np.testing.assert_allclose(ranges[~gaps], scan.ranges_m[~gaps], atol=0.5e-3)  # to the mm
    assert np.all(intensities[~gaps] == 1.0)


def _laser_scan_formatted_in_python(
    scan: LaserScan, laser_pose: tuple[float, float, float]
) -> bytes:
    """The scan view as it was first written: every range formatted by Python."""
    ranges = np.asarray(scan.ranges_m, dtype=np.float64)
    valid = np.isfinite(ranges)
    n = int(ranges.size)
    head = {
        "timestamp": fx.timestamp(scan.stamp_s),
        "frame_id": fx.FRAME_BASE,
        "pose": fx.pose_2d(*laser_pose),
        "start_angle": scan.angle_min_rad,
        "end_angle": scan.angle_min_rad + max(n - 1, 0) * scan.angle_increment_rad,
    }
    mm = np.rint(np.where(valid, ranges, 0.0) * 1000.0).astype(np.int64).tolist()
    ranges_json = "e-3,".join(map(str, mm)) + "e-3" if mm else ""
    intensities_json = ",".join("1" if v else "0" for v in valid.tolist())
    return (
        fx.encode(head)[:-1]
        + f',"ranges":[{ranges_json}],"intensities":[{intensities_json}]}}'.encode()
    )


@pytest.mark.parametrize("seed", range(40))
def test_laser_scan_view_is_the_bytes_python_formatting_gives(seed: int) -> None:
    rng = np.random.default_rng(seed)
    n = [0, 1, 2, 682][seed % 4] if seed < 8 else int(rng.integers(0, 900))
    top = [5.6, 0.012, 9.9995, 12.0, 1e9][seed % 5]  # beyond 9.999 m: the plain way
    ranges = rng.uniform(-0.01 if seed % 7 == 0 else 0.0, top, n)
    ranges[rng.random(n) < 0.2] = np.nan
    ranges[rng.random(n) < 0.05] = np.inf
    ranges[rng.random(n) < 0.05] = 0.0
    scan = LaserScan(
        float(rng.uniform(0, 100)), -2.09, 0.0061, 0.02, 5.6, ranges.astype(np.float32)
    )
    pose = (0.05, 0.01, 0.1)
    assert fx.laser_scan(scan, pose) == _laser_scan_formatted_in_python(scan, pose)


def test_millimetre_and_flag_lists_match_python_joins() -> None:
    values = np.array([0, 9, 10, 99, 100, 999, 1000, 9999], dtype=np.int64)
    assert fx.millimetres_json(values) == ("e-3,".join(map(str, values.tolist())) + "e-3").encode()
    big = np.array([10_000, 123_456_789_012_345, 0], dtype=np.int64)
    assert fx.millimetres_json(big) == b"10000e-3,123456789012345e-3,0e-3"
    assert fx.millimetres_json(np.array([-1, 5], dtype=np.int64)) == b"-1e-3,5e-3"
    assert fx.millimetres_json(np.zeros(0, dtype=np.int64)) == b""
    flags = np.array([True, False, False, True])
    assert fx.flags_json(flags) == b"1,0,0,1"
    assert fx.flags_json(np.zeros(0, dtype=bool)) == b""


def test_grid_view_keeps_the_cells_and_their_place() -> None:
    cells = np.full((3, 5), -1, np.int8)
    cells[0, :] = 0
    cells[2, 4] = 100
    occupancy = topics.OccupancyMap(4.0, 0.05, -1.0, 2.0, cells)
    view = fx.grid(occupancy)
    validate(view, fx.SCHEMAS[fx.GRID])
    assert view["column_count"] == 5 and view["row_stride"] == 5 and view["cell_stride"] == 1
    assert view["cell_size"] == {"x": 0.05, "y": 0.05}
    assert view["pose"]["position"] == {"x": -1.0, "y": 2.0, "z": 0.0}
    assert view["fields"] == [{"name": "occupancy", "offset": 0, "type": 2}]  # INT8
    back = np.frombuffer(base64.b64decode(view["data"]), np.int8).reshape(3, 5)
    np.testing.assert_array_equal(back, cells)  # row 0 (lowest y) first, as Foxglove's


angles = st.floats(-math.pi, math.pi)
coords = st.floats(-50, 50)


@given(coords, coords, angles, coords, coords, angles)
def test_map_to_odom_chains_back_to_the_map_pose(
    mx: float, my: float, myaw: float, ox: float, oy: float, oyaw: float
) -> None:
    map_odom = fx.map_to_odom((mx, my, myaw), (ox, oy, oyaw))
    chained = compose(np.array(map_odom), np.array([ox, oy, oyaw]))
    np.testing.assert_allclose(chained[:2], [mx, my], atol=1e-9)
    assert math.cos(chained[2] - myaw) == pytest.approx(1.0)


@given(angles)
def test_yaw_quaternion(yaw: float) -> None:
    q = fx.yaw_quaternion(yaw)
    assert q["x"] == q["y"] == 0.0
    assert math.hypot(q["z"], q["w"]) == pytest.approx(1.0)
    back = 2.0 * math.atan2(q["z"], q["w"])
    assert math.cos(back - yaw) == pytest.approx(1.0) and math.sin(back - yaw) == pytest.approx(
        0.0, abs=1e-12
    )


def test_timestamps_are_unsigned_and_split() -> None:
    assert fx.timestamp(3.000000001) == {"sec": 3, "nsec": 1}
    assert fx.timestamp(-1.0) == {"sec": 0, "nsec": 0}
    assert fx.timestamp(math.nan) == {"sec": 0, "nsec": 0}


def pose_message(frame: str, t: float, x: float, yaw: float = 0.0) -> PoseEstimateMessage:
    return PoseEstimateMessage(
        stamp_s=t, frame=frame, x_m=x, y_m=0.0, yaw_rad=yaw, covariance=(0.0,) * 9
    )


def test_views_of_each_topic_and_their_transforms() -> None:
    views = fx.FoxgloveViews((0.05, 0.0, 0.0))
    assert views.views("pose", pose_message("map", 0.0, 1.0)) != []
    out = views.views("odom", pose_message("odom", 0.1, 0.9))
    assert [v.channel for v in out] == ["/foxglove/odom", "/foxglove/tf"]
    out = views.views("pose", pose_message("map", 0.1, 1.0, 0.0))
    tf = [json.loads(v.body) for v in out if v.channel == "/foxglove/tf"]
    assert len(tf) == 1 and (tf[0]["parent_frame_id"], tf[0]["child_frame_id"]) == ("map", "odom")
    assert tf[0]["translation"]["x"] == pytest.approx(0.1)  # map pose 1.0 = 0.1 + odom 0.9
    truth = GroundTruthPose(
        stamp_s=0.2, x_m=1, y_m=0, yaw_rad=0, world_x_m=5, world_y_m=5, world_yaw_rad=0
    )
    event = LogEvent(stamp_s=0.3, level="error", source="motors", message="stalled")
    fall = SimEventMessage(stamp_s=0.4, kind="fall", x_m=1, y_m=2, detail="trapdoor", count=1)
    everything = [
        *views.views("scan", scan_with_gaps()),
        *views.views("map", topics.OccupancyMap(1.0, 0.05, 0.0, 0.0, np.zeros((2, 2), np.int8))),
        *views.views("sim/pose", truth),
        *views.views("events", event),
        *views.views("sim/events", fall),
        *out,
    ]
    for view in everything:
        validate(json.loads(view.body), fx.SCHEMAS[view.schema])
    logs = [json.loads(v.body) for v in everything if v.schema == fx.LOG]
    assert [m["level"] for m in logs] == [4, 3]  # ERROR, WARNING
    assert logs[0]["name"] == "motors" and "trapdoor" in logs[1]["message"]
    assert views.views("imu", object()) == []


def test_paths_are_spaced_and_periodic() -> None:
    views = fx.FoxgloveViews()
    paths = []
    for i in range(101):  # 10 s at 10 Hz, 0.01 m per step
        out = views.views("pose", pose_message("map", i * 0.1, i * 0.01))
        paths += [json.loads(v.body) for v in out if v.channel == "/foxglove/path"]
    assert len(paths) == 6  # every 2 s of stamps: 0, 2, ..., 10
    xs = [p["position"]["x"] for p in paths[-1]["poses"]]
    assert xs[0] == 0.0 and xs[-1] == pytest.approx(1.0)
    assert np.all(np.diff(xs) >= 0.05 - 1e-9)  # kept at 5 cm spacing
    validate(paths[-1], fx.SCHEMAS[fx.POSES_IN_FRAME])


def test_recorded_views_validate_against_the_schemas_in_the_file(tmp_path: Path) -> None:
    with RunRecorder(tmp_path, RecorderConfig(fsync=False)) as rec:
        for i in range(20):
            t = i * 0.1
            payload = topics.SCAN_CODEC.encode(dataclasses.replace(scan_with_gaps(), stamp_s=t))
            rec.write("duct/duct1/scan", topics.SCAN_CODEC.encoding, payload, round(t * 1e9))
            for name, frame in (("odom", "odom"), ("pose", "map")):
                body = topics.ODOM.codec.encode(pose_message(frame, t, 0.01 * i))
                rec.write(f"duct/duct1/{name}", topics.ODOM.codec.encoding, body, i)
        rec.write("duct/duct1/scan", topics.SCAN_CODEC.encoding, b"garbage", 99)
        assert rec.stats.malformed == 1  # recorded raw, no view
    seen: dict[str, int] = {}
    with (tmp_path / "run-0001.mcap").open("rb") as f:
        for schema, channel, message in make_reader(f).iter_messages():
            assert schema is not None or channel.message_encoding == "duct.LaserScan/v1"
            if schema is None:
                continue
            assert channel.message_encoding == "json" and schema.encoding == "jsonschema"
            validate(json.loads(message.data), json.loads(schema.data))
            seen[schema.name] = seen.get(schema.name, 0) + 1
    assert seen == {
        "foxglove.LaserScan": 20,
        "foxglove.FrameTransform": 60,  # base_link->laser, odom->base_link, map->odom
        "foxglove.PoseInFrame": 40,
        "foxglove.PosesInFrame": 1,
        "duct.PoseEstimateMessage/v1": 40,  # the raw JSON, with its pydantic schema
    }
