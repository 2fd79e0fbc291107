"""Arm logs: synthetic arm ticks read back tick for tick, Foxglove reads the 3D topics, a log
cut off by a killed writer is read and recovered."""

from __future__ import annotations

import dataclasses
import math
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from nfdrive.control.arm import ArmMode
from nfdrive.errors import LogError
from nfdrive.io.arm.log import ArmLayout, ArmLogData
from nfdrive.io.arm.records import ArmRunHeader, ArmTickRecord, flange_message, links_scene
from nfdrive.io.arm.schemas import ARM_CHANNELS, ArmLogMode, ArmTopic
from nfdrive.io.arm.synthetic import (
    BLOCKED_REASON,
    SYNTHETIC_END_RAD,
    synthetic_arm_header,
    synthetic_arm_ticks,
)
from nfdrive.io.foxglove import (
    LINE_STRIP,
    capsule,
    entity,
    line,
    orientation,
    pose,
    quaternion_from_rotation,
    ring_values,
    rotation_from_quaternion,
    time_of,
)
from nfdrive.io.foxglove_schemas import encode
from nfdrive.io.layouts import VIEW_RATE_HZ
from nfdrive.io.mcap_log import McapRecorder
from nfdrive.io.mcap_read import read_log, recover_log
from nfdrive.io.messages import MESSAGE_ENCODING, SCHEMA_ENCODING, EventRecord
from nfdrive.io.planar.log import LogData, PlanarLayout
from nfdrive.io.planar.synthetic import synthetic_header, synthetic_ticks
from nfdrive.kinematics.arm import forward_kinematics
from tests.foxglove_helpers import assert_every_channel_valid, log_channels

TICKS = 150
#: The arm's colours on /nfdrive/arm/links (nfdrive/io/arm/records.py).
ARM_COLOR = {"r": 1.0, "g": 0.55, "b": 0.1, "a": 1.0}
CAPSULE_COLOR = {"r": 1.0, "g": 0.55, "b": 0.1, "a": 0.35}


def _write(path: Path, header: ArmRunHeader, ticks: list[ArmTickRecord], **kwargs: Any) -> None:
    with McapRecorder(path, ArmLayout(header), block_when_full=True, **kwargs) as recorder:
        for tick in ticks:
            recorder.record(tick)
        recorder.event(EventRecord(ticks[-1].stamp_ns, "outcome_reached", "goal reached"))


def _assert_same_tick(read: ArmTickRecord, written: ArmTickRecord) -> None:
    for name in [f.name for f in dataclasses.fields(ArmTickRecord)]:
        got, want = getattr(read, name), getattr(written, name)
        if isinstance(want, np.ndarray):
            # The rotation goes through a quaternion; everything else is exact.
            atol = 1e-14 if name == "flange_rotation" else 0.0
            np.testing.assert_allclose(got, want, rtol=0.0, atol=atol, err_msg=name)
        elif isinstance(want, float) and math.isnan(want):
            assert math.isnan(got), name
        else:
            assert got == want, name


@pytest.fixture(scope="module")
def header() -> ArmRunHeader:
    return synthetic_arm_header()


@pytest.fixture(scope="module")
def ticks(header: ArmRunHeader) -> list[ArmTickRecord]:
    return list(synthetic_arm_ticks(header, TICKS, blocked=range(40, 50)))


def test_arm_log_reads_back_tick_for_tick(
    tmp_path: Path, header: ArmRunHeader, ticks: list[ArmTickRecord]
) -> None:
    path = tmp_path / "arm.mcap"
    _write(path, header, ticks)

    data = read_log(path, ArmLogData)

    assert not data.recovered
    assert data.ticks == TICKS
    for index, written in enumerate(ticks):
        _assert_same_tick(data.record(index), written)
    assert data.points_m.shape == (TICKS, 5, 3)
    assert data.activation.shape == (TICKS, len(header.codebook))
    assert data.mode[45] is ArmLogMode.BLOCKED
    assert data.reason[45] == BLOCKED_REASON
    assert np.isnan(data.direction[45]).all()
    np.testing.assert_array_equal(
        data.flange_m[-1], forward_kinematics(header.model, SYNTHETIC_END_RAD).position_m
    )
    assert [(e.kind, e.detail) for e in data.events] == [("outcome_reached", "goal reached")]
    read = data.header
    assert read.model == header.model
    assert read.goal_m == header.goal_m
    assert read.goal_tolerance_m == header.goal_tolerance_m
    assert (read.robot_id, read.clock, read.rate_hz) == (
        header.robot_id,
        header.clock,
        header.rate_hz,
    )
    np.testing.assert_array_equal(read.codebook, header.codebook)
    for name in ("spheres", "capsules", "box_centres", "box_half_extents", "box_rotations"):
        np.testing.assert_array_equal(
            getattr(read.obstacles, name), getattr(header.obstacles, name), err_msg=name
        )


