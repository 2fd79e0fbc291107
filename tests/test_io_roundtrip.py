"""A log of synthetic ticks reads back tick for tick, and Foxglove can read its schemas."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Any

import numpy as np
import orjson
from mcap.reader import make_reader

from nfdrive.interfaces import RangeScan
from nfdrive.io.mcap_log import McapRecorder
from nfdrive.io.mcap_read import read_log
from nfdrive.io.messages import (
    MESSAGE_ENCODING,
    SCHEMA_ENCODING,
    EventRecord,
    Lifecycle,
    decode,
    encode,
)
from nfdrive.io.planar.log import LogData, PlanarLayout
from nfdrive.io.planar.records import (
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


def _write(path: Path, ticks: list[TickRecord], **kwargs: object) -> None:
    header = synthetic_header()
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


def test_file_has_foxglove_schemas_and_json_channels(tmp_path: Path) -> None:
    header = synthetic_header()
    path = tmp_path / "run.mcap"
    _write(path, list(synthetic_ticks(header, 20)))

    with path.open("rb") as stream:
        reader = make_reader(stream)
        summary = reader.get_summary()
        assert summary is not None
        schemas = {s.id: s for s in summary.schemas.values()}
        by_topic = {
            c.topic: (schemas[c.schema_id], c.message_encoding) for c in summary.channels.values()
        }
        messages: dict[str, dict[str, Any]] = {}
        for _, channel, message in reader.iter_messages():
            messages.setdefault(channel.topic, orjson.loads(message.data))

    expected = {spec.topic.value: spec.schema_name for spec in CHANNELS}
    assert {topic: s.name for topic, (s, _) in by_topic.items()} == expected
    assert by_topic[Topic.SCAN][0].name == "foxglove.LaserScan"
    assert by_topic[Topic.POSE][0].name == "foxglove.PoseInFrame"
    assert by_topic[Topic.SCENE][0].name == "foxglove.SceneUpdate"
    for schema, encoding in by_topic.values():
        assert schema.encoding == SCHEMA_ENCODING
        assert encoding == MESSAGE_ENCODING
        assert orjson.loads(schema.data)["title"] == schema.name
    scan = messages[Topic.SCAN]
    assert set(scan) == {
        "timestamp",
        "frame_id",
        "pose",
        "start_angle",
        "end_angle",
        "ranges",
        "intensities",
    }
    assert set(scan["timestamp"]) == {"sec", "nsec"}
    assert scan["frame_id"] == "world"
    assert None in scan["ranges"]  # inf: no hit
    pose = messages[Topic.POSE]
    assert set(pose) == {"timestamp", "frame_id", "pose"}
    assert set(pose["pose"]["orientation"]) == {"x", "y", "z", "w"}
    scene = messages[Topic.SCENE]
    obstacles = scene["entities"][0]
    assert len(obstacles["cylinders"]) == len(header.arena.circles)
    assert {line["type"] for line in obstacles["lines"]} == {1, 2}  # loops and a list
    goal_entity = scene["entities"][1]
    assert goal_entity["spheres"][0]["size"]["x"] == 2 * header.arena.goal.tolerance_m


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
