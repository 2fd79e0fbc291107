"""The opt-in field controller of issue 7 (mode ``plus``): free travel, memory, and the trap."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from nfdrive.control import PlanarController, PlanarParams
from nfdrive.control.planar_plus import PlanarPlusController, PlusParams, free_travel
from nfdrive.field import circle_codebook
from nfdrive.interfaces import Goal2D, PlanarObservation, Pose2D, RangeScan, RobotSpec
from nfdrive.navbench.runner import ArenaRef, Case, Job, default_robot_path, run_job

ROBOT = RobotSpec(0.25, 1.0, 3.0, 2.0, 8.0)


def test_free_travel_of_a_disk() -> None:
    directions = circle_codebook(4)  # +x, +y, -x, -y
    points = np.array([[2.0, 0.0], [0.0, 0.5]])
    travel = free_travel(directions, points, 0.3, 5.0)
    assert travel[0] == pytest.approx(1.7)
    assert travel[1] == pytest.approx(0.2)
    assert travel[2] == 5.0
    assert travel[3] == 5.0


def _observation(pose: Pose2D, ranges: np.ndarray, angles: np.ndarray) -> PlanarObservation:
    scan = RangeScan(0, angles, ranges, 30.0)
    return PlanarObservation(0, pose, 0, scan)


def test_far_obstacles_block_the_paper_controller_but_not_plus() -> None:
    # A wall 3 m ahead with a goal 10 m behind it: every forward beam hits closer than the goal.
    angles = np.linspace(-0.75 * math.pi, 0.75 * math.pi, 271)
    ranges = np.where(np.abs(angles) < 1.2, 3.0 / np.maximum(np.cos(angles), 0.3), np.inf)
    obs = _observation(Pose2D(0.0, 0.0, 0.0), ranges, angles)
    goal = Goal2D(13.0, 0.0, 0.5)
    params = PlanarParams(cruise_speed_mps=0.5, inflation_m=0.05)
    paper = PlanarController(params, ROBOT).update(obs, goal, 0, 0.05)
    plus = PlanarPlusController(params, ROBOT).update(obs, goal, 0, 0.05)
    assert paper.selected_index < 0 or abs(paper.selected_rad) > 1.0  # straight ahead is blocked
    assert plus.selected_index >= 0
    assert abs(plus.selected_rad) < 0.3  # plus drives on towards the goal: 3 m of room
    assert plus.command.angular_radps == pytest.approx(0.0, abs=0.5)


def test_memory_keeps_what_the_sensor_no_longer_sees() -> None:
    params = PlanarParams()
    controller = PlanarPlusController(params, ROBOT, PlusParams(memory_s=10.0))
    angles = np.array([0.0])
    goal = Goal2D(10.0, 0.0, 0.5)
    controller.update(_observation(Pose2D(0.0, 0.0, 0.0), np.array([1.0]), angles), goal, 0, 0.05)
    # Turned away: the point at (1, 0) is out of view but remembered.
    controller.update(
        _observation(Pose2D(0.0, 0.0, math.pi), np.array([np.inf]), angles), goal, 10**8, 0.05
    )
    assert controller.free_m[0] == pytest.approx(1.0 - 0.25, abs=0.06)


# -- range noise: the memory as a mean of the returns (issue 18, part 4) ----------------------
#: The corridor's walls stand this far either side of the robot (m): on a boundary of the
#: 5 cm cells, where a grid splits a wall's returns worst.
WALL_X_M = 0.40
#: The range noise of the ``robot`` profile (m), and what the median over 5 beams in front of
#: the controller leaves of it: the median of 5 Gaussians has a standard deviation of about
#: 0.536 sigma.
NOISE_M = 0.03
FILTERED_M = 0.536 * NOISE_M


def _corridor_narrowing(plus: PlusParams, scans: int, seed: int) -> float:
    """How much narrower than its true half-width the memory reads a corridor (m): a static
    robot between two walls, ``scans`` noisy scans of 720 beams over 270 degrees, median-filtered
    as the tuned variant does; the nearest remembered point beside the robot (within 1 m
    along the walls) against the wall's true distance."""
    from nfdrive.control.scan_filter import ScanFilterParams, filter_scan
    from nfdrive.sim.sensor import RangeSensor
    from nfdrive.sim.world import World

    x = WALL_X_M
    world = World(segments=np.array([[-x, -3.0, -x, 3.0], [x, -3.0, x, 3.0]]))
    sensor = RangeSensor(
        beams=720, fov_rad=math.radians(270), range_max_m=10.0, noise_std_m=NOISE_M, seed=seed
    )
    controller = PlanarPlusController(PlanarParams(), ROBOT, plus)
    pose = Pose2D(0.0, 0.0, 0.5 * math.pi)
    points = np.zeros((0, 2))
    for tick in range(scans):
        now_ns = tick * 50_000_000
        scan = filter_scan(sensor.scan(world, pose, now_ns), 0.25, ScanFilterParams(median_beams=2))
        points = controller._remember(PlanarObservation(now_ns, pose, now_ns, scan), now_ns)
    beside = points[np.abs(points[:, 1]) < 1.0]
    return x - float(np.min(np.abs(beside[:, 0])))


