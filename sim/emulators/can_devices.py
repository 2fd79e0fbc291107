"""Emulated CAN devices that speak the real protocols: CiA 402 wheel drives on canopen's
``LocalNode``, a range ring sending the frames of ``configs/range_ring.dbc``, and a
differential base made of both, moving in a 2-D world.

:class:`EmulatedDrive` -- a CiA 402 drive with the object dictionary of
``configs/cia402_drive.eds``: NMT (boot-up, heartbeat at the 0x1017 time the master writes),
an SDO server, PDO maps as the master writes them (checked like a drive would: no remapping of
an enabled PDO, only mappable objects, at most 64 bits; reloaded when the master starts the
node or enables a PDO), RPDOs latched and applied at the next SYNC, SYNC-driven TPDOs, the
CiA 402 state machine with the stop reactions of its option codes, a motion model per mode,
EMCY, and faults on demand (:meth:`EmulatedDrive.inject_fault` and the switches below). It
follows the standard, not our driver; each rule names its source where it is implemented:

* heartbeat consumer 0x1016 watching the master, reacting by 0x6007 (abort connection) and
  0x1029 (error behaviour);
* quick stop (0x605A), shutdown (0x605B) and disable operation (0x605C): a reaction that
  disables the drive function lets the load coast; a ramp option brakes first;
* velocity limits 0x607F (max profile velocity) and 0x6080 (max motor speed, rpm through the
  encoder resolution 0x608F): a target beyond them is limited and statusword bit 11 (internal
  limit active) set;
* the RPDO event timer 0x1400:05 is stored; acting on it as a receive deadline is optional in
  CiA 301 and off by default (:attr:`EmulatedDrive.rpdo_deadline_monitoring`), as on the many
  drives that do not, so that nothing may rely on it alone.

:class:`EmulatedRangeRing` -- casts the simulator's beams from the base's true pose and sends
one sweep of multiplexed DBC frames at its own rate.

(The arm of seven emulated joints is in :mod:`nfdrive.sim.emulators.can_arm`.)

:class:`EmulatedBase` -- two drives and a ring on one bus, a unicycle world model driven by the
wheels' actual motion (physics on its own thread at ``physics_hz``, independent of SYNC, so a
robot whose master goes quiet keeps rolling until a drive stops it). Runs in-process (threads,
for python-can's ``virtual`` bus) or as its own process::

    python -m nfdrive.sim.emulators.can_devices --interface socketcan --channel vcan0 \\
        --config configs/can_base.toml --arena configs/arenas/paper_fig2.toml
"""

from __future__ import annotations

import argparse
import dataclasses
import enum
import math
import signal
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import FrameType
from typing import Any, Self, cast

import can
import canopen
import cantools
from canopen import SdoAbortedError

from nfdrive.closing import Closing
from nfdrive.drivers.can.bus import open_bus
from nfdrive.drivers.can.cia402 import DriveUnits
from nfdrive.drivers.can.diffdrive import CanBaseConfig
from nfdrive.drivers.can.ring import ring_layout
from nfdrive.errors import ConfigError, DriverInitializationError
from nfdrive.geometry import integrate_unicycle
from nfdrive.interfaces import Pose2D
from nfdrive.resources import config_file
from nfdrive.runtime.config import load_config
from nfdrive.sim.arena import Arena, load_arena
from nfdrive.sim.sensor import RangeSensor

#: Statusword bits of each CiA 402 state (bit 4 voltage enabled, bit 9 remote included).
STATUSWORD = {
    "NOT READY TO SWITCH ON": 0x0200,
    "SWITCH ON DISABLED": 0x0240,
    "READY TO SWITCH ON": 0x0231,
    "SWITCHED ON": 0x0233,
    "OPERATION ENABLED": 0x0237,
    "QUICK STOP ACTIVE": 0x0217,
    "FAULT REACTION ACTIVE": 0x021F,
    "FAULT": 0x0208,
}
#: Statusword bit 12 in CSP/CSV: the drive follows the command value.
SW_FOLLOWING = 0x1000
#: Statusword bit 11: internal limit active (CiA 402).
SW_INTERNAL_LIMIT = 0x0800
EMCY_RPDO_TIMEOUT = 0x8250
EMCY_PDO_LENGTH = 0x8210
#: CiA 301 EMCY code of a heartbeat-consumer (or life guard) event, as CANopenNode's
#: CO_EMC_HEARTBEAT; error register bits 0 (generic) and 4 (communication).
EMCY_HEARTBEAT = 0x8130
ERROR_REGISTER_COMMUNICATION = 0x11
ABORT_PARAMETER_INCOMPATIBLE = 0x0604_0043
ABORT_NOT_MAPPABLE = 0x0604_0041
ABORT_PDO_LENGTH = 0x0604_0042
ABORT_VALUE_RANGE = 0x0609_0030
NMT_OPERATIONAL = 5
#: The states in which the power stage drives the motor; in every other one the load coasts.
POWERED = frozenset({"OPERATION ENABLED", "QUICK STOP ACTIVE", "FAULT REACTION ACTIVE"})
#: Values an option code may take (CiA 402; negative values are manufacturer-specific and not
#: emulated): 0x605A quick stop 0-8, 0x605B shutdown 0-1, 0x605C disable operation 0-1,
#: 0x6007 abort connection 0-3.
OPTION_RANGES = {0x605A: range(9), 0x605B: range(2), 0x605C: range(2), 0x6007: range(4)}


def _int32(value: float) -> int:
    return (round(value) + 2**31) % 2**32 - 2**31


def _toward_zero(velocity: float, step: float) -> float:
    """``velocity`` moved by at most ``step`` towards zero."""
    return max(0.0, velocity - step) if velocity > 0.0 else min(0.0, velocity + step)


