"""The protobuf bytes the recorder writes every tick (nfdrive.io.foxglove_wire) are foxglove-sdk's
own encoding of the same message, byte for byte: on random values, zeros (left out), ``-0.0``
(left out, as the SDK does), ``nan`` and ``inf`` (kept, bit for bit), empty strings and arrays,
stamps from 0 to the SDK's largest second."""

from __future__ import annotations

import foxglove.messages as sdk
import numpy as np
import pytest

from nfdrive.io import foxglove_wire as wire
from nfdrive.io.foxglove_schemas import FIELD_VALUES, decode, message_class

_SPECIAL = (0.0, -0.0, np.nan, np.inf, -np.inf, 1e300, -2.5)
_F32 = sdk.PackedElementFieldNumericType.Float32
_F64 = sdk.PackedElementFieldNumericType.Float64


def _value(rng: np.random.Generator) -> float:
    return float(rng.normal()) if rng.random() < 0.4 else float(rng.choice(_SPECIAL))


def _stamp(rng: np.random.Generator) -> int:
    # The SDK's Timestamp holds seconds as u32.
    choices = (0, 7, 999_999_999, 1_000_000_000, 1_765_000_000_123_456_789)
    return int(rng.choice(choices)) if rng.random() < 0.5 else int(rng.integers(0, 2**32 * 10**9))


def _time(stamp_ns: int) -> sdk.Timestamp:
    return sdk.Timestamp(*divmod(stamp_ns, 1_000_000_000))


@pytest.fixture(name="cases")
def _cases() -> list[np.random.Generator]:
    return [np.random.default_rng(seed) for seed in range(300)]


def test_scans_poses_and_frames_are_the_sdks_bytes(cases: list[np.random.Generator]) -> None:
    for rng in cases:
        stamp = _stamp(rng)
        p = [_value(rng) for _ in range(3)]
        q = [_value(rng) for _ in range(4)]
        frame = str(rng.choice(["", "laser", "wörld"]))
        sdk_pose = sdk.Pose(
            position=sdk.Vector3(x=p[0], y=p[1], z=p[2]),
            orientation=sdk.Quaternion(x=q[0], y=q[1], z=q[2], w=q[3]),
        )
        ours_pose = wire.pose(p, q)
        beams = int(rng.choice([0, 1, 360]))
        ranges = np.array([_value(rng) for _ in range(beams)])
        start, end = _value(rng), _value(rng)
        scan = sdk.LaserScan(
            timestamp=_time(stamp),
            frame_id=frame,
            pose=sdk_pose,
            start_angle=start,
            end_angle=end,
            ranges=ranges.tolist(),
        )
        assert wire.laser_scan(stamp, frame, ours_pose, start, end, ranges) == scan.encode()
        in_frame = sdk.PoseInFrame(timestamp=_time(stamp), frame_id=frame, pose=sdk_pose)
        assert wire.pose_in_frame(stamp, frame, ours_pose) == in_frame.encode()
        one = sdk.FrameTransform(
            timestamp=_time(stamp),
            parent_frame_id=frame,
            child_frame_id="base_link",
            translation=sdk.Vector3(x=p[0], y=p[1], z=p[2]),
            rotation=sdk.Quaternion(x=q[0], y=q[1], z=q[2], w=q[3]),
        )
        ours = wire.frame_transform(stamp, frame, "base_link", p, q)
        assert (
            wire.frame_transforms([ours, ours])
            == sdk.FrameTransforms(transforms=[one, one]).encode()
        )


def test_point_clouds_are_the_sdks_bytes(cases: list[np.random.Generator]) -> None:
    fields = [("x", 0, _F32), ("y", 4, _F32), ("activation", 12, _F64)]
    fields.append(("", 0, sdk.PackedElementFieldNumericType.Unknown))
    sdk_fields = [sdk.PackedElementField(name=n, offset=o, type=t) for n, o, t in fields]
    ours_fields = wire.packed_element_fields([(n, o, int(t.value)) for n, o, t in fields])
    for rng in cases:
        stamp = _stamp(rng)
        p = [_value(rng) for _ in range(3)]
        data = rng.bytes(int(rng.choice([0, 28 * 5])))
        stride = int(rng.choice([0, 28]))
        cloud = sdk.PointCloud(
            timestamp=_time(stamp),
            frame_id="world",
            pose=sdk.Pose(
                position=sdk.Vector3(x=p[0], y=p[1], z=p[2]),
                orientation=sdk.Quaternion(x=0.0, y=0.0, z=0.0, w=1.0),
            ),
            point_stride=stride,
            fields=sdk_fields,
            data=data,
        )
        ours = wire.point_cloud(
            stamp, "world", wire.pose(p, (0.0, 0.0, 0.0, 1.0)), stride, ours_fields, data
        )
        assert ours == cloud.encode()


def test_a_scan_reads_back_bit_for_bit_with_no_hit_and_nan_beams() -> None:
    ranges = np.array([1.25, np.inf, np.nan, 0.0, -0.0, 3e-310])
    data = wire.laser_scan(12, "laser", wire.pose((0, 0, 0), (0, 0, 0, 1)), -1.0, 1.0, ranges)
    back = np.array(decode("foxglove.LaserScan", data)["ranges"])
    assert back.tobytes() == ranges.tobytes()


def test_field_values_are_the_protobuf_packages_bytes(cases: list[np.random.Generator]) -> None:
    # nfdrive.FieldValues is ours: the reference is the protobuf package encoding a message of
    # the class built from the schema the log stores.
    cls = message_class(FIELD_VALUES)
    for rng in cases[:100]:
        neurons = int(rng.choice([0, 1, 360]))
        activation = np.array([_value(rng) for _ in range(neurons)])
        stimulus = np.array([_value(rng) for _ in range(neurons)])
        ours = wire.field_values(activation, stimulus)
        expected = cls(activation=activation.tolist(), stimulus=stimulus.tolist())
        assert ours == expected.SerializeToString()
        back = decode(FIELD_VALUES, ours)
        for key, values in (("activation", activation), ("stimulus", stimulus)):
            got = np.asarray(back[key], dtype=np.float64)
            np.testing.assert_array_equal(got.view(np.uint64), values.view(np.uint64))
