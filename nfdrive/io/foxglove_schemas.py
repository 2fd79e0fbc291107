"""Foxglove's official schemas, as the pinned ``foxglove-sdk`` package ships them, and the
protobuf encoding of our message dicts in them.

Every ``foxglove.*`` channel of a log (and of the live view) is protobuf
(``message_encoding="protobuf"``, ``schema_encoding="protobuf"``) with the schema record being
the ``FileDescriptorSet`` that ``foxglove.messages.<Name>.get_schema()`` returns: the official
schema itself, never a copy edited here. Protobuf carries ``inf`` and ``nan``, so a beam without a
hit stays ``inf`` (Foxglove draws no point for it), which JSON could not say.

Messages are built as plain dicts (the field names of the schemas; times as ``{"sec", "nsec"}``,
the shape of Foxglove's JSON schemas) and encoded here; :func:`decode` gives the same dict back,
so a reader needs no protobuf types. Encoding goes through foxglove-sdk's
message types, decoding through the ``protobuf`` package with the same descriptors.

One message of nfdrive's own is protobuf too, in a schema of ours (:data:`FIELD_VALUES`): the
field's activation and stimulus every tick, as packed doubles. In JSON they would be about 13 KB
of decimal text a tick for 360 neurons; packed, 5.8 KB that any protobuf reader (Foxglove's
included: the schema record is its ``FileDescriptorSet``) decodes bit for bit.
"""

from __future__ import annotations

import functools
from collections.abc import Mapping
from typing import Any, Final

import foxglove.messages as _fox
import numpy as np
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from google.protobuf.descriptor import Descriptor
from google.protobuf.message import DecodeError
from google.protobuf.message import Message as PbMessage

__all__ = [
    "FIELD_VALUES",
    "FOXGLOVE_SDK_VERSION",
    "PROTOBUF",
    "decode",
    "encode",
    "message_class",
    "official_schema",
    "schema_data",
]

#: The foxglove-sdk release the schemas come from (pinned in pyproject.toml).
FOXGLOVE_SDK_VERSION: Final = "0.30.3"
#: Message and schema encoding of every ``foxglove.*`` channel.
PROTOBUF: Final = "protobuf"

_TIME_TYPES = frozenset({"google.protobuf.Timestamp", "google.protobuf.Duration"})
_POOL = descriptor_pool.DescriptorPool()
_ADDED: set[str] = set()


#: nfdrive's field values: ``repeated double activation = 1; repeated double stimulus = 2;``
#: (proto3, so packed), one value per neuron each.
FIELD_VALUES: Final = "nfdrive.FieldValues"


def _own_schemas() -> dict[str, bytes]:
    """The ``FileDescriptorSet`` of each protobuf message of nfdrive's own."""
    double = descriptor_pb2.FieldDescriptorProto.TYPE_DOUBLE
    repeated = descriptor_pb2.FieldDescriptorProto.LABEL_REPEATED
    file = descriptor_pb2.FileDescriptorProto(
        name="nfdrive/FieldValues.proto", package="nfdrive", syntax="proto3"
    )
    message = file.message_type.add(name="FieldValues")
    for number, name in enumerate(("activation", "stimulus"), start=1):
        message.field.add(name=name, number=number, type=double, label=repeated)
    return {FIELD_VALUES: descriptor_pb2.FileDescriptorSet(file=[file]).SerializeToString()}


_OWN_SCHEMAS: Final = _own_schemas()


def schema_data(name: str) -> bytes:
    """The serialized ``FileDescriptorSet`` of a protobuf message: ``foxglove.<Name>``'s official
    one (:func:`official_schema`) or one of nfdrive's own (:data:`FIELD_VALUES`); KeyError if
    there is no such schema."""
    own = _OWN_SCHEMAS.get(name)
    return official_schema(name) if own is None else own


def official_schema(name: str) -> bytes:
    """The serialized ``FileDescriptorSet`` of ``foxglove.<Name>`` from foxglove-sdk; KeyError if
    the package has no such schema."""
    prefix, _, short = name.partition(".")
    kind = getattr(_fox, short, None) if prefix == "foxglove" else None
    if kind is None or not hasattr(kind, "get_schema"):
        raise KeyError(f"foxglove-sdk has no schema {name!r}")
    data: bytes = kind.get_schema().data
    return data


@functools.cache
def message_class(name: str) -> type[PbMessage]:
    """The protobuf message class of ``name``, built from its schema (:func:`schema_data`)."""
    files = descriptor_pb2.FileDescriptorSet.FromString(schema_data(name))
    for file in files.file:
        if file.name not in _ADDED:
            _ADDED.add(file.name)
            _POOL.Add(file)
    cls: type[PbMessage] = message_factory.GetMessageClass(_POOL.FindMessageTypeByName(name))
    return cls


