"""A CiA 402 drive seen from the master, on canopen's :class:`BaseNode402`.

Start-up relies on nothing beyond CiA 301 and CiA 402: the driver itself writes, over SDO, the
heartbeat producer time, the heartbeat consumer watching the master (0x1016) and the error
behaviour (0x1029), the PDO mapping (every PDO disabled first, the ones it uses mapped and
enabled in the order CiA 301 prescribes), the RPDO deadline, the reactions to a lost master and
to a stop (0x6007, 0x605A-C, 0x6084), the mode of operation; it reads the encoder resolution
(0x608F, refusing units that disagree with the config) and the speed limits (0x607F, 0x6080),
then walks the state machine over SDO. Objects a drive may lack (CiA 301 and 402 call them
optional) degrade with a warning naming the node and the object; only the device type is
required. In operation, targets and the controlword go out in RPDO1 and are applied by the
drive at the next SYNC; statusword, actual position and actual velocity come back in TPDO1 and
TPDO2 after every SYNC.

Why the walk is ours and not ``BaseNode402.state = ...``: that setter waits for periodic TPDOs,
which only come with SYNC, and falls back to SDO with a logged warning per read; an explicit
walk over SDO is deterministic and names the state it got stuck in. Statusword bit 10 (target
reached) is never used: it is reserved in CSP and CSV.

PDO layout (fixed here, written by :meth:`Cia402Drive.configure_pdos`)::

    RPDO1  0x200+id  sync (type 1)  0x6040 controlword (16), 0x60FF / 0x607A target (32)
    TPDO1  0x180+id  sync (type 1)  0x6041 statusword (16), 0x6064 position actual (32)
    TPDO2  0x280+id  sync (type 1)  0x606C velocity actual (32)
    RPDO2-4, TPDO3-4 disabled
"""

from __future__ import annotations

import enum
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, cast

import canopen
from canopen.profiles.p402 import BaseNode402, State402

from nfdrive.errors import DriverInitializationError, DriverOperationError
from nfdrive.interfaces import require

#: CiA 301 bit 31 of a PDO COB-ID: the PDO does not exist / is disabled.
PDO_INVALID = 0x8000_0000
#: Synchronous transmission type: on every SYNC.
TRANSMISSION_SYNC = 1
#: Heartbeat state byte of an operational node.
NMT_OPERATIONAL = 0x05
NMT_STATE_NAMES = {0x00: "BOOT-UP", 0x04: "STOPPED", 0x05: "OPERATIONAL", 0x7F: "PRE-OPERATIONAL"}

CW_FAULT_RESET = 0x0080
CW_ENABLE_OPERATION = State402.CW_OPERATION_ENABLED
CW_QUICK_STOP = State402.CW_QUICK_STOP
CW_SHUTDOWN = State402.CW_SHUTDOWN
CW_DISABLE_VOLTAGE = State402.CW_DISABLE_VOLTAGE
#: Statusword bit 11: internal limit active (CiA 402).
SW_INTERNAL_LIMIT = 0x0800

#: SDO abort codes of an object or sub-index the drive does not have.
ABORT_ABSENT = frozenset({0x0602_0000, 0x0609_0011})
#: SDO abort codes of a value the drive refuses (out of range, too high or low, read only,
#: cannot be stored).
ABORT_REFUSED = frozenset({0x0609_0030, 0x0609_0031, 0x0609_0032, 0x0601_0002, 0x0800_0020})

#: What start-up writes for a stop (CiA 402): quick stop option 2 (brake on the quick stop
#: ramp, then SWITCH ON DISABLED), shutdown and disable operation option 1 (brake on the slow
#: down ramp 0x6084, then disable): a disable that comes without the driver's ramp still brakes.
QUICK_STOP_OPTION = 2
SHUTDOWN_OPTION = 1
DISABLE_OPERATION_OPTION = 1
#: 0x6007 abort connection option: quick stop, when the master's heartbeat or the RPDOs stop.
ABORT_CONNECTION_QUICK_STOP = 3
#: 0x1029:01 communication error: to NMT PRE-OPERATIONAL (CiA 301; 2, STOPPED, may switch the
#: power stage off on some drives and let the load coast).
COMMUNICATION_ERROR_PRE_OPERATIONAL = 0

