"""The master's side of a set of CiA 402 drives on one CAN bus, shared by the CAN drivers.

:class:`Cia402Master` owns what the differential base and the arm have in common: the bus
(opened from config, or given), the gated canopen network and its notifier, the master's own
NMT heartbeat, one :class:`Cia402Drive` per node in one mode of operation, the SYNC counter,
start-up over SDO, enabling, the cyclic "RPDO1 of every drive, then one SYNC", the stop (hold
or ramp, wait for standstill, then disable), the quick stop from any thread, and the link
checks (bus state, heartbeats, the drives' limits) and EMCY reports. A driver adds only what is
its own: the units of its axes, what it makes of the positions, extra frames (the range ring).

Fail-safe by the drives' own guards, configured at start-up: the master produces a heartbeat
(node ``master_node_id``, every ``master_heartbeat_period_s``; on SocketCAN from the kernel's
broadcast manager, so it ends with the process) and every drive's heartbeat consumer (0x1016)
watches it with ``heartbeat_misses`` periods of timeout, reacting by a quick stop (0x6007 = 3)
and NMT PRE-OPERATIONAL (0x1029:01 = 0): a killed daemon, a dead bus or a cut cable stops the
drives without any help from this process. The RPDO deadline (0x1400:05) is kept as a second
guard for drives that act on it. Any failure of start-up, reset or enable disables every drive
it touched (SWITCH ON DISABLED), so none is left energised.

Threads: the notifier's thread runs the frame gate and every callback (TPDOs, heartbeats, EMCY);
faults found there go to ``on_fault`` (the driver's ``_report_fault``), which must not block and
which the drivers answer by :meth:`Cia402Master.halt`. Everything else runs on the loop's thread.
"""

from __future__ import annotations

import contextlib
import enum
import logging
import threading
import time
from collections import deque
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import can
from can.broadcastmanager import CyclicSendTaskABC
from canopen.emcy import EmcyError

from nfdrive.drivers.can.bus import FrameGate, GateCounters, GatedNetwork, open_bus
from nfdrive.drivers.can.cia402 import (
    CW_ENABLE_OPERATION,
    CW_QUICK_STOP,
    NMT_OPERATIONAL,
    NMT_STATE_NAMES,
    SW_INTERNAL_LIMIT,
    Cia402Drive,
    DriveMode,
    DriveSample,
    DriveUnits,
    SyncClock,
)
from nfdrive.drivers.can.common import load_eds
from nfdrive.errors import (
    DriverError,
    DriverInitializationError,
    DriverOperationError,
    DriverStateError,
    DriverTimeoutError,
)

if TYPE_CHECKING:
    from nfdrive.drivers.can.common import CanLinkOptions

log = logging.getLogger("nfdrive.drivers.can")


class _Unjudged(enum.Enum):
    """A sample that cannot be judged (see ``Cia402Master._not_following``)."""

    UNKNOWN = enum.auto()


UNKNOWN = _Unjudged.UNKNOWN


@dataclass(frozen=True, slots=True)
class DriveSpec:
    """One drive as a driver sets it up: node, label, units, per-drive stop parameters."""

    node_id: int
    label: str
    units: DriveUnits
    #: The config key of its counts per revolution (for a refusal that names it).
    units_key: str
    #: The slow down ramp a disable brakes on (0x6084), increments/s^2.
    stop_decel_counts: float
    #: Below this speed the drive is at standstill, increments/s.
    standstill_counts: float


