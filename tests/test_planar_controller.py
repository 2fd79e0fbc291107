"""The planar controller: scans to blocked directions, and the commands a robot would get."""

from __future__ import annotations

import math

import numpy as np
import pytest

from nfdrive.control import PlanarController, PlanarMode, PlanarParams, blocked_directions
from nfdrive.field import circle_angles
from nfdrive.interfaces import Goal2D, PlanarObservation, Pose2D, RangeScan, RobotSpec

ROBOT = RobotSpec(
    radius_m=0.3,
    max_linear_mps=1.0,
    max_angular_radps=2.0,
    max_linear_accel_mps2=2.0,
    max_angular_accel_radps2=8.0,
)
BEAMS = np.linspace(-math.pi, math.pi, 360, endpoint=False)


def brute_force_blocked(
    n: int, angles: np.ndarray, ranges: np.ndarray, radius: float, threshold: float
) -> np.ndarray:
    directions = circle_angles(n)
    out = np.zeros(n, dtype=bool)
    for phi, d in zip(angles, ranges, strict=True):
        if d >= threshold:
            continue
        half = math.asin(min(1.0, radius / d))
        diff = np.abs((directions - phi + math.pi) % (2 * math.pi) - math.pi)
        out |= diff <= half + 1e-9
    return out


@pytest.mark.parametrize("seed", range(20))
def test_blocked_directions_match_brute_force(seed: int) -> None:
    rng = np.random.default_rng(seed)
    n = int(rng.choice([36, 90, 360, 361]))
    beams = int(rng.integers(1, 200))
    angles = rng.uniform(-3 * math.pi, 3 * math.pi, beams)  # any angles, unwrapped too
    ranges = np.where(rng.random(beams) < 0.2, np.inf, rng.uniform(0.1, 10.0, beams))
    got = blocked_directions(n, angles, ranges, 0.5, 6.0)
    np.testing.assert_array_equal(got, brute_force_blocked(n, angles, ranges, 0.5, 6.0))


def test_a_hit_closer_than_the_radius_blocks_the_half_plane() -> None:
    blocked = blocked_directions(360, np.array([0.0]), np.array([0.2]), 0.3, 5.0)
    assert blocked.sum() == 181  # -90..90 degrees inclusive
    assert blocked[[0, 90, 270]].all()
    assert not blocked[91]


def test_hits_beyond_the_threshold_are_ignored() -> None:
    assert not blocked_directions(90, np.array([0.0]), np.array([5.0]), 0.3, 5.0).any()


ORIGIN = Pose2D(0.0, 0.0, 0.0)


def observe(ranges: np.ndarray, pose: Pose2D = ORIGIN) -> PlanarObservation:
    return PlanarObservation(0, pose, 0, RangeScan(0, BEAMS, ranges, 8.0))


def run(controller: PlanarController, obs: PlanarObservation, goal: Goal2D, seconds: float):  # type: ignore[no-untyped-def]
    out = None
    for _ in range(round(seconds / 0.02)):
        out = controller.update(obs, goal, 0, 0.02)
    assert out is not None
    return out


GOAL = Goal2D(5.0, 0.0, 0.2)


def test_free_space_drives_at_the_target() -> None:
    out = run(PlanarController(PlanarParams(), ROBOT), observe(np.full(360, np.inf)), GOAL, 2.0)
    assert out.mode is PlanarMode.MOVING
    assert abs(out.selected_rad) < math.radians(2.0)
    assert out.command.linear_mps > 0.8
    assert abs(out.command.angular_radps) < 0.05


def test_obstacle_ahead_turns_the_robot_aside() -> None:
    ranges = np.full(360, np.inf)
    ranges[(np.abs(BEAMS) < math.radians(15.0))] = 1.5
    out = run(PlanarController(PlanarParams(), ROBOT), observe(ranges), GOAL, 2.0)
    assert out.mode is PlanarMode.MOVING
    assert abs(out.selected_rad) > math.radians(20.0)
    assert out.command.angular_radps != 0.0


def test_surrounded_robot_stops_and_moves_again_when_a_gap_opens() -> None:
    controller = PlanarController(PlanarParams(), ROBOT)
    run(controller, observe(np.full(360, np.inf)), GOAL, 1.0)
    out = run(controller, observe(np.full(360, 0.8)), GOAL, 3.0)
    assert out.mode is PlanarMode.COLLAPSED
    assert out.selected_index == -1
    assert out.command.linear_mps == 0.0
    assert out.command.angular_radps == 0.0
    gap = np.full(360, 0.8)
    gap[np.abs(BEAMS - math.radians(60.0)) < math.radians(25.0)] = np.inf
    out = run(controller, observe(gap), GOAL, 3.0)
    assert out.mode is PlanarMode.MOVING
    assert abs(out.selected_rad - math.radians(60.0)) < math.radians(15.0)
    assert out.command.angular_radps > 0.0  # turning left, into the gap


def test_obstacle_behind_the_target_is_ignored() -> None:
    """eq. 8's threshold is the distance to the target: a wall 1 m past it does not block."""
    ranges = np.full(360, np.inf)
    ranges[np.abs(BEAMS) < math.radians(30.0)] = 6.0
    out = run(PlanarController(PlanarParams(), ROBOT), observe(ranges), GOAL, 1.0)
    assert abs(out.selected_rad) < math.radians(2.0)


def test_stops_at_the_goal() -> None:
    obs = observe(np.full(360, np.inf), Pose2D(4.9, 0.05, 0.0))
    out = run(PlanarController(PlanarParams(), ROBOT), obs, GOAL, 1.0)
    assert out.mode is PlanarMode.REACHED
    assert out.command.linear_mps == 0.0


