"""What an arm run hands to the recorder, and its JSON encoding (the log's and Zenoh's; the
conventions and Foxglove's pieces are shared with every kind: :mod:`nfdrive.io.messages`,
:mod:`nfdrive.io.foxglove`).

One tick becomes five messages, written in this order (the field last, so a tick whose field
message is in a cut-off file has all the others before it):

- ``/nfdrive/arm/links`` ``foxglove.SceneUpdate``: the entity ``arm``, its links as a line strip
  through base, shoulder, elbow, wrist and flange, plus capsules (cylinders and joint spheres);
- ``/nfdrive/arm/flange`` ``foxglove.PoseInFrame``: flange position and orientation;
- ``/nfdrive/arm/joints`` ``nfdrive.JointState``: measured and commanded joint positions;
- ``/nfdrive/arm/state`` ``nfdrive.ArmState``: the scalars (and the selected direction);
- ``/nfdrive/arm/field`` ``nfdrive.ArmField``: sphere and arm-angle fields.

Once at the start: ``/nfdrive/arm/run`` (``nfdrive.ArmRunHeader``) and ``/nfdrive/arm/scene``
(obstacles as spheres, cubes and capsules drawn as a cylinder between two spheres; the goal as a
translucent sphere of its tolerance). Events are ``EventRecord`` on ``/nfdrive/event``.

JSON has no ``nan``/``inf``: they are written as ``null``. Decoding maps nulls in arrays and in
``distance_to_goal_m`` back to ``nan`` and a null ``min_clearance_m`` to ``inf`` (no obstacle).
The flange orientation travels as a quaternion: it reads back to within rounding (1e-15).
"""

from __future__ import annotations

import enum
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from nfdrive import __version__
from nfdrive.errors import LogError
from nfdrive.interfaces import ArmGoal, FloatArray
from nfdrive.io import foxglove_wire as wire
from nfdrive.io.arm.schemas import ArmLogMode
from nfdrive.io.foxglove import (
    GOAL_COLOR,
    LINE_STRIP,
    OBSTACLE_COLOR,
    FoxgloveMessage,
    capsule,
    capsule_bytes,
    contiguous,
    delete_all,
    entity,
    frame_transform,
    frame_transforms,
    orientation,
    planar_pose,
    pose,
    pose_bytes,
    rotation_from_quaternion,
    sphere,
    time_of,
)
from nfdrive.io.health import LoopHealth, decode_health, health_message
from nfdrive.io.messages import (
    WORLD_FRAME,
    ClockKind,
    Message,
    as_float,
    as_floats,
    field_arrays_message,
    table_or_none,
)
from nfdrive.kinematics.arm import ArmModel
from nfdrive.kinematics.geometry import Obstacles

__all__ = [
    "JOINT_NAMES",
    "ArmLogMode",
    "ArmRunHeader",
    "ArmTickRecord",
    "arm_field_message",
    "arm_run_header_message",
    "arm_scene_message",
    "arm_state_message",
    "decode_arm_run_header",
    "decode_arm_tick",
    "flange_message",
    "joints_message",
    "links_scene",
    "live_state_message",
    "status_message",
    "tf_message",
]

#: Joint names in ``nfdrive.JointState``, base to flange.
JOINT_NAMES = tuple(f"joint_{index}" for index in range(1, 8))
#: Id of the scene entity that draws the arm on ``/nfdrive/arm/links``.
ARM_ENTITY_ID = "arm"
#: Width of the line strip through the arm's joints, m.
ARM_LINE_THICKNESS_M = 0.02
_ARM_COLOR = {"r": 1.0, "g": 0.55, "b": 0.1, "a": 1.0}
_ARM_CAPSULE_COLOR = {"r": 1.0, "g": 0.55, "b": 0.1, "a": 0.35}


@dataclass(frozen=True, slots=True, eq=False)
class ArmRunHeader:
    """Written once at the start of an arm log: what ran, with which arm, among what.

    ``codebook`` is the ``(N, 3)`` unit direction of each sphere neuron; ``goal_m`` the target
    flange position in the base frame; ``start_stamp_ns`` the loop clock when the run began.
    """

    robot_id: str
    rate_hz: float
    clock: ClockKind
    config_toml: str
    model: ArmModel
    obstacles: Obstacles
    goal_m: tuple[float, float, float]
    goal_tolerance_m: float
    codebook: FloatArray
    start_stamp_ns: int = 0
    nfdrive_version: str = __version__
    #: The parsed config the run used, as TOML-shaped tables (see the planar ``RunHeader``).
    effective_config: Message | None = None


