"""How a robot kind's run is laid out in an MCAP file, both ways: its channels, what is written
once at the start and the messages of one tick, and how a log's messages assemble back into
arrays (:class:`RunLog`).

``McapRecorder`` owns the file, the queue and the writer thread, and ``read_log``
(:mod:`nfdrive.io.mcap_read`) the reading of any log; a layout only turns records into messages,
through the ``add(topic, stamp_ns, data, sequence)`` it is handed, and messages back into a
kind's :class:`RunLog`. Each kind has one (:mod:`nfdrive.io.planar.log`,
:mod:`nfdrive.io.arm.log`), listed in :data:`nfdrive.io.mcap_read.LAYOUTS`. A layout for
writing lives as long as one recorder and may keep state between ticks.

Reading: the messages of a tick are matched by their ``tick`` (topics in ``tick_topics``) or,
for the protobuf messages that carry none, by the log time and sequence of the tick's first
``tick_topics`` message (``stamp_topics``: channels with one message every tick, so the
per-channel sequences agree; a channel written less often cannot be one); a tick is
complete when every topic of ``required`` is there (the field, written last, implies the rest in
a cut-off log).
"""

from __future__ import annotations

import abc
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, ClassVar, Generic, Protocol, TypeVar

import numpy as np
import numpy.typing as npt
from mcap.writer import CompressionType

from nfdrive.errors import LogError
from nfdrive.interfaces import FloatArray
from nfdrive.io.messages import (
    EVENT_TOPIC,
    LOG_TOPIC,
    ChannelSpec,
    EventRecord,
    Lifecycle,
    Message,
    decode_event,
    event_message,
    log_message,
)

__all__ = [
    "VIEW_RATE_HZ",
    "AddMessage",
    "IntArray",
    "LogLayout",
    "LogParts",
    "RawMessage",
    "RunLog",
    "TickParts",
    "ViewRate",
]

IntArray = npt.NDArray[np.int64]

#: ``add(topic, stamp_ns, data, sequence)``: write one message (log and publish time
#: ``stamp_ns``) on a channel of the layout.
AddMessage = Callable[[str, int, bytes, int], None]

#: Most messages a second of what only Foxglove shows (a mobile base's ring, frames and pose, an
#: arm's sphere), in log time: a display's rate, a tenth of the daemon's 500 Hz loop.
VIEW_RATE_HZ = 50.0


class ViewRate:
    """When a tick carries what only Foxglove shows: every tick of a loop at ``VIEW_RATE_HZ`` or
    slower, and of a faster one (``thinned``) the first tick, then the first one at least a
    ``VIEW_RATE_HZ`` period of log time after the last that did (and any tick whose clock went
    back). Foxglove places a message between views by the frames around its time
    (``CoordinateFrame.findClosestTransforms`` of its 3D panel): docs/performance.md, part 5."""

    def __init__(self, rate_hz: float) -> None:
        #: Whether the loop outruns the view (so that not every tick carries it).
        self.thinned = rate_hz > VIEW_RATE_HZ
        self._period_ns = round(1e9 / VIEW_RATE_HZ)
        self._last_ns: int | None = None

    def due(self, stamp_ns: int) -> bool:
        """Whether the tick at ``stamp_ns`` carries the view (called once per tick, in order)."""
        if not self.thinned:
            return True
        last = self._last_ns
        if last is not None and 0 <= stamp_ns - last < self._period_ns:
            return False
        self._last_ns = stamp_ns
        return True


class _Header(Protocol):
    """What every kind's run header has."""

    @property
    def start_stamp_ns(self) -> int:
        """The loop clock when the run began."""
        ...

    @property
    def robot_id(self) -> str:
        """Identifier of the robot."""
        ...


class _Record(Protocol):
    """What every kind's tick record has."""

    @property
    def tick(self) -> int:
        """Tick counter from 0."""
        ...

    @property
    def stamp_ns(self) -> int:
        """The loop clock of the tick."""
        ...


H = TypeVar("H", bound=_Header)
R = TypeVar("R", bound=_Record)


@dataclass(frozen=True, slots=True)
class RawMessage:
    """One decoded message of a log, with its topic, log time and sequence."""

    topic: str
    log_time: int
    sequence: int
    message: Message


#: The messages of one complete tick, by topic.
TickParts = Mapping[str, Message]


