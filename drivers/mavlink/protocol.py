"""MAVLink facts and conversions the driver and the emulated autopilot share (no pymavlink here).

Frames. MAVLink's local frame is NED: x north, y east, z down, yaw clockwise from north seen
from above. nfdrive's world frame is planar with yaw counter-clockwise from +x. The mapping is
the rotation by pi about the north axis (north-west-up), optionally placed at an origin in the
world::

    local (x_l, y_l) = (north, -east)          yaw_l = -yaw_ned
    world (x, y)     = origin_xy + R(origin_yaw) (x_l, y_l)
    yaw              = origin_yaw + yaw_l

With the default origin (0, 0, 0) world x is north and world y is west. Range angles in a
:class:`~nfdrive.interfaces.RangeScan` are counter-clockwise from the heading, so a MAVLink
angle measured clockwise from the vehicle's front becomes its negative.

Set-points (:func:`rover_setpoint`) follow what each autopilot does with
SET_POSITION_TARGET_LOCAL_NED, read at the source:

* ArduPilot Rover (``Rover/GCS_Mavlink.cpp``, ``GCS_MAVLINK_Rover::
  handle_set_position_target_local_ned``): with velocity and yaw rate given it calls
  ``set_desired_turn_rate_and_speed(yaw_rate, speed_dir * norm(vx, vy))`` where ``speed_dir``
  is the sign of ``vx`` *in every frame* ("we are using the x-axis velocity to determine
  direction even though the frame may have been provided in MAV_FRAME_LOCAL_OFFSET_NED or
  MAV_FRAME_LOCAL_NED"). A LOCAL_NED velocity pointing south therefore drives backwards. So
  nfdrive sends MAV_FRAME_BODY_NED with ``vx`` = the signed forward speed and ``vy`` = 0: the
  sign of ``vx`` is then the direction of travel, as that line of ArduPilot expects.
* PX4 (``src/modules/mavlink/mavlink_receiver.cpp``, ``handle_message_set_position_target_
  local_ned``, accepts LOCAL_NED and BODY_NED, a BODY_NED velocity rotated into NED by the
  attitude; ``src/modules/rover_differential/.../DifferentialOffboardMode.cpp``,
  ``offboardControl``): a velocity becomes speed ``norm(v)`` and yaw set-point ``atan2(vy, vx)``
  of the NED vector, the yaw rate is not used. So for PX4 the BODY_NED velocity points along the
  course to steer (the heading plus ``-yaw_rate * lookahead``), turning in place is a creep at
  ``turn_speed_mps`` toward the side to turn to, and a stop is a position set-point at the
  vehicle's own position (a zero velocity vector has no direction: ``atan2(0, 0)`` is north).
"""

from __future__ import annotations

import enum
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from nfdrive.geometry import wrap_angle
from nfdrive.interfaces import FloatArray, Pose2D

#: OBSTACLE_DISTANCE: a value meaning "unknown / not used" in ``distances``.
UINT16_MAX = 65535
#: OBSTACLE_DISTANCE always carries 72 elements.
OBSTACLE_SECTORS = 72

#: SET_POSITION_TARGET_LOCAL_NED type_mask for "velocity and yaw rate only": ignore position
#: (bits 0-2), acceleration (6-8, which ArduPilot requires set) and yaw (10); use vx, vy, vz
#: (3-5) and yaw_rate (11 clear). 0b0101_1100_0111 = 1479.
TYPE_MASK_VELOCITY_YAW_RATE = 0x5C7
#: type_mask for "x and y position only": z (2), velocity (3-5), acceleration (6-8), yaw (10) and
#: yaw rate (11) ignored. 0b1101_1111_1100 = 3580.
TYPE_MASK_POSITION_XY = 0xDFC
#: The ignore bits of the type mask, by what they ignore.
IGNORE_POSITION = 0x7
IGNORE_VELOCITY = 0x38
IGNORE_ACCELERATION = 0x1C0
IGNORE_YAW = 0x400
IGNORE_YAW_RATE = 0x800

#: ArduPilot's DISTANCE_SENSOR ids for proximity sectors (``PROXIMITY_SENSOR_ID_START`` in
#: ``GCS_Common.cpp``, ``GCS_MAVLINK::send_proximity``): sector ``i`` of 8 is id ``10 + i``.
PROXIMITY_SENSOR_ID_START = 10
#: AP_Proximity's horizontal sectors: 8 of 45 degrees.
PROXIMITY_SECTORS = 8