def test_the_mean_memory_reads_a_noisy_corridor_at_its_width_the_newest_point_does_not() -> None:
    # 40 scans (2 s at 20 Hz). The newest point of each cell: over the scans the cells in front
    # of a wall collect the returns that fell farthest short, the extreme of some 12000
    # filtered returns, about 3.5 sigma: the corridor reads more than 4.5 cm narrower a side.
    # The mean (at most 20 returns a cell, each return joining the nearest mean): a cell mean
    # of 20 returns has a standard error of sigma / sqrt(20); the nearest of some 60 such means
    # along the walls lies within 3 of them, and a cell whose mean is split from its
    # neighbour's along the beam is at worst the half-normal mean, 0.8 sigma, short: within
    # 0.8 sigma + 3 sigma / sqrt(20) = 2.4 cm.
    bound_m = 0.8 * FILTERED_M + 3.0 * FILTERED_M / math.sqrt(20.0)
    mean = PlusParams(memory_mean_n=20, memory_cell_m=0.07, clear_tolerance_m=0.03)
    for seed in range(3):
        assert _corridor_narrowing(PlusParams(), 40, seed) > 4.5e-2
        assert _corridor_narrowing(mean, 40, seed) < bound_m


def test_the_mean_memory_takes_a_wall_that_stepped_nearer_at_once() -> None:
    # The world may change: a return far (more than memory_restart_m) from every remembered
    # mean around it starts its own, so an obstacle that steps 0.2 m in front of what was seen
    # is there on its first scan, not averaged in over 20.
    plus = PlusParams(memory_mean_n=20, memory_cell_m=0.07)
    controller = PlanarPlusController(PlanarParams(), ROBOT, plus)
    angles = np.linspace(-0.5, 0.5, 101)
    pose = Pose2D(0.0, 0.0, 0.0)
    for tick, wall_m in enumerate([2.0] * 10 + [1.8]):
        obs = PlanarObservation(
            tick, pose, tick, RangeScan(tick, angles, wall_m / np.cos(angles), 30.0)
        )
        points = controller._remember(obs, tick)
    assert float(np.min(points[:, 0])) == pytest.approx(1.8, abs=0.01)


def test_a_remembered_point_the_scan_sees_past_is_forgotten() -> None:
    # A return at 1 m that later scans see 3 m past: with clear_tolerance_m it is gone after
    # one scan; without, remembered for memory_s, as before.
    angles = np.linspace(-0.5, 0.5, 101)
    pose = Pose2D(0.0, 0.0, 0.0)
    far = np.full(angles.size, 4.0)
    near = far.copy()
    near[50] = 1.0
    kept = []
    for tolerance in (0.0, 0.03):
        controller = PlanarPlusController(
            PlanarParams(), ROBOT, PlusParams(clear_tolerance_m=tolerance)
        )
        for tick, ranges in enumerate((near, far)):
            obs = PlanarObservation(tick, pose, tick, RangeScan(tick, angles, ranges, 30.0))
            points = controller._remember(obs, tick)
        kept.append(bool(np.any(np.hypot(points[:, 0], points[:, 1]) < 2.0)))
    assert kept == [True, False]


def test_a_post_edge_is_not_cleared_by_the_beam_that_grazes_past_it() -> None:
    # The beam beside a post's edge sees past the point at the edge: the beams within
    # clear_width_m of it include the post's, so it stays (cells of 1 mm: every point its own).
    angles = np.linspace(-0.5, 0.5, 201)
    ranges = np.where(angles < 0.0, 1.0, 4.0)
    ranges.setflags(write=False)
    plus = PlusParams(clear_tolerance_m=0.03, memory_cell_m=0.001)
    controller = PlanarPlusController(PlanarParams(), ROBOT, plus)
    first = PlanarObservation(0, Pose2D(0.0, 0.0, 0.0), 0, RangeScan(0, angles, ranges, 30.0))
    near = controller._remember(first, 0)
    near = near[np.hypot(near[:, 0], near[:, 1]) < 2.0]
    edge = near[np.argmax(np.arctan2(near[:, 1], near[:, 0]))]
    # Turned by half a beam: the edge point lies halfway between a beam on the post and the
    # first beam past it (4 m, far beyond the tolerance).
    turned = Pose2D(0.0, 0.0, -0.5 * float(angles[1] - angles[0]))
    later = PlanarObservation(1, turned, 1, RangeScan(1, angles, ranges, 30.0))
    after = controller._remember(later, 1)
    assert np.any(np.all(after == edge, axis=1))


