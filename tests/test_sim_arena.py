"""Arena files: every shipped arena loads, the BARN sample loads, bad input fails clearly."""

from __future__ import annotations

import json
import tomllib
from pathlib import Path

import pytest

from nfdrive.errors import ConfigError
from nfdrive.sim.arena import load_arena, split_arena_ref

ARENAS = Path(__file__).resolve().parent.parent / "configs" / "arenas"
BARN = ARENAS / "barn_sample.json"

GOOD = """
name = "test"
timeout_s = 30.0

[start]
x_m = 0.0
y_m = 0.0
yaw_rad = 0.0

[goal]
x_m = 10.0
y_m = 0.0
tolerance_m = 0.5

[[circle]]
x_m = 5.0
y_m = 2.0
radius_m = 1.0

[[polygon]]
points = [[3.0, -3.0], [4.0, -3.0], [4.0, -2.0]]

[[segment]]
start = [0.0, 5.0]
end = [10.0, 5.0]
"""


def _write(tmp_path: Path, text: str, name: str = "arena.toml") -> Path:
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return path


@pytest.mark.parametrize("path", sorted(ARENAS.glob("*.toml")), ids=lambda p: p.stem)
def test_every_shipped_toml_arena_loads(path: Path) -> None:
    arena = load_arena(path)
    assert arena.source == path
    assert not arena.world.is_empty
    start, goal = arena.start, arena.goal
    assert arena.world.clearance(start.x_m, start.y_m) > 0.0
    assert arena.world.clearance(goal.x_m, goal.y_m) > 0.0
    assert start.distance_to(goal.x_m, goal.y_m) > goal.tolerance_m


def test_shipped_arenas_are_all_there() -> None:
    names = {p.stem for p in ARENAS.glob("*.toml")}
    assert {"paper_fig2", "target_behind_obstacle", "clutter", "corridor", "gap"} <= names


def test_paper_arena_starts_out_of_sensor_range() -> None:
    arena = load_arena(ARENAS / "paper_fig2.toml")
    start, goal = arena.start, arena.goal
    assert 250.0 <= start.distance_to(goal.x_m, goal.y_m) <= 300.0
    assert arena.world.clearance(start.x_m, start.y_m) > 50.0
    # The straight line to the target is blocked, by both groups of obstacles.
    blocked = [x for x in range(281) if arena.world.collides(float(x), 0.0, 2.0)]
    assert blocked
    assert max(blocked) - min(blocked) > 60


def test_our_format_reads_every_kind_of_obstacle(tmp_path: Path) -> None:
    arena = load_arena(_write(tmp_path, GOOD))
    assert arena.name == "test"
    assert arena.timeout_s == 30.0
    assert arena.optimal_time_s is None
    assert arena.world.circles.tolist() == [[5.0, 2.0, 1.0]]
    assert len(arena.world.polygons) == 1
    assert arena.world.segments.tolist() == [[0.0, 5.0, 10.0, 5.0]]
    assert len(arena.world.edges) == 4
    assert arena.bounds() == (0.0, -3.0, 10.0, 5.0)


def test_barn_sample_loads() -> None:
    raw = json.loads(BARN.read_text(encoding="utf-8"))
    assert "BARN" in raw["source"]
    assert "Daffan/the-barn-challenge" in raw["source"]
    assert "MIT" in raw["source"]
    for index, entry in enumerate(raw["arenas"]):
        arena = load_arena(BARN, index)
        assert arena.name == f"barn-world-{entry['world']}"
        assert len(arena.world.circles) == len(entry["cylinders"])
        assert arena.world.circles[0, 2] == entry["cylinder_radius"]
        assert (arena.start.x_m, arena.start.y_m, arena.start.yaw_rad) == tuple(entry["start"])
        assert arena.goal.tolerance_m == entry["goal_tolerance"]
        assert arena.timeout_s == entry["timeout_s"]
        assert arena.optimal_time_s == entry["optimal_time_s"]
    assert load_arena(BARN).name == load_arena(BARN, 0).name


def test_split_arena_ref() -> None:
    assert split_arena_ref("a/b.json#3") == (Path("a/b.json"), 3)
    assert split_arena_ref("a/b.toml") == (Path("a/b.toml"), None)
    for bad in ("a.json#", "a.json#x", "a.json#-1"):
        with pytest.raises(ConfigError, match="INDEX"):
            split_arena_ref(bad)


def _set(text: str, old: str, new: str) -> str:
    assert old in text
    return text.replace(old, new, 1)


