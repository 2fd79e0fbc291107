"""The mobile base as a robot kind: a differential drive with a range sensor (section III).

Its config adds ``[robot]`` (the disk and its limits), ``[plus]`` (the opt-in ``plus`` mode),
``[workspace]`` (where ``cmd/goal`` may aim) and a range source beside the driver; ``[goal]``
is ``x_m, y_m, tolerance_m``. Its controller is the paper's (:class:`PlanarController`) or the
``plus`` mode's, unless one is injected (the navigation benchmark's planners). The gate is the
safety filter (stale pose or scan, a non-finite command, the robot's limits, a stop that ramps);
the stop command is zero velocity. Its records and log are :mod:`nfdrive.io.planar`.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, ClassVar, Protocol, runtime_checkable

import numpy as np

from nfdrive.control import PlanarController, PlanarMode, PlanarOutput, PlanarParams
from nfdrive.control.planar_plus import PlanarPlusController, PlusParams
from nfdrive.control.recovery import RecoveringController, RecoveryParams
from nfdrive.control.scan_filter import ScanFilteringController, ScanFilterParams
from nfdrive.control.wrapped import find_wrapped
from nfdrive.drivers.base import PlanarDriver
from nfdrive.errors import ConfigError
from nfdrive.interfaces import (
    Goal2D,
    PlanarObservation,
    RobotSpec,
    VelocityCommand,
    WorldGeometry,
    require,
)
from nfdrive.io.layouts import LogLayout
from nfdrive.io.messages import ClockKind, Message
from nfdrive.io.planar.log import PlanarLayout
from nfdrive.io.planar.records import (
    RunHeader,
    TickRecord,
    field_message,
    scan_message,
    state_message,
    status_message,
)
from nfdrive.io.planar.schemas import Mode
from nfdrive.runtime.commands import CommandError, goal_request
from nfdrive.runtime.config import Config, config_table
from nfdrive.runtime.kind import ConfigTables, Controller, Judgement, RobotKind, Tunable
from nfdrive.runtime.safety import SafetyFilter

__all__ = [
    "CONTROLLER_MODE",
    "PLANNERS",
    "PlanarConfig",
    "PlanarGoals",
    "PlanarKind",
    "Workspace",
    "config_controller",
    "planar_controller",
    "wrapped_controller",
]


@dataclass(frozen=True, slots=True)
class Workspace:
    """``[workspace]``: where a goal may be set, world frame."""

    x_min_m: float
    x_max_m: float
    y_min_m: float
    y_max_m: float

    def __post_init__(self) -> None:
        require(self.x_max_m > self.x_min_m, "x_max_m", "a value above x_min_m", self.x_max_m)
        require(self.y_max_m > self.y_min_m, "y_max_m", "a value above y_min_m", self.y_max_m)

    def contains(self, x_m: float, y_m: float) -> bool:
        """Whether a point lies inside (edges included)."""
        return self.x_min_m <= x_m <= self.x_max_m and self.y_min_m <= y_m <= self.y_max_m

    @property
    def diagonal_m(self) -> float:
        """The longest distance between two points inside."""
        return math.hypot(self.x_max_m - self.x_min_m, self.y_max_m - self.y_min_m)


@dataclass(frozen=True, kw_only=True)
class PlanarConfig(Config):
    """A mobile base's config: the common tables, and its robot, controller and goal."""

    robot: RobotSpec
    controller: PlanarParams
    goal: Goal2D | None
    #: Where ``cmd/goal`` may put a goal (None: the known world's extent, else unbounded).
    workspace: Workspace | None = None
    #: ``[plus]``: run the opt-in ``plus`` mode of the planar controller with these extensions
    #: (None: the paper's controller exactly as written, the default).
    plus: PlusParams | None = None
    #: ``[scan_filter]``: filter the scan in front of the controller (None: off, the default).
    scan_filter: ScanFilterParams | None = None
    #: ``[recovery]``: recovery manoeuvres around the controller on a lasting collapse (None:
    #: off, the default: a collapse stops the robot for good).
    recovery: RecoveryParams | None = None
    #: ``[driver] ranges``: the range source whose scan joins the driver's (None: the driver's
    #: own scan only), and its options from ``[driver.<ranges>]``.
    ranges: str | None = None
    ranges_options: Any = None

    @property
    def driven_robot(self) -> RobotSpec:
        """The ``[robot]``."""
        return self.robot

    @property
    def range_source(self) -> tuple[str, Any] | None:
        """The range source and its options, if ``[driver] ranges`` names one."""
        return None if self.ranges is None else (self.ranges, self.ranges_options)