class _Monitor(enum.Enum):
    """A heartbeat-consumer entry (CANopenNode ``CO_HBconsumer_state_t``)."""

    UNCONFIGURED = "unconfigured"
    UNKNOWN = "unknown"
    ACTIVE = "active"
    TIMEOUT = "timeout"


@dataclass(slots=True)
class _Consumer:
    """One sub-index of 0x1016."""

    node_id: int = 0
    time_ms: int = 0
    state: _Monitor = _Monitor.UNCONFIGURED
    last_ns: int = 0


@dataclass(frozen=True, slots=True)
class QuickStopStart:
    """Where a drive stood when it began a quick stop (CiA 402 transition 11), increments."""

    position_counts: float
    velocity_counts: float
    #: The target it had been following until then (the last one applied before the
    #: quick stop's controlword: RPDO1 maps the controlword first).
    target_counts: int


class EmulatedDrive:
    """One CiA 402 drive on a canopen network (see the module docstring).

    Thread-safe through ``lock``, shared with the owner that runs SYNC and physics.
    """

    #: Longest SYNC period the CSP interpolation assumes (after a pause in the SYNCs).
    MAX_SYNC_PERIOD_S = 0.1

    def __init__(
        self, network: canopen.Network, node_id: int, eds: Path, lock: threading.RLock
    ) -> None:
        self.node_id = node_id
        self.lock = lock
        self._network = network
        # Any: canopen's LocalNode API is only partly annotated.
        self.node: Any = cast(Any, canopen.LocalNode(node_id, canopen.import_od(str(eds), node_id)))
        network.add_node(self.node)
        self.node.add_write_callback(self._on_write)
        self.node.add_read_callback(self._on_read)
        network.subscribe(0, self._on_nmt)
        self.state = "SWITCH ON DISABLED"
        self.mode = 0
        self.position_counts = 0.0
        self.velocity_counts = 0.0
        self.target_velocity = 0
        self.target_position = 0
        self.error_code = 0
        self.error_register = 0
        self._last_controlword = 0
        self._maps_dirty = True
        self._rpdo_seen_ns: int | None = None
        self._rpdo_deadline_ms = 0
        self._fault_cause: int | None = None
        self._delayed: list[tuple[int, int, bytes]] = []
        self._sync_count = 0
        #: The parameters the drive acts on, as last written (the object dictionary's values).
        self._params: dict[tuple[int, int], int] = {}
        for index, sub in (
            (0x6007, 0),
            (0x605A, 0),
            (0x605B, 0),
            (0x605C, 0),
            (0x607F, 0),
            (0x6080, 0),
            (0x6084, 0),
            (0x6085, 0),
            (0x608F, 1),
            (0x608F, 2),
            (0x60C5, 0),
            (0x1029, 1),
        ):
            var = self.node.object_dictionary.get_variable(index, sub)
            if var is not None:
                self._params[(index, sub)] = int(var.default)
        self._consumers: dict[int, _Consumer] = {}
        consumer_od = self.node.object_dictionary.get(0x1016)
        if consumer_od is not None:
            self._consumers = {sub: _Consumer() for sub in range(1, len(consumer_od))}
        self._watched: set[int] = set()
        #: Braking that ends in a state (CiA 402 transitions with a ramp option): the state to
        #: enter at standstill (None: stay, holding) and the deceleration, increments/s^2.
        self._brake: tuple[str | None, float] | None = None
        self._limit_active = False
        self._csp_speed: float | None = None
        self._last_sync_ns = 0
        self._sync_period_s: float | None = None
        #: Acting on the RPDO event timer 0x1400:05 as a deadline (EMCY 0x8250 and the 0x6007
        #: reaction, as CANopenNode's CO_PDO.c reports CO_EM_RPDO_TIME_OUT): optional in
        #: CiA 301 (a compile option there), off by default.
        self.rpdo_deadline_monitoring = False
        #: How fast the load slows down by itself with the power stage off (friction),
        #: increments/s^2; set by the owner, which knows the mechanics.
        self.coast_decel_counts = 0.0
        #: Every time the power stage went off: ``(state entered, |velocity| then, incr./s)``.
        self.power_off: list[tuple[str, float]] = []
        #: Fault switches: TPDOs not sent, or sent this much later.
        self.tpdo_muted = False
        self.tpdo_delay_s = 0.0
        #: Every RPDO the drive applied, as ``(controlword, target)`` (newest last, bounded).
        self.applied: list[tuple[int, int]] = []
        #: Every quick stop the drive began (for tests: the truth the master cannot see).
        self.quick_stops: list[QuickStopStart] = []
        #: monotonic_ns of every SYNC whose TPDOs began to report the internal limit (bit 11)
        #: after a SYNC that did not (newest last, bounded).
        self.limit_onsets_ns: list[int] = []
        self._limit_reported = False
        self.sync_rx_ns = 0
        #: perf_counter_ns at which the last SYNC's RPDO values took effect.
        self.applied_ns = 0
        self._rpdo1 = self.node.rpdo[1]
        self._rpdo1.add_callback(self._on_rpdo)

    # -- power-up --------------------------------------------------------------------------------
    def boot(self) -> None:
        """Power-up: boot-up message, then PRE-OPERATIONAL (heartbeat once 0x1017 is set)."""
        self.node.nmt.send_command(0x81)
        self.node.nmt.send_command(0x80)

    def close(self) -> None:
        """Stop the heartbeat task."""
        self.node.nmt.stop_heartbeat()

    def param(self, index: int, sub: int = 0) -> int | None:
        """The value of a parameter the drive acts on, None if the drive lacks the object."""
        with self.lock:
            return self._params.get((index, sub))

    def set_param(self, index: int, sub: int, value: int) -> None:
        """Write an object as the drive's own commissioning would (checked like an SDO)."""
        var = self.node.object_dictionary.get_variable(index, sub)
        self.node.set_data(index, sub, var.encode_raw(value), check_writable=False)

    # -- fault switches --------------------------------------------------------------------------
    def inject_fault(self, code: int = 0x2310, register: int = 0x03) -> None:
        """A drive fault (default: overcurrent): FAULT REACTION ACTIVE, then FAULT; EMCY sent."""
        with self.lock:
            self._fault_cause = code
            self._enter_fault(code, register)
        self.node.emcy.send(code, register)

    def clear_fault(self) -> None:
        """The cause is gone; the master must still reset the fault (controlword bit 7)."""
        with self.lock:
            self._fault_cause = None

    def stop_heartbeat(self) -> None:
        """The drive keeps running but stops heartbeating (a hung communication stack)."""
        self.node.nmt.stop_heartbeat()

    def mute_sdo(self) -> None:
        """Stop answering SDO requests."""
        self._network.unsubscribe(self.node.sdo.rx_cobid, self.node.sdo.on_request)

    # -- object dictionary hooks (notifier thread) -------------------------------------------------
    def _on_read(self, index: int, subindex: int, od: Any) -> int | None:
        with self.lock:
            if index == 0x6041:
                return self.statusword
            if index == 0x6061:
                return self.mode
            if index == 0x6064:
                return _int32(self.position_counts)
            if index == 0x606C:
                return _int32(self.velocity_counts)
            if index == 0x603F:
                return self.error_code
            if index == 0x1001:
                return self.error_register
        return None

    def _on_write(self, index: int, subindex: int, od: Any, data: bytes) -> None:
        value = od.decode_raw(data)
        with self.lock:
            if 0x1400 <= index <= 0x1BFF:
                self._check_pdo_write(index, subindex, value)
                # Stored here already (the node stores after the callbacks) so that enabling a
                # PDO can reload its map at once.
                self.node.data_store.setdefault(index, {})[subindex] = bytes(data)
                is_com = 0x1400 <= index < 0x1600 or 0x1800 <= index < 0x1A00
                if is_com and subindex == 1 and not value & 0x8000_0000:
                    self._reload_maps()
                else:
                    self._maps_dirty = True
            elif index == 0x1016 and subindex >= 1:
                self._configure_consumer(subindex, value)
            elif index == 0x6040:
                self._controlword(value)
            elif index == 0x6060:
                if value not in (0, 8, 9):
                    raise SdoAbortedError(ABORT_VALUE_RANGE)
                self.mode = value
            elif index == 0x60FF:
                self.target_velocity = value
            elif index == 0x607A:
                self.target_position = value
            if index in OPTION_RANGES and value not in OPTION_RANGES[index]:
                raise SdoAbortedError(ABORT_VALUE_RANGE)
            if (index, subindex) in self._params:
                self._params[(index, subindex)] = int(value)

    def _check_pdo_write(self, index: int, subindex: int, value: int) -> None:
        """Refuse what a drive refuses: remapping an enabled PDO, unmappable or long maps."""
        if (0x1600 <= index <= 0x17FF) or (0x1A00 <= index <= 0x1BFF):
            com = index - 0x200
            cob_id = self.node.sdo[com][1].raw
            if not cob_id & 0x8000_0000:
                raise SdoAbortedError(ABORT_PARAMETER_INCOMPATIBLE)
            if subindex == 0 and value:
                bits = 0
                od = self.node.object_dictionary
                for sub in range(1, value + 1):
                    entry = self.node.sdo[index][sub].raw
                    obj = od.get_variable(entry >> 16, (entry >> 8) & 0xFF)
                    if obj is None or not obj.pdo_mappable:
                        raise SdoAbortedError(ABORT_NOT_MAPPABLE)
                    bits += entry & 0xFF
                if bits > 64:
                    raise SdoAbortedError(ABORT_PDO_LENGTH)

    def _on_nmt(self, can_id: int, data: bytearray, timestamp: float) -> None:
        if len(data) == 2 and data[1] in (0, self.node_id) and data[0] == 0x01:
            with self.lock:
                self._reload_maps()

    def _reload_maps(self) -> None:
        """Read back what the master wrote (a LocalNode does not act on PDO config itself)."""
        self.node.rpdo.read()
        self.node.tpdo.read()
        for pdo_map in self.node.rpdo.values():
            pdo_map.is_received = False
        self._rpdo_deadline_ms = self.node.sdo[0x1400][5].raw
        self._maps_dirty = False

    # -- heartbeat consumer (CiA 301 0x1016) ----------------------------------------------------
    def _configure_consumer(self, sub: int, value: int) -> None:
        """A write of 0x1016:sub, as CANopenNode's ``CO_HBconsumer_initEntry`` (301/
        CO_HBconsumer.c): node id in bits 16-23, time in ms in bits 0-15; an entry is used only
        when both are non-zero; two used entries for one node are refused (ODR_PAR_INCOMPAT,
        SDO abort 0x06040043); a (re)configured entry waits for the producer's first heartbeat
        before it watches (state UNKNOWN)."""
        node_id, time_ms = (value >> 16) & 0xFF, value & 0xFFFF
        used = node_id != 0 and time_ms != 0
        for other, entry in self._consumers.items():
            if used and other != sub and entry.time_ms and entry.node_id == node_id:
                raise SdoAbortedError(ABORT_PARAMETER_INCOMPATIBLE)
        entry = self._consumers.setdefault(sub, _Consumer())
        entry.node_id, entry.time_ms = node_id, time_ms
        entry.state = _Monitor.UNKNOWN if used else _Monitor.UNCONFIGURED
        if used and node_id not in self._watched:
            self._watched.add(node_id)
            self._network.subscribe(0x700 + node_id, self._on_producer_heartbeat)

    def _on_producer_heartbeat(self, can_id: int, data: bytearray, timestamp: float) -> None:
        """A heartbeat (or boot-up) of a node we may watch (CO_HBconsumer_process): a heartbeat
        starts or restarts the watch; a boot-up from a watched producer is a remote reset
        (CO_EM_HB_CONSUMER_REMOTE_RESET, EMCY 0x8130) and waits for its next heartbeat."""
        if len(data) != 1:
            return
        node_id = can_id - 0x700
        now = time.monotonic_ns()
        remote_reset = False
        with self.lock:
            for entry in self._consumers.values():
                if entry.state is _Monitor.UNCONFIGURED or entry.node_id != node_id:
                    continue
                if data[0] == 0x00:
                    remote_reset = remote_reset or entry.state is _Monitor.ACTIVE
                    entry.state = _Monitor.UNKNOWN
                else:
                    entry.state = _Monitor.ACTIVE
                    entry.last_ns = now
            if remote_reset:
                self.error_register |= ERROR_REGISTER_COMMUNICATION
        if remote_reset:
            self.node.emcy.send(EMCY_HEARTBEAT, ERROR_REGISTER_COMMUNICATION)

    def _check_consumers(self, now_ns: int) -> None:
        """Time out an active entry whose producer is silent for its time (lock held). Only in
        NMT PRE-OPERATIONAL or OPERATIONAL, as CO_HBconsumer_process. The reaction: EMCY 0x8130
        (CO_EMC_HEARTBEAT), then the CiA 402 abort connection reaction (0x6007) and the NMT
        reaction of 0x1029:01 (communication error)."""
        if self.node.nmt.state not in ("PRE-OPERATIONAL", "OPERATIONAL"):
            return
        for entry in self._consumers.values():
            if entry.state is not _Monitor.ACTIVE:
                continue
            if now_ns - entry.last_ns < entry.time_ms * 1_000_000:
                continue
            entry.state = _Monitor.TIMEOUT
            self.error_register |= ERROR_REGISTER_COMMUNICATION
            self.node.emcy.send(EMCY_HEARTBEAT, self.error_register)
            self._abort_connection(EMCY_HEARTBEAT)
            self._communication_error()

    def _communication_error(self) -> None:
        """CiA 301 0x1029:01 (error behaviour, communication error): 0 to PRE-OPERATIONAL (only
        from OPERATIONAL), 1 no change, 2 to STOPPED (as the Nanotec PD4-E manual's 1029h, and
        CANopenNode's CO_NMT_process with CO_NMT_ERR_ON_BUSOFF_HB / CO_NMT_ERR_TO_STOPPED)."""
        behaviour = self._params.get((0x1029, 1), 0)
        if behaviour == 0 and self.node.nmt.state == "OPERATIONAL":
            self.node.nmt.send_command(0x80)
        elif behaviour == 2:
            self.node.nmt.send_command(0x02)

    def _abort_connection(self, code: int) -> None:
        """CiA 402 0x6007 (abort connection option code) while enabled: 0 no action, 1 fault,
        2 disable voltage, 3 quick stop (lock held). A drive without 0x6007 does nothing."""
        if self.state != "OPERATION ENABLED":
            return
        option = self._params.get((0x6007, 0), 0)
        if option == 1:
            self._enter_fault(code, ERROR_REGISTER_COMMUNICATION)
        elif option == 2:
            self._power_off("SWITCH ON DISABLED")
        elif option == 3:
            self._quick_stop()

    # -- CiA 402 ---------------------------------------------------------------------------------
    @property
    def statusword(self) -> int:
        """The statusword of the current state."""
        word = STATUSWORD[self.state]
        if self.state == "OPERATION ENABLED" and self.mode in (8, 9):
            word |= SW_FOLLOWING
            if self._limit_active:
                word |= SW_INTERNAL_LIMIT
        return word

    def _decel(self, index: int) -> float:
        return float(self._params.get((index, 0), 0))

    def _power_off(self, state: str) -> None:
        """The power stage goes off (the drive function disabled): from now on the load
        coasts. Recorded with the speed it had."""
        if self.state in POWERED:
            self.power_off.append((state, abs(self.velocity_counts)))
            del self.power_off[:-100]
        self.state = state
        self._brake = None

    def _enter_fault(self, code: int, register: int) -> None:
        """FAULT REACTION ACTIVE, braking on the quick stop ramp, then FAULT (the reaction of
        0x605E = 2, which this drive has fixed)."""
        self.error_code = code
        self.error_register = register
        if self.state != "FAULT":
            if self.state in POWERED:
                self.state = "FAULT REACTION ACTIVE"
                self._brake_to("FAULT", self._decel(0x6085))
            else:
                self._power_off("FAULT")

    def _brake_to(self, state: str | None, decel: float) -> None:
        """Brake at ``decel``, then enter ``state`` (None: stay, holding); at once if the
        load already stands."""
        if self.velocity_counts != 0.0:
            self._brake = (state, decel)
        elif state is not None:
            self._power_off(state)

    def _quick_stop(self) -> None:
        """Transition 11 by 0x605A (quick stop option code, CiA 402; the values as in Beckhoff's
        AX8000 object 605A): 0 disable the drive function (coast) into SWITCH ON DISABLED;
        1 slow down ramp 0x6084, 2 quick stop ramp 0x6085, 3/4 at the current or voltage limit
        (here: the quick stop ramp), then SWITCH ON DISABLED; 5-8 the same, staying in QUICK
        STOP ACTIVE. No 0x605A: as 2."""
        option = self._params.get((0x605A, 0), 2)
        self.quick_stops.append(
            QuickStopStart(self.position_counts, self.velocity_counts, self.target_position)
        )
        del self.quick_stops[:-100]
        if option == 0:
            self.state = "QUICK STOP ACTIVE"
            self._power_off("SWITCH ON DISABLED")
            return
        decel = self._decel(0x6084) if option in (1, 5) else self._decel(0x6085)
        self.state = "QUICK STOP ACTIVE"
        self._brake_to("SWITCH ON DISABLED" if option <= 4 else None, decel)

    def _stop_then(self, state: str, option_index: int) -> None:
        """Transition 8 (shutdown, by 0x605B) or 5 (disable operation, by 0x605C) from
        OPERATION ENABLED: 0 disable the drive function at once, the motor free to turn (the
        load coasts); 1 slow down on the slow down ramp 0x6084, then disable (Beckhoff's AX2000
        STOPMODE reads the same: 0 the output stage off and the drive coasts, 1 run down to
        standstill, then off). The statusword shows the state once the transition is done."""
        option = self._params.get((option_index, 0), 0)
        if option == 1:
            self._brake_to(state, self._decel(0x6084))
        else:
            self._power_off(state)

    def _enable(self) -> None:
        self.state = "OPERATION ENABLED"
        self._brake = None
        self._rpdo_seen_ns = None

    def _controlword(self, cw: int) -> None:
        """The device control commands of CiA 402 (controlword bits 0-3 and 7)."""
        edge = bool(cw & 0x80) and not self._last_controlword & 0x80
        self._last_controlword = cw
        s = self.state
        if s == "FAULT":
            if edge and self._fault_cause is None:
                self.state = "SWITCH ON DISABLED"
                self.error_code = 0
                self.error_register = 0
                self.node.emcy.reset()
            return
        if s == "FAULT REACTION ACTIVE" or cw & 0x80:
            return
        stopping = s == "OPERATION ENABLED" and self._brake is not None
        if not cw & 0x02:  # disable voltage: transitions 7, 9, 10, 12
            if s in ("READY TO SWITCH ON", "SWITCHED ON", "OPERATION ENABLED", "QUICK STOP ACTIVE"):
                self._power_off("SWITCH ON DISABLED")
        elif cw & 0x06 == 0x02:  # quick stop: 7, 10, 11
            if s == "OPERATION ENABLED":
                self._quick_stop()
            elif s in ("READY TO SWITCH ON", "SWITCHED ON"):
                self.state = "SWITCH ON DISABLED"
        elif stopping:
            if cw & 0x0F == 0x0F:  # enable operation again during a stop ramp: back to it
                self._brake = None
        elif cw & 0x07 == 0x06:  # shutdown: 2, 6, 8
            if s in ("SWITCH ON DISABLED", "SWITCHED ON"):
                self.state = "READY TO SWITCH ON"
            elif s == "OPERATION ENABLED":
                self._stop_then("READY TO SWITCH ON", 0x605B)
        elif cw & 0x0F == 0x07:  # switch on: 3; disable operation: 5
            if s == "READY TO SWITCH ON":
                self.state = "SWITCHED ON"
            elif s == "OPERATION ENABLED":
                self._stop_then("SWITCHED ON", 0x605C)
        elif cw & 0x0F == 0x0F:  # enable operation: 4 (3 + 4 from READY TO SWITCH ON), 16
            if s in ("READY TO SWITCH ON", "SWITCHED ON"):
                self._enable()
            elif s == "QUICK STOP ACTIVE" and self._params.get((0x605A, 0), 2) >= 5:
                # transition 16 exists only for quick stop option codes 5 to 8 (CiA 402)
                self._enable()

    # -- cyclic ----------------------------------------------------------------------------------
    def _on_rpdo(self, pdo_map: Any) -> None:
        self._rpdo_seen_ns = time.monotonic_ns()

    def on_sync(self, now_ns: int) -> None:
        """SYNC: apply the latched RPDOs, then send the synchronous TPDOs."""
        if self._maps_dirty:
            self._reload_maps()
        self.sync_rx_ns = time.perf_counter_ns()
        if self.node.nmt.state != "OPERATIONAL":
            return
        self._sync_count += 1
        for pdo_map in self.node.rpdo.values():
            if not (pdo_map.enabled and pdo_map.is_received):
                continue
            pdo_map.is_received = False
            if len(pdo_map.data) * 8 < pdo_map.length:
                self.node.emcy.send(EMCY_PDO_LENGTH, 0x10)
                continue
            for var in pdo_map.map:
                self._apply(var.index, var.raw)
            self.applied_ns = time.perf_counter_ns()
        self._interpolate(now_ns)
        limited = bool(self.statusword & SW_INTERNAL_LIMIT)
        if limited and not self._limit_reported:
            self.limit_onsets_ns.append(now_ns)
            del self.limit_onsets_ns[:-100]
        self._limit_reported = limited
        for pdo_map in self.node.tpdo.values():
            trans = pdo_map.trans_type
            if not pdo_map.enabled or trans is None or not 1 <= trans <= 240:
                continue
            if self._sync_count % trans:
                continue
            for var in pdo_map.map:
                value = self._on_read(var.index, var.subindex, var.od)
                if value is not None:
                    var.raw = value
            if self.tpdo_muted:
                continue
            if self.tpdo_delay_s > 0.0:
                due = now_ns + round(self.tpdo_delay_s * 1e9)
                self._delayed.append((due, pdo_map.cob_id, bytes(pdo_map.data)))
            else:
                pdo_map.transmit()

    def velocity_limit_counts(self) -> float | None:
        """The speed this drive limits any target to (increments/s): 0x607F max profile
        velocity and 0x6080 max motor speed (rpm, through the encoder resolution 0x608F), the
        lower of those it has. A target beyond it is limited and statusword bit 11 (internal
        limit active) set, as the SOMANET manual's CSV mode (0x6080 limits 0x60FF)."""
        limits = []
        profile = self._params.get((0x607F, 0))
        if profile is not None:
            limits.append(float(profile))
        motor_rpm = self._params.get((0x6080, 0))
        increments, revolutions = self._params.get((0x608F, 1)), self._params.get((0x608F, 2))
        if motor_rpm is not None and increments and revolutions:
            limits.append(motor_rpm * increments / revolutions / 60.0)
        return min(limits) if limits else None

    def _interpolate(self, now_ns: int) -> None:
        """CSP with a speed limit: the speed to the target over one SYNC period (a running
        average of the intervals, as a drive with a fixed interpolation period would use: one
        early SYNC must not make it rush), at most the velocity limit."""
        limit = self.velocity_limit_counts()
        last, self._last_sync_ns = self._last_sync_ns, now_ns
        if last:
            interval_s = min((now_ns - last) / 1e9, self.MAX_SYNC_PERIOD_S)
            average = self._sync_period_s
            self._sync_period_s = (
                interval_s if average is None else 0.9 * average + 0.1 * interval_s
            )
        if limit is None or self.mode != 8:
            self._csp_speed = None
            return
        if self._sync_period_s is None or self._sync_period_s <= 0.0:
            self._csp_speed = limit
            return
        wanted = abs(self.target_position - self.position_counts) / self._sync_period_s
        self._csp_speed = min(limit, wanted)
        self._limit_active = wanted > limit

    def _apply(self, index: int, value: int) -> None:
        if index == 0x6040:
            self._controlword(value)
        elif index == 0x60FF:
            self.target_velocity = value
        elif index == 0x607A:
            self.target_position = value
        if index in (0x60FF, 0x607A):
            self.applied.append((self._last_controlword, value))
            del self.applied[:-1000]

    def advance(self, dt_s: float, now_ns: int) -> float:
        """Move for ``dt_s``; returns the distance turned in increments."""
        for _, cob_id, data in [d for d in self._delayed if d[0] <= now_ns]:
            self._network.send_message(cob_id, data)
        self._delayed = [d for d in self._delayed if d[0] > now_ns]
        self._check_consumers(now_ns)
        deadline_ms = self._rpdo_deadline_ms
        if (
            self.rpdo_deadline_monitoring
            and self.state == "OPERATION ENABLED"
            and deadline_ms > 0
            and self._rpdo_seen_ns is not None
            and now_ns - self._rpdo_seen_ns > deadline_ms * 1_000_000
        ):
            self._rpdo_seen_ns = None
            self.node.emcy.send(EMCY_RPDO_TIMEOUT, ERROR_REGISTER_COMMUNICATION)
            self._abort_connection(EMCY_RPDO_TIMEOUT)
        start = self.position_counts
        v0 = self.velocity_counts
        if self.state == "FAULT REACTION ACTIVE" and self._brake is None:
            self._brake = ("FAULT", self._decel(0x6085))  # entered from outside (a test)
        brake = self._brake
        if brake is not None or self.state == "QUICK STOP ACTIVE":
            # Braking on a ramp; QUICK STOP ACTIVE without one holds still (option codes 5-8).
            v1 = _toward_zero(v0, brake[1] * dt_s) if brake is not None else 0.0
            self.velocity_counts = v1
            self.position_counts = start + 0.5 * (v0 + v1) * dt_s
            if brake is not None and v1 == 0.0:
                self._brake = None
                if brake[0] is not None:
                    self._power_off(brake[0])
            return self.position_counts - start
        if self.state == "OPERATION ENABLED" and self.mode == 8:
            step = self.target_position - start
            speed = self._csp_speed
            if speed is not None:
                step = min(max(step, -speed * dt_s), speed * dt_s)
            self.velocity_counts = step / dt_s if dt_s > 0 else 0.0
            self.position_counts = start + step
            return step
        if self.state == "OPERATION ENABLED" and self.mode == 9:
            wanted, rate = float(self.target_velocity), self._decel(0x60C5)
            limit = self.velocity_limit_counts()
            self._limit_active = limit is not None and abs(wanted) > limit
            if limit is not None:
                wanted = min(max(wanted, -limit), limit)
        elif self.state == "OPERATION ENABLED":
            wanted, rate = 0.0, self._decel(0x6085)  # no mode of operation: hold
        else:
            wanted, rate = 0.0, self.coast_decel_counts  # power stage off: the load coasts
        step = rate * dt_s
        v1 = min(max(wanted, v0 - step), v0 + step)
        self.velocity_counts = v1
        self.position_counts = start + 0.5 * (v0 + v1) * dt_s
        return self.position_counts - start