def test_plus_escapes_a_u_trap_only_with_the_visit_memory() -> None:
    ref = ArenaRef("generated:3:2", 2)  # the trap
    with_memory = run_job(Job(ref, Case("plus", 270.0, 1.0), 0, default_robot_path()))
    assert with_memory["arena"].startswith("gen-trap")
    assert with_memory["outcome"] == "reached"
    without = Case("plus:visit_gain=0", 270.0, 1.0)
    assert run_job(Job(ref, without, 0, default_robot_path()))["outcome"] != "reached"


#: BARN's world 224 (copied unchanged): at 2 m/s the tuned variant of issue 18 met a cylinder
#: with its side on a curve, 1 s after a re-scan turn, while the free travel along its heading
#: was long (docs/benchmark.md, "Under real sensing, part 2").
WORLD_224 = Path(__file__).resolve().parent / "data" / "barn_world_224.json"


def test_braking_looks_along_the_arc_so_a_curve_at_2_mps_misses_the_cylinder() -> None:
    ref = ArenaRef(str(WORLD_224), 0)
    tuned = "plus:narrow_margin_m=0.03+filter:median_beams=2+recover"
    run = run_job(Job(ref, Case(tuned, 270.0, 2.0, "ideal"), 0, default_robot_path()))
    assert run["outcome"] == "reached"
    assert run["success"]
    assert run["min_clearance_m"] > 0.0


def test_the_arc_check_slows_a_turn_towards_a_post_the_heading_does_not_see() -> None:
    # A post 1.2 m ahead and 0.55 m to the left: straight ahead the disk passes it 0.45 m
    # off its edge, free for the whole horizon; a left turn at 1 rad/s, braking from the
    # horizon's speed at 1 m/s^2, passes (1.10, 0.40) 1.2 m on: 0.18 m from its centre.
    robot = RobotSpec(0.25, 2.0, 4.0, 2.0, 8.0)
    params = PlanarParams(cruise_speed_mps=2.0, inflation_m=0.05)
    controller = PlanarPlusController(params, robot, PlusParams(brake_decel_mps2=1.0))
    angles = np.linspace(-0.75 * math.pi, 0.75 * math.pi, 1081)
    post_x, post_y, post_r = 1.2, 0.55, 0.1
    # Range to a circle along each beam (inf where the beam misses it).
    along = post_x * np.cos(angles) + post_y * np.sin(angles)
    miss2 = post_x**2 + post_y**2 - along**2
    ranges = np.where(
        (miss2 < post_r**2) & (along > 0), along - np.sqrt(np.maximum(post_r**2 - miss2, 0)), np.inf
    )
    controller.update(
        _observation(Pose2D(0.0, 0.0, 0.0), ranges, angles), Goal2D(9, 0, 0.5), 0, 0.02
    )
    straight = controller._limit_speed(0.0, 2.0, 0.0)
    turning = controller._limit_speed(0.0, 2.0, 1.0)
    assert straight == pytest.approx(math.sqrt(2.0 * 1.0 * (2.0 - 0.05)))  # the horizon's
    assert turning < straight
    # The path it brakes along at that speed ends clear of the post.
    assert controller._arc_is_free(0.0, turning, 1.0)
    assert not controller._arc_is_free(0.0, straight, 1.0)


# -- coarse sectors: the memory carves each arc down to its obstacle (issue 18, part 3) --------
def _sector_scan(ranges: list[float], width_deg: float = 5.0) -> RangeScan:
    """Sectors of ``width_deg`` centred on the heading, one per range, in increasing angle."""
    n = len(ranges)
    angles = (np.arange(n, dtype=np.float64) - 0.5 * (n - 1)) * math.radians(width_deg)
    widths = np.full(n, math.radians(width_deg))
    return RangeScan(0, angles, np.array(ranges), 30.0, widths_rad=widths)


