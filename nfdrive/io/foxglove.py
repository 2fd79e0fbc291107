"""Foxglove's well-known schemas and the message pieces that fill them, shared by every robot
kind's log (:mod:`nfdrive.io.planar`, :mod:`nfdrive.io.arm`).

The schemas are written by hand after Foxglove's published JSON Schemas (field names and the
``{"sec", "nsec"}`` time objects match; the optional ``message_id``/``lineage`` fields are left
out). Foxglove picks its panels by schema name, so these topics show in its 3D view without a
converter.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from nfdrive.interfaces import FloatArray
from nfdrive.io import json_schema as js
from nfdrive.io.json_schema import JsonSchema
from nfdrive.io.messages import WORLD_FRAME, Message

__all__ = [
    "CUBE_PRIMITIVE_SCHEMA",
    "GOAL_COLOR",
    "LASER_SCAN_SCHEMA",
    "LINE_LIST",
    "LINE_LOOP",
    "LINE_STRIP",
    "OBSTACLE_COLOR",
    "POSE_IN_FRAME_SCHEMA",
    "SCENE_UPDATE_SCHEMA",
    "capsule",
    "contiguous",
    "delete_all",
    "entity",
    "line",
    "orientation",
    "planar_pose",
    "pose",
    "quaternion_from_rotation",
    "rotation_from_quaternion",
    "scene_update_schema",
    "sphere",
    "stamp_of",
    "time_of",
    "yaw_of",
]

_NS_PER_S = 1_000_000_000
_EPS = 1e-12

# --- schemas --------------------------------------------------------------------------------


def time_schema(description: str) -> JsonSchema:
    """Foxglove's ``time``: non-negative seconds and nanoseconds."""
    return {
        "type": "object",
        "title": "time",
        "description": description,
        "properties": {
            "sec": {"type": "integer", "minimum": 0},
            "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999},
        },
    }


def duration_schema(description: str) -> JsonSchema:
    """Foxglove's ``duration``."""
    return {
        "type": "object",
        "title": "duration",
        "description": description,
        "properties": {
            "sec": {"type": "integer"},
            "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999},
        },
    }


def vector3_schema(description: str) -> JsonSchema:
    """``foxglove.Vector3``."""
    return js.obj(
        "foxglove.Vector3",
        description,
        {axis: js.number(f"{axis} coordinate length") for axis in "xyz"},
    )


def point3_schema() -> JsonSchema:
    """``foxglove.Point3``."""
    return js.obj(
        "foxglove.Point3",
        "A point representing a position in 3D space",
        {axis: js.number(f"{axis} coordinate position") for axis in "xyz"},
    )


def quaternion_schema() -> JsonSchema:
    """``foxglove.Quaternion``."""
    return js.obj(
        "foxglove.Quaternion",
        "Quaternion denoting orientation in 3D space",
        {axis: js.number(f"{axis} value") for axis in "xyzw"},
    )


def pose_schema(description: str) -> JsonSchema:
    """``foxglove.Pose``."""
    return js.obj(
        "foxglove.Pose",
        description,
        {
            "position": vector3_schema("Point denoting position in 3D space"),
            "orientation": quaternion_schema(),
        },
    )


def color_schema(description: str) -> JsonSchema:
    """``foxglove.Color``."""
    return js.obj(
        "foxglove.Color",
        description,
        {
            "r": js.number("Red value between 0 and 1"),
            "g": js.number("Green value between 0 and 1"),
            "b": js.number("Blue value between 0 and 1"),
            "a": js.number("Alpha value between 0 and 1"),
        },
    )


POSE_IN_FRAME_SCHEMA: JsonSchema = js.titled(
    js.obj(
        None,
        "A timestamped pose for an object or reference frame in 3D space",
        {
            "timestamp": time_schema("Timestamp of pose"),
            "frame_id": js.string("Frame of reference for pose position and orientation"),
            "pose": pose_schema("Pose in 3D space"),
        },
    ),
    "foxglove.PoseInFrame",
)

LASER_SCAN_SCHEMA: JsonSchema = js.titled(
    js.obj(
        None,
        "A single scan from a planar laser range-finder. nfdrive: beams without a hit (inf) are "
        "null, which Foxglove draws at the sensor origin, i.e. hidden under the robot.",
        {
            "timestamp": time_schema("Timestamp of scan"),
            "frame_id": js.string("Frame of reference"),
            "pose": pose_schema(
                "Origin of scan relative to frame of reference; points are positioned in the "
                "x-y plane relative to this origin; angles are interpreted as counterclockwise "
                "rotations around the z axis with 0 rad being in the +x direction"
            ),
            "start_angle": js.number("Bearing of first point, in radians"),
            "end_angle": js.number("Bearing of last point, in radians"),
            "ranges": js.array(
                {"type": ["number", "null"]},
                "Distance of detections from origin; assumed to be at equally-spaced angles "
                "between `start_angle` and `end_angle`",
            ),
            "intensities": js.array({"type": "number"}, "Intensity of detections"),
        },
    ),
    "foxglove.LaserScan",
)


