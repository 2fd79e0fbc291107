"""What a robot kind plugs into the one service (ros2_control's controller manager is the model:
one loop, and what differs between a base and an arm comes from the kind).

The service (:mod:`nfdrive.runtime.service`) owns the lifecycle, the loop, the commands, the
driver's restart and the shutdown; its telemetry (:mod:`nfdrive.runtime.telemetry`) the events,
the log and Zenoh. A kind (:class:`RobotKind`; the mobile base's in :mod:`nfdrive.kinds.planar`,
the arm's in :mod:`nfdrive.kinds.arm`) supplies, for one service:

- its config (the tables beyond the common ones) and its driver base class, by which a config's
  driver tells its kind;
- the controller (injectable: the navigation benchmark passes its own);
- the gate after the controller (stale data, limits) and the stop command (zero velocity, or
  the arm holding its last commanded position);
- what a tick means for the run (:class:`Judgement`: progress, clearance, reached, stalled);
- the tick record, the run header and the log layout, the ``status`` answer, the Zenoh
  telemetry and the status line;
- goal parsing and the tunables for ``cmd/goal`` and ``params``, and the place the robot holds
  while the service is idle (no goal yet).

A kind holds no driver state and no clock: it sees an observation, a command and a tick.
"""

from __future__ import annotations

import abc
import dataclasses
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from enum import StrEnum
from typing import Any, ClassVar, Generic, Protocol, TypeVar

from nfdrive.drivers.base import Driver
from nfdrive.io.layouts import LogLayout
from nfdrive.io.messages import ClockKind, Message
from nfdrive.runtime.config import Config
from nfdrive.schema import Where, parse_dataclass

__all__ = [
    "AnyKind",
    "ConfigTables",
    "Controller",
    "GoalParser",
    "Judgement",
    "RobotKind",
    "ServiceMode",
    "Tunable",
]

C = TypeVar("C", bound=Config)
O = TypeVar("O")  # noqa: E741 - the observation
K = TypeVar("K")  # the command
G = TypeVar("G")  # the goal


class TickView(Protocol):
    """What the service reads of every kind's tick record (a dataclass)."""

    __dataclass_fields__: ClassVar[dict[str, Any]]

    @property
    def tick(self) -> int:
        """The loop's tick number."""
        ...

    @property
    def overruns(self) -> int:
        """Overruns counted so far."""
        ...

    @property
    def distance_to_goal_m(self) -> float:
        """How far the robot (an arm's flange) is from the goal."""
        ...

    @property
    def peak_activation(self) -> float:
        """The field's peak."""
        ...

    @property
    def goal(self) -> Any:
        """The goal the tick aimed at."""
        ...


R = TypeVar("R", bound=TickView)  # the tick record
D = TypeVar("D", bound=Driver[Any, Any])  # the driver
T = TypeVar("T")


class ServiceMode(StrEnum):
    """The modes the service itself sets, whatever the controller says; every kind's mode enum
    holds these values too."""

    STOPPED = "stopped"
    #: No goal yet (a config without ``[goal]``): holding, waiting for ``cmd/goal``.
    IDLE = "idle"
    ESTOP = "estop"
    FAULT = "fault"
    COLLIDED = "collided"


class Controller(Protocol):
    """What the service needs of a controller (the planar ones, the arm's, a benchmark's)."""

    params: Any

    def update(self, observation: Any, goal: Any, now_ns: int, period_s: float) -> Any:
        """One tick: the output with ``command`` and ``mode``."""
        ...

    def reset(self) -> None:
        """Forget the peak and the last command (a new goal, a restart)."""
        ...


#: A parameter settable at run time: (low, low included, high).
Tunable = tuple[float, bool, float]


class GoalParser(Protocol):
    """Turns a ``cmd/goal`` request into a goal, or refuses it (ValueError with the reason)."""

    def parse(self, request: dict[str, Any], current: Any) -> tuple[Any, Message]:
        """The goal of ``request`` (``current``: the goal now) and its echo for the reply."""
        ...


