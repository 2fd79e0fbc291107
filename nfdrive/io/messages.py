"""What every log and every Zenoh key shares: the JSON encoding, channels, clocks, lifecycle and
events. Each robot kind's own records and schemas build on this (:mod:`nfdrive.io.planar`,
:mod:`nfdrive.io.arm`).

Messages are JSON (``message_encoding="json"``), schemas JSON Schema (``"jsonschema"``), encoded
with orjson. JSON cannot carry ``inf`` or ``nan``: orjson writes them as ``null``; each kind's
decoder says what a ``null`` reads back as.

Times are integer nanoseconds on the loop's clock (:class:`ClockKind`): virtual time from 0 in
simulation, wall-clock Unix ns in real time. Frames: everything is in the one fixed frame
``world`` (a mobile base's world, an arm's base frame).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from enum import StrEnum
from typing import Any

import numpy as np
import orjson

from nfdrive.errors import LogError
from nfdrive.interfaces import FloatArray
from nfdrive.io import json_schema as js
from nfdrive.io.json_schema import JsonSchema

__all__ = [
    "EVENT_SCHEMA",
    "EVENT_TOPIC",
    "MESSAGE_ENCODING",
    "SCHEMA_ENCODING",
    "WORLD_FRAME",
    "ChannelSpec",
    "ClockKind",
    "EventRecord",
    "JsonSchema",
    "Lifecycle",
    "Message",
    "as_float",
    "as_floats",
    "decode",
    "decode_event",
    "encode",
    "event_message",
    "table_or_none",
]

#: MCAP message encoding of every channel.
MESSAGE_ENCODING = "json"
#: MCAP schema encoding of every schema.
SCHEMA_ENCODING = "jsonschema"
#: The one coordinate frame nfdrive publishes in.
WORLD_FRAME = "world"
#: Where events go in every log (and ``event`` on Zenoh).
EVENT_TOPIC = "/nfdrive/event"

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
    """One channel: its topic (a member of its kind's topic enum), the name of its schema and
    the JSON Schema itself."""

    topic: StrEnum
    schema_name: str
    schema: JsonSchema

    def schema_bytes(self) -> bytes:
        """The schema as the bytes stored in an MCAP Schema record."""
        return orjson.dumps(self.schema)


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