def test_read_any_log_tells_arm_and_planar_logs_apart(
    tmp_path: Path, header: ArmRunHeader, ticks: list[ArmTickRecord]
) -> None:
    arm_path, planar_path = tmp_path / "arm.mcap", tmp_path / "planar.mcap"
    _write(arm_path, header, ticks[:10])
    planar_header = synthetic_header()
    with McapRecorder(planar_path, PlanarLayout(planar_header), block_when_full=True) as recorder:
        for tick in synthetic_ticks(planar_header, 10):
            recorder.record(tick)

    assert isinstance(read_log(arm_path), ArmLogData)
    assert isinstance(read_log(planar_path), LogData)
    with pytest.raises(LogError, match="no readable nfdrive arm run header"):
        read_log(planar_path, ArmLogData)
    with pytest.raises(LogError, match="no readable nfdrive run header"):
        read_log(arm_path, LogData)


def test_a_record_of_the_other_kind_is_refused(
    tmp_path: Path, header: ArmRunHeader, ticks: list[ArmTickRecord]
) -> None:
    planar_header = synthetic_header()
    planar_tick = next(synthetic_ticks(planar_header, 1))
    with McapRecorder(tmp_path / "arm.mcap", ArmLayout(header), block_when_full=True) as recorder:
        with pytest.raises(TypeError, match="records ArmTickRecord, not TickRecord"):
            recorder.record(planar_tick)
        recorder.record(ticks[0])
    planar = McapRecorder(
        tmp_path / "planar.mcap", PlanarLayout(planar_header), block_when_full=True
    )
    with planar, pytest.raises(TypeError, match="records TickRecord, not ArmTickRecord"):
        planar.record(ticks[0])
    assert read_log(tmp_path / "arm.mcap", ArmLogData).ticks == 1


def test_controller_modes_are_accepted_and_unknown_modes_refused(
    ticks: list[ArmTickRecord],
) -> None:
    fields = {
        name: getattr(ticks[0], name)
        for name in [f.name for f in dataclasses.fields(ArmTickRecord)]
    }
    converted = ArmTickRecord(**{**fields, "mode": ArmMode.NO_SOLUTION})
    assert converted.mode is ArmLogMode.NO_SOLUTION
    assert ArmTickRecord(**{**fields, "mode": "estop"}).mode is ArmLogMode.ESTOP
    with pytest.raises(ValueError, match="mode: expected one of"):
        ArmTickRecord(**{**fields, "mode": "flying"})
    assert {mode.value for mode in ArmMode} <= {mode.value for mode in ArmLogMode}