class MavType(enum.IntEnum):
    """MAV_TYPE values nfdrive uses."""

    GCS = 6
    GROUND_ROVER = 10
    ONBOARD_CONTROLLER = 18


class MavAutopilot(enum.IntEnum):
    """MAV_AUTOPILOT values nfdrive recognises."""

    ARDUPILOTMEGA = 3
    INVALID = 8
    PX4 = 12


class MavState(enum.IntEnum):
    """MAV_STATE: HEARTBEAT.system_status."""

    UNINIT = 0
    BOOT = 1
    CALIBRATING = 2
    STANDBY = 3
    ACTIVE = 4
    CRITICAL = 5
    EMERGENCY = 6
    POWEROFF = 7
    FLIGHT_TERMINATION = 8


#: System states of an autopilot that has not finished starting up.
STARTING_STATES = frozenset({MavState.UNINIT, MavState.BOOT, MavState.CALIBRATING})


class MavFrame(enum.IntEnum):
    """MAV_FRAME values nfdrive uses."""

    GLOBAL = 0
    LOCAL_NED = 1
    LOCAL_OFFSET_NED = 7
    BODY_NED = 8
    BODY_OFFSET_NED = 9
    BODY_FRD = 12


class MavCmd(enum.IntEnum):
    """MAV_CMD values nfdrive sends."""

    DO_SET_MODE = 176
    COMPONENT_ARM_DISARM = 400
    SET_MESSAGE_INTERVAL = 511


class MavResult(enum.IntEnum):
    """MAV_RESULT of a COMMAND_ACK."""

    ACCEPTED = 0
    TEMPORARILY_REJECTED = 1
    DENIED = 2
    UNSUPPORTED = 3
    FAILED = 4
    IN_PROGRESS = 5
    CANCELLED = 6


class MsgId(enum.IntEnum):
    """Message ids nfdrive requests with SET_MESSAGE_INTERVAL (or acknowledges)."""

    HEARTBEAT = 0
    SET_MODE = 11
    ATTITUDE = 30
    LOCAL_POSITION_NED = 32
    GPS_GLOBAL_ORIGIN = 49
    DISTANCE_SENSOR = 132
    OBSTACLE_DISTANCE = 330


#: base_mode flags.
MODE_FLAG_CUSTOM_MODE_ENABLED = 1
MODE_FLAG_SAFETY_ARMED = 128


class RoverMode(enum.IntEnum):
    """ArduPilot Rover's custom modes (HEARTBEAT.custom_mode)."""

    MANUAL = 0
    ACRO = 1
    STEERING = 3
    HOLD = 4
    LOITER = 5
    FOLLOW = 6
    SIMPLE = 7
    AUTO = 10
    RTL = 11
    SMART_RTL = 12
    GUIDED = 15
    INITIALISING = 16


class Px4MainMode(enum.IntEnum):
    """PX4's main modes; HEARTBEAT.custom_mode holds ``main << 16 | sub << 24``."""

    MANUAL = 1
    ALTCTL = 2
    POSCTL = 3
    AUTO = 4
    ACRO = 5
    OFFBOARD = 6
    STABILIZED = 7


#: PX4's AUTO sub-mode LOITER, which a rover reports as HOLD.
PX4_SUB_MODE_AUTO_LOITER = 3


def px4_custom_mode(main: int, sub: int = 0) -> int:
    """PX4's ``custom_mode`` word for a main and sub mode."""
    return (main & 0xFF) << 16 | (sub & 0xFF) << 24


def px4_main_mode(custom_mode: int) -> int:
    """The main mode in PX4's ``custom_mode`` word."""
    return (custom_mode >> 16) & 0xFF


def px4_sub_mode(custom_mode: int) -> int:
    """The sub mode in PX4's ``custom_mode`` word."""
    return (custom_mode >> 24) & 0xFF


def mode_name(autopilot: MavAutopilot, custom_mode: int) -> str:
    """A readable name of a HEARTBEAT's custom mode (PX4's AUTO.LOITER is a rover's HOLD)."""
    try:
        if autopilot is MavAutopilot.PX4:
            main = Px4MainMode(px4_main_mode(custom_mode))
            if main is Px4MainMode.AUTO and px4_sub_mode(custom_mode) == PX4_SUB_MODE_AUTO_LOITER:
                return "HOLD"
            return main.name
        return RoverMode(custom_mode).name
    except ValueError:
        return f"mode {custom_mode}"