@dataclass(frozen=True, slots=True)
class ConfigTables:
    """What a kind parses its config from."""

    #: The file's top-level tables, and where they came from.
    table: Mapping[str, Any]
    where: Where
    #: The fields every config has, already parsed.
    common: dict[str, Any]
    #: The range source ``[driver] ranges`` names, and its options (None: none).
    ranges: tuple[str, Any] | None

    def parse(self, cls: type[T], key: str) -> T:
        """``[key]`` as ``cls`` (its defaults where the file has no such table)."""
        return parse_dataclass(cls, self.table.get(key, {}), self.where.child(key))

    def optional(self, cls: type[T], key: str) -> T | None:
        """``[key]`` as ``cls``, or None where the file has no such table."""
        value = self.table.get(key)
        return None if value is None else parse_dataclass(cls, value, self.where.child(key))


@dataclass(frozen=True, slots=True)
class Judgement:
    """What one tick means for the run, as the kind sees it."""

    #: How far the robot moved since the last tick (its base, or an arm's flange), m.
    step_m: float
    #: Where it is, for the run's result (x and y; an arm's flange).
    x_m: float
    y_m: float
    #: Its clearance to the nearest obstacle (inf or nan: none seen).
    clearance_m: float
    #: The detail of the event announcing a change into this mode; None: not announced.
    mode_event: str | None
    #: At the goal: the detail of the outcome.
    reached: str | None = None
    #: The goal is refused outright (outcome stopped): why.
    refused: str | None = None
    #: Standing still with no way on (the stall timeout's clock runs): the outcome's detail, and
    #: the reason the run's result gives (None: none but the detail).
    holding: str | None = None
    hold_reason: str | None = None
    #: Events of the kind's own this tick, (kind, detail): a controller's recovery attempts.
    events: tuple[tuple[str, str], ...] = ()


