"""The one place a controller is built from its parameters: the service and replay both use it,
so a replayed run runs exactly the code the daemon ran."""

from __future__ import annotations

from nfdrive.control.arm import ArmController, ArmControlParams
from nfdrive.control.planar import PlanarController, PlanarParams
from nfdrive.control.planar_plus import PlanarPlusController, PlusParams
from nfdrive.interfaces import RobotSpec
from nfdrive.kinematics import ArmModel

__all__ = ["PLANNERS", "arm_controller", "planar_controller"]

#: The planar controller's modes: the paper's as written, and the opt-in extension.
PLANNERS = ("paper", "plus")


def planar_controller(
    params: PlanarParams, robot: RobotSpec, plus: PlusParams | None
) -> PlanarController:
    """The paper's controller, or the ``plus`` mode when ``plus`` holds its extensions."""
    if plus is None:
        return PlanarController(params, robot)
    return PlanarPlusController(params, robot, plus)


def arm_controller(params: ArmControlParams, model: ArmModel) -> ArmController:
    """The arm controller of section IV for ``model``."""
    return ArmController(params, model)
