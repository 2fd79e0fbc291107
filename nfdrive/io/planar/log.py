"""A mobile base's log, both ways: what the recorder writes (run header and arena scene once,
then scan, frames, pose, state and the field every tick, or, for a loop faster than
``VIEW_RATE_HZ``, frames, pose and the field's ring at that rate only) and what reading it gives
back (:class:`LogData`: arrays over its ticks).

The field is shown as a ring around the robot (``foxglove.PointCloud``, one point per neuron at
its preferred direction, world-aligned, ``RING_GAP_M`` outside the robot's disk) carrying each
neuron's activation and stimulus as float64 fields: Foxglove colours the ring by either. A loop
at ``VIEW_RATE_HZ`` or slower writes the ring every tick, and the log's activation and stimulus
are read back from it exactly. A faster one (the daemon's 500 Hz) writes them every tick as
``nfdrive.FieldValues`` (packed float64, read back exactly: what replay compares and analysis
draws), and what only Foxglove shows at ``VIEW_RATE_HZ`` of log time: the ring, the robot's
frames and its pose (Foxglove places each scan by interpolating the frames around its time:
``CoordinateFrame.findClosestTransforms`` of its 3D panel). At 500 Hz the ring and the frames
were 10 of the 14 KB of a tick (360 neurons and beams) and most of the recorder's time; at
50 Hz the ring alone is cheaper than the ring and the values apart (docs/performance.md, part
5).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt
from mcap.writer import CompressionType

from nfdrive.errors import LogError
from nfdrive.interfaces import FloatArray
from nfdrive.io import foxglove_wire as wire
from nfdrive.io.foxglove import ring_cloud, ring_points, ring_values, stamp_of
from nfdrive.io.health import decode_health, health_columns
from nfdrive.io.layouts import (
    VIEW_RATE_HZ,
    IntArray,
    LogLayout,
    LogParts,
    RawMessage,
    RunLog,
    TickParts,
    ViewRate,
)
from nfdrive.io.messages import WORLD_FRAME, Message
from nfdrive.io.planar.records import (
    RunHeader,
    TickRecord,
    beams_evenly_spaced,
    decode_run_header,
    laser_scan,
    pose_message,
    run_header_message,
    scene_message,
    state_message,
    tf_message,
)
from nfdrive.io.planar.schemas import CHANNELS, Mode, Topic

__all__ = ["VIEW_RATE_HZ", "LogData", "PlanarLayout", "ScanData"]

#: How far outside the robot's disk the field's ring lies, m.
RING_GAP_M = 0.15
#: Height of the ring above the floor, m (above the scan's plane, so both show).
RING_HEIGHT_M = 0.05


@dataclass(frozen=True, slots=True, eq=False)
class ScanData:
    """The range scans of a log, one row per tick (T, B)."""

    stamp_ns: IntArray
    angles_rad: FloatArray
    ranges_m: FloatArray
    #: Width of each reading (sectors), None when every tick's readings are rays.
    widths_rad: FloatArray | None = None


@dataclass(frozen=True, slots=True, eq=False, kw_only=True)
class LogData(RunLog[RunHeader]):
    """A mobile base's log as arrays over its T complete ticks, in log-time order.

    ``selected_rad`` is nan where the field had collapsed, ``min_range_m`` nan where the scan
    hit nothing. ``activation``/``stimulus`` are (T, N) over ``header.directions_rad``.
    ``scans`` is None when the log has none (or their beam count changes).
    """

    x_m: FloatArray
    y_m: FloatArray
    yaw_rad: FloatArray
    goal_x_m: FloatArray
    goal_y_m: FloatArray
    goal_tolerance_m: FloatArray
    linear_mps: FloatArray
    angular_radps: FloatArray
    controller_linear_mps: FloatArray
    controller_angular_radps: FloatArray
    selected_index: IntArray
    selected_rad: FloatArray
    peak_activation: FloatArray
    speed_factor: FloatArray
    mode: tuple[Mode, ...]
    distance_to_goal_m: FloatArray
    min_range_m: FloatArray
    activation: FloatArray
    stimulus: FloatArray
    scans: ScanData | None
    #: Whether the driver delivered each tick's observation (all True in older logs).
    observed: npt.NDArray[np.bool_]
    #: Age of pose and scan at each tick (0 in older logs, which did not record them).
    pose_age_ns: IntArray
    scan_age_ns: IntArray


class PlanarLayout(LogLayout[RunHeader, TickRecord]):
    """The mobile base: run header and arena scene, then scan, frames, pose, state and the
    field's rings."""

    channels = CHANNELS
    record_type = TickRecord
    log_type = LogData
    run_topic = Topic.RUN.value
    header_name = "nfdrive run header"
    tick_topics = (Topic.STATE.value,)
    # The protobuf messages carry no tick: they are matched by (log time, sequence), so only
    # those written every tick.
    stamp_topics = (Topic.SCAN.value, Topic.FIELD.value)
    required = (Topic.STATE.value, Topic.FIELD.value)
    #: The bytes of a tick's ``nfdrive.FieldValues`` (the benchmark's reference: logs before).
    encode_values = staticmethod(wire.field_values)

    def __init__(self, header: RunHeader) -> None:
        super().__init__(header)
        self._last_angles: FloatArray | None = None
        self._last_angles_even = True
        self._ring = _ring(header, RING_GAP_M)
        self._view = ViewRate(header.rate_hz)
        #: Whether the loop outruns the view: the values then go apart, the view at its rate.
        self.values_apart = self._view.thinned

    @property
    def compression(self) -> CompressionType:
        """lz4 for a loop faster than the view (the daemon's 500 Hz), zstd otherwise.

        With the values apart, lz4 costs the writer 7-19 % less CPU a tick than zstd for files
        10 % bigger (the float64 values and ranges hardly compress either way; zstd's time goes
        into Huffman-coding them as literals); with the ring every tick (a loop at the view's
        rate or slower, a few dozen ticks a second) lz4's files are 1.57x zstd's, and the CPU
        does not matter there: docs/performance.md, parts 5 and 8."""
        return CompressionType.LZ4 if self.values_apart else CompressionType.ZSTD

    def start_messages(self) -> list[tuple[str, Message]]:
        """Run header and arena scene."""
        header = self.header
        return [
            (Topic.RUN, run_header_message(header)),
            (Topic.SCENE, scene_message(header.arena, header.start_stamp_ns)),
        ]

    def tick_messages(self, record: TickRecord) -> list[tuple[str, Message | bytes]]:
        """Scan, frames, pose, state and the field's ring; with the values apart, the frames,
        pose and ring only when the view is due (:meth:`view_due`), and the values every tick.
        The field last (see :mod:`nfdrive.io.layouts`)."""
        state = state_message(record, beams_even=self.beams_even(record))
        values = None
        if self.values_apart:
            values = self.encode_values(record.activation, record.stimulus)
            if not self.view_due(record.stamp_ns):
                scan = laser_scan(record)
                return [(Topic.SCAN, scan), (Topic.STATE, state), (Topic.FIELD, values)]
        pose = record.pose
        centre = wire.pose((pose.x_m, pose.y_m, RING_HEIGHT_M), (0.0, 0.0, 0.0, 1.0))
        ring = ring_cloud(
            record.stamp_ns, WORLD_FRAME, centre, self._ring, record.activation, record.stimulus
        )
        messages: list[tuple[str, Message | bytes]] = [
            (Topic.SCAN, laser_scan(record)),
            (Topic.TF, tf_message(record)),
            (Topic.POSE, pose_message(record)),
            (Topic.STATE, state),
            (Topic.RING, ring),
        ]
        if values is not None:
            messages.append((Topic.FIELD, values))
        return messages

    def view_due(self, stamp_ns: int) -> bool:
        """Whether a tick at ``stamp_ns`` carries what only Foxglove shows (:class:`ViewRate`)."""
        return self._view.due(stamp_ns)

    def beams_even(self, record: TickRecord) -> bool:
        """Whether the tick's beams are evenly spaced (:func:`beams_evenly_spaced`). Drivers
        usually hand the same angles every tick: the spacing is checked only when they change."""
        angles = record.scan.angles_rad
        last = self._last_angles
        if angles is not last and (last is None or not np.array_equal(angles, last)):
            self._last_angles_even = beams_evenly_spaced(angles)
        self._last_angles = angles
        return self._last_angles_even

    decode_header = staticmethod(decode_run_header)

    @classmethod
    def read(cls, path: str, raws: Sequence[RawMessage], recovered: bool, detail: str) -> Any:
        """Assemble a log; one without ``/nfdrive/field`` messages (a loop no faster than the
        view, or a log from before) from its rings."""
        if cls is not _RingValuesLayout and not any(raw.topic == Topic.FIELD for raw in raws):
            return _RingValuesLayout.read(path, raws, recovered, detail)
        return super().read(path, raws, recovered, detail)

    @staticmethod
    def field_values(tick: TickParts) -> tuple[Any, Any]:
        """A tick's activation and stimulus."""
        values = tick[Topic.FIELD]
        return values["activation"], values["stimulus"]

    @classmethod
    def assemble(cls, parts: LogParts[RunHeader]) -> LogData:
        """The columns of the state and field messages, and the scans."""
        path, header, ticks = parts.path, parts.header, parts.ticks
        done = [tick[Topic.STATE] for tick in ticks]
        rings = [cls.field_values(tick) for tick in ticks]
        width = len(header.directions_rad)
        try:
            return LogData(
                **parts.common(),
                tick=_int_column(done, "tick"),
                stamp_ns=_int_column(done, "stamp_ns"),
                x_m=_column(done, "pose", "x_m"),
                y_m=_column(done, "pose", "y_m"),
                yaw_rad=_column(done, "pose", "yaw_rad"),
                goal_x_m=_column(done, "goal", "x_m"),
                goal_y_m=_column(done, "goal", "y_m"),
                goal_tolerance_m=_column(done, "goal", "tolerance_m"),
                linear_mps=_column(done, "command", "linear_mps"),
                angular_radps=_column(done, "command", "angular_radps"),
                controller_linear_mps=_column(done, "controller_command", "linear_mps"),
                controller_angular_radps=_column(done, "controller_command", "angular_radps"),
                selected_index=_int_column(done, "selected_index"),
                selected_rad=_column(done, "selected_rad"),
                peak_activation=_column(done, "peak_activation"),
                speed_factor=_column(done, "speed_factor"),
                mode=tuple(Mode(state["mode"]) for state in done),
                distance_to_goal_m=_column(done, "distance_to_goal_m"),
                min_range_m=_column(done, "min_range_m"),
                **health_columns(decode_health(state) for state in done),
                activation=_matrix([a for a, _ in rings], width, path, "activation"),
                stimulus=_matrix([s for _, s in rings], width, path, "stimulus"),
                scans=_scans([tick.get(Topic.SCAN) for tick in ticks], done),
                observed=np.asarray([bool(s.get("observed", True)) for s in done], dtype=bool),
                pose_age_ns=np.asarray([s.get("pose_age_ns", 0) for s in done], dtype=np.int64),
                scan_age_ns=np.asarray([s.get("scan_age_ns", 0) for s in done], dtype=np.int64),
            )
        except (KeyError, TypeError, ValueError) as exc:
            raise LogError(f"{path!r}: invalid nfdrive.State or field ring: {exc!r}") from None