@dataclass(frozen=True, slots=True, eq=False, kw_only=True)
class ArmTickRecord(LoopHealth):
    """Everything recorded about one control tick of the arm (the loop's health,
    :class:`~nfdrive.io.health.LoopHealth`, included).

    ``points_m`` are base, shoulder, elbow, wrist and flange ``(5, 3)``; ``direction`` the
    selected unit movement direction, ``nan`` when not moving (``selected_index`` then -1);
    the arm-angle arrays are the two-neuron field (decrease, increase). ``mode`` is an
    :class:`ArmLogMode` value (``nfdrive.control.arm.ArmMode`` members are accepted and
    converted); ``reason`` says why the arm stops or holds. ``min_clearance_m`` is ``inf``
    without obstacles. Times as in :class:`nfdrive.io.planar.records.TickRecord`.
    """

    tick: int
    stamp_ns: int
    positions_rad: FloatArray
    command_rad: FloatArray
    points_m: FloatArray
    flange_rotation: FloatArray
    arm_angle_rad: float
    activation: FloatArray
    stimulus: FloatArray
    arm_angle_activation: FloatArray
    arm_angle_stimulus: FloatArray
    selected_index: int
    direction: FloatArray
    peak_activation: float
    speed_factor: float
    mode: str
    reason: str
    distance_to_goal_m: float
    min_clearance_m: float
    #: Age of the joint positions at the tick (loop time minus their stamp): what the
    #: stale-data rule judged.
    positions_age_ns: int = 0
    #: The goal the tick aimed at (``cmd/goal`` may change it; None: the header's, as older
    #: logs had it).
    goal: ArmGoal | None = None
    #: Whether the driver delivered this tick's joint positions (False: the read failed, the
    #: controller did not run, the record is the last one held in fault).
    observed: bool = True

    def __post_init__(self) -> None:
        if not isinstance(self.mode, ArmLogMode):
            object.__setattr__(self, "mode", _arm_mode(self.mode))


def _arm_mode(mode: object) -> ArmLogMode:
    value = mode.value if isinstance(mode, enum.Enum) else mode
    if isinstance(value, str) and value in _ARM_MODE_VALUES:
        return ArmLogMode(value)
    known = ", ".join(sorted(_ARM_MODE_VALUES))
    raise ValueError(f"mode: expected one of {known}, got {mode!r}")


_ARM_MODE_VALUES = frozenset(m.value for m in ArmLogMode)


# --- encoding -----------------------------------------------------------------------------


def arm_run_header_message(header: ArmRunHeader) -> Message:
    """``nfdrive.ArmRunHeader``."""
    model, obstacles = header.model, header.obstacles
    x, y, z = header.goal_m
    return {
        "robot_id": header.robot_id,
        "nfdrive_version": header.nfdrive_version,
        "rate_hz": header.rate_hz,
        "clock": header.clock.value,
        "config_toml": header.config_toml,
        "effective_config": header.effective_config,
        "start_stamp_ns": header.start_stamp_ns,
        "model": {
            "name": model.name,
            "d_bs_m": model.d_bs_m,
            "d_se_m": model.d_se_m,
            "d_ew_m": model.d_ew_m,
            "d_wf_m": model.d_wf_m,
            "limits_rad": list(model.limits_rad),
            "max_velocity_radps": list(model.max_velocity_radps),
            "link_radii_m": list(model.link_radii_m),
        },
        "obstacles": {
            "spheres": contiguous(obstacles.spheres),
            "capsules": contiguous(obstacles.capsules),
            "box_centres": contiguous(obstacles.box_centres),
            "box_half_extents": contiguous(obstacles.box_half_extents),
            "box_rotations": contiguous(obstacles.box_rotations),
        },
        "goal": {"x_m": x, "y_m": y, "z_m": z, "tolerance_m": header.goal_tolerance_m},
        "codebook": contiguous(header.codebook),
    }


