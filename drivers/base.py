"""The driver base class, in the template-method style of python-can's ``BusABC``.

The public lifecycle and I/O methods live here and enforce the state machine; a backend
overrides only the protected hooks.

A backend **must** implement:
    ``_read(now_ns)``  return the newest observation,
    ``_write(command)`` send a command to the device.
A backend **may** implement:
    ``_configure()``, ``_activate()``, ``_deactivate()``, ``_close()`` (each defaults to nothing),
    ``_reset()`` (recovery from a fault by the device's start-up; without it the service replaces
    a faulted driver by a new instance), and call ``_report_fault(exc)`` from its threads;
    ``authority_lost()`` (a device that someone else can take over: the service stops and
    faults while it answers), ``diagnostics()`` (its counters, for the service's diagnostics
    and log), and call ``_warn(text)`` for what the operator should know but that stops nothing.

Lifecycle (ros2_control's hardware lifecycle)::

    UNCONFIGURED --configure--> INACTIVE --activate--> ACTIVE
         ACTIVE --deactivate--> INACTIVE;   any --close--> CLOSED
    a fault in any hook, or reported from a thread, moves the driver to FAULT

Commands are accepted only while ACTIVE. A fault reported by a background thread is stored
and re-raised on the loop's side at the next ``read``/``write``/``check``, so no thread dies
silently. ``close()`` is idempotent and the driver is a context manager.
"""

from __future__ import annotations

import enum
import logging
import threading
from abc import ABC, abstractmethod
from collections.abc import Callable
from types import TracebackType
from typing import Any, Generic, Self, TypeVar

from nfdrive.errors import DriverError, DriverOperationError, DriverStateError
from nfdrive.interfaces import Goal2D, WorldGeometry

#: Where drivers' warnings go (besides the service's events): stderr when nothing is set up.
log = logging.getLogger("nfdrive.drivers")

ObsT = TypeVar("ObsT")
CmdT = TypeVar("CmdT")
R = TypeVar("R")


class DriverState(enum.Enum):
    """Lifecycle state of a driver."""

    UNCONFIGURED = "unconfigured"
    INACTIVE = "inactive"
    ACTIVE = "active"
    FAULT = "fault"
    CLOSED = "closed"