def test_a_later_sector_that_sees_past_a_point_of_an_arc_clears_it() -> None:
    from nfdrive.control.planar_plus import FreeWedges

    # One sector straight ahead saw its nearest return at 2 m: the memory holds the arc.
    wedges = FreeWedges.of_scan(_sector_scan([2.0]), 0.0, 0.0, 0.0)
    on_arc = np.array([[2.0, 0.0], [2.0 * math.cos(0.04), 2.0 * math.sin(0.04)]])
    in_front = np.array([[1.5, 0.0], [1.0, 0.04]])
    beside = np.array([[1.0, 0.5]])  # outside the 5 degrees
    covered = wedges.covers(np.vstack([on_arc, in_front, beside]), 0.05)
    assert covered.tolist() == [False, False, True, True, False]
    # Nothing seen: free up to the sensor's range.
    assert FreeWedges.of_scan(_sector_scan([math.inf]), 0, 0, 0).covers(in_front, 0.05).all()


def test_the_arc_of_a_sector_shrinks_to_its_obstacle_as_the_robot_turns() -> None:
    # A post 2 m ahead, seen as one 5-degree sector: the memory holds its arc, 17 cm at 2 m
    # (on a 1 cm grid, so that no two of its points merge). Then the robot turns by 4
    # degrees: the post is in the sector from -3.5 to 1.5 degrees (world frame), and the one
    # from 1.5 to 6.5 degrees sees nothing. One vote clears (the geometry alone; the next
    # test counts the votes).
    plus = PlusParams(memory_cell_m=0.01, carve_votes=1)
    controller = PlanarPlusController(PlanarParams(), ROBOT, plus)
    goal = Goal2D(10.0, 0.0, 0.5)
    first = _sector_scan([math.inf, 2.0, math.inf])
    controller.update(PlanarObservation(0, Pose2D(0, 0, 0), 0, first), goal, 0, 0.05)
    bearings = np.degrees(np.arctan2(controller._points[:, 1], controller._points[:, 0]))
    assert bearings.min() < -2.4  # the whole arc
    assert bearings.max() > 2.4
    turned = Pose2D(0.0, 0.0, math.radians(4.0))
    scan = _sector_scan([2.0, math.inf, math.inf])
    controller.update(PlanarObservation(10**8, turned, 10**8, scan), goal, 10**8, 0.05)
    kept = np.degrees(np.arctan2(controller._points[:, 1], controller._points[:, 0]))
    # Left: where both readings allow the post, the 4 degrees both arcs share (edges kept);
    # the arc's part the turned sector saw past, and the new arc's part the first scan saw
    # past, are gone.
    assert kept.size > 0
    assert kept.min() > -2.5 - 1e-6
    assert kept.max() < 1.5 + 1e-6
    ranges = np.hypot(controller._points[:, 0], controller._points[:, 1])
    assert ranges == pytest.approx(np.full(ranges.size, 2.0))


def test_one_scan_that_claims_free_space_does_not_clear_a_post_two_do() -> None:
    # A post 2 m ahead in one sector; then a scan whose sector reads nothing there (the return
    # dropped by a filter, or lost): the post stays. Seen past by two scans, it goes (the
    # default: two votes, the history taking a scan every 0.1 s).
    controller = PlanarPlusController(PlanarParams(), ROBOT)
    goal = Goal2D(10.0, 0.0, 0.5)
    post = _sector_scan([math.inf, 2.0, math.inf])
    empty = _sector_scan([math.inf, math.inf, math.inf])
    pose = Pose2D(0.0, 0.0, 0.0)
    controller.update(PlanarObservation(0, pose, 0, post), goal, 0, 0.05)
    count = controller._points.shape[0]
    for tick, scan in enumerate((post, empty), start=1):  # one vote against the post
        now_ns = tick * 3 * 10**8
        controller.update(PlanarObservation(now_ns, pose, now_ns, scan), goal, now_ns, 0.05)
    assert controller._points.shape[0] == count
    now_ns = 9 * 10**8  # a second scan that sees past it
    controller.update(PlanarObservation(now_ns, pose, now_ns, empty), goal, now_ns, 0.05)
    assert controller._points.shape[0] == 0


def test_a_post_that_steps_into_space_seen_free_is_back_after_one_scan() -> None:
    # Three scans see nothing ahead; then a post (a person stepping in) 1 m ahead. The history
    # says that space is free, so the first scan of the post is cleared like a false echo;
    # the second confirms the first, and the post stays, blocking the way.
    controller = PlanarPlusController(PlanarParams(), ROBOT)
    goal = Goal2D(10.0, 0.0, 0.5)
    empty = _sector_scan([math.inf, math.inf, math.inf])
    post = _sector_scan([math.inf, 1.0, math.inf])
    pose = Pose2D(0.0, 0.0, 0.0)
    ahead = int(np.argmin(np.abs(controller.directions_rad)))
    tick_ns = 10**8
    for k, scan in enumerate((empty, empty, empty, post, post)):
        controller.update(
            PlanarObservation(k * tick_ns, pose, k * tick_ns, scan), goal, k * tick_ns, 0.05
        )
        if k == 3:  # one scan: not believed
            assert controller._points.shape[0] == 0
    assert controller._points.shape[0] > 0
    assert controller.free_m[ahead] == pytest.approx(1.0 - ROBOT.radius_m, abs=0.01)