@dataclass(frozen=True, slots=True, eq=False, kw_only=True)
class RunLog(Generic[H]):
    """A log as arrays over its T complete ticks, in log-time order: what every kind's log has
    (each kind adds its own columns).

    The loop's health is in ``period_ns``, ``compute_ns``, ``overruns`` (T,), ``lifecycle`` and
    ``fault`` (one per tick). ``recovered`` says the file was damaged (writer killed) and only
    the part before the damage was read.
    """

    path: str
    header: H
    tick: IntArray
    stamp_ns: IntArray
    period_ns: IntArray
    compute_ns: IntArray
    overruns: IntArray
    lifecycle: tuple[Lifecycle, ...]
    fault: tuple[str | None, ...]
    events: tuple[EventRecord, ...]
    recovered: bool

    @property
    def ticks(self) -> int:
        """Number of complete ticks."""
        return len(self.tick)

    def health_at(self, index: int) -> dict[str, Any]:
        """The loop's health at the ``index``-th tick, as keyword arguments of a tick record."""
        return {
            "period_ns": int(self.period_ns[index]),
            "compute_ns": int(self.compute_ns[index]),
            "overruns": int(self.overruns[index]),
            "lifecycle": self.lifecycle[index],
            "fault": self.fault[index],
        }

    @property
    def time_s(self) -> FloatArray:
        """Seconds since the first tick."""
        if not len(self.stamp_ns):
            return np.zeros(0)
        elapsed: FloatArray = (self.stamp_ns - self.stamp_ns[0]).astype(np.float64)
        return elapsed / 1e9


@dataclass(frozen=True, slots=True)
class LogParts(Generic[H]):
    """What reading found in a log of a kind: its header, its complete ticks (the messages of
    each, by topic, in time order) and its events."""

    path: str
    header: H
    ticks: Sequence[TickParts]
    events: tuple[EventRecord, ...]
    recovered: bool

    def common(self) -> dict[str, Any]:
        """The fields every :class:`RunLog` has besides its columns."""
        return {
            "path": self.path,
            "header": self.header,
            "events": self.events,
            "recovered": self.recovered,
        }