class _RingValuesLayout(PlanarLayout):
    """Reading a log whose ring carries the field's values at every tick."""

    stamp_topics = (Topic.SCAN.value, Topic.RING.value)
    required = (Topic.STATE.value, Topic.RING.value)

    @staticmethod
    def field_values(tick: TickParts) -> tuple[Any, Any]:
        """A tick's activation and stimulus, from its ring."""
        return ring_values(tick[Topic.RING])


def _ring(header: RunHeader, gap_m: float) -> Any:
    radius = header.robot_radius_m + gap_m
    directions = header.directions_rad
    zeros = np.zeros_like(directions)
    return ring_points(
        np.column_stack([radius * np.cos(directions), radius * np.sin(directions), zeros])
    )


def _column(states: list[Message], *keys: str) -> FloatArray:
    values: list[Any] = []
    for state in states:
        value: Any = state
        for key in keys:
            value = value[key]
        values.append(value)
    return np.asarray(values, dtype=np.float64)  # JSON null -> nan


def _int_column(states: list[Message], key: str) -> IntArray:
    return np.asarray([state[key] for state in states], dtype=np.int64)


def _matrix(rows: list[Any], width: int, path: str, what: str) -> FloatArray:
    if not rows:
        return np.zeros((0, width))
    try:
        return np.asarray(rows, dtype=np.float64).reshape(len(rows), -1)
    except ValueError:
        raise LogError(f"{path!r}: {what} rows change length between ticks") from None


