"""The channel table of an arm run's MCAP log, with its JSON Schemas.

Conventions as for the mobile base (:mod:`nfdrive.io.messages`: ``foxglove.*`` channels protobuf
in Foxglove's official schemas, nfdrive's own JSON with our JSON Schemas; the fixed frame
``world`` is the arm's base frame). The ``foxglove.*`` channels show the arm in Foxglove's 3D
panel: ``/nfdrive/arm/scene`` (obstacles and goal, once), ``/nfdrive/arm/links`` (the links,
every tick, replacing the entity ``arm``), ``/nfdrive/arm/tf`` (the joints' frames),
``/nfdrive/arm/field/sphere`` (the sphere field's activation and stimulus on a sphere
around the flange); the ``nfdrive.*`` channels carry what the analysis reads back.
"""

from __future__ import annotations

from enum import StrEnum

from nfdrive.io import json_schema as js
from nfdrive.io.health import HEALTH_PROPERTIES
from nfdrive.io.json_schema import JsonSchema, time_schema
from nfdrive.io.messages import EVENT_SCHEMA, EVENT_TOPIC, LOG_TOPIC, ChannelSpec, ClockKind

__all__ = [
    "ARM_CHANNELS",
    "ARM_FIELD_SCHEMA",
    "ARM_RUN_HEADER_SCHEMA",
    "ARM_STATE_SCHEMA",
    "JOINT_STATE_SCHEMA",
    "ArmLogMode",
    "ArmTopic",
]


class ArmTopic(StrEnum):
    """Every topic of an arm run's log."""

    RUN = "/nfdrive/arm/run"
    SCENE = "/nfdrive/arm/scene"
    LINKS = "/nfdrive/arm/links"
    FLANGE = "/nfdrive/arm/flange"
    TF = "/nfdrive/arm/tf"
    JOINTS = "/nfdrive/arm/joints"
    STATE = "/nfdrive/arm/state"
    SPHERE = "/nfdrive/arm/field/sphere"
    FIELD = "/nfdrive/arm/field"
    EVENT = EVENT_TOPIC
    LOG = LOG_TOPIC


class ArmLogMode(StrEnum):
    """What the arm is doing at a tick, as the log records it: the arm controller's modes
    (``nfdrive.control.arm.ArmMode`` values) and the service's own."""

    MOVING = "moving"
    REACHED = "reached"
    COLLAPSED = "collapsed"
    BLOCKED = "blocked"
    NO_SOLUTION = "no_solution"
    UNREACHABLE = "unreachable"
    GOAL_IN_OBSTACLE = "goal_in_obstacle"
    STOPPED = "stopped"
    #: No goal yet: holding, waiting for ``cmd/goal`` (a config without ``[goal]``).
    IDLE = "idle"
    ESTOP = "estop"
    FAULT = "fault"
    COLLIDED = "collided"


_NUMBERS: JsonSchema = {"type": "array", "items": {"type": "number"}}
_NULLABLE_NUMBERS: JsonSchema = {"type": "array", "items": {"type": ["number", "null"]}}


def _numbers(description: str) -> JsonSchema:
    return {**_NUMBERS, "description": description}


def _nullable_numbers(description: str) -> JsonSchema:
    return {**_NULLABLE_NUMBERS, "description": description}


def _rows(description: str) -> JsonSchema:
    return js.array(_NUMBERS, description)


JOINT_STATE_SCHEMA: JsonSchema = js.titled(
    js.obj(
        None,
        "Joint positions of one tick: measured and commanded",
        {
            "timestamp": time_schema("Loop clock of the tick"),
            "tick": js.integer("Tick counter from 0", 0),
            "stamp_ns": js.STAMP_NS,
            "name": js.array({"type": "string"}, "Joint names, base to flange"),
            "positions_rad": _numbers("Measured joint positions"),
            "command_rad": _numbers("Commanded joint positions for the next period"),
        },
    ),
    "nfdrive.JointState",
)

ARM_STATE_SCHEMA: JsonSchema = js.titled(
    js.obj(
        None,
        "One control tick of the arm: what the controller chose and why",
        {
            "tick": js.integer("Tick counter from 0", 0),
            "stamp_ns": js.STAMP_NS,
            "arm_angle_rad": js.number("Arm angle (rotation of the elbow about shoulder-wrist)"),
            "selected_index": js.integer("Index of the selected sphere neuron, -1 when none"),
            "direction": _nullable_numbers(
                "Selected unit movement direction [x, y, z] in the base frame, nulls when not "
                "moving"
            ),
            "peak_activation": js.number("Activation at the selected peak (or the field maximum)"),
            "speed_factor": js.number("Speed scaling 0..1 from the readout"),
            "mode": js.enum_of(ArmLogMode),
            "reason": js.string("Why the arm stops or holds, empty while moving"),
            "distance_to_goal_m": {
                "type": ["number", "null"],
                "description": "Distance from the flange to the goal, null without one",
            },
            "min_clearance_m": {
                "type": ["number", "null"],
                "description": "Smallest link-obstacle clearance, null without obstacles",
            },
            "positions_age_ns": js.integer(
                "Age of the joint positions at the tick (loop time minus their stamp)"
            ),
            "goal": {
                "type": ["object", "null"],
                "description": "The goal the tick aimed at (base frame; cmd/goal may change "
                "it), null in the log: the run header's; null on Zenoh's state in mode idle: "
                "no goal yet",
                "properties": {
                    "x_m": {"type": "number"},
                    "y_m": {"type": "number"},
                    "z_m": {"type": "number"},
                    "tolerance_m": {"type": "number"},
                },
                "required": ["x_m", "y_m", "z_m", "tolerance_m"],
            },
            "observed": js.boolean(
                "Whether the driver delivered this tick's joint positions (false: the "
                "controller did not run, the record is the last one, held in fault)"
            ),
            **HEALTH_PROPERTIES,
        },
    ),
    "nfdrive.ArmState",
)

