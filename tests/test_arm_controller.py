"""The arm controller on the simulated arm: reaching, avoiding, refusing, staying in limits."""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
import pytest

from nfdrive import compiled
from nfdrive.bench import reference_kinematics
from nfdrive.compiled import Kernels
from nfdrive.control import ArmController, ArmControlParams, ArmMode, ArmOutput
from nfdrive.drivers.base import DriverContext
from nfdrive.errors import ConfigError, DriverOperationError
from nfdrive.interfaces import ArmGoal, JointCommand
from nfdrive.kinematics import IIWA14, forward_kinematics
from nfdrive.sim.arm import FIGURE8, SimArmConfig, SimArmDriver

PERIOD_S = 0.01
PERIOD_NS = 10_000_000


@dataclass
class Run:
    out: ArmOutput
    joints: np.ndarray
    flange: np.ndarray
    elbow_z: np.ndarray
    clearance: np.ndarray
    collided: bool


def drive(
    config: SimArmConfig,
    goal: ArmGoal | None = None,
    ticks: int = 1500,
    kernels: Kernels | str | None = "default",
) -> Run:
    """The controller on the simulated arm at 100 Hz until it stops moving (on ``kernels``
    if given: None for numpy alone)."""
    driver = SimArmDriver(config)
    controller = ArmController(ArmControlParams(), driver.model)
    if not isinstance(kernels, str):
        controller.use_kernels(kernels)
    goal = goal if goal is not None else driver.suggested_goal()
    joints, clearance = [], []
    with driver:
        driver.configure()
        driver.activate()
        for k in range(ticks):
            obs = driver.read(k * PERIOD_NS)
            joints.append(obs.positions_rad)
            out = controller.update(obs, goal, k * PERIOD_NS, PERIOD_S)
            clearance.append(out.min_clearance_m)
            if out.mode is not ArmMode.MOVING or obs.collided:
                break
            driver.write(out.command)
        collided = driver.collided
    q = np.array(joints)
    points = forward_kinematics(driver.model, q).points_m
    return Run(out, q, points[:, 4], points[:, 2, 2], np.array(clearance), collided)


def check_limits(run: Run) -> None:
    model = IIWA14
    assert (np.abs(run.joints) <= model.limits).all()
    speed = np.abs(np.diff(run.joints, axis=0)) / PERIOD_S
    assert (speed <= model.velocity_limits * (1 + 1e-9)).all()


def test_figure_8_reaches_the_target_over_the_obstacle_with_the_elbow_up() -> None:
    run = drive(FIGURE8)
    assert run.out.mode is ArmMode.REACHED, run.out.reason
    assert not run.collided
    assert run.clearance.min() > 0.02  # the margin kept around the links
    assert run.elbow_z.max() > run.elbow_z[0] + 0.05
    # The way over: the flange rises well above the ball on its way to the target.
    assert run.flange[:, 2].max() > FIGURE8.spheres[2] + FIGURE8.spheres[3] + 0.15
    check_limits(run)


def test_free_space_reaching_follows_a_straight_line() -> None:
    free = replace(FIGURE8, spheres=())
    run = drive(free)
    assert run.out.mode is ArmMode.REACHED
    start, goal = run.flange[0], np.array(free.goal_m)
    axis = (goal - start) / np.linalg.norm(goal - start)
    off_line = np.linalg.norm(np.cross(run.flange - start, axis), axis=1)
    assert off_line.max() < 1e-3
    # Straight at a steady pace: about v' sigma(u_w) of the way, every tick.
    assert len(run.flange) * PERIOD_S < 1.5 * np.linalg.norm(goal - start) / 0.2
    check_limits(run)


def test_a_stretched_arm_steps_on_slowly_near_the_elbow_singularity() -> None:
    # Where a joint fault stopped the arm in fig. 8's scene (seen in the CAN recovery test):
    # the elbow nearly straight (q4 8.8 deg), the wrist at the edge of its reach. A 1.9 mm step
    # to the goal asks 3.2 times the joints' velocity limits, and near the singularity the
    # joint motion grows as the step's square root: three shrinks by the ratio (3.2, 1.8, 1.3,
    # 1.16) were not enough, and the controller held the arm for good ("no solution").
    stretched = (30.7588, 69.5185, 133.5671, 8.7951, 44.6421, -104.3424, 24.2301)
    run = drive(replace(FIGURE8, start_deg=stretched))
    assert run.out.mode is ArmMode.REACHED, run.out
    assert not run.collided
    check_limits(run)


def test_the_orientation_is_held() -> None:
    run = drive(FIGURE8)
    rotations = forward_kinematics(IIWA14, run.joints).rotation
    np.testing.assert_allclose(rotations, np.broadcast_to(rotations[0], rotations.shape), atol=1e-9)


def test_an_unreachable_goal_is_refused_with_a_reason() -> None:
    run = drive(FIGURE8, ArmGoal(1.5, 0.0, 0.4, 0.01))
    assert run.out.mode is ArmMode.UNREACHABLE
    assert "out of reach" in run.out.reason
    np.testing.assert_array_equal(run.out.command.positions_rad, run.joints[0])


def test_a_goal_inside_an_obstacle_is_refused_with_a_reason() -> None:
    x, y, z, _ = FIGURE8.spheres
    run = drive(FIGURE8, ArmGoal(x, y, z, 0.01))
    assert run.out.mode is ArmMode.GOAL_IN_OBSTACLE
    assert "inside an obstacle" in run.out.reason