def arm_scene_message(header: ArmRunHeader, stamp_ns: int) -> Message:
    """``foxglove.SceneUpdate`` of the static scene: obstacles (entity ``obstacles``) and the
    goal (entity ``goal``), after deleting whatever the topic showed before."""
    obstacles = header.obstacles
    spheres = [sphere(row[:3], float(row[3]), OBSTACLE_COLOR) for row in obstacles.spheres]
    cylinders: list[Message] = []
    for row in obstacles.capsules:
        capsule_cylinders, caps = capsule(row[:3], row[3:6], float(row[6]), OBSTACLE_COLOR)
        cylinders += capsule_cylinders
        spheres += caps
    cubes = [
        {
            "pose": pose(centre, orientation(rotation)),
            "size": {"x": 2.0 * float(h[0]), "y": 2.0 * float(h[1]), "z": 2.0 * float(h[2])},
            "color": OBSTACLE_COLOR,
        }
        for centre, h, rotation in zip(
            obstacles.box_centres, obstacles.box_half_extents, obstacles.box_rotations, strict=True
        )
    ]
    goal = sphere(np.asarray(header.goal_m), header.goal_tolerance_m, GOAL_COLOR)
    return {
        "deletions": delete_all(stamp_ns),
        "entities": [
            entity("obstacles", stamp_ns, cubes=cubes, spheres=spheres, cylinders=cylinders),
            entity("goal", stamp_ns, spheres=[goal]),
        ],
    }


def links_scene(tick: ArmTickRecord, model: ArmModel) -> FoxgloveMessage:
    """``foxglove.SceneUpdate`` replacing the entity ``arm``: a line strip through the five
    points (what the reader reads back) and the links' capsules, as protobuf (built straight
    from the numbers: through the SDK's objects it cost 219 us a tick at 500 Hz,
    docs/performance.md, part 8)."""
    points = tick.points_m.tolist()
    strip = wire.line_primitive(
        LINE_STRIP, _LINE_POSE, ARM_LINE_THICKNESS_M, points, _ARM_COLOR_BYTES
    )
    cylinders: list[bytes] = []
    spheres: list[bytes] = []
    for index, radius in enumerate(model.link_radii_m):
        link_cylinders, caps = capsule_bytes(
            points[index], points[index + 1], radius, _ARM_CAPSULE_COLOR_BYTES
        )
        cylinders += link_cylinders
        spheres += caps[1:] if index else caps
    arm = wire.scene_entity(
        tick.stamp_ns,
        WORLD_FRAME,
        ARM_ENTITY_ID,
        spheres=spheres,
        cylinders=cylinders,
        lines=[strip],
    )
    return wire.scene_update([arm])


_LINE_POSE = pose_bytes(planar_pose(0.0, 0.0, 0.0))
_ARM_COLOR_BYTES = wire.color(*_ARM_COLOR.values())
_ARM_CAPSULE_COLOR_BYTES = wire.color(*_ARM_CAPSULE_COLOR.values())


def flange_message(tick: ArmTickRecord) -> FoxgloveMessage:
    """``foxglove.PoseInFrame`` of the flange in the base frame, as protobuf."""
    flange = pose_bytes(pose(tick.points_m[-1], orientation(tick.flange_rotation)))
    return wire.pose_in_frame(tick.stamp_ns, WORLD_FRAME, flange)


#: The frames of the arm's joints, base to flange, as ``/nfdrive/arm/tf`` names them.
JOINT_FRAMES = ("shoulder", "elbow", "wrist", "flange")


def tf_message(tick: ArmTickRecord) -> FoxgloveMessage:
    """``foxglove.FrameTransforms``: each joint's frame in ``world`` (the base frame). The record
    carries the joints' positions and the flange's orientation: shoulder, elbow and wrist frames
    are placed at their joints, world-aligned; the flange frame is placed and turned."""
    stamp, points = tick.stamp_ns, tick.points_m
    frames = [
        frame_transform(stamp, WORLD_FRAME, name, points[index + 1])
        for index, name in enumerate(JOINT_FRAMES[:-1])
    ]
    turn = orientation(tick.flange_rotation)
    frames.append(frame_transform(stamp, WORLD_FRAME, JOINT_FRAMES[-1], points[-1], turn))
    return frame_transforms(frames)


