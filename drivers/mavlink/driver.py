"""The MAVLink driver: nfdrive as the onboard (companion) controller of an autopilot rover.

Speaks MAVLink 2 through pymavlink (see :mod:`nfdrive.drivers.mavlink._pymavlink` for the
process-wide settings that implies) to ArduPilot Rover (GUIDED) or PX4 (OFFBOARD). What each
autopilot does with what we send was read in its source; the rules and where they come from are
in :mod:`nfdrive.drivers.mavlink.protocol` and in the emulator that follows them,
:mod:`nfdrive.sim.emulators.autopilot`.

Lifecycle, on top of :class:`~nfdrive.drivers.base.Driver`:

``configure``
    Open the connection; start the receive thread and the 1 Hz HEARTBEAT (MAV_TYPE_ONBOARD_
    CONTROLLER, MAV_AUTOPILOT_INVALID); wait up to ``connect_timeout_s`` for the configured
    target's heartbeat and recognise ArduPilot or PX4; ask with SET_MESSAGE_INTERVAL for
    LOCAL_POSITION_NED and ATTITUDE at ``stream_rate_hz``, HEARTBEAT at ``heartbeat_rate_hz``
    (so a pilot's mode change shows within a tenth of a second where the autopilot allows it),
    GPS_GLOBAL_ORIGIN and the range messages of ``ranges``. A refused request is fatal only for
    a stream that is the only source of something the controller needs (the pose, the only
    range message, the origin when ``require_origin``), else a warning naming the message and
    the autopilot's MAV_RESULT (ArduPilot answers MAV_RESULT_FAILED for OBSTACLE_DISTANCE: it
    consumes that message and has no stream of it; PX4 for HEARTBEAT, whose rate is fixed).
    Then wait up to ``init_timeout_s``, with a progress line every few seconds, for the
    autopilot to finish initialising, for its EKF origin and for the first pose and ranges.
``activate``
    Stream zero set-points from here on (PX4 accepts OFFBOARD and arming in it only while
    set-points arrive, and leaves OFFBOARD when they pause for COM_OF_LOSS_T); for PX4 wait
    ``px4_prestream_s`` first; switch to GUIDED / OFFBOARD only if ``set_mode``, arm only if
    ``arm`` (else the vehicle must be in that mode and armed already), each confirmed by a
    heartbeat. The zero stream goes on until the loop's first ``write``.
``write``
    One SET_POSITION_TARGET_LOCAL_NED per loop tick (:func:`~nfdrive.drivers.mavlink.protocol.
    rover_setpoint`): MAV_FRAME_BODY_NED with ``vx`` the signed forward speed for ArduPilot,
    whose direction of travel is the sign of ``vx``; for PX4 a BODY_NED velocity along the course
    to steer, or a position hold to stop.
``read``
    The newest pose (LOCAL_POSITION_NED plus ATTITUDE, mapped to the world as documented in
    :mod:`~nfdrive.drivers.mavlink.protocol`) and a scan of the newest OBSTACLE_DISTANCE and/or
    the DISTANCE_SENSOR readings younger than ``max_range_age_s``, each reading as a sector of
    its angular width. Stamps are receive times on ``time.monotonic_ns``: this driver runs on
    the real-time clock only. With ``ranges = "none"`` the scan comes from a range source beside
    the driver (``[driver] ranges``, :mod:`nfdrive.drivers.ranges`).
``deactivate``
    Zero set-points; the mode and arming are left to the pilot.

Authority: while it commands, the driver watches every heartbeat. A mode other than GUIDED /
OFFBOARD, a disarm or a failsafe (the autopilot's own, e.g. PX4's offboard loss) is a loss of
authority: a few zero set-points go out at once (ArduPilot keeps its last GUIDED target through a
disarm, so a quick re-arm would drive on it), then nothing (PX4: zero set-points, so that its
offboard-loss failsafe can clear), and :meth:`authority_lost` tells the service, which stops and
faults; motion needs ``cmd/reset`` and ``cmd/resume``. nfdrive never changes the mode back by
itself.

Faults (the set-points stop, the driver moves to FAULT with the reason, the loop's next call
raises it): no heartbeat for ``heartbeat_timeout_s``; pose or ranges older than
``max_pose_age_s`` / ``max_range_age_s``; an autopilot reboot (its boot time goes back); an EKF
origin that moved by more than ``origin_tolerance_m`` (the local frame, hence every world pose,
moved with it), or that is not the configured ``origin_lat_deg``/``origin_lon_deg``; a vehicle
that does not obey (``obey_window_s``: commanded forward, measured much less or backwards).
Start-up failures are :class:`~nfdrive.errors.DriverInitializationError` (``nfdrive`` exits 2
with one line). ``cmd/reset`` runs :meth:`_reset`: the whole start-up again, keeping the EKF
origin seen first, so a reboot that moved it is refused with the distance it moved.

Routing: only messages from ``target_system`` *and* ``target_component`` are used, others are
counted in ``foreign_messages``. On ``udpin`` the driver learns the autopilot's address from its
first heartbeat and sends to that address only (pymavlink's ``udpin`` answers every address that
ever wrote to the port); the target's ids from another address are counted and dropped.
Packets that do not parse are counted in ``bad_packets``, values out of range in
``malformed_messages``; neither stops the driver. All counters are in :meth:`diagnostics`.
"""

from __future__ import annotations

import collections
import contextlib
import dataclasses
import enum
import functools
import logging
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np

from nfdrive.drivers.base import DriverContext, PlanarDriver
from nfdrive.drivers.mavlink._pymavlink import DIALECT_NAME, mavlink, mavutil
from nfdrive.drivers.mavlink.protocol import (
    MODE_FLAG_CUSTOM_MODE_ENABLED,
    MODE_FLAG_SAFETY_ARMED,
    STARTING_STATES,
    DistanceReading,
    GeoOrigin,
    LocalOrigin,
    MavAutopilot,
    MavCmd,
    MavResult,
    MavState,
    MavType,
    MsgId,
    Px4MainMode,
    RoverMode,
    SectorRanges,
    Setpoint,
    decode_distance_sensor,
    decode_obstacle_distance,
    mode_name,
    px4_main_mode,
    result_name,
    rover_setpoint,
    state_name,
)
from nfdrive.errors import (
    DriverError,
    DriverInitializationError,
    DriverOperationError,
    DriverTimeoutError,
)
from nfdrive.interfaces import (
    PlanarObservation,
    RangeScan,
    RobotSpec,
    VelocityCommand,
    require,
)

log = logging.getLogger(__name__)


class AutopilotKind(enum.Enum):
    """Which autopilot the driver expects (``auto``: whichever answers)."""

    AUTO = "auto"
    ARDUPILOT = "ardupilot"
    PX4 = "px4"


class RangeMessages(enum.Enum):
    """Which MAVLink messages make up the scan (``none``: a range source beside the driver)."""

    OBSTACLE_DISTANCE = "obstacle_distance"
    DISTANCE_SENSOR = "distance_sensor"
    BOTH = "both"
    NONE = "none"


_CONNECTION_PREFIXES = ("udpin:", "udpout:", "tcp:", "tcpin:", "/dev/", "COM")


def _host_port_or_device(connection: str) -> bool:
    if connection.startswith(("/dev/", "COM")):
        return True
    _, _, address = connection.partition(":")
    host, _, port = address.rpartition(":")
    return bool(host) and port.isdigit() and 0 < int(port) < 65536


