"""What every log and every Zenoh key shares: the JSON encoding, channels, clocks, lifecycle and
events. Each robot kind's own records and schemas build on this (:mod:`nfdrive.io.planar`,
:mod:`nfdrive.io.arm`).

Two encodings, per channel (:class:`ChannelSpec`): Foxglove's well-known messages
(``foxglove.*``) are protobuf in Foxglove's official schemas (:mod:`nfdrive.io.foxglove_schemas`,
which carries ``inf`` and ``nan``); nfdrive's own (``nfdrive.*``) are JSON
(``message_encoding="json"``) with JSON Schemas (``"jsonschema"``), encoded with orjson, but for
the field's values every tick (``nfdrive.FieldValues``: packed doubles, protobuf in a schema of
ours, where JSON's decimal text would be more than twice the bytes). JSON
cannot carry ``inf`` or ``nan``: orjson writes them as ``null``; each kind's decoder says what a
``null`` reads back as.

Times: one time base for every message of a log, integer nanoseconds on the loop's clock
(:class:`ClockKind`): virtual time from 0 in simulation, wall-clock Unix ns in real time. Frames:
the fixed frame ``world`` (a mobile base's world, an arm's base frame); a mobile base's
``base_link`` and its sensor's ``laser``, an arm's link frames, published as
``foxglove.FrameTransforms``.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Mapping
from dataclasses import dataclass
from enum import StrEnum
from typing import Any

import numpy as np
import orjson

from nfdrive.errors import LogError
from nfdrive.interfaces import FloatArray
from nfdrive.io import foxglove_schemas
from nfdrive.io import json_schema as js
from nfdrive.io.json_schema import JsonSchema

__all__ = [
    "BASE_FRAME",
    "EVENT_SCHEMA",
    "EVENT_TOPIC",
    "LASER_FRAME",
    "LOG_TOPIC",
    "MESSAGE_ENCODING",
    "SCHEMA_ENCODING",
    "WORLD_FRAME",
    "ChannelSpec",
    "ClockKind",
    "EventRecord",
    "JsonSchema",
    "Lifecycle",
    "LogLevel",
    "Message",
    "as_float",
    "as_floats",
    "decode",
    "decode_event",
    "encode",
    "event_message",
    "field_arrays_message",
    "log_message",
    "table_or_none",
]

#: MCAP message encoding of nfdrive's own channels.
MESSAGE_ENCODING = "json"
#: MCAP schema encoding of nfdrive's own schemas.
SCHEMA_ENCODING = "jsonschema"
#: The fixed frame (a mobile base's world, an arm's base frame).
WORLD_FRAME = "world"
#: A mobile base's body frame, and its range sensor's frame on it.
BASE_FRAME = "base_link"
LASER_FRAME = "laser"
#: Where events go in every log (and ``event`` on Zenoh).
EVENT_TOPIC = "/nfdrive/event"
#: Events again as ``foxglove.Log`` with a level, for Foxglove's Log panel.
LOG_TOPIC = "/nfdrive/log"

Message = dict[str, Any]

_ORJSON_OPTIONS = orjson.OPT_SERIALIZE_NUMPY


class Lifecycle(StrEnum):
    """Lifecycle state of the service (ros2_control's hardware lifecycle, plus stopped)."""

    UNCONFIGURED = "unconfigured"
    INACTIVE = "inactive"
    ACTIVE = "active"
    FAULT = "fault"
    STOPPED = "stopped"


class ClockKind(StrEnum):
    """Which clock the loop ran on; it is the epoch of every time in the log."""

    #: Wall-clock Unix nanoseconds.
    REALTIME = "realtime"
    #: Virtual nanoseconds from 0, advanced by the loop (simulation).
    VIRTUAL = "virtual"


@dataclass(frozen=True, slots=True)
class ChannelSpec:
    """One channel: its topic (a member of its kind's topic enum), the name of its schema and,
    for nfdrive's own JSON channels, the JSON Schema itself; ``schema`` None is a protobuf
    channel: a Foxglove well-known type in its official schema (:func:`foxglove`), or one of
    nfdrive's own protobuf messages (:data:`nfdrive.io.foxglove_schemas.FIELD_VALUES`)."""

    topic: StrEnum
    schema_name: str
    schema: JsonSchema | None

    @classmethod
    def foxglove(cls, topic: StrEnum, schema_name: str) -> ChannelSpec:
        """A protobuf channel of ``schema_name``: Foxglove's well-known types
        (``foxglove.LaserScan``...) and nfdrive's own protobuf messages."""
        foxglove_schemas.schema_data(schema_name)  # KeyError now if there is none
        return cls(topic, schema_name, None)

    @property
    def message_encoding(self) -> str:
        """MCAP message encoding: ``protobuf`` or ``json``."""
        return foxglove_schemas.PROTOBUF if self.schema is None else MESSAGE_ENCODING

    @property
    def schema_encoding(self) -> str:
        """MCAP schema encoding: ``protobuf`` or ``jsonschema``."""
        return foxglove_schemas.PROTOBUF if self.schema is None else SCHEMA_ENCODING

    def schema_bytes(self) -> bytes:
        """The schema as the bytes stored in an MCAP Schema record."""
        if self.schema is None:
            return foxglove_schemas.schema_data(self.schema_name)
        return orjson.dumps(self.schema)

    def encode(self, message: Any) -> bytes:
        """The bytes of a message on this channel: a dict, or (Foxglove's channels) already one
        of foxglove-sdk's types."""
        if self.schema is None:
            return foxglove_schemas.encode(self.schema_name, message)
        return encode(message)

    def decode(self, data: bytes) -> Message:
        """A message dict back from its bytes; LogError if they are not one."""
        if self.schema is None:
            try:
                return foxglove_schemas.decode(self.schema_name, data)
            except ValueError as exc:
                raise LogError(str(exc)) from None
        return decode(data)


# --- encoding -------------------------------------------------------------------------------


def encode(message: Message) -> bytes:
    """The JSON bytes of a message dict (numpy arrays and scalars allowed)."""
    return orjson.dumps(message, option=_ORJSON_OPTIONS)


def decode(data: bytes) -> Message:
    """A message dict from JSON bytes; LogError if they are not a JSON object."""
    try:
        message = orjson.loads(data)
    except orjson.JSONDecodeError as exc:
        raise LogError(f"message is not valid JSON: {exc}") from None
    if not isinstance(message, dict):
        raise LogError(f"message is not a JSON object but {type(message).__name__}")
    return message


def as_float(value: Any) -> float:
    """A decoded number; JSON ``null`` (a ``nan`` or ``inf`` written) reads as ``nan``."""
    return math.nan if value is None else float(value)


def as_floats(values: Any, null: float = math.nan) -> FloatArray:
    """A decoded array of numbers, ``null`` read as ``null`` (default ``nan``)."""
    # numpy turns JSON null (None) into nan when the dtype is float.
    array = np.asarray(values, dtype=np.float64)
    if not math.isnan(null):
        array[np.isnan(array)] = null
    return array


def field_arrays_message(
    tick: int, stamp_ns: int, activation: FloatArray, stimulus: FloatArray
) -> Message:
    """What every kind's field message (``nfdrive.Field``, ``nfdrive.ArmField``) starts with:
    the tick, its stamp and the neural field's activation and stimulus per neuron (arrays
    C-contiguous, as orjson serialises them)."""
    return {
        "tick": tick,
        "stamp_ns": stamp_ns,
        "activation": np.ascontiguousarray(activation),
        "stimulus": np.ascontiguousarray(stimulus),
    }


# --- events ---------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class EventRecord:
    """Something that happened once. ``kind`` is a short identifier (a StrEnum member works)."""

    stamp_ns: int
    kind: str
    detail: str = ""


def event_message(event: EventRecord) -> Message:
    """``nfdrive.Event``."""
    return {"stamp_ns": event.stamp_ns, "kind": str(event.kind), "detail": event.detail}


def decode_event(message: Mapping[str, Any]) -> EventRecord:
    """An EventRecord from its message."""
    try:
        return EventRecord(
            int(message["stamp_ns"]), str(message["kind"]), str(message.get("detail", ""))
        )
    except (KeyError, TypeError, ValueError) as exc:
        raise LogError(f"invalid nfdrive.Event message: {exc!r}") from None


class LogLevel(enum.IntEnum):
    """``foxglove.Log.Level``."""

    INFO = 2
    WARNING = 3
    ERROR = 4


#: Event kinds that are more than news: the robot stopped for a reason (ERROR), or something was
#: refused, lost or had to be retried (WARNING). Every other kind is INFO.
EVENT_LEVELS: dict[str, LogLevel] = {
    "estop": LogLevel.ERROR,
    "fault": LogLevel.ERROR,
    "collided": LogLevel.ERROR,
    "log_failed": LogLevel.ERROR,
    "reset_failed": LogLevel.ERROR,
    "refused": LogLevel.WARNING,
    "collapsed": LogLevel.WARNING,
    "log_dropped": LogLevel.WARNING,
    "driver_warning": LogLevel.WARNING,
    "driver_restarted": LogLevel.WARNING,
    "blocked": LogLevel.WARNING,
    "no_solution": LogLevel.WARNING,
    "unreachable": LogLevel.WARNING,
    "goal_in_obstacle": LogLevel.WARNING,
}


def log_message(event: EventRecord, name: str) -> Message:
    """``foxglove.Log`` of an event: ``kind: detail`` at the kind's level, from ``name`` (the
    robot id)."""
    kind = str(event.kind)
    sec, nsec = divmod(max(event.stamp_ns, 0), 1_000_000_000)
    return {
        "timestamp": {"sec": sec, "nsec": nsec},
        "level": int(EVENT_LEVELS.get(kind, LogLevel.INFO)),
        "message": f"{kind}: {event.detail}" if event.detail else kind,
        "name": name,
        "file": "",
        "line": 0,
    }


EVENT_SCHEMA: JsonSchema = js.titled(
    js.obj(
        None,
        "Something that happened once (mode change, fault, collision)",
        {
            "stamp_ns": js.STAMP_NS,
            "kind": js.string("Short machine-readable kind"),
            "detail": js.string("Human-readable detail"),
        },
    ),
    "nfdrive.Event",
)


def table_or_none(value: Any) -> Message | None:
    """A JSON object (a run header's ``effective_config``) or None; TypeError otherwise."""
    if value is None:
        return None
    if not isinstance(value, dict):
        raise TypeError(f"expected an object or null, got {type(value).__name__}")
    return value
