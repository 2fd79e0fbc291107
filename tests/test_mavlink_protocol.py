"""MAVLink decoding and frames without a link: OBSTACLE_DISTANCE, DISTANCE_SENSOR, NED <-> world,
set-points per autopilot, EKF origins, the options' validation, and our constants against
pymavlink's dialect."""

from __future__ import annotations

import math

import numpy as np
import pytest

from nfdrive.drivers.mavlink import MavlinkConfig
from nfdrive.drivers.mavlink._pymavlink import mavlink
from nfdrive.drivers.mavlink.protocol import (
    OBSTACLE_SECTORS,
    TYPE_MASK_POSITION_XY,
    TYPE_MASK_VELOCITY_YAW_RATE,
    UINT16_MAX,
    DistanceReading,
    GeoOrigin,
    LocalOrigin,
    MavAutopilot,
    MavCmd,
    MavFrame,
    MavResult,
    MavType,
    MsgId,
    Px4MainMode,
    RoverMode,
    SectorRanges,
    decode_distance_sensor,
    decode_obstacle_distance,
    mode_name,
    px4_custom_mode,
    rover_setpoint,
)
from nfdrive.interfaces import Pose2D

BODY = int(MavFrame.BODY_FRD)
DEG = math.pi / 180.0


def decode(distances: list[int], **overrides: float) -> SectorRanges:
    fields: dict[str, float] = {
        "increment_deg": 5,
        "increment_f_deg": 0.0,
        "angle_offset_deg": 0.0,
        "min_distance_cm": 20,
        "max_distance_cm": 5000,
        "frame": BODY,
        "vehicle_yaw_ned_rad": 0.0,
    }
    fields.update(overrides)
    return decode_obstacle_distance(
        distances,
        increment_deg=int(fields["increment_deg"]),
        increment_f_deg=fields["increment_f_deg"],
        angle_offset_deg=fields["angle_offset_deg"],
        min_distance_cm=int(fields["min_distance_cm"]),
        max_distance_cm=int(fields["max_distance_cm"]),
        frame=int(fields["frame"]),
        vehicle_yaw_ned_rad=fields["vehicle_yaw_ned_rad"],
    )


def test_obstacle_distance_sectors_run_clockwise_from_the_front() -> None:
    d = [1000] * OBSTACLE_SECTORS
    s = decode_obstacle_distance(
        d,
        increment_deg=5,
        increment_f_deg=0.0,
        angle_offset_deg=0.0,
        min_distance_cm=20,
        max_distance_cm=5000,
        frame=BODY,
        vehicle_yaw_ned_rad=0.0,
    )
    assert len(s.angles_rad) == OBSTACLE_SECTORS
    # Element 1 is 5 degrees clockwise, i.e. -5 degrees in the scan; element 18 is right.
    assert s.angles_rad[0] == pytest.approx(0.0)
    assert s.angles_rad[1] == pytest.approx(-5 * DEG)
    assert s.angles_rad[18] == pytest.approx(-90 * DEG)
    assert s.angles_rad[54] == pytest.approx(90 * DEG)
    assert np.all(s.ranges_m == pytest.approx(10.0))
    # Each element is a sector as wide as the increment.
    assert np.all(s.widths_rad == pytest.approx(5 * DEG))
    assert s.range_max_m == 50.0
    assert s.range_min_m == pytest.approx(0.2)


def test_increment_f_overrides_increment_and_may_turn_counter_clockwise() -> None:
    d = [500] * OBSTACLE_SECTORS
    s = decode(d, increment_deg=10, increment_f_deg=2.5)
    assert s.angles_rad[4] == pytest.approx(-10 * DEG)
    assert s.widths_rad[4] == pytest.approx(2.5 * DEG)
    ccw = decode(d, increment_deg=10, increment_f_deg=-2.5)
    assert ccw.angles_rad[4] == pytest.approx(10 * DEG)
    plain = decode(d, increment_deg=10)
    assert plain.angles_rad[4] == pytest.approx(-40 * DEG)


def test_angle_offset_moves_element_zero() -> None:
    d = [500] * OBSTACLE_SECTORS
    s = decode(d, angle_offset_deg=-90.0, increment_deg=1)
    angles = s.angles_rad
    assert angles[0] == pytest.approx(90 * DEG)  # 90 degrees counter-clockwise: left
    assert angles[45] == pytest.approx(45 * DEG)
    # A narrow sensor: 72 one-degree elements from -36 degrees, centred on the front.
    narrow = decode(d, angle_offset_deg=-36.0, increment_deg=1)
    a = narrow.angles_rad
    assert a.max() == pytest.approx(36 * DEG)
    assert a.min() == pytest.approx(-35 * DEG)