#: The cube item of a scene that never holds cubes (the planar one): left unspecified.
_UNSPECIFIED_CUBE: JsonSchema = {"title": "foxglove.CubePrimitive", "type": "object"}

#: ``foxglove.CubePrimitive`` in full (the arm's scene draws boxes as cubes).
CUBE_PRIMITIVE_SCHEMA: JsonSchema = js.obj(
    "foxglove.CubePrimitive",
    "A primitive representing a cube or rectangular prism",
    {
        "pose": pose_schema("Position of the center of the cube and orientation of the cube"),
        "size": vector3_schema("Size of the cube along each axis"),
        "color": color_schema("Color of the cube"),
    },
)


def _scene_entity(cube_item: JsonSchema) -> JsonSchema:
    return js.obj(
        "foxglove.SceneEntity",
        "A visual element in a 3D scene. An entity may be composed of multiple primitives which "
        "all share the same frame of reference.",
        {
            "timestamp": time_schema("Timestamp of the entity"),
            "frame_id": js.string("Frame of reference"),
            "id": js.string("Identifier for the entity"),
            "lifetime": duration_schema(
                "Length of time after which the entity is removed; zero: never"
            ),
            "frame_locked": js.boolean(
                "Whether the entity follows the frame `frame_id` as it moves"
            ),
            "metadata": js.array(
                js.obj(
                    "foxglove.KeyValuePair",
                    "A key with its associated value",
                    {"key": js.string("Key"), "value": js.string("Value")},
                ),
                "Additional user-provided metadata associated with the entity",
            ),
            "arrows": js.array(
                js.obj(
                    "foxglove.ArrowPrimitive",
                    "A primitive representing an arrow",
                    {
                        "pose": pose_schema("Position of the arrow's tail and its orientation"),
                        "shaft_length": js.number("Length of the arrow shaft"),
                        "shaft_diameter": js.number("Diameter of the arrow shaft"),
                        "head_length": js.number("Length of the arrow head"),
                        "head_diameter": js.number("Diameter of the arrow head"),
                        "color": color_schema("Color of the arrow"),
                    },
                ),
                "Arrow primitives",
            ),
            # nfdrive never writes triangles, texts or models (nor cubes in the planar scene):
            # their items stay unspecified.
            "cubes": js.array(cube_item, "Cube primitives"),
            "spheres": js.array(
                js.obj(
                    "foxglove.SpherePrimitive",
                    "A primitive representing a sphere or ellipsoid",
                    {
                        "pose": pose_schema("Position of the center of the sphere"),
                        "size": vector3_schema("Size (diameter) of the sphere along each axis"),
                        "color": color_schema("Color of the sphere"),
                    },
                ),
                "Sphere primitives",
            ),
            "cylinders": js.array(
                js.obj(
                    "foxglove.CylinderPrimitive",
                    "A primitive representing a cylinder, elliptic cylinder, or truncated cone",
                    {
                        "pose": pose_schema("Position of the center of the cylinder"),
                        "size": vector3_schema("Size of the cylinder's bounding box"),
                        "bottom_scale": js.number("0-1, ratio of the diameter of the bottom face"),
                        "top_scale": js.number("0-1, ratio of the diameter of the top face"),
                        "color": color_schema("Color of the cylinder"),
                    },
                ),
                "Cylinder primitives",
            ),
            "lines": js.array(
                js.obj(
                    "foxglove.LinePrimitive",
                    "A primitive representing a series of points connected by lines",
                    {
                        "type": {
                            "title": "foxglove.LineType",
                            "description": "Drawing primitive to use for lines",
                            "oneOf": [
                                {"title": "LINE_STRIP", "const": LINE_STRIP},
                                {"title": "LINE_LOOP", "const": LINE_LOOP},
                                {"title": "LINE_LIST", "const": LINE_LIST},
                            ],
                        },
                        "pose": pose_schema("Origin of lines relative to reference frame"),
                        "thickness": js.number("Line thickness"),
                        "scale_invariant": js.boolean("Whether `thickness` is in screen pixels"),
                        "points": js.array(point3_schema(), "Points along the line"),
                        "color": color_schema("Solid color to use for the whole line"),
                        "colors": js.array(
                            color_schema("A color in RGBA format"), "Per-point colors"
                        ),
                        "indices": js.array(
                            {"type": "integer", "minimum": 0}, "Indices into `points` and `colors`"
                        ),
                    },
                ),
                "Line primitives",
            ),
            "triangles": js.array(
                {"title": "foxglove.TriangleListPrimitive", "type": "object"},
                "Triangle list primitives",
            ),
            "texts": js.array(
                {"title": "foxglove.TextPrimitive", "type": "object"}, "Text primitives"
            ),
            "models": js.array(
                {"title": "foxglove.ModelPrimitive", "type": "object"}, "Model primitives"
            ),
        },
    )


