"""The channel table of a mobile base's MCAP log (and of the live view), with the JSON Schemas
of nfdrive's own messages.

Conventions in :mod:`nfdrive.io.messages`; the ``foxglove.*`` channels are protobuf in
Foxglove's official schemas (:mod:`nfdrive.io.foxglove_schemas`), the ``nfdrive.*`` ones JSON in
our own (the field's values excepted: ``nfdrive.FieldValues``, protobuf in a schema of ours).
Frames: ``/nfdrive/tf`` places ``base_link`` in ``world`` and ``laser`` on ``base_link``; the
scan is in ``laser``; the field's ring is centred on the robot.
"""

from __future__ import annotations

from enum import StrEnum

from nfdrive.io import json_schema as js
from nfdrive.io.foxglove_schemas import FIELD_VALUES
from nfdrive.io.health import HEALTH_PROPERTIES
from nfdrive.io.json_schema import JsonSchema
from nfdrive.io.messages import EVENT_SCHEMA, EVENT_TOPIC, LOG_TOPIC, ChannelSpec, ClockKind

__all__ = ["CHANNELS", "RUN_HEADER_SCHEMA", "STATE_SCHEMA", "Mode", "Topic"]


class Mode(StrEnum):
    """What the robot is doing at a tick, as the loop reports it."""

    MOVING = "moving"
    REACHED = "reached"
    #: The field has no peak: no direction is free, the robot stops and waits.
    COLLAPSED = "collapsed"
    #: Stopped on request (``cmd/stop``, or a reset that waits for ``cmd/resume``).
    STOPPED = "stopped"
    #: No goal yet: holding, waiting for ``cmd/goal`` (a config without ``[goal]``).
    IDLE = "idle"
    #: The emergency stop is latched until ``cmd/reset``.
    ESTOP = "estop"
    FAULT = "fault"
    COLLIDED = "collided"


class Topic(StrEnum):
    """Every topic of a mobile base's log."""

    RUN = "/nfdrive/run"
    SCENE = "/nfdrive/scene"
    POSE = "/nfdrive/pose"
    SCAN = "/nfdrive/scan"
    TF = "/nfdrive/tf"
    STATE = "/nfdrive/state"
    RING = "/nfdrive/field/ring"
    FIELD = "/nfdrive/field"
    EVENT = EVENT_TOPIC
    LOG = LOG_TOPIC


def _xy_yaw(description: str) -> JsonSchema:
    return js.obj(
        None,
        description,
        {
            "x_m": js.number("x in metres"),
            "y_m": js.number("y in metres"),
            "yaw_rad": js.number("heading"),
        },
    )


def _goal() -> JsonSchema:
    return js.obj(
        None,
        "Goal position and how close counts as reached",
        {
            "x_m": js.number("x in metres"),
            "y_m": js.number("y in metres"),
            "tolerance_m": js.number("radius"),
        },
    )


def _command(description: str) -> JsonSchema:
    return js.obj(
        None,
        description,
        {"linear_mps": js.number("forward speed"), "angular_radps": js.number("yaw rate")},
    )