#: Controller parameters settable at run time: name -> (low, low included, high);
#: ``cruise_speed_mps`` is further capped by the robot's speed limit.
TUNABLE: dict[str, Tunable] = {
    "cruise_speed_mps": (0.0, False, math.inf),
    "speed_beta": (0.0, False, 20.0),
    "inflation_m": (0.0, True, 10.0),
    "heading_gain_per_s": (0.0, False, 20.0),
    "turn_in_place_rad": (0.0, False, math.pi),
    "target_gain": (0.0, False, 10.0),
    "obstacle_level": (-100.0, True, 0.0),
}

#: The largest goal tolerance where no workspace bounds the goals (no known world): beyond any
#: local goal of a field or indoor robot; with a workspace its diagonal is the bound.
MAX_TOLERANCE_UNBOUNDED_M = 1000.0
#: The tolerance of a new goal that names none before any goal was set, m.
DEFAULT_TOLERANCE_M = 0.5


class PlanarGoals:
    """``cmd/goal`` for a mobile base: ``{"x_m": X, "y_m": Y, "tolerance_m": T}``, tolerance
    optional (the current goal's), inside the workspace."""

    def __init__(self, workspace: Workspace | None, max_speed_mps: float, period_s: float) -> None:
        self.workspace = workspace
        self.max_speed_mps = max_speed_mps
        self.period_s = period_s

    def parse(self, request: dict[str, Any], current: Any) -> tuple[Goal2D, Message]:
        """The goal of ``request``; CommandError naming the key that is wrong."""
        (x, y), tolerance = goal_request(request, ("x_m", "y_m"), self.tolerance_bounds_m())
        w = self.workspace
        if w is not None and not w.contains(x, y):
            raise CommandError(
                f"goal ({x}, {y}) is outside the workspace "
                f"x [{w.x_min_m}, {w.x_max_m}], y [{w.y_min_m}, {w.y_max_m}]"
            )
        if tolerance is None:
            tolerance = current.tolerance_m if isinstance(current, Goal2D) else DEFAULT_TOLERANCE_M
        goal = Goal2D(x, y, float(tolerance))
        return goal, {"x_m": goal.x_m, "y_m": goal.y_m, "tolerance_m": goal.tolerance_m}

    def tolerance_bounds_m(self) -> tuple[float, float]:
        """The goal tolerances ``cmd/goal`` accepts.

        Low: half the distance the robot covers in one tick at its top speed, so that the goal
        disk is at least one tick's travel across and the robot cannot step over it (the
        controller does not slow down near the goal). High: the workspace's diagonal (a larger
        disk holds every point of it: reached at once from anywhere), or
        :data:`MAX_TOLERANCE_UNBOUNDED_M` without one.
        """
        low = 0.5 * self.max_speed_mps * self.period_s
        high = MAX_TOLERANCE_UNBOUNDED_M if self.workspace is None else self.workspace.diagonal_m
        return low, max(low, high)


@runtime_checkable
class Planner(Controller, Protocol):
    """A planar controller: a :class:`~nfdrive.runtime.kind.Controller` with the directions of
    its field (for the log's header)."""

    directions_rad: Any


#: The planar controller's modes: the paper's as written, and the opt-in extension.
PLANNERS = ("paper", "plus")


def planar_controller(
    params: PlanarParams, robot: RobotSpec, plus: PlusParams | None
) -> PlanarController:
    """The one place a planar controller is built (the service's kind and replay): the
    paper's, or the ``plus`` mode when ``plus`` holds its extensions."""
    if plus is None:
        return PlanarController(params, robot)
    return PlanarPlusController(params, robot, plus)


def wrapped_controller(
    inner: Any,
    radius_m: float,
    scan_filter: ScanFilterParams | None,
    recovery: RecoveryParams | None,
) -> Any:
    """The one place the robust wrappers are put around a planar controller (the service's
    ``[scan_filter]`` and ``[recovery]``, the benchmark's ``+filter`` and ``+recover``): the
    filter in front of ``inner``, recovery around both (the filtered scan is what the inner
    controller's memories learn from; the recovery steers by the pose and the field's mode,
    which the filter leaves alone). None leaves a wrapper out."""
    controller = inner
    if scan_filter is not None:
        controller = ScanFilteringController(controller, radius_m, scan_filter)
    if recovery is not None:
        controller = RecoveringController(controller, recovery)
    return controller