def _scans(scans: list[Message | None], states: list[Message]) -> ScanData | None:
    if not scans or any(scan is None for scan in scans):
        return None
    present = [scan for scan in scans if scan is not None]
    lengths = {len(scan["ranges"]) for scan in present}
    if len(lengths) != 1:
        return None
    ranges = np.asarray([scan["ranges"] for scan in present], dtype=np.float64)
    ranges[np.isnan(ranges)] = np.inf  # null: no hit
    angles = np.empty_like(ranges)
    for row, (scan, state) in enumerate(zip(present, states, strict=True)):
        exact = state.get("scan_angles_rad")
        if exact is not None:
            angles[row] = exact
        else:
            angles[row] = np.linspace(scan["start_angle"], scan["end_angle"], ranges.shape[1])
    stamps = np.asarray([stamp_of(scan["timestamp"]) for scan in present], dtype=np.int64)
    widths = [state.get("scan_widths_rad") for state in states]
    width_rows = None
    if any(row is not None for row in widths):
        width_rows = np.asarray(
            [np.zeros(ranges.shape[1]) if row is None else row for row in widths],
            dtype=np.float64,
        ).reshape(ranges.shape)
    return ScanData(stamp_ns=stamps, angles_rad=angles, ranges_m=ranges, widths_rad=width_rows)