BAD_TOML = [
    pytest.param(
        _set(GOOD, "radius_m = 1.0", "radius_m = -1.0"),
        "circle[0].radius_m: expected a positive finite number, got -1.0",
        id="negative-radius",
    ),
    pytest.param(
        _set(GOOD, "radius_m = 1.0", 'radius_m = "big"'),
        "circle[0].radius_m: expected a number, got str 'big'",
        id="wrong-type",
    ),
    pytest.param(
        _set(GOOD, "radius_m = 1.0", "radius_m = true"),
        "circle[0].radius_m: expected a number, got bool True",
        id="bool",
    ),
    pytest.param(
        _set(GOOD, "x_m = 10.0", "x_m = nan"),
        "goal.x_m: expected a finite number, got float nan",
        id="nan",
    ),
    pytest.param(
        _set(GOOD, "x_m = 10.0", "x_m = inf"),
        "goal.x_m: expected a finite number, got float inf",
        id="inf",
    ),
    pytest.param(_set(GOOD, "yaw_rad = 0.0", ""), "start.yaw_rad: missing key", id="missing"),
    pytest.param(
        _set(GOOD, "yaw_rad = 0.0", "yaw = 0.0"),
        "start.yaw: unknown key (expected one of: x_m, y_m, yaw_rad)",
        id="unknown-key",
    ),
    pytest.param(
        _set(GOOD, 'name = "test"', 'name = "test"\ncolour = "red"'),
        "colour: unknown key (expected one of: circle, goal, name,",
        id="unknown-top-level-key",
    ),
    pytest.param(
        _set(GOOD, "[[3.0, -3.0], [4.0, -3.0], [4.0, -2.0]]", "[[3.0, -3.0], [4.0, -3.0]]"),
        "polygon[0].points: expected a list of at least 3",
        id="polygon-two-points",
    ),
    pytest.param(
        _set(GOOD, "[[3.0, -3.0], [4.0, -3.0], [4.0, -2.0]]", "[[0, 0], [1, 1], [2, 2]]"),
        "polygon[0].points: expected a list of at least 3 [x, y] points enclosing an area",
        id="polygon-flat",
    ),
    pytest.param(
        _set(GOOD, "[4.0, -2.0]]", "[4.0]]"),
        "polygon[0].points[2]: expected an array of 2 numbers, got list [4.0]",
        id="polygon-bad-point",
    ),
    pytest.param(
        _set(GOOD, "end = [10.0, 5.0]", "end = [0.0, 5.0]"),
        "segment[0].end: expected a point different from start",
        id="segment-zero-length",
    ),
    pytest.param(
        _set(GOOD, "timeout_s = 30.0", "timeout_s = 0"),
        "timeout_s: expected a positive finite number, got 0.0",
        id="zero-timeout",
    ),
    pytest.param(
        _set(GOOD, "tolerance_m = 0.5", "tolerance_m = -0.5"),
        "goal.tolerance_m: expected a positive number, got -0.5",
        id="negative-tolerance",
    ),
    pytest.param(
        _set(_set(GOOD, "x_m = 5.0", "x_m = 10.0"), "y_m = 2.0", "y_m = 0.5"),
        "goal: expected a position outside every obstacle",
        id="goal-inside",
    ),
    pytest.param(
        _set(_set(GOOD, "x_m = 5.0", "x_m = 0.5"), "y_m = 2.0", "y_m = 0.0"),
        "start: expected a position outside every obstacle",
        id="start-inside",
    ),
    pytest.param(
        _set(
            _set(GOOD, 'name = "test"', 'name = "test"\nsegment = 3'),
            "[[segment]]\nstart = [0.0, 5.0]\nend = [10.0, 5.0]",
            "",
        ),
        "segment: expected an array, got int 3",
        id="not-a-list",
    ),
    pytest.param(_set(GOOD, 'name = "test"', "name = 3"), "name: expected a string", id="name"),
    pytest.param(
        _set(GOOD, 'name = "test"', 'name = "  "'),
        "name: expected a non-empty string, got '  '",
        id="blank-name",
    ),
    pytest.param(
        _set(
            _set(GOOD, 'name = "test"', 'name = "test"\ncircle = [1]'),
            "[[circle]]\nx_m = 5.0\ny_m = 2.0\nradius_m = 1.0",
            "",
        ),
        "circle[0]: expected a table of ArenaCircle, got int 1",
        id="circle-not-a-table",
    ),
    pytest.param("name = [", "not valid TOML", id="syntax-error"),
    pytest.param(_set(GOOD, "[start]", "[startx]"), "start", id="missing-table"),
]