def test_a_reading_a_few_centimetres_short_of_the_history_is_no_change_of_the_world() -> None:
    # The history saw the post at 1.2 m; two scans now read it 0.1 m nearer (range noise,
    # the sector's nearest beam): not a newcomer, so the new arc is cleared as before and the
    # memory keeps the post where the history and the new scans agree it can be.
    controller = PlanarPlusController(PlanarParams(), ROBOT)
    goal = Goal2D(10.0, 0.0, 0.5)
    pose = Pose2D(0.0, 0.0, 0.0)
    tick_ns = 10**8
    for k, middle in enumerate((1.2, 1.2, 1.2, 1.1, 1.1)):
        scan = _sector_scan([math.inf, middle, math.inf])
        controller.update(
            PlanarObservation(k * tick_ns, pose, k * tick_ns, scan), goal, k * tick_ns, 0.05
        )
    ranges = np.hypot(controller._points[:, 0], controller._points[:, 1])
    assert ranges.size > 0
    assert ranges.min() > 1.15


def test_rays_are_never_carved() -> None:
    # The same ray scans with and without carving: the same memory, bit for bit.
    angles = np.linspace(-0.75 * math.pi, 0.75 * math.pi, 271)
    goal = Goal2D(10.0, 0.0, 0.5)
    results = []
    for carve in (0, 8):
        controller = PlanarPlusController(PlanarParams(), ROBOT, PlusParams(carve_scans=carve))
        for tick, x in enumerate((0.0, 0.3, 0.6)):
            ranges = np.where(np.abs(angles) < 1.0, (3.0 - x) / np.cos(angles), np.inf)
            obs = _observation(Pose2D(x, 0.0, 0.05 * tick), ranges, angles)
            controller.update(obs, goal, tick * 10**8, 0.05)
        results.append((controller._points.copy(), controller.free_m.copy()))
    assert np.array_equal(results[0][0], results[1][0])
    assert np.array_equal(results[0][1], results[1][1])


def _sector_gap_arena(path: Path) -> Path:
    """A row of posts (radius 0.1 m, 0.35 m apart) across the way 3 m ahead, 16 m long, with
    one gap of 0.64 m between post surfaces on the straight line: wide enough for the
    controller's inflated disk (0.6 m), and seen through 5-degree sectors at 3 m each sector
    is 26 cm of arc."""
    posts, y = [], 0.42
    while y < 8.0:
        posts += [y, -y]
        y = round(y + 0.35, 3)
    lines = ['name = "sector-gap"', "timeout_s = 30.0"]
    lines += ["[start]", "x_m = 0.0", "y_m = 0.0", "yaw_rad = 0.0"]
    lines += ["[goal]", "x_m = 6.0", "y_m = 0.0", "tolerance_m = 0.5"]
    for y in sorted(posts):
        lines += ["[[circle]]", "x_m = 3.0", f"y_m = {y}", "radius_m = 0.1"]
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path


def test_a_sector_sensed_robot_passes_the_gap_its_whole_arcs_close(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from nfdrive.sim import realism

    # OBSTACLE_DISTANCE's sectors and nothing else (no noise, no faults, a perfect pose), so
    # that what is measured is the arc alone.
    coarse = realism.RealismProfile(
        0.0, realism.RealismConfig(sectors=realism.Sectors(72, 5.0, 0.01))
    )
    monkeypatch.setitem(realism.PROFILES, "coarse", coarse)
    ref = ArenaRef(str(_sector_gap_arena(tmp_path / "gap.toml")))

    def run(planner: str) -> dict[str, object]:
        return run_job(Job(ref, Case(planner, 270.0, 0.5, "coarse"), 0, default_robot_path()))

    carved = run("plus")
    assert carved["outcome"] == "reached"
    assert carved["success"]
    clearance = carved["min_clearance_m"]
    assert isinstance(clearance, float)
    assert clearance > 0.0
    # Every arc kept whole (the memory before carving): the gap is a wall until the robot
    # stands in it, and the run times out in front of the row.
    assert run("plus:carve_scans=0")["outcome"] == "timeout"
