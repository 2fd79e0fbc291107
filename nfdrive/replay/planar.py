"""Replay of a mobile base's log: the logged observations fed, tick by tick, to the controller
and the safety filter the service runs (built by :func:`nfdrive.kinds.planar.
config_controller`, never a copy: ``[scan_filter]`` and ``[recovery]`` included), with the
settings the log records or edited ones.

What a tick of the service takes in, and where the log holds it:

* the observation: pose (state ``pose``), scan (``/nfdrive/scan`` ranges, exact angles when
  they are not evenly spaced, ``scan_widths_rad``), the ages of both (``pose_age_ns``,
  ``scan_age_ns``: the stale-data rule), whether the driver delivered one (``observed``) and the
  simulator's collision flag (mode ``collided``);
* time: the tick's stamp and the measured period (``period_ns``); the stamp stands for the
  loop's time, as the controller and the filter only take differences of times;
* the goal of the tick (state ``goal``);
* what operators and faults did between ticks, as events at the tick's stamp: ``goal`` (a new
  goal resets the controller), ``params`` (``cmd/params`` set tunables), ``driver_restarted``
  (controller and filter reset), ``estop`` (filter reset); a stop, e-stop, fault or collision
  holds the robot (modes ``stopped``, ``estop``, ``fault``, ``collided``): the replay takes these
  from the log, since nothing the controller does changes them.

Open loop: the replayed controller sees what the robot saw; what it commands cannot change
that. The shutdown's stop (lifecycle ``stopped``) is no tick of the controller and is skipped.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from nfdrive.control import PlanarParams
from nfdrive.control.planar_plus import PlusParams
from nfdrive.control.recovery import RecoveryParams
from nfdrive.control.scan_filter import ScanFilterParams
from nfdrive.errors import ConfigError
from nfdrive.interfaces import (
    FloatArray,
    Goal2D,
    PlanarObservation,
    Pose2D,
    RangeScan,
    RobotSpec,
    VelocityCommand,
)
from nfdrive.io.layouts import IntArray
from nfdrive.io.messages import EventRecord, Lifecycle
from nfdrive.io.planar.log import LogData
from nfdrive.io.planar.schemas import Mode
from nfdrive.kinds.planar import CONTROLLER_MODE, config_controller
from nfdrive.replay.config import (
    NO_EDITS,
    Edits,
    apply_edits,
    base_dir,
    inputs_by_stamp,
    params_change,
    recorded_table,
)
from nfdrive.runtime.config import ServiceConfig
from nfdrive.runtime.safety import SafetyFilter
from nfdrive.schema import Where, parse_dataclass

__all__ = ["PlanarSettings", "PlanarTrace", "planar_settings", "replay_planar"]

#: Modes the service imposes whatever the controller says (taken from the log).
HELD = (Mode.COLLIDED, Mode.ESTOP, Mode.FAULT)
#: The sections of the config a planar replay uses (and ``--set`` may change).
SECTIONS = ("controller", "plus", "robot", "service", "scan_filter", "recovery")


@dataclass(frozen=True, slots=True)
class PlanarSettings:
    """What the controller and the safety filter are built from."""

    service: ServiceConfig
    robot: RobotSpec
    controller: PlanarParams
    plus: PlusParams | None
    #: The robust wrappers (``[scan_filter]``, ``[recovery]``), None where the config has none.
    scan_filter: ScanFilterParams | None
    recovery: RecoveryParams | None
    #: Where the settings came from (the log's recorded config, or its text).
    origin: str

    @property
    def planner(self) -> str:
        """``paper`` or ``plus``."""
        return "paper" if self.plus is None else "plus"


def planar_settings(data: LogData, edits: Edits = NO_EDITS) -> PlanarSettings:
    """The log's own settings with ``edits`` applied; ConfigError naming the key if an edit is
    not valid."""
    header = data.header
    table, origin = recorded_table(header.effective_config, header.config_toml, data.path)
    where_name = "--set" if edits.any else origin
    table = apply_edits(table, edits, sections=SECTIONS, where=origin)
    where = Where(where_name, base_dir())
    if "robot" not in table:
        raise ConfigError(f"{origin}: robot: missing key")
    return PlanarSettings(
        service=parse_dataclass(ServiceConfig, table.get("service", {}), where.child("service")),
        robot=parse_dataclass(RobotSpec, table["robot"], where.child("robot")),
        controller=parse_dataclass(
            PlanarParams, table.get("controller", {}), where.child("controller")
        ),
        plus=None
        if "plus" not in table
        else parse_dataclass(PlusParams, table["plus"], where.child("plus")),
        scan_filter=None
        if "scan_filter" not in table
        else parse_dataclass(ScanFilterParams, table["scan_filter"], where.child("scan_filter")),
        recovery=None
        if "recovery" not in table
        else parse_dataclass(RecoveryParams, table["recovery"], where.child("recovery")),
        origin=origin,
    )


@dataclass(frozen=True, slots=True, eq=False)
class PlanarTrace:
    """What the replayed controller and filter did, per replayed tick (the log's indices in
    ``index``)."""

    index: IntArray
    linear_mps: FloatArray
    angular_radps: FloatArray
    controller_linear_mps: FloatArray
    controller_angular_radps: FloatArray
    mode: tuple[Mode, ...]
    selected_index: IntArray
    selected_rad: FloatArray
    peak_activation: FloatArray
    speed_factor: FloatArray
    activation: FloatArray
    #: Faults the replayed filter raised (stale data, non-finite command), by log index.
    faults: Mapping[int, str]


def _apply(event: EventRecord, controller: Any, safety: SafetyFilter) -> None:
    """What the service does to controller and filter for an input event (see ``Service.
    _apply``, ``_reset`` and ``_apply_commands``)."""
    if event.kind == "goal":
        controller.reset()
    elif event.kind == "params":
        controller.params = dataclasses.replace(controller.params, **params_change(event.detail))
    elif event.kind == "driver_restarted":
        safety.stop()
        controller.reset()
    elif event.kind == "estop":
        safety.stop()


def observation_at(data: LogData, i: int) -> PlanarObservation:
    """The observation of the ``i``-th tick, stamped on the log's time base."""
    scans = data.scans
    if scans is None:
        raise ConfigError(f"{data.path}: the log holds no scans (or their beam count changes)")
    now = int(data.stamp_ns[i])
    widths = None if scans.widths_rad is None else scans.widths_rad[i]
    header = data.header
    return PlanarObservation(
        stamp_ns=now,
        pose=Pose2D(float(data.x_m[i]), float(data.y_m[i]), float(data.yaw_rad[i])),
        pose_stamp_ns=now - int(data.pose_age_ns[i]),
        scan=RangeScan(
            stamp_ns=now - int(data.scan_age_ns[i]),
            angles_rad=scans.angles_rad[i],
            ranges_m=scans.ranges_m[i],
            range_max_m=header.range_max_m,
            range_min_m=header.range_min_m,
            widths_rad=widths,
        ),
        collided=data.mode[i] is Mode.COLLIDED,
    )


