"""Measure what recording costs: writer time per tick and throughput with synthetic ticks.

``nfdrive bench`` (or a developer) calls ``benchmark_recorder``; nothing here runs at import.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass

from mcap.writer import CompressionType

from nfdrive.io.mcap_log import McapRecorder
from nfdrive.io.planar.log import PlanarLayout
from nfdrive.io.planar.synthetic import synthetic_header, synthetic_ticks

__all__ = ["RecorderBenchmark", "benchmark_recorder"]


@dataclass(frozen=True, slots=True)
class RecorderBenchmark:
    """Results: writer-thread time per tick, caller time per ``record``, ticks/s end to end."""

    ticks: int
    writer_us_per_tick: float
    caller_us_per_record: float
    ticks_per_s: float
    bytes_per_tick: float


def benchmark_recorder(
    path: str | os.PathLike[str],
    *,
    ticks: int = 5000,
    neurons: int = 360,
    beams: int = 360,
    compression: CompressionType = CompressionType.ZSTD,
) -> RecorderBenchmark:
    """Record ``ticks`` synthetic ticks (made beforehand) as fast as the writer takes them."""
    header = synthetic_header(neurons=neurons)
    records = list(synthetic_ticks(header, ticks, beams=beams))
    started = time.perf_counter_ns()
    with McapRecorder(
        path, PlanarLayout(header), block_when_full=True, compression=compression
    ) as recorder:
        for record in records:
            recorder.record(record)
        queued = time.perf_counter_ns()
    finished = time.perf_counter_ns()
    stats = recorder.stats
    return RecorderBenchmark(
        ticks=ticks,
        writer_us_per_tick=stats.writer_us_per_tick,
        caller_us_per_record=(queued - started) / 1000.0 / ticks,
        ticks_per_s=ticks / ((finished - started) / 1e9),
        bytes_per_tick=os.path.getsize(path) / ticks,
    )