class EmulatedRangeRing:
    """A ring of range sensors on the bus, sending ``RangeRing`` sweeps of the DBC."""

    def __init__(
        self,
        network: canopen.Network,
        dbc: Path,
        message: str,
        status_message: str | None,
        sensor: RangeSensor,
        rate_hz: float,
    ) -> None:
        db = cantools.database.load_file(str(dbc))
        assert isinstance(db, cantools.database.can.Database)
        self.layout = ring_layout(db, dbc, message, status_message)
        self._message = db.get_message_by_name(message)
        self._status = None if status_message is None else db.get_message_by_name(status_message)
        self._network = network
        self.sensor = sensor
        self.period_s = 1.0 / rate_hz
        self.rate_hz = rate_hz
        self._sweep = 0
        self._no_echo = min(self.layout.no_echo_raw) if self.layout.no_echo_raw else 0x3FFF
        #: Fault switches: no frames at all; fault flags reported in the status message.
        self.muted = False
        self.fault_flags = 0
        self.sweeps_sent = 0

    def frames(self, ranges_m: Sequence[float]) -> list[tuple[int, bytes]]:
        """The frames of one sweep."""
        layout = self.layout
        sweep = self._sweep
        self._sweep = (self._sweep + 1) % 16
        out = []
        for bank, slots in sorted(layout.banks.items()):
            values: dict[str, int] = {layout.mux_signal: bank, layout.sweep_signal: sweep}
            for name, index in slots:
                r = ranges_m[index]
                if math.isfinite(r):
                    raw = round((r - layout.offset_m) / layout.scale_m)
                    values[name] = max(0, min(raw, self._no_echo - 1))
                else:
                    values[name] = self._no_echo
            out.append((layout.frame_id, self._message.encode(values, scaling=False)))
        return out

    def status_frame(self) -> tuple[int, bytes] | None:
        """The status message, if the DBC has one."""
        if self._status is None or self.layout.status_id is None:
            return None
        data = self._status.encode(
            {
                "SensorCount": self.layout.count,
                "FaultFlags": self.fault_flags,
                "SweepRate": round(self.rate_hz),
            },
            scaling=False,
        )
        return self.layout.status_id, data

    def send_sweep(self, ranges_m: Sequence[float]) -> None:
        """Send one sweep (and the status once a second)."""
        if self.muted:
            return
        for can_id, data in self.frames(ranges_m):
            self._network.send_message(can_id, data)
        self.sweeps_sent += 1
        status = self.status_frame()
        if status is not None and (self.fault_flags or self.sweeps_sent % round(self.rate_hz) == 1):
            self._network.send_message(*status)


