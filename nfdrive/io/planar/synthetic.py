"""Synthetic runs of a mobile base for tests, benchmarks and examples of its log (no simulator
needed).

The robot drives a straight line from the arena's start towards its goal at constant speed; the
field has a Gaussian bump towards the goal, the scan sees a wall. Everything is deterministic
for a seed.
"""

from __future__ import annotations

import math
from collections.abc import Iterator

import numpy as np

from nfdrive.interfaces import Goal2D, Pose2D, RangeScan, VelocityCommand, WorldGeometry
from nfdrive.io.messages import ClockKind
from nfdrive.io.planar.records import RunHeader, TickRecord
from nfdrive.io.planar.schemas import Mode

__all__ = ["synthetic_header", "synthetic_ticks"]

_NS_PER_S = 1_000_000_000


def synthetic_header(
    *,
    neurons: int = 360,
    rate_hz: float = 100.0,
    range_max_m: float = 2.0,
    robot_radius_m: float = 0.2,
    start_stamp_ns: int = 0,
    clock: ClockKind = ClockKind.VIRTUAL,
    seed: int | None = 7,
) -> RunHeader:
    """A header for an arena 10 m wide: start (0, 0) heading +x, goal (5, 0), a few obstacles."""
    arena = WorldGeometry(
        name="synthetic",
        circles=np.array([[2.0, 1.0, 0.3], [3.5, -1.2, 0.4]]),
        polygons=(np.array([[6.0, -1.0], [7.0, -1.0], [7.0, 1.0], [6.0, 1.0]]),),
        segments=np.array([[-1.0, -2.0, 8.0, -2.0], [-1.0, 2.0, 8.0, 2.0]]),
        start=Pose2D(0.0, 0.0, 0.0),
        goal=Goal2D(5.0, 0.0, 0.25),
    )
    return RunHeader(
        robot_id="synthetic-1",
        rate_hz=rate_hz,
        clock=clock,
        seed=seed,
        config_toml='[robot]\nid = "synthetic-1"\n',
        robot_radius_m=robot_radius_m,
        range_max_m=range_max_m,
        directions_rad=np.linspace(-math.pi, math.pi, neurons, endpoint=False),
        arena=arena,
        start_stamp_ns=start_stamp_ns,
    )


def synthetic_ticks(
    header: RunHeader,
    count: int,
    *,
    beams: int = 360,
    speed_mps: float = 0.5,
    collapsed: range = range(0),
    seed: int = 0,
) -> Iterator[TickRecord]:
    """``count`` ticks of a straight drive to the goal; ticks in ``collapsed`` have no peak.

    The mode turns ``reached`` once the goal is within tolerance; the wall at y = -2 m gives
    the scan its closest hit.
    """
    rng = np.random.default_rng(seed)
    period_ns = round(_NS_PER_S / header.rate_hz)
    directions = header.directions_rad
    angles = np.linspace(-math.pi, math.pi, beams, endpoint=False)
    goal = header.arena.goal
    x_m = header.arena.start.x_m
    y_m = header.arena.start.y_m
    step_m = speed_mps / header.rate_hz
    for tick in range(count):
        stamp = header.start_stamp_ns + tick * period_ns
        distance = math.hypot(goal.x_m - x_m, goal.y_m - y_m)
        reached = distance <= goal.tolerance_m
        is_collapsed = tick in collapsed
        # Distance to the wall y = -2 m along each beam (heading +x), inf beyond the range.
        with np.errstate(divide="ignore", invalid="ignore"):
            ranges = np.where(np.sin(angles) < 0, (y_m + 2.0) / -np.sin(angles), np.inf)
        ranges[ranges > header.range_max_m] = np.inf
        activation = (
            np.exp(-0.5 * (directions / 0.2) ** 2)
            - 0.2
            + 0.01 * rng.standard_normal(len(directions))
        )
        if is_collapsed:
            activation = activation - 1.5
        stimulus = rng.random(len(directions))
        moving = not reached and not is_collapsed
        command = VelocityCommand(speed_mps if moving else 0.0, 0.0)
        if reached:
            mode = Mode.REACHED
        elif is_collapsed:
            mode = Mode.COLLAPSED
        else:
            mode = Mode.MOVING
        selected = None if is_collapsed else int(np.argmax(activation))
        yield TickRecord(
            tick=tick,
            stamp_ns=stamp,
            pose=Pose2D(x_m, y_m, 0.0),
            scan=RangeScan(stamp, angles, ranges, header.range_max_m),
            goal=goal,
            activation=activation,
            stimulus=stimulus,
            selected_index=-1 if selected is None else selected,
            selected_rad=None if selected is None else float(directions[selected]),
            peak_activation=float(activation.max()),
            speed_factor=1.0 if moving else 0.0,
            mode=mode,
            command=command,
            controller_command=VelocityCommand(command.linear_mps, 0.01),
            distance_to_goal_m=distance,
            period_ns=0 if tick == 0 else period_ns + int(rng.integers(-20_000, 20_000)),
            compute_ns=int(rng.integers(50_000, 150_000)),
            overruns=0,
        )
        if moving:
            x_m += step_m
