"""The planar controller of section III: range scan and goal in, velocity command out.

Each tick:

1. eq. 6: the target stimulus from the vector robot -> goal, in the world frame (the codebook
   is fixed to the world, fig. 1);
2. eq. 7-8: every beam closer than ``d_thres = min(distance to goal, sensor range)`` blocks the
   codebook directions within ``asin(r / d)`` of it (the obstacle grown by the robot radius
   ``r`` into configuration space; a sector of a coarse sensor is grown as its whole arc);
   blocked directions get ``s''``;
3. eq. 3: the field is stepped (sub-stepped so that ``dt/tau <= 0.5``);
4. eq. 9-11: the most active neuron is the direction, ``v' sigma(u_w)`` the speed; no neuron
   at or above zero means stop;
5. the direction becomes a differential-drive command: turn towards it at a rate proportional
   to the heading error, drive forward at the eq. 10 speed times ``cos(error)`` (never
   backwards), turn in place when the error exceeds ``turn_in_place_rad``; then speed,
   acceleration and turn-rate limits.

At the goal (within its tolerance) the command is zero and the mode REACHED.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from nfdrive import compiled
from nfdrive.compiled import Kernels
from nfdrive.control.limits import VelocityLimiter
from nfdrive.field import (
    DEFAULT_FIELD,
    FieldParams,
    NeuralField,
    apply_obstacles,
    circle_angles,
    circle_codebook,
    circle_interaction,
    select,
    speed_factor,
    target_stimulus,
)
from nfdrive.geometry import wrap_angle
from nfdrive.interfaces import (
    FloatArray,
    Goal2D,
    PlanarObservation,
    RobotSpec,
    VelocityCommand,
    require,
)

TWO_PI = 2.0 * math.pi


class PlanarMode(enum.Enum):
    """What the controller is doing this tick."""

    MOVING = "moving"
    #: The peak collapsed: no direction is free, the robot stops until the scene changes.
    COLLAPSED = "collapsed"
    REACHED = "reached"


@dataclass(frozen=True, slots=True)
class PlanarParams:
    """Tunables of the planar controller (the field's own are in ``field``)."""

    neurons: int = 360
    field: FieldParams = DEFAULT_FIELD
    #: C' of eq. 6: the target stimulus spans [0, C'].
    target_gain: float = 2.0
    #: s'' of eq. 7: the stimulus of a blocked direction (negative).
    obstacle_level: float = -4.0
    #: v' of eq. 10: cruise speed in free space, m/s (capped by the robot's limit).
    cruise_speed_mps: float = 1.0
    #: beta of eq. 11.
    speed_beta: float = 1.0
    #: Safety margin added to the robot radius when obstacles are grown, m.
    inflation_m: float = 0.0
    #: Yaw rate per radian of heading error, 1/s.
    heading_gain_per_s: float = 2.0
    #: Beyond this heading error the robot turns in place instead of driving on.
    turn_in_place_rad: float = math.pi / 2.0
    #: Largest Euler step as a share of tau.
    max_step_ratio: float = 0.5
    #: On the first tick (and after a reset) the field settles this many tau before the
    #: readout, so a fresh start does not read as a collapsed peak.
    settle_tau: float = 5.0

    def __post_init__(self) -> None:
        require(self.neurons >= 8, "neurons", "an integer >= 8", self.neurons)
        require(self.target_gain > 0.0, "target_gain", "a positive number", self.target_gain)
        require(
            self.obstacle_level < 0.0, "obstacle_level", "a negative number", self.obstacle_level
        )
        require(
            self.cruise_speed_mps > 0.0,
            "cruise_speed_mps",
            "a positive speed",
            self.cruise_speed_mps,
        )
        require(self.speed_beta > 0.0, "speed_beta", "a positive slope", self.speed_beta)
        require(self.inflation_m >= 0.0, "inflation_m", "a distance >= 0", self.inflation_m)
        require(
            self.heading_gain_per_s > 0.0,
            "heading_gain_per_s",
            "a positive gain",
            self.heading_gain_per_s,
        )
        require(
            0.0 < self.turn_in_place_rad <= math.pi,
            "turn_in_place_rad",
            "an angle in (0, pi]",
            self.turn_in_place_rad,
        )
        require(self.settle_tau >= 0.0, "settle_tau", "a number >= 0", self.settle_tau)
        require(
            0.0 < self.max_step_ratio <= 1.0,
            "max_step_ratio",
            "a share of tau in (0, 1]",
            self.max_step_ratio,
        )


@dataclass(slots=True)
class PlanarOutput:
    """One tick's result. The arrays are the controller's own buffers: copy to keep them."""

    command: VelocityCommand
    mode: PlanarMode
    stimulus: FloatArray
    activation: FloatArray
    #: Index of the selected neuron, -1 when the peak collapsed.
    selected_index: int
    #: World-frame direction of the selected neuron, NaN when collapsed.
    selected_rad: float
    peak_activation: float
    speed_factor: float
    distance_to_goal_m: float


def _compiled_scan(angles: FloatArray, ranges: FloatArray, widths: FloatArray | None) -> bool:
    """Whether a scan's arrays suit the compiled kernels (float64 vectors of one length;
    anything else takes the numpy path and its errors)."""
    return (
        angles.dtype == ranges.dtype == np.float64
        and angles.shape == ranges.shape
        and ranges.ndim == 1
        and (widths is None or (widths.dtype == np.float64 and widths.shape == ranges.shape))
    )


def blocked_directions(
    n: int,
    world_angles_rad: FloatArray,
    ranges_m: FloatArray,
    radius_m: float,
    threshold_m: float,
    widths_rad: FloatArray | None = None,
    kernels: Kernels | None = None,
) -> npt.NDArray[np.bool_]:
    """Eq. 8 with configuration-space growing, for a uniform circle of ``n`` directions.

    A beam that hits at ``d < threshold_m`` blocks every direction within ``asin(r / d)`` of it
    (all of the half-plane when ``d <= r``). A sector of width ``w`` (``widths_rad``) says only
    that the nearest echo lies somewhere on its arc at ``d``: it is grown as that whole arc,
    blocking the directions within ``w / 2 + asin(r / d)`` of its centre, so that a sector never
    blocks less than the rays inside it would. Beams may come at any angles and in any number.
    Cost O(n + beams): each beam marks an index interval in a difference array (or, with
    ``kernels`` from :func:`nfdrive.compiled.kernels`, directly, compiled).
    """
    if kernels is not None and _compiled_scan(world_angles_rad, ranges_m, widths_rad):
        out = np.zeros(n, dtype=np.bool_)
        widths = widths_rad if widths_rad is not None else ranges_m
        kernels.blocked(
            world_angles_rad, ranges_m, radius_m, threshold_m, widths, widths_rad is not None, out
        )
        return out
    close = ranges_m < threshold_m
    d = ranges_m[close]
    if d.size == 0:
        return np.zeros(n, dtype=np.bool_)
    # In place, call for call the operations of np.clip and of the expressions they replace.
    half = radius_m / d
    np.maximum(half, 0.0, out=half)
    np.minimum(half, 1.0, out=half)
    np.arcsin(half, out=half)
    if widths_rad is not None:
        half = np.minimum(half + 0.5 * widths_rad[close], math.pi)
    step = TWO_PI / n
    centre = np.mod(world_angles_rad[close], TWO_PI)
    centre /= step
    half /= step  # the interval's half-width in steps
    # Indices on the unrolled line [0, 3n): an interval never spans more than n/2 neurons on
    # either side of its centre.
    edge = centre - half
    edge -= 1e-9
    lo = np.ceil(edge, out=edge).astype(np.int64)
    lo += n
    edge = centre + half
    edge += 1e-9
    hi = np.floor(edge, out=edge).astype(np.int64)
    hi += n + 1  # one past the interval's end
    # An empty interval (lo > hi) becomes lo == hi: its two marks cancel.
    np.maximum(hi, lo, out=hi)
    size = 3 * n + 1
    marks = np.bincount(lo, minlength=size)[:size]
    marks -= np.bincount(hi, minlength=size)[:size]
    covered = np.cumsum(marks, out=marks)
    folded = covered[:n] + covered[n : 2 * n]
    folded += covered[2 * n : 3 * n]
    return folded > 0


class PlanarController:
    """Neural-field navigation for a differential-drive base (section III)."""

    def __init__(self, params: PlanarParams, robot: RobotSpec) -> None:
        self.params = params
        self.robot = robot
        n = params.neurons
        self.codebook = circle_codebook(n)
        self.directions_rad = circle_angles(n)
        self.field = NeuralField(params.field, circle_interaction(n, params.field.kernel), n)
        self.kernels = compiled.kernels()
        self._limiter = VelocityLimiter(robot)
        self._target = np.empty(n)
        self._stimulus = np.empty(n)
        self._goal_vec = np.empty(2)
        self._fresh = True

    def use_kernels(self, kernels: Kernels | None) -> None:
        """Run on these compiled kernels, or on numpy alone (None): for the tests and the
        benchmark, which compare both paths."""
        self.kernels = kernels
        self.field.kernels = kernels

    def reset(self) -> None:
        """Forget the peak and the last command (after a stop or a new goal)."""
        self.field.reset()
        self._limiter.reset()
        self._fresh = True

    def _fill_stimulus(
        self, observation: PlanarObservation, distance_m: float, now_ns: int, period_s: float
    ) -> None:
        """Eq. 7-8: ``self._target`` (eq. 6) and the scan into ``self._stimulus``.

        The step of the paper; an extension of the controller overrides it."""
        del now_ns, period_s  # the paper's stimulus has no memory
        p = self.params
        scan = observation.scan
        kernels = self.kernels
        if kernels is not None and _compiled_scan(scan.angles_rad, scan.ranges_m, scan.widths_rad):
            widths = scan.widths_rad
            kernels.paper_stimulus(
                self._target,
                scan.angles_rad,
                observation.pose.yaw_rad,
                scan.ranges_m,
                self.robot.radius_m + p.inflation_m,
                min(distance_m, scan.range_max_m),
                scan.ranges_m if widths is None else widths,
                widths is not None,
                p.obstacle_level,
                self._stimulus,
            )
            return
        blocked = blocked_directions(
            p.neurons,
            scan.angles_rad + observation.pose.yaw_rad,
            scan.ranges_m,
            self.robot.radius_m + p.inflation_m,
            min(distance_m, scan.range_max_m),
            scan.widths_rad,
            self.kernels,
        )
        apply_obstacles(self._target, blocked, p.obstacle_level, out=self._stimulus)

    def _reachable_speed(self, distance_m: float, yaw_rad: float) -> float:
        """The fastest speed at which the robot's tightest turn still passes through the goal.

        Not in the paper, whose goals lie far ahead. The circle tangent to the heading through
        a goal at ``d`` and bearing ``e`` has the radius ``d / (2 |sin e|)``; at speed ``v``
        the tightest turn has the radius ``v / w_max``. Faster than ``w_max d / (2 |sin e|)``
        the goal lies inside the circle the robot can turn in: it would circle it for ever
        (the field's peak trails the goal as its bearing sweeps round, and the turn it asks
        for matches the orbit's). Where the goal lies ahead, or further than that circle, the
        bound is above any speed and changes nothing."""
        bearing = math.atan2(self._goal_vec[1], self._goal_vec[0]) - yaw_rad
        across = abs(math.sin(bearing))
        if across == 0.0:
            return math.inf
        return self.robot.max_angular_radps * distance_m / (2.0 * across)

    def _limit_speed(self, yaw_rad: float, speed_mps: float, angular_radps: float) -> float:
        """A further cap on the eq. 10 speed, given the turn rate asked for with it (none in
        the paper; extensions may override)."""
        del yaw_rad, angular_radps
        return speed_mps

    def update(
        self, observation: PlanarObservation, goal: Goal2D, now_ns: int, period_s: float
    ) -> PlanarOutput:
        """One control tick; ``period_s`` is the time since the previous tick."""
        p = self.params
        pose = observation.pose
        self._goal_vec[0] = goal.x_m - pose.x_m
        self._goal_vec[1] = goal.y_m - pose.y_m
        distance = math.hypot(self._goal_vec[0], self._goal_vec[1])
        target_stimulus(self.codebook, self._goal_vec, p.target_gain, out=self._target)
        self._fill_stimulus(observation, distance, now_ns, period_s)

        duration_s = period_s
        if self._fresh:
            duration_s += p.settle_tau * p.field.tau_s
            self._fresh = False
        substeps = max(1, math.ceil(duration_s / (p.max_step_ratio * p.field.tau_s)))
        for _ in range(substeps):
            self.field.step(self._stimulus, duration_s / substeps)
        selection = select(self.field.activation)
        factor = speed_factor(selection, p.speed_beta)

        if distance <= goal.tolerance_m:
            mode = PlanarMode.REACHED
            wanted = VelocityCommand.zero()
        elif selection.collapsed:
            mode = PlanarMode.COLLAPSED
            wanted = VelocityCommand.zero()
        else:
            mode = PlanarMode.MOVING
            error = wrap_angle(float(self.directions_rad[selection.index]) - pose.yaw_rad)
            speed = min(p.cruise_speed_mps, self.robot.max_linear_mps) * factor
            speed = min(speed, self._reachable_speed(distance, pose.yaw_rad))
            angular = p.heading_gain_per_s * error
            speed = self._limit_speed(pose.yaw_rad, speed, angular)
            linear = 0.0 if abs(error) > p.turn_in_place_rad else speed * max(0.0, math.cos(error))
            wanted = VelocityCommand(linear, angular)
        command = self._limiter.apply(wanted, period_s)
        return PlanarOutput(
            command=command,
            mode=mode,
            stimulus=self._stimulus,
            activation=self.field.activation,
            selected_index=selection.index,
            selected_rad=(
                math.nan if selection.collapsed else float(self.directions_rad[selection.index])
            ),
            peak_activation=selection.peak,
            speed_factor=factor,
            distance_to_goal_m=distance,
        )
