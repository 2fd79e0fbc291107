"""What a mobile base's loop hands to the recorder, and its one JSON encoding (the log's and
Zenoh's).

Records are immutable values of plain numbers and numpy arrays; the loop passes arrays it will
not modify afterwards, so a record can be encoded later on another thread without a copy.

Every message's time is the tick's stamp on the loop's clock (Unix time in real time): the scan
too, stamped when the loop read it (a driver's own scan stamp is on the monotonic clock).

Decoding maps a ``null`` range (Zenoh's JSON scan) back to ``inf`` (no hit; a ``nan`` range also
reads back as ``inf``; the log's protobuf scan keeps ``inf`` as it is), a ``null`` in the field
arrays to ``nan``, ``selected_rad: null`` to ``None`` (collapsed field).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from nfdrive import __version__
from nfdrive.errors import LogError
from nfdrive.interfaces import FloatArray, Goal2D, Pose2D, RangeScan, VelocityCommand, WorldGeometry
from nfdrive.io import foxglove_wire as wire
from nfdrive.io.foxglove import (
    GOAL_COLOR,
    LINE_LIST,
    LINE_LOOP,
    OBSTACLE_COLOR,
    ORIGIN_POSE,
    FoxgloveMessage,
    contiguous,
    delete_all,
    entity,
    line,
    planar_pose,
    pose_bytes,
    stamp_of,
    time_of,
    yaw_of,
)
from nfdrive.io.health import LoopHealth, decode_health, health_message
from nfdrive.io.messages import (
    BASE_FRAME,
    LASER_FRAME,
    WORLD_FRAME,
    ClockKind,
    Message,
    as_float,
    as_floats,
    field_arrays_message,
    table_or_none,
)
from nfdrive.io.planar.schemas import Mode

__all__ = [
    "RunHeader",
    "TickRecord",
    "beams_evenly_spaced",
    "decode_run_header",
    "decode_scan",
    "decode_tick",
    "field_message",
    "laser_scan",
    "pose_from_pose_message",
    "pose_message",
    "run_header_message",
    "scan_message",
    "scene_message",
    "state_message",
    "tf_message",
]


@dataclass(frozen=True, slots=True, eq=False)
class RunHeader:
    """Written once at the start of a log: what ran, how, and where.

    ``start_stamp_ns`` is the loop clock when the run began (log time of the header and scene);
    ``directions_rad`` the preferred direction of each field neuron.
    """

    robot_id: str
    rate_hz: float
    clock: ClockKind
    seed: int | None
    config_toml: str
    robot_radius_m: float
    range_max_m: float
    directions_rad: FloatArray
    arena: WorldGeometry
    start_stamp_ns: int = 0
    range_min_m: float = 0.0
    nfdrive_version: str = __version__
    #: The parsed config the run used, command-line overrides included, as TOML-shaped tables
    #: (``nfdrive.runtime.config.config_table``); None in logs of versions before 0.x that
    #: carried only ``config_toml``.
    effective_config: Message | None = None


@dataclass(frozen=True, slots=True, eq=False, kw_only=True)
class TickRecord(LoopHealth):
    """Everything recorded about one control tick (the loop's health, :class:`LoopHealth`,
    included).

    ``command`` is what went to the drive, ``controller_command`` what the controller asked for
    before the safety filter. ``selected_index`` is -1 and ``selected_rad`` None when the field
    has collapsed.
    """

    tick: int
    stamp_ns: int
    pose: Pose2D
    scan: RangeScan
    goal: Goal2D
    activation: FloatArray
    stimulus: FloatArray
    selected_index: int
    selected_rad: float | None
    peak_activation: float
    speed_factor: float
    mode: Mode
    command: VelocityCommand
    controller_command: VelocityCommand
    distance_to_goal_m: float
    #: Whether the driver delivered this tick's observation; False: the read failed, the
    #: controller did not run and pose and scan are the last known ones.
    observed: bool = True
    #: Age of the pose and of the scan at the tick (loop time minus their stamps): what the
    #: stale-data rule judged, independent of the clock's epoch.
    pose_age_ns: int = 0
    scan_age_ns: int = 0


# --- encoding -------------------------------------------------------------------------------


def pose_message(tick: TickRecord) -> FoxgloveMessage:
    """``foxglove.PoseInFrame`` of the robot in the world frame."""
    pose = tick.pose
    half = 0.5 * pose.yaw_rad
    at = wire.pose((pose.x_m, pose.y_m, 0.0), (0.0, 0.0, math.sin(half), math.cos(half)))
    return wire.pose_in_frame(tick.stamp_ns, WORLD_FRAME, at)


def scan_message(tick: TickRecord) -> Message:
    """``foxglove.LaserScan`` in the sensor's frame ``laser``, at the tick's stamp.

    start/end angle are the first and last beam angles relative to the heading; Foxglove assumes
    the beams evenly spaced between them (see ``beams_evenly_spaced``). Beams without a hit stay
    ``inf`` (protobuf carries it; Foxglove draws no point for it); Zenoh's JSON says ``null``.
    """
    scan = tick.scan
    angles = scan.angles_rad
    count = len(angles)
    return {
        "timestamp": time_of(tick.stamp_ns),
        "frame_id": LASER_FRAME,
        "pose": ORIGIN_POSE,
        "start_angle": float(angles[0]) if count else 0.0,
        "end_angle": float(angles[-1]) if count else 0.0,
        "ranges": contiguous(scan.ranges_m),
        "intensities": [],
    }


def tf_message(tick: TickRecord) -> FoxgloveMessage:
    """``foxglove.FrameTransforms``: ``base_link`` in ``world`` (the robot's pose) and ``laser``
    on ``base_link`` (the sensor at the robot's centre, as the scan's angles are taken)."""
    pose, stamp = tick.pose, tick.stamp_ns
    half = 0.5 * pose.yaw_rad
    turn = (0.0, 0.0, math.sin(half), math.cos(half))
    return wire.frame_transforms(
        [
            wire.frame_transform(stamp, WORLD_FRAME, BASE_FRAME, (pose.x_m, pose.y_m, 0.0), turn),
            wire.frame_transform(stamp, BASE_FRAME, LASER_FRAME, _ZERO, _UNTURNED),
        ]
    )


_ZERO = (0.0, 0.0, 0.0)
_UNTURNED = (0.0, 0.0, 0.0, 1.0)


def laser_scan(tick: TickRecord) -> FoxgloveMessage:
    """:func:`scan_message` as protobuf (what the log and the live view write every tick; Zenoh
    sends the dict as JSON)."""
    angles = tick.scan.angles_rad
    count = len(angles)
    return wire.laser_scan(
        tick.stamp_ns,
        LASER_FRAME,
        _ORIGIN,
        float(angles[0]) if count else 0.0,
        float(angles[-1]) if count else 0.0,
        tick.scan.ranges_m,
    )


_ORIGIN = pose_bytes(ORIGIN_POSE)


def beams_evenly_spaced(angles_rad: FloatArray) -> bool:
    """Whether beam angles are evenly spaced in order, so LaserScan's start/end angle say all:
    spreading ``count`` beams from the first to the last angle (what the reader does) gives
    them back bit for bit. Anything less exact would make a replay of the log see other
    directions than the controller saw."""
    count = len(angles_rad)
    if count < 3:
        return True
    spread = np.linspace(angles_rad[0], angles_rad[-1], count)
    return bool(np.array_equal(spread, angles_rad))


def _min_range(ranges_m: FloatArray) -> float | None:
    # fmin skips nan; no hit is inf: the nearest hit, or None when there is none.
    nearest = float(np.fmin.reduce(ranges_m)) if ranges_m.size else math.inf
    return nearest if math.isfinite(nearest) else None


def _goal_message(goal: Goal2D) -> Message:
    return {"x_m": goal.x_m, "y_m": goal.y_m, "tolerance_m": goal.tolerance_m}


def _pose2_message(pose: Pose2D) -> Message:
    return {"x_m": pose.x_m, "y_m": pose.y_m, "yaw_rad": pose.yaw_rad}


def command_message(command: VelocityCommand) -> Message:
    """A velocity command as the state and status carry it."""
    return {"linear_mps": command.linear_mps, "angular_radps": command.angular_radps}


def state_message(tick: TickRecord, *, beams_even: bool | None = None) -> Message:
    """``nfdrive.State``; ``beams_even`` (if the caller already knows) skips the spacing check."""
    if beams_even is None:
        beams_even = beams_evenly_spaced(tick.scan.angles_rad)
    return {
        "tick": tick.tick,
        "stamp_ns": tick.stamp_ns,
        "pose": _pose2_message(tick.pose),
        "goal": _goal_message(tick.goal),
        "command": command_message(tick.command),
        "controller_command": command_message(tick.controller_command),
        "selected_index": tick.selected_index,
        "selected_rad": tick.selected_rad,
        "peak_activation": tick.peak_activation,
        "speed_factor": tick.speed_factor,
        "mode": tick.mode.value,
        "distance_to_goal_m": tick.distance_to_goal_m,
        "min_range_m": _min_range(tick.scan.ranges_m),
        **health_message(tick),
        "scan_angles_rad": None if beams_even else contiguous(tick.scan.angles_rad),
        "scan_widths_rad": None
        if tick.scan.widths_rad is None
        else contiguous(tick.scan.widths_rad),
        "observed": tick.observed,
        "pose_age_ns": tick.pose_age_ns,
        "scan_age_ns": tick.scan_age_ns,
    }


def status_message(tick: TickRecord) -> Message:
    """What ``status`` answers about the newest tick (besides the service's own state)."""
    return {
        "stamp_ns": tick.stamp_ns,
        "pose": _pose2_message(tick.pose),
        "goal": _goal_message(tick.goal),
        "distance_to_goal_m": tick.distance_to_goal_m,
        "peak_activation": tick.peak_activation,
        "command": command_message(tick.command),
    }


def field_message(tick: TickRecord) -> Message:
    """``nfdrive.Field``: activation and stimulus per direction."""
    return field_arrays_message(tick.tick, tick.stamp_ns, tick.activation, tick.stimulus)


def run_header_message(header: RunHeader) -> Message:
    """``nfdrive.RunHeader``."""
    arena = header.arena
    return {
        "robot_id": header.robot_id,
        "nfdrive_version": header.nfdrive_version,
        "rate_hz": header.rate_hz,
        "clock": header.clock.value,
        "seed": header.seed,
        "config_toml": header.config_toml,
        "robot_radius_m": header.robot_radius_m,
        "range_max_m": header.range_max_m,
        "range_min_m": header.range_min_m,
        "directions_rad": contiguous(header.directions_rad),
        "start_stamp_ns": header.start_stamp_ns,
        "effective_config": header.effective_config,
        "arena": {
            "name": arena.name,
            "circles": contiguous(arena.circles.reshape(-1, 3)),
            "polygons": [contiguous(p.reshape(-1, 2)) for p in arena.polygons],
            "segments": contiguous(arena.segments.reshape(-1, 4)),
            "start": _pose2_message(arena.start),
            "goal": _goal_message(arena.goal),
        },
    }


#: Height (m) of obstacles drawn in the 3D scene; the arena itself is planar.
SCENE_OBSTACLE_HEIGHT_M = 0.5
#: Width of the lines that draw polygons and walls, m.
SCENE_LINE_THICKNESS_M = 0.05
_START_COLOR = {"r": 0.2, "g": 0.4, "b": 1.0, "a": 1.0}


def _wall(kind: int, points: list[list[float]]) -> Message:
    flat = [(float(x), float(y), 0.0) for x, y in points]
    return line(kind, flat, OBSTACLE_COLOR, SCENE_LINE_THICKNESS_M)


def scene_message(arena: WorldGeometry, stamp_ns: int) -> Message:
    """``foxglove.SceneUpdate`` of the arena: circles as cylinders, polygons as line loops,
    segments as a line list, the goal as a translucent sphere of its tolerance, the start as an
    arrow."""
    height = SCENE_OBSTACLE_HEIGHT_M
    cylinders = [
        {
            "pose": planar_pose(float(x), float(y), 0.0, 0.5 * height),
            "size": {"x": 2.0 * float(r), "y": 2.0 * float(r), "z": height},
            "bottom_scale": 1.0,
            "top_scale": 1.0,
            "color": OBSTACLE_COLOR,
        }
        for x, y, r in arena.circles.reshape(-1, 3)
    ]
    lines = [_wall(LINE_LOOP, polygon.reshape(-1, 2).tolist()) for polygon in arena.polygons]
    segments = arena.segments.reshape(-1, 4)
    if len(segments):
        lines.append(_wall(LINE_LIST, segments.reshape(-1, 2).tolist()))
    goal, start = arena.goal, arena.start
    diameter = 2.0 * goal.tolerance_m
    sphere = {
        "pose": planar_pose(goal.x_m, goal.y_m, 0.0),
        "size": {"x": diameter, "y": diameter, "z": diameter},
        "color": GOAL_COLOR,
    }
    arrow = {
        "pose": planar_pose(start.x_m, start.y_m, start.yaw_rad),
        "shaft_length": 0.3,
        "shaft_diameter": 0.05,
        "head_length": 0.1,
        "head_diameter": 0.12,
        "color": _START_COLOR,
    }
    return {
        "deletions": delete_all(stamp_ns),
        "entities": [
            entity("obstacles", stamp_ns, cylinders=cylinders, lines=lines),
            entity("goal", stamp_ns, spheres=[sphere]),
            entity("start", stamp_ns, arrows=[arrow]),
        ],
    }


# --- decoding -------------------------------------------------------------------------------


def _pose2(data: Mapping[str, Any]) -> Pose2D:
    return Pose2D(as_float(data["x_m"]), as_float(data["y_m"]), as_float(data["yaw_rad"]))


def _goal2(data: Mapping[str, Any]) -> Goal2D:
    return Goal2D(as_float(data["x_m"]), as_float(data["y_m"]), as_float(data["tolerance_m"]))


def _command(data: Mapping[str, Any]) -> VelocityCommand:
    return VelocityCommand(as_float(data["linear_mps"]), as_float(data["angular_radps"]))


def decode_run_header(message: Mapping[str, Any]) -> RunHeader:
    """A RunHeader from its message; LogError if a field is missing or of the wrong kind."""
    try:
        arena = message["arena"]
        return RunHeader(
            robot_id=str(message["robot_id"]),
            nfdrive_version=str(message["nfdrive_version"]),
            rate_hz=as_float(message["rate_hz"]),
            clock=ClockKind(message["clock"]),
            seed=None if message["seed"] is None else int(message["seed"]),
            config_toml=str(message["config_toml"]),
            robot_radius_m=as_float(message["robot_radius_m"]),
            range_max_m=as_float(message["range_max_m"]),
            range_min_m=as_float(message.get("range_min_m", 0.0)),
            directions_rad=as_floats(message["directions_rad"]),
            start_stamp_ns=int(message["start_stamp_ns"]),
            effective_config=table_or_none(message.get("effective_config")),
            arena=WorldGeometry(
                name=str(arena["name"]),
                circles=as_floats(arena["circles"]).reshape(-1, 3),
                polygons=tuple(as_floats(p).reshape(-1, 2) for p in arena["polygons"]),
                segments=as_floats(arena["segments"]).reshape(-1, 4),
                start=_pose2(arena["start"]),
                goal=_goal2(arena["goal"]),
            ),
        )
    except (KeyError, TypeError, ValueError) as exc:
        raise LogError(f"invalid nfdrive.RunHeader message: {exc!r}") from None


def decode_scan(
    message: Mapping[str, Any],
    *,
    range_max_m: float,
    range_min_m: float = 0.0,
    angles_rad: FloatArray | None = None,
    widths_rad: FloatArray | None = None,
) -> RangeScan:
    """A RangeScan from a LaserScan message (range limits come from the RunHeader).

    Without exact ``angles_rad`` (from the state's ``scan_angles_rad``) the beams are spread
    evenly from ``start_angle`` to ``end_angle``, as Foxglove reads them.
    """
    try:
        ranges = as_floats(message["ranges"], null=np.inf)
        if angles_rad is None:
            angles_rad = np.linspace(
                float(message["start_angle"]), float(message["end_angle"]), len(ranges)
            )
        return RangeScan(
            stamp_ns=stamp_of(message["timestamp"]),
            angles_rad=angles_rad,
            ranges_m=ranges,
            range_max_m=range_max_m,
            range_min_m=range_min_m,
            widths_rad=widths_rad,
        )
    except (KeyError, TypeError, ValueError) as exc:
        raise LogError(f"invalid foxglove.LaserScan message: {exc!r}") from None


def decode_tick(
    state: Mapping[str, Any],
    field: Mapping[str, Any],
    scan: Mapping[str, Any],
    *,
    range_max_m: float,
    range_min_m: float = 0.0,
) -> TickRecord:
    """The TickRecord back from its state, field and scan messages."""
    try:
        exact_angles = state.get("scan_angles_rad")
        widths = state.get("scan_widths_rad")
        selected = state["selected_rad"]
        return TickRecord(
            tick=int(state["tick"]),
            stamp_ns=int(state["stamp_ns"]),
            pose=_pose2(state["pose"]),
            scan=decode_scan(
                scan,
                range_max_m=range_max_m,
                range_min_m=range_min_m,
                angles_rad=None if exact_angles is None else as_floats(exact_angles),
                widths_rad=None if widths is None else as_floats(widths),
            ),
            goal=_goal2(state["goal"]),
            activation=as_floats(field["activation"]),
            stimulus=as_floats(field["stimulus"]),
            selected_index=int(state["selected_index"]),
            selected_rad=None if selected is None else float(selected),
            peak_activation=as_float(state["peak_activation"]),
            speed_factor=as_float(state["speed_factor"]),
            mode=Mode(state["mode"]),
            command=_command(state["command"]),
            controller_command=_command(state["controller_command"]),
            distance_to_goal_m=as_float(state["distance_to_goal_m"]),
            observed=bool(state.get("observed", True)),
            pose_age_ns=int(state.get("pose_age_ns", 0)),
            scan_age_ns=int(state.get("scan_age_ns", 0)),
            **decode_health(state),
        )
    except (KeyError, TypeError, ValueError) as exc:
        raise LogError(f"invalid nfdrive.State/Field message: {exc!r}") from None


def pose_from_pose_message(message: Mapping[str, Any]) -> Pose2D:
    """The planar pose of a PoseInFrame message (yaw from the quaternion about z)."""
    pose = message["pose"]
    return Pose2D(
        float(pose["position"]["x"]), float(pose["position"]["y"]), yaw_of(pose["orientation"])
    )
