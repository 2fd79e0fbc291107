"""What both services (the mobile base's and the arm's) share beyond the loop: how a run ends,
its result, and the driver writes, faults, outcomes and events that every tick may produce."""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass
from typing import Any

from nfdrive.drivers import Driver
from nfdrive.errors import ConfigError, DriverError
from nfdrive.io.messages import Lifecycle
from nfdrive.runtime.clock import Clock


class Outcome(enum.Enum):
    """How a run ended."""

    REACHED = "reached"
    COLLISION = "collision"
    TIMEOUT = "timeout"
    #: The peak collapsed and the robot stood still for ``stall_timeout_s``.
    STOPPED = "stopped"
    FAULT = "fault"
    #: Stopped from outside (signal, ``--duration``) before any of the above.
    INTERRUPTED = "interrupted"


@dataclass(frozen=True)
class RunResult:
    """What ``nfdrive sim`` prints: the outcome and the numbers of the run."""

    outcome: Outcome
    reached: bool
    time_s: float
    reach_time_s: float | None
    ticks: int
    path_length_m: float
    min_clearance_m: float
    final_x_m: float
    final_y_m: float
    overruns: int
    skipped_ticks: int
    dropped_records: int
    wall_time_s: float
    ticks_per_s: float
    loop: dict[str, float]
    fault: str | None
    arena: str | None
    seed: int | None

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form."""
        out = {k: getattr(self, k) for k in self.__dataclass_fields__}
        out["outcome"] = self.outcome.value
        for key, value in out.items():
            if isinstance(value, float) and not math.isfinite(value):
                out[key] = None
        return out


class ServiceCore:
    """Driver writes, faults, outcomes: the parts of a tick that do not depend on the robot.

    A service sets ``state``, ``virtual``, ``clock``, ``driver`` and ``driver_name`` and keeps a
    tally with ``fault`` and ``outcome``; it implements ``_event``.
    """

    state: Lifecycle
    virtual: bool
    clock: Clock
    driver: Driver[Any, Any]
    driver_name: str
    source: str

    @property
    def fault_reason(self) -> str | None:
        """Why the service is in fault, if it is."""
        reason: str | None = self._tally.fault
        return reason

    def _event(self, now_ns: int, kind: str, detail: str) -> None:
        raise NotImplementedError

    def _on_fault(self) -> None:
        """Extra bookkeeping when the service enters FAULT (may be overridden)."""

    def _write(self, command: object) -> None:
        try:
            self.driver.write(command)
        except DriverError as exc:
            self._fault(self.clock.now_ns(), f"driver {self.driver_name}: {exc}")

    def _fault(self, now_ns: int, reason: str) -> None:
        if self.state is Lifecycle.FAULT:
            return
        self.state = Lifecycle.FAULT
        self._tally.fault = reason
        self._on_fault()
        self._event(now_ns, "fault", reason)
        if self.virtual:
            self._set_outcome(now_ns, Outcome.FAULT, reason)

    def _set_outcome(self, now_ns: int, outcome: Outcome, detail: str) -> None:
        if self._tally.outcome is None:
            self._tally.outcome = outcome
            self._event(now_ns, f"outcome_{outcome.value}", detail)

    def _missing_goal(self) -> ConfigError:
        return ConfigError(
            f"{self.source}: goal: missing key (driver {self.driver_name!r} brings no goal of "
            "its own)"
        )

    _tally: Any
