"""The base of the CAN drivers of CiA 402 drives (the differential base ``can_base``, the arm
``can_arm``): the one :class:`~nfdrive.drivers.can.master.Cia402Master` on their bus, and the
lifecycle, faults and recovery that come with it."""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from typing import Any, ClassVar

import can

from nfdrive.drivers.base import Driver, DriverContext
from nfdrive.drivers.can.bus import FrameGate, GateCounters
from nfdrive.drivers.can.cia402 import Cia402Drive, DriveMode
from nfdrive.drivers.can.common import CanLinkOptions, load_eds
from nfdrive.drivers.can.master import Cia402Master, DriveSpec
from nfdrive.errors import DriverStateError

__all__ = ["CanopenDriver"]


class CanopenDriver(Driver[Any, Any]):
    """The base of a CAN driver of CiA 402 drives: one :class:`Cia402Master` on its bus (see
    :mod:`nfdrive.drivers.can.master` for what it does and why).

    A driver derives from this and from its kind's base (``class CanBaseDriver(CanopenDriver,
    PlanarDriver)``), calls :meth:`_start_master` in its constructor and implements
    :meth:`_drive_specs` (node, label, units and stop parameters of each drive) and
    :meth:`_after_startup` (its own checks once the drives are configured); it may add frames
    of its own to the gate (:meth:`_admit`) and a stop ramp (:meth:`_stop_ramp`).

    A fault from any thread quick-stops every drive at once, then goes to the loop. The
    lifecycle: ``configure`` opens the bus and configures every drive over SDO,
    ``activate`` enables them holding where they are, ``deactivate`` stops (ramp, standstill,
    disable), ``close`` quick-stops what is still enabled; ``reset`` runs the start-up again.
    """

    #: The drives' mode of operation (CSV for wheels, CSP for joints).
    MODE: ClassVar[DriveMode]

    _master: Cia402Master

    def _start_master(self, options: CanLinkOptions, bus: can.BusABC | None) -> None:
        """The master on ``bus`` (tests), or on the configured one."""
        self._master = Cia402Master(options, self._report_fault, bus=bus, on_warning=self._warn)

    @classmethod
    def check_config(cls, options: Any, context: DriverContext) -> None:
        """The EDS loads; the RPDO deadline a drive may act on is longer than the loop period
        (one RPDO goes out per tick: a shorter deadline would quick-stop the drives between
        two of them)."""
        load_eds(options.eds_path)
        deadline_s = options.rpdo_deadline_s
        if deadline_s and deadline_s <= context.period_s:
            raise context.refuse(
                "rpdo_deadline_s",
                f"0 (off) or more than the loop period of {context.period_s:g} s "
                "(service.rate_hz): one RPDO goes out per tick",
                f"{deadline_s:g} s",
            )

    @classmethod
    def describe(cls, options: Any) -> tuple[str, ...]:
        """The bus, the heartbeats both ways, the RPDO deadline."""
        bus = f"CAN: python-can {options.interface} channel {options.channel}"
        if options.interface != "virtual":
            bus += f" at {options.bitrate // 1000} kbit/s"
        misses = options.heartbeat_misses
        deadline_s = options.rpdo_deadline_s
        return (
            bus,
            f"the drives heartbeat every {options.heartbeat_period_s:g} s; {misses} missed is "
            "a fault that stops the robot",
            f"the master (node {options.master_node_id}) heartbeats every "
            f"{options.master_heartbeat_period_s:g} s; a drive that hears none for "
            f"{options.consumer_timeout_ms} ms quick-stops by itself (0x1016, 0x6007)",
            f"RPDO deadline {deadline_s:g} s written to the drives (a drive that acts on it "
            "quick-stops without a set-point that long)"
            if deadline_s
            else "RPDO deadline off",
        )

    # -- what callers may inspect ----------------------------------------------------------------
    @property
    def all_drives(self) -> tuple[Cia402Drive, ...]:
        """The drives, in order (once configured)."""
        try:
            return self._master.drives
        except DriverStateError:
            raise DriverStateError(f"driver {self.name!r}: no drives before configure") from None

    @property
    def gate_counters(self) -> GateCounters:
        """The frame gate's counters."""
        return self._master.gate_counters

    @property
    def tpdo_counts(self) -> tuple[int, ...]:
        """TPDO1 frames received per drive (zeros before configure)."""
        try:
            return tuple(drive.tpdo_received for drive in self._master.drives)
        except DriverStateError:
            return (0,) * len(self._drive_specs())

    @property
    def warnings(self) -> list[str]:
        """What start-up and operation warned about (each also logged), oldest first."""
        return self._master.warnings

    def measure_rx_cpu(self, on: bool = True) -> None:
        """Count the receive thread's CPU time per frame (for benchmarks)."""
        self._master.measure_rx_cpu(on)

    # -- what a driver implements ----------------------------------------------------------------
    def _drive_specs(self) -> list[DriveSpec]:
        """Each drive as the master sets it up, in order."""
        raise NotImplementedError

    def _after_startup(self) -> None:
        """The driver's own checks once every drive is configured (over SDO)."""

    def _admit(self, gate: FrameGate) -> None:
        """Admit frames of the driver's own to the gate (before receiving starts)."""

    def _stop_ramp(self) -> Iterator[Sequence[int]]:
        """The targets of a stop, one per loop period, before the hold (none: hold at once)."""
        return iter(())

    # -- faults and lifecycle hooks ----------------------------------------------------------------
    def _report_fault(self, exc: BaseException) -> None:
        super()._report_fault(exc)
        self._master.halt()

    def _configure(self) -> None:
        self._admit(self._master.open(self._drive_specs(), self.MODE))
        self._master.listen()
        self._master.startup(self._after_startup)

    def _activate(self) -> None:
        self._master.enable()

    def _deactivate(self) -> None:
        self._master.stop(self._stop_ramp())

    def _close(self) -> None:
        self._master.close()

    def _reset(self) -> None:
        """After a fault: the whole start-up again (fault reset included), drives left disabled
        until ``activate()``, which enables them holding where they are. Never moves anything;
        raises :class:`DriverInitializationError` when a drive still cannot be brought up."""
        self._master.restart(self._after_startup)
