"""World files (format v1): the bundled worlds load, and every malformed file is refused
with a WorldError naming the file and the key."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
import shapely

from drivers.sim.world import World, WorldError, duct_interior, load_world, parse_world

WORLDS_DIR = Path(__file__).resolve().parents[1] / "configs" / "worlds"
EXPECTED_WORLDS = {
    "straight",
    "l_bend",
    "t_junction",
    "trapdoor",
    "hazard_wall",
    "hazard_bump",
    "hazard_bar",
    "hazard_hole",
    "loop",
    "crossroad",
    "y_junction",
}
ROBOT_LENGTH_M, ROBOT_WIDTH_M = 0.22, 0.16


def robot_footprint(world: World) -> shapely.Polygon:
    """The robot's 0.22 x 0.16 m rectangle at the start pose (axle at its centre)."""
    half_l, half_w = ROBOT_LENGTH_M / 2, ROBOT_WIDTH_M / 2
    c, s = math.cos(world.start.yaw), math.sin(world.start.yaw)
    corners = [(-half_l, -half_w), (half_l, -half_w), (half_l, half_w), (-half_l, half_w)]
    return shapely.Polygon(
        [(world.start.x + c * u - s * v, world.start.y + s * u + c * v) for u, v in corners]
    )


def bundled_paths() -> list[Path]:
    return sorted(WORLDS_DIR.glob("*.toml"))


def test_every_expected_world_is_bundled() -> None:
    assert {p.stem for p in bundled_paths()} >= EXPECTED_WORLDS


@pytest.mark.parametrize("path", bundled_paths(), ids=lambda p: p.stem)
def test_bundled_world_loads_with_a_clear_start(path: Path) -> None:
    world = load_world(path)
    assert world.name == path.stem
    assert world.source == str(path)
    interior = duct_interior(world.ducts, world.boxes)
    footprint = robot_footprint(world)
    assert interior.contains(footprint), "robot footprint must clear the walls at the start"
    for hole in world.holes:
        assert not shapely.Polygon(hole.polygon).intersects(footprint)


def test_hazard_worlds_put_the_hazard_one_metre_ahead() -> None:
    wall = load_world(WORLDS_DIR / "hazard_wall.toml")
    assert wall.ducts[0].points[-1][0] - wall.start.x == pytest.approx(1.0)
    bump = load_world(WORLDS_DIR / "hazard_bump.toml").bumps[0]
    assert min(x for x, _ in bump.polygon) - 0.3 == pytest.approx(1.0)
    bar = load_world(WORLDS_DIR / "hazard_bar.toml").bars[0]
    assert bar.start[0] - 0.3 == pytest.approx(1.0) and bar.bottom == 0.05
    hole = load_world(WORLDS_DIR / "hazard_hole.toml").holes[0]
    assert min(x for x, _ in hole.polygon) - 0.3 == pytest.approx(1.0)


MINIMAL = """\
name = "tiny"

[start]
x = 0.3
y = 0.0
yaw = 0.0

[[duct]]
points = [[0.0, 0.0], [2.0, 0.0]]
width = 0.30
"""


def test_defaults() -> None:
    world = parse_world(MINIMAL + "[[bar]]\nfrom = [1.0, -0.15]\nto = [1.0, 0.15]\nbottom = 0.05\n")
    assert world.description == ""
    assert world.ducts[0].height == 0.30
    assert world.bars[0].thickness == 0.01
    assert world.holes == () and world.bumps == () and world.boxes == ()
    assert isinstance(world.start.yaw, float)  # integers in the file become floats


def test_missing_file_is_a_world_error(tmp_path: Path) -> None:
    with pytest.raises(WorldError, match=r"nope\.toml"):
        load_world(tmp_path / "nope.toml")


def replace(old: str, new: str) -> str:
    assert old in MINIMAL
    return MINIMAL.replace(old, new)


POLYGON_WORLD = MINIMAL + "\n[[hole]]\npolygon = {}\n"