ARM_FIELD_SCHEMA: JsonSchema = js.titled(
    js.obj(
        None,
        "The arm's two fields of one tick; the sphere's directions are in the ArmRunHeader",
        {
            "tick": js.integer("Tick counter from 0", 0),
            "stamp_ns": js.STAMP_NS,
            "activation": _nullable_numbers("Sphere field activation per direction"),
            "stimulus": _nullable_numbers("Sphere field stimulus per direction"),
            "arm_angle_activation": _nullable_numbers("Arm-angle field: decrease, increase"),
            "arm_angle_stimulus": _nullable_numbers("Arm-angle stimulus: decrease, increase"),
        },
    ),
    "nfdrive.ArmField",
)

ARM_RUN_HEADER_SCHEMA: JsonSchema = js.titled(
    js.obj(
        None,
        "Written once at the start of an arm run: what ran, with which arm, among what",
        {
            "robot_id": js.string("Identifier of the robot"),
            "nfdrive_version": js.string("nfdrive version that wrote the log"),
            "rate_hz": js.number("Loop rate"),
            "clock": js.enum_of(ClockKind),
            "config_toml": js.string("The service config as given"),
            "effective_config": {
                "type": ["object", "null"],
                "description": "The parsed config the run used, command-line overrides "
                "included, as TOML-shaped tables (what replay builds its controller from)",
            },
            "start_stamp_ns": js.STAMP_NS,
            "model": js.obj(
                None,
                "The arm (nfdrive.kinematics.arm.ArmModel)",
                {
                    "name": js.string("Model name"),
                    "d_bs_m": js.number("Base to shoulder"),
                    "d_se_m": js.number("Shoulder to elbow"),
                    "d_ew_m": js.number("Elbow to wrist"),
                    "d_wf_m": js.number("Wrist to flange"),
                    "limits_rad": _numbers("Symmetric joint position limits"),
                    "max_velocity_radps": _numbers("Joint velocity limits"),
                    "link_radii_m": _numbers("Capsule radii: base, upper arm, forearm, hand"),
                },
            ),
            "obstacles": js.obj(
                None,
                "Static obstacles in the base frame",
                {
                    "spheres": _rows("[x, y, z, r] per sphere"),
                    "capsules": _rows("[ax, ay, az, bx, by, bz, r] per capsule"),
                    "box_centres": _rows("[x, y, z] per box"),
                    "box_half_extents": _rows("[hx, hy, hz] per box"),
                    "box_rotations": js.array(_rows("3x3, columns are the box axes"), "Per box"),
                },
            ),
            "goal": js.obj(
                None,
                "Target flange position and how close counts as reached",
                {
                    "x_m": js.number("x"),
                    "y_m": js.number("y"),
                    "z_m": js.number("z"),
                    "tolerance_m": js.number("radius"),
                },
            ),
            "codebook": _rows("[x, y, z] unit movement direction per sphere neuron"),
        },
    ),
    "nfdrive.ArmRunHeader",
)

#: Every channel of an arm log, in registration order.
ARM_CHANNELS: tuple[ChannelSpec, ...] = (
    ChannelSpec(ArmTopic.RUN, "nfdrive.ArmRunHeader", ARM_RUN_HEADER_SCHEMA),
    ChannelSpec.foxglove(ArmTopic.SCENE, "foxglove.SceneUpdate"),
    ChannelSpec.foxglove(ArmTopic.LINKS, "foxglove.SceneUpdate"),
    ChannelSpec.foxglove(ArmTopic.FLANGE, "foxglove.PoseInFrame"),
    ChannelSpec.foxglove(ArmTopic.TF, "foxglove.FrameTransforms"),
    ChannelSpec(ArmTopic.JOINTS, "nfdrive.JointState", JOINT_STATE_SCHEMA),
    ChannelSpec(ArmTopic.STATE, "nfdrive.ArmState", ARM_STATE_SCHEMA),
    ChannelSpec.foxglove(ArmTopic.SPHERE, "foxglove.PointCloud"),
    ChannelSpec(ArmTopic.FIELD, "nfdrive.ArmField", ARM_FIELD_SCHEMA),
    ChannelSpec(ArmTopic.EVENT, "nfdrive.Event", EVENT_SCHEMA),
    ChannelSpec.foxglove(ArmTopic.LOG, "foxglove.Log"),
)
