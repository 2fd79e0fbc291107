"""Reading nfdrive MCAP logs into arrays, and recovering logs whose writer died.

A finished log is read through mcap's seeking reader. A log whose writer was killed has no
summary or footer and ``make_reader`` cannot open it; then every complete record up to the
damage is read with the non-seeking stream reader, sorted by log time, and the result is marked
``recovered``. ``recover_log`` copies that readable part into a new, valid MCAP file.

Times are integer nanoseconds on the loop's clock (see ``RunHeader.clock``).
"""

from __future__ import annotations

import functools
import os
import struct
from collections import Counter
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass
from typing import IO, Any, TypeVar, overload

import zstandard
from mcap.decoder import DecoderFactory
from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.records import Attachment, Channel, Footer, Metadata, Schema
from mcap.records import Message as McapMessage
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from nfdrive.errors import LogError
from nfdrive.io import foxglove_schemas
from nfdrive.io.arm.log import ArmLayout
from nfdrive.io.layouts import LogLayout, RawMessage, RunLog
from nfdrive.io.messages import MESSAGE_ENCODING, decode
from nfdrive.io.planar.log import PlanarLayout

__all__ = [
    "LAYOUTS",
    "MessageDecoderFactory",
    "RecoveryReport",
    "read_log",
    "recover_log",
]

#: The layout of every kind of run: a log is read by the one whose run topic it holds.
LAYOUTS: tuple[type[LogLayout[Any, Any]], ...] = (PlanarLayout, ArmLayout)

L = TypeVar("L", bound=RunLog[Any])

_MCAP_MAGIC = b"\x89MCAP0\r\n"

#: What reading a damaged (cut-off or overwritten) stretch of MCAP raises: mcap's own errors
#: (unexpected end, bad magic, CRC mismatch), short reads of fixed-size fields (struct), bad
#: strings (UnicodeDecodeError is a ValueError), broken compressed chunks (zstd; lz4 raises
#: RuntimeError).
_DAMAGE_ERRORS: tuple[type[Exception], ...] = (
    McapError,
    struct.error,
    ValueError,
    zstandard.ZstdError,
    RuntimeError,
    EOFError,
)


#: What makes the seeking reader give up: damage, or a file too short to seek to its footer
#: (EINVAL). A real I/O error shows up again in the stream reader and is raised from there.
_SEEK_FALLBACK_ERRORS: tuple[type[Exception], ...] = (*_DAMAGE_ERRORS, OSError)


class MessageDecoderFactory(DecoderFactory):
    """Decodes nfdrive's channels into dicts: ``json`` ones with orjson (mcap ships no JSON
    decoder), Foxglove's ``protobuf`` ones in their official schema into the dicts they were
    built from (:func:`nfdrive.io.foxglove_schemas.decode`)."""

    def decoder_for(
        self, message_encoding: str, schema: Schema | None
    ) -> Callable[[bytes], Any] | None:
        """A decoder for JSON channels and Foxglove's protobuf ones, None (let another factory
        try) otherwise."""
        if message_encoding == MESSAGE_ENCODING:
            return decode
        if message_encoding == foxglove_schemas.PROTOBUF and schema is not None:
            try:
                foxglove_schemas.message_class(schema.name)
            except KeyError:
                return None
            return functools.partial(_decode_foxglove, schema.name)
        return None


def _decode_foxglove(name: str, data: bytes) -> Any:
    try:
        return foxglove_schemas.decode(name, data)
    except ValueError as exc:
        raise LogError(str(exc)) from None


@dataclass(frozen=True, slots=True)
class RecoveryReport:
    """What ``recover_log`` copied: messages per topic, and whether the source's end was damaged.

    ``detail`` names what stopped the copy (empty for an intact source).
    """

    source: str
    destination: str
    messages_per_topic: Mapping[str, int]
    damaged_end: bool
    detail: str = ""

    @property
    def messages(self) -> int:
        """Total messages copied."""
        return sum(self.messages_per_topic.values())


