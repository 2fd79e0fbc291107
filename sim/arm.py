"""The simulated 7-DOF arm: joints that follow position targets, among static obstacles.

A driver like the hardware ones (registered as ``sim_arm``). Each joint moves from where it is
towards its last target at no more than its velocity limit (a cyclic-synchronous-position drive
that reaches a reachable target within the period); ``read(now_ns)`` advances the joints by the
time since the previous read, checking the arm's link capsules against the obstacles along the
way. At the first contact the arm stops there and stays stopped; every later observation
reports ``collided=True``.

The arm's model, limits and link radii come from ``model`` (a name in
:data:`nfdrive.kinematics.ARM_MODELS`); targets beyond the joint limits are refused by the
arm drivers' gate (:class:`~nfdrive.drivers.base.ArmDriver`), as a real drive's software limit
switch would.

Obstacles are flat number lists in the config, since TOML has no arrays of tuples in our schema:
``spheres`` in groups of 4 (centre, radius), ``boxes`` in groups of 6 (centre, half extents;
axis-aligned), ``capsules`` in groups of 7 (end points, radius), all in the base frame, metres.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from nfdrive.drivers.base import ArmDriver, ArmScene, DriverContext
from nfdrive.interfaces import ArmGoal, ArmObservation, FloatArray, JointCommand, require
from nfdrive.kinematics.arm import forward_kinematics
from nfdrive.kinematics.geometry import min_clearance
from nfdrive.sim.driver import elapsed_s


@dataclass(frozen=True, slots=True)
class SimArmConfig(ArmScene):
    """Settings of the simulated arm: model, start configuration, obstacles, goal."""

    model: str = "iiwa14"
    #: Start joint angles, degrees (7 numbers).
    start_deg: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    spheres: tuple[float, ...] = ()
    boxes: tuple[float, ...] = ()
    capsules: tuple[float, ...] = ()
    #: The scene's target for the flange, base frame, m (3 numbers), and its tolerance.
    goal_m: tuple[float, ...] = (0.5, 0.0, 0.5)
    goal_tolerance_m: float = 0.01
    #: Longest joint motion between two collision checks, rad.
    check_step_rad: float = 0.005

    def __post_init__(self) -> None:
        self.check_scene()
        require(len(self.start_deg) == 7, "start_deg", "7 joint angles in degrees", self.start_deg)
        require(len(self.goal_m) == 3, "goal_m", "3 coordinates in metres", self.goal_m)
        require(self.goal_tolerance_m > 0.0, "goal_tolerance_m", "> 0", self.goal_tolerance_m)
        require(self.check_step_rad > 0.0, "check_step_rad", "> 0", self.check_step_rad)

    @property
    def start_rad(self) -> FloatArray:
        """Start joint angles, rad."""
        return np.radians(np.asarray(self.start_deg, dtype=np.float64))


class SimArmDriver(ArmDriver):
    """A simulated SRS arm (by default the iiwa 14) among static obstacles."""

    name = "sim_arm"
    Config: ClassVar[type[SimArmConfig]] = SimArmConfig

    def __init__(self, config: SimArmConfig) -> None:
        super().__init__(config)
        self.config: SimArmConfig = config
        self.obstacles = config.obstacles
        self._positions = config.start_rad
        self._target = self._positions.copy()
        self._last_ns: int | None = None
        self._collided = False

    @classmethod
    def describe(cls, options: Any) -> tuple[str, ...]:
        """The simulated arm's model."""
        return (f"simulated arm {options.model}, the obstacle model given in the config",)

    @classmethod
    def check_config(cls, options: Any, context: DriverContext) -> None:
        """The start configuration must be inside the limits and free of the obstacles."""
        model = options.arm_model
        start = options.start_rad
        if bool(np.any(np.abs(start) > model.limits)):
            raise context.refuse("start_deg", "angles inside the limits", str(options.start_deg))
        points = forward_kinematics(model, start).points_m
        clearance = float(min_clearance(model, points, options.obstacles))
        if clearance <= 0.0:
            raise context.refuse(
                "start_deg", "a start free of obstacles", f"clearance {clearance:.3g} m"
            )

    # -- ground truth -------------------------------------------------------------------------
    @classmethod
    def options_goal(cls, options: Any) -> ArmGoal:
        """The scene's target."""
        x, y, z = options.goal_m
        return ArmGoal(x, y, z, options.goal_tolerance_m)

    def suggested_goal(self) -> ArmGoal:
        """The scene's target."""
        return self.options_goal(self.config)

    @property
    def positions_rad(self) -> FloatArray:
        """The true joint angles (a copy)."""
        return self._positions.copy()

    @property
    def collided(self) -> bool:
        """Whether a link has touched an obstacle (the arm then stays where it touched)."""
        return self._collided

    # -- hooks --------------------------------------------------------------------------------
    def _configure(self) -> None:
        self.check_config(self.config, DriverContext(0, source=self.name, key="driver.sim_arm"))

    def _deactivate(self) -> None:
        self._target = self._positions.copy()

    def _write(self, command: JointCommand) -> None:
        self._target = np.array(command.positions_rad, dtype=np.float64)

    def _read(self, now_ns: int) -> ArmObservation:
        if self._last_ns is not None:
            self._advance(elapsed_s(self.name, self._last_ns, now_ns))
        self._last_ns = now_ns
        return ArmObservation(
            stamp_ns=now_ns,
            positions_rad=self._positions.copy(),
            positions_stamp_ns=now_ns,
            obstacles=self.obstacles,
            collided=self._collided,
        )

    # -- physics ------------------------------------------------------------------------------
    def _advance(self, duration_s: float) -> None:
        """Move towards the target at the velocity limits, stopping at the first contact."""
        if self._collided or duration_s <= 0.0:
            return
        start = self._positions
        reach = self.model.velocity_limits * duration_s
        end = start + np.clip(self._target - start, -reach, reach)
        span = float(np.max(np.abs(end - start)))
        if span == 0.0:
            return
        steps = max(1, math.ceil(span / self.config.check_step_rad))
        fractions = np.arange(1, steps + 1) / steps
        path = start + fractions[:, None] * (end - start)
        points = forward_kinematics(self.model, path).points_m
        clearance = min_clearance(self.model, points, self.obstacles)
        hit = np.flatnonzero(clearance <= 0.0)
        if hit.size:
            self._collided = True
            first = int(hit[0])
            self._positions = start.copy() if first == 0 else path[first - 1].copy()
            return
        self._positions = end


#: The paper's figure 8 scene for the iiwa 14: the flange (pointing down) starts at the robot's
#: right side, the target lies ahead of the robot, and a ball in front blocks the straight way;
#: the flange goes over it and the elbow has to move up. Base frame: x ahead, y left, z up.
FIGURE8 = SimArmConfig(
    model="iiwa14",
    start_deg=(-18.68, 56.24, 115.05, 72.48, 49.83, -80.3, -79.89),
    spheres=(0.52, -0.18, 0.33, 0.09),
    goal_m=(0.6, 0.15, 0.4),
    goal_tolerance_m=0.01,
)