def joints_message(tick: ArmTickRecord) -> Message:
    """``nfdrive.JointState``."""
    return {
        "timestamp": time_of(tick.stamp_ns),
        "tick": tick.tick,
        "stamp_ns": tick.stamp_ns,
        "name": JOINT_NAMES,
        "positions_rad": contiguous(tick.positions_rad),
        "command_rad": contiguous(tick.command_rad),
    }


def arm_state_message(tick: ArmTickRecord) -> Message:
    """``nfdrive.ArmState``."""
    return {
        "tick": tick.tick,
        "stamp_ns": tick.stamp_ns,
        "arm_angle_rad": tick.arm_angle_rad,
        "selected_index": tick.selected_index,
        "direction": contiguous(tick.direction),
        "peak_activation": tick.peak_activation,
        "speed_factor": tick.speed_factor,
        "mode": str(tick.mode),
        "reason": tick.reason,
        "distance_to_goal_m": tick.distance_to_goal_m,
        "min_clearance_m": tick.min_clearance_m,
        "positions_age_ns": tick.positions_age_ns,
        "goal": None if tick.goal is None else _arm_goal_message(tick.goal),
        "observed": tick.observed,
        **health_message(tick),
    }


def live_state_message(tick: ArmTickRecord) -> Message:
    """The arm's ``state`` on Zenoh: the log's ``nfdrive.ArmState`` (mode, arm angle, the sphere
    field's peak, lifecycle and fault) with the joints (measured and commanded) and the flange
    pose (position and orientation, base frame) of the same tick."""
    x, y, z = (float(v) for v in tick.points_m[-1])
    return {
        **arm_state_message(tick),
        "positions_rad": contiguous(tick.positions_rad),
        "command_rad": contiguous(tick.command_rad),
        "flange": {"x_m": x, "y_m": y, "z_m": z, "orientation": orientation(tick.flange_rotation)},
    }


def status_message(tick: ArmTickRecord) -> Message:
    """What ``status`` answers about the newest tick (besides the service's own state)."""
    x, y, z = (float(v) for v in tick.points_m[-1])
    return {
        "stamp_ns": tick.stamp_ns,
        "flange": {"x_m": x, "y_m": y, "z_m": z},
        "distance_to_goal_m": tick.distance_to_goal_m,
        "peak_activation": tick.peak_activation,
        "positions_rad": contiguous(tick.positions_rad),
        "command_rad": contiguous(tick.command_rad),
        "arm_angle_rad": tick.arm_angle_rad,
    }


def arm_field_message(tick: ArmTickRecord) -> Message:
    """``nfdrive.ArmField``."""
    return {
        **field_arrays_message(tick.tick, tick.stamp_ns, tick.activation, tick.stimulus),
        "arm_angle_activation": contiguous(tick.arm_angle_activation),
        "arm_angle_stimulus": contiguous(tick.arm_angle_stimulus),
    }


# --- decoding -----------------------------------------------------------------------------


def _shaped(values: Any, shape: tuple[int, ...], what: str) -> FloatArray:
    array = as_floats(values)
    try:
        return array.reshape(shape)
    except ValueError:
        raise ValueError(f"{what}: expected shape {shape}, got {array.shape}") from None


