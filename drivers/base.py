"""The driver base classes, in the template-method style of python-can's ``BusABC``.

The public lifecycle and I/O methods live here and enforce the state machine; a backend
overrides only the protected hooks. A backend derives from its robot kind's base:
:class:`PlanarDriver` (a mobile base: pose and ranges in, velocity commands out) or
:class:`ArmDriver` (a 7-DOF arm: joint positions in, joint position targets out). The kind
follows from that class: the service picks the controller, the gate and the log for it.

The registry builds every driver with one call, ``Cls.create(options, context)``: its options
(the ``Config`` dataclass parsed from ``[driver.<name>]``) and a :class:`DriverContext` (the
loop's period, the robot). ``Cls.check_config(options, context)`` runs at every config load,
before anything starts: the options beyond their types (files that must load) and the
driver's deadlines against the loop period.

``write`` is the same for every driver: the state check, then the kind's ``_gate`` (the
command finite and within the robot's or the arm's limits: clamped for a base, refused beyond
the joint limits for an arm), then the backend's ``_write``.

A backend **must** implement:
    ``_read(now_ns)``  return the newest observation,
    ``_write(command)`` send a (gated) command to the device.
A backend **may** implement:
    ``_configure()``, ``_activate()``, ``_deactivate()``, ``_close()`` (each defaults to nothing),
    ``_reset()`` (recovery from a fault by the device's start-up; without it the service replaces
    a faulted driver by a new instance), ``check_config``, and call ``_report_fault(exc)`` from
    its threads; ``authority_lost()`` (a device that someone else can take over: the service
    stops and faults while it answers), ``diagnostics()`` (its counters, for the service's
    diagnostics and log), and call ``_warn(text)`` for what the operator should know but that
    stops nothing.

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
import math
import threading
from abc import abstractmethod
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, ClassVar, Generic, Protocol, Self, TypeVar

import numpy as np

from nfdrive.closing import Closing
from nfdrive.errors import ConfigError, DriverError, DriverOperationError, DriverStateError
from nfdrive.interfaces import (
    ArmGoal,
    ArmObservation,
    Goal2D,
    JointCommand,
    PlanarObservation,
    RobotSpec,
    VelocityCommand,
    WorldGeometry,
    require,
)
from nfdrive.kinematics.arm import ARM_MODELS, JOINTS, ArmModel
from nfdrive.kinematics.geometry import Obstacles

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


@dataclass(frozen=True, slots=True)
class DriverContext:
    """What the service builds a driver with, besides its options."""

    #: The loop's period (one ``read`` and one ``write`` per period).
    period_ns: int
    #: The robot a mobile base's driver drives (``[robot]``); None for an arm, whose model is
    #: its driver's own (its options name it).
    robot: RobotSpec | None = None
    #: Where messages name the driver's options: the config file and ``driver.<name>``.
    source: str = "<config>"
    key: str = "driver"

    @property
    def period_s(self) -> float:
        """The loop's period in seconds."""
        return self.period_ns / 1e9

    def refuse(self, option: str, expected: str, got: str) -> ConfigError:
        """The error for an option that does not fit, naming the file and its key."""
        return ConfigError(f"{self.source}: {self.key}.{option}: expected {expected}, got {got}")


class Driver(Closing, Generic[ObsT, CmdT]):
    """Base class of every driver: lifecycle, command gating and fault hand-over."""

    #: Registry name of the backend, set by subclasses.
    name: str = "abstract"
    #: The options dataclass parsed from ``[driver.<name>]`` (None: the driver takes none).
    Config: ClassVar[type[Any] | None] = None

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

    # -- I/O ---------------------------------------------------------------------------------
    def read(self, now_ns: int) -> ObsT:
        """Return the newest observation at loop time ``now_ns``."""
        self.check()
        if self._state not in (DriverState.INACTIVE, DriverState.ACTIVE):
            raise DriverStateError(f"driver {self.name!r}: cannot read while {self._state.value}")
        return self._guarded(lambda: self._read(now_ns))

    def write(self, command: CmdT) -> None:
        """Send a command; allowed only while ACTIVE. The kind's gate checks it first (a bad
        one moves the driver to FAULT, and nothing is sent)."""
        self.check()
        if self._state is not DriverState.ACTIVE:
            raise DriverStateError(
                f"driver {self.name!r}: commands are accepted only while active, "
                f"not while {self._state.value}"
            )
        self._guarded(lambda: self._write(self._gate(command)))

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
    @abstractmethod
    def create(cls, options: Any, context: DriverContext) -> Self:
        """A driver (not configured yet) for ``options`` in ``context``: the registry's one
        constructor. Each kind's base says what its drivers take."""

    @classmethod
    def check_config(cls, options: Any, context: DriverContext) -> None:
        """Validate the options beyond their types, without touching hardware, at every config
        load: e.g. that referenced files load, and that the driver's deadlines fit the loop
        period. Raises ConfigError naming the key; may be overridden."""

    @classmethod
    def options_goal(cls, options: Any) -> Any:
        """The goal the options bring (a simulated arena's or scene's target), read without
        touching the device (``nfdrive check``, the banner); None by default, as on hardware."""
        return None

    @classmethod
    def describe(cls, options: Any) -> tuple[str, ...]:
        """What ``nfdrive check`` says of the driver, a line each in plain words: where it
        connects, and the guards it configures on the device (what stops the robot when our
        process or the link is lost). Nothing by default; may be overridden."""
        return ()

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
        """Send a command, already gated, to the device (must be implemented)."""

    def _gate(self, command: CmdT) -> CmdT:
        """The command checked (and clamped) before ``_write``; each kind's base says how."""
        return command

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


