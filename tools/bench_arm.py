"""Time the arm controller's tick and its parts (kinematics, distances, field)::

    python tools/bench_arm.py [--obstacles 10] [--rounds 60]

The scene is the figure 8 start with ``--obstacles`` obstacles (spheres, boxes and capsules in
turn) scattered in front of the arm, none touching it (``nfdrive.bench.arm_scene``). Each case
is timed side by side with its baseline from before issue 17 (the reference kinematics of
``nfdrive.kinematics.reference``), interleaved in rounds of five calls each, so that the ratios
hold on a loaded machine; the medians are printed in us.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from nfdrive.bench import Comparison, arm_comparisons, arm_scene, compare, reference_kinematics
from nfdrive.control import ArmController, ArmControlParams
from nfdrive.field import neural_gas_sphere
from nfdrive.interfaces import ArmGoal, ArmObservation
from nfdrive.kinematics import (
    IIWA14,
    branch_of,
    forward_kinematics,
    inverse_kinematics,
    link_clearances,
)
from nfdrive.kinematics.reference import reference_link_clearances
from nfdrive.sim.arm import FIGURE8


def show(row: Comparison) -> None:
    """One line: the case, its median, the baseline's and the ratio."""
    print(
        f"{row.case}: {row.case_us['median_us']:.1f} us median "
        f"(p99 {row.case_us['p99_us']:.1f}); {row.baseline} {row.baseline_us['median_us']:.1f} us"
        f": {row.ratio:.2f}x"
    )


def main() -> None:
    """Print the timings."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--obstacles", type=int, default=10)
    parser.add_argument("--rounds", type=int, default=60)
    args = parser.parse_args()
    model = IIWA14
    scene = arm_scene(args.obstacles)
    t0 = time.perf_counter()
    neural_gas_sphere()
    print(f"neural gas, 114 neurons: {(time.perf_counter() - t0) * 1e3:.0f} ms (once per process)")
    for row in arm_comparisons(args.rounds, args.obstacles):
        show(row)

    # Worst case: every obstacle within the influence distance, none skipped.
    x_m, y_m, z_m = FIGURE8.goal_m
    goal = ArmGoal(x_m, y_m, z_m, 0.01)
    observation = ArmObservation(0, FIGURE8.start_rad, 0, scene)
    every = ArmController(ArmControlParams(influence_m=10.0), model)
    before = ArmController(ArmControlParams(influence_m=10.0), model)

    def reference_tick() -> object:
        with reference_kinematics():
            return before.update(observation, goal, 0, 0.01)

    show(
        compare(
            "tick, no obstacle skipped as irrelevant",
            lambda: every.update(observation, goal, 0, 0.01),
            "reference kinematics",
            reference_tick,
            max(3, args.rounds // 3),
        )
    )
    controller_kernels = every.kernels  # numba's, where installed: the controller's path
    pose = forward_kinematics(model, FIGURE8.start_rad)
    n = every.params.neurons
    positions = pose.position_m + 0.01 * np.concatenate([every.codebook, np.zeros((2, 3))])
    branch = branch_of(FIGURE8.start_rad)
    angle = float(pose.arm_angle_rad)
    points = inverse_kinematics(
        model, positions, pose.rotation, angle, branch, kernels=controller_kernels
    ).points_m
    show(
        compare(
            f"  distances, {n + 2} configurations, {scene.count} obstacles",
            lambda: link_clearances(model, points, scene, kernels=controller_kernels),
            "reference",
            lambda: reference_link_clearances(model, points, scene),
            max(3, args.rounds // 3),
        )
    )
    controller = ArmController(ArmControlParams(), model)
    controller.update(observation, goal, 0, 0.01)
    stimulus = controller.field.activation.copy()
    started = time.perf_counter_ns()
    for _ in range(1000):
        controller.field.step(stimulus, 0.01)
    mean_us = (time.perf_counter_ns() - started) / 1e6
    print(f"  field step ({n} neurons, dense kernel): {mean_us:.1f} us mean of 1000")


if __name__ == "__main__":
    main()