def state_name(state: int) -> str:
    """``MAV_STATE_CRITICAL`` and the like."""
    try:
        return f"MAV_STATE_{MavState(state).name}"
    except ValueError:
        return f"MAV_STATE {state}"


def result_name(result: int) -> str:
    """``MAV_RESULT_DENIED (2)`` and the like."""
    try:
        return f"MAV_RESULT_{MavResult(result).name} ({result})"
    except ValueError:
        return f"MAV_RESULT {result}"


# -- frames ----------------------------------------------------------------------------------
@dataclass(frozen=True, slots=True)
class LocalOrigin:
    """Where the autopilot's local NED origin sits in nfdrive's world frame."""

    x_m: float = 0.0
    y_m: float = 0.0
    #: World yaw of the local north axis (counter-clockwise from world +x).
    yaw_rad: float = 0.0

    def to_world(self, north_m: float, east_m: float, yaw_ned_rad: float) -> Pose2D:
        """A local NED position and yaw as a world pose."""
        c, s = math.cos(self.yaw_rad), math.sin(self.yaw_rad)
        xl, yl = north_m, -east_m
        return Pose2D(
            self.x_m + c * xl - s * yl,
            self.y_m + s * xl + c * yl,
            wrap_angle(self.yaw_rad - yaw_ned_rad),
        )

    def to_ned(self, pose: Pose2D) -> tuple[float, float, float]:
        """A world pose as local ``(north, east, yaw_ned)``; the inverse of :meth:`to_world`."""
        c, s = math.cos(self.yaw_rad), math.sin(self.yaw_rad)
        dx, dy = pose.x_m - self.x_m, pose.y_m - self.y_m
        xl = c * dx + s * dy
        yl = -s * dx + c * dy
        return xl, -yl, wrap_angle(self.yaw_rad - pose.yaw_rad)


@dataclass(frozen=True, slots=True)
class Setpoint:
    """The fields of one SET_POSITION_TARGET_LOCAL_NED that carry meaning."""

    frame: MavFrame
    type_mask: int
    vx_mps: float = 0.0
    vy_mps: float = 0.0
    yaw_rate_radps: float = 0.0
    x_m: float = 0.0
    y_m: float = 0.0


def rover_setpoint(
    autopilot: MavAutopilot,
    linear_mps: float,
    angular_radps: float,
    *,
    course_lookahead_s: float,
    turn_speed_mps: float,
    hold_ned_m: tuple[float, float] | None,
) -> Setpoint:
    """A differential-drive command (forward speed, counter-clockwise yaw rate) as the set-point
    the autopilot turns into that motion; see the module docstring for the source of each rule.

    NED yaw rate is clockwise, the command's counter-clockwise, hence the sign. ``hold_ned_m``:
    the vehicle's local (north, east), where PX4 is told to stay for a stop (None: not known,
    a zero velocity is sent instead).
    """
    yaw_rate = -angular_radps
    if autopilot is not MavAutopilot.PX4:
        # ArduPilot: the sign of vx is the direction of travel, the yaw rate the turn rate.
        return Setpoint(MavFrame.BODY_NED, TYPE_MASK_VELOCITY_YAW_RATE, linear_mps, 0.0, yaw_rate)
    speed = max(linear_mps, 0.0)  # PX4 steers along the velocity: it cannot reverse on it
    if speed == 0.0 and angular_radps == 0.0:
        if hold_ned_m is None:
            return Setpoint(MavFrame.BODY_NED, TYPE_MASK_VELOCITY_YAW_RATE)
        north, east = hold_ned_m
        return Setpoint(MavFrame.LOCAL_NED, TYPE_MASK_POSITION_XY, x_m=north, y_m=east)
    if speed == 0.0:
        # Turning in place: a creep toward the side to turn to.
        course = math.copysign(math.pi / 2.0, yaw_rate)
    else:
        course = max(-math.pi / 2.0, min(math.pi / 2.0, yaw_rate * course_lookahead_s))
    speed = max(speed, turn_speed_mps)
    return Setpoint(
        MavFrame.BODY_NED,
        TYPE_MASK_VELOCITY_YAW_RATE,
        speed * math.cos(course),
        speed * math.sin(course),
        yaw_rate,
    )


