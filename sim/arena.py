"""Arenas: a world, a start pose and a goal, loaded from TOML (ours) or BARN JSON files.

Our TOML format, one arena per file (distances in metres or the arena's units, angles in
radians; every key below is checked, unknown keys are errors)::

    name = "gap"                    # required
    timeout_s = 60.0                # optional: a run that has not arrived by then failed
    optimal_time_s = 12.0           # optional: reference time for scoring

    [start]                         # required: initial pose
    x_m = 0.0
    y_m = 0.0
    yaw_rad = 0.0

    [goal]                          # required: target and how close counts as reached
    x_m = 10.0
    y_m = 0.0
    tolerance_m = 0.3

    [[circle]]                      # any number of discs
    x_m = 3.0
    y_m = 0.5
    radius_m = 0.4

    [[polygon]]                     # any number of simple polygons, implicitly closed
    points = [[1.0, 2.0], [2.0, 2.0], [1.5, 3.0]]

    [[segment]]                     # any number of thin walls
    start = [0.0, -2.0]
    end = [10.0, -2.0]

BARN JSON (``{"source": ..., "units": ..., "arenas": [...]}``, see
``configs/arenas/barn_sample.json``) holds many arenas; ``index`` picks one (default 0). Each
has ``world``, ``cylinder_radius``, ``cylinders`` ([x, y] centres), ``start`` ([x, y, yaw]),
``goal`` ([x, y]), ``goal_tolerance``, ``timeout_s`` and ``optimal_time_s``.

Both are read by the typed loader every config goes through (:mod:`nfdrive.schema`):
the dataclasses below are the files' schemas (:class:`ArenaFile`, :class:`BarnFile`), and
every problem raises one :class:`~nfdrive.errors.ConfigError` naming the file, the dotted key
and what was expected, e.g. ``arena.toml: circle[2].radius_m: expected a positive finite
number, got -1.0``. A start or goal inside an obstacle is an error too.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from nfdrive.errors import ConfigError
from nfdrive.interfaces import FloatArray, Goal2D, Pose2D, require
from nfdrive.schema import Where, parse_dataclass, read_text, read_toml
from nfdrive.sim.world import World

_POSITIVE = "a positive finite number"


# -- our TOML format: the file's schema ----------------------------------------------------------
@dataclass(frozen=True, slots=True)
class ArenaCircle:
    """``[[circle]]``: a disc."""

    x_m: float
    y_m: float
    radius_m: float

    def __post_init__(self) -> None:
        require(self.radius_m > 0.0, "radius_m", _POSITIVE, self.radius_m)


@dataclass(frozen=True, slots=True)
class ArenaPolygon:
    """``[[polygon]]``: a simple polygon, implicitly closed (a repeated first point is
    dropped)."""

    points: tuple[tuple[float, float], ...]

    def __post_init__(self) -> None:
        expected = "a list of at least 3 [x, y] points"
        vertices = self.vertices()
        if len(vertices) < 3:
            raise ValueError(f"points: expected {expected}, got {len(vertices)} distinct point(s)")
        x, y = vertices[:, 0], vertices[:, 1]
        area = 0.5 * abs(float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))
        if area <= 0.0 or np.any(np.all(vertices == np.roll(vertices, -1, axis=0), axis=1)):
            shown = [list(p) for p in self.points]
            raise ValueError(
                f"points: expected {expected} enclosing an area, without repeats, got {shown!r}"
            )

    def vertices(self) -> FloatArray:
        """The vertices, ``(K, 2)``, without a closing repeat of the first."""
        points = list(self.points)
        if len(points) > 1 and points[0] == points[-1]:
            points.pop()  # an explicitly closed ring: the closing edge is implied anyway
        return np.array(points, dtype=np.float64).reshape(-1, 2)


@dataclass(frozen=True, slots=True)
class ArenaSegment:
    """``[[segment]]``: a thin wall from ``start`` to ``end``."""

    start: tuple[float, float]
    end: tuple[float, float]

    def __post_init__(self) -> None:
        if self.start == self.end:
            raise ValueError(f"end: expected a point different from start, got {list(self.end)!r}")


@dataclass(frozen=True, slots=True)
class ArenaFile:
    """One arena in our TOML format."""

    name: str
    #: ``[start]``: the initial pose (``x_m``, ``y_m``, ``yaw_rad``).
    start: Pose2D
    #: ``[goal]``: the target and how close counts as reached (``x_m``, ``y_m``,
    #: ``tolerance_m``).
    goal: Goal2D
    #: A run that has not arrived by then failed.
    timeout_s: float | None = None
    #: Reference time for scoring.
    optimal_time_s: float | None = None
    circle: tuple[ArenaCircle, ...] = ()
    polygon: tuple[ArenaPolygon, ...] = ()
    segment: tuple[ArenaSegment, ...] = ()

    def __post_init__(self) -> None:
        require(bool(self.name.strip()), "name", "a non-empty string", self.name)
        for key in ("timeout_s", "optimal_time_s"):
            value = getattr(self, key)
            require(value is None or value > 0.0, key, _POSITIVE, value)

    def world(self) -> World:
        """The obstacles."""
        return World(
            circles=np.array(
                [[c.x_m, c.y_m, c.radius_m] for c in self.circle], dtype=np.float64
            ).reshape(-1, 3),
            polygons=tuple(p.vertices() for p in self.polygon),
            segments=np.array([[*s.start, *s.end] for s in self.segment], dtype=np.float64).reshape(
                -1, 4
            ),
        )


# -- BARN JSON: the file's schema ----------------------------------------------------------------
@dataclass(frozen=True, slots=True)
class BarnEntry:
    """One BARN world: equal cylinders, a start pose ``[x, y, yaw]``, a goal ``[x, y]``."""

    world: int
    cylinder_radius: float
    cylinders: tuple[tuple[float, float], ...]
    start: tuple[float, float, float]
    goal: tuple[float, float]
    goal_tolerance: float
    timeout_s: float
    optimal_time_s: float

    def __post_init__(self) -> None:
        require(self.world >= 0, "world", "an integer >= 0", self.world)
        for key in ("cylinder_radius", "goal_tolerance", "timeout_s", "optimal_time_s"):
            value = getattr(self, key)
            require(value > 0.0, key, _POSITIVE, value)

    def world_obstacles(self) -> World:
        """The cylinders as discs."""
        circles = np.empty((len(self.cylinders), 3))
        circles[:, :2] = np.array(self.cylinders, dtype=np.float64).reshape(-1, 2)
        circles[:, 2] = self.cylinder_radius
        return World(circles=circles)


@dataclass(frozen=True, slots=True)
class BarnFile:
    """A file of BARN worlds (:func:`load_arena` parses only the one it is asked for)."""

    arenas: tuple[BarnEntry, ...]
    source: str | None = None
    units: str | None = None


@dataclass(frozen=True, slots=True, eq=False)
class Arena:
    """A world to cross: obstacles, where the robot starts, where it must go."""

    name: str
    world: World
    start: Pose2D
    goal: Goal2D
    #: The file the arena was loaded from.
    source: Path
    timeout_s: float | None = None
    optimal_time_s: float | None = None

    def bounds(self, margin_m: float = 0.0) -> tuple[float, float, float, float]:
        """``(xmin, ymin, xmax, ymax)`` covering the obstacles, start and goal, plus a margin."""
        xs = [self.start.x_m, self.goal.x_m]
        ys = [self.start.y_m, self.goal.y_m]
        if not self.world.is_empty:
            x0, y0, x1, y1 = self.world.bounds()
            xs += [x0, x1]
            ys += [y0, y1]
        return min(xs) - margin_m, min(ys) - margin_m, max(xs) + margin_m, max(ys) + margin_m


def split_arena_ref(ref: str) -> tuple[Path, int | None]:
    """Split the CLI's ``FILE[#INDEX]`` syntax into the path and the optional index."""
    head, sep, tail = ref.rpartition("#")
    if not sep:
        return Path(ref), None
    if not tail.isdigit():
        raise ConfigError(f"{ref}: expected FILE or FILE#INDEX with INDEX an integer >= 0")
    return Path(head), int(tail)