@dataclass(frozen=True, slots=True)
class BaseTruth:
    """The emulated base's true state."""

    pose: Pose2D
    collided: bool


class EmulatedBus(Closing):
    """Emulated drives on one bus with background threads: the lifecycle every emulated device
    set shares. Subclasses fill ``drives``, name their threads in :meth:`_thread_targets` and
    answer SYNC in :meth:`_on_sync`.

    ``bus``: use this open bus (it is shut down by :meth:`close`); else open
    ``interface``/``channel``. ``physics_period_s``: the longest physics step (the motion between
    steps is integrated exactly); longer steps cost less CPU on a slow machine.
    """

    PHYSICS_PERIOD_S = 0.002

    def __init__(
        self,
        interface: str,
        channel: str,
        bitrate: int,
        bus: can.BusABC | None,
        physics_period_s: float = PHYSICS_PERIOD_S,
    ) -> None:
        if not physics_period_s > 0.0:
            raise ValueError(f"physics_period_s: expected > 0 s, got {physics_period_s}")
        self.physics_period_s = physics_period_s
        self.lock = threading.RLock()
        self._bus = bus if bus is not None else open_bus(interface, channel, bitrate)
        self.network = canopen.Network(self._bus)
        self.drives: list[EmulatedDrive] = []
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._last_ns = time.monotonic_ns()
        self.thread_error: BaseException | None = None
        self.network.subscribe(0x80, self._on_sync)

    def _thread_targets(self) -> list[tuple[Callable[[], None], str]]:
        """The background loops to run while started, with their thread names."""
        raise NotImplementedError

    def _on_sync(self, can_id: int, data: bytearray, timestamp: float) -> None:
        raise NotImplementedError

    def start(self) -> Self:
        """Connect, power the drives up, start the background loops."""
        self.network.connect()
        for drive in self.drives:
            drive.boot()
        self._last_ns = time.monotonic_ns()
        for target, name in self._thread_targets():
            thread = threading.Thread(target=self._guard, args=(target,), name=name, daemon=True)
            thread.start()
            self._threads.append(thread)
        return self

    def close(self) -> None:
        """Stop everything and shut the bus down. Idempotent."""
        self._stop.set()
        for thread in self._threads:
            thread.join(timeout=2.0)
        self._threads.clear()
        for drive in self.drives:
            drive.close()
        if self.network.bus is not None:
            self.network.disconnect()

    def __enter__(self) -> Self:
        return self.start()

    def _guard(self, target: Callable[[], None]) -> None:
        try:
            target()
        except (can.CanError, SdoAbortedError, ValueError, RuntimeError) as exc:
            # Kept for the owner to see (tests assert there is none); the device goes quiet,
            # as a crashed device would.
            self.thread_error = exc