OBJECT_NAMES = {
    0x1000: "device type",
    0x1016: "consumer heartbeat time",
    0x1017: "producer heartbeat time",
    0x1029: "error behaviour",
    0x6007: "abort connection option code",
    0x6040: "controlword",
    0x6041: "statusword",
    0x6060: "modes of operation",
    0x6061: "modes of operation display",
    0x605A: "quick stop option code",
    0x605B: "shutdown option code",
    0x605C: "disable operation option code",
    0x6064: "position actual value",
    0x607F: "max profile velocity",
    0x6080: "max motor speed",
    0x6084: "profile deceleration",
    0x6085: "quick stop deceleration",
    0x608F: "position encoder resolution",
    0x6093: "position factor",
    0x606C: "velocity actual value",
    0x607A: "target position",
    0x60FF: "target velocity",
    0x6502: "supported drive modes",
}


def object_name(index: int) -> str:
    """A short name for an object, PDO parameters included."""
    if index in OBJECT_NAMES:
        return OBJECT_NAMES[index]
    for base, what in ((0x1400, "RPDO%d communication"), (0x1600, "RPDO%d mapping")):
        if base <= index < base + 4:
            return what % (index - base + 1)
    for base, what in ((0x1800, "TPDO%d communication"), (0x1A00, "TPDO%d mapping")):
        if base <= index < base + 4:
            return what % (index - base + 1)
    return "object"


class DriveMode(enum.IntEnum):
    """Modes of operation (0x6060) the drivers use."""

    CYCLIC_SYNCHRONOUS_POSITION = 8
    CYCLIC_SYNCHRONOUS_VELOCITY = 9

    @property
    def supported_bit(self) -> int:
        """Its bit in 0x6502 (supported drive modes)."""
        return 0x80 if self is DriveMode.CYCLIC_SYNCHRONOUS_POSITION else 0x100

    @property
    def target_index(self) -> int:
        """The target object this mode follows."""
        return 0x607A if self is DriveMode.CYCLIC_SYNCHRONOUS_POSITION else 0x60FF


@dataclass(frozen=True, slots=True)
class DriveUnits:
    """How increments of a drive map to radians at the output shaft."""

    #: Encoder increments per motor revolution.
    counts_per_rev: int = 4096
    #: Motor revolutions per output revolution.
    gear_ratio: float = 1.0
    #: +1, or -1 when positive motor motion turns the output backwards (a mirrored wheel).
    direction: int = 1
    #: The increment count at output angle zero.
    offset_counts: int = 0

    def __post_init__(self) -> None:
        require(self.counts_per_rev > 0, "counts_per_rev", "an integer > 0", self.counts_per_rev)
        require(
            0.0 < self.gear_ratio < math.inf, "gear_ratio", "a positive number", self.gear_ratio
        )
        require(self.direction in (1, -1), "direction", "1 or -1", self.direction)

    @property
    def rad_per_count(self) -> float:
        """Output radians per increment, signed by the direction."""
        return self.direction * 2.0 * math.pi / (self.counts_per_rev * self.gear_ratio)

    def position_rad(self, counts: int) -> float:
        """Output angle of a position value."""
        return (counts - self.offset_counts) * self.rad_per_count

    def velocity_radps(self, counts_per_s: int) -> float:
        """Output speed of a velocity value."""
        return counts_per_s * self.rad_per_count

    def velocity_counts(self, radps: float) -> int:
        """The velocity value for an output speed, saturated to INTEGER32."""
        return saturate_int32(round(radps / self.rad_per_count))

    def position_counts(self, rad: float) -> int:
        """The position value for an output angle, saturated to INTEGER32."""
        return saturate_int32(round(rad / self.rad_per_count) + self.offset_counts)