def test_unknown_nothing_there_and_invalid_values() -> None:
    d = [UINT16_MAX] * OBSTACLE_SECTORS
    d[0] = 0  # touching
    d[1] = 19  # below min_distance: taken as measured
    d[2] = 5000  # at max_distance: an obstacle
    d[3] = 5001  # max + 1: nothing there
    d[4] = 6000  # neither: invalid
    s = decode(d)
    ranges = s.ranges_m
    angles = s.angles_rad
    assert list(ranges) == [0.0, 0.19, 50.0, math.inf]
    assert angles[3] == pytest.approx(-15 * DEG)
    assert s.invalid == 1
    assert s.unknown == OBSTACLE_SECTORS - 4


def test_north_aligned_frames_use_the_vehicle_yaw() -> None:
    d = [UINT16_MAX] * OBSTACLE_SECTORS
    d[0] = 300  # an obstacle due north
    for frame in (MavFrame.GLOBAL, MavFrame.LOCAL_NED):
        # Heading east (NED yaw +90 degrees): north is 90 degrees to the left.
        s = decode(d, frame=int(frame), vehicle_yaw_ned_rad=math.pi / 2)
        assert s.angles_rad[0] == pytest.approx(math.pi / 2)
    with pytest.raises(ValueError, match="yaw"):
        decode(d, frame=int(MavFrame.GLOBAL), vehicle_yaw_ned_rad=math.nan)


@pytest.mark.parametrize(
    ("overrides", "match"),
    [
        ({"increment_deg": 0}, "increment"),
        ({"increment_f_deg": math.nan}, "increment_f"),
        ({"angle_offset_deg": math.inf}, "angle_offset"),
        ({"min_distance_cm": 900, "max_distance_cm": 100}, "min_distance"),
        ({"max_distance_cm": 0, "min_distance_cm": 0}, "max"),
        ({"frame": int(MavFrame.BODY_NED)}, "frame"),
    ],
)
def test_malformed_obstacle_distance_raises(overrides: dict[str, float], match: str) -> None:
    with pytest.raises(ValueError, match=match):
        decode([100] * OBSTACLE_SECTORS, **overrides)


def distance(
    current_cm: int = 250,
    min_cm: int = 20,
    max_cm: int = 4000,
    orientation: int = 0,
    fov: float = 0,
) -> DistanceReading | None:
    return decode_distance_sensor(
        current_cm=current_cm,
        min_cm=min_cm,
        max_cm=max_cm,
        orientation=orientation,
        horizontal_fov_rad=fov,
        default_width_rad=45 * DEG,
    )


def test_distance_sensor_orientation_maps_to_scan_angles() -> None:
    for k in range(8):
        r = distance(orientation=k)
        assert r is not None
        expected = math.remainder(-k * math.pi / 4, 2 * math.pi)
        assert math.cos(r.angle_rad - expected) == pytest.approx(1.0)
        assert r.range_m == pytest.approx(2.5)
    right = distance(orientation=2)
    assert right is not None
    assert right.angle_rad == pytest.approx(-math.pi / 2)  # YAW_90: to the right
    # Down, up and custom orientations do not look into the plane.
    for orientation in (24, 25, 100):
        assert distance(orientation=orientation) is None
    far = distance(current_cm=4001)
    near = distance(current_cm=5)
    assert far is not None
    assert far.range_m == math.inf
    assert near is not None
    assert near.range_m == pytest.approx(0.2)
    with pytest.raises(ValueError, match="min_distance"):
        distance(current_cm=50, min_cm=500, max_cm=100)
    with pytest.raises(ValueError, match="horizontal_fov"):
        distance(fov=math.nan)


def test_distance_sensor_width_is_its_field_of_view_or_the_configured_sector() -> None:
    """ArduPilot's proximity sectors come with horizontal_fov 0 (GCS_Common.cpp,
    send_proximity): the configured width (45 degrees) stands in; PX4 fills h_fov in."""
    ardupilot = distance(fov=0.0)
    px4 = distance(fov=10 * DEG)
    assert ardupilot is not None
    assert px4 is not None
    assert ardupilot.width_rad == pytest.approx(45 * DEG)
    assert px4.width_rad == pytest.approx(10 * DEG)