def commission(drive: EmulatedDrive, units: DriveUnits, coast_decel_radps2: float) -> None:
    """Set up an emulated drive for its axis, as commissioning would: the encoder resolution
    (0x608F) of the config's units, and how the load coasts with the power stage off."""
    if drive.param(0x608F, 1) is not None:
        drive.set_param(0x608F, 1, units.counts_per_rev)
        drive.set_param(0x608F, 2, 1)
    drive.coast_decel_counts = coast_decel_radps2 / abs(units.rad_per_count)


def add_bus_arguments(parser: argparse.ArgumentParser) -> None:
    """``--interface``, ``--channel``, ``--bitrate`` of an emulator's command line."""
    parser.add_argument("--interface", help="python-can interface (default: the config's)")
    parser.add_argument("--channel", help="channel (default: the config's)")
    parser.add_argument("--bitrate", type=int, help="bit/s (default: the config's)")


def bus_overrides(args: argparse.Namespace) -> dict[str, Any]:
    """The bus options given on the command line, for ``dataclasses.replace``."""
    names = ("interface", "channel", "bitrate")
    return {name: getattr(args, name) for name in names if getattr(args, name) is not None}


def run_until_signal(device: EmulatedBus, banner: str, report: Callable[[], str]) -> int:
    """Run a started-on-entry emulator until SIGINT/SIGTERM, printing ``report()`` each second."""
    stop = threading.Event()

    def on_signal(signum: int, frame: FrameType | None) -> None:
        stop.set()

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    with device:
        print(banner, flush=True)
        while not stop.wait(1.0):
            print(report(), flush=True)
    return 0


