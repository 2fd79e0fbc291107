"""Recording a run into an MCAP file, off the control thread.

The loop calls ``record(tick)`` and ``event(ev)``: both only put the record on a bounded queue.
A writer thread encodes (protobuf for Foxglove's channels, orjson for ours) and writes. A full
queue blocks the caller when ``block_when_full`` (simulation on the virtual clock: lose nothing)
and otherwise drops the record and counts it (real time: the loop never waits for the disk).

With ``on_caller_thread`` there is no writer thread: ``record``/``event`` encode and write before
they return (the virtual clock: nothing is real time, so a thread would only keep the loop's
period; beside a loop that never sleeps it holds the GIL in turn with it and, on a free second
core, made the recording cost 1.8x the CPU, 415 against 227 us a tick of the paper arena:
docs/performance.md, part 9). The file, the bytes and the errors are the same either way.

The MCAP writer is foxglove-sdk's (Rust: chunking, zstd/lz4 and indexes cost a few
microseconds a message, where mcap's Python writer spent about 10 us a message plus the
compression; see :mod:`nfdrive.io.benchmark`). It writes through :class:`_Sink`, our file
object, which keeps the first ``OSError``: the SDK only logs a failed write, so the writer thread
checks the sink after every message.

A failure of the writer thread (disk full, removed directory, ...) is stored and raised as
``LogError`` on the caller's side at the next ``record``/``event``/``close``, never swallowed.

Each completed chunk is written straight to the file (an unbuffered file), so a writer killed
mid-run leaves every chunk before the last one readable: see
``nfdrive.io.mcap_read.recover_log``. ``chunk_size`` bounds what a crash can lose.

What goes into the file is the kind's layout (:mod:`nfdrive.io.layouts`): a mobile base's
(:class:`~nfdrive.io.planar.log.PlanarLayout`, ``TickRecord``) or an arm's
(:class:`~nfdrive.io.arm.log.ArmLayout`, ``ArmTickRecord``), built on the run's header.
"""

from __future__ import annotations

import contextlib
import io
import os
import queue
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import IO, Any, Final

import foxglove
from foxglove.mcap import MCAPCompression, MCAPWriteOptions
from mcap.writer import CompressionType

from nfdrive import __version__
from nfdrive.closing import Closing
from nfdrive.errors import LogError
from nfdrive.io.layouts import LogLayout, write_encoded
from nfdrive.io.messages import EventRecord

__all__ = ["EncodedTick", "McapRecorder", "RecorderStats", "piece_path"]

#: Event kind written at close when records were dropped.
DROPPED_EVENT_KIND = "log_dropped"


def piece_path(path: str, index: int) -> str:
    """Where piece ``index`` of a split log goes: the path itself first, then ``run.1.mcap``,
    ``run.2.mcap``... beside ``run.mcap``."""
    if index == 0:
        return path
    stem, suffix = os.path.splitext(path)
    return f"{stem}.{index}{suffix}"


class _Stop:
    """Queue sentinel: finish the file and end the writer thread."""


class _Sink(io.RawIOBase):
    """The file the SDK's MCAP writer writes to: the stream, keeping the first write error (the
    SDK logs a failed write and carries on; the writer thread raises it instead)."""

    def __init__(self, stream: IO[bytes]) -> None:
        super().__init__()
        self.stream = stream
        self.error: OSError | None = None
        self.written = 0

    def writable(self) -> bool:
        return True

    def seekable(self) -> bool:
        return True

    def write(self, data: Any) -> int:
        try:
            written = self.stream.write(data)
        except OSError as exc:
            if self.error is None:
                self.error = exc
            raise
        count = len(data) if written is None else written
        self.written += count
        return count

    def seek(self, offset: int, whence: int = os.SEEK_SET) -> int:
        return self.stream.seek(offset, whence)

    def tell(self) -> int:
        return self.stream.tell()

    def flush(self) -> None:
        self.stream.flush()


#: The zstd level of the recorder's chunks.
ZSTD_LEVEL = 1

_COMPRESSION: dict[CompressionType, MCAPCompression | None] = {
    CompressionType.ZSTD: MCAPCompression.Zstd,
    CompressionType.LZ4: MCAPCompression.Lz4,
    CompressionType.NONE: None,
}


_STOP: Final = _Stop()

#: ``on_encoded(stamp_ns, messages)``: a tick's messages as written, ``(topic, bytes)`` each.
EncodedTick = Callable[[int, list[tuple[str, bytes]]], None]