def test_acceleration_and_turn_rate_limits() -> None:
    controller = PlanarController(PlanarParams(heading_gain_per_s=50.0), ROBOT)
    first = controller.update(observe(np.full(360, np.inf)), Goal2D(0.0, 5.0, 0.2), 0, 0.02)
    # One tick can change the speed by at most accel * dt.
    assert abs(first.command.linear_mps) <= ROBOT.max_linear_accel_mps2 * 0.02 + 1e-12
    assert abs(first.command.angular_radps) <= ROBOT.max_angular_accel_radps2 * 0.02 + 1e-12
    out = run(controller, observe(np.full(360, np.inf)), Goal2D(0.0, 5.0, 0.2), 1.0)
    assert abs(out.command.angular_radps) <= ROBOT.max_angular_radps + 1e-12


def test_turns_in_place_when_the_direction_is_behind() -> None:
    obs = observe(np.full(360, np.inf), Pose2D(0.0, 0.0, math.pi))
    out = run(PlanarController(PlanarParams(), ROBOT), obs, GOAL, 0.3)
    assert out.command.linear_mps == 0.0
    assert out.command.angular_radps != 0.0


def test_parameters_are_validated() -> None:
    with pytest.raises(ValueError, match="obstacle_level: expected a negative number"):
        PlanarParams(obstacle_level=1.0)


# -- sectors of a coarse sensor (issue 12, defect 10) -------------------------------------------
def doorway_world_scans() -> tuple[RangeScan, RangeScan, RangeScan]:
    """One room with a doorway, seen from one pose three ways: 360 one-degree rays, 72 sectors
    of 5 degrees as widths (OBSTACLE_DISTANCE), and the same sectors as points at their
    centres (what a sector was before it had a width)."""
    from nfdrive.sim.sensor import RangeSensor
    from nfdrive.sim.world import World

    walls = [[3, 1.3, 3, 3], [3, -0.3, 3, -3], [-3, -3, 3, -3], [-3, 3, 3, 3], [-3, -3, -3, 3]]
    world = World(
        segments=np.array(walls, dtype=float),
        circles=np.array([[1.5, -1.6, 0.3], [-1.0, 1.8, 0.4]]),
    )
    rays = RangeSensor(beams=360, fov_rad=2 * math.pi, range_max_m=8.0).scan(world, DOOR_POSE, 0)
    beam_deg = np.degrees(rays.angles_rad)
    centres = np.arange(72) * 5.0
    sectors = np.empty(72)
    for i, c in enumerate(centres):
        off = (beam_deg - c + 180.0) % 360.0 - 180.0
        sectors[i] = rays.ranges_m[np.abs(off) <= 2.0].min()  # the nearest echo in the sector
    angles = np.radians(centres)
    widths = np.full(72, math.radians(5.0))
    return (
        rays,
        RangeScan(0, angles, sectors, 8.0, widths_rad=widths),
        RangeScan(0, angles, sectors, 8.0),
    )


DOOR_POSE = Pose2D(0.0, 0.0, 0.3)
DOOR_RADIUS = 0.4


def blocked_by(scan: RangeScan) -> np.ndarray:
    return blocked_directions(
        360, scan.angles_rad + DOOR_POSE.yaw_rad, scan.ranges_m, DOOR_RADIUS, 7.0, scan.widths_rad
    )


def test_a_sector_grown_by_its_arc_never_frees_a_direction_its_rays_block() -> None:
    rays, sectors, points = doorway_world_scans()
    by_rays, by_sectors, by_points = blocked_by(rays), blocked_by(sectors), blocked_by(points)
    # A sector as a point at its centre frees directions the rays block (aiming at the door
    # frame); grown by its arc it never does.
    assert np.any(by_rays & ~by_points)
    assert not np.any(by_rays & ~by_sectors)
    # The same free directions: the doorway, narrowed by at most one sector width at each edge.
    free_rays, free_sectors = np.flatnonzero(~by_rays), np.flatnonzero(~by_sectors)
    assert free_sectors.size > 0
    assert free_sectors.min() - free_rays.min() <= 5
    assert free_rays.max() - free_sectors.max() <= 5
    assert np.all(np.diff(free_sectors) == 1)  # one opening, as the rays see it


def test_sector_and_ray_scans_of_one_world_send_the_robot_through_the_same_doorway() -> None:
    rays, sectors, _ = doorway_world_scans()
    robot = RobotSpec(DOOR_RADIUS, 1.0, 2.0, 2.0, 8.0)
    goal = Goal2D(6.0, 0.5, 0.2)  # beyond the doorway
    chosen = []
    for scan in (rays, sectors):
        obs = PlanarObservation(0, DOOR_POSE, 0, scan)
        out = run(PlanarController(PlanarParams(), robot), obs, goal, 2.0)
        assert out.mode is PlanarMode.MOVING
        chosen.append(out.selected_rad)
    door_lo, door_hi = math.atan2(-0.3 + DOOR_RADIUS, 3.0), math.atan2(1.3 - DOOR_RADIUS, 3.0)
    for direction in chosen:
        assert door_lo <= direction <= door_hi
    assert abs(chosen[0] - chosen[1]) <= math.radians(5.0)


def test_sectors_spread_into_rays_for_the_obstacle_memory() -> None:
    scan = RangeScan(
        0, np.array([0.0, 1.0]), np.array([2.0, 3.0]), 5.0, widths_rad=np.array([0.1, 0.0])
    )
    angles, ranges = scan.rays(0.05)
    assert angles.min() == pytest.approx(-0.05)
    assert angles[ranges == 2.0].max() == pytest.approx(0.05)
    assert np.count_nonzero(ranges == 3.0) == 1  # a ray stays a ray
    plain = RangeScan(0, np.array([0.5]), np.array([1.0]), 5.0)
    assert plain.rays(0.05)[0] is plain.angles_rad