def test_foxglove_schema_names_and_official_schemas(
    tmp_path: Path, header: ArmRunHeader, ticks: list[ArmTickRecord]
) -> None:
    path = tmp_path / "arm.mcap"
    _write(path, header, ticks[:20])

    log = log_channels(path)
    channels, messages = log.channels, log.messages

    own = (SCHEMA_ENCODING, MESSAGE_ENCODING)
    pb = ("protobuf", "protobuf")
    assert channels == {
        "/nfdrive/arm/run": ("nfdrive.ArmRunHeader", *own),
        "/nfdrive/arm/scene": ("foxglove.SceneUpdate", *pb),
        "/nfdrive/arm/links": ("foxglove.SceneUpdate", *pb),
        "/nfdrive/arm/flange": ("foxglove.PoseInFrame", *pb),
        "/nfdrive/arm/tf": ("foxglove.FrameTransforms", *pb),
        "/nfdrive/arm/joints": ("nfdrive.JointState", *own),
        "/nfdrive/arm/state": ("nfdrive.ArmState", *own),
        "/nfdrive/arm/field/sphere": ("foxglove.PointCloud", *pb),
        "/nfdrive/arm/field": ("nfdrive.ArmField", *own),
        "/nfdrive/event": ("nfdrive.Event", *own),
        "/nfdrive/log": ("foxglove.Log", *pb),
    }
    assert (MESSAGE_ENCODING, SCHEMA_ENCODING) == ("json", "jsonschema")
    assert {spec.topic.value for spec in ARM_CHANNELS} == set(channels)
    assert_every_channel_valid(log)
    assert len(messages[ArmTopic.LINKS]) == 20

    scene = messages[ArmTopic.SCENE][0]
    obstacles = next(e for e in scene["entities"] if e["id"] == "obstacles")
    assert len(obstacles["cubes"]) == 1
    assert len(obstacles["spheres"]) == 1 + 2  # the sphere and the capsule's two ends
    assert len(obstacles["cylinders"]) == 1
    cube = obstacles["cubes"][0]
    assert set(cube) == {"pose", "size", "color"}
    assert cube["size"] == pytest.approx({"x": 0.2, "y": 0.3, "z": 0.6})
    turn = cube["pose"]["orientation"]  # 30 degrees about z
    assert (turn["z"], turn["w"]) == pytest.approx(
        (math.sin(math.radians(15.0)), math.cos(math.radians(15.0)))
    )
    goal = next(e for e in scene["entities"] if e["id"] == "goal")
    assert goal["spheres"][0]["size"]["x"] == pytest.approx(2.0 * header.goal_tolerance_m)

    links = messages[ArmTopic.LINKS][-1]
    (arm,) = links["entities"]
    assert arm["id"] == "arm"
    assert arm["frame_id"] == "world"
    line = arm["lines"][0]
    assert line["type"] == 0  # LINE_STRIP
    np.testing.assert_array_equal(
        [[p["x"], p["y"], p["z"]] for p in line["points"]], ticks[19].points_m
    )
    # Each link's cylinder is centred on the link and its z axis along it.
    for link, cylinder in enumerate(arm["cylinders"]):
        a, b = ticks[19].points_m[link], ticks[19].points_m[link + 1]
        q = cylinder["pose"]["orientation"]
        z_axis = rotation_from_quaternion(q["x"], q["y"], q["z"], q["w"])[:, 2]
        np.testing.assert_allclose(z_axis, (b - a) / np.linalg.norm(b - a), atol=1e-12)
        position = cylinder["pose"]["position"]
        np.testing.assert_allclose([position[k] for k in "xyz"], 0.5 * (a + b))
        assert cylinder["size"]["z"] == pytest.approx(float(np.linalg.norm(b - a)))

    flange = messages[ArmTopic.FLANGE][-1]
    assert set(flange) == {"timestamp", "frame_id", "pose"}
    assert flange["timestamp"] == {"sec": 0, "nsec": ticks[19].stamp_ns}
    frames = {t["child_frame_id"]: t for t in messages[ArmTopic.TF][-1]["transforms"]}
    assert set(frames) == {"shoulder", "elbow", "wrist", "flange"}
    assert {t["parent_frame_id"] for t in frames.values()} == {"world"}
    end = frames["flange"]["translation"]
    np.testing.assert_allclose([end[k] for k in "xyz"], ticks[19].points_m[-1])
    assert frames["flange"]["rotation"] == pytest.approx(flange["pose"]["orientation"])
    # The last sphere: at 100 Hz the view (VIEW_RATE_HZ) is on every other tick, tick 18's.
    sphere = messages[ArmTopic.SPHERE][-1]
    (shown,) = [t for t in ticks[:20] if t.stamp_ns == log.log_times[ArmTopic.SPHERE][-1]]
    position = sphere["pose"]["position"]
    np.testing.assert_array_equal([position[k] for k in "xyz"], shown.points_m[-1])
    activation, stimulus = ring_values(sphere)
    np.testing.assert_array_equal(activation, shown.activation)
    np.testing.assert_array_equal(stimulus, shown.stimulus)
    joints = messages[ArmTopic.JOINTS][-1]
    assert joints["name"] == [f"joint_{k}" for k in range(1, 8)]
    state = messages[ArmTopic.STATE][-1]
    assert state["mode"] == "moving"


