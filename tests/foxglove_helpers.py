"""Reading a log's channels and checking every message against its schema: Foxglove's channels
against the official schemas of the pinned foxglove-sdk package (the descriptors it ships, parsed
by the ``protobuf`` package, never a copy of ours), nfdrive's own against their JSON Schemas."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import foxglove.messages
import jsonschema
import orjson
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from google.protobuf.message import Message as PbMessage
from google.protobuf.unknown_fields import UnknownFieldSet
from mcap.reader import make_reader

from nfdrive.io.foxglove_schemas import FIELD_VALUES
from nfdrive.io.mcap_read import MessageDecoderFactory

#: nfdrive's own protobuf messages (every other nfdrive.* channel is JSON).
NFDRIVE_PROTOBUF = frozenset({FIELD_VALUES})


@dataclass
class LogChannels:
    """Per topic: schema name, schema encoding, message encoding; the decoded messages (dicts,
    in log-time order) with their log times; the raw bytes and schema data."""

    channels: dict[str, tuple[str, str, str]]
    messages: dict[str, list[Any]]
    log_times: dict[str, list[int]]
    raw: dict[str, list[bytes]]
    schema_data: dict[str, bytes]


def log_channels(path: Path) -> LogChannels:
    """Every channel and message of a finished log."""
    out = LogChannels({}, {}, {}, {}, {})
    with path.open("rb") as stream:
        reader = make_reader(stream, decoder_factories=[MessageDecoderFactory()])
        summary = reader.get_summary()
        assert summary is not None
        for channel in summary.channels.values():
            schema = summary.schemas[channel.schema_id]
            out.channels[channel.topic] = (schema.name, schema.encoding, channel.message_encoding)
            out.schema_data[channel.topic] = schema.data
        for _, channel, message, decoded in reader.iter_decoded_messages(log_time_order=True):
            out.messages.setdefault(channel.topic, []).append(decoded)
            out.log_times.setdefault(channel.topic, []).append(message.log_time)
            out.raw.setdefault(channel.topic, []).append(message.data)
    return out


def official_class(name: str) -> type[PbMessage]:
    """The message class of ``foxglove.<Name>`` built straight from foxglove-sdk's descriptor."""
    return schema_class(
        name, getattr(foxglove.messages, name.removeprefix("foxglove.")).get_schema().data
    )


def schema_class(name: str, schema_data: bytes) -> type[PbMessage]:
    """The message class of ``name`` built from a ``FileDescriptorSet`` (a log's schema
    record), by the ``protobuf`` package alone."""
    files = descriptor_pb2.FileDescriptorSet.FromString(schema_data)
    pool = descriptor_pool.DescriptorPool()
    for file in files.file:
        pool.Add(file)
    cls: type[PbMessage] = message_factory.GetMessageClass(pool.FindMessageTypeByName(name))
    return cls


def _assert_no_unknown_fields(message: PbMessage, where: str) -> None:
    assert len(UnknownFieldSet(message)) == 0, f"{where}: fields the schema does not have"
    for field, value in message.ListFields():
        if field.message_type is None:
            continue
        items = value if field.is_repeated else [value]
        for item in items:
            _assert_no_unknown_fields(item, f"{where}.{field.name}")


def assert_every_channel_valid(log: LogChannels) -> None:
    """Foxglove's channels: protobuf, the schema record byte-for-byte the official descriptor,
    every message parsing in it with no field it does not define. nfdrive's: JSON valid against
    the JSON Schema in the log, or (``nfdrive.FieldValues``) protobuf, every message parsing in
    the schema record of the log itself with no field it does not define."""
    for topic, (name, schema_encoding, message_encoding) in log.channels.items():
        if name.startswith("foxglove."):
            official = getattr(foxglove.messages, name.removeprefix("foxglove.")).get_schema()
            assert (schema_encoding, message_encoding) == ("protobuf", "protobuf"), topic
            assert log.schema_data[topic] == official.data, f"{topic}: not the official schema"
            cls = official_class(name)
            for data in log.raw.get(topic, []):
                _assert_no_unknown_fields(cls.FromString(data), topic)
        elif schema_encoding == "protobuf":
            assert name in NFDRIVE_PROTOBUF, topic
            assert message_encoding == "protobuf", topic
            cls = schema_class(name, log.schema_data[topic])
            for data in log.raw.get(topic, []):
                _assert_no_unknown_fields(cls.FromString(data), topic)
        else:
            assert name.startswith("nfdrive."), topic
            assert (schema_encoding, message_encoding) == ("jsonschema", "json"), topic
            schema = orjson.loads(log.schema_data[topic])
            for message in log.messages.get(topic, []):
                jsonschema.validate(message, schema)


def _times(message: Any) -> list[int]:
    """Every ``{"sec", "nsec"}`` time and ``stamp_ns`` inside a decoded message, in ns."""
    found: list[int] = []
    if isinstance(message, dict):
        if set(message) == {"sec", "nsec"}:
            return [int(message["sec"]) * 1_000_000_000 + int(message["nsec"])]
        for key, value in message.items():
            if key in {"stamp_ns", "start_stamp_ns"} and isinstance(value, int):
                found.append(value)
            elif key != "lifetime":  # a duration, not a time
                found += _times(value)
    elif isinstance(message, list):
        for item in message:
            found += _times(item)
    return found


def assert_one_time_base(log: LogChannels, first_ns: int, last_ns: int) -> None:
    """Every log time and every time inside every message lies in ``[first_ns, last_ns]``: one
    clock for the whole log."""
    checked = 0
    for topic, messages in log.messages.items():
        for log_time, message in zip(log.log_times[topic], messages, strict=True):
            assert first_ns <= log_time <= last_ns, f"{topic}: log time {log_time}"
            for stamp in _times(message):
                assert first_ns <= stamp <= last_ns, f"{topic}: a time {stamp} off the log's clock"
                checked += 1
    assert checked > 0