def test_a_caged_hand_stops_without_contact() -> None:
    # Floor and four walls around the hand, open only upwards: away from the goal below.
    cage = (
        (0.40, -0.50, 0.290, 0.12, 0.12, 0.010),
        (0.51, -0.50, 0.365, 0.01, 0.12, 0.065),
        (0.29, -0.50, 0.365, 0.01, 0.12, 0.065),
        (0.40, -0.39, 0.365, 0.12, 0.01, 0.065),
        (0.40, -0.61, 0.365, 0.12, 0.01, 0.065),
    )
    caged = replace(
        FIGURE8, spheres=(), boxes=tuple(v for box in cage for v in box), goal_m=(0.55, -0.45, 0.2)
    )
    run = drive(caged, ticks=300)
    assert run.out.mode is ArmMode.COLLAPSED
    assert "collapsed" in run.out.reason
    assert not run.collided
    np.testing.assert_array_equal(run.out.command.positions_rad, run.joints[-1])


def test_the_simulated_arm_refuses_targets_beyond_its_limits_and_detects_contact() -> None:
    with SimArmDriver(FIGURE8) as driver:
        driver.configure()
        driver.activate()
        start = driver.read(0).positions_rad
        beyond = start.copy()
        beyond[1] = np.radians(125.0)
        with pytest.raises(DriverOperationError, match="beyond the limits"):
            driver.write(JointCommand(beyond))
    with SimArmDriver(FIGURE8) as driver:
        driver.configure()
        driver.activate()
        driver.read(0)
        # Swing joint 2 forwards and down: the arm sweeps into the ball in front.
        target = driver.read(0).positions_rad.copy()
        target[1] = np.radians(110.0)
        driver.write(JointCommand(target))
        obs = None
        for k in range(1, 300):
            obs = driver.read(k * PERIOD_NS)
            if obs.collided:
                break
        assert obs is not None
        assert obs.collided
        assert driver.read(400 * PERIOD_NS).positions_rad.tolist() == obs.positions_rad.tolist()


def test_a_start_inside_an_obstacle_is_a_config_error() -> None:
    bad = replace(FIGURE8, spheres=(0.0, 0.0, 0.6, 0.2))
    with pytest.raises(ConfigError, match="free of obstacles"):
        SimArmDriver.check_config(bad, DriverContext(10_000_000))
    with pytest.raises(ValueError, match="groups of 4"):
        replace(FIGURE8, spheres=(1.0, 2.0))


def test_skipping_far_obstacles_changes_nothing(monkeypatch: pytest.MonkeyPatch) -> None:
    # Far obstacles around the scene, plus the figure 8 ball that matters.
    scene = replace(
        FIGURE8,
        boxes=(1.0, 0.8, 0.3, 0.05, 0.05, 0.05, -0.6, 0.5, 0.9, 0.1, 0.1, 0.1),
        capsules=(0.9, -0.8, 0.1, 0.9, -0.8, 0.9, 0.04),
    )

    def stimuli() -> list[np.ndarray]:
        driver = SimArmDriver(scene)
        controller = ArmController(ArmControlParams(), driver.model)
        out = []
        driver.configure()
        driver.activate()
        for k in range(120):
            goal = driver.suggested_goal()
            result = controller.update(driver.read(k * PERIOD_NS), goal, 0, PERIOD_S)
            out.append(np.concatenate([result.stimulus, result.arm_angle_stimulus]))
            driver.write(result.command)
        return out

    skipping = stimuli()
    monkeypatch.setattr(
        ArmController, "_relevant", lambda self, *args: np.ones(scene.obstacles.count, bool)
    )
    every = stimuli()
    np.testing.assert_array_equal(np.array(skipping), np.array(every))


def test_figure_8_on_the_fast_kinematics_is_the_run_on_the_reference_kinematics() -> None:
    """Issue 17's kinematics reorder floating-point operations: the fig. 8 run is the same run,
    tick for tick, with joint targets within 1e-10 rad (the largest difference seen is 7e-15:
    per-tick rounding that never grows into a different decision; 1e-10 rad moves the flange
    by 0.1 nm)."""
    fast = drive(FIGURE8)
    with reference_kinematics():  # the reference's three functions in the controller's module
        before = drive(FIGURE8)
    assert fast.out.mode is before.out.mode is ArmMode.REACHED
    assert fast.joints.shape == before.joints.shape  # the same number of ticks
    np.testing.assert_allclose(fast.joints, before.joints, rtol=0.0, atol=1e-10)
    np.testing.assert_allclose(fast.clearance, before.clearance, rtol=0.0, atol=1e-10)


@pytest.mark.skipif(compiled.kernels() is None, reason="numba is not installed")
def test_figure_8_on_the_compiled_kernels_is_the_numpy_run_bit_for_bit() -> None:
    """The compiled kinematics, clearances and field steps do numpy's operations in numpy's
    order: the fig. 8 run is the same run to the last bit, tick for tick."""
    compiled_run = drive(FIGURE8)
    numpy_run = drive(FIGURE8, kernels=None)
    assert compiled_run.out.mode is numpy_run.out.mode is ArmMode.REACHED
    np.testing.assert_array_equal(compiled_run.joints, numpy_run.joints)
    np.testing.assert_array_equal(compiled_run.clearance, numpy_run.clearance)
    np.testing.assert_array_equal(compiled_run.out.activation, numpy_run.out.activation)