@dataclass(frozen=True, slots=True)
class MavlinkConfig:
    """Options of ``[driver.mavlink]``."""

    #: pymavlink connection string: ``udpin:HOST:PORT`` (listen; the autopilot sends here),
    #: ``udpout:``, ``tcp:``, ``tcpin:``, or a serial device (``/dev/ttyACM0``, with ``baud``).
    #: The default and every test stay on 127.0.0.1; a companion computer on a vehicle network
    #: names its own interface here.
    connection: str = "udpin:127.0.0.1:14550"
    baud: int = 115200
    #: Our own ids: by convention the vehicle's system id and MAV_COMP_ID_ONBOARD_COMPUTER.
    source_system: int = 1
    source_component: int = 191
    #: The autopilot we talk to; every other system and component is ignored.
    target_system: int = 1
    target_component: int = 1
    autopilot: AutopilotKind = AutopilotKind.AUTO
    #: Switch to GUIDED / OFFBOARD ourselves (else the vehicle must be in it already).
    set_mode: bool = True
    #: Arm ourselves (else the vehicle must be armed already, by the pilot).
    arm: bool = False
    ranges: RangeMessages = RangeMessages.DISTANCE_SENSOR
    #: The angular width of a DISTANCE_SENSOR reading whose horizontal_fov is 0 (ArduPilot sends
    #: 0; its proximity sectors are 45 degrees wide).
    distance_sensor_width_deg: float = 45.0
    #: Rate asked for LOCAL_POSITION_NED, ATTITUDE and the range messages.
    stream_rate_hz: float = 50.0
    #: Rate asked for HEARTBEAT, so that pilot actions show quickly (0: do not ask).
    heartbeat_rate_hz: float = 10.0
    #: How long configure waits for the autopilot's first heartbeat.
    connect_timeout_s: float = 10.0
    #: How long configure then waits for the autopilot to initialise, for its EKF origin and
    #: for the first pose and ranges (a progress line every few seconds meanwhile).
    init_timeout_s: float = 60.0
    #: Wait for GPS_GLOBAL_ORIGIN at start-up and watch it (a moved origin faults).
    require_origin: bool = True
    #: An origin that moved further than this is a fault.
    origin_tolerance_m: float = 0.5
    #: The EKF origin the world frame belongs to (None: whatever the autopilot has at start).
    origin_lat_deg: float | None = None
    origin_lon_deg: float | None = None
    #: No heartbeat from the autopilot for this long is a fault.
    heartbeat_timeout_s: float = 2.0
    #: Wait for each COMMAND_ACK this long, and send a command this many times.
    command_timeout_s: float = 1.0
    command_attempts: int = 3
    max_pose_age_s: float = 0.5
    max_range_age_s: float = 0.5
    #: Zero set-points per second while the loop does not command (activation).
    idle_setpoint_hz: float = 10.0
    #: PX4 accepts OFFBOARD only after set-points have been streaming for a while.
    px4_prestream_s: float = 1.0
    #: PX4 steers along the velocity: the course is the heading plus yaw rate times this
    #: (1 / the controller's heading_gain_per_s makes it the field's selected direction).
    px4_course_lookahead_s: float = 0.5
    #: PX4 cannot turn on a zero velocity: turning in place creeps at this speed.
    px4_turn_speed_mps: float = 0.05
    #: The vehicle's COM_OF_LOSS_T, to name an offboard loss when our stream paused that long.
    px4_offboard_loss_s: float = 1.0
    #: "Vehicle does not obey": over this window of sustained forward commands of at least
    #: ``obey_min_speed_mps``, a measured forward speed below ``obey_ratio`` times the
    #: commanded one (or backwards) is a fault (0: no check).
    obey_window_s: float = 2.0
    obey_min_speed_mps: float = 0.5
    obey_ratio: float = 0.2
    #: Where the autopilot's local NED origin sits in the world frame.
    origin_x_m: float = 0.0
    origin_y_m: float = 0.0
    origin_yaw_rad: float = 0.0

    def __post_init__(self) -> None:
        require(
            self.connection.startswith(_CONNECTION_PREFIXES)
            and _host_port_or_device(self.connection),
            "connection",
            "udpin:/udpout:/tcp:/tcpin:HOST:PORT or a serial device path",
            self.connection,
        )
        require(self.baud > 0, "baud", "a positive integer", self.baud)
        for name in ("source_system", "target_system"):
            value = getattr(self, name)
            require(1 <= value <= 255, name, "a system id in 1..255", value)
        for name in ("source_component", "target_component"):
            value = getattr(self, name)
            require(1 <= value <= 255, name, "a component id in 1..255", value)
        for name in ("stream_rate_hz", "idle_setpoint_hz"):
            value = getattr(self, name)
            require(0.0 < value <= 1000.0, name, "a rate in (0, 1000] Hz", value)
        require(
            0.0 <= self.heartbeat_rate_hz <= 100.0,
            "heartbeat_rate_hz",
            "a rate in [0, 100] Hz",
            self.heartbeat_rate_hz,
        )
        for name in (
            "connect_timeout_s",
            "init_timeout_s",
            "heartbeat_timeout_s",
            "command_timeout_s",
            "max_pose_age_s",
            "max_range_age_s",
            "px4_offboard_loss_s",
            "origin_tolerance_m",
        ):
            value = getattr(self, name)
            require(0.0 < value < math.inf, name, "a positive finite number", value)
        require(
            self.heartbeat_timeout_s > 1.0,
            "heartbeat_timeout_s",
            "more than 1 s (heartbeats come at 1 Hz)",
            self.heartbeat_timeout_s,
        )
        require(
            1 <= self.command_attempts <= 10,
            "command_attempts",
            "an integer in 1..10",
            self.command_attempts,
        )
        for name in (
            "px4_prestream_s",
            "px4_course_lookahead_s",
            "px4_turn_speed_mps",
            "obey_window_s",
            "obey_min_speed_mps",
        ):
            value = getattr(self, name)
            require(0.0 <= value < math.inf, name, "a finite number >= 0", value)
        require(0.0 <= self.obey_ratio < 1.0, "obey_ratio", "a share in [0, 1)", self.obey_ratio)
        require(
            0.0 < self.distance_sensor_width_deg <= 360.0,
            "distance_sensor_width_deg",
            "an angle in (0, 360]",
            self.distance_sensor_width_deg,
        )
        require(
            (self.origin_lat_deg is None) == (self.origin_lon_deg is None),
            "origin_lon_deg",
            "given together with origin_lat_deg",
            self.origin_lon_deg,
        )
        if self.origin_lat_deg is not None:
            require(
                -90.0 <= self.origin_lat_deg <= 90.0,
                "origin_lat_deg",
                "a latitude in [-90, 90]",
                self.origin_lat_deg,
            )
        for name in ("origin_x_m", "origin_y_m", "origin_yaw_rad"):
            value = getattr(self, name)
            require(math.isfinite(value), name, "a finite number", value)

    @property
    def expected_origin(self) -> GeoOrigin | None:
        """The configured EKF origin, if any."""
        if self.origin_lat_deg is None or self.origin_lon_deg is None:
            return None
        return GeoOrigin(round(self.origin_lat_deg * 1e7), round(self.origin_lon_deg * 1e7), 0)


