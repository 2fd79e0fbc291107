"""Data that crosses between drivers, controllers and the loop, for every robot kind: a mobile
base's (pose, range scan, velocity command) and a 7-DOF arm's (joint positions, obstacles,
joint targets).

Drivers produce observations and take commands; controllers turn observations into commands.
Neither side imports the other: both import this module. Everything here is an immutable value
(arrays in these values must not be modified). Angles are radians, distances metres (or the
arena's units), times integer nanoseconds on the loop's clock (monotonic in real time, virtual
time from 0 in simulation).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

if TYPE_CHECKING:  # the kinematics import this module: the obstacle model is only a type here
    from nfdrive.kinematics.geometry import Obstacles

FloatArray = npt.NDArray[np.float64]


def require(ok: bool, field: str, expected: str, got: object) -> None:
    """Validate a dataclass field in ``__post_init__``.

    Raises ``ValueError("<field>: expected <what>, got <value>")``, the form the config parser
    turns into an error naming the file and the dotted key.
    """
    if not ok:
        raise ValueError(f"{field}: expected {expected}, got {got!r}")


@dataclass(frozen=True, slots=True)
class Pose2D:
    """A planar pose in the world frame: x, y and heading yaw (counter-clockwise from +x)."""

    x_m: float
    y_m: float
    yaw_rad: float

    def distance_to(self, x_m: float, y_m: float) -> float:
        """Euclidean distance from this pose's position to a point."""
        return math.hypot(x_m - self.x_m, y_m - self.y_m)


@dataclass(frozen=True, slots=True)
class RangeScan:
    """One sweep of a range sensor.

    ``angles_rad`` are beam directions relative to the robot's heading (any number, any order);
    ``ranges_m`` the measured distance per beam, ``inf`` where nothing was hit within
    ``range_max_m``. Both arrays have the same length and must not be modified.

    ``widths_rad`` (optional, same length) is the full angular width each reading covers,
    centred on its angle: a sector or sonar cone reports the nearest echo somewhere within it
    (OBSTACLE_DISTANCE's 5-degree sectors, DISTANCE_SENSOR's 45-degree proximity sectors).
    None, or 0 for a beam, means a ray: the obstacle lies on the beam itself.
    """

    stamp_ns: int
    angles_rad: FloatArray
    ranges_m: FloatArray
    range_max_m: float
    range_min_m: float = 0.0
    widths_rad: FloatArray | None = None

    def rays(self, max_step_rad: float) -> tuple[FloatArray, FloatArray]:
        """Angles and ranges with every sector spread into rays at most ``max_step_rad`` apart
        across its width (edges included), each at the sector's range: the sector as the arc of
        points it may stand for. A scan without widths comes back unchanged."""
        widths = self.widths_rad
        if widths is None or not np.any(widths > 0.0):
            return self.angles_rad, self.ranges_m
        counts = np.where(widths > 0.0, np.ceil(widths / max_step_rad).astype(np.int64) + 1, 1)
        index = np.repeat(np.arange(counts.size), counts)
        starts = np.cumsum(counts) - counts
        position = np.arange(index.size) - starts[index]
        spread = np.where(counts[index] > 1, position / np.maximum(counts[index] - 1, 1) - 0.5, 0.0)
        angles = self.angles_rad[index] + spread * widths[index]
        return angles, self.ranges_m[index]


@dataclass(frozen=True, slots=True)
class PlanarObservation:
    """What a mobile-base driver reports each tick: pose and a range scan, each with its time."""

    stamp_ns: int
    pose: Pose2D
    pose_stamp_ns: int
    scan: RangeScan
    #: Ground-truth collision flag, known only to simulated backends (None on hardware).
    collided: bool | None = None


@dataclass(frozen=True, slots=True)
class Goal2D:
    """A planar target position and how close counts as reached."""

    x_m: float
    y_m: float
    tolerance_m: float

    def __post_init__(self) -> None:
        require(math.isfinite(self.x_m), "x_m", "a finite number", self.x_m)
        require(math.isfinite(self.y_m), "y_m", "a finite number", self.y_m)
        require(self.tolerance_m > 0.0, "tolerance_m", "a positive number", self.tolerance_m)

    def __str__(self) -> str:
        """As operators read it (events, the console): ``(20, 5) m within 3 m``."""
        return f"({self.x_m:g}, {self.y_m:g}) m within {self.tolerance_m:g} m"


@dataclass(frozen=True, slots=True)
class VelocityCommand:
    """A differential-drive command: forward speed and yaw rate."""

    linear_mps: float
    angular_radps: float

    @staticmethod
    def zero() -> VelocityCommand:
        """The stop command."""
        return VelocityCommand(0.0, 0.0)


@dataclass(frozen=True, slots=True)
class RobotSpec:
    """The physical robot: a disk of ``radius_m`` on a differential drive, and its limits."""

    radius_m: float
    max_linear_mps: float
    max_angular_radps: float
    max_linear_accel_mps2: float
    max_angular_accel_radps2: float

    def __post_init__(self) -> None:
        for name in (
            "radius_m",
            "max_linear_mps",
            "max_angular_radps",
            "max_linear_accel_mps2",
            "max_angular_accel_radps2",
        ):
            value = getattr(self, name)
            require(value > 0.0 and math.isfinite(value), name, "a positive number", value)


@dataclass(frozen=True, slots=True)
class WorldGeometry:
    """Known obstacle geometry (a simulated world's ground truth), for logs and figures."""

    name: str
    #: ``(M, 3)``: centre x, y and radius of each circle.
    circles: FloatArray
    #: Closed polygons, each ``(K, 2)`` vertices.
    polygons: tuple[FloatArray, ...]
    #: ``(S, 4)``: x1, y1, x2, y2 of free-standing segments.
    segments: FloatArray
    start: Pose2D
    goal: Goal2D


# --- the 7-DOF arm ---------------------------------------------------------------------------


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