#: The SDK's enum of each enum field (protobuf full name -> class).
_ENUMS: dict[str, Any] = {
    "foxglove.LinePrimitive.Type": _fox.LinePrimitiveLineType,
    "foxglove.PackedElementField.NumericType": _fox.PackedElementFieldNumericType,
    "foxglove.SceneEntityDeletion.Type": _fox.SceneEntityDeletionType,
    "foxglove.Log.Level": _fox.LogLevel,
}


def _sdk_enum(full_name: str) -> dict[int, Any]:
    members = (getattr(_ENUMS[full_name], name) for name in dir(_ENUMS[full_name]))
    return {int(m.value): m for m in members if isinstance(m, _ENUMS[full_name])}


@functools.cache
def _plan(name: str) -> tuple[Any, dict[str, tuple[str, Any, bool]]]:
    """The SDK class of ``name`` and, per field: how to build it, with what, repeated or not."""
    fields: dict[str, tuple[str, Any, bool]] = {}
    for field in message_class(name).DESCRIPTOR.fields:
        sub = field.message_type
        if sub is not None and sub.full_name in _TIME_TYPES:
            kind = _fox.Timestamp if sub.full_name.endswith("Timestamp") else _fox.Duration
            fields[field.name] = ("time", kind, field.is_repeated)
        elif sub is not None:
            fields[field.name] = ("message", sub.full_name, field.is_repeated)
        elif field.enum_type is not None:
            fields[field.name] = ("enum", _sdk_enum(field.enum_type.full_name), field.is_repeated)
        else:
            fields[field.name] = ("scalar", None, field.is_repeated)
    return getattr(_fox, name.partition(".")[2]), fields


def _part_of(name: str, value: Any, repeated: bool) -> Any:
    # A part already of foxglove-sdk's types (see nfdrive.io.foxglove) goes in as it is.
    if repeated:
        return [_build(name, v) if isinstance(v, Mapping) else v for v in value]
    return _build(name, value) if isinstance(value, Mapping) else value


def _build(name: str, data: Mapping[str, Any]) -> Any:
    cls, plan = _plan(name)
    kwargs: dict[str, Any] = {}
    for key, value in data.items():
        kind, how, repeated = plan[key]
        if kind == "scalar":
            kwargs[key] = value.tolist() if isinstance(value, np.ndarray) else value
        elif kind == "message":
            kwargs[key] = _part_of(how, value, repeated)
        elif kind == "time":
            kwargs[key] = how(int(value["sec"]), int(value["nsec"]))
        else:
            kwargs[key] = how[int(value)]
    return cls(**kwargs)


def encode(name: str, data: Any) -> bytes:
    """``data`` (a dict in the fields of ``foxglove.<Name>``, or already that SDK type) as
    protobuf bytes, through foxglove-sdk's own types (several times faster than filling protobuf
    messages in Python); bytes (the messages of every tick, :mod:`nfdrive.io.foxglove_wire`) are
    taken as they are. KeyError for a field the schema does not have, TypeError/ValueError for
    a wrong value."""
    if isinstance(data, bytes):
        return data
    message = _build(name, data) if isinstance(data, Mapping) else data
    out: bytes = message.encode()
    return out


def _to_dict(message: PbMessage, descriptor: Descriptor) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for field in descriptor.fields:
        value = getattr(message, field.name)
        sub = field.message_type
        if sub is None:
            out[field.name] = list(value) if field.is_repeated else value
        elif sub.full_name in _TIME_TYPES:
            out[field.name] = {"sec": value.seconds, "nsec": value.nanos}
        elif field.is_repeated:
            out[field.name] = [_to_dict(item, sub) for item in value]
        else:
            out[field.name] = _to_dict(value, sub)
    return out


def decode(name: str, data: bytes) -> dict[str, Any]:
    """The dict of a protobuf message of schema ``name`` (every field, defaults included; the
    arrays of nfdrive's own messages as float64 arrays, a reader holds a log's worth of them);
    ValueError if the bytes are not one."""
    cls = message_class(name)
    try:
        message = cls.FromString(data)
    except DecodeError as exc:
        raise ValueError(f"not a {name} message: {exc}") from None
    out = _to_dict(message, cls.DESCRIPTOR)
    if name in _OWN_SCHEMAS:
        return {key: np.asarray(value, dtype=np.float64) for key, value in out.items()}
    return out