def test_ned_maps_to_the_world_with_counter_clockwise_yaw() -> None:
    origin = LocalOrigin()
    # 10 m north, 5 m east, heading east (NED yaw +90 degrees = clockwise from north).
    pose = origin.to_world(10.0, 5.0, math.pi / 2)
    assert pose.x_m == pytest.approx(10.0)
    assert pose.y_m == pytest.approx(-5.0)
    assert pose.yaw_rad == pytest.approx(-math.pi / 2)
    placed = LocalOrigin(100.0, 50.0, math.pi / 2)
    p = placed.to_world(10.0, 0.0, 0.0)  # north is the world's +y here
    assert (p.x_m, p.y_m, p.yaw_rad) == pytest.approx((100.0, 60.0, math.pi / 2))
    for world in (Pose2D(3.0, -4.0, 2.5), Pose2D(-7.0, 1.0, -0.3)):
        n, e, yaw = placed.to_ned(world)
        back = placed.to_world(n, e, yaw)
        assert (back.x_m, back.y_m, back.yaw_rad) == pytest.approx(
            (world.x_m, world.y_m, world.yaw_rad)
        )


def test_ardupilot_setpoint_carries_the_signed_forward_speed_in_vx_of_the_body_frame() -> None:
    """Rover/GCS_Mavlink.cpp handle_set_position_target_local_ned: with a yaw rate the
    direction of travel is the sign of vx, in every frame; vy adds to the speed, never to the
    direction. So: BODY_NED, vx = forward speed, vy = 0, whatever the heading."""
    forward = rover_setpoint(
        MavAutopilot.ARDUPILOTMEGA,
        2.0,
        0.5,
        course_lookahead_s=0.5,
        turn_speed_mps=0.05,
        hold_ned_m=(1.0, 2.0),
    )
    assert forward.frame is MavFrame.BODY_NED
    assert (forward.vx_mps, forward.vy_mps) == (2.0, 0.0)
    assert forward.yaw_rate_radps == -0.5  # a left turn is counter-clockwise: negative in NED
    assert forward.type_mask == TYPE_MASK_VELOCITY_YAW_RATE
    back = rover_setpoint(
        MavAutopilot.ARDUPILOTMEGA,
        -1.0,
        0.0,
        course_lookahead_s=0.5,
        turn_speed_mps=0.05,
        hold_ned_m=None,
    )
    assert back.vx_mps == -1.0  # reversing is a negative vx
    stop = rover_setpoint(
        MavAutopilot.ARDUPILOTMEGA,
        0.0,
        0.0,
        course_lookahead_s=0.5,
        turn_speed_mps=0.05,
        hold_ned_m=(1.0, 2.0),
    )
    assert (stop.vx_mps, stop.vy_mps, stop.yaw_rate_radps) == (0.0, 0.0, 0.0)
    # Velocity (bits 3-5) and yaw rate (bit 11) used; position, acceleration, yaw ignored.
    assert TYPE_MASK_VELOCITY_YAW_RATE == 1479
    assert TYPE_MASK_VELOCITY_YAW_RATE & 0b111_000 == 0
    assert TYPE_MASK_VELOCITY_YAW_RATE & 0x800 == 0
    assert TYPE_MASK_VELOCITY_YAW_RATE & 0x1C0 == 0x1C0


def test_px4_setpoint_points_the_velocity_along_the_course_and_holds_position_to_stop() -> None:
    """PX4's rover takes speed = norm(v) and yaw = atan2(v) of the velocity, not the yaw rate
    (DifferentialOffboardMode::offboardControl)."""
    left = rover_setpoint(
        MavAutopilot.PX4, 2.0, 0.5, course_lookahead_s=0.5, turn_speed_mps=0.05, hold_ned_m=None
    )
    assert left.frame is MavFrame.BODY_NED
    assert math.hypot(left.vx_mps, left.vy_mps) == pytest.approx(2.0)
    # 0.5 rad/s to the left for 0.5 s: a course 0.25 rad counter-clockwise (negative in FRD).
    assert math.atan2(left.vy_mps, left.vx_mps) == pytest.approx(-0.25)
    in_place = rover_setpoint(
        MavAutopilot.PX4, 0.0, -1.0, course_lookahead_s=0.5, turn_speed_mps=0.05, hold_ned_m=None
    )
    assert math.hypot(in_place.vx_mps, in_place.vy_mps) == pytest.approx(0.05)
    assert math.atan2(in_place.vy_mps, in_place.vx_mps) == pytest.approx(math.pi / 2)  # right
    stop = rover_setpoint(
        MavAutopilot.PX4,
        0.0,
        0.0,
        course_lookahead_s=0.5,
        turn_speed_mps=0.05,
        hold_ned_m=(3.0, -4.0),
    )
    assert stop.frame is MavFrame.LOCAL_NED
    assert stop.type_mask == TYPE_MASK_POSITION_XY
    assert (stop.x_m, stop.y_m) == (3.0, -4.0)
    assert TYPE_MASK_POSITION_XY & 0b11 == 0  # x and y used, everything else ignored
    assert TYPE_MASK_POSITION_XY | 0b11 == 0xDFF