# --- opening ------------------------------------------------------------------------------


def _open(path: str) -> IO[bytes]:
    try:
        stream = open(path, "rb")  # noqa: SIM115 - closed by the caller
    except OSError as exc:
        raise LogError(f"cannot open log {path!r}: {exc.strerror}") from exc
    magic = stream.read(len(_MCAP_MAGIC))
    if magic != _MCAP_MAGIC:
        stream.close()
        what = "the file is empty" if not magic else "it does not start with the MCAP magic"
        raise LogError(f"{path!r} is not an MCAP file: {what}")
    stream.seek(0)
    return stream


def _size(stream: IO[bytes]) -> int:
    return os.fstat(stream.fileno()).st_size


def _stream_records(stream: IO[bytes]) -> Iterator[object]:
    """Records in file order; a record can never be longer than the file itself."""
    reader = StreamReader(stream, validate_crcs=True, record_size_limit=_size(stream))
    yield from reader.records


@dataclass
class _StreamOutcome:
    damaged: bool = True
    detail: str = "the file ends without a footer (writer stopped before closing it)"


def _read_stream(stream: IO[bytes]) -> tuple[list[RawMessage], _StreamOutcome]:
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    decoders: dict[int, Callable[[bytes], Any]] = {}
    factory = MessageDecoderFactory()
    out: list[RawMessage] = []
    outcome = _StreamOutcome()
    try:
        for record in _stream_records(stream):
            if isinstance(record, Schema):
                schemas[record.id] = record
            elif isinstance(record, Channel):
                channels[record.id] = record
                decoder = factory.decoder_for(
                    record.message_encoding, schemas.get(record.schema_id)
                )
                if decoder is not None:
                    decoders[record.id] = decoder
            elif isinstance(record, McapMessage):
                channel = channels.get(record.channel_id)
                decoder = decoders.get(record.channel_id)
                if channel is None or decoder is None:
                    continue
                out.append(
                    RawMessage(
                        channel.topic, record.log_time, record.sequence, decoder(record.data)
                    )
                )
            elif isinstance(record, Footer):
                outcome = _StreamOutcome(damaged=False, detail="")
    except _DAMAGE_ERRORS as exc:
        outcome = _StreamOutcome(True, f"damaged record ({type(exc).__name__}: {exc})")
    out.sort(key=lambda raw: raw.log_time)  # stable: ties keep file order
    return out, outcome


def _read_seeking(stream: IO[bytes]) -> list[RawMessage]:
    factory = MessageDecoderFactory()
    reader = make_reader(stream, validate_crcs=True, decoder_factories=[factory])
    summary = reader.get_summary()
    if summary is None:
        raise McapError("no summary section")
    readable = {
        channel.id
        for channel in summary.channels.values()
        if factory.decoder_for(channel.message_encoding, summary.schemas.get(channel.schema_id))
    }
    return [
        RawMessage(channel.topic, message.log_time, message.sequence, decoded)
        for _, channel, message, decoded in reader.iter_decoded_messages(
            log_time_order=True,
            topics=[c.topic for c in summary.channels.values() if c.id in readable],
        )
    ]


def _read_messages(path: str) -> tuple[list[RawMessage], bool, str]:
    with _open(path) as stream:
        try:
            try:
                return _read_seeking(stream), False, ""
            except _SEEK_FALLBACK_ERRORS:
                # No summary or footer (writer killed) or a damaged chunk: read what is readable.
                stream.seek(0)
            raws, outcome = _read_stream(stream)
        except OSError as exc:
            raise LogError(f"cannot read log {path!r}: {exc}") from exc
        return raws, True, outcome.detail


# --- reading ------------------------------------------------------------------------------


