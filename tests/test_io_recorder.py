"""The recorder never blocks a real-time loop, loses nothing in simulation, and never hides a
failure of its writer thread."""

from __future__ import annotations

import errno
import io
import threading
import time
from pathlib import Path

import pytest

from nfdrive.errors import LogError
from nfdrive.io.benchmark import benchmark_recorder
from nfdrive.io.mcap_log import DROPPED_EVENT_KIND, McapRecorder
from nfdrive.io.mcap_read import read_log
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