def test_geo_origin_distance_and_shift_agree() -> None:
    home = GeoOrigin(481_000_000, 115_000_000, 520_000)
    moved = home.shifted(2.0, 1.0)
    assert home.distance_m(moved) == pytest.approx(math.hypot(2.0, 1.0), abs=0.02)
    assert home.distance_m(home) == 0.0


def test_our_constants_match_the_dialect() -> None:
    pairs = {
        MavType.ONBOARD_CONTROLLER: mavlink.MAV_TYPE_ONBOARD_CONTROLLER,
        MavType.GROUND_ROVER: mavlink.MAV_TYPE_GROUND_ROVER,
        MavAutopilot.ARDUPILOTMEGA: mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
        MavAutopilot.PX4: mavlink.MAV_AUTOPILOT_PX4,
        MavAutopilot.INVALID: mavlink.MAV_AUTOPILOT_INVALID,
        MavFrame.LOCAL_NED: mavlink.MAV_FRAME_LOCAL_NED,
        MavFrame.BODY_FRD: mavlink.MAV_FRAME_BODY_FRD,
        MavFrame.BODY_NED: mavlink.MAV_FRAME_BODY_NED,
        MavCmd.DO_SET_MODE: mavlink.MAV_CMD_DO_SET_MODE,
        MavCmd.COMPONENT_ARM_DISARM: mavlink.MAV_CMD_COMPONENT_ARM_DISARM,
        MavCmd.SET_MESSAGE_INTERVAL: mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
        MavResult.DENIED: mavlink.MAV_RESULT_DENIED,
        MavResult.IN_PROGRESS: mavlink.MAV_RESULT_IN_PROGRESS,
        MsgId.OBSTACLE_DISTANCE: mavlink.MAVLINK_MSG_ID_OBSTACLE_DISTANCE,
        MsgId.DISTANCE_SENSOR: mavlink.MAVLINK_MSG_ID_DISTANCE_SENSOR,
        MsgId.LOCAL_POSITION_NED: mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
        MsgId.ATTITUDE: mavlink.MAVLINK_MSG_ID_ATTITUDE,
        RoverMode.GUIDED: mavlink.ROVER_MODE_GUIDED,
        RoverMode.MANUAL: mavlink.ROVER_MODE_MANUAL,
    }
    for ours, theirs in pairs.items():
        assert int(ours) == theirs, ours
    assert mavlink.WIRE_PROTOCOL_VERSION == "2.0"
    assert px4_custom_mode(Px4MainMode.OFFBOARD) == 6 << 16
    assert mode_name(MavAutopilot.PX4, px4_custom_mode(Px4MainMode.OFFBOARD)) == "OFFBOARD"
    assert mode_name(MavAutopilot.ARDUPILOTMEGA, 15) == "GUIDED"


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("connection", "udpin:127.0.0.1:99999"),
        ("connection", "udpin::14550"),
        ("connection", "bogus"),
        ("target_system", 0),
        ("source_component", 256),
        ("heartbeat_timeout_s", 0.5),
        ("stream_rate_hz", -1.0),
        ("origin_yaw_rad", math.nan),
        ("heartbeat_rate_hz", 500.0),
        ("init_timeout_s", 0.0),
        ("obey_ratio", 1.0),
        ("origin_lon_deg", 11.0),
        ("distance_sensor_width_deg", 0.0),
    ],
)
def test_options_are_validated(field: str, value: object) -> None:
    with pytest.raises(ValueError, match=f"^{field}: expected"):
        MavlinkConfig(**{field: value})  # type: ignore[arg-type]
    assert MavlinkConfig().source_component == 191