class LogLayout(abc.ABC, Generic[H, R]):
    """Channels, message writing and reading back of one kind of run: header ``H`` (with a
    ``start_stamp_ns``), tick records ``R`` (with ``tick`` and ``stamp_ns``).

    Must implement: the class attributes, ``start_messages``, ``tick_messages``,
    ``decode_header`` and ``assemble``. Writing runs on the recorder's writer thread.
    """

    #: Every channel, in registration order.
    channels: ClassVar[tuple[ChannelSpec, ...]]
    #: The tick record type ``McapRecorder.record`` accepts.
    record_type: ClassVar[type[Any]]
    #: The log's class (a :class:`RunLog`) that ``assemble`` returns.
    log_type: ClassVar[type[Any]]
    #: Topic of the run header (what tells a log of this kind), and how errors name it.
    run_topic: ClassVar[str]
    header_name: ClassVar[str]
    #: Topics whose messages carry their tick, and those matched by log time and sequence.
    tick_topics: ClassVar[tuple[str, ...]]
    stamp_topics: ClassVar[tuple[str, ...]] = ()
    #: The topics a tick needs to count as complete.
    required: ClassVar[tuple[str, ...]]
    #: Topic of ``EventRecord`` messages (one of ``channels``), and of the same as
    #: ``foxglove.Log`` for Foxglove's Log panel.
    event_topic: ClassVar[str] = EVENT_TOPIC
    log_topic: ClassVar[str] = LOG_TOPIC

    def __init__(self, header: H) -> None:
        self.header = header
        self._specs = {spec.topic.value: spec for spec in self.channels}

    @property
    def compression(self) -> CompressionType:
        """How the recorder compresses this log's chunks unless told otherwise: zstd (level 1),
        the smallest files for what it costs."""
        return CompressionType.ZSTD

    @property
    def start_stamp_ns(self) -> int:
        """The loop clock when the run began (the log time of what comes once)."""
        return self.header.start_stamp_ns

    @abc.abstractmethod
    def start_messages(self) -> list[tuple[str, Message]]:
        """What comes once at the start, by topic (the run header first)."""

    @abc.abstractmethod
    def tick_messages(self, record: R) -> list[tuple[str, Message | bytes]]:
        """The messages of one tick, by topic, in the order written (the field last): dicts, or
        Foxglove's messages already protobuf (:mod:`nfdrive.io.foxglove_wire`)."""

    def encode(self, topic: str, message: Message | bytes) -> bytes:
        """The bytes of ``message`` on ``topic`` (protobuf or JSON, as its channel says; a
        Foxglove message already encoded as it is)."""
        return self._specs[topic].encode(message)

    def write_start(self, add: AddMessage, stamp_ns: int | None = None) -> None:
        """Write what comes once (at the start of each piece of a split log), at ``stamp_ns``
        (None: the run's start stamp)."""
        stamp = self.start_stamp_ns if stamp_ns is None else stamp_ns
        for topic, message in self.start_messages():
            add(topic, stamp, self.encode(topic, message), 0)

    def encode_tick(self, record: R) -> list[tuple[str, bytes]]:
        """The bytes of one tick's messages, by topic, in the order written (encoded once, for
        the log and the live view alike)."""
        specs = self._specs
        return [
            (topic, specs[topic].encode(message)) for topic, message in self.tick_messages(record)
        ]

    def write_tick(self, add: AddMessage, record: R) -> None:
        """Write the messages of one tick at its stamp, its tick as their sequence."""
        write_encoded(add, record.stamp_ns, record.tick, self.encode_tick(record))

    def write_event(self, add: AddMessage, event: EventRecord) -> None:
        """Write an event at its stamp: ``nfdrive.Event`` and ``foxglove.Log``."""
        add(
            self.event_topic, event.stamp_ns, self.encode(self.event_topic, event_message(event)), 0
        )
        log = log_message(event, self.header.robot_id)
        add(self.log_topic, event.stamp_ns, self.encode(self.log_topic, log), 0)

    @staticmethod
    @abc.abstractmethod
    def decode_header(message: Message) -> Any:
        """The run header from its message; LogError if it is not one."""

    @classmethod
    @abc.abstractmethod
    def assemble(cls, parts: LogParts[H]) -> RunLog[H]:
        """The log's arrays from its complete ticks; LogError naming the file if a message
        is not nfdrive's."""

    @classmethod
    def read(cls, path: str, raws: Sequence[RawMessage], recovered: bool, detail: str) -> Any:
        """Assemble a log of this kind from its messages (in log-time order)."""
        header: H | None = None
        events: list[EventRecord] = []
        by_tick: dict[str, dict[int, Message]] = {topic: {} for topic in cls.tick_topics}
        by_stamp: dict[str, dict[tuple[int, int], Message]] = {t: {} for t in cls.stamp_topics}
        first = cls.tick_topics[0]
        # A tick's messages share log time and sequence; its first tick topic says which.
        keys: dict[int, tuple[int, int]] = {}
        for raw in raws:
            topic = raw.topic
            if topic in by_tick:
                tick = message_tick(path, raw)
                by_tick[topic].setdefault(tick, raw.message)
                if topic == first:
                    keys.setdefault(tick, (raw.log_time, raw.sequence))
            elif topic in by_stamp:
                by_stamp[topic].setdefault((raw.log_time, raw.sequence), raw.message)
            elif topic == cls.event_topic:
                events.append(decode_event(raw.message))
            elif topic == cls.run_topic and header is None:
                header = cls.decode_header(raw.message)
        if header is None:
            why = f" ({detail})" if detail else ""
            raise LogError(f"{path!r} holds no readable {cls.header_name}{why}")
        complete: list[dict[str, Message]] = []
        try:
            for tick, state in by_tick[first].items():
                parts = {first: state}
                key = keys[tick]
                for topic, messages in by_tick.items():
                    if tick in messages:
                        parts[topic] = messages[tick]
                for topic, stamped in by_stamp.items():
                    if key in stamped:
                        parts[topic] = stamped[key]
                if all(topic in parts for topic in cls.required):
                    complete.append(parts)
            complete.sort(key=lambda p: (int(p[first]["stamp_ns"]), int(p[first]["tick"])))
        except (KeyError, TypeError, ValueError) as exc:
            raise LogError(f"{path!r}: invalid {first} message: {exc!r}") from None
        ordered = tuple(sorted(events, key=lambda event: event.stamp_ns))
        return cls.assemble(LogParts(path, header, complete, ordered, recovered))


def write_encoded(
    add: AddMessage, stamp_ns: int, sequence: int, messages: list[tuple[str, bytes]]
) -> None:
    """Write a tick's encoded messages (:meth:`LogLayout.encode_tick`) at ``stamp_ns``."""
    for topic, data in messages:
        add(topic, stamp_ns, data, sequence)


def message_tick(path: str, raw: RawMessage) -> int:
    """The tick a message is for; LogError naming the file if it has no valid one."""
    try:
        return int(raw.message["tick"])
    except (KeyError, TypeError, ValueError) as exc:
        raise LogError(f"{path!r}: a {raw.topic} message without a valid tick: {exc!r}") from None