@pytest.mark.parametrize(("text", "message"), BAD_TOML)
def test_bad_toml_names_file_and_key(tmp_path: Path, text: str, message: str) -> None:
    path = _write(tmp_path, text)
    with pytest.raises(ConfigError) as info:
        load_arena(path)
    assert str(info.value).startswith(f"{path}: ")
    assert message in str(info.value)


def _barn(tmp_path: Path, **changes: object) -> Path:
    raw = json.loads(BARN.read_text(encoding="utf-8"))
    entry = raw["arenas"][0]
    for key, value in changes.items():
        if value is None:
            del entry[key]
        else:
            entry[key] = value
    return _write(tmp_path, json.dumps(raw), "barn.json")


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"cylinder_radius": -0.1}, "arenas[0].cylinder_radius: expected a positive finite"),
        ({"goal": [1.0]}, "arenas[0].goal: expected an array of 2 numbers, got list [1.0]"),
        ({"start": [0.0, 1.0, "up"]}, "arenas[0].start[2]: expected a number, got str 'up'"),
        (
            {"cylinders": [[0.0, 0.0], [1.0, None]]},
            "arenas[0].cylinders[1][1]: expected a number, got NoneType None",
        ),
        ({"timeout_s": None}, "arenas[0].timeout_s: missing key"),
        ({"world": 1.5}, "arenas[0].world: expected an integer"),
        ({"extra": 1}, "arenas[0].extra: unknown key (expected one of"),
        ({"start": [-0.075, 0.075, 0.0]}, "arenas[0].start: expected a position outside"),
    ],
)
def test_bad_barn_names_file_and_key(
    tmp_path: Path, changes: dict[str, object], message: str
) -> None:
    path = _barn(tmp_path, **changes)
    with pytest.raises(ConfigError) as info:
        load_arena(path)
    assert str(info.value).startswith(f"{path}: ")
    assert message in str(info.value)


def test_barn_index_out_of_range() -> None:
    with pytest.raises(
        ConfigError, match=r"barn_sample\.json: arenas: expected an index in 0\.\.2"
    ):
        load_arena(BARN, 3)


def test_toml_with_index_is_rejected(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="holds one arena"):
        load_arena(_write(tmp_path, GOOD), 1)


@pytest.mark.parametrize(
    ("name", "content", "message"),
    [
        ("missing.toml", None, "no such file"),
        ("broken.json", "{", "not valid JSON"),
        ("binary.json", b"\xff\xfe\x00", "cannot read: 'utf-8' codec can't decode"),
        ("list.json", "[]", "expected a table"),
        ("arena.yaml", "name: x", "expected an arena file ending in .toml or .json"),
    ],
)
def test_unreadable_files(
    tmp_path: Path, name: str, content: str | bytes | None, message: str
) -> None:
    path = tmp_path / name
    if isinstance(content, bytes):
        path.write_bytes(content)
    elif content is not None:
        path.write_text(content, encoding="utf-8")
    with pytest.raises(ConfigError) as info:
        load_arena(path)
    assert str(info.value).startswith(str(path))
    assert message in str(info.value)


@pytest.mark.parametrize("path", sorted(ARENAS.glob("*.toml")), ids=lambda p: p.stem)
def test_shipped_toml_arena_holds_exactly_the_file_s_numbers(path: Path) -> None:
    """Every number of the file, and nothing else, reaches the world (read apart from the
    loader, with tomllib alone)."""
    raw = tomllib.loads(path.read_text(encoding="utf-8"))
    arena = load_arena(path)
    assert arena.name == raw["name"]
    assert (arena.start.x_m, arena.start.y_m, arena.start.yaw_rad) == tuple(
        raw["start"][k] for k in ("x_m", "y_m", "yaw_rad")
    )
    assert (arena.goal.x_m, arena.goal.y_m, arena.goal.tolerance_m) == tuple(
        raw["goal"][k] for k in ("x_m", "y_m", "tolerance_m")
    )
    assert arena.timeout_s == raw.get("timeout_s")
    assert arena.optimal_time_s == raw.get("optimal_time_s")
    circles = [[c["x_m"], c["y_m"], c["radius_m"]] for c in raw.get("circle", [])]
    assert arena.world.circles.tolist() == circles
    segments = [[*s["start"], *s["end"]] for s in raw.get("segment", [])]
    assert arena.world.segments.tolist() == segments
    polygons = []
    for p in raw.get("polygon", []):
        points = p["points"]
        polygons.append(points[:-1] if points[0] == points[-1] else points)
    assert [v.tolist() for v in arena.world.polygons] == polygons