@dataclass(frozen=True, slots=True)
class GeoOrigin:
    """GPS_GLOBAL_ORIGIN: where the autopilot's local NED frame starts on the earth."""

    latitude_e7: int
    longitude_e7: int
    altitude_mm: int

    def distance_m(self, other: GeoOrigin) -> float:
        """Horizontal distance to another origin (equirectangular: exact enough at metres)."""
        lat = math.radians(0.5 * (self.latitude_e7 + other.latitude_e7) * 1e-7)
        dn = math.radians((other.latitude_e7 - self.latitude_e7) * 1e-7) * EARTH_RADIUS_M
        de = (
            math.radians((other.longitude_e7 - self.longitude_e7) * 1e-7)
            * EARTH_RADIUS_M
            * math.cos(lat)
        )
        return math.hypot(dn, de)

    def shifted(self, north_m: float, east_m: float) -> GeoOrigin:
        """The origin moved by a local offset (what an EKF reset after a reboot may do)."""
        lat = math.radians(self.latitude_e7 * 1e-7)
        dlat = math.degrees(north_m / EARTH_RADIUS_M)
        dlon = math.degrees(east_m / (EARTH_RADIUS_M * math.cos(lat)))
        return GeoOrigin(
            self.latitude_e7 + round(dlat * 1e7),
            self.longitude_e7 + round(dlon * 1e7),
            self.altitude_mm,
        )

    def __str__(self) -> str:
        return f"({self.latitude_e7 * 1e-7:.7f}, {self.longitude_e7 * 1e-7:.7f})"


#: WGS-84 equatorial radius, as ArduPilot's and PX4's local projections use.
EARTH_RADIUS_M = 6378137.0


# -- ranges ----------------------------------------------------------------------------------
@dataclass(frozen=True, slots=True)
class SectorRanges:
    """Decoded OBSTACLE_DISTANCE: the known sectors only.

    ``angles_rad`` counter-clockwise from the vehicle's heading, wrapped to (-pi, pi];
    ``ranges_m`` in metres, ``inf`` where the sensor saw nothing within its range.
    """

    angles_rad: FloatArray
    ranges_m: FloatArray
    #: The angular width of each kept element: the message's increment.
    widths_rad: FloatArray
    range_min_m: float
    range_max_m: float
    #: Elements marked unknown (UINT16_MAX) or holding values above max_distance + 1.
    unknown: int
    #: Elements holding a value above max_distance + 1 that is not UINT16_MAX.
    invalid: int


def decode_obstacle_distance(
    distances: Sequence[int],
    *,
    increment_deg: int,
    increment_f_deg: float,
    angle_offset_deg: float,
    min_distance_cm: int,
    max_distance_cm: int,
    frame: int,
    vehicle_yaw_ned_rad: float,
) -> SectorRanges:
    """Decode OBSTACLE_DISTANCE into ranges relative to the heading.

    Element ``i`` is centred ``angle_offset + i * increment`` degrees clockwise from the frame's
    zero: the vehicle's front in MAV_FRAME_BODY_FRD, north in MAV_FRAME_GLOBAL and
    MAV_FRAME_LOCAL_NED (the vehicle's yaw then turns it into a relative angle).
    ``increment_f``, when non-zero, replaces ``increment`` and may be negative
    (counter-clockwise). Values: ``0..max_distance`` centimetres are obstacles (0 is touching,
    and values below ``min_distance`` are taken as measured), ``max_distance + 1`` is "nothing
    there" (``inf``), UINT16_MAX is unknown (left out), anything else above ``max_distance + 1``
    is invalid (left out and counted). Each element is a sector ``|increment|`` wide.

    Raises ValueError for a malformed message: no usable increment, a non-finite angle
    offset or yaw, ``max_distance`` of 0, ``min_distance > max_distance``, an unknown frame.
    """
    if not math.isfinite(increment_f_deg):
        raise ValueError(f"increment_f: expected a finite number, got {increment_f_deg}")
    step_deg = float(increment_f_deg) if increment_f_deg != 0.0 else float(increment_deg)
    if step_deg == 0.0:
        raise ValueError("increment: expected a non-zero angular width, got 0 (and increment_f 0)")
    if not math.isfinite(angle_offset_deg):
        raise ValueError(f"angle_offset: expected a finite number, got {angle_offset_deg}")
    if max_distance_cm <= 0 or not 0 <= min_distance_cm <= max_distance_cm:
        raise ValueError(
            f"min_distance/max_distance: expected 0 <= min <= max, max > 0, "
            f"got {min_distance_cm} and {max_distance_cm}"
        )
    if frame == MavFrame.BODY_FRD:
        zero_rad = 0.0
    elif frame in (MavFrame.GLOBAL, MavFrame.LOCAL_NED):
        if not math.isfinite(vehicle_yaw_ned_rad):
            raise ValueError("vehicle yaw: expected a finite number for a north-aligned frame")
        zero_rad = vehicle_yaw_ned_rad
    else:
        raise ValueError(f"frame: expected MAV_FRAME_BODY_FRD, GLOBAL or LOCAL_NED, got {frame}")
    values = np.asarray(distances, dtype=np.int64)
    cw_deg = angle_offset_deg + step_deg * np.arange(len(values), dtype=np.float64)
    # Clockwise from the frame's zero, minus where the heading points in that frame.
    rel = zero_rad - np.radians(cw_deg)
    rel = np.mod(rel + math.pi, 2.0 * math.pi) - math.pi
    rel[rel <= -math.pi] = math.pi
    obstacle = values <= max_distance_cm
    nothing = values == max_distance_cm + 1
    unknown = values == UINT16_MAX
    invalid = ~(obstacle | nothing | unknown)
    keep = obstacle | nothing
    ranges = np.where(obstacle, values * 0.01, math.inf)[keep].astype(np.float64)
    angles = rel[keep].astype(np.float64)
    widths = np.full(angles.size, math.radians(abs(step_deg)))
    for array in (angles, ranges, widths):
        array.setflags(write=False)
    return SectorRanges(
        angles_rad=angles,
        ranges_m=ranges,
        widths_rad=widths,
        range_min_m=min_distance_cm * 0.01,
        range_max_m=max_distance_cm * 0.01,
        unknown=int(np.count_nonzero(unknown | invalid)),
        invalid=int(np.count_nonzero(invalid)),
    )