class RobotKind(abc.ABC, Generic[C, O, K, G, R, D]):
    """One robot kind for one service: config ``C``, observations ``O``, commands ``K``, goals
    ``G``, tick records ``R`` (see the module docstring for what it supplies)."""

    #: The kind's name in messages and summaries.
    name: ClassVar[str]
    #: The base class of its drivers: a config's driver is of this kind when it derives from it.
    driver_base: ClassVar[type[Driver[Any, Any]]]
    #: Its config's class, and the top-level tables it takes besides the common ones.
    config_type: ClassVar[type[Config]]
    tables: ClassVar[tuple[str, ...]]
    #: Its log's layout (the channels of the log and of the live view).
    layout_type: ClassVar[type[LogLayout[Any, Any]]]
    #: Its tick record's messages on Zenoh, by key (``state``, ``field``, ``scan``).
    telemetry: ClassVar[Mapping[str, Callable[[Any], Message]]]
    #: The outcome's detail when the robot touches an obstacle.
    collision_detail: ClassVar[str] = "collision with an obstacle"

    def __init__(self, config: C, driver: D, controller: Controller | None) -> None:
        self.config = config
        self.driver = driver
        self.controller: Controller = (
            controller if controller is not None else self.make_controller()
        )
        self._holding_place: G | None = None

    @classmethod
    @abc.abstractmethod
    def parse_config(cls, tables: ConfigTables) -> C:
        """The kind's config from the TOML tables; ConfigError naming the file and the key."""

    @abc.abstractmethod
    def make_controller(self) -> Controller:
        """The kind's own controller for its config."""

    # -- goals and commands ------------------------------------------------------------------
    @abc.abstractmethod
    def initial_goal(self) -> G | None:
        """The config's goal, or the one the driver brings (a simulated scene's)."""

    @abc.abstractmethod
    def goals(self, goal: G | None) -> GoalParser:
        """The parser of ``cmd/goal`` (once the driver is configured: its world is known;
        ``goal``: the first one, None when the service starts idle)."""

    def aim(self, goal: G | None, observation: O) -> G:
        """The goal the controller and the tick record get: ``goal``, or while the service is
        idle (no goal yet) the place where the robot stood when it began to wait. The robot
        holds there (the gate sends the stop command); the record needs a goal, and the
        controller's field runs as it does while stopped, so a replay reads the same ticks."""
        if goal is not None:
            return goal
        if self._holding_place is None:
            self._holding_place = self.holding_place(observation)
        return self._holding_place

    @abc.abstractmethod
    def holding_place(self, observation: O) -> G:
        """A goal where the robot is now (its base, an arm's flange), for :meth:`aim`."""

    @abc.abstractmethod
    def tunables(self) -> dict[str, Tunable]:
        """The controller parameters ``params`` may set, with their bounds."""

    # -- one tick ----------------------------------------------------------------------------
    def update(self, observation: O, goal: G, now_ns: int, period_s: float) -> Any:
        """The controller's tick."""
        return self.controller.update(observation, goal, now_ns, period_s)

    @abc.abstractmethod
    def gate(
        self, out: Any, observation: O, now_ns: int, period_s: float, paused: bool
    ) -> tuple[K, str | None]:
        """The command after the controller (the stop command when ``paused``), and why the
        robot must stop and fault (stale data, a bad command), if it must."""

    @abc.abstractmethod
    def stop(self, observation: O | None) -> K | None:
        """The command that stops the robot now (None: nothing was ever commanded)."""

    def sent(self, command: K) -> None:
        """``command`` went to the driver (may be overridden)."""

    @abc.abstractmethod
    def mode(self, out: Any) -> str:
        """The mode the controller's output says."""

    @abc.abstractmethod
    def judge(self, tick: int, observation: O, out: Any, mode: str, command: K) -> Judgement:
        """What the tick means for the run (``mode``: the service's)."""

    @abc.abstractmethod
    def record(
        self,
        tick: int,
        now_ns: int,
        stamp_ns: int,
        observation: O,
        goal: G,
        out: Any,
        mode: str,
        command: K,
        health: dict[str, Any],
    ) -> R:
        """The tick record (``now_ns``: the loop's time, which the observation's ages are
        taken from; ``stamp_ns``: the log's; ``health``: the loop's, keyword arguments of the
        record)."""

    def fault_record(self, last: R, tick: int, stamp_ns: int, health: dict[str, Any]) -> R:
        """A tick without an observation: the last record, in fault (:meth:`held_in_fault`)."""
        changes = self.held_in_fault(last)
        return dataclasses.replace(last, tick=tick, stamp_ns=stamp_ns, **changes, **health)

    @abc.abstractmethod
    def held_in_fault(self, last: R) -> dict[str, Any]:
        """What a tick in fault changes of the last record: the mode, and the stop command."""

    @abc.abstractmethod
    def stop_record(self, last: R, tick: int, stamp_ns: int) -> R | None:
        """What the log shows of the stop at shutdown (None: the last command already was it)."""

    # -- the run's log and the operator's view -----------------------------------------------
    @abc.abstractmethod
    def layout(
        self, observation: O, goal: G, start_stamp_ns: int, clock: ClockKind
    ) -> LogLayout[Any, Any]:
        """The log's layout, on the run's header (at the first tick)."""

    def status(self, last: R, goal: G | None) -> Message:
        """What ``status`` answers about the newest tick (``goal``: the one aimed at now; None
        while idle: then no goal and no distance, whatever the record holds)."""
        out = self.tick_status(last, goal if goal is not None else last.goal)
        if goal is None:
            out.update(goal=None, distance_to_goal_m=None)
        return out

    @abc.abstractmethod
    def tick_status(self, last: R, goal: G) -> Message:
        """The kind's part of :meth:`status`, with the goal aimed at."""

    @abc.abstractmethod
    def describe(self, last: R) -> tuple[str, str]:
        """The status line's where and how fast: ``("pose=(...)", "v=... w=...")``."""

    def distance_and_peak(self, last: R) -> tuple[float, float]:
        """The distance to the goal and the peak activation of a tick (every kind's record has
        ``distance_to_goal_m`` and ``peak_activation``)."""
        return last.distance_to_goal_m, last.peak_activation

    # -- the run -----------------------------------------------------------------------------
    def restarted(self) -> None:
        """The driver was started again: forget what the controller and the gate kept."""
        self.controller.reset()

    def resumed(self) -> None:
        """Motion resumes after a stop (may be overridden)."""

    def arena_and_seed(self) -> tuple[str | None, int | None]:
        """The run's arena name and seed, for its result (None: none known)."""
        return None, None


#: A kind of any types (what the service holds).
AnyKind = RobotKind[Any, Any, Any, Any, Any, Any]
