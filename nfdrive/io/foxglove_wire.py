"""The protobuf bytes of the Foxglove messages written every tick, straight from numbers and
numpy arrays: ``foxglove.LaserScan``, ``PointCloud``, ``PoseInFrame`` and ``FrameTransforms``
in the official schemas (:mod:`nfdrive.io.foxglove_schemas`), and nfdrive's own
``nfdrive.FieldValues``.

Building foxglove-sdk's message objects and having the SDK encode them (the scan's ranges
through ``tolist()`` and a conversion of every range) cost a tick 43 us of CPU for all its
messages (the state's JSON, the same either way, included) against 35 us this way
(``nfdrive.io.benchmark``'s layouts, 360 beams and neurons, thread CPU time; the rest of
the recorder's time is the MCAP writer's). The bytes are the same, byte for byte, as the SDK's
own encoding of the same message (``tests/test_foxglove_wire.py`` checks it on random values,
``nan``, ``inf`` and ``-0.0`` included), by the proto3 rules the SDK follows
(protobuf's encoding guide, "Field presence" and "Packed repeated fields"):

* a scalar field equal to zero (``0``, ``0.0`` and ``-0.0``), an empty string and an empty
  repeated field are left out; a sub-message given (a time, a pose) is always written, even
  empty;
* fields in the order of their numbers; repeated doubles packed: one length, then the
  little-endian values.

A double keeps its bits (``nan`` payloads included), so reading a log back gives the values
exactly.
"""

from __future__ import annotations

import struct
from collections.abc import Sequence
from typing import Final

import numpy as np

from nfdrive.interfaces import FloatArray

__all__ = [
    "color",
    "cylinder_primitive",
    "field_values",
    "frame_transform",
    "frame_transforms",
    "laser_scan",
    "line_primitive",
    "point_cloud",
    "pose",
    "pose_in_frame",
    "scene_entity",
    "scene_update",
    "sphere_primitive",
    "timestamp",
]

_NS_PER_S: Final = 1_000_000_000
_DOUBLE = struct.Struct("<d").pack
_FIXED32 = struct.Struct("<I").pack
#: The varints of 0..127 (one byte each: lengths of small messages, most tags).
_SMALL = tuple(bytes((n,)) for n in range(128))

# Keys (field number << 3 | wire type): 0 varint, 1 64-bit, 2 length-delimited, 5 32-bit.
_VARINT_1, _VARINT_2 = b"\x08", b"\x10"
_DOUBLE_KEYS = (b"\x09", b"\x11", b"\x19", b"\x21", b"\x29")  # fields 1-5
_LEN_KEYS = (b"\x0a", b"\x12", b"\x1a", b"\x22", b"\x2a", b"\x32")  # fields 1-6
_FIXED32_4 = b"\x25"  # PointCloud.point_stride


def _varint(value: int) -> bytes:
    """A non-negative integer as a protobuf varint: 7 bits a byte, low first, the high bit set
    on all but the last. Unrolled up to five bytes (a time's nanoseconds take four or five, the
    packed arrays' lengths two): the loop cost a tick's messages several microseconds."""
    if value < 0x80:
        return _SMALL[value]
    if value < 0x4000:
        return bytes((value & 0x7F | 0x80, value >> 7))
    if value < 0x200000:
        return bytes((value & 0x7F | 0x80, value >> 7 & 0x7F | 0x80, value >> 14))
    if value < 0x10000000:
        return bytes(
            (value & 0x7F | 0x80, value >> 7 & 0x7F | 0x80, value >> 14 & 0x7F | 0x80, value >> 21)
        )
    if value < 0x800000000:
        return bytes(
            (
                value & 0x7F | 0x80,
                value >> 7 & 0x7F | 0x80,
                value >> 14 & 0x7F | 0x80,
                value >> 21 & 0x7F | 0x80,
                value >> 28,
            )
        )
    out = bytearray()
    while value >= 0x80:
        out.append(value & 0x7F | 0x80)
        value >>= 7
    out.append(value)
    return bytes(out)