def test_a_fast_arm_loop_writes_its_sphere_at_the_view_rate_and_reads_back_exactly(
    tmp_path: Path,
) -> None:
    # At 500 Hz the sphere (Foxglove's view of the field) goes at VIEW_RATE_HZ of log time from
    # the first tick, each carrying its tick's values; everything else every tick, and the
    # field's values read back exactly from /nfdrive/arm/field.
    header = synthetic_arm_header(rate_hz=500.0)
    ticks = list(synthetic_arm_ticks(header, 60))
    path = tmp_path / "arm.mcap"
    _write(path, header, ticks)
    log = log_channels(path)
    assert_every_channel_valid(log)
    stamps = [t.stamp_ns for t in ticks]
    for topic in (ArmTopic.LINKS, ArmTopic.FLANGE, ArmTopic.TF, ArmTopic.STATE, ArmTopic.FIELD):
        assert log.log_times[topic] == stamps, topic
    view = stamps[:: round(header.rate_hz / VIEW_RATE_HZ)]
    assert view[1] - view[0] == round(1e9 / VIEW_RATE_HZ)
    assert log.log_times[ArmTopic.SPHERE] == view
    for sphere, stamp in zip(log.messages[ArmTopic.SPHERE], view, strict=True):
        activation, stimulus = ring_values(sphere)
        np.testing.assert_array_equal(activation, ticks[stamps.index(stamp)].activation)
        np.testing.assert_array_equal(stimulus, ticks[stamps.index(stamp)].stimulus)
    data = read_log(path, ArmLogData)
    assert data.ticks == len(ticks)
    for i, tick in enumerate(ticks):
        _assert_same_tick(data.record(i), tick)


def test_the_links_scene_and_flange_are_the_sdks_encoding_of_the_same_messages(
    header: ArmRunHeader, ticks: list[ArmTickRecord]
) -> None:
    # links_scene builds the protobuf straight from the numbers; the reference is the scene as
    # dicts (the helpers the arm's static scene uses) encoded through foxglove-sdk's objects.
    def reference(tick: ArmTickRecord) -> dict[str, Any]:
        points = tick.points_m
        strip = line(LINE_STRIP, [tuple(p) for p in points.tolist()], ARM_COLOR, 0.02)
        cylinders: list[Any] = []
        spheres: list[Any] = []
        for index, radius in enumerate(header.model.link_radii_m):
            cylinder, caps = capsule(points[index], points[index + 1], radius, CAPSULE_COLOR)
            cylinders += cylinder
            spheres += caps[1:] if index else caps
        arm = entity("arm", tick.stamp_ns, lines=[strip], cylinders=cylinders, spheres=spheres)
        return {"deletions": [], "entities": [arm]}

    for tick in ticks:  # moving, blocked and reached ticks
        ours = links_scene(tick, header.model)
        assert ours == encode("foxglove.SceneUpdate", reference(tick)), tick.tick
        flange = {
            "timestamp": time_of(tick.stamp_ns),
            "frame_id": "world",
            "pose": pose(tick.points_m[-1], orientation(tick.flange_rotation)),
        }
        assert flange_message(tick) == encode("foxglove.PoseInFrame", flange), tick.tick


def test_quaternions_round_trip_every_rotation() -> None:
    rng = np.random.default_rng(3)
    rotations = [np.eye(3), np.diag([1.0, -1.0, -1.0]), np.diag([-1.0, 1.0, -1.0])]
    rotations += [np.diag([-1.0, -1.0, 1.0])]
    for _ in range(50):
        q, r = np.linalg.qr(rng.normal(size=(3, 3)))
        rotation = q * np.sign(np.diag(r))
        rotations.append(rotation * np.linalg.det(rotation))
    for rotation in rotations:
        quaternion = quaternion_from_rotation(rotation)
        assert quaternion[3] >= 0.0
        np.testing.assert_allclose(rotation_from_quaternion(*quaternion), rotation, atol=1e-12)


def test_killed_arm_log_is_read_up_to_the_damage_and_recovered(
    tmp_path: Path, header: ArmRunHeader, ticks: list[ArmTickRecord]
) -> None:
    full = tmp_path / "full.mcap"
    _write(full, header, ticks, chunk_size=16 * 1024)
    # A writer killed mid-run leaves its flushed chunks and part of the next one: no summary,
    # no footer.
    killed = tmp_path / "killed.mcap"
    shutil.copy(full, killed)
    with killed.open("r+b") as stream:
        stream.truncate(int(full.stat().st_size * 0.6))

    data = read_log(killed, ArmLogData)

    assert data.recovered
    assert 0 < data.ticks < TICKS
    np.testing.assert_array_equal(data.tick, np.arange(data.ticks))  # a prefix, none torn
    for index in range(data.ticks):
        _assert_same_tick(data.record(index), ticks[index])

    fixed = tmp_path / "fixed.mcap"
    report = recover_log(killed, fixed)

    assert report.damaged_end
    assert report.messages_per_topic["/nfdrive/arm/run"] == 1
    assert report.messages_per_topic["/nfdrive/arm/field"] >= data.ticks
    again = read_log(fixed, ArmLogData)
    assert not again.recovered
    assert again.ticks == data.ticks
    for index in range(again.ticks):
        _assert_same_tick(again.record(index), ticks[index])
