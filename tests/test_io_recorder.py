"""The recorder never blocks a real-time loop, loses nothing in simulation, and never hides a
failure of its writer thread."""

from __future__ import annotations

import errno
import io
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from nfdrive.errors import LogError
from nfdrive.io.benchmark import benchmark_recorder
from nfdrive.io.mcap_log import DROPPED_EVENT_KIND, McapRecorder
from nfdrive.io.mcap_read import read_log
from nfdrive.io.messages import EventRecord
from nfdrive.io.planar.log import LogData, PlanarLayout
from nfdrive.io.planar.synthetic import synthetic_header, synthetic_ticks


class GatedFile(io.FileIO):
    """A file whose writes wait while the gate is closed: a stalled disk."""

    def __init__(self, path: Path) -> None:
        super().__init__(path, "wb")
        self.gate = threading.Event()
        self.gate.set()

    def write(self, data: object) -> int:
        self.gate.wait()
        return super().write(data)  # type: ignore[arg-type]  # FileIO wants a buffer


class FailingFile(io.FileIO):
    """A file that reports a full disk once ``fail`` is set."""

    def __init__(self, path: Path) -> None:
        super().__init__(path, "wb")
        self.fail = False

    def write(self, data: object) -> int:
        if self.fail:
            raise OSError(errno.ENOSPC, "No space left on device")
        return super().write(data)  # type: ignore[arg-type]  # FileIO wants a buffer


def test_full_queue_drops_and_counts_without_blocking(tmp_path: Path) -> None:
    header = synthetic_header()
    ticks = list(synthetic_ticks(header, 200))
    path = tmp_path / "stalled.mcap"
    stream = GatedFile(path)
    recorder = McapRecorder(
        path, PlanarLayout(header), block_when_full=False, queue_size=4, chunk_size=1, stream=stream
    )
    stream.gate.clear()
    slowest_s = 0.0
    for tick in ticks:
        started = time.perf_counter()
        recorder.record(tick)
        slowest_s = max(slowest_s, time.perf_counter() - started)
    dropped = recorder.dropped
    stream.gate.set()
    recorder.close()

    # The writer holds at most one tick while stalled, the queue four: the rest is dropped.
    assert dropped >= len(ticks) - 4 - 1
    assert slowest_s < 0.1  # generous: a blocking put would wait for the gate forever
    log = read_log(path, LogData)
    assert log.ticks == len(ticks) - dropped
    assert [e.kind for e in log.events] == [DROPPED_EVENT_KIND]
    assert str(dropped) in log.events[0].detail


def test_blocking_mode_loses_nothing_with_a_tiny_queue(tmp_path: Path) -> None:
    header = synthetic_header()
    path = tmp_path / "sim.mcap"
    with McapRecorder(path, PlanarLayout(header), block_when_full=True, queue_size=1) as recorder:
        for tick in synthetic_ticks(header, 300):
            recorder.record(tick)
    assert recorder.dropped == 0
    assert read_log(path, LogData).ticks == 300


def test_writer_failure_surfaces_as_log_error_at_close(tmp_path: Path) -> None:
    header = synthetic_header()
    path = tmp_path / "full-disk.mcap"
    stream = FailingFile(path)
    recorder = McapRecorder(
        path, PlanarLayout(header), block_when_full=True, chunk_size=1, stream=stream
    )
    for tick in synthetic_ticks(header, 3):
        recorder.record(tick)
    # The disk fills after the last record (before, the writer thread could fail ahead of the
    # third record, which then raised: test_writer_failure_surfaces_at_the_next_record's
    # case): what is still to write at close (the chunks in flight, the summary, the footer)
    # fails, and close says so.
    stream.fail = True
    with pytest.raises(LogError, match="No space left on device") as raised:
        recorder.close()
    assert isinstance(raised.value.__cause__, OSError)
    recorder.close()  # idempotent: the failure was reported once


def test_writer_failure_surfaces_at_the_next_record(tmp_path: Path) -> None:
    header = synthetic_header()
    path = tmp_path / "full-disk.mcap"
    stream = FailingFile(path)
    recorder = McapRecorder(
        path, PlanarLayout(header), block_when_full=False, chunk_size=1, stream=stream
    )
    stream.fail = True
    ticks = synthetic_ticks(header, 10_000)

    def record_until_it_fails() -> None:
        deadline = time.monotonic() + 10.0
        while time.monotonic() < deadline:
            recorder.record(next(ticks))
            time.sleep(0.001)

    with pytest.raises(LogError, match="full-disk"):
        record_until_it_fails()
    with pytest.raises(LogError):  # the log is dead: every further record says so
        recorder.record(next(ticks))
    recorder.close()  # already reported by record


