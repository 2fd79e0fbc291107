"""Time the arm controller's tick and its parts (kinematics, distances, field)::

    python tools/bench_arm.py [--obstacles 10] [--repeats 300]

The scene is the figure 8 start with ``--obstacles`` obstacles (spheres, boxes and capsules in
turn) scattered in front of the arm, none touching it; the medians are printed in ms.
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable

import numpy as np

from nfdrive.control import ArmController, ArmControlParams
from nfdrive.field import neural_gas_sphere
from nfdrive.interfaces import ArmGoal, ArmObservation
from nfdrive.kinematics import (
    IIWA14,
    Obstacles,
    branch_of,
    forward_kinematics,
    inverse_kinematics,
    link_clearances,
)
from nfdrive.sim.arm import FIGURE8


def median_ms(fn: Callable[[], object], repeats: int) -> float:
    """Median wall time of ``fn`` over ``repeats`` calls, ms (perf_counter)."""
    fn()
    times = []
    for _ in range(repeats):
        start = time.perf_counter_ns()
        fn()
        times.append(time.perf_counter_ns() - start)
    return statistics.median(times) * 1e-6


def scene(count: int) -> Obstacles:
    """``count`` obstacles ahead of the arm, kinds in turn."""
    rng = np.random.default_rng(0)
    spheres, boxes, capsules = [], [], []
    for k in range(count):
        x, y, z = rng.uniform([0.7, -0.6, 0.0], [1.0, 0.6, 0.8])
        if k % 3 == 0:
            spheres.append((x, y, z, 0.05))
        elif k % 3 == 1:
            boxes.append((x, y, z, 0.05, 0.05, 0.05))
        else:
            capsules.append((x, y, z, x, y + 0.1, z, 0.03))
    return Obstacles.make(spheres=spheres, boxes=boxes, capsules=capsules)


def main() -> None:
    """Print the timings."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--obstacles", type=int, default=10)
    parser.add_argument("--repeats", type=int, default=300)
    args = parser.parse_args()
    model = IIWA14
    obstacles = scene(args.obstacles)
    q0 = FIGURE8.start_rad
    controller = ArmController(ArmControlParams(), model)
    goal_x, goal_y, goal_z = FIGURE8.goal_m
    goal = ArmGoal(goal_x, goal_y, goal_z, 0.01)
    obs = ArmObservation(0, q0, 0, obstacles)
    pose = forward_kinematics(model, q0)
    n = controller.params.neurons
    positions = pose.position_m + 0.01 * controller.codebook
    positions = np.concatenate([positions, positions[:2]])
    branch = branch_of(q0)
    sol = inverse_kinematics(model, positions, pose.rotation, pose.arm_angle_rad, branch)

    t0 = time.perf_counter()
    neural_gas_sphere()
    print(f"neural gas, 114 neurons: {(time.perf_counter() - t0) * 1e3:.0f} ms (once per process)")
    r = args.repeats
    tick = median_ms(lambda: controller.update(obs, goal, 0, 0.01), r)
    # Worst case: every obstacle within the influence distance, none skipped.
    every = ArmController(ArmControlParams(influence_m=10.0), model)
    tick_all = median_ms(lambda: every.update(obs, goal, 0, 0.01), r)
    ik = median_ms(
        lambda: inverse_kinematics(model, positions, pose.rotation, pose.arm_angle_rad, branch), r
    )
    fk = median_ms(lambda: forward_kinematics(model, q0), r)
    dist = median_ms(lambda: link_clearances(model, sol.points_m, obstacles), r)
    dist1 = median_ms(lambda: link_clearances(model, sol.points_m[:1], obstacles), r)
    field = median_ms(lambda: controller.field.step(controller._stimulus, 0.01), r)
    print(f"tick ({n} neurons, {obstacles.count} obstacles): {tick:.3f} ms median")
    print(f"tick, no obstacle skipped as irrelevant: {tick_all:.3f} ms median")
    print(f"  inverse kinematics, {n + 2} poses: {ik:.3f} ms ({ik / (n + 2) * 1e3:.1f} us/pose)")
    print(f"  forward kinematics, 1 configuration: {fk:.3f} ms")
    print(f"  distances, {n + 2} configurations: {dist:.3f} ms; 1 configuration: {dist1:.3f} ms")
    print(f"  field step: {field:.3f} ms")


if __name__ == "__main__":
    main()
