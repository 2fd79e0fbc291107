"""A differential base over CAN: two CiA 402 wheel drives in cyclic synchronous velocity and a
range ring described by a DBC file (registered as ``can_base``).

One tick, on the loop's thread::

    read(now)   heartbeats, bus state and drive states checked; odometry from the wheel
                positions of the newest SYNC both drives answered; the newest complete sweep
    write(cmd)  wheel speeds -> RPDO1 of each drive, then one SYNC: the drives apply the targets
                and answer with TPDO1/TPDO2, which the next read uses

SYNC is produced by ``write``, so it runs at the loop rate and a target is applied at the SYNC
right after it is sent. Time stamps are honest: the pose carries the time of the SYNC at which
the drives sampled their positions, the scan the time its last frame arrived, so lost or late
TPDOs and a silent ring age the data and the service's stale-data rule stops the robot.

Faults (each moves the driver to FAULT with its cause, and quick-stops the drives at once from
whichever thread saw it): a heartbeat missing for ``heartbeat_misses`` periods or reporting a
state other than OPERATIONAL, an EMCY (code and error register), a drive leaving OPERATION
ENABLED, a drive at its internal limit (statusword bit 11) or not following its speed command
for ``limit_fault_s``, error passive or bus off (error frames or ``bus.state``), a send that
fails or times out, a ring reporting fault flags. Start-up failures (an SDO timeout or abort, a
device that is not CiA 402, a missing mode, an encoder resolution other than the config's) are
:class:`DriverInitializationError` naming node and object, and leave every drive disabled.
Frames with unknown identifiers or a wrong length are counted (:attr:`CanBaseDriver.counters`)
and ignored.

Fail-safe without this process: every drive's heartbeat consumer watches the master's heartbeat
and quick-stops when it ends (a killed daemon, a dead bus); the RPDO deadline
(``rpdo_deadline_s``) backs it up on drives that act on it.

Limits: the wheels never brake harder than the robot's deceleration limit (``stop_decel_mps2``,
by default the robot's acceleration limit), whatever is commanded (a zero command ramps down);
commands are clamped to the drives' speed limits (0x607F, 0x6080, read at start-up), both wheels
scaled alike so the arc is kept. A stop (``deactivate``, ``close``) ramps to zero within that
deceleration, waits for standstill (velocity actual below ``standstill_mps``, at most
``standstill_timeout_s``), and only then disables the drives, whose shutdown option brakes too.

Recovery is explicit: :meth:`CanBaseDriver.reset` (for the service's ``cmd/reset``) runs the
start-up again, fault reset included, and leaves the drives enabled with zero targets.

The drive handling (bus, start-up, SYNC, quick stop, heartbeats and EMCY) is
:class:`~nfdrive.drivers.can.master.Cia402Master`, owned through the base shared with the arm
(``can_arm``), :class:`~nfdrive.drivers.can.driver.CanopenDriver`; speed and turn rate are
clamped to the robot's limits by the mobile base's gate
(:class:`~nfdrive.drivers.base.PlanarDriver`).
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

import can

from nfdrive.drivers.base import DriverContext, PlanarDriver
from nfdrive.drivers.can.bus import FrameGate, GateCounters
from nfdrive.drivers.can.cia402 import Cia402Drive, DriveMode, saturate_int32, wrap_delta_int32
from nfdrive.drivers.can.common import CanLinkOptions, DriveConfig
from nfdrive.drivers.can.driver import CanopenDriver
from nfdrive.drivers.can.master import DriveSpec
from nfdrive.drivers.can.ring import RangeRingDecoder, load_ring_layout, ring_angles
from nfdrive.errors import DriverInitializationError, DriverOperationError
from nfdrive.geometry import integrate_unicycle
from nfdrive.interfaces import (
    PlanarObservation,
    Pose2D,
    RangeScan,
    RobotSpec,
    VelocityCommand,
    require,
)
from nfdrive.resources import config_file


@dataclass(frozen=True, slots=True)
class WheelConfig(DriveConfig):
    """One wheel drive: its node id and its units (counts to radians at the wheel)."""


@dataclass(frozen=True, slots=True)
class RingConfig:
    """The range ring: its DBC and geometry."""

    #: DBC file; None (left out): the shipped ``configs/range_ring.dbc``.
    dbc: Path | None = None
    message: str = "RangeRing"
    #: The status message with ``FaultFlags``; "" when the ring has none.
    status_message: str = "RingStatus"
    fov_deg: float = 360.0
    range_max_m: float = 50.0
    range_min_m: float = 0.0

    def __post_init__(self) -> None:
        require(0.0 < self.fov_deg <= 360.0, "fov_deg", "a number in (0, 360]", self.fov_deg)
        require(
            0.0 <= self.range_min_m < self.range_max_m,
            "range_min_m",
            "a number >= 0 and below range_max_m",
            self.range_min_m,
        )

    @property
    def dbc_path(self) -> Path:
        """The DBC file in use."""
        return self.dbc if self.dbc is not None else config_file("range_ring.dbc")


@dataclass(frozen=True, slots=True)
class CanBaseConfig(CanLinkOptions):
    """Options of ``[driver.can_base]`` (see ``configs/can_base.toml``); the bus, timing and
    guard options are :class:`~nfdrive.drivers.can.common.CanLinkOptions`."""

    wheel_radius_m: float = 0.1
    track_m: float = 0.5
    left: WheelConfig = field(default_factory=lambda: WheelConfig(1, direction=-1))
    right: WheelConfig = field(default_factory=lambda: WheelConfig(2))
    ring: RingConfig = field(default_factory=RingConfig)
    #: The robot's deceleration limit, m/s^2 at the wheels: no command brakes harder (a stop
    #: ramps down at it). None (left out): the robot's ``max_linear_accel_mps2``.
    stop_decel_mps2: float | None = None
    #: A wheel slower than this is at standstill (the stop then disables), m/s.
    standstill_mps: float = 0.02
    #: Where odometry starts, in the world frame.
    start_x_m: float = 0.0
    start_y_m: float = 0.0
    start_yaw_rad: float = 0.0

    def __post_init__(self) -> None:
        CanLinkOptions.__post_init__(self)
        for name in ("wheel_radius_m", "track_m", "standstill_mps"):
            value = getattr(self, name)
            require(0.0 < value < math.inf, name, "a positive number", value)
        if self.stop_decel_mps2 is not None:
            require(
                0.0 < self.stop_decel_mps2 < math.inf,
                "stop_decel_mps2",
                "a positive number",
                self.stop_decel_mps2,
            )
        require(
            self.left.node_id != self.right.node_id,
            "right.node_id",
            f"a node id other than the left wheel's ({self.left.node_id})",
            self.right.node_id,
        )
        self.check_node_ids("left/right.node_id", [self.left.node_id, self.right.node_id])


@dataclass(frozen=True, slots=True)
class CanCounters:
    """Health counters of the CAN base since ``configure``."""

    gate: GateCounters
    syncs: int
    tpdo_left: int
    tpdo_right: int
    sweeps: int
    incomplete_sweeps: int


def integrate_wheels(pose: Pose2D, left_m: float, right_m: float, track_m: float) -> Pose2D:
    """The pose after the wheels rolled ``left_m`` and ``right_m`` (an arc between samples)."""
    # The unicycle over one unit of time: forward the mean distance, turning by the difference.
    return integrate_unicycle(pose, 0.5 * (left_m + right_m), (right_m - left_m) / track_m, 1.0)


class CanBaseDriver(CanopenDriver, PlanarDriver):
    """The differential base over CAN (see the module docstring).

    ``bus``: an open python-can bus to use instead of opening ``interface``/``channel`` (tests);
    the driver never shuts down a bus it did not open.
    """

    name = "can_base"
    Config: ClassVar[type[CanBaseConfig]] = CanBaseConfig
    MODE = DriveMode.CYCLIC_SYNCHRONOUS_VELOCITY

    def __init__(
        self, config: CanBaseConfig, robot: RobotSpec, *, bus: can.BusABC | None = None
    ) -> None:
        super().__init__(config, robot)
        self.config: CanBaseConfig = config
        self._start_master(config, bus)
        self._ring: RangeRingDecoder | None = None
        self._units = (config.left.units(), config.right.units())
        #: The braking limits: linear (m/s^2) and angular (rad/s^2, the robot's, scaled alike).
        self.stop_decel_mps2 = (
            config.stop_decel_mps2
            if config.stop_decel_mps2 is not None
            else robot.max_linear_accel_mps2
        )
        self._brake_radps2 = (
            robot.max_angular_accel_radps2 * self.stop_decel_mps2 / robot.max_linear_accel_mps2
        )
        #: The speeds last sent (after every limit) and when; the wheels' speed limits.
        self._sent = (0.0, 0.0)
        self._sent_ns = 0
        self._wheel_limits: tuple[float | None, float | None] = (None, None)
        self._pose = Pose2D(config.start_x_m, config.start_y_m, config.start_yaw_rad)
        self._odo_positions: tuple[int, int] | None = None
        self._odo_generation = 0
        self._odo_sync_ns = 0
        self._angles = ring_angles(
            load_ring_layout(config.ring.dbc_path, config.ring.message, self._status_name).count,
            math.radians(config.ring.fov_deg),
        )

    @property
    def _status_name(self) -> str | None:
        return self.config.ring.status_message or None

    @classmethod
    def check_config(cls, options: Any, context: DriverContext) -> None:
        """The drives' checks (:class:`CanopenDriver`), and the DBC loads."""
        super().check_config(options, context)
        ring = options.ring
        load_ring_layout(ring.dbc_path, ring.message, ring.status_message)

    # -- what callers may inspect --------------------------------------------------------------
    @property
    def drives(self) -> tuple[Cia402Drive, Cia402Drive]:
        """The left and the right wheel drive (once configured)."""
        left, right = self.all_drives
        return left, right

    @property
    def pose(self) -> Pose2D:
        """The odometry pose."""
        return self._pose

    @property
    def counters(self) -> CanCounters:
        """Frames seen, dropped and decoded."""
        ring = self._ring
        tpdo_left, tpdo_right = self.tpdo_counts
        return CanCounters(
            gate=self.gate_counters,
            syncs=self._master.sync.generation,
            tpdo_left=tpdo_left,
            tpdo_right=tpdo_right,
            sweeps=0 if ring is None else ring.sweeps,
            incomplete_sweeps=0 if ring is None else ring.incomplete,
        )

    # -- lifecycle hooks ---------------------------------------------------------------------------
    def _drive_specs(self) -> list[DriveSpec]:
        config = self.config
        r = config.wheel_radius_m
        return [
            DriveSpec(
                wheel.node_id,
                f"{side} wheel",
                units,
                f"driver.can_base.{side}.counts_per_rev",
                stop_decel_counts=self.stop_decel_mps2 / r / abs(units.rad_per_count),
                standstill_counts=config.standstill_mps / r / abs(units.rad_per_count),
            )
            for side, wheel, units in (
                ("left", config.left, self._units[0]),
                ("right", config.right, self._units[1]),
            )
        ]

    def _admit(self, gate: FrameGate) -> None:
        """The range ring's frames."""
        ring = self.config.ring
        decoder = RangeRingDecoder(
            ring.dbc_path, ring.message, self._status_name, ring.range_max_m, self._report_fault
        )
        self._ring = decoder
        layout = decoder.layout
        gate.expect(layout.frame_id, layout.length, decoder.on_frame)
        if layout.status_id is not None:
            gate.expect(layout.status_id, layout.status_length, decoder.on_status)

    def _after_startup(self) -> None:
        """The wheels' speed limits from the drives; a warning where one is below what the
        robot's limits ask of that wheel (commands are clamped to it)."""
        self._wheel_limits = (
            self.drives[0].velocity_limit_counts,
            self.drives[1].velocity_limit_counts,
        )
        r, half_track = self.config.wheel_radius_m, 0.5 * self.config.track_m
        robot = self.robot
        need_radps = (robot.max_linear_mps + robot.max_angular_radps * half_track) / r
        for drive, units, limit in zip(self.drives, self._units, self._wheel_limits, strict=True):
            if limit is None:
                continue
            limit_mps = limit * abs(units.rad_per_count) * r
            if limit_mps < need_radps * r * (1.0 - 1e-9):
                self._master.warn(
                    f"{drive.name}: speed limit {limit:.0f} increments/s (0x607F / 0x6080), "
                    f"{limit_mps:.2f} m/s at the wheel, below the {need_radps * r:.2f} m/s the "
                    f"robot's limits may ask: commands are clamped to it"
                )

    def _activate(self) -> None:
        config = self.config
        self._sent, self._sent_ns = (0.0, 0.0), time.monotonic_ns()
        super()._activate()
        deadline = time.monotonic() + config.first_data_timeout_s
        while self._ring is not None and self._ring.latest() is None:
            if time.monotonic() > deadline:
                raise DriverInitializationError(
                    f"range ring: no complete sweep of {config.ring.message} frames "
                    f"(0x{self._ring.layout.frame_id:03X}) within {config.first_data_timeout_s} s"
                )
            threading.Event().wait(0.002)
        left, right = (drive.sample() for drive in self.drives)
        self._odo_positions = (left.position_counts, right.position_counts)
        self._odo_generation = min(left.generation, right.generation)
        self._odo_sync_ns = min(left.sync_ns, right.sync_ns)

    def _stop_ramp(self) -> Iterator[tuple[int, int]]:
        """The wheels' targets of a stop, one per loop period, down to zero within the braking
        limits (bounded by twice the time that takes, and a second)."""
        linear, angular = self._sent
        ramp_s = max(abs(linear) / self.stop_decel_mps2, abs(angular) / self._brake_radps2)
        give_up = time.monotonic() + 2.0 * ramp_s + 1.0
        while self._sent != (0.0, 0.0) and time.monotonic() < give_up:
            yield self._targets(0.0, 0.0)

    # -- cyclic I/O --------------------------------------------------------------------------------
    def _read(self, now_ns: int) -> PlanarObservation:
        now_mono = time.monotonic_ns()
        self._master.check_link(now_mono)
        left, right = self._master.samples(now_mono)
        if (
            self._odo_positions is not None
            and left.generation == right.generation
            and left.generation > self._odo_generation
        ):
            r = self.config.wheel_radius_m
            last_left, last_right = self._odo_positions
            ul, ur = self._units
            dl = wrap_delta_int32(left.position_counts, last_left) * ul.rad_per_count * r
            dr = wrap_delta_int32(right.position_counts, last_right) * ur.rad_per_count * r
            self._pose = integrate_wheels(self._pose, dl, dr, self.config.track_m)
            self._odo_positions = (left.position_counts, right.position_counts)
            self._odo_generation = left.generation
            self._odo_sync_ns = left.sync_ns
        assert self._ring is not None
        sweep = self._ring.latest()
        if sweep is None:
            raise DriverOperationError("range ring: no complete sweep yet")
        ring = self.config.ring
        scan = RangeScan(
            stamp_ns=now_ns - (now_mono - sweep.stamp_ns),
            angles_rad=self._angles,
            ranges_m=sweep.ranges_m,
            range_max_m=ring.range_max_m,
            range_min_m=ring.range_min_m,
        )
        return PlanarObservation(
            stamp_ns=now_ns,
            pose=self._pose,
            pose_stamp_ns=now_ns - (now_mono - self._odo_sync_ns),
            scan=scan,
        )

    #: Longest time one write's braking may use up (after a stalled loop the speed falls on
    #: from where it was, never in one jump), s.
    MAX_BRAKE_STEP_S = 0.05

    def _write(self, command: VelocityCommand) -> None:
        self._master.cycle(self._targets(command.linear_mps, command.angular_radps))

    def _targets(self, linear: float, angular: float) -> tuple[int, int]:
        """The wheels' velocity targets for a command (within the robot's limits: the gate saw
        to it): braking no harder than the deceleration limits since the last write, both
        wheels scaled alike to the drives' speed limits. Records what is sent."""
        now = time.monotonic_ns()
        dt_s = min(max(now - self._sent_ns, 0) / 1e9, self.MAX_BRAKE_STEP_S)
        sent_linear, sent_angular = self._sent
        linear = _braked(linear, sent_linear, self.stop_decel_mps2, dt_s)
        angular = _braked(angular, sent_angular, self._brake_radps2, dt_s)
        half_track = 0.5 * self.config.track_m
        r = self.config.wheel_radius_m
        ul, ur = self._units
        left = (linear - angular * half_track) / r / ul.rad_per_count
        right = (linear + angular * half_track) / r / ur.rad_per_count
        scale = 1.0
        for wanted, limit in zip((left, right), self._wheel_limits, strict=True):
            if limit is not None and abs(wanted) > limit:
                scale = min(scale, limit / abs(wanted))
        self._sent, self._sent_ns = (linear * scale, angular * scale), now
        return _counts(left * scale, self._wheel_limits[0]), _counts(
            right * scale, self._wheel_limits[1]
        )


def _braked(wanted: float, sent: float, rate: float, dt_s: float) -> float:
    """``wanted``, except that a speed falls (towards zero, or through it) by at most
    ``rate * dt_s`` from ``sent``; rising is the safety filter's business."""
    if sent == 0.0 or (wanted * sent > 0.0 and abs(wanted) >= abs(sent)):
        return wanted
    step = rate * dt_s
    return min(max(wanted, sent - step), sent + step)


def _counts(value: float, limit: float | None) -> int:
    """A velocity target in increments/s, within a drive's limit after rounding."""
    counts = saturate_int32(round(value))
    if limit is not None:
        bound = math.floor(limit)
        counts = min(max(counts, -bound), bound)
    return counts


__all__ = [
    "CanBaseConfig",
    "CanBaseDriver",
    "CanCounters",
    "RingConfig",
    "WheelConfig",
    "integrate_wheels",
]