def saturate_int32(value: int) -> int:
    """``value`` saturated to INTEGER32."""
    return max(-(2**31), min(2**31 - 1, value))


def wrap_delta_int32(new: int, old: int) -> int:
    """``new - old`` for INTEGER32 counters that may have wrapped around."""
    return (new - old + 2**31) % 2**32 - 2**31


@dataclass(frozen=True, slots=True)
class DriveSample:
    """The newest TPDO values of one drive and the SYNC they answer."""

    statusword: int
    position_counts: int
    velocity_counts_per_s: int
    #: Number of the SYNC after which TPDO1 arrived (0: none yet).
    generation: int
    #: Monotonic time of that SYNC.
    sync_ns: int
    #: Number of the SYNC after which TPDO2 (the velocity) arrived (0: none yet).
    velocity_generation: int = 0
    #: How long after that SYNC it arrived, ns: a TPDO later than a period may answer an
    #: earlier SYNC.
    velocity_lag_ns: int = 0


@dataclass(frozen=True, slots=True)
class StartupSettings:
    """What start-up writes to each drive."""

    heartbeat_ms: int
    #: RPDO deadline (CiA 301 RPDO event timer) after which the drive stops by itself; 0: off.
    rpdo_deadline_ms: int
    sdo_timeout_s: float
    state_timeout_s: float
    #: The master's node id and the heartbeat consumer time written to 0x1016, ms.
    master_node_id: int = 0x7F
    consumer_timeout_ms: int = 0


class SyncClock:
    """The master's SYNC count and the time of the last SYNC, shared by all drives."""

    def __init__(self) -> None:
        self.generation = 0
        self.sync_ns = 0

    def tick(self, now_ns: int) -> None:
        """Record a SYNC sent at ``now_ns``."""
        self.sync_ns = now_ns
        self.generation += 1


