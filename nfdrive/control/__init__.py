"""Controllers: observation in, command out, built on the field and the kinematics."""

from nfdrive.control.arm import ArmController, ArmControlParams, ArmMode, ArmOutput
from nfdrive.control.limits import VelocityLimiter
from nfdrive.control.planar import (
    PlanarController,
    PlanarMode,
    PlanarOutput,
    PlanarParams,
    blocked_directions,
)

__all__ = [
    "ArmControlParams",
    "ArmController",
    "ArmMode",
    "ArmOutput",
    "PlanarController",
    "PlanarMode",
    "PlanarOutput",
    "PlanarParams",
    "VelocityLimiter",
    "blocked_directions",
]