def test_unwritable_path_fails_at_start(tmp_path: Path) -> None:
    path = tmp_path / "missing-dir" / "run.mcap"
    with pytest.raises(LogError, match="missing-dir"):
        McapRecorder(path, PlanarLayout(synthetic_header()), block_when_full=True)


def test_close_is_idempotent_and_record_after_close_fails(tmp_path: Path) -> None:
    header = synthetic_header()
    recorder = McapRecorder(tmp_path / "run.mcap", PlanarLayout(header), block_when_full=True)
    recorder.close()
    recorder.close()
    with pytest.raises(LogError, match="closed"):
        recorder.record(next(synthetic_ticks(header, 1)))
    log = read_log(tmp_path / "run.mcap", LogData)
    assert log.ticks == 0
    assert log.activation.shape == (0, len(header.directions_rad))


def test_benchmark_reports_writer_cost(tmp_path: Path) -> None:
    result = benchmark_recorder(tmp_path / "bench.mcap", ticks=200)
    assert result.ticks == 200
    assert result.writer_us_per_tick > 0
    assert result.writer_cpu_us_per_tick > 0  # the writer thread's own clock
    assert result.bytes_per_tick > 1000  # 360-element arrays: kilobytes per tick


def _messages(path: Path) -> list[tuple[str, int, int, bytes]]:
    """Every message of a log in file order: topic, log time, sequence, bytes."""
    with path.open("rb") as stream:
        return [
            (channel.topic, message.log_time, message.sequence, message.data)
            for _, channel, message in make_reader(stream).iter_messages(log_time_order=False)
        ]


@pytest.mark.parametrize("rate_hz", [50.0, 500.0])  # every message every tick; the view at 50 Hz
def test_on_the_callers_thread_the_log_is_the_same_message_for_message(
    tmp_path: Path, rate_hz: float
) -> None:
    header = synthetic_header(rate_hz=rate_hz)
    ticks = list(synthetic_ticks(header, 400))
    event = EventRecord(ticks[10].stamp_ns, "note", "in the middle")
    paths = {}
    for on_caller_thread in (False, True):
        path = paths[on_caller_thread] = tmp_path / f"caller-{on_caller_thread}.mcap"
        threads_before = threading.active_count()
        with McapRecorder(
            path,
            PlanarLayout(header),
            block_when_full=True,
            chunk_size=16 * 1024,
            on_caller_thread=on_caller_thread,
        ) as recorder:
            # No writer thread on the caller's: nothing is left queued, all is written already.
            assert (threading.active_count() > threads_before) is not on_caller_thread
            for index, tick in enumerate(ticks):
                recorder.record(tick)
                if index == 10:
                    recorder.event(event)
            if on_caller_thread:
                assert recorder.stats.ticks_written == len(ticks)
    threaded, on_caller = _messages(paths[False]), _messages(paths[True])
    assert len(threaded) > 5 * len(ticks) // 2
    assert on_caller == threaded
    log = read_log(paths[True], LogData)
    assert log.ticks == len(ticks)
    np.testing.assert_array_equal(log.activation, np.stack([t.activation for t in ticks]))
    assert [e.kind for e in log.events] == ["note"]


def test_on_the_callers_thread_a_write_error_is_a_log_error_at_that_record(tmp_path: Path) -> None:
    header = synthetic_header()
    path = tmp_path / "full-disk.mcap"
    stream = FailingFile(path)
    recorder = McapRecorder(
        path,
        PlanarLayout(header),
        block_when_full=True,
        chunk_size=1,
        stream=stream,
        on_caller_thread=True,
    )
    ticks = synthetic_ticks(header, 10)
    recorder.record(next(ticks))
    stream.fail = True
    with pytest.raises(LogError, match="No space left on device") as raised:
        recorder.record(next(ticks))  # chunk_size=1: this record's own write fails
    assert isinstance(raised.value.__cause__, OSError)
    with pytest.raises(LogError):  # the log is dead: every further record says so
        recorder.record(next(ticks))
    recorder.close()  # already reported by record
