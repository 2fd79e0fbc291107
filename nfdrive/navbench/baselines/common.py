"""What the baselines share: the controller interface of the service loop, and scan geometry."""

from __future__ import annotations

import math
from typing import Generic, TypeVar

import numpy as np

from nfdrive.control import PlanarMode, PlanarOutput, PlanarParams, VelocityLimiter
from nfdrive.field import circle_angles
from nfdrive.geometry import wrap_angle
from nfdrive.interfaces import (
    FloatArray,
    Goal2D,
    PlanarObservation,
    Pose2D,
    RobotSpec,
    VelocityCommand,
)

TuningT = TypeVar("TuningT")


def scan_points(observation: PlanarObservation, max_range_m: float = math.inf) -> FloatArray:
    """The scan's hits as ``(k, 2)`` points relative to the robot, in the robot frame
    (x forward, y left), at most ``max_range_m`` away."""
    scan = observation.scan
    keep = np.isfinite(scan.ranges_m) & (scan.ranges_m <= max_range_m)
    r = scan.ranges_m[keep]
    a = scan.angles_rad[keep]
    return np.stack([r * np.cos(a), r * np.sin(a)], axis=1)


class BaselineController(Generic[TuningT]):
    """Base of the benchmark's classical planners: the loop's controller interface.

    The service needs ``params`` (a :class:`PlanarParams`, for its parameter queries),
    ``directions_rad`` (the log header's field directions), ``reset()`` and ``update()``
    returning a :class:`PlanarOutput`. A baseline has no field: its stimulus and activation are
    zeros of the size of ``directions_rad``, its peak activation 1 while it moves and -1 when
    it has no admissible command (recorded as "collapsed"). Commands go through the same
    :class:`VelocityLimiter` as the field controller's.
    """

    #: Name of the planner in benchmark tables.
    name = "baseline"
    #: The planner's tuning: a dataclass whose defaults are the published values.
    Tuning: type[TuningT]

    def __init__(
        self,
        params: PlanarParams,
        robot: RobotSpec,
        speed_mps: float,
        tuning: TuningT | None = None,
    ) -> None:
        self.tuning: TuningT = tuning if tuning is not None else self.Tuning()
        self.params = params
        self.robot = robot
        self.speed_mps = min(speed_mps, robot.max_linear_mps)
        self.directions_rad = circle_angles(params.neurons)
        self._zeros = np.zeros(params.neurons)
        self._limiter = VelocityLimiter(robot)

    def reset(self) -> None:
        """Forget the last command and any state."""
        self._limiter.reset()

    def update(
        self, observation: PlanarObservation, goal: Goal2D, now_ns: int, period_s: float
    ) -> PlanarOutput:
        """One tick: stand still at the goal, else the planner's :meth:`step`."""
        del now_ns
        pose = observation.pose
        distance = math.hypot(goal.x_m - pose.x_m, goal.y_m - pose.y_m)
        if distance <= goal.tolerance_m:
            return self.output(
                VelocityCommand.zero(), PlanarMode.REACHED, period_s, distance, math.nan
            )
        return self.step(observation, goal, distance, period_s)

    def step(
        self, observation: PlanarObservation, goal: Goal2D, distance: float, period_s: float
    ) -> PlanarOutput:
        """The planner's tick away from the goal (``distance`` m from it)."""
        raise NotImplementedError

    def steer(
        self,
        pose: Pose2D,
        direction_rad: float,
        speed_mps: float,
        gain_per_s: float,
        period_s: float,
        distance_m: float,
    ) -> PlanarOutput:
        """Move toward ``direction_rad``: turn at ``gain_per_s`` times the heading error,
        drive at ``speed_mps`` times its cosine, and turn in place beyond a quarter turn."""
        error = wrap_angle(direction_rad - pose.yaw_rad)
        linear = 0.0 if abs(error) > math.pi / 2.0 else speed_mps * math.cos(error)
        wanted = VelocityCommand(linear, gain_per_s * error)
        return self.output(wanted, PlanarMode.MOVING, period_s, distance_m, direction_rad)

    def output(
        self,
        wanted: VelocityCommand,
        mode: PlanarMode,
        period_s: float,
        distance_m: float,
        heading_rad: float,
    ) -> PlanarOutput:
        """Limit ``wanted`` and wrap it in the loop's output type."""
        command = self._limiter.apply(wanted, period_s)
        stuck = mode is PlanarMode.COLLAPSED
        index = -1
        if not stuck and math.isfinite(heading_rad):
            n = len(self.directions_rad)
            index = round(heading_rad / (2.0 * math.pi) * n) % n
        return PlanarOutput(
            command=command,
            mode=mode,
            stimulus=self._zeros,
            activation=self._zeros,
            selected_index=index,
            selected_rad=math.nan if index < 0 else float(self.directions_rad[index]),
            peak_activation=-1.0 if stuck else 1.0,
            speed_factor=0.0 if stuck else 1.0,
            distance_to_goal_m=distance_m,
        )
