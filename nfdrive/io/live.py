"""A live view of a run for Foxglove: a WebSocket server on loopback with the same channels and
messages as the run's log (its kind's layout).

The protocol is Foxglove's WebSocket protocol, which foxglove-sdk (0.30.3) names
``foxglove.sdk.v1`` in the handshake: ``foxglove.websocket.v1`` renamed, the same JSON
operations (``serverInfo``, ``advertise``, ``subscribe``) and binary message data (opcode 1,
subscription id, log time, payload), as Foxglove says of it and its app speaks.

The server is foxglove-sdk's (:func:`foxglove.start_server`): it advertises the channels,
handles subscriptions and sends each message only to the clients subscribed to it, dropping the
oldest message of a client that falls more than ``BACKLOG`` messages behind (it never waits for
one). The loop only puts its records on a small queue (``offer``: O(1), never blocks; a full
queue drops the record and counts it); the view's own thread encodes and logs them, so nothing
of this runs on the control thread. When the run is also recorded, the recorder's writer thread
hands the view each tick already encoded (``offer_encoded``), so a tick is encoded once for both.

What comes once (the run header, the scene) is sent again every ``REPEAT_START_S`` of log
time, so a client that connects late still sees the arena.
"""

from __future__ import annotations

import contextlib
import ipaddress
import queue
import threading
from dataclasses import dataclass
from typing import Any, Final

import foxglove

from nfdrive.closing import Closing
from nfdrive.errors import LogError
from nfdrive.io.layouts import LogLayout, write_encoded
from nfdrive.io.messages import EventRecord

__all__ = ["LiveView", "loopback_address"]


def loopback_address(listen: str) -> tuple[str, int]:
    """``(host, port)`` of ``"127.0.0.1:8765"`` (``localhost`` and ``[::1]`` too; port 0: any
    free port). ValueError unless the host is a loopback address: the view never listens
    elsewhere."""
    host, sep, port_text = listen.rpartition(":")
    if not sep or not host:
        raise ValueError(f"expected HOST:PORT, got {listen!r}")
    host = host.removeprefix("[").removesuffix("]")
    try:
        port = int(port_text)
    except ValueError:
        raise ValueError(f"expected a port number after ':', got {listen!r}") from None
    if not 0 <= port <= 65535:
        raise ValueError(f"expected a port in 0..65535, got {port}")
    if host == "localhost":
        host = "127.0.0.1"
    try:
        address = ipaddress.ip_address(host)
    except ValueError:
        raise ValueError(f"expected a loopback IP address, got {host!r}") from None
    if not address.is_loopback:
        raise ValueError(f"expected a loopback address (127.0.0.1, ::1), got {host!r}")
    return str(address), port


class _Stop:
    """Queue sentinel: end the view's thread."""


_STOP: Final = _Stop()


@dataclass(frozen=True, slots=True)
class _Encoded:
    """A tick's messages, encoded by the recorder."""

    stamp_ns: int
    messages: list[tuple[str, bytes]]


