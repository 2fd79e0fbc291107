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
