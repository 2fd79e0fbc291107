"""Planar geometry every layer shares: angles wrapped to one turn (one angle, or an array of
them), and the exact motion of a
differential drive (a unicycle) under a constant command: for the simulated bases, the
emulated devices and the odometry of a real one."""

from __future__ import annotations

import math

import numpy as np

from nfdrive.interfaces import FloatArray, Pose2D

__all__ = ["integrate_unicycle", "wrap_angle", "wrap_angles"]

#: Below this yaw change (rad) over a step the arc formula loses precision to cancellation; the
#: midpoint-heading chord used instead differs from the arc by O(dyaw^2), far below float noise.
_STRAIGHT_DYAW_RAD = 1e-9


def wrap_angle(angle_rad: float) -> float:
    """``angle_rad`` wrapped to (-pi, pi], exactly (the IEEE remainder)."""
    wrapped = math.remainder(angle_rad, 2.0 * math.pi)
    return math.pi if wrapped <= -math.pi else wrapped


def wrap_angles(angles_rad: FloatArray) -> FloatArray:
    """:func:`wrap_angle` of every element: to (-pi, pi], the same value to the bit (nan stays
    nan, an infinity becomes nan).

    ``fmod`` is exact; its result ``r`` lies in (-2 pi, 2 pi) with the sign of the angle, and
    where ``|r| > pi`` the one turn taken off is exact too (``r`` and ``2 pi`` are within a
    factor of two: Sterbenz), so this is the IEEE remainder, ties (``r = -pi``) sent to +pi.
    """
    turn = 2.0 * math.pi
    with np.errstate(invalid="ignore"):  # fmod of an infinity: nan, as documented
        wrapped = np.fmod(angles_rad, turn)
    wrapped = np.where(wrapped > math.pi, wrapped - turn, wrapped)
    return np.where(wrapped <= -math.pi, wrapped + turn, wrapped)


def integrate_unicycle(
    pose: Pose2D, linear_mps: float, angular_radps: float, dt_s: float
) -> Pose2D:
    """The pose after driving ``linear_mps`` and turning ``angular_radps`` for ``dt_s``.

    Exact for a constant command: an arc of radius ``linear/angular``, or a straight line when
    the robot does not turn. The yaw is wrapped to (-pi, pi]. Wheel odometry is this over one
    unit of time: the mean of the wheels' distances, their difference over the track.
    """
    dyaw = angular_radps * dt_s
    yaw = pose.yaw_rad
    if abs(dyaw) < _STRAIGHT_DYAW_RAD:
        heading = yaw + 0.5 * dyaw
        dist = linear_mps * dt_s
        x = pose.x_m + dist * math.cos(heading)
        y = pose.y_m + dist * math.sin(heading)
    else:
        radius = linear_mps / angular_radps
        x = pose.x_m + radius * (math.sin(yaw + dyaw) - math.sin(yaw))
        y = pose.y_m - radius * (math.cos(yaw + dyaw) - math.cos(yaw))
    return Pose2D(x, y, wrap_angle(yaw + dyaw))