def decode_arm_run_header(message: Mapping[str, Any]) -> ArmRunHeader:
    """An ArmRunHeader from its message; LogError if a field is missing or invalid."""
    try:
        model, obstacles, goal = message["model"], message["obstacles"], message["goal"]
        return ArmRunHeader(
            robot_id=str(message["robot_id"]),
            nfdrive_version=str(message["nfdrive_version"]),
            rate_hz=as_float(message["rate_hz"]),
            clock=ClockKind(message["clock"]),
            config_toml=str(message["config_toml"]),
            effective_config=table_or_none(message.get("effective_config")),
            start_stamp_ns=int(message["start_stamp_ns"]),
            model=ArmModel(
                name=str(model["name"]),
                d_bs_m=as_float(model["d_bs_m"]),
                d_se_m=as_float(model["d_se_m"]),
                d_ew_m=as_float(model["d_ew_m"]),
                d_wf_m=as_float(model["d_wf_m"]),
                limits_rad=tuple(float(v) for v in model["limits_rad"]),
                max_velocity_radps=tuple(float(v) for v in model["max_velocity_radps"]),
                link_radii_m=_four(model["link_radii_m"]),
            ),
            obstacles=Obstacles(
                spheres=_shaped(obstacles["spheres"], (-1, 4), "spheres"),
                capsules=_shaped(obstacles["capsules"], (-1, 7), "capsules"),
                box_centres=_shaped(obstacles["box_centres"], (-1, 3), "box_centres"),
                box_half_extents=_shaped(
                    obstacles["box_half_extents"], (-1, 3), "box_half_extents"
                ),
                box_rotations=_shaped(obstacles["box_rotations"], (-1, 3, 3), "box_rotations"),
            ),
            goal_m=(as_float(goal["x_m"]), as_float(goal["y_m"]), as_float(goal["z_m"])),
            goal_tolerance_m=as_float(goal["tolerance_m"]),
            codebook=_shaped(message["codebook"], (-1, 3), "codebook"),
        )
    except (KeyError, TypeError, ValueError) as exc:
        raise LogError(f"invalid nfdrive.ArmRunHeader message: {exc!r}") from None


def _arm_goal_message(goal: ArmGoal) -> Message:
    return {"x_m": goal.x_m, "y_m": goal.y_m, "z_m": goal.z_m, "tolerance_m": goal.tolerance_m}


def _arm_goal(message: Any) -> ArmGoal | None:
    if message is None:
        return None
    return ArmGoal(
        as_float(message["x_m"]),
        as_float(message["y_m"]),
        as_float(message["z_m"]),
        as_float(message["tolerance_m"]),
    )


def _four(values: Any) -> tuple[float, float, float, float]:
    a, b, c, d = (float(v) for v in values)
    return a, b, c, d


def _arm_points(links: Mapping[str, Any]) -> FloatArray:
    for drawn in links["entities"]:
        if drawn["id"] == ARM_ENTITY_ID:
            points = drawn["lines"][0]["points"]
            return np.array([[p["x"], p["y"], p["z"]] for p in points], dtype=np.float64)
    raise KeyError(f"no entity {ARM_ENTITY_ID!r}")


def decode_arm_tick(
    state: Mapping[str, Any],
    field: Mapping[str, Any],
    joints: Mapping[str, Any],
    links: Mapping[str, Any],
    flange: Mapping[str, Any],
) -> ArmTickRecord:
    """The ArmTickRecord back from its five messages; LogError if one is not nfdrive's."""
    try:
        clearance = state["min_clearance_m"]
        quaternion = flange["pose"]["orientation"]
        return ArmTickRecord(
            tick=int(state["tick"]),
            stamp_ns=int(state["stamp_ns"]),
            positions_rad=_shaped(joints["positions_rad"], (7,), "positions_rad"),
            command_rad=_shaped(joints["command_rad"], (7,), "command_rad"),
            points_m=_shaped(_arm_points(links), (5, 3), "points_m"),
            flange_rotation=rotation_from_quaternion(
                float(quaternion["x"]),
                float(quaternion["y"]),
                float(quaternion["z"]),
                float(quaternion["w"]),
            ),
            arm_angle_rad=as_float(state["arm_angle_rad"]),
            activation=as_floats(field["activation"]),
            stimulus=as_floats(field["stimulus"]),
            arm_angle_activation=_shaped(field["arm_angle_activation"], (2,), "arm angle"),
            arm_angle_stimulus=_shaped(field["arm_angle_stimulus"], (2,), "arm angle"),
            selected_index=int(state["selected_index"]),
            direction=_shaped(state["direction"], (3,), "direction"),
            peak_activation=as_float(state["peak_activation"]),
            speed_factor=as_float(state["speed_factor"]),
            mode=ArmLogMode(state["mode"]),
            reason=str(state["reason"]),
            distance_to_goal_m=as_float(state["distance_to_goal_m"]),
            min_clearance_m=math.inf if clearance is None else float(clearance),
            positions_age_ns=int(state.get("positions_age_ns", 0)),
            goal=_arm_goal(state.get("goal")),
            observed=bool(state.get("observed", True)),
            **decode_health(state),
        )
    except (KeyError, TypeError, ValueError, IndexError) as exc:
        raise LogError(f"invalid nfdrive arm tick messages: {exc!r}") from None