class LiveView(Closing):
    """Serves the channels of ``layout_type`` (a kind's layout class) on ``listen``; ``start``
    with the run's header, then ``offer`` ticks and ``event`` events; ``close`` (idempotent)
    stops the server.

    A server that cannot start (the port taken, ...) is a ``LogError`` from the constructor.
    """

    #: Records waiting for the view's thread; past this ``offer`` drops (the view lags).
    QUEUE_SIZE = 8
    #: Messages buffered per client before the oldest is dropped.
    BACKLOG = 256
    #: How often (s of log time) the run header and scene are sent again for late clients.
    REPEAT_START_S = 2.0

    def __init__(self, listen: str, layout_type: type[LogLayout[Any, Any]], *, name: str) -> None:
        try:
            host, port = loopback_address(listen)
        except ValueError as exc:
            raise LogError(f"live view {listen!r}: {exc}") from None
        self._layout_type = layout_type
        self._layout: LogLayout[Any, Any] | None = None
        self._context = foxglove.Context()
        try:
            self._server = foxglove.start_server(
                name=f"nfdrive {name}",
                host=host,
                port=port,
                context=self._context,
                message_backlog_size=self.BACKLOG,
            )
        except RuntimeError as exc:
            raise LogError(f"live view on {listen}: cannot listen: {exc}") from None
        self._channels = {
            spec.topic.value: foxglove.Channel(
                spec.topic.value,
                message_encoding=spec.message_encoding,
                schema=foxglove.Schema(
                    name=spec.schema_name, encoding=spec.schema_encoding, data=spec.schema_bytes()
                ),
                context=self._context,
            )
            for spec in layout_type.channels
        }
        self._queue: queue.Queue[Any] = queue.Queue(self.QUEUE_SIZE)
        self._dropped = 0
        self._closed = False
        self._error: BaseException | None = None
        self._next_start_ns = 0
        self._thread = threading.Thread(target=self._run, name=f"live-view:{port}", daemon=True)
        self._thread.start()

    @property
    def port(self) -> int:
        """The port the server listens on (the one chosen when ``listen`` said port 0)."""
        port: int = self._server.port
        return port

    @property
    def started(self) -> bool:
        """Whether ``start`` was called (the run's header is known)."""
        return self._layout is not None

    @property
    def failed(self) -> bool:
        """Whether the view's thread failed (``close`` raises why)."""
        return self._error is not None

    @property
    def dropped(self) -> int:
        """Records dropped because the view's thread lagged behind."""
        return self._dropped

    def start(self, header: Any) -> None:
        """The run's header is known: lay the run out and send what comes once."""
        self._layout = self._layout_type(header)
        self._put(("start", header.start_stamp_ns))

    def offer(self, record: Any) -> None:
        """Queue a tick for the view: O(1), never blocks; dropped when the view lags or before
        ``start``."""
        if self._layout is not None:
            self._put(record)

    def offer_encoded(self, stamp_ns: int, messages: list[tuple[str, bytes]]) -> None:
        """Queue a tick's messages already encoded (by the recorder, for its log): O(1), never
        blocks, dropped like :meth:`offer`."""
        if self._layout is not None:
            self._put(_Encoded(stamp_ns, messages))

    def event(self, event: EventRecord) -> None:
        """Queue an event for the view (dropped like a tick when the view lags)."""
        if self._layout is not None:
            self._put(event)

    def close(self) -> None:
        """Stop the thread and the server. Idempotent. Raises LogError if the thread failed."""
        if not self._closed:
            self._closed = True
            self._queue.put(_STOP)  # the thread drains the queue: this waits little
            self._thread.join()
            with contextlib.suppress(RuntimeError):  # stopping a server that already stopped
                self._server.stop()
            if self._error is not None:
                raise LogError(f"live view failed: {self._error}") from self._error

    def _put(self, item: Any) -> None:
        if self._closed or self._error is not None:
            return
        try:
            self._queue.put_nowait(item)
        except queue.Full:
            self._dropped += 1

    # --- the view's thread ------------------------------------------------------------------

    def _add(self, topic: str, stamp_ns: int, data: bytes, sequence: int = 0) -> None:
        self._channels[topic].base.log(data, stamp_ns)  # bytes: past Channel.log's checks

    def _send(self, item: Any, layout: LogLayout[Any, Any]) -> None:
        if isinstance(item, tuple):
            layout.write_start(self._add, item[1])
            self._next_start_ns = item[1] + round(self.REPEAT_START_S * 1e9)
        elif isinstance(item, EventRecord):
            layout.write_event(self._add, item)
        else:
            if item.stamp_ns >= self._next_start_ns:
                layout.write_start(self._add, item.stamp_ns)
                self._next_start_ns = item.stamp_ns + round(self.REPEAT_START_S * 1e9)
            if isinstance(item, _Encoded):
                write_encoded(self._add, item.stamp_ns, 0, item.messages)
            else:
                layout.write_tick(self._add, item)

    def _run(self) -> None:
        try:
            while not isinstance(item := self._queue.get(), _Stop):
                layout = self._layout
                if layout is not None:
                    self._send(item, layout)
        # A failure (an unencodable value, ...) ends the view, never the loop: it is kept and
        # raised by close(); further records are ignored.
        except Exception as exc:  # noqa: BLE001
            self._error = exc
            while not isinstance(self._queue.get(), _Stop):
                pass