def _field(key: bytes, payload: bytes) -> bytes:
    """A length-delimited field (sub-message, string, bytes, packed values): always written."""
    return key + _varint(len(payload)) + payload


#: Frame ids and field names seen, as their fields (they repeat every tick).
_TEXTS: dict[tuple[bytes, str], bytes] = {}


def _text(key: bytes, text: str) -> bytes:
    field = _TEXTS.get((key, text))
    if field is None:
        field = _field(key, text.encode()) if text else b""
        if len(_TEXTS) < 1024:
            _TEXTS[key, text] = field
    return field


def _maybe(key: bytes, value: float) -> bytes:
    return key + _DOUBLE(value) if value else b""  # 0.0 and -0.0 are falsy, nan is not


def _vector3(x: float, y: float, z: float) -> bytes:
    """``foxglove.Vector3``'s fields, zeros left out."""
    if x and y and z:
        return _XYZ(9, x, 17, y, 25, z)
    return _with_zeros((x, y, z))


def _quaternion(x: float, y: float, z: float, w: float) -> bytes:
    """``foxglove.Quaternion``'s fields, zeros left out."""
    if x and y and z and w:
        return _XYZW(9, x, 17, y, 25, z, 33, w)
    return _with_zeros((x, y, z, w))


def _with_zeros(values: tuple[float, ...]) -> bytes:
    out = _ORIGIN_AND_IDENTITY.get(values)
    if out is None:
        out = b"".join(
            [key + _DOUBLE(v) for key, v in zip(_DOUBLE_KEYS, values, strict=False) if v]
        )
    return out


#: The origin and the identity rotation, written every tick (no field at all, and w alone).
_ORIGIN_AND_IDENTITY = {
    (0.0, 0.0, 0.0): b"",
    (0.0, 0.0, 0.0, 1.0): b"\x21" + struct.pack("<d", 1.0),
}


_XYZ = struct.Struct("<BdBdBd").pack
_XYZW = struct.Struct("<BdBdBdBd").pack


def timestamp(stamp_ns: int) -> bytes:
    """``google.protobuf.Timestamp`` of a stamp (negative: clamped to 0, as
    :func:`nfdrive.io.foxglove.time_of`)."""
    sec, nsec = divmod(max(int(stamp_ns), 0), _NS_PER_S)
    out = _VARINT_1 + _varint(sec) if sec else b""
    return out + _VARINT_2 + _varint(nsec) if nsec else out


def _time_field(stamp_ns: int) -> bytes:
    """Field 1 of every message here, its time. The last one is kept: a tick's messages share
    it."""
    global _last_time
    last_stamp, last_field = _last_time  # one tuple: consistent even across threads
    if stamp_ns != last_stamp:
        last_field = _field(_LEN_KEYS[0], timestamp(stamp_ns))
        _last_time = (stamp_ns, last_field)
    return last_field


_last_time: tuple[int, bytes] = (-1, b"")


def _short(key: bytes, payload: bytes) -> bytes:
    """A sub-message field shorter than 128 bytes (vectors, quaternions, poses)."""
    return key + _SMALL[len(payload)] + payload


def pose(position: Sequence[float], orientation: Sequence[float]) -> bytes:
    """``foxglove.Pose``: ``position`` (x, y, z) and ``orientation`` (x, y, z, w)."""
    return _short(_LEN_KEYS[0], _vector3(*position)) + _short(
        _LEN_KEYS[1], _quaternion(*orientation)
    )


def pose_in_frame(stamp_ns: int, frame_id: str, pose_bytes: bytes) -> bytes:
    """``foxglove.PoseInFrame``; ``pose_bytes`` from :func:`pose`."""
    return _time_field(stamp_ns) + _text(_LEN_KEYS[1], frame_id) + _short(_LEN_KEYS[2], pose_bytes)