class ControllerSettings(Protocol):
    """What a planar controller is built from: a :class:`PlanarConfig`, or the settings a
    replay reads from a log (``nfdrive.replay.planar.PlanarSettings``)."""

    @property
    def controller(self) -> PlanarParams: ...
    @property
    def robot(self) -> RobotSpec: ...
    @property
    def plus(self) -> PlusParams | None: ...
    @property
    def scan_filter(self) -> ScanFilterParams | None: ...
    @property
    def recovery(self) -> RecoveryParams | None: ...


def config_controller(config: ControllerSettings) -> Controller:
    """The controller a mobile base's config (or a replay's settings) describes: the paper's
    or ``plus`` mode's (:func:`planar_controller`), wrapped in ``[scan_filter]`` and
    ``[recovery]`` if present (:func:`wrapped_controller`)."""
    controller: Controller = wrapped_controller(
        planar_controller(config.controller, config.robot, config.plus),
        config.robot.radius_m,
        config.scan_filter,
        config.recovery,
    )
    return controller


#: The service's mode for each of the planar controller's.
CONTROLLER_MODE = {
    PlanarMode.MOVING: Mode.MOVING,
    PlanarMode.COLLAPSED: Mode.COLLAPSED,
    PlanarMode.REACHED: Mode.REACHED,
}
#: Modes announced by an event when the robot enters them.
_ANNOUNCED = (Mode.COLLAPSED, Mode.REACHED, Mode.MOVING)


