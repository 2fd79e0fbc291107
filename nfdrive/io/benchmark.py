"""Measure what recording costs: writer time per tick and throughput with synthetic ticks, the
log as written today against the log it replaced, kept here as the reference: JSON messages
(``nfdrive.Field`` with the activation and stimulus as JSON arrays) through mcap's Python writer.

``nfdrive bench`` (or a developer: ``python3 -m nfdrive.io.benchmark``) calls
``compare_recorders``; nothing here runs at import.
"""

from __future__ import annotations

import os
import statistics
import tempfile
import time
from dataclasses import dataclass
from enum import StrEnum
from pathlib import Path

from mcap.writer import CompressionType, Writer

from nfdrive.io.foxglove import planar_pose, time_of
from nfdrive.io.mcap_log import McapRecorder
from nfdrive.io.messages import WORLD_FRAME, ChannelSpec, Message
from nfdrive.io.planar.log import PlanarLayout
from nfdrive.io.planar.records import (
    TickRecord,
    field_message,
    scan_message,
    state_message,
)
from nfdrive.io.planar.schemas import CHANNELS, Topic
from nfdrive.io.planar.synthetic import synthetic_header, synthetic_ticks

__all__ = [
    "CURRENT_RECORDER",
    "REFERENCE_RECORDER",
    "RecorderBenchmark",
    "benchmark_recorder",
    "benchmark_reference",
    "compare_recorders",
]


class _ReferenceTopic(StrEnum):
    SCAN = "/nfdrive/scan"
    POSE = "/nfdrive/pose"
    STATE = "/nfdrive/state"
    FIELD = "/nfdrive/field"


_ONCE = (Topic.RUN, Topic.SCENE, Topic.EVENT, Topic.LOG)


class JsonReferenceLayout(PlanarLayout):
    """The log before Foxglove's protobuf channels, for comparison only: scan, pose, state and
    field as JSON (``nfdrive.Field`` carrying the activation and stimulus as JSON arrays), what
    the recorder wrote per tick until then. Not readable by ``read_log``."""

    channels = (
        *(spec for spec in CHANNELS if spec.topic in _ONCE),
        *(ChannelSpec(topic, f"reference.{topic.name}", {}) for topic in _ReferenceTopic),
    )

    def tick_messages(self, record: TickRecord) -> list[tuple[str, Message | bytes]]:
        """Scan, pose, state and field, all JSON."""
        return [
            (_ReferenceTopic.SCAN, scan_message(record)),
            (_ReferenceTopic.POSE, _reference_pose(record)),
            (_ReferenceTopic.STATE, state_message(record)),
            (_ReferenceTopic.FIELD, field_message(record)),
        ]


def _reference_pose(record: TickRecord) -> Message:
    pose = record.pose
    return {
        "timestamp": time_of(record.stamp_ns),
        "frame_id": WORLD_FRAME,
        "pose": planar_pose(pose.x_m, pose.y_m, pose.yaw_rad),
    }


@dataclass(frozen=True, slots=True)
class RecorderBenchmark:
    """Results: writer-thread time per tick, caller time per ``record``, ticks/s end to end."""

    ticks: int
    writer_us_per_tick: float
    caller_us_per_record: float
    ticks_per_s: float
    bytes_per_tick: float


def benchmark_reference(
    path: str | os.PathLike[str],
    *,
    ticks: int = 5000,
    neurons: int = 360,
    beams: int = 360,
    compression: CompressionType = CompressionType.ZSTD,
) -> RecorderBenchmark:
    """The writer's work per tick as it was: JSON (:class:`JsonReferenceLayout`) through mcap's
    Python writer (on this thread: the writer thread's time is the same work)."""
    header = synthetic_header(neurons=neurons)
    records = list(synthetic_ticks(header, ticks, beams=beams))
    layout = JsonReferenceLayout(header)
    with open(path, "wb") as stream:
        writer = Writer(stream, compression=compression, chunk_size=McapRecorder.DEFAULT_CHUNK_SIZE)
        writer.start(profile="", library="nfdrive reference")
        ids: dict[str, int] = {}
        for spec in layout.channels:
            schema = writer.register_schema(
                spec.schema_name, spec.schema_encoding, spec.schema_bytes()
            )
            ids[spec.topic.value] = writer.register_channel(
                spec.topic.value, spec.message_encoding, schema
            )

        def add(topic: str, stamp_ns: int, data: bytes, sequence: int) -> None:
            writer.add_message(ids[topic], stamp_ns, data, stamp_ns, sequence)

        layout.write_start(add)
        started = time.perf_counter_ns()
        for record in records:
            layout.write_tick(add, record)
        writer.finish()  # type: ignore[no-untyped-call]  # mcap leaves it unannotated
        finished = time.perf_counter_ns()
    busy_us = (finished - started) / 1000.0
    return RecorderBenchmark(
        ticks=ticks,
        writer_us_per_tick=busy_us / ticks,
        caller_us_per_record=0.0,
        ticks_per_s=ticks / (busy_us / 1e6),
        bytes_per_tick=os.path.getsize(path) / ticks,
    )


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
    layout = PlanarLayout(header)
    started = time.perf_counter_ns()
    with McapRecorder(path, layout, block_when_full=True, compression=compression) as recorder:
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


#: The log as it was, and as the recorder writes it now (labels of :data:`CASES`).
REFERENCE_RECORDER = "before: JSON, mcap's Python writer, zstd"
CURRENT_RECORDER = "now: Foxglove protobuf, foxglove-sdk writer, zstd"
#: The cases of :func:`compare_recorders`: label -> (reference layout?, compression).
CASES: dict[str, tuple[bool, CompressionType]] = {
    REFERENCE_RECORDER: (True, CompressionType.ZSTD),
    CURRENT_RECORDER: (False, CompressionType.ZSTD),
    "Foxglove protobuf, lz4": (False, CompressionType.LZ4),
    "Foxglove protobuf, no compression": (False, CompressionType.NONE),
}


def compare_recorders(*, ticks: int = 2000, rounds: int = 3) -> dict[str, RecorderBenchmark]:
    """Every case of :data:`CASES`, interleaved ``rounds`` times in this process (a shared
    machine's load hits them alike); per case the round with the median writer time."""
    runs: dict[str, list[RecorderBenchmark]] = {label: [] for label in CASES}
    with tempfile.TemporaryDirectory() as tmp:
        for _ in range(rounds):
            for label, (reference, compression) in CASES.items():
                path = Path(tmp) / "bench.mcap"
                bench = benchmark_reference if reference else benchmark_recorder
                runs[label].append(bench(path, ticks=ticks, compression=compression))
    out: dict[str, RecorderBenchmark] = {}
    for label, results in runs.items():
        median = statistics.median_low(r.writer_us_per_tick for r in results)
        out[label] = next(r for r in results if r.writer_us_per_tick == median)
    return out


def main() -> None:
    """Print :func:`compare_recorders` as a table, with each case's ratio to the reference."""
    results = compare_recorders()
    base = next(iter(results.values())).writer_us_per_tick
    print(f"{'case':50} {'writer us/tick':>14} {'x before':>9} {'record() us':>11} {'B/tick':>8}")
    for label, r in results.items():
        print(
            f"{label:50} {r.writer_us_per_tick:14.1f} {base / r.writer_us_per_tick:9.2f} "
            f"{r.caller_us_per_record:11.2f} {r.bytes_per_tick:8.0f}"
        )


if __name__ == "__main__":
    main()