class Cia402Drive:
    """One CiA 402 drive: start-up over SDO, then targets by RPDO and actuals by TPDO."""

    #: Poll interval while waiting for a state over SDO.
    STATE_POLL_S = 0.002

    def __init__(
        self,
        network: canopen.Network,
        node_id: int,
        label: str,
        object_dictionary: Any,
        mode: DriveMode,
        sync: SyncClock,
        units: DriveUnits | None = None,
        units_key: str = "counts_per_rev",
    ) -> None:
        self.node_id = node_id
        self.label = label
        self.mode = mode
        self._sync = sync
        #: The config's units of this axis, and the config key of its counts per revolution
        #: (how a refusal names it).
        self.units = units if units is not None else DriveUnits()
        self.units_key = units_key
        #: What start-up found missing or refused (each a sentence naming node and object).
        self.warnings: list[str] = []
        #: The speed the drive limits a target to (0x607F / 0x6080), increments/s; None: none.
        self.velocity_limit_counts: float | None = None
        #: Whether the drive watches the master's heartbeat (0x1016 configured).
        self.watches_master = False
        # Any: canopen's BaseNode402 is not annotated.
        self.node: Any = cast(Any, BaseNode402)(node_id, object_dictionary)
        network.add_node(self.node)
        self._lock = threading.Lock()
        self._wait = threading.Condition(self._lock)
        self._statusword = 0
        self._position = 0
        self._velocity = 0
        self._generation = 0
        self._sync_ns = 0
        self._velocity_generation = 0
        self._velocity_lag_ns = 0
        #: Monotonic time of the last heartbeat (0: none) and the NMT state it reported.
        self.heartbeat_ns = 0
        self.heartbeat_state = -1
        self.tpdo_received = 0
        self._setup_local_maps()
        self.node.nmt.add_heartbeat_callback(self._on_heartbeat)

    # -- identifiers ---------------------------------------------------------------------------
    @property
    def name(self) -> str:
        """``node 3 (left wheel)``: how messages name this drive."""
        return f"node {self.node_id} ({self.label})"

    def expected_frames(self) -> dict[int, int]:
        """Every identifier this drive sends, with its data length."""
        i = self.node_id
        return {0x180 + i: 6, 0x280 + i: 4, 0x580 + i: 8, 0x700 + i: 1, 0x080 + i: 8}

    # -- local PDO maps (what we will write to the drive) --------------------------------------
    def _setup_local_maps(self) -> None:
        node, i = self.node, self.node_id
        rpdo1, tpdo1, tpdo2 = node.rpdo[1], node.tpdo[1], node.tpdo[2]
        for pdo_map, cob_id, objects in (
            (rpdo1, 0x200 + i, (0x6040, self.mode.target_index)),
            (tpdo1, 0x180 + i, (0x6041, 0x6064)),
            (tpdo2, 0x280 + i, (0x606C,)),
        ):
            pdo_map.clear()
            for index in objects:
                pdo_map.add_variable(index)
            pdo_map.cob_id = cob_id
            pdo_map.trans_type = TRANSMISSION_SYNC
            pdo_map.enabled = True
        for maps in (node.rpdo, node.tpdo):
            for number in maps:
                if (maps is node.rpdo and number > 1) or (maps is node.tpdo and number > 2):
                    maps[number].enabled = False
        node.setup_pdos(upload=False)
        tpdo1.add_callback(self._on_tpdo1)
        tpdo2.add_callback(self._on_tpdo2)
        self._rpdo = rpdo1
        self._cw_var = rpdo1[0x6040]
        self._target_var = rpdo1[self.mode.target_index]

    # -- receive callbacks (notifier thread) ---------------------------------------------------
    def _on_heartbeat(self, state: int) -> None:
        self.heartbeat_ns = time.monotonic_ns()
        self.heartbeat_state = state

    def _on_tpdo1(self, pdo_map: Any) -> None:
        values = self.node.tpdo_values
        with self._wait:
            self._statusword = values[0x6041]
            self._position = values[0x6064]
            self._generation = self._sync.generation
            self._sync_ns = self._sync.sync_ns
            self.tpdo_received += 1
            self._wait.notify_all()

    def _on_tpdo2(self, pdo_map: Any) -> None:
        with self._lock:
            self._velocity = self.node.tpdo_values[0x606C]
            self._velocity_generation = self._sync.generation
            self._velocity_lag_ns = time.monotonic_ns() - self._sync.sync_ns

    def sample(self) -> DriveSample:
        """The newest TPDO values."""
        with self._lock:
            return DriveSample(
                self._statusword,
                self._position,
                self._velocity,
                self._generation,
                self._sync_ns,
                self._velocity_generation,
                self._velocity_lag_ns,
            )

    def wait_for_tpdo(self, generation: int, timeout_s: float) -> bool:
        """Wait until TPDO1 answering SYNC ``generation`` (or a later one) has arrived."""
        deadline = time.monotonic() + timeout_s
        with self._wait:
            while self._generation < generation:
                remaining = deadline - time.monotonic()
                if remaining <= 0.0:
                    return False
                self._wait.wait(remaining)
        return True

    # -- start-up over SDO -----------------------------------------------------------------------
    def startup(self, settings: StartupSettings, stop_decel_counts: float) -> None:
        """Configure the drive and bring it to SWITCHED ON, NMT OPERATIONAL, target zero.

        ``stop_decel_counts``: the slow down ramp (0x6084, increments/s^2) a disable brakes
        on. Every SDO failure is a :class:`DriverInitializationError` naming the node and
        object; an object the drive lacks where that only weakens a guard is a warning
        (:attr:`warnings`).
        """
        self.node.sdo.RESPONSE_TIMEOUT = settings.sdo_timeout_s
        self.heartbeat_state = -1
        self.warnings = []
        self.node.nmt.state = "PRE-OPERATIONAL"
        device_type = self._read(0x1000)
        if device_type & 0xFFFF != 402:
            raise DriverInitializationError(
                f"{self.name}: not a CiA 402 device (0x1000 device type = 0x{device_type:08X})"
            )
        supported = self._read_if_present(0x6502)
        if supported is None:
            self._warn("no 0x6502 supported drive modes: the mode is checked by 0x6061 only")
        elif not supported & self.mode.supported_bit:
            raise DriverInitializationError(
                f"{self.name}: does not support {self.mode.name.replace('_', ' ').lower()} "
                f"(0x6502 supported drive modes = 0x{supported:08X})"
            )
        self._write(0x1017, 0, settings.heartbeat_ms)
        self.watches_master = self._watch_master(settings)
        self._write_optional(0x1029, 1, COMMUNICATION_ERROR_PRE_OPERATIONAL)
        self._check_units()
        self.velocity_limit_counts = self._read_velocity_limit()
        self.configure_pdos(settings.rpdo_deadline_ms)
        if not self._write_optional(0x6007, 0, ABORT_CONNECTION_QUICK_STOP, ABORT_REFUSED):
            self._warn(
                "no 0x6007 abort connection option code (quick stop): what it does when the "
                "master's heartbeat or the RPDOs stop is up to its manufacturer"
            )
        self._configure_stop(stop_decel_counts)
        self._write(0x6060, 0, int(self.mode))
        self._wait_for(
            lambda: self._read(0x6061) == int(self.mode),
            settings.state_timeout_s,
            f"mode of operation {int(self.mode)} (0x6061 shows {{}})",
            lambda: self._read(0x6061),
        )
        self.fault_reset(settings.state_timeout_s)
        self._write(self.mode.target_index, 0, self.hold_target())
        self.node.nmt.state = "OPERATIONAL"
        self.walk_to("SWITCHED ON", settings.state_timeout_s)
        self._cw_var.raw = State402.CW_SWITCH_ON  # what the drive holds now
        self._target_var.raw = self.hold_target()

    def _warn(self, text: str) -> None:
        self.warnings.append(f"{self.name}: {text}")

    def _watch_master(self, settings: StartupSettings) -> bool:
        """Make the drive's heartbeat consumer (0x1016) watch the master: the entry that already
        watches it, else a free one (node id or time zero), never one watching another node.
        Returns whether it does; if not, a warning (the RPDO deadline is then the only guard)."""
        if settings.consumer_timeout_ms <= 0:
            return False
        fallback = (
            "the RPDO deadline (0x1400:05) is its only guard against a lost master, "
            "if it acts on it"
        )
        entries = self._read_if_present(0x1016, 0)
        if not entries:
            self._warn(f"no 0x1016 consumer heartbeat time: {fallback}")
            return False
        master = settings.master_node_id
        free = None
        for sub in range(1, entries + 1):
            value = self._read_if_present(0x1016, sub)
            if value is None:
                continue
            node_id, time_ms = (value >> 16) & 0xFF, value & 0xFFFF
            if node_id == master:
                free = sub
                break
            if free is None and (node_id == 0 or time_ms == 0):
                free = sub
        if free is None:
            self._warn(f"no free entry in 0x1016 consumer heartbeat time: {fallback}")
            return False
        value = (master << 16) | min(settings.consumer_timeout_ms, 0xFFFF)
        if not self._write_optional(0x1016, free, value, ABORT_REFUSED | {0x0604_0043}):
            self._warn(f"0x1016:{free:02X} consumer heartbeat time refused: {fallback}")
            return False
        return True

    def _check_units(self) -> None:
        """Refuse a config whose counts per revolution disagree with the drive: 0x608F position
        encoder resolution (increments per motor revolutions), and where the drive has one the
        position factor 0x6093 (position units x numerator / feed constant = increments, as the
        TR-Electronic MP-200 and Kollmorgen S300 manuals put it), give the drive's position
        units per motor revolution."""
        increments = self._read_if_present(0x608F, 1)
        revolutions = self._read_if_present(0x608F, 2)
        if increments is None or not revolutions:
            return
        per_rev = increments / revolutions
        what = f"0x608F position encoder resolution {increments} increments / {revolutions} rev"
        numerator = self._read_if_present(0x6093, 1)
        feed = self._read_if_present(0x6093, 2)
        if numerator and feed:
            per_rev *= feed / numerator
            what += f", 0x6093 position factor {numerator}/{feed}"
        expected = self.units.counts_per_rev
        if abs(per_rev - expected) > 1e-9 * expected:
            raise DriverInitializationError(
                f"{self.name}: {what}: {per_rev:g} position units per motor revolution, but "
                f"{self.units_key} is {expected}"
            )

    def _read_velocity_limit(self) -> float | None:
        """The lower of 0x607F max profile velocity (position units/s) and 0x6080 max motor
        speed (rpm, CiA 402; in increments/s through the units' counts per revolution)."""
        limits = []
        profile = self._read_if_present(0x607F)
        if profile:
            limits.append(float(profile))
        motor_rpm = self._read_if_present(0x6080)
        if motor_rpm:
            limits.append(motor_rpm * self.units.counts_per_rev / 60.0)
        return min(limits) if limits else None

    def _configure_stop(self, stop_decel_counts: float) -> None:
        """The stop reactions (see QUICK_STOP_OPTION) and the slow down ramp; a drive lacking
        or refusing them is a warning: the driver ramps to standstill itself before it
        disables, so only a disable without the driver (a crash between two frames) may
        coast."""
        missing = [
            index
            for index, value in (
                (0x605A, QUICK_STOP_OPTION),
                (0x605B, SHUTDOWN_OPTION),
                (0x605C, DISABLE_OPERATION_OPTION),
                (0x6084, max(1, min(round(stop_decel_counts), 2**32 - 1))),
            )
            if not self._write_optional(index, 0, value, ABORT_REFUSED)
        ]
        if missing:
            names = ", ".join(f"0x{index:04X} {object_name(index)}" for index in missing)
            self._warn(f"no {names}: a disable without the driver's ramp may let it coast")

    def configure_pdos(self, rpdo_deadline_ms: int) -> None:
        """Write the PDO layout of the module docstring (CiA 301 order: disable, map, enable)."""
        i = self.node_id
        for number in (2, 3, 4):
            self._write_optional(0x1400 + number - 1, 1, PDO_INVALID | (0x100 * (number + 1) + i))
        for number in (3, 4):
            self._write_optional(0x1800 + number - 1, 1, PDO_INVALID | (0x100 * number + 0x80 + i))
        layout = (
            (0x1400, 0x1600, 0x200 + i, (0x6040_0010, (self.mode.target_index << 16) | 0x20)),
            (0x1800, 0x1A00, 0x180 + i, (0x6041_0010, 0x6064_0020)),
            (0x1801, 0x1A01, 0x280 + i, (0x606C_0020,)),
        )
        for com, mapping, cob_id, entries in layout:
            self._write(com, 1, PDO_INVALID | cob_id)
            self._write(com, 2, TRANSMISSION_SYNC)
            if com == 0x1400 and not self._write_optional(com, 5, rpdo_deadline_ms):
                self._warn("no 0x1400:05 RPDO event timer: no RPDO deadline")
            self._write(mapping, 0, 0)
            for sub, entry in enumerate(entries, start=1):
                self._write(mapping, sub, entry)
            self._write(mapping, 0, len(entries))
            self._write(com, 1, cob_id)

    def hold_target(self) -> int:
        """The target that keeps the drive where it is, read over SDO (loop thread only): zero
        speed in CSV, the actual position in CSP."""
        if self.mode is DriveMode.CYCLIC_SYNCHRONOUS_POSITION:
            position: int = self._read(0x6064)
            return position
        return 0

    def halt_target(self) -> int:
        """The same without SDO, for any thread: zero speed in CSV; in CSP the last commanded
        target (never a measurement, which lags the command by a SYNC or two)."""
        if self.mode is DriveMode.CYCLIC_SYNCHRONOUS_POSITION:
            return self.current_target()
        return 0

    def current_target(self) -> int:
        """The target of the next RPDO1: the last one commanded."""
        target: int = self._target_var.raw
        return target

    def set_quick_stop_deceleration(self, counts_per_s2: int) -> None:
        """Write 0x6085 (quick stop deceleration, increments/s^2) over SDO."""
        self._write(0x6085, 0, max(1, min(counts_per_s2, 2**32 - 1)))

    def fault_reset(self, timeout_s: float) -> None:
        """Leave FAULT by a rising edge of controlword bit 7 (never ``reset_from_fault()``)."""
        if self._state_of(self._read(0x6041)) not in ("FAULT", "FAULT REACTION ACTIVE"):
            return
        self._write(0x6040, 0, 0)
        self._write(0x6040, 0, CW_FAULT_RESET)
        self._wait_for(
            lambda: self._state_of(self._read(0x6041)) not in ("FAULT", "FAULT REACTION ACTIVE"),
            timeout_s,
            "fault reset (still {})",
            lambda: self._state_of(self._read(0x6041)),
        )

    def walk_to(self, target: str, timeout_s: float) -> None:
        """Walk the CiA 402 state machine to ``target`` with controlwords over SDO."""
        deadline = time.monotonic() + timeout_s
        while True:
            state = self._state_of(self._read(0x6041))
            if state == target:
                return
            if state in ("FAULT", "FAULT REACTION ACTIVE"):
                raise DriverInitializationError(
                    f"{self.name}: drive in {state} while enabling (statusword "
                    f"0x{self._read(0x6041):04X}, error code 0x{self._read_optional(0x603F):04X})"
                )
            direct = (state, target) in State402.TRANSITIONTABLE
            nxt = target if direct else cast(Any, State402).next_state_indirect(state)
            controlword = State402.TRANSITIONTABLE.get((state, nxt))
            if controlword is not None:
                self._write(0x6040, 0, controlword)
            if time.monotonic() > deadline:
                raise DriverInitializationError(
                    f"{self.name}: state machine stuck in {state} on the way to {target} "
                    f"(0x6041 statusword)"
                )
            threading.Event().wait(self.STATE_POLL_S)

    def disable(self) -> None:
        """OPERATION ENABLED -> READY TO SWITCH ON (shutdown) over SDO."""
        self._write(0x6040, 0, CW_SHUTDOWN)
        self._cw_var.raw = CW_SHUTDOWN
        self._target_var.raw = self.hold_target()

    def state_and_speed(self) -> tuple[str, int]:
        """The CiA 402 state (0x6041 statusword) and the velocity actual (0x606C,
        increments/s), read over SDO (loop thread only: after a halt no TPDO comes)."""
        state = self._state_of(self._read(0x6041))
        speed: int = self._read(0x606C)
        return state, speed

    def disable_voltage(self) -> None:
        """Any state -> SWITCH ON DISABLED (disable voltage) over SDO: for a drive that is not
        moving (after a failed start-up or enable)."""
        self._write(0x6040, 0, CW_DISABLE_VOLTAGE)
        self._cw_var.raw = CW_DISABLE_VOLTAGE

    # -- cyclic ----------------------------------------------------------------------------------
    def set_rpdo(self, controlword: int, target: int) -> None:
        """Put the next RPDO1's values in place (sent by :meth:`transmit`)."""
        self._cw_var.raw = controlword
        self._target_var.raw = target

    def transmit(self) -> None:
        """Send RPDO1 (applied by the drive at the next SYNC); raises ``can.CanError``."""
        self._rpdo.transmit()

    # -- SDO helpers -----------------------------------------------------------------------------
    @staticmethod
    def _state_of(statusword: int) -> str:
        for state, (mask, bits) in State402.SW_MASK.items():
            if statusword & mask == bits:
                return state
        return "UNKNOWN"

    def _where(self, index: int, sub: int) -> str:
        return f"{self.name}: SDO 0x{index:04X}:{sub:02X} ({object_name(index)})"

    def _read(self, index: int, sub: int = 0) -> int:
        value = self._upload(index, sub, absent_ok=False)
        assert value is not None
        return value

    def _read_optional(self, index: int, sub: int = 0) -> int:
        try:
            return self._read(index, sub)
        except DriverInitializationError:
            return 0

    def _read_if_present(self, index: int, sub: int = 0) -> int | None:
        """SDO upload of an object the drive may lack: None when it aborts with "no such
        object / sub-index"; any other failure is an error."""
        return self._upload(index, sub, absent_ok=True)

    def _upload(self, index: int, sub: int, *, absent_ok: bool) -> int | None:
        """SDO upload, decoded by the EDS where it has the object (else little-endian)."""
        try:
            data = self.node.sdo.upload(index, sub)
        except canopen.SdoAbortedError as exc:
            if absent_ok and exc.code in ABORT_ABSENT:
                return None
            raise DriverInitializationError(f"{self._where(index, sub)} read: {exc}") from None
        except canopen.SdoCommunicationError as exc:
            raise DriverInitializationError(f"{self._where(index, sub)} read: {exc}") from None
        var = self.node.object_dictionary.get_variable(index, sub)
        if var is None:
            return int.from_bytes(data, "little")
        value = var.decode_raw(data)
        assert isinstance(value, int)
        return value

    def _write(
        self, index: int, sub: int, value: int, absent_ok: frozenset[int] = frozenset()
    ) -> bool:
        """SDO download; an abort whose code is in ``absent_ok`` is no error (returns False)."""
        var = self.node.object_dictionary.get_variable(index, sub)
        if var is None:
            raise DriverInitializationError(
                f"{self._where(index, sub)}: not in the object dictionary (EDS)"
            )
        try:
            self.node.sdo.download(index, sub, var.encode_raw(value))
        except canopen.SdoAbortedError as exc:
            if exc.code in absent_ok:
                return False
            raise DriverInitializationError(f"{self._where(index, sub)} write: {exc}") from None
        except canopen.SdoCommunicationError as exc:
            raise DriverInitializationError(f"{self._where(index, sub)} write: {exc}") from None
        return True

    def _write_optional(
        self, index: int, sub: int, value: int, tolerated: frozenset[int] = frozenset()
    ) -> bool:
        """Write an object the drive may lack (a PDO it does not have is already off); False
        when it lacks it (or, for codes in ``tolerated``, refuses the value)."""
        if self.node.object_dictionary.get_variable(index, sub) is None:
            return False
        return self._write(index, sub, value, absent_ok=ABORT_ABSENT | tolerated)

    def _wait_for(
        self,
        done: Callable[[], bool],
        timeout_s: float,
        what: str,
        observed: Callable[[], object],
    ) -> None:
        deadline = time.monotonic() + timeout_s
        while not done():
            if time.monotonic() > deadline:
                raise DriverInitializationError(
                    f"{self.name}: timed out waiting for {what.format(observed())}"
                )
            threading.Event().wait(self.STATE_POLL_S)

    # -- operation checks ------------------------------------------------------------------------
    def check_enabled(self, sample: DriveSample) -> None:
        """Raise if the drive is no longer OPERATION ENABLED (e.g. FAULT, QUICK STOP)."""
        state = self._state_of(sample.statusword)
        if state != "OPERATION ENABLED":
            raise DriverOperationError(
                f"{self.name}: drive left OPERATION ENABLED: {state} "
                f"(statusword 0x{sample.statusword:04X})"
            )