@dataclass(slots=True)
class MavlinkStats:
    """What the link has seen; a snapshot is returned by :attr:`MavlinkDriver.stats`."""

    messages: int = 0
    #: Bytes that did not parse into a message: garbage, truncated frames, bad CRC.
    bad_packets: int = 0
    #: Messages from a system or component other than the target.
    foreign_messages: int = 0
    #: Messages with the target's ids from an address other than the target's (``udpin``).
    foreign_address: int = 0
    #: Messages from the target with values out of range; dropped.
    malformed_messages: int = 0
    #: OBSTACLE_DISTANCE elements above max_distance + 1 that are not UINT16_MAX.
    invalid_sectors: int = 0
    setpoints_sent: int = 0
    #: Datagrams not sent because the autopilot's address was not known yet (``udpin``).
    unsent_no_peer: int = 0
    heartbeats_sent: int = 0
    heartbeat_losses: int = 0
    #: Heartbeats that came back after a loss (counted only; nothing resumes).
    heartbeat_recoveries: int = 0
    commands_sent: int = 0
    commands_accepted: int = 0
    commands_refused: int = 0
    commands_unanswered: int = 0
    refused_streams: int = 0
    authority_losses: int = 0
    reboots: int = 0


@dataclass(slots=True)
class _Link:
    """State shared between the receive thread and the loop, under ``_data_lock``."""

    autopilot: MavAutopilot | None = None
    heartbeat_ns: int | None = None
    custom_mode: int = 0
    armed: bool = False
    system_status: int = MavState.UNINIT
    lost: bool = False
    position: tuple[float, float] | None = None
    velocity: tuple[float, float] = (0.0, 0.0)
    position_ns: int = 0
    yaw_ned_rad: float | None = None
    attitude_ns: int = 0
    boot_ms: int | None = None
    origin: GeoOrigin | None = None
    sectors: SectorRanges | None = None
    sectors_ns: int = 0
    readings: dict[tuple[int, int, int], tuple[DistanceReading, int]] = field(default_factory=dict)
    readings_ns: int = 0
    acks: dict[int, int] = field(default_factory=dict)


class _PeerUdp(mavutil.mavudp):  # type: ignore[misc]  # pymavlink is untyped
    """``udpin`` that answers one peer: the address the autopilot's heartbeat came from.

    pymavlink's own ``udpin`` sends every packet to every address that ever wrote to the port.
    Here each datagram's source is kept (:attr:`last_source`) and nothing is sent until
    :attr:`peer` is set.
    """

    def __init__(self, address: str, *, source_system: int, source_component: int) -> None:
        super().__init__(
            address, input=True, source_system=source_system, source_component=source_component
        )
        self.peer: tuple[str, int] | None = None
        self.last_source: tuple[str, int] | None = None
        self.unsent = 0

    def recv(self, n: int | None = None) -> bytes:
        try:
            data, source = self.port.recvfrom(65535)
        except (BlockingIOError, InterruptedError, ConnectionRefusedError):
            return b""
        self.last_source = source
        return bytes(data)

    def write(self, buf: bytes) -> None:
        peer = self.peer
        if peer is None:
            self.unsent += 1
            return
        # A closed peer port (ICMP refused) is noticed by the heartbeat watch.
        with contextlib.suppress(ConnectionRefusedError):
            self.port.sendto(buf, peer)


def _open_connection(cfg: MavlinkConfig) -> Any:
    if cfg.connection.startswith("udpin:"):
        return _PeerUdp(
            cfg.connection.removeprefix("udpin:"),
            source_system=cfg.source_system,
            source_component=cfg.source_component,
        )
    return mavutil.mavlink_connection(
        cfg.connection,
        baud=cfg.baud,
        source_system=cfg.source_system,
        source_component=cfg.source_component,
        dialect=DIALECT_NAME,
        robust_parsing=True,
    )