class Driver(ABC, Generic[ObsT, CmdT]):
    """Base class of every driver: lifecycle, command gating and fault hand-over."""

    #: Registry name of the backend, set by subclasses.
    name: str = "abstract"
    #: Which controller and service drive it: ``"planar"`` (a mobile base) or ``"arm"``.
    controller_kind: str = "planar"

    def __init__(self) -> None:
        self._state = DriverState.UNCONFIGURED
        self._fault: BaseException | None = None
        self._lock = threading.Lock()
        self._warnings: list[str] = []

    # -- lifecycle -------------------------------------------------------------------------
    @property
    def state(self) -> DriverState:
        """The current lifecycle state."""
        return self._state

    @property
    def fault(self) -> BaseException | None:
        """The fault that moved the driver to FAULT, if any."""
        return self._fault

    def configure(self) -> None:
        """Open and set up the device; UNCONFIGURED -> INACTIVE."""
        self._require(DriverState.UNCONFIGURED, "configure")
        self._guarded(self._configure)
        self._state = DriverState.INACTIVE

    def activate(self) -> None:
        """Start accepting commands; INACTIVE -> ACTIVE."""
        self._require(DriverState.INACTIVE, "activate")
        self._guarded(self._activate)
        self._state = DriverState.ACTIVE

    def deactivate(self) -> None:
        """Stop the device safely and stop accepting commands; ACTIVE -> INACTIVE."""
        if self._state is not DriverState.ACTIVE:
            return
        self._guarded(self._deactivate)
        self._state = DriverState.INACTIVE

    def close(self) -> None:
        """Release every resource. Idempotent; safe in any state."""
        if self._state is DriverState.CLOSED:
            return
        try:
            if self._state is DriverState.ACTIVE:
                self._deactivate()
        finally:
            self._state = DriverState.CLOSED
            self._close()

    @property
    def can_reset(self) -> bool:
        """Whether the backend can recover from a fault by itself (implements ``_reset``)."""
        return type(self)._reset is not Driver._reset

    def reset(self) -> None:
        """Recover from FAULT: the backend's ``_reset`` runs the device's start-up again (fault
        reset included); the driver is then INACTIVE, so ``activate()`` before commanding.
        Never moves anything. If the start-up fails, the driver stays in FAULT and the error
        is raised."""
        if self._state is DriverState.CLOSED or not self.can_reset:
            raise DriverStateError(f"driver {self.name!r}: cannot reset while {self._state.value}")
        self._state = DriverState.FAULT
        self._guarded(self._reset)
        with self._lock:
            self._fault = None
        self._state = DriverState.INACTIVE

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    # -- I/O ---------------------------------------------------------------------------------
    def read(self, now_ns: int) -> ObsT:
        """Return the newest observation at loop time ``now_ns``."""
        self.check()
        if self._state not in (DriverState.INACTIVE, DriverState.ACTIVE):
            raise DriverStateError(f"driver {self.name!r}: cannot read while {self._state.value}")
        return self._guarded(lambda: self._read(now_ns))

    def write(self, command: CmdT) -> None:
        """Send a command; allowed only while ACTIVE."""
        self.check()
        if self._state is not DriverState.ACTIVE:
            raise DriverStateError(
                f"driver {self.name!r}: commands are accepted only while active, "
                f"not while {self._state.value}"
            )
        self._guarded(lambda: self._write(command))

    def check(self) -> None:
        """Re-raise a fault that a background thread reported."""
        with self._lock:
            fault = self._fault
        if fault is not None:
            self._state = DriverState.FAULT
            if isinstance(fault, DriverError):
                raise fault
            raise DriverOperationError(f"driver {self.name!r}: {fault}") from fault

    def _report_fault(self, exc: BaseException) -> None:
        """Record a fault from any thread; the loop sees it at its next call."""
        with self._lock:
            if self._fault is None:
                self._fault = exc

    @classmethod
    def check_config(cls, config: Any) -> None:
        """Validate the options beyond their types, without touching hardware (``nfdrive
        check``): e.g. that referenced files load. Raises ConfigError; may be overridden."""

    # -- what the service consults every tick ----------------------------------------------
    def authority_lost(self) -> str | None:
        """Why the device does not take our commands now, or took them away since the last
        call (a pilot's mode change, a disarm, the device's own failsafe), else None.

        The service stops and faults while this is not None; motion needs ``cmd/reset`` and
        ``cmd/resume`` after it. Devices nobody else can command return None (the default)."""
        return None

    def diagnostics(self) -> dict[str, int | float | str]:
        """The backend's counters and health (bad frames, refused requests, ...), for the
        service's ``diagnostics`` and log; empty by default."""
        return {}

    def take_warnings(self) -> list[str]:
        """The warnings reported since the last call (oldest first), for the service's events."""
        with self._lock:
            warnings, self._warnings = self._warnings, []
        return warnings

    def _warn(self, text: str) -> None:
        """Something the operator should know that stops nothing (any thread)."""
        log.warning("nfdrive: %s: warning: %s", self.name, text)
        with self._lock:
            self._warnings.append(text)

    # -- what a backend may know of its world ----------------------------------------------
    def suggested_goal(self) -> Goal2D | None:
        """A goal the backend brings with it (a simulated arena's target); None on hardware."""
        return None

    def world_geometry(self) -> WorldGeometry | None:
        """Ground-truth obstacles, known only to simulated backends; None on hardware."""
        return None

    # -- hooks -------------------------------------------------------------------------------
    def _configure(self) -> None:
        """Open the device (may be overridden)."""

    def _activate(self) -> None:
        """Enable the device (may be overridden)."""

    def _deactivate(self) -> None:
        """Bring the device to a safe stop (may be overridden)."""

    def _close(self) -> None:
        """Release resources (may be overridden); called once."""

    def _reset(self) -> None:
        """Bring a faulted device back to the configured state (may be overridden)."""
        raise NotImplementedError

    @abstractmethod
    def _read(self, now_ns: int) -> ObsT:
        """Return the newest observation (must be implemented)."""

    @abstractmethod
    def _write(self, command: CmdT) -> None:
        """Send a command to the device (must be implemented)."""

    # -- helpers -----------------------------------------------------------------------------
    def _require(self, state: DriverState, action: str) -> None:
        self.check()
        if self._state is not state:
            raise DriverStateError(
                f"driver {self.name!r}: cannot {action} while {self._state.value} "
                f"(needs {state.value})"
            )

    def _guarded(self, fn: Callable[[], R]) -> R:
        try:
            return fn()
        except DriverError as exc:
            self._report_fault(exc)
            self._state = DriverState.FAULT
            raise
