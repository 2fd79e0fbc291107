"""The pieces of Foxglove's well-known messages, shared by every robot kind's log
(:mod:`nfdrive.io.planar`, :mod:`nfdrive.io.arm`) and the live view.

Messages are dicts in the fields of Foxglove's schemas (times as ``{"sec", "nsec"}``); they are
encoded as protobuf in the official schemas by :mod:`nfdrive.io.foxglove_schemas`. Foxglove picks
its panels by schema name, so these topics show in its 3D view without a converter.

The field rings (:func:`ring_cloud`) are ``foxglove.PointCloud``: one point per neuron at its
preferred direction, carrying the neuron's value as a float64 field that Foxglove colours with
a colour map; float64 carries the field exactly (``nan`` included), so the log reads it back.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import foxglove.messages as _sdk
import numpy as np

from nfdrive.interfaces import FloatArray
from nfdrive.io import foxglove_wire as wire
from nfdrive.io.messages import WORLD_FRAME, Message

__all__ = [
    "GOAL_COLOR",
    "LINE_LIST",
    "LINE_LOOP",
    "LINE_STRIP",
    "OBSTACLE_COLOR",
    "ORIGIN_POSE",
    "RING_DTYPE",
    "capsule",
    "capsule_bytes",
    "contiguous",
    "delete_all",
    "entity",
    "frame_transform",
    "frame_transforms",
    "line",
    "orientation",
    "planar_pose",
    "pose",
    "pose_bytes",
    "quaternion_from_rotation",
    "ring_cloud",
    "ring_points",
    "ring_values",
    "rotation_from_quaternion",
    "sphere",
    "stamp_of",
    "time_of",
    "yaw_of",
]

_NS_PER_S = 1_000_000_000
_EPS = 1e-12

# --- messages -------------------------------------------------------------------------------

#: ``foxglove.LineType``.
LINE_STRIP = 0
LINE_LOOP = 1
LINE_LIST = 2

#: Colours of the scenes: obstacles, and the goal drawn as a translucent sphere.
OBSTACLE_COLOR: Message = {"r": 0.45, "g": 0.45, "b": 0.5, "a": 1.0}
GOAL_COLOR: Message = {"r": 0.1, "g": 0.8, "b": 0.2, "a": 0.5}
_IDENTITY: Message = {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}
#: The pose of a frame's origin.
ORIGIN_POSE: Message = {"position": {"x": 0.0, "y": 0.0, "z": 0.0}, "orientation": _IDENTITY}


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


def _z_to(direction: FloatArray | Sequence[float]) -> Message:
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


def _cylinder_between(a: FloatArray, b: FloatArray) -> tuple[Message, float] | None:
    """The pose and length of a cylinder from ``a`` to ``b`` (None: the points coincide)."""
    axis = b - a
    length = float(np.linalg.norm(axis))
    if length < 1e-9:
        return None
    return pose(0.5 * (a + b), _z_to(axis / length)), length


def _cylinder(a: FloatArray, b: FloatArray, radius: float, color: Message) -> Message | None:
    between = _cylinder_between(a, b)
    if between is None:
        return None
    centre, length = between
    diameter = 2.0 * float(radius)
    return {
        "pose": centre,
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


def capsule_bytes(
    a: Sequence[float], b: Sequence[float], radius: float, color: bytes
) -> tuple[list[bytes], list[bytes]]:
    """:func:`capsule` as protobuf (``foxglove.CylinderPrimitive``, ``SpherePrimitive``;
    ``color`` from :func:`nfdrive.io.foxglove_wire.color`), the same bytes as the SDK's of
    :func:`capsule`'s dicts, in plain floats (what a tick's scene writes: numpy's calls on
    3-vectors cost more than the arithmetic)."""
    diameter = 2.0 * float(radius)
    ax, ay, az = a
    bx, by, bz = b
    dx, dy, dz = bx - ax, by - ay, bz - az
    length = math.sqrt(dx * dx + dy * dy + dz * dz)
    cylinders = []
    if length >= 1e-9:
        turn = _z_to((dx / length, dy / length, dz / length))
        centre = wire.pose(
            (0.5 * (ax + bx), 0.5 * (ay + by), 0.5 * (az + bz)),
            (turn["x"], turn["y"], turn["z"], turn["w"]),
        )
        cylinders.append(wire.cylinder_primitive(centre, diameter, length, color))
    spheres = [wire.sphere_primitive(wire.pose(end, _UNTURNED), diameter, color) for end in (a, b)]
    return cylinders, spheres


_UNTURNED = (0.0, 0.0, 0.0, 1.0)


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


# --- the messages of every tick, as protobuf bytes -----------------------------------------------
# The messages written every tick are encoded straight into protobuf (nfdrive.io.foxglove_wire,
# cheaper than building the SDK's types and encoding them); ChannelSpec.encode takes the bytes
# as they are.

#: Protobuf bytes of one of Foxglove's messages (what ChannelSpec.encode takes as is).
FoxgloveMessage = bytes


def pose_bytes(pose: Message) -> bytes:
    """``foxglove.Pose`` of a pose dict (:func:`pose`, :func:`planar_pose`) as protobuf."""
    p, q = pose["position"], pose["orientation"]
    return wire.pose((p["x"], p["y"], p["z"]), (q["x"], q["y"], q["z"], q["w"]))


def frame_transform(
    stamp_ns: int,
    parent: str,
    child: str,
    translation: Sequence[float],
    rotation: Message | None = None,
) -> FoxgloveMessage:
    """``foxglove.FrameTransform`` of ``child`` in ``parent`` (rotation None: not turned)."""
    x, y, z = (float(v) for v in translation)
    q = rotation or _IDENTITY
    turn = (q["x"], q["y"], q["z"], q["w"])
    return wire.frame_transform(stamp_ns, parent, child, (x, y, z), turn)


def frame_transforms(transforms: list[FoxgloveMessage]) -> FoxgloveMessage:
    """``foxglove.FrameTransforms`` of :func:`frame_transform` items."""
    return wire.frame_transforms(transforms)


_FLOAT32 = _sdk.PackedElementFieldNumericType.Float32
_FLOAT64 = _sdk.PackedElementFieldNumericType.Float64
#: The values a field ring carries per neuron, as float64 fields after the float32 position.
RING_VALUES = ("activation", "stimulus")
#: One point of a field ring: position (float32) and the neuron's activation and stimulus.
RING_DTYPE = np.dtype(
    [("x", "<f4"), ("y", "<f4"), ("z", "<f4"), *((name, "<f8") for name in RING_VALUES)]
)


def ring_points(points_m: FloatArray) -> np.ndarray[Any, np.dtype[np.void]]:
    """The point buffer of a ring through ``points_m`` (N, 3), values still zero; it is reused
    for every tick (:func:`ring_cloud`)."""
    out = np.zeros(len(points_m), dtype=RING_DTYPE)
    for axis, column in zip("xyz", np.asarray(points_m, dtype=np.float64).T, strict=True):
        out[axis] = column
    return out


def _ring_field(name: str, kind: Any) -> tuple[str, int, int]:
    fields = RING_DTYPE.fields
    assert fields is not None  # a structured dtype
    return name, int(fields[name][1]), int(kind.value)


#: ``PointCloud.fields`` of a ring, encoded once.
_RING_FIELDS = wire.packed_element_fields(
    [_ring_field(name, _FLOAT32) for name in "xyz"]
    + [_ring_field(name, _FLOAT64) for name in RING_VALUES]
)


def ring_cloud(
    stamp_ns: int,
    frame_id: str,
    origin: bytes,
    points: np.ndarray[Any, np.dtype[np.void]],
    activation: FloatArray,
    stimulus: FloatArray,
) -> FoxgloveMessage:
    """``foxglove.PointCloud`` of a field as a ring: ``points`` (from :func:`ring_points`) with
    the field's ``activation`` and ``stimulus`` as float64 fields, placed at ``origin`` (a Pose,
    :func:`pose_bytes`) in ``frame_id``. Foxglove colours the points by the field chosen (the
    activation first)."""
    points["activation"] = activation
    points["stimulus"] = stimulus
    return wire.point_cloud(
        stamp_ns, frame_id, origin, RING_DTYPE.itemsize, _RING_FIELDS, points.tobytes()
    )


def ring_values(cloud: Message) -> tuple[FloatArray, FloatArray]:
    """Activation and stimulus back from a :func:`ring_cloud` message; ValueError if it is not
    one."""
    if int(cloud["point_stride"]) != RING_DTYPE.itemsize:
        raise ValueError(f"point stride {cloud['point_stride']} is not a field ring's")
    points = np.frombuffer(cloud["data"], dtype=RING_DTYPE)
    return points["activation"].copy(), points["stimulus"].copy()