@overload
def read_log(path: str | os.PathLike[str]) -> RunLog[Any]: ...
@overload
def read_log(path: str | os.PathLike[str], kind: type[L]) -> L: ...
def read_log(path: str | os.PathLike[str], kind: type[L] | None = None) -> RunLog[Any]:
    """Read a log of any kind into arrays (the kind its run header says); a damaged log is read
    up to the damage. ``kind`` (a log class: ``LogData``, ``ArmLogData``) asks for that kind.

    Raises LogError naming the file when it is not MCAP, holds no run header (of ``kind``;
    garbage, or cut off before the first chunk) or its messages are not nfdrive's.
    """
    name = os.fspath(path)
    raws, recovered, detail = _read_messages(name)
    layouts = [layout for layout in LAYOUTS if kind is None or layout.log_type is kind]
    if not layouts:
        raise TypeError(f"no log layout reads {kind!r}")
    topics = {raw.topic for raw in raws}
    layout = next((layout for layout in layouts if layout.run_topic in topics), layouts[0])
    data: RunLog[Any] = layout.read(name, raws, recovered, detail)
    return data


# --- recovery -----------------------------------------------------------------------------


def recover_log(
    source: str | os.PathLike[str], destination: str | os.PathLike[str]
) -> RecoveryReport:
    """Copy every readable record of ``source`` into a new, valid MCAP file ``destination``.

    Works on intact logs too (``damaged_end`` is then False). Schemas, channels, messages,
    metadata and attachments are copied in file order, up to the first damaged record.
    Raises LogError if ``source`` is not MCAP or not a single message is readable.
    """
    src, dst = os.fspath(source), os.fspath(destination)
    if os.path.exists(dst) and os.path.samefile(src, dst):
        raise LogError(f"recover_log: source and destination are the same file {src!r}")
    counts: Counter[str] = Counter()
    with _open(src) as stream:
        try:
            damaged, detail = _copy_records(stream, dst, src, counts)
        except OSError as exc:
            raise LogError(f"cannot write recovered log {dst!r}: {exc}") from exc
    if not counts:
        os.remove(dst)
        raise LogError(f"{src!r} holds no readable message ({detail})")
    return RecoveryReport(src, dst, dict(counts), damaged, detail)


def _copy_records(stream: IO[bytes], dst: str, src: str, counts: Counter[str]) -> tuple[bool, str]:
    damaged, detail = True, "the file ends without a footer (writer stopped before closing it)"
    with open(dst, "wb") as out:
        writer = Writer(out, compression=CompressionType.ZSTD)
        writer.start(profile="", library="nfdrive recover_log")
        schema_ids: dict[int, int] = {}
        channel_ids: dict[int, int] = {}
        topics: dict[int, str] = {}
        try:
            for record in _stream_records(stream):
                if isinstance(record, Schema) and record.id not in schema_ids:
                    schema_ids[record.id] = writer.register_schema(
                        record.name, record.encoding, record.data
                    )
                elif isinstance(record, Channel) and record.id not in channel_ids:
                    channel_ids[record.id] = writer.register_channel(
                        record.topic,
                        record.message_encoding,
                        schema_ids.get(record.schema_id, 0),
                        dict(record.metadata),
                    )
                    topics[record.id] = record.topic
                elif isinstance(record, McapMessage) and record.channel_id in channel_ids:
                    writer.add_message(
                        channel_ids[record.channel_id],
                        record.log_time,
                        record.data,
                        record.publish_time,
                        record.sequence,
                    )
                    counts[topics[record.channel_id]] += 1
                elif isinstance(record, Metadata):
                    writer.add_metadata(record.name, dict(record.metadata))
                elif isinstance(record, Attachment):
                    writer.add_attachment(
                        record.create_time,
                        record.log_time,
                        record.name,
                        record.media_type,
                        record.data,
                    )
                elif isinstance(record, Footer):
                    damaged, detail = False, ""
        except _DAMAGE_ERRORS as exc:
            damaged, detail = True, f"damaged record ({type(exc).__name__}: {exc})"
        writer.add_metadata(
            "nfdrive.recovery",
            {"source": src, "damaged_end": str(damaged).lower(), "detail": detail},
        )
        writer.finish()  # type: ignore[no-untyped-call]  # mcap leaves it unannotated
    return damaged, detail
