"""World geometry (ray casting, clearance, collision) and unicycle kinematics."""

from __future__ import annotations

import math

import numpy as np
import pytest

from nfdrive.geometry import integrate_unicycle, wrap_angle, wrap_angles
from nfdrive.interfaces import FloatArray, Pose2D
from nfdrive.sim.world import World

SQUARE = np.array([[4.0, -1.0], [6.0, -1.0], [6.0, 1.0], [4.0, 1.0]])


def _world(
    circles: list[list[float]] | None = None,
    polygons: tuple[FloatArray, ...] = (),
    segments: list[list[float]] | None = None,
) -> World:
    return World(
        circles=np.array(circles or [], dtype=np.float64).reshape(-1, 3),
        polygons=polygons,
        segments=np.array(segments or [], dtype=np.float64).reshape(-1, 4),
    )


def _cast(world: World, x: float, y: float, angle: float, range_max: float = 50.0) -> float:
    return float(world.ray_cast(x, y, np.array([angle]), range_max)[0])


@pytest.fixture(params=[False, True], ids=["dense", "windowed"])
def windowed(request: pytest.FixtureRequest, monkeypatch: pytest.MonkeyPatch) -> bool:
    """Run a test through both ray-casting strategies."""
    if request.param:
        monkeypatch.setattr(World, "DENSE_MAX_PAIRS", 0)
    return bool(request.param)


@pytest.mark.usefixtures("windowed")
class TestRayCast:
    def test_circle_straight_ahead(self) -> None:
        world = _world(circles=[[10.0, 0.0, 2.0]])
        assert _cast(world, 0.0, 0.0, 0.0) == pytest.approx(8.0)

    def test_circle_off_axis_matches_chord(self) -> None:
        world = _world(circles=[[10.0, 1.0, 2.0]])
        # Ray along +x meets the circle where (x - 10)^2 + 1 = 4.
        assert _cast(world, 0.0, 0.0, 0.0) == pytest.approx(10.0 - math.sqrt(3.0))

    def test_segment_at_an_angle(self) -> None:
        world = _world(segments=[[5.0, -5.0, 5.0, 5.0]])
        angle = math.radians(30.0)
        assert _cast(world, 0.0, 0.0, angle) == pytest.approx(5.0 / math.cos(angle))
        assert _cast(world, 0.0, 0.0, math.pi) == math.inf

    def test_polygon_is_seen_by_its_near_face(self) -> None:
        world = _world(polygons=(SQUARE,))
        assert _cast(world, 0.0, 0.0, 0.0) == pytest.approx(4.0)
        assert _cast(world, 5.0, 5.0, -math.pi / 2) == pytest.approx(4.0)

    def test_nothing_in_range_is_inf(self) -> None:
        world = _world(circles=[[10.0, 0.0, 2.0]], polygons=(SQUARE + 20.0,))
        ranges = world.ray_cast(0.0, 0.0, np.linspace(-math.pi, math.pi, 36), 5.0)
        assert np.all(np.isinf(ranges))

    def test_hit_beyond_range_is_inf(self) -> None:
        world = _world(circles=[[10.0, 0.0, 2.0]])
        assert _cast(world, 0.0, 0.0, 0.0, range_max=7.9) == math.inf
        assert _cast(world, 0.0, 0.0, 0.0, range_max=8.1) == pytest.approx(8.0)

    def test_nearest_of_two(self) -> None:
        world = _world(circles=[[10.0, 0.0, 1.0], [5.0, 0.0, 1.0]], segments=[[3.0, 5, 3.0, 6.0]])
        assert _cast(world, 0.0, 0.0, 0.0) == pytest.approx(4.0)

    def test_ray_through_a_polygon_vertex_hits(self) -> None:
        diamond = np.array([[5.0, 0.0], [6.0, -1.0], [7.0, 0.0], [6.0, 1.0]])
        world = _world(polygons=(diamond,))
        assert _cast(world, 0.0, 0.0, 0.0) == pytest.approx(5.0)
        assert _cast(world, 6.0, -5.0, math.pi / 2) == pytest.approx(4.0)

    def test_ray_from_inside_a_circle_reads_zero(self) -> None:
        world = _world(circles=[[0.0, 0.0, 1.0]])
        assert np.all(world.ray_cast(0.5, 0.0, np.array([0.0, 1.0, 2.0]), 10.0) == 0.0)

    def test_window_wrapping_past_pi(self) -> None:
        # An obstacle straight behind: its angular window straddles the +-pi cut.
        world = _world(circles=[[-10.0, 0.0, 2.0]])
        angles = np.linspace(-math.pi, math.pi, 720, endpoint=False)
        ranges = world.ray_cast(0.0, 0.0, angles, 50.0)
        assert ranges[0] == pytest.approx(8.0)
        assert np.isfinite(ranges[-1])
        assert np.isfinite(ranges[1])

    def test_matches_brute_force(self) -> None:
        rng = np.random.default_rng(3)
        circles = np.c_[rng.uniform(-15, 15, (12, 2)), rng.uniform(0.2, 2.0, 12)]
        tri = np.array([[0.0, 0.0], [3.0, 0.0], [1.0, 2.5]])
        world = World(
            circles=circles,
            polygons=tuple(tri + offset for offset in rng.uniform(-15, 15, (3, 2))),
            segments=rng.uniform(-15, 15, (4, 4)),
        )
        x, y = next(p for p in rng.uniform(-15, 15, (100, 2)) if world.clearance(*p) > 0)
        angles = rng.uniform(-4.0, 4.0, 300)
        expected = np.array([_brute_force(world, x, y, a, 12.0) for a in angles])
        np.testing.assert_allclose(world.ray_cast(x, y, angles, 12.0), expected, rtol=1e-9)