STATE_SCHEMA: JsonSchema = js.titled(
    js.obj(
        None,
        "One control tick of nfdrive: what the controller saw, chose and commanded",
        {
            "tick": js.integer("Tick counter from 0", 0),
            "stamp_ns": js.STAMP_NS,
            "pose": _xy_yaw("Robot pose in the world frame"),
            # Null only on Zenoh's state in mode idle (no goal yet): the log keeps the place
            # the robot holds, which the controller aimed at (a replay needs it).
            "goal": {**_goal(), "type": ["object", "null"]},
            "command": _command("Command sent to the drive (after the safety filter)"),
            "controller_command": _command("Command of the controller (before the safety filter)"),
            "selected_index": js.integer(
                "Index of the selected field direction, -1 when collapsed"
            ),
            "selected_rad": {
                "type": ["number", "null"],
                "description": "Selected direction in the world frame, null when collapsed",
            },
            "peak_activation": js.number("Activation at the selected peak (or the field maximum)"),
            "speed_factor": js.number("Speed scaling 0..1 from the readout"),
            "mode": js.enum_of(Mode),
            "distance_to_goal_m": {
                "type": ["number", "null"],
                "description": "Euclidean distance from the robot to the goal, null without one",
            },
            "min_range_m": {
                "type": ["number", "null"],
                "description": "Smallest finite range of the scan, null when nothing was hit",
            },
            **HEALTH_PROPERTIES,
            "scan_angles_rad": {
                "type": ["array", "null"],
                "items": {"type": "number"},
                "description": "Exact beam angles relative to the heading, only when they are "
                "not evenly spaced (the LaserScan cannot say so); null otherwise",
            },
            "scan_widths_rad": {
                "type": ["array", "null"],
                "items": {"type": "number"},
                "description": "Angular width of each reading (sectors of a coarse sensor), "
                "null for rays",
            },
            "observed": js.boolean(
                "Whether the driver delivered this tick's observation (false: the controller "
                "did not run, pose and scan are the last known)"
            ),
            "pose_age_ns": js.integer("Age of the pose at the tick (loop time minus its stamp)"),
            "scan_age_ns": js.integer("Age of the scan at the tick (loop time minus its stamp)"),
        },
    ),
    "nfdrive.State",
)

_XY_LIST: JsonSchema = {"type": "array", "items": {"type": "number"}}

RUN_HEADER_SCHEMA: JsonSchema = js.titled(
    js.obj(
        None,
        "Written once at the start of a run: what ran, with which settings, in which arena",
        {
            "robot_id": js.string("Identifier of the robot"),
            "nfdrive_version": js.string("nfdrive version that wrote the log"),
            "rate_hz": js.number("Loop rate"),
            "clock": js.enum_of(ClockKind),
            "seed": {"type": ["integer", "null"], "description": "Random seed, null if none"},
            "config_toml": js.string("The service config as given"),
            "robot_radius_m": js.number("Radius of the robot disk"),
            "range_max_m": js.number("Range of the sensor"),
            "range_min_m": js.number("Smallest range the sensor reports"),
            "directions_rad": js.array({"type": "number"}, "Preferred direction per neuron"),
            "start_stamp_ns": js.STAMP_NS,
            "effective_config": {
                "type": ["object", "null"],
                "description": "The parsed config the run used, command-line overrides "
                "included, as TOML-shaped tables (what replay builds its controller from)",
            },
            "arena": js.obj(
                None,
                "Obstacles, start and goal",
                {
                    "name": js.string("Arena name"),
                    "circles": js.array(_XY_LIST, "[x, y, r] per circle"),
                    "polygons": js.array(js.array(_XY_LIST, "[x, y] vertices"), "Polygons"),
                    "segments": js.array(_XY_LIST, "[x1, y1, x2, y2] per segment"),
                    "start": _xy_yaw("Start pose"),
                    "goal": _goal(),
                },
            ),
        },
    ),
    "nfdrive.RunHeader",
)


#: Every channel, in registration order.
CHANNELS: tuple[ChannelSpec, ...] = (
    ChannelSpec(Topic.RUN, "nfdrive.RunHeader", RUN_HEADER_SCHEMA),
    ChannelSpec.foxglove(Topic.SCENE, "foxglove.SceneUpdate"),
    ChannelSpec.foxglove(Topic.POSE, "foxglove.PoseInFrame"),
    ChannelSpec.foxglove(Topic.SCAN, "foxglove.LaserScan"),
    ChannelSpec.foxglove(Topic.TF, "foxglove.FrameTransforms"),
    ChannelSpec(Topic.STATE, "nfdrive.State", STATE_SCHEMA),
    ChannelSpec.foxglove(Topic.RING, "foxglove.PointCloud"),
    ChannelSpec.foxglove(Topic.FIELD, FIELD_VALUES),
    ChannelSpec(Topic.EVENT, "nfdrive.Event", EVENT_SCHEMA),
    ChannelSpec.foxglove(Topic.LOG, "foxglove.Log"),
)
