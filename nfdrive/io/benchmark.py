"""Measure what recording costs: writer time per tick and throughput with synthetic ticks (360
neurons and beams at the daemon's 500 Hz), the log as written today against the logs it
replaced, kept here as references: JSON messages (``nfdrive.Field`` with the activation and
stimulus as JSON arrays) through mcap's Python writer; the Foxglove log with its messages built
as foxglove-sdk objects and encoded by the SDK (before :mod:`nfdrive.io.foxglove_wire`), in 1 MB
chunks; and the log before ``/nfdrive/field`` (:class:`RingReferenceLayout`: the ring carrying
the field's values, frames and pose, every tick).

``nfdrive bench`` (or a developer: ``python3 -m nfdrive.io.benchmark``) calls
``compare_recorders``; nothing here runs at import.
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import math
import os
import statistics
import tempfile
import time
from dataclasses import dataclass
from enum import StrEnum
from pathlib import Path
from typing import Any

import foxglove.messages as _sdk
import numpy as np
from mcap.writer import CompressionType, Writer

from nfdrive.interfaces import FloatArray, RangeScan
from nfdrive.io.foxglove import ORIGIN_POSE, RING_DTYPE, planar_pose, time_of
from nfdrive.io.foxglove_wire import _varint
from nfdrive.io.mcap_log import McapRecorder
from nfdrive.io.mcap_read import read_log
from nfdrive.io.messages import BASE_FRAME, LASER_FRAME, WORLD_FRAME, ChannelSpec, Message
from nfdrive.io.planar.log import RING_HEIGHT_M, LogData, PlanarLayout
from nfdrive.io.planar.records import (
    RunHeader,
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
    "RING_RECORDER",
    "SDK_RECORDER",
    "ZSTD_RECORDER",
    "BytePlanesLayout",
    "RecorderBenchmark",
    "RingReferenceLayout",
    "benchmark_recorder",
    "byte_planes_field_values",
    "compare_recorders",
    "ticks_from_log",
]


class _ReferenceTopic(StrEnum):
    SCAN = "/nfdrive/scan"
    POSE = "/nfdrive/pose"
    STATE = "/nfdrive/state"
    FIELD = "/nfdrive/field"


_MB = 1024 * 1024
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


class RingReferenceLayout(PlanarLayout):
    """The log before ``/nfdrive/field`` (parts 3 and 4 of docs/performance.md): frames, pose
    and the field's ring carrying its values every tick, whatever the loop's rate (what
    :class:`PlanarLayout` still writes for a loop no faster than the view)."""

    channels = tuple(spec for spec in CHANNELS if spec.topic is not Topic.FIELD)

    def __init__(self, header: RunHeader) -> None:
        super().__init__(header)
        self.values_apart = False


def byte_planes_field_values(activation: FloatArray, stimulus: FloatArray) -> bytes:
    """``nfdrive.FieldValues`` as it was tried and dropped (docs/performance.md, part 8): each
    array's float64 values as their 8 byte planes (plane k: byte k of every value, the shuffle of
    HDF5's and Blosc's filters) in bytes fields 3 and 4, for the benchmark only (the schema has
    no such fields; nothing reads them)."""
    out = []
    for key, values in ((b"\x1a", activation), (b"\x22", stimulus)):
        planes = np.ascontiguousarray(values, "<f8").view(np.uint8).reshape(-1, 8).T.tobytes()
        out += [key, _varint(len(planes)), planes]
    return b"".join(out)


class BytePlanesLayout(PlanarLayout):
    """:class:`PlanarLayout` with the field's values as byte planes
    (:func:`byte_planes_field_values`): what the shuffle costs the writer and saves of the
    bytes. Not readable by ``read_log``."""

    encode_values = staticmethod(byte_planes_field_values)


class SdkReferenceLayout(RingReferenceLayout):
    """:class:`RingReferenceLayout` with each tick's Foxglove messages built as foxglove-sdk
    objects, as the recorder did before :mod:`nfdrive.io.foxglove_wire` (the same bytes,
    slower)."""

    def tick_messages(self, record: TickRecord) -> list[tuple[str, Any]]:
        """Scan, frames, pose and ring as SDK objects; the state as today."""
        stamp, pose = _sdk_time(record.stamp_ns), record.pose
        half = 0.5 * pose.yaw_rad
        turn = _sdk.Quaternion(x=0.0, y=0.0, z=math.sin(half), w=math.cos(half))
        angles = record.scan.angles_rad
        centre = planar_pose(pose.x_m, pose.y_m, 0.0, RING_HEIGHT_M)
        self._ring["activation"] = record.activation
        self._ring["stimulus"] = record.stimulus
        return [
            (
                Topic.SCAN,
                _sdk.LaserScan(
                    timestamp=stamp,
                    frame_id=LASER_FRAME,
                    pose=_sdk_pose(ORIGIN_POSE),
                    start_angle=float(angles[0]),
                    end_angle=float(angles[-1]),
                    ranges=record.scan.ranges_m.tolist(),
                ),
            ),
            (
                Topic.TF,
                _sdk.FrameTransforms(
                    transforms=[
                        _sdk_frame(stamp, WORLD_FRAME, BASE_FRAME, (pose.x_m, pose.y_m), turn),
                        _sdk_frame(stamp, BASE_FRAME, LASER_FRAME, (0.0, 0.0), _UNTURNED),
                    ]
                ),
            ),
            (
                Topic.POSE,
                _sdk.PoseInFrame(
                    timestamp=stamp,
                    frame_id=WORLD_FRAME,
                    pose=_sdk_pose(planar_pose(pose.x_m, pose.y_m, pose.yaw_rad)),
                ),
            ),
            (Topic.STATE, state_message(record, beams_even=self.beams_even(record))),
            (
                Topic.RING,
                _sdk.PointCloud(
                    timestamp=stamp,
                    frame_id=WORLD_FRAME,
                    pose=_sdk_pose(centre),
                    point_stride=RING_DTYPE.itemsize,
                    fields=_SDK_RING_FIELDS,
                    data=self._ring.tobytes(),
                ),
            ),
        ]


def _sdk_time(stamp_ns: int) -> Any:
    return _sdk.Timestamp(*divmod(max(stamp_ns, 0), 1_000_000_000))


def _sdk_pose(pose: Message) -> Any:
    return _sdk.Pose(
        position=_sdk.Vector3(**pose["position"]),
        orientation=_sdk.Quaternion(**pose["orientation"]),
    )


def _sdk_frame(stamp: Any, parent: str, child: str, xy: tuple[float, float], turn: Any) -> Any:
    return _sdk.FrameTransform(
        timestamp=stamp,
        parent_frame_id=parent,
        child_frame_id=child,
        translation=_sdk.Vector3(x=xy[0], y=xy[1], z=0.0),
        rotation=turn,
    )


def _sdk_ring_fields() -> list[Any]:
    fields = RING_DTYPE.fields
    assert fields is not None
    kinds = {4: _sdk.PackedElementFieldNumericType.Float32}
    return [
        _sdk.PackedElementField(
            name=name,
            offset=fields[name][1],
            type=kinds.get(fields[name][0].itemsize, _sdk.PackedElementFieldNumericType.Float64),
        )
        for name in RING_DTYPE.names or ()
    ]


_SDK_RING_FIELDS = _sdk_ring_fields()
_UNTURNED = _sdk.Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)


def _reference_pose(record: TickRecord) -> Message:
    pose = record.pose
    return {
        "timestamp": time_of(record.stamp_ns),
        "frame_id": WORLD_FRAME,
        "pose": planar_pose(pose.x_m, pose.y_m, pose.yaw_rad),
    }


@dataclass(frozen=True, slots=True)
class RecorderBenchmark:
    """Results: writer-thread time per tick (wall and CPU), caller time per ``record``, ticks/s
    end to end."""

    ticks: int
    writer_us_per_tick: float
    writer_cpu_us_per_tick: float
    caller_us_per_record: float
    ticks_per_s: float
    bytes_per_tick: float


def _write_reference(
    path: str | os.PathLike[str],
    layout: JsonReferenceLayout,
    records: list[TickRecord],
    compression: CompressionType,
    chunk_size: int,
) -> tuple[int, int]:
    """Write the log as it was: JSON (:class:`JsonReferenceLayout`) through mcap's Python writer
    (on this thread: the writer thread's time is the same work). Returns the wall and the CPU
    time the ticks took, ns."""
    with open(path, "wb") as stream:
        writer = Writer(stream, compression=compression, chunk_size=chunk_size)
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
        started, started_cpu = time.perf_counter_ns(), time.thread_time_ns()
        for record in records:
            layout.write_tick(add, record)
        writer.finish()  # type: ignore[no-untyped-call]  # mcap leaves it unannotated
        return time.perf_counter_ns() - started, time.thread_time_ns() - started_cpu


def ticks_from_log(header: RunHeader, records: list[TickRecord], path: str) -> list[TickRecord]:
    """``records`` (synthetic ticks of ``header``) with the field's values and the scans of a
    mobile base's log (a real run's: its values and ranges compress as a robot's do, where the
    synthetic stimulus is uniform noise and the scan the same every tick), from its middle tick
    on (past a run's start, when the robot speeds up), cycling through the log's second half.
    ValueError if its sizes are not the header's."""
    activation, stimulus, ranges, angles = _log_values(path)
    if activation.shape[1] != len(header.directions_rad):
        raise ValueError(f"{path!r}: {activation.shape[1]} neurons, not the benchmark's")
    out = []
    for i, record in enumerate(records):
        half = len(activation) // 2
        j = half + i % (len(activation) - half)
        scan = RangeScan(record.stamp_ns, angles[j], ranges[j], header.range_max_m)
        out.append(
            dataclasses.replace(record, activation=activation[j], stimulus=stimulus[j], scan=scan)
        )
    return out


@functools.cache
def _log_values(path: str) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """A log's activation, stimulus, ranges and beam angles, (T, N) each, read once."""
    log = read_log(path, LogData)
    if log.scans is None or log.ticks == 0:
        raise ValueError(f"{path!r}: no ticks with scans")
    return log.activation, log.stimulus, log.scans.ranges_m, log.scans.angles_rad


def benchmark_recorder(
    path: str | os.PathLike[str],
    *,
    ticks: int = 5000,
    neurons: int = 360,
    beams: int = 360,
    compression: CompressionType | None = None,
    layout_type: type[PlanarLayout] | None = PlanarLayout,
    chunk_size: int = McapRecorder.DEFAULT_CHUNK_SIZE,
    rate_hz: float = 500.0,
    values_from: str | None = None,
) -> RecorderBenchmark:
    """Record ``ticks`` synthetic ticks (made beforehand, ``rate_hz`` apart in log time: the
    daemon's 500 Hz by default; with ``values_from``, a log's values and scans in them:
    :func:`ticks_from_log`) as fast as the writer takes them; ``compression`` None: the
    layout's; ``layout_type`` None: the log as it was (JSON through mcap's Python writer, no
    queue, so no caller time)."""
    header = synthetic_header(neurons=neurons, rate_hz=rate_hz)
    records = list(synthetic_ticks(header, ticks, beams=beams))
    if values_from is not None:
        records = ticks_from_log(header, records, values_from)
    if layout_type is None:
        layout = JsonReferenceLayout(header)
        zstd = CompressionType.ZSTD if compression is None else compression
        busy_ns, cpu_ns = _write_reference(path, layout, records, zstd, chunk_size)
        writer_us, writer_cpu_us = busy_ns / 1000.0 / ticks, cpu_ns / 1000.0 / ticks
        caller_ns, total_ns = 0, busy_ns
    else:
        started = time.perf_counter_ns()
        with McapRecorder(
            path,
            layout_type(header),
            block_when_full=True,
            compression=compression,
            chunk_size=chunk_size,
        ) as recorder:
            for record in records:
                recorder.record(record)
            caller_ns = time.perf_counter_ns() - started
        total_ns = time.perf_counter_ns() - started
        writer_us = recorder.stats.writer_us_per_tick
        writer_cpu_us = recorder.stats.writer_cpu_us_per_tick
    return RecorderBenchmark(
        ticks=ticks,
        writer_us_per_tick=writer_us,
        writer_cpu_us_per_tick=writer_cpu_us,
        caller_us_per_record=caller_ns / 1000.0 / ticks,
        ticks_per_s=ticks / (total_ns / 1e9),
        bytes_per_tick=os.path.getsize(path) / ticks,
    )


#: The logs as they were, and as the recorder writes it now (labels of :data:`CASES`).
REFERENCE_RECORDER = "before: JSON, mcap's Python writer, zstd"
SDK_RECORDER = "before: Foxglove protobuf as SDK objects, zstd, 1 MB chunks"
RING_RECORDER = "before: the field's values in the ring, every message every tick, zstd"
ZSTD_RECORDER = "before: /nfdrive/field every tick, the view at 50 Hz, zstd (part 7)"
CURRENT_RECORDER = "now: the same in lz4 chunks (a loop faster than the view)"
#: The cases of :func:`compare_recorders`: label -> (layout, compression, chunk size); a layout
#: None is the JSON reference through mcap's Python writer, a compression None the layout's.
CASES: dict[str, tuple[type[PlanarLayout] | None, CompressionType | None, int]] = {
    REFERENCE_RECORDER: (None, CompressionType.ZSTD, _MB),
    SDK_RECORDER: (SdkReferenceLayout, CompressionType.ZSTD, _MB),
    RING_RECORDER: (RingReferenceLayout, CompressionType.ZSTD, McapRecorder.DEFAULT_CHUNK_SIZE),
    ZSTD_RECORDER: (PlanarLayout, CompressionType.ZSTD, McapRecorder.DEFAULT_CHUNK_SIZE),
    CURRENT_RECORDER: (PlanarLayout, None, McapRecorder.DEFAULT_CHUNK_SIZE),
    "now, 1 MB chunks": (PlanarLayout, None, _MB),
    "now, no compression": (PlanarLayout, CompressionType.NONE, McapRecorder.DEFAULT_CHUNK_SIZE),
    "tried: the values as byte planes, zstd": (
        BytePlanesLayout,
        CompressionType.ZSTD,
        McapRecorder.DEFAULT_CHUNK_SIZE,
    ),
    "tried: the values as byte planes, lz4": (
        BytePlanesLayout,
        CompressionType.LZ4,
        McapRecorder.DEFAULT_CHUNK_SIZE,
    ),
}


def compare_recorders(
    *, ticks: int = 2000, rounds: int = 3, values_from: str | None = None
) -> dict[str, RecorderBenchmark]:
    """Every case of :data:`CASES`, interleaved ``rounds`` times in this process (a shared
    machine's load hits them alike); per case the round with the median writer CPU time;
    ``values_from``: a log whose values and scans the ticks carry (:func:`ticks_from_log`)."""
    runs: dict[str, list[RecorderBenchmark]] = {label: [] for label in CASES}
    with tempfile.TemporaryDirectory() as tmp:
        for round_index in range(rounds):
            labels = list(CASES)
            shift = round_index % len(labels)  # a different case first in each round
            for label in labels[shift:] + labels[:shift]:
                layout, compression, chunk_size = CASES[label]
                path = Path(tmp) / "bench.mcap"
                result = benchmark_recorder(
                    path,
                    ticks=ticks,
                    compression=compression,
                    layout_type=layout,
                    chunk_size=chunk_size,
                    values_from=values_from,
                )
                runs[label].append(result)
    out: dict[str, RecorderBenchmark] = {}
    for label, results in runs.items():
        median = statistics.median_low(r.writer_cpu_us_per_tick for r in results)
        out[label] = next(r for r in results if r.writer_cpu_us_per_tick == median)
    return out


def main(argv: list[str] | None = None) -> None:
    """Print :func:`compare_recorders` as a table, with each case's ratio to the reference
    (``--rounds N``: more rounds for a steadier median on a busy machine)."""
    parser = argparse.ArgumentParser(prog="python3 -m nfdrive.io.benchmark")
    parser.add_argument("--rounds", type=int, default=3, help="interleaved rounds (3)")
    parser.add_argument("--ticks", type=int, default=2000, help="ticks per case and round")
    parser.add_argument(
        "--values-from",
        metavar="LOG",
        help="a mobile base's log (360 neurons) whose field values and scans the ticks carry",
    )
    args = parser.parse_args(argv)
    results = compare_recorders(ticks=args.ticks, rounds=args.rounds, values_from=args.values_from)
    base = results[REFERENCE_RECORDER].writer_cpu_us_per_tick
    ring = results[RING_RECORDER].writer_cpu_us_per_tick
    zstd = results[ZSTD_RECORDER]
    print(
        f"{'case':72} {'writer CPU us/tick':>18} {'x JSON':>7} {'/ ring':>7} {'/ zstd':>7} "
        f"{'wall us/tick':>12} {'record() us':>11} {'B/tick':>8} {'/ zstd':>7}"
    )
    for label, r in results.items():
        cpu = r.writer_cpu_us_per_tick
        print(
            f"{label:72} {cpu:18.1f} {base / cpu:7.2f} {cpu / ring:7.2f} "
            f"{cpu / zstd.writer_cpu_us_per_tick:7.2f} {r.writer_us_per_tick:12.1f} "
            f"{r.caller_us_per_record:11.2f} {r.bytes_per_tick:8.0f} "
            f"{r.bytes_per_tick / zstd.bytes_per_tick:7.2f}"
        )


if __name__ == "__main__":
    main()