def scene_update_schema(cube_item: JsonSchema = _UNSPECIFIED_CUBE) -> JsonSchema:
    """``foxglove.SceneUpdate`` whose cubes are ``cube_item`` (the planar scene has none)."""
    return js.titled(
        js.obj(
            None,
            "An update to the entities displayed in a 3D scene",
            {
                "deletions": js.array(
                    js.obj(
                        "foxglove.SceneEntityDeletion",
                        "Command to remove previously published entities",
                        {
                            "timestamp": time_schema("Timestamp of the deletion"),
                            "type": {
                                "title": "foxglove.SceneEntityDeletionType",
                                "oneOf": [
                                    {"title": "MATCHING_ID", "const": 0},
                                    {"title": "ALL", "const": 1},
                                ],
                            },
                            "id": js.string(
                                "Identifier which must match if `type` is `MATCHING_ID`"
                            ),
                        },
                    ),
                    "Scene entities to delete",
                ),
                "entities": js.array(_scene_entity(cube_item), "Scene entities to add or replace"),
            },
        ),
        "foxglove.SceneUpdate",
    )


# --- messages -------------------------------------------------------------------------------

#: ``foxglove.LineType``.
LINE_STRIP = 0
LINE_LOOP = 1
LINE_LIST = 2

SCENE_UPDATE_SCHEMA: JsonSchema = scene_update_schema()

#: Colours of the scenes: obstacles, and the goal drawn as a translucent sphere.
OBSTACLE_COLOR: Message = {"r": 0.45, "g": 0.45, "b": 0.5, "a": 1.0}
GOAL_COLOR: Message = {"r": 0.1, "g": 0.8, "b": 0.2, "a": 0.5}
_IDENTITY: Message = {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}


def time_of(stamp_ns: int) -> dict[str, int]:
    """Foxglove's time of a stamp (non-negative seconds: a negative stamp is clamped to 0)."""
    sec, nsec = divmod(max(int(stamp_ns), 0), _NS_PER_S)
    return {"sec": sec, "nsec": nsec}


def stamp_of(time: Any) -> int:
    """The stamp back from Foxglove's time."""
    return int(time["sec"]) * _NS_PER_S + int(time["nsec"])


def contiguous(array: FloatArray) -> FloatArray:
    """``array`` as orjson serialises it: C-contiguous (a no-op for the usual case)."""
    return np.ascontiguousarray(array)


def planar_pose(x_m: float, y_m: float, yaw_rad: float, z_m: float = 0.0) -> Message:
    """``foxglove.Pose`` of a planar pose (yaw about z)."""
    half = 0.5 * yaw_rad
    return {
        "position": {"x": x_m, "y": y_m, "z": z_m},
        "orientation": {"x": 0.0, "y": 0.0, "z": math.sin(half), "w": math.cos(half)},
    }


def yaw_of(orientation: Any) -> float:
    """The yaw of a quaternion about z (a planar pose's)."""
    return 2.0 * math.atan2(float(orientation["z"]), float(orientation["w"]))


def pose(position: FloatArray, quaternion: Message | None = None) -> Message:
    """``foxglove.Pose`` at ``position``, turned by ``quaternion`` (None: not turned)."""
    x, y, z = (float(v) for v in position)
    return {"position": {"x": x, "y": y, "z": z}, "orientation": quaternion or _IDENTITY}


def quaternion_from_rotation(rotation: FloatArray) -> tuple[float, float, float, float]:
    """``(x, y, z, w)`` of a rotation matrix, ``w >= 0``, from its largest diagonal term (stable
    for every rotation)."""
    m = np.asarray(rotation, dtype=np.float64)
    trace = float(m[0, 0] + m[1, 1] + m[2, 2])
    if trace > 0.0:
        s = 2.0 * math.sqrt(1.0 + trace)
        w = 0.25 * s
        x = (m[2, 1] - m[1, 2]) / s
        y = (m[0, 2] - m[2, 0]) / s
        z = (m[1, 0] - m[0, 1]) / s
    elif m[0, 0] >= m[1, 1] and m[0, 0] >= m[2, 2]:
        s = 2.0 * math.sqrt(max(1.0 + m[0, 0] - m[1, 1] - m[2, 2], _EPS))
        w = (m[2, 1] - m[1, 2]) / s
        x = 0.25 * s
        y = (m[0, 1] + m[1, 0]) / s
        z = (m[0, 2] + m[2, 0]) / s
    elif m[1, 1] >= m[2, 2]:
        s = 2.0 * math.sqrt(max(1.0 + m[1, 1] - m[0, 0] - m[2, 2], _EPS))
        w = (m[0, 2] - m[2, 0]) / s
        x = (m[0, 1] + m[1, 0]) / s
        y = 0.25 * s
        z = (m[1, 2] + m[2, 1]) / s
    else:
        s = 2.0 * math.sqrt(max(1.0 + m[2, 2] - m[0, 0] - m[1, 1], _EPS))
        w = (m[1, 0] - m[0, 1]) / s
        x = (m[0, 2] + m[2, 0]) / s
        y = (m[1, 2] + m[2, 1]) / s
        z = 0.25 * s
    norm = math.sqrt(x * x + y * y + z * z + w * w)
    sign = -1.0 if w < 0.0 else 1.0
    return (
        float(sign * x / norm),
        float(sign * y / norm),
        float(sign * z / norm),
        float(sign * w / norm),
    )


