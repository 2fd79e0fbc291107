"""An emulated rover autopilot speaking MAVLink 2 over UDP on 127.0.0.1, fed by the 2-D simulator.

Run it as its own process::

    python -m nfdrive.sim.emulators.autopilot --port 14550 --arena configs/arenas/paper_fig2.toml \
        [--identity ardupilot|px4] [--control-port N] [--radius 2.0] [--range 50.0] ...

It sends to ``udpout:127.0.0.1:PORT`` (the companion listens there with ``udpin``, as with
ArduPilot SITL's ``--out``) as system ``--system`` (1), component 1.

It follows the real autopilots, not nfdrive: every rule below was read in the autopilot's own
source, and a comment at the code that applies it names the file and function.

ArduPilot Rover (``--identity ardupilot``):

* SET_POSITION_TARGET_LOCAL_NED (``Rover/GCS_Mavlink.cpp``, ``handle_set_position_target_
  local_ned``): dropped unless in GUIDED, without an EKF origin, in a frame other than
  LOCAL_NED, LOCAL_OFFSET_NED, BODY_NED, BODY_OFFSET_NED, or without the acceleration bits set
  to ignore; the speed is ``norm(vx, vy)`` capped at WP_SPEED (``--wp-speed``); with a yaw
  rate the *direction of travel is the sign of vx in every frame*, so a LOCAL_NED velocity
  pointing south drives backwards; without yaw or yaw rate it steers to the velocity's heading.
  A disarm keeps the target (the handler does not look at arming), so a re-arm within the
  timeout drives on it;
* ``Rover/mode_guided.cpp``, ``ModeGuided::update``: no new set-point for 3 s (``--guided-
  timeout``) stops the rover, which stays in GUIDED; ``ModeGuided::_enter``: entering GUIDED
  starts stopped;
* ``Rover/mode.cpp``, ``Mode::enter``: armed, a mode that needs a position (GUIDED) is refused
  without one; disarmed, every mode is allowed. A refused mode is MAV_RESULT_FAILED
  (``GCS_Common.cpp``, ``_set_mode_common``); so is a refused arming (INITIALISING, no position
  in GUIDED, ``--refuse-arm``);
* streams (``GCS_Common.cpp``): SET_MESSAGE_INTERVAL is MAV_RESULT_FAILED for a message with no
  ``ap_message`` (``mavlink_id_to_ap_message_id``; OBSTACLE_DISTANCE has none: ArduPilot consumes
  it and never sends it); HEARTBEAT's rate can be set. LOCAL_POSITION_NED needs the EKF origin
  (``send_local_position``); the 8 proximity sectors go out as DISTANCE_SENSOR, id 10 + sector,
  orientation YAW_0 .. YAW_315, horizontal_fov 0 (``send_proximity``); streams start at 1 Hz
  (the SRx defaults, ``Rover/GCS_Mavlink.cpp``) and GPS_GLOBAL_ORIGIN only on request;
* HEARTBEAT system_status (``Rover/GCS_Mavlink.cpp``, ``vehicle_system_status``): CALIBRATING
  while INITIALISING (``--init``), STANDBY in HOLD, CRITICAL in a failsafe, else ACTIVE.

PX4 (``--identity px4``):

* SET_POSITION_TARGET_LOCAL_NED (``src/modules/mavlink/mavlink_receiver.cpp``, ``handle_
  message_set_position_target_local_ned``): LOCAL_NED and BODY_NED only, BODY_NED velocity
  rotated into NED by the attitude; every valid set-point is the offboard "signal"
  (``offboard_control_mode``) whatever the mode, and is used only in OFFBOARD;
* the differential rover (``src/modules/rover_differential/.../DifferentialOffboardMode.cpp``,
  ``offboardControl``): a velocity is speed ``norm(v)`` and yaw set-point ``atan2(vy, vx)``
  (the yaw rate is not used); a position is driven to;
* the signal is lost when older than COM_OF_LOSS_T, ``--offboard-timeout`` (1 s default,
  ``commander_params.c``; ``HealthAndArmingChecks/checks/offboardCheck.cpp``);
* modes (``src/modules/commander/UserModeIntention.cpp``, ``change``): disarmed, any mode is
  taken; armed, OFFBOARD needs the signal, else MAV_RESULT_TEMPORARILY_REJECTED (``Commander.
  cpp``, DO_SET_MODE); arming in OFFBOARD without the signal is refused ("No offboard signal",
  ``checks/modeCheck.cpp``) with MAV_RESULT_TEMPORARILY_REJECTED;
* failsafe (``failsafe/failsafe.cpp``, ``checkModeFallback``; ``failsafe/framework.cpp``,
  ``getSelectedAction``: only when armed): armed in OFFBOARD with the signal lost the vehicle
  holds (COM_OBL_RC_ACT = Hold) until the signal returns; HEARTBEAT then says MAV_STATE_CRITICAL
  (``streams/HEARTBEAT.hpp``), STANDBY when disarmed;
* SET_MESSAGE_INTERVAL for HEARTBEAT fails (``MavlinkReceiver::set_message_interval``);
  OBSTACLE_DISTANCE is streamed with ``increment`` 0 and ``increment_f`` (``streams/OBSTACLE_
  DISTANCE.hpp``); DISTANCE_SENSOR with ``horizontal_fov`` filled in (``streams/DISTANCE_
  SENSOR.hpp``).

Both: commands and set-points for another system or component are ignored (0 is everyone's);
every command is answered with COMMAND_ACK to its sender; unknown commands are
MAV_RESULT_UNSUPPORTED. The world frame maps to NED as in :mod:`nfdrive.drivers.mavlink.protocol`
(north = world x, east = -world y, the local origin at the world's origin until a reboot moves
it). The rover is a disk of ``--radius``: touching an obstacle stops it for good (``collided``).

Test hooks: a JSON control channel on ``udp 127.0.0.1:--control-port``. Send one JSON object
per datagram, get one JSON object back::

    {"cmd": "status"}                 pose, mode, armed, collided, set-point counts, ...
    {"cmd": "silent", "on": true}     send nothing and ignore everything received (counted)
    {"cmd": "mode", "mode": "MANUAL"} the pilot switches mode (Rover or PX4 main-mode names)
    {"cmd": "mode_pulse", "mode": "HOLD", "seconds": 0.4}
                                      right after the next heartbeat the pilot flicks the mode
                                      switch to MODE and back after SECONDS
    {"cmd": "arm"} / {"cmd": "disarm"}
    {"cmd": "reboot", "north_m": 2.0, "east_m": 1.0}
                                      reboot: boot time from 0, disarmed, INITIALISING for
                                      --init, streams back to their defaults, the EKF origin
                                      moved by the given offset
    {"cmd": "drop_setpoints", "seconds": 1.5}
                                      set-points do not arrive for that long (a lossy link)
    {"cmd": "stall", "on": true}      the vehicle takes commands but does not move
    {"cmd": "foreign"}                messages from system 2 (HEARTBEAT in MANUAL, a far pose,
                                      a refusing COMMAND_ACK addressed to the companion) and a
                                      far pose from system 1 component 2
    {"cmd": "garbage"}                random bytes, a truncated frame, a bad CRC, and
                                      out-of-range values (NaN pose, yaw 100 rad, increment 0,
                                      min > max) from the autopilot's own ids
    {"cmd": "quit"}

SIGTERM and SIGINT end it cleanly. It prints ``ready`` on stdout once its sockets are open.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import select
import signal
import socket
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from nfdrive.drivers.mavlink._pymavlink import DIALECT_NAME, mavlink, mavutil
from nfdrive.drivers.mavlink.protocol import (
    IGNORE_ACCELERATION,
    IGNORE_POSITION,
    IGNORE_VELOCITY,
    IGNORE_YAW,
    IGNORE_YAW_RATE,
    MODE_FLAG_CUSTOM_MODE_ENABLED,
    MODE_FLAG_SAFETY_ARMED,
    OBSTACLE_SECTORS,
    PROXIMITY_SECTORS,
    PROXIMITY_SENSOR_ID_START,
    PX4_SUB_MODE_AUTO_LOITER,
    GeoOrigin,
    LocalOrigin,
    MavAutopilot,
    MavCmd,
    MavFrame,
    MavResult,
    MavState,
    MavType,
    MsgId,
    Px4MainMode,
    RoverMode,
    mode_name,
    px4_custom_mode,
    px4_main_mode,
)
from nfdrive.errors import ConfigError
from nfdrive.geometry import integrate_unicycle, wrap_angle
from nfdrive.sim.arena import load_arena, split_arena_ref
from nfdrive.sim.sensor import RangeSensor

#: ArduPilot Rover: frames handle_set_position_target_local_ned accepts.
_ARDUPILOT_FRAMES = {
    MavFrame.LOCAL_NED,
    MavFrame.LOCAL_OFFSET_NED,
    MavFrame.BODY_NED,
    MavFrame.BODY_OFFSET_NED,
}
#: PX4: frames handle_message_set_position_target_local_ned accepts.
_PX4_FRAMES = {MavFrame.LOCAL_NED, MavFrame.BODY_NED}
_BODY_FRAMES = {MavFrame.BODY_NED, MavFrame.BODY_OFFSET_NED}
#: ArduPilot's mavlink_id_to_ap_message_id (GCS_Common.cpp), the part this emulator streams or
#: knows: these may be given an interval; anything else is MAV_RESULT_FAILED.
_ARDUPILOT_STREAMABLE = {
    MsgId.HEARTBEAT,
    MsgId.ATTITUDE,
    MsgId.LOCAL_POSITION_NED,
    MsgId.GPS_GLOBAL_ORIGIN,
    MsgId.DISTANCE_SENSOR,
}
#: PX4's streams (src/modules/mavlink/streams/) this emulator has; HEARTBEAT is fixed-rate.
_PX4_STREAMABLE = {
    MsgId.ATTITUDE,
    MsgId.LOCAL_POSITION_NED,
    MsgId.GPS_GLOBAL_ORIGIN,
    MsgId.DISTANCE_SENSOR,
    MsgId.OBSTACLE_DISTANCE,
}
_SECTOR_DEG = 5
_BEAMS = 360
_MIN_DISTANCE_CM = 20
#: Steering gain toward a heading set-point (ArduPilot without yaw rate, PX4's yaw control), 1/s.
_HEADING_GAIN = 2.0
#: PX4 rover: a position set-point counts as reached within this distance, m.
_PX4_ACCEPTANCE_M = 0.5
#: Where the emulated vehicle is on the earth (only GPS_GLOBAL_ORIGIN shows it).
_HOME = GeoOrigin(latitude_e7=481_000_000, longitude_e7=115_000_000, altitude_mm=520_000)


@dataclass
class Options:
    """Command-line options of the emulator."""

    port: int
    arena: Path
    arena_index: int | None = None
    control_port: int = 0
    identity: str = "ardupilot"
    system: int = 1
    component: int = 1
    radius_m: float = 2.0
    range_m: float = 50.0
    #: The vehicle's own speed and turn-rate limits.
    max_speed_mps: float = 20.0
    max_turn_radps: float = 4.0
    #: ArduPilot's WP_SPEED, the cap on a GUIDED velocity set-point (0: max_speed_mps).
    wp_speed_mps: float = 0.0
    physics_hz: float = 100.0
    guided_timeout_s: float = 3.0
    offboard_timeout_s: float = 1.0
    default_interval_s: float = 1.0
    #: Time spent initialising after boot (ArduPilot: mode INITIALISING).
    init_s: float = 0.0
    #: Time after boot until the EKF has an origin.
    origin_delay_s: float = 0.0
    start_mode: str = "MANUAL"
    armed: bool = False
    refuse_arm: bool = False
    refuse_mode: bool = False


@dataclass
class Counters:
    """What the emulator has received, for the tests."""

    setpoints: int = 0
    nonzero_setpoints: int = 0
    ignored_setpoints: int = 0
    received_while_silent: int = 0
    setpoints_while_silent: int = 0
    companion_heartbeats: int = 0
    commands: list[str] = field(default_factory=list)
    frames: dict[int, int] = field(default_factory=dict)
    last_setpoint_mono_s: float | None = None
    failsafes: int = 0


@dataclass
class _Target:
    """What the vehicle is told to do by the companion."""

    #: ArduPilot: signed speed and counter-clockwise turn rate, or a heading to steer to.
    speed_mps: float = 0.0
    turn_ccw_radps: float = 0.0
    heading_ned_rad: float | None = None
    #: PX4: a local position to drive to.
    position_ned_m: tuple[float, float] | None = None


class EmulatedAutopilot:
    """The autopilot: a MAVLink endpoint over a simulated rover."""

    def __init__(self, options: Options) -> None:
        self.options = options
        self.arena = load_arena(options.arena, options.arena_index)
        self.px4 = options.identity == "px4"
        self.identity = MavAutopilot.PX4 if self.px4 else MavAutopilot.ARDUPILOTMEGA
        self.pose = self.arena.start
        self.origin = LocalOrigin()
        self.geo_origin = _HOME
        self.motion = (0.0, 0.0)
        self.armed = options.armed
        self.collided = False
        self.silent = False
        self.stalled = False
        self.running = True
        self.counters = Counters()
        self.sensor = RangeSensor(beams=_BEAMS, fov_rad=2 * math.pi, range_max_m=options.range_m)
        # Sector i is centred i * 5 degrees clockwise of the front; it takes the nearest of the
        # 1-degree beams within +-2 degrees of its centre (beam k looks at -pi + k degrees).
        centre_ccw = -np.arange(OBSTACLE_SECTORS) * _SECTOR_DEG
        self.sector_beams = np.mod(centre_ccw[:, None] + np.arange(-2, 3)[None, :] + 180, 360)
        # Proximity sector k of 8 is centred 45 k degrees clockwise, 45 degrees wide.
        dirs = -np.arange(PROXIMITY_SECTORS) * 45
        self.proximity_beams = np.mod(dirs[:, None] + np.arange(-22, 23)[None, :] + 180, 360)
        self.conn: Any = mavutil.mavlink_connection(
            f"udpout:127.0.0.1:{options.port}",
            source_system=options.system,
            source_component=options.component,
            dialect=DIALECT_NAME,
        )
        self.control: socket.socket | None = None
        if options.control_port:
            self.control = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            self.control.bind(("127.0.0.1", options.control_port))
        self._boot(time.monotonic_ns(), self._mode_number(options.start_mode))

    def _boot(self, now_ns: int, mode: int) -> None:
        """Power-up state (also after a reboot)."""
        opts = self.options
        self.boot_ns = now_ns
        self.init_until_ns = now_ns + round(opts.init_s * 1e9)
        self.origin_at_ns = now_ns + round(opts.origin_delay_s * 1e9)
        self.after_init_mode = mode
        if not self.px4 and opts.init_s > 0.0:
            self.custom_mode = int(RoverMode.INITIALISING)
        else:
            self.custom_mode = mode
        self.failsafe = False
        self.target: _Target | None = None
        self.last_setpoint_ns: int | None = None
        self.drop_until_ns = 0
        self.pulse: tuple[int, float] | None = None
        self.pulse_restore: tuple[int, int] | None = None
        default = opts.default_interval_s
        # Stock stream rates: 1 Hz (SRx_POSITION, SRx_EXTRA1, SRx_EXTRA3 on ArduPilot); the
        # origin only on request; OBSTACLE_DISTANCE from PX4 only.
        self.intervals_s: dict[int, float | None] = {
            MsgId.HEARTBEAT: 1.0,
            MsgId.LOCAL_POSITION_NED: default,
            MsgId.ATTITUDE: default,
            MsgId.GPS_GLOBAL_ORIGIN: None,
            MsgId.DISTANCE_SENSOR: None,
            MsgId.OBSTACLE_DISTANCE: None,
        }
        self.next_send_ns: dict[int, int] = dict.fromkeys(self.intervals_s, now_ns)

    def close(self) -> None:
        """Close both sockets."""
        self.conn.close()
        if self.control is not None:
            self.control.close()

    # -- modes --------------------------------------------------------------------------------
    def _mode_number(self, name: str) -> int:
        key = name.upper()
        if self.px4:
            if key == "HOLD":
                return px4_custom_mode(Px4MainMode.AUTO, PX4_SUB_MODE_AUTO_LOITER)
            return px4_custom_mode(Px4MainMode[key])
        return int(RoverMode[key])

    @property
    def reported_mode(self) -> int:
        """The mode in the heartbeat: PX4 shows HOLD while its failsafe holds."""
        if self.px4 and self.failsafe:
            return px4_custom_mode(Px4MainMode.AUTO, PX4_SUB_MODE_AUTO_LOITER)
        return self.custom_mode

    @property
    def guided(self) -> bool:
        """Whether set-points are obeyed in the current mode (GUIDED / OFFBOARD)."""
        if self.px4:
            return px4_main_mode(self.custom_mode) == Px4MainMode.OFFBOARD and not self.failsafe
        return self.custom_mode == RoverMode.GUIDED

    @property
    def initialising(self) -> bool:
        """Still starting up."""
        return time.monotonic_ns() < self.init_until_ns

    @property
    def has_origin(self) -> bool:
        """Whether the EKF has an origin (and so a local position)."""
        return time.monotonic_ns() >= self.origin_at_ns

    def _offboard_signal(self, now_ns: int) -> bool:
        """PX4's offboard signal: a set-point within COM_OF_LOSS_T (offboardCheck.cpp)."""
        last = self.last_setpoint_ns
        return last is not None and now_ns - last <= self.options.offboard_timeout_s * 1e9

    def _set_mode(self, custom_mode: int) -> None:
        was_guided = self.guided
        self.custom_mode = custom_mode
        if self.guided and not was_guided:
            # ArduPilot's ModeGuided::_enter: start stopped at the stopping point.
            self.target = None

    def _try_mode(self, custom_mode: int) -> MavResult:
        if self.options.refuse_mode or self.initialising:
            return MavResult.FAILED if not self.px4 else MavResult.TEMPORARILY_REJECTED
        if self.px4:
            if px4_main_mode(custom_mode) not in {int(m) for m in Px4MainMode}:
                return MavResult.DENIED
            offboard = px4_main_mode(custom_mode) == Px4MainMode.OFFBOARD
            # UserModeIntention::change: any mode while disarmed; armed, OFFBOARD only with the
            # offboard signal (Commander.cpp answers TEMPORARILY_REJECTED).
            if offboard and self.armed and not self._offboard_signal(time.monotonic_ns()):
                return MavResult.TEMPORARILY_REJECTED
        else:
            if custom_mode not in {int(m) for m in RoverMode}:
                # _set_mode_common: set_mode() failed.
                return MavResult.FAILED
            # Mode::enter: armed, a mode that needs a position is refused without one.
            if custom_mode == RoverMode.GUIDED and self.armed and not self.has_origin:
                return MavResult.FAILED
        self._set_mode(custom_mode)
        return MavResult.ACCEPTED

    def _try_arm(self, arm: bool) -> MavResult:
        if not arm:
            self.armed = False
            return MavResult.ACCEPTED
        if self.px4:
            offboard = px4_main_mode(self.custom_mode) == Px4MainMode.OFFBOARD
            # modeCheck.cpp: "No offboard signal" fails the arming checks of OFFBOARD;
            # Commander.cpp answers a denied arming with TEMPORARILY_REJECTED.
            if self.options.refuse_arm or (
                offboard and not self._offboard_signal(time.monotonic_ns())
            ):
                return MavResult.TEMPORARILY_REJECTED
        elif (
            self.options.refuse_arm
            or self.initialising
            or (self.custom_mode == RoverMode.GUIDED and not self.has_origin)
        ):
            # AP_Arming_Rover: not while initialising, not without a position in GUIDED;
            # GCS_Common answers a failed arming with MAV_RESULT_FAILED.
            return MavResult.FAILED
        self.armed = True
        return MavResult.ACCEPTED

    # -- the loop -----------------------------------------------------------------------------
    def run(self) -> None:
        """Serve until ``quit`` or a signal."""
        period_ns = round(1e9 / self.options.physics_hz)
        next_ns = time.monotonic_ns()
        last_ns = next_ns
        sockets = [self.conn.port] + ([self.control] if self.control is not None else [])
        while self.running:
            timeout_s = max(0.0, (next_ns - time.monotonic_ns()) / 1e9)
            readable, _, _ = select.select(sockets, [], [], timeout_s)
            if self.control is not None and self.control in readable:
                self._serve_control()
            if self.conn.port in readable:
                self._receive()
            now_ns = time.monotonic_ns()
            if now_ns < next_ns:
                continue
            next_ns += period_ns
            if next_ns < now_ns:
                next_ns = now_ns + period_ns
            self._step((now_ns - last_ns) / 1e9, now_ns)
            last_ns = now_ns
            if not self.silent:
                self._streams(now_ns)

    def _receive(self) -> None:
        while True:
            msg = self.conn.recv_msg()
            if msg is None:
                return
            if self.silent:
                self.counters.received_while_silent += 1
                if msg.get_type() == "SET_POSITION_TARGET_LOCAL_NED":
                    self.counters.setpoints_while_silent += 1
                    self.counters.last_setpoint_mono_s = time.monotonic()
                continue
            self._handle(msg)

    def _handle(self, msg: Any) -> None:
        kind = msg.get_type()
        if kind == "HEARTBEAT":
            self.counters.companion_heartbeats += 1
        elif kind == "COMMAND_LONG":
            self._command_long(msg)
        elif kind == "SET_MODE":
            if msg.target_system != self.options.system:
                return
            self._ack(msg, MsgId.SET_MODE, self._try_mode(int(msg.custom_mode)))
        elif kind == "SET_POSITION_TARGET_LOCAL_NED":
            self._setpoint(msg)

    def _addressed(self, msg: Any) -> bool:
        # MAVLink routing (ArduPilot MAVLink_routing, PX4 evaluate_target_ok and the set-point
        # handlers): our ids, or 0 for everyone.
        return msg.target_system in (0, self.options.system) and msg.target_component in (
            0,
            self.options.component,
        )

    def _ack(self, msg: Any, command: int, result: MavResult) -> None:
        self.counters.commands.append(f"{command}:{result.name}")
        self.conn.mav.command_ack_send(
            command,
            result,
            target_system=msg.get_srcSystem(),
            target_component=msg.get_srcComponent(),
        )

    def _command_long(self, msg: Any) -> None:
        if not self._addressed(msg):
            return
        command = int(msg.command)
        if command == MavCmd.DO_SET_MODE:
            if self.px4:
                requested = px4_custom_mode(int(msg.param2), int(msg.param3))
            else:
                requested = int(msg.param2)
            result = self._try_mode(requested)
        elif command == MavCmd.COMPONENT_ARM_DISARM:
            result = self._try_arm(msg.param1 == 1.0)
        elif command == MavCmd.SET_MESSAGE_INTERVAL:
            result = self._set_interval(int(msg.param1), float(msg.param2))
        else:
            result = MavResult.UNSUPPORTED
        self._ack(msg, command, result)

    def _set_interval(self, msg_id: int, interval_us: float) -> MavResult:
        streamable = _PX4_STREAMABLE if self.px4 else _ARDUPILOT_STREAMABLE
        if msg_id not in streamable:
            # ArduPilot: no ap_message for it (OBSTACLE_DISTANCE); PX4: HEARTBEAT, or no
            # such stream. Both answer MAV_RESULT_FAILED.
            return MavResult.FAILED
        if interval_us < 0:
            self.intervals_s[msg_id] = None
        elif interval_us == 0:
            self.intervals_s[msg_id] = self.options.default_interval_s
        else:
            self.intervals_s[msg_id] = max(interval_us, 1000.0) / 1e6
        self.next_send_ns[msg_id] = time.monotonic_ns()
        return MavResult.ACCEPTED

    def _setpoint(self, msg: Any) -> None:
        counters = self.counters
        now_ns = time.monotonic_ns()
        counters.setpoints += 1
        counters.last_setpoint_mono_s = time.monotonic()
        frame = int(msg.coordinate_frame)
        counters.frames[frame] = counters.frames.get(frame, 0) + 1
        values = (float(msg.x), float(msg.y), float(msg.vx), float(msg.vy), float(msg.yaw))
        yaw_rate = float(msg.yaw_rate)
        x, y, vx, vy, yaw = values
        if vx != 0.0 or vy != 0.0 or yaw_rate != 0.0:
            counters.nonzero_setpoints += 1
        if now_ns < self.drop_until_ns:
            counters.ignored_setpoints += 1
            return
        mask = int(msg.type_mask)
        if self.px4:
            usable = self._px4_setpoint(frame, mask, x, y, vx, vy, now_ns)
        else:
            usable = self._ardupilot_setpoint(frame, mask, vx, vy, yaw, yaw_rate, now_ns)
        if not usable:
            counters.ignored_setpoints += 1

    def _ardupilot_setpoint(
        self, frame: int, mask: int, vx: float, vy: float, yaw: float, yaw_rate: float, now_ns: int
    ) -> bool:
        """Rover/GCS_Mavlink.cpp, GCS_MAVLINK_Rover::handle_set_position_target_local_ned."""
        if not self.guided or not self.has_origin or frame not in _ARDUPILOT_FRAMES:
            return False
        if not all(math.isfinite(v) for v in (vx, vy, yaw, yaw_rate)):
            return False
        pos_ignore = mask & IGNORE_POSITION == IGNORE_POSITION
        vel_ignore = mask & IGNORE_VELOCITY == IGNORE_VELOCITY
        acc_ignore = mask & IGNORE_ACCELERATION == IGNORE_ACCELERATION
        yaw_ignore = bool(mask & IGNORE_YAW)
        yaw_rate_ignore = bool(mask & IGNORE_YAW_RATE)
        if not pos_ignore or not acc_ignore:
            return False  # positions are not emulated; accelerations are never consumed
        _, _, yaw_now = self.origin.to_ned(self.pose)
        body = frame in _BODY_FRAMES
        speed_max = self.options.wp_speed_mps or self.options.max_speed_mps
        # "convert vector length into a speed" (constrained to get_speed_default, WP_SPEED) ...
        speed = min(math.hypot(vx, vy), speed_max)
        heading = math.atan2(vy, vx) + (yaw_now if body else 0.0)
        if not yaw_ignore:
            heading = yaw + (yaw_now if body else 0.0)
        # ... "we are using the x-axis velocity to determine direction even though the frame
        # may have been provided in MAV_FRAME_LOCAL_OFFSET_NED or MAV_FRAME_LOCAL_NED".
        reverse = not vel_ignore and (not yaw_ignore or not yaw_rate_ignore) and vx < 0.0
        speed_dir = -1.0 if reverse else 1.0
        if not vel_ignore and yaw_ignore and yaw_rate_ignore:
            target = _Target(speed, heading_ned_rad=heading)
        elif not vel_ignore and yaw_ignore:
            target = _Target(speed_dir * speed, turn_ccw_radps=-yaw_rate)
        elif not vel_ignore:
            target = _Target(speed_dir * speed, heading_ned_rad=heading)
        elif not yaw_ignore and yaw_rate_ignore:
            target = _Target(0.0, heading_ned_rad=heading)
        elif yaw_ignore and not yaw_rate_ignore:
            target = _Target(0.0, turn_ccw_radps=-yaw_rate)
        else:
            return False
        self.target = target
        self.last_setpoint_ns = now_ns
        return True

    def _px4_setpoint(
        self, frame: int, mask: int, x: float, y: float, vx: float, vy: float, now_ns: int
    ) -> bool:
        """mavlink_receiver.cpp, handle_message_set_position_target_local_ned, and the rover's
        DifferentialOffboardMode::offboardControl."""
        if frame not in _PX4_FRAMES:
            return False
        _, _, yaw_now = self.origin.to_ned(self.pose)
        use_position = frame == MavFrame.LOCAL_NED and not mask & 0x3
        use_velocity = not mask & IGNORE_VELOCITY
        if use_position and math.isfinite(x) and math.isfinite(y):
            target = _Target(position_ned_m=(x, y))
        elif use_velocity and math.isfinite(vx) and math.isfinite(vy):
            if frame == MavFrame.BODY_NED:
                c, s = math.cos(yaw_now), math.sin(yaw_now)
                vx, vy = c * vx - s * vy, s * vx + c * vy
            speed = math.hypot(vx, vy)
            target = _Target(speed, heading_ned_rad=math.atan2(vy, vx))
        else:
            return False
        # Every valid set-point is the offboard signal (offboard_control_mode), in any mode.
        self.last_setpoint_ns = now_ns
        if not self.guided:
            return False
        self.target = target
        return True

    # -- physics and telemetry ----------------------------------------------------------------
    def _step(self, dt_s: float, now_ns: int) -> None:
        opts = self.options
        if not self.px4 and self.custom_mode == RoverMode.INITIALISING and not self.initialising:
            self.custom_mode = self.after_init_mode
        if self.px4:
            # failsafe.cpp checkModeFallback, only when armed (framework.cpp): OFFBOARD without
            # the signal holds; the signal back, OFFBOARD (the user's intended mode) again.
            lost = not self._offboard_signal(now_ns)
            offboard = px4_main_mode(self.custom_mode) == Px4MainMode.OFFBOARD
            failsafe = self.armed and offboard and lost
            if failsafe and not self.failsafe:
                self.counters.failsafes += 1
                self.target = None
            self.failsafe = failsafe
        else:
            # ModeGuided::update: no set-point for 3 s stops the rover; it stays in GUIDED.
            last = self.last_setpoint_ns
            if self.target is not None and (
                last is None or now_ns - last > opts.guided_timeout_s * 1e9
            ):
                self.target = None
        self.motion = self._motion() if self.armed and self.guided else (0.0, 0.0)
        if self.collided or self.stalled or self.motion == (0.0, 0.0) or dt_s <= 0.0:
            return
        pose = integrate_unicycle(self.pose, self.motion[0], self.motion[1], dt_s)
        if self.arena.world.collides(pose.x_m, pose.y_m, opts.radius_m):
            self.collided = True
            return
        self.pose = pose

    def _motion(self) -> tuple[float, float]:
        """Forward speed and counter-clockwise turn rate the target asks for, within limits."""
        target = self.target
        if target is None:
            return 0.0, 0.0
        opts = self.options
        north, east, yaw_ned = self.origin.to_ned(self.pose)
        speed, turn = target.speed_mps, target.turn_ccw_radps
        if target.position_ned_m is not None:
            dn, de = target.position_ned_m[0] - north, target.position_ned_m[1] - east
            distance = math.hypot(dn, de)
            if distance <= _PX4_ACCEPTANCE_M:
                return 0.0, 0.0
            speed = min(1.0, distance)
            turn = -_HEADING_GAIN * wrap_angle(math.atan2(de, dn) - yaw_ned)
        elif target.heading_ned_rad is not None:
            turn = -_HEADING_GAIN * wrap_angle(target.heading_ned_rad - yaw_ned)
        return (
            min(max(speed, -opts.max_speed_mps), opts.max_speed_mps),
            min(max(turn, -opts.max_turn_radps), opts.max_turn_radps),
        )

    def _boot_ms(self) -> int:
        return ((time.monotonic_ns() - self.boot_ns) // 1_000_000) & 0xFFFFFFFF

    def _system_status(self) -> MavState:
        if self.px4:
            # HEARTBEAT.hpp: armed: CRITICAL in a failsafe, else ACTIVE; disarmed: STANDBY.
            if not self.armed:
                return MavState.STANDBY
            return MavState.CRITICAL if self.failsafe else MavState.ACTIVE
        # GCS_MAVLINK_Rover::vehicle_system_status.
        if self.custom_mode == RoverMode.INITIALISING:
            return MavState.CALIBRATING
        if self.custom_mode == RoverMode.HOLD:
            return MavState.STANDBY
        return MavState.ACTIVE

    def _heartbeat(self) -> None:
        base_mode = MODE_FLAG_CUSTOM_MODE_ENABLED | (MODE_FLAG_SAFETY_ARMED if self.armed else 0)
        self.conn.mav.heartbeat_send(
            MavType.GROUND_ROVER,
            self.identity,
            base_mode,
            self.reported_mode,
            self._system_status(),
        )
        if self.pulse is not None:
            # The pilot's flick of the mode switch, right after this heartbeat.
            mode, seconds = self.pulse
            self.pulse = None
            self.pulse_restore = (self.custom_mode, time.monotonic_ns() + round(seconds * 1e9))
            self._set_mode(mode)

    def _streams(self, now_ns: int) -> None:
        for msg_id, interval in self.intervals_s.items():
            if interval is None or now_ns < self.next_send_ns[msg_id]:
                continue
            step = round(interval * 1e9)
            due = self.next_send_ns[msg_id] + step
            self.next_send_ns[msg_id] = due if due > now_ns else now_ns + step
            self._send_stream(msg_id)
        # The end of a mode pulse comes after any heartbeat that fell due during it, even if
        # this process was held up (a loaded machine): the pulse shows where a heartbeat was due.
        if self.pulse_restore is not None and now_ns >= self.pulse_restore[1]:
            self._set_mode(self.pulse_restore[0])
            self.pulse_restore = None

    def _send_stream(self, msg_id: int) -> None:
        mav = self.conn.mav
        north, east, yaw_ned = self.origin.to_ned(self.pose)
        speed, turn = (0.0, 0.0) if self.stalled or self.collided else self.motion
        if msg_id == MsgId.HEARTBEAT:
            self._heartbeat()
        elif msg_id == MsgId.LOCAL_POSITION_NED:
            if self.has_origin:  # send_local_position: relative to the EKF origin
                mav.local_position_ned_send(
                    self._boot_ms(),
                    north,
                    east,
                    0.0,
                    speed * math.cos(yaw_ned),
                    speed * math.sin(yaw_ned),
                    0.0,
                )
        elif msg_id == MsgId.ATTITUDE:
            mav.attitude_send(self._boot_ms(), 0.0, 0.0, yaw_ned, 0.0, 0.0, -turn)
        elif msg_id == MsgId.GPS_GLOBAL_ORIGIN:
            if self.has_origin:
                o = self.geo_origin
                mav.gps_global_origin_send(o.latitude_e7, o.longitude_e7, o.altitude_mm)
        else:
            self._send_ranges(msg_id)

    def _send_ranges(self, msg_id: int) -> None:
        mav = self.conn.mav
        ranges = self.sensor.scan(self.arena.world, self.pose, 0).ranges_m
        max_cm = round(self.options.range_m * 100)
        if msg_id == MsgId.OBSTACLE_DISTANCE:
            # PX4's stream: increment 0, the float increment in increment_f, body frame.
            mav.obstacle_distance_send(
                time.monotonic_ns() // 1000,
                mavlink.MAV_DISTANCE_SENSOR_LASER,
                _to_cm(ranges[self.sector_beams].min(axis=1), max_cm),
                0,
                _MIN_DISTANCE_CM,
                max_cm,
                float(_SECTOR_DEG),
                0.0,
                MavFrame.BODY_FRD,
            )
            return
        readings = _to_cm(ranges[self.proximity_beams].min(axis=1), max_cm)
        for k, current in enumerate(readings):
            # ArduPilot's send_proximity: id 10 + sector, orientation = sector, fov 0; PX4's
            # DISTANCE_SENSOR: id = instance, h_fov filled in.
            mav.distance_sensor_send(
                self._boot_ms(),
                _MIN_DISTANCE_CM,
                max_cm,
                current,
                mavlink.MAV_DISTANCE_SENSOR_LASER,
                k if self.px4 else PROXIMITY_SENSOR_ID_START + k,
                k,
                0,
                math.radians(45.0) if self.px4 else 0.0,
            )

    # -- test hooks ---------------------------------------------------------------------------
    def _serve_control(self) -> None:
        assert self.control is not None
        data, address = self.control.recvfrom(65536)
        try:
            request = json.loads(data)
            reply = self._control(request)
        except (ValueError, KeyError, TypeError) as exc:
            reply = {"ok": False, "error": f"{type(exc).__name__}: {exc}"}
        self.control.sendto(json.dumps(reply).encode(), address)

    def _control(self, request: dict[str, Any]) -> dict[str, Any]:
        cmd = request["cmd"]
        now_ns = time.monotonic_ns()
        if cmd == "status":
            return {"ok": True, **self.status()}
        if cmd == "silent":
            self.silent = bool(request["on"])
        elif cmd == "stall":
            self.stalled = bool(request["on"])
        elif cmd == "mode":
            self._set_mode(self._mode_number(str(request["mode"])))
        elif cmd == "mode_pulse":
            self.pulse = (self._mode_number(str(request["mode"])), float(request["seconds"]))
        elif cmd == "arm":
            self.armed = True
        elif cmd == "disarm":
            self.armed = False
        elif cmd == "drop_setpoints":
            self.drop_until_ns = now_ns + round(float(request["seconds"]) * 1e9)
        elif cmd == "reboot":
            self._reboot(
                now_ns, float(request.get("north_m", 0.0)), float(request.get("east_m", 0.0))
            )
        elif cmd == "foreign":
            self._send_foreign()
        elif cmd == "garbage":
            return {"ok": True, "sent": self._send_garbage()}
        elif cmd == "quit":
            self.running = False
        else:
            raise KeyError(f"unknown command {cmd!r}")
        return {"ok": True}

    def _reboot(self, now_ns: int, north_m: float, east_m: float) -> None:
        """Power cycle: the vehicle stays where it is, the EKF origin may not."""
        self.armed = False
        self.geo_origin = self.geo_origin.shifted(north_m, east_m)
        # The local frame's origin moves with it: (north, east) -> world (x, -y).
        self.origin = LocalOrigin(self.origin.x_m + north_m, self.origin.y_m - east_m, 0.0)
        self._boot(now_ns, self._mode_number(self.options.start_mode))

    def status(self) -> dict[str, Any]:
        """What the tests look at."""
        c = self.counters
        last = c.last_setpoint_mono_s
        return {
            "x_m": self.pose.x_m,
            "y_m": self.pose.y_m,
            "yaw_rad": self.pose.yaw_rad,
            "speed_mps": self.motion[0],
            "turn_radps": self.motion[1],
            "mode": mode_name(self.identity, self.reported_mode),
            "armed": self.armed,
            "collided": self.collided,
            "silent": self.silent,
            "failsafe": self.failsafe,
            "failsafes": c.failsafes,
            "system_status": int(self._system_status()),
            "setpoints": c.setpoints,
            "nonzero_setpoints": c.nonzero_setpoints,
            "ignored_setpoints": c.ignored_setpoints,
            "received_while_silent": c.received_while_silent,
            "setpoints_while_silent": c.setpoints_while_silent,
            "companion_heartbeats": c.companion_heartbeats,
            "commands": list(c.commands),
            "frames": {str(k): v for k, v in c.frames.items()},
            "last_setpoint_age_s": None if last is None else time.monotonic() - last,
            "intervals_s": {str(k): v for k, v in self.intervals_s.items()},
        }

    def _send_foreign(self) -> None:
        mav = self.conn.mav
        own_system, own_component = mav.srcSystem, mav.srcComponent
        mav.srcSystem = own_system + 1
        try:
            mav.heartbeat_send(
                MavType.GROUND_ROVER, self.identity, MODE_FLAG_CUSTOM_MODE_ENABLED, 0, 3
            )
            mav.local_position_ned_send(self._boot_ms(), 1000.0, 1000.0, 0.0, 0.0, 0.0, 0.0)
            mav.attitude_send(self._boot_ms(), 0.0, 0.0, 2.0, 0.0, 0.0, 0.0)
            mav.command_ack_send(MavCmd.DO_SET_MODE, MavResult.DENIED, 0, 0, 0, 0)
            # Another component of the vehicle's own system (a camera, a second autopilot).
            mav.srcSystem, mav.srcComponent = own_system, own_component + 1
            mav.local_position_ned_send(self._boot_ms(), -500.0, 700.0, 0.0, 0.0, 0.0, 0.0)
        finally:
            mav.srcSystem, mav.srcComponent = own_system, own_component

    def _send_garbage(self) -> dict[str, int]:
        mav = self.conn.mav
        rng = np.random.default_rng(7)
        sent = {"random": 0, "truncated": 0, "bad_crc": 0, "out_of_range": 0}
        for _ in range(5):
            self.conn.write(rng.integers(0, 256, size=40, dtype=np.uint8).tobytes())
            sent["random"] += 1
        _, _, yaw_ned = self.origin.to_ned(self.pose)
        frame = mav.attitude_encode(self._boot_ms(), 0.0, 0.0, yaw_ned, 0.0, 0.0, 0.0).pack(mav)
        self.conn.write(frame[: len(frame) // 2])
        sent["truncated"] += 1
        bad = bytearray(frame)
        bad[-1] ^= 0xFF
        self.conn.write(bytes(bad))
        sent["bad_crc"] += 1
        max_cm = round(self.options.range_m * 100)
        mav.local_position_ned_send(self._boot_ms(), math.nan, 0.0, 0.0, 0.0, 0.0, 0.0)
        mav.attitude_send(self._boot_ms(), 0.0, 0.0, 100.0, 0.0, 0.0, 0.0)
        mav.obstacle_distance_send(
            0, 0, [100] * OBSTACLE_SECTORS, 0, _MIN_DISTANCE_CM, max_cm, 0.0, 0.0, 12
        )
        mav.obstacle_distance_send(0, 0, [100] * OBSTACLE_SECTORS, 5, 900, 100, 0.0, 0.0, 12)
        mav.distance_sensor_send(self._boot_ms(), 500, 100, 50, 0, 0, 0, 0)
        sent["out_of_range"] += 5
        return sent


def _to_cm(ranges_m: Any, max_cm: int) -> list[int]:
    """Ranges in metres as centimetres: no hit is ``max_cm + 1`` ("nothing within range")."""
    out = []
    for r in ranges_m:
        out.append(max_cm + 1 if not math.isfinite(r) else min(max(round(r * 100), 0), max_cm))
    return out


def parse_args(argv: list[str] | None = None) -> Options:
    """Command-line options."""
    p = argparse.ArgumentParser(
        prog="python -m nfdrive.sim.emulators.autopilot", description=__doc__
    )
    p.add_argument("--port", type=int, required=True, help="the companion's UDP port")
    p.add_argument("--arena", required=True, help="arena file, FILE or FILE#INDEX")
    p.add_argument("--control-port", type=int, default=0, help="JSON test hooks (0: none)")
    p.add_argument("--identity", choices=("ardupilot", "px4"), default="ardupilot")
    p.add_argument("--system", type=int, default=1)
    p.add_argument("--component", type=int, default=1)
    p.add_argument("--radius", type=float, default=2.0, help="rover radius (m)")
    p.add_argument("--range", type=float, default=50.0, help="range sensor reach (m)")
    p.add_argument("--max-speed", type=float, default=20.0)
    p.add_argument("--max-turn", type=float, default=4.0)
    p.add_argument("--wp-speed", type=float, default=0.0, help="ArduPilot WP_SPEED (0: max)")
    p.add_argument("--physics-hz", type=float, default=100.0)
    p.add_argument("--guided-timeout", type=float, default=3.0)
    p.add_argument("--offboard-timeout", type=float, default=1.0, help="PX4 COM_OF_LOSS_T")
    p.add_argument("--default-interval", type=float, default=1.0)
    p.add_argument("--init", type=float, default=0.0, help="seconds spent initialising")
    p.add_argument("--origin-delay", type=float, default=0.0, help="seconds to an EKF origin")
    p.add_argument("--start-mode", default="MANUAL")
    p.add_argument("--armed", action="store_true", help="start armed")
    p.add_argument("--refuse-arm", action="store_true", help="refuse arming")
    p.add_argument("--refuse-mode", action="store_true", help="refuse mode changes")
    a = p.parse_args(argv)
    path, index = split_arena_ref(a.arena)
    return Options(
        port=a.port,
        arena=path,
        arena_index=index,
        control_port=a.control_port,
        identity=a.identity,
        system=a.system,
        component=a.component,
        radius_m=a.radius,
        range_m=a.range,
        max_speed_mps=a.max_speed,
        max_turn_radps=a.max_turn,
        wp_speed_mps=a.wp_speed,
        physics_hz=a.physics_hz,
        guided_timeout_s=a.guided_timeout,
        offboard_timeout_s=a.offboard_timeout,
        default_interval_s=a.default_interval,
        init_s=a.init,
        origin_delay_s=a.origin_delay,
        start_mode=a.start_mode,
        armed=a.armed,
        refuse_arm=a.refuse_arm,
        refuse_mode=a.refuse_mode,
    )


def main(argv: list[str] | None = None) -> int:
    """Run the emulator until ``quit``, SIGTERM or SIGINT."""
    try:
        options = parse_args(argv)
        autopilot = EmulatedAutopilot(options)
    except (ConfigError, KeyError, OSError) as exc:
        print(f"autopilot: error: {exc}", file=sys.stderr)
        return 2

    def stop(signum: int, frame: object) -> None:
        autopilot.running = False

    signal.signal(signal.SIGTERM, stop)
    signal.signal(signal.SIGINT, stop)
    try:
        print("ready", flush=True)
        autopilot.run()
    finally:
        autopilot.close()
    return 0


if __name__ == "__main__":
    os.environ.setdefault("PYTHONUNBUFFERED", "1")
    sys.exit(main())