def laser_scan(
    stamp_ns: int,
    frame_id: str,
    pose_bytes: bytes,
    start_angle: float,
    end_angle: float,
    ranges: FloatArray,
) -> bytes:
    """``foxglove.LaserScan`` without intensities; ``ranges`` as float64, bit for bit."""
    key = (frame_id, pose_bytes, start_angle, end_angle)
    middle = _SCAN_MIDDLES.get(key)
    if middle is None:  # a sensor's frame, pose and angles: the same every tick
        middle = b"".join(
            (
                _text(_LEN_KEYS[1], frame_id),
                _short(_LEN_KEYS[2], pose_bytes),
                _maybe(_DOUBLE_KEYS[3], start_angle),
                _maybe(_DOUBLE_KEYS[4], end_angle),
            )
        )
        if len(_SCAN_MIDDLES) < 1024:
            _SCAN_MIDDLES[key] = middle
    return b"".join((_time_field(stamp_ns), middle, *_packed(_LEN_KEYS[5], ranges)))


#: The fields of a scan between its time and its ranges, by (frame, pose, start, end angle);
#: 0.0 and -0.0, equal as keys, give the same bytes (both left out).
_SCAN_MIDDLES: dict[tuple[str, bytes, float, float], bytes] = {}


def packed_element_fields(fields: Sequence[tuple[str, int, int]]) -> bytes:
    """Field 5 of ``foxglove.PointCloud`` (``fields``): ``(name, offset, numeric type)`` each,
    encoded once for a cloud's layout and passed to :func:`point_cloud`."""
    out = b""
    for name, offset, kind in fields:
        item = _text(_LEN_KEYS[0], name)
        item += b"\x15" + _FIXED32(offset) if offset else b""  # field 2, a fixed32
        item += b"\x18" + _varint(kind) if kind else b""  # field 3, an enum: a varint
        out += _field(_LEN_KEYS[4], item)
    return out


def point_cloud(
    stamp_ns: int, frame_id: str, pose_bytes: bytes, stride: int, fields: bytes, data: bytes
) -> bytes:
    """``foxglove.PointCloud``; ``fields`` from :func:`packed_element_fields`."""
    return b"".join(
        (
            _time_field(stamp_ns),
            _text(_LEN_KEYS[1], frame_id),
            _short(_LEN_KEYS[2], pose_bytes),
            _FIXED32_4 + _FIXED32(stride) if stride else b"",
            fields,
            _LEN_KEYS[5] + _varint(len(data)) if data else b"",
            data,
        )
    )


def frame_transform(
    stamp_ns: int,
    parent: str,
    child: str,
    translation: Sequence[float],
    rotation: Sequence[float],
) -> bytes:
    """``foxglove.FrameTransform`` of ``child`` in ``parent``; ``rotation`` (x, y, z, w)."""
    return b"".join(
        (
            _time_field(stamp_ns),
            _text(_LEN_KEYS[1], parent),
            _text(_LEN_KEYS[2], child),
            _short(_LEN_KEYS[3], _vector3(*translation)),
            _short(_LEN_KEYS[4], _quaternion(*rotation)),
        )
    )


def frame_transforms(transforms: Sequence[bytes]) -> bytes:
    """``foxglove.FrameTransforms`` of :func:`frame_transform` items."""
    return b"".join(_field(_LEN_KEYS[0], item) for item in transforms)


def color(r: float, g: float, b: float, a: float) -> bytes:
    """``foxglove.Color``'s fields (doubles 1-4, zeros left out: the quaternion's layout)."""
    return _quaternion(r, g, b, a)


def sphere_primitive(pose_bytes: bytes, diameter: float, color_bytes: bytes) -> bytes:
    """``foxglove.SpherePrimitive``: a ball of ``diameter`` at the pose; ``color_bytes`` from
    :func:`color`."""
    size = _vector3(diameter, diameter, diameter)
    return b"".join(
        (
            _short(_LEN_KEYS[0], pose_bytes),
            _short(_LEN_KEYS[1], size),
            _short(_LEN_KEYS[2], color_bytes),
        )
    )