def rotation_from_quaternion(x: float, y: float, z: float, w: float) -> FloatArray:
    """The rotation matrix of a quaternion (normalised first)."""
    norm = math.sqrt(x * x + y * y + z * z + w * w)
    x, y, z, w = x / norm, y / norm, z / norm, w / norm
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def orientation(rotation: FloatArray) -> Message:
    """``foxglove.Quaternion`` of a rotation matrix."""
    x, y, z, w = quaternion_from_rotation(rotation)
    return {"x": x, "y": y, "z": z, "w": w}


def _z_to(direction: FloatArray) -> Message:
    """The quaternion turning +z onto unit ``direction`` (Foxglove cylinders lie along z)."""
    ux, uy, uz = (float(v) for v in direction)
    if uz < -1.0 + 1e-9:
        return {"x": 1.0, "y": 0.0, "z": 0.0, "w": 0.0}
    # Half-way between z and u: axis z x u, cos(angle / 2) from 1 + z.u.
    w = 1.0 + uz
    norm = math.sqrt(uy * uy + ux * ux + w * w)
    return {"x": -uy / norm, "y": ux / norm, "z": 0.0, "w": w / norm}


def sphere(centre: FloatArray, radius: float, color: Message) -> Message:
    """``foxglove.SpherePrimitive`` of a ball."""
    diameter = 2.0 * float(radius)
    return {
        "pose": pose(centre),
        "size": {"x": diameter, "y": diameter, "z": diameter},
        "color": color,
    }


def _cylinder(a: FloatArray, b: FloatArray, radius: float, color: Message) -> Message | None:
    axis = b - a
    length = float(np.linalg.norm(axis))
    if length < 1e-9:
        return None
    diameter = 2.0 * float(radius)
    return {
        "pose": pose(0.5 * (a + b), _z_to(axis / length)),
        "size": {"x": diameter, "y": diameter, "z": length},
        "bottom_scale": 1.0,
        "top_scale": 1.0,
        "color": color,
    }


def capsule(
    a: FloatArray, b: FloatArray, radius: float, color: Message
) -> tuple[list[Message], list[Message]]:
    """A capsule as (cylinders, spheres): a cylinder between two end spheres."""
    cylinder = _cylinder(a, b, radius, color)
    cylinders = [] if cylinder is None else [cylinder]
    return cylinders, [sphere(a, radius, color), sphere(b, radius, color)]


def line(
    kind: int,
    points: Sequence[tuple[float, float, float]],
    color: Message,
    thickness: float,
) -> Message:
    """``foxglove.LinePrimitive`` through ``points`` (a LINE_* kind), in the frame itself."""
    return {
        "type": kind,
        "pose": planar_pose(0.0, 0.0, 0.0),
        "thickness": thickness,
        "scale_invariant": False,
        "points": [{"x": x, "y": y, "z": z} for x, y, z in points],
        "color": color,
        "colors": [],
        "indices": [],
    }


def entity(entity_id: str, stamp_ns: int, **primitives: list[Message]) -> Message:
    """``foxglove.SceneEntity`` in the world frame, shown until replaced."""
    out: Message = {
        "timestamp": time_of(stamp_ns),
        "frame_id": WORLD_FRAME,
        "id": entity_id,
        "lifetime": {"sec": 0, "nsec": 0},
        "frame_locked": False,
        "metadata": [],
    }
    for kind in ("arrows", "cubes", "spheres", "cylinders", "lines", "triangles", "texts"):
        out[kind] = primitives.get(kind, [])
    out["models"] = []
    return out


def delete_all(stamp_ns: int) -> list[Message]:
    """The deletions of a scene that replaces whatever the topic showed before."""
    return [{"timestamp": time_of(stamp_ns), "type": 1, "id": ""}]
