"""Data that crosses between an arm driver, the arm controller and the loop.

Kept apart from :mod:`nfdrive.interfaces` (the planar robot's values) so that module stays
unchanged; the conventions are the same: immutable values, radians, metres, integer
nanoseconds on the loop's clock. Arrays in these values must not be modified.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from nfdrive.interfaces import FloatArray, require
from nfdrive.kinematics.geometry import Obstacles


@dataclass(frozen=True, slots=True)
class ArmObservation:
    """What an arm driver reports each tick: joint positions and the obstacle model."""

    stamp_ns: int
    #: ``(7,)`` measured joint positions, rad.
    positions_rad: FloatArray
    positions_stamp_ns: int
    #: Obstacles in the arm's base frame (from a world model or a simulated scene).
    obstacles: Obstacles
    #: Ground-truth contact flag, known only to simulated backends (None on hardware).
    collided: bool | None = None


@dataclass(frozen=True, slots=True)
class ArmGoal:
    """A target position of the flange in the base frame and how close counts as reached.

    The controller holds the flange's orientation at the one it has on its first tick (after
    a reset); turning the flange to another orientation is not part of a goal.
    """

    x_m: float
    y_m: float
    z_m: float
    tolerance_m: float

    def __post_init__(self) -> None:
        for name in ("x_m", "y_m", "z_m"):
            value = getattr(self, name)
            require(math.isfinite(value), name, "a finite number", value)
        require(self.tolerance_m > 0.0, "tolerance_m", "a positive number", self.tolerance_m)

    @property
    def position_m(self) -> FloatArray:
        """``(3,)`` target position."""
        return np.array([self.x_m, self.y_m, self.z_m])

    def __str__(self) -> str:
        """As operators read it (events, the console): ``(0.5, 0, 0.6) m within 0.01 m``."""
        return f"({self.x_m:g}, {self.y_m:g}, {self.z_m:g}) m within {self.tolerance_m:g} m"


@dataclass(frozen=True, slots=True)
class JointCommand:
    """Joint position targets for the next period (CiA 402 cyclic synchronous position)."""

    #: ``(7,)`` target positions, rad.
    positions_rad: FloatArray

    def __post_init__(self) -> None:
        require(
            self.positions_rad.shape == (7,) and bool(np.all(np.isfinite(self.positions_rad))),
            "positions_rad",
            "7 finite joint angles",
            self.positions_rad,
        )