def _brute_force(world: World, x: float, y: float, angle: float, range_max: float) -> float:
    """One ray, one obstacle at a time, written out plainly."""
    dx, dy = math.cos(angle), math.sin(angle)
    best = math.inf
    for cx, cy, r in world.circles:
        along = (cx - x) * dx + (cy - y) * dy
        disc = r * r - ((cx - x) ** 2 + (cy - y) ** 2 - along * along)
        if disc >= 0 and along - math.sqrt(disc) >= 0:
            best = min(best, along - math.sqrt(disc))
    for x1, y1, x2, y2 in world.edges:
        ex, ey = x2 - x1, y2 - y1
        denom = dx * ey - dy * ex
        if denom == 0:
            continue
        t = ((x1 - x) * ey - (y1 - y) * ex) / denom
        s = ((x1 - x) * dy - (y1 - y) * dx) / denom
        if t >= 0 and 0 <= s <= 1:
            best = min(best, t)
    return best if best <= range_max else math.inf


def test_clearance_to_each_kind_of_obstacle() -> None:
    assert _world(circles=[[3.0, 4.0, 1.0]]).clearance(0.0, 0.0) == pytest.approx(4.0)
    assert _world(segments=[[2.0, -1.0, 2.0, 1.0]]).clearance(0.0, 0.0) == pytest.approx(2.0)
    assert _world(segments=[[2.0, 1.0, 2.0, 3.0]]).clearance(0.0, 0.0) == pytest.approx(
        math.sqrt(5.0)
    )
    assert _world(polygons=(SQUARE,)).clearance(0.0, 0.0) == pytest.approx(4.0)
    assert _world().clearance(0.0, 0.0) == math.inf


def test_clearance_is_negative_inside() -> None:
    world = _world(circles=[[0.0, 0.0, 2.0]], polygons=(SQUARE,))
    assert world.clearance(0.5, 0.0) == pytest.approx(-1.5)
    assert world.clearance(5.0, 0.5) == pytest.approx(-0.5)