def goal_at(data: LogData, i: int) -> Goal2D:
    """The goal of the ``i``-th tick."""
    return Goal2D(float(data.goal_x_m[i]), float(data.goal_y_m[i]), float(data.goal_tolerance_m[i]))


def replay_planar(data: LogData, settings: PlanarSettings) -> PlanarTrace:
    """Feed every tick of ``data`` to a controller and a safety filter built from
    ``settings``; returns what they commanded."""
    controller: Any = config_controller(settings)
    safety = SafetyFilter(settings.robot, round(settings.service.max_observation_age_s * 1e9))
    inputs = inputs_by_stamp(data.events)
    keep = [i for i in range(data.ticks) if data.lifecycle[i] is not Lifecycle.STOPPED]
    count, width = len(keep), len(controller.directions_rad)
    linear, angular = np.zeros(count), np.zeros(count)
    c_linear, c_angular = np.zeros(count), np.zeros(count)
    selected_index = np.full(count, -1, dtype=np.int64)
    selected_rad = np.full(count, np.nan)
    peak, factor = np.full(count, np.nan), np.full(count, np.nan)
    activation = np.full((count, width), np.nan)
    modes: list[Mode] = []
    faults: dict[int, str] = {}
    applied: set[int] = set()
    zero = VelocityCommand.zero()
    for row, i in enumerate(keep):
        now = int(data.stamp_ns[i])
        if now not in applied:
            applied.add(now)
            for event in inputs.get(now, ()):
                _apply(event, controller, safety)
        logged = data.mode[i]
        if not data.observed[i]:
            # The read failed: nothing ran, the drive is held at zero and the service records
            # its last tick again (``RobotKind.fault_record``).
            modes.append(Mode.FAULT)
            if row:
                for column in (selected_index, selected_rad, peak, factor, activation):
                    column[row] = column[row - 1]
            continue
        observation = observation_at(data, i)
        period_s = int(data.period_ns[i]) / 1e9
        out = controller.update(observation, goal_at(data, i), now, period_s)
        paused = logged in (Mode.STOPPED, Mode.IDLE)  # idle: stopped until the first goal
        verdict = safety.filter(zero if paused else out.command, observation, now, period_s)
        if verdict.fault is not None:
            faults[i] = verdict.fault
        if logged in HELD:
            command, mode = safety.stop(), logged
        elif verdict.fault is not None:
            command, mode = safety.stop(), Mode.FAULT
        elif paused:
            command, mode = verdict.command, logged
        else:
            command, mode = verdict.command, CONTROLLER_MODE[out.mode]
        modes.append(mode)
        linear[row], angular[row] = command.linear_mps, command.angular_radps
        c_linear[row] = out.command.linear_mps
        c_angular[row] = out.command.angular_radps
        selected_index[row] = out.selected_index
        selected_rad[row] = out.selected_rad
        peak[row], factor[row] = out.peak_activation, out.speed_factor
        activation[row] = out.activation
    return PlanarTrace(
        index=np.asarray(keep, dtype=np.int64),
        linear_mps=linear,
        angular_radps=angular,
        controller_linear_mps=c_linear,
        controller_angular_radps=c_angular,
        mode=tuple(modes),
        selected_index=selected_index,
        selected_rad=selected_rad,
        peak_activation=peak,
        speed_factor=factor,
        activation=activation,
        faults=faults,
    )


def logged_trace(data: LogData) -> PlanarTrace:
    """The log's own commands as a trace, over the same ticks as :func:`replay_planar`."""
    keep = np.asarray(
        [i for i in range(data.ticks) if data.lifecycle[i] is not Lifecycle.STOPPED],
        dtype=np.int64,
    )
    selected: npt.NDArray[Any] = data.selected_rad[keep]
    return PlanarTrace(
        index=keep,
        linear_mps=data.linear_mps[keep],
        angular_radps=data.angular_radps[keep],
        controller_linear_mps=data.controller_linear_mps[keep],
        controller_angular_radps=data.controller_angular_radps[keep],
        mode=tuple(data.mode[i] for i in keep),
        selected_index=data.selected_index[keep],
        selected_rad=selected,
        peak_activation=data.peak_activation[keep],
        speed_factor=data.speed_factor[keep],
        activation=data.activation[keep],
        faults={},
    )