class MavlinkDriver(PlanarDriver):
    """nfdrive as a MAVLink onboard controller of an ArduPilot Rover or PX4 rover."""

    name = "mavlink"
    Config: ClassVar[type[MavlinkConfig]] = MavlinkConfig

    #: Heartbeat period (MAVLink's convention for every component).
    HEARTBEAT_PERIOD_S: ClassVar[float] = 1.0
    #: How often the watchdog thread checks the autopilot's heartbeat (and streams zeros).
    WATCHDOG_PERIOD_S: ClassVar[float] = 0.05
    #: Zero set-points sent when the link or authority is lost or the driver deactivates.
    STOP_SETPOINTS: ClassVar[int] = 3
    #: The receive thread's poll timeout, which bounds how fast close() returns.
    RECV_TIMEOUT_S: ClassVar[float] = 0.05
    #: A boot time this much below the last one seen is a reboot (UDP reorders little).
    REBOOT_BACKSTEP_MS: ClassVar[int] = 1000
    #: Start-up progress: the first line after a wait this long, then one at most this often.
    PROGRESS_FIRST_S: ClassVar[float] = 1.0
    PROGRESS_PERIOD_S: ClassVar[float] = 2.0
    #: The GPS_GLOBAL_ORIGIN rate asked for.
    ORIGIN_RATE_HZ: ClassVar[float] = 1.0

    def __init__(self, config: MavlinkConfig, robot: RobotSpec) -> None:
        super().__init__(config, robot)
        self.config: MavlinkConfig = config
        #: Set by :class:`~nfdrive.drivers.ranges.RangeComposedDriver`: a range source beside
        #: this driver provides the scan.
        self.external_ranges = False
        self._origin = LocalOrigin(config.origin_x_m, config.origin_y_m, config.origin_yaw_rad)
        self._conn: Any = None
        self._send_lock = threading.Lock()
        # Re-entrant (Condition's default RLock): handlers read properties that lock too.
        self._data_lock = threading.Condition()
        self._link = _Link()
        self._stats = MavlinkStats()
        self._stopping = threading.Event()
        self._threads: list[threading.Thread] = []
        #: Activated and not stopped by a fault: the loop's commands are ours to send.
        self._active = False
        #: Why the vehicle took the commands away (None: it takes ours), and the same reason
        #: until the service has been told (authority_lost()).
        self._withdrawn: str | None = None
        self._unreported_loss: str | None = None
        #: Zero set-points from the watchdog thread (activation, until the loop writes).
        self._zero_fill = False
        #: The first EKF origin seen (kept across resets: a moved one is refused).
        self._origin_ref: GeoOrigin | None = config.expected_origin
        self._last_setpoint_ns: int | None = None
        self._max_setpoint_gap_ns = 0
        self._obey: collections.deque[tuple[int, float, float]] = collections.deque()
        #: Running sums of the commanded and measured speeds in ``_obey``.
        self._obey_sums = [0.0, 0.0]
        self._last_linear = 0.0
        self._start_ns = time.monotonic_ns()

    #: ArduPilot Rover stops 3 s after the last set-point (``Rover/mode_guided.cpp``); PX4 leaves
    #: OFFBOARD when set-points come at 2 Hz or less (PX4's Offboard mode documentation, and
    #: COM_OF_LOSS_T): one set-point goes out per loop tick.
    ARDUPILOT_SETPOINT_TIMEOUT_S: ClassVar[float] = 3.0
    PX4_MIN_SETPOINT_HZ: ClassVar[float] = 2.0

    @classmethod
    def check_config(cls, options: Any, context: DriverContext) -> None:
        """The loop, which sends one set-point per tick, must be fast enough for the autopilot:
        above 2 Hz and faster than ``px4_offboard_loss_s`` for PX4, faster than 3 s for
        ArduPilot (``auto``: both)."""
        period_s = context.period_s
        px4 = options.autopilot in (AutopilotKind.PX4, AutopilotKind.AUTO)
        if period_s >= cls.ARDUPILOT_SETPOINT_TIMEOUT_S:
            raise context.refuse(
                "connection",
                "a loop faster than ArduPilot's 3 s set-point timeout (service.rate_hz)",
                f"a period of {period_s:g} s",
            )
        if px4 and period_s >= min(1.0 / cls.PX4_MIN_SETPOINT_HZ, options.px4_offboard_loss_s):
            raise context.refuse(
                "px4_offboard_loss_s",
                "set-points faster than 2 Hz and than COM_OF_LOSS_T for PX4 (one per loop "
                "tick: raise service.rate_hz)",
                f"a loop period of {period_s:g} s against {options.px4_offboard_loss_s:g} s",
            )

    @classmethod
    def describe(cls, options: Any) -> tuple[str, ...]:
        """The link, the autopilot, its own set-point timeout and our heartbeat watch."""
        link = f"MAVLink 2 on {options.connection}"
        if options.connection.startswith(("/dev/", "COM")):  # a serial device
            link += f" at {options.baud} baud"
        mode = "switches to GUIDED / OFFBOARD" if options.set_mode else "needs GUIDED / OFFBOARD"
        arms = "arms the vehicle" if options.arm else "needs the pilot to arm"
        return (
            f"{link}, autopilot {options.autopilot.name.lower()} (system "
            f"{options.target_system}, component {options.target_component}); {mode} itself, "
            f"{arms}",
            f"no autopilot heartbeat for {options.heartbeat_timeout_s:g} s is a fault that "
            f"stops the robot; a pose older than {options.max_pose_age_s:g} s or ranges older "
            f"than {options.max_range_age_s:g} s are stale",
            f"without our set-points ArduPilot Rover stops after "
            f"{cls.ARDUPILOT_SETPOINT_TIMEOUT_S:g} s (GUIDED); PX4 takes its offboard-loss "
            f"failsafe after COM_OF_LOSS_T ({options.px4_offboard_loss_s:g} s configured here)",
        )

    # -- what the link knows ------------------------------------------------------------------
    @property
    def stats(self) -> MavlinkStats:
        """A snapshot of the link counters."""
        with self._data_lock:
            return dataclasses.replace(self._stats)

    @property
    def autopilot(self) -> MavAutopilot | None:
        """The autopilot recognised from its heartbeat (None before the first one)."""
        with self._data_lock:
            return self._link.autopilot

    @property
    def commanding(self) -> bool:
        """Whether the loop's set-points go out (active, no fault, authority held)."""
        with self._data_lock:
            return self._active and self._withdrawn is None

    @property
    def mode(self) -> str:
        """The autopilot's mode as its last heartbeat reported it."""
        with self._data_lock:
            link = self._link
            if link.autopilot is None:
                return "unknown"
            return mode_name(link.autopilot, link.custom_mode)

    @property
    def origin(self) -> GeoOrigin | None:
        """The EKF origin the world frame is tied to (the first one seen, or the configured)."""
        with self._data_lock:
            return self._origin_ref

    def diagnostics(self) -> dict[str, int | float | str]:
        """The link counters, the autopilot's mode and state."""
        with self._data_lock:
            out: dict[str, int | float | str] = dataclasses.asdict(self._stats)
            out["mode"] = self.mode
            out["armed"] = int(self._link.armed)
            out["system_status"] = state_name(self._link.system_status)
        return out

    def authority_lost(self) -> str | None:
        """Why the vehicle does not take our set-points now, or took them away since the last
        call (then said once even if the pilot has handed back already)."""
        with self._data_lock:
            reported, self._unreported_loss = self._unreported_loss, None
            if reported is not None:
                return reported
            if self._withdrawn is not None and self._vehicle_ours():
                # Handed back: the service holds the robot at zero until cmd/reset + resume.
                self._withdrawn = None
            return self._withdrawn

    # -- lifecycle hooks ------------------------------------------------------------------------
    def _configure(self) -> None:
        try:
            self._start_link()
        except (DriverTimeoutError, DriverOperationError) as exc:
            # A start-up that cannot complete is one line and exit 2, never a traceback.
            raise DriverInitializationError(str(exc)) from None

    def _reset(self) -> None:
        """After a fault: the whole start-up again on a fresh link; the EKF origin seen first is
        kept, so a reboot that moved it is refused."""
        self._close_link()
        with self._lock:
            self._fault = None
        with self._data_lock:
            self._link = _Link()
            self._withdrawn = self._unreported_loss = None
            self._obey.clear()
            self._obey_sums = [0.0, 0.0]
        self._configure()

    def _activate(self) -> None:
        try:
            self._take_control()
        except (DriverTimeoutError, DriverOperationError) as exc:
            raise DriverInitializationError(str(exc)) from None
        finally:
            with self._data_lock:
                if not self._active:
                    self._zero_fill = False

    def _deactivate(self) -> None:
        self._stop_commanding()

    def _close(self) -> None:
        with self._data_lock:
            self._active = False
            self._zero_fill = False
        self._close_link()

    # -- start-up ---------------------------------------------------------------------------------
    def _start_link(self) -> None:
        cfg = self.config
        try:
            self._conn = _open_connection(cfg)
        except (OSError, ValueError) as exc:
            raise DriverInitializationError(
                f"driver {self.name!r}: cannot open {cfg.connection}: {exc}"
            ) from None
        self._stopping = threading.Event()
        self._start_thread("mavlink-rx", self._receive_loop)
        self._start_thread("mavlink-heartbeat", self._heartbeat_loop)
        target = f"{cfg.target_system}/{cfg.target_component}"
        self._wait_ready(
            lambda: [] if self._link.autopilot is not None else [f"no heartbeat from {target}"],
            cfg.connect_timeout_s,
            f"autopilot {target} on {cfg.connection}",
        )
        autopilot = self._link.autopilot
        expected = {
            AutopilotKind.ARDUPILOT: MavAutopilot.ARDUPILOTMEGA,
            AutopilotKind.PX4: MavAutopilot.PX4,
        }.get(cfg.autopilot)
        if expected is not None and autopilot is not expected:
            raise DriverInitializationError(
                f"driver {self.name!r}: autopilot = {cfg.autopilot.value!r} but system "
                f"{cfg.target_system} identifies as {autopilot.name if autopilot else None}"
            )
        if cfg.ranges is RangeMessages.NONE and not self.external_ranges:
            raise DriverInitializationError(
                f"driver {self.name!r}: ranges = 'none' but no range source beside the driver: "
                "the vehicle would drive blind (name one in [driver] ranges)"
            )
        self._request_streams()
        self._wait_ready(self._not_ready, cfg.init_timeout_s, f"autopilot {target}")

    def _request_streams(self) -> None:
        cfg = self.config
        self._request_stream(MsgId.LOCAL_POSITION_NED, cfg.stream_rate_hz, "the pose")
        self._request_stream(MsgId.ATTITUDE, cfg.stream_rate_hz, "the pose")
        if cfg.heartbeat_rate_hz > 0.0:
            self._request_stream(
                MsgId.HEARTBEAT,
                cfg.heartbeat_rate_hz,
                None,
                "pilot mode changes show only at the autopilot's own heartbeat rate",
            )
        self._request_stream(
            MsgId.GPS_GLOBAL_ORIGIN,
            self.ORIGIN_RATE_HZ,
            "the EKF origin (require_origin = true)" if cfg.require_origin else None,
            "a moved EKF origin is seen only at start-up",
        )
        ranges = {
            RangeMessages.OBSTACLE_DISTANCE: [MsgId.OBSTACLE_DISTANCE],
            RangeMessages.DISTANCE_SENSOR: [MsgId.DISTANCE_SENSOR],
            RangeMessages.BOTH: [MsgId.OBSTACLE_DISTANCE, MsgId.DISTANCE_SENSOR],
            RangeMessages.NONE: [],
        }[cfg.ranges]
        granted = [
            msg_id
            for msg_id in ranges
            if self._request_stream(
                msg_id,
                cfg.stream_rate_hz,
                None if len(ranges) > 1 or self.external_ranges else "the ranges",
                "ranges from the other sources only",
            )
        ]
        if ranges and not granted and not self.external_ranges:
            raise DriverInitializationError(
                f"driver {self.name!r}: the autopilot streams none of "
                f"{', '.join(m.name for m in ranges)}: no ranges for the controller"
            )

    def _request_stream(
        self, msg_id: MsgId, rate_hz: float, needed_for: str | None, without: str = ""
    ) -> bool:
        """SET_MESSAGE_INTERVAL; a refusal is fatal when the stream is the only source of
        ``needed_for``, else a warning saying what is missing without it."""
        interval_us = round(1e6 / rate_hz)
        what = f"SET_MESSAGE_INTERVAL {msg_id.name} ({int(msg_id)}) at {rate_hz:g} Hz"
        result = self._command_result(
            MavCmd.SET_MESSAGE_INTERVAL, (float(msg_id), float(interval_us)), what
        )
        if result == MavResult.ACCEPTED:
            return True
        with self._data_lock:
            self._stats.refused_streams += 1
        answer = "no COMMAND_ACK" if result is None else f"refused: {result_name(result)}"
        if needed_for is not None:
            raise DriverInitializationError(
                f"driver {self.name!r}: {what}: {answer}; it is the only source of {needed_for}"
            )
        self._warn(f"{what}: {answer}; going on without it ({without})")
        return False

    def _not_ready(self) -> list[str]:
        """What start-up still waits for (under the data lock)."""
        cfg = self.config
        link = self._link
        missing = []
        initialising = link.system_status in STARTING_STATES or (
            link.autopilot is MavAutopilot.ARDUPILOTMEGA
            and link.custom_mode == RoverMode.INITIALISING
        )
        if initialising:
            missing.append(
                f"the autopilot is initialising ({self.mode}, {state_name(link.system_status)})"
            )
        if cfg.require_origin and link.origin is None:
            missing.append("no EKF origin yet (GPS_GLOBAL_ORIGIN)")
        if link.position is None or link.yaw_ned_rad is None:
            missing.append("no LOCAL_POSITION_NED and ATTITUDE yet")
        if self._uses_mavlink_ranges() and self._ranges_stamp() is None:
            missing.append(f"no {cfg.ranges.value} ranges yet")
        return missing

    def _wait_ready(self, missing: Callable[[], list[str]], timeout_s: float, what: str) -> None:
        """Wait until ``missing()`` is empty, with progress lines (PROGRESS_FIRST_S, then every
        PROGRESS_PERIOD_S); a timeout names what is still missing."""
        start_ns = time.monotonic_ns()
        deadline_ns = start_ns + round(timeout_s * 1e9)
        next_progress_ns = start_ns + round(self.PROGRESS_FIRST_S * 1e9)
        with self._data_lock:
            while True:
                self.check()
                waiting = missing()
                if not waiting:
                    return
                now_ns = time.monotonic_ns()
                if now_ns >= deadline_ns:
                    raise DriverInitializationError(
                        f"driver {self.name!r}: {what}: not ready within {timeout_s:g} s: "
                        + "; ".join(waiting)
                    )
                if now_ns >= next_progress_ns:
                    next_progress_ns += round(self.PROGRESS_PERIOD_S * 1e9)
                    log.warning(
                        "nfdrive: %s: waiting for %s: %s (%.0f s of %g s)",
                        self.name,
                        what,
                        "; ".join(waiting),
                        (now_ns - start_ns) / 1e9,
                        timeout_s,
                    )
                self._data_lock.wait(min((deadline_ns - now_ns) / 1e9, 0.1))

    def _take_control(self) -> None:
        cfg = self.config
        with self._data_lock:
            autopilot = self._link.autopilot
            in_mode = self._in_offboard_mode()
            armed = self._link.armed
            self._zero_fill = True  # from before the mode request until the loop writes
        if not in_mode:
            if not cfg.set_mode:
                raise DriverInitializationError(
                    f"driver {self.name!r}: the vehicle is in {self.mode}, not "
                    f"{self._offboard_name()}, and set_mode is false: switch it by RC or GCS"
                )
            params: tuple[float, ...]
            if autopilot is MavAutopilot.PX4:
                if self._stopping.wait(cfg.px4_prestream_s):
                    return
                params = (float(MODE_FLAG_CUSTOM_MODE_ENABLED), float(Px4MainMode.OFFBOARD), 0.0)
            else:
                params = (float(MODE_FLAG_CUSTOM_MODE_ENABLED), float(RoverMode.GUIDED))
            self._command(MavCmd.DO_SET_MODE, params, f"switch to {self._offboard_name()}")
            self._wait_ready(
                lambda: [] if self._in_offboard_mode() else [f"the heartbeat reports {self.mode}"],
                self._confirm_timeout_s(),
                f"the mode switch to {self._offboard_name()} (accepted)",
            )
        if not armed:
            if not cfg.arm:
                raise DriverInitializationError(
                    f"driver {self.name!r}: the vehicle is disarmed and arm is false: "
                    "arm it by RC or GCS first"
                )
            self._command(MavCmd.COMPONENT_ARM_DISARM, (1.0,), "arm")
            self._wait_ready(
                lambda: [] if self._link.armed else ["the heartbeat reports disarmed"],
                self._confirm_timeout_s(),
                "arming (accepted)",
            )
        with self._data_lock:
            if not self._vehicle_ours():
                raise DriverInitializationError(
                    f"driver {self.name!r}: the vehicle left {self._offboard_name()} or "
                    f"disarmed during start-up ({self.mode}, armed {self._link.armed})"
                )
            self._active = True
            self._withdrawn = self._unreported_loss = None

    # -- cyclic I/O ---------------------------------------------------------------------------
    def _write(self, command: VelocityCommand) -> None:
        linear, angular = command.linear_mps, command.angular_radps
        with self._data_lock:
            if not (self._active and self._withdrawn is None):
                # A fault or a loss of authority stopped us between the base's check and here.
                return
            self._zero_fill = False
            self._last_linear = linear
            setpoint = self._setpoint(linear, angular)
        self._send_setpoint(setpoint)

    def _read(self, now_ns: int) -> PlanarObservation:
        cfg = self.config
        mono_ns = time.monotonic_ns()
        with self._data_lock:
            link = self._link
            position, yaw = link.position, link.yaw_ned_rad
            velocity = link.velocity
            pose_ns = min(link.position_ns, link.attitude_ns)
            sectors, sectors_ns = link.sectors, link.sectors_ns
            readings = list(link.readings.values())
            sending = self._active and self._withdrawn is None
            linear = self._last_linear
        if position is None or yaw is None:
            raise DriverOperationError(f"driver {self.name!r}: no pose yet")
        pose_age_s = (mono_ns - pose_ns) / 1e9
        if pose_age_s > cfg.max_pose_age_s:
            self._stop_commanding()
            raise DriverTimeoutError(
                f"driver {self.name!r}: stale pose: LOCAL_POSITION_NED/ATTITUDE "
                f"{pose_age_s:.3f} s old (limit {cfg.max_pose_age_s} s)"
            )
        if sending:
            forward = velocity[0] * math.cos(yaw) + velocity[1] * math.sin(yaw)
            self._check_obeys(mono_ns, linear, forward)
        pose = self._origin.to_world(position[0], position[1], yaw)
        scan = self._scan(sectors, sectors_ns, readings, mono_ns, pose_ns)
        return PlanarObservation(stamp_ns=now_ns, pose=pose, pose_stamp_ns=pose_ns, scan=scan)

    def _check_obeys(self, mono_ns: int, commanded_mps: float, measured_mps: float) -> None:
        """Commanded forward over a whole window, measured much less or backwards: a fault."""
        cfg = self.config
        if cfg.obey_window_s <= 0.0:
            return
        window = self._obey
        if commanded_mps < cfg.obey_min_speed_mps:
            window.clear()
            self._obey_sums = [0.0, 0.0]
            return
        sums = self._obey_sums
        window.append((mono_ns, commanded_mps, measured_mps))
        sums[0] += commanded_mps
        sums[1] += measured_mps
        window_ns = round(cfg.obey_window_s * 1e9)
        while mono_ns - window[0][0] > window_ns:
            _, c, m = window.popleft()
            sums[0] -= c
            sums[1] -= m
        if len(window) < 2 or mono_ns - window[0][0] < 0.95 * window_ns:
            return
        commanded, measured = sums[0] / len(window), sums[1] / len(window)
        if measured >= cfg.obey_ratio * commanded:
            return
        window.clear()
        self._obey_sums = [0.0, 0.0]
        self._stop_commanding()
        direction = "backwards" if measured < 0.0 else "forward"
        raise DriverOperationError(
            f"driver {self.name!r}: the vehicle does not obey: commanded {commanded:.2f} m/s "
            f"forward for {cfg.obey_window_s:g} s, it moved {abs(measured):.2f} m/s {direction} "
            f"(limit {cfg.obey_ratio:g} x commanded; check WP_SPEED/the frame/the wheels)"
        )

    # -- scan assembly ------------------------------------------------------------------------
    def _uses_mavlink_ranges(self) -> bool:
        return self.config.ranges is not RangeMessages.NONE

    def _scan(
        self,
        sectors: SectorRanges | None,
        sectors_ns: int,
        readings: list[tuple[DistanceReading, int]],
        mono_ns: int,
        pose_ns: int,
    ) -> RangeScan:
        cfg = self.config
        if not self._uses_mavlink_ranges():
            empty = np.zeros(0)
            empty.setflags(write=False)
            return RangeScan(pose_ns, empty, empty, 0.0)
        limit_ns = round(cfg.max_range_age_s * 1e9)
        use_sectors = cfg.ranges in (RangeMessages.OBSTACLE_DISTANCE, RangeMessages.BOTH)
        use_readings = cfg.ranges in (RangeMessages.DISTANCE_SENSOR, RangeMessages.BOTH)
        fresh = [(r, ns) for r, ns in readings if mono_ns - ns <= limit_ns] if use_readings else []
        stamps = []
        if use_sectors and sectors is not None:
            stamps.append(sectors_ns)
        if fresh:
            stamps.append(max(ns for _, ns in fresh))
        stamp_ns = min(stamps) if stamps else None
        if stamp_ns is None or mono_ns - stamp_ns > limit_ns:
            age = "none received" if stamp_ns is None else f"{(mono_ns - stamp_ns) / 1e9:.3f} s old"
            self._stop_commanding()
            raise DriverTimeoutError(
                f"driver {self.name!r}: stale ranges: {cfg.ranges.value} {age} "
                f"(limit {cfg.max_range_age_s} s)"
            )
        angles: list[Any] = []
        ranges: list[Any] = []
        widths: list[Any] = []
        range_max, range_min = 0.0, math.inf
        if use_sectors and sectors is not None and mono_ns - sectors_ns <= limit_ns:
            angles.append(sectors.angles_rad)
            ranges.append(sectors.ranges_m)
            widths.append(sectors.widths_rad)
            range_max, range_min = sectors.range_max_m, sectors.range_min_m
        if fresh:
            angles.append(np.array([r.angle_rad for r, _ in fresh]))
            ranges.append(np.array([r.range_m for r, _ in fresh]))
            widths.append(np.array([r.width_rad for r, _ in fresh]))
            range_max = max(range_max, max(r.range_max_m for r, _ in fresh))
            range_min = min(range_min, min(r.range_min_m for r, _ in fresh))
        arrays = [np.concatenate(parts) for parts in (angles, ranges, widths)]
        for array in arrays:
            array.setflags(write=False)
        return RangeScan(
            stamp_ns=stamp_ns,
            angles_rad=arrays[0],
            ranges_m=arrays[1],
            range_max_m=range_max,
            range_min_m=0.0 if not math.isfinite(range_min) else range_min,
            widths_rad=arrays[2],
        )

    def _ranges_stamp(self) -> int | None:
        link = self._link
        stamps = []
        ranges = self.config.ranges
        if ranges in (RangeMessages.OBSTACLE_DISTANCE, RangeMessages.BOTH) and link.sectors:
            stamps.append(link.sectors_ns)
        if ranges in (RangeMessages.DISTANCE_SENSOR, RangeMessages.BOTH) and link.readings:
            stamps.append(link.readings_ns)
        return max(stamps) if stamps else None

    # -- receive thread -----------------------------------------------------------------------
    def _receive_loop(self) -> None:
        conn = self._conn
        while not self._stopping.is_set():
            try:
                if not conn.select(self.RECV_TIMEOUT_S):
                    continue
                data = conn.recv()
            except OSError as exc:
                self._lose(DriverOperationError(f"driver {self.name!r}: link error: {exc}"))
                return
            if not data:
                continue
            source = getattr(conn, "last_source", None)
            now_ns = time.monotonic_ns()
            try:
                messages = conn.mav.parse_buffer(bytes(data)) or []
            except (mavlink.MAVLinkError, ValueError, IndexError, KeyError, TypeError):
                # pymavlink raises these for frames it cannot unpack even in robust mode.
                with self._data_lock:
                    self._stats.bad_packets += 1
                continue
            for msg in messages:
                self._handle(msg, source, now_ns)

    def _handle(self, msg: Any, source: tuple[str, int] | None, now_ns: int) -> None:
        kind = msg.get_type()
        cfg = self.config
        loss: DriverError | None = None
        withdrawn = False
        with self._data_lock:
            stats = self._stats
            if kind == "BAD_DATA":
                stats.bad_packets += 1
                return
            stats.messages += 1
            if (msg.get_srcSystem(), msg.get_srcComponent()) != (
                cfg.target_system,
                cfg.target_component,
            ):
                stats.foreign_messages += 1
                return
            peer = getattr(self._conn, "peer", None)
            if source is not None and peer is not None and source != peer:
                stats.foreign_address += 1
                return
            handler = self._HANDLERS.get(kind)
            if handler is None:
                return
            if kind == "HEARTBEAT" and source is not None and peer is None:
                self._conn.peer = source
            try:
                outcome = handler(self, msg, now_ns)
            except ValueError:
                stats.malformed_messages += 1
                return
            if isinstance(outcome, DriverError):
                loss = outcome
            elif outcome is True:
                withdrawn = True
            self._data_lock.notify_all()
        # Sending outside the data lock (the loop takes the send lock, then the data lock).
        if loss is not None:
            self._lose(loss)
        elif withdrawn:
            self._send_stop()

    def _on_heartbeat(self, msg: Any, now_ns: int) -> bool:
        try:
            autopilot = MavAutopilot(msg.autopilot)
        except ValueError:
            raise ValueError(f"autopilot {msg.autopilot}") from None
        if autopilot not in (MavAutopilot.ARDUPILOTMEGA, MavAutopilot.PX4):
            raise ValueError(f"autopilot {autopilot.name}")
        link = self._link
        link.autopilot = autopilot
        link.heartbeat_ns = now_ns
        link.custom_mode = int(msg.custom_mode)
        link.armed = bool(msg.base_mode & MODE_FLAG_SAFETY_ARMED)
        link.system_status = int(msg.system_status)
        if link.lost:
            link.lost = False
            self._stats.heartbeat_recoveries += 1
        if self._active and self._withdrawn is None and not self._vehicle_ours():
            reason = self._loss_reason(now_ns)
            self._withdrawn = self._unreported_loss = reason
            self._stats.authority_losses += 1
            # PX4 holds in its offboard-loss failsafe until set-points come again, then returns
            # to the mode the pilot chose (failsafe.cpp: the user's intended mode is kept): zero
            # set-points let it, and are ignored in any other mode. ArduPilot gets nothing.
            self._zero_fill = autopilot is MavAutopilot.PX4
            return True
        return False

    def _loss_reason(self, now_ns: int) -> str:
        """Why the vehicle is no longer ours, as precisely as the heartbeat and our own stream
        tell (PX4 raises MAV_STATE_CRITICAL with a failsafe, HEARTBEAT.hpp)."""
        link = self._link
        what = "disarmed" if not link.armed else f"switched to {self.mode}"
        state = state_name(link.system_status)
        tail = "stopped commanding (cmd/reset, then cmd/resume, to go on)"
        if link.system_status == MavState.CRITICAL:
            if link.autopilot is MavAutopilot.PX4:
                last = self._last_setpoint_ns
                gap_s = max(self._max_setpoint_gap_ns, 0 if last is None else now_ns - last) / 1e9
                cause = (
                    f"our set-points paused {gap_s:.2f} s"
                    if gap_s >= 0.8 * self.config.px4_offboard_loss_s
                    else "no set-point reached it"
                )
                return (
                    f"PX4's offboard-loss failsafe: the vehicle {what} (heartbeat {state}): "
                    f"{cause} within COM_OF_LOSS_T; {tail}"
                )
            return f"a failsafe of the autopilot: the vehicle {what} (heartbeat {state}); {tail}"
        return f"the pilot {what}; {tail}"

    def _on_command_ack(self, msg: Any, now_ns: int) -> None:
        cfg = self.config
        if msg.target_system not in (0, cfg.source_system) or msg.target_component not in (
            0,
            cfg.source_component,
        ):
            self._stats.foreign_messages += 1
            return
        self._link.acks[int(msg.command)] = int(msg.result)

    def _boot_time(self, boot_ms: int) -> DriverError | None:
        """A boot time that went back: the autopilot rebooted."""
        link = self._link
        last = link.boot_ms
        link.boot_ms = boot_ms if last is None else max(last, boot_ms)
        if last is not None and boot_ms + self.REBOOT_BACKSTEP_MS < last:
            self._stats.reboots += 1
            link.boot_ms = boot_ms
            return DriverOperationError(
                f"driver {self.name!r}: the autopilot rebooted (boot time went back from "
                f"{last / 1e3:.1f} s to {boot_ms / 1e3:.1f} s): stopped commanding"
            )
        return None

    def _on_local_position(self, msg: Any, now_ns: int) -> DriverError | None:
        north, east = float(msg.x), float(msg.y)
        vn, ve = float(msg.vx), float(msg.vy)
        if not all(math.isfinite(v) for v in (north, east, vn, ve)):
            raise ValueError("LOCAL_POSITION_NED: non-finite position or velocity")
        rebooted = self._boot_time(int(msg.time_boot_ms))
        self._link.position = (north, east)
        self._link.velocity = (vn, ve)
        self._link.position_ns = now_ns
        return rebooted

    def _on_attitude(self, msg: Any, now_ns: int) -> DriverError | None:
        yaw = float(msg.yaw)
        if not (math.isfinite(yaw) and abs(yaw) <= 2.0 * math.pi):
            raise ValueError(f"ATTITUDE: yaw {yaw} outside [-2 pi, 2 pi]")
        rebooted = self._boot_time(int(msg.time_boot_ms))
        self._link.yaw_ned_rad = yaw
        self._link.attitude_ns = now_ns
        return rebooted

    def _on_origin(self, msg: Any, now_ns: int) -> DriverError | None:
        lat, lon = int(msg.latitude), int(msg.longitude)
        if not (-900_000_000 <= lat <= 900_000_000 and -1_800_000_000 <= lon <= 1_800_000_000):
            raise ValueError(f"GPS_GLOBAL_ORIGIN: latitude {lat} / longitude {lon} out of range")
        origin = GeoOrigin(lat, lon, int(msg.altitude))
        self._link.origin = origin
        reference = self._origin_ref
        if reference is None:
            self._origin_ref = origin
            return None
        moved = reference.distance_m(origin)
        if moved <= self.config.origin_tolerance_m:
            return None
        return DriverOperationError(
            f"driver {self.name!r}: the EKF origin moved by {moved:.2f} m, from {reference} to "
            f"{origin}: every pose is off by as much (an autopilot reboot or EKF reset?); "
            "stopped commanding (restart nfdrive once the world frame fits the new origin)"
        )

    def _on_obstacle_distance(self, msg: Any, now_ns: int) -> None:
        yaw = self._link.yaw_ned_rad
        sectors = decode_obstacle_distance(
            msg.distances,
            increment_deg=int(msg.increment),
            increment_f_deg=float(msg.increment_f),
            angle_offset_deg=float(msg.angle_offset),
            min_distance_cm=int(msg.min_distance),
            max_distance_cm=int(msg.max_distance),
            frame=int(msg.frame),
            vehicle_yaw_ned_rad=math.nan if yaw is None else yaw,
        )
        self._stats.invalid_sectors += sectors.invalid
        if sectors.angles_rad.size == 0:
            # Every sector unknown: no range data, so it does not refresh the stamp.
            return
        self._link.sectors = sectors
        self._link.sectors_ns = now_ns

    def _on_distance_sensor(self, msg: Any, now_ns: int) -> None:
        reading = decode_distance_sensor(
            current_cm=int(msg.current_distance),
            min_cm=int(msg.min_distance),
            max_cm=int(msg.max_distance),
            orientation=int(msg.orientation),
            horizontal_fov_rad=float(msg.horizontal_fov),
            default_width_rad=math.radians(self.config.distance_sensor_width_deg),
        )
        if reading is None:
            return
        key = (msg.get_srcComponent(), int(msg.id), int(msg.orientation))
        self._link.readings[key] = (reading, now_ns)
        self._link.readings_ns = now_ns

    _HANDLERS: ClassVar[dict[str, Callable[[MavlinkDriver, Any, int], Any]]] = {
        "HEARTBEAT": _on_heartbeat,
        "COMMAND_ACK": _on_command_ack,
        "LOCAL_POSITION_NED": _on_local_position,
        "ATTITUDE": _on_attitude,
        "GPS_GLOBAL_ORIGIN": _on_origin,
        "OBSTACLE_DISTANCE": _on_obstacle_distance,
        "DISTANCE_SENSOR": _on_distance_sensor,
    }

    # -- heartbeat, watchdog and zero-stream thread --------------------------------------------
    def _heartbeat_loop(self) -> None:
        cfg = self.config
        now_ns = time.monotonic_ns()
        next_beat_ns = next_zero_ns = now_ns
        timeout_ns = round(cfg.heartbeat_timeout_s * 1e9)
        zero_period_ns = round(1e9 / cfg.idle_setpoint_hz)
        while not self._stopping.is_set():
            now_ns = time.monotonic_ns()
            if now_ns >= next_beat_ns:
                next_beat_ns = max(next_beat_ns + round(self.HEARTBEAT_PERIOD_S * 1e9), now_ns)
                self._send(
                    lambda mav: mav.heartbeat_send(
                        MavType.ONBOARD_CONTROLLER,
                        MavAutopilot.INVALID,
                        0,
                        0,
                        MavState.ACTIVE,
                    )
                )
                with self._data_lock:
                    self._stats.heartbeats_sent += 1
            with self._data_lock:
                last = self._link.heartbeat_ns
                lost = last is not None and not self._link.lost and now_ns - last > timeout_ns
                if lost:
                    self._link.lost = True
                    self._stats.heartbeat_losses += 1
                zero = self._zero_fill and now_ns >= next_zero_ns
                setpoint = self._setpoint(0.0, 0.0) if zero else None
            if lost and last is not None:
                self._lose(
                    DriverTimeoutError(
                        f"driver {self.name!r}: no heartbeat from autopilot "
                        f"{cfg.target_system} for {(now_ns - last) / 1e9:.2f} s "
                        f"(limit {cfg.heartbeat_timeout_s} s): stopped commanding"
                    )
                )
            if setpoint is not None:
                next_zero_ns = max(next_zero_ns + zero_period_ns, now_ns)
                self._send_setpoint(setpoint)
            self._stopping.wait(self.WATCHDOG_PERIOD_S)

    def _lose(self, exc: DriverError) -> None:
        """The link (or the frame) failed: zero set-points if we were commanding, the fault."""
        self._stop_commanding()
        self._report_fault(exc)

    def _stop_commanding(self) -> None:
        with self._data_lock:
            was_sending = self._active and self._withdrawn is None
            self._active = False
            self._zero_fill = False
        if was_sending:
            self._send_stop()

    # -- sending ------------------------------------------------------------------------------
    def _send(self, fn: Callable[[Any], None]) -> None:
        conn = self._conn
        if conn is None:
            return
        with self._send_lock:
            try:
                fn(conn.mav)
            except OSError as exc:
                self._report_fault(
                    DriverOperationError(f"driver {self.name!r}: cannot send: {exc}")
                )
        unsent = getattr(conn, "unsent", None)
        if unsent is not None:
            with self._data_lock:
                self._stats.unsent_no_peer = unsent

    def _setpoint(self, linear_mps: float, angular_radps: float) -> Setpoint:
        """The set-point of a command for this autopilot (under the data lock)."""
        cfg = self.config
        link = self._link
        autopilot = link.autopilot if link.autopilot is not None else MavAutopilot.ARDUPILOTMEGA
        return rover_setpoint(
            autopilot,
            linear_mps,
            angular_radps,
            course_lookahead_s=cfg.px4_course_lookahead_s,
            turn_speed_mps=cfg.px4_turn_speed_mps,
            hold_ned_m=link.position,
        )

    def _send_setpoint(self, sp: Setpoint) -> None:
        cfg = self.config
        boot_ms = ((time.monotonic_ns() - self._start_ns) // 1_000_000) & 0xFFFFFFFF
        self._send(
            lambda mav: mav.set_position_target_local_ned_send(
                boot_ms,
                cfg.target_system,
                cfg.target_component,
                sp.frame,
                sp.type_mask,
                sp.x_m,
                sp.y_m,
                0.0,
                sp.vx_mps,
                sp.vy_mps,
                0.0,
                0.0,
                0.0,
                0.0,
                0.0,
                sp.yaw_rate_radps,
            )
        )
        now_ns = time.monotonic_ns()
        with self._data_lock:
            self._stats.setpoints_sent += 1
            last = self._last_setpoint_ns
            if last is not None:
                # The longest recent pause of our stream (what PX4's offboard loss sees), kept
                # for as long as it lasted: a 1.5 s pause is still known 1.5 s later.
                gap = now_ns - last
                self._max_setpoint_gap_ns = max(gap, self._max_setpoint_gap_ns - gap, 0)
            self._last_setpoint_ns = now_ns

    def _send_stop(self) -> None:
        for _ in range(self.STOP_SETPOINTS):
            with self._data_lock:
                setpoint = self._setpoint(0.0, 0.0)
            self._send_setpoint(setpoint)

    def _command_result(self, command: MavCmd, params: tuple[float, ...], what: str) -> int | None:
        """COMMAND_LONG with retries until its COMMAND_ACK: the MAV_RESULT, or None."""
        cfg = self.config
        padded = (*params, *([0.0] * (7 - len(params))))
        for attempt in range(cfg.command_attempts):
            with self._data_lock:
                self._link.acks.pop(int(command), None)
                self._stats.commands_sent += 1
            self._send(
                functools.partial(
                    _command_long, cfg.target_system, cfg.target_component, command, attempt, padded
                )
            )
            deadline_ns = time.monotonic_ns() + round(cfg.command_timeout_s * 1e9)
            result = self._await_ack(int(command), deadline_ns)
            if result is None:
                continue
            with self._data_lock:
                if result == MavResult.ACCEPTED:
                    self._stats.commands_accepted += 1
                else:
                    self._stats.commands_refused += 1
            return result
        with self._data_lock:
            self._stats.commands_unanswered += 1
        log.debug("%s: no COMMAND_ACK", what)
        return None

    def _command(self, command: MavCmd, params: tuple[float, ...], what: str) -> None:
        """A command that must be accepted: a refusal or silence raises, naming the result."""
        cfg = self.config
        result = self._command_result(command, params, what)
        if result is None:
            raise DriverInitializationError(
                f"driver {self.name!r}: {what}: no COMMAND_ACK after {cfg.command_attempts} "
                f"attempts of {cfg.command_timeout_s} s"
            )
        if result != MavResult.ACCEPTED:
            raise DriverInitializationError(
                f"driver {self.name!r}: {what}: refused by the autopilot: {result_name(result)}"
            )

    def _await_ack(self, command: int, deadline_ns: int) -> int | None:
        with self._data_lock:
            while True:
                result = self._link.acks.get(command)
                if result is not None and result != MavResult.IN_PROGRESS:
                    return result
                remaining = (deadline_ns - time.monotonic_ns()) / 1e9
                if remaining <= 0.0 or self._stopping.is_set():
                    return None
                self._data_lock.wait(remaining)

    # -- helpers ------------------------------------------------------------------------------
    def _start_thread(self, name: str, target: Callable[[], None]) -> None:
        thread = threading.Thread(target=target, name=name, daemon=True)
        self._threads.append(thread)
        thread.start()

    def _close_link(self) -> None:
        self._stopping.set()
        for thread in self._threads:
            thread.join(timeout=2.0)
        self._threads.clear()
        conn, self._conn = self._conn, None
        if conn is not None:
            conn.close()

    def _confirm_timeout_s(self) -> float:
        """How long an accepted mode or arming change may take to show in a heartbeat: the
        autopilot's heartbeats may be up to ``heartbeat_timeout_s`` apart."""
        cfg = self.config
        return cfg.heartbeat_timeout_s + cfg.command_timeout_s

    def _in_offboard_mode(self) -> bool:
        link = self._link
        if link.autopilot is MavAutopilot.PX4:
            return px4_main_mode(link.custom_mode) == Px4MainMode.OFFBOARD
        return link.custom_mode == RoverMode.GUIDED

    def _vehicle_ours(self) -> bool:
        """In GUIDED / OFFBOARD, armed, heartbeat alive (under the data lock)."""
        link = self._link
        return self._in_offboard_mode() and link.armed and not link.lost

    def _offboard_name(self) -> str:
        return "OFFBOARD" if self._link.autopilot is MavAutopilot.PX4 else "GUIDED"


def _command_long(
    system: int,
    component: int,
    command: int,
    confirmation: int,
    params: tuple[float, ...],
    mav: Any,
) -> None:
    mav.command_long_send(system, component, command, confirmation, *params)