def test_collides_disk_against_obstacles() -> None:
    world = _world(circles=[[0.0, 0.0, 1.0]], polygons=(SQUARE,), segments=[[0, 5, 10, 5]])
    assert world.collides(1.2, 0.0, 0.3)
    assert not world.collides(1.4, 0.0, 0.3)
    assert world.collides(3.8, 0.0, 0.3)
    assert world.collides(5.0, 0.0, 0.3)  # fully inside the square
    assert world.collides(8.0, 4.8, 0.3)
    assert not world.collides(8.0, 4.6, 0.3)


def test_bounds_cover_all_geometry() -> None:
    world = _world(circles=[[0.0, 0.0, 1.0]], polygons=(SQUARE,), segments=[[0, 5, 10, 5]])
    assert world.bounds() == (-1.0, -1.0, 10.0, 5.0)
    with pytest.raises(ValueError, match="empty"):
        _world().bounds()


def test_world_arrays_are_read_only() -> None:
    world = _world(circles=[[0.0, 0.0, 1.0]], polygons=(SQUARE,))
    with pytest.raises(ValueError, match="read-only"):
        world.circles[0, 2] = 5.0
    assert len(world.edges) == 4


def test_full_circle_returns_to_start() -> None:
    start = Pose2D(1.0, 2.0, 0.3)
    pose = start
    steps = 1000
    for _ in range(steps):
        pose = integrate_unicycle(pose, 0.5, 2.0 * math.pi / 4.0, 4.0 / steps)
    assert pose.x_m == pytest.approx(start.x_m, abs=1e-9)
    assert pose.y_m == pytest.approx(start.y_m, abs=1e-9)
    assert wrap_angle(pose.yaw_rad - start.yaw_rad) == pytest.approx(0.0, abs=1e-9)


def test_quarter_arc_is_exact() -> None:
    pose = integrate_unicycle(Pose2D(0.0, 0.0, 0.0), 1.0, 1.0, math.pi / 2)
    assert (pose.x_m, pose.y_m, pose.yaw_rad) == pytest.approx((1.0, 1.0, math.pi / 2))


def test_straight_line() -> None:
    pose = integrate_unicycle(Pose2D(1.0, 1.0, math.pi / 4), 2.0, 0.0, 1.5)
    d = 3.0 / math.sqrt(2.0)
    assert (pose.x_m, pose.y_m, pose.yaw_rad) == pytest.approx((1.0 + d, 1.0 + d, math.pi / 4))


def test_yaw_wraps_to_half_open_interval() -> None:
    pose = integrate_unicycle(Pose2D(0.0, 0.0, 3.0), 0.0, 1.0, 1.0)
    assert pose.yaw_rad == pytest.approx(4.0 - 2.0 * math.pi)
    assert wrap_angle(-math.pi) == math.pi
    assert wrap_angle(3.0 * math.pi) == pytest.approx(math.pi)


def test_wrap_angles_is_wrap_angle_of_every_element_to_the_bit() -> None:
    """The array wrap (replay's heading differences) gives what ``wrap_angle`` gives, bit for
    bit, on the interval's edges, multiples of a turn, large angles and random ones; nan stays
    nan. The shift-and-floor-mod formula replay used, ``(a + pi) % 2pi - pi``, fails this: it
    sends -pi to -pi and rounds small angles (0.1 came back as 0.10000000000000009)."""
    rng = np.random.default_rng(7)
    edges = np.arange(-12, 13) * (math.pi / 2)
    near = np.concatenate([np.nextafter(edges, math.inf), np.nextafter(edges, -math.inf)])
    angles = np.concatenate(
        [edges, near, [0.0, -0.0, 0.1, -0.1, 1e9, -1e300], rng.uniform(-40.0, 40.0, 5000)]
    )
    wrapped = wrap_angles(angles)
    expected = np.array([wrap_angle(float(a)) for a in angles])
    assert np.array_equal(wrapped, expected)
    assert ((wrapped > -math.pi) & (wrapped <= math.pi)).all()
    assert wrap_angles(np.array([-math.pi]))[0] == math.pi
    assert wrap_angles(np.array([0.1]))[0] == 0.1
    assert np.isnan(wrap_angles(np.array([math.nan]))).all()