class Cia402Master:
    """A set of CiA 402 drives in one mode on one bus (see the module docstring).

    ``bus``: an open python-can bus to use instead of opening the configured one (tests); the
    master never shuts down a bus it did not open. ``on_warning``: where each warning goes
    (the driver's ``_warn``, which logs it and hands it to the service's events); else logged.
    """

    #: Poll interval while waiting for heartbeats at start-up.
    POLL_S = 0.002
    #: The loop period assumed before it is measured, and the range a measurement may take: the
    #: cadence of the SYNCs of a stop.
    DEFAULT_PERIOD_S = 0.01
    PERIOD_RANGE_S = (0.001, 0.1)
    #: A drive follows when its velocity actual is within this share of its command (or its
    #: standstill speed) of one of the last commands.
    TRACKING_TOLERANCE = 0.1

    def __init__(
        self,
        settings: CanLinkOptions,
        on_fault: Callable[[BaseException], None],
        *,
        bus: can.BusABC | None = None,
        on_warning: Callable[[str], None] | None = None,
    ) -> None:
        self.settings = settings
        self._on_fault = on_fault
        self._on_warning = on_warning
        self._given_bus = bus
        self._bus: can.BusABC | None = None
        self._network: GatedNetwork | None = None
        self._notifier: can.Notifier | None = None
        self._gate: FrameGate | None = None
        self._heartbeat: CyclicSendTaskABC | None = None
        self._drives: tuple[Cia402Drive, ...] | None = None
        self._specs: tuple[DriveSpec, ...] = ()
        self.mode = DriveMode.CYCLIC_SYNCHRONOUS_VELOCITY
        self.sync = SyncClock()
        self._tx_lock = threading.Lock()
        #: The drives are (being) enabled: cyclic frames go out, quick stops make sense.
        self.enabled = False
        #: A quick stop went out; no further targets until the next activation.
        self.halted = False
        #: Drives brought to SWITCHED ON by a start-up and not enabled or disabled since.
        self._energised = False
        #: Every warning so far (each also logged), oldest first.
        self.warnings: list[str] = []
        self._period_ns = round(self.DEFAULT_PERIOD_S * 1e9)
        self._last_cycle_ns = 0
        #: The targets sent with each of the last SYNCs of ``cycle``: ``(generation, targets)``.
        self._sent: deque[tuple[int, tuple[int, ...]]] = deque(maxlen=3)
        self._checked: dict[int, int] = {}
        self._off_since_ns: dict[int, int] = {}
        self._warned: set[int] = set()

    # -- what the drivers inspect ----------------------------------------------------------------
    @property
    def drives(self) -> tuple[Cia402Drive, ...]:
        """The drives, in the order given to :meth:`open`."""
        if self._drives is None:
            raise DriverStateError("CAN drives: none before configure")
        return self._drives

    @property
    def gate_counters(self) -> GateCounters:
        """The frame gate's counters (zeros before configure)."""
        gate = self._gate
        return gate.counters() if gate is not None else GateCounters(0, 0, 0, 0, 0)

    @property
    def period_s(self) -> float:
        """The loop's period as measured between cyclic SYNCs (the default before any)."""
        return self._period_ns / 1e9

    def measure_rx_cpu(self, on: bool = True) -> None:
        """Count the receive thread's CPU time per frame (for benchmarks)."""
        if self._gate is not None:
            self._gate.measure_cpu = on

    def warn(self, text: str) -> None:
        """Record a warning and pass it on to ``on_warning`` (else log it)."""
        self.warnings.append(text)
        if self._on_warning is not None:
            self._on_warning(text)
        else:
            log.warning("%s", text)

    # -- configure -------------------------------------------------------------------------------
    def open(self, drives: Sequence[DriveSpec], mode: DriveMode) -> FrameGate:
        """Open the bus and set up the drives; returns the gate, on which the caller may admit
        frames of its own before :meth:`listen`."""
        settings = self.settings
        od = load_eds(settings.eds_path, error=DriverInitializationError)
        bus = self._given_bus
        if bus is None:
            bus = open_bus(settings.interface, settings.channel, settings.bitrate)
        self._bus = bus
        network = GatedNetwork(bus, settings.send_timeout_s)
        self._network = network
        gate = FrameGate(network, self._on_fault)
        self._gate = gate
        self.mode = mode
        self._specs = tuple(drives)
        made = tuple(
            Cia402Drive(network, s.node_id, s.label, od, mode, self.sync, s.units, s.units_key)
            for s in drives
        )
        self._drives = made
        for drive in made:
            for can_id, length in drive.expected_frames().items():
                gate.expect(can_id, length)
            drive.node.emcy.add_callback(self._emcy_callback(drive))
        # our own heartbeat, echoed by SocketCAN to our other sockets: expected, dropped
        gate.expect(0x700 + settings.master_node_id, 1, lambda msg: None)
        return gate

    def listen(self) -> None:
        """Start receiving (the notifier thread) and producing the master's heartbeat: a
        boot-up message, then OPERATIONAL (0x05) every ``master_heartbeat_period_s``."""
        bus = self._bus
        assert bus is not None
        assert self._gate is not None
        assert self._network is not None
        self._notifier = can.Notifier(bus, [self._gate], timeout=0.1)
        cob_id = 0x700 + self.settings.master_node_id
        try:
            self._network.send_message(cob_id, bytes([0x00]))
            self._heartbeat = bus.send_periodic(
                can.Message(arbitration_id=cob_id, data=[NMT_OPERATIONAL], is_extended_id=False),
                self.settings.master_heartbeat_period_s,
                store_task=False,
            )
        except can.CanError as exc:
            raise DriverInitializationError(
                f"CAN: cannot start the master's heartbeat (0x{cob_id:03X}): {exc}"
            ) from None

    def startup(self, then: Callable[[], None] | None = None) -> None:
        """Configure every drive over SDO (see :meth:`Cia402Drive.startup`), wait for its
        OPERATIONAL heartbeat, then run the driver's own checks ``then``. Raises
        :class:`DriverInitializationError` naming node and object, after disabling every
        drive it touched."""
        settings = self.settings
        startup = settings.startup
        touched: list[Cia402Drive] = []
        try:
            try:
                for drive, spec in zip(self.drives, self._specs, strict=True):
                    touched.append(drive)
                    drive.startup(startup, spec.stop_decel_counts)
                    for text in drive.warnings:
                        self.warn(text)
            except can.CanError as exc:
                raise DriverInitializationError(f"CAN send failed during start-up: {exc}") from None
            limit_s = settings.heartbeat_period_s * settings.heartbeat_misses
            for drive in self.drives:
                deadline = time.monotonic() + limit_s
                while drive.heartbeat_state != NMT_OPERATIONAL:
                    if time.monotonic() > deadline:
                        raise DriverInitializationError(
                            f"{drive.name}: no OPERATIONAL heartbeat within {limit_s:.3f} s "
                            f"after setting 0x1017 producer heartbeat time"
                        )
                    threading.Event().wait(self.POLL_S)
            if then is not None:
                then()
        except DriverError:
            self._disable_quietly(touched)
            raise
        self._energised = True

    def restart(self, then: Callable[[], None] | None = None) -> None:
        """After a fault: the whole start-up again, the drives left disabled (and, if it fails,
        every drive it touched disabled)."""
        self.enabled = False
        self.startup(then)
        self.halted = False

    def _disable_quietly(self, drives: Iterable[Cia402Drive]) -> None:
        """Disable voltage on each drive over SDO, whatever fails (it is already failing)."""
        for drive in drives:
            with contextlib.suppress(DriverError, can.CanError):
                drive.disable_voltage()
        self._energised = False

    # -- activate / deactivate -------------------------------------------------------------------
    def enable(self) -> None:
        """Walk every drive to OPERATION ENABLED, send the first RPDOs holding each drive where
        it is (zero speed, or its actual position) and a SYNC, and wait for every TPDO1. On a
        failure every drive is disabled (none has moved yet)."""
        settings = self.settings
        # Enabled from the first drive on: if a later one fails, halt() and stop() must still
        # reach those already in OPERATION ENABLED.
        self.enabled = True
        self._energised = False
        self._sent.clear()
        self._checked.clear()
        self._off_since_ns.clear()
        self._warned.clear()
        try:
            try:
                for drive in self.drives:
                    drive.walk_to("OPERATION ENABLED", settings.state_timeout_s)
                holds = [drive.hold_target() for drive in self.drives]
                with self._tx_lock:
                    self.halted = False
                    for drive, target in zip(self.drives, holds, strict=True):
                        drive.set_rpdo(CW_ENABLE_OPERATION, target)
                        drive.transmit()
                    generation = self._send_sync()
            except can.CanError as exc:
                raise DriverInitializationError(f"CAN send failed on activation: {exc}") from None
            for drive in self.drives:
                if not drive.wait_for_tpdo(generation, settings.first_data_timeout_s):
                    raise DriverInitializationError(
                        f"{drive.name}: no TPDO1 (COB-ID 0x{0x180 + drive.node_id:03X}) within "
                        f"{settings.first_data_timeout_s} s of a SYNC"
                    )
        except DriverError:
            self._disable_quietly(self.drives)
            raise

    def stop(self, ramp: Iterable[Sequence[int]] = ()) -> None:
        """Stop safely, then disable: send ``ramp`` (the targets of each step, one step per
        loop period), then hold the last targets (zero speed, or the last commanded position)
        until every drive reports standstill (velocity actual below its standstill speed) or
        ``standstill_timeout_s`` passes (then a quick stop, a warning); only then disable each
        drive over SDO (shutdown, which brakes on its own ramp too). After a halt (that quick
        stop, or one of a fault) the drives stop by their quick stop: the disable waits for it
        (:meth:`_disable_after_quick_stop`). Whatever fails is a warning: a drive this cannot
        reach stops by its heartbeat consumer once the master's heartbeat ends
        (:meth:`close`)."""
        if not self.enabled:
            return
        if not self.halted:
            try:
                for targets in ramp:
                    self.cycle(targets, measure=False)
                    threading.Event().wait(self.period_s)
                still = self._hold_until_standstill()
            except DriverError as exc:
                self.warn(f"CAN: the stop failed ({exc}): quick stop")
                still = False
            if not still:
                self.warn(
                    f"CAN drives not at standstill {self.settings.standstill_timeout_s} s "
                    f"after the stop: quick stop before disabling"
                )
                self.halt()
        self.enabled = False
        deadline = time.monotonic() + self.settings.standstill_timeout_s
        for drive, spec in zip(self.drives, self._specs, strict=True):
            try:
                if self.halted:
                    self._disable_after_quick_stop(drive, spec, deadline)
                else:
                    drive.disable()
            except (DriverError, can.CanError) as exc:
                self.warn(
                    f"{drive.name}: not disabled ({exc}); it stops by its heartbeat consumer "
                    f"once the master's heartbeat ends"
                )

    def _disable_after_quick_stop(
        self, drive: Cia402Drive, spec: DriveSpec, deadline: float
    ) -> None:
        """Disable a quick-stopped drive once its quick stop is done (CiA 402, read over SDO
        until ``deadline``): a quick stop by 0x605A option 1 to 4 ends in SWITCH ON DISABLED by
        itself (transition 12), where a shutdown would switch it back on to READY TO SWITCH ON
        (transition 2); by option 5 to 8 it stays in QUICK STOP ACTIVE, holding, and is
        disabled by disable voltage (transition 12) once it stands. While it still brakes a
        shutdown is no transition of QUICK STOP ACTIVE: it is left to its quick stop (a
        warning). One the quick stop did not reach (still OPERATION ENABLED) is shut down,
        braking on its slow down ramp (0x605B = 1)."""
        while True:
            state, speed = drive.state_and_speed()
            braking = state == "FAULT REACTION ACTIVE" or (
                state == "QUICK STOP ACTIVE" and abs(speed) > spec.standstill_counts
            )
            if not braking or time.monotonic() > deadline:
                break
            threading.Event().wait(self.period_s)
        if state == "QUICK STOP ACTIVE" and not braking:
            drive.disable_voltage()
        elif state == "OPERATION ENABLED":
            drive.disable()
        elif braking:
            self.warn(
                f"{drive.name}: still braking by its quick stop ({state}, velocity actual "
                f"{speed} increments/s) {self.settings.standstill_timeout_s} s after it: "
                f"left to it"
            )

    def _hold_until_standstill(self) -> bool:
        """Cycle the current targets until every drive's velocity actual of a SYNC after the
        first hold is below its standstill speed; False after ``standstill_timeout_s``."""
        deadline = time.monotonic() + self.settings.standstill_timeout_s
        first = self.sync.generation + 1
        while True:
            targets = [drive.current_target() for drive in self.drives]
            generation = self.cycle(targets, measure=False)
            for drive in self.drives:
                drive.wait_for_tpdo(generation, self.period_s)
            samples = [drive.sample() for drive in self.drives]
            if all(
                s.velocity_generation >= first
                and abs(s.velocity_counts_per_s) <= spec.standstill_counts
                for s, spec in zip(samples, self._specs, strict=True)
            ):
                return True
            if time.monotonic() > deadline:
                return False
            threading.Event().wait(self.period_s)

    def halt(self) -> None:
        """Quick-stop every drive now (any thread); the drives' own guards back it up."""
        if not self.enabled or self._drives is None:
            return
        with self._tx_lock:
            if self.halted:
                return
            self.halted = True
            # Each drive on its own, then the SYNC whatever failed: one frame that cannot go
            # out must not keep the quick stop from the others. Where none goes out (the bus
            # is gone) the drives stop by their heartbeat consumer.
            for drive in self._drives:
                with contextlib.suppress(can.CanError):
                    drive.set_rpdo(CW_QUICK_STOP, drive.halt_target())
                    drive.transmit()
            with contextlib.suppress(can.CanError):
                self._send_sync()

    def close(self) -> None:
        """Quick-stop (or disable drives started but never enabled), stop the heartbeat and
        receiving, shut down a bus we opened. Idempotent."""
        try:
            self.halt()
            if self._energised and not self.enabled:
                self._disable_quietly(self.drives)
        finally:
            heartbeat, self._heartbeat = self._heartbeat, None
            if heartbeat is not None:
                heartbeat.stop()
            notifier, self._notifier = self._notifier, None
            if notifier is not None:
                notifier.stop()
            bus, self._bus = self._bus, None
            if bus is not None and self._given_bus is None:
                bus.shutdown()

    # -- cyclic ----------------------------------------------------------------------------------
    def cycle(self, targets: Sequence[int], *, measure: bool = True) -> int:
        """RPDO1 of every drive (enable operation, its target), then one SYNC: the drives apply
        the targets at that SYNC and answer with their TPDOs. Nothing goes out after a halt.
        Returns the SYNC's number; ``measure``: a SYNC of the loop (its interval is the
        loop's period)."""
        try:
            with self._tx_lock:
                if self.halted:
                    return self.sync.generation
                for drive, target in zip(self.drives, targets, strict=True):
                    drive.set_rpdo(CW_ENABLE_OPERATION, target)
                    drive.transmit()
                generation = self._send_sync()
                self._sent.append((generation, tuple(targets)))
        except can.CanError as exc:
            settings = self.settings
            raise DriverTimeoutError(
                f"CAN send failed on {settings.interface}:{settings.channel}: "
                f"{type(exc).__name__}: {exc}"
            ) from None
        now = self.sync.sync_ns
        if measure:
            if self._last_cycle_ns:
                low, high = self.PERIOD_RANGE_S
                interval = min(max(now - self._last_cycle_ns, low * 1e9), high * 1e9)
                self._period_ns = round(0.9 * self._period_ns + 0.1 * interval)
            self._last_cycle_ns = now
        return generation

    def _send_sync(self) -> int:
        """Send one SYNC (the caller holds ``_tx_lock``); returns its number."""
        assert self._network is not None
        self.sync.tick(time.monotonic_ns())
        self._network.sync.transmit()
        return self.sync.generation

    def samples(self, now_mono_ns: int | None = None) -> list[DriveSample]:
        """The newest TPDO values of every drive; while the drives are enabled, raises if a
        drive left OPERATION ENABLED, or has been at its internal limit or not following its
        commands for ``limit_fault_s`` (a warning after a quarter of it)."""
        drives = self.drives
        samples = [drive.sample() for drive in drives]
        if self.enabled:
            now = time.monotonic_ns() if now_mono_ns is None else now_mono_ns
            for k, (drive, sample) in enumerate(zip(drives, samples, strict=True)):
                drive.check_enabled(sample)
                self._check_following(k, drive, sample, now)
        return samples

    def _check_following(self, k: int, drive: Cia402Drive, sample: DriveSample, now: int) -> None:
        """Statusword bit 11 (internal limit active), and in CSV a velocity actual away from
        every one of the last commands: for a quarter of ``limit_fault_s`` a warning, for all
        of it a fault. Each new sample is judged once; one that cannot be judged (a late TPDO2)
        changes nothing."""
        if not sample.generation or self._checked.get(k) == sample.generation:
            return
        self._checked[k] = sample.generation
        problem: str | None = None
        if sample.statusword & SW_INTERNAL_LIMIT:
            problem = f"internal limit active (statusword 0x{sample.statusword:04X}, bit 11)"
        elif self.mode is DriveMode.CYCLIC_SYNCHRONOUS_VELOCITY:
            verdict = self._not_following(k, sample)
            if verdict is UNKNOWN:
                return
            problem = verdict
        if problem is None:
            self._off_since_ns.pop(k, None)
            self._warned.discard(k)
            return
        since = self._off_since_ns.setdefault(k, now)
        limit_s = self.settings.limit_fault_s
        if now - since >= limit_s * 1e9:
            raise DriverOperationError(f"{drive.name}: {problem} for {limit_s} s")
        if now - since >= limit_s * 0.25e9 and k not in self._warned:
            self._warned.add(k)
            self.warn(f"{drive.name}: {problem}")

    def _not_following(self, k: int, sample: DriveSample) -> str | _Unjudged | None:
        """Why the velocity actual of ``sample`` matches none of the commands in force around
        its SYNC (the one applied there and the two before: a drive reports the speed it had,
        which answers an earlier command), None if it matches, UNKNOWN if the TPDO2 came too
        late to tell which SYNC it answers (more than half a period after it)."""
        if (
            sample.velocity_generation != sample.generation
            or sample.velocity_lag_ns > self._period_ns // 2
        ):
            return UNKNOWN
        commands = [t[k] for g, t in self._sent if sample.generation - 2 <= g <= sample.generation]
        if not commands:
            return UNKNOWN
        actual = sample.velocity_counts_per_s
        tolerance = max(
            self.TRACKING_TOLERANCE * max(abs(c) for c in commands),
            self._specs[k].standstill_counts,
        )
        if min(commands) - tolerance <= actual <= max(commands) + tolerance:
            return None
        return f"velocity actual {actual} increments/s, commanded {commands[-1]}: not following"

    # -- link and faults -------------------------------------------------------------------------
    def check_link(self, now_mono_ns: int) -> None:
        """Raise on a bus in error passive / bus off, a heartbeat missing for too long, or a
        drive whose heartbeat reports a state other than OPERATIONAL."""
        bus = self._bus
        if bus is not None:
            state = bus.state
            if state is can.BusState.ERROR:
                raise DriverOperationError("CAN bus off (bus state ERROR)")
            if state is can.BusState.PASSIVE:
                raise DriverOperationError("CAN controller error passive (bus state PASSIVE)")
        settings = self.settings
        limit_ns = round(settings.heartbeat_period_s * settings.heartbeat_misses * 1e9)
        for drive in self.drives:
            age_ns = now_mono_ns - drive.heartbeat_ns
            if age_ns > limit_ns:
                raise DriverTimeoutError(
                    f"{drive.name}: no heartbeat for {age_ns / 1e9:.3f} s "
                    f"({settings.heartbeat_misses} periods of {settings.heartbeat_period_s} s)"
                )
            if drive.heartbeat_state != NMT_OPERATIONAL:
                state_name = NMT_STATE_NAMES.get(drive.heartbeat_state, "unknown")
                raise DriverOperationError(
                    f"{drive.name}: heartbeat reports NMT state {state_name} "
                    f"(0x{drive.heartbeat_state:02X}), not OPERATIONAL"
                )

    def _emcy_callback(self, drive: Cia402Drive) -> Callable[[EmcyError], None]:
        def on_emcy(error: EmcyError) -> None:
            self._on_emcy(drive, error.code, error.register)

        return on_emcy

    def _on_emcy(self, drive: Cia402Drive, code: int, register: int) -> None:
        if code & 0xFF00 == 0:
            return  # error reset: no error any more
        description = EmcyError(code, register, b"", 0.0).get_desc()
        self._on_fault(
            DriverOperationError(
                f"{drive.name}: EMCY 0x{code:04X} ({description or 'unknown'}), "
                f"error register 0x{register:02X}"
            )
        )


__all__ = ["Cia402Master", "DriveSpec"]