@dataclass(frozen=True, slots=True)
class RecorderStats:
    """Counters of a recorder; ``writer_busy_ns`` is the writer thread's time encoding+writing
    (wall time: on a loaded machine it includes the time other processes had the core, and
    waits for the GIL), ``writer_cpu_ns`` the CPU time of that work (the thread's own clock:
    what it costs the machine, and about how long it holds the GIL)."""

    ticks_written: int
    events_written: int
    dropped: int
    writer_busy_ns: int
    writer_cpu_ns: int = 0

    @property
    def writer_us_per_tick(self) -> float:
        """Mean writer time per tick in microseconds (events included, they are rare)."""
        return self.writer_busy_ns / 1000.0 / max(self.ticks_written, 1)

    @property
    def writer_cpu_us_per_tick(self) -> float:
        """Mean writer CPU time per tick in microseconds (events included)."""
        return self.writer_cpu_ns / 1000.0 / max(self.ticks_written, 1)


class McapRecorder(Closing):
    """Writes a run header, its scene, ticks and events into an MCAP file, as ``layout`` (the
    kind's, built on the run's header) lays them out.

    ``record`` takes the layout's record type (``TickRecord`` for a mobile base,
    ``ArmTickRecord`` for an arm); a record of another kind is a ``TypeError`` there.

    The file is created (truncated) by the constructor; a path that cannot be written is a
    ``LogError`` there. Use as a context manager or call ``close()`` (idempotent). ``record``
    and ``event`` are meant for one producer thread (the loop).
    """

    #: How long (s) a blocked ``record`` waits before checking that the writer is still alive.
    PUT_POLL_S = 0.25
    #: Default uncompressed chunk size: about 25 ticks of a 500 Hz loop with 360-element arrays
    #: (10 KB a tick; 18 of a 50 Hz one, 14 KB), a fraction of a second of real time, what a
    #: SIGKILL can lose. 1 MB chunks compress 3 % better and cost the writer 0-10 % less CPU
    #: (docs/performance.md, part 5); neither bounds how long one message's write holds the
    #: GIL (zstd compresses each 128 KB block as the chunk fills, 0.5 ms here, at any chunk
    #: size): nfdrive.io.benchmark, docs/performance.md.
    DEFAULT_CHUNK_SIZE = 256 * 1024

    def __init__(
        self,
        path: str | os.PathLike[str],
        layout: LogLayout[Any, Any],
        *,
        block_when_full: bool,
        queue_size: int = 8192,
        chunk_size: int = DEFAULT_CHUNK_SIZE,
        compression: CompressionType | None = None,
        stream: IO[bytes] | None = None,
        max_bytes: int | None = None,
        max_duration_s: float | None = None,
        on_encoded: EncodedTick | None = None,
        on_caller_thread: bool = False,
    ) -> None:
        """``stream`` replaces the file at ``path`` (tests inject failing streams with it).

        ``on_encoded(stamp_ns, messages)`` is handed each tick's encoded messages on the writer
        thread once they are written (the live view: each tick is encoded once for both); it
        must not block.

        ``compression`` None: the layout's (:attr:`LogLayout.compression`: zstd level 1, which
        compresses these logs to about 40 %, or lz4 where the writer's CPU matters more than 10 %
        of the bytes: a mobile base's loop faster than the view).

        ``max_bytes`` and ``max_duration_s`` split the log into pieces (:func:`piece_path`):
        a piece ends before the first tick that finds it at least that big (it may pass the
        size by up to a chunk) or that long; each piece is a whole MCAP file that starts with
        the run header and scene, and every tick is in exactly one piece.

        ``on_caller_thread``: no writer thread, every record written before ``record`` returns
        (``block_when_full`` and ``queue_size`` then do not apply: nothing is queued).
        """
        if queue_size < 1:
            raise ValueError(f"queue_size must be >= 1, got {queue_size}")
        self._path = os.fspath(path)
        self._block = block_when_full
        self._layout = layout
        self._record_type: type[Any] = layout.record_type
        self._queue: queue.Queue[Any] = queue.Queue(queue_size)
        self._error: BaseException | None = None
        self._error_raised = False
        self._closed = False
        self._drop_lock = threading.Lock()
        self._dropped = 0
        self._ticks_written = 0
        self._events_written = 0
        self._busy_ns = 0
        self._cpu_ns = 0
        self._last_stamp_ns = layout.start_stamp_ns
        self._options = (layout.compression if compression is None else compression, chunk_size)
        self._max_bytes = max_bytes
        self._max_duration_ns = None if max_duration_s is None else round(max_duration_s * 1e9)
        self._paths: list[str] = []
        #: Who else gets each tick's encoded messages (None: nobody).
        self.on_encoded = on_encoded
        self._open_piece(stream, layout.start_stamp_ns)
        self._thread: threading.Thread | None = None
        if not on_caller_thread:
            self._thread = threading.Thread(
                target=self._run, name=f"mcap-writer:{os.path.basename(self._path)}", daemon=True
            )
            self._thread.start()

    def _open_piece(self, stream: IO[bytes] | None, start_ns: int) -> None:
        """Open the next piece (the first: ``stream`` or the path) and write its start."""
        path = piece_path(self._path, len(self._paths))
        if stream is None:
            try:
                # Unbuffered: what the writer hands over is in the file, a SIGKILL loses no more.
                stream = open(path, "wb", buffering=0)  # noqa: SIM115 - owned until close()
            except OSError as exc:
                raise LogError(f"cannot create log {path!r}: {exc.strerror}") from exc
        self._paths.append(path)
        self._stream: IO[bytes] = stream
        self._sink = _Sink(stream)
        self._piece_start_ns = start_ns
        self._piece_ticks = 0
        # A context of our own: the channels reach this file only (never a global sink).
        self._context = foxglove.Context()
        compression, chunk_size = self._options
        try:
            options = MCAPWriteOptions(
                compression=_COMPRESSION[compression],
                profile="",
                chunk_size=chunk_size,
                compression_threads=0,  # no thread pool of its own: this thread is the writer
                # zstd level 1: the files as small as at its default (3), a quarter faster (the
                # field's float64 values hardly compress at any level): nfdrive.io.benchmark.
                compression_level=ZSTD_LEVEL if compression is CompressionType.ZSTD else 0,
            )
            self._writer = foxglove.open_mcap(
                self._sink, context=self._context, writer_options=options
            )
            self._writer.write_metadata(
                "nfdrive", {"version": __version__, "piece": str(len(self._paths) - 1)}
            )
            self._channels = {
                spec.topic.value: foxglove.Channel(
                    spec.topic.value,
                    message_encoding=spec.message_encoding,
                    schema=foxglove.Schema(
                        name=spec.schema_name,
                        encoding=spec.schema_encoding,
                        data=spec.schema_bytes(),
                    ),
                    context=self._context,
                )
                for spec in self._layout.channels
            }
            self._layout.write_start(self._add, start_ns)
            # The first chunk holds schemas, channels and the header: flush it now so that even
            # a log cut short right after the start can be read.
            self._writer.flush()
            self._check_sink()
        except (OSError, ValueError, RuntimeError) as exc:
            with contextlib.suppress(OSError):
                stream.close()
            raise LogError(f"cannot start log {path!r}: {exc}") from exc

    def _finish_piece(self) -> None:
        try:
            self._writer.close()
        except RuntimeError:
            self._check_sink()  # the write error itself, if that was it
            raise
        self._check_sink()
        self._stream.close()

    def _rotation_due(self, stamp_ns: int) -> bool:
        if not self._piece_ticks:
            return False
        if self._max_bytes is not None and self._sink.written >= self._max_bytes:
            return True
        limit = self._max_duration_ns
        return limit is not None and stamp_ns - self._piece_start_ns >= limit

    # --- caller side ----------------------------------------------------------------------

    @property
    def path(self) -> str:
        """The file being written."""
        return self._path

    @property
    def paths(self) -> list[str]:
        """Every piece written so far (one unless the log is split), in order."""
        return list(self._paths)

    @property
    def dropped(self) -> int:
        """Records dropped because the queue was full (only with ``block_when_full=False``)."""
        return self._dropped

    @property
    def stats(self) -> RecorderStats:
        """Current counters (read without locking: approximate while running)."""
        return RecorderStats(
            self._ticks_written, self._events_written, self._dropped, self._busy_ns, self._cpu_ns
        )

    def record(self, tick: Any) -> None:
        """Queue a tick for writing. O(1); blocks only with ``block_when_full``.

        TypeError if the tick is not of the layout's kind (before anything is queued).
        """
        if not isinstance(tick, self._record_type):
            raise TypeError(
                f"log {self._path!r} records {self._record_type.__name__}, "
                f"not {type(tick).__name__}"
            )
        self._put(tick)

    def event(self, event: EventRecord) -> None:
        """Queue an event for writing, under the same full-queue policy as ticks."""
        self._put(event)

    def close(self) -> None:
        """Write what is queued, finish the file (summary, footer) and close it. Idempotent.

        Raises LogError if the writer failed and no ``record``/``event`` has raised it yet.
        """
        if not self._closed:
            self._closed = True
            if self._thread is None:
                if self._error is None:
                    self._guarded(self._finish)
            else:
                self._put_blocking(_STOP)
                self._thread.join()
        self._raise_if_failed()

    def _put(self, item: Any) -> None:
        # Once the writer has failed, every further record raises: the log is dead.
        self._raise_if_failed(again=True)
        if self._closed:
            raise LogError(f"log {self._path!r} is closed")
        if self._thread is None:
            self._guarded(lambda: self._write_item(item))
            self._raise_if_failed()
            return
        if self._block:
            self._put_blocking(item)
            return
        try:
            self._queue.put_nowait(item)
        except queue.Full:
            with self._drop_lock:
                self._dropped += 1

    def _put_blocking(self, item: Any) -> None:
        # The writer drains the queue even after a failure, so this only waits for disk speed;
        # the poll guards against a writer thread that is gone for any other reason.
        while True:
            try:
                self._queue.put(item, timeout=self.PUT_POLL_S)
            except queue.Full:
                assert self._thread is not None  # only the writer thread's queue fills
                if not self._thread.is_alive():
                    self._raise_if_failed()
                    raise LogError(f"writer thread of {self._path!r} ended") from None
            else:
                return

    def _raise_if_failed(self, *, again: bool = False) -> None:
        if self._error is not None and (again or not self._error_raised):
            self._error_raised = True
            raise LogError(f"writing log {self._path!r} failed: {self._error}") from self._error

    # --- writer thread --------------------------------------------------------------------

    def _add(self, topic: str, stamp_ns: int, data: bytes, sequence: int = 0) -> None:
        # The SDK numbers each channel's messages from 1: one message per tick and channel, so a
        # tick's messages share their sequence (what reading matches them by).
        self._channels[topic].base.log(data, stamp_ns)  # bytes: past Channel.log's type checks
        self._check_sink()

    def _check_sink(self) -> None:
        if self._sink.error is not None:
            raise self._sink.error

    def _write_tick(self, tick: Any) -> None:
        if self._rotation_due(tick.stamp_ns):
            self._finish_piece()
            self._open_piece(None, tick.stamp_ns)
        encoded = self._layout.encode_tick(tick)
        write_encoded(self._add, tick.stamp_ns, tick.tick, encoded)
        if self.on_encoded is not None:
            self.on_encoded(tick.stamp_ns, encoded)
        self._last_stamp_ns = tick.stamp_ns
        self._ticks_written += 1
        self._piece_ticks += 1

    def _write_event(self, event: EventRecord) -> None:
        self._layout.write_event(self._add, event)
        self._events_written += 1

    def _write_item(self, item: Any) -> None:
        """Write one tick or event, timing it (on whichever thread writes)."""
        started, started_cpu = time.perf_counter_ns(), time.thread_time_ns()
        if isinstance(item, EventRecord):
            self._write_event(item)
        else:
            self._write_tick(item)
        self._busy_ns += time.perf_counter_ns() - started
        self._cpu_ns += time.thread_time_ns() - started_cpu

    def _write_loop(self) -> None:
        get = self._queue.get
        while not isinstance(item := get(), _Stop):
            self._write_item(item)
        self._finish()

    def _finish(self) -> None:
        if self._dropped:
            detail = f"{self._dropped} records dropped: the log queue was full"
            self._write_event(EventRecord(self._last_stamp_ns, DROPPED_EVENT_KIND, detail))
        self._finish_piece()

    def _guarded(self, write: Callable[[], None]) -> bool:
        """Run ``write``; a failure is kept (raised as LogError by the caller's side) and the
        file closed. True if it succeeded."""
        try:
            write()
        # Any failure (OSError, an unencodable value, ...) ends writing; it is handed to the
        # caller's side, which raises it as LogError (python-can Notifier style).
        except Exception as exc:  # noqa: BLE001
            self._error = exc
            self._close_stream_after_failure()
            return False
        return True

    def _run(self) -> None:
        if not self._guarded(self._write_loop):
            self._discard_until_stop()

    def _close_stream_after_failure(self) -> None:
        try:
            self._stream.close()
        except OSError as exc:
            # The first failure is the one worth reporting; this one goes with it.
            if self._error is not None:
                self._error.add_note(f"closing the file failed too: {exc}")

    def _discard_until_stop(self) -> None:
        # Keep draining so that a blocked producer and close() never wait forever.
        while not isinstance(self._queue.get(), _Stop):
            pass