MALFORMED: dict[str, tuple[str, str]] = {
    # case: (text, key path the error must name)
    "syntax": (MINIMAL + "width = = 3\n", ""),
    "unknown key": (replace("width = 0.30", "widht = 0.30\nwidth = 0.3"), "duct[0].widht"),
    "unknown top key": ("colour = 1\n" + MINIMAL, "colour"),
    "unknown start key": (replace("yaw = 0.0", "yaw = 0.0\nz = 1.0"), "start.z"),
    "missing name": (replace('name = "tiny"', ""), "name"),
    "missing start": (replace("[start]\nx = 0.3\ny = 0.0\nyaw = 0.0", ""), "start"),
    "missing yaw": (replace("yaw = 0.0", ""), "start.yaw"),
    "missing duct": (MINIMAL.split("[[duct]]")[0], "duct"),
    "missing points": (replace("points = [[0.0, 0.0], [2.0, 0.0]]", ""), "duct[0].points"),
    "missing width": (replace("width = 0.30", ""), "duct[0].width"),
    "bool is not a number": (replace("width = 0.30", "width = true"), "duct[0].width"),
    "string is not a number": (replace("width = 0.30", 'width = "0.3"'), "duct[0].width"),
    "name not a string": (replace('name = "tiny"', "name = 3"), "name"),
    "start not a table": (replace("[start]\nx = 0.3\ny = 0.0\nyaw = 0.0", "start = 3"), "start"),
    "bad name": (replace('name = "tiny"', 'name = "Tiny World"'), "name"),
    "short polyline": (replace("[[0.0, 0.0], [2.0, 0.0]]", "[[0.0, 0.0]]"), "duct[0].points"),
    "point not a pair": (
        replace("[[0.0, 0.0], [2.0, 0.0]]", "[[0.0, 0.0, 0.0], [2.0, 0.0]]"),
        "duct[0].points[0]",
    ),
    "repeated point": (
        replace("[[0.0, 0.0], [2.0, 0.0]]", "[[0.0, 0.0], [2.0, 0.0], [2.0, 0.0]]"),
        "duct[0].points[2]",
    ),
    "nan coordinate": (
        replace("[[0.0, 0.0], [2.0, 0.0]]", "[[0.0, 0.0], [nan, 0.0]]"),
        "duct[0].points[1][0]",
    ),
    "infinite width": (replace("width = 0.30", "width = inf"), "duct[0].width"),
    "negative width": (replace("width = 0.30", "width = -0.30"), "duct[0].width"),
    "zero width": (replace("width = 0.30", "width = 0.0"), "duct[0].width"),
    "absurd width": (replace("width = 0.30", "width = 30.0"), "duct[0].width"),
    "zero height": (replace("width = 0.30", "width = 0.30\nheight = 0.0"), "duct[0].height"),
    "polygon two points": (POLYGON_WORLD.format("[[1.0, 0.0], [1.2, 0.0]]"), "hole[0].polygon"),
    "polygon self-intersecting": (
        POLYGON_WORLD.format("[[1.0, -0.1], [1.2, 0.1], [1.2, -0.1], [1.0, 0.1]]"),
        "hole[0].polygon",
    ),
    "polygon zero area": (
        POLYGON_WORLD.format("[[1.0, 0.0], [1.1, 0.0], [1.2, 0.0]]"),
        "hole[0].polygon",
    ),
    "bar from equals to": (
        MINIMAL + "[[bar]]\nfrom = [1.0, 0.0]\nto = [1.0, 0.0]\nbottom = 0.05\n",
        "bar[0].to",
    ),
    "bar below the floor": (
        MINIMAL + "[[bar]]\nfrom = [1.0, -0.1]\nto = [1.0, 0.1]\nbottom = -0.01\n",
        "bar[0].bottom",
    ),
    "bar zero thickness": (
        MINIMAL + "[[bar]]\nfrom = [1.0, -0.1]\nto = [1.0, 0.1]\nbottom = 0.05\nthickness = 0.0\n",
        "bar[0].thickness",
    ),
    "bump zero height": (
        MINIMAL + "[[bump]]\npolygon = [[1.0, -0.1], [1.1, -0.1], [1.1, 0.1]]\nheight = 0.0\n",
        "bump[0].height",
    ),
    "box unknown key": (
        MINIMAL + "[[box]]\npolygon = [[1.0, -0.1], [1.1, -0.1], [1.1, 0.1]]\nsize = 1\n",
        "box[0].size",
    ),
    "duct not an array of tables": (MINIMAL.split("[[duct]]")[0] + "duct = 3\n", "duct"),
    "start outside": (replace("x = 0.3", "x = 5.0"), "start"),
    "start inside a box": (
        MINIMAL + "[[box]]\npolygon = [[0.2, -0.1], [0.4, -0.1], [0.4, 0.1], [0.2, 0.1]]\n",
        "start",
    ),
}


@pytest.mark.parametrize("case", sorted(MALFORMED))
def test_malformed_world_names_file_and_key(case: str, tmp_path: Path) -> None:
    text, key = MALFORMED[case]
    path = tmp_path / "worlds" / "bad.toml"
    path.parent.mkdir()
    path.write_text(text)
    with pytest.raises(WorldError) as caught:
        load_world(path)
    error = caught.value
    assert error.source == str(path)
    assert error.key == key
    assert str(error).startswith(f"{path} at {key}: " if key else f"{path}: ")
    assert error.reason


def test_syntax_error_gives_the_line() -> None:
    with pytest.raises(WorldError, match=r"line 11"):
        parse_world(MINIMAL + "width = = 3\n", "x.toml")


def test_unknown_key_message_reads_like_the_brief() -> None:
    text = MINIMAL + "\n[[duct]]\npoints = [[1.0, 0.0], [1.0, 1.0]]\nwidht = 0.3\n"
    with pytest.raises(WorldError) as caught:
        parse_world(text, "worlds/x.toml")
    assert str(caught.value) == "worlds/x.toml at duct[1].widht: unknown key"
