"""A log of synthetic ticks reads back tick for tick, and Foxglove can read its schemas."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
from mcap.records import Chunk
from mcap.stream_reader import StreamReader

from nfdrive.interfaces import RangeScan
from nfdrive.io.benchmark import RingReferenceLayout
from nfdrive.io.foxglove import ring_values, stamp_of
from nfdrive.io.mcap_log import McapRecorder
from nfdrive.io.mcap_read import read_log
from nfdrive.io.messages import ClockKind, EventRecord, Lifecycle, decode, encode
from nfdrive.io.planar.log import VIEW_RATE_HZ, LogData, PlanarLayout
from nfdrive.io.planar.records import (
    RunHeader,
    TickRecord,
    decode_run_header,
    decode_tick,
    field_message,
    run_header_message,
    scan_message,
    state_message,
)
from nfdrive.io.planar.schemas import CHANNELS, Mode, Topic
from nfdrive.io.planar.synthetic import synthetic_header, synthetic_ticks
from tests.foxglove_helpers import (
    LogChannels,
    assert_every_channel_valid,
    assert_one_time_base,
    log_channels,
)

#: 2026-01-01T00:00:00Z in Unix ns: a real-time run's stamps.
UNIX_2026_NS = 1_767_225_600_000_000_000


def _write(
    path: Path, ticks: list[TickRecord], header: RunHeader | None = None, **kwargs: object
) -> None:
    header = synthetic_header() if header is None else header
    with McapRecorder(path, PlanarLayout(header), block_when_full=True, **kwargs) as recorder:  # type: ignore[arg-type]
        for tick in ticks:
            recorder.record(tick)
        recorder.event(EventRecord(ticks[-1].stamp_ns, "outcome_reached", "goal reached"))


def test_log_reads_back_tick_for_tick(tmp_path: Path) -> None:
    header = synthetic_header()
    ticks = list(synthetic_ticks(header, 400, speed_mps=2.0, collapsed=range(100, 130)))
    path = tmp_path / "run.mcap"
    _write(path, ticks, chunk_size=32 * 1024)

    data = read_log(path, LogData)

    assert not data.recovered
    assert data.ticks == len(ticks)
    np.testing.assert_array_equal(data.tick, [t.tick for t in ticks])
    np.testing.assert_array_equal(data.stamp_ns, [t.stamp_ns for t in ticks])
    np.testing.assert_array_equal(data.x_m, [t.pose.x_m for t in ticks])
    np.testing.assert_array_equal(data.yaw_rad, [t.pose.yaw_rad for t in ticks])
    np.testing.assert_array_equal(data.linear_mps, [t.command.linear_mps for t in ticks])
    np.testing.assert_array_equal(
        data.controller_angular_radps, [t.controller_command.angular_radps for t in ticks]
    )
    np.testing.assert_array_equal(data.selected_index, [t.selected_index for t in ticks])
    expected_selected = [math.nan if t.selected_rad is None else t.selected_rad for t in ticks]
    np.testing.assert_array_equal(data.selected_rad, expected_selected)
    np.testing.assert_array_equal(data.peak_activation, [t.peak_activation for t in ticks])
    np.testing.assert_array_equal(data.distance_to_goal_m, [t.distance_to_goal_m for t in ticks])
    np.testing.assert_array_equal(data.period_ns, [t.period_ns for t in ticks])
    np.testing.assert_array_equal(data.compute_ns, [t.compute_ns for t in ticks])
    assert data.mode == tuple(t.mode for t in ticks)
    assert Mode.COLLAPSED in data.mode
    assert Mode.REACHED in data.mode
    np.testing.assert_array_equal(data.activation, np.stack([t.activation for t in ticks]))
    np.testing.assert_array_equal(data.stimulus, np.stack([t.stimulus for t in ticks]))
    assert data.scans is not None
    np.testing.assert_array_equal(data.scans.ranges_m, np.stack([t.scan.ranges_m for t in ticks]))
    assert np.isinf(data.scans.ranges_m).any()
    np.testing.assert_allclose(
        data.scans.angles_rad, np.stack([t.scan.angles_rad for t in ticks]), atol=1e-12
    )
    expected_min = [np.min(t.scan.ranges_m[np.isfinite(t.scan.ranges_m)]) for t in ticks]
    np.testing.assert_array_equal(data.min_range_m, expected_min)
    assert [e.kind for e in data.events] == ["outcome_reached"]
    np.testing.assert_array_equal(data.header.directions_rad, header.directions_rad)
    np.testing.assert_array_equal(data.header.arena.circles, header.arena.circles)
    assert data.header.clock is header.clock
    assert data.header.config_toml == header.config_toml


def _written_and_read(
    tmp_path: Path, header: RunHeader, count: int
) -> tuple[list[TickRecord], LogChannels, LogData]:
    """``count`` synthetic ticks of ``header`` logged, read back raw and as arrays; every
    channel checked against its schema."""
    ticks = list(synthetic_ticks(header, count))
    path = tmp_path / "run.mcap"
    _write(path, ticks, header)
    log = log_channels(path)
    assert_every_channel_valid(log)
    return ticks, log, read_log(path, LogData)


def test_what_only_foxglove_shows_goes_at_the_view_rate_the_rest_every_tick(
    tmp_path: Path,
) -> None:
    # At the daemon's 500 Hz: the field's values and the scan every tick (replay and analysis
    # read them), the ring, frames and pose at VIEW_RATE_HZ of log time, from the first tick.
    header = synthetic_header(rate_hz=500.0)
    ticks, log, data = _written_and_read(tmp_path, header, 120)
    stamps = [t.stamp_ns for t in ticks]
    for topic in (Topic.SCAN, Topic.STATE, Topic.FIELD):
        assert log.log_times[topic] == stamps, topic
    period_ns = round(1e9 / VIEW_RATE_HZ)
    view = stamps[:: round(header.rate_hz / VIEW_RATE_HZ)]
    assert view[1] - view[0] == period_ns
    for topic in (Topic.RING, Topic.TF, Topic.POSE):
        assert log.log_times[topic] == view, topic
    for ring, stamp in zip(log.messages[Topic.RING], view, strict=True):
        tick = ticks[stamps.index(stamp)]
        activation, stimulus = ring_values(ring)
        np.testing.assert_array_equal(activation, tick.activation)
        np.testing.assert_array_equal(stimulus, tick.stimulus)
    assert data.ticks == len(ticks)
    np.testing.assert_array_equal(data.activation, np.stack([t.activation for t in ticks]))
    np.testing.assert_array_equal(data.stimulus, np.stack([t.stimulus for t in ticks]))


def test_a_loop_no_faster_than_the_view_has_its_values_in_the_ring_every_tick(
    tmp_path: Path,
) -> None:
    header = synthetic_header(rate_hz=VIEW_RATE_HZ)
    ticks, log, data = _written_and_read(tmp_path, header, 40)
    stamps = [t.stamp_ns for t in ticks]
    for topic in (Topic.SCAN, Topic.TF, Topic.POSE, Topic.STATE, Topic.RING):
        assert log.log_times[topic] == stamps, topic
    assert Topic.FIELD not in log.messages
    for ring, tick in zip(log.messages[Topic.RING], ticks, strict=True):
        activation, stimulus = ring_values(ring)
        np.testing.assert_array_equal(activation, tick.activation)
        np.testing.assert_array_equal(stimulus, tick.stimulus)
    assert data.ticks == len(ticks)
    np.testing.assert_array_equal(data.activation, np.stack([t.activation for t in ticks]))
    np.testing.assert_array_equal(data.stimulus, np.stack([t.stimulus for t in ticks]))


@pytest.mark.parametrize(("rate_hz", "compression"), [(500.0, "lz4"), (VIEW_RATE_HZ, "zstd")])
def test_a_loop_faster_than_the_view_is_logged_in_lz4_chunks_a_slower_one_in_zstd(
    tmp_path: Path, rate_hz: float, compression: str
) -> None:
    # lz4 where the writer's CPU a tick matters (the values apart), zstd where the ring every
    # tick makes lz4's files 1.57x bigger (docs/performance.md, parts 5 and 8); exact either way.
    ticks, _, data = _written_and_read(tmp_path, synthetic_header(rate_hz=rate_hz), 300)
    with (tmp_path / "run.mcap").open("rb") as stream:
        chunks = [r for r in StreamReader(stream, emit_chunks=True).records if isinstance(r, Chunk)]
    assert len(chunks) > 1
    assert {chunk.compression for chunk in chunks} == {compression}
    assert data.ticks == len(ticks)
    np.testing.assert_array_equal(data.activation, np.stack([t.activation for t in ticks]))
    np.testing.assert_array_equal(data.stimulus, np.stack([t.stimulus for t in ticks]))


def test_a_log_with_the_fields_values_in_its_rings_still_reads_back(tmp_path: Path) -> None:
    # Logs written before /nfdrive/field: every tick's ring carried the values (float64).
    header = synthetic_header()
    ticks = list(synthetic_ticks(header, 60, collapsed=range(10, 20)))
    path = tmp_path / "old.mcap"
    with McapRecorder(path, RingReferenceLayout(header), block_when_full=True) as recorder:
        for tick in ticks:
            recorder.record(tick)
    assert Topic.FIELD not in log_channels(path).channels

    data = read_log(path, LogData)

    assert data.ticks == len(ticks)
    np.testing.assert_array_equal(data.tick, [t.tick for t in ticks])
    np.testing.assert_array_equal(data.activation, np.stack([t.activation for t in ticks]))
    np.testing.assert_array_equal(data.stimulus, np.stack([t.stimulus for t in ticks]))
    assert data.scans is not None
    np.testing.assert_array_equal(data.scans.ranges_m, np.stack([t.scan.ranges_m for t in ticks]))


def test_every_channel_is_valid_against_its_official_schema(tmp_path: Path) -> None:
    header = synthetic_header(clock=ClockKind.REALTIME, start_stamp_ns=UNIX_2026_NS)
    ticks = list(synthetic_ticks(header, 20))
    path = tmp_path / "run.mcap"
    _write(path, ticks, header)

    log = log_channels(path)

    assert_every_channel_valid(log)
    expected = {spec.topic.value: spec.schema_name for spec in CHANNELS}
    assert {topic: name for topic, (name, _, _) in log.channels.items()} == expected
    assert log.channels[Topic.SCAN][0] == "foxglove.LaserScan"
    assert log.channels[Topic.TF][0] == "foxglove.FrameTransforms"
    assert log.channels[Topic.RING][0] == "foxglove.PointCloud"
    assert log.channels[Topic.LOG][0] == "foxglove.Log"
    scan = log.messages[Topic.SCAN][0]
    assert scan["frame_id"] == "laser"  # in the sensor's frame, placed by /nfdrive/tf
    # A beam without a hit is inf, as protobuf carries it: no null, no made-up range.
    ranges = np.asarray(scan["ranges"])
    np.testing.assert_array_equal(ranges, ticks[0].scan.ranges_m)
    assert np.isinf(ranges).any()
    assert np.isfinite(ranges).any()
    (world_base, base_laser) = log.messages[Topic.TF][-1]["transforms"]
    assert (world_base["parent_frame_id"], world_base["child_frame_id"]) == ("world", "base_link")
    assert (base_laser["parent_frame_id"], base_laser["child_frame_id"]) == ("base_link", "laser")
    # The frames go at the view's rate: the last ones are the pose of the tick at their time.
    (framed,) = [tick for tick in ticks if tick.stamp_ns == log.log_times[Topic.TF][-1]]
    assert world_base["translation"]["x"] == pytest.approx(framed.pose.x_m)
    scene = log.messages[Topic.SCENE][0]
    obstacles = scene["entities"][0]
    assert len(obstacles["cylinders"]) == len(header.arena.circles)
    assert {line["type"] for line in obstacles["lines"]} == {1, 2}  # loops and a list
    goal_entity = scene["entities"][1]
    assert goal_entity["spheres"][0]["size"]["x"] == 2 * header.arena.goal.tolerance_m
    (log_entry,) = log.messages[Topic.LOG]
    assert log_entry["message"] == "outcome_reached: goal reached"
    assert log_entry["level"] == 2  # INFO
    assert log_entry["name"] == header.robot_id


def test_events_show_in_foxglove_log_panel_with_their_levels(tmp_path: Path) -> None:
    header = synthetic_header()
    ticks = list(synthetic_ticks(header, 10))
    path = tmp_path / "run.mcap"
    events = [
        EventRecord(ticks[1].stamp_ns, "goal", "new goal Goal2D(x_m=5.0, y_m=0.0)"),
        EventRecord(ticks[2].stamp_ns, "estop", "emergency stop latched until cmd/reset"),
        EventRecord(ticks[3].stamp_ns, "refused", "cmd/goal: outside the workspace"),
        EventRecord(ticks[4].stamp_ns, "fault", "driver sim: heartbeat lost"),
        EventRecord(ticks[5].stamp_ns, "reset", ""),
    ]
    with McapRecorder(path, PlanarLayout(header), block_when_full=True) as recorder:
        for tick in ticks:
            recorder.record(tick)
            for event in events:
                if event.stamp_ns == tick.stamp_ns:
                    recorder.event(event)

    entries = log_channels(path).messages[Topic.LOG]
    levels = {entry["message"].split(":")[0]: entry["level"] for entry in entries}
    # foxglove.Log.Level: INFO 2, WARNING 3, ERROR 4.
    assert levels == {"goal": 2, "estop": 4, "refused": 3, "fault": 4, "reset": 2}
    assert [stamp_of(entry["timestamp"]) for entry in entries] == [e.stamp_ns for e in events]
    assert [e.kind for e in read_log(path, LogData).events] == [e.kind for e in events]


def test_one_time_base_for_every_message(tmp_path: Path) -> None:
    # A real-time header: every stamp is Unix time; a scan stamped on the monotonic clock (as a
    # driver stamps it) must still come out on the log's clock.
    header = synthetic_header(clock=ClockKind.REALTIME, start_stamp_ns=UNIX_2026_NS)
    ticks = [
        dataclasses.replace(
            tick, scan=dataclasses.replace(tick.scan, stamp_ns=1_110_000_000_000 + tick.tick)
        )
        for tick in synthetic_ticks(header, 30)
    ]
    path = tmp_path / "run.mcap"
    _write(path, ticks, header)

    assert_one_time_base(log_channels(path), header.start_stamp_ns, ticks[-1].stamp_ns)


def test_uneven_beams_keep_their_exact_angles() -> None:
    header = synthetic_header()
    tick = next(synthetic_ticks(header, 1))
    angles = np.array([-1.0, -0.2, 0.0, 0.5, 2.5])
    ranges = np.array([1.0, np.inf, 0.5, np.nan, 1.5])
    tick = dataclasses.replace(tick, scan=RangeScan(tick.stamp_ns, angles, ranges, 2.0))

    back = decode_tick(
        decode(encode(state_message(tick))),
        decode(encode(field_message(tick))),
        decode(encode(scan_message(tick))),
        range_max_m=2.0,
    )

    np.testing.assert_array_equal(back.scan.angles_rad, angles)
    np.testing.assert_array_equal(back.scan.ranges_m, [1.0, np.inf, 0.5, np.inf, 1.5])
    assert back.pose == tick.pose
    assert back.command == tick.command
    assert back.mode is tick.mode
    np.testing.assert_array_equal(back.activation, tick.activation)


def test_run_header_round_trip() -> None:
    header = synthetic_header(seed=None, start_stamp_ns=1_700_000_000_123_456_789)
    back = decode_run_header(decode(encode(run_header_message(header))))
    assert back.seed is None
    assert back.start_stamp_ns == header.start_stamp_ns
    assert back.arena.start == header.arena.start
    assert back.arena.goal == header.arena.goal
    assert len(back.arena.polygons) == 1
    np.testing.assert_array_equal(back.arena.polygons[0], header.arena.polygons[0])
    np.testing.assert_array_equal(back.arena.segments, header.arena.segments)


def test_the_loop_health_reads_back_lifecycle_and_fault_included(tmp_path: Path) -> None:
    # The planar reader used to drop lifecycle and fault: a faulted stretch of a log must say so.
    header = synthetic_header()
    ticks = [
        dataclasses.replace(
            tick, lifecycle=Lifecycle.FAULT, fault="driver sim: drive 2: heartbeat lost"
        )
        if 40 <= tick.tick < 60
        else tick
        for tick in synthetic_ticks(header, 100)
    ]
    path = tmp_path / "faulted.mcap"
    _write(path, ticks)

    data = read_log(path, LogData)

    assert data.lifecycle == tuple(t.lifecycle for t in ticks)
    assert data.fault == tuple(t.fault for t in ticks)
    assert data.fault[50] == "driver sim: drive 2: heartbeat lost"
    assert data.lifecycle[0] is Lifecycle.ACTIVE
    np.testing.assert_array_equal(data.overruns, [t.overruns for t in ticks])