class EmulatedBase(EmulatedBus):
    """Two emulated drives and a ring on one bus, and the world they move in.

    ``config`` is the same ``[driver.can_base]`` table the driver reads (node ids, units,
    wheel geometry, ring): the emulator matches the driver by construction, its drives
    commissioned with the config's encoder resolution (0x608F). ``bus`` as for
    :class:`EmulatedBus`; ``eds``: the drives' object dictionary, if not the config's (a drive
    lacking some objects).
    """

    #: How fast a free-rolling base slows down by itself (rolling resistance), m/s^2.
    COAST_DECEL_MPS2 = 0.5

    def __init__(
        self,
        config: CanBaseConfig,
        arena: Arena,
        robot_radius_m: float,
        *,
        bus: can.BusABC | None = None,
        ring_rate_hz: float = 25.0,
        beams_seed: int = 0,
        physics_period_s: float = EmulatedBus.PHYSICS_PERIOD_S,
        eds: Path | None = None,
    ) -> None:
        self.config = config
        self.arena = arena
        self.robot_radius_m = robot_radius_m
        super().__init__(config.interface, config.channel, config.bitrate, bus, physics_period_s)
        od = eds if eds is not None else config.eds_path
        self.left = EmulatedDrive(self.network, config.left.node_id, od, self.lock)
        self.right = EmulatedDrive(self.network, config.right.node_id, od, self.lock)
        self.drives = [self.left, self.right]
        coast_radps2 = self.COAST_DECEL_MPS2 / config.wheel_radius_m
        for drive, wheel in ((self.left, config.left), (self.right, config.right)):
            commission(drive, wheel.units(), coast_radps2)
        ring = config.ring
        sensor_count = ring_layout(
            cantools.database.load_file(str(ring.dbc_path)),  # type: ignore[arg-type]
            ring.dbc_path,
            ring.message,
            ring.status_message or None,
        ).count
        self.ring = EmulatedRangeRing(
            self.network,
            ring.dbc_path,
            ring.message,
            ring.status_message or None,
            RangeSensor(
                beams=sensor_count,
                fov_rad=math.radians(ring.fov_deg),
                range_max_m=ring.range_max_m,
                range_min_m=ring.range_min_m,
                seed=beams_seed,
            ),
            ring_rate_hz,
        )
        self._pose = arena.start
        self._collided = False
        self._units = (config.left.units(), config.right.units())

    def _thread_targets(self) -> list[tuple[Callable[[], None], str]]:
        return [(self._physics, "can-base-physics"), (self._ring_loop, "can-ring")]

    def truth(self) -> BaseTruth:
        """The true pose and whether the robot touched an obstacle."""
        with self.lock:
            return BaseTruth(self._pose, self._collided)

    def wheel_speeds_counts(self) -> tuple[float, float]:
        """Actual velocities of the left and right drive (increments per second)."""
        with self.lock:
            return self.left.velocity_counts, self.right.velocity_counts

    # -- threads ---------------------------------------------------------------------------------
    def _on_sync(self, can_id: int, data: bytearray, timestamp: float) -> None:
        now = time.monotonic_ns()
        with self.lock:
            # move up to now first: the TPDOs carry the wheels' positions at this SYNC
            self._step(now)
            self.left.on_sync(now)
            self.right.on_sync(now)

    def _physics(self) -> None:
        while not self._stop.wait(self.physics_period_s):
            now = time.monotonic_ns()
            with self.lock:
                self._step(now)

    def _step(self, now: int) -> None:
        """Move the wheels and the robot from the last step to ``now`` (lock held)."""
        dt = (now - self._last_ns) / 1e9
        if dt <= 0.0:
            return
        self._last_ns = now
        r, track = self.config.wheel_radius_m, self.config.track_m
        ul, ur = self._units
        dl = self.left.advance(dt, now) * ul.rad_per_count * r
        dr = self.right.advance(dt, now) * ur.rad_per_count * r
        if self._collided:
            return
        pose = integrate_unicycle(self._pose, 0.5 * (dl + dr) / dt, (dr - dl) / track / dt, dt)
        if self.arena.world.collides(pose.x_m, pose.y_m, self.robot_radius_m):
            self._collided = True
        else:
            self._pose = pose

    def _ring_loop(self) -> None:
        ring = self.ring
        next_ns = time.monotonic_ns()
        period_ns = round(ring.period_s * 1e9)
        while not self._stop.is_set():
            with self.lock:
                pose = self._pose
            scan = ring.sensor.scan(self.arena.world, pose, 0)
            ring.send_sweep(scan.ranges_m.tolist())
            next_ns += period_ns
            now = time.monotonic_ns()
            if next_ns < now:
                next_ns = now
            self._stop.wait((next_ns - now) / 1e9)