def cylinder_primitive(
    pose_bytes: bytes, diameter: float, length: float, color_bytes: bytes
) -> bytes:
    """``foxglove.CylinderPrimitive`` of ``diameter`` and ``length`` along the pose's z, both
    ends unscaled (``bottom_scale`` and ``top_scale`` 1)."""
    return b"".join(
        (
            _short(_LEN_KEYS[0], pose_bytes),
            _short(_LEN_KEYS[1], _vector3(diameter, diameter, length)),
            _UNSCALED_ENDS,
            _short(_LEN_KEYS[4], color_bytes),
        )
    )


_UNSCALED_ENDS = _DOUBLE_KEYS[2] + _DOUBLE(1.0) + _DOUBLE_KEYS[3] + _DOUBLE(1.0)


def line_primitive(
    kind: int,
    pose_bytes: bytes,
    thickness: float,
    points: Sequence[Sequence[float]],
    color_bytes: bytes,
) -> bytes:
    """``foxglove.LinePrimitive`` of ``kind`` (its ``Type``) through ``points`` (x, y, z each),
    one colour, not scale-invariant."""
    return b"".join(
        (
            _VARINT_1 + _varint(kind) if kind else b"",
            _short(_LEN_KEYS[1], pose_bytes),
            _maybe(_DOUBLE_KEYS[2], thickness),
            *[_short(_LEN_KEYS[4], _vector3(x, y, z)) for x, y, z in points],
            _short(_LEN_KEYS[5], color_bytes),
        )
    )


def scene_entity(
    stamp_ns: int,
    frame_id: str,
    entity_id: str,
    *,
    spheres: Sequence[bytes] = (),
    cylinders: Sequence[bytes] = (),
    lines: Sequence[bytes] = (),
) -> bytes:
    """``foxglove.SceneEntity`` shown until replaced (``lifetime`` zero, written), not frame
    locked, of :func:`sphere_primitive`, :func:`cylinder_primitive` and :func:`line_primitive`
    items."""
    return b"".join(
        (
            _time_field(stamp_ns),
            _text(_LEN_KEYS[1], frame_id),
            _text(_LEN_KEYS[2], entity_id),
            _FOREVER,
            *[_field(_SPHERES, item) for item in spheres],
            *[_field(_CYLINDERS, item) for item in cylinders],
            *[_field(_LINES, item) for item in lines],
        )
    )


#: SceneEntity's ``lifetime`` (field 4) as an empty Duration, and the keys of fields 9-11.
_FOREVER = _LEN_KEYS[3] + _SMALL[0]
_SPHERES, _CYLINDERS, _LINES = b"\x4a", b"\x52", b"\x5a"


def scene_update(entities: Sequence[bytes]) -> bytes:
    """``foxglove.SceneUpdate`` of :func:`scene_entity` items, no deletions."""
    return b"".join(_field(_LEN_KEYS[1], item) for item in entities)


def field_values(activation: FloatArray, stimulus: FloatArray) -> bytes:
    """``nfdrive.FieldValues`` (:data:`nfdrive.io.foxglove_schemas.FIELD_VALUES`): the
    activation and stimulus as packed float64, bit for bit (an empty array: left out)."""
    return b"".join((*_packed(_LEN_KEYS[0], activation), *_packed(_LEN_KEYS[1], stimulus)))


def _packed(key: bytes, values: FloatArray) -> tuple[bytes, bytes]:
    """A packed repeated double field of ``values`` as float64, bit for bit, as its key and
    length, then the values (joined by the caller: one copy); empty: left out."""
    # tobytes() copies in C order whatever the strides; only another dtype needs converting.
    data = (values if values.dtype == _LITTLE_F8 else np.asarray(values, "<f8")).tobytes()
    if not data:
        return b"", b""
    head = _PACKED_HEADS.get((key, len(data)))
    if head is None:
        head = key + _varint(len(data))
        if len(_PACKED_HEADS) < 1024:
            _PACKED_HEADS[key, len(data)] = head
    return head, data


_LITTLE_F8 = np.dtype("<f8")
#: Key and length of the packed arrays seen (the same sizes every tick).
_PACKED_HEADS: dict[tuple[bytes, int], bytes] = {}