class PlanarKind(
    RobotKind[PlanarConfig, PlanarObservation, VelocityCommand, Goal2D, TickRecord, PlanarDriver]
):
    """The mobile base (see the module docstring)."""

    name = "planar"
    driver_base = PlanarDriver
    config_type = PlanarConfig
    tables = ("robot", "plus", "scan_filter", "recovery", "workspace")
    layout_type = PlanarLayout
    telemetry: ClassVar[Mapping[str, Callable[[Any], Message]]] = {
        "state": state_message,
        "field": field_message,
        "scan": scan_message,
    }

    def __init__(
        self, config: PlanarConfig, driver: PlanarDriver, controller: Controller | None
    ) -> None:
        super().__init__(config, driver, controller)
        if not isinstance(self.controller, Planner):
            raise TypeError(f"{self.controller!r}: a planar controller has directions_rad")
        self.planner: Planner = self.controller
        self.safety = SafetyFilter(config.robot, round(config.service.max_observation_age_s * 1e9))
        self._last_xy: tuple[float, float] | None = None

    @classmethod
    def parse_config(cls, tables: ConfigTables) -> PlanarConfig:
        """``[robot]`` (required), ``[controller]``, ``[goal]``, ``[workspace]``, ``[plus]``,
        ``[scan_filter]``, ``[recovery]``."""
        robot = tables.optional(RobotSpec, "robot")
        if robot is None:
            raise ConfigError(
                f"{tables.where.file}: robot: missing key (the robot's radius and limits)"
            )
        ranges = tables.ranges
        return PlanarConfig(
            **tables.common,
            robot=robot,
            controller=tables.parse(PlanarParams, "controller"),
            goal=tables.optional(Goal2D, "goal"),
            workspace=tables.optional(Workspace, "workspace"),
            plus=tables.optional(PlusParams, "plus"),
            scan_filter=tables.optional(ScanFilterParams, "scan_filter"),
            recovery=tables.optional(RecoveryParams, "recovery"),
            ranges=None if ranges is None else ranges[0],
            ranges_options=None if ranges is None else ranges[1],
        )

    def make_controller(self) -> Controller:
        """The paper's controller, or the ``plus`` mode's with ``[plus]``; with
        ``[scan_filter]`` and ``[recovery]`` wrapped in them (:func:`config_controller`)."""
        return config_controller(self.config)

    # -- goals and commands ------------------------------------------------------------------
    def initial_goal(self) -> Goal2D | None:
        """``[goal]``, or the arena's."""
        return self.config.goal or self.driver.suggested_goal()

    def goals(self, goal: Goal2D | None) -> PlanarGoals:
        """Goals inside ``[workspace]``, or the known world's extent (see :meth:`workspace`)."""
        workspace = self.config.workspace or self.default_workspace(goal)
        return PlanarGoals(
            workspace, self.config.robot.max_linear_mps, self.config.service.period_ns / 1e9
        )

    def default_workspace(self, goal: Goal2D | None) -> Workspace | None:
        """Without ``[workspace]``: the known world's extent (and start and goal) plus a margin
        of a tenth of its size; with no known world, goals are not bounded."""
        world = self.driver.world_geometry()
        if world is None:
            return None
        xs = [world.start.x_m]
        ys = [world.start.y_m]
        if goal is not None:
            xs.append(goal.x_m)
            ys.append(goal.y_m)
        if world.circles.size:
            xs += [
                float(np.min(world.circles[:, 0] - world.circles[:, 2])),
                float(np.max(world.circles[:, 0] + world.circles[:, 2])),
            ]
            ys += [
                float(np.min(world.circles[:, 1] - world.circles[:, 2])),
                float(np.max(world.circles[:, 1] + world.circles[:, 2])),
            ]
        for points in (*world.polygons, world.segments.reshape(-1, 2)):
            if points.size:
                xs += [float(np.min(points[:, 0])), float(np.max(points[:, 0]))]
                ys += [float(np.min(points[:, 1])), float(np.max(points[:, 1]))]
        margin = 0.1 * max(max(xs) - min(xs), max(ys) - min(ys), 1.0)
        return Workspace(min(xs) - margin, max(xs) + margin, min(ys) - margin, max(ys) + margin)

    def holding_place(self, observation: PlanarObservation) -> Goal2D:
        """Where the base stands, within :data:`DEFAULT_TOLERANCE_M`."""
        pose = observation.pose
        return Goal2D(pose.x_m, pose.y_m, DEFAULT_TOLERANCE_M)

    def tunables(self) -> dict[str, Tunable]:
        """:data:`TUNABLE`, the cruise speed capped at the robot's."""
        return {
            name: (low, included, self.config.robot.max_linear_mps)
            if name == "cruise_speed_mps"
            else (low, included, high)
            for name, (low, included, high) in TUNABLE.items()
        }

    # -- one tick ----------------------------------------------------------------------------
    def gate(
        self,
        out: PlanarOutput,
        observation: PlanarObservation,
        now_ns: int,
        period_s: float,
        paused: bool,
    ) -> tuple[VelocityCommand, str | None]:
        """The safety filter, once a tick: a stop (``paused``) ramps down within the limits."""
        wanted = VelocityCommand.zero() if paused else out.command
        verdict = self.safety.filter(wanted, observation, now_ns, period_s)
        return verdict.command, verdict.fault

    def stop(self, observation: PlanarObservation | None) -> VelocityCommand:
        """Zero at once (the limiter starts again from standing)."""
        return self.safety.stop()

    def mode(self, out: PlanarOutput) -> str:
        """Moving, collapsed or reached."""
        return CONTROLLER_MODE[out.mode]

    def judge(
        self,
        tick: int,
        observation: PlanarObservation,
        out: PlanarOutput,
        mode: str,
        command: VelocityCommand,
    ) -> Judgement:
        """The path of the base, the nearest beam's clearance to the disk, the goal reached,
        standing with the field collapsed."""
        pose = observation.pose
        xy = (pose.x_m, pose.y_m)
        last = self._last_xy
        step_m = 0.0 if last is None else math.hypot(xy[0] - last[0], xy[1] - last[1])
        self._last_xy = xy
        ranges = observation.scan.ranges_m
        nearest = float(np.min(ranges)) if ranges.size else math.inf
        standing = abs(command.linear_mps) < 1e-6 and abs(command.angular_radps) < 1e-6
        recovering = find_wrapped(self.planner, RecoveringController)
        events = () if recovering is None else tuple(recovering.take_events())
        why = "peak collapsed" if recovering is None else recovering.gave_up or "peak collapsed"
        return Judgement(
            step_m=step_m,
            x_m=xy[0],
            y_m=xy[1],
            clearance_m=nearest - self.config.robot.radius_m,
            mode_event=f"tick {tick}, peak {out.peak_activation:.3f}"
            if mode in _ANNOUNCED
            else None,
            reached=f"goal reached at tick {tick}" if mode == Mode.REACHED else None,
            holding=f"no free direction: {why}" if mode == Mode.COLLAPSED and standing else None,
            events=tuple(("recovery", event) for event in events),
        )

    def record(
        self,
        tick: int,
        now_ns: int,
        stamp_ns: int,
        observation: PlanarObservation,
        goal: Goal2D,
        out: PlanarOutput,
        mode: str,
        command: VelocityCommand,
        health: dict[str, Any],
    ) -> TickRecord:
        """Pose, scan, field, selection and both commands."""
        return TickRecord(
            tick=tick,
            stamp_ns=stamp_ns,
            pose=observation.pose,
            scan=observation.scan,
            goal=goal,
            activation=out.activation.copy(),
            stimulus=out.stimulus.copy(),
            selected_index=out.selected_index,
            selected_rad=None if out.selected_index < 0 else out.selected_rad,
            peak_activation=out.peak_activation,
            speed_factor=out.speed_factor,
            mode=Mode(mode),
            command=command,
            controller_command=out.command,
            distance_to_goal_m=out.distance_to_goal_m,
            pose_age_ns=now_ns - observation.pose_stamp_ns,
            scan_age_ns=now_ns - observation.scan.stamp_ns,
            **health,
        )

    def held_in_fault(self, last: TickRecord) -> dict[str, Any]:
        """Held at zero (a faulted driver takes no commands); no observation this tick (pose
        and scan are the last known, the controller did not run)."""
        zero = VelocityCommand.zero()
        return {
            "mode": Mode.FAULT,
            "command": zero,
            "controller_command": zero,
            "observed": False,
        }

    def stop_record(self, last: TickRecord, tick: int, stamp_ns: int) -> TickRecord | None:
        """The zero command, when the robot was moving."""
        command = last.command
        if command.linear_mps == 0.0 and command.angular_radps == 0.0:
            return None
        return dataclasses.replace(
            last, tick=tick, stamp_ns=stamp_ns, mode=Mode.STOPPED, command=VelocityCommand.zero()
        )

    # -- the run's log and the operator's view -----------------------------------------------
    def layout(
        self, observation: PlanarObservation, goal: Goal2D, start_stamp_ns: int, clock: ClockKind
    ) -> LogLayout[Any, Any]:
        """The run header: the robot, the sensor, the field's directions, the arena."""
        config = self.config
        world = self.driver.world_geometry()
        scan = observation.scan
        if world is None:
            world = WorldGeometry(
                "unknown", np.zeros((0, 3)), (), np.zeros((0, 4)), observation.pose, goal
            )
        return PlanarLayout(
            RunHeader(
                robot_id=config.service.robot_id,
                rate_hz=config.service.rate_hz,
                clock=clock,
                seed=self.driver.seed,
                config_toml=config.text,
                effective_config=config_table(config, for_log=True),
                robot_radius_m=config.robot.radius_m,
                range_max_m=scan.range_max_m,
                range_min_m=scan.range_min_m,
                directions_rad=self.directions(),
                arena=world,
                start_stamp_ns=start_stamp_ns,
            )
        )

    def directions(self) -> Any:
        """The controller's field directions (an injected planner has its own), a copy."""
        return np.array(self.planner.directions_rad, dtype=np.float64)

    def tick_status(self, last: TickRecord, goal: Goal2D) -> Message:
        """Pose, goal, distance, peak, command (the record's goal: the one it aimed at)."""
        return status_message(last)

    def describe(self, last: TickRecord) -> tuple[str, str]:
        """``pose=(x, y, yaw deg)`` and ``v=... w=...``."""
        pose, command = last.pose, last.command
        return (
            f"pose=({pose.x_m:8.2f}, {pose.y_m:8.2f}, {math.degrees(pose.yaw_rad):6.1f} deg)",
            f"v={command.linear_mps:5.2f} m/s w={command.angular_radps:+5.2f} rad/s",
        )

    # -- the run -----------------------------------------------------------------------------
    def restarted(self) -> None:
        """The controller and the filter's limiter start again from standing."""
        self.safety.stop()
        super().restarted()

    def arena_and_seed(self) -> tuple[str | None, int | None]:
        """The arena the driver knows, and the simulation's seed."""
        world = self.driver.world_geometry()
        return (None if world is None else world.name), self.driver.seed