def load_arena(path: Path, index: int | None = None) -> Arena:
    """Load an arena from a TOML file (ours) or a BARN JSON file (``index``, default 0)."""
    where = Where(str(path), path.parent)
    suffix = path.suffix.lower()
    if suffix == ".toml":
        if index is not None:
            raise ConfigError(f"{path}: a TOML arena file holds one arena; got index {index}")
        spec = parse_dataclass(ArenaFile, read_toml(path), where)
        arena = Arena(
            spec.name,
            spec.world(),
            spec.start,
            spec.goal,
            path,
            spec.timeout_s,
            spec.optimal_time_s,
        )
        _check_free(arena, where)
        return arena
    if suffix == ".json":
        try:
            data = json.loads(read_text(path, str(path)))
        except json.JSONDecodeError as exc:
            raise ConfigError(f"{path}: not valid JSON: {exc}") from None
        index = 0 if index is None else index
        entry = _barn_entry(data, index, where)
        arena = Arena(
            f"barn-world-{entry.world}",
            entry.world_obstacles(),
            Pose2D(*entry.start),
            Goal2D(*entry.goal, entry.goal_tolerance),
            path,
            entry.timeout_s,
            entry.optimal_time_s,
        )
        _check_free(arena, where.child("arenas").child(f"[{index}]"))
        return arena
    raise ConfigError(f"{path}: expected an arena file ending in .toml or .json")


def _barn_entry(data: object, index: int, where: Where) -> BarnEntry:
    """World ``index`` of a BARN file, and the file's other keys checked against
    :class:`BarnFile`. Only that world is parsed: a benchmark loads one per run, and the 250
    of BARN's training set parsed whole take most of a second."""
    if not isinstance(data, Mapping):
        raise where.error("a table of BarnFile", data)
    if "arenas" not in data:
        raise ConfigError(f"{where.file}: arenas: missing key")
    entries = data["arenas"]
    if not isinstance(entries, list):
        raise where.child("arenas").error("an array of tables of BarnEntry", entries)
    parse_dataclass(BarnFile, {**data, "arenas": []}, where)
    if not 0 <= index < len(entries):
        raise ConfigError(
            f"{where.file}: arenas: expected an index in 0..{len(entries) - 1}, "
            f"got #{index} (no such arena)"
        )
    return parse_dataclass(BarnEntry, entries[index], where.child("arenas").child(f"[{index}]"))


def _check_free(arena: Arena, where: Where) -> None:
    """Refuse a start or goal inside an obstacle, naming the key."""
    for key, x, y in (
        ("start", arena.start.x_m, arena.start.y_m),
        ("goal", arena.goal.x_m, arena.goal.y_m),
    ):
        clearance = arena.world.clearance(x, y)
        if clearance <= 0.0:
            raise ConfigError(
                f"{where.file}: {where.child(key).key}: expected a position outside every "
                f"obstacle, got ({x}, {y}), {-clearance:.3g} deep inside an obstacle"
            )