class PlanarDriver(Driver[PlanarObservation, VelocityCommand]):
    """A mobile base's driver: pose and range scan in, a velocity command out.

    Built as ``Cls(options, robot)`` (``create`` takes the robot from the context). The gate:
    a non-finite command is refused (a fault), and speed and turn rate are clamped to the
    robot's limits.
    """

    def __init__(self, config: Any, robot: RobotSpec) -> None:
        super().__init__()
        self.config = config
        self.robot = robot

    @classmethod
    def create(cls, options: Any, context: DriverContext) -> Self:
        """``Cls(options, context.robot)``."""
        if context.robot is None:
            raise ConfigError(f"robot: missing key (driver {cls.name!r} drives a mobile base)")
        return cls(options, context.robot)

    def suggested_goal(self) -> Goal2D | None:
        """A goal the backend brings with it (a simulated arena's target); None on hardware."""
        return None

    def world_geometry(self) -> WorldGeometry | None:
        """Ground-truth obstacles, known only to simulated backends; None on hardware."""
        return None

    @property
    def seed(self) -> int | None:
        """The seed of a simulation's randomness (for the log and the result); None here."""
        return None

    def _gate(self, command: VelocityCommand) -> VelocityCommand:
        linear, angular = command.linear_mps, command.angular_radps
        if not (math.isfinite(linear) and math.isfinite(angular)):
            raise DriverOperationError(f"driver {self.name!r}: non-finite command {command}")
        v_max, w_max = self.robot.max_linear_mps, self.robot.max_angular_radps
        # float() also drops numpy scalars, so what a backend keeps holds plain floats.
        return VelocityCommand(
            float(min(max(linear, -v_max), v_max)), float(min(max(angular, -w_max), w_max))
        )


class ArmOptions(Protocol):
    """What an arm driver's options name: its model."""

    @property
    def arm_model(self) -> ArmModel:
        """The arm's kinematics, joint limits and link radii."""
        ...


class ArmScene:
    """A mixin of arm drivers' options dataclasses (``sim_arm``'s, ``can_arm``'s): the arm's model
    by name in :data:`~nfdrive.kinematics.arm.ARM_MODELS` and the static obstacle model as
    flat groups (base frame, m; see :meth:`Obstacles.from_flat`)."""

    __slots__ = ()
    model: str
    spheres: tuple[float, ...]
    boxes: tuple[float, ...]
    capsules: tuple[float, ...]

    def check_scene(self) -> None:
        """The model is known and the obstacle groups are whole (ValueError naming the key)."""
        require(self.model in ARM_MODELS, "model", f"one of {sorted(ARM_MODELS)}", self.model)
        Obstacles.from_flat(self.spheres, self.boxes, self.capsules)

    @property
    def arm_model(self) -> ArmModel:
        """The arm's kinematics, joint limits and link radii."""
        return ARM_MODELS[self.model]

    @property
    def obstacles(self) -> Obstacles:
        """The obstacle model."""
        return Obstacles.from_flat(self.spheres, self.boxes, self.capsules)


class ArmDriver(Driver[ArmObservation, JointCommand]):
    """A 7-DOF arm's driver: joint positions (and the obstacle model) in, joint position targets
    out (CiA 402 cyclic synchronous position).

    Built as ``Cls(options)``; the arm's model comes with its options (``arm_model``). The
    gate: seven finite targets within the model's joint limits (plus
    :attr:`LIMIT_SLACK_RAD`), else refused (a fault, nothing sent), as a drive's software
    limit switch would.
    """

    #: Slack on the joint limits for targets and readings, rad (rounding to increments).
    LIMIT_SLACK_RAD: ClassVar[float] = 1e-6

    def __init__(self, config: ArmOptions) -> None:
        super().__init__()
        self.config = config
        self.model: ArmModel = config.arm_model

    @classmethod
    def create(cls, options: Any, context: DriverContext) -> Self:
        """``Cls(options)``."""
        del context  # an arm's model is its options' own
        return cls(options)

    def suggested_goal(self) -> ArmGoal | None:
        """A goal the backend brings with it (a simulated scene's target), or None."""
        return None

    def joint_name(self, index: int) -> str:
        """How messages name joint ``index`` (0-based, base to flange)."""
        return f"joint {index + 1}"

    def _gate(self, command: JointCommand) -> JointCommand:
        target = np.asarray(command.positions_rad, dtype=np.float64)
        if target.shape != (JOINTS,) or not bool(np.all(np.isfinite(target))):
            raise DriverOperationError(f"driver {self.name!r}: bad joint targets {target}")
        limits = self.model.limits
        beyond = np.flatnonzero(np.abs(target) > limits + self.LIMIT_SLACK_RAD)
        if beyond.size:
            what = ", ".join(
                f"{self.joint_name(int(k))} {math.degrees(target[k]):.2f} deg "
                f"(limit +-{math.degrees(limits[k]):.1f})"
                for k in beyond
            )
            raise DriverOperationError(
                f"driver {self.name!r}: target beyond the joint limits refused: {what} (a drive "
                "refuses a target beyond the limits of its software limit switch)"
            )
        return command