def load_base_config(path: Path) -> tuple[CanBaseConfig, float]:
    """``[driver.can_base]`` and ``robot.radius_m`` of a service config file, read by the one
    config loader (the daemon's checks, errors naming the file and the key)."""
    config = load_config(path)
    options = config.driver_options
    if not isinstance(options, CanBaseConfig):
        raise ConfigError(f'{path}: driver.name: expected "can_base", got {config.driver!r}')
    return options, config.robot.radius_m


def main(argv: Sequence[str] | None = None) -> int:
    """Run the emulated base as its own process until SIGINT/SIGTERM."""
    parser = argparse.ArgumentParser(
        prog="python -m nfdrive.sim.emulators.can_devices", description=__doc__.splitlines()[0]
    )
    parser.add_argument("--config", type=Path, default=config_file("can_base.toml"))
    parser.add_argument("--arena", type=Path, default=config_file("arenas/paper_fig2.toml"))
    add_bus_arguments(parser)
    parser.add_argument("--ring-rate", type=float, default=25.0, help="sweeps per second")
    args = parser.parse_args(argv)
    try:
        config, radius = load_base_config(args.config)
        config = dataclasses.replace(config, **bus_overrides(args))
        arena = load_arena(args.arena)
        base = EmulatedBase(config, arena, radius, ring_rate_hz=args.ring_rate)
    except (ConfigError, DriverInitializationError, ValueError) as exc:
        print(f"can_devices: error: {exc}", file=sys.stderr)
        return 2
    banner = (
        f"emulated base on {config.interface}:{config.channel}: drives {config.left.node_id}, "
        f"{config.right.node_id}, ring 0x{base.ring.layout.frame_id:03X}, arena {arena.name}"
    )

    def report() -> str:
        truth = base.truth()
        return (
            f"pose {truth.pose.x_m:8.2f} {truth.pose.y_m:8.2f} {truth.pose.yaw_rad:+.2f}"
            f"{'  COLLIDED' if truth.collided else ''}"
        )

    return run_until_signal(base, banner, report)


if __name__ == "__main__":
    sys.exit(main())