#: MAV_SENSOR_ORIENTATION values that point into the plane: YAW_0 .. YAW_315, 45 degrees apart,
#: clockwise. PITCH_90 (24, down) and PITCH_270 (25, up) and the others are not planar.
PLANAR_SENSOR_ORIENTATIONS = range(8)


@dataclass(frozen=True, slots=True)
class DistanceReading:
    """One decoded DISTANCE_SENSOR reading in the plane."""

    angle_rad: float
    range_m: float
    range_min_m: float
    range_max_m: float
    #: The angular width the reading covers (its field of view).
    width_rad: float


def decode_distance_sensor(
    *,
    current_cm: int,
    min_cm: int,
    max_cm: int,
    orientation: int,
    horizontal_fov_rad: float,
    default_width_rad: float,
) -> DistanceReading | None:
    """Decode DISTANCE_SENSOR; None for a sensor that does not look into the plane.

    Orientation ``k`` in 0..7 (MAV_SENSOR_ROTATION_NONE .. YAW_315) points ``45 k`` degrees
    clockwise from the front, that is ``-k pi/4`` in the scan. A reading above ``max_cm`` is
    "nothing within range" (``inf``); one below ``min_cm`` means something closer than the
    sensor can measure and is taken at ``min_cm``, so the direction stays blocked. The reading
    covers ``horizontal_fov`` when the sender fills it in; ArduPilot sends 0 there (its
    proximity sectors are 45 degrees wide), and then ``default_width_rad`` is used.

    Raises ValueError for ``max_cm <= 0``, ``min_cm > max_cm`` or a negative or non-finite
    ``horizontal_fov``.
    """
    if max_cm <= 0 or not 0 <= min_cm <= max_cm:
        raise ValueError(
            f"min_distance/max_distance: expected 0 <= min <= max, max > 0, got {min_cm} and "
            f"{max_cm}"
        )
    if not (math.isfinite(horizontal_fov_rad) and 0.0 <= horizontal_fov_rad <= 2.0 * math.pi):
        raise ValueError(
            f"horizontal_fov: expected an angle in [0, 2 pi], got {horizontal_fov_rad}"
        )
    if orientation not in PLANAR_SENSOR_ORIENTATIONS:
        return None
    range_m = math.inf if current_cm > max_cm else max(current_cm, min_cm) * 0.01
    return DistanceReading(
        angle_rad=wrap_angle(-orientation * math.pi / 4.0),
        range_m=range_m,
        range_min_m=min_cm * 0.01,
        range_max_m=max_cm * 0.01,
        width_rad=horizontal_fov_rad if horizontal_fov_rad > 0.0 else default_width_rad,
    )
